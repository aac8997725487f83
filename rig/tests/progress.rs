//! The progress of `rig record` and `rig validate`: drawn on a terminal
//! (standard error on a pseudo-terminal), absent when standard error is a
//! pipe, and with `--progress-json` JSON lines on standard output that carry
//! the figures, checked against independent counts (duration × rate, the
//! file's size, the recorder's own summary, the `--json` report).

mod common;

use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{rig, stderr};
use serde_json::Value;
use serialport::SerialPort;

/// Runs `rig ARGS` with standard error on a new pseudo-terminal; what the
/// terminal received, and the exit status.
fn on_a_terminal(args: &[&str], dir: &Path) -> (String, std::process::ExitStatus) {
    let (mut master, slave) = serialport::TTYPort::pair().expect("a pty pair");
    let name = slave.name().expect("the pty's name");
    let tty = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&name)
        .expect("the pty opens");
    let mut child = rig()
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(tty))
        .spawn()
        .expect("rig runs");
    // The pty stays open on this side until rig has ended and all it
    // wrote is read (a hung-up pty loses what was not read).
    master
        .set_timeout(Duration::from_millis(100))
        .expect("a read timeout");
    let mut seen = Vec::new();
    let mut buf = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        match master.read(&mut buf) {
            Ok(n) if n > 0 => seen.extend_from_slice(&buf[..n]),
            _ => {
                if let Some(status) = child.try_wait().expect("waits") {
                    // What is still in the pty's buffer.
                    while let Ok(n) = master.read(&mut buf) {
                        if n == 0 {
                            break;
                        }
                        seen.extend_from_slice(&buf[..n]);
                    }
                    break status;
                }
                assert!(Instant::now() < deadline, "rig did not end");
            }
        }
    };
    drop(slave);
    (String::from_utf8_lossy(&seen).into_owned(), status)
}

/// Runs `rig ARGS` in `dir` with its streams on pipes; it must succeed.
fn on_a_pipe(args: &[&str], dir: &Path) -> std::process::Output {
    let o = rig()
        .args(args)
        .current_dir(dir)
        .output()
        .expect("rig runs");
    assert!(o.status.success(), "{}", stderr(&o));
    o
}

/// Each of `wants` is in what the terminal got.
fn drawn(seen: &str, wants: &[&str]) {
    for want in wants {
        assert!(seen.contains(want), "{want:?} not drawn in {seen:?}");
    }
}

/// Standard output as JSON lines, each parsed; every line must be one.
fn json_lines(stdout: &[u8]) -> Vec<Value> {
    let text = String::from_utf8(stdout.to_vec()).expect("utf-8");
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

/// Every line has `n` (0, 1, … in order), `time`, `run_s` and `event`, as
/// `rig run --json`'s events do.
fn check_form(lines: &[Value]) {
    assert!(!lines.is_empty());
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l["n"].as_u64(), Some(i as u64), "{l}");
        let time = l["time"].as_str().expect("time");
        assert!(time.ends_with('Z') && time.len() == 24, "{time}");
        assert!(l["run_s"].is_null() || l["run_s"].is_f64(), "{l}");
        assert!(l["event"].is_string(), "{l}");
    }
}

fn events<'a>(lines: &'a [Value], name: &str) -> Vec<&'a Value> {
    lines.iter().filter(|l| l["event"] == name).collect()
}

#[test]
fn record_draws_its_progress_on_a_terminal_and_nothing_on_a_pipe() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "record",
        "--source",
        "mock:free-swing",
        "--duration",
        "5",
        "--out",
        "a.mcap",
    ];
    let (seen, status) = on_a_terminal(&args, dir.path());
    assert!(status.success(), "{seen}");
    // The bar: its phase, figures, and the terminal's escapes that redraw it.
    drawn(
        &seen,
        &[
            "rest (1/4)",
            "samples",
            "knee err",
            "lost 0",
            "problems 0",
            "s left",
        ],
    );
    assert!(seen.contains('\r') && seen.contains("\x1b["), "{seen:?}");
    // Removed before the summary, which follows as before.
    assert!(seen.contains("rig record: 2500 samples"), "{seen:?}");

    // The same on a pipe: the summary lines alone, no escape, no bar.
    let o = on_a_pipe(&args, dir.path());
    let err = stderr(&o);
    assert!(!err.contains('\r') && !err.contains('\x1b'), "{err:?}");
    assert!(!err.contains("knee err"), "{err:?}");
    assert!(
        err.lines().all(|l| l.starts_with("rig record: ")),
        "{err:?}"
    );
    assert!(o.stdout.is_empty());
}

#[test]
fn validate_draws_its_progress_on_a_terminal_and_nothing_on_a_pipe() {
    let dir = tempfile::tempdir().unwrap();
    common::record_from(dir.path(), "a.mcap", "mock:free-swing", "5", &[]);
    let (seen, status) = on_a_terminal(&["validate", "a.mcap"], dir.path());
    assert!(status.success(), "{seen}");
    drawn(
        &seen,
        &[
            "a.mcap: reading",
            "a.mcap: analysing",
            "2500 samples",
            "lost 0",
        ],
    );
    let o = on_a_pipe(&["validate", "a.mcap"], dir.path());
    assert!(o.stderr.is_empty(), "{}", stderr(&o));
}

