//! `rig record`: a source into an MCAP recording, in small steps on one
//! `Session`: check the files, open the source, open the recording, run the
//! loop (every source event through `Session::handle_event`), flush the
//! resolver zero, finish the file (whatever happened, so it stays
//! readable), summarise.
//!
//! Files: an output that is one of the inputs is refused before anything is
//! opened for writing (exit 2). The recording is written as `OUT.partial`
//! and renamed to `OUT` once finished (after the duration, the end of the
//! stream, Ctrl-C or a source that failed: the file is then complete); a
//! `.partial` left behind means the process was killed or its disk filled,
//! and `rig recover` makes it whole. The `--candump-out` log is written
//! under a temporary name and renamed when complete. A pipe as `--out` is
//! written straight (not seekable: the MCAP is streamed).

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use acc8r_proto::{BoardStatus, DecodeStats, RawSample};
use anyhow::{anyhow, bail, Context, Result};
use drivers::{SampleEvent, Source, SourceEvent, SourceInfo};
use estimator::{KneeEstimate, KneeEstimator, Phase, StreamingEstimator};

use crate::calfile;
use crate::cli::RecordArgs;
use crate::config::RigConfig;
use crate::diag;
use crate::error::UsageError;
use crate::link::Link;
use crate::output::{self, io_cause, with_suffix, Named, OutFile, PARTIAL_SUFFIX};
use crate::pipeline::{self, ResolverZero, SequenceCheck};
use crate::progress::{knee_error_raw, Watch};
use crate::recording::{
    DriveFeedbackMsg, LinkMsg, ProblemMsg, Recorder, ReferenceMsg, RunMeta, SampleMsg, TruthMsg,
    META_DECODE, META_RESOLVER_ZERO, META_SUMMARY,
};
use crate::signal::StopFlag;
use crate::spec::SourceSpec;
use crate::verdict::Outcome;

/// How counts become m/s² and the reference its zero, as recorded.
const CALIBRATION: &str =
    "nominal ICD scale: counts / 4096 * 9.80665 m/s^2; resolver zero from the rest phase";
/// How the resolver zero is found, as recorded.
const ZERO_METHOD: &str = "circular mean of estimate - resolver over the valid rest samples";
/// Longest wait for one source event before looking at the stop flag again.
const EVENT_TIMEOUT: Duration = Duration::from_millis(500);

/// `rig record`: records `args.source` until `--duration`, its end, an error
/// or `stop`; with `--validate`, validates the file written.
pub fn record(args: &RecordArgs, stop: &StopFlag) -> Result<Outcome> {
    let spec = args.source_spec()?;
    let duration_s = args.duration_s()?;
    args.stall_timeout_s()?;
    let limits = args.limits.limits()?;
    check_files(args, &spec)?;
    if args.progress_json {
        crate::progress::json_on_stdout();
    }
    let cal = args.cal.as_deref().map(calfile::Loaded::load).transpose()?;
    // Before the source starts (a board is sent START).
    OutFile::check_partial_free(&args.out)?;
    let started = open_source(args, &spec)?;
    let mut session = Session::open_recording(args, &spec, duration_s, started, cal)?;
    let run = session.run(stop).and_then(|()| session.flush_zero());
    let summary = session.finish(run)?;
    summary.print();
    if let Some(why) = &summary.stalled {
        diag!("rig record: {why}");
        return Ok(Outcome::DataQualityFailed);
    }
    if summary.samples == 0 {
        diag!(
            "rig record: no sample recorded: {}; {}",
            crate::stall::why_no_samples(&summary.decode_layers),
            summary.not_written()
        );
        return Ok(Outcome::DataQualityFailed);
    }
    if args.validate {
        // The calibration recorded with it is used.
        return crate::commands::validate_file(
            &args.out,
            None,
            None,
            args.json.as_deref(),
            None,
            false,
            &limits,
        );
    }
    Ok(Outcome::Ok)
}

