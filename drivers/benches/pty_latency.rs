//! End-to-end latency over a pseudo-terminal at 2 kHz: from the moment the
//! last byte of a UART SAMPLE packet has been written (`write_all` + `flush`
//! on the pty master) to the moment the sample comes out of
//! [`SerialSource::next_event`], i.e. is available to the estimator.
//!
//! `cargo bench -p rig-drivers --bench pty_latency` (plain `main`, not
//! criterion: criterion reports means of batched iterations, and the figure
//! wanted here is the tail of a per-sample latency distribution).
//!
//! How it measures:
//!
//! * `serialport::TTYPort::pair()` opens a pty pair; both ends stay open the
//!   whole run (closing either one hangs up the other).
//! * A writer thread encodes SAMPLE packets with [`uart::encode_sample`]
//!   (board time advancing 500 µs a sample) and writes one every 500 µs of
//!   the monotonic clock (absolute deadlines `t0 + k·500 µs`, `thread::sleep`
//!   up to each), recording `Instant::now()` right after `write_all` +
//!   `flush` of each packet returned.
//! * The reader opens a [`SerialSource`] on the slave's path (the real
//!   `serial:PATH` code: exclusive open, 8N1 at 921600 baud, input flushed,
//!   START sent) and records `Instant::now()` as each sample is returned by
//!   `next_event` (with a 500 ms timeout, as `rig record` uses).
//! * latency(seq) = out(seq) − written(seq); both stamps are on the same
//!   monotonic clock. The first `--warmup` samples are dropped. A second
//!   figure, out − (Instant before the `write_all`), bounds the latency from
//!   above when the writer thread is preempted between its write and its
//!   timestamp (then "out" can even come before "written": counted).
//!
//! A second pass (`raw`) reads the slave `TTYPort` from `pair()` directly
//! (blocking `read` of up to 4 KiB, the same [`UartDecoder`]) as a baseline:
//! the difference between the two passes is what `SerialSource`'s read loop
//! itself adds.
//!
//! Arguments (after `--`): `--samples N` (default 20 000 measured samples,
//! 10 s), `--warmup N` (default 1000), `--rate HZ` (default 2000),
//! `--mode source|raw|both` (default both), `--passes N` (default 1: the
//! passes alternate source and raw, so both see the same machine load).
//! Unknown arguments (cargo's `--bench`) are ignored.
//!
//! Pseudo-terminal only: a real UART adds the line time (31 bytes at
//! 921600 baud = 336 µs) and the USB adapter's latency timer.

use std::io::{Read, Write};
use std::sync::{Arc, Barrier};
use std::thread;
use std::time::{Duration, Instant};

use acc8r_proto::uart::{self, UartDecoder, UartEvent};
use acc8r_proto::RawSample;
use drivers::link::SerialPortConfig;
use drivers::transport::{SerialConfig, SerialSource};
use drivers::{Source, SourceEvent};
use serialport::{SerialPort, TTYPort};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Source,
    Raw,
}

#[derive(Debug, Clone, Copy)]
struct Options {
    samples: usize,
    warmup: usize,
    rate_hz: u32,
    source: bool,
    raw: bool,
    passes: usize,
}

fn parse_args() -> Options {
    let mut o = Options {
        samples: 20_000,
        warmup: 1_000,
        rate_hz: 2_000,
        source: true,
        raw: true,
        passes: 1,
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let value = args.get(i + 1).cloned().unwrap_or_default();
        match args[i].as_str() {
            "--samples" => {
                o.samples = value.parse().expect("--samples N");
                i += 1;
            }
            "--warmup" => {
                o.warmup = value.parse().expect("--warmup N");
                i += 1;
            }
            "--passes" => {
                o.passes = value.parse().expect("--passes N");
                i += 1;
            }
            "--rate" => {
                o.rate_hz = value.parse().expect("--rate HZ");
                i += 1;
            }
            "--mode" => {
                (o.source, o.raw) = match value.as_str() {
                    "source" => (true, false),
                    "raw" => (false, true),
                    "both" => (true, true),
                    other => panic!("--mode {other}: source, raw or both"),
                };
                i += 1;
            }
            _ => {} // `--bench` and anything else cargo passes
        }
        i += 1;
    }
    o
}

