//! Decoder throughput, in samples per second (criterion's elements/s):
//!
//! * `uart/decode`: a stream of SAMPLE packets (31 bytes each) pushed in
//!   4 KiB chunks, as a serial read loop would;
//! * `can/assemble`: ACC_A/B/C frames (three per sample, in a rotating order)
//!   with a TIME frame once every 500 samples, through the sample assembler;
//! * `slcan+can`: the same frames as SLCAN text, through the line decoder and
//!   the assembler;
//! * `candump`: the same frames as a `candump -L` log (64 KiB chunks, as the
//!   replay reads the file), lines only (`lines_borrowed`: the replay's
//!   allocation-free `push_lines_with`; `lines_owned`: `push_with`, one
//!   `String` per record) and through the assembler (`+can`).
//!
//! The target is at least 5 million samples/s for the UART and CAN paths in a
//! release build (`cargo bench -p acc8r-proto --bench decode`). The benches use the
//! hot-path callback form (`push_with`).

use std::hint::black_box;

use acc8r_proto::can::{CanDecoder, CanEncoder, CanEvent, CanLayout};
use acc8r_proto::candump::{self, CandumpEvent, CandumpItem, CandumpReader, CandumpRecord};
use acc8r_proto::frame::CanFrame;
use acc8r_proto::slcan::{self, SlcanDecoder, SlcanEvent};
use acc8r_proto::uart::{self, UartDecoder, UartEvent};
use acc8r_proto::RawSample;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const N: u64 = 20_000;

fn sample(k: u64) -> RawSample {
    let c = (k % 4096) as i16;
    RawSample {
        seq: k,
        board_time_us: 2000 * k,
        counts: [c, -c, c / 2, -c / 2, 4096, -4096, c ^ 0x55, 7],
        resolver: (k * 37) as u16,
        flags: 0,
    }
}

fn uart_bytes() -> Vec<u8> {
    let mut wire = vec![0];
    for k in 0..N {
        uart::encode_sample(&sample(k), &mut wire);
    }
    wire
}

fn can_frames(layout: &CanLayout) -> Vec<CanFrame> {
    let enc = CanEncoder::new(layout.clone());
    let mut frames = Vec::with_capacity(3 * N as usize + 64);
    for k in 0..N {
        if k % 500 == 0 {
            frames.push(enc.encode_time(k, 2000 * k));
        }
        let [a, b, c] = enc
            .encode_sample(&sample(k))
            .expect("the ICD layout holds every sample");
        match k % 3 {
            0 => frames.extend([a, b, c]),
            1 => frames.extend([c, a, b]),
            _ => frames.extend([b, c, a]),
        }
    }
    frames
}

fn bench(c: &mut Criterion) {
    let layout = CanLayout::acc8r().expect("the built-in DBC compiles");

    let wire = uart_bytes();
    let mut group = c.benchmark_group("uart");
    group.throughput(Throughput::Elements(N));
    group.bench_function("decode", |b| {
        b.iter(|| {
            let mut d = UartDecoder::new();
            let mut acc = 0i64;
            for chunk in wire.chunks(4096) {
                d.push_with(black_box(chunk), &mut |e| {
                    if let UartEvent::Sample(s) = e {
                        acc += i64::from(s.counts[0]);
                    }
                });
            }
            assert_eq!(d.stats().samples, N);
            acc
        })
    });
    group.finish();

    let frames = can_frames(&layout);
    let mut group = c.benchmark_group("can");
    group.throughput(Throughput::Elements(N));
    group.bench_function("assemble", |b| {
        b.iter(|| {
            let mut d = CanDecoder::with_defaults(layout.clone());
            let mut acc = 0i64;
            for f in &frames {
                d.push_with(black_box(f), None, &mut |e| {
                    if let CanEvent::Sample(s) = e {
                        acc += i64::from(s.raw.counts[0]);
                    }
                });
            }
            assert_eq!(d.stats().samples, N);
            acc
        })
    });
    group.finish();

    let mut text = b"\r".to_vec();
    for f in &frames {
        slcan::encode_frame(f, None, &mut text).expect("valid frames");
    }
    let mut group = c.benchmark_group("slcan+can");
    group.throughput(Throughput::Elements(N));
    group.bench_function("decode", |b| {
        b.iter(|| {
            let mut s = SlcanDecoder::new();
            let mut d = CanDecoder::with_defaults(layout.clone());
            let mut acc = 0i64;
            for chunk in text.chunks(4096) {
                s.push_with(black_box(chunk), &mut |e| {
                    if let SlcanEvent::Frame { frame, .. } = e {
                        d.push_with(&frame, None, &mut |e| {
                            if let CanEvent::Sample(s) = e {
                                acc += i64::from(s.raw.counts[0]);
                            }
                        });
                    }
                });
            }
            assert_eq!(d.stats().samples, N);
            acc
        })
    });
    group.finish();
}

fn bench_candump(c: &mut Criterion) {
    let layout = CanLayout::acc8r().expect("the ICD layout");
    let frames = can_frames(&layout);
    let mut log = String::new();
    for (i, f) in frames.iter().enumerate() {
        let rec = CandumpRecord {
            timestamp_ns: 1_700_000_000_000_000_000 + 120_000 * i as u64,
            interface: "can0".to_string(),
            frame: *f,
            direction: None,
        };
        candump::write_record(&rec, &mut log);
    }
    let log = log.into_bytes();
    let n_frames = frames.len();
    let mut group = c.benchmark_group("candump");
    group.throughput(Throughput::Elements(N));
    group.bench_function("lines_borrowed", |b| {
        b.iter(|| {
            let mut r = CandumpReader::new();
            let mut n = 0usize;
            for chunk in log.chunks(64 * 1024) {
                r.push_lines_with(black_box(chunk), &mut |e| {
                    if let CandumpItem::Record(rec) = e {
                        n += usize::from(rec.frame.len);
                    }
                });
            }
            n
        })
    });
    group.bench_function("lines_owned", |b| {
        b.iter(|| {
            let mut r = CandumpReader::new();
            let mut n = 0usize;
            for chunk in log.chunks(64 * 1024) {
                r.push_with(black_box(chunk), &mut |e| {
                    if let CandumpEvent::Record(rec) = e {
                        n += usize::from(rec.frame.len);
                    }
                });
            }
            n
        })
    });
    group.bench_function("lines_borrowed+can", |b| {
        b.iter(|| {
            let mut r = CandumpReader::new();
            let mut d = CanDecoder::with_defaults(layout.clone());
            let mut acc = 0i64;
            let mut lines = 0usize;
            for chunk in log.chunks(64 * 1024) {
                r.push_lines_with(black_box(chunk), &mut |e| {
                    if let CandumpItem::Record(rec) = e {
                        lines += 1;
                        d.push_with(&rec.frame, Some(rec.timestamp_ns), &mut |e| {
                            if let CanEvent::Sample(s) = e {
                                acc += i64::from(s.raw.counts[0]);
                            }
                        });
                    }
                });
            }
            assert_eq!((lines, d.stats().samples), (n_frames, N));
            acc
        })
    });
    group.finish();
}

criterion_group!(benches, bench, bench_candump);
criterion_main!(benches);
