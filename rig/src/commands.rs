//! The subcommands. Each returns an [`Outcome`]; only `main` maps it to an exit code.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use acc8r_proto::RawSample;
use anyhow::{anyhow, bail, Context, Result};
use drivers::SourceEvent;
use estimator::Phase;
use estimator::{EstimatorConfig, KneeEstimate, KneeEstimator, StreamingEstimator};

use crate::cli::{EstimateArgs, LimitArgs, RecordArgs, ValidateArgs};
use crate::config::RigConfig;
use crate::csvio::{self, EstimateRow};
use crate::pipeline::{self, ResolverZero};
use crate::recording::{
    self, KneeMsg, Recorder, Recording, ReferenceMsg, SampleMsg, TruthMsg, META_DECODE,
    META_RESOLVER_ZERO, META_RUN, META_SUMMARY, TOPIC_KNEE, TOPIC_REFERENCE, TOPIC_SAMPLE,
    TOPIC_STATUS, TOPIC_TRUTH,
};
use crate::report::{self, Verdict};
use crate::validate::{validate, ValidationOptions};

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

/// `rig record`.
pub fn record(args: &RecordArgs) -> Result<Outcome> {
    if !(args.duration.is_finite() && args.duration > 0.0) {
        bail!(
            "--duration {}: must be a positive number of seconds",
            args.duration
        );
    }
    let mut rig = RigConfig::load_or_nominal(args.rig.as_deref())?;
    let opened = crate::sources::open(args, &rig)?;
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
    let link = crate::sources::link_of(&info);
    // The rate is known now (simulated, replays) or from the first STATUS.
    let mut budget_rate: Option<f64> = None;
    let mut check_budget = |fs: f64| {
        if let (Some(link), true) = (link, budget_rate != Some(fs)) {
            budget_rate = Some(fs);
            if let Some(w) = crate::link::check(link, fs) {
                eprintln!("rig record: warning: {w}");
            }
        }
    };
    if let Some(fs) = info.sample_rate_hz {
        check_budget(fs);
    }
    let mut tap = match &args.candump_out {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            let iface = match info.backend.as_str() {
                "can" => info.port.clone().unwrap_or_else(|| "can0".into()),
                _ => "can0".to_string(),
            };
            Some(FrameLog {
                out: std::io::BufWriter::new(file),
                iface,
                buf: Vec::new(),
                path: path.clone(),
            })
        }
        None => None,
    };

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second handler cannot be installed (tests call this twice in one process): ignore.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }

    let mut rec = Recorder::create(&args.out)?;
    let mut meta = BTreeMap::new();
    meta.insert(
        "software".into(),
        format!("rig {}", env!("CARGO_PKG_VERSION")),
    );
    meta.insert(
        "command".into(),
        std::env::args().collect::<Vec<_>>().join(" "),
    );
    meta.insert("source".into(), args.source.clone());
    meta.insert("source_info".into(), serde_json::to_string(&info)?);
    meta.insert("rig_toml".into(), rig.text.clone());
    meta.insert("rig_origin".into(), rig.origin.clone());
    if let Some(b) = &opened.board_toml {
        meta.insert("board_toml".into(), b.clone());
    }
    meta.insert("seed".into(), args.seed.to_string());
    meta.insert("duration_s".into(), args.duration.to_string());
    meta.insert("phases".into(), serde_json::to_string(&info.phases)?);
    meta.insert(
        "estimator_config".into(),
        serde_json::to_string(&rig.estimator)?,
    );
    meta.insert(
        "calibration".into(),
        "nominal ICD scale: counts / 4096 * 9.80665 m/s^2; resolver zero from the rest phase"
            .into(),
    );
    rec.metadata(META_RUN, meta)?;

    let mut streaming = StreamingEstimator::new(KneeEstimator::new(rig.geometry, rig.estimator));
    // Samples are buffered until the rest phase is over (its end, or the
    // longest rest that detection would accept), then the zero is found.
    let rest_end_s = pipeline::rest_interval(&info.phases).1;
    let mut pending: Vec<(u64, f64, RawSample, KneeEstimate)> = Vec::new();
    let mut zero: Option<ResolverZero> = None;
    let mut first_board_us: Option<u64> = None;
    let mut last_seq: Option<u64> = None;
    let (mut n_samples, mut n_valid, mut lost) = (0u64, 0u64, 0u64);
    let mut status_seen = 0u64;
    let mut last_log_ns = 0u64;
    let wall_start = Instant::now();
    let mut last_progress = Instant::now();
    let timeout = Duration::from_millis(500);
    let mut ended_by = "duration";

    let result: Result<()> = (|| {
        loop {
            if stop.load(Ordering::SeqCst) {
                ended_by = "interrupted";
                break;
            }
            let event = match source.next_event(timeout) {
                Ok(Some(e)) => e,
                Ok(None) => {
                    if last_progress.elapsed() > Duration::from_secs(5) {
                        eprintln!(
                            "rig record: no data from {} for {:.0} s",
                            args.source,
                            last_progress.elapsed().as_secs_f64()
                        );
                        last_progress = Instant::now();
                    }
                    continue;
                }
                Err(e) => return Err(anyhow!("source {} failed: {e}", args.source)),
            };
            if let (Some(log), Some(can)) = (tap.as_mut(), source.can_tap()) {
                can.drain_frames(&mut log.buf);
                log.write()?;
            }
            let ev = match event {
                SourceEvent::Sample(ev) => ev,
                SourceEvent::Status { status, .. } => {
                    status_seen += 1;
                    check_budget(f64::from(status.fs_hz));
                    // Stamp it at the latest sample's time (board STATUS carries none of its own).
                    rec.write(TOPIC_STATUS, last_log_ns, &status)?;
                    continue;
                }
                SourceEvent::EndOfStream => {
                    ended_by = "end of stream";
                    break;
                }
                // Counted in decode_stats (problems) or not recorded yet.
                _ => continue,
            };
            last_progress = Instant::now();
            let raw = ev.raw;
            let t0 = *first_board_us.get_or_insert(raw.board_time_us);
            let t_s = raw.board_time_us.saturating_sub(t0) as f64 * 1e-6;
            if t_s >= args.duration {
                break;
            }
            if let Some(prev) = last_seq {
                lost += raw.seq.saturating_sub(prev + 1);
            }
            last_seq = Some(raw.seq);
            let log_ns = ev
                .host_time_ns
                .unwrap_or(raw.board_time_us.saturating_mul(1000));
            last_log_ns = log_ns;
            rec.write(TOPIC_SAMPLE, log_ns, &SampleMsg::from_event(&ev))?;
            let out = streaming.update(&raw.to_accel_nominal());
            let est = out.estimate;
            n_samples += 1;
            n_valid += u64::from(est.is_valid());
            rec.write(TOPIC_KNEE, log_ns, &knee_msg(&est))?;
            if let Some(truth) = &ev.truth {
                rec.write(TOPIC_TRUTH, log_ns, &TruthMsg::from(truth))?;
            }
            match zero {
                Some(z) => {
                    rec.write(TOPIC_REFERENCE, log_ns, &reference_msg(&raw, z.offset_rad))?
                }
                None => {
                    pending.push((log_ns, t_s, raw, est));
                    if t_s >= rest_end_s {
                        zero = flush_pending(&mut rec, &mut pending, &info.phases)?;
                    }
                }
            }
        }
        if zero.is_none() {
            zero = flush_pending(&mut rec, &mut pending, &info.phases)?;
        }
        Ok(())
    })();
    // Whatever happened, finish the file so it stays readable.
    let _ = source.stop();
    if let Some(log) = tap.as_mut() {
        if let Some(can) = source.can_tap() {
            can.drain_frames(&mut log.buf);
        }
        log.write()?;
        std::io::Write::flush(&mut log.out)
            .with_context(|| format!("cannot write {}", log.path.display()))?;
    }
    let decode = source.decode_stats();
    let mut dmeta = BTreeMap::new();
    for (layer, stats) in &decode {
        dmeta.insert(
            layer.name().to_string(),
            decode_stats_json(stats).to_string(),
        );
    }
    rec.metadata(META_DECODE, dmeta)?;
    let mut zmeta = BTreeMap::new();
    match zero {
        Some(z) => {
            zmeta.insert("offset_rad".into(), z.offset_rad.to_string());
            zmeta.insert("samples".into(), z.samples.to_string());
            zmeta.insert("rest_start_s".into(), z.rest_start_s.to_string());
            zmeta.insert("rest_end_s".into(), z.rest_end_s.to_string());
            zmeta.insert("spread_rad".into(), z.spread_rad.to_string());
        }
        None => {
            zmeta.insert("offset_rad".into(), String::new());
        }
    }
    zmeta.insert(
        "method".into(),
        "circular mean of estimate - resolver over the valid rest samples".into(),
    );
    rec.metadata(META_RESOLVER_ZERO, zmeta)?;
    let mut summary = BTreeMap::new();
    summary.insert("samples".into(), n_samples.to_string());
    summary.insert("valid".into(), n_valid.to_string());
    summary.insert("lost".into(), lost.to_string());
    summary.insert("status_messages".into(), status_seen.to_string());
    summary.insert(
        "ended_by".into(),
        if result.is_err() { "error" } else { ended_by }.into(),
    );
    summary.insert(
        "wall_s".into(),
        wall_start.elapsed().as_secs_f64().to_string(),
    );
    rec.metadata(META_SUMMARY, summary)?;
    rec.finish()?;
    result?;

    eprintln!(
        "rig record: {} samples ({} valid, {} lost) from {} in {:.2} s wall, written to {}{}",
        n_samples,
        n_valid,
        lost,
        args.source,
        wall_start.elapsed().as_secs_f64(),
        args.out.display(),
        match zero {
            Some(z) => format!(
                "; resolver zero {:.5} rad from {} rest samples",
                z.offset_rad, z.samples
            ),
            None => "; no valid rest samples: reference unavailable".into(),
        }
    );
    for (layer, stats) in &decode {
        let problems: Vec<String> = stats
            .iter()
            .filter(|(_, c)| c.count > 0)
            .map(|(kind, c)| match c.first {
                Some(o) => format!(
                    "{} {} (first at {:?} {})",
                    kind.name(),
                    c.count,
                    stats.unit,
                    o.offset
                ),
                None => format!("{} {}", kind.name(), c.count),
            })
            .collect();
        if problems.is_empty() {
            eprintln!("rig record: {layer}: no decode problems");
        } else {
            eprintln!("rig record: {layer}: {}", problems.join(", "));
        }
    }
    if ended_by == "interrupted" {
        eprintln!("rig record: interrupted; the recording is complete up to the interruption");
    }
    if args.validate {
        return validate_file(
            &args.out,
            None,
            args.json.as_deref(),
            5.0,
            false,
            &args.limits,
        );
    }
    Ok(Outcome::Ok)
}

