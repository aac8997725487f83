//! The input of `rig estimate` and `rig validate`: a recording or a CSV,
//! opened once (a pipe works: the kind is told from the first bytes, which
//! are not lost) and read once, a sample at a time, in bounded memory.
//!
//! A recording goes through [`crate::mcap_read`] (CRCs, record limits,
//! `--recover`; for validation, chunks holding only
//! [`NOT_NEEDED_FOR_VALIDATION`] topics are not decompressed), its samples through [`Ingest`] (estimate, resolver zero,
//! reference) and [`TimingCheck`]; what reading found that makes the data
//! incomplete (damage, truncation, a recording that ended early or by an
//! error, a second channel of samples) becomes data-quality problems for
//! the verdict. A CSV goes through [`CsvReader`].

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use anyhow::{anyhow, bail, Result};
use estimator::{AccelSample, EstimatorConfig, Geometry, KneeEstimator, Phase};
use serde::Serialize;
use serde_json::{json, Value};

use crate::calfile::{self, Applied, Loaded, META_CALIBRATION};
use crate::config::RigConfig;
use crate::csvio::{self, CsvReader, CsvRun, EstimateRow};
use crate::mcap_read::{read_mcap_skipping, Event, ReadOptions, ReadReport, Unneeded};
use crate::output::io_cause;
use crate::pipeline::{Ingest, Ingested, ResolverZero, SequenceCheck, MAX_HELD};
use crate::progress::{knee_error, Watch};
use crate::recording::{
    self, Recording, RunMeta, SampleMsg, META_RUN, META_SUMMARY, TOPIC_KNEE, TOPIC_PROBLEMS,
    TOPIC_REFERENCE, TOPIC_SAMPLE, TOPIC_TRUTH,
};

mod sample_json;
use crate::text::num;
use crate::timing::{TimingCheck, TimingReport};
use crate::validate::{Exclusions, SampleStore};

/// An input opened: its bytes (the first ones put back) and its kind.
struct Opened {
    reader: Box<dyn Read>,
    mcap: bool,
    name: String,
    /// The same open file (a duplicate descriptor): its offset is the bytes read.
    position: Option<std::fs::File>,
    /// The same open file when it is a regular one (its summary can be read).
    regular: Option<std::fs::File>,
}

/// The topics validation, the report and `rig estimate` do not use (the
/// recorder's estimate, the resolver reference and the simulator's truth:
/// each computes its own from `/acc8r/sample`): chunks holding only these
/// need not be decompressed ([`crate::mcap_read::read_mcap_skipping`]).
pub const NOT_NEEDED_FOR_VALIDATION: &[&str] = &[TOPIC_KNEE, TOPIC_REFERENCE, TOPIC_TRUTH];

