//! The Allan deviation and the Welch PSD against values computed once with
//! allantools and scipy (fixtures/characterise/README.md).
#![allow(clippy::unwrap_used)]

use characterise::{AllanCascade, Welch};
use serde_json::Value;

fn fixture(name: &str) -> String {
    let path = format!(
        "{}/../fixtures/characterise/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::read_to_string(&path).unwrap()
}

fn input() -> Vec<f64> {
    fixture("input.csv")
        .lines()
        .skip(1)
        .map(|l| l.trim().parse().unwrap())
        .collect()
}

#[test]
fn oadev_matches_allantools() {
    let y = input();
    let reference: Value = serde_json::from_str(&fixture("reference.json")).unwrap();
    let fs = reference["fs_hz"].as_f64().unwrap();
    assert_eq!(y.len() as u64, reference["samples"].as_u64().unwrap());
    let mut exact = AllanCascade::exact(1.0 / fs);
    let mut capped = AllanCascade::new(1.0 / fs);
    for &v in &y {
        exact.push(v);
        capped.push(v);
    }
    let ours = exact.curve(1.0);
    let capped = capped.curve(1.0);
    let refs = reference["oadev"].as_array().unwrap();
    assert_eq!(ours.len(), refs.len());
    for ((p, c), r) in ours.iter().zip(&capped).zip(refs) {
        let m = r["m"].as_u64().unwrap();
        let want = r["adev"].as_f64().unwrap();
        assert_eq!(p.m, m);
        assert_eq!(p.terms, r["n"].as_u64().unwrap(), "m {m}");
        assert!((p.tau_s / r["tau_s"].as_f64().unwrap() - 1.0).abs() < 1e-12);
        assert!(
            (p.adev / want - 1.0).abs() < 1e-9,
            "m {m}: {} vs {want}",
            p.adev
        );
        // The streaming cascade (terms m/256 apart past m = 256) is the
        // same estimator up to its own spread.
        let spread = 1.0 / (2.0 * c.edf).sqrt();
        assert!(
            (c.adev / want - 1.0).abs() < spread,
            "m {m}: capped {} vs {want} (spread {spread})",
            c.adev
        );
    }
}

#[test]
fn welch_matches_scipy() {
    let y = input();
    let reference: Value = serde_json::from_str(&fixture("reference.json")).unwrap();
    let fs = reference["fs_hz"].as_f64().unwrap();
    let w = &reference["welch"];
    let n = w["nperseg"].as_u64().unwrap() as usize;
    let mut welch = Welch::new(fs, n);
    for &v in &y {
        welch.push(v);
    }
    let psd = welch.psd();
    let freqs = w["freq_hz"].as_array().unwrap();
    let want = w["psd"].as_array().unwrap();
    assert_eq!(psd.density.len(), want.len());
    for (k, ((f, p), (rf, rp))) in psd
        .freq_hz
        .iter()
        .zip(&psd.density)
        .zip(freqs.iter().zip(want))
        .enumerate()
    {
        let (rf, rp) = (rf.as_f64().unwrap(), rp.as_f64().unwrap());
        assert!((f - rf).abs() < 1e-12, "bin {k}");
        assert!((p / rp - 1.0).abs() < 1e-9, "bin {k} ({f} Hz): {p} vs {rp}");
    }
}
