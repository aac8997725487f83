//! The simulated hip drive (ICD section 6): what moves the rig in the
//! `driven` scenario, commanded by the host's MOTOR_CMD and answering with
//! MOTOR_FB at the sample rate.
//!
//! # Model
//!
//! * **Modes** (MOTOR_CMD `mode`): 0 disabled (no torque: the hip is free),
//!   1 torque (the setpoint, mN·m, clamped to ±`torque_limit_nm`, is the hip
//!   torque), 2 position (a PD servo on θ1, sized like the `forced`
//!   scenario's [`HipServo`]: `Kp = J ω²`, `Kd = 2 ζ J ω` on the hip inertia
//!   `J` with `ω = 2π·bandwidth_hz`, torque clamped to ±`torque_limit_nm`).
//!   In position mode the drive interpolates its setpoints as many drives do:
//!   from the last two position setpoints it takes the setpoint rate `v` and
//!   tracks `θr(t) = sp + v·(t − t_cmd)` with velocity feed-forward `v`, for
//!   at most one command interval past the command (then it holds). A step in
//!   the setpoint therefore moves the reference for one interval too.
//! * **Timing**: commands the host sent since the last sample take effect at
//!   the next sample instant of board time, in the order received (the
//!   board's firmware forwards them between samples).
//! * **Watchdog**: a command counts only if its counter differs from the last
//!   one accepted (a repeated counter, e.g. a duplicated CAN frame, is
//!   ignored and counted). While enabled, once a sample instant is at least
//!   [`WATCHDOG_US`] (50 ms) of board time after the last accepted command,
//!   the drive disables itself and sets the watchdog bit. The bit latches:
//!   enabling commands are refused until a mode-0 (disable) command clears
//!   it.
//! * **Fault**: from board time `fault_at_s` (board file `[drive]`) the fault
//!   bit is set and the drive disabled, for good (a drive fault needs a
//!   power cycle).
//! * **Samples stop**: from board time `samples_stop_at_s` (board file
//!   `[drive]`, fault injection) the board's sample stream stops on the link
//!   (no SAMPLE, STATUS or TIME) while the drive keeps sending MOTOR_FB at
//!   the sample rate, so a host's reaction — and the watchdog's — shows in
//!   the feedback.
//! * **Feedback** (MOTOR_FB, one per sample, with the sample): θ1 in µrad and
//!   θ̇1 in mrad/s at the sample instant (rounded, saturated to the fields),
//!   the state bits (enabled, fault, watchdog), and on CAN a counter that
//!   steps by one per feedback message. MOTOR_FB carries no torque field in
//!   ICD 1.0; the torque is in [`Drive::torque_nm`] and the simulation's
//!   truth (`Simulation::last_hip_torque_nm`).
//!
//! Deterministic: the same commands at the same sample instants give the same
//! motion, bit for bit.

use acc8r_proto::{MotorCommand, MotorFeedback, MotorMode};
use estimator::PendulumState;
use serde::{Deserialize, Serialize};

use crate::board::Rule;
use crate::dynamics::Dynamics;
use crate::scenario::HipServo;

/// The drive's command watchdog, µs of board time (ICD section 6: 50 ms).
pub const WATCHDOG_US: u64 = 50_000;

/// The drive's settings (board file section `[drive]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriveModel {
    /// Position-loop bandwidth, Hz (default 20; at most 200).
    pub bandwidth_hz: f64,
    /// Position-loop damping ratio (default 1, critical; at most 10).
    pub damping_ratio: f64,
    /// Torque limit of the motor, N·m (default 20).
    pub torque_limit_nm: f64,
    /// Board time at which the drive reports a fault and disables, s (none by
    /// default).
    pub fault_at_s: Option<f64>,
    /// Fault injection for the host's guard: from this board time, s, the
    /// board sends no more samples (nor STATUS or TIME) while the drive, its
    /// own node on the link, goes on answering with MOTOR_FB at the sample
    /// rate (none by default; on the simulated links, not `--mock-link none`).
    pub samples_stop_at_s: Option<f64>,
}

impl Default for DriveModel {
    fn default() -> Self {
        Self {
            bandwidth_hz: 20.0,
            damping_ratio: 1.0,
            torque_limit_nm: 20.0,
            fault_at_s: None,
            samples_stop_at_s: None,
        }
    }
}

