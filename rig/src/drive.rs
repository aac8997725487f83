//! Host-side hip-drive control with software safety limits: [`DriveGuard`]
//! turns the plan's setpoints into MOTOR_CMD messages (ICD section 6), one
//! per sample, with an incrementing watchdog counter, and refuses to send a
//! motion command once anything is wrong.
//!
//! # Use (the plan runner, `rig drive`)
//!
//! ```text
//! let mut guard = DriveGuard::new(&rig.safety, fs_hz)?;
//! loop {
//!     if stop_flag.is_set() { guard.stop(StopReason::Interrupted); }
//!     match source.next_event(guard.sample_timeout())? {
//!         Some(SourceEvent::Sample(s)) => {
//!             guard.on_sample(s.raw.board_time_us);
//!             let cmd = match guard.command(plan.setpoint_at(t)) {
//!                 Ok(cmd) => cmd,                      // a motion command
//!                 Err(stop) => { record(stop); guard.disable_command() } // mode 0
//!             };
//!             source.control().unwrap().send_motor(&cmd)?;
//!         }
//!         Some(SourceEvent::MotorFeedback { feedback, .. }) => { guard.on_feedback(&feedback); }
//!         None => { guard.on_no_sample(); }           // nothing for safety.sample_timeout_s
//!         _ => {}
//!     }
//! }
//! // teardown: send guard.disable_command() (also after an error).
//! ```
//!
//! * One command per sample ([`DriveGuard::command`] on each
//!   [`SourceEvent::Sample`](drivers::SourceEvent)): commands are paced by
//!   the board's samples, so when samples stop, commands stop and the
//!   drive's own 50 ms watchdog disables it even if the host hangs or dies
//!   (`kill -9`).
//! * Every check latches a [`Stop`]: from then on [`DriveGuard::command`]
//!   returns it and the caller sends only [`DriveGuard::disable_command`]
//!   (mode 0, the next counter): no motion command is ever sent once a
//!   limit is exceeded, the feedback reports a fault or a tripped watchdog,
//!   samples stopped, or the run was interrupted. The disable command goes
//!   out with the very next sample (within one sample period, 2 ms at
//!   500 Hz), or at once from [`DriveGuard::on_no_sample`].
//! * Checks: a setpoint outside the limits (position beyond `theta1_*`,
//!   torque beyond `torque_max_nm`) is refused before it is sent; the
//!   feedback's θ1 beyond `theta1_*` or |θ̇1| beyond
//!   `hip_velocity_max_radps`, its fault or watchdog bit, stop the run;
//!   an enabled command whose feedback has not come for [`FEEDBACK_TIMEOUT_US`]
//!   of board time stops it; a gap of [`SAMPLE_GAP_US`] or more of board time
//!   between two samples, or [`DriveGuard::on_no_sample`], stops it.
//! * MOTOR_FB carries no torque (ICD 1.0), so `torque_max_nm` bounds the
//!   torque-mode setpoints only; in position mode the drive's own torque
//!   limit applies.
//!
//! The limits come from the rig file's `[safety]` section
//! ([`SafetyLimits`]; keys in `docs/drive.md`).

use std::fmt;

use acc8r_proto::{MotorCommand, MotorFeedback, MotorMode};
use serde::Serialize;

/// A wait of this long for the next sample means the samples stopped: the
/// default of the rig file's `safety.sample_timeout_s` (the `next_event`
/// timeout of `rig drive` on a real link), µs.
pub const SAMPLE_TIMEOUT_US: u64 = 40_000;
/// The default, as a `Duration` for `Source::next_event`.
pub const SAMPLE_TIMEOUT: std::time::Duration = std::time::Duration::from_micros(SAMPLE_TIMEOUT_US);
/// Two samples this far apart in board time (or more) mean samples were lost
/// for longer than the guard may go without: the run stops, µs.
pub const SAMPLE_GAP_US: u64 = 20_000;
/// While enabled, no feedback for this long (board time of the samples) stops
/// the run: the drive is not answering, µs.
pub const FEEDBACK_TIMEOUT_US: u64 = 40_000;

