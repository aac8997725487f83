//! `rig run PLAN.toml`: the HIL test sequencer. One command runs a whole
//! acceptance test — static poses, free swings, forced motion — records it
//! in one MCAP, judges each measurement against its limit and ends with a
//! verdict (docs/sequencer.md).
//!
//! In steps: the plan is read and checked ([`plan`]) — unknown keys,
//! impossible limits, motions beyond the safety limits, all naming the line
//! — and the station opened and every segment checked against it, before
//! anything moves or any file is made. Then `DIR/events.jsonl`
//! ([`journal`]) and `DIR/recording.mcap` (`.partial` until finished) are
//! created, and from *setup* on the teardown always runs: each phase's
//! segments ([`mover::Segment`]) are run on the [`station::Station`], every
//! event recorded, each phase's measurements taken at its end
//! ([`measure`]), then the drive disabled, the source stopped, the
//! recording finished, the run judged ([`outcome`]) and `DIR/run.json`
//! written ([`record`]). A progress display shows on a terminal
//! ([`progress`]).
//!
//! `--cal FILE` is accepted and its SHA-256 recorded; the calibration
//! itself (issue 10) is not applied yet: counts become m/s² by the ICD's
//! nominal scale, and the resolver zero comes from the plan's first `rest`
//! phase.

pub mod journal;
pub mod measure;
pub mod mover;
pub mod outcome;
pub mod plan;
pub mod progress;
pub mod record;
pub mod station;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use acc8r_proto::RawSample;
use anyhow::{anyhow, bail, Result};
use drivers::{SampleEvent, SourceEvent};
use estimator::angle::wrap_pi;
use estimator::{KneeEstimate, KneeEstimator, Phase, StreamingEstimator};
use serde_json::json;

use crate::cli::RunArgs;
use crate::config::RigConfig;
use crate::diag;
use crate::error::UsageError;
use crate::output::{self, Named, OutFile};
use crate::pipeline::{self, ResolverZero, SequenceCheck};
use crate::recording::{
    DriveFeedbackMsg, LinkMsg, ProblemMsg, Recorder, RunMeta, SampleMsg, TruthMsg,
};
use crate::signal::StopFlag;
use crate::spec::{SimSpec, SourceFlags, SourceSpec};
use crate::validate::{validate, Stats, ValidationOptions};
use crate::verdict::Outcome;

use journal::Journal;
use measure::{Figures, Verdict};
use mover::{Segment, TrajectoryMover};
use outcome::{Ending, Judgement, RunOutcome};
use plan::{MotionLimits, Plan, PlanPhase};
use progress::{LiveError, Progress, Shown};
use record::{
    CalibrationRecord, FileRecord, Files, MeasurementRecord, PhaseRecord, PlanRef, RunRecord,
    SoftwareRecord, SourceRecord,
};
use station::{DriveStation, SimStation, Station, Step};

/// Name of the run record in `--out DIR`.
pub const RUN_JSON: &str = "run.json";
/// Name of the events journal in `--out DIR`.
pub const EVENTS_JSONL: &str = "events.jsonl";
/// Name of the recording in `--out DIR`.
pub const RECORDING: &str = "recording.mcap";
/// Metadata record of the plan in the recording.
pub const META_PLAN: &str = "rig.plan";
/// Metadata record of the measurements in the recording.
pub const META_MEASUREMENTS: &str = "rig.measurements";

/// Longest wait for one event before looking at the stop flag again.
const EVENT_TIMEOUT: Duration = Duration::from_millis(100);
/// No sample for this long (wall time) is a lost source: ERROR.
const SILENCE_LIMIT: Duration = Duration::from_secs(3);

