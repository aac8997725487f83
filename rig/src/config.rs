//! The rig file (TOML): geometry and sites as the issue pins them, plus
//! optional `[dynamics]` (simulated rigs), `[estimator]` (validity thresholds)
//! and `[safety]` (the hip drive's software limits, [`crate::drive::SafetyLimits`];
//! defaults when absent).
//!
//! Untrusted input: every key of `[geometry]` and `[sites]` is required, any
//! unknown key or section is an error, and every error names the file, the key
//! and its line.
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
    dynamics: Option<DynamicsSpec>,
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
        let g = &file.geometry;
        let s = &file.sites;
        let geometry = Geometry::new(
            *g.upper_length.get_ref(),
            *g.lower_length.get_ref(),
            *s.s1.get_ref(),
            *s.s2.get_ref(),
            *s.s3.get_ref(),
            *s.s4.get_ref(),
        )
        .map_err(|e| {
            let key = match &e {
                GeometryError::NotPositive { field, .. } | GeometryError::OffBar { field, .. } => {
                    *field
                }
                GeometryError::EqualSites { far, .. } => *far,
            };
            let span = match key {
                "geometry.upper_length" => g.upper_length.span(),
                "geometry.lower_length" => g.lower_length.span(),
                "sites.s1" => s.s1.span(),
                "sites.s2" => s.s2.span(),
                "sites.s3" => s.s3.span(),
                _ => s.s4.span(),
            };
            anyhow!("rig file {origin}, line {}, key {key}: {e}", line_of(span))
        })?;
        let mut estimator = EstimatorConfig::default();
        if let Some(est) = &file.estimator {
            let set = |value: &Option<Spanned<f64>>, key: &str, min_ok: f64, target: &mut f64| {
                if let Some(v) = value {
                    let x = *v.get_ref();
                    if !(x.is_finite() && x >= min_ok) {
                        return Err(anyhow!(
                            "rig file {origin}, line {}, key estimator.{key}: {x} must be a finite number ≥ {min_ok}",
                            line_of(v.span())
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
        }
        let mut safety = SafetyLimits::default();
        if let Some(sf) = &file.safety {
            for (key, v) in [
                ("theta1_min_rad", &sf.theta1_min_rad),
                ("theta1_max_rad", &sf.theta1_max_rad),
                ("hip_velocity_max_radps", &sf.hip_velocity_max_radps),
                ("torque_max_nm", &sf.torque_max_nm),
            ] {
                if let Some(v) = v {
                    safety.set(key, *v.get_ref()).map_err(|e| {
                        anyhow!("rig file {origin}, line {}, key {e}", line_of(v.span()))
                    })?;
                }
            }
        }
        let dynamics = file.dynamics.unwrap_or_default();
        // Check the dynamics now so a bad value is reported against the rig file.
        dynamics
            .resolve(&geometry)
            .map_err(|e| anyhow!("rig file {origin}, section [dynamics]: {e}"))?;
        Ok(Self {
            geometry,
            dynamics,
            estimator,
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
    }

    #[test]
    fn syntax_error_names_line() {
        let text = NOMINAL_RIG_TOML.replace("s3 = 0.10", "s3 = = 0.10");
        let e = format!("{:#}", RigConfig::parse(&text, "r.toml").unwrap_err());
        assert!(e.contains("r.toml") && e.contains("line 8"), "{e}");
    }
}
