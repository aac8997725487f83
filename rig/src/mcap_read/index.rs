//! The summary's chunk index of a regular file, checked against the file,
//! as the plan of the chunks a reading need not decompress
//! ([`super::read_mcap_skipping`]).
//!
//! Read with `read_at`, so the offset of the stream being read is not
//! moved. Nothing here is trusted that the file does not confirm: the
//! footer, the summary's CRC (when stored), every chunk the index names
//! (its record header and chunk header at that offset agree with the
//! index), the message indexes that follow it (they are exactly the ones
//! the index names, each well formed) and the statistics (message counts
//! per channel and chunk count equal the indexes' sums). Any disagreement
//! makes the whole index unused: the file is then read whole, as without
//! one.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::os::unix::fs::FileExt;

use mcap::records::{op, ChunkIndex, Record, Statistics};

use super::MAX_RECORD_BYTES;

/// Longest summary section read, bytes (an hour at 2 kHz has about 60 kB).
const MAX_SUMMARY_BYTES: u64 = 64 << 20;

/// Footer record (opcode, length, three fields) and the end magic.
const FOOTER_AND_MAGIC: u64 = 9 + 20 + 8;

/// A chunk that need not be decompressed.
#[derive(Debug)]
pub(super) struct Unread {
    /// Its record body's length, bytes (as the stream must find it).
    pub body_len: u64,
    /// Messages per channel, from its message indexes.
    pub counts: Vec<(u16, u64)>,
}

