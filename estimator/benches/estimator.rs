//! Throughput of the estimator: the streaming API per sample (with and without
//! the paper's 5 Hz causal low-pass), the batch API and zero-phase filtering on
//! 10 000 samples. Run with `cargo bench -p rig-estimator`; `-- --quick` for a
//! fast pass. Figures are elements (samples) per second. The batch group
//! runs the kernel detected at run time and then every kernel the CPU
//! supports (`batch/estimate_columns_{portable,avx2_fma,avx512}_10k`).

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use estimator::batch::{Angles, Kernel, SampleColumns};
use estimator::{
    estimate_batch, filtfilt, Butterworth, EstimatorConfig, Geometry, KneeEstimator,
    StreamingEstimator,
};

#[path = "support/mod.rs"]
mod support;
use support::{plain_loop, samples, FS_HZ, N};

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

    let g = Geometry::nominal();
    let mut group = c.benchmark_group("plain");
    group.throughput(Throughput::Elements(N as u64));
    group.bench_function("eq5_eq8_libm_atan2_10k", |b| {
        b.iter(|| plain_loop(&g, black_box(&data)))
    });
    group.finish();

    let mut group = c.benchmark_group("batch");
    group.throughput(Throughput::Elements(N as u64));
    let columns = SampleColumns::from_samples(&data);
    let mut angles = Angles::zeroed(N);
    // The kernel `estimate_columns` detects (named in the output), then
    // each kernel this CPU supports.
    eprintln!("batch kernel detected: {}", Kernel::detect().name());
    group.bench_function("estimate_columns_10k", |b| {
        b.iter(|| {
            est.estimate_columns(black_box(&columns.columns()), &mut angles.columns_mut())
                .expect("equal lengths")
        })
    });
    for kernel in Kernel::ALL.into_iter().filter(|k| k.is_supported()) {
        group.bench_function(format!("estimate_columns_{}_10k", kernel.name()), |b| {
            b.iter(|| {
                est.estimate_columns_with(
                    kernel,
                    black_box(&columns.columns()),
                    &mut angles.columns_mut(),
                )
                .expect("equal lengths")
            })
        });
    }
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