#[test]
fn record_json_lines_carry_phases_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("a.mcap");
    let o = common::try_record(
        &out,
        "mock:free-swing",
        "5",
        &["--progress-json", "--drop-prob", "0.01", "--seed", "3"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let lines = json_lines(&o.stdout);
    check_form(&lines);
    assert_eq!(lines[0]["event"], "started");
    assert_eq!(lines[0]["source"], "mock:free-swing");
    assert_eq!(lines[0]["duration_s"], 5.0);
    let last = lines.last().unwrap();
    assert_eq!(last["event"], "ended");
    assert_eq!(last["ended_by"], "duration");
    // The scenario's phases, in order (docs/simulation.md: rest, move, hold, free-swing).
    let phases: Vec<&str> = events(&lines, "phase")
        .iter()
        .map(|l| l["phase"].as_str().unwrap())
        .collect();
    assert_eq!(phases, ["rest", "move", "hold", "free-swing"]);
    // The last progress line agrees with the recorder's own summary.
    let progress = events(&lines, "progress");
    let p = progress.last().unwrap();
    for key in [
        "elapsed_s",
        "left_s",
        "duration_s",
        "samples",
        "knee_rms_rad",
        "lost",
        "problems",
        "phase",
    ] {
        assert!(!p[key].is_null(), "{key} missing in {p}");
    }
    let err = stderr(&o);
    let summary = err.lines().next().unwrap();
    let samples = last["samples"].as_u64().unwrap();
    let lost = last["lost"].as_u64().unwrap();
    assert!(
        summary.contains(&format!("rig record: {samples} samples (")),
        "{summary}"
    );
    assert!(summary.contains(&format!(", {lost} lost)")), "{summary}");
    // 5 s at 500 Hz, about 1 % dropped.
    let span = samples + lost;
    assert!((2480..=2500).contains(&span), "{last}");
    assert!(lost > 5 && lost < 60, "{lost}");
    assert!(last["problems"].as_u64().unwrap() > 0, "{last}");
    assert!(p["left_s"].as_f64().unwrap() < 0.01, "{p}");
    // A free swing of the nominal board: the live error is small but not zero.
    let k = last["knee_rms_rad"].as_f64().unwrap();
    assert!(k > 0.0 && k < 0.05, "{k}");
    // Standard error is what it is without the flag.
    assert!(err.lines().all(|l| l.starts_with("rig record: ")), "{err}");
}

#[test]
fn validate_json_lines_carry_bytes_and_the_result() {
    let dir = tempfile::tempdir().unwrap();
    let rec = common::record_from(dir.path(), "a.mcap", "mock:free-swing", "5", &[]);
    let report = dir.path().join("v.json");
    let o = common::run(&[
        "validate",
        rec.to_str().unwrap(),
        "--progress-json",
        "--json",
        report.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines = json_lines(&o.stdout);
    check_form(&lines);
    assert_eq!(lines[0]["event"], "started");
    let stages: Vec<&str> = events(&lines, "stage")
        .iter()
        .map(|l| l["stage"].as_str().unwrap())
        .collect();
    assert_eq!(stages, ["analysing"]);
    let size = std::fs::metadata(&rec).unwrap().len();
    let p = *events(&lines, "progress").last().unwrap();
    assert_eq!(p["bytes_total"].as_u64(), Some(size), "{p}");
    assert_eq!(p["bytes_read"].as_u64(), Some(size), "{p}");
    assert_eq!(p["samples"], 2500);
    let last = lines.last().unwrap();
    assert_eq!(last["event"], "ended");
    assert_eq!(last["outcome"], "pass");
    // The result is the --json report, written by its own path.
    let file: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(last["result"], file);
    // The human report moved to standard error.
    assert!(stderr(&o).contains("validation of"), "{}", stderr(&o));
}

#[test]
fn json_lines_refuse_an_output_on_standard_output() {
    let dir = tempfile::tempdir().unwrap();
    let o = common::try_record(
        Path::new("/dev/stdout"),
        "mock:rest",
        "1",
        &["--progress-json"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("--out") && err.contains("--progress-json"),
        "{err}"
    );
    assert!(o.stdout.is_empty(), "nothing written to standard output");

    let rec = common::record_from(dir.path(), "a.mcap", "mock:rest", "1", &[]);
    let o = common::run(&[
        "validate",
        rec.to_str().unwrap(),
        "--json",
        "/dev/stdout",
        "--progress-json",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("--json") && err.contains("--progress-json"),
        "{err}"
    );
    // Standard output redirected to a file that is also --json.
    let shared = dir.path().join("both.json");
    let file = std::fs::File::create(&shared).unwrap();
    let o = Command::new(common::rig_path())
        .args([
            "validate",
            rec.to_str().unwrap(),
            "--json",
            shared.to_str().unwrap(),
            "--progress-json",
        ])
        .stdout(Stdio::from(file))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // Without the flag a pipe as --out works as before.
    let o = common::try_record(Path::new("/dev/stdout"), "mock:rest", "1", &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(o.stdout.starts_with(b"\x89MCAP"), "the recording on stdout");
}
