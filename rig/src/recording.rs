//! MCAP recordings: JSON messages with a JSON schema per topic (Foxglove reads
//! them), `log_time` in ns, and metadata records that make a recording
//! self-describing (rig file, software version, source, phases, seed, …).
//!
//! Topics: `/acc8r/sample` (raw, as decoded), `/knee`, `/reference`, `/truth`
//! (simulated rigs only), `/acc8r/status`; the [`Recorder`] writes each
//! through its own typed method. The `rig.run` record is a [`RunMeta`],
//! written and read in one place. The file is written by rig's own MCAP
//! writer ([`mcap_write`]: records appended to a chunk buffer, zstd and the
//! file writes on a second thread, the derived topics `/knee`,
//! `/reference`, `/truth` in chunks of their own). The header, channels and
//! `rig.run` are written out at once and the chunks end every second of
//! data, so a killed process loses at most about a second; the recording
//! sits on an [`OutFile`] (`OUT.partial` until finished, or a pipe,
//! streamed), and a write that fails names the file and the cause, the same
//! on every later call. Reading goes through [`crate::mcap_read`] (any byte stream, chunk
//! and data-section CRCs checked, no record over 32 MiB); with `--recover`
//! every intact chunk of a truncated or damaged file is used; `rig recover`
//! makes such a file whole. What the writer writes the reader takes: a
//! non-finite number is `null` in JSON and reads back as NaN (or absent),
//! and a `rig.run` that would not read back is refused before it is
//! written.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

use acc8r_proto::{BoardStatus, RawSample};
use anyhow::{anyhow, bail, Context, Result};
use drivers::{BoardTimeProvenance, SampleEvent, SourceInfo};
use estimator::{EstimatorConfig, KneeEstimate, PendulumState, Phase, N_CHANNELS};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

pub mod json;
pub mod mcap_write;

pub use crate::mcap_read::ReadOptions;
use crate::mcap_read::{read_mcap, Event, ReadReport};
use crate::output::OutFile;
use mcap_write::McapWriter;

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
/// Topic of decode problems, one message per problem as the decoder found it.
pub const TOPIC_PROBLEMS: &str = "/acc8r/problems";
/// Topic of the hip drive's feedback (MOTOR_FB).
pub const TOPIC_DRIVE_FEEDBACK: &str = "/drive/feedback";
/// Topic of the hip-drive commands this host sent (MOTOR_CMD).
pub const TOPIC_DRIVE_COMMAND: &str = "/drive/command";
/// Topic of the other link events: CAN TIME frames, commands seen on the
/// link, SLCAN adapter replies.
pub const TOPIC_LINK: &str = "/acc8r/link";
/// Name of the metadata record describing the run.
pub const META_RUN: &str = "rig.run";
/// Name of the metadata record with the resolver zero offset used.
pub const META_RESOLVER_ZERO: &str = "rig.resolver_zero";
/// Name of the metadata record with the decode problems, one JSON entry per layer.
pub const META_DECODE: &str = "rig.decode";
/// Name of the metadata record with the end-of-run summary.
pub const META_SUMMARY: &str = "rig.summary";

/// The `rig.run` metadata record: how a recording was made. Every key is
/// optional on reading (recordings of older versions lack some). Written by
/// [`Recorder::run_meta`], read by [`RunMeta::from_recording`]: plain text
/// keys as they are, the others as JSON (numbers as numbers).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RunMeta {
    /// `rig VERSION`.
    pub software: Option<String>,
    /// The command line.
    pub command: Option<String>,
    /// The `--source` spec.
    pub source: Option<String>,
    /// What the source said it is.
    pub source_info: Option<SourceInfo>,
    /// The rig file's text.
    pub rig_toml: Option<String>,
    /// Where the rig file came from.
    pub rig_origin: Option<String>,
    /// The board file's text (simulated sources given `--board`).
    pub board_toml: Option<String>,
    /// Seed of the simulation (simulated sources).
    pub seed: Option<u64>,
    /// `--duration`, s.
    pub duration_s: Option<f64>,
    /// The run's phases, as the source named them.
    pub phases: Vec<Phase>,
    /// The estimator's thresholds used.
    pub estimator_config: Option<EstimatorConfig>,
    /// How counts became m/s² and the reference its zero.
    pub calibration: Option<String>,
}

