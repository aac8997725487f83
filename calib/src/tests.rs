//! Synthetic data with known parameters. The readings are made here from
//! first principles (positions differentiated numerically, the simulator's
//! channel model `b + k (cos γ f·y − sin γ f·u)` / `b + k (cos γ f·u + sin γ f·y)`),
//! not from the fit's own formulas.
#![allow(clippy::unwrap_used)]

use super::*;
use estimator::forward::body_axes;
use estimator::{channel_layout, Axis, G_MPS2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

struct Truth {
    bias: [f64; 8],
    gain: [f64; 8],
    gamma: [f64; 8],
    dist_err: [f64; 4],
    offset: [f64; 4],
    zero: f64,
}

fn truth() -> Truth {
    Truth {
        bias: [0.3, -0.45, 0.2, 0.49, -0.1, 0.38, -0.29, 0.05],
        gain: [1.02, 0.985, 1.01, 0.99, 1.015, 0.98, 1.005, 1.019],
        gamma: [0.03, -0.02, 0.011, -0.034, 0.025, 0.004, -0.03, 0.018],
        dist_err: [0.002, -0.003, 0.0025, -0.0015],
        offset: [0.002, -0.0018, 0.0015, 0.002],
        zero: 0.3,
    }
}

/// Position of site `s` at angles (θ1, θ2), hip at the origin.
fn position(t: &Truth, g: &Geometry, site: Site, th1: f64, th2: f64) -> (f64, f64) {
    let (y1, u1) = body_axes(th1);
    let (y2, u2) = body_axes(th2);
    let l1 = g.upper_length_m();
    let i = site as usize;
    let s = g.site_distance_m(site) + t.dist_err[i];
    let q = t.offset[i];
    let p = match site.bar() {
        Bar::Upper => u1 * (l1 - s) + y1 * q,
        Bar::Lower => u1 * l1 + u2 * s + y2 * q,
    };
    (p.x, p.y)
}

/// The eight readings of the true board for angle functions at time `t_s`.
fn readings(t: &Truth, g: &Geometry, th: &dyn Fn(f64) -> (f64, f64), t_s: f64) -> [f64; 8] {
    let h = 1e-4;
    let mut out = [0.0; 8];
    let (th1, th2) = th(t_s);
    for (ch, o) in out.iter_mut().enumerate() {
        let (site, axis) = channel_layout(ch).unwrap();
        let pos = |tt: f64| {
            let (a, b) = th(tt);
            position(t, g, site, a, b)
        };
        let (p0, pm, pp) = (pos(t_s), pos(t_s - h), pos(t_s + h));
        let acc = (
            (pp.0 - 2.0 * p0.0 + pm.0) / (h * h),
            (pp.1 - 2.0 * p0.1 + pm.1) / (h * h),
        );
        let f = (acc.0, acc.1 + G_MPS2);
        let (y, u) = body_axes(if site.bar() == Bar::Upper { th1 } else { th2 });
        let (fy, fu) = (f.0 * y.x + f.1 * y.y, f.0 * u.x + f.1 * u.y);
        let gm = t.gamma[ch];
        let along = match axis {
            Axis::Tangential => gm.cos() * fy - gm.sin() * fu,
            Axis::Radial => gm.cos() * fu + gm.sin() * fy,
        };
        *o = t.bias[ch] + t.gain[ch] * along;
    }
    out
}

fn pose(t: &Truth, g: &Geometry, number: usize, th1: f64, psi: f64, rng: &mut ChaCha8Rng) -> Pose {
    let noise = Normal::new(0.0, 2e-5).unwrap();
    let mut accel = readings(t, g, &|_| (th1, th1 + psi), 0.0);
    for a in &mut accel {
        *a += noise.sample(rng);
    }
    Pose {
        number,
        start_s: number as f64 * 4.0,
        end_s: number as f64 * 4.0 + 1.7,
        samples: 850,
        accel_mps2: accel,
        accel_std_mps2: [1.6e-3; 8],
        resolver_rad: psi - t.zero,
        hip_rad: None,
        overrange: 0,
    }
}

fn mean_of(v: &[f64; 8], bar: Bar) -> f64 {
    let c: Vec<usize> = (0..8)
        .filter(|&c| channel_layout(c).unwrap().0.bar() == bar)
        .collect();
    c.iter().map(|&i| v[i]).sum::<f64>() / c.len() as f64
}

const POSES_DEG: [(f64, f64); 7] = [
    (0.0, 0.0),
    (60.0, 0.0),
    (-60.0, 30.0),
    (120.0, -90.0),
    (-150.0, 100.0),
    (30.0, 120.0),
    (-90.0, -60.0),
];

fn poses(t: &Truth, g: &Geometry, list: &[(f64, f64)]) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    list.iter()
        .enumerate()
        .map(|(i, (a, b))| pose(t, g, i + 1, a.to_radians(), b.to_radians(), &mut rng))
        .collect()
}

