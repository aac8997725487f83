//! The wire against the real decoders of `acc8r_proto`: clean runs, each
//! fault on each link, host commands, the pull API.

use super::*;
use crate::Scenario;
use acc8r_proto::can::{BoardTimeSource, CanDecoder, CanEvent, CanLayout};
use acc8r_proto::frame::FrameKind;
use acc8r_proto::slcan::{self, SlcanEvent};
use acc8r_proto::stats::ProblemKind::{self, *};
use acc8r_proto::uart::{self, UartEvent};
use acc8r_proto::Command;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

const LINKS: [Link; 3] = [Link::Uart, Link::Slcan, Link::Can];

fn config() -> MockConfig {
    MockConfig::new(Scenario::parse("free-swing").unwrap())
}

fn seeded(seed: u64) -> MockConfig {
    MockConfig { seed, ..config() }
}

fn clean_samples(config: &MockConfig, n: usize) -> Vec<RawSample> {
    let mut sim = Simulation::new(config).unwrap();
    (0..n).map(|_| sim.next_sample().0).collect()
}

fn faults(f: impl FnOnce(&mut Faults)) -> Faults {
    let mut faults = Faults::none();
    f(&mut faults);
    faults
}

/// Every fault at once.
fn all_faults(p: f64) -> Faults {
    Faults {
        corrupt_byte_prob: p / 10.0,
        drop_frame_prob: p,
        reorder_frames: true,
        truncate_prob: p,
        garbage_prob: 2.5 * p,
        disconnect_after_s: None,
    }
}

/// A frame a host might send (a MOTOR_CMD-like identifier).
fn host_frame() -> CanFrame {
    CanFrame::new(0x130, &[1, 0, 0, 0, 0, 0]).unwrap()
}

fn uart_command(command: Command) -> Vec<u8> {
    let mut bytes = Vec::new();
    uart::encode_command(&command, &mut bytes);
    bytes
}

/// A board on `link` that streams: on SLCAN, the host has opened the adapter
/// (its replies are checked and not part of the stream).
fn wire(config: &MockConfig, link: Link) -> BoardWire {
    let mut wire = BoardWire::new(config, link, Faults::none()).unwrap();
    if link == Link::Slcan {
        let mut replies = Vec::new();
        wire.receive(b"C\rS8\rO\r", &mut replies);
        assert_eq!(replies, b"\r\r\r");
    }
    wire
}

/// What a run of pulls gave.
#[derive(Debug, Default)]
struct Run {
    bytes: Vec<u8>,
    frames: Vec<CanFrame>,
    ticks: Vec<Tick>,
}

impl Run {
    /// Up to `n` more ticks through [`BoardWire::pull`].
    fn pull(&mut self, wire: &mut BoardWire, n: usize) {
        for _ in 0..n {
            let Some(out) = wire.pull() else { return };
            self.bytes.extend_from_slice(out.data.bytes());
            self.frames.extend_from_slice(out.data.frames());
            self.ticks.push(out.tick);
        }
    }

    fn samples(&self) -> Vec<RawSample> {
        self.ticks.iter().map(|t| t.sample).collect()
    }
}

/// Runs 5 clean samples, `n` with `faults`, then 5 clean ones again (so
/// every loss lies between two good samples and shows as a gap).
fn run(wire: &mut BoardWire, faults: Faults, n: usize) -> Run {
    let mut run = Run::default();
    for (f, n) in [(Faults::none(), 5), (faults, n), (Faults::none(), 5)] {
        wire.set_faults(f).unwrap();
        run.pull(wire, n);
    }
    run
}

/// What the proto decoders made of a stream.
#[derive(Debug, Default)]
struct Decoded {
    samples: Vec<RawSample>,
    /// Each STATUS with the number of samples decoded before it.
    statuses: Vec<(usize, BoardStatus)>,
    times: Vec<(u64, u64)>,
    time_sources: Vec<BoardTimeSource>,
    replies: Vec<String>,
    uart: Option<DecodeStats>,
    slcan: Option<DecodeStats>,
    can: Option<DecodeStats>,
}

impl Decoded {
    fn stats(&self) -> impl Iterator<Item = &DecodeStats> {
        [&self.uart, &self.slcan, &self.can].into_iter().flatten()
    }

    /// Problem occurrences of these kinds, all decoders together.
    fn events(&self, kinds: &[ProblemKind]) -> u64 {
        self.stats()
            .map(|s| kinds.iter().map(|&k| s.get(k).events).sum::<u64>())
            .sum()
    }

    /// Problem occurrences of every kind, all decoders together.
    fn total_events(&self) -> u64 {
        self.stats().map(DecodeStats::total_events).sum()
    }

    /// Samples the sample decoder (UART or CAN) counted as lost.
    fn lost(&self) -> u64 {
        self.uart
            .as_ref()
            .or(self.can.as_ref())
            .map_or(0, DecodeStats::lost_samples)
    }

    fn all_clean(&self) -> bool {
        self.stats().all(DecodeStats::is_clean)
    }

    /// How many samples came before each STATUS.
    fn status_positions(&self) -> Vec<usize> {
        self.statuses.iter().map(|(i, _)| *i).collect()
    }
}

