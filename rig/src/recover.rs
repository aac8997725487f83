//! `rig recover IN.mcap --out OUT.mcap`: a clean, indexed MCAP file of
//! everything complete in a recording that was cut short (its writer
//! killed, its disk full, a copy truncated), as the MCAP CLI's `recover`
//! does: schemas, channels, messages, metadata (`rig.run` too, so `rig
//! validate OUT` reads it) and attachments, with a summary section (chunk
//! and message indexes, statistics), which readers that seek need.
//!
//! The input is read once, front to back, one record (one chunk) in memory
//! at a time. Reading stops at the first record that is incomplete or
//! cannot be parsed: the bytes from there on are cut. A complete chunk that
//! fails its CRC or does not decompress is left out, named with its offset,
//! and reading goes on after it. The output gets a `rig.recover` metadata
//! record saying what was kept and cut, and, when the recording has no
//! `rig.summary` (a killed recorder writes it last), one with `ended_by =
//! "truncated"` and the counts of what was kept.
//!
//! [`scan`] does the same reading without writing: what a recovery would
//! keep (`rig record` says it when its own file could not be finished).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::Path;

use anyhow::{anyhow, bail, Result};
use mcap::records::{self, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::cli::RecoverArgs;
use crate::diag;
use crate::output::{io_cause, refuse_same_files, OutFile};
use crate::pipeline::SequenceCheck;
use crate::recording::mcap_write::{McapWriter, Naming, Options};
use crate::recording::{
    self, KneeMsg, SampleMsg, META_SUMMARY, TOPIC_KNEE, TOPIC_SAMPLE, TOPIC_STATUS,
};
use crate::verdict::Outcome;

/// Name of the metadata record `rig recover` adds: what was kept and cut.
pub const META_RECOVER: &str = "rig.recover";

/// The longest record read from a pipe (whose length is unknown); a
/// regular file's records are bounded by what is left of the file. rig's
/// chunks are about 1 MiB.
const MAX_RECORD_BYTES: u64 = 1 << 28;

/// What a recovery kept and cut.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scan {
    /// The input's size, bytes (`None` for a pipe).
    pub file_bytes: Option<u64>,
    /// Bytes of the input up to the end of its last complete record.
    pub kept_bytes: u64,
    /// Bytes read from the input.
    pub read_bytes: u64,
    /// Whether the data section ended properly (nothing was cut).
    pub complete: bool,
    /// Why reading stopped before the end of the data section.
    pub cut: Option<String>,
    /// Complete chunks left out, with their offset and why.
    pub bad_chunks: Vec<String>,
    /// Messages kept, by topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages left out because their channel was never declared.
    pub undeclared: u64,
    /// Metadata records kept, by name, in file order.
    pub metadata: Vec<String>,
    /// Attachments kept.
    pub attachments: u64,
    /// Whether a `rig.summary` was added (the recording had none).
    pub summary_added: bool,
}

impl Scan {
    /// Raw samples kept.
    pub fn samples(&self) -> u64 {
        self.messages.get(TOPIC_SAMPLE).copied().unwrap_or(0)
    }

    /// Bytes after the last complete record.
    pub fn cut_bytes(&self) -> u64 {
        self.read_bytes.saturating_sub(self.kept_bytes)
    }

    /// What was cut and kept, in one line.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        match (&self.cut, self.complete) {
            (None, true) => parts.push(format!("nothing cut ({} bytes)", self.kept_bytes)),
            (cut, _) => parts.push(format!(
                "cut {} bytes after the last complete record, which ends at byte {}{}",
                self.cut_bytes(),
                self.kept_bytes,
                cut.as_ref().map(|c| format!(" ({c})")).unwrap_or_default()
            )),
        }
        if !self.bad_chunks.is_empty() {
            parts.push(format!("left out: {}", self.bad_chunks.join("; ")));
        }
        let topics: Vec<String> = self
            .messages
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect();
        parts.push(format!(
            "messages kept: {}",
            if topics.is_empty() {
                "none".to_string()
            } else {
                topics.join(", ")
            }
        ));
        if self.undeclared > 0 {
            parts.push(format!(
                "{} messages on undeclared channels left out",
                self.undeclared
            ));
        }
        parts.push(format!(
            "metadata kept: {}",
            if self.metadata.is_empty() {
                "none".to_string()
            } else {
                self.metadata.join(", ")
            }
        ));
        if self.attachments > 0 {
            parts.push(format!("{} attachments kept", self.attachments));
        }
        parts.join("; ")
    }
}

