//! SLCAN (Lawicel ASCII) line codec, sans-io: bytes from a serial CAN adapter
//! in, frames and replies out; frames and setup commands out as bytes.
//!
//! Lines the adapter sends, each ended by `\r` (CR):
//!
//! | line | meaning |
//! |------|---------|
//! | `tIIILDD…[SSSS]` | data frame, 11-bit id `III`, DLC `L`, `2·L` hex data, optional timestamp |
//! | `TIIIIIIIILDD…[SSSS]` | data frame, 29-bit id |
//! | `rIIIL[SSSS]`, `RIIIIIIIIL[SSSS]` | remote frames |
//! | (empty) | the last command was accepted |
//! | `z`, `Z` | a transmitted standard / extended frame was accepted |
//! | other (`V1013`, `F00`, …) | a reply to a query, handed out as [`SlcanEvent::Reply`] |
//!
//! The adapter answers a command it refuses with BELL (0x07) instead of CR:
//! [`SlcanEvent::Refused`], counted as `adapter_error`. The timestamp `SSSS`
//! (present after [`TIMESTAMPS_ON`]) is the adapter's millisecond counter,
//! 0..60 000, wrapping each minute. Hex digits may be upper or lower case; `\n`
//! bytes are ignored (some adapters send CR LF).
//!
//! As for the UART, the decoder discards bytes before the first CR (counted as
//! `garbage_before_sync`) unless built with
//! [`SlcanDecoder::at_line_boundary`], counts lines longer than any valid line
//! as `oversize`, and gives the same output however the bytes are chunked.
//! Like every decoder here it has the queued form (`push`, `poll`, `finish`)
//! and the allocation-free callback form (`push_with`, `finish_with`).
//!
//! The adapter's open handshake (`C`, `Sn`, `O`) is a sans-io state machine
//! of its own: [`SlcanSetup`] in [`setup`]; the close is [`CLOSE`], no reply
//! waited for.
//!
//! ```
//! use acc8r_proto::frame::CanFrame;
//! use acc8r_proto::slcan::{self, SlcanDecoder, SlcanEvent};
//!
//! let mut wire = b"\r".to_vec();
//! slcan::encode_frame(&CanFrame::new(0x120, &[1, 2, 3]).unwrap(), None, &mut wire).unwrap();
//! assert_eq!(wire, b"\rt1203010203\r");
//! let mut decoder = SlcanDecoder::new();
//! let mut frames = Vec::new();
//! decoder.push(&wire);
//! while let Some(e) = decoder.poll() {
//!     if let SlcanEvent::Frame { frame, .. } = e {
//!         frames.push(frame);
//!     }
//! }
//! assert_eq!(frames, [CanFrame::new(0x120, &[1, 2, 3]).unwrap()]);
//! ```

use std::collections::VecDeque;

use crate::frame::{CanFrame, FrameKind, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use crate::queued::queued_form;
use crate::stats::{DecodeStats, Detail, PositionUnit, Problem, ProblemKind};

pub mod setup;

pub use setup::{Reply, SetupConfig, SetupError, SetupState, SetupStep, SlcanSetup};

/// Open the channel: `O\r`.
pub const OPEN: &[u8] = b"O\r";
/// Close the channel: `C\r`.
pub const CLOSE: &[u8] = b"C\r";
/// Timestamps on: `Z1\r`.
pub const TIMESTAMPS_ON: &[u8] = b"Z1\r";
/// Timestamps off: `Z0\r`.
pub const TIMESTAMPS_OFF: &[u8] = b"Z0\r";
/// Longest line the decoder accepts, CR excluded: `T` + 8 + 1 + 16 + 4.
pub const MAX_LINE_LEN: usize = 30;

/// The standard bit rates of the `Sn` command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Bitrate {
    /// `S0`: 10 kbit/s.
    S0,
    /// `S1`: 20 kbit/s.
    S1,
    /// `S2`: 50 kbit/s.
    S2,
    /// `S3`: 100 kbit/s.
    S3,
    /// `S4`: 125 kbit/s.
    S4,
    /// `S5`: 250 kbit/s.
    S5,
    /// `S6`: 500 kbit/s.
    S6,
    /// `S7`: 800 kbit/s.
    S7,
    /// `S8`: 1 Mbit/s (the ACC8-R default).
    S8,
}