/// `rig run`.
pub fn run(args: &RunArgs, stop: &StopFlag) -> Result<Outcome> {
    let start_time = journal::utc_iso8601(SystemTime::now());
    // Everything checked before anything moves or any file is made.
    let (plan, plan_text) = Plan::load(&args.plan)?;
    let rig = RigConfig::load_or_nominal(args.rig.as_deref())?;
    let limits = MotionLimits::DEFAULT;
    plan.check_motion(&plan_text, &limits)?;
    let segments: Vec<Vec<Segment>> = plan.phases.iter().map(|p| Segment::of(&p.motion)).collect();
    let (mut station, seed) = open_station(args, &plan, &rig, &limits)?;
    for (phase, segs) in plan.phases.iter().zip(&segments) {
        for seg in segs {
            station.check(seg).map_err(|e| {
                anyhow!(
                    "plan {}, line {}: phase `{}`: {e}; refused before anything moves",
                    plan.origin,
                    phase.line,
                    phase.name
                )
            })?;
        }
    }
    let dir = &args.out;
    let files = OutFiles::prepare(args)?;
    let cal = match &args.cal {
        Some(p) => Some(CalibrationRecord {
            file: FileRecord::of(p)?,
            applied: false,
            note: "recorded only: calibration (issue 10) is not applied by this build",
        }),
        None => None,
    };
    let board = args.board.as_deref().map(FileRecord::of).transpose()?;
    let mut journal = Journal::create(&files.events, args.json)?;
    // The recording is attached first, so `run_started` (station, DUT,
    // operator, software) is in it too: reports are made from it alone.
    let mut rec = Recorder::create_partial(&files.recording)?;
    journal.attach(&mut rec)?;
    journal.emit(
        Some(&mut rec),
        "run_started",
        None,
        0,
        json!({
            "plan": plan.name, "plan_file": args.plan.display().to_string(),
            "source": args.source, "dut": args.dut, "station": args.station,
            "operator": args.operator, "software": SoftwareRecord::this(),
        }),
    )?;
    let mut runner = Runner::new(&plan, &rig, journal, rec, args.json);
    runner.write_meta(args, &plan, &plan_text, &rig, seed)?;

    // Setup has started: from here the teardown always runs.
    let ending = runner.execute(&plan, &segments, station.as_mut(), stop);
    let teardown = runner.teardown(station.as_mut());
    let ending = match (ending, teardown) {
        (Ok(e), Ok(())) => e,
        (Ok(Ending::Completed), Err(e)) => Ending::Error(format!("teardown: {e:#}")),
        (Ok(e), Err(_)) => e,
        (Err(e), _) => Ending::Error(format!("{e:#}")),
    };
    runner.progress.finish();
    let measurements = runner.all_measurements(&plan);
    let judged = outcome::judge(&measurements, &ending);
    let recording = runner.finish_recording(&measurements, &judged, &files.recording);
    let source = SourceRecord {
        spec: args.source.clone(),
        info: station.source_info(),
        firmware: runner.firmware.clone(),
        motion: station.motion(),
        seed,
    };
    let record = RunRecord {
        schema: record::SCHEMA,
        plan: PlanRef {
            name: plan.name.clone(),
            version: plan.version.clone(),
        },
        outcome: judged.outcome,
        marginal: judged.marginal,
        exit_code: judged.outcome.exit_code(),
        stopped: match &ending {
            Ending::Completed => "completed".into(),
            Ending::Aborted(w) => format!("aborted: {w}"),
            Ending::Error(w) => format!("error: {w}"),
        },
        findings: judged.findings.clone(),
        station: args.station.clone(),
        dut: args.dut.clone(),
        operator: args.operator.clone(),
        software: SoftwareRecord::this(),
        source,
        files: Files {
            plan: FileRecord {
                path: args.plan.display().to_string(),
                sha256: record::sha256_hex(plan_text.as_bytes()),
            },
            rig: FileRecord {
                path: args
                    .rig
                    .as_ref()
                    .map_or("nominal".into(), |p| p.display().to_string()),
                sha256: record::sha256_hex(rig.text.as_bytes()),
            },
            board,
            calibration: cal,
            recording: recording.as_ref().ok().cloned(),
            events: files.events.display().to_string(),
        },
        start_time,
        end_time: journal::utc_iso8601(SystemTime::now()),
        duration_s: runner.last_t_s,
        phases: runner.phase_records.clone(),
        measurements: measurements.clone(),
        resolver_zero_rad: runner.zero.map(|z| z.offset_rad),
        safety: limits,
    };
    let written = output::write_whole(
        &files.run_json,
        &(serde_json::to_string_pretty(&record)? + "\n"),
    );
    let t = runner.last_t_s;
    let ended = runner.journal.emit(
        None,
        "run_ended",
        Some(t),
        0,
        json!({"outcome": judged.outcome, "marginal": judged.marginal,
               "exit_code": judged.outcome.exit_code(), "run_json": files.run_json.display().to_string()}),
    );
    report(&plan, &record, args.json, dir)?;
    written?;
    // The acceptance report (issue 12), made from the finished recording
    // alone, so `rig report DIR/recording.mcap` regenerates it bit for bit.
    if recording.is_ok() {
        crate::report::write(
            &files.recording,
            dir,
            &crate::report::gather::Options::default(),
        )?;
    }
    ended?;
    if let Err(e) = recording {
        bail!("{e:#}");
    }
    match judged.outcome {
        RunOutcome::Pass => Ok(Outcome::Ok),
        RunOutcome::Fail => Ok(Outcome::AccuracyFailed),
        RunOutcome::DataQuality => Ok(Outcome::DataQualityFailed),
        RunOutcome::Error | RunOutcome::Aborted => bail!(
            "run {}: {}; the run record is {}",
            judged.outcome.name(),
            record.stopped,
            files.run_json.display()
        ),
    }
}

/// The files of `--out DIR`.
struct OutFiles {
    run_json: PathBuf,
    events: PathBuf,
    recording: PathBuf,
}

