//! Property tests of the estimator against rigid planar motion, arbitrary
//! input, the streaming API and the geometry constructor.
//!
//! # Where the tolerances come from
//!
//! `U = 2⁻⁵³` is the unit roundoff. For a state with `A_i = |α_i| + ω_i²` let
//! `M = L1·A1 + L2·A2 + g`: no specific force anywhere on the rig, and no
//! intermediate of the forward model, is larger than `M`.
//!
//! * **Channels.** `forward::ideal_channels` evaluates `c·α − s·ω²` (error
//!   ≤ 5U·A: 2U from each of sin and cos, U from each product, from ω² and
//!   from the difference), scales by a length (+U), adds the two bar terms and
//!   g (+2U), then projects on a unit axis (×√2 for the propagated error, plus
//!   2U·√2 from the axis, 2U·√2 from the dot product): every channel is off the
//!   exact value for the given float angles by at most `18·U·M`.
//! * **Extrapolation.** With weights `w_near, w_far` and `W = |w_near| + |w_far|`
//!   (for a target `r_t`: `W = (|r_far − r_t| + |r_near − r_t|)/|r_far − r_near|`),
//!   the weights are computed to ≤ 3U relative, which costs ≤ 6U·W·M; the
//!   channel errors cost ≤ 18U·W·M and the multiply–add ≤ 2U·W·M. Per
//!   component ≤ 26U·W·M, so the knee vector is off by at most
//!   `δ = √2·26·U·W·M ≤ 37·U·W·M`; we use [`KAPPA`] `= 48` to leave room for
//!   the second-order terms dropped above.
//! * **Angles.** A vector of true length `K` moved by at most `δ < K` turns by
//!   at most `asin(δ/K)`. ψ compares two such vectors; the cross and dot
//!   products and atan2 add a few U, and the reference `wrap(θ2 − θ1)` a few
//!   more (θ up to 7 rad, `TAU` off 2π by 2.4e-16): [`ANGLE_SLACK`] `= 32U`.
//! * **θ1.** The hip extrapolation (target `r = −L1`) sees exactly `g·Y`, so
//!   θ1 is off by at most `asin(δ_hip/g) + ANGLE_SLACK`.
//! * **Lengths (A4).** `| |k_upper| − |k_lower| | ≤ δ_upper + δ_lower` plus one
//!   rounding of each hypot.
//!
//! The claim "ψ and θ1 to 1e-9 rad, lengths to 1e-9 relative" is asserted for
//! every case whose bound above is itself ≤ 1e-9 and whose knee specific force
//! exceeds 1e-3·g (the others are `prop_assume`d away; with well-separated
//! sites they are only samples near free fall). A second property checks
//! the bound itself, with no 1e-9 claim, on arbitrary (also ill-conditioned)
//! site placements.

use std::f64::consts::PI;

use estimator::angle::wrap_pi;
use estimator::batch::{self, SampleColumns};
use estimator::knee::{extrapolate_to_knee, extrapolation_weights, knee_angle_rad};
use estimator::{
    estimate_batch, forward, AccelSample, Bar, Butterworth, CausalFilter, EstimatorConfig,
    Geometry, GeometryError, Invalid, KneeEstimate, KneeEstimator, PendulumState, Site,
    StreamingEstimator, G_MPS2, N_CHANNELS,
};
use proptest::prelude::*;

/// Unit roundoff of f64.
const U: f64 = f64::EPSILON / 2.0;
/// Knee-vector error per unit of `U·W·M` (see the module docs).
const KAPPA: f64 = 48.0;
/// Rounding of the final angle arithmetic and of the reference, rad.
const ANGLE_SLACK: f64 = 32.0 * U;

// ---------------------------------------------------------------------------
// Strategies
// ---------------------------------------------------------------------------

/// An angle in any quadrant, with extra weight on ±π and its neighbours.
fn angle() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -7.0..7.0f64,
        1 => (-1e-6..1e-6f64).prop_map(|d| PI + d),
        1 => (-1e-6..1e-6f64).prop_map(|d| -PI + d),
        1 => prop_oneof![Just(PI), Just(-PI), Just(0.0), Just(PI / 2.0), Just(-PI / 2.0)],
    ]
}

fn omega() -> impl Strategy<Value = f64> {
    prop_oneof![6 => -15.0..=15.0f64, 1 => Just(0.0), 1 => Just(15.0), 1 => Just(-15.0)]
}

fn alpha() -> impl Strategy<Value = f64> {
    prop_oneof![6 => -200.0..=200.0f64, 1 => Just(0.0), 1 => Just(200.0), 1 => Just(-200.0)]
}

fn state() -> impl Strategy<Value = PendulumState> {
    (angle(), angle(), omega(), omega(), alpha(), alpha()).prop_map(|(t1, t2, w1, w2, a1, a2)| {
        PendulumState {
            theta1_rad: t1,
            theta2_rad: t2,
            omega1_radps: w1,
            omega2_radps: w2,
            alpha1_radps2: a1,
            alpha2_radps2: a2,
        }
    })
}

