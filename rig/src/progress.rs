//! Progress on a terminal, or as JSON lines: `rig run`'s display
//! ([`Progress`], re-exported as `run::progress`) and the live [`Watch`] of
//! a long `rig record` or `rig validate`.
//!
//! A watch shows, on standard error and only when it is a terminal
//! (indicatif): the phase (record: the source's phase at the latest
//! sample, else `recording`; validate: the file and its stage), elapsed and
//! left (record: board time against `--duration`; validate: bytes read
//! against the file's size), samples, the live knee error against the
//! resolver (rms over the last second of board time), lost samples and
//! decode problems. When standard error is no terminal nothing is drawn and
//! standard error is what it was without the watch, byte for byte.
//!
//! `--progress-json` ([`json_on_stdout`]) prints the same as JSON lines on
//! standard output instead, in the form of `rig run --json`'s events:
//! `{"n", "time", "run_s", "event", …}` (`started`, `phase` or `stage`,
//! `progress` about once a second and once at the end, `ended`); whatever
//! else the command prints goes to standard error then (`output::print`),
//! so standard output holds JSON lines only.
//!
//! The hook in the sample loop ([`Watch::sample`]) is a flag test when
//! nothing is shown; when something is, a few additions and a counter:
//! the clock is read only when the counter runs out (its length adapts
//! so that happens every 20–80 ms), and redraws are throttled to 10 Hz
//! (JSON: 1 Hz). Nothing in it allocates.

use std::fs::File;
use std::io::{IsTerminal, Seek};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime};

use acc8r_proto::RawSample;
use anyhow::Result;
use estimator::{KneeEstimate, Phase};
use std::sync::{Arc, Mutex};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use serde_json::{json, Map, Value};

use crate::output;
use crate::pipeline::{self, ResolverZero, SequenceCheck};

/// What `rig run`'s display shows.
#[derive(Debug, Clone, Default)]
pub struct Shown {
    /// `3/8 forced-1hz`.
    pub phase: String,
    /// Board time of the run, s.
    pub run_s: f64,
    /// Samples so far.
    pub samples: u64,
    /// Live knee error, rad rms (once the resolver zero is known).
    pub knee_rms_rad: Option<f64>,
    /// Samples lost so far.
    pub lost: u64,
    /// Decode problems so far.
    pub problems: u64,
}

/// `rig run`'s display, or nothing.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
    total_s: f64,
    last: Instant,
}

/// Redraw at most this often.
const EVERY: Duration = Duration::from_millis(100);

/// The bar of a display on standard error: `{prefix} [====>   ] {msg}`.
fn bar_on_stderr(len: Option<u64>) -> ProgressBar {
    styled_bar(len, "{prefix:.bold} [{bar:30}] {msg}")
}

/// A bar on standard error in `template`.
fn styled_bar(len: Option<u64>, template: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(len, ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// A watch's display: two lines that fit 80 columns, the label, the bar
/// and `times` (elapsed and left) over the counts (the message, cut to the
/// terminal's width).
fn watch_bar(len: Option<u64>, times: &Arc<Mutex<String>>) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(len, ProgressDrawTarget::stderr());
    let times = Arc::clone(times);
    let key = move |_: &ProgressState, w: &mut dyn std::fmt::Write| {
        if let Ok(t) = times.lock() {
            let _ = w.write_str(&t);
        }
    };
    if let Ok(style) =
        ProgressStyle::with_template("{prefix:.bold} [{bar:20}] {times}\n  {wide_msg}")
    {
        bar.set_style(style.progress_chars("=> ").with_key("times", key));
    }
    bar
}

/// `knee err 0.42° rms`, or a dash before the resolver zero is known.
fn knee_text(rms_rad: Option<f64>) -> String {
    match rms_rad {
        Some(r) => format!("knee err {:.2}° rms", r.to_degrees()),
        None => "knee err —".into(),
    }
}

impl Progress {
    /// A display for a run of `total_s` planned seconds; `enabled` false
    /// (`--json`) or a standard error that is no terminal gives none.
    pub fn new(total_s: f64, enabled: bool) -> Self {
        let bar = (enabled && std::io::stderr().is_terminal())
            .then(|| bar_on_stderr(Some((total_s * 1000.0).round().max(1.0) as u64)));
        Self {
            bar,
            total_s,
            last: Instant::now() - EVERY,
        }
    }

    /// Whether anything is drawn.
    pub fn shown(&self) -> bool {
        self.bar.is_some()
    }

    /// Updates the display (at most every 100 ms).
    pub fn update(&mut self, s: &Shown) {
        let Some(bar) = &self.bar else { return };
        if self.last.elapsed() < EVERY {
            return;
        }
        self.last = Instant::now();
        bar.set_prefix(s.phase.clone());
        bar.set_position((s.run_s * 1000.0).round().max(0.0) as u64);
        bar.set_message(format!(
            "{:.1}/{:.1} s, {:.0} s left · {} samples · {} · lost {} · problems {}",
            s.run_s,
            self.total_s,
            (self.total_s - s.run_s).max(0.0),
            s.samples,
            knee_text(s.knee_rms_rad),
            s.lost,
            s.problems
        ));
    }

    /// Runs `f` (a diagnostic) with the bar out of the way.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.bar {
            Some(bar) => bar.suspend(f),
            None => f(),
        }
    }

    /// Removes the display.
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