/// `rig recover`.
pub fn run(args: &RecoverArgs) -> Result<Outcome> {
    refuse_same_files(
        &[("the input".into(), args.input.as_path())],
        &[("--out".into(), args.out.as_path())],
    )?;
    let scan = recover(&args.input, &args.out)?;
    diag!(
        "rig recover: {}: {}; written to {} (indexed, with a summary){}",
        args.input.display(),
        scan.describe(),
        args.out.display(),
        if scan.metadata.iter().any(|m| m == recording::META_RUN) {
            String::new()
        } else {
            format!(
                "; warning: no `{}` record was complete, so rig validate will not take it",
                recording::META_RUN
            )
        }
    );
    Ok(Outcome::Ok)
}

/// Reads `input` and writes everything complete in it to `output` (through
/// a temporary file, renamed when complete).
pub fn recover(input: &Path, output: &Path) -> Result<Scan> {
    let mut copy = Copy {
        out: output,
        writer: None,
        counts: Counts::default(),
    };
    let mut scan = walk(input, Some(&mut copy))?;
    let Some(mut writer) = copy.writer.take() else {
        bail!("{}: no MCAP header: nothing to recover", input.display());
    };
    if !scan.complete && !scan.metadata.iter().any(|m| m == META_SUMMARY) {
        let c = &copy.counts;
        let summary = BTreeMap::from([
            ("samples".to_string(), scan.samples().to_string()),
            ("valid".to_string(), c.valid.to_string()),
            ("lost".to_string(), c.sequence.lost.to_string()),
            (
                "status_messages".to_string(),
                scan.messages
                    .get(TOPIC_STATUS)
                    .copied()
                    .unwrap_or(0)
                    .to_string(),
            ),
            ("ended_by".to_string(), "truncated".to_string()),
        ]);
        writer.metadata(META_SUMMARY, &summary)?;
        scan.summary_added = true;
    }
    let recover = BTreeMap::from([
        ("input".to_string(), input.display().to_string()),
        (
            "input_bytes".to_string(),
            scan.file_bytes.unwrap_or(scan.read_bytes).to_string(),
        ),
        ("kept_bytes".to_string(), scan.kept_bytes.to_string()),
        ("cut_bytes".to_string(), scan.cut_bytes().to_string()),
        ("cut".to_string(), scan.cut.clone().unwrap_or_default()),
        (
            "bad_chunks".to_string(),
            serde_json::to_string(&scan.bad_chunks)?,
        ),
        (
            "messages".to_string(),
            serde_json::to_string(&scan.messages)?,
        ),
        ("software".to_string(), recording::library()),
    ]);
    writer.metadata(META_RECOVER, &recover)?;
    writer.finish()?.commit()?;
    Ok(scan)
}

/// What a recovery of `input` would keep, without writing anything.
pub fn scan(input: &Path) -> Result<Scan> {
    walk(input, None)
}

/// The counts a `rig.summary` holds, gathered while copying.
#[derive(Debug, Default)]
struct Counts {
    valid: u64,
    sequence: SequenceCheck,
    last_seq: Option<u64>,
}

/// The output of a recovery, opened at the input's header.
struct Copy<'a> {
    out: &'a Path,
    writer: Option<McapWriter<OutFile>>,
    counts: Counts,
}