/// Two sites on a bar of length `l`, at least 1 % of the free length apart,
/// in either order (near/far is a naming, not a constraint of eq. 5).
fn site_pair(l: f64) -> impl Strategy<Value = (f64, f64)> {
    (0.005..=0.9f64, 0.1..=1.0f64, any::<bool>()).prop_map(move |(lo, gap, swap)| {
        let hi = lo + (1.0 - lo) * gap;
        let (a, b) = (l * lo, (l * hi).min(l));
        if swap {
            (b, a)
        } else {
            (a, b)
        }
    })
}

/// A valid geometry with sites reasonably apart.
fn geometry() -> impl Strategy<Value = Geometry> {
    (0.2..=1.0f64, 0.2..=1.0f64)
        .prop_flat_map(|(l1, l2)| (Just(l1), Just(l2), site_pair(l2), site_pair(l1)))
        .prop_map(|(l1, l2, (s1, s2), (s3, s4))| {
            Geometry::new(l1, l2, s1, s2, s3, s4).expect("strategy builds valid geometries")
        })
}

/// Any geometry `Geometry::new` accepts, sites anywhere in (0, L] (ill-conditioned ones too).
fn any_geometry() -> impl Strategy<Value = Geometry> {
    (
        0.2..=1.0f64,
        0.2..=1.0f64,
        1e-6..=1.0f64,
        1e-6..=1.0f64,
        1e-6..=1.0f64,
        1e-6..=1.0f64,
    )
        .prop_filter_map("sites too close", |(l1, l2, u1, u2, u3, u4)| {
            Geometry::new(l1, l2, l2 * u1, l2 * u2, l1 * u3, l1 * u4).ok()
        })
}

/// Any f64 with extra weight on the awkward ones.
fn nasty_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => any::<f64>(),
        3 => -100.0..100.0f64,
        1 => prop::sample::select(vec![
            f64::NAN,
            -f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            1e-310,
            0.0,
            -0.0,
            1e300,
            -1e300,
            1e200,
            1e154,
            -1e154,
        ]),
    ]
}

fn mask() -> impl Strategy<Value = u8> {
    prop_oneof![4 => Just(0u8), 1 => any::<u8>(), 1 => (0..8u32).prop_map(|b| 1u8 << b)]
}

// ---------------------------------------------------------------------------
// Error model (see the module docs)
// ---------------------------------------------------------------------------

/// `M`: bound on every specific force and intermediate of the forward model.
fn force_scale(g: &Geometry, s: &PendulumState) -> f64 {
    let a1 = s.alpha1_radps2.abs() + s.omega1_radps * s.omega1_radps;
    let a2 = s.alpha2_radps2.abs() + s.omega2_radps * s.omega2_radps;
    g.upper_length_m() * a1 + g.lower_length_m() * a2 + G_MPS2
}

/// `W = |w_near| + |w_far|` of a linear extrapolation from `r_near`, `r_far` to `r_t`,
/// computed here from its closed form, not with the library.
fn weight_norm(r_near: f64, r_far: f64, r_t: f64) -> f64 {
    ((r_far - r_t).abs() + (r_near - r_t).abs()) / (r_far - r_near).abs()
}

struct Bounds {
    /// Knee-vector error bound, upper and lower bar, m/s².
    delta_upper: f64,
    delta_lower: f64,
    /// Hip-vector error bound, m/s².
    delta_hip: f64,
}

fn bounds(g: &Geometry, s: &PendulumState) -> Bounds {
    let m = force_scale(g, s);
    let r = |site| g.site_r_m(site);
    let w_lower = weight_norm(r(Site::S1), r(Site::S2), 0.0);
    let w_upper = weight_norm(r(Site::S3), r(Site::S4), 0.0);
    let w_hip = weight_norm(r(Site::S3), r(Site::S4), -g.upper_length_m());
    Bounds {
        delta_upper: KAPPA * U * w_upper * m,
        delta_lower: KAPPA * U * w_lower * m,
        delta_hip: KAPPA * U * w_hip * m,
    }
}

/// Largest turn of a vector of length `k` moved by at most `delta`.
fn turn_bound(delta: f64, k: f64) -> f64 {
    if delta >= k {
        PI
    } else {
        (delta / k).asin()
    }
}

/// The knee specific force, inertial frame, written out here (not via forward.rs):
/// the knee moves on a circle of radius L1 about the fixed hip.
fn knee_force_inertial(g: &Geometry, s: &PendulumState) -> (f64, f64) {
    let l1 = g.upper_length_m();
    let (s1, c1) = s.theta1_rad.sin_cos();
    let (w, a) = (s.omega1_radps, s.alpha1_radps2);
    // p = L1 (sin θ1, −cos θ1); p̈ = L1 (α cos θ1 − ω² sin θ1, α sin θ1 + ω² cos θ1).
    (
        l1 * (a * c1 - w * w * s1),
        l1 * (a * s1 + w * w * c1) + G_MPS2,
    )
}