/// Rms of the knee error over a sliding window of samples.
#[derive(Debug, Clone)]
pub struct LiveError {
    window: std::collections::VecDeque<f64>,
    sum_sq: f64,
    len: usize,
}

impl LiveError {
    /// A window of `len` samples (a second of data).
    pub fn new(len: usize) -> Self {
        Self {
            window: std::collections::VecDeque::with_capacity(len.max(1)),
            sum_sq: 0.0,
            len: len.max(1),
        }
    }

    /// Adds one sample's error, rad.
    pub fn push(&mut self, error_rad: f64) {
        self.window.push_back(error_rad);
        self.sum_sq += error_rad * error_rad;
        if self.window.len() > self.len {
            if let Some(old) = self.window.pop_front() {
                self.sum_sq -= old * old;
            }
        }
    }

    /// The rms over the window, rad.
    pub fn rms(&self) -> Option<f64> {
        (!self.window.is_empty()).then(|| (self.sum_sq.max(0.0) / self.window.len() as f64).sqrt())
    }

    /// Forgets the window (a new stream).
    pub fn clear(&mut self) {
        self.window.clear();
        self.sum_sq = 0.0;
    }
}

/// `--progress-json` was given: progress goes to standard output as JSON lines.
static JSON: AtomicBool = AtomicBool::new(false);
/// `n` of the next JSON line (one sequence for the process: several
/// inputs validated in parallel share standard output).
static JSON_N: AtomicU64 = AtomicU64::new(0);

/// `--progress-json`: from now on every [`Watch`] writes JSON lines to
/// standard output, and everything else `output::print` writes goes to
/// standard error.
pub fn json_on_stdout() {
    JSON.store(true, Ordering::Relaxed);
    output::stdout_for_events();
}

/// One JSON line on standard output: `n`, `time` (UTC, ms), `run_s` (board
/// time, s; null when none), `event`, then `fields`.
pub fn emit(event: &str, run_s: Option<f64>, fields: Value) -> Result<()> {
    let mut obj = Map::new();
    obj.insert(
        "n".into(),
        Value::from(JSON_N.fetch_add(1, Ordering::Relaxed)),
    );
    obj.insert("time".into(), Value::from(utc_iso8601(SystemTime::now())));
    obj.insert("run_s".into(), run_s.map_or(Value::Null, Value::from));
    obj.insert("event".into(), Value::from(event));
    if let Value::Object(extra) = fields {
        obj.extend(extra);
    }
    output::print_event(&(Value::Object(obj).to_string() + "\n"))
}

/// A sample's knee error against its reference, rad (estimate − reference,
/// wrapped), when both are known.
#[inline]
pub fn knee_error(est: &KneeEstimate, reference_rad: Option<f64>) -> Option<f64> {
    Some(estimator::angle::wrap_sum_pi(
        est.valid_psi_rad()?,
        -reference_rad?,
    ))
}

/// [`knee_error`] of a raw sample against its resolver with the zero
/// offset, when both are known.
#[inline]
pub fn knee_error_raw(
    est: &KneeEstimate,
    raw: &RawSample,
    zero: Option<ResolverZero>,
) -> Option<f64> {
    knee_error(est, pipeline::reference_rad(raw, zero?.offset_rad))
}

