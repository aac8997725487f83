//! The ACC8-R UART protocol (ICD section 5): a sans-io decoder for the byte
//! stream and encoders for every packet.
//!
//! On the wire each packet is COBS-encoded and followed by one 0x00. Decoded,
//! a packet is `type u8 · body · crc16`, the CRC-16/CCITT-FALSE of
//! `type · body` stored little-endian. All fields are little-endian.
//!
//! | type | packet | decoded length |
//! |------|--------|----------------|
//! | 0x01 | SAMPLE: seq u16 · board time u32 µs · ch1…ch8 i16 · resolver u16 · flags u16 | 29 |
//! | 0x02 | STATUS: fw major u8 · fw minor u8 · fs u16 · state u8 · error counter u8 | 9 |
//! | 0x10 | START | 3 |
//! | 0x11 | STOP | 3 |
//! | 0x12 | SET_RATE: fs u16 | 5 |
//! | 0x20 | MOTOR_CMD: mode u8 · counter u8 · setpoint i32 | 9 |
//! | 0x21 | MOTOR_FB: hip angle i32 µrad · velocity i16 mrad/s · state u8 | 10 |
//!
//! # Decoding
//!
//! [`UartDecoder`] takes bytes in chunks of any size ([`UartDecoder::push`])
//! and hands out [`UartEvent`]s ([`UartDecoder::poll`]), or passes them to a
//! callback on the hot path ([`UartDecoder::push_with`]). Its output (events
//! and [`DecodeStats`]) is the same however the stream is chunked, in either
//! form. It decodes packets of both directions, so the
//! simulated board can read the host's commands with the same code.
//!
//! * Sync: bytes before the first 0x00 are discarded and counted as
//!   `garbage_before_sync`, since a port opened mid-stream starts mid-packet
//!   (use [`UartDecoder::at_packet_boundary`] for a stream known to start on a
//!   packet, e.g. a file written from the first byte the board sent).
//!   Consecutive delimiters (an empty frame) are allowed and ignored.
//! * A frame longer than the longest packet (30 encoded bytes) without a
//!   delimiter is counted as `oversize` and skipped up to the next 0x00.
//! * Checks in order: COBS (`cobs_error`), at least type and CRC (`truncated`),
//!   CRC (`crc_mismatch`), type (`unknown_type`), length for the type
//!   (`bad_length`). A packet failing any check is dropped: no sample is ever
//!   made from a packet whose CRC failed.
//! * Sequence numbers (16 bits) are unwrapped to 64 bits and only move
//!   forward: a step of `d` in 1..32768 (modulo 2¹⁶) is a gap of `d − 1` lost
//!   samples (`seq_gap`); a repeat is dropped (`seq_repeat`); a step backwards
//!   (board restart?) is counted (`seq_backward`) and the sample kept with the
//!   next forward number congruent to its wire value, so the unwrapped number
//!   stays increasing and its low 16 bits equal the wire value.
//! * Board time (32 bits, µs) is unwrapped forward the same way. It is checked
//!   against the sequence step `d`: any `fs` the ICD allows (100–2000 Hz)
//!   moves it by `d × 500 µs … d × 10 000 µs`; outside `d × 250 µs … d × 15 000 µs`
//!   it is counted as `board_time_jump` (the sample is still yielded: its
//!   values passed the CRC). The check needs no knowledge of `fs`, so SET_RATE
//!   does not upset it.
//!
//! ```
//! use acc8r_proto::uart::{self, UartDecoder, UartEvent};
//! use acc8r_proto::RawSample;
//!
//! let sample = RawSample { seq: 7, board_time_us: 14_000, counts: [1, -2, 3, -4, 5, -6, 7, -8], resolver: 0x4000, flags: 0 };
//! let mut wire = vec![0x00]; // a delimiter first, so the decoder is in sync
//! uart::encode_sample(&sample, &mut wire);
//! assert_eq!(wire.len(), 1 + 31);
//!
//! let mut decoder = UartDecoder::new();
//! let mut got = Vec::new();
//! decoder.push(&wire);
//! while let Some(event) = decoder.poll() {
//!     if let UartEvent::Sample(s) = event {
//!         got.push(s);
//!     }
//! }
//! assert_eq!(got, [sample]);
//! assert!(decoder.stats().is_clean());
//! ```

use std::collections::VecDeque;

use super::cobs;
use super::crc::crc16_ccitt_false;
use super::stats::{DecodeStats, Detail, PositionUnit, Problem, ProblemKind};
use crate::icd::{
    check_status, BoardStatus, Command, MotorCommand, MotorFeedback, MotorMode, RawSample,
};
use crate::queued::queued_form;

