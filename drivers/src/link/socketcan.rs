//! A SocketCAN interface (Linux only) as a [`FrameLink`], and a send-only
//! socket for the simulated board.
//!
//! [`SocketCanLink::open`] opens a raw CAN socket on the interface (`can0`,
//! `vcan0`, …), asks the kernel for receive timestamps (`SO_TIMESTAMPNS`)
//! and for error frames. Each frame received carries its kernel receive time
//! (ns since the Unix epoch; the host clock when the kernel sent none, which
//! is counted). A read of the wrong size (a CAN FD frame) is
//! [`FrameRead::Unreadable`]. The interface itself (bit rate, up/down) is
//! configured outside the program with `ip link`, e.g.
//! `ip link set can0 up type can bitrate 1000000`.
//!
//! Opening fails with a message that says what to do: errno 19 (no such
//! device) when the interface does not exist, errno 97 (address family not
//! supported) when the kernel has no CAN support. An interface that goes down
//! or away mid-run is [`ErrorKind::Disconnected`] naming it. Frames a socket
//! sends are not received back by it (the kernel's default), but every other
//! socket on the interface sees them.

use std::io;
use std::time::Duration;

use ::socketcan::{
    CanFrame as SockFrame, CanSocket, EmbeddedFrame, ExtendedId, Frame as _, Id, Socket,
    SocketOptions, StandardId,
};

use super::{is_timeout, CanFrameSink, FrameLink, FrameRead};
use crate::clock::{host_time_ns, system_time_ns};
use crate::source::{ErrorKind, SourceError};
use acc8r_proto::frame::{CanFrame, FrameKind, EXTENDED_ID_MAX};

/// `ENODEV`: no such device (the interface does not exist).
pub const ENODEV: i32 = 19;
/// `EAFNOSUPPORT`: address family not supported (the kernel has no CAN).
pub const EAFNOSUPPORT: i32 = 97;
/// `ENETDOWN`: the interface is down.
const ENETDOWN: i32 = 100;
/// `ENOBUFS`: the transmit queue is full.
const ENOBUFS: i32 = 105;
/// Shortest socket timeout set (a zero timeout would mean "block for ever").
const MIN_TIMEOUT: Duration = Duration::from_millis(1);

/// How to open a SocketCAN interface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SocketCanConfig {
    /// Interface name, e.g. `can0` or `vcan0`.
    pub iface: String,
    /// Ask the kernel for receive timestamps. Default true.
    pub kernel_timestamps: bool,
    /// Receive error frames (the CAN decoder counts them as `error_frame`). Default true.
    pub error_frames: bool,
    /// Time allowed for one frame to be queued for transmission. Default 100 ms.
    pub write_timeout: Duration,
    /// Kernel receive filters, `(can_id, can_mask)` as in `struct
    /// can_filter` (a frame passes when `frame_id & mask == can_id & mask`;
    /// the id word carries `CAN_EFF_FLAG`/`CAN_RTR_FLAG`, see
    /// [`SocketCanConfig::only_standard_id`]). Empty (the default): every frame.
    /// A socket that wants a few ids (the mock board's MOTOR_CMD listener)
    /// then never wakes for the others: under emulation each wake costs.
    pub filters: Vec<(u32, u32)>,
}

impl SocketCanConfig {
    /// The defaults for `iface`.
    pub fn new(iface: impl Into<String>) -> Self {
        Self {
            iface: iface.into(),
            kernel_timestamps: true,
            error_frames: true,
            write_timeout: Duration::from_millis(100),
            filters: Vec::new(),
        }
    }

    /// Receive only the standard-id data frames with identifier `id`
    /// (no extended, remote or other frames); error frames as
    /// [`SocketCanConfig::error_frames`] says.
    pub fn only_standard_id(mut self, id: u16) -> Self {
        use ::socketcan::id::{CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_SFF_MASK};
        self.filters = vec![(
            u32::from(id) & CAN_SFF_MASK,
            CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG,
        )];
        self
    }
}

/// An open raw CAN socket. See the [module docs](self).
pub struct SocketCanLink {
    config: SocketCanConfig,
    name: String,
    socket: CanSocket,
    /// Frames that came without a kernel timestamp (host clock used).
    untimestamped: u64,
    /// The receive timeout last set on the socket (`SO_RCVTIMEO`), so a
    /// `recv` with the same timeout costs one system call, not two.
    read_timeout: Option<Duration>,
}

impl std::fmt::Debug for SocketCanLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanLink")
            .field("config", &self.config)
            .field("untimestamped", &self.untimestamped)
            .finish_non_exhaustive()
    }
}

