//! From a recording to the report's [`Doc`]: one streaming pass (the
//! validation's, [`input::for_validation_observed`]) collects the metadata,
//! the run's events, STATUS firmware and decode problems beside the compact
//! sample store; the figures are the validation's ([`validate_store`]); one
//! more pass over the store ([`visit_series`]) fills per-pixel-column
//! envelopes and histograms for the plots — the series are never held.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use estimator::angle::wrap_pi;
use estimator::Phase;
use serde::Serialize;
use serde_json::Value;

use crate::input;
use crate::mcap_read::Event;
use crate::recording::{parse_message, META_DECODE, META_RUN, TOPIC_PROBLEMS, TOPIC_STATUS};
use crate::run::record::{sha256_file, sha256_hex};
use crate::svg::{Axis, Envelope, Plot, Series};
use crate::validate::{
    check_lowpass, validate_store, visit_series, Stats, Validation, ValidationOptions,
};
use crate::verdict::{DataQuality, Limits, Outcome, Verdict};

/// Schema of the canonical record.
pub const RECORD_SCHEMA: &str = "rig.report-record/1";
/// Metadata record of a calibration (the calibration's `rig.calibration`).
pub const META_CALIBRATION: &str = "rig.calibration";
/// Metadata records shown as sensitivity and budget summaries, when present.
pub const META_ANALYSIS: [&str; 2] = ["rig.sensitivity", "rig.budget"];

/// How the report is made.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// `--rig`: analyse with this rig file instead of the recording's.
    pub rig: Option<std::path::PathBuf>,
    /// `--cal`: analyse with this calibration instead of the recording's.
    pub cal: Option<std::path::PathBuf>,
    /// `--lowpass-hz` (else the plan's, else 5 Hz).
    pub lowpass_hz: Option<f64>,
    /// Use the intact part of a damaged recording.
    pub recover: bool,
    /// Limits of a recording made without a plan (`rig validate`'s).
    pub limits: Limits,
}

/// Traceability.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Trace {
    /// The recording's file name.
    pub recording: String,
    /// SHA-256 of the recording's bytes.
    pub recording_sha256: String,
    /// Software that made the recording (name version, commit).
    pub software: Option<String>,
    /// Its git commit.
    pub software_commit: Option<String>,
    /// Software that made this report.
    pub report_software: String,
    /// The plan's name and version.
    pub plan: Option<String>,
    /// SHA-256 of the plan text.
    pub plan_sha256: Option<String>,
    /// SHA-256 of the rig file text stored in the recording.
    pub rig_sha256: Option<String>,
    /// SHA-256 of the (simulated) board file text.
    pub board_sha256: Option<String>,
    /// SHA-256 of the calibration.
    pub calibration_sha256: Option<String>,
    /// Board firmware from STATUS.
    pub firmware: Option<String>,
    /// Source.
    pub source: Option<String>,
    /// Seed of a simulation.
    pub seed: Option<u64>,
    /// `--station`.
    pub station: Option<String>,
    /// `--dut`.
    pub dut: Option<String>,
    /// `--operator`.
    pub operator: Option<String>,
    /// First event of the run (UTC).
    pub start: Option<String>,
    /// Last event the recording holds (UTC).
    pub end: Option<String>,
}

/// The verdict and why.
#[derive(Debug, Clone, Serialize)]
pub struct VerdictDoc {
    /// PASS, FAIL, DATA_QUALITY, ERROR, ABORTED.
    pub outcome: String,
    /// Passing, with a measurement in its marginal band.
    pub marginal: bool,
    /// Why, in words.
    pub why: Vec<String>,
}

/// One row of the requirements table.
#[derive(Debug, Clone, Serialize)]
pub struct Requirement {
    /// Requirement id.
    pub id: String,
    /// Phase.
    pub phase: String,
    /// What is measured.
    pub description: String,
    /// The limit in words.
    pub limit: String,
    /// Value.
    pub value: Option<f64>,
    /// Units.
    pub units: String,
    /// PASS, FAIL, UNSET.
    pub outcome: String,
    /// In its marginal band.
    pub marginal: bool,
    /// Anchor of the evidence plot.
    pub evidence: String,
}

/// A phase.
#[derive(Debug, Clone, Serialize)]
pub struct PhaseInfo {
    /// Name.
    pub name: String,
    /// Kind from the plan (`rest`, `forced`, …), if known.
    pub kind: Option<String>,
    /// Start, s.
    pub start_s: f64,
    /// End, s.
    pub end_s: Option<f64>,
    /// Forced phases: the sine's frequency, Hz.
    pub frequency_hz: Option<f64>,
    /// Anchor of its section.
    pub anchor: String,
}

