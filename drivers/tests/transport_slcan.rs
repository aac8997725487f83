//! Loopback tests of `SlcanSource` over a pseudo-terminal pair: a thread holds
//! the master end and plays the SLCAN adapter (answering the setup commands,
//! sending `t…\r` lines); the source opens the slave by its path.
//!
//! The CAN payloads are laid out here by hand from the ICD text (section 4)
//! and written as Lawicel lines by this file's own formatter, not with
//! `acc8r_proto`'s encoders.
#![cfg(unix)]

use std::io::{Read, Write};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use acc8r_proto::frame::CanFrame;
use acc8r_proto::icd::{MotorCommand, MotorMode};
use acc8r_proto::stats::ProblemKind;
use acc8r_proto::RawSample;
use drivers::clock::host_time_ns;
use drivers::link::SerialPortConfig;
use drivers::transport::{SlcanConfig, SlcanSource};
use drivers::{
    BoardStatus, BoardTimeProvenance, Command, Control, ErrorKind, Layer, Source, SourceEvent,
};
use serialport::{SerialPort, TTYPort};

static PTY: Mutex<()> = Mutex::new(());

fn pty_lock() -> MutexGuard<'static, ()> {
    PTY.lock().unwrap_or_else(|e| e.into_inner())
}

/// `tIIILDD…\r` for an 11-bit data frame.
fn line(id: u16, data: &[u8]) -> String {
    let mut s = format!("t{id:03X}{}", data.len());
    for b in data {
        s.push_str(&format!("{b:02X}"));
    }
    s.push('\r');
    s
}

fn le16(v: i16) -> [u8; 2] {
    v.to_le_bytes()
}

/// ACC_A, ACC_B, ACC_C of a sample (ICD section 4, base 0x120), in that order.
fn acc_lines(s: &RawSample) -> [String; 3] {
    let seq = s.seq as u8;
    let c = s.counts;
    let ovr = |i: usize| ((s.flags >> i) & 1) as u8;
    let a = [
        [seq].as_slice(),
        &le16(c[0]),
        &le16(c[1]),
        &le16(c[2]),
        &[ovr(0) | ovr(1) << 1 | ovr(2) << 2],
    ]
    .concat();
    let b = [
        [seq].as_slice(),
        &le16(c[3]),
        &le16(c[4]),
        &le16(c[5]),
        &[ovr(3) | ovr(4) << 1 | ovr(5) << 2],
    ]
    .concat();
    // flags: bit0 ch7, bit1 ch8, bit4 LOS, bit5 DOS, bit6 LOT; in the
    // sample's (UART) layout LOS, DOS, LOT are bits 8, 9, 10.
    let fault = ((s.flags >> 8) & 0b111) as u8;
    let cc = [
        [seq].as_slice(),
        &le16(c[6]),
        &le16(c[7]),
        &s.resolver.to_le_bytes(),
        &[ovr(6) | ovr(7) << 1 | fault << 4],
    ]
    .concat();
    [line(0x120, &a), line(0x121, &b), line(0x122, &cc)]
}

/// TIME (B+3): seq u8 · three zero bytes · board time u32 µs.
fn time_line(seq: u8, t_us: u32) -> String {
    let t = t_us.to_le_bytes();
    line(0x123, &[seq, 0, 0, 0, t[0], t[1], t[2], t[3]])
}

/// STATUS (B+15).
fn status_line(s: &BoardStatus) -> String {
    let fs = s.fs_hz.to_le_bytes();
    line(
        0x12F,
        &[
            s.fw_major,
            s.fw_minor,
            fs[0],
            fs[1],
            s.state,
            s.error_count,
            0,
            0,
        ],
    )
}

/// How the simulated adapter answers a command line (without its CR).
type Answer = fn(&str) -> &'static [u8];

