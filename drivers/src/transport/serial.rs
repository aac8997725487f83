//! The board's UART (`serial:PATH`, ICD section 5) as a [`Source`].
//!
//! [`SerialSource`] opens the port with `serialport` (exclusively, 8N1,
//! 921600 baud unless told otherwise), discards whatever the OS had buffered
//! before the open (so every host receive time is a real one), and sends
//! START, since a previous host may have left the board stopped (ICD
//! section 5). It then reads what arrives with the caller's timeout and pushes
//! the bytes through a [`UartDecoder`]: SAMPLE packets become
//! [`SourceEvent::Sample`]s with the host receive time, STATUS packets
//! [`SourceEvent::Status`]; everything else (problems with their positions,
//! hip-drive feedback) goes to the side-event queue. The stream is assumed to
//! start mid-packet: bytes before the first 0x00 are discarded and counted.
//!
//! [`SerialSource::stop`] closes the port **without sending STOP**: the board
//! streams from power-up and the next host sends START anyway, so leaving it
//! streaming is the state the ICD treats as normal. Set
//! [`SerialConfig::stop_on_close`] to send STOP first.
//!
//! A port that fails mid-run (device unplugged, the other end of a
//! pseudo-terminal closed, EOF, any read error other than a timeout) closes
//! the source: `next_event` returns a [`SourceError`] of kind
//! [`ErrorKind::Disconnected`] naming the port, then the same error again.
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
use std::io::{self, Read};
use std::time::{Duration, Instant};

use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits};

use super::{
    deadline_after, firmware_string, host_time_ns, not_started, Layer, SideQueue, TransportEvent,
    TransportSpec,
};
use crate::source::{
    BoardStatus, Command, ErrorKind, SampleEvent, Source, SourceError, SourceEvent, SourceInfo,
};
use acc8r_proto::icd::MotorCommand;
use acc8r_proto::stats::DecodeStats;
use acc8r_proto::uart::{self, UartDecoder, UartEvent};

/// The ICD's default UART baud rate.
pub const DEFAULT_BAUD: u32 = 921_600;
/// Default time allowed for one write (a command) to leave.
pub const DEFAULT_WRITE_TIMEOUT: Duration = Duration::from_millis(500);
/// Bytes read per `read` call at most.
const READ_CHUNK: usize = 4096;

/// How to open the board's UART.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialConfig {
    /// Device path, e.g. `/dev/ttyUSB0` or `COM3`.
    pub path: String,
    /// Baud rate (8N1, no flow control). Default 921600.
    pub baud: u32,
    /// Open the port exclusively (`TIOCEXCL` and `flock` on Unix), so a second
    /// program cannot read half the stream. Default true.
    pub exclusive: bool,
    /// Send START right after opening. Default true (ICD section 5).
    pub send_start: bool,
    /// Send STOP before closing in [`Source::stop`]. Default false.
    pub stop_on_close: bool,
    /// Discard bytes the OS buffered before the open. Default true.
    pub clear_input_on_open: bool,
    /// Time allowed for a command to be written.
    pub write_timeout: Duration,
}

impl SerialConfig {
    /// The defaults for `path`.
    pub fn new(path: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            baud: DEFAULT_BAUD,
            exclusive: true,
            send_start: true,
            stop_on_close: false,
            clear_input_on_open: true,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
        }
    }
}

/// The ACC8-R board over its UART. See the [module docs](self).
pub struct SerialSource {
    config: SerialConfig,
    spec: String,
    port: Option<Box<dyn SerialPort>>,
    decoder: UartDecoder,
    pending: VecDeque<SourceEvent>,
    side: SideQueue,
    status: Option<BoardStatus>,
    failed: Option<SourceError>,
    buf: Vec<u8>,
}

