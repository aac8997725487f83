//! Real transports for the ACC8-R board: thin I/O front ends that implement
//! [`Source`] on top of the sans-io decoders in
//! [`crate::proto`].
//!
//! | spec | type | link |
//! |------|------|------|
//! | `serial:PATH` | [`SerialSource`] | the board's UART (ICD section 5), 921600 baud 8N1 by default |
//! | `slcan:PATH` | [`SlcanSource`] | a serial SLCAN (Lawicel) CAN adapter, 1 Mbit/s bus by default |
//! | `can:IFACE` | `SocketCanSource` (Linux only) | a SocketCAN interface (`can0`, `vcan0`), kernel receive timestamps |
//!
//! [`TransportSpec::parse`] recognises these specs and [`open`] builds the
//! matching source (as a [`TransportSource`], which is itself a
//! [`Source`] and keeps the typed accessors below).
//!
//! # What a transport adds to the decoders
//!
//! * **Host receive time**: every [`SampleEvent`] carries
//!   `host_time_ns`, ns since the Unix epoch. The serial and SLCAN sources take
//!   it from [`SystemTime`] when a `read` returns (every packet or frame of one
//!   read shares it); the SocketCAN source uses the kernel's `SO_TIMESTAMPNS`
//!   receive time of each frame. Board time stays what the decoder made of it
//!   (`raw.board_time_us`).
//! * **Counted problems**: the decoders count every problem in their
//!   [`DecodeStats`]; each source exposes them with an inherent `stats()` (and
//!   `line_stats()` for SLCAN, whose line codec has its own totals) and through
//!   [`Source::decode_stats`], one entry per layer: `uart`, or `slcan` and
//!   `can`, or `can`.
//! * **Side events**: what a source sees besides samples and STATUS (each
//!   problem with its position, hip-drive feedback, CAN TIME frames, adapter
//!   replies) goes to a bounded queue of [`TransportEvent`]s, drained with
//!   `drain_side_events()`. When it is full the oldest are dropped and counted.
//! * **Raw-frame tap** (CAN sources): a [`FrameTap`] sees every received CAN
//!   frame with its host time, for a candump-style recording;
//!   [`Source::tap_can_frames`] and [`Source::drain_can_frames`] use a
//!   buffering one.
//! * **Disconnects**: a port or interface that fails mid-run (unplugged, EOF,
//!   read error) makes `next_event` return a [`SourceError`] of kind
//!   [`ErrorKind::Disconnected`] naming the port, then the same error on every
//!   later call: never a panic, never a stale sample.

pub mod serial;
pub mod slcan;
#[cfg(target_os = "linux")]
pub mod socketcan;

use std::collections::VecDeque;
use std::fmt;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub use self::serial::{SerialConfig, SerialSource};
pub use self::slcan::{SlcanConfig, SlcanSource};
#[cfg(target_os = "linux")]
pub use self::socketcan::{SocketCanConfig, SocketCanSender, SocketCanSource};

use crate::source::{
    BoardStatus, Command, ErrorKind, SampleEvent, Source, SourceError, SourceEvent, SourceInfo,
};
use acc8r_proto::can::{CanConfig, CanDecoder, CanEvent, CanLayout};
use acc8r_proto::frame::CanFrame;
use acc8r_proto::icd::{MotorCommand, MotorFeedback};
use acc8r_proto::stats::{DecodeStats, Problem};

/// Default capacity of a source's side-event queue.
pub const DEFAULT_SIDE_EVENT_CAPACITY: usize = 4096;
/// Frames the buffer installed by [`Source::tap_can_frames`] holds between
/// drains (about three minutes of the board's 1500 frames/s at 500 Hz).
pub const DEFAULT_TAP_CAPACITY: usize = 1 << 18;

/// Host time now: ns since the Unix epoch (0 if the clock is before it).
pub fn host_time_ns() -> u64 {
    system_time_ns(SystemTime::now())
}

/// A [`SystemTime`] as ns since the Unix epoch (0 before it, saturating far after).
pub fn system_time_ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// Which decoder reported a problem (and so what its positions count).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Layer {
    /// The UART packet decoder: positions are byte offsets.
    Uart,
    /// The SLCAN line codec: positions are byte offsets.
    Slcan,
    /// The CAN sample assembler: positions are frame indices.
    Can,
}

