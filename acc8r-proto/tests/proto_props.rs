//! Property tests of the sans-io codecs in `acc8r_proto`: no input panics,
//! chunking never changes the output, encode→decode round trips, and a
//! corrupted packet or a lost frame never yields a wrong sample.
#![allow(clippy::unwrap_used)]

use acc8r_proto::can::{BoardTimeSource, CanEncoder, CanLayout, CAN_FLAGS_MASK};
use acc8r_proto::candump::{self, CandumpReader, CandumpRecord, Direction};
use acc8r_proto::frame::{CanFrame, FrameKind};
use acc8r_proto::slcan::{self, SlcanDecoder, SlcanEvent};
use acc8r_proto::uart::{self, UartDecoder, UartEvent};
use acc8r_proto::BoardStatus;
use acc8r_proto::RawSample;
use acc8r_proto::{self, ByteDecoder, CanDecoder, CanEvent, MotorFeedback, ProblemKind};
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::Index;

/// Samples with random payloads, sequence steps of 1..=3 and board-time steps
/// within what the ICD's sample rates allow, starting anywhere in the 16-bit
/// seq and 32-bit time ranges (so both wrap during a run).
fn uart_samples(max: usize) -> impl Strategy<Value = Vec<RawSample>> {
    (
        any::<u16>(),
        0u64..(1 << 32),
        vec(
            (
                any::<[i16; 8]>(),
                any::<u16>(),
                any::<u16>(),
                1u64..=3,
                500u64..=10_000,
            ),
            1..max,
        ),
    )
        .prop_map(|(seq0, t0, items)| {
            let (mut seq, mut t) = (u64::from(seq0), t0);
            items
                .into_iter()
                .map(|(counts, resolver, flags, step, period)| {
                    let s = RawSample {
                        seq,
                        board_time_us: t,
                        counts,
                        resolver,
                        flags,
                    };
                    seq += step;
                    t += step * period;
                    s
                })
                .collect()
        })
}

fn uart_stream(samples: &[RawSample]) -> Vec<u8> {
    let mut wire = vec![0];
    for s in samples {
        uart::encode_sample(s, &mut wire);
    }
    wire
}

fn decode_chunked(bytes: &[u8], cuts: &[Index]) -> (Vec<UartEvent>, acc8r_proto::DecodeStats) {
    let mut points: Vec<usize> = cuts.iter().map(|i| i.index(bytes.len() + 1)).collect();
    points.push(0);
    points.push(bytes.len());
    points.sort_unstable();
    let mut d = UartDecoder::new();
    let mut events = Vec::new();
    for w in points.windows(2) {
        d.push_with(&bytes[w[0]..w[1]], &mut |e| events.push(e));
    }
    d.finish_with(&mut |e| events.push(e));
    (events, *d.stats())
}

fn samples_of(events: &[UartEvent]) -> Vec<RawSample> {
    events
        .iter()
        .filter_map(UartEvent::sample)
        .copied()
        .collect()
}

/// Feeds `bytes` cut at `cuts`, each piece by the form `forms` picks for it:
/// 0 `push_with`, 1 `push` then `poll` until `None`, 2 `push` and poll later.
/// The end goes the way of the last form.
fn mixed<D: ByteDecoder>(
    mut d: D,
    bytes: &[u8],
    cuts: &[Index],
    forms: &[u8],
) -> (Vec<D::Event>, acc8r_proto::DecodeStats) {
    let mut points: Vec<usize> = cuts.iter().map(|i| i.index(bytes.len() + 1)).collect();
    points.extend([0, bytes.len()]);
    points.sort_unstable();
    let mut events = Vec::new();
    let mut form = 1;
    for (k, w) in points.windows(2).enumerate() {
        form = forms.get(k).map_or(1, |f| f % 3);
        let piece = &bytes[w[0]..w[1]];
        if form == 0 {
            d.push_with(piece, &mut |e| events.push(e));
        } else {
            d.push(piece);
            if form == 1 {
                events.extend(std::iter::from_fn(|| d.poll()));
            }
        }
    }
    if form == 0 {
        d.finish_with(&mut |e| events.push(e));
    } else {
        d.finish();
        events.extend(std::iter::from_fn(|| d.poll()));
    }
    let stats = *d.stats();
    (events, stats)
}

