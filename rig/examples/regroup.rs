//! Rewrites a recording in the grouped chunk layout (or the mixed one), for
//! measuring what skipping unneeded chunks saves (docs/benchmarks.md,
//! "Chunks not decompressed"):
//!
//! ```text
//! cargo run --release -p rig --example regroup -- f600.mcap f600-grouped.mcap grouped
//! cargo run --release -p rig --example regroup -- f600.mcap f600-mixed.mcap mixed
//! ```

#[path = "../tests/support/regroup.rs"]
mod regroup;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [input, output, layout] = args.as_slice() else {
        anyhow::bail!("usage: regroup IN.mcap OUT.mcap grouped|mixed");
    };
    let grouped = match layout.as_str() {
        "grouped" => true,
        "mixed" => false,
        other => anyhow::bail!("layout `{other}`: grouped or mixed"),
    };
    regroup::regroup(input.as_ref(), output.as_ref(), grouped)
}