/// Error against frequency, one forced phase.
#[derive(Debug, Clone, Serialize)]
pub struct ForcedPoint {
    /// Phase.
    pub phase: String,
    /// Frequency, Hz.
    pub frequency_hz: f64,
    /// Raw error statistics, rad.
    pub raw: Option<Stats>,
    /// Low-passed error statistics, rad.
    pub lowpass: Option<Stats>,
}

/// Data quality.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Quality {
    /// Samples read.
    pub total: usize,
    /// Samples used.
    pub used: usize,
    /// Samples excluded.
    pub excluded: usize,
    /// Excluded by reason.
    pub excluded_by_reason: BTreeMap<String, usize>,
    /// Lost (sequence gaps).
    pub lost: Option<u64>,
    /// Repeated or backwards sequence numbers.
    pub repeated_or_backwards: Option<u64>,
    /// Decode problems by `layer/kind`: how much.
    pub decode_problems: BTreeMap<String, u64>,
    /// The recording's `rig.decode` totals.
    pub decode_totals: BTreeMap<String, String>,
    /// Timing problems by kind: occurrences.
    pub timing: BTreeMap<String, u64>,
    /// Sample period, µs.
    pub period_us: Option<f64>,
    /// Findings in words (timing, reading, ending).
    pub findings: Vec<String>,
}

/// One calibration parameter.
#[derive(Debug, Clone, Serialize)]
pub struct CalParam {
    /// Dotted key.
    pub key: String,
    /// Value as written.
    pub value: String,
    /// Its standard deviation, if the file gives one.
    pub sigma: Option<String>,
}

/// The calibration the recording was made with.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CalDoc {
    /// SHA-256 (as stored, else of the text).
    pub sha256: Option<String>,
    /// Where it came from.
    pub origin: Option<String>,
    /// Parameters with uncertainties.
    pub parameters: Vec<CalParam>,
    /// Residuals.
    pub residuals: Vec<CalParam>,
    /// What the recording says about its scaling, when it has no calibration.
    pub note: Option<String>,
}

/// The canonical record: everything the report shows.
#[derive(Debug, Clone, Serialize)]
pub struct Record {
    /// [`RECORD_SCHEMA`].
    pub schema: &'static str,
    /// The verdict.
    pub verdict: VerdictDoc,
    /// Traceability.
    pub trace: Trace,
    /// Requirements.
    pub requirements: Vec<Requirement>,
    /// Phases in time order.
    pub phases: Vec<PhaseInfo>,
    /// The validation's figures (as `rig validate --json`).
    pub validation: Validation,
    /// Error against frequency.
    pub forced: Vec<ForcedPoint>,
    /// Data quality.
    pub quality: Quality,
    /// Calibration.
    pub calibration: CalDoc,
    /// Sensitivity and budget summaries stored in the recording.
    pub analysis: BTreeMap<String, BTreeMap<String, String>>,
    /// Sensitivity and error budget computed for the recording.
    pub error_analysis: super::budget::ErrorAnalysis,
}

/// A plot of the report.
#[derive(Debug, Clone)]
pub struct PlotDoc {
    /// Its anchor.
    pub id: String,
    /// Caption.
    pub caption: String,
    /// The SVG.
    pub svg: String,
}

/// A report: the record, its hash, and the plots per section.
#[derive(Debug, Clone)]
pub struct Doc {
    /// The canonical record.
    pub record: Record,
    /// Its canonical JSON text.
    pub record_json: String,
    /// SHA-256 of `record_json`.
    pub record_sha256: String,
    /// Whole-run plots.
    pub overview: Vec<PlotDoc>,
    /// Per phase (in [`Record::phases`] order).
    pub phase_plots: Vec<Vec<PlotDoc>>,
    /// Error against frequency.
    pub forced_plot: Option<PlotDoc>,
}

/// What the side of the reading pass collects.
#[derive(Default)]
struct Side {
    meta: BTreeMap<String, BTreeMap<String, String>>,
    events: Vec<Value>,
    firmware: Option<String>,
    problems: BTreeMap<String, u64>,
    samples: super::budget::Collector,
}

