//! `rig run`: the acceptance plan on the simulated rig — one continuous
//! simulation of the board with its hip drive, moved through MOTOR_CMD —
//! (passes on the default board, fails on a board four times as noisy,
//! naming the requirements), plan errors naming their line, motions beyond
//! the rig file's safety limits refused before anything moves, the run
//! record and the events journal, data quality, and fault injection: samples
//! stop, a drive fault, a limit exceeded, Ctrl-C, `kill -9` — each time the
//! recorded drive feedback shows the drive disabled within 50 ms of board
//! time, the recording is readable, and the run record (or the journal)
//! says why.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{events, fixture, rig, run, stderr, topic};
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

/// The drive's watchdog (ICD section 6): every stop must beat it, ns.
const WATCHDOG_NS: u64 = 50_000_000;

/// Log time of the first `/drive/feedback` at or after `from_ns` showing
/// the drive disabled (state bit 0 clear), and its state.
fn disabled_at(recording: &Path, from_ns: u64) -> Option<(u64, u64)> {
    topic(recording, "/drive/feedback")
        .into_iter()
        .find(|(t, m)| *t >= from_ns && m["state"].as_u64().expect("state") & 1 == 0)
        .map(|(t, m)| (t, m["state"].as_u64().expect("state")))
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("valid JSON")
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

    // One continuous simulation moved by the drive: a command per sample
    // with the watchdog counter stepping by one, the feedback at the
    // sample rate, and the drive parked and disabled at the end.
    assert!(
        r["source"]["motion"]
            .as_str()
            .expect("motion")
            .contains("mock:driven"),
        "{}",
        r["source"]["motion"]
    );
    let samples = topic(&recording, "/acc8r/sample");
    let commands = topic(&recording, "/drive/command");
    let feedback = topic(&recording, "/drive/feedback");
    assert!(commands.len() >= samples.len() && feedback.len() + 2 >= samples.len());
    for w in commands.windows(2) {
        let (a, b) = (&w[0].1["counter"], &w[1].1["counter"]);
        assert_eq!(
            b.as_u64().expect("counter"),
            (a.as_u64().expect("counter") + 1) % 256
        );
    }
    // The sequence numbers run on without a restart: one simulation.
    let seqs: Vec<u64> = samples
        .iter()
        .map(|(_, m)| m["seq"].as_u64().expect("seq"))
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1));
    // The forced phases move the hip: at 0.5 Hz, 20°, the feedback's θ1
    // reaches the amplitude (within the servo's few mrad).
    let peak = feedback
        .iter()
        .map(|(_, m)| m["hip_angle_rad"].as_f64().expect("θ1").abs())
        .fold(0.0, f64::max);
    assert!(peak > 40f64.to_radians() - 0.01, "peak θ1 {peak} rad");
    let last = &feedback.last().expect("feedback").1;
    assert_eq!(last["state"].as_u64(), Some(0), "{last}");
    assert!(r["drive"]["stop"].is_null(), "{}", r["drive"]);
    assert_eq!(r["drive"]["disabled_at_end"], true);
    assert!(
        r["safety"]["hip_velocity_max_radps"]
            .as_f64()
            .expect("safety")
            > 0.0,
        "{}",
        r["safety"]
    );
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
    // A forced sine: 25° at 5 Hz peaks at 0.436·2π·5 = 13.7 rad/s, beyond
    // the default safety.hip_velocity_max_radps = 12.
    let forced = small_with(
        "kind = \"forced\"\nsines = [{ frequency_hz = 5, amplitude_deg = 25, duration_s = 2 }]",
    );
    let (o, out) = run_text(dir.path(), &forced, &[]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains(&format!("line {}:", line_of(&forced, "amplitude_deg"))),
        "{e}"
    );
    assert!(
        e.contains("hip velocity") && e.contains("safety.hip_velocity_max_radps"),
        "{e}"
    );
    assert!(!out.exists());
    // The rig file's [safety]: a pose of 30° beyond theta1_max_rad = 0.4 rad
    // (22.9°), the key named with the plan's line.
    let rig_file = dir.path().join("rig.toml");
    std::fs::write(
        &rig_file,
        format!("{}\n[safety]\ntheta1_max_rad = 0.4\n", nominal_rig()),
    )
    .expect("rig file");
    let (o, out) = run_text(
        dir.path(),
        SMALL,
        &["--rig", rig_file.to_str().expect("utf-8")],
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains(&format!("line {}:", line_of(SMALL, "theta1_deg = 30")))
            && e.contains("safety.theta1_max_rad")
            && e.contains("rig.toml")
            && e.contains("refused before anything moves"),
        "{e}"
    );
    assert!(!out.exists());
}