/// Opens `path`: a recording when it starts with the MCAP magic or is named
/// `.mcap`, else a CSV. Works on pipes and FIFOs (nothing is read twice).
fn open(path: &Path) -> Result<Opened> {
    let name = path.display().to_string();
    if path.is_dir() {
        bail!("{name} is a directory, not a recording or a CSV file");
    }
    let mut file =
        std::fs::File::open(path).map_err(|e| anyhow!("cannot open {name}: {}", io_cause(&e)))?;
    let mut head = [0u8; 8];
    let mut got = 0;
    while got < head.len() {
        match file.read(&mut head[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(anyhow!("cannot read {name}: {}", io_cause(&e))),
        }
    }
    let ext_mcap = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    let mcap = (got == head.len() && head == *mcap::MAGIC) || ext_mcap;
    let position = file.try_clone().ok();
    let regular = file
        .metadata()
        .is_ok_and(|m| m.is_file())
        .then(|| file.try_clone().ok())
        .flatten();
    let reader = std::io::Cursor::new(head[..got].to_vec())
        .chain(std::io::BufReader::with_capacity(1 << 16, file));
    Ok(Opened {
        reader: Box::new(reader),
        mcap,
        name,
        position,
        regular,
    })
}

/// A whole input in memory, for the analyses that need every sample at
/// once (`rig sensitivity`, `rig budget`); a pipe works here too.
pub(crate) enum Whole {
    Csv(CsvRun),
    Mcap(Box<Recording>),
}

/// Reads all of `path` ([`Whole`]).
pub(crate) fn whole(path: &Path, options: ReadOptions) -> Result<Whole> {
    let opened = open(path)?;
    if opened.mcap {
        Ok(Whole::Mcap(Box::new(recording::read_recording_from(
            opened.reader,
            &opened.name,
            options,
        )?)))
    } else {
        Ok(Whole::Csv(csvio::read_csv_from(
            opened.reader,
            &opened.name,
        )?))
    }
}

/// A run read for validation: the compact store and everything the verdict
/// and the report need.
#[derive(Debug)]
pub struct ValidationInput {
    /// The samples.
    pub store: SampleStore,
    /// Whether there is a reference to validate against (a CSV may lack it).
    pub has_reference: bool,
    /// Excluded samples by reason.
    pub excluded: Exclusions,
    /// The run's phases.
    pub phases: Vec<Phase>,
    /// Resolver zero offset (recordings).
    pub zero: Option<ResolverZero>,
    /// Sequence accounting (recordings).
    pub sequence: Option<SequenceCheck>,
    /// Timing (recordings).
    pub timing: Option<TimingReport>,
    /// How the recording ended (recordings with a summary).
    pub ending: Option<Ending>,
    /// Set when the recording is incomplete (damaged, truncated), in words.
    pub incomplete: Option<String>,
    /// Data-quality problems found while reading, in words.
    pub problems: Vec<String>,
    /// Input, source, seed, rig, software.
    pub context: BTreeMap<String, Value>,
}

/// How a recording ended, from its `rig.summary` and `rig.run`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Ending {
    /// `duration`, `end of stream`, `interrupted`, `stall`, `error`.
    pub ended_by: Option<String>,
    /// The duration asked, s.
    pub asked_duration_s: Option<f64>,
    /// The board time the samples cover, s (first to last, plus a period).
    pub held_s: f64,
}

impl Ending {
    /// A data-quality finding when the recording failed or holds less than
    /// was asked: how it ended and how much of the asked duration it holds.
    pub fn finding(&self, period_s: f64) -> Option<String> {
        let ended_by = self.ended_by.as_deref()?;
        let held = match self.asked_duration_s {
            Some(asked) if asked > 0.0 => format!(
                "{} s of the {} s asked ({}%)",
                num(self.held_s),
                num(asked),
                num((100.0 * self.held_s / asked).min(100.0))
            ),
            _ => format!("{} s", num(self.held_s)),
        };
        let short = self
            .asked_duration_s
            .is_some_and(|asked| self.held_s + 2.0 * period_s < asked);
        match ended_by {
            "duration" => None,
            "error" => Some(format!(
                "recording failed: it ended by an error of its source, holding {held}"
            )),
            other if short || other == "stall" => Some(format!(
                "recording short: it ended by {other}, holding {held}"
            )),
            _ => None,
        }
    }
}

/// Reads `path` (a recording or a CSV) for validation. `rig_path` overrides
/// a recording's stored rig file; `recover` uses what is intact in a
/// damaged recording.
pub fn for_validation(
    path: &Path,
    rig_path: Option<&Path>,
    cal_path: Option<&Path>,
    recover: bool,
) -> Result<ValidationInput> {
    for_validation_observed(path, rig_path, cal_path, recover, &mut |_| Ok(()))
}