/// Software limits of the hip drive (rig file `[safety]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SafetyLimits {
    /// Lowest θ1 allowed, rad (`theta1_min_rad`, default −60°).
    pub theta1_min_rad: f64,
    /// Highest θ1 allowed, rad (`theta1_max_rad`, default +60°).
    pub theta1_max_rad: f64,
    /// Highest |θ̇1| allowed, rad/s (`hip_velocity_max_radps`, default 12).
    pub hip_velocity_max_radps: f64,
    /// Highest |torque| a torque-mode setpoint may ask, N·m
    /// (`torque_max_nm`, default 10).
    pub torque_max_nm: f64,
    /// No sample for this long (host clock) stops the run, s
    /// (`sample_timeout_s`, default [`SAMPLE_TIMEOUT_US`] = 0.040). Longer
    /// only for a host that cannot hold the board's pace, such as the
    /// emulated VM of `ci-vm/` (docs/socketcan-vm.md): the drive's own 50 ms
    /// watchdog still disables it when commands stop, since commands are
    /// paced by the samples.
    pub sample_timeout_s: f64,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        Self {
            theta1_min_rad: -60f64.to_radians(),
            theta1_max_rad: 60f64.to_radians(),
            hip_velocity_max_radps: 12.0,
            torque_max_nm: 10.0,
            sample_timeout_s: SAMPLE_TIMEOUT_US as f64 * 1e-6,
        }
    }
}

/// Outer bounds the `[safety]` keys must lie in: (key, low, high).
pub const SAFETY_BOUNDS: [(&str, f64, f64); 5] = [
    ("theta1_min_rad", -std::f64::consts::PI, 0.0),
    ("theta1_max_rad", 0.0, std::f64::consts::PI),
    ("hip_velocity_max_radps", 0.0, 50.0),
    ("torque_max_nm", 0.0, 100.0),
    ("sample_timeout_s", 0.001, 2.0),
];

impl SafetyLimits {
    /// The limit `key` (one of [`SAFETY_BOUNDS`]' keys).
    fn get_mut(&mut self, key: &str) -> Option<&mut f64> {
        Some(match key {
            "theta1_min_rad" => &mut self.theta1_min_rad,
            "theta1_max_rad" => &mut self.theta1_max_rad,
            "hip_velocity_max_radps" => &mut self.hip_velocity_max_radps,
            "torque_max_nm" => &mut self.torque_max_nm,
            "sample_timeout_s" => &mut self.sample_timeout_s,
            _ => return None,
        })
    }

    /// Sets `key` to `value`, checked against its bounds (the message names
    /// the key as `safety.KEY`).
    pub fn set(&mut self, key: &str, value: f64) -> Result<(), String> {
        let Some(&(_, lo, hi)) = SAFETY_BOUNDS.iter().find(|(k, ..)| *k == key) else {
            return Err(format!("safety.{key}: unknown key"));
        };
        let open = matches!(key, "hip_velocity_max_radps" | "torque_max_nm");
        let ok = value.is_finite() && value >= lo && value <= hi && !(open && value == 0.0);
        if !ok {
            return Err(format!(
                "safety.{key} = {value}: must be a finite number from {lo} to {hi}{}",
                if open { ", greater than zero" } else { "" }
            ));
        }
        if let Some(slot) = self.get_mut(key) {
            *slot = value;
        }
        Ok(())
    }

    /// True when θ1 = `theta1_rad` is inside the limits.
    pub fn theta1_ok(&self, theta1_rad: f64) -> bool {
        (self.theta1_min_rad..=self.theta1_max_rad).contains(&theta1_rad)
    }
}

/// What the plan asks of the drive for the next sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum Setpoint {
    /// Mode 0: disabled, the hip free.
    Disabled,
    /// Mode 1: hip torque, N·m.
    Torque {
        /// N·m.
        torque_nm: f64,
    },
    /// Mode 2: hip angle θ1, rad.
    Position {
        /// rad.
        theta1_rad: f64,
    },
}

/// Why the drive was stopped.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StopReason {
    /// No sample for [`SAMPLE_TIMEOUT_US`], or a gap of [`SAMPLE_GAP_US`].
    SamplesStopped {
        /// What was seen.
        detail: String,
    },
    /// The feedback's fault bit.
    DriveFault,
    /// The feedback's watchdog bit (the drive disabled itself).
    DriveWatchdog,
    /// No feedback while enabled for [`FEEDBACK_TIMEOUT_US`].
    FeedbackLost,
    /// A setpoint or the feedback outside a `[safety]` limit.
    LimitExceeded {
        /// The `[safety]` key.
        key: String,
        /// The value found (SI units).
        value: f64,
        /// The limit.
        limit: f64,
        /// `setpoint` (refused before sending) or `feedback`.
        source: String,
    },
    /// Ctrl-C or SIGTERM.
    Interrupted,
    /// The source failed.
    SourceLost {
        /// Its error.
        detail: String,
    },
    /// The plan or operator ended the motion.
    Finished,
}