impl OutFiles {
    /// Creates DIR (and its parents) and refuses one that holds a run
    /// already, or an output that is an input.
    fn prepare(args: &RunArgs) -> Result<Self> {
        let dir = &args.out;
        if dir.exists() && !dir.is_dir() {
            return Err(
                UsageError::new(format!("--out {}: not a directory", dir.display())).into(),
            );
        }
        let files = Self {
            run_json: dir.join(RUN_JSON),
            events: dir.join(EVENTS_JSONL),
            recording: dir.join(RECORDING),
        };
        let partial = output::with_suffix(&files.recording, output::PARTIAL_SUFFIX);
        for f in [&files.run_json, &files.events, &files.recording, &partial] {
            if f.exists() {
                return Err(UsageError::new(format!(
                    "--out {}: holds a run already ({} exists); give a new directory",
                    dir.display(),
                    f.display()
                ))
                .into());
            }
        }
        let mut inputs: Vec<Named<'_>> = vec![("the plan".into(), args.plan.as_path())];
        inputs.extend(args.rig.as_deref().map(|p| ("--rig".to_string(), p)));
        inputs.extend(args.board.as_deref().map(|p| ("--board".to_string(), p)));
        inputs.extend(args.cal.as_deref().map(|p| ("--cal".to_string(), p)));
        let outputs: Vec<Named<'_>> = vec![
            ("--out run.json".into(), files.run_json.as_path()),
            ("--out events.jsonl".into(), files.events.as_path()),
            ("--out recording.mcap".into(), files.recording.as_path()),
        ];
        output::refuse_same_files(&inputs, &outputs)?;
        std::fs::create_dir_all(dir).map_err(|e| {
            anyhow!(
                "cannot create --out {}: {}",
                dir.display(),
                output::io_cause(&e)
            )
        })?;
        Ok(files)
    }
}

/// The station `--source` names, and the simulation's seed.
fn open_station(
    args: &RunArgs,
    plan: &Plan,
    rig: &RigConfig,
    limits: &MotionLimits,
) -> Result<(Box<dyn CheckedStation>, Option<u64>)> {
    let source = args.source.as_str();
    if source == "mock" {
        let sim = SimSpec {
            scenario: sim::Scenario::parse("free-swing").map_err(|e| anyhow!("{e}"))?,
            seed: args.seed.unwrap_or(crate::spec::DEFAULT_SEED),
            rate_hz: plan.setup.rate_hz,
            board: args.board.clone(),
            link: crate::sim_source::MockLink::default(),
            faults: sim::wire::Faults::default(),
        };
        // The board file is read now, so a bad one is refused before anything moves.
        crate::sources::sim_config(&sim, rig)?;
        let seed = sim.seed;
        return Ok((
            Box::new(SimStation::new(sim, rig.clone(), args.realtime)),
            Some(seed),
        ));
    }
    if source.starts_with("mock:") {
        return Err(UsageError::new(format!(
            "--source {source}: `rig run` takes `--source mock`; the plan says what the simulated rig does"
        ))
        .into());
    }
    for (flag, given) in [
        ("--board", args.board.is_some()),
        ("--seed", args.seed.is_some()),
    ] {
        if given {
            return Err(UsageError::new(format!(
                "{flag} applies to --source mock (the simulated rig), not {source}"
            ))
            .into());
        }
    }
    let flags = SourceFlags {
        realtime: args.realtime,
        baud: args.baud,
        bitrate_bps: args.bitrate,
        ..SourceFlags::default()
    };
    let spec = SourceSpec::parse(source, &flags)?;
    if matches!(spec, SourceSpec::Candump { .. } | SourceSpec::Mcap { .. }) {
        return Err(UsageError::new(format!(
            "--source {source}: a replay cannot be moved by a plan; `rig validate` judges a recording"
        ))
        .into());
    }
    let opened = crate::sources::open(&spec, rig)?;
    let mover: Box<dyn mover::Mover> = Box::new(TrajectoryMover::new(*limits));
    Ok((
        Box::new(DriveStation::new(
            opened.source,
            source.to_string(),
            Some(mover),
        )),
        None,
    ))
}

/// A station that can say before the run whether it can do a segment.
trait CheckedStation: Station {
    fn check(&mut self, segment: &Segment) -> Result<(), String>;
}

impl CheckedStation for SimStation {
    fn check(&mut self, segment: &Segment) -> Result<(), String> {
        SimStation::check(segment)
    }
}

impl CheckedStation for DriveStation {
    fn check(&mut self, segment: &Segment) -> Result<(), String> {
        DriveStation::check(self, segment)
    }
}

/// One sample of a phase, kept until the phase is measured.
#[derive(Debug, Clone, Copy)]
struct Kept {
    t_s: f64,
    raw: RawSample,
    estimate: KneeEstimate,
    /// Index of the measured window it is in.
    window: Option<usize>,
}

/// A phase while it runs.
#[derive(Debug, Default)]
struct PhaseBuf {
    samples: Vec<Kept>,
    windows: Vec<(f64, f64)>,
    lost: u64,
    problems: u64,
}