impl RunMeta {
    /// The keys stored as plain text, with their values.
    fn text_fields(&self) -> [(&'static str, &Option<String>); 7] {
        [
            ("software", &self.software),
            ("command", &self.command),
            ("source", &self.source),
            ("rig_toml", &self.rig_toml),
            ("rig_origin", &self.rig_origin),
            ("board_toml", &self.board_toml),
            ("calibration", &self.calibration),
        ]
    }

    /// The keys stored as JSON, with their values as written (field order
    /// kept; numbers as Rust prints them, which JSON reads back exactly).
    fn json_fields(&self) -> serde_json::Result<[(&'static str, Option<String>); 5]> {
        Ok([
            (
                "source_info",
                self.source_info
                    .as_ref()
                    .map(serde_json::to_string)
                    .transpose()?,
            ),
            ("seed", self.seed.map(|s| s.to_string())),
            // JSON has no NaN: a non-finite duration reads back as absent.
            (
                "duration_s",
                self.duration_s.map(|d| {
                    if d.is_finite() {
                        d.to_string()
                    } else {
                        "null".into()
                    }
                }),
            ),
            ("phases", Some(serde_json::to_string(&self.phases)?)),
            (
                "estimator_config",
                self.estimator_config
                    .as_ref()
                    .map(serde_json::to_string)
                    .transpose()?,
            ),
        ])
    }

    /// The metadata entries (absent values are left out). They are read
    /// back before they are written: a value the reader would refuse (a
    /// phase starting at NaN s) is an error here, naming its key, so no
    /// recording carries a `rig.run` its own reader refuses.
    pub fn to_metadata(&self) -> Result<BTreeMap<String, String>> {
        let text = self.text_fields().map(|(key, value)| (key, value.clone()));
        let entries: BTreeMap<String, String> = text
            .into_iter()
            .chain(self.json_fields()?)
            .filter_map(|(key, value)| Some((key.to_string(), value?)))
            .collect();
        Self::from_metadata(&entries, "the recording being written")?;
        Ok(entries)
    }

    /// Parses the entries of a `rig.run` record; a bad value is an error
    /// naming `origin` and the key. Unknown keys are ignored.
    pub fn from_metadata(entries: &BTreeMap<String, String>, origin: &str) -> Result<Self> {
        let none = Self::default();
        let text_keys = none.text_fields().map(|(key, _)| key);
        let json_keys = none.json_fields()?.map(|(key, _)| key);
        let mut fields = serde_json::Map::new();
        for (key, text) in entries {
            let value = if text_keys.contains(&key.as_str()) {
                Value::String(text.clone())
            } else if json_keys.contains(&key.as_str()) {
                serde_json::from_str(text).map_err(|e| {
                    anyhow!("{origin}: {META_RUN} key `{key}` is not valid JSON: {e}")
                })?
            } else {
                continue;
            };
            // Alone, so that a value of the wrong shape is named by its key.
            let alone = serde_json::Map::from_iter([(key.clone(), value.clone())]);
            serde_json::from_value::<RunMeta>(Value::Object(alone))
                .map_err(|e| anyhow!("{origin}: {META_RUN} key `{key}` is not valid: {e}"))?;
            fields.insert(key.clone(), value);
        }
        serde_json::from_value(Value::Object(fields))
            .map_err(|e| anyhow!("{origin}: {META_RUN} is not valid: {e}"))
    }

    /// The `rig.run` record of a recording read back; empty when it has none
    /// (a truncated file).
    pub fn from_recording(rec: &Recording, origin: &str) -> Result<Self> {
        match rec.metadata.get(META_RUN) {
            Some(entries) => Self::from_metadata(entries, origin),
            None => Ok(Self::default()),
        }
    }
}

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

/// `/truth` message. JSON has no NaN or infinity: a non-finite value is
/// written as `null` and read back as NaN, so what the recorder writes its
/// reader always takes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthMsg {
    /// θ1, rad.
    #[serde(deserialize_with = "nan_if_null")]
    pub theta1: f64,
    /// θ2, rad.
    #[serde(deserialize_with = "nan_if_null")]
    pub theta2: f64,
    /// ψ = θ2 − θ1, rad, wrapped.
    #[serde(deserialize_with = "nan_if_null")]
    pub psi: f64,
    /// dθ1/dt, rad/s.
    #[serde(deserialize_with = "nan_if_null")]
    pub omega1: f64,
    /// dθ2/dt, rad/s.
    #[serde(deserialize_with = "nan_if_null")]
    pub omega2: f64,
}

/// A number, or NaN for the `null` that JSON writes for a non-finite one.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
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

/// One decode problem on `/acc8r/problems`: which layer found it, what, how
/// much and where (in the layer's unit: byte offset, frame index or line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProblemMsg {
    /// Decoding layer: `uart`, `slcan`, `can`, `candump`, `link`.
    pub layer: String,
    /// Problem kind, e.g. `crc_mismatch`.
    pub kind: String,
    /// How much (occurrences, bytes or samples, per kind).
    pub count: u64,
    /// Position in the layer's stream.
    pub position: u64,
    /// What `position` counts: `byte`, `frame` or `line`.
    pub position_unit: String,
    /// Samples the layer had yielded before the problem.
    pub sample_index: u64,
    /// The whole problem in words, with the numbers behind it.
    pub text: String,
    /// Host receive time of the data that revealed it, ns since the epoch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host_time_ns: Option<u64>,
}

