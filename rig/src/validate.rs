//! Validation of the estimated knee angle against an independent reference:
//! error statistics raw, after the zero-phase low-pass, and after compensating
//! the delay the board's anti-alias filter puts between the accelerometers and
//! the resolver; for the whole run and per phase.
//!
//! Definitions (docs/validation.md has the derivations):
//! * error `e = wrap(estimate − reference)` in (−π, π];
//! * `mean`, population `std` (divide by n), `rms = √(mean e²)`, `max_abs`,
//!   `p95_abs` = nearest-rank 95th percentile of |e|;
//! * low-pass: both signals are unwrapped, gaps (invalid samples) bridged by
//!   linear interpolation, filtered forward–backward with a Butterworth of the
//!   given cutoff; statistics use only the samples valid in both;
//! * delay `d > 0` means the estimate lags: `estimate(t) ≈ reference(t − d)`;
//!   found by minimising the variance of the low-passed difference over
//!   `|d| ≤ max_delay_s`, first on a one-sample grid costed on decimated
//!   samples, then on the grid steps near its best on every sample, then in
//!   a narrowing bracket costed at several delays per pass (the exhaustive
//!   grid + golden-section search it replaced agrees to nanoseconds), with
//!   the reference interpolated by cubic Hermite.
//!
//! Memory and speed: a run is held in a [`SampleStore`] (about 10 bytes per
//! sample of a recording); [`validate_store`] low-passes it once (the
//! zero-phase filter in blocks whose backward pass starts far enough past
//! their end to agree with `filtfilt` of the whole series to rounding; the
//! estimate's and the reference's on two threads) and keeps the two
//! low-passed series and the unwrapped reference (24 bytes a sample). On a
//! uniform grid (no sample lost, integer-µs steps) the Hermite interpolation
//! at a fixed delay is a four-tap filter with the same weights for every
//! sample, so the delay search costs each candidate delay in a few
//! operations a sample, four delays a sweep over cache-sized blocks;
//! elsewhere each point is located and interpolated as before. The
//! statistics take two passes (the 95th percentile selected within its
//! histogram bin). Work is shared between cores by kinds of figure and by
//! groups of delays, never by samples, so every sum is taken in sample
//! order and the figures are the same bits on any number of cores. An hour
//! at 2 kHz validates in about 255 MB (docs/benchmarks.md).

use std::collections::{BTreeMap, VecDeque};
use std::f64::consts::{PI, TAU};

use acc8r_proto::RawSample;
use estimator::angle::wrap_pi;
use estimator::{Butterworth, CausalFilter, KneeEstimate};
use serde::Serialize;

use estimator::Phase;

/// The zero-phase low-pass cutoff unless told otherwise, Hz (the paper's 5 Hz).
pub const DEFAULT_LOWPASS_HZ: f64 = 5.0;

/// Options of a validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationOptions {
    /// Zero-phase low-pass cutoff, Hz (the paper's 5 Hz).
    pub lowpass_hz: f64,
    /// Butterworth order of each pass.
    pub lowpass_order: usize,
    /// Delay search range, ± s.
    pub max_delay_s: f64,
}

impl Default for ValidationOptions {
    fn default() -> Self {
        Self {
            lowpass_hz: DEFAULT_LOWPASS_HZ,
            lowpass_order: 2,
            max_delay_s: 0.050,
        }
    }
}

/// Error statistics of one set of samples, rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    /// Number of samples.
    pub n: usize,
    /// Mean error.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Root mean square.
    pub rms: f64,
    /// Largest |error|.
    pub max_abs: f64,
    /// Nearest-rank 95th percentile of |error|.
    pub p95_abs: f64,
}

impl Stats {
    /// Statistics of `errors`; `None` when empty.
    pub fn of(errors: &[f64]) -> Option<Stats> {
        let n = errors.len();
        if n == 0 {
            return None;
        }
        let nf = n as f64;
        let mean = errors.iter().sum::<f64>() / nf;
        let var = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / nf;
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / nf).sqrt();
        let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let rank = ((0.95 * nf).ceil() as usize).clamp(1, n) - 1;
        Some(Stats {
            n,
            mean,
            std: var.sqrt(),
            rms,
            max_abs: abs[n - 1],
            p95_abs: abs[rank],
        })
    }
}

/// Statistics after delay compensation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Aligned {
    /// The delay found, s (`None` when the run has too little motion to tell).
    pub delay_s: Option<f64>,
    /// Raw error after shifting the reference by the delay.
    pub raw: Option<Stats>,
    /// Low-passed error after the shift.
    pub lowpass: Option<Stats>,
}

/// Per-phase figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseReport {
    /// Phase start, s.
    pub start_s: f64,
    /// Phase end, s (`None`: to the end of the run).
    pub end_s: Option<f64>,
    /// Samples used.
    pub samples: usize,
    /// Samples excluded.
    pub excluded: usize,
    /// Raw error.
    pub raw: Option<Stats>,
    /// Low-passed error.
    pub lowpass: Option<Stats>,
    /// After delay compensation (the whole run's delay).
    pub aligned: PhaseAligned,
}

/// Per-phase figures after delay compensation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseAligned {
    /// Raw.
    pub raw: Option<Stats>,
    /// Low-passed.
    pub lowpass: Option<Stats>,
}

/// The validation of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Validation {
    /// Samples used (estimate and reference both valid).
    pub samples: usize,
    /// Samples excluded.
    pub excluded: usize,
    /// Excluded samples by reason (estimator reasons, `reference_invalid`).
    pub excluded_by_reason: BTreeMap<String, usize>,
    /// All samples in the run.
    pub total: usize,
    /// Low-pass cutoff, Hz.
    pub lowpass_hz: f64,
    /// Raw error, whole run.
    pub raw: Option<Stats>,
    /// Low-passed error, whole run.
    pub lowpass: Option<Stats>,
    /// After delay compensation.
    pub aligned: Aligned,
    /// Per phase, by name.
    pub phases: BTreeMap<String, PhaseReport>,
}

/// Validate `estimate` against `reference_rad` (`None` where the reference is
/// not valid). `t_s` is strictly increasing; phases use the same time base.
/// (A [`SampleStore`] and [`validate_store`] do the same in less memory.)
pub fn validate(
    t_s: &[f64],
    estimate: &[KneeEstimate],
    reference_rad: &[Option<f64>],
    phases: &[Phase],
    opts: &ValidationOptions,
) -> Validation {
    let n = t_s.len().min(estimate.len()).min(reference_rad.len());
    let mut store = SampleStore::radians();
    let mut excluded = Exclusions::default();
    for i in 0..n {
        excluded.count(&estimate[i], reference_rad[i]);
        store.push(t_s[i], estimate[i].valid_psi_rad(), reference_rad[i]);
    }
    validate_store(&store, excluded.by_reason, phases, opts)
}

/// Excluded samples counted by reason, as [`Validation::excluded_by_reason`]
/// names them: the estimator's reason, else `reference_invalid`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Exclusions {
    /// Count per reason.
    pub by_reason: BTreeMap<String, usize>,
}

impl Exclusions {
    /// Counts one sample (nothing when it is used).
    pub fn count(&mut self, estimate: &KneeEstimate, reference_rad: Option<f64>) {
        let reason = match (&estimate.invalid, reference_rad) {
            (Some(reason), _) => reason.kind(),
            (None, None) => "reference_invalid",
            (None, Some(_)) => return,
        };
        match self.by_reason.get_mut(reason) {
            Some(c) => *c += 1,
            None => {
                self.by_reason.insert(reason.to_string(), 1);
            }
        }
    }
}

/// Validate the run in `store`: the figures of [`validate`], from passes
/// over the compact store and the low-passed series computed once (the
/// statistics of each kind and the delay search's candidate delays on the
/// machine's cores, each sum still taken in sample order, so the figures do
/// not depend on the number of threads). `excluded_by_reason` as counted
/// when the store was filled ([`Exclusions`]).
pub fn validate_store(
    store: &SampleStore,
    excluded_by_reason: BTreeMap<String, usize>,
    phases: &[Phase],
    opts: &ValidationOptions,
) -> Validation {
    let n = store.len();
    let fs_hz = store.sample_rate_hz();
    let streams = Streams::new(store, fs_hz, opts);
    // The low-passed series, computed once for the delay search and the
    // statistics (16 bytes a sample), with the unfiltered unwrapped
    // reference the aligned raw error interpolates (8 more).
    let series = streams.series();
    let delay_s = match (fs_hz, &series) {
        (Some(fs), Some(series)) if store.strictly_increasing() => {
            estimate_delay(series, fs, opts.max_delay_s)
        }
        _ => None,
    };

    // One set of statistics per kind (raw, low-pass, aligned raw, aligned
    // low-pass) and selection (whole run, then each phase); the kinds are
    // independent, so they run in parallel, each set's sums in sample order.
    let errors = Errors {
        store,
        series: series.as_ref(),
        delay_s,
    };
    let sel = 1 + phases.len();
    // The raw and aligned raw errors read the store, the low-passed ones
    // the low-passed series: a pass over each pair on each core.
    const PAIRS: [[usize; 2]; 2] = [[0, 2], [1, 3]];
    let stats: Vec<Vec<Option<Stats>>> = {
        use rayon::prelude::*;
        PAIRS
            .into_par_iter()
            .map(|kinds| {
                stats_of_sets(
                    2 * sel,
                    &mut KindErrors {
                        errors: &errors,
                        kinds,
                        phases,
                    },
                )
            })
            .collect()
    };
    let get = |kind: usize, s: usize| stats[kind % 2][kind / 2 * sel + s];

    // Samples, and per phase samples in it and used, in one pass.
    let mut samples = 0usize;
    let mut counts = vec![(0usize, 0usize); phases.len()];
    for i in 0..n {
        let used = store.used(i);
        samples += usize::from(used);
        if phases.is_empty() {
            continue;
        }
        let t = store.t_s(i);
        for (c, phase) in counts.iter_mut().zip(phases) {
            if phase.contains(t) {
                c.0 += 1;
                c.1 += usize::from(used);
            }
        }
    }
    let mut phase_reports = BTreeMap::new();
    for (p, (phase, &(total_in, used_in))) in phases.iter().zip(&counts).enumerate() {
        let s = p + 1;
        phase_reports.insert(
            phase.name.clone(),
            PhaseReport {
                start_s: phase.start_s,
                end_s: phase.end_s,
                samples: used_in,
                excluded: total_in - used_in,
                raw: get(0, s),
                lowpass: get(1, s),
                aligned: PhaseAligned {
                    raw: get(2, s),
                    lowpass: get(3, s),
                },
            },
        );
    }

    Validation {
        samples,
        excluded: n - samples,
        excluded_by_reason,
        total: n,
        lowpass_hz: opts.lowpass_hz,
        raw: get(0, 0),
        lowpass: get(1, 0),
        aligned: Aligned {
            delay_s,
            raw: get(2, 0),
            lowpass: get(3, 0),
        },
        phases: phase_reports,
    }
}

/// The errors of one kind, sample by sample: raw, low-passed, and both
/// after shifting the reference by the delay.
struct Errors<'s, 'a> {
    store: &'a SampleStore,
    series: Option<&'s Series<'a>>,
    delay_s: Option<f64>,
}

impl<'s, 'a> Errors<'s, 'a> {
    /// Hands `(slot, t, error)` of every sample that has an error of
    /// `kinds[slot]` (0 raw, 1 low-pass, 2 aligned raw, 3 aligned
    /// low-pass), in sample order: two kinds in one pass over the samples.
    #[inline]
    fn each(&self, kinds: [usize; 2], mut f: impl FnMut(usize, f64, f64)) {
        let store = self.store;
        let mut kinds = kinds.map(|k| KindState::new(self, k));
        for i in 0..store.len() {
            for (slot, k) in kinds.iter_mut().enumerate() {
                if let Some(e) = k.error(store, i) {
                    f(slot, store.t_s(i), e);
                }
            }
        }
    }
}

/// What one kind of error needs from sample to sample.
struct KindState<'s, 'a> {
    /// The kind (0 raw, 1 low-pass, 2 aligned raw, 3 aligned low-pass);
    /// `None` when the run has none of it.
    kind: Option<usize>,
    series: Option<&'s Series<'a>>,
    delay_s: f64,
    taps: Option<Taps>,
    hint: usize,
    ts: (f64, f64),
}

impl<'s, 'a> KindState<'s, 'a> {
    fn new(errors: &Errors<'s, 'a>, kind: usize) -> Self {
        let (kind, series, d) = match (kind, errors.series, errors.delay_s) {
            (0, s, d) => (Some(0), s, d.unwrap_or(0.0)),
            (1, Some(s), d) => (Some(1), Some(s), d.unwrap_or(0.0)),
            (2 | 3, Some(s), Some(d)) => (Some(kind), Some(s), d),
            _ => (None, None, 0.0),
        };
        Self {
            kind,
            series,
            delay_s: d,
            taps: series.and_then(|s| s.uniform.map(|u| Taps::new(d, u))),
            hint: 0,
            ts: (errors.store.t_first(), errors.store.t_last()),
        }
    }

    /// The error of sample `i`, if it has one.
    #[inline(always)]
    fn error(&mut self, store: &SampleStore, i: usize) -> Option<f64> {
        let d = self.delay_s;
        // Used: the estimate and the reference both valid.
        match (self.kind?, self.series) {
            (0, _) => store.raw_error(i),
            _ if !store.used(i) => None,
            (1, Some(s)) => Some(wrap(s.est[i] - s.reference[i])),
            (2, Some(s)) => {
                let est = store.estimate_rad(i)?;
                let mut y = |k: usize| s.ref_unwrapped[k];
                hermite(
                    store,
                    self.ts,
                    &mut y,
                    store.t_s(i) - d,
                    &mut self.hint,
                    true,
                )
                .map(|ri| wrap(est - ri))
            }
            (3, Some(s)) => s
                .reference_at(
                    self.taps.as_ref(),
                    i,
                    store.t_s(i) - d,
                    &mut self.hint,
                    true,
                )
                .map(|ri| wrap(s.est[i] - ri)),
            _ => None,
        }
    }
}

