//! MCAP recordings: JSON messages with a JSON schema per topic (Foxglove reads
//! them), `log_time` in ns, and metadata records that make a recording
//! self-describing (rig file, software version, source, phases, seed, …).
//!
//! Topics: `/acc8r/sample` (raw, as decoded), `/knee`, `/reference`, `/truth`
//! (simulated rigs only). The writer flushes a chunk every second of data so a
//! killed process loses at most about a second; the reader recovers every
//! complete chunk of a file that has no footer (`--recover`).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use acc8r_proto::RawSample;
use anyhow::{anyhow, bail, Context, Result};
use drivers::{BoardTimeProvenance, SampleEvent};
use estimator::{PendulumState, N_CHANNELS};
use serde::{Deserialize, Serialize};

/// Topic of raw samples.
pub const TOPIC_SAMPLE: &str = "/acc8r/sample";
/// Topic of the per-sample knee estimate.
pub const TOPIC_KNEE: &str = "/knee";
/// Topic of the resolver reference.
pub const TOPIC_REFERENCE: &str = "/reference";
/// Topic of the simulated truth.
pub const TOPIC_TRUTH: &str = "/truth";
/// Topic of the board's STATUS heartbeats.
pub const TOPIC_STATUS: &str = "/acc8r/status";
/// Name of the metadata record describing the run.
pub const META_RUN: &str = "rig.run";
/// Name of the metadata record with the resolver zero offset used.
pub const META_RESOLVER_ZERO: &str = "rig.resolver_zero";
/// Name of the metadata record with the decode problems, one JSON entry per layer.
pub const META_DECODE: &str = "rig.decode";
/// Name of the metadata record with the end-of-run summary.
pub const META_SUMMARY: &str = "rig.summary";

/// `/acc8r/sample` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleMsg {
    /// Sequence number, unwrapped.
    pub seq: u64,
    /// Board time, µs, unwrapped.
    pub board_time_us: u64,
    /// ADC counts ch1..ch8.
    pub counts: [i16; N_CHANNELS],
    /// Resolver counts.
    pub resolver: u16,
    /// ICD UART flag bits.
    pub flags: u16,
    /// Host receive time, ns since the Unix epoch, when there is a host clock.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host_time_ns: Option<u64>,
    /// Where `board_time_us` came from (absent in recordings made before it
    /// was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub board_time: Option<BoardTimeProvenance>,
}

impl SampleMsg {
    /// From a raw sample.
    pub fn new(raw: &RawSample, host_time_ns: Option<u64>) -> Self {
        Self {
            seq: raw.seq,
            board_time_us: raw.board_time_us,
            counts: raw.counts,
            resolver: raw.resolver,
            flags: raw.flags,
            host_time_ns,
            board_time: None,
        }
    }

    /// From a source's sample event: the raw sample, its host time and where
    /// its board time came from.
    pub fn from_event(ev: &SampleEvent) -> Self {
        Self {
            board_time: Some(ev.board_time),
            ..Self::new(&ev.raw, ev.host_time_ns)
        }
    }

    /// Back to a raw sample.
    pub fn raw(&self) -> RawSample {
        RawSample {
            seq: self.seq,
            board_time_us: self.board_time_us,
            counts: self.counts,
            resolver: self.resolver,
            flags: self.flags,
        }
    }
}

/// `/knee` message: `psi` is null when the sample is invalid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KneeMsg {
    /// ψ, rad, or null when invalid.
    pub psi: Option<f64>,
    /// Whether ψ can be trusted.
    pub valid: bool,
    /// θ1 from the hip extrapolation, rad (null when invalid).
    pub theta1: Option<f64>,
    /// Why the sample is invalid.
    pub reason: Option<String>,
}

/// `/reference` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceMsg {
    /// Resolver knee angle with the zero offset applied, rad, or null.
    pub psi: Option<f64>,
    /// False on a resolver fault.
    pub valid: bool,
}

/// `/truth` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthMsg {
    /// θ1, rad.
    pub theta1: f64,
    /// θ2, rad.
    pub theta2: f64,
    /// ψ = θ2 − θ1, rad, wrapped.
    pub psi: f64,
    /// dθ1/dt, rad/s.
    pub omega1: f64,
    /// dθ2/dt, rad/s.
    pub omega2: f64,
}

impl From<&PendulumState> for TruthMsg {
    fn from(s: &PendulumState) -> Self {
        Self {
            theta1: s.theta1_rad,
            theta2: s.theta2_rad,
            psi: s.psi_rad(),
            omega1: s.omega1_radps,
            omega2: s.omega2_radps,
        }
    }
}

