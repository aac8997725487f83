//! A serial port or pseudo-terminal as a [`ByteLink`], with the `serialport`
//! crate.
//!
//! [`SerialLink::open`] opens the port by path (exclusively by default, 8N1,
//! no flow control) and discards what the OS had buffered before the open,
//! so every receive time is a real one. Each read is stamped with the host
//! clock when it returns (every byte of one read shares it). Errors name the
//! port and say what to check: a missing device, a port held by another
//! program, missing permissions; a read of end of file or any read error
//! other than a timeout is [`ErrorKind::Disconnected`].

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits};

use super::{is_timeout, ByteLink, Chunk};
use crate::clock::{deadline_after, host_time_ns};
use crate::source::{ErrorKind, SourceError};

/// The ICD's default UART baud rate (also the default for an SLCAN adapter's line).
pub const DEFAULT_BAUD: u32 = 921_600;

/// How to open a serial port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialPortConfig {
    /// Device path, e.g. `/dev/ttyUSB0` or `COM3`.
    pub path: String,
    /// Baud rate (8N1, no flow control). Default 921600 (CDC-ACM devices ignore it).
    pub baud: u32,
    /// Open the port exclusively (`TIOCEXCL` and `flock` on Unix), so a second
    /// program cannot read half the stream. Default true.
    pub exclusive: bool,
    /// Discard bytes the OS buffered before the open. Default true.
    pub clear_input_on_open: bool,
}

impl SerialPortConfig {
    /// The defaults for `path`.
    pub fn new(path: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            baud: DEFAULT_BAUD,
            exclusive: true,
            clear_input_on_open: true,
        }
    }
}

/// An open serial port. See the [module docs](self).
pub struct SerialLink {
    name: String,
    path: String,
    port: Box<dyn SerialPort>,
}

impl std::fmt::Debug for SerialLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialLink")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl SerialLink {
    /// Opens `config.path` as 8N1 without flow control; errors say what to check.
    pub fn open(config: &SerialPortConfig) -> Result<Self, SourceError> {
        let path = &config.path;
        let port = serialport::new(path, config.baud)
            .data_bits(DataBits::Eight)
            .parity(Parity::None)
            .stop_bits(StopBits::One)
            .flow_control(FlowControl::None)
            .timeout(Duration::from_millis(10))
            .exclusive(config.exclusive)
            .open()
            .map_err(|e| open_failure(path, config.baud, &e))?;
        if config.clear_input_on_open {
            port.clear(ClearBuffer::Input).map_err(|e| {
                SourceError::new(
                    ErrorKind::Io,
                    format!("serial port {path}: cannot discard its input buffer: {e}"),
                )
            })?;
        }
        Ok(Self::from_port(port, path))
    }

    /// A port opened elsewhere (e.g. one end of `TTYPort::pair()`), called `path` in messages.
    pub fn from_port(port: Box<dyn SerialPort>, path: &str) -> Self {
        Self {
            name: format!("serial port {path}"),
            path: path.to_owned(),
            port,
        }
    }

    fn failure(&self, doing: &str, e: &io::Error) -> SourceError {
        SourceError::new(
            ErrorKind::Disconnected,
            format!(
                "serial port {} disconnected while {doing}: {e}; was the device unplugged or the other end closed? check the cable (and `dmesg`), then start again",
                self.path
            ),
        )
    }
}

impl ByteLink for SerialLink {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<Option<Chunk>, SourceError> {
        let port = &mut self.port;
        let result = port
            .set_timeout(timeout)
            .map_err(io::Error::from)
            .and_then(|()| port.read(buf));
        match result {
            Ok(0) => Err(self.failure(
                "reading",
                &io::Error::new(io::ErrorKind::UnexpectedEof, "end of file"),
            )),
            Ok(len) => Ok(Some(Chunk {
                len,
                host_time_ns: Some(host_time_ns()),
            })),
            Err(e) if is_timeout(&e) => Ok(None),
            Err(e) => Err(self.failure("reading", &e)),
        }
    }

    fn write_all(&mut self, bytes: &[u8], timeout: Duration) -> Result<(), SourceError> {
        let deadline = deadline_after(timeout);
        let port = &mut self.port;
        let mut result = port.set_timeout(timeout).map_err(io::Error::from);
        let mut rest = bytes;
        while result.is_ok() && !rest.is_empty() {
            match port.write(rest) {
                Ok(0) => {
                    result = Err(io::Error::new(
                        io::ErrorKind::WriteZero,
                        "the port accepted no bytes",
                    ))
                }
                Ok(n) => rest = &rest[n..],
                Err(e) if is_timeout(&e) && Instant::now() < deadline => {}
                Err(e) => result = Err(e),
            }
        }
        match result.and_then(|()| port.flush()) {
            Ok(()) => Ok(()),
            Err(e) if is_timeout(&e) => Err(SourceError::new(
                ErrorKind::Timeout,
                format!(
                    "serial port {}: not all sent within {timeout:?}: is hardware flow control holding the line?",
                    self.path
                ),
            )),
            Err(e) => Err(self.failure("writing", &e)),
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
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