/// Highest position-loop bandwidth accepted, Hz.
pub const MAX_DRIVE_BANDWIDTH_HZ: f64 = 200.0;

impl DriveModel {
    /// Every check: `(key, value, reason)` of the first value out of range.
    pub(crate) fn check(&self) -> Result<(), (&'static str, f64, &'static str)> {
        let rules = [
            ("drive.bandwidth_hz", self.bandwidth_hz, Rule::Positive),
            ("drive.damping_ratio", self.damping_ratio, Rule::Positive),
            (
                "drive.torque_limit_nm",
                self.torque_limit_nm,
                Rule::Positive,
            ),
        ];
        for (key, value, rule) in rules {
            rule.check(value).map_err(|reason| (key, value, reason))?;
        }
        if self.bandwidth_hz > MAX_DRIVE_BANDWIDTH_HZ {
            return Err((
                "drive.bandwidth_hz",
                self.bandwidth_hz,
                "must be at most 200 Hz",
            ));
        }
        if self.damping_ratio > 10.0 {
            return Err((
                "drive.damping_ratio",
                self.damping_ratio,
                "must be at most 10",
            ));
        }
        for (key, t) in [
            ("drive.fault_at_s", self.fault_at_s),
            ("drive.samples_stop_at_s", self.samples_stop_at_s),
        ] {
            if let Some(t) = t {
                Rule::NonNegative
                    .check(t)
                    .map_err(|reason| (key, t, reason))?;
            }
        }
        Ok(())
    }

    /// The position servo for these settings on `dynamics`.
    pub fn servo(&self, dynamics: &Dynamics) -> HipServo {
        HipServo::sized(
            dynamics,
            self.bandwidth_hz,
            self.damping_ratio,
            self.torque_limit_nm,
        )
    }
}

/// What the drive counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveStats {
    /// Commands received (before the counter check).
    pub commands: u64,
    /// Commands ignored because their counter repeated the last one.
    pub repeated_counter: u64,
    /// Enabling commands refused (watchdog latched, or fault).
    pub refused: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Feedback messages produced.
    pub feedback: u64,
    /// Board time of the last watchdog trip, µs (the sample instant at which
    /// the drive disabled itself).
    pub watchdog_tripped_at_us: Option<u64>,
    /// Board time at which the last command before that trip took effect,
    /// µs: the trip is [`WATCHDOG_US`] after it at the first sample instant.
    pub watchdog_last_command_us: Option<u64>,
}

/// The position reference: setpoint, its rate, when it took effect and for
/// how long it may be extrapolated.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reference {
    theta_rad: f64,
    rate_radps: f64,
    /// True time the setpoint took effect, s.
    at_s: f64,
    /// Extrapolate at most this far past `at_s`, s.
    horizon_s: f64,
}

/// The drive's state, sample by sample (see the [module docs](self)).
#[derive(Debug, Clone)]
pub struct Drive {
    model: DriveModel,
    servo: HipServo,
    pending: Vec<MotorCommand>,
    mode: MotorMode,
    setpoint: i32,
    reference: Option<Reference>,
    /// Last accepted position setpoint: (θ, true time), for the rate.
    last_position: Option<(f64, f64)>,
    last_counter: Option<u8>,
    /// Board time of the last accepted command, µs.
    last_command_us: u64,
    /// The watchdog bit (latched until a disable command).
    watchdog: bool,
    fault: bool,
    feedback_counter: u8,
    stats: DriveStats,
}

impl Drive {
    /// A disabled drive with `model`'s settings on `dynamics`.
    pub fn new(model: DriveModel, dynamics: &Dynamics) -> Self {
        Self {
            servo: model.servo(dynamics),
            model,
            pending: Vec::new(),
            mode: MotorMode::Disabled,
            setpoint: 0,
            reference: None,
            last_position: None,
            last_counter: None,
            last_command_us: 0,
            watchdog: false,
            fault: false,
            feedback_counter: 0,
            stats: DriveStats::default(),
        }
    }

    /// The settings.
    pub fn model(&self) -> &DriveModel {
        &self.model
    }

    /// The position servo.
    pub fn servo(&self) -> &HipServo {
        &self.servo
    }

    /// A command from the host; it takes effect at the next sample instant.
    pub fn receive(&mut self, command: MotorCommand) {
        self.pending.push(command);
    }

