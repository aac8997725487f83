//! `mcap:FILE`: replay a recording's raw samples through the whole chain.
//!
//! The samples are yielded exactly as recorded on `/acc8r/sample` (with their
//! host receive times, when recorded, and where their board time came from),
//! followed by [`SourceEvent::EndOfStream`] on every later call. A recording
//! made before the board-time provenance was recorded says
//! [`BoardTimeProvenance::Native`] for a UART or simulated source and
//! [`BoardTimeProvenance::Extrapolated`] (the claim a CAN sample can always
//! make) for a CAN one. The original run's phases are carried over, so a
//! re-recording validates the same way. As fast as the machine allows, or
//! paced by board time with `--realtime` ([`Pacer`]). It decodes nothing and
//! takes no commands; each [`Source::start`] replays from the beginning.

use std::path::Path;
use std::time::Duration;

use drivers::clock::Pacer;
use drivers::{BoardTimeProvenance, SampleEvent, Source, SourceError, SourceEvent, SourceInfo};
use estimator::Phase;

use crate::recording::{read_recording_with, ReadOptions, RunMeta, SampleMsg};

/// A replay of a recording.
#[derive(Debug)]
pub struct McapReplay {
    path: String,
    samples: Vec<SampleMsg>,
    next: usize,
    phases: Vec<Phase>,
    sample_rate_hz: Option<f64>,
    started: bool,
    pacer: Option<Pacer>,
    /// Board-time provenance of samples recorded without one.
    board_time: BoardTimeProvenance,
    original_source: Option<String>,
    rig_toml: Option<String>,
}

impl McapReplay {
    /// Open a recording. A truncated file is refused unless `recover`; a bad
    /// `rig.run` value is an error naming its key.
    pub fn open(path: &Path, realtime: bool, recover: bool) -> anyhow::Result<Self> {
        let name = path.display().to_string();
        // `rig record` has no --recover: the refusal must not advise it.
        let rec = read_recording_with(
            path,
            ReadOptions {
                recover,
                offers_recover: false,
            },
        )?;
        let run = RunMeta::from_recording(&rec, &name)?;
        let board_time = match run.source_info.as_ref().map(|i| i.backend.as_str()) {
            Some("can" | "slcan" | "candump") => BoardTimeProvenance::Extrapolated,
            _ => BoardTimeProvenance::Native,
        };
        Ok(Self {
            path: name,
            samples: rec.samples.into_iter().map(|(_, m)| m).collect(),
            next: 0,
            phases: run.phases,
            sample_rate_hz: run.source_info.and_then(|i| i.sample_rate_hz),
            started: false,
            pacer: realtime.then(Pacer::new),
            board_time,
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
        self.started = true;
        self.next = 0;
        if let Some(p) = self.pacer.as_mut() {
            p.reset();
        }
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        if !self.started {
            return Err(SourceError::not_started(&format!("mcap:{}", self.path)));
        }
        let Some(msg) = self.samples.get(self.next) else {
            return Ok(Some(SourceEvent::EndOfStream));
        };
        if let Some(pacer) = self.pacer.as_mut() {
            if !pacer.wait(msg.board_time_us.saturating_mul(1000), timeout) {
                return Ok(None);
            }
        }
        self.next += 1;
        Ok(Some(SourceEvent::Sample(SampleEvent {
            raw: msg.raw(),
            host_time_ns: msg.host_time_ns,
            board_time: msg.board_time.unwrap_or(self.board_time),
            truth: None,
        })))
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = false;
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
}
