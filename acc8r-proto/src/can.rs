//! The ACC8-R CAN protocol (ICD section 4, motor drive section 6): one frame
//! map built from the DBC, one sans-io sample assembler, one encoder.
//!
//! * [`CanLayout`]: which messages and signals carry what, compiled from a
//!   parsed [`Dbc`] and a [`CanMap`] of names (defaults: `fixtures/acc8r.dbc`,
//!   built in as [`ACC8R_DBC`]), optionally moved to another base identifier.
//! * [`CanDecoder`]: frames in, [`CanEvent`]s out.
//! * [`CanEncoder`]: samples and heartbeats to frames, for the simulated board.
//!
//! # Assembly
//!
//! Each sample comes as three frames ACC_A, ACC_B, ACC_C with the same 8-bit
//! `seq`, in any order, all before any frame of the next sample. The decoder
//! keeps one sample open. A frame with the open sample's `seq` fills its part
//! (an identical second copy counts as `duplicate_frame` and is ignored; a
//! different one as `conflicting_frame`, and the sample is then discarded).
//! A frame with another `seq` starts the next sample: the open one, if still
//! incomplete, is dropped and counted as `incomplete_sample` — it is never
//! completed from other samples' values — and a step of `d > 1` counts `d − 1`
//! samples as `seq_gap`. Sequence numbers are unwrapped to 64 bits, always
//! forward. An 8-bit `seq` cannot see a loss of 256 samples or more (0.5 s at
//! 500 Hz); the TIME frames can, see below.
//!
//! Flags are mapped to the UART layout of [`crate::icd::flags`]: bits 0–7
//! overrange of ch1–ch8, bit 8 LOS, bit 9 DOS, bit 10 LOT.
//!
//! # Board time
//!
//! Board time comes in TIME frames only: with the first sample and then once a
//! second. A sample whose `seq` matches the latest TIME frame gets that time
//! ([`BoardTimeSource::Measured`]). **Every other sample's board time is
//! extrapolated**: the latest TIME frame's time plus the `seq` difference ×
//! 1/fs, rounded to the µs ([`BoardTimeSource::Extrapolated`]), with fs from
//! the latest valid STATUS frame or else the configured nominal rate
//! ([`CanConfig::nominal_fs_hz`]). Each TIME frame is checked against that
//! prediction; a difference of more than half a sample period (or 0.1 % of the
//! interval) is counted as `board_time_jump` — this is how a loss of 256
//! samples or more shows up. Samples completed before the first TIME frame are
//! held back (up to [`CanConfig::max_samples_awaiting_time`]) and handed out,
//! extrapolated backwards, when it arrives; samples that never get a time are
//! counted as `no_board_time`. The ICD does not say whether a TIME frame comes
//! before or after its sample's ACC frames; when it comes after, that sample
//! has already been handed out as extrapolated, and the TIME frame serves the
//! samples after it.
//!
//! ```
//! use acc8r_proto::can::{BoardTimeSource, CanDecoder, CanEncoder, CanEvent, CanLayout};
//! use acc8r_proto::RawSample;
//!
//! let layout = CanLayout::acc8r().unwrap();
//! let encoder = CanEncoder::new(layout.clone());
//! let mut decoder = CanDecoder::with_defaults(layout);
//! let sample = RawSample { seq: 3, board_time_us: 6000, counts: [1, 2, 3, 4, 5, 6, 7, -8], resolver: 9, flags: 0x0101 };
//! let [a, b, c] = encoder.encode_sample(&sample).unwrap();
//! let mut got = Vec::new();
//! for frame in [encoder.encode_time(3, 6000), c, a, b] {
//!     decoder.push(&frame, None, &mut |e| if let CanEvent::Sample(s) = e { got.push(s) });
//! }
//! assert_eq!(got.len(), 1);
//! assert_eq!(got[0].raw, sample);
//! assert_eq!(got[0].board_time, BoardTimeSource::Measured);
//! ```

use std::collections::VecDeque;

use estimator::N_CHANNELS;
use serde::{Deserialize, Serialize};

use super::dbc::{ByteOrder, Dbc, DbcError, Message, Signal};
use super::frame::{CanFrame, FrameKind, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use super::stats::{DecodeStats, Detail, PositionUnit, Problem, ProblemKind};
use crate::icd::{
    check_status, flags, BoardStatus, MotorCommand, MotorFeedback, MotorMode, RawSample,
};

/// The ICD's default base identifier `B` (ACC_A).
pub const DEFAULT_BASE_ID: u32 = 0x120;

/// The board's DBC (a copy of the ICD's `acc8r.dbc`, `fixtures/acc8r.dbc`).
pub const ACC8R_DBC: &str = include_str!("../../fixtures/acc8r.dbc");

/// The ICD's default sample rate, Hz.
pub const DEFAULT_FS_HZ: f64 = 500.0;

/// Names of the messages and signals the decoder uses. The defaults are those
/// of `acc8r.dbc`; a rig file can rename any of them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct CanMap {
    /// The three frames of a sample (ACC_A, ACC_B, ACC_C). Each must hold the
    /// `seq` signal; the channel, resolver and flag signals may sit in any of
    /// them, each in exactly one.
    pub acc_messages: [String; 3],
    /// The TIME message (holds `seq` and `board_time`).
    pub time_message: String,
    /// The STATUS message.
    pub status_message: String,
    /// The hip drive's command message, if any.
    pub motor_command_message: Option<String>,
    /// The hip drive's feedback message, if any.
    pub motor_feedback_message: Option<String>,
    /// Sequence number signal, in each ACC message and in TIME.
    pub seq: String,
    /// Accelerometer channels ch1..ch8.
    pub channels: [String; N_CHANNELS],
    /// Resolver counts.
    pub resolver: String,
    /// Overrange flags of ch1..ch8.
    pub overrange: [String; N_CHANNELS],
    /// Resolver loss of signal.
    pub los: String,
    /// Resolver degradation of signal.
    pub dos: String,
    /// Resolver loss of tracking.
    pub lot: String,
    /// Board time signal in TIME.
    pub board_time: String,
    /// STATUS: firmware major.
    pub fw_major: String,
    /// STATUS: firmware minor.
    pub fw_minor: String,
    /// STATUS: sample rate, Hz.
    pub sample_rate: String,
    /// STATUS: state.
    pub state: String,
    /// STATUS: error counter.
    pub error_count: String,
    /// MOTOR_CMD: mode.
    pub motor_mode: String,
    /// MOTOR_CMD: watchdog counter.
    pub motor_command_counter: String,
    /// MOTOR_CMD: setpoint.
    pub motor_setpoint: String,
    /// MOTOR_FB: hip angle (raw µrad).
    pub hip_angle: String,
    /// MOTOR_FB: hip velocity (raw mrad/s).
    pub hip_velocity: String,
    /// MOTOR_FB: enabled bit.
    pub motor_enabled: String,
    /// MOTOR_FB: fault bit.
    pub motor_fault: String,
    /// MOTOR_FB: watchdog-tripped bit.
    pub motor_watchdog_tripped: String,
    /// MOTOR_FB: counter.
    pub motor_feedback_counter: String,
}

impl Default for CanMap {
    fn default() -> Self {
        let s = |x: &str| x.to_string();
        Self {
            acc_messages: [s("ACC_A"), s("ACC_B"), s("ACC_C")],
            time_message: s("TIME"),
            status_message: s("STATUS"),
            motor_command_message: Some(s("MOTOR_CMD")),
            motor_feedback_message: Some(s("MOTOR_FB")),
            seq: s("seq"),
            channels: std::array::from_fn(|i| format!("ch{}", i + 1)),
            resolver: s("resolver"),
            overrange: std::array::from_fn(|i| format!("ovr_ch{}", i + 1)),
            los: s("los"),
            dos: s("dos"),
            lot: s("lot"),
            board_time: s("board_time"),
            fw_major: s("fw_major"),
            fw_minor: s("fw_minor"),
            sample_rate: s("sample_rate"),
            state: s("state"),
            error_count: s("error_count"),
            motor_mode: s("mode"),
            motor_command_counter: s("counter"),
            motor_setpoint: s("setpoint"),
            hip_angle: s("hip_angle"),
            hip_velocity: s("hip_velocity"),
            motor_enabled: s("enabled"),
            motor_fault: s("fault"),
            motor_watchdog_tripped: s("watchdog_tripped"),
            motor_feedback_counter: s("counter"),
        }
    }
}

