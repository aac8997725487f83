//! Fuzz target `candump`: the `candump -L` log reader. The input is a log
//! file.
//!
//! `acc8r_proto::fuzz_candump` reads it whole and in chunks (the same
//! events and counts either way) and writes every record back and reads it
//! again (the same frame); it panics only when an invariant breaks. Run with
//! `cargo +nightly fuzz run candump` (see `fuzz/README.md`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| acc8r_proto::fuzz_candump(data));