impl Side {
    /// Sees what the validation's pass hands on: chunks holding only
    /// `input::NOT_NEEDED_FOR_VALIDATION` topics are not read, so nothing
    /// here may need those topics.
    fn see(&mut self, ev: &Event<'_>) {
        self.samples.see(ev);
        match ev {
            Event::Metadata { name, entries } => {
                self.meta
                    .entry((*name).to_string())
                    .or_insert_with(|| (*entries).clone());
            }
            Event::Message { topic, data, .. } => match *topic {
                crate::run::journal::TOPIC_RUN_EVENTS => {
                    if let Ok(v) = parse_message::<Value>(data) {
                        if self.events.len() < 100_000 {
                            self.events.push(v);
                        }
                    }
                }
                TOPIC_STATUS => {
                    if let Ok(v) = parse_message::<Value>(data) {
                        if let (Some(a), Some(b)) = (v["fw_major"].as_u64(), v["fw_minor"].as_u64())
                        {
                            self.firmware = Some(format!("{a}.{b}"));
                        }
                    }
                }
                TOPIC_PROBLEMS => {
                    if let Ok(v) = parse_message::<Value>(data) {
                        let key = format!(
                            "{}/{}",
                            v["layer"].as_str().unwrap_or("?"),
                            v["kind"].as_str().unwrap_or("?")
                        );
                        *self.problems.entry(key).or_default() += v["count"].as_u64().unwrap_or(1);
                    }
                }
                _ => {}
            },
        }
    }

    fn event(&self, name: &str) -> Option<&Value> {
        self.events.iter().find(|e| e["event"] == name)
    }
}

fn s(v: &Value) -> Option<String> {
    match v {
        Value::String(s) => Some(s.clone()),
        Value::Null => None,
        other => Some(other.to_string()),
    }
}

/// `name` as an HTML anchor.
pub fn slug(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect()
}

