//! The source contract (`drivers::source`), checked by one set of checks on
//! every backend reachable here: candump replay (a log written here), mcap
//! replay (a recording made here with the rig library), the simulated rig,
//! the UART over an in-memory byte link, SLCAN over an in-memory byte link
//! (this file plays the adapter), CAN over an in-memory bus, and SocketCAN
//! on `vcan0` where the kernel has it (skipped with the reason otherwise).
//!
//! The wire of each backend is made here with `acc8r_proto`'s encoders, with
//! corruption injected at known places; the checks ([`check`]) are:
//!
//! * before `start`, `next_event` and the controls fail with `NotStarted`;
//! * sample sequence numbers strictly increase;
//! * no fabricated sample: every sample equals one that was put on the wire,
//!   values and `seq`, and exactly the samples the corruption spared come out;
//! * the injected corruption surfaces as problem events with their layer,
//!   kind and position, and every problem counted in `decode_stats` surfaced
//!   as an event;
//! * board-time provenance is right per backend (native on the UART and the
//!   simulated rig, measured for the samples with a CAN TIME frame and
//!   extrapolated for the others, as recorded for an mcap replay);
//! * the end: a file says `EndOfStream` and says it again; a link whose far
//!   end closed fails with `Disconnected`, and again with the same error.
//!
//! A check can fail: the last tests wrap real sources in deliberately broken
//! ones (fabricating a value, repeating a sample, swallowing problems,
//! streaming before start) and show that the suite catches each.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use acc8r_proto::can::{CanEncoder, CanLayout, CAN_FLAGS_MASK};
use acc8r_proto::candump::{self, CandumpRecord};
use acc8r_proto::icd::{MotorCommand, MotorMode};
use acc8r_proto::stats::ProblemKind;
use acc8r_proto::{slcan, uart, BoardStatus, CanFrame, DecodeStats, RawSample};
use drivers::link::{ByteLink, CanFrameSink, MemoryFrameLink, MemoryLink};
use drivers::replay::CandumpReplay;
use drivers::transport::{
    CanBusConfig, CanBusSource, SerialConfig, SerialSource, SlcanConfig, SlcanSource,
};
use drivers::{
    BoardTimeProvenance as Bt, CanTap, Control, ErrorKind, Layer, ProblemEvent, Source,
    SourceError, SourceEvent, SourceInfo,
};
use rig::recording::{Recorder, SampleMsg, META_RUN};
use rig::replay::McapReplay;
use rig::sim_source::MockLink;
use sim::wire::Faults;
use sim::{MockConfig, Scenario, Simulation};

const FS_HZ: u16 = 500;
const PERIOD_US: u64 = 1_000_000 / FS_HZ as u64;
/// Samples put on each wire.
const N: u64 = 30;
/// The sample the corruption hits (index from the first).
const VICTIM: u64 = 12;
/// CAN: a TIME frame for every this many samples, from the first.
const TIME_EVERY: u64 = 10;

/// How a backend's stream ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ending {
    /// A file: `EndOfStream`, and again.
    EndOfStream,
    /// A link whose far end closed: `Disconnected`, and the same error again.
    Disconnected,
    /// A live bus that stays open: no end is checked.
    Open,
}

/// A problem the injected corruption must raise: layer, kind and, where it
/// follows from the wire's layout alone, its position.
type Expected = (Layer, ProblemKind, Option<u64>);

/// A backend with the wire it was given.
struct Fixture {
    name: &'static str,
    source: Box<dyn Source>,
    /// Every sample put on the wire whole, by `seq`.
    wire: BTreeMap<u64, RawSample>,
    /// The sequence numbers that must come out (the wire less what the
    /// corruption destroyed).
    expected: Vec<u64>,
    problems: Vec<Expected>,
    provenance: fn(u64) -> Bt,
    ending: Ending,
    /// Run right after `start`: plays the far end (writes the wire, closes).
    after_start: Option<Box<dyn FnOnce()>>,
}

