//! The paper's error analysis (issue 9, items 4 and 5): sensitivity
//! coefficients of eq. 9 and the error budget of eqs. 11–13, checked against
//! arithmetic that does not go through `sensitivity` or `budget`.
//!
//! # Where the tolerances come from
//!
//! Along one channel the knee angle is the angle `φ` of a bar's knee vector
//! `K` moved along a unit axis by `w·δ` (`w` the channel's eq. 5 weight).
//! Parametrise that line by its distance `x` from the foot of the
//! perpendicular from the origin, `p` the distance of the line from the
//! origin and `ρ = √(p² + x²) = |K|`: `φ = atan(x/p) + const`, so
//!
//! * `φ'' = −2px/ρ⁴`, `|φ''| ≤ 1/ρ²` (as `2|px| ≤ ρ²`);
//! * `φ''' = p(6x² − 2p²)/ρ⁶`, `|φ'''| ≤ 2/ρ³` (the maximum of
//!   `|cos α (6 sin²α − 2 cos²α)|` is 2).
//!
//! On a segment of half-length `|w|·h` around `K` the vector stays longer than
//! `ρ_min = |K| − |w|·h`. Taylor's theorem then bounds
//!
//! * the first-order prediction: `|Δψ − S·δ| ≤ ½·w²δ²/ρ_min²`;
//! * the one-sided difference: `|[ψ(+h) − ψ(0)]/h − S| ≤ ½·w²h/ρ_min²`;
//! * the central difference: `|[ψ(+h) − ψ(−h)]/2h − S| ≤ w³h²/(3·ρ_min³)`.
//!
//! Monte-Carlo std estimates over `N` independent draws have a relative
//! standard error of about `1/√(2N)`; with `N = 10 000` that is 0.7 %, far
//! inside the 10 % allowed.

use std::f64::consts::PI;

use estimator::angle::wrap_pi;
use estimator::budget::{ErrorSpec, SourceSpec, SpecError};
use estimator::sensitivity::{
    analytic, series, Coefficients, Numeric, Perturbation, SensitivityError, SOURCE_NAMES,
};
use estimator::{
    forward, AccelSample, EstimatorConfig, Geometry, Invalid, KneeEstimator, PendulumState, Site,
    G_MPS2, N_CHANNELS,
};

/// xorshift64* with Box–Muller: a seeded normal generator with no crate.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in (0, 1).
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }
}

/// A kinematic swing sampled at 200 Hz with exact derivatives:
/// `θ1 = A1·sin(2π·0.8 t)`, `ψ = ψ0 + Aψ·sin(2π·1.3 t)`.
fn swing(theta1_amp: f64, psi0: f64, psi_amp: f64, n: usize) -> Vec<PendulumState> {
    let (w1, w2) = (2.0 * PI * 0.8, 2.0 * PI * 1.3);
    (0..n)
        .map(|k| {
            let t = k as f64 / 200.0;
            let (s1, c1) = (w1 * t).sin_cos();
            let (s2, c2) = (w2 * t).sin_cos();
            let (th1, om1, al1) = (
                theta1_amp * s1,
                theta1_amp * w1 * c1,
                -theta1_amp * w1 * w1 * s1,
            );
            let (ps, omp, alp) = (
                psi0 + psi_amp * s2,
                psi_amp * w2 * c2,
                -psi_amp * w2 * w2 * s2,
            );
            PendulumState {
                theta1_rad: th1,
                theta2_rad: th1 + ps,
                omega1_radps: om1,
                omega2_radps: om1 + omp,
                alpha1_radps2: al1,
                alpha2_radps2: al1 + alp,
            }
        })
        .collect()
}

/// The hanging rig swinging a little: the knee vector stays near the radial axes.
fn small_swing() -> Vec<PendulumState> {
    swing(0.1, 0.0, 0.1, 2000)
}

/// A large, fast swing: the knee vector turns well away from the radial axes.
fn large_swing() -> Vec<PendulumState> {
    swing(0.8, 0.5, 0.6, 2000)
}

fn samples_of(geometry: &Geometry, states: &[PendulumState]) -> Vec<AccelSample> {
    states
        .iter()
        .map(|s| AccelSample::new(forward::ideal_channels(geometry, s)))
        .collect()
}

fn nominal_estimator() -> KneeEstimator {
    KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default())
}

