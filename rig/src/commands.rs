//! `rig estimate` and `rig validate`, on a CSV or a recording. Each returns
//! an [`Outcome`]; only `main` maps it to an exit code. (`rig record` is in
//! `record.rs`, above this module: it validates with [`validate_file`].)

use std::collections::BTreeMap;
use std::path::Path;

use acc8r_proto::RawSample;
use anyhow::{anyhow, bail, Result};
use estimator::Phase;
use estimator::{KneeEstimate, KneeEstimator};

use crate::calfile;
use crate::cli::{EstimateArgs, ValidateArgs};
use crate::config::RigConfig;
use crate::csvio::{self, EstimateRow};
use crate::error::{positive, UsageError};
use crate::input::{self, Kind};
use crate::output::{self, Named};
use crate::pipeline::{self, ResolverZero};
use crate::recording::{self, Recording, RunMeta, TOPIC_SAMPLE};
use crate::report;
use crate::validate::{validate, ValidationOptions};
use crate::verdict::{Limits, Outcome, Verdict};

/// What an input file is.
pub(crate) enum Input {
    Csv(csvio::CsvRun),
    Mcap(Box<Recording>),
}

/// Reads an input opened once ([`input::open`]): a regular file from its
/// path, a pipe or FIFO from the bytes already read on.
pub(crate) fn load_input(path: &Path, recover: bool) -> Result<Input> {
    let opened = input::open(path)?;
    match opened.kind {
        Kind::Mcap if opened.regular => Ok(Input::Mcap(Box::new(recording::read_recording(
            path, recover,
        )?))),
        Kind::Mcap => {
            let name = opened.name.clone();
            let bytes = opened.read_all()?;
            Ok(Input::Mcap(Box::new(recording::read_recording_bytes(
                &bytes, &name, recover,
            )?)))
        }
        Kind::Csv => {
            let name = opened.name.clone();
            Ok(Input::Csv(csvio::read_csv_from(opened.reader(), &name)?))
        }
    }
}

/// The raw samples of a recording, which must hold some.
pub(crate) fn raw_samples(rec: &Recording, name: &str) -> Result<Vec<RawSample>> {
    let raw: Vec<RawSample> = rec.samples.iter().map(|(_, m)| m.raw()).collect();
    if raw.is_empty() {
        bail!("{name}: the recording holds no samples on {TOPIC_SAMPLE}");
    }
    Ok(raw)
}

/// The rig a recording is analysed with: `--rig` when given, else the rig
/// file stored in it; with the note that says which, and the estimator
/// thresholds (the stored ones unless `--rig` overrides).
pub(crate) fn recording_rig(
    run_meta: &RunMeta,
    name: &str,
    rig_path: Option<&Path>,
) -> Result<(RigConfig, String, estimator::EstimatorConfig)> {
    let (rig, rig_note) = match rig_path {
        Some(p) => (
            RigConfig::load(p)?,
            format!("{} (overrides the recording's)", p.display()),
        ),
        None => {
            let text = run_meta.rig_toml.as_deref().ok_or_else(|| {
                anyhow!("{name}: the recording has no rig file stored; give --rig FILE")
            })?;
            let origin = format!("{name} (stored rig file)");
            (
                RigConfig::parse(text, &origin)?,
                run_meta.rig_origin.clone().unwrap_or(origin),
            )
        }
    };
    let config = match (rig_path, run_meta.estimator_config) {
        (None, Some(stored)) => stored,
        _ => rig.estimator,
    };
    Ok((rig, rig_note, config))
}