/// Step 0: no output may be an input, nor another output (exit 2); and
/// `--validate` needs a recording it can read back.
fn check_files(args: &RecordArgs, spec: &SourceSpec) -> Result<(), UsageError> {
    let source = format!("--source {}", args.source);
    let mut inputs: Vec<Named<'_>> = Vec::new();
    match spec {
        SourceSpec::Candump { path, .. } | SourceSpec::Mcap { path, .. } => {
            inputs.push((source.clone(), path.as_path()))
        }
        SourceSpec::Serial { path, .. } | SourceSpec::Slcan { path, .. } => {
            inputs.push((source.clone(), Path::new(path)))
        }
        SourceSpec::Mock(_) | SourceSpec::Can { .. } => {}
    }
    inputs.extend(args.rig.as_deref().map(|p| ("--rig".to_string(), p)));
    inputs.extend(args.board.as_deref().map(|p| ("--board".to_string(), p)));
    inputs.extend(args.cal.as_deref().map(|p| ("--cal".to_string(), p)));
    let partial = with_suffix(&args.out, PARTIAL_SUFFIX);
    let mut outputs: Vec<Named<'_>> = vec![
        ("--out".into(), args.out.as_path()),
        (
            format!("--out {} (written as", args.out.display()),
            partial.as_path(),
        ),
    ];
    outputs.extend(
        args.candump_out
            .as_deref()
            .map(|p| ("--candump-out".to_string(), p)),
    );
    outputs.extend(args.json.as_deref().map(|p| ("--json".to_string(), p)));
    output::refuse_same_files(&inputs, &outputs)?;
    if args.progress_json {
        output::refuse_stdout(&outputs)?;
    }
    if args.validate {
        if let Ok(m) = std::fs::metadata(&args.out) {
            if !m.is_file() {
                return Err(UsageError::new(format!(
                    "--validate reads the recording back, and --out {} is not a regular file",
                    args.out.display()
                )));
            }
        }
    }
    Ok(())
}

/// A started source with what the recording keeps about it.
struct Started {
    source: Box<dyn Source>,
    info: SourceInfo,
    rig: RigConfig,
    board_toml: Option<String>,
    tap: Option<FrameLog>,
}

/// Step 1: the rig file, the source (opened, its frame tap set, started)
/// and the `--candump-out` log.
fn open_source(args: &RecordArgs, spec: &SourceSpec) -> Result<Started> {
    let mut rig = RigConfig::load_or_nominal(args.rig.as_deref())?;
    let opened = crate::sources::open(spec, &rig)?;
    if let (None, Some(text)) = (&args.rig, &opened.rig_toml) {
        rig = RigConfig::parse(text, &format!("{} (stored rig file)", args.source))?;
    }
    let mut source = opened.source;
    // The tap goes in before start(): a source may already receive frames
    // while it starts (SLCAN setup), and --candump-out must log them too.
    if args.candump_out.is_some() {
        match source.can_tap() {
            Some(tap) => tap.keep_frames(drivers::DEFAULT_TAP_CAPACITY),
            None => bail!("--candump-out: {} has no CAN frames to log", args.source),
        }
    }
    source
        .start()
        .with_context(|| format!("cannot start source {}", args.source))?;
    let info = source.info();
    let tap = match &args.candump_out {
        Some(path) => Some(FrameLog::create(path, &info)?),
        None => None,
    };
    Ok(Started {
        source,
        info,
        rig,
        board_toml: opened.board_toml,
        tap,
    })
}

/// Why the loop ended, as `rig.summary` says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ending {
    Duration,
    EndOfStream,
    Interrupted,
    /// No sample for `--stall-timeout` (the message says what arrived).
    Stall,
}

impl Ending {
    fn name(self) -> &'static str {
        match self {
            Ending::Duration => "duration",
            Ending::EndOfStream => "end of stream",
            Ending::Interrupted => "interrupted",
            Ending::Stall => "stall",
        }
    }
}

/// Whether the loop goes on after an event.
enum Flow {
    Go,
    End(Ending),
}