/// [`for_validation`], handing every record of a recording to `side` as it
/// is read (the report's metadata, events and problems, in the same pass).
/// `side` does not see the messages of chunks that hold only
/// [`NOT_NEEDED_FOR_VALIDATION`] topics: they are not decompressed.
pub fn for_validation_observed(
    path: &Path,
    rig_path: Option<&Path>,
    cal_path: Option<&Path>,
    recover: bool,
    side: &mut dyn FnMut(&Event<'_>) -> Result<()>,
) -> Result<ValidationInput> {
    let paths = (path, rig_path, cal_path);
    for_validation_watched(paths, recover, side, &mut Watch::off())
}

/// [`for_validation_observed`] with its progress shown by `watch` (bytes
/// read, samples, the live knee error, lost samples, decode problems).
pub fn for_validation_watched(
    (path, rig_path, cal_path): (&Path, Option<&Path>, Option<&Path>),
    recover: bool,
    side: &mut dyn FnMut(&Event<'_>) -> Result<()>,
    watch: &mut Watch,
) -> Result<ValidationInput> {
    let mut opened = open(path)?;
    watch.attach(opened.position.take());
    if opened.mcap {
        let mut store: Option<SampleStore> = None;
        let mut excluded = Exclusions::default();
        let problems = std::cell::Cell::new(0u64);
        let side = &mut |e: &Event<'_>| {
            if let Event::Message {
                topic: TOPIC_PROBLEMS,
                ..
            } = e
            {
                problems.set(problems.get() + 1);
            }
            side(e)
        };
        let paths = (rig_path, cal_path);
        let unneeded = NOT_NEEDED_FOR_VALIDATION;
        let run = read_recording(opened, paths, recover, unneeded, side, &mut |s| {
            watch.problems_seen(problems.get());
            watch.sample(s.t_s, Some(s.raw.seq), || {
                knee_error(&s.estimate, s.reference_rad)
            });
            excluded.count(&s.estimate, s.reference_rad);
            store
                .get_or_insert_with(|| SampleStore::resolver(s.zero_offset_rad))
                .push_raw(s.t_rel_us, &s.raw, s.estimate.valid_psi_rad());
            Ok(())
        })?;
        let mut problems = run.problems();
        if run.samples == 0 {
            problems.push(format!(
                "no samples: the recording holds none on {TOPIC_SAMPLE}"
            ));
        }
        Ok(ValidationInput {
            store: store.unwrap_or_else(|| SampleStore::resolver(None)),
            has_reference: true,
            excluded,
            phases: run.phases,
            zero: run.zero,
            sequence: Some(run.sequence),
            timing: Some(run.timing),
            ending: run.ending,
            incomplete: run.incomplete,
            problems,
            context: run.context,
        })
    } else {
        let rig = RigConfig::load_or_nominal(rig_path)?;
        let cal = csv_calibration(cal_path, &rig)?;
        let est = KneeEstimator::new(cal.geometry(rig.geometry), rig.estimator);
        let mut rdr = CsvReader::new(opened.reader, &opened.name, rig.max_abs_accel_mps2)?;
        let mut store = SampleStore::radians();
        let mut excluded = Exclusions::default();
        while let Some(row) = rdr.next_row()? {
            let e = est.estimate(&cal.correct(row.sample));
            watch.sample(row.t_s, None, || knee_error(&e, row.reference_rad));
            excluded.count(&e, row.reference_rad);
            store.push(row.t_s, e.valid_psi_rad(), row.reference_rad);
        }
        Ok(ValidationInput {
            store,
            has_reference: rdr.has_reference(),
            excluded,
            phases: Vec::new(),
            zero: None,
            sequence: None,
            timing: None,
            ending: None,
            incomplete: None,
            problems: Vec::new(),
            context: BTreeMap::from([
                ("input".to_string(), json!(opened.name)),
                ("rig".to_string(), json!(rig.origin)),
                ("calibration".to_string(), cal_note(cal.0.as_ref())),
            ]),
        })
    }
}

/// What [`for_estimate`] hands on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EstimateEvent {
    /// Before the first row: whether rows carry a reference.
    Begin {
        /// Rows carry a reference.
        with_reference: bool,
    },
    /// One sample.
    Row(EstimateRow),
}