impl SocketCanLink {
    /// Opens `config.iface`.
    pub fn open(config: &SocketCanConfig) -> Result<Self, SourceError> {
        let iface = &config.iface;
        let socket = CanSocket::open(iface).map_err(|e| open_failure(iface, &e))?;
        if config.kernel_timestamps {
            socket
                .set_recv_timestamp(true)
                .map_err(|e| setup_failure(iface, "turn on receive timestamps", &e))?;
        }
        if config.error_frames {
            socket
                .set_error_filter_accept_all()
                .map_err(|e| setup_failure(iface, "ask for error frames", &e))?;
        }
        if !config.filters.is_empty() {
            let filters: Vec<::socketcan::CanFilter> = config
                .filters
                .iter()
                .map(|&(id, mask)| ::socketcan::CanFilter::new(id, mask))
                .collect();
            socket
                .set_filters(&filters)
                .map_err(|e| setup_failure(iface, "set the receive filters", &e))?;
        }
        socket
            .set_write_timeout(config.write_timeout.max(MIN_TIMEOUT))
            .map_err(|e| setup_failure(iface, "set the write timeout", &e))?;
        Ok(Self {
            name: format!("CAN interface `{iface}`"),
            config: config.clone(),
            socket,
            untimestamped: 0,
            read_timeout: None,
        })
    }

    /// Frames received without a kernel timestamp (stamped with the host clock).
    pub fn untimestamped_frames(&self) -> u64 {
        self.untimestamped
    }
}

impl CanFrameSink for SocketCanLink {
    /// Queues the frame on the interface. A full transmit queue is
    /// [`ErrorKind::Bus`] (nobody acknowledging?), not a disconnect.
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        write_on(&self.socket, &self.config.iface, frame)
    }
}

