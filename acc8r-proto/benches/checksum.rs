//! CRC-16/CCITT-FALSE and COBS: this crate's own implementations against the
//! maintained crates (`crc` 3, `cobs` 0.5), in bytes per second, on the
//! sizes the UART sees (a SAMPLE packet: 27 bytes under the CRC, 29 under
//! COBS) and on 4 KiB. `cargo bench -p acc8r-proto --bench checksum`; the
//! figures and the choice they led to are in `docs/benchmarks.md`.
//!
//! The crate keeps its own CRC (slice-by-4: faster than the crate's when each
//! CRC is awaited before the next packet, as in the UART decoder; see
//! `crc16_dependent`) and its own COBS decoder, and uses the `cobs` crate for
//! encoding. The encoder it replaced is kept below, in [`before`], so the
//! comparison can be run again.

use std::hint::black_box;

use acc8r_proto::cobs as ours_cobs;
use acc8r_proto::crc::crc16_ccitt_false;
use acc8r_proto::uart;
use acc8r_proto::RawSample;
use crc::{Crc, NoTable, Table, CRC_16_IBM_3740};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

/// CRC-16/CCITT-FALSE is the catalogue's CRC-16/IBM-3740.
static CRATE_BYTEWISE: Crc<u16, Table<1>> = Crc::<u16, Table<1>>::new(&CRC_16_IBM_3740);
static CRATE_SLICE16: Crc<u16, Table<16>> = Crc::<u16, Table<16>>::new(&CRC_16_IBM_3740);
static CRATE_NO_TABLE: Crc<u16, NoTable> = Crc::<u16, NoTable>::new(&CRC_16_IBM_3740);

/// This crate's COBS encoder before it gave way to the crate's.
mod before {
    /// COBS, appended to `out`.
    pub fn cobs_encode(input: &[u8], out: &mut Vec<u8>) {
        let mut code_at = out.len();
        out.push(0);
        let mut code: u8 = 1;
        for (i, &b) in input.iter().enumerate() {
            if b == 0 {
                out[code_at] = code;
                code_at = out.len();
                out.push(0);
                code = 1;
            } else {
                out.push(b);
                code += 1;
                if code == 0xFF && i + 1 < input.len() {
                    out[code_at] = code;
                    code_at = out.len();
                    out.push(0);
                    code = 1;
                }
            }
        }
        out[code_at] = code;
    }
}

/// A decoded SAMPLE packet (type, body, CRC: 29 bytes) of the kind the board sends.
fn sample_packet() -> Vec<u8> {
    let s = RawSample {
        seq: 1234,
        board_time_us: 2_468_000,
        counts: [812, -4096, 17, 0, 4096, -3, 255, 1],
        resolver: 0x4000,
        flags: 0,
    };
    let mut wire = Vec::new();
    uart::encode_sample(&s, &mut wire);
    let mut packet = [0u8; 64];
    let n = ours_cobs::decode(&wire[..wire.len() - 1], &mut packet).expect("valid COBS");
    packet[..n].to_vec()
}

/// 4 KiB of mixed data, about one byte in 16 a zero.
fn long_data() -> Vec<u8> {
    let mut x = 0x1234_5678u32;
    (0..4096)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            if x.is_multiple_of(16) {
                0
            } else {
                (x >> 8) as u8
            }
        })
        .collect()
}