/// Random rigid states whose knee vectors are at least 2 m/s² long.
fn random_states(seed: u64, n: usize) -> Vec<PendulumState> {
    let mut rng = Rng(seed);
    let est = nominal_estimator();
    let mut out = Vec::new();
    while out.len() < n {
        let s = PendulumState {
            theta1_rad: rng.range(-PI, PI),
            theta2_rad: rng.range(-PI, PI),
            omega1_radps: rng.range(-4.0, 4.0),
            omega2_radps: rng.range(-4.0, 4.0),
            alpha1_radps2: rng.range(-20.0, 20.0),
            alpha2_radps2: rng.range(-20.0, 20.0),
        };
        let e = est.estimate(&AccelSample::new(forward::ideal_channels(
            &Geometry::nominal(),
            &s,
        )));
        let len = |v: [f64; 2]| v[0].hypot(v[1]);
        if e.is_valid() && len(e.knee_upper_mps2) >= 2.0 && len(e.knee_lower_mps2) >= 2.0 {
            out.push(s);
        }
    }
    out
}

/// Eq. 5 weight of channel `i` on the nominal rig (1.5 near, −0.5 far),
/// computed from the site distances by hand.
fn nominal_weight(i: usize) -> f64 {
    let (near, far) = (0.10, 0.30);
    match i {
        // a1, a3 (S1) and a5, a7 (S3) are near sites.
        0 | 2 | 4 | 6 => far / (far - near),
        _ => -near / (far - near),
    }
}

/// Length of the knee vector channel `i` feeds (a1–a4 lower, a5–a8 upper).
fn bar_knee_length(est: &estimator::KneeEstimate, i: usize) -> f64 {
    let v = if i < 4 {
        est.knee_lower_mps2
    } else {
        est.knee_upper_mps2
    };
    v[0].hypot(v[1])
}

#[test]
fn hanging_at_rest_by_hand() {
    // Hanging still: both knee vectors are (t, r) = (0, −g). A channel error δ
    // on a tangential channel turns its bar's vector by w·δ/g; the lower bar
    // turning counter-clockwise in its own frame reads as θ2 larger (ψ up),
    // the upper bar as θ1 larger (ψ down). Radial channels and (with equal
    // readings at both sites) distances cost nothing to first order.
    let est = nominal_estimator();
    let sample = AccelSample::new(forward::ideal_channels(
        &Geometry::nominal(),
        &PendulumState::default(),
    ));
    let s = analytic(&est, &sample).expect("valid");
    let g = G_MPS2;
    let psi = [1.5 / g, -0.5 / g, 0.0, 0.0, -1.5 / g, 0.5 / g, 0.0, 0.0];
    // θ1 from the hip: weights (s_far − L1)/d = −0.5 near, (L1 − s_near)/d = 1.5 far.
    let theta1 = [0.0, 0.0, 0.0, 0.0, -0.5 / g, 1.5 / g, 0.0, 0.0];
    for i in 0..N_CHANNELS {
        assert!(
            (s.psi.channel_rad_per_mps2[i] - psi[i]).abs() < 1e-15,
            "ψ a{}",
            i + 1
        );
        assert!(
            (s.theta1.channel_rad_per_mps2[i] - theta1[i]).abs() < 1e-15,
            "θ1 a{}",
            i + 1
        );
    }
    for j in 0..4 {
        assert!(s.psi.site_rad_per_m[j].abs() < 1e-12);
        assert!(s.theta1.site_rad_per_m[j].abs() < 1e-12);
    }
}

#[test]
fn analytic_matches_fine_differences_within_one_percent() {
    // With steps of 1e-4 m/s² and 1e-7 m, central differences are exact to
    // about 1e-9 relative (truncation (w·h/|K|)², rounding 1e-16/h): any
    // disagreement above 1 % is an error in the closed form.
    let est = nominal_estimator();
    let fine = Perturbation {
        accel_mps2: 1e-4,
        distance_m: 1e-7,
        central: true,
    };
    let numeric = Numeric::new(est, fine).expect("steps");
    let mut checked = 0;
    for state in random_states(0x9e37_79b9_7f4a_7c15, 500) {
        let sample = AccelSample::new(forward::ideal_channels(&Geometry::nominal(), &state));
        let a = analytic(&est, &sample).expect("valid");
        let n = numeric.at(&sample).expect("valid");
        for (which, ca, cn) in [("ψ", a.psi, n.psi), ("θ1", a.theta1, n.theta1)] {
            let (ca, cn) = (ca.to_array(), cn.to_array());
            let scale =
                |r: std::ops::Range<usize>| ca[r].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            let (ch_scale, site_scale) = (scale(0..8), scale(8..12));
            for k in 0..12 {
                let floor = 1e-6 * if k < 8 { ch_scale } else { site_scale } + 1e-9;
                assert!(
                    (ca[k] - cn[k]).abs() <= 0.01 * ca[k].abs() + floor,
                    "{which} {}: analytic {} numeric {} at {state:?}",
                    SOURCE_NAMES[k],
                    ca[k],
                    cn[k]
                );
            }
        }
        checked += 1;
    }
    assert_eq!(checked, 500);
}

