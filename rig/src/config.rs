//! The rig file (TOML): geometry and sites as the issue pins them, plus
//! optional `[dynamics]` (simulated rigs), `[estimator]` (validity thresholds)
//! and `[safety]` (the hip drive's software limits, [`crate::drive::SafetyLimits`];
//! defaults when absent).
//!
//! Untrusted input: every key of `[geometry]` and `[sites]` is required, any
//! unknown key or section is an error, and every error names the file, the key
//! as the user wrote it and its line. Values must be physical: bars
//! [`LENGTH_RANGE_M`], the two sites of a bar at least
//! [`MIN_SITE_SEPARATION_M`] apart, masses [`MASS_RANGE_KG`], each inertia
//! positive and no more than a mass on its bar can have about its centre of
//! mass (`I ≤ m·c·(L − c)`), damping [`DAMPING_RANGE_NMS`], dry friction
//! [`COULOMB_RANGE_NM`], the pivot's motion [`BASE_AMPLITUDE_RANGE_M`] and
//! [`BASE_FREQUENCY_RANGE_HZ`]; so the
//! simulation is never handed a rig it cannot integrate, and no error names a
//! value derived from another (a huge `upper_length` is refused as itself).
//!
//! Also the board file of the simulated board ([`load_board`]), read the same
//! way for `rig record --source mock:…` and `rig mock-board`.

use std::path::Path;

use anyhow::{anyhow, Context, Result};
use estimator::{EstimatorConfig, Geometry, GeometryError};
use serde::Deserialize;
use sim::board::line_column;
use sim::{BoardModel, DynamicsSpec};
use toml::Spanned;

use crate::text::num;

/// Bar lengths accepted, m.
pub const LENGTH_RANGE_M: (f64, f64) = (0.05, 5.0);
/// Smallest distance between the two sites of a bar, m (eq. 5 divides by it).
pub const MIN_SITE_SEPARATION_M: f64 = 0.01;
/// Bar masses accepted, kg.
pub const MASS_RANGE_KG: (f64, f64) = (0.001, 100.0);
/// Joint damping accepted, N·m·s/rad.
pub const DAMPING_RANGE_NMS: (f64, f64) = (0.0, 10.0);
/// Joint dry friction accepted, N·m.
pub const COULOMB_RANGE_NM: (f64, f64) = (0.0, 10.0);
/// Regularisation velocity of the dry friction accepted, rad/s.
pub const COULOMB_VELOCITY_RANGE_RADPS: (f64, f64) = (1e-6, 100.0);
/// Amplitude of the pivot's prescribed motion accepted, m.
pub const BASE_AMPLITUDE_RANGE_M: (f64, f64) = (-1.0, 1.0);
/// Frequency of the pivot's prescribed motion accepted, Hz.
pub const BASE_FREQUENCY_RANGE_HZ: (f64, f64) = (0.0, 100.0);
/// Phase of the pivot's prescribed motion accepted, rad.
pub const BASE_PHASE_RANGE_RAD: (f64, f64) = (-100.0, 100.0);
/// Largest |channel value| of a physical accelerometer reading unless the
/// rig file's `[estimator] max_abs_accel_mps2` says otherwise: 50 g, m/s².
pub const DEFAULT_MAX_ABS_ACCEL_MPS2: f64 = 50.0 * 9.80665;
/// Mass of a bar the rig file does not give, kg (the simulation's default).
const DEFAULT_MASS_KG: f64 = 1.0;
use crate::drive::SafetyLimits;

/// The nominal rig file, written into recordings made without `--rig`.
pub const NOMINAL_RIG_TOML: &str = "\
[geometry]
upper_length = 0.40   # m, hip pivot to knee
lower_length = 0.40   # m, knee to the lower bar's end

