//! The board's CAN frames from a SocketCAN interface (`can:IFACE`, Linux
//! only) as a [`Source`].
//!
//! [`SocketCanSource::start`] opens a raw CAN socket on the interface
//! (`can0`, `vcan0`, …), asks the kernel for receive timestamps
//! (`SO_TIMESTAMPNS`) and for error frames. Each frame read goes, with its
//! kernel receive time (ns since the Unix epoch; the host clock when the
//! kernel sent none), to an optional raw-frame tap ([`FrameTap`]) and to a
//! [`CanDecoder`](acc8r_proto::can::CanDecoder) (the ICD's frame map by default). Error frames are counted
//! by the decoder as `error_frame`; they do not stop the source.
//!
//! The interface itself (bit rate, up/down) is configured outside the program
//! with `ip link`, e.g. `ip link set can0 up type can bitrate 1000000`.
//!
//! Opening fails with a message that says what to do: errno 19 (no such
//! device) when the interface does not exist, errno 97 (address family not
//! supported) when the kernel has no CAN support. An interface that goes down
//! or away mid-run gives [`ErrorKind::Disconnected`] naming it.
//!
//! Frames this source sends ([`CanFrameSink::send_frame`]) are not received
//! back by it (the kernel's default), but every other socket on the interface
//! sees them.
//!
//! [`SocketCanSender`] is the other side: a socket that only sends, for the
//! simulated board (`rig mock-board --link can:IFACE`) or any other writer.

use std::io;
use std::time::{Duration, Instant};

use ::socketcan::{
    CanFrame as SockFrame, CanSocket, EmbeddedFrame, ExtendedId, Frame as _, Id, Socket,
    SocketOptions, StandardId,
};

use super::{
    deadline_after, default_layout, host_time_ns, not_started, system_time_ns, CanFrameSink,
    CanFront, TransportEvent, TransportSpec,
};
use crate::source::{Command, ErrorKind, Source, SourceError, SourceEvent, SourceInfo};
use acc8r_proto::can::{CanConfig, CanEncoder, CanLayout};
use acc8r_proto::frame::{CanFrame, FrameKind, EXTENDED_ID_MAX};
use acc8r_proto::icd::MotorCommand;
use acc8r_proto::stats::DecodeStats;

/// `ENODEV`: no such device (the interface does not exist).
pub const ENODEV: i32 = 19;
/// `EAFNOSUPPORT`: address family not supported (the kernel has no CAN).
pub const EAFNOSUPPORT: i32 = 97;
/// `ENETDOWN`: the interface is down.
const ENETDOWN: i32 = 100;
/// `ENOBUFS`: the transmit queue is full.
const ENOBUFS: i32 = 105;
/// Shortest socket read timeout set (a zero timeout would mean "block for ever").
const MIN_READ_TIMEOUT: Duration = Duration::from_millis(1);

/// How to open a SocketCAN interface.
#[derive(Debug, Clone, PartialEq)]
pub struct SocketCanConfig {
    /// Interface name, e.g. `can0` or `vcan0`.
    pub iface: String,
    /// The frame map. Default [`CanLayout::acc8r`].
    pub layout: CanLayout,
    /// CAN decoder settings.
    pub can_config: CanConfig,
    /// Ask the kernel for receive timestamps. Default true.
    pub kernel_timestamps: bool,
    /// Receive error frames (counted as `error_frame`). Default true.
    pub error_frames: bool,
    /// Time allowed for one frame to be queued for transmission.
    pub write_timeout: Duration,
}

impl SocketCanConfig {
    /// The defaults for `iface` with the ICD's frame map.
    pub fn new(iface: impl Into<String>) -> Result<Self, SourceError> {
        Ok(Self::with_layout(iface, default_layout()?))
    }

    /// The defaults for `iface` with another frame map.
    pub fn with_layout(iface: impl Into<String>, layout: CanLayout) -> Self {
        Self {
            iface: iface.into(),
            layout,
            can_config: CanConfig::default(),
            kernel_timestamps: true,
            error_frames: true,
            write_timeout: Duration::from_millis(100),
        }
    }
}

/// The board's CAN stream from a SocketCAN interface. See the [module docs](self).
pub struct SocketCanSource {
    config: SocketCanConfig,
    spec: String,
    socket: Option<CanSocket>,
    front: CanFront,
    encoder: CanEncoder,
    failed: Option<SourceError>,
    /// Frames that came without a kernel timestamp (host clock used).
    untimestamped: u64,
}

