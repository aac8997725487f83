//! `candump:FILE`: replay of a can-utils `candump -L` log (also with the
//! ` R`/` T` direction suffix python-can writes) through the CAN decoder.
//!
//! The log is read in chunks through the sans-io [`CandumpReader`], and each
//! frame goes, with the log's timestamp as its receive time, through the same
//! CAN back half as the SocketCAN and SLCAN sources (decoder, event mapping,
//! raw-frame tap), so samples come out as they complete. Bad lines and decode problems are
//! counted (see [`Source::decode_stats`]), never fatal. The source ends with
//! [`SourceEvent::EndOfStream`] at the end of the file. As fast as the machine
//! allows, or paced by the log's timestamps with `realtime`.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::source::{ErrorKind, Source, SourceError, SourceEvent, SourceInfo};
use crate::transport::CanFront;
use acc8r_proto::can::{CanConfig, CanLayout};
use acc8r_proto::candump::{CandumpEvent, CandumpReader};
use acc8r_proto::{CanFrame, DecodeStats};

const CHUNK: usize = 64 * 1024;

/// A candump log replayed as a source.
#[derive(Debug)]
pub struct CandumpReplay {
    path: PathBuf,
    file: Option<File>,
    reader: CandumpReader,
    front: CanFront,
    eof: bool,
    realtime: bool,
    pace: Option<(Instant, u64)>,
    /// Timestamp of the last frame read, for events at the end of the log.
    last_ns: u64,
}

impl CandumpReplay {
    /// A replay of `path` decoded with `layout` (the ACC8-R DBC by default:
    /// [`CanLayout::acc8r`]).
    pub fn new(path: &Path, layout: CanLayout, realtime: bool) -> Result<Self, SourceError> {
        Ok(Self {
            path: path.to_path_buf(),
            file: None,
            reader: CandumpReader::new(),
            front: CanFront::new(layout, CanConfig::default())?,
            eof: false,
            realtime,
            pace: None,
            last_ns: 0,
        })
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
        let (reader, front, last_ns) = (&mut self.reader, &mut self.front, &mut self.last_ns);
        let mut on_record = |ev: CandumpEvent| {
            if let CandumpEvent::Record(rec) = ev {
                *last_ns = rec.timestamp_ns;
                front.push(&rec.frame, rec.timestamp_ns, None);
            }
        };
        if n == 0 {
            reader.finish_with(&mut on_record);
            self.front.finish(self.last_ns);
            self.eof = true;
        } else {
            reader.push_with(&buf[..n], &mut on_record);
        }
        Ok(())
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
        while self.front.pending.is_empty() {
            if self.eof {
                return Ok(Some(SourceEvent::EndOfStream));
            }
            self.fill()?;
        }
        if self.realtime {
            if let Some(SourceEvent::Sample(s)) = self.front.pending.front() {
                let t_ns = s.host_time_ns.unwrap_or(0);
                let (wall0, log0) = *self.pace.get_or_insert((Instant::now(), t_ns));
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
        Ok(self.front.pending.pop_front())
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.file = None;
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        let name = self.path.display().to_string();
        let mut info = SourceInfo {
            backend: "candump".into(),
            spec: format!("candump:{name}"),
            port: Some(name),
            firmware: None,
            sample_rate_hz: Some(self.front.decoder.fs_hz()),
            phases: Vec::new(),
            details: vec![("realtime".into(), self.realtime.to_string())],
        };
        self.front.describe(&mut info);
        info
    }

    fn decode_stats(&self) -> Vec<(String, DecodeStats)> {
        vec![
            ("candump".to_string(), *self.reader.stats()),
            ("can".to_string(), *self.front.decoder.stats()),
        ]
    }

    fn tap_can_frames(&mut self) -> bool {
        self.front.tap_can_frames()
    }

    fn drain_can_frames(&mut self, out: &mut Vec<(Option<u64>, CanFrame)>) {
        self.front.drain_can_frames(out);
    }
}