    /// The mode in force (disabled after a fault or a watchdog trip).
    pub fn mode(&self) -> MotorMode {
        self.mode
    }

    /// True while enabled (torque or position mode).
    pub fn enabled(&self) -> bool {
        self.mode != MotorMode::Disabled
    }

    /// What it counted.
    pub fn stats(&self) -> &DriveStats {
        &self.stats
    }

    /// The ICD state bits now.
    pub fn state_bits(&self) -> u8 {
        use acc8r_proto::icd::state_bits::{ENABLED, FAULT, WATCHDOG_TRIPPED};
        let mut s = 0;
        if self.enabled() {
            s |= ENABLED;
        }
        if self.fault {
            s |= FAULT;
        }
        if self.watchdog {
            s |= WATCHDOG_TRIPPED;
        }
        s
    }

    /// The sample instant at board time `board_us` (true time `true_s`):
    /// the fault, the commands received since the last instant, then the
    /// watchdog.
    pub fn tick(&mut self, board_us: u64, true_s: f64) {
        if !self.fault
            && self
                .model
                .fault_at_s
                .is_some_and(|t| board_us as f64 * 1e-6 >= t)
        {
            self.fault = true;
            self.disable();
        }
        let pending = std::mem::take(&mut self.pending);
        for c in &pending {
            self.apply(c, board_us, true_s);
        }
        self.pending = pending;
        self.pending.clear();
        if self.enabled() && board_us.saturating_sub(self.last_command_us) >= WATCHDOG_US {
            self.watchdog = true;
            self.stats.watchdog_trips += 1;
            self.stats.watchdog_tripped_at_us = Some(board_us);
            self.stats.watchdog_last_command_us = Some(self.last_command_us);
            self.disable();
        }
    }

    fn disable(&mut self) {
        self.mode = MotorMode::Disabled;
        self.reference = None;
        self.last_position = None;
    }

    fn apply(&mut self, c: &MotorCommand, board_us: u64, true_s: f64) {
        self.stats.commands += 1;
        if self.last_counter == Some(c.counter) {
            self.stats.repeated_counter += 1;
            return;
        }
        self.last_counter = Some(c.counter);
        let interval_s = (board_us.saturating_sub(self.last_command_us)) as f64 * 1e-6;
        self.last_command_us = board_us;
        if c.mode == MotorMode::Disabled {
            self.watchdog = false;
            self.disable();
            return;
        }
        if self.fault || self.watchdog {
            self.stats.refused += 1;
            return;
        }
        if c.mode != MotorMode::Position {
            self.last_position = None;
            self.reference = None;
        }
        self.mode = c.mode;
        self.setpoint = c.setpoint;
        if c.mode == MotorMode::Position {
            let theta = f64::from(c.setpoint) * 1e-6;
            let rate = match self.last_position {
                Some((prev, at)) if true_s > at && interval_s > 0.0 => {
                    (theta - prev) / (true_s - at)
                }
                _ => 0.0,
            };
            let horizon_s = if rate != 0.0 { interval_s } else { 0.0 };
            self.reference = Some(Reference {
                theta_rad: theta,
                rate_radps: rate,
                at_s: true_s,
                horizon_s,
            });
            self.last_position = Some((theta, true_s));
        }
    }

    /// Hip torque at true time `t_s` and joint state `s`, N·m.
    pub fn torque_nm(&self, t_s: f64, s: &PendulumState) -> f64 {
        match self.mode {
            MotorMode::Disabled => 0.0,
            MotorMode::Torque => (f64::from(self.setpoint) * 1e-3)
                .clamp(-self.model.torque_limit_nm, self.model.torque_limit_nm),
            MotorMode::Position => match &self.reference {
                Some(r) => {
                    let dt = (t_s - r.at_s).clamp(0.0, r.horizon_s);
                    let rate = if t_s - r.at_s <= r.horizon_s {
                        r.rate_radps
                    } else {
                        0.0
                    };
                    self.servo
                        .torque_nm((r.theta_rad + r.rate_radps * dt, rate), s)
                }
                None => 0.0,
            },
        }
    }

