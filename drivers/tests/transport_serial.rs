//! Loopback tests of `SerialSource` over a pseudo-terminal pair: the test
//! holds the master end and plays the board; the source opens the slave by
//! its path, as it would open `/dev/ttyUSB0`.
//!
//! The board's packets are built here from the ICD text (section 5) with a
//! tiny COBS encoder and a bitwise CRC-16/CCITT-FALSE of this file's own, not
//! with `acc8r_proto`'s encoders.
#![cfg(unix)]

use std::io::{Read, Write};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use acc8r_proto::stats::ProblemKind;
use acc8r_proto::RawSample;
use drivers::clock::host_time_ns;
use drivers::link::SerialPortConfig;
use drivers::transport::{SerialConfig, SerialSource};
use drivers::{
    BoardStatus, BoardTimeProvenance, Command, Control, ErrorKind, Layer, Source, SourceEvent,
};
use serialport::{SerialPort, TTYPort};

/// `TTYPort::pair()` is not thread-safe (serialport's own tests say so).
static PTY: Mutex<()> = Mutex::new(());

fn pty_lock() -> MutexGuard<'static, ()> {
    PTY.lock().unwrap_or_else(|e| e.into_inner())
}

/// CRC-16/CCITT-FALSE, bit by bit: poly 0x1021, init 0xFFFF, no reflection,
/// no final XOR (ICD section 5).
fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// COBS: each code byte is the distance to the next zero (or 0xFF for a full
/// block of 254 non-zero bytes).
fn cobs_encode(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0];
    let mut code_at = 0;
    let mut code = 1u8;
    for &b in data {
        if b == 0 {
            out[code_at] = code;
            code_at = out.len();
            out.push(0);
            code = 1;
        } else {
            out.push(b);
            code += 1;
            if code == 0xFF {
                out[code_at] = code;
                code_at = out.len();
                out.push(0);
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out
}

fn cobs_decode(frame: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < frame.len() {
        let code = frame[i] as usize;
        assert!(code > 0 && i + code <= frame.len(), "bad COBS {frame:02X?}");
        out.extend(&frame[i + 1..i + code]);
        i += code;
        if code < 0xFF && i < frame.len() {
            out.push(0);
        }
    }
    out
}

/// `type · body · crc16 LE`, COBS-encoded, then the 0x00 delimiter.
fn packet(ty: u8, body: &[u8]) -> Vec<u8> {
    let mut p = vec![ty];
    p.extend(body);
    let crc = crc16(&p);
    p.extend(crc.to_le_bytes());
    let mut wire = cobs_encode(&p);
    wire.push(0);
    wire
}

/// SAMPLE: seq u16 · board time u32 µs · ch1…ch8 i16 · resolver u16 · flags u16.
fn sample_packet(s: &RawSample) -> Vec<u8> {
    let mut body = Vec::new();
    body.extend((s.seq as u16).to_le_bytes());
    body.extend((s.board_time_us as u32).to_le_bytes());
    for c in s.counts {
        body.extend(c.to_le_bytes());
    }
    body.extend(s.resolver.to_le_bytes());
    body.extend(s.flags.to_le_bytes());
    assert_eq!(body.len(), 26);
    let wire = packet(0x01, &body);
    assert_eq!(wire.len(), 31, "ICD: a SAMPLE is 31 bytes on the wire");
    wire
}

/// STATUS: fw major u8 · fw minor u8 · fs u16 · state u8 · error counter u8.
fn status_packet(s: &BoardStatus) -> Vec<u8> {
    let fs = s.fs_hz.to_le_bytes();
    packet(
        0x02,
        &[s.fw_major, s.fw_minor, fs[0], fs[1], s.state, s.error_count],
    )
}

/// The test's end of the line, and the path the source opens.
struct Board {
    master: TTYPort,
    /// Kept open: with no slave open, reads on the master fail.
    _slave: TTYPort,
    path: String,
}

fn board() -> Board {
    let _guard = pty_lock();
    let (mut master, slave) = TTYPort::pair().expect("a pseudo-terminal pair");
    master
        .set_timeout(Duration::from_secs(2))
        .expect("master timeout");
    let path = slave.name().expect("the slave has a path");
    Board {
        master,
        _slave: slave,
        path,
    }
}

impl Board {
    /// Reads one delimited packet the host sent, COBS-decoded, CRC checked.
    fn read_packet(&mut self) -> Vec<u8> {
        let mut frame = Vec::new();
        let mut byte = [0u8; 1];
        loop {
            let n = self.master.read(&mut byte).expect("a packet from the host");
            assert_eq!(n, 1);
            if byte[0] == 0 {
                if frame.is_empty() {
                    continue;
                }
                break;
            }
            frame.push(byte[0]);
        }
        let p = cobs_decode(&frame);
        assert!(p.len() >= 3, "{p:02X?}");
        let (data, crc) = p.split_at(p.len() - 2);
        assert_eq!(
            u16::from_le_bytes([crc[0], crc[1]]),
            crc16(data),
            "CRC of {p:02X?}"
        );
        data.to_vec()
    }

    fn write(&mut self, bytes: &[u8]) {
        self.master.write_all(bytes).expect("write to the master");
        self.master.flush().expect("flush the master");
    }
}

fn source(path: &str) -> SerialSource {
    SerialSource::new(SerialPortConfig::new(path), SerialConfig::default())
}

/// What arrived: samples with their host times, STATUS, everything else.
type Collected = (Vec<(RawSample, u64)>, Vec<BoardStatus>, Vec<SourceEvent>);

/// Events until `samples` samples and `statuses` STATUS have arrived.
fn collect(src: &mut SerialSource, samples: usize, statuses: usize) -> Collected {
    let mut got = Vec::new();
    let mut st = Vec::new();
    let mut other = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    while got.len() < samples || st.len() < statuses {
        assert!(Instant::now() < deadline, "timed out: {got:?} {st:?}");
        match src.next_event(Duration::from_millis(200)) {
            Ok(Some(SourceEvent::Sample(s))) => {
                assert!(s.truth.is_none());
                assert_eq!(s.board_time, BoardTimeProvenance::Native);
                got.push((s.raw, s.host_time_ns.expect("a host time")));
            }
            Ok(Some(SourceEvent::Status { status, .. })) => st.push(status),
            Ok(Some(e)) => other.push(e),
            Ok(None) => {}
            Err(e) => panic!("{e}"),
        }
    }
    (got, st, other)
}

#[test]
fn samples_and_status_arrive_with_every_value_and_start_is_sent() {
    let mut b = board();
    let mut src = source(&b.path);
    src.start().expect("start");

    // START (type 0x10, empty body) reaches the board when the source starts.
    assert_eq!(b.read_packet(), [0x10]);

    // Both counters wrap between the second and third sample; every extreme
    // value and every flag bit appears.
    let t0 = 0xFFFF_F000u64;
    let input = [
        RawSample {
            seq: 0xFFFE,
            board_time_us: t0,
            counts: [0, 1, -1, 4096, -4096, i16::MIN, i16::MAX, 0x1234],
            resolver: 0,
            flags: 0x0000,
        },
        RawSample {
            seq: 0xFFFF,
            board_time_us: t0 + 2000,
            counts: [-2, 2, 100, -100, 32767, -32768, 7, -7],
            resolver: 0xFFFF,
            flags: 0x07FF,
        },
        RawSample {
            seq: 0x1_0000,
            board_time_us: t0 + 4000,
            counts: [1, 2, 3, 4, 5, 6, 7, 8],
            resolver: 0x8000,
            flags: 0x0500,
        },
        RawSample {
            seq: 0x1_0001,
            board_time_us: t0 + 6000,
            counts: [-1, -2, -3, -4, -5, -6, -7, -8],
            resolver: 0x4000,
            flags: 0x0081,
        },
    ];
    let status = BoardStatus {
        fw_major: 1,
        fw_minor: 2,
        fs_hz: 500,
        state: 1,
        error_count: 3,
    };
    let mut wire = vec![0x00]; // a delimiter first: the source syncs on it
    for s in &input[..2] {
        wire.extend(sample_packet(s));
    }
    wire.extend(status_packet(&status));
    for s in &input[2..] {
        wire.extend(sample_packet(s));
    }
    let before = host_time_ns();
    // In uneven pieces with pauses, so packets straddle reads.
    for chunk in wire.chunks(13) {
        b.write(chunk);
        std::thread::sleep(Duration::from_millis(3));
    }
    let (got, statuses, other) = collect(&mut src, input.len(), 1);
    let after = host_time_ns();
    assert!(other.is_empty(), "a clean stream: {other:?}");

    let raws: Vec<RawSample> = got.iter().map(|(r, _)| *r).collect();
    assert_eq!(raws, input);
    for (_, t) in &got {
        assert!(
            (before..=after).contains(t),
            "host time {t} outside {before}..={after}"
        );
    }
    assert!(got.windows(2).all(|w| w[0].1 <= w[1].1));
    assert_eq!(statuses, [status]);

    let stats = src.stats();
    assert!(stats.is_clean(), "{stats}");
    assert_eq!(stats.samples, 4);
    assert_eq!(stats.consumed, wire.len() as u64);

    let info = src.info();
    assert_eq!(info.backend, "serial");
    assert_eq!(info.spec, format!("serial:{}", b.path));
    assert_eq!(info.port.as_deref(), Some(b.path.as_str()));
    assert_eq!(info.firmware.as_deref(), Some("1.2"));
    assert_eq!(info.sample_rate_hz, Some(500.0));
    assert!(info.details.contains(&("baud".into(), "921600".into())));

    src.stop().expect("stop");
    // No STOP on close by default: nothing more reaches the board.
    b.master
        .set_timeout(Duration::from_millis(100))
        .expect("timeout");
    let mut rest = [0u8; 16];
    assert!(b.master.read(&mut rest).is_err(), "nothing after stop");
}

#[test]
fn a_corrupt_packet_is_counted_and_no_wrong_sample_appears() {
    let mut b = board();
    let mut src = source(&b.path);
    src.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);

    // Values with no zero byte, so the COBS code byte is the first one only
    // and any flipped byte after it is payload (or CRC).
    let mk = |k: u16| RawSample {
        seq: u64::from(0x0101 + k),
        board_time_us: 0x0101_0101 + 2000 * u64::from(k),
        counts: [
            0x0101, -0x0102, 0x0303, 0x0404, 0x0505, 0x0606, 0x0707, 0x0808,
        ],
        resolver: 0x1111,
        flags: 0x0101,
    };
    let input = [mk(0), mk(1), mk(2)];
    let mut second = sample_packet(&input[1]);
    assert_eq!(second[0], 30, "one COBS block");
    second[10] ^= 0x40; // a byte of ch2
    assert_ne!(second[10], 0);
    let mut wire = vec![0x00];
    wire.extend(sample_packet(&input[0]));
    wire.extend(second);
    wire.extend(sample_packet(&input[2]));
    b.write(&wire);

    let (got, _, problems) = collect(&mut src, 2, 0);
    // Nothing else is pending.
    assert_eq!(src.next_event(Duration::from_millis(50)), Ok(None));
    let raws: Vec<RawSample> = got.iter().map(|(r, _)| *r).collect();
    assert_eq!(raws, [input[0], input[2]]);
    let stats = src.stats();
    assert_eq!(stats.count(ProblemKind::CrcMismatch), 1, "{stats}");
    assert_eq!(stats.count(ProblemKind::SeqGap), 1, "{stats}");
    assert_eq!(stats.lost_samples(), 1);
    // Each problem came out in order, with its layer and byte position: the
    // CRC of the second packet (which starts after the delimiter and the
    // first 31-byte packet), then the gap it left.
    let kinds: Vec<(Layer, ProblemKind, u64)> = problems
        .iter()
        .map(|e| match e {
            SourceEvent::Problem(p) => (p.layer, p.problem.kind, p.problem.at.offset),
            other => panic!("unexpected {other:?}"),
        })
        .collect();
    assert_eq!(kinds[0], (Layer::Uart, ProblemKind::CrcMismatch, 32));
    assert_eq!(kinds[1].1, ProblemKind::SeqGap, "{kinds:?}");
    assert_eq!(kinds.len(), 2, "{kinds:?}");
}

#[test]
fn bytes_before_the_first_delimiter_are_discarded_and_counted() {
    let mut b = board();
    let mut src = source(&b.path);
    src.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);
    let s = RawSample {
        seq: 9,
        board_time_us: 18_000,
        counts: [9; 8],
        resolver: 9,
        flags: 0,
    };
    // Opened mid-packet: the tail of a packet, then whole ones.
    let mut wire = sample_packet(&s)[20..].to_vec();
    let tail = wire.len() as u64 - 1;
    wire.extend(sample_packet(&s));
    b.write(&wire);
    let (got, _, other) = collect(&mut src, 1, 0);
    assert_eq!(got[0].0, s);
    assert_eq!(src.stats().count(ProblemKind::GarbageBeforeSync), tail);
    assert!(
        matches!(&other[..], [SourceEvent::Problem(p)] if p.problem.kind == ProblemKind::GarbageBeforeSync && p.problem.count == tail && p.problem.at.offset == 0),
        "{other:?}"
    );
}