/// What the summary tells, checked.
#[derive(Debug, Default)]
pub(super) struct Plan {
    /// Chunks holding only unneeded topics (by the summary's channels), by
    /// the byte offset of their record.
    pub unread: HashMap<u64, Unread>,
    /// The summary's channels: id and topic.
    pub channels: HashMap<u16, String>,
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn read_at(file: &File, at: u64, len: u64) -> Result<Vec<u8>, String> {
    let mut buf = vec![0u8; len as usize];
    file.read_exact_at(&mut buf, at)
        .map_err(|e| format!("cannot read {len} bytes at byte {at}: {e}"))?;
    Ok(buf)
}

/// The plan for `file`: the chunks whose every channel is on one of
/// `unneeded`; `Err` says why the index cannot be used.
pub(super) fn plan(file: &File, unneeded: &[&str]) -> Result<Plan, String> {
    let meta = file
        .metadata()
        .map_err(|e| format!("no file metadata: {e}"))?;
    if !meta.is_file() {
        return Err("not a regular file".into());
    }
    let len = meta.len();
    if len < 8 + FOOTER_AND_MAGIC {
        return Err(format!("{len} bytes: too short for a footer"));
    }
    let footer_at = len - FOOTER_AND_MAGIC;
    let tail = read_at(file, footer_at, FOOTER_AND_MAGIC)?;
    if tail[0] != op::FOOTER || u64_at(&tail, 1) != Some(20) || tail[29..] != *mcap::MAGIC {
        return Err(format!(
            "no footer and end magic at byte {footer_at} (a file being written, or truncated)"
        ));
    }
    let (Some(summary_start), Some(summary_crc)) = (u64_at(&tail, 9), u32_at(&tail, 25)) else {
        return Err("unreadable footer".into());
    };
    if summary_start == 0 {
        return Err("no summary section".into());
    }
    if summary_start < 8 || summary_start > footer_at {
        return Err(format!(
            "the footer's summary start {summary_start} is outside the file"
        ));
    }
    if footer_at - summary_start > MAX_SUMMARY_BYTES {
        return Err(format!(
            "a summary of {} bytes, more than the {} MiB read",
            footer_at - summary_start,
            MAX_SUMMARY_BYTES >> 20
        ));
    }
    // The summary CRC covers the summary and the footer up to the CRC.
    let covered = read_at(file, summary_start, footer_at + 9 + 16 - summary_start)?;
    if summary_crc != 0 && crc32fast::hash(&covered) != summary_crc {
        return Err("the summary section fails its CRC".into());
    }
    let summary = &covered[..(footer_at - summary_start) as usize];
    let mut channels = HashMap::new();
    let mut indexes: Vec<ChunkIndex> = Vec::new();
    let mut stats: Option<Statistics> = None;
    let mut pos = 0usize;
    while pos < summary.len() {
        let at = summary_start + pos as u64;
        let (Some(&opcode), Some(body_len)) = (summary.get(pos), u64_at(summary, pos + 1)) else {
            return Err(format!("the summary ends inside the record at byte {at}"));
        };
        let body = usize::try_from(body_len)
            .ok()
            .and_then(|l| (pos + 9).checked_add(l))
            .and_then(|end| summary.get(pos + 9..end))
            .ok_or_else(|| format!("the summary record at byte {at} runs past the summary"))?;
        pos += 9 + body.len();
        if !matches!(opcode, op::CHANNEL | op::CHUNK_INDEX | op::STATISTICS) {
            continue;
        }
        match mcap::parse_record(opcode, body) {
            Ok(Record::Channel(c)) => {
                channels.insert(c.id, c.topic);
            }
            Ok(Record::ChunkIndex(ci)) => indexes.push(ci),
            Ok(Record::Statistics(s)) => stats = Some(s),
            Ok(_) => {}
            Err(e) => {
                return Err(format!(
                    "the summary record at byte {at} is unreadable: {e}"
                ))
            }
        }
    }
    if indexes.is_empty() {
        return Err("the summary has no chunk index".into());
    }
    indexes.sort_by_key(|ci| ci.chunk_start_offset);
    let mut unread = HashMap::new();
    let mut totals: BTreeMap<u16, u64> = BTreeMap::new();
    let mut previous_end = 8u64;
    for ci in &indexes {
        let counts = check_chunk(file, ci, previous_end, summary_start)?;
        previous_end = ci.chunk_start_offset + ci.chunk_length + ci.message_index_length;
        for &(ch, n) in &counts {
            *totals.entry(ch).or_default() += n;
        }
        let all_unneeded = !counts.is_empty()
            && counts.iter().all(|(ch, _)| {
                channels
                    .get(ch)
                    .is_some_and(|t: &String| unneeded.contains(&t.as_str()))
            });
        if all_unneeded {
            unread.insert(
                ci.chunk_start_offset,
                Unread {
                    body_len: ci.chunk_length - 9,
                    counts,
                },
            );
        }
    }
    if let Some(s) = stats {
        let stated: BTreeMap<u16, u64> = s
            .channel_message_counts
            .into_iter()
            .filter(|&(_, n)| n > 0)
            .collect();
        totals.retain(|_, n| *n > 0);
        let total: u64 = totals.values().sum();
        if s.chunk_count as usize != indexes.len() || s.message_count != total || stated != totals {
            return Err(format!(
                "the statistics ({} messages in {} chunks) disagree with the chunk and message \
                 indexes ({total} messages in {} chunks, or other counts per channel)",
                s.message_count,
                s.chunk_count,
                indexes.len()
            ));
        }
    }
    Ok(Plan { unread, channels })
}

/// Checks the chunk `ci` names and the message indexes after it against the
/// file; returns its messages per channel.
fn check_chunk(
    file: &File,
    ci: &ChunkIndex,
    previous_end: u64,
    summary_start: u64,
) -> Result<Vec<(u16, u64)>, String> {
    let at = ci.chunk_start_offset;
    let wrong = |what: &str| format!("the chunk index names byte {at}, {what}");
    let end = at
        .checked_add(ci.chunk_length)
        .and_then(|e| e.checked_add(ci.message_index_length))
        .filter(|&e| at >= previous_end && e <= summary_start)
        .ok_or_else(|| wrong("overlapping another chunk or outside the data section"))?;
    if ci.chunk_length < 9 + 40 || ci.chunk_length - 9 > MAX_RECORD_BYTES {
        return Err(wrong(&format!(
            "with a length of {} bytes",
            ci.chunk_length
        )));
    }
    if ci.message_index_length > MAX_RECORD_BYTES {
        return Err(wrong("with message indexes too long"));
    }
    let compression_len = ci.compression.len() as u64;
    let head_len = (9 + 40 + compression_len).min(ci.chunk_length);
    let head = read_at(file, at, head_len)?;
    let body_len = ci.chunk_length - 9;
    let fields = (
        head.first().copied(),
        u64_at(&head, 1),
        u64_at(&head, 9),
        u64_at(&head, 17),
        u64_at(&head, 25),
        u32_at(&head, 37),
    );
    let (Some(op::CHUNK), Some(len), Some(start_ns), Some(end_ns), Some(size), Some(c_len)) =
        fields
    else {
        return Err(wrong("where the file holds no chunk record"));
    };
    let c_end = 41 + c_len as usize;
    let compressed = u64_at(&head, c_end);
    if len != body_len
        || start_ns != ci.message_start_time
        || end_ns != ci.message_end_time
        || size != ci.uncompressed_size
        || head.get(41..c_end) != Some(ci.compression.as_bytes())
        || compressed != Some(ci.compressed_size)
        || Some(body_len) != ci.compressed_size.checked_add(c_end as u64 - 9 + 8)
    {
        return Err(wrong(
            "but the chunk there has another length, times, size or compression",
        ));
    }
    let mi_at = at + ci.chunk_length;
    let region = read_at(file, mi_at, end - mi_at)?;
    let mut found: BTreeMap<u16, u64> = BTreeMap::new();
    let mut counts = Vec::new();
    let mut pos = 0usize;
    while pos < region.len() {
        let offset = mi_at + pos as u64;
        let bad = || {
            wrong(&format!(
                "and its message index at byte {offset} is not one"
            ))
        };
        let (Some(op::MESSAGE_INDEX), Some(len), Some(channel), Some(entries_len)) = (
            region.get(pos).copied(),
            u64_at(&region, pos + 1),
            u16_at(&region, pos + 9),
            u32_at(&region, pos + 11),
        ) else {
            return Err(bad());
        };
        let entries_len = u64::from(entries_len);
        if len != 6 + entries_len
            || entries_len % 16 != 0
            || (pos as u64 + 9 + len) > region.len() as u64
            || found.insert(channel, offset).is_some()
        {
            return Err(bad());
        }
        counts.push((channel, entries_len / 16));
        pos += 9 + len as usize;
    }
    if found != ci.message_index_offsets {
        return Err(wrong(
            "but the message indexes after that chunk are for other channels or elsewhere",
        ));
    }
    Ok(counts)
}
