//! `rig sensitivity` and `rig budget`: the paper's error analysis
//! (Willemsen, Frigo & Boom 1991, eqs. 9–13) along a recorded or CSV motion,
//! on top of `estimator::sensitivity` and `estimator::budget`
//! (docs/error-analysis.md).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use acc8r_proto::RawSample;
use anyhow::{bail, Context, Result};
use estimator::budget::{Budget, ErrorSpec};
use estimator::sensitivity::{self, Perturbation, SensitivitySeries, SOURCE_NAMES};
use estimator::{AccelSample, KneeEstimator};

use crate::cli::{BudgetArgs, SensitivityArgs};
use crate::commands::{raw_samples, recording_rig};
use crate::config::RigConfig;
use crate::input::{self, Whole};
use crate::mcap_read::ReadOptions;
use crate::output::{self, Named};
use crate::recording::RunMeta;
use crate::verdict::Outcome;

/// A motion to analyse: the estimator it is read with and its samples.
struct Motion {
    name: String,
    rig_note: String,
    estimator: KneeEstimator,
    samples: Vec<AccelSample>,
}

/// The samples of a CSV (`a1`…`a8`, m/s²) or a recording (nominal scale),
/// with the rig the estimator uses (`--rig`, else the recording's own).
fn load_motion(path: &Path, rig_path: Option<&Path>) -> Result<Motion> {
    let name = path.display().to_string();
    // These commands have no --recover: a damaged file is refused, and the
    // refusal does not advise a flag they lack.
    let options = ReadOptions {
        recover: false,
        offers_recover: false,
    };
    match input::whole(path, options)? {
        Whole::Csv(run) => {
            let rig = RigConfig::load_or_nominal(rig_path)?;
            Ok(Motion {
                name,
                rig_note: rig.origin.clone(),
                estimator: KneeEstimator::new(rig.geometry, rig.estimator),
                samples: run.samples,
            })
        }
        Whole::Mcap(rec) => {
            let meta = RunMeta::from_recording(&rec, &name)?;
            let (rig, rig_note, config) = recording_rig(&meta, &name, rig_path)?;
            let samples = raw_samples(&rec, &name)?
                .iter()
                .map(RawSample::to_accel_nominal)
                .collect();
            Ok(Motion {
                name,
                rig_note,
                estimator: KneeEstimator::new(rig.geometry, config),
                samples,
            })
        }
    }
}

fn series(m: &Motion, one_sided: bool) -> Result<(SensitivitySeries, Perturbation)> {
    let perturbation = if one_sided {
        Perturbation::PAPER
    } else {
        Perturbation::PAPER_CENTRAL
    };
    let s = sensitivity::series(&m.estimator, perturbation, &m.samples)
        .with_context(|| format!("sensitivities of {}", m.name))?;
    if s.points.is_empty() {
        bail!(
            "{}: no valid sample to compute sensitivities on (skipped: {:?})",
            m.name,
            s.skipped
        );
    }
    Ok((s, perturbation))
}

/// Refuses (exit 2) a `--json` that is one of the inputs (the motion,
/// `--rig`, `--spec`), before anything is read or written.
fn refuse_json_over_inputs(
    json: Option<&Path>,
    input: &Path,
    rig: Option<&Path>,
    spec: Option<&Path>,
) -> Result<()> {
    let Some(json) = json else { return Ok(()) };
    let mut inputs: Vec<Named<'_>> = vec![("the input".into(), input)];
    inputs.extend(rig.map(|r| ("--rig".to_string(), r)));
    inputs.extend(spec.map(|s| ("--spec".to_string(), s)));
    Ok(output::refuse_same_files(
        &inputs,
        &[("--json".into(), json)],
    )?)
}

/// `--json`: written whole ([`output::write_whole`]).
fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    output::write_whole(path, &(serde_json::to_string_pretty(value)? + "\n"))
}

/// The unit a source's coefficient is in.
fn unit_of(name: &str) -> &'static str {
    if name.starts_with('a') {
        "rad per m/s²"
    } else {
        "rad per m"
    }
}

