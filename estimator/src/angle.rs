//! Angle helpers: wrapping to (−π, π], unwrapping a sequence, and the
//! estimator's own branch-free [`atan2`].

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI, TAU};

/// `π/2 − FRAC_PI_2` (the part of π/2 an f64 cannot hold), rad.
const PIO2_LO: f64 = 6.123_233_995_736_766e-17;

/// The quadrant-correct arctangent of `y/x`, rad in [−π, π], written without
/// branches or calls so that a loop over it vectorises (the batch path,
/// [`crate::batch`]) and the per-sample path computes the very same bits.
///
/// Reduction to `t = min(|x|,|y|)/max(|x|,|y|) ∈ [0, 1]`, and above
/// tan(π/8) to `π/4 + atan((t−1)/(t+1))`, with one division for both; then
/// fdlibm's polynomial for `atan` on |u| < 7/16 (Sun Microsystems, the one
/// under most C libraries' `atan`), and the π/2 and π offsets carry the low
/// part of their constants. Accuracy, tested against the platform's
/// `f64::atan2` (`tests/atan2.rs`): within 2 ulp of the result everywhere
/// (≤ 4.5e-16 rad), far inside the estimator's error bounds (properties.rs
/// allows 32 unit roundoffs for the whole angle arithmetic).
///
/// Special values follow IEEE atan2 for zeros (`atan2(±0, +0) = ±0`,
/// `atan2(±0, −0) = ±π`) and NaN (NaN in, NaN out); where both arguments are
/// infinite the result is NaN rather than a multiple of π/4 (the estimator
/// never passes such a pair into a valid sample).
#[inline(always)]
pub fn atan2(y: f64, x: f64) -> f64 {
    const AT: [f64; 11] = [
        3.333_333_333_333_293e-1,
        -1.999_999_999_987_648_3e-1,
        1.428_571_427_250_346_6e-1,
        -1.111_111_040_546_235_6e-1,
        9.090_887_133_436_507e-2,
        -7.691_876_205_044_83e-2,
        6.661_073_137_387_531e-2,
        -5.833_570_133_790_573_5e-2,
        4.976_877_994_615_932_4e-2,
        -3.653_157_274_421_691_6e-2,
        1.628_582_011_536_578_2e-2,
    ];
    /// tan(π/8)
    const TAN_PI_8: f64 = 0.414_213_562_373_095_03;
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay > ax;
    let n = if swap { ax } else { ay };
    let d = if swap { ay } else { ax };
    // t = n/d ≤ 1; above tan(π/8) the argument (t−1)/(t+1) ∈ (−0.42, 0].
    let big = n > TAN_PI_8 * d;
    let num = if big { n - d } else { n };
    let den = if big { n + d } else { d };
    let u = if den == 0.0 { 0.0 } else { num / den };
    let z = u * u;
    let w = z * z;
    // Estrin's scheme in w = u⁴ (a short dependency chain: the batch loop
    // is bound by latency more than by the number of operations).
    let w2 = w * w;
    let w4 = w2 * w2;
    let s1 = z * ((AT[0] + w * AT[2]) + w2 * (AT[4] + w * AT[6]) + w4 * (AT[8] + w * AT[10]));
    let s2 = w * ((AT[1] + w * AT[3]) + w2 * (AT[5] + w * AT[7]) + w4 * AT[9]);
    let atan_u = u - u * (s1 + s2);
    let atan_t = if big {
        FRAC_PI_4 + (atan_u + 0.5 * PIO2_LO)
    } else {
        atan_u
    };
    // One offset in {0, π/2, π} with its low part, added last:
    // π/2 − a (swapped), π − a (x < 0), π/2 + a (both).
    let neg = x.is_sign_negative();
    let off_hi = if swap {
        FRAC_PI_2
    } else if neg {
        PI
    } else {
        0.0
    };
    let off_lo = if swap {
        PIO2_LO
    } else if neg {
        2.0 * PIO2_LO
    } else {
        0.0
    };
    let signed = if swap != neg { -atan_t } else { atan_t };
    (off_hi + (signed + off_lo)).copysign(y)
}

/// `a + b` for `a, b` in [−π, π] wrapped to (−π, π] without a division: one
/// exact add or subtract of 2π (Sterbenz), unlike [`wrap_pi`] for any angle.
#[inline(always)]
pub fn wrap_sum_pi(a: f64, b: f64) -> f64 {
    let s = a + b;
    if s > PI {
        s - TAU
    } else if s <= -PI {
        s + TAU
    } else {
        s
    }
}

/// Wrap an angle to (−π, π]. Non-finite input comes back unchanged (NaN stays NaN).
pub fn wrap_pi(angle_rad: f64) -> f64 {
    if !angle_rad.is_finite() {
        return angle_rad;
    }
    let mut a = angle_rad.rem_euclid(TAU); // [0, 2π)
    if a > PI {
        a -= TAU;
    }
    a
}

/// Unwrap a sequence of angles in place so that consecutive values never jump by
/// more than π (the inverse of wrapping). Non-finite values are left alone and
/// do not break the chain.
pub fn unwrap_in_place(angles_rad: &mut [f64]) {
    let mut offset = 0.0;
    let mut prev: Option<f64> = None;
    for a in angles_rad.iter_mut() {
        if !a.is_finite() {
            continue;
        }
        let raw = *a;
        if let Some(p) = prev {
            let d = raw + offset - p;
            offset -= TAU * (d / TAU).round();
        }
        *a = raw + offset;
        prev = Some(*a);
    }
}

/// Circular mean of angles, rad in (−π, π]; `None` for an empty or all-NaN input.
pub fn circular_mean(angles_rad: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (mut s, mut c, mut n) = (0.0, 0.0, 0usize);
    for a in angles_rad {
        if a.is_finite() {
            s += a.sin();
            c += a.cos();
            n += 1;
        }
    }
    (n > 0).then(|| s.atan2(c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_range() {
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert!((wrap_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!((wrap_pi(-7.0) - (-7.0 + TAU)).abs() < 1e-15);
        assert!(wrap_pi(f64::NAN).is_nan());
    }

    #[test]
    fn unwrap_inverts_wrap() {
        let truth: Vec<f64> = (0..1000).map(|i| 0.05 * i as f64 - 10.0).collect();
        let mut w: Vec<f64> = truth.iter().map(|&a| wrap_pi(a)).collect();
        unwrap_in_place(&mut w);
        let off = truth[0] - w[0];
        for (t, u) in truth.iter().zip(&w) {
            assert!((t - u - off).abs() < 1e-12);
        }
    }

    #[test]
    fn circular_mean_across_pi() {
        let m = circular_mean([PI - 0.1, -PI + 0.1]).unwrap();
        assert!((m.abs() - PI).abs() < 1e-12);
        assert!(circular_mean(std::iter::empty()).is_none());
    }
}
