//! A stable-toolchain smoke run of the fuzz entry points
//! (`acc8r_proto::fuzz_uart`, `fuzz_can`, `fuzz_slcan`, `fuzz_candump`,
//! the same functions the cargo-fuzz targets in `fuzz/` call).
//!
//! cargo-fuzz needs a nightly toolchain; this runs in `cargo test` instead,
//! with a seeded generator rather than coverage guidance. Each entry point
//! gets the empty input, every single byte, the valid streams themselves, and
//! a few thousand inputs made from them: valid streams of the simulated board
//! ([`BoardWire`], with and without its faults) put through bit flips, byte
//! overwrites, truncations, cut-outs, insertions (random bytes, multi-byte
//! UTF-8 characters), duplications and splices of two streams, plus purely
//! random inputs. The entry points panic only
//! when a decoder breaks an invariant; a failure here prints the input (hex)
//! and the case number, and writes the input to
//! `$CARGO_TARGET_TMPDIR/fuzz-smoke-<target>-<case>.bin` so it can be replayed
//! with `cargo +nightly fuzz run <target> <that file>`.
//!
//! `RIG_FUZZ_SMOKE_CASES` (default 3000) sets the number of generated inputs
//! per target. With `RIG_FUZZ_SEEDS=DIR`, the test
//! `write_seed_corpus` writes the valid streams to `DIR/<target>/` as a seed
//! corpus for cargo-fuzz (e.g. `RIG_FUZZ_SEEDS=$PWD/fuzz/corpus`).

#![allow(clippy::unwrap_used)]

use std::panic::{self, AssertUnwindSafe};

use acc8r_proto::candump::{self, CandumpRecord, Direction};
use acc8r_proto::frame::{CanFrame, FrameKind};
use acc8r_proto::{fuzz_can, fuzz_candump, fuzz_slcan, fuzz_uart};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::wire::{BoardWire, Faults, Link};
use sim::{MockConfig, Scenario};

/// Bytes of one frame in `fuzz_can`'s input (`proto::frames_from_bytes`).
const CAN_FRAME_BYTES: usize = 14;
/// Longest generated input, bytes.
const MAX_INPUT: usize = 6000;

/// The faults the valid streams are made with: none, then some of each.
fn fault_sets() -> [Faults; 2] {
    [
        Faults::none(),
        Faults {
            corrupt_byte_prob: 1e-3,
            drop_frame_prob: 0.01,
            reorder_frames: true,
            truncate_prob: 0.01,
            garbage_prob: 0.02,
            disconnect_after_s: None,
        },
    ]
}

fn wire(link: Link, seed: u64, faults: Faults) -> BoardWire {
    let scenario = ["free-swing", "forced"][(seed % 2) as usize];
    let config = MockConfig {
        seed,
        ..MockConfig::new(Scenario::parse(scenario).unwrap())
    };
    let mut wire = BoardWire::new(&config, link, faults).unwrap();
    if link == Link::Slcan {
        // Open at 1 Mbit/s, with timestamps on the second seed.
        let cmd: &[u8] = [&b"O\r"[..], b"Z1\rO\r"][(seed % 2) as usize];
        wire.receive(cmd, &mut Vec::new());
    }
    wire
}

/// `proto::frames_from_bytes`'s layout of one frame.
fn frame_bytes(f: &CanFrame, out: &mut Vec<u8>) {
    out.extend_from_slice(&f.id.to_le_bytes());
    let kind = match f.kind {
        FrameKind::Data => 0,
        FrameKind::Remote => 1,
        FrameKind::Error => 2,
    };
    out.push(u8::from(f.extended) | kind << 1);
    out.push(f.len);
    out.extend_from_slice(&f.data);
}

/// The board's frames over `samples` samples (about 1.2 s at 500 Hz: two
/// heartbeats).
fn board_frames(seed: u64, faults: Faults, samples: usize) -> Vec<CanFrame> {
    let mut w = wire(Link::Can, seed, faults);
    let mut frames = Vec::new();
    for _ in 0..samples {
        w.next_frames(&mut frames);
    }
    frames
}

