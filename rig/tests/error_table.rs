//! `rig error-table` at the process boundary: the JSON's shape, determinism
//! by seed, and each row against the paper (Willemsen, Frigo & Boom 1991):
//! within a factor of two of the paper's figure, or, for a row
//! docs/error-table.md explains, within the bound the doc derives —
//! computed here from the simulated motion's truth, not from the command's
//! output.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use std::path::Path;
use std::process::Stdio;

use estimator::G_MPS2;
use serde_json::Value;
use sim::{BoardModel, FreeSwingParams, MockConfig, Scenario, Simulation};

/// The motion docs/error-table.md names: a free swing released from
/// θ1 = 20°, ψ = 45°, statistics from the release (4 s) to 11 s.
const RELEASE_DEG: (f64, f64) = (20.0, 45.0);
const WINDOW_S: (f64, f64) = (4.0, 11.0);
/// Noise, quantisation and the anti-alias filter's departure from a pure
/// delay on the default board: each well under 2 mrad per sample
/// (docs/theory.md: about 0.4 mrad rms of noise).
const FLOOR_RAD: f64 = 0.003;

fn spawn(json: &Path, seed: Option<u64>) -> std::process::Child {
    let mut c = common::rig();
    c.arg("error-table").arg("--json").arg(json);
    if let Some(s) = seed {
        c.arg("--seed").arg(s.to_string());
    }
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    c.spawn().expect("rig runs")
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

fn row<'a>(rows: &'a [Value], needle: &str) -> &'a Value {
    let found: Vec<&Value> = rows
        .iter()
        .filter(|r| r["name"].as_str().unwrap().contains(needle))
        .collect();
    assert_eq!(found.len(), 1, "one row named …{needle}…");
    found[0]
}

/// The motion's truth per sample of the window: the knee's specific force
/// `|f_K|`, and each bar's `|G| = √(θ̈² + θ̇⁴)` (the gradient of the rigid
/// bar's acceleration along it, per metre) and `|θ̇|`, lower then upper.
struct Truth {
    knee_mps2: f64,
    grad: [f64; 2],
    rate: [f64; 2],
}

fn motion_truth() -> Vec<Truth> {
    let scenario = Scenario::FreeSwing(FreeSwingParams {
        theta1_rad: RELEASE_DEG.0.to_radians(),
        psi_rad: RELEASE_DEG.1.to_radians(),
        ..FreeSwingParams::default()
    });
    let config = MockConfig::new(scenario);
    let l1 = config.geometry.upper_length_m();
    let mut sim = Simulation::new(&config).unwrap();
    let mut out = Vec::new();
    while sim.time_s() < WINDOW_S.1 {
        let t = sim.time_s();
        let (_, s) = sim.next_sample();
        if t < WINDOW_S.0 {
            continue;
        }
        // The knee's specific force: L1 (θ̈1 y1 − θ̇1² u1) + g Y.
        let (sn, cs) = s.theta1_rad.sin_cos();
        let (a_t, a_r) = (l1 * s.alpha1_radps2, -l1 * s.omega1_radps.powi(2));
        out.push(Truth {
            knee_mps2: (a_t * cs + a_r * sn).hypot(a_t * sn - a_r * cs + G_MPS2),
            grad: [
                s.alpha2_radps2.hypot(s.omega2_radps.powi(2)),
                s.alpha1_radps2.hypot(s.omega1_radps.powi(2)),
            ],
            rate: [s.omega2_radps.abs(), s.omega1_radps.abs()],
        });
    }
    out
}

/// The doc's bound for distance errors: both sites of a bar in error by
/// the same `e` move the extrapolation point `e` along it, so the bar's knee
/// vector gains `e·G` and turns by at most `asin(e|G|/|f_K|)`; the two bars'
/// turns add at worst. The largest over the window.
fn distance_bound_rad(truth: &[Truth], e_lower_m: f64, e_upper_m: f64) -> f64 {
    truth
        .iter()
        .map(|s| {
            let turn = |e: f64, g: f64| (e.abs() * g / s.knee_mps2).min(1.0).asin();
            turn(e_lower_m, s.grad[0]) + turn(e_upper_m, s.grad[1])
        })
        .fold(0.0, f64::max)
}

