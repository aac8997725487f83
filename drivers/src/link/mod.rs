//! Links: what carries the board's bytes or CAN frames to the host, under
//! the transports.
//!
//! | trait | carries | implementations |
//! |-------|---------|-----------------|
//! | [`ByteLink`] | bytes (the UART, an SLCAN adapter's serial line) | [`SerialLink`] (a serial port or pseudo-terminal, by path), [`MemoryLink`] (an in-memory duplex) |
//! | [`FrameLink`] | classic CAN frames | `SocketCanLink` (Linux), [`MemoryFrameLink`] (in memory) |
//!
//! A link stamps each read with its receive time (`Option<u64>`, ns since the
//! Unix epoch for the host clock), so an in-memory link can be given another
//! clock, or none. A link reports a timeout as `Ok(None)`; an end of file, a
//! far end that closed or any other read failure as
//! [`ErrorKind::Disconnected`](crate::ErrorKind::Disconnected), naming the
//! link; a write that did not finish in time as
//! [`ErrorKind::Timeout`](crate::ErrorKind::Timeout). The transports above
//! turn a disconnect into the end of the source, written once for all of them.

pub mod memory;
pub mod serial;
#[cfg(target_os = "linux")]
pub mod socketcan;

use std::time::Duration;

pub use self::memory::{MemoryEnd, MemoryFrameLink, MemoryLink};
pub use self::serial::{SerialLink, SerialPortConfig, DEFAULT_BAUD};
#[cfg(target_os = "linux")]
pub use self::socketcan::{SocketCanConfig, SocketCanLink, SocketCanSender};

use crate::source::SourceError;
use acc8r_proto::CanFrame;

/// A clock for a link's receive times: ns since the Unix epoch for the host
/// clock ([`host_clock`]), anything else (or `None`) for a simulated one.
pub type Clock = Box<dyn FnMut() -> Option<u64> + Send>;

/// True for an I/O error that only means "not now": a timeout, a
/// would-block, an interrupted call. Links report those as nothing read (or,
/// for a write past its time, [`ErrorKind::Timeout`](crate::ErrorKind::Timeout)).
pub fn is_timeout(e: &std::io::Error) -> bool {
    use std::io::ErrorKind as K;
    matches!(e.kind(), K::TimedOut | K::WouldBlock | K::Interrupted)
}

/// The host clock, as a [`Clock`].
pub fn host_clock() -> Clock {
    Box::new(|| Some(crate::clock::host_time_ns()))
}

/// What one read of a [`ByteLink`] brought.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Chunk {
    /// Bytes read into the caller's buffer (at least one).
    pub len: usize,
    /// When they were received, by the link's clock.
    pub host_time_ns: Option<u64>,
}

/// A two-way byte stream: a serial port, a pseudo-terminal, an in-memory duplex.
pub trait ByteLink: Send {
    /// Reads what has arrived into `buf` (not empty), waiting at most
    /// `timeout` for the first byte. `Ok(None)` when nothing came in time;
    /// end of file, a closed far end or a read failure is
    /// [`ErrorKind::Disconnected`](crate::ErrorKind::Disconnected).
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<Option<Chunk>, SourceError>;
    /// Writes all of `bytes` within `timeout` (and flushes them):
    /// [`ErrorKind::Timeout`](crate::ErrorKind::Timeout) if they did not all
    /// leave, [`ErrorKind::Disconnected`](crate::ErrorKind::Disconnected) when
    /// the link is gone.
    fn write_all(&mut self, bytes: &[u8], timeout: Duration) -> Result<(), SourceError>;
    /// The link's name for messages, e.g. `serial port /dev/ttyUSB0`.
    fn name(&self) -> &str;
}

/// Something that can put a CAN frame on a bus (the sending half of a
/// [`FrameLink`], and all of a send-only socket such as `SocketCanSender`).
pub trait CanFrameSink {
    /// Queues `frame` for transmission. A full transmit queue is
    /// [`ErrorKind::Bus`](crate::ErrorKind::Bus), a link that went away
    /// [`ErrorKind::Disconnected`](crate::ErrorKind::Disconnected), a frame
    /// the link cannot send [`ErrorKind::Unsupported`](crate::ErrorKind::Unsupported).
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError>;
}

/// What one receive of a [`FrameLink`] brought.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameRead {
    /// A classic CAN frame (data, remote or error frame).
    Frame {
        /// The frame.
        frame: CanFrame,
        /// When it was received, by the link's clock (the kernel's on SocketCAN).
        host_time_ns: Option<u64>,
    },
    /// Something arrived that is no classic CAN frame (a SocketCAN read of
    /// the wrong size, e.g. CAN FD); it is lost, and counted by the source
    /// on [`Layer::Link`](crate::Layer::Link).
    Unreadable {
        /// When, by the link's clock.
        host_time_ns: Option<u64>,
    },
}

/// A CAN bus as the host sees it: frames in with their receive time, frames out.
pub trait FrameLink: CanFrameSink + Send {
    /// The next frame, waiting at most `timeout`: `Ok(None)` when none came in
    /// time; an interface or far end gone is
    /// [`ErrorKind::Disconnected`](crate::ErrorKind::Disconnected).
    fn recv(&mut self, timeout: Duration) -> Result<Option<FrameRead>, SourceError>;
    /// The link's name for messages, e.g. `CAN interface `can0``.
    fn name(&self) -> &str;
    /// Adds what is worth recording about the link to a source's
    /// [`SourceInfo::details`](crate::SourceInfo::details).
    fn describe(&self, _details: &mut Vec<(String, String)>) {}
}