impl Copy<'_> {
    fn start(&mut self, header: &records::Header) -> Result<()> {
        let out = OutFile::temp(self.out)?;
        let naming = Naming {
            what: out.describe(),
            after: out.kept(),
        };
        let options = Options::new(&header.profile, &header.library);
        self.writer = Some(McapWriter::new(out, options, naming)?);
        Ok(())
    }

    fn count(&mut self, topic: &str, data: &[u8]) {
        let c = &mut self.counts;
        match topic {
            TOPIC_SAMPLE => {
                if let Ok(m) = serde_json::from_slice::<SampleMsg>(data) {
                    if let Some(prev) = c.last_seq {
                        c.sequence.next(prev, m.seq);
                    }
                    c.last_seq = Some(m.seq);
                }
            }
            TOPIC_KNEE if serde_json::from_slice::<KneeMsg>(data).is_ok_and(|k| k.valid) => {
                c.valid += 1;
            }
            _ => {}
        }
    }
}

/// What a record of the data section is, once read.
enum Step {
    /// Go on reading.
    Go,
    /// The data section is over (`DataEnd`, or a footer).
    End,
}

/// The reading state: channels declared so far, and the scan.
struct Walk<'a, 'b> {
    copy: Option<&'a mut Copy<'b>>,
    topics: HashMap<u16, String>,
    scan: Scan,
    header_seen: bool,
}

fn walk(input: &Path, copy: Option<&mut Copy<'_>>) -> Result<Scan> {
    let name = input.display().to_string();
    let mut file =
        File::open(input).map_err(|e| anyhow!("cannot open {name}: {}", io_cause(&e)))?;
    let file_bytes = file
        .metadata()
        .ok()
        .filter(|m| m.is_file())
        .map(|m| m.len());
    let mut w = Walk {
        copy,
        topics: HashMap::new(),
        scan: Scan {
            file_bytes,
            kept_bytes: mcap::MAGIC.len() as u64,
            ..Scan::default()
        },
        header_seen: false,
    };
    // The limit keeps a length field that was never filled in (a chunk
    // being written when the writer was killed says u64::MAX) from being
    // believed: no record is longer than the file.
    let limit = file_bytes.unwrap_or(MAX_RECORD_BYTES).min(MAX_RECORD_BYTES);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_record_length_limit(limit as usize),
    );
    let mut at_eof = false;
    while let Some(event) = reader.next_event() {
        match event {
            Err(e) => {
                if !w.header_seen {
                    bail!(
                        "{name} is not an MCAP file ({e}; {} bytes)",
                        w.scan.read_bytes
                    );
                }
                let at = w.scan.kept_bytes;
                w.scan.cut = Some(if let mcap::McapError::RecordTooLarge { len, .. } = e {
                    match file_bytes {
                        Some(size) => format!(
                            "the record at byte {at} is incomplete: it claims {len} bytes, \
                             the file has {} after it",
                            size.saturating_sub(at)
                        ),
                        None => format!("the record at byte {at} claims {len} bytes"),
                    }
                } else if at_eof && w.scan.read_bytes == w.scan.kept_bytes {
                    "the file ends there, without the end of its data section".to_string()
                } else if at_eof {
                    format!(
                        "the file ends inside the record at byte {}",
                        w.scan.kept_bytes
                    )
                } else {
                    format!(
                        "the record at byte {} cannot be read: {e}",
                        w.scan.kept_bytes
                    )
                });
                break;
            }
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let need = need as u64;
                let left = file_bytes.map(|len| len.saturating_sub(w.scan.read_bytes));
                let too_long = match left {
                    Some(left) => left > 0 && need > left,
                    None => need > MAX_RECORD_BYTES,
                };
                if too_long && !w.header_seen {
                    bail!("{name} is not an MCAP file (no complete header)");
                }
                if too_long {
                    w.scan.cut = Some(match left {
                        Some(left) => format!(
                            "the record at byte {} is incomplete: it needs {need} more bytes, \
                             the file has {left}",
                            w.scan.kept_bytes
                        ),
                        None => format!(
                            "the record at byte {} claims more than {MAX_RECORD_BYTES} bytes",
                            w.scan.kept_bytes
                        ),
                    });
                    break;
                }
                let want = need.min(left.unwrap_or(need)).min(MAX_RECORD_BYTES) as usize;
                let buf = reader.insert(want.max(1));
                let n = file
                    .read(buf)
                    .map_err(|e| anyhow!("cannot read {name}: {}", io_cause(&e)))?;
                at_eof = n == 0;
                w.scan.read_bytes += n as u64;
                reader.notify_read(n);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                let at = w.scan.kept_bytes;
                let end = at + 9 + data.len() as u64;
                match w.record(opcode, data, at) {
                    Ok(Step::Go) => w.scan.kept_bytes = end,
                    Ok(Step::End) => {
                        w.scan.kept_bytes = end;
                        w.scan.complete = true;
                        break;
                    }
                    Err(Stop::Cut(why)) => {
                        w.scan.cut = Some(why);
                        break;
                    }
                    Err(Stop::Fatal(e)) => return Err(e),
                }
            }
        }
    }
    if !w.header_seen {
        bail!(
            "{name} is not an MCAP file (no complete header; {} bytes)",
            w.scan.read_bytes
        );
    }
    if !w.scan.complete && w.scan.cut.is_none() {
        w.scan.cut = Some("the file ends without the end of its data section".into());
    }
    if w.scan.complete {
        // Past the data section (summary, footer) nothing is cut.
        w.scan.read_bytes = w.scan.kept_bytes;
    } else if let Some(len) = file_bytes {
        // Everything after the last complete record is cut, read or not.
        w.scan.read_bytes = len;
    }
    Ok(w.scan)
}