/// Body-frame `(tangential, radial)` specific force on each bar as an explicit
/// linear function of `r`, derived independently of forward.rs:
///
/// * upper bar, `r ∈ [−L1, 0]`: `t(r) = (L1 + r)·α1 + g sin θ1`,
///   `n(r) = −(L1 + r)·ω1² − g cos θ1`;
/// * lower bar: `t(r) = K·y2 + r·α2`, `n(r) = K·z2 − r·ω2²` with the knee force
///   `K` projected through `cos ψ`, `sin ψ` (from products of the bars' sines and
///   cosines, so no rounding of θ2 − θ1 enters).
#[derive(Debug, Clone, Copy)]
struct LinearField {
    /// Value at the knee (r = 0), `(t, n)`.
    at_knee: [f64; 2],
    /// d/dr, `(t, n)`.
    slope: [f64; 2],
}

impl LinearField {
    fn at(&self, r: f64) -> [f64; 2] {
        [
            self.at_knee[0] + self.slope[0] * r,
            self.at_knee[1] + self.slope[1] * r,
        ]
    }
}

fn fields(g: &Geometry, s: &PendulumState) -> (LinearField, LinearField) {
    let l1 = g.upper_length_m();
    let (sn1, cs1) = s.theta1_rad.sin_cos();
    let (sn2, cs2) = s.theta2_rad.sin_cos();
    let (w1, a1) = (s.omega1_radps, s.alpha1_radps2);
    let (w2, a2) = (s.omega2_radps, s.alpha2_radps2);
    let upper = LinearField {
        at_knee: [l1 * a1 + G_MPS2 * sn1, -l1 * w1 * w1 - G_MPS2 * cs1],
        slope: [a1, -w1 * w1],
    };
    let cpsi = cs2 * cs1 + sn2 * sn1;
    let spsi = sn2 * cs1 - cs2 * sn1;
    // y2 = cos ψ·y1 + sin ψ·(−z1)…: in frame 1 the knee's motion term is (L1 α1, −L1 ω1²);
    // turning frame 1 into frame 2: t2 = t1 cos ψ − n1 sin ψ, n2 = t1 sin ψ + n1 cos ψ.
    let (t1m, n1m) = (l1 * a1, -l1 * w1 * w1);
    let lower = LinearField {
        at_knee: [
            t1m * cpsi - n1m * spsi + G_MPS2 * sn2,
            t1m * spsi + n1m * cpsi - G_MPS2 * cs2,
        ],
        slope: [a2, -w2 * w2],
    };
    (upper, lower)
}

/// The eight channels from [`fields`], in the ICD's channel layout.
fn independent_channels(g: &Geometry, s: &PendulumState) -> [f64; N_CHANNELS] {
    let (upper, lower) = fields(g, s);
    let s1 = lower.at(g.site_distance_m(Site::S1));
    let s2 = lower.at(g.site_distance_m(Site::S2));
    let s3 = upper.at(-g.site_distance_m(Site::S3));
    let s4 = upper.at(-g.site_distance_m(Site::S4));
    // a1 S1 t, a2 S2 t, a3 S1 n, a4 S2 n, a5 S3 t, a6 S4 t, a7 S3 n, a8 S4 n.
    [s1[0], s2[0], s1[1], s2[1], s3[0], s4[0], s3[1], s4[1]]
}

/// A rigid-motion state, or arbitrary channels with their masks.
type Item = Result<PendulumState, ([f64; N_CHANNELS], u8, u8)>;

/// The samples of a mix of [`Item`]s: forward-model channels for the states.
fn mixed_samples(g: &Geometry, items: &[Item]) -> Vec<AccelSample> {
    items
        .iter()
        .map(|it| match it {
            Ok(s) => AccelSample::new(forward::ideal_channels(g, s)),
            Err((a, o, m)) => AccelSample {
                accel_mps2: *a,
                overrange: *o,
                missing: *m,
            },
        })
        .collect()
}

fn in_half_open_pi(x: f64) -> bool {
    x > -PI && x <= PI
}

/// Bit-level equality of two estimates (NaN equals NaN).
fn same_estimate(a: &KneeEstimate, b: &KneeEstimate) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

