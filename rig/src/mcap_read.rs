//! Streaming reading of MCAP files, from any byte stream (a file, a pipe):
//! one record in memory at a time, so memory does not grow with the file.
//!
//! Untrusted input. Every record is framed here (opcode, length, body) so
//! that each problem can be named with its byte offset:
//!
//! * no record may be longer than [`MAX_RECORD_BYTES`] (compressed or
//!   decompressed); a longer one ends the reading there, as damage;
//! * every chunk is decompressed whole and its CRC (when the writer stored
//!   one) checked *before* any record in it is handed on; a chunk that fails
//!   (CRC, decompression, its own framing) is damage, named by its offset;
//! * the data section's CRC (when stored) is checked at the `DataEnd` record;
//! * a file that ends before its footer and end magic is truncated.
//!
//! Without `recover`, any damage or truncation refuses the file (after
//! counting what would be recoverable). With it, the damaged chunks are
//! skipped, everything else is handed on, and [`ReadReport`] lists what was
//! lost, so the caller can mark the data incomplete.
//!
//! Chunks not needed ([`read_mcap_skipping`]): a caller that uses only
//! some topics names the others, and when the input is a regular file whose
//! summary is intact and agrees with the file (footer, summary CRC, every
//! chunk the chunk index names found at its offset with the header the
//! index states, the message indexes after it exactly those the index
//! names, the statistics' counts their sums; `index` module), a chunk whose
//! every channel (by its message indexes) is on a topic not needed — by the
//! channel's declaration already read in the file, never by the summary's
//! word alone — is read past without being decompressed. Its messages are
//! counted from its message indexes (16 bytes an entry), so
//! [`ReadReport::per_topic`], [`ReadReport::messages`] and every message's
//! number are those of a full read; channels it may declare are named by
//! the summary's declarations. Such a chunk's own CRC is not computed;
//! its damage is still found through the data section's CRC, which rig's
//! writer always stores (a file without one keeps a skipped chunk's damage
//! unseen). The data section's CRC still covers every byte (the skipped chunks are
//! read, not decompressed); when it fails, the skipped chunks are checked
//! after all (read again, decompressed, their CRCs computed) and each
//! damaged one is named as a full read names it: a damaged file is refused
//! (or, with `recover`, read whole) whichever topics the reading needs. A
//! damaged chunk that is used is found as always. Without an intact summary (a pipe, a file being
//! written or truncated, an index that does not match the file) or with
//! `recover`, everything is read as always; [`ReadReport::index_unused`]
//! says why. Byte offsets in every problem are the same either way.
//!
//! One thread on purpose: moving reading, CRC and decompression onto a
//! second thread (bounded channel, recycled buffers) was tried and was
//! slower here (docs/benchmarks.md, `rig report` of a 30-minute recording).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::Read;
use std::os::unix::fs::FileExt;

use anyhow::{anyhow, bail, Result};
use mcap::records::{op, Record};

mod index;

/// Longest record accepted, bytes: a chunk (compressed or decompressed), a
/// message, a metadata record. `rig` writes chunks of about 1 MiB.
pub const MAX_RECORD_BYTES: u64 = 32 << 20;

/// What the reader may do with a damaged file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Use what is intact in a truncated or damaged file.
    pub recover: bool,
    /// The command offers `--recover`: only then does the refusal advise it.
    pub offers_recover: bool,
}

/// One thing read, in file order.
#[derive(Debug)]
pub enum Event<'a> {
    /// A metadata record.
    Metadata {
        /// Its name.
        name: &'a str,
        /// Its entries.
        entries: &'a BTreeMap<String, String>,
    },
    /// A message.
    Message {
        /// The topic of its channel.
        topic: &'a str,
        /// Its channel.
        channel_id: u16,
        /// Log time, ns.
        log_time_ns: u64,
        /// The payload.
        data: &'a [u8],
        /// Its number in the file, from 1.
        number: u64,
        /// Byte offset of the record, or of the chunk holding it.
        offset: u64,
    },
}