impl std::fmt::Debug for SerialSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialSource")
            .field("config", &self.config)
            .field("open", &self.port.is_some())
            .field("stats", self.decoder.stats())
            .field("pending", &self.pending.len())
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl SerialSource {
    /// A source for `config`, not yet opened (see [`Source::start`]).
    pub fn new(config: SerialConfig) -> Self {
        let spec = format!("serial:{}", config.path);
        Self {
            config,
            spec,
            port: None,
            decoder: UartDecoder::new(),
            pending: VecDeque::new(),
            side: SideQueue::default(),
            status: None,
            failed: None,
            buf: vec![0; READ_CHUNK],
        }
    }

    /// A source for `serial:PATH` with the default settings and `baud` (or 921600).
    pub fn from_spec(spec: &str, baud: Option<u32>) -> Result<Self, SourceError> {
        match TransportSpec::parse(spec)? {
            Some(TransportSpec::Serial { path }) => {
                let mut config = SerialConfig::new(path);
                if let Some(b) = baud {
                    config.baud = b;
                }
                Ok(Self::new(config))
            }
            _ => Err(SourceError::new(
                ErrorKind::Config,
                format!("`{spec}` is not a serial source: write `serial:PATH`"),
            )),
        }
    }

    /// The settings.
    pub fn config(&self) -> &SerialConfig {
        &self.config
    }

    /// The UART decoder's totals (reset by each [`Source::start`]).
    pub fn stats(&self) -> &DecodeStats {
        self.decoder.stats()
    }

    /// Takes the queued side events (problems, hip-drive feedback), oldest first.
    pub fn drain_side_events(&mut self) -> Vec<TransportEvent> {
        self.side.drain()
    }

    /// Side events dropped because the queue was full.
    pub fn side_events_dropped(&self) -> u64 {
        self.side.dropped()
    }

    /// Changes the side-event queue's capacity.
    pub fn set_side_event_capacity(&mut self, capacity: usize) {
        self.side.set_capacity(capacity);
    }

    /// The latest STATUS the board sent, if any.
    pub fn last_status(&self) -> Option<BoardStatus> {
        self.status
    }

    /// Sends a hip-drive MOTOR_CMD (UART packet type 0x20).
    pub fn send_motor_command(&mut self, command: &MotorCommand) -> Result<(), SourceError> {
        let mut bytes = Vec::with_capacity(16);
        uart::encode_motor_command(command, &mut bytes);
        self.write(&bytes, "MOTOR_CMD")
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
                    "serial port {path}: {what} was not sent within {:?}: is hardware flow control holding the line?",
                    self.config.write_timeout
                ),
            )),
            Err(e) => Err(self.fail(port_failure(path, &format!("writing {what}"), &e))),
        }
    }

    /// Closes the port after a failure and remembers the error.
    fn fail(&mut self, error: SourceError) -> SourceError {
        self.port = None;
        let now = host_time_ns();
        let Self {
            decoder,
            pending,
            side,
            status,
            ..
        } = self;
        decoder.finish_with(&mut |e| handle_uart_event(e, now, pending, side, status));
        // `finish` yields only problems (a packet cut off by the failure is
        // counted as truncated); samples already decoded were whole and are
        // still handed out before the error.
        self.failed = Some(error.clone());
        error
    }

    fn push_bytes(&mut self, n: usize, now: u64) {
        let Self {
            decoder,
            pending,
            side,
            status,
            buf,
            ..
        } = self;
        decoder.push_with(&buf[..n], &mut |e| {
            handle_uart_event(e, now, pending, side, status)
        });
    }
}

fn handle_uart_event(
    e: UartEvent,
    now: u64,
    pending: &mut VecDeque<SourceEvent>,
    side: &mut SideQueue,
    status: &mut Option<BoardStatus>,
) {
    match e {
        UartEvent::Sample(raw) => pending.push_back(SourceEvent::Sample(SampleEvent {
            raw,
            host_time_ns: Some(now),
            truth: None,
        })),
        UartEvent::Status(s) => {
            *status = Some(s);
            pending.push_back(SourceEvent::Status(s));
        }
        UartEvent::MotorFeedback(feedback) => side.push(TransportEvent::MotorFeedback {
            feedback,
            host_time_ns: now,
        }),
        UartEvent::MotorCommand(command) => side.push(TransportEvent::MotorCommand {
            command,
            host_time_ns: now,
        }),
        // A board never sends START/STOP/SET_RATE; a looped-back line would.
        UartEvent::Command(_) => {}
        UartEvent::Problem(problem) => side.push(TransportEvent::Problem {
            layer: Layer::Uart,
            problem,
            host_time_ns: now,
        }),
    }
}