/// The running totals of a recording.
#[derive(Debug, Default)]
struct Totals {
    samples: u64,
    valid: u64,
    sequence: SequenceCheck,
    status: u64,
    first_board_us: Option<u64>,
    last_seq: Option<u64>,
    /// Log time of the latest sample, ns (STATUS is stamped with it).
    last_log_ns: u64,
}

/// A sample waiting for the resolver zero.
struct Pending {
    log_ns: u64,
    t_s: f64,
    raw: RawSample,
    estimate: KneeEstimate,
}

/// The link budget: warns once per sample rate the link cannot carry.
struct Budget {
    link: Option<Link>,
    checked_hz: Option<f64>,
}

impl Budget {
    fn check(&mut self, fs_hz: f64) {
        if let (Some(link), true) = (self.link, self.checked_hz != Some(fs_hz)) {
            self.checked_hz = Some(fs_hz);
            if let Some(w) = crate::link::check(link, fs_hz) {
                diag!("rig record: warning: {w}");
            }
        }
    }
}

/// One `rig record` run: the source, the recording and what is known so far.
struct Session {
    source_name: String,
    out: PathBuf,
    duration_s: f64,
    source: Box<dyn Source>,
    phases: Vec<Phase>,
    tap: Option<FrameLog>,
    rec: Recorder<OutFile>,
    /// The name the recording has while it is written (`OUT.partial`), and
    /// whether it is a `.partial` (renamed when finished).
    writing: PathBuf,
    partial: bool,
    budget: Budget,
    streaming: StreamingEstimator,
    /// The calibration applied to `/knee` and `/reference` (`--cal`).
    cal: Option<calfile::Applied>,
    /// Samples are buffered until the rest phase is over (its end, or the
    /// longest rest that detection would accept), then the zero is found.
    rest_end_s: f64,
    pending: Vec<Pending>,
    zero: Option<ResolverZero>,
    totals: Totals,
    ended_by: Ending,
    wall_start: Instant,
    /// The stall watch (none for a file replayed without --stall-timeout).
    stall: Option<crate::stall::StallWatch>,
    stalled: Option<String>,
    /// The progress display or JSON lines (`crate::progress`).
    watch: Watch,
}

impl Session {
    /// Step 2: the recording file with its `rig.run` record, and the
    /// estimator and budget for the source.
    fn open_recording(
        args: &RecordArgs,
        spec: &SourceSpec,
        duration_s: f64,
        started: Started,
        cal: Option<calfile::Loaded>,
    ) -> Result<Self> {
        let Started {
            source,
            info,
            rig,
            board_toml,
            tap,
        } = started;
        let board = calfile::board_identity(Some(&info), Some(&args.source), board_toml.as_deref());
        let applied = cal
            .as_ref()
            .map(|c| c.applied(&board, &rig.geometry))
            .transpose()?;
        // The rate is known now (simulated, replays) or from the first STATUS.
        let mut budget = Budget {
            link: spec.link(),
            checked_hz: None,
        };
        if let Some(fs) = info.sample_rate_hz {
            budget.check(fs);
        }
        let out = OutFile::partial(&args.out)?;
        let (writing, partial) = (out.while_written(), out.is_partial());
        if !out.is_seekable() {
            diag!(
                "rig record: --out {} is not seekable (a pipe or terminal): the recording is \
                 streamed to it as its chunks complete, not written under a temporary name",
                args.out.display()
            );
        }
        let mut rec = Recorder::on(out)?;
        let meta = RunMeta {
            software: Some(format!("rig {}", env!("CARGO_PKG_VERSION"))),
            command: Some(std::env::args().collect::<Vec<_>>().join(" ")),
            source: Some(args.source.clone()),
            source_info: Some(info.clone()),
            rig_toml: Some(rig.text.clone()),
            rig_origin: Some(rig.origin.clone()),
            board_toml,
            seed: spec.sim().map(|s| s.seed),
            duration_s: Some(duration_s),
            phases: info.phases.clone(),
            estimator_config: Some(rig.estimator),
            calibration: Some(applied.as_ref().map_or_else(
                || CALIBRATION.to_owned(),
                |a| {
                    format!(
                        "calibration {}: corrected channels and sites, its resolver zero",
                        a.note
                    )
                },
            )),
        };
        if let Err(e) = rec.run_meta(&meta) {
            bail!("{e:#}; {}", kept(&writing, partial));
        }
        if let Some(c) = &cal {
            if let Err(e) = rec.metadata(calfile::META_CALIBRATION, c.metadata()) {
                bail!("{e:#}; {}", kept(&writing, partial));
            }
        }
        let geometry = applied
            .as_ref()
            .map_or(rig.geometry, |a| a.corrector.geometry());
        Ok(Self {
            source_name: args.source.clone(),
            out: args.out.clone(),
            duration_s,
            source,
            rest_end_s: pipeline::rest_interval(&info.phases).1,
            watch: Watch::record(&args.source, duration_s, &info.phases),
            phases: info.phases,
            tap,
            rec,
            writing,
            partial,
            budget,
            streaming: StreamingEstimator::new(KneeEstimator::new(geometry, rig.estimator)),
            pending: Vec::new(),
            zero: applied.as_ref().map(ResolverZero::of_calibration),
            cal: applied,
            totals: Totals::default(),
            ended_by: Ending::Duration,
            wall_start: Instant::now(),
            // A file ends by itself; its pauses (--realtime) are its own: no
            // watch (and no clock read per event) unless --stall-timeout asks.
            stall: match (args.stall_timeout, spec) {
                (None, SourceSpec::Candump { .. } | SourceSpec::Mcap { .. }) => None,
                _ => Some(crate::stall::StallWatch::new(args.stall_timeout_s()?)),
            },
            stalled: None,
        })
    }