/// A decoder's totals as self-describing JSON: problems by kind name.
fn decode_stats_json(stats: &acc8r_proto::DecodeStats) -> serde_json::Value {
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

/// `--candump-out`: raw frames as `candump -L` lines.
struct FrameLog {
    out: std::io::BufWriter<std::fs::File>,
    iface: String,
    buf: Vec<drivers::TappedFrame>,
    path: std::path::PathBuf,
}

impl FrameLog {
    fn write(&mut self) -> Result<()> {
        use std::io::Write as _;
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
            self.out
                .write_all(line.as_bytes())
                .with_context(|| format!("cannot write {}", self.path.display()))?;
        }
        Ok(())
    }
}

fn knee_msg(est: &KneeEstimate) -> KneeMsg {
    KneeMsg {
        psi: est.valid_psi_rad(),
        valid: est.is_valid(),
        theta1: est.is_valid().then_some(est.theta1_rad),
        reason: est.invalid.map(|r| r.to_string()),
    }
}

fn reference_msg(raw: &RawSample, offset_rad: f64) -> ReferenceMsg {
    let psi = pipeline::reference_rad(raw, offset_rad);
    ReferenceMsg {
        psi,
        valid: psi.is_some(),
    }
}

/// Find the zero offset from the buffered samples of the rest phase (named
/// by the source, else detected) and write their references.
fn flush_pending<W: std::io::Write + std::io::Seek>(
    rec: &mut Recorder<W>,
    pending: &mut Vec<(u64, f64, RawSample, KneeEstimate)>,
    phases: &[Phase],
) -> Result<Option<ResolverZero>> {
    let t: Vec<f64> = pending.iter().map(|p| p.1).collect();
    let est: Vec<KneeEstimate> = pending.iter().map(|p| p.3).collect();
    let raw: Vec<RawSample> = pending.iter().map(|p| p.2).collect();
    let rest = pipeline::rest_interval_of_run(phases, &t, &est);
    let zero = pipeline::resolver_zero(&t, &est, &raw, rest);
    for (log_ns, _, raw, _) in pending.drain(..) {
        let msg = match zero {
            Some(z) => reference_msg(&raw, z.offset_rad),
            None => ReferenceMsg {
                psi: None,
                valid: false,
            },
        };
        rec.write(TOPIC_REFERENCE, log_ns, &msg)?;
    }
    Ok(zero)
}