    /// MOTOR_FB for the state `s` at the sample instant just ticked (steps
    /// the feedback counter).
    pub fn feedback(&mut self, s: &PendulumState) -> MotorFeedback {
        let angle = (s.theta1_rad * 1e6).round();
        let velocity = (s.omega1_radps * 1e3).round();
        let fb = MotorFeedback {
            hip_angle_urad: angle.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
            hip_velocity_mradps: velocity.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16,
            state: self.state_bits(),
            counter: Some(self.feedback_counter),
        };
        self.feedback_counter = self.feedback_counter.wrapping_add(1);
        self.stats.feedback += 1;
        fb
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::DynamicsSpec;
    use estimator::Geometry;

    fn drive(model: DriveModel) -> Drive {
        let d = DynamicsSpec::default()
            .resolve(&Geometry::nominal())
            .unwrap();
        Drive::new(model, &d)
    }

    fn cmd(mode: MotorMode, counter: u8, setpoint: i32) -> MotorCommand {
        MotorCommand {
            mode,
            counter,
            setpoint,
        }
    }

    #[test]
    fn watchdog_trips_50_ms_after_the_last_new_counter_and_latches() {
        let mut d = drive(DriveModel::default());
        d.receive(cmd(MotorMode::Torque, 1, 100));
        d.tick(0, 0.0);
        assert!(d.enabled());
        // The same counter again does not feed the watchdog.
        for k in 1..25u64 {
            d.receive(cmd(MotorMode::Torque, 1, 100));
            d.tick(k * 2000, k as f64 * 0.002);
            assert!(d.enabled(), "still within 50 ms at {} µs", k * 2000);
        }
        d.tick(50_000, 0.05);
        assert!(!d.enabled());
        assert_eq!(
            d.state_bits(),
            acc8r_proto::icd::state_bits::WATCHDOG_TRIPPED
        );
        assert_eq!(d.stats().repeated_counter, 24);
        assert_eq!(d.stats().watchdog_tripped_at_us, Some(50_000));
        assert_eq!(d.stats().watchdog_last_command_us, Some(0));
        // Latched: enabling is refused until a disable command.
        d.receive(cmd(MotorMode::Torque, 2, 100));
        d.tick(52_000, 0.052);
        assert!(!d.enabled());
        d.receive(cmd(MotorMode::Disabled, 3, 0));
        d.receive(cmd(MotorMode::Torque, 4, 100));
        d.tick(54_000, 0.054);
        assert!(d.enabled() && d.state_bits() == 1);
    }

    #[test]
    fn fault_disables_for_good() {
        let mut d = drive(DriveModel {
            fault_at_s: Some(0.01),
            ..Default::default()
        });
        d.receive(cmd(MotorMode::Position, 0, 0));
        d.tick(8000, 0.008);
        assert!(d.enabled());
        d.receive(cmd(MotorMode::Position, 1, 0));
        d.tick(10_000, 0.010);
        assert_eq!(d.state_bits(), acc8r_proto::icd::state_bits::FAULT);
        d.receive(cmd(MotorMode::Disabled, 2, 0));
        d.receive(cmd(MotorMode::Position, 3, 0));
        d.tick(12_000, 0.012);
        assert!(!d.enabled() && d.stats().refused == 2);
    }

    #[test]
    fn torque_mode_clamps_and_position_mode_extrapolates_one_interval() {
        let mut d = drive(DriveModel::default());
        let s = PendulumState::default();
        d.receive(cmd(MotorMode::Torque, 0, -50_000));
        d.tick(0, 0.0);
        assert_eq!(d.torque_nm(0.001, &s), -20.0);
        d.receive(cmd(MotorMode::Torque, 1, 1500));
        d.tick(2000, 0.002);
        assert_eq!(d.torque_nm(0.003, &s), 1.5);
        // Position: 0 then 1000 µrad 2 ms apart: rate 0.5 rad/s.
        d.receive(cmd(MotorMode::Position, 2, 0));
        d.tick(4000, 0.004);
        d.receive(cmd(MotorMode::Position, 3, 1000));
        d.tick(6000, 0.006);
        let servo = *d.servo();
        let want = servo.torque_nm((0.001 + 0.5 * 0.001, 0.5), &s);
        assert!((d.torque_nm(0.007, &s) - want).abs() < 1e-12);
        // Past one interval the reference holds.
        let held = servo.torque_nm((0.002, 0.0), &s);
        assert!((d.torque_nm(0.0100, &s) - held).abs() < 1e-12);
    }
}