    /// Step 3: events until the duration, the end of the stream, `stop` or
    /// an error.
    fn run(&mut self, stop: &StopFlag) -> Result<()> {
        loop {
            if stop.is_set() {
                self.ended_by = Ending::Interrupted;
                return Ok(());
            }
            if let Some(why) = self
                .stall
                .as_mut()
                .and_then(|s| s.check(&*self.source, &self.source_name))
            {
                self.ended_by = Ending::Stall;
                self.stalled = Some(why);
                return Ok(());
            }
            let event = match self.source.next_event(EVENT_TIMEOUT) {
                Ok(Some(e)) => e,
                // Silence is the stall watch's, above.
                Ok(None) => {
                    self.watch.idle();
                    continue;
                }
                Err(e) => return Err(anyhow!("source {} failed: {e}", self.source_name)),
            };
            if let (SourceEvent::Sample(_), Some(stall)) = (&event, self.stall.as_mut()) {
                stall.sample(&*self.source);
            }
            self.drain_tap()?;
            if let Flow::End(why) = self.handle_event(event)? {
                self.ended_by = why;
                return Ok(());
            }
        }
    }

    /// Every source event is handled here.
    fn handle_event(&mut self, event: SourceEvent) -> Result<Flow> {
        match event {
            SourceEvent::Sample(ev) => self.record_sample(ev),
            SourceEvent::Status {
                status,
                host_time_ns,
            } => {
                self.record_status(&status, host_time_ns)?;
                Ok(Flow::Go)
            }
            SourceEvent::Problem(p) => {
                self.watch.problem();
                let t = self.log_time(p.host_time_ns);
                self.rec.write_problem(t, &ProblemMsg::from_event(&p))?;
                Ok(Flow::Go)
            }
            SourceEvent::MotorFeedback {
                feedback,
                host_time_ns,
            } => {
                let msg = DriveFeedbackMsg::new(&feedback, host_time_ns);
                let t = self.log_time(host_time_ns);
                self.rec.write_drive_feedback(t, &msg)?;
                Ok(Flow::Go)
            }
            SourceEvent::MotorCommand {
                command,
                host_time_ns,
            } => self.record_link(LinkMsg::text(
                "motor_command",
                format!("{command:?}"),
                host_time_ns,
            )),
            SourceEvent::Command {
                command,
                host_time_ns,
            } => self.record_link(LinkMsg::text(
                "command",
                format!("{command:?}"),
                host_time_ns,
            )),
            SourceEvent::BoardTime {
                seq,
                board_time_us,
                host_time_ns,
            } => self.record_link(LinkMsg::board_time(seq, board_time_us, host_time_ns)),
            SourceEvent::AdapterReply { line, host_time_ns } => {
                self.record_link(LinkMsg::text("adapter_reply", line, host_time_ns))
            }
            SourceEvent::EndOfStream => Ok(Flow::End(Ending::EndOfStream)),
        }
    }

