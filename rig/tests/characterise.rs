//! `rig characterise` end to end on the simulated rig at rest (`mock:rest`)
//! with a board file of known errors: noise densities, a bias random walk,
//! a stuck channel and a drifting clock. The figures must come back within
//! 10 % (noise density, random walk) and 1 ppm (drift) of the truth, agree
//! with an independent Welch estimate of the same recording computed here
//! (a direct DFT, no FFT library), and the stuck channel must be flagged.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::{fixture, record_from, run, stderr};
use serde_json::Value;

const G: f64 = 9.80665;
const UG: f64 = G * 1e-6;
const FS: f64 = 250.0;

/// The board: a1 wanders (1e-3 m/s²/√s), a3 less (4e-4), a2 is twice as
/// noisy as the default 2.45e-4 m/s²/√Hz, a5 is stuck, the clock 40 ppm fast.
const BOARD: &str = "\
[channels.a1]
bias_random_walk = 1e-3
[channels.a2]
noise_density = 5e-4
[channels.a3]
bias_random_walk = 4e-4
[channels.a5]
stuck_at = -4096
[clock]
drift_ppm = 40.0
";

fn true_density(i: usize) -> f64 {
    match i {
        1 => 5e-4,
        _ => 2.45e-4,
    }
}

fn characterise(rec: &Path, dir: &Path, extra: &[&str]) -> (Value, std::process::Output) {
    let json = dir.join("c.json");
    let mut args = vec![
        "characterise",
        rec.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    let text = std::fs::read_to_string(&json).unwrap_or_else(|_| panic!("no JSON: {}", stderr(&o)));
    (serde_json::from_str(&text).unwrap(), o)
}

/// Welch written out plainly: segments of `n` with 50 % overlap, mean
/// removed, periodic Hann, a direct DFT at each bin of `[lo, hi]` Hz,
/// one-sided density `2|X|²/(fs Σw²)` averaged over segments and bins.
fn independent_welch(x: &[f64], fs: f64, n: usize, lo: f64, hi: f64) -> f64 {
    let w: Vec<f64> = (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / n as f64).cos())
        .collect();
    let s2: f64 = w.iter().map(|v| v * v).sum();
    let bins: Vec<usize> = (1..n / 2)
        .filter(|&k| {
            let f = k as f64 * fs / n as f64;
            f >= lo && f <= hi
        })
        .collect();
    let (mut total, mut count) = (0.0, 0usize);
    let mut start = 0;
    while start + n <= x.len() {
        let seg = &x[start..start + n];
        let mean = seg.iter().sum::<f64>() / n as f64;
        for &k in &bins {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, (&v, &wi)) in seg.iter().zip(&w).enumerate() {
                let a = -2.0 * std::f64::consts::PI * (k * i % n) as f64 / n as f64;
                re += (v - mean) * wi * a.cos();
                im += (v - mean) * wi * a.sin();
            }
            total += 2.0 * (re * re + im * im) / (fs * s2);
            count += 1;
        }
        start += n / 2;
    }
    (total / count as f64).sqrt()
}