/// The state of a run.
struct Runner {
    journal: Journal,
    rec: Option<Recorder<OutFile>>,
    rig: RigConfig,
    streaming: StreamingEstimator,
    lowpass_hz: f64,
    first_board_us: Option<u64>,
    last_seq: Option<u64>,
    last_log_ns: u64,
    last_t_s: f64,
    samples: u64,
    lost: u64,
    problems: u64,
    zero: Option<ResolverZero>,
    firmware: Option<String>,
    live: LiveError,
    progress: Progress,
    shown: Shown,
    moving: bool,
    phase_records: Vec<PhaseRecord>,
    results: BTreeMap<String, MeasurementRecord>,
    pending_refs: Vec<(u64, RawSample)>,
}

impl Runner {
    fn new(
        plan: &Plan,
        rig: &RigConfig,
        journal: Journal,
        rec: Recorder<OutFile>,
        json: bool,
    ) -> Self {
        Self {
            journal,
            rec: Some(rec),
            rig: rig.clone(),
            streaming: StreamingEstimator::new(KneeEstimator::new(rig.geometry, rig.estimator)),
            lowpass_hz: plan.setup.lowpass_hz,
            first_board_us: None,
            last_seq: None,
            last_log_ns: 0,
            last_t_s: 0.0,
            samples: 0,
            lost: 0,
            problems: 0,
            zero: None,
            firmware: None,
            live: LiveError::new(plan.setup.rate_hz as usize),
            progress: Progress::new(plan.duration_s(), !json),
            shown: Shown::default(),
            moving: false,
            phase_records: Vec::new(),
            results: BTreeMap::new(),
            pending_refs: Vec::new(),
        }
    }

    fn rec(&mut self) -> Result<&mut Recorder<OutFile>> {
        self.rec
            .as_mut()
            .ok_or_else(|| anyhow!("the recording is already finished"))
    }

    fn emit(&mut self, name: &str, fields: serde_json::Value) -> Result<()> {
        let t = self.first_board_us.map(|_| self.last_t_s);
        let log_ns = self.last_log_ns;
        let rec = self.rec.as_mut();
        let progress = &self.progress;
        let journal = &mut self.journal;
        progress.suspend(|| journal.emit(rec, name, t, log_ns, fields))
    }

    /// The `rig.run` and `rig.plan` records.
    fn write_meta(
        &mut self,
        args: &RunArgs,
        plan: &Plan,
        plan_text: &str,
        rig: &RigConfig,
        seed: Option<u64>,
    ) -> Result<()> {
        let mut phases = Vec::new();
        let mut t = plan.setup.settle_s;
        for p in &plan.phases {
            let d = p.motion.duration_s();
            phases.push(Phase {
                name: p.name.clone(),
                start_s: t,
                end_s: Some(t + d),
            });
            t += d;
        }
        let board_toml = match &args.board {
            Some(p) => Some(crate::config::load_board(p)?.1),
            None => None,
        };
        let meta = RunMeta {
            software: Some(format!("rig {}", env!("CARGO_PKG_VERSION"))),
            command: Some(std::env::args().collect::<Vec<_>>().join(" ")),
            source: Some(args.source.clone()),
            source_info: None,
            rig_toml: Some(rig.text.clone()),
            rig_origin: Some(rig.origin.clone()),
            board_toml,
            seed,
            duration_s: Some(t),
            phases,
            estimator_config: Some(rig.estimator),
            calibration: Some(
                "nominal ICD scale: counts / 4096 * 9.80665 m/s^2; resolver zero from the plan's first rest phase (--cal recorded, not applied)".into(),
            ),
        };
        let rec = self.rec()?;
        rec.run_meta(&meta)?;
        rec.metadata(
            META_PLAN,
            BTreeMap::from([
                ("name".into(), plan.name.clone()),
                ("path".into(), args.plan.display().to_string()),
                ("sha256".into(), record::sha256_hex(plan_text.as_bytes())),
                ("text".into(), plan_text.to_string()),
            ]),
        )
    }

