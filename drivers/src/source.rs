//! The one source contract every backend implements, and what a source yields.
//!
//! Everything a backend's decoders know comes out of [`Source::next_event`] as
//! a [`SourceEvent`], in the order the data arrived: samples (with where their
//! board time came from), STATUS, each decode problem with its layer and
//! position, hip-drive feedback and commands, CAN TIME frames, SLCAN adapter
//! replies, and the end of a file. Nothing waits in a side queue.
//!
//! What only some backends can do is reached through optional accessors, in
//! the style of probe-rs: [`Source::can_tap`] (every raw CAN frame, for
//! `--candump-out`) and [`Source::control`] (commands to the board and the hip
//! drive). A backend that cannot returns `None`.
//!
//! The rules every backend keeps (checked over every backend by
//! `tests/tests/contract.rs`):
//!
//! * before [`Source::start`] (and after [`Source::stop`]), `next_event` and the
//!   [`Control`] methods fail with [`ErrorKind::NotStarted`];
//! * sample sequence numbers strictly increase, and every sample is one that
//!   was on the wire (values and `seq`), never completed or made up;
//! * every decode problem is a [`SourceEvent::Problem`] with its [`Layer`],
//!   kind and position, besides being counted in [`Source::decode_stats`];
//! * a file ends with [`SourceEvent::EndOfStream`], then again on every call;
//!   a link whose far end goes away fails with [`ErrorKind::Disconnected`],
//!   then with the same error on every call (problems the loss revealed, such
//!   as a packet cut short, come out before it), never a stale sample.

use std::time::Duration;

use acc8r_proto::can::BoardTimeSource;
use acc8r_proto::stats::PositionUnit;
pub use acc8r_proto::{BoardStatus, Command, MotorCommand, MotorFeedback};
use acc8r_proto::{CanFrame, DecodeStats, Problem, RawSample};
use estimator::{PendulumState, Phase};
use serde::{Deserialize, Serialize};

/// Coarse class of a source error, for generic code to act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// The source was used before [`Source::start`] (or after [`Source::stop`]).
    NotStarted,
    /// Nothing arrived or left in time (reads report `Ok(None)` instead).
    Timeout,
    /// The device, port, link or interface went away.
    Disconnected,
    /// A bus-level problem (CAN transmit queue full, bus off).
    Bus,
    /// Any other I/O error.
    Io,
    /// The source cannot do what was asked (e.g. a UART command on CAN).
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

    /// The error every backend returns when used before `start` (or after
    /// `stop`): kind [`ErrorKind::NotStarted`], naming `spec`.
    pub fn not_started(spec: &str) -> Self {
        Self::new(
            ErrorKind::NotStarted,
            format!("{spec} is not started: call start() first"),
        )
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

/// Where a sample's `board_time_us` came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoardTimeProvenance {
    /// Carried in the sample itself (the UART's SAMPLE packet; the simulated board).
    Native,
    /// From a CAN TIME frame for this sample's `seq`.
    Measured,
    /// CAN: extrapolated from the latest TIME frame by `seq` · 1/fs.
    Extrapolated,
}

impl BoardTimeProvenance {
    /// The snake_case name used in recordings (`native`, `measured`, `extrapolated`).
    pub fn name(self) -> &'static str {
        match self {
            BoardTimeProvenance::Native => "native",
            BoardTimeProvenance::Measured => "measured",
            BoardTimeProvenance::Extrapolated => "extrapolated",
        }
    }
}

impl From<BoardTimeSource> for BoardTimeProvenance {
    fn from(s: BoardTimeSource) -> Self {
        match s {
            BoardTimeSource::Measured => BoardTimeProvenance::Measured,
            BoardTimeSource::Extrapolated => BoardTimeProvenance::Extrapolated,
        }
    }
}

/// One sample with what the host knows about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleEvent {
    /// The sample as the board sent it.
    pub raw: RawSample,
    /// Host receive time, ns since the Unix epoch (or the kernel's timestamp,
    /// or a replayed log's clock); `None` when there is no host clock.
    pub host_time_ns: Option<u64>,
    /// Where `raw.board_time_us` came from.
    pub board_time: BoardTimeProvenance,
    /// The true pendulum state at the sample instant (simulated sources only).
    pub truth: Option<PendulumState>,
}

/// The decoding layer that found a problem, and so what its position counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layer {
    /// The UART packet decoder: byte offsets.
    Uart,
    /// The SLCAN line codec: byte offsets from the first byte after `O`.
    Slcan,
    /// The CAN sample assembler: frame indices.
    Can,
    /// The candump log reader: line numbers.
    Candump,
    /// The link itself (e.g. a SocketCAN read that is no classic CAN frame):
    /// indices of the items received on the link.
    Link,
}

impl Layer {
    /// The name used in `rig.decode` and messages (`uart`, `slcan`, `can`, `candump`, `link`).
    pub fn name(self) -> &'static str {
        match self {
            Layer::Uart => "uart",
            Layer::Slcan => "slcan",
            Layer::Can => "can",
            Layer::Candump => "candump",
            Layer::Link => "link",
        }
    }

    /// What a [`Problem`]'s position counts on this layer.
    pub fn position_unit(self) -> PositionUnit {
        match self {
            Layer::Uart | Layer::Slcan => PositionUnit::Byte,
            Layer::Can | Layer::Link => PositionUnit::Frame,
            Layer::Candump => PositionUnit::Line,
        }
    }
}