/// Why reading stops: the input is damaged from here on, or the output
/// cannot be written.
enum Stop {
    Cut(String),
    Fatal(anyhow::Error),
}

impl Walk<'_, '_> {
    /// One top-level record at byte `at`.
    fn record(&mut self, opcode: u8, data: &[u8], at: u64) -> Result<Step, Stop> {
        let record = mcap::parse_record(opcode, data).map_err(|e| {
            Stop::Cut(format!(
                "the record at byte {at} (opcode {opcode:#04x}) cannot be parsed: {e}"
            ))
        })?;
        if !self.header_seen && !matches!(record, Record::Header(_)) {
            return Err(Stop::Fatal(anyhow!(
                "the first record is not an MCAP header (opcode {opcode:#04x})"
            )));
        }
        match record {
            Record::Chunk { .. } => {
                match chunk_records(opcode, data) {
                    Ok(inner) => {
                        for (op, body) in inner {
                            match mcap::parse_record(op, &body) {
                                Ok(r) => self.keep(r).map_err(Stop::Fatal)?,
                                Err(e) => self
                                    .scan
                                    .bad_chunks
                                    .push(format!("a record in the chunk at byte {at}: {e}")),
                            }
                        }
                    }
                    Err(e) => self
                        .scan
                        .bad_chunks
                        .push(format!("the chunk at byte {at}: {e}")),
                }
                Ok(Step::Go)
            }
            Record::DataEnd(_) | Record::Footer(_) => Ok(Step::End),
            other => {
                self.keep(other).map_err(Stop::Fatal)?;
                Ok(Step::Go)
            }
        }
    }

