//! The speed target: an hour at 500 Hz (1.8 M samples × 8 channels)
//! through the whole analysis (Welch, Allan cascade, moments, runs, timing)
//! and the figures, in under 10 s. `cargo bench -p rig-characterise`.
use characterise::{ChannelAnalyser, ChannelConfig, FftPlanner, Timing};
use criterion::{criterion_group, criterion_main, Criterion};

const FS_HZ: f64 = 500.0;
const SAMPLES: u64 = 3600 * 500;

/// A cheap deterministic noise (xorshift, sum of two uniforms).
fn noise(state: &mut u64) -> f64 {
    let mut next = || {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 11) as f64 / (1u64 << 53) as f64
    };
    next() + next() - 1.0
}

fn hour(samples: u64) -> f64 {
    let cfg = ChannelConfig::new(FS_HZ);
    let mut planner = FftPlanner::new();
    let mut ch: Vec<ChannelAnalyser> = (0..8)
        .map(|_| ChannelAnalyser::with_planner(&cfg, &mut planner))
        .collect();
    let mut timing = Timing::new(FS_HZ);
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    for k in 0..samples {
        for c in &mut ch {
            let v = 1e-3 * noise(&mut state);
            c.push(v, (v * 1e4) as i64, false);
        }
        timing.push(k, 2000 * k, Some(2_000_000 * k));
    }
    let figures: Vec<_> = ch.iter().map(ChannelAnalyser::finish).collect();
    figures.iter().map(|f| f.std).sum::<f64>() + timing.figures().span_s
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("characterise");
    g.sample_size(10);
    g.bench_function("hour_500hz_8ch", |b| b.iter(|| hour(SAMPLES)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
