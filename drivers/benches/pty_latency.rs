//! End-to-end latency over a pseudo-terminal at 2 kHz (issue 14, item 5):
//! from the moment the last byte of a UART SAMPLE packet has been written to
//! the pty master to the moment the knee estimate of that sample is out,
//! i.e. [`SerialSource::next_event`] returned it and the
//! [`StreamingEstimator`] has computed ψ from it.
//!
//! `cargo bench -p rig-drivers --bench pty_latency` (plain `main`, not
//! criterion: criterion reports means of batched iterations, and the figure
//! wanted here is the tail of a per-sample latency distribution).
//!
//! How it measures:
//!
//! * The writer is **independent of rig**: by default `pty_writer.py` beside
//!   this file, a Python process that opens the pty pair itself
//!   (`os.openpty`), encodes the ICD SAMPLE packets itself (its own COBS and
//!   CRC) and writes one packet with one `os.write` every 500 µs of the
//!   monotonic clock, stamping `time.time_ns()` just before and just after
//!   each write. `--writer thread` uses an in-process thread instead
//!   (`serialport::TTYPort::pair()`, `uart::encode_sample`, `write_all` +
//!   `flush`) for comparison.
//! * The reader opens a [`SerialSource`] on the slave's path (the real
//!   `serial:PATH` code: exclusive open, 8N1 at 921600 baud, input flushed,
//!   START sent), converts each sample with the nominal scale
//!   (`RawSample::to_accel_nominal`) and runs it through
//!   `StreamingEstimator::update`, then stamps `SystemTime::now()`. Both
//!   processes stamp CLOCK_REALTIME (the same kernel clock; the run checks
//!   that it moved with the monotonic one, i.e. was not stepped).
//!   `--reader raw` reads the slave `TTYPort` directly (its own `ppoll` +
//!   `read` of up to 4 KiB, the same [`UartDecoder`] and estimator) as a
//!   baseline for what `SerialSource` adds.
//! * latency(seq) = estimate out − write returned, per `seq`; the first
//!   `--warmup` samples are dropped. The split: write returned → the
//!   source's read returned (the sample's `host_time_ns`: kernel, pty
//!   worker and the reader's wake-up) and read returned → estimate out
//!   (rig's decode and estimate). An upper bound from *before* the write is
//!   printed too (the writer may be preempted between its write and its
//!   stamp).
//!
//! Arguments (after `--`): `--samples N` (default 20 000 measured samples,
//! 10 s), `--warmup N` (default 1000), `--rate HZ` (default 2000),
//! `--writer python|thread` (default python), `--reader source|raw|both`
//! (default source), `--passes N` (default 1; the readers alternate within a
//! pass), `--python PATH` (default `python3`). Unknown arguments (cargo's
//! `--bench`) are ignored.
//!
//! Pseudo-terminal only: a real UART adds the line time (31 bytes at
//! 921600 baud = 336 µs) and the USB adapter's latency timer.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Barrier};
use std::thread;
use std::time::{Duration, Instant, SystemTime};