#[test]
fn error_table_rows_land_near_the_paper_or_within_the_docs_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let paths = [
        dir.path().join("a.json"),
        dir.path().join("b.json"),
        dir.path().join("c.json"),
    ];
    // Run side by side: the default seed, the same seed given, another seed.
    let children = [
        spawn(&paths[0], None),
        spawn(&paths[1], Some(1)),
        spawn(&paths[2], Some(9)),
    ];
    for c in children {
        let o = c.wait_with_output().unwrap();
        assert!(
            o.status.success(),
            "rig error-table failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(stdout.contains("ω²r"), "the table is printed: {stdout}");
    }
    let text: Vec<String> = paths
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    assert_eq!(text[0], text[1], "the same seed gives the same table");
    let t: Value = serde_json::from_str(&text[0]).unwrap();
    let other: Value = serde_json::from_str(&text[2]).unwrap();
    assert_eq!(t["seed"], 1);
    assert_eq!(other["seed"], 9);
    assert_ne!(
        t["baseline"], other["baseline"],
        "another seed, other noise"
    );

    // Shape.
    let rows = t["rows"].as_array().expect("rows is an array");
    assert_eq!(rows.len(), 6, "one row per source of the paper's table");
    let kinds = ["plus_minus", "about", "less_than", "at_least"];
    for r in rows {
        for key in ["name", "paper", "ours_measure", "board", "settings"] {
            assert!(r[key].is_string(), "{key} in {r}");
        }
        assert!(kinds.contains(&r["paper_kind"].as_str().unwrap()));
        assert!(num(r, "paper_rad") > 0.0);
        let ours = num(r, "ours_rad");
        assert!(ours.is_finite() && ours >= 0.0);
        for part in ["raw", "lowpass"] {
            for key in ["max_abs", "p95_abs", "rms"] {
                let v = num(&r[part], key);
                assert!(
                    (0.0..=std::f64::consts::PI + 1e-9).contains(&v),
                    "{part}.{key}"
                );
            }
        }
        let refused = num(r, "a4_refused_fraction");
        assert!((0.0..=1.0).contains(&refused));
        // The settings are a board file the simulator takes.
        BoardModel::from_toml_str(r["board"].as_str().unwrap())
            .unwrap_or_else(|e| panic!("{}: board does not parse: {e}", r["name"]));
    }
    for key in ["raw", "lowpass"] {
        assert!(num(&t["baseline"][key], "max_abs") < FLOOR_RAD);
    }

    // Independent of the noise: the rows are physics, the seed only noise.
    let other_rows = other["rows"].as_array().unwrap();
    for (a, b) in rows.iter().zip(other_rows) {
        let (x, y) = (num(a, "ours_rad"), num(b, "ours_rad"));
        assert!((x - y).abs() < FLOOR_RAD, "{}: {x} vs {y}", a["name"]);
    }

    let factor_two = |r: &Value| {
        let (paper, ours) = (num(r, "paper_rad"), num(r, "ours_rad"));
        let within = match r["paper_kind"].as_str().unwrap() {
            "plus_minus" | "about" => ours >= paper / 2.0 && ours <= 2.0 * paper,
            "less_than" => ours < 2.0 * paper,
            "at_least" => ours >= paper / 2.0,
            other => panic!("kind {other}"),
        };
        assert_eq!(
            r["within_factor_two"].as_bool(),
            Some(within),
            "{}",
            r["name"]
        );
        within
    };

    // Rigid body, high frequency: the paper's "one radian or more".
    let rigid = row(rows, "rigid-body");
    assert_eq!(rigid["paper_kind"], "at_least");
    assert_eq!(num(rigid, "paper_rad"), 1.0);
    assert!(factor_two(rigid), "{rigid}");
    // The doc: a 5 Hz zero-phase low-pass (|H|² = 1/(1 + (f/5 Hz)⁴)) of the
    // channels leaves of the 1 mm, 15 Hz vibration per site its radial
    // A(2πν)²/82 and its tangential Coriolis 2A(2πν)|θ̇| at 13 Hz or more,
    // times |w_n| + |w_f| = 2 per bar; over the smallest knee vector.
    let truth = motion_truth();
    let min_knee = truth
        .iter()
        .map(|s| s.knee_mps2)
        .fold(f64::INFINITY, f64::min);
    let (amp, w) = (1e-3, std::f64::consts::TAU * 15.0);
    let gain = |f: f64| 1.0 / (1.0 + (f / 5.0f64).powi(4));
    let vib_bound = truth
        .iter()
        .map(|s| {
            let per_bar =
                |rate: f64| 2.0 * (amp * w * w * gain(15.0) + 2.0 * amp * w * rate * gain(13.0));
            ((per_bar(s.rate[0]) + per_bar(s.rate[1])) / min_knee)
                .min(1.0)
                .asin()
        })
        .fold(0.0, f64::max)
        + FLOOR_RAD;
    let channels = num(&rigid["extra"], "vibration_only_lowpass_channels_max_abs");
    assert!(channels < vib_bound, "{channels} vs {vib_bound}");

    // Fixation and non-hinge, low frequency: ±0.03.
    let fix = row(rows, "fixation");
    assert_eq!(num(fix, "paper_rad"), 0.03);
    assert!(factor_two(fix), "{fix}");

    // The 2-D assumption: ±0.04, and the doc's derivation for a held tilt
    // α = ρ on each bar: δψ = sin²α_l cos²φ_l − sin²α_u cos²φ_u, which is
    // sin²10° − sin²5° with both knee vectors radial and never beyond sin²10°.
    let two_d = row(rows, "2-D");
    assert_eq!(num(two_d, "paper_rad"), 0.04);
    assert!(factor_two(two_d), "{two_d}");
    let (s5, s10) = (
        5f64.to_radians().sin().powi(2),
        10f64.to_radians().sin().powi(2),
    );
    let ours = num(two_d, "ours_rad");
    assert!(
        ours > s10 - s5 - FLOOR_RAD && ours < s10 + FLOOR_RAD,
        "2-D: {ours} outside [{}, {}]",
        s10 - s5,
        s10
    );

    // ω²r: < 0.01.
    let w2r = row(rows, "ω²r");
    assert_eq!(num(w2r, "paper_rad"), 0.01);
    assert!(factor_two(w2r), "{w2r}");

    // Average distances: ≈ 0.01, more than a factor of two off; the doc
    // explains it by the size of the distance error this swing is run with.
    let dist = row(rows, "average distances");
    assert_eq!(num(dist, "paper_rad"), 0.01);
    let board = BoardModel::from_toml_str(dist["board"].as_str().unwrap()).unwrap();
    let e: Vec<f64> = board.sites.iter().map(|s| s.distance_error_m).collect();
    assert!(
        e[0] == e[1] && e[2] == e[3],
        "each bar's two sites move together: {e:?}"
    );
    let bound = distance_bound_rad(&truth, e[0], e[2]);
    let ours = num(dist, "ours_rad");
    eprintln!(
        "distance row: ours {ours}, the doc's bound {bound}; vibration {channels} vs {vib_bound}"
    );
    if !factor_two(dist) {
        assert!(
            ours <= bound + FLOOR_RAD && num(&dist["raw"], "max_abs") <= bound + FLOOR_RAD,
            "distances: {ours} beyond the doc's bound {bound}"
        );
    }

    // The total: ±0.07.
    let total = row(rows, "total");
    assert_eq!(num(total, "paper_rad"), 0.07);
    assert!(factor_two(total), "{total}");
}
