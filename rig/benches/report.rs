//! The report's own cost (issue 12; docs/benchmarks.md, docs/reports.md):
//! drawing (per-pixel-column envelopes and histograms, with the
//! validation's zero-phase low-pass for the low-pass curves) over a
//! 30-minute 2 kHz store, and writing the three files of the default
//! acceptance run from its gathered record. Reading the recording is the
//! validation's and is measured there.
//!
//! `cargo bench -p rig --bench report -- --warm-up-time 1 --measurement-time 3`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::process::Command;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use rig::report::{gather, render};
use rig::validate::{SampleStore, ValidationOptions};

/// The default acceptance run's report record, gathered once.
fn acceptance() -> (tempfile::TempDir, gather::Doc) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let plan = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../fixtures/plans/acceptance.toml"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", plan, "--source", "mock", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc = gather::gather(&out.join("recording.mcap"), &gather::Options::default()).unwrap();
    (dir, doc)
}

/// 30 minutes at 2 kHz: a 0.7 Hz swing of ±40° (0.7 rad) and an
/// estimate off by up to 0.23° of noise-like error.
fn store_30_min() -> SampleStore {
    let n = 30 * 60 * 2000;
    let mut s = SampleStore::radians();
    for i in 0..n {
        let t = i as f64 / 2000.0;
        let psi = 0.7 * (std::f64::consts::TAU * 0.7 * t).sin();
        let e = 0.004 * ((i * 7919 % 1000) as f64 / 500.0 - 1.0);
        s.push(t, Some(psi + e), Some(psi));
    }
    s
}

/// CPU time of the calling thread (Linux: `/proc/thread-self/schedstat`'s
/// first field, ns); zero where it cannot be read.
fn thread_cpu() -> Duration {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .map_or(Duration::ZERO, Duration::from_nanos)
}

fn bench(c: &mut Criterion) {
    let (_dir, doc) = acceptance();
    let mut g = c.benchmark_group("report");
    g.sample_size(10);
    g.bench_function("render_acceptance_html_md_json", |b| {
        b.iter(|| {
            let h = render::html(black_box(&doc));
            let m = render::markdown(&doc);
            let j = render::json(&doc);
            h.len() + m.len() + j.len()
        })
    });
    let store = store_30_min();
    let opts = ValidationOptions::default();
    // The run's phases stretched over the 30 minutes, so that every sample
    // is drawn twice (whole run and its phase), as in a real recording.
    let mut record = doc.record.clone();
    let n = record.phases.len() as f64;
    let span = store.t_s(store.len() - 1) + 1e-3;
    for (k, p) in record.phases.iter_mut().enumerate() {
        p.start_s = span * k as f64 / n;
        p.end_s = Some(span * (k + 1) as f64 / n);
    }
    g.bench_function("draw_30min_2khz_3.6M_samples", |b| {
        b.iter(|| {
            let (whole, per) = gather::plots(black_box(&store), &opts, &record);
            whole.len() + per.len()
        })
    });
    // The same in CPU time of this thread (the drawing is single-threaded):
    // on a machine shared with other builds the wall time above is not
    // the work's.
    g.bench_function("draw_30min_2khz_3.6M_samples_cpu_time", |b| {
        b.iter_custom(|iters| {
            let start = thread_cpu();
            for _ in 0..iters {
                black_box(gather::plots(black_box(&store), &opts, &record));
            }
            thread_cpu().saturating_sub(start)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