/// What a transport-backed source sees besides samples and STATUS.
#[derive(Debug, Clone, PartialEq)]
pub enum TransportEvent {
    /// A decoding problem, already counted in that decoder's stats.
    Problem {
        /// The decoder that found it.
        layer: Layer,
        /// What, how much and where.
        problem: Problem,
        /// Host receive time of the data that revealed it, ns since the epoch.
        host_time_ns: u64,
    },
    /// Hip-drive feedback (CAN MOTOR_FB or UART type 0x21).
    MotorFeedback {
        /// The feedback.
        feedback: MotorFeedback,
        /// Host receive time, ns since the epoch.
        host_time_ns: u64,
    },
    /// A hip-drive command seen on the bus (another host's, or an echo).
    MotorCommand {
        /// The command.
        command: MotorCommand,
        /// Host receive time, ns since the epoch.
        host_time_ns: u64,
    },
    /// A CAN TIME frame: the board time of sample `seq` (both unwrapped).
    BoardTime {
        /// Unwrapped sequence number.
        seq: u64,
        /// Unwrapped board time, µs.
        board_time_us: u64,
        /// Host receive time of the TIME frame, ns since the epoch.
        host_time_ns: u64,
    },
    /// An SLCAN adapter line that is neither a frame nor an acknowledgement
    /// (e.g. a version reply `V1013`).
    AdapterReply {
        /// The line without its CR.
        line: String,
        /// Host receive time, ns since the epoch.
        host_time_ns: u64,
    },
    /// Something the transport could not read at all (e.g. a SocketCAN read
    /// of the wrong size); the data is lost.
    Unreadable {
        /// What happened.
        message: String,
        /// Host time, ns since the epoch.
        host_time_ns: u64,
    },
}

/// A bounded FIFO of [`TransportEvent`]s: when full, the oldest is dropped
/// and counted.
#[derive(Debug, Clone)]
pub struct SideQueue {
    events: VecDeque<TransportEvent>,
    capacity: usize,
    dropped: u64,
}

impl Default for SideQueue {
    fn default() -> Self {
        Self::new(DEFAULT_SIDE_EVENT_CAPACITY)
    }
}

impl SideQueue {
    /// A queue holding at most `capacity` events (0 keeps none, counting all as dropped).
    pub fn new(capacity: usize) -> Self {
        Self {
            events: VecDeque::new(),
            capacity,
            dropped: 0,
        }
    }

    /// Appends an event, dropping the oldest when full.
    pub fn push(&mut self, event: TransportEvent) {
        if self.capacity == 0 {
            self.dropped += 1;
            return;
        }
        if self.events.len() >= self.capacity {
            self.events.pop_front();
            self.dropped += 1;
        }
        self.events.push_back(event);
    }

    /// Takes every queued event, oldest first.
    pub fn drain(&mut self) -> Vec<TransportEvent> {
        self.events.drain(..).collect()
    }

    /// Events waiting.
    pub fn len(&self) -> usize {
        self.events.len()
    }

    /// True when no event waits.
    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }

    /// Events dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Changes the capacity (dropping the oldest events beyond it).
    pub fn set_capacity(&mut self, capacity: usize) {
        self.capacity = capacity;
        while self.events.len() > capacity {
            self.events.pop_front();
            self.dropped += 1;
        }
    }
}

/// One received CAN frame as the tap sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TappedFrame {
    /// Host receive time (kernel timestamp on SocketCAN), ns since the epoch.
    pub host_time_ns: u64,
    /// The frame, as received (before any decoding).
    pub frame: CanFrame,
    /// The SLCAN adapter's own timestamp, ms (0..60 000, wrapping), when it sends them.
    pub adapter_time_ms: Option<u16>,
}

/// A callback for the raw-frame tap.
pub type FrameCallback = Box<dyn FnMut(&TappedFrame) + Send>;

