//! Fault injection, written once for every link: a [`FaultStage`] takes one
//! unit of transmission at a time (a [`Unit`]: an encoded byte frame with its
//! delimiter, or a CAN frame) and drops, truncates or corrupts it; it puts
//! garbage bursts before a sample's units, reorders a sample's frames and
//! says when the board disconnects. What the faults are and what each does
//! on each link is in the [wire docs](super#faults).
//!
//! The policy (which fault, in which order, with which generator, how it is
//! counted) is here once; a [`Unit`] only says how it is cut and how one of
//! its bytes is corrupted. Every draw comes from one ChaCha8 stream per fault
//! kind, so turning one kind on does not move where another hits.

use acc8r_proto::cobs;
use acc8r_proto::crc::crc16_ccitt_false;
use acc8r_proto::frame::{CanFrame, FrameKind, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::slcan_adapter::SLCAN_BELL;
use super::WireError;

/// Longest garbage burst, bytes (delimiter excluded): below the longest UART
/// frame and SLCAN line, so a burst is never `oversize`.
pub const MAX_GARBAGE_LEN: usize = 24;
/// Most frames in one CAN garbage burst ([`Link::Can`](super::Link::Can)).
pub const MAX_GARBAGE_FRAMES: usize = 4;

/// Faults to inject (see the [wire docs](super#faults)). Probabilities are
/// from 0 to 1; the default injects nothing.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// Probability that each byte of the board's stream is corrupted.
    pub corrupt_byte_prob: f64,
    /// Probability that each frame (UART packet, SLCAN line, CAN frame) is dropped.
    pub drop_frame_prob: f64,
    /// Send each sample's ACC_A/B/C in a random order (SLCAN and CAN).
    pub reorder_frames: bool,
    /// Probability that each frame is truncated.
    pub truncate_prob: f64,
    /// Probability that a garbage burst precedes each sample's frames.
    pub garbage_prob: f64,
    /// The board disconnects at this board time, s.
    pub disconnect_after_s: Option<f64>,
}

impl Faults {
    /// No faults.
    pub fn none() -> Self {
        Self::default()
    }

    /// True when nothing is injected.
    pub fn is_none(&self) -> bool {
        *self == Self::none()
    }

    /// Checks every probability is in 0..=1 and the disconnect time is a
    /// finite number of seconds, zero or more.
    pub fn validate(&self) -> Result<(), WireError> {
        for (name, p) in [
            ("corrupt_byte_prob", self.corrupt_byte_prob),
            ("drop_frame_prob", self.drop_frame_prob),
            ("truncate_prob", self.truncate_prob),
            ("garbage_prob", self.garbage_prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(WireError::Fault {
                    name,
                    value: p,
                    reason: "a probability from 0 to 1",
                });
            }
        }
        if let Some(s) = self.disconnect_after_s {
            if !(s.is_finite() && s >= 0.0) {
                return Err(WireError::Fault {
                    name: "disconnect_after_s",
                    value: s,
                    reason: "a finite number of seconds, zero or more",
                });
            }
        }
        Ok(())
    }
}

/// What the faults did, to compare with what a decoder counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultCounters {
    /// Bytes corrupted.
    pub corrupted_bytes: u64,
    /// Frames with at least one corrupted byte (delimiter included).
    pub corrupted_frames: u64,
    /// Frames dropped.
    pub dropped_frames: u64,
    /// Frames truncated.
    pub truncated_frames: u64,
    /// Samples whose ACC frames went out in another order than A, B, C.
    pub reordered_samples: u64,
    /// Garbage bursts (each followed by a delimiter on the byte links).
    pub garbage_bursts: u64,
    /// Garbage bytes, delimiters excluded (CAN: the garbage frames' payload
    /// bytes).
    pub garbage_bytes: u64,
    /// Garbage frames: CAN frames with identifiers the frame map does not
    /// know ([`Link::Can`](super::Link::Can) only).
    pub garbage_frames: u64,
    /// Samples sent with at least one of their own frames dropped, truncated
    /// or corrupted (UART: the SAMPLE packet; SLCAN, CAN: ACC_A, ACC_B or
    /// ACC_C).
    /// A corrupted delimiter can also cost the *next* frame, which this does
    /// not count.
    pub damaged_samples: u64,
}

/// One unit of transmission the fault stage acts on. The stage decides what
/// happens to it; the unit says how that is done to it.
pub(super) trait Unit {
    /// Where the unit goes.
    type Sink: ?Sized;

