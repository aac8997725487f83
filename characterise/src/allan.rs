//! Overlapping Allan deviation, streaming, at octave-spaced `τ = m·τ0`
//! (`m = 1, 2, 4, …`), with confidence intervals.
//!
//! From rate samples `y_i` (here: accelerations) the phase `x_i = Σ_{j<i} y_j`
//! (in sample units, `x_0 = 0`, `N = n + 1` points for `n` samples) gives
//!
//! ```text
//! σ²(mτ0) = Σ_{i} (x_{i+2m} − 2x_{i+m} + x_i)² / (2 m² T),
//! ```
//!
//! the sum over the `T` available `i` — all of them (`T = N − 2m`, the
//! fully overlapping estimator) while `m ≤ L`; for `m > L` the terms are
//! taken at every `s = m/L`-th `i` (`T ≈ (N − 2m)/s`), which needs only
//! `x` at every `s`-th point. Each octave therefore keeps at most `2L + 1`
//! values, whatever the record's length: with the default `L = 256` and 40
//! octaves at most 16 934 values, 135 KiB per signal
//! ([`AllanCascade::max_memory_bytes`]). An estimate whose terms are `m/256` apart uses
//! `256`× overlapping terms per τ, which keeps essentially all the
//! information of the fully overlapping one (the terms `s ≪ m` apart are
//! almost perfectly correlated); `L = ∞` ([`AllanCascade::exact`]) is the
//! textbook estimator, as allantools' `oadev` computes it.
//!
//! The mean of the first sample is taken out of every `y` before summing,
//! so `x` stays small (a 1 g offset over an hour would otherwise swamp the
//! differences in rounding).
//!
//! Confidence intervals: equivalent degrees of freedom from NIST SP 1065
//! (Riley 2008) §5.3 for the overlapping ADEV, with `N` phase points, for
//! the noise type read off the local slope `μ` of `log σ²` against `log τ`:
//!
//! | μ | noise | edf |
//! |---|---|---|
//! | < −1.5 | white PM | `(N+1)(N−2m) / (2(N−m))` |
//! | −1.5 … −0.5 | white FM | `(3(N−1)/(2m) − 2(N−2)/N) · 4m²/(4m²+5)` |
//! | −0.5 … 0.5 | flicker FM | `2(N−2)²/(2.3N−4.9)` (m = 1), `5N²/(4m(N+3m))` |
//! | > 0.5 | random-walk FM | `(N−2)/m · ((N−1)² − 3m(N−1) + 4m²)/(N−3)²` |
//!
//! and the interval `σ²·edf/χ²_{p}(edf)` for `p = 0.8415, 0.1585` (68.3 %,
//! "1σ"), χ² quantiles by the Wilson–Hilferty approximation.

use serde::{Deserialize, Serialize};

/// Default largest lag kept per octave, `L`.
pub const DEFAULT_LAG_CAP: u64 = 256;
/// Octaves kept: `m = 2^0 … 2^(OCTAVES−1)`.
pub const OCTAVES: usize = 40;

#[derive(Debug, Clone)]
struct Octave {
    m: u64,
    lag: usize,
    ring: Vec<f64>,
    head: usize,
    sum_sq: f64,
    terms: u64,
}

impl Octave {
    fn push(&mut self, x: f64) {
        let len = 2 * self.lag + 1;
        if self.ring.len() < len {
            // Filling: the buffer grows to its final size (an octave longer
            // than the record never allocates more than the record).
            self.ring.push(x);
            if self.ring.len() < len {
                return;
            }
            self.head = 0;
            self.add(x - 2.0 * self.ring[self.lag] + self.ring[0]);
            return;
        }
        // Full: `head` is the oldest value, overwritten by the newest.
        self.ring[self.head] = x;
        let mid = (self.head + len - self.lag) % len;
        let old = (self.head + 1) % len;
        self.head = old;
        self.add(x - 2.0 * self.ring[mid] + self.ring[old]);
    }

    fn add(&mut self, d: f64) {
        self.sum_sq += d * d;
        self.terms += 1;
    }
}

/// Streaming overlapping Allan variance of one signal (module docs).
#[derive(Debug, Clone)]
pub struct AllanCascade {
    tau0_s: f64,
    lag_bits: u32,
    octaves: Vec<Octave>,
    offset: Option<f64>,
    x: f64,
    /// Index of the next phase point.
    i: u64,
}

