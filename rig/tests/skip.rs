//! Chunks not needed are not decompressed (`mcap_read::read_mcap_skipping`,
//! issue 14): files in the grouped layout (derived topics in chunks of
//! their own) and in today's mixed one, made with the `mcap` crate's writer;
//! damaged, truncated and lying files; and `rig validate` of a recording
//! rewritten both ways.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;
#[path = "support/regroup.rs"]
mod regroup;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Cursor;
use std::path::Path;

use anyhow::Result;
use common::{record_from, run, stderr};
use rig::input::NOT_NEEDED_FOR_VALIDATION;
use rig::mcap_read::{read_mcap, read_mcap_skipping, Event, ReadOptions, ReadReport, Unneeded};

const SAMPLE: &str = "/acc8r/sample";
const STATUS: &str = "/acc8r/status";

#[derive(Clone, Copy, PartialEq)]
enum Layout {
    /// Each second: samples and status, chunk ended; then knee, reference,
    /// truth, chunk ended.
    Grouped,
    /// Each second: everything interleaved, chunk ended.
    Mixed,
    /// Grouped, but the derived channels are declared where they are first
    /// used (inside the first derived chunk).
    GroupedLateDeclared,
}

/// A synthetic file of `seconds` seconds, ten samples a second.
fn synthetic(layout: Layout, seconds: u64) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(None)
        .create(&mut out)
        .unwrap();
    let none = BTreeMap::new();
    let sample = w.add_channel(0, SAMPLE, "json", &none).unwrap();
    let status = w.add_channel(0, STATUS, "json", &none).unwrap();
    let mut derived: Vec<u16> = Vec::new();
    let declare = |w: &mut mcap::Writer<_>, derived: &mut Vec<u16>| {
        if derived.is_empty() {
            for t in regroup::DERIVED {
                derived.push(w.add_channel(0, t, "json", &none).unwrap());
            }
        }
    };
    if layout != Layout::GroupedLateDeclared {
        declare(&mut w, &mut derived);
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "rig.run".into(),
        metadata: BTreeMap::from([("k".to_string(), "v".to_string())]),
    })
    .unwrap();
    let msg = |w: &mut mcap::Writer<_>, ch: u16, t: u64, text: String| {
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, text.as_bytes()).unwrap();
    };
    for s in 0..seconds {
        let times: Vec<u64> = (0..10)
            .map(|k| s * 1_000_000_000 + k * 100_000_000)
            .collect();
        msg(&mut w, status, times[0], format!("{{\"s\":{s}}}"));
        if layout == Layout::Mixed {
            for &t in &times {
                msg(&mut w, sample, t, format!("{{\"t\":{t}}}"));
                for (i, &ch) in derived.iter().enumerate() {
                    msg(&mut w, ch, t, format!("{{\"d{i}\":{t}}}"));
                }
            }
            w.flush().unwrap();
            continue;
        }
        for &t in &times {
            msg(&mut w, sample, t, format!("{{\"t\":{t}}}"));
        }
        w.flush().unwrap();
        declare(&mut w, &mut derived);
        for &t in &times {
            for (i, &ch) in derived.iter().enumerate() {
                msg(&mut w, ch, t, format!("{{\"d{i}\":{t}}}"));
            }
        }
        w.flush().unwrap();
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "rig.summary".into(),
        metadata: BTreeMap::new(),
    })
    .unwrap();
    w.finish().unwrap();
    drop(w);
    out.into_inner()
}

/// A message as a reader handed it on: topic, number, offset, time, payload.
type Seen = (String, u64, u64, u64, Vec<u8>);

