//! The progress display of `rig run` on a terminal (indicatif, on standard
//! error): phase, elapsed and left (board time), samples, the live knee
//! error against the resolver (rms over the last second), lost samples and
//! decode problems. None when standard error is not a terminal, nor with
//! `--json` (the events go to standard output instead).

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// What the display shows.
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

/// The display, or nothing.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
    total_s: f64,
    last: Instant,
}

/// Redraw at most this often.
const EVERY: Duration = Duration::from_millis(100);

impl Progress {
    /// A display for a run of `total_s` planned seconds; `enabled` false
    /// (`--json`) or a standard error that is no terminal gives none.
    pub fn new(total_s: f64, enabled: bool) -> Self {
        let bar = (enabled && std::io::stderr().is_terminal()).then(|| {
            let bar = ProgressBar::with_draw_target(
                Some((total_s * 1000.0).round().max(1.0) as u64),
                ProgressDrawTarget::stderr(),
            );
            if let Ok(style) = ProgressStyle::with_template("{prefix:.bold} [{bar:30}] {msg}") {
                bar.set_style(style.progress_chars("=> "));
            }
            bar
        });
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
        let knee = match s.knee_rms_rad {
            Some(r) => format!("knee err {:.2}° rms", r.to_degrees()),
            None => "knee err —".into(),
        };
        bar.set_message(format!(
            "{:.1}/{:.1} s, {:.0} s left · {} samples · {knee} · lost {} · problems {}",
            s.run_s,
            self.total_s,
            (self.total_s - s.run_s).max(0.0),
            s.samples,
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