[sites]               # m, distance from the knee along the bar (ICD section 2)
s1 = 0.10             # lower bar, near: ch1 tangential, ch3 radial
s2 = 0.30             # lower bar, far:  ch2, ch4
s3 = 0.10             # upper bar, near: ch5, ch7
s4 = 0.30             # upper bar, far:  ch6, ch8
";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFileToml {
    geometry: GeometryToml,
    sites: SitesToml,
    #[serde(default)]
    dynamics: Option<DynamicsToml>,
    #[serde(default)]
    estimator: Option<EstimatorToml>,
    #[serde(default)]
    safety: Option<SafetyToml>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SafetyToml {
    theta1_min_rad: Option<Spanned<f64>>,
    theta1_max_rad: Option<Spanned<f64>>,
    hip_velocity_max_radps: Option<Spanned<f64>>,
    torque_max_nm: Option<Spanned<f64>>,
    sample_timeout_s: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GeometryToml {
    upper_length: Spanned<f64>,
    lower_length: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SitesToml {
    s1: Spanned<f64>,
    s2: Spanned<f64>,
    s3: Spanned<f64>,
    s4: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EstimatorToml {
    /// m/s²
    min_specific_force: Option<Spanned<f64>>,
    /// m/s²
    length_tolerance: Option<Spanned<f64>>,
    /// fraction
    length_tolerance_rel: Option<Spanned<f64>>,
    /// m/s²
    max_abs_accel_mps2: Option<Spanned<f64>>,
}

/// `[dynamics]` as written, with where each value is (the keys of
/// [`DynamicsSpec`]).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DynamicsToml {
    upper_mass_kg: Option<Spanned<f64>>,
    lower_mass_kg: Option<Spanned<f64>>,
    upper_com_m: Option<Spanned<f64>>,
    lower_com_m: Option<Spanned<f64>>,
    upper_inertia_kgm2: Option<Spanned<f64>>,
    lower_inertia_kgm2: Option<Spanned<f64>>,
    hip_damping_nms: Option<Spanned<f64>>,
    knee_damping_nms: Option<Spanned<f64>>,
    hip_coulomb_nm: Option<Spanned<f64>>,
    knee_coulomb_nm: Option<Spanned<f64>>,
    coulomb_velocity_radps: Option<Spanned<f64>>,
    base: Option<BaseToml>,
}

/// `[dynamics.base]` as written (the keys of [`sim::dynamics::BaseExcitation`]).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct BaseToml {
    x_amplitude_m: Option<Spanned<f64>>,
    x_frequency_hz: Option<Spanned<f64>>,
    x_phase_rad: Option<Spanned<f64>>,
    y_amplitude_m: Option<Spanned<f64>>,
    y_frequency_hz: Option<Spanned<f64>>,
    y_phase_rad: Option<Spanned<f64>>,
}

impl DynamicsToml {
    fn spec(&self) -> DynamicsSpec {
        let v = |x: &Option<Spanned<f64>>| x.as_ref().map(|s| *s.get_ref());
        DynamicsSpec {
            upper_mass_kg: v(&self.upper_mass_kg),
            lower_mass_kg: v(&self.lower_mass_kg),
            upper_com_m: v(&self.upper_com_m),
            lower_com_m: v(&self.lower_com_m),
            upper_inertia_kgm2: v(&self.upper_inertia_kgm2),
            lower_inertia_kgm2: v(&self.lower_inertia_kgm2),
            hip_damping_nms: v(&self.hip_damping_nms),
            knee_damping_nms: v(&self.knee_damping_nms),
            hip_coulomb_nm: v(&self.hip_coulomb_nm),
            knee_coulomb_nm: v(&self.knee_coulomb_nm),
            coulomb_velocity_radps: v(&self.coulomb_velocity_radps),
            base: self.base.as_ref().map(|b| {
                let z = |x: &Option<Spanned<f64>>| v(x).unwrap_or(0.0);
                sim::dynamics::BaseExcitation {
                    x_amplitude_m: z(&b.x_amplitude_m),
                    x_frequency_hz: z(&b.x_frequency_hz),
                    x_phase_rad: z(&b.x_phase_rad),
                    y_amplitude_m: z(&b.y_amplitude_m),
                    y_frequency_hz: z(&b.y_frequency_hz),
                    y_phase_rad: z(&b.y_phase_rad),
                }
            }),
        }
    }
}

/// A parsed, validated rig file.
#[derive(Debug, Clone)]
pub struct RigConfig {
    /// Validated geometry.
    pub geometry: Geometry,
    /// `[dynamics]` as written (resolved against the geometry by the mock).
    pub dynamics: DynamicsSpec,
    /// Validity thresholds.
    pub estimator: EstimatorConfig,
    /// Largest |channel value| of a physical reading, m/s² (`[estimator]
    /// max_abs_accel_mps2`): a CSV value beyond it is refused.
    pub max_abs_accel_mps2: f64,
    /// The hip drive's software limits (`[safety]`, defaults when absent).
    pub safety: SafetyLimits,
    /// The file's text, stored verbatim in recordings.
    pub text: String,
    /// Where it came from (a path, or `nominal`).
    pub origin: String,
}

impl RigConfig {
    /// The nominal rig (no `--rig`).
    pub fn nominal() -> Self {
        // The nominal text is a constant of this crate; a test proves it parses.
        Self::parse(NOMINAL_RIG_TOML, "nominal rig").unwrap_or_else(|_| Self {
            geometry: Geometry::nominal(),
            dynamics: DynamicsSpec::default(),
            estimator: EstimatorConfig::default(),
            max_abs_accel_mps2: DEFAULT_MAX_ABS_ACCEL_MPS2,
            safety: SafetyLimits::default(),
            text: NOMINAL_RIG_TOML.to_string(),
            origin: "nominal rig".into(),
        })
    }

    /// Read and validate a rig file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read rig file {}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parse and validate rig-file text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let file: RigFileToml = toml::from_str(text)
            .map_err(|e| anyhow!("rig file {origin}: {}", e.to_string().trim_end()))?;
        let line_of = |span: std::ops::Range<usize>| line_column(text, span.start).0;
        let at = |v: &Spanned<f64>, key: &str| {
            format!("rig file {origin}, line {}, key {key}", line_of(v.span()))
        };
        let g = &file.geometry;
        let s = &file.sites;
        for (key, v) in [
            ("geometry.upper_length", &g.upper_length),
            ("geometry.lower_length", &g.lower_length),
        ] {
            in_range(at(v, key), *v.get_ref(), LENGTH_RANGE_M, "m", "a bar")?;
        }
        let geometry = Geometry::new(
            *g.upper_length.get_ref(),
            *g.lower_length.get_ref(),
            *s.s1.get_ref(),
            *s.s2.get_ref(),
            *s.s3.get_ref(),
            *s.s4.get_ref(),
        )
        .map_err(|e| {
            let (key, why) = match &e {
                GeometryError::NotPositive { field, value } => (
                    *field,
                    format!(
                        "{} m: must be a finite number greater than zero",
                        num(*value)
                    ),
                ),
                GeometryError::OffBar {
                    field,
                    value,
                    bar_field,
                    bar_length,
                } => (
                    *field,
                    format!(
                        "{} m lies beyond the bar ({bar_field} = {} m)",
                        num(*value),
                        num(*bar_length)
                    ),
                ),
                GeometryError::EqualSites { near, far, value } => (
                    *far,
                    format!(
                        "{near} and {far} are both {} m: the two sites of a bar must differ \
                         (eq. 5 divides by their difference)",
                        num(*value)
                    ),
                ),
            };
            anyhow!("{}: {why}", at(site_or_length(g, s, key), key))
        })?;
        for (near, far, nk, fk) in [
            (&s.s1, &s.s2, "sites.s1", "sites.s2"),
            (&s.s3, &s.s4, "sites.s3", "sites.s4"),
        ] {
            let gap = (near.get_ref() - far.get_ref()).abs();
            if gap < MIN_SITE_SEPARATION_M {
                return Err(anyhow!(
                    "{}: {} m is {} m from {nk} = {} m: the two sites of a bar must be at least \
                     {} m apart (eq. 5 divides by their difference)",
                    at(far, fk),
                    num(*far.get_ref()),
                    num(gap),
                    num(*near.get_ref()),
                    num(MIN_SITE_SEPARATION_M)
                ));
            }
        }
        let mut estimator = EstimatorConfig::default();
        let mut max_abs_accel_mps2 = DEFAULT_MAX_ABS_ACCEL_MPS2;
        if let Some(est) = &file.estimator {
            let set = |value: &Option<Spanned<f64>>, key: &str, min_ok: f64, target: &mut f64| {
                if let Some(v) = value {
                    let x = *v.get_ref();
                    if !(x.is_finite() && x >= min_ok) {
                        return Err(anyhow!(
                            "{}: {} must be a finite number ≥ {}",
                            at(v, &format!("estimator.{key}")),
                            num(x),
                            num(min_ok)
                        ));
                    }
                    *target = x;
                }
                Ok(())
            };
            set(
                &est.min_specific_force,
                "min_specific_force",
                0.0,
                &mut estimator.min_specific_force_mps2,
            )?;
            set(
                &est.length_tolerance,
                "length_tolerance",
                0.0,
                &mut estimator.length_tolerance_mps2,
            )?;
            set(
                &est.length_tolerance_rel,
                "length_tolerance_rel",
                0.0,
                &mut estimator.length_tolerance_rel,
            )?;
            if let Some(v) = &est.max_abs_accel_mps2 {
                let x = *v.get_ref();
                if !(x.is_finite() && x > 0.0) {
                    return Err(anyhow!(
                        "{}: {} m/s² must be a finite number greater than zero",
                        at(v, "estimator.max_abs_accel_mps2"),
                        num(x)
                    ));
                }
                max_abs_accel_mps2 = x;
            }
        }
        let mut safety = SafetyLimits::default();
        if let Some(sf) = &file.safety {
            for (key, v) in [
                ("theta1_min_rad", &sf.theta1_min_rad),
                ("theta1_max_rad", &sf.theta1_max_rad),
                ("hip_velocity_max_radps", &sf.hip_velocity_max_radps),
                ("torque_max_nm", &sf.torque_max_nm),
                ("sample_timeout_s", &sf.sample_timeout_s),
            ] {
                if let Some(v) = v {
                    safety.set(key, *v.get_ref()).map_err(|e| {
                        anyhow!("rig file {origin}, line {}, key {e}", line_of(v.span()))
                    })?;
                }
            }
        }
        let dynamics_toml = file.dynamics.unwrap_or_default();
        check_dynamics(&dynamics_toml, &geometry, &at)?;
        let dynamics = dynamics_toml.spec();
        // The simulation's own check, against the rig file too.
        dynamics
            .resolve(&geometry)
            .map_err(|e| anyhow!("rig file {origin}, section [dynamics]: {e}"))?;
        Ok(Self {
            geometry,
            dynamics,
            estimator,
            max_abs_accel_mps2,
            safety,
            text: text.to_string(),
            origin: origin.to_string(),
        })
    }

    /// `--rig FILE` if given, else the nominal rig.
    pub fn load_or_nominal(path: Option<&Path>) -> Result<Self> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(Self::nominal()),
        }
    }
}