impl Bitrate {
    const ALL: [(Bitrate, u32); 9] = [
        (Bitrate::S0, 10_000),
        (Bitrate::S1, 20_000),
        (Bitrate::S2, 50_000),
        (Bitrate::S3, 100_000),
        (Bitrate::S4, 125_000),
        (Bitrate::S5, 250_000),
        (Bitrate::S6, 500_000),
        (Bitrate::S7, 800_000),
        (Bitrate::S8, 1_000_000),
    ];

    /// The code for a bit rate in bit/s, `None` if SLCAN has none.
    pub fn from_bps(bps: u32) -> Option<Self> {
        Self::ALL.iter().find(|(_, b)| *b == bps).map(|(r, _)| *r)
    }

    /// Bit rate, bit/s.
    pub fn bps(self) -> u32 {
        Self::ALL[self as usize].1
    }

    /// The setup command, e.g. `S8\r`.
    pub fn command(self) -> [u8; 3] {
        [b'S', b'0' + self as u8, b'\r']
    }
}

/// Why a frame cannot be written as SLCAN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SlcanEncodeError {
    /// SLCAN has no way to send error frames.
    #[error("SLCAN cannot send error frames")]
    ErrorFrame,
    /// The frame's identifier or length is out of range.
    #[error("invalid frame: id {id:#X} (extended: {extended}), length {len}")]
    InvalidFrame {
        /// Identifier.
        id: u32,
        /// 29-bit format.
        extended: bool,
        /// Length.
        len: u8,
    },
}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

/// Appends a frame as an SLCAN line (`t…\r`, `T…\r`, `r…\r`, `R…\r`), with an
/// optional timestamp (ms, sent modulo 60 000) as an adapter would send it.
pub fn encode_frame(
    frame: &CanFrame,
    timestamp_ms: Option<u16>,
    out: &mut Vec<u8>,
) -> Result<(), SlcanEncodeError> {
    if frame.kind == FrameKind::Error {
        return Err(SlcanEncodeError::ErrorFrame);
    }
    if !frame.is_valid() {
        return Err(SlcanEncodeError::InvalidFrame {
            id: frame.id,
            extended: frame.extended,
            len: frame.len,
        });
    }
    let remote = frame.kind == FrameKind::Remote;
    let (cmd, digits) = match (remote, frame.extended) {
        (false, false) => (b't', 3),
        (false, true) => (b'T', 8),
        (true, false) => (b'r', 3),
        (true, true) => (b'R', 8),
    };
    out.push(cmd);
    for i in (0..digits).rev() {
        out.push(HEX[((frame.id >> (4 * i)) & 0xF) as usize]);
    }
    out.push(b'0' + frame.len);
    for b in frame.payload() {
        out.push(HEX[usize::from(b >> 4)]);
        out.push(HEX[usize::from(b & 0xF)]);
    }
    if let Some(ts) = timestamp_ms {
        let ts = ts % 60_000;
        for i in (0..4).rev() {
            out.push(HEX[usize::from((ts >> (4 * i)) & 0xF)]);
        }
    }
    out.push(b'\r');
    Ok(())
}

/// A reply line that is neither a frame nor an acknowledgement, e.g. `V1013`.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SlcanReply {
    bytes: [u8; MAX_LINE_LEN],
    len: u8,
}

impl SlcanReply {
    /// The line without its CR.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }

    /// The line as text (replies are printable ASCII).
    pub fn as_str(&self) -> &str {
        std::str::from_utf8(self.as_bytes()).unwrap_or("")
    }
}

impl std::fmt::Debug for SlcanReply {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SlcanReply({:?})", self.as_str())
    }
}

