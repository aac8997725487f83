use super::*;
use crate::Scenario;
use acc8r_proto::can::CanLayout;
use acc8r_proto::can::{BoardTimeSource, CanDecoder, CanEvent};
use acc8r_proto::frame::FrameKind;
use acc8r_proto::slcan::{self, SlcanEvent};
use acc8r_proto::stats::ProblemKind::{self, *};
use acc8r_proto::uart::{self, UartEvent};
use acc8r_proto::Command;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

fn config() -> MockConfig {
    MockConfig::new(Scenario::parse("free-swing").unwrap())
}

fn clean_samples(config: &MockConfig, n: usize) -> Vec<RawSample> {
    let mut sim = Simulation::new(config).unwrap();
    (0..n).map(|_| sim.next_sample().0).collect()
}

/// Runs 5 clean samples, `n` with `faults`, then 5 clean ones again (so
/// every loss lies between two good samples and shows as a gap).
fn run(wire: &mut BoardWire, faults: Faults, n: usize) -> (Vec<u8>, Vec<Tick>) {
    let mut bytes = Vec::new();
    let mut ticks = Vec::new();
    for (f, n) in [(Faults::none(), 5), (faults, n), (Faults::none(), 5)] {
        wire.set_faults(f).unwrap();
        for _ in 0..n {
            ticks.extend(wire.next_sample(&mut bytes));
        }
    }
    (bytes, ticks)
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
    /// Problem occurrences of these kinds, all decoders together.
    fn events(&self, kinds: &[ProblemKind]) -> u64 {
        [&self.uart, &self.slcan, &self.can]
            .into_iter()
            .flatten()
            .map(|s| kinds.iter().map(|&k| s.get(k).events).sum::<u64>())
            .sum()
    }

    /// Samples the sample decoder (UART or CAN) counted as lost.
    fn lost(&self) -> u64 {
        self.uart
            .as_ref()
            .or(self.can.as_ref())
            .map_or(0, DecodeStats::lost_samples)
    }

    fn all_clean(&self) -> bool {
        [&self.uart, &self.slcan, &self.can]
            .into_iter()
            .flatten()
            .all(DecodeStats::is_clean)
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

fn on_can(e: CanEvent, d: &mut Decoded) {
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

/// SLCAN lines through proto's SLCAN decoder, frames through its CAN decoder.
fn decode_slcan(bytes: &[u8]) -> Decoded {
    let (events, slcan_stats) = slcan::decode_all(bytes);
    let mut can = CanDecoder::with_defaults(CanLayout::acc8r().unwrap());
    let mut d = Decoded::default();
    let mut got = Vec::new();
    for e in events {
        match e {
            SlcanEvent::Frame { frame, .. } => can.push(&frame, None, &mut |e| got.push(e)),
            SlcanEvent::Reply(r) => d.replies.push(r.as_str().to_owned()),
            _ => {}
        }
    }
    can.finish(&mut |e| got.push(e));
    for e in got {
        on_can(e, &mut d);
    }
    d.slcan = Some(slcan_stats);
    d.can = Some(*can.stats());
    d
}

/// Frames through proto's CAN decoder.
fn decode_can(frames: &[CanFrame]) -> Decoded {
    let mut can = CanDecoder::with_defaults(CanLayout::acc8r().unwrap());
    let mut got = Vec::new();
    for f in frames {
        can.push(f, None, &mut |e| got.push(e));
    }
    can.finish(&mut |e| got.push(e));
    let mut d = Decoded::default();
    for e in got {
        on_can(e, &mut d);
    }
    d.can = Some(*can.stats());
    d
}

/// [`run`] for a CAN wire.
fn run_can(wire: &mut BoardWire, faults: Faults, n: usize) -> (Vec<CanFrame>, Vec<Tick>) {
    let mut frames = Vec::new();
    let mut ticks = Vec::new();
    for (f, n) in [(Faults::none(), 5), (faults, n), (Faults::none(), 5)] {
        wire.set_faults(f).unwrap();
        for _ in 0..n {
            ticks.extend(wire.next_frames(&mut frames));
        }
    }
    (frames, ticks)
}

fn can_wire(config: &MockConfig) -> BoardWire {
    BoardWire::new(config, Link::Can, Faults::none()).unwrap()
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

/// An SLCAN board whose adapter the host has opened.
fn slcan_wire(config: &MockConfig) -> BoardWire {
    let mut wire = BoardWire::new(config, Link::Slcan, Faults::none()).unwrap();
    let mut replies = Vec::new();
    wire.receive(b"C\rS8\rO\r", &mut replies);
    assert_eq!(replies, b"\r\r\r");
    wire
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

fn faults(f: impl FnOnce(&mut Faults)) -> Faults {
    let mut faults = Faults::none();
    f(&mut faults);
    faults
}

#[test]
fn uart_bytes_decode_to_the_simulation_samples() {
    let config = config();
    let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
    let (bytes, ticks) = run(&mut wire, Faults::none(), 1240);
    let expected = clean_samples(&config, 1250);
    let d = decode_uart(&bytes);
    assert!(d.all_clean(), "{:?}", d.uart);
    assert_eq!(d.samples, expected);
    assert_eq!(ticks.iter().map(|t| t.sample).collect::<Vec<_>>(), expected);
    assert!(ticks.iter().all(|t| t.sent && !t.damaged));
    // STATUS before samples 0, 500 and 1000, at 500 Hz.
    assert_eq!(
        d.statuses.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
        [0, 500, 1000]
    );
    assert!(d.statuses.iter().all(|(_, s)| *s == wire.status()));
    assert_eq!((wire.status().fs_hz, wire.status().state), (500, 1));
    // One idle delimiter, then 31 bytes per SAMPLE and 11 per STATUS.
    assert_eq!(bytes.len(), 1 + 1250 * 31 + 3 * 11);
    assert_eq!(bytes[0], 0);
    let s = wire.stats();
    assert_eq!((s.samples, s.samples_sent, s.status_sent), (1250, 1250, 3));
    assert_eq!(s.bytes, bytes.len() as u64);
    assert_eq!(s.faults, FaultCounters::default());
    assert_eq!(wire.next_board_time_us(), 2_500_000);
}

#[test]
fn slcan_lines_decode_to_the_simulation_samples() {
    let config = config();
    let mut wire = slcan_wire(&config);
    let (bytes, ticks) = run(&mut wire, Faults::none(), 1240);
    assert!(
        bytes.starts_with(b"\rt12F"),
        "STATUS first: {:?}",
        &bytes[..8]
    );
    let expected = clean_samples(&config, 1250);
    let d = decode_slcan(&bytes);
    assert!(d.all_clean(), "{:?} {:?}", d.slcan, d.can);
    assert_eq!(d.samples, expected);
    assert!(ticks.iter().all(|t| t.sent));
    assert_eq!(
        d.statuses.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
        [0, 500, 1000]
    );
    assert_eq!(d.times, [(0, 0), (500, 1_000_000), (1000, 2_000_000)]);
    assert_eq!(d.time_sources[0], BoardTimeSource::Measured);
    assert_eq!(d.time_sources[1], BoardTimeSource::Extrapolated);
    assert_eq!(d.time_sources[500], BoardTimeSource::Measured);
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
    let s = wire.stats();
    assert_eq!((s.samples_sent, s.status_sent, s.time_sent), (1250, 3, 3));
    assert_eq!(s.commands, 3);
}

#[test]
fn can_frames_decode_to_the_simulation_samples() {
    let config = config();
    let mut wire = can_wire(&config);
    assert!(wire.is_streaming(), "CAN streams from power-up");
    let (frames, ticks) = run_can(&mut wire, Faults::none(), 1240);
    let expected = clean_samples(&config, 1250);
    let d = decode_can(&frames);
    assert!(d.all_clean(), "{:?}", d.can);
    assert_eq!(d.samples, expected);
    assert_eq!(ticks.iter().map(|t| t.sample).collect::<Vec<_>>(), expected);
    assert!(ticks.iter().all(|t| t.sent && !t.damaged));
    assert_eq!(
        d.statuses.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
        [0, 500, 1000]
    );
    assert!(d.statuses.iter().all(|(_, s)| *s == wire.status()));
    assert_eq!(d.times, [(0, 0), (500, 1_000_000), (1000, 2_000_000)]);
    assert_eq!(d.time_sources[0], BoardTimeSource::Measured);
    assert_eq!(d.time_sources[1], BoardTimeSource::Extrapolated);
    // STATUS, TIME, then ACC_A/B/C, all standard 8-byte data frames.
    let ids: Vec<u32> = frames[..5].iter().map(|f| f.id).collect();
    assert_eq!(ids, [0x12F, 0x123, 0x120, 0x121, 0x122]);
    assert!(frames
        .iter()
        .all(|f| f.is_valid() && !f.extended && f.kind == FrameKind::Data && f.len == 8));
    assert_eq!(frames.len(), 3 * 1250 + 2 * 3);
    let s = wire.stats();
    assert_eq!((s.samples_sent, s.status_sent, s.time_sent), (1250, 3, 3));
    assert_eq!((s.frames, s.bytes), (frames.len() as u64, 0));
    assert_eq!(s.faults, FaultCounters::default());
    // Exactly the frames the SLCAN lines carry.
    let mut slcan = slcan_wire(&config);
    let (bytes, _) = run(&mut slcan, Faults::none(), 1240);
    assert_eq!(slcan_frames(&bytes), frames);
}

#[test]
fn asking_for_the_other_kind_of_output_sends_nothing() {
    let mut wire = can_wire(&config());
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
fn can_drops_are_the_slcan_drops() {
    let config = config();
    let drop = faults(|f| f.drop_frame_prob = 0.01);
    let mut wire = can_wire(&config);
    let (frames, ticks) = run_can(&mut wire, drop, 3000);
    let d = decode_can(&frames);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.dropped_frames > 50, "{f:?}");
    assert_eq!(d.lost(), f.damaged_samples, "{:?}", d.can);
    assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
    // The same draws as the SLCAN link: the same frames are left out.
    let mut slcan = slcan_wire(&config);
    let (bytes, _) = run(&mut slcan, drop, 3000);
    assert_eq!(slcan_frames(&bytes), frames);
    assert_eq!(slcan.stats().faults, f);
}

#[test]
fn can_truncation_is_a_bad_dlc() {
    let mut wire = can_wire(&config());
    let (frames, ticks) = run_can(&mut wire, faults(|f| f.truncate_prob = 0.01), 3000);
    let d = decode_can(&frames);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.truncated_frames > 50, "{f:?}");
    let stats = d.can.unwrap();
    assert_eq!(stats.get(BadDlc).events, f.truncated_frames, "{stats}");
    assert!(frames.iter().all(|f| (1..=8).contains(&f.len)));
    assert_eq!(d.lost(), f.damaged_samples, "{stats}");
    assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
}

#[test]
fn can_corruption_flips_bits_and_breaks_the_dlc() {
    let config = config();
    let mut wire = can_wire(&config);
    let corrupt = faults(|f| f.corrupt_byte_prob = 2e-3);
    let (frames, ticks) = run_can(&mut wire, corrupt, 3000);
    let d = decode_can(&frames);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.corrupted_frames > 50, "{f:?}");
    assert!(f.corrupted_bytes >= f.corrupted_frames);
    let stats = d.can.unwrap();
    assert_eq!(stats.get(BadDlc).events, f.corrupted_frames, "{stats}");
    assert_eq!(
        stats.total_events(),
        f.corrupted_frames + stats.get(IncompleteSample).events + stats.get(SeqGap).events,
        "{stats}"
    );
    assert_eq!(d.lost(), f.damaged_samples, "{stats}");
    assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
    // Frame by frame against a clean run: each bad frame has flipped bits
    // or lost bytes, and a wrong DLC.
    let (clean, _) = run_can(&mut can_wire(&config), Faults::none(), 3000);
    assert_eq!(clean.len(), frames.len());
    let bad: Vec<(&CanFrame, &CanFrame)> =
        clean.iter().zip(&frames).filter(|(c, f)| c != f).collect();
    assert_eq!(bad.len() as u64, f.corrupted_frames);
    for (c, f) in bad {
        assert_eq!((f.id, f.extended, f.kind), (c.id, c.extended, c.kind));
        assert_ne!(f.len, c.len);
        assert!(f.is_valid());
        assert!(f.data[usize::from(f.len)..].iter().all(|&b| b == 0));
    }
}

#[test]
fn can_garbage_is_unknown_ids_and_costs_no_sample() {
    let mut wire = can_wire(&config());
    let (frames, ticks) = run_can(&mut wire, faults(|f| f.garbage_prob = 0.05), 3000);
    let d = decode_can(&frames);
    check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.garbage_bursts > 100, "{f:?}");
    assert!((f.garbage_bursts..=4 * f.garbage_bursts).contains(&f.garbage_frames));
    let stats = d.can.unwrap();
    assert_eq!(stats.get(UnknownId).events, f.garbage_frames);
    assert_eq!(stats.total_events(), f.garbage_frames, "{stats}");
    assert_eq!(d.samples.len(), 3010);
    assert!(frames.iter().any(|f| f.extended) && frames.iter().all(CanFrame::is_valid));
    assert_eq!(
        wire.stats().frames,
        frames.len() as u64,
        "garbage frames count as frames sent"
    );
}

#[test]
fn can_reordering_is_the_slcan_reordering() {
    let config = config();
    let reorder = faults(|f| f.reorder_frames = true);
    let mut wire = can_wire(&config);
    let (frames, _) = run_can(&mut wire, reorder, 1000);
    let d = decode_can(&frames);
    assert!(d.all_clean(), "{:?}", d.can);
    assert_eq!(d.samples, clean_samples(&config, 1010));
    let mut slcan = slcan_wire(&config);
    let (bytes, _) = run(&mut slcan, reorder, 1000);
    assert_eq!(slcan_frames(&bytes), frames);
    assert!(wire.stats().faults.reordered_samples > 700);
}

#[test]
fn can_all_faults_together_and_disconnect() {
    let all = Faults {
        corrupt_byte_prob: 2e-3,
        drop_frame_prob: 0.02,
        reorder_frames: true,
        truncate_prob: 0.02,
        garbage_prob: 0.05,
        disconnect_after_s: None,
    };
    for seed in 0..3 {
        let config = MockConfig { seed, ..config() };
        let mut wire = can_wire(&config);
        let (frames, ticks) = run_can(&mut wire, all, 4000);
        let d = decode_can(&frames);
        let got = check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert_eq!(d.lost(), f.damaged_samples, "{:?}", d.can);
        assert_eq!(got.len() as u64 + d.lost(), 4010);
        assert!(got.len() > 3000, "{}", got.len());
        // Reproducible.
        let (again, _) = run_can(&mut can_wire(&config), all, 4000);
        assert_eq!(again, frames);
    }
    let gone = faults(|f| f.disconnect_after_s = Some(1.5));
    let mut wire = BoardWire::new(&config(), Link::Can, gone).unwrap();
    let mut frames = Vec::new();
    let n = (0..2000)
        .map_while(|_| wire.next_frames(&mut frames))
        .count();
    assert_eq!(n, 750);
    assert!(wire.is_disconnected());
    assert_eq!(frames.len(), 3 * 750 + 2 * 2);
    assert!(wire.next_frames(&mut frames).is_none());
}

#[test]
fn same_seed_and_faults_give_the_same_bytes() {
    let all = Faults {
        corrupt_byte_prob: 1e-3,
        drop_frame_prob: 0.01,
        reorder_frames: true,
        truncate_prob: 0.01,
        garbage_prob: 0.01,
        disconnect_after_s: None,
    };
    for link in [Link::Uart, Link::Slcan] {
        let bytes = |seed: u64| {
            let config = MockConfig { seed, ..config() };
            let mut wire = BoardWire::new(&config, link, all).unwrap();
            wire.set_channel_open(true);
            let mut out = Vec::new();
            for _ in 0..600 {
                wire.next_sample(&mut out);
            }
            (out, *wire.stats())
        };
        let (a, sa) = bytes(7);
        let (b, sb) = bytes(7);
        assert_eq!(a, b, "{link}");
        assert_eq!(sa, sb);
        assert!(sa.faults.corrupted_bytes > 0 && sa.faults.garbage_bursts > 0);
        assert_ne!(a, bytes(8).0, "{link}");
    }
}

#[test]
fn stop_halts_and_start_resumes_with_seq_running_on() {
    let config = config();
    let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
    let mut bytes = Vec::new();
    let mut ticks = Vec::new();
    let mut cmd = Vec::new();
    for _ in 0..600 {
        ticks.extend(wire.next_sample(&mut bytes));
    }
    uart::encode_command(&Command::Stop, &mut cmd);
    let mut none = Vec::new();
    wire.receive(&cmd, &mut none);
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
    cmd.clear();
    uart::encode_command(&Command::Start, &mut cmd);
    // Fed byte by byte: the same.
    for b in &cmd {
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
    assert_eq!(
        d.statuses.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
        [0, 500, 800]
    );
    assert_eq!(wire.stats().commands, 2);
}

#[test]
fn set_rate_changes_the_sample_spacing_at_the_next_sample() {
    let config = config();
    let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
    let mut bytes = Vec::new();
    let mut ticks = Vec::new();
    for _ in 0..300 {
        ticks.extend(wire.next_sample(&mut bytes));
    }
    let mut cmd = Vec::new();
    uart::encode_command(&Command::SetRate { fs_hz: 1000 }, &mut cmd);
    uart::encode_command(&Command::SetRate { fs_hz: 50 }, &mut cmd); // refused
    let mut none = Vec::new();
    wire.receive(&cmd, &mut none);
    assert_eq!(wire.fs_hz(), 500, "not before the next sample");
    assert_eq!(wire.next_board_time_us(), 598_000 + 1000);
    for _ in 0..1500 {
        ticks.extend(wire.next_sample(&mut bytes));
    }
    assert_eq!(wire.fs_hz(), 1000);
    let times: Vec<u64> = ticks.iter().map(|t| t.sample.board_time_us).collect();
    assert!(times[..300].windows(2).all(|w| w[1] - w[0] == 2000));
    assert!(times[299..].windows(2).all(|w| w[1] - w[0] == 1000));
    assert_eq!(times[300], 599_000);
    assert!(ticks
        .iter()
        .enumerate()
        .all(|(i, t)| t.sample.seq == i as u64));
    // The motion carries on: the sample at 0.599 s is the one a 1000 Hz
    // board (same seed) takes at that instant.
    let fast = clean_samples(
        &MockConfig {
            fs_hz: 1000.0,
            ..config.clone()
        },
        700,
    );
    assert_eq!(ticks[300].sample.counts, fast[599].counts);
    assert_eq!(ticks[300].sample.resolver, fast[599].resolver);
    let d = decode_uart(&bytes);
    check_no_wrong_sample(&d, &ticks);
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
    cmd.clear();
    uart::encode_command(&Command::SetRate { fs_hz: 1000 }, &mut cmd);
    wire.receive(&cmd, &mut none);
    wire.next_sample(&mut bytes);
    assert_eq!(wire.stats().rate_changes, 1);
}

#[test]
fn set_rate_before_the_first_sample() {
    let config = config();
    let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
    let mut cmd = Vec::new();
    uart::encode_command(&Command::SetRate { fs_hz: 200 }, &mut cmd);
    wire.receive(&cmd, &mut Vec::new());
    assert_eq!(wire.next_board_time_us(), 0);
    let mut bytes = Vec::new();
    let ticks: Vec<Tick> = (0..400)
        .filter_map(|_| wire.next_sample(&mut bytes))
        .collect();
    let slow = clean_samples(
        &MockConfig {
            fs_hz: 200.0,
            ..config
        },
        400,
    );
    assert_eq!(ticks.iter().map(|t| t.sample).collect::<Vec<_>>(), slow);
    let d = decode_uart(&bytes);
    assert_eq!(d.samples, slow);
    assert_eq!(d.statuses[0].1.fs_hz, 200);
}

#[test]
fn uart_drops_show_as_lost_samples() {
    let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
    let (bytes, ticks) = run(&mut wire, faults(|f| f.drop_frame_prob = 0.02), 3000);
    let d = decode_uart(&bytes);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.dropped_frames > 30, "{f:?}");
    let stats = d.uart.unwrap();
    assert_eq!(stats.count(SeqGap), f.damaged_samples);
    assert_eq!(stats.lost_samples(), f.damaged_samples);
    assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
    // A dropped STATUS costs no sample.
    let statuses_dropped = f.dropped_frames - f.damaged_samples;
    assert_eq!(d.statuses.len() as u64, 7 - statuses_dropped);
}

#[test]
fn uart_truncation_is_counted() {
    let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
    let (bytes, ticks) = run(&mut wire, faults(|f| f.truncate_prob = 0.02), 3000);
    let d = decode_uart(&bytes);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.truncated_frames > 30, "{f:?}");
    assert_eq!(
        d.events(&[CobsError, Truncated, CrcMismatch, BadLength]),
        f.truncated_frames,
        "{:?}",
        d.uart
    );
    assert_eq!(d.lost(), f.damaged_samples);
    assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
}

#[test]
fn uart_garbage_is_counted_and_costs_no_sample() {
    let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
    let (bytes, ticks) = run(&mut wire, faults(|f| f.garbage_prob = 0.05), 3000);
    let d = decode_uart(&bytes);
    check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.garbage_bursts > 100, "{f:?}");
    assert_eq!(
        d.events(&[CobsError, Truncated, CrcMismatch]),
        f.garbage_bursts
    );
    let stats = d.uart.unwrap();
    assert_eq!(stats.total_events(), f.garbage_bursts, "{stats}");
    assert_eq!(d.samples.len(), 3010);
}

