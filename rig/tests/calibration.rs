//! Issue 10's checks, end to end through the binary: a simulated board with
//! the issue's errors (fixtures/calibration-board.toml) is recorded in
//! `mock:static-poses` and a free swing, calibrated, and validated with the
//! calibration on other recordings (another seed) of a free swing and of
//! forced motion at 1 Hz. The truth compared against is read from the board
//! file; the tolerances are the issue's. What the poses cannot separate (the
//! lower bar's common misalignment, absorbed by the resolver zero; the
//! lower sites' offsets in that frame) is compared in the form that is
//! determined (docs/calibration.md).

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use std::path::Path;

use common::{fixture, record_from, run, stderr};
use serde_json::Value;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn board_value(board: &toml::Value, table: &str, key: &str, name: &str, default: f64) -> f64 {
    board
        .get(table)
        .and_then(|t| t.get(key))
        .and_then(|t| t.get(name))
        .and_then(as_f64)
        .unwrap_or(default)
}

fn as_f64(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("json written")).expect("json")
}

/// `(low-pass rms, raw rms, excluded fraction)` after delay compensation, rad.
fn validate(rec: &Path, cal: Option<&Path>, json_out: &Path) -> (f64, f64, f64) {
    let mut args = vec!["validate", s(rec), "--json", s(json_out)];
    if let Some(c) = cal {
        args.extend(["--cal", s(c)]);
    }
    let o = run(&args);
    assert!(o.status.code().is_some(), "{}", stderr(&o));
    let v = json(json_out);
    let f = |k: &str| v["aligned"][k]["rms"].as_f64().expect("rms");
    let excluded = v["excluded"].as_f64().unwrap() / v["total"].as_f64().unwrap();
    (f("lowpass"), f("raw"), excluded)
}

