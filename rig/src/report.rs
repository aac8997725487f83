//! Reports: the verdict against the acceptance limits, the JSON document
//! (radians) and the human table (degrees and radians).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;
use serde_json::{json, Value};

use crate::cli::LimitArgs;
use crate::commands::Outcome;
use crate::pipeline::{ResolverZero, SequenceCheck};
use crate::validate::{Stats, Validation};

/// The run against the acceptance limits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// The figure judged: delay-compensated low-passed rms, whole run, rad
    /// (low-passed rms when no delay could be found).
    pub rms_rad: Option<f64>,
    /// Its limit, rad.
    pub max_rms_rad: f64,
    /// Excluded fraction.
    pub excluded_fraction: f64,
    /// Its limit.
    pub max_excluded_fraction: f64,
    /// Lost fraction (sequence gaps).
    pub lost_fraction: f64,
    /// Its limit.
    pub max_lost_fraction: f64,
    /// Accuracy within limits.
    pub accuracy_ok: bool,
    /// Data quality within limits.
    pub data_quality_ok: bool,
    /// Why it failed, in words.
    pub findings: Vec<String>,
}

impl Verdict {
    /// Judge a validation.
    pub fn judge(
        v: &Validation,
        seq: Option<&SequenceCheck>,
        truncated: Option<&str>,
        limits: &LimitArgs,
    ) -> Self {
        let rms_rad = v.aligned.lowpass.or(v.lowpass).map(|s| s.rms);
        let excluded_fraction = if v.total > 0 {
            v.excluded as f64 / v.total as f64
        } else {
            1.0
        };
        let lost = seq.map(|s| s.lost).unwrap_or(0) as f64;
        let lost_fraction = if v.total > 0 {
            lost / (lost + v.total as f64)
        } else {
            0.0
        };
        let mut findings = Vec::new();
        let accuracy_ok = match rms_rad {
            Some(r) if r <= limits.max_rms_rad => true,
            Some(r) => {
                findings.push(format!(
                    "rms error {r:.4} rad exceeds the limit {:.4} rad",
                    limits.max_rms_rad
                ));
                false
            }
            None => {
                findings.push("no sample could be compared with the reference".into());
                false
            }
        };
        let mut data_quality_ok = true;
        if excluded_fraction > limits.max_excluded_fraction {
            findings.push(format!(
                "{:.2}% of samples excluded, limit {:.2}%",
                100.0 * excluded_fraction,
                100.0 * limits.max_excluded_fraction
            ));
            data_quality_ok = false;
        }
        if lost_fraction > limits.max_lost_fraction {
            findings.push(format!(
                "{:.3}% of samples lost, limit {:.3}%",
                100.0 * lost_fraction,
                100.0 * limits.max_lost_fraction
            ));
            data_quality_ok = false;
        }
        if let Some(t) = truncated {
            findings.push(format!("recording incomplete: {t}"));
            data_quality_ok = false;
        }
        Self {
            rms_rad,
            max_rms_rad: limits.max_rms_rad,
            excluded_fraction,
            max_excluded_fraction: limits.max_excluded_fraction,
            lost_fraction,
            max_lost_fraction: limits.max_lost_fraction,
            accuracy_ok,
            data_quality_ok,
            findings,
        }
    }

    /// Data quality first: figures from incomplete data are not trusted.
    pub fn outcome(&self) -> Outcome {
        if !self.data_quality_ok {
            Outcome::DataQualityFailed
        } else if !self.accuracy_ok {
            Outcome::AccuracyFailed
        } else {
            Outcome::Ok
        }
    }
}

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
    /// Set when the recording was truncated.
    pub truncated: Option<&'a str>,
    /// Against the limits.
    pub verdict: &'a Verdict,
}

/// The JSON document: the validation's own fields plus context.
pub fn json(r: &Report<'_>) -> Value {
    let Report {
        validation: v,
        context,
        zero,
        sequence: seq,
        truncated,
        verdict,
    } = *r;
    let mut doc = serde_json::to_value(v).unwrap_or(Value::Null);
    if let Value::Object(map) = &mut doc {
        map.insert("context".into(), json!(context));
        map.insert("resolver_zero".into(), json!(zero));
        map.insert("sequence".into(), json!(seq));
        map.insert("truncated".into(), json!(truncated));
        map.insert("verdict".into(), json!(verdict));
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
    let Report {
        validation: v,
        context,
        zero,
        sequence: seq,
        truncated,
        verdict,
    } = *r;
    let mut out = String::new();
    let get = |k: &str| {
        context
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
    if let Some(s) = seq {
        let _ = writeln!(
            out,
            "  sequence: {} lost, {} repeated or backwards",
            s.lost, s.repeated_or_backwards
        );
    }
    if let Some(t) = truncated {
        let _ = writeln!(out, "  WARNING: {t}");
    }
    if let Some(z) = zero {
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
    let mut phases: Vec<(&String, &crate::validate::PhaseReport)> = v.phases.iter().collect();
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
