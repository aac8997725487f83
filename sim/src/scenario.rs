//! What the simulated rig does: the scenarios and their phases.
//!
//! * `free-swing` ([`FreeSwingParams`]): hanging at rest; then the rig is
//!   brought kinematically — both bars on a minimum-jerk (quintic) path with
//!   exact θ, θ̇ and θ̈, so the specific forces stay consistent — to a pose
//!   `(θ1, ψ)`; held there; then released, and the dynamics take over from the
//!   held state with zero rates. Phases `rest`, `move`, `hold`, `free-swing`.
//! * `forced` ([`ForcedParams`]): at rest, then the hip is driven along a sine
//!   whose amplitude ramps in smoothly (quintic envelope) over the first
//!   period; the knee is free, so the lower bar swings under the dynamics.
//!   Phases `rest`, `forced`. The drive ([`HipDrive`]) is either
//!   - `servo` (the default): a hip position servo (PD on θ1 with a torque
//!     limit, [`HipServo`]) tracks the sine in θ1. It acts for the whole run
//!     (with a zero reference during `rest`, where the rig hangs in
//!     equilibrium and stays there); or
//!   - `torque`: a pure torque source, `τ(t) = torque_amplitude_nm · env(t) ·
//!     sin(2π f (t − rest_s))` with the same envelope, zero during `rest`.
//!     Nothing holds θ1: the rig answers the torque with its own dynamics.
//! * `static-poses` ([`StaticPosesParams`]): a calibration run. The hip drive
//!   and a knee fixture hold the rig in a sequence of poses `(θ1, ψ)`
//!   ([`CALIBRATION_POSES`]), `hold_s` each, with minimum-jerk moves of
//!   `move_s` between them (exact θ, θ̇, θ̈ throughout: the whole run is
//!   prescribed). Both bars take at least six clearly different absolute
//!   angles. Phases `rest` (the first pose), then `move` and `hold` in turn.
//! * `rest`: the rig hanging still for the whole run (any duration), one
//!   phase `rest`: what `rig characterise` measures a board on. The
//!   channels then read only gravity, the board's errors and its noise.
//! * `driven`: hanging at rest, and from then on moved by the host through
//!   the simulated hip drive ([`crate::drive`]): MOTOR_CMD in (position or
//!   torque mode), MOTOR_FB out. Without commands the drive stays disabled
//!   and the rig hangs. No phases: the host (the plan runner) names them.
//!
//! Times are seconds of simulated board time from the first sample; angles are
//! radians, ICD conventions.

use std::f64::consts::TAU;
use std::str::FromStr;

use estimator::PendulumState;
use serde::{Deserialize, Serialize};

use super::board::Rule;
use super::dynamics::Dynamics;
use estimator::Phase;

/// The valid scenario names, as given after `mock:`.
pub const SCENARIO_NAMES: [&str; 5] = ["free-swing", "forced", "static-poses", "rest", "driven"];

/// Why a scenario was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// Not one of [`SCENARIO_NAMES`].
    #[error("unknown mock scenario `{name}`: valid scenarios are {}", SCENARIO_NAMES.join(", "))]
    Unknown {
        /// The name given.
        name: String,
    },
    /// A parameter is out of range.
    #[error("scenario parameter {key} = {value}: {reason}")]
    Invalid {
        /// Parameter key, e.g. `forced.frequency_hz`.
        key: &'static str,
        /// The value found.
        value: f64,
        /// What it must be.
        reason: &'static str,
    },
}

/// Parameters of the `free-swing` scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FreeSwingParams {
    /// Hanging at rest before the move, s (default 2).
    pub rest_s: f64,
    /// Duration of the minimum-jerk move to the release pose, s (default 1).
    pub move_s: f64,
    /// Time held at the release pose, s (default 1).
    pub hold_s: f64,
    /// Upper bar angle θ1 at release, rad (default 30°).
    pub theta1_rad: f64,
    /// Knee angle ψ = θ2 − θ1 at release, rad (default 20°).
    pub psi_rad: f64,
}

