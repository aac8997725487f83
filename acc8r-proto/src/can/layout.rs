//! The layout compiler: a [`CanMap`] of names checked against a parsed
//! [`Dbc`] and compiled into identifiers, lengths and [`BitField`]s, with the
//! board's messages optionally moved to another base identifier.

use super::map::CanMap;
use super::{ACC8R_DBC, CHANNEL_NAMES};
use crate::bits::BitField;
use crate::dbc::{Dbc, DbcError, Message, Signal};
use crate::frame::{EXTENDED_ID_MAX, STANDARD_ID_MAX};
use crate::icd::flags;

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

/// Identifier and length of a mapped message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct MsgId {
    pub(super) id: u32,
    pub(super) extended: bool,
    pub(super) dlc: u8,
}

/// What a signal of an ACC frame fills in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Target {
    Channel(usize),
    Resolver,
    Flag(u16),
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct AccPart {
    pub(super) msg: MsgId,
    pub(super) seq: BitField,
    pub(super) fields: Vec<(BitField, Target)>,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct TimeLayout {
    pub(super) msg: MsgId,
    pub(super) seq: BitField,
    pub(super) board_time: BitField,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct StatusLayout {
    pub(super) msg: MsgId,
    pub(super) fw_major: BitField,
    pub(super) fw_minor: BitField,
    pub(super) sample_rate: BitField,
    pub(super) state: BitField,
    pub(super) error_count: BitField,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct MotorCommandLayout {
    pub(super) msg: MsgId,
    pub(super) mode: BitField,
    pub(super) counter: BitField,
    pub(super) setpoint: BitField,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct MotorFeedbackLayout {
    pub(super) msg: MsgId,
    pub(super) hip_angle: BitField,
    pub(super) hip_velocity: BitField,
    pub(super) enabled: BitField,
    pub(super) fault: BitField,
    pub(super) watchdog_tripped: BitField,
    pub(super) counter: BitField,
}

/// Which message a frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Route {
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
    pub(super) acc: [AccPart; 3],
    pub(super) time: TimeLayout,
    pub(super) status: StatusLayout,
    pub(super) motor_command: Option<MotorCommandLayout>,
    pub(super) motor_feedback: Option<MotorFeedbackLayout>,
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
) -> Result<BitField, CanSetupError> {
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
) -> Result<BitField, CanSetupError> {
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
    let field = signal.field();
    if !field.fits_classic_frame() || field.bytes_needed() > usize::from(message.dlc) {
        return Err(unsuitable(format!(
            "it reaches byte {}, beyond the message's {} bytes",
            field.bytes_needed().saturating_sub(1),
            message.dlc
        )));
    }
    Ok(field)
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
        let mut fields: [Vec<(BitField, Target)>; 3] = Default::default();
        let mut targets: Vec<(&str, Target, &'static str, Need)> = Vec::new();
        for (i, name) in map.channels.iter().enumerate() {
            targets.push((name, Target::Channel(i), CHANNEL_NAMES[i], Need::Signed(16)));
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
        let part =
            |m: &Message, fields: Vec<(BitField, Target)>| -> Result<AccPart, CanSetupError> {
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
        if acc.iter().any(|p| p.seq.bits() != acc[0].seq.bits()) {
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
        if time.seq.bits() != acc[0].seq.bits() {
            return Err(CanSetupError::UnsuitableSignal {
                message: time_msg.name.clone(),
                signal: map.seq.clone(),
                what: "sequence number",
                reason: format!(
                    "it has {} bits, the ACC messages' seq has {}",
                    time.seq.bits(),
                    acc[0].seq.bits()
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
        self.acc[0].seq.bits()
    }

    #[inline]
    pub(super) fn route(&self, id: u32, extended: bool) -> Option<(Route, u8)> {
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