#[test]
fn static_fit_recovers_known_parameters_up_to_the_gauge() {
    let t = truth();
    let g = Geometry::nominal();
    let p = poses(&t, &g, &POSES_DEG);
    let fit = fit_static(&p, &FitConfig::default()).unwrap();
    let (mu, ml) = (mean_of(&t.gamma, Bar::Upper), mean_of(&t.gamma, Bar::Lower));
    for ch in 0..8 {
        let c = fit.channels[ch];
        let bar = channel_layout(ch).unwrap().0.bar();
        let gauge = if bar == Bar::Upper { mu } else { ml };
        // Pose noise 2e-5 m/s²: parameters to a few 1e-5, far inside 1 mg,
        // 0.1 % and 0.05°.
        assert!(
            (c.bias_mps2 - t.bias[ch]).abs() < 1e-4,
            "a{} bias {}",
            ch + 1,
            c.bias_mps2
        );
        assert!(
            (c.gain - t.gain[ch]).abs() < 2e-5,
            "a{} gain {}",
            ch + 1,
            c.gain
        );
        assert!(
            (c.misalignment_rad - (t.gamma[ch] - gauge)).abs() < 2e-5,
            "a{} γ {} want {}",
            ch + 1,
            c.misalignment_rad,
            t.gamma[ch] - gauge
        );
        // The stated uncertainty is of the size of the errors (noise 2e-5).
        assert!(c.bias_sigma_mps2 > 1e-7 && c.bias_sigma_mps2 < 1e-4);
    }
    // z absorbs the lower gauge and the upper one (θ1 carries the latter).
    let want_z = t.zero + ml - mu;
    assert!(
        (fit.resolver_zero_rad - want_z).abs() < 2e-5,
        "{} {want_z}",
        fit.resolver_zero_rad
    );
    for (i, (a, _)) in POSES_DEG.iter().enumerate() {
        let want = estimator::angle::wrap_pi(a.to_radians() + mu);
        assert!((estimator::angle::wrap_pi(fit.theta1_rad[i] - want)).abs() < 2e-5);
    }
    assert!(fit.rms_residual_mps2 < 5e-5);
    check_residuals(&fit, &p, &FitConfig::default()).unwrap();
}

#[test]
fn with_the_hip_angle_the_upper_misalignments_are_absolute() {
    let t = truth();
    let g = Geometry::nominal();
    let mut p = poses(&t, &g, &POSES_DEG);
    for (pp, (a, _)) in p.iter_mut().zip(POSES_DEG) {
        pp.hip_rad = Some(a.to_radians());
    }
    let fit = fit_static(&p, &FitConfig::default()).unwrap();
    assert!(fit.hip_from_feedback);
    for ch in 4..8 {
        assert!((fit.channels[ch].misalignment_rad - t.gamma[ch]).abs() < 2e-5);
    }
    let ml = mean_of(&t.gamma, Bar::Lower);
    assert!((fit.resolver_zero_rad - (t.zero + ml)).abs() < 2e-5);
}