/// Refuses an output that is one of the inputs (exit 2), before anything
/// is opened for writing.
fn refuse_same_files(
    input: &Path,
    rig: Option<&Path>,
    cal: Option<&Path>,
    outputs: &[Named<'_>],
) -> Result<()> {
    let mut inputs: Vec<Named<'_>> = vec![("the input".into(), input)];
    inputs.extend(rig.map(|r| ("--rig".to_string(), r)));
    inputs.extend(cal.map(|r| ("--cal".to_string(), r)));
    Ok(output::refuse_same_files(&inputs, outputs)?)
}

/// A run ready for validation, from either kind of input.
struct Prepared {
    t_s: Vec<f64>,
    estimates: Vec<KneeEstimate>,
    reference: Option<Vec<Option<f64>>>,
    phases: Vec<Phase>,
    zero: Option<ResolverZero>,
    sequence: Option<pipeline::SequenceCheck>,
    truncated: Option<String>,
    context: BTreeMap<String, serde_json::Value>,
}

/// The calibration a run is analysed with: `--cal`, else the one a
/// recording stored, else none ("nominal" in reports).
fn cal_note(cal: Option<&calfile::Applied>) -> serde_json::Value {
    serde_json::json!(cal.map_or("nominal (none)", |c| c.note.as_str()))
}

fn prepare(
    path: &Path,
    rig_path: Option<&Path>,
    cal_path: Option<&Path>,
    recover: bool,
) -> Result<Prepared> {
    match load_input(path, recover)? {
        Input::Csv(run) => {
            let rig = RigConfig::load_or_nominal(rig_path)?;
            // A CSV names no board: only the rig is checked.
            let cal = cal_path
                .map(|p| -> Result<calfile::Applied> {
                    let l = calfile::Loaded::load(p)?;
                    l.applied(&l.cal.identity.board.clone(), &rig.geometry)
                })
                .transpose()?;
            let geometry = cal
                .as_ref()
                .map_or(rig.geometry, |c| c.corrector.geometry());
            let est = KneeEstimator::new(geometry, rig.estimator);
            let estimates = run
                .samples
                .iter()
                .map(|s| match &cal {
                    Some(c) => est.estimate(&c.corrector.correct(s)),
                    None => est.estimate(s),
                })
                .collect();
            let mut context = BTreeMap::new();
            context.insert(
                "input".into(),
                serde_json::json!(path.display().to_string()),
            );
            context.insert("rig".into(), serde_json::json!(rig.origin));
            context.insert("calibration".into(), cal_note(cal.as_ref()));
            Ok(Prepared {
                t_s: run.t_s,
                estimates,
                reference: run.reference_rad.map(|r| r.into_iter().map(Some).collect()),
                phases: Vec::new(),
                zero: None,
                sequence: None,
                truncated: None,
                context,
            })
        }
        Input::Mcap(rec) => {
            let name = path.display().to_string();
            let run_meta = RunMeta::from_recording(&rec, &name)?;
            let (rig, rig_note, config) = recording_rig(&run_meta, &name, rig_path)?;
            let cal = calfile::for_recording(cal_path, &rec, &run_meta, &name, &rig.geometry)?;
            let phases = run_meta.phases;
            let raw = raw_samples(&rec, &name)?;
            let run = pipeline::analyze_raw_with(&raw, rig.geometry, config, &phases, cal.as_ref());
            let mut context = BTreeMap::new();
            context.insert("input".into(), serde_json::json!(name));
            context.insert("rig".into(), serde_json::json!(rig_note));
            context.insert("calibration".into(), cal_note(cal.as_ref()));
            for (key, value) in [
                ("source", run_meta.source),
                ("seed", run_meta.seed.map(|s| s.to_string())),
                ("software", run_meta.software),
            ] {
                if let Some(v) = value {
                    context.insert(key.into(), serde_json::json!(v));
                }
            }
            Ok(Prepared {
                t_s: run.t_s,
                estimates: run.estimates,
                reference: Some(run.reference_rad),
                phases,
                zero: run.zero,
                sequence: Some(run.sequence),
                truncated: rec.truncated.clone(),
                context,
            })
        }
    }
}

/// `rig estimate`.
pub fn estimate(args: &EstimateArgs) -> Result<Outcome> {
    refuse_same_files(
        &args.input,
        args.rig.as_deref(),
        args.cal.as_deref(),
        &[("--output".into(), args.output.as_path())],
    )?;
    let p = prepare(
        &args.input,
        args.rig.as_deref(),
        args.cal.as_deref(),
        args.recover,
    )?;
    let rows: Vec<EstimateRow> = (0..p.t_s.len())
        .map(|i| EstimateRow {
            t_s: p.t_s[i],
            knee_rad: p.estimates[i].valid_psi_rad(),
            reference_rad: p.reference.as_ref().and_then(|r| r[i]),
        })
        .collect();
    csvio::write_estimates(&args.output, &rows, p.reference.is_some())?;
    let valid = rows.iter().filter(|r| r.knee_rad.is_some()).count();
    crate::diag!(
        "rig estimate: {} samples, {} valid, written to {}",
        rows.len(),
        valid,
        args.output.display()
    );
    if let Some(t) = &p.truncated {
        crate::diag!("rig estimate: warning: {t}");
        return Ok(Outcome::DataQualityFailed);
    }
    Ok(Outcome::Ok)
}

/// `rig validate`.
pub fn validate_cmd(args: &ValidateArgs) -> Result<Outcome> {
    let limits = args.limits.limits()?;
    if let Some(json) = &args.json {
        refuse_same_files(
            &args.input,
            args.rig.as_deref(),
            args.cal.as_deref(),
            &[("--json".into(), json.as_path())],
        )?;
    }
    validate_file(
        &args.input,
        args.rig.as_deref(),
        args.cal.as_deref(),
        args.json.as_deref(),
        args.lowpass_hz,
        args.recover,
        &limits,
    )
}

/// Validates `input` (a CSV or a recording) against `limits`, prints the
/// report and writes it as JSON to `json` (through a temporary file; the
/// caller has refused a `json` that is an input). `rig validate`, and `rig record
/// --validate` on the file it wrote.
pub fn validate_file(
    input: &Path,
    rig: Option<&Path>,
    cal: Option<&Path>,
    json: Option<&Path>,
    lowpass_hz: f64,
    recover: bool,
    limits: &Limits,
) -> Result<Outcome> {
    positive("--lowpass-hz", lowpass_hz, "frequency")?;
    let p = prepare(input, rig, cal, recover)?;
    let reference = p.reference.as_ref().ok_or_else(|| {
        anyhow!(
            "{}: no `reference` column: validation needs an independent reference angle",
            input.display()
        )
    })?;
    if let Some(fs) = crate::validate::sample_rate_hz(&p.t_s) {
        if lowpass_hz >= fs / 2.0 {
            return Err(UsageError::new(format!(
                "--lowpass-hz {lowpass_hz}: must be below half the sample rate ({:.1} Hz)",
                fs / 2.0
            ))
            .into());
        }
    }
    let opts = ValidationOptions {
        lowpass_hz,
        ..ValidationOptions::default()
    };
    let v = validate(&p.t_s, &p.estimates, reference, &p.phases, &opts);
    let verdict = Verdict::judge(&v, p.sequence.as_ref(), p.truncated.as_deref(), limits);
    let rep = report::Report {
        validation: &v,
        context: &p.context,
        zero: p.zero.as_ref(),
        sequence: p.sequence.as_ref(),
        truncated: p.truncated.as_deref(),
        verdict: &verdict,
    };
    if let Some(path) = json {
        output::write_whole(
            path,
            &(serde_json::to_string_pretty(&report::json(&rep))? + "\n"),
        )?;
    }
    output::print(&report::human(&rep))?;
    Ok(verdict.outcome())
}
