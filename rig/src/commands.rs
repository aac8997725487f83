//! `rig estimate` and `rig validate`, on a CSV or a recording. Each returns
//! an [`Outcome`]; only `main` maps it to an exit code. (`rig record` is in
//! `record.rs`, above this module: it validates with [`validate_file`].)

use std::path::Path;

use anyhow::{anyhow, Context, Result};

use crate::cli::{EstimateArgs, ValidateArgs};
use crate::csvio::EstimateWriter;
use crate::input::{self, EstimateEvent};
use crate::report;
use crate::validate::{check_lowpass, validate_store, ValidationOptions};
use crate::verdict::{DataQuality, Limits, Outcome, Verdict};

/// `rig estimate`: a row per sample, written as it is read.
pub fn estimate(args: &EstimateArgs) -> Result<Outcome> {
    let mut out: Option<EstimateWriter<std::fs::File>> = None;
    let summary = input::for_estimate(&args.input, args.rig.as_deref(), args.recover, &mut |ev| {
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
    })?;
    if let Some(w) = out {
        w.finish()?;
    }
    eprintln!(
        "rig estimate: {} samples, {} valid, written to {}",
        summary.rows,
        summary.valid,
        args.output.display()
    );
    if !summary.problems.is_empty() {
        for p in &summary.problems {
            eprintln!("rig estimate: warning: {p}");
        }
        return Ok(Outcome::DataQualityFailed);
    }
    Ok(Outcome::Ok)
}

/// `rig validate`.
pub fn validate_cmd(args: &ValidateArgs) -> Result<Outcome> {
    let limits = args.limits.limits()?;
    validate_file(
        &args.input,
        args.rig.as_deref(),
        args.json.as_deref(),
        args.lowpass_hz,
        args.recover,
        &limits,
    )
}

/// Validates `input` (a CSV or a recording) against `limits`, prints the
/// report and writes it as JSON to `json`. `rig validate`, and `rig record
/// --validate` on the file it wrote. `lowpass_hz`: `--lowpass-hz` when given.
pub fn validate_file(
    input: &Path,
    rig: Option<&Path>,
    json: Option<&Path>,
    lowpass_hz: Option<f64>,
    recover: bool,
    limits: &Limits,
) -> Result<Outcome> {
    if let Some(hz) = lowpass_hz {
        crate::error::positive("--lowpass-hz", hz, "frequency")?;
    }
    let p = input::for_validation(input, rig, recover)?;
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
        let text = serde_json::to_string_pretty(&report::json(&rep))?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    print!("{}", report::human(&rep));
    Ok(verdict.outcome())
}
