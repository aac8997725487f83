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
//! `--cal FILE` is applied as `rig record --cal` applies it: every sample's
//! channels and sites corrected before the estimator, the calibration's
//! resolver zero, the file stored in the recording (`rig.calibration`).
//! Without it counts become m/s² by the ICD's nominal scale and the
//! resolver zero comes from the plan's first `rest` phase. Where the plan
//! has static phases, their poses are fitted as `rig calibrate` fits rest
//! poses (the `calib` crate) and the fit's residuals are the
//! `calibration-residual` measurement ([`calibrate_static`]).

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
use std::time::{Duration, SystemTime};

use acc8r_proto::RawSample;
use anyhow::{anyhow, bail, Result};
use drivers::{SampleEvent, SourceEvent};
use estimator::{KneeEstimate, KneeEstimator, Phase, StreamingEstimator};
use serde_json::json;

use crate::cli::RunArgs;
use crate::config::RigConfig;
use crate::diag;
use crate::error::UsageError;
use crate::output::{self, Named, OutFile};
use crate::pipeline::{self, ResolverZero, SequenceCheck};
use crate::recording::{
    DriveCommandMsg, DriveFeedbackMsg, LinkMsg, ProblemMsg, Recorder, RunMeta, SampleMsg, TruthMsg,
};
use crate::signal::StopFlag;
use crate::spec::{SimSpec, SourceFlags, SourceSpec};
use crate::validate::{validate, Stats, ValidationOptions};
use crate::verdict::Outcome;

use journal::Journal;
use measure::{Figures, Verdict};
use mover::Segment;
use outcome::{Ending, Judgement, RunOutcome};
use plan::{Plan, PlanPhase};
use progress::{LiveError, Progress, Shown};
use record::{
    CalibrationRecord, FileRecord, Files, MeasurementRecord, PhaseRecord, PlanRef, RunRecord,
    SoftwareRecord, SourceRecord,
};
use station::{DriveStation, Station, StationConfig, Step};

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

/// Longest wait for one event before looking at the stop flag again (the
/// guard's own sample timeout: the station judges silence).
const EVENT_TIMEOUT: Duration = crate::drive::SAMPLE_TIMEOUT;

