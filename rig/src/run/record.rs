//! `DIR/run.json`, the run record: every measurement with its limit, value,
//! outcome and requirement id; station, DUT, operator; software version and
//! commit; SHA-256 of the plan, rig, board, calibration and recording;
//! board firmware from STATUS; start and end time; the outcome and why.
//! Schema `rig.run/1` (docs/sequencer.md).

use std::io::Read;
use std::path::Path;

use anyhow::{anyhow, Result};
use serde::Serialize;
use sha2::{Digest, Sha256};

use super::measure::{Class, Verdict};
use super::outcome::RunOutcome;

/// The schema name and version of `run.json`.
pub const SCHEMA: &str = "rig.run/1";

/// The git commit the binary was built from (`build.rs`; empty when unknown).
pub const GIT_COMMIT: &str = env!("RIG_GIT_COMMIT");

/// One measurement in the record.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct MeasurementRecord {
    /// Requirement id.
    pub id: String,
    /// The phase it belongs to.
    pub phase: String,
    /// What was measured (`knee-rms`, …).
    pub what: String,
    /// Knee errors: `raw` or `lowpass`.
    pub filter: Option<String>,
    /// Knee errors: delay-compensated.
    pub aligned: Option<bool>,
    /// Accuracy or data quality.
    pub class: Class,
    /// Units of value and limits.
    pub units: String,
    /// TestStand comparison kind.
    pub comparison: String,
    /// Low limit.
    pub low: Option<f64>,
    /// High limit.
    pub high: Option<f64>,
    /// Marginal band, low side.
    pub marginal_low: Option<f64>,
    /// Marginal band, high side.
    pub marginal_high: Option<f64>,
    /// The limit in words.
    pub limit_text: String,
    /// The value (None: not measured).
    pub value: Option<f64>,
    /// PASS, FAIL, UNSET.
    pub outcome: Verdict,
    /// In its marginal band.
    pub marginal: bool,
    /// How the value was taken, where it matters.
    pub note: Option<String>,
    /// Samples it was taken over.
    pub samples: usize,
    /// Line of the measurement in the plan.
    pub plan_line: usize,
    /// Free text from the plan.
    pub description: Option<String>,
}

impl MeasurementRecord {
    /// `spec` of phase `phase` with its limit, not (yet) taken: UNSET.
    pub fn unset(phase: &str, spec: &super::plan::MeasurementSpec) -> Self {
        Self {
            id: spec.id.clone(),
            phase: phase.to_string(),
            what: spec.what.quantity.name().into(),
            filter: spec.what.filter.map(|f| match f {
                super::measure::Filter::Raw => "raw".into(),
                super::measure::Filter::Lowpass => "lowpass".into(),
            }),
            aligned: spec.what.aligned,
            class: spec.what.quantity.class(),
            units: spec.units.name().into(),
            comparison: format!("{:?}", spec.limit.comparison),
            low: spec.limit.low,
            high: spec.limit.high,
            marginal_low: spec.limit.marginal_low,
            marginal_high: spec.limit.marginal_high,
            limit_text: spec.limit.describe(),
            plan_line: spec.line,
            description: spec.description.clone(),
            ..Self::default()
        }
    }
}

/// A file the run used or made.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileRecord {
    /// Its path as given.
    pub path: String,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
}

impl FileRecord {
    /// `path` and the SHA-256 of its bytes.
    pub fn of(path: &Path) -> Result<Self> {
        Ok(Self {
            path: path.display().to_string(),
            sha256: sha256_file(path)?,
        })
    }
}

/// Hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Hex SHA-256 of a file, read in pieces.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|e| {
        anyhow!(
            "cannot read {}: {}",
            path.display(),
            crate::output::io_cause(&e)
        )
    })?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(|e| {
            anyhow!(
                "cannot read {}: {}",
                path.display(),
                crate::output::io_cause(&e)
            )
        })?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// A phase as it ran.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseRecord {
    /// Name.
    pub name: String,
    /// Kind.
    pub kind: String,
    /// Start on the run's clock, s.
    pub start_s: f64,
    /// End on the run's clock, s (None: not reached or cut short).
    pub end_s: Option<f64>,
    /// Samples received in it.
    pub samples: u64,
    /// Samples lost in it (sequence gaps).
    pub lost: u64,
    /// Decode problems in it.
    pub problems: u64,
    /// Whether it ran to its end.
    pub completed: bool,
}