    /// Its length in the pieces a truncation cuts between: bytes before the
    /// delimiter, or payload bytes.
    fn len(&self) -> usize;

    /// Keeps only the first `n` pieces (`1 ≤ n < len`).
    fn truncate(&mut self, n: usize);

    /// Corrupts each byte sent with probability `p`, drawing from `rng`;
    /// returns the bytes hit.
    fn corrupt(&mut self, p: f64, rng: &mut ChaCha8Rng) -> u64;

    /// Appends it to `sink`.
    fn send(self, sink: &mut Self::Sink);
}

/// How a byte link's bytes are damaged: what a corrupted byte becomes and
/// what a garbage burst is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ByteNoise {
    /// The UART: a byte is XORed with a random non-zero value; a garbage
    /// burst is never a valid packet.
    Uart,
    /// SLCAN lines: a byte becomes one that is not a hex digit, CR, LF or
    /// BELL; a garbage burst is never a frame or a reply.
    Slcan,
}

impl ByteNoise {
    /// The delimiter ending a frame on this link.
    pub(super) fn delimiter(self) -> u8 {
        match self {
            ByteNoise::Uart => 0x00,
            ByteNoise::Slcan => b'\r',
        }
    }

    fn corrupt(self, rng: &mut ChaCha8Rng, b: u8) -> u8 {
        match self {
            ByteNoise::Uart => b ^ rng.random_range(1..=255u8),
            ByteNoise::Slcan => pick_byte(rng, is_slcan_noise, u16::from(b)),
        }
    }

    /// `n` garbage bytes (delimiter excluded) appended to `out`.
    fn garbage(self, rng: &mut ChaCha8Rng, n: usize, out: &mut Vec<u8>) {
        let start = out.len();
        match self {
            ByteNoise::Uart => {
                for _ in 0..n {
                    out.push(rng.random_range(1..=255u8));
                }
                if is_valid_uart_frame(&out[start..]) {
                    out[start] = 0xFF; // a COBS code running past the end
                }
            }
            ByteNoise::Slcan => {
                out.push(pick_byte(rng, is_slcan_garbage_head, 0x100));
                for _ in 1..n {
                    out.push(pick_byte(rng, is_slcan_garbage_byte, 0x100));
                }
            }
        }
    }
}

/// An encoded byte frame, delimiter last (a UART packet, an SLCAN line),
/// held in a buffer of the caller's.
pub(super) struct Encoded<'a> {
    /// The frame with its delimiter.
    pub bytes: &'a mut Vec<u8>,
    /// The link's kind of damage.
    pub noise: ByteNoise,
}

impl Unit for Encoded<'_> {
    type Sink = Vec<u8>;

    fn len(&self) -> usize {
        self.bytes.len().saturating_sub(1)
    }

    fn truncate(&mut self, n: usize) {
        if let Some(delimiter) = self.bytes.pop() {
            self.bytes.truncate(n);
            self.bytes.push(delimiter);
        }
    }

    fn corrupt(&mut self, p: f64, rng: &mut ChaCha8Rng) -> u64 {
        let mut hit = 0;
        for b in self.bytes.iter_mut() {
            if rng.random_bool(p) {
                *b = self.noise.corrupt(rng, *b);
                hit += 1;
            }
        }
        hit
    }

    fn send(self, sink: &mut Vec<u8>) {
        sink.extend_from_slice(self.bytes);
    }
}

/// A CAN frame on the bus. The bus's CRC means a receiver never sees flipped
/// bits, so a damaged frame also gets a wrong DLC (see
/// [CAN faults](super#can-faults)).
pub(super) struct BusFrame {
    frame: CanFrame,
    /// The frame's DLC as the board meant it.
    right_len: u8,
}

impl BusFrame {
    pub(super) fn new(frame: CanFrame) -> Self {
        Self {
            right_len: frame.len.min(8),
            frame,
        }
    }
}

impl Unit for BusFrame {
    type Sink = Vec<CanFrame>;

    fn len(&self) -> usize {
        usize::from(self.frame.len.min(8))
    }

    fn truncate(&mut self, n: usize) {
        set_len(&mut self.frame, n as u8);
    }

    fn corrupt(&mut self, p: f64, rng: &mut ChaCha8Rng) -> u64 {
        let n = self.len();
        let mut hit = 0;
        for b in &mut self.frame.data[..n] {
            if rng.random_bool(p) {
                *b ^= rng.random_range(1..=255u8);
                hit += 1;
            }
        }
        if hit > 0 {
            // A wrong DLC in 0..=8, uniformly, without the right one.
            let mut dlc = rng.random_range(0..8u8);
            if dlc >= self.right_len {
                dlc += 1;
            }
            set_len(&mut self.frame, dlc);
        }
        hit
    }