/// `rig sensitivity`.
pub fn sensitivity_cmd(args: &SensitivityArgs) -> Result<Outcome> {
    refuse_json_over_inputs(args.json.as_deref(), &args.input, args.rig.as_deref(), None)?;
    let m = load_motion(&args.input, args.rig.as_deref())?;
    let (s, perturbation) = series(&m, args.one_sided)?;
    let summary = s.summary();
    let mut out = String::new();
    let _ = writeln!(out, "sensitivity of the knee angle ψ along {}", m.name);
    let _ = writeln!(
        out,
        "  rig {}; {} valid samples of {}; numeric: +{} m/s² per channel, +{} mm per site, {}",
        m.rig_note,
        summary.valid_samples,
        m.samples.len(),
        perturbation.accel_mps2,
        perturbation.distance_m * 1e3,
        if perturbation.central {
            "central differences"
        } else {
            "one-sided (the paper's)"
        }
    );
    if !summary.skipped.is_empty() {
        let _ = writeln!(out, "  skipped: {:?}", summary.skipped);
    }
    let _ = writeln!(
        out,
        "  {:<6} {:>14} {:>14} {:>14} {:>14}  unit",
        "source", "analytic mean", "analytic std", "numeric mean", "numeric std"
    );
    for name in SOURCE_NAMES {
        if let Some(p) = summary.per_unit.get(name) {
            let _ = writeln!(
                out,
                "  {:<6} {:>14.5e} {:>14.5e} {:>14.5e} {:>14.5e}  {}",
                name,
                p.analytic_mean,
                p.analytic_std,
                p.numeric_mean,
                p.numeric_std,
                unit_of(name)
            );
        }
    }
    crate::output::print(&out)?;
    if let Some(path) = &args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["input"] = serde_json::json!(m.name);
        v["rig"] = serde_json::json!(m.rig_note);
        v["perturbation"] = serde_json::json!({
            "accel_mps2": perturbation.accel_mps2,
            "distance_m": perturbation.distance_m,
            "central": perturbation.central,
        });
        v["units"] = serde_json::json!({"a1..a8": "rad per m/s^2", "s1..s4": "rad per m"});
        write_json(path, &v)?;
    }
    Ok(Outcome::Ok)
}

/// Reads and checks an error specification (TOML).
pub fn load_spec(path: &Path) -> Result<estimator::budget::ErrorModel> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let spec: ErrorSpec = toml::from_str(&text)
        .with_context(|| format!("{}: not a valid error spec", path.display()))?;
    spec.validate()
        .with_context(|| format!("{}: not a valid error spec", path.display()))
}

fn budget_json(b: &Budget, input: &str, spec: &Path) -> serde_json::Value {
    let per_source: BTreeMap<&String, serde_json::Value> = b
        .per_source
        .iter()
        .map(|(k, p)| (k, serde_json::json!({"mean": p.mean_rad, "std": p.std_rad})))
        .collect();
    serde_json::json!({
        "input": input,
        "spec": spec.display().to_string(),
        "samples": b.samples,
        "predicted": {"mean": b.predicted.mean_rad, "std": b.predicted.std_rad},
        "random_std": b.random_std_rad,
        "systematic_std": b.systematic_std_rad,
        "per_source": per_source,
        "unit": "rad",
    })
}

/// `rig budget`.
pub fn budget_cmd(args: &BudgetArgs) -> Result<Outcome> {
    refuse_json_over_inputs(
        args.json.as_deref(),
        &args.input,
        args.rig.as_deref(),
        Some(&args.spec),
    )?;
    let model = load_spec(&args.spec)?;
    let m = load_motion(&args.input, args.rig.as_deref())?;
    let (psi, _skipped) = sensitivity::analytic_psi_series(&m.estimator, &m.samples);
    let Some(b) = model.predict(psi.iter()) else {
        bail!("{}: no valid sample to predict over", m.name);
    };
    let mut out = String::new();
    let _ = writeln!(
        out,
        "error budget of the knee angle ψ along {} ({} valid samples), spec {}",
        m.name,
        b.samples,
        args.spec.display()
    );
    let _ = writeln!(
        out,
        "  predicted: mean {:.6} rad ({:.4}°), std {:.6} rad ({:.4}°)",
        b.predicted.mean_rad,
        b.predicted.mean_rad.to_degrees(),
        b.predicted.std_rad,
        b.predicted.std_rad.to_degrees()
    );
    let _ = writeln!(
        out,
        "  of which random {:.6} rad, systematic (means, as their cost changes) {:.6} rad",
        b.random_std_rad, b.systematic_std_rad
    );
    for (name, p) in &b.per_source {
        if p.mean_rad != 0.0 || p.std_rad != 0.0 {
            let _ = writeln!(
                out,
                "  {:<6} alone: mean {:>12.4e} rad, std {:>12.4e} rad",
                name, p.mean_rad, p.std_rad
            );
        }
    }
    crate::output::print(&out)?;
    if let Some(path) = &args.json {
        write_json(path, &budget_json(&b, &m.name, &args.spec))?;
    }
    Ok(Outcome::Ok)
}