use acc8r_proto::uart::{self, UartDecoder, UartEvent};
use acc8r_proto::RawSample;
use drivers::clock::{host_time_ns, system_time_ns};
use drivers::link::SerialPortConfig;
use drivers::transport::{SerialConfig, SerialSource};
use drivers::{Source, SourceEvent};
use estimator::{EstimatorConfig, Geometry, KneeEstimator, StreamingEstimator};
use serialport::{SerialPort, TTYPort};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reader {
    Source,
    Raw,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Writer {
    Python,
    Thread,
}

#[derive(Debug, Clone)]
struct Options {
    samples: usize,
    warmup: usize,
    rate_hz: u32,
    writer: Writer,
    readers: Vec<Reader>,
    passes: usize,
    python: String,
}

fn parse_args() -> Options {
    let mut o = Options {
        samples: 20_000,
        warmup: 1_000,
        rate_hz: 2_000,
        writer: Writer::Python,
        readers: vec![Reader::Source],
        passes: 1,
        python: "python3".into(),
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let value = args.get(i + 1).cloned().unwrap_or_default();
        let mut takes_value = true;
        match args[i].as_str() {
            "--samples" => o.samples = value.parse().expect("--samples N"),
            "--warmup" => o.warmup = value.parse().expect("--warmup N"),
            "--passes" => o.passes = value.parse().expect("--passes N"),
            "--rate" => o.rate_hz = value.parse().expect("--rate HZ"),
            "--python" => o.python = value,
            "--writer" => {
                o.writer = match value.as_str() {
                    "python" => Writer::Python,
                    "thread" => Writer::Thread,
                    other => panic!("--writer {other}: python or thread"),
                }
            }
            "--reader" | "--mode" => {
                o.readers = match value.as_str() {
                    "source" => vec![Reader::Source],
                    "raw" => vec![Reader::Raw],
                    "both" => vec![Reader::Source, Reader::Raw],
                    other => panic!("--reader {other}: source, raw or both"),
                }
            }
            _ => takes_value = false, // `--bench` and anything else cargo passes
        }
        i += 1 + usize::from(takes_value);
    }
    o
}

/// Per sample: when its write started and returned (writer's clock), when
/// the read that brought it returned and when its estimate was out
/// (reader's clock); ns of CLOCK_REALTIME.
#[derive(Debug, Clone, Copy, Default)]
struct Stamps {
    before_write_ns: Option<u64>,
    written_ns: Option<u64>,
    read_ns: Option<u64>,
    out_ns: Option<u64>,
}

/// The reader's side of one run.
struct ReadResult {
    /// (read returned, estimate out) per seq.
    seen: Vec<Option<(u64, u64)>>,
    stats: String,
    valid: usize,
}

/// Collects the stamps of samples `0..total` as their estimates come out.
fn read_with_source(path: &str, total: usize, ready: impl FnOnce()) -> ReadResult {
    let mut source = SerialSource::new(SerialPortConfig::new(path), SerialConfig::default());
    source
        .start()
        .expect("open the pty slave with SerialSource");
    ready();
    let mut est = estimator();
    let mut seen = vec![None; total];
    let (mut count, mut valid) = (0usize, 0usize);
    let deadline = Instant::now() + Duration::from_secs_f64(total as f64 / 100.0 + 10.0);
    while count < total && Instant::now() < deadline {
        match source.next_event(Duration::from_millis(500)) {
            Ok(Some(SourceEvent::Sample(s))) => {
                let e = est.update(&s.raw.to_accel_nominal());
                let out = host_time_ns();
                valid += usize::from(e.estimate.is_valid());
                if let Some(slot) = seen.get_mut(s.raw.seq as usize) {
                    if slot.is_none() {
                        *slot = Some((s.host_time_ns.unwrap_or(out), out));
                        count += 1;
                    }
                }
            }
            Ok(_) => {}
            Err(e) => panic!("source failed: {e}"),
        }
    }
    let stats = source.stats().to_string();
    let _ = source.stop();
    ReadResult { seen, stats, valid }
}

/// The same with the slave read directly: `ppoll` + `read`, the decoder,
/// the estimator.
fn read_raw(mut slave: TTYPort, total: usize, ready: impl FnOnce()) -> ReadResult {
    slave
        .set_timeout(Duration::from_millis(500))
        .expect("slave timeout");
    slave
        .clear(serialport::ClearBuffer::Input)
        .expect("clear input");
    ready();
    let mut est = estimator();
    let mut decoder = UartDecoder::new();
    let mut buf = vec![0u8; 4096];
    let mut seen = vec![None; total];
    let (mut count, mut valid) = (0usize, 0usize);
    let deadline = Instant::now() + Duration::from_secs_f64(total as f64 / 100.0 + 10.0);
    while count < total && Instant::now() < deadline {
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
        let read = host_time_ns();
        decoder.push_with(&buf[..n], &mut |e| {
            if let UartEvent::Sample(s) = e {
                let e = est.update(&s.to_accel_nominal());
                let out = host_time_ns();
                valid += usize::from(e.estimate.is_valid());
                if let Some(slot) = seen.get_mut(s.seq as usize) {
                    if slot.is_none() {
                        *slot = Some((read, out));
                        count += 1;
                    }
                }
            }
        });
    }
    let stats = decoder.stats().to_string();
    ReadResult { seen, stats, valid }
}

fn estimator() -> StreamingEstimator {
    StreamingEstimator::new(KneeEstimator::new(
        Geometry::nominal(),
        EstimatorConfig::default(),
    ))
}

// ---------------------------------------------------------------------------
// Writers
// ---------------------------------------------------------------------------

/// The Python writer, started: its stdin and stdout, and the slave's path.
struct PythonWriter {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    path: String,
}

impl PythonWriter {
    fn spawn(python: &str, total: usize, rate_hz: u32) -> Self {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/pty_writer.py");
        let mut child = Command::new(python)
            .arg(script)
            .args([
                "--rate",
                &rate_hz.to_string(),
                "--count",
                &total.to_string(),
            ])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run {python} {script}: {e}"));
        let stdin = child.stdin.take().expect("piped stdin");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut path = String::new();
        stdout.read_line(&mut path).expect("the writer's pty path");
        let path = path.trim().to_owned();
        assert!(
            path.starts_with('/'),
            "the writer printed {path:?}, not a pty path"
        );
        Self {
            child,
            stdin,
            stdout,
            path,
        }
    }

    fn go(&mut self) {
        self.stdin
            .write_all(b"go\n")
            .expect("tell the writer to go");
        self.stdin.flush().expect("flush the writer's stdin");
    }

    /// (before, after) of each write, by seq.
    fn finish(mut self) -> Vec<(u64, u64)> {
        let mut line = String::new();
        self.stdout
            .read_line(&mut line)
            .expect("the writer's stamps");
        let n: usize = line
            .trim()
            .strip_prefix("stamps ")
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("the writer printed {line:?}, not `stamps N`"));
        let mut stamps = vec![(0, 0); n];
        for _ in 0..n {
            line.clear();
            self.stdout.read_line(&mut line).expect("a stamp line");
            let f: Vec<u64> = line
                .split_whitespace()
                .map(|x| x.parse().expect("a number"))
                .collect();
            stamps[f[0] as usize] = (f[1], f[2]);
        }
        let _ = self.stdin.write_all(b"bye\n");
        drop(self.stdin);
        let status = self.child.wait().expect("the writer's exit");
        assert!(status.success(), "the writer failed: {status}");
        stamps
    }
}

