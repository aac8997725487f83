//! The per-sample messages of a recording: their JSON written straight into
//! a buffer (`recording::json`) against `serde_json::to_writer` of the same
//! messages (the bytes are equal: unit tests), and the whole per-sample
//! write through the `Recorder` (JSON, MCAP records, zstd on its writing
//! thread) into memory.
//!
//! ```text
//! cargo bench -p rig --bench messages -- --warm-up-time 1 --measurement-time 3
//! ```

use std::hint::black_box;
use std::io::Cursor;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use drivers::BoardTimeProvenance;
use rig::recording::json::WriteJson;
use rig::recording::{KneeMsg, Recorder, ReferenceMsg, SampleMsg, TruthMsg};

const N: usize = 1000;

/// A second of a 1 kHz swing: counts, angles and rates as a recording has them.
fn messages() -> Vec<(SampleMsg, KneeMsg, ReferenceMsg, TruthMsg)> {
    (0..N)
        .map(|k| {
            let t = k as f64 * 1e-3;
            let psi = 0.6 * (std::f64::consts::TAU * 0.7 * t).sin();
            let counts =
                std::array::from_fn(|i| ((i as f64 + 1.0) * 517.0 * (t + psi).cos()) as i16);
            (
                SampleMsg {
                    seq: k as u64,
                    board_time_us: k as u64 * 1000,
                    counts,
                    resolver: (psi.rem_euclid(std::f64::consts::TAU) * 10430.378) as u16,
                    flags: 0,
                    host_time_ns: Some(1_700_000_000_000_000_000 + k as u64 * 1_000_123),
                    board_time: Some(BoardTimeProvenance::Measured),
                },
                KneeMsg {
                    psi: Some(psi + 1e-4 * t),
                    valid: true,
                    theta1: Some(0.3 * psi),
                    reason: None,
                },
                ReferenceMsg {
                    psi: Some(psi),
                    valid: true,
                },
                TruthMsg {
                    theta1: 0.3 * psi,
                    theta2: 1.3 * psi,
                    psi,
                    omega1: 0.8 * psi.cos(),
                    omega2: 2.1 * psi.cos(),
                },
            )
        })
        .collect()
}

fn json(c: &mut Criterion) {
    let msgs = messages();
    let mut g = c.benchmark_group("json");
    g.throughput(Throughput::Elements(N as u64));
    let mut buf = Vec::with_capacity(512);
    g.bench_function("write_json_4_topics_1k", |b| {
        b.iter(|| {
            let mut bytes = 0;
            for (s, k, r, t) in &msgs {
                for m in [s as &dyn WriteJson, k, r, t] {
                    buf.clear();
                    m.write_json(&mut buf);
                    bytes += buf.len();
                }
            }
            black_box(bytes)
        })
    });
    g.bench_function("serde_json_4_topics_1k", |b| {
        b.iter(|| {
            let mut bytes = 0;
            for (s, k, r, t) in &msgs {
                buf.clear();
                serde_json::to_writer(&mut buf, s).unwrap_or_default();
                bytes += buf.len();
                buf.clear();
                serde_json::to_writer(&mut buf, k).unwrap_or_default();
                bytes += buf.len();
                buf.clear();
                serde_json::to_writer(&mut buf, r).unwrap_or_default();
                bytes += buf.len();
                buf.clear();
                serde_json::to_writer(&mut buf, t).unwrap_or_default();
                bytes += buf.len();
            }
            black_box(bytes)
        })
    });
    g.finish();
}

fn recorder(c: &mut Criterion) {
    let msgs = messages();
    let mut g = c.benchmark_group("recorder");
    g.throughput(Throughput::Elements(N as u64));
    g.sample_size(20);
    g.bench_function("write_4_topics_1k_zstd", |b| {
        b.iter(|| {
            let mut rec = Recorder::new(Cursor::new(Vec::with_capacity(1 << 20)), "bench")
                .unwrap_or_else(|e| panic!("{e}"));
            for (s, k, r, t) in &msgs {
                let ns = s.board_time_us * 1000;
                let ok = rec.write_sample(ns, s).is_ok()
                    && rec.write_knee(ns, k).is_ok()
                    && rec.write_reference(ns, r).is_ok()
                    && rec.write_truth(ns, t).is_ok();
                assert!(ok);
            }
            black_box(rec.finish_into_inner().map(|w| w.into_inner().len()).ok())
        })
    });
    g.finish();
}

criterion_group!(benches, json, recorder);
criterion_main!(benches);
