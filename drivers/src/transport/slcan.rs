//! The board's CAN frames through a serial SLCAN (Lawicel) adapter
//! (`slcan:PATH`) as a [`Source`].
//!
//! # Setup
//!
//! [`SlcanSource::start`] opens the adapter's serial port (exclusively, 8N1,
//! 921600 baud unless told otherwise; CDC-ACM adapters ignore the baud),
//! discards what the OS had buffered, and sends, waiting up to
//! [`SlcanConfig::reply_timeout`] for each reply:
//!
//! 1. `C\r`: close the channel, in case a previous program left it open. Any
//!    reply, a refusal (BELL, which adapters send when the channel was already
//!    closed) or none is accepted.
//! 2. `Sn\r`: the bus bit rate ([`SlcanConfig::bitrate`], `S8` = 1 Mbit/s by
//!    default). A refusal or no reply is an error.
//! 3. `Z1\r` or `Z0\r` only if [`SlcanConfig::timestamps`] asks for it; a
//!    refusal is accepted (not every adapter has timestamps) and noted in
//!    [`SourceInfo::details`].
//! 4. `O\r`: open the channel. A refusal is an error; no reply is accepted
//!    only if frames arrive instead.
//!
//! Adapters acknowledge differently: an empty line (`\r`), or `z\r` / `Z\r`
//! (as for a transmitted frame). Any of them counts as accepted. The replies to
//! steps 1–3 go through a separate line decoder, so a refused `C` is not
//! counted as a problem of the run; from `O` on, one [`SlcanDecoder`] reads the
//! stream, counting BELL replies (the adapter refusing a frame the host sent)
//! as `adapter_error`.
//!
//! # Running
//!
//! Received frames go, with the host receive time of the `read` that brought
//! them, to an optional raw-frame tap ([`FrameTap`]) and to a [`CanDecoder`](acc8r_proto::can::CanDecoder)
//! with [`CanLayout::acc8r`] by default. The adapter's own timestamps, when on,
//! are passed to the tap only (they wrap every minute). [`Source::stop`] sends
//! `C\r` and closes the port.
//!
//! The serial link must carry about 22 bytes per frame, 3 frames per sample:
//! 33 kB/s at 500 Hz, so 921600 baud suffices up to about 1400 Hz.

use std::io::{self, Read};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use super::serial::{is_timeout, open_port, port_failure, write_all, DEFAULT_WRITE_TIMEOUT};
use super::{
    deadline_after, default_layout, host_time_ns, not_started, CanFrameSink, CanFront, Layer,
    TransportEvent, TransportSpec,
};
use crate::source::{Command, ErrorKind, Source, SourceError, SourceEvent, SourceInfo};
use acc8r_proto::can::{CanConfig, CanEncoder, CanLayout};
use acc8r_proto::frame::CanFrame;
use acc8r_proto::icd::MotorCommand;
use acc8r_proto::slcan::{self as codec, Bitrate, SlcanDecoder, SlcanEvent};
use acc8r_proto::stats::DecodeStats;

/// Default baud rate of the serial link to the adapter.
pub const DEFAULT_SERIAL_BAUD: u32 = 921_600;
/// Default time to wait for the adapter's reply to a setup command.
pub const DEFAULT_REPLY_TIMEOUT: Duration = Duration::from_millis(500);
/// Bytes read per `read` call at most.
const READ_CHUNK: usize = 4096;

/// How to open an SLCAN adapter.
#[derive(Debug, Clone, PartialEq)]
pub struct SlcanConfig {
    /// The adapter's serial device, e.g. `/dev/ttyACM0` or `COM4`.
    pub path: String,
    /// Baud rate of the serial link (ignored by CDC-ACM adapters). Default 921600.
    pub serial_baud: u32,
    /// CAN bus bit rate. Default `S8`, 1 Mbit/s (ICD section 1).
    pub bitrate: Bitrate,
    /// `Some(true)` sends `Z1` (adapter timestamps on), `Some(false)` `Z0`,
    /// `None` (default) neither.
    pub timestamps: Option<bool>,
    /// How long to wait for each setup reply. Default 500 ms.
    pub reply_timeout: Duration,
    /// Time allowed for one write.
    pub write_timeout: Duration,
    /// Open the serial port exclusively. Default true.
    pub exclusive: bool,
    /// The frame map. Default [`CanLayout::acc8r`].
    pub layout: CanLayout,
    /// CAN decoder settings.
    pub can_config: CanConfig,
}