/// Where a CAN source sends a copy of every received frame (for
/// `--candump-out` and the like). Frames are tapped before decoding, in
/// arrival order, including frames the decoder rejects.
#[derive(Default)]
pub enum FrameTap {
    /// No tap (the default).
    #[default]
    Off,
    /// Keep frames until drained with `take_tapped_frames()`; beyond
    /// `capacity` further frames are dropped and counted.
    Buffer {
        /// Frames waiting to be drained.
        frames: Vec<TappedFrame>,
        /// Most frames kept.
        capacity: usize,
        /// Frames dropped because the buffer was full.
        dropped: u64,
    },
    /// Call back with each frame as it arrives (e.g. to write a candump line).
    Callback(FrameCallback),
}

impl FrameTap {
    /// A buffering tap keeping at most `capacity` frames between drains.
    pub fn buffer(capacity: usize) -> Self {
        FrameTap::Buffer {
            frames: Vec::new(),
            capacity,
            dropped: 0,
        }
    }

    /// A tap calling `f` with each frame.
    pub fn callback(f: impl FnMut(&TappedFrame) + Send + 'static) -> Self {
        FrameTap::Callback(Box::new(f))
    }

    fn tap(&mut self, frame: TappedFrame) {
        match self {
            FrameTap::Off => {}
            FrameTap::Buffer {
                frames,
                capacity,
                dropped,
            } => {
                if frames.len() < *capacity {
                    frames.push(frame);
                } else {
                    *dropped += 1;
                }
            }
            FrameTap::Callback(f) => f(&frame),
        }
    }

    /// Takes the buffered frames (none for other taps).
    pub fn take(&mut self) -> Vec<TappedFrame> {
        match self {
            FrameTap::Buffer { frames, .. } => std::mem::take(frames),
            _ => Vec::new(),
        }
    }

    /// Frames a buffering tap dropped because it was full.
    pub fn dropped(&self) -> u64 {
        match self {
            FrameTap::Buffer { dropped, .. } => *dropped,
            _ => 0,
        }
    }
}

impl fmt::Debug for FrameTap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameTap::Off => f.write_str("FrameTap::Off"),
            FrameTap::Buffer {
                frames,
                capacity,
                dropped,
            } => f
                .debug_struct("FrameTap::Buffer")
                .field("buffered", &frames.len())
                .field("capacity", capacity)
                .field("dropped", dropped)
                .finish(),
            FrameTap::Callback(_) => f.write_str("FrameTap::Callback(..)"),
        }
    }
}

/// Something that can put a CAN frame on the bus (for the hip-drive
/// MOTOR_CMD; build the frame with
/// [`CanEncoder::encode_motor_command`](acc8r_proto::can::CanEncoder::encode_motor_command)).
pub trait CanFrameSink {
    /// Queues `frame` for transmission. Errors name the port or interface.
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError>;
}

/// A parsed transport spec.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TransportSpec {
    /// `serial:PATH`: the board's UART.
    Serial {
        /// Serial device path, e.g. `/dev/ttyUSB0` or `COM3`.
        path: String,
    },
    /// `slcan:PATH`: a serial SLCAN adapter.
    Slcan {
        /// Serial device path of the adapter, e.g. `/dev/ttyACM0`.
        path: String,
    },
    /// `can:IFACE`: a SocketCAN interface (Linux only).
    Can {
        /// Interface name, e.g. `can0` or `vcan0`.
        iface: String,
    },
}

impl TransportSpec {
    /// Parses `serial:PATH`, `slcan:PATH` or `can:IFACE`. `Ok(None)` for any
    /// other prefix (`mock:`, `candump:`, … are not transports); an error for
    /// a transport prefix with nothing after it.
    pub fn parse(spec: &str) -> Result<Option<Self>, SourceError> {
        let Some((kind, rest)) = spec.split_once(':') else {
            return Ok(None);
        };
        let make = |what: &str| -> Result<String, SourceError> {
            if rest.trim().is_empty() {
                Err(SourceError::new(
                    ErrorKind::Config,
                    format!(
                        "source `{spec}` names no {what}: write e.g. `{kind}:{}`",
                        example(kind)
                    ),
                ))
            } else {
                Ok(rest.to_string())
            }
        };
        Ok(Some(match kind {
            "serial" => TransportSpec::Serial {
                path: make("serial port")?,
            },
            "slcan" => TransportSpec::Slcan {
                path: make("serial port")?,
            },
            "can" => TransportSpec::Can {
                iface: make("CAN interface")?,
            },
            _ => return Ok(None),
        }))
    }