/// Reads `recording` and makes the report.
pub fn gather(recording: &Path, opts: &Options) -> Result<Doc> {
    // The recording's SHA-256 is a second read of the whole file: on a
    // regular file it runs on its own thread beside the validation's pass
    // (the page cache serves both; about 0.6 s of a 30-minute 2 kHz
    // report). Anything else (a pipe) is hashed after, as before.
    let hashing = std::fs::metadata(recording)
        .is_ok_and(|m| m.is_file())
        .then(|| {
            let path = recording.to_path_buf();
            std::thread::spawn(move || sha256_file(&path))
        });
    let mut side = Side::default();
    let vin = input::for_validation_observed(
        recording,
        opts.rig.as_deref(),
        opts.cal.as_deref(),
        opts.recover,
        &mut |e| {
            side.see(e);
            Ok(())
        },
    )?;
    let name = recording.display().to_string();
    let plan_toml: Option<toml::Value> = side
        .meta
        .get(crate::run::META_PLAN)
        .and_then(|m| m.get("text"))
        .and_then(|t| t.parse().ok());
    let plan_lowpass = plan_toml
        .as_ref()
        .and_then(|p| p.get("setup")?.get("lowpass_hz")?.as_float());
    let lowpass_hz = check_lowpass(
        opts.lowpass_hz.or(plan_lowpass),
        vin.store.sample_rate_hz(),
        &name,
    )?;
    let vopts = ValidationOptions {
        lowpass_hz,
        ..ValidationOptions::default()
    };
    let v = validate_store(
        &vin.store,
        vin.excluded.by_reason.clone(),
        &vin.phases,
        &vopts,
    );

    // Phases, with their kind and frequency from the plan.
    let plan_phases: Vec<&toml::Value> = plan_toml
        .as_ref()
        .and_then(|p| p.get("phase")?.as_array())
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    let mut phases: Vec<PhaseInfo> = vin
        .phases
        .iter()
        .map(|p| {
            let pp = plan_phases
                .iter()
                .find(|x| x.get("name").and_then(|n| n.as_str()) == Some(p.name.as_str()));
            let kind = pp.and_then(|x| x.get("kind")?.as_str()).map(str::to_string);
            let frequency_hz = pp.and_then(|x| {
                let sines = x.get("sines")?.as_array()?;
                let f = sines.first()?.get("frequency_hz")?;
                f.as_float().or_else(|| f.as_integer().map(|i| i as f64))
            });
            PhaseInfo {
                name: p.name.clone(),
                kind,
                start_s: p.start_s,
                end_s: p.end_s,
                frequency_hz,
                anchor: format!("phase-{}", slug(&p.name)),
            }
        })
        .collect();
    phases.sort_by(|a, b| a.start_s.total_cmp(&b.start_s).then(a.name.cmp(&b.name)));
    let forced: Vec<ForcedPoint> = phases
        .iter()
        .filter_map(|p| {
            let f = p.frequency_hz?;
            let r = v.phases.get(&p.name)?;
            Some(ForcedPoint {
                phase: p.name.clone(),
                frequency_hz: f,
                raw: r.raw,
                lowpass: r.lowpass,
            })
        })
        .collect();

    // Data quality.
    let mut findings = vin.problems.clone();
    if let Some(t) = &vin.timing {
        findings.extend(t.notes());
    }
    let quality = Quality {
        total: v.total,
        used: v.samples,
        excluded: v.excluded,
        excluded_by_reason: v.excluded_by_reason.clone(),
        lost: vin.sequence.map(|q| q.lost),
        repeated_or_backwards: vin.sequence.map(|q| q.repeated_or_backwards),
        decode_problems: side.problems.clone(),
        decode_totals: side.meta.get(META_DECODE).cloned().unwrap_or_default(),
        timing: vin
            .timing
            .as_ref()
            .map(|t| t.kinds.iter().map(|(k, n)| (k.clone(), n.count)).collect())
            .unwrap_or_default(),
        period_us: vin.timing.as_ref().and_then(|t| t.period_us),
        findings,
    };

    // Requirements and verdict.
    let limits_verdict = Verdict::judge(
        &v,
        &DataQuality {
            sequence: vin.sequence.as_ref(),
            problems: &vin.problems,
        },
        &opts.limits,
    );
    let (requirements, verdict) = match side.meta.get(crate::run::META_MEASUREMENTS) {
        Some(m) => run_requirements(m, &side),
        None => validate_requirements(&limits_verdict),
    };

    // Traceability.
    let run_meta = side.meta.get(META_RUN);
    let meta_str = |k: &str| run_meta.and_then(|m| m.get(k)).cloned();
    let started = side.event("run_started");
    let sw = started.map(|e| &e["software"]);
    let plan_meta = side.meta.get(crate::run::META_PLAN);
    let plan_ver = plan_toml
        .as_ref()
        .and_then(|p| p.get("plan")?.get("version")?.as_str().map(str::to_string));
    let cal_override = match &opts.cal {
        Some(p) => Some(cal_override(p)?),
        None => None,
    };
    let cal_meta = cal_override.as_ref().or(side.meta.get(META_CALIBRATION));
    let calibration = calibration(cal_meta, meta_str("calibration"));
    let trace = Trace {
        recording: recording
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default(),
        recording_sha256: match hashing {
            Some(h) => h
                .join()
                .map_err(|_| anyhow::anyhow!("hashing {} failed", recording.display()))??,
            None => sha256_file(recording)?,
        },
        software: sw
            .and_then(|s| {
                Some(format!(
                    "{} {}",
                    s["name"].as_str()?,
                    s["version"].as_str()?
                ))
            })
            .or_else(|| meta_str("software")),
        software_commit: sw.and_then(|s| s["commit"].as_str()).map(str::to_string),
        report_software: format!(
            "rig {} (commit {})",
            env!("CARGO_PKG_VERSION"),
            if crate::run::record::GIT_COMMIT.is_empty() {
                "unknown"
            } else {
                crate::run::record::GIT_COMMIT
            }
        ),
        plan: plan_meta
            .and_then(|m| m.get("name"))
            .map(|n| match &plan_ver {
                Some(ver) => format!("{n} version {ver}"),
                None => n.clone(),
            }),
        plan_sha256: plan_meta.and_then(|m| m.get("sha256")).cloned(),
        rig_sha256: meta_str("rig_toml").map(|t| sha256_hex(t.as_bytes())),
        board_sha256: meta_str("board_toml").map(|t| sha256_hex(t.as_bytes())),
        calibration_sha256: calibration.sha256.clone(),
        firmware: side.firmware.clone(),
        source: meta_str("source"),
        seed: meta_str("seed").and_then(|s| s.parse().ok()),
        station: started.and_then(|e| s(&e["station"])),
        dut: started.and_then(|e| s(&e["dut"])),
        operator: started.and_then(|e| s(&e["operator"])),
        start: side.events.first().and_then(|e| s(&e["time"])),
        end: side.events.last().and_then(|e| s(&e["time"])),
    };
    let error_analysis = super::budget::analyse(
        std::mem::take(&mut side.samples),
        &side.meta,
        opts.rig.as_deref(),
        opts.cal.as_deref(),
        &trace.recording,
    );
    let analysis = META_ANALYSIS
        .iter()
        .filter_map(|k| Some((k.to_string(), side.meta.get(*k)?.clone())))
        .collect();

    let record = Record {
        schema: RECORD_SCHEMA,
        verdict,
        trace,
        requirements,
        phases,
        validation: v,
        forced,
        quality,
        calibration,
        analysis,
        error_analysis,
    };
    let record_json = serde_json::to_string(&serde_json::to_value(&record)?)?;
    let record_sha256 = sha256_hex(record_json.as_bytes());
    let (overview, phase_plots) = plots(&vin.store, &vopts, &record);
    let forced_plot = forced_plot(&record.forced);
    Ok(Doc {
        record,
        record_json,
        record_sha256,
        overview,
        phase_plots,
        forced_plot,
    })
}