/// What a check run saw, for backend-specific follow-ups.
#[derive(Debug, Default)]
struct Seen {
    samples: Vec<drivers::SampleEvent>,
    other: Vec<SourceEvent>,
}

fn motor() -> MotorCommand {
    MotorCommand {
        mode: MotorMode::Position,
        counter: 1,
        setpoint: 1000,
    }
}

/// Runs the contract on `f`; every violation found, as a message.
fn check(mut f: Fixture) -> (Vec<String>, Seen) {
    let name = f.name;
    let mut v = Vec::new();
    let src = f.source.as_mut();
    // Not started: one kind of error, from next_event and from the controls.
    match src.next_event(Duration::ZERO) {
        Err(e) if e.kind() == ErrorKind::NotStarted => {}
        other => v.push(format!(
            "{name}: next_event before start gave {other:?}, not NotStarted"
        )),
    }
    if let Some(control) = src.control() {
        match control.send_motor(&motor()) {
            Err(e) if e.kind() == ErrorKind::NotStarted => {}
            other => v.push(format!(
                "{name}: a control before start gave {other:?}, not NotStarted"
            )),
        }
    }
    if let Err(e) = src.start() {
        v.push(format!("{name}: start failed: {e}"));
        return (v, Seen::default());
    }
    if let Some(far_end) = f.after_start.take() {
        far_end();
    }

    let mut seen = Seen::default();
    let mut problems: Vec<ProblemEvent> = Vec::new();
    let mut end: Option<Result<(), SourceError>> = None;
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        match src.next_event(Duration::from_millis(200)) {
            Ok(Some(SourceEvent::Sample(s))) => seen.samples.push(s),
            Ok(Some(SourceEvent::Problem(p))) => problems.push(p),
            Ok(Some(SourceEvent::EndOfStream)) => {
                end = Some(Ok(()));
                break;
            }
            Ok(Some(other)) => seen.other.push(other),
            Ok(None) => {
                if f.ending == Ending::Open
                    && seen.samples.len() >= f.expected.len()
                    && problems.len() >= f.problems.len()
                {
                    break;
                }
            }
            Err(e) => {
                end = Some(Err(e));
                break;
            }
        }
    }

    // The end, and the same end again.
    match (f.ending, &end) {
        (Ending::EndOfStream, Some(Ok(()))) => match src.next_event(Duration::ZERO) {
            Ok(Some(SourceEvent::EndOfStream)) => {}
            other => v.push(format!(
                "{name}: after EndOfStream, next_event gave {other:?}"
            )),
        },
        (Ending::Disconnected, Some(Err(e))) if e.kind() == ErrorKind::Disconnected => {
            let again = src.next_event(Duration::from_millis(10));
            if again.as_ref() != Err(e) {
                v.push(format!(
                    "{name}: after {e}, next_event gave {again:?}, not the same error"
                ));
            }
            if let Some(control) = src.control() {
                let sent = control.send_motor(&motor());
                if sent.as_ref() != Err(e) {
                    v.push(format!(
                        "{name}: after {e}, a control gave {sent:?}, not the same error"
                    ));
                }
            }
        }
        (Ending::Open, None) => {}
        (want, got) => v.push(format!(
            "{name}: expected to end by {want:?}, ended by {got:?}"
        )),
    }

    // Sequence numbers strictly increase.
    for w in seen.samples.windows(2) {
        if w[1].raw.seq <= w[0].raw.seq {
            v.push(format!(
                "{name}: seq {} after {}: not strictly increasing",
                w[1].raw.seq, w[0].raw.seq
            ));
        }
    }
    // No fabricated sample, and exactly the spared ones.
    for s in &seen.samples {
        match f.wire.get(&s.raw.seq) {
            Some(w) if *w == s.raw => {}
            Some(w) => v.push(format!(
                "{name}: sample {:?} is not the one on the wire, {w:?}",
                s.raw
            )),
            None => v.push(format!(
                "{name}: sample seq {} was never on the wire whole",
                s.raw.seq
            )),
        }
        let want = (f.provenance)(s.raw.seq);
        if s.board_time != want {
            v.push(format!(
                "{name}: sample seq {}: board time {:?}, expected {want:?}",
                s.raw.seq, s.board_time
            ));
        }
    }
    let seqs: Vec<u64> = seen.samples.iter().map(|s| s.raw.seq).collect();
    if seqs != f.expected {
        v.push(format!(
            "{name}: samples {seqs:?} came out, expected {:?}",
            f.expected
        ));
    }

    // The injected problems surfaced, with layer, kind and position; nothing else.
    let mut unmatched: Vec<&ProblemEvent> = problems.iter().collect();
    for &(layer, kind, at) in &f.problems {
        let found = unmatched.iter().position(|p| {
            p.layer == layer
                && p.problem.kind == kind
                && at.is_none_or(|at| p.problem.at.offset == at)
        });
        match found {
            Some(i) => {
                unmatched.remove(i);
            }
            None => v.push(format!(
                "{name}: no {layer} {kind} problem{} among {problems:?}",
                at.map(|a| format!(" at {a}")).unwrap_or_default()
            )),
        }
    }
    for p in unmatched {
        v.push(format!("{name}: unexpected problem {p:?}"));
    }
    // Every problem counted surfaced as an event, and no event was uncounted.
    let stats: Vec<(Layer, DecodeStats)> = src.decode_stats();
    for p in &problems {
        if !stats.iter().any(|(l, _)| *l == p.layer) {
            v.push(format!(
                "{name}: a problem on {} but no such layer in decode_stats",
                p.layer
            ));
        }
    }
    for (layer, st) in &stats {
        for kind in ProblemKind::ALL {
            let events: Vec<&ProblemEvent> = problems
                .iter()
                .filter(|p| p.layer == *layer && p.problem.kind == kind)
                .collect();
            let count: u64 = events.iter().map(|p| p.problem.count).sum();
            let c = st.get(kind);
            if events.len() as u64 != c.events || count != c.count {
                v.push(format!(
                    "{name}: {layer} counted {kind} {}× ({} in all) but {} events ({count} in all) surfaced",
                    c.events,
                    c.count,
                    events.len()
                ));
            }
        }
    }
    if let Err(e) = src.stop() {
        v.push(format!("{name}: stop failed: {e}"));
    }
    match src.next_event(Duration::ZERO) {
        Err(e) if e.kind() == ErrorKind::NotStarted => {}
        other => v.push(format!(
            "{name}: next_event after stop gave {other:?}, not NotStarted"
        )),
    }
    (v, seen)
}

