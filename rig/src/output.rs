//! Where `rig`'s output goes, and how it gets there without harm:
//!
//! * standard output ([`print()`]): a closed stdout (the reader went away, as
//!   in `| head -0`) ends the output quietly, as other Unix tools do, and the
//!   command keeps its own outcome; any other failure (`> /dev/full`) is an
//!   error naming standard output;
//! * standard error ([`diag!`](crate::diag)): diagnostics never stop a
//!   command; when standard error cannot be written they are dropped;
//! * files ([`OutFile`]): written under a temporary name in the target's
//!   folder and renamed into place when complete ([`OutFile::temp`]), or as
//!   `NAME.partial` while a recording is made ([`OutFile::partial`]), so an
//!   existing file is never half-replaced. Devices, pipes and names under
//!   `/dev` or `/proc` (`/dev/stdout`) are written straight. The first write
//!   error is kept with its cause in words ([`io_cause`]);
//! * [`refuse_same_files`]: an output that is one of the inputs (the same
//!   device and inode: through symlinks and hard links too) is refused
//!   before anything is opened for writing.
//!
//! * standard output for events: with `--progress-json`
//!   ([`stdout_for_events`]) only [`print_event`] writes there, and what
//!   [`print()`] is given goes to standard error, so standard output holds
//!   JSON lines alone; [`refuse_stdout`] refuses an output file that is
//!   standard output then; a progress display moves out of the way of
//!   diagnostics ([`diag_around`]).
//!
//! No `println!`/`eprintln!` in `rig`: they panic when the stream is closed
//! or full.

use std::fmt;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, ErrorKind, Seek, SeekFrom, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::{anyhow, Result};

use crate::error::UsageError;

/// Set once standard output is found closed: later output is dropped.
static STDOUT_CLOSED: AtomicBool = AtomicBool::new(false);

/// Set by `--progress-json`: standard output is for [`print_event`] alone.
static STDOUT_FOR_EVENTS: AtomicBool = AtomicBool::new(false);

/// From now on standard output holds only what [`print_event`] writes;
/// [`print()`] writes to standard error instead.
pub fn stdout_for_events() {
    STDOUT_FOR_EVENTS.store(true, Ordering::Relaxed);
}

/// Writes `text` to standard output (to standard error once
/// [`stdout_for_events`] was called). A closed stdout (`EPIPE`) is not an
/// error: the text, and everything after it, is dropped. Any other failure
/// is an error naming standard output and its cause.
pub fn print(text: &str) -> Result<()> {
    if STDOUT_FOR_EVENTS.load(Ordering::Relaxed) {
        let _ = io::stderr().lock().write_all(text.as_bytes());
        return Ok(());
    }
    print_event(text)
}

/// Writes `text` (whole lines) to standard output, as [`print()`] does
/// without `--progress-json`.
pub fn print_event(text: &str) -> Result<()> {
    if STDOUT_CLOSED.load(Ordering::Relaxed) {
        return Ok(());
    }
    let mut out = io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == ErrorKind::BrokenPipe => {
            STDOUT_CLOSED.store(true, Ordering::Relaxed);
            Ok(())
        }
        Err(e) => Err(anyhow!("cannot write to standard output: {}", io_cause(&e))),
    }
}

/// One line on standard error, dropped when standard error cannot be
/// written (closed, full). Use [`diag!`](crate::diag).
pub fn diag_line(args: fmt::Arguments<'_>) {
    let mut line = args.to_string();
    line.push('\n');
    let mut write = || {
        let _ = io::stderr().lock().write_all(line.as_bytes());
    };
    match DIAG_AROUND.lock() {
        Ok(around) => match around.as_ref() {
            Some(f) => f(&mut write),
            None => write(),
        },
        Err(_) => write(),
    }
}

/// What every diagnostic line is written through (a progress display
/// clears itself around it).
pub type DiagAround = Box<dyn Fn(&mut dyn FnMut()) + Send>;

/// The current [`DiagAround`], if any.
static DIAG_AROUND: Mutex<Option<DiagAround>> = Mutex::new(None);

/// Sets (or with `None` removes) what diagnostics are written through.
pub fn diag_around(f: Option<DiagAround>) {
    if let Ok(mut around) = DIAG_AROUND.lock() {
        *around = f;
    }
}