fn decode_uart(bytes: &[u8]) -> Decoded {
    let (events, stats) = uart::decode_all(bytes);
    let mut d = Decoded::default();
    for e in events {
        match e {
            UartEvent::Sample(s) => d.samples.push(s),
            UartEvent::Status(s) => d.statuses.push((d.samples.len(), s)),
            _ => {}
        }
    }
    d.uart = Some(stats);
    d
}

/// Frames through proto's CAN decoder into `d`.
fn decode_frames<'a>(frames: impl IntoIterator<Item = &'a CanFrame>, d: &mut Decoded) {
    let mut can = CanDecoder::with_defaults(CanLayout::acc8r().unwrap());
    let mut got = Vec::new();
    for f in frames {
        can.push_with(f, None, &mut |e| got.push(e));
    }
    can.finish_with(&mut |e| got.push(e));
    for e in got {
        match e {
            CanEvent::Sample(s) => {
                d.samples.push(s.raw);
                d.time_sources.push(s.board_time);
            }
            CanEvent::Status(s) => d.statuses.push((d.samples.len(), s)),
            CanEvent::BoardTime {
                seq, board_time_us, ..
            } => d.times.push((seq, board_time_us)),
            _ => {}
        }
    }
    d.can = Some(*can.stats());
}

/// SLCAN lines through proto's SLCAN decoder, frames through its CAN decoder.
fn decode_slcan(bytes: &[u8]) -> Decoded {
    let (events, slcan_stats) = slcan::decode_all(bytes);
    let mut d = Decoded::default();
    let mut frames = Vec::new();
    for e in events {
        match e {
            SlcanEvent::Frame { frame, .. } => frames.push(frame),
            SlcanEvent::Reply(r) => d.replies.push(r.as_str().to_owned()),
            _ => {}
        }
    }
    decode_frames(&frames, &mut d);
    d.slcan = Some(slcan_stats);
    d
}

fn decode(link: Link, run: &Run) -> Decoded {
    match link {
        Link::Uart => decode_uart(&run.bytes),
        Link::Slcan => decode_slcan(&run.bytes),
        Link::Can => {
            let mut d = Decoded::default();
            decode_frames(&run.frames, &mut d);
            d
        }
    }
}

/// The frames an SLCAN byte stream carries.
fn slcan_frames(bytes: &[u8]) -> Vec<CanFrame> {
    slcan::decode_all(bytes)
        .0
        .into_iter()
        .filter_map(|e| match e {
            SlcanEvent::Frame { frame, .. } => Some(frame),
            _ => None,
        })
        .collect()
}

/// Every decoded sample equals the board's sample with its `seq` and was
/// sent undamaged; none comes twice. Returns them by seq.
fn check_no_wrong_sample(d: &Decoded, ticks: &[Tick]) -> BTreeMap<u64, RawSample> {
    let by_seq: BTreeMap<u64, &Tick> = ticks.iter().map(|t| (t.sample.seq, t)).collect();
    let mut got = BTreeMap::new();
    for s in &d.samples {
        let t = by_seq
            .get(&s.seq)
            .unwrap_or_else(|| panic!("seq {} never taken", s.seq));
        assert_eq!(*s, t.sample, "wrong sample");
        assert!(
            t.sent && !t.damaged,
            "seq {}: a damaged sample got through",
            s.seq
        );
        assert!(got.insert(s.seq, *s).is_none(), "seq {} twice", s.seq);
    }
    got
}

/// A run with faults, decoded and checked for wrong samples.
struct Faulty {
    wire: BoardWire,
    run: Run,
    d: Decoded,
    got: BTreeMap<u64, RawSample>,
    f: FaultCounters,
}

/// [`run`] on a fresh board on `link`, decoded and checked.
fn faulty(config: &MockConfig, link: Link, faults: Faults, n: usize) -> Faulty {
    let mut wire = wire(config, link);
    let run = run(&mut wire, faults, n);
    let d = decode(link, &run);
    let got = check_no_wrong_sample(&d, &run.ticks);
    let f = wire.stats().faults;
    Faulty {
        wire,
        run,
        d,
        got,
        f,
    }
}

impl Faulty {
    /// The samples lost are exactly those a fault hit, and the decoder
    /// counted each of them.
    fn assert_lost_are_damaged(&self) {
        assert_eq!(self.d.lost(), self.f.damaged_samples, "{:?}", self.d);
        let taken = self.run.ticks.len() as u64;
        assert_eq!(self.got.len() as u64 + self.f.damaged_samples, taken);
    }
}