fn assert_contract(f: Fixture) -> Seen {
    let (v, seen) = check(f);
    assert!(v.is_empty(), "{}", v.join("\n"));
    seen
}

// ---------------------------------------------------------------------------
// The wires.

/// Sample `i` of a run from `seq0` at board time `t0_us`, with flag bits from `mask`.
fn sample(seq0: u64, t0_us: u64, i: u64, mask: u16) -> RawSample {
    let k = i as i16;
    RawSample {
        seq: seq0 + i,
        board_time_us: t0_us + PERIOD_US * i,
        counts: [
            k,
            -k,
            4096,
            -4096,
            i16::MAX - k,
            i16::MIN + k,
            0x0123,
            k.wrapping_mul(-7),
        ],
        resolver: (i as u16).wrapping_mul(9001),
        flags: (i as u16).wrapping_mul(0x0135) & mask,
    }
}

fn status() -> BoardStatus {
    BoardStatus {
        fw_major: 1,
        fw_minor: 4,
        fs_hz: FS_HZ,
        state: 1,
        error_count: 0,
    }
}

/// Changes one COBS data byte (not a code byte, never to zero) of a UART
/// packet, so its CRC no longer matches.
fn corrupt_uart_packet(packet: &mut [u8]) {
    let mut codes = Vec::new();
    let mut i = 0;
    while i < packet.len() - 1 {
        codes.push(i);
        i += usize::from(packet[i]).max(1);
    }
    let at = (1..packet.len() - 1)
        .rev()
        .find(|j| !codes.contains(j))
        .unwrap();
    packet[at] = if packet[at] == 0x01 { 0x02 } else { 0x01 };
}