impl Default for FreeSwingParams {
    fn default() -> Self {
        Self {
            rest_s: 2.0,
            move_s: 1.0,
            hold_s: 1.0,
            theta1_rad: 30f64.to_radians(),
            psi_rad: 20f64.to_radians(),
        }
    }
}

impl FreeSwingParams {
    /// Time of release, s.
    pub fn release_s(&self) -> f64 {
        self.rest_s + self.move_s + self.hold_s
    }

    fn validate(&self) -> Result<(), ScenarioError> {
        check("free-swing.rest_s", self.rest_s, Rule::NonNegative)?;
        check("free-swing.move_s", self.move_s, Rule::Positive)?;
        check("free-swing.hold_s", self.hold_s, Rule::NonNegative)?;
        check("free-swing.theta1_rad", self.theta1_rad, Rule::Finite)?;
        check("free-swing.psi_rad", self.psi_rad, Rule::Finite)?;
        Ok(())
    }

    /// The prescribed state at `t_s` (valid before release; the held pose after).
    fn prescribed(&self, t_s: f64) -> PendulumState {
        let tau = ((t_s - self.rest_s) / self.move_s).clamp(0.0, 1.0);
        let (s, ds, dds) = min_jerk(tau);
        let (th1, th2) = (self.theta1_rad, self.theta1_rad + self.psi_rad);
        let (v, a) = (ds / self.move_s, dds / (self.move_s * self.move_s));
        PendulumState {
            theta1_rad: th1 * s,
            theta2_rad: th2 * s,
            omega1_radps: th1 * v,
            omega2_radps: th2 * v,
            alpha1_radps2: th1 * a,
            alpha2_radps2: th2 * a,
        }
    }
}

/// What drives the hip in the `forced` scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HipDrive {
    /// The PD position servo ([`HipServo`]) tracks the θ1 sine.
    #[default]
    Servo,
    /// A pure torque source: the sine is a torque of `torque_amplitude_nm`.
    Torque,
}

impl HipDrive {
    /// `servo` or `torque`, as in the serialised form.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Servo => "servo",
            Self::Torque => "torque",
        }
    }
}

/// Parameters of the `forced` scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForcedParams {
    /// Hanging at rest before the drive starts, s (default 2).
    pub rest_s: f64,
    /// Frequency of the θ1 sine, Hz (default 1).
    pub frequency_hz: f64,
    /// Amplitude of the θ1 sine, rad (default 20°).
    pub amplitude_rad: f64,
    /// The amplitude ramps in over this many periods (quintic envelope; default 1).
    pub ramp_periods: f64,
    /// Hip motor torque limit, N·m (default 20).
    pub torque_limit_nm: f64,
    /// Position-loop bandwidth the PD gains are sized for, Hz (default 20), on
    /// the hip inertia with the lower bar's mass at the knee.
    pub servo_bandwidth_hz: f64,
    /// Position-loop damping ratio (default 1, critical).
    pub servo_damping_ratio: f64,
    /// The servo tracks the sine in θ1 (default) or a torque source applies
    /// it as a torque.
    pub hip_drive: HipDrive,
    /// Amplitude of the torque sine with [`HipDrive::Torque`], N·m (default
    /// 0.5; unused by the servo).
    pub torque_amplitude_nm: f64,
}

/// Default amplitude of the torque drive, N·m.
pub const DEFAULT_TORQUE_AMPLITUDE_NM: f64 = 0.5;

impl Default for ForcedParams {
    fn default() -> Self {
        Self {
            rest_s: 2.0,
            frequency_hz: 1.0,
            amplitude_rad: 20f64.to_radians(),
            ramp_periods: 1.0,
            torque_limit_nm: 20.0,
            servo_bandwidth_hz: 20.0,
            servo_damping_ratio: 1.0,
            hip_drive: HipDrive::Servo,
            torque_amplitude_nm: DEFAULT_TORQUE_AMPLITUDE_NM,
        }
    }
}