/// Refuses (exit 2) an output file that is standard output (by device and
/// inode: `/dev/stdout`, or the file standard output is redirected to)
/// while standard output carries `--progress-json`'s lines.
pub fn refuse_stdout(outputs: &[Named<'_>]) -> Result<(), UsageError> {
    use std::os::fd::AsFd;
    let Ok(fd) = io::stdout().as_fd().try_clone_to_owned() else {
        return Ok(());
    };
    let Ok(out) = File::from(fd).metadata() else {
        return Ok(());
    };
    let same = |m: &fs::Metadata| m.dev() == out.dev() && m.ino() == out.ino();
    // Standard output on /dev/null takes anything.
    if fs::metadata("/dev/null").is_ok_and(|m| same(&m)) {
        return Ok(());
    }
    for (what, path) in outputs {
        if let Ok(m) = fs::metadata(path) {
            if same(&m) {
                return Err(UsageError::new(format!(
                    "{what} {} is standard output, where --progress-json writes its JSON lines: \
                     drop --progress-json or give another {what}",
                    path.display()
                )));
            }
        }
    }
    Ok(())
}

/// `diag!("rig record: warning: {w}")`: a line of diagnostics on standard
/// error that never fails and never panics (dropped when stderr is closed
/// or full). Used instead of `eprintln!` everywhere in `rig`.
#[macro_export]
macro_rules! diag {
    ($($arg:tt)*) => {
        $crate::output::diag_line(::std::format_args!($($arg)*))
    };
}

/// An I/O error's cause in words a user can act on: the usual name of the
/// condition first (`no space left on device`), then the system's text.
pub fn io_cause(e: &io::Error) -> String {
    let what = match e.kind() {
        ErrorKind::StorageFull => "no space left on device (ENOSPC)",
        ErrorKind::QuotaExceeded => "disk quota exceeded (EDQUOT)",
        ErrorKind::FileTooLarge => "file too large (EFBIG)",
        ErrorKind::NotSeekable => "not seekable (ESPIPE: a pipe or terminal, not a regular file)",
        ErrorKind::BrokenPipe => "the reading end of the pipe is closed (EPIPE)",
        ErrorKind::ReadOnlyFilesystem => "read-only file system (EROFS)",
        ErrorKind::PermissionDenied => "permission denied",
        ErrorKind::NotFound => "no such file or directory",
        ErrorKind::IsADirectory => "is a directory",
        _ => return e.to_string(),
    };
    match e.raw_os_error() {
        Some(_) => what.to_string(),
        // Not from the system: its own message says more.
        None => format!("{what}: {e}"),
    }
}

/// Whether a path names something that is written straight rather than
/// through a temporary file: an existing file that is not a regular file
/// (a device, a pipe), or any name under `/dev` or `/proc` (`/dev/stdout`
/// redirected to a file is the shell's file, written in place).
fn written_straight(path: &Path) -> bool {
    let special = |p: &Path| p.starts_with("/dev") || p.starts_with("/proc");
    if special(path) || fs::canonicalize(folder(path)).is_ok_and(|f| special(&f)) {
        return true;
    }
    matches!(fs::metadata(path), Ok(m) if !m.is_file())
}

/// Where the bytes of an output finally go: an existing file through its
/// symlinks (the link stays a link), else the path as given.
fn final_path(path: &Path) -> PathBuf {
    fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

/// The folder of `path`, `.` for a bare file name.
fn folder(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// `NAME` with `suffix` appended (`r.mcap` → `r.mcap.partial`).
pub fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Writes `text` as the whole of `path` ([`OutFile::temp`]: an existing file
/// is replaced only once the new one is complete); an error names the file,
/// the cause and what was kept.
pub fn write_whole(path: &Path, text: &str) -> Result<()> {
    let mut out = OutFile::temp(path)?;
    out.write_all(text.as_bytes())
        .map_err(|e| anyhow!("{}", out.error_text(&io_cause(&e))))?;
    out.commit()
}

/// The suffix of a recording while it is being written.
pub const PARTIAL_SUFFIX: &str = ".partial";

/// How an [`OutFile`] reaches its name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Naming {
    /// Written to the target itself (devices, pipes, `/dev/...`).
    Straight,
    /// A hidden temporary in the same folder, renamed into place by
    /// [`OutFile::commit`], removed when dropped uncommitted.
    Temp,
    /// `NAME.partial` (a hidden temporary until the first flush), renamed
    /// by [`OutFile::commit`], kept when dropped uncommitted (a recording
    /// cut short: `rig recover` makes it whole).
    Partial,
}

/// An output file: written under a temporary or `.partial` name and renamed
/// into place by [`OutFile::commit`], or written straight to a device or
/// pipe. It is `Write` and `Seek` (a pipe only reports its position; other
/// seeks fail as not seekable) and keeps the cause of its first error, so a
/// writer above it that reports only "a write failed" can be explained.
#[derive(Debug)]
pub struct OutFile {
    file: BufWriter<File>,
    /// The name given (in messages).
    named: PathBuf,
    /// The name being written now.
    writing: PathBuf,
    /// The name it gets when committed.
    target: PathBuf,
    naming: Naming,
    seekable: bool,
    pos: u64,
    committed: bool,
    /// A pipe whose reader has gone: what is written is dropped.
    closed: bool,
    /// A `.partial` that has its name (it is a hidden temporary before).
    published: bool,
    failure: Arc<Mutex<Option<String>>>,
}

/// Temporary names made by this process, so that two in one folder differ.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A new hidden file next to `target`: `.NAME.PID.N.tmp`.
fn create_temp(path: &Path, target: &Path) -> Result<(File, PathBuf)> {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    loop {
        let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let temp = folder(target).join(format!(".{name}.{}.{n}.tmp", std::process::id()));
        match OpenOptions::new().write(true).create_new(true).open(&temp) {
            Ok(file) => {
                keep_permissions(target, &file);
                return Ok((file, temp));
            }
            Err(e) if e.kind() == ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(anyhow!(
                    "cannot create {} (as the temporary {}): {}",
                    path.display(),
                    temp.display(),
                    io_cause(&e)
                ))
            }
        }
    }
}

/// The error for a `.partial` that exists already.
fn partial_exists(partial: &Path, path: &Path) -> anyhow::Error {
    anyhow!(
        "{} already exists: a recording to {} did not finish (its process was killed) or is \
         still running; make it whole with `rig recover {} --out FILE`, or remove it",
        partial.display(),
        path.display(),
        partial.display()
    )
}

impl OutFile {
    /// `path` through a temporary file in its folder, renamed into place by
    /// [`commit`](Self::commit) (removed if dropped before); written
    /// straight when `path` is a device, a pipe or under `/dev`, `/proc`.
    pub fn temp(path: &Path) -> Result<Self> {
        if written_straight(path) {
            return Self::straight(path);
        }
        let target = final_path(path);
        let (file, temp) = create_temp(path, &target)?;
        Ok(Self::new(file, path, temp, target, Naming::Temp))
    }

    /// `path` written as `path.partial` until [`commit`](Self::commit)
    /// renames it; kept under that name if never committed. The file
    /// starts as a hidden temporary and takes the `.partial` name at its
    /// first flush, so a `.partial` always holds what was written before
    /// (for a recording: its header, channels and `rig.run`). An existing
    /// `path.partial` (left by a process that was killed, or one still
    /// running) is never touched: an error says what to do with it. Written
    /// straight when `path` is a device, a pipe or under `/dev`, `/proc`.
    pub fn partial(path: &Path) -> Result<Self> {
        if written_straight(path) {
            return Self::straight(path);
        }
        Self::check_partial_free(path)?;
        let target = final_path(path);
        let (file, temp) = create_temp(path, &target)?;
        Ok(Self::new(file, path, temp, target, Naming::Partial))
    }

    /// The check [`partial`](Self::partial) makes, alone: an error when
    /// `path.partial` exists already (checked again when it is created).
    pub fn check_partial_free(path: &Path) -> Result<()> {
        let partial = with_suffix(&final_path(path), PARTIAL_SUFFIX);
        if !written_straight(path) && partial.exists() {
            return Err(partial_exists(&partial, path));
        }
        Ok(())
    }

    /// Gives a `.partial` its name, not replacing one that exists.
    fn publish(&mut self) -> io::Result<()> {
        let partial = with_suffix(&self.target, PARTIAL_SUFFIX);
        match fs::hard_link(&self.writing, &partial) {
            Ok(()) => {
                let _ = fs::remove_file(&self.writing);
            }
            Err(e) if e.kind() == ErrorKind::AlreadyExists => {
                return Err(io::Error::new(
                    ErrorKind::AlreadyExists,
                    format!("{:#}", partial_exists(&partial, &self.named)),
                ));
            }
            // A file system without hard links: a rename, after a look.
            Err(_) if partial.exists() => {
                return Err(io::Error::new(
                    ErrorKind::AlreadyExists,
                    format!("{:#}", partial_exists(&partial, &self.named)),
                ));
            }
            Err(_) => fs::rename(&self.writing, &partial)?,
        }
        self.writing = partial;
        self.published = true;
        Ok(())
    }

    /// `path` itself, created or truncated.
    pub fn straight(path: &Path) -> Result<Self> {
        let file = File::create(path)
            .map_err(|e| anyhow!("cannot create {}: {}", path.display(), io_cause(&e)))?;
        Ok(Self::new(
            file,
            path,
            path.to_path_buf(),
            path.to_path_buf(),
            Naming::Straight,
        ))
    }

    fn new(
        mut file: File,
        named: &Path,
        writing: PathBuf,
        target: PathBuf,
        naming: Naming,
    ) -> Self {
        let seekable = file.stream_position().is_ok();
        Self {
            file: BufWriter::with_capacity(64 * 1024, file),
            named: named.to_path_buf(),
            writing,
            target,
            naming,
            seekable,
            pos: 0,
            committed: false,
            closed: false,
            published: false,
            failure: Arc::new(Mutex::new(None)),
        }
    }

    /// Whether the file can seek (a regular file, not a pipe or terminal).
    pub fn is_seekable(&self) -> bool {
        self.seekable
    }

    /// The name being written now (`X.partial`, a temporary, or the target).
    pub fn writing(&self) -> &Path {
        &self.writing
    }

    /// The name it is known by while written: `X.partial` for a recording
    /// (a hidden temporary until its first flush), else [`writing`](Self::writing).
    pub fn while_written(&self) -> PathBuf {
        match self.naming {
            Naming::Partial => with_suffix(&self.target, PARTIAL_SUFFIX),
            _ => self.writing.clone(),
        }
    }

    /// The name as given.
    pub fn named(&self) -> &Path {
        &self.named
    }

    /// Whether the name being written is the `.partial` of the target.
    pub fn is_partial(&self) -> bool {
        self.naming == Naming::Partial
    }

    /// The cause of the first write error, if one happened.
    pub fn failure(&self) -> Option<String> {
        self.failure.lock().ok().and_then(|f| f.clone())
    }

    fn note(&self, e: io::Error) -> io::Error {
        if let Ok(mut f) = self.failure.lock() {
            f.get_or_insert_with(|| io_cause(&e));
        }
        e
    }

    /// The file in messages: `NAME`, or `NAME (as TEMP)`.
    pub fn describe(&self) -> String {
        let writing = self.while_written();
        if writing == self.named {
            self.named.display().to_string()
        } else {
            format!("{} (as {})", self.named.display(), writing.display())
        }
    }

    /// What a failure leaves behind, for the end of a message: an existing
    /// file replaced through a temporary is left as it was.
    pub fn kept(&self) -> String {
        match self.naming {
            Naming::Temp => format!("; {} is left as it was", self.named.display()),
            Naming::Partial => format!(
                "; what was written is kept as {}",
                self.while_written().display()
            ),
            Naming::Straight => String::new(),
        }
    }

    /// "cannot write NAME (as TEMP): CAUSE; NAME is left as it was": a
    /// write error in words.
    pub fn error_text(&self, cause: &str) -> String {
        format!("cannot write {}: {cause}{}", self.describe(), self.kept())
    }

    /// Writes everything out and renames the file into place (a temporary
    /// or `.partial` onto its name; written straight: only flushed). A
    /// failure names the file and its cause; a temporary is removed, a
    /// `.partial` kept.
    pub fn commit(mut self) -> Result<()> {
        let flushed = Write::flush(&mut self).and_then(|()| match self.naming {
            Naming::Straight => Ok(()),
            _ => self.file.get_ref().sync_all().map_err(|e| self.note(e)),
        });
        if let Err(e) = flushed {
            return Err(anyhow!("{}", self.error_text(&io_cause(&e))));
        }
        if self.naming != Naming::Straight {
            fs::rename(&self.writing, &self.target).map_err(|e| {
                anyhow!(
                    "{} is complete but cannot be renamed to {}: {}",
                    self.writing.display(),
                    self.target.display(),
                    io_cause(&e)
                )
            })?;
        }
        self.committed = true;
        Ok(())
    }
}

impl OutFile {
    /// Throws the file away instead of committing it: a temporary or
    /// `.partial` is removed, so the target is left as it was (written
    /// straight: what was written stays).
    pub fn discard(mut self) {
        if self.naming != Naming::Straight {
            let _ = fs::remove_file(&self.writing);
        }
        self.committed = true;
    }
}

impl Drop for OutFile {
    fn drop(&mut self) {
        let temporary = match self.naming {
            Naming::Temp => true,
            Naming::Partial => !self.published,
            Naming::Straight => false,
        };
        if !self.committed && temporary {
            let _ = fs::remove_file(&self.writing);
        }
    }
}

impl OutFile {
    /// A pipe written straight whose reader has gone (`--output /dev/stdout
    /// | head`): like a closed standard output, not an error; the rest of
    /// the output is dropped.
    fn reader_gone(&mut self, e: &io::Error) -> bool {
        if self.naming == Naming::Straight && e.kind() == ErrorKind::BrokenPipe {
            self.closed = true;
            return true;
        }
        false
    }
}

impl Write for OutFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.closed {
            self.pos += buf.len() as u64;
            return Ok(buf.len());
        }
        match self.file.write(buf) {
            Ok(n) => {
                self.pos += n as u64;
                Ok(n)
            }
            Err(e) if self.reader_gone(&e) => {
                self.pos += buf.len() as u64;
                Ok(buf.len())
            }
            Err(e) => Err(self.note(e)),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        if self.closed {
            return Ok(());
        }
        match self.file.flush() {
            Ok(()) if self.naming == Naming::Partial && !self.published => {
                self.publish().map_err(|e| self.note(e))
            }
            Ok(()) => Ok(()),
            Err(e) if self.reader_gone(&e) => Ok(()),
            Err(e) => Err(self.note(e)),
        }
    }
}

impl Seek for OutFile {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        if to == SeekFrom::Current(0) {
            return Ok(self.pos);
        }
        if !self.seekable {
            return Err(self.note(io::Error::new(
                ErrorKind::NotSeekable,
                format!("{} cannot seek", self.named.display()),
            )));
        }
        match self.file.seek(to) {
            Ok(p) => {
                self.pos = p;
                Ok(p)
            }
            Err(e) => Err(self.note(e)),
        }
    }

    fn stream_position(&mut self) -> io::Result<u64> {
        Ok(self.pos)
    }
}

