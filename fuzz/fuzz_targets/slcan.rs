//! Fuzz target `slcan`: the SLCAN (Lawicel) line decoder. The input is an
//! adapter → host byte stream.
//!
//! `acc8r_proto::fuzz_slcan` decodes it whole and in chunks and checks
//! that the events and counts are the same; it panics only when they are not.
//! Run with `cargo +nightly fuzz run slcan` (see `fuzz/README.md`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| acc8r_proto::fuzz_slcan(data));