#[test]
fn uart_corruption_is_caught() {
    let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
    let (bytes, ticks) = run(&mut wire, faults(|f| f.corrupt_byte_prob = 5e-4), 5000);
    let d = decode_uart(&bytes);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.corrupted_frames > 30, "{f:?}");
    let framing = d.events(&[CobsError, Truncated, CrcMismatch, Oversize, BadLength]);
    assert!(framing >= f.corrupted_frames / 2, "{framing} for {f:?}");
    // Every loss is counted; a lost delimiter can take the next packet along.
    assert_eq!(got.len() as u64 + d.lost(), 5010);
    assert!(d.lost() >= f.damaged_samples, "{f:?} {:?}", d.uart);
    assert!(d.lost() <= 2 * f.corrupted_frames, "{f:?} {:?}", d.uart);
}

#[test]
fn reordering_is_legal_and_costs_nothing() {
    let config = config();
    let reorder = faults(|f| f.reorder_frames = true);
    let mut wire = slcan_wire(&config);
    let (bytes, _) = run(&mut wire, reorder, 1000);
    let d = decode_slcan(&bytes);
    assert!(d.all_clean(), "{:?}", d.can);
    assert_eq!(d.samples, clean_samples(&config, 1010));
    // 5 of the 6 orders move something.
    let n = wire.stats().faults.reordered_samples;
    assert!((760..=900).contains(&n), "{n}");
    // The UART has nothing to reorder.
    let mut uart_wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
    run(&mut uart_wire, reorder, 100);
    assert_eq!(uart_wire.stats().faults.reordered_samples, 0);
}