#[test]
fn simulated_board_figures_match_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let board = dir.path().join("board.toml");
    std::fs::write(&board, BOARD).unwrap();
    let rec = record_from(
        dir.path(),
        "rest.mcap",
        "mock:rest",
        "600",
        &[
            "--rate",
            "250",
            "--seed",
            "3",
            "--board",
            board.to_str().unwrap(),
        ],
    );
    let report = dir.path().join("report");
    let spec = fixture("datasheets/default.toml");
    let (j, o) = characterise(
        &rec,
        dir.path(),
        &[
            "--spec",
            spec.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
        ],
    );
    // a2 is above the datasheet's noise density and a5 is stuck: exit 3.
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert_eq!(j["fs_hz"], 250.0);
    assert_eq!(j["samples"], 150_000);

    // Noise density within 10 % of the board's, every working channel. The
    // quantiser adds its own white noise, LSB²/12 per sample (one-sided
    // 2·LSB²/(12 fs)), a few per cent at this rate: with it counted the
    // figure is within 3 % (the estimate's own spread is under 1 %).
    // A bias walk adds its own one-sided density K²/(2π²f²), averaged here
    // over the band's bins.
    let lsb = G / 4096.0;
    let quantiser = 2.0 * lsb * lsb / 12.0 / FS;
    let seg = j["welch_segment_samples"].as_f64().unwrap();
    let inv_f2: Vec<f64> = (1..)
        .map(|k| k as f64 * FS / seg)
        .skip_while(|&f| f < 1.0)
        .take_while(|&f| f <= 10.0)
        .map(|f| 1.0 / (f * f))
        .collect();
    let mean_inv_f2 = inv_f2.iter().sum::<f64>() / inv_f2.len() as f64;
    let walk = |i: usize| match i {
        0 => 1e-3f64,
        2 => 4e-4,
        _ => 0.0,
    };
    for i in (0..8).filter(|&i| i != 4) {
        let c = &j[format!("a{}", i + 1)];
        let nd = c["noise_density_ug_rthz"].as_f64().unwrap() * UG;
        let truth = true_density(i);
        assert!(
            (nd / truth - 1.0).abs() < 0.10,
            "a{}: {nd} vs {truth}",
            i + 1
        );
        let walk_psd = walk(i).powi(2) / (2.0 * std::f64::consts::PI.powi(2)) * mean_inv_f2;
        let with_q = (truth * truth + quantiser + walk_psd).sqrt();
        assert!(
            (nd / with_q - 1.0).abs() < 0.03,
            "a{}: {nd} vs {with_q}",
            i + 1
        );
        assert!(c["noise_band_used_hz"][0].as_f64().unwrap() >= 1.0);
        assert_eq!(c["stuck"], false, "a{}", i + 1);
    }
    // Rate random walk within 10 % where the board has one.
    for (i, k) in [(0usize, 1e-3), (2, 4e-4)] {
        let c = &j[format!("a{}", i + 1)];
        let rw = c["random_walk"]["ug_rts"].as_f64().unwrap() * UG;
        assert!((rw / k - 1.0).abs() < 0.10, "a{}: {rw} vs {k}", i + 1);
        // The same figure in SI, beside it.
        let si = c["random_walk"]["mps2_rts"].as_f64().unwrap();
        assert!((si / rw - 1.0).abs() < 1e-9, "a{}: {si} vs {rw}", i + 1);
        // White noise and a walk only: the floor is √(2NK/√3) with N = n/√2.
        let n = 2.45e-4 / 2f64.sqrt();
        let floor = (2.0 * n * k / 3f64.sqrt()).sqrt();
        let got = c["allan_floor_ug"].as_f64().unwrap() * UG;
        assert!(
            (got / floor - 1.0).abs() < 0.25,
            "a{}: {got} vs {floor}",
            i + 1
        );
        let bi = c["bias_instability_ug"].as_f64().unwrap() * UG;
        assert!((bi * 0.664 / got - 1.0).abs() < 1e-3);
    }
    // The walk-free channels: a random walk far below the walking ones'.
    assert!(j["a4"]["random_walk"]["ug_rts"].as_f64().unwrap() * UG < 1e-4);

    // The stuck channel flagged, failing; a2 fails the datasheet's noise.
    assert_eq!(j["a5"]["stuck"], true);
    assert_eq!(j["a5"]["verdict"], "fail");
    let reasons = j["a5"]["reasons"].to_string();
    assert!(reasons.contains("stuck"), "{reasons}");
    assert_eq!(j["a2"]["verdict"], "fail");
    assert!(j["a2"]["reasons"].to_string().contains("noise density"));
    for ch in ["a1", "a3", "a4", "a6", "a7", "a8"] {
        assert_eq!(j[ch]["verdict"], "pass", "{ch}: {}", j[ch]["reasons"]);
    }

    // The clock: 40 ppm within 1 ppm; board time steps exactly 4000 µs.
    let drift = j["clock"]["drift_ppm"].as_f64().unwrap();
    assert!((drift - 40.0).abs() < 1.0, "{drift}");
    assert_eq!(j["clock"]["jitter_us"], 0.0);
    assert_eq!(j["clock"]["missing_samples"], 0);
    // Allan τ from one sample to a tenth of the record.
    let adev = j["a3"]["adev"].as_array().unwrap();
    assert_eq!(adev[0]["tau_s"], 1.0 / FS);
    let last = adev.last().unwrap()["tau_s"].as_f64().unwrap();
    assert!(last <= 60.0 && last > 30.0, "{last}");
    // Bounded memory, whatever the length.
    assert!(j["analyser_memory_bytes"].as_u64().unwrap() < 4 << 20);

    // The same recording through an independent Welch: within 1 %.
    let rec = rig::recording::read_recording(&rec, false).unwrap();
    let n = j["welch_segment_samples"].as_u64().unwrap() as usize;
    for i in [0usize, 1, 3] {
        let x: Vec<f64> = rec
            .samples
            .iter()
            .map(|(_, m)| f64::from(m.counts[i]) / 4096.0 * G)
            .collect();
        let ours = j[format!("a{}", i + 1)]["noise_density_ug_rthz"]
            .as_f64()
            .unwrap()
            * UG;
        let theirs = independent_welch(&x, FS, n, 1.0, 10.0);
        assert!(
            (ours / theirs - 1.0).abs() < 0.01,
            "a{}: {ours} vs {theirs}",
            i + 1
        );
    }

    // The report folder.
    for f in [
        "psd.svg",
        "allan.svg",
        "characterisation.json",
        "summary.txt",
    ] {
        let text = std::fs::read_to_string(report.join(f)).unwrap();
        assert!(!text.is_empty(), "{f}");
    }
    let allan = std::fs::read_to_string(report.join("allan.svg")).unwrap();
    assert!(allan.contains("Allan deviation σ(τ) (µg)") && allan.contains(">a8<"));
}

