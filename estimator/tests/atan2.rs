//! The estimator's branch-free `angle::atan2` against the platform's
//! `f64::atan2` (glibc's, correctly rounded in practice): within 2 ulp of the
//! reference result on random pairs over every quadrant and scale, on the
//! reduction boundaries (t = 0.66, t = 1) and on the IEEE special cases.

use std::f64::consts::PI;

use estimator::angle::atan2;
use proptest::prelude::*;

/// ulp of `x` (of its magnitude), for x ≠ 0.
fn ulp(x: f64) -> f64 {
    let a = x.abs();
    f64::from_bits(a.to_bits() + 1) - a
}

/// |ours − reference| in ulp of the reference (0 when both are equal).
fn ulps(y: f64, x: f64) -> f64 {
    let (got, want) = (atan2(y, x), y.atan2(x));
    if got == want {
        return 0.0;
    }
    (got - want).abs() / ulp(want).max(f64::MIN_POSITIVE)
}

fn finite_nonzero() -> impl Strategy<Value = f64> {
    prop_oneof![
        (-1.0..1.0f64),
        (-1e3..1e3f64),
        (-300.0..300.0f64, any::<bool>()).prop_map(|(e, s)| if s {
            10f64.powf(e)
        } else {
            -(10f64.powf(e))
        }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200_000, ..ProptestConfig::default() })]

    #[test]
    fn within_two_ulp_of_the_platform_atan2(y in finite_nonzero(), x in finite_nonzero()) {
        let e = ulps(y, x);
        prop_assert!(e <= 2.0, "atan2({y:e}, {x:e}) = {} vs {}: {e} ulp", atan2(y, x), y.atan2(x));
    }
}

#[test]
fn reduction_boundaries_and_axes() {
    let mut worst = 0.0f64;
    for k in 0..200_000 {
        // Ratios around 0.66 and 1 (both reductions), in all four quadrants.
        let t = 0.60 + 0.45 * k as f64 / 200_000.0;
        for (y, x) in [(t, 1.0), (1.0, t), (-t, 1.0), (t, -1.0), (-1.0, -t)] {
            worst = worst.max(ulps(y, x));
        }
    }
    assert!(worst <= 2.0, "worst {worst} ulp");
    assert_eq!(atan2(1.0, 1.0), PI / 4.0);
    assert_eq!(atan2(1.0, 0.0), PI / 2.0);
    assert_eq!(atan2(-1.0, 0.0), -PI / 2.0);
    assert_eq!(atan2(0.0, -1.0), PI);
}

#[test]
fn ieee_special_values() {
    for (y, x) in [
        (0.0, 0.0),
        (-0.0, 0.0),
        (0.0, -0.0),
        (-0.0, -0.0),
        (0.0, 5.0),
        (-0.0, -5.0),
        (3.0, 0.0),
        (-3.0, -0.0),
    ] {
        assert_eq!(
            atan2(y, x).to_bits(),
            y.atan2(x).to_bits(),
            "atan2({y}, {x})"
        );
    }
    assert!(atan2(f64::NAN, 1.0).is_nan());
    assert!(atan2(1.0, f64::NAN).is_nan());
    assert_eq!(atan2(1.0, f64::INFINITY), 0.0);
    assert_eq!(atan2(f64::INFINITY, 1.0), PI / 2.0);
    // Subnormal and huge ratios.
    assert!(ulps(5e-324, 1.0) <= 2.0);
    assert!(ulps(1e-300, -1e300) <= 2.0);
    assert!(ulps(f64::MAX, f64::MIN_POSITIVE) <= 2.0);
}
