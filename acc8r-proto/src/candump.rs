//! The can-utils `candump -L` log format: a parser, a sans-io line reader and
//! a writer.
//!
//! ```text
//! (1700000000.123456) can0 123#DEADBEEF
//! (1700000000.123789) can0 12345678#0102 R
//! (1700000000.124000) can0 123#R
//! (1700000000.124100) can0 20000004#0004000000000000
//! ```
//!
//! * Timestamp `(seconds.fraction)`: candump writes 6 fraction digits (µs);
//!   1 to 9 are accepted.
//! * Identifier: 3 hex digits for an 11-bit id, 8 for a 29-bit id; an 8-digit
//!   id with `CAN_ERR_FLAG` (0x20000000) set is an error frame.
//! * Payload: up to 8 bytes as hex pairs; `R` (optionally followed by the
//!   length digit) for a remote frame; a trailing `_X` (a raw DLC 9..F on an
//!   8-byte frame) is accepted and ignored.
//! * An optional last field `R` or `T` (received / transmitted), as python-can
//!   writes it.
//! * CAN FD lines (`123##1…`) are recognised and reported as unsupported.
//!
//! Errors name the line number (and column). The writer produces the same
//! format, with 6 fraction digits (the timestamp is truncated to the µs).
//!
//! ```
//! use acc8r_proto::candump::{self, Direction};
//!
//! let rec = candump::parse_line("(1700000000.123456) can0 123#DEADBEEF R", 1).unwrap().unwrap();
//! assert_eq!(rec.timestamp_ns, 1_700_000_000_123_456_000);
//! assert_eq!((rec.frame.id, rec.frame.payload()), (0x123, &[0xDE, 0xAD, 0xBE, 0xEF][..]));
//! assert_eq!(rec.direction, Some(Direction::Received));
//! assert_eq!(candump::format_record(&rec), "(1700000000.123456) can0 123#DEADBEEF R\n");
//! ```

use std::collections::VecDeque;

use std::fmt::Write as _;

use super::frame::{CanFrame, FrameKind, CAN_ERR_FLAG, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use super::stats::{DecodeStats, Detail, PositionUnit, Problem, ProblemKind};
use crate::queued::queued_form;

/// Longest line the reader accepts, newline excluded.
pub const MAX_LINE_LEN: usize = 512;

/// The direction field python-can appends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// `R`: received.
    Received,
    /// `T`: transmitted.
    Transmitted,
}

/// One log line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CandumpRecord {
    /// Timestamp, ns since the Unix epoch (or whatever clock the log used).
    pub timestamp_ns: u64,
    /// Interface name, e.g. `can0`.
    pub interface: String,
    /// The frame.
    pub frame: CanFrame,
    /// The optional direction field.
    pub direction: Option<Direction>,
}

/// One log line, borrowed from the text it was read from: what the reader's
/// allocation-free form ([`CandumpReader::push_lines_with`]) hands out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CandumpLine<'a> {
    /// Timestamp, ns since the Unix epoch (or whatever clock the log used).
    pub timestamp_ns: u64,
    /// Interface name, e.g. `can0`.
    pub interface: &'a str,
    /// The frame.
    pub frame: CanFrame,
    /// The optional direction field.
    pub direction: Option<Direction>,
}

impl CandumpLine<'_> {
    /// The owned record.
    pub fn to_record(&self) -> CandumpRecord {
        CandumpRecord {
            timestamp_ns: self.timestamp_ns,
            interface: self.interface.to_string(),
            frame: self.frame,
            direction: self.direction,
        }
    }
}

/// Whether a line is wrong or just not something this reader handles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CandumpErrorKind {
    /// The line does not follow the format.
    Syntax,
    /// A valid line this reader does not handle (CAN FD).
    Unsupported,
}

/// A line that could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("candump line {line}, column {column}: {message}")]
pub struct CandumpError {
    /// 1-based line number.
    pub line: usize,
    /// 1-based column (characters).
    pub column: usize,
    /// Syntax error or unsupported.
    pub kind: CandumpErrorKind,
    /// What is wrong.
    pub message: String,
}

