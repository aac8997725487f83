use super::*;
use crate::dbc::Dbc;
use crate::frame::CanFrame;
use crate::icd::{BoardStatus, MotorCommand, MotorFeedback, MotorMode, RawSample};
use crate::stats::{Detail, Problem, ProblemKind};

fn layout() -> CanLayout {
    CanLayout::acc8r().unwrap()
}

fn sample(seq: u64, t: u64) -> RawSample {
    RawSample {
        seq,
        board_time_us: t,
        counts: [1000, -1000, 2, -2, 32767, -32768, 7, -7],
        resolver: 0xFEDC,
        flags: 0x0481,
    }
}

fn run(decoder: &mut CanDecoder, frames: &[CanFrame]) -> Vec<CanEvent> {
    let mut events = Vec::new();
    for f in frames {
        decoder.push_with(f, None, &mut |e| events.push(e));
    }
    events
}

fn samples(events: &[CanEvent]) -> Vec<CanSample> {
    events
        .iter()
        .filter_map(|e| {
            if let CanEvent::Sample(s) = e {
                Some(*s)
            } else {
                None
            }
        })
        .collect()
}

/// ACC_A/B/C and TIME frames worked by hand from ICD section 4.
#[test]
fn hand_worked_frames() {
    let enc = CanEncoder::new(layout());
    let s = RawSample {
        seq: 0x1_05,
        board_time_us: 0,
        counts: [0x1234, -1, -32768, 1, 2, 3, 0x0102, -2],
        resolver: 0xABCD,
        // ch1, ch3, ch4, ch8 overrange; LOS and LOT.
        flags: 0b0000_0101_1000_1101,
    };
    let [a, b, c] = enc.encode_sample(&s).unwrap();
    assert_eq!((a.id, a.len, a.extended), (0x120, 8, false));
    assert_eq!(
        a.data,
        [0x05, 0x34, 0x12, 0xFF, 0xFF, 0x00, 0x80, 0b0000_0101]
    );
    assert_eq!(b.id, 0x121);
    assert_eq!(
        b.data,
        [0x05, 0x01, 0x00, 0x02, 0x00, 0x03, 0x00, 0b0000_0001]
    );
    assert_eq!(c.id, 0x122);
    // byte 7: bit1 ch8 overrange, bit4 LOS, bit6 LOT.
    assert_eq!(
        c.data,
        [0x05, 0x02, 0x01, 0xFE, 0xFF, 0xCD, 0xAB, 0b0101_0010]
    );
    let t = enc.encode_time(0x105, 0x1_2345_6789);
    assert_eq!(
        (t.id, t.data),
        (0x123, [0x05, 0, 0, 0, 0x89, 0x67, 0x45, 0x23])
    );
    let st = enc.encode_status(&BoardStatus {
        fw_major: 1,
        fw_minor: 2,
        fs_hz: 1000,
        state: 1,
        error_count: 3,
    });
    assert_eq!(
        st.map(|f| (f.id, f.data)),
        Ok((0x12F, [1, 2, 0xE8, 0x03, 1, 3, 0, 0]))
    );

    // Decoding the hand-written bytes (not the encoder's) gives the sample back.
    let mk = |id: u32, data: [u8; 8]| CanFrame::new(id, &data).unwrap();
    let mut d = CanDecoder::with_defaults(layout());
    let events = run(
        &mut d,
        &[
            mk(0x123, [0x05, 0, 0, 0, 0x10, 0x27, 0, 0]),
            mk(
                0x122,
                [0x05, 0x02, 0x01, 0xFE, 0xFF, 0xCD, 0xAB, 0b0101_0010],
            ),
            mk(
                0x120,
                [0x05, 0x34, 0x12, 0xFF, 0xFF, 0x00, 0x80, 0b0000_0101],
            ),
            mk(
                0x121,
                [0x05, 0x01, 0x00, 0x02, 0x00, 0x03, 0x00, 0b0000_0001],
            ),
        ],
    );
    let got = samples(&events);
    assert_eq!(got.len(), 1);
    assert_eq!(
        got[0].raw,
        RawSample {
            seq: 5,
            board_time_us: 10_000,
            ..s
        }
    );
    assert_eq!(got[0].board_time, BoardTimeSource::Measured);
    assert!(d.stats().is_clean(), "{}", d.stats());
}