#[test]
fn closing_the_board_end_mid_run_is_a_disconnect_naming_the_port() {
    let mut b = board();
    let mut src = source(&b.path);
    src.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);
    let s = RawSample {
        seq: 1,
        board_time_us: 2000,
        counts: [1, 2, 3, 4, 5, 6, 7, 8],
        resolver: 1,
        flags: 0,
    };
    let mut wire = vec![0];
    wire.extend(sample_packet(&s));
    // Half of the next packet: cut off by the disconnect.
    wire.extend(&sample_packet(&s)[..15]);
    b.write(&wire);
    let (got, _, _) = collect(&mut src, 1, 0);
    assert_eq!(got[0].0, s);

    let Board {
        master,
        _slave,
        path,
    } = b;
    drop(master);
    let started = Instant::now();
    let mut revealed = Vec::new();
    let err = loop {
        match src.next_event(Duration::from_millis(200)) {
            Err(e) => break e,
            Ok(None) => assert!(started.elapsed() < Duration::from_secs(3), "no disconnect"),
            // What the disconnect reveals (the packet it cut short) comes first.
            Ok(Some(SourceEvent::Problem(p))) => revealed.push(p),
            Ok(Some(e)) => panic!("stale event after the disconnect: {e:?}"),
        }
    };
    assert!(
        matches!(&revealed[..], [p] if p.layer == Layer::Uart && p.problem.kind == ProblemKind::Truncated && p.problem.at.offset == 32),
        "{revealed:?}"
    );
    eprintln!("disconnect: {err}");
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    assert!(err.message.contains(&path), "{err}");
    // The same error again, never a sample.
    assert_eq!(src.next_event(Duration::from_millis(10)), Err(err.clone()));
    assert_eq!(src.send(&Command::Start), Err(err));
    assert_eq!(
        src.stats().count(ProblemKind::Truncated),
        1,
        "{}",
        src.stats()
    );
    src.stop().expect("stopping a disconnected source is fine");
}

