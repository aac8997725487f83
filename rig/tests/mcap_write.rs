//! rig's own MCAP writer (`rig::recording::mcap_write`) held to independent
//! readers: the `mcap` crate's (`MessageStream`, `Summary::read`, its
//! message-index and seek functions, its CRC checks), its writer (the same
//! messages written by `mcap::Writer` read back equal), the Python `mcap`
//! package (log-time order over the overlapping chunks of the two groups,
//! from a file and from a pipe), a writer that fails mid-chunk, and random
//! message sizes, topics and times.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::io::{self, Write};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};

use proptest::prelude::*;
use rig::recording::mcap_write::{group_of, Group, McapWriter, Naming, Options};
use rig::recording::{
    read_recording_bytes, KneeMsg, Recorder, ReferenceMsg, RunMeta, SampleMsg, TruthMsg,
};

/// One message as read back: topic, sequence, log and publish time, data.
type Msg = (String, u32, u64, u64, Vec<u8>);

/// A writer into memory that the test can still look at.
#[derive(Debug, Clone, Default)]
struct Shared(Arc<Mutex<Vec<u8>>>);

impl Write for Shared {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Shared {
    fn bytes(&self) -> Vec<u8> {
        self.0.lock().unwrap().clone()
    }
}

/// Accepts `left` bytes, then fails every write with ENOSPC.
#[derive(Debug)]
struct FailAfter {
    out: Shared,
    left: usize,
}

impl Write for FailAfter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.left == 0 {
            return Err(io::Error::from_raw_os_error(28));
        }
        let n = buf.len().min(self.left);
        self.left -= n;
        self.out.write(&buf[..n])
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Every record of `bytes` read by the `mcap` crate's linear reader with
/// every CRC check on (chunks, data section, summary section).
fn check_crcs(bytes: &[u8]) {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true),
    );
    let mut fed = 0;
    while let Some(event) = reader.next_event() {
        match event.unwrap() {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(bytes.len() - fed);
                reader.insert(n).copy_from_slice(&bytes[fed..fed + n]);
                reader.notify_read(n);
                fed += n;
            }
            LinearReadEvent::Record { .. } => {}
        }
    }
    assert_eq!(fed, bytes.len(), "the reader read the whole file");
}

/// Reads a finished file with the `mcap` crate alone and checks its summary
/// against its contents: statistics, chunk indexes pointing at the chunks,
/// message indexes pointing at every message, metadata indexes, the CRCs,
/// and each chunk holding the topics of one group. The messages, in file
/// order.
fn read_independently(bytes: &[u8]) -> Vec<Msg> {
    check_crcs(bytes);
    let messages = messages_of(bytes);
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.message_count, messages.len() as u64);
    let mut per_channel: BTreeMap<u16, u64> = BTreeMap::new();
    for (id, ch) in &summary.channels {
        let n = messages.iter().filter(|m| m.0 == ch.topic).count() as u64;
        if n > 0 {
            per_channel.insert(*id, n);
        }
    }
    assert_eq!(stats.channel_message_counts, per_channel);
    assert_eq!(stats.channel_count as usize, summary.channels.len());
    assert_eq!(stats.schema_count as usize, summary.schemas.len());
    assert_eq!(stats.chunk_count as usize, summary.chunk_indexes.len());
    if let (Some(first), Some(last)) = (
        messages.iter().map(|m| m.2).min(),
        messages.iter().map(|m| m.2).max(),
    ) {
        assert_eq!(
            (stats.message_start_time, stats.message_end_time),
            (first, last)
        );
    }
    let mut indexed = 0;
    for ci in &summary.chunk_indexes {
        let at = ci.chunk_start_offset as usize;
        assert_eq!(bytes[at], 0x06, "a chunk at {at}");
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap());
        assert_eq!(len + 9, ci.chunk_length);
        assert_eq!(ci.compression, "zstd");
        let by_channel = summary.read_message_indexes(bytes, ci).unwrap();
        let ids: BTreeSet<u16> = by_channel.keys().map(|c| c.id).collect();
        assert_eq!(ids, ci.message_index_offsets.keys().copied().collect());
        let groups: BTreeSet<u8> = by_channel
            .keys()
            .map(|c| group_of(&c.topic) as u8)
            .collect();
        assert_eq!(groups.len(), 1, "one group per chunk: {groups:?}");
        for (channel, entries) in by_channel {
            for e in entries {
                let m = summary.seek_message(bytes, ci, &e).unwrap();
                assert_eq!(m.channel.id, channel.id);
                assert_eq!(m.log_time, e.log_time);
                assert!(ci.message_start_time <= e.log_time && e.log_time <= ci.message_end_time);
                indexed += 1;
            }
        }
    }
    assert_eq!(indexed, messages.len(), "every message is indexed once");
    for mi in &summary.metadata_indexes {
        assert_eq!(mcap::read::metadata(bytes, mi).unwrap().name, mi.name);
    }
    assert_eq!(
        stats.metadata_count as usize,
        summary.metadata_indexes.len()
    );
    messages
}