const SAMPLE_SCHEMA: &str = r#"{"type":"object","title":"acc8r.Sample","properties":{
"seq":{"type":"integer","description":"sequence number, unwrapped"},
"board_time_us":{"type":"integer","description":"board time of the sample, microseconds, unwrapped"},
"counts":{"type":"array","items":{"type":"integer"},"minItems":8,"maxItems":8,"description":"ADC counts ch1..ch8 (4096 LSB/g nominal)"},
"resolver":{"type":"integer","description":"resolver counts, 65536 per revolution"},
"flags":{"type":"integer","description":"bits 0-7 overrange ch1-ch8, bit 8 LOS, bit 9 DOS, bit 10 LOT"},
"host_time_ns":{"type":"integer","description":"host receive time, ns since the Unix epoch"},
"board_time":{"type":"string","enum":["native","measured","extrapolated"],"description":"where board_time_us came from: in the sample (UART), a CAN TIME frame for this seq, or extrapolated from the latest one"}},
"required":["seq","board_time_us","counts","resolver","flags"]}"#;
const KNEE_SCHEMA: &str = r#"{"type":"object","title":"rig.Knee","properties":{
"psi":{"type":["number","null"],"description":"knee angle, rad; null when invalid"},
"valid":{"type":"boolean"},
"theta1":{"type":["number","null"],"description":"upper bar angle from the hip extrapolation, rad"},
"reason":{"type":["string","null"],"description":"why the sample is invalid"}},
"required":["psi","valid"]}"#;
const REFERENCE_SCHEMA: &str = r#"{"type":"object","title":"rig.Reference","properties":{
"psi":{"type":["number","null"],"description":"resolver knee angle with zero offset, rad"},
"valid":{"type":"boolean","description":"false on a resolver fault"}},"required":["psi","valid"]}"#;
const STATUS_SCHEMA: &str = r#"{"type":"object","title":"acc8r.Status","properties":{
"fw_major":{"type":"integer"},"fw_minor":{"type":"integer"},
"fs_hz":{"type":"integer","description":"sample rate, Hz"},
"state":{"type":"integer","description":"0 init, 1 running, 2 fault"},
"error_count":{"type":"integer","description":"board error counter"}},
"required":["fw_major","fw_minor","fs_hz","state","error_count"]}"#;
const TRUTH_SCHEMA: &str = r#"{"type":"object","title":"rig.Truth","properties":{
"theta1":{"type":"number","description":"rad"},"theta2":{"type":"number","description":"rad"},
"psi":{"type":"number","description":"rad"},"omega1":{"type":"number","description":"rad/s"},
"omega2":{"type":"number","description":"rad/s"}},"required":["theta1","theta2","psi","omega1","omega2"]}"#;

/// Writes a recording.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: HashMap<&'static str, u16>,
    sequence: HashMap<u16, u32>,
    last_flush_ns: u64,
    path: String,
    buf: Vec<u8>,
}

impl<W: Write + Seek> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

/// Flush a chunk at least this often (data time).
const FLUSH_EVERY_NS: u64 = 1_000_000_000;

impl Recorder<BufWriter<File>> {
    /// Create a recording file.
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path)
            .with_context(|| format!("cannot create recording {}", path.display()))?;
        Self::new(BufWriter::new(file), &path.display().to_string())
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// A recorder on any seekable writer; `name` appears in errors.
    pub fn new(w: W, name: &str) -> Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // One thread: with worker threads every small write takes a lock,
            // which cost about 15 % of a candump replay's time (perf).
            .compression_threads(0)
            .chunk_size(Some(1 << 20))
            .profile("")
            .library(format!("rig {}", env!("CARGO_PKG_VERSION")))
            .create(w)
            .with_context(|| format!("cannot start MCAP file {name}"))?;
        let mut channels = HashMap::new();
        for (topic, title, schema) in [
            (TOPIC_SAMPLE, "acc8r.Sample", SAMPLE_SCHEMA),
            (TOPIC_KNEE, "rig.Knee", KNEE_SCHEMA),
            (TOPIC_REFERENCE, "rig.Reference", REFERENCE_SCHEMA),
            (TOPIC_TRUTH, "rig.Truth", TRUTH_SCHEMA),
            (TOPIC_STATUS, "acc8r.Status", STATUS_SCHEMA),
        ] {
            let schema_id = writer.add_schema(title, "jsonschema", schema.as_bytes())?;
            let id = writer.add_channel(schema_id, topic, "json", &BTreeMap::new())?;
            channels.insert(topic, id);
        }
        Ok(Self {
            writer,
            channels,
            sequence: HashMap::new(),
            last_flush_ns: 0,
            path: name.to_string(),
            buf: Vec::with_capacity(256),
        })
    }

    /// Write one message on a topic at `log_time_ns`.
    pub fn write<T: Serialize>(
        &mut self,
        topic: &'static str,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<()> {
        let channel_id = *self
            .channels
            .get(topic)
            .ok_or_else(|| anyhow!("unknown topic {topic}"))?;
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
        let seq = self.sequence.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .with_context(|| format!("cannot write to recording {}", self.path))?;
        if log_time_ns >= self.last_flush_ns + FLUSH_EVERY_NS {
            self.writer
                .flush()
                .with_context(|| format!("cannot flush recording {}", self.path))?;
            self.last_flush_ns = log_time_ns;
        }
        Ok(())
    }

    /// Write a metadata record.
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: entries,
            })
            .with_context(|| format!("cannot write metadata to {}", self.path))
    }

    /// Finish the file (summary, footer).
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .with_context(|| format!("cannot finish recording {}", self.path))?;
        Ok(())
    }
}