/// The errors of two kinds as the sets of [`stats_of_sets`]: of the first
/// kind the whole run (set 0), then each phase; then the same of the second.
struct KindErrors<'e, 's, 'a> {
    errors: &'e Errors<'s, 'a>,
    kinds: [usize; 2],
    phases: &'e [Phase],
}

impl SetErrors for KindErrors<'_, '_, '_> {
    fn run(&mut self, add: &mut impl FnMut(usize, f64)) {
        let phases = self.phases;
        let sel = 1 + phases.len();
        self.errors.each(self.kinds, |slot, t, e| {
            // One call of `add` (inlined once).
            for s in 0..sel {
                if s == 0 || phases[s - 1].contains(t) {
                    add(slot * sel + s, e);
                }
            }
        })
    }
}

/// One sample as the validation sees it, for drawing it: the estimate and
/// the reference (rad, wrapped), and both after the validation's own
/// zero-phase low-pass (unwrapped), `None` where there is none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesPoint {
    /// Time, s.
    pub t_s: f64,
    /// Whether the sample counts in the statistics.
    pub used: bool,
    /// The estimate, rad.
    pub estimate_rad: Option<f64>,
    /// The reference, rad.
    pub reference_rad: Option<f64>,
    /// `[estimate, reference]` low-passed, rad.
    pub lowpass_rad: Option<[f64; 2]>,
}

/// Walks the run in `store` once, a sample at a time, with the same
/// series [`validate_store`] computes its figures from (the two low-passed
/// series computed at once, on two threads, 16 bytes a sample while it
/// walks): reports draw from it without keeping it.
pub fn visit_series(store: &SampleStore, opts: &ValidationOptions, f: &mut dyn FnMut(SeriesPoint)) {
    let streams = Streams::new(store, store.sample_rate_hz(), opts);
    let lp = streams.lowpass_pair(false);
    for i in 0..store.len() {
        let lowpass_rad = lp
            .as_ref()
            .and_then(|(e, r, _)| Some([*e.get(i)?, *r.get(i)?]));
        f(SeriesPoint {
            t_s: store.t_s(i),
            used: store.used(i),
            estimate_rad: store.estimate_rad(i),
            reference_rad: store.reference_rad(i),
            lowpass_rad,
        });
    }
}

// ---------------------------------------------------------------------------
// Compact per-sample storage.

/// What validation keeps per sample, compactly: about 10 bytes for a
/// recording (board time as µs from the first sample in 4 bytes, the
/// resolver counts, the estimate as an `f32` offset from the reference, the
/// fault bit), 24 for a CSV (everything in `f64`). An hour at 2 kHz is
/// about 75 MB.
///
/// A recording's estimate is kept as `wrap(estimate − reference)` in `f32`:
/// the error itself, to about 1e-10 rad (its own size times 6e-8; where the
/// resolver faulted, to 2e-7 rad of the angle), so the figures are those of
/// the full-precision series to far below their printed digits. Times and
/// references are exact.
#[derive(Debug, Clone)]
pub struct SampleStore {
    time: TimeStore,
    reference: RefStore,
    /// The estimate (`f32`: as `wrap(estimate − base)`); NaN when invalid.
    est: EstStore,
}

#[derive(Debug, Clone)]
enum EstStore {
    F32(Vec<f32>),
    F64(Vec<f64>),
}

impl EstStore {
    fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
        }
    }

    fn get(&self, i: usize) -> f64 {
        match self {
            Self::F32(v) => f64::from(v[i]),
            Self::F64(v) => v[i],
        }
    }

    /// F32 keeps `wrap(estimate − base)`, F64 the estimate itself.
    fn push(&mut self, estimate_rad: Option<f64>, base: f64) {
        let e = estimate_rad.filter(|e| e.is_finite());
        match self {
            Self::F32(v) => v.push(e.map_or(f32::NAN, |e| wrap(e - base) as f32)),
            Self::F64(v) => v.push(e.unwrap_or(f64::NAN)),
        }
    }

    fn bytes(&self) -> usize {
        match self {
            Self::F32(v) => v.capacity() * 4,
            Self::F64(v) => v.capacity() * 8,
        }
    }
}

#[derive(Debug, Clone)]
enum TimeStore {
    /// µs from the first sample, while it fits in 32 bits (71 minutes).
    Micros32(Vec<u32>),
    /// µs from the first sample.
    Micros64(Vec<u64>),
    /// s, as given (CSV).
    Seconds(Vec<f64>),
}

#[derive(Debug, Clone)]
enum RefStore {
    /// Resolver counts, fault bits, and the zero offset that makes them the
    /// reference (`None`: no reference at all).
    Resolver {
        counts: Vec<u16>,
        fault: Vec<u64>,
        offset_rad: Option<f64>,
    },
    /// Reference angles, rad (NaN: not valid).
    Radians(Vec<f64>),
}

impl SampleStore {
    /// For a recording: raw samples with the resolver zero offset found
    /// (`None`: the run has no reference).
    pub fn resolver(zero_offset_rad: Option<f64>) -> Self {
        Self {
            time: TimeStore::Micros32(Vec::new()),
            reference: RefStore::Resolver {
                counts: Vec::new(),
                fault: Vec::new(),
                offset_rad: zero_offset_rad,
            },
            est: EstStore::F32(Vec::new()),
        }
    }

    /// For times in s and references in rad (CSV input).
    pub fn radians() -> Self {
        Self {
            time: TimeStore::Seconds(Vec::new()),
            reference: RefStore::Radians(Vec::new()),
            est: EstStore::F64(Vec::new()),
        }
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.est.len()
    }

    /// No sample held.
    pub fn is_empty(&self) -> bool {
        self.est.len() == 0
    }

    /// Heap bytes in use.
    pub fn heap_bytes(&self) -> usize {
        let time = match &self.time {
            TimeStore::Micros32(v) => v.capacity() * 4,
            TimeStore::Micros64(v) => v.capacity() * 8,
            TimeStore::Seconds(v) => v.capacity() * 8,
        };
        let reference = match &self.reference {
            RefStore::Resolver { counts, fault, .. } => {
                counts.capacity() * 2 + fault.capacity() * 8
            }
            RefStore::Radians(v) => v.capacity() * 8,
        };
        time + reference + self.est.bytes()
    }

    /// A raw sample `t_rel_us` µs after the first, with its estimate (rad,
    /// `None` when invalid). The reference is the resolver with the zero
    /// offset, as [`crate::pipeline::reference_rad`] computes it. On a store
    /// made by [`SampleStore::radians`], the sample is kept in seconds with
    /// that reference.
    pub fn push_raw(&mut self, t_rel_us: u64, raw: &RawSample, estimate_rad: Option<f64>) {
        match &mut self.reference {
            RefStore::Resolver {
                counts,
                fault,
                offset_rad,
            } => {
                let i = counts.len();
                counts.push(raw.resolver);
                if i % 64 == 0 {
                    fault.push(0);
                }
                if raw.resolver_fault() {
                    if let Some(w) = fault.last_mut() {
                        *w |= 1 << (i % 64);
                    }
                }
                let base = wrap(raw.resolver_raw_rad() + offset_rad.unwrap_or(0.0));
                self.est.push(estimate_rad, base);
                match &mut self.time {
                    TimeStore::Micros32(v) => match u32::try_from(t_rel_us) {
                        Ok(us) => v.push(us),
                        Err(_) => {
                            let mut wide: Vec<u64> = v.iter().map(|&x| u64::from(x)).collect();
                            wide.push(t_rel_us);
                            self.time = TimeStore::Micros64(wide);
                        }
                    },
                    TimeStore::Micros64(v) => v.push(t_rel_us),
                    TimeStore::Seconds(v) => v.push(t_rel_us as f64 * 1e-6),
                }
            }
            RefStore::Radians(_) => {
                let offset = 0.0;
                let reference = crate::pipeline::reference_rad(raw, offset);
                self.push(t_rel_us as f64 * 1e-6, estimate_rad, reference);
            }
        }
    }

    /// A sample at `t_s` with its estimate and reference (rad, `None` when
    /// invalid). On a store made by [`SampleStore::resolver`] the reference
    /// cannot be kept; use [`SampleStore::push_raw`] there.
    pub fn push(&mut self, t_s: f64, estimate_rad: Option<f64>, reference_rad: Option<f64>) {
        if let RefStore::Radians(r) = &mut self.reference {
            let base = reference_rad.unwrap_or(0.0);
            r.push(reference_rad.unwrap_or(f64::NAN));
            self.est.push(estimate_rad, base);
            match &mut self.time {
                TimeStore::Seconds(v) => v.push(t_s),
                TimeStore::Micros32(v) => v.push((t_s * 1e6).round() as u32),
                TimeStore::Micros64(v) => v.push((t_s * 1e6).round() as u64),
            }
        }
    }

    /// Time of sample `i`, s.
    pub fn t_s(&self, i: usize) -> f64 {
        match &self.time {
            TimeStore::Micros32(v) => f64::from(v[i]) * 1e-6,
            TimeStore::Micros64(v) => v[i] as f64 * 1e-6,
            TimeStore::Seconds(v) => v[i],
        }
    }

    fn t_first(&self) -> f64 {
        if self.is_empty() {
            0.0
        } else {
            self.t_s(0)
        }
    }

    fn t_last(&self) -> f64 {
        if self.is_empty() {
            0.0
        } else {
            self.t_s(self.len() - 1)
        }
    }

    /// The angle the estimate is kept relative to.
    fn base(&self, i: usize) -> f64 {
        match &self.reference {
            RefStore::Resolver {
                counts, offset_rad, ..
            } => wrap(resolver_rad(counts[i]) + offset_rad.unwrap_or(0.0)),
            RefStore::Radians(r) => {
                let v = r[i];
                if v.is_nan() {
                    0.0
                } else {
                    v
                }
            }
        }
    }

    /// The estimate of sample `i`, rad; `None` when invalid.
    pub fn estimate_rad(&self, i: usize) -> Option<f64> {
        let e = self.est.get(i);
        if e.is_nan() {
            return None;
        }
        Some(match self.est {
            EstStore::F32(_) => wrap(self.base(i) + e),
            EstStore::F64(_) => e,
        })
    }

    /// The reference of sample `i`, rad; `None` when not valid.
    pub fn reference_rad(&self, i: usize) -> Option<f64> {
        match &self.reference {
            RefStore::Resolver {
                counts,
                fault,
                offset_rad,
            } => {
                let faulted = fault[i / 64] & (1 << (i % 64)) != 0;
                match offset_rad {
                    Some(z) if !faulted => Some(wrap(resolver_rad(counts[i]) + z)),
                    _ => None,
                }
            }
            RefStore::Radians(r) => (!r[i].is_nan()).then_some(r[i]),
        }
    }

    fn reference_valid(&self, i: usize) -> bool {
        match &self.reference {
            RefStore::Resolver {
                fault, offset_rad, ..
            } => offset_rad.is_some() && fault[i / 64] & (1 << (i % 64)) == 0,
            RefStore::Radians(r) => !r[i].is_nan(),
        }
    }

    /// `wrap(estimate − reference)` of sample `i` from [`SampleStore::estimate_rad`]
    /// and [`SampleStore::reference_rad`], the resolver's angle computed once.
    #[inline]
    fn raw_error(&self, i: usize) -> Option<f64> {
        if let (
            RefStore::Resolver {
                counts,
                fault,
                offset_rad: Some(z),
            },
            EstStore::F32(v),
        ) = (&self.reference, &self.est)
        {
            let e = v[i];
            if e.is_nan() || fault[i / 64] & (1 << (i % 64)) != 0 {
                return None;
            }
            let base = wrap(resolver_rad(counts[i]) + z);
            return Some(wrap(wrap(base + f64::from(e)) - base));
        }
        match (self.estimate_rad(i), self.reference_rad(i)) {
            (Some(e), Some(r)) => Some(wrap(e - r)),
            _ => None,
        }
    }

    /// Estimate and reference both valid.
    pub fn used(&self, i: usize) -> bool {
        !self.est.get(i).is_nan() && self.reference_valid(i)
    }

    /// Sample rate from the median interval, Hz.
    pub fn sample_rate_hz(&self) -> Option<f64> {
        let med = self.median_interval()?;
        (med > 0.0 && med.is_finite()).then(|| 1.0 / med)
    }

    /// The median (the upper middle one, for an even count) of the intervals `t(i) − t(i−1)`
    /// as computed in `f64`: their distinct values counted in one pass (a
    /// recording's intervals take a few dozen: the nominal step, rounded
    /// differently at different times, and the gaps), radix selection over
    /// them when there are more than [`Distinct::MAX`].
    fn median_interval(&self) -> Option<f64> {
        let n = self.len();
        if n < 2 {
            return None;
        }
        let rank = ((n - 1) / 2) as u64;
        let mut distinct = Distinct::new();
        let mut prev = self.t_s(0);
        let mut few = true;
        for i in 1..n {
            let t = self.t_s(i);
            if !distinct.add((t - prev).to_bits()) {
                few = false;
                break;
            }
            prev = t;
        }
        if few {
            return distinct.select(rank);
        }
        self.median_interval_radix()
    }

    /// [`SampleStore::median_interval`] by radix selection over the
    /// intervals (a few passes).
    fn median_interval_radix(&self) -> Option<f64> {
        let n = self.len();
        if n < 2 {
            return None;
        }
        select_rank(((n - 1) / 2) as u64, n as u64 - 1, &mut |add| {
            for i in 1..n {
                add(self.t_s(i) - self.t_s(i - 1));
            }
        })
    }

    /// The nominal step of the times (of sample rate `fs_hz`, the median
    /// interval's) when every interval is a whole number of it (lost
    /// samples leave gaps of several): exact in µs for a recording's
    /// integer-µs times.
    fn uniform_step(&self, fs_hz: f64) -> Option<Uniform> {
        let h = 1.0 / fs_hz;
        match self.time {
            TimeStore::Seconds(_) => Some(Uniform {
                h,
                us: None,
                everywhere: false,
            }),
            _ => {
                let us = round(h * 1e6);
                ((h * 1e6 - us).abs() < 1e-6 && us >= 1.0).then_some(Uniform {
                    h: us * 1e-6,
                    us: Some(us as u64),
                    everywhere: false,
                })
            }
        }
    }