/// Check an estimate of rigid-motion channels against the truth, with the bounds
/// above. Returns the three errors (ψ, θ1, relative length mismatch).
fn check_rigid(
    g: &Geometry,
    s: &PendulumState,
    channels: [f64; N_CHANNELS],
    extra_channel_error: f64,
) -> Result<(f64, f64, f64, f64, f64, f64), TestCaseError> {
    let est =
        KneeEstimator::new(*g, EstimatorConfig::default()).estimate(&AccelSample::new(channels));
    let (kx, ky) = knee_force_inertial(g, s);
    let k = kx.hypot(ky);
    let b = bounds(g, s);
    // Extra channel error (from a second forward model) goes through the same weights.
    let m = force_scale(g, s);
    let scale = |d: f64| d * (1.0 + extra_channel_error / (KAPPA * U * m));
    let (du, dl, dh) = (
        scale(b.delta_upper),
        scale(b.delta_lower),
        scale(b.delta_hip),
    );

    let psi_err = wrap_pi(est.psi_rad - s.psi_rad()).abs();
    let psi_tol = turn_bound(du, k) + turn_bound(dl, k) + ANGLE_SLACK;
    prop_assert!(
        psi_err <= psi_tol,
        "ψ error {psi_err:e} > bound {psi_tol:e} (K = {k})"
    );

    let th1_err = wrap_pi(est.theta1_rad - s.theta1_rad).abs();
    let th1_tol = turn_bound(dh, G_MPS2) + ANGLE_SLACK;
    prop_assert!(
        th1_err <= th1_tol,
        "θ1 error {th1_err:e} > bound {th1_tol:e}"
    );

    let th2_err = wrap_pi(est.theta2_rad - s.theta2_rad).abs();
    prop_assert!(
        th2_err <= psi_tol + th1_tol + ANGLE_SLACK,
        "θ2 error {th2_err:e}"
    );

    let lu = est.knee_upper_mps2[0].hypot(est.knee_upper_mps2[1]);
    let ll = est.knee_lower_mps2[0].hypot(est.knee_lower_mps2[1]);
    let len_err = (lu - ll).abs();
    let len_tol = du + dl + 2.0 * U * (lu + ll);
    prop_assert!(len_err <= len_tol, "A4: |{lu} − {ll}| > {len_tol:e}");
    let mean = 0.5 * (lu + ll);
    let len_rel = if mean > 0.0 { len_err / mean } else { 0.0 };
    let len_rel_tol = if k > du.max(dl) {
        len_tol / (k - du.max(dl))
    } else {
        f64::INFINITY
    };

    // Each knee vector is within δ of K in length, so validity is decided exactly
    // by the default threshold unless K is within δ of it.
    let config = EstimatorConfig::default();
    let min = config.min_specific_force_mps2;
    if k > min + du.max(dl) && du + dl <= config.length_tolerance_mps2 {
        prop_assert!(est.is_valid(), "K = {k} but {:?}", est.invalid);
    } else if k < min - du.max(dl) {
        prop_assert!(
            matches!(est.invalid, Some(Invalid::LowSpecificForce { .. })),
            "K = {k} but {:?}",
            est.invalid
        );
    }
    Ok((
        k,
        psi_err,
        psi_tol.max(th1_tol),
        th1_err,
        len_rel,
        len_rel_tol,
    ))
}