fn collect(seen: &mut Vec<Seen>) -> impl FnMut(Event<'_>) -> Result<()> + '_ {
    |e| {
        if let Event::Message {
            topic,
            log_time_ns,
            data,
            number,
            offset,
            ..
        } = e
        {
            seen.push((topic.into(), number, offset, log_time_ns, data.to_vec()));
        }
        Ok(())
    }
}

/// Read whole, as always (no file to learn the summary from).
fn full(bytes: &[u8], options: ReadOptions) -> (Result<ReadReport>, Vec<Seen>) {
    let mut seen = Vec::new();
    let r = read_mcap(bytes, "f.mcap", options, collect(&mut seen));
    (r, seen)
}

/// Read from the file `path`, the derived topics not needed.
fn skipping(
    path: &Path,
    options: ReadOptions,
    unneeded: &[&str],
) -> (Result<ReadReport>, Vec<Seen>) {
    let file = File::open(path).unwrap();
    let stream = std::io::BufReader::new(File::open(path).unwrap());
    let mut seen = Vec::new();
    let u = Unneeded {
        file: &file,
        topics: unneeded,
    };
    let r = read_mcap_skipping(stream, "f.mcap", options, Some(u), collect(&mut seen));
    (r, seen)
}

fn needed(seen: &[Seen]) -> Vec<Seen> {
    seen.iter()
        .filter(|s| !NOT_NEEDED_FOR_VALIDATION.contains(&s.0.as_str()))
        .cloned()
        .collect()
}

fn file_with(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// The chunk indexes and channels of `bytes`, by the `mcap` crate.
fn chunks(bytes: &[u8]) -> (Vec<mcap::records::ChunkIndex>, BTreeMap<u16, String>) {
    let s = mcap::Summary::read(bytes).unwrap().unwrap();
    let topics = s
        .channels
        .iter()
        .map(|(&id, c)| (id, c.topic.clone()))
        .collect();
    let mut ci = s.chunk_indexes;
    ci.sort_by_key(|c| c.chunk_start_offset);
    (ci, topics)
}

/// Whether the chunk holds only derived topics.
fn is_derived(ci: &mcap::records::ChunkIndex, topics: &BTreeMap<u16, String>) -> bool {
    !ci.message_index_offsets.is_empty()
        && ci
            .message_index_offsets
            .keys()
            .all(|ch| regroup::DERIVED.contains(&topics[ch].as_str()))
}

/// The first chunk holding samples.
fn sample_chunk<'a>(
    ci: &'a [mcap::records::ChunkIndex],
    topics: &BTreeMap<u16, String>,
) -> &'a mcap::records::ChunkIndex {
    ci.iter()
        .find(|c| {
            c.message_index_offsets
                .keys()
                .any(|ch| topics[ch] == SAMPLE)
        })
        .unwrap()
}

/// Flips a byte in the middle of the compressed data of the chunk `ci`.
fn damage_chunk(bytes: &mut [u8], ci: &mcap::records::ChunkIndex) {
    let data_at = ci.chunk_start_offset + 9 + 40 + ci.compression.len() as u64;
    bytes[(data_at + ci.compressed_size / 2) as usize] ^= 0x55;
}

/// The summary's records: opcode and the byte offset of the body.
fn summary_records(bytes: &[u8]) -> Vec<(u8, usize)> {
    let footer = bytes.len() - 37;
    let start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
    let mut out = Vec::new();
    let mut pos = start;
    while pos < footer {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((bytes[pos], pos + 9));
        pos += 9 + len;
    }
    out
}

/// Recomputes the summary CRC after a patch.
fn fix_summary_crc(bytes: &mut [u8]) {
    let footer = bytes.len() - 37;
    let start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
    let crc = crc32fast::hash(&bytes[start..footer + 25]);
    bytes[footer + 25..footer + 29].copy_from_slice(&crc.to_le_bytes());
}

/// Recomputes the data section CRC (in the DataEnd record before the
/// summary) after a patch of the data section.
fn fix_data_crc(bytes: &mut [u8]) {
    let footer = bytes.len() - 37;
    let start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
    let data_end = start - 13;
    assert_eq!(bytes[data_end], mcap::records::op::DATA_END);
    let crc = crc32fast::hash(&bytes[..data_end]);
    bytes[data_end + 9..data_end + 13].copy_from_slice(&crc.to_le_bytes());
}