/// A recording read back.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Raw samples with their log times (ns), in file order.
    pub samples: Vec<(u64, SampleMsg)>,
    /// `/knee` messages.
    pub knee: Vec<(u64, KneeMsg)>,
    /// `/reference` messages.
    pub reference: Vec<(u64, ReferenceMsg)>,
    /// `/truth` messages.
    pub truth: Vec<(u64, TruthMsg)>,
    /// `/acc8r/status` messages.
    pub status: Vec<(u64, drivers::BoardStatus)>,
    /// Set when the file ended early; says where and what was recovered.
    pub truncated: Option<String>,
}

/// Read a recording. A file without a valid footer is an error unless
/// `recover` is set, in which case every complete record before the damage is
/// returned and [`Recording::truncated`] says so.
pub fn read_recording(path: &Path, recover: bool) -> Result<Recording> {
    let name = path.display().to_string();
    let buf = std::fs::read(path).with_context(|| format!("cannot read recording {name}"))?;
    read_recording_bytes(&buf, &name, recover)
}

/// [`read_recording`] on bytes in memory.
pub fn read_recording_bytes(buf: &[u8], name: &str, recover: bool) -> Result<Recording> {
    if buf.len() < mcap::MAGIC.len() || &buf[..mcap::MAGIC.len()] != mcap::MAGIC {
        bail!(
            "{name} is not an MCAP file (it does not start with the MCAP magic bytes; {} bytes)",
            buf.len()
        );
    }
    let complete = buf.len() >= 2 * mcap::MAGIC.len() && buf.ends_with(mcap::MAGIC);
    let options = if complete {
        enumset::EnumSet::empty()
    } else {
        mcap::read::Options::IgnoreEndMagic.into()
    };
    let reader = mcap::read::ChunkFlattener::new_with_options(buf, options)
        .with_context(|| format!("cannot read MCAP file {name}"))?;
    let mut rec = Recording::default();
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut n_messages = 0usize;
    let mut problem: Option<String> = None;
    for record in reader {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                problem = Some(format!("{e} after {n_messages} messages"));
                break;
            }
        };
        match record {
            mcap::records::Record::Channel(c) => {
                topics.insert(c.id, c.topic.clone());
            }
            mcap::records::Record::Metadata(m) => {
                rec.metadata.insert(m.name.clone(), m.metadata.clone());
            }
            mcap::records::Record::Message { header, data } => {
                n_messages += 1;
                let Some(topic) = topics.get(&header.channel_id) else {
                    bail!(
                        "{name}: message {n_messages} is on channel {} that was never declared",
                        header.channel_id
                    );
                };
                let t = header.log_time;
                let parse_err = |e: serde_json::Error| {
                    anyhow!("{name}: message {n_messages} on {topic} is not valid: {e}")
                };
                match topic.as_str() {
                    TOPIC_SAMPLE => rec
                        .samples
                        .push((t, serde_json::from_slice(&data).map_err(parse_err)?)),
                    TOPIC_KNEE => rec
                        .knee
                        .push((t, serde_json::from_slice(&data).map_err(parse_err)?)),
                    TOPIC_REFERENCE => rec
                        .reference
                        .push((t, serde_json::from_slice(&data).map_err(parse_err)?)),
                    TOPIC_TRUTH => rec
                        .truth
                        .push((t, serde_json::from_slice(&data).map_err(parse_err)?)),
                    TOPIC_STATUS => rec
                        .status
                        .push((t, serde_json::from_slice(&data).map_err(parse_err)?)),
                    _ => {}
                }
            }
            _ => {}
        }
    }
    if !complete && problem.is_none() {
        problem = Some(format!("no footer after {n_messages} messages"));
    }
    if let Some(p) = problem {
        let what = format!(
            "{name} is truncated or damaged ({p}; file is {} bytes): {} complete raw samples are recoverable",
            buf.len(),
            rec.samples.len()
        );
        if !recover {
            bail!("{what}; rerun with --recover to use them (exit code 4 marks the data as incomplete)");
        }
        rec.truncated = Some(what);
    }
    if !rec.metadata.contains_key(META_RUN) && rec.truncated.is_none() {
        bail!("{name} is an MCAP file but not a rig recording: it has no `{META_RUN}` metadata record");
    }
    Ok(rec)
}