/// The spanned value of a geometry or site key.
fn site_or_length<'a>(g: &'a GeometryToml, s: &'a SitesToml, key: &str) -> &'a Spanned<f64> {
    match key {
        "geometry.upper_length" => &g.upper_length,
        "geometry.lower_length" => &g.lower_length,
        "sites.s1" => &s.s1,
        "sites.s2" => &s.s2,
        "sites.s3" => &s.s3,
        _ => &s.s4,
    }
}

/// `value` within `range` (in `unit`), or an error `at` naming it.
fn in_range(at: String, value: f64, range: (f64, f64), unit: &str, what: &str) -> Result<()> {
    if value.is_finite() && value >= range.0 && value <= range.1 {
        Ok(())
    } else {
        Err(anyhow!(
            "{at}: {} {unit} is not physical for {what}: must be from {} to {} {unit}",
            num(value),
            num(range.0),
            num(range.1)
        ))
    }
}

/// A `[dynamics]` key held to a range: key, range, unit, what it is.
type Bounded = (&'static str, (f64, f64), &'static str, &'static str);

/// The `[dynamics]` keys that are held to a plain range.
#[rustfmt::skip]
const BOUNDED: [Bounded; 11] = [
    ("dynamics.hip_damping_nms", DAMPING_RANGE_NMS, "N·m·s/rad", "a joint's damping"),
    ("dynamics.knee_damping_nms", DAMPING_RANGE_NMS, "N·m·s/rad", "a joint's damping"),
    ("dynamics.hip_coulomb_nm", COULOMB_RANGE_NM, "N·m", "a joint's dry friction"),
    ("dynamics.knee_coulomb_nm", COULOMB_RANGE_NM, "N·m", "a joint's dry friction"),
    ("dynamics.coulomb_velocity_radps", COULOMB_VELOCITY_RANGE_RADPS, "rad/s", "ω_ε"),
    ("dynamics.base.x_amplitude_m", BASE_AMPLITUDE_RANGE_M, "m", "the pivot's motion"),
    ("dynamics.base.y_amplitude_m", BASE_AMPLITUDE_RANGE_M, "m", "the pivot's motion"),
    ("dynamics.base.x_frequency_hz", BASE_FREQUENCY_RANGE_HZ, "Hz", "the pivot's motion"),
    ("dynamics.base.y_frequency_hz", BASE_FREQUENCY_RANGE_HZ, "Hz", "the pivot's motion"),
    ("dynamics.base.x_phase_rad", BASE_PHASE_RANGE_RAD, "rad", "a phase"),
    ("dynamics.base.y_phase_rad", BASE_PHASE_RANGE_RAD, "rad", "a phase"),
];

/// The value written for a key of [`BOUNDED`], if any.
fn bounded_value<'a>(d: &'a DynamicsToml, key: &str) -> Option<&'a Spanned<f64>> {
    let base = d.base.as_ref();
    let v = match key {
        "dynamics.hip_damping_nms" => &d.hip_damping_nms,
        "dynamics.knee_damping_nms" => &d.knee_damping_nms,
        "dynamics.hip_coulomb_nm" => &d.hip_coulomb_nm,
        "dynamics.knee_coulomb_nm" => &d.knee_coulomb_nm,
        "dynamics.coulomb_velocity_radps" => &d.coulomb_velocity_radps,
        _ => {
            let b = base?;
            match key {
                "dynamics.base.x_amplitude_m" => &b.x_amplitude_m,
                "dynamics.base.y_amplitude_m" => &b.y_amplitude_m,
                "dynamics.base.x_frequency_hz" => &b.x_frequency_hz,
                "dynamics.base.y_frequency_hz" => &b.y_frequency_hz,
                "dynamics.base.x_phase_rad" => &b.x_phase_rad,
                _ => &b.y_phase_rad,
            }
        }
    };
    v.as_ref()
}