/// The knee error's rms over the last second of board time, in ten blocks
/// of 0.1 s (no per-sample queue, no drift of a running sum).
#[derive(Debug, Clone, Default)]
struct Window {
    blocks: [(f64, u32); 10],
    at: usize,
    block_end_s: f64,
}

impl Window {
    const BLOCK_S: f64 = 0.1;

    #[inline]
    fn push(&mut self, t_s: f64, e: f64) {
        if t_s >= self.block_end_s {
            self.advance(t_s);
        }
        let b = &mut self.blocks[self.at];
        b.0 += e * e;
        b.1 += 1;
    }

    #[cold]
    fn advance(&mut self, t_s: f64) {
        let next_end = ((t_s / Self::BLOCK_S).floor() + 1.0) * Self::BLOCK_S;
        let steps = ((next_end - self.block_end_s) / Self::BLOCK_S).round();
        if steps < self.blocks.len() as f64 {
            for _ in 0..steps as usize {
                self.at = (self.at + 1) % self.blocks.len();
                self.blocks[self.at] = (0.0, 0);
            }
        } else {
            // A gap longer than the window (or a time that is not a number).
            self.blocks = Default::default();
        }
        self.block_end_s = next_end;
    }

    fn rms(&self) -> Option<f64> {
        let (s, n) = self
            .blocks
            .iter()
            .fold((0.0, 0u64), |(s, n), b| (s + b.0, n + u64::from(b.1)));
        (n > 0).then(|| (s / n as f64).sqrt())
    }
}

/// What is watched.
#[derive(Debug)]
enum Job {
    /// `rig record`: board time against `--duration`, the source's phases.
    Record {
        duration_s: f64,
        phases: Vec<Phase>,
        phase: Option<usize>,
    },
    /// `rig validate`: one input, bytes read (the file's offset, through a
    /// duplicate of its descriptor) against its size.
    Validate {
        input: String,
        size: Option<u64>,
        file: Option<File>,
        stage: &'static str,
    },
}

/// Where a watch draws.
#[derive(Debug)]
enum Out {
    Off,
    /// A bar and its `times` text; `routes` when diagnostics go around it
    /// ([`output::diag_around`]).
    Bar {
        bar: ProgressBar,
        times: Arc<Mutex<String>>,
        routes: bool,
    },
    Json,
}

/// Several watches drawn together on a terminal (`rig validate A B …`);
/// diagnostics go around the whole display while it lives.
#[derive(Debug, Default)]
pub struct Shared(Option<MultiProgress>);

impl Shared {
    /// One display for watches made with [`Watch::validate_in`]; nothing
    /// when standard error is no terminal or with `--progress-json`.
    pub fn new() -> Self {
        let multi = (!JSON.load(Ordering::Relaxed) && std::io::stderr().is_terminal())
            .then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr()));
        if let Some(m) = &multi {
            let around = m.clone();
            output::diag_around(Some(Box::new(move |f: &mut dyn FnMut()| around.suspend(f))));
        }
        Self(multi)
    }
}

impl Drop for Shared {
    fn drop(&mut self) {
        if let Some(m) = self.0.take() {
            output::diag_around(None);
            let _ = m.clear();
        }
    }
}

/// The live progress of a `rig record` or `rig validate` ([module docs](self)).
#[derive(Debug)]
pub struct Watch {
    on: bool,
    /// Samples until the clock is read next, and the length of that count.
    left: u32,
    every: u32,
    samples: u64,
    run_s: Option<f64>,
    /// Board time at which the phase changes next (record), s.
    phase_until_s: f64,
    last_seq: Option<u64>,
    sequence: SequenceCheck,
    problems: u64,
    window: Window,
    job: Job,
    out: Out,
    started: Instant,
    looked: Instant,
    drawn: Option<Instant>,
}

/// JSON progress lines at most this often.
const JSON_EVERY: Duration = Duration::from_secs(1);

impl Watch {
    /// Nothing watched: every hook returns at once.
    pub fn off() -> Self {
        Self::with(
            Job::Record {
                duration_s: 0.0,
                phases: Vec::new(),
                phase: None,
            },
            Out::Off,
        )
    }

    fn with(job: Job, out: Out) -> Self {
        let now = Instant::now();
        Self {
            on: !matches!(out, Out::Off),
            left: 1,
            every: 1,
            samples: 0,
            run_s: None,
            phase_until_s: f64::NEG_INFINITY,
            last_seq: None,
            sequence: SequenceCheck::default(),
            problems: 0,
            window: Window::default(),
            job,
            out,
            started: now,
            looked: now,
            drawn: None,
        }
    }