    /// The spec string again.
    pub fn spec(&self) -> String {
        match self {
            TransportSpec::Serial { path } => format!("serial:{path}"),
            TransportSpec::Slcan { path } => format!("slcan:{path}"),
            TransportSpec::Can { iface } => format!("can:{iface}"),
        }
    }
}

fn example(kind: &str) -> &'static str {
    match kind {
        "can" => "can0",
        _ => "/dev/ttyUSB0",
    }
}

/// Settings for [`open`] that the spec string does not carry.
#[derive(Debug, Clone, PartialEq)]
pub struct TransportOptions {
    /// Serial baud rate (`serial:` and the adapter link of `slcan:`); `None`
    /// for each source's default (921600).
    pub baud: Option<u32>,
    /// CAN bit rate for `slcan:`, bit/s (SocketCAN interfaces are configured
    /// with `ip link`, not here).
    pub can_bitrate_bps: u32,
    /// The CAN frame map; `None` for the ICD's ([`CanLayout::acc8r`]).
    pub can_layout: Option<CanLayout>,
    /// CAN decoder settings (nominal sample rate until a STATUS arrives).
    pub can_config: CanConfig,
}

impl Default for TransportOptions {
    fn default() -> Self {
        Self {
            baud: None,
            can_bitrate_bps: 1_000_000,
            can_layout: None,
            can_config: CanConfig::default(),
        }
    }
}

/// Builds the source for a transport spec (not started: call
/// [`Source::start`]). `Ok(None)` when `spec` is not a transport spec.
pub fn open(
    spec: &str,
    options: &TransportOptions,
) -> Result<Option<TransportSource>, SourceError> {
    let Some(parsed) = TransportSpec::parse(spec)? else {
        return Ok(None);
    };
    let layout = match &options.can_layout {
        Some(l) => l.clone(),
        None => default_layout()?,
    };
    Ok(Some(match parsed {
        TransportSpec::Serial { path } => {
            let mut config = SerialConfig::new(path);
            if let Some(baud) = options.baud {
                config.baud = baud;
            }
            TransportSource::Serial(Box::new(SerialSource::new(config)))
        }
        TransportSpec::Slcan { path } => {
            let mut config = SlcanConfig::with_layout(path, layout);
            config.set_bitrate_bps(options.can_bitrate_bps)?;
            if let Some(baud) = options.baud {
                config.serial_baud = baud;
            }
            config.can_config = options.can_config;
            TransportSource::Slcan(Box::new(SlcanSource::new(config)?))
        }
        #[cfg(target_os = "linux")]
        TransportSpec::Can { iface } => {
            let mut config = SocketCanConfig::with_layout(iface, layout);
            config.can_config = options.can_config;
            TransportSource::SocketCan(Box::new(SocketCanSource::new(config)?))
        }
        #[cfg(not(target_os = "linux"))]
        TransportSpec::Can { iface } => {
            return Err(SourceError::new(
                ErrorKind::Unsupported,
                format!("can:{iface}: SocketCAN exists only on Linux; use an SLCAN adapter (`slcan:PORT`) here"),
            ))
        }
    }))
}

/// One of the transport sources, chosen at run time; a [`Source`] itself.
#[derive(Debug)]
pub enum TransportSource {
    /// `serial:PATH`.
    Serial(Box<SerialSource>),
    /// `slcan:PATH`.
    Slcan(Box<SlcanSource>),
    /// `can:IFACE`.
    #[cfg(target_os = "linux")]
    SocketCan(Box<SocketCanSource>),
}

macro_rules! each {
    ($self:expr, $s:ident => $e:expr) => {
        match $self {
            TransportSource::Serial($s) => $e,
            TransportSource::Slcan($s) => $e,
            #[cfg(target_os = "linux")]
            TransportSource::SocketCan($s) => $e,
        }
    };
}

impl TransportSource {
    /// Totals of the decoder that makes the samples (UART or CAN assembler).
    pub fn stats(&self) -> &DecodeStats {
        each!(self, s => s.stats())
    }

