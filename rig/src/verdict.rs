//! Acceptance: the limits a run is judged against, the [`Verdict`] and the
//! [`Outcome`] of a command. Only `main` turns an outcome into an exit code
//! (0 passed, 3 accuracy outside the limits, 4 data quality below them).

use serde::Serialize;

use crate::error::UsageError;
use crate::pipeline::SequenceCheck;
use crate::text::num;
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

/// Acceptance limits. Each is a number zero or more (infinity: no limit);
/// the fractions at most 1.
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

/// The flags that set the limits, in [`Limits`] field order.
pub const LIMIT_FLAGS: [&str; 3] = [
    "--max-rms-rad",
    "--max-excluded-fraction",
    "--max-lost-fraction",
];

/// A limit that cannot be used: its name (a flag, or a file, line and key)
/// and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} {}: {why}", num(*value))]
pub struct LimitError {
    /// Where the limit came from: `--max-rms-rad`, `f.toml, line 3, key max_rms_rad`.
    pub name: String,
    /// The value given.
    pub value: f64,
    /// What it must be.
    pub why: &'static str,
}

/// Checks one limit: a number zero or more (infinity: no limit); a
/// `fraction` also at most 1. `name` says where it came from.
pub fn check_limit(name: &str, value: f64, fraction: bool) -> Result<f64, LimitError> {
    let why = if value.is_nan() || value < 0.0 {
        Some(if fraction {
            "a limit must be a fraction from 0 to 1"
        } else {
            "a limit must be a number zero or more"
        })
    } else if fraction && value > 1.0 {
        Some("a limit must be a fraction from 0 to 1")
    } else {
        None
    };
    match why {
        Some(why) => Err(LimitError {
            name: name.to_string(),
            value,
            why,
        }),
        None => Ok(value),
    }
}

impl Limits {
    /// The defaults: 0.05 rad (what closed-loop stimulation needs), 5 %
    /// excluded, 0.1 % lost.
    pub const DEFAULT: Limits = Limits {
        max_rms_rad: 0.05,
        max_excluded_fraction: 0.05,
        max_lost_fraction: 0.001,
    };

    /// Checked limits from the flags: NaN or a negative limit, or a
    /// fraction above 1, is a usage error naming the flag.
    pub fn new(
        max_rms_rad: f64,
        max_excluded_fraction: f64,
        max_lost_fraction: f64,
    ) -> Result<Self, UsageError> {
        Self::named(
            LIMIT_FLAGS,
            [max_rms_rad, max_excluded_fraction, max_lost_fraction],
        )
        .map_err(|e| UsageError::new(e.to_string()))
    }

    /// Checked limits from anywhere (flags, a file): `names` say where each
    /// came from, in field order, and name the one refused.
    pub fn named(names: [&str; 3], values: [f64; 3]) -> Result<Self, LimitError> {
        Ok(Self {
            max_rms_rad: check_limit(names[0], values[0], false)?,
            max_excluded_fraction: check_limit(names[1], values[1], true)?,
            max_lost_fraction: check_limit(names[2], values[2], true)?,
        })
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// A validation needs at least this many samples compared with the
/// reference (the delay search needs ten away from the ends).
pub const MIN_SAMPLES: usize = 10;

/// What data quality is judged on beside the validation's own counts.
#[derive(Debug, Clone, Copy, Default)]
pub struct DataQuality<'a> {
    /// Sequence accounting (recordings).
    pub sequence: Option<&'a SequenceCheck>,
    /// Problems found while reading (an incomplete or short recording,
    /// timing, …): each fails data quality.
    pub problems: &'a [String],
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
    pub fn judge(v: &Validation, quality: &DataQuality<'_>, limits: &Limits) -> Self {
        let rms_rad = v.aligned.lowpass.or(v.lowpass).map(|s| s.rms);
        let excluded_fraction = if v.total > 0 {
            v.excluded as f64 / v.total as f64
        } else {
            1.0
        };
        let lost = quality.sequence.map(|s| s.lost).unwrap_or(0) as f64;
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
                    "rms error {r:.4} rad exceeds the limit {} rad",
                    num(limits.max_rms_rad)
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
                    "{:.digits$}% of samples {what}, limit {}%",
                    100.0 * fraction,
                    num(100.0 * limit)
                ));
                data_quality_ok = false;
            }
        }
        if v.samples < MIN_SAMPLES {
            findings.push(format!(
                "too few samples: {} compared with the reference, of {} (a validation needs at \
                 least {MIN_SAMPLES})",
                v.samples, v.total
            ));
            data_quality_ok = false;
        }
        for p in quality.problems {
            findings.push(p.clone());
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

    #[test]
    fn issue8_limits_from_anywhere_are_checked_the_same_way() {
        // A file's limits are named by file, line and key; fractions above
        // 1 are not fractions; the value is printed shortly.
        let names = [
            "l.toml, line 2, key max_rms_rad",
            "l.toml, line 3, key x",
            "l.toml, line 4, key y",
        ];
        let e = Limits::named(names, [0.1, 1.0219999999999998, 0.0]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "l.toml, line 3, key x 1.022: a limit must be a fraction from 0 to 1"
        );
        let e = Limits::named(names, [f64::NAN, 0.0, 0.0]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("l.toml, line 2, key max_rms_rad NaN:"),
            "{e}"
        );
        let e = Limits::new(0.1, 0.1, 1e300).unwrap_err();
        assert_eq!(
            e.0,
            "--max-lost-fraction 1e300: a limit must be a fraction from 0 to 1"
        );
        assert!(Limits::named(names, [f64::INFINITY, 1.0, 0.0]).is_ok());
    }
}
