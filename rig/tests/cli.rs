//! Process-boundary tests of the `rig` binary: exit codes, `--json` shape,
//! bad-input messages, and the acceptance checks of the foundation issue (#2).
//! Tolerances come from the physics of the simulated board, not from the
//! code's own output.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{fixture, mock_board, python_has, record_from, run, stderr, try_record};

/// Records the simulated `source` (`mock:…`) with `seed` into `dir/name`.
fn record(
    dir: &Path,
    name: &str,
    source: &str,
    seed: u64,
    duration: &str,
    extra: &[&str],
) -> PathBuf {
    let seed = seed.to_string();
    let mut args = vec!["--seed", seed.as_str()];
    args.extend_from_slice(extra);
    record_from(dir, name, source, duration, &args)
}

/// Exit code 2 with a message naming `names` on standard error.
fn assert_usage_error(o: &Output, names: &str) {
    assert_eq!(o.status.code(), Some(2), "{}", stderr(o));
    assert!(stderr(o).contains(names), "{names}: {}", stderr(o));
}

fn validate_json(file: &Path, dir: &Path) -> (Output, serde_json::Value) {
    let json = dir.join("v.json");
    let o = run(&[
        "validate",
        file.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&json).unwrap_or_else(|_| panic!("no json: {}", stderr(&o)));
    (o, serde_json::from_str(&text).expect("valid JSON"))
}

/// Delay of a 2nd-order Butterworth at low frequency, √2/ωc, for the board's 40 Hz filter.
fn anti_alias_delay_s() -> f64 {
    2f64.sqrt() / (2.0 * std::f64::consts::PI * 40.0)
}

fn check_acceptance(v: &serde_json::Value, phase: &str) {
    let p = &v["phases"][phase];
    let raw = p["aligned"]["raw"]["rms"]
        .as_f64()
        .expect("aligned raw rms");
    let lp = p["aligned"]["lowpass"]["rms"]
        .as_f64()
        .expect("aligned lowpass rms");
    let delay = v["aligned"]["delay_s"].as_f64().expect("delay");
    assert!(
        raw <= 0.2f64.to_radians(),
        "{phase}: aligned raw rms {raw} rad"
    );
    assert!(
        lp <= 0.05f64.to_radians(),
        "{phase}: aligned low-pass rms {lp} rad"
    );
    assert!((0.004..=0.007).contains(&delay), "delay {delay} s");
    // Tighter, from the filter's physics: within 0.3 ms of √2/ωc.
    assert!(
        (delay - anti_alias_delay_s()).abs() < 3e-4,
        "delay {delay} s vs {}",
        anti_alias_delay_s()
    );
    assert!(p["samples"].as_u64().unwrap() > 1000);
}

#[test]
fn issue2_free_swing_meets_acceptance() {
    let dir = tempfile::tempdir().unwrap();
    let f = record(dir.path(), "run.mcap", "mock:free-swing", 1, "20", &[]);
    let (o, v) = validate_json(&f, dir.path());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    check_acceptance(&v, "free-swing");
    // JSON shape pinned by the issue.
    for key in [
        "samples",
        "excluded",
        "lowpass_hz",
        "raw",
        "lowpass",
        "aligned",
        "phases",
    ] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    for key in ["mean", "std", "rms", "max_abs", "p95_abs"] {
        assert!(v["raw"][key].is_number(), "raw.{key}");
        assert!(v["lowpass"][key].is_number(), "lowpass.{key}");
    }
    assert_eq!(v["lowpass_hz"].as_f64(), Some(5.0));
    assert!(v["phases"]["rest"]["samples"].as_u64().unwrap() > 900);
    // The resolver zero found from the rest phase is the simulated board's 0.3 rad
    // to within the rest-phase noise (1000 samples) and the resolver LSB.
    let z = v["resolver_zero"]["offset_rad"].as_f64().unwrap();
    assert!((z - 0.3).abs() < 2e-4, "zero offset {z}");
    // The human report prints degrees and radians.
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("rms °") && text.contains("rms rad"), "{text}");
}

#[test]
fn issue2_forced_meets_acceptance() {
    let dir = tempfile::tempdir().unwrap();
    let f = record(dir.path(), "run.mcap", "mock:forced", 1, "20", &[]);
    let (o, v) = validate_json(&f, dir.path());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    check_acceptance(&v, "forced");
}

fn sample_messages(path: &Path) -> Vec<serde_json::Value> {
    let rec = rig::recording::read_recording(path, false).expect("readable");
    rec.samples
        .iter()
        .map(|(_, m)| serde_json::to_value(m).unwrap())
        .collect()
}