/// SMALL with its second phase's motion (kind and keys) replaced.
fn small_with(motion: &str) -> String {
    SMALL.replacen(
        "kind = \"free-swing\"\ntheta1_deg = 30\nswing_s = 1.0",
        motion,
        1,
    )
}

/// The nominal rig file's text (geometry and sites), to add sections to.
fn nominal_rig() -> &'static str {
    "[geometry]\nupper_length = 0.40\nlower_length = 0.40\n\n[sites]\ns1 = 0.10\ns2 = 0.30\ns3 = 0.10\ns4 = 0.30\n"
}

#[test]
fn a_chirp_runs_on_the_simulated_drive() {
    let dir = tempfile::tempdir().expect("tmp");
    let chirp = small_with("kind = \"forced\"\nchirp = { start_hz = 0.5, end_hz = 2, amplitude_deg = 10, duration_s = 4 }");
    let (o, out) = run_text(dir.path(), &chirp, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // The hip followed it: 10° reached (within the servo's few mrad).
    let fb = topic(&out.join("recording.mcap"), "/drive/feedback");
    let peak = fb
        .iter()
        .map(|(_, m)| m["hip_angle_rad"].as_f64().expect("θ1").abs())
        .fold(0.0, f64::max);
    assert!((peak - 10f64.to_radians()).abs() < 0.01, "peak {peak} rad");
}

/// A plan with a long forced phase (1 Hz, 20°, 6 s after a 1 s rest), for
/// fault injection.
fn forced_plan() -> String {
    small_with(
        "kind = \"forced\"\nsines = [{ frequency_hz = 1, amplitude_deg = 20, duration_s = 6 }]",
    )
}

/// [`forced_plan`] on a board file with `[drive]` `keys`.
fn forced_on_board(dir: &Path, keys: &str) -> (Output, PathBuf) {
    let board = dir.join("board.toml");
    std::fs::write(&board, format!("[drive]\n{keys}\n")).expect("board file");
    run_text(
        dir,
        &forced_plan(),
        &["--board", board.to_str().expect("utf-8")],
    )
}

/// True when every command recorded after `t_ns` is a disable.
fn only_disables_after(recording: &Path, t_ns: u64) -> bool {
    topic(recording, "/drive/command")
        .iter()
        .filter(|(t, _)| *t > t_ns)
        .all(|(_, m)| m["mode"] == "disabled")
}

/// Checks an ERROR run stopped by the guard with `kind`, the recording
/// readable; the stop's board time, ns.
fn stopped_by(out: &Path, o: &Output, kind: &str) -> u64 {
    assert_eq!(o.status.code(), Some(1), "{}", stderr(o));
    let r = json(&out.join("run.json"));
    assert_eq!(r["outcome"], "ERROR", "{}", r["stopped"]);
    assert_eq!(r["drive"]["stop"]["reason"]["kind"], kind, "{}", r["drive"]);
    assert_eq!(r["drive"]["disabled_at_end"], true, "{}", r["drive"]);
    let ev = events(out);
    assert!(ev
        .iter()
        .any(|e| e["event"] == "drive_stopped" && e["kind"] == kind));
    assert!(!out.join("recording.mcap.partial").exists());
    let bytes = std::fs::read(out.join("recording.mcap")).expect("recording");
    assert!(mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .all(|m| m.is_ok()));
    r["drive"]["stop"]["board_time_us"]
        .as_u64()
        .expect("board time")
        * 1000
}

#[test]
fn samples_stopping_disables_the_drive_within_50_ms() {
    let dir = tempfile::tempdir().expect("tmp");
    // 3 s into the 1 Hz sine (rest 1 s): the hip is moving.
    let (o, out) = forced_on_board(dir.path(), "samples_stop_at_s = 4.0");
    let t_stop = stopped_by(&out, &o, "samples_stopped");
    let r = json(&out.join("run.json"));
    assert!(
        r["stopped"]
            .as_str()
            .expect("stopped")
            .contains("samples stopped"),
        "{}",
        r["stopped"]
    );
    // The last sample is the one before 4 s of board time.
    assert!((t_stop as f64 * 1e-9 - 4.0).abs() < 0.01, "{t_stop}");
    let recording = out.join("recording.mcap");
    let (t, state) = disabled_at(&recording, t_stop).expect("the drive disabled");
    assert!(
        t - t_stop <= WATCHDOG_NS,
        "{} ms",
        (t - t_stop) as f64 * 1e-6
    );
    // The host disabled it (no watchdog bit): before the watchdog could.
    assert_eq!(state & 0b100, 0, "state {state:#b}");
    // No motion command after the stop.
    assert!(only_disables_after(&recording, t_stop));
}

#[test]
fn a_drive_fault_stops_the_run_and_the_drive() {
    let dir = tempfile::tempdir().expect("tmp");
    let (o, out) = forced_on_board(dir.path(), "fault_at_s = 3.5");
    stopped_by(&out, &o, "drive_fault");
    let fault_ns = 3_500_000_000;
    let recording = out.join("recording.mcap");
    let (t, state) = disabled_at(&recording, fault_ns).expect("disabled");
    assert!(
        t - fault_ns <= WATCHDOG_NS && state & 0b10 != 0,
        "{t} {state:#b}"
    );
    let first_fault = topic(&recording, "/drive/feedback")
        .into_iter()
        .find(|(_, m)| m["state"].as_u64().expect("state") & 0b10 != 0)
        .expect("the fault bit")
        .0;
    assert!(only_disables_after(&recording, first_fault));
    let r = json(&out.join("run.json"));
    assert!(
        r["stopped"].as_str().expect("stopped").contains("fault"),
        "{}",
        r["stopped"]
    );
}

#[test]
fn a_limit_exceeded_while_running_stops_the_run() {
    // The plan's moves are inside hip_velocity_max_radps = 1.5 rad/s (the
    // 1 s move to 30° peaks at 15/8·0.524 = 0.98 rad/s), but the free
    // swing from 30° passes the bottom at about √(2 g (1 − cos 30°)/l) ≈
    // 2 rad/s for an effective length l of about 0.5 m: the guard sees it in
    // the feedback and stops the run.
    let dir = tempfile::tempdir().expect("tmp");
    let rig_file = dir.path().join("rig.toml");
    std::fs::write(
        &rig_file,
        format!(
            "{}\n[safety]\nhip_velocity_max_radps = 1.5\n",
            nominal_rig()
        ),
    )
    .expect("rig file");
    let (o, out) = run_text(
        dir.path(),
        SMALL,
        &["--rig", rig_file.to_str().expect("utf-8")],
    );
    let t_stop = stopped_by(&out, &o, "limit_exceeded");
    let r = json(&out.join("run.json"));
    let stopped = r["stopped"].as_str().expect("stopped");
    assert!(
        stopped.contains("safety.hip_velocity_max_radps"),
        "{stopped}"
    );
    let recording = out.join("recording.mcap");
    let (t, _) = disabled_at(&recording, t_stop).expect("disabled");
    assert!(t - t_stop <= WATCHDOG_NS);
    // The feedback past the limit, and no motion command after it.
    let over = topic(&recording, "/drive/feedback")
        .into_iter()
        .find(|(_, m)| m["hip_velocity_radps"].as_f64().expect("θ̇1").abs() > 1.5)
        .expect("the limit exceeded")
        .0;
    assert!(only_disables_after(&recording, over));
}

#[test]
fn static_poses_without_a_drive_need_a_terminal() {
    let dir = tempfile::tempdir().expect("tmp");
    let text = small_with("kind = \"static\"\nposes = [{ theta1_deg = 20, hold_s = 1 }]");
    // Standard input is not a terminal here (a null device).
    let (o, out) = run_text(dir.path(), &text, &["--no-drive"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("phase `swing`") && e.contains("not a terminal"),
        "{e}"
    );
    assert!(!out.exists());
    // A free swing needs the drive.
    let (o, _) = run_text(dir.path(), SMALL, &["--no-drive"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no hip drive"), "{}", stderr(&o));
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
    // A file that is no calibration: refused before anything is made.
    let cal = dir.path().join("cal.toml");
    std::fs::write(&cal, "# a calibration\n").expect("cal");
    let (o, _) = run_text(
        dir.path(),
        SMALL,
        &["--json", "--cal", cal.to_str().expect("utf-8")],
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("cal.toml"), "{}", stderr(&o));
    assert!(!out.exists());
    let (o, out2) = run_text(dir.path(), SMALL, &["--json"]);
    assert_eq!(out, out2);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let lines: Vec<Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("stdout is JSON lines"))
        .collect();
    assert_eq!(lines, events(&out));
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
    // The drive was moving (the static poses) and was disabled within 50 ms
    // of board time of the interrupt, by a command (no watchdog bit).
    assert_eq!(r["drive"]["stop"]["reason"]["kind"], "interrupted");
    let t_stop = r["drive"]["stop"]["board_time_us"].as_u64().expect("t") * 1000;
    let recording = out.join("recording.mcap");
    let (t, state) = disabled_at(&recording, t_stop).expect("disabled");
    assert!(
        t - t_stop <= WATCHDOG_NS && state & 0b100 == 0,
        "{t} {state:#b}"
    );
}

#[test]
fn a_calibration_is_applied_and_stored() {
    let dir = tempfile::tempdir().expect("tmp");
    let d = dir.path();
    let poses = common::record_from(d, "poses.mcap", "mock:static-poses", "24", &[]);
    let cal = d.join("cal.toml");
    let o = run(&[
        "calibrate",
        poses.to_str().expect("utf-8"),
        "--out",
        cal.to_str().expect("utf-8"),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let (o, out) = run_text(d, SMALL, &["--cal", cal.to_str().expect("utf-8")]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let r = json(&out.join("run.json"));
    assert_eq!(r["files"]["calibration"]["sha256"], sha256sum(&cal));
    assert_eq!(r["files"]["calibration"]["applied"], true);
    // The calibration's resolver zero, not one from the rest phase.
    assert!(events(&out).iter().all(|e| e["event"] != "resolver_zero"));
    let text = std::fs::read_to_string(&cal).expect("cal");
    let zero: f64 = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("resolver_zero_offset_rad"))
        .and_then(|v| v.trim_start_matches([' ', '=']).split_whitespace().next())
        .expect("resolver_zero_offset_rad in the file")
        .parse()
        .expect("a number");
    assert_eq!(r["resolver_zero_rad"].as_f64(), Some(zero));
    // Stored in the recording, as `rig record --cal` stores it.
    let bytes = std::fs::read(out.join("recording.mcap")).expect("recording");
    let summary = mcap::read::Summary::read(&bytes)
        .expect("summary")
        .expect("a summary");
    assert!(summary
        .metadata_indexes
        .iter()
        .any(|m| m.name == "rig.calibration"));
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

#[test]
fn calibration_residual_says_why_drive_held_poses_cannot_be_fitted() {
    // Held by the hip drive alone the knee hangs free: the lower bar is
    // plumb in every pose (one angle, which could not determine its
    // channels' bias, gain and misalignment even if still), and with the
    // simulated knee's light damping it is not still either: after each
    // move it keeps swinging by more than the rest detector's 0.002 rad
    // resolver range (0.0025–0.0054 rad seen in the holds). Either way
    // the fit cannot be made: the measurement is UNSET with calib's reason,
    // the run is exit 4, and run.json keeps what was found.
    let dir = tempfile::tempdir().expect("tmp");
    let text = small_with("kind = \"static\"\nmove_s = 3.0\nposes = [{ theta1_deg = 20, hold_s = 2 }, { theta1_deg = -20, hold_s = 2 }, { theta1_deg = 40, hold_s = 2 }, { theta1_deg = 0, hold_s = 2 }]")
    .replacen(
        "what = \"knee-rms\"\nunits = \"rad\"\ncomparison = \"LE\"\nhigh = 0.01",
        "what = \"calibration-residual\"\nunits = \"m/s^2\"\ncomparison = \"LE\"\nhigh = 0.01",
        1,
    );
    let (o, out) = run_text(dir.path(), &text, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let r = json(&out.join("run.json"));
    let m = &r["measurements"][1];
    assert_eq!(m["outcome"], "UNSET", "{m}");
    let note = m["note"].as_str().expect("note");
    assert!(note.contains("cannot be fitted"), "{m}");
    let fit = &r["calibration_fit"];
    let found = fit["poses"].as_array().expect("poses").len();
    assert!(found <= 4, "{fit}");
    assert!(
        note.contains(&format!("{found} rest poses found")) || note.contains("lower bar"),
        "{m}"
    );
    assert!(fit["error"].as_str() == Some(note), "{fit}");
}
