//! `mcap:FILE`: replay a recording's raw samples through the whole chain.
//!
//! The samples are yielded exactly as recorded on `/acc8r/sample` (with their
//! host receive times, when recorded), followed by [`SourceEvent::EndOfStream`].
//! The original run's phases are carried over, so a re-recording validates the
//! same way. As fast as the machine allows, or paced by board time with
//! `--realtime`.

use std::path::Path;
use std::time::Duration;

use drivers::{ErrorKind, SampleEvent, Source, SourceError, SourceEvent, SourceInfo};
use estimator::Phase;

use crate::pacing::Pacer;
use crate::recording::{read_recording, RunMeta, SampleMsg};

/// A replay of a recording.
#[derive(Debug)]
pub struct McapReplay {
    path: String,
    samples: Vec<SampleMsg>,
    next: usize,
    phases: Vec<Phase>,
    sample_rate_hz: Option<f64>,
    /// Paced by board time (`--realtime`).
    pacer: Option<Pacer>,
    original_source: Option<String>,
    rig_toml: Option<String>,
}

impl McapReplay {
    /// Open a recording. A truncated file is refused unless `recover`; a bad
    /// `rig.run` value is an error naming its key.
    pub fn open(path: &Path, realtime: bool, recover: bool) -> anyhow::Result<Self> {
        let name = path.display().to_string();
        let rec = read_recording(path, recover)?;
        let run = RunMeta::from_recording(&rec, &name)?;
        Ok(Self {
            path: name,
            samples: rec.samples.into_iter().map(|(_, m)| m).collect(),
            next: 0,
            phases: run.phases,
            sample_rate_hz: run.source_info.and_then(|i| i.sample_rate_hz),
            pacer: realtime.then(Pacer::new),
            original_source: run.source,
            rig_toml: run.rig_toml,
        })
    }
}

impl McapReplay {
    /// The rig file stored in the recording, if any.
    pub fn rig_toml(&self) -> Option<&str> {
        self.rig_toml.as_deref()
    }
}

impl Source for McapReplay {
    fn start(&mut self) -> Result<(), SourceError> {
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        let Some(msg) = self.samples.get(self.next) else {
            return Ok(Some(SourceEvent::EndOfStream));
        };
        if let Some(pacer) = &mut self.pacer {
            if !pacer.sleep_until(msg.board_time_us, timeout) {
                return Ok(None);
            }
        }
        self.next += 1;
        Ok(Some(SourceEvent::Sample(SampleEvent {
            raw: msg.raw(),
            host_time_ns: msg.host_time_ns,
            truth: None,
        })))
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        let mut details = vec![("samples".to_string(), self.samples.len().to_string())];
        if let Some(s) = &self.original_source {
            details.push(("original_source".into(), s.clone()));
        }
        SourceInfo {
            backend: "mcap".into(),
            spec: format!("mcap:{}", self.path),
            port: Some(self.path.clone()),
            firmware: None,
            sample_rate_hz: self.sample_rate_hz,
            phases: self.phases.clone(),
            details,
        }
    }

    fn send(&mut self, command: &drivers::Command) -> Result<(), SourceError> {
        Err(SourceError::new(
            ErrorKind::Unsupported,
            format!(
                "mcap:{} is a replay and takes no commands (asked: {command:?})",
                self.path
            ),
        ))
    }
}