impl ProblemMsg {
    /// From a source's problem event.
    pub fn from_event(ev: &drivers::ProblemEvent) -> Self {
        let p = &ev.problem;
        Self {
            layer: ev.layer.name().to_string(),
            kind: p.kind.name().to_string(),
            count: p.count,
            position: p.at.offset,
            position_unit: format!("{:?}", ev.layer.position_unit()).to_lowercase(),
            sample_index: p.at.sample_index,
            text: p.to_string(),
            host_time_ns: ev.host_time_ns,
        }
    }
}

/// Hip-drive feedback on `/drive/feedback`, in SI units beside the wire values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveFeedbackMsg {
    /// Hip angle θ1, rad (`null` in JSON when not finite, read as NaN).
    #[serde(deserialize_with = "nan_if_null")]
    pub hip_angle_rad: f64,
    /// Hip angular velocity, rad/s (as `hip_angle_rad`).
    #[serde(deserialize_with = "nan_if_null")]
    pub hip_velocity_radps: f64,
    /// State bits: 0 enabled, 1 fault, 2 watchdog tripped.
    pub state: u8,
    /// The drive's counter (CAN only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counter: Option<u8>,
    /// Host receive time, ns since the epoch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host_time_ns: Option<u64>,
}

impl DriveFeedbackMsg {
    /// The message of a MOTOR_FB received at `host_time_ns`.
    pub fn new(feedback: &drivers::MotorFeedback, host_time_ns: Option<u64>) -> Self {
        Self {
            hip_angle_rad: feedback.hip_angle_rad(),
            hip_velocity_radps: feedback.hip_velocity_radps(),
            state: feedback.state,
            counter: feedback.counter,
            host_time_ns,
        }
    }
}

/// A hip-drive command this host sent, on `/drive/command`: the wire values
/// and the setpoint in SI units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveCommandMsg {
    /// `disabled`, `torque` or `position`.
    pub mode: acc8r_proto::MotorMode,
    /// The watchdog counter.
    pub counter: u8,
    /// The setpoint as sent: mN·m (torque) or µrad (position); 0 when disabled.
    pub setpoint: i32,
    /// The setpoint in SI units: N·m (torque) or rad of θ1 (position).
    pub setpoint_si: f64,
    /// Board time of the sample the command answered, µs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub board_time_us: Option<u64>,
}

impl DriveCommandMsg {
    /// The message for `command`, sent after the sample of `board_time_us`.
    pub fn new(command: &acc8r_proto::MotorCommand, board_time_us: Option<u64>) -> Self {
        let scale = match command.mode {
            acc8r_proto::MotorMode::Disabled => 0.0,
            acc8r_proto::MotorMode::Torque => 1e-3,
            acc8r_proto::MotorMode::Position => 1e-6,
        };
        Self {
            mode: command.mode,
            counter: command.counter,
            setpoint: command.setpoint,
            setpoint_si: f64::from(command.setpoint) * scale,
            board_time_us,
        }
    }
}

/// A link event on `/acc8r/link` that is neither a sample, a STATUS, a
/// problem nor drive feedback: `kind` is `board_time` (a CAN TIME frame:
/// `seq`, `board_time_us`), `command` or `motor_command` (seen on the link:
/// `text`), or `adapter_reply` (an SLCAN line: `text`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkMsg {
    /// What happened.
    pub kind: String,
    /// Sequence number (board_time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// Board time, µs (board_time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub board_time_us: Option<u64>,
    /// The command or the adapter's line.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    /// Host receive time, ns since the epoch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host_time_ns: Option<u64>,
}

impl LinkMsg {
    fn new(kind: &str, host_time_ns: Option<u64>) -> Self {
        Self {
            kind: kind.to_string(),
            seq: None,
            board_time_us: None,
            text: None,
            host_time_ns,
        }
    }

    /// A CAN TIME frame: the board time of sample `seq`.
    pub fn board_time(seq: u64, board_time_us: u64, host_time_ns: Option<u64>) -> Self {
        Self {
            seq: Some(seq),
            board_time_us: Some(board_time_us),
            ..Self::new("board_time", host_time_ns)
        }
    }

    /// A command, drive command or adapter line, as text.
    pub fn text(kind: &str, text: String, host_time_ns: Option<u64>) -> Self {
        Self {
            text: Some(text),
            ..Self::new(kind, host_time_ns)
        }
    }
}