    /// Setup, then every phase; how it ended.
    fn execute(
        &mut self,
        plan: &Plan,
        segments: &[Vec<Segment>],
        station: &mut dyn CheckedStation,
        stop: &StopFlag,
    ) -> Result<Ending> {
        self.emit("setup_started", json!({"motion": station.motion()}))?;
        let mut t_plan = 0.0;
        if plan.setup.settle_s > 0.0 {
            let settle = Segment::Rest {
                duration_s: plan.setup.settle_s,
            };
            let mut buf = PhaseBuf::default();
            if let Some(end) = self.run_segment(&settle, None, &mut buf, station, stop)? {
                return Ok(end);
            }
            t_plan += plan.setup.settle_s;
        }
        self.emit("setup_done", json!({"firmware": self.firmware}))?;
        for (index, (phase, segs)) in plan.phases.iter().zip(segments).enumerate() {
            self.shown.phase = format!("{}/{} {}", index + 1, plan.phases.len(), phase.name);
            self.emit(
                "phase_started",
                json!({"phase": phase.name, "kind": phase.motion.kind(), "index": index,
                       "planned_s": phase.motion.duration_s(), "start_s": t_plan}),
            )?;
            let mut buf = PhaseBuf::default();
            let start_s = t_plan;
            let mut cut: Option<Ending> = None;
            for seg in segs {
                let from = t_plan + seg.measured_from_s();
                let window = (from, t_plan + seg.duration_s());
                buf.windows.push(window);
                let w = buf.windows.len() - 1;
                if let Some(end) = self.run_segment(seg, Some(w), &mut buf, station, stop)? {
                    cut = Some(end);
                    break;
                }
                t_plan += seg.duration_s();
            }
            let completed = cut.is_none();
            self.phase_records.push(PhaseRecord {
                name: phase.name.clone(),
                kind: phase.motion.kind().into(),
                start_s,
                end_s: completed.then_some(t_plan),
                samples: buf.samples.len() as u64,
                lost: buf.lost,
                problems: buf.problems,
                completed,
            });
            if let Some(end) = cut {
                self.emit(
                    "phase_ended",
                    json!({"phase": phase.name, "completed": false,
                    "samples": buf.samples.len(), "lost": buf.lost, "problems": buf.problems}),
                )?;
                return Ok(end);
            }
            self.measure(phase, &mut buf)?;
            self.emit(
                "phase_ended",
                json!({"phase": phase.name, "completed": true,
                "samples": buf.samples.len(), "lost": buf.lost, "problems": buf.problems,
                "end_s": t_plan}),
            )?;
        }
        Ok(Ending::Completed)
    }

    /// One segment on the station; `Some(ending)` when the run must stop.
    fn run_segment(
        &mut self,
        seg: &Segment,
        window: Option<usize>,
        buf: &mut PhaseBuf,
        station: &mut dyn CheckedStation,
        stop: &StopFlag,
    ) -> Result<Option<Ending>> {
        if station.restarts_per_segment() {
            self.streaming =
                StreamingEstimator::new(KneeEstimator::new(self.rig.geometry, self.rig.estimator));
            self.live.clear();
        }
        self.moving = !matches!(seg, Segment::Rest { .. });
        if let Err(e) = station.begin(seg) {
            return self.fault("station", &format!("{e:#}")).map(Some);
        }
        let mut last_sample = Instant::now();
        loop {
            if stop.is_set() {
                let why = "interrupted (Ctrl-C, SIGTERM or SIGHUP)";
                self.emit("stop", json!({"reason": why}))?;
                return Ok(Some(Ending::Aborted(why.into())));
            }
            let step = match station.next(EVENT_TIMEOUT) {
                Ok(s) => s,
                Err(e) => return self.fault("source", &format!("{e:#}")).map(Some),
            };
            match step {
                None => {
                    if last_sample.elapsed() > SILENCE_LIMIT {
                        let why = format!("no sample for {} s", SILENCE_LIMIT.as_secs());
                        return self.fault("source", &why).map(Some);
                    }
                }
                Some(Step::SegmentDone) => return Ok(None),
                Some(Step::Event(SourceEvent::Sample(ev))) => {
                    last_sample = Instant::now();
                    let in_window = window.filter(|&w| {
                        let t = self.t_of(&ev);
                        let (a, b) = buf.windows[w];
                        t >= a && t < b
                    });
                    self.sample(&ev, buf, in_window)?;
                }
                Some(Step::Event(other)) => {
                    if let Some(why) = self.other_event(other, buf)? {
                        return self.fault("drive", &why).map(Some);
                    }
                }
            }
        }
    }

    /// A fault: journalled, the run ends in ERROR.
    fn fault(&mut self, what: &str, why: &str) -> Result<Ending> {
        self.emit("fault", json!({"what": what, "message": why}))?;
        self.emit("stop", json!({"reason": format!("{what} fault: {why}")}))?;
        Ok(Ending::Error(format!("{what}: {why}")))
    }

    fn t_of(&self, ev: &SampleEvent) -> f64 {
        let t0 = self.first_board_us.unwrap_or(ev.raw.board_time_us);
        ev.raw.board_time_us.saturating_sub(t0) as f64 * 1e-6
    }