    fn send(self, sink: &mut Vec<CanFrame>) {
        sink.push(self.frame);
    }
}

/// One ChaCha8 stream per fault kind.
#[derive(Debug, Clone)]
struct FaultRngs {
    corrupt: ChaCha8Rng,
    drop: ChaCha8Rng,
    truncate: ChaCha8Rng,
    garbage: ChaCha8Rng,
    reorder: ChaCha8Rng,
}

impl FaultRngs {
    /// The fault kinds' streams of the seed ([`crate::rng_stream`]), none
    /// shared with the simulation's noise.
    fn new(seed: u64) -> Self {
        use crate::rng_stream::{self as s, generator};
        Self {
            corrupt: generator(seed, s::FAULT_CORRUPT),
            drop: generator(seed, s::FAULT_DROP),
            truncate: generator(seed, s::FAULT_TRUNCATE),
            garbage: generator(seed, s::FAULT_GARBAGE),
            reorder: generator(seed, s::FAULT_REORDER),
        }
    }
}

/// The faults in force and their generators; every injection is counted in
/// the [`FaultCounters`] passed in.
#[derive(Debug, Clone)]
pub(super) struct FaultStage {
    faults: Faults,
    rng: FaultRngs,
}

impl FaultStage {
    /// `faults` (validated), drawing from generators seeded by `seed`.
    pub(super) fn new(faults: Faults, seed: u64) -> Result<Self, WireError> {
        faults.validate()?;
        Ok(Self {
            faults,
            rng: FaultRngs::new(seed),
        })
    }

    pub(super) fn faults(&self) -> &Faults {
        &self.faults
    }

    /// Changes the faults; the generators run on. Refused, leaving them as
    /// they were, if out of range.
    pub(super) fn set_faults(&mut self, faults: Faults) -> Result<(), WireError> {
        faults.validate()?;
        self.faults = faults;
        Ok(())
    }

    /// True when the board is gone at board time `t_us`.
    pub(super) fn disconnects_at(&self, t_us: u64) -> bool {
        self.faults
            .disconnect_after_s
            .is_some_and(|d| t_us as f64 >= d * 1e6)
    }

    /// Sends `unit` to `sink` with drop, truncation and corruption applied.
    /// True when a fault hit it.
    pub(super) fn send<U: Unit>(
        &mut self,
        mut unit: U,
        sink: &mut U::Sink,
        count: &mut FaultCounters,
    ) -> bool {
        let f = self.faults;
        let n = unit.len();
        let drop = f.drop_frame_prob > 0.0 && self.rng.drop.random_bool(f.drop_frame_prob);
        let cut =
            if f.truncate_prob > 0.0 && self.rng.truncate.random_bool(f.truncate_prob) && n >= 2 {
                Some(self.rng.truncate.random_range(1..n))
            } else {
                None
            };
        if drop {
            count.dropped_frames += 1;
            return true;
        }
        if let Some(k) = cut {
            count.truncated_frames += 1;
            unit.truncate(k);
        }
        let mut corrupted = false;
        if f.corrupt_byte_prob > 0.0 {
            let hit = unit.corrupt(f.corrupt_byte_prob, &mut self.rng.corrupt);
            count.corrupted_bytes += hit;
            if hit > 0 {
                count.corrupted_frames += 1;
                corrupted = true;
            }
        }
        unit.send(sink);
        cut.is_some() || corrupted
    }

    /// Puts `units` (one sample's frames) in a random order when
    /// `reorder_frames` is on.
    pub(super) fn reorder<T, const N: usize>(
        &mut self,
        units: &mut [T; N],
        count: &mut FaultCounters,
    ) {
        if !self.faults.reorder_frames {
            return;
        }
        let identity: [usize; N] = std::array::from_fn(|i| i);
        let mut order = identity;
        for i in (1..N).rev() {
            let j = self.rng.reorder.random_range(0..=i);
            order.swap(i, j);
            units.swap(i, j);
        }
        if order != identity {
            count.reordered_samples += 1;
        }
    }

