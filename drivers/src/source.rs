//! The one source trait every backend implements, and what a source yields.

use std::time::Duration;

pub use acc8r_proto::{BoardStatus, Command};
use acc8r_proto::{CanFrame, DecodeStats, RawSample};
use estimator::{PendulumState, Phase};
use serde::{Deserialize, Serialize};

/// Coarse class of a source error, for generic code to act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// Nothing arrived in time (usually reported as `Ok(None)` instead).
    Timeout,
    /// The device or port went away.
    Disconnected,
    /// A bus-level problem (CAN error frames, bus off).
    Bus,
    /// Any other I/O error.
    Io,
    /// The source cannot do what was asked (e.g. a command on a replay).
    Unsupported,
    /// The source's configuration is wrong.
    Config,
}

/// An error from a source, with a message that says what to check next.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct SourceError {
    /// Coarse class.
    pub kind: ErrorKind,
    /// Human-readable message naming the port or file.
    pub message: String,
}

impl SourceError {
    /// A new error.
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }

    /// The coarse class.
    pub fn kind(&self) -> ErrorKind {
        self.kind
    }
}

/// What a source is.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SourceInfo {
    /// Backend name: `mock`, `serial`, `slcan`, `can`, `candump`, `mcap`.
    pub backend: String,
    /// The full source spec as the user gave it, e.g. `mock:free-swing`.
    pub spec: String,
    /// Port, interface or file, when there is one.
    pub port: Option<String>,
    /// Firmware version, once known.
    pub firmware: Option<String>,
    /// Nominal sample rate, Hz, when known.
    pub sample_rate_hz: Option<f64>,
    /// The run's phases, when the source knows them (simulated scenarios).
    pub phases: Vec<Phase>,
    /// Anything else worth recording (seed, scenario parameters, board file), as key → value.
    pub details: Vec<(String, String)>,
}

/// One sample with what the host knows about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleEvent {
    /// The sample as the board sent it.
    pub raw: RawSample,
    /// Host receive time, ns since the Unix epoch (or the kernel's timestamp);
    /// `None` for simulated and replayed sources that have no host clock.
    pub host_time_ns: Option<u64>,
    /// The true pendulum state at the sample instant (simulated sources only).
    pub truth: Option<PendulumState>,
}

/// What a source yields.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceEvent {
    /// A complete sample.
    Sample(SampleEvent),
    /// A board heartbeat.
    Status(BoardStatus),
    /// A file source reached its end; nothing more will come.
    EndOfStream,
}

/// A source of samples. Object safe: `rig` holds a `Box<dyn Source>` chosen at
/// run time from `--source`.
pub trait Source: Send {
    /// Open and start streaming.
    fn start(&mut self) -> Result<(), SourceError>;
    /// The next event, waiting at most `timeout`; `Ok(None)` on timeout.
    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError>;
    /// Stop streaming and release the device.
    fn stop(&mut self) -> Result<(), SourceError>;
    /// What this source is.
    fn info(&self) -> SourceInfo;
    /// Decode problems counted so far, one entry per decoding layer (e.g.
    /// `slcan` and `can`). Sources that decode nothing return none.
    fn decode_stats(&self) -> Vec<(String, DecodeStats)> {
        Vec::new()
    }
    /// CAN sources: keep every raw frame received from now on, for
    /// [`Source::drain_can_frames`] (`--candump-out`). Returns false when the
    /// source has no CAN frames.
    fn tap_can_frames(&mut self) -> bool {
        false
    }
    /// Move the frames kept since the last call into `out`, each with its
    /// receive time (ns since the epoch, or the log's clock) when known.
    fn drain_can_frames(&mut self, _out: &mut Vec<(Option<u64>, CanFrame)>) {}
    /// Send a command. Sources that cannot take commands say so.
    fn send(&mut self, command: &Command) -> Result<(), SourceError> {
        Err(SourceError::new(
            ErrorKind::Unsupported,
            format!(
                "{} does not take commands (asked: {command:?})",
                self.info().spec
            ),
        ))
    }
}
