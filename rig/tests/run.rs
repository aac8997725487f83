//! `rig run`: the acceptance plan on the simulated rig (passes on the
//! default board, fails on a board four times as noisy, naming the
//! requirements), plan errors naming their line, motions beyond the safety
//! limits refused before anything moves, the run record and the events
//! journal, data quality, Ctrl-C.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{fixture, rig, run, stderr};
use serde_json::Value;

fn acceptance() -> PathBuf {
    fixture("plans/acceptance.toml")
}

fn run_plan(plan: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "run",
        plan.to_str().expect("utf-8"),
        "--source",
        "mock",
        "--out",
        out.to_str().expect("utf-8"),
    ];
    args.extend_from_slice(extra);
    run(&args)
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("valid JSON")
}

fn events(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .expect("events.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect()
}

/// A board file with every channel's noise density `factor` times the
/// ICD's 25 µg/√Hz (2.45e-4 m/s²/√Hz).
fn noisy_board(dir: &Path, factor: f64) -> PathBuf {
    let mut text = String::new();
    for c in 1..=8 {
        text += &format!("[channels.a{c}]\nnoise_density = {}\n\n", 2.45e-4 * factor);
    }
    let path = dir.join(format!("noise{factor}x.toml"));
    std::fs::write(&path, text).expect("board file");
    path
}

/// SHA-256 by coreutils, independent of the crate rig uses.
fn sha256sum(path: &Path) -> String {
    let o = std::process::Command::new("sha256sum")
        .arg(path)
        .output()
        .expect("sha256sum runs");
    String::from_utf8_lossy(&o.stdout)
        .split_whitespace()
        .next()
        .expect("a digest")
        .to_string()
}

#[test]
fn acceptance_passes_on_the_default_board_with_a_complete_run_record() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("run");
    let o = run_plan(
        &acceptance(),
        &out,
        &[
            "--dut",
            "SN-0042",
            "--station",
            "rig-1",
            "--operator",
            "A. Tester",
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let r = json(&out.join("run.json"));
    assert_eq!(r["schema"], "rig.run/1");
    assert_eq!(r["outcome"], "PASS");
    assert_eq!(r["exit_code"], 0);
    assert_eq!(r["stopped"], "completed");
    assert_eq!(
        (&r["dut"], &r["station"], &r["operator"]),
        (
            &Value::from("SN-0042"),
            &Value::from("rig-1"),
            &Value::from("A. Tester")
        )
    );
    // Every measurement of the plan, each PASS with its value inside its limit.
    let plan_text = std::fs::read_to_string(acceptance()).expect("plan");
    let ids_in_plan = plan_text.matches("[[phase.measurement]]").count();
    let ms = r["measurements"].as_array().expect("measurements");
    assert_eq!(ms.len(), ids_in_plan);
    for m in ms {
        assert_eq!(m["outcome"], "PASS", "{m}");
        assert!(m["id"].as_str().expect("id").starts_with("REQ-"), "{m}");
        let v = m["value"].as_f64().expect("a value");
        if let Some(h) = m["high"].as_f64() {
            assert!(v <= h, "{m}");
        }
        if let Some(l) = m["low"].as_f64() {
            assert!(v >= l, "{m}");
        }
    }
    // The delay is the 40 Hz second-order Butterworth's group delay at low
    // frequency, √2/(2π·40 Hz) = 5.627 ms (independent of the code).
    let delay = ms.iter().find(|m| m["what"] == "delay").expect("a delay");
    let want_ms = 2f64.sqrt() / (2.0 * std::f64::consts::PI * 40.0) * 1e3;
    let got_ms = delay["value"].as_f64().expect("value");
    assert!(
        (got_ms - want_ms).abs() < 0.2,
        "delay {got_ms} ms, want {want_ms}"
    );
    // Phases: every one of the plan's, completed, back to back.
    let phases = r["phases"].as_array().expect("phases");
    assert_eq!(phases.len(), plan_text.matches("[[phase]]").count());
    assert!(phases.iter().all(|p| p["completed"] == true));
    for w in phases.windows(2) {
        assert_eq!(w[0]["end_s"], w[1]["start_s"]);
    }
    // Hashes of the plan and the recording, by an independent tool.
    assert_eq!(r["files"]["plan"]["sha256"], sha256sum(&acceptance()));
    let recording = out.join("recording.mcap");
    assert_eq!(r["files"]["recording"]["sha256"], sha256sum(&recording));
    assert_eq!(r["source"]["firmware"], "1.0");
    assert!(r["software"]["version"].is_string() && r["software"]["commit"].is_string());
    assert!(r["start_time"].as_str().expect("start") <= r["end_time"].as_str().expect("end"));
    assert!(!out.join("recording.mcap.partial").exists());

    // The journal: numbered, run_started first and run_ended last, one
    // phase_started per phase, one measurement event per measurement.
    let ev = events(&out);
    for (i, e) in ev.iter().enumerate() {
        assert_eq!(e["n"], i as u64);
    }
    assert_eq!(ev[0]["event"], "run_started");
    assert_eq!(ev.last().expect("events")["event"], "run_ended");
    assert_eq!(ev.last().expect("events")["outcome"], "PASS");
    let count = |name: &str| ev.iter().filter(|e| e["event"] == name).count();
    assert_eq!(count("phase_started"), phases.len());
    assert_eq!(count("measurement"), ids_in_plan);
    assert_eq!((count("teardown_started"), count("teardown_done")), (1, 1));

    // One recording for the whole run, readable: the events on /run/events
    // (all but run_ended, written after it; run_started is in it since the
    // report branch, so reports carry station, DUT and operator), and
    // `rig validate` reads it with its phases.
    let bytes = std::fs::read(&recording).expect("recording");
    let mut on_topic = 0;
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        if m.channel.topic == "/run/events" {
            let e: Value = serde_json::from_slice(&m.data).expect("json");
            assert_eq!(e, ev[on_topic]);
            on_topic += 1;
        }
    }
    assert_eq!(on_topic, ev.len() - 1);
    let v = run(&["validate", recording.to_str().expect("utf-8")]);
    assert_eq!(v.status.code(), Some(0), "{}", stderr(&v));
    let report = String::from_utf8_lossy(&v.stdout);
    assert!(report.contains("phase forced-5hz"), "{report}");
}

#[test]
fn a_board_four_times_as_noisy_fails_naming_the_requirements() {
    let dir = tempfile::tempdir().expect("tmp");
    let board = noisy_board(dir.path(), 4.0);
    let out = dir.path().join("run");
    let o = run_plan(
        &acceptance(),
        &out,
        &["--board", board.to_str().expect("utf-8")],
    );
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let r = json(&out.join("run.json"));
    assert_eq!(
        (r["outcome"].as_str(), r["exit_code"].as_u64()),
        (Some("FAIL"), Some(3))
    );
    let ms = r["measurements"].as_array().expect("measurements");
    let failed: Vec<&str> = ms
        .iter()
        .filter(|m| m["outcome"] == "FAIL")
        .map(|m| m["id"].as_str().expect("id"))
        .collect();
    assert!(failed.contains(&"REQ-ACC-001"), "{failed:?}");
    // Only raw knee errors see the noise: the low-passed errors and the
    // delay (a property of the anti-alias filter) still pass.
    for m in ms {
        if m["outcome"] == "FAIL" {
            assert_eq!(
                (&m["what"], &m["filter"]),
                (&Value::from("knee-rms"), &Value::from("raw")),
                "{m}"
            );
        }
        if m["what"] == "delay" || m["filter"] == "lowpass" {
            assert_eq!(m["outcome"], "PASS", "{m}");
        }
    }
    // The failed requirement is named on standard error and in the findings.
    assert!(stderr(&o).contains("REQ-ACC-001 FAIL"), "{}", stderr(&o));
    assert!(r["findings"]
        .as_array()
        .expect("findings")
        .iter()
        .any(|f| f.as_str().expect("text").starts_with("REQ-ACC-001")));
    assert_eq!(r["files"]["board"]["sha256"], sha256sum(&board));
}

const SMALL: &str = r#"[plan]
name = "small"

[[phase]]
name = "rest"
kind = "rest"
duration_s = 1.0

[[phase.measurement]]
id = "REQ-DQ-001"
what = "lost-fraction"
units = "1"
comparison = "LE"
high = 0.001

[[phase]]
name = "swing"
kind = "free-swing"
theta1_deg = 30
swing_s = 1.0

[[phase.measurement]]
id = "REQ-ACC-001"
what = "knee-rms"
units = "rad"
comparison = "LE"
high = 0.01
"#;

/// Runs `text` as a plan; the output and the `--out` directory.
fn run_text(dir: &Path, text: &str, extra: &[&str]) -> (Output, PathBuf) {
    let plan = dir.join("plan.toml");
    std::fs::write(&plan, text).expect("plan");
    let out = dir.join("out");
    (run_plan(&plan, &out, extra), out)
}

/// Line (1-based) of the first line of `text` that contains `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .expect("needle")
        + 1
}

