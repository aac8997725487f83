//! The board file's errors, measured on simulated recordings against their
//! specification: spectral densities, the bias walk's growth, misalignment on
//! a static pose, the ADC skew's phase, the clock's drift, the resolver's
//! resolution and harmonic error, a mounting's vibration. Every expected
//! figure is worked out here from the specification, not taken from the code.

#![allow(clippy::unwrap_used)]

use std::f64::consts::{PI, TAU};

use acc8r_proto::RawSample;
use estimator::{PendulumState, G_MPS2};
use sim::{
    BaseExcitation, BoardModel, DynamicsSpec, FreeSwingParams, MockConfig, Scenario, Simulation,
};

const LSB_MPS2: f64 = G_MPS2 / 4096.0;
const FS: f64 = 500.0;

fn rest(seconds: f64) -> MockConfig {
    MockConfig::new(Scenario::FreeSwing(FreeSwingParams {
        rest_s: seconds,
        ..FreeSwingParams::default()
    }))
}

/// A noise-free board on a rig held hanging for `seconds` while the pivot
/// shakes horizontally, `x = 1 mm · sin(2π f t)`.
fn shaken(seconds: f64, f: f64) -> MockConfig {
    let mut c = rest(seconds);
    c.board = BoardModel::noise_free();
    c.dynamics = DynamicsSpec {
        base: Some(BaseExcitation {
            x_amplitude_m: 1e-3,
            x_frequency_hz: f,
            ..BaseExcitation::default()
        }),
        ..DynamicsSpec::default()
    };
    c
}

fn run(config: &MockConfig, n: usize) -> Vec<(RawSample, PendulumState)> {
    let mut sim = Simulation::new(config).unwrap();
    (0..n).map(|_| sim.next_sample()).collect()
}

fn channel(samples: &[(RawSample, PendulumState)], ch: usize) -> Vec<f64> {
    samples
        .iter()
        .map(|(r, _)| f64::from(r.counts[ch]) * LSB_MPS2)
        .collect()
}

/// Welch's averaged periodogram, one-sided, (m/s²)²/Hz: Hann-windowed
/// segments of `seg` samples (mean removed, no overlap), at bins `bins`
/// (bin k is k·fs/seg Hz), averaged over the segments of every series.
fn welch(
    series: &[Vec<f64>],
    fs: f64,
    seg: usize,
    bins: std::ops::RangeInclusive<usize>,
) -> Vec<f64> {
    let w: Vec<f64> = (0..seg)
        .map(|n| 0.5 - 0.5 * (TAU * n as f64 / seg as f64).cos())
        .collect();
    let w2: f64 = w.iter().map(|v| v * v).sum();
    let (cos, sin): (Vec<f64>, Vec<f64>) = (0..seg)
        .map(|m| (TAU * m as f64 / seg as f64).sin_cos())
        .map(|(s, c)| (c, s))
        .unzip();
    let mut out = vec![0.0; bins.clone().count()];
    let mut count = 0usize;
    for x in series {
        for block in x.chunks_exact(seg) {
            let mean = block.iter().sum::<f64>() / seg as f64;
            let y: Vec<f64> = block.iter().zip(&w).map(|(v, w)| (v - mean) * w).collect();
            for (o, k) in out.iter_mut().zip(bins.clone()) {
                let (mut re, mut im) = (0.0, 0.0);
                for (n, v) in y.iter().enumerate() {
                    let m = (n * k) % seg;
                    re += v * cos[m];
                    im -= v * sin[m];
                }
                *o += 2.0 * (re * re + im * im) / (fs * w2);
            }
            count += 1;
        }
    }
    out.iter().map(|v| v / count as f64).collect()
}