const PROBLEM_SCHEMA: &str = r#"{"type":"object","title":"acc8r.Problem","properties":{
"layer":{"type":"string","description":"decoding layer: uart, slcan, can, candump, link"},
"kind":{"type":"string","description":"problem kind, e.g. crc_mismatch"},
"count":{"type":"integer","description":"occurrences, bytes or samples, per kind"},
"position":{"type":"integer","description":"where, in position_unit"},
"position_unit":{"type":"string","enum":["byte","frame","line"]},
"sample_index":{"type":"integer","description":"samples yielded before the problem"},
"text":{"type":"string"},
"host_time_ns":{"type":"integer","description":"host receive time, ns since the Unix epoch"}},
"required":["layer","kind","count","position","position_unit","sample_index","text"]}"#;
const DRIVE_FEEDBACK_SCHEMA: &str = r#"{"type":"object","title":"drive.Feedback","properties":{
"hip_angle_rad":{"type":["number","null"]},"hip_velocity_radps":{"type":["number","null"]},
"state":{"type":"integer","description":"bit 0 enabled, bit 1 fault, bit 2 watchdog tripped"},
"counter":{"type":"integer"},"host_time_ns":{"type":"integer"}},
"required":["hip_angle_rad","hip_velocity_radps","state"]}"#;
const DRIVE_COMMAND_SCHEMA: &str = r#"{"type":"object","title":"drive.Command","properties":{
"mode":{"type":"string","enum":["disabled","torque","position"]},
"counter":{"type":"integer","description":"watchdog counter, incremented with every command"},
"setpoint":{"type":"integer","description":"as sent: mN*m (torque) or urad (position)"},
"setpoint_si":{"type":"number","description":"N*m (torque) or rad of theta1 (position)"},
"board_time_us":{"type":"integer","description":"board time of the sample the command answered"}},
"required":["mode","counter","setpoint","setpoint_si"]}"#;
const LINK_SCHEMA: &str = r#"{"type":"object","title":"acc8r.Link","properties":{
"kind":{"type":"string","enum":["board_time","command","motor_command","adapter_reply"]},
"seq":{"type":"integer"},"board_time_us":{"type":"integer"},"text":{"type":"string"},
"host_time_ns":{"type":"integer"}},"required":["kind"]}"#;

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
"theta1":{"type":["number","null"],"description":"rad; null when not finite"},"theta2":{"type":["number","null"],"description":"rad"},
"psi":{"type":["number","null"],"description":"rad"},"omega1":{"type":["number","null"],"description":"rad/s"},
"omega2":{"type":["number","null"],"description":"rad/s"}},"required":["theta1","theta2","psi","omega1","omega2"]}"#;

/// An MCAP channel: its id and the sequence number of its last message.
#[derive(Debug, Clone, Copy, Default)]
struct Channel {
    id: u16,
    sequence: u32,
}

/// A topic added to a recording beyond the standard ones ([`Recorder::add_topic`]).
#[derive(Debug)]
pub struct ExtraTopic(Channel);

/// The recording's channels, one per topic.
#[derive(Debug, Clone, Copy, Default)]
struct Channels {
    sample: Channel,
    knee: Channel,
    reference: Channel,
    truth: Channel,
    status: Channel,
    problems: Channel,
    drive_feedback: Channel,
    drive_command: Channel,
    link: Channel,
}

/// Writes a recording: one typed method per topic, through rig's own MCAP
/// writer ([`mcap_write`]: records appended to a chunk buffer, compression
/// and file writes on a second thread, `/knee`, `/reference` and `/truth`
/// in chunks of their own). Usually on an [`OutFile`]
/// ([`Recorder::create`], [`Recorder::create_partial`]); a write that fails
/// names the file and the cause (`no space left on device`), and every
/// later write gives the same error.
pub struct Recorder<W: Write + Send + 'static> {
    writer: McapWriter<W>,
    channels: Channels,
    /// The next schema and channel id.
    next_id: u16,
    /// Data time of the last chunk boundary, ns.
    last_flush_ns: u64,
    /// Where an invalid estimate's reason is formatted.
    scratch: String,
}

impl<W: Write + Send + 'static> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("writer", &self.writer)
            .finish_non_exhaustive()
    }
}

/// End the chunks at least this often (data time): each is written and
/// flushed out by the writing thread, so a killed process loses about this
/// much.
pub const FLUSH_EVERY_NS: u64 = 1_000_000_000;

/// The `library` of the MCAP header rig writes.
pub(crate) fn library() -> String {
    format!("rig {}", env!("CARGO_PKG_VERSION"))
}

impl Recorder<OutFile> {
    /// A recording at `path`, written under a temporary name and renamed
    /// into place by [`finish`](Self::finish).
    pub fn create(path: &Path) -> Result<Self> {
        Self::on(OutFile::temp(path)?)
    }

    /// A recording at `path`, written as `path.partial` and renamed by
    /// [`finish`](Self::finish); a recording cut short stays `.partial`.
    /// Written straight to a device or a pipe (streamed: nothing is ever
    /// sought).
    pub fn create_partial(path: &Path) -> Result<Self> {
        Self::on(OutFile::partial(path)?)
    }

    /// A recording on an output file.
    pub fn on(out: OutFile) -> Result<Self> {
        let name = out.describe();
        Self::new(out, &name)
    }

    /// Finishes the file (summary, footer), writes it out and gives it its
    /// name (a `.partial` or temporary is renamed).
    pub fn finish(self) -> Result<()> {
        self.finish_into_inner()?.commit()
    }

    /// Finishes the file and throws it away (a recording that holds no
    /// sample): the `.partial` or temporary is removed and an existing file
    /// of the name is left as it was.
    pub fn discard(self) -> Result<()> {
        self.finish_into_inner()?.discard();
        Ok(())
    }
}