/// A clean run of 1250 samples on `link`, checked against the simulation.
fn clean_run(link: Link) -> (BoardWire, Run) {
    let config = config();
    let mut wire = wire(&config, link);
    let run = run(&mut wire, Faults::none(), 1240);
    let expected = clean_samples(&config, 1250);
    let d = decode(link, &run);
    assert!(d.all_clean(), "{link}: {d:?}");
    assert_eq!(d.samples, expected, "{link}");
    assert_eq!(run.samples(), expected, "{link}");
    assert!(run.ticks.iter().all(|t| t.sent && !t.damaged), "{link}");
    // STATUS before samples 0, 500 and 1000, at 500 Hz.
    assert_eq!(d.status_positions(), [0, 500, 1000], "{link}");
    assert!(d.statuses.iter().all(|(_, s)| *s == wire.status()));
    let s = wire.stats();
    assert_eq!((s.samples, s.samples_sent, s.status_sent), (1250, 1250, 3));
    assert_eq!(s.faults, FaultCounters::default());
    if link == Link::Uart {
        assert_eq!(s.time_sent, 0);
    } else {
        // TIME with each STATUS; the samples between are extrapolated.
        assert_eq!(s.time_sent, 3);
        assert_eq!(d.times, [(0, 0), (500, 1_000_000), (1000, 2_000_000)]);
        assert_eq!(d.time_sources[0], BoardTimeSource::Measured);
        assert_eq!(d.time_sources[1], BoardTimeSource::Extrapolated);
        assert_eq!(d.time_sources[500], BoardTimeSource::Measured);
    }
    (wire, run)
}

#[test]
fn uart_bytes_decode_to_the_simulation_samples() {
    let (wire, run) = clean_run(Link::Uart);
    assert_eq!((wire.status().fs_hz, wire.status().state), (500, 1));
    // One idle delimiter, then 31 bytes per SAMPLE and 11 per STATUS.
    assert_eq!(run.bytes.len(), 1 + 1250 * 31 + 3 * 11);
    assert_eq!(run.bytes[0], 0);
    assert_eq!(wire.stats().bytes, run.bytes.len() as u64);
    assert_eq!(wire.next_board_time_us(), 2_500_000);
}

#[test]
fn slcan_lines_decode_to_the_simulation_samples() {
    let (wire, run) = clean_run(Link::Slcan);
    let bytes = &run.bytes;
    assert!(
        bytes.starts_with(b"\rt12F"),
        "STATUS first: {:?}",
        &bytes[..8]
    );
    let lines: Vec<&[u8]> = bytes[1..].split(|&b| b == b'\r').take(5).collect();
    // STATUS: fw 1.0, 500 Hz = F4 01, running, no errors.
    assert_eq!(lines[0], b"t12F80100F40101000000");
    // TIME of sample 0: board time 0.
    assert_eq!(
        lines[1],
        b"t1238"
            .iter()
            .chain(&[b'0'; 16])
            .copied()
            .collect::<Vec<_>>()
    );
    let ids: Vec<&[u8]> = lines[2..].iter().map(|l| &l[..5]).collect();
    assert_eq!(ids, [b"t1208", b"t1218", b"t1228"]);
    assert!(lines.iter().all(|l| l.len() == 21));
    assert_eq!(wire.stats().commands, 3);
}

#[test]
fn can_frames_decode_to_the_simulation_samples() {
    assert!(
        wire(&config(), Link::Can).is_streaming(),
        "CAN streams from power-up"
    );
    let (wire, run) = clean_run(Link::Can);
    let frames = &run.frames;
    // STATUS, TIME, then ACC_A/B/C, all standard 8-byte data frames.
    let ids: Vec<u32> = frames[..5].iter().map(|f| f.id).collect();
    assert_eq!(ids, [0x12F, 0x123, 0x120, 0x121, 0x122]);
    assert!(frames
        .iter()
        .all(|f| f.is_valid() && !f.extended && f.kind == FrameKind::Data && f.len == 8));
    assert_eq!(frames.len(), 3 * 1250 + 2 * 3);
    let s = wire.stats();
    assert_eq!((s.frames, s.bytes), (frames.len() as u64, 0));
    // Exactly the frames the SLCAN lines carry.
    let (_, slcan) = clean_run(Link::Slcan);
    assert_eq!(slcan_frames(&slcan.bytes), *frames);
}

#[test]
fn asking_for_the_other_kind_of_output_sends_nothing() {
    let mut wire = wire(&config(), Link::Can);
    let mut bytes = Vec::new();
    let tick = wire.next_sample(&mut bytes).unwrap();
    assert!(!tick.sent && bytes.is_empty());
    wire.receive(b"O\r\x00\x01", &mut bytes);
    assert!(bytes.is_empty(), "the board takes no host bytes on CAN");
    let mut frames = Vec::new();
    assert!(wire.next_frames(&mut frames).unwrap().sent);
    assert_eq!(frames.len(), 3, "no heartbeat is due at sample 1");
    let s = wire.stats();
    assert_eq!((s.samples, s.samples_sent, s.commands), (2, 1, 0));
    let mut uart = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
    assert!(!uart.next_frames(&mut frames).unwrap().sent);
    assert_eq!(frames.len(), 3);
    assert_eq!(uart.stats().frames, 0);
}