/// The UART over an in-memory link: STATUS, `N` samples across the 16-bit
/// seq and 32-bit board-time wraps, the victim's CRC broken, and half a
/// packet cut off when the board end closes.
fn uart_fixture() -> Fixture {
    let (host, mut board) = MemoryLink::pair_named("memory link host", "memory link board");
    let (seq0, t0) = (65_530, (1u64 << 32) - 10 * PERIOD_US);
    let mut bytes = vec![0x00];
    uart::encode_status(&status(), &mut bytes);
    let mut wire = BTreeMap::new();
    let mut offsets = Vec::new();
    for i in 0..N {
        let s = sample(seq0, t0, i, 0x07FF);
        let mut p = Vec::new();
        uart::encode_sample(&s, &mut p);
        assert_eq!(p.len(), uart::SAMPLE_WIRE_LEN);
        if i == VICTIM {
            corrupt_uart_packet(&mut p);
        } else {
            wire.insert(s.seq, s);
        }
        offsets.push(bytes.len() as u64);
        bytes.extend(p);
    }
    let tail_at = bytes.len() as u64;
    let mut p = Vec::new();
    uart::encode_sample(&sample(seq0, t0, N, 0x07FF), &mut p);
    bytes.extend(&p[..15]);
    let victim = VICTIM as usize;
    Fixture {
        name: "serial over a memory link",
        source: Box::new(SerialSource::from_link(
            Box::new(host),
            SerialConfig::default(),
        )),
        expected: wire.keys().copied().collect(),
        wire,
        problems: vec![
            (Layer::Uart, ProblemKind::CrcMismatch, Some(offsets[victim])),
            (Layer::Uart, ProblemKind::SeqGap, Some(offsets[victim + 1])),
            (Layer::Uart, ProblemKind::Truncated, Some(tail_at)),
        ],
        provenance: |_| Bt::Native,
        ending: Ending::Disconnected,
        after_start: Some(Box::new(move || {
            board.write_all(&bytes, Duration::ZERO).unwrap();
            drop(board);
        })),
    }
}

/// The board's CAN frames: STATUS, a TIME frame every [`TIME_EVERY`]
/// samples, `N` samples across the 8-bit seq wrap, then two frames of one
/// more sample (cut off by the end). The victim's second frame is at
/// `victim` in `frames`, for each backend to corrupt its own way.
struct CanWire {
    frames: Vec<CanFrame>,
    victim: usize,
    wire: BTreeMap<u64, RawSample>,
    expected: Vec<u64>,
}

const CAN_SEQ0: u64 = 240;

fn can_provenance(seq: u64) -> Bt {
    if (seq - CAN_SEQ0).is_multiple_of(TIME_EVERY) {
        Bt::Measured
    } else {
        Bt::Extrapolated
    }
}

fn can_wire(tail: bool) -> CanWire {
    let enc = CanEncoder::new(CanLayout::acc8r().unwrap());
    let t0 = 5_000_000;
    let mut frames = vec![enc.encode_status(&status()).unwrap()];
    let mut wire = BTreeMap::new();
    let mut victim = 0;
    for i in 0..N + u64::from(tail) {
        let s = sample(CAN_SEQ0, t0, i, CAN_FLAGS_MASK);
        if i.is_multiple_of(TIME_EVERY) {
            frames.push(enc.encode_time(s.seq, s.board_time_us));
        }
        let acc = enc.encode_sample(&s).unwrap();
        if i == N {
            frames.extend(&acc[..2]);
            continue;
        }
        if i == VICTIM {
            victim = frames.len() + 1;
        } else {
            wire.insert(s.seq, s);
        }
        frames.extend(acc);
    }
    CanWire {
        frames,
        victim,
        expected: wire.keys().copied().collect(),
        wire,
    }
}