/// What [`for_estimate`] found.
#[derive(Debug, Clone, Default)]
pub struct EstimateSummary {
    /// Rows handed on.
    pub rows: u64,
    /// Of which valid.
    pub valid: u64,
    /// Data-quality problems (an incomplete or short recording), in words.
    pub problems: Vec<String>,
}

/// Reads `path` for `rig estimate`, handing each sample's row to `sink` as
/// it is ready (after [`EstimateEvent::Begin`]).
pub fn for_estimate(
    path: &Path,
    rig_path: Option<&Path>,
    cal_path: Option<&Path>,
    recover: bool,
    sink: &mut dyn FnMut(EstimateEvent) -> Result<()>,
) -> Result<EstimateSummary> {
    let opened = open(path)?;
    let mut summary = EstimateSummary::default();
    let mut row = |sink: &mut dyn FnMut(EstimateEvent) -> Result<()>, r: EstimateRow| {
        summary.rows += 1;
        summary.valid += u64::from(r.knee_rad.is_some());
        sink(EstimateEvent::Row(r))
    };
    if opened.mcap {
        sink(EstimateEvent::Begin {
            with_reference: true,
        })?;
        let run = read_recording(
            opened,
            (rig_path, cal_path),
            recover,
            NOT_NEEDED_FOR_VALIDATION,
            &mut |_| Ok(()),
            &mut |s| {
                row(
                    sink,
                    EstimateRow {
                        t_s: s.t_s,
                        knee_rad: s.estimate.valid_psi_rad(),
                        reference_rad: s.reference_rad,
                    },
                )
            },
        )?;
        let mut problems = run.problems();
        if run.samples == 0 {
            problems.push(format!(
                "no samples: the recording holds none on {TOPIC_SAMPLE}"
            ));
        }
        summary.problems = problems;
    } else {
        let rig = RigConfig::load_or_nominal(rig_path)?;
        let cal = csv_calibration(cal_path, &rig)?;
        let est = KneeEstimator::new(cal.geometry(rig.geometry), rig.estimator);
        let mut rdr = CsvReader::new(opened.reader, &opened.name, rig.max_abs_accel_mps2)?;
        sink(EstimateEvent::Begin {
            with_reference: rdr.has_reference(),
        })?;
        while let Some(r) = rdr.next_row()? {
            row(
                sink,
                EstimateRow {
                    t_s: r.t_s,
                    knee_rad: est.estimate(&cal.correct(r.sample)).valid_psi_rad(),
                    reference_rad: r.reference_rad,
                },
            )?;
        }
    }
    Ok(summary)
}

/// A recording as read, beside its samples.
struct RecordingRun {
    samples: u64,
    phases: Vec<Phase>,
    zero: Option<ResolverZero>,
    sequence: SequenceCheck,
    timing: TimingReport,
    ending: Option<Ending>,
    incomplete: Option<String>,
    /// Problems other than timing and the ending.
    reading: Vec<String>,
    context: BTreeMap<String, Value>,
}

impl RecordingRun {
    /// Every data-quality problem: reading, timing, the ending.
    fn problems(&self) -> Vec<String> {
        let period_s = self.timing.period_us.unwrap_or(0.0) * 1e-6;
        self.reading
            .iter()
            .cloned()
            .chain(self.timing.findings())
            .chain(self.ending.as_ref().and_then(|e| e.finding(period_s)))
            .collect()
    }
}

/// The state of reading a recording's samples.
struct Samples<'a> {
    name: &'a str,
    /// `--rig`, loaded.
    rig_override: Option<(RigConfig, String)>,
    /// `--cal`, loaded.
    cal_override: Option<Loaded>,
    /// The recording's `rig.calibration` record.
    stored_cal: Option<BTreeMap<String, String>>,
    meta: Option<RunMeta>,
    summary: Option<BTreeMap<String, String>>,
    /// Samples that came before `rig.run` (none in rig's own recordings).
    early: Vec<SampleMsg>,
    run: Option<Running>,
    samples: u64,
}