#[test]
fn drift_is_measured_on_every_simulated_link() {
    // Host time is the simulation's true time on the decoded links and on
    // `--mock-link none`: a slow clock shows as on hardware.
    let dir = tempfile::tempdir().unwrap();
    let board = dir.path().join("board.toml");
    std::fs::write(&board, "[clock]\ndrift_ppm = -25.0\n").unwrap();
    for link in ["none", "can"] {
        let rec = record_from(
            dir.path(),
            &format!("{link}.mcap"),
            "mock:rest",
            "60",
            &["--mock-link", link, "--board", board.to_str().unwrap()],
        );
        let (j, o) = characterise(&rec, dir.path(), &[]);
        assert_eq!(o.status.code(), Some(0), "{link}: {}", stderr(&o));
        let drift = j["clock"]["drift_ppm"].as_f64().unwrap();
        assert!((drift + 25.0).abs() < 1.0, "{link}: {drift}");
        assert_eq!(j["verdict"], "pass");
    }
}

#[test]
fn bad_datasheets_and_same_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record_from(dir.path(), "r.mcap", "mock:rest", "5", &[]);
    let spec = dir.path().join("s.toml");
    std::fs::write(&spec, "[channels]\nnoise_density = 30\n").unwrap();
    let o = run(&[
        "characterise",
        rec.to_str().unwrap(),
        "--spec",
        spec.to_str().unwrap(),
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("noise_density") && e.contains("line 2"), "{e}");
    std::fs::write(&spec, "[clock]\ndrift_ppm = -3\n").unwrap();
    let o = run(&[
        "characterise",
        rec.to_str().unwrap(),
        "--spec",
        spec.to_str().unwrap(),
    ]);
    assert!(stderr(&o).contains("clock.drift_ppm"), "{}", stderr(&o));
    let o = run(&[
        "characterise",
        rec.to_str().unwrap(),
        "--json",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // A truncated recording: refused, or used with --recover and exit 4.
    let bytes = std::fs::read(&rec).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = run(&["characterise", cut.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--recover"), "{}", stderr(&o));
    let o = run(&["characterise", cut.to_str().unwrap(), "--recover"]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
}