/// Why a layout or decoder could not be built. Each message says what to fix
/// in the DBC, the frame map or the configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CanSetupError {
    /// The DBC text does not parse.
    #[error(transparent)]
    Dbc(#[from] DbcError),
    /// A message named in the map is not in the DBC.
    #[error("the DBC has no message `{0}`: check the frame map's message names against the DBC")]
    MissingMessage(String),
    /// A signal named in the map is not where it must be.
    #[error("signal `{signal}` is not in {message}: check the frame map against the DBC")]
    MissingSignal {
        /// Message (or messages) searched.
        message: String,
        /// Signal name.
        signal: String,
    },
    /// A signal name found in two ACC messages.
    #[error(
        "signal `{signal}` is in both `{first}` and `{second}`: rename one in the DBC or the map"
    )]
    AmbiguousSignal {
        /// Signal name.
        signal: String,
        /// One message.
        first: String,
        /// The other.
        second: String,
    },
    /// A signal whose size or signedness cannot carry its field.
    #[error("signal `{message}.{signal}` cannot carry the {what}: {reason}")]
    UnsuitableSignal {
        /// Message name.
        message: String,
        /// Signal name.
        signal: String,
        /// The field it should carry.
        what: &'static str,
        /// Why not.
        reason: String,
    },
    /// A message longer than a classic CAN frame.
    #[error("message `{message}` is {dlc} bytes: only classic CAN (at most 8 bytes) is supported")]
    TooLong {
        /// Message name.
        message: String,
        /// Its length.
        dlc: u8,
    },
    /// Rebasing moved an identifier out of range.
    #[error(
        "with base id {base:#X}, `{message}` would get id {id:#X}, beyond its identifier format"
    )]
    IdOutOfRange {
        /// Message name.
        message: String,
        /// The identifier it would get.
        id: u64,
        /// The base asked for.
        base: u32,
    },
    /// Two mapped messages share an identifier.
    #[error("`{first}` and `{second}` both use id {id:#X}: choose another base id")]
    IdCollision {
        /// One message.
        first: String,
        /// The other.
        second: String,
        /// The shared identifier.
        id: u32,
    },
    /// A nominal sample rate that is not a positive number.
    #[error("nominal sample rate {0} Hz: must be a finite number above zero")]
    BadNominalRate(f64),
}

/// A signal compiled for 8-byte frames: one shift and mask of the frame read
/// as a little-endian (Intel) or big-endian (Motorola) 64-bit word.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Field {
    shift: u32,
    mask: u64,
    bits: u32,
    signed: bool,
    big_endian: bool,
}

impl Field {
    fn new(s: &Signal) -> Self {
        let bits = u32::from(s.length.clamp(1, 64));
        let start = u32::from(s.start_bit);
        let shift = match s.byte_order {
            ByteOrder::LittleEndian => start,
            ByteOrder::BigEndian => 64u32.saturating_sub((start / 8) * 8 + 7 - start % 8 + bits),
        };
        let mask = if bits == 64 {
            u64::MAX
        } else {
            (1u64 << bits) - 1
        };
        Self {
            shift,
            mask,
            bits,
            signed: s.signed,
            big_endian: s.byte_order == ByteOrder::BigEndian,
        }
    }

    #[inline]
    fn raw(&self, w: &Words) -> u64 {
        (if self.big_endian { w.be } else { w.le } >> self.shift) & self.mask
    }

    #[inline]
    fn value(&self, w: &Words) -> i64 {
        let raw = self.raw(w);
        if self.signed && self.bits < 64 && (raw >> (self.bits - 1)) & 1 == 1 {
            (raw | !self.mask) as i64
        } else {
            raw as i64
        }
    }

    fn range(&self) -> (i128, i128) {
        if self.signed {
            (-(1i128 << (self.bits - 1)), (1i128 << (self.bits - 1)) - 1)
        } else {
            (0, (1i128 << self.bits) - 1)
        }
    }

    /// Writes `value`'s low bits.
    fn put_bits(&self, data: &mut [u8; 8], value: u64) {
        let bits = (value & self.mask) << self.shift;
        let clear = !(self.mask << self.shift);
        if self.big_endian {
            *data = ((u64::from_be_bytes(*data) & clear) | bits).to_be_bytes();
        } else {
            *data = ((u64::from_le_bytes(*data) & clear) | bits).to_le_bytes();
        }
    }

    /// Writes `value` if it fits the signal.
    fn put(
        &self,
        data: &mut [u8; 8],
        value: i64,
        what: &'static str,
    ) -> Result<(), CanEncodeError> {
        let (min, max) = self.range();
        if i128::from(value) < min || i128::from(value) > max {
            return Err(CanEncodeError::DoesNotFit {
                what,
                value,
                bits: self.bits,
                signed: self.signed,
            });
        }
        self.put_bits(data, value as u64);
        Ok(())
    }
}

/// A frame read both ways.
#[derive(Debug, Clone, Copy)]
struct Words {
    le: u64,
    be: u64,
}

impl Words {
    #[inline]
    fn new(data: &[u8; 8]) -> Self {
        Self {
            le: u64::from_le_bytes(*data),
            be: u64::from_be_bytes(*data),
        }
    }
}

/// Identifier and length of a mapped message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct MsgId {
    id: u32,
    extended: bool,
    dlc: u8,
}

/// What a signal of an ACC frame fills in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Target {
    Channel(usize),
    Resolver,
    Flag(u16),
}

#[derive(Debug, Clone, PartialEq)]
struct AccPart {
    msg: MsgId,
    seq: Field,
    fields: Vec<(Field, Target)>,
}

#[derive(Debug, Clone, PartialEq)]
struct TimeLayout {
    msg: MsgId,
    seq: Field,
    board_time: Field,
}

#[derive(Debug, Clone, PartialEq)]
struct StatusLayout {
    msg: MsgId,
    fw_major: Field,
    fw_minor: Field,
    sample_rate: Field,
    state: Field,
    error_count: Field,
}

#[derive(Debug, Clone, PartialEq)]
struct MotorCommandLayout {
    msg: MsgId,
    mode: Field,
    counter: Field,
    setpoint: Field,
}

#[derive(Debug, Clone, PartialEq)]
struct MotorFeedbackLayout {
    msg: MsgId,
    hip_angle: Field,
    hip_velocity: Field,
    enabled: Field,
    fault: Field,
    watchdog_tripped: Field,
    counter: Field,
}

/// Which message a frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Route {
    Acc(usize),
    Time,
    Status,
    MotorCommand,
    MotorFeedback,
}

/// The compiled frame map: identifiers, lengths and bit positions of every
/// field the decoder and encoder use.
#[derive(Debug, Clone, PartialEq)]
pub struct CanLayout {
    acc: [AccPart; 3],
    time: TimeLayout,
    status: StatusLayout,
    motor_command: Option<MotorCommandLayout>,
    motor_feedback: Option<MotorFeedbackLayout>,
    routes: Vec<(MsgId, Route, String)>,
    /// For each 11-bit identifier: 1 + its index in `routes`, or 0.
    standard: Vec<u8>,
}

/// Requirements on a mapped signal.
#[derive(Debug, Clone, Copy)]
enum Need {
    /// Unsigned, at most this many bits.
    Unsigned(u32),
    /// Signed with at most this many bits, or unsigned with fewer.
    Signed(u32),
    /// Any width (a flag: non-zero means set).
    Flag,
}