#[test]
fn drops_show_as_lost_samples() {
    let config = config();
    for (link, p, at_least) in [
        (Link::Uart, 0.02, 30),
        (Link::Slcan, 0.01, 50),
        (Link::Can, 0.01, 50),
    ] {
        let drop = faults(|f| f.drop_frame_prob = p);
        let t = faulty(&config, link, drop, 3000);
        assert!(t.f.dropped_frames > at_least, "{link}: {:?}", t.f);
        t.assert_lost_are_damaged();
        match link {
            Link::Uart => {
                let stats = t.d.uart.unwrap();
                assert_eq!(stats.count(SeqGap), t.f.damaged_samples);
                // A dropped STATUS costs no sample.
                let statuses_dropped = t.f.dropped_frames - t.f.damaged_samples;
                assert_eq!(t.d.statuses.len() as u64, 7 - statuses_dropped);
            }
            Link::Slcan => assert!(t.d.slcan.unwrap().is_clean()),
            Link::Can => {
                // The same draws as the SLCAN link: the same frames are left out.
                let slcan = faulty(&config, Link::Slcan, drop, 3000);
                assert_eq!(slcan_frames(&slcan.run.bytes), t.run.frames);
                assert_eq!(slcan.f, t.f);
            }
        }
    }
}

#[test]
fn truncation_is_counted() {
    for (link, p, at_least, kinds) in [
        (
            Link::Uart,
            0.02,
            30,
            &[CobsError, Truncated, CrcMismatch, BadLength][..],
        ),
        (Link::Slcan, 0.01, 50, &[BadLine, BadLength]),
        // A truncated CAN frame is a bad DLC.
        (Link::Can, 0.01, 50, &[BadDlc]),
    ] {
        let t = faulty(&config(), link, faults(|f| f.truncate_prob = p), 3000);
        assert!(t.f.truncated_frames > at_least, "{link}: {:?}", t.f);
        assert_eq!(t.d.events(kinds), t.f.truncated_frames, "{link}: {:?}", t.d);
        t.assert_lost_are_damaged();
        if link == Link::Can {
            assert!(t.run.frames.iter().all(|f| (1..=8).contains(&f.len)));
        }
    }
}

#[test]
fn garbage_is_counted_and_costs_no_sample() {
    for (link, kinds) in [
        (Link::Uart, &[CobsError, Truncated, CrcMismatch][..]),
        (Link::Slcan, &[BadLine]),
        // Unknown identifiers on CAN: one problem per garbage frame.
        (Link::Can, &[UnknownId]),
    ] {
        let t = faulty(&config(), link, faults(|f| f.garbage_prob = 0.05), 3000);
        let f = t.f;
        assert!(f.garbage_bursts > 100, "{link}: {f:?}");
        let problems = if link == Link::Can {
            assert!((f.garbage_bursts..=4 * f.garbage_bursts).contains(&f.garbage_frames));
            f.garbage_frames
        } else {
            f.garbage_bursts
        };
        assert_eq!(t.d.events(kinds), problems, "{link}: {:?}", t.d);
        assert_eq!(t.d.total_events(), problems, "{link}: {:?}", t.d);
        assert_eq!(t.d.samples.len(), 3010);
        match link {
            Link::Uart => {}
            Link::Slcan => {
                assert!(t.d.can.unwrap().is_clean());
                assert!(t.d.replies.is_empty());
            }
            Link::Can => {
                let frames = &t.run.frames;
                assert!(frames.iter().any(|f| f.extended) && frames.iter().all(CanFrame::is_valid));
                assert_eq!(
                    t.wire.stats().frames,
                    frames.len() as u64,
                    "garbage frames count as frames sent"
                );
            }
        }
    }
}

#[test]
fn byte_corruption_is_caught() {
    for (link, n, kinds) in [
        (
            Link::Uart,
            5000,
            &[CobsError, Truncated, CrcMismatch, Oversize, BadLength][..],
        ),
        (Link::Slcan, 3000, &[BadLine, BadLength, BadDlc, Oversize]),
    ] {
        let t = faulty(&config(), link, faults(|f| f.corrupt_byte_prob = 5e-4), n);
        let (f, d) = (t.f, &t.d);
        assert!(f.corrupted_frames > 30, "{link}: {f:?}");
        // A corrupted SLCAN line can also read as an adapter reply.
        let seen = d.events(kinds) + d.replies.len() as u64;
        assert!(seen >= f.corrupted_frames / 2, "{link}: {seen} for {f:?}");
        // Every loss is counted; a lost delimiter can take the next frame along.
        assert_eq!(t.got.len() as u64 + d.lost(), n as u64 + 10);
        assert!(d.lost() >= f.damaged_samples, "{link}: {f:?} {d:?}");
        assert!(d.lost() <= 2 * f.corrupted_frames, "{link}: {f:?} {d:?}");
    }
}

#[test]
fn can_corruption_flips_bits_and_breaks_the_dlc() {
    let config = config();
    let corrupt = faults(|f| f.corrupt_byte_prob = 2e-3);
    let t = faulty(&config, Link::Can, corrupt, 3000);
    let f = t.f;
    assert!(f.corrupted_frames > 50, "{f:?}");
    assert!(f.corrupted_bytes >= f.corrupted_frames);
    let stats = t.d.can.unwrap();
    assert_eq!(stats.get(BadDlc).events, f.corrupted_frames, "{stats}");
    assert_eq!(
        stats.total_events(),
        f.corrupted_frames + stats.get(IncompleteSample).events + stats.get(SeqGap).events,
        "{stats}"
    );
    t.assert_lost_are_damaged();
    // Frame by frame against a clean run: each bad frame has flipped bits
    // or lost bytes, and a wrong DLC.
    let clean = faulty(&config, Link::Can, Faults::none(), 3000).run.frames;
    assert_eq!(clean.len(), t.run.frames.len());
    let bad: Vec<(&CanFrame, &CanFrame)> = clean
        .iter()
        .zip(&t.run.frames)
        .filter(|(c, f)| c != f)
        .collect();
    assert_eq!(bad.len() as u64, f.corrupted_frames);
    for (c, f) in bad {
        assert_eq!((f.id, f.extended, f.kind), (c.id, c.extended, c.kind));
        assert_ne!(f.len, c.len);
        assert!(f.is_valid());
        assert!(f.data[usize::from(f.len)..].iter().all(|&b| b == 0));
    }
}

