//! Test plans (TOML): setup, ordered phases, teardown, and each phase's
//! measurements with their limits. [`Plan::parse`] checks everything before
//! anything moves: unknown keys, keys that do not belong to a phase's kind,
//! impossible limits (NaN, infinite, low above high, negative or above-one
//! fractions, negative counts), a measurement that needs the resolver zero
//! before any `rest` phase, and — with [`Plan::check_motion`] — every motion
//! against the rig file's `[safety]` ([`SafetyLimits`], the same limits the
//! drive guard enforces while the plan runs). Every error names the plan file and
//! the line (toml spans).
//!
//! docs/sequencer.md has the format with a full example.

use std::collections::BTreeSet;
use std::ops::Range;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::measure::{Comparison, Limit, Quantity, Units, What};
use crate::drive::SafetyLimits;

/// Peak velocity of the minimum-jerk move over `distance` in `duration_s`:
/// `15/8 · distance / duration`.
pub fn min_jerk_peak_velocity(distance_rad: f64, duration_s: f64) -> f64 {
    1.875 * distance_rad.abs() / duration_s
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlanToml {
    plan: HeaderToml,
    #[serde(default)]
    setup: Option<SetupToml>,
    #[serde(default)]
    phase: Vec<PhaseToml>,
    #[serde(default)]
    teardown: Option<TeardownToml>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct HeaderToml {
    name: Spanned<String>,
    #[serde(default)]
    version: Option<String>,
    #[serde(default)]
    description: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SetupToml {
    rate_hz: Option<Spanned<f64>>,
    lowpass_hz: Option<Spanned<f64>>,
    settle_s: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TeardownToml {
    park_s: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PhaseToml {
    name: Spanned<String>,
    kind: Spanned<String>,
    // rest
    duration_s: Option<Spanned<f64>>,
    // static
    poses: Option<Spanned<Vec<PoseToml>>>,
    // static, free-swing
    move_s: Option<Spanned<f64>>,
    settle_s: Option<Spanned<f64>>,
    // free-swing
    theta1_deg: Option<Spanned<f64>>,
    psi_deg: Option<Spanned<f64>>,
    hold_s: Option<Spanned<f64>>,
    swing_s: Option<Spanned<f64>>,
    // forced
    sines: Option<Spanned<Vec<SineToml>>>,
    chirp: Option<Spanned<ChirpToml>>,
    ramp_periods: Option<Spanned<f64>>,
    #[serde(default)]
    measurement: Vec<MeasurementToml>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseToml {
    theta1_deg: Spanned<f64>,
    hold_s: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SineToml {
    frequency_hz: Spanned<f64>,
    amplitude_deg: Spanned<f64>,
    duration_s: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChirpToml {
    start_hz: Spanned<f64>,
    end_hz: Spanned<f64>,
    amplitude_deg: Spanned<f64>,
    duration_s: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MeasurementToml {
    id: Spanned<String>,
    what: Spanned<String>,
    #[serde(default)]
    filter: Option<Spanned<String>>,
    #[serde(default)]
    aligned: Option<bool>,
    units: Spanned<String>,
    comparison: Spanned<String>,
    low: Option<Spanned<f64>>,
    high: Option<Spanned<f64>>,
    marginal_low: Option<Spanned<f64>>,
    marginal_high: Option<Spanned<f64>>,
    #[serde(default)]
    description: Option<String>,
}

/// A checked plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    /// `[plan] name`.
    pub name: String,
    /// `[plan] version`.
    pub version: Option<String>,
    /// `[plan] description`.
    pub description: Option<String>,
    /// Setup.
    pub setup: Setup,
    /// The phases, in order.
    pub phases: Vec<PlanPhase>,
    /// Teardown (always run once setup has started).
    pub teardown: Teardown,
    /// Where it came from, for messages.
    pub origin: String,
}

/// `[setup]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Setup {
    /// Sample rate asked of a simulated board, Hz (default 500).
    pub rate_hz: f64,
    /// Zero-phase low-pass cutoff of the validation, Hz (default 5).
    pub lowpass_hz: f64,
    /// Time the rig is held still after setup before the first phase, s (default 0).
    pub settle_s: f64,
}

/// `[teardown]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Teardown {
    /// Time to bring the hip back to hanging before the drive is disabled, s (default 2).
    pub park_s: f64,
}

/// A phase of a plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanPhase {
    /// Its name, unique in the plan.
    pub name: String,
    /// What the rig does.
    pub motion: Motion,
    /// Its measurements.
    pub measurements: Vec<MeasurementSpec>,
    /// Line of `name =` in the plan.
    pub line: usize,
}

/// A static pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    /// Upper bar angle held, rad.
    pub theta1_rad: f64,
    /// Time held (after the settle time), s.
    pub hold_s: f64,
}

/// One hip sine.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sine {
    /// Frequency, Hz.
    pub frequency_hz: f64,
    /// Amplitude of θ1, rad.
    pub amplitude_rad: f64,
    /// Duration (ramp included), s.
    pub duration_s: f64,
}

/// A hip chirp (linear in frequency).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Chirp {
    /// Start frequency, Hz.
    pub start_hz: f64,
    /// End frequency, Hz.
    pub end_hz: f64,
    /// Amplitude of θ1, rad.
    pub amplitude_rad: f64,
    /// Duration, s.
    pub duration_s: f64,
}

/// What the rig does in a phase.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Motion {
    /// Hanging still, the drive disabled.
    Rest {
        /// s.
        duration_s: f64,
    },
    /// Poses held by the hip drive (the lower bar hangs).
    Static {
        /// Move to each pose, s.
        move_s: f64,
        /// Wait at each pose before measuring, s.
        settle_s: f64,
        /// The poses.
        poses: Vec<Pose>,
    },
    /// Drive to a pose, hold, disable: the pendulum swings freely.
    FreeSwing {
        /// θ1 at release, rad (the knee hangs: a hip drive holds θ1 only).
        theta1_rad: f64,
        /// Move to the pose, s.
        move_s: f64,
        /// Held before release, s.
        hold_s: f64,
        /// Free swing measured, s.
        swing_s: f64,
    },
    /// The hip driven along sines, one after the other.
    Forced {
        /// The sines.
        sines: Vec<Sine>,
        /// Each amplitude ramps in over this many periods (default 1).
        ramp_periods: f64,
    },
    /// The hip driven along a chirp.
    Chirp {
        /// The chirp.
        chirp: Chirp,
    },
}

impl Motion {
    /// The phase kind's name in the plan.
    pub fn kind(&self) -> &'static str {
        match self {
            Motion::Rest { .. } => "rest",
            Motion::Static { .. } => "static",
            Motion::FreeSwing { .. } => "free-swing",
            Motion::Forced { .. } | Motion::Chirp { .. } => "forced",
        }
    }

    /// Planned duration, s.
    pub fn duration_s(&self) -> f64 {
        match self {
            Motion::Rest { duration_s } => *duration_s,
            Motion::Static {
                move_s,
                settle_s,
                poses,
            } => poses.iter().map(|p| move_s + settle_s + p.hold_s).sum(),
            Motion::FreeSwing {
                move_s,
                hold_s,
                swing_s,
                ..
            } => move_s + hold_s + swing_s,
            Motion::Forced { sines, .. } => sines.iter().map(|s| s.duration_s).sum(),
            Motion::Chirp { chirp } => chirp.duration_s,
        }
    }

    /// Whether the hip drive moves in it.
    pub fn moves(&self) -> bool {
        !matches!(self, Motion::Rest { .. })
    }
}