/// The value of one ASCII hex digit.
fn nibble(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

fn hex_value(s: &str) -> Option<u32> {
    (!s.is_empty() && s.len() <= 8 && s.bytes().all(|b| b.is_ascii_hexdigit()))
        .then(|| u32::from_str_radix(s, 16).ok())
        .flatten()
}

/// Parses one line; `Ok(None)` for a blank line. `line` is the 1-based line
/// number used in errors.
pub fn parse_line(text: &str, line: usize) -> Result<Option<CandumpRecord>, CandumpError> {
    parse_line_borrowed(text, line).map(|r| r.map(|l| l.to_record()))
}

/// Most whitespace-separated fields a line can have (the fifth is an error).
const MAX_FIELDS: usize = 5;

/// [`parse_line`] without allocating for a line that parses: the record
/// borrows its interface name from `text` (errors allocate their message).
pub fn parse_line_borrowed(
    text: &str,
    line: usize,
) -> Result<Option<CandumpLine<'_>>, CandumpError> {
    let text = text.trim_end();
    // 1-based column of the character holding byte `byte` (never slices the
    // text, so an offset inside a multi-byte character cannot panic).
    let col = |byte: usize| {
        text.char_indices()
            .take_while(|&(i, c)| i + c.len_utf8() <= byte)
            .count()
            + 1
    };
    let err = |byte: usize, message: String| CandumpError {
        line,
        column: col(byte),
        kind: CandumpErrorKind::Syntax,
        message,
    };

    // Fields separated by whitespace, with their byte offsets: the first
    // MAX_FIELDS of them (a fifth is already an error).
    let mut fields = [(0usize, ""); MAX_FIELDS];
    let count = if text.is_ascii() {
        split_ascii(text, &mut fields)
    } else {
        split_unicode(text, &mut fields)
    };
    let fields = &fields[..count];
    let Some(&(ts_at, ts)) = fields.first() else {
        return Ok(None);
    };
    let timestamp_ns = parse_timestamp(ts).ok_or_else(|| {
        err(
            ts_at,
            format!("expected a timestamp like `(1700000000.123456)`, found `{ts}`"),
        )
    })?;
    let Some(&(_, interface)) = fields.get(1) else {
        return Err(err(
            text.len(),
            "expected an interface name after the timestamp".to_string(),
        ));
    };
    let Some(&(frame_at, frame_text)) = fields.get(2) else {
        return Err(err(
            text.len(),
            "expected a frame like `123#DEADBEEF` after the interface".to_string(),
        ));
    };
    let frame = parse_frame(frame_text).map_err(|(offset, kind, message)| CandumpError {
        line,
        column: col(frame_at + offset),
        kind,
        message,
    })?;
    let direction = match fields.get(3) {
        None => None,
        Some(&(_, "R")) => Some(Direction::Received),
        Some(&(_, "T")) => Some(Direction::Transmitted),
        Some(&(at, other)) => {
            return Err(err(
                at,
                format!("expected `R`, `T` or the end of the line, found `{other}`"),
            ))
        }
    };
    if let Some(&(at, extra)) = fields.get(4) {
        return Err(err(
            at,
            format!("unexpected `{extra}` at the end of the line"),
        ));
    }
    Ok(Some(CandumpLine {
        timestamp_ns,
        interface,
        frame,
        direction,
    }))
}

/// The line every candump writes, parsed straight from its bytes in one
/// pass: `(SECS.FRAC) IFACE ID#HEX`, optionally ` R` or ` T`, then `\n`,
/// with single spaces, 1–9 fraction digits, a printable ASCII interface, a
/// 3-digit standard or 8-digit extended data-frame identifier and 0–8
/// payload bytes. Returns the record and the bytes used (newline included),
/// or `None` for anything else — another spacing, a remote or error frame,
/// a raw DLC, a line not ended within `bytes`, any mistake — which then
/// takes the general path ([`parse_line_borrowed`]), the one place errors
/// are worded. Where this accepts a line it gives what the general path
/// gives (tested on random and mutated lines).
fn parse_plain(bytes: &[u8]) -> Option<(CandumpLine<'_>, usize)> {
    let mut i = 0;
    let at = |i: usize| bytes.get(i).copied();
    if at(0)? != b'(' {
        return None;
    }
    i += 1;
    let mut secs = 0u64;
    let start = i;
    while let Some(d @ b'0'..=b'9') = at(i) {
        secs = secs.checked_mul(10)?.checked_add(u64::from(d - b'0'))?;
        i += 1;
    }
    if i == start || at(i)? != b'.' {
        return None;
    }
    i += 1;
    let (mut frac, start) = (0u64, i);
    while let Some(d @ b'0'..=b'9') = at(i) {
        frac = frac * 10 + u64::from(d - b'0');
        i += 1;
        if i - start > 9 {
            return None;
        }
    }
    let digits = i - start;
    if digits == 0 || at(i)? != b')' || at(i + 1)? != b' ' {
        return None;
    }
    let timestamp_ns = secs
        .checked_mul(1_000_000_000)?
        .checked_add(frac * 10u64.pow(9 - digits as u32))?;
    i += 2;
    let start = i;
    while let Some(b'!'..=b'~') = at(i) {
        i += 1;
    }
    if i == start || at(i)? != b' ' {
        return None;
    }
    // Printable ASCII: valid UTF-8 by construction.
    let interface = std::str::from_utf8(&bytes[start..i]).ok()?;
    i += 1;
    let (mut id, start) = (0u32, i);
    while let Some(n) = at(i).and_then(nibble) {
        id = id << 4 | u32::from(n);
        i += 1;
        if i - start > 8 {
            return None;
        }
    }
    let extended = match i - start {
        3 if id <= STANDARD_ID_MAX => false,
        8 if id <= EXTENDED_ID_MAX => true,
        _ => return None,
    };
    if at(i)? != b'#' {
        return None;
    }
    i += 1;
    let mut data = [0u8; 8];
    let mut len = 0;
    while let Some(hi) = at(i).and_then(nibble) {
        let lo = at(i + 1).and_then(nibble)?;
        *data.get_mut(len)? = hi << 4 | lo;
        len += 1;
        i += 2;
    }
    let direction = match (at(i)?, at(i + 1)) {
        (b'\n', _) => None,
        (b' ', Some(b'R')) => Some(Direction::Received),
        (b' ', Some(b'T')) => Some(Direction::Transmitted),
        _ => return None,
    };
    if direction.is_some() {
        i += 2;
        if at(i)? != b'\n' {
            return None;
        }
    }
    // A line longer than the general path accepts is its to refuse
    // (`Oversize`), whichever way it would otherwise parse.
    if i > MAX_LINE_LEN {
        return None;
    }
    let frame = CanFrame {
        id,
        extended,
        kind: FrameKind::Data,
        len: len as u8,
        data,
    };
    let line = CandumpLine {
        timestamp_ns,
        interface,
        frame,
        direction,
    };
    Some((line, i + 1))
}