fn sample(k: u64, period_us: u64) -> RawSample {
    let c = (k % 4096) as i16;
    RawSample {
        seq: k,
        board_time_us: period_us * k,
        counts: [c, -c, c / 2, -c / 2, 4096, -4096, c ^ 0x55, 7],
        resolver: (k * 37) as u16,
        flags: 0,
    }
}

/// Writes `total` samples, paced; returns, for each, the Instant before its
/// `write_all` and the one after its `flush` returned.
fn writer(
    mut master: TTYPort,
    total: usize,
    rate_hz: u32,
    ready: Arc<Barrier>,
) -> (TTYPort, Vec<(Instant, Instant)>) {
    let period = Duration::from_secs_f64(1.0 / f64::from(rate_hz));
    let period_us = 1_000_000 / u64::from(rate_hz);
    master
        .set_timeout(Duration::from_secs(1))
        .expect("master timeout");
    let mut written = Vec::with_capacity(total);
    let mut buf = Vec::with_capacity(64);
    ready.wait();
    // One idle delimiter first (after the reader has opened and flushed its
    // input), so the reader's decoder syncs on packet 0.
    master.write_all(&[0]).expect("write delimiter");
    master.flush().expect("flush");
    let t0 = Instant::now() + Duration::from_millis(20);
    for k in 0..total {
        let due = t0 + period * k as u32;
        let now = Instant::now();
        if due > now {
            thread::sleep(due - now);
        }
        buf.clear();
        uart::encode_sample(&sample(k as u64, period_us), &mut buf);
        let before = Instant::now();
        master.write_all(&buf).expect("write sample");
        master.flush().expect("flush sample");
        written.push((before, Instant::now()));
    }
    (master, written)
}

/// Collects `Instant`s of samples `0..total` as they come out; `None` = never seen.
fn read_source(path: &str, total: usize, ready: Arc<Barrier>) -> (Vec<Option<Instant>>, String) {
    let mut source = SerialSource::new(SerialPortConfig::new(path), SerialConfig::default());
    source
        .start()
        .expect("open the pty slave with SerialSource");
    ready.wait();
    let mut out = vec![None; total];
    let mut seen = 0usize;
    let deadline = Instant::now() + Duration::from_secs_f64(total as f64 / 100.0 + 10.0);
    while seen < total && Instant::now() < deadline {
        match source.next_event(Duration::from_millis(500)) {
            Ok(Some(SourceEvent::Sample(s))) => {
                let t = Instant::now();
                if let Some(slot) = out.get_mut(s.raw.seq as usize) {
                    if slot.is_none() {
                        *slot = Some(t);
                        seen += 1;
                    }
                }
            }
            Ok(_) => {}
            Err(e) => panic!("source failed: {e}"),
        }
    }
    let stats = source.stats().to_string();
    let _ = source.stop();
    (out, stats)
}

fn read_raw(
    mut slave: TTYPort,
    total: usize,
    ready: Arc<Barrier>,
) -> (TTYPort, Vec<Option<Instant>>, String) {
    slave
        .set_timeout(Duration::from_millis(500))
        .expect("slave timeout");
    slave
        .clear(serialport::ClearBuffer::Input)
        .expect("clear input");
    ready.wait();
    let mut decoder = UartDecoder::new();
    let mut buf = vec![0u8; 4096];
    let mut out = vec![None; total];
    let mut seen = 0usize;
    let deadline = Instant::now() + Duration::from_secs_f64(total as f64 / 100.0 + 10.0);
    while seen < total && Instant::now() < deadline {
        let n = match slave.read(&mut buf) {
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
                ) =>
            {
                continue
            }
            Err(e) => panic!("raw read failed: {e}"),
        };
        let t = Instant::now();
        decoder.push_with(&buf[..n], &mut |e| {
            if let UartEvent::Sample(s) = e {
                if let Some(slot) = out.get_mut(s.seq as usize) {
                    if slot.is_none() {
                        *slot = Some(t);
                        seen += 1;
                    }
                }
            }
        });
    }
    let stats = decoder.stats().to_string();
    (slave, out, stats)
}

