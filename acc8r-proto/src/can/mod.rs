//! The ACC8-R CAN protocol (ICD section 4, motor drive section 6): one frame
//! map built from the DBC, one sans-io sample assembler, one encoder.
//!
//! * [`CanLayout`]: which messages and signals carry what, compiled from a
//!   parsed [`Dbc`](crate::dbc::Dbc) and a [`CanMap`] of names (defaults: `fixtures/acc8r.dbc`,
//!   built in as [`ACC8R_DBC`]), optionally moved to another base identifier.
//! * [`CanDecoder`]: frames with their receive times in ([`CanDecoder::push`]),
//!   [`CanEvent`]s out ([`CanDecoder::poll`]); or, on the hot path,
//!   [`CanDecoder::push_with`] with a callback.
//! * [`CanEncoder`]: samples and heartbeats to frames, for the simulated board.
//!
//! # Assembly
//!
//! Each sample comes as three frames ACC_A, ACC_B, ACC_C with the same 8-bit
//! `seq`, in any order, all before any frame of the next sample. The decoder
//! keeps one sample open. A frame with the open sample's `seq` fills its part
//! (an identical second copy counts as `duplicate_frame` and is ignored; a
//! different one as `conflicting_frame`, and the sample is then discarded).
//! A frame with another `seq` starts the next sample: the open one, if still
//! incomplete, is dropped and counted as `incomplete_sample` — it is never
//! completed from other samples' values — and a step of `d > 1` counts `d − 1`
//! samples as `seq_gap`. Sequence numbers are unwrapped to 64 bits, always
//! forward. An 8-bit `seq` cannot see a loss of 256 samples or more (0.5 s at
//! 500 Hz); the TIME frames can, see below.
//!
//! Flags are mapped to the UART layout of [`crate::icd::flags`]: bits 0–7
//! overrange of ch1–ch8, bit 8 LOS, bit 9 DOS, bit 10 LOT.
//!
//! # Board time
//!
//! Board time comes in TIME frames only: with the first sample and then once a
//! second. A sample whose `seq` matches the latest TIME frame gets that time
//! ([`BoardTimeSource::Measured`]). **Every other sample's board time is
//! extrapolated**: the latest TIME frame's time plus the `seq` difference ×
//! 1/fs, rounded to the µs ([`BoardTimeSource::Extrapolated`]), with fs from
//! the latest valid STATUS frame or else the configured nominal rate
//! ([`CanConfig::nominal_fs_hz`]). Each TIME frame is checked against that
//! prediction; a difference of more than half a sample period (or 0.1 % of the
//! interval) is counted as `board_time_jump` — this is how a loss of 256
//! samples or more shows up. Samples completed before the first TIME frame are
//! held back (up to [`CanConfig::max_samples_awaiting_time`]) and handed out,
//! extrapolated backwards, when it arrives; samples that never get a time are
//! counted as `no_board_time`. The ICD does not say whether a TIME frame comes
//! before or after its sample's ACC frames; when it comes after, that sample
//! has already been handed out as extrapolated, and the TIME frame serves the
//! samples after it.
//!
//! ```
//! use acc8r_proto::can::{BoardTimeSource, CanDecoder, CanEncoder, CanEvent, CanLayout};
//! use acc8r_proto::RawSample;
//!
//! let layout = CanLayout::acc8r().unwrap();
//! let encoder = CanEncoder::new(layout.clone());
//! let mut decoder = CanDecoder::with_defaults(layout);
//! let sample = RawSample { seq: 3, board_time_us: 6000, counts: [1, 2, 3, 4, 5, 6, 7, -8], resolver: 9, flags: 0x0101 };
//! let [a, b, c] = encoder.encode_sample(&sample).unwrap();
//! let mut got = Vec::new();
//! for (k, frame) in [encoder.encode_time(3, 6000), c, a, b].iter().enumerate() {
//!     decoder.push(frame, Some(1_000_000 * k as u64)); // receive time, ns
//!     while let Some(event) = decoder.poll() {
//!         if let CanEvent::Sample(s) = event {
//!             got.push(s);
//!         }
//!     }
//! }
//! assert_eq!(got.len(), 1);
//! assert_eq!(got[0].raw, sample);
//! assert_eq!(got[0].board_time, BoardTimeSource::Measured);
//! assert_eq!(got[0].host_time_ns, Some(3_000_000)); // of the frame that completed it
//! ```
//!
//! # Modules
//!
//! | module | contents |
//! |--------|----------|
//! | [`map`] | [`CanMap`]: which DBC messages and signals carry what |
//! | [`layout`] | [`CanLayout`]: the map compiled against a DBC (ids, lengths, [`BitField`](crate::bits::BitField)s), rebasing |
//! | [`decoder`] | [`CanDecoder`]: the ACC_A/B/C assembler and board-time provenance ([`BoardTimeSource`]) |
//! | [`encoder`] | [`CanEncoder`]: samples, TIME, STATUS and motor messages to frames |

use estimator::N_CHANNELS;

use crate::icd::flags;

pub mod decoder;
pub mod encoder;
pub mod layout;
pub mod map;

pub use decoder::{BoardTimeSource, CanConfig, CanDecoder, CanEvent, CanSample};
pub use encoder::{CanEncodeError, CanEncoder};
pub use layout::{CanLayout, CanSetupError};
pub use map::CanMap;

/// The ICD's default base identifier `B` (ACC_A).
pub const DEFAULT_BASE_ID: u32 = 0x120;

/// The board's DBC (a copy of the ICD's `acc8r.dbc`, `fixtures/acc8r.dbc`).
pub const ACC8R_DBC: &str = include_str!("../../../fixtures/acc8r.dbc");

/// The ICD's default sample rate, Hz.
pub const DEFAULT_FS_HZ: f64 = 500.0;

/// Flag bits a CAN sample can carry (bits 0–10).
pub const CAN_FLAGS_MASK: u16 = flags::OVERRANGE_MASK | flags::RESOLVER_FAULT_MASK;

/// The channels' names, for messages.
const CHANNEL_NAMES: [&str; N_CHANNELS] = ["ch1", "ch2", "ch3", "ch4", "ch5", "ch6", "ch7", "ch8"];

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests;
