//! A fixed amount of estimator work, for `perf stat` (cycles per sample do
//! not depend on how busy the other cores are, criterion's wall times do):
//!
//! ```text
//! cargo build --release -p rig-estimator --example estimator_throughput
//! perf stat -e cycles:u,instructions:u target/release/examples/estimator_throughput batch 2000
//! ```
//!
//! Modes: `plain` (eq. 5 + eq. 8 with the platform's atan2, no checks),
//! `streaming` (`StreamingEstimator::update`), `batch`
//! (`KneeEstimator::estimate_columns`); the second argument is the number of
//! passes over 10 000 samples. Prints the wall time and samples/s too.

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Instant;

use estimator::batch::{Angles, SampleColumns};
use estimator::knee::extrapolate_to_knee;
use estimator::{
    forward, AccelSample, EstimatorConfig, Geometry, KneeEstimator, PendulumState, Site,
    StreamingEstimator,
};

const N: usize = 10_000;

fn samples() -> Vec<AccelSample> {
    let g = Geometry::nominal();
    (0..N)
        .map(|i| {
            let t = i as f64 / 500.0;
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

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map_or("batch", String::as_str);
    let passes: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let data = samples();
    let g = Geometry::nominal();
    let est = KneeEstimator::new(g, EstimatorConfig::default());
    let columns = SampleColumns::from_samples(&data);
    let mut angles = Angles::zeroed(N);
    let r: Vec<f64> = Site::ALL.iter().map(|&s| g.site_r_m(s)).collect();
    let start = Instant::now();
    let mut acc = 0.0;
    for _ in 0..passes {
        match mode {
            "plain" => {
                for x in black_box(&data) {
                    let a = &x.accel_mps2;
                    let lt = extrapolate_to_knee(a[0], r[0], a[1], r[1]);
                    let lr = extrapolate_to_knee(a[2], r[0], a[3], r[1]);
                    let ut = extrapolate_to_knee(a[4], r[2], a[5], r[3]);
                    let ur = extrapolate_to_knee(a[6], r[2], a[7], r[3]);
                    acc += (lr * ut - lt * ur).atan2(ur * lr + ut * lt);
                }
            }
            "streaming" => {
                let mut s = StreamingEstimator::new(est);
                for x in black_box(&data) {
                    acc += s.update(black_box(x)).estimate.psi_rad;
                }
            }
            _ => {
                let n = est
                    .estimate_columns(black_box(&columns.columns()), &mut angles.columns_mut())
                    .unwrap_or(0);
                acc += black_box(&angles.psi_rad)[n / 2];
            }
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    let total = (passes * N) as f64;
    println!(
        "{mode}: {total:.0} samples in {wall_s:.3} s = {:.1} M samples/s (checksum {acc:.3})",
        total / wall_s / 1e6
    );
}