/// Least-squares `c + a sin ωt + b cos ωt` over `(t, x)`; returns the
/// amplitude and phase of `a sin + b cos = R sin(ωt + φ)`.
fn fit_sine(t: &[f64], x: &[f64], w: f64) -> (f64, f64) {
    // Normal equations of the three basis functions, solved by Cramer's rule.
    let basis = |t: f64| [1.0, (w * t).sin(), (w * t).cos()];
    let mut m = [[0.0; 3]; 3];
    let mut r = [0.0; 3];
    for (&t, &x) in t.iter().zip(x) {
        let b = basis(t);
        for i in 0..3 {
            r[i] += b[i] * x;
            for j in 0..3 {
                m[i][j] += b[i] * b[j];
            }
        }
    }
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det3(&m);
    let solve = |col: usize| {
        let mut mc = m;
        for i in 0..3 {
            mc[i][col] = r[i];
        }
        det3(&mc) / d
    };
    let (a, b) = (solve(1), solve(2));
    (a.hypot(b), b.atan2(a))
}

/// |H(f)|² of the 2nd-order Butterworth anti-alias filter at `fc`.
fn butterworth2(f: f64, fc: f64) -> f64 {
    1.0 / (1.0 + (f / fc).powi(4))
}

#[test]
fn measured_noise_densities_match_the_specification() {
    // A rest recording, 100 s at 500 Hz, eight channels. Expected one-sided
    // PSD: the analog density n through the filter, n²|H|², plus the
    // quantisation floor 2(q²/12)/fs; and white noise per sample σ gives a
    // flat 2σ²/fs up to Nyquist.
    let q2 = LSB_MPS2 * LSB_MPS2 / 12.0;
    let floor = 2.0 * q2 / FS;
    let seg = 500; // 1 Hz bins
    let analog = |n: f64| {
        let mut c = rest(110.0);
        for ch in &mut c.board.channels {
            ch.noise_density_mps2_rthz = n;
        }
        let samples = run(&c, 50_000);
        let series: Vec<Vec<f64>> = (0..8).map(|ch| channel(&samples, ch)).collect();
        let psd = welch(&series, FS, seg, 1..=20);
        let want: Vec<f64> = (1..=20)
            .map(|k| n * n * butterworth2(k as f64, 40.0) + floor)
            .collect();
        let ratio = psd.iter().zip(&want).map(|(g, w)| g / w).sum::<f64>() / 20.0;
        // As a density, m/s²/√Hz: √(PSD − floor) against n.
        let density = (psd[..10]
            .iter()
            .zip(1..=10)
            .map(|(p, k)| (p - floor) / butterworth2(k as f64, 40.0))
            .sum::<f64>()
            / 10.0)
            .sqrt();
        println!("analog n = {n:e} m/s²/√Hz: measured {density:.4e} m/s²/√Hz, PSD/expected {ratio:.4} over 1–20 Hz");
        ratio
    };
    // Ten times the default density (quantisation negligible) and the default.
    let r10 = analog(2.45e-3);
    assert!((r10 - 1.0).abs() < 0.03, "10× default: {r10}");
    let r1 = analog(2.45e-4);
    assert!((r1 - 1.0).abs() < 0.05, "default: {r1}");

    // Per-sample white noise, σ = 0.01 m/s² (4.2 LSB), no analog noise.
    let sigma = 0.01;
    let mut c = rest(110.0);
    for ch in &mut c.board.channels {
        ch.noise_density_mps2_rthz = 0.0;
        ch.white_std_mps2 = sigma;
    }
    let samples = run(&c, 50_000);
    let series: Vec<Vec<f64>> = (0..8).map(|ch| channel(&samples, ch)).collect();
    let psd = welch(&series, FS, seg, 1..=240);
    let want = 2.0 * sigma * sigma / FS + floor;
    let low = psd[..50].iter().sum::<f64>() / 50.0 / want;
    let high = psd[150..].iter().sum::<f64>() / 90.0 / want;
    let all = psd.iter().sum::<f64>() / 240.0 / want;
    println!(
        "white σ = {sigma} m/s²: density {:.4e} vs σ√(2/fs) = {:.4e} m/s²/√Hz; PSD/expected {all:.4} (1–50 Hz {low:.4}, 150–240 Hz {high:.4})",
        (psd.iter().sum::<f64>() / 240.0 - floor).sqrt(),
        sigma * (2.0 / FS).sqrt()
    );
    assert!((all - 1.0).abs() < 0.03, "{all}");
    // Not filtered: as strong near Nyquist as at low frequency.
    assert!(
        (low - 1.0).abs() < 0.05 && (high - 1.0).abs() < 0.05,
        "{low} {high}"
    );
}