/// The CAN frames on an in-memory bus: the victim with a wrong DLC, an item
/// that is no classic frame before it, the bus closed after the cut-off sample.
fn can_memory_fixture() -> Fixture {
    let (host, mut board) = MemoryFrameLink::pair();
    let w = can_wire(true);
    let unreadable_at = w.victim - 1;
    let frames = w.frames;
    let victim = w.victim;
    Fixture {
        name: "CAN over a memory bus",
        source: Box::new(
            CanBusSource::from_link(Box::new(host), CanBusConfig::new().unwrap()).unwrap(),
        ),
        wire: w.wire,
        expected: w.expected,
        problems: vec![
            (
                Layer::Link,
                ProblemKind::Unsupported,
                Some(unreadable_at as u64),
            ),
            (Layer::Can, ProblemKind::BadDlc, Some(victim as u64)),
            (Layer::Can, ProblemKind::IncompleteSample, None),
            (Layer::Can, ProblemKind::Truncated, None),
        ],
        provenance: can_provenance,
        ending: Ending::Disconnected,
        after_start: Some(Box::new(move || {
            for (i, f) in frames.iter().enumerate() {
                if i == unreadable_at {
                    board.send_unreadable().unwrap();
                }
                let mut f = *f;
                if i == victim {
                    f.len = 7;
                }
                board.send_frame(&f).unwrap();
            }
            drop(board);
        })),
    }
}

/// The CAN frames as a `candump -L` log: the victim's line garbled.
fn candump_fixture(dir: &Path) -> Fixture {
    let w = can_wire(true);
    let mut text = String::new();
    let mut victim_line = 0;
    for (i, f) in w.frames.iter().enumerate() {
        if i == w.victim {
            victim_line = i as u64 + 1;
            text.push_str("(1700000000.000000) can0 12X#this is no frame\n");
            continue;
        }
        let rec = CandumpRecord {
            timestamp_ns: 1_700_000_000_000_000_000 + 1_000_000 * i as u64,
            interface: "can0".into(),
            frame: *f,
            direction: None,
        };
        candump::write_record(&rec, &mut text);
    }
    let path = dir.join("board.log");
    std::fs::write(&path, text).unwrap();
    Fixture {
        name: "candump replay",
        source: Box::new(CandumpReplay::new(&path, CanLayout::acc8r().unwrap(), false).unwrap()),
        wire: w.wire,
        expected: w.expected,
        problems: vec![
            (Layer::Candump, ProblemKind::BadLine, Some(victim_line)),
            (Layer::Can, ProblemKind::IncompleteSample, None),
            (Layer::Can, ProblemKind::Truncated, None),
        ],
        provenance: can_provenance,
        ending: Ending::EndOfStream,
        after_start: None,
    }
}

/// An SLCAN adapter played on the far end of a memory link: it answers
/// `C`, `S8` and `O`, then sends the CAN frames as lines (the victim's with a
/// non-hex digit) and goes away.
fn slcan_fixture() -> Fixture {
    let (host, mut adapter) = MemoryLink::pair_named("memory link host", "memory link adapter");
    let w = can_wire(true);
    // Offsets count from the first byte after `O`: the adapter's CR reply to it.
    let mut lines = Vec::new();
    let mut victim_at = 0;
    for (i, f) in w.frames.iter().enumerate() {
        let mut line = Vec::new();
        slcan::encode_frame(f, None, &mut line).unwrap();
        if i == w.victim {
            victim_at = 1 + lines.len() as u64;
            line[6] = b'G';
        }
        lines.extend(line);
    }
    let thread = std::thread::spawn(move || {
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        let give_up = Instant::now() + Duration::from_secs(10);
        while Instant::now() < give_up {
            let Ok(Some(c)) = adapter.read(&mut buf, Duration::from_millis(20)) else {
                continue;
            };
            got.extend(&buf[..c.len]);
            while let Some(i) = got.iter().position(|&b| b == b'\r') {
                let cmd: Vec<u8> = got.drain(..=i).collect();
                adapter.write_all(b"\r", Duration::ZERO).unwrap();
                if cmd == b"O\r" {
                    adapter.write_all(&lines, Duration::ZERO).unwrap();
                    return;
                }
            }
        }
    });
    let mut config = SlcanConfig::new().unwrap();
    config.reply_timeout = Duration::from_secs(2);
    Fixture {
        name: "SLCAN over a memory link",
        source: Box::new(SlcanSource::from_link(Box::new(host), config).unwrap()),
        wire: w.wire,
        expected: w.expected,
        problems: vec![
            (Layer::Slcan, ProblemKind::BadLine, Some(victim_at)),
            (Layer::Can, ProblemKind::IncompleteSample, None),
            (Layer::Can, ProblemKind::Truncated, None),
        ],
        provenance: can_provenance,
        ending: Ending::Disconnected,
        after_start: Some(Box::new(move || thread.join().unwrap())),
    }
}