/// Highest servo bandwidth accepted, Hz (the integration step follows it).
pub const MAX_SERVO_BANDWIDTH_HZ: f64 = 200.0;

impl ForcedParams {
    fn validate(&self) -> Result<(), ScenarioError> {
        check("forced.rest_s", self.rest_s, Rule::NonNegative)?;
        check("forced.frequency_hz", self.frequency_hz, Rule::Positive)?;
        check("forced.amplitude_rad", self.amplitude_rad, Rule::Finite)?;
        check("forced.ramp_periods", self.ramp_periods, Rule::NonNegative)?;
        check(
            "forced.torque_limit_nm",
            self.torque_limit_nm,
            Rule::Positive,
        )?;
        check(
            "forced.servo_bandwidth_hz",
            self.servo_bandwidth_hz,
            Rule::Positive,
        )?;
        if self.servo_bandwidth_hz > MAX_SERVO_BANDWIDTH_HZ {
            return Err(ScenarioError::Invalid {
                key: "forced.servo_bandwidth_hz",
                value: self.servo_bandwidth_hz,
                reason: "must be at most 200 Hz",
            });
        }
        check(
            "forced.servo_damping_ratio",
            self.servo_damping_ratio,
            Rule::Positive,
        )?;
        check(
            "forced.torque_amplitude_nm",
            self.torque_amplitude_nm,
            Rule::Finite,
        )?;
        if self.servo_damping_ratio > 10.0 {
            return Err(ScenarioError::Invalid {
                key: "forced.servo_damping_ratio",
                value: self.servo_damping_ratio,
                reason: "must be at most 10",
            });
        }
        Ok(())
    }

    /// The servo's reference `(θ1, θ̇1)` at `t_s`, rad and rad/s.
    pub fn reference(&self, t_s: f64) -> (f64, f64) {
        self.scaled_sine(self.amplitude_rad, t_s)
    }

    /// The torque source's hip torque at `t_s`, N·m (with [`HipDrive::Torque`]).
    pub fn drive_torque_nm(&self, t_s: f64) -> f64 {
        self.scaled_sine(self.torque_amplitude_nm, t_s).0
    }

    /// `a·env(t)·sin(ωt)` from the end of `rest`, and its rate.
    fn scaled_sine(&self, a: f64, t_s: f64) -> (f64, f64) {
        let t = t_s - self.rest_s;
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        let w = TAU * self.frequency_hz;
        let ramp_s = self.ramp_periods / self.frequency_hz;
        let (env, denv) = if ramp_s > 0.0 {
            let (s, ds, _) = min_jerk((t / ramp_s).min(1.0));
            (s, ds / ramp_s)
        } else {
            (1.0, 0.0)
        };
        let (sn, cs) = (w * t).sin_cos();
        (a * env * sn, a * (denv * sn + env * w * cs))
    }
}

/// The hip position servo of the `forced` scenario: `τ = clamp(Kp·(θr − θ1) +
/// Kd·(θ̇r − θ̇1), ±limit)`, acting continuously (an analog or fast digital loop).
/// Gains from the bandwidth `ω` and damping ratio `ζ` on the hip inertia `J = a`
/// (upper bar plus the lower bar's mass at the knee): `Kp = J ω²`, `Kd = 2 ζ J ω`.
/// No feed-forward: the tracking error is the needed torque over `Kp`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HipServo {
    /// Proportional gain, N·m/rad.
    pub kp_nm_per_rad: f64,
    /// Derivative gain, N·m·s/rad.
    pub kd_nms_per_rad: f64,
    /// Torque limit, N·m.
    pub torque_limit_nm: f64,
}

impl HipServo {
    /// Gains sized for `params` on `dynamics`.
    pub fn new(params: &ForcedParams, dynamics: &Dynamics) -> Self {
        Self::sized(
            dynamics,
            params.servo_bandwidth_hz,
            params.servo_damping_ratio,
            params.torque_limit_nm,
        )
    }

