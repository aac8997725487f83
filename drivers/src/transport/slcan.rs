//! The board's CAN frames through a serial SLCAN (Lawicel) adapter
//! (`slcan:PATH`) as a [`Source`].
//!
//! # Setup
//!
//! [`SlcanSource::start`] opens the adapter's serial port ([`SlcanSource::new`]:
//! exclusively, 8N1, 921600 baud unless told otherwise; CDC-ACM adapters
//! ignore the baud; what the OS had buffered is discarded), or takes the
//! [`ByteLink`] it was given ([`SlcanSource::from_link`]), and runs the
//! codec's open handshake, [`SlcanSetup`] (its docs tell the rules), over it:
//! `C\r` (any reply or none accepted), `Sn\r` ([`SlcanConfig::bitrate`],
//! `S8` = 1 Mbit/s by default; must be accepted), `Z1\r`/`Z0\r` only if
//! [`SlcanConfig::timestamps`] asks (a refusal is accepted), `O\r` (a refusal
//! is an error; no reply is accepted only if frames arrive instead), waiting
//! up to [`SlcanConfig::reply_timeout`] for each reply. The source writes what
//! the handshake hands out, reads with what is left of the reply timeout, and
//! passes the frames, problems and replies read while waiting for `O` on as
//! when running (below); from `O` on, the handshake's [`SlcanDecoder`] is the
//! running one, counting BELL replies (the adapter refusing a frame the host
//! sent) as `adapter_error`.
//!
//! A refusal fails `start` with [`ErrorKind::Config`], no reply with
//! [`ErrorKind::Timeout`] (the message names the adapter, and the serial baud
//! for an unanswered `Sn`); the port dying mid-setup is
//! [`ErrorKind::Disconnected`]. The replies to `C` and `Z` are noted in
//! [`SourceInfo::details`] (`close_reply`, `timestamps`).
//!
//! # Running
//!
//! Received frames go, with the receive time of the read that brought them,
//! to the raw-frame tap ([`Source::can_tap`]) and to a
//! [`CanDecoder`](acc8r_proto::can::CanDecoder) with [`CanLayout::acc8r`] by
//! default. The adapter's own timestamps, when on, are passed to the tap only
//! (they wrap every minute). Line-codec problems come out as
//! [`SourceEvent::Problem`]s on [`Layer::Slcan`] (byte offsets from the first
//! byte after `O`), assembler problems on [`Layer::Can`] (frame indices),
//! other adapter lines as [`SourceEvent::AdapterReply`]. [`Source::stop`]
//! sends `C\r` and closes the port.
//!
//! The serial link must carry about 22 bytes per frame, 3 frames per sample:
//! 33 kB/s at 500 Hz, so 921600 baud suffices up to about 1400 Hz.

use std::time::{Duration, Instant};

use super::can_front::CanFront;
use super::port::{pump_bytes, ByteFront, Front, Port};
use super::serial::{DEFAULT_WRITE_TIMEOUT, READ_CHUNK};
use super::{default_layout, TransportSpec};
use crate::link::{ByteLink, CanFrameSink, SerialPortConfig};
use crate::source::{
    CanTap, Control, ErrorKind, Layer, Source, SourceError, SourceEvent, SourceInfo,
};
use acc8r_proto::can::{CanConfig, CanLayout};
use acc8r_proto::frame::CanFrame;
use acc8r_proto::slcan::{
    self as codec, setup, Bitrate, Reply, SetupConfig, SetupError, SetupState, SlcanDecoder,
    SlcanEvent, SlcanSetup,
};
use acc8r_proto::stats::DecodeStats;

/// Default time to wait for the adapter's reply to a setup command.
pub const DEFAULT_REPLY_TIMEOUT: Duration = setup::DEFAULT_REPLY_TIMEOUT;