#[test]
fn poses_that_cannot_determine_the_lower_bar_are_refused_with_advice() {
    let t = truth();
    let g = Geometry::nominal();
    // The knee locked straight and the hip swept: the lower bar takes new
    // angles too. Locked so that θ2 stays near 0 while θ1 moves: ψ = −θ1.
    let list: Vec<(f64, f64)> = [0.0, 40.0, -40.0, 80.0, -80.0, 120.0]
        .iter()
        .enumerate()
        .map(|(i, &a)| (a, -a + [0.0, 1.0, -1.0, 2.0, -2.0, 0.5][i]))
        .collect();
    let err = fit_static(&poses(&t, &g, &list), &FitConfig::default()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, CalibError::Unidentifiable { .. }), "{msg}");
    assert!(
        msg.contains("lower bar") && msg.contains("add poses") && msg.contains("pose 1"),
        "{msg}"
    );
    // Too few poses.
    let err = fit_static(&poses(&t, &g, &POSES_DEG[..3]), &FitConfig::default()).unwrap_err();
    assert!(err.to_string().contains("at least 4"), "{err}");
}

#[test]
fn a_stuck_channel_and_a_disturbed_pose_are_named() {
    let t = truth();
    let g = Geometry::nominal();
    let mut p = poses(&t, &g, &POSES_DEG);
    for pp in &mut p {
        pp.accel_mps2[5] = 1.234;
        pp.accel_std_mps2[5] = 0.0;
    }
    let msg = fit_static(&p, &FitConfig::default())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("a6") && msg.contains("stuck"), "{msg}");
    let mut p = poses(&t, &g, &POSES_DEG);
    p[3].accel_mps2[1] += 0.2;
    let cfg = FitConfig::default();
    let fit = fit_static(&p, &cfg).unwrap();
    let msg = check_residuals(&fit, &p, &cfg).unwrap_err().to_string();
    assert!(msg.contains("pose 4") && msg.contains("--force"), "{msg}");
    let mut p = poses(&t, &g, &POSES_DEG);
    p[2].overrange = 1 << 2;
    let msg = fit_static(&p, &cfg).unwrap_err().to_string();
    assert!(
        msg.contains("a3") && msg.contains("saturated") && msg.contains("pose 3"),
        "{msg}"
    );
}

/// A free swing from smooth angle functions, readings delayed by `delay`.
fn swing(t: &Truth, g: &Geometry, delay: f64) -> Vec<Sample> {
    let th = |s: f64| {
        let w = std::f64::consts::TAU;
        let th1 = 0.5 * (w * 0.7 * s).sin() + 0.25 * (w * 1.6 * s + 1.0).sin();
        let psi = 0.2 + 0.45 * (w * 1.1 * s + 0.3).sin() + 0.2 * (w * 2.3 * s).sin();
        (th1, th1 + psi)
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let noise = Normal::new(0.0, 1.6e-3).unwrap();
    (0..6000)
        .map(|k| {
            let ts = k as f64 / 500.0;
            let mut a = readings(t, g, &th, ts - delay);
            for x in &mut a {
                *x += noise.sample(&mut rng);
            }
            let (t1, t2) = th(ts);
            Sample {
                t_s: ts,
                accel_mps2: a,
                overrange: 0,
                resolver_rad: Some(t2 - t1 - t.zero),
                hip_rad: None,
            }
        })
        .collect()
}

#[test]
fn swing_recovers_distances_offsets_and_the_upper_gauge() {
    let t = truth();
    let g = Geometry::nominal();
    let (mu, ml) = (mean_of(&t.gamma, Bar::Upper), mean_of(&t.gamma, Bar::Lower));
    // The static fit's gauge: means removed, z absorbing them.
    let channels: [ChannelCal; 8] = std::array::from_fn(|ch| ChannelCal {
        bias_mps2: t.bias[ch],
        gain: t.gain[ch],
        misalignment_rad: t.gamma[ch]
            - if channel_layout(ch).unwrap().0.bar() == Bar::Upper {
                mu
            } else {
                ml
            },
        ..ChannelCal::nominal()
    });
    let z = t.zero + ml - mu;
    let s = swing(&t, &g, 0.0056);
    let fit = fit_swing(&s, &channels, z, &g, &SwingConfig::default()).unwrap();
    assert!((fit.delay_s - 0.0056).abs() < 2e-4, "delay {}", fit.delay_s);
    assert!(
        (fit.upper_rotation_rad - mu).abs() < 3e-4,
        "rotation {} want {mu}",
        fit.upper_rotation_rad
    );
    for site in Site::ALL {
        let i = site as usize;
        let f = fit.sites[i];
        let want_d = g.site_distance_m(site) + t.dist_err[i];
        // Lower bar: in its fitted frame, turned by the mean lower
        // misalignment: q' = q − r·ml.
        let want_q = match site.bar() {
            Bar::Upper => t.offset[i],
            Bar::Lower => t.offset[i] - want_d * ml,
        };
        assert!(
            (f.distance_m - want_d).abs() < 2e-4,
            "{site:?} d {} want {want_d}",
            f.distance_m
        );
        assert!(
            (f.offset_m - want_q).abs() < 3e-4,
            "{site:?} q {} want {want_q}",
            f.offset_m
        );
    }
    assert!(fit.rms_residual_mps2 < 0.03, "{}", fit.rms_residual_mps2);
}

#[test]
fn a_calibration_file_round_trips_and_refuses_bad_keys_and_other_rigs() {
    let g = Geometry::nominal();
    let cal = nominal_calibration(&g, "board-1");
    let text = cal.to_toml().unwrap();
    let back = Calibration::parse(&text, "cal.toml").unwrap();
    assert_eq!(back, cal);
    let bad = text.replace("gain = 1.0", "gain = 1.0\ngian = 2.0");
    let msg = Calibration::parse(&bad, "cal.toml")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("cal.toml") && msg.contains("gian"), "{msg}");
    let bad = text.replacen("gain = 1.0", "gain = -1.0", 1);
    let msg = Calibration::parse(&bad, "cal.toml")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("channels.a1.gain"), "{msg}");
    let other = Geometry::new(0.4, 0.4, 0.1, 0.3, 0.12, 0.3).unwrap();
    let msg = cal
        .check_identity("board-1", &other)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("another rig"), "{msg}");
    let msg = cal.check_identity("board-2", &g).unwrap_err().to_string();
    assert!(
        msg.contains("another board") && msg.contains("board-2"),
        "{msg}"
    );
}