    /// Log time of an event that is not a sample: its host time, else the
    /// latest sample's (board events carry no clock of their own).
    fn log_time(&self, host_time_ns: Option<u64>) -> u64 {
        host_time_ns.unwrap_or(self.totals.last_log_ns)
    }

    fn record_link(&mut self, msg: LinkMsg) -> Result<Flow> {
        let t = self.log_time(msg.host_time_ns);
        self.rec.write_link(t, &msg)?;
        Ok(Flow::Go)
    }

    fn record_status(&mut self, status: &BoardStatus, host_time_ns: Option<u64>) -> Result<()> {
        self.totals.status += 1;
        self.budget.check(f64::from(status.fs_hz));
        let t = self.log_time(host_time_ns);
        self.rec.write_status(t, status)
    }

    fn record_sample(&mut self, ev: SampleEvent) -> Result<Flow> {
        let raw = ev.raw;
        let totals = &mut self.totals;
        let t0 = *totals.first_board_us.get_or_insert(raw.board_time_us);
        let t_s = raw.board_time_us.saturating_sub(t0) as f64 * 1e-6;
        if t_s >= self.duration_s {
            return Ok(Flow::End(Ending::Duration));
        }
        if let Some(prev) = totals.last_seq {
            totals.sequence.next(prev, raw.seq);
        }
        totals.last_seq = Some(raw.seq);
        let log_ns = ev
            .host_time_ns
            .unwrap_or(raw.board_time_us.saturating_mul(1000));
        totals.last_log_ns = log_ns;
        self.rec.write_sample(log_ns, &SampleMsg::from_event(&ev))?;
        let estimate = self
            .streaming
            .update(&pipeline::accel(&raw, self.cal.as_ref()))
            .estimate;
        self.totals.samples += 1;
        self.totals.valid += u64::from(estimate.is_valid());
        self.rec.write_knee_estimate(log_ns, &estimate)?;
        if let Some(truth) = &ev.truth {
            self.rec.write_truth(log_ns, &TruthMsg::from(truth))?;
        }
        let zero = self.zero;
        self.watch
            .sample(t_s, Some(raw.seq), || knee_error_raw(&estimate, &raw, zero));
        match self.zero {
            Some(z) => self
                .rec
                .write_reference(log_ns, &reference_msg(&raw, Some(z)))?,
            None => {
                self.pending.push(Pending {
                    log_ns,
                    t_s,
                    raw,
                    estimate,
                });
                if t_s >= self.rest_end_s {
                    self.find_zero()?;
                }
            }
        }
        Ok(Flow::Go)
    }

    /// Moves the frames the tap kept into the `--candump-out` log.
    fn drain_tap(&mut self) -> Result<()> {
        if let Some(log) = self.tap.as_mut() {
            if let Some(can) = self.source.can_tap() {
                can.drain_frames(&mut log.buf);
            }
            log.write()?;
        }
        Ok(())
    }

    /// Finds the zero offset from the buffered samples of the rest phase
    /// (named by the source, else detected) and writes their references.
    fn find_zero(&mut self) -> Result<()> {
        let t: Vec<f64> = self.pending.iter().map(|p| p.t_s).collect();
        let est: Vec<KneeEstimate> = self.pending.iter().map(|p| p.estimate).collect();
        let raw: Vec<RawSample> = self.pending.iter().map(|p| p.raw).collect();
        let rest = pipeline::rest_interval_of_run(&self.phases, &t, &est);
        self.zero = pipeline::resolver_zero(&t, &est, &raw, rest);
        for p in self.pending.drain(..) {
            self.rec
                .write_reference(p.log_ns, &reference_msg(&p.raw, self.zero))?;
        }
        Ok(())
    }

