//! Acceptance: the limits a run is judged against, the [`Verdict`] and the
//! [`Outcome`] of a command. Only `main` turns an outcome into an exit code
//! (0 passed, 3 accuracy outside the limits, 4 data quality below them).

use serde::Serialize;

use crate::error::UsageError;
use crate::pipeline::SequenceCheck;
use crate::validate::Validation;

/// How a command completed (errors are `Err`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Completed; acceptance passed (or nothing to accept).
    Ok,
    /// Completed; accuracy outside the acceptance limits.
    AccuracyFailed,
    /// Completed; data quality below the limits.
    DataQualityFailed,
}

/// Acceptance limits. Each is a number zero or more (infinity: no limit).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Limits {
    /// Largest acceptable rms knee error, rad: delay-compensated and
    /// low-passed, whole run.
    pub max_rms_rad: f64,
    /// Largest acceptable fraction of samples excluded from validation.
    pub max_excluded_fraction: f64,
    /// Largest acceptable fraction of samples lost (sequence gaps).
    pub max_lost_fraction: f64,
}

impl Limits {
    /// The defaults: 0.05 rad (what closed-loop stimulation needs), 5 %
    /// excluded, 0.1 % lost.
    pub const DEFAULT: Limits = Limits {
        max_rms_rad: 0.05,
        max_excluded_fraction: 0.05,
        max_lost_fraction: 0.001,
    };

    /// Checked limits: NaN or a negative limit is refused, naming the flag
    /// (`--max-rms-rad`, …) that set it.
    pub fn new(
        max_rms_rad: f64,
        max_excluded_fraction: f64,
        max_lost_fraction: f64,
    ) -> Result<Self, UsageError> {
        for (flag, value) in [
            ("--max-rms-rad", max_rms_rad),
            ("--max-excluded-fraction", max_excluded_fraction),
            ("--max-lost-fraction", max_lost_fraction),
        ] {
            if value.is_nan() || value < 0.0 {
                return Err(UsageError::new(format!(
                    "{flag} {value}: a limit must be a number zero or more"
                )));
            }
        }
        Ok(Self {
            max_rms_rad,
            max_excluded_fraction,
            max_lost_fraction,
        })
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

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
        limits: &Limits,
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
        for (what, digits, fraction, limit) in [
            (
                "excluded",
                2,
                excluded_fraction,
                limits.max_excluded_fraction,
            ),
            ("lost", 3, lost_fraction, limits.max_lost_fraction),
        ] {
            if fraction > limit {
                findings.push(format!(
                    "{:.digits$}% of samples {what}, limit {:.digits$}%",
                    100.0 * fraction,
                    100.0 * limit
                ));
                data_quality_ok = false;
            }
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn limits_refuse_nan_and_negative_naming_the_flag() {
        assert_eq!(Limits::new(0.05, 0.05, 0.001).unwrap(), Limits::default());
        assert!(Limits::new(f64::INFINITY, 0.0, 0.0).is_ok());
        for (args, flag) in [
            ((f64::NAN, 0.1, 0.1), "--max-rms-rad"),
            ((0.1, -0.5, 0.1), "--max-excluded-fraction"),
            ((0.1, 0.1, f64::NAN), "--max-lost-fraction"),
        ] {
            let e = Limits::new(args.0, args.1, args.2).unwrap_err();
            assert!(e.0.starts_with(flag), "{e}");
        }
    }
}