// ---------------------------------------------------------------------------
// Rigid motion: estimate(forward(state)) = state
// ---------------------------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, max_global_rejects: 4000, ..ProptestConfig::default() })]

    /// ψ and θ1 to 1e-9 rad, knee lengths to 1e-9 relative, on well-conditioned cases.
    #[test]
    fn rigid_motion_recovers_psi_theta1_to_1e_9(g in geometry(), s in state()) {
        let (kx, ky) = knee_force_inertial(&g, &s);
        let k = kx.hypot(ky);
        prop_assume!(k > 1e-3 * G_MPS2);
        let (_, psi_err, angle_tol, th1_err, len_rel, len_rel_tol) =
            check_rigid(&g, &s, forward::ideal_channels(&g, &s), 0.0)?;
        // The 1e-9 claim is made where floating point can guarantee it.
        prop_assume!(angle_tol <= 1e-9 && len_rel_tol <= 1e-9);
        prop_assert!(psi_err <= 1e-9, "ψ error {psi_err:e}");
        prop_assert!(th1_err <= 1e-9, "θ1 error {th1_err:e}");
        prop_assert!(len_rel <= 1e-9, "A4 relative mismatch {len_rel:e}");
    }

    /// The error bound holds for every placement of the sites, however close.
    #[test]
    fn rigid_motion_error_within_fp_bound_any_geometry(g in any_geometry(), s in state()) {
        check_rigid(&g, &s, forward::ideal_channels(&g, &s), 0.0)?;
    }

    /// The same on channels built from this file's own linear fields, and the two
    /// forward models agree to their combined rounding.
    #[test]
    fn rigid_motion_independent_forward_model(g in geometry(), s in state()) {
        let mine = independent_channels(&g, &s);
        let theirs = forward::ideal_channels(&g, &s);
        let m = force_scale(&g, &s);
        // forward.rs: ≤ 18U·M per channel (module docs); this file's fields: the
        // same count, with cos ψ, sin ψ from two products (+4U) → ≤ 24U·M.
        let tol = (18.0 + 24.0) * U * m;
        for i in 0..N_CHANNELS {
            prop_assert!((mine[i] - theirs[i]).abs() <= tol,
                "a{}: {} vs {} (tol {tol:e})", i + 1, mine[i], theirs[i]);
        }
        // This model's channel error is ≤ 24U·M, i.e. 6U·M more than assumed in
        // KAPPA: pass it as extra channel error.
        check_rigid(&g, &s, mine, 6.0 * U * m)?;
    }

    // -----------------------------------------------------------------------
    // Arbitrary input: no panic, right reasons, ψ range
    // -----------------------------------------------------------------------

    #[test]
    fn arbitrary_input_never_panics_and_reports_the_right_reason(
        g in prop_oneof![Just(Geometry::nominal()), geometry(), any_geometry()],
        a in prop::array::uniform8(nasty_f64()),
        overrange in mask(),
        missing in mask(),
    ) {
        let est = KneeEstimator::new(g, EstimatorConfig::default())
            .estimate(&AccelSample { accel_mps2: a, overrange, missing });
        prop_assert!(est.psi_rad.is_nan() || in_half_open_pi(est.psi_rad), "ψ = {}", est.psi_rad);
        prop_assert!(est.theta1_rad.is_nan() || in_half_open_pi(est.theta1_rad), "θ1 = {}", est.theta1_rad);
        prop_assert!(est.theta2_rad.is_nan() || in_half_open_pi(est.theta2_rad), "θ2 = {}", est.theta2_rad);
        if est.is_valid() {
            prop_assert!(!est.psi_rad.is_nan(), "valid estimate with NaN ψ: {est:?}");
            prop_assert!(est.valid_psi_rad() == Some(est.psi_rad));
        } else {
            prop_assert!(est.valid_psi_rad().is_none());
        }
        let first_bit = |m: u8| (m.trailing_zeros() + 1) as u8;
        let first_nonfinite = a.iter().position(|v| !v.is_finite());
        if missing != 0 {
            prop_assert_eq!(est.invalid, Some(Invalid::MissingChannel { channel: first_bit(missing) }));
            prop_assert!(est.psi_rad.is_nan());
        } else if let Some(i) = first_nonfinite {
            prop_assert_eq!(est.invalid, Some(Invalid::NonFinite { channel: i as u8 + 1 }));
            prop_assert!(est.psi_rad.is_nan());
        } else if overrange != 0 {
            prop_assert_eq!(est.invalid, Some(Invalid::Overrange { channel: first_bit(overrange) }));
        } else {
            match est.invalid {
                None => {
                    prop_assert!(est.psi_rad.is_finite());
                }
                Some(Invalid::NonFinite { channel }) => {
                    // Finite channels whose extrapolation overflowed.
                    prop_assert_eq!(channel, 0);
                    prop_assert!(est.psi_rad.is_nan());
                }
                Some(Invalid::LowSpecificForce { magnitude_mps2, .. }) => {
                    prop_assert!(magnitude_mps2 < EstimatorConfig::default().min_specific_force_mps2);
                }
                Some(Invalid::LengthMismatch { .. }) => {}
                Some(other) => prop_assert!(false, "unexpected reason {other:?}"),
            }
        }
        if let Some(reason) = est.invalid {
            prop_assert!(Invalid::KINDS.contains(&reason.kind()));
            let _ = reason.to_string();
        }
    }

    /// Masks on otherwise perfect data: the reason names the first flagged channel.
    #[test]
    fn masks_on_good_data(g in geometry(), s in state(), overrange in 1..=255u8, missing in 0..=255u8) {
        let a = forward::ideal_channels(&g, &s);
        let est = KneeEstimator::new(g, EstimatorConfig::default())
            .estimate(&AccelSample { accel_mps2: a, overrange, missing });
        let want = if missing != 0 {
            Invalid::MissingChannel { channel: (missing.trailing_zeros() + 1) as u8 }
        } else {
            Invalid::Overrange { channel: (overrange.trailing_zeros() + 1) as u8 }
        };
        prop_assert_eq!(est.invalid, Some(want));
        prop_assert_eq!(est.invalid.map(|r| r.kind()), Some(if missing != 0 { "missing_channel" } else { "overrange" }));
    }

    /// NaN (or ±inf) on one channel of good data: non_finite naming that channel.
    #[test]
    fn non_finite_channel_on_good_data(
        g in geometry(), s in state(), ch in 0..N_CHANNELS,
        bad in prop::sample::select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY]),
    ) {
        let mut a = forward::ideal_channels(&g, &s);
        a[ch] = bad;
        let est = KneeEstimator::new(g, EstimatorConfig::default()).estimate(&AccelSample::new(a));
        prop_assert_eq!(est.invalid, Some(Invalid::NonFinite { channel: ch as u8 + 1 }));
        prop_assert!(est.psi_rad.is_nan() && est.theta1_rad.is_nan() && est.theta2_rad.is_nan());
    }

    // -----------------------------------------------------------------------
    // Streaming = batch
    // -----------------------------------------------------------------------

    #[test]
    fn streaming_equals_batch(
        g in geometry(),
        items in prop::collection::vec(
            prop_oneof![
                3 => state().prop_map(Ok),
                1 => (prop::array::uniform8(nasty_f64()), mask(), mask()).prop_map(Err),
            ],
            1..200,
        ),
    ) {
        let samples = mixed_samples(&g, &items);
        let est = KneeEstimator::new(g, EstimatorConfig::default());
        let batch = estimate_batch(&est, &samples);
        prop_assert_eq!(batch.len(), samples.len());

        let mut plain = StreamingEstimator::new(est);
        let design = Butterworth::lowpass(2, 5.0, 500.0).expect("valid design");
        let mut filtered = StreamingEstimator::with_lowpass(est, design);
        // The documented filter contract, restated: unwrap the valid ψ, filter, wrap.
        let mut reference = CausalFilter::new(design);
        let mut last: Option<f64> = None;
        for (i, (sample, b)) in samples.iter().zip(&batch).enumerate() {
            let p = plain.update(sample);
            let f = filtered.update(sample);
            prop_assert!(same_estimate(&p.estimate, b), "sample {i}: {:?} vs {:?}", p.estimate, b);
            prop_assert!(same_estimate(&f.estimate, b), "sample {i} (filtered)");
            prop_assert!(same_estimate(b, &est.estimate(sample)), "estimate is not pure");
            prop_assert_eq!(p.filtered_psi_rad, None);
            match b.valid_psi_rad() {
                Some(psi) => {
                    let u = match last { Some(prev) => prev + wrap_pi(psi - prev), None => psi };
                    last = Some(u);
                    let want = wrap_pi(reference.step(u));
                    let got = f.filtered_psi_rad;
                    prop_assert!(got.map(f64::to_bits) == Some(want.to_bits()), "sample {i}: {got:?} vs {want}");
                    prop_assert!(in_half_open_pi(want));
                }
                None => prop_assert_eq!(f.filtered_psi_rad, None),
            }
        }
    }

    /// The batch path over columns equals the per-sample path bit for bit:
    /// ψ, θ1, θ2 (NaN included) and the reason code, on good, nasty and
    /// out-of-range samples (these take the rescaling branch), across blocks.
    #[test]
    fn batch_columns_equal_streaming(
        g in prop_oneof![Just(Geometry::nominal()), geometry(), any_geometry()],
        items in prop::collection::vec(
            prop_oneof![
                4 => state().prop_map(Ok),
                1 => (prop::array::uniform8(nasty_f64()), mask(), mask()).prop_map(Err),
            ],
            0..300,
        ),
    ) {
        let samples = mixed_samples(&g, &items);
        let est = KneeEstimator::new(g, EstimatorConfig::default());
        let columns = SampleColumns::from_samples(&samples);
        let angles = batch::estimate_columns(&est, &columns.columns()).expect("equal lengths");
        let mut streaming = StreamingEstimator::new(est);
        for (i, s) in samples.iter().enumerate() {
            let e = streaming.update(s).estimate;
            prop_assert_eq!(angles.psi_rad[i].to_bits(), e.psi_rad.to_bits(), "ψ of sample {}: {:?}", i, s);
            prop_assert_eq!(angles.theta1_rad[i].to_bits(), e.theta1_rad.to_bits(), "θ1 of sample {}", i);
            prop_assert_eq!(angles.theta2_rad[i].to_bits(), e.theta2_rad.to_bits(), "θ2 of sample {}", i);
            prop_assert_eq!(angles.reason[i], e.invalid.map_or(0, |r| r.code()), "reason of sample {}", i);
            prop_assert_eq!(Invalid::kind_of_code(angles.reason[i]), e.invalid.map(|r| r.kind()));
        }
        // Every kernel this CPU runs (the portable one everywhere) gives
        // the detected kernel's bits.
        for kernel in batch::Kernel::ALL.into_iter().filter(|k| k.is_supported()) {
            let mut other = batch::Angles::zeroed(samples.len());
            est.estimate_columns_with(kernel, &columns.columns(), &mut other.columns_mut())
                .expect("equal lengths");
            for i in 0..samples.len() {
                prop_assert_eq!(other.psi_rad[i].to_bits(), angles.psi_rad[i].to_bits(), "{} ψ {}", kernel.name(), i);
                prop_assert_eq!(other.theta1_rad[i].to_bits(), angles.theta1_rad[i].to_bits(), "{} θ1 {}", kernel.name(), i);
                prop_assert_eq!(other.theta2_rad[i].to_bits(), angles.theta2_rad[i].to_bits(), "{} θ2 {}", kernel.name(), i);
                prop_assert_eq!(other.reason[i], angles.reason[i], "{} reason {}", kernel.name(), i);
            }
        }
    }

    // -----------------------------------------------------------------------
    // Geometry::new
    // -----------------------------------------------------------------------

    #[test]
    fn geometry_accepts_valid(
        l1 in 0.01..10.0f64, l2 in 0.01..10.0f64,
        u in prop::array::uniform4(1e-3..=1.0f64),
    ) {
        let (s1, s2, s3, s4) = (l2 * u[0], l2 * u[1], l1 * u[2], l1 * u[3]);
        // "Clearly distinct": 1e-4 of the bar and ≥ 1e-5 m apart. (Closer pairs are
        // the implementation's call; see geometry_rejects.)
        prop_assume!((s1 - s2).abs() >= 1e-5_f64.max(1e-4 * l2));
        prop_assume!((s3 - s4).abs() >= 1e-5_f64.max(1e-4 * l1));
        let g = Geometry::new(l1, l2, s1, s2, s3, s4);
        prop_assert!(g.is_ok(), "{g:?}");
        let g = g.expect("checked");
        prop_assert_eq!(g.upper_length_m(), l1);
        prop_assert_eq!(g.lower_length_m(), l2);
        for (site, s) in [(Site::S1, s1), (Site::S2, s2), (Site::S3, s3), (Site::S4, s4)] {
            prop_assert_eq!(g.site_distance_m(site), s);
            let want_r = if site.bar() == Bar::Lower { s } else { -s };
            prop_assert_eq!(g.site_r_m(site), want_r);
        }
    }

    #[test]
    fn geometry_rejects(
        base in prop::array::uniform6(0.05..1.0f64),
        which in 0..6usize,
        bad in prop::sample::select(vec![
            0.0, -0.0, -1.0, -1e-300, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::MIN_POSITIVE,
        ]),
        kind in 0..3usize,
    ) {
        // A valid start: bars of 1 m, sites well inside and well apart.
        let mut v = [1.0, 1.0, 0.1 + 0.3 * base[2], 0.6 + 0.3 * base[3], 0.1 + 0.3 * base[4], 0.6 + 0.3 * base[5]];
        prop_assert!(Geometry::new(v[0], v[1], v[2], v[3], v[4], v[5]).is_ok());
        let fields = ["geometry.upper_length", "geometry.lower_length", "sites.s1", "sites.s2", "sites.s3", "sites.s4"];
        match kind {
            0 => {
                // Not a finite positive number.
                v[which] = bad;
                let e = Geometry::new(v[0], v[1], v[2], v[3], v[4], v[5]);
                prop_assert!(matches!(e, Err(GeometryError::NotPositive { field, .. }) if field == fields[which]), "{e:?}");
            }
            1 => {
                // A site beyond its bar (which ∈ sites only).
                let site = 2 + which % 4;
                let bar = if site < 4 { 1 } else { 0 };
                v[site] = v[bar] * (1.0 + 1e-12 + base[0]);
                let e = Geometry::new(v[0], v[1], v[2], v[3], v[4], v[5]);
                prop_assert!(matches!(e, Err(GeometryError::OffBar { field, .. }) if field == fields[site]), "{e:?}");
            }
            _ => {
                // The two sites of one bar equal (exactly, or within a nanometre).
                let (a, b) = if which % 2 == 0 { (2, 3) } else { (4, 5) };
                v[b] = if which < 3 { v[a] } else { v[a] + 1e-9 };
                let e = Geometry::new(v[0], v[1], v[2], v[3], v[4], v[5]);
                prop_assert!(matches!(e, Err(GeometryError::EqualSites { near, far, .. }) if near == fields[a] && far == fields[b]), "{e:?}");
            }
        }
    }

    // -----------------------------------------------------------------------
    // Eq. 5 on an explicit linear field
    // -----------------------------------------------------------------------

    /// `a(r) = a0 + k·r` built here; eq. 5 and the weights must reproduce `a0`
    /// and `a(r_t)` to the error of the arithmetic.
    #[test]
    fn eq5_reproduces_linear_field(
        a0 in -1e3..1e3f64, k in -1e4..1e4f64,
        r1 in -1.0..1.0f64, r2 in -1.0..1.0f64, rt in -1.5..1.5f64,
    ) {
        prop_assume!((r2 - r1).abs() > 1e-3);
        let a = |r: f64| a0 + k * r;
        // S = |a0| + |k|·max|r|; each a(r_i) is off by ≤ 2U·S. With
        // W0 = (|r1| + |r2|)/|r2 − r1| ≥ 1, eq. 5 (r2 a1 − r1 a2)/(r2 − r1) is off by
        // ≤ 2U·S·W0 (inputs) + U·S·W0 (products) + U·S·W0 (difference)
        // + 2U·S (r2 − r1 and the division) ≤ 6U·S·W0. The weights are ≤ 3U
        // relative off (w_near = 1 − w_far: ≤ 3U|w_far| + U|w_near|), costing
        // ≤ 6U·W·S, inputs 2U·W·S, the multiply–add 2U·W·S: ≤ 10U·W·S, and the
        // reference a0 + k·r_t itself 2U·S.
        let r_max = r1.abs().max(r2.abs()).max(rt.abs());
        let s_scale = a0.abs() + k.abs() * r_max;
        let knee = extrapolate_to_knee(a(r1), r1, a(r2), r2);
        let tol0 = 8.0 * U * s_scale * weight_norm(r1, r2, 0.0);
        prop_assert!((knee - a0).abs() <= tol0, "eq. 5: {knee} vs {a0} (tol {tol0:e})");

        let (wn, wf) = extrapolation_weights(r1, r2, rt);
        let at = wn * a(r1) + wf * a(r2);
        let want = a0 + k * rt;
        let tolt = 12.0 * U * s_scale * weight_norm(r1, r2, rt) + 2.0 * U * s_scale;
        prop_assert!((at - want).abs() <= tolt, "weights: {at} vs {want} (tol {tolt:e})");
        // The weights sum to one (w_near is computed as 1 − w_far).
        prop_assert!((wn + wf - 1.0).abs() <= 2.0 * U * (wn.abs() + wf.abs() + 1.0));
        // At the two sites the weights are exactly (1, 0) and (0, 1).
        prop_assert_eq!(extrapolation_weights(r1, r2, r1), (1.0, 0.0));
        prop_assert_eq!(extrapolation_weights(r1, r2, r2), (0.0, 1.0));
        // Target 0: weights and eq. 5 agree.
        let (w0n, w0f) = extrapolation_weights(r1, r2, 0.0);
        let tolw0 = 12.0 * U * s_scale * weight_norm(r1, r2, 0.0);
        prop_assert!((w0n * a(r1) + w0f * a(r2) - knee).abs() <= tol0 + tolw0);
    }

    /// Eq. 5 applied to the two bars' own linear fields (kinematics, not forward.rs)
    /// gives the knee specific force of each bar, and those have the same length.
    #[test]
    fn eq5_on_kinematic_fields(g in geometry(), s in state()) {
        let (upper, lower) = fields(&g, &s);
        let m = force_scale(&g, &s);
        let est = KneeEstimator::new(g, EstimatorConfig::default())
            .estimate(&AccelSample::new(independent_channels(&g, &s)));
        let b = bounds(&g, &s);
        let extra = 6.0 / KAPPA + 1.0; // this model's channels: 24U·M instead of 18U·M
        for c in 0..2 {
            prop_assert!((est.knee_upper_mps2[c] - upper.at_knee[c]).abs() <= extra * b.delta_upper + 24.0 * U * m);
            prop_assert!((est.knee_lower_mps2[c] - lower.at_knee[c]).abs() <= extra * b.delta_lower + 24.0 * U * m);
        }
        let (kx, ky) = knee_force_inertial(&g, &s);
        let k = kx.hypot(ky);
        let lu = upper.at_knee[0].hypot(upper.at_knee[1]);
        let ll = lower.at_knee[0].hypot(lower.at_knee[1]);
        prop_assert!((lu - k).abs() <= 32.0 * U * m && (ll - k).abs() <= 32.0 * U * m, "{lu} {ll} {k}");
    }
}

