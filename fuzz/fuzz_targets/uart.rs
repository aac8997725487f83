//! Fuzz target `uart`: the UART packet decoder (COBS, CRC-16, packet types;
//! ICD section 5). The input is a board → host byte stream.
//!
//! `acc8r_proto::fuzz_uart` decodes it whole and in chunks and checks the
//! invariants (the same events and counts either way, sequence numbers
//! increasing, every byte consumed); it panics only when the decoder breaks
//! one. Run with `cargo +nightly fuzz run uart` (see `fuzz/README.md`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| acc8r_proto::fuzz_uart(data));
