//! Every batch kernel (`estimator::batch::Kernel`: the portable one on every
//! machine, AVX2+FMA and AVX-512 where the CPU has them) against the
//! per-sample path, bit for bit, on inputs from a seeded generator: rigid
//! motion with ψ and θ1 in every quadrant, samples scaled around the
//! free-fall threshold (near-zero specific force), exact zeros of both
//! signs, NaN, ±∞, huge and tiny channels, missing and overrange masks, and
//! column lengths on and off the lane and block boundaries.
//!
//! The kernels compute the same IEEE operations in the same order, so no
//! tolerance is allowed: ψ, θ1, θ2 (NaN included, by bits) and the reason
//! code must be the streaming path's. The physics of the per-sample path
//! itself is `properties.rs`'s subject.

use std::f64::consts::PI;

use estimator::batch::{Angles, Kernel, SampleColumns};
use estimator::{
    forward, AccelSample, EstimatorConfig, Geometry, Invalid, KneeEstimator, PendulumState,
    StreamingEstimator, N_CHANNELS,
};

/// SplitMix64 (Steele, Lea & Flood 2014): a fixed seed gives the same
/// inputs on every run and machine.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
}

/// A rigid-motion state with both angles anywhere in (−π, π].
fn state(rng: &mut SplitMix64) -> PendulumState {
    PendulumState {
        theta1_rad: rng.uniform(-PI, PI),
        theta2_rad: rng.uniform(-PI, PI),
        omega1_radps: rng.uniform(-15.0, 15.0),
        omega2_radps: rng.uniform(-15.0, 15.0),
        alpha1_radps2: rng.uniform(-200.0, 200.0),
        alpha2_radps2: rng.uniform(-200.0, 200.0),
    }
}

const AWKWARD: [f64; 14] = [
    f64::NAN,
    -f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -0.0,
    f64::MAX,
    f64::MIN,
    f64::MIN_POSITIVE,
    5e-324,
    1e-160,
    -1e-160,
    1e160,
    -1e160,
];

/// One sample of the mix described in the module docs.
fn sample(rng: &mut SplitMix64, g: &Geometry, est: &KneeEstimator) -> AccelSample {
    let rigid = forward::ideal_channels(g, &state(rng));
    let mut s = AccelSample::new(rigid);
    match rng.below(20) {
        // Rigid motion, valid unless the A4 check or the threshold says not.
        0..=9 => {}
        // Scaled so that a knee vector is within a factor of two of the
        // free-fall threshold (both sides of it).
        10..=12 => {
            let e = est.estimate(&s);
            let k = e.knee_upper_mps2[0].hypot(e.knee_upper_mps2[1]);
            let target = EstimatorConfig::default().min_specific_force_mps2 * rng.uniform(0.5, 2.0);
            let f = target / k;
            s.accel_mps2.iter_mut().for_each(|a| *a *= f);
        }
        // Exact free fall: every channel zero, of random signs.
        13 => {
            for a in &mut s.accel_mps2 {
                *a = if rng.below(2) == 0 { 0.0 } else { -0.0 };
            }
        }
        // One or two awkward channels.
        14..=16 => {
            for _ in 0..=rng.below(2) {
                let c = rng.below(N_CHANNELS as u64) as usize;
                s.accel_mps2[c] = AWKWARD[rng.below(AWKWARD.len() as u64) as usize];
            }
        }
        // The whole sample scaled far from the normal range.
        17 => {
            let f = [1e-200, 1e200, 1e-160, 1e155][rng.below(4) as usize];
            s.accel_mps2.iter_mut().for_each(|a| *a *= f);
        }
        // Masks.
        _ => {
            s.missing = if rng.below(2) == 0 {
                1 << rng.below(8)
            } else {
                0
            };
            s.overrange = 1 << rng.below(8);
        }
    }
    s
}

/// Runs `samples` through every supported kernel and compares each with the
/// streaming path; returns the streaming reasons (codes) for coverage checks.
fn check_all_kernels(est: &KneeEstimator, samples: &[AccelSample]) -> Vec<u8> {
    let columns = SampleColumns::from_samples(samples);
    let mut streaming = StreamingEstimator::new(*est);
    let want: Vec<_> = samples
        .iter()
        .map(|s| streaming.update(s).estimate)
        .collect();
    let mut ran = 0;
    for kernel in Kernel::ALL.into_iter().filter(|k| k.is_supported()) {
        ran += 1;
        // Poisoned outputs: every entry must be written.
        let mut out = Angles::zeroed(samples.len());
        out.psi_rad.fill(-1.5);
        out.reason.fill(0xee);
        let n = est
            .estimate_columns_with(kernel, &columns.columns(), &mut out.columns_mut())
            .expect("equal lengths");
        assert_eq!(n, samples.len());
        let k = kernel.name();
        for (i, (e, s)) in want.iter().zip(samples).enumerate() {
            assert_eq!(
                out.psi_rad[i].to_bits(),
                e.psi_rad.to_bits(),
                "{k}: ψ of sample {i}: {s:?}"
            );
            assert_eq!(
                out.theta1_rad[i].to_bits(),
                e.theta1_rad.to_bits(),
                "{k}: θ1 of sample {i}: {s:?}"
            );
            assert_eq!(
                out.theta2_rad[i].to_bits(),
                e.theta2_rad.to_bits(),
                "{k}: θ2 of sample {i}: {s:?}"
            );
            assert_eq!(
                out.reason[i],
                e.invalid.map_or(0, |r| r.code()),
                "{k}: reason of {i}: {s:?}"
            );
        }
    }
    assert!(ran >= 1 && Kernel::Portable.is_supported());
    want.iter()
        .map(|e| e.invalid.map_or(0, |r| r.code()))
        .collect()
}

