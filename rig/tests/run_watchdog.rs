//! `kill -9` of `rig run` seen from the board's side: `rig mock-board
//! --scenario driven` serves the simulated board and its hip drive on a pty
//! in its own process, `rig run --source serial:PTY` moves the drive through
//! a forced phase and is killed with SIGKILL mid-phase. Nobody sends a
//! MOTOR_CMD any more, so the drive's own watchdog (ICD section 6: no new
//! command for 50 ms) must disable it: the board's end summary says when,
//! in board time, and how long after the last command took effect. The
//! drive feedback `rig` recorded before it died shows the drive enabled and
//! commanded, and its events journal says how far the run got.
#![cfg(unix)]

mod common;

use std::io::{BufRead, BufReader, Read};
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{events, rig, run, stderr, topic};

/// The drive's watchdog (ICD section 6), µs of board time.
const WATCHDOG_US: u64 = 50_000;
/// One sample period at the board's default 500 Hz (ICD), µs: the drive
/// looks at its watchdog once per sample instant.
const SAMPLE_US: u64 = 2_000;

/// A rest, then a long forced phase (1 Hz, 20°, 6 s) to be killed in.
const PLAN: &str = r#"[plan]
name = "watchdog"

[[phase]]
name = "rest"
kind = "rest"
duration_s = 1.0

[[phase]]
name = "forced"
kind = "forced"
sines = [{ frequency_hz = 1, amplitude_deg = 20, duration_s = 6 }]

[[phase.measurement]]
id = "REQ-ACC-001"
what = "knee-rms"
units = "rad"
comparison = "LE"
high = 0.01
"#;

/// The number after `prefix` in `line` (digits, up to the next space).
fn number_after(line: &str, prefix: &str) -> u64 {
    let rest = &line[line
        .find(prefix)
        .unwrap_or_else(|| panic!("{prefix:?} in {line:?}"))
        + prefix.len()..];
    rest.split(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|d| d.parse().ok())
        .unwrap_or_else(|| panic!("a number after {prefix:?} in {line:?}"))
}

#[test]
fn kill_9_of_rig_leaves_the_drive_watchdog_to_disable_it_50_ms_after_the_last_command() {
    let dir = tempfile::tempdir().expect("tmp");
    let plan = dir.path().join("plan.toml");
    std::fs::write(&plan, PLAN).expect("plan");
    let out = dir.path().join("run");

    // The board outlives rig by a few seconds, then ends by itself.
    let mut board = rig()
        .args(["mock-board", "--scenario", "driven", "--duration", "12"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("mock-board starts");
    let mut path = String::new();
    BufReader::new(board.stdout.take().expect("piped"))
        .read_line(&mut path)
        .expect("the port's path");
    let path = path.trim().to_string();
    assert!(path.starts_with("/dev/"), "{path:?}");

    let mut host = rig()
        .args([
            "run",
            plan.to_str().expect("utf-8"),
            "--source",
            &format!("serial:{path}"),
            "--out",
            out.to_str().expect("utf-8"),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("rig runs");
    // Kill it 1.5 s (wall clock, the board is paced) into the forced phase.
    let t0 = Instant::now();
    loop {
        let forced = std::fs::read_to_string(out.join("events.jsonl"))
            .is_ok_and(|t| t.contains("\"phase\":\"forced\""));
        if forced {
            break;
        }
        if t0.elapsed() > Duration::from_secs(30) || host.try_wait().expect("wait").is_some() {
            let _ = host.kill();
            let _ = host.wait();
            let _ = board.kill();
            let _ = board.wait();
            panic!("the run never reached its forced phase");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1500));
    host.kill().expect("SIGKILL");
    let _ = host.wait();

    let mut board_err = String::new();
    board
        .stderr
        .take()
        .expect("piped")
        .read_to_string(&mut board_err)
        .expect("board stderr");
    let status = board.wait().expect("board ends");
    assert!(status.success(), "{board_err}");

    // The journal: cut off inside the forced phase, no end.
    let ev = events(&out);
    let phases: Vec<&str> = ev
        .iter()
        .filter(|e| e["event"] == "phase_started")
        .map(|e| e["phase"].as_str().expect("phase"))
        .collect();
    assert_eq!(phases, ["rest", "forced"], "{ev:?}");
    assert!(ev
        .iter()
        .all(|e| e["event"] != "run_ended" && e["event"] != "phase_ended" || e["phase"] == "rest"));
    assert!(!out.join("run.json").exists());

    // What rig recorded before it died: the drive enabled and commanded.
    let whole = dir.path().join("whole.mcap");
    let o = run(&[
        "recover",
        out.join("recording.mcap.partial").to_str().expect("utf-8"),
        "--out",
        whole.to_str().expect("utf-8"),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let feedback = topic(&whole, "/drive/feedback");
    let commands = topic(&whole, "/drive/command");
    let (_, last_feedback) = feedback.last().expect("feedback");
    assert!(
        feedback.len() > 500 && last_feedback["state"].as_u64() == Some(1),
        "the drive enabled to the end of what was recorded: {last_feedback}"
    );
    let (_, last_command) = commands.last().expect("commands");
    assert_eq!(last_command["mode"], "position", "{last_command}");
    let last_command_us = last_command["board_time_us"]
        .as_u64()
        .expect("the board time the command answered");

    // The board's side: exactly one watchdog trip, 50 ms (one sample
    // period's resolution) after the last command took effect, and after
    // everything rig recorded.
    let line = board_err
        .lines()
        .find(|l| l.contains("watchdog tripped"))
        .unwrap_or_else(|| panic!("no watchdog line: {board_err}"));
    let tripped_us = number_after(line, "at board time ");
    let last_us = number_after(line, "after the last command (at ");
    assert!(line.ends_with("trips: 1"), "{line}");
    let gap_us = tripped_us - last_us;
    assert!(
        (WATCHDOG_US..WATCHDOG_US + SAMPLE_US).contains(&gap_us),
        "tripped {gap_us} µs after the last command: {line}"
    );
    // A command takes effect at the sample after the one it answered.
    assert!(
        last_us >= last_command_us + SAMPLE_US,
        "the drive's last command ({last_us} µs) is before the last one rig recorded ({last_command_us} µs)"
    );
}
