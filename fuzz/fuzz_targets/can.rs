//! Fuzz target `can`: the CAN sample assembler with the ICD's frame map (ICD
//! section 4). Each 14 bytes of the input are one frame: identifier (u32 LE),
//! flags, DLC, 8 data bytes (`acc8r_proto::frames_from_bytes`).
//!
//! `acc8r_proto::fuzz_can` feeds the frames and checks the invariants
//! (sequence numbers increasing, only CAN-representable flags, counts
//! consistent); it panics only when the assembler breaks one. Run with
//! `cargo +nightly fuzz run can` (see `fuzz/README.md`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| acc8r_proto::fuzz_can(data));