/// `--cal`'s file as a `rig.calibration` record, named by its file name.
fn cal_override(path: &Path) -> Result<BTreeMap<String, String>> {
    let mut m = crate::calfile::Loaded::load(path)?.metadata();
    let file = path.file_name().map_or_else(
        || path.display().to_string(),
        |f| f.to_string_lossy().into_owned(),
    );
    m.insert(
        "origin".into(),
        format!("{file} (--cal, overrides the recording's)"),
    );
    Ok(m)
}

/// Where the evidence of a measurement is.
fn evidence(what: &str, phase: &str) -> String {
    if what.starts_with("knee") {
        format!("phase-{}-error", slug(phase))
    } else if what == "delay" {
        "delay".into()
    } else if what.starts_with("calibration") {
        "calibration".into()
    } else {
        "quality".into()
    }
}

fn run_requirements(m: &BTreeMap<String, String>, side: &Side) -> (Vec<Requirement>, VerdictDoc) {
    let mut rows: Vec<(u64, Requirement)> = Vec::new();
    for (id, text) in m {
        let Ok(v) = serde_json::from_str::<Value>(text) else {
            continue;
        };
        let what = v["what"].as_str().unwrap_or("?").to_string();
        let phase = v["phase"].as_str().unwrap_or("").to_string();
        let mut description = what.clone();
        if let Some(f) = v["filter"].as_str() {
            description += &format!(" {f}");
        }
        if v["aligned"] == Value::Bool(true) {
            description += " aligned";
        }
        if let Some(d) = v["description"].as_str() {
            description += &format!(": {d}");
        }
        rows.push((
            v["plan_line"].as_u64().unwrap_or(u64::MAX),
            Requirement {
                id: id.clone(),
                phase: phase.clone(),
                description,
                limit: v["limit_text"].as_str().unwrap_or("").to_string(),
                value: v["value"].as_f64(),
                units: v["units"].as_str().unwrap_or("").to_string(),
                outcome: s(&v["outcome"])
                    .unwrap_or_else(|| "UNSET".into())
                    .to_uppercase(),
                marginal: v["marginal"] == Value::Bool(true),
                evidence: evidence(&what, &phase),
            },
        ));
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.id.cmp(&b.1.id)));
    let reqs: Vec<Requirement> = rows.into_iter().map(|r| r.1).collect();
    let summary = side.meta.get(crate::recording::META_SUMMARY);
    let outcome = summary
        .and_then(|s| s.get("outcome"))
        .cloned()
        .unwrap_or_else(|| "UNKNOWN".into());
    let marginal = summary.and_then(|s| s.get("marginal")).map(String::as_str) == Some("true");
    let mut why = Vec::new();
    for r in &reqs {
        if r.outcome != "PASS" {
            why.push(format!(
                "{} ({}, {}): {} = {} {} against {} {}: {}",
                r.id,
                r.phase,
                r.description,
                r.description.split(' ').next().unwrap_or(""),
                r.value
                    .map_or("not measured".into(), crate::report::render::num),
                r.units,
                r.limit,
                r.units,
                r.outcome
            ));
        }
    }
    for e in side
        .events
        .iter()
        .filter(|e| e["event"] == "stop" || e["event"] == "fault")
    {
        let reason = e
            .as_object()
            .map(|o| {
                o.iter()
                    .filter(|(k, _)| !matches!(k.as_str(), "n" | "time" | "run_s" | "event"))
                    .map(|(k, v)| format!("{k} {}", s(v).unwrap_or_default()))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default();
        why.push(format!("{}: {reason}", e["event"].as_str().unwrap_or("")));
    }
    if why.is_empty() {
        let n = reqs.len();
        why.push(format!("all {n} measurements of the plan PASS"));
    }
    if marginal {
        why.push("marginal: a measurement lies in its marginal band".into());
    }
    (
        reqs,
        VerdictDoc {
            outcome,
            marginal,
            why,
        },
    )
}

fn validate_requirements(vd: &Verdict) -> (Vec<Requirement>, VerdictDoc) {
    let outcome = match vd.outcome() {
        Outcome::Ok => "PASS",
        Outcome::AccuracyFailed => "FAIL",
        Outcome::DataQualityFailed => "DATA_QUALITY",
    };
    let pf = |ok: bool| if ok { "PASS" } else { "FAIL" }.to_string();
    let reqs = vec![
        Requirement {
            id: "VAL-ACC".into(),
            phase: "whole run".into(),
            description: "knee rms, low-pass, delay-compensated".into(),
            limit: format!("≤ {}", crate::report::render::num(vd.max_rms_rad)),
            value: vd.rms_rad,
            units: "rad".into(),
            outcome: if vd.rms_rad.is_none() {
                "UNSET".into()
            } else {
                pf(vd.accuracy_ok)
            },
            marginal: false,
            evidence: "overview-error".into(),
        },
        Requirement {
            id: "VAL-DQ-EXCL".into(),
            phase: "whole run".into(),
            description: "excluded fraction".into(),
            limit: format!("≤ {}", crate::report::render::num(vd.max_excluded_fraction)),
            value: Some(vd.excluded_fraction),
            units: "1".into(),
            outcome: pf(vd.excluded_fraction <= vd.max_excluded_fraction),
            marginal: false,
            evidence: "quality".into(),
        },
        Requirement {
            id: "VAL-DQ-LOST".into(),
            phase: "whole run".into(),
            description: "lost fraction".into(),
            limit: format!("≤ {}", crate::report::render::num(vd.max_lost_fraction)),
            value: Some(vd.lost_fraction),
            units: "1".into(),
            outcome: pf(vd.lost_fraction <= vd.max_lost_fraction),
            marginal: false,
            evidence: "quality".into(),
        },
    ];
    let mut why = vd.findings.clone();
    if why.is_empty() {
        why.push("the knee error and the data quality are inside rig validate's limits".into());
    }
    (
        reqs,
        VerdictDoc {
            outcome: outcome.into(),
            marginal: false,
            why,
        },
    )
}

/// The calibration, read generically: every numeric key with a
/// `…_sigma…` sibling is a parameter with its uncertainty; keys naming a
/// residual are residuals.
fn calibration(meta: Option<&BTreeMap<String, String>>, note: Option<String>) -> CalDoc {
    let Some(m) = meta else {
        return CalDoc {
            note,
            ..CalDoc::default()
        };
    };
    let text = m.get("toml").cloned().unwrap_or_default();
    let mut flat: Vec<(String, String)> = Vec::new();
    if let Ok(v) = text.parse::<toml::Value>() {
        flatten("", &v, &mut flat);
    }
    let map: BTreeMap<&str, &str> = flat.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    let sigma_of = |key: &str| -> Option<String> {
        let (head, last) = key.rsplit_once('.').map_or(("", key), |(h, l)| (h, l));
        let cands = match last.rsplit_once('_') {
            Some((stem, unit)) => vec![format!("{stem}_sigma_{unit}"), format!("{last}_sigma")],
            None => vec![format!("{last}_sigma")],
        };
        cands.iter().find_map(|c| {
            let full = if head.is_empty() {
                c.clone()
            } else {
                format!("{head}.{c}")
            };
            map.get(full.as_str()).map(|s| s.to_string())
        })
    };
    let mut parameters = Vec::new();
    let mut residuals = Vec::new();
    for (k, v) in &flat {
        let leaf = k.rsplit('.').next().unwrap_or(k);
        if leaf.contains("sigma") && !k.starts_with("provenance") {
            continue;
        }
        let p = CalParam {
            key: k.clone(),
            value: v.clone(),
            sigma: sigma_of(k),
        };
        if leaf.contains("residual") {
            residuals.push(p);
        } else if !k.starts_with("provenance") || leaf.contains("sigma") {
            parameters.push(p);
        }
    }
    CalDoc {
        sha256: m
            .get("sha256")
            .cloned()
            .or_else(|| Some(sha256_hex(text.as_bytes()))),
        origin: m.get("origin").cloned(),
        parameters,
        residuals,
        note,
    }
}

fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<(String, String)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, x, out);
            }
        }
        toml::Value::Array(a) if a.iter().all(|x| !x.is_table()) => {
            let items: Vec<String> = a.iter().map(|x| x.to_string()).collect();
            out.push((prefix.to_string(), format!("[{}]", items.join(", "))));
        }
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), x, out);
            }
        }
        toml::Value::String(s) => out.push((prefix.to_string(), s.clone())),
        other => out.push((prefix.to_string(), other.to_string())),
    }
}