/// How to talk to an SLCAN adapter.
#[derive(Debug, Clone, PartialEq)]
pub struct SlcanConfig {
    /// CAN bus bit rate. Default `S8`, 1 Mbit/s (ICD section 1).
    pub bitrate: Bitrate,
    /// `Some(true)` sends `Z1` (adapter timestamps on), `Some(false)` `Z0`,
    /// `None` (default) neither.
    pub timestamps: Option<bool>,
    /// How long to wait for each setup reply. Default 500 ms.
    pub reply_timeout: Duration,
    /// Time allowed for one write.
    pub write_timeout: Duration,
    /// The frame map. Default [`CanLayout::acc8r`].
    pub layout: CanLayout,
    /// CAN decoder settings.
    pub can_config: CanConfig,
}

impl SlcanConfig {
    /// The defaults with the ICD's frame map.
    pub fn new() -> Result<Self, SourceError> {
        Ok(Self::with_layout(default_layout()?))
    }

    /// The defaults with another frame map.
    pub fn with_layout(layout: CanLayout) -> Self {
        Self {
            bitrate: Bitrate::S8,
            timestamps: None,
            reply_timeout: DEFAULT_REPLY_TIMEOUT,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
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

/// The line decoder in front of the CAN back half.
#[derive(Debug)]
struct SlcanFront {
    lines: SlcanDecoder,
    can: CanFront,
}

impl SlcanFront {
    /// Feeds `bytes` (or, with `None`, the end of the stream) to the line
    /// decoder and on to the CAN front.
    fn feed(&mut self, bytes: Option<&[u8]>, t: Option<u64>) {
        let Self { lines, can } = self;
        let mut handle = |e| forward(can, e, t);
        match bytes {
            Some(b) => lines.push_with(b, &mut handle),
            None => lines.finish_with(&mut handle),
        }
    }
}

/// Hands a line event read at `t` to the CAN front: frames to the decoder
/// and the tap, problems on [`Layer::Slcan`], other lines as
/// [`SourceEvent::AdapterReply`]; acknowledgements and refusals (the latter
/// already counted as a problem) go no further.
fn forward(can: &mut CanFront, e: SlcanEvent, t: Option<u64>) {
    match e {
        SlcanEvent::Frame {
            frame,
            timestamp_ms,
        } => can.push(&frame, t, timestamp_ms),
        SlcanEvent::Reply(r) => can.pending.push_back(SourceEvent::AdapterReply {
            line: r.as_str().to_string(),
            host_time_ns: t,
        }),
        SlcanEvent::Problem(problem) => can.problem(Layer::Slcan, problem, t),
        SlcanEvent::Accepted | SlcanEvent::Transmitted { .. } | SlcanEvent::Refused => {}
    }
}

impl ByteFront for SlcanFront {
    fn push(&mut self, bytes: &[u8], t: Option<u64>) {
        self.feed(Some(bytes), t);
    }
}

impl Front for SlcanFront {
    fn finish(&mut self, t: Option<u64>) {
        self.feed(None, t);
        self.can.finish(t);
    }

    fn pop(&mut self) -> Option<SourceEvent> {
        self.can.pop()
    }
}

/// The board's CAN stream through an SLCAN adapter. See the [module docs](self).
#[derive(Debug)]
pub struct SlcanSource {
    config: SlcanConfig,
    port_config: Option<SerialPortConfig>,
    port: Port<dyn ByteLink>,
    front: SlcanFront,
    buf: Vec<u8>,
    notes: Vec<(String, String)>,
}

impl SlcanSource {
    /// A source on the adapter at serial port `port`, opened at each [`Source::start`].
    pub fn new(port: SerialPortConfig, config: SlcanConfig) -> Result<Self, SourceError> {
        Self::build(Port::serial("slcan", &port), Some(port), config)
    }

    /// A source on a link to the adapter it is given (kept across stop and
    /// start); its spec is `slcan:` and the link's name.
    pub fn from_link(link: Box<dyn ByteLink>, config: SlcanConfig) -> Result<Self, SourceError> {
        Self::build(Port::on_link("slcan", link), None, config)
    }

    fn build(
        port: Port<dyn ByteLink>,
        port_config: Option<SerialPortConfig>,
        config: SlcanConfig,
    ) -> Result<Self, SourceError> {
        let can = CanFront::new(config.layout.clone(), config.can_config)?;
        Ok(Self {
            config,
            port_config,
            port,
            front: SlcanFront {
                lines: SlcanDecoder::at_line_boundary(),
                can,
            },
            buf: vec![0; READ_CHUNK],
            notes: Vec::new(),
        })
    }

    /// A source for `slcan:PATH` with the defaults and a bus bit rate in bit/s
    /// (`None`: 1 Mbit/s).
    pub fn from_spec(spec: &str, bitrate_bps: Option<u32>) -> Result<Self, SourceError> {
        match TransportSpec::parse(spec)? {
            Some(TransportSpec::Slcan { path }) => {
                let mut config = SlcanConfig::new()?;
                if let Some(bps) = bitrate_bps {
                    config.set_bitrate_bps(bps)?;
                }
                Self::new(SerialPortConfig::new(path), config)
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

    /// The port it opens (`None` for a source on a given link).
    pub fn port_config(&self) -> Option<&SerialPortConfig> {
        self.port_config.as_ref()
    }

    /// The CAN sample assembler's totals (positions are frame indices; reset
    /// by each [`Source::start`]).
    pub fn stats(&self) -> &DecodeStats {
        self.front.can.decoder.stats()
    }

    /// The SLCAN line codec's totals from `O` on (positions are byte offsets
    /// from the first byte after `O` was sent): bad lines, `adapter_error`
    /// for each BELL.
    pub fn line_stats(&self) -> &DecodeStats {
        self.front.lines.stats()
    }

    /// Writes `frame` as an SLCAN `t`/`T`/`r`/`R` line. The adapter's
    /// acknowledgement arrives later and is not waited for; a refusal (BELL)
    /// is counted as `adapter_error` on [`Layer::Slcan`].
    pub fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        let mut line = Vec::with_capacity(32);
        codec::encode_frame(frame, None, &mut line).map_err(|e| {
            SourceError::new(ErrorKind::Unsupported, format!("{}: {e}", self.port.spec()))
        })?;
        self.port.write(&line, "a frame", self.config.write_timeout)
    }

    fn adapter(&self) -> String {
        format!("SLCAN adapter {}", &self.port.spec()["slcan:".len()..])
    }

    /// Runs the open handshake `setup` over the port: writes its commands,
    /// reads each reply within what is left of the reply timeout, and hands
    /// the events read while waiting for `O` to the CAN front.
    fn handshake(&mut self, setup: &mut SlcanSetup) -> Result<(), SourceError> {
        let mut written = Instant::now();
        loop {
            match setup.state() {
                SetupState::Open => return Ok(()),
                SetupState::Failed(e) => return Err(self.setup_error(e)),
                _ => {}
            }
            if let Some(command) = setup.poll_transmit() {
                let what = String::from_utf8_lossy(command.strip_suffix(b"\r").unwrap_or(command))
                    .into_owned();
                self.port.write(command, &what, self.config.write_timeout)?;
                written = Instant::now();
            }
            let Some(timeout) = setup.reply_timeout() else {
                // Not reached: an open handshake waits after each command.
                return Err(SourceError::new(
                    ErrorKind::Io,
                    format!(
                        "{}: the setup stopped in {:?}",
                        self.adapter(),
                        setup.state()
                    ),
                ));
            };
            let left = timeout.saturating_sub(written.elapsed());
            let (n, t) = match self.port.read(&mut self.buf, left) {
                Some(c) => (c.len, c.host_time_ns),
                None => (0, None),
            };
            setup.push(&self.buf[..n], written.elapsed());
            while let Some(e) = setup.poll_event() {
                forward(&mut self.front.can, e, t);
            }
            self.port.link()?;
        }
    }

    /// `e` as the driver's error: the adapter's name first, and the serial
    /// baud rate in the question a bit-rate timeout asks.
    fn setup_error(&self, e: SetupError) -> SourceError {
        let kind = if e.is_timeout() {
            ErrorKind::Timeout
        } else {
            ErrorKind::Config
        };
        let baud = self.port_config.as_ref().map(|p| p.baud);
        SourceError::new(
            kind,
            format!("{} {}", self.adapter(), e.at_serial_baud(baud)),
        )
    }

    /// The handshake's replies worth keeping, for [`SourceInfo::details`].
    fn note_replies(&mut self, setup: &SlcanSetup) {
        if let Some(close) = setup.close_reply() {
            let note = match close {
                Some(Reply::Accepted) => "accepted",
                Some(Reply::Refused) => "refused (the channel was closed)",
                None => "none",
            };
            self.notes.push(("close_reply".into(), note.into()));
        }
        if let Some(reply) = setup.timestamps_reply() {
            let note = match (self.config.timestamps, reply) {
                (Some(true), Some(Reply::Accepted)) => "on",
                (_, Some(Reply::Accepted)) => "off",
                (_, Some(Reply::Refused)) => "refused by the adapter",
                (_, None) => "no reply",
            };
            self.notes.push(("timestamps".into(), note.into()));
        }
    }
}

impl CanFrameSink for SlcanSource {
    /// [`SlcanSource::send_frame`].
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        SlcanSource::send_frame(self, frame)
    }
}

super::can_front::can_control!(SlcanSource);

impl Source for SlcanSource {
    /// Opens the port, runs the setup of the [module docs](self) and resets
    /// the decoders and their totals. On a setup failure the port is closed.
    fn start(&mut self) -> Result<(), SourceError> {
        self.notes.clear();
        self.front.lines = SlcanDecoder::at_line_boundary();
        self.front.can.reset();
        self.port.start()?;
        let mut setup = SlcanSetup::open(SetupConfig {
            bitrate: self.config.bitrate,
            timestamps: self.config.timestamps,
            reply_timeout: self.config.reply_timeout,
        });
        let result = self.handshake(&mut setup);
        self.note_replies(&setup);
        // From `O` on (whether or not the channel opened), the handshake's
        // running decoder is the source's.
        self.front.lines = setup.into_decoder();
        if result.is_err() {
            self.port.stop();
        }
        result
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        pump_bytes(&mut self.port, &mut self.front, &mut self.buf, timeout)
    }

    /// Sends `C\r` (close the channel) and closes the port. Stopping a closed
    /// or failed source is not an error.
    fn stop(&mut self) -> Result<(), SourceError> {
        let result = if self.port.is_open() {
            self.port
                .write(codec::CLOSE, "C", self.config.write_timeout)
        } else {
            Ok(())
        };
        self.port.stop();
        result
    }

    fn info(&self) -> SourceInfo {
        let mut details = Vec::new();
        if let Some(p) = &self.port_config {
            details.push(("serial_baud".into(), p.baud.to_string()));
        }
        details.push((
            "can_bitrate_bps".into(),
            self.config.bitrate.bps().to_string(),
        ));
        details.extend(self.notes.iter().cloned());
        let mut info = SourceInfo {
            backend: "slcan".into(),
            spec: self.port.spec().to_owned(),
            port: Some(self.port.spec()["slcan:".len()..].to_owned()),
            details,
            ..SourceInfo::default()
        };
        self.front.can.describe(&mut info);
        info
    }

    /// Two layers: `slcan` (the line codec) and `can` (the sample assembler).
    fn decode_stats(&self) -> Vec<(Layer, DecodeStats)> {
        vec![
            (Layer::Slcan, *self.front.lines.stats()),
            (Layer::Can, *self.front.can.decoder.stats()),
        ]
    }

    fn can_tap(&mut self) -> Option<&mut dyn CanTap> {
        Some(&mut self.front.can.tap)
    }

    fn control(&mut self) -> Option<&mut dyn Control> {
        Some(self)
    }
}