    /// Totals of the SLCAN line codec (`None` for other sources).
    pub fn line_stats(&self) -> Option<&DecodeStats> {
        match self {
            TransportSource::Slcan(s) => Some(s.line_stats()),
            _ => None,
        }
    }

    /// Takes the queued side events, oldest first.
    pub fn drain_side_events(&mut self) -> Vec<TransportEvent> {
        each!(self, s => s.drain_side_events())
    }

    /// Side events dropped because nobody drained the queue in time.
    pub fn side_events_dropped(&self) -> u64 {
        each!(self, s => s.side_events_dropped())
    }

    /// Installs a raw-frame tap (CAN sources only; `Unsupported` for `serial:`).
    pub fn set_frame_tap(&mut self, tap: FrameTap) -> Result<(), SourceError> {
        match self {
            TransportSource::Serial(s) => Err(SourceError::new(
                ErrorKind::Unsupported,
                format!(
                    "{}: a UART source carries no CAN frames to tap",
                    s.info().spec
                ),
            )),
            TransportSource::Slcan(s) => {
                s.set_frame_tap(tap);
                Ok(())
            }
            #[cfg(target_os = "linux")]
            TransportSource::SocketCan(s) => {
                s.set_frame_tap(tap);
                Ok(())
            }
        }
    }

    /// Takes the frames a buffering tap holds (none otherwise).
    pub fn take_tapped_frames(&mut self) -> Vec<TappedFrame> {
        match self {
            TransportSource::Serial(_) => Vec::new(),
            TransportSource::Slcan(s) => s.take_tapped_frames(),
            #[cfg(target_os = "linux")]
            TransportSource::SocketCan(s) => s.take_tapped_frames(),
        }
    }

    /// Sends a CAN frame (CAN sources only; `Unsupported` for `serial:`).
    pub fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        match self {
            TransportSource::Serial(s) => Err(SourceError::new(
                ErrorKind::Unsupported,
                format!("{}: a UART source cannot send CAN frames", s.info().spec),
            )),
            TransportSource::Slcan(s) => s.send_frame(frame),
            #[cfg(target_os = "linux")]
            TransportSource::SocketCan(s) => s.send_frame(frame),
        }
    }
}

impl Source for TransportSource {
    fn start(&mut self) -> Result<(), SourceError> {
        each!(self, s => s.start())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        each!(self, s => s.next_event(timeout))
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        each!(self, s => s.stop())
    }

    fn info(&self) -> SourceInfo {
        each!(self, s => s.info())
    }

    fn send(&mut self, command: &Command) -> Result<(), SourceError> {
        each!(self, s => s.send(command))
    }

    fn decode_stats(&self) -> Vec<(String, DecodeStats)> {
        each!(self, s => s.decode_stats())
    }

    fn tap_can_frames(&mut self) -> bool {
        each!(self, s => s.tap_can_frames())
    }

    fn drain_can_frames(&mut self, out: &mut Vec<(Option<u64>, CanFrame)>) {
        each!(self, s => s.drain_can_frames(out))
    }
}

// ---------------------------------------------------------------------------
// Shared pieces.

/// The ICD's frame map, as a configuration error if the built-in DBC fails.
pub(crate) fn default_layout() -> Result<CanLayout, SourceError> {
    CanLayout::acc8r().map_err(|e| {
        SourceError::new(
            ErrorKind::Config,
            format!("the built-in ACC8-R frame map does not load: {e}"),
        )
    })
}

/// `now + timeout`, or far in the future when that overflows.
pub(crate) fn deadline_after(timeout: Duration) -> Instant {
    let now = Instant::now();
    now.checked_add(timeout)
        .unwrap_or_else(|| now + Duration::from_secs(86_400 * 365))
}

/// Firmware string of a STATUS, e.g. `1.0`.
pub(crate) fn firmware_string(status: &BoardStatus) -> String {
    format!("{}.{}", status.fw_major, status.fw_minor)
}

/// The error returned by a source used before `start` or after `stop`.
pub(crate) fn not_started(spec: &str) -> SourceError {
    SourceError::new(
        ErrorKind::Config,
        format!("{spec} is not started: call start() first"),
    )
}