struct Report {
    n: usize,
    missing: usize,
    negative: usize,
    /// out − (after flush), µs, sorted.
    sorted_us: Vec<f64>,
    /// out − (before write), µs, sorted: an upper bound when the writer
    /// thread was preempted between its write and its timestamp.
    sorted_from_write_us: Vec<f64>,
    /// write_all + flush durations, µs, sorted.
    sorted_write_us: Vec<f64>,
    late_writes: usize,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (p / 100.0 * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

fn run(mode: Mode, o: &Options) -> Report {
    let total = o.warmup + o.samples;
    let (master, slave) = TTYPort::pair().expect("open a pseudo-terminal pair");
    let path = slave.name().expect("the slave's path");
    let ready = Arc::new(Barrier::new(2));
    let (w_ready, rate) = (ready.clone(), o.rate_hz);
    let writer = thread::Builder::new()
        .name("pty-writer".into())
        .spawn(move || writer(master, total, rate, w_ready))
        .expect("spawn the writer");
    let (out, stats, _slave) = match mode {
        Mode::Source => {
            let (out, stats) = read_source(&path, total, ready);
            (out, stats, Some(slave))
        }
        Mode::Raw => {
            let (slave, out, stats) = read_raw(slave, total, ready);
            (out, stats, Some(slave))
        }
    };
    let (_master, written) = writer.join().expect("the writer thread");
    let period = Duration::from_secs_f64(1.0 / f64::from(o.rate_hz));
    let late_writes = written
        .windows(2)
        .skip(o.warmup)
        .filter(|w| w[1].0.duration_since(w[0].0) > period * 2)
        .count();
    let signed_us = |from: Instant, to: Instant| {
        if to >= from {
            to.duration_since(from).as_secs_f64() * 1e6
        } else {
            -(from.duration_since(to).as_secs_f64() * 1e6)
        }
    };
    let mut lat = Vec::with_capacity(o.samples);
    let mut lat_w = Vec::with_capacity(o.samples);
    let mut missing = 0;
    let mut negative = 0;
    let mut wr = Vec::with_capacity(o.samples);
    for (k, seen) in out.iter().enumerate().skip(o.warmup) {
        match (written.get(k), *seen) {
            (Some(&(before, after)), Some(r)) => {
                let us = signed_us(after, r);
                negative += usize::from(us < 0.0);
                lat.push(us);
                lat_w.push(signed_us(before, r));
                wr.push(signed_us(before, after));
            }
            _ => missing += 1,
        }
    }
    lat.sort_by(f64::total_cmp);
    lat_w.sort_by(f64::total_cmp);
    wr.sort_by(f64::total_cmp);
    eprintln!("  [{mode:?}] decoder: {stats}");
    Report {
        n: lat.len(),
        missing,
        negative,
        sorted_us: lat,
        sorted_from_write_us: lat_w,
        sorted_write_us: wr,
        late_writes,
    }
}

fn line(s: &[f64]) -> String {
    format!(
        "p50 {:>7.1}  p90 {:>7.1}  p99 {:>7.1}  p99.9 {:>7.1}  max {:>8.1}  min {:>7.1} µs",
        percentile(s, 50.0),
        percentile(s, 90.0),
        percentile(s, 99.0),
        percentile(s, 99.9),
        s.last().copied().unwrap_or(f64::NAN),
        s.first().copied().unwrap_or(f64::NAN),
    )
}

fn print(label: &str, r: &Report) {
    let p99 = percentile(&r.sorted_us, 99.0);
    println!(
        "{label}: {} samples, {} missing (load average after: {}); p99 {}",
        r.n,
        r.missing,
        load_average(),
        if p99 <= 1000.0 {
            "≤ 1 ms: OK"
        } else {
            "> 1 ms: TARGET MISSED"
        }
    );
    println!("  after flush → out:  {}", line(&r.sorted_us));
    println!("  before write → out: {}", line(&r.sorted_from_write_us));
    println!("  write_all + flush:  {}", line(&r.sorted_write_us));
    println!(
        "  out before the writer's flush returned: {}; writer > 2 periods late: {}",
        r.negative, r.late_writes
    );
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn main() {
    let o = parse_args();
    println!(
        "pty_latency: {} samples at {} Hz after {} warm-up (last byte written + flushed → sample out of next_event); load average {}",
        o.samples, o.rate_hz, o.warmup, load_average()
    );
    for pass in 1..=o.passes.max(1) {
        let tag = if o.passes > 1 {
            format!(" (pass {pass})")
        } else {
            String::new()
        };
        if o.source {
            let r = run(Mode::Source, &o);
            print(&format!("SerialSource::next_event{tag}"), &r);
        }
        if o.raw {
            let r = run(Mode::Raw, &o);
            print(&format!("raw TTYPort read+decode{tag}"), &r);
        }
    }
}