    /// Copies one record of the data section (or of a chunk).
    fn keep(&mut self, record: Record<'_>) -> Result<()> {
        let copy = self.copy.as_deref_mut();
        match record {
            Record::Header(h) => {
                self.header_seen = true;
                if let Some(c) = copy {
                    c.start(&h)?;
                }
            }
            Record::Schema { header, data } => {
                if let Some(w) = copy.and_then(|c| c.writer.as_mut()) {
                    if header.id != 0 {
                        // A conflicting repeat is left out; the first one stands.
                        if let Err(e) =
                            w.add_schema(header.id, &header.name, &header.encoding, &data)
                        {
                            if w.failed().is_some() {
                                return Err(e);
                            }
                        }
                    }
                }
            }
            Record::Channel(ch) => {
                let known = match copy.and_then(|c| c.writer.as_mut()) {
                    Some(w) => match w.add_channel(
                        ch.id,
                        ch.schema_id,
                        &ch.topic,
                        &ch.message_encoding,
                        &ch.metadata,
                    ) {
                        Ok(()) => true,
                        Err(e) if w.failed().is_some() => return Err(e),
                        // A conflicting repeat, or a channel on a schema never declared.
                        Err(_) => false,
                    },
                    None => true,
                };
                if known {
                    self.topics.entry(ch.id).or_insert(ch.topic);
                }
            }
            Record::Message { header, data } => {
                let Some(topic) = self.topics.get(&header.channel_id) else {
                    self.scan.undeclared += 1;
                    return Ok(());
                };
                if let Some(c) = copy {
                    c.count(topic, &data);
                    if let Some(w) = c.writer.as_mut() {
                        w.message(
                            header.channel_id,
                            header.sequence,
                            header.log_time,
                            header.publish_time,
                            &data,
                        )?;
                    }
                }
                *self.scan.messages.entry(topic.clone()).or_insert(0) += 1;
            }
            Record::Metadata(m) => {
                if let Some(w) = copy.and_then(|c| c.writer.as_mut()) {
                    w.metadata(&m.name, &m.metadata)?;
                }
                self.scan.metadata.push(m.name);
            }
            Record::Attachment { header, data, .. } => {
                if let Some(w) = copy.and_then(|c| c.writer.as_mut()) {
                    w.attachment(
                        header.log_time,
                        header.create_time,
                        &header.name,
                        &header.media_type,
                        &data,
                    )?;
                }
                self.scan.attachments += 1;
            }
            // Indexes and statistics are made anew; unknown records dropped.
            _ => {}
        }
        Ok(())
    }
}