#[test]
fn bias_random_walk_grows_as_sigma_root_t() {
    // 200 seeded runs of 2 s at rest, noise-free but for a walk of
    // σ = 0.05 m/s²/√s on every channel: across runs, reading(t) − reading(0)
    // has variance σ²t (plus two quantisation errors, q²/6).
    let sigma = 0.05;
    let runs = 200;
    let times = [0.25, 0.5, 1.0, 2.0];
    let mut sum2 = [0.0; 4];
    let mut sum = [0.0; 4];
    let mut count = 0.0;
    for seed in 0..runs {
        let mut c = rest(10.0);
        c.seed = seed;
        c.board = BoardModel::noise_free();
        for ch in &mut c.board.channels {
            ch.bias_random_walk_mps2_rts = sigma;
        }
        let samples = run(&c, 1001);
        for ch in 0..8 {
            let x = channel(&samples, ch);
            for (i, t) in times.iter().enumerate() {
                let d = x[(t * FS) as usize] - x[0];
                sum[i] += d;
                sum2[i] += d * d;
            }
            count += 1.0;
        }
    }
    let q2 = LSB_MPS2 * LSB_MPS2 / 12.0;
    let (mut num, mut den) = (0.0, 0.0);
    for (i, t) in times.iter().enumerate() {
        let var = sum2[i] / count - (sum[i] / count).powi(2);
        let want = sigma * sigma * t + 2.0 * q2;
        println!(
            "t = {t} s: std {:.5} m/s² vs σ√t = {:.5} (ratio {:.4})",
            var.sqrt(),
            sigma * t.sqrt(),
            (var / want).sqrt()
        );
        // 1600 walks: the variance is known to ±3.5 % (1σ).
        assert!((var / want - 1.0).abs() < 0.12, "t {t}: {var} vs {want}");
        num += (var - 2.0 * q2) * t;
        den += t * t;
    }
    let slope = num / den;
    println!(
        "variance slope {slope:.6} (m/s²)²/s vs σ² = {:.6}",
        sigma * sigma
    );
    assert!((slope / (sigma * sigma) - 1.0).abs() < 0.08, "{slope}");
}

#[test]
fn misalignment_and_tilt_read_on_a_static_pose() {
    // Held at θ1 = 30°, ψ = 20° (from 3 s to 4 s): only gravity. A tangential
    // axis turned by γ reads g sin(θ + γ), a radial one −g cos(θ + γ); the
    // upper bar abducted by α reads −g cos α cos θ1 on its radial axes.
    let mut board = BoardModel::noise_free();
    let gam = [0.05, 0.0, -0.04, 0.0, 0.03, 0.0, 0.0, -0.02];
    for (c, g) in board.channels.iter_mut().zip(gam) {
        c.misalignment_rad = g;
    }
    let alpha = 5f64.to_radians();
    board.out_of_plane.upper.abduction_rad = alpha;
    let config = MockConfig {
        board,
        ..MockConfig::default()
    };
    let (t1, t2) = (30f64.to_radians(), 50f64.to_radians());
    let c = |x: f64| (x * 4096.0).round() as i16;
    let want = [
        c((t2 + gam[0]).sin()),
        c(t2.sin()),
        c(-(t2 + gam[2]).cos()),
        c(-t2.cos()),
        c((t1 + gam[4]).sin()),
        c(t1.sin()),
        c(-alpha.cos() * t1.cos()),
        c(-alpha.cos() * (t1 + gam[7]).cos()),
    ];
    let samples = run(&config, 2000);
    for (raw, _) in &samples[1650..2000] {
        assert_eq!(raw.counts, want, "seq {}", raw.seq);
    }
}

