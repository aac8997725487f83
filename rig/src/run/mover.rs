//! What moves the rig: a plan's phases cut into [`Segment`]s, the
//! [`Mover`] trait that turns a segment into hip setpoints, and
//! [`TrajectoryMover`], θ1 position setpoints along each segment.
//!
//! A mover only says what it wants ([`Setpoint`]); it never sends. The
//! station ([`super::station::DriveStation`]) puts every setpoint through
//! the [`DriveGuard`](crate::drive::DriveGuard) — checked against the rig
//! file's `[safety]`, the watchdog counter stepped — and sends the guard's
//! MOTOR_CMD (one per sample) on the source's `Control`, or only disable
//! commands once the guard has stopped.

use std::f64::consts::TAU;

use serde::Serialize;
use sim::scenario::min_jerk;
use sim::ForcedParams;

use super::plan::{Chirp, Motion, Sine};
use crate::drive::Setpoint;

/// One stretch of motion: a phase is one or more segments (a static phase
/// one per pose, a forced phase one per sine).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Segment {
    /// Hanging still, drive disabled.
    Rest {
        /// s
        duration_s: f64,
    },
    /// Move θ1 to a pose (minimum jerk), settle, hold.
    Pose {
        /// rad
        theta1_rad: f64,
        /// s
        move_s: f64,
        /// s
        settle_s: f64,
        /// s
        hold_s: f64,
    },
    /// Move to a pose, hold, release; swing freely.
    Swing {
        /// rad
        theta1_rad: f64,
        /// s
        move_s: f64,
        /// s
        hold_s: f64,
        /// s
        swing_s: f64,
    },
    /// A hip sine with its ramp.
    Sine {
        /// The sine.
        sine: Sine,
        /// Periods of ramp.
        ramp_periods: f64,
    },
    /// A hip chirp.
    Chirp {
        /// The chirp.
        chirp: Chirp,
    },
    /// The teardown's park: back to hanging (θ1 = 0, minimum jerk) over
    /// `park_s`, then the drive disabled for `after_s` while the feedback
    /// confirms it.
    Park {
        /// s
        park_s: f64,
        /// s
        after_s: f64,
    },
    /// Disable commands only, for `duration_s` (the teardown after a stop).
    Disable {
        /// s
        duration_s: f64,
    },
}

impl Segment {
    /// The segments of a phase's motion.
    pub fn of(motion: &Motion) -> Vec<Segment> {
        match motion {
            Motion::Rest { duration_s } => vec![Segment::Rest {
                duration_s: *duration_s,
            }],
            Motion::Static {
                move_s,
                settle_s,
                poses,
            } => poses
                .iter()
                .map(|p| Segment::Pose {
                    theta1_rad: p.theta1_rad,
                    move_s: *move_s,
                    settle_s: *settle_s,
                    hold_s: p.hold_s,
                })
                .collect(),
            Motion::FreeSwing {
                theta1_rad,
                move_s,
                hold_s,
                swing_s,
            } => vec![Segment::Swing {
                theta1_rad: *theta1_rad,
                move_s: *move_s,
                hold_s: *hold_s,
                swing_s: *swing_s,
            }],
            Motion::Forced {
                sines,
                ramp_periods,
            } => sines
                .iter()
                .map(|s| Segment::Sine {
                    sine: *s,
                    ramp_periods: *ramp_periods,
                })
                .collect(),
            Motion::Chirp { chirp } => vec![Segment::Chirp { chirp: *chirp }],
        }
    }

    /// Its duration, s.
    pub fn duration_s(&self) -> f64 {
        match self {
            Segment::Rest { duration_s } => *duration_s,
            Segment::Pose {
                move_s,
                settle_s,
                hold_s,
                ..
            } => move_s + settle_s + hold_s,
            Segment::Swing {
                move_s,
                hold_s,
                swing_s,
                ..
            } => move_s + hold_s + swing_s,
            Segment::Sine { sine, .. } => sine.duration_s,
            Segment::Chirp { chirp } => chirp.duration_s,
            Segment::Park { park_s, after_s } => park_s + after_s,
            Segment::Disable { duration_s } => *duration_s,
        }
    }

    /// Whether the hip drive moves the rig in it.
    pub fn moves(&self) -> bool {
        !matches!(self, Segment::Rest { .. } | Segment::Disable { .. })
    }