    fn sample(
        &mut self,
        ev: &SampleEvent,
        buf: &mut PhaseBuf,
        window: Option<usize>,
    ) -> Result<()> {
        let raw = ev.raw;
        self.first_board_us.get_or_insert(raw.board_time_us);
        let t_s = self.t_of(ev);
        if let Some(prev) = self.last_seq {
            let mut c = SequenceCheck::default();
            c.next(prev, raw.seq);
            self.lost += c.lost;
            buf.lost += c.lost;
        }
        self.last_seq = Some(raw.seq);
        let log_ns = ev
            .host_time_ns
            .unwrap_or(raw.board_time_us.saturating_mul(1000));
        self.last_log_ns = log_ns;
        self.last_t_s = t_s;
        let estimate = self.streaming.update(&raw.to_accel_nominal()).estimate;
        let zero = self.zero;
        let rec = self.rec()?;
        rec.write_sample(log_ns, &SampleMsg::from_event(ev))?;
        rec.write_knee(log_ns, &crate::record::knee_msg(&estimate))?;
        if let Some(truth) = &ev.truth {
            rec.write_truth(log_ns, &TruthMsg::from(truth))?;
        }
        match zero {
            Some(z) => {
                rec.write_reference(log_ns, &crate::record::reference_msg(&raw, Some(z)))?;
                if let (Some(r), Some(e)) = (
                    pipeline::reference_rad(&raw, z.offset_rad),
                    estimate.valid_psi_rad(),
                ) {
                    self.live.push(wrap_pi(e - r));
                }
            }
            None => self.pending_refs.push((log_ns, raw)),
        }
        buf.samples.push(Kept {
            t_s,
            raw,
            estimate,
            window,
        });
        self.samples += 1;
        self.shown.run_s = t_s;
        self.shown.samples = self.samples;
        self.shown.lost = self.lost;
        self.shown.problems = self.problems;
        self.shown.knee_rms_rad = self.live.rms();
        self.progress.update(&self.shown);
        Ok(())
    }

    /// Records a non-sample event; `Some(why)` for a drive fault.
    fn other_event(&mut self, event: SourceEvent, buf: &mut PhaseBuf) -> Result<Option<String>> {
        let log = |t: Option<u64>, last: u64| t.unwrap_or(last);
        let last = self.last_log_ns;
        let moving = self.moving;
        let mut fault = None;
        match event {
            SourceEvent::Status {
                status,
                host_time_ns,
            } => {
                self.firmware = Some(format!("{}.{}", status.fw_major, status.fw_minor));
                self.rec()?.write_status(log(host_time_ns, last), &status)?;
            }
            SourceEvent::Problem(p) => {
                self.problems += 1;
                buf.problems += 1;
                self.rec()?
                    .write_problem(log(p.host_time_ns, last), &ProblemMsg::from_event(&p))?;
            }
            SourceEvent::MotorFeedback {
                feedback,
                host_time_ns,
            } => {
                use acc8r_proto::icd::state_bits::{FAULT, WATCHDOG_TRIPPED};
                let msg = DriveFeedbackMsg::new(&feedback, host_time_ns);
                self.rec()?
                    .write_drive_feedback(log(host_time_ns, last), &msg)?;
                if feedback.state & FAULT != 0 {
                    fault = Some("the hip drive reports a fault".to_string());
                } else if moving && feedback.state & WATCHDOG_TRIPPED != 0 {
                    fault = Some("the hip drive's command watchdog tripped".to_string());
                }
            }
            SourceEvent::MotorCommand {
                command,
                host_time_ns,
            } => self.link(LinkMsg::text(
                "motor_command",
                format!("{command:?}"),
                host_time_ns,
            ))?,
            SourceEvent::Command {
                command,
                host_time_ns,
            } => self.link(LinkMsg::text(
                "command",
                format!("{command:?}"),
                host_time_ns,
            ))?,
            SourceEvent::BoardTime {
                seq,
                board_time_us,
                host_time_ns,
            } => self.link(LinkMsg::board_time(seq, board_time_us, host_time_ns))?,
            SourceEvent::AdapterReply { line, host_time_ns } => {
                self.link(LinkMsg::text("adapter_reply", line, host_time_ns))?
            }
            SourceEvent::Sample(_) | SourceEvent::EndOfStream => {}
        }
        Ok(fault)
    }

    /// A link event on `/acc8r/link`, at its host time or the latest sample's.
    fn link(&mut self, msg: LinkMsg) -> Result<()> {
        let t = msg.host_time_ns.unwrap_or(self.last_log_ns);
        self.rec()?.write_link(t, &msg)
    }

