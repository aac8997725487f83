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
    let outcome = validate_file(
        &args.input,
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
        let w = report::write(&args.input, dir, &opts)?;
        crate::diag!("rig validate: report in {} ({})", dir.display(), w.outcome);
    }
    Ok(outcome)
}

/// `rig report`: the acceptance report of a recording or a run folder.
/// Exit 0 once written, whatever the verdict (it is in the report).
pub fn report_cmd(args: &ReportArgs) -> Result<Outcome> {
    let opts = report::gather::Options {
        rig: args.rig.clone(),
        cal: None,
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
    if let Some(hz) = lowpass_hz {
        crate::error::positive("--lowpass-hz", hz, "frequency")?;
    }
    let p = input::for_validation(input, rig, cal, recover)?;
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
    if let Some(path) = json {
        output::write_whole(
            path,
            &(serde_json::to_string_pretty(&report::json(&rep))? + "\n"),
        )?;
    }
    output::print(&report::human(&rep))?;
    Ok(verdict.outcome())
}
