//! The run's events: one JSON object per line in `DIR/events.jsonl`,
//! appended, flushed and synced to disk per event (a run cut off by a power
//! loss or `kill -9` still says how far it got), the same object on the
//! recording's `/run/events` topic, and with `--json` on standard output.
//!
//! Every event has `n` (0, 1, …), `time` (UTC, ISO 8601 with ms), `run_s`
//! (board time on the run's clock, s; null before the first sample) and
//! `event`: `run_started`, `setup_started`, `setup_done`, `phase_started`,
//! `measurement`, `phase_ended`, `fault`, `stop`, `teardown_started`,
//! `teardown_done`, `run_ended`; the other keys depend on the event
//! (docs/sequencer.md).

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use anyhow::{anyhow, Result};
use serde_json::{Map, Value};

use crate::output;
use crate::recording::{ExtraTopic, Recorder};

/// Topic of the run's events in the recording.
pub const TOPIC_RUN_EVENTS: &str = "/run/events";

/// JSON schema of `/run/events`.
pub const RUN_EVENT_SCHEMA: &str = r#"{"type":"object","properties":{"n":{"type":"integer"},"time":{"type":"string"},"run_s":{"type":["number","null"]},"event":{"type":"string"}},"required":["n","time","event"]}"#;

/// The events journal.
#[derive(Debug)]
pub struct Journal {
    file: File,
    path: PathBuf,
    stdout: bool,
    n: u64,
    topic: Option<ExtraTopic>,
    /// The events written, for the run record.
    pub written: u64,
}

impl Journal {
    /// A new journal at `path` (which must not exist); with `stdout`, each
    /// event is also printed on standard output.
    pub fn create(path: &Path, stdout: bool) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .append(true)
            .create_new(true)
            .open(path)
            .map_err(|e| anyhow!("cannot create {}: {}", path.display(), output::io_cause(&e)))?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            stdout,
            n: 0,
            topic: None,
            written: 0,
        })
    }

    /// Also writes every later event on `rec`'s `/run/events`.
    pub fn attach(&mut self, rec: &mut Recorder<output::OutFile>) -> Result<()> {
        self.topic = Some(rec.add_topic(TOPIC_RUN_EVENTS, "rig.RunEvent", RUN_EVENT_SCHEMA)?);
        Ok(())
    }

    /// Writes event `name` with `fields`, at run time `run_s` (log time
    /// `log_ns` in the recording). The journal line is written and synced
    /// first; a recording that cannot take it is the caller's error.
    pub fn emit(
        &mut self,
        rec: Option<&mut Recorder<output::OutFile>>,
        name: &str,
        run_s: Option<f64>,
        log_ns: u64,
        fields: Value,
    ) -> Result<()> {
        let mut obj = Map::new();
        obj.insert("n".into(), Value::from(self.n));
        obj.insert("time".into(), Value::from(utc_iso8601(SystemTime::now())));
        obj.insert("run_s".into(), run_s.map_or(Value::Null, Value::from));
        obj.insert("event".into(), Value::from(name));
        if let Value::Object(extra) = fields {
            obj.extend(extra);
        }
        self.n += 1;
        let value = Value::Object(obj);
        let line = value.to_string() + "\n";
        self.file
            .write_all(line.as_bytes())
            .and_then(|()| self.file.flush())
            .and_then(|()| self.file.sync_data())
            .map_err(|e| {
                anyhow!(
                    "cannot write {}: {}",
                    self.path.display(),
                    output::io_cause(&e)
                )
            })?;
        self.written += 1;
        if self.stdout {
            output::print(&line)?;
        }
        if let (Some(rec), Some(topic)) = (rec, self.topic.as_mut()) {
            rec.write_on(topic, log_ns, &value)?;
        }
        Ok(())
    }
}

/// `t` as UTC ISO 8601 with milliseconds (shared with the JSON lines of
/// `rig record` and `rig validate`).
pub use crate::progress::utc_iso8601;

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn iso8601_by_known_dates() {
        let at = |s: u64, ms: u64| {
            utc_iso8601(SystemTime::UNIX_EPOCH + Duration::from_millis(s * 1000 + ms))
        };
        assert_eq!(at(0, 0), "1970-01-01T00:00:00.000Z");
        // 2000-02-29 12:34:56 UTC = 951827696 (a leap day in a century leap year).
        assert_eq!(at(951_827_696, 7), "2000-02-29T12:34:56.007Z");
        // 2026-12-16 00:00:00 UTC = 1797379200.
        assert_eq!(at(1_797_379_200, 999), "2026-12-16T00:00:00.999Z");
    }

    #[test]
    fn events_are_lines_of_json_with_increasing_n() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let mut j = Journal::create(&path, false).unwrap();
        j.emit(
            None,
            "run_started",
            None,
            0,
            serde_json::json!({"plan": "p"}),
        )
        .unwrap();
        j.emit(
            None,
            "stop",
            Some(1.5),
            0,
            serde_json::json!({"reason": "x"}),
        )
        .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["n"], 0);
        assert_eq!(lines[1]["n"], 1);
        assert_eq!(lines[1]["run_s"], 1.5);
        assert_eq!(lines[0]["plan"], "p");
        assert!(
            Journal::create(&path, false).is_err(),
            "an existing journal is never appended to"
        );
    }
}
