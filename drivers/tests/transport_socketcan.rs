//! `CanBusSource` on SocketCAN against a virtual CAN interface `vcan0`, when the kernel
//! has one. The loopback test plays the board on a second raw socket on the
//! same interface, with payloads laid out by hand from the ICD (section 4).
//!
//! Without CAN support (errno 97) or without `vcan0` (errno 19) the loopback
//! tests print why and pass without checking anything; to run them:
//! `modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0`.
#![cfg(target_os = "linux")]

use std::time::{Duration, Instant};

use acc8r_proto::frame::CanFrame;
use acc8r_proto::icd::{MotorCommand, MotorMode};
use acc8r_proto::stats::ProblemKind;
use drivers::clock::host_time_ns;
use drivers::link::{CanFrameSink, SocketCanConfig, SocketCanSender};
use drivers::transport::{CanBusConfig, CanBusSource};
use drivers::{BoardTimeProvenance, Control, ErrorKind, Layer, Source, SourceEvent};
use sim::wire::{BoardWire, Faults, Link};
use sim::{MockConfig, Scenario, Simulation};
use socketcan::{CanSocket, EmbeddedFrame, Frame, Socket, StandardId};

const IFACE: &str = "vcan0";

/// The board's socket, or `None` (with the reason printed) when this kernel
/// cannot give one.
fn board_socket() -> Option<CanSocket> {
    match CanSocket::open(IFACE) {
        Ok(s) => Some(s),
        Err(e) => {
            eprintln!(
                "skipping: cannot open {IFACE} ({e}, errno {:?}): this kernel has no CAN support or no {IFACE}",
                e.raw_os_error()
            );
            None
        }
    }
}

fn frame(id: u16, data: &[u8]) -> socketcan::CanFrame {
    let id = StandardId::new(id).expect("an 11-bit id");
    socketcan::CanFrame::new(id, data).expect("a classic frame")
}

#[test]
fn opening_a_missing_interface_says_what_to_do() {
    let mut src = CanBusSource::from_spec("can:rigtest-none").expect("a can spec");
    let e = src.start().expect_err("an error");
    eprintln!("{e}");
    assert!(
        e.message.contains("no CAN interface `rigtest-none`")
            || e.message.contains("this kernel has no CAN support"),
        "{e}"
    );
    assert!(matches!(
        e.kind(),
        ErrorKind::Disconnected | ErrorKind::Unsupported
    ));
    assert!(CanBusSource::from_spec("slcan:/dev/x").is_err());
    assert_eq!(
        src.next_event(Duration::ZERO).map_err(|e| e.kind()),
        Err(ErrorKind::NotStarted),
        "a failed start leaves it not started"
    );
    let e = SocketCanSender::open("rigtest-none", Duration::from_millis(10)).expect_err("an error");
    assert!(
        e.message.contains("no CAN interface `rigtest-none`")
            || e.message.contains("this kernel has no CAN support"),
        "{e}"
    );
}

/// The simulated board's frames ([`BoardWire::next_frames`]) through a
/// [`SocketCanSender`] on `vcan0`, received by a [`CanBusSource`]: exactly
/// the simulation's samples.
#[test]
fn vcan_simulated_board_through_the_sender() {
    if board_socket().is_none() {
        return;
    }
    let mut src = CanBusSource::socketcan(
        SocketCanConfig::new(IFACE),
        CanBusConfig::new().expect("config"),
    )
    .expect("source");
    src.start().expect("start");
    let mut sender = SocketCanSender::open(IFACE, Duration::from_millis(100)).expect("sender");
    let config = MockConfig::new(Scenario::parse("free-swing").expect("scenario"));
    let mut wire = BoardWire::new(&config, Link::Can, Faults::none()).expect("wire");
    let mut frames = Vec::new();
    for _ in 0..200 {
        frames.clear();
        wire.next_frames(&mut frames).expect("a sample");
        for f in &frames {
            sender.send_frame(f).expect("send");
        }
    }
    assert_eq!(sender.frames_sent(), 3 * 200 + 2);
    let mut samples = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    while samples.len() < 200 && Instant::now() < deadline {
        if let Some(SourceEvent::Sample(s)) =
            src.next_event(Duration::from_millis(100)).expect("event")
        {
            samples.push(s.raw);
        }
    }
    let mut sim = Simulation::new(&config).expect("simulation");
    let expected: Vec<_> = (0..200).map(|_| sim.next_sample().0).collect();
    assert_eq!(samples, expected, "{}", src.stats());
    assert!(src.stats().is_clean(), "{}", src.stats());
    src.stop().expect("stop");
}