#[test]
fn plan_errors_name_the_line_and_nothing_is_made() {
    let dir = tempfile::tempdir().expect("tmp");
    for (from, to, needle, says) in [
        (
            "swing_s = 1.0",
            "swing_s = 1.0\nswing_deg = 3",
            "swing_deg",
            "swing_deg",
        ),
        ("high = 0.01", "high = nan", "high = nan", "finite"),
        (
            "high = 0.001",
            "high = -0.001",
            "high = -0.001",
            "impossible",
        ),
        (
            "comparison = \"LE\"\nhigh = 0.01",
            "comparison = \"GELE\"\nlow = 0.02\nhigh = 0.01",
            "high = 0.01",
            "no value can pass",
        ),
        (
            "kind = \"rest\"",
            "kind = \"resting\"",
            "resting",
            "unknown kind",
        ),
        (
            "duration_s = 1.0",
            "duration_s = 1.0\ntheta1_deg = 5",
            "theta1_deg = 5",
            "does not belong",
        ),
        (
            "what = \"knee-rms\"",
            "what = \"knee-rms\"\nunits_ = 1",
            "units_",
            "units_",
        ),
    ] {
        let text = SMALL.replacen(from, to, 1);
        assert_ne!(text, SMALL, "{from}");
        let (o, out) = run_text(dir.path(), &text, &[]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{to}: {e}");
        let line = line_of(&text, needle);
        assert!(
            e.contains(&format!("line {line}:")),
            "{to}: want line {line}: {e}"
        );
        assert!(e.contains(says), "{to}: {e}");
        assert!(!out.exists(), "{to}: nothing may be made for a bad plan");
    }
}

#[test]
fn a_motion_beyond_the_safety_limits_is_refused_before_anything_moves() {
    let dir = tempfile::tempdir().expect("tmp");
    for (from, to, needle) in [
        // Beyond ±75° of θ1.
        ("theta1_deg = 30", "theta1_deg = 80", "theta1_deg = 80"),
        // 30° in a 0.1 s minimum-jerk move peaks at 1.875·0.524/0.1 = 9.8 rad/s:
        // inside; in 0.05 s, 19.6 rad/s, beyond 10 rad/s.
        (
            "theta1_deg = 30",
            "theta1_deg = 30\nmove_s = 0.05",
            "theta1_deg = 30",
        ),
    ] {
        let text = SMALL.replacen(from, to, 1);
        let (o, out) = run_text(dir.path(), &text, &[]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(
            e.contains(&format!("line {}:", line_of(&text, needle))),
            "{e}"
        );
        assert!(e.contains("refused before anything moves"), "{e}");
        assert!(!out.exists(), "nothing may be made: {e}");
    }
    // A forced sine: 20° at 5 Hz peaks at 0.349·2π·5 = 11 rad/s.
    let forced = SMALL.replacen(
        "kind = \"free-swing\"\ntheta1_deg = 30\nswing_s = 1.0",
        "kind = \"forced\"\nsines = [{ frequency_hz = 5, amplitude_deg = 20, duration_s = 2 }]",
        1,
    );
    let (o, out) = run_text(dir.path(), &forced, &[]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains(&format!("line {}:", line_of(&forced, "amplitude_deg"))),
        "{e}"
    );
    assert!(e.contains("hip velocity"), "{e}");
    assert!(!out.exists());
    // A chirp: the simulated rig has no scenario for it, refused before anything moves.
    let chirp = SMALL.replacen(
        "kind = \"free-swing\"\ntheta1_deg = 30\nswing_s = 1.0",
        "kind = \"forced\"\nchirp = { start_hz = 0.5, end_hz = 2, amplitude_deg = 10, duration_s = 4 }",
        1,
    );
    let (o, out) = run_text(dir.path(), &chirp, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("chirp") && stderr(&o).contains("before anything moves"));
    assert!(!out.exists());
}

#[test]
fn a_measurement_that_cannot_be_taken_is_unset_and_the_run_is_data_quality() {
    // A delay needs motion: on a rest phase none can be found.
    let dir = tempfile::tempdir().expect("tmp");
    let text = SMALL.replacen(
        "what = \"lost-fraction\"\nunits = \"1\"\ncomparison = \"LE\"\nhigh = 0.001",
        "what = \"delay\"\nunits = \"s\"\ncomparison = \"LE\"\nhigh = 0.01",
        1,
    );
    let (o, out) = run_text(dir.path(), &text, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let r = json(&out.join("run.json"));
    assert_eq!(r["outcome"], "DATA_QUALITY");
    let m = &r["measurements"][0];
    assert_eq!(
        (m["id"].as_str(), m["outcome"].as_str()),
        (Some("REQ-DQ-001"), Some("UNSET"))
    );
    assert!(m["value"].is_null());
    assert!(
        m["note"].as_str().expect("note").contains("no delay"),
        "{m}"
    );
    assert_eq!(r["measurements"][1]["outcome"], "PASS");
}

#[test]
fn json_prints_the_events_on_stdout_and_an_existing_run_is_not_overwritten() {
    let dir = tempfile::tempdir().expect("tmp");
    let (o, out) = run_text(dir.path(), SMALL, &["--json", "--cal", "plan.toml"]);
    // --cal names a file relative to the working directory: not there.
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let cal = dir.path().join("cal.toml");
    std::fs::write(&cal, "# a calibration\n").expect("cal");
    let (o, out2) = run_text(
        dir.path(),
        SMALL,
        &["--json", "--cal", cal.to_str().expect("utf-8")],
    );
    assert_eq!(out, out2);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let lines: Vec<Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("stdout is JSON lines"))
        .collect();
    assert_eq!(lines, events(&out));
    let r = json(&out.join("run.json"));
    assert_eq!(r["files"]["calibration"]["sha256"], sha256sum(&cal));
    assert_eq!(r["files"]["calibration"]["applied"], false);
    // The same --out again: refused (exit 2), the first run untouched.
    let before = std::fs::read(out.join("run.json")).expect("run.json");
    let (o, _) = run_text(dir.path(), SMALL, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("holds a run already"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(out.join("run.json")).expect("run.json"),
        before
    );
}

/// `rig run` of the acceptance plan paced by the wall clock (37 s), once
/// its journal says the second phase has started.
#[cfg(unix)]
#[allow(clippy::zombie_processes)] // the caller waits for it
fn realtime_run_in_phase_2(out: &Path) -> std::process::Child {
    use std::time::{Duration, Instant};
    let mut child = rig()
        .args([
            "run",
            acceptance().to_str().expect("utf-8"),
            "--source",
            "mock",
            "--realtime",
            "--out",
            out.to_str().expect("utf-8"),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("rig runs");
    let t0 = Instant::now();
    loop {
        let started = std::fs::read_to_string(out.join("events.jsonl"))
            .map(|t| t.matches("\"phase_started\"").count())
            .unwrap_or(0);
        if started >= 2 {
            return child;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the run never reached phase 2");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(unix)]
#[test]
fn after_kill_9_the_journal_says_how_far_it_got_and_the_recording_is_recoverable() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("run");
    let mut child = realtime_run_in_phase_2(&out);
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    // Every line of the journal is whole; it ends inside phase 2.
    let ev = events(&out);
    let phases: Vec<&str> = ev
        .iter()
        .filter(|e| e["event"] == "phase_started")
        .map(|e| e["phase"].as_str().expect("phase"))
        .collect();
    assert!(phases.len() >= 2 && phases[1] == "static", "{phases:?}");
    assert!(ev.iter().all(|e| e["event"] != "run_ended"));
    assert!(!out.join("run.json").exists());
    let partial = out.join("recording.mcap.partial");
    assert!(partial.exists());
    let whole = dir.path().join("whole.mcap");
    let o = run(&[
        "recover",
        partial.to_str().expect("utf-8"),
        "--out",
        whole.to_str().expect("utf-8"),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
}

#[cfg(unix)]
#[test]
fn ctrl_c_aborts_with_teardown_a_finished_recording_and_a_run_record() {
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("run");
    let child = realtime_run_in_phase_2(&out);
    let t0 = Instant::now();
    let kill = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(kill.success());
    let o = child.wait_with_output().expect("rig ends");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(t0.elapsed() < Duration::from_secs(30), "stopped promptly");
    let r = json(&out.join("run.json"));
    assert_eq!(r["outcome"], "ABORTED");
    assert!(
        r["stopped"]
            .as_str()
            .expect("stopped")
            .starts_with("aborted"),
        "{}",
        r["stopped"]
    );
    // The first phase was measured; the ones not reached are UNSET, not PASS.
    let ms = r["measurements"].as_array().expect("measurements");
    assert_eq!(ms[0]["outcome"], "PASS");
    assert_eq!(ms.last().expect("last")["outcome"], "UNSET");
    let ev = events(&out);
    let names: Vec<&str> = ev
        .iter()
        .map(|e| e["event"].as_str().expect("event"))
        .collect();
    let tail = &names[names.len() - 5..];
    assert_eq!(
        tail,
        [
            "stop",
            "phase_ended",
            "teardown_started",
            "teardown_done",
            "run_ended"
        ]
    );
    assert_eq!(ev[ev.len() - 4]["completed"], false);
    assert_eq!(ev[ev.len() - 1]["outcome"], "ABORTED");
    // The recording is finished and readable.
    assert!(!out.join("recording.mcap.partial").exists());
    let bytes = std::fs::read(out.join("recording.mcap")).expect("recording");
    assert!(mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .all(|m| m.is_ok()));
}

#[test]
fn the_full_example_of_docs_sequencer_md_runs() {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/sequencer.md"))
            .expect("docs/sequencer.md");
    let start = doc
        .find("```toml\n[plan]\nname = \"example\"")
        .expect("the example")
        + 8;
    let len = doc[start..].find("```").expect("its end");
    let dir = tempfile::tempdir().expect("tmp");
    let (o, out) = run_text(dir.path(), &doc[start..start + len], &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(json(&out.join("run.json"))["outcome"], "PASS");
}