#[test]
fn adc_skew_delays_each_channel_by_its_slot() {
    // The pivot shakes horizontally, x = 1 mm · sin(2π f t), while the rig
    // hangs held: every tangential channel reads ẍ (about 370 LSB of
    // amplitude). Channel a(i+1) converted i·skew late shows a phase lead of
    // ω·i·skew against the sample times; a1 is converted at t_k and reads
    // exactly as with no skew. f is not a divisor of fs, so that the
    // quantisation error does not repeat with the motion and bias the phase.
    let f = 4.73;
    let w = TAU * f;
    let skew = 200e-6;
    let with_skew = |skew_s: f64| {
        let mut c = shaken(30.0, f);
        c.board.adc.channel_skew_s = skew_s;
        run(&c, 10_000)
    };
    let (plain, skewed) = (with_skew(0.0), with_skew(skew));
    assert!(plain
        .iter()
        .zip(&skewed)
        .all(|(a, b)| a.0.counts[0] == b.0.counts[0]));
    let t: Vec<f64> = (1000..10_000).map(|k| k as f64 / FS).collect();
    let phase =
        |s: &[(RawSample, PendulumState)], ch: usize| fit_sine(&t, &channel(s, ch)[1000..], w);
    let (amp, p0) = phase(&skewed, 0);
    // The anti-alias filter's gain at 5 Hz, on 1 mm·ω².
    let want_amp = 1e-3 * w * w * butterworth2(f, 40.0).sqrt();
    assert!((amp / want_amp - 1.0).abs() < 2e-3, "{amp} vs {want_amp}");
    for (ch, slot) in [(1, 1.0), (4, 4.0), (5, 5.0)] {
        let (_, p) = phase(&skewed, ch);
        let (_, p_plain) = phase(&plain, ch);
        let lead = p - p0;
        let want = w * slot * skew;
        println!(
            "a{}: lead {lead:.6} rad vs ω·{slot}·skew = {want:.6} rad",
            ch + 1
        );
        assert!(
            (lead - want).abs() < 0.01 * want,
            "a{}: {lead} vs {want}",
            ch + 1
        );
        assert!((p_plain - p0).abs() < 1e-4);
    }
    // Radial channels read the constant −g at any conversion instant.
    assert!(skewed[5000..]
        .iter()
        .all(|(r, _)| r.counts[2] == -4096 && r.counts[7] == -4096));
}

#[test]
fn clock_drift_stretches_board_time() {
    // Board time runs 1 + 1000 ppm faster than true time: the regression of
    // board time on true time has that slope, and a 5 Hz shaking of the
    // pivot seen in board time slips in phase by ω·δ/(1 + δ) per board second.
    let drift_ppm = 1000.0;
    let delta = drift_ppm * 1e-6;
    let f = 5.0;
    let w = TAU * f;
    let mut c = shaken(100.0, f);
    c.board.clock.drift_ppm = drift_ppm;
    let mut sim = Simulation::new(&c).unwrap();
    let n = 40_000;
    let (mut true_t, mut board_t, mut a1) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..n {
        true_t.push(sim.true_time_s());
        let (raw, _) = sim.next_sample();
        board_t.push(raw.board_time_us as f64 * 1e-6);
        a1.push(f64::from(raw.counts[0]) * LSB_MPS2);
    }
    let mt = true_t.iter().sum::<f64>() / n as f64;
    let mb = board_t.iter().sum::<f64>() / n as f64;
    let (mut num, mut den) = (0.0, 0.0);
    for (t, b) in true_t.iter().zip(&board_t) {
        num += (t - mt) * (b - mb);
        den += (t - mt) * (t - mt);
    }
    let slope = num / den;
    println!(
        "board/true slope − 1 = {:.3} ppm (want {drift_ppm})",
        (slope - 1.0) * 1e6
    );
    assert!((slope - (1.0 + delta)).abs() < 1e-8, "{slope}");
    // Phase in the first and the last 10 s, fitted at the nominal ω on board time.
    let window = |from: usize| {
        let r = from..from + 5000;
        fit_sine(&board_t[r.clone()], &a1[r], w).1
    };
    let (p_first, p_last) = (window(0), window(n - 5000));
    let dt_board = board_t[n - 5000] - board_t[0];
    let slip = p_last - p_first;
    let want = -w * delta / (1.0 + delta) * dt_board;
    println!("phase slip {slip:.5} rad over {dt_board} s of board time vs {want:.5}");
    assert!((slip - want).abs() < 0.01 * want.abs(), "{slip} vs {want}");
}

