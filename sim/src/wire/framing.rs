//! Per-link framing: how one sample tick's messages become the link's units
//! of transmission, in the order the ICD sends them, and where each unit goes
//! next. On [`Link::Uart`], a STATUS packet when due and the SAMPLE packet; on
//! [`Link::Slcan`] and [`Link::Can`], STATUS and TIME frames when due and
//! ACC_A/B/C; then, with the simulated drive (`driven`), its MOTOR_FB; each frame through the [SLCAN adapter](super::slcan_adapter)
//! on SLCAN. Every unit then passes the [fault stage](super::faults). A byte
//! stream opens with one idle delimiter, so a decoder is in sync from its
//! first frame.

use acc8r_proto::can::{CanEncoder, CanLayout, CanSetupError};
use acc8r_proto::frame::CanFrame;
use acc8r_proto::uart;

use super::faults::{BusFrame, ByteNoise, Encoded, FaultStage};
use super::schedule::SampleTick;
use super::slcan_adapter::SlcanAdapter;
use super::{Link, WireStats};

/// Where a tick's output goes: bytes (UART, SLCAN) or frames (CAN).
#[derive(Debug)]
pub(super) enum Out<'a> {
    Bytes(&'a mut Vec<u8>),
    Frames(&'a mut Vec<CanFrame>),
}

impl Out<'_> {
    /// True when this output is the kind `link` produces.
    pub(super) fn fits(&self, link: Link) -> bool {
        matches!(self, Out::Frames(_)) == link.carries_frames()
    }

    /// Bytes or frames held.
    pub(super) fn len(&self) -> usize {
        match self {
            Out::Bytes(b) => b.len(),
            Out::Frames(f) => f.len(),
        }
    }
}

/// The stages a framed unit passes after framing, borrowed for one tick.
pub(super) struct Downstream<'a> {
    pub faults: &'a mut FaultStage,
    pub adapter: &'a SlcanAdapter,
    pub stats: &'a mut WireStats,
}

/// The link's encoders and the state of its byte stream.
#[derive(Debug, Clone)]
pub(super) struct Framing {
    link: Link,
    can: CanEncoder,
    /// Identifiers the frame map routes (garbage frames avoid them).
    known_ids: Vec<(u32, bool)>,
    /// The byte stream's opening delimiter is out.
    synced: bool,
    /// One encoded byte frame at a time.
    scratch: Vec<u8>,
}

impl Framing {
    pub(super) fn new(link: Link) -> Result<Self, CanSetupError> {
        let layout = CanLayout::acc8r()?;
        let known_ids = layout.messages().map(|(_, id, ext)| (id, ext)).collect();
        Ok(Self {
            link,
            can: CanEncoder::new(layout),
            known_ids,
            synced: false,
            scratch: Vec::with_capacity(64),
        })
    }

    /// Frames `tick` onto `out` (which [fits](Out::fits) the link): the
    /// opening delimiter, a garbage burst when the faults say so, then the
    /// tick's units. True when a fault hit one of the sample's own units.
    pub(super) fn put(
        &mut self,
        tick: &SampleTick,
        out: &mut Out<'_>,
        down: &mut Downstream<'_>,
    ) -> bool {
        let count = &mut down.stats.faults;
        match out {
            Out::Bytes(bytes) => {
                let noise = self.byte_noise();
                if !self.synced {
                    bytes.push(noise.delimiter());
                    self.synced = true;
                }
                down.faults.garbage_bytes(noise, bytes, count);
            }
            Out::Frames(frames) => down.faults.garbage_frames(&self.known_ids, frames, count),
        }
        match (self.link, out) {
            (Link::Uart, Out::Bytes(bytes)) => self.put_uart(tick, bytes, down),
            (_, out) => self.put_can(tick, out, down),
        }
    }

    /// How the link's bytes are damaged (only byte links get here).
    fn byte_noise(&self) -> ByteNoise {
        byte_noise(self.link).unwrap_or(ByteNoise::Slcan)
    }