    /// Time of sample `i` in µs from the first (stores of a recording).
    #[inline]
    fn t_us(&self, i: usize) -> u64 {
        match &self.time {
            TimeStore::Micros32(v) => u64::from(v[i]),
            TimeStore::Micros64(v) => v[i],
            TimeStore::Seconds(v) => round(v[i] * 1e6) as u64,
        }
    }

    /// Samples `lo ≤ hi` lie `steps` grid steps apart: exactly in µs, or
    /// to a billionth of a step for times in s.
    #[inline]
    fn spans(&self, lo: usize, hi: usize, steps: u64, u: Uniform) -> bool {
        match u.us {
            Some(us) => self.t_us(hi).checked_sub(self.t_us(lo)) == steps.checked_mul(us),
            None => ((self.t_s(hi) - self.t_s(lo)) - steps as f64 * u.h).abs() <= 1e-9 * u.h,
        }
    }

    /// Times strictly increasing (the delay search needs it).
    pub fn strictly_increasing(&self) -> bool {
        (1..self.len()).all(|i| self.t_s(i) > self.t_s(i - 1))
    }
}

/// [`wrap_pi`], bit for bit, without its `fmod` for angles within a turn
/// (all but a few here): `rem_euclid` of such an angle is the angle, plus
/// 2π when negative.
#[inline]
fn wrap(a: f64) -> f64 {
    if a.abs() < TAU {
        let r = if a < 0.0 { a + TAU } else { a };
        if r > PI {
            r - TAU
        } else {
            r
        }
    } else {
        wrap_pi(a)
    }
}

/// [`f64::round`], bit for bit, without the library call it compiles to
/// on the baseline x86-64 target (no `roundsd`): the truncation by an
/// integer conversion, exact for `|x| < 2⁵²`, then half away from zero.
#[inline]
fn round(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        // Already an integer (or NaN, ±∞).
        return x.round();
    }
    let t = (x as i64) as f64;
    let r = x - t;
    let y = if r >= 0.5 {
        t + 1.0
    } else if r <= -0.5 {
        t - 1.0
    } else {
        t
    };
    y.copysign(x)
}

/// Counts of distinct `u64` keys (the bits of `f64` values), up to
/// [`Distinct::MAX`] of them, in a small open-addressing table.
struct Distinct {
    keys: Vec<u64>,
    counts: Vec<u64>,
    used: usize,
}

impl Distinct {
    /// Distinct keys kept at most.
    const MAX: usize = 512;
    const SLOTS: usize = 1024;

    fn new() -> Self {
        Self {
            keys: vec![0; Self::SLOTS],
            counts: vec![0; Self::SLOTS],
            used: 0,
        }
    }

    /// Counts `key`; `false` (and nothing counted) once it would be more
    /// than [`Distinct::MAX`] distinct keys.
    #[inline]
    fn add(&mut self, key: u64) -> bool {
        let mut slot = ((key ^ (key >> 31)).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 54) as usize;
        loop {
            if self.counts[slot] == 0 {
                if self.used == Self::MAX {
                    return false;
                }
                self.used += 1;
                self.keys[slot] = key;
                self.counts[slot] = 1;
                return true;
            }
            if self.keys[slot] == key {
                self.counts[slot] += 1;
                return true;
            }
            slot = (slot + 1) % Self::SLOTS;
        }
    }

    /// The `rank`-th smallest (from 0, in [`f64::total_cmp`] order) of the
    /// values counted, as `f64` bits.
    fn select(&self, rank: u64) -> Option<f64> {
        let mut seen: Vec<(u64, u64)> = self
            .keys
            .iter()
            .zip(&self.counts)
            .filter(|(_, &c)| c > 0)
            .map(|(&k, &c)| (order_key(f64::from_bits(k)), c))
            .collect();
        seen.sort_unstable();
        let mut before = 0u64;
        for (k, c) in seen {
            if before + c > rank {
                return Some(from_order_key(k));
            }
            before += c;
        }
        None
    }
}

/// Resolver counts as an angle, as [`RawSample::resolver_raw_rad`] computes it.
fn resolver_rad(counts: u16) -> f64 {
    RawSample {
        seq: 0,
        board_time_us: 0,
        counts: [0; estimator::N_CHANNELS],
        resolver: counts,
        flags: 0,
    }
    .resolver_raw_rad()
}

// ---------------------------------------------------------------------------
// The series validation needs, recomputed per pass in bounded memory.

/// Where each sample sits on a uniform grid of the sample rate. Falls back to
/// one grid point per sample when the times are not close to a grid (CSV input
/// with irregular `t`) or the gaps would be absurdly long.
#[derive(Debug, Clone, Copy)]
enum GridMap {
    Sequential { len: usize },
    Regular { t0: f64, fs: f64, len: usize },
}

impl GridMap {
    fn new(store: &SampleStore, fs_hz: Option<f64>) -> Self {
        let n = store.len();
        let sequential = Self::Sequential { len: n };
        let Some(fs) = fs_hz else { return sequential };
        if n == 0 {
            return sequential;
        }
        let t0 = store.t_s(0);
        let mut last: Option<usize> = None;
        for i in 0..n {
            let g = (store.t_s(i) - t0) * fs;
            let k = round(g);
            // Off the grid by more than a fifth of a sample, or going back: not a grid.
            if (g - k).abs() > 0.2 || k < 0.0 || last.is_some_and(|p| k as usize <= p) {
                return sequential;
            }
            last = Some(k as usize);
        }
        let len = last.map_or(0, |l| l + 1);
        if len > 4 * n.max(1) {
            return sequential;
        }
        Self::Regular { t0, fs, len }
    }

    fn len(&self) -> usize {
        match *self {
            Self::Sequential { len } | Self::Regular { len, .. } => len,
        }
    }

    fn k(&self, store: &SampleStore, i: usize) -> usize {
        match *self {
            Self::Sequential { .. } => i,
            Self::Regular { t0, fs, .. } => round((store.t_s(i) - t0) * fs) as usize,
        }
    }
}

/// The per-sample series validation needs, computed from the store.
struct Streams<'a> {
    store: &'a SampleStore,
    fs_hz: Option<f64>,
    map: GridMap,
    design: Option<Butterworth>,
    est_any: bool,
    ref_any: bool,
}

impl<'a> Streams<'a> {
    fn new(store: &'a SampleStore, fs_hz: Option<f64>, opts: &ValidationOptions) -> Self {
        let n = store.len();
        Self {
            store,
            fs_hz,
            map: GridMap::new(store, fs_hz),
            design: fs_hz
                .and_then(|fs| Butterworth::lowpass(opts.lowpass_order, opts.lowpass_hz, fs).ok()),
            est_any: (0..n).any(|i| !store.est.get(i).is_nan()),
            ref_any: (0..n).any(|i| store.reference_valid(i)),
        }
    }

    fn has_lowpass(&self) -> bool {
        self.design.is_some() && self.est_any && self.ref_any
    }

    /// Per sample: the estimate and the reference unwrapped, bridged and
    /// zero-phase low-passed on the grid, and (with `unwrapped`) the
    /// reference unwrapped and bridged but not filtered; the estimate's on
    /// a second thread.
    fn lowpass_pair(&self, unwrapped: bool) -> Option<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let design = self.design?;
        if !self.has_lowpass() {
            return None;
        }
        let (store, map) = (self.store, self.map);
        let ((est, _), (reference, ref_unwrapped)) = rayon::join(
            || lowpass_of(store, map, design, SampleStore::estimate_rad, false),
            || lowpass_of(store, map, design, SampleStore::reference_rad, unwrapped),
        );
        let n = store.len();
        (est.len() == n && reference.len() == n).then_some((est, reference, ref_unwrapped))
    }

    /// [`Streams::lowpass_pair`] with what the delay search needs beside it.
    fn series(&self) -> Option<Series<'a>> {
        let (est, reference, ref_unwrapped) = self.lowpass_pair(true)?;
        let store = self.store;
        Some(Series {
            store,
            est,
            reference,
            ref_unwrapped,
            cutoff_hz: self.design.map(|d| d.cutoff_hz()),
            uniform: self
                .fs_hz
                .and_then(|fs| store.uniform_step(fs))
                .map(|u| Uniform {
                    everywhere: (1..store.len()).all(|i| store.spans(i - 1, i, 1, u)),
                    ..u
                }),
        })
    }
}

/// One series zero-phase low-passed on the grid, per sample; with
/// `unwrapped`, also its unwrapped, bridged input per sample (else empty).
fn lowpass_of(
    store: &SampleStore,
    map: GridMap,
    design: Butterworth,
    value: fn(&SampleStore, usize) -> Option<f64>,
    unwrapped: bool,
) -> (Vec<f64>, Vec<f64>) {
    let n = store.len();
    let mut tee = Tee {
        src: GridSeries::new(store, map, value),
        store,
        map,
        next_sample: 0,
        next_k: if n > 0 { map.k(store, 0) } else { usize::MAX },
        g: 0,
        keep: unwrapped,
        kept: Vec::with_capacity(if unwrapped { n } else { 0 }),
    };
    let mut lp = Vec::with_capacity(n);
    lp.extend(Gather::new(
        ZeroPhase::new(&mut tee, map.len(), design),
        store,
        map,
    ));
    if unwrapped {
        // Whatever of the grid the filter did not read (nothing, normally).
        for _ in tee.by_ref() {}
    }
    (lp, tee.kept)
}

/// Passes a grid series through, keeping (with `keep`) the value of each
/// sample's grid point, as [`Gather`] would pick them.
struct Tee<'a, I> {
    src: I,
    store: &'a SampleStore,
    map: GridMap,
    next_sample: usize,
    next_k: usize,
    g: usize,
    keep: bool,
    kept: Vec<f64>,
}

impl<I: Iterator<Item = f64>> Iterator for Tee<'_, I> {
    type Item = f64;

    #[inline]
    fn next(&mut self) -> Option<f64> {
        let v = self.src.next()?;
        if self.keep && self.g == self.next_k {
            self.kept.push(v);
            self.next_sample += 1;
            self.next_k = if self.next_sample < self.store.len() {
                self.map.k(self.store, self.next_sample)
            } else {
                usize::MAX
            };
        }
        self.g += 1;
        Some(v)
    }
}

/// A per-sample value spread on the grid, unwrapped (as
/// `estimator::angle::unwrap_in_place`), its gaps bridged linearly (constant
/// beyond the ends), one grid point at a time.
struct GridSeries<'a> {
    store: &'a SampleStore,
    map: GridMap,
    value: fn(&SampleStore, usize) -> Option<f64>,
    i: usize,
    /// The grid point of sample `i`.
    ki: usize,
    g: usize,
    offset: f64,
    prev: Option<f64>,
    last_good: Option<f64>,
    gap: usize,
    fill: Fill,
    after: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
enum Fill {
    None,
    Const {
        v: f64,
        left: usize,
    },
    Interp {
        a: f64,
        b: f64,
        span: usize,
        k: usize,
        count: usize,
    },
}

impl<'a> GridSeries<'a> {
    fn new(
        store: &'a SampleStore,
        map: GridMap,
        value: fn(&SampleStore, usize) -> Option<f64>,
    ) -> Self {
        Self {
            store,
            map,
            value,
            i: 0,
            ki: usize::MAX,
            g: 0,
            offset: 0.0,
            prev: None,
            last_good: None,
            gap: 0,
            fill: Fill::None,
            after: None,
        }
    }

    /// The next grid point's unwrapped value (NaN: none), `None` past the end.
    /// The grid point of sample `i` (`usize::MAX` past the last sample).
    fn k_of(&self, i: usize) -> usize {
        if i < self.store.len() {
            self.map.k(self.store, i)
        } else {
            usize::MAX
        }
    }

    fn raw_next(&mut self) -> Option<f64> {
        if self.g >= self.map.len() {
            return None;
        }
        if self.g == 0 {
            self.ki = self.k_of(0);
        }
        while self.ki < self.g {
            self.i += 1;
            self.ki = self.k_of(self.i);
        }
        let v = if self.ki == self.g {
            let v = (self.value)(self.store, self.i);
            self.i += 1;
            self.ki = self.k_of(self.i);
            v
        } else {
            None
        };
        self.g += 1;
        Some(match v {
            Some(raw) if raw.is_finite() => {
                if let Some(p) = self.prev {
                    let d = raw + self.offset - p;
                    self.offset -= TAU * round(d / TAU);
                }
                let a = raw + self.offset;
                self.prev = Some(a);
                a
            }
            _ => f64::NAN,
        })
    }
}

impl Iterator for GridSeries<'_> {
    type Item = f64;

    fn next(&mut self) -> Option<f64> {
        loop {
            match &mut self.fill {
                Fill::Const { v, left } if *left > 0 => {
                    *left -= 1;
                    return Some(*v);
                }
                Fill::Interp {
                    a,
                    b,
                    span,
                    k,
                    count,
                } if *k < *count => {
                    let x = *a + (*b - *a) * (*k + 1) as f64 / *span as f64;
                    *k += 1;
                    return Some(x);
                }
                _ => self.fill = Fill::None,
            }
            if let Some(v) = self.after.take() {
                self.last_good = Some(v);
                return Some(v);
            }
            match self.raw_next() {
                Some(v) if v.is_finite() => {
                    if self.gap == 0 {
                        self.last_good = Some(v);
                        return Some(v);
                    }
                    self.fill = match self.last_good {
                        None => Fill::Const { v, left: self.gap },
                        Some(a) => Fill::Interp {
                            a,
                            b: v,
                            span: self.gap + 1,
                            k: 0,
                            count: self.gap,
                        },
                    };
                    self.gap = 0;
                    self.after = Some(v);
                }
                Some(_) => self.gap += 1,
                None => {
                    let (gap, last) = (self.gap, self.last_good);
                    self.gap = 0;
                    match last {
                        Some(v) if gap > 0 => self.fill = Fill::Const { v, left: gap },
                        _ => return None,
                    }
                }
            }
        }
    }
}

/// Grid values → per-sample values (each sample's grid point).
struct Gather<'a, I> {
    src: I,
    store: &'a SampleStore,
    map: GridMap,
    i: usize,
    g: usize,
}