/// What reading found, beside the events.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadReport {
    /// Bytes read.
    pub bytes: u64,
    /// Messages handed on.
    pub messages: u64,
    /// Messages handed on, by topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Channel ids seen per topic.
    pub channels: BTreeMap<String, BTreeSet<u16>>,
    /// Metadata record names seen.
    pub metadata_names: BTreeSet<String>,
    /// Damage found (with `recover`: skipped), each naming its byte offset.
    pub damage: Vec<String>,
    /// Set when the file ends early: where and why.
    pub truncated: Option<String>,
    /// Chunks read past without being decompressed ([`read_mcap_skipping`]).
    pub skipped_chunks: u64,
    /// Why chunks not needed were decompressed all the same (no intact
    /// summary, an index that does not match the file, `recover`); `None`
    /// when none were named or the index was used.
    pub index_unused: Option<String>,
}

impl ReadReport {
    /// Everything that makes the data incomplete, in words.
    pub fn problems(&self) -> Vec<String> {
        self.damage
            .iter()
            .cloned()
            .chain(self.truncated.clone())
            .collect()
    }

    /// Messages on `topic` handed on.
    pub fn count(&self, topic: &str) -> u64 {
        self.per_topic.get(topic).copied().unwrap_or(0)
    }
}

/// A byte stream with its offset and the CRC of what was read so far.
struct Counted<R> {
    inner: R,
    offset: u64,
    hasher: Option<crc32fast::Hasher>,
}

impl<R: Read> Counted<R> {
    /// Fills `buf`; returns how many bytes came before the end of the stream.
    fn fill(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let mut got = 0;
        while got < buf.len() {
            match self.inner.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        if let Some(h) = self.hasher.as_mut() {
            h.update(&buf[..got]);
        }
        self.offset += got as u64;
        Ok(got)
    }
}

/// Why one record could not be used.
enum Problem {
    /// This record is damaged; reading goes on after it.
    Skip(String),
    /// The stream cannot be followed past here.
    Stop(String),
}

/// A record's outcome: `Err` is a hard error (a visitor's, or I/O) that ends
/// the reading; `Ok(Err)` is damage.
type Step = Result<Result<(), Problem>>;

/// At most this many damage entries are listed; the rest are counted.
const MAX_DAMAGE_LISTED: usize = 20;

/// Reads the MCAP stream `input` (named `name` in messages), handing every
/// metadata record and message to `visit` in file order. See the module
/// docs for what counts as damage and what `options` change. An error from
/// `visit` ends the reading and is returned.
pub fn read_mcap(
    input: impl Read,
    name: &str,
    options: ReadOptions,
    visit: impl FnMut(Event<'_>) -> Result<()>,
) -> Result<ReadReport> {
    read_mcap_skipping(input, name, options, None, visit)
}

/// Topics a reading does not need, and the file that tells where they are.
#[derive(Debug, Clone, Copy)]
pub struct Unneeded<'a> {
    /// The file being read (the same one as the stream, which must start at
    /// its first byte); read with `read_at`, so the stream's offset is not
    /// moved.
    pub file: &'a File,
    /// The topics not needed.
    pub topics: &'a [&'a str],
}