    /// A phase's measurements, at its end (the resolver zero first, from
    /// the first rest phase).
    fn measure(&mut self, phase: &PlanPhase, buf: &mut PhaseBuf) -> Result<()> {
        let t: Vec<f64> = buf.samples.iter().map(|k| k.t_s).collect();
        let est: Vec<KneeEstimate> = buf.samples.iter().map(|k| k.estimate).collect();
        if self.zero.is_none() && matches!(phase.motion, plan::Motion::Rest { .. }) {
            let raw: Vec<RawSample> = buf.samples.iter().map(|k| k.raw).collect();
            let span = (t.first().copied().unwrap_or(0.0), f64::INFINITY);
            self.zero = pipeline::resolver_zero(&t, &est, &raw, span);
            if let Some(z) = self.zero {
                self.emit(
                    "resolver_zero",
                    json!({"phase": phase.name, "offset_rad": z.offset_rad,
                    "samples": z.samples, "spread_rad": z.spread_rad}),
                )?;
                for (log_ns, raw) in std::mem::take(&mut self.pending_refs) {
                    self.rec()?
                        .write_reference(log_ns, &crate::record::reference_msg(&raw, Some(z)))?;
                }
            }
        }
        let figures = self.figures(buf, &t, &est);
        for m in &phase.measurements {
            let (value_si, note) = measure::take(&m.what, &figures);
            let value = value_si.map(|v| v * m.units.per_si());
            let (outcome, marginal) = m.limit.judge(value);
            let r = MeasurementRecord {
                value,
                outcome,
                marginal,
                note,
                samples: figures.samples + figures.excluded,
                ..MeasurementRecord::unset(&phase.name, m)
            };
            self.emit(
                "measurement",
                json!({"id": r.id, "phase": r.phase, "what": r.what,
                "value": r.value, "units": r.units, "limit": r.limit_text,
                "outcome": r.outcome, "marginal": r.marginal, "note": r.note}),
            )?;
            if outcome == Verdict::Fail {
                let line = format!(
                    "rig run: {} FAIL: {} = {} {} (limit {} {})",
                    r.id,
                    r.what,
                    value.map_or("—".into(), |v| format!("{v:.6}")),
                    r.units,
                    r.limit_text,
                    r.units
                );
                self.progress.suspend(|| diag!("{line}"));
            }
            self.results.insert(r.id.clone(), r);
        }
        Ok(())
    }

    /// Validation of the phase's samples, its measured windows combined.
    fn figures(&self, buf: &PhaseBuf, t: &[f64], est: &[KneeEstimate]) -> Figures {
        let zero = self.zero;
        let reference: Vec<Option<f64>> = buf
            .samples
            .iter()
            .map(|k| zero.and_then(|z| pipeline::reference_rad(&k.raw, z.offset_rad)))
            .collect();
        let windows: Vec<Phase> = buf
            .windows
            .iter()
            .enumerate()
            .map(|(i, (a, b))| Phase {
                name: format!("w{i}"),
                start_s: *a,
                end_s: Some(*b),
            })
            .collect();
        let opts = ValidationOptions {
            lowpass_hz: self.lowpass_hz,
            ..ValidationOptions::default()
        };
        let v = validate(t, est, &reference, &windows, &opts);
        let parts: Vec<&crate::validate::PhaseReport> = v.phases.values().collect();
        let combined = |pick: fn(&crate::validate::PhaseReport) -> Option<Stats>| {
            combine(&parts.iter().filter_map(|p| pick(p)).collect::<Vec<_>>())
        };
        let mut lost = 0;
        let mut faults = 0;
        for pair in buf.samples.windows(2) {
            if pair[0].window.is_some() && pair[0].window == pair[1].window {
                let mut c = SequenceCheck::default();
                c.next(pair[0].raw.seq, pair[1].raw.seq);
                lost += c.lost;
            }
        }
        for k in &buf.samples {
            if k.window.is_some() && k.raw.resolver_fault() {
                faults += 1;
            }
        }
        Figures {
            raw: combined(|p| p.raw),
            lowpass: combined(|p| p.lowpass),
            aligned_raw: combined(|p| p.aligned.raw),
            aligned_lowpass: combined(|p| p.aligned.lowpass),
            delay_s: v.aligned.delay_s,
            samples: parts.iter().map(|p| p.samples).sum(),
            excluded: parts.iter().map(|p| p.excluded).sum(),
            lost,
            resolver_faults: faults,
            zero_known: zero.is_some(),
        }
    }

    /// Teardown: drive disabled, source stopped (always, once setup began).
    fn teardown(&mut self, station: &mut dyn CheckedStation) -> Result<()> {
        self.emit("teardown_started", json!({}))?;
        let r = station.teardown();
        // References that never got a zero are written null, as `rig record` does.
        let pending = std::mem::take(&mut self.pending_refs);
        for (log_ns, raw) in pending {
            let msg = crate::record::reference_msg(&raw, self.zero);
            self.rec()?.write_reference(log_ns, &msg)?;
        }
        self.emit(
            "teardown_done",
            json!({"drive_disabled": r.is_ok(),
            "error": r.as_ref().err().map(|e| format!("{e:#}"))}),
        )?;
        r
    }

    /// Every measurement of the plan: taken, or UNSET (not reached).
    fn all_measurements(&self, plan: &Plan) -> Vec<MeasurementRecord> {
        let mut out = Vec::new();
        for phase in &plan.phases {
            for m in &phase.measurements {
                out.push(
                    self.results
                        .get(&m.id)
                        .cloned()
                        .unwrap_or_else(|| MeasurementRecord {
                            note: Some(
                                "not reached: the run stopped before this phase ended".into(),
                            ),
                            ..MeasurementRecord::unset(&phase.name, m)
                        }),
                );
            }
        }
        out
    }

