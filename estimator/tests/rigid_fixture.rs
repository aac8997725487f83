//! The estimator on `fixtures/rigid_motion.csv`: noise-free rigid motion of the
//! nominal rig from an independent Python generator (`fixtures/gen_rigid_csv.py`,
//! see `fixtures/README.md`). Columns are found by header name, in any order;
//! unknown columns are ignored.
//!
//! Expected: `|wrap(ψ̂ − reference)| ≤ 1e-6 rad` on every valid sample, at most
//! 1 % of samples excluded, and only where the knee specific force nearly
//! vanishes. Noise-free data and shortest round-trip floats leave an error of
//! order `U·W·M/|K|` (≈ 1e-13 rad at |K| = 1 m/s²), so 1e-6 is a loose bound;
//! it is the CLI check's threshold.

use std::collections::HashMap;
use std::f64::consts::PI;

use estimator::angle::wrap_pi;
use estimator::{AccelSample, EstimatorConfig, Geometry, Invalid, KneeEstimator};

struct Table {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Table {
    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("column `{name}` missing from {:?}", self.header))
    }
}

/// A minimal parser for the fixture: comma-separated, one header line, every
/// other cell a plain float (no quoting).
fn read_fixture() -> Table {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/rigid_motion.csv");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header line")
        .split(',')
        .map(|h| h.trim().to_string())
        .collect();
    let rows = lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let cells: Vec<f64> = l
                .split(',')
                .map(|c| {
                    c.trim()
                        .parse::<f64>()
                        .unwrap_or_else(|e| panic!("line {}: `{c}`: {e}", i + 2))
                })
                .collect();
            assert_eq!(
                cells.len(),
                header.len(),
                "line {}: {} cells",
                i + 2,
                cells.len()
            );
            cells
        })
        .collect();
    Table { header, rows }
}

#[test]
fn rigid_fixture_matches_reference() {
    let table = read_fixture();
    assert_eq!(table.rows.len(), 3000, "6 s at 500 Hz");
    let t_col = table.col("t");
    let ref_col = table.col("reference");
    let ch: Vec<usize> = (1..=8).map(|i| table.col(&format!("a{i}"))).collect();
    // The fixture's own |K| (generator side), used only to explain exclusions.
    let k_col = table.col("extra_ignored");

    let est = KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default());
    let min_force = EstimatorConfig::default().min_specific_force_mps2;
    let (mut worst, mut worst_t) = (0.0f64, f64::NAN);
    let mut excluded: HashMap<&'static str, usize> = HashMap::new();
    let mut prev_t = f64::NEG_INFINITY;
    let mut wraps = 0;
    let mut prev_ref: Option<f64> = None;
    for row in &table.rows {
        let t = row[t_col];
        assert!(t > prev_t, "t not increasing at {t}");
        prev_t = t;
        let reference = row[ref_col];
        assert!(
            reference > -PI && reference <= PI,
            "reference {reference} outside (−π, π]"
        );
        if let Some(p) = prev_ref {
            if (reference - p).abs() > PI {
                wraps += 1;
            }
        }
        prev_ref = Some(reference);

        let mut a = [0.0; 8];
        for (i, &c) in ch.iter().enumerate() {
            a[i] = row[c];
        }
        let e = est.estimate(&AccelSample::new(a));
        let k_fixture = row[k_col];
        match e.valid_psi_rad() {
            Some(psi) => {
                let err = wrap_pi(psi - reference).abs();
                if err > worst {
                    worst = err;
                    worst_t = t;
                }
                assert!(
                    err <= 1e-6,
                    "t = {t}: ψ̂ = {psi}, reference {reference}, error {err:e}"
                );
                assert!(
                    k_fixture >= min_force * (1.0 - 1e-9),
                    "t = {t}: valid at |K| = {k_fixture}"
                );
            }
            None => {
                let reason = e.invalid.expect("invalid");
                *excluded.entry(reason.kind()).or_default() += 1;
                // Rigid, noise-free: the only legitimate reason is the near free fall.
                assert!(
                    matches!(reason, Invalid::LowSpecificForce { .. }),
                    "t = {t}: excluded for {reason}"
                );
                assert!(
                    k_fixture <= min_force * (1.0 + 1e-9),
                    "t = {t}: excluded at |K| = {k_fixture}"
                );
            }
        }
    }
    let n_excluded: usize = excluded.values().sum();
    println!(
        "rigid fixture: {} samples, worst error {worst:e} rad at t = {worst_t} s, excluded {excluded:?}, {wraps} wraps",
        table.rows.len()
    );
    assert!(
        n_excluded * 100 <= table.rows.len(),
        "{n_excluded} of {} excluded (> 1 %)",
        table.rows.len()
    );
    // The fixture exercises what it claims (fixtures/README.md).
    assert!(
        n_excluded >= 1,
        "the near-free-fall segment excluded nothing"
    );
    assert!(wraps >= 1, "ψ never crosses ±π");
}