    /// Gains for a loop of `bandwidth_hz` and `damping_ratio` on `dynamics`'
    /// hip inertia, torque clamped to ±`torque_limit_nm`.
    pub fn sized(
        dynamics: &Dynamics,
        bandwidth_hz: f64,
        damping_ratio: f64,
        torque_limit_nm: f64,
    ) -> Self {
        let j = dynamics.hip_inertia_kgm2();
        let w = TAU * bandwidth_hz;
        Self {
            kp_nm_per_rad: j * w * w,
            kd_nms_per_rad: 2.0 * damping_ratio * j * w,
            torque_limit_nm,
        }
    }

    /// Hip torque, N·m, for reference `(θr, θ̇r)` at `state`.
    pub fn torque_nm(&self, reference: (f64, f64), state: &PendulumState) -> f64 {
        let t = self.kp_nm_per_rad * (reference.0 - state.theta1_rad)
            + self.kd_nms_per_rad * (reference.1 - state.omega1_radps);
        t.clamp(-self.torque_limit_nm, self.torque_limit_nm)
    }

    /// An upper bound on the closed loop's fastest rate, 1/s, on the least hip
    /// inertia (`Kd/J + √(Kp/J)`): the integration step must resolve it.
    pub fn fastest_rate_per_s(&self, dynamics: &Dynamics) -> f64 {
        let j = dynamics.min_hip_inertia_kgm2();
        self.kd_nms_per_rad / j + (self.kp_nm_per_rad / j).sqrt()
    }
}

/// The poses of `static-poses`, `(θ1, ψ)` in degrees: the upper bar at
/// 0, ±30, ±60, ±90 and 120°, the lower bar (θ1 + ψ) at 0, ±90, 60, ±150°
/// and 60° — both bars' `[1, sin θ, cos θ]` well conditioned from the
/// first six on.
pub const CALIBRATION_POSES: [(f64, f64); 8] = [
    (0.0, 0.0),
    (60.0, 0.0),
    (-60.0, 60.0),
    (90.0, 60.0),
    (-90.0, -60.0),
    (30.0, -120.0),
    (-30.0, 120.0),
    (120.0, -60.0),
];

/// Parameters of the `static-poses` scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StaticPosesParams {
    /// Time held in each pose, s (default 2).
    pub hold_s: f64,
    /// Duration of each minimum-jerk move between poses, s (default 1).
    pub move_s: f64,
    /// How many of [`CALIBRATION_POSES`] to visit, 1 to 8 (default 8).
    pub poses: usize,
    /// No knee fixture: the lower bar hangs plumb (θ2 = 0) in every pose,
    /// so the poses cannot calibrate it (default false).
    pub knee_free: bool,
}

impl Default for StaticPosesParams {
    fn default() -> Self {
        Self {
            hold_s: 2.0,
            move_s: 1.0,
            poses: CALIBRATION_POSES.len(),
            knee_free: false,
        }
    }
}

impl StaticPosesParams {
    fn validate(&self) -> Result<(), ScenarioError> {
        check("static-poses.hold_s", self.hold_s, Rule::Positive)?;
        check("static-poses.move_s", self.move_s, Rule::Positive)?;
        if !(1..=CALIBRATION_POSES.len()).contains(&self.poses) {
            return Err(ScenarioError::Invalid {
                key: "static-poses.poses",
                value: self.poses as f64,
                reason: "must be a whole number from 1 to 8",
            });
        }
        Ok(())
    }

    /// Pose `i` as `(θ1, θ2)`, rad.
    fn pose(&self, i: usize) -> (f64, f64) {
        let (a, p) = CALIBRATION_POSES[i.min(self.poses - 1)];
        let theta2 = if self.knee_free { 0.0 } else { a + p };
        (a.to_radians(), theta2.to_radians())
    }

    /// Start of pose `i`'s hold, s.
    fn hold_start_s(&self, i: usize) -> f64 {
        i as f64 * (self.hold_s + self.move_s)
    }

