//! Reports of a validated run: the JSON document (radians) and the human
//! table (degrees and radians), with the [`Verdict`] against the limits.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde_json::{json, Value};

use crate::input::Ending;
use crate::pipeline::{ResolverZero, SequenceCheck};
use crate::timing::TimingReport;
use crate::validate::{PhaseReport, Stats, Validation};
use crate::verdict::{Outcome, Verdict};

/// Everything a report shows about one validated run.
#[derive(Debug, Clone, Copy)]
pub struct Report<'a> {
    /// The figures.
    pub validation: &'a Validation,
    /// Input, source, seed, rig.
    pub context: &'a BTreeMap<String, Value>,
    /// Resolver zero offset used, for recordings.
    pub zero: Option<&'a ResolverZero>,
    /// Sequence accounting, for recordings.
    pub sequence: Option<&'a SequenceCheck>,
    /// Set when the recording was truncated or damaged (what was lost).
    pub truncated: Option<&'a str>,
    /// Timing of a recording.
    pub timing: Option<&'a TimingReport>,
    /// How a recording ended, against what was asked.
    pub ending: Option<&'a Ending>,
    /// Data-quality problems found while reading the input.
    pub problems: &'a [String],
    /// Against the limits.
    pub verdict: &'a Verdict,
}

/// The JSON document: the validation's own fields plus context.
pub fn json(r: &Report<'_>) -> Value {
    let mut doc = serde_json::to_value(r.validation).unwrap_or(Value::Null);
    if let Value::Object(map) = &mut doc {
        map.insert("context".into(), json!(r.context));
        map.insert("resolver_zero".into(), json!(r.zero));
        map.insert("sequence".into(), json!(r.sequence));
        map.insert("truncated".into(), json!(r.truncated));
        map.insert("timing".into(), json!(r.timing));
        map.insert("recording".into(), json!(r.ending));
        map.insert("data_problems".into(), json!(r.problems));
        map.insert("verdict".into(), json!(r.verdict));
        map.insert("units".into(), json!("rad, s"));
    }
    doc
}

fn row(out: &mut String, label: &str, s: Option<&Stats>) {
    match s {
        Some(s) => {
            let _ = writeln!(
                out,
                "  {label:<22} {:>7} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4}   {:>10.6} {:>10.6}",
                s.n,
                s.mean.to_degrees(),
                s.std.to_degrees(),
                s.rms.to_degrees(),
                s.max_abs.to_degrees(),
                s.p95_abs.to_degrees(),
                s.rms,
                s.max_abs
            );
        }
        None => {
            let _ = writeln!(out, "  {label:<22} {:>7}", "-");
        }
    }
}

