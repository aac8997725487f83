//! `rig estimate` and `rig validate`, on a CSV or a recording. Each returns
//! an [`Outcome`]; only `main` maps it to an exit code. (`rig record` is in
//! `record.rs`, above this module: it validates with [`validate_file`].)

use std::path::Path;

use acc8r_proto::RawSample;
use anyhow::{anyhow, bail, Result};

use crate::cli::{EstimateArgs, ReportArgs, ValidateArgs};
use crate::config::RigConfig;
use crate::csvio::EstimateWriter;
use crate::input::{self, EstimateEvent};
use crate::output::{self, Named, OutFile};
use crate::progress::{Shared, Watch};
use crate::recording::{Recording, RunMeta, TOPIC_SAMPLE};
use crate::report;
use crate::validate::{check_lowpass, validate_store, ValidationOptions};
use crate::verdict::{DataQuality, Limits, Outcome, Verdict};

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
    let rig = match rig_path {
        Some(p) => Some((
            RigConfig::load(p)?,
            format!("{} (overrides the recording's)", p.display()),
        )),
        None => None,
    };
    input::rig_of(run_meta, name, rig.as_ref())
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

/// `rig estimate`: a row per sample, written as it is read, through a
/// temporary file renamed into place once complete.
pub fn estimate(args: &EstimateArgs) -> Result<Outcome> {
    refuse_same_files(
        &args.input,
        args.rig.as_deref(),
        args.cal.as_deref(),
        &[("--output".into(), args.output.as_path())],
    )?;
    let mut out: Option<EstimateWriter<OutFile>> = None;
    let summary = input::for_estimate(
        &args.input,
        args.rig.as_deref(),
        args.cal.as_deref(),
        args.recover,
        &mut |ev| {
            match ev {
                EstimateEvent::Begin { with_reference } => {
                    out = Some(EstimateWriter::create(&args.output, with_reference)?);
                }
                EstimateEvent::Row(row) => {
                    if let Some(w) = out.as_mut() {
                        w.write(&row)?;
                    }
                }
            }
            Ok(())
        },
    )?;
    if let Some(w) = out {
        w.commit()?;
    }
    crate::diag!(
        "rig estimate: {} samples, {} valid, written to {}",
        summary.rows,
        summary.valid,
        args.output.display()
    );
    if !summary.problems.is_empty() {
        for p in &summary.problems {
            crate::diag!("rig estimate: warning: {p}");
        }
        return Ok(Outcome::DataQualityFailed);
    }
    Ok(Outcome::Ok)
}

/// `rig validate`: one input as before; several validated in parallel
/// ([`validate_many`]).
pub fn validate_cmd(args: &ValidateArgs) -> Result<Outcome> {
    let limits = args.limits.limits()?;
    if args.progress_json {
        if let Some(json) = &args.json {
            output::refuse_stdout(&[("--json".into(), json.as_path())])?;
        }
        crate::progress::json_on_stdout();
    }
    if let Some(json) = &args.json {
        let mut inputs: Vec<Named<'_>> = args
            .inputs
            .iter()
            .map(|p| ("the input".to_string(), p.as_path()))
            .collect();
        inputs.extend(args.rig.as_deref().map(|r| ("--rig".to_string(), r)));
        inputs.extend(args.cal.as_deref().map(|r| ("--cal".to_string(), r)));
        output::refuse_same_files(&inputs, &[("--json".into(), json.as_path())])?;
    }
    if let [input] = args.inputs.as_slice() {
        let outcome = validate_file(
            input,
            args.rig.as_deref(),
            args.cal.as_deref(),
            args.json.as_deref(),
            args.lowpass_hz,
            args.recover,
            &limits,
        )?;
        if let Some(dir) = &args.report {
            let opts = report::gather::Options {
                rig: args.rig.clone(),
                cal: args.cal.clone(),
                lowpass_hz: args.lowpass_hz,
                recover: args.recover,
                limits,
            };
            let w = report::write(input, dir, &opts)?;
            crate::diag!("rig validate: report in {} ({})", dir.display(), w.outcome);
        }
        return Ok(outcome);
    }
    if args.report.is_some() {
        return Err(crate::error::UsageError::new(
            "--report writes the report of one recording: give one input (or use `rig report` per recording)",
        )
        .into());
    }
    validate_many(args, &limits)
}

/// One input of [`validate_many`], validated.
struct Validated {
    human: String,
    json: serde_json::Value,
    outcome: Outcome,
    samples: usize,
    delay_s: Option<f64>,
    rms_rad: Option<f64>,
}

