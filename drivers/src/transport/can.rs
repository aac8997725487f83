//! The board's CAN frames from a bus (`can:IFACE`) as a [`Source`].
//!
//! [`CanBusSource`] reads a [`FrameLink`]: a SocketCAN interface it opens at
//! each [`Source::start`] ([`CanBusSource::socketcan`], Linux only, kernel
//! receive timestamps, error frames on; see
//! [`SocketCanLink`](crate::link::SocketCanLink)), or a link it is given
//! ([`CanBusSource::from_link`], e.g. a
//! [`MemoryFrameLink`](crate::link::MemoryFrameLink)). Each frame goes, with
//! its receive time, to the raw-frame tap ([`Source::can_tap`]) and to a
//! [`CanDecoder`](acc8r_proto::can::CanDecoder) (the ICD's frame map by
//! default): samples come out with their board time measured (a TIME frame
//! for their `seq`) or extrapolated, problems on [`Layer::Can`] with frame
//! indices. Error frames are counted as `error_frame`; they do not stop the
//! source. Something the link could not read as a classic frame is a
//! `unsupported` problem on [`Layer::Link`] (position: the index of the item
//! on the link).
//!
//! A link that goes down or away mid-run ends the source with
//! [`ErrorKind::Disconnected`] naming it, on every later call. Frames this
//! source sends are not received back by it.

use std::time::Duration;

use super::can_front::CanFront;
use super::default_layout;
use super::port::{pump, Front, Port};
use crate::link::{CanFrameSink, FrameLink, FrameRead};
use crate::source::{
    CanTap, Control, ErrorKind, Layer, Source, SourceError, SourceEvent, SourceInfo,
};
use acc8r_proto::can::{CanConfig, CanLayout};
use acc8r_proto::frame::CanFrame;
use acc8r_proto::stats::{DecodeStats, Detail, PositionUnit, ProblemKind};

/// How a CAN bus source decodes.
#[derive(Debug, Clone, PartialEq)]
pub struct CanBusConfig {
    /// The frame map. Default [`CanLayout::acc8r`].
    pub layout: CanLayout,
    /// CAN decoder settings.
    pub can_config: CanConfig,
}

impl CanBusConfig {
    /// The defaults with the ICD's frame map.
    pub fn new() -> Result<Self, SourceError> {
        Ok(Self::with_layout(default_layout()?))
    }

    /// The defaults with another frame map.
    pub fn with_layout(layout: CanLayout) -> Self {
        Self {
            layout,
            can_config: CanConfig::default(),
        }
    }
}

/// The link's own problems (items it could not read as frames).
#[derive(Debug)]
struct BusFront {
    can: CanFront,
    link: DecodeStats,
}

impl BusFront {
    fn push(&mut self, read: FrameRead) {
        let at = self.link.consumed;
        self.link.consumed += 1;
        match read {
            FrameRead::Frame {
                frame,
                host_time_ns,
            } => {
                self.link.frames += 1;
                self.can.push(&frame, host_time_ns, None);
            }
            FrameRead::Unreadable { host_time_ns } => {
                let problem = self
                    .link
                    .record(ProblemKind::Unsupported, 1, at, Detail::None);
                self.can.problem(Layer::Link, problem, host_time_ns);
            }
        }
    }
}

impl Front for BusFront {
    fn finish(&mut self, t: Option<u64>) {
        self.can.finish(t);
    }

    fn pop(&mut self) -> Option<SourceEvent> {
        self.can.pop()
    }
}

/// The board's CAN stream from a bus. See the [module docs](self).
#[derive(Debug)]
pub struct CanBusSource {
    port: Port<dyn FrameLink>,
    front: BusFront,
}

impl CanBusSource {
    /// A source on a link it is given (kept across stop and start); its spec
    /// is `can:` and the link's name.
    pub fn from_link(link: Box<dyn FrameLink>, config: CanBusConfig) -> Result<Self, SourceError> {
        let spec = format!("can:{}", link.name());
        Self::build(Port::given(spec, link), config)
    }