impl Source for SerialSource {
    /// Opens the port (again, after a stop or a failure), resets the decoder
    /// and its totals, and sends START unless configured not to.
    fn start(&mut self) -> Result<(), SourceError> {
        self.port = None;
        self.failed = None;
        self.pending.clear();
        self.status = None;
        self.decoder = UartDecoder::new();
        let port = open_port(
            &self.config.path,
            self.config.baud,
            self.config.exclusive,
            self.config.clear_input_on_open,
        )?;
        self.port = Some(port);
        if self.config.send_start {
            let mut bytes = Vec::with_capacity(8);
            uart::encode_command(&Command::Start, &mut bytes);
            self.write(&bytes, "START")?;
        }
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        let deadline = deadline_after(timeout);
        loop {
            if let Some(e) = self.pending.pop_front() {
                return Ok(Some(e));
            }
            if let Some(e) = &self.failed {
                return Err(e.clone());
            }
            let remaining = deadline.saturating_duration_since(Instant::now());
            let path = &self.config.path;
            let Some(port) = self.port.as_mut() else {
                return Err(not_started(&self.spec));
            };
            let result = port
                .set_timeout(remaining)
                .map_err(io::Error::from)
                .and_then(|()| port.read(&mut self.buf));
            match result {
                Ok(0) => {
                    let e = io::Error::new(io::ErrorKind::UnexpectedEof, "end of file");
                    return Err(self.fail(port_failure(path, "reading", &e)));
                }
                Ok(n) => {
                    let now = host_time_ns();
                    self.push_bytes(n, now);
                }
                Err(e) if is_timeout(&e) => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.fail(port_failure(path, "reading", &e))),
            }
            if self.pending.is_empty() && Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Closes the port (sending STOP first only with
    /// [`SerialConfig::stop_on_close`]). Stopping a closed or failed source is
    /// not an error.
    fn stop(&mut self) -> Result<(), SourceError> {
        let mut result = Ok(());
        if self.config.stop_on_close && self.port.is_some() && self.failed.is_none() {
            let mut bytes = Vec::with_capacity(8);
            uart::encode_command(&Command::Stop, &mut bytes);
            result = self.write(&bytes, "STOP");
        }
        self.port = None;
        self.pending.clear();
        result
    }

    fn info(&self) -> SourceInfo {
        SourceInfo {
            backend: "serial".into(),
            spec: self.spec.clone(),
            port: Some(self.config.path.clone()),
            firmware: self.status.as_ref().map(firmware_string),
            sample_rate_hz: self.status.map(|s| f64::from(s.fs_hz)),
            phases: Vec::new(),
            details: vec![
                ("baud".into(), self.config.baud.to_string()),
                ("framing".into(), "8N1".into()),
                ("send_start".into(), self.config.send_start.to_string()),
            ],
        }
    }

    /// One layer, `uart`.
    fn decode_stats(&self) -> Vec<(String, DecodeStats)> {
        vec![("uart".to_string(), *self.decoder.stats())]
    }

    /// START, STOP and SET_RATE (100–2000 Hz), encoded as ICD packets.
    fn send(&mut self, command: &Command) -> Result<(), SourceError> {
        if let Command::SetRate { fs_hz } = command {
            if !(100..=2000).contains(fs_hz) {
                return Err(SourceError::new(
                    ErrorKind::Config,
                    format!("SET_RATE {fs_hz} Hz: the board takes 100 to 2000 Hz (ICD section 1)"),
                ));
            }
        }
        let mut bytes = Vec::with_capacity(8);
        uart::encode_command(command, &mut bytes);
        let what = match command {
            Command::Start => "START",
            Command::Stop => "STOP",
            Command::SetRate { .. } => "SET_RATE",
        };
        self.write(&bytes, what)
    }
}

// ---------------------------------------------------------------------------
// Helpers shared with the SLCAN source.

/// Opens `path` as 8N1 without flow control; errors say what to check.
pub(crate) fn open_port(
    path: &str,
    baud: u32,
    exclusive: bool,
    clear_input: bool,
) -> Result<Box<dyn SerialPort>, SourceError> {
    let port = serialport::new(path, baud)
        .data_bits(DataBits::Eight)
        .parity(Parity::None)
        .stop_bits(StopBits::One)
        .flow_control(FlowControl::None)
        .timeout(Duration::from_millis(10))
        .exclusive(exclusive)
        .open()
        .map_err(|e| open_failure(path, baud, &e))?;
    if clear_input {
        port.clear(ClearBuffer::Input).map_err(|e| {
            SourceError::new(
                ErrorKind::Io,
                format!("serial port {path}: cannot discard its input buffer: {e}"),
            )
        })?;
    }
    Ok(port)
}

fn open_failure(path: &str, baud: u32, e: &serialport::Error) -> SourceError {
    use serialport::ErrorKind as K;
    let busy = {
        let d = e.description.to_ascii_lowercase();
        d.contains("lock") || d.contains("busy")
    };
    let (kind, hint) = match e.kind() {
        K::NoDevice if busy => (
            ErrorKind::Io,
            "another program holds the port (it is opened exclusively): close it (`fuser -v PATH` shows which)",
        ),
        K::NoDevice => (
            ErrorKind::Disconnected,
            "is the device plugged in, and is no other program holding it? (the port is opened exclusively)",
        ),
        K::InvalidInput => (ErrorKind::Config, "check the path and the baud rate"),
        K::Io(io::ErrorKind::NotFound) => (
            ErrorKind::Disconnected,
            "no such device: check the path (`ls /dev/tty*`) and that the device is plugged in",
        ),
        K::Io(io::ErrorKind::PermissionDenied) => (
            ErrorKind::Io,
            "permission denied: add yourself to the `dialout` group (or the port's group) and log in again",
        ),
        _ => (
            ErrorKind::Io,
            "check the path, that no other program holds the port, and the baud rate",
        ),
    };
    let hint = hint.replace("PATH", path);
    SourceError::new(
        kind,
        format!("cannot open serial port {path} at {baud} baud: {e}; {hint}"),
    )
}

/// A read or write error on an open port: it is closed for good.
pub(crate) fn port_failure(path: &str, doing: &str, e: &io::Error) -> SourceError {
    SourceError::new(
        ErrorKind::Disconnected,
        format!(
            "serial port {path} disconnected while {doing}: {e}; was the device unplugged or the other end closed? check the cable (and `dmesg`), then start again"
        ),
    )
}

/// A read or write that ran out of time: not an error.
pub(crate) fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
    )
}

/// Writes all of `bytes` within `timeout` and waits until they are sent.
pub(crate) fn write_all(
    port: &mut dyn SerialPort,
    bytes: &[u8],
    timeout: Duration,
) -> io::Result<()> {
    port.set_timeout(timeout).map_err(io::Error::from)?;
    let deadline = deadline_after(timeout);
    let mut rest = bytes;
    while !rest.is_empty() {
        match port.write(rest) {
            Ok(0) => {
                return Err(io::Error::new(
                    io::ErrorKind::WriteZero,
                    "the port accepted no bytes",
                ))
            }
            Ok(n) => rest = &rest[n..],
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if is_timeout(&e) && Instant::now() < deadline => {}
            Err(e) => return Err(e),
        }
    }
    port.flush()
}
