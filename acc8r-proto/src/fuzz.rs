//! Entry points for the fuzz targets in `fuzz/` (cargo-fuzz, libFuzzer) and
//! for the stable smoke run in `sim/tests/fuzz_corpus.rs`. Each takes the
//! fuzzer's bytes and panics only when a decoder breaks an invariant;
//! malformed input on its own never makes it panic. They are re-exported at
//! the crate root (`acc8r_proto::fuzz_uart`, …).
//!
//! Each decodes its input twice: whole, with the allocation-free callback
//! form (`push_with` / `finish_with`), and in chunks chosen from the data,
//! with the queued form (`push`, `poll`, `finish`). Both must give the same
//! events and the same [`DecodeStats`].

use std::sync::OnceLock;

use crate::can::{self, CanDecoder, CanEvent, CanLayout};
use crate::candump::{self, CandumpReader};
use crate::frame::{CanFrame, FrameKind};
use crate::queued::ByteDecoder;
use crate::slcan::{self, SlcanDecoder};
use crate::stats::DecodeStats;
use crate::uart::{self, UartDecoder, UartEvent};

/// Everything a decoder's queued form has for now.
fn drain<E>(mut poll: impl FnMut() -> Option<E>, into: &mut Vec<E>) {
    while let Some(e) = poll() {
        into.push(e);
    }
}

/// `bytes` through `d`'s queued form, first `split` bytes, then chunks of
/// `chunk`, polling after each push: the events and the totals.
fn queued<D: ByteDecoder>(
    mut d: D,
    bytes: &[u8],
    split: usize,
    chunk: usize,
) -> (Vec<D::Event>, DecodeStats) {
    let mut events = Vec::new();
    let (head, tail) = bytes.split_at(split.min(bytes.len()));
    for piece in std::iter::once(head).chain(tail.chunks(chunk.max(1))) {
        d.push(piece);
        drain(|| d.poll(), &mut events);
    }
    d.finish();
    drain(|| d.poll(), &mut events);
    (events, *d.stats())
}

/// A fuzz target for the UART decoder: decodes `bytes` whole and again in
/// chunks chosen from the data, and checks the invariants (same output either
/// way, sequence numbers increasing, counts consistent).
///
/// # Panics
///
/// Only when the decoder breaks an invariant — that is what a fuzzer looks
/// for. Malformed input itself never panics.
pub fn fuzz_uart(bytes: &[u8]) {
    let (whole, stats) = uart::decode_all(bytes);
    let split = bytes
        .first()
        .map_or(0, |&b| usize::from(b) % (bytes.len() + 1));
    let (parts, chunked) = queued(UartDecoder::new(), bytes, split, 7);
    assert_eq!(
        whole, parts,
        "UART events depend on chunking or on the form"
    );
    assert_eq!(stats, chunked, "UART stats depend on chunking");
    let seqs: Vec<u64> = whole
        .iter()
        .filter_map(UartEvent::sample)
        .map(|s| s.seq)
        .collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "sequence numbers must increase"
    );
    assert_eq!(seqs.len() as u64, stats.samples);
    assert_eq!(stats.consumed, bytes.len() as u64);
}

fn acc8r_layout() -> Option<&'static CanLayout> {
    static LAYOUT: OnceLock<Option<CanLayout>> = OnceLock::new();
    LAYOUT.get_or_init(|| CanLayout::acc8r().ok()).as_ref()
}

/// Turns fuzzer bytes into frames: each 14 bytes are an identifier (u32 LE,
/// unmasked), a flag byte (bit 0 extended, bits 1–2 kind: 1 remote, 2 error,
/// else data), a length byte (unchecked, may exceed 8) and 8 data bytes.
pub fn frames_from_bytes(bytes: &[u8]) -> Vec<CanFrame> {
    bytes
        .chunks_exact(14)
        .map(|c| {
            let mut data = [0u8; 8];
            data.copy_from_slice(&c[6..14]);
            CanFrame {
                id: u32::from_le_bytes([c[0], c[1], c[2], c[3]]),
                extended: c[4] & 1 != 0,
                kind: match (c[4] >> 1) & 3 {
                    1 => FrameKind::Remote,
                    2 => FrameKind::Error,
                    _ => FrameKind::Data,
                },
                len: c[5],
                data,
            }
        })
        .collect()
}

/// A fuzz target for the CAN assembler with the ICD layout: feeds
/// [`frames_from_bytes`] through both forms and checks the invariants (the
/// same events either way, sequence numbers increasing, only
/// CAN-representable flags, counts consistent).
///
/// # Panics
///
/// Only when the assembler breaks an invariant.
pub fn fuzz_can(bytes: &[u8]) {
    let Some(layout) = acc8r_layout() else {
        panic!("the built-in acc8r.dbc does not compile into a layout");
    };
    let frames = frames_from_bytes(bytes);
    let mut d = CanDecoder::with_defaults(layout.clone());
    let mut events = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        d.push_with(f, Some(k as u64), &mut |e| events.push(e));
    }
    d.finish_with(&mut |e| events.push(e));
    let mut q = CanDecoder::with_defaults(layout.clone());
    let mut queued = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        q.push(f, Some(k as u64));
        drain(|| q.poll(), &mut queued);
    }
    q.finish();
    drain(|| q.poll(), &mut queued);
    assert_eq!(events, queued, "CAN events depend on the form");
    assert_eq!(d.stats(), q.stats(), "CAN stats depend on the form");
    let mut seqs = Vec::new();
    for e in &events {
        if let CanEvent::Sample(s) = e {
            assert_eq!(
                s.raw.flags & !can::CAN_FLAGS_MASK,
                0,
                "flags outside the CAN layout"
            );
            seqs.push(s.raw.seq);
        }
    }
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "sequence numbers must increase"
    );
    assert_eq!(seqs.len() as u64, d.stats().samples);
    assert_eq!(d.stats().consumed, frames.len() as u64);
}

/// A fuzz target for the SLCAN decoder: whole (callback form) versus chunked
/// (queued form).
///
/// # Panics
///
/// Only when the decoder's output depends on chunking or on the form.
pub fn fuzz_slcan(bytes: &[u8]) {
    let chunk = bytes.first().map_or(1, |&b| usize::from(b % 16) + 1);
    assert_eq!(
        slcan::decode_all(bytes),
        queued(SlcanDecoder::new(), bytes, 0, chunk),
        "SLCAN output depends on chunking or on the form"
    );
}

/// A fuzz target for the candump reader: whole (callback form) versus
/// chunked (queued form), and every record written back and read again gives
/// the same frame.
///
/// # Panics
///
/// Only when an invariant breaks.
pub fn fuzz_candump(bytes: &[u8]) {
    let whole = candump::read_all(bytes);
    let chunk = bytes.first().map_or(1, |&b| usize::from(b % 32) + 1);
    assert_eq!(
        whole,
        queued(CandumpReader::new(), bytes, 0, chunk),
        "candump output depends on chunking or on the form"
    );
    for e in &whole.0 {
        if let candump::CandumpEvent::Record(rec) = e {
            let line = candump::format_record(rec);
            let back = candump::parse_line(&line, 1);
            let same = matches!(&back, Ok(Some(b)) if b.frame == rec.frame && b.interface == rec.interface && b.direction == rec.direction);
            assert!(same, "{line:?} does not read back: {back:?}");
        }
    }
}