#[test]
fn paper_steps_differ_from_the_derivative_by_the_taylor_bounds() {
    // The paper's 1 m/s² is not small against |K| ≈ g: the one-sided
    // difference is off by up to ½·w²h/ρ_min², the central one by
    // w³h²/(3ρ_min³) (module docs). Both bounds must hold at every sample,
    // and the central one must be the tighter method.
    let est = nominal_estimator();
    let one_sided = Numeric::new(est, Perturbation::PAPER).expect("steps");
    let central = Numeric::new(est, Perturbation::PAPER_CENTRAL).expect("steps");
    let h = 1.0;
    let (mut worst_one, mut worst_central) = (0.0_f64, 0.0_f64);
    for states in [small_swing(), large_swing(), random_states(7, 300)] {
        for sample in samples_of(&Geometry::nominal(), &states) {
            let e = est.estimate(&sample);
            let a = analytic(&est, &sample).expect("valid");
            let o = one_sided.at(&sample).expect("valid");
            let c = central.at(&sample).expect("valid");
            for i in 0..N_CHANNELS {
                let w = nominal_weight(i);
                let rho_min = bar_knee_length(&e, i) - w.abs() * h;
                assert!(rho_min > 0.0);
                let s = a.psi.channel_rad_per_mps2[i];
                let d_one = (o.psi.channel_rad_per_mps2[i] - s).abs();
                let d_central = (c.psi.channel_rad_per_mps2[i] - s).abs();
                assert!(
                    d_one <= 0.5 * w * w * h / (rho_min * rho_min) + 1e-12,
                    "a{}",
                    i + 1
                );
                assert!(d_central <= w.abs().powi(3) * h * h / (3.0 * rho_min.powi(3)) + 1e-12);
                worst_one = worst_one.max(d_one);
                worst_central = worst_central.max(d_central);
            }
        }
    }
    assert!(
        worst_central < 0.5 * worst_one,
        "{worst_central} vs {worst_one}"
    );
}

#[test]
fn channel_sensitivity_predicts_the_change_to_second_order() {
    let est = nominal_estimator();
    for state in random_states(11, 200) {
        let sample = AccelSample::new(forward::ideal_channels(&Geometry::nominal(), &state));
        let e0 = est.estimate(&sample);
        let s = analytic(&est, &sample).expect("valid");
        for i in 0..N_CHANNELS {
            let w = nominal_weight(i);
            for delta in [0.2, -0.1, 0.05, 0.01] {
                let mut moved = sample;
                moved.accel_mps2[i] += delta;
                let dpsi = wrap_pi(est.estimate(&moved).psi_rad - e0.psi_rad);
                let rho_min = bar_knee_length(&e0, i) - w.abs() * delta.abs();
                let bound = 0.5 * (w * delta).powi(2) / (rho_min * rho_min);
                let residual = (dpsi - s.psi.channel_rad_per_mps2[i] * delta).abs();
                assert!(
                    residual <= bound + 1e-14,
                    "a{} δ {delta}: {residual} > {bound}",
                    i + 1
                );
            }
        }
    }
}

#[test]
fn site_error_means_true_distance_minus_the_rig_files() {
    // Move the *true* site by δ (readings from the moved geometry, estimator
    // on the nominal rig file): the knee error must be S_s·δ, with the
    // residual shrinking as δ² (halving δ divides it by about 4). Nothing
    // here goes through the sensitivity code's own perturbation.
    let est = nominal_estimator();
    let nominal = Geometry::nominal();
    for state in random_states(23, 50) {
        let s = analytic(
            &est,
            &AccelSample::new(forward::ideal_channels(&nominal, &state)),
        )
        .expect("valid");
        for site in Site::ALL {
            let coefficient = s.psi.site_rad_per_m[site as usize];
            let theta1_coefficient = s.theta1.site_rad_per_m[site as usize];
            let error_at = |delta: f64| {
                let mut d = Site::ALL.map(|x| nominal.site_distance_m(x));
                d[site as usize] += delta;
                let truth = Geometry::new(0.4, 0.4, d[0], d[1], d[2], d[3]).expect("geometry");
                let e = est.estimate(&AccelSample::new(forward::ideal_channels(&truth, &state)));
                (
                    wrap_pi(e.psi_rad - state.psi_rad()),
                    wrap_pi(e.theta1_rad - state.theta1_rad),
                )
            };
            for delta in [2e-4, -2e-4] {
                let (psi_err, theta1_err) = error_at(delta);
                let (psi_half, _) = error_at(delta / 2.0);
                let r = (psi_err - coefficient * delta).abs();
                let r_half = (psi_half - coefficient * delta / 2.0).abs();
                // Relative second-order size ~ δ/(s_far − s_near) = 1e-3.
                assert!(
                    r <= 0.01 * (coefficient * delta).abs() + 1e-12,
                    "{site:?} δ {delta}"
                );
                if r > 1e-11 {
                    assert!(
                        (3.0..5.0).contains(&(r / r_half)),
                        "{site:?}: not second order"
                    );
                }
                assert!(
                    (theta1_err - theta1_coefficient * delta).abs()
                        <= 0.01 * (theta1_coefficient * delta).abs() + 1e-12
                );
            }
        }
    }
}