fn bench_crc(c: &mut Criterion) {
    let packet = sample_packet();
    let inputs = [
        ("27B", packet[..packet.len() - 2].to_vec()),
        ("4KiB", long_data()),
    ];
    for (_, data) in &inputs {
        let want = crc16_ccitt_false(data);
        assert_eq!(CRATE_BYTEWISE.checksum(data), want);
        assert_eq!(CRATE_SLICE16.checksum(data), want);
        assert_eq!(CRATE_NO_TABLE.checksum(data), want);
    }
    assert_eq!(CRATE_SLICE16.checksum(b"123456789"), 0x29B1);
    let mut group = c.benchmark_group("crc16");
    for (name, data) in &inputs {
        group.throughput(Throughput::Bytes(data.len() as u64));
        group.bench_with_input(BenchmarkId::new("ours_slice4", name), data, |b, d| {
            b.iter(|| crc16_ccitt_false(black_box(d)))
        });
        group.bench_with_input(BenchmarkId::new("crate_table1", name), data, |b, d| {
            b.iter(|| CRATE_BYTEWISE.checksum(black_box(d)))
        });
        group.bench_with_input(BenchmarkId::new("crate_slice16", name), data, |b, d| {
            b.iter(|| CRATE_SLICE16.checksum(black_box(d)))
        });
        group.bench_with_input(BenchmarkId::new("crate_notable", name), data, |b, d| {
            b.iter(|| CRATE_NO_TABLE.checksum(black_box(d)))
        });
    }
    group.finish();

    // As the UART decoder uses it: each packet's CRC is needed before the
    // next packet is looked at (the decoder branches on the match), so the
    // calls do not overlap. 64 packets per iteration, each depending on the
    // previous CRC.
    let packet = inputs[0].1.clone();
    let mut group = c.benchmark_group("crc16_dependent");
    group.throughput(Throughput::Bytes(64 * packet.len() as u64));
    let chained = |crc: &dyn Fn(&[u8]) -> u16, data: &mut [u8]| {
        let mut x = 0u16;
        for _ in 0..64 {
            data[0] ^= x as u8;
            x = crc(data);
        }
        x
    };
    group.bench_function("ours_slice4/27B", |b| {
        let mut d = packet.clone();
        b.iter(|| chained(&crc16_ccitt_false, black_box(&mut d)))
    });
    group.bench_function("crate_slice16/27B", |b| {
        let mut d = packet.clone();
        b.iter(|| chained(&|d| CRATE_SLICE16.checksum(d), black_box(&mut d)))
    });
    group.bench_function("crate_table1/27B", |b| {
        let mut d = packet.clone();
        b.iter(|| chained(&|d| CRATE_BYTEWISE.checksum(d), black_box(&mut d)))
    });
    group.finish();
}

fn bench_cobs(c: &mut Criterion) {
    let inputs = [("29B", sample_packet()), ("4KiB", long_data())];
    let mut enc = c.benchmark_group("cobs_encode");
    for (name, data) in &inputs {
        let mut ours = Vec::new();
        before::cobs_encode(data, &mut ours);
        let mut theirs = vec![0u8; ::cobs::max_encoding_length(data.len())];
        let n = ::cobs::encode(data, &mut theirs);
        assert_eq!(ours, theirs[..n], "both encode {name} alike");
        enc.throughput(Throughput::Bytes(data.len() as u64));
        enc.bench_with_input(BenchmarkId::new("ours", name), data, |b, d| {
            let mut out = Vec::with_capacity(ours_cobs::max_encoded_len(d.len()));
            b.iter(|| {
                out.clear();
                before::cobs_encode(black_box(d), &mut out);
                out.len()
            })
        });
        enc.bench_with_input(BenchmarkId::new("crate", name), data, |b, d| {
            let mut out = vec![0u8; ::cobs::max_encoding_length(d.len())];
            b.iter(|| ::cobs::encode(black_box(d), &mut out))
        });
        // What `uart::encode_*` run: the crate behind this crate's `Vec` API.
        enc.bench_with_input(BenchmarkId::new("acc8r_proto", name), data, |b, d| {
            let mut out = Vec::with_capacity(ours_cobs::max_encoded_len(d.len()));
            b.iter(|| {
                out.clear();
                ours_cobs::encode(black_box(d), &mut out);
                out.len()
            })
        });
    }
    enc.finish();
    let mut dec = c.benchmark_group("cobs_decode");
    for (name, data) in &inputs {
        let mut wire = Vec::new();
        ours_cobs::encode(data, &mut wire);
        let mut back = vec![0u8; data.len()];
        let n = ::cobs::decode(&wire, &mut back).map(|r| r.frame_size());
        assert_eq!(n, Ok(data.len()));
        assert_eq!(&back, data);
        dec.throughput(Throughput::Bytes(data.len() as u64));
        dec.bench_with_input(BenchmarkId::new("ours", name), &wire, |b, w| {
            let mut out = vec![0u8; data.len()];
            b.iter(|| ours_cobs::decode(black_box(w), &mut out))
        });
        dec.bench_with_input(BenchmarkId::new("crate", name), &wire, |b, w| {
            let mut out = vec![0u8; data.len()];
            b.iter(|| ::cobs::decode(black_box(w), &mut out).map(|r| r.frame_size()))
        });
    }
    dec.finish();
}

criterion_group!(benches, bench_crc, bench_cobs);
criterion_main!(benches);