impl StopReason {
    /// A short machine-readable name (`samples_stopped`, `limit_exceeded`…).
    pub fn kind(&self) -> &'static str {
        match self {
            StopReason::SamplesStopped { .. } => "samples_stopped",
            StopReason::DriveFault => "drive_fault",
            StopReason::DriveWatchdog => "drive_watchdog",
            StopReason::FeedbackLost => "feedback_lost",
            StopReason::LimitExceeded { .. } => "limit_exceeded",
            StopReason::Interrupted => "interrupted",
            StopReason::SourceLost { .. } => "source_lost",
            StopReason::Finished => "finished",
        }
    }

    /// True for stops that are not a normal end (everything but `Finished`).
    pub fn is_abnormal(&self) -> bool {
        !matches!(self, StopReason::Finished)
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StopReason::SamplesStopped { detail } => write!(f, "samples stopped ({detail})"),
            StopReason::DriveFault => f.write_str("the drive reports a fault"),
            StopReason::DriveWatchdog => f.write_str("the drive's watchdog tripped"),
            StopReason::FeedbackLost => f.write_str("no drive feedback while enabled"),
            StopReason::LimitExceeded {
                key,
                value,
                limit,
                source,
            } => write!(
                f,
                "{source} outside the safety limit: safety.{key} = {limit}, found {value:.4}"
            ),
            StopReason::Interrupted => f.write_str("interrupted (Ctrl-C or SIGTERM)"),
            StopReason::SourceLost { detail } => write!(f, "source lost: {detail}"),
            StopReason::Finished => f.write_str("finished"),
        }
    }
}

/// A latched stop: why, and the board time of the last sample seen then.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stop {
    /// Why.
    pub reason: StopReason,
    /// Board time of the last sample before the stop, µs (`None` before any).
    pub board_time_us: Option<u64>,
}

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.board_time_us {
            Some(t) => write!(f, "{} at board time {:.3} s", self.reason, t as f64 * 1e-6),
            None => write!(f, "{} before the first sample", self.reason),
        }
    }
}

impl std::error::Error for Stop {}

/// The host's drive controller: counter, limits, latched stop (see the
/// [module docs](self)).
#[derive(Debug, Clone)]
pub struct DriveGuard {
    limits: SafetyLimits,
    period_us: f64,
    counter: u8,
    stop: Option<Stop>,
    last_sample_us: Option<u64>,
    /// Board time of the last sample when feedback last came.
    last_feedback_us: Option<u64>,
    /// A motion command was sent and not yet followed by a disable.
    enabled_sent: bool,
    /// Board time of the first enabling command, µs.
    enabled_since_us: Option<u64>,
    commands_sent: u64,
    last_feedback: Option<MotorFeedback>,
    /// The wait for a sample after which the drive stops: the limits'
    /// `sample_timeout_s`, or [`SIMULATED_SILENCE`] on an unpaced simulation.
    silence: std::time::Duration,
}

/// No sample for this long of host time stops the drive on the simulated
/// rig when it is not paced by the wall clock: its samples come as fast as
/// the machine makes them, so a busy machine is not a lost board.
pub const SIMULATED_SILENCE: std::time::Duration = std::time::Duration::from_millis(500);

impl DriveGuard {
    /// A guard for `limits` at the sample rate `rate_hz` (the ICD's
    /// 100–2000 Hz), nothing sent yet.
    pub fn new(limits: &SafetyLimits, rate_hz: f64) -> Result<Self, String> {
        if !(rate_hz.is_finite() && (100.0..=2000.0).contains(&rate_hz)) {
            return Err(format!(
                "drive guard: sample rate {rate_hz} Hz outside the ICD's 100–2000 Hz"
            ));
        }
        Ok(Self {
            limits: *limits,
            period_us: 1e6 / rate_hz,
            counter: 0,
            stop: None,
            last_sample_us: None,
            last_feedback_us: None,
            enabled_sent: false,
            enabled_since_us: None,
            commands_sent: 0,
            last_feedback: None,
            silence: std::time::Duration::from_secs_f64(limits.sample_timeout_s),
        })
    }