#[test]
fn vcan_loopback_samples_kernel_times_and_commands() {
    let Some(board) = board_socket() else {
        return;
    };
    let mut src = CanBusSource::socketcan(
        SocketCanConfig::new(IFACE),
        CanBusConfig::new().expect("config"),
    )
    .expect("source");
    src.can_tap().expect("a CAN source").keep_frames(100);
    src.start().expect("start");

    // One sample, seq 5: ch1..ch8 = 1, -1, 2, -2, 4096, -4096, 32767, -32768,
    // resolver 0xC000, ch2 overrange (ACC_A bit1) and LOT (ACC_C bit6).
    let before = host_time_ns();
    board
        .write_frame(&frame(0x123, &[5, 0, 0, 0, 0x40, 0x42, 0x0F, 0x00]))
        .expect("TIME");
    board
        .write_frame(&frame(
            0x120,
            &[5, 0x01, 0x00, 0xFF, 0xFF, 0x02, 0x00, 0b010],
        ))
        .expect("ACC_A");
    board
        .write_frame(&frame(
            0x122,
            &[5, 0xFF, 0x7F, 0x00, 0x80, 0x00, 0xC0, 0x40],
        ))
        .expect("ACC_C");
    board
        .write_frame(&frame(0x121, &[5, 0xFE, 0xFF, 0x00, 0x10, 0x00, 0xF0, 0]))
        .expect("ACC_B");
    let deadline = Instant::now() + Duration::from_secs(3);
    let s = loop {
        assert!(Instant::now() < deadline, "no sample");
        match src.next_event(Duration::from_millis(200)).expect("event") {
            Some(SourceEvent::Sample(s)) => break s,
            Some(SourceEvent::BoardTime { seq: 5, .. }) => {}
            Some(other) => panic!("unexpected {other:?}"),
            None => {}
        }
    };
    assert_eq!(s.board_time, BoardTimeProvenance::Measured);
    let after = host_time_ns();
    assert_eq!(s.raw.seq, 5);
    assert_eq!(s.raw.board_time_us, 1_000_000); // 0x000F4240
    assert_eq!(s.raw.counts, [1, -1, 2, -2, 4096, -4096, 32767, -32768]);
    assert_eq!(s.raw.resolver, 0xC000);
    assert_eq!(s.raw.flags, (1 << 1) | (1 << 10));
    let t = s.host_time_ns.expect("a kernel time");
    assert!(
        (before..=after).contains(&t),
        "{t} outside {before}..={after}"
    );
    assert!(src.stats().is_clean(), "{}", src.stats());
    let details = src.info().details;
    assert!(
        details.contains(&("untimestamped_frames".into(), "0".into())),
        "{details:?}"
    );
    let mut tapped = Vec::new();
    src.can_tap().expect("a tap").drain_frames(&mut tapped);
    assert_eq!(tapped.len(), 4);

    // The hip drive's MOTOR_CMD reaches the other socket on the bus.
    src.send_motor(&MotorCommand {
        mode: MotorMode::Position,
        counter: 1,
        setpoint: 100_000,
    })
    .expect("MOTOR_CMD");
    board
        .set_read_timeout(Duration::from_secs(1))
        .expect("timeout");
    let got = board.read_frame().expect("the command frame");
    assert_eq!(got.raw_id(), 0x140);
    let mut expected = vec![2, 1];
    expected.extend(100_000i32.to_le_bytes());
    expected.extend([0, 0]);
    assert_eq!(got.data(), expected.as_slice());

    // An unknown identifier is counted, not fatal.
    src.send_frame(&CanFrame::new(0x7FF, &[]).expect("frame"))
        .expect("send");
    board.write_frame(&frame(0x555, &[1])).expect("write");
    let e = src
        .next_event(Duration::from_millis(500))
        .expect("no error")
        .expect("the problem");
    assert!(
        matches!(&e, SourceEvent::Problem(p) if p.layer == Layer::Can && p.problem.kind == ProblemKind::UnknownId && p.problem.at.offset == 4),
        "{e:?}"
    );
    assert_eq!(src.next_event(Duration::from_millis(100)), Ok(None));
    assert_eq!(src.stats().count(ProblemKind::UnknownId), 1);
    src.stop().expect("stop");
}