impl SlcanConfig {
    /// The defaults for `path` with the ICD's frame map.
    pub fn new(path: impl Into<String>) -> Result<Self, SourceError> {
        Ok(Self::with_layout(path, default_layout()?))
    }

    /// The defaults for `path` with another frame map.
    pub fn with_layout(path: impl Into<String>, layout: CanLayout) -> Self {
        Self {
            path: path.into(),
            serial_baud: DEFAULT_SERIAL_BAUD,
            bitrate: Bitrate::S8,
            timestamps: None,
            reply_timeout: DEFAULT_REPLY_TIMEOUT,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
            exclusive: true,
            layout,
            can_config: CanConfig::default(),
        }
    }

    /// Sets the bus bit rate in bit/s: one of SLCAN's 10k, 20k, 50k, 100k,
    /// 125k, 250k, 500k, 800k, 1M.
    pub fn set_bitrate_bps(&mut self, bps: u32) -> Result<(), SourceError> {
        self.bitrate = Bitrate::from_bps(bps).ok_or_else(|| {
            SourceError::new(
                ErrorKind::Config,
                format!(
                    "CAN bit rate {bps} bit/s: an SLCAN adapter takes 10000, 20000, 50000, 100000, 125000, 250000, 500000, 800000 or 1000000"
                ),
            )
        })?;
        Ok(())
    }
}

/// How the adapter answered a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reply {
    Accepted,
    Refused,
}

/// The board's CAN stream through an SLCAN adapter. See the [module docs](self).
pub struct SlcanSource {
    config: SlcanConfig,
    spec: String,
    port: Option<Box<dyn SerialPort>>,
    lines: SlcanDecoder,
    front: CanFront,
    encoder: CanEncoder,
    failed: Option<SourceError>,
    buf: Vec<u8>,
    /// Set while waiting for the reply to `O`.
    ack: Option<Option<Reply>>,
    frames_seen: u64,
    notes: Vec<(String, String)>,
}