    /// Where a new watch draws: JSON lines, a bar (on `shared`'s display
    /// when there is one) or nothing.
    fn out(len: Option<u64>, shared: Option<&Shared>) -> Out {
        if JSON.load(Ordering::Relaxed) {
            return Out::Json;
        }
        let times = Arc::new(Mutex::new(String::new()));
        match shared.and_then(|s| s.0.as_ref()) {
            Some(multi) => Out::Bar {
                bar: multi.add(watch_bar(len, &times)),
                times,
                routes: false,
            },
            None if shared.is_none() && std::io::stderr().is_terminal() => {
                let bar = watch_bar(len, &times);
                let around = bar.clone();
                output::diag_around(Some(Box::new(move |f: &mut dyn FnMut()| around.suspend(f))));
                Out::Bar {
                    bar,
                    times,
                    routes: true,
                }
            }
            None => Out::Off,
        }
    }

    /// `rig record` of `source` for `duration_s` s of board time, with the
    /// source's `phases` (simulated sources name them).
    pub fn record(source: &str, duration_s: f64, phases: &[Phase]) -> Self {
        let len = Some((duration_s * 1000.0).round().max(1.0) as u64);
        let mut w = Self::with(
            Job::Record {
                duration_s,
                phases: phases.to_vec(),
                phase: None,
            },
            Self::out(len, None),
        );
        w.started_event(json!({"command": "record", "source": source, "duration_s": duration_s}));
        w
    }

    /// `rig validate` of `input` (its file given by [`Watch::attach`]).
    pub fn validate(input: &str) -> Self {
        Self::validate_on(input, None)
    }

    /// [`Watch::validate`] on a display shared with other inputs.
    pub fn validate_in(input: &str, shared: &Shared) -> Self {
        Self::validate_on(input, Some(shared))
    }

    fn validate_on(input: &str, shared: Option<&Shared>) -> Self {
        let mut w = Self::with(
            Job::Validate {
                input: input.to_string(),
                size: None,
                file: None,
                stage: "reading",
            },
            Self::out(None, shared),
        );
        w.started_event(json!({"command": "validate", "input": input}));
        w
    }

    /// The input opened: `file` is a duplicate of its descriptor, so its
    /// offset is the bytes read; its size says what is left (a pipe has
    /// none).
    pub fn attach(&mut self, file: Option<File>) {
        if !self.on {
            return;
        }
        let size = file
            .as_ref()
            .and_then(|f| f.metadata().ok())
            .filter(|m| m.is_file())
            .map(|m| m.len());
        if let Job::Validate {
            size: s, file: f, ..
        } = &mut self.job
        {
            *s = size;
            *f = file.filter(|_| size.is_some());
        }
        if let (Out::Bar { bar, .. }, Some(len)) = (&self.out, size) {
            bar.set_length(len.max(1));
        }
    }

    fn started_event(&mut self, fields: Value) {
        if matches!(self.out, Out::Json) {
            self.json("started", fields);
        }
        if self.on {
            self.phase_at(0.0);
        }
        self.draw(Instant::now());
    }

    /// Writes a JSON line; a standard output that cannot take it turns the
    /// watch off (the command's own output says what failed).
    fn json(&mut self, event: &str, fields: Value) {
        if emit(event, self.run_s, fields).is_err() {
            self.on = false;
        }
    }

    /// One sample at board time `t_s` (from the first sample), numbered
    /// `seq` (recordings), with its knee error against the resolver, rad
    /// (asked for only when something is shown).
    #[inline]
    pub fn sample(&mut self, t_s: f64, seq: Option<u64>, error_rad: impl FnOnce() -> Option<f64>) {
        if !self.on {
            return;
        }
        self.samples += 1;
        self.run_s = Some(t_s);
        if t_s >= self.phase_until_s {
            self.phase_at(t_s);
        }
        if let Some(seq) = seq {
            if let Some(prev) = self.last_seq {
                self.sequence.next(prev, seq);
            }
            self.last_seq = Some(seq);
        }
        if let Some(e) = error_rad() {
            self.window.push(t_s, e);
        }
        self.left -= 1;
        if self.left == 0 {
            self.look();
        }
    }

