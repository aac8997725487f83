//! The CAN back half shared by the SLCAN, CAN bus and candump sources:
//! frames in (with receive time), [`SourceEvent`]s out, and the raw-frame tap.

use std::collections::VecDeque;

use super::port::Front;
use super::{firmware_string, Layer};
use crate::source::{
    BoardStatus, CanTap, ErrorKind, ProblemEvent, SampleEvent, SourceError, SourceEvent,
    SourceInfo, TappedFrame,
};
use acc8r_proto::can::{CanConfig, CanDecoder, CanEncoder, CanEvent, CanLayout};
use acc8r_proto::{CanFrame, MotorCommand, Problem};

/// The buffering raw-frame tap of a CAN source (off until `keep_frames`).
#[derive(Debug, Default)]
pub(crate) struct FrameBuffer {
    frames: Option<Vec<TappedFrame>>,
    capacity: usize,
    dropped: u64,
}

impl FrameBuffer {
    fn tap(&mut self, frame: TappedFrame) {
        if let Some(frames) = self.frames.as_mut() {
            if frames.len() < self.capacity {
                frames.push(frame);
            } else {
                self.dropped += 1;
            }
        }
    }
}

impl CanTap for FrameBuffer {
    fn keep_frames(&mut self, capacity: usize) {
        self.capacity = capacity;
        self.frames.get_or_insert_with(Vec::new);
    }

    fn drain_frames(&mut self, out: &mut Vec<TappedFrame>) {
        if let Some(frames) = self.frames.as_mut() {
            out.append(frames);
        }
    }

    fn frames_dropped(&self) -> u64 {
        self.dropped
    }
}

/// Frames in, events out.
#[derive(Debug)]
pub(crate) struct CanFront {
    pub(crate) decoder: CanDecoder,
    pub(crate) pending: VecDeque<SourceEvent>,
    pub(crate) tap: FrameBuffer,
    pub(crate) status: Option<BoardStatus>,
    encoder: CanEncoder,
}

impl CanFront {
    pub(crate) fn new(layout: CanLayout, config: CanConfig) -> Result<Self, SourceError> {
        let encoder = CanEncoder::new(layout.clone());
        let decoder = CanDecoder::new(layout, config).map_err(|e| {
            SourceError::new(ErrorKind::Config, format!("CAN decoder settings: {e}"))
        })?;
        Ok(Self {
            decoder,
            pending: VecDeque::new(),
            tap: FrameBuffer::default(),
            status: None,
            encoder,
        })
    }

    /// A fresh decoder for a new run (pending events dropped, status
    /// forgotten); the tap stays as it is.
    pub(crate) fn reset(&mut self) {
        self.decoder.reset();
        self.pending.clear();
        self.status = None;
    }

    pub(crate) fn layout(&self) -> &CanLayout {
        self.decoder.layout()
    }

    /// The MOTOR_CMD frame of the map for `command` (`spec` names the source).
    pub(crate) fn motor_frame(
        &self,
        spec: &str,
        command: &MotorCommand,
    ) -> Result<CanFrame, SourceError> {
        self.encoder
            .encode_motor_command(command)
            .map_err(|e| SourceError::new(ErrorKind::Config, format!("{spec}: MOTOR_CMD: {e}")))
    }

    /// A received frame: tapped, then decoded.
    pub(crate) fn push(
        &mut self,
        frame: &CanFrame,
        host_time_ns: Option<u64>,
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
            status,
            ..
        } = self;
        decoder.push_with(frame, host_time_ns, &mut |e| {
            can_event(e, host_time_ns, pending, status)
        });
    }

    /// A problem found by another layer, in stream order.
    pub(crate) fn problem(&mut self, layer: Layer, problem: Problem, host_time_ns: Option<u64>) {
        self.pending.push_back(SourceEvent::Problem(ProblemEvent {
            layer,
            problem,
            host_time_ns,
        }));
    }

    /// Fills the status-derived fields of `info`.
    pub(crate) fn describe(&self, info: &mut SourceInfo) {
        if let Some(s) = &self.status {
            info.firmware = Some(firmware_string(s));
            info.sample_rate_hz = Some(f64::from(s.fs_hz));
        }
    }
}