/// A measurement of a phase, checked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeasurementSpec {
    /// Stable requirement id, unique in the plan (e.g. `REQ-ACC-003`).
    pub id: String,
    /// What is measured.
    pub what: What,
    /// The units the limits and the value are in.
    pub units: Units,
    /// The limit.
    pub limit: Limit,
    /// Free text.
    pub description: Option<String>,
    /// Line of `id =` in the plan.
    pub line: usize,
}

/// A plan error: the file, the line and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("plan {origin}, line {line}: {message}")]
pub struct PlanError {
    /// The plan file.
    pub origin: String,
    /// 1-based line.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// Longest plan phase accepted, s (a day).
const MAX_DURATION_S: f64 = 86_400.0;

struct Ctx<'a> {
    text: &'a str,
    origin: &'a str,
}

impl Ctx<'_> {
    fn line(&self, span: Range<usize>) -> usize {
        sim::board::line_column(self.text, span.start).0
    }

    fn err(&self, span: Range<usize>, message: impl Into<String>) -> PlanError {
        PlanError {
            origin: self.origin.to_string(),
            line: self.line(span),
            message: message.into(),
        }
    }

    /// A duration: finite, ≥ 0 (> 0 with `positive`), at most a day.
    fn duration(&self, v: &Spanned<f64>, key: &str, positive: bool) -> Result<f64, PlanError> {
        let x = *v.get_ref();
        let ok = x.is_finite() && x <= MAX_DURATION_S && if positive { x > 0.0 } else { x >= 0.0 };
        if !ok {
            let what = if positive { "> 0" } else { "≥ 0" };
            return Err(self.err(
                v.span(),
                format!(
                    "{key} = {x}: must be a number of seconds {what} and at most {MAX_DURATION_S}"
                ),
            ));
        }
        Ok(x)
    }

    fn finite(&self, v: &Spanned<f64>, key: &str) -> Result<f64, PlanError> {
        let x = *v.get_ref();
        if !x.is_finite() {
            return Err(self.err(v.span(), format!("{key} = {x}: must be a finite number")));
        }
        Ok(x)
    }

    fn positive(&self, v: &Spanned<f64>, key: &str) -> Result<f64, PlanError> {
        let x = self.finite(v, key)?;
        if x <= 0.0 {
            return Err(self.err(v.span(), format!("{key} = {x}: must be above zero")));
        }
        Ok(x)
    }
}