/// The records inside a chunk record (`opcode`, `data` as read), after its
/// CRC is checked and it is decompressed; an error when either fails.
fn chunk_records(opcode: u8, data: &[u8]) -> mcap::McapResult<Vec<(u8, Vec<u8>)>> {
    let mut whole = Vec::with_capacity(9 + data.len());
    whole.push(opcode);
    whole.extend_from_slice(&(data.len() as u64).to_le_bytes());
    whole.extend_from_slice(data);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES as usize),
    );
    let mut fed = 0;
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(whole.len() - fed);
                reader.insert(n).copy_from_slice(&whole[fed..fed + n]);
                reader.notify_read(n);
                fed += n;
            }
            LinearReadEvent::Record { opcode, data } => out.push((opcode, data.to_vec())),
        }
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::recording::{Recorder, RunMeta, TOPIC_SAMPLE};

    /// A recording of `n` samples, one second apart in log time (so each
    /// lands in its own chunk).
    fn recording(path: &Path, n: u64) {
        let mut rec = Recorder::create(path).unwrap();
        rec.run_meta(&RunMeta {
            source: Some("test".into()),
            ..RunMeta::default()
        })
        .unwrap();
        for i in 0..n {
            let raw = acc8r_proto::RawSample {
                seq: i,
                board_time_us: i * 1_000_000,
                counts: [0; 8],
                resolver: 0,
                flags: 0,
            };
            rec.write_sample((i + 1) * 1_000_000_000, &SampleMsg::new(&raw, None))
                .unwrap();
        }
        rec.finish().unwrap();
    }

    #[test]
    fn a_complete_file_is_copied_whole() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.mcap");
        recording(&a, 5);
        let b = dir.path().join("b.mcap");
        let s = recover(&a, &b).unwrap();
        assert!(s.complete && s.cut.is_none(), "{s:?}");
        assert_eq!(s.samples(), 5);
        let rec = recording::read_recording(&b, false).unwrap();
        assert_eq!(rec.samples.len(), 5);
        assert!(rec.metadata.contains_key(recording::META_RUN));
        assert!(rec.metadata.contains_key(META_RECOVER));
        assert!(!s.summary_added && !rec.metadata.contains_key(META_SUMMARY));
    }

    #[test]
    fn every_cut_keeps_the_complete_chunks_and_writes_a_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.mcap");
        recording(&a, 6);
        let bytes = std::fs::read(&a).unwrap();
        let whole = scan(&a).unwrap();
        let mut last = 0;
        for cut in (0..bytes.len()).step_by(37) {
            let c = dir.path().join("cut.mcap");
            std::fs::write(&c, &bytes[..cut]).unwrap();
            let out = dir.path().join("out.mcap");
            match recover(&c, &out) {
                Ok(s) if !s.metadata.iter().any(|m| m == recording::META_RUN) => {
                    // Cut before `rig.run`, which comes before any sample.
                    assert_eq!(s.samples(), 0, "cut at {cut}");
                    let e = recording::read_recording(&out, false).unwrap_err();
                    assert!(e.to_string().contains("rig.run"), "{e}");
                }
                Ok(s) => {
                    let rec = recording::read_recording(&out, false).unwrap();
                    assert_eq!(rec.samples.len() as u64, s.samples(), "cut at {cut}");
                    assert!(s.samples() >= last, "more bytes never keep fewer samples");
                    last = s.samples();
                    assert!(s.kept_bytes <= cut as u64);
                    assert!(s.complete || s.cut.is_some());
                    if !s.complete {
                        assert_eq!(s.kept_bytes + s.cut_bytes(), cut as u64, "{s:?}");
                        assert_eq!(rec.metadata[META_SUMMARY]["ended_by"], "truncated");
                        assert_eq!(
                            rec.metadata[META_SUMMARY]["samples"],
                            s.samples().to_string()
                        );
                    }
                }
                Err(e) => {
                    assert!(cut < 40, "cut at {cut}: {e:#}");
                    assert!(e.to_string().contains("not an MCAP file"), "{e}");
                }
            }
        }
        assert!(last <= whole.samples());
        assert!(last >= whole.samples() - 1, "{last}");
    }

    #[test]
    fn a_chunk_the_writer_never_finished_is_cut_without_believing_its_length() {
        // A killed writer leaves the chunk it was writing with the
        // placeholder length u64::MAX.
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.mcap");
        recording(&a, 3);
        let bytes = std::fs::read(&a).unwrap();
        // The third sample's chunk (schemas and channels are outside chunks).
        let end = chunk_offsets(&bytes)[2];
        let mut cut = bytes[..end].to_vec();
        cut.push(records::op::CHUNK);
        cut.extend_from_slice(&u64::MAX.to_le_bytes());
        cut.extend_from_slice(&[0xab; 100]);
        let c = dir.path().join("killed.mcap");
        std::fs::write(&c, &cut).unwrap();
        let s = scan(&c).unwrap();
        assert_eq!(s.samples(), 2);
        assert_eq!(s.kept_bytes, end as u64);
        assert_eq!(s.cut_bytes(), 109);
        let why = s.cut.unwrap();
        assert!(
            why.contains(&format!("byte {end}")) && why.contains("incomplete"),
            "{why}"
        );
    }

    #[test]
    fn a_chunk_failing_its_crc_is_left_out_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.mcap");
        recording(&a, 4);
        let mut bytes = std::fs::read(&a).unwrap();
        // Find the second sample chunk's stored CRC and alter it.
        let offsets = chunk_offsets(&bytes);
        let at = offsets[1];
        // opcode(1) len(8) start(8) end(8) uncompressed_size(8) then the CRC.
        bytes[at + 33] ^= 0xff;
        let c = dir.path().join("crc.mcap");
        std::fs::write(&c, &bytes).unwrap();
        let s = scan(&c).unwrap();
        assert_eq!(s.bad_chunks.len(), 1, "{s:?}");
        assert!(s.bad_chunks[0].contains(&format!("byte {at}")), "{s:?}");
        assert!(s.complete);
        assert_eq!(s.samples(), 3);
        assert_eq!(s.messages[TOPIC_SAMPLE], 3);
    }

    fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
        let mut at = 8;
        let mut out = Vec::new();
        while at + 9 <= bytes.len() {
            let op = bytes[at];
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            if op == records::op::CHUNK {
                out.push(at);
            }
            if op == records::op::DATA_END {
                break;
            }
            at += 9 + len;
        }
        out
    }
}