/// A new file replacing `target` gets `target`'s permissions (a new name
/// gets the usual `0666` less the umask).
fn keep_permissions(target: &Path, file: &File) {
    if let Ok(m) = fs::metadata(target) {
        let _ = file.set_permissions(m.permissions());
    }
}

/// What a path is, for telling whether two paths are one file.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Identity {
    /// An existing regular file: its device and inode.
    File { dev: u64, ino: u64 },
    /// A name that does not exist yet: its folder's device and inode, and
    /// the name in it.
    New {
        dev: u64,
        ino: u64,
        name: std::ffi::OsString,
    },
}

/// The identity of `path`; `None` for what is never a clash (devices,
/// pipes, folders, names that cannot be looked at).
fn identity(path: &Path) -> Option<Identity> {
    match fs::metadata(path) {
        Ok(m) if m.is_file() => Some(Identity::File {
            dev: m.dev(),
            ino: m.ino(),
        }),
        Ok(_) => None,
        Err(e) if e.kind() == ErrorKind::NotFound => {
            let dir = fs::metadata(folder(path)).ok()?;
            Some(Identity::New {
                dev: dir.dev(),
                ino: dir.ino(),
                name: path.file_name()?.to_owned(),
            })
        }
        Err(_) => None,
    }
}

/// A file named on the command line: what it is (`--json`, `--source
/// candump:x.log`) and its path.
pub type Named<'a> = (String, &'a Path);