/// A synthetic file read whole (`want`, `all`) and skipping (`got`, `seen`).
struct Both {
    _dir: tempfile::TempDir,
    path: std::path::PathBuf,
    bytes: Vec<u8>,
    want: ReadReport,
    all: Vec<Seen>,
    got: ReadReport,
    seen: Vec<Seen>,
}

fn both(layout: Layout, seconds: u64) -> Both {
    let dir = tempfile::tempdir().unwrap();
    let bytes = synthetic(layout, seconds);
    let path = file_with(dir.path(), "f.mcap", &bytes);
    let (want, all) = full(&bytes, ReadOptions::default());
    let (got, seen) = skipping(&path, ReadOptions::default(), NOT_NEEDED_FOR_VALIDATION);
    Both {
        _dir: dir,
        path,
        bytes,
        want: want.unwrap(),
        all,
        got: got.unwrap(),
        seen,
    }
}

#[test]
fn a_grouped_file_skips_the_derived_chunks_and_counts_as_a_full_read() {
    let Both {
        path,
        bytes,
        want,
        all,
        got,
        seen,
        _dir: _keep,
        ..
    } = both(Layout::Grouped, 5);
    let (ci, topics) = chunks(&bytes);
    let derived = ci.iter().filter(|c| is_derived(c, &topics)).count() as u64;
    assert_eq!(derived, 5, "the layout has a derived chunk a second");
    assert_eq!(got.skipped_chunks, derived, "{:?}", got.index_unused);
    assert_eq!(got.index_unused, None);
    assert_eq!(got.per_topic, want.per_topic);
    assert_eq!(got.per_topic["/knee"], 50);
    assert_eq!(got.messages, want.messages);
    assert_eq!(got.channels, want.channels);
    assert_eq!(got.metadata_names, want.metadata_names);
    assert_eq!(got.bytes, want.bytes);
    assert!(got.damage.is_empty() && got.truncated.is_none());
    // The needed messages are handed on with the same numbers and offsets.
    assert_eq!(seen, needed(&all));
    assert_eq!(seen.iter().filter(|s| s.0 == SAMPLE).count(), 50);
    // Nothing named: nothing skipped, the report is the full read's.
    let (none, seen) = skipping(&path, ReadOptions::default(), &[]);
    assert_eq!(none.unwrap(), want);
    assert_eq!(seen, all);
}

#[test]
fn a_mixed_file_skips_nothing() {
    let b = both(Layout::Mixed, 4);
    let (got, seen, all) = (b.got, b.seen, b.all);
    assert_eq!(got.skipped_chunks, 0);
    assert_eq!(got, b.want);
    assert_eq!(seen, all, "every message is handed on");
}

#[test]
fn a_channel_declared_inside_a_derived_chunk_makes_that_chunk_read() {
    let Both {
        want,
        all,
        got,
        seen,
        _dir: _keep,
        ..
    } = both(Layout::GroupedLateDeclared, 4);
    // The first derived chunk declares the derived channels: it is read.
    assert_eq!(got.skipped_chunks, 3);
    assert_eq!(got.per_topic, want.per_topic);
    assert_eq!(got.channels, want.channels);
    assert_eq!(needed(&seen), needed(&all));
}