#[test]
fn resolver_resolution_and_harmonic_error() {
    // 12 bits: counts are multiples of 16 (the ICD's field stays 16 bits);
    // the decoded angle minus ψ is the harmonic A sin(n(ψ − z) + p) within
    // half a 12-bit step.
    let board = BoardModel::from_toml_str(
        "[resolver]\nbits = 12\nharmonic_amplitude_rad = 0.002\nharmonic_order = 2\nharmonic_phase_rad = 0.3\n",
    )
    .unwrap();
    let z = board.resolver.zero_offset_rad;
    let config = MockConfig {
        board,
        ..MockConfig::default()
    };
    let half_step = PI / 4096.0;
    let mut worst: f64 = 0.0;
    for (raw, truth) in run(&config, 8000) {
        assert_eq!(raw.resolver % 16, 0);
        let psi = truth.theta2_rad - truth.theta1_rad;
        let decoded = f64::from(raw.resolver) * TAU / 65536.0 + z;
        let err = estimator::angle::wrap_pi(decoded - psi);
        let harmonic = 0.002 * (2.0 * (psi - z) + 0.3).sin();
        worst = worst.max((err - harmonic).abs());
    }
    assert!(worst <= half_step * (1.0 + 1e-6), "{worst} vs {half_step}");
    assert!(worst > 0.5 * half_step, "12-bit steps must show: {worst}");
}

#[test]
fn the_papers_vibration_reaches_the_counts_through_the_filter() {
    // S3 (a7 radial) vibrating 1 mm at 15 Hz on a rig hanging at rest:
    // amplitude A(2πν)² = 8.88 m/s² before the filter, |H(15 Hz)| after.
    let board = BoardModel::from_toml_str(
        "[sites.s3]\nvibration_amplitude = 0.001\nvibration_frequency_hz = 15\n",
    )
    .unwrap();
    let mut c = rest(30.0);
    c.board = board;
    for ch in &mut c.board.channels {
        ch.noise_density_mps2_rthz = 0.0;
    }
    let samples = run(&c, 10_000);
    let w = TAU * 15.0;
    let t: Vec<f64> = (1000..10_000).map(|k| k as f64 / FS).collect();
    let (amp, _) = fit_sine(&t, &channel(&samples, 6)[1000..], w);
    let want = 1e-3 * w * w * butterworth2(15.0, 40.0).sqrt();
    println!("vibration amplitude {amp:.4} m/s² vs {want:.4}");
    assert!((amp / want - 1.0).abs() < 2e-3, "{amp} vs {want}");
    // The other site on that bar does not vibrate.
    assert!(samples[1000..].iter().all(|(r, _)| r.counts[7] == -4096));
}

#[test]
fn same_seed_same_samples_with_every_error_on() {
    let text = "\
[channels.a1]
misalignment = 0.01
white_std = 0.01
bias_random_walk = 0.02
[channels.a6]
white_std = 0.005
[sites.s1]
distance_error = 0.002
offset = 0.003
vibration_amplitude = 0.0005
vibration_frequency_hz = 12
burst_amplitude = 0.0003
burst_frequency_hz = 30
burst_decay_s = 0.05
[clock]
drift_ppm = 40
[adc]
channel_skew_s = 2e-5
[resolver]
bits = 14
harmonic_amplitude_rad = 0.001
harmonic_order = 1
[out_of_plane.upper]
abduction = 0.087
[out_of_plane.lower]
rotation = 0.17
rotation_amplitude = 0.05
frequency_hz = 1
[knee]
slide_coefficient = 0.005
[impacts]
first_s = 4.5
period_s = 1.0
";
    let board = BoardModel::from_toml_str(text).unwrap();
    let config = |seed| MockConfig {
        seed,
        board,
        ..MockConfig::default()
    };
    let (a, b, c) = (
        run(&config(5), 4000),
        run(&config(5), 4000),
        run(&config(6), 4000),
    );
    assert_eq!(a, b);
    let differing = a
        .iter()
        .zip(&c)
        .filter(|(x, y)| x.0.counts != y.0.counts)
        .count();
    assert!(differing > 3000, "{differing}");
    assert!(
        a.iter().zip(&c).all(|(x, y)| x.1 == y.1),
        "the truth does not depend on the noise"
    );
    assert!(!Simulation::new(&config(5))
        .unwrap()
        .sensor_truth()
        .is_ideal());
    assert!(Simulation::new(&MockConfig::default())
        .unwrap()
        .sensor_truth()
        .is_ideal());
}