fn compile(
    message: &Message,
    name: &str,
    what: &'static str,
    need: Need,
) -> Result<Field, CanSetupError> {
    let signal = message
        .signal(name)
        .ok_or_else(|| CanSetupError::MissingSignal {
            message: format!("message `{}`", message.name),
            signal: name.to_string(),
        })?;
    check_signal(message, signal, what, need)
}

fn check_signal(
    message: &Message,
    signal: &Signal,
    what: &'static str,
    need: Need,
) -> Result<Field, CanSetupError> {
    let bits = u32::from(signal.length);
    let unsuitable = |reason: String| CanSetupError::UnsuitableSignal {
        message: message.name.clone(),
        signal: signal.name.clone(),
        what,
        reason,
    };
    match need {
        Need::Unsigned(max) if signal.signed || bits > max => {
            return Err(unsuitable(format!(
                "it must be unsigned with at most {max} bits, it is {}{bits}",
                sign(signal)
            )));
        }
        Need::Signed(max) if bits > max || (!signal.signed && bits >= max) => {
            return Err(unsuitable(format!(
                "it must be signed with at most {max} bits (or unsigned with fewer), it is {}{bits}",
                sign(signal)
            )));
        }
        _ => {}
    }
    Ok(Field::new(signal))
}

fn sign(s: &Signal) -> &'static str {
    if s.signed {
        "signed "
    } else {
        "unsigned "
    }
}

impl CanLayout {
    /// The ICD layout: the built-in `acc8r.dbc`, the default map, the DBC's ids.
    pub fn acc8r() -> Result<Self, CanSetupError> {
        Self::new(&Dbc::parse(ACC8R_DBC)?, &CanMap::default(), None)
    }

    /// Compiles a layout. With `base_id`, the board's messages (the three ACC
    /// messages, TIME and STATUS) move so that the first ACC message gets
    /// `base_id` and the others keep their offsets from it; the motor drive's
    /// messages keep the DBC's ids (the ICD gives them as absolute). Without
    /// it, every id is the DBC's (0x120 for ACC_A in `acc8r.dbc`).
    pub fn new(dbc: &Dbc, map: &CanMap, base_id: Option<u32>) -> Result<Self, CanSetupError> {
        let find = |name: &str| -> Result<&Message, CanSetupError> {
            let m = dbc
                .message(name)
                .ok_or_else(|| CanSetupError::MissingMessage(name.to_string()))?;
            if m.dlc > 8 {
                return Err(CanSetupError::TooLong {
                    message: m.name.clone(),
                    dlc: m.dlc,
                });
            }
            Ok(m)
        };
        let acc_msgs = [
            find(&map.acc_messages[0])?,
            find(&map.acc_messages[1])?,
            find(&map.acc_messages[2])?,
        ];
        let time_msg = find(&map.time_message)?;
        let status_msg = find(&map.status_message)?;

        // Rebasing of the board's messages.
        let shift = |m: &Message| -> Result<MsgId, CanSetupError> {
            let id = match base_id {
                None => u64::from(m.id),
                Some(base) => {
                    (i64::from(m.id) - i64::from(acc_msgs[0].id) + i64::from(base)).max(-1) as u64
                }
            };
            let max = if m.extended {
                EXTENDED_ID_MAX
            } else {
                STANDARD_ID_MAX
            };
            match u32::try_from(id).ok().filter(|&id| id <= max) {
                Some(id) => Ok(MsgId {
                    id,
                    extended: m.extended,
                    dlc: m.dlc,
                }),
                None => Err(CanSetupError::IdOutOfRange {
                    message: m.name.clone(),
                    id,
                    base: base_id.unwrap_or(m.id),
                }),
            }
        };

        // Each ACC target lives in exactly one ACC message.
        let mut fields: [Vec<(Field, Target)>; 3] = Default::default();
        let mut targets: Vec<(&str, Target, &'static str, Need)> = Vec::new();
        const CH: [&str; 8] = ["ch1", "ch2", "ch3", "ch4", "ch5", "ch6", "ch7", "ch8"];
        for (i, name) in map.channels.iter().enumerate() {
            targets.push((name, Target::Channel(i), CH[i], Need::Signed(16)));
        }
        targets.push((
            &map.resolver,
            Target::Resolver,
            "resolver",
            Need::Unsigned(16),
        ));
        for (i, name) in map.overrange.iter().enumerate() {
            targets.push((name, Target::Flag(1 << i), "overrange flag", Need::Flag));
        }
        targets.push((&map.los, Target::Flag(flags::LOS), "LOS flag", Need::Flag));
        targets.push((&map.dos, Target::Flag(flags::DOS), "DOS flag", Need::Flag));
        targets.push((&map.lot, Target::Flag(flags::LOT), "LOT flag", Need::Flag));
        for (name, target, what, need) in targets {
            let mut found: Option<usize> = None;
            for (k, m) in acc_msgs.iter().enumerate() {
                if let Some(s) = m.signal(name) {
                    if let Some(first) = found {
                        return Err(CanSetupError::AmbiguousSignal {
                            signal: name.to_string(),
                            first: acc_msgs[first].name.clone(),
                            second: m.name.clone(),
                        });
                    }
                    found = Some(k);
                    fields[k].push((check_signal(m, s, what, need)?, target));
                }
            }
            if found.is_none() {
                return Err(CanSetupError::MissingSignal {
                    message: format!(
                        "any of `{}`, `{}`, `{}`",
                        acc_msgs[0].name, acc_msgs[1].name, acc_msgs[2].name
                    ),
                    signal: name.to_string(),
                });
            }
        }
        let [f0, f1, f2] = fields;
        let part = |m: &Message, fields: Vec<(Field, Target)>| -> Result<AccPart, CanSetupError> {
            Ok(AccPart {
                msg: shift(m)?,
                seq: compile(m, &map.seq, "sequence number", Need::Unsigned(16))?,
                fields,
            })
        };
        let acc = [
            part(acc_msgs[0], f0)?,
            part(acc_msgs[1], f1)?,
            part(acc_msgs[2], f2)?,
        ];
        if acc.iter().any(|p| p.seq.bits != acc[0].seq.bits) {
            return Err(CanSetupError::UnsuitableSignal {
                message: time_msg.name.clone(),
                signal: map.seq.clone(),
                what: "sequence number",
                reason: "the ACC messages' seq signals differ in length".to_string(),
            });
        }
        let time = TimeLayout {
            msg: shift(time_msg)?,
            seq: compile(time_msg, &map.seq, "sequence number", Need::Unsigned(16))?,
            board_time: compile(time_msg, &map.board_time, "board time", Need::Unsigned(63))?,
        };
        if time.seq.bits != acc[0].seq.bits {
            return Err(CanSetupError::UnsuitableSignal {
                message: time_msg.name.clone(),
                signal: map.seq.clone(),
                what: "sequence number",
                reason: format!(
                    "it has {} bits, the ACC messages' seq has {}",
                    time.seq.bits, acc[0].seq.bits
                ),
            });
        }
        let status = StatusLayout {
            msg: shift(status_msg)?,
            fw_major: compile(
                status_msg,
                &map.fw_major,
                "firmware major",
                Need::Unsigned(8),
            )?,
            fw_minor: compile(
                status_msg,
                &map.fw_minor,
                "firmware minor",
                Need::Unsigned(8),
            )?,
            sample_rate: compile(
                status_msg,
                &map.sample_rate,
                "sample rate",
                Need::Unsigned(16),
            )?,
            state: compile(status_msg, &map.state, "state", Need::Unsigned(8))?,
            error_count: compile(
                status_msg,
                &map.error_count,
                "error counter",
                Need::Unsigned(8),
            )?,
        };
        let motor_command = match &map.motor_command_message {
            None => None,
            Some(name) => {
                let m = find(name)?;
                Some(MotorCommandLayout {
                    msg: MsgId {
                        id: m.id,
                        extended: m.extended,
                        dlc: m.dlc,
                    },
                    mode: compile(m, &map.motor_mode, "motor mode", Need::Unsigned(8))?,
                    counter: compile(
                        m,
                        &map.motor_command_counter,
                        "watchdog counter",
                        Need::Unsigned(8),
                    )?,
                    setpoint: compile(m, &map.motor_setpoint, "setpoint", Need::Signed(32))?,
                })
            }
        };
        let motor_feedback = match &map.motor_feedback_message {
            None => None,
            Some(name) => {
                let m = find(name)?;
                Some(MotorFeedbackLayout {
                    msg: MsgId {
                        id: m.id,
                        extended: m.extended,
                        dlc: m.dlc,
                    },
                    hip_angle: compile(m, &map.hip_angle, "hip angle", Need::Signed(32))?,
                    hip_velocity: compile(m, &map.hip_velocity, "hip velocity", Need::Signed(16))?,
                    enabled: compile(m, &map.motor_enabled, "enabled bit", Need::Flag)?,
                    fault: compile(m, &map.motor_fault, "fault bit", Need::Flag)?,
                    watchdog_tripped: compile(
                        m,
                        &map.motor_watchdog_tripped,
                        "watchdog bit",
                        Need::Flag,
                    )?,
                    counter: compile(m, &map.motor_feedback_counter, "counter", Need::Unsigned(8))?,
                })
            }
        };
        let mut routes = Vec::new();
        for (k, p) in acc.iter().enumerate() {
            routes.push((p.msg, Route::Acc(k), acc_msgs[k].name.clone()));
        }
        routes.push((time.msg, Route::Time, time_msg.name.clone()));
        routes.push((status.msg, Route::Status, status_msg.name.clone()));
        if let (Some(l), Some(n)) = (&motor_command, &map.motor_command_message) {
            routes.push((l.msg, Route::MotorCommand, n.clone()));
        }
        if let (Some(l), Some(n)) = (&motor_feedback, &map.motor_feedback_message) {
            routes.push((l.msg, Route::MotorFeedback, n.clone()));
        }
        for (i, (a, _, an)) in routes.iter().enumerate() {
            if let Some((b, _, bn)) = routes[i + 1..]
                .iter()
                .find(|(b, _, _)| b.id == a.id && b.extended == a.extended)
            {
                return Err(CanSetupError::IdCollision {
                    first: an.clone(),
                    second: bn.clone(),
                    id: b.id,
                });
            }
        }
        let mut standard = vec![0u8; STANDARD_ID_MAX as usize + 1];
        for (i, (m, _, _)) in routes.iter().enumerate() {
            if !m.extended {
                standard[m.id as usize] = i as u8 + 1;
            }
        }
        Ok(Self {
            acc,
            time,
            status,
            motor_command,
            motor_feedback,
            routes,
            standard,
        })
    }

    /// Every mapped message: name, identifier and 29-bit flag (for receive filters).
    pub fn messages(&self) -> impl Iterator<Item = (&str, u32, bool)> + '_ {
        self.routes
            .iter()
            .map(|(m, _, name)| (name.as_str(), m.id, m.extended))
    }