#[test]
fn a_damaged_derived_chunk_is_found_by_the_data_crc_a_damaged_sample_chunk_is_refused_as_before() {
    let dir = tempfile::tempdir().unwrap();
    let clean = synthetic(Layout::Grouped, 4);
    let (ci, topics) = chunks(&clean);
    let derived = ci.iter().find(|c| is_derived(c, &topics)).unwrap();
    let samples = sample_chunk(&ci, &topics);

    let mut bytes = clean.clone();
    damage_chunk(&mut bytes, derived);
    let path = file_with(dir.path(), "d.mcap", &bytes);
    let e = format!("{:#}", full(&bytes, ReadOptions::default()).0.unwrap_err());
    let named = format!("the chunk at byte {}", derived.chunk_start_offset);
    assert!(e.contains(&named), "a full read finds it: {e}");
    // Skipped, but the data section's CRC fails, the skipped chunks are
    // checked and the damaged one is named: refused as a full read refuses it.
    let got = skipping(&path, ReadOptions::default(), NOT_NEEDED_FOR_VALIDATION).0;
    let got = format!("{:#}", got.unwrap_err());
    assert_eq!(got, e, "refused as a full read refuses it, same offsets");
    assert!(got.contains("data section CRC"), "{got}");

    let mut bytes = clean.clone();
    damage_chunk(&mut bytes, samples);
    let path = file_with(dir.path(), "s.mcap", &bytes);
    let want = format!("{:#}", full(&bytes, ReadOptions::default()).0.unwrap_err());
    let got = skipping(&path, ReadOptions::default(), NOT_NEEDED_FOR_VALIDATION).0;
    let got = format!("{:#}", got.unwrap_err());
    assert_eq!(got, want, "refused as a full read refuses it, same offsets");
    assert!(got.contains(&format!("chunk at byte {}", samples.chunk_start_offset)));
    assert!(got.contains("data section CRC"), "{got}");
    // With --recover everything is read, as before.
    let rec = ReadOptions {
        recover: true,
        offers_recover: true,
    };
    let (want, _) = full(&bytes, rec);
    let (got, _) = skipping(&path, rec, NOT_NEEDED_FOR_VALIDATION);
    let got = got.unwrap();
    assert_eq!(got.skipped_chunks, 0);
    assert!(got.index_unused.is_some());
    assert_eq!(
        got,
        ReadReport {
            index_unused: got.index_unused.clone(),
            ..want.unwrap()
        }
    );
}

#[test]
fn a_damaged_metadata_record_is_still_found_by_the_data_crc() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = synthetic(Layout::Grouped, 3);
    // The `rig.run` metadata's value "v" becomes "w": only the data section
    // CRC can tell.
    let at = bytes.windows(7).position(|w| w == b"rig.run").unwrap();
    let v = at + bytes[at..].iter().position(|&b| b == b'v').unwrap();
    bytes[v] = b'w';
    let path = file_with(dir.path(), "md.mcap", &bytes);
    let want = format!("{:#}", full(&bytes, ReadOptions::default()).0.unwrap_err());
    let got = skipping(&path, ReadOptions::default(), NOT_NEEDED_FOR_VALIDATION).0;
    assert_eq!(format!("{:#}", got.unwrap_err()), want);
    assert!(want.contains("data section CRC"), "{want}");
}

#[test]
fn a_truncated_file_is_read_whole() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = synthetic(Layout::Grouped, 6);
    let cut = &bytes[..bytes.len() * 2 / 3];
    let path = file_with(dir.path(), "t.mcap", cut);
    let (want, _) = full(cut, ReadOptions::default());
    let (got, _) = skipping(&path, ReadOptions::default(), NOT_NEEDED_FOR_VALIDATION);
    assert_eq!(
        format!("{:#}", got.unwrap_err()),
        format!("{:#}", want.unwrap_err())
    );
    let rec = ReadOptions {
        recover: true,
        offers_recover: false,
    };
    let (want, all) = full(cut, rec);
    let (got, seen) = skipping(&path, rec, NOT_NEEDED_FOR_VALIDATION);
    let (want, got) = (want.unwrap(), got.unwrap());
    assert_eq!(got.skipped_chunks, 0);
    assert_eq!(got.per_topic, want.per_topic);
    assert!(got.truncated.is_some());
    assert_eq!(seen, all);
}

/// Reads `bytes` (a patched grouped file) skipping; the index must be
/// refused with a reason containing `why`, and the reading be a full one.
fn falls_back(bytes: &[u8], why: &str) {
    let dir = tempfile::tempdir().unwrap();
    let path = file_with(dir.path(), "lie.mcap", bytes);
    let (want, all) = full(bytes, ReadOptions::default());
    let (got, seen) = skipping(&path, ReadOptions::default(), NOT_NEEDED_FOR_VALIDATION);
    let got = got.unwrap();
    assert_eq!(got.skipped_chunks, 0);
    let reason = got.index_unused.clone().unwrap_or_default();
    assert!(reason.contains(why), "{reason}");
    assert_eq!(
        got,
        ReadReport {
            index_unused: Some(reason),
            ..want.unwrap()
        }
    );
    assert_eq!(seen, all);
}