#[test]
fn commands_are_encoded_as_icd_packets() {
    let mut b = board();
    let mut src = source(&b.path);
    src.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);

    src.send(&Command::SetRate { fs_hz: 1000 })
        .expect("SET_RATE");
    assert_eq!(b.read_packet(), [0x12, 0xE8, 0x03]); // fs u16 LE
    src.send(&Command::Stop).expect("STOP");
    assert_eq!(b.read_packet(), [0x11]);
    src.send(&Command::Start).expect("START");
    assert_eq!(b.read_packet(), [0x10]);

    let e = src
        .send(&Command::SetRate { fs_hz: 50 })
        .expect_err("an error");
    assert_eq!(e.kind(), ErrorKind::Config, "{e}");
    let e = src
        .send(&Command::SetRate { fs_hz: 2001 })
        .expect_err("an error");
    assert_eq!(e.kind(), ErrorKind::Config, "{e}");

    // MOTOR_CMD (type 0x20): mode u8 · counter u8 · setpoint i32 LE.
    use acc8r_proto::icd::{MotorCommand, MotorMode};
    src.send_motor(&MotorCommand {
        mode: MotorMode::Position,
        counter: 200,
        setpoint: -1_000_000,
    })
    .expect("MOTOR_CMD");
    let mut expected = vec![0x20, 2, 200];
    expected.extend((-1_000_000i32).to_le_bytes());
    assert_eq!(b.read_packet(), expected);
}

