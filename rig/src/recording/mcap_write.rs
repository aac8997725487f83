//! rig's own MCAP writer (<https://mcap.dev/spec>), used by the
//! [`Recorder`](super::Recorder) and by `rig recover`.
//!
//! It writes the records the `mcap` crate's writer writes — the header
//! (profile, library), Schema and Channel records before their first use,
//! zstd Chunk records (uncompressed size and CRC-32) each followed by the
//! MessageIndex records of its channels, Metadata (and Attachment) records,
//! DataEnd with the CRC of the data section, a summary section (Schemas,
//! Channels, Statistics, ChunkIndexes, AttachmentIndexes, MetadataIndexes,
//! SummaryOffsets), the Footer with the summary's CRC, and the end magic —
//! but builds it differently, for speed:
//!
//! * **a message is appended to its chunk's buffer** in memory (opcode,
//!   length, header fields little-endian, then the data, which the caller
//!   writes straight into the buffer: [`McapWriter::message_with`]), and its
//!   index entry (log time, offset in the chunk) noted; no call into a
//!   compressor per message, no `Seek` (pipes are written the same way as
//!   files).
//! * **chunks grouped by topic** ([`Group`], [`group_of`]): the derived,
//!   high-rate topics `/knee`, `/reference`, `/truth` go into chunks of their
//!   own, the raw samples and the low-rate topics into the others, so a
//!   reader that needs only the raw samples can skip the derived chunks by
//!   the ChunkIndex's `message_index_offsets`. The chunks of the two groups
//!   overlap in time (legal MCAP; log-time-ordered readers merge them). A
//!   chunk ends at [`CHUNK_BYTES`] of records, or for both groups at once
//!   when the caller says ([`McapWriter::end_chunks`]: the recorder does
//!   every second of data), and before every Metadata or Attachment record.
//! * **compression and file writes on a second thread**: a finished chunk
//!   buffer is handed over a bounded channel ([`QUEUE_DEPTH`] deep) to the
//!   writing thread, which computes its CRC, compresses it with one reused
//!   zstd context (level [`ZSTD_LEVEL`], chosen by measurement, see
//!   docs/benchmarks.md), writes it with its message indexes, flushes the
//!   output and sends the buffer back for reuse: nothing is allocated per
//!   chunk in steady state, and the caller's thread never waits for
//!   compression unless the queue is full.
//!
//! Failure: the first error of the writing thread (`no space left on
//! device`, …) is kept as the text `cannot write WHAT: CAUSE…`
//! ([`Naming`]); the next call on the caller's side returns it, and every
//! later one the same, while everything written before it stays readable
//! (`rig recover`). [`flush`](McapWriter::flush) and
//! [`finish`](McapWriter::finish) wait until everything before them is
//! written and flushed; a process killed at any moment loses the chunks
//! being built and those still queued, no more.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::io::{self, Write};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;

use anyhow::{anyhow, bail, Result};

use super::{TOPIC_KNEE, TOPIC_REFERENCE, TOPIC_TRUTH};
use crate::output::io_cause;
use mcap::records::op;
use mcap::MAGIC;

/// A chunk ends when its records reach this many bytes (uncompressed).
pub const CHUNK_BYTES: usize = 1 << 20;

/// The zstd level of the chunks (measured: docs/benchmarks.md, "zstd level
/// and chunk size").
pub const ZSTD_LEVEL: i32 = 1;

/// Finished chunks that may wait for the writing thread.
pub const QUEUE_DEPTH: usize = 2;

/// Which chunks a channel's messages go into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// Raw samples and the low-rate topics (status, problems, drive, link,
    /// run events, any other topic).
    Main = 0,
    /// The derived, high-rate topics: `/knee`, `/reference`, `/truth`.
    Derived = 1,
}

/// The group of a topic's chunks.
pub fn group_of(topic: &str) -> Group {
    match topic {
        TOPIC_KNEE | TOPIC_REFERENCE | TOPIC_TRUTH => Group::Derived,
        _ => Group::Main,
    }
}

/// How the file is named in errors: `cannot write {what}: CAUSE{after}`.
#[derive(Debug, Clone, Default)]
pub struct Naming {
    /// E.g. `recording r.mcap (as r.mcap.partial)`.
    pub what: String,
    /// Appended to the error, e.g. what is kept of the file.
    pub after: String,
}