/// Set up once the rig is known.
struct Running {
    ingest: Ingest,
    timing: TimingCheck,
    rig_note: String,
    cal_note: Value,
    phases: Vec<Phase>,
}

impl Samples<'_> {
    /// Starts the pipeline from the `rig.run` (or without one, on `--rig`).
    fn start(&mut self) -> Result<()> {
        let meta = self.meta.clone().unwrap_or_default();
        let (rig, rig_note, config) = rig_of(&meta, self.name, self.rig_override.as_ref())?;
        let rate = meta.source_info.as_ref().and_then(|i| i.sample_rate_hz);
        let loaded = match (self.cal_override.take(), &self.stored_cal) {
            (Some(l), _) => Some(l),
            (None, Some(entries)) => Some(Loaded::from_entries(entries, self.name)?),
            (None, None) => None,
        };
        let cal = loaded
            .map(|l| l.applied(&calfile::recording_board(&meta), &rig.geometry))
            .transpose()?;
        self.run = Some(Running {
            cal_note: cal_note(cal.as_ref()),
            ingest: Ingest::with_calibration(rig.geometry, config, &meta.phases, cal),
            timing: TimingCheck::new(rate),
            rig_note,
            phases: meta.phases,
        });
        Ok(())
    }

    fn sample(
        &mut self,
        msg: SampleMsg,
        out: &mut dyn FnMut(Ingested) -> Result<()>,
    ) -> Result<()> {
        self.samples += 1;
        if self.run.is_none() && self.meta.is_some() {
            // Started at the first sample, so that the records written
            // after `rig.run` (its calibration) are known.
            self.start()?;
        }
        let Some(run) = self.run.as_mut() else {
            if self.early.len() >= MAX_HELD && self.rig_override.is_none() {
                bail!(
                    "{}: {} samples come before the `{META_RUN}` record that says how they were \
                     made; give --rig FILE",
                    self.name,
                    self.early.len()
                );
            }
            self.early.push(msg);
            if self.early.len() >= MAX_HELD {
                self.start()?;
                self.flush_early(out)?;
            }
            return Ok(());
        };
        run.timing
            .push(msg.seq, msg.board_time_us, msg.host_time_ns);
        run.ingest.push(msg.raw(), out)
    }

    fn flush_early(&mut self, out: &mut dyn FnMut(Ingested) -> Result<()>) -> Result<()> {
        let early = std::mem::take(&mut self.early);
        self.samples -= early.len() as u64;
        for msg in early {
            self.sample(msg, out)?;
        }
        Ok(())
    }
}

/// The rig a recording is read with: `rig_override` (`--rig`, loaded, with
/// its note) when given, else the rig file stored in it; with the note that
/// says which, and the estimator thresholds (the stored ones unless `--rig`
/// overrides).
pub(crate) fn rig_of(
    meta: &RunMeta,
    name: &str,
    rig_override: Option<&(RigConfig, String)>,
) -> Result<(RigConfig, String, EstimatorConfig)> {
    let (rig, rig_note) = match rig_override {
        Some((rig, note)) => (rig.clone(), note.clone()),
        None => {
            let text = meta.rig_toml.as_deref().ok_or_else(|| {
                anyhow!("{name}: the recording has no rig file stored; give --rig FILE")
            })?;
            let origin = format!("{name} (stored rig file)");
            let rig = RigConfig::parse(text, &origin)?;
            (rig, meta.rig_origin.clone().unwrap_or(origin))
        }
    };
    let config = match (rig_override, meta.estimator_config) {
        (None, Some(stored)) => stored,
        _ => rig.estimator,
    };
    Ok((rig, rig_note, config))
}