impl std::fmt::Debug for SocketCanSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanSource")
            .field("iface", &self.config.iface)
            .field("open", &self.socket.is_some())
            .field("stats", self.front.decoder.stats())
            .field("tap", &self.front.tap)
            .field("failed", &self.failed)
            .field("untimestamped", &self.untimestamped)
            .finish_non_exhaustive()
    }
}

impl SocketCanSource {
    /// A source for `config`, not yet opened (see [`Source::start`]).
    pub fn new(config: SocketCanConfig) -> Result<Self, SourceError> {
        let spec = format!("can:{}", config.iface);
        let front = CanFront::new(config.layout.clone(), config.can_config)?;
        let encoder = CanEncoder::new(config.layout.clone());
        Ok(Self {
            config,
            spec,
            socket: None,
            front,
            encoder,
            failed: None,
            untimestamped: 0,
        })
    }

    /// A source for `can:IFACE` with the defaults.
    pub fn from_spec(spec: &str) -> Result<Self, SourceError> {
        match TransportSpec::parse(spec)? {
            Some(TransportSpec::Can { iface }) => Self::new(SocketCanConfig::new(iface)?),
            _ => Err(SourceError::new(
                ErrorKind::Config,
                format!("`{spec}` is not a SocketCAN source: write `can:IFACE`, e.g. `can:can0`"),
            )),
        }
    }

    /// The settings.
    pub fn config(&self) -> &SocketCanConfig {
        &self.config
    }

    /// The CAN sample assembler's totals (positions are frame indices; reset
    /// by each [`Source::start`]).
    pub fn stats(&self) -> &DecodeStats {
        self.front.decoder.stats()
    }

    crate::transport::can_front_accessors!();

    /// Frames received without a kernel timestamp (stamped with the host clock).
    pub fn untimestamped_frames(&self) -> u64 {
        self.untimestamped
    }

    /// Sends a hip-drive MOTOR_CMD, laid out by the frame map.
    pub fn send_motor_command(&mut self, command: &MotorCommand) -> Result<(), SourceError> {
        let frame = self.encoder.encode_motor_command(command).map_err(|e| {
            SourceError::new(ErrorKind::Config, format!("{}: MOTOR_CMD: {e}", self.spec))
        })?;
        self.send_frame(&frame)
    }