    /// Step 4: a run that ended before the rest phase did still gets its
    /// zero (and its references).
    fn flush_zero(&mut self) -> Result<()> {
        if self.zero.is_none() {
            self.find_zero()?;
        }
        Ok(())
    }

    /// Step 5: stops the source, closes the frame log, writes the decode,
    /// zero and summary records, finishes the file and renames it from
    /// `OUT.partial` to `OUT`. `run` is how the loop ended: a failed run is
    /// `ended_by = "error"` in the summary, and its error is returned (after
    /// the summary is printed) saying the recording is finished. A recording
    /// that cannot be written (a full disk) stays `OUT.partial`, and the
    /// error says what it holds.
    fn finish(mut self, run: Result<()>) -> Result<Summary> {
        let ended_by = if run.is_err() {
            "error"
        } else {
            self.ended_by.name()
        };
        self.watch
            .finish(serde_json::json!({"out": self.out, "ended_by": ended_by,
                                             "valid": self.totals.valid}));
        let _ = self.source.stop();
        let tap = match self.tap.take() {
            Some(mut log) => {
                if let Some(can) = self.source.can_tap() {
                    can.drain_frames(&mut log.buf);
                }
                log.close()
            }
            None => Ok(()),
        };
        let decode = self.source.decode_stats();
        // A run that failed because the recording could not be written has
        // said so already; any other failure is the source's or the log's.
        let recording_failed = self.rec.failed().is_some();
        let other_failure = match (&run, &tap) {
            (Err(e), _) if !recording_failed => Some(format!("{e:#}")),
            (_, Err(e)) => Some(format!("{e:#}")),
            _ => None,
        };
        let ended = self.end_records(&decode, run.is_err() || tap.is_err());
        let t = &self.totals;
        let summary = Summary {
            source: self.source_name.clone(),
            out: self.out.clone(),
            samples: t.samples,
            valid: t.valid,
            lost: t.sequence.lost,
            wall_s: self.wall_start.elapsed().as_secs_f64(),
            zero: self.zero,
            decode: decode
                .iter()
                .map(|(layer, stats)| (layer.name().to_string(), *stats))
                .collect(),
            decode_layers: decode,
            interrupted: self.ended_by == Ending::Interrupted,
            stalled: self.stalled.take(),
            discarded: t.samples == 0,
        };
        // A recording without a sample is not one: it does not replace
        // an existing file of the name.
        let discard = t.samples == 0;
        let closed = ended.and_then(|()| {
            if discard {
                self.rec.discard()
            } else {
                self.rec.finish()
            }
        });
        if let Err(write) = closed {
            let kept = kept(&self.writing, self.partial);
            return Err(match other_failure {
                Some(first) => anyhow!("{first}; then {write:#}; {kept}"),
                None => anyhow!("{write:#}; {kept}"),
            });
        }
        if let Some(failure) = other_failure {
            summary.print();
            if discard {
                bail!(
                    "{failure}; no sample was recorded: {}",
                    summary.not_written()
                );
            }
            bail!(
                "{failure}; the recording {} is finished and readable ({} samples)",
                summary.out.display(),
                summary.samples
            );
        }
        Ok(summary)
    }

    /// The decode, zero and summary records.
    fn end_records(
        &mut self,
        decode: &[(drivers::Layer, DecodeStats)],
        failed: bool,
    ) -> Result<()> {
        self.rec.metadata(
            META_DECODE,
            decode
                .iter()
                .map(|(layer, stats)| {
                    (
                        layer.name().to_string(),
                        decode_stats_json(stats).to_string(),
                    )
                })
                .collect(),
        )?;
        self.rec
            .metadata(META_RESOLVER_ZERO, zero_metadata(self.zero.as_ref()))?;
        let ended_by = if failed {
            "error"
        } else {
            self.ended_by.name()
        };
        let t = &self.totals;
        let wall_s = self.wall_start.elapsed().as_secs_f64();
        self.rec.metadata(
            META_SUMMARY,
            BTreeMap::from([
                ("samples".into(), t.samples.to_string()),
                ("valid".into(), t.valid.to_string()),
                ("lost".into(), t.sequence.lost.to_string()),
                ("status_messages".into(), t.status.to_string()),
                ("ended_by".into(), ended_by.into()),
                ("wall_s".into(), wall_s.to_string()),
            ]),
        )
    }
}