/// Messages by topic, each topic's in the order written.
fn by_topic(messages: &[Msg]) -> BTreeMap<String, Vec<Msg>> {
    let mut out: BTreeMap<String, Vec<Msg>> = BTreeMap::new();
    for m in messages {
        out.entry(m.0.clone()).or_default().push(m.clone());
    }
    out
}

const TOPICS: [&str; 6] = [
    "/acc8r/sample",
    "/knee",
    "/reference",
    "/truth",
    "/acc8r/status",
    "/run/events",
];

/// Writes `messages` (topic index, log time, data) with rig's writer in
/// chunks of `chunk_bytes`, ending the chunks every `boundary_ns` of data
/// time, with metadata records between; the messages as written.
fn write_ours(
    messages: &[(usize, u64, Vec<u8>)],
    chunk_bytes: usize,
    boundary_ns: u64,
) -> (Vec<u8>, Vec<Msg>) {
    let out = Shared::default();
    let mut options = Options::new("", "rig test");
    options.chunk_bytes = chunk_bytes;
    let mut w = McapWriter::new(out.clone(), options, Naming::default()).unwrap();
    for (i, topic) in TOPICS.iter().enumerate() {
        let id = i as u16 + 1;
        w.add_schema(id, topic, "jsonschema", b"{}").unwrap();
        w.add_channel(id, id, topic, "json", &BTreeMap::new())
            .unwrap();
    }
    w.metadata("rig.run", &BTreeMap::from([("k".into(), "v".into())]))
        .unwrap();
    let mut sequence = [0u32; TOPICS.len()];
    let mut last = 0;
    let mut written = Vec::new();
    for (n, (topic, t, data)) in messages.iter().enumerate() {
        if *t >= last + boundary_ns {
            w.end_chunks().unwrap();
            last = *t;
        }
        sequence[*topic] += 1;
        let id = *topic as u16 + 1;
        w.message(id, sequence[*topic], *t, t + 7, data).unwrap();
        written.push((
            TOPICS[*topic].to_string(),
            sequence[*topic],
            *t,
            t + 7,
            data.clone(),
        ));
        if n % 997 == 500 {
            w.metadata(&format!("m{n}"), &BTreeMap::new()).unwrap();
        }
    }
    w.finish().unwrap();
    (out.bytes(), written)
}