/// Whitespace as `char::is_whitespace` sees it, for ASCII bytes.
fn is_ascii_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | 0x0B | 0x0C | b'\r')
}

/// The fields of an ASCII line, byte by byte; returns how many were stored.
fn split_ascii<'a>(text: &'a str, fields: &mut [(usize, &'a str); MAX_FIELDS]) -> usize {
    let bytes = text.as_bytes();
    let (mut n, mut i) = (0, 0);
    while n < MAX_FIELDS {
        while i < bytes.len() && is_ascii_space(bytes[i]) {
            i += 1;
        }
        if i == bytes.len() {
            break;
        }
        let start = i;
        while i < bytes.len() && !is_ascii_space(bytes[i]) {
            i += 1;
        }
        // ASCII: every byte offset is a character boundary.
        fields[n] = (start, text.get(start..i).unwrap_or_default());
        n += 1;
    }
    n
}

/// The fields of any line, by Unicode whitespace; returns how many were stored.
fn split_unicode<'a>(text: &'a str, fields: &mut [(usize, &'a str); MAX_FIELDS]) -> usize {
    let mut n = 0;
    let mut start = None;
    for (i, c) in text
        .char_indices()
        .chain(std::iter::once((text.len(), ' ')))
    {
        match (c.is_whitespace(), start) {
            (true, Some(s)) => {
                fields[n] = (s, &text[s..i]);
                n += 1;
                start = None;
                if n == MAX_FIELDS {
                    break;
                }
            }
            (false, None) => start = Some(i),
            _ => {}
        }
    }
    n
}

fn parse_timestamp(ts: &str) -> Option<u64> {
    let inner = ts.strip_prefix('(')?.strip_suffix(')')?;
    let (secs, frac) = inner.split_once('.')?;
    if secs.is_empty() || !secs.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = secs.parse().ok()?;
    let nanos: u64 = frac.parse::<u64>().ok()? * 10u64.pow(9 - frac.len() as u32);
    secs.checked_mul(1_000_000_000)?.checked_add(nanos)
}

type FrameError = (usize, CandumpErrorKind, String);

fn parse_frame(s: &str) -> Result<CanFrame, FrameError> {
    let syntax = |at: usize, m: String| (at, CandumpErrorKind::Syntax, m);
    let Some((id_text, rest)) = s.split_once('#') else {
        return Err(syntax(0, format!("expected `ID#DATA`, found `{s}`")));
    };
    let data_at = id_text.len() + 1;
    if rest.starts_with('#') {
        return Err((
            0,
            CandumpErrorKind::Unsupported,
            "CAN FD frames (`##`) are not supported".to_string(),
        ));
    }
    let id = hex_value(id_text)
        .filter(|_| id_text.len() == 3 || id_text.len() == 8)
        .ok_or_else(|| {
            syntax(
                0,
                format!("the identifier must be 3 or 8 hex digits, found `{id_text}`"),
            )
        })?;
    let (id, extended, error) = if id_text.len() == 3 {
        if id > STANDARD_ID_MAX {
            return Err(syntax(
                0,
                format!("11-bit identifier {id:#X} exceeds 0x7FF"),
            ));
        }
        (id, false, false)
    } else if id & CAN_ERR_FLAG != 0 {
        if id & !(CAN_ERR_FLAG | EXTENDED_ID_MAX) != 0 {
            return Err(syntax(
                0,
                format!("error frame identifier {id:#X} has bits above 29 set"),
            ));
        }
        (id & EXTENDED_ID_MAX, true, true)
    } else {
        if id > EXTENDED_ID_MAX {
            return Err(syntax(
                0,
                format!("29-bit identifier {id:#X} exceeds 0x1FFFFFFF"),
            ));
        }
        (id, true, false)
    };
    if let Some(len_text) = rest.strip_prefix('R') {
        let len = match len_text {
            "" => 0,
            t => match t.split_once('_').map_or(t, |(l, _)| l) {
                d if d.len() == 1 && hex_value(d).is_some_and(|v| v <= 8) => {
                    hex_value(d).unwrap_or(0) as u8
                }
                _ => {
                    return Err(syntax(
                        data_at + 1,
                        format!("expected a remote frame length 0..8 after `R`, found `{t}`"),
                    ))
                }
            },
        };
        if error {
            return Err(syntax(
                data_at,
                "an error frame cannot be a remote frame".to_string(),
            ));
        }
        return CanFrame::new_remote(id, extended, len)
            .ok_or_else(|| syntax(0, "invalid remote frame".to_string()));
    }
    let (hex, dlc_suffix) = match rest.split_once('_') {
        Some((h, d)) => (h, Some(d)),
        None => (rest, None),
    };
    if hex.len() % 2 != 0 || hex.len() > 16 {
        return Err(syntax(
            data_at,
            format!("the payload must be 0 to 8 bytes as hex pairs, found `{hex}`"),
        ));
    }
    let mut data = [0u8; 8];
    for (i, d) in data.iter_mut().take(hex.len() / 2).enumerate() {
        let at = 2 * i;
        if let [hi, lo] = hex.as_bytes()[at..at + 2] {
            if let (Some(hi), Some(lo)) = (nibble(hi), nibble(lo)) {
                *d = hi << 4 | lo;
                continue;
            }
        }
        // `get`: a pair that splits a multi-byte character is no hex byte
        // (slicing there would panic).
        *d = hex.get(at..at + 2).and_then(hex_value).ok_or_else(|| {
            let found = String::from_utf8_lossy(&hex.as_bytes()[at..at + 2]);
            syntax(data_at + at, format!("`{found}` is not a hex byte"))
        })? as u8;
    }
    if let Some(d) = dlc_suffix {
        let ok = hex.len() == 16 && d.len() == 1 && hex_value(d).is_some_and(|v| v >= 9);
        if !ok {
            return Err(syntax(
                data_at + hex.len(),
                format!("`_{d}` is not a raw DLC 9..F after 8 bytes"),
            ));
        }
    }
    let len = (hex.len() / 2) as u8;
    let kind = if error {
        FrameKind::Error
    } else {
        FrameKind::Data
    };
    Ok(CanFrame {
        id,
        extended,
        kind,
        len,
        data,
    })
}

/// Appends one record as a log line (with its newline).
pub fn write_record(record: &CandumpRecord, out: &mut String) {
    let secs = record.timestamp_ns / 1_000_000_000;
    let micros = record.timestamp_ns % 1_000_000_000 / 1000;
    let _ = write!(
        out,
        "({secs:010}.{micros:06}) {} {}",
        record.interface, record.frame
    );
    match record.direction {
        Some(Direction::Received) => out.push_str(" R"),
        Some(Direction::Transmitted) => out.push_str(" T"),
        None => {}
    }
    out.push('\n');
}

/// One record as a log line (with its newline).
pub fn format_record(record: &CandumpRecord) -> String {
    let mut s = String::new();
    write_record(record, &mut s);
    s
}

/// What the reader hands out, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum CandumpEvent {
    /// A frame.
    Record(CandumpRecord),
    /// A problem, already counted; `error` says what was wrong with the line
    /// when it was one that did not parse.
    Problem {
        /// The counted problem (its offset is the line number).
        problem: Problem,
        /// The parse error, for the log.
        error: Option<CandumpError>,
    },
}

/// A sans-io reader of a candump log: bytes in chunks, records out. Counts
/// `bad_line`, `unsupported` (CAN FD), `oversize` (a line over
/// [`MAX_LINE_LEN`]) and `truncated` (a last line without newline that does
/// not parse). Positions in its stats are line numbers.
#[derive(Debug, Clone)]
pub struct CandumpReader {
    buf: Vec<u8>,
    line: usize,
    discarding: bool,
    stats: DecodeStats,
    /// Events `push` found, waiting for `poll`.
    pending: VecDeque<CandumpEvent>,
}

impl Default for CandumpReader {
    fn default() -> Self {
        Self::new()
    }
}

impl CandumpReader {
    /// A reader at line 1.
    pub fn new() -> Self {
        Self {
            buf: Vec::with_capacity(128),
            line: 1,
            discarding: false,
            stats: DecodeStats::new(PositionUnit::Line),
            pending: VecDeque::new(),
        }
    }

    /// Totals so far.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    queued_form!(CandumpEvent, bytes);

    /// Feeds the next bytes.
    ///
    /// The callback form of [`push`](Self::push): events go straight to
    /// `out` as they are found, nothing is queued. Events still queued by
    /// `push` go to `out` first, so the forms may be mixed. Each record's
    /// interface name is copied into a `String`; the replay path uses
    /// [`push_lines_with`](Self::push_lines_with), which allocates nothing.
    pub fn push_with(&mut self, bytes: &[u8], out: &mut impl FnMut(CandumpEvent)) {
        self.drain_pending(out);
        self.push_lines_with(bytes, &mut |item| out(item.to_event()));
    }

    /// Feeds the next bytes, handing out records that borrow from `bytes`
    /// (or from the reader's buffer, for a line split across pushes): the
    /// hot path, allocation-free for every line that parses. A line that
    /// lies whole inside `bytes` is parsed where it is, without a copy.
    /// Events still queued by `push` go to `out` first.
    pub fn push_lines_with(&mut self, bytes: &[u8], out: &mut impl FnMut(CandumpItem<'_>)) {
        while let Some(e) = self.pending.pop_front() {
            out(CandumpItem::of_event(&e));
        }
        let mut rest = bytes;
        while !rest.is_empty() {
            // The common line, whole in `bytes`: parsed in one pass.
            if self.buf.is_empty() && !self.discarding {
                if let Some((record, used)) = parse_plain(rest) {
                    self.stats.consumed += used as u64;
                    self.stats.frames += 1;
                    self.line += 1;
                    rest = &rest[used..];
                    out(CandumpItem::Record(record));
                    continue;
                }
            }
            let (seg, newline) = match rest.iter().position(|&b| b == b'\n') {
                Some(i) => (&rest[..i], true),
                None => (rest, false),
            };
            self.stats.consumed += (seg.len() + usize::from(newline)) as u64;
            rest = &rest[seg.len() + usize::from(newline)..];
            let mut parsed = false;
            if !self.discarding {
                if self.buf.len() + seg.len() > MAX_LINE_LEN {
                    self.buf.clear();
                    self.discarding = true;
                    self.stats.frames += 1;
                    let detail = Detail::Length {
                        expected: MAX_LINE_LEN as u32,
                        found: MAX_LINE_LEN as u32 + 1,
                    };
                    let problem =
                        self.stats
                            .record(ProblemKind::Oversize, 1, self.line as u64, detail);
                    out(CandumpItem::Problem {
                        problem,
                        error: None,
                    });
                } else if newline && self.buf.is_empty() {
                    take_line(&mut self.stats, self.line, seg, false, out);
                    parsed = true;
                } else {
                    self.buf.extend_from_slice(seg);
                }
            }
            if newline {
                if !self.discarding && !parsed {
                    take_line(&mut self.stats, self.line, &self.buf, false, out);
                }
                self.discarding = false;
                self.buf.clear();
                self.line += 1;
            }
        }
    }

    /// Ends the log: a last line without newline is parsed; if it does not
    /// parse it is counted as `truncated`.
    ///
    /// The callback form of [`finish`](Self::finish); events still queued by
    /// `push` go to `out` first.
    pub fn finish_with(&mut self, out: &mut impl FnMut(CandumpEvent)) {
        self.drain_pending(out);
        self.finish_lines_with(&mut |item| out(item.to_event()));
    }

    /// [`finish_with`](Self::finish_with) in the borrowing form of
    /// [`push_lines_with`](Self::push_lines_with).
    pub fn finish_lines_with(&mut self, out: &mut impl FnMut(CandumpItem<'_>)) {
        while let Some(e) = self.pending.pop_front() {
            out(CandumpItem::of_event(&e));
        }
        if !self.discarding && !self.buf.is_empty() {
            take_line(&mut self.stats, self.line, &self.buf, true, out);
        }
        self.buf.clear();
        self.discarding = false;
    }
}

/// What [`CandumpReader::push_lines_with`] hands out: a [`CandumpEvent`]
/// whose record borrows its interface name.
#[derive(Debug, Clone, PartialEq)]
pub enum CandumpItem<'a> {
    /// A frame.
    Record(CandumpLine<'a>),
    /// A problem, as [`CandumpEvent::Problem`].
    Problem {
        /// The counted problem (its offset is the line number).
        problem: Problem,
        /// The parse error, for the log.
        error: Option<CandumpError>,
    },
}

impl CandumpItem<'_> {
    /// The owned event.
    pub fn to_event(&self) -> CandumpEvent {
        match self {
            CandumpItem::Record(line) => CandumpEvent::Record(line.to_record()),
            CandumpItem::Problem { problem, error } => CandumpEvent::Problem {
                problem: *problem,
                error: error.clone(),
            },
        }
    }

    fn of_event(event: &CandumpEvent) -> CandumpItem<'_> {
        match event {
            CandumpEvent::Record(r) => CandumpItem::Record(CandumpLine {
                timestamp_ns: r.timestamp_ns,
                interface: &r.interface,
                frame: r.frame,
                direction: r.direction,
            }),
            CandumpEvent::Problem { problem, error } => CandumpItem::Problem {
                problem: *problem,
                error: error.clone(),
            },
        }
    }
}

/// Parses one complete line (newline removed) and hands out its record or
/// counts its problem.
fn take_line(
    stats: &mut DecodeStats,
    line: usize,
    bytes: &[u8],
    last: bool,
    out: &mut impl FnMut(CandumpItem<'_>),
) {
    let parsed = match std::str::from_utf8(bytes) {
        Ok(text) => parse_line_borrowed(text, line),
        Err(e) => Err(CandumpError {
            line,
            column: e.valid_up_to() + 1,
            kind: CandumpErrorKind::Syntax,
            message: "the line is not UTF-8 text".to_string(),
        }),
    };
    match parsed {
        Ok(None) => {}
        Ok(Some(record)) => {
            stats.frames += 1;
            out(CandumpItem::Record(record));
        }
        Err(error) => {
            stats.frames += 1;
            let kind = match (error.kind, last) {
                (CandumpErrorKind::Unsupported, _) => ProblemKind::Unsupported,
                (CandumpErrorKind::Syntax, true) => ProblemKind::Truncated,
                (CandumpErrorKind::Syntax, false) => ProblemKind::BadLine,
            };
            let problem = stats.record(kind, 1, line as u64, Detail::None);
            out(CandumpItem::Problem {
                problem,
                error: Some(error),
            });
        }
    }
}

/// Reads a whole log.
pub fn read_all(bytes: &[u8]) -> (Vec<CandumpEvent>, DecodeStats) {
    crate::queued::decode_whole(CandumpReader::new(), bytes)
}

crate::queued::byte_decoder!(CandumpReader, CandumpEvent);

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    fn frame_of(line: &str) -> CanFrame {
        match parse_line(line, 1) {
            Ok(Some(r)) => r.frame,
            other => panic!("{line}: {other:?}"),
        }
    }

    fn error_of(line: &str) -> CandumpError {
        match parse_line(line, 7) {
            Err(e) => e,
            other => panic!("{line}: {other:?}"),
        }
    }

    #[test]
    fn parses_every_kind_of_line() {
        assert_eq!(
            frame_of("(1.000001) can0 123#"),
            CanFrame::new(0x123, &[]).unwrap()
        );
        assert_eq!(
            frame_of("(1.5) vcan0 00000123#0102"),
            CanFrame::new_extended(0x123, &[1, 2]).unwrap()
        );
        assert_eq!(
            frame_of("(1.5) can0 1FFFFFFF#ff"),
            CanFrame::new_extended(0x1FFF_FFFF, &[0xFF]).unwrap()
        );
        assert_eq!(
            frame_of("(1.5) can0 123#R"),
            CanFrame::new_remote(0x123, false, 0).unwrap()
        );
        assert_eq!(
            frame_of("(1.5) can0 123#R8"),
            CanFrame::new_remote(0x123, false, 8).unwrap()
        );
        assert_eq!(
            frame_of("(1.5) can0 12345678#R2"),
            CanFrame::new_remote(0x1234_5678, true, 2).unwrap()
        );
        assert_eq!(
            frame_of("(1.5) can0 20000004#0004000000000000"),
            CanFrame::new_error(4, &[0, 4, 0, 0, 0, 0, 0, 0]).unwrap()
        );
        assert_eq!(
            frame_of("(1.5) can0 123#1122334455667788_9"),
            CanFrame::new(0x123, &[0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88]).unwrap()
        );
        let r = parse_line("(1700000000.123456) can0 123#DEADBEEF T\r", 1)
            .unwrap()
            .unwrap();
        assert_eq!(
            (r.timestamp_ns, r.interface.as_str(), r.direction),
            (
                1_700_000_000_123_456_000,
                "can0",
                Some(Direction::Transmitted)
            )
        );
        let r = parse_line("(0.123456789) can0 123#", 1).unwrap().unwrap();
        assert_eq!(r.timestamp_ns, 123_456_789);
        assert_eq!(parse_line("   ", 3), Ok(None));
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = error_of("(1.5) can0 123##1DEADBEEF");
        assert_eq!((e.line, e.kind), (7, CandumpErrorKind::Unsupported));
        let e = error_of("1.5 can0 123#00");
        assert_eq!((e.column, e.kind), (1, CandumpErrorKind::Syntax));
        assert!(
            e.to_string()
                .starts_with("candump line 7, column 1: expected a timestamp"),
            "{e}"
        );
        assert_eq!(error_of("(1.5) can0 1234#00").column, 12);
        assert_eq!(error_of("(1.5) can0 800#00").column, 12);
        assert_eq!(error_of("(1.5) can0 123#0").column, 16);
        assert_eq!(error_of("(1.5) can0 123#00GG").column, 18);
        assert_eq!(error_of("(1.5) can0 123#001122334455667788").column, 16);
        assert_eq!(error_of("(1.5) can0 123#R9").column, 17);
        assert_eq!(error_of("(1.5) can0 123#00 X").column, 19);
        assert_eq!(error_of("(1.5) can0 123#00 R extra").column, 21);
        assert_eq!(error_of("(1.5) can0").column, 11);
        // A multi-byte character inside the payload (found by `cargo fuzz run
        // candump`: slicing the hex by bytes used to panic there).
        let e = error_of("(1.5) can0 123#0é0");
        assert_eq!(e.column, 16);
        assert!(e.message.contains("is not a hex byte"), "{e}");
        let e = error_of("(1.5) can0 123#00é");
        assert_eq!(e.column, 18);
        assert!(e.message.contains("`é` is not a hex byte"), "{e}");
        assert_eq!(error_of("(1.5) can0 12é#00").column, 12);
        assert_eq!(error_of("(1.5) can0 123").column, 12);
        assert_eq!(error_of("(1.5) can0 40000000#00").column, 12);
        assert_eq!(error_of("(1.5) can0 123#00_9").column, 18);
        assert_eq!(error_of("(1.) can0 123#00").column, 1);
        assert_eq!(error_of("(1.1234567890) can0 123#00").column, 1);
    }

    #[test]
    fn ascii_field_split_matches_the_unicode_one() {
        // Lines of ASCII bytes weighted to whitespace (all six ASCII bytes
        // `char::is_whitespace` accepts) and field characters: the byte
        // splitter must cut exactly where the char splitter does.
        let alphabet = b" \t\x0B\x0C\r\n()#.R T0123456789abcdefABCDEFxz_";
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        for _ in 0..20_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let len = (state % 40) as usize;
            let mut line = String::new();
            for k in 0..len {
                let r = state.rotate_left(k as u32 * 5);
                line.push(char::from(alphabet[(r % alphabet.len() as u64) as usize]));
            }
            let (mut a, mut b) = ([(0, ""); MAX_FIELDS], [(0, ""); MAX_FIELDS]);
            let (na, nb) = (split_ascii(&line, &mut a), split_unicode(&line, &mut b));
            assert_eq!((na, &a[..na]), (nb, &b[..nb]), "{line:?}");
        }
    }

    #[test]
    fn the_one_pass_parser_agrees_with_the_general_one() {
        // Well-formed lines (every id width, payload length and direction)
        // must take the fast path; those and random mutations of them,
        // wherever the fast path accepts one, must give the general
        // parser's record and use the whole line.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let alphabet = b" \t\r()#._RT0123456789abcdefABCDEFxz\xC3\xA9";
        let (mut fast, mut total) = (0, 0);
        for n in 0..40_000 {
            let r = next();
            let secs = match r % 4 {
                0 => "0".to_string(),
                1 => ((r >> 8) % 10_000_000_000).to_string(),
                2 => "18446744073".to_string(),
                _ => "99999999999999999999".to_string(),
            };
            let frac = &"123456789"[..1 + (r >> 3) as usize % 9];
            let iface = ["can0", "vcan12", "x", "é"][(r >> 12) as usize % 4];
            let id = match (r >> 16) % 5 {
                0 => format!("{:03X}", (r >> 20) % 0x800),
                1 => format!("{:03x}", (r >> 20) % 0x1000),
                2 => format!("{:08X}", (r >> 20) % 0x2000_0000),
                3 => format!("{:08x}", r >> 32),
                _ => format!("{:X}", (r >> 20) % 0x10_0000),
            };
            let payload: String = (0..(r >> 40) % 9)
                .map(|k| format!("{:02X}", (r >> (k * 3)) as u8))
                .collect();
            let dir = ["", " R", " T"][(r >> 44) as usize % 3];
            let good = format!("({secs}.{frac}) {iface} {id}#{payload}{dir}");
            let mut bytes = good.clone().into_bytes();
            // Half the lines: one to three random byte edits.
            if n % 2 == 1 {
                for _ in 0..1 + next() % 3 {
                    let (at, b) = (next() as usize % (bytes.len() + 1), next());
                    let c = alphabet[(b % alphabet.len() as u64) as usize];
                    match b >> 60 {
                        0..=5 if at < bytes.len() => bytes[at] = c,
                        6..=10 => bytes.insert(at.min(bytes.len()), c),
                        _ if at < bytes.len() => {
                            bytes.remove(at);
                        }
                        _ => {}
                    }
                }
            }
            bytes.push(b'\n');
            total += 1;
            let general = std::str::from_utf8(&bytes[..bytes.len() - 1])
                .ok()
                .map(|t| parse_line_borrowed(t, 1));
            match parse_plain(&bytes) {
                Some((line, used)) => {
                    fast += 1;
                    assert_eq!(used, bytes.len(), "{:?}", String::from_utf8_lossy(&bytes));
                    assert_eq!(
                        general,
                        Some(Ok(Some(line))),
                        "{:?}",
                        String::from_utf8_lossy(&bytes)
                    );
                }
                None => {
                    let plain = n % 2 == 0
                        && iface != "é"
                        && secs.len() < 20
                        && secs != "18446744073"
                        && (r >> 16) % 5 != 4
                        && !((r >> 16) % 5 == 1 && (r >> 20) % 0x1000 > 0x7FF)
                        && !((r >> 16) % 5 == 3 && (r >> 32) > 0x1FFF_FFFF);
                    assert!(!plain, "well-formed {good:?} missed the fast path");
                }
            }
        }
        assert!(fast > total / 8, "{fast} of {total} on the fast path");
    }

    #[test]
    fn writer_round_trips() {
        let lines = "(1700000000.000001) can0 123#DEADBEEF\n\
                     (1700000000.000002) can0 1ABCDEF0#\n\
                     (1700000000.000003) vcan1 7FF#R R\n\
                     (1700000000.000004) can0 456#R3 T\n\
                     (0000000000.000005) can0 20000004#0004000000000000\n";
        let (events, stats) = read_all(lines.as_bytes());
        assert!(stats.is_clean(), "{stats}");
        let mut out = String::new();
        for e in &events {
            if let CandumpEvent::Record(r) = e {
                write_record(r, &mut out);
            }
        }
        assert_eq!(out, lines);
    }

    #[test]
    fn reader_counts_problems_by_line() {
        let log = b"(1.0) can0 123#00\n\ngarbage\n(1.1) can0 123##0\r\n(1.2) can0 123#01\n\xFF\xFE\n(1.3) can0 12";
        let (events, stats) = read_all(log);
        let recs: Vec<_> = events
            .iter()
            .filter_map(|e| {
                if let CandumpEvent::Record(r) = e {
                    Some(r.frame)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(
            recs,
            [
                CanFrame::new(0x123, &[0]).unwrap(),
                CanFrame::new(0x123, &[1]).unwrap()
            ]
        );
        assert_eq!(stats.count(ProblemKind::BadLine), 2);
        assert_eq!(
            stats.get(ProblemKind::BadLine).first.map(|o| o.offset),
            Some(3)
        );
        assert_eq!(stats.count(ProblemKind::Unsupported), 1);
        assert_eq!(
            stats.get(ProblemKind::Unsupported).first.map(|o| o.offset),
            Some(4)
        );
        assert_eq!(stats.count(ProblemKind::Truncated), 1);
        let mut long = vec![b'x'; MAX_LINE_LEN + 10];
        long.extend(b"\n(2.0) can0 123#\n");
        let (events, stats) = read_all(&long);
        assert_eq!(stats.count(ProblemKind::Oversize), 1);
        assert!(matches!(events.last(), Some(CandumpEvent::Record(_))));
        // A well-formed line that is too long (a 600-byte interface name)
        // is oversize too, not taken by the one-pass parser.
        let mut long = b"(1.0) ".to_vec();
        long.extend(vec![b'c'; 600]);
        long.extend(b" 123#01\n(2.0) can0 123#\n");
        let (events, stats) = read_all(&long);
        assert_eq!(stats.count(ProblemKind::Oversize), 1, "{events:?}");
        let records = events
            .iter()
            .filter(|e| matches!(e, CandumpEvent::Record(_)));
        assert_eq!(records.count(), 1, "only the short line is a record");
        // Chunking does not matter.
        for size in 1..log.len() {
            let mut r = CandumpReader::new();
            let mut ev = Vec::new();
            for c in log.chunks(size) {
                r.push_with(c, &mut |e| ev.push(e));
            }
            r.finish_with(&mut |e| ev.push(e));
            assert_eq!(ev, read_all(log).0, "chunk size {size}");
        }
    }
}