#[test]
fn reordering_is_legal_and_costs_nothing() {
    let config = config();
    let reorder = faults(|f| f.reorder_frames = true);
    let slcan = faulty(&config, Link::Slcan, reorder, 1000);
    assert!(slcan.d.all_clean(), "{:?}", slcan.d);
    assert_eq!(slcan.d.samples, clean_samples(&config, 1010));
    // 5 of the 6 orders move something.
    let n = slcan.f.reordered_samples;
    assert!((760..=900).contains(&n), "{n}");
    // CAN: the same orders.
    let can = faulty(&config, Link::Can, reorder, 1000);
    assert!(can.d.all_clean(), "{:?}", can.d);
    assert_eq!(can.d.samples, clean_samples(&config, 1010));
    assert_eq!(slcan_frames(&slcan.run.bytes), can.run.frames);
    assert_eq!(can.f.reordered_samples, n);
    // The UART has nothing to reorder.
    let uart = faulty(&config, Link::Uart, reorder, 100);
    assert_eq!(uart.f.reordered_samples, 0);
}

#[test]
fn all_faults_together_never_yield_a_wrong_sample() {
    for seed in 0..3 {
        let config = seeded(seed);
        for (link, at_least) in [(Link::Uart, 3000), (Link::Slcan, 2500), (Link::Can, 3000)] {
            let t = faulty(&config, link, all_faults(0.02), 4000);
            assert_eq!(t.got.len() as u64 + t.d.lost(), 4010, "{link}");
            assert!(t.got.len() > at_least, "{link}: {}", t.got.len());
            if link == Link::Can {
                assert_eq!(t.d.lost(), t.f.damaged_samples, "{:?}", t.d.can);
                // Reproducible.
                let again = faulty(&config, link, all_faults(0.02), 4000);
                assert_eq!(again.run.frames, t.run.frames);
            }
        }
    }
}

#[test]
fn same_seed_and_faults_give_the_same_output() {
    let all = Faults {
        garbage_prob: 0.01,
        ..all_faults(0.01)
    };
    for link in LINKS {
        let pulled = |seed: u64| {
            let mut wire = BoardWire::new(&seeded(seed), link, all).unwrap();
            wire.set_channel_open(true);
            let mut run = Run::default();
            run.pull(&mut wire, 600);
            (run, *wire.stats())
        };
        let (a, sa) = pulled(7);
        let (b, sb) = pulled(7);
        assert_eq!((&a.bytes, &a.frames), (&b.bytes, &b.frames), "{link}");
        assert_eq!(a.ticks, b.ticks);
        assert_eq!(sa, sb);
        assert!(sa.faults.corrupted_bytes > 0 && sa.faults.garbage_bursts > 0);
        let (c, _) = pulled(8);
        assert_ne!((&a.bytes, &a.frames), (&c.bytes, &c.frames), "{link}");
    }
}

#[test]
fn pull_gives_what_next_sample_and_next_frames_give() {
    for link in LINKS {
        let mut pulled = BoardWire::new(&seeded(3), link, all_faults(0.02)).unwrap();
        let mut pushed = pulled.clone();
        let mut run = Run::default();
        let mut bytes = Vec::new();
        let mut frames = Vec::new();
        let mut ticks = Vec::new();
        for (i, host) in [
            &b"C\rS8\rZ1\rO\r"[..],
            &uart_command(Command::Stop),
            b"C\rt1230\r",
            &uart_command(Command::Start),
            b"O\rV\r",
            &uart_command(Command::SetRate { fs_hz: 1000 }),
        ]
        .into_iter()
        .enumerate()
        {
            pulled.push_host(WireData::Bytes(host));
            pulled.push_host(WireData::Frames(&[host_frame()]));
            run.pull(&mut pulled, 300);
            pushed.receive(host, &mut bytes);
            for _ in 0..300 {
                let tick = match link {
                    Link::Can => pushed.next_frames(&mut frames),
                    _ => pushed.next_sample(&mut bytes),
                };
                ticks.extend(tick);
            }
            assert_eq!(run.ticks, ticks, "{link}, step {i}");
        }
        assert_eq!((run.bytes, run.frames), (bytes, frames), "{link}");
        assert_eq!(pulled.stats(), pushed.stats());
        assert!(pulled.stats().faults.damaged_samples > 0);
    }
}