/// A Lawicel adapter that accepts everything with a CR, and sent frames with `z`.
fn plain(cmd: &str) -> &'static [u8] {
    if cmd.starts_with('t') || cmd.starts_with('T') {
        b"z\r"
    } else {
        b"\r"
    }
}

enum ToAdapter {
    Send(Vec<u8>),
    Hangup,
}

/// The adapter thread's handle: lines it received, bytes to send.
struct Adapter {
    tx: Sender<ToAdapter>,
    rx: Receiver<String>,
    thread: Option<JoinHandle<()>>,
    _slave: TTYPort,
    path: String,
}

impl Adapter {
    fn spawn(answer: Answer) -> Self {
        let (mut master, slave) = {
            let _guard = pty_lock();
            TTYPort::pair().expect("a pseudo-terminal pair")
        };
        let path = slave.name().expect("the slave has a path");
        master
            .set_timeout(Duration::from_millis(5))
            .expect("master timeout");
        let (tx, from_test) = mpsc::channel::<ToAdapter>();
        let (to_test, rx) = mpsc::channel::<String>();
        let thread = std::thread::spawn(move || {
            let mut pending = Vec::new();
            let mut buf = [0u8; 256];
            let give_up = Instant::now() + Duration::from_secs(20);
            while Instant::now() < give_up {
                loop {
                    match from_test.try_recv() {
                        Ok(ToAdapter::Send(bytes)) => {
                            master.write_all(&bytes).expect("adapter write");
                        }
                        Ok(ToAdapter::Hangup) | Err(mpsc::TryRecvError::Disconnected) => return,
                        Err(mpsc::TryRecvError::Empty) => break,
                    }
                }
                match master.read(&mut buf) {
                    Ok(n) => pending.extend(&buf[..n]),
                    Err(_) => continue, // timeout
                }
                while let Some(i) = pending.iter().position(|&b| b == b'\r') {
                    let cmd = String::from_utf8_lossy(&pending[..i]).into_owned();
                    pending.drain(..=i);
                    master.write_all(answer(&cmd)).expect("adapter reply");
                    if to_test.send(cmd).is_err() {
                        return;
                    }
                }
            }
        });
        Adapter {
            tx,
            rx,
            thread: Some(thread),
            _slave: slave,
            path,
        }
    }

    fn send(&self, bytes: impl Into<Vec<u8>>) {
        self.tx
            .send(ToAdapter::Send(bytes.into()))
            .expect("adapter alive");
    }

    /// The next command line the adapter received.
    fn next_line(&self) -> String {
        match self.rx.recv_timeout(Duration::from_secs(3)) {
            Ok(l) => l,
            Err(RecvTimeoutError::Timeout) => panic!("no line from the host"),
            Err(RecvTimeoutError::Disconnected) => panic!("adapter thread ended"),
        }
    }

    fn lines(&self, n: usize) -> Vec<String> {
        (0..n).map(|_| self.next_line()).collect()
    }

    /// Closes the master end (the adapter "unplugged").
    fn hangup(&mut self) {
        let _ = self.tx.send(ToAdapter::Hangup);
        if let Some(t) = self.thread.take() {
            t.join().expect("adapter thread");
        }
    }
}