#[test]
fn stop_on_close_sends_stop_and_a_stopped_source_says_so() {
    let mut b = board();
    let config = SerialConfig {
        stop_on_close: true,
        ..SerialConfig::default()
    };
    let mut src = SerialSource::new(SerialPortConfig::new(&b.path), config);
    src.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);
    src.stop().expect("stop");
    assert_eq!(b.read_packet(), [0x11]);
    let e = src
        .next_event(Duration::from_millis(10))
        .expect_err("an error");
    assert_eq!(e.kind(), ErrorKind::NotStarted);
    assert!(e.message.contains("not started"), "{e}");
    let e = src.send(&Command::Start).expect_err("an error");
    assert_eq!(e.kind(), ErrorKind::NotStarted);
    // And it can start again.
    src.start().expect("restart");
    assert_eq!(b.read_packet(), [0x10]);
}

#[test]
fn nothing_arriving_is_a_timeout_not_an_error() {
    let mut b = board();
    let mut src = source(&b.path);
    src.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);
    let t = Instant::now();
    assert_eq!(src.next_event(Duration::from_millis(100)), Ok(None));
    let dt = t.elapsed();
    assert!(
        dt >= Duration::from_millis(95) && dt < Duration::from_secs(1),
        "{dt:?}"
    );
    assert_eq!(src.next_event(Duration::ZERO), Ok(None));
}

