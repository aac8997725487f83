//! The run's outcome, after OpenHTF and TestStand: PASS (exit 0), FAIL —
//! the board is outside a limit (exit 3), ERROR — the station failed:
//! source lost, drive fault, recording unwritable (exit 1), ABORTED —
//! operator, Ctrl-C, SIGTERM (exit 1), and DATA_QUALITY — the data are not
//! good enough to judge the board (exit 4). A run that measured nothing
//! never passes; a passing run with a measurement in its marginal band is
//! marked marginal. Only `main` chooses the exit code; [`RunOutcome::exit_code`]
//! says which it will be, for the run record.

use serde::Serialize;

use super::measure::{Class, Verdict};
use super::record::MeasurementRecord;

/// How a run ended, before its measurements are judged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    /// Every phase ran.
    Completed,
    /// Stopped from outside (Ctrl-C, SIGTERM, the operator): why.
    Aborted(String),
    /// The station failed: why.
    Error(String),
}

/// The run's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum RunOutcome {
    /// Every measurement passed.
    Pass,
    /// A measurement of the board's accuracy failed.
    Fail,
    /// The station failed.
    Error,
    /// Stopped from outside.
    Aborted,
    /// A data-quality measurement failed, or one could not be taken, or
    /// nothing was measured.
    DataQuality,
}

impl RunOutcome {
    /// `PASS`, `FAIL`, `ERROR`, `ABORTED`, `DATA_QUALITY`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Pass => "PASS",
            Self::Fail => "FAIL",
            Self::Error => "ERROR",
            Self::Aborted => "ABORTED",
            Self::DataQuality => "DATA_QUALITY",
        }
    }

    /// The exit code `main` gives it.
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Pass => 0,
            Self::Fail => 3,
            Self::Error | Self::Aborted => 1,
            Self::DataQuality => 4,
        }
    }
}

/// The run judged: outcome, marginal mark, findings in words.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Judgement {
    /// The outcome.
    pub outcome: RunOutcome,
    /// A passing run with a measurement in its marginal band.
    pub marginal: bool,
    /// Why it did not pass (and marginal measurements), in words.
    pub findings: Vec<String>,
}

/// Judges `measurements` after `ending`. The order: a stop from outside,
/// then a station failure, then data quality (figures from data not good
/// enough are not trusted), then accuracy.
pub fn judge(measurements: &[MeasurementRecord], ending: &Ending) -> Judgement {
    let mut findings = Vec::new();
    for m in measurements {
        let value = match m.value {
            Some(v) => format!("{v:.6} {}", m.units),
            None => "no value".into(),
        };
        match (m.outcome, m.marginal) {
            (Verdict::Fail, _) => findings.push(format!(
                "{} ({}, phase {}): FAIL: {value}, limit {} {}",
                m.id, m.what, m.phase, m.limit_text, m.units
            )),
            (Verdict::Unset, _) => findings.push(format!(
                "{} ({}, phase {}): UNSET: {}",
                m.id,
                m.what,
                m.phase,
                m.note.as_deref().unwrap_or("not measured")
            )),
            (Verdict::Pass, true) => findings.push(format!(
                "{} ({}, phase {}): marginal: {value}, limit {} {}",
                m.id, m.what, m.phase, m.limit_text, m.units
            )),
            _ => {}
        }
    }
    let failed = |class: Class| {
        measurements
            .iter()
            .any(|m| m.class == class && m.outcome == Verdict::Fail)
    };
    let unset = measurements.iter().any(|m| m.outcome == Verdict::Unset);
    let outcome = match ending {
        Ending::Aborted(why) => {
            findings.insert(0, format!("aborted: {why}"));
            RunOutcome::Aborted
        }
        Ending::Error(why) => {
            findings.insert(0, format!("station error: {why}"));
            RunOutcome::Error
        }
        Ending::Completed if measurements.is_empty() => {
            findings.push("nothing was measured: a run that measured nothing never passes".into());
            RunOutcome::DataQuality
        }
        Ending::Completed if failed(Class::DataQuality) || unset => RunOutcome::DataQuality,
        Ending::Completed if failed(Class::Accuracy) => RunOutcome::Fail,
        Ending::Completed => RunOutcome::Pass,
    };
    let marginal = outcome == RunOutcome::Pass && measurements.iter().any(|m| m.marginal);
    Judgement {
        outcome,
        marginal,
        findings,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn m(id: &str, class: Class, outcome: Verdict, marginal: bool) -> MeasurementRecord {
        MeasurementRecord {
            id: id.into(),
            phase: "p".into(),
            what: "knee-rms".into(),
            class,
            outcome,
            marginal,
            ..MeasurementRecord::default()
        }
    }

    #[test]
    fn outcomes_in_order() {
        use Verdict::*;
        let pass = m("A-1", Class::Accuracy, Pass, false);
        let fail = m("A-2", Class::Accuracy, Fail, false);
        let dq = m("D-1", Class::DataQuality, Fail, false);
        let unset = m("A-3", Class::Accuracy, Unset, false);
        let marg = m("A-4", Class::Accuracy, Pass, true);
        let c = Ending::Completed;
        assert_eq!(
            judge(std::slice::from_ref(&pass), &c).outcome,
            RunOutcome::Pass
        );
        assert_eq!(judge(&[], &c).outcome, RunOutcome::DataQuality);
        let j = judge(&[pass.clone(), fail.clone()], &c);
        assert_eq!(j.outcome, RunOutcome::Fail);
        assert!(j.findings[0].starts_with("A-2"), "{:?}", j.findings);
        assert_eq!(
            judge(&[fail.clone(), dq], &c).outcome,
            RunOutcome::DataQuality
        );
        assert_eq!(
            judge(&[pass.clone(), unset], &c).outcome,
            RunOutcome::DataQuality
        );
        let j = judge(&[pass.clone(), marg.clone()], &c);
        assert_eq!((j.outcome, j.marginal), (RunOutcome::Pass, true));
        let j = judge(&[fail, marg], &c);
        assert!(!j.marginal);
        let j = judge(
            std::slice::from_ref(&pass),
            &Ending::Aborted("Ctrl-C".into()),
        );
        assert_eq!(j.outcome, RunOutcome::Aborted);
        assert_eq!(
            judge(&[pass], &Ending::Error("lost".into())).outcome,
            RunOutcome::Error
        );
        assert_eq!(
            [
                RunOutcome::Pass,
                RunOutcome::Fail,
                RunOutcome::Error,
                RunOutcome::Aborted,
                RunOutcome::DataQuality
            ]
            .map(RunOutcome::exit_code),
            [0, 3, 1, 1, 4]
        );
    }
}