impl Drop for Adapter {
    fn drop(&mut self) {
        let _ = self.tx.send(ToAdapter::Hangup);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn config() -> SlcanConfig {
    let mut c = SlcanConfig::new().expect("the ICD frame map");
    c.reply_timeout = Duration::from_millis(300);
    c
}

fn source(path: &str, config: SlcanConfig) -> SlcanSource {
    SlcanSource::new(SerialPortConfig::new(path), config).expect("source")
}

/// What arrived: samples with their host times and board-time provenance,
/// STATUS, everything else.
type Collected = (
    Vec<(RawSample, u64, BoardTimeProvenance)>,
    Vec<BoardStatus>,
    Vec<SourceEvent>,
);

/// Events until `samples` samples and `statuses` STATUS have arrived.
fn collect(src: &mut SlcanSource, samples: usize, statuses: usize) -> Collected {
    let mut got = Vec::new();
    let mut st = Vec::new();
    let mut other = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    while got.len() < samples || st.len() < statuses {
        assert!(Instant::now() < deadline, "timed out: {got:?} {st:?}");
        match src.next_event(Duration::from_millis(200)) {
            Ok(Some(SourceEvent::Sample(s))) => {
                got.push((s.raw, s.host_time_ns.expect("a host time"), s.board_time))
            }
            Ok(Some(SourceEvent::Status { status, .. })) => st.push(status),
            Ok(Some(e)) => other.push(e),
            Ok(None) => {}
            Err(e) => panic!("{e}"),
        }
    }
    (got, st, other)
}

/// The problems among `events`, as (layer, kind).
fn problems(events: &[SourceEvent]) -> Vec<(Layer, ProblemKind)> {
    events
        .iter()
        .filter_map(|e| match e {
            SourceEvent::Problem(p) => Some((p.layer, p.problem.kind)),
            _ => None,
        })
        .collect()
}

fn sample(k: u64) -> RawSample {
    let k16 = k as i16;
    RawSample {
        seq: 250 + k,
        board_time_us: 0,
        counts: [
            k16,
            -k16,
            4096,
            -4096,
            i16::MIN + k16,
            i16::MAX - k16,
            0x0123,
            -0x0123,
        ],
        resolver: (k as u16).wrapping_mul(9000),
        flags: if k & 1 == 0 { 0x00A5 } else { 0x0702 },
    }
}

#[test]
fn setup_frames_commands_and_stop() {
    // This adapter refuses `C` with BELL, as Lawicel adapters do when the
    // channel is already closed.
    fn answer(cmd: &str) -> &'static [u8] {
        if cmd == "C" {
            b"\x07"
        } else {
            plain(cmd)
        }
    }
    let adapter = Adapter::spawn(answer);
    let mut src = source(&adapter.path, config());
    src.can_tap().expect("a CAN source").keep_frames(1000);
    src.start().expect("start");
    assert_eq!(adapter.lines(3), ["C", "S8", "O"]);

    // Seven samples from seq 250 (the 8-bit seq wraps after 255); one TIME
    // frame with the first, so later board times are extrapolated at the
    // 500 Hz the STATUS frame states: t0 + 2000 µs · k.
    let t0 = 1_234_567u32;
    let status = BoardStatus {
        fw_major: 2,
        fw_minor: 7,
        fs_hz: 500,
        state: 1,
        error_count: 0,
    };
    let mut text = status_line(&status);
    text.push_str(&time_line(250, t0));
    let mut expected = Vec::new();
    for k in 0..7 {
        let s = sample(k);
        let [a, b, c] = acc_lines(&s);
        // Order within a sample is not guaranteed (ICD section 4).
        let order = match k % 3 {
            0 => [a, b, c],
            1 => [c, a, b],
            _ => [b, c, a],
        };
        text.extend(order);
        expected.push(RawSample {
            board_time_us: u64::from(t0) + 2000 * k,
            ..s
        });
    }
    let before = host_time_ns();
    adapter.send(text.clone());
    let (got, statuses, other) = collect(&mut src, 7, 1);
    let after = host_time_ns();
    let raws: Vec<RawSample> = got.iter().map(|(r, _, _)| *r).collect();
    assert_eq!(raws, expected);
    assert_eq!(raws[6].seq, 256, "seq unwrapped past 255");
    assert!(got.iter().all(|(_, t, _)| (before..=after).contains(t)));
    // The first sample's board time is the TIME frame's, the others' extrapolated.
    let provenance: Vec<BoardTimeProvenance> = got.iter().map(|(_, _, p)| *p).collect();
    assert_eq!(provenance[0], BoardTimeProvenance::Measured);
    assert!(provenance[1..]
        .iter()
        .all(|p| *p == BoardTimeProvenance::Extrapolated));
    assert_eq!(statuses, [status]);
    // The TIME frame is an event of its own, in order.
    assert!(
        matches!(&other[..], [SourceEvent::BoardTime { seq: 250, board_time_us, host_time_ns: Some(_) }] if *board_time_us == u64::from(t0)),
        "{other:?}"
    );
    assert!(src.stats().is_clean(), "{}", src.stats());
    assert!(
        src.line_stats().is_clean(),
        "the refused C is not a problem of the run: {}",
        src.line_stats()
    );
    assert_eq!(src.stats().samples, 7);

    // Every received frame reached the tap, in order, before decoding.
    let mut tapped = Vec::new();
    src.can_tap().expect("a tap").drain_frames(&mut tapped);
    assert_eq!(tapped.len(), 2 + 21);
    assert_eq!(
        tapped[1].frame,
        CanFrame::new(0x123, &[250, 0, 0, 0, 0x87, 0xD6, 0x12, 0x00]).expect("frame")
    );
    assert!(tapped.iter().all(|t| t.adapter_time_ms.is_none()));
    assert!(tapped.iter().all(|t| t.host_time_ns.is_some()));

    let info = src.info();
    assert_eq!(info.backend, "slcan");
    assert_eq!(info.port.as_deref(), Some(adapter.path.as_str()));
    assert_eq!(info.firmware.as_deref(), Some("2.7"));
    assert!(
        info.details.contains(&(
            "close_reply".into(),
            "refused (the channel was closed)".into()
        )),
        "{:?}",
        info.details
    );
    assert!(info
        .details
        .contains(&("can_bitrate_bps".into(), "1000000".into())));

    // MOTOR_CMD (0x140): mode u8 · counter u8 · setpoint i32 LE · two zero bytes.
    src.send_motor(&MotorCommand {
        mode: MotorMode::Torque,
        counter: 7,
        setpoint: -2,
    })
    .expect("MOTOR_CMD");
    assert_eq!(adapter.next_line(), "t14080107FEFFFFFF0000");
    src.send_frame(&CanFrame::new_extended(0x1ABC_DEF0, &[0xAB]).expect("frame"))
        .expect("frame");
    assert_eq!(adapter.next_line(), "T1ABCDEF01AB");
    // Its `z` acknowledgements are read and ignored.
    assert_eq!(src.next_event(Duration::from_millis(50)), Ok(None));
    assert!(src.line_stats().is_clean(), "{}", src.line_stats());

    // Through the trait: both layers' totals, and the candump tap.
    let layers: Vec<Layer> = src.decode_stats().into_iter().map(|(n, _)| n).collect();
    assert_eq!(layers, [Layer::Slcan, Layer::Can]);
    adapter.send(status_line(&status));
    let (_, again, _) = collect(&mut src, 0, 1);
    assert_eq!(again, [status]);
    let mut drained = Vec::new();
    let tap = src.can_tap().expect("a tap");
    tap.drain_frames(&mut drained);
    assert_eq!(drained.len(), 1);
    assert!(drained[0].host_time_ns.is_some());
    assert_eq!(drained[0].frame.id, 0x12F);
    assert_eq!(tap.frames_dropped(), 0);

    let e = src.send(&Command::Start).expect_err("an error");
    assert_eq!(e.kind(), ErrorKind::Unsupported);

    src.stop().expect("stop");
    assert_eq!(adapter.next_line(), "C");
}

#[test]
fn bitrate_timestamps_other_acknowledgements_and_bell() {
    // Acknowledges setup with `z` (some adapters do), refuses timestamps,
    // and refuses every frame the host sends.
    fn answer(cmd: &str) -> &'static [u8] {
        match cmd {
            "Z1" => b"\x07",
            c if c.starts_with('t') => b"\x07",
            _ => b"z\r",
        }
    }
    let adapter = Adapter::spawn(answer);
    let mut c = config();
    c.set_bitrate_bps(500_000).expect("500 kbit/s");
    c.timestamps = Some(true);
    assert!(c.set_bitrate_bps(300_000).is_err());
    let mut src = source(&adapter.path, c);
    src.can_tap().expect("a tap").keep_frames(10);
    src.start().expect("start");
    assert_eq!(adapter.lines(4), ["C", "S6", "Z1", "O"]);
    assert!(src
        .info()
        .details
        .contains(&("timestamps".into(), "refused by the adapter".into())));