/// What is kept of a recording that could not be finished: a `.partial`
/// with its complete samples (removed when it holds none), or, written
/// straight to a pipe or device, nothing that can be named.
fn kept(writing: &Path, partial: bool) -> String {
    if !partial {
        return format!(
            "{} is not a regular file: nothing of the recording can be kept there",
            writing.display()
        );
    }
    if !writing.exists() {
        return format!("nothing was kept ({} was never written)", writing.display());
    }
    match crate::recover::scan(writing) {
        Ok(scan) if scan.samples() > 0 => format!(
            "the partial recording is kept as {} with {} complete samples; \
             `rig recover {} --out FILE` makes it whole",
            writing.display(),
            scan.samples(),
            writing.display()
        ),
        _ => match std::fs::remove_file(writing) {
            Ok(()) => format!(
                "{} held no complete sample and was removed",
                writing.display()
            ),
            Err(_) => format!("{} holds no complete sample", writing.display()),
        },
    }
}

/// Step 6: what `rig record` says at the end, on standard error.
struct Summary {
    source: String,
    out: PathBuf,
    samples: u64,
    valid: u64,
    lost: u64,
    wall_s: f64,
    zero: Option<ResolverZero>,
    decode: Vec<(String, DecodeStats)>,
    decode_layers: Vec<(drivers::Layer, DecodeStats)>,
    interrupted: bool,
    stalled: Option<String>,
    /// No sample: the recording was thrown away, `out` left as it was.
    discarded: bool,
}

impl Summary {
    /// What became of `--out` when nothing was recorded.
    fn not_written(&self) -> String {
        if self.out.exists() {
            format!("{} is left as it was", self.out.display())
        } else {
            format!("{} was not written", self.out.display())
        }
    }

    /// `written to OUT`, or what became of it.
    fn written(&self) -> String {
        if self.discarded {
            format!("nothing written ({})", self.not_written())
        } else {
            format!("written to {}", self.out.display())
        }
    }

    fn print(&self) {
        diag!(
            "rig record: {} samples ({} valid, {} lost) from {} in {:.2} s wall, {}{}",
            self.samples,
            self.valid,
            self.lost,
            self.source,
            self.wall_s,
            self.written(),
            match self.zero {
                Some(z) => format!(
                    "; resolver zero {:.5} rad from {} rest samples",
                    z.offset_rad, z.samples
                ),
                None => "; no valid rest samples: reference unavailable".into(),
            }
        );
        for (layer, stats) in &self.decode {
            let problems: Vec<String> = stats
                .iter()
                .filter(|(_, c)| c.count > 0)
                .map(|(kind, c)| match c.first {
                    Some(o) => format!(
                        "{} {} (first at {} {})",
                        kind.name(),
                        c.count,
                        format!("{:?}", stats.unit).to_lowercase(),
                        o.offset
                    ),
                    None => format!("{} {}", kind.name(), c.count),
                })
                .collect();
            if problems.is_empty() {
                diag!("rig record: {layer}: no decode problems");
            } else {
                diag!("rig record: {layer}: {}", problems.join(", "));
            }
        }
        if self.interrupted {
            diag!("rig record: interrupted; the recording is complete up to the interruption");
        }
    }
}