    /// Width of the sequence number, bits (8 in the ICD).
    pub fn seq_bits(&self) -> u32 {
        self.acc[0].seq.bits
    }

    #[inline]
    fn route(&self, id: u32, extended: bool) -> Option<(Route, u8)> {
        let entry = if extended {
            self.routes
                .iter()
                .find(|(m, _, _)| m.id == id && m.extended)
        } else {
            match self.standard.get(id as usize) {
                Some(&i) if i > 0 => self.routes.get(usize::from(i) - 1),
                _ => None,
            }
        };
        entry.map(|(m, r, _)| (*r, m.dlc))
    }
}

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CanConfig {
    /// Sample rate used to extrapolate board time until a valid STATUS frame
    /// gives the real one, Hz.
    pub nominal_fs_hz: f64,
    /// Samples held back while waiting for the first TIME frame; beyond this
    /// the oldest are dropped as `no_board_time`. 0 drops them all.
    pub max_samples_awaiting_time: usize,
}

impl Default for CanConfig {
    fn default() -> Self {
        Self {
            nominal_fs_hz: DEFAULT_FS_HZ,
            max_samples_awaiting_time: 4096,
        }
    }
}

/// Where a sample's board time came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoardTimeSource {
    /// From a TIME frame with the sample's own `seq`.
    Measured,
    /// From the latest TIME frame plus the `seq` difference × 1/fs.
    Extrapolated,
}

/// An assembled sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanSample {
    /// The sample, `seq` unwrapped; `board_time_us` as `board_time` says.
    pub raw: RawSample,
    /// Whether `raw.board_time_us` was measured or extrapolated.
    pub board_time: BoardTimeSource,
    /// Host time passed with the frame that completed the sample.
    pub host_time_ns: Option<u64>,
}

/// What the decoder hands out, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CanEvent {
    /// A complete sample.
    Sample(CanSample),
    /// A TIME frame: the board time of sample `seq` (both unwrapped).
    BoardTime {
        /// Unwrapped sequence number of the sample it belongs to.
        seq: u64,
        /// Unwrapped board time, µs.
        board_time_us: u64,
        /// Host time passed with the frame.
        host_time_ns: Option<u64>,
    },
    /// A STATUS frame.
    Status(BoardStatus),
    /// A MOTOR_FB frame (`counter` is `Some`).
    MotorFeedback(MotorFeedback),
    /// A MOTOR_CMD frame (for the simulated drive).
    MotorCommand(MotorCommand),
    /// A problem, already counted in the decoder's [`DecodeStats`].
    Problem(Problem),
}

/// The sample being assembled (or the last one finished).
#[derive(Debug, Clone, Copy)]
struct Assembly {
    seq: u64,
    got: u8,
    poisoned: bool,
    done: bool,
    frames: [[u8; 8]; 3],
}

#[derive(Debug, Clone, Copy)]
struct TimeRef {
    seq: u64,
    time_us: u64,
}

/// The sans-io CAN sample assembler. See the [module docs](self).
///
/// Positions in its [`DecodeStats`] are frame indices (0 for the first frame
/// pushed).
#[derive(Debug, Clone)]
pub struct CanDecoder {
    layout: CanLayout,
    config: CanConfig,
    stats: DecodeStats,
    fs_hz: f64,
    current: Option<Assembly>,
    previous: Option<Assembly>,
    time_ref: Option<TimeRef>,
    awaiting: VecDeque<(RawSample, Option<u64>)>,
}

impl CanDecoder {
    /// A decoder for `layout`.
    pub fn new(layout: CanLayout, config: CanConfig) -> Result<Self, CanSetupError> {
        if !(config.nominal_fs_hz.is_finite() && config.nominal_fs_hz > 0.0) {
            return Err(CanSetupError::BadNominalRate(config.nominal_fs_hz));
        }
        Ok(Self::build(layout, config))
    }

    /// A decoder for `layout` with [`CanConfig::default`] (500 Hz nominal).
    pub fn with_defaults(layout: CanLayout) -> Self {
        Self::build(layout, CanConfig::default())
    }

    fn build(layout: CanLayout, config: CanConfig) -> Self {
        Self {
            layout,
            config,
            stats: DecodeStats::new(PositionUnit::Frame),
            fs_hz: config.nominal_fs_hz,
            current: None,
            previous: None,
            time_ref: None,
            awaiting: VecDeque::new(),
        }
    }

    /// Totals so far.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    /// The sample rate in use for extrapolation, Hz.
    pub fn fs_hz(&self) -> f64 {
        self.fs_hz
    }

    /// The layout.
    pub fn layout(&self) -> &CanLayout {
        &self.layout
    }

    fn problem(
        &mut self,
        kind: ProblemKind,
        count: u64,
        at: u64,
        detail: Detail,
        out: &mut impl FnMut(CanEvent),
    ) {
        out(CanEvent::Problem(
            self.stats.record(kind, count, at, detail),
        ));
    }

