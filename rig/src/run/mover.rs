//! What moves the rig: a plan's phases cut into [`Segment`]s, the
//! [`Mover`] trait the sequencer commands a hip drive through, and
//! [`TrajectoryMover`], which turns a segment into θ1 position setpoints
//! (MOTOR_CMD, one per sample, the watchdog counter incremented) on any
//! source's [`Control`].
//!
//! # Plugging a drive in
//!
//! A hip drive with its own safety guard (issue 11 part A, `rig/src/drive.rs`)
//! plugs in either as the [`Control`] that [`TrajectoryMover`] sends to (the
//! guard wraps the source's `Control`, checks every command against the rig
//! file's `[safety]` and refuses or disables), or as its own [`Mover`]
//! (`begin` a segment, `tick` once per sample, `disable` at teardown and on
//! any stop). The station ([`super::station::DriveStation`]) calls nothing
//! else.

use std::f64::consts::TAU;

use acc8r_proto::icd::MotorMode;
use anyhow::Result;
use drivers::{Control, MotorCommand};
use serde::Serialize;
use sim::scenario::min_jerk;
use sim::ForcedParams;

use super::plan::{Chirp, Motion, MotionLimits, Sine};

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
        /// rad (the simulated rig sets it; a hip drive cannot)
        psi_rad: f64,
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
                psi_rad,
                move_s,
                hold_s,
                swing_s,
            } => vec![Segment::Swing {
                theta1_rad: *theta1_rad,
                psi_rad: *psi_rad,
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
        }
    }

    /// Where its measured window starts, s from its start: a pose after
    /// the move and settle, a swing at release, a sine after its ramp, a
    /// rest and a chirp at once. The window ends with the segment.
    pub fn measured_from_s(&self) -> f64 {
        match self {
            Segment::Rest { .. } | Segment::Chirp { .. } => 0.0,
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
            Segment::Rest { .. } => None,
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
                Some(p.reference(t_s).0)
            }
            Segment::Chirp { chirp } => {
                let k = (chirp.end_hz - chirp.start_hz) / chirp.duration_s;
                let phase = TAU * (chirp.start_hz * t_s + 0.5 * k * t_s * t_s);
                // The amplitude ramps in over the first start period.
                let (env, _, _) = min_jerk((t_s * chirp.start_hz).min(1.0));
                Some(chirp.amplitude_rad * env * phase.sin())
            }
        }
    }
}

/// The hip drive as the sequencer commands it. See the module docs for
/// how a drive plugs in.
pub trait Mover {
    /// How the motion is produced, for the run record.
    fn describe(&self) -> String;
    /// Starts `segment` at board time `t0_s`.
    fn begin(&mut self, segment: &Segment, t0_s: f64) -> Result<()>;
    /// Sends what is due at board time `t_s` (called once per sample).
    fn tick(&mut self, control: &mut dyn Control, t_s: f64) -> Result<()>;
    /// Disables the drive. Called at teardown and on every stop; must be
    /// safe to call at any time, more than once.
    fn disable(&mut self, control: &mut dyn Control) -> Result<()>;
}

/// θ1 position setpoints along each segment, clamped to the safety limits,
/// one MOTOR_CMD per sample with the watchdog counter incremented; the
/// drive disabled (mode 0) where a segment has it free.
#[derive(Debug, Clone)]
pub struct TrajectoryMover {
    limits: MotionLimits,
    segment: Option<(Segment, f64, f64)>,
    last_setpoint_rad: f64,
    counter: u8,
    /// Commands sent.
    pub sent: u64,
}

impl TrajectoryMover {
    /// A mover within `limits`, starting from hanging (θ1 = 0).
    pub fn new(limits: MotionLimits) -> Self {
        Self {
            limits,
            segment: None,
            last_setpoint_rad: 0.0,
            counter: 0,
            sent: 0,
        }
    }

    /// The command due `t_s` of board time (mode and setpoint).
    pub fn command_at(&self, t_s: f64) -> MotorCommand {
        let setpoint = self
            .segment
            .and_then(|(seg, t0, from)| seg.setpoint_rad(t_s - t0, from));
        match setpoint {
            Some(theta) => {
                let m = self.limits.max_theta1_rad;
                MotorCommand {
                    mode: MotorMode::Position,
                    counter: self.counter,
                    setpoint: (theta.clamp(-m, m) * 1e6).round() as i32,
                }
            }
            None => MotorCommand {
                mode: MotorMode::Disabled,
                counter: self.counter,
                setpoint: 0,
            },
        }
    }
}

impl Mover for TrajectoryMover {
    fn describe(&self) -> String {
        "hip drive in position mode: one MOTOR_CMD per sample along the plan's trajectory".into()
    }

    fn begin(&mut self, segment: &Segment, t0_s: f64) -> Result<()> {
        self.segment = Some((*segment, t0_s, self.last_setpoint_rad));
        Ok(())
    }

    fn tick(&mut self, control: &mut dyn Control, t_s: f64) -> Result<()> {
        let cmd = self.command_at(t_s);
        control.send_motor(&cmd)?;
        self.counter = self.counter.wrapping_add(1);
        self.sent += 1;
        self.last_setpoint_rad = match cmd.mode {
            MotorMode::Position => f64::from(cmd.setpoint) * 1e-6,
            // Released: the next hold starts from hanging.
            _ => 0.0,
        };
        Ok(())
    }

    fn disable(&mut self, control: &mut dyn Control) -> Result<()> {
        self.segment = None;
        let cmd = MotorCommand {
            mode: MotorMode::Disabled,
            counter: self.counter,
            setpoint: 0,
        };
        self.counter = self.counter.wrapping_add(1);
        control.send_motor(&cmd)?;
        Ok(())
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
            psi_rad: 0.0,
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

    struct Log(Vec<MotorCommand>);
    impl Control for Log {
        fn send(&mut self, _: &drivers::Command) -> Result<(), drivers::SourceError> {
            Ok(())
        }
        fn send_motor(&mut self, c: &MotorCommand) -> Result<(), drivers::SourceError> {
            self.0.push(*c);
            Ok(())
        }
    }

    #[test]
    fn trajectory_mover_counts_clamps_and_disables() {
        let mut m = TrajectoryMover::new(MotionLimits {
            max_theta1_rad: 0.3,
            ..MotionLimits::DEFAULT
        });
        let mut log = Log(Vec::new());
        let seg = Segment::Pose {
            theta1_rad: 0.5,
            move_s: 0.1,
            settle_s: 0.0,
            hold_s: 1.0,
        };
        m.begin(&seg, 10.0).unwrap();
        for k in 0..300 {
            m.tick(&mut log, 10.0 + k as f64 * 0.002).unwrap();
        }
        m.disable(&mut log).unwrap();
        let counters: Vec<u8> = log.0.iter().map(|c| c.counter).collect();
        assert!(counters.windows(2).all(|w| w[1] == w[0].wrapping_add(1)));
        assert!(log.0.iter().all(|c| c.setpoint.abs() <= 300_000));
        assert_eq!(log.0[299].setpoint, 300_000);
        assert_eq!(log.0.last().unwrap().mode, MotorMode::Disabled);
    }
}