/// Refuses (exit 2) an output that is the same file as an input, or as
/// another output: the same device and inode (through symlinks and hard
/// links), or for names that do not exist yet the same name in the same
/// folder. Call it before anything is opened for writing.
pub fn refuse_same_files(inputs: &[Named<'_>], outputs: &[Named<'_>]) -> Result<(), UsageError> {
    let ids: Vec<Option<Identity>> = outputs.iter().map(|(_, p)| identity(p)).collect();
    for ((out_what, out_path), out_id) in outputs.iter().zip(&ids) {
        let Some(out_id) = out_id else { continue };
        for (in_what, in_path) in inputs {
            if identity(in_path).as_ref() == Some(out_id) {
                return Err(UsageError::new(format!(
                    "{out_what} {} is the same file as {in_what} ({}): writing it would destroy \
                     the input; give another output",
                    out_path.display(),
                    in_path.display()
                )));
            }
        }
    }
    for (i, (a_what, a_path)) in outputs.iter().enumerate() {
        for (b_what, b_path) in &outputs[i + 1..] {
            let (Some(a), Some(b)) = (&ids[i], identity(b_path)) else {
                continue;
            };
            if *a == b {
                return Err(UsageError::new(format!(
                    "{b_what} {} is the same file as {a_what} ({}): one would overwrite the \
                     other; give two different outputs",
                    b_path.display(),
                    a_path.display()
                )));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn temp_is_renamed_into_place_and_removed_when_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.json");
        std::fs::write(&p, "old").unwrap();
        let mut f = OutFile::temp(&p).unwrap();
        f.write_all(b"new").unwrap();
        // The old file stays whole until the new one is complete.
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        f.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        let mut f = OutFile::temp(&p).unwrap();
        f.write_all(b"half").unwrap();
        drop(f);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary left behind");
    }

    #[test]
    fn partial_is_kept_when_not_committed_and_never_reused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.mcap");
        let partial = with_suffix(&p, PARTIAL_SUFFIX);
        // Before its first flush it has no name: nothing is left of it.
        let mut f = OutFile::partial(&p).unwrap();
        f.write_all(b"abc").unwrap();
        assert!(!partial.exists());
        drop(f);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        let mut f = OutFile::partial(&p).unwrap();
        f.write_all(b"abc").unwrap();
        f.flush().unwrap();
        assert!(f.is_partial() && f.is_seekable());
        assert_eq!(f.writing(), partial);
        drop(f);
        assert_eq!(std::fs::read(&partial).unwrap(), b"abc");
        let e = OutFile::partial(&p).unwrap_err().to_string();
        assert!(
            e.contains("r.mcap.partial") && e.contains("rig recover"),
            "{e}"
        );
        std::fs::remove_file(&partial).unwrap();
        let mut f = OutFile::partial(&p).unwrap();
        f.write_all(b"xyz").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"xyz");
        assert!(!partial.exists());
    }

    #[test]
    fn symlinked_output_replaces_the_target_and_keeps_the_link() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.csv");
        let link = dir.path().join("link.csv");
        std::fs::write(&real, "old").unwrap();
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let mut f = OutFile::temp(&link).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().is_symlink());
        assert_eq!(std::fs::read_to_string(&real).unwrap(), "new");
    }

    #[test]
    fn devices_are_written_straight() {
        let f = OutFile::temp(Path::new("/dev/null")).unwrap();
        assert_eq!(f.writing(), Path::new("/dev/null"));
        f.commit().unwrap();
    }

    #[test]
    fn dev_full_write_error_names_the_cause() {
        let mut f = OutFile::temp(Path::new("/dev/full")).unwrap();
        let e = f
            .write_all(&[0; 100_000])
            .and_then(|()| f.flush())
            .unwrap_err();
        assert_eq!(io_cause(&e), "no space left on device (ENOSPC)");
        assert_eq!(
            f.failure().as_deref(),
            Some("no space left on device (ENOSPC)")
        );
    }

    #[test]
    fn same_file_by_inode_through_links_and_by_name_for_new_files() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let a = d.join("a.mcap");
        std::fs::write(&a, "x").unwrap();
        let hard = d.join("hard.mcap");
        std::fs::hard_link(&a, &hard).unwrap();
        let soft = d.join("soft.mcap");
        std::os::unix::fs::symlink(&a, &soft).unwrap();
        let input = [("the input".to_string(), a.as_path())];
        for out in [&a, &hard, &soft] {
            let e = refuse_same_files(&input, &[("--json".into(), out)]).unwrap_err();
            assert!(e.0.contains("--json") && e.0.contains("the input"), "{e}");
        }
        let other = d.join("b.json");
        refuse_same_files(&input, &[("--json".into(), &other)]).unwrap();
        let dotted = d.join(".").join("b.json");
        let e = refuse_same_files(
            &input,
            &[("--out".into(), &other), ("--json".into(), &dotted)],
        )
        .unwrap_err();
        assert!(e.0.contains("--out") && e.0.contains("--json"), "{e}");
        // Devices are never a clash.
        let null = Path::new("/dev/null");
        refuse_same_files(&[("--rig".into(), null)], &[("--json".into(), null)]).unwrap();
    }
}