    /// Feeds one frame with its host receive time, if known.
    pub fn push(
        &mut self,
        frame: &CanFrame,
        host_time_ns: Option<u64>,
        out: &mut impl FnMut(CanEvent),
    ) {
        let at = self.stats.consumed;
        self.stats.consumed += 1;
        self.stats.frames += 1;
        let id = Detail::Id {
            id: frame.id,
            extended: frame.extended,
        };
        if frame.kind == FrameKind::Error {
            return self.problem(ProblemKind::ErrorFrame, 1, at, id, out);
        }
        let Some((route, dlc)) = self.layout.route(frame.id, frame.extended) else {
            return self.problem(ProblemKind::UnknownId, 1, at, id, out);
        };
        if frame.kind == FrameKind::Remote {
            return self.problem(ProblemKind::RemoteFrame, 1, at, id, out);
        }
        if frame.len != dlc {
            let detail = Detail::Length {
                expected: u32::from(dlc),
                found: u32::from(frame.len),
            };
            return self.problem(ProblemKind::BadDlc, 1, at, detail, out);
        }
        let mut data = [0u8; 8];
        let n = usize::from(dlc);
        data[..n].copy_from_slice(&frame.data[..n]);
        match route {
            Route::Acc(part) => self.acc(part, data, at, host_time_ns, out),
            Route::Time => self.time(data, at, host_time_ns, out),
            Route::Status => self.status(data, at, out),
            Route::MotorCommand => self.motor_command(data, at, out),
            Route::MotorFeedback => self.motor_feedback(data, out),
        }
    }

    /// Ends the stream: an open incomplete sample is counted as `truncated`,
    /// samples still waiting for a TIME frame as `no_board_time`.
    pub fn finish(&mut self, out: &mut impl FnMut(CanEvent)) {
        let at = self.stats.consumed;
        if let Some(cur) = self.current.as_mut() {
            if !cur.done {
                cur.done = true;
                let detail = Detail::Seq {
                    previous: cur.seq,
                    wire: cur.seq % self.seq_modulus(),
                };
                self.problem(ProblemKind::Truncated, 1, at, detail, out);
            }
        }
        if !self.awaiting.is_empty() {
            let n = self.awaiting.len() as u64;
            self.awaiting.clear();
            self.problem(ProblemKind::NoBoardTime, n, at, Detail::None, out);
        }
    }

    fn seq_modulus(&self) -> u64 {
        1u64 << self.layout.acc[0].seq.bits
    }

    /// The unwrapped value congruent to `raw` nearest to `anchor`, not below zero.
    fn nearest(anchor: u64, raw: u64, modulus: u64) -> u64 {
        let d = (raw + modulus - anchor % modulus) % modulus;
        if d < modulus / 2 || anchor < modulus - d {
            anchor + d
        } else {
            anchor - (modulus - d)
        }
    }

    fn acc(
        &mut self,
        part: usize,
        data: [u8; 8],
        at: u64,
        host: Option<u64>,
        out: &mut impl FnMut(CanEvent),
    ) {
        let m = self.seq_modulus();
        let seq_raw = self.layout.acc[part].seq.raw(&Words::new(&data));
        let bit = 1u8 << part;
        let seq = match self.current {
            Some(mut cur) if cur.seq % m == seq_raw => {
                if cur.got & bit != 0 {
                    if cur.frames[part] == data {
                        self.problem(ProblemKind::DuplicateFrame, 1, at, Detail::None, out);
                    } else {
                        self.problem(ProblemKind::ConflictingFrame, 1, at, Detail::None, out);
                        cur.poisoned = true;
                        self.current = Some(cur);
                    }
                    return;
                }
                cur.got |= bit;
                cur.frames[part] = data;
                if cur.got == 0b111 {
                    cur.done = true;
                    self.current = Some(cur);
                    if cur.poisoned {
                        let detail = Detail::Seq {
                            previous: cur.seq,
                            wire: seq_raw,
                        };
                        self.problem(ProblemKind::IncompleteSample, 1, at, detail, out);
                    } else {
                        let raw = self.assemble(&cur);
                        self.emit(raw, host, at, out);
                    }
                } else {
                    self.current = Some(cur);
                }
                return;
            }
            Some(cur) => {
                // A late identical copy of the previous sample's frame.
                if let Some(prev) = self.previous {
                    if prev.seq % m == seq_raw && prev.got & bit != 0 && prev.frames[part] == data {
                        return self.problem(ProblemKind::DuplicateFrame, 1, at, Detail::None, out);
                    }
                }
                let d = (seq_raw + m - cur.seq % m) % m;
                let detail = Detail::Seq {
                    previous: cur.seq,
                    wire: seq_raw,
                };
                if !cur.done {
                    self.problem(ProblemKind::IncompleteSample, 1, at, detail, out);
                }
                if d > 1 {
                    self.problem(ProblemKind::SeqGap, d - 1, at, detail, out);
                }
                self.previous = Some(cur);
                cur.seq + d
            }
            None => match self.time_ref {
                // The first ACC frame after a TIME frame: the TIME frame's
                // sample (and any after it) never came.
                Some(r) => {
                    let seq = Self::nearest(r.seq, seq_raw, m);
                    if seq > r.seq {
                        let detail = Detail::Seq {
                            previous: r.seq,
                            wire: seq_raw,
                        };
                        self.problem(ProblemKind::SeqGap, seq - r.seq, at, detail, out);
                    }
                    seq
                }
                None => seq_raw,
            },
        };
        let mut frames = [[0u8; 8]; 3];
        frames[part] = data;
        self.current = Some(Assembly {
            seq,
            got: bit,
            poisoned: false,
            done: false,
            frames,
        });
    }

    fn assemble(&self, a: &Assembly) -> RawSample {
        let mut raw = RawSample {
            seq: a.seq,
            board_time_us: 0,
            counts: [0; N_CHANNELS],
            resolver: 0,
            flags: 0,
        };
        for (part, frame) in self.layout.acc.iter().zip(&a.frames) {
            let w = Words::new(frame);
            for (field, target) in &part.fields {
                match *target {
                    Target::Channel(c) => raw.counts[c] = field.value(&w) as i16,
                    Target::Resolver => raw.resolver = field.raw(&w) as u16,
                    Target::Flag(mask) => {
                        if field.raw(&w) != 0 {
                            raw.flags |= mask;
                        }
                    }
                }
            }
        }
        raw
    }

    /// Board time of sample `seq` from reference `r`.
    fn time_for(&self, seq: u64, r: TimeRef) -> Option<(u64, BoardTimeSource)> {
        if seq == r.seq {
            return Some((r.time_us, BoardTimeSource::Measured));
        }
        let t = (r.time_us as f64 + (seq as f64 - r.seq as f64) * 1e6 / self.fs_hz).round();
        (t >= 0.0 && t < u64::MAX as f64).then_some((t as u64, BoardTimeSource::Extrapolated))
    }

    fn emit(
        &mut self,
        mut raw: RawSample,
        host: Option<u64>,
        at: u64,
        out: &mut impl FnMut(CanEvent),
    ) {
        match self.time_ref {
            Some(r) => match self.time_for(raw.seq, r) {
                Some((t, source)) => {
                    raw.board_time_us = t;
                    self.stats.samples += 1;
                    out(CanEvent::Sample(CanSample {
                        raw,
                        board_time: source,
                        host_time_ns: host,
                    }));
                }
                None => self.problem(
                    ProblemKind::NoBoardTime,
                    1,
                    at,
                    Detail::Seq {
                        previous: r.seq,
                        wire: raw.seq,
                    },
                    out,
                ),
            },
            None => {
                if self.awaiting.len() >= self.config.max_samples_awaiting_time {
                    if self.config.max_samples_awaiting_time > 0 {
                        self.awaiting.pop_front();
                    }
                    self.problem(ProblemKind::NoBoardTime, 1, at, Detail::None, out);
                }
                if self.config.max_samples_awaiting_time > 0 {
                    self.awaiting.push_back((raw, host));
                }
            }
        }
    }