/// Histogram bins.
const BINS: usize = 61;

/// Accumulators of one time window.
struct Acc {
    est: Envelope,
    reference: Envelope,
    est_lp: Envelope,
    ref_lp: Envelope,
    err: Envelope,
    err_lp: Envelope,
    /// Half width of the histogram, deg.
    half_deg: f64,
    /// Bins per degree.
    bin_scale: f64,
    hist: [Vec<u64>; 2],
}

impl Acc {
    fn new(lo: f64, hi: f64, cols: usize, half_deg: f64) -> Self {
        let e = || Envelope::new(lo, hi, cols);
        Self {
            est: e(),
            reference: e(),
            est_lp: e(),
            ref_lp: e(),
            err: e(),
            err_lp: e(),
            half_deg,
            bin_scale: BINS as f64 / (2.0 * half_deg),
            hist: [vec![0; BINS], vec![0; BINS]],
        }
    }

    fn bin(&mut self, which: usize, e_deg: f64) {
        if self.half_deg <= 0.0 || !e_deg.is_finite() {
            return;
        }
        // `as` saturates: below the range is bin 0, as floor-and-clamp.
        let k = (((e_deg + self.half_deg) * self.bin_scale) as usize).min(BINS - 1);
        self.hist[which][k] += 1;
    }