/// The same with the `mcap` crate's writer, as rig wrote before.
fn write_theirs(messages: &[(usize, u64, Vec<u8>)]) -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .compression_level(1)
        .chunk_size(Some(1 << 20))
        .profile("")
        .library("rig test")
        .create(io::Cursor::new(Vec::new()))
        .unwrap();
    let mut ids = Vec::new();
    for topic in TOPICS {
        let s = w.add_schema(topic, "jsonschema", b"{}").unwrap();
        ids.push(w.add_channel(s, topic, "json", &BTreeMap::new()).unwrap());
    }
    let mut sequence = [0u32; TOPICS.len()];
    for (topic, t, data) in messages {
        sequence[*topic] += 1;
        let header = mcap::records::MessageHeader {
            channel_id: ids[*topic],
            sequence: sequence[*topic],
            log_time: *t,
            publish_time: t + 7,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

/// A run's worth of messages: every 2 ms a sample and its three derived
/// messages, a status every second, a run event now and then.
fn a_run(seconds: u64) -> Vec<(usize, u64, Vec<u8>)> {
    let mut out = Vec::new();
    for i in 0..seconds * 500 {
        let t = 1_700_000_000_000_000_000 + i * 2_000_000;
        for topic in 0..4 {
            out.push((
                topic,
                t,
                format!("{{\"i\":{i},\"topic\":{topic}}}").into_bytes(),
            ));
        }
        if i % 500 == 0 {
            out.push((4, t + 1000, b"{\"status\":1}".to_vec()));
        }
        if i % 1234 == 0 {
            out.push((5, t, vec![b'x'; 3000]));
        }
    }
    out
}

#[test]
fn the_mcap_crate_reads_our_files_and_finds_the_messages_its_own_writer_writes() {
    let messages = a_run(12);
    // Small chunks too, so that chunks end by size in both groups.
    for chunk_bytes in [1 << 20, 10_000] {
        let (ours, written) = write_ours(&messages, chunk_bytes, 1_000_000_000);
        let read = read_independently(&ours);
        assert_eq!(
            by_topic(&read),
            by_topic(&written),
            "chunk_bytes {chunk_bytes}"
        );
        let theirs = messages_of(&write_theirs(&messages));
        assert_eq!(by_topic(&read), by_topic(&theirs));
        // Both groups' chunks start at the same data-time boundaries.
        let summary = mcap::Summary::read(&ours).unwrap().unwrap();
        let starts = |derived: bool| -> Vec<u64> {
            let mut v: Vec<u64> = summary
                .chunk_indexes
                .iter()
                .filter(|ci| {
                    let ch = ci.message_index_offsets.keys().next().unwrap();
                    (group_of(&summary.channels[ch].topic) == Group::Derived) == derived
                })
                .map(|ci| ci.message_start_time / 1_000_000_000)
                .collect();
            v.dedup();
            v
        };
        if chunk_bytes == 1 << 20 {
            assert_eq!(starts(true), starts(false));
            // Two chunks a second, and two more at each metadata record.
            let n = summary.chunk_indexes.len();
            let most = 2 * (12 + summary.metadata_indexes.len());
            assert!((2 * 12..=most).contains(&n), "{n} chunks");
        }
    }
}

/// The messages of a file, in file order, by the `mcap` crate's `MessageStream`.
fn messages_of(bytes: &[u8]) -> Vec<Msg> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (
                m.channel.topic.clone(),
                m.sequence,
                m.log_time,
                m.publish_time,
                m.data.into_owned(),
            )
        })
        .collect()
}

fn sample(i: u64) -> SampleMsg {
    SampleMsg::new(
        &acc8r_proto::RawSample {
            seq: i,
            board_time_us: i * 2000,
            counts: [i as i16, -3, 4096, 0, 7, 8, -4096, 1],
            resolver: (i * 37) as u16,
            flags: 0,
        },
        Some(1_700_000_000_000_000_000 + i * 2_000_000),
    )
}

/// A recording as `rig record` writes one: `rig.run`, then per sample its
/// raw sample, knee, reference and truth.
fn recorder_run(rec: &mut Recorder<Shared>, samples: u64) -> Vec<Msg> {
    rec.run_meta(&RunMeta {
        source: Some("test".into()),
        ..RunMeta::default()
    })
    .unwrap();
    let mut want = Vec::new();
    for i in 0..samples {
        let t = 1_000_000_000 + i * 2_000_000;
        let s = sample(i);
        let k = KneeMsg {
            psi: Some(i as f64 * 1e-3),
            valid: true,
            theta1: Some(-0.5),
            reason: None,
        };
        let r = ReferenceMsg {
            psi: Some(0.25),
            valid: i % 7 != 0,
        };
        let tr = TruthMsg {
            theta1: 0.1,
            theta2: f64::NAN,
            psi: 1.0 / 3.0,
            omega1: -2.0,
            omega2: 1e300,
        };
        rec.write_sample(t, &s).unwrap();
        rec.write_knee(t, &k).unwrap();
        rec.write_reference(t, &r).unwrap();
        rec.write_truth(t, &tr).unwrap();
        let seq = i as u32 + 1;
        for (topic, data) in [
            ("/acc8r/sample", serde_json::to_vec(&s).unwrap()),
            ("/knee", serde_json::to_vec(&k).unwrap()),
            ("/reference", serde_json::to_vec(&r).unwrap()),
            ("/truth", serde_json::to_vec(&tr).unwrap()),
        ] {
            want.push((topic.to_string(), seq, t, t, data));
        }
    }
    want
}