/// Valid streams for one target (the simulated board's, some with faults).
fn valid_streams(target: &str) -> Vec<Vec<u8>> {
    let mut streams = Vec::new();
    for (i, faults) in fault_sets().into_iter().enumerate() {
        for seed in [1, 2] {
            let samples = 600;
            let stream = match target {
                "uart" | "slcan" => {
                    let link = if target == "uart" {
                        Link::Uart
                    } else {
                        Link::Slcan
                    };
                    let mut w = wire(link, seed + 10 * i as u64, faults);
                    let mut bytes = Vec::new();
                    for _ in 0..samples {
                        w.next_sample(&mut bytes);
                    }
                    bytes
                }
                "can" => {
                    let mut bytes = Vec::new();
                    for f in board_frames(seed, faults, samples) {
                        frame_bytes(&f, &mut bytes);
                    }
                    bytes
                }
                "candump" => {
                    let mut text = String::new();
                    let direction = [None, Some(Direction::Received)][seed as usize % 2];
                    for (k, frame) in board_frames(seed, faults, samples).into_iter().enumerate() {
                        let record = CandumpRecord {
                            timestamp_ns: 1_700_000_000_000_000_000 + 666_667 * k as u64,
                            interface: if seed == 1 { "can0" } else { "vcan0" }.to_owned(),
                            frame,
                            direction,
                        };
                        candump::write_record(&record, &mut text);
                    }
                    text.into_bytes()
                }
                other => panic!("no target {other}"),
            };
            streams.push(stream);
        }
    }
    if target == "can" {
        // Remote and error frames, extended identifiers, bad lengths too.
        let mut bytes = Vec::new();
        for f in [
            CanFrame::new_remote(0x120, false, 8).unwrap(),
            CanFrame::new_error(0x40, &[0; 8]).unwrap(),
            CanFrame::new_extended(0x120, &[1; 8]).unwrap(),
            CanFrame {
                len: 12,
                ..CanFrame::new(0x121, &[2; 8]).unwrap()
            },
        ] {
            frame_bytes(&f, &mut bytes);
        }
        streams.push(bytes);
    }
    streams
}

/// A random window of a stream, at most [`MAX_INPUT`] bytes; frame-aligned
/// for `can` half of the time.
fn window(rng: &mut ChaCha8Rng, s: &[u8], align: usize) -> Vec<u8> {
    if s.is_empty() {
        return Vec::new();
    }
    let len = rng.random_range(1..=s.len().min(MAX_INPUT));
    let mut start = rng.random_range(0..=s.len() - len);
    if align > 1 && rng.random_bool(0.5) {
        start -= start % align;
    }
    s[start..start + len].to_vec()
}

/// One input made from the valid streams.
fn mutate(rng: &mut ChaCha8Rng, streams: &[Vec<u8>], align: usize) -> Vec<u8> {
    let pick = |rng: &mut ChaCha8Rng| &streams[rng.random_range(0..streams.len())];
    let first = pick(rng);
    let mut v = window(rng, first, align);
    let rounds = rng.random_range(1..=4);
    for _ in 0..rounds {
        if v.is_empty() {
            v.push(rng.random());
        }
        let n = v.len();
        match rng.random_range(0..9) {
            // Bit flips.
            0 => {
                for _ in 0..rng.random_range(1..=8) {
                    let i = rng.random_range(0..n);
                    v[i] ^= 1 << rng.random_range(0..8);
                }
            }
            // Byte overwrites, with interesting values half of the time.
            1 => {
                for _ in 0..rng.random_range(1..=4) {
                    let i = rng.random_range(0..n);
                    v[i] = if rng.random_bool(0.5) {
                        [0x00, 0xFF, b'\r', b'\n', b'#', b' ', b'(', b't', 0x7F, 0x80]
                            [rng.random_range(0..10)]
                    } else {
                        rng.random()
                    };
                }
            }
            // Truncation at either end.
            2 => {
                let k = rng.random_range(0..n);
                if rng.random_bool(0.5) {
                    v.truncate(k);
                } else {
                    v.drain(..k);
                }
            }
            // A cut-out in the middle.
            3 => {
                let a = rng.random_range(0..n);
                let b = rng.random_range(a..=n.min(a + 64));
                v.drain(a..b);
            }
            // Random bytes inserted.
            4 => {
                let at = rng.random_range(0..=n);
                let junk: Vec<u8> = (0..rng.random_range(1..=32))
                    .map(|_| rng.random())
                    .collect();
                v.splice(at..at, junk);
            }
            // A chunk duplicated (repeated packets, frames, lines).
            5 => {
                let a = rng.random_range(0..n);
                let b = rng.random_range(a..=n.min(a + 128));
                let chunk = v[a..b].to_vec();
                v.splice(b..b, chunk);
            }
            // A splice: this input's head, another stream's tail.
            6 => {
                let second = pick(rng);
                let other = window(rng, second, align);
                let k = rng.random_range(0..=n);
                v.truncate(k);
                v.extend_from_slice(&other[..other.len().min(MAX_INPUT / 2)]);
            }
            // A multi-byte UTF-8 character (text decoders slicing by bytes),
            // inserted or over as many bytes.
            7 => {
                let c = ["й", "€", "😀", "\u{a0}", "\u{2028}", "é"][rng.random_range(0..6)];
                let at = rng.random_range(0..=n);
                let end = if rng.random_bool(0.5) {
                    (at + c.len()).min(n)
                } else {
                    at
                };
                v.splice(at..end, c.bytes());
            }
            // Shift by a byte or so (misaligned CAN frames, split lines).
            _ => {
                let k = rng.random_range(1..=3).min(n);
                v.drain(..k);
            }
        }
    }
    v.truncate(MAX_INPUT);
    v
}

fn random_input(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let n = rng.random_range(0..=512);
    (0..n).map(|_| rng.random()).collect()
}