impl<'a, I> Gather<'a, I> {
    fn new(src: I, store: &'a SampleStore, map: GridMap) -> Self {
        Self {
            src,
            store,
            map,
            i: 0,
            g: 0,
        }
    }
}

impl<T, I: Iterator<Item = T>> Iterator for Gather<'_, I> {
    type Item = T;

    fn next(&mut self) -> Option<T> {
        if self.i >= self.store.len() {
            return None;
        }
        let k = self.map.k(self.store, self.i);
        while self.g < k {
            self.src.next()?;
            self.g += 1;
        }
        self.i += 1;
        self.g += 1;
        self.src.next()
    }
}

/// [`filtfilt`] on a stream, in blocks: the forward pass runs over the whole
/// stream as `filtfilt`'s does; each block's backward pass starts
/// [`settling`] samples past the block's end (from steady state there),
/// where the backward filter of the whole series has forgotten its start to
/// below 1e-30. The last block ends where `filtfilt` ends, exactly; a series
/// shorter than one block is `filtfilt`'s to the bit.
struct ZeroPhase<I> {
    src: I,
    n: usize,
    pad: usize,
    design: Butterworth,
    margin: usize,
    block: usize,
    fwd: CausalFilter,
    started: bool,
    /// The last `pad + 1` input values (for the odd extension at the end).
    tail: VecDeque<f64>,
    first: f64,
    fed_x: usize,
    /// Forward outputs of extended positions `fbase..`.
    fbuf: VecDeque<f64>,
    fbase: usize,
    ext_fed: usize,
    out: VecDeque<f64>,
    next_out: usize,
    emitted: usize,
}

impl<I: Iterator<Item = f64>> ZeroPhase<I> {
    fn new(src: I, n: usize, design: Butterworth) -> Self {
        let pad = if n < 2 {
            0
        } else {
            ((6.0 * design.fs_hz() / design.cutoff_hz()).ceil() as usize)
                .max(3 * (2 * design.sections().len() + 1))
                .min(n - 1)
        };
        let margin = settling(&design);
        Self {
            src,
            n,
            pad,
            design,
            margin,
            block: (1usize << 17).max(margin.saturating_mul(4)),
            fwd: CausalFilter::new(design),
            started: false,
            tail: VecDeque::new(),
            first: 0.0,
            fed_x: 0,
            fbuf: VecDeque::new(),
            fbase: 0,
            ext_fed: 0,
            out: VecDeque::new(),
            next_out: 0,
            emitted: 0,
        }
    }

    fn ext_len(&self) -> usize {
        self.n + 2 * self.pad
    }

    fn forward(&mut self, v: f64) {
        let y = self.fwd.step(v);
        self.fbuf.push_back(y);
        self.ext_fed += 1;
    }

    fn pull(&mut self) -> f64 {
        let x = self
            .src
            .next()
            .or_else(|| self.tail.back().copied())
            .unwrap_or(f64::NAN);
        self.fed_x += 1;
        self.tail.push_back(x);
        if self.tail.len() > self.pad + 1 {
            self.tail.pop_front();
        }
        x
    }

    fn start(&mut self) {
        self.started = true;
        let pad = self.pad;
        let head: Vec<f64> = (0..=pad).map(|_| self.pull()).collect();
        self.first = head[0];
        self.fwd.reset_to(2.0 * self.first - head[pad]);
        for p in 0..pad {
            self.forward(2.0 * self.first - head[pad - p]);
        }
        for &x in &head {
            self.forward(x);
        }
        // The backward pass never reaches below the first real sample.
        for _ in 0..pad {
            self.fbuf.pop_front();
        }
        self.fbase = pad;
    }

    /// Forward-filters up to extended position `hi` (exclusive).
    fn feed_to(&mut self, hi: usize) {
        let hi = hi.min(self.ext_len());
        while self.ext_fed < hi {
            if self.fed_x < self.n {
                let x = self.pull();
                self.forward(x);
            } else {
                // Odd extension at the end: 2·last − x[n−1−i], i = 1…pad.
                let i = self.ext_fed - (self.pad + self.n) + 1;
                let last = self.tail.back().copied().unwrap_or(f64::NAN);
                let mirror = self.tail.get(self.pad - i).copied().unwrap_or(last);
                self.forward(2.0 * last - mirror);
            }
        }
    }

    fn compute_block(&mut self) {
        let (pad, a) = (self.pad, self.next_out);
        let b = (a + self.block).min(self.n);
        let want = pad + b + self.margin;
        let (end, b) = if want >= self.ext_len() {
            (self.ext_len(), self.n)
        } else {
            (want, b)
        };
        self.feed_to(end);
        let at = |me: &Self, p: usize| me.fbuf.get(p - me.fbase).copied().unwrap_or(f64::NAN);
        let mut back = CausalFilter::new(self.design);
        back.reset_to(at(self, end - 1));
        let mut ys = Vec::with_capacity(b - a);
        for p in (pad + a..end).rev() {
            let y = back.step(at(self, p));
            if p < pad + b {
                ys.push(y);
            }
        }
        self.out.extend(ys.into_iter().rev());
        self.next_out = b;
        while self.fbase < pad + b && !self.fbuf.is_empty() {
            self.fbuf.pop_front();
            self.fbase += 1;
        }
    }
}

impl<I: Iterator<Item = f64>> Iterator for ZeroPhase<I> {
    type Item = f64;

    fn next(&mut self) -> Option<f64> {
        if self.emitted >= self.n {
            return None;
        }
        if self.n == 1 {
            self.emitted = 1;
            return self.src.next();
        }
        if !self.started {
            self.start();
        }
        if self.out.is_empty() {
            self.compute_block();
        }
        self.emitted += 1;
        self.out.pop_front()
    }
}

/// Samples after which a backward pass started from steady state agrees
/// with the backward pass of the whole series to better than 1e-30 of the
/// signal: 80 time constants of the slowest pole.
fn settling(design: &Butterworth) -> usize {
    let r = design
        .sections()
        .iter()
        .map(|s| pole_radius(s.a[0], s.a[1]))
        .fold(0.0, f64::max);
    if r.is_nan() || r >= 1.0 {
        return usize::MAX / 4;
    }
    if r <= 0.0 {
        return 16;
    }
    (80.0 / -r.ln()).ceil() as usize + 16
}

/// Largest |pole| of `1 + a1 z⁻¹ + a2 z⁻²`.
fn pole_radius(a1: f64, a2: f64) -> f64 {
    let disc = a1 * a1 - 4.0 * a2;
    if disc < 0.0 {
        a2.sqrt()
    } else {
        let s = disc.sqrt();
        ((-a1 + s) / 2.0).abs().max(((-a1 - s) / 2.0).abs())
    }
}

/// The index `j` with `t[j] ≤ x < t[j+1]` (clamped to `[0, n−2]`) for
/// strictly increasing times, found by galloping from `hint` (the previous
/// answer); `hint` becomes the answer.
fn locate(store: &SampleStore, x: f64, hint: &mut usize) -> usize {
    let n = store.len();
    let t = |i: usize| store.t_s(i);
    let h = (*hint).min(n - 1);
    let (mut lo, mut hi);
    if t(h) <= x {
        lo = h;
        let mut step = 1;
        loop {
            let probe = lo.saturating_add(step);
            if probe >= n || t(probe) > x {
                hi = probe.min(n);
                break;
            }
            lo = probe;
            step *= 2;
        }
    } else {
        hi = h;
        let mut step = 1;
        loop {
            if hi <= step {
                lo = 0;
                break;
            }
            let probe = hi - step;
            if t(probe) <= x {
                lo = probe;
                break;
            }
            hi = probe;
            step *= 2;
        }
    }
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if t(mid) <= x {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    *hint = lo;
    lo.min(n - 2)
}

/// [`interp_hermite`] on the store's times and the values `y` gives per
/// sample; with `check_valid`, `None` unless the reference is valid at both
/// bracketing samples.
fn hermite(
    store: &SampleStore,
    (t_first, t_last): (f64, f64),
    y: &mut impl FnMut(usize) -> f64,
    x: f64,
    hint: &mut usize,
    check_valid: bool,
) -> Option<f64> {
    let n = store.len();
    if n < 2 || !(x >= t_first && x <= t_last) {
        return None;
    }
    let j = locate(store, x, hint);
    if check_valid && !(store.reference_valid(j) && store.reference_valid(j + 1)) {
        return None;
    }
    let t = |i: usize| store.t_s(i);
    let h = t(j + 1) - t(j);
    let (a0, b0) = (j.saturating_sub(1), (j + 1).min(n - 1));
    let (a1, b1) = (j, (j + 2).min(n - 1));
    let m0 = (y(b0) - y(a0)) / (t(b0) - t(a0)) * h;
    let m1 = (y(b1) - y(a1)) / (t(b1) - t(a1)) * h;
    let (yj, yj1) = (y(j), y(j + 1));
    let s = (x - t(j)) / h;
    let (s2, s3) = (s * s, s * s * s);
    Some(
        (2.0 * s3 - 3.0 * s2 + 1.0) * yj
            + (s3 - 2.0 * s2 + s) * m0
            + (-2.0 * s3 + 3.0 * s2) * yj1
            + (s3 - s2) * m1,
    )
}

// ---------------------------------------------------------------------------
// Statistics in a few passes.

/// One pass over values: hands each to its argument.
type Pass<'a> = dyn FnMut(&mut dyn FnMut(f64)) + 'a;
/// One pass over the values of several sets: hands each as `(set, value)`.
type SetPass<'a> = dyn FnMut(&mut dyn FnMut(usize, f64)) + 'a;

/// A pass over the values of several sets, run as often as needed: each
/// run hands every value, in the same order, to `add` as `(set, value)`
/// ([`SetPass`] without the dynamic call per value).
trait SetErrors {
    fn run(&mut self, add: &mut impl FnMut(usize, f64));
}

/// A [`SetPass`] as [`SetErrors`].
#[cfg(test)]
struct Dyn<'p, 'a>(&'p mut SetPass<'a>);

#[cfg(test)]
impl SetErrors for Dyn<'_, '_> {
    fn run(&mut self, add: &mut impl FnMut(usize, f64)) {
        (self.0)(&mut |s, e| add(s, e))
    }
}

/// The [`Stats`] of several sets of errors that one pass yields together,
/// in two passes (`pass` hands every error of every set, in the same order
/// each time, to its argument as `(set, error)`):
/// 1. the count, sums and largest |error|, and a histogram of |error| by
///    [`abs_bin`] (1/256 of an octave wide);
/// 2. the squared deviations from the mean, and the values in the bin that
///    holds the 95th percentile's rank, which is then selected among them:
///    the same order statistic, exactly. Where the bin holds more than
///    [`COLLECT_MAX`] values (a run at rest: the same error many times),
///    its distinct values are counted instead; only a bin of more than
///    [`COLLECT_MAX`] values of more than [`Distinct::MAX`] distinct ones
///    has its percentile found by radix selection ([`select_ranks`], a few
///    more passes).
///
/// Every sum is taken in the order of the pass, as before: the figures are
/// those of [`stats_of_sets_radix`], the computation this replaced, bit for
/// bit (tested).
fn stats_of_sets(sets: usize, pass: &mut impl SetErrors) -> Vec<Option<Stats>> {
    struct Sums {
        m: Moments,
        hist: Vec<u64>,
    }
    enum Pick {
        /// No value.
        Empty,
        /// The rank's bin, the rank within it, the bin's values.
        Bin(usize, usize, Vec<f64>),
        /// The rank's bin, the rank within it and overall, the bin's
        /// distinct values counted (a bin of many ties).
        Counted(usize, u64, u64, Box<Distinct>),
        /// Too many values in the bin: radix selection of this rank.
        Radix(u64),
    }
    let mut sums: Vec<Sums> = (0..sets)
        .map(|_| Sums {
            m: Moments::default(),
            hist: vec![0; ABS_BINS],
        })
        .collect();
    pass.run(&mut |s, e| {
        let a = &mut sums[s];
        a.m.add(e);
        a.hist[abs_bin(e.abs())] += 1;
    });
    let means: Vec<f64> = sums.iter().map(|a| a.m.mean()).collect();
    let mut picks: Vec<Pick> = sums
        .iter_mut()
        .map(|a| {
            let hist = std::mem::take(&mut a.hist);
            let Some(rank) = a.m.p95_rank() else {
                return Pick::Empty;
            };
            let mut before = 0u64;
            for (bin, &c) in hist.iter().enumerate() {
                if before + c > rank {
                    return if c <= COLLECT_MAX {
                        Pick::Bin(
                            bin,
                            (rank - before) as usize,
                            Vec::with_capacity(c as usize),
                        )
                    } else {
                        Pick::Counted(bin, rank - before, rank, Box::new(Distinct::new()))
                    };
                }
                before += c;
            }
            Pick::Empty
        })
        .collect();
    pass.run(&mut |s, e| {
        sums[s].m.dev_sq += (e - means[s]) * (e - means[s]);
        match &mut picks[s] {
            Pick::Bin(bin, _, values) => {
                let abs = e.abs();
                if abs_bin(abs) == *bin {
                    values.push(abs);
                }
            }
            Pick::Counted(bin, _, rank, distinct) => {
                let abs = e.abs();
                if abs_bin(abs) == *bin && !distinct.add(abs.to_bits()) {
                    picks[s] = Pick::Radix(*rank);
                }
            }
            _ => {}
        }
    });
    let mut p95: Vec<Option<f64>> = picks
        .iter_mut()
        .map(|p| match p {
            Pick::Bin(_, r, values) if *r < values.len() => {
                Some(*values.select_nth_unstable_by(*r, f64::total_cmp).1)
            }
            Pick::Counted(_, r, _, distinct) => distinct.select(*r),
            _ => None,
        })
        .collect();
    if picks.iter().any(|p| matches!(p, Pick::Radix(_))) {
        let ranks: Vec<Option<u64>> = picks
            .iter()
            .map(|p| match p {
                Pick::Radix(r) => Some(*r),
                _ => None,
            })
            .collect();
        let radix: Vec<bool> = ranks.iter().map(Option::is_some).collect();
        let counts: Vec<u64> = sums.iter().map(|a| a.m.n).collect();
        let found = select_ranks(&ranks, &counts, &mut |add| {
            pass.run(&mut |s, e| {
                if radix[s] {
                    add(s, e.abs());
                }
            })
        });
        for (s, x) in found.into_iter().enumerate() {
            if radix[s] {
                p95[s] = x;
            }
        }
    }
    sums.iter()
        .zip(p95)
        .map(|(a, p95)| a.m.stats(p95))
        .collect()
}

/// A set's count, sums and largest |error|, summed in the order given.
#[derive(Clone, Copy, Default)]
struct Moments {
    n: u64,
    sum: f64,
    sum_sq: f64,
    max_abs: Option<f64>,
    /// Σ(e − mean)², from a second pass.
    dev_sq: f64,
}

impl Moments {
    #[inline]
    fn add(&mut self, e: f64) {
        self.n += 1;
        self.sum += e;
        self.sum_sq += e * e;
        let abs = e.abs();
        self.max_abs = Some(match self.max_abs {
            Some(m) if m.total_cmp(&abs).is_ge() => m,
            _ => abs,
        });
    }

    fn mean(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }

    /// Nearest rank: the ⌈0.95·n⌉-th smallest |error| (from 0); `None`
    /// when empty.
    fn p95_rank(&self) -> Option<u64> {
        (self.n > 0).then(|| (((0.95 * self.n as f64).ceil() as u64).clamp(1, self.n)) - 1)
    }

    fn stats(&self, p95: Option<f64>) -> Option<Stats> {
        if self.n == 0 {
            return None;
        }
        let nf = self.n as f64;
        Some(Stats {
            n: self.n as usize,
            mean: self.sum / nf,
            std: (self.dev_sq / nf).sqrt(),
            rms: (self.sum_sq / nf).sqrt(),
            max_abs: self.max_abs.unwrap_or(f64::NAN),
            p95_abs: p95.unwrap_or(f64::NAN),
        })
    }
}

/// Bins of [`abs_bin`].
const ABS_BINS: usize = 2 + ((ABS_BIN_TOP - ABS_BIN_BOTTOM + 1) << 8) as usize;
/// The biased exponents binned finely: |x| in [2⁻⁴⁰, 2⁴).
const ABS_BIN_BOTTOM: u64 = 1023 - 40;
const ABS_BIN_TOP: u64 = 1023 + 3;

/// The histogram bin of `x ≥ 0` (or NaN): 256 per octave from 2⁻⁴⁰ to 2⁴
/// (the exponent and the top 8 bits of the mantissa), one below, one above;
/// increasing with `x` in [`f64::total_cmp`] order.
#[inline]
fn abs_bin(x: f64) -> usize {
    let bits = x.to_bits() & !(1 << 63);
    let exp = bits >> 52;
    if exp < ABS_BIN_BOTTOM {
        0
    } else if exp > ABS_BIN_TOP {
        ABS_BINS - 1
    } else {
        1 + (((exp - ABS_BIN_BOTTOM) << 8) | ((bits >> 44) & 0xFF)) as usize
    }
}

/// The computation [`stats_of_sets`] replaced (the sums, then radix
/// selection whose first pass also sums the deviations), kept for the tests.
#[cfg(test)]
fn stats_of_sets_radix(sets: usize, pass: &mut SetPass<'_>) -> Vec<Option<Stats>> {
    let mut sums = vec![Moments::default(); sets];
    pass(&mut |s, e| sums[s].add(e));
    let means: Vec<f64> = sums.iter().map(Moments::mean).collect();
    let ranks: Vec<Option<u64>> = sums.iter().map(Moments::p95_rank).collect();
    let counts: Vec<u64> = sums.iter().map(|a| a.n).collect();
    // The deviations are summed in the selection's first pass (which needs
    // only the counts), in the same order as a pass of their own would.
    let mut deviations = true;
    let p95 = select_ranks(&ranks, &counts, &mut |add| {
        if std::mem::take(&mut deviations) {
            pass(&mut |s, e| {
                sums[s].dev_sq += (e - means[s]) * (e - means[s]);
                add(s, e.abs());
            })
        } else {
            pass(&mut |s, e| add(s, e.abs()))
        }
    });
    if deviations {
        // No selection pass ran (every set empty).
        pass(&mut |s, e| sums[s].dev_sq += (e - means[s]) * (e - means[s]));
    }
    sums.iter().zip(p95).map(|(a, p95)| a.stats(p95)).collect()
}

/// `f64` → a `u64` in [`f64::total_cmp`] order.
fn order_key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | (1 << 63)
    }
}