#[test]
fn slcan_drops_show_as_lost_samples() {
    let mut wire = slcan_wire(&config());
    let (bytes, ticks) = run(&mut wire, faults(|f| f.drop_frame_prob = 0.01), 3000);
    let d = decode_slcan(&bytes);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.dropped_frames > 50, "{f:?}");
    assert_eq!(d.lost(), f.damaged_samples, "{:?}", d.can);
    assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
    assert!(d.slcan.unwrap().is_clean());
}

#[test]
fn slcan_truncation_is_counted() {
    let mut wire = slcan_wire(&config());
    let (bytes, ticks) = run(&mut wire, faults(|f| f.truncate_prob = 0.01), 3000);
    let d = decode_slcan(&bytes);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.truncated_frames > 50, "{f:?}");
    assert_eq!(d.events(&[BadLine, BadLength]), f.truncated_frames);
    assert_eq!(d.lost(), f.damaged_samples);
    assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
}

#[test]
fn slcan_garbage_is_counted_and_costs_no_sample() {
    let mut wire = slcan_wire(&config());
    let (bytes, ticks) = run(&mut wire, faults(|f| f.garbage_prob = 0.05), 3000);
    let d = decode_slcan(&bytes);
    check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.garbage_bursts > 100, "{f:?}");
    assert_eq!(d.events(&[BadLine]), f.garbage_bursts);
    assert_eq!(d.slcan.unwrap().total_events(), f.garbage_bursts);
    assert!(d.can.unwrap().is_clean());
    assert!(d.replies.is_empty());
    assert_eq!(d.samples.len(), 3010);
}

