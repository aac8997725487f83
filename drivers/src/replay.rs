//! `candump:FILE`: replay of a can-utils `candump -L` log (also with the
//! ` R`/` T` direction suffix python-can writes) through the CAN decoder.
//!
//! The log is read in chunks through the sans-io [`CandumpReader`], and each
//! frame goes, with the log's timestamp as its receive time, through the same
//! CAN back half as the SLCAN and CAN bus sources (decoder, event mapping,
//! raw-frame tap), so samples come out as they complete, with their board
//! time measured or extrapolated. Bad lines are [`SourceEvent::Problem`]s on
//! [`Layer::Candump`] (position: the line number), decode problems on
//! [`Layer::Can`] (the frame index); all are counted (see
//! [`Source::decode_stats`]), never fatal. The source ends with
//! [`SourceEvent::EndOfStream`] at the end of the file, and says so again on
//! every later call. As fast as the machine allows, or paced by the log's
//! timestamps with `realtime` ([`Pacer`]). Each [`Source::start`] replays
//! from the beginning.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::clock::Pacer;
use crate::source::{CanTap, ErrorKind, Layer, Source, SourceError, SourceEvent, SourceInfo};
use crate::transport::can_front::CanFront;
use crate::transport::port::Front;
use acc8r_proto::can::{CanConfig, CanLayout};
use acc8r_proto::candump::{CandumpItem, CandumpReader};
use acc8r_proto::DecodeStats;

const CHUNK: usize = 64 * 1024;

/// A candump log replayed as a source.
#[derive(Debug)]
pub struct CandumpReplay {
    path: PathBuf,
    spec: String,
    file: Option<File>,
    reader: CandumpReader,
    front: CanFront,
    eof: bool,
    pacer: Option<Pacer>,
    /// Timestamp of the last frame read, for events at the end of the log.
    last_ns: Option<u64>,
    buf: Vec<u8>,
}

impl CandumpReplay {
    /// A replay of `path` decoded with `layout` (the ACC8-R DBC by default:
    /// [`CanLayout::acc8r`]), paced by the log's timestamps with `realtime`.
    pub fn new(path: &Path, layout: CanLayout, realtime: bool) -> Result<Self, SourceError> {
        Ok(Self {
            path: path.to_path_buf(),
            spec: format!("candump:{}", path.display()),
            file: None,
            reader: CandumpReader::new(),
            front: CanFront::new(layout, CanConfig::default())?,
            eof: false,
            pacer: realtime.then(Pacer::new),
            last_ns: None,
            buf: Vec::new(),
        })
    }

    /// Reads the next chunk of the log into the decoders.
    fn fill(&mut self, file: &mut File) -> Result<(), SourceError> {
        if self.buf.len() != CHUNK {
            self.buf.resize(CHUNK, 0);
        }
        let n = file.read(&mut self.buf).map_err(|e| {
            SourceError::new(
                ErrorKind::Io,
                format!("cannot read candump log {}: {e}", self.path.display()),
            )
        })?;
        let Self {
            reader,
            front,
            last_ns,
            buf,
            ..
        } = self;
        // The borrowing form: nothing is allocated per line.
        let mut on_event = |ev: CandumpItem<'_>| match ev {
            CandumpItem::Record(rec) => {
                *last_ns = Some(rec.timestamp_ns);
                front.push(&rec.frame, Some(rec.timestamp_ns), None);
            }
            CandumpItem::Problem { problem, .. } => {
                front.problem(Layer::Candump, problem, *last_ns);
            }
        };
        if n == 0 {
            reader.finish_lines_with(&mut on_event);
            front.finish(*last_ns);
            self.eof = true;
        } else {
            reader.push_lines_with(&buf[..n], &mut on_event);
        }
        Ok(())
    }
}

impl Source for CandumpReplay {
    /// Opens the log and replays it from the beginning (fresh decoders; the
    /// tap stays as it is).
    fn start(&mut self) -> Result<(), SourceError> {
        self.file = None;
        let f = File::open(&self.path).map_err(|e| {
            SourceError::new(
                ErrorKind::Io,
                format!("cannot open candump log {}: {e}", self.path.display()),
            )
        })?;
        self.reader = CandumpReader::new();
        self.front.reset();
        self.eof = false;
        self.last_ns = None;
        if let Some(p) = self.pacer.as_mut() {
            p.reset();
        }
        self.file = Some(f);
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        let Some(mut file) = self.file.take() else {
            return Err(SourceError::not_started(&self.spec));
        };
        let mut result = Ok(());
        while self.front.pending.is_empty() && !self.eof && result.is_ok() {
            result = self.fill(&mut file);
        }
        self.file = Some(file);
        result?;
        let Some(next) = self.front.pending.front() else {
            return Ok(Some(SourceEvent::EndOfStream));
        };
        if let (Some(pacer), Some(t)) = (self.pacer.as_mut(), next.host_time_ns()) {
            if !pacer.wait(t, timeout) {
                return Ok(None);
            }
        }
        Ok(self.front.pop())
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.file = None;
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        let name = self.path.display().to_string();
        let mut info = SourceInfo {
            backend: "candump".into(),
            spec: self.spec.clone(),
            port: Some(name),
            firmware: None,
            sample_rate_hz: Some(self.front.decoder.fs_hz()),
            phases: Vec::new(),
            details: vec![("realtime".into(), self.pacer.is_some().to_string())],
        };
        self.front.describe(&mut info);
        info
    }

    fn decode_stats(&self) -> Vec<(Layer, DecodeStats)> {
        vec![
            (Layer::Candump, *self.reader.stats()),
            (Layer::Can, *self.front.decoder.stats()),
        ]
    }

    fn can_tap(&mut self) -> Option<&mut dyn CanTap> {
        Some(&mut self.front.tap)
    }
}