/// The physical bounds of `[dynamics]`, each error naming the key written
/// (a default the file did not give is never named).
fn check_dynamics(
    d: &DynamicsToml,
    geometry: &Geometry,
    at: &dyn Fn(&Spanned<f64>, &str) -> String,
) -> Result<()> {
    let bars = [
        (
            "upper",
            geometry.upper_length_m(),
            "geometry.upper_length",
            &d.upper_mass_kg,
            &d.upper_com_m,
            &d.upper_inertia_kgm2,
        ),
        (
            "lower",
            geometry.lower_length_m(),
            "geometry.lower_length",
            &d.lower_mass_kg,
            &d.lower_com_m,
            &d.lower_inertia_kgm2,
        ),
    ];
    for (bar, length, length_key, mass, com, inertia) in bars {
        let mass_key = format!("dynamics.{bar}_mass_kg");
        let com_key = format!("dynamics.{bar}_com_m");
        let inertia_key = format!("dynamics.{bar}_inertia_kgm2");
        if let Some(m) = mass {
            in_range(
                at(m, &mass_key),
                *m.get_ref(),
                MASS_RANGE_KG,
                "kg",
                "a bar's mass",
            )?;
        }
        if let Some(c) = com {
            let x = *c.get_ref();
            if !(x.is_finite() && (0.0..=length).contains(&x)) {
                return Err(anyhow!(
                    "{}: {} m: the centre of mass must lie on its bar, from 0 to {length_key} = \
                     {} m (measured from the proximal joint)",
                    at(c, &com_key),
                    num(x),
                    num(length)
                ));
            }
        }
        if let Some(i) = inertia {
            let x = *i.get_ref();
            let m = mass.as_ref().map_or(DEFAULT_MASS_KG, |m| *m.get_ref());
            let c = com.as_ref().map_or(0.5 * length, |c| *c.get_ref());
            // Bhatia–Davis: mass on [0, L] with its centre at c has at most
            // m·c·(L − c) about it.
            let most = m * c * (length - c);
            if !(x.is_finite() && x > 0.0 && x <= most) {
                return Err(anyhow!(
                    "{}: {} kg·m² is not a consistent inertia: a bar of {} kg on {length_key} = \
                     {} m with its centre of mass at {} m has between 0 and {} kg·m² about it",
                    at(i, &inertia_key),
                    num(x),
                    num(m),
                    num(length),
                    num(c),
                    num(most)
                ));
            }
        }
    }
    for (key, range, unit, what) in BOUNDED {
        if let Some(v) = bounded_value(d, key) {
            in_range(at(v, key), *v.get_ref(), range, unit, what)?;
        }
    }
    Ok(())
}