/// One τ of an Allan deviation curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AllanPoint {
    /// Averaging time, s.
    pub tau_s: f64,
    /// Averaging factor `m` (τ / τ0).
    pub m: u64,
    /// Allan deviation, in the signal's unit.
    pub adev: f64,
    /// Terms summed.
    pub terms: u64,
    /// Noise type assumed for the interval: `white_pm`, `white_fm`, `flicker_fm`, `random_walk_fm`.
    pub noise: NoiseType,
    /// Equivalent degrees of freedom.
    pub edf: f64,
    /// Lower end of the 68.3 % interval.
    pub adev_lo: f64,
    /// Upper end of the 68.3 % interval.
    pub adev_hi: f64,
}

/// Power-law noise type, named in the frequency-stability convention
/// (the accelerometer's white noise is "white FM").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseType {
    /// σ² ∝ τ⁻²: quantisation, filtered noise at the shortest τ.
    WhitePm,
    /// σ² ∝ τ⁻¹: white noise of the signal (velocity random walk).
    WhiteFm,
    /// σ² flat: flicker, bias instability.
    FlickerFm,
    /// σ² ∝ τ: random walk of the signal (rate random walk).
    RandomWalkFm,
}

impl NoiseType {
    /// From the local slope `μ` of `log σ²` against `log τ`.
    pub fn from_slope(mu: f64) -> Self {
        if mu < -1.5 {
            Self::WhitePm
        } else if mu < -0.5 {
            Self::WhiteFm
        } else if mu < 0.5 {
            Self::FlickerFm
        } else {
            Self::RandomWalkFm
        }
    }

    /// Equivalent degrees of freedom of the overlapping ADEV at factor `m`
    /// from `n` phase points (module docs), at least 1.
    pub fn edf(self, n: f64, m: f64) -> f64 {
        let v = match self {
            Self::WhitePm => (n + 1.0) * (n - 2.0 * m) / (2.0 * (n - m)),
            Self::WhiteFm => {
                (3.0 * (n - 1.0) / (2.0 * m) - 2.0 * (n - 2.0) / n) * 4.0 * m * m
                    / (4.0 * m * m + 5.0)
            }
            Self::FlickerFm if m <= 1.0 => 2.0 * (n - 2.0).powi(2) / (2.3 * n - 4.9),
            Self::FlickerFm => 5.0 * n * n / (4.0 * m * (n + 3.0 * m)),
            Self::RandomWalkFm => {
                (n - 2.0) / m * ((n - 1.0).powi(2) - 3.0 * m * (n - 1.0) + 4.0 * m * m)
                    / (n - 3.0).powi(2)
            }
        };
        if v.is_finite() {
            v.max(1.0)
        } else {
            1.0
        }
    }
}

/// The `p` quantile of χ² with `nu` degrees of freedom (Wilson–Hilferty)
/// for the standard normal quantile `z` of `p`.
pub fn chi2_quantile_wh(nu: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * nu);
    (nu * (1.0 - a + z * a.sqrt()).powi(3)).max(1e-12)
}

impl AllanCascade {
    /// A cascade for samples `tau0_s` apart with the default lag cap.
    pub fn new(tau0_s: f64) -> Self {
        Self::with_lag_cap(tau0_s, DEFAULT_LAG_CAP)
    }

    /// The fully overlapping estimator at every octave (memory grows with
    /// `m`: for tests and references).
    pub fn exact(tau0_s: f64) -> Self {
        Self::with_lag_cap(tau0_s, 1 << (OCTAVES - 1))
    }

    /// A cascade keeping at most `lag_cap` (rounded down to a power of two)
    /// lags per octave.
    pub fn with_lag_cap(tau0_s: f64, lag_cap: u64) -> Self {
        let lag_bits = 63 - lag_cap.max(1).leading_zeros();
        let octaves = (0..OCTAVES)
            .map(|j| {
                let m = 1u64 << j;
                let lag = m.min(1 << lag_bits) as usize;
                Octave {
                    m,
                    lag,
                    ring: Vec::new(),
                    head: 0,
                    sum_sq: 0.0,
                    terms: 0,
                }
            })
            .collect();
        Self {
            tau0_s,
            lag_bits,
            octaves,
            offset: None,
            x: 0.0,
            i: 0,
        }
    }

    /// Memory the octave buffers may use at most, bytes.
    pub fn max_memory_bytes(&self) -> usize {
        self.octaves
            .iter()
            .map(|o| (2 * o.lag + 1) * std::mem::size_of::<f64>())
            .sum()
    }

    fn feed(&mut self, x: f64) {
        let i = self.i;
        let tz = if i == 0 { 64 } else { i.trailing_zeros() };
        let top = (self.lag_bits + tz).min(OCTAVES as u32 - 1) as usize;
        for o in &mut self.octaves[..=top] {
            o.push(x);
        }
        self.i += 1;
    }