impl FrameLink for SocketCanLink {
    fn recv(&mut self, timeout: Duration) -> Result<Option<FrameRead>, SourceError> {
        let iface = &self.config.iface;
        let socket = &self.socket;
        let timeout = timeout.max(MIN_TIMEOUT);
        let set = if self.read_timeout == Some(timeout) {
            Ok(())
        } else {
            self.read_timeout = None;
            socket.set_read_timeout(timeout)
        };
        if set.is_ok() {
            self.read_timeout = Some(timeout);
        }
        let result = set.and_then(|()| socket.read_frame_with_timestamps());
        match result {
            Ok((frame, ts)) => {
                let host = match ts.socket {
                    Some(t) => system_time_ns(t),
                    None => {
                        self.untimestamped += 1;
                        host_time_ns()
                    }
                };
                Ok(Some(FrameRead::Frame {
                    frame: from_socketcan(&frame),
                    host_time_ns: Some(host),
                }))
            }
            Err(e) if is_timeout(&e) => Ok(None),
            Err(e) if e.kind() == io::ErrorKind::InvalidData => Ok(Some(FrameRead::Unreadable {
                host_time_ns: Some(host_time_ns()),
            })),
            Err(e) => {
                let hint = if e.raw_os_error() == Some(ENETDOWN) {
                    "the interface went down"
                } else {
                    "was the adapter unplugged or the interface deleted?"
                };
                Err(SourceError::new(
                    ErrorKind::Disconnected,
                    format!("CAN interface `{iface}` disconnected while reading: {e}; {hint}; check `ip link show {iface}`, then start again"),
                ))
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn describe(&self, details: &mut Vec<(String, String)>) {
        let clock = if self.config.kernel_timestamps {
            "kernel (SO_TIMESTAMPNS)"
        } else {
            "host clock"
        };
        details.push(("timestamps".into(), clock.into()));
        details.push((
            "untimestamped_frames".into(),
            self.untimestamped.to_string(),
        ));
    }
}

/// Why opening `iface` failed, and what to do about it.
pub fn open_failure(iface: &str, e: &io::Error) -> SourceError {
    match e.raw_os_error() {
        Some(ENODEV) => SourceError::new(
            ErrorKind::Disconnected,
            format!(
                "no CAN interface `{iface}` (errno 19, no such device): check the name with `ip link`; for a virtual bus create it with `ip link add dev {iface} type vcan && ip link set up {iface}` (needs the vcan module); if that fails too, this kernel has no CAN support: use an SLCAN adapter (`slcan:PORT`)"
            ),
        ),
        Some(EAFNOSUPPORT) => SourceError::new(
            ErrorKind::Unsupported,
            format!(
                "cannot open CAN interface `{iface}`: this kernel has no CAN support (errno 97, address family not supported); load it with `modprobe can_raw` (and `vcan` for a virtual bus), or use an SLCAN adapter (`slcan:PORT`)"
            ),
        ),
        _ if e.kind() == io::ErrorKind::PermissionDenied => SourceError::new(
            ErrorKind::Io,
            format!("cannot open CAN interface `{iface}`: {e}; raw CAN sockets may need CAP_NET_RAW"),
        ),
        _ => SourceError::new(
            ErrorKind::Io,
            format!("cannot open CAN interface `{iface}`: {e}; check it with `ip -details link show {iface}`"),
        ),
    }
}

fn setup_failure(iface: &str, what: &str, e: &io::Error) -> SourceError {
    SourceError::new(
        ErrorKind::Io,
        format!("CAN interface `{iface}`: cannot {what}: {e}"),
    )
}

/// A socketcan frame as the decoders see it.
pub fn from_socketcan(frame: &SockFrame) -> CanFrame {
    let mut data = [0u8; 8];
    let copy = |src: &[u8], data: &mut [u8; 8]| {
        let n = src.len().min(8);
        data[..n].copy_from_slice(&src[..n]);
    };
    match frame {
        SockFrame::Data(f) => {
            copy(f.data(), &mut data);
            CanFrame {
                id: f.raw_id(),
                extended: f.is_extended(),
                kind: FrameKind::Data,
                len: f.dlc().min(8) as u8,
                data,
            }
        }
        SockFrame::Remote(f) => CanFrame {
            id: f.raw_id(),
            extended: f.is_extended(),
            kind: FrameKind::Remote,
            len: f.dlc().min(8) as u8,
            data,
        },
        SockFrame::Error(f) => {
            copy(f.data(), &mut data);
            CanFrame {
                id: f.error_bits() & EXTENDED_ID_MAX,
                extended: true,
                kind: FrameKind::Error,
                len: 8,
                data,
            }
        }
    }
}

/// A frame as socketcan sends it; `None` for error frames and invalid frames.
pub fn to_socketcan(frame: &CanFrame) -> Option<SockFrame> {
    if !frame.is_valid() {
        return None;
    }
    let id: Id = if frame.extended {
        ExtendedId::new(frame.id)?.into()
    } else {
        StandardId::new(u16::try_from(frame.id).ok()?)?.into()
    };
    match frame.kind {
        FrameKind::Data => SockFrame::new(id, frame.payload()),
        FrameKind::Remote => SockFrame::new_remote(id, usize::from(frame.len)),
        FrameKind::Error => None,
    }
}

/// Writes `frame` on `socket` (interface `iface`, for messages). A full
/// transmit queue is [`ErrorKind::Bus`], an interface gone down or away
/// [`ErrorKind::Disconnected`], a frame that cannot be sent (error frame,
/// invalid frame) [`ErrorKind::Unsupported`].
fn write_on(socket: &CanSocket, iface: &str, frame: &CanFrame) -> Result<(), SourceError> {
    let Some(sock_frame) = to_socketcan(frame) else {
        return Err(SourceError::new(
            ErrorKind::Unsupported,
            format!("can:{iface}: cannot send {frame} (error frame or invalid frame)"),
        ));
    };
    match socket.write_frame(&sock_frame) {
        Ok(()) => Ok(()),
        Err(e) if e.raw_os_error() == Some(ENOBUFS) || is_timeout(&e) => {
            Err(SourceError::new(
                ErrorKind::Bus,
                format!("CAN interface `{iface}`: transmit queue full sending {frame}: is the bus connected, terminated, and is another node acknowledging?"),
            ))
        }
        Err(e) if e.raw_os_error() == Some(ENETDOWN) || e.raw_os_error() == Some(ENODEV) => {
            Err(SourceError::new(
                ErrorKind::Disconnected,
                format!("CAN interface `{iface}` went down or away while sending: {e}; check `ip link show {iface}`"),
            ))
        }
        Err(e) => Err(SourceError::new(
            ErrorKind::Io,
            format!("CAN interface `{iface}`: sending {frame}: {e}"),
        )),
    }
}

/// A raw CAN socket that only sends: the board's side of a SocketCAN
/// interface (`rig mock-board --link can:IFACE`). It receives nothing (its
/// receive filter drops every frame, so an unread queue never fills), and
/// the frames it sends are seen by every other socket on the interface.
///
/// Opening fails as [`SocketCanLink::open`] does ([`open_failure`]: errno
/// 19, no such interface; errno 97, no CAN in this kernel). Sending fails
/// with [`ErrorKind::Bus`] when the transmit queue stays full for the write
/// timeout (a real bus with no other node acknowledging; a `vcan` interface
/// never blocks), which a caller may wait out or count, and with
/// [`ErrorKind::Disconnected`] once the interface went down or away (then on
/// every later send).
pub struct SocketCanSender {
    iface: String,
    socket: CanSocket,
    failed: Option<SourceError>,
    sent: u64,
}

impl std::fmt::Debug for SocketCanSender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanSender")
            .field("iface", &self.iface)
            .field("sent", &self.sent)
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl SocketCanSender {
    /// Opens a raw CAN socket on `iface` (`can0`, `vcan0`, …) for sending;
    /// a send waits at most `write_timeout` (at least 1 ms) for room in the
    /// transmit queue.
    pub fn open(iface: &str, write_timeout: Duration) -> Result<Self, SourceError> {
        let socket = CanSocket::open(iface).map_err(|e| open_failure(iface, &e))?;
        socket
            .set_filter_drop_all()
            .map_err(|e| setup_failure(iface, "drop received frames", &e))?;
        socket
            .set_write_timeout(write_timeout.max(MIN_TIMEOUT))
            .map_err(|e| setup_failure(iface, "set the write timeout", &e))?;
        Ok(Self {
            iface: iface.to_owned(),
            socket,
            failed: None,
            sent: 0,
        })
    }

    /// The interface's name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// Frames sent so far.
    pub fn frames_sent(&self) -> u64 {
        self.sent
    }
}

impl CanFrameSink for SocketCanSender {
    /// Queues the frame on the interface (see the [type docs](SocketCanSender)).
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        match write_on(&self.socket, &self.iface, frame) {
            Ok(()) => {
                self.sent += 1;
                Ok(())
            }
            Err(err) if err.kind() == ErrorKind::Disconnected => {
                self.failed = Some(err.clone());
                Err(err)
            }
            Err(err) => Err(err),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_convert_both_ways() {
        let frames = [
            CanFrame::new(0x120, &[1, 2, 3, 4, 5, 6, 7, 8]).expect("valid"),
            CanFrame::new(0x7FF, &[]).expect("valid"),
            CanFrame::new_extended(0x1ABC_DEF0, &[0xAA]).expect("valid"),
            CanFrame::new_remote(0x123, false, 4).expect("valid"),
            CanFrame::new_remote(0x100, true, 0).expect("valid"),
        ];
        for f in frames {
            let s = to_socketcan(&f).expect("valid");
            assert_eq!(from_socketcan(&s), f, "{f}");
        }
        assert!(to_socketcan(&CanFrame::new_error(0x40, &[0; 8]).expect("valid")).is_none());
        let bad = CanFrame {
            len: 9,
            ..frames[0]
        };
        assert!(to_socketcan(&bad).is_none());
        let err =
            ::socketcan::CanErrorFrame::new_error(0x40, &[0, 1, 2, 3, 4, 5, 6, 7]).expect("valid");
        let got = from_socketcan(&SockFrame::Error(err));
        assert_eq!(
            got,
            CanFrame::new_error(0x40, &[0, 1, 2, 3, 4, 5, 6, 7]).expect("valid")
        );
    }

    #[test]
    fn a_standard_id_filter_passes_that_data_frame_only() {
        let c = SocketCanConfig::new("vcan0").only_standard_id(0x140);
        let [(id, mask)] = c.filters[..] else {
            panic!("one filter: {:?}", c.filters)
        };
        // The kernel's rule: a frame passes when frame_id & mask == id & mask,
        // the id word carrying CAN_EFF_FLAG (bit 31) and CAN_RTR_FLAG (bit 30).
        let passes = |word: u32| word & mask == id & mask;
        assert!(passes(0x140));
        assert!(!passes(0x141) && !passes(0x120) && !passes(0x540));
        assert!(!passes(0x140 | 0x8000_0000), "extended id 0x140");
        assert!(!passes(0x140 | 0x4000_0000), "remote frame");
        assert!(SocketCanConfig::new("vcan0").filters.is_empty());
    }

    #[test]
    fn open_failures_say_what_to_do() {
        let e = open_failure("vcan9", &io::Error::from_raw_os_error(ENODEV));
        assert_eq!(e.kind(), ErrorKind::Disconnected);
        assert!(e.message.contains("no CAN interface `vcan9`"), "{e}");
        let e = open_failure("can0", &io::Error::from_raw_os_error(EAFNOSUPPORT));
        assert_eq!(e.kind(), ErrorKind::Unsupported);
        assert!(e.message.contains("this kernel has no CAN support"), "{e}");
    }
}