impl Naming {
    fn text(&self, cause: &str) -> String {
        format!("cannot write {}: {cause}{}", self.what, self.after)
    }
}

/// The header's fields and the chunk size.
#[derive(Debug, Clone)]
pub struct Options {
    /// The header's profile (rig writes `""`).
    pub profile: String,
    /// The header's library (`rig x.y.z`).
    pub library: String,
    /// [`CHUNK_BYTES`] unless a test wants small chunks.
    pub chunk_bytes: usize,
}

impl Options {
    /// `profile` and `library`, chunks of [`CHUNK_BYTES`].
    pub fn new(profile: &str, library: &str) -> Self {
        Self {
            profile: profile.to_string(),
            library: library.to_string(),
            chunk_bytes: CHUNK_BYTES,
        }
    }
}

// ------------------------------------------------------------ byte layout

fn put_u16(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// A length-prefixed (u32) byte string.
fn put_str(out: &mut Vec<u8>, s: &[u8]) {
    put_u32(out, s.len() as u32);
    out.extend_from_slice(s);
}

/// Writes a u32 byte length at `at`: the bytes after it up to the end.
fn patch_u32_len(out: &mut [u8], at: usize) {
    let len = (out.len() - at - 4) as u32;
    out[at..at + 4].copy_from_slice(&len.to_le_bytes());
}

fn put_string_map(out: &mut Vec<u8>, map: &BTreeMap<String, String>) {
    let at = out.len();
    put_u32(out, 0);
    for (k, v) in map {
        put_str(out, k.as_bytes());
        put_str(out, v.as_bytes());
    }
    patch_u32_len(out, at);
}

/// Starts a record: its opcode and a length that [`end_record`] fills in.
fn begin_record(out: &mut Vec<u8>, opcode: u8) -> usize {
    out.push(opcode);
    let at = out.len();
    put_u64(out, 0);
    at
}

fn end_record(out: &mut [u8], at: usize) {
    let len = (out.len() - at - 8) as u64;
    out[at..at + 8].copy_from_slice(&len.to_le_bytes());
}

/// One whole record: its opcode, length and the body `body` writes.
fn record(opcode: u8, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut out = Vec::new();
    let at = begin_record(&mut out, opcode);
    body(&mut out);
    end_record(&mut out, at);
    out
}

/// Whether the record `bytes` of `id` is new (then kept); a repeat of a
/// known one is not, another one under a known id is an error.
fn is_new(
    known: &mut BTreeMap<u16, Vec<u8>>,
    id: u16,
    bytes: &[u8],
    kind: &str,
    name: &str,
) -> Result<bool> {
    match known.get(&id) {
        Some(k) if k == bytes => Ok(false),
        Some(_) => bail!("{kind} {id} (`{name}`) conflicts with the {kind} of that id"),
        None => {
            known.insert(id, bytes.to_vec());
            Ok(true)
        }
    }
}

// ------------------------------------------------------------ chunks

/// A chunk being built: its records and, per channel, the index entries
/// (log time, offset in the chunk). Handed to the writing thread whole and
/// sent back empty, its buffers kept.
#[derive(Debug)]
struct ChunkBuf {
    records: Vec<u8>,
    /// Per channel with messages in this chunk (the first `used`); the rest
    /// are spare vectors kept for their capacity.
    index: Vec<(u16, Vec<(u64, u64)>)>,
    used: usize,
    start_ns: u64,
    end_ns: u64,
}

impl ChunkBuf {
    fn new(capacity: usize) -> Self {
        Self {
            records: Vec::with_capacity(capacity),
            index: Vec::new(),
            used: 0,
            start_ns: 0,
            end_ns: 0,
        }
    }

    fn reset(&mut self) {
        self.records.clear();
        self.used = 0;
    }

    /// Notes the message of `channel` at `offset` in the chunk.
    fn note(&mut self, channel: u16, log_time: u64, offset: u64) {
        if self.used == 0 {
            (self.start_ns, self.end_ns) = (log_time, log_time);
        } else {
            self.start_ns = self.start_ns.min(log_time);
            self.end_ns = self.end_ns.max(log_time);
        }
        let slot = match self.index[..self.used]
            .iter()
            .rposition(|(c, _)| *c == channel)
        {
            Some(i) => i,
            None => {
                if self.used == self.index.len() {
                    self.index.push((channel, Vec::new()));
                } else {
                    let (c, entries) = &mut self.index[self.used];
                    *c = channel;
                    entries.clear();
                }
                self.used += 1;
                self.used - 1
            }
        };
        self.index[slot].1.push((log_time, offset));
    }
}

/// An index entry of a record outside chunks.
#[derive(Debug)]
enum TopIndex {
    Metadata(String),
    Attachment {
        log_time: u64,
        create_time: u64,
        data_size: u64,
        name: String,
        media_type: String,
    },
}

/// What the writing thread is asked to do, in order.
#[derive(Debug)]
enum Job {
    /// Records outside chunks (the header, a schema, a channel, metadata).
    Records(Vec<u8>, Option<TopIndex>),
    Chunk(ChunkBuf),
    /// Flush the output, then answer.
    Flush(SyncSender<()>),
    Finish(Box<SummaryParts>),
}

/// What the summary needs from the caller's side.
#[derive(Debug)]
struct SummaryParts {
    schemas: Vec<Vec<u8>>,
    channels: Vec<Vec<u8>>,
    statistics: Vec<u8>,
}

/// A channel as the caller's side keeps it.
#[derive(Debug, Clone, Copy)]
struct Lane {
    group: Group,
    messages: u64,
}

/// Writes an MCAP file on `W` through a second thread (see the module
/// documentation). Dropped without [`finish`](Self::finish), it finishes
/// the file as well as it can (as the `mcap` crate's writer does).
pub struct McapWriter<W: Write + Send + 'static> {
    jobs: Option<SyncSender<Job>>,
    spare: Receiver<ChunkBuf>,
    thread: Option<JoinHandle<W>>,
    failure: Arc<OnceLock<String>>,
    naming: Naming,
    chunk_bytes: usize,
    /// The encoded Schema and Channel records, by id (for the summary, and
    /// to tell a repeat from a conflict).
    schemas: BTreeMap<u16, Vec<u8>>,
    channels: BTreeMap<u16, Vec<u8>>,
    /// By channel id.
    lanes: Vec<Option<Lane>>,
    building: [ChunkBuf; 2],
    bounds: Option<(u64, u64)>,
    metadata_count: u32,
    attachment_count: u32,
    finished: bool,
}