/// What the decoder hands out, in stream order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SlcanEvent {
    /// A received frame, with the adapter's timestamp if it sends them.
    Frame {
        /// The frame.
        frame: CanFrame,
        /// Adapter time, ms (0..60 000, wrapping).
        timestamp_ms: Option<u16>,
    },
    /// An empty line: the last command was accepted.
    Accepted,
    /// `z` / `Z`: a frame the host sent was accepted for transmission.
    Transmitted {
        /// `Z`: an extended frame.
        extended: bool,
    },
    /// BELL: the adapter refused the last command (also counted).
    Refused,
    /// Any other line, e.g. a version or status reply.
    Reply(SlcanReply),
    /// A problem, already counted in the decoder's [`DecodeStats`].
    Problem(Problem),
}

/// A problem as the decoder hands it out.
impl From<Problem> for SlcanEvent {
    fn from(p: Problem) -> Self {
        SlcanEvent::Problem(p)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sync {
    Searching,
    InLine,
    Discarding,
}

/// The sans-io SLCAN decoder. Positions in its stats are byte offsets.
#[derive(Debug, Clone)]
pub struct SlcanDecoder {
    line: [u8; MAX_LINE_LEN],
    len: usize,
    sync: Sync,
    line_start: u64,
    garbage: u64,
    stats: DecodeStats,
    /// Events `push` found, waiting for `poll`.
    pending: VecDeque<SlcanEvent>,
}

impl Default for SlcanDecoder {
    fn default() -> Self {
        Self::new()
    }
}

fn hex(digits: &[u8]) -> Option<u32> {
    let mut v = 0u32;
    for &d in digits {
        v = (v << 4) | char::from(d).to_digit(16)?;
    }
    Some(v)
}

impl SlcanDecoder {
    /// A decoder for a stream that may start mid-line.
    pub fn new() -> Self {
        Self {
            line: [0; MAX_LINE_LEN],
            len: 0,
            sync: Sync::Searching,
            line_start: 0,
            garbage: 0,
            stats: DecodeStats::new(PositionUnit::Byte),
            pending: VecDeque::new(),
        }
    }

    /// A decoder for a stream known to start at a line boundary (e.g. right
    /// after opening a closed adapter).
    pub fn at_line_boundary() -> Self {
        Self {
            sync: Sync::InLine,
            ..Self::new()
        }
    }

    /// Totals so far (`samples` stays 0: this decoder yields frames).
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    queued_form!(SlcanEvent, bytes);

    /// Feeds the next bytes.
    ///
    /// The hot-path form of [`push`](Self::push): events go straight to
    /// `out` as they are found, nothing is queued or allocated. Events still
    /// queued by `push` go to `out` first, so the forms may be mixed.
    pub fn push_with(&mut self, bytes: &[u8], out: &mut impl FnMut(SlcanEvent)) {
        self.drain_pending(out);
        for &b in bytes {
            let offset = self.stats.consumed;
            self.stats.consumed += 1;
            match (self.sync, b) {
                (_, b'\n') => {}
                (Sync::Searching, b'\r') => {
                    if self.garbage > 0 {
                        let n = self.garbage;
                        self.garbage = 0;
                        self.stats
                            .report(ProblemKind::GarbageBeforeSync, n, 0, Detail::None, out);
                    }
                    self.start_line(offset + 1);
                }
                (Sync::Searching, _) => self.garbage += 1,
                (Sync::Discarding, b'\r') => self.start_line(offset + 1),
                (Sync::Discarding, _) => {}
                (Sync::InLine, b'\r') => {
                    self.stats.frames += 1;
                    self.line(out);
                    self.start_line(offset + 1);
                }
                (Sync::InLine, 0x07) => {
                    if self.len > 0 {
                        self.stats.frames += 1;
                        self.stats.report(
                            ProblemKind::BadLine,
                            1,
                            self.line_start,
                            Detail::None,
                            out,
                        );
                    }
                    self.stats
                        .report(ProblemKind::AdapterError, 1, offset, Detail::None, out);
                    out(SlcanEvent::Refused);
                    self.start_line(offset + 1);
                }
                (Sync::InLine, _) => {
                    if self.len == MAX_LINE_LEN {
                        self.stats.frames += 1;
                        let detail = Detail::Length {
                            expected: MAX_LINE_LEN as u32,
                            found: MAX_LINE_LEN as u32 + 1,
                        };
                        self.stats
                            .report(ProblemKind::Oversize, 1, self.line_start, detail, out);
                        self.sync = Sync::Discarding;
                    } else {
                        self.line[self.len] = b;
                        self.len += 1;
                    }
                }
            }
        }
    }

    /// Ends the stream: a line without its CR is counted as `truncated`.
    ///
    /// The callback form of [`finish`](Self::finish); events still queued by
    /// `push` go to `out` first.
    pub fn finish_with(&mut self, out: &mut impl FnMut(SlcanEvent)) {
        self.drain_pending(out);
        match self.sync {
            Sync::Searching if self.garbage > 0 => {
                let n = self.garbage;
                self.garbage = 0;
                self.stats
                    .report(ProblemKind::GarbageBeforeSync, n, 0, Detail::None, out);
            }
            Sync::InLine if self.len > 0 => {
                self.stats.frames += 1;
                self.stats.report(
                    ProblemKind::Truncated,
                    1,
                    self.line_start,
                    Detail::None,
                    out,
                );
            }
            _ => {}
        }
        self.len = 0;
        self.sync = Sync::Searching;
    }

    fn start_line(&mut self, at: u64) {
        self.sync = Sync::InLine;
        self.len = 0;
        self.line_start = at;
    }

    fn line(&mut self, out: &mut impl FnMut(SlcanEvent)) {
        let line = self.line;
        let line = &line[..self.len];
        let at = self.line_start;
        let Some(&cmd) = line.first() else {
            return out(SlcanEvent::Accepted);
        };
        let (extended, remote) = match cmd {
            b't' => (false, false),
            b'T' => (true, false),
            b'r' => (false, true),
            b'R' => (true, true),
            b'z' | b'Z' if line.len() == 1 => {
                return out(SlcanEvent::Transmitted {
                    extended: cmd == b'Z',
                })
            }
            0x21..=0x7E if line.iter().all(|b| (0x20..=0x7E).contains(b)) => {
                let mut reply = SlcanReply {
                    bytes: [0; MAX_LINE_LEN],
                    len: line.len() as u8,
                };
                reply.bytes[..line.len()].copy_from_slice(line);
                return out(SlcanEvent::Reply(reply));
            }
            _ => {
                return self
                    .stats
                    .report(ProblemKind::BadLine, 1, at, Detail::None, out)
            }
        };
        let id_digits = if extended { 8 } else { 3 };
        let (Some(id), Some(dlc)) = (
            line.get(1..1 + id_digits).and_then(hex),
            line.get(1 + id_digits..2 + id_digits).and_then(hex),
        ) else {
            return self
                .stats
                .report(ProblemKind::BadLine, 1, at, Detail::None, out);
        };
        let max = if extended {
            EXTENDED_ID_MAX
        } else {
            STANDARD_ID_MAX
        };
        if id > max {
            return self.stats.report(
                ProblemKind::BadLine,
                1,
                at,
                Detail::Id { id, extended },
                out,
            );
        }
        if dlc > 8 {
            return self.stats.report(
                ProblemKind::BadDlc,
                1,
                at,
                Detail::Length {
                    expected: 8,
                    found: dlc,
                },
                out,
            );
        }
        let head = 2 + id_digits;
        let data_digits = if remote { 0 } else { 2 * dlc as usize };
        let tail = line.len() - head;
        if tail != data_digits && tail != data_digits + 4 {
            let detail = Detail::Length {
                expected: (head + data_digits) as u32,
                found: line.len() as u32,
            };
            return self
                .stats
                .report(ProblemKind::BadLength, 1, at, detail, out);
        }
        let mut data = [0u8; 8];
        for (i, d) in data.iter_mut().take(data_digits / 2).enumerate() {
            match hex(&line[head + 2 * i..head + 2 * i + 2]) {
                Some(v) => *d = v as u8,
                None => {
                    return self
                        .stats
                        .report(ProblemKind::BadLine, 1, at, Detail::None, out)
                }
            }
        }
        let timestamp_ms = if tail == data_digits + 4 {
            match hex(&line[head + data_digits..]) {
                Some(v) => Some(v as u16),
                None => {
                    return self
                        .stats
                        .report(ProblemKind::BadLine, 1, at, Detail::None, out)
                }
            }
        } else {
            None
        };
        let kind = if remote {
            FrameKind::Remote
        } else {
            FrameKind::Data
        };
        let frame = CanFrame {
            id,
            extended,
            kind,
            len: dlc as u8,
            data,
        };
        out(SlcanEvent::Frame {
            frame,
            timestamp_ms,
        });
    }
}

/// Decodes a whole stream (with [`SlcanDecoder::new`], then `finish`).
pub fn decode_all(bytes: &[u8]) -> (Vec<SlcanEvent>, DecodeStats) {
    crate::queued::decode_whole(SlcanDecoder::new(), bytes)
}

crate::queued::byte_decoder!(SlcanDecoder, SlcanEvent);

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    fn frames(events: &[SlcanEvent]) -> Vec<(CanFrame, Option<u16>)> {
        events
            .iter()
            .filter_map(|e| match e {
                SlcanEvent::Frame {
                    frame,
                    timestamp_ms,
                } => Some((*frame, *timestamp_ms)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn setup_commands() {
        assert_eq!(&Bitrate::S8.command(), b"S8\r");
        assert_eq!(&Bitrate::S0.command(), b"S0\r");
        assert_eq!(Bitrate::from_bps(1_000_000), Some(Bitrate::S8));
        assert_eq!(Bitrate::from_bps(125_000).map(Bitrate::bps), Some(125_000));
        assert_eq!(Bitrate::from_bps(1), None);
        assert_eq!(
            (OPEN, CLOSE, TIMESTAMPS_ON),
            (&b"O\r"[..], &b"C\r"[..], &b"Z1\r"[..])
        );
    }

    /// Lines written by hand from the Lawicel protocol description.
    #[test]
    fn hand_written_lines() {
        let input = b"\rt12080520000100020003\rT1ABCDEF022A0B\rt7FF0\rr1238\rR000001230\r\
                      t12030102031F40\rt1202aBcD\r\rz\rZ\rV1013\r\x07";
        let (events, stats) = decode_all(input);
        let f = frames(&events);
        assert_eq!(
            f[0],
            (
                CanFrame::new(0x120, &[0x05, 0x20, 0x00, 0x01, 0x00, 0x02, 0x00, 0x03]).unwrap(),
                None
            )
        );
        assert_eq!(
            f[1],
            (
                CanFrame::new_extended(0x1ABC_DEF0, &[0x2A, 0x0B]).unwrap(),
                None
            )
        );
        assert_eq!(f[2], (CanFrame::new(0x7FF, &[]).unwrap(), None));
        assert_eq!(f[3], (CanFrame::new_remote(0x123, false, 8).unwrap(), None));
        assert_eq!(f[4], (CanFrame::new_remote(0x123, true, 0).unwrap(), None));
        assert_eq!(
            f[5],
            (CanFrame::new(0x120, &[1, 2, 3]).unwrap(), Some(0x1F40))
        );
        assert_eq!(f[6], (CanFrame::new(0x120, &[0xAB, 0xCD]).unwrap(), None));
        assert_eq!(f.len(), 7);
        let rest: Vec<_> = events
            .iter()
            .filter(|e| !matches!(e, SlcanEvent::Frame { .. }))
            .collect();
        assert_eq!(rest.len(), 6, "{rest:?}");
        assert_eq!(*rest[0], SlcanEvent::Accepted);
        assert_eq!(*rest[1], SlcanEvent::Transmitted { extended: false });
        assert_eq!(*rest[2], SlcanEvent::Transmitted { extended: true });
        assert!(matches!(rest[3], SlcanEvent::Reply(r) if r.as_str() == "V1013"));
        assert!(matches!(rest[4], SlcanEvent::Problem(p) if p.kind == ProblemKind::AdapterError));
        assert_eq!(*rest[5], SlcanEvent::Refused);
        assert_eq!(stats.count(ProblemKind::AdapterError), 1);
        assert_eq!(stats.total_events(), 1, "{stats}");
    }

    #[test]
    fn bad_lines_are_counted() {
        let input = b"junk\rt12\rt1209\rt800\rt12020102FF\rt1202GG00\rT200000000\rt12010\r\x01\r\
                      t1201AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA\rt1200\rt12";
        let (events, stats) = decode_all(input);
        assert_eq!(
            frames(&events),
            [(CanFrame::new(0x120, &[]).unwrap(), None)]
        );
        assert_eq!(stats.count(ProblemKind::GarbageBeforeSync), 4);
        // t12 (short), t800 (id > 0x7FF), t1202GG00 (hex), T200000000 (id > 29 bits), \x01
        assert_eq!(stats.count(ProblemKind::BadLine), 5, "{stats}");
        assert_eq!(stats.count(ProblemKind::BadDlc), 1, "{stats}"); // t1209
        assert_eq!(stats.count(ProblemKind::BadLength), 2, "{stats}"); // t12020102FF, t12010
        assert_eq!(stats.count(ProblemKind::Oversize), 1, "{stats}");
        assert_eq!(stats.count(ProblemKind::Truncated), 1, "{stats}");
        let first_bad = stats.get(ProblemKind::BadLine).first.map(|o| o.offset);
        assert_eq!(first_bad, Some(5));
    }

    #[test]
    fn encode_decode_round_trip() {
        let frames_in = [
            CanFrame::new(0x000, &[]).unwrap(),
            CanFrame::new(0x7FF, &[0xFF; 8]).unwrap(),
            CanFrame::new_extended(0x1FFF_FFFF, &[0, 1, 2]).unwrap(),
            CanFrame::new_remote(0x100, false, 4).unwrap(),
            CanFrame::new_remote(0x100, true, 0).unwrap(),
        ];
        let mut wire = vec![b'\r'];
        for (i, f) in frames_in.iter().enumerate() {
            encode_frame(f, (i % 2 == 0).then_some(59_999 + i as u16), &mut wire).unwrap();
        }
        let (events, stats) = decode_all(&wire);
        assert!(stats.is_clean(), "{stats}");
        let got = frames(&events);
        assert_eq!(got.iter().map(|(f, _)| *f).collect::<Vec<_>>(), frames_in);
        assert_eq!(
            got.iter().map(|(_, t)| *t).collect::<Vec<_>>(),
            [Some(59_999), None, Some(1), None, Some(3)]
        );
        assert_eq!(
            encode_frame(&CanFrame::new_error(1, &[]).unwrap(), None, &mut wire),
            Err(SlcanEncodeError::ErrorFrame)
        );
        let bad = CanFrame {
            len: 9,
            ..frames_in[0]
        };
        assert!(encode_frame(&bad, None, &mut wire).is_err());
    }

    #[test]
    fn chunking_does_not_matter() {
        let input = b"xx\rt1203010203\rT1ABCDEF022A0B\r\x07t12\rV1\rt1201AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA\rt1200\r";
        let whole = decode_all(input);
        for size in 1..input.len() {
            let mut d = SlcanDecoder::new();
            let mut events = Vec::new();
            for chunk in input.chunks(size) {
                d.push_with(chunk, &mut |e| events.push(e));
            }
            d.finish_with(&mut |e| events.push(e));
            assert_eq!((events, d.stats), whole, "chunk size {size}");
        }
    }
}