impl<W: Write + Send + 'static> Recorder<W> {
    /// A recorder on any writer (a file, a pipe, memory; never sought);
    /// `name` appears in errors.
    pub fn new(w: W, name: &str) -> Result<Self> {
        let naming = mcap_write::Naming {
            what: format!("recording {name}"),
            after: String::new(),
        };
        let writer = McapWriter::new(w, mcap_write::Options::new("", &library()), naming)?;
        let mut rec = Self {
            writer,
            channels: Channels::default(),
            next_id: 1,
            last_flush_ns: 0,
            scratch: String::new(),
        };
        rec.channels = Channels {
            sample: rec.channel(TOPIC_SAMPLE, "acc8r.Sample", SAMPLE_SCHEMA)?,
            knee: rec.channel(TOPIC_KNEE, "rig.Knee", KNEE_SCHEMA)?,
            reference: rec.channel(TOPIC_REFERENCE, "rig.Reference", REFERENCE_SCHEMA)?,
            truth: rec.channel(TOPIC_TRUTH, "rig.Truth", TRUTH_SCHEMA)?,
            status: rec.channel(TOPIC_STATUS, "acc8r.Status", STATUS_SCHEMA)?,
            problems: rec.channel(TOPIC_PROBLEMS, "acc8r.Problem", PROBLEM_SCHEMA)?,
            drive_feedback: rec.channel(
                TOPIC_DRIVE_FEEDBACK,
                "drive.Feedback",
                DRIVE_FEEDBACK_SCHEMA,
            )?,
            drive_command: rec.channel(
                TOPIC_DRIVE_COMMAND,
                "drive.Command",
                DRIVE_COMMAND_SCHEMA,
            )?,
            link: rec.channel(TOPIC_LINK, "acc8r.Link", LINK_SCHEMA)?,
        };
        Ok(rec)
    }

    /// A new JSON channel on `topic` with its own JSON schema titled `title`.
    fn channel(&mut self, topic: &str, title: &str, schema: &str) -> Result<Channel> {
        let id = self.next_id;
        self.next_id = id
            .checked_add(1)
            .ok_or_else(|| anyhow!("too many topics in one recording"))?;
        self.writer
            .add_schema(id, title, "jsonschema", schema.as_bytes())?;
        self.writer
            .add_channel(id, id, topic, "json", &BTreeMap::new())?;
        Ok(Channel { id, sequence: 0 })
    }

    /// The error of the first failed write, if one failed: nothing more can
    /// be written (the file holds what was complete before it).
    pub fn failed(&self) -> Option<&str> {
        self.writer.failed()
    }

    /// A raw sample on `/acc8r/sample`, at `log_time_ns`.
    pub fn write_sample(&mut self, log_time_ns: u64, msg: &SampleMsg) -> Result<()> {
        self.put_with(|c| &mut c.sample, log_time_ns, json::writer(msg))
    }

    /// A knee estimate on `/knee`.
    pub fn write_knee(&mut self, log_time_ns: u64, msg: &KneeMsg) -> Result<()> {
        self.put_with(|c| &mut c.knee, log_time_ns, json::writer(msg))
    }

    /// A reference angle on `/reference`.
    pub fn write_reference(&mut self, log_time_ns: u64, msg: &ReferenceMsg) -> Result<()> {
        self.put_with(|c| &mut c.reference, log_time_ns, json::writer(msg))
    }

    /// The simulated truth on `/truth`.
    pub fn write_truth(&mut self, log_time_ns: u64, msg: &TruthMsg) -> Result<()> {
        self.put_with(|c| &mut c.truth, log_time_ns, json::writer(msg))
    }

    /// A board STATUS on `/acc8r/status`.
    pub fn write_status(&mut self, log_time_ns: u64, msg: &BoardStatus) -> Result<()> {
        self.put_with(|c| &mut c.status, log_time_ns, json::writer(msg))
    }

    /// A decode problem on `/acc8r/problems`.
    pub fn write_problem(&mut self, log_time_ns: u64, msg: &ProblemMsg) -> Result<()> {
        self.put(|c| &mut c.problems, log_time_ns, msg)
    }

    /// Hip-drive feedback on `/drive/feedback`.
    pub fn write_drive_feedback(&mut self, log_time_ns: u64, msg: &DriveFeedbackMsg) -> Result<()> {
        self.put(|c| &mut c.drive_feedback, log_time_ns, msg)
    }

    /// A hip-drive command this host sent, on `/drive/command`.
    pub fn write_drive_command(&mut self, log_time_ns: u64, msg: &DriveCommandMsg) -> Result<()> {
        self.put(|c| &mut c.drive_command, log_time_ns, msg)
    }

    /// A link event on `/acc8r/link`.
    pub fn write_link(&mut self, log_time_ns: u64, msg: &LinkMsg) -> Result<()> {
        self.put(|c| &mut c.link, log_time_ns, msg)
    }

    /// The `/knee` message of `estimate` (the bytes of its [`KneeMsg`]),
    /// without building the message: its reason is formatted into a buffer
    /// the recorder keeps.
    pub fn write_knee_estimate(&mut self, log_time_ns: u64, estimate: &KneeEstimate) -> Result<()> {
        self.put_with(
            |c| &mut c.knee,
            log_time_ns,
            |buf, scratch| {
                json::write_knee_estimate(estimate, scratch, buf);
                Ok(())
            },
        )
    }

    fn put<T: Serialize>(
        &mut self,
        channel: fn(&mut Channels) -> &mut Channel,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<()> {
        self.put_with(channel, log_time_ns, |buf, _| {
            serde_json::to_writer(buf, msg)
        })
    }

    /// The next message on `channel`, its JSON written straight into the
    /// chunk's buffer by `write` (given the reason scratch space).
    fn put_with(
        &mut self,
        channel: fn(&mut Channels) -> &mut Channel,
        log_time_ns: u64,
        write: impl FnOnce(&mut Vec<u8>, &mut String) -> serde_json::Result<()>,
    ) -> Result<()> {
        let channel = channel(&mut self.channels);
        channel.sequence = channel.sequence.wrapping_add(1);
        let (id, sequence) = (channel.id, channel.sequence);
        self.message(id, sequence, log_time_ns, write)
    }

    /// Writes a message; before it, at a second of data time since the
    /// last boundary, the chunks of both groups end (at the same time, so
    /// a sample and its derived messages fall on the same side).
    fn message(
        &mut self,
        id: u16,
        sequence: u32,
        log_time_ns: u64,
        write: impl FnOnce(&mut Vec<u8>, &mut String) -> serde_json::Result<()>,
    ) -> Result<()> {
        if log_time_ns >= self.last_flush_ns.saturating_add(FLUSH_EVERY_NS) {
            self.writer.end_chunks()?;
            self.last_flush_ns = log_time_ns;
        }
        let scratch = &mut self.scratch;
        self.writer
            .message_with(id, sequence, log_time_ns, log_time_ns, |buf| {
                write(buf, scratch)
            })
    }

    /// A topic beyond the standard ones (a JSON schema titled `title`),
    /// written with [`write_on`](Self::write_on); e.g. `rig run`'s `/run/events`.
    pub fn add_topic(&mut self, topic: &str, title: &str, schema: &str) -> Result<ExtraTopic> {
        Ok(ExtraTopic(self.channel(topic, title, schema)?))
    }

    /// A message on a topic of [`add_topic`](Self::add_topic).
    pub fn write_on<T: Serialize>(
        &mut self,
        topic: &mut ExtraTopic,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<()> {
        topic.0.sequence = topic.0.sequence.wrapping_add(1);
        self.message(topic.0.id, topic.0.sequence, log_time_ns, |buf, _| {
            serde_json::to_writer(buf, msg)
        })
    }

    /// Ends the chunks being built and writes everything out; returns when
    /// it is written: what was recorded so far survives the process being
    /// killed.
    pub fn flush(&mut self) -> Result<()> {
        self.writer.flush()
    }

    /// The `rig.run` record, written out at once (with the channels before
    /// it), so a recording killed at any later moment says how it was made.
    pub fn run_meta(&mut self, meta: &RunMeta) -> Result<()> {
        self.metadata(META_RUN, meta.to_metadata()?)?;
        self.flush()
    }

    /// Write a metadata record (after the chunks being built, which it ends).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        self.writer.metadata(name, &entries)
    }

    /// Finishes the file (summary, footer) and hands back the writer, its
    /// bytes written and flushed.
    pub fn finish_into_inner(self) -> Result<W> {
        self.writer.finish()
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
    pub status: Vec<(u64, BoardStatus)>,
    /// `/acc8r/problems` messages.
    pub problems: Vec<(u64, ProblemMsg)>,
    /// `/drive/feedback` messages.
    pub drive_feedback: Vec<(u64, DriveFeedbackMsg)>,
    /// `/drive/command` messages.
    pub drive_command: Vec<(u64, DriveCommandMsg)>,
    /// `/acc8r/link` messages.
    pub link: Vec<(u64, LinkMsg)>,
    /// Set when the file ended early; says where and what was recovered.
    pub truncated: Option<String>,
}

/// Read a recording. A file without a valid footer, or with a damaged
/// chunk, is an error unless `recover` is set, in which case every intact
/// record is returned and [`Recording::truncated`] says what was lost. The
/// refusal advises `--recover` (for commands that have it).
pub fn read_recording(path: &Path, recover: bool) -> Result<Recording> {
    read_recording_with(
        path,
        ReadOptions {
            recover,
            offers_recover: true,
        },
    )
}

/// [`read_recording`] with every reading option.
pub fn read_recording_with(path: &Path, options: ReadOptions) -> Result<Recording> {
    let name = path.display().to_string();
    let file = File::open(path).with_context(|| format!("cannot read recording {name}"))?;
    read_recording_from(
        std::io::BufReader::with_capacity(1 << 16, file),
        &name,
        options,
    )
}

/// [`read_recording`] on bytes in memory.
pub fn read_recording_bytes(buf: &[u8], name: &str, recover: bool) -> Result<Recording> {
    read_recording_from(
        buf,
        name,
        ReadOptions {
            recover,
            offers_recover: true,
        },
    )
}

/// A recording from any byte stream (a file, a pipe), every topic kept.
pub fn read_recording_from(
    input: impl Read,
    name: &str,
    options: ReadOptions,
) -> Result<Recording> {
    let mut rec = Recording::default();
    let report = read_mcap(input, name, options, |event| {
        match event {
            Event::Metadata { name, entries } => {
                rec.metadata.insert(name.to_string(), entries.clone());
            }
            Event::Message {
                topic,
                log_time_ns: t,
                data,
                number,
                ..
            } => {
                let bad = |e| anyhow!("{name}: message {number} on {topic} is not valid: {e}");
                match topic {
                    TOPIC_SAMPLE => rec.samples.push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_KNEE => rec.knee.push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_REFERENCE => rec.reference.push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_TRUTH => rec.truth.push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_STATUS => rec.status.push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_PROBLEMS => rec.problems.push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_DRIVE_FEEDBACK => rec
                        .drive_feedback
                        .push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_LINK => rec.link.push((t, parse_message(data).map_err(bad)?)),
                    TOPIC_DRIVE_COMMAND => rec
                        .drive_command
                        .push((t, parse_message(data).map_err(bad)?)),
                    _ => {}
                }
            }
        }
        Ok(())
    })?;
    let problems = report.problems();
    if !problems.is_empty() {
        rec.truncated = Some(incomplete_text(name, &report));
    }
    check_is_rig_recording(name, &report)?;
    Ok(rec)
}

/// One message's JSON payload, at most [`MAX_MESSAGE_BYTES`].
pub fn parse_message<T: DeserializeOwned>(data: &[u8]) -> Result<T> {
    if data.len() > MAX_MESSAGE_BYTES {
        bail!(
            "{} bytes, more than the {} KiB a message may have",
            data.len(),
            MAX_MESSAGE_BYTES >> 10
        );
    }
    Ok(serde_json::from_slice(data)?)
}

/// Longest JSON message accepted, bytes (a sample is about 200).
pub const MAX_MESSAGE_BYTES: usize = 64 << 10;

/// What a recording read with `--recover` lacks, in words.
pub fn incomplete_text(name: &str, report: &ReadReport) -> String {
    format!(
        "{name} is incomplete ({}; file is {} bytes): {} complete raw samples recovered",
        report.problems().join("; "),
        report.bytes,
        report.count(TOPIC_SAMPLE)
    )
}

/// A complete MCAP file without a `rig.run` record is not a rig recording.
pub fn check_is_rig_recording(name: &str, report: &ReadReport) -> Result<()> {
    if !report.metadata_names.contains(META_RUN) && report.problems().is_empty() {
        bail!("{name} is an MCAP file but not a rig recording: it has no `{META_RUN}` metadata record");
    }
    Ok(())
}

/// One record of a recording read as a stream ([`stream_recording`]).
#[derive(Debug)]
pub enum Streamed<'a> {
    /// A metadata record (`rig.run` comes first in files rig writes).
    Metadata(&'a str, &'a BTreeMap<String, String>),
    /// A raw sample with its log time, ns.
    Sample(u64, SampleMsg),
    /// A decode problem.
    Problem(u64, ProblemMsg),
    /// A board STATUS.
    Status(u64, BoardStatus),
}