    /// STATUS when due and the SAMPLE packet.
    fn put_uart(
        &mut self,
        tick: &SampleTick,
        out: &mut Vec<u8>,
        down: &mut Downstream<'_>,
    ) -> bool {
        if tick.samples_stopped {
            self.put_uart_feedback(tick, out, down);
            return false;
        }
        if let Some(status) = &tick.status {
            self.scratch.clear();
            uart::encode_status(status, &mut self.scratch);
            self.put_scratch(out, down);
            down.stats.status_sent += 1;
        }
        self.scratch.clear();
        uart::encode_sample(&tick.sample, &mut self.scratch);
        let damaged = self.put_scratch(out, down);
        self.put_uart_feedback(tick, out, down);
        damaged
    }

    /// The drive's MOTOR_FB packet of the tick, if any.
    fn put_uart_feedback(
        &mut self,
        tick: &SampleTick,
        out: &mut Vec<u8>,
        down: &mut Downstream<'_>,
    ) {
        if let Some(fb) = &tick.motor_feedback {
            self.scratch.clear();
            uart::encode_motor_feedback(fb, &mut self.scratch);
            self.put_scratch(out, down);
            down.stats.motor_feedback_sent += 1;
        }
    }

    /// The byte frame in `scratch` through the faults to `out`.
    fn put_scratch(&mut self, out: &mut Vec<u8>, down: &mut Downstream<'_>) -> bool {
        let unit = Encoded {
            noise: self.byte_noise(),
            bytes: &mut self.scratch,
        };
        down.faults.send(unit, out, &mut down.stats.faults)
    }

    /// STATUS and TIME when due, then ACC_A/B/C (reordered when the faults
    /// say so).
    fn put_can(&mut self, tick: &SampleTick, out: &mut Out<'_>, down: &mut Downstream<'_>) -> bool {
        let sample = &tick.sample;
        let t_us = sample.board_time_us;
        if tick.samples_stopped {
            self.put_can_feedback(tick, t_us, out, down);
            return false;
        }
        if let Some(status) = &tick.status {
            if let Ok(frame) = self.can.encode_status(status) {
                self.put_can_frame(frame, t_us, out, down);
                down.stats.status_sent += 1;
            }
            let time = self.can.encode_time(sample.seq, t_us);
            self.put_can_frame(time, t_us, out, down);
            down.stats.time_sent += 1;
        }
        let Ok(mut frames) = self.can.encode_sample(sample) else {
            return false;
        };
        down.faults.reorder(&mut frames, &mut down.stats.faults);
        let mut damaged = false;
        for frame in frames {
            damaged |= self.put_can_frame(frame, t_us, out, down);
        }
        self.put_can_feedback(tick, t_us, out, down);
        damaged
    }

    /// The drive's MOTOR_FB frame of the tick, if any.
    fn put_can_feedback(
        &mut self,
        tick: &SampleTick,
        t_us: u64,
        out: &mut Out<'_>,
        down: &mut Downstream<'_>,
    ) {
        if let Some(fb) = &tick.motor_feedback {
            if let Ok(frame) = self.can.encode_motor_feedback(fb) {
                self.put_can_frame(frame, t_us, out, down);
                down.stats.motor_feedback_sent += 1;
            }
        }
    }

    /// One CAN frame, at bus time `t_us`, through the faults: onto the bus,
    /// or through the adapter as an SLCAN line.
    fn put_can_frame(
        &mut self,
        frame: CanFrame,
        t_us: u64,
        out: &mut Out<'_>,
        down: &mut Downstream<'_>,
    ) -> bool {
        match out {
            Out::Frames(frames) => {
                down.faults
                    .send(BusFrame::new(frame), frames, &mut down.stats.faults)
            }
            Out::Bytes(bytes) => {
                self.scratch.clear();
                down.adapter.forward(&frame, t_us, &mut self.scratch)
                    && self.put_scratch(bytes, down)
            }
        }
    }
}

/// The kind of byte stream `link` carries; `None` on CAN, whose frames are
/// not bytes.
pub(super) fn byte_noise(link: Link) -> Option<ByteNoise> {
    match link {
        Link::Uart => Some(ByteNoise::Uart),
        Link::Slcan => Some(ByteNoise::Slcan),
        Link::Can => None,
    }
}
