//! Which zstd level and chunk size for rig's MCAP recordings: every message
//! of a recording (`rig record … --out X.mcap`) is written again into memory
//! with `mcap::Writer` and single-threaded zstd (as the recorder wrote before
//! it had its own writer, `recording::mcap_write`; the level and chunk size
//! chosen here are that writer's), for
//! levels 1–5 and chunks of 256 KiB to 4 MiB; printed: the best of three
//! wall times, the input rate (MB of uncompressed records per second) and the
//! size relative to the uncompressed message data.
//!
//! ```text
//! cargo run --release -p rig --example zstd_choice -- X.mcap
//! ```

use std::io::Cursor;
use std::time::Instant;

type Failure = Box<dyn std::error::Error>;

fn main() -> Result<(), Failure> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: zstd_choice RECORDING.mcap")?;
    let bytes = std::fs::read(&path)?;
    let messages: Vec<mcap::Message<'_>> =
        mcap::MessageStream::new(&bytes)?.collect::<Result<_, _>>()?;
    let raw: usize = messages.iter().map(|m| m.data.len()).sum();
    let mut out = String::new();
    out.push_str(&format!(
        "{path}: {} messages, {:.1} MB of message data\n",
        messages.len(),
        raw as f64 / 1e6
    ));
    out.push_str("level  chunk_KiB  best_wall_ms  input_MB/s  size/raw\n");
    for level in [1u32, 2, 3, 5] {
        for chunk in [256usize << 10, 1 << 20, 4 << 20] {
            let mut best = f64::INFINITY;
            let mut size = 0;
            for _ in 0..3 {
                let opts = mcap::WriteOptions::new()
                    .compression(Some(mcap::Compression::Zstd))
                    .compression_level(level)
                    .compression_threads(0)
                    .chunk_size(Some(chunk as u64));
                let start = Instant::now();
                let mut w = opts.create(Cursor::new(Vec::with_capacity(raw)))?;
                for m in &messages {
                    w.write(m)?;
                }
                w.finish()?;
                let written = w.into_inner().into_inner();
                best = best.min(start.elapsed().as_secs_f64());
                size = written.len();
            }
            out.push_str(&format!(
                "{level:>5}  {:>9}  {:>12.1}  {:>10.0}  {:>8.3}\n",
                chunk >> 10,
                best * 1e3,
                raw as f64 / best / 1e6,
                size as f64 / raw as f64
            ));
        }
    }
    std::io::Write::write_all(&mut std::io::stdout(), out.as_bytes())?;
    Ok(())
}
