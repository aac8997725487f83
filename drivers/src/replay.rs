//! `candump:FILE`: replay of a can-utils `candump -L` log (also with the
//! ` R`/` T` direction suffix python-can writes) through the CAN decoder.
//!
//! The log is read in chunks through the sans-io [`CandumpReader`], each frame
//! goes to the [`CanDecoder`] with the log's timestamp as its receive time,
//! and samples come out as they complete. Bad lines and decode problems are
//! counted (see [`Source::decode_stats`]), never fatal. The source ends with
//! [`SourceEvent::EndOfStream`] at the end of the file. As fast as the machine
//! allows, or paced by the log's timestamps with `realtime`.

use std::collections::VecDeque;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::proto::can::{CanDecoder, CanEvent, CanLayout};
use crate::proto::candump::{CandumpEvent, CandumpReader};
use crate::proto::{CanFrame, DecodeStats};
use crate::source::{ErrorKind, SampleEvent, Source, SourceError, SourceEvent, SourceInfo};

const CHUNK: usize = 64 * 1024;

/// A candump log replayed as a source.
#[derive(Debug)]
pub struct CandumpReplay {
    path: PathBuf,
    file: Option<File>,
    reader: CandumpReader,
    decoder: CanDecoder,
    queue: VecDeque<(Option<u64>, SourceEvent)>,
    eof: bool,
    realtime: bool,
    pace: Option<(Instant, u64)>,
    tap: Option<Vec<(Option<u64>, CanFrame)>>,
    firmware: Option<String>,
}

impl CandumpReplay {
    /// A replay of `path` decoded with `layout` (the ACC8-R DBC by default:
    /// [`CanLayout::acc8r`]).
    pub fn new(path: &Path, layout: CanLayout, realtime: bool) -> Self {
        Self {
            path: path.to_path_buf(),
            file: None,
            reader: CandumpReader::new(),
            decoder: CanDecoder::with_defaults(layout),
            queue: VecDeque::new(),
            eof: false,
            realtime,
            pace: None,
            tap: None,
            firmware: None,
        }
    }

    fn fill(&mut self) -> Result<(), SourceError> {
        let name = self.path.display().to_string();
        let Some(file) = self.file.as_mut() else {
            return Err(SourceError::new(
                ErrorKind::Unsupported,
                format!("candump:{name} is not started"),
            ));
        };
        let mut buf = vec![0u8; CHUNK];
        let n = file.read(&mut buf).map_err(|e| {
            SourceError::new(
                ErrorKind::Io,
                format!("cannot read candump log {name}: {e}"),
            )
        })?;
        let (reader, decoder, queue, tap, firmware) = (
            &mut self.reader,
            &mut self.decoder,
            &mut self.queue,
            &mut self.tap,
            &mut self.firmware,
        );
        let mut on_record = |ev: CandumpEvent| {
            if let CandumpEvent::Record(rec) = ev {
                if let Some(t) = tap.as_mut() {
                    t.push((Some(rec.timestamp_ns), rec.frame));
                }
                decoder.push(&rec.frame, Some(rec.timestamp_ns), &mut |e| {
                    push_can_event(queue, firmware, e);
                });
            }
        };
        if n == 0 {
            reader.finish(&mut on_record);
            decoder.finish(&mut |e| push_can_event(queue, firmware, e));
            self.eof = true;
        } else {
            reader.push(&buf[..n], &mut on_record);
        }
        Ok(())
    }
}

/// Turn a decoder event into a source event (problems are counted in the stats).
fn push_can_event(
    queue: &mut VecDeque<(Option<u64>, SourceEvent)>,
    firmware: &mut Option<String>,
    event: CanEvent,
) {
    match event {
        CanEvent::Sample(s) => queue.push_back((
            s.host_time_ns,
            SourceEvent::Sample(SampleEvent {
                raw: s.raw,
                host_time_ns: s.host_time_ns,
                truth: None,
            }),
        )),
        CanEvent::Status(st) => {
            *firmware = Some(format!("{}.{}", st.fw_major, st.fw_minor));
            queue.push_back((None, SourceEvent::Status(st)));
        }
        _ => {}
    }
}

impl Source for CandumpReplay {
    fn start(&mut self) -> Result<(), SourceError> {
        if self.file.is_none() {
            let f = File::open(&self.path).map_err(|e| {
                SourceError::new(
                    ErrorKind::Io,
                    format!("cannot open candump log {}: {e}", self.path.display()),
                )
            })?;
            self.file = Some(f);
        }
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        while self.queue.is_empty() {
            if self.eof {
                return Ok(Some(SourceEvent::EndOfStream));
            }
            self.fill()?;
        }
        if self.realtime {
            if let Some((Some(t_ns), _)) = self.queue.front() {
                let (wall0, log0) = *self.pace.get_or_insert((Instant::now(), *t_ns));
                let due = wall0 + Duration::from_nanos(t_ns.saturating_sub(log0));
                let now = Instant::now();
                if due > now {
                    if due - now > timeout {
                        std::thread::sleep(timeout);
                        return Ok(None);
                    }
                    std::thread::sleep(due - now);
                }
            }
        }
        Ok(self.queue.pop_front().map(|(_, e)| e))
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.file = None;
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        let name = self.path.display().to_string();
        SourceInfo {
            backend: "candump".into(),
            spec: format!("candump:{name}"),
            port: Some(name),
            firmware: self.firmware.clone(),
            sample_rate_hz: Some(self.decoder.fs_hz()),
            phases: Vec::new(),
            details: vec![("realtime".into(), self.realtime.to_string())],
        }
    }

    fn decode_stats(&self) -> Vec<(String, DecodeStats)> {
        vec![
            ("candump".to_string(), *self.reader.stats()),
            ("can".to_string(), *self.decoder.stats()),
        ]
    }

    fn tap_can_frames(&mut self) -> bool {
        self.tap.get_or_insert_with(Vec::new);
        true
    }

    fn drain_can_frames(&mut self, out: &mut Vec<(Option<u64>, CanFrame)>) {
        if let Some(t) = self.tap.as_mut() {
            out.append(t);
        }
    }
}