fn sample(k: u64, period_us: u64) -> RawSample {
    let w = (k % 64) as i16 - 32;
    RawSample {
        seq: k,
        board_time_us: period_us * k,
        counts: [w, 4096, -w, 4096, w, 4096, -w, 4096],
        resolver: (k * 37) as u16,
        flags: 0,
    }
}

/// The in-process writer: `total` samples to the master, paced; for each
/// the stamps before its `write_all` and after its `flush` returned.
fn thread_writer(
    mut master: TTYPort,
    total: usize,
    rate_hz: u32,
    ready: Arc<Barrier>,
) -> (TTYPort, Vec<(u64, u64)>) {
    let period = Duration::from_secs_f64(1.0 / f64::from(rate_hz));
    let period_us = 1_000_000 / u64::from(rate_hz);
    master
        .set_timeout(Duration::from_secs(1))
        .expect("master timeout");
    let mut written = Vec::with_capacity(total);
    let mut buf = Vec::with_capacity(64);
    ready.wait();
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
        let before = host_time_ns();
        master.write_all(&buf).expect("write sample");
        master.flush().expect("flush sample");
        written.push((before, host_time_ns()));
    }
    (master, written)
}

// ---------------------------------------------------------------------------
// One run and its report
// ---------------------------------------------------------------------------

struct Report {
    n: usize,
    missing: usize,
    valid: usize,
    negative: usize,
    /// estimate out − write returned, µs, sorted.
    total_us: Vec<f64>,
    /// read returned − write returned, µs, sorted.
    wake_us: Vec<f64>,
    /// estimate out − read returned, µs, sorted.
    rig_us: Vec<f64>,
    /// estimate out − write started, µs, sorted.
    from_write_us: Vec<f64>,
    /// The write itself, µs, sorted.
    write_us: Vec<f64>,
    /// CLOCK_REALTIME minus CLOCK_MONOTONIC moved by this much over the run, µs.
    clock_step_us: f64,
    /// The reader thread's run-queue wait over the run, µs, and its number
    /// of times scheduled in.
    reader_wait: Option<(f64, u64)>,
    stats: String,
}