/// [`read_mcap`], reading past without decompressing the chunks that hold
/// only `unneeded` topics when the file's summary allows it (module docs).
/// Messages of those topics in chunks that are read are still handed on.
pub fn read_mcap_skipping(
    input: impl Read,
    name: &str,
    options: ReadOptions,
    unneeded: Option<Unneeded<'_>>,
    mut visit: impl FnMut(Event<'_>) -> Result<()>,
) -> Result<ReadReport> {
    let mut report = ReadReport::default();
    let plan = match unneeded {
        Some(u) if !u.topics.is_empty() && !options.recover => {
            match index::plan(u.file, u.topics) {
                Ok(p) => Some(p),
                Err(why) => {
                    report.index_unused = Some(why);
                    None
                }
            }
        }
        Some(u) if !u.topics.is_empty() => {
            report.index_unused = Some("--recover reads every chunk".into());
            None
        }
        _ => None,
    };
    let mut r = Counted {
        inner: input,
        offset: 0,
        hasher: Some(crc32fast::Hasher::new()),
    };
    let io = |e: std::io::Error| anyhow!("cannot read {name}: {e}");
    let mut magic = [0u8; 8];
    let n = r.fill(&mut magic).map_err(io)?;
    if n < magic.len() || magic != *mcap::MAGIC {
        bail!(
            "{name} is not an MCAP file (it does not start with the MCAP magic bytes{})",
            if n < magic.len() {
                format!("; it holds {n} bytes")
            } else {
                String::new()
            }
        );
    }
    let mut st = State {
        name,
        options,
        topics: HashMap::new(),
        report,
        unneeded: unneeded.map_or(&[][..], |u| u.topics),
        file: unneeded.map(|u| u.file),
        plan,
        skipped: Vec::new(),
        stand_in: HashMap::new(),
        zstd: None,
        decompressed: Vec::new(),
        refused: false,
        seen_messages: 0,
        samples_after_damage: 0,
        unlisted_damage: 0,
    };
    let mut body = Vec::new();
    let mut in_summary = false;
    loop {
        let at = r.offset;
        // The data section's CRC covers every byte before the DataEnd record.
        let crc_before = r.hasher.clone().map(|h| h.finalize());
        let mut head = [0u8; 9];
        let got = r.fill(&mut head).map_err(io)?;
        if got == 0 {
            st.report.truncated = Some(format!(
                "the file ends at byte {at} without its footer, after {} messages",
                st.seen_messages
            ));
            break;
        }
        if got < head.len() {
            st.report.truncated = Some(format!(
                "the file ends at byte {} inside the header of the record at byte {at}",
                r.offset
            ));
            break;
        }
        let opcode = head[0];
        let len = u64::from_le_bytes([
            head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
        ]);
        if len > MAX_RECORD_BYTES {
            st.damage(Problem::Stop(format!(
                "the record at byte {at} (opcode 0x{opcode:02x}) claims {} bytes, more than the \
                 {} MiB a record may have; nothing after it can be read",
                crate::text::count(len),
                MAX_RECORD_BYTES >> 20
            )));
            break;
        }
        body.resize(len as usize, 0);
        let got = r.fill(&mut body).map_err(io)?;
        if got < body.len() {
            st.report.truncated = Some(format!(
                "the file ends at byte {} inside the record at byte {at} (opcode 0x{opcode:02x}, \
                 {len} bytes)",
                r.offset
            ));
            break;
        }
        match opcode {
            op::DATA_END => {
                in_summary = true;
                r.hasher = None;
                let saved = body
                    .get(..4)
                    .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .unwrap_or(0);
                if let Some(calculated) = crc_before {
                    if saved != 0 && saved != calculated {
                        st.check_skipped();
                        st.damage(Problem::Skip(format!(
                            "the data section CRC does not match (stored 0x{saved:08x}, computed \
                             0x{calculated:08x} over bytes 0 to {at}): something in the data \
                             section is damaged"
                        )));
                    }
                }
            }
            op::FOOTER => {
                let mut end = [0u8; 8];
                let got = r.fill(&mut end).map_err(io)?;
                if got < end.len() || end != *mcap::MAGIC {
                    st.report.truncated = Some(format!(
                        "the footer at byte {at} is not followed by the MCAP end magic"
                    ));
                }
                break;
            }
            op::CHUNK if !in_summary && st.skip(at, len) => {}
            op::CHUNK if !in_summary => st.chunk(at, &body, &mut visit)?,
            _ if !in_summary => {
                if let Err(p) = st.record(opcode, &body, at, &mut visit)? {
                    st.damage(p);
                }
            }
            _ => {}
        }
        if st.report.truncated.is_some() {
            break;
        }
    }
    st.report.bytes = r.offset;
    st.finish()
}

struct State<'n> {
    name: &'n str,
    options: ReadOptions,
    topics: HashMap<u16, String>,
    report: ReadReport,
    /// Topics not needed.
    unneeded: &'n [&'n str],
    /// The file, to check skipped chunks after all.
    file: Option<&'n File>,
    /// The chunks that need not be decompressed.
    plan: Option<index::Plan>,
    /// Chunks skipped: offset and body length.
    skipped: Vec<(u64, u64)>,
    /// Channels possibly declared in skipped chunks, from the summary.
    stand_in: HashMap<u16, String>,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
    decompressed: Vec<u8>,
    /// Damage was found without `recover`: nothing more is handed on, the
    /// rest is only counted.
    refused: bool,
    /// Messages read, handed on or not.
    seen_messages: u64,
    /// Raw samples in intact records after damage (without `recover`).
    samples_after_damage: u64,
    unlisted_damage: usize,
}