#[test]
fn slcan_corruption_is_caught() {
    let mut wire = slcan_wire(&config());
    let (bytes, ticks) = run(&mut wire, faults(|f| f.corrupt_byte_prob = 5e-4), 3000);
    let d = decode_slcan(&bytes);
    let got = check_no_wrong_sample(&d, &ticks);
    let f = wire.stats().faults;
    assert!(f.corrupted_frames > 30, "{f:?}");
    let seen = d.events(&[BadLine, BadLength, BadDlc, Oversize]) + d.replies.len() as u64;
    assert!(seen >= f.corrupted_frames / 2, "{seen} for {f:?}");
    assert_eq!(got.len() as u64 + d.lost(), 3010);
    assert!(d.lost() >= f.damaged_samples, "{f:?} {:?}", d.can);
    assert!(d.lost() <= 2 * f.corrupted_frames, "{f:?} {:?}", d.can);
}

#[test]
fn all_faults_together_never_yield_a_wrong_sample() {
    let all = Faults {
        corrupt_byte_prob: 2e-3,
        drop_frame_prob: 0.02,
        reorder_frames: true,
        truncate_prob: 0.02,
        garbage_prob: 0.05,
        disconnect_after_s: None,
    };
    for seed in 0..3 {
        let config = MockConfig { seed, ..config() };
        let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
        let (bytes, ticks) = run(&mut wire, all, 4000);
        let d = decode_uart(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        assert_eq!(got.len() as u64 + d.lost(), 4010);
        assert!(got.len() > 3000, "{}", got.len());
        let mut wire = slcan_wire(&config);
        let (bytes, ticks) = run(&mut wire, all, 4000);
        let d = decode_slcan(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        assert_eq!(got.len() as u64 + d.lost(), 4010);
        assert!(got.len() > 2500, "{}", got.len());
    }
}

#[test]
fn disconnect_ends_the_stream() {
    let faults = faults(|f| f.disconnect_after_s = Some(1.5));
    let mut wire = BoardWire::new(&config(), Link::Uart, faults).unwrap();
    let mut bytes = Vec::new();
    let n = (0..2000)
        .map_while(|_| wire.next_sample(&mut bytes))
        .count();
    assert_eq!(n, 750);
    assert!(wire.is_disconnected());
    let len = bytes.len();
    assert!(wire.next_sample(&mut bytes).is_none());
    let mut cmd = Vec::new();
    uart::encode_command(&Command::Stop, &mut cmd);
    wire.receive(&cmd, &mut bytes);
    assert_eq!(bytes.len(), len);
    assert!(wire.is_streaming(), "input ignored once gone");
    assert_eq!(decode_uart(&bytes).samples.len(), 750);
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
    assert_eq!(Link::Can.delimiter(), None);
    assert!(Link::Can.carries_frames() && !Link::Slcan.carries_frames());
    assert!(Link::NAMES
        .iter()
        .all(|n| Link::parse(n).map(Link::name) == Some(*n)));
}
