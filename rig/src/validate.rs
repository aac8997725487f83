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
//!   `|d| ≤ max_delay_s`, first on a one-sample grid, then by golden-section
//!   search, with the reference interpolated by cubic Hermite.

use std::collections::BTreeMap;

use estimator::angle::{unwrap_in_place, wrap_pi};
use estimator::{filtfilt, Butterworth, KneeEstimate};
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
pub fn validate(
    t_s: &[f64],
    estimate: &[KneeEstimate],
    reference_rad: &[Option<f64>],
    phases: &[Phase],
    opts: &ValidationOptions,
) -> Validation {
    let n = t_s.len().min(estimate.len()).min(reference_rad.len());
    let t = &t_s[..n];
    let est: Vec<Option<f64>> = estimate[..n].iter().map(|e| e.valid_psi_rad()).collect();
    let reference = &reference_rad[..n];

    let mut excluded_by_reason = BTreeMap::new();
    let mut used = vec![false; n];
    for i in 0..n {
        match (&estimate[i].invalid, reference[i]) {
            (Some(reason), _) => {
                *excluded_by_reason
                    .entry(reason.kind().to_string())
                    .or_insert(0) += 1
            }
            (None, None) => {
                *excluded_by_reason
                    .entry("reference_invalid".to_string())
                    .or_insert(0) += 1
            }
            (None, Some(_)) => used[i] = true,
        }
    }
    let samples = used.iter().filter(|&&u| u).count();

    let raw_err: Vec<f64> = (0..n)
        .map(|i| {
            if used[i] {
                wrap_pi(est[i].unwrap_or(0.0) - reference[i].unwrap_or(0.0))
            } else {
                0.0
            }
        })
        .collect();

    // Unwrapped, bridged, filtered series, on a uniform grid of the sample
    // rate so that lost samples are gaps in time, not silently closed up.
    let fs_hz = sample_rate_hz(t);
    let grid = Grid::new(t, fs_hz);
    let est_grid = unwrapped(&grid.spread(&est));
    let ref_grid = unwrapped(&grid.spread(reference));
    let ref_uw = ref_grid.as_ref().map(|(v, b)| (grid.gather(v), *b));
    let design =
        fs_hz.and_then(|fs| Butterworth::lowpass(opts.lowpass_order, opts.lowpass_hz, fs).ok());
    let filtered = |x: &Option<(Vec<f64>, usize)>| -> Option<Vec<f64>> {
        let ((x, _), d) = (x.as_ref()?, design.as_ref()?);
        Some(grid.gather(&filtfilt(d, x)))
    };
    let est_lp = filtered(&est_grid);
    let ref_lp = filtered(&ref_grid);
    let lp_err: Option<Vec<f64>> = match (&est_lp, &ref_lp) {
        (Some(e), Some(r)) => Some((0..n).map(|i| wrap_pi(e[i] - r[i])).collect()),
        _ => None,
    };

    // Delay.
    let delay_s = match (&est_lp, &ref_lp, fs_hz) {
        (Some(e), Some(r), Some(fs)) => estimate_delay(t, e, r, &used, fs, opts.max_delay_s),
        _ => None,
    };
    type Series = Option<Vec<Option<f64>>>;
    let (aligned_raw, aligned_lp): (Series, Series) = match delay_s {
        Some(d) => {
            let ref_valid: Vec<bool> = reference.iter().map(|r| r.is_some()).collect();
            let raw = ref_uw.as_ref().map(|(r, _)| {
                (0..n)
                    .map(|i| {
                        let ri = interp_hermite(t, r, t[i] - d, Some(&ref_valid))?;
                        used[i].then(|| wrap_pi(est[i].unwrap_or(0.0) - ri))
                    })
                    .collect()
            });
            let lp = match (&est_lp, &ref_lp) {
                (Some(e), Some(r)) => Some(
                    (0..n)
                        .map(|i| {
                            let ri = interp_hermite(t, r, t[i] - d, Some(&ref_valid))?;
                            used[i].then(|| wrap_pi(e[i] - ri))
                        })
                        .collect(),
                ),
                _ => None,
            };
            (raw, lp)
        }
        None => (None, None),
    };

    let select = |values: &[f64], keep: &dyn Fn(usize) -> bool| -> Option<Stats> {
        let v: Vec<f64> = (0..n)
            .filter(|&i| used[i] && keep(i))
            .map(|i| values[i])
            .collect();
        Stats::of(&v)
    };
    let select_opt =
        |values: &Option<Vec<Option<f64>>>, keep: &dyn Fn(usize) -> bool| -> Option<Stats> {
            let values = values.as_ref()?;
            let v: Vec<f64> = (0..n)
                .filter(|&i| keep(i))
                .filter_map(|i| values[i])
                .collect();
            Stats::of(&v)
        };
    let all = |_: usize| true;

    let mut phase_reports = BTreeMap::new();
    for phase in phases {
        let inside = |i: usize| phase.contains(t[i]);
        let total_in = (0..n).filter(|&i| inside(i)).count();
        let used_in = (0..n).filter(|&i| inside(i) && used[i]).count();
        phase_reports.insert(
            phase.name.clone(),
            PhaseReport {
                start_s: phase.start_s,
                end_s: phase.end_s,
                samples: used_in,
                excluded: total_in - used_in,
                raw: select(&raw_err, &inside),
                lowpass: lp_err.as_ref().and_then(|e| select(e, &inside)),
                aligned: PhaseAligned {
                    raw: select_opt(&aligned_raw, &inside),
                    lowpass: select_opt(&aligned_lp, &inside),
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
        raw: select(&raw_err, &all),
        lowpass: lp_err.as_ref().and_then(|e| select(e, &all)),
        aligned: Aligned {
            delay_s,
            raw: select_opt(&aligned_raw, &all),
            lowpass: select_opt(&aligned_lp, &all),
        },
        phases: phase_reports,
    }
}

/// Where each sample sits on a uniform grid of the sample rate. Falls back to
/// one grid point per sample when the times are not close to a grid (CSV input
/// with irregular `t`) or the gaps would be absurdly long.
struct Grid {
    index: Vec<usize>,
    len: usize,
}

impl Grid {
    fn new(t: &[f64], fs_hz: Option<f64>) -> Self {
        let sequential = Self {
            index: (0..t.len()).collect(),
            len: t.len(),
        };
        let (Some(fs), Some(&t0)) = (fs_hz, t.first()) else {
            return sequential;
        };
        let mut index = Vec::with_capacity(t.len());
        for &ti in t {
            let g = (ti - t0) * fs;
            let k = g.round();
            // Off the grid by more than a fifth of a sample, or going back: not a grid.
            if (g - k).abs() > 0.2 || k < 0.0 || index.last().is_some_and(|&p| k as usize <= p) {
                return sequential;
            }
            index.push(k as usize);
        }
        let len = index.last().map_or(0, |&l| l + 1);
        if len > 4 * t.len().max(1) {
            return sequential;
        }
        Self { index, len }
    }

    /// Values per sample → values per grid point (`None` where no sample is).
    fn spread(&self, values: &[Option<f64>]) -> Vec<Option<f64>> {
        let mut out = vec![None; self.len];
        for (&g, v) in self.index.iter().zip(values) {
            out[g] = *v;
        }
        out
    }

    /// Values per grid point → values per sample.
    fn gather(&self, grid_values: &[f64]) -> Vec<f64> {
        self.index.iter().map(|&g| grid_values[g]).collect()
    }
}

/// Unwrap the valid values and bridge the gaps linearly (constant beyond the
/// ends). Returns the series and how many values were bridged; `None` if no
/// value is valid.
fn unwrapped(values: &[Option<f64>]) -> Option<(Vec<f64>, usize)> {
    let mut v: Vec<f64> = values.iter().map(|x| x.unwrap_or(f64::NAN)).collect();
    unwrap_in_place(&mut v);
    let bridged = bridge_gaps(&mut v)?;
    Some((v, bridged))
}

/// Fill NaN runs by linear interpolation in index between their finite
/// neighbours (hold at the ends). `None` when nothing is finite.
fn bridge_gaps(v: &mut [f64]) -> Option<usize> {
    let first = v.iter().position(|x| x.is_finite())?;
    let mut bridged = 0;
    let first_value = v[first];
    for x in v[..first].iter_mut() {
        *x = first_value;
        bridged += 1;
    }
    let mut last_good = first;
    for i in first + 1..v.len() {
        if v[i].is_finite() {
            if i > last_good + 1 {
                let (a, b) = (v[last_good], v[i]);
                let span = (i - last_good) as f64;
                for (k, x) in v[last_good + 1..i].iter_mut().enumerate() {
                    *x = a + (b - a) * (k + 1) as f64 / span;
                    bridged += 1;
                }
            }
            last_good = i;
        }
    }
    let last_value = v[last_good];
    for x in v[last_good + 1..].iter_mut() {
        *x = last_value;
        bridged += 1;
    }
    Some(bridged)
}

/// Sample rate from the median interval, Hz; `None` with fewer than 2 samples.
pub fn sample_rate_hz(t: &[f64]) -> Option<f64> {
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
/// used samples at least `max_delay_s` from either end. `None` when there is
/// too little motion (reference std below 1 mrad) or too few samples.
fn estimate_delay(
    t: &[f64],
    est: &[f64],
    reference: &[f64],
    used: &[bool],
    fs_hz: f64,
    max_delay_s: f64,
) -> Option<f64> {
    let n = t.len();
    let (t0, t1) = (t[0] + max_delay_s, t[n - 1] - max_delay_s);
    let idx: Vec<usize> = (0..n)
        .filter(|&i| used[i] && t[i] >= t0 && t[i] <= t1)
        .collect();
    if idx.len() < 10 {
        return None;
    }
    let ref_vals: Vec<f64> = idx.iter().map(|&i| reference[i]).collect();
    let m = ref_vals.iter().sum::<f64>() / ref_vals.len() as f64;
    let sd =
        (ref_vals.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / ref_vals.len() as f64).sqrt();
    if sd < 1e-3 {
        return None;
    }
    let cost = |d: f64| -> f64 {
        let (mut s, mut s2, mut k) = (0.0, 0.0, 0.0);
        for &i in &idx {
            if let Some(r) = interp_hermite(t, reference, t[i] - d, None) {
                let e = est[i] - r;
                s += e;
                s2 += e * e;
                k += 1.0;
            }
        }
        if k < 1.0 {
            return f64::INFINITY;
        }
        s2 / k - (s / k) * (s / k)
    };
    let step = 1.0 / fs_hz;
    let steps = (max_delay_s / step).floor() as i64;
    let (mut best_d, mut best_c) = (0.0, f64::INFINITY);
    for k in -steps..=steps {
        let d = k as f64 * step;
        let c = cost(d);
        if c < best_c {
            best_c = c;
            best_d = d;
        }
    }
    // Golden-section refinement within one grid step either side.
    Some(estimator::search::golden_section_min(
        cost,
        (best_d - step).max(-max_delay_s),
        (best_d + step).min(max_delay_s),
        1e-8,
    ))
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
        let mut v = vec![f64::NAN, 1.0, f64::NAN, f64::NAN, 4.0, f64::NAN];
        assert_eq!(bridge_gaps(&mut v), Some(4));
        assert_eq!(v, vec![1.0, 1.0, 2.0, 3.0, 4.0, 4.0]);
        assert_eq!(bridge_gaps(&mut [f64::NAN]), None);
    }
}
