//! The estimators against analytic noise: white noise (flat PSD `2σ²/fs`,
//! `σ²(τ) = σ²τ0/τ`) and a random walk (`σ²(τ) = K²τ/3`), with tolerances
//! from the estimators' own statistical spread.
#![allow(clippy::unwrap_used)]

use characterise::{fit_noise_terms, AllanCascade, ChannelAnalyser, ChannelConfig, Welch};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Relative standard deviation of an ADEV estimate with `edf` degrees of
/// freedom: `σ̂²` is `σ²·χ²(edf)/edf`, so `σ̂/σ` has spread `1/√(2·edf)`.
fn adev_spread(edf: f64) -> f64 {
    1.0 / (2.0 * edf).sqrt()
}

/// `p` within four of its own standard deviations of `want`.
fn assert_within_spread(p: &characterise::AllanPoint, want: f64) {
    let tol = 4.0 * adev_spread(p.edf);
    assert!(
        (p.adev / want - 1.0).abs() < tol,
        "m {}: {} vs {want} (tol {tol}, edf {})",
        p.m,
        p.adev,
        p.edf
    );
}

#[test]
fn white_noise_psd_level_and_adev_slope() {
    let (fs, sigma, n): (f64, f64, usize) = (100.0, 0.7, 400_000);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut welch = Welch::new(fs, 512);
    let mut allan = AllanCascade::new(1.0 / fs);
    for _ in 0..n {
        let y = sigma * normal(&mut rng);
        welch.push(y);
        allan.push(y);
    }
    // PSD: one-sided 2σ²/fs in any band away from DC and Nyquist.
    let psd = welch.psd();
    let want = 2.0 * sigma * sigma / fs;
    for (lo, hi) in [(1.0, 10.0), (10.0, 40.0), (0.5, 49.0)] {
        let b = psd.band(lo, hi).unwrap();
        let tol = 4.0 * (2.0 / b.edf).sqrt();
        assert!(
            (b.psd / want - 1.0).abs() < tol,
            "{lo}–{hi} Hz: {} vs {want} (tol {tol})",
            b.psd
        );
    }
    // ADEV: σ/√m at every τ, within four of its own standard deviations.
    let curve = allan.curve(0.1);
    assert_eq!(curve.len(), 16); // m = 1 … 32768 ≤ 40 000
    for p in &curve {
        assert_within_spread(p, sigma / (p.m as f64).sqrt());
        assert!(p.adev_lo < p.adev && p.adev_hi > p.adev);
    }
    // N from the −½ line at τ = 1 s: σ²(τ) = σ²τ0/τ, N = σ√τ0.
    let fit = fit_noise_terms(&curve, 0.05).unwrap();
    let n_true = sigma / fs.sqrt();
    assert!(
        (fit.white_n / n_true - 1.0).abs() < 0.02,
        "{} vs {n_true}",
        fit.white_n
    );
    // N·√2 is the one-sided density the PSD measured.
    assert!((fit.white_density_one_sided() / want.sqrt() - 1.0).abs() < 0.02);
}

#[test]
fn random_walk_adev_slope() {
    // y_k = Σ q·z, q = K·√τ0: σ²(mτ0) = q²(2m² + 1)/(6m) exactly, which is
    // K²τ/3 plus a term that vanishes with m.
    let (fs, k_true, n): (f64, f64, usize) = (50.0, 3e-3, 400_000);
    let q = k_true / fs.sqrt();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut allan = AllanCascade::new(1.0 / fs);
    let mut y = 0.0;
    for _ in 0..n {
        allan.push(y);
        y += q * normal(&mut rng);
    }
    let curve = allan.curve(0.1);
    for p in &curve {
        let m = p.m as f64;
        assert_within_spread(p, (q * q * (2.0 * m * m + 1.0) / (6.0 * m)).sqrt());
    }
    // The +½ line read at τ = 3 s.
    let fit = fit_noise_terms(&curve, 1.0).unwrap();
    assert!(
        (fit.random_walk_k / k_true - 1.0).abs() < 0.15,
        "{} vs {k_true}",
        fit.random_walk_k
    );
}

#[test]
fn white_plus_walk_gives_both_terms_and_the_floor() {
    // The e2e test's regime: white noise n = 2.45e-4 /√Hz one-sided and a
    // walk K = 1e-3 /√s at 250 Hz, 1000 s.
    let fs: f64 = 250.0;
    let (nd, k_true) = (2.45e-4, 1e-3);
    let mut cfg = ChannelConfig::new(fs);
    cfg.fit_tau_min_s = 0.1;
    let mut estimates = Vec::new();
    for seed in 0..4 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let mut ch = ChannelAnalyser::new(&cfg);
        let white = nd * (fs / 2.0).sqrt();
        let q = k_true / fs.sqrt();
        let mut walk = 0.0;
        for _ in 0..(1000.0 * fs) as usize {
            let v = walk + white * normal(&mut rng);
            ch.push(v, 0, false);
            walk += q * normal(&mut rng);
        }
        let f = ch.finish();
        let band = f.band.unwrap();
        assert!((band.density_rthz / nd - 1.0).abs() < 0.05, "{band:?}");
        let fit = f.fit.unwrap();
        assert!((fit.white_density_one_sided() / nd - 1.0).abs() < 0.05);
        // Floor of √(N²/τ + K²τ/3): at τ* = √3·N/K, σ²_min = 2NK/√3.
        let n_two_sided = nd / 2f64.sqrt();
        let min_true = (2.0 * n_two_sided * k_true / 3f64.sqrt()).sqrt();
        let floor = f.floor.unwrap();
        assert!((floor.adev_min / min_true - 1.0).abs() < 0.15, "{floor:?}");
        estimates.push(fit.random_walk_k / k_true);
    }
    // Over seeds the walk's figure spreads by about 1 % here: 5 % is
    // several standard deviations.
    for e in &estimates {
        assert!((e - 1.0).abs() < 0.05, "{estimates:?}");
    }
    eprintln!("K / K_true over seeds: {estimates:?}");
}
