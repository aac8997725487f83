//! Speed of the simulated rig: samples (and so simulated seconds) per wall
//! second for the free-swing scenario at 500 Hz. Criterion reports elements/s
//! in samples; divide by 500 for simulated seconds per wall second.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use sim::{MockConfig, Scenario, Simulation};

const FS_HZ: f64 = 500.0;
const SIMULATED_S: f64 = 10.0;

fn config(name: &str) -> MockConfig {
    let scenario = Scenario::parse(name).expect("built-in scenario");
    MockConfig {
        fs_hz: FS_HZ,
        ..MockConfig::new(scenario)
    }
}

fn simulate(config: &MockConfig, n: u64) -> i64 {
    let mut sim = Simulation::new(config).expect("default configuration is valid");
    let mut acc = 0i64;
    for _ in 0..n {
        let (raw, truth) = sim.next_sample();
        acc += i64::from(raw.counts[0]);
        black_box(truth);
    }
    acc
}

fn bench(c: &mut Criterion) {
    let n = (SIMULATED_S * FS_HZ) as u64;
    let mut group = c.benchmark_group("simulation");
    group.throughput(Throughput::Elements(n));
    group.sample_size(10);
    group.warm_up_time(Duration::from_millis(500));
    group.measurement_time(Duration::from_secs(3));
    for name in ["free-swing", "forced"] {
        let cfg = config(name);
        // One plain measurement, in the unit bench engineers quote.
        let t0 = Instant::now();
        black_box(simulate(&cfg, n));
        let wall = t0.elapsed().as_secs_f64();
        eprintln!(
            "{name} @ {FS_HZ} Hz: {:.0} simulated s per wall s",
            SIMULATED_S / wall
        );
        group.bench_function(format!("{name} {FS_HZ} Hz, {SIMULATED_S} s"), |b| {
            b.iter(|| black_box(simulate(&cfg, n)))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
