//! Noise terms read off an Allan deviation curve.
//!
//! The Allan variance of a sum of independent noises is the sum of theirs
//! (IEEE Std 952-1997 Annex C, IEEE Std 1293-2018):
//!
//! ```text
//! σ²(τ) = N²/τ + (0.664·B)² + K²·τ/3
//! ```
//!
//! * `N`, white noise (velocity random walk for an accelerometer): the
//!   `−½` slope line, read at `τ = 1 s`. For a one-sided white density
//!   `n` (unit/√Hz, the datasheet's figure), `σ²(τ) = n²/(2τ)`, so `N = n/√2`;
//! * `B`, bias instability: the flicker floor `σ = B·√(2 ln 2/π) = 0.664·B`;
//! * `K`, rate random walk (a bias wandering as `Var b(t) = K²t`): the
//!   `+½` slope line, read at `τ = 3 s`.
//!
//! [`fit_noise_terms`] fits the three non-negative coefficients by weighted
//! least squares on `σ²` over the points with `τ ≥ tau_min_s` (shorter τ are
//! shaped by the anti-alias filter and the quantiser), each point weighted
//! by its relative variance `2/edf` under the model (iterated three times),
//! a coefficient that would be negative dropped (every subset tried, the
//! best fit kept). [`allan_floor`] is the curve's minimum, the measured bias
//! instability `σ_min/0.664`.

use serde::{Deserialize, Serialize};

use crate::allan::AllanPoint;

/// The flicker floor's factor `√(2 ln 2 / π)`.
pub const FLICKER_FLOOR_FACTOR: f64 = 0.664_282_5;

/// Noise coefficients fitted to an Allan curve (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseFit {
    /// `N`, unit·√s (= unit/√Hz, two-sided): the −½ line at τ = 1 s.
    pub white_n: f64,
    /// `B`, unit: the flicker floor over 0.664 (0 when the fit needs none).
    pub flicker_b: f64,
    /// `K`, unit/√s: the +½ line at τ = 3 s.
    pub random_walk_k: f64,
    /// Shortest τ fitted, s.
    pub tau_lo_s: f64,
    /// Longest τ fitted, s.
    pub tau_hi_s: f64,
    /// Points fitted.
    pub points: usize,
}

impl NoiseFit {
    /// The one-sided white density `√2·N`, unit/√Hz.
    pub fn white_density_one_sided(&self) -> f64 {
        std::f64::consts::SQRT_2 * self.white_n
    }

    /// The model's Allan deviation at `tau_s`.
    pub fn adev(&self, tau_s: f64) -> f64 {
        (self.white_n.powi(2) / tau_s
            + (FLICKER_FLOOR_FACTOR * self.flicker_b).powi(2)
            + self.random_walk_k.powi(2) * tau_s / 3.0)
            .sqrt()
    }
}

/// Solves the weighted least-squares problem on the columns in `mask`
/// (bit 0: 1/τ, bit 1: 1, bit 2: τ); `None` if singular.
fn solve(points: &[(f64, f64, f64)], mask: u8) -> Option<[f64; 3]> {
    let cols: Vec<usize> = (0..3).filter(|c| mask & (1 << c) != 0).collect();
    let k = cols.len();
    let mut a = [[0.0f64; 4]; 3];
    for &(tau, var, w) in points {
        let basis = [1.0 / tau, 1.0, tau];
        for (r, &cr) in cols.iter().enumerate() {
            for (c, &cc) in cols.iter().enumerate() {
                a[r][c] += w * basis[cr] * basis[cc];
            }
            a[r][3] += w * basis[cr] * var;
        }
    }
    // Gaussian elimination with partial pivoting on the k×k system.
    for i in 0..k {
        let p = (i..k).max_by(|&x, &y| a[x][i].abs().total_cmp(&a[y][i].abs()))?;
        a.swap(i, p);
        if a[i][i].abs() < 1e-300 {
            return None;
        }
        for r in 0..k {
            if r != i {
                let f = a[r][i] / a[i][i];
                let pivot = a[i];
                for (dst, src) in a[r].iter_mut().zip(pivot).skip(i) {
                    *dst -= f * src;
                }
            }
        }
    }
    let mut out = [0.0; 3];
    for (r, &c) in cols.iter().enumerate() {
        out[c] = a[r][3] / a[r][r];
    }
    Some(out)
}

fn model(coef: &[f64; 3], tau: f64) -> f64 {
    coef[0] / tau + coef[1] + coef[2] * tau
}

/// Fits `σ²(τ) = A/τ + B + Cτ` (non-negative) to the points with
/// `τ ≥ tau_min_s` (module docs); `None` with fewer than two such points.
pub fn fit_noise_terms(curve: &[AllanPoint], tau_min_s: f64) -> Option<NoiseFit> {
    let used: Vec<&AllanPoint> = curve
        .iter()
        .filter(|p| p.tau_s >= tau_min_s && p.adev > 0.0)
        .collect();
    if used.len() < 2 {
        return None;
    }
    let mut coef: Option<[f64; 3]> = None;
    for _ in 0..3 {
        let pts: Vec<(f64, f64, f64)> = used
            .iter()
            .map(|p| {
                let var = p.adev * p.adev;
                let reference = coef.map_or(var, |c| model(&c, p.tau_s).max(var * 1e-6));
                (p.tau_s, var, p.edf / (2.0 * reference * reference))
            })
            .collect();
        let mut best: Option<([f64; 3], f64)> = None;
        for mask in 1u8..8 {
            if (mask.count_ones() as usize) > pts.len() {
                continue;
            }
            let Some(c) = solve(&pts, mask) else { continue };
            if c.iter().any(|&v| v < 0.0 || !v.is_finite()) {
                continue;
            }
            let chi2: f64 = pts
                .iter()
                .map(|&(tau, var, w)| w * (var - model(&c, tau)).powi(2))
                .sum();
            if best.is_none_or(|(_, b)| chi2 < b) {
                best = Some((c, chi2));
            }
        }
        coef = Some(best?.0);
    }
    let c = coef?;
    Some(NoiseFit {
        white_n: c[0].sqrt(),
        flicker_b: c[1].sqrt() / FLICKER_FLOOR_FACTOR,
        random_walk_k: (3.0 * c[2]).sqrt(),
        tau_lo_s: used.first().map_or(0.0, |p| p.tau_s),
        tau_hi_s: used.last().map_or(0.0, |p| p.tau_s),
        points: used.len(),
    })
}

/// The minimum of an Allan curve: the measured bias instability.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AllanFloor {
    /// The smallest Allan deviation, unit.
    pub adev_min: f64,
    /// Its τ, s.
    pub tau_s: f64,
    /// Bias instability `adev_min / 0.664`, unit (IEEE 952 convention).
    pub bias_instability: f64,
    /// The minimum is at the longest τ: the curve is still falling, the
    /// floor was not reached (an upper bound).
    pub at_longest_tau: bool,
}

/// The Allan floor of `curve` (`None` when empty).
pub fn allan_floor(curve: &[AllanPoint]) -> Option<AllanFloor> {
    let (k, p) = curve
        .iter()
        .enumerate()
        .filter(|(_, p)| p.adev.is_finite())
        .min_by(|a, b| a.1.adev.total_cmp(&b.1.adev))?;
    Some(AllanFloor {
        adev_min: p.adev,
        tau_s: p.tau_s,
        bias_instability: p.adev / FLICKER_FLOOR_FACTOR,
        at_longest_tau: k + 1 == curve.len(),
    })
}