    /// The prescribed state at `t_s`.
    fn prescribed(&self, t_s: f64) -> PendulumState {
        let period = self.hold_s + self.move_s;
        let k = (t_s.max(0.0) / period).floor() as usize;
        let into = t_s.max(0.0) - k as f64 * period;
        let (from, to) = (self.pose(k), self.pose(k + 1));
        let (s, ds, dds) = if k + 1 >= self.poses || into <= self.hold_s {
            (0.0, 0.0, 0.0)
        } else {
            min_jerk((into - self.hold_s) / self.move_s)
        };
        let (v, a) = (ds / self.move_s, dds / (self.move_s * self.move_s));
        let (d1, d2) = (to.0 - from.0, to.1 - from.1);
        PendulumState {
            theta1_rad: from.0 + d1 * s,
            theta2_rad: from.1 + d2 * s,
            omega1_radps: d1 * v,
            omega2_radps: d2 * v,
            alpha1_radps2: d1 * a,
            alpha2_radps2: d2 * a,
        }
    }
}

/// A scenario with its parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "scenario", rename_all = "kebab-case")]
pub enum Scenario {
    /// Move to a pose, hold, release.
    FreeSwing(FreeSwingParams),
    /// The hip is driven along a sine (a position servo or a torque source).
    Forced(ForcedParams),
    /// Held in a sequence of calibration poses.
    StaticPoses(StaticPosesParams),
    /// Hanging still for the whole run.
    Rest,
    /// The hip moved by the host's commands through the simulated drive.
    Driven,
}

/// How the pendulum moves over an interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Regime {
    /// Kinematically prescribed: the state is a function of time.
    Prescribed,
    /// Integrated from the dynamics (with the servo torque, if any).
    Dynamic,
}

impl Scenario {
    /// The scenario named `name` (one of [`SCENARIO_NAMES`]) with default parameters.
    pub fn parse(name: &str) -> Result<Self, ScenarioError> {
        match name {
            "free-swing" => Ok(Self::FreeSwing(FreeSwingParams::default())),
            "forced" => Ok(Self::Forced(ForcedParams::default())),
            "static-poses" => Ok(Self::StaticPoses(StaticPosesParams::default())),
            "rest" => Ok(Self::Rest),
            "driven" => Ok(Self::Driven),
            _ => Err(ScenarioError::Unknown {
                name: name.to_owned(),
            }),
        }
    }