fn cases() -> usize {
    std::env::var("RIG_FUZZ_SMOKE_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000)
}

/// Feeds `f` every input; on a panic, reports the input and fails.
fn smoke(target: &str, f: fn(&[u8]), seed: u64) {
    let streams = valid_streams(target);
    let align = if target == "can" { CAN_FRAME_BYTES } else { 1 };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut inputs: Vec<Vec<u8>> = vec![Vec::new()];
    inputs.extend((0..=255u8).map(|b| vec![b]));
    inputs.extend(streams.iter().cloned());
    let n = cases();
    let mut bytes = 0usize;
    let fixed = inputs.len();
    let mut run_one = |case: usize, input: &[u8]| {
        bytes += input.len();
        // The default hook prints the panic itself; this adds the input.
        if let Err(e) = panic::catch_unwind(AssertUnwindSafe(|| f(input))) {
            let msg = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_default();
            let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
                .join(format!("fuzz-smoke-{target}-{case}.bin"));
            let saved = std::fs::write(&path, input).is_ok();
            let hex: String = input
                .iter()
                .take(2048)
                .map(|b| format!("{b:02x}"))
                .collect();
            panic!(
                "fuzz_{target} broke an invariant on case {case} (seed {seed}, {} bytes{}): {msg}\ninput (hex, first 2048 bytes): {hex}",
                input.len(),
                if saved {
                    format!(", saved to {}", path.display())
                } else {
                    String::new()
                }
            );
        }
    };
    for (case, input) in inputs.iter().enumerate() {
        run_one(case, input);
    }
    for case in 0..n {
        let input = if case % 4 == 3 {
            random_input(&mut rng)
        } else {
            mutate(&mut rng, &streams, align)
        };
        run_one(fixed + case, &input);
    }
    eprintln!(
        "fuzz_{target}: {} inputs ({fixed} fixed, {n} generated), {bytes} bytes, no invariant broken",
        fixed + n
    );
}

#[test]
fn fuzz_uart_smoke() {
    smoke("uart", fuzz_uart, 1);
}

#[test]
fn fuzz_can_smoke() {
    smoke("can", fuzz_can, 2);
}

#[test]
fn fuzz_slcan_smoke() {
    smoke("slcan", fuzz_slcan, 3);
}

#[test]
fn fuzz_candump_smoke() {
    smoke("candump", fuzz_candump, 4);
}

/// The mutator itself does what it says: inputs differ from the streams,
/// stay bounded, and the valid streams decode (so the mutations start from
/// real data).
#[test]
fn the_generator_starts_from_real_streams() {
    for target in ["uart", "can", "slcan", "candump"] {
        let streams = valid_streams(target);
        let long = streams.iter().filter(|s| s.len() > 10_000).count();
        assert_eq!(long, 4, "{target}");
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let align = if target == "can" { CAN_FRAME_BYTES } else { 1 };
        let inputs: Vec<Vec<u8>> = (0..200)
            .map(|_| mutate(&mut rng, &streams, align))
            .collect();
        assert!(inputs.iter().all(|i| i.len() <= MAX_INPUT));
        let distinct: std::collections::HashSet<&Vec<u8>> = inputs.iter().collect();
        assert!(distinct.len() > 190, "{target}: {}", distinct.len());
    }
    // Mutated UART streams still carry samples, and problems.
    let streams = valid_streams("uart");
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let (mut samples, mut problems) = (0, 0);
    for _ in 0..200 {
        let (_, stats) = acc8r_proto::uart::decode_all(&mutate(&mut rng, &streams, 1));
        samples += stats.samples;
        problems += stats.total_events();
    }
    assert!(samples > 10_000 && problems > 200, "{samples} {problems}");
    let (events, stats) = acc8r_proto::uart::decode_all(&streams[0]);
    assert!(stats.is_clean(), "{stats}");
    assert!(events.len() > 600);
    let (_, stats) = candump::read_all(&valid_streams("candump")[0]);
    assert!(stats.is_clean(), "{stats}");
    assert_eq!(stats.frames, 3 * 600 + 4);
}

/// With `RIG_FUZZ_SEEDS=DIR`: writes the valid streams (cut to at most 4 KiB,
/// libFuzzer's default `-max_len`) to `DIR/<target>/seed-N` for cargo-fuzz.
#[test]
fn write_seed_corpus() {
    let Ok(dir) = std::env::var("RIG_FUZZ_SEEDS") else {
        eprintln!("RIG_FUZZ_SEEDS not set: no seed corpus written");
        return;
    };
    for target in ["uart", "can", "slcan", "candump"] {
        let d = std::path::Path::new(&dir).join(target);
        std::fs::create_dir_all(&d).unwrap();
        for (i, s) in valid_streams(target).iter().enumerate() {
            let mut n = s.len().min(4096);
            if target == "can" {
                n -= n % CAN_FRAME_BYTES;
            }
            std::fs::write(d.join(format!("seed-{i}")), &s[..n]).unwrap();
        }
        eprintln!("wrote the {target} seeds to {}", d.display());
    }
}