/// The human report.
pub fn human(r: &Report<'_>) -> String {
    let v = r.validation;
    let mut out = String::new();
    let get = |k: &str| {
        r.context
            .get(k)
            .and_then(|v| v.as_str())
            .unwrap_or("-")
            .to_string()
    };
    let _ = writeln!(out, "validation of {}", get("input"));
    let _ = writeln!(
        out,
        "  source {}, seed {}, rig {}",
        get("source"),
        get("seed"),
        get("rig")
    );
    let _ = writeln!(out, "  calibration {}", get("calibration"));
    let reasons: Vec<String> = v
        .excluded_by_reason
        .iter()
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    let _ = writeln!(
        out,
        "  samples {} used of {}, {} excluded{}",
        v.samples,
        v.total,
        v.excluded,
        if reasons.is_empty() {
            String::new()
        } else {
            format!(" ({})", reasons.join(", "))
        }
    );
    if let Some(s) = r.sequence {
        let _ = writeln!(
            out,
            "  sequence: {} lost, {} repeated or backwards",
            s.lost, s.repeated_or_backwards
        );
    }
    if let Some(t) = r.timing {
        let period = match (t.period_us, t.period_from) {
            (Some(p), Some(from)) => format!("period {} µs (from the {from})", crate::text::num(p)),
            _ => "period unknown".to_string(),
        };
        let problems: Vec<String> = t
            .kinds
            .iter()
            .map(|(k, tally)| format!("{k} {}", tally.count))
            .collect();
        let _ = writeln!(
            out,
            "  timing: {period}; {}",
            if problems.is_empty() {
                "no problem".to_string()
            } else {
                problems.join(", ")
            }
        );
    }
    if let Some(t) = r.truncated {
        let _ = writeln!(out, "  WARNING: {t}");
    }
    if let Some(z) = r.zero.filter(|z| z.from_calibration) {
        let _ = writeln!(
            out,
            "  resolver zero offset {:.6} rad ({:.4}°) from the calibration (σ {:.2e} rad)",
            z.offset_rad,
            z.offset_rad.to_degrees(),
            z.spread_rad
        );
    } else if let Some(z) = r.zero {
        let _ = writeln!(
            out,
            "  resolver zero offset {:.6} rad ({:.4}°) from {} rest samples in [{}, {}) s, spread {:.2e} rad",
            z.offset_rad,
            z.offset_rad.to_degrees(),
            z.samples,
            z.rest_start_s,
            z.rest_end_s,
            z.spread_rad
        );
    }
    match v.aligned.delay_s {
        Some(d) => {
            let _ = writeln!(
                out,
                "  delay of the estimate behind the reference: {:.3} ms",
                d * 1e3
            );
        }
        None => {
            let _ = writeln!(out, "  delay: not determinable (too little motion)");
        }
    }
    let _ = writeln!(
        out,
        "  error = estimate − reference; {:.1} Hz zero-phase low-pass",
        v.lowpass_hz
    );
    let _ = writeln!(
        out,
        "  {:<22} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9}   {:>10} {:>10}",
        "", "n", "mean °", "std °", "rms °", "max|e| °", "p95|e| °", "rms rad", "max rad"
    );
    let block = |out: &mut String,
                 title: &str,
                 raw: Option<&Stats>,
                 lp: Option<&Stats>,
                 araw: Option<&Stats>,
                 alp: Option<&Stats>| {
        let _ = writeln!(out, "  {title}");
        row(out, "raw", raw);
        row(out, "low-pass", lp);
        row(out, "aligned raw", araw);
        row(out, "aligned low-pass", alp);
    };
    block(
        &mut out,
        "whole run",
        v.raw.as_ref(),
        v.lowpass.as_ref(),
        v.aligned.raw.as_ref(),
        v.aligned.lowpass.as_ref(),
    );
    let mut phases: Vec<(&String, &PhaseReport)> = v.phases.iter().collect();
    phases.sort_by(|a, b| a.1.start_s.total_cmp(&b.1.start_s));
    for (name, p) in phases {
        let end = p
            .end_s
            .map(|e| format!("{e}"))
            .unwrap_or_else(|| "end".into());
        block(
            &mut out,
            &format!(
                "phase {name} [{}, {end}) s, {} used, {} excluded",
                p.start_s, p.samples, p.excluded
            ),
            p.raw.as_ref(),
            p.lowpass.as_ref(),
            p.aligned.raw.as_ref(),
            p.aligned.lowpass.as_ref(),
        );
    }
    let verdict = r.verdict;
    let verdict_word = match verdict.outcome() {
        Outcome::Ok => "PASS",
        Outcome::AccuracyFailed => "FAIL (accuracy)",
        Outcome::DataQualityFailed => "FAIL (data quality)",
    };
    let _ = writeln!(
        out,
        "  verdict: {verdict_word}; rms {} rad against limit {} rad",
        verdict
            .rms_rad
            .map(|r| format!("{r:.6}"))
            .unwrap_or_else(|| "-".into()),
        verdict.max_rms_rad
    );
    for f in &verdict.findings {
        let _ = writeln!(out, "    - {f}");
    }
    out
}