impl std::fmt::Display for Layer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A decode problem as it was found (also counted in [`Source::decode_stats`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProblemEvent {
    /// The layer that found it.
    pub layer: Layer,
    /// Kind, count, position (in [`Layer::position_unit`]) and detail.
    pub problem: Problem,
    /// Host receive time of the data that revealed it, when known.
    pub host_time_ns: Option<u64>,
}

/// What a source yields, in arrival order.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceEvent {
    /// A complete sample.
    Sample(SampleEvent),
    /// A board heartbeat.
    Status {
        /// The STATUS message.
        status: BoardStatus,
        /// Host receive time, when known.
        host_time_ns: Option<u64>,
    },
    /// A decode problem.
    Problem(ProblemEvent),
    /// Hip-drive feedback (CAN MOTOR_FB or UART type 0x21).
    MotorFeedback {
        /// The feedback.
        feedback: MotorFeedback,
        /// Host receive time, when known.
        host_time_ns: Option<u64>,
    },
    /// A hip-drive command seen on the link (another host's, or an echo).
    MotorCommand {
        /// The command.
        command: MotorCommand,
        /// Host receive time, when known.
        host_time_ns: Option<u64>,
    },
    /// A board command (START, STOP, SET_RATE) seen on the link: a board
    /// never sends one, so it is a looped-back line or another host.
    Command {
        /// The command.
        command: Command,
        /// Host receive time, when known.
        host_time_ns: Option<u64>,
    },
    /// A CAN TIME frame: the board time of sample `seq` (both unwrapped).
    BoardTime {
        /// Unwrapped sequence number.
        seq: u64,
        /// Unwrapped board time, µs.
        board_time_us: u64,
        /// Host receive time of the TIME frame, when known.
        host_time_ns: Option<u64>,
    },
    /// An SLCAN adapter line that is neither a frame nor an acknowledgement
    /// (e.g. a version reply `V1013`).
    AdapterReply {
        /// The line without its CR.
        line: String,
        /// Host receive time, when known.
        host_time_ns: Option<u64>,
    },
    /// A file source reached its end; nothing more will come (and every
    /// later call says so again).
    EndOfStream,
}

impl SourceEvent {
    /// The host receive time the event carries, if any.
    pub fn host_time_ns(&self) -> Option<u64> {
        match self {
            SourceEvent::Sample(s) => s.host_time_ns,
            SourceEvent::Problem(p) => p.host_time_ns,
            SourceEvent::Status { host_time_ns, .. }
            | SourceEvent::MotorFeedback { host_time_ns, .. }
            | SourceEvent::MotorCommand { host_time_ns, .. }
            | SourceEvent::Command { host_time_ns, .. }
            | SourceEvent::BoardTime { host_time_ns, .. }
            | SourceEvent::AdapterReply { host_time_ns, .. } => *host_time_ns,
            SourceEvent::EndOfStream => None,
        }
    }
}

/// A source of samples. Object safe: `rig` holds a `Box<dyn Source>` chosen at
/// run time from `--source`. See the [module docs](self) for the rules.
pub trait Source: Send {
    /// Open and start streaming (again, after a stop or a failure).
    fn start(&mut self) -> Result<(), SourceError>;
    /// The next event, waiting at most `timeout`; `Ok(None)` on timeout.
    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError>;
    /// Stop streaming and release the device. Stopping a stopped or failed
    /// source is not an error.
    fn stop(&mut self) -> Result<(), SourceError>;
    /// What this source is.
    fn info(&self) -> SourceInfo;
    /// Decode problems counted so far, one entry per decoding layer (e.g.
    /// `slcan` and `can`). Sources that decode nothing return none.
    fn decode_stats(&self) -> Vec<(Layer, DecodeStats)> {
        Vec::new()
    }
    /// The raw CAN frames this source receives, for sources that have them.
    fn can_tap(&mut self) -> Option<&mut dyn CanTap> {
        None
    }
    /// Commands to the board and the hip drive, for sources that can send.
    fn control(&mut self) -> Option<&mut dyn Control> {
        None
    }
}

/// Frames a buffering tap keeps between drains unless told otherwise (about
/// three minutes of the board's 1500 frames/s at 500 Hz).
pub const DEFAULT_TAP_CAPACITY: usize = 1 << 18;

/// One received CAN frame as the tap sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TappedFrame {
    /// Host receive time (kernel timestamp on SocketCAN, the log's clock on a
    /// replay), ns, when known.
    pub host_time_ns: Option<u64>,
    /// The frame, as received (before any decoding).
    pub frame: CanFrame,
    /// The SLCAN adapter's own timestamp, ms (0..60 000, wrapping), when it sends them.
    pub adapter_time_ms: Option<u16>,
}

/// Every raw CAN frame a source receives, before decoding, in arrival order,
/// including frames the decoder rejects (for `--candump-out`). Turn it on
/// before [`Source::start`] to keep the frames that arrive while a source
/// starts (an SLCAN adapter's first frames).
pub trait CanTap {
    /// Starts keeping every received frame, at most `capacity` between two
    /// drains; beyond that frames are dropped and counted. Calling it again
    /// changes the capacity and keeps what is buffered.
    fn keep_frames(&mut self, capacity: usize);
    /// Moves the frames kept since the last drain into `out`, oldest first.
    fn drain_frames(&mut self, out: &mut Vec<TappedFrame>);
    /// Frames dropped because nobody drained the tap in time.
    fn frames_dropped(&self) -> u64;
}

/// Commands to the board and to the hip drive.
pub trait Control {
    /// A board command (START, STOP, SET_RATE within the ICD's 100–2000 Hz).
    /// CAN sources refuse them as [`ErrorKind::Unsupported`]: on CAN the board
    /// always streams (ICD section 5).
    fn send(&mut self, command: &Command) -> Result<(), SourceError>;
    /// A hip-drive MOTOR_CMD (UART packet 0x20, or the CAN frame of the map).
    fn send_motor(&mut self, command: &MotorCommand) -> Result<(), SourceError>;
}