#[test]
fn a_chunk_index_that_does_not_match_the_file_is_not_used() {
    let clean = synthetic(Layout::Grouped, 4);
    let cis: Vec<usize> = summary_records(&clean)
        .into_iter()
        .filter(|&(op, _)| op == mcap::records::op::CHUNK_INDEX)
        .map(|(_, at)| at)
        .collect();
    let (ci, topics) = chunks(&clean);
    // ChunkIndex body: start, end times, chunk offset (+16), chunk length
    // (+24), the map's byte length (+32), then (channel u16, offset u64)...
    let derived_ci = cis
        .iter()
        .zip(&ci)
        .find(|(_, c)| is_derived(c, &topics))
        .map(|(&at, _)| at)
        .unwrap();
    let sample_id = *topics.iter().find(|(_, t)| *t == SAMPLE).unwrap().0;

    // An offset that is not a chunk's.
    let mut b = clean.clone();
    let off = u64::from_le_bytes(b[derived_ci + 16..derived_ci + 24].try_into().unwrap());
    b[derived_ci + 16..derived_ci + 24].copy_from_slice(&(off + 1).to_le_bytes());
    fix_summary_crc(&mut b);
    falls_back(&b, "holds no chunk record");

    // The same without fixing the summary CRC: the CRC tells.
    let mut b = clean.clone();
    b[derived_ci + 16..derived_ci + 24].copy_from_slice(&(off + 1).to_le_bytes());
    falls_back(&b, "summary section fails its CRC");

    // A channel set that is not the message indexes'.
    let mut b = clean.clone();
    b[derived_ci + 36..derived_ci + 38].copy_from_slice(&sample_id.to_le_bytes());
    fix_summary_crc(&mut b);
    falls_back(&b, "other channels");

    // A sample chunk said (by its index and its message index) to hold
    // /knee instead: the statistics' counts per channel tell.
    let knee_id = *topics.iter().find(|(_, t)| *t == "/knee").unwrap().0;
    let (sample_ci_at, sample_ci) = cis
        .iter()
        .zip(&ci)
        .find(|(_, c)| c.message_index_offsets.keys().next() == Some(&sample_id))
        .unwrap();
    let mut b = clean.clone();
    b[sample_ci_at + 36..sample_ci_at + 38].copy_from_slice(&knee_id.to_le_bytes());
    let mi = sample_ci.message_index_offsets[&sample_id] as usize;
    b[mi + 9..mi + 11].copy_from_slice(&knee_id.to_le_bytes());
    fix_data_crc(&mut b);
    fix_summary_crc(&mut b);
    falls_back(&b, "statistics");
}

#[test]
fn the_summary_s_topics_never_decide_a_skip() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = synthetic(Layout::Grouped, 4);
    // The summary's Channel record of /acc8r/sample says /acc8r/sampl3.
    let footer = bytes.len() - 37;
    let start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
    let at = start
        + bytes[start..]
            .windows(13)
            .position(|w| w == SAMPLE.as_bytes())
            .unwrap();
    bytes[at + 12] = b'3';
    fix_summary_crc(&mut bytes);
    let path = file_with(dir.path(), "topic.mcap", &bytes);
    let (want, all) = full(&bytes, ReadOptions::default());
    let mut unneeded = NOT_NEEDED_FOR_VALIDATION.to_vec();
    unneeded.push("/acc8r/sampl3");
    let (got, seen) = skipping(&path, ReadOptions::default(), &unneeded);
    let got = got.unwrap();
    assert_eq!(got.per_topic, want.unwrap().per_topic);
    assert_eq!(got.skipped_chunks, 4, "the derived chunks only");
    assert_eq!(
        seen.iter().filter(|s| s.0 == SAMPLE).count(),
        all.iter().filter(|s| s.0 == SAMPLE).count()
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `rig validate --json` of `path`: the JSON with the input's name removed,
/// and the text report with the name replaced.
fn validate(path: &Path, out: &Path) -> (serde_json::Value, String) {
    let o = run(&["validate", s(path), "--json", s(out)]);
    assert!(o.status.success(), "validate failed: {}", stderr(&o));
    let name = s(path);
    let text = String::from_utf8_lossy(&o.stdout).replace(name, "IN");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(out).unwrap()).unwrap();
    let text_json = v.to_string().replace(name, "IN");
    v = serde_json::from_str(&text_json).unwrap();
    (v, text)
}

