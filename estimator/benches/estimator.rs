//! Throughput of the estimator: the streaming API per sample (with and without
//! the paper's 5 Hz causal low-pass), the batch API and zero-phase filtering on
//! 10 000 samples. Run with `cargo bench -p rig-estimator`; `-- --quick` for a
//! fast pass. Figures are elements (samples) per second.

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use estimator::batch::{Angles, SampleColumns};
use estimator::knee::extrapolate_to_knee;
use estimator::{
    estimate_batch, filtfilt, forward, AccelSample, Butterworth, EstimatorConfig, Geometry,
    KneeEstimator, PendulumState, StreamingEstimator,
};

const N: usize = 10_000;
const FS_HZ: f64 = 500.0;

/// 20 s of a swinging rig at 500 Hz, ψ crossing ±π.
fn samples() -> Vec<AccelSample> {
    let g = Geometry::nominal();
    (0..N)
        .map(|i| {
            let t = i as f64 / FS_HZ;
            let (w1, w2) = (2.0 * PI * 0.5, 2.0 * PI * 0.2);
            let s = PendulumState {
                theta1_rad: 1.2 * (w1 * t).sin(),
                theta2_rad: 1.2 * (w1 * t).sin() + 0.5 + 3.0 * (w2 * t).sin(),
                omega1_radps: 1.2 * w1 * (w1 * t).cos(),
                omega2_radps: 1.2 * w1 * (w1 * t).cos() + 3.0 * w2 * (w2 * t).cos(),
                alpha1_radps2: -1.2 * w1 * w1 * (w1 * t).sin(),
                alpha2_radps2: -1.2 * w1 * w1 * (w1 * t).sin() - 3.0 * w2 * w2 * (w2 * t).sin(),
            };
            AccelSample::new(forward::ideal_channels(&g, &s))
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let data = samples();
    let est = KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default());
    let lowpass = Butterworth::lowpass(2, 5.0, FS_HZ).expect("valid design");

    let mut group = c.benchmark_group("streaming");
    group.throughput(Throughput::Elements(N as u64));
    group.bench_function("update_10k", |b| {
        b.iter_batched_ref(
            || StreamingEstimator::new(est),
            |s| {
                for x in &data {
                    black_box(s.update(black_box(x)));
                }
            },
            BatchSize::SmallInput,
        )
    });
    group.bench_function("update_lowpass_5hz_10k", |b| {
        b.iter_batched_ref(
            || StreamingEstimator::with_lowpass(est, lowpass),
            |s| {
                for x in &data {
                    black_box(s.update(black_box(x)));
                }
            },
            BatchSize::SmallInput,
        )
    });
    group.finish();

    // The peer of the 2× target: eq. 5 and eq. 8 as a plain loop with the
    // platform's atan2 and no validity decision at all.
    let g = Geometry::nominal();
    let r: Vec<f64> = estimator::Site::ALL
        .iter()
        .map(|&s| g.site_r_m(s))
        .collect();
    let mut group = c.benchmark_group("plain");
    group.throughput(Throughput::Elements(N as u64));
    group.bench_function("eq5_eq8_libm_atan2_10k", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for x in black_box(&data) {
                let a = &x.accel_mps2;
                let lt = extrapolate_to_knee(a[0], r[0], a[1], r[1]);
                let lr = extrapolate_to_knee(a[2], r[0], a[3], r[1]);
                let ut = extrapolate_to_knee(a[4], r[2], a[5], r[3]);
                let ur = extrapolate_to_knee(a[6], r[2], a[7], r[3]);
                acc += (lr * ut - lt * ur).atan2(ur * lr + ut * lt);
            }
            acc
        })
    });
    group.finish();

    let mut group = c.benchmark_group("batch");
    group.throughput(Throughput::Elements(N as u64));
    let columns = SampleColumns::from_samples(&data);
    let mut angles = Angles::zeroed(N);
    group.bench_function("estimate_columns_10k", |b| {
        b.iter(|| {
            est.estimate_columns(black_box(&columns.columns()), &mut angles.columns_mut())
                .expect("equal lengths")
        })
    });
    group.bench_function("estimate_batch_10k", |b| {
        b.iter(|| estimate_batch(&est, black_box(&data)))
    });
    let psi: Vec<f64> = {
        let mut v: Vec<f64> = estimate_batch(&est, &data)
            .iter()
            .map(|e| e.psi_rad)
            .collect();
        estimator::angle::unwrap_in_place(&mut v);
        v
    };
    group.bench_function("filtfilt_5hz_10k", |b| {
        b.iter(|| filtfilt(&lowpass, black_box(&psi)))
    });
    group.finish();
}

criterion_group! {
    name = estimator_benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(30);
    targets = benches
}
criterion_main!(estimator_benches);