/// `rig run`.
pub fn run(args: &RunArgs, stop: &StopFlag) -> Result<Outcome> {
    let start_time = journal::utc_iso8601(SystemTime::now());
    // Everything checked before anything moves or any file is made.
    let (plan, plan_text) = Plan::load(&args.plan)?;
    let rig = RigConfig::load_or_nominal(args.rig.as_deref())?;
    let limits = rig.safety;
    plan.check_motion(&plan_text, &limits, &rig.origin)?;
    let segments: Vec<Vec<Segment>> = plan.phases.iter().map(|p| Segment::of(&p.motion)).collect();
    let (mut station, seed, board_toml) = open_station(args, &plan, &rig)?;
    for (phase, segs) in plan.phases.iter().zip(&segments) {
        for seg in segs {
            if let Err(r) = station.check(seg) {
                let msg = format!(
                    "plan {}, line {}: phase `{}`: {}; refused before anything moves",
                    plan.origin, phase.line, phase.name, r.message
                );
                return Err(if r.usage {
                    UsageError::new(msg).into()
                } else {
                    anyhow!(msg)
                });
            }
        }
    }
    // The calibration, checked against this board and rig before anything moves.
    let cal = args
        .cal
        .as_deref()
        .map(crate::calfile::Loaded::load)
        .transpose()?;
    let applied = match &cal {
        Some(c) => {
            let info = station.source_info();
            let spec = if args.source == "mock" {
                "mock:driven"
            } else {
                args.source.as_str()
            };
            let board =
                crate::calfile::board_identity(info.as_ref(), Some(spec), board_toml.as_deref());
            Some(c.applied(&board, &rig.geometry)?)
        }
        None => None,
    };
    let dir = &args.out;
    let files = OutFiles::prepare(args)?;
    let cal_record = match (&args.cal, &applied) {
        (Some(p), Some(a)) => Some(CalibrationRecord {
            file: FileRecord::of(p)?,
            applied: true,
            note: format!(
                "applied: channels and sites corrected before the estimator, its resolver zero ({})",
                a.note
            ),
        }),
        _ => None,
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
    let mut runner = Runner::new(&plan, &rig, journal, rec, args.json, applied);
    let info = station.source_info();
    runner.write_meta(args, &plan, &plan_text, &rig, seed, cal.as_ref(), info)?;

    // Setup has started: from here the teardown always runs.
    let ending = runner.execute(&plan, &segments, &mut station, stop);
    let teardown = runner.teardown(&mut station, &plan, stop);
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
            calibration: cal_record,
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
        drive: station.drive_record(),
        calibration_fit: runner.calibration_fit.clone(),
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

/// The station `--source` names, the simulation's seed and the board
/// file's text.
fn open_station(
    args: &RunArgs,
    plan: &Plan,
    rig: &RigConfig,
) -> Result<(DriveStation, Option<u64>, Option<String>)> {
    let source = args.source.as_str();
    let mut config = StationConfig {
        limits: rig.safety,
        rate_hz: plan.setup.rate_hz,
        has_drive: !args.no_drive,
        simulated: false,
        realtime: args.realtime,
    };
    if source == "mock" {
        // The simulated board with its hip drive, one simulation for the
        // whole run, through the simulated UART link and the real decoders.
        let sim = SimSpec {
            scenario: sim::Scenario::Driven,
            seed: args.seed.unwrap_or(crate::spec::DEFAULT_SEED),
            rate_hz: plan.setup.rate_hz,
            board: args.board.clone(),
            link: crate::sim_source::MockLink::default(),
            faults: sim::wire::Faults::default(),
        };
        // The board file is read now, so a bad one is refused before anything moves.
        let (mock, board_toml) = crate::sources::sim_config(&sim, rig)?;
        let src = crate::sim_source::open(&mock, sim.link, sim.faults)
            .map_err(|e| anyhow!("the simulated rig: {e}"))?;
        config.simulated = true;
        let station = DriveStation::new(src, "mock".into(), config)?;
        return Ok((station, Some(sim.seed), board_toml));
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
        baud: args.line.baud,
        bitrate_bps: args.line.bitrate,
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
    let station = DriveStation::new(opened.source, source.to_string(), config)?;
    Ok((station, None, None))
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
    phase_records: Vec<PhaseRecord>,
    /// `--cal`, applied to every sample.
    cal: Option<crate::calfile::Applied>,
    /// The fit of the static phases' poses (run.json `calibration_fit`).
    calibration_fit: Option<serde_json::Value>,
    /// Every static phase's samples, for the calibration fit (nominal m/s²
    /// and the drive's latest hip angle).
    static_samples: Vec<calib::Sample>,
    /// The static fit's rms residual, m/s², or why there is none.
    static_residual: Result<f64, String>,
    last_hip_rad: Option<f64>,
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
        cal: Option<crate::calfile::Applied>,
    ) -> Self {
        let geometry = cal
            .as_ref()
            .map_or(rig.geometry, |a| a.corrector.geometry());
        Self {
            journal,
            rec: Some(rec),
            streaming: StreamingEstimator::new(KneeEstimator::new(geometry, rig.estimator)),
            lowpass_hz: plan.setup.lowpass_hz,
            first_board_us: None,
            last_seq: None,
            last_log_ns: 0,
            last_t_s: 0.0,
            samples: 0,
            lost: 0,
            problems: 0,
            zero: cal.as_ref().map(ResolverZero::of_calibration),
            firmware: None,
            live: LiveError::new(plan.setup.rate_hz as usize),
            progress: Progress::new(plan.duration_s(), !json),
            shown: Shown::default(),
            phase_records: Vec::new(),
            cal,
            calibration_fit: None,
            static_samples: Vec::new(),
            static_residual: Err("no static phase before this measurement".into()),
            last_hip_rad: None,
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

    /// The `rig.run` and `rig.plan` records (and `rig.calibration` with `--cal`).
    #[allow(clippy::too_many_arguments)]
    fn write_meta(
        &mut self,
        args: &RunArgs,
        plan: &Plan,
        plan_text: &str,
        rig: &RigConfig,
        seed: Option<u64>,
        cal: Option<&crate::calfile::Loaded>,
        source_info: Option<drivers::SourceInfo>,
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
            // What the station's source says it is (the board's identity
            // for a calibration read back from the recording).
            source_info,
            rig_toml: Some(rig.text.clone()),
            rig_origin: Some(rig.origin.clone()),
            board_toml,
            seed,
            duration_s: Some(t),
            phases,
            estimator_config: Some(rig.estimator),
            calibration: Some(match &self.cal {
                Some(a) => format!(
                    "calibration {}: corrected channels and sites, its resolver zero",
                    a.note
                ),
                None => "nominal ICD scale: counts / 4096 * 9.80665 m/s^2; resolver zero from the plan's first rest phase".into(),
            }),
        };
        let rec = self.rec()?;
        rec.run_meta(&meta)?;
        if let Some(c) = cal {
            rec.metadata(crate::calfile::META_CALIBRATION, c.metadata())?;
        }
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
        station: &mut dyn Station,
        stop: &StopFlag,
    ) -> Result<Ending> {
        self.emit("setup_started", json!({"motion": station.motion()}))?;
        let mut t_plan = 0.0;
        if plan.setup.settle_s > 0.0 {
            let settle = Segment::Rest {
                duration_s: plan.setup.settle_s,
            };
            let mut buf = PhaseBuf::default();
            if let (_, Some(end)) =
                self.run_segment(&settle, false, &mut buf, station, stop, false)?
            {
                return Ok(end);
            }
            t_plan += plan.setup.settle_s;
        }
        self.emit("setup_done", json!({"firmware": self.firmware}))?;
        // Plan time follows the station's segment starts (an operator
        // prompt takes as long as the operator does).
        t_plan = self.last_t_s.max(t_plan);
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
            let statics = matches!(phase.motion, plan::Motion::Static { .. });
            for seg in segs {
                let (t0, end) = self.run_segment(seg, true, &mut buf, station, stop, statics)?;
                t_plan = t0 + seg.duration_s();
                if let Some(end) = end {
                    cut = Some(end);
                    break;
                }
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

    /// One segment on the station: its start (board time, s), and
    /// `Some(ending)` when the run must stop. With `measured`, the
    /// segment's measured window is added to `buf`; with `statics`, its
    /// samples are kept for the calibration fit.
    fn run_segment(
        &mut self,
        seg: &Segment,
        measured: bool,
        buf: &mut PhaseBuf,
        station: &mut dyn Station,
        stop: &StopFlag,
        statics: bool,
    ) -> Result<(f64, Option<Ending>)> {
        let t0 = match station.begin(seg) {
            Ok(t0) => t0,
            Err(e) => {
                let t = self.last_t_s;
                return Ok((t, Some(self.fault("station", &format!("{e:#}"))?)));
            }
        };
        let window = measured.then(|| {
            buf.windows
                .push((t0 + seg.measured_from_s(), t0 + seg.duration_s()));
            buf.windows.len() - 1
        });
        loop {
            if stop.is_set() {
                let s = station.interrupt();
                self.drain_queued(station)?;
                let why = "interrupted (Ctrl-C, SIGTERM or SIGHUP)";
                self.emit("stop", json!({"reason": why, "drive": s.to_string()}))?;
                return Ok((t0, Some(Ending::Aborted(why.into()))));
            }
            let step = match station.next(EVENT_TIMEOUT) {
                Ok(s) => s,
                Err(e) => return Ok((t0, Some(self.fault("source", &format!("{e:#}"))?))),
            };
            match step {
                None => {}
                Some(Step::SegmentDone) => return Ok((t0, None)),
                Some(Step::Stopped(s)) => {
                    let what = match s.reason {
                        crate::drive::StopReason::SourceLost { .. }
                        | crate::drive::StopReason::SamplesStopped { .. } => "source",
                        _ => "drive",
                    };
                    self.emit("drive_stopped", json!({"kind": s.reason.kind(), "stop": s}))?;
                    return Ok((t0, Some(self.fault(what, &s.to_string())?)));
                }
                Some(Step::Event(SourceEvent::Sample(ev))) => {
                    let in_window = window.filter(|&w| {
                        let t = self.t_of(&ev);
                        let (a, b) = buf.windows[w];
                        t >= a && t < b
                    });
                    if statics && in_window.is_some() {
                        self.keep_static(&ev);
                    }
                    self.sample(&ev, buf, in_window)?;
                }
                Some(Step::Command {
                    command,
                    board_time_us,
                    host_time_ns,
                }) => self.command(&command, board_time_us, host_time_ns)?,
                Some(Step::Event(other)) => self.other_event(other, buf)?,
            }
        }
    }

    /// Records the commands an interrupt queued (the disable).
    fn drain_queued(&mut self, station: &mut dyn Station) -> Result<()> {
        // The queue holds at most the disable and its stop; read it without
        // waiting on the source.
        for _ in 0..4 {
            match station.next(Duration::ZERO)? {
                Some(Step::Command {
                    command,
                    board_time_us,
                    host_time_ns,
                }) => self.command(&command, board_time_us, host_time_ns)?,
                Some(Step::Event(SourceEvent::Sample(ev))) => {
                    let mut scratch = PhaseBuf::default();
                    self.sample(&ev, &mut scratch, None)?;
                }
                Some(Step::Event(other)) => {
                    let mut scratch = PhaseBuf::default();
                    self.other_event(other, &mut scratch)?;
                }
                _ => break,
            }
        }
        Ok(())
    }

    /// A MOTOR_CMD sent: on `/drive/command`.
    fn command(
        &mut self,
        command: &acc8r_proto::MotorCommand,
        board_time_us: Option<u64>,
        host_time_ns: Option<u64>,
    ) -> Result<()> {
        let t = host_time_ns.unwrap_or(self.last_log_ns);
        let msg = DriveCommandMsg::new(command, board_time_us);
        self.rec()?.write_drive_command(t, &msg)
    }

    /// A sample of a static phase's measured window, for the calibration fit.
    fn keep_static(&mut self, ev: &SampleEvent) {
        let t_s = self.t_of(ev);
        let a = ev.raw.to_accel_nominal();
        self.static_samples.push(calib::Sample {
            t_s,
            accel_mps2: a.accel_mps2,
            overrange: a.overrange,
            resolver_rad: (!ev.raw.resolver_fault()).then(|| ev.raw.resolver_raw_rad()),
            hip_rad: self.last_hip_rad,
        });
    }

    /// A fault: journalled, the run ends in ERROR.
    fn fault(&mut self, what: &str, why: &str) -> Result<Ending> {
        self.emit("fault", json!({"what": what, "message": why}))?;
        self.emit("stop", json!({"reason": format!("{what} fault: {why}")}))?;
        Ok(Ending::Error(format!("{what}: {why}")))
    }

    fn t_of(&self, ev: &SampleEvent) -> f64 {
        let t0 = self.first_board_us.unwrap_or(ev.raw.board_time_us);
        ev.raw.board_time_us.saturating_sub(t0) as f64 / 1e6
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
        let accel = pipeline::accel(&raw, self.cal.as_ref());
        let estimate = self.streaming.update(&accel).estimate;
        let zero = self.zero;
        let rec = self.rec()?;
        rec.write_sample(log_ns, &SampleMsg::from_event(ev))?;
        rec.write_knee_estimate(log_ns, &estimate)?;
        if let Some(truth) = &ev.truth {
            rec.write_truth(log_ns, &TruthMsg::from(truth))?;
        }
        match zero {
            Some(z) => {
                rec.write_reference(log_ns, &crate::record::reference_msg(&raw, Some(z)))?;
                if let Some(e) = crate::progress::knee_error_raw(&estimate, &raw, Some(z)) {
                    self.live.push(e);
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

    /// Records a non-sample event (the station has judged it already).
    fn other_event(&mut self, event: SourceEvent, buf: &mut PhaseBuf) -> Result<()> {
        let log = |t: Option<u64>, last: u64| t.unwrap_or(last);
        let last = self.last_log_ns;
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
                let msg = DriveFeedbackMsg::new(&feedback, host_time_ns);
                self.last_hip_rad = Some(feedback.hip_angle_rad());
                let t = log(host_time_ns, last);
                // Feedback without samples moves the recording's clock on.
                self.last_log_ns = self.last_log_ns.max(t);
                self.rec()?.write_drive_feedback(t, &msg)?;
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
        Ok(())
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
        let mut figures = self.figures(buf, &t, &est);
        if matches!(phase.motion, plan::Motion::Static { .. }) {
            let (fit, residual) = calibrate_static(&self.static_samples);
            self.emit("calibration_fit", json!({"phase": phase.name, "fit": fit}))?;
            self.calibration_fit = Some(fit);
            self.static_residual = residual;
        }
        match &self.static_residual {
            Ok(v) => figures.calibration_residual = Some(*v),
            Err(why) => figures.calibration_why = Some(why.clone()),
        }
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
            calibration_residual: None,
            calibration_why: None,
        }
    }

    /// Teardown (always, once setup began): the hip parked (normal end)
    /// or disabled (after a stop), its feedback recorded until it shows
    /// disabled, the source stopped.
    fn teardown(&mut self, station: &mut dyn Station, plan: &Plan, stop: &StopFlag) -> Result<()> {
        self.emit("teardown_started", json!({"park_s": plan.teardown.park_s}))?;
        station.begin_teardown(plan.teardown.park_s);
        let mut scratch = PhaseBuf::default();
        let mut interrupted = false;
        let mut problem: Option<String> = None;
        for _ in 0..10_000_000u64 {
            if stop.is_set() && !interrupted {
                interrupted = true;
                let s = station.interrupt();
                problem.get_or_insert(format!("interrupted while parking: {s}"));
            }
            match station.next(EVENT_TIMEOUT) {
                Ok(None) => {}
                Ok(Some(Step::SegmentDone)) => break,
                Ok(Some(Step::Stopped(s))) => {
                    self.emit("drive_stopped", json!({"kind": s.reason.kind(), "stop": s}))?;
                    problem.get_or_insert(s.to_string());
                }
                Ok(Some(Step::Event(SourceEvent::Sample(ev)))) => {
                    self.sample(&ev, &mut scratch, None)?
                }
                Ok(Some(Step::Command {
                    command,
                    board_time_us,
                    host_time_ns,
                })) => self.command(&command, board_time_us, host_time_ns)?,
                Ok(Some(Step::Event(other))) => self.other_event(other, &mut scratch)?,
                Err(e) => {
                    problem.get_or_insert(format!("{e:#}"));
                    break;
                }
            }
        }
        let r = station.finish();
        // References that never got a zero are written null, as `rig record` does.
        let pending = std::mem::take(&mut self.pending_refs);
        for (log_ns, raw) in pending {
            let msg = crate::record::reference_msg(&raw, self.zero);
            self.rec()?.write_reference(log_ns, &msg)?;
        }
        let drive = station.drive_record();
        self.emit(
            "teardown_done",
            json!({"drive_disabled": drive.as_ref().and_then(|d| d.disabled_at_end),
            "commands_sent": drive.as_ref().map(|d| d.commands_sent),
            "error": r.as_ref().err().map(|e| format!("{e:#}")).or(problem.clone())}),
        )?;
        r?;
        match problem {
            Some(p) => Err(anyhow!("{p}")),
            None => Ok(()),
        }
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

/// The static fit of the poses held in the plan's static phases (their
/// measured windows), as `rig calibrate` fits rest poses: poses found
/// ([`calib::find_poses`]), per-channel bias, gain and misalignment, θ1
/// per pose (the drive's feedback when recorded), the resolver zero
/// ([`calib::fit_static`]). The record for run.json, and the rms residual
/// (m/s²) or why there is none — a rig whose knee hangs in every pose
/// holds the lower bar at one angle, which cannot determine its channels:
/// the fit says so and names the poses to add.
pub fn calibrate_static(samples: &[calib::Sample]) -> (serde_json::Value, Result<f64, String>) {
    let poses = calib::find_poses(samples, &calib::RestConfig::default());
    let pose_list: Vec<serde_json::Value> = poses
        .poses
        .iter()
        .map(|p| {
            json!({"number": p.number, "start_s": p.start_s, "end_s": p.end_s,
                   "samples": p.samples, "hip_rad": p.hip_rad})
        })
        .collect();
    match calib::fit_static(&poses.poses, &calib::FitConfig::default()) {
        Ok(fit) => {
            let record = json!({
                "poses": pose_list,
                "rejected": poses.rejected.len(),
                "rms_residual_mps2": fit.rms_residual_mps2,
                "theta1_rad": fit.theta1_rad,
                "hip_from_feedback": fit.hip_from_feedback,
                "resolver_zero_rad": fit.resolver_zero_rad,
                "resolver_zero_sigma_rad": fit.resolver_zero_sigma_rad,
                "channels": fit.channels,
                "condition": fit.condition,
                "dof": fit.dof,
            });
            (record, Ok(fit.rms_residual_mps2))
        }
        Err(e) => {
            let why = format!("the static poses cannot be fitted: {e}");
            let record =
                json!({"poses": pose_list, "rejected": poses.rejected.len(), "error": why});
            (record, Err(why))
        }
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