    /// Where its measured window starts, s from its start: a pose after
    /// the move and settle, a swing at release, a sine after its ramp, a
    /// rest and a chirp at once. The window ends with the segment.
    pub fn measured_from_s(&self) -> f64 {
        match self {
            Segment::Rest { .. }
            | Segment::Chirp { .. }
            | Segment::Park { .. }
            | Segment::Disable { .. } => 0.0,
            Segment::Pose {
                move_s, settle_s, ..
            } => move_s + settle_s,
            Segment::Swing { move_s, hold_s, .. } => move_s + hold_s,
            Segment::Sine { sine, ramp_periods } => ramp_periods / sine.frequency_hz,
        }
    }

    /// The θ1 setpoint `t_s` into the segment, rad, starting from
    /// `from_rad`; `None` where the drive is disabled (rest, free swing).
    pub fn setpoint_rad(&self, t_s: f64, from_rad: f64) -> Option<f64> {
        let towards = |target: f64, move_s: f64| {
            let (s, _, _) = min_jerk((t_s / move_s).clamp(0.0, 1.0));
            from_rad + (target - from_rad) * s
        };
        match self {
            Segment::Rest { .. } | Segment::Disable { .. } => None,
            Segment::Park { park_s, .. } => (t_s < *park_s).then(|| towards(0.0, *park_s)),
            Segment::Pose {
                theta1_rad, move_s, ..
            } => Some(towards(*theta1_rad, *move_s)),
            Segment::Swing {
                theta1_rad,
                move_s,
                hold_s,
                ..
            } => (t_s < move_s + hold_s).then(|| towards(*theta1_rad, *move_s)),
            Segment::Sine { sine, ramp_periods } => {
                let p = ForcedParams {
                    rest_s: 0.0,
                    frequency_hz: sine.frequency_hz,
                    amplitude_rad: sine.amplitude_rad,
                    ramp_periods: *ramp_periods,
                    ..ForcedParams::default()
                };
                let ramp_s = ramp_periods / sine.frequency_hz;
                Some(p.reference(t_s).0 + fade(from_rad, t_s, ramp_s))
            }
            Segment::Chirp { chirp } => {
                let k = (chirp.end_hz - chirp.start_hz) / chirp.duration_s;
                let phase = TAU * (chirp.start_hz * t_s + 0.5 * k * t_s * t_s);
                // The amplitude ramps in over the first start period.
                let (env, _, _) = min_jerk((t_s * chirp.start_hz).min(1.0));
                let fade_s = 1.0 / chirp.start_hz;
                Some(chirp.amplitude_rad * env * phase.sin() + fade(from_rad, t_s, fade_s))
            }
        }
    }
}

/// A sine or chirp starts where the hip was held (`from_rad`): that offset
/// fades out along a minimum-jerk path over the ramp (at least 0.5 s), so
/// the drive is never asked to jump.
fn fade(from_rad: f64, t_s: f64, ramp_s: f64) -> f64 {
    let (s, _, _) = min_jerk((t_s / ramp_s.max(0.5)).clamp(0.0, 1.0));
    from_rad * (1.0 - s)
}

/// What the sequencer asks of the hip drive, segment by segment. The
/// station guards and sends it (module docs).
pub trait Mover {
    /// How the motion is produced, for the run record.
    fn describe(&self) -> String;
    /// Starts `segment` at board time `t0_s`.
    fn begin(&mut self, segment: &Segment, t0_s: f64);
    /// The setpoint due at board time `t_s` (asked once per sample).
    fn setpoint(&mut self, t_s: f64) -> Setpoint;
    /// The drive was disabled (a stop, the end): nothing more is due, and
    /// a later hold starts from hanging.
    fn released(&mut self);
}

/// θ1 position setpoints along each segment ([`Segment::setpoint_rad`]),
/// `Disabled` where a segment has the hip free. Nothing is clamped: the
/// guard refuses a setpoint beyond the limits and stops the run.
#[derive(Debug, Clone, Default)]
pub struct TrajectoryMover {
    segment: Option<(Segment, f64, f64)>,
    last_setpoint_rad: f64,
}

