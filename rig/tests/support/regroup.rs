//! Rewrites a recording's records with the `mcap` crate's writer, the same
//! metadata and messages in the same order, in one of two chunk layouts:
//! mixed (every chunk holds every topic, as the recorder writes today) or
//! grouped (a second of `/acc8r/sample` and the low-rate topics, its chunk
//! ended, then that second's `/knee`, `/reference`, `/truth` in chunks of
//! their own). Shared by the tests (`rig/tests/skip.rs`) and the benchmark
//! (`rig/examples/regroup.rs`), which includes this file.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{anyhow, Context, Result};
use rig::mcap_read::{read_mcap, Event, ReadOptions};

/// The topics that go into chunks of their own when grouped.
pub const DERIVED: [&str; 3] = ["/knee", "/reference", "/truth"];

/// Rewrites `input` into `output`, `grouped` or mixed.
pub fn regroup(input: &Path, output: &Path, grouped: bool) -> Result<()> {
    let bytes = std::fs::read(input).with_context(|| format!("reading {}", input.display()))?;
    let summary = mcap::Summary::read(&bytes)?.ok_or_else(|| anyhow!("no summary"))?;
    let file = std::fs::File::create(output)?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .chunk_size(Some(1 << 20))
        .profile("")
        .create(BufWriter::new(file))?;
    let mut ids: Vec<u16> = summary.schemas.keys().copied().collect();
    ids.sort_unstable();
    for id in ids {
        let s = &summary.schemas[&id];
        w.add_schema_with_id(id, &s.name, &s.encoding, &s.data)?;
    }
    let mut derived = BTreeMap::new();
    let mut ids: Vec<u16> = summary.channels.keys().copied().collect();
    ids.sort_unstable();
    for id in ids {
        let c = &summary.channels[&id];
        let schema = c.schema.as_ref().map_or(0, |s| s.id);
        w.add_channel_with_id(id, schema, &c.topic, &c.message_encoding, &c.metadata)?;
        derived.insert(id, DERIVED.contains(&c.topic.as_str()));
    }
    let mut held: Vec<(u16, u64, Vec<u8>)> = Vec::new();
    let mut second_start: Option<u64> = None;
    let mut error: Option<mcap::McapError> = None;
    let write_held = |w: &mut mcap::Writer<_>, held: &mut Vec<(u16, u64, Vec<u8>)>| {
        w.flush()?;
        for (channel_id, log_time, data) in held.drain(..) {
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: 0,
                log_time,
                publish_time: log_time,
            };
            w.write_to_known_channel(&header, &data)?;
        }
        w.flush()
    };
    read_mcap(&bytes[..], "input", ReadOptions::default(), |event| {
        let outcome = match event {
            Event::Metadata { name, entries } => w.write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: entries.clone(),
            }),
            Event::Message {
                channel_id,
                log_time_ns,
                data,
                ..
            } => (|| {
                if grouped {
                    let start = *second_start.get_or_insert(log_time_ns);
                    if log_time_ns >= start + 1_000_000_000 {
                        write_held(&mut w, &mut held)?;
                        second_start = Some(log_time_ns);
                    }
                    if derived.get(&channel_id) == Some(&true) {
                        held.push((channel_id, log_time_ns, data.to_vec()));
                        return Ok(());
                    }
                }
                let header = mcap::records::MessageHeader {
                    channel_id,
                    sequence: 0,
                    log_time: log_time_ns,
                    publish_time: log_time_ns,
                };
                w.write_to_known_channel(&header, data)
            })(),
        };
        if let Err(e) = outcome {
            error.get_or_insert(e);
        }
        Ok(())
    })?;
    if let Some(e) = error {
        return Err(e.into());
    }
    write_held(&mut w, &mut held)?;
    w.finish()?;
    Ok(())
}