fn from_order_key(k: u64) -> f64 {
    f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
}

/// Values of one set collected in memory once the candidates are this few.
const COLLECT_MAX: u64 = 1 << 17;

/// The `rank`-th smallest (from 0, in [`f64::total_cmp`] order) of the
/// `count` values that `pass` yields, in a few passes and bounded memory.
fn select_rank(rank: u64, count: u64, pass: &mut Pass<'_>) -> Option<f64> {
    select_ranks(&[Some(rank)], &[count], &mut |add| pass(&mut |x| add(0, x)))
        .into_iter()
        .next()
        .flatten()
}

/// [`select_rank`] for several sets at once (`None` ranks are skipped):
/// radix selection on 16 bits of the order key per pass, then, once a set's
/// candidates are at most [`COLLECT_MAX`], they are collected and selected.
fn select_ranks(ranks: &[Option<u64>], counts: &[u64], pass: &mut SetPass<'_>) -> Vec<Option<f64>> {
    enum Mode {
        Done(Option<f64>),
        Histogram(Vec<u32>),
        Collect(Vec<f64>),
    }
    struct Sel {
        rank: u64,
        left: u64,
        prefix: u64,
        bits: u32,
        mode: Mode,
    }
    let mut sels: Vec<Sel> = ranks
        .iter()
        .zip(counts)
        .map(|(r, &c)| Sel {
            rank: r.unwrap_or(0),
            left: c,
            prefix: 0,
            bits: 0,
            mode: match r {
                Some(r) if *r < c => Mode::Histogram(Vec::new()),
                _ => Mode::Done(None),
            },
        })
        .collect();
    loop {
        let mut active = false;
        for s in sels.iter_mut() {
            if matches!(s.mode, Mode::Done(_)) {
                continue;
            }
            active = true;
            s.mode = if s.left <= COLLECT_MAX {
                Mode::Collect(Vec::with_capacity(s.left as usize))
            } else {
                Mode::Histogram(vec![0; 1 << 16])
            };
        }
        if !active {
            break;
        }
        pass(&mut |i, x| {
            let s = &mut sels[i];
            let k = order_key(x);
            if s.bits > 0 && k >> (64 - s.bits) != s.prefix {
                return;
            }
            match &mut s.mode {
                Mode::Collect(v) => v.push(x),
                Mode::Histogram(h) => h[((k >> (48 - s.bits)) & 0xFFFF) as usize] += 1,
                Mode::Done(_) => {}
            }
        });
        for s in sels.iter_mut() {
            let mode = std::mem::replace(&mut s.mode, Mode::Done(None));
            s.mode = match mode {
                Mode::Collect(mut v) => {
                    let r = s.rank as usize;
                    if r < v.len() {
                        let (_, x, _) = v.select_nth_unstable_by(r, f64::total_cmp);
                        Mode::Done(Some(*x))
                    } else {
                        Mode::Done(None)
                    }
                }
                Mode::Histogram(h) => {
                    let mut before = 0u64;
                    let mut found = None;
                    for (bucket, &c) in h.iter().enumerate() {
                        if before + u64::from(c) > s.rank {
                            found = Some((bucket as u64, u64::from(c)));
                            break;
                        }
                        before += u64::from(c);
                    }
                    match found {
                        None => Mode::Done(None),
                        Some((bucket, c)) => {
                            s.prefix = (s.prefix << 16) | bucket;
                            s.bits += 16;
                            s.rank -= before;
                            s.left = c;
                            if s.bits == 64 {
                                Mode::Done(Some(from_order_key(s.prefix)))
                            } else {
                                Mode::Histogram(Vec::new())
                            }
                        }
                    }
                }
                done => done,
            };
        }
    }
    sels.into_iter()
        .map(|s| match s.mode {
            Mode::Done(x) => x,
            _ => None,
        })
        .collect()
}

/// The low-pass cutoff to use: `--lowpass-hz` when given, else
/// [`DEFAULT_LOWPASS_HZ`]; it must lie below half the sample rate of
/// `input`. The error names the flag only when it was given; for the default
/// it says what is wrong with the input.
pub fn check_lowpass(
    given: Option<f64>,
    fs_hz: Option<f64>,
    input: &str,
) -> Result<f64, crate::error::UsageError> {
    use crate::text::num;
    let hz = given.unwrap_or(DEFAULT_LOWPASS_HZ);
    // Within rounding of half the rate counts as at it: a 10 Hz CSV's
    // median step is 0.09999999999999998 s.
    match fs_hz {
        Some(fs) if hz >= fs / 2.0 * (1.0 - 1e-9) => {
            Err(crate::error::UsageError::new(match given {
                Some(_) => format!(
                    "--lowpass-hz {}: must be below half the sample rate of {input} ({} Hz)",
                    num(hz),
                    num(fs / 2.0)
                ),
                None => format!(
                    "{input} is sampled at {} Hz, too slowly for the default {} Hz zero-phase \
                 low-pass (it needs more than {} Hz): give --lowpass-hz below {} Hz",
                    num(fs),
                    num(hz),
                    num(2.0 * hz),
                    num(fs / 2.0)
                ),
            }))
        }
        _ => Ok(hz),
    }
}

/// Sample rate from the median interval, Hz; `None` with fewer than 2
/// samples: the definition [`SampleStore::sample_rate_hz`] is held to.
#[cfg(test)]
fn sample_rate_hz(t: &[f64]) -> Option<f64> {
    if t.len() < 2 {
        return None;
    }
    let mut dt: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    dt.sort_by(f64::total_cmp);
    let med = dt[dt.len() / 2];
    (med > 0.0 && med.is_finite()).then(|| 1.0 / med)
}

/// Cubic Hermite interpolation of `(t, y)` at `x`, slopes by central
/// differences. `None` outside `[t0, t_last]` or, with `valid`, when either
/// bracketing sample is not valid.
pub fn interp_hermite(t: &[f64], y: &[f64], x: f64, valid: Option<&[bool]>) -> Option<f64> {
    let n = t.len();
    if n < 2 || !(x >= t[0] && x <= t[n - 1]) {
        return None;
    }
    // Index j with t[j] <= x < t[j+1].
    let j = match t.binary_search_by(|v| v.total_cmp(&x)) {
        Ok(j) => j.min(n - 2),
        Err(j) => j.saturating_sub(1).min(n - 2),
    };
    if let Some(v) = valid {
        if !(v[j] && v[j + 1]) {
            return None;
        }
    }
    let h = t[j + 1] - t[j];
    let slope = |k: usize| -> f64 {
        let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
        (y[b] - y[a]) / (t[b] - t[a])
    };
    let (m0, m1) = (slope(j) * h, slope(j + 1) * h);
    let s = (x - t[j]) / h;
    let (s2, s3) = (s * s, s * s * s);
    Some(
        (2.0 * s3 - 3.0 * s2 + 1.0) * y[j]
            + (s3 - 2.0 * s2 + s) * m0
            + (-2.0 * s3 + 3.0 * s2) * y[j + 1]
            + (s3 - s2) * m1,
    )
}

/// The delay `d` (s) minimising the variance of `est(t) − ref(t − d)` over the
/// used samples at least `max_delay_s` from either end, both low-passed.
/// `None` when there is too little motion (reference std below 1 mrad) or
/// too few samples.
///
/// The cost is the one the exhaustive search ([`estimate_delay_exhaustive`],
/// kept for the tests) minimises, found in a handful of passes instead of
/// about thirty, each pass costing every delay it tries at once:
/// 1. the reference's spread, and the one-sample grid over `±max_delay_s`
///    costed on every [`decimation`]-th sample only (the series are
///    low-passed far below the sample rate, so the decimated cost has the
///    same shape);
/// 2. the grid steps within [`LOCAL_STEPS`] of that best, on every sample:
///    the best grid step of the full cost;
/// 3. the bracket of one step either side, [`BRACKET_POINTS`] evenly spaced
///    delays a pass, narrowed to the two spacings around the best until it is
///    under [`DELAY_TOLERANCE_S`] wide; the answer is the vertex of the
///    parabola through the last pass's best and its neighbours.
///
/// About 55 costs a sample instead of about 230, in 7 passes instead of 28
/// at 2 kHz; on simulated runs it agrees with the exhaustive search to a few
/// nanoseconds (tests below, docs/benchmarks.md).
fn estimate_delay(series: &Series<'_>, fs_hz: f64, max_delay_s: f64) -> Option<f64> {
    let store = series.store;
    let n = store.len();
    if n < 2 {
        return None;
    }
    let ts = (store.t_first(), store.t_last());
    let (t0, t1) = (ts.0 + max_delay_s, ts.1 - max_delay_s);
    let in_range = Bits::from_fn(n, |i| {
        let t = store.t_s(i);
        store.used(i) && t >= t0 && t <= t1
    });
    let step = 1.0 / fs_hz;
    let steps = (max_delay_s / step).floor() as i64;
    let grid: Vec<f64> = (-steps..=steps).map(|k| k as f64 * step).collect();
    let every = decimation(fs_hz, series.cutoff_hz);
    // Pass 1: spread (Welford) and the decimated grid, side by side.
    let ((count, m2), coarse) = rayon::join(
        || {
            let (mut count, mut mean, mut m2) = (0usize, 0.0f64, 0.0f64);
            for i in in_range.iter() {
                let r = series.reference[i];
                count += 1;
                let d = r - mean;
                mean += d / count as f64;
                m2 += d * (r - mean);
            }
            (count, m2)
        },
        || delay_sums(series, &in_range.every(every), &grid),
    );
    if count < 10 {
        return None;
    }
    if (m2 / count as f64).sqrt() < 1e-3 {
        return None;
    }
    let best_of = |delays: &[f64], acc: &[(f64, f64, f64)]| {
        let mut best = (0usize, f64::INFINITY);
        for (c, _) in delays.iter().enumerate() {
            let cost = delay_variance(acc[c]);
            if cost < best.1 {
                best = (c, cost);
            }
        }
        best.0
    };
    let k0 = best_of(&grid, &coarse) as i64 - steps;
    // Pass 2: the full cost on the grid steps near the decimated best.
    let local: Vec<f64> = (k0 - LOCAL_STEPS..=k0 + LOCAL_STEPS)
        .filter(|k| k.abs() <= steps)
        .map(|k| k as f64 * step)
        .collect();
    let full = delay_sums(series, &in_range, &local);
    let best_d = local[best_of(&local, &full)];
    // Passes 3…: narrow the bracket one step either side.
    let (mut a, mut b) = (
        (best_d - step).max(-max_delay_s),
        (best_d + step).min(max_delay_s),
    );
    loop {
        let h = (b - a) / (BRACKET_POINTS + 1) as f64;
        let probes: Vec<f64> = (1..=BRACKET_POINTS).map(|j| a + j as f64 * h).collect();
        let acc = delay_sums(series, &in_range, &probes);
        let m = best_of(&probes, &acc);
        if 2.0 * h <= DELAY_TOLERANCE_S {
            // The vertex of the parabola through the best and its neighbours
            // (the cost is smooth at this scale), inside their bracket.
            let d = probes[m];
            if m == 0 || m + 1 == probes.len() {
                return Some(d);
            }
            let [c0, c1, c2] = [m - 1, m, m + 1].map(|k| delay_variance(acc[k]));
            let den = c0 - 2.0 * c1 + c2;
            let shift = if den > 0.0 {
                0.5 * h * (c0 - c2) / den
            } else {
                0.0
            };
            return Some(d + shift.clamp(-h, h));
        }
        (a, b) = ((probes[m] - h).max(a), (probes[m] + h).min(b));
    }
}