#[test]
fn issue2_same_seed_same_samples_other_seed_other_noise() {
    let dir = tempfile::tempdir().unwrap();
    let a = record(dir.path(), "a.mcap", "mock:free-swing", 7, "3", &[]);
    let b = record(dir.path(), "b.mcap", "mock:free-swing", 7, "3", &[]);
    let c = record(dir.path(), "c.mcap", "mock:free-swing", 8, "3", &[]);
    let (ma, mb, mc) = (
        sample_messages(&a),
        sample_messages(&b),
        sample_messages(&c),
    );
    assert_eq!(ma.len(), 1500);
    assert_eq!(ma, mb);
    assert_eq!(ma.len(), mc.len());
    let differing = ma
        .iter()
        .zip(&mc)
        .filter(|(x, y)| x["counts"] != y["counts"])
        .count();
    assert!(differing > ma.len() / 2, "only {differing} samples differ");
}

#[test]
fn estimate_recovers_independent_rigid_motion_csv() {
    // fixtures/rigid_motion.csv: noise-free rigid-body motion computed by
    // fixtures/gen_rigid_csv.py from its own kinematics (see fixtures/README.md).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("est.csv");
    let input = fixture("rigid_motion.csv");
    let o = run(&[
        "estimate",
        "--input",
        input.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,knee,valid,reference,error"));
    let (mut n, mut valid) = (0usize, 0usize);
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        n += 1;
        if f[2] == "1" {
            valid += 1;
            let e: f64 = f[4].parse().unwrap();
            assert!(e.abs() <= 1e-6, "error {e} at t = {}", f[0]);
        } else {
            assert_eq!(f[1], "NaN", "an invalid sample must not carry a number");
        }
    }
    assert!(
        n > 1000 && valid as f64 >= 0.99 * n as f64,
        "{valid} of {n} valid"
    );
}

#[test]
fn usage_error_is_exit_2() {
    assert_eq!(run(&["record", "--source"]).status.code(), Some(2));
    assert_eq!(run(&["frobnicate"]).status.code(), Some(2));
}

#[test]
fn usage_errors_found_after_parsing_are_exit_2_naming_the_flag() {
    // Regression: these exited 1 (a hard failure) although the command line
    // was at fault. None of them may leave a recording behind.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never.mcap");
    for (source, duration, extra, names) in [
        ("mock:free-swing", "0", &[][..], "--duration"),
        ("mock:free-swing", "NaN", &[], "--duration"),
        ("usb:/dev/ttyUSB0", "1", &[], "unknown backend `usb`"),
        ("free-swing", "1", &[], "BACKEND:WHAT"),
        ("mock:jump", "1", &[], "unknown scenario `jump`"),
        ("serial:", "1", &[], "names no serial port"),
        ("mock:free-swing", "1", &["--rate", "50"], "--rate"),
        // Flags that do not apply to the chosen source.
        ("mock:free-swing", "1", &["--baud", "9600"], "--baud"),
        ("mock:forced", "1", &["--bitrate", "500000"], "--bitrate"),
        ("mock:forced", "1", &["--theta1-deg", "10"], "--theta1-deg"),
        ("mock:free-swing", "1", &["--realtime"], "--realtime"),
        ("can:vcan0", "1", &["--seed", "3"], "--seed"),
        (
            "serial:/dev/ttyUSB0",
            "1",
            &["--board", "b.toml"],
            "--board",
        ),
        ("slcan:/dev/ttyUSB0", "1", &["--rate", "500"], "--rate"),
        ("serial:/dev/ttyUSB0", "1", &["--realtime"], "--realtime"),
        ("can:vcan0", "1", &["--realtime"], "--realtime"),
        // File sources: the simulation's and the serial line's flags.
        ("candump:x.log", "1", &["--seed", "3"], "--seed"),
        ("candump:x.log", "1", &["--baud", "9600"], "--baud"),
        ("mcap:r.mcap", "1", &["--board", "b.toml"], "--board"),
        ("mcap:r.mcap", "1", &["--rate", "500"], "--rate"),
        (
            "serial:/dev/ttyUSB0",
            "1",
            &["--candump-out", "x.log"],
            "--candump-out",
        ),
        // Limits: NaN or negative.
        (
            "mock:free-swing",
            "1",
            &["--max-rms-rad", "NaN"],
            "--max-rms-rad",
        ),
        (
            "mock:free-swing",
            "1",
            &["--max-excluded-fraction=-0.5"],
            "--max-excluded-fraction",
        ),
        (
            "mock:free-swing",
            "1",
            &["--max-lost-fraction=-1"],
            "--max-lost-fraction",
        ),
    ] {
        let o = try_record(&out, source, duration, extra);
        assert_usage_error(&o, names);
        assert!(!out.exists(), "{source} {extra:?} wrote a recording");
    }
    // A flag given with a source it applies to is accepted.
    let f = record(
        dir.path(),
        "ok.mcap",
        "mock:free-swing",
        2,
        "1",
        &["--rate", "200", "--theta1-deg", "10"],
    );
    assert_eq!(sample_messages(&f).len(), 200);
}

#[test]
fn validate_limits_and_lowpass_are_checked_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let csv = fixture("rigid_motion.csv");
    let csv = csv.to_str().unwrap();
    for (extra, names) in [
        (&["--max-rms-rad", "NaN"][..], "--max-rms-rad"),
        (&["--max-rms-rad=-0.01"], "--max-rms-rad"),
        (
            &["--max-excluded-fraction", "NaN"],
            "--max-excluded-fraction",
        ),
        (&["--max-lost-fraction=-0.001"], "--max-lost-fraction"),
        (&["--lowpass-hz", "0"], "--lowpass-hz"),
        (&["--lowpass-hz", "1e6"], "--lowpass-hz"),
    ] {
        let mut args = vec!["validate", csv];
        args.extend_from_slice(extra);
        assert_usage_error(&run(&args), names);
        // With several inputs a bad option is one usage error, not one per
        // input (checked before any is read, or gathered after).
        let mut args = vec!["validate", csv, csv, csv];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert_usage_error(&o, names);
        let lines = stderr(&o).lines().filter(|l| l.contains("error")).count();
        assert_eq!(lines, 1, "{}", stderr(&o));
    }
    // Zero and infinite limits are limits: the run is judged against them.
    let f = record(dir.path(), "run.mcap", "mock:free-swing", 1, "6", &[]);
    let f = f.to_str().unwrap();
    let o = run(&["validate", f, "--max-rms-rad", "0"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let o = run(&["validate", f, "--max-rms-rad", "inf"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
}

#[test]
fn mock_board_usage_errors_are_exit_2_and_print_no_port() {
    for (extra, names) in [
        (&["--duration", "0"][..], "--duration"),
        (&["--scenario", "jump"], "unknown scenario `jump`"),
        (&["--rate", "2001"], "--rate"),
        (&["--drop-prob", "1.5"], "--drop-prob"),
        (&["--slcan-open"], "--slcan-open"),
    ] {
        let mut args = vec!["mock-board"];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert_usage_error(&o, names);
        assert!(o.stdout.is_empty(), "{extra:?}: {:?}", o.stdout);
    }
}

#[test]
fn bad_run_metadata_is_an_error_naming_the_key() {
    // A recording whose `rig.run` holds a bad value: validate and an mcap
    // replay both refuse it, naming the key (the replay used to drop it silently).
    let dir = tempfile::tempdir().unwrap();
    let good = record(dir.path(), "good.mcap", "mock:free-swing", 1, "1", &[]);
    let rec = rig::recording::read_recording(&good, false).unwrap();
    for (key, bad) in [("phases", "[{\"name\": 3}]"), ("seed", "minus one")] {
        let path = dir.path().join(format!("bad-{key}.mcap"));
        let mut w = rig::recording::Recorder::create(&path).unwrap();
        let mut meta = rec.metadata[rig::recording::META_RUN].clone();
        meta.insert(key.into(), bad.into());
        w.metadata(rig::recording::META_RUN, meta).unwrap();
        for (t, m) in &rec.samples {
            w.write_sample(*t, m).unwrap();
        }
        w.finish().unwrap();
        let o = run(&["validate", path.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("key `{key}`")),
            "{}",
            stderr(&o)
        );
        let spec = format!("mcap:{}", path.display());
        let o = try_record(&dir.path().join("re.mcap"), &spec, "1", &[]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("key `{key}`")),
            "{}",
            stderr(&o)
        );
    }
}

#[test]
fn bad_inputs_are_exit_1_with_a_message_naming_the_place() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Missing file.
    let o = run(&["validate", d.join("nope.mcap").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("nope.mcap"), "{}", stderr(&o));
    // Rig file with a typo.
    let rig_file = d.join("rig.toml");
    std::fs::write(
        &rig_file,
        rig::config::NOMINAL_RIG_TOML.replace("s3 = 0.10", "s33 = 0.10"),
    )
    .unwrap();
    let out = d.join("x.mcap");
    let o = try_record(
        &out,
        "mock:free-swing",
        "1",
        &["--rig", rig_file.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("rig.toml") && e.contains("s33") && e.contains("line 8"),
        "{e}"
    );
    // CSV with a bad cell.
    let csv = d.join("bad.csv");
    std::fs::write(
        &csv,
        "t,a1,a2,a3,a4,a5,a6,a7,a8,reference\n0,0,0,0,0,0,0,0,0,0\n0.1,0,0,x,0,0,0,0,0,0\n",
    )
    .unwrap();
    let o = run(&["validate", csv.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("bad.csv") && e.contains("line 3") && e.contains("a3"),
        "{e}"
    );
    // A foreign file named .mcap.
    let foreign = d.join("foreign.mcap");
    std::fs::write(&foreign, b"PK\x03\x04 this is a zip, not a recording").unwrap();
    let o = run(&["validate", foreign.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("not an MCAP file"), "{}", stderr(&o));
    // Board file with an unknown key.
    let board = d.join("board.toml");
    std::fs::write(&board, "[channels.a1]\nbias = 0.1\ngian = 1.0\n").unwrap();
    let o = try_record(
        &out,
        "mock:free-swing",
        "1",
        &["--board", board.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("board.toml") && e.contains("gian"), "{e}");
}

#[test]
fn truncated_recording_is_refused_then_recovered_with_exit_4() {
    let dir = tempfile::tempdir().unwrap();
    let f = record(dir.path(), "run.mcap", "mock:free-swing", 3, "8", &[]);
    let bytes = std::fs::read(&f).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = run(&["validate", cut.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("cut.mcap") && stderr(&o).contains("truncated"),
        "{}",
        stderr(&o)
    );
    let o = run(&["validate", cut.to_str().unwrap(), "--recover"]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
}

#[test]
fn accuracy_outside_limits_is_exit_3() {
    // A board with a 0.5 m/s² bias on the near-knee tangential channel of the
    // lower bar tilts the lower knee vector by about 1.5·0.5/g ≈ 0.076 rad,
    // far outside a 0.01 rad limit (the rest-phase zero absorbs only the part
    // at rest, and the error changes with the pose).
    let dir = tempfile::tempdir().unwrap();
    let board = dir.path().join("board.toml");
    std::fs::write(&board, "[channels.a1]\nbias = 0.5\n").unwrap();
    let f = record(
        dir.path(),
        "run.mcap",
        "mock:free-swing",
        1,
        "10",
        &["--board", board.to_str().unwrap()],
    );
    let o = run(&["validate", f.to_str().unwrap(), "--max-rms-rad", "0.0001"]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

#[test]
fn python_mcap_reader_reads_the_recording() {
    // An independent reader (the reference Python implementation) sees the
    // four topics with JSON schemas and as many messages as we wrote.
    if !python_has("mcap") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let f = record(dir.path(), "run.mcap", "mock:forced", 2, "2", &[]);
    let script = r#"
import sys, json
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], "rb") as fh:
    r = make_reader(fh)
    for schema, channel, message in r.iter_messages():
        assert schema.encoding == "jsonschema", schema.encoding
        assert channel.message_encoding == "json"
        json.loads(message.data)
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
    meta = {m.name: m.metadata for m in r.iter_metadata()}
print(json.dumps({"counts": counts, "has_rig": "rig_toml" in meta.get("rig.run", {})}))
"#;
    let o = Command::new("python3")
        .args(["-c", script, f.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for topic in ["/acc8r/sample", "/knee", "/reference", "/truth"] {
        assert_eq!(v["counts"][topic].as_u64(), Some(1000), "{topic}: {v}");
    }
    assert_eq!(v["has_rig"], serde_json::json!(true));
}

#[test]
fn issue3_mcap_replay_reproduces_raw_samples_and_figures() {
    // `--source mcap:FILE` feeds a recording's raw samples through the whole
    // chain again: same raw samples out, same validation.
    let dir = tempfile::tempdir().unwrap();
    let a = record(dir.path(), "a.mcap", "mock:forced", 4, "6", &[]);
    let spec = format!("mcap:{}", a.display());
    let b = record_from(dir.path(), "b.mcap", &spec, "100", &[]);
    assert_eq!(sample_messages(&a), sample_messages(&b));
    let (_, va) = validate_json(&a, dir.path());
    let (_, vb) = validate_json(&b, dir.path());
    assert_eq!(va["phases"], vb["phases"]);
    assert_eq!(va["aligned"], vb["aligned"]);
    // A replay carries only the raw samples (no heartbeats); the new recording
    // says where they came from.
    let rec = rig::recording::read_recording(&b, false).unwrap();
    let run = &rec.metadata[rig::recording::META_RUN];
    assert_eq!(run["source"], spec);
    assert!(rec.status.is_empty());
}

#[test]
fn issue3_candump_from_python_can_and_cantools_decodes_exactly() {
    // Frames encoded by cantools from the DBC and logged by python-can (with
    // its " R" suffix), in a shuffled order within each sample, every 97th
    // sample missing a frame: every whole sample decodes to exactly what was
    // encoded, every broken one is counted as lost, none is invented.
    if !python_has("can, cantools, mcap") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let orig = record(dir.path(), "orig.mcap", "mock:free-swing", 11, "6", &[]);
    let log = dir.path().join("run.log");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/encode_candump.py");
    let o = Command::new("python3")
        .arg(&script)
        .args([
            orig.to_str().unwrap(),
            fixture("acc8r.dbc").to_str().unwrap(),
            log.to_str().unwrap(),
        ])
        .args(["--drop-every", "97", "--seed", "3"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let dropped: Vec<u64> = summary["dropped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert!(dropped.len() > 20);
    assert!(std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .ends_with(" R"));

    let spec = format!("candump:{}", log.display());
    let tap = dir.path().join("tap.log");
    let out = record_from(
        dir.path(),
        "cd.mcap",
        &spec,
        "100",
        &["--candump-out", tap.to_str().unwrap()],
    );
    let want: Vec<serde_json::Value> = sample_messages(&orig)
        .into_iter()
        .filter(|m| !dropped.contains(&m["seq"].as_u64().unwrap()))
        .collect();
    let got = sample_messages(&out);
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        for key in ["seq", "board_time_us", "counts", "resolver", "flags"] {
            assert_eq!(g[key], w[key], "{key} of seq {}", w["seq"]);
        }
    }
    // The loss is counted in the recording's decode record and by the validator.
    let rec = rig::recording::read_recording(&out, false).unwrap();
    let can: serde_json::Value = serde_json::from_str(&rec.metadata["rig.decode"]["can"]).unwrap();
    assert_eq!(can["samples"].as_u64(), Some(want.len() as u64), "{can}");
    let (o, v) = validate_json(&out, dir.path());
    assert_eq!(v["sequence"]["lost"].as_u64(), Some(dropped.len() as u64));
    assert_eq!(
        o.status.code(),
        Some(4),
        "1.6 % lost is below the data-quality limit"
    );
    // --candump-out logged every frame of the input, in order.
    let frames_in = std::fs::read_to_string(&log).unwrap().lines().count();
    assert_eq!(
        std::fs::read_to_string(&tap).unwrap().lines().count(),
        frames_in
    );
}

fn issue3_pty_link(link: &str, backend: &str) {
    // A simulated board on a pseudo-terminal, paced in real time, read by
    // `rig record` through the real serial or SLCAN transport.
    let (mut board, pty) = mock_board(&[
        "--link",
        link,
        "--scenario",
        "free-swing",
        "--seed",
        "1",
        "--duration",
        "15",
    ]);
    assert!(
        pty.starts_with("/dev/"),
        "first line must be the pty path: {pty}"
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.mcap");
    let spec = format!("{backend}:{pty}");
    let tap = dir.path().join("tap.log");
    let mut extra = Vec::new();
    if backend == "slcan" {
        extra.extend_from_slice(&["--candump-out", tap.to_str().unwrap()]);
    }
    let o = try_record(&out, &spec, "7", &extra);
    let _ = board.kill();
    let _ = board.wait();
    assert!(o.status.success(), "{}", stderr(&o));
    let rec = rig::recording::read_recording(&out, false).unwrap();
    assert!(rec.samples.len() >= 3400, "{} samples", rec.samples.len());
    assert!(!rec.status.is_empty(), "board STATUS recorded");
    assert!(
        rec.samples.iter().all(|(_, m)| m.host_time_ns.is_some()),
        "host receive times recorded"
    );
    // Without fault injection nothing is lost or corrupt; joining a running
    // UART stream mid-packet discards bytes up to the first delimiter, which
    // is synchronisation, not an error.
    for (layer, text) in &rec.metadata["rig.decode"] {
        let stats: serde_json::Value = serde_json::from_str(text).unwrap();
        for (kind, c) in stats["problems"].as_object().into_iter().flatten() {
            let n = c["count"].as_u64().unwrap_or(0);
            assert!(
                n == 0 || kind == "garbage_before_sync",
                "{layer}: {kind} {c}"
            );
        }
    }
    let (o, v) = validate_json(&out, dir.path());
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert_eq!(v["sequence"]["lost"].as_u64(), Some(0));
    // As good as in process: the delay of the board's filter and the sub-0.05°
    // low-passed error (the in-process acceptance figures of issue 2).
    let delay = v["aligned"]["delay_s"].as_f64().unwrap();
    assert!((delay - anti_alias_delay_s()).abs() < 3e-4, "delay {delay}");
    let lp = v["aligned"]["lowpass"]["rms"].as_f64().unwrap();
    assert!(lp <= 0.05f64.to_radians(), "aligned low-pass rms {lp}");
    let z = v["resolver_zero"]["offset_rad"].as_f64().unwrap();
    assert!((z - 0.3).abs() < 2e-4, "zero offset {z}");
    // The project's own CAN frames (the simulated board's, as the SLCAN
    // adapter delivered them and --candump-out logged them) decode in
    // cantools, from the DBC in fixtures/, to the values rig recorded.
    if backend == "slcan" && python_has("can, cantools") {
        let script =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/decode_candump.py");
        let o = Command::new("python3")
            .arg(&script)
            .args([
                tap.to_str().unwrap(),
                fixture("acc8r.dbc").to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let theirs: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();

        let ours: Vec<&rig::recording::SampleMsg> = rec.samples.iter().map(|(_, m)| m).collect();
        // The tap logs every frame received, also those that arrived after the
        // duration ended (in the same reads); the recorded samples are its first.
        // (Regression: the tap used to be installed after start(), and lost
        // the frames a SLCAN source received while starting.)
        assert!(
            theirs.len() >= ours.len(),
            "{} vs {}",
            theirs.len(),
            ours.len()
        );
        for (t, m) in theirs.iter().zip(&ours) {
            assert_eq!(t["seq"].as_u64(), Some(m.seq % 256));
            assert_eq!(t["counts"], serde_json::json!(m.counts), "seq {}", m.seq);
            assert_eq!(t["resolver"].as_u64(), Some(u64::from(m.resolver)));
            assert_eq!(t["flags"].as_u64(), Some(u64::from(m.flags)));
        }
    }
}

#[test]
fn issue3_mock_board_uart_read_by_serial_source() {
    issue3_pty_link("uart", "serial");
}

#[test]
fn issue3_mock_board_slcan_read_by_slcan_source() {
    issue3_pty_link("slcan", "slcan");
}

#[test]
fn issue3_port_vanishing_mid_run_ends_cleanly_with_a_readable_recording() {
    // The board disappears after 3 s: `rig record` stops with exit 1 and a
    // message naming the port, and the recording is finished and readable
    // with everything received up to then, none of it invented.
    let (mut board, pty) =
        mock_board(&["--link", "uart", "--seed", "2", "--disconnect-after", "3"]);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.mcap");
    let spec = format!("serial:{pty}");
    let o = try_record(&out, &spec, "20", &[]);
    let _ = board.kill();
    let _ = board.wait();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&pty),
        "the message must name the port: {}",
        stderr(&o)
    );
    let rec = rig::recording::read_recording(&out, false).expect("finished and readable");
    let n = rec.samples.len();
    assert!(
        (300..=1600).contains(&n),
        "{n} samples for about 3 s at 500 Hz"
    );
    for w in rec.samples.windows(2) {
        assert_eq!(w[1].1.seq, w[0].1.seq + 1, "no gap, no repeat");
    }
    assert_eq!(rec.metadata["rig.summary"]["ended_by"], "error");
}

/// The decode record of a recording: layer → its JSON totals.
fn decode_meta(path: &Path) -> std::collections::BTreeMap<String, serde_json::Value> {
    let rec = rig::recording::read_recording(path, false).expect("readable");
    rec.metadata["rig.decode"]
        .iter()
        .map(|(k, v)| (k.clone(), serde_json::from_str(v).expect("decode JSON")))
        .collect()
}

#[test]
fn status_messages_are_stamped_at_their_own_receive_time() {
    // The simulated board sends its STATUS once a second (500 samples at
    // 500 Hz) in the tick of sample seq 0, 500, 1000, …, just before that
    // sample: both arrive at the tick's true time. So a STATUS's log_time is
    // that sample's — not the latest sample's before it (seq 499, …).
    let dir = tempfile::tempdir().unwrap();
    for link in ["uart", "slcan", "can"] {
        let name = format!("{link}.mcap");
        let f = record(
            dir.path(),
            &name,
            "mock:free-swing",
            1,
            "3",
            &["--mock-link", link],
        );
        let rec = rig::recording::read_recording(&f, false).expect("readable");
        // The last STATUS came with the sample that ended the recording
        // (at 3 s), which is not recorded.
        let last_ns = rec.samples.last().expect("samples").0;
        assert!(rec.status.len() >= 2, "{link}: STATUS recorded");
        for (t, _) in rec.status.iter().filter(|(t, _)| *t <= last_ns) {
            let seq = rec.samples.iter().find(|(s, _)| s == t).map(|(_, m)| m.seq);
            assert!(
                seq.is_some_and(|q| q % 500 == 0),
                "{link}: STATUS at {t} ns is at the time of sample {seq:?}"
            );
        }
    }
}

#[test]
fn issue7_the_simulated_rig_runs_through_the_real_decoders() {
    let dir = tempfile::tempdir().unwrap();
    // Default link: the board's UART packets through SerialSource and UartDecoder.
    let f = record(dir.path(), "uart.mcap", "mock:free-swing", 1, "20", &[]);
    let decode = decode_meta(&f);
    let uart = &decode["uart"];
    // 20 s at 500 Hz: 10 000 sample packets plus a STATUS a second, all
    // decoded (the decoder may have yielded the one sample past the end
    // that told record the duration was reached).
    let decoded = uart["samples"].as_u64().unwrap();
    assert!((10_000..=10_001).contains(&decoded), "{uart}");
    assert!(uart["frames"].as_u64().unwrap() >= 10_020, "{uart}");
    // Every sample packet is 31 bytes: type, 26 body bytes and CRC (29), one
    // byte of COBS overhead and the delimiter (ICD section 5).
    assert!(uart["consumed"].as_u64().unwrap() >= 10_000 * 31, "{uart}");
    assert_eq!(sample_messages(&f).len(), 10_000);
    for m in sample_messages(&f) {
        assert_eq!(m["board_time"], "native", "{m}");
    }
    let (o, v) = validate_json(&f, dir.path());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    check_acceptance(&v, "free-swing");

    // CAN: board time from the TIME frames (one a second) and extrapolated between.
    let f = record(
        dir.path(),
        "can.mcap",
        "mock:free-swing",
        1,
        "20",
        &["--mock-link", "can"],
    );
    let decode = decode_meta(&f);
    let decoded = decode["can"]["samples"].as_u64().unwrap();
    assert!((10_000..=10_001).contains(&decoded), "{decoded}");
    let samples = sample_messages(&f);
    let measured = samples
        .iter()
        .filter(|m| m["board_time"] == "measured")
        .count();
    let extrapolated = samples
        .iter()
        .filter(|m| m["board_time"] == "extrapolated")
        .count();
    assert!((20..=21).contains(&measured), "{measured} measured");
    assert_eq!(measured + extrapolated, samples.len());
    let (o, v) = validate_json(&f, dir.path());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    check_acceptance(&v, "free-swing");

    // SLCAN: the adapter's handshake runs against the simulated adapter.
    let f = record(
        dir.path(),
        "slcan.mcap",
        "mock:free-swing",
        1,
        "20",
        &["--mock-link", "slcan"],
    );
    let decode = decode_meta(&f);
    assert!(decode.contains_key("slcan") && decode.contains_key("can"));
    let (o, v) = validate_json(&f, dir.path());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    check_acceptance(&v, "free-swing");
}

#[test]
fn issue7_faults_on_the_link_are_recorded_with_kind_and_position() {
    let dir = tempfile::tempdir().unwrap();
    for (link, layers) in [
        ("uart", &["uart"][..]),
        ("slcan", &["slcan", "can"][..]),
        ("can", &["can"][..]),
    ] {
        let name = format!("{link}.mcap");
        let f = record(
            dir.path(),
            &name,
            "mock:free-swing",
            3,
            "10",
            &[
                "--mock-link",
                link,
                "--corrupt-prob",
                "0.0005",
                "--drop-prob",
                "0.003",
                "--garbage-prob",
                "0.002",
            ],
        );
        let rec = rig::recording::read_recording(&f, false).unwrap();
        let decode = decode_meta(&f);
        assert!(!rec.problems.is_empty(), "{link}: no problems recorded");
        for layer in layers {
            let stats = &decode[*layer];
            let consumed = stats["consumed"].as_u64().unwrap();
            let unit = stats["unit"].as_str().unwrap();
            // Each problem the decoder counted is one message, of its kind.
            for (kind, totals) in stats["problems"].as_object().unwrap() {
                let events = totals["events"].as_u64().unwrap();
                let recorded: Vec<_> = rec
                    .problems
                    .iter()
                    .filter(|(_, p)| p.layer == *layer && p.kind == *kind)
                    .collect();
                assert_eq!(
                    recorded.len() as u64,
                    events,
                    "{link}/{layer}/{kind}: {totals}"
                );
                let first = totals["first"]["offset"].as_u64();
                assert_eq!(recorded.first().map(|(_, p)| p.position), first);
                for (_, p) in recorded {
                    assert!(p.position <= consumed, "{p:?} past {consumed}");
                    assert_eq!(p.position_unit, unit.to_lowercase());
                }
            }
        }
        // Dropped and damaged packets are lost samples, never invented ones.
        let samples = rec.samples.len() as u64;
        assert!(samples < 5000 && samples > 4800, "{link}: {samples}");
    }
}

#[test]
fn issue7_mock_link_and_fault_flags_are_checked_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mcap");
    let o = try_record(&out, "mock:free-swing", "1", &["--mock-link", "usb"]);
    assert_usage_error(&o, "--mock-link usb");
    let o = try_record(
        &out,
        "mock:free-swing",
        "1",
        &["--mock-link", "none", "--drop-prob", "0.1"],
    );
    assert_usage_error(&o, "fault flags");
    let o = try_record(&out, "candump:x.log", "1", &["--mock-link", "uart"]);
    assert_usage_error(&o, "--mock-link");
    let o = try_record(&out, "mock:free-swing", "1", &["--drop-prob", "1.5"]);
    assert_usage_error(&o, "--drop-prob");
    assert!(!out.exists(), "nothing is written on a usage error");
}

#[test]
fn issue9_budget_predicts_the_measured_white_noise_error() {
    // A board whose only error is white noise of 0.05 m/s² per channel, per
    // sample: rig budget's prediction for a spec with those stds on the
    // recording, against the knee error std rig validate measures (raw,
    // delay compensated) — the issue allows ±20 %.
    let dir = tempfile::tempdir().unwrap();
    let mut board = String::new();
    let mut spec = String::new();
    for i in 1..=8 {
        board.push_str(&format!(
            "[channels.a{i}]\nnoise_density = 0.0\nwhite_std = 0.05\n"
        ));
        spec.push_str(&format!("[channels.a{i}]\nstd = 0.05\n"));
    }
    let board_path = dir.path().join("white.toml");
    let spec_path = dir.path().join("spec.toml");
    std::fs::write(&board_path, board).unwrap();
    std::fs::write(&spec_path, spec).unwrap();
    let f = record(
        dir.path(),
        "w.mcap",
        "mock:free-swing",
        4,
        "20",
        &["--board", board_path.to_str().unwrap()],
    );
    let (_, v) = validate_json(&f, dir.path());
    let measured = v["aligned"]["raw"]["std"].as_f64().unwrap();
    let json = dir.path().join("b.json");
    let o = run(&[
        "budget",
        "--spec",
        spec_path.to_str().unwrap(),
        f.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let b: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let predicted = b["predicted"]["std"].as_f64().unwrap();
    assert!(
        (measured / predicted - 1.0).abs() < 0.2,
        "measured {measured} rad, predicted {predicted} rad"
    );
    assert!(b["predicted"]["mean"].as_f64().unwrap().abs() < 1e-12);

    // The sensitivities behind it, analytic and numeric, side by side.
    let json = dir.path().join("s.json");
    let o = run(&[
        "sensitivity",
        f.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for name in [
        "a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8", "s1", "s2", "s3", "s4",
    ] {
        let p = &s["per_unit"][name];
        let (am, an) = (
            p["analytic_mean"].as_f64().unwrap(),
            p["numeric_mean"].as_f64().unwrap(),
        );
        let scale = am.abs().max(p["analytic_std"].as_f64().unwrap());
        assert!((am - an).abs() <= 0.02 * scale, "{name}: {p}");
    }
    // The paper's A13/A14 along the bars: a near tangential channel costs
    // more than its far sibling.
    let mean = |n: &str| s["per_unit"][n]["analytic_mean"].as_f64().unwrap().abs();
    assert!(mean("a1") > mean("a2") && mean("a5") > mean("a6"));
}