#[test]
fn near_radial_knee_vector_the_papers_findings_hold() {
    // Hanging, small swing: the knee vectors stay near the radial axes.
    let est = nominal_estimator();
    let states = small_swing();
    let samples = samples_of(&Geometry::nominal(), &states);
    let ser = series(&est, Perturbation::PAPER, &samples).expect("series");
    assert_eq!(ser.points.len(), samples.len());
    for p in &ser.points {
        let c = p.analytic.psi.channel_rad_per_mps2;
        let s = p.analytic.psi.site_rad_per_m;
        // A13: tangential (a1, a2, a5, a6) above radial (a3, a4, a7, a8) at the same site.
        for (t, r) in [(0, 2), (1, 3), (4, 6), (5, 7)] {
            assert!(
                c[t].abs() > c[r].abs(),
                "A13 a{} vs a{} at {}",
                t + 1,
                r + 1,
                p.index
            );
        }
        // Near-knee channels above far ones (eq. 5 weights 1.5 vs 0.5).
        for (near, far) in [(0, 1), (2, 3), (4, 5), (6, 7)] {
            assert!(c[near].abs() >= c[far].abs());
        }
        // A14: near-knee sites above far ones.
        assert!(s[0].abs() >= s[1].abs() && s[2].abs() >= s[3].abs());
    }
    let summary = ser.summary();
    let std = |k: &str| summary.per_unit[k].analytic_std;
    assert!(
        std("s1") > std("s2") && std("s3") > std("s4"),
        "A14 over the motion"
    );
    // A large swing leaves that regime: somewhere a radial channel outweighs
    // its tangential twin, so the check above is not vacuous.
    let large = series(
        &est,
        Perturbation::PAPER,
        &samples_of(&Geometry::nominal(), &large_swing()),
    )
    .expect("series");
    assert!(large.points.iter().any(|p| {
        let c = p.analytic.psi.channel_rad_per_mps2;
        c[2].abs() > c[0].abs()
    }));
}

#[test]
fn series_skips_invalid_samples_and_summarises_them() {
    let est = nominal_estimator();
    let mut samples = samples_of(&Geometry::nominal(), &small_swing()[..100]);
    samples[10].missing = 1 << 3;
    samples[20] = AccelSample::new([0.0; N_CHANNELS]); // free fall
    samples[30].accel_mps2[5] = f64::NAN;
    let ser = series(&est, Perturbation::PAPER, &samples).expect("series");
    assert_eq!(ser.points.len(), 97);
    assert!(ser.points.iter().all(|p| ![10, 20, 30].contains(&p.index)));
    assert_eq!(ser.skipped.get("missing_channel"), Some(&1));
    assert_eq!(ser.skipped.get("low_specific_force"), Some(&1));
    assert_eq!(ser.skipped.get("non_finite"), Some(&1));
    let summary = ser.summary();
    assert_eq!(summary.valid_samples, 97);
    let keys: Vec<&str> = summary.per_unit.keys().map(|k| k.as_str()).collect();
    assert_eq!(keys, SOURCE_NAMES.to_vec());
    // Mean and population std of a1 by hand.
    let v: Vec<f64> = ser
        .points
        .iter()
        .map(|p| p.numeric.psi.channel_rad_per_mps2[0])
        .collect();
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
    assert!((summary.per_unit["a1"].numeric_mean - mean).abs() < 1e-15);
    assert!((summary.per_unit["a1"].numeric_std - std).abs() < 1e-15);
    // The field names the JSON report needs.
    let text = toml::to_string(&summary).expect("serialise");
    for key in [
        "[per_unit.a1]",
        "[per_unit.s4]",
        "analytic_mean",
        "analytic_std",
        "numeric_mean",
        "numeric_std",
    ] {
        assert!(text.contains(key), "{key} in\n{text}");
    }
    // An invalid sample has no sensitivity, with the estimator's reason.
    assert!(matches!(
        analytic(&est, &samples[20]),
        Err(Invalid::LowSpecificForce { .. })
    ));
}