    // A frame with an adapter timestamp (0x1F40 ms), and a version reply.
    adapter.send(format!(
        "{}V1013\r",
        line(0x120, &[1, 2, 3, 4, 5, 6, 7, 8]).replace('\r', "1F40\r")
    ));
    src.send_frame(&CanFrame::new(0x140, &[0; 8]).expect("frame"))
        .expect("send");
    assert_eq!(adapter.next_line(), "t1408".to_string() + &"00".repeat(8));
    let t = Instant::now();
    let mut events = Vec::new();
    while src.line_stats().count(ProblemKind::AdapterError) == 0 {
        assert!(t.elapsed() < Duration::from_secs(3), "no BELL seen");
        if let Some(e) = src.next_event(Duration::from_millis(20)).expect("no error") {
            events.push(e);
        }
    }
    while let Some(e) = src.next_event(Duration::from_millis(20)).expect("no error") {
        events.push(e);
    }
    assert_eq!(src.line_stats().count(ProblemKind::AdapterError), 1);
    let mut tapped = Vec::new();
    src.can_tap().expect("a tap").drain_frames(&mut tapped);
    assert_eq!(tapped.len(), 1);
    assert_eq!(tapped[0].adapter_time_ms, Some(0x1F40));
    assert!(
        events
            .iter()
            .any(|e| matches!(e, SourceEvent::AdapterReply { line, .. } if line == "V1013")),
        "{events:?}"
    );
    assert!(
        problems(&events).contains(&(Layer::Slcan, ProblemKind::AdapterError)),
        "{events:?}"
    );
    // The lone ACC_A frame (no sample completes from it) is all the rest.
    assert!(
        events.iter().all(|e| matches!(
            e,
            SourceEvent::AdapterReply { .. } | SourceEvent::Problem(_)
        )),
        "{events:?}"
    );
}