impl State<'_> {
    fn damage(&mut self, p: Problem) {
        match p {
            Problem::Skip(what) if self.report.damage.len() < MAX_DAMAGE_LISTED => {
                self.report.damage.push(what)
            }
            Problem::Skip(_) => self.unlisted_damage += 1,
            Problem::Stop(what) => self.report.truncated = Some(what),
        }
        if !self.options.recover {
            self.refused = true;
        }
    }

    /// Reads past the chunk at `at` (body `len` bytes) when the plan names
    /// it and every channel in it is on a topic not needed by its
    /// declaration already read in the file (the summary's topics are not
    /// trusted for this: the chunk holding a channel's declaration is
    /// decompressed), counting its messages; false when it must be
    /// decompressed.
    fn skip(&mut self, at: u64, len: u64) -> bool {
        let Some(plan) = self.plan.take() else {
            return false;
        };
        let skipped = self.skip_in(&plan, at, len);
        self.plan = Some(plan);
        skipped
    }

    fn skip_in(&mut self, plan: &index::Plan, at: u64, len: u64) -> bool {
        let Some(unread) = plan.unread.get(&at).filter(|u| u.body_len == len) else {
            return false;
        };
        let unneeded = unread.counts.iter().all(|(ch, _)| {
            self.topics
                .get(ch)
                .is_some_and(|t| self.unneeded.contains(&t.as_str()))
        });
        if !unneeded {
            return false;
        }
        // The chunk may declare other channels: the summary's declarations
        // stand in for them (for naming messages, never for skipping).
        for (&id, topic) in &plan.channels {
            if !self.topics.contains_key(&id) && !self.stand_in.contains_key(&id) {
                self.report
                    .channels
                    .entry(topic.clone())
                    .or_default()
                    .insert(id);
                self.stand_in.insert(id, topic.clone());
            }
        }
        for &(ch, n) in &unread.counts {
            self.seen_messages += n;
            let Some(topic) = self.topics.get(&ch) else {
                continue;
            };
            if self.refused {
                if topic == crate::recording::TOPIC_SAMPLE {
                    self.samples_after_damage += n;
                }
                continue;
            }
            self.report.messages += n;
            *self.report.per_topic.entry(topic.clone()).or_default() += n;
        }
        self.report.skipped_chunks += 1;
        self.skipped.push((at, len));
        true
    }

    /// The data section's CRC failed: the skipped chunks are read again and
    /// decompressed, and each damaged one is named as a full read names it
    /// (the damage is the file's, whether or not this reading uses it).
    fn check_skipped(&mut self) {
        let Some(file) = self.file else {
            return;
        };
        let mut body = Vec::new();
        let mut out = Vec::new();
        for (at, len) in std::mem::take(&mut self.skipped) {
            body.resize(len as usize, 0);
            let problem = match file.read_exact_at(&mut body, at + 9) {
                Err(e) => Some(Problem::Skip(format!(
                    "the chunk at byte {at} cannot be read again: {e}"
                ))),
                Ok(()) => self.unpack_chunk(at, &body, &mut out).err(),
            };
            if let Some(p) = problem {
                self.damage(p);
            }
        }
    }

    /// One chunk: decompressed whole, checked, then its records.
    fn chunk(
        &mut self,
        at: u64,
        body: &[u8],
        visit: &mut impl FnMut(Event<'_>) -> Result<()>,
    ) -> Result<()> {
        let mut data = std::mem::take(&mut self.decompressed);
        let outcome = match self.unpack_chunk(at, body, &mut data) {
            Ok(()) => self.chunk_records(at, &data, visit),
            Err(p) => {
                self.damage(p);
                Ok(())
            }
        };
        self.decompressed = data;
        outcome
    }

    fn unpack_chunk(&mut self, at: u64, body: &[u8], out: &mut Vec<u8>) -> Result<(), Problem> {
        let what = |s: String| Problem::Skip(format!("the chunk at byte {at} {s}"));
        let (header, compressed) = match mcap::parse_record(op::CHUNK, body) {
            Ok(Record::Chunk { header, data }) => (header, data),
            Ok(_) => return Err(what("is not a chunk".into())),
            Err(e) => return Err(what(format!("has an unreadable header: {e}"))),
        };
        let size = header.uncompressed_size;
        if size > MAX_RECORD_BYTES {
            return Err(what(format!(
                "claims {} bytes uncompressed, more than the {} MiB a chunk may have",
                crate::text::count(size),
                MAX_RECORD_BYTES >> 20
            )));
        }
        out.clear();
        match header.compression.as_str() {
            "" => out.extend_from_slice(&compressed),
            "zstd" => {
                let z = match self.zstd.as_mut() {
                    Some(z) => z,
                    None => self
                        .zstd
                        .insert(zstd::bulk::Decompressor::new().map_err(|e| {
                            what(format!("cannot be decompressed: no zstd decoder: {e}"))
                        })?),
                };
                out.reserve_exact(size as usize);
                z.decompress_to_buffer(&compressed[..], out)
                    .map_err(|e| what(format!("cannot be decompressed (zstd): {e}")))?;
            }
            "lz4" => {
                let decoder = lz4::Decoder::new(&compressed[..])
                    .map_err(|e| what(format!("cannot be decompressed (lz4): {e}")))?;
                decoder
                    .take(size + 1)
                    .read_to_end(out)
                    .map_err(|e| what(format!("cannot be decompressed (lz4): {e}")))?;
            }
            other => {
                return Err(what(format!(
                    "uses the compression `{}`, which this reader does not know",
                    crate::text::clip(other, 40)
                )))
            }
        }
        if out.len() as u64 != size {
            return Err(what(format!(
                "decompresses to {} bytes, not the {size} its header states",
                out.len()
            )));
        }
        if header.uncompressed_crc != 0 {
            let calculated = crc32fast::hash(out);
            if calculated != header.uncompressed_crc {
                return Err(what(format!(
                    "fails its CRC (stored 0x{:08x}, computed 0x{calculated:08x}; messages logged \
                     {} to {} ns): its records are not used",
                    header.uncompressed_crc, header.message_start_time, header.message_end_time
                )));
            }
        }
        Ok(())
    }

    fn chunk_records(
        &mut self,
        at: u64,
        data: &[u8],
        visit: &mut impl FnMut(Event<'_>) -> Result<()>,
    ) -> Result<()> {
        let mut pos = 0usize;
        while pos < data.len() {
            let Some(head) = data.get(pos..pos + 9) else {
                self.damage(Problem::Skip(format!(
                    "the chunk at byte {at} ends inside the header of its record at chunk byte {pos}"
                )));
                return Ok(());
            };
            let opcode = head[0];
            let len = u64::from_le_bytes([
                head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
            ]);
            let start = pos + 9;
            let end = usize::try_from(len)
                .ok()
                .and_then(|l| start.checked_add(l))
                .filter(|&e| e <= data.len());
            let Some(end) = end else {
                self.damage(Problem::Skip(format!(
                    "the chunk at byte {at} holds a record at chunk byte {pos} claiming {} bytes, \
                     past the chunk's end",
                    crate::text::count(len)
                )));
                return Ok(());
            };
            if let Err(p) = self.record(opcode, &data[start..end], at, visit)? {
                self.damage(p);
                return Ok(());
            }
            pos = end;
        }
        Ok(())
    }

    /// A record outside the summary: channels, metadata, messages.
    fn record(
        &mut self,
        opcode: u8,
        body: &[u8],
        at: u64,
        visit: &mut impl FnMut(Event<'_>) -> Result<()>,
    ) -> Step {
        let bad = |e: mcap::McapError| {
            Problem::Skip(format!(
                "the record at byte {at} (opcode 0x{opcode:02x}) is unreadable: {e}"
            ))
        };
        match opcode {
            op::CHANNEL => match mcap::parse_record(opcode, body) {
                Ok(Record::Channel(c)) => {
                    self.report
                        .channels
                        .entry(c.topic.clone())
                        .or_default()
                        .insert(c.id);
                    self.topics.insert(c.id, c.topic);
                }
                Ok(_) => {}
                Err(e) => return Ok(Err(bad(e))),
            },
            op::METADATA => match mcap::parse_record(opcode, body) {
                Ok(Record::Metadata(m)) => {
                    self.report.metadata_names.insert(m.name.clone());
                    if !self.refused {
                        visit(Event::Metadata {
                            name: &m.name,
                            entries: &m.metadata,
                        })?;
                    }
                }
                Ok(_) => {}
                Err(e) => return Ok(Err(bad(e))),
            },
            op::MESSAGE => {
                let Some(head) = body.get(..22) else {
                    return Ok(Err(Problem::Skip(format!(
                        "the message record at byte {at} is shorter than a message header"
                    ))));
                };
                self.seen_messages += 1;
                let number = self.seen_messages;
                let channel_id = u16::from_le_bytes([head[0], head[1]]);
                let log_time_ns = u64::from_le_bytes([
                    head[6], head[7], head[8], head[9], head[10], head[11], head[12], head[13],
                ]);
                let declared = self.topics.get(&channel_id);
                let Some(topic) = declared.or_else(|| self.stand_in.get(&channel_id)) else {
                    return Ok(Err(Problem::Skip(format!(
                        "message {number} (in the record at byte {at}) is on channel \
                         {channel_id}, which was never declared"
                    ))));
                };
                if self.refused {
                    if topic == crate::recording::TOPIC_SAMPLE {
                        self.samples_after_damage += 1;
                    }
                    return Ok(Ok(()));
                }
                self.report.messages += 1;
                match self.report.per_topic.get_mut(topic.as_str()) {
                    Some(n) => *n += 1,
                    None => {
                        self.report.per_topic.insert(topic.clone(), 1);
                    }
                }
                visit(Event::Message {
                    topic,
                    channel_id,
                    log_time_ns,
                    data: &body[22..],
                    number,
                    offset: at,
                })?;
            }
            _ => {}
        }
        Ok(Ok(()))
    }

    fn finish(mut self) -> Result<ReadReport> {
        if self.unlisted_damage > 0 {
            self.report
                .damage
                .push(format!("{} more damaged records", self.unlisted_damage));
        }
        if !self.options.recover && !self.report.problems().is_empty() {
            let recoverable =
                self.report.count(crate::recording::TOPIC_SAMPLE) + self.samples_after_damage;
            let kind = match (
                self.report.damage.is_empty(),
                self.report.truncated.is_some(),
            ) {
                (true, _) => "truncated",
                (false, false) => "damaged",
                (false, true) => "damaged and truncated",
            };
            let can = match recoverable {
                0 => "no complete raw sample is recoverable".to_string(),
                n => format!("{n} complete raw samples are recoverable"),
            };
            let advice = if self.options.offers_recover && recoverable > 0 {
                "; rerun with --recover to use them (exit code 4 marks the data as incomplete)"
            } else {
                ""
            };
            bail!(
                "{} is {kind} ({}; file is {} bytes): {can}{advice}",
                self.name,
                self.report.problems().join("; "),
                self.report.bytes
            );
        }
        Ok(self.report)
    }
}