    /// A source on a SocketCAN interface, opened at each [`Source::start`]
    /// (Linux only).
    #[cfg(target_os = "linux")]
    pub fn socketcan(
        link: crate::link::SocketCanConfig,
        config: CanBusConfig,
    ) -> Result<Self, SourceError> {
        let spec = format!("can:{}", link.iface);
        let opener = Box::new(move || {
            crate::link::SocketCanLink::open(&link).map(|l| Box::new(l) as Box<dyn FrameLink>)
        });
        Self::build(Port::opened_by(spec, opener), config)
    }

    /// A source for `can:IFACE` with the defaults (Linux only).
    #[cfg(target_os = "linux")]
    pub fn from_spec(spec: &str) -> Result<Self, SourceError> {
        match super::TransportSpec::parse(spec)? {
            Some(super::TransportSpec::Can { iface }) => Self::socketcan(
                crate::link::SocketCanConfig::new(iface),
                CanBusConfig::new()?,
            ),
            _ => Err(SourceError::new(
                ErrorKind::Config,
                format!("`{spec}` is not a SocketCAN source: write `can:IFACE`, e.g. `can:can0`"),
            )),
        }
    }

    fn build(port: Port<dyn FrameLink>, config: CanBusConfig) -> Result<Self, SourceError> {
        Ok(Self {
            port,
            front: BusFront {
                can: CanFront::new(config.layout, config.can_config)?,
                link: DecodeStats::new(PositionUnit::Frame),
            },
        })
    }

    /// The CAN sample assembler's totals (positions are frame indices; reset
    /// by each [`Source::start`]).
    pub fn stats(&self) -> &DecodeStats {
        self.front.can.decoder.stats()
    }

    /// The link's totals: items received, and those that were no frame.
    pub fn link_stats(&self) -> &DecodeStats {
        &self.front.link
    }

    /// The frame map.
    pub fn layout(&self) -> &CanLayout {
        self.front.can.layout()
    }

    /// Queues a raw frame on the bus. A full transmit queue is
    /// [`ErrorKind::Bus`], not a disconnect.
    pub fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        self.port.send(frame)
    }
}

impl CanFrameSink for CanBusSource {
    /// [`CanBusSource::send_frame`].
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        self.port.send(frame)
    }
}

super::can_front::can_control!(CanBusSource);

impl Source for CanBusSource {
    /// Opens the link and resets the decoder and its totals.
    fn start(&mut self) -> Result<(), SourceError> {
        self.front.can.reset();
        self.front.link = DecodeStats::new(PositionUnit::Frame);
        self.port.start()
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        pump(
            &mut self.port,
            &mut self.front,
            timeout,
            |port, front, t| {
                if let Some(read) = port.recv(t) {
                    front.push(read);
                }
            },
        )
    }

    /// Closes the link. Stopping a closed or failed source is not an error.
    fn stop(&mut self) -> Result<(), SourceError> {
        self.port.stop();
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        let mut info = SourceInfo {
            backend: "can".into(),
            spec: self.port.spec().to_owned(),
            port: Some(self.port.spec()["can:".len()..].to_owned()),
            ..SourceInfo::default()
        };
        if let Some(link) = self.port.link_ref() {
            link.describe(&mut info.details);
        }
        self.front.can.describe(&mut info);
        info
    }

    /// Two layers: `can` (the sample assembler) and `link` (items that were
    /// no frame).
    fn decode_stats(&self) -> Vec<(Layer, DecodeStats)> {
        vec![
            (Layer::Can, *self.front.can.decoder.stats()),
            (Layer::Link, self.front.link),
        ]
    }

    fn can_tap(&mut self) -> Option<&mut dyn CanTap> {
        Some(&mut self.front.can.tap)
    }

    fn control(&mut self) -> Option<&mut dyn Control> {
        Some(self)
    }
}