    fn push(&mut self, p: &crate::validate::SeriesPoint) {
        // All six envelopes share the range and columns: one column.
        let Some(c) = self.est.column(p.t_s) else {
            return;
        };
        // Nearly every angle drawn is already in (−π, π]: no remainder.
        let wrap_pi = |a: f64| {
            if a > -std::f64::consts::PI && a <= std::f64::consts::PI {
                a
            } else {
                wrap_pi(a)
            }
        };
        let t = p.t_s;
        if let Some(e) = p.estimate_rad {
            self.est.push_in(c, t, e.to_degrees());
        }
        if let Some(r) = p.reference_rad {
            self.reference.push_in(c, t, r.to_degrees());
        }
        if let Some([e, r]) = p.lowpass_rad {
            self.est_lp.push_in(c, t, wrap_pi(e).to_degrees());
            self.ref_lp.push_in(c, t, wrap_pi(r).to_degrees());
        }
        if !p.used {
            return;
        }
        if let (Some(e), Some(r)) = (p.estimate_rad, p.reference_rad) {
            let d = wrap_pi(e - r).to_degrees();
            self.err.push_in(c, t, d);
            self.bin(0, d);
            if let Some([el, rl]) = p.lowpass_rad {
                let d = wrap_pi(el - rl).to_degrees();
                self.err_lp.push_in(c, t, d);
                self.bin(1, d);
            }
        }
    }

    fn plots(self, id: &str, title: &str, raw: Option<&Stats>, lp: Option<&Stats>) -> Vec<PlotDoc> {
        let knee = Plot::new(
            &format!("{title}: knee angle, accelerometers against resolver"),
            Axis::linear("time (s)"),
            Axis::linear("knee angle ψ (°)"),
        )
        .id(&format!("{id}-knee"))
        .size(800, 360)
        .series(Series::line("accelerometers, raw", self.est.points()).color("#9ecae1"))
        .series(Series::line("resolver", self.reference.points()).color("#636363"))
        .series(Series::line("accelerometers, low-pass", self.est_lp.points()).color("#08519c"))
        .series(
            Series::line("resolver, low-pass", self.ref_lp.points())
                .color("#e6550d")
                .dashed(),
        );
        let err = Plot::new(
            &format!("{title}: knee error over time"),
            Axis::linear("time (s)"),
            Axis::linear("error ψ̂ − ψ (°)"),
        )
        .id(&format!("{id}-error"))
        .size(800, 300)
        .series(Series::line("raw", self.err.points()).color("#9ecae1"))
        .series(Series::line("low-pass", self.err_lp.points()).color("#08519c"));
        let mut out = vec![
            PlotDoc {
                id: format!("{id}-knee"),
                caption: format!(
                    "{title}: knee angle from the accelerometers and the resolver, raw and after the zero-phase low-pass (the paper's Figs. 4 and 5); drawn from per-pixel-column min/max envelopes"
                ),
                svg: knee.to_svg(),
            },
            PlotDoc {
                id: format!("{id}-error"),
                caption: format!("{title}: error of the knee angle, raw and low-passed"),
                svg: err.to_svg(),
            },
        ];
        if self.half_deg > 0.0 {
            let w = 2.0 * self.half_deg / BINS as f64;
            let steps = |h: &[u64]| -> Vec<(f64, f64)> {
                let mut pts = Vec::with_capacity(2 * BINS + 2);
                for (k, &c) in h.iter().enumerate() {
                    let a = -self.half_deg + k as f64 * w;
                    pts.push((a, c as f64));
                    pts.push((a + w, c as f64));
                }
                pts
            };
            let name = |label: &str, s: Option<&Stats>| match s {
                Some(s) => format!(
                    "{label}: rms {}°",
                    crate::report::render::fixed(s.rms.to_degrees(), 4)
                ),
                None => label.to_string(),
            };
            let hist = Plot::new(
                &format!("{title}: histogram of the knee error"),
                Axis::linear("error (°)"),
                Axis::linear("samples per bin"),
            )
            .id(&format!("{id}-hist"))
            .size(800, 300)
            .series(Series::line(&name("raw", raw), steps(&self.hist[0])).color("#6baed6"))
            .series(Series::line(&name("low-pass", lp), steps(&self.hist[1])).color("#08519c"));
            out.push(PlotDoc {
                id: format!("{id}-hist"),
                caption: format!(
                    "{title}: histogram of the error ({BINS} bins over ±{}°)",
                    crate::report::render::fixed(self.half_deg, 4)
                ),
                svg: hist.to_svg(),
            });
        }
        out
    }
}