#[test]
fn perturbation_steps_are_checked() {
    let est = nominal_estimator();
    for bad in [0.0, -1.0, f64::NAN] {
        let p = Perturbation {
            accel_mps2: bad,
            ..Perturbation::PAPER
        };
        assert!(matches!(
            Numeric::new(est, p),
            Err(SensitivityError::BadStep {
                field: "accel_mps2",
                ..
            })
        ));
    }
    // A far site at the bar's end cannot grow: it is differenced at s − h.
    let g = Geometry::new(0.4, 0.4, 0.1, 0.4, 0.1, 0.4).expect("geometry");
    let est = KneeEstimator::new(g, EstimatorConfig::default());
    let numeric = Numeric::new(est, Perturbation::PAPER_CENTRAL).expect("falls back");
    let state = random_states(5, 1)[0];
    let sample = AccelSample::new(forward::ideal_channels(&g, &state));
    let (a, n) = (
        analytic(&est, &sample).expect("valid"),
        numeric.at(&sample).expect("valid"),
    );
    for j in [1, 3] {
        let (sa, sn) = (a.psi.site_rad_per_m[j], n.psi.site_rad_per_m[j]);
        assert!(
            (sa - sn).abs() <= 0.05 * sa.abs() + 1e-9,
            "s{}: {sa} vs {sn}",
            j + 1
        );
    }
}

// ---------------------------------------------------------------- budget

fn spec_from(text: &str) -> Result<ErrorSpec, toml::de::Error> {
    toml::from_str(text)
}

/// Knee errors of the estimator over a motion with noisy channels:
/// `noise(rng) → per-channel error`, `reps` passes.
fn monte_carlo(
    states: &[PendulumState],
    reps: usize,
    seed: u64,
    mut noise: impl FnMut(&mut Rng) -> [f64; N_CHANNELS],
) -> Vec<f64> {
    let est = nominal_estimator();
    let mut rng = Rng(seed);
    let mut errors = Vec::new();
    for _ in 0..reps {
        for s in states {
            let mut a = forward::ideal_channels(&Geometry::nominal(), s);
            for (x, n) in a.iter_mut().zip(noise(&mut rng)) {
                *x += n;
            }
            let e = est.estimate(&AccelSample::new(a));
            assert!(e.is_valid());
            errors.push(wrap_pi(e.psi_rad - s.psi_rad()));
        }
    }
    errors
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
    (mean, var.sqrt())
}

fn psi_coefficients(states: &[PendulumState]) -> Vec<Coefficients> {
    let ser = series(
        &nominal_estimator(),
        Perturbation::PAPER,
        &samples_of(&Geometry::nominal(), states),
    )
    .expect("series");
    assert_eq!(ser.points.len(), states.len());
    ser.points.iter().map(|p| p.analytic.psi).collect()
}