/// The side-event and frame-tap accessors of a CAN source, delegated to its
/// [`CanFront`] field `front` (the SLCAN and SocketCAN sources share them).
macro_rules! can_front_accessors {
    () => {
        /// Takes the queued side events, oldest first.
        pub fn drain_side_events(&mut self) -> Vec<crate::transport::TransportEvent> {
            self.front.side.drain()
        }

        /// Side events dropped because the queue was full.
        pub fn side_events_dropped(&self) -> u64 {
            self.front.side.dropped()
        }

        /// Changes the side-event queue's capacity.
        pub fn set_side_event_capacity(&mut self, capacity: usize) {
            self.front.side.set_capacity(capacity);
        }

        /// Installs a raw-frame tap (replacing any earlier one).
        pub fn set_frame_tap(&mut self, tap: crate::transport::FrameTap) {
            self.front.tap = tap;
        }

        /// Takes the frames a buffering tap holds.
        pub fn take_tapped_frames(&mut self) -> Vec<crate::transport::TappedFrame> {
            self.front.tap.take()
        }

        /// Frames a buffering tap dropped because nobody drained it in time.
        pub fn tapped_frames_dropped(&self) -> u64 {
            self.front.tap.dropped()
        }
    };
}
pub(crate) use can_front_accessors;

/// The shared CAN back half: frames in (with host time), [`SourceEvent`]s
/// and side events out.
#[derive(Debug)]
pub(crate) struct CanFront {
    pub(crate) decoder: CanDecoder,
    pub(crate) pending: VecDeque<SourceEvent>,
    pub(crate) side: SideQueue,
    pub(crate) tap: FrameTap,
    pub(crate) status: Option<BoardStatus>,
    layout: CanLayout,
    config: CanConfig,
}

impl CanFront {
    pub(crate) fn new(layout: CanLayout, config: CanConfig) -> Result<Self, SourceError> {
        let decoder = Self::decoder(&layout, config)?;
        Ok(Self {
            decoder,
            pending: VecDeque::new(),
            side: SideQueue::default(),
            tap: FrameTap::Off,
            status: None,
            layout,
            config,
        })
    }

    fn decoder(layout: &CanLayout, config: CanConfig) -> Result<CanDecoder, SourceError> {
        CanDecoder::new(layout.clone(), config)
            .map_err(|e| SourceError::new(ErrorKind::Config, format!("CAN decoder settings: {e}")))
    }

    /// A fresh decoder for a new run (pending events dropped, status forgotten).
    pub(crate) fn reset(&mut self) -> Result<(), SourceError> {
        self.decoder = Self::decoder(&self.layout, self.config)?;
        self.pending.clear();
        self.status = None;
        Ok(())
    }

    pub(crate) fn push(
        &mut self,
        frame: &CanFrame,
        host_time_ns: u64,
        adapter_time_ms: Option<u16>,
    ) {
        self.tap.tap(TappedFrame {
            host_time_ns,
            frame: *frame,
            adapter_time_ms,
        });
        let Self {
            decoder,
            pending,
            side,
            status,
            ..
        } = self;
        decoder.push_with(frame, Some(host_time_ns), &mut |e| {
            handle_can_event(e, host_time_ns, pending, side, status)
        });
    }

    /// Ends the stream (counts an open incomplete sample).
    pub(crate) fn finish(&mut self, host_time_ns: u64) {
        let Self {
            decoder,
            pending,
            side,
            status,
            ..
        } = self;
        decoder.finish_with(&mut |e| handle_can_event(e, host_time_ns, pending, side, status));
    }

    /// [`Source::tap_can_frames`]: installs a buffering tap unless one is there
    /// (a callback tap is replaced).
    pub(crate) fn tap_can_frames(&mut self) -> bool {
        if !matches!(self.tap, FrameTap::Buffer { .. }) {
            self.tap = FrameTap::buffer(DEFAULT_TAP_CAPACITY);
        }
        true
    }

    /// [`Source::drain_can_frames`].
    pub(crate) fn drain_can_frames(&mut self, out: &mut Vec<(Option<u64>, CanFrame)>) {
        if let FrameTap::Buffer { frames, .. } = &mut self.tap {
            out.extend(frames.drain(..).map(|t| (Some(t.host_time_ns), t.frame)));
        }
    }