impl<W: Write + Send + 'static> std::fmt::Debug for McapWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter")
            .field("what", &self.naming.what)
            .finish_non_exhaustive()
    }
}

impl<W: Write + Send + 'static> McapWriter<W> {
    /// Starts the file on `w` (which must be empty: offsets count from its
    /// start) and its writing thread; the header is queued.
    pub fn new(w: W, options: Options, naming: Naming) -> Result<Self> {
        let (jobs, rx) = mpsc::sync_channel(QUEUE_DEPTH);
        let (spare_tx, spare) = mpsc::channel();
        let failure = Arc::new(OnceLock::new());
        let thread = {
            let failure = Arc::clone(&failure);
            let named = naming.clone();
            std::thread::Builder::new()
                .name("mcap-writer".into())
                .spawn(move || {
                    let mut out = Out::new(w);
                    out.run(rx, &spare_tx, &failure, &named);
                    out.w
                })
                .map_err(|e| anyhow!("{}", naming.text(&format!("no writing thread: {e}"))))?
        };
        let chunk_bytes = options.chunk_bytes.max(1);
        let mut writer = Self {
            jobs: Some(jobs),
            spare,
            thread: Some(thread),
            failure,
            naming,
            chunk_bytes,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            lanes: Vec::new(),
            building: [ChunkBuf::new(chunk_bytes), ChunkBuf::new(chunk_bytes)],
            bounds: None,
            metadata_count: 0,
            attachment_count: 0,
            finished: false,
        };
        let mut head = MAGIC.to_vec();
        head.extend(record(op::HEADER, |b| {
            put_str(b, options.profile.as_bytes());
            put_str(b, options.library.as_bytes());
        }));
        writer.send(Job::Records(head, None))?;
        Ok(writer)
    }

    /// The error of the first failed write, if one failed: every call
    /// gives it from then on.
    pub fn failed(&self) -> Option<&str> {
        self.failure.get().map(String::as_str)
    }

    fn check(&self) -> Result<()> {
        match self.failure.get() {
            Some(f) => Err(anyhow!("{f}")),
            None => Ok(()),
        }
    }

    /// The writing thread is gone (it cannot be, short of a panic there).
    fn stopped(&self) -> anyhow::Error {
        let _ = self
            .failure
            .set(self.naming.text("the writing thread stopped"));
        anyhow!("{}", self.failure.get().map_or("", String::as_str))
    }

    fn send(&mut self, job: Job) -> Result<()> {
        let sent = match &self.jobs {
            Some(jobs) => jobs.send(job).is_ok(),
            None => false,
        };
        if sent {
            Ok(())
        } else {
            Err(self.stopped())
        }
    }

    /// Adds a schema with its id (not 0). The same schema again is no
    /// error; another one under a known id is (the first one stands).
    pub fn add_schema(&mut self, id: u16, name: &str, encoding: &str, data: &[u8]) -> Result<()> {
        self.check()?;
        if id == 0 {
            bail!("schema `{name}`: id 0 means no schema");
        }
        let bytes = record(op::SCHEMA, |b| {
            put_u16(b, id);
            put_str(b, name.as_bytes());
            put_str(b, encoding.as_bytes());
            put_str(b, data);
        });
        if !is_new(&mut self.schemas, id, &bytes, "schema", name)? {
            return Ok(());
        }
        self.send(Job::Records(bytes, None))
    }

    /// Adds a channel with its id, on schema `schema_id` (0: none), its
    /// messages in its topic's group of chunks ([`group_of`]). The same
    /// channel again is no error;
    /// another one under a known id, or an unknown schema, is.
    pub fn add_channel(
        &mut self,
        id: u16,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<()> {
        self.check()?;
        if schema_id != 0 && !self.schemas.contains_key(&schema_id) {
            bail!("channel {id} (`{topic}`) is on schema {schema_id}, which was never added");
        }
        let bytes = record(op::CHANNEL, |b| {
            put_u16(b, id);
            put_u16(b, schema_id);
            put_str(b, topic.as_bytes());
            put_str(b, message_encoding.as_bytes());
            put_string_map(b, metadata);
        });
        if !is_new(&mut self.channels, id, &bytes, "channel", topic)? {
            return Ok(());
        }
        let at = usize::from(id);
        if self.lanes.len() <= at {
            self.lanes.resize(at + 1, None);
        }
        self.lanes[at] = Some(Lane {
            group: group_of(topic),
            messages: 0,
        });
        self.send(Job::Records(bytes, None))
    }

    /// A message whose data are `data`.
    pub fn message(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<()> {
        self.message_with(channel_id, sequence, log_time, publish_time, |b| {
            b.extend_from_slice(data);
            Ok::<(), Infallible>(())
        })
    }

    /// A message whose data `write` appends to the chunk's buffer (an
    /// error from it leaves nothing of the message).
    pub fn message_with<E>(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        write: impl FnOnce(&mut Vec<u8>) -> Result<(), E>,
    ) -> Result<()>
    where
        anyhow::Error: From<E>,
    {
        self.check()?;
        let Some(Some(lane)) = self.lanes.get(usize::from(channel_id)) else {
            bail!("a message on channel {channel_id}, which was never added");
        };
        let group = lane.group as usize;
        let chunk = &mut self.building[group];
        let start = chunk.records.len();
        let r = &mut chunk.records;
        r.push(op::MESSAGE);
        put_u64(r, 0);
        put_u16(r, channel_id);
        put_u32(r, sequence);
        put_u64(r, log_time);
        put_u64(r, publish_time);
        if let Err(e) = write(r) {
            r.truncate(start);
            return Err(e.into());
        }
        let len = (r.len() - start - 9) as u64;
        r[start + 1..start + 9].copy_from_slice(&len.to_le_bytes());
        chunk.note(channel_id, log_time, start as u64);
        let full = chunk.records.len() >= self.chunk_bytes;
        if let Some(Some(lane)) = self.lanes.get_mut(usize::from(channel_id)) {
            lane.messages += 1;
        }
        self.bounds = Some(match self.bounds {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
        if full {
            self.end_chunk(group)?;
        }
        Ok(())
    }

    /// Hands the chunk being built of group `g` to the writing thread.
    fn end_chunk(&mut self, g: usize) -> Result<()> {
        if self.building[g].records.is_empty() {
            return Ok(());
        }
        let fresh = self
            .spare
            .try_recv()
            .unwrap_or_else(|_| ChunkBuf::new(self.chunk_bytes));
        let full = std::mem::replace(&mut self.building[g], fresh);
        self.send(Job::Chunk(full))
    }

    /// Ends the chunks being built of both groups (those holding messages)
    /// and queues them; does not wait.
    pub fn end_chunks(&mut self) -> Result<()> {
        self.check()?;
        self.end_chunk(Group::Main as usize)?;
        self.end_chunk(Group::Derived as usize)
    }

    /// Ends the chunks and writes everything out; returns when it is
    /// written and flushed (or has failed).
    pub fn flush(&mut self) -> Result<()> {
        self.end_chunks()?;
        let (tx, rx) = mpsc::sync_channel(1);
        self.send(Job::Flush(tx))?;
        if rx.recv().is_err() {
            return Err(self.stopped());
        }
        self.check()
    }

    /// A Metadata record (after the chunks being built, which it ends).
    pub fn metadata(&mut self, name: &str, entries: &BTreeMap<String, String>) -> Result<()> {
        self.end_chunks()?;
        let bytes = record(op::METADATA, |b| {
            put_str(b, name.as_bytes());
            put_string_map(b, entries);
        });
        self.metadata_count += 1;
        self.send(Job::Records(
            bytes,
            Some(TopIndex::Metadata(name.to_string())),
        ))
    }

    /// An Attachment record (after the chunks being built, which it ends).
    pub fn attachment(
        &mut self,
        log_time: u64,
        create_time: u64,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<()> {
        self.end_chunks()?;
        let bytes = record(op::ATTACHMENT, |b| {
            let from = b.len();
            put_u64(b, log_time);
            put_u64(b, create_time);
            put_str(b, name.as_bytes());
            put_str(b, media_type.as_bytes());
            put_u64(b, data.len() as u64);
            b.extend_from_slice(data);
            let crc = crc32fast::hash(&b[from..]);
            put_u32(b, crc);
        });
        self.attachment_count += 1;
        self.send(Job::Records(
            bytes,
            Some(TopIndex::Attachment {
                log_time,
                create_time,
                data_size: data.len() as u64,
                name: name.to_string(),
                media_type: media_type.to_string(),
            }),
        ))
    }

    /// Ends the file (the last chunks, DataEnd, the summary, the footer),
    /// waits until it is written and flushed and hands back the output;
    /// the error of any write, the last ones on the writing thread too.
    pub fn finish(mut self) -> Result<W> {
        self.finish_inner()?;
        let w = self.join();
        self.check()?;
        w.ok_or_else(|| self.stopped())
    }

    /// Queues the end of the file and closes the queue.
    fn finish_inner(&mut self) -> Result<()> {
        if self.finished {
            return self.check();
        }
        self.finished = true;
        self.end_chunks()?;
        let mut counts = BTreeMap::new();
        for (id, lane) in self.lanes.iter().enumerate() {
            if let Some(l) = lane.filter(|l| l.messages > 0) {
                counts.insert(id as u16, l.messages);
            }
        }
        let (start, end) = self.bounds.unwrap_or((0, 0));
        let mut statistics = Vec::new();
        put_u64(&mut statistics, counts.values().sum());
        put_u16(&mut statistics, self.schemas.len() as u16);
        put_u32(&mut statistics, self.channels.len() as u32);
        put_u32(&mut statistics, self.attachment_count);
        put_u32(&mut statistics, self.metadata_count);
        // chunk_count: the writing thread knows it; it goes here.
        put_u32(&mut statistics, 0);
        put_u64(&mut statistics, start);
        put_u64(&mut statistics, end);
        put_u32(&mut statistics, (counts.len() * 10) as u32);
        for (id, n) in counts {
            put_u16(&mut statistics, id);
            put_u64(&mut statistics, n);
        }
        let parts = SummaryParts {
            schemas: self.schemas.values().cloned().collect(),
            channels: self.channels.values().cloned().collect(),
            statistics,
        };
        self.send(Job::Finish(Box::new(parts)))?;
        self.jobs = None;
        self.check()
    }

    /// Waits for the writing thread; its output, then the first failure.
    fn join(&mut self) -> Option<W> {
        self.jobs = None;
        let w = self.thread.take()?.join().ok();
        if w.is_none() {
            let _ = self.stopped();
        }
        w
    }
}

impl<W: Write + Send + 'static> Drop for McapWriter<W> {
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.finish_inner();
        }
        let _ = self.join();
    }
}

// ------------------------------------------------------------ the writing thread

/// The output as the writing thread has it: the position, the CRC of the
/// data section, the zstd context and the indexes gathered.
struct Out<W: Write> {
    w: W,
    pos: u64,
    crc: crc32fast::Hasher,
    zstd: Option<zstd::bulk::Compressor<'static>>,
    compressed: Vec<u8>,
    scratch: Vec<u8>,
    /// Encoded ChunkIndex, MetadataIndex and AttachmentIndex records.
    chunk_indexes: Vec<u8>,
    chunks: u32,
    metadata_indexes: Vec<u8>,
    attachment_indexes: Vec<u8>,
}

impl<W: Write> Out<W> {
    fn new(w: W) -> Self {
        Self {
            w,
            pos: 0,
            crc: crc32fast::Hasher::new(),
            zstd: None,
            compressed: Vec::new(),
            scratch: Vec::new(),
            chunk_indexes: Vec::new(),
            chunks: 0,
            metadata_indexes: Vec::new(),
            attachment_indexes: Vec::new(),
        }
    }

    /// Does the jobs in order until the queue closes. After the first
    /// failure (kept in `failure`) nothing more is written, but buffers are
    /// still sent back and flushes answered, so the caller never waits for
    /// ever.
    fn run(
        &mut self,
        jobs: Receiver<Job>,
        spare: &Sender<ChunkBuf>,
        failure: &OnceLock<String>,
        naming: &Naming,
    ) {
        let mut failed = false;
        for job in jobs {
            let done = match job {
                Job::Records(bytes, index) if !failed => self.records(&bytes, index),
                Job::Chunk(mut chunk) => {
                    let done = if failed {
                        Ok(())
                    } else {
                        self.chunk(&mut chunk)
                    };
                    chunk.reset();
                    let _ = spare.send(chunk);
                    done
                }
                Job::Flush(reply) => {
                    let done = if failed { Ok(()) } else { self.w.flush() };
                    if let Err(e) = &done {
                        let _ = failure.set(naming.text(&io_cause(e)));
                        failed = true;
                    }
                    let _ = reply.send(());
                    continue;
                }
                Job::Finish(parts) if !failed => self.finish(&parts),
                _ => Ok(()),
            };
            if let Err(e) = done {
                let _ = failure.set(naming.text(&io_cause(&e)));
                failed = true;
            }
        }
    }

    /// Bytes of the data section.
    fn write(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.w.write_all(bytes)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }

    fn records(&mut self, bytes: &[u8], index: Option<TopIndex>) -> io::Result<()> {
        let (offset, length) = (self.pos, bytes.len() as u64);
        self.write(bytes)?;
        match index {
            None => {}
            Some(TopIndex::Metadata(name)) => {
                let i = &mut self.metadata_indexes;
                let at = begin_record(i, op::METADATA_INDEX);
                put_u64(i, offset);
                put_u64(i, length);
                put_str(i, name.as_bytes());
                end_record(i, at);
            }
            Some(TopIndex::Attachment {
                log_time,
                create_time,
                data_size,
                name,
                media_type,
            }) => {
                let i = &mut self.attachment_indexes;
                let at = begin_record(i, op::ATTACHMENT_INDEX);
                put_u64(i, offset);
                put_u64(i, length);
                put_u64(i, log_time);
                put_u64(i, create_time);
                put_u64(i, data_size);
                put_str(i, name.as_bytes());
                put_str(i, media_type.as_bytes());
                end_record(i, at);
            }
        }
        Ok(())
    }

    /// One chunk: compressed, written with its message indexes, flushed.
    fn chunk(&mut self, chunk: &mut ChunkBuf) -> io::Result<()> {
        let records = &chunk.records;
        let uncompressed_crc = crc32fast::hash(records);
        self.compressed.clear();
        self.compressed
            .reserve(zstd::zstd_safe::compress_bound(records.len()));
        let zstd = match self.zstd.take() {
            Some(z) => z,
            None => zstd::bulk::Compressor::new(ZSTD_LEVEL)?,
        };
        let zstd = self.zstd.insert(zstd);
        zstd.compress_to_buffer(records.as_slice(), &mut self.compressed)?;
        let chunk_start = self.pos;
        let mut h = std::mem::take(&mut self.scratch);
        h.clear();
        let at = begin_record(&mut h, op::CHUNK);
        put_u64(&mut h, chunk.start_ns);
        put_u64(&mut h, chunk.end_ns);
        put_u64(&mut h, records.len() as u64);
        put_u32(&mut h, uncompressed_crc);
        put_str(&mut h, b"zstd");
        put_u64(&mut h, self.compressed.len() as u64);
        let len = (h.len() - at - 8 + self.compressed.len()) as u64;
        h[at..at + 8].copy_from_slice(&len.to_le_bytes());
        let compressed = std::mem::take(&mut self.compressed);
        let written = self.write(&h).and_then(|()| self.write(&compressed));
        self.compressed = compressed;
        written?;
        let chunk_length = self.pos - chunk_start;
        // The message indexes, by channel id.
        let index = &mut chunk.index[..chunk.used];
        index.sort_unstable_by_key(|(c, _)| *c);
        let indexes_start = self.pos;
        let mut offsets = Vec::with_capacity(index.len());
        for (channel, entries) in index.iter() {
            h.clear();
            let at = begin_record(&mut h, op::MESSAGE_INDEX);
            put_u16(&mut h, *channel);
            put_u32(&mut h, (entries.len() * 16) as u32);
            for &(t, o) in entries {
                put_u64(&mut h, t);
                put_u64(&mut h, o);
            }
            end_record(&mut h, at);
            offsets.push((*channel, self.pos));
            self.write(&h)?;
        }
        let i = &mut self.chunk_indexes;
        let at = begin_record(i, op::CHUNK_INDEX);
        put_u64(i, chunk.start_ns);
        put_u64(i, chunk.end_ns);
        put_u64(i, chunk_start);
        put_u64(i, chunk_length);
        put_u32(i, (offsets.len() * 10) as u32);
        for (channel, offset) in offsets {
            put_u16(i, channel);
            put_u64(i, offset);
        }
        put_u64(i, self.pos - indexes_start);
        put_str(i, b"zstd");
        put_u64(i, self.compressed.len() as u64);
        put_u64(i, records.len() as u64);
        end_record(i, at);
        self.chunks += 1;
        self.scratch = h;
        self.w.flush()
    }

    /// DataEnd, the summary section, the footer, the end magic; flushed.
    fn finish(&mut self, parts: &SummaryParts) -> io::Result<()> {
        let data_crc = self.crc.clone().finalize();
        let data_end = record(op::DATA_END, |b| put_u32(b, data_crc));
        self.write(&data_end)?;
        let summary_start = self.pos;
        let mut s = Vec::new();
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();
        let mut group = |s: &mut Vec<u8>, opcode: u8, bytes: &[&[u8]]| {
            let from = s.len();
            for b in bytes {
                s.extend_from_slice(b);
            }
            if s.len() > from {
                groups.push((opcode, summary_start + from as u64, (s.len() - from) as u64));
            }
        };
        let schemas: Vec<&[u8]> = parts.schemas.iter().map(Vec::as_slice).collect();
        group(&mut s, op::SCHEMA, &schemas);
        let channels: Vec<&[u8]> = parts.channels.iter().map(Vec::as_slice).collect();
        group(&mut s, op::CHANNEL, &channels);
        let mut statistics = parts.statistics.clone();
        // chunk_count: after message_count (8), schema_count (2),
        // channel_count, attachment_count, metadata_count (4 each).
        statistics[22..26].copy_from_slice(&self.chunks.to_le_bytes());
        let statistics = record(op::STATISTICS, |b| b.extend_from_slice(&statistics));
        group(&mut s, op::STATISTICS, &[&statistics]);
        group(&mut s, op::CHUNK_INDEX, &[&self.chunk_indexes]);
        group(&mut s, op::ATTACHMENT_INDEX, &[&self.attachment_indexes]);
        group(&mut s, op::METADATA_INDEX, &[&self.metadata_indexes]);
        let summary_offset_start = summary_start + s.len() as u64;
        for (opcode, start, length) in groups {
            let at = begin_record(&mut s, op::SUMMARY_OFFSET);
            s.push(opcode);
            put_u64(&mut s, start);
            put_u64(&mut s, length);
            end_record(&mut s, at);
        }
        // The summary's CRC covers the footer up to itself, its length too.
        s.push(op::FOOTER);
        put_u64(&mut s, 8 + 8 + 4);
        put_u64(&mut s, summary_start);
        put_u64(&mut s, summary_offset_start);
        let summary_crc = crc32fast::hash(&s);
        put_u32(&mut s, summary_crc);
        s.extend_from_slice(MAGIC);
        self.w.write_all(&s)?;
        self.pos += s.len() as u64;
        self.w.flush()
    }
}