/// What an input file is.
enum Input {
    Csv(csvio::CsvRun),
    Mcap(Box<Recording>),
}

fn load_input(path: &Path, recover: bool) -> Result<Input> {
    let mut head = [0u8; 8];
    let is_mcap = match std::fs::File::open(path) {
        Ok(mut f) => {
            use std::io::Read;
            let n = f.read(&mut head).unwrap_or(0);
            n >= 8 && head == *mcap::MAGIC
        }
        Err(e) => return Err(anyhow!("cannot open {}: {e}", path.display())),
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if is_mcap || ext == "mcap" {
        Ok(Input::Mcap(Box::new(recording::read_recording(
            path, recover,
        )?)))
    } else {
        Ok(Input::Csv(csvio::read_csv(path)?))
    }
}

/// A run ready for validation, from either kind of input.
struct Prepared {
    t_s: Vec<f64>,
    estimates: Vec<KneeEstimate>,
    reference: Option<Vec<Option<f64>>>,
    phases: Vec<Phase>,
    zero: Option<ResolverZero>,
    sequence: Option<pipeline::SequenceCheck>,
    truncated: Option<String>,
    context: BTreeMap<String, serde_json::Value>,
}

fn prepare(path: &Path, rig_path: Option<&Path>, recover: bool) -> Result<Prepared> {
    match load_input(path, recover)? {
        Input::Csv(run) => {
            let rig = RigConfig::load_or_nominal(rig_path)?;
            let est = KneeEstimator::new(rig.geometry, rig.estimator);
            let estimates = run.samples.iter().map(|s| est.estimate(s)).collect();
            let mut context = BTreeMap::new();
            context.insert(
                "input".into(),
                serde_json::json!(path.display().to_string()),
            );
            context.insert("rig".into(), serde_json::json!(rig.origin));
            Ok(Prepared {
                t_s: run.t_s,
                estimates,
                reference: run.reference_rad.map(|r| r.into_iter().map(Some).collect()),
                phases: Vec::new(),
                zero: None,
                sequence: None,
                truncated: None,
                context,
            })
        }
        Input::Mcap(rec) => {
            let run_meta = rec.metadata.get(META_RUN).cloned().unwrap_or_default();
            let name = path.display().to_string();
            let (rig, rig_note) = match rig_path {
                Some(p) => (
                    RigConfig::load(p)?,
                    format!("{} (overrides the recording's)", p.display()),
                ),
                None => {
                    let text = run_meta.get("rig_toml").ok_or_else(|| {
                        anyhow!("{name}: the recording has no rig file stored; give --rig FILE")
                    })?;
                    let origin = format!("{name} (stored rig file)");
                    (
                        RigConfig::parse(text, &origin)?,
                        run_meta.get("rig_origin").cloned().unwrap_or(origin),
                    )
                }
            };
            let config: EstimatorConfig = match (rig_path, run_meta.get("estimator_config")) {
                (None, Some(text)) => serde_json::from_str(text)
                    .map_err(|e| anyhow!("{name}: stored estimator_config is not valid: {e}"))?,
                _ => rig.estimator,
            };
            let phases: Vec<Phase> = match run_meta.get("phases") {
                Some(text) => serde_json::from_str(text)
                    .map_err(|e| anyhow!("{name}: stored phases are not valid: {e}"))?,
                None => Vec::new(),
            };
            let raw: Vec<RawSample> = rec.samples.iter().map(|(_, m)| m.raw()).collect();
            if raw.is_empty() {
                bail!("{name}: the recording holds no samples on {TOPIC_SAMPLE}");
            }
            let run = pipeline::analyze_raw(&raw, rig.geometry, config, &phases);
            let mut context = BTreeMap::new();
            context.insert("input".into(), serde_json::json!(name));
            context.insert("rig".into(), serde_json::json!(rig_note));
            for key in ["source", "seed", "software"] {
                if let Some(v) = run_meta.get(key) {
                    context.insert(key.into(), serde_json::json!(v));
                }
            }
            Ok(Prepared {
                t_s: run.t_s,
                estimates: run.estimates,
                reference: Some(run.reference_rad),
                phases,
                zero: run.zero,
                sequence: Some(run.sequence),
                truncated: rec.truncated.clone(),
                context,
            })
        }
    }
}

/// `rig estimate`.
pub fn estimate(args: &EstimateArgs) -> Result<Outcome> {
    let p = prepare(&args.input, args.rig.as_deref(), args.recover)?;
    let rows: Vec<EstimateRow> = (0..p.t_s.len())
        .map(|i| EstimateRow {
            t_s: p.t_s[i],
            knee_rad: p.estimates[i].valid_psi_rad(),
            reference_rad: p.reference.as_ref().and_then(|r| r[i]),
        })
        .collect();
    csvio::write_estimates(&args.output, &rows, p.reference.is_some())?;
    let valid = rows.iter().filter(|r| r.knee_rad.is_some()).count();
    eprintln!(
        "rig estimate: {} samples, {} valid, written to {}",
        rows.len(),
        valid,
        args.output.display()
    );
    if let Some(t) = &p.truncated {
        eprintln!("rig estimate: warning: {t}");
        return Ok(Outcome::DataQualityFailed);
    }
    Ok(Outcome::Ok)
}

/// `rig validate`.
pub fn validate_cmd(args: &ValidateArgs) -> Result<Outcome> {
    validate_file(
        &args.input,
        args.rig.as_deref(),
        args.json.as_deref(),
        args.lowpass_hz,
        args.recover,
        &args.limits,
    )
}

fn validate_file(
    input: &Path,
    rig: Option<&Path>,
    json: Option<&Path>,
    lowpass_hz: f64,
    recover: bool,
    limits: &LimitArgs,
) -> Result<Outcome> {
    if !(lowpass_hz.is_finite() && lowpass_hz > 0.0) {
        bail!("--lowpass-hz {lowpass_hz}: must be a positive frequency");
    }
    let p = prepare(input, rig, recover)?;
    let reference = p.reference.as_ref().ok_or_else(|| {
        anyhow!(
            "{}: no `reference` column: validation needs an independent reference angle",
            input.display()
        )
    })?;
    if let Some(fs) = crate::validate::sample_rate_hz(&p.t_s) {
        if lowpass_hz >= fs / 2.0 {
            bail!(
                "--lowpass-hz {lowpass_hz}: must be below half the sample rate ({:.1} Hz)",
                fs / 2.0
            );
        }
    }
    let opts = ValidationOptions {
        lowpass_hz,
        ..ValidationOptions::default()
    };
    let v = validate(&p.t_s, &p.estimates, reference, &p.phases, &opts);
    let verdict = Verdict::judge(&v, p.sequence.as_ref(), p.truncated.as_deref(), limits);
    let rep = report::Report {
        validation: &v,
        context: &p.context,
        zero: p.zero.as_ref(),
        sequence: p.sequence.as_ref(),
        truncated: p.truncated.as_deref(),
        verdict: &verdict,
    };
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&report::json(&rep))?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    print!("{}", report::human(&rep));
    Ok(verdict.outcome())
}