/// Several inputs, validated in parallel (rayon: one worker per core, each
/// taking the next input as it finishes), each with its own report and
/// verdict, printed in the order given, then a summary table. The options
/// are checked once, before any input is read: a bad one is one usage error
/// (exit 2), not one per input; a `--lowpass-hz` too high for the sample
/// rate of some inputs is one usage error too, naming them, after the
/// others' verdicts. The outcome is otherwise the worst: an input that
/// could not be validated (exit 1) over data quality (4) over accuracy (3)
/// over pass (0); every input is validated whatever the others give.
fn validate_many(args: &ValidateArgs, limits: &Limits) -> Result<Outcome> {
    use rayon::prelude::*;
    let n = args.inputs.len();
    if let Some(hz) = args.lowpass_hz {
        crate::error::positive("--lowpass-hz", hz, "frequency")?;
    }
    if let Some(rig) = args.rig.as_deref() {
        crate::config::RigConfig::load(rig)?;
    }
    if let Some(cal) = args.cal.as_deref() {
        crate::calfile::Loaded::load(cal)?;
    }
    let shared = Shared::new();
    let results: Vec<Result<Validated>> = args
        .inputs
        .par_iter()
        .map(|input| {
            validate_input(
                input,
                args.rig.as_deref(),
                args.cal.as_deref(),
                args.lowpass_hz,
                args.recover,
                limits,
                Some(&shared),
            )
        })
        .collect();
    drop(shared);
    let mut usage: Vec<String> = Vec::new();
    let mut worst = 0u8;
    let mut docs = Vec::with_capacity(n);
    let mut table =
        String::from("\nsummary\n  verdict    samples    delay_ms    rms_rad   input\n");
    for (input, r) in args.inputs.iter().zip(results) {
        let name = input.display().to_string();
        match r {
            Ok(v) => {
                output::print(&v.human)?;
                let (rank, word) = match v.outcome {
                    Outcome::Ok => (0, "PASS"),
                    Outcome::AccuracyFailed => (1, "ACCURACY"),
                    Outcome::DataQualityFailed => (2, "DATA"),
                };
                worst = worst.max(rank);
                let fmt = |x: Option<f64>, scale: f64, p: usize| {
                    x.map_or("-".to_string(), |x| format!("{:.*}", p, x * scale))
                };
                table += &format!(
                    "  {word:<9} {:>8} {:>11} {:>10}   {name}\n",
                    v.samples,
                    fmt(v.delay_s, 1e3, 4),
                    fmt(v.rms_rad, 1.0, 6),
                );
                let mut doc = v.json;
                if let serde_json::Value::Object(map) = &mut doc {
                    map.insert("input".into(), serde_json::json!(name));
                }
                docs.push(doc);
            }
            Err(e) if e.downcast_ref::<crate::error::UsageError>().is_some() => {
                table += &format!(
                    "  {:<9} {:>8} {:>11} {:>10}   {name}\n",
                    "USAGE", "-", "-", "-"
                );
                usage.push(e.to_string());
                docs.push(serde_json::json!({ "input": name, "error": format!("{e:#}") }));
            }
            Err(e) => {
                crate::diag!("rig: error: {e:#}");
                worst = 3;
                table += &format!(
                    "  {:<9} {:>8} {:>11} {:>10}   {name}\n",
                    "ERROR", "-", "-", "-"
                );
                docs.push(serde_json::json!({ "input": name, "error": format!("{e:#}") }));
            }
        }
    }
    output::print(&table)?;
    if let Some(path) = &args.json {
        output::write_whole(path, &(serde_json::to_string_pretty(&docs)? + "\n"))?;
    }
    if !usage.is_empty() {
        return Err(crate::error::UsageError::new(format!(
            "{} of {n} inputs cannot be validated with these options: {}",
            usage.len(),
            usage.join("; ")
        ))
        .into());
    }
    match worst {
        0 => Ok(Outcome::Ok),
        1 => Ok(Outcome::AccuracyFailed),
        2 => Ok(Outcome::DataQualityFailed),
        _ => bail!(
            "{} of {n} inputs could not be validated",
            count_errors(&docs)
        ),
    }
}