    fn time(&mut self, data: [u8; 8], at: u64, host: Option<u64>, out: &mut impl FnMut(CanEvent)) {
        let w = Words::new(&data);
        let m = self.seq_modulus();
        let seq_raw = self.layout.time.seq.raw(&w);
        let t_raw = self.layout.time.board_time.raw(&w);
        let seq = match (self.current, self.time_ref) {
            (Some(c), _) => Self::nearest(c.seq, seq_raw, m),
            (None, Some(r)) => Self::nearest(r.seq, seq_raw, m),
            (None, None) => seq_raw,
        };
        let time_us = match self.time_ref {
            None => t_raw,
            Some(r) => {
                let period_us = 1e6 / self.fs_hz;
                let predicted = r.time_us as f64 + (seq as f64 - r.seq as f64) * period_us;
                let tm = 1u64 << self.layout.time.board_time.bits;
                let anchor = predicted.clamp(0.0, (u64::MAX / 2) as f64) as u64;
                let t = Self::nearest(anchor, t_raw, tm);
                if seq == r.seq && t == r.time_us {
                    return self.problem(ProblemKind::DuplicateFrame, 1, at, Detail::None, out);
                }
                let tolerance = (0.5 * period_us).max(1e-3 * (predicted - r.time_us as f64).abs());
                if (t as f64 - predicted).abs() > tolerance {
                    let detail = Detail::BoardTime {
                        previous_us: r.time_us,
                        found_us: t,
                        expected_us: Some(predicted.round().max(0.0) as u64),
                    };
                    self.problem(ProblemKind::BoardTimeJump, 1, at, detail, out);
                }
                t
            }
        };
        let r = TimeRef { seq, time_us };
        self.time_ref = Some(r);
        out(CanEvent::BoardTime {
            seq,
            board_time_us: time_us,
            host_time_ns: host,
        });
        while let Some((raw, h)) = self.awaiting.pop_front() {
            self.emit(raw, h, at, out);
        }
    }

    fn status(&mut self, data: [u8; 8], at: u64, out: &mut impl FnMut(CanEvent)) {
        let w = Words::new(&data);
        let l = &self.layout.status;
        let status = BoardStatus {
            fw_major: l.fw_major.raw(&w) as u8,
            fw_minor: l.fw_minor.raw(&w) as u8,
            fs_hz: l.sample_rate.raw(&w) as u16,
            state: l.state.raw(&w) as u8,
            error_count: l.error_count.raw(&w) as u8,
        };
        check_status(&status, &mut self.stats, at, &mut |p| {
            out(CanEvent::Problem(p))
        });
        if (100..=2000).contains(&status.fs_hz) {
            self.fs_hz = f64::from(status.fs_hz);
        }
        out(CanEvent::Status(status));
    }

    fn motor_command(&mut self, data: [u8; 8], at: u64, out: &mut impl FnMut(CanEvent)) {
        let Some(l) = &self.layout.motor_command else {
            return;
        };
        let w = Words::new(&data);
        let mode = l.mode.raw(&w);
        let command = MotorCommand {
            mode: MotorMode::Disabled,
            counter: l.counter.raw(&w) as u8,
            setpoint: l.setpoint.value(&w) as i32,
        };
        match MotorMode::from_u8(mode as u8) {
            Some(mode) => out(CanEvent::MotorCommand(MotorCommand { mode, ..command })),
            None => self.problem(
                ProblemKind::BadValue,
                1,
                at,
                Detail::Value(mode as i64),
                out,
            ),
        }
    }

    fn motor_feedback(&mut self, data: [u8; 8], out: &mut impl FnMut(CanEvent)) {
        let Some(l) = &self.layout.motor_feedback else {
            return;
        };
        let w = Words::new(&data);
        let mut state = 0u8;
        for (field, bit) in [(l.enabled, 1u8), (l.fault, 2), (l.watchdog_tripped, 4)] {
            if field.raw(&w) != 0 {
                state |= bit;
            }
        }
        out(CanEvent::MotorFeedback(MotorFeedback {
            hip_angle_urad: l.hip_angle.value(&w) as i32,
            hip_velocity_mradps: l.hip_velocity.value(&w) as i16,
            state,
            counter: Some(l.counter.raw(&w) as u8),
        }));
    }
}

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
            part.seq.put_bits(data, sample.seq);
            for (field, target) in &part.fields {
                match *target {
                    Target::Channel(c) => {
                        field.put(data, i64::from(sample.counts[c]), CHANNEL_NAMES[c])?
                    }
                    Target::Resolver => field.put(data, i64::from(sample.resolver), "resolver")?,
                    Target::Flag(mask) => field.put_bits(data, u64::from(sample.flags & mask != 0)),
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
        l.seq.put_bits(&mut data, seq);
        l.board_time.put_bits(&mut data, board_time_us);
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
        l.enabled.put_bits(&mut d, u64::from(feedback.enabled()));
        l.fault.put_bits(&mut d, u64::from(feedback.fault()));
        l.watchdog_tripped
            .put_bits(&mut d, u64::from(feedback.watchdog_tripped()));
        l.counter
            .put(&mut d, i64::from(feedback.counter.unwrap_or(0)), "counter")?;
        Ok(frame(l.msg, d))
    }
}

const CHANNEL_NAMES: [&str; N_CHANNELS] = ["ch1", "ch2", "ch3", "ch4", "ch5", "ch6", "ch7", "ch8"];