/// Packet type bytes.
pub mod packet_type {
    /// SAMPLE, board → host.
    pub const SAMPLE: u8 = 0x01;
    /// STATUS, board → host, 1 Hz.
    pub const STATUS: u8 = 0x02;
    /// START, host → board.
    pub const START: u8 = 0x10;
    /// STOP, host → board.
    pub const STOP: u8 = 0x11;
    /// SET_RATE, host → board.
    pub const SET_RATE: u8 = 0x12;
    /// MOTOR_CMD, host → drive.
    pub const MOTOR_CMD: u8 = 0x20;
    /// MOTOR_FB, drive → host.
    pub const MOTOR_FB: u8 = 0x21;
}

/// Decoded length of a SAMPLE packet, type and CRC included.
pub const SAMPLE_PACKET_LEN: usize = 29;
/// The longest decoded packet the ICD defines.
pub const MAX_PACKET_LEN: usize = SAMPLE_PACKET_LEN;
/// The longest encoded frame, without its delimiter.
pub const MAX_FRAME_LEN: usize = MAX_PACKET_LEN + 1;
/// A SAMPLE on the wire: COBS overhead byte and delimiter included.
pub const SAMPLE_WIRE_LEN: usize = SAMPLE_PACKET_LEN + 2;

/// Shortest sample period the ICD allows (2000 Hz), µs.
pub const MIN_PERIOD_US: u64 = 500;
/// Longest sample period the ICD allows (100 Hz), µs.
pub const MAX_PERIOD_US: u64 = 10_000;

/// Decoded length (type and CRC included) of a packet type, `None` for types
/// the ICD does not define.
pub fn packet_len(packet_type: u8) -> Option<usize> {
    match packet_type {
        packet_type::SAMPLE => Some(SAMPLE_PACKET_LEN),
        packet_type::STATUS => Some(9),
        packet_type::START | packet_type::STOP => Some(3),
        packet_type::SET_RATE => Some(5),
        packet_type::MOTOR_CMD => Some(9),
        packet_type::MOTOR_FB => Some(10),
        _ => None,
    }
}

/// What the decoder hands out, in stream order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UartEvent {
    /// A SAMPLE, sequence number and board time unwrapped to 64 bits.
    Sample(RawSample),
    /// A STATUS packet.
    Status(BoardStatus),
    /// A MOTOR_FB packet (its `counter` is `None`: the UART packet has none).
    MotorFeedback(MotorFeedback),
    /// A host → board command (START, STOP, SET_RATE), for the simulated board.
    Command(Command),
    /// A MOTOR_CMD packet, for the simulated drive.
    MotorCommand(MotorCommand),
    /// A problem, already counted in the decoder's [`DecodeStats`].
    Problem(Problem),
}

/// A problem as the decoder hands it out.
impl From<Problem> for UartEvent {
    fn from(p: Problem) -> Self {
        UartEvent::Problem(p)
    }
}

