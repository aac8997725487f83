//! Opening an input file once, whatever it is: a regular file, or a pipe, a
//! FIFO or a device (`rig validate <(cat run.mcap)`, a CSV through a FIFO).
//! The first bytes tell a recording (the MCAP magic) from a CSV; they are
//! handed back in front of the rest, so nothing is lost and nothing is
//! opened twice (a pipe cannot be read again).

use std::fs::File;
use std::io::{self, Cursor, Read};
use std::path::Path;

use anyhow::{anyhow, bail, Result};

use crate::output::io_cause;

/// The most a recording read through a pipe may hold: it is read into
/// memory (a regular file is read from the file).
pub const MAX_PIPED_RECORDING_BYTES: u64 = 2 << 30;

/// What an input holds, by its first bytes (or a `.mcap` name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// An MCAP recording.
    Mcap,
    /// Anything else is read as CSV.
    Csv,
}

/// An input opened once, its first bytes looked at and kept.
pub struct Opened {
    /// The path as given, for messages.
    pub name: String,
    /// What it holds.
    pub kind: Kind,
    /// A regular file (it can be opened again and seeked); else a pipe, a
    /// FIFO or a device, readable once, from the start, by [`Opened::reader`].
    pub regular: bool,
    head: Vec<u8>,
    file: File,
}

impl std::fmt::Debug for Opened {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Opened")
            .field("name", &self.name)
            .field("kind", &self.kind)
            .field("regular", &self.regular)
            .finish_non_exhaustive()
    }
}

/// Opens `path` and reads its first bytes to tell what it holds.
pub fn open(path: &Path) -> Result<Opened> {
    let name = path.display().to_string();
    let mut file = File::open(path).map_err(|e| anyhow!("cannot open {name}: {}", io_cause(&e)))?;
    let regular = file.metadata().map(|m| m.is_file()).unwrap_or(false);
    let mut head = Vec::with_capacity(mcap::MAGIC.len());
    (&mut file)
        .take(mcap::MAGIC.len() as u64)
        .read_to_end(&mut head)
        .map_err(|e| anyhow!("cannot read {name}: {}", io_cause(&e)))?;
    let named_mcap = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    let kind = if head == mcap::MAGIC || named_mcap {
        Kind::Mcap
    } else {
        Kind::Csv
    };
    Ok(Opened {
        name,
        kind,
        regular,
        head,
        file,
    })
}

impl Opened {
    /// Every byte of the input from its start.
    pub fn reader(self) -> impl Read {
        Cursor::new(self.head).chain(self.file)
    }

    /// Every byte of the input in memory, for a recording that comes through
    /// a pipe; at most [`MAX_PIPED_RECORDING_BYTES`]. One that does not even
    /// start as an MCAP file is refused at once (`/dev/zero` named `.mcap`).
    pub fn read_all(self) -> Result<Vec<u8>> {
        let name = self.name.clone();
        if self.head != mcap::MAGIC {
            bail!(
                "{name} is not an MCAP file (it does not start with the MCAP magic bytes; \
                 {} bytes)",
                self.head.len()
            );
        }
        let mut bytes = Vec::new();
        self.reader()
            .take(MAX_PIPED_RECORDING_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e: io::Error| anyhow!("cannot read {name}: {}", io_cause(&e)))?;
        if bytes.len() as u64 > MAX_PIPED_RECORDING_BYTES {
            bail!(
                "{name}: a recording read through a pipe is held in memory, and this one is \
                 over {} GiB: give the file itself",
                MAX_PIPED_RECORDING_BYTES >> 30
            );
        }
        Ok(bytes)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_fifo_is_read_once_from_its_start() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("in.csv");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if !made {
            eprintln!("skipping: mkfifo is not available");
            return;
        }
        let writer = {
            let fifo = fifo.clone();
            std::thread::spawn(move || std::fs::write(fifo, "t,a1\n0,1\n").unwrap())
        };
        let opened = open(&fifo).unwrap();
        assert!(!opened.regular);
        assert_eq!(opened.kind, Kind::Csv);
        let mut text = String::new();
        opened.reader().read_to_string(&mut text).unwrap();
        assert_eq!(text, "t,a1\n0,1\n", "the header's first bytes are not lost");
        writer.join().unwrap();
    }

    #[test]
    fn mcap_by_magic_or_name() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.bin");
        std::fs::write(&a, [mcap::MAGIC, b"rest"].concat()).unwrap();
        let o = open(&a).unwrap();
        assert!(o.regular && o.kind == Kind::Mcap);
        assert_eq!(o.read_all().unwrap().len(), 12);
        let b = dir.path().join("b.mcap");
        std::fs::write(&b, "t,a1\n").unwrap();
        let o = open(&b).unwrap();
        assert_eq!(o.kind, Kind::Mcap);
        let e = o.read_all().unwrap_err().to_string();
        assert!(e.contains("not an MCAP file"), "{e}");
    }
}