impl std::fmt::Debug for SlcanSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SlcanSource")
            .field("path", &self.config.path)
            .field("bitrate", &self.config.bitrate)
            .field("open", &self.port.is_some())
            .field("line_stats", self.lines.stats())
            .field("stats", self.front.decoder.stats())
            .field("tap", &self.front.tap)
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl SlcanSource {
    /// A source for `config`, not yet opened (see [`Source::start`]).
    pub fn new(config: SlcanConfig) -> Result<Self, SourceError> {
        let spec = format!("slcan:{}", config.path);
        let front = CanFront::new(config.layout.clone(), config.can_config)?;
        let encoder = CanEncoder::new(config.layout.clone());
        Ok(Self {
            config,
            spec,
            port: None,
            lines: SlcanDecoder::at_line_boundary(),
            front,
            encoder,
            failed: None,
            buf: vec![0; READ_CHUNK],
            ack: None,
            frames_seen: 0,
            notes: Vec::new(),
        })
    }

    /// A source for `slcan:PATH` with the defaults and a bus bit rate in bit/s
    /// (`None`: 1 Mbit/s).
    pub fn from_spec(spec: &str, bitrate_bps: Option<u32>) -> Result<Self, SourceError> {
        match TransportSpec::parse(spec)? {
            Some(TransportSpec::Slcan { path }) => {
                let mut config = SlcanConfig::new(path)?;
                if let Some(bps) = bitrate_bps {
                    config.set_bitrate_bps(bps)?;
                }
                Self::new(config)
            }
            _ => Err(SourceError::new(
                ErrorKind::Config,
                format!("`{spec}` is not an SLCAN source: write `slcan:PATH`"),
            )),
        }
    }

    /// The settings.
    pub fn config(&self) -> &SlcanConfig {
        &self.config
    }

    /// The CAN sample assembler's totals (positions are frame indices; reset
    /// by each [`Source::start`]).
    pub fn stats(&self) -> &DecodeStats {
        self.front.decoder.stats()
    }

    /// The SLCAN line codec's totals from `O` on (positions are byte offsets
    /// from the first byte after `O` was sent): bad lines, `adapter_error`
    /// for each BELL.
    pub fn line_stats(&self) -> &DecodeStats {
        self.lines.stats()
    }

    crate::transport::can_front_accessors!();

    /// Sends a hip-drive MOTOR_CMD, laid out by the frame map.
    pub fn send_motor_command(&mut self, command: &MotorCommand) -> Result<(), SourceError> {
        let frame = self.encoder.encode_motor_command(command).map_err(|e| {
            SourceError::new(ErrorKind::Config, format!("{}: MOTOR_CMD: {e}", self.spec))
        })?;
        self.send_frame(&frame)
    }

    fn write(&mut self, bytes: &[u8], what: &str) -> Result<(), SourceError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let path = &self.config.path;
        let Some(port) = self.port.as_mut() else {
            return Err(not_started(&self.spec));
        };
        match write_all(port.as_mut(), bytes, self.config.write_timeout) {
            Ok(()) => Ok(()),
            Err(e) if is_timeout(&e) => Err(SourceError::new(
                ErrorKind::Timeout,
                format!(
                    "SLCAN adapter {path}: {what} was not sent within {:?}",
                    self.config.write_timeout
                ),
            )),
            Err(e) => Err(self.fail(port_failure(path, &format!("writing {what}"), &e))),
        }
    }

    fn fail(&mut self, error: SourceError) -> SourceError {
        self.port = None;
        let now = host_time_ns();
        self.push_lines(None, now);
        self.front.finish(now);
        self.failed = Some(error.clone());
        error
    }

    /// Feeds `self.buf[..n]` (or, with `None`, the end of the stream) to the
    /// line decoder and on to the CAN front.
    fn push_lines(&mut self, n: Option<usize>, now: u64) {
        let Self {
            lines,
            front,
            buf,
            ack,
            frames_seen,
            ..
        } = self;
        let mut handle = |e: SlcanEvent| match e {
            SlcanEvent::Frame {
                frame,
                timestamp_ms,
            } => {
                *frames_seen += 1;
                front.push(&frame, now, timestamp_ms);
            }
            SlcanEvent::Accepted | SlcanEvent::Transmitted { .. } => {
                if let Some(slot @ None) = ack {
                    *slot = Some(Reply::Accepted);
                }
            }
            SlcanEvent::Refused => {
                if let Some(slot @ None) = ack {
                    *slot = Some(Reply::Refused);
                }
            }
            SlcanEvent::Reply(r) => front.side.push(TransportEvent::AdapterReply {
                line: r.as_str().to_string(),
                host_time_ns: now,
            }),
            SlcanEvent::Problem(problem) => front.side.push(TransportEvent::Problem {
                layer: Layer::Slcan,
                problem,
                host_time_ns: now,
            }),
        };
        match n {
            Some(n) => lines.push_with(&buf[..n], &mut handle),
            None => lines.finish_with(&mut handle),
        }
    }

    /// Reads once (at most `timeout`) into the running decoders. `Ok(false)`
    /// on a timeout.
    fn read_once(&mut self, timeout: Duration) -> Result<bool, SourceError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let path = &self.config.path;
        let Some(port) = self.port.as_mut() else {
            return Err(not_started(&self.spec));
        };
        let result = port
            .set_timeout(timeout)
            .map_err(io::Error::from)
            .and_then(|()| port.read(&mut self.buf));
        match result {
            Ok(0) => {
                let e = io::Error::new(io::ErrorKind::UnexpectedEof, "end of file");
                Err(self.fail(port_failure(path, "reading", &e)))
            }
            Ok(n) => {
                let now = host_time_ns();
                self.push_lines(Some(n), now);
                Ok(true)
            }
            Err(e) if is_timeout(&e) || e.kind() == io::ErrorKind::Interrupted => Ok(false),
            Err(e) => Err(self.fail(port_failure(path, "reading", &e))),
        }
    }

    /// Sends a setup command and waits for its reply through `setup`, a line
    /// decoder of its own. `None` when nothing answered in time.
    fn setup_command(
        &mut self,
        setup: &mut SlcanDecoder,
        command: &[u8],
    ) -> Result<Option<Reply>, SourceError> {
        let what =
            String::from_utf8_lossy(command.strip_suffix(b"\r").unwrap_or(command)).into_owned();
        self.write(command, &what)?;
        let deadline = deadline_after(self.config.reply_timeout);
        let path = self.config.path.clone();
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            let Some(port) = self.port.as_mut() else {
                return Err(not_started(&self.spec));
            };
            let result = port
                .set_timeout(remaining)
                .map_err(io::Error::from)
                .and_then(|()| port.read(&mut self.buf));
            let n = match result {
                Ok(0) => {
                    let e = io::Error::new(io::ErrorKind::UnexpectedEof, "end of file");
                    return Err(self.fail(port_failure(
                        &path,
                        &format!("waiting for the reply to {what}"),
                        &e,
                    )));
                }
                Ok(n) => n,
                Err(e) if is_timeout(&e) || e.kind() == io::ErrorKind::Interrupted => 0,
                Err(e) => {
                    return Err(self.fail(port_failure(
                        &path,
                        &format!("waiting for the reply to {what}"),
                        &e,
                    )))
                }
            };
            let mut reply = None;
            setup.push_with(&self.buf[..n], &mut |e| match e {
                SlcanEvent::Accepted | SlcanEvent::Transmitted { .. } => {
                    reply = reply.or(Some(Reply::Accepted))
                }
                SlcanEvent::Refused => reply = reply.or(Some(Reply::Refused)),
                _ => {}
            });
            if reply.is_some() {
                return Ok(reply);
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    fn setup(&mut self) -> Result<(), SourceError> {
        let path = self.config.path.clone();
        let mut setup = SlcanDecoder::at_line_boundary();
        let close = self.setup_command(&mut setup, codec::CLOSE)?;
        self.notes.push((
            "close_reply".into(),
            match close {
                Some(Reply::Accepted) => "accepted",
                Some(Reply::Refused) => "refused (the channel was closed)",
                None => "none",
            }
            .into(),
        ));
        let bitrate = self.config.bitrate;
        let what = format!("S{}", bitrate as u8);
        match self.setup_command(&mut setup, &bitrate.command())? {
            Some(Reply::Accepted) => {}
            Some(Reply::Refused) => {
                return Err(SourceError::new(
                    ErrorKind::Config,
                    format!(
                        "SLCAN adapter {path} refused {what} ({} bit/s): is the channel held open by another program, or is that bit rate unsupported?",
                        bitrate.bps()
                    ),
                ))
            }
            None => {
                return Err(SourceError::new(
                    ErrorKind::Timeout,
                    format!(
                        "SLCAN adapter {path} did not answer {what} within {:?}: is it an SLCAN adapter, at {} baud?",
                        self.config.reply_timeout, self.config.serial_baud
                    ),
                ))
            }
        }
        if let Some(on) = self.config.timestamps {
            let command = if on {
                codec::TIMESTAMPS_ON
            } else {
                codec::TIMESTAMPS_OFF
            };
            let reply = self.setup_command(&mut setup, command)?;
            self.notes.push((
                "timestamps".into(),
                match (on, reply) {
                    (true, Some(Reply::Accepted)) => "on",
                    (false, Some(Reply::Accepted)) => "off",
                    (_, Some(Reply::Refused)) => "refused by the adapter",
                    (_, None) => "no reply",
                }
                .into(),
            ));
        }
        // From `O` on, the running decoder reads the stream; the adapter's
        // channel is closed, so nothing is in flight and it starts on a line.
        self.lines = SlcanDecoder::at_line_boundary();
        self.ack = Some(None);
        self.frames_seen = 0;
        self.write(codec::OPEN, "O")?;
        let deadline = deadline_after(self.config.reply_timeout);
        while matches!(self.ack, Some(None)) {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                break;
            }
            self.read_once(remaining)?;
        }
        let reply = self.ack.take().flatten();
        match reply {
            Some(Reply::Accepted) => Ok(()),
            None if self.frames_seen > 0 => Ok(()),
            Some(Reply::Refused) => Err(SourceError::new(
                ErrorKind::Config,
                format!("SLCAN adapter {path} refused O (open the channel): was the bit rate accepted, and is the channel not already open?"),
            )),
            None => Err(SourceError::new(
                ErrorKind::Timeout,
                format!(
                    "SLCAN adapter {path} did not answer O (open the channel) within {:?}",
                    self.config.reply_timeout
                ),
            )),
        }
    }
}