/// A recording made here: samples with their recorded board-time provenance,
/// every third recorded without one (an older recording: a CAN source's
/// samples then read as extrapolated).
fn mcap_fixture(dir: &Path) -> Fixture {
    let path = dir.join("run.mcap");
    let mut rec = Recorder::create(&path).unwrap();
    let info = SourceInfo {
        backend: "can".into(),
        spec: "can:vcan0".into(),
        sample_rate_hz: Some(f64::from(FS_HZ)),
        ..SourceInfo::default()
    };
    let mut meta = BTreeMap::new();
    meta.insert(
        "source_info".to_string(),
        serde_json::to_string(&info).unwrap(),
    );
    rec.metadata(META_RUN, meta).unwrap();
    let mut wire = BTreeMap::new();
    for i in 0..N {
        let s = sample(7, 1_000_000, i, 0x07FF);
        let msg = SampleMsg {
            board_time: match i % 3 {
                0 => Some(Bt::Measured),
                1 => Some(Bt::Extrapolated),
                _ => None,
            },
            ..SampleMsg::new(&s, Some(1_700_000_000_000_000_000 + i))
        };
        rec.write_sample(s.board_time_us * 1000, &msg).unwrap();
        wire.insert(s.seq, s);
    }
    rec.finish().unwrap();
    Fixture {
        name: "mcap replay",
        source: Box::new(McapReplay::open(&path, false, false).unwrap()),
        expected: wire.keys().copied().collect(),
        wire,
        problems: Vec::new(),
        provenance: |seq| {
            if (seq - 7).is_multiple_of(3) {
                Bt::Measured
            } else {
                Bt::Extrapolated
            }
        },
        ending: Ending::EndOfStream,
        after_start: None,
    }
}

/// The simulated rig for one second, directly (`MockLink::None`) or through a
/// simulated link and the real transport and decoder (`--mock-link uart|can`):
/// the samples of an identical simulation either way.
fn sim_fixture(link: MockLink) -> Fixture {
    let config = MockConfig {
        seed: 3,
        duration_s: Some(1.0),
        ..MockConfig::new(Scenario::parse("free-swing").unwrap())
    };
    let mut sim = Simulation::new(&config).unwrap();
    let wire: BTreeMap<u64, RawSample> = (0..500)
        .map(|_| {
            let s = sim.next_sample().0;
            (s.seq, s)
        })
        .collect();
    let source = rig::sim_source::open(&config, link, Faults::none()).unwrap();
    Fixture {
        name: match link {
            MockLink::None => "simulated rig",
            MockLink::Uart => "simulated rig over its UART",
            MockLink::Can => "simulated rig over CAN",
            MockLink::Slcan => "simulated rig over SLCAN",
        },
        source,
        expected: wire.keys().copied().collect(),
        wire,
        problems: Vec::new(),
        // On CAN the simulated board sends a TIME frame with every 500th
        // sample (once a second); board time is in every UART sample.
        provenance: match link {
            MockLink::Can | MockLink::Slcan => |seq| {
                if seq % 500 == 0 {
                    Bt::Measured
                } else {
                    Bt::Extrapolated
                }
            },
            _ => |_| Bt::Native,
        },
        ending: Ending::EndOfStream,
        after_start: None,
    }
}