#[test]
fn the_port_is_held_exclusively() {
    let mut b = board();
    let mut first = source(&b.path);
    first.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);
    let mut second = source(&b.path);
    let e = second.start().expect_err("an error");
    eprintln!("second open: {e}");
    assert!(e.message.contains(&b.path), "{e}");
}

#[test]
fn a_missing_port_is_reported_with_its_path() {
    let mut src = SerialSource::from_spec("serial:/dev/rig-test-no-such-port", Some(115_200))
        .expect("a serial spec");
    assert_eq!(src.port_config().map(|p| p.baud), Some(115_200));
    assert_eq!(
        src.next_event(Duration::ZERO).map_err(|e| e.kind()),
        Err(ErrorKind::NotStarted)
    );
    let e = src.start().expect_err("an error");
    eprintln!("missing: {e}");
    assert!(e.message.contains("/dev/rig-test-no-such-port"), "{e}");
    assert!(e.message.contains("115200"), "{e}");
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    assert!(SerialSource::from_spec("slcan:/dev/x", None).is_err());
}

#[test]
fn opened_from_a_spec_it_is_a_plain_boxed_source() {
    use drivers::transport::{open, TransportOptions};
    let mut b = board();
    let options = TransportOptions {
        baud: Some(460_800),
        ..TransportOptions::default()
    };
    let opened = open(&format!("serial:{}", b.path), &options)
        .expect("a transport spec")
        .expect("a serial source");
    let mut src: Box<dyn Source> = opened;
    assert!(src.can_tap().is_none(), "a UART carries no CAN frames");
    assert!(src.control().is_some());
    src.start().expect("start");
    assert_eq!(b.read_packet(), [0x10]);
    let s = RawSample {
        seq: 3,
        board_time_us: 6000,
        counts: [3; 8],
        resolver: 3,
        flags: 0,
    };
    let mut wire = vec![0];
    wire.extend(sample_packet(&s));
    b.write(&wire);
    let got = loop {
        if let Some(SourceEvent::Sample(e)) =
            src.next_event(Duration::from_secs(2)).expect("an event")
        {
            break e;
        }
    };
    assert_eq!(got.raw, s);
    let stats = src.decode_stats();
    assert_eq!(stats.len(), 1);
    assert_eq!(stats[0].0, Layer::Uart);
    assert_eq!(stats[0].1.samples, 1);
    assert!(src
        .info()
        .details
        .contains(&("baud".into(), "460800".into())));
    assert!(open("mock:free-swing", &options)
        .expect("not ours")
        .is_none());
}
