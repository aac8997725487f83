//! The board's UART (`serial:PATH`, ICD section 5) as a [`Source`].
//!
//! [`SerialSource`] reads a [`ByteLink`]: a serial port it opens at each
//! [`Source::start`] ([`SerialSource::new`]: exclusively, 8N1, 921600 baud
//! unless told otherwise, with whatever the OS had buffered discarded, so
//! every host receive time is a real one), or a link it is given
//! ([`SerialSource::from_link`], e.g. a [`MemoryLink`](crate::link::MemoryLink)).
//! On start it sends START, since a previous host may have left the board
//! stopped (ICD section 5). It then pushes what arrives through a
//! [`UartDecoder`]: SAMPLE packets become [`SourceEvent::Sample`]s (board
//! time [`Native`](BoardTimeProvenance::Native)) with the link's receive
//! time, STATUS packets [`SourceEvent::Status`], problems (with their byte
//! positions) [`SourceEvent::Problem`] on [`Layer::Uart`], hip-drive feedback
//! [`SourceEvent::MotorFeedback`]. The stream is assumed to start
//! mid-packet: bytes before the first 0x00 are discarded and counted.
//!
//! [`SerialSource::stop`] closes the port **without sending STOP**: the board
//! streams from power-up and the next host sends START anyway, so leaving it
//! streaming is the state the ICD treats as normal. Set
//! [`SerialConfig::stop_on_close`] to send STOP first.
//!
//! A link that fails mid-run (device unplugged, the other end of a
//! pseudo-terminal closed, EOF, any read error other than a timeout) ends the
//! source: a packet it cut short comes out as a `truncated` problem, then
//! `next_event` returns a [`SourceError`] of kind
//! [`ErrorKind::Disconnected`] naming the
//! port, and the same error again on every later call.
//!
//! ```no_run
//! use std::time::Duration;
//! use drivers::transport::SerialSource;
//! use drivers::{Source, SourceEvent};
//!
//! let mut source = SerialSource::from_spec("serial:/dev/ttyUSB0", None)?;
//! source.start()?;
//! while let Some(event) = source.next_event(Duration::from_millis(100))? {
//!     if let SourceEvent::Sample(s) = event {
//!         println!("seq {} at host time {:?} ns", s.raw.seq, s.host_time_ns);
//!     }
//! }
//! println!("{}", source.stats());
//! # Ok::<(), drivers::SourceError>(())
//! ```

use std::collections::VecDeque;
use std::time::Duration;

use super::port::{pump_bytes, ByteFront, Front, Port};
use super::{firmware_string, TransportSpec};
use crate::link::{ByteLink, SerialPortConfig};
use crate::source::{
    BoardStatus, BoardTimeProvenance, Command, Control, ErrorKind, Layer, MotorCommand,
    ProblemEvent, SampleEvent, Source, SourceError, SourceEvent, SourceInfo,
};
use acc8r_proto::icd::{rate_allowed, MAX_RATE_HZ, MIN_RATE_HZ};
use acc8r_proto::stats::DecodeStats;
use acc8r_proto::uart::{self, UartDecoder, UartEvent};

/// Default time allowed for one write (a command) to leave.
pub const DEFAULT_WRITE_TIMEOUT: Duration = Duration::from_millis(500);
/// Bytes read per `read` call at most (shared with the SLCAN source).
pub(crate) const READ_CHUNK: usize = 4096;

/// How the UART source talks to the board.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialConfig {
    /// Send START on [`Source::start`]. Default true (ICD section 5).
    pub send_start: bool,
    /// Send STOP before closing in [`Source::stop`]. Default false.
    pub stop_on_close: bool,
    /// Time allowed for a command to be written.
    pub write_timeout: Duration,
}

impl Default for SerialConfig {
    fn default() -> Self {
        Self {
            send_start: true,
            stop_on_close: false,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
        }
    }
}

/// The UART decoder and its events waiting to be taken.
#[derive(Debug)]
struct UartFront {
    decoder: UartDecoder,
    pending: VecDeque<SourceEvent>,
    status: Option<BoardStatus>,
}

impl UartFront {
    fn new() -> Self {
        Self {
            decoder: UartDecoder::new(),
            pending: VecDeque::new(),
            status: None,
        }
    }
}

impl ByteFront for UartFront {
    fn push(&mut self, bytes: &[u8], t: Option<u64>) {
        let Self {
            decoder,
            pending,
            status,
        } = self;
        decoder.push_with(bytes, &mut |e| uart_event(e, t, pending, status));
    }
}

impl Front for UartFront {
    fn finish(&mut self, t: Option<u64>) {
        let Self {
            decoder,
            pending,
            status,
        } = self;
        decoder.finish_with(&mut |e| uart_event(e, t, pending, status));
    }

    fn pop(&mut self) -> Option<SourceEvent> {
        self.pending.pop_front()
    }
}

fn uart_event(
    e: UartEvent,
    t: Option<u64>,
    pending: &mut VecDeque<SourceEvent>,
    status: &mut Option<BoardStatus>,
) {
    pending.push_back(match e {
        UartEvent::Sample(raw) => SourceEvent::Sample(SampleEvent {
            raw,
            host_time_ns: t,
            board_time: BoardTimeProvenance::Native,
            truth: None,
        }),
        UartEvent::Status(s) => {
            *status = Some(s);
            SourceEvent::Status {
                status: s,
                host_time_ns: t,
            }
        }
        UartEvent::MotorFeedback(feedback) => SourceEvent::MotorFeedback {
            feedback,
            host_time_ns: t,
        },
        UartEvent::MotorCommand(command) => SourceEvent::MotorCommand {
            command,
            host_time_ns: t,
        },
        UartEvent::Command(command) => SourceEvent::Command {
            command,
            host_time_ns: t,
        },
        UartEvent::Problem(problem) => SourceEvent::Problem(ProblemEvent {
            layer: Layer::Uart,
            problem,
            host_time_ns: t,
        }),
    });
}