/// A set of sample indices as a bitmap (an eighth of a byte a sample).
struct Bits {
    words: Vec<u64>,
}

impl Bits {
    /// The indices `0..n` for which `keep` holds.
    fn from_fn(n: usize, keep: impl Fn(usize) -> bool) -> Self {
        let mut words = vec![0u64; n.div_ceil(64)];
        for (w, word) in words.iter_mut().enumerate() {
            let base = w * 64;
            for b in 0..(n - base).min(64) {
                *word |= u64::from(keep(base + b)) << b;
            }
        }
        Self { words }
    }

    /// The first, the `every + 1`-th, … of the indices.
    fn every(&self, every: usize) -> Self {
        let mut words = vec![0u64; self.words.len()];
        for i in self.iter().step_by(every.max(1)) {
            words[i / 64] |= 1 << (i % 64);
        }
        Self { words }
    }

    /// The indices in `b0..b1`, in increasing order (`b0` a multiple of 64).
    fn iter_within(&self, b0: usize, b1: usize) -> BitsIter<'_> {
        let words =
            &self.words[(b0 / 64).min(self.words.len())..b1.div_ceil(64).min(self.words.len())];
        BitsIter {
            words,
            w: 0,
            word: words.first().copied().unwrap_or(0),
            base: b0 / 64 * 64,
        }
    }

    /// The indices, in increasing order.
    fn iter(&self) -> BitsIter<'_> {
        BitsIter {
            words: &self.words,
            w: 0,
            word: self.words.first().copied().unwrap_or(0),
            base: 0,
        }
    }
}

/// [`Bits::iter`].
struct BitsIter<'a> {
    words: &'a [u64],
    /// The index of `word`.
    w: usize,
    /// What is left of word `w`.
    word: u64,
    /// The index of bit 0 of word 0.
    base: usize,
}

impl Iterator for BitsIter<'_> {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        while self.word == 0 {
            self.w += 1;
            self.word = *self.words.get(self.w)?;
        }
        let i = self.base + self.w * 64 + self.word.trailing_zeros() as usize;
        self.word &= self.word - 1;
        Some(i)
    }
}

/// For each delay in `delays`, the sums `(Σx, Σx², n)` of
/// `x = est(t) − ref(t − d)` (both low-passed) over the samples of
/// `in_range`, each in sample order: what [`delay_costs_where`] sums, bit
/// for bit. The delays are costed a few at a time ([`SWEEP_DELAYS`], their
/// sums in registers), in blocks of [`SWEEP_BLOCK`] samples that stay in
/// the cache while every group of delays passes over them; the groups are
/// shared between two threads. Each sum is one thread's, in sample order,
/// so the result does not depend on how many threads there are.
fn delay_sums(series: &Series<'_>, in_range: &Bits, delays: &[f64]) -> Vec<Acc> {
    use rayon::prelude::*;
    let k = delays.len();
    if k == 0 {
        return Vec::new();
    }
    // An even number of groups (for two cores), of at most SWEEP_DELAYS.
    let groups = k.div_ceil(SWEEP_DELAYS).next_multiple_of(2).min(k);
    let parts: Vec<&[f64]> = (0..groups)
        .map(|c| &delays[c * k / groups..(c + 1) * k / groups])
        .collect();
    let n = series.store.len();
    parts
        .par_chunks(groups.div_ceil(2))
        .map(|mine| {
            let mut sweeps: Vec<Sweep> = mine.iter().map(|d| Sweep::new(series, d)).collect();
            for b0 in (0..n).step_by(SWEEP_BLOCK) {
                let b1 = (b0 + SWEEP_BLOCK).min(n);
                for sweep in &mut sweeps {
                    sweep.run(series, in_range, b0, b1);
                }
            }
            sweeps.iter().flat_map(Sweep::sums).collect::<Vec<Acc>>()
        })
        .flatten_iter()
        .collect()
}

/// Delays costed together in one sweep of [`delay_sums`].
const SWEEP_DELAYS: usize = 4;
/// Samples a block of [`delay_sums`] (a multiple of 64).
const SWEEP_BLOCK: usize = 1 << 13;

/// `(Σx, Σx², n)` of a delay's differences.
type Acc = (f64, f64, f64);

/// The sums of up to [`SWEEP_DELAYS`] delays, carried from block to block.
struct Sweep<'d> {
    delays: &'d [f64],
    taps: [Option<Taps>; SWEEP_DELAYS],
    acc: [Acc; SWEEP_DELAYS],
    hints: [usize; SWEEP_DELAYS],
    /// Samples every delay counted on the fast path (the counts are exact
    /// integers in f64, so adding them at the end is the same as one by one).
    fast: u64,
    /// Where every delay's four taps lie inside the series on a grid
    /// without a gap: `j = i − a − 1` in `1..n − 2`, i.e. `i` in
    /// `a + 2..n + a − 1`.
    lo: i64,
    hi: i64,
}

impl<'d> Sweep<'d> {
    fn new(series: &Series<'_>, delays: &'d [f64]) -> Self {
        let n = series.store.len() as i64;
        let taps: [Option<Taps>; SWEEP_DELAYS] = std::array::from_fn(|c| {
            let u = series.uniform?;
            delays.get(c).map(|&d| Taps::new(d, u))
        });
        let (mut lo, mut hi) = (0i64, 0i64);
        if series.uniform.is_some_and(|u| u.everywhere) {
            (lo, hi) = (i64::MIN, i64::MAX);
            for t in &taps[..delays.len()] {
                let a = t.map_or(0, |t| t.a);
                lo = lo.max(a.saturating_add(2));
                hi = hi.min(n.saturating_add(a).saturating_sub(1));
            }
        }
        Self {
            delays,
            taps,
            acc: [(0.0, 0.0, 0.0); SWEEP_DELAYS],
            hints: [0; SWEEP_DELAYS],
            fast: 0,
            lo,
            hi,
        }
    }

    /// Adds the samples of `in_range` in `b0..b1`.
    fn run(&mut self, series: &Series<'_>, in_range: &Bits, b0: usize, b1: usize) {
        match self.delays.len() {
            1 => self.run_k::<1>(series, in_range, b0, b1),
            2 => self.run_k::<2>(series, in_range, b0, b1),
            3 => self.run_k::<3>(series, in_range, b0, b1),
            _ => self.run_k::<SWEEP_DELAYS>(series, in_range, b0, b1),
        }
    }

    fn run_k<const K: usize>(
        &mut self,
        series: &Series<'_>,
        in_range: &Bits,
        b0: usize,
        b1: usize,
    ) {
        let store = series.store;
        let (est, y) = (&series.est[..], &series.reference[..]);
        let d: [f64; K] = std::array::from_fn(|c| self.delays[c]);
        let a: [i64; K] = std::array::from_fn(|c| self.taps[c].map_or(0, |t| t.a));
        let w: [[f64; 4]; K] = std::array::from_fn(|c| self.taps[c].map_or([0.0; 4], |t| t.w));
        let mut acc: [Acc; K] = std::array::from_fn(|c| self.acc[c]);
        let mut hints: [usize; K] = std::array::from_fn(|c| self.hints[c]);
        let (lo, hi) = (self.lo, self.hi);
        let mut fast = 0u64;
        for i in in_range.iter_within(b0, b1) {
            let e = est[i];
            if (i as i64) >= lo && (i as i64) < hi {
                fast += 1;
                for c in 0..K {
                    let j = (i as i64 - a[c] - 1) as usize;
                    let (w, y) = (&w[c], &y[j - 1..j + 3]);
                    let ri = w[0] * y[0] + w[1] * y[1] + w[2] * y[2] + w[3] * y[3];
                    let x = e - ri;
                    acc[c].0 += x;
                    acc[c].1 += x * x;
                }
            } else {
                let t = store.t_s(i);
                for c in 0..K {
                    if let Some(ri) = series.reference_at(
                        self.taps[c].as_ref(),
                        i,
                        t - d[c],
                        &mut hints[c],
                        false,
                    ) {
                        let x = e - ri;
                        acc[c].0 += x;
                        acc[c].1 += x * x;
                        acc[c].2 += 1.0;
                    }
                }
            }
        }
        self.acc[..K].copy_from_slice(&acc);
        self.hints[..K].copy_from_slice(&hints);
        self.fast += fast;
    }

    /// The sums of each delay.
    fn sums(&self) -> Vec<Acc> {
        self.acc[..self.delays.len()]
            .iter()
            .map(|&(s, s2, k)| (s, s2, k + self.fast as f64))
            .collect()
    }
}

/// Grid steps either side of the decimated best costed on every sample.
const LOCAL_STEPS: i64 = 4;
/// Delays costed per pass while the bracket narrows (each pass narrows it
/// by `(BRACKET_POINTS + 1) / 2`).
const BRACKET_POINTS: usize = 7;
/// Width of the last bracket, s, before the parabola's vertex is taken.
const DELAY_TOLERANCE_S: f64 = 1e-6;

/// Every how many in-range samples the coarse grid is costed on: a decimated
/// rate still twenty times the low-pass cutoff (1 when there is no cutoff).
fn decimation(fs_hz: f64, cutoff_hz: Option<f64>) -> usize {
    match cutoff_hz {
        Some(fc) if fc > 0.0 => ((fs_hz / (20.0 * fc)).floor() as usize).clamp(1, 64),
        _ => 1,
    }
}

/// The variance of the differences summed in `(Σx, Σx², n)`.
fn delay_variance((s, s2, k): (f64, f64, f64)) -> f64 {
    if k < 1.0 {
        f64::INFINITY
    } else {
        s2 / k - (s / k) * (s / k)
    }
}

/// The search issue 8 shipped: the whole one-sample grid on every sample,
/// then golden section, one pass per cost; the reference the tests hold
/// [`estimate_delay`] to.
///
/// The delay `d` (s) minimising the variance of `est(t) − ref(t − d)` over the
/// used samples at least `max_delay_s` from either end, both low-passed.
/// `None` when there is too little motion (reference std below 1 mrad) or
/// too few samples. Each cost is one pass over the store: the grid of
/// one-sample steps in one pass together, then golden-section refinement.
#[cfg(test)]
fn estimate_delay_exhaustive(series: &Series<'_>, fs_hz: f64, max_delay_s: f64) -> Option<f64> {
    let store = series.store;
    let n = store.len();
    if n < 2 {
        return None;
    }
    let ts = (store.t_first(), store.t_last());
    let (t0, t1) = (ts.0 + max_delay_s, ts.1 - max_delay_s);
    let in_range = |i: usize| {
        let t = store.t_s(i);
        store.used(i) && t >= t0 && t <= t1
    };
    // The reference's spread over those samples.
    let (mut count, mut sum) = (0usize, 0.0);
    for (i, &r) in series.reference.iter().enumerate() {
        if in_range(i) {
            count += 1;
            sum += r;
        }
    }
    if count < 10 {
        return None;
    }
    let mean = sum / count as f64;
    let step = 1.0 / fs_hz;
    let steps = (max_delay_s / step).floor() as i64;
    let candidates: Vec<f64> = (-steps..=steps).map(|k| k as f64 * step).collect();
    let variance = |(s, s2, k): (f64, f64, f64)| {
        if k < 1.0 {
            f64::INFINITY
        } else {
            s2 / k - (s / k) * (s / k)
        }
    };
    // Costs of every candidate in one pass (each accumulated in sample
    // order, as a pass per candidate would), with the spread.
    let mut dev_sq = 0.0;
    let acc = delay_costs(series, &in_range, &candidates, &mut |r| {
        dev_sq += (r - mean) * (r - mean);
    });
    let sd = (dev_sq / count as f64).sqrt();
    if sd < 1e-3 {
        return None;
    }
    let (mut best_d, mut best_c) = (0.0, f64::INFINITY);
    for (c, &d) in candidates.iter().enumerate() {
        let cost = variance(acc[c]);
        if cost < best_c {
            best_c = cost;
            best_d = d;
        }
    }
    let cost = |d: f64| -> f64 { variance(delay_costs(series, &in_range, &[d], &mut |_| {})[0]) };
    // Golden-section refinement within one grid step either side.
    Some(estimator::search::golden_section_min(
        cost,
        (best_d - step).max(-max_delay_s),
        (best_d + step).min(max_delay_s),
        1e-8,
    ))
}

