//! `KneeEstimator::estimate`, `StreamingEstimator::update` and
//! `KneeEstimator::estimate_columns` allocate nothing per sample (issues 7, 14): a counting global allocator sees no allocation while
//! thousands of samples go through them.

use estimator::batch::{Angles, SampleColumns};
use estimator::{
    forward, AccelSample, Butterworth, EstimatorConfig, Geometry, KneeEstimator, PendulumState,
    StreamingEstimator,
};

/// Allocations made by `f` (the `allocation-counter` crate's counting global
/// allocator; the workspace forbids the unsafe code a hand-written one needs).
fn allocations_in(f: impl FnOnce()) -> u64 {
    allocation_counter::measure(f).count_total
}

#[test]
fn estimate_and_update_allocate_nothing_per_sample() {
    let geometry = Geometry::nominal();
    // A swing through valid and invalid samples (free fall makes some of them
    // invalid, so the rejection paths run too).
    let samples: Vec<AccelSample> = (0..4000)
        .map(|k| {
            let t = f64::from(k) * 0.002;
            let state = PendulumState {
                theta1_rad: 0.5 * (3.0 * t).sin(),
                theta2_rad: 0.9 * (2.0 * t).cos(),
                omega1_radps: 1.5 * (3.0 * t).cos(),
                omega2_radps: -1.8 * (2.0 * t).sin(),
                alpha1_radps2: -4.5 * (3.0 * t).sin(),
                alpha2_radps2: -3.6 * (2.0 * t).cos(),
            };
            let mut s = AccelSample::new(forward::ideal_channels(&geometry, &state));
            if k % 997 == 0 {
                s.accel_mps2 = [0.0; 8]; // free fall: low specific force
            }
            if k % 1009 == 0 {
                s.overrange = 1 << (k % 8);
            }
            s
        })
        .collect();
    let knee = KneeEstimator::new(geometry, EstimatorConfig::default());
    let mut streaming = StreamingEstimator::with_lowpass(
        KneeEstimator::new(geometry, EstimatorConfig::default()),
        Butterworth::lowpass(2, 5.0, 500.0).expect("a 5 Hz low-pass at 500 Hz is valid"),
    );
    // Warm up outside the count (lazy statics, first-call paths).
    let _ = knee.estimate(&samples[0]);
    let _ = streaming.update(&samples[0]);

    let mut valid = 0usize;
    let n = allocations_in(|| {
        for s in &samples {
            if knee.estimate(s).is_valid() {
                valid += 1;
            }
            let _ = std::hint::black_box(streaming.update(s));
        }
    });
    assert_eq!(n, 0, "{n} allocations over {} samples", samples.len());
    // The column batch path, columns and outputs made beforehand.
    let columns = SampleColumns::from_samples(&samples);
    let mut angles = Angles::zeroed(samples.len());
    let n = allocations_in(|| {
        let done = knee
            .estimate_columns(&columns.columns(), &mut angles.columns_mut())
            .expect("equal lengths");
        assert_eq!(done, samples.len());
    });
    assert_eq!(n, 0, "{n} allocations in estimate_columns");
    // The count can fail: a Vec built inside the watch is seen.
    let seen = allocations_in(|| {
        let v: Vec<u8> = std::hint::black_box(Vec::with_capacity(16));
        drop(v);
    });
    assert_eq!(seen, 1);
    assert!(valid > 3900 && valid < samples.len(), "valid {valid}");
}
