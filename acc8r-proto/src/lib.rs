//! # proto — sans-io codecs for the ACC8-R board
//!
//! Bytes or frames in; samples, board events and counted problems out. No I/O,
//! no clock, no threads: the serial, SLCAN, SocketCAN and candump front ends
//! own the ports and files and feed these codecs, and the simulated board uses
//! the encoders, so the mock exercises the same decoding code as the hardware.
//!
//! | module | contents |
//! |--------|----------|
//! | [`uart`] | the UART packet stream (ICD section 5): [`UartDecoder`], packet encoders |
//! | [`can`] | the CAN frame map from the DBC, the sample assembler [`CanDecoder`], [`CanEncoder`] (ICD sections 4 and 6) |
//! | [`dbc`] | a DBC parser and signal codec, Intel and Motorola byte order |
//! | [`slcan`] | the SLCAN (Lawicel) line codec |
//! | [`candump`] | the `candump -L` log format, reader and writer |
//! | [`frame`] | [`CanFrame`], our own plain CAN frame |
//! | [`motor`] | the hip drive's messages |
//! | [`stats`] | [`ProblemKind`], [`DecodeStats`]: every problem counted with its first occurrence |
//! | [`cobs`], [`crc`] | COBS and CRC-16/CCITT-FALSE |
//!
//! Invariants, checked by the property tests in `acc8r-proto/tests/proto_props.rs`:
//!
//! * no input makes a decoder panic;
//! * a decoder's output (events and stats) does not depend on how its input
//!   is chunked;
//! * a UART sample comes only from a packet whose CRC matched; a CAN sample
//!   only from the three frames of one `seq`, never completed from another
//!   sample's values;
//! * every problem is counted by kind, with the position of its first
//!   occurrence; samples lost are [`DecodeStats::lost_samples`].
//!
//! Board time: the UART carries it in every sample; CAN carries it in TIME
//! frames once a second, and every other CAN sample's board time is
//! extrapolated from the latest TIME frame — see [`can`] and
//! [`can::BoardTimeSource`].
//!
//! ```
//! use acc8r_proto::{uart, UartDecoder, UartEvent};
//! use acc8r_proto::RawSample;
//!
//! // A simulated board's byte stream, cut into awkward chunks.
//! let mut wire = vec![0x00];
//! for k in 0..100u64 {
//!     let counts = [k as i16, 0, 0, 0, 0, 0, 0, -(k as i16)];
//!     uart::encode_sample(&RawSample { seq: k, board_time_us: 2000 * k, counts, resolver: 0, flags: 0 }, &mut wire);
//! }
//! let mut decoder = UartDecoder::new();
//! let mut seqs = Vec::new();
//! for chunk in wire.chunks(13) {
//!     decoder.push(chunk, &mut |e| if let UartEvent::Sample(s) = e { seqs.push(s.seq) });
//! }
//! assert_eq!(seqs, (0..100).collect::<Vec<u64>>());
//! assert_eq!(decoder.stats().lost_samples(), 0);
//! ```
//!
//! The ICD's gaps and ambiguities, and how these codecs read them, are in
//! `acc8r-proto/src/ICD-NOTES.md`.

pub mod can;
pub mod candump;
pub mod cobs;
pub mod crc;
pub mod dbc;
pub mod frame;
pub mod icd;
pub mod slcan;
pub mod stats;
pub mod uart;

use std::sync::OnceLock;

pub use can::{
    BoardTimeSource, CanConfig, CanDecoder, CanEncoder, CanEvent, CanLayout, CanMap, CanSample,
};
pub use candump::{CandumpReader, CandumpRecord};
pub use dbc::Dbc;
pub use frame::{CanFrame, FrameKind};
pub use icd::{flags, BoardStatus, Command, MotorCommand, MotorFeedback, MotorMode, RawSample};
pub use slcan::{SlcanDecoder, SlcanEvent};
pub use stats::{DecodeStats, Problem, ProblemKind};
pub use uart::{UartDecoder, UartEvent};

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
    let mut d = UartDecoder::new();
    let mut parts = Vec::new();
    let split = bytes
        .first()
        .map_or(0, |&b| usize::from(b) % (bytes.len() + 1));
    d.push(&bytes[..split], &mut |e| parts.push(e));
    for chunk in bytes[split..].chunks(7) {
        d.push(chunk, &mut |e| parts.push(e));
    }
    d.finish(&mut |e| parts.push(e));
    assert_eq!(whole, parts, "UART events depend on chunking");
    assert_eq!(&stats, d.stats(), "UART stats depend on chunking");
    let seqs: Vec<u64> = whole
        .iter()
        .filter_map(|e| {
            if let UartEvent::Sample(s) = e {
                Some(s.seq)
            } else {
                None
            }
        })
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
/// [`frames_from_bytes`] and checks the invariants (sequence numbers
/// increasing, only CAN-representable flags, counts consistent).
///
/// # Panics
///
/// Only when the assembler breaks an invariant.
pub fn fuzz_can(bytes: &[u8]) {
    let Some(layout) = acc8r_layout() else {
        panic!("the built-in acc8r.dbc does not compile into a layout");
    };
    let mut d = CanDecoder::with_defaults(layout.clone());
    let mut seqs = Vec::new();
    let frames = frames_from_bytes(bytes);
    let mut check = |e: CanEvent| {
        if let CanEvent::Sample(s) = e {
            assert_eq!(
                s.raw.flags & !can::CAN_FLAGS_MASK,
                0,
                "flags outside the CAN layout"
            );
            seqs.push(s.raw.seq);
        }
    };
    for f in &frames {
        d.push(f, None, &mut check);
    }
    d.finish(&mut check);
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "sequence numbers must increase"
    );
    assert_eq!(seqs.len() as u64, d.stats().samples);
    assert_eq!(d.stats().consumed, frames.len() as u64);
}

/// A fuzz target for the SLCAN decoder: whole versus chunked.
///
/// # Panics
///
/// Only when the decoder's output depends on chunking.
pub fn fuzz_slcan(bytes: &[u8]) {
    let whole = slcan::decode_all(bytes);
    let mut d = SlcanDecoder::new();
    let mut events = Vec::new();
    for chunk in bytes.chunks(bytes.first().map_or(1, |&b| usize::from(b % 16) + 1)) {
        d.push(chunk, &mut |e| events.push(e));
    }
    d.finish(&mut |e| events.push(e));
    assert_eq!(
        whole,
        (events, *d.stats()),
        "SLCAN output depends on chunking"
    );
}

/// A fuzz target for the candump reader: whole versus chunked, and every
/// record written back and read again gives the same frame.
///
/// # Panics
///
/// Only when an invariant breaks.
pub fn fuzz_candump(bytes: &[u8]) {
    let whole = candump::read_all(bytes);
    let mut r = CandumpReader::new();
    let mut events = Vec::new();
    for chunk in bytes.chunks(bytes.first().map_or(1, |&b| usize::from(b % 32) + 1)) {
        r.push(chunk, &mut |e| events.push(e));
    }
    r.finish(&mut |e| events.push(e));
    assert_eq!(
        whole,
        (events, *r.stats()),
        "candump output depends on chunking"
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
