//! What the process-boundary tests of the `rig` binary share: running it,
//! its fixtures, the Python cross-check modules and a simulated board on a
//! pseudo-terminal. `RIG_UNDER_TEST=PATH` runs the tests against another
//! build of the binary (one without a fix, to see its test fail).

#![allow(dead_code)] // each test crate uses its own part

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

/// The binary under test.
pub fn rig_path() -> PathBuf {
    std::env::var_os("RIG_UNDER_TEST")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_rig")))
}

pub fn rig() -> Command {
    Command::new(rig_path())
}

pub fn run(args: &[&str]) -> Output {
    rig().args(args).output().expect("rig runs")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures")
        .join(name)
}

/// `rig record --source SOURCE --duration S EXTRA… --out OUT`, as it ran.
pub fn try_record(out: &Path, source: &str, duration: &str, extra: &[&str]) -> Output {
    let mut args = vec!["record", "--source", source, "--duration", duration];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", out.to_str().expect("utf-8 path")]);
    run(&args)
}

/// Records `source` into `dir/name`, which must succeed.
pub fn record_from(
    dir: &Path,
    name: &str,
    source: &str,
    duration: &str,
    extra: &[&str],
) -> PathBuf {
    let out = dir.join(name);
    let o = try_record(&out, source, duration, extra);
    assert!(o.status.success(), "record failed: {}", stderr(&o));
    out
}

/// Whether python3 has `modules`; skipped with a message when not, except
/// under CI, which must have them.
pub fn python_has(modules: &str) -> bool {
    let have = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !have {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must have the Python modules {modules} (.ci/run installs them)"
        );
        eprintln!("skipping: python3 lacks {modules} (pip install {modules})");
    }
    have
}

/// Start `rig mock-board` and return the child and the pty path it printed.
pub fn mock_board(args: &[&str]) -> (Child, String) {
    use std::io::BufRead;
    let mut child = rig()
        .arg("mock-board")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("mock-board starts");
    let stdout = child.stdout.take().expect("piped");
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .expect("the port's path");
    (child, line.trim().to_string())
}

/// One topic of a recording: (log time ns, message JSON).
pub fn topic(recording: &Path, name: &str) -> Vec<(u64, serde_json::Value)> {
    let bytes = std::fs::read(recording).expect("recording");
    mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .map(|m| m.expect("a readable message"))
        .filter(|m| m.channel.topic == name)
        .map(|m| (m.log_time, serde_json::from_slice(&m.data).expect("json")))
        .collect()
}

/// The events journal `dir/events.jsonl`, one JSON object a line.
pub fn events(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .expect("events.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect()
}