#[test]
fn motor_frames_round_trip() {
    let enc = CanEncoder::new(layout());
    let mut d = CanDecoder::with_defaults(layout());
    let fb = MotorFeedback {
        hip_angle_urad: -1_500_000,
        hip_velocity_mradps: 250,
        state: 0b101,
        counter: Some(9),
    };
    let cmd = MotorCommand {
        mode: MotorMode::Torque,
        counter: 3,
        setpoint: -1234,
    };
    let f = enc.encode_motor_feedback(&fb).unwrap();
    let a = (-1_500_000i32).to_le_bytes();
    assert_eq!(
        (f.id, f.data),
        (0x141, [a[0], a[1], a[2], a[3], 0xFA, 0x00, 0b101, 9])
    );
    let c = enc.encode_motor_command(&cmd).unwrap();
    let s = (-1234i32).to_le_bytes();
    assert_eq!(
        (c.id, c.data),
        (0x140, [1, 3, s[0], s[1], s[2], s[3], 0, 0])
    );
    let events = run(
        &mut d,
        &[
            f,
            c,
            CanFrame::new(0x140, &[7, 0, 0, 0, 0, 0, 0, 0]).unwrap(),
        ],
    );
    assert_eq!(events[0], CanEvent::MotorFeedback(fb));
    assert_eq!(events[1], CanEvent::MotorCommand(cmd));
    assert!(matches!(
        events[2],
        CanEvent::Problem(Problem {
            kind: ProblemKind::BadValue,
            ..
        })
    ));
}

#[test]
fn extrapolates_between_time_frames() {
    let enc = CanEncoder::new(layout());
    let mut d = CanDecoder::with_defaults(layout());
    let mut frames = vec![enc
        .encode_status(&BoardStatus {
            fw_major: 1,
            fw_minor: 0,
            fs_hz: 1000,
            state: 1,
            error_count: 0,
        })
        .unwrap()];
    for k in 0..300u64 {
        let t = 5_000_000 + 1000 * k;
        if k % 100 == 10 {
            frames.push(enc.encode_time(k, t));
        }
        frames.extend(enc.encode_sample(&sample(k, t)).unwrap());
    }
    let events = run(&mut d, &frames);
    let got = samples(&events);
    assert_eq!(got.len(), 300, "{}", d.stats());
    for (k, s) in got.iter().enumerate() {
        let k = k as u64;
        assert_eq!(s.raw, sample(k, 5_000_000 + 1000 * k));
        let measured = k % 100 == 10;
        assert_eq!(
            s.board_time == BoardTimeSource::Measured,
            measured,
            "k = {k}"
        );
    }
    assert!(d.stats().is_clean(), "{}", d.stats());
    // The first ten waited for the first TIME frame and came out with it.
    let first_time = events
        .iter()
        .position(|e| matches!(e, CanEvent::BoardTime { .. }));
    let first_sample = events.iter().position(|e| matches!(e, CanEvent::Sample(_)));
    assert!(first_time < first_sample);
}

#[test]
fn seq_wraps_and_gaps() {
    let enc = CanEncoder::new(layout());
    let mut d = CanDecoder::with_defaults(layout());
    let mut frames = vec![enc.encode_time(250, 0)];
    for k in (250..262u64).filter(|k| *k != 256 && *k != 257) {
        frames.extend(enc.encode_sample(&sample(k, 2000 * (k - 250))).unwrap());
    }
    let events = run(&mut d, &frames);
    let seqs: Vec<u64> = samples(&events).iter().map(|s| s.raw.seq).collect();
    assert_eq!(seqs, [250, 251, 252, 253, 254, 255, 258, 259, 260, 261]);
    assert_eq!(d.stats().count(ProblemKind::SeqGap), 2);
    for s in samples(&events) {
        assert_eq!(s.raw.board_time_us, 2000 * (s.raw.seq - 250));
    }
}

