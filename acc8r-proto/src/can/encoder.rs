//! The encoder: samples, TIME, STATUS and motor messages to frames laid out
//! by a [`CanLayout`] (for the simulated board and drive, and for tests).

use super::layout::{CanLayout, MsgId, Target};
use super::CHANNEL_NAMES;
use crate::bits::BitField;
use crate::frame::{CanFrame, FrameKind};
use crate::icd::{BoardStatus, MotorCommand, MotorFeedback, RawSample};

/// Why a value could not be put into a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CanEncodeError {
    /// The value does not fit the DBC signal.
    #[error("{what} = {value} does not fit its {bits}-bit {} signal: check the DBC", if *signed { "signed" } else { "unsigned" })]
    DoesNotFit {
        /// The field.
        what: &'static str,
        /// The value.
        value: i64,
        /// Signal length.
        bits: u32,
        /// Signal signedness.
        signed: bool,
    },
    /// The map has no such message.
    #[error("the frame map has no {0} message")]
    NotMapped(&'static str),
}

/// Turns samples, heartbeats and motor messages into frames laid out by a
/// [`CanLayout`] (for the simulated board and drive, and for tests).
#[derive(Debug, Clone)]
pub struct CanEncoder {
    layout: CanLayout,
}

fn frame(msg: MsgId, data: [u8; 8]) -> CanFrame {
    CanFrame {
        id: msg.id,
        extended: msg.extended,
        kind: FrameKind::Data,
        len: msg.dlc,
        data,
    }
}

impl CanEncoder {
    /// An encoder for `layout`.
    pub fn new(layout: CanLayout) -> Self {
        Self { layout }
    }

    /// The three ACC frames of a sample, in ACC_A, ACC_B, ACC_C order. `seq`
    /// is sent modulo 2⁸ (the signal's width). Flag bits without a signal
    /// (bits 11–15 of the UART layout) are not sent.
    pub fn encode_sample(&self, sample: &RawSample) -> Result<[CanFrame; 3], CanEncodeError> {
        let mut out = [[0u8; 8]; 3];
        for (data, part) in out.iter_mut().zip(&self.layout.acc) {
            part.seq.write(data, sample.seq);
            for (field, target) in &part.fields {
                match *target {
                    Target::Channel(c) => {
                        field.put(data, i64::from(sample.counts[c]), CHANNEL_NAMES[c])?
                    }
                    Target::Resolver => field.put(data, i64::from(sample.resolver), "resolver")?,
                    Target::Flag(mask) => field.write(data, u64::from(sample.flags & mask != 0)),
                }
            }
        }
        let [a, b, c] = out;
        let acc = &self.layout.acc;
        Ok([
            frame(acc[0].msg, a),
            frame(acc[1].msg, b),
            frame(acc[2].msg, c),
        ])
    }

    /// A TIME frame: sample `seq` had board time `board_time_us` (both sent
    /// modulo their signals' widths).
    pub fn encode_time(&self, seq: u64, board_time_us: u64) -> CanFrame {
        let l = &self.layout.time;
        let mut data = [0u8; 8];
        l.seq.write(&mut data, seq);
        l.board_time.write(&mut data, board_time_us);
        frame(l.msg, data)
    }

    /// A STATUS frame.
    pub fn encode_status(&self, status: &BoardStatus) -> Result<CanFrame, CanEncodeError> {
        let l = &self.layout.status;
        let mut d = [0u8; 8];
        l.fw_major
            .put(&mut d, i64::from(status.fw_major), "firmware major")?;
        l.fw_minor
            .put(&mut d, i64::from(status.fw_minor), "firmware minor")?;
        l.sample_rate
            .put(&mut d, i64::from(status.fs_hz), "sample rate")?;
        l.state.put(&mut d, i64::from(status.state), "state")?;
        l.error_count
            .put(&mut d, i64::from(status.error_count), "error counter")?;
        Ok(frame(l.msg, d))
    }

    /// A MOTOR_CMD frame.
    pub fn encode_motor_command(&self, command: &MotorCommand) -> Result<CanFrame, CanEncodeError> {
        let l = self
            .layout
            .motor_command
            .as_ref()
            .ok_or(CanEncodeError::NotMapped("MOTOR_CMD"))?;
        let mut d = [0u8; 8];
        l.mode.put(&mut d, command.mode as i64, "motor mode")?;
        l.counter
            .put(&mut d, i64::from(command.counter), "watchdog counter")?;
        l.setpoint
            .put(&mut d, i64::from(command.setpoint), "setpoint")?;
        Ok(frame(l.msg, d))
    }

    /// A MOTOR_FB frame (`counter` `None` is sent as 0).
    pub fn encode_motor_feedback(
        &self,
        feedback: &MotorFeedback,
    ) -> Result<CanFrame, CanEncodeError> {
        let l = self
            .layout
            .motor_feedback
            .as_ref()
            .ok_or(CanEncodeError::NotMapped("MOTOR_FB"))?;
        let mut d = [0u8; 8];
        l.hip_angle
            .put(&mut d, i64::from(feedback.hip_angle_urad), "hip angle")?;
        l.hip_velocity.put(
            &mut d,
            i64::from(feedback.hip_velocity_mradps),
            "hip velocity",
        )?;
        l.enabled.write(&mut d, u64::from(feedback.enabled()));
        l.fault.write(&mut d, u64::from(feedback.fault()));
        l.watchdog_tripped
            .write(&mut d, u64::from(feedback.watchdog_tripped()));
        l.counter
            .put(&mut d, i64::from(feedback.counter.unwrap_or(0)), "counter")?;
        Ok(frame(l.msg, d))
    }
}

/// Range-checked writes for the encoder's fields.
trait Put {
    /// Writes `value` if it fits the signal.
    fn put(&self, data: &mut [u8; 8], value: i64, what: &'static str)
        -> Result<(), CanEncodeError>;
}

impl Put for BitField {
    fn put(
        &self,
        data: &mut [u8; 8],
        value: i64,
        what: &'static str,
    ) -> Result<(), CanEncodeError> {
        if !self.holds(i128::from(value)) {
            return Err(CanEncodeError::DoesNotFit {
                what,
                value,
                bits: self.bits(),
                signed: self.signed(),
            });
        }
        self.write(data, value as u64);
        Ok(())
    }
}