/// One pass: for each delay in `delays`, the sums `(Σx, Σx², n)` of
/// `x = est(t) − ref(t − d)` (both low-passed) over the samples `in_range`
/// keeps, in sample order; `each` sees the reference at each such sample.
/// (The computation [`delay_sums`] replaced, kept for the tests.)
#[cfg(test)]
fn delay_costs(
    series: &Series<'_>,
    in_range: &dyn Fn(usize) -> bool,
    delays: &[f64],
    each: &mut dyn FnMut(f64),
) -> Vec<(f64, f64, f64)> {
    delay_costs_where(series, in_range, delays, each, &mut || true)
}

/// [`delay_costs`] summing only over the in-range samples `take` accepts
/// (called once per in-range sample, in order); `each` still sees them all.
#[cfg(test)]
fn delay_costs_where(
    series: &Series<'_>,
    in_range: &dyn Fn(usize) -> bool,
    delays: &[f64],
    each: &mut dyn FnMut(f64),
    take: &mut dyn FnMut() -> bool,
) -> Vec<(f64, f64, f64)> {
    let mut acc = vec![(0.0f64, 0.0f64, 0.0f64); delays.len()];
    let mut hints = vec![0usize; delays.len()];
    let taps: Vec<Option<Taps>> = delays
        .iter()
        .map(|&d| series.uniform.map(|u| Taps::new(d, u)))
        .collect();
    for i in 0..series.store.len() {
        if !in_range(i) {
            continue;
        }
        let (e, r) = (series.est[i], series.reference[i]);
        each(r);
        if !take() {
            continue;
        }
        let t = series.store.t_s(i);
        for (c, &d) in delays.iter().enumerate() {
            if let Some(ri) = series.reference_at(taps[c].as_ref(), i, t - d, &mut hints[c], false)
            {
                let x = e - ri;
                acc[c].0 += x;
                acc[c].1 += x * x;
                acc[c].2 += 1.0;
            }
        }
    }
    acc
}

/// The low-passed estimate and reference of every sample (computed once
/// per validation), the unfiltered unwrapped reference, and what
/// interpolating them needs.
#[derive(Debug, Clone)]
struct Series<'a> {
    store: &'a SampleStore,
    /// The estimate, low-passed.
    est: Vec<f64>,
    /// The reference, low-passed.
    reference: Vec<f64>,
    /// The reference unwrapped and bridged (not filtered).
    ref_unwrapped: Vec<f64>,
    cutoff_hz: Option<f64>,
    /// The nominal sample step when the times are those of a grid
    /// ([`SampleStore::uniform_step`]): interpolation at a fixed delay is
    /// then a four-tap filter wherever the neighbours are evenly spaced.
    uniform: Option<Uniform>,
}

impl Series<'_> {
    /// The low-passed reference at `x` = `t(i) − d`, by [`hermite`]: with
    /// `taps` (the delay's weights on a uniform grid) from the four samples
    /// around `i − a − 1` when they are evenly spaced, else by locating `x`
    /// from `hint`.
    #[inline]
    fn reference_at(
        &self,
        taps: Option<&Taps>,
        i: usize,
        x: f64,
        hint: &mut usize,
        check_valid: bool,
    ) -> Option<f64> {
        if let Some(k) = taps {
            if let Some(j) = k.bracket(self.store, i) {
                if check_valid
                    && !(self.store.reference_valid(j) && self.store.reference_valid(j + 1))
                {
                    return None;
                }
                let y = |m: usize| self.reference[m];
                return Some(
                    k.w[0] * y(j - 1) + k.w[1] * y(j) + k.w[2] * y(j + 1) + k.w[3] * y(j + 2),
                );
            }
        }
        let ts = (self.store.t_first(), self.store.t_last());
        hermite(
            self.store,
            ts,
            &mut |m| self.reference[m],
            x,
            hint,
            check_valid,
        )
    }

    /// The same series without the uniform-grid shortcut (tests compare
    /// the two).
    #[cfg(test)]
    fn general(&self) -> Self {
        Self {
            uniform: None,
            ..self.clone()
        }
    }
}

/// A grid's nominal step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Uniform {
    /// Step, s.
    h: f64,
    /// Step, µs, when the store keeps integer µs.
    us: Option<u64>,
    /// Every interval is one step (no sample lost).
    everywhere: bool,
}

/// [`hermite`] at a fixed delay `d` on a uniform grid of step `h`: with
/// `d = (a + φ)·h`, `0 ≤ φ < 1`, the point `t(i) − d` lies in
/// `(t(i−a−1), t(i−a)]` at `s = 1 − φ`, and the cubic Hermite of central-
/// difference slopes is `w·y[i−a−2 … i−a+1]`.
#[derive(Debug, Clone, Copy)]
struct Taps {
    a: i64,
    w: [f64; 4],
    uniform: Uniform,
}

impl Taps {
    fn new(d: f64, uniform: Uniform) -> Self {
        let f = d / uniform.h;
        let a = f.floor();
        let s = 1.0 - (f - a);
        let (s2, s3) = (s * s, s * s * s);
        let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
        let h10 = s3 - 2.0 * s2 + s;
        let h01 = -2.0 * s3 + 3.0 * s2;
        let h11 = s3 - s2;
        Self {
            a: a as i64,
            w: [-0.5 * h10, h00 - 0.5 * h11, h01 + 0.5 * h10, 0.5 * h11],
            uniform,
        }
    }

