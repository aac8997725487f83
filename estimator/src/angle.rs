//! Angle helpers: wrapping to (−π, π] and unwrapping a sequence.

use std::f64::consts::{PI, TAU};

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