#[test]
fn incomplete_duplicate_and_conflicting() {
    let enc = CanEncoder::new(layout());
    let mut d = CanDecoder::with_defaults(layout());
    let s = |k| enc.encode_sample(&sample(k, 2000 * k)).unwrap();
    let [a0, b0, c0] = s(0);
    let [a1, _b1, c1] = s(1);
    let [a2, b2, c2] = s(2);
    let [a3, b3, c3] = s(3);
    let mut bad_b3 = b3;
    bad_b3.data[2] ^= 1;
    let unknown = CanFrame::new(0x7FF, &[0; 8]).unwrap();
    let short = CanFrame::new(0x120, &[0; 7]).unwrap();
    let remote = CanFrame::new_remote(0x121, false, 8).unwrap();
    let error = CanFrame::new_error(0x4, &[0; 8]).unwrap();
    let ext = CanFrame::new_extended(0x120, &[0; 8]).unwrap();
    let frames = [
        enc.encode_time(0, 0),
        a0,
        b0,
        c0,
        c0, // duplicate after completion
        a1,
        c1, // b1 lost: sample 1 incomplete
        c2,
        a2,
        a2,
        b2, // duplicate within
        a3,
        b3,
        bad_b3,
        c3, // conflict: sample 3 discarded
        unknown,
        short,
        remote,
        error,
        ext,
    ];
    let events = run(&mut d, &frames);
    let seqs: Vec<u64> = samples(&events).iter().map(|s| s.raw.seq).collect();
    assert_eq!(seqs, [0, 2]);
    let st = d.stats();
    assert_eq!(st.count(ProblemKind::DuplicateFrame), 2);
    assert_eq!(st.count(ProblemKind::IncompleteSample), 2);
    assert_eq!(st.count(ProblemKind::ConflictingFrame), 1);
    assert_eq!(st.count(ProblemKind::SeqGap), 0);
    assert_eq!(st.count(ProblemKind::UnknownId), 2);
    assert_eq!(st.count(ProblemKind::BadDlc), 1);
    assert_eq!(st.count(ProblemKind::RemoteFrame), 1);
    assert_eq!(st.count(ProblemKind::ErrorFrame), 1);
    assert_eq!(st.lost_samples(), 2);
    let first = st.get(ProblemKind::IncompleteSample).first.unwrap();
    assert_eq!((first.offset, first.sample_index), (7, 1)); // revealed by c2, frame 7
}

#[test]
fn time_frame_reveals_a_long_dropout() {
    let enc = CanEncoder::new(layout());
    let mut d = CanDecoder::with_defaults(layout()); // 500 Hz nominal
    let mut frames = vec![enc.encode_time(0, 0)];
    frames.extend(enc.encode_sample(&sample(0, 0)).unwrap());
    // 300 samples lost: seq 300 arrives as 44 (mod 256).
    frames.extend(enc.encode_sample(&sample(300, 600_000)).unwrap());
    frames.push(enc.encode_time(300, 600_000));
    let events = run(&mut d, &frames);
    assert_eq!(d.stats().count(ProblemKind::SeqGap), 43);
    assert_eq!(
        d.stats().count(ProblemKind::BoardTimeJump),
        1,
        "{}",
        d.stats()
    );
    let jump = events.iter().find_map(|e| match e {
        CanEvent::Problem(p) if p.kind == ProblemKind::BoardTimeJump => Some(p.detail),
        _ => None,
    });
    assert_eq!(
        jump,
        Some(Detail::BoardTime {
            previous_us: 0,
            found_us: 600_000,
            expected_us: Some(88_000)
        })
    );
}

#[test]
fn samples_without_time_are_dropped_at_the_end() {
    let enc = CanEncoder::new(layout());
    let mut d = CanDecoder::new(
        layout(),
        CanConfig {
            max_samples_awaiting_time: 2,
            ..CanConfig::default()
        },
    )
    .unwrap();
    let mut frames = Vec::new();
    for k in 0..3 {
        frames.extend(enc.encode_sample(&sample(k, 0)).unwrap());
    }
    frames.extend(&enc.encode_sample(&sample(3, 0)).unwrap()[..2]);
    let mut events = run(&mut d, &frames);
    d.finish_with(&mut |e| events.push(e));
    assert!(samples(&events).is_empty());
    assert_eq!(d.stats().count(ProblemKind::NoBoardTime), 3);
    assert_eq!(d.stats().count(ProblemKind::Truncated), 1);
    assert_eq!(d.stats().lost_samples(), 3);
}