#[test]
fn calibration_recovers_the_board_and_brings_the_knee_error_within_the_issue_limits() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let board_path = fixture("calibration-board.toml");
    let board: toml::Value =
        toml::from_str(&std::fs::read_to_string(&board_path).unwrap()).unwrap();
    let b = ["--board", s(&board_path)];
    let with_seed = |seed: &'static str| [b[0], b[1], "--seed", seed];
    let poses = record_from(d, "poses.mcap", "mock:static-poses", "24", &with_seed("1"));
    let swing = record_from(d, "swing.mcap", "mock:free-swing", "14", &with_seed("2"));
    let check_swing = record_from(d, "check.mcap", "mock:free-swing", "14", &with_seed("3"));
    let check_forced = record_from(d, "forced.mcap", "mock:forced", "14", &with_seed("4"));
    let cal = d.join("cal.toml");
    let report = d.join("cal.json");
    let o = run(&[
        "calibrate",
        s(&poses),
        "--swing",
        s(&swing),
        "--out",
        s(&cal),
        "--json",
        s(&report),
        "--check",
        s(&check_swing),
    ]);
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{text}{}", stderr(&o));
    assert!(text.contains("before") && text.contains("after"), "{text}");
    let c = &json(&report)["calibration"];

    // Channels: the issue's tolerances (1 mg, 0.1 %, 0.05°).
    let layout_lower = [true, true, true, true, false, false, false, false];
    let gamma: Vec<f64> = (1..=8)
        .map(|n| board_value(&board, "channels", &format!("a{n}"), "misalignment", 0.0))
        .collect();
    let mean_lower = gamma[..4].iter().sum::<f64>() / 4.0;
    for n in 1..=8 {
        let key = format!("a{n}");
        let got = &c["channels"][&key];
        let bias = board_value(&board, "channels", &key, "bias", 0.0);
        let gain = board_value(&board, "channels", &key, "gain", 1.0);
        let want_gamma = gamma[n - 1] - if layout_lower[n - 1] { mean_lower } else { 0.0 };
        let e_bias = (got["bias_mps2"].as_f64().unwrap() - bias).abs();
        let e_gain = (got["gain"].as_f64().unwrap() / gain - 1.0).abs();
        let e_gamma = (got["misalignment_rad"].as_f64().unwrap() - want_gamma).abs();
        eprintln!(
            "{key}: bias error {:.4} mg, gain {:.5} %, misalignment {:.4}°",
            e_bias / 9.80665e-3,
            e_gain * 100.0,
            e_gamma.to_degrees()
        );
        assert!(e_bias < 1e-3 * 9.80665, "{key} bias error {e_bias}");
        assert!(e_gain < 1e-3, "{key} gain error {e_gain}");
        assert!(
            e_gamma < 0.05f64.to_radians(),
            "{key} misalignment error {e_gamma}"
        );
    }
    // The resolver zero absorbs the lower bar's mean misalignment.
    let zero = board
        .get("resolver")
        .and_then(|r| r.get("zero_offset"))
        .and_then(as_f64)
        .unwrap_or(0.3);
    let e_zero = (c["resolver_zero_offset_rad"].as_f64().unwrap() - (zero + mean_lower)).abs();
    assert!(
        e_zero < 0.05f64.to_radians(),
        "resolver zero error {e_zero}"
    );
    // Sites: distances within 0.5 mm; offsets within 0.5 mm (the lower bar's
    // in its frame turned by the mean lower misalignment: q − s·γ̄).
    let nominal = [0.1, 0.3, 0.1, 0.3];
    for n in 1..=4 {
        let key = format!("s{n}");
        let got = &c["sites"][&key];
        let want_d = nominal[n - 1] + board_value(&board, "sites", &key, "distance_error", 0.0);
        let mut want_q = board_value(&board, "sites", &key, "offset", 0.0);
        if n <= 2 {
            want_q -= want_d * mean_lower;
        }
        let e_d = (got["distance_m"].as_f64().unwrap() - want_d).abs();
        let e_q = (got["offset_m"].as_f64().unwrap() - want_q).abs();
        eprintln!(
            "{key}: distance error {:.3} mm, offset {:.3} mm",
            e_d * 1e3,
            e_q * 1e3
        );
        assert!(e_d < 0.5e-3, "{key} distance error {e_d}");
        assert!(e_q < 0.5e-3, "{key} offset error {e_q}");
    }

    // Knee accuracy on other seeds: ≤ 0.1° low-pass, ≤ 0.25° raw, beside
    // the uncalibrated figures.
    for (name, rec) in [("free swing", &check_swing), ("forced 1 Hz", &check_forced)] {
        let before = validate(rec, None, &d.join("before.json"));
        let after = validate(rec, Some(&cal), &d.join("after.json"));
        eprintln!(
            "{name}: low-pass rms {:.3}° → {:.4}°, raw {:.3}° → {:.4}°, excluded {:.1} % → {:.1} %",
            before.0.to_degrees(),
            after.0.to_degrees(),
            before.1.to_degrees(),
            after.1.to_degrees(),
            before.2 * 100.0,
            after.2 * 100.0
        );
        assert!(
            after.0 <= 0.1f64.to_radians(),
            "{name}: low-pass {}",
            after.0
        );
        assert!(after.1 <= 0.25f64.to_radians(), "{name}: raw {}", after.1);
        // The uncalibrated board is far worse (the issue: 0.70° and 1.70°
        // low-pass for bias and gain alone).
        assert!(
            before.0 > 0.3f64.to_radians(),
            "{name}: uncalibrated {}",
            before.0
        );
    }

    // A recording made with the calibration stores it, and validate uses it.
    let with_cal = record_from(
        d,
        "with_cal.mcap",
        "mock:free-swing",
        "8",
        &[b[0], b[1], "--seed", "5", "--cal", s(&cal)],
    );
    let out = d.join("stored.json");
    let o = run(&["validate", s(&with_cal), "--json", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&out);
    let note = v["context"]["calibration"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    assert!(note.contains("stored calibration"), "{note}");
    assert!(v["aligned"]["lowpass"]["rms"].as_f64().unwrap() <= 0.1f64.to_radians());

    // A calibration for another board is refused.
    let other = record_from(d, "other.mcap", "mock:free-swing", "6", &["--seed", "6"]);
    let o = run(&["validate", s(&other), "--cal", s(&cal)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("another board"), "{}", stderr(&o));
}

#[test]
fn poses_that_cannot_determine_the_lower_bar_are_refused_with_the_poses_to_add() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let board_path = fixture("calibration-board.toml");
    // No knee fixture: the lower bar hangs plumb in every pose.
    let poses = record_from(
        d,
        "free_knee.mcap",
        "mock:static-poses",
        "24",
        &["--board", s(&board_path), "--knee-free"],
    );
    let cal = d.join("cal.toml");
    let o = run(&["calibrate", s(&poses), "--out", s(&cal)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("lower bar") && e.contains("add poses") && e.contains("pose 1"),
        "{e}"
    );
    assert!(!cal.exists(), "no calibration file may be written");
    // Too few poses: a free swing has only its rest and its hold.
    let swing = record_from(
        d,
        "swing.mcap",
        "mock:free-swing",
        "6",
        &["--board", s(&board_path)],
    );
    let o = run(&["calibrate", s(&swing), "--out", s(&cal)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("at least 4"), "{}", stderr(&o));
    // --knee-free is for static-poses only.
    let o = common::try_record(&d.join("x.mcap"), "mock:free-swing", "1", &["--knee-free"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}