#[test]
fn every_kernel_equals_the_streaming_path_bit_for_bit() {
    let mut rng = SplitMix64(0x5eed_0014_0004);
    let geometries = [
        Geometry::nominal(),
        Geometry::new(0.55, 0.35, 0.05, 0.33, 0.52, 0.20).expect("valid"),
        // Sites close together: large extrapolation weights.
        Geometry::new(0.40, 0.40, 0.29, 0.30, 0.10, 0.11).expect("valid"),
    ];
    let mut codes = [0usize; 6];
    let mut quadrants = [0usize; 4];
    let mut low_by_bar = [0usize; 2];
    for g in &geometries {
        let est = KneeEstimator::new(*g, EstimatorConfig::default());
        let samples: Vec<_> = (0..40_000).map(|_| sample(&mut rng, g, &est)).collect();
        for (s, code) in samples.iter().zip(check_all_kernels(&est, &samples)) {
            codes[usize::from(code)] += 1;
            let e = est.estimate(s);
            if code == 0 {
                quadrants[((e.psi_rad + PI) / (PI / 2.0)).min(3.0) as usize] += 1;
            }
            if let Some(Invalid::LowSpecificForce { bar, .. }) = e.invalid {
                low_by_bar[bar as usize] += 1;
            }
        }
    }
    // The mix reaches every reason and every quadrant of ψ, and free fall is
    // flagged (near-zero specific force, by the threshold and exactly zero).
    assert!(codes.iter().all(|&c| c > 100), "reason counts {codes:?}");
    assert!(
        quadrants.iter().all(|&q| q > 1000),
        "quadrant counts {quadrants:?}"
    );
    assert!(
        low_by_bar.iter().all(|&c| c > 0),
        "low specific force by bar {low_by_bar:?}"
    );
}

#[test]
fn lengths_around_lanes_and_blocks() {
    let mut rng = SplitMix64(7);
    let g = Geometry::nominal();
    let est = KneeEstimator::new(g, EstimatorConfig::default());
    for n in [
        0, 1, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 63, 64, 65, 127, 128, 129, 1000, 1031,
    ] {
        let samples: Vec<_> = (0..n).map(|_| sample(&mut rng, &g, &est)).collect();
        check_all_kernels(&est, &samples);
    }
}

#[test]
fn one_out_of_range_sample_in_a_block_leaves_the_others_alone() {
    let g = Geometry::nominal();
    let est = KneeEstimator::new(g, EstimatorConfig::default());
    let mut rng = SplitMix64(11);
    for bad in AWKWARD {
        for at in [0, 3, 31, 63, 64, 99] {
            let mut samples: Vec<_> = (0..100)
                .map(|_| AccelSample::new(forward::ideal_channels(&g, &state(&mut rng))))
                .collect();
            samples[at].accel_mps2[at % N_CHANNELS] = bad;
            check_all_kernels(&est, &samples);
        }
    }
}

#[test]
fn an_unsupported_kernel_runs_as_the_portable_one() {
    // Whatever this machine supports, asking for any kernel is safe and
    // gives the same result; `detect` picks a supported one.
    assert!(Kernel::detect().is_supported());
    let g = Geometry::nominal();
    let est = KneeEstimator::new(g, EstimatorConfig::default());
    let mut rng = SplitMix64(3);
    let samples: Vec<_> = (0..300).map(|_| sample(&mut rng, &g, &est)).collect();
    let columns = SampleColumns::from_samples(&samples);
    let mut reference = Angles::zeroed(samples.len());
    est.estimate_columns_with(
        Kernel::Portable,
        &columns.columns(),
        &mut reference.columns_mut(),
    )
    .expect("equal lengths");
    for kernel in Kernel::ALL {
        let mut out = Angles::zeroed(samples.len());
        est.estimate_columns_with(kernel, &columns.columns(), &mut out.columns_mut())
            .expect("equal lengths");
        let bits = |a: &Angles| -> Vec<u64> {
            a.psi_rad
                .iter()
                .chain(&a.theta1_rad)
                .chain(&a.theta2_rad)
                .map(|x| x.to_bits())
                .collect()
        };
        assert_eq!(bits(&out), bits(&reference), "{}", kernel.name());
        assert_eq!(out.reason, reference.reason, "{}", kernel.name());
    }
}