#[test]
fn rebasing_and_setup_errors() {
    let dbc = Dbc::parse(ACC8R_DBC).unwrap();
    let l = CanLayout::new(&dbc, &CanMap::default(), Some(0x200)).unwrap();
    let ids: Vec<(&str, u32)> = l.messages().map(|(n, id, _)| (n, id)).collect();
    assert_eq!(
        ids,
        [
            ("ACC_A", 0x200),
            ("ACC_B", 0x201),
            ("ACC_C", 0x202),
            ("TIME", 0x203),
            ("STATUS", 0x20F),
            ("MOTOR_CMD", 0x140),
            ("MOTOR_FB", 0x141)
        ]
    );
    let enc = CanEncoder::new(l.clone());
    let mut d = CanDecoder::with_defaults(l);
    let mut frames = vec![enc.encode_time(0, 0)];
    frames.extend(enc.encode_sample(&sample(0, 0)).unwrap());
    assert_eq!(samples(&run(&mut d, &frames)).len(), 1);
    // 0x132 puts STATUS (B+15) on MOTOR_FB's 0x141.
    assert!(matches!(
        CanLayout::new(&dbc, &CanMap::default(), Some(0x132)),
        Err(CanSetupError::IdCollision { id: 0x141, .. })
    ));
    assert!(matches!(
        CanLayout::new(&dbc, &CanMap::default(), Some(0x7F5)),
        Err(CanSetupError::IdOutOfRange { .. })
    ));
    let map = CanMap {
        resolver: "nope".into(),
        ..CanMap::default()
    };
    let e = CanLayout::new(&dbc, &map, None).unwrap_err();
    assert!(e.to_string().contains("`nope`"), "{e}");
    let map = CanMap {
        channels: std::array::from_fn(|_| "ch1".to_string()),
        ..CanMap::default()
    };
    assert!(
        CanLayout::new(&dbc, &map, None).is_ok(),
        "one signal may feed several channels"
    );
    let map = CanMap {
        resolver: "ch1".into(),
        ..CanMap::default()
    };
    assert!(matches!(
        CanLayout::new(&dbc, &map, None),
        Err(CanSetupError::UnsuitableSignal { .. })
    ));
    let map = CanMap {
        los: "seq".into(),
        ..CanMap::default()
    };
    assert!(matches!(
        CanLayout::new(&dbc, &map, None),
        Err(CanSetupError::AmbiguousSignal { .. })
    ));
    assert!(CanDecoder::new(
        layout(),
        CanConfig {
            nominal_fs_hz: 0.0,
            ..CanConfig::default()
        }
    )
    .is_err());
}