impl UartEvent {
    /// The sample, when this is one.
    pub fn sample(&self) -> Option<&RawSample> {
        match self {
            UartEvent::Sample(s) => Some(s),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sync {
    /// Discarding bytes up to the first delimiter.
    Searching,
    /// Collecting a frame.
    InFrame,
    /// Skipping the rest of an oversize frame.
    Discarding,
}

/// The sans-io UART stream decoder. See the [module docs](self) for the rules.
#[derive(Debug, Clone)]
pub struct UartDecoder {
    frame: [u8; MAX_FRAME_LEN],
    frame_len: usize,
    sync: Sync,
    /// Stream offset of the current frame's first byte.
    frame_start: u64,
    /// Bytes discarded while searching, not yet reported.
    garbage: u64,
    /// Unwrapped sequence number and board time of the last yielded sample.
    last: Option<(u64, u64)>,
    stats: DecodeStats,
    /// Events `push` found, waiting for `poll`.
    pending: VecDeque<UartEvent>,
}

impl Default for UartDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl UartDecoder {
    /// A decoder for a stream that may start mid-packet: it discards bytes up
    /// to the first 0x00.
    pub fn new() -> Self {
        Self {
            frame: [0; MAX_FRAME_LEN],
            frame_len: 0,
            sync: Sync::Searching,
            frame_start: 0,
            garbage: 0,
            last: None,
            stats: DecodeStats::new(PositionUnit::Byte),
            pending: VecDeque::new(),
        }
    }

    /// A decoder for a stream known to start on a packet boundary.
    pub fn at_packet_boundary() -> Self {
        Self {
            sync: Sync::InFrame,
            ..Self::new()
        }
    }

    /// Totals so far.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    queued_form!(UartEvent, bytes);

    /// Feeds the next bytes of the stream; events go to `out` in stream order.
    ///
    /// The hot-path form of [`push`](Self::push): events go straight to
    /// `out` as they are found, nothing is queued or allocated. Events still
    /// queued by `push` go to `out` first, so the forms may be mixed.
    pub fn push_with(&mut self, bytes: &[u8], out: &mut impl FnMut(UartEvent)) {
        self.drain_pending(out);
        let mut rest = bytes;
        while !rest.is_empty() {
            let (seg, delimited) = match find_zero(rest) {
                Some(i) => (&rest[..i], true),
                None => (rest, false),
            };
            self.segment(seg, delimited, out);
            let used = seg.len() + usize::from(delimited);
            self.stats.consumed += used as u64;
            rest = &rest[used..];
        }
    }

    /// Ends the stream: a packet still open is counted as `truncated`, bytes
    /// still unsynced as `garbage_before_sync`. Afterwards the decoder waits for
    /// a delimiter again (sequence tracking continues).
    ///
    /// The callback form of [`finish`](Self::finish); events still queued by
    /// `push` go to `out` first.
    pub fn finish_with(&mut self, out: &mut impl FnMut(UartEvent)) {
        self.drain_pending(out);
        match self.sync {
            Sync::Searching if self.garbage > 0 => {
                self.stats.report(
                    ProblemKind::GarbageBeforeSync,
                    self.garbage,
                    0,
                    Detail::None,
                    out,
                );
                self.garbage = 0;
            }
            Sync::InFrame if self.frame_len > 0 => {
                self.stats.frames += 1;
                self.stats.report(
                    ProblemKind::Truncated,
                    1,
                    self.frame_start,
                    Detail::None,
                    out,
                );
            }
            _ => {}
        }
        self.frame_len = 0;
        self.sync = Sync::Searching;
    }

    /// `seg` holds no 0x00 and starts at offset `self.stats.consumed`;
    /// `delimited` says a 0x00 follows it.
    fn segment(&mut self, seg: &[u8], delimited: bool, out: &mut impl FnMut(UartEvent)) {
        let next_frame = self.stats.consumed + seg.len() as u64 + 1;
        match self.sync {
            Sync::Searching => {
                self.garbage += seg.len() as u64;
                if delimited {
                    if self.garbage > 0 {
                        let n = self.garbage;
                        self.garbage = 0;
                        self.stats
                            .report(ProblemKind::GarbageBeforeSync, n, 0, Detail::None, out);
                    }
                    self.sync = Sync::InFrame;
                    self.frame_start = next_frame;
                }
            }
            Sync::Discarding => {
                if delimited {
                    self.sync = Sync::InFrame;
                    self.frame_start = next_frame;
                }
            }
            Sync::InFrame => {
                let total = self.frame_len + seg.len();
                if total > MAX_FRAME_LEN {
                    self.stats.frames += 1;
                    let detail = Detail::Length {
                        expected: MAX_FRAME_LEN as u32,
                        found: (MAX_FRAME_LEN + 1) as u32,
                    };
                    self.stats
                        .report(ProblemKind::Oversize, 1, self.frame_start, detail, out);
                    self.frame_len = 0;
                    if delimited {
                        self.frame_start = next_frame;
                    } else {
                        self.sync = Sync::Discarding;
                    }
                } else if delimited {
                    if self.frame_len == 0 {
                        self.packet(seg, out);
                    } else {
                        self.frame[self.frame_len..total].copy_from_slice(seg);
                        let frame = self.frame;
                        self.packet(&frame[..total], out);
                    }
                    self.frame_len = 0;
                    self.frame_start = next_frame;
                } else {
                    self.frame[self.frame_len..total].copy_from_slice(seg);
                    self.frame_len = total;
                }
            }
        }
    }

    /// One complete encoded frame (delimiter removed) starting at `self.frame_start`.
    fn packet(&mut self, encoded: &[u8], out: &mut impl FnMut(UartEvent)) {
        if encoded.is_empty() {
            return; // idle delimiter
        }
        self.stats.frames += 1;
        let at = self.frame_start;
        let mut pkt = [0u8; MAX_PACKET_LEN];
        let n = match cobs::decode_zero_free(encoded, &mut pkt) {
            Ok(n) => n,
            Err(_) => {
                return self
                    .stats
                    .report(ProblemKind::CobsError, 1, at, Detail::None, out)
            }
        };
        if n < 3 {
            let detail = Detail::Length {
                expected: 3,
                found: n as u32,
            };
            return self
                .stats
                .report(ProblemKind::Truncated, 1, at, detail, out);
        }
        let stored = u16::from_le_bytes([pkt[n - 2], pkt[n - 1]]);
        let computed = crc16_ccitt_false(&pkt[..n - 2]);
        if stored != computed {
            return self.stats.report(
                ProblemKind::CrcMismatch,
                1,
                at,
                Detail::Crc { computed, stored },
                out,
            );
        }
        let ty = pkt[0];
        let Some(len) = packet_len(ty) else {
            return self
                .stats
                .report(ProblemKind::UnknownType, 1, at, Detail::Type(ty), out);
        };
        if n != len {
            let detail = Detail::Length {
                expected: len as u32,
                found: n as u32,
            };
            return self
                .stats
                .report(ProblemKind::BadLength, 1, at, detail, out);
        }
        let b = &pkt[1..n - 2];
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        match ty {
            packet_type::SAMPLE => {
                let mut counts = [0i16; 8];
                for (i, c) in counts.iter_mut().enumerate() {
                    *c = u16_at(6 + 2 * i) as i16;
                }
                let time = u32::from_le_bytes([b[2], b[3], b[4], b[5]]);
                self.sample(u16_at(0), time, counts, u16_at(22), u16_at(24), at, out);
            }
            packet_type::STATUS => {
                let status = BoardStatus {
                    fw_major: b[0],
                    fw_minor: b[1],
                    fs_hz: u16_at(2),
                    state: b[4],
                    error_count: b[5],
                };
                check_status(&status, &mut self.stats, at, out);
                out(UartEvent::Status(status));
            }
            packet_type::START => out(UartEvent::Command(Command::Start)),
            packet_type::STOP => out(UartEvent::Command(Command::Stop)),
            packet_type::SET_RATE => out(UartEvent::Command(Command::SetRate { fs_hz: u16_at(0) })),
            packet_type::MOTOR_CMD => match MotorMode::from_u8(b[0]) {
                Some(mode) => {
                    let setpoint = i32::from_le_bytes([b[2], b[3], b[4], b[5]]);
                    out(UartEvent::MotorCommand(MotorCommand {
                        mode,
                        counter: b[1],
                        setpoint,
                    }));
                }
                None => self.stats.report(
                    ProblemKind::BadValue,
                    1,
                    at,
                    Detail::Value(i64::from(b[0])),
                    out,
                ),
            },
            packet_type::MOTOR_FB => out(UartEvent::MotorFeedback(MotorFeedback {
                hip_angle_urad: i32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                hip_velocity_mradps: u16_at(4) as i16,
                state: b[6],
                counter: None,
            })),
            _ => {} // packet_len() knows no other type
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn sample(
        &mut self,
        seq16: u16,
        time32: u32,
        counts: [i16; 8],
        resolver: u16,
        flags: u16,
        at: u64,
        out: &mut impl FnMut(UartEvent),
    ) {
        let (seq, board_time_us) = match self.last {
            None => (u64::from(seq16), u64::from(time32)),
            Some((last_seq, last_time)) => {
                let d = u64::from(seq16.wrapping_sub(last_seq as u16));
                let seq_detail = Detail::Seq {
                    previous: last_seq,
                    wire: u64::from(seq16),
                };
                if d == 0 {
                    return self
                        .stats
                        .report(ProblemKind::SeqRepeat, 1, at, seq_detail, out);
                }
                if d >= 0x8000 {
                    self.stats
                        .report(ProblemKind::SeqBackward, 1, at, seq_detail, out);
                } else if d > 1 {
                    self.stats
                        .report(ProblemKind::SeqGap, d - 1, at, seq_detail, out);
                }
                let dt = u64::from(time32.wrapping_sub(last_time as u32));
                let time = last_time + dt;
                if dt < d * MIN_PERIOD_US / 2 || dt > d * MAX_PERIOD_US * 3 / 2 {
                    let detail = Detail::BoardTime {
                        previous_us: last_time,
                        found_us: time,
                        expected_us: None,
                    };
                    self.stats
                        .report(ProblemKind::BoardTimeJump, 1, at, detail, out);
                }
                (last_seq + d, time)
            }
        };
        self.last = Some((seq, board_time_us));
        self.stats.samples += 1;
        out(UartEvent::Sample(RawSample {
            seq,
            board_time_us,
            counts,
            resolver,
            flags,
        }));
    }
}

/// The first 0x00 in `bytes`, eight bytes at a time: a word has a zero byte
/// when `(w − 0x01…01) & !w & 0x80…80` is non-zero.
#[inline]
fn find_zero(bytes: &[u8]) -> Option<usize> {
    const ONES: u64 = 0x0101_0101_0101_0101;
    const HIGHS: u64 = 0x8080_8080_8080_8080;
    let mut words = bytes.chunks_exact(8);
    for (k, c) in (&mut words).enumerate() {
        let w = u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]);
        if w.wrapping_sub(ONES) & !w & HIGHS != 0 {
            return c.iter().position(|&b| b == 0).map(|p| 8 * k + p);
        }
    }
    let tail = bytes.len() - words.remainder().len();
    words
        .remainder()
        .iter()
        .position(|&b| b == 0)
        .map(|p| tail + p)
}

/// Decodes a whole stream (with [`UartDecoder::new`], then
/// [`finish`](UartDecoder::finish)), for tests and tools.
pub fn decode_all(bytes: &[u8]) -> (Vec<UartEvent>, DecodeStats) {
    crate::queued::decode_whole(UartDecoder::new(), bytes)
}

/// Appends `pkt` (type and body, with two spare bytes at the end for the CRC)
/// to `out` as COBS bytes and a delimiter.
fn frame_packet(pkt: &mut [u8], out: &mut Vec<u8>) {
    let n = pkt.len() - 2;
    let crc = crc16_ccitt_false(&pkt[..n]);
    pkt[n..].copy_from_slice(&crc.to_le_bytes());
    cobs::encode(pkt, out);
    out.push(0);
}

/// Appends any packet, `type · body · crc16`, COBS-encoded with its 0x00
/// delimiter. For tests of unknown types and odd lengths; the typed encoders
/// below are the ones to use.
pub fn encode_packet(packet_type: u8, body: &[u8], out: &mut Vec<u8>) {
    let mut pkt = Vec::with_capacity(body.len() + 3);
    pkt.push(packet_type);
    pkt.extend_from_slice(body);
    pkt.extend_from_slice(&[0, 0]);
    frame_packet(&mut pkt, out);
}

/// Appends a SAMPLE (31 bytes). The sequence number is sent modulo 2¹⁶ and the
/// board time modulo 2³², as the board does.
pub fn encode_sample(sample: &RawSample, out: &mut Vec<u8>) {
    let mut pkt = [0u8; SAMPLE_PACKET_LEN];
    pkt[0] = packet_type::SAMPLE;
    pkt[1..3].copy_from_slice(&(sample.seq as u16).to_le_bytes());
    pkt[3..7].copy_from_slice(&(sample.board_time_us as u32).to_le_bytes());
    for (i, c) in sample.counts.iter().enumerate() {
        pkt[7 + 2 * i..9 + 2 * i].copy_from_slice(&c.to_le_bytes());
    }
    pkt[23..25].copy_from_slice(&sample.resolver.to_le_bytes());
    pkt[25..27].copy_from_slice(&sample.flags.to_le_bytes());
    frame_packet(&mut pkt, out);
}

/// Appends a STATUS.
pub fn encode_status(status: &BoardStatus, out: &mut Vec<u8>) {
    let fs = status.fs_hz.to_le_bytes();
    let mut pkt = [
        packet_type::STATUS,
        status.fw_major,
        status.fw_minor,
        fs[0],
        fs[1],
        status.state,
        status.error_count,
        0,
        0,
    ];
    frame_packet(&mut pkt, out);
}

/// Appends START, STOP or SET_RATE.
pub fn encode_command(command: &Command, out: &mut Vec<u8>) {
    match *command {
        Command::Start => frame_packet(&mut [packet_type::START, 0, 0], out),
        Command::Stop => frame_packet(&mut [packet_type::STOP, 0, 0], out),
        Command::SetRate { fs_hz } => {
            let fs = fs_hz.to_le_bytes();
            frame_packet(&mut [packet_type::SET_RATE, fs[0], fs[1], 0, 0], out);
        }
    }
}

/// Appends a MOTOR_CMD.
pub fn encode_motor_command(command: &MotorCommand, out: &mut Vec<u8>) {
    let s = command.setpoint.to_le_bytes();
    let mut pkt = [
        packet_type::MOTOR_CMD,
        command.mode as u8,
        command.counter,
        s[0],
        s[1],
        s[2],
        s[3],
        0,
        0,
    ];
    frame_packet(&mut pkt, out);
}

/// Appends a MOTOR_FB (the UART packet has no counter: `counter` is not sent).
pub fn encode_motor_feedback(feedback: &MotorFeedback, out: &mut Vec<u8>) {
    let a = feedback.hip_angle_urad.to_le_bytes();
    let v = feedback.hip_velocity_mradps.to_le_bytes();
    let mut pkt = [
        packet_type::MOTOR_FB,
        a[0],
        a[1],
        a[2],
        a[3],
        v[0],
        v[1],
        feedback.state,
        0,
        0,
    ];
    frame_packet(&mut pkt, out);
}

crate::queued::byte_decoder!(UartDecoder, UartEvent);

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    fn samples(events: &[UartEvent]) -> Vec<RawSample> {
        events
            .iter()
            .filter_map(UartEvent::sample)
            .copied()
            .collect()
    }

    fn sample(seq: u64, t: u64) -> RawSample {
        RawSample {
            seq,
            board_time_us: t,
            counts: [100, -100, 4096, -4096, 32767, -32768, 0, 1],
            resolver: 0xBEEF,
            flags: 0x0030,
        }
    }

    fn stream(samples: &[RawSample]) -> Vec<u8> {
        let mut v = vec![0];
        for s in samples {
            encode_sample(s, &mut v);
        }
        v
    }

    /// A SAMPLE packet worked by hand from the ICD text (section 5), not from
    /// `encode_sample`: seq 0x0102, board time 0x0A0B0C0D µs, ch1..ch8 = 1, −1,
    /// 2, −2, 0x1234, 0, −32768, 32767, resolver 0x8000, flags 0x0401 (ch1
    /// overrange and LOT).
    #[test]
    fn hand_worked_sample_packet() {
        #[rustfmt::skip]
        let decoded: [u8; 27] = [
            0x01,                   // type SAMPLE
            0x02, 0x01,             // seq 0x0102 LE
            0x0D, 0x0C, 0x0B, 0x0A, // board time LE
            0x01, 0x00, 0xFF, 0xFF, // ch1 = 1, ch2 = -1
            0x02, 0x00, 0xFE, 0xFF, // ch3 = 2, ch4 = -2
            0x34, 0x12, 0x00, 0x00, // ch5 = 0x1234, ch6 = 0
            0x00, 0x80, 0xFF, 0x7F, // ch7 = -32768, ch8 = 32767
            0x00, 0x80,             // resolver 0x8000
            0x01, 0x04,             // flags 0x0401
        ];
        // CRC-16/CCITT-FALSE of those 27 bytes, from an independent bitwise
        // implementation outside this crate: 0xAF14, stored LE as 14 AF.
        assert_eq!(crc16_ccitt_false(&decoded), 0xAF14);
        let mut pkt = decoded.to_vec();
        pkt.extend([0x14, 0xAF]);
        // COBS by hand: zeros at indices 8, 12, 17, 18, 19, 23 of the 29 bytes;
        // each code byte is the distance to the next zero.
        let zeros: Vec<usize> = pkt
            .iter()
            .enumerate()
            .filter(|(_, &b)| b == 0)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(zeros, [8, 12, 17, 18, 19, 23]);
        let mut wire = vec![9];
        wire.extend(&pkt[0..8]);
        wire.push(4);
        wire.extend(&pkt[9..12]);
        wire.push(5);
        wire.extend(&pkt[13..17]);
        wire.extend([1, 1, 4]);
        wire.extend(&pkt[20..23]);
        wire.push(6);
        wire.extend(&pkt[24..29]);
        wire.push(0);
        assert_eq!(wire.len(), SAMPLE_WIRE_LEN);

        let expected = RawSample {
            seq: 0x0102,
            board_time_us: 0x0A0B0C0D,
            counts: [1, -1, 2, -2, 0x1234, 0, -32768, 32767],
            resolver: 0x8000,
            flags: 0x0401,
        };
        let mut encoded = Vec::new();
        encode_sample(&expected, &mut encoded);
        assert_eq!(encoded, wire, "encoder agrees with the hand-worked bytes");

        let mut all = vec![0];
        all.extend(&wire);
        let (events, stats) = decode_all(&all);
        assert_eq!(samples(&events), [expected]);
        assert!(stats.is_clean(), "{stats}");
        assert!(expected.overrange(0) && expected.resolver_fault());
    }

    /// Commands worked by hand from the ICD layout; the CRC values come from an
    /// independent bitwise CRC-16/CCITT-FALSE outside this crate.
    #[test]
    fn hand_worked_small_packets() {
        // START: decoded 10 · C1 F3 (CRC 0xF3C1), no zero, so one code byte 4.
        let mut v = Vec::new();
        encode_command(&Command::Start, &mut v);
        assert_eq!(v, [4, 0x10, 0xC1, 0xF3, 0]);
        // SET_RATE 1000 Hz = 0x03E8 → E8 03; CRC 0x48E7.
        v.clear();
        encode_command(&Command::SetRate { fs_hz: 1000 }, &mut v);
        assert_eq!(v, [6, 0x12, 0xE8, 0x03, 0xE7, 0x48, 0]);
        // MOTOR_CMD torque, counter 7, setpoint −2 mN·m = FE FF FF FF; CRC 0x5237.
        v.clear();
        encode_motor_command(
            &MotorCommand {
                mode: MotorMode::Torque,
                counter: 7,
                setpoint: -2,
            },
            &mut v,
        );
        assert_eq!(v, [10, 0x20, 1, 7, 0xFE, 0xFF, 0xFF, 0xFF, 0x37, 0x52, 0]);
        let (events, stats) = decode_all(&[&[0u8][..], &v].concat());
        assert!(stats.is_clean());
        assert_eq!(
            events,
            [UartEvent::MotorCommand(MotorCommand {
                mode: MotorMode::Torque,
                counter: 7,
                setpoint: -2
            })]
        );
    }

    #[test]
    fn find_zero_matches_a_plain_search() {
        for len in 0..40 {
            for z in 0..=len {
                let mut v = vec![0x80u8; len];
                if z < len {
                    v[z] = 0;
                    if z + 3 < len {
                        v[z + 3] = 0;
                    }
                }
                assert_eq!(
                    find_zero(&v),
                    v.iter().position(|&b| b == 0),
                    "len {len} zero {z}"
                );
            }
        }
        assert_eq!(
            find_zero(&[1, 0xFF, 0x01, 0x80, 0x7F, 0xFE, 2, 3, 0]),
            Some(8)
        );
    }

    #[test]
    fn every_packet_round_trips() {
        let status = BoardStatus {
            fw_major: 1,
            fw_minor: 0,
            fs_hz: 500,
            state: 1,
            error_count: 0,
        };
        let fb = MotorFeedback {
            hip_angle_urad: -123_456,
            hip_velocity_mradps: -300,
            state: 0b101,
            counter: None,
        };
        let cmd = MotorCommand {
            mode: MotorMode::Position,
            counter: 255,
            setpoint: i32::MIN,
        };
        let mut v = vec![0];
        encode_sample(&sample(1, 2000), &mut v);
        encode_status(&status, &mut v);
        encode_motor_feedback(&fb, &mut v);
        encode_command(&Command::Start, &mut v);
        encode_command(&Command::Stop, &mut v);
        encode_command(&Command::SetRate { fs_hz: 2000 }, &mut v);
        encode_motor_command(&cmd, &mut v);
        let (events, stats) = decode_all(&v);
        assert!(stats.is_clean(), "{stats}");
        assert_eq!(
            events,
            [
                UartEvent::Sample(sample(1, 2000)),
                UartEvent::Status(status),
                UartEvent::MotorFeedback(fb),
                UartEvent::Command(Command::Start),
                UartEvent::Command(Command::Stop),
                UartEvent::Command(Command::SetRate { fs_hz: 2000 }),
                UartEvent::MotorCommand(cmd),
            ]
        );
        assert_eq!(stats.frames, 7);
    }

    #[test]
    fn garbage_before_first_delimiter_is_discarded() {
        let mut v = stream(&[sample(1, 2000)]);
        v.remove(0);
        // Starts on a packet but the decoder cannot know: the first packet is lost.
        let (events, stats) = decode_all(&v);
        assert!(samples(&events).is_empty());
        assert_eq!(stats.count(ProblemKind::GarbageBeforeSync), 30);
        let mut d = UartDecoder::at_packet_boundary();
        let mut got = Vec::new();
        d.push_with(&v, &mut |e| got.push(e));
        assert_eq!(samples(&got), [sample(1, 2000)]);
        // A tail of a packet, then a whole one.
        let mut v2 = v[10..].to_vec();
        v2.extend(&v);
        let (events, stats) = decode_all(&v2);
        assert_eq!(samples(&events), [sample(1, 2000)]);
        assert_eq!(stats.count(ProblemKind::GarbageBeforeSync), 20);
        assert_eq!(stats.get(ProblemKind::GarbageBeforeSync).events, 1);
    }

    #[test]
    fn crc_error_drops_the_sample_and_the_gap_counts_it() {
        let mut v = stream(&[sample(1, 2000), sample(2, 4000), sample(3, 6000)]);
        v[1 + 31 + 10] ^= 0x40; // a data byte of the second sample
        let (events, stats) = decode_all(&v);
        assert_eq!(samples(&events), [sample(1, 2000), sample(3, 6000)]);
        assert_eq!(stats.count(ProblemKind::CrcMismatch), 1);
        assert_eq!(stats.count(ProblemKind::SeqGap), 1);
        let first = stats.get(ProblemKind::CrcMismatch).first.unwrap();
        assert_eq!((first.offset, first.sample_index), (32, 1));
        assert_eq!(stats.lost_samples(), 1);
    }

    #[test]
    fn sequence_and_time_unwrap() {
        let t0 = (1u64 << 32) - 3000;
        let wrap = [
            sample(0xFFFE, t0),
            sample(0xFFFF, t0 + 2000),
            sample(0x1_0000, t0 + 4000), // both counters wrap here
            sample(0x1_0001, t0 + 6000),
        ];
        let (events, stats) = decode_all(&stream(&wrap));
        assert_eq!(samples(&events), wrap);
        assert!(stats.is_clean(), "{stats}");
    }

    #[test]
    fn gaps_repeats_backwards_and_time_jumps() {
        let input = [
            sample(10, 20_000),
            sample(13, 26_000), // gap of 2
            sample(13, 26_000), // repeat: dropped
            sample(14, 26_000), // time stood still
            sample(5, 28_000),  // backwards: kept as 65536 + 5
        ];
        let (events, stats) = decode_all(&stream(&input));
        let got = samples(&events);
        assert_eq!(got.len(), 4);
        assert_eq!(
            got.iter().map(|s| s.seq).collect::<Vec<_>>(),
            [10, 13, 14, 0x1_0005]
        );
        assert_eq!(stats.count(ProblemKind::SeqGap), 2);
        assert_eq!(stats.count(ProblemKind::SeqRepeat), 1);
        assert_eq!(stats.count(ProblemKind::SeqBackward), 1);
        // Stood still at 14; at the backward step d = 65527 samples in 2 ms.
        assert_eq!(stats.count(ProblemKind::BoardTimeJump), 2);
        let gap = events.iter().find_map(|e| match e {
            UartEvent::Problem(p) if p.kind == ProblemKind::SeqGap => Some(*p),
            _ => None,
        });
        assert_eq!(
            gap.map(|p| p.detail),
            Some(Detail::Seq {
                previous: 10,
                wire: 13
            })
        );
    }

    #[test]
    fn framing_problems_are_counted_and_resynced() {
        let good = sample(1, 2000);
        let mut v = vec![0];
        v.extend([0x00, 0x00]); // idle delimiters: fine
        v.extend([0x05, 0x01, 0x02, 0x00]); // COBS overrun
        v.extend([0x02, 0x01, 0x00]); // decodes to one byte: truncated
        encode_packet(0x7E, &[1, 2, 3], &mut v); // unknown type
        encode_packet(packet_type::STATUS, &[1, 2, 3], &mut v); // bad length
        v.extend([0x55; 40]); // oversize
        v.push(0);
        encode_sample(&good, &mut v);
        encode_packet(packet_type::MOTOR_CMD, &[9, 0, 0, 0, 0, 0], &mut v); // bad mode
        v.extend([0x03, 0x11]); // stream ends mid-packet
        let (events, stats) = decode_all(&v);
        assert_eq!(samples(&events), [good]);
        assert_eq!(stats.count(ProblemKind::Truncated), 2, "{stats}");
        for kind in [
            ProblemKind::CobsError,
            ProblemKind::UnknownType,
            ProblemKind::BadLength,
            ProblemKind::Oversize,
            ProblemKind::BadValue,
        ] {
            assert_eq!(stats.count(kind), 1, "{kind}: {stats}");
        }
        assert_eq!(stats.total_events(), 7, "{stats}");
        // The stream-end truncation is the second `truncated` occurrence.
        let truncs: Vec<_> = events
            .iter()
            .filter_map(|e| match e {
                UartEvent::Problem(p) if p.kind == ProblemKind::Truncated => Some(p.at.offset),
                _ => None,
            })
            .collect();
        assert_eq!(truncs.len(), 2);
        assert_eq!(truncs[1], v.len() as u64 - 2);
    }

    #[test]
    fn oversize_across_chunks_counts_once() {
        let mut v = vec![0];
        v.extend([0x55; 100]);
        v.push(0);
        encode_sample(&sample(1, 2000), &mut v);
        let mut d = UartDecoder::new();
        let mut events = Vec::new();
        for chunk in v.chunks(7) {
            d.push_with(chunk, &mut |e| events.push(e));
        }
        assert_eq!(d.stats().count(ProblemKind::Oversize), 1);
        assert_eq!(samples(&events), [sample(1, 2000)]);
        assert_eq!(
            d.stats().get(ProblemKind::Oversize).first.map(|o| o.offset),
            Some(1)
        );
    }

    #[test]
    fn every_single_byte_corruption_is_caught() {
        // Exhaustive over every byte of a packet and every wrong value: either a
        // problem is counted and the sample dropped, or (never) a wrong sample.
        let input = [sample(1, 2000), sample(2, 4000), sample(3, 6000)];
        let clean = stream(&input);
        // The second packet is bytes 32..=61, its delimiter byte 62.
        for pos in 32..=62 {
            for v in 0..=255u8 {
                if clean[pos] == v {
                    continue;
                }
                let mut bad = clean.clone();
                bad[pos] = v;
                let (events, stats) = decode_all(&bad);
                let got = samples(&events);
                for s in &got {
                    assert!(
                        input.contains(s),
                        "pos {pos} value {v:#04X}: wrong sample {s:?}"
                    );
                }
                assert!(!got.contains(&input[1]), "pos {pos} value {v:#04X}");
                assert!(!stats.is_clean(), "pos {pos} value {v:#04X}");
            }
        }
    }
}
