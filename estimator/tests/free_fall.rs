//! Two physical failure modes the per-sample check must catch:
//!
//! * free fall: no specific force, so the knee vectors have no direction and
//!   ψ is undefined → `LowSpecificForce`, never valid;
//! * a non-rigid lower bar: a radial vibration on one lower channel breaks
//!   eq. 5's linear field, and the two knee vectors' lengths disagree
//!   (appendix A4) → `LengthMismatch` with the default thresholds.

use std::f64::consts::PI;

use estimator::{
    forward, AccelSample, Bar, EstimatorConfig, Geometry, Invalid, KneeEstimator, PendulumState,
    G_MPS2,
};

fn nominal() -> KneeEstimator {
    KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default())
}

#[test]
fn exact_zero_is_low_specific_force() {
    for zero in [0.0, -0.0] {
        let est = nominal().estimate(&AccelSample::new([zero; 8]));
        assert!(!est.is_valid());
        assert!(
            matches!(est.invalid, Some(Invalid::LowSpecificForce { magnitude_mps2, .. }) if magnitude_mps2 == 0.0),
            "{:?}",
            est.invalid
        );
        assert_eq!(est.invalid.map(|r| r.kind()), Some("low_specific_force"));
        assert!(est.psi_rad.is_nan() || (est.psi_rad > -PI && est.psi_rad <= PI));
    }
}

#[test]
fn tiny_and_subnormal_channels_are_low_specific_force() {
    for v in [f64::MIN_POSITIVE, 5e-324, -5e-324, 1e-300, 1e-12] {
        let est = nominal().estimate(&AccelSample::new([v, -v, v, v, -v, v, -v, -v]));
        assert!(
            matches!(est.invalid, Some(Invalid::LowSpecificForce { .. })),
            "{v:e}: {:?}",
            est.invalid
        );
        assert!(
            est.psi_rad.is_nan() || (est.psi_rad > -PI && est.psi_rad <= PI),
            "{v:e}: ψ {}",
            est.psi_rad
        );
    }
}

/// A free-falling bar reads ~0 on every channel, up to sensor noise: a
/// deterministic pseudo-random "noise" of ±0.05 m/s² (≈ 5 mg) never gives a
/// valid sample. With W = 2 on the nominal sites (eq. 5 weights 1.5, −0.5),
/// each knee component is at most 2·0.05 = 0.1 m/s², the knee vectors at most
/// 0.14 m/s², far below the default 1 m/s².
#[test]
fn noisy_free_fall_is_never_valid() {
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    for i in 0..10_000 {
        let mut a = [0.0; 8];
        for v in &mut a {
            *v = 0.05 * next();
        }
        let est = nominal().estimate(&AccelSample::new(a));
        assert!(!est.is_valid(), "sample {i}: {a:?} valid");
        match est.invalid {
            Some(Invalid::LowSpecificForce { magnitude_mps2, .. }) => {
                assert!(magnitude_mps2 <= 0.1 * 2f64.sqrt())
            }
            other => panic!("sample {i}: {other:?}"),
        }
    }
}

/// The whole rig scaled towards free fall: channels of a real state times a
/// factor. The knee vector shrinks linearly; the reason switches exactly at the
/// configured threshold, and for the bar whose vector is shorter first.
#[test]
fn shrinking_specific_force_crosses_the_threshold() {
    let g = Geometry::nominal();
    let s = PendulumState {
        theta1_rad: 0.7,
        theta2_rad: 2.1,
        omega1_radps: 1.0,
        omega2_radps: -2.0,
        alpha1_radps2: 3.0,
        alpha2_radps2: -4.0,
    };
    let base = forward::ideal_channels(&g, &s);
    let full = nominal().estimate(&AccelSample::new(base));
    assert!(full.is_valid());
    let k = full.knee_upper_mps2[0].hypot(full.knee_upper_mps2[1]);
    for scale in [0.0, 1e-6, 0.01, 0.5 / k, 0.99 / k, 1.01 / k, 2.0 / k, 1.0] {
        let a = base.map(|v| v * scale);
        let est = nominal().estimate(&AccelSample::new(a));
        let kk = k * scale;
        if kk < 0.999 {
            assert!(
                matches!(est.invalid, Some(Invalid::LowSpecificForce { .. })),
                "K = {kk}: {:?}",
                est.invalid
            );
        } else if kk > 1.001 {
            assert!(est.is_valid(), "K = {kk}: {:?}", est.invalid);
            // ψ does not depend on the scale.
            assert!((est.psi_rad - full.psi_rad).abs() < 1e-12);
        }
    }
}