// ---------------------------------------------------------------------------
// Deterministic corner cases
// ---------------------------------------------------------------------------

#[test]
fn psi_at_exactly_pi_is_pi_not_minus_pi() {
    // Knee vectors exactly opposite in the two frames: ψ = π, never −π.
    for (u, l) in [
        ([1.0, 0.0], [-1.0, 0.0]),
        ([0.0, 1.0], [0.0, -1.0]),
        ([-0.0, 2.0], [0.0, -2.0]),
    ] {
        let psi = knee_angle_rad(u, l);
        assert_eq!(psi, PI, "{u:?} {l:?}");
    }
}

#[test]
fn huge_finite_channels_are_not_valid_with_nan_psi() {
    // Regression: 1e200 on every channel gave equal-length knee vectors and a
    // cross product inf − inf = NaN, i.e. a *valid* estimate with NaN ψ.
    let est = KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default())
        .estimate(&AccelSample::new([1e200; 8]));
    assert!(!est.is_valid() || est.psi_rad.is_finite(), "{est:?}");
    assert!(est.psi_rad.is_nan() || in_half_open_pi(est.psi_rad));
}

#[test]
fn theta1_never_minus_pi() {
    // Regression: a tangential hip component of −0.0 with the bar pointing up made
    // atan2 return −π, outside the documented (−π, π].
    let est = KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default()).estimate(
        &AccelSample::new([0.0, 0.0, -9.8, -9.8, 0.0, -0.0, 9.8, 9.8]),
    );
    assert!(in_half_open_pi(est.theta1_rad), "{est:?}");
    assert!(in_half_open_pi(est.theta2_rad), "{est:?}");
}