fn layout() -> CanLayout {
    CanLayout::acc8r().unwrap()
}

proptest! {
    // 256 cases by default; PROPTEST_CASES=10000 for a longer run.
    #![proptest_config(ProptestConfig::default())]

    // ---------------------------------------------------------------- no panics

    #[test]
    fn uart_never_panics_and_ignores_chunking(bytes in vec(prop_oneof![Just(0u8), any::<u8>()], 0..1500)) {
        acc8r_proto::fuzz_uart(&bytes);
    }

    #[test]
    fn uart_never_panics_on_packet_like_input(
        packets in vec((prop_oneof![Just(1u8), Just(2u8), Just(0x21u8), any::<u8>()], vec(any::<u8>(), 0..40)), 0..30),
    ) {
        let mut wire = vec![0];
        for (ty, body) in &packets {
            uart::encode_packet(*ty, body, &mut wire);
        }
        acc8r_proto::fuzz_uart(&wire);
    }

    #[test]
    fn slcan_never_panics(bytes in vec(prop_oneof![
        Just(b'\r'), Just(0x07u8), Just(b't'), Just(b'T'), Just(b'r'), Just(b'R'), Just(b'z'),
        Just(b'8'), Just(b'0'), Just(b'F'), Just(b'a'), any::<u8>()], 0..800)) {
        acc8r_proto::fuzz_slcan(&bytes);
    }

    #[test]
    fn candump_never_panics(text in "(\\([0-9]{0,11}\\.?[0-9]{0,10}\\)? ?[a-z0-9]{0,5} ?[0-9A-Fa-fR#_]{0,24} ?[RTX]?\n){0,20}") {
        acc8r_proto::fuzz_candump(text.as_bytes());
    }

    #[test]
    fn candump_never_panics_on_bytes(bytes in vec(any::<u8>(), 0..600)) {
        acc8r_proto::fuzz_candump(&bytes);
    }

    #[test]
    fn can_never_panics_on_arbitrary_frames(bytes in vec(any::<u8>(), 0..14 * 60)) {
        acc8r_proto::fuzz_can(&bytes);
    }

    #[test]
    fn can_never_panics_on_frames_with_known_ids(
        frames in vec((
            prop_oneof![0x120u32..0x124, Just(0x12F), Just(0x140), Just(0x141), any::<u32>()],
            any::<bool>(), 0u8..4, prop_oneof![Just(8u8), any::<u8>()],
            prop_oneof![Just(0u8), 0u8..4, any::<u8>()], any::<[u8; 7]>()), 0..120),
    ) {
        let mut d = CanDecoder::with_defaults(layout());
        let mut seqs = Vec::new();
        for (id, ext, kind, len, seq, rest) in frames {
            let mut data = [0u8; 8];
            data[0] = seq;
            data[1..].copy_from_slice(&rest);
            let kind = match kind { 1 => FrameKind::Remote, 2 => FrameKind::Error, _ => FrameKind::Data };
            let f = CanFrame { id, extended: ext && kind != FrameKind::Data, kind, len, data };
            d.push_with(&f, None, &mut |e| if let CanEvent::Sample(s) = e { seqs.push(s.raw.seq) });
        }
        d.finish_with(&mut |e| if let CanEvent::Sample(s) = e { seqs.push(s.raw.seq) });
        prop_assert!(seqs.windows(2).all(|w| w[0] < w[1]));
        prop_assert_eq!(seqs.len() as u64, d.stats().samples);
    }

    // ---------------------------------------------------------------- chunking

    #[test]
    fn uart_chunking_with_corruption_gives_identical_output(
        samples in uart_samples(40),
        replace in vec((any::<Index>(), any::<u8>()), 0..6),
        insert in vec((any::<Index>(), vec(any::<u8>(), 0..50)), 0..3),
        cuts in vec(any::<Index>(), 0..25),
        status in any::<bool>(),
        forms in vec(any::<u8>(), 0..26),
    ) {
        let mut wire = uart_stream(&samples);
        if status {
            uart::encode_status(&BoardStatus { fw_major: 1, fw_minor: 2, fs_hz: 500, state: 1, error_count: 0 }, &mut wire);
        }
        for (at, bytes) in &insert {
            let p = at.index(wire.len() + 1);
            wire.splice(p..p, bytes.iter().copied());
        }
        for (at, b) in &replace {
            let p = at.index(wire.len());
            wire[p] = *b;
        }
        let whole = uart::decode_all(&wire);
        let chunked = decode_chunked(&wire, &cuts);
        prop_assert_eq!(&whole.0, &chunked.0);
        prop_assert_eq!(&whole.1, &chunked.1);
        // Byte-at-a-time as the extreme.
        let mut d = UartDecoder::new();
        let mut events = Vec::new();
        for b in &wire {
            d.push_with(std::slice::from_ref(b), &mut |e| events.push(e));
        }
        d.finish_with(&mut |e| events.push(e));
        prop_assert_eq!(&whole.0, &events);
        prop_assert_eq!(&whole.1, d.stats());
        // The queued form, and both forms mixed, give the same.
        prop_assert_eq!(&whole, &mixed(UartDecoder::new(), &wire, &cuts, &[1]));
        prop_assert_eq!(&whole, &mixed(UartDecoder::new(), &wire, &cuts, &forms));
    }

    #[test]
    fn slcan_chunking_gives_identical_output(
        frames in vec((0u32..0x800, vec(any::<u8>(), 0..=8), prop::option::of(0u16..60_000)), 0..30),
        noise in vec((any::<Index>(), any::<u8>()), 0..4),
        cuts in vec(any::<Index>(), 0..20),
        forms in vec(any::<u8>(), 0..21),
    ) {
        let mut wire = b"\r".to_vec();
        for (id, data, ts) in &frames {
            slcan::encode_frame(&CanFrame::new(*id, data).unwrap(), *ts, &mut wire).unwrap();
        }
        for (at, b) in &noise {
            let p = at.index(wire.len());
            wire[p] = *b;
        }
        let whole = slcan::decode_all(&wire);
        let mut points: Vec<usize> = cuts.iter().map(|i| i.index(wire.len() + 1)).collect();
        points.extend([0, wire.len()]);
        points.sort_unstable();
        let mut d = SlcanDecoder::new();
        let mut events = Vec::new();
        for w in points.windows(2) {
            d.push_with(&wire[w[0]..w[1]], &mut |e| events.push(e));
        }
        d.finish_with(&mut |e| events.push(e));
        prop_assert_eq!(&whole.0, &events);
        prop_assert_eq!(&whole.1, d.stats());
        prop_assert_eq!(&whole, &mixed(SlcanDecoder::new(), &wire, &cuts, &[1]));
        prop_assert_eq!(&whole, &mixed(SlcanDecoder::new(), &wire, &cuts, &forms));
        if noise.is_empty() {
            let got: Vec<(CanFrame, Option<u16>)> = events.iter().filter_map(|e| match e {
                SlcanEvent::Frame { frame, timestamp_ms } => Some((*frame, *timestamp_ms)),
                _ => None,
            }).collect();
            let want: Vec<(CanFrame, Option<u16>)> = frames.iter().map(|(id, data, ts)| (CanFrame::new(*id, data).unwrap(), *ts)).collect();
            prop_assert_eq!(got, want);
            prop_assert!(d.stats().is_clean());
        }
    }

    #[test]
    fn candump_chunking_gives_identical_output_in_both_forms(
        text in "(\\([0-9]{1,3}\\.[0-9]{1,6}\\) can0 [0-9A-F]{3}#[0-9A-F]{0,16}( R)?\n|garbage\n|\n){0,15}",
        cuts in vec(any::<Index>(), 0..20),
        forms in vec(any::<u8>(), 0..21),
    ) {
        let whole = candump::read_all(text.as_bytes());
        prop_assert_eq!(&whole, &mixed(CandumpReader::new(), text.as_bytes(), &cuts, &[0]));
        prop_assert_eq!(&whole, &mixed(CandumpReader::new(), text.as_bytes(), &cuts, &[1]));
        prop_assert_eq!(&whole, &mixed(CandumpReader::new(), text.as_bytes(), &cuts, &forms));
    }

    /// `push` then `poll` gives exactly the events of `push_with`, frame by
    /// frame and with the forms mixed.
    #[test]
    fn can_push_poll_matches_push_with(
        frames in vec((
            prop_oneof![0x120u32..0x124, Just(0x12F), Just(0x140), Just(0x141), any::<u32>()],
            0u8..4, prop_oneof![Just(8u8), any::<u8>()],
            prop_oneof![0u8..4, any::<u8>()], any::<[u8; 7]>(), any::<u8>()), 0..120),
    ) {
        let mut cb = CanDecoder::with_defaults(layout());
        let mut q = CanDecoder::with_defaults(layout());
        let mut mix = CanDecoder::with_defaults(layout());
        let (mut want, mut got, mut mixed_events) = (Vec::new(), Vec::new(), Vec::new());
        for (k, (id, kind, len, seq, rest, form)) in frames.iter().enumerate() {
            let mut data = [0u8; 8];
            data[0] = *seq;
            data[1..].copy_from_slice(rest);
            let kind = match kind { 1 => FrameKind::Remote, 2 => FrameKind::Error, _ => FrameKind::Data };
            let f = CanFrame { id: *id, extended: false, kind, len: *len, data };
            let t = Some(1_000 * k as u64);
            cb.push_with(&f, t, &mut |e| want.push(e));
            q.push(&f, t);
            got.extend(std::iter::from_fn(|| q.poll()));
            match form % 3 {
                0 => mix.push_with(&f, t, &mut |e| mixed_events.push(e)),
                1 => {
                    mix.push(&f, t);
                    mixed_events.extend(std::iter::from_fn(|| mix.poll()));
                }
                _ => mix.push(&f, t), // polled by a later push_with or at the end
            }
        }
        cb.finish_with(&mut |e| want.push(e));
        q.finish();
        got.extend(std::iter::from_fn(|| q.poll()));
        mix.finish_with(&mut |e| mixed_events.push(e));
        prop_assert_eq!(&want, &got);
        prop_assert_eq!(&want, &mixed_events);
        prop_assert_eq!(cb.stats(), q.stats());
        prop_assert_eq!(cb.stats(), mix.stats());
    }

    // ---------------------------------------------------------------- round trips

    #[test]
    fn uart_sample_round_trip(samples in uart_samples(60)) {
        let (events, stats) = uart::decode_all(&uart_stream(&samples));
        prop_assert_eq!(samples_of(&events), samples.clone());
        let gaps: u64 = samples.windows(2).map(|w| w[1].seq - w[0].seq - 1).sum();
        prop_assert_eq!(stats.count(ProblemKind::SeqGap), gaps);
        prop_assert_eq!(stats.total_events(), stats.get(ProblemKind::SeqGap).events, "{}", stats);
    }

    #[test]
    fn uart_other_packets_round_trip(
        fw in any::<(u8, u8)>(), fs in 100u16..=2000, state in 0u8..3, err in any::<u8>(),
        angle in any::<i32>(), vel in any::<i16>(), mstate in any::<u8>(),
    ) {
        let status = BoardStatus { fw_major: fw.0, fw_minor: fw.1, fs_hz: fs, state, error_count: err };
        let fb = MotorFeedback { hip_angle_urad: angle, hip_velocity_mradps: vel, state: mstate, counter: None };
        let mut wire = vec![0];
        uart::encode_status(&status, &mut wire);
        uart::encode_motor_feedback(&fb, &mut wire);
        let (events, stats) = uart::decode_all(&wire);
        prop_assert_eq!(events, vec![UartEvent::Status(status), UartEvent::MotorFeedback(fb)]);
        prop_assert!(stats.is_clean());
    }

    /// Every one of the six orders of ACC_A/B/C within each sample, TIME frames
    /// before, after or not at all, STATUS and MOTOR_FB frames in between.
    #[test]
    fn can_round_trip_in_any_order(
        seq0 in 0u64..1000,
        t0 in 0u64..(1 << 32),
        items in vec((any::<[i16; 8]>(), any::<u16>(), any::<u16>(), 0usize..6, 0u8..3, any::<bool>()), 1..60),
    ) {
        const ORDERS: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
        let enc = CanEncoder::new(layout());
        let status = enc.encode_status(&BoardStatus { fw_major: 1, fw_minor: 0, fs_hz: 500, state: 1, error_count: 0 }).unwrap();
        let fb = enc.encode_motor_feedback(&MotorFeedback { hip_angle_urad: 1, hip_velocity_mradps: 2, state: 1, counter: Some(3) }).unwrap();
        let mut frames = Vec::new();
        let mut expected = Vec::new();
        for (k, (counts, resolver, flags, order, time, extra)) in items.iter().enumerate() {
            let seq = seq0 + k as u64;
            let t = t0 + 2000 * k as u64; // 500 Hz
            let s = RawSample { seq, board_time_us: t, counts: *counts, resolver: *resolver, flags: *flags };
            let acc = enc.encode_sample(&s).unwrap();
            // TIME: 0 before the sample's frames, 1 after, 2 none; the first always before.
            let time = if k == 0 { 0 } else { *time };
            if time == 0 {
                frames.push(enc.encode_time(seq, t));
            }
            for (n, i) in ORDERS[*order].iter().enumerate() {
                frames.push(acc[*i]);
                if *extra && n == 1 {
                    frames.push(status);
                    frames.push(fb);
                }
            }
            if time == 1 {
                frames.push(enc.encode_time(seq, t));
            }
            let source = if time == 0 { BoardTimeSource::Measured } else { BoardTimeSource::Extrapolated };
            expected.push((RawSample { flags: flags & CAN_FLAGS_MASK, ..s }, source));
        }
        let mut d = CanDecoder::with_defaults(layout());
        let mut got = Vec::new();
        for f in &frames {
            d.push_with(f, None, &mut |e| if let CanEvent::Sample(s) = e { got.push((s.raw, s.board_time)) });
        }
        // The 8-bit seq is unwrapped from its first wire value, so it differs
        // from the original by a whole number of 256s.
        let offset = seq0 - seq0 % 256;
        let got: Vec<(RawSample, BoardTimeSource)> =
            got.into_iter().map(|(r, src)| (RawSample { seq: r.seq + offset, ..r }, src)).collect();
        prop_assert_eq!(got, expected);
        prop_assert!(d.stats().is_clean(), "{}", d.stats());
    }

    // ---------------------------------------------------------------- corruption

    /// One byte of one packet changed (a data byte, a COBS code byte or its
    /// delimiter): that sample is lost, a problem is counted, and every sample
    /// that does come out is one that was sent, unchanged.
    #[test]
    fn uart_corrupted_byte_never_yields_a_wrong_sample(
        samples in uart_samples(20),
        victim in any::<Index>(),
        pos in 0usize..31,
        flip in 1u8..=255,
    ) {
        let wire = uart_stream(&samples);
        let i = victim.index(samples.len());
        let p = 1 + 31 * i + pos;
        let mut bad = wire.clone();
        bad[p] ^= flip;
        let (events, stats) = uart::decode_all(&bad);
        let got = samples_of(&events);
        for s in &got {
            prop_assert!(samples.contains(s), "wrong sample {:?}", s);
        }
        prop_assert!(!got.contains(&samples[i]), "the corrupted packet's sample came through");
        let framing = [ProblemKind::CrcMismatch, ProblemKind::CobsError, ProblemKind::Truncated, ProblemKind::Oversize, ProblemKind::BadLength, ProblemKind::UnknownType];
        prop_assert!(framing.iter().any(|k| stats.count(*k) > 0), "{}", stats);
    }

    /// CAN frames dropped or duplicated at random: samples missing a frame are
    /// lost and counted, never completed from other samples.
    #[test]
    fn can_lost_frames_never_yield_a_wrong_sample(
        items in vec((any::<[i16; 8]>(), any::<u16>(), any::<[bool; 3]>(), any::<[bool; 3]>()), 2..60),
    ) {
        let enc = CanEncoder::new(layout());
        let mut frames = vec![enc.encode_time(0, 1_000_000)];
        let mut sent = Vec::new();
        let mut lost = 0;
        let n = items.len();
        for (k, (counts, resolver, drop, dup)) in items.iter().enumerate() {
            let s = RawSample { seq: k as u64, board_time_us: 1_000_000 + 2000 * k as u64, counts: *counts, resolver: *resolver, flags: 0 };
            let last = k + 1 == n;
            let drop = if last { [false; 3] } else { *drop };
            let dropped = drop.iter().filter(|d| **d).count();
            // Dropping one frame often, all three rarely: keep the mix wide.
            if dropped > 0 {
                lost += 1;
            }
            for (j, f) in enc.encode_sample(&s).unwrap().iter().enumerate() {
                if !drop[j] {
                    frames.push(*f);
                    if dup[j] {
                        frames.push(*f);
                    }
                }
            }
            sent.push(s);
        }
        let mut d = CanDecoder::with_defaults(layout());
        let mut got = Vec::new();
        for f in &frames {
            d.push_with(f, None, &mut |e| if let CanEvent::Sample(s) = e { got.push(s.raw) });
        }
        for s in &got {
            prop_assert_eq!(*s, sent[s.seq as usize]);
        }
        prop_assert_eq!(got.len() + lost, n);
        prop_assert_eq!(d.stats().lost_samples(), lost as u64, "{}", d.stats());
    }

    // ---------------------------------------------------------------- candump

    #[test]
    fn candump_write_read_round_trip(
        recs in vec((0u64..4_000_000_000, "[a-z]{1,4}[0-9]", 0u32..0x2000_0000, any::<bool>(), 0u8..3, vec(any::<u8>(), 0..=8), 0u8..=8, 0u8..3), 0..20),
    ) {
        let mut text = String::new();
        let mut want = Vec::new();
        for (us, iface, id, ext, kind, data, rlen, dir) in recs {
            let frame = match kind {
                0 if ext => CanFrame::new_extended(id, &data).unwrap(),
                0 => CanFrame::new(id & 0x7FF, &data).unwrap(),
                1 => CanFrame::new_remote(if ext { id } else { id & 0x7FF }, ext, rlen).unwrap(),
                _ => CanFrame::new_error(id, &data).unwrap(),
            };
            let direction = [None, Some(Direction::Received), Some(Direction::Transmitted)][usize::from(dir)];
            let rec = CandumpRecord { timestamp_ns: us * 1000, interface: iface, frame, direction };
            candump::write_record(&rec, &mut text);
            want.push(rec);
        }
        let (events, stats) = candump::read_all(text.as_bytes());
        prop_assert!(stats.is_clean(), "{}", stats);
        let got: Vec<CandumpRecord> = events.into_iter().filter_map(|e| match e {
            candump::CandumpEvent::Record(r) => Some(r),
            _ => None,
        }).collect();
        prop_assert_eq!(got, want);
    }
}