    /// A decode problem.
    #[inline]
    pub fn problem(&mut self) {
        self.problems += 1;
    }

    /// The decode problems so far, counted elsewhere.
    #[inline]
    pub fn problems_seen(&mut self, n: u64) {
        self.problems = n;
    }

    /// Time passed without a sample (a silent source): redraws if due.
    pub fn idle(&mut self) {
        if self.on {
            self.due(Instant::now());
        }
    }

    /// `rig validate`: the input is read; `stage` (e.g. `analysing`) starts.
    pub fn stage(&mut self, stage: &'static str) {
        if !self.on {
            return;
        }
        if let Job::Validate {
            stage: s, input, ..
        } = &mut self.job
        {
            *s = stage;
            let input = input.clone();
            if matches!(self.out, Out::Json) {
                self.json("stage", json!({"input": input, "stage": stage}));
            }
        }
        if let Out::Bar { bar, .. } = &self.out {
            bar.enable_steady_tick(EVERY);
        }
        self.draw(Instant::now());
    }

    /// The counter ran out: reads the clock, adapts the count so the next
    /// look comes in 20–80 ms, and redraws if due.
    #[cold]
    #[inline(never)]
    fn look(&mut self) {
        let now = Instant::now();
        let dt = now.duration_since(self.looked);
        self.looked = now;
        if dt < Duration::from_millis(20) {
            self.every = (self.every * 2).min(1 << 16);
        } else if dt > Duration::from_millis(80) {
            self.every = (self.every / 2).max(1);
        }
        self.left = self.every;
        self.due(now);
    }

    fn due(&mut self, now: Instant) {
        let every = if matches!(self.out, Out::Json) {
            JSON_EVERY
        } else {
            EVERY
        };
        if self.drawn.is_none_or(|d| now.duration_since(d) >= every) {
            self.draw(now);
        }
    }

    /// The phase at board time `t_s` (record), when the last one ended: a
    /// JSON `phase` line when it changed, and when the next change comes.
    #[cold]
    #[inline(never)]
    fn phase_at(&mut self, t_s: f64) {
        let Job::Record { phases, phase, .. } = &mut self.job else {
            self.phase_until_s = f64::INFINITY;
            return;
        };
        let now = phases.iter().position(|p| p.contains(t_s));
        self.phase_until_s = match now {
            Some(i) => phases[i].end_s.unwrap_or(f64::INFINITY),
            None => phases
                .iter()
                .map(|p| p.start_s)
                .filter(|&s| s > t_s)
                .fold(f64::INFINITY, f64::min),
        };
        if let Some(i) = now.filter(|_| now != *phase) {
            *phase = now;
            if matches!(self.out, Out::Json) {
                let name = phases[i].name.clone();
                self.json("phase", json!({"phase": name}));
            }
        }
    }

    /// The phase: its name and `(index/count)`, or `recording` before
    /// the first, after the last or from a source that names none.
    fn phase(&self) -> (&str, String) {
        match &self.job {
            Job::Record {
                phases,
                phase: Some(i),
                ..
            } => (&phases[*i].name, format!(" ({}/{})", i + 1, phases.len())),
            _ => ("recording", String::new()),
        }
    }