    /// `j = i − a − 1` when samples `j − 1 … j + 2` exist and they and `i`
    /// sit on the uniform grid (else the general interpolation is used).
    #[inline]
    fn bracket(&self, store: &SampleStore, i: usize) -> Option<usize> {
        let j = i as i64 - self.a - 1;
        if j < 1 || j + 2 >= store.len() as i64 {
            return None;
        }
        let j = j as usize;
        if self.uniform.everywhere {
            return Some(j);
        }
        let steps = (self.a + 1).unsigned_abs();
        let (lo, hi) = if j <= i { (j, i) } else { (i, j) };
        (store.spans(j - 1, j + 2, 3, self.uniform) && store.spans(lo, hi, steps, self.uniform))
            .then_some(j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use estimator::Invalid;

    fn valid(psi: f64) -> KneeEstimate {
        KneeEstimate {
            psi_rad: psi,
            theta1_rad: 0.0,
            theta2_rad: psi,
            knee_upper_mps2: [0.0, 9.8],
            knee_lower_mps2: [0.0, 9.8],
            hip_specific_force_mps2: 9.8,
            invalid: None,
        }
    }

    #[test]
    fn wrap_is_wrap_pi_bit_for_bit() {
        let w = noise(20_000, 7);
        let special = [
            0.0,
            -0.0,
            PI,
            -PI,
            TAU,
            -TAU,
            3.0 * PI,
            1e-300,
            -1e-300,
            f64::NAN,
        ];
        for a in w.iter().map(|x| x * 8.0).chain(special) {
            assert_eq!(wrap(a).to_bits(), wrap_pi(a).to_bits(), "{a}");
        }
    }

    #[test]
    fn stats_by_hand() {
        let s = Stats::of(&[1.0, -1.0, 3.0, -3.0]).unwrap();
        assert_eq!(s.mean, 0.0);
        assert!((s.rms - 5f64.sqrt()).abs() < 1e-15);
        assert!((s.std - 5f64.sqrt()).abs() < 1e-15);
        assert_eq!(s.max_abs, 3.0);
        assert_eq!(s.p95_abs, 3.0);
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(Stats::of(&v).unwrap().p95_abs, 95.0);
        assert!(Stats::of(&[]).is_none());
    }

    #[test]
    fn finds_a_known_delay_and_removes_its_error() {
        // Reference a 1.3 Hz sine; the estimate is the same sine 5.63 ms late.
        let fs = 500.0;
        let d_true = 0.00563;
        let t: Vec<f64> = (0..10_000).map(|i| i as f64 / fs).collect();
        let f = |x: f64| 0.6 * (2.0 * std::f64::consts::PI * 1.3 * x).sin();
        let est: Vec<KneeEstimate> = t.iter().map(|&x| valid(f(x - d_true))).collect();
        let reference: Vec<Option<f64>> = t.iter().map(|&x| Some(f(x))).collect();
        let interior = Phase {
            name: "interior".into(),
            start_s: 2.0,
            end_s: Some(18.0),
        };
        let v = validate(
            &t,
            &est,
            &reference,
            &[interior],
            &ValidationOptions::default(),
        );
        let d = v.aligned.delay_s.unwrap();
        assert!((d - d_true).abs() < 1e-5, "delay {d}");
        // Unaligned rms ≈ amplitude·ω·d/√2; aligned orders of magnitude smaller.
        let want = 0.6 * 2.0 * std::f64::consts::PI * 1.3 * d_true / 2f64.sqrt();
        let raw = v.raw.unwrap().rms;
        assert!((raw - want).abs() < 0.02 * want, "{raw} vs {want}");
        let (ar, al) = (v.aligned.raw.unwrap().rms, v.aligned.lowpass.unwrap().rms);
        assert!(ar < 1e-3 * want, "aligned raw {ar}, unaligned {want}");
        // Over the whole run the zero-phase filter's edge transients differ
        // between a signal and its shifted copy; away from the edges the
        // aligned low-passed error vanishes too.
        assert!(al < 5e-3 * want, "aligned low-pass {al}, unaligned {want}");
        let inner = v.phases["interior"].aligned.lowpass.unwrap().rms;
        assert!(inner < 1e-3 * want, "interior aligned low-pass {inner}");
    }

    #[test]
    fn fast_delay_search_agrees_with_the_exhaustive_one() {
        // Swings of several frequencies, delays and noise levels, with and
        // without lost samples: the bracketed search finds the delay the
        // exhaustive grid + golden section finds, to well within 1 µs.
        let cases = [
            (500.0, 0.00563, 1.3, 0.0, 0usize),
            (2000.0, 0.00562, 0.9, 2e-3, 0),
            (2000.0, -0.0131, 1.7, 5e-3, 37),
            (1000.0, 0.0004, 0.6, 1e-2, 11),
            (250.0, 0.0313, 2.1, 3e-3, 0),
        ];
        for (seed, &(fs, d_true, hz, noise_rad, drop_every)) in cases.iter().enumerate() {
            let n = (20.0 * fs) as usize;
            let w = noise(2 * n, seed as u64 + 1);
            let f = |x: f64| 0.6 * (2.0 * std::f64::consts::PI * hz * x).sin();
            let mut store = SampleStore::radians();
            for i in 0..n {
                if drop_every > 0 && i % drop_every == 5 {
                    continue;
                }
                let t = i as f64 / fs;
                store.push(
                    t,
                    Some(f(t - d_true) + noise_rad * w[i]),
                    Some(f(t) + noise_rad * w[n + i]),
                );
            }
            let opts = ValidationOptions::default();
            let fs_hz = store.sample_rate_hz().unwrap();
            let streams = Streams::new(&store, Some(fs_hz), &opts);
            let series = streams.series().unwrap();
            assert!(series.uniform.is_some(), "case {seed}: a grid");
            let fast = estimate_delay(&series, fs_hz, opts.max_delay_s).unwrap();
            // The reference: the exhaustive search, interpolating every
            // sample by locating it (no four-tap shortcut).
            let general = series.general();
            let slow = estimate_delay_exhaustive(&general, fs_hz, opts.max_delay_s).unwrap();
            assert!((fast - slow).abs() < 1e-7, "case {seed}: {fast} vs {slow}");
            let also = estimate_delay(&general, fs_hz, opts.max_delay_s).unwrap();
            assert!((fast - also).abs() < 1e-9, "case {seed}: {fast} vs {also}");
            assert!(
                (fast - d_true).abs() < 2e-4,
                "case {seed}: {fast} vs true {d_true}"
            );
        }
    }

    #[test]
    fn lost_samples_are_gaps_in_time_not_closed_up() {
        // The same delayed sine with every 37th sample missing (as a lossy
        // link leaves it): the delay and the aligned error are as without loss.
        let fs = 500.0;
        let d_true = 0.00563;
        let f = |x: f64| 0.6 * (2.0 * std::f64::consts::PI * 1.3 * x).sin();
        let t: Vec<f64> = (0..10_000)
            .filter(|i| i % 37 != 5)
            .map(|i| i as f64 / fs)
            .collect();
        let est: Vec<KneeEstimate> = t.iter().map(|&x| valid(f(x - d_true))).collect();
        let reference: Vec<Option<f64>> = t.iter().map(|&x| Some(f(x))).collect();
        let v = validate(&t, &est, &reference, &[], &ValidationOptions::default());
        let d = v.aligned.delay_s.unwrap();
        assert!((d - d_true).abs() < 1e-5, "delay {d}");
        let unaligned = 0.6 * 2.0 * std::f64::consts::PI * 1.3 * d_true / 2f64.sqrt();
        assert!(v.aligned.lowpass.unwrap().rms < 5e-3 * unaligned);
    }

    #[test]
    fn exclusions_are_counted_by_reason_and_wrap_is_used() {
        let t: Vec<f64> = (0..6).map(|i| i as f64 * 0.002).collect();
        let mut est: Vec<KneeEstimate> =
            (0..6).map(|_| valid(std::f64::consts::PI - 0.01)).collect();
        est[1].invalid = Some(Invalid::Overrange { channel: 3 });
        let mut reference: Vec<Option<f64>> = vec![Some(-std::f64::consts::PI + 0.01); 6];
        reference[2] = None;
        let v = validate(&t, &est, &reference, &[], &ValidationOptions::default());
        assert_eq!((v.samples, v.excluded, v.total), (4, 2, 6));
        assert_eq!(v.excluded_by_reason["overrange"], 1);
        assert_eq!(v.excluded_by_reason["reference_invalid"], 1);
        // π − 0.01 against −π + 0.01 is an error of −0.02, not 2π − 0.02.
        assert!((v.raw.unwrap().mean + 0.02).abs() < 1e-12);
    }

    #[test]
    fn hermite_is_exact_on_cubics_inside() {
        let t: Vec<f64> = (0..50).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = t.iter().map(|&x| 2.0 * x - 0.5).collect();
        assert!((interp_hermite(&t, &y, 1.234, None).unwrap() - (2.0 * 1.234 - 0.5)).abs() < 1e-12);
        assert!(interp_hermite(&t, &y, -0.1, None).is_none());
    }

    #[test]
    fn bridging() {
        // Values 1 and 4 with gaps around and between them: held at the
        // ends, linear between.
        let mut store = SampleStore::radians();
        for (i, v) in [None, Some(1.0), None, None, Some(4.0), None]
            .into_iter()
            .enumerate()
        {
            store.push(i as f64, v, Some(0.0));
        }
        let map = GridMap::new(&store, None);
        let got: Vec<f64> = GridSeries::new(&store, map, SampleStore::estimate_rad).collect();
        assert_eq!(got, vec![1.0, 1.0, 2.0, 3.0, 4.0, 4.0]);
        let mut none = SampleStore::radians();
        none.push(0.0, None, None);
        let map = GridMap::new(&none, None);
        assert_eq!(
            GridSeries::new(&none, map, SampleStore::estimate_rad).count(),
            0
        );
    }

    /// A deterministic pseudo-random sequence in [−1, 1).
    fn noise(n: usize, seed: u64) -> Vec<f64> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    #[test]
    fn blocked_zero_phase_is_filtfilt() {
        // Longer than a block (2^17), so interior blocks start their
        // backward pass from steady state: still filtfilt's to rounding.
        for (n, fs, fc, order) in [
            (300_000, 2000.0, 5.0, 2),
            (200_000, 500.0, 5.0, 4),
            (150_000, 100.0, 1.0, 3),
            (5_000, 500.0, 5.0, 2),
            (7, 500.0, 5.0, 2),
            (2, 500.0, 5.0, 2),
            (1, 500.0, 5.0, 2),
        ] {
            let x: Vec<f64> = noise(n, 7)
                .iter()
                .enumerate()
                .map(|(i, r)| (i as f64 * 0.01).sin() + 0.1 * r)
                .collect();
            let d = Butterworth::lowpass(order, fc, fs).unwrap();
            let want = estimator::filtfilt(&d, &x);
            let got: Vec<f64> = ZeroPhase::new(x.iter().copied(), n, d).collect();
            assert_eq!(got.len(), n);
            let worst = want
                .iter()
                .zip(&got)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if n < 1 << 17 {
                assert_eq!(got, want, "n {n}: one block is filtfilt to the bit");
            } else {
                assert!(worst < 1e-13, "n {n} fs {fs} order {order}: {worst:e}");
            }
        }
    }

    #[test]
    fn radix_selection_is_sorting() {
        // Several sets at once, one larger than COLLECT_MAX (histogram
        // passes), with negative values, zeros and repeats.
        let a = noise(400_000, 3);
        let b: Vec<f64> = noise(1000, 5).iter().map(|x| (x * 4.0).round()).collect();
        let c: Vec<f64> = vec![0.0, -0.0, 1e-300, -1e300, 5.0];
        let sets = [&a, &b, &c];
        for rank_of in [
            |n: usize| n / 2,
            |n: usize| n * 95 / 100,
            |_| 0,
            |n: usize| n - 1,
        ] {
            let ranks: Vec<Option<u64>> =
                sets.iter().map(|s| Some(rank_of(s.len()) as u64)).collect();
            let counts: Vec<u64> = sets.iter().map(|s| s.len() as u64).collect();
            let got = select_ranks(&ranks, &counts, &mut |add| {
                for (k, s) in sets.iter().enumerate() {
                    for &x in s.iter() {
                        add(k, x);
                    }
                }
            });
            for (k, s) in sets.iter().enumerate() {
                let mut sorted = s.to_vec();
                sorted.sort_by(f64::total_cmp);
                assert_eq!(
                    got[k].map(f64::to_bits),
                    Some(sorted[rank_of(s.len())].to_bits()),
                    "set {k}"
                );
            }
        }
    }

    #[test]
    fn store_keeps_times_and_references_exactly() {
        let mut store = SampleStore::resolver(Some(0.3));
        let raw = |resolver, flags| RawSample {
            seq: 0,
            board_time_us: 0,
            counts: [0; 8],
            resolver,
            flags,
        };
        store.push_raw(0, &raw(100, 0), Some(0.31));
        store.push_raw(2000, &raw(65535, acc8r_proto::flags::LOT), Some(-3.1));
        store.push_raw(u64::from(u32::MAX) + 5, &raw(40000, 0), None);
        assert_eq!(store.t_s(1), 0.002);
        assert_eq!(store.t_s(2), (u64::from(u32::MAX) + 5) as f64 * 1e-6);
        let want = crate::pipeline::reference_rad(&raw(100, 0), 0.3);
        assert_eq!(store.reference_rad(0), want);
        assert_eq!(store.reference_rad(1), None);
        assert!((store.estimate_rad(0).unwrap() - 0.31).abs() < 1e-9);
        assert!((wrap(store.estimate_rad(1).unwrap() + 3.1)).abs() < 1e-6);
        assert_eq!(store.estimate_rad(2), None);
        assert_eq!(
            (store.used(0), store.used(1), store.used(2)),
            (true, false, false)
        );
    }

    #[test]
    fn round_is_f64_round_bit_for_bit() {
        let w = noise(100_000, 11);
        let special = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            -2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            -4_503_599_627_370_497.0,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
        ];
        let scaled = w
            .iter()
            .flat_map(|&x| [x, x * 7.5, x * 1e6, x * 3e15, x * 1e-3]);
        for x in scaled.chain(special) {
            assert_eq!(round(x).to_bits(), x.round().to_bits(), "{x:e}");
        }
    }

    /// Stores of several kinds: a recording's (µs, resolver) on a uniform
    /// grid, with lost samples and with jitter; times in s, uniform and
    /// irregular. The estimate a delayed, noisy sine.
    fn stores() -> Vec<SampleStore> {
        let f = |x: f64| 0.6 * (TAU * 1.1 * x).sin() + 0.2 * (TAU * 0.37 * x).sin();
        let w = noise(200_000, 21);
        let mut out = Vec::new();
        for (drop_every, jitter_us) in [(0usize, 0u64), (53, 0), (0, 3)] {
            let mut store = SampleStore::resolver(Some(0.3));
            for (i, &wi) in w.iter().enumerate().take(60_000) {
                if drop_every > 0 && i % drop_every == 7 {
                    continue;
                }
                let t_us = i as u64 * 500 + jitter_us * (i as u64 % 5);
                let t = t_us as f64 * 1e-6;
                let counts = ((f(t) + 4.0 * PI).rem_euclid(TAU) / TAU * 65536.0) as u16;
                let raw = RawSample {
                    seq: 0,
                    board_time_us: 0,
                    counts: [0; 8],
                    resolver: counts,
                    flags: if i % 997 == 3 {
                        acc8r_proto::flags::LOT
                    } else {
                        0
                    },
                };
                let est = (i % 1201 != 9).then(|| f(t - 0.0056) + 0.3 + 1e-3 * wi);
                store.push_raw(t_us, &raw, est);
            }
            out.push(store);
        }
        for irregular in [false, true] {
            let mut store = SampleStore::radians();
            let mut t = 0.0;
            for i in 0..20_000usize {
                t += if irregular {
                    0.002 * (1.0 + 0.3 * w[i])
                } else {
                    0.002
                };
                let r = (i % 401 != 5).then(|| f(t));
                store.push(t, Some(f(t - 0.011) + 1e-3 * w[i + 1]), r);
            }
            out.push(store);
        }
        out
    }

    #[test]
    fn median_interval_is_the_radix_selections() {
        for (k, store) in stores().iter().enumerate() {
            let fast = store.median_interval().map(f64::to_bits);
            assert_eq!(
                fast,
                store.median_interval_radix().map(f64::to_bits),
                "store {k}"
            );
            assert!(fast.is_some());
        }
        // More distinct intervals than the table keeps: radix selection.
        let mut store = SampleStore::radians();
        let w = noise(5_000, 4);
        let mut t = 0.0;
        for x in &w {
            t += 1.5 + x;
            store.push(t, Some(0.0), Some(0.0));
        }
        let want = store.median_interval_radix().unwrap();
        assert_eq!(store.median_interval().unwrap().to_bits(), want.to_bits());
        assert_eq!(SampleStore::radians().median_interval(), None);
        // And the definition: the intervals sorted, the middle one.
        let mut all = stores();
        all.push(store);
        for (k, store) in all.iter().enumerate() {
            let t: Vec<f64> = (0..store.len()).map(|i| store.t_s(i)).collect();
            assert_eq!(
                store.sample_rate_hz().map(f64::to_bits),
                sample_rate_hz(&t).map(f64::to_bits),
                "store {k}"
            );
        }
    }

    #[test]
    fn delay_sums_are_the_costs_they_replaced_bit_for_bit() {
        let opts = ValidationOptions::default();
        for (k, store) in stores().iter().enumerate() {
            let fs = store.sample_rate_hz().unwrap();
            let series = Streams::new(store, Some(fs), &opts).series().unwrap();
            let (t0, t1) = (store.t_first() + 0.05, store.t_last() - 0.05);
            let in_range = |i: usize| store.used(i) && store.t_s(i) >= t0 && store.t_s(i) <= t1;
            let bits = Bits::from_fn(store.len(), in_range);
            // Near the true delay, either side of zero, and at the ends.
            let delays: Vec<f64> = [-0.05, -0.0131, -1e-4, 0.0, 0.0031, 0.0056, 0.01123, 0.05]
                .into_iter()
                .chain((0..9).map(|j| 0.0055 + j as f64 * 2.3e-5))
                .collect();
            let bits_of = |v: Vec<(f64, f64, f64)>| -> Vec<[u64; 3]> {
                v.iter()
                    .map(|a| [a.0.to_bits(), a.1.to_bits(), a.2.to_bits()])
                    .collect()
            };
            for n in [1, 2, 3, 4, 5, 7, 9, delays.len()] {
                let d = &delays[..n];
                let want = delay_costs(&series, &in_range, d, &mut |_| {});
                let got = delay_sums(&series, &bits, d);
                assert_eq!(bits_of(got), bits_of(want), "store {k}, {n} delays");
                // Decimated, as the coarse grid is costed.
                let mut kept = 0usize;
                let want = delay_costs_where(&series, &in_range, d, &mut |_| {}, &mut || {
                    kept += 1;
                    (kept - 1).is_multiple_of(20)
                });
                let got = delay_sums(&series, &bits.every(20), d);
                assert_eq!(
                    bits_of(got),
                    bits_of(want),
                    "store {k}, {n} delays, decimated"
                );
            }
        }
    }

    #[test]
    fn histogram_statistics_are_the_radix_ones_bit_for_bit() {
        let w = noise(300_000, 9);
        let sets: Vec<Vec<f64>> = vec![
            // Errors of several sizes, some tiny, some above the bins.
            w.iter().map(|x| 3e-4 * x).collect(),
            w[..50_000].iter().map(|x| 2.0 * x * x * x).collect(),
            w[..40_000].iter().map(|x| 1e-13 * x).collect(),
            w[..30_000].iter().map(|x| 40.0 * x).collect(),
            // More ties in the 95th percentile's bin than are collected.
            (0..200_000)
                .map(|i| if i % 10 == 0 { 1e-3 * w[i] } else { 0.0 })
                .collect(),
            (0..150_000)
                .map(|i| if i % 3 == 0 { -0.25 } else { 0.25 })
                .collect(),
            // More values in one bin than are collected, and more distinct
            // ones than are counted: radix selection.
            (0..140_000)
                .map(|i| 1.0 + (0.5 + 0.5 * w[i]) / 512.0)
                .collect(),
            vec![-0.0, 0.0, -0.0],
            vec![1.5],
            vec![],
        ];
        let mut pass = |add: &mut dyn FnMut(usize, f64)| {
            // Interleaved, as the selections of a run are.
            let longest = sets.iter().map(Vec::len).max().unwrap_or(0);
            for i in 0..longest {
                for (k, s) in sets.iter().enumerate() {
                    if let Some(&x) = s.get(i) {
                        add(k, x);
                    }
                }
            }
        };
        let want = stats_of_sets_radix(sets.len(), &mut pass);
        let got = stats_of_sets(sets.len(), &mut Dyn(&mut pass));
        let bits = |v: &[Option<Stats>]| -> Vec<Option<[u64; 6]>> {
            v.iter()
                .map(|s| {
                    s.map(|s| {
                        [
                            s.n as u64,
                            s.mean.to_bits(),
                            s.std.to_bits(),
                            s.rms.to_bits(),
                            s.max_abs.to_bits(),
                            s.p95_abs.to_bits(),
                        ]
                    })
                })
                .collect()
        };
        assert_eq!(bits(&got), bits(&want));
        // And both are the in-memory definition.
        // The in-memory definition (sort, sums in sample order) is held to
        // every field: the order statistics exactly, the moments to
        // rounding (summation order may differ in the last bits).
        for (k, s) in sets.iter().enumerate() {
            let of = Stats::of(s);
            assert_eq!(got[k].map(|s| s.n), of.map(|s| s.n), "set {k}");
            assert_eq!(got[k].map(|s| s.p95_abs), of.map(|s| s.p95_abs), "set {k}");
            assert_eq!(got[k].map(|s| s.max_abs), of.map(|s| s.max_abs), "set {k}");
            if let (Some(g), Some(o)) = (got[k], of) {
                for (name, a, b) in [
                    ("mean", g.mean, o.mean),
                    ("std", g.std, o.std),
                    ("rms", g.rms, o.rms),
                ] {
                    let tol = 1e-12 * o.rms.max(f64::MIN_POSITIVE);
                    assert!((a - b).abs() <= tol, "set {k} {name}: {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn figures_do_not_depend_on_the_number_of_threads() {
        let phases = [
            Phase {
                name: "a".into(),
                start_s: 0.0,
                end_s: Some(11.0),
            },
            Phase {
                name: "b".into(),
                start_s: 9.0,
                end_s: None,
            },
        ];
        let opts = ValidationOptions::default();
        for store in stores() {
            let run = || validate_store(&store, BTreeMap::new(), &phases, &opts);
            let pool = |n: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .expect("a thread pool")
            };
            let one = pool(1).install(run);
            let three = pool(3).install(run);
            assert!(one.aligned.delay_s.is_some());
            assert_eq!(format!("{one:?}"), format!("{three:?}"));
        }
    }
}
