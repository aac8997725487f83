//! # acc8r_proto — sans-io codecs for the ACC8-R board
//!
//! Bytes or frames in; samples, board events and counted problems out. No I/O,
//! no clock, no threads, no randomness: the serial, SLCAN, SocketCAN and
//! candump front ends (crate `drivers`) own the ports and files and feed these
//! codecs, passing in each input's receive time; the simulated board (crate
//! `sim`) uses the encoders, so the simulated rig exercises the same decoding
//! code as the hardware. The crate depends on `estimator` (for the sample
//! vocabulary), `serde`, `thiserror` and nothing that does I/O.
//!
//! | module | contents |
//! |--------|----------|
//! | [`icd`] | the ICD vocabulary: [`RawSample`] and its [`flags`], [`BoardStatus`], [`Command`], [`MotorCommand`] / [`MotorFeedback`], the sample-rate range, the STATUS check |
//! | [`uart`] | the UART packet stream (ICD section 5): [`UartDecoder`], packet encoders |
//! | [`can`] | CAN (ICD sections 4 and 6): [`can::map`] the frame map ([`CanMap`]), [`can::layout`] the layout compiler ([`CanLayout`]), [`can::decoder`] the ACC_A/B/C assembler with board-time provenance ([`CanDecoder`], [`BoardTimeSource`]), [`can::encoder`] ([`CanEncoder`]) |
//! | [`bits`] | the one bit codec: Intel and Motorola signals, used by both [`dbc`] and [`can`] |
//! | [`dbc`] | a DBC parser and physical-value signal codec |
//! | [`slcan`] | the SLCAN (Lawicel) line codec [`SlcanDecoder`], and the `C` / `Sn` / `O` open as a sans-io state machine ([`slcan::SlcanSetup`]) |
//! | [`candump`] | the `candump -L` log format, reader [`CandumpReader`] and writer |
//! | [`frame`] | [`CanFrame`], our own plain CAN frame |
//! | [`stats`] | [`ProblemKind`], [`Problem`], [`DecodeStats`]: every problem counted by kind, with its position |
//! | [`cobs`], [`crc`] | COBS and CRC-16/CCITT-FALSE (see `docs/benchmarks.md` for which implementation and why) |
//! | [`queued`] | the decoders' queued form written once; [`ByteDecoder`], the common shape of the byte-stream decoders |
//! | [`fuzz`] | the fuzz targets' entry points, re-exported here ([`fuzz_uart`], [`fuzz_can`], [`fuzz_slcan`], [`fuzz_candump`], [`frames_from_bytes`]) |
//!
//! # Decoders: push, then poll
//!
//! The four decoders ([`UartDecoder`], [`CanDecoder`], [`SlcanDecoder`],
//! [`CandumpReader`]) follow the sans-io style of quinn-proto: `push` the next
//! input (bytes, or a frame with its receive time), then `poll` the events it
//! completed until `None`; at the end of the stream `finish`, and poll the
//! rest. Time is always passed in, never read.
//!
//! ```
//! use acc8r_proto::{uart, RawSample, UartDecoder, UartEvent};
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
//!     decoder.push(chunk);
//!     while let Some(event) = decoder.poll() {
//!         if let UartEvent::Sample(s) = event {
//!             seqs.push(s.seq);
//!         }
//!     }
//! }
//! decoder.finish();
//! assert_eq!(decoder.poll(), None);
//! assert_eq!(seqs, (0..100).collect::<Vec<u64>>());
//! assert_eq!(decoder.stats().lost_samples(), 0);
//! ```
//!
//! Each decoder also has the allocation-free callback form, for hot paths:
//! `push_with(input, &mut out)` and `finish_with(&mut out)` hand each event to
//! `out` as it is found. Both forms give exactly the same events.
//!
//! # Invariants
//!
//! Checked by the property tests in `acc8r-proto/tests/proto_props.rs` and by
//! the fuzz entry points in [`fuzz`]:
//!
//! * no input makes a decoder panic;
//! * a decoder's output (events and stats) does not depend on how its input
//!   is chunked, nor on the form (`push`/`poll` or `push_with`);
//! * a UART sample comes only from a packet whose CRC matched; a CAN sample
//!   only from the three frames of one `seq`, never completed from another
//!   sample's values;
//! * every problem is counted by kind in [`stats`], and handed out as an event
//!   with its kind and position (byte offset, frame index or line, and the
//!   sample index); samples lost are [`DecodeStats::lost_samples`].
//!
//! Board time: the UART carries it in every sample; CAN carries it in TIME
//! frames once a second, and every other CAN sample's board time is
//! extrapolated from the latest TIME frame — each [`CanSample`] says which
//! ([`BoardTimeSource`]); see [`can`].
//!
//! The ICD's gaps and ambiguities, and how these codecs read them, are in
//! `acc8r-proto/src/ICD-NOTES.md`.

pub mod bits;
pub mod can;
pub mod candump;
pub mod cobs;
pub mod crc;
pub mod dbc;
pub mod frame;
pub mod fuzz;
pub mod icd;
pub mod queued;
pub mod slcan;
pub mod stats;
pub mod uart;

pub use can::{
    BoardTimeSource, CanConfig, CanDecoder, CanEncoder, CanEvent, CanLayout, CanMap, CanSample,
};
pub use candump::{CandumpReader, CandumpRecord};
pub use dbc::Dbc;
pub use frame::{CanFrame, FrameKind};
pub use fuzz::{frames_from_bytes, fuzz_can, fuzz_candump, fuzz_slcan, fuzz_uart};
pub use icd::{flags, BoardStatus, Command, MotorCommand, MotorFeedback, MotorMode, RawSample};
pub use queued::ByteDecoder;
pub use slcan::{SlcanDecoder, SlcanEvent};
pub use stats::{DecodeStats, Problem, ProblemKind};
pub use uart::{UartDecoder, UartEvent};