impl TrajectoryMover {
    /// A mover starting from hanging (θ1 = 0).
    pub fn new() -> Self {
        Self::default()
    }
}

impl Mover for TrajectoryMover {
    fn describe(&self) -> String {
        "hip drive in position mode: one MOTOR_CMD per sample along the plan's trajectory, \
         each checked by the drive guard against the rig file's [safety]"
            .into()
    }

    fn begin(&mut self, segment: &Segment, t0_s: f64) {
        self.segment = Some((*segment, t0_s, self.last_setpoint_rad));
    }

    fn setpoint(&mut self, t_s: f64) -> Setpoint {
        let theta = self
            .segment
            .and_then(|(seg, t0, from)| seg.setpoint_rad(t_s - t0, from));
        match theta {
            Some(theta1_rad) => {
                self.last_setpoint_rad = theta1_rad;
                Setpoint::Position { theta1_rad }
            }
            None => {
                // Released: the next hold starts from hanging.
                self.last_setpoint_rad = 0.0;
                Setpoint::Disabled
            }
        }
    }

    fn released(&mut self) {
        self.segment = None;
        self.last_setpoint_rad = 0.0;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn setpoints_follow_the_segment() {
        let pose = Segment::Pose {
            theta1_rad: 0.4,
            move_s: 1.0,
            settle_s: 0.5,
            hold_s: 2.0,
        };
        assert_eq!(pose.setpoint_rad(0.0, 0.1), Some(0.1));
        // Minimum jerk is half way at half time.
        assert!((pose.setpoint_rad(0.5, 0.0).unwrap() - 0.2).abs() < 1e-12);
        assert_eq!(pose.setpoint_rad(3.0, 0.0), Some(0.4));
        assert_eq!(pose.measured_from_s(), 1.5);
        let swing = Segment::Swing {
            theta1_rad: 0.5,
            move_s: 1.0,
            hold_s: 1.0,
            swing_s: 3.0,
        };
        assert_eq!(swing.setpoint_rad(1.5, 0.0), Some(0.5));
        assert_eq!(swing.setpoint_rad(2.0, 0.0), None);
        let sine = Segment::Sine {
            sine: Sine {
                frequency_hz: 2.0,
                amplitude_rad: 0.1,
                duration_s: 5.0,
            },
            ramp_periods: 1.0,
        };
        // After the ramp, A sin(2π f t).
        let t = 1.125;
        let want = 0.1 * (TAU * 2.0 * t).sin();
        assert!((sine.setpoint_rad(t, 0.0).unwrap() - want).abs() < 1e-12);
    }

    #[test]
    fn a_sine_fades_in_from_the_held_pose() {
        let sine = Segment::Sine {
            sine: Sine {
                frequency_hz: 5.0,
                amplitude_rad: 0.1,
                duration_s: 2.0,
            },
            ramp_periods: 1.0,
        };
        // Starts where the hip was, and from the ramp's end (0.5 s at
        // least) is the sine alone.
        assert_eq!(sine.setpoint_rad(0.0, 0.7), Some(0.7));
        let t = 0.55;
        let want = 0.1 * (TAU * 5.0 * t).sin();
        assert!((sine.setpoint_rad(t, 0.7).unwrap() - want).abs() < 1e-12);
    }

    #[test]
    fn trajectory_mover_holds_releases_and_parks() {
        let mut m = TrajectoryMover::new();
        let seg = Segment::Pose {
            theta1_rad: 0.5,
            move_s: 0.1,
            settle_s: 0.0,
            hold_s: 1.0,
        };
        m.begin(&seg, 10.0);
        // Not clamped: the guard, not the mover, refuses what is too far.
        assert_eq!(m.setpoint(10.5), Setpoint::Position { theta1_rad: 0.5 });
        // The park goes back from the last setpoint to hanging, then disables.
        m.begin(
            &Segment::Park {
                park_s: 2.0,
                after_s: 0.1,
            },
            11.0,
        );
        let Setpoint::Position { theta1_rad } = m.setpoint(12.0) else {
            panic!("parking")
        };
        assert!((theta1_rad - 0.25).abs() < 1e-12);
        assert_eq!(m.setpoint(13.05), Setpoint::Disabled);
        m.released();
        assert_eq!(m.setpoint(13.1), Setpoint::Disabled);
    }
}