    /// One sample.
    pub fn push(&mut self, y: f64) {
        let off = *self.offset.get_or_insert(y);
        if self.i == 0 {
            self.feed(0.0);
        }
        self.x += y - off;
        let x = self.x;
        self.feed(x);
    }

    /// Samples pushed.
    pub fn samples(&self) -> u64 {
        self.i.saturating_sub(1)
    }

    /// The curve for every octave with `m ≤ max_fraction·n` and at least one
    /// term (the issue's range: one sample to a tenth of the record,
    /// `max_fraction = 0.1`).
    pub fn curve(&self, max_fraction: f64) -> Vec<AllanPoint> {
        let n_phase = self.i as f64;
        let n_samples = self.samples() as f64;
        let mut raw: Vec<(u64, f64, u64)> = self
            .octaves
            .iter()
            .filter(|o| o.terms > 0 && (o.m as f64) <= max_fraction * n_samples)
            .map(|o| {
                let m = o.m as f64;
                (o.m, o.sum_sq / (2.0 * m * m * o.terms as f64), o.terms)
            })
            .collect();
        raw.retain(|r| r.1.is_finite());
        let n = raw.len();
        (0..n)
            .map(|k| {
                let (m, var, terms) = raw[k];
                // Local slope of log σ² against log τ from the neighbours.
                let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
                let mu = if a == b || raw[a].1 <= 0.0 || raw[b].1 <= 0.0 {
                    -1.0
                } else {
                    (raw[b].1 / raw[a].1).ln() / ((raw[b].0 as f64) / (raw[a].0 as f64)).ln()
                };
                let noise = NoiseType::from_slope(mu);
                let edf = noise.edf(n_phase, m as f64);
                let lo = var * edf / chi2_quantile_wh(edf, 1.0);
                let hi = var * edf / chi2_quantile_wh(edf, -1.0);
                AllanPoint {
                    tau_s: m as f64 * self.tau0_s,
                    m,
                    adev: var.sqrt(),
                    terms,
                    noise,
                    edf,
                    adev_lo: lo.sqrt(),
                    adev_hi: hi.sqrt(),
                }
            })
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The textbook overlapping ADEV from all the samples at once.
    fn direct(y: &[f64], m: usize) -> f64 {
        let mut x = vec![0.0];
        for v in y {
            x.push(x.last().unwrap() + v);
        }
        let n = x.len();
        let mut s = 0.0;
        for i in 0..n - 2 * m {
            let d = x[i + 2 * m] - 2.0 * x[i + m] + x[i];
            s += d * d;
        }
        (s / (2.0 * (m * m) as f64 * (n - 2 * m) as f64)).sqrt()
    }

    #[test]
    fn the_cascade_matches_the_direct_sum() {
        // A deterministic, non-trivial signal.
        let y: Vec<f64> = (0..5000)
            .map(|i| ((i * 7919) % 104_729) as f64 * 1e-3 + (i as f64 * 0.01).sin())
            .collect();
        let mut exact = AllanCascade::exact(0.5);
        let mut capped = AllanCascade::with_lag_cap(0.5, 8);
        for &v in &y {
            exact.push(v);
            capped.push(v);
        }
        let curve = exact.curve(0.1);
        assert_eq!(curve.len(), 9); // m = 1 … 256 ≤ 500
        for p in &curve {
            let want = direct(&y, p.m as usize);
            assert!((p.adev / want - 1.0).abs() < 1e-9, "m {}", p.m);
            assert_eq!(p.terms, 5001 - 2 * p.m);
            assert!((p.tau_s - 0.5 * p.m as f64).abs() < 1e-12);
            assert!(p.adev_lo < p.adev && p.adev < p.adev_hi);
        }
        // Up to the cap the subsampled cascade is the same estimator.
        for (c, e) in capped.curve(0.1).iter().zip(&curve) {
            if c.m <= 8 {
                assert!((c.adev / e.adev - 1.0).abs() < 1e-9);
            } else {
                assert!(c.terms < e.terms);
            }
        }
    }

    #[test]
    fn chi2_quantiles_are_close_to_tables() {
        // χ²(10) at p = 0.158655 / 0.841345 is 5.6806 / 14.3255
        // (scipy.stats.chi2.ppf); Wilson–Hilferty within 1 %.
        let lo = chi2_quantile_wh(10.0, -1.0);
        let hi = chi2_quantile_wh(10.0, 1.0);
        assert!((lo / 5.6806 - 1.0).abs() < 0.01, "{lo}");
        assert!((hi / 14.3255 - 1.0).abs() < 0.01, "{hi}");
    }
}