    /// The measurements and summary records, the recording finished and
    /// renamed into place; its path and SHA-256.
    fn finish_recording(
        &mut self,
        measurements: &[MeasurementRecord],
        judged: &Judgement,
        path: &Path,
    ) -> Result<FileRecord> {
        let mut rec = self
            .rec
            .take()
            .ok_or_else(|| anyhow!("the recording is already finished"))?;
        let mut entries = BTreeMap::new();
        for m in measurements {
            entries.insert(m.id.clone(), serde_json::to_string(m)?);
        }
        let summary = BTreeMap::from([
            ("samples".into(), self.samples.to_string()),
            ("lost".into(), self.lost.to_string()),
            ("problems".into(), self.problems.to_string()),
            ("outcome".into(), judged.outcome.name().into()),
            ("marginal".into(), judged.marginal.to_string()),
            ("ended_by".into(), judged.outcome.name().to_lowercase()),
        ]);
        let zero = self.zero;
        let mut zero_meta = BTreeMap::new();
        if let Some(z) = zero {
            zero_meta.insert("offset_rad".into(), z.offset_rad.to_string());
            zero_meta.insert("samples".into(), z.samples.to_string());
            zero_meta.insert("spread_rad".into(), z.spread_rad.to_string());
        }
        zero_meta.insert("method".into(), "circular mean of estimate - resolver over the valid samples of the plan's first rest phase".into());
        rec.metadata(META_MEASUREMENTS, entries)
            .and_then(|()| rec.metadata(crate::recording::META_RESOLVER_ZERO, zero_meta))
            .and_then(|()| rec.metadata(crate::recording::META_SUMMARY, summary))
            .and_then(|()| rec.finish())?;
        FileRecord::of(path)
    }
}

/// Statistics of several disjoint sets from theirs: `n`, `mean`, `rms`,
/// `std` and `max_abs` exact; `p95_abs` the largest of the parts' (an upper
/// bound).
pub fn combine(parts: &[Stats]) -> Option<Stats> {
    let n: usize = parts.iter().map(|s| s.n).sum();
    if n == 0 {
        return None;
    }
    let nf = n as f64;
    let mean = parts.iter().map(|s| s.mean * s.n as f64).sum::<f64>() / nf;
    let ms = parts
        .iter()
        .map(|s| s.rms * s.rms * s.n as f64)
        .sum::<f64>()
        / nf;
    Some(Stats {
        n,
        mean,
        std: (ms - mean * mean).max(0.0).sqrt(),
        rms: ms.sqrt(),
        max_abs: parts.iter().map(|s| s.max_abs).fold(0.0, f64::max),
        p95_abs: parts.iter().map(|s| s.p95_abs).fold(0.0, f64::max),
    })
}

/// The measurements as a table and the verdict: on standard output, or
/// standard error with `--json` (standard output has the events).
fn report(plan: &Plan, r: &RunRecord, json_mode: bool, dir: &Path) -> Result<()> {
    let mut s = format!(
        "rig run: plan {} on {}, {:.1} s of board time\n",
        plan.name, r.source.spec, r.duration_s
    );
    s += &format!(
        "  {:<14} {:<14} {:<18} {:>14} {:<6} {:<18} {}\n",
        "phase", "id", "what", "value", "units", "limit", "outcome"
    );
    for m in &r.measurements {
        let what = match &m.filter {
            Some(f) => format!("{} {f}", m.what),
            None => m.what.clone(),
        };
        s += &format!(
            "  {:<14} {:<14} {:<18} {:>14} {:<6} {:<18} {}{}\n",
            m.phase,
            m.id,
            what,
            m.value.map_or("—".into(), |v| format!("{v:.6}")),
            m.units,
            m.limit_text,
            m.outcome.name(),
            if m.marginal { " (marginal)" } else { "" }
        );
    }
    for f in &r.findings {
        s += &format!("  {f}\n");
    }
    s += &format!(
        "rig run: {}{} (exit {}); run record {}\n",
        r.outcome.name(),
        if r.marginal { ", marginal" } else { "" },
        r.exit_code,
        dir.join(RUN_JSON).display()
    );
    if json_mode {
        for line in s.lines() {
            diag!("{line}");
        }
        Ok(())
    } else {
        output::print(&s)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn combined_stats_equal_the_stats_of_the_union() {
        let a = [0.1, -0.3, 0.25, 0.0];
        let b = [1.0, -2.0, 0.5];
        let all: Vec<f64> = a.iter().chain(&b).copied().collect();
        let (sa, sb, su) = (
            Stats::of(&a).unwrap(),
            Stats::of(&b).unwrap(),
            Stats::of(&all).unwrap(),
        );
        let c = combine(&[sa, sb]).unwrap();
        assert_eq!(c.n, su.n);
        for (x, y) in [
            (c.mean, su.mean),
            (c.rms, su.rms),
            (c.std, su.std),
            (c.max_abs, su.max_abs),
        ] {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
        assert!(c.p95_abs >= su.p95_abs);
        assert!(combine(&[]).is_none());
    }
}