    /// The figures of a progress line as JSON, and the bar's label and
    /// message.
    fn figures(&mut self, now: Instant) -> (Value, String, String, String) {
        let elapsed_s = now.duration_since(self.started).as_secs_f64();
        let counts = format!(
            "{} samples · {} · lost {} · problems {}",
            self.samples,
            knee_text(self.window.rms()),
            self.sequence.lost,
            self.problems
        );
        let mut v = json!({
            "elapsed_s": elapsed_s,
            "samples": self.samples,
            "knee_rms_rad": self.window.rms(),
            "lost": self.sequence.lost,
            "problems": self.problems,
        });
        let run_s = self.run_s.unwrap_or(0.0);
        let (name, of) = self.phase();
        let (name, of) = (name.to_string(), of);
        let (extra, label, msg) = match &mut self.job {
            Job::Record { duration_s, .. } => {
                let left_s = (*duration_s - run_s).max(0.0);
                (
                    json!({"phase": name, "duration_s": *duration_s, "left_s": left_s}),
                    format!("{name}{of}"),
                    format!("{run_s:.1}/{duration_s:.1} s, {left_s:.0} s left"),
                )
            }
            Job::Validate {
                input,
                size,
                file,
                stage,
            } => {
                let read = file.as_mut().and_then(|f| f.stream_position().ok());
                let left_s = match (read, *size) {
                    (Some(r), Some(s)) if r > 0 && *stage == "reading" => {
                        Some(elapsed_s * s.saturating_sub(r) as f64 / r as f64)
                    }
                    _ => None,
                };
                let mb = |b: u64| b as f64 / 1e6;
                let msg = match (read, *size, *stage) {
                    (Some(r), Some(s), "reading") => format!(
                        "{:.1}/{:.1} MB, {elapsed_s:.0} s, {:.0} s left",
                        mb(r),
                        mb(s),
                        left_s.unwrap_or(0.0)
                    ),
                    _ => format!("{elapsed_s:.0} s"),
                };
                (
                    json!({"input": input, "stage": stage, "bytes_read": read,
                           "bytes_total": size, "left_s": left_s}),
                    format!("{input}: {stage}"),
                    msg,
                )
            }
        };
        if let (Value::Object(a), Value::Object(b)) = (&mut v, extra) {
            a.extend(b);
        }
        (v, label, msg, counts)
    }

    /// Redraws the bar, or writes a JSON `progress` line.
    fn draw(&mut self, now: Instant) {
        if !self.on {
            return;
        }
        self.drawn = Some(now);
        let (v, label, msg, counts) = self.figures(now);
        match &self.out {
            Out::Off => {}
            Out::Json => self.json("progress", v),
            Out::Bar { bar, times, .. } => {
                if let Ok(mut t) = times.lock() {
                    *t = msg;
                }
                let position = match &self.job {
                    Job::Record { .. } => Some((self.run_s.unwrap_or(0.0) * 1000.0).round() as u64),
                    Job::Validate { .. } => v["bytes_read"].as_u64(),
                };
                bar.set_prefix(label);
                bar.set_message(counts);
                if let Some(p) = position {
                    bar.set_position(p);
                }
            }
        }
    }

    /// The end: a last progress line and `ended` with `fields` (JSON), or
    /// the display removed. Also on drop.
    pub fn finish(&mut self, fields: Value) {
        if !self.on {
            return;
        }
        self.draw(Instant::now());
        if matches!(self.out, Out::Json) {
            let mut v = json!({"samples": self.samples, "lost": self.sequence.lost,
                               "problems": self.problems, "knee_rms_rad": self.window.rms()});
            if let (Value::Object(a), Value::Object(b)) = (&mut v, fields) {
                a.extend(b);
            }
            self.json("ended", v);
        }
        self.clear();
    }

    fn clear(&mut self) {
        self.on = false;
        if let Out::Bar { bar, routes, .. } = std::mem::replace(&mut self.out, Out::Off) {
            bar.finish_and_clear();
            if routes {
                output::diag_around(None);
            }
        }
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        self.clear();
    }
}

/// `t` as UTC ISO 8601 with milliseconds, e.g. `2026-12-16T05:53:00.123Z`.
pub fn utc_iso8601(t: SystemTime) -> String {
    let d = t.duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, day) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{day:02}T{:02}:{:02}:{:02}.{:03}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60,
        d.subsec_millis()
    )
}

/// Year, month, day of `days` since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_is_the_rms_of_the_last_second() {
        let mut w = Window::default();
        assert_eq!(w.rms(), None);
        // 2 s at 100 Hz: 0.3 rad error in the first second, 0.1 in the second.
        for i in 0..200 {
            let t = f64::from(i) * 0.01;
            w.push(t, if t < 1.0 { 0.3 } else { 0.1 });
        }
        let r = w.rms().unwrap();
        assert!((r - 0.1).abs() < 1e-12, "{r}");
        // A gap longer than the window forgets it.
        w.push(10.0, 0.2);
        assert!((w.rms().unwrap() - 0.2).abs() < 1e-12);
    }

    #[test]
    fn off_watch_counts_nothing_and_never_asks_for_the_error() {
        let mut w = Watch::off();
        for i in 0..1000u64 {
            w.sample(i as f64 * 1e-3, Some(i * 2), || panic!("asked"));
        }
        assert_eq!(w.samples, 0);
        assert_eq!(w.sequence.lost, 0);
    }
}