/// The ACC8-R board over its UART. See the [module docs](self).
#[derive(Debug)]
pub struct SerialSource {
    config: SerialConfig,
    port_config: Option<SerialPortConfig>,
    port: Port<dyn ByteLink>,
    front: UartFront,
    buf: Vec<u8>,
}

impl SerialSource {
    /// A source on the serial port `port`, opened at each [`Source::start`].
    pub fn new(port: SerialPortConfig, config: SerialConfig) -> Self {
        Self::build(Port::serial("serial", &port), Some(port), config)
    }

    /// A source on a link it is given (kept across stop and start); its spec
    /// is `serial:` and the link's name.
    pub fn from_link(link: Box<dyn ByteLink>, config: SerialConfig) -> Self {
        Self::build(Port::on_link("serial", link), None, config)
    }

    fn build(
        port: Port<dyn ByteLink>,
        port_config: Option<SerialPortConfig>,
        config: SerialConfig,
    ) -> Self {
        Self {
            config,
            port_config,
            port,
            front: UartFront::new(),
            buf: vec![0; READ_CHUNK],
        }
    }

    /// A source for `serial:PATH` with the default settings and `baud` (or 921600).
    pub fn from_spec(spec: &str, baud: Option<u32>) -> Result<Self, SourceError> {
        match TransportSpec::parse(spec)? {
            Some(TransportSpec::Serial { path }) => {
                let mut port = SerialPortConfig::new(path);
                if let Some(b) = baud {
                    port.baud = b;
                }
                Ok(Self::new(port, SerialConfig::default()))
            }
            _ => Err(SourceError::new(
                ErrorKind::Config,
                format!("`{spec}` is not a serial source: write `serial:PATH`"),
            )),
        }
    }

    /// How it talks to the board.
    pub fn config(&self) -> &SerialConfig {
        &self.config
    }

    /// The port it opens (`None` for a source on a given link).
    pub fn port_config(&self) -> Option<&SerialPortConfig> {
        self.port_config.as_ref()
    }

    /// The UART decoder's totals (reset by each [`Source::start`]).
    pub fn stats(&self) -> &DecodeStats {
        self.front.decoder.stats()
    }

    /// The latest STATUS the board sent, if any.
    pub fn last_status(&self) -> Option<BoardStatus> {
        self.front.status
    }

    fn write_command(&mut self, command: &Command) -> Result<(), SourceError> {
        let mut bytes = Vec::with_capacity(8);
        uart::encode_command(command, &mut bytes);
        let what = match command {
            Command::Start => "START",
            Command::Stop => "STOP",
            Command::SetRate { .. } => "SET_RATE",
        };
        self.port.write(&bytes, what, self.config.write_timeout)
    }
}

impl Control for SerialSource {
    /// START, STOP and SET_RATE (100–2000 Hz), encoded as ICD packets.
    fn send(&mut self, command: &Command) -> Result<(), SourceError> {
        self.port.link()?;
        if let Command::SetRate { fs_hz } = command {
            if !rate_allowed(*fs_hz) {
                return Err(SourceError::new(
                    ErrorKind::Config,
                    format!("SET_RATE {fs_hz} Hz: the board takes {MIN_RATE_HZ} to {MAX_RATE_HZ} Hz (ICD section 1)"),
                ));
            }
        }
        self.write_command(command)
    }

    /// A hip-drive MOTOR_CMD (UART packet type 0x20).
    fn send_motor(&mut self, command: &MotorCommand) -> Result<(), SourceError> {
        let mut bytes = Vec::with_capacity(16);
        uart::encode_motor_command(command, &mut bytes);
        self.port
            .write(&bytes, "MOTOR_CMD", self.config.write_timeout)
    }
}

impl Source for SerialSource {
    /// Opens the port (again, after a stop or a failure), resets the decoder
    /// and its totals, and sends START unless configured not to.
    fn start(&mut self) -> Result<(), SourceError> {
        self.front = UartFront::new();
        self.port.start()?;
        if self.config.send_start {
            self.write_command(&Command::Start)?;
        }
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        pump_bytes(&mut self.port, &mut self.front, &mut self.buf, timeout)
    }

    /// Closes the port (sending STOP first only with
    /// [`SerialConfig::stop_on_close`]). Stopping a closed or failed source is
    /// not an error.
    fn stop(&mut self) -> Result<(), SourceError> {
        let result = if self.config.stop_on_close && self.port.is_open() {
            self.write_command(&Command::Stop)
        } else {
            Ok(())
        };
        self.port.stop();
        result
    }

    fn info(&self) -> SourceInfo {
        let status = self.front.status;
        let mut details = Vec::new();
        if let Some(p) = &self.port_config {
            details.push(("baud".into(), p.baud.to_string()));
            details.push(("framing".into(), "8N1".into()));
        }
        details.push(("send_start".into(), self.config.send_start.to_string()));
        SourceInfo {
            backend: "serial".into(),
            spec: self.port.spec().to_owned(),
            port: Some(self.port.spec()["serial:".len()..].to_owned()),
            firmware: status.as_ref().map(firmware_string),
            sample_rate_hz: status.map(|s| f64::from(s.fs_hz)),
            phases: Vec::new(),
            details,
        }
    }

    /// One layer, `uart`.
    fn decode_stats(&self) -> Vec<(Layer, DecodeStats)> {
        vec![(Layer::Uart, *self.front.decoder.stats())]
    }

    fn control(&mut self) -> Option<&mut dyn Control> {
        Some(self)
    }
}