    /// The source is the simulation run unpaced: the wait for a sample is
    /// [`SIMULATED_SILENCE`] instead of `sample_timeout_s`.
    pub fn unpaced_simulation(&mut self) {
        self.silence = SIMULATED_SILENCE;
    }

    /// The limits in force.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// The latched stop, if any.
    pub fn stopped(&self) -> Option<&Stop> {
        self.stop.as_ref()
    }

    /// Commands handed out so far (motion and disable).
    pub fn commands_sent(&self) -> u64 {
        self.commands_sent
    }

    /// The last feedback seen.
    pub fn last_feedback(&self) -> Option<&MotorFeedback> {
        self.last_feedback.as_ref()
    }

    /// Latches a stop for `reason` (the first one stays) and returns it.
    pub fn stop(&mut self, reason: StopReason) -> Stop {
        self.stop
            .get_or_insert(Stop {
                reason,
                board_time_us: self.last_sample_us,
            })
            .clone()
    }

    fn check(&mut self, failed: Option<StopReason>) -> Result<(), Stop> {
        match failed {
            Some(r) => Err(self.stop(r)),
            None => self.stop.clone().map_or(Ok(()), Err),
        }
    }

    /// A sample of board time `board_time_us` arrived: the guard's clock.
    /// A gap of [`SAMPLE_GAP_US`] since the last one stops the run, as does
    /// feedback missing for [`FEEDBACK_TIMEOUT_US`] while enabled.
    pub fn on_sample(&mut self, board_time_us: u64) -> Result<(), Stop> {
        let gap = self
            .last_sample_us
            .map(|last| board_time_us.saturating_sub(last));
        self.last_sample_us = Some(board_time_us);
        if let Some(gap) = gap.filter(|&g| g >= SAMPLE_GAP_US) {
            return self.check(Some(StopReason::SamplesStopped {
                detail: format!("{:.1} ms between two samples", gap as f64 * 1e-3),
            }));
        }
        let since = self.last_feedback_us.or(self.enabled_since_us);
        let lost = self.enabled_sent
            && since.is_some_and(|t| board_time_us.saturating_sub(t) >= FEEDBACK_TIMEOUT_US);
        self.check(lost.then_some(StopReason::FeedbackLost))
    }

    /// No sample came within [`sample_timeout`](Self::sample_timeout) (the
    /// caller's wait): the run stops.
    pub fn on_no_sample(&mut self) -> Stop {
        self.stop(StopReason::SamplesStopped {
            detail: format!("none for {} ms", self.silence.as_secs_f64() * 1e3),
        })
    }

    /// The wait for the next sample after which [`DriveGuard::on_no_sample`]
    /// applies: `safety.sample_timeout_s`, or [`SIMULATED_SILENCE`] after
    /// [`unpaced_simulation`](Self::unpaced_simulation).
    pub fn sample_timeout(&self) -> std::time::Duration {
        self.silence
    }

    /// Feedback from the drive: fault and watchdog bits, θ1 and |θ̇1|
    /// against the limits.
    pub fn on_feedback(&mut self, fb: &MotorFeedback) -> Result<(), Stop> {
        self.last_feedback = Some(*fb);
        self.last_feedback_us = self.last_sample_us.or(Some(0));
        let l = self.limits;
        let theta = fb.hip_angle_rad();
        let omega = fb.hip_velocity_radps();
        let limit = |key: &str, value: f64, limit: f64| StopReason::LimitExceeded {
            key: key.to_owned(),
            value,
            limit,
            source: "feedback".to_owned(),
        };
        let failed = if fb.fault() {
            Some(StopReason::DriveFault)
        } else if fb.watchdog_tripped() {
            Some(StopReason::DriveWatchdog)
        } else if theta > l.theta1_max_rad {
            Some(limit("theta1_max_rad", theta, l.theta1_max_rad))
        } else if theta < l.theta1_min_rad {
            Some(limit("theta1_min_rad", theta, l.theta1_min_rad))
        } else if omega.abs() > l.hip_velocity_max_radps {
            Some(limit(
                "hip_velocity_max_radps",
                omega,
                l.hip_velocity_max_radps,
            ))
        } else {
            None
        };
        self.check(failed)
    }