/// The envelopes and histograms of the whole run and each phase, in one
/// pass over the store: the report's drawing (public for its benchmark,
/// `rig/benches/report.rs`).
pub fn plots(
    store: &crate::validate::SampleStore,
    opts: &ValidationOptions,
    record: &Record,
) -> (Vec<PlotDoc>, Vec<Vec<PlotDoc>>) {
    if store.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let cols = Plot::new("", Axis::linear(""), Axis::linear("")).columns();
    let (t0, t1) = (store.t_s(0), store.t_s(store.len() - 1));
    let half = |raw: Option<&Stats>, lp: Option<&Stats>| {
        let m = raw
            .map_or(0.0, |s| s.max_abs)
            .max(lp.map_or(0.0, |s| s.max_abs))
            .to_degrees();
        m * 1.05
    };
    let v = &record.validation;
    let mut whole = Acc::new(t0, t1, cols, half(v.raw.as_ref(), v.lowpass.as_ref()));
    let mut accs: Vec<Acc> = record
        .phases
        .iter()
        .map(|p| {
            let r = v.phases.get(&p.name);
            Acc::new(
                p.start_s,
                p.end_s.unwrap_or(t1).min(t1.max(p.start_s)),
                cols,
                half(
                    r.and_then(|r| r.raw.as_ref()),
                    r.and_then(|r| r.lowpass.as_ref()),
                ),
            )
        })
        .collect();
    visit_series(store, opts, &mut |p| {
        whole.push(&p);
        for (a, ph) in accs.iter_mut().zip(&record.phases) {
            if (Phase {
                name: String::new(),
                start_s: ph.start_s,
                end_s: ph.end_s,
            })
            .contains(p.t_s)
            {
                a.push(&p);
            }
        }
    });
    let overview = whole.plots("overview", "Whole run", v.raw.as_ref(), v.lowpass.as_ref());
    let per = accs
        .into_iter()
        .zip(&record.phases)
        .map(|(a, p)| {
            let r = v.phases.get(&p.name);
            a.plots(
                &p.anchor,
                &format!("Phase {}", p.name),
                r.and_then(|r| r.raw.as_ref()),
                r.and_then(|r| r.lowpass.as_ref()),
            )
        })
        .collect();
    (overview, per)
}

fn forced_plot(points: &[ForcedPoint]) -> Option<PlotDoc> {
    if points.is_empty() {
        return None;
    }
    let pick = |f: fn(&ForcedPoint) -> Option<&Stats>, g: fn(&Stats) -> f64| -> Vec<(f64, f64)> {
        points
            .iter()
            .filter_map(|p| Some((p.frequency_hz, g(f(p)?).to_degrees())))
            .collect()
    };
    let plot = Plot::new(
        "Knee error against the forcing frequency",
        Axis::log("frequency (Hz)"),
        Axis::log("error (°)"),
    )
    .id("forced")
    .size(800, 360)
    .series(Series::line("rms, raw", pick(|p| p.raw.as_ref(), |s| s.rms)).color("#6baed6"))
    .series(
        Series::line("max |e|, raw", pick(|p| p.raw.as_ref(), |s| s.max_abs))
            .color("#6baed6")
            .dashed(),
    )
    .series(Series::line("rms, low-pass", pick(|p| p.lowpass.as_ref(), |s| s.rms)).color("#08519c"))
    .series(
        Series::line(
            "max |e|, low-pass",
            pick(|p| p.lowpass.as_ref(), |s| s.max_abs),
        )
        .color("#08519c")
        .dashed(),
    );
    Some(PlotDoc {
        id: "forced".into(),
        caption: "Error of the knee angle against the frequency of the forced phases".into(),
        svg: plot.to_svg(),
    })
}