    /// The scenario's name, as accepted by [`Scenario::parse`].
    pub fn name(&self) -> &'static str {
        match self {
            Self::FreeSwing(_) => SCENARIO_NAMES[0],
            Self::Forced(_) => SCENARIO_NAMES[1],
            Self::StaticPoses(_) => SCENARIO_NAMES[2],
            Self::Rest => SCENARIO_NAMES[3],
            Self::Driven => SCENARIO_NAMES[4],
        }
    }

    /// Check the parameters.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        match self {
            Self::FreeSwing(p) => p.validate(),
            Self::Forced(p) => p.validate(),
            Self::StaticPoses(p) => p.validate(),
            Self::Rest => Ok(()),
            Self::Driven => Ok(()),
        }
    }

    /// The named phases of the run (zero-length phases left out).
    pub fn phases(&self) -> Vec<Phase> {
        let phase = |name: &str, start_s: f64, end_s: Option<f64>| Phase {
            name: name.to_owned(),
            start_s,
            end_s,
        };
        let mut out = Vec::new();
        match self {
            Self::FreeSwing(p) => {
                let (t1, t2, t3) = (p.rest_s, p.rest_s + p.move_s, p.release_s());
                out.push(phase("rest", 0.0, Some(t1)));
                out.push(phase("move", t1, Some(t2)));
                out.push(phase("hold", t2, Some(t3)));
                out.push(phase("free-swing", t3, None));
            }
            Self::Forced(p) => {
                out.push(phase("rest", 0.0, Some(p.rest_s)));
                out.push(phase("forced", p.rest_s, None));
            }
            Self::StaticPoses(p) => {
                out.push(phase("rest", 0.0, Some(p.hold_s)));
                for i in 1..p.poses {
                    let t = p.hold_start_s(i);
                    out.push(phase("move", t - p.move_s, Some(t)));
                    let end = (i + 1 < p.poses).then_some(t + p.hold_s);
                    out.push(phase("hold", t, end));
                }
            }
            Self::Rest => out.push(phase("rest", 0.0, None)),
            Self::Driven => {}
        }
        out.retain(|ph| ph.end_s.is_none_or(|e| e > ph.start_s));
        out
    }

    /// Parameters as `key → value` pairs for a source's details (keys prefixed
    /// `scenario.`).
    pub fn details(&self) -> Vec<(String, String)> {
        let kv = |k: &str, v: f64| (format!("scenario.{k}"), format!("{v}"));
        match self {
            Self::FreeSwing(p) => vec![
                kv("rest_s", p.rest_s),
                kv("move_s", p.move_s),
                kv("hold_s", p.hold_s),
                kv("theta1_rad", p.theta1_rad),
                kv("psi_rad", p.psi_rad),
            ],
            Self::Forced(p) => {
                let mut v = vec![
                    kv("rest_s", p.rest_s),
                    kv("frequency_hz", p.frequency_hz),
                    kv("amplitude_rad", p.amplitude_rad),
                    kv("ramp_periods", p.ramp_periods),
                    kv("torque_limit_nm", p.torque_limit_nm),
                    kv("servo_bandwidth_hz", p.servo_bandwidth_hz),
                    kv("servo_damping_ratio", p.servo_damping_ratio),
                ];
                if p.hip_drive == HipDrive::Torque {
                    v.push((
                        "scenario.hip_drive".to_owned(),
                        p.hip_drive.name().to_owned(),
                    ));
                    v.push(kv("torque_amplitude_nm", p.torque_amplitude_nm));
                }
                v
            }
            Self::StaticPoses(p) => vec![
                kv("hold_s", p.hold_s),
                kv("move_s", p.move_s),
                kv("poses", p.poses as f64),
                kv("knee_free", f64::from(u8::from(p.knee_free))),
            ],
            Self::Rest => Vec::new(),
            Self::Driven => Vec::new(),
        }
    }

    /// Times at which the regime switches; the integrator never steps across one.
    pub(crate) fn breakpoints_s(&self) -> Vec<f64> {
        match self {
            Self::FreeSwing(p) => vec![p.release_s()],
            Self::Forced(_) | Self::StaticPoses(_) | Self::Rest | Self::Driven => Vec::new(),
        }
    }

    /// The regime at `t_s` (an interval's regime is that of its midpoint).
    pub(crate) fn regime(&self, t_s: f64) -> Regime {
        match self {
            Self::FreeSwing(p) if t_s < p.release_s() => Regime::Prescribed,
            Self::StaticPoses(_) => Regime::Prescribed,
            // Held still: exactly at rest, whatever the integrator would do.
            Self::Rest => Regime::Prescribed,
            _ => Regime::Dynamic,
        }
    }

    /// The prescribed state at `t_s` (meaningful where the regime is prescribed;
    /// continuous up to and including the end of that interval).
    pub(crate) fn prescribed(&self, t_s: f64) -> PendulumState {
        match self {
            Self::FreeSwing(p) => p.prescribed(t_s),
            Self::Forced(_) | Self::Rest | Self::Driven => PendulumState::default(),
            Self::StaticPoses(p) => p.prescribed(t_s),
        }
    }

    /// The initial state at t = 0.
    pub(crate) fn initial_state(&self) -> PendulumState {
        self.prescribed(0.0)
    }
}