/// Software that made the record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SoftwareRecord {
    /// `rig`.
    pub name: &'static str,
    /// Crate version.
    pub version: &'static str,
    /// Git commit (empty when unknown at build time).
    pub commit: &'static str,
}

impl SoftwareRecord {
    /// This build.
    pub fn this() -> Self {
        Self {
            name: "rig",
            version: env!("CARGO_PKG_VERSION"),
            commit: GIT_COMMIT,
        }
    }
}

/// The calibration given with `--cal`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibrationRecord {
    /// The file.
    #[serde(flatten)]
    pub file: FileRecord,
    /// Whether it was applied (it always is once accepted: channels and
    /// sites corrected before the estimator, its resolver zero used).
    pub applied: bool,
    /// What was applied, in words.
    pub note: String,
}

/// The hip drive during the run, as the guard saw it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveRecord {
    /// Why the guard stopped the drive (null: it did not; the run ended
    /// with the teardown's park and disable).
    pub stop: Option<crate::drive::Stop>,
    /// MOTOR_CMD messages sent (motion and disable).
    pub commands_sent: u64,
    /// The last MOTOR_FB's state bits (0 enabled, 1 fault, 2 watchdog
    /// tripped); null without feedback.
    pub last_feedback_state: Option<u8>,
    /// The last MOTOR_FB showed the drive disabled (null without feedback).
    pub disabled_at_end: Option<bool>,
}

/// The files of the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Files {
    /// The plan.
    pub plan: FileRecord,
    /// The rig file (`path` is `nominal` without `--rig`; its hash is of the text used).
    pub rig: FileRecord,
    /// The board file (simulated boards given `--board`).
    pub board: Option<FileRecord>,
    /// The calibration (`--cal`).
    pub calibration: Option<CalibrationRecord>,
    /// The recording (None when it could not be finished).
    pub recording: Option<FileRecord>,
    /// The events journal.
    pub events: String,
}

/// The source of the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SourceRecord {
    /// `--source` as given.
    pub spec: String,
    /// What the source said it is.
    pub info: Option<drivers::SourceInfo>,
    /// Board firmware from the latest STATUS (`major.minor`).
    pub firmware: Option<String>,
    /// How the motion was produced.
    pub motion: String,
    /// Seed of the simulation (simulated rigs).
    pub seed: Option<u64>,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRecord {
    /// [`SCHEMA`].
    pub schema: &'static str,
    /// The plan's name and version.
    pub plan: PlanRef,
    /// PASS, FAIL, ERROR, ABORTED, DATA_QUALITY.
    pub outcome: RunOutcome,
    /// A passing run with a marginal measurement.
    pub marginal: bool,
    /// The exit code of `rig run`.
    pub exit_code: u8,
    /// Why it stopped: `completed`, or the abort or error.
    pub stopped: String,
    /// Why it did not pass, in words.
    pub findings: Vec<String>,
    /// `--station`.
    pub station: Option<String>,
    /// `--dut`.
    pub dut: Option<String>,
    /// `--operator`.
    pub operator: Option<String>,
    /// This software.
    pub software: SoftwareRecord,
    /// The source.
    pub source: SourceRecord,
    /// The files, with their SHA-256.
    pub files: Files,
    /// Start (UTC, ISO 8601).
    pub start_time: String,
    /// End (UTC, ISO 8601).
    pub end_time: String,
    /// Board time of the run, s.
    pub duration_s: f64,
    /// The phases as they ran.
    pub phases: Vec<PhaseRecord>,
    /// Every measurement of the plan, taken or not.
    pub measurements: Vec<MeasurementRecord>,
    /// The resolver zero used, rad (None: no rest samples).
    pub resolver_zero_rad: Option<f64>,
    /// The rig file's `[safety]` limits: the plan was checked against
    /// them, and the drive guard enforced them while it ran.
    pub safety: crate::drive::SafetyLimits,
    /// The hip drive (null: the station has no drive).
    pub drive: Option<DriveRecord>,
    /// The calibration fitted from the plan's static phases and its
    /// residuals (null: no static phase, or it could not be fitted).
    pub calibration_fit: Option<serde_json::Value>,
}

/// The plan in the record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanRef {
    /// `[plan] name`.
    pub name: String,
    /// `[plan] version`.
    pub version: Option<String>,
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn sha256_of_known_strings() {
        // FIPS 180-2 test vectors.
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        std::fs::write(&p, b"abc").unwrap();
        assert_eq!(sha256_file(&p).unwrap(), sha256_hex(b"abc"));
    }
}