fn run(reader: Reader, o: &Options) -> Report {
    let total = o.warmup + o.samples;
    let (wall0, mono0) = (SystemTime::now(), Instant::now());
    let sched0 = schedstat();
    let (read, written) = match o.writer {
        Writer::Python => {
            let mut w = PythonWriter::spawn(&o.python, total, o.rate_hz);
            let path = w.path.clone();
            let read = match reader {
                Reader::Source => read_with_source(&path, total, || w.go()),
                Reader::Raw => {
                    let slave = serialport::new(&path, 921_600)
                        .open_native()
                        .expect("open the pty slave");
                    read_raw(slave, total, || w.go())
                }
            };
            (read, w.finish())
        }
        Writer::Thread => {
            let (master, slave) = TTYPort::pair().expect("open a pseudo-terminal pair");
            let path = slave.name().expect("the slave's path");
            let ready = Arc::new(Barrier::new(2));
            let (w_ready, rate) = (ready.clone(), o.rate_hz);
            let writer = thread::Builder::new()
                .name("pty-writer".into())
                .spawn(move || thread_writer(master, total, rate, w_ready))
                .expect("spawn the writer");
            let read = match reader {
                Reader::Source => read_with_source(&path, total, || {
                    ready.wait();
                }),
                Reader::Raw => read_raw(slave, total, || {
                    ready.wait();
                }),
            };
            let (_master, written) = writer.join().expect("the writer thread");
            (read, written)
        }
    };
    let reader_wait = match (sched0, schedstat()) {
        (Some((_, w0, n0)), Some((_, w1, n1))) => Some(((w1 - w0) as f64 / 1e3, n1 - n0)),
        _ => None,
    };
    let wall_s = system_time_ns(SystemTime::now()) as f64 - system_time_ns(wall0) as f64;
    let clock_step_us = (wall_s - mono0.elapsed().as_nanos() as f64).abs() / 1e3;

    let mut stamps = vec![Stamps::default(); total];
    for (k, s) in stamps.iter_mut().enumerate() {
        if let Some(&(b, a)) = written.get(k) {
            (s.before_write_ns, s.written_ns) = (Some(b), Some(a));
        }
        if let Some(Some((r, e))) = read.seen.get(k) {
            (s.read_ns, s.out_ns) = (Some(*r), Some(*e));
        }
    }
    let us = |from: u64, to: u64| (to as f64 - from as f64) / 1e3;
    let (mut total_us, mut wake_us, mut rig_us, mut from_write_us, mut write_us) =
        (vec![], vec![], vec![], vec![], vec![]);
    let (mut missing, mut negative) = (0, 0);
    for s in stamps.iter().skip(o.warmup) {
        match (s.before_write_ns, s.written_ns, s.read_ns, s.out_ns) {
            (Some(b), Some(w), Some(r), Some(e)) => {
                let t = us(w, e);
                negative += usize::from(t < 0.0);
                total_us.push(t);
                wake_us.push(us(w, r));
                rig_us.push(us(r, e));
                from_write_us.push(us(b, e));
                write_us.push(us(b, w));
            }
            _ => missing += 1,
        }
    }
    for v in [
        &mut total_us,
        &mut wake_us,
        &mut rig_us,
        &mut from_write_us,
        &mut write_us,
    ] {
        v.sort_by(f64::total_cmp);
    }
    Report {
        n: total_us.len(),
        missing,
        valid: read.valid,
        negative,
        total_us,
        wake_us,
        rig_us,
        from_write_us,
        write_us,
        clock_step_us,
        reader_wait,
        stats: read.stats,
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (p / 100.0 * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

fn line(s: &[f64]) -> String {
    format!(
        "p50 {:>7.1}  p90 {:>7.1}  p99 {:>7.1}  p99.9 {:>7.1}  max {:>8.1}  min {:>6.1} µs",
        percentile(s, 50.0),
        percentile(s, 90.0),
        percentile(s, 99.0),
        percentile(s, 99.9),
        s.last().copied().unwrap_or(f64::NAN),
        s.first().copied().unwrap_or(f64::NAN),
    )
}

fn print(label: &str, r: &Report) {
    let p99 = percentile(&r.total_us, 99.0);
    println!(
        "{label}: {} samples ({} valid estimates), {} missing; load average after: {}; p99 {}",
        r.n,
        r.valid,
        r.missing,
        load_average(),
        if p99 <= 250.0 {
            "≤ 250 µs: OK"
        } else {
            "> 250 µs: TARGET MISSED"
        }
    );
    println!("  write returned → estimate out: {}", line(&r.total_us));
    println!("    write returned → read returned: {}", line(&r.wake_us));
    println!("    read returned → estimate out:   {}", line(&r.rig_us));
    println!(
        "  write started → estimate out:  {}",
        line(&r.from_write_us)
    );
    println!("  the write itself:              {}", line(&r.write_us));
    println!(
        "  out before the write returned: {}; realtime vs monotonic clock moved {:.0} µs; decoder: {}",
        r.negative, r.clock_step_us, r.stats
    );
    if let Some((wait_us, n)) = r.reader_wait {
        let sum_us: f64 = r.wake_us.iter().filter(|&&x| x > 0.0).sum();
        println!(
            "  reader thread: {:.0} ms runnable but waiting for a CPU over {n} runs \
             (mean {:.1} µs); write → read returned summed over all samples: {:.0} ms",
            wait_us / 1e3,
            wait_us / n.max(1) as f64,
            sum_us / 1e3
        );
    }
}

/// This thread's `/proc/thread-self/schedstat`: ns on the CPU, ns waiting
/// on a run queue (runnable but not running), times it was scheduled in.
fn schedstat() -> Option<(u64, u64, u64)> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let mut f = s.split_whitespace().map(|x| x.parse::<u64>().ok());
    Some((f.next()??, f.next()??, f.next()??))
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn main() {
    let o = parse_args();
    println!(
        "pty_latency: {} samples at {} Hz after {} warm-up, writer {:?} (last byte written → estimate out); load average {}",
        o.samples, o.rate_hz, o.warmup, o.writer, load_average()
    );
    for pass in 1..=o.passes.max(1) {
        let tag = if o.passes > 1 {
            format!(" (pass {pass})")
        } else {
            String::new()
        };
        for &reader in &o.readers {
            let r = run(reader, &o);
            let name = match reader {
                Reader::Source => "SerialSource::next_event + estimate",
                Reader::Raw => "raw TTYPort read + decode + estimate",
            };
            print(&format!("{name}{tag}"), &r);
        }
    }
}