#[test]
fn a_corrupt_line_loses_its_sample_and_nothing_else() {
    let adapter = Adapter::spawn(plain);
    let mut src = source(&adapter.path, config());
    src.start().expect("start");
    assert_eq!(adapter.lines(3), ["C", "S8", "O"]);
    let mut text = time_line(250, 10_000);
    let [a0, b0, c0] = acc_lines(&sample(0));
    let [a1, b1, c1] = acc_lines(&sample(1));
    let [a2, b2, c2] = acc_lines(&sample(2));
    // ACC_B of the middle sample has a non-hex digit.
    let bad_b1 = format!("{}G{}", &b1[..8], &b1[9..]);
    text.extend([a0, b0, c0, a1, bad_b1, c1, a2, b2, c2]);
    adapter.send(text);
    let (got, _, other) = collect(&mut src, 2, 0);
    assert_eq!(src.next_event(Duration::from_millis(50)), Ok(None));
    assert_eq!(
        problems(&other),
        [
            (Layer::Slcan, ProblemKind::BadLine),
            (Layer::Can, ProblemKind::IncompleteSample)
        ],
        "{other:?}"
    );
    let seqs: Vec<u64> = got.iter().map(|(r, _, _)| r.seq).collect();
    assert_eq!(seqs, [250, 252]);
    assert_eq!(got[0].0.counts, sample(0).counts);
    assert_eq!(got[1].0.counts, sample(2).counts);
    assert_eq!(
        src.line_stats().count(ProblemKind::BadLine),
        1,
        "{}",
        src.line_stats()
    );
    assert_eq!(
        src.stats().count(ProblemKind::IncompleteSample),
        1,
        "{}",
        src.stats()
    );
    assert_eq!(src.stats().lost_samples(), 1);
}