impl FromStr for Scenario {
    type Err = ScenarioError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

/// Minimum-jerk profile `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵` on τ ∈ [0, 1] with its first
/// two derivatives in τ; zero rate and acceleration at both ends.
pub fn min_jerk(tau: f64) -> (f64, f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let t2 = t * t;
    (
        t2 * t * (10.0 - 15.0 * t + 6.0 * t2),
        30.0 * t2 * (1.0 - 2.0 * t + t2),
        60.0 * t * (1.0 - 3.0 * t + 2.0 * t2),
    )
}

/// `value` of `key` against `rule`.
fn check(key: &'static str, value: f64, rule: Rule) -> Result<(), ScenarioError> {
    rule.check(value)
        .map_err(|reason| ScenarioError::Invalid { key, value, reason })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn parse_names_and_refuse_others() {
        assert_eq!(Scenario::parse("free-swing").unwrap().name(), "free-swing");
        assert_eq!("forced".parse::<Scenario>().unwrap().name(), "forced");
        let err = Scenario::parse("freeswing").unwrap_err().to_string();
        assert!(
            err.contains("freeswing") && err.contains("free-swing") && err.contains("forced"),
            "{err}"
        );
    }

    #[test]
    fn phases_are_as_documented() {
        let p = Scenario::parse("free-swing").unwrap().phases();
        let got: Vec<(&str, f64, Option<f64>)> = p
            .iter()
            .map(|p| (p.name.as_str(), p.start_s, p.end_s))
            .collect();
        assert_eq!(
            got,
            [
                ("rest", 0.0, Some(2.0)),
                ("move", 2.0, Some(3.0)),
                ("hold", 3.0, Some(4.0)),
                ("free-swing", 4.0, None)
            ]
        );
        let p = Scenario::parse("forced").unwrap().phases();
        let got: Vec<(&str, f64, Option<f64>)> = p
            .iter()
            .map(|p| (p.name.as_str(), p.start_s, p.end_s))
            .collect();
        assert_eq!(got, [("rest", 0.0, Some(2.0)), ("forced", 2.0, None)]);
        let p = Scenario::parse("rest").unwrap().phases();
        assert_eq!(p.len(), 1);
        assert_eq!(
            (p[0].name.as_str(), p[0].start_s, p[0].end_s),
            ("rest", 0.0, None)
        );
    }

    #[test]
    fn min_jerk_derivatives_are_consistent() {
        // Central differences of s and s' against s' and s''.
        let h = 1e-6;
        for i in 1..100 {
            let t = i as f64 / 100.0;
            let (_, ds, dds) = min_jerk(t);
            let fd1 = (min_jerk(t + h).0 - min_jerk(t - h).0) / (2.0 * h);
            let fd2 = (min_jerk(t + h).1 - min_jerk(t - h).1) / (2.0 * h);
            assert!(
                (fd1 - ds).abs() < 1e-7 && (fd2 - dds).abs() < 1e-6,
                "τ = {t}"
            );
        }
        assert_eq!(min_jerk(0.0), (0.0, 0.0, 0.0));
        assert_eq!(min_jerk(1.0), (1.0, 0.0, 0.0));
    }

    #[test]
    fn prescribed_move_is_kinematically_consistent() {
        let p = FreeSwingParams::default();
        let h = 1e-6;
        for i in 0..=400 {
            let t = 1.9 + i as f64 * 0.0055;
            let s = p.prescribed(t);
            let (a, b) = (p.prescribed(t - h), p.prescribed(t + h));
            assert!(((b.theta2_rad - a.theta2_rad) / (2.0 * h) - s.omega2_radps).abs() < 1e-6);
            assert!(((b.omega1_radps - a.omega1_radps) / (2.0 * h) - s.alpha1_radps2).abs() < 1e-5);
        }
        let held = p.prescribed(3.5);
        assert!((held.theta1_rad - p.theta1_rad).abs() < 1e-15);
        assert!((held.psi_rad() - p.psi_rad).abs() < 1e-15);
        assert_eq!(held.omega1_radps, 0.0);
    }

    #[test]
    fn forced_reference_ramps_in_and_its_rate_matches() {
        let p = ForcedParams::default();
        assert_eq!(p.reference(1.0), (0.0, 0.0));
        let h = 1e-6;
        for i in 0..500 {
            let t = 2.0 + i as f64 * 0.01;
            let fd = (p.reference(t + h).0 - p.reference(t - h).0) / (2.0 * h);
            assert!((fd - p.reference(t).1).abs() < 1e-6, "t = {t}");
        }
        // After the ramp, a full-amplitude sine: peak at a quarter period.
        assert!((p.reference(3.25).0 - p.amplitude_rad).abs() < 1e-12);
        // The torque drive follows the same envelope, in N·m.
        let q = ForcedParams {
            hip_drive: HipDrive::Torque,
            torque_amplitude_nm: 0.7,
            ..p
        };
        assert_eq!(q.drive_torque_nm(1.5), 0.0);
        assert!((q.drive_torque_nm(3.25) - 0.7).abs() < 1e-12);
        for t in [2.1, 2.4, 2.9, 4.3] {
            let want = 0.7 * p.reference(t).0 / p.amplitude_rad;
            assert!((q.drive_torque_nm(t) - want).abs() < 1e-12);
        }
        let parsed: ForcedParams =
            toml::from_str("hip_drive = \"torque\"\ntorque_amplitude_nm = 0.3\n").unwrap();
        assert_eq!(
            (parsed.hip_drive, parsed.torque_amplitude_nm),
            (HipDrive::Torque, 0.3)
        );
        let old: ForcedParams = toml::from_str("frequency_hz = 0.5\n").unwrap();
        assert_eq!(
            (old.hip_drive, old.torque_amplitude_nm),
            (HipDrive::Servo, DEFAULT_TORQUE_AMPLITUDE_NM)
        );
    }

    #[test]
    fn static_poses_hold_each_pose_and_move_consistently() {
        let p = StaticPosesParams::default();
        let s = Scenario::StaticPoses(p);
        assert_eq!(Scenario::parse("static-poses").unwrap(), s);
        // Each hold is the listed pose, still.
        for (i, (a, q)) in CALIBRATION_POSES.iter().enumerate() {
            let st = p.prescribed(p.hold_start_s(i) + 0.5 * p.hold_s);
            assert!((st.theta1_rad - a.to_radians()).abs() < 1e-12, "pose {i}");
            assert!((st.psi_rad() - q.to_radians()).abs() < 1e-12, "pose {i}");
            assert_eq!((st.omega1_radps, st.alpha2_radps2), (0.0, 0.0));
        }
        // Rates are the derivatives of the angles across the moves.
        let h = 1e-6;
        for i in 0..2000 {
            let t = i as f64 * 0.0117;
            let (a, b, m) = (p.prescribed(t - h), p.prescribed(t + h), p.prescribed(t));
            assert!(
                ((b.theta2_rad - a.theta2_rad) / (2.0 * h) - m.omega2_radps).abs() < 1e-5,
                "t {t}"
            );
            assert!(
                ((b.omega1_radps - a.omega1_radps) / (2.0 * h) - m.alpha1_radps2).abs() < 1e-3,
                "t {t}"
            );
        }
        let ph = s.phases();
        assert_eq!(ph.len(), 1 + 2 * (CALIBRATION_POSES.len() - 1));
        assert_eq!((ph[0].name.as_str(), ph[0].end_s), ("rest", Some(2.0)));
        assert_eq!((ph[1].name.as_str(), ph[1].start_s), ("move", 2.0));
        assert_eq!(ph.last().unwrap().end_s, None);
        let bad = Scenario::StaticPoses(StaticPosesParams { poses: 9, ..p });
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("static-poses.poses"));
    }

    #[test]
    fn bad_parameters_are_refused_with_their_key() {
        let s = Scenario::FreeSwing(FreeSwingParams {
            move_s: 0.0,
            ..Default::default()
        });
        assert!(s
            .validate()
            .unwrap_err()
            .to_string()
            .contains("free-swing.move_s"));
        let s = Scenario::Forced(ForcedParams {
            frequency_hz: f64::NAN,
            ..Default::default()
        });
        assert!(s
            .validate()
            .unwrap_err()
            .to_string()
            .contains("forced.frequency_hz"));
        let s = Scenario::Forced(ForcedParams {
            servo_bandwidth_hz: 1e6,
            ..Default::default()
        });
        assert!(s.validate().is_err());
    }
}