    fn fail(&mut self, error: SourceError) -> SourceError {
        self.socket = None;
        self.front.finish(host_time_ns());
        self.failed = Some(error.clone());
        error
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

/// Writes `frame` on `socket` (interface `iface`, spec `spec` for messages).
/// A full transmit queue is [`ErrorKind::Bus`], an interface gone down or
/// away [`ErrorKind::Disconnected`], a frame that cannot be sent (error frame,
/// invalid frame) [`ErrorKind::Unsupported`].
fn write_on(
    socket: &CanSocket,
    iface: &str,
    spec: &str,
    frame: &CanFrame,
) -> Result<(), SourceError> {
    let Some(sock_frame) = to_socketcan(frame) else {
        return Err(SourceError::new(
            ErrorKind::Unsupported,
            format!("{spec}: cannot send {frame} (error frame or invalid frame)"),
        ));
    };
    match socket.write_frame(&sock_frame) {
        Ok(()) => Ok(()),
        Err(e) if e.raw_os_error() == Some(ENOBUFS) || super::serial::is_timeout(&e) => {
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

impl CanFrameSink for SocketCanSource {
    /// Queues the frame on the interface. A full transmit queue is a
    /// [`ErrorKind::Bus`] error (nobody acknowledging?), not a disconnect.
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let Some(socket) = self.socket.as_ref() else {
            return Err(not_started(&self.spec));
        };
        match write_on(socket, &self.config.iface, &self.spec, frame) {
            Err(err) if err.kind() == ErrorKind::Disconnected => Err(self.fail(err)),
            other => other,
        }
    }
}

/// A raw CAN socket that only sends: the board's side of a SocketCAN
/// interface (`rig mock-board --link can:IFACE`). It receives nothing (its
/// receive filter drops every frame, so an unread queue never fills), and
/// the frames it sends are seen by every other socket on the interface.
///
/// Opening fails as [`SocketCanSource`]'s start does ([`open_failure`]: errno
/// 19, no such interface; errno 97, no CAN in this kernel). Sending fails
/// with [`ErrorKind::Bus`] when the transmit queue stays full for the write
/// timeout (a real bus with no other node acknowledging; a `vcan` interface
/// never blocks), which a caller may wait out or count, and with
/// [`ErrorKind::Disconnected`] once the interface went down or away (then on
/// every later send).
pub struct SocketCanSender {
    iface: String,
    spec: String,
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
            .set_write_timeout(write_timeout.max(MIN_READ_TIMEOUT))
            .map_err(|e| setup_failure(iface, "set the write timeout", &e))?;
        Ok(Self {
            iface: iface.to_owned(),
            spec: format!("can:{iface}"),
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
        match write_on(&self.socket, &self.iface, &self.spec, frame) {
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

impl Source for SocketCanSource {
    /// Opens the interface and resets the decoder and its totals.
    fn start(&mut self) -> Result<(), SourceError> {
        self.socket = None;
        self.failed = None;
        self.untimestamped = 0;
        self.front.reset()?;
        let iface = &self.config.iface;
        let socket = CanSocket::open(iface).map_err(|e| open_failure(iface, &e))?;
        if self.config.kernel_timestamps {
            socket
                .set_recv_timestamp(true)
                .map_err(|e| setup_failure(iface, "turn on receive timestamps", &e))?;
        }
        if self.config.error_frames {
            socket
                .set_error_filter_accept_all()
                .map_err(|e| setup_failure(iface, "ask for error frames", &e))?;
        }
        socket
            .set_write_timeout(self.config.write_timeout.max(MIN_READ_TIMEOUT))
            .map_err(|e| setup_failure(iface, "set the write timeout", &e))?;
        self.socket = Some(socket);
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        let deadline = deadline_after(timeout);
        loop {
            if let Some(e) = self.front.pending.pop_front() {
                return Ok(Some(e));
            }
            if let Some(e) = &self.failed {
                return Err(e.clone());
            }
            let iface = self.config.iface.clone();
            let Some(socket) = self.socket.as_ref() else {
                return Err(not_started(&self.spec));
            };
            let remaining = deadline.saturating_duration_since(Instant::now());
            let result = socket
                .set_read_timeout(remaining.max(MIN_READ_TIMEOUT))
                .and_then(|()| socket.read_frame_with_timestamps());
            match result {
                Ok((frame, ts)) => {
                    let host = match ts.socket {
                        Some(t) => system_time_ns(t),
                        None => {
                            self.untimestamped += 1;
                            host_time_ns()
                        }
                    };
                    self.front.push(&from_socketcan(&frame), host, None);
                }
                Err(e) if super::serial::is_timeout(&e) => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                    self.front.side.push(TransportEvent::Unreadable {
                        message: format!("CAN interface `{iface}`: unreadable frame: {e}"),
                        host_time_ns: host_time_ns(),
                    });
                }
                Err(e) => {
                    let hint = if e.raw_os_error() == Some(ENETDOWN) {
                        "the interface went down"
                    } else {
                        "was the adapter unplugged or the interface deleted?"
                    };
                    let err = SourceError::new(
                        ErrorKind::Disconnected,
                        format!("CAN interface `{iface}` disconnected while reading: {e}; {hint}; check `ip link show {iface}`, then start again"),
                    );
                    return Err(self.fail(err));
                }
            }
            if self.front.pending.is_empty() && Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Closes the socket. Stopping a closed or failed source is not an error.
    fn stop(&mut self) -> Result<(), SourceError> {
        self.socket = None;
        self.front.pending.clear();
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        let mut info = SourceInfo {
            backend: "can".into(),
            spec: self.spec.clone(),
            port: Some(self.config.iface.clone()),
            details: vec![(
                "timestamps".into(),
                if self.config.kernel_timestamps {
                    "kernel (SO_TIMESTAMPNS)"
                } else {
                    "host clock"
                }
                .into(),
            )],
            ..SourceInfo::default()
        };
        self.front.describe(&mut info);
        info
    }

    /// One layer, `can`.
    fn decode_stats(&self) -> Vec<(String, DecodeStats)> {
        vec![("can".to_string(), *self.front.decoder.stats())]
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
    fn open_failures_say_what_to_do() {
        let e = open_failure("vcan9", &io::Error::from_raw_os_error(ENODEV));
        assert_eq!(e.kind(), ErrorKind::Disconnected);
        assert!(e.message.contains("no CAN interface `vcan9`"), "{e}");
        let e = open_failure("can0", &io::Error::from_raw_os_error(EAFNOSUPPORT));
        assert_eq!(e.kind(), ErrorKind::Unsupported);
        assert!(e.message.contains("this kernel has no CAN support"), "{e}");
    }
}