#[test]
fn board_file_keys_parse_and_bad_values_name_their_key() {
    let b = BoardModel::from_toml_str(
        "[channels.a5]\nmisalignment = 0.01\nwhite_std = 0.02\nbias_random_walk = 0.003\n[sites.s3]\ndistance_error = -0.001\noffset = 0.002\n[clock]\ndrift_ppm = -25\n[adc]\nchannel_skew_s = 1e-5\n[knee]\nslide_coefficient = 0.01\n[impacts]\nfirst_s = 1\nperiod_s = 0.8\ncount = 5\n",
    )
    .unwrap();
    let c = &b.channels[4];
    assert_eq!(
        (
            c.misalignment_rad,
            c.white_std_mps2,
            c.bias_random_walk_mps2_rts
        ),
        (0.01, 0.02, 0.003)
    );
    assert_eq!(
        (b.sites[2].distance_error_m, b.sites[2].offset_m),
        (-0.001, 0.002)
    );
    assert_eq!(b.clock.drift_ppm, -25.0);
    assert_eq!(b.adc.channel_skew_s, 1e-5);
    assert_eq!(b.knee.slide_coefficient_m_per_rad2, 0.01);
    assert_eq!(
        (b.impacts.first_s, b.impacts.period_s, b.impacts.count),
        (Some(1.0), 0.8, 5)
    );
    assert_eq!(b.channels[0], BoardModel::default().channels[0]);
    for (text, key, line) in [
        (
            "[channels.a2]\nwhite_std = -1\n",
            "channels.a2.white_std",
            2,
        ),
        (
            "[sites.s2]\n\nburst_decay_s = -0.1\n",
            "sites.s2.burst_decay_s",
            3,
        ),
        ("[clock]\ndrift_ppm = 2e4\n", "clock.drift_ppm", 2),
        ("[resolver]\nbits = 17\n", "resolver.bits", 2),
        ("[resolver]\nbits = 0\n", "resolver.bits", 2),
        ("[adc]\nchannel_skew_s = nan\n", "adc.channel_skew_s", 2),
        ("[impacts]\ncount = -1\n", "impacts.count", 2),
        (
            "[out_of_plane.lower]\nfrequency_hz = -1\n",
            "out_of_plane.lower.frequency_hz",
            2,
        ),
    ] {
        let msg = BoardModel::from_toml_str(text).unwrap_err().to_string();
        assert!(
            msg.contains(key) && msg.contains(&format!("line {line}")),
            "{msg}"
        );
    }
    for (text, key) in [
        ("[sites.s5]\noffset = 0.0\n", "s5"),
        ("[sites.s1]\ndistance = 0.0\n", "distance"),
        ("[adc]\nskew = 1e-5\n", "skew"),
        ("[out_of_plane.middle]\nabduction = 0.1\n", "middle"),
    ] {
        let msg = BoardModel::from_toml_str(text).unwrap_err().to_string();
        assert!(msg.contains(key), "{msg}");
    }
    // Refused when the simulation is set up: a skew whose scan overruns the
    // sample period, a site moved off its bar, a burst without a decay.
    let bad = |text: &str| {
        let board = BoardModel::from_toml_str(text).unwrap();
        Simulation::new(&MockConfig {
            board,
            ..MockConfig::default()
        })
        .unwrap_err()
        .to_string()
    };
    assert!(bad("[adc]\nchannel_skew_s = 3e-4\n").contains("adc.channel_skew_s"));
    assert!(bad("[sites.s2]\ndistance_error = 0.15\n").contains("sites.s2.distance_error"));
    assert!(bad("[sites.s1]\nburst_amplitude = 1e-3\n").contains("sites.s1.burst_decay_s"));
}