#[test]
fn replies_to_the_host_come_first_in_the_next_pull() {
    let mut wire = BoardWire::new(&config(), Link::Slcan, Faults::none()).unwrap();
    // Closed after power-up: samples are taken, nothing is sent.
    let out = wire.pull().unwrap();
    assert!(!out.tick.sent && out.data.is_empty());
    wire.push_host(WireData::Bytes(b"C\rS8\r"));
    wire.push_host(WireData::Bytes(b"O\r"));
    let out = wire.pull().unwrap();
    assert!(out.tick.sent);
    let bytes = out.data.bytes();
    // Three acknowledgements, the stream's opening CR, then ACC_A of sample 1.
    assert!(bytes.starts_with(b"\r\r\r\rt120"), "{bytes:?}");
    assert_eq!(slcan_frames(bytes).len(), 3);
    // Delivered once.
    let out = wire.pull().unwrap();
    assert!(out.data.bytes().starts_with(b"t120"));
    assert_eq!(wire.stats().commands, 3);
    // A refusal with no tick of its own yet: BELL, then the stream.
    wire.push_host(WireData::Bytes(b"X\r"));
    assert_eq!(wire.pull().unwrap().data.bytes()[0], SLCAN_BELL);
    // CAN takes neither bytes nor frames from the host.
    let mut can = BoardWire::new(&config(), Link::Can, Faults::none()).unwrap();
    can.push_host(WireData::Bytes(b"O\r"));
    can.push_host(WireData::Frames(&[host_frame()]));
    let out = can.pull().unwrap();
    assert_eq!(out.data.frames().len(), 5);
    assert!(out.data.bytes().is_empty());
    assert_eq!(can.stats().commands + can.stats().ignored_packets, 0);
}

#[test]
fn stop_halts_and_start_resumes_with_seq_running_on() {
    let config = config();
    let mut wire = wire(&config, Link::Uart);
    let mut bytes = Vec::new();
    let mut ticks = Vec::new();
    for _ in 0..600 {
        ticks.extend(wire.next_sample(&mut bytes));
    }
    let mut none = Vec::new();
    wire.receive(&uart_command(Command::Stop), &mut none);
    assert!(!wire.is_streaming());
    let before = bytes.len();
    for _ in 0..700 {
        ticks.extend(wire.next_sample(&mut bytes));
    }
    assert_eq!(
        bytes.len(),
        before,
        "nothing at all while stopped, STATUS included"
    );
    // Fed byte by byte: the same.
    for b in &uart_command(Command::Start) {
        wire.receive(std::slice::from_ref(b), &mut none);
    }
    assert!(wire.is_streaming() && none.is_empty());
    for _ in 0..700 {
        ticks.extend(wire.next_sample(&mut bytes));
    }
    let d = decode_uart(&bytes);
    let got = check_no_wrong_sample(&d, &ticks);
    let unsent = ticks.iter().filter(|t| !t.sent).count() as u64;
    assert_eq!(unsent, 700);
    assert_eq!(got.len(), 1300);
    let stats = d.uart.unwrap();
    assert_eq!(stats.count(SeqGap), unsent);
    assert_eq!(stats.get(SeqGap).events, 1);
    assert_eq!(stats.total_events(), 1, "{stats}");
    // The clock ran on: sample 1300 at 2.6 s, the same as a board never stopped.
    assert_eq!(got[&1300].board_time_us, 2_600_000);
    assert_eq!(got[&1300], clean_samples(&config, 1301)[1300]);
    // STATUS at 0 and 1 s, then 3 s (2 s fell in the stop).
    assert_eq!(d.status_positions(), [0, 500, 800]);
    assert_eq!(wire.stats().commands, 2);
}

#[test]
fn set_rate_changes_the_sample_spacing_at_the_next_sample() {
    let config = config();
    let mut wire = wire(&config, Link::Uart);
    let mut run = Run::default();
    run.pull(&mut wire, 300);
    let mut cmd = uart_command(Command::SetRate { fs_hz: 1000 });
    cmd.extend(uart_command(Command::SetRate { fs_hz: 50 })); // refused
    wire.push_host(WireData::Bytes(&cmd));
    assert_eq!(wire.fs_hz(), 500, "not before the next sample");
    assert_eq!(wire.next_board_time_us(), 598_000 + 1000);
    run.pull(&mut wire, 1500);
    assert_eq!(wire.fs_hz(), 1000);
    let ticks = &run.ticks;
    let times: Vec<u64> = ticks.iter().map(|t| t.sample.board_time_us).collect();
    assert!(times[..300].windows(2).all(|w| w[1] - w[0] == 2000));
    assert!(times[299..].windows(2).all(|w| w[1] - w[0] == 1000));
    assert_eq!(times[300], 599_000);
    assert!(ticks
        .iter()
        .enumerate()
        .all(|(i, t)| t.sample.seq == i as u64));
    // The motion carries on: the sample at 0.599 s is the one a 1000 Hz
    // board (same seed) takes at that instant, and so is its true time.
    let fast = clean_samples(
        &MockConfig {
            fs_hz: 1000.0,
            ..config.clone()
        },
        700,
    );
    assert_eq!(ticks[300].sample.counts, fast[599].counts);
    assert_eq!(ticks[300].sample.resolver, fast[599].resolver);
    assert_eq!(ticks[299].true_time_s, 299.0 / 500.0);
    assert_eq!(ticks[300].true_time_s, 599.0 / 1000.0);
    let d = decode_uart(&run.bytes);
    check_no_wrong_sample(&d, ticks);
    assert!(d.all_clean(), "{:?}", d.uart);
    assert_eq!(d.samples.len(), 1800);
    // STATUS: 500 Hz at 0 s, 1000 Hz from 1 s on, with the refusal counted.
    let st: Vec<(usize, u16, u8)> = d
        .statuses
        .iter()
        .map(|(i, s)| (*i, s.fs_hz, s.error_count))
        .collect();
    assert_eq!(
        st,
        [(0, 500, 0), (300 + 401, 1000, 1), (300 + 1401, 1000, 1)]
    );
    let s = wire.stats();
    assert_eq!((s.commands, s.rejected_commands, s.rate_changes), (1, 1, 1));
    // The rate in force again: nothing to do.
    wire.push_host(WireData::Bytes(&uart_command(Command::SetRate {
        fs_hz: 1000,
    })));
    wire.pull();
    assert_eq!(wire.stats().rate_changes, 1);
}