/// `rig report`: the acceptance report of a recording or a run folder.
/// Exit 0 once written, whatever the verdict (it is in the report).
pub fn report_cmd(args: &ReportArgs) -> Result<Outcome> {
    let opts = report::gather::Options {
        rig: args.rig.clone(),
        cal: args.cal.clone(),
        lowpass_hz: args.lowpass_hz,
        recover: args.recover,
        limits: args.limits.limits()?,
    };
    let w = report::write(&args.input, &args.out, &opts)?;
    output::print(&format!(
        "rig report: {} in {} (report.html {} B, report.md {} B, report.json {} B; record sha256 {})\n",
        w.outcome,
        args.out.display(),
        w.bytes[0],
        w.bytes[1],
        w.bytes[2],
        w.record_sha256
    ))?;
    Ok(Outcome::Ok)
}

fn count_errors(docs: &[serde_json::Value]) -> usize {
    docs.iter().filter(|d| d.get("error").is_some()).count()
}

/// Validates `input` (a CSV or a recording) against `limits`, prints the
/// report and writes it as JSON to `json` (through a temporary file; the
/// caller has refused a `json` that is an input). `rig validate`, and `rig
/// record --validate` on the file it wrote. `lowpass_hz`: `--lowpass-hz`
/// when given.
pub fn validate_file(
    input: &Path,
    rig: Option<&Path>,
    cal: Option<&Path>,
    json: Option<&Path>,
    lowpass_hz: Option<f64>,
    recover: bool,
    limits: &Limits,
) -> Result<Outcome> {
    let v = validate_input(input, rig, cal, lowpass_hz, recover, limits, None)?;
    if let Some(path) = json {
        output::write_whole(path, &(serde_json::to_string_pretty(&v.json)? + "\n"))?;
    }
    output::print(&v.human)?;
    Ok(v.outcome)
}

/// Validates one input: its report as text and JSON, and the verdict; its
/// progress shown on `shared` (several inputs) or on its own.
fn validate_input(
    input: &Path,
    rig: Option<&Path>,
    cal: Option<&Path>,
    lowpass_hz: Option<f64>,
    recover: bool,
    limits: &Limits,
    shared: Option<&Shared>,
) -> Result<Validated> {
    let name = input.display().to_string();
    let mut watch = match shared {
        Some(s) => Watch::validate_in(&name, s),
        None => Watch::validate(&name),
    };
    let paths = (input, rig, cal);
    let r = validate_watched(paths, lowpass_hz, recover, limits, &mut watch);
    watch.finish(match &r {
        Ok(v) => serde_json::json!({"input": name, "outcome": outcome_word(v.outcome),
                                    "result": v.json}),
        Err(e) => serde_json::json!({"input": name, "error": format!("{e:#}")}),
    });
    r
}

/// `pass`, `accuracy` or `data_quality`.
fn outcome_word(o: Outcome) -> &'static str {
    match o {
        Outcome::Ok => "pass",
        Outcome::AccuracyFailed => "accuracy",
        Outcome::DataQualityFailed => "data_quality",
    }
}

/// [`validate_input`] with its progress on `watch`.
fn validate_watched(
    (input, rig, cal): (&Path, Option<&Path>, Option<&Path>),
    lowpass_hz: Option<f64>,
    recover: bool,
    limits: &Limits,
    watch: &mut Watch,
) -> Result<Validated> {
    if let Some(hz) = lowpass_hz {
        crate::error::positive("--lowpass-hz", hz, "frequency")?;
    }
    let p = input::for_validation_watched((input, rig, cal), recover, &mut |_| Ok(()), watch)?;
    watch.stage("analysing");
    if !p.has_reference {
        return Err(anyhow!(
            "{}: no `reference` column: validation needs an independent reference angle",
            input.display()
        ));
    }
    let name = input.display().to_string();
    let lowpass_hz = check_lowpass(lowpass_hz, p.store.sample_rate_hz(), &name)?;
    let opts = ValidationOptions {
        lowpass_hz,
        ..ValidationOptions::default()
    };
    let v = validate_store(&p.store, p.excluded.by_reason.clone(), &p.phases, &opts);
    let quality = DataQuality {
        sequence: p.sequence.as_ref(),
        problems: &p.problems,
    };
    let verdict = Verdict::judge(&v, &quality, limits);
    let rep = report::Report {
        validation: &v,
        context: &p.context,
        zero: p.zero.as_ref(),
        sequence: p.sequence.as_ref(),
        truncated: p.incomplete.as_deref(),
        timing: p.timing.as_ref(),
        ending: p.ending.as_ref(),
        problems: &p.problems,
        verdict: &verdict,
    };
    Ok(Validated {
        human: report::human(&rep),
        json: report::json(&rep),
        outcome: verdict.outcome(),
        samples: v.samples,
        delay_s: v.aligned.delay_s,
        rms_rad: verdict.rms_rad,
    })
}