/// The `rig.resolver_zero` record.
fn zero_metadata(zero: Option<&ResolverZero>) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    match zero {
        Some(z) => {
            m.insert("offset_rad".into(), z.offset_rad.to_string());
            m.insert("samples".into(), z.samples.to_string());
            m.insert("rest_start_s".into(), z.rest_start_s.to_string());
            m.insert("rest_end_s".into(), z.rest_end_s.to_string());
            m.insert("spread_rad".into(), z.spread_rad.to_string());
        }
        None => {
            m.insert("offset_rad".into(), String::new());
        }
    }
    let method = match zero {
        Some(z) if z.from_calibration => "the calibration's (rig.calibration)",
        _ => ZERO_METHOD,
    };
    m.insert("method".into(), method.into());
    m
}

/// A decoder's totals as self-describing JSON: problems by kind name.
fn decode_stats_json(stats: &DecodeStats) -> serde_json::Value {
    let problems: serde_json::Map<String, serde_json::Value> = stats
        .iter()
        .map(|(kind, c)| (kind.name().to_string(), serde_json::json!(c)))
        .collect();
    serde_json::json!({
        "unit": stats.unit,
        "consumed": stats.consumed,
        "frames": stats.frames,
        "samples": stats.samples,
        "lost_samples": stats.lost_samples(),
        "problems": problems,
    })
}

/// `--candump-out`: raw frames as `candump -L` lines, written under a
/// temporary name and renamed when the recording ends.
struct FrameLog {
    out: Option<OutFile>,
    iface: String,
    buf: Vec<drivers::TappedFrame>,
    /// The error of the first failed write: the log is then given up (its
    /// temporary removed) and every later call gives the same error.
    failed: Option<String>,
}

impl FrameLog {
    /// The log at `path`, its lines naming the source's interface (`can0`
    /// for sources without one).
    fn create(path: &Path, info: &SourceInfo) -> Result<Self> {
        let out = OutFile::temp(path)?;
        let iface = match info.backend.as_str() {
            "can" => info.port.clone().unwrap_or_else(|| "can0".into()),
            _ => "can0".to_string(),
        };
        Ok(Self {
            out: Some(out),
            iface,
            buf: Vec::new(),
            failed: None,
        })
    }

    fn write(&mut self) -> Result<()> {
        if let Some(f) = &self.failed {
            bail!("{f}");
        }
        let Some(out) = self.out.as_mut() else {
            return Ok(());
        };
        let mut line = String::new();
        for t in self.buf.drain(..) {
            let rec = acc8r_proto::candump::CandumpRecord {
                timestamp_ns: t.host_time_ns.unwrap_or(0),
                interface: self.iface.clone(),
                frame: t.frame,
                direction: None,
            };
            line.clear();
            acc8r_proto::candump::write_record(&rec, &mut line);
            if let Err(e) = out.write_all(line.as_bytes()) {
                let text = format!(
                    "{}; the candump log is given up",
                    out.error_text(&io_cause(&e))
                );
                self.failed = Some(text.clone());
                self.out = None;
                bail!("{text}");
            }
        }
        Ok(())
    }

    /// Writes what is left and renames the log into place.
    fn close(mut self) -> Result<()> {
        self.write()?;
        match self.out.take() {
            Some(out) => out
                .commit()
                .map_err(|e| anyhow!("{e:#}; the candump log is given up")),
            None => Ok(()),
        }
    }
}

/// The `/knee` message of `est` as a value: the reference the hand-written
/// JSON of `Recorder::write_knee_estimate` is held to.
#[cfg(test)]
pub(crate) fn knee_msg(est: &KneeEstimate) -> crate::recording::KneeMsg {
    crate::recording::KneeMsg {
        psi: est.valid_psi_rad(),
        valid: est.is_valid(),
        theta1: est.is_valid().then_some(est.theta1_rad),
        reason: est.invalid.map(|r| r.to_string()),
    }
}

/// The reference of `raw` with the zero offset; null without one.
pub(crate) fn reference_msg(raw: &RawSample, zero: Option<ResolverZero>) -> ReferenceMsg {
    let psi = zero.and_then(|z| pipeline::reference_rad(raw, z.offset_rad));
    ReferenceMsg {
        psi,
        valid: psi.is_some(),
    }
}