#[test]
fn set_rate_before_the_first_sample() {
    let config = config();
    let mut wire = wire(&config, Link::Uart);
    wire.receive(
        &uart_command(Command::SetRate { fs_hz: 200 }),
        &mut Vec::new(),
    );
    assert_eq!(wire.next_board_time_us(), 0);
    let mut run = Run::default();
    run.pull(&mut wire, 400);
    let slow = clean_samples(
        &MockConfig {
            fs_hz: 200.0,
            ..config
        },
        400,
    );
    assert_eq!(run.samples(), slow);
    let d = decode_uart(&run.bytes);
    assert_eq!(d.samples, slow);
    assert_eq!(d.statuses[0].1.fs_hz, 200);
}

#[test]
fn disconnect_ends_the_stream() {
    let gone = faults(|f| f.disconnect_after_s = Some(1.5));
    for link in LINKS {
        let mut wire = BoardWire::new(&config(), link, gone).unwrap();
        wire.set_channel_open(true);
        let mut run = Run::default();
        run.pull(&mut wire, 2000);
        assert_eq!(run.ticks.len(), 750, "{link}");
        assert!(wire.is_disconnected());
        assert!(wire.pull().is_none());
        let (mut bytes, mut frames) = (Vec::new(), Vec::new());
        assert!(wire.next_sample(&mut bytes).is_none());
        assert!(wire.next_frames(&mut frames).is_none());
        assert!(bytes.is_empty() && frames.is_empty());
        // Input is ignored once gone.
        wire.receive(&uart_command(Command::Stop), &mut bytes);
        wire.receive(b"C\r", &mut bytes);
        assert!(bytes.is_empty());
        assert!(wire.is_streaming() && wire.is_channel_open());
        assert_eq!(decode(link, &run).samples.len(), 750);
        if link == Link::Can {
            assert_eq!(run.frames.len(), 3 * 750 + 2 * 2);
        }
    }
}

#[test]
fn slcan_adapter_commands() {
    let config = config();
    let mut wire = BoardWire::new(&config, Link::Slcan, Faults::none()).unwrap();
    let mut out = Vec::new();
    // Closed after power-up: samples are taken, nothing is sent.
    for _ in 0..10 {
        assert!(!wire.next_sample(&mut out).unwrap().sent);
    }
    assert!(out.is_empty());
    let ask = |wire: &mut BoardWire, cmd: &[u8]| {
        let mut out = Vec::new();
        wire.receive(cmd, &mut out);
        out
    };
    assert_eq!(ask(&mut wire, b"\r\r"), b"\r\r");
    assert_eq!(ask(&mut wire, b"V\r"), b"V1010\r");
    assert_eq!(ask(&mut wire, b"N\r"), b"NA8R0\r");
    assert_eq!(ask(&mut wire, b"F\r"), [SLCAN_BELL], "closed");
    assert_eq!(ask(&mut wire, b"X\r"), [SLCAN_BELL]);
    assert_eq!(ask(&mut wire, b"S9\r"), [SLCAN_BELL]);
    assert_eq!(ask(&mut wire, b"t1400\r"), [SLCAN_BELL], "closed");
    assert_eq!(ask(&mut wire, &[b'M'; 40]), b"");
    assert_eq!(ask(&mut wire, b"\r"), [SLCAN_BELL], "too long");
    // Wrong bit rate: open, but nothing arrives.
    assert_eq!(ask(&mut wire, b"C\r\nS4\r\nO\r\n"), b"\r\r\r");
    assert!(wire.is_channel_open());
    assert!(!wire.next_sample(&mut out).unwrap().sent);
    assert!(out.is_empty());
    assert_eq!(ask(&mut wire, b"O\r"), [SLCAN_BELL], "already open");
    assert_eq!(ask(&mut wire, b"S8\r"), [SLCAN_BELL], "open");
    assert_eq!(ask(&mut wire, b"F\r"), b"F00\r");
    assert_eq!(ask(&mut wire, b"t14021122\r"), b"z\r");
    assert_eq!(ask(&mut wire, b"T000001400\r"), b"Z\r");
    assert_eq!(ask(&mut wire, b"t14\r"), [SLCAN_BELL]);
    // Custom bit timing receives nothing either.
    assert_eq!(ask(&mut wire, b"C\rs031C\rO\r"), b"\r\r\r");
    assert!(!wire.next_sample(&mut out).unwrap().sent);
    // 1 Mbit/s with timestamps.
    assert_eq!(ask(&mut wire, b"C\rS8\rZ1\rO\r"), b"\r\r\r\r");
    let tick = wire.next_sample(&mut out).unwrap();
    assert!(tick.sent);
    assert_eq!(tick.sample.seq, 12);
    let (events, stats) = slcan::decode_all(&out);
    assert!(stats.is_clean(), "{stats}");
    let ts: Vec<Option<u16>> = events
        .iter()
        .filter_map(|e| match e {
            SlcanEvent::Frame { timestamp_ms, .. } => Some(*timestamp_ms),
            _ => None,
        })
        .collect();
    assert_eq!(ts, [Some(24); 3], "board time 24 ms; no heartbeat due");
    assert_eq!(ask(&mut wire, b"C\r"), b"\r");
    assert_eq!(
        ask(&mut wire, b"C\r"),
        b"\r",
        "closing a closed channel is fine"
    );
    assert_eq!(wire.stats().rejected_commands, 8);
}