#[test]
fn budget_white_noise_matches_monte_carlo_within_ten_percent() {
    let sigma = 0.05;
    let spec = spec_from(
        &(1..=8)
            .map(|i| format!("[channels.a{i}]\nmean = 0.0\nstd = {sigma}\n"))
            .collect::<String>(),
    )
    .expect("toml");
    let model = spec.validate().expect("valid");
    for states in [large_swing(), small_swing()] {
        let coefficients = psi_coefficients(&states);
        let budget = model.predict(&coefficients).expect("samples");
        assert_eq!(budget.samples, states.len());
        // Independent arithmetic of the prediction: no correlation, zero means.
        let by_hand = (coefficients
            .iter()
            .map(|c| {
                c.channel_rad_per_mps2
                    .iter()
                    .map(|s| (s * sigma).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / coefficients.len() as f64)
            .sqrt();
        assert!((budget.predicted.std_rad - by_hand).abs() <= 1e-12 * by_hand);
        assert_eq!(budget.predicted.mean_rad, 0.0);
        let errors = monte_carlo(&states, 5, 0x1234_5678, |rng| {
            std::array::from_fn(|_| sigma * rng.normal())
        });
        let (mean, std) = mean_std(&errors);
        let predicted = budget.predicted.std_rad;
        assert!(
            (std / predicted - 1.0).abs() < 0.10,
            "MC {std} vs predicted {predicted}"
        );
        assert!(
            mean.abs() < 5.0 * std / (errors.len() as f64).sqrt(),
            "mean {mean}"
        );
    }
}

#[test]
fn budget_bias_gives_the_systematic_part() {
    // A constant bias μ on a1: the knee error is S_a1·μ per sample, off by at
    // most ½(w·μ)²/ρ_min² (module docs); mean and std over the motion move
    // by no more than that.
    let mu = 0.2;
    let model = spec_from(&format!("[channels.a1]\nmean = {mu}\n"))
        .expect("toml")
        .validate()
        .expect("valid");
    let states = large_swing();
    let coefficients = psi_coefficients(&states);
    let budget = model.predict(&coefficients).expect("samples");
    assert_eq!(budget.random_std_rad, 0.0);
    let est = nominal_estimator();
    let mut errors = Vec::new();
    let mut worst_bound = 0.0_f64;
    for (s, c) in states.iter().zip(&coefficients) {
        let mut a = forward::ideal_channels(&Geometry::nominal(), s);
        let e0 = est.estimate(&AccelSample::new(a));
        a[0] += mu;
        let e = est.estimate(&AccelSample::new(a));
        let error = wrap_pi(e.psi_rad - s.psi_rad());
        let rho_min = bar_knee_length(&e0, 0) - 1.5 * mu;
        let bound = 0.5 * (1.5 * mu / rho_min).powi(2);
        assert!((error - c.channel_rad_per_mps2[0] * mu).abs() <= bound + 1e-15);
        errors.push(error);
        worst_bound = worst_bound.max(bound);
    }
    let (mean, std) = mean_std(&errors);
    assert!((mean - budget.predicted.mean_rad).abs() <= worst_bound);
    assert!((std - budget.predicted.std_rad).abs() <= worst_bound);
    assert!((budget.predicted.std_rad - budget.systematic_std_rad).abs() < 1e-15);
    // The spread over the motion is well above what the check allows.
    assert!(budget.predicted.std_rad > 5.0 * worst_bound);
    assert!(budget.predicted.mean_rad > 5.0 * worst_bound);
    let alone = budget.per_source["a1"];
    assert!((alone.mean_rad - budget.predicted.mean_rad).abs() < 1e-15);
}

#[test]
fn budget_site_mean_uses_the_board_files_sign() {
    // sites.s1.mean = +2 mm: the true S1 is 2 mm further from the knee than
    // the rig file says. Simulate exactly that and compare.
    let delta = 2e-3;
    let model = spec_from(&format!("[sites.s1]\nmean = {delta}\n"))
        .expect("toml")
        .validate()
        .expect("valid");
    let states = large_swing();
    let budget = model.predict(&psi_coefficients(&states)).expect("samples");
    let truth = Geometry::new(0.4, 0.4, 0.1 + delta, 0.3, 0.1, 0.3).expect("geometry");
    let est = nominal_estimator();
    let errors: Vec<f64> = states
        .iter()
        .map(|s| {
            wrap_pi(
                est.estimate(&AccelSample::new(forward::ideal_channels(&truth, s)))
                    .psi_rad
                    - s.psi_rad(),
            )
        })
        .collect();
    let (mean, std) = mean_std(&errors);
    // Second order in δ/(s2 − s1) = 1 %: allow 3 % of the predicted spread.
    let tol = 0.03 * budget.predicted.std_rad;
    assert!(
        (mean - budget.predicted.mean_rad).abs() <= tol,
        "{mean} vs {}",
        budget.predicted.mean_rad
    );
    assert!(
        (std - budget.predicted.std_rad).abs() <= tol,
        "{std} vs {}",
        budget.predicted.std_rad
    );
    assert!(
        budget.predicted.mean_rad.abs() > 1e-4,
        "the mean must not vanish here"
    );
}

#[test]
fn correlation_of_cancelling_channels_reduces_the_std_as_the_formula_says() {
    // Near hanging, a1 and a5 (the near tangential channels of the two bars)
    // have opposite sensitivities (+1.5/g and −1.5/g at rest): a common error
    // on both (ρ = +1) nearly cancels. Per sample the formula gives
    // σ²(S1² + S5² + 2ρ S1 S5); over the small swing it leaves 0.2 % of the
    // uncorrelated std, over a 0.3 rad swing 4 %.
    let sigma = 0.02;
    let uncorrelated = "[channels.a1]\nstd = 0.02\n[channels.a5]\nstd = 0.02\n";
    let correlated = format!("{uncorrelated}[correlation]\n\"a1,a5\" = 1.0\n");
    let m0 = spec_from(uncorrelated)
        .expect("toml")
        .validate()
        .expect("valid");
    let m1 = spec_from(&correlated)
        .expect("toml")
        .validate()
        .expect("valid");
    for (states, max_ratio) in [(small_swing(), 0.01), (swing(0.3, 0.2, 0.3, 2000), 0.1)] {
        let c = psi_coefficients(&states);
        let (b0, b1) = (m0.predict(&c).expect("n"), m1.predict(&c).expect("n"));
        let by_hand = |rho: f64| {
            (c.iter()
                .map(|k| {
                    let (s1, s5) = (k.channel_rad_per_mps2[0], k.channel_rad_per_mps2[4]);
                    sigma * sigma * (s1 * s1 + s5 * s5 + 2.0 * rho * s1 * s5)
                })
                .sum::<f64>()
                / c.len() as f64)
                .sqrt()
        };
        assert!((b0.predicted.std_rad - by_hand(0.0)).abs() <= 1e-12 * by_hand(0.0));
        assert!((b1.predicted.std_rad - by_hand(1.0)).abs() <= 1e-12 * by_hand(0.0));
        assert!(b1.predicted.std_rad < max_ratio * b0.predicted.std_rad);
        // Alone, each source ignores the correlation: the same in both models.
        assert_eq!(b0.per_source, b1.per_source);
        // The same common-mode noise through the estimator.
        let errors = monte_carlo(&states, 5, 99, |rng| {
            let n = sigma * rng.normal();
            [n, 0.0, 0.0, 0.0, n, 0.0, 0.0, 0.0]
        });
        let (_, std) = mean_std(&errors);
        assert!(
            (std / b1.predicted.std_rad - 1.0).abs() < 0.10,
            "MC {std} vs {}",
            b1.predicted.std_rad
        );
    }
}

#[test]
fn spec_parses_the_issues_shape() {
    let text = r#"
        [channels.a1]
        mean = 0.0
        std = 0.02
        [channels.a3]
        std = 0.01
        [sites.s1]
        mean = 0.0
        std = 0.001
        [correlation]
        "a1,a3" = 0.5
        "s1, a8" = -0.25
    "#;
    let model = spec_from(text).expect("toml").validate().expect("valid");
    assert_eq!(model.std()[0], 0.02);
    assert_eq!(model.std()[2], 0.01);
    assert_eq!(model.std()[8], 0.001);
    assert_eq!(model.correlation(0, 2), 0.5);
    assert_eq!(model.correlation(2, 0), 0.5);
    assert_eq!(model.correlation(8, 7), -0.25);
    assert_eq!(model.correlation(5, 5), 1.0);
    assert_eq!(model.correlation(0, 1), 0.0);
    // One sample by hand: S = (1, 0, 2, 0, …, s1 = 3):
    // var = (1·0.02)² + (2·0.01)² + (3·0.001)² + 2·0.5·(1·0.02)(2·0.01)
    //     = 4e-4 + 4e-4 + 9e-6 + 4e-4 = 1.209e-3 (a8 has S = 0: its ρ with s1 is idle).
    let mut c = Coefficients::default();
    c.channel_rad_per_mps2[0] = 1.0;
    c.channel_rad_per_mps2[2] = 2.0;
    c.site_rad_per_m[0] = 3.0;
    let p = model.sample_error(&c);
    assert_eq!(p.mean_rad, 0.0);
    assert!((p.std_rad - 1.209e-3_f64.sqrt()).abs() < 1e-15);
    assert_eq!(
        ErrorSpec::default().validate().expect("empty").std(),
        &[0.0; 12]
    );
    let _ = SourceSpec::default();
}

fn spec_error(text: &str) -> SpecError {
    spec_from(text)
        .expect("toml")
        .validate()
        .expect_err("must be refused")
}

#[test]
fn spec_errors_name_the_key() {
    // Unknown keys: refused by serde, the message names them.
    for (text, key) in [
        ("[channels.a1]\nsdt = 0.1\n", "sdt"),
        ("[chanels.a1]\nstd = 0.1\n", "chanels"),
        ("[sites.s1]\nbias = 0.1\n", "bias"),
    ] {
        let e = spec_from(text).expect_err("unknown key").to_string();
        assert!(e.contains(key), "{e}");
    }
    let cases: [(&str, &str); 9] = [
        ("[channels.a9]\nstd = 0.1\n", "channels.a9"),
        ("[channels.s1]\nstd = 0.1\n", "channels.s1"),
        ("[sites.a1]\nstd = 0.1\n", "sites.a1"),
        ("[channels.a2]\nstd = -0.1\n", "channels.a2.std"),
        ("[sites.s2]\nstd = nan\n", "sites.s2.std"),
        ("[sites.s2]\nmean = inf\n", "sites.s2.mean"),
        ("[correlation]\n\"a1,a3\" = 1.5\n", "correlation.\"a1,a3\""),
        ("[correlation]\n\"a1;a3\" = 0.5\n", "correlation.\"a1;a3\""),
        ("[correlation]\n\"a1,a1\" = 0.5\n", "correlation.\"a1,a1\""),
    ];
    for (text, key) in cases {
        let e = spec_error(text).to_string();
        assert!(e.contains(key), "{key} not in: {e}");
    }
    let e = spec_error("[correlation]\n\"a1,a3\" = 0.5\n\"a3, a1\" = 0.5\n");
    assert!(matches!(e, SpecError::DuplicatePair { .. }), "{e}");
    let e = spec_error("[correlation]\n\"a1,x7\" = 0.5\n");
    assert!(matches!(e, SpecError::BadPair { .. }), "{e}");
}

#[test]
fn correlation_matrix_must_be_positive_semi_definite() {
    // Three sources with correlations ρ12, ρ23, ρ13: the matrix is PSD iff
    // its principal minors are ≥ 0, here
    // 1 + 2·ρ12·ρ23·ρ13 − ρ12² − ρ23² − ρ13² ≥ 0.
    let det = |a: f64, b: f64, c: f64| 1.0 + 2.0 * a * b * c - a * a - b * b - c * c;
    for (r12, r23, r13, psd) in [
        (0.9, 0.9, -0.9, false),
        (0.5, 0.5, 0.5, true),
        (1.0, 1.0, 1.0, true),   // singular: one error in three channels
        (1.0, 1.0, 0.99, false), // singular leading block, then impossible
        (1.0, -1.0, -1.0, true),
        (0.8, 0.8, 0.3, true),
        (0.8, 0.8, 0.2, false),
    ] {
        assert_eq!(
            det(r12, r23, r13) >= -1e-12,
            psd,
            "by hand {r12} {r23} {r13}"
        );
        let text =
            format!("[correlation]\n\"a2,a4\" = {r12}\n\"a4,s2\" = {r23}\n\"a2,s2\" = {r13}\n");
        let result = spec_from(&text).expect("toml").validate();
        match (psd, result) {
            (true, Ok(_)) => {}
            (false, Err(SpecError::NotPositiveSemiDefinite { keys, up_to })) => {
                assert_eq!(up_to, "s2");
                assert_eq!(keys.len(), 3, "{keys:?}");
                let message = SpecError::NotPositiveSemiDefinite { keys, up_to }.to_string();
                for k in ["\"a2,a4\"", "\"a4,s2\"", "\"a2,s2\""] {
                    assert!(message.contains(k), "{message}");
                }
            }
            (psd, r) => panic!("{r12} {r23} {r13}: expected psd={psd}, got {r:?}"),
        }
    }
    // A fully correlated pair is fine, and predicts the sum.
    let model = spec_from(
        "[channels.a1]\nstd = 1.0\n[channels.a2]\nstd = 1.0\n[correlation]\n\"a1,a2\" = 1\n",
    )
    .expect("toml")
    .validate()
    .expect("ρ = 1 is allowed");
    let mut c = Coefficients::default();
    c.channel_rad_per_mps2[0] = 0.3;
    c.channel_rad_per_mps2[1] = 0.4;
    assert!((model.sample_error(&c).std_rad - 0.7).abs() < 1e-15);
}

#[test]
fn the_analytic_psi_series_is_the_series_analytic_part() {
    // Independent of how each is computed: the cheap path must give exactly
    // the analytic ψ coefficients of the full series, skipping the same samples.
    let g = estimator::Geometry::nominal();
    let est = estimator::KneeEstimator::new(g, estimator::EstimatorConfig::default());
    let samples: Vec<estimator::AccelSample> = (0..300)
        .map(|k| {
            let t = f64::from(k) * 0.01;
            let state = estimator::PendulumState {
                theta1_rad: 0.4 * (2.0 * t).sin(),
                theta2_rad: 0.9 * (1.5 * t).cos(),
                omega1_radps: 0.8 * (2.0 * t).cos(),
                omega2_radps: -1.35 * (1.5 * t).sin(),
                alpha1_radps2: -1.6 * (2.0 * t).sin(),
                alpha2_radps2: -2.0 * (1.5 * t).cos(),
            };
            let mut s = estimator::AccelSample::new(estimator::forward::ideal_channels(&g, &state));
            if k % 50 == 0 {
                s.accel_mps2 = [0.0; 8];
            }
            s
        })
        .collect();
    let full = estimator::sensitivity::series(
        &est,
        estimator::sensitivity::Perturbation::PAPER_CENTRAL,
        &samples,
    )
    .unwrap();
    let (cheap, skipped) = estimator::sensitivity::analytic_psi_series(&est, &samples);
    let expected: Vec<_> = full.points.iter().map(|p| p.analytic.psi).collect();
    assert_eq!(cheap, expected);
    assert_eq!(skipped, full.skipped);
    assert_eq!(skipped.values().sum::<usize>(), 6);
}