#[test]
fn the_adapter_going_away_is_a_disconnect_naming_the_port() {
    let mut adapter = Adapter::spawn(plain);
    let mut src = source(&adapter.path, config());
    src.start().expect("start");
    assert_eq!(adapter.lines(3), ["C", "S8", "O"]);
    let mut text = time_line(250, 10_000);
    text.extend(acc_lines(&sample(0)));
    // Two frames of the next sample, then the line goes dead.
    let [a1, b1, _] = acc_lines(&sample(1));
    text.extend([a1, b1]);
    adapter.send(text);
    let (got, _, _) = collect(&mut src, 1, 0);
    assert_eq!(got[0].0.seq, 250);
    std::thread::sleep(Duration::from_millis(50));
    adapter.hangup();
    let started = Instant::now();
    let mut revealed = Vec::new();
    let err = loop {
        match src.next_event(Duration::from_millis(200)) {
            Err(e) => break e,
            Ok(None) => assert!(started.elapsed() < Duration::from_secs(3), "no disconnect"),
            Ok(Some(e @ SourceEvent::Problem(_))) => revealed.push(e),
            Ok(Some(e)) => panic!("stale event after the disconnect: {e:?}"),
        }
    };
    assert_eq!(
        problems(&revealed),
        [(Layer::Can, ProblemKind::Truncated)],
        "{revealed:?}"
    );
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    assert!(err.message.contains(&adapter.path), "{err}");
    assert_eq!(src.next_event(Duration::from_millis(10)), Err(err));
    // The half-assembled sample is counted, never completed.
    assert_eq!(
        src.stats().count(ProblemKind::Truncated),
        1,
        "{}",
        src.stats()
    );
    src.stop().expect("stopping a disconnected source is fine");
}

#[test]
fn a_refused_open_is_a_configuration_error() {
    fn answer(cmd: &str) -> &'static [u8] {
        if cmd == "O" {
            b"\x07"
        } else {
            b"\r"
        }
    }
    let adapter = Adapter::spawn(answer);
    let mut src = source(&adapter.path, config());
    let e = src.start().expect_err("an error");
    assert_eq!(e.kind(), ErrorKind::Config, "{e}");
    assert!(e.message.contains("refused O"), "{e}");
    assert!(e.message.contains(&adapter.path), "{e}");
}

#[test]
fn a_silent_port_fails_start_with_a_timeout() {
    fn answer(_: &str) -> &'static [u8] {
        b""
    }
    let adapter = Adapter::spawn(answer);
    let mut src = source(&adapter.path, config());
    let t = Instant::now();
    let e = src.start().expect_err("an error");
    assert!(t.elapsed() < Duration::from_secs(2));
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    assert!(e.message.contains("did not answer S8"), "{e}");
    // `C` was tolerated without a reply; `S8` was not.
    assert_eq!(adapter.lines(2), ["C", "S8"]);
    let e = src
        .next_event(Duration::from_millis(10))
        .expect_err("an error");
    assert!(e.message.contains("not started"), "{e}");
    assert_eq!(e.kind(), ErrorKind::NotStarted);
}

#[test]
fn specs_and_bit_rates() {
    let src = SlcanSource::from_spec("slcan:/dev/ttyACM0", Some(250_000)).expect("spec");
    assert_eq!(src.config().bitrate.bps(), 250_000);
    assert_eq!(src.port_config().map(|p| p.baud), Some(921_600));
    assert!(SlcanSource::from_spec("slcan:/dev/ttyACM0", Some(1)).is_err());
    assert!(SlcanSource::from_spec("serial:/dev/ttyACM0", None).is_err());
    assert!(SlcanSource::from_spec("slcan:", None).is_err());
}