impl Front for CanFront {
    /// Ends the stream (counts an open incomplete sample).
    fn finish(&mut self, host_time_ns: Option<u64>) {
        let Self {
            decoder,
            pending,
            status,
            ..
        } = self;
        decoder.finish_with(&mut |e| can_event(e, host_time_ns, pending, status));
    }

    fn pop(&mut self) -> Option<SourceEvent> {
        self.pending.pop_front()
    }
}

/// [`Control`](crate::Control) for a CAN source `$t` with fields `port`
/// and `front.can` and an inherent `send_frame`: board commands refused,
/// MOTOR_CMD laid out by the frame map; not started first.
macro_rules! can_control {
    ($t:ty) => {
        impl crate::source::Control for $t {
            /// Always `Unsupported` once started: START, STOP and SET_RATE are
            /// UART packets; on CAN the board always streams (ICD section 5).
            fn send(&mut self, command: &acc8r_proto::Command) -> Result<(), SourceError> {
                self.port.link()?;
                Err(crate::transport::uart_only(self.port.spec(), command))
            }

            /// A hip-drive MOTOR_CMD, laid out by the frame map.
            fn send_motor(
                &mut self,
                command: &acc8r_proto::MotorCommand,
            ) -> Result<(), SourceError> {
                self.port.link()?;
                let frame = self.front.can.motor_frame(self.port.spec(), command)?;
                self.send_frame(&frame)
            }
        }
    };
}
pub(crate) use can_control;

fn can_event(
    e: CanEvent,
    t: Option<u64>,
    pending: &mut VecDeque<SourceEvent>,
    status: &mut Option<BoardStatus>,
) {
    pending.push_back(match e {
        CanEvent::Sample(s) => SourceEvent::Sample(SampleEvent {
            raw: s.raw,
            host_time_ns: s.host_time_ns.or(t),
            board_time: s.board_time.into(),
            truth: None,
        }),
        CanEvent::Status(s) => {
            *status = Some(s);
            SourceEvent::Status {
                status: s,
                host_time_ns: t,
            }
        }
        CanEvent::BoardTime {
            seq,
            board_time_us,
            host_time_ns,
        } => SourceEvent::BoardTime {
            seq,
            board_time_us,
            host_time_ns: host_time_ns.or(t),
        },
        CanEvent::MotorFeedback(feedback) => SourceEvent::MotorFeedback {
            feedback,
            host_time_ns: t,
        },
        CanEvent::MotorCommand(command) => SourceEvent::MotorCommand {
            command,
            host_time_ns: t,
        },
        CanEvent::Problem(problem) => SourceEvent::Problem(ProblemEvent {
            layer: Layer::Can,
            problem,
            host_time_ns: t,
        }),
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tap_is_off_until_asked_and_bounded() {
        let f = CanFrame::new(0x120, &[1]).expect("valid");
        let frame = |t| TappedFrame {
            host_time_ns: Some(t),
            frame: f,
            adapter_time_ms: None,
        };
        let mut tap = FrameBuffer::default();
        tap.tap(frame(0));
        let mut out = Vec::new();
        tap.drain_frames(&mut out);
        assert!(out.is_empty(), "off: nothing kept");
        assert_eq!(tap.frames_dropped(), 0);
        tap.keep_frames(1);
        for t in 1..4 {
            tap.tap(frame(t));
        }
        assert_eq!(tap.frames_dropped(), 2);
        tap.drain_frames(&mut out);
        assert_eq!(out, [frame(1)]);
        out.clear();
        tap.drain_frames(&mut out);
        assert!(out.is_empty());
    }
}