/// Reads and checks a board file (TOML): the simulated board's true errors,
/// and the file's text, stored verbatim in recordings.
pub fn load_board(path: &Path) -> Result<(BoardModel, String)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read board file {}", path.display()))?;
    let board = BoardModel::from_toml_str(&text)
        .map_err(|e| anyhow!("board file {}: {e}", path.display()))?;
    Ok((board, text))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nominal_text_parses_to_nominal_geometry() {
        let c = RigConfig::parse(NOMINAL_RIG_TOML, "x").expect("nominal parses");
        assert_eq!(c.geometry, Geometry::nominal());
    }

    #[test]
    fn typo_is_an_error_naming_key_and_line() {
        let text = NOMINAL_RIG_TOML.replace("s4 = 0.30", "s5 = 0.30");
        let e = format!("{:#}", RigConfig::parse(&text, "r.toml").unwrap_err());
        assert!(
            e.contains("r.toml") && e.contains("s5") && e.contains("line 9"),
            "{e}"
        );
    }

    #[test]
    fn missing_key_is_an_error() {
        let text =
            NOMINAL_RIG_TOML.replace("s2 = 0.30             # lower bar, far:  ch2, ch4\n", "");
        let e = format!("{:#}", RigConfig::parse(&text, "r.toml").unwrap_err());
        assert!(e.contains("s2"), "{e}");
    }

    #[test]
    fn equal_and_negative_sites_name_key_and_line() {
        let text = NOMINAL_RIG_TOML.replace("s4 = 0.30", "s4 = 0.10");
        let e = format!("{:#}", RigConfig::parse(&text, "r.toml").unwrap_err());
        assert!(e.contains("sites.s4") && e.contains("line 9"), "{e}");
        let text = NOMINAL_RIG_TOML.replace("s1 = 0.10", "s1 = -0.10");
        let e = format!("{:#}", RigConfig::parse(&text, "r.toml").unwrap_err());
        assert!(e.contains("sites.s1") && e.contains("line 6"), "{e}");
    }

    #[test]
    fn safety_section_sets_limits_and_refuses_bad_keys_by_name_and_line() {
        let c = RigConfig::parse(NOMINAL_RIG_TOML, "x").unwrap();
        assert_eq!(c.safety, SafetyLimits::default());
        let text =
            format!("{NOMINAL_RIG_TOML}\n[safety]\ntheta1_max_rad = 0.5\ntorque_max_nm = 3.0\n");
        let c = RigConfig::parse(&text, "r.toml").unwrap();
        assert_eq!(
            (c.safety.theta1_max_rad, c.safety.torque_max_nm),
            (0.5, 3.0)
        );
        assert_eq!(
            c.safety.theta1_min_rad,
            SafetyLimits::default().theta1_min_rad
        );
        let bad = format!("{NOMINAL_RIG_TOML}\n[safety]\ntheta1_max_rad = 4.0\n");
        let e = format!("{:#}", RigConfig::parse(&bad, "r.toml").unwrap_err());
        assert!(
            e.contains("r.toml") && e.contains("safety.theta1_max_rad") && e.contains("line 12"),
            "{e}"
        );
        let bad = format!("{NOMINAL_RIG_TOML}\n[safety]\ntheta1_max_deg = 40\n");
        let e = format!("{:#}", RigConfig::parse(&bad, "r.toml").unwrap_err());
        assert!(e.contains("theta1_max_deg"), "{e}");
        let bad = format!("{NOMINAL_RIG_TOML}\n[safety]\nhip_velocity_max_radps = -1.0\n");
        let e = format!("{:#}", RigConfig::parse(&bad, "r.toml").unwrap_err());
        assert!(e.contains("safety.hip_velocity_max_radps"), "{e}");
        let text = format!("{NOMINAL_RIG_TOML}\n[safety]\nsample_timeout_s = 0.5\n");
        let c = RigConfig::parse(&text, "r.toml").unwrap();
        assert_eq!(c.safety.sample_timeout_s, 0.5);
        let bad = format!("{NOMINAL_RIG_TOML}\n[safety]\nsample_timeout_s = 5\n");
        let e = format!("{:#}", RigConfig::parse(&bad, "r.toml").unwrap_err());
        assert!(
            e.contains("safety.sample_timeout_s") && e.contains("line 12"),
            "{e}"
        );
    }

    #[test]
    fn syntax_error_names_line() {
        let text = NOMINAL_RIG_TOML.replace("s3 = 0.10", "s3 = = 0.10");
        let e = format!("{:#}", RigConfig::parse(&text, "r.toml").unwrap_err());
        assert!(e.contains("r.toml") && e.contains("line 8"), "{e}");
    }
}