    /// Fills the status-derived fields of `info`.
    pub(crate) fn describe(&self, info: &mut SourceInfo) {
        if let Some(s) = &self.status {
            info.firmware = Some(firmware_string(s));
            info.sample_rate_hz = Some(f64::from(s.fs_hz));
        }
    }
}

fn handle_can_event(
    e: CanEvent,
    host_time_ns: u64,
    pending: &mut VecDeque<SourceEvent>,
    side: &mut SideQueue,
    status: &mut Option<BoardStatus>,
) {
    match e {
        CanEvent::Sample(s) => pending.push_back(SourceEvent::Sample(SampleEvent {
            raw: s.raw,
            host_time_ns: s.host_time_ns.or(Some(host_time_ns)),
            truth: None,
        })),
        CanEvent::Status(s) => {
            *status = Some(s);
            pending.push_back(SourceEvent::Status(s));
        }
        CanEvent::BoardTime {
            seq,
            board_time_us,
            host_time_ns: h,
        } => side.push(TransportEvent::BoardTime {
            seq,
            board_time_us,
            host_time_ns: h.unwrap_or(host_time_ns),
        }),
        CanEvent::MotorFeedback(feedback) => side.push(TransportEvent::MotorFeedback {
            feedback,
            host_time_ns,
        }),
        CanEvent::MotorCommand(command) => side.push(TransportEvent::MotorCommand {
            command,
            host_time_ns,
        }),
        CanEvent::Problem(problem) => side.push(TransportEvent::Problem {
            layer: Layer::Can,
            problem,
            host_time_ns,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        assert_eq!(
            TransportSpec::parse("serial:/dev/ttyUSB0"),
            Ok(Some(TransportSpec::Serial {
                path: "/dev/ttyUSB0".into()
            }))
        );
        assert_eq!(
            TransportSpec::parse("slcan:COM3"),
            Ok(Some(TransportSpec::Slcan {
                path: "COM3".into()
            }))
        );
        assert_eq!(
            TransportSpec::parse("can:vcan0").map(|s| s.map(|s| s.spec())),
            Ok(Some("can:vcan0".to_string()))
        );
        assert_eq!(TransportSpec::parse("mock:free-swing"), Ok(None));
        assert_eq!(TransportSpec::parse("nothing"), Ok(None));
        let e = TransportSpec::parse("serial:").expect_err("an error");
        assert_eq!(e.kind(), ErrorKind::Config);
        assert!(e.message.contains("serial:/dev/ttyUSB0"), "{e}");
    }

    #[test]
    fn side_queue_is_bounded() {
        let mut q = SideQueue::new(2);
        for i in 0..5 {
            q.push(TransportEvent::Unreadable {
                message: i.to_string(),
                host_time_ns: i,
            });
        }
        assert_eq!(q.dropped(), 3);
        let got = q.drain();
        assert_eq!(got.len(), 2);
        assert!(matches!(
            &got[0],
            TransportEvent::Unreadable {
                host_time_ns: 3,
                ..
            }
        ));
        assert!(q.is_empty());
    }

    #[test]
    fn frame_tap_buffers_and_counts_drops() {
        let f = CanFrame::new(0x120, &[1]).expect("valid");
        let mut tap = FrameTap::buffer(1);
        for t in 0..3 {
            tap.tap(TappedFrame {
                host_time_ns: t,
                frame: f,
                adapter_time_ms: None,
            });
        }
        assert_eq!(tap.dropped(), 2);
        assert_eq!(tap.take().len(), 1);
        assert!(tap.take().is_empty());
        assert!(format!("{tap:?}").contains("Buffer"));
    }

    #[test]
    fn time_helpers() {
        assert_eq!(system_time_ns(UNIX_EPOCH), 0);
        assert_eq!(
            system_time_ns(UNIX_EPOCH + Duration::from_nanos(1_700_000_000_123_456_789)),
            1_700_000_000_123_456_789
        );
        assert!(host_time_ns() > 1_600_000_000_000_000_000);
        let _ = deadline_after(Duration::MAX);
    }
}