#[test]
fn a_recording_reads_back_equal_with_the_mcap_crate_and_with_rig() {
    let out = Shared::default();
    let mut rec = Recorder::new(out.clone(), "mem.mcap").unwrap();
    let want = recorder_run(&mut rec, 2600);
    rec.finish_into_inner().unwrap();
    let bytes = out.bytes();
    let got = read_independently(&bytes);
    assert_eq!(by_topic(&got), by_topic(&want));
    let rec = read_recording_bytes(&bytes, "mem.mcap", false).unwrap();
    assert_eq!(rec.samples.len(), 2600);
    assert_eq!(rec.samples[2599].1, sample(2599));
    assert!(rec.truth.iter().all(|(_, t)| t.theta2.is_nan()));
    assert!(rec.truncated.is_none());
}

#[test]
fn an_io_error_mid_chunk_is_named_on_a_later_call_and_the_prefix_stays_readable() {
    const FULL: &str = "cannot write recording r.mcap: no space left on device (ENOSPC)";
    /// `rig.run` and `n` samples; the first error, if any.
    fn samples(rec: &mut Recorder<impl Write + Send + 'static>, n: u64) -> Option<String> {
        if let Err(e) = rec.run_meta(&RunMeta::default()) {
            return Some(e.to_string());
        }
        for i in 0..n {
            let t = 1_000_000_000 + i * 2_000_000;
            if let Err(e) = rec.write_sample(t, &sample(i)) {
                return Some(e.to_string());
            }
        }
        None
    }
    let whole = {
        let out = Shared::default();
        let mut rec = Recorder::new(out.clone(), "r.mcap").unwrap();
        assert!(samples(&mut rec, 3000).is_none());
        rec.finish_into_inner().unwrap();
        out.bytes()
    };
    // Fail in the header, in `rig.run`, in chunks, in the summary.
    for left in [0, 30, 900, 5_000, 40_000, 100_000, whole.len() - 40] {
        let out = Shared::default();
        let w = FailAfter {
            out: out.clone(),
            left,
        };
        let mut rec = match Recorder::new(w, "r.mcap") {
            Ok(rec) => rec,
            // The header failed before the channels were all added.
            Err(e) => {
                assert_eq!(e.to_string(), FULL, "after {left} bytes");
                continue;
            }
        };
        match samples(&mut rec, 3000) {
            Some(first) => {
                assert_eq!(first, FULL, "after {left} bytes");
                // Every later call the same.
                let again = rec.write_sample(9_000_000_000, &sample(1)).unwrap_err();
                assert_eq!(again.to_string(), first);
                assert_eq!(rec.flush().unwrap_err().to_string(), first);
                assert_eq!(rec.failed(), Some(first.as_str()));
                assert_eq!(rec.finish_into_inner().unwrap_err().to_string(), first);
            }
            // Failing in the last chunks or the summary: `finish` says so.
            None => {
                let e = rec.finish_into_inner().unwrap_err();
                assert_eq!(e.to_string(), FULL, "after {left} bytes");
            }
        }
        // What was written is a prefix, and what is complete in it reads.
        let bytes = out.bytes();
        assert_eq!(bytes[..], whole[..bytes.len()], "after {left} bytes");
        if bytes.len() < 1000 {
            continue; // not even `rig.run`
        }
        let back = read_recording_bytes(&bytes, "r.mcap", true).unwrap();
        assert!(back.truncated.is_some());
        assert!(
            !back.samples.is_empty() || left < 40_000,
            "after {left} bytes"
        );
        for (i, (_, s)) in back.samples.iter().enumerate() {
            assert_eq!(*s, sample(i as u64), "after {left} bytes");
        }
    }
}

#[test]
fn a_writer_killed_mid_recording_leaves_a_file_rig_recover_makes_whole() {
    // A process killed while writing leaves the bytes written so far: cut
    // the file inside every chunk of the two groups.
    let out = Shared::default();
    let mut rec = Recorder::new(out.clone(), "r.mcap").unwrap();
    recorder_run(&mut rec, 2500);
    rec.finish_into_inner().unwrap();
    let bytes = out.bytes();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut last = 0;
    for ci in &summary.chunk_indexes {
        let cut = (ci.chunk_start_offset + ci.chunk_length / 2) as usize;
        let input = dir.path().join("killed.mcap");
        std::fs::write(&input, &bytes[..cut]).unwrap();
        let fixed = dir.path().join("fixed.mcap");
        let scan = rig::recover::recover(&input, &fixed).unwrap();
        let back = rig::recording::read_recording(&fixed, false).unwrap();
        assert_eq!(back.samples.len() as u64, scan.samples());
        assert!(scan.samples() >= last);
        last = scan.samples();
        for (i, (_, s)) in back.samples.iter().enumerate() {
            assert_eq!(*s, sample(i as u64));
        }
        // The recovered file is itself conformant.
        read_independently(&std::fs::read(&fixed).unwrap());
    }
    // The last chunk's cut keeps all but the last second.
    assert!(last >= 2000, "{last}");
}