/// The lower bar carries a radial vibration `v(t)` on channel a4 (S2 radial) only.
/// Eq. 5 puts `w_far·v = −0.5·v` into the lower knee vector's radial component
/// (nominal sites: `w_far = −r1/(r2 − r1) = −0.5`), so its length changes while
/// the upper bar's does not. The A4 rule (EstimatorConfig docs): refuse when
/// `| |k_u| − |k_l| | > tol_abs + tol_rel · mean`.
#[test]
fn radial_vibration_on_lower_bar_trips_length_mismatch() {
    let g = Geometry::nominal();
    let config = EstimatorConfig::default();
    let est = KneeEstimator::new(g, config);
    let fs = 500.0;
    let (amp, f_vib) = (6.0, 37.0); // 0.6 g at 37 Hz
    let (mut tripped, mut valid, mut checked_trip, mut checked_valid) = (0, 0, 0, 0);
    for i in 0..5000 {
        let t = i as f64 / fs;
        // A slow swing so the knee vector is not always radial.
        let s = PendulumState {
            theta1_rad: 0.5 * (2.0 * PI * 0.5 * t).sin(),
            theta2_rad: 0.5 * (2.0 * PI * 0.5 * t).sin() + 0.8 * (2.0 * PI * 0.3 * t).sin(),
            omega1_radps: 0.5 * PI * (2.0 * PI * 0.5 * t).cos(),
            omega2_radps: 0.5 * PI * (2.0 * PI * 0.5 * t).cos()
                + 0.48 * PI * (2.0 * PI * 0.3 * t).cos(),
            alpha1_radps2: -0.5 * PI * PI * (2.0 * PI * 0.5 * t).sin(),
            alpha2_radps2: -0.5 * PI * PI * (2.0 * PI * 0.5 * t).sin()
                - 0.288 * PI * PI * (2.0 * PI * 0.3 * t).sin(),
        };
        let v = amp * (2.0 * PI * f_vib * t).sin();
        let mut a = forward::ideal_channels(&g, &s);
        a[3] += v;
        let e = est.estimate(&AccelSample::new(a));

        // Expected lengths, computed from the rigid estimate plus the known perturbation.
        let rigid = est.estimate(&AccelSample::new(forward::ideal_channels(&g, &s)));
        assert!(rigid.is_valid());
        let ku = rigid.knee_upper_mps2[0].hypot(rigid.knee_upper_mps2[1]);
        let kl = rigid.knee_lower_mps2[0].hypot(rigid.knee_lower_mps2[1] - 0.5 * v);
        let mismatch = (ku - kl).abs();
        let tol = config.length_tolerance_mps2 + config.length_tolerance_rel * 0.5 * (ku + kl);
        // Stay clear of the boundary (1 %) so the test does not depend on rounding.
        if mismatch > 1.01 * tol {
            checked_trip += 1;
            assert!(
                matches!(e.invalid, Some(Invalid::LengthMismatch { .. })),
                "t = {t}: mismatch {mismatch} > tol {tol} but {:?}",
                e.invalid
            );
            assert_eq!(e.invalid.map(|r| r.kind()), Some("length_mismatch"));
        } else if mismatch < 0.99 * tol {
            checked_valid += 1;
            assert!(
                e.is_valid(),
                "t = {t}: mismatch {mismatch} < tol {tol} but {:?}",
                e.invalid
            );
        }
        if matches!(e.invalid, Some(Invalid::LengthMismatch { .. })) {
            tripped += 1;
        }
        if e.is_valid() {
            valid += 1;
        }
    }
    // Both regimes occur: 0.5·6 = 3 m/s² peak against a tolerance ≈ 1 m/s².
    assert!(
        checked_trip > 1000,
        "only {checked_trip} samples clearly over the tolerance"
    );
    assert!(
        checked_valid > 500,
        "only {checked_valid} samples clearly under it"
    );
    assert!(tripped >= checked_trip && valid >= checked_valid);
}

/// The static case in closed form: hanging at rest, the lower knee vector is
/// `(0, −g − 0.5 v)`, the upper `(0, −g)`; mismatch `0.5 |v|` against
/// `0.5 + 0.05·(g + 0.25 v)`.
#[test]
fn static_vibration_threshold() {
    let est = nominal();
    for (v, trips) in [
        (0.0, false),
        (1.0, false),
        (-1.5, false),
        (3.0, true),
        (-3.0, true),
        (10.0, true),
    ] {
        let mut a = [0.0, 0.0, -G_MPS2, -G_MPS2, 0.0, 0.0, -G_MPS2, -G_MPS2];
        a[3] += v;
        let e = est.estimate(&AccelSample::new(a));
        let lower = e.knee_lower_mps2;
        assert!((lower[1] - (-G_MPS2 - 0.5 * v)).abs() < 1e-12, "{lower:?}");
        if trips {
            assert!(
                matches!(e.invalid, Some(Invalid::LengthMismatch { .. })),
                "v = {v}: {:?}",
                e.invalid
            );
        } else {
            assert!(e.is_valid(), "v = {v}: {:?}", e.invalid);
        }
    }
    // A vibration on the upper bar trips it too; the reason is symmetric.
    let mut a = [0.0, 0.0, -G_MPS2, -G_MPS2, 0.0, 0.0, -G_MPS2, -G_MPS2];
    a[7] += 5.0;
    assert!(matches!(
        est.estimate(&AccelSample::new(a)).invalid,
        Some(Invalid::LengthMismatch { .. })
    ));
    // And a vibration so large that one bar's vector vanishes reads as free fall of that bar.
    let mut a = [0.0, 0.0, -G_MPS2, -G_MPS2, 0.0, 0.0, -G_MPS2, -G_MPS2];
    a[3] -= 2.0 * G_MPS2; // lower radial: −g + g = 0
    let e = est.estimate(&AccelSample::new(a));
    assert!(
        matches!(
            e.invalid,
            Some(Invalid::LowSpecificForce {
                bar: Bar::Lower,
                ..
            })
        ),
        "{:?}",
        e.invalid
    );
}