#[test]
fn validate_of_a_grouped_and_a_mixed_file_is_identical() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rec = record_from(
        d,
        "rec.mcap",
        "mock:forced",
        "8",
        &["--seed", "1", "--rate", "2000", "--mock-link", "none"],
    );
    let grouped = d.join("g.mcap");
    let mixed = d.join("m.mcap");
    regroup::regroup(&rec, &grouped, true).unwrap();
    regroup::regroup(&rec, &mixed, false).unwrap();
    let bytes = std::fs::read(&grouped).unwrap();
    let (ci, topics) = chunks(&bytes);
    assert!(ci.iter().filter(|c| is_derived(c, &topics)).count() >= 8);
    // The recorder's own file is grouped: a derived chunk a second of data
    // (8 s), every one read past, the counts those of a full read.
    let (own, _) = skipping(&rec, ReadOptions::default(), NOT_NEEDED_FOR_VALIDATION);
    let own = own.unwrap();
    assert!(own.skipped_chunks >= 8, "{own:?}");
    let whole = std::fs::read(&rec).unwrap();
    assert_eq!(
        own.per_topic,
        full(&whole, ReadOptions::default()).0.unwrap().per_topic
    );
    let (gj, gt) = validate(&grouped, &d.join("g.json"));
    let (mj, mt) = validate(&mixed, &d.join("m.json"));
    let (rj, rt) = validate(&rec, &d.join("r.json"));
    assert_eq!(gj, mj);
    assert_eq!(gt, mt);
    assert_eq!(gj, rj, "the same as the recorder's own file");
    assert_eq!(gt, rt);

    // A damaged derived chunk: validation does not use it, but the file is
    // damaged, so it is refused (naming the chunk) as before the skipping;
    // with --recover (everything read) the figures are the same.
    let mut damaged = bytes.clone();
    let derived = ci.iter().find(|c| is_derived(c, &topics)).unwrap();
    damage_chunk(&mut damaged, derived);
    let dpath = file_with(d, "gd.mcap", &damaged);
    let o = run(&["validate", s(&dpath)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let named = format!("chunk at byte {}", derived.chunk_start_offset);
    assert!(stderr(&o).contains(&named), "{}", stderr(&o));
    assert!(stderr(&o).contains("--recover"), "{}", stderr(&o));
    let o = run(&["report", s(&dpath), "--out", s(&d.join("rep-refused"))]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    // The report reads through the same path (its side pass needs no
    // derived topic): the grouped file's equals the mixed file's.
    let o = run(&["report", s(&mixed), "--out", s(&d.join("rep"))]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let o = run(&["report", s(&grouped), "--out", s(&d.join("rep-g"))]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let md = |dir: &str, name: &Path| {
        std::fs::read_to_string(d.join(dir).join("report.md"))
            .unwrap()
            .replace(name.file_name().unwrap().to_str().unwrap(), "IN")
    };
    let strip_sha = |t: String| -> String {
        t.lines()
            .filter(|l| !l.contains("SHA-256"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(
        strip_sha(md("rep", &mixed)),
        strip_sha(md("rep-g", &grouped))
    );
    // A damaged sample chunk is refused as before.
    let mut damaged = bytes;
    damage_chunk(&mut damaged, sample_chunk(&ci, &topics));
    let spath = file_with(d, "gs.mcap", &damaged);
    let o = run(&["validate", s(&spath)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("is damaged"), "{}", stderr(&o));
    assert!(stderr(&o).contains("--recover"), "{}", stderr(&o));
}