    /// Checks `setpoint` against the limits without sending anything (for a
    /// plan checked before it starts).
    pub fn check_setpoint(limits: &SafetyLimits, setpoint: &Setpoint) -> Result<(), StopReason> {
        let limit = |key: &str, value: f64, limit: f64| StopReason::LimitExceeded {
            key: key.to_owned(),
            value,
            limit,
            source: "setpoint".to_owned(),
        };
        match *setpoint {
            Setpoint::Disabled => Ok(()),
            Setpoint::Position { theta1_rad: t } if !t.is_finite() || t > limits.theta1_max_rad => {
                Err(limit("theta1_max_rad", t, limits.theta1_max_rad))
            }
            Setpoint::Position { theta1_rad: t } if t < limits.theta1_min_rad => {
                Err(limit("theta1_min_rad", t, limits.theta1_min_rad))
            }
            Setpoint::Position { .. } => Ok(()),
            Setpoint::Torque { torque_nm: q }
                if !q.is_finite() || q.abs() > limits.torque_max_nm =>
            {
                Err(limit("torque_max_nm", q, limits.torque_max_nm))
            }
            Setpoint::Torque { .. } => Ok(()),
        }
    }

    /// The MOTOR_CMD for this sample: `setpoint` with the next watchdog
    /// counter, unless the guard has stopped or `setpoint` is outside the
    /// limits (then the latched [`Stop`]; send [`DriveGuard::disable_command`]).
    pub fn command(&mut self, setpoint: Setpoint) -> Result<MotorCommand, Stop> {
        self.check(None)?;
        if let Err(reason) = Self::check_setpoint(&self.limits, &setpoint) {
            return Err(self.stop(reason));
        }
        let (mode, value) = match setpoint {
            Setpoint::Disabled => (MotorMode::Disabled, 0.0),
            Setpoint::Torque { torque_nm } => (MotorMode::Torque, torque_nm * 1e3),
            Setpoint::Position { theta1_rad } => (MotorMode::Position, theta1_rad * 1e6),
        };
        if mode == MotorMode::Disabled {
            return Ok(self.disable_command());
        }
        if !self.enabled_sent {
            self.enabled_since_us = self.last_sample_us.or(Some(0));
            self.last_feedback_us = None;
        }
        self.enabled_sent = true;
        Ok(self.next(mode, value.round() as i32))
    }

    /// A mode-0 (disable) command with the next counter: the only command
    /// that goes out after a stop.
    pub fn disable_command(&mut self) -> MotorCommand {
        self.enabled_sent = false;
        self.enabled_since_us = None;
        self.next(MotorMode::Disabled, 0)
    }

    fn next(&mut self, mode: MotorMode, setpoint: i32) -> MotorCommand {
        let c = MotorCommand {
            mode,
            counter: self.counter,
            setpoint,
        };
        self.counter = self.counter.wrapping_add(1);
        self.commands_sent += 1;
        c
    }

    /// The sample period, µs.
    pub fn period_us(&self) -> f64 {
        self.period_us
    }
}

/// What `rig drive` asks of the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Mode 0 commands only (the watchdog counter still steps).
    Disabled,
    /// Torque mode, N·m.
    Torque {
        /// N·m.
        torque_nm: f64,
    },
    /// Position mode: to θ1 along a minimum-jerk ramp of `ramp_s`, then held.
    Hold {
        /// rad.
        theta1_rad: f64,
        /// s (0: a step).
        ramp_s: f64,
    },
    /// Position mode: θ1 = A·sin(2πft).
    Sine {
        /// rad.
        amplitude_rad: f64,
        /// Hz.
        frequency_hz: f64,
    },
}

impl Motion {
    /// The setpoint `t_s` after the start.
    pub fn setpoint(&self, t_s: f64) -> Setpoint {
        match *self {
            Motion::Disabled => Setpoint::Disabled,
            Motion::Torque { torque_nm } => Setpoint::Torque { torque_nm },
            Motion::Hold { theta1_rad, ramp_s } => {
                let s = if ramp_s > 0.0 {
                    sim::scenario::min_jerk(t_s / ramp_s).0
                } else {
                    1.0
                };
                Setpoint::Position {
                    theta1_rad: theta1_rad * s,
                }
            }
            Motion::Sine {
                amplitude_rad,
                frequency_hz,
            } => Setpoint::Position {
                theta1_rad: amplitude_rad * (std::f64::consts::TAU * frequency_hz * t_s).sin(),
            },
        }
    }