#[test]
fn the_corrector_turns_a_true_boards_readings_into_ideal_ones() {
    // Exact (gauge-free) parameters: corrected readings equal the ideal
    // channels of the true geometry for any state of a rigid rig.
    let t = Truth {
        offset: [0.002, -0.0018, 0.0015, 0.002],
        ..truth()
    };
    let g = Geometry::nominal();
    let mut cal = nominal_calibration(&g, "b");
    cal.channels = Channels::from_array(std::array::from_fn(|ch| ChannelCal {
        bias_mps2: t.bias[ch],
        gain: t.gain[ch],
        misalignment_rad: t.gamma[ch],
        ..ChannelCal::nominal()
    }));
    cal.sites = Sites::from_array(Site::ALL.map(|s| SiteCal {
        distance_m: g.site_distance_m(s) + t.dist_err[s as usize],
        offset_m: t.offset[s as usize],
        distance_sigma_m: 0.0,
        offset_sigma_m: 0.0,
    }));
    let c = cal.corrector(&g).unwrap();
    let th = |s: f64| {
        (
            0.4 * (3.0 * s).sin(),
            0.4 * (3.0 * s).sin() + 0.7 * (5.0 * s).cos(),
        )
    };
    for k in 0..20 {
        let ts = k as f64 * 0.11;
        let raw = readings(&t, &g, &th, ts);
        let corrected = c.correct(&estimator::AccelSample::new(raw));
        // The ideal channels at the true distances, from the shared forward
        // model, with rates by central differences of the same functions.
        let h = 1e-4;
        let (a, b) = (th(ts - h), th(ts + h));
        let m0 = th(ts);
        let state = estimator::PendulumState {
            theta1_rad: m0.0,
            theta2_rad: m0.1,
            omega1_radps: (b.0 - a.0) / (2.0 * h),
            omega2_radps: (b.1 - a.1) / (2.0 * h),
            alpha1_radps2: (b.0 - 2.0 * m0.0 + a.0) / (h * h),
            alpha2_radps2: (b.1 - 2.0 * m0.1 + a.1) / (h * h),
        };
        let ideal = estimator::forward::ideal_channels(&c.geometry(), &state);
        for (ch, want) in ideal.iter().enumerate() {
            assert!(
                (corrected.accel_mps2[ch] - want).abs() < 1e-5,
                "t {ts} a{}: {} vs {}",
                ch + 1,
                corrected.accel_mps2[ch],
                want
            );
        }
    }
}