#[test]
fn the_adapter_puts_the_hosts_frames_on_the_bus() {
    let mut adapter = SlcanAdapter::new();
    let (mut replies, mut bus) = (Vec::new(), Vec::new());
    let r = adapter.receive(b"t1230\rO\rt12321122\rR000001230\r", &mut replies, &mut bus);
    assert_eq!(replies, b"\x07\rz\rZ\r");
    assert_eq!((r.accepted, r.refused), (3, 1));
    let ids: Vec<(u32, bool, FrameKind, u8)> = bus
        .iter()
        .map(|f| (f.id, f.extended, f.kind, f.len))
        .collect();
    assert_eq!(
        ids,
        [
            (0x123, false, FrameKind::Data, 2),
            (0x123, true, FrameKind::Remote, 0)
        ]
    );
    assert_eq!(bus[0].data[..2], [0x11, 0x22]);
    // Forwarding: a line only while open at 1 Mbit/s.
    let mut line = Vec::new();
    assert!(adapter.forward(&bus[0], 0, &mut line));
    assert_eq!(line, b"t12321122\r");
    adapter.receive(b"C\rS6\rO\r", &mut replies, &mut bus);
    assert!(adapter.is_open() && !adapter.forwards());
    assert!(!adapter.forward(&bus[0], 0, &mut line));
    assert_eq!(line.len(), 10);
}

#[test]
fn host_garbage_is_harmless() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for link in [Link::Uart, Link::Slcan] {
        let mut wire = BoardWire::new(&config(), link, Faults::none()).unwrap();
        let mut out = Vec::new();
        for _ in 0..200 {
            let n = rng.random_range(0..64);
            let junk: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            wire.receive(&junk, &mut out);
            wire.next_sample(&mut out);
        }
        assert_eq!(wire.stats().samples, 200);
    }
    // UART: garbage, a MOTOR_CMD and a board → host packet: counted, not obeyed.
    let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
    let mut input = vec![0x55, 0x13, 0x00];
    uart::encode_packet(
        uart::packet_type::MOTOR_CMD,
        &[1, 0, 0, 0, 0, 0],
        &mut input,
    );
    uart::encode_status(&wire.status(), &mut input);
    wire.receive(&input, &mut Vec::new());
    assert!(wire.is_streaming());
    assert_eq!(wire.stats().ignored_packets, 2);
    assert_eq!(wire.command_stats().total_events(), 1);
}

#[test]
fn bad_settings_are_refused() {
    for bad in [
        faults(|f| f.corrupt_byte_prob = -0.1),
        faults(|f| f.drop_frame_prob = 1.5),
        faults(|f| f.garbage_prob = f64::NAN),
        faults(|f| f.disconnect_after_s = Some(f64::INFINITY)),
    ] {
        let err = BoardWire::new(&config(), Link::Uart, bad).unwrap_err();
        assert!(err.to_string().contains("fault"), "{err}");
    }
    let slow = MockConfig {
        fs_hz: 50.0,
        ..config()
    };
    assert!(BoardWire::new(&slow, Link::Uart, Faults::none()).is_err());
    let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
    let cut = faults(|f| f.truncate_prob = 1.0);
    assert!(wire.set_faults(cut).is_ok());
    assert!(wire
        .set_faults(Faults {
            truncate_prob: 2.0,
            ..cut
        })
        .is_err());
    assert_eq!(wire.faults().truncate_prob, 1.0);
    assert_eq!(Link::parse("slcan"), Some(Link::Slcan));
    assert_eq!(Link::parse("can"), Some(Link::Can));
    assert_eq!(Link::parse("can:vcan0"), None);
    assert_eq!(Link::Uart.delimiter(), Some(0x00));
    assert_eq!(Link::Slcan.delimiter(), Some(b'\r'));
    assert_eq!(Link::Can.delimiter(), None);
    assert!(Link::Can.carries_frames() && !Link::Slcan.carries_frames());
    assert!(Link::NAMES
        .iter()
        .all(|n| Link::parse(n).map(Link::name) == Some(*n)));
}
