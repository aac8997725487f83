//! Validation throughput (issue 14, item 2): `rig validate`'s reading and
//! analysis of a recording of the simulated rig, made here once (a 20 s
//! free swing at 2 kHz through `rig record --mock-link none`, 40 000
//! samples, in a temporary file), and the analysis alone on its store.
//! Figures in docs/benchmarks.md; no timed assertion anywhere.
//!
//! ```text
//! cargo bench -p rig --bench validate -- --warm-up-time 1 --measurement-time 3
//! ```

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::Parser;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rig::cli::{Cli, Command};
use rig::signal::StopFlag;
use rig::validate::{validate_store, ValidationOptions};

const SAMPLES: u64 = 40_000;

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let path = dir.path().join("swing.mcap");
    let cli = Cli::try_parse_from([
        "rig",
        "record",
        "--source",
        "mock:free-swing",
        "--duration",
        "20",
        "--rate",
        "2000",
        "--mock-link",
        "none",
        "--seed",
        "1",
        "--out",
        path.to_str().expect("a UTF-8 path"),
    ])
    .expect("record arguments");
    let Command::Record(args) = &cli.command else {
        unreachable!("parsed as record")
    };
    rig::record::record(args, &StopFlag::Flag(Arc::new(AtomicBool::new(false))))
        .expect("the simulated recording");

    let mut g = c.benchmark_group("validate");
    g.throughput(Throughput::Elements(SAMPLES));
    g.sample_size(10);
    g.bench_function("read_mcap_2khz_20s", |b| {
        b.iter(|| rig::input::for_validation(&path, None, None, false).expect("readable"))
    });
    let input = rig::input::for_validation(&path, None, None, false).expect("readable");
    let opts = ValidationOptions::default();
    g.bench_function("analyse_store_2khz_20s", |b| {
        b.iter(|| {
            validate_store(
                &input.store,
                input.excluded.by_reason.clone(),
                &input.phases,
                &opts,
            )
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