/// What [`stream_recording`] found about the file itself.
#[derive(Debug, Clone, Default)]
pub struct StreamEnd {
    /// Messages read (all topics).
    pub messages: u64,
    /// Set when the file ended early (with `recover`); says where.
    pub truncated: Option<String>,
    /// The file had a `rig.run` record.
    pub has_run_meta: bool,
}

/// Reads a recording from `reader` as a stream, in bounded memory (one
/// MCAP chunk at a time, about 1 MiB for the files rig writes), handing
/// each metadata record, raw sample, problem and STATUS to `each` in file
/// order (other topics are skipped unparsed). A file that ends early is an
/// error naming it and the samples seen unless `recover` (then
/// [`StreamEnd::truncated`] says so); a message that is not valid JSON is an
/// error naming it, its topic and its index.
pub fn stream_recording(
    mut reader: impl std::io::Read,
    name: &str,
    recover: bool,
    mut each: impl FnMut(Streamed<'_>) -> Result<()>,
) -> Result<StreamEnd> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader};
    let mut lr = LinearReader::new();
    let mut topics: std::collections::HashMap<u16, String> = std::collections::HashMap::new();
    let mut end = StreamEnd::default();
    let mut samples = 0u64;
    let mut bytes = 0u64;
    let mut problem: Option<String> = None;
    while let Some(event) = lr.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                problem = Some(format!("{e} after {} messages", end.messages));
                break;
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = reader
                    .read(lr.insert(need.max(1 << 16)))
                    .with_context(|| format!("cannot read recording {name}"))?;
                bytes += n as u64;
                lr.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => {
                        problem = Some(format!("{e} after {} messages", end.messages));
                        break;
                    }
                };
                match record {
                    mcap::records::Record::Channel(c) => {
                        topics.insert(c.id, c.topic.to_string());
                    }
                    mcap::records::Record::Metadata(m) => {
                        end.has_run_meta |= m.name == META_RUN;
                        each(Streamed::Metadata(&m.name, &m.metadata))?;
                    }
                    mcap::records::Record::Message { header, data } => {
                        end.messages += 1;
                        let index = end.messages;
                        let Some(topic) = topics.get(&header.channel_id) else {
                            bail!(
                                "{name}: message {index} is on channel {} that was never declared",
                                header.channel_id
                            );
                        };
                        let t = header.log_time;
                        let bad = |e: serde_json::Error| {
                            anyhow!("{name}: message {index} on {topic} is not valid: {e}")
                        };
                        match topic.as_str() {
                            TOPIC_SAMPLE => {
                                samples += 1;
                                each(Streamed::Sample(
                                    t,
                                    serde_json::from_slice(&data).map_err(bad)?,
                                ))?
                            }
                            TOPIC_PROBLEMS => each(Streamed::Problem(
                                t,
                                serde_json::from_slice(&data).map_err(bad)?,
                            ))?,
                            TOPIC_STATUS => each(Streamed::Status(
                                t,
                                serde_json::from_slice(&data).map_err(bad)?,
                            ))?,
                            _ => {}
                        }
                    }
                    _ => {}
                }
            }
        }
    }
    if let Some(p) = problem {
        let what = format!(
            "{name} is truncated or damaged ({p}; {bytes} bytes read): {samples} complete raw samples were read"
        );
        if !recover {
            bail!("{what}; rerun with --recover to use them (exit code 4 marks the data as incomplete)");
        }
        end.truncated = Some(what);
    }
    if !end.has_run_meta && end.truncated.is_none() {
        bail!("{name} is an MCAP file but not a rig recording: it has no `{META_RUN}` metadata record");
    }
    Ok(end)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn meta() -> RunMeta {
        RunMeta {
            software: Some("rig 0.1.0".into()),
            command: Some("rig record --source mock:forced".into()),
            source: Some("mock:forced".into()),
            source_info: Some(SourceInfo {
                backend: "mock".into(),
                sample_rate_hz: Some(500.0),
                ..SourceInfo::default()
            }),
            rig_toml: Some(crate::config::NOMINAL_RIG_TOML.into()),
            rig_origin: Some("nominal rig".into()),
            board_toml: None,
            seed: Some(7),
            duration_s: Some(20.0),
            phases: vec![Phase {
                name: "rest".into(),
                start_s: 0.0,
                end_s: Some(2.0),
            }],
            estimator_config: Some(EstimatorConfig::default()),
            calibration: Some("nominal".into()),
        }
    }

    #[test]
    fn run_meta_round_trips_in_the_recorded_format() {
        let m = meta();
        let entries = m.to_metadata().unwrap();
        // Text as it is, numbers as Rust prints them, absent values left out.
        assert_eq!(entries["source"], "mock:forced");
        assert_eq!(entries["seed"], "7");
        assert_eq!(entries["duration_s"], "20");
        assert!(entries["phases"].starts_with(r#"[{"name":"rest""#));
        assert!(!entries.contains_key("board_toml"));
        assert_eq!(RunMeta::from_metadata(&entries, "r.mcap").unwrap(), m);
        // Recordings of older versions lack keys; unknown keys are ignored.
        let mut sparse = BTreeMap::new();
        sparse.insert("rig_toml".to_string(), "x".to_string());
        sparse.insert("operator".to_string(), "not json".to_string());
        let back = RunMeta::from_metadata(&sparse, "r.mcap").unwrap();
        assert_eq!(back.rig_toml.as_deref(), Some("x"));
        assert!(back.phases.is_empty() && back.seed.is_none());
    }

    #[test]
    fn a_bad_run_meta_value_is_an_error_naming_the_key() {
        let entries = meta().to_metadata().unwrap();
        for (key, bad) in [
            ("phases", "[{"),
            ("phases", r#"[{"name": 3}]"#),
            ("seed", "-1"),
            ("seed", r#""seven""#),
            ("duration_s", "twenty"),
            ("source_info", "[]"),
            ("estimator_config", r#"{"min_specific_force_mps2": "x"}"#),
        ] {
            let mut e = entries.clone();
            e.insert(key.into(), bad.into());
            let err = RunMeta::from_metadata(&e, "r.mcap")
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("r.mcap") && err.contains(&format!("key `{key}`")),
                "{key} = {bad}: {err}"
            );
        }
    }
}