#[test]
fn the_python_mcap_reader_reads_the_two_groups_in_log_time_order_from_a_file_and_a_pipe() {
    if !common::python_has("mcap") {
        return;
    }
    let out = Shared::default();
    let mut rec = Recorder::new(out.clone(), "r.mcap").unwrap();
    let want = recorder_run(&mut rec, 2200);
    rec.finish_into_inner().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    std::fs::write(&path, out.bytes()).unwrap();
    // Per topic: count, and the log times and data in the order read;
    // overall, whether log times never go back.
    let script = r#"
import sys, json, hashlib
from mcap.reader import make_reader
src = sys.stdin.buffer if sys.argv[1] == "-" else open(sys.argv[1], "rb")
r = make_reader(src)
topics, last, ordered = {}, 0, True
for schema, channel, message in r.iter_messages():
    ordered = ordered and message.log_time >= last
    last = message.log_time
    t = topics.setdefault(channel.topic, {"n": 0, "h": hashlib.sha256()})
    t["n"] += 1
    t["h"].update(message.log_time.to_bytes(8, "little") + message.data)
print(json.dumps({"ordered": ordered,
                  "topics": {k: [v["n"], v["h"].hexdigest()] for k, v in topics.items()}}))
"#;
    let mut expected = serde_json::Map::new();
    for (topic, msgs) in by_topic(&want) {
        let mut h = Vec::new();
        for m in &msgs {
            h.extend_from_slice(&m.2.to_le_bytes());
            h.extend_from_slice(&m.4);
        }
        expected.insert(topic, serde_json::json!([msgs.len(), sha256_hex(&h)]));
    }
    for how in ["file", "pipe"] {
        let mut cmd = Command::new("python3");
        cmd.arg("-c").arg(script).stdout(Stdio::piped());
        let o = if how == "file" {
            cmd.arg(&path).output().unwrap()
        } else {
            cmd.arg("-")
                .stdin(std::fs::File::open(&path).unwrap())
                .output()
                .unwrap()
        };
        assert!(
            o.status.success(),
            "{how}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(
            v["topics"],
            serde_json::Value::Object(expected.clone()),
            "{how}"
        );
        if how == "file" {
            // Indexed reading merges the overlapping chunks by log time.
            assert_eq!(v["ordered"], serde_json::json!(true), "{how}");
        }
    }
}

/// The SHA-256 of `bytes` by `sha256sum` (coreutils), to compare with
/// Python's `hashlib`.
fn sha256_hex(bytes: &[u8]) -> String {
    let mut child = Command::new("sha256sum")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let data = bytes.to_vec();
    let feeder = std::thread::spawn(move || stdin.write_all(&data).unwrap());
    let o = child.wait_with_output().unwrap();
    feeder.join().unwrap();
    String::from_utf8(o.stdout).unwrap()[..64].to_string()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn random_messages_round_trip(
        raw in prop::collection::vec((0usize..TOPICS.len(), 0u64..5_000_000_000, 0usize..3000), 0..400),
        chunk_bytes in 200usize..50_000,
        boundary_ns in 1u64..3_000_000_000,
    ) {
        let messages: Vec<(usize, u64, Vec<u8>)> = raw
            .iter()
            .enumerate()
            .map(|(i, &(topic, t, len))| (topic, t, (0..len).map(|k| (k * 31 + i) as u8).collect()))
            .collect();
        let (bytes, written) = write_ours(&messages, chunk_bytes, boundary_ns);
        let read = read_independently(&bytes);
        prop_assert_eq!(by_topic(&read), by_topic(&written));
        let theirs = messages_of(&write_theirs(&messages));
        prop_assert_eq!(by_topic(&read), by_topic(&theirs));
    }
}
