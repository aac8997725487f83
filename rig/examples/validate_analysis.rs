//! The analysis part of `rig validate` alone (issue 14, item 2): reads a
//! recording into its sample store once (as `rig validate` does), then times
//! `validate::validate_store` on it, best of N runs; prints the wall time,
//! the process CPU time per run (Linux: `/proc/self/stat`, 10 ms ticks) and
//! the rate, and writes the figures as JSON for comparing two builds.
//! Figures in docs/benchmarks.md.
//!
//! ```text
//! cargo run --release -p rig --example validate_analysis -- X.mcap [RUNS] [OUT.json]
//! ```

use std::time::Instant;

use rig::validate::{validate_store, ValidationOptions};

type Failure = Box<dyn std::error::Error>;

/// User + system CPU time of this process, s (`None` off Linux).
fn cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() -> Result<(), Failure> {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .ok_or("usage: validate_analysis RECORDING.mcap [RUNS] [OUT.json]")?;
    let runs: usize = args.get(2).map_or(Ok(3), |s| s.parse())?;
    let t = Instant::now();
    let input = rig::input::for_validation(path.as_ref(), None, None, false)?;
    let read_s = t.elapsed().as_secs_f64();
    let opts = ValidationOptions::default();
    let (mut best, mut v) = (f64::INFINITY, None);
    let cpu0 = cpu_s();
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        let r = validate_store(
            &input.store,
            input.excluded.by_reason.clone(),
            &input.phases,
            &opts,
        );
        best = best.min(t.elapsed().as_secs_f64());
        v = Some(r);
    }
    let cpu = match (cpu0, cpu_s()) {
        (Some(a), Some(b)) => format!("{:.3} s", (b - a) / runs.max(1) as f64),
        _ => "unknown".into(),
    };
    if let Some(out) = args.get(3) {
        let out = std::path::Path::new(out);
        rig::output::refuse_same_files(
            &[("the recording".into(), std::path::Path::new(path))],
            &[("OUT.json".into(), out)],
        )?;
        rig::output::write_whole(out, &serde_json::to_string_pretty(&v)?)?;
    }
    let n = input.store.len();
    rig::output::print(&format!(
        "{path}: {n} samples; read {read_s:.3} s; analysis best of {runs}: {best:.3} s wall, \
         {cpu} CPU a run, {:.0} k samples/s\n",
        n as f64 / best / 1e3
    ))?;
    Ok(())
}
