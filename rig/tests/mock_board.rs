//! `rig mock-board` as a process: spawn the binary, read the port path from
//! its first line of output, open that pty with `serialport` and decode the
//! UART stream with the protocol decoder.

#![allow(clippy::unwrap_used)]

mod common;

use std::io::{BufRead, BufReader, Read};
use std::process::Stdio;
use std::time::{Duration, Instant};

use acc8r_proto::uart::{UartDecoder, UartEvent};
use acc8r_proto::RawSample;
use sim::{MockConfig, Scenario, Simulation};

#[test]
fn mock_board_binary_streams_uart_to_a_pty() {
    let mut child = common::rig()
        .args([
            "mock-board",
            "--link",
            "uart",
            "--as-fast-as-possible",
            "--duration",
            "2",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let path = line.trim().to_owned();
    assert!(path.starts_with("/dev/"), "first line: {line:?}");

    let mut port = serialport::new(&path, 921_600)
        .timeout(Duration::from_millis(200))
        .open_native()
        .unwrap();
    let mut decoder = UartDecoder::new();
    let (mut samples, mut statuses) = (Vec::new(), 0);
    let mut buf = [0u8; 4096];
    let end = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < end, "the port never went away");
        match port.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => decoder.push_with(&buf[..n], &mut |e| match e {
                UartEvent::Sample(s) => samples.push(s),
                UartEvent::Status(_) => statuses += 1,
                _ => {}
            }),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => break, // the board closed the port
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut rest = String::new();
    stdout.read_to_string(&mut rest).unwrap();
    assert!(rest.is_empty(), "only the path goes to stdout: {rest:?}");

    // 2 s at 500 Hz, seed 1, nominal rig: exactly the simulation's samples.
    let config = MockConfig {
        seed: 1,
        ..MockConfig::new(Scenario::parse("free-swing").unwrap())
    };
    let mut sim = Simulation::new(&config).unwrap();
    let expected: Vec<RawSample> = (0..1000).map(|_| sim.next_sample().0).collect();
    assert_eq!(samples.len(), 1000, "{}", decoder.stats());
    assert_eq!(samples, expected);
    assert_eq!(statuses, 2);
    assert!(decoder.stats().is_clean(), "{}", decoder.stats());
    drop(port);
    assert!(
        !std::path::Path::new(&path).exists(),
        "{path} should vanish with the board"
    );
}

/// `--link can:vcan0` on a machine without CAN (or without `vcan0`): exit 1,
/// a message that says why, nothing on stdout. Where `vcan0` exists the board
/// runs instead, and this only checks that it announced the interface.
#[test]
fn mock_board_binary_on_can_without_can_exits_1_saying_why() {
    let out = common::rig()
        .args(["mock-board", "--link", "can:vcan0", "--duration", "0.5"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.success() {
        eprintln!("skipping the no-CAN check: this machine has a CAN interface vcan0 ({stderr})");
        assert_eq!(stdout, "vcan0\n", "the first line names the interface");
        return;
    }
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stdout.is_empty(), "{stdout:?}");
    if cfg!(target_os = "linux") {
        assert!(
            stderr.contains("this kernel has no CAN support")
                || stderr.contains("no CAN interface `vcan0`"),
            "{stderr}"
        );
    } else {
        assert!(stderr.contains("only on Linux"), "{stderr}");
    }
    assert!(stderr.contains("can:vcan0"), "{stderr}");
}