#[test]
fn big_endian_layouts_work_too() {
    // The same board described with Motorola signals: the decoder follows the DBC.
    let text = "BO_ 288 ACC_A: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ ch1 : 15|16@0- (1,0) [0|0] \"\" H\n SG_ ch2 : 31|16@0- (1,0) [0|0] \"\" H\n SG_ ch3 : 47|16@0- (1,0) [0|0] \"\" H\n SG_ ovr_ch1 : 56|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch2 : 57|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch3 : 58|1@0+ (1,0) [0|0] \"\" H\n\
        BO_ 289 ACC_B: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ ch4 : 15|16@0- (1,0) [0|0] \"\" H\n SG_ ch5 : 31|16@0- (1,0) [0|0] \"\" H\n SG_ ch6 : 47|16@0- (1,0) [0|0] \"\" H\n SG_ ovr_ch4 : 56|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch5 : 57|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch6 : 58|1@0+ (1,0) [0|0] \"\" H\n\
        BO_ 290 ACC_C: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ ch7 : 15|16@0- (1,0) [0|0] \"\" H\n SG_ ch8 : 31|16@0- (1,0) [0|0] \"\" H\n SG_ resolver : 47|16@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch7 : 56|1@0+ (1,0) [0|0] \"\" H\n SG_ ovr_ch8 : 57|1@0+ (1,0) [0|0] \"\" H\n SG_ los : 60|1@0+ (1,0) [0|0] \"\" H\n SG_ dos : 61|1@0+ (1,0) [0|0] \"\" H\n SG_ lot : 62|1@0+ (1,0) [0|0] \"\" H\n\
        BO_ 291 TIME: 8 B\n SG_ seq : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ board_time : 39|32@0+ (1,0) [0|0] \"\" H\n\
        BO_ 303 STATUS: 8 B\n SG_ fw_major : 7|8@0+ (1,0) [0|0] \"\" H\n SG_ fw_minor : 15|8@0+ (1,0) [0|0] \"\" H\n SG_ sample_rate : 23|16@0+ (1,0) [0|0] \"\" H\n SG_ state : 39|8@0+ (1,0) [0|0] \"\" H\n SG_ error_count : 47|8@0+ (1,0) [0|0] \"\" H\n";
    let dbc = Dbc::parse(text).unwrap();
    let map = CanMap {
        motor_command_message: None,
        motor_feedback_message: None,
        ..CanMap::default()
    };
    let l = CanLayout::new(&dbc, &map, None).unwrap();
    let enc = CanEncoder::new(l.clone());
    let s = sample(5, 10_000);
    let [a, ..] = enc.encode_sample(&s).unwrap();
    // ch1 = 1000 = 0x03E8 big-endian in bytes 1–2.
    assert_eq!(
        a.data,
        [0x05, 0x03, 0xE8, 0xFC, 0x18, 0x00, 0x02, 0b0000_0001]
    );
    let t = enc.encode_time(5, 0x0102_0304);
    assert_eq!(t.data, [5, 0, 0, 0, 0x01, 0x02, 0x03, 0x04]);
    let mut d = CanDecoder::with_defaults(l);
    let mut frames = vec![t];
    frames.extend(enc.encode_sample(&s).unwrap());
    let got = samples(&run(&mut d, &frames));
    assert_eq!(
        got.iter().map(|s| s.raw).collect::<Vec<_>>(),
        [RawSample {
            board_time_us: 0x0102_0304,
            ..s
        }]
    );
    assert!(matches!(
        enc.encode_motor_feedback(&MotorFeedback {
            hip_angle_urad: 0,
            hip_velocity_mradps: 0,
            state: 0,
            counter: None
        }),
        Err(CanEncodeError::NotMapped(_))
    ));
}

/// After `reset` a decoder reads a new stream as a new decoder with its
/// layout and settings would: nothing of the old stream (totals, a half
/// sample, the TIME reference, the rate a STATUS set) carries over.
#[test]
fn reset_forgets_the_old_stream() {
    let enc = CanEncoder::new(layout());
    let config = CanConfig {
        nominal_fs_hz: 250.0,
        max_samples_awaiting_time: 4,
    };
    let status = BoardStatus {
        fw_major: 1,
        fw_minor: 0,
        fs_hz: 1000,
        state: 1,
        error_count: 0,
    };
    let mut old = vec![
        enc.encode_status(&status).unwrap(),
        enc.encode_time(7, 99_000),
    ];
    old.extend(enc.encode_sample(&sample(7, 99_000)).unwrap());
    old.push(enc.encode_sample(&sample(8, 100_000)).unwrap()[0]);
    // The new stream: two samples without a TIME frame, then the end.
    let new: Vec<CanFrame> = [sample(3, 0), sample(4, 4000)]
        .iter()
        .flat_map(|s| enc.encode_sample(s).unwrap())
        .collect();
    let mut reused = CanDecoder::new(layout(), config).unwrap();
    run(&mut reused, &old);
    reused.push(&old[0], None); // queued, never polled
    assert_eq!(reused.fs_hz(), 1000.0);
    reused.reset();
    assert_eq!(reused.poll(), None);
    assert_eq!(reused.fs_hz(), 250.0);
    assert!(reused.stats().is_clean());
    assert_eq!(reused.stats().frames, 0);
    let mut fresh = CanDecoder::new(layout(), config).unwrap();
    let mut want = run(&mut fresh, &new);
    fresh.finish_with(&mut |e| want.push(e));
    let mut got = run(&mut reused, &new);
    reused.finish_with(&mut |e| got.push(e));
    assert_eq!(got, want);
    assert_eq!(reused.stats(), fresh.stats());
    // Without a TIME frame in the new stream, no sample gets a board time.
    assert!(samples(&got).is_empty());
}