// ---------------------------------------------------------------------------
// Every backend.

#[test]
fn serial_over_a_memory_link_meets_the_contract() {
    let seen = assert_contract(uart_fixture());
    assert!(
        seen.samples.iter().all(|s| s.host_time_ns.is_some()),
        "the link stamps receive times"
    );
    assert!(seen
        .other
        .iter()
        .any(|e| matches!(e, SourceEvent::Status { status, .. } if *status == self::status())));
}

#[test]
fn slcan_over_a_memory_link_meets_the_contract() {
    let seen = assert_contract(slcan_fixture());
    let times = seen
        .other
        .iter()
        .filter(|e| matches!(e, SourceEvent::BoardTime { .. }))
        .count() as u64;
    assert_eq!(
        times,
        N.div_ceil(TIME_EVERY) + 1,
        "every TIME frame is an event"
    );
}

#[test]
fn can_over_a_memory_bus_meets_the_contract() {
    assert_contract(can_memory_fixture());
}

#[test]
fn candump_replay_meets_the_contract() {
    let dir = tempfile::tempdir().unwrap();
    let seen = assert_contract(candump_fixture(dir.path()));
    // Receive times are the log's.
    assert!(seen.samples.iter().all(|s| s
        .host_time_ns
        .is_some_and(|t| t >= 1_700_000_000_000_000_000)));
}

#[test]
fn mcap_replay_meets_the_contract() {
    let dir = tempfile::tempdir().unwrap();
    let seen = assert_contract(mcap_fixture(dir.path()));
    assert_eq!(
        seen.samples[3].host_time_ns,
        Some(1_700_000_000_000_000_003)
    );
}

#[test]
fn the_simulated_rig_meets_the_contract() {
    let seen = assert_contract(sim_fixture(MockLink::None));
    // Board time steps by 1/fs, truth rides along.
    for w in seen.samples.windows(2) {
        assert_eq!(w[1].raw.board_time_us - w[0].raw.board_time_us, PERIOD_US);
    }
    assert!(seen.samples.iter().all(|s| s.truth.is_some()));
}

#[test]
fn the_simulated_rig_over_its_links_meets_the_contract() {
    for link in [MockLink::Uart, MockLink::Can] {
        let seen = assert_contract(sim_fixture(link));
        assert!(seen.samples.iter().all(|s| s.truth.is_some()));
        // Host time is the simulation's true time: 2 ms a sample at 500 Hz.
        for w in seen.samples.windows(2) {
            let (a, b) = (w[0].host_time_ns.unwrap(), w[1].host_time_ns.unwrap());
            assert!(b >= a && b - a <= 2_000_000, "{a} → {b}");
        }
    }
}

/// SocketCAN on `vcan0`, when this kernel has it: the frames from a
/// send-only socket, the victim with a wrong DLC. The interface stays up, so
/// no end is checked.
#[cfg(target_os = "linux")]
#[test]
fn socketcan_on_vcan0_meets_the_contract() {
    use drivers::link::{SocketCanConfig, SocketCanSender};
    let mut sender = match SocketCanSender::open("vcan0", Duration::from_millis(100)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("skipping: {e}");
            return;
        }
    };
    let w = can_wire(false);
    let (frames, victim) = (w.frames, w.victim);
    let source =
        CanBusSource::socketcan(SocketCanConfig::new("vcan0"), CanBusConfig::new().unwrap())
            .unwrap();
    assert_contract(Fixture {
        name: "SocketCAN on vcan0",
        source: Box::new(source),
        wire: w.wire,
        expected: w.expected,
        problems: vec![
            (Layer::Can, ProblemKind::BadDlc, Some(victim as u64)),
            (Layer::Can, ProblemKind::IncompleteSample, None),
        ],
        provenance: can_provenance,
        ending: Ending::Open,
        after_start: Some(Box::new(move || {
            for (i, f) in frames.iter().enumerate() {
                let mut f = *f;
                if i == victim {
                    f.len = 7;
                }
                sender.send_frame(&f).unwrap();
            }
        })),
    });
}