impl Plan {
    /// Reads and checks a plan file.
    pub fn load(path: &std::path::Path) -> anyhow::Result<(Plan, String)> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read plan {}: {e}", path.display()))?;
        let plan = Plan::parse(&text, &path.display().to_string())?;
        Ok((plan, text))
    }

    /// Parses and checks plan text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Plan, PlanError> {
        let cx = Ctx { text, origin };
        let file: PlanToml = toml::from_str(text).map_err(|e| PlanError {
            origin: origin.to_string(),
            line: e.span().map_or(1, |s| cx.line(s)),
            message: e.message().trim_end().to_string(),
        })?;
        let name = file.plan.name.get_ref().trim().to_string();
        if name.is_empty() {
            return Err(cx.err(file.plan.name.span(), "[plan] name must not be empty"));
        }
        let setup = match &file.setup {
            None => Setup {
                rate_hz: sim::DEFAULT_FS_HZ,
                lowpass_hz: crate::validate::DEFAULT_LOWPASS_HZ,
                settle_s: 0.0,
            },
            Some(s) => Setup {
                rate_hz: match &s.rate_hz {
                    Some(r) => {
                        let x = *r.get_ref();
                        if !(x.fract() == 0.0
                            && (1.0..=65535.0).contains(&x)
                            && acc8r_proto::icd::rate_allowed(x as u16))
                        {
                            return Err(cx.err(
                                r.span(),
                                format!(
                                    "setup.rate_hz = {x}: must be a whole number of Hz from {} to {}",
                                    acc8r_proto::icd::MIN_RATE_HZ,
                                    acc8r_proto::icd::MAX_RATE_HZ
                                ),
                            ));
                        }
                        x
                    }
                    None => sim::DEFAULT_FS_HZ,
                },
                lowpass_hz: match &s.lowpass_hz {
                    Some(v) => cx.positive(v, "setup.lowpass_hz")?,
                    None => crate::validate::DEFAULT_LOWPASS_HZ,
                },
                settle_s: match &s.settle_s {
                    Some(v) => cx.duration(v, "setup.settle_s", false)?,
                    None => 0.0,
                },
            },
        };
        if let Some(s) = file.setup.as_ref().and_then(|s| s.lowpass_hz.as_ref()) {
            if setup.lowpass_hz >= setup.rate_hz / 2.0 {
                return Err(cx.err(
                    s.span(),
                    format!(
                        "setup.lowpass_hz = {}: must be below half the sample rate ({} Hz)",
                        setup.lowpass_hz,
                        setup.rate_hz / 2.0
                    ),
                ));
            }
        }
        let teardown = Teardown {
            park_s: match file.teardown.as_ref().and_then(|t| t.park_s.as_ref()) {
                Some(v) => cx.duration(v, "teardown.park_s", false)?,
                None => 2.0,
            },
        };
        let mut phases = Vec::new();
        let mut names = BTreeSet::new();
        let mut ids = BTreeSet::new();
        let mut zero_known = false;
        for p in &file.phase {
            let phase = parse_phase(&cx, p)?;
            if !names.insert(phase.name.clone()) {
                return Err(cx.err(
                    p.name.span(),
                    format!("phase name `{}` is used twice", phase.name),
                ));
            }
            for (m, mt) in phase.measurements.iter().zip(&p.measurement) {
                if !ids.insert(m.id.clone()) {
                    return Err(cx.err(
                        mt.id.span(),
                        format!("measurement id `{}` is used twice: ids are stable requirement ids, one per measurement", m.id),
                    ));
                }
                if m.what.quantity.needs_reference()
                    && !zero_known
                    && !matches!(phase.motion, Motion::Rest { .. })
                {
                    return Err(cx.err(
                        mt.what.span(),
                        format!(
                            "measurement {} ({}) compares with the resolver, whose zero comes from a `rest` phase: put a rest phase before phase `{}`",
                            m.id, m.what.quantity.name(), phase.name
                        ),
                    ));
                }
            }
            if matches!(phase.motion, Motion::Rest { .. }) {
                zero_known = true;
            }
            phases.push(phase);
        }
        if phases.is_empty() {
            return Err(PlanError {
                origin: origin.to_string(),
                line: 1,
                message: "the plan has no [[phase]]: a run that measures nothing never passes"
                    .into(),
            });
        }
        if phases.iter().all(|p| p.measurements.is_empty()) {
            return Err(PlanError {
                origin: origin.to_string(),
                line: phases[0].line,
                message:
                    "no phase has a [[phase.measurement]]: a run that measures nothing never passes"
                        .into(),
            });
        }
        Ok(Plan {
            name,
            version: file.plan.version.clone(),
            description: file.plan.description.clone(),
            setup,
            phases,
            teardown,
            origin: origin.to_string(),
        })
    }

    /// Planned duration of all phases, s (setup's settle included).
    pub fn duration_s(&self) -> f64 {
        self.setup.settle_s
            + self
                .phases
                .iter()
                .map(|p| p.motion.duration_s())
                .sum::<f64>()
    }

    /// Every motion against the rig file's `[safety]` `limits` (from
    /// `rig_origin`), before anything moves; the error names the plan line
    /// of the motion and the rig file key it breaks: θ1 of every pose,
    /// release pose, sine or chirp amplitude within `safety.theta1_min_rad`
    /// .. `safety.theta1_max_rad`; the peak hip velocity of every move
    /// (minimum jerk from hanging: 15/8·|θ|/move_s) and sine (A·2πf, a
    /// chirp's highest frequency) within `safety.hip_velocity_max_radps`.
    /// Torque is not commanded by plans (position mode): the drive's own
    /// limit applies, and `safety.torque_max_nm` bounds torque setpoints.
    pub fn check_motion(
        &self,
        text: &str,
        limits: &SafetyLimits,
        rig_origin: &str,
    ) -> Result<(), PlanError> {
        let err = |line: usize, message: String| PlanError {
            origin: self.origin.clone(),
            line,
            message: format!("{message} (rig file {rig_origin}); refused before anything moves"),
        };
        let deg = f64::to_degrees;
        let v_max = limits.hip_velocity_max_radps;
        // The θ1 limit an angle (or ±amplitude) breaks, as `key = value°`.
        let theta_breaks = |theta: f64, symmetric: bool| -> Option<String> {
            let (lo, hi) = if symmetric {
                (-theta.abs(), theta.abs())
            } else {
                (theta, theta)
            };
            if !(hi.is_finite() && lo.is_finite()) || hi > limits.theta1_max_rad {
                Some(format!(
                    "safety.theta1_max_rad = {:.1}°",
                    deg(limits.theta1_max_rad)
                ))
            } else if lo < limits.theta1_min_rad {
                Some(format!(
                    "safety.theta1_min_rad = {:.1}°",
                    deg(limits.theta1_min_rad)
                ))
            } else {
                None
            }
        };
        let speed = |v: f64| {
            format!(
                "peaks at {v:.2} rad/s, beyond the hip velocity limit safety.hip_velocity_max_radps = {v_max} rad/s"
            )
        };
        for phase in &self.phases {
            let line_of = |key: &str, nth: usize| {
                find_key_line(text, phase.line, key, nth).unwrap_or(phase.line)
            };
            let name = &phase.name;
            match &phase.motion {
                Motion::Rest { .. } => {}
                Motion::Static { move_s, poses, .. } => {
                    for (i, pose) in poses.iter().enumerate() {
                        let line = line_of("theta1_deg", i);
                        if let Some(key) = theta_breaks(pose.theta1_rad, false) {
                            return Err(err(line, format!(
                                "phase `{name}` pose {}: θ1 {:.1}° is beyond the safety limit {key}",
                                i + 1, deg(pose.theta1_rad))));
                        }
                        // From hanging (θ1 = 0) to the pose: the drive's move.
                        let v = min_jerk_peak_velocity(pose.theta1_rad, *move_s);
                        if v > v_max {
                            return Err(err(
                                line,
                                format!(
                                    "phase `{name}` pose {}: the {move_s} s move to {:.1}° {}",
                                    i + 1,
                                    deg(pose.theta1_rad),
                                    speed(v)
                                ),
                            ));
                        }
                    }
                }
                Motion::FreeSwing {
                    theta1_rad, move_s, ..
                } => {
                    let line = line_of("theta1_deg", 0);
                    if let Some(key) = theta_breaks(*theta1_rad, false) {
                        return Err(err(
                            line,
                            format!(
                                "phase `{name}`: release θ1 {:.1}° is beyond the safety limit {key}",
                                deg(*theta1_rad)
                            ),
                        ));
                    }
                    let v = min_jerk_peak_velocity(*theta1_rad, *move_s);
                    if v > v_max {
                        return Err(err(
                            line,
                            format!(
                                "phase `{name}`: the {move_s} s move to {:.1}° {}",
                                deg(*theta1_rad),
                                speed(v)
                            ),
                        ));
                    }
                }
                Motion::Forced { sines, .. } => {
                    for (i, s) in sines.iter().enumerate() {
                        let line = line_of("amplitude_deg", i);
                        if let Some(key) = theta_breaks(s.amplitude_rad, true) {
                            return Err(err(line, format!(
                                "phase `{name}` sine {}: amplitude ±{:.1}° is beyond the safety limit {key}",
                                i + 1, deg(s.amplitude_rad.abs()))));
                        }
                        let v = s.amplitude_rad.abs() * std::f64::consts::TAU * s.frequency_hz;
                        if v > v_max {
                            return Err(err(
                                line,
                                format!(
                                    "phase `{name}` sine {}: {:.1}° at {} Hz {}",
                                    i + 1,
                                    deg(s.amplitude_rad),
                                    s.frequency_hz,
                                    speed(v)
                                ),
                            ));
                        }
                    }
                }
                Motion::Chirp { chirp } => {
                    let line = line_of("amplitude_deg", 0);
                    if let Some(key) = theta_breaks(chirp.amplitude_rad, true) {
                        return Err(err(line, format!(
                            "phase `{name}` chirp: amplitude ±{:.1}° is beyond the safety limit {key}",
                            deg(chirp.amplitude_rad.abs()))));
                    }
                    let f = chirp.start_hz.max(chirp.end_hz);
                    let v = chirp.amplitude_rad.abs() * std::f64::consts::TAU * f;
                    if v > v_max {
                        return Err(err(
                            line,
                            format!(
                                "phase `{name}` chirp: {:.1}° up to {f} Hz {}",
                                deg(chirp.amplitude_rad),
                                speed(v)
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// Line of the `nth` occurrence of `key =` at or after line `from` (a
/// phase's values are written below its `name`); spans are not kept past
/// parsing, and this finds the line a motion check names.
fn find_key_line(text: &str, from: usize, key: &str, nth: usize) -> Option<usize> {
    let mut seen = 0;
    for (i, line) in text.lines().enumerate().skip(from.saturating_sub(1)) {
        if i + 1 > from && line.trim_start().starts_with("[[phase]]") {
            return None;
        }
        let mut rest = line;
        while let Some(at) = rest.find(key) {
            let after = rest[at + key.len()..].trim_start();
            let before_ok = at == 0
                || !rest.as_bytes()[at - 1].is_ascii_alphanumeric()
                    && rest.as_bytes()[at - 1] != b'_';
            if before_ok && after.starts_with('=') {
                if seen == nth {
                    return Some(i + 1);
                }
                seen += 1;
            }
            rest = &rest[at + key.len()..];
        }
    }
    None
}

const KINDS: &str = "rest, static, free-swing, forced";

fn parse_phase(cx: &Ctx<'_>, p: &PhaseToml) -> Result<PlanPhase, PlanError> {
    let name = p.name.get_ref().trim().to_string();
    if name.is_empty() {
        return Err(cx.err(p.name.span(), "phase name must not be empty"));
    }
    let kind = p.kind.get_ref().as_str();
    // Which optional keys each kind takes; any other is refused, naming it.
    let given: [(&str, Option<Range<usize>>); 11] = [
        ("duration_s", p.duration_s.as_ref().map(Spanned::span)),
        ("poses", p.poses.as_ref().map(Spanned::span)),
        ("move_s", p.move_s.as_ref().map(Spanned::span)),
        ("settle_s", p.settle_s.as_ref().map(Spanned::span)),
        ("theta1_deg", p.theta1_deg.as_ref().map(Spanned::span)),
        ("psi_deg", p.psi_deg.as_ref().map(Spanned::span)),
        ("hold_s", p.hold_s.as_ref().map(Spanned::span)),
        ("swing_s", p.swing_s.as_ref().map(Spanned::span)),
        ("sines", p.sines.as_ref().map(Spanned::span)),
        ("chirp", p.chirp.as_ref().map(Spanned::span)),
        ("ramp_periods", p.ramp_periods.as_ref().map(Spanned::span)),
    ];
    let allowed: &[&str] = match kind {
        "rest" => &["duration_s"],
        "static" => &["poses", "move_s", "settle_s"],
        "free-swing" => &["theta1_deg", "psi_deg", "move_s", "hold_s", "swing_s"],
        "forced" => &["sines", "chirp", "ramp_periods"],
        other => {
            return Err(cx.err(
                p.kind.span(),
                format!("phase `{name}`: unknown kind `{other}`; kinds are {KINDS}"),
            ))
        }
    };
    for (key, span) in &given {
        if let Some(span) = span {
            if !allowed.contains(key) {
                return Err(cx.err(
                    span.clone(),
                    format!(
                        "phase `{name}`: key `{key}` does not belong to a {kind} phase (it takes {})",
                        allowed.join(", ")
                    ),
                ));
            }
        }
    }
    let need = |v: &Option<Spanned<f64>>, key: &str| -> Result<Spanned<f64>, PlanError> {
        v.clone().ok_or_else(|| {
            cx.err(
                p.kind.span(),
                format!("phase `{name}`: a {kind} phase needs `{key}`"),
            )
        })
    };
    let motion = match kind {
        "rest" => Motion::Rest {
            duration_s: cx.duration(&need(&p.duration_s, "duration_s")?, "duration_s", true)?,
        },
        "static" => {
            let poses_t = p.poses.as_ref().ok_or_else(|| {
                cx.err(
                    p.kind.span(),
                    format!("phase `{name}`: a static phase needs `poses`"),
                )
            })?;
            if poses_t.get_ref().is_empty() {
                return Err(cx.err(poses_t.span(), format!("phase `{name}`: `poses` is empty")));
            }
            let mut poses = Vec::new();
            for pose in poses_t.get_ref() {
                poses.push(Pose {
                    theta1_rad: cx.finite(&pose.theta1_deg, "theta1_deg")?.to_radians(),
                    hold_s: cx.duration(&pose.hold_s, "hold_s", true)?,
                });
            }
            Motion::Static {
                move_s: match &p.move_s {
                    Some(v) => cx.duration(v, "move_s", true)?,
                    None => 1.0,
                },
                settle_s: match &p.settle_s {
                    Some(v) => cx.duration(v, "settle_s", false)?,
                    None => 0.5,
                },
                poses,
            }
        }
        "free-swing" => Motion::FreeSwing {
            theta1_rad: {
                let theta1_rad = cx
                    .finite(&need(&p.theta1_deg, "theta1_deg")?, "theta1_deg")?
                    .to_radians();
                if let Some(v) = &p.psi_deg {
                    if cx.finite(v, "psi_deg")? != 0.0 {
                        return Err(cx.err(
                            v.span(),
                            format!(
                                "phase `{name}`: psi_deg = {}: a hip drive holds θ1 only, the knee hangs \
                                 until release (ψ = −θ1); give 0 or leave the key out",
                                v.get_ref()
                            ),
                        ));
                    }
                }
                theta1_rad
            },
            move_s: match &p.move_s {
                Some(v) => cx.duration(v, "move_s", true)?,
                None => 1.0,
            },
            hold_s: match &p.hold_s {
                Some(v) => cx.duration(v, "hold_s", false)?,
                None => 1.0,
            },
            swing_s: cx.duration(&need(&p.swing_s, "swing_s")?, "swing_s", true)?,
        },
        _ => {
            let ramp_periods = match &p.ramp_periods {
                Some(v) => {
                    let x = cx.finite(v, "ramp_periods")?;
                    if x < 0.0 {
                        return Err(cx.err(v.span(), format!("ramp_periods = {x}: must be ≥ 0")));
                    }
                    x
                }
                None => 1.0,
            };
            match (&p.sines, &p.chirp) {
                (Some(_), Some(c)) => {
                    return Err(cx.err(
                        c.span(),
                        format!(
                            "phase `{name}`: a forced phase has `sines` or a `chirp`, not both"
                        ),
                    ))
                }
                (None, None) => {
                    return Err(cx.err(
                        p.kind.span(),
                        format!("phase `{name}`: a forced phase needs `sines` or a `chirp`"),
                    ))
                }
                (Some(list), None) => {
                    if list.get_ref().is_empty() {
                        return Err(
                            cx.err(list.span(), format!("phase `{name}`: `sines` is empty"))
                        );
                    }
                    let mut sines = Vec::new();
                    for s in list.get_ref() {
                        let sine = Sine {
                            frequency_hz: cx.positive(&s.frequency_hz, "frequency_hz")?,
                            amplitude_rad: cx
                                .finite(&s.amplitude_deg, "amplitude_deg")?
                                .to_radians(),
                            duration_s: cx.duration(&s.duration_s, "duration_s", true)?,
                        };
                        let ramp_s = ramp_periods / sine.frequency_hz;
                        if sine.duration_s <= ramp_s {
                            return Err(cx.err(
                                s.duration_s.span(),
                                format!(
                                    "duration_s = {}: must be longer than the ramp ({ramp_periods} periods = {ramp_s} s at {} Hz)",
                                    sine.duration_s, sine.frequency_hz
                                ),
                            ));
                        }
                        sines.push(sine);
                    }
                    Motion::Forced {
                        sines,
                        ramp_periods,
                    }
                }
                (None, Some(c)) => {
                    let c = c.get_ref();
                    let chirp = Chirp {
                        start_hz: cx.positive(&c.start_hz, "start_hz")?,
                        end_hz: cx.positive(&c.end_hz, "end_hz")?,
                        amplitude_rad: cx.finite(&c.amplitude_deg, "amplitude_deg")?.to_radians(),
                        duration_s: cx.duration(&c.duration_s, "duration_s", true)?,
                    };
                    Motion::Chirp { chirp }
                }
            }
        }
    };
    let mut measurements = Vec::new();
    for m in &p.measurement {
        measurements.push(parse_measurement(cx, m)?);
    }
    Ok(PlanPhase {
        name,
        motion,
        measurements,
        line: cx.line(p.name.span()),
    })
}

/// A requirement id: letters, digits and dashes, starting with a letter,
/// at least one dash (`REQ-ACC-003`).
fn id_ok(id: &str) -> bool {
    id.starts_with(|c: char| c.is_ascii_uppercase())
        && id.contains('-')
        && !id.ends_with('-')
        && !id.contains("--")
        && id.chars().all(|c| {
            c.is_ascii_uppercase() || c.is_ascii_digit() || c == '-' || c == '.' || c == '_'
        })
}

fn parse_measurement(cx: &Ctx<'_>, m: &MeasurementToml) -> Result<MeasurementSpec, PlanError> {
    let id = m.id.get_ref().clone();
    if !id_ok(&id) {
        return Err(cx.err(
            m.id.span(),
            format!("measurement id `{id}`: a requirement id is upper-case letters, digits and dashes, e.g. REQ-ACC-003"),
        ));
    }
    let quantity = Quantity::parse(m.what.get_ref()).ok_or_else(|| {
        cx.err(
            m.what.span(),
            format!(
                "measurement {id}: unknown `what = \"{}\"`; known: {}",
                m.what.get_ref(),
                Quantity::NAMES
            ),
        )
    })?;
    let what = What::new(
        quantity,
        m.filter.as_ref().map(|f| (f.get_ref().as_str(), f.span())),
        m.aligned,
    )
    .map_err(|(span, msg)| {
        cx.err(
            span.unwrap_or_else(|| m.what.span()),
            format!("measurement {id}: {msg}"),
        )
    })?;
    let units = Units::parse(m.units.get_ref(), quantity)
        .map_err(|msg| cx.err(m.units.span(), format!("measurement {id}: {msg}")))?;
    let comparison = Comparison::parse(m.comparison.get_ref()).ok_or_else(|| {
        cx.err(
            m.comparison.span(),
            format!(
                "measurement {id}: unknown comparison `{}`; known: {}",
                m.comparison.get_ref(),
                Comparison::NAMES
            ),
        )
    })?;
    let bound = |v: &Option<Spanned<f64>>| v.as_ref().map(|s| (*s.get_ref(), s.span()));
    let limit = Limit::new(
        comparison,
        bound(&m.low),
        bound(&m.high),
        bound(&m.marginal_low),
        bound(&m.marginal_high),
        quantity.range_in(units),
    )
    .map_err(|(span, msg)| {
        cx.err(
            span.unwrap_or_else(|| m.comparison.span()),
            format!("measurement {id}: {msg}"),
        )
    })?;
    Ok(MeasurementSpec {
        id,
        what,
        units,
        limit,
        description: m.description.clone(),
        line: cx.line(m.id.span()),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"[plan]
name = "t"

[[phase]]
name = "rest"
kind = "rest"
duration_s = 2

[[phase.measurement]]
id = "REQ-DQ-001"
what = "lost-fraction"
units = "1"
comparison = "LE"
high = 0.001

[[phase]]
name = "swing"
kind = "free-swing"
theta1_deg = 30
swing_s = 3

[[phase.measurement]]
id = "REQ-ACC-001"
what = "knee-rms"
units = "rad"
comparison = "LE"
high = 0.02
"#;

    #[test]
    fn minimal_plan_parses() {
        let p = Plan::parse(MINIMAL, "m.toml").unwrap();
        assert_eq!(p.phases.len(), 2);
        assert_eq!(p.phases[1].line, 17);
        assert_eq!(p.phases[1].measurements[0].line, 23);
        assert!((p.duration_s() - 7.0).abs() < 1e-12);
    }

    fn line_of(text: &str) -> (usize, String) {
        let e = Plan::parse(text, "m.toml").unwrap_err();
        (e.line, e.to_string())
    }

    #[test]
    fn errors_name_their_line() {
        let (l, e) = line_of(&MINIMAL.replace("swing_s = 3", "swing_s = 3\nswng = 1"));
        assert_eq!(l, 21, "{e}");
        assert!(e.contains("swng"), "{e}");
        let (l, e) = line_of(&MINIMAL.replace("high = 0.02", "high = nan"));
        assert_eq!(l, 27, "{e}");
        let (l, e) = line_of(&MINIMAL.replace("high = 0.001", "high = -0.1"));
        assert_eq!(l, 14, "{e}");
        let (l, e) = line_of(&MINIMAL.replace("duration_s = 2", "duration_s = 2\nswing_s = 1"));
        assert_eq!(l, 8, "{e}");
        assert!(e.contains("does not belong"), "{e}");
        let (l, e) = line_of(&MINIMAL.replace("\"REQ-ACC-001\"", "\"REQ-DQ-001\""));
        assert_eq!(l, 23, "{e}");
    }

    #[test]
    fn motion_beyond_limits_names_the_line() {
        let text = MINIMAL.replace("theta1_deg = 30", "theta1_deg = 80");
        let p = Plan::parse(&text, "m.toml").unwrap();
        let e = p
            .check_motion(&text, &SafetyLimits::default(), "nominal")
            .unwrap_err();
        assert_eq!(e.line, 19, "{e}");
        assert!(
            e.to_string().contains("refused before anything moves"),
            "{e}"
        );
        let p = Plan::parse(MINIMAL, "m.toml").unwrap();
        p.check_motion(MINIMAL, &SafetyLimits::default(), "nominal")
            .unwrap();
    }

    #[test]
    fn a_knee_measurement_before_any_rest_is_refused() {
        let text = MINIMAL.replace(
            "[[phase]]\nname = \"rest\"\nkind = \"rest\"\nduration_s = 2\n",
            "[[phase]]\nname = \"rest\"\nkind = \"static\"\nposes = [{ theta1_deg = 10, hold_s = 1 }]\n",
        );
        let (l, e) = line_of(&text);
        assert_eq!(l, 24, "{e}");
    }
}