    /// The most extreme setpoints of the motion (to check before it starts).
    pub fn extremes(&self) -> [Setpoint; 2] {
        match *self {
            Motion::Hold { theta1_rad, .. } => [
                Setpoint::Position { theta1_rad },
                Setpoint::Position { theta1_rad: 0.0 },
            ],
            Motion::Sine { amplitude_rad, .. } => [
                Setpoint::Position {
                    theta1_rad: amplitude_rad,
                },
                Setpoint::Position {
                    theta1_rad: -amplitude_rad,
                },
            ],
            other => [other.setpoint(0.0), other.setpoint(0.0)],
        }
    }
}

/// `rig drive` waits this long for the first sample.
pub const FIRST_SAMPLE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);

/// Before moving, `rig drive` sends disable commands for this long of board
/// time, µs: on a CAN link the decoder holds the samples until the board's
/// first TIME frame (up to a second; ICD-NOTES 14) and then hands them out in
/// a burst; motion starts once the samples are live.
pub const SETTLE_US: u64 = 1_100_000;

/// `rig drive`: commands the drive for `--duration` s of board time within
/// the rig file's limits, one MOTOR_CMD per sample (mode 0 for the first
/// [`SETTLE_US`]), then disables it. Exit
/// 0 when the motion ran to its end; an error (exit 1) naming the stop
/// otherwise (drive fault, watchdog, limit, samples stopped, Ctrl-C).
pub fn drive_cmd(
    args: &crate::cli::DriveArgs,
    stop_flag: &crate::signal::StopFlag,
) -> anyhow::Result<crate::verdict::Outcome> {
    use anyhow::{anyhow, bail};
    use drivers::SourceEvent;

    let (motion, duration_s) = args.motion()?;
    let spec = args.source_spec()?;
    let rig = crate::config::RigConfig::load_or_nominal(args.rig.as_deref())?;
    for sp in motion.extremes() {
        if let Err(reason) = DriveGuard::check_setpoint(&rig.safety, &sp) {
            return Err(crate::error::UsageError::new(format!(
                "refused before anything moved: {reason} (rig file {})",
                rig.origin
            ))
            .into());
        }
    }
    if let Motion::Sine {
        amplitude_rad,
        frequency_hz,
    } = motion
    {
        let v = amplitude_rad.abs() * std::f64::consts::TAU * frequency_hz;
        if v > rig.safety.hip_velocity_max_radps {
            return Err(crate::error::UsageError::new(format!(
                "refused before anything moved: the sine's peak velocity {v:.3} rad/s exceeds safety.hip_velocity_max_radps = {} (rig file {})",
                rig.safety.hip_velocity_max_radps, rig.origin
            ))
            .into());
        }
    }
    let mock = matches!(spec, crate::spec::SourceSpec::Mock(_));
    let mut opened = crate::sources::open(&spec, &rig)?;
    let src = &mut opened.source;
    src.start().map_err(|e| anyhow!("--source {spec}: {e}"))?;
    let rate_hz = src.info().sample_rate_hz.unwrap_or(sim::DEFAULT_FS_HZ);
    let mut guard = DriveGuard::new(&rig.safety, rate_hz).map_err(|e| anyhow!(e))?;
    // In process the simulation never goes quiet; a wall-clock timeout there
    // would only say the machine is busy.
    if mock {
        guard.unpaced_simulation();
    }
    let timeout = guard.sample_timeout();
    let duration_us = (duration_s * 1e6).round() as u64;
    let mut start_us = None;
    let mut first_counter = None;
    let mut send = |src: &mut Box<dyn drivers::Source>, cmd: &MotorCommand| -> anyhow::Result<()> {
        first_counter.get_or_insert(cmd.counter);
        src.control()
            .ok_or_else(|| anyhow!("--source {spec}: this source cannot command the drive"))?
            .send_motor(cmd)
            .map_err(|e| anyhow!("--source {spec}: MOTOR_CMD: {e}"))
    };
    let mut finished = false;
    let waited = std::time::Instant::now();
    while guard.stopped().is_none() {
        if stop_flag.is_set() {
            guard.stop(StopReason::Interrupted);
            break;
        }
        let event = match src.next_event(timeout) {
            Ok(e) => e,
            Err(e) => {
                guard.stop(StopReason::SourceLost {
                    detail: e.to_string(),
                });
                break;
            }
        };
        match event {
            Some(SourceEvent::Sample(s)) => {
                let t_us = s.raw.board_time_us;
                let t0 = *start_us.get_or_insert(t_us) + SETTLE_US;
                if t_us >= t0 + duration_us {
                    guard.stop(StopReason::Finished);
                    finished = true;
                    break;
                }
                let setpoint = match t_us.checked_sub(t0) {
                    Some(elapsed) => motion.setpoint(elapsed as f64 * 1e-6),
                    None => Setpoint::Disabled,
                };
                let cmd = match guard.on_sample(t_us).and_then(|()| guard.command(setpoint)) {
                    Ok(c) => c,
                    Err(_) => break,
                };
                send(src, &cmd)?;
            }
            Some(SourceEvent::MotorFeedback { feedback, .. }) => {
                let _ = guard.on_feedback(&feedback);
            }
            Some(SourceEvent::EndOfStream) => {
                guard.stop(StopReason::SourceLost {
                    detail: "end of stream".into(),
                });
            }
            Some(_) => {}
            // Before the first sample nothing has been enabled: wait (a CAN
            // decoder holds samples until the board's first TIME frame).
            None if start_us.is_none() => {
                if waited.elapsed() > FIRST_SAMPLE_TIMEOUT {
                    guard.stop(StopReason::SamplesStopped {
                        detail: format!(
                            "no sample from {spec} in {} s",
                            FIRST_SAMPLE_TIMEOUT.as_secs()
                        ),
                    });
                }
            }
            None => {
                guard.on_no_sample();
            }
        }
    }
    // Disable: at once, and (if the link still works) once more with the
    // next sample so a lost frame does not leave it to the watchdog.
    let disable = guard.disable_command();
    let sent = send(src, &disable);
    let _ = sent.as_ref().map(|()| -> anyhow::Result<()> {
        if let Ok(Some(_)) = src.next_event(timeout) {
            send(src, &guard.disable_command())?;
        }
        Ok(())
    });
    let _ = src.stop();
    let stop = guard.stopped().cloned();
    let last = guard
        .last_feedback()
        .map(|f| {
            format!(
                "; last feedback θ1 {:.2}°, θ̇1 {:.3} rad/s, state {:#05b}",
                f.hip_angle_rad().to_degrees(),
                f.hip_velocity_radps(),
                f.state
            )
        })
        .unwrap_or_else(|| "; no feedback from the drive".into());
    crate::diag!(
        "drive: {} commands sent (counter from {}){last}; {}",
        guard.commands_sent(),
        first_counter.map_or("-".into(), |c| c.to_string()),
        stop.as_ref().map_or("stopped".into(), |s| s.to_string())
    );
    match (finished, stop) {
        (true, _) => Ok(crate::verdict::Outcome::Ok),
        (false, Some(s)) => bail!("drive stopped: {s}"),
        (false, None) => bail!("drive stopped"),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn fb(theta1_rad: f64, state: u8) -> MotorFeedback {
        MotorFeedback {
            hip_angle_urad: (theta1_rad * 1e6) as i32,
            hip_velocity_mradps: 0,
            state,
            counter: None,
        }
    }

    #[test]
    fn counter_increments_and_wraps() {
        let mut g = DriveGuard::new(&SafetyLimits::default(), 500.0).unwrap();
        let mut last = None;
        for k in 0..600u64 {
            g.on_sample(k * 2000).unwrap();
            let c = g.command(Setpoint::Position { theta1_rad: 0.1 }).unwrap();
            if let Some(p) = last {
                assert_eq!(c.counter, u8::wrapping_add(p, 1));
            }
            assert_eq!((c.mode, c.setpoint), (MotorMode::Position, 100_000));
            last = Some(c.counter);
            g.on_feedback(&fb(0.1, 1)).unwrap();
        }
        assert_eq!(g.commands_sent(), 600);
    }

    #[test]
    fn setpoints_outside_the_limits_are_refused_and_latch() {
        let mut g = DriveGuard::new(&SafetyLimits::default(), 500.0).unwrap();
        g.on_sample(0).unwrap();
        let e = g
            .command(Setpoint::Position { theta1_rad: 1.2 })
            .unwrap_err();
        assert_eq!(e.reason.kind(), "limit_exceeded");
        assert!(e.to_string().contains("safety.theta1_max_rad"), "{e}");
        // Latched: even a harmless setpoint is refused now.
        assert!(g.command(Setpoint::Position { theta1_rad: 0.0 }).is_err());
        assert_eq!(g.disable_command().mode, MotorMode::Disabled);
        let mut g = DriveGuard::new(&SafetyLimits::default(), 500.0).unwrap();
        let e = g
            .command(Setpoint::Torque { torque_nm: -10.5 })
            .unwrap_err();
        assert!(e.to_string().contains("torque_max_nm"), "{e}");
        assert!(g
            .command(Setpoint::Torque {
                torque_nm: f64::NAN
            })
            .is_err());
    }

    #[test]
    fn feedback_bits_limits_and_sample_gaps_stop() {
        let l = SafetyLimits::default();
        let cases: [(MotorFeedback, &str); 4] = [
            (fb(0.0, 0b011), "drive_fault"),
            (fb(0.0, 0b100), "drive_watchdog"),
            (fb(1.1, 1), "limit_exceeded"),
            (
                MotorFeedback {
                    hip_velocity_mradps: -13_000,
                    ..fb(0.0, 1)
                },
                "limit_exceeded",
            ),
        ];
        for (f, kind) in cases {
            let mut g = DriveGuard::new(&l, 500.0).unwrap();
            g.on_sample(1000).unwrap();
            assert_eq!(g.on_feedback(&f).unwrap_err().reason.kind(), kind);
            assert_eq!(g.stopped().unwrap().board_time_us, Some(1000));
        }
        let mut g = DriveGuard::new(&l, 500.0).unwrap();
        g.on_sample(0).unwrap();
        g.on_sample(2000).unwrap();
        let e = g.on_sample(2000 + SAMPLE_GAP_US).unwrap_err();
        assert_eq!(e.reason.kind(), "samples_stopped");
        assert_eq!(e.board_time_us, Some(2000 + SAMPLE_GAP_US));
        // No feedback while enabled.
        let mut g = DriveGuard::new(&l, 500.0).unwrap();
        for k in 0..30u64 {
            g.on_sample(k * 2000)
                .map_err(|e| (k, e))
                .unwrap_or_else(|(k, e)| {
                    assert!(k * 2000 >= FEEDBACK_TIMEOUT_US, "{e} at {k}");
                });
            let _ = g.command(Setpoint::Torque { torque_nm: 0.0 });
        }
        assert_eq!(g.stopped().unwrap().reason, StopReason::FeedbackLost);
    }

    #[test]
    fn limits_are_bounds_checked_by_key() {
        let mut l = SafetyLimits::default();
        assert!(l.set("theta1_max_rad", 0.5).is_ok());
        let e = l.set("theta1_max_rad", 4.0).unwrap_err();
        assert!(e.contains("safety.theta1_max_rad"), "{e}");
        assert!(l
            .set("torque_max_nm", 0.0)
            .unwrap_err()
            .contains("torque_max_nm"));
        assert!(l.set("theta1_min_rad", 0.1).is_err());
        assert!(l.set("hip_velocity_max_radps", f64::NAN).is_err());
        assert!(l.set("nope", 1.0).unwrap_err().contains("safety.nope"));
        assert_eq!(l.theta1_max_rad, 0.5);
        assert_eq!(l.sample_timeout_s, 0.040);
        assert!(l.set("sample_timeout_s", 0.0).is_err());
        assert!(l.set("sample_timeout_s", 2.5).is_err());
        l.set("sample_timeout_s", 0.25).unwrap();
        let mut g = DriveGuard::new(&l, 500.0).unwrap();
        assert_eq!(g.sample_timeout(), std::time::Duration::from_millis(250));
        assert!(g.on_no_sample().to_string().contains("none for 250 ms"));
        assert_eq!(g.sample_timeout(), std::time::Duration::from_millis(250));
        let mut g = DriveGuard::new(&l, 500.0).unwrap();
        g.unpaced_simulation();
        assert_eq!(g.sample_timeout(), SIMULATED_SILENCE);
        assert!(g.on_no_sample().to_string().contains("none for 500 ms"));
    }
}