// ---------------------------------------------------------------------------
// The checks can fail.

/// A source that breaks the contract in one way, around a real one.
struct Broken {
    inner: Box<dyn Source>,
    how: Breakage,
    samples: u64,
    last: Option<SourceEvent>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Breakage {
    /// Changes one value of the third sample.
    Fabricate,
    /// Hands the fifth sample out twice.
    Repeat,
    /// Drops every problem event.
    Swallow,
    /// Streams before start (hands out a made-up sample).
    IgnoreStart,
}

impl Source for Broken {
    fn start(&mut self) -> Result<(), SourceError> {
        self.inner.start()
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        if let Some(e) = self.last.take() {
            return Ok(Some(e));
        }
        loop {
            let e = match self.inner.next_event(timeout) {
                Err(e)
                    if e.kind() == ErrorKind::NotStarted && self.how == Breakage::IgnoreStart =>
                {
                    return Ok(Some(SourceEvent::Sample(drivers::SampleEvent {
                        raw: sample(0, 0, 0, 0),
                        host_time_ns: None,
                        board_time: Bt::Native,
                        truth: None,
                    })))
                }
                other => other?,
            };
            match (self.how, e) {
                (Breakage::Swallow, Some(SourceEvent::Problem(_))) => continue,
                (how, Some(SourceEvent::Sample(mut s))) => {
                    self.samples += 1;
                    if how == Breakage::Fabricate && self.samples == 3 {
                        s.raw.counts[2] += 1;
                    }
                    if how == Breakage::Repeat && self.samples == 5 {
                        self.last = Some(SourceEvent::Sample(s));
                    }
                    return Ok(Some(SourceEvent::Sample(s)));
                }
                (_, e) => return Ok(e),
            }
        }
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.inner.stop()
    }

    fn info(&self) -> SourceInfo {
        self.inner.info()
    }

    fn decode_stats(&self) -> Vec<(Layer, DecodeStats)> {
        self.inner.decode_stats()
    }

    fn can_tap(&mut self) -> Option<&mut dyn CanTap> {
        self.inner.can_tap()
    }

    fn control(&mut self) -> Option<&mut dyn Control> {
        self.inner.control()
    }
}

fn broken(mut f: Fixture, how: Breakage) -> Vec<String> {
    f.source = Box::new(Broken {
        inner: f.source,
        how,
        samples: 0,
        last: None,
    });
    check(f).0
}

#[test]
fn a_fabricating_source_fails_the_suite() {
    let v = broken(uart_fixture(), Breakage::Fabricate);
    assert!(
        v.iter().any(|m| m.contains("is not the one on the wire")),
        "{v:?}"
    );
}

#[test]
fn a_repeated_sample_fails_the_suite() {
    let v = broken(sim_fixture(MockLink::None), Breakage::Repeat);
    assert!(
        v.iter().any(|m| m.contains("not strictly increasing")),
        "{v:?}"
    );
}

#[test]
fn a_source_swallowing_problems_fails_the_suite() {
    let dir = tempfile::tempdir().unwrap();
    let v = broken(candump_fixture(dir.path()), Breakage::Swallow);
    assert!(
        v.iter()
            .any(|m| m.contains("no candump bad_line problem at")),
        "{v:?}"
    );
    assert!(v.iter().any(|m| m.contains("surfaced")), "{v:?}");
}

#[test]
fn a_source_streaming_before_start_fails_the_suite() {
    let v = broken(sim_fixture(MockLink::None), Breakage::IgnoreStart);
    assert!(v.iter().any(|m| m.contains("before start")), "{v:?}");
}