impl CanFrameSink for SlcanSource {
    /// Writes the frame as an SLCAN `t`/`T`/`r`/`R` line. The adapter's
    /// acknowledgement arrives later and is not waited for; a refusal (BELL)
    /// is counted as `adapter_error` in [`SlcanSource::line_stats`].
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        let mut line = Vec::with_capacity(32);
        codec::encode_frame(frame, None, &mut line)
            .map_err(|e| SourceError::new(ErrorKind::Unsupported, format!("{}: {e}", self.spec)))?;
        self.write(&line, "a frame")
    }
}

impl Source for SlcanSource {
    /// Opens the port, runs the setup of the [module docs](self) and resets
    /// the decoders and their totals. On a setup failure the port is closed.
    fn start(&mut self) -> Result<(), SourceError> {
        self.port = None;
        self.failed = None;
        self.ack = None;
        self.notes.clear();
        self.lines = SlcanDecoder::at_line_boundary();
        self.front.reset()?;
        let port = open_port(
            &self.config.path,
            self.config.serial_baud,
            self.config.exclusive,
            true,
        )?;
        self.port = Some(port);
        match self.setup() {
            Ok(()) => Ok(()),
            Err(e) => {
                self.port = None;
                self.ack = None;
                Err(e)
            }
        }
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        let deadline = deadline_after(timeout);
        loop {
            if let Some(e) = self.front.pending.pop_front() {
                return Ok(Some(e));
            }
            let remaining = deadline.saturating_duration_since(Instant::now());
            self.read_once(remaining)?;
            if self.front.pending.is_empty() && Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Sends `C\r` (close the channel) and closes the port. Stopping a closed
    /// or failed source is not an error.
    fn stop(&mut self) -> Result<(), SourceError> {
        let result = if self.port.is_some() && self.failed.is_none() {
            self.write(codec::CLOSE, "C")
        } else {
            Ok(())
        };
        self.port = None;
        self.front.pending.clear();
        result
    }

    fn info(&self) -> SourceInfo {
        let mut info = SourceInfo {
            backend: "slcan".into(),
            spec: self.spec.clone(),
            port: Some(self.config.path.clone()),
            details: vec![
                ("serial_baud".into(), self.config.serial_baud.to_string()),
                (
                    "can_bitrate_bps".into(),
                    self.config.bitrate.bps().to_string(),
                ),
            ],
            ..SourceInfo::default()
        };
        info.details.extend(self.notes.iter().cloned());
        self.front.describe(&mut info);
        info
    }

    /// Two layers: `slcan` (the line codec) and `can` (the sample assembler).
    fn decode_stats(&self) -> Vec<(String, DecodeStats)> {
        vec![
            ("slcan".to_string(), *self.lines.stats()),
            ("can".to_string(), *self.front.decoder.stats()),
        ]
    }

    /// Keeps every received frame (up to [`DEFAULT_TAP_CAPACITY`](super::DEFAULT_TAP_CAPACITY)
    /// between drains; beyond that they are dropped and counted in
    /// `tapped_frames_dropped`). Replaces a callback tap.
    fn tap_can_frames(&mut self) -> bool {
        self.front.tap_can_frames()
    }

    fn drain_can_frames(&mut self, out: &mut Vec<(Option<u64>, CanFrame)>) {
        self.front.drain_can_frames(out);
    }

    /// Always `Unsupported`: START, STOP and SET_RATE are UART packets; on CAN
    /// the board always streams (ICD section 5).
    fn send(&mut self, command: &Command) -> Result<(), SourceError> {
        Err(SourceError::new(
            ErrorKind::Unsupported,
            format!(
                "{}: {command:?} is a UART command; on CAN the board always streams at the rate it was set to (ICD section 5)",
                self.spec
            ),
        ))
    }
}