    /// With probability `garbage_prob`, a garbage burst of bytes and its
    /// delimiter.
    pub(super) fn garbage_bytes(
        &mut self,
        noise: ByteNoise,
        out: &mut Vec<u8>,
        count: &mut FaultCounters,
    ) {
        if !self.burst_due() {
            return;
        }
        let n = self.rng.garbage.random_range(1..=MAX_GARBAGE_LEN);
        noise.garbage(&mut self.rng.garbage, n, out);
        out.push(noise.delimiter());
        count.garbage_bursts += 1;
        count.garbage_bytes += n as u64;
    }

    /// With probability `garbage_prob`, a burst of 1–[`MAX_GARBAGE_FRAMES`]
    /// data frames whose identifiers are not in `known`.
    pub(super) fn garbage_frames(
        &mut self,
        known: &[(u32, bool)],
        out: &mut Vec<CanFrame>,
        count: &mut FaultCounters,
    ) {
        if !self.burst_due() {
            return;
        }
        let rng = &mut self.rng.garbage;
        for _ in 0..rng.random_range(1..=MAX_GARBAGE_FRAMES) {
            if let Some(frame) = garbage_frame(rng, known) {
                count.garbage_frames += 1;
                count.garbage_bytes += u64::from(frame.len);
                out.push(frame);
            }
        }
        count.garbage_bursts += 1;
    }

    fn burst_due(&mut self) -> bool {
        let p = self.faults.garbage_prob;
        p > 0.0 && self.rng.garbage.random_bool(p)
    }
}

/// Sets a frame's DLC to `len` (at most 8), zeroing the bytes past it.
fn set_len(frame: &mut CanFrame, len: u8) {
    let len = len.min(8);
    frame.len = len;
    for b in &mut frame.data[usize::from(len)..] {
        *b = 0;
    }
}

/// A data frame with an identifier not in `known` (11-bit, or 29-bit one
/// time in four), a random DLC and payload. `None` only if every 11-bit
/// identifier is known.
fn garbage_frame(rng: &mut ChaCha8Rng, known: &[(u32, bool)]) -> Option<CanFrame> {
    let extended = rng.random_bool(0.25);
    let max = if extended {
        EXTENDED_ID_MAX
    } else {
        STANDARD_ID_MAX
    };
    let mut id = rng.random_range(0..=max);
    if known.contains(&(id, extended)) {
        // The next unknown identifier up, wrapping; the map knows a handful.
        id = (1..=max)
            .map(|d| (id + d) % (max + 1))
            .find(|i| !known.contains(&(*i, extended)))?;
    }
    let len = rng.random_range(0..=8u8);
    let mut data = [0u8; 8];
    rng.fill(&mut data[..usize::from(len)]);
    Some(CanFrame {
        id,
        extended,
        kind: FrameKind::Data,
        len,
        data,
    })
}

/// True when `encoded` (no delimiter) is a COBS frame holding a packet with a
/// valid CRC.
fn is_valid_uart_frame(encoded: &[u8]) -> bool {
    let mut buf = [0u8; MAX_GARBAGE_LEN + 1];
    match cobs::decode(encoded, &mut buf) {
        Ok(n) if n >= 3 => {
            crc16_ccitt_false(&buf[..n - 2]) == u16::from_le_bytes([buf[n - 2], buf[n - 1]])
        }
        _ => false,
    }
}

/// A byte that replaces an SLCAN byte: no hex digit, CR, LF or BELL.
fn is_slcan_noise(b: u8) -> bool {
    !b.is_ascii_hexdigit() && is_slcan_garbage_byte(b)
}

/// Any byte of an SLCAN garbage burst: no CR, LF or BELL.
fn is_slcan_garbage_byte(b: u8) -> bool {
    !matches!(b, b'\r' | b'\n' | SLCAN_BELL)
}

/// The first byte of an SLCAN garbage burst: a control or non-ASCII byte, so
/// the line is never a frame or a reply.
fn is_slcan_garbage_head(b: u8) -> bool {
    is_slcan_garbage_byte(b) && !(0x20..=0x7E).contains(&b)
}

/// A uniformly drawn byte satisfying `allowed`, other than `except` (pass a
/// value above 0xFF to exclude none).
fn pick_byte(rng: &mut ChaCha8Rng, allowed: fn(u8) -> bool, except: u16) -> u8 {
    let ok = |b: &u8| allowed(*b) && u16::from(*b) != except;
    let n = (0..=255u8).filter(ok).count();
    if n == 0 {
        return 0;
    }
    let i = rng.random_range(0..n);
    (0..=255u8).filter(ok).nth(i).unwrap_or(0)
}