#[test]
fn hanging_at_rest() {
    let g = Geometry::nominal();
    let s = PendulumState::default();
    let a = forward::ideal_channels(&g, &s);
    // ICD: hanging at rest, tangential channels read 0, radial −g (z points down).
    assert_eq!(a, [0.0, 0.0, -G_MPS2, -G_MPS2, 0.0, 0.0, -G_MPS2, -G_MPS2]);
    let est = KneeEstimator::new(g, EstimatorConfig::default()).estimate(&AccelSample::new(a));
    assert!(est.is_valid());
    assert_eq!(est.psi_rad, 0.0);
    assert_eq!(est.theta1_rad, 0.0);
}

#[test]
fn batch_columns_of_unequal_length_are_refused() {
    let est = KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default());
    let mut columns = SampleColumns::from_samples(&[AccelSample::default(); 5]);
    columns.accel_mps2[3].pop();
    let err = batch::estimate_columns(&est, &columns.columns()).expect_err("a4 is short");
    assert_eq!(
        (err.column.as_str(), err.len, err.expected),
        ("accel_mps2[3]", 4, 5)
    );
    let columns = SampleColumns::from_samples(&[AccelSample::default(); 5]);
    let mut out = batch::Angles::zeroed(4);
    let err = est
        .estimate_columns(&columns.columns(), &mut out.columns_mut())
        .expect_err("outputs too short");
    assert_eq!(err.column, "psi_rad");
}
