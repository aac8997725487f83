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
//! (`KneeEstimator::estimate_columns`, the kernel detected at run time) or
//! `batch-portable`, `batch-avx2_fma`, `batch-avx512` (that kernel: see
//! `estimator::batch::Kernel`); the second argument is the number of passes
//! over 10 000 samples. Prints the wall time, samples/s and the kernel too.

use std::hint::black_box;
use std::time::Instant;

use estimator::batch::{Angles, Kernel, SampleColumns};
use estimator::{EstimatorConfig, Geometry, KneeEstimator, StreamingEstimator};

#[path = "../benches/support/mod.rs"]
mod support;
use support::{plain_loop, samples, N};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map_or("batch", String::as_str);
    let passes: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let data = samples();
    let g = Geometry::nominal();
    let est = KneeEstimator::new(g, EstimatorConfig::default());
    let columns = SampleColumns::from_samples(&data);
    let mut angles = Angles::zeroed(N);
    let kernel = match mode.strip_prefix("batch-") {
        Some(name) => match Kernel::ALL.into_iter().find(|k| k.name() == name) {
            Some(k) if k.is_supported() => k,
            Some(k) => return println!("kernel {} is not supported here", k.name()),
            None => return println!("no kernel {name}"),
        },
        None => Kernel::detect(),
    };
    let start = Instant::now();
    let mut acc = 0.0;
    for _ in 0..passes {
        match mode {
            "plain" => acc += plain_loop(&g, black_box(&data)),
            "streaming" => {
                let mut s = StreamingEstimator::new(est);
                for x in black_box(&data) {
                    acc += s.update(black_box(x)).estimate.psi_rad;
                }
            }
            _ => {
                let n = est
                    .estimate_columns_with(
                        kernel,
                        black_box(&columns.columns()),
                        &mut angles.columns_mut(),
                    )
                    .unwrap_or(0);
                acc += black_box(&angles.psi_rad)[n / 2];
            }
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    let total = (passes * N) as f64;
    let kernel = if mode.starts_with("batch") {
        kernel.name()
    } else {
        "-"
    };
    println!(
        "{mode} (kernel {kernel}): {total:.0} samples in {wall_s:.3} s = {:.1} M samples/s \
         (checksum {acc:.3})",
        total / wall_s / 1e6
    );
}