/// Flag bits a CAN sample can carry (bits 0–10).
pub const CAN_FLAGS_MASK: u16 = flags::OVERRANGE_MASK | flags::RESOLVER_FAULT_MASK;

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> CanLayout {
        CanLayout::acc8r().unwrap()
    }

    fn sample(seq: u64, t: u64) -> RawSample {
        RawSample {
            seq,
            board_time_us: t,
            counts: [1000, -1000, 2, -2, 32767, -32768, 7, -7],
            resolver: 0xFEDC,
            flags: 0x0481,
        }
    }

    fn run(decoder: &mut CanDecoder, frames: &[CanFrame]) -> Vec<CanEvent> {
        let mut events = Vec::new();
        for f in frames {
            decoder.push(f, None, &mut |e| events.push(e));
        }
        events
    }

    fn samples(events: &[CanEvent]) -> Vec<CanSample> {
        events
            .iter()
            .filter_map(|e| {
                if let CanEvent::Sample(s) = e {
                    Some(*s)
                } else {
                    None
                }
            })
            .collect()
    }

    /// ACC_A/B/C and TIME frames worked by hand from ICD section 4.
    #[test]
    fn hand_worked_frames() {
        let enc = CanEncoder::new(layout());
        let s = RawSample {
            seq: 0x1_05,
            board_time_us: 0,
            counts: [0x1234, -1, -32768, 1, 2, 3, 0x0102, -2],
            resolver: 0xABCD,
            // ch1, ch3, ch4, ch8 overrange; LOS and LOT.
            flags: 0b0000_0101_1000_1101,
        };
        let [a, b, c] = enc.encode_sample(&s).unwrap();
        assert_eq!((a.id, a.len, a.extended), (0x120, 8, false));
        assert_eq!(
            a.data,
            [0x05, 0x34, 0x12, 0xFF, 0xFF, 0x00, 0x80, 0b0000_0101]
        );
        assert_eq!(b.id, 0x121);
        assert_eq!(
            b.data,
            [0x05, 0x01, 0x00, 0x02, 0x00, 0x03, 0x00, 0b0000_0001]
        );
        assert_eq!(c.id, 0x122);
        // byte 7: bit1 ch8 overrange, bit4 LOS, bit6 LOT.
        assert_eq!(
            c.data,
            [0x05, 0x02, 0x01, 0xFE, 0xFF, 0xCD, 0xAB, 0b0101_0010]
        );
        let t = enc.encode_time(0x105, 0x1_2345_6789);
        assert_eq!(
            (t.id, t.data),
            (0x123, [0x05, 0, 0, 0, 0x89, 0x67, 0x45, 0x23])
        );
        let st = enc.encode_status(&BoardStatus {
            fw_major: 1,
            fw_minor: 2,
            fs_hz: 1000,
            state: 1,
            error_count: 3,
        });
        assert_eq!(
            st.map(|f| (f.id, f.data)),
            Ok((0x12F, [1, 2, 0xE8, 0x03, 1, 3, 0, 0]))
        );

        // Decoding the hand-written bytes (not the encoder's) gives the sample back.
        let mk = |id: u32, data: [u8; 8]| CanFrame::new(id, &data).unwrap();
        let mut d = CanDecoder::with_defaults(layout());
        let events = run(
            &mut d,
            &[
                mk(0x123, [0x05, 0, 0, 0, 0x10, 0x27, 0, 0]),
                mk(
                    0x122,
                    [0x05, 0x02, 0x01, 0xFE, 0xFF, 0xCD, 0xAB, 0b0101_0010],
                ),
                mk(
                    0x120,
                    [0x05, 0x34, 0x12, 0xFF, 0xFF, 0x00, 0x80, 0b0000_0101],
                ),
                mk(
                    0x121,
                    [0x05, 0x01, 0x00, 0x02, 0x00, 0x03, 0x00, 0b0000_0001],
                ),
            ],
        );
        let got = samples(&events);
        assert_eq!(got.len(), 1);
        assert_eq!(
            got[0].raw,
            RawSample {
                seq: 5,
                board_time_us: 10_000,
                ..s
            }
        );
        assert_eq!(got[0].board_time, BoardTimeSource::Measured);
        assert!(d.stats().is_clean(), "{}", d.stats());
    }

    #[test]
    fn motor_frames_round_trip() {
        let enc = CanEncoder::new(layout());
        let mut d = CanDecoder::with_defaults(layout());
        let fb = MotorFeedback {
            hip_angle_urad: -1_500_000,
            hip_velocity_mradps: 250,
            state: 0b101,
            counter: Some(9),
        };
        let cmd = MotorCommand {
            mode: MotorMode::Torque,
            counter: 3,
            setpoint: -1234,
        };
        let f = enc.encode_motor_feedback(&fb).unwrap();
        let a = (-1_500_000i32).to_le_bytes();
        assert_eq!(
            (f.id, f.data),
            (0x141, [a[0], a[1], a[2], a[3], 0xFA, 0x00, 0b101, 9])
        );
        let c = enc.encode_motor_command(&cmd).unwrap();
        let s = (-1234i32).to_le_bytes();
        assert_eq!(
            (c.id, c.data),
            (0x140, [1, 3, s[0], s[1], s[2], s[3], 0, 0])
        );
        let events = run(
            &mut d,
            &[
                f,
                c,
                CanFrame::new(0x140, &[7, 0, 0, 0, 0, 0, 0, 0]).unwrap(),
            ],
        );
        assert_eq!(events[0], CanEvent::MotorFeedback(fb));
        assert_eq!(events[1], CanEvent::MotorCommand(cmd));
        assert!(matches!(
            events[2],
            CanEvent::Problem(Problem {
                kind: ProblemKind::BadValue,
                ..
            })
        ));
    }

    #[test]
    fn extrapolates_between_time_frames() {
        let enc = CanEncoder::new(layout());
        let mut d = CanDecoder::with_defaults(layout());
        let mut frames = vec![enc
            .encode_status(&BoardStatus {
                fw_major: 1,
                fw_minor: 0,
                fs_hz: 1000,
                state: 1,
                error_count: 0,
            })
            .unwrap()];
        for k in 0..300u64 {
            let t = 5_000_000 + 1000 * k;
            if k % 100 == 10 {
                frames.push(enc.encode_time(k, t));
            }
            frames.extend(enc.encode_sample(&sample(k, t)).unwrap());
        }
        let events = run(&mut d, &frames);
        let got = samples(&events);
        assert_eq!(got.len(), 300, "{}", d.stats());
        for (k, s) in got.iter().enumerate() {
            let k = k as u64;
            assert_eq!(s.raw, sample(k, 5_000_000 + 1000 * k));
            let measured = k % 100 == 10;
            assert_eq!(
                s.board_time == BoardTimeSource::Measured,
                measured,
                "k = {k}"
            );
        }
        assert!(d.stats().is_clean(), "{}", d.stats());
        // The first ten waited for the first TIME frame and came out with it.
        let first_time = events
            .iter()
            .position(|e| matches!(e, CanEvent::BoardTime { .. }));
        let first_sample = events.iter().position(|e| matches!(e, CanEvent::Sample(_)));
        assert!(first_time < first_sample);
    }

    #[test]
    fn seq_wraps_and_gaps() {
        let enc = CanEncoder::new(layout());
        let mut d = CanDecoder::with_defaults(layout());
        let mut frames = vec![enc.encode_time(250, 0)];
        for k in (250..262u64).filter(|k| *k != 256 && *k != 257) {
            frames.extend(enc.encode_sample(&sample(k, 2000 * (k - 250))).unwrap());
        }
        let events = run(&mut d, &frames);
        let seqs: Vec<u64> = samples(&events).iter().map(|s| s.raw.seq).collect();
        assert_eq!(seqs, [250, 251, 252, 253, 254, 255, 258, 259, 260, 261]);
        assert_eq!(d.stats().count(ProblemKind::SeqGap), 2);
        for s in samples(&events) {
            assert_eq!(s.raw.board_time_us, 2000 * (s.raw.seq - 250));
        }
    }

    #[test]
    fn incomplete_duplicate_and_conflicting() {
        let enc = CanEncoder::new(layout());
        let mut d = CanDecoder::with_defaults(layout());
        let s = |k| enc.encode_sample(&sample(k, 2000 * k)).unwrap();
        let [a0, b0, c0] = s(0);
        let [a1, _b1, c1] = s(1);
        let [a2, b2, c2] = s(2);
        let [a3, b3, c3] = s(3);
        let mut bad_b3 = b3;
        bad_b3.data[2] ^= 1;
        let unknown = CanFrame::new(0x7FF, &[0; 8]).unwrap();
        let short = CanFrame::new(0x120, &[0; 7]).unwrap();
        let remote = CanFrame::new_remote(0x121, false, 8).unwrap();
        let error = CanFrame::new_error(0x4, &[0; 8]).unwrap();
        let ext = CanFrame::new_extended(0x120, &[0; 8]).unwrap();
        let frames = [
            enc.encode_time(0, 0),
            a0,
            b0,
            c0,
            c0, // duplicate after completion
            a1,
            c1, // b1 lost: sample 1 incomplete
            c2,
            a2,
            a2,
            b2, // duplicate within
            a3,
            b3,
            bad_b3,
            c3, // conflict: sample 3 discarded
            unknown,
            short,
            remote,
            error,
            ext,
        ];
        let events = run(&mut d, &frames);
        let seqs: Vec<u64> = samples(&events).iter().map(|s| s.raw.seq).collect();
        assert_eq!(seqs, [0, 2]);
        let st = d.stats();
        assert_eq!(st.count(ProblemKind::DuplicateFrame), 2);
        assert_eq!(st.count(ProblemKind::IncompleteSample), 2);
        assert_eq!(st.count(ProblemKind::ConflictingFrame), 1);
        assert_eq!(st.count(ProblemKind::SeqGap), 0);
        assert_eq!(st.count(ProblemKind::UnknownId), 2);
        assert_eq!(st.count(ProblemKind::BadDlc), 1);
        assert_eq!(st.count(ProblemKind::RemoteFrame), 1);
        assert_eq!(st.count(ProblemKind::ErrorFrame), 1);
        assert_eq!(st.lost_samples(), 2);
        let first = st.get(ProblemKind::IncompleteSample).first.unwrap();
        assert_eq!((first.offset, first.sample_index), (7, 1)); // revealed by c2, frame 7
    }

    #[test]
    fn time_frame_reveals_a_long_dropout() {
        let enc = CanEncoder::new(layout());
        let mut d = CanDecoder::with_defaults(layout()); // 500 Hz nominal
        let mut frames = vec![enc.encode_time(0, 0)];
        frames.extend(enc.encode_sample(&sample(0, 0)).unwrap());
        // 300 samples lost: seq 300 arrives as 44 (mod 256).
        frames.extend(enc.encode_sample(&sample(300, 600_000)).unwrap());
        frames.push(enc.encode_time(300, 600_000));
        let events = run(&mut d, &frames);
        assert_eq!(d.stats().count(ProblemKind::SeqGap), 43);
        assert_eq!(
            d.stats().count(ProblemKind::BoardTimeJump),
            1,
            "{}",
            d.stats()
        );
        let jump = events.iter().find_map(|e| match e {
            CanEvent::Problem(p) if p.kind == ProblemKind::BoardTimeJump => Some(p.detail),
            _ => None,
        });
        assert_eq!(
            jump,
            Some(Detail::BoardTime {
                previous_us: 0,
                found_us: 600_000,
                expected_us: Some(88_000)
            })
        );
    }

    #[test]
    fn samples_without_time_are_dropped_at_the_end() {
        let enc = CanEncoder::new(layout());
        let mut d = CanDecoder::new(
            layout(),
            CanConfig {
                max_samples_awaiting_time: 2,
                ..CanConfig::default()
            },
        )
        .unwrap();
        let mut frames = Vec::new();
        for k in 0..3 {
            frames.extend(enc.encode_sample(&sample(k, 0)).unwrap());
        }
        frames.extend(&enc.encode_sample(&sample(3, 0)).unwrap()[..2]);
        let mut events = run(&mut d, &frames);
        d.finish(&mut |e| events.push(e));
        assert!(samples(&events).is_empty());
        assert_eq!(d.stats().count(ProblemKind::NoBoardTime), 3);
        assert_eq!(d.stats().count(ProblemKind::Truncated), 1);
        assert_eq!(d.stats().lost_samples(), 3);
    }

    #[test]
    fn rebasing_and_setup_errors() {
        let dbc = Dbc::parse(ACC8R_DBC).unwrap();
        let l = CanLayout::new(&dbc, &CanMap::default(), Some(0x200)).unwrap();
        let ids: Vec<(&str, u32)> = l.messages().map(|(n, id, _)| (n, id)).collect();
        assert_eq!(
            ids,
            [
                ("ACC_A", 0x200),
                ("ACC_B", 0x201),
                ("ACC_C", 0x202),
                ("TIME", 0x203),
                ("STATUS", 0x20F),
                ("MOTOR_CMD", 0x140),
                ("MOTOR_FB", 0x141)
            ]
        );
        let enc = CanEncoder::new(l.clone());
        let mut d = CanDecoder::with_defaults(l);
        let mut frames = vec![enc.encode_time(0, 0)];
        frames.extend(enc.encode_sample(&sample(0, 0)).unwrap());
        assert_eq!(samples(&run(&mut d, &frames)).len(), 1);
        // 0x132 puts STATUS (B+15) on MOTOR_FB's 0x141.
        assert!(matches!(
            CanLayout::new(&dbc, &CanMap::default(), Some(0x132)),
            Err(CanSetupError::IdCollision { id: 0x141, .. })
        ));
        assert!(matches!(
            CanLayout::new(&dbc, &CanMap::default(), Some(0x7F5)),
            Err(CanSetupError::IdOutOfRange { .. })
        ));
        let map = CanMap {
            resolver: "nope".into(),
            ..CanMap::default()
        };
        let e = CanLayout::new(&dbc, &map, None).unwrap_err();
        assert!(e.to_string().contains("`nope`"), "{e}");
        let map = CanMap {
            channels: std::array::from_fn(|_| "ch1".to_string()),
            ..CanMap::default()
        };
        assert!(
            CanLayout::new(&dbc, &map, None).is_ok(),
            "one signal may feed several channels"
        );
        let map = CanMap {
            resolver: "ch1".into(),
            ..CanMap::default()
        };
        assert!(matches!(
            CanLayout::new(&dbc, &map, None),
            Err(CanSetupError::UnsuitableSignal { .. })
        ));
        let map = CanMap {
            los: "seq".into(),
            ..CanMap::default()
        };
        assert!(matches!(
            CanLayout::new(&dbc, &map, None),
            Err(CanSetupError::AmbiguousSignal { .. })
        ));
        assert!(CanDecoder::new(
            layout(),
            CanConfig {
                nominal_fs_hz: 0.0,
                ..CanConfig::default()
            }
        )
        .is_err());
    }

    #[test]
    fn big_endian_layouts_work_too() {
        // The same board described with Motorola signals: the decoder follows the DBC.
        let text = "BO_ 288 ACC_A: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ ch1 : 15|16@0- (1,0) [0|0] \"\" H\n SG_ ch2 : 31|16@0- (1,0) [0|0] \"\" H\n SG_ ch3 : 47|16@0- (1,0) [0|0] \"\" H\n SG_ ovr_ch1 : 56|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch2 : 57|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch3 : 58|1@0+ (1,0) [0|0] \"\" H\n\
            BO_ 289 ACC_B: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ ch4 : 15|16@0- (1,0) [0|0] \"\" H\n SG_ ch5 : 31|16@0- (1,0) [0|0] \"\" H\n SG_ ch6 : 47|16@0- (1,0) [0|0] \"\" H\n SG_ ovr_ch4 : 56|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch5 : 57|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch6 : 58|1@0+ (1,0) [0|0] \"\" H\n\
            BO_ 290 ACC_C: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ ch7 : 15|16@0- (1,0) [0|0] \"\" H\n SG_ ch8 : 31|16@0- (1,0) [0|0] \"\" H\n SG_ resolver : 47|16@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch7 : 56|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch8 : 57|1@0+ (1,0) [0|0] \"\" H\n SG_ los : 60|1@0+ (1,0) [0|0] \"\" H\n SG_ dos : 61|1@0+ (1,0) [0|0] \"\" H\n SG_ lot : 62|1@0+ (1,0) [0|0] \"\" H\n\
            BO_ 291 TIME: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ board_time : 39|32@0+ (1,0) [0|0] \"\" H\n\
            BO_ 303 STATUS: 8 B\n SG_ fw_major : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ fw_minor : 15|8@0+ (1,0) [0|0] \"\" H\n SG_ sample_rate : 23|16@0+ (1,0) [0|0] \"\" H\n SG_ state : 39|8@0+ (1,0) [0|0] \"\" H\n SG_ error_count : 47|8@0+ (1,0) [0|0] \"\" H\n";
        let dbc = Dbc::parse(text).unwrap();
        let map = CanMap {
            motor_command_message: None,
            motor_feedback_message: None,
            ..CanMap::default()
        };
        let l = CanLayout::new(&dbc, &map, None).unwrap();
        let enc = CanEncoder::new(l.clone());
        let s = sample(5, 10_000);
        let [a, ..] = enc.encode_sample(&s).unwrap();
        // ch1 = 1000 = 0x03E8 big-endian in bytes 1–2.
        assert_eq!(
            a.data,
            [0x05, 0x03, 0xE8, 0xFC, 0x18, 0x00, 0x02, 0b0000_0001]
        );
        let t = enc.encode_time(5, 0x0102_0304);
        assert_eq!(t.data, [5, 0, 0, 0, 0x01, 0x02, 0x03, 0x04]);
        let mut d = CanDecoder::with_defaults(l);
        let mut frames = vec![t];
        frames.extend(enc.encode_sample(&s).unwrap());
        let got = samples(&run(&mut d, &frames));
        assert_eq!(
            got.iter().map(|s| s.raw).collect::<Vec<_>>(),
            [RawSample {
                board_time_us: 0x0102_0304,
                ..s
            }]
        );
        assert!(matches!(
            enc.encode_motor_feedback(&MotorFeedback {
                hip_angle_urad: 0,
                hip_velocity_mradps: 0,
                state: 0,
                counter: None
            }),
            Err(CanEncodeError::NotMapped(_))
        ));
    }
}