/// Reads a recording, every sample through the pipeline to `out`; chunks
/// holding only `unneeded` topics may go undecompressed (`side` then does
/// not see their messages).
fn read_recording(
    opened: Opened,
    (rig_path, cal_path): (Option<&Path>, Option<&Path>),
    recover: bool,
    unneeded: &[&str],
    side: &mut dyn FnMut(&Event<'_>) -> Result<()>,
    out: &mut dyn FnMut(Ingested) -> Result<()>,
) -> Result<RecordingRun> {
    let name = opened.name.as_str();
    let rig_override = match rig_path {
        Some(p) => Some((
            RigConfig::load(p)?,
            format!("{} (overrides the recording's)", p.display()),
        )),
        None => None,
    };
    let mut st = Samples {
        name,
        rig_override,
        cal_override: cal_path.map(Loaded::load).transpose()?,
        stored_cal: None,
        meta: None,
        summary: None,
        early: Vec::new(),
        run: None,
        samples: 0,
    };
    let options = ReadOptions {
        recover,
        offers_recover: true,
    };
    let unneeded = opened.regular.as_ref().map(|file| Unneeded {
        file,
        topics: unneeded,
    });
    let report = read_mcap_skipping(opened.reader, name, options, unneeded, |event| {
        side(&event)?;
        match event {
            Event::Metadata { name: m, entries } => {
                if m == META_RUN && st.meta.is_none() {
                    st.meta = Some(RunMeta::from_metadata(entries, name)?);
                    if st.run.is_none() && !st.early.is_empty() {
                        st.start()?;
                        st.flush_early(out)?;
                    }
                } else if m == META_CALIBRATION && st.stored_cal.is_none() {
                    st.stored_cal = Some(entries.clone());
                } else if m == META_SUMMARY {
                    st.summary = Some(entries.clone());
                }
                Ok(())
            }
            Event::Message {
                topic: TOPIC_SAMPLE,
                data,
                number,
                offset,
                log_time_ns,
                ..
            } => {
                let msg = sample_json::parse_sample(data).map_err(|e| {
                    anyhow!(
                        "{name}: message {number} on {TOPIC_SAMPLE} (log time {log_time_ns} ns, \
                         record at byte {offset}) is not valid: {e:#}"
                    )
                })?;
                st.sample(msg, out)
            }
            Event::Message { .. } => Ok(()),
        }
    })?;
    recording::check_is_rig_recording(name, &report)?;
    if st.run.is_none() {
        let stored = st.meta.as_ref().is_some_and(|m| m.rig_toml.is_some());
        if st.early.is_empty() && !stored && st.rig_override.is_none() {
            // Nothing to estimate: no rig file is needed to say so.
            st.rig_override = Some((RigConfig::nominal(), "none (no samples)".into()));
        }
        st.start()?;
        st.flush_early(out)?;
    }
    let Some(run) = st.run.take() else {
        bail!("{name}: the recording could not be set up");
    };
    let (zero, sequence) = run.ingest.finish(out)?;
    let timing = run.timing.finish();
    let meta = st.meta.unwrap_or_default();
    let period_s = timing.period_us.unwrap_or(0.0) * 1e-6;
    let ending = st.summary.as_ref().map(|s| Ending {
        ended_by: s.get("ended_by").cloned(),
        asked_duration_s: meta.duration_s,
        held_s: if st.samples == 0 {
            0.0
        } else {
            timing.board_span_s + period_s
        },
    });
    let mut context = BTreeMap::new();
    context.insert("input".into(), json!(name));
    context.insert("rig".into(), json!(run.rig_note));
    context.insert("calibration".into(), run.cal_note);
    for (key, value) in [
        ("source", meta.source.clone()),
        ("seed", meta.seed.map(|s| s.to_string())),
        ("software", meta.software.clone()),
    ] {
        if let Some(v) = value {
            context.insert(key.into(), json!(v));
        }
    }
    let reading = reading_problems(&report);
    let incomplete =
        (!report.problems().is_empty()).then(|| recording::incomplete_text(name, &report));
    Ok(RecordingRun {
        samples: st.samples,
        phases: run.phases,
        zero,
        sequence,
        timing,
        ending,
        incomplete,
        reading,
        context,
    })
}

/// How a run's samples are analysed: `--cal` applied (a CSV names no
/// board: only the rig is checked), or nominal.
struct CsvCal(Option<Applied>);

impl CsvCal {
    fn geometry(&self, nominal: Geometry) -> Geometry {
        self.0.as_ref().map_or(nominal, |c| c.corrector.geometry())
    }

    fn correct(&self, sample: AccelSample) -> AccelSample {
        self.0
            .as_ref()
            .map_or(sample, |c| c.corrector.correct(&sample))
    }
}

fn csv_calibration(cal_path: Option<&Path>, rig: &RigConfig) -> Result<CsvCal> {
    let cal = cal_path
        .map(|p| -> Result<Applied> {
            let l = Loaded::load(p)?;
            let board = l.cal.identity.board.clone();
            l.applied(&board, &rig.geometry)
        })
        .transpose()?;
    Ok(CsvCal(cal))
}

/// The calibration a run is analysed with, for reports: `--cal`, else the
/// one a recording stored, else "nominal (none)".
fn cal_note(cal: Option<&Applied>) -> Value {
    json!(cal.map_or("nominal (none)", |c| c.note.as_str()))
}

/// What reading found: damage and truncation (one finding), and more than
/// one channel of samples.
fn reading_problems(report: &ReadReport) -> Vec<String> {
    let mut out = Vec::new();
    if !report.problems().is_empty() {
        out.push(format!(
            "recording incomplete: {}",
            report.problems().join("; ")
        ));
    }
    if let Some(ids) = report.channels.get(TOPIC_SAMPLE) {
        if ids.len() > 1 {
            let ids: Vec<String> = ids.iter().map(u16::to_string).collect();
            out.push(format!(
                "{} channels carry {TOPIC_SAMPLE} (ids {}): a rig recording has one; their \
                 samples were read as one stream",
                ids.len(),
                ids.join(", ")
            ));
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_fifo_is_read_once_from_its_start() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("in.csv");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if !made {
            crate::diag!("skipping: mkfifo is not available");
            return;
        }
        let writer = {
            let fifo = fifo.clone();
            std::thread::spawn(move || std::fs::write(fifo, "t,a1\n0,1\n").unwrap())
        };
        let opened = open(&fifo).unwrap();
        assert!(!opened.mcap);
        let mut text = String::new();
        opened
            .reader
            .take(1 << 20)
            .read_to_string(&mut text)
            .unwrap();
        assert_eq!(text, "t,a1\n0,1\n", "the header's first bytes are not lost");
        writer.join().unwrap();
    }

    #[test]
    fn mcap_by_magic_or_name() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.bin");
        std::fs::write(&a, [mcap::MAGIC, b"rest"].concat()).unwrap();
        let mut o = open(&a).unwrap();
        assert!(o.mcap);
        let mut all = Vec::new();
        o.reader.read_to_end(&mut all).unwrap();
        assert_eq!(all.len(), 12);
        let b = dir.path().join("b.mcap");
        std::fs::write(&b, "t,a1\n").unwrap();
        assert!(open(&b).unwrap().mcap);
        let e = format!("{:#}", for_validation(&b, None, None, false).unwrap_err());
        assert!(e.contains("not an MCAP file"), "{e}");
    }

    #[test]
    fn validation_and_the_report_need_none_of_the_topics_not_read() {
        // What validation (samples, problems) and the report's side pass
        // (run events, STATUS, problems, samples for the budget) decode.
        let used = [
            TOPIC_SAMPLE,
            TOPIC_PROBLEMS,
            recording::TOPIC_STATUS,
            crate::run::journal::TOPIC_RUN_EVENTS,
        ];
        for t in used {
            assert!(!NOT_NEEDED_FOR_VALIDATION.contains(&t), "{t}");
        }
    }

    #[test]
    fn a_directory_is_named_as_one() {
        let dir = tempfile::tempdir().unwrap();
        let e = format!("{:#}", open(dir.path()).err().unwrap());
        assert!(e.contains("is a directory"), "{e}");
    }
}
