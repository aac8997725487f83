//! Acceptance reports (issue 12): `rig run` writes one, `rig report` on the
//! run's folder or recording regenerates it byte for byte, the
//! requirements table matches run.json, the figures equal `rig validate
//! --json`'s, the HTML is self-contained (no http(s) src/href, no script)
//! with well-formed SVG, and its size does not grow with the recording.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;

use common::{fixture, record_from, run, stderr};
use serde_json::Value;

const FILES: [&str; 3] = ["report.html", "report.md", "report.json"];

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn json(p: &Path) -> Value {
    serde_json::from_slice(&read(p)).expect("JSON")
}

fn acceptance_run(dir: &Path) -> std::path::PathBuf {
    let out = dir.join("run");
    let plan = fixture("plans/acceptance.toml");
    let o = run(&[
        "run",
        plan.to_str().unwrap(),
        "--source",
        "mock",
        "--out",
        out.to_str().unwrap(),
        "--dut",
        "DUT-7",
        "--station",
        "bench-2",
        "--operator",
        "A. Tester",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    out
}

/// A minimal XML well-formedness check: tags balance, attributes quoted,
/// no stray `<` or `&` in text.
fn check_xml(s: &str) -> Result<(), String> {
    let b = s.as_bytes();
    let mut stack: Vec<String> = Vec::new();
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'<' => {
                let end = s[i..].find('>').ok_or("unclosed tag")? + i;
                let tag = &s[i + 1..end];
                if let Some(name) = tag.strip_prefix('/') {
                    let top = stack.pop().ok_or(format!("stray </{name}>"))?;
                    if top != name.trim() {
                        return Err(format!("</{name}> closes <{top}>"));
                    }
                } else {
                    let self_closing = tag.ends_with('/');
                    let body = tag.trim_end_matches('/');
                    let name: String = body.chars().take_while(|c| !c.is_whitespace()).collect();
                    if name.is_empty()
                        || !name
                            .chars()
                            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == ':')
                    {
                        return Err(format!("bad tag <{tag}>"));
                    }
                    let attrs = &body[name.len()..];
                    if !attrs.matches('"').count().is_multiple_of(2) || attrs.contains('<') {
                        return Err(format!("bad attributes in <{tag}>"));
                    }
                    if !self_closing {
                        stack.push(name);
                    }
                }
                i = end + 1;
            }
            b'&' => {
                let semi = s[i..].find(';').ok_or("bare &")?;
                if semi > 8 {
                    return Err("bare &".into());
                }
                i += semi + 1;
            }
            b'>' => return Err("stray >".into()),
            _ => i += 1,
        }
    }
    if stack.is_empty() {
        Ok(())
    } else {
        Err(format!("unclosed {stack:?}"))
    }
}

#[test]
fn xml_check_can_fail() {
    assert!(check_xml("<svg><g></svg>").is_err());
    assert!(check_xml("<svg a=\"1></svg>").is_err());
    assert!(check_xml("<svg>a & b</svg>").is_err());
    assert!(check_xml("<svg><g a=\"1\"/><text>x &lt; y</text></svg>").is_ok());
}

#[test]
fn run_report_regenerates_bit_for_bit_and_matches_the_run_record() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = acceptance_run(tmp.path());
    // rig run wrote the report beside run.json.
    for f in FILES {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    // From the recording alone and from the run folder: the same bytes.
    let rec = dir.join("recording.mcap");
    for (i, input) in [rec.as_path(), dir.as_path()].iter().enumerate() {
        let out = tmp.path().join(format!("again{i}"));
        let o = run(&[
            "report",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        for f in FILES {
            assert!(
                read(&dir.join(f)) == read(&out.join(f)),
                "{f} differs when regenerated from {}",
                input.display()
            );
        }
    }

    let record = json(&dir.join("run.json"));
    let report = json(&dir.join("report.json"));
    let html = String::from_utf8(read(&dir.join("report.html"))).unwrap();
    let md = String::from_utf8(read(&dir.join("report.md"))).unwrap();

    // The canonical record's SHA-256 is that of its compact JSON, and shown.
    let sha = report["record_sha256"].as_str().unwrap();
    let canonical = serde_json::to_string(&report["record"]).unwrap();
    assert_eq!(sha, sha256_hex(canonical.as_bytes()));
    assert!(html.contains(sha) && md.contains(sha));

    // Verdict first, and the run's.
    let verdict_at = html.find("Verdict:").expect("verdict");
    assert!(verdict_at < html.find("Requirements").unwrap());
    assert_eq!(report["record"]["verdict"]["outcome"], record["outcome"]);

    // Requirements: one row per measurement of run.json, in its order, equal.
    let reqs = report["record"]["requirements"].as_array().unwrap();
    let ms = record["measurements"].as_array().unwrap();
    assert_eq!(reqs.len(), ms.len());
    for (r, m) in reqs.iter().zip(ms) {
        assert_eq!(r["id"], m["id"]);
        assert_eq!(r["phase"], m["phase"]);
        assert_eq!(r["value"], m["value"], "{}", m["id"]);
        assert_eq!(r["limit"], m["limit_text"]);
        assert_eq!(r["units"], m["units"]);
        assert_eq!(
            r["outcome"].as_str().unwrap(),
            m["outcome"].as_str().unwrap().to_uppercase()
        );
        let id = m["id"].as_str().unwrap();
        assert!(
            html.contains(&format!("<td>{id}</td>")) && md.contains(id),
            "{id} not in the tables"
        );
        let anchor = r["evidence"].as_str().unwrap();
        assert!(
            html.contains(&format!("id=\"{anchor}\"")),
            "evidence #{anchor} of {id} is not in the page"
        );
    }

    // Traceability from the recording: the run record's hashes and names.
    let t = &report["record"]["trace"];
    assert_eq!(
        t["recording_sha256"],
        record["files"]["recording"]["sha256"]
    );
    assert_eq!(t["plan_sha256"], record["files"]["plan"]["sha256"]);
    assert_eq!(t["rig_sha256"], record["files"]["rig"]["sha256"]);
    assert_eq!(t["dut"], "DUT-7");
    assert_eq!(t["station"], "bench-2");
    assert_eq!(t["operator"], "A. Tester");
    assert_eq!(t["firmware"], record["source"]["firmware"]);
    assert_eq!(t["software_commit"], record["software"]["commit"]);

    // The figures are the validation's: `rig validate --json` on the same
    // recording with the plan's 5 Hz low-pass, computed without the report.
    let vjson = tmp.path().join("v.json");
    let o = run(&[
        "validate",
        rec.to_str().unwrap(),
        "--json",
        vjson.to_str().unwrap(),
        "--lowpass-hz",
        "5",
    ]);
    assert!(o.status.code().is_some(), "{}", stderr(&o));
    let v = json(&vjson);
    let rv = &report["record"]["validation"];
    for k in ["samples", "excluded", "total", "raw", "lowpass", "aligned"] {
        assert_eq!(rv[k], v[k], "validation {k}");
    }
    let phases = v["phases"].as_object().unwrap();
    assert_eq!(phases.len(), 8, "the plan's eight phases");
    for (name, p) in phases {
        assert_eq!(&rv["phases"][name], p, "phase {name}");
        // The rms shown (degrees, 4 decimals) is the validation's.
        if let Some(rms) = p["raw"]["rms"].as_f64() {
            let shown = format!("{:.4}", rms.to_degrees());
            assert!(
                html.contains(&format!("<td class=n>{shown}</td>")),
                "{name} rms {shown}° not shown"
            );
        }
    }
    // The forced phases are plotted against their plan frequencies, in the
    // plan's order (the acceptance plan forces 5, 2, 0.5, then 1 Hz).
    let f: Vec<f64> = report["record"]["forced"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["frequency_hz"].as_f64().unwrap())
        .collect();
    assert_eq!(f, [5.0, 2.0, 0.5, 1.0]);

    // Three plots per phase and the whole run, and error against frequency.
    self_contained(&html, 3 * 9 + 1);
}

fn self_contained(html: &str, plots: usize) {
    let lower = html.to_ascii_lowercase();
    for bad in [
        "<script",
        "@import",
        "url(http",
        "@font-face",
        "<link",
        "<img",
        "<iframe",
    ] {
        assert!(!lower.contains(bad), "{bad} in the report");
    }
    for attr in ["src=", "href="] {
        let mut at = 0;
        while let Some(i) = lower[at..].find(attr) {
            let v = &lower[at + i + attr.len()..];
            let v = v.trim_start_matches(['"', '\'']);
            assert!(
                !v.starts_with("http:") && !v.starts_with("https:") && !v.starts_with("//"),
                "external {attr}{}",
                &v[..v.len().min(40)]
            );
            at += i + attr.len();
        }
    }
    assert!(lower.contains("@media print") && lower.contains("size:a4"));
    let mut n = 0;
    let mut rest = html;
    while let Some(a) = rest.find("<svg") {
        let b = rest[a..].find("</svg>").expect("closed svg") + a + 6;
        check_xml(&rest[a..b]).unwrap_or_else(|e| panic!("SVG {n}: {e}"));
        for must in ["<text", "<path"] {
            assert!(rest[a..b].contains(must), "SVG {n} lacks {must}");
        }
        n += 1;
        rest = &rest[b..];
    }
    assert_eq!(n, plots, "plots");
}

#[test]
fn validate_report_on_a_recording_and_size_bounded_by_pixels_not_samples() {
    let tmp = tempfile::tempdir().unwrap();
    let mut sizes = Vec::new();
    for (name, secs) in [("short.mcap", "20"), ("long.mcap", "120")] {
        let rec = record_from(tmp.path(), name, "mock:forced", secs, &["--rate", "2000"]);
        let out = tmp.path().join(format!("rep-{name}"));
        let o = run(&[
            "validate",
            rec.to_str().unwrap(),
            "--report",
            out.to_str().unwrap(),
        ]);
        assert!(
            o.status.code().is_some_and(|c| c == 0 || c == 3),
            "{}",
            stderr(&o)
        );
        let html = String::from_utf8(read(&out.join("report.html"))).unwrap();
        let phases = report_phases(&out);
        self_contained(&html, 3 * (phases + 1));
        let report = json(&out.join("report.json"));
        let rows = report["record"]["requirements"].as_array().unwrap();
        assert_eq!(rows[0]["id"], "VAL-ACC");
        // Regenerated: the same bytes.
        let again = tmp.path().join(format!("again-{name}"));
        let o = run(&[
            "report",
            rec.to_str().unwrap(),
            "--out",
            again.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        for f in FILES {
            assert!(read(&out.join(f)) == read(&again.join(f)), "{f} of {name}");
        }
        sizes.push(html.len());
    }
    // Six times the samples, about the same size: drawn per pixel column.
    assert!(sizes[1] < sizes[0] * 3 / 2, "{sizes:?}");
    assert!(sizes[1] < 5 << 20, "{sizes:?}");
}

#[test]
fn report_refuses_a_run_folder_without_a_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let o = run(&[
        "report",
        tmp.path().to_str().unwrap(),
        "--out",
        tmp.path().join("r").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("recording.mcap"));
}

fn report_phases(dir: &Path) -> usize {
    json(&dir.join("report.json"))["record"]["phases"]
        .as_array()
        .unwrap()
        .len()
}

fn sha256_hex(b: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

/// Output noise of the default simulated channel, m/s², from the board
/// model's documented figures (sim/src/board.rs): 2.45e-4 m/s²/√Hz white noise
/// through the 4-pole anti-alias filter at 40 Hz (ENBW fc·(π/4)/sin(π/4))
/// and the rounding to 4096 LSB/g (LSB/√12).
fn default_channel_noise_mps2() -> f64 {
    let g = 9.80665;
    let density = 2.45e-4;
    let fc = 40.0;
    let enbw = fc * std::f64::consts::FRAC_PI_4 / std::f64::consts::FRAC_PI_4.sin();
    let lsb = g / 4096.0;
    (density * density * enbw + lsb * lsb / 12.0).sqrt()
}

#[test]
fn sensitivity_and_budget_are_those_of_rig_sensitivity_and_rig_budget_and_predict_the_rest_noise() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // At rest the knee error is the channels' noise propagated (eq. 9):
    // the budget's std must predict what the validation measures.
    let rec = record_from(d, "rest.mcap", "mock:rest", "20", &["--seed", "3"]);
    let out = d.join("rep");
    let o = run(&[
        "report",
        rec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let a = json(&out.join("report.json"))["record"]["error_analysis"].clone();
    assert_eq!(a["samples_seen"], a["samples_used"]);
    assert_eq!(a["every"], 1);

    // The sensitivities are `rig sensitivity`'s on the same recording.
    let sj = d.join("s.json");
    let o = run(&[
        "sensitivity",
        rec.to_str().unwrap(),
        "--json",
        sj.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = json(&sj);
    assert_eq!(a["sensitivity"]["per_unit"], s["per_unit"]);
    assert_eq!(a["sensitivity"]["valid_samples"], s["valid_samples"]);

    // The specification is the default board's noise, and with it written
    // as a spec file `rig budget` predicts the same.
    let noise = default_channel_noise_mps2();
    let mut spec = String::new();
    for row in a["spec"].as_array().unwrap() {
        let src = row["source"].as_str().unwrap();
        let std = row["std"].as_f64().unwrap();
        if src.starts_with('a') {
            assert!(
                (std / noise - 1.0).abs() < 1e-9,
                "{src} std {std} vs {noise}"
            );
            spec += &format!("[channels.{src}]\nstd = {std:e}\n");
        } else {
            assert_eq!(std, 0.0);
        }
        assert_eq!(row["mean"].as_f64(), Some(0.0));
    }
    let spec_path = d.join("spec.toml");
    std::fs::write(&spec_path, spec).unwrap();
    let bj = d.join("b.json");
    let o = run(&[
        "budget",
        "--spec",
        spec_path.to_str().unwrap(),
        rec.to_str().unwrap(),
        "--json",
        bj.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let b = json(&bj);
    let predicted = a["budget"]["predicted"]["std"].as_f64().unwrap();
    let theirs = b["predicted"]["std"].as_f64().unwrap();
    assert!(
        (predicted / theirs - 1.0).abs() < 1e-12,
        "{predicted} vs rig budget {theirs}"
    );
    // Physics: the measured raw std at rest is the predicted one (the
    // resolver's own rounding, 2π/65536/√12 = 2.8e-5 rad, is negligible
    // beside it; 20 s of 500 Hz samples make a 3 % estimate).
    let report = json(&out.join("report.json"));
    let measured = report["record"]["validation"]["raw"]["std"]
        .as_f64()
        .unwrap();
    assert!(
        (measured / predicted - 1.0).abs() < 0.15,
        "measured {measured} rad against predicted {predicted} rad"
    );
    let html = String::from_utf8(read(&out.join("report.html"))).unwrap();
    for must in [
        "id=\"sensitivity\"",
        "id=\"budget\"",
        "predicted knee error",
    ] {
        assert!(html.contains(must), "{must}");
    }
}

#[test]
fn report_cal_applies_the_calibration_as_validate_does_and_traces_it() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let rec = record_from(d, "swing.mcap", "mock:free-swing", "8", &["--seed", "4"]);
    // A calibration of the default simulated board on the nominal rig,
    // with a bias on a1 it "corrects" (so it changes the figures) and the
    // uncertainties the budget takes.
    let mut cal = String::from(
        "format = 1\nresolver_zero_offset_rad = 0.3\n\n[identity]\nboard = \"sim-board default\"\nrig = \"upper 0.4 m, lower 0.4 m, sites 0.1 0.3 0.1 0.3 m\"\n",
    );
    for n in 1..=8 {
        let bias = if n == 1 { 0.05 } else { 0.0 };
        cal += &format!(
            "\n[channels.a{n}]\nbias_mps2 = {bias}\ngain = 1.0\nmisalignment_rad = 0.0\nbias_sigma_mps2 = 0.004\ngain_sigma = 0.0\nmisalignment_sigma_rad = 0.0\n"
        );
    }
    for (n, dist) in [(1, 0.1), (2, 0.3), (3, 0.1), (4, 0.3)] {
        cal += &format!(
            "\n[sites.s{n}]\ndistance_m = {dist}\noffset_m = 0.0\ndistance_sigma_m = 0.001\noffset_sigma_m = 0.0\n"
        );
    }
    cal += "\n[provenance]\ndate = \"2026-01-01T00:00:00Z\"\nsoftware = \"hand\"\nrecordings = []\nposes = 0\nhip_from_feedback = false\nstatic_rms_residual_mps2 = 0.0\nstatic_max_residual_mps2 = 0.0\npose_rms_residual_mps2 = []\nresolver_zero_sigma_rad = 0.0\nforced = false\ngauge = \"\"\n";
    let cal_path = d.join("hand-cal.toml");
    std::fs::write(&cal_path, &cal).unwrap();

    let out = d.join("rep");
    let args = |o: &Path| {
        vec![
            "report".to_string(),
            rec.to_str().unwrap().to_string(),
            "--out".into(),
            o.to_str().unwrap().to_string(),
            "--cal".into(),
            cal_path.to_str().unwrap().to_string(),
        ]
    };
    let a: Vec<String> = args(&out);
    let o = run(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    // The figures are `rig validate --cal`'s.
    let vj = d.join("v.json");
    let o = run(&[
        "validate",
        rec.to_str().unwrap(),
        "--cal",
        cal_path.to_str().unwrap(),
        "--json",
        vj.to_str().unwrap(),
    ]);
    assert!(o.status.code().is_some(), "{}", stderr(&o));
    let v = json(&vj);
    let r = json(&out.join("report.json"));
    let rv = &r["record"]["validation"];
    for k in ["samples", "excluded", "raw", "lowpass", "aligned"] {
        assert_eq!(rv[k], v[k], "validation {k}");
    }
    // Without --cal the figures differ (the a1 bias correction is applied).
    let plain = d.join("plain");
    let o = run(&[
        "report",
        rec.to_str().unwrap(),
        "--out",
        plain.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let p = json(&plain.join("report.json"));
    assert_ne!(p["record"]["validation"]["raw"], rv["raw"]);
    // Traced: the file's SHA-256 and name, its parameters shown.
    let t = &r["record"]["trace"];
    assert_eq!(
        t["calibration_sha256"].as_str(),
        Some(sha256_hex(cal.as_bytes()).as_str())
    );
    assert!(p["record"]["trace"]["calibration_sha256"].is_null());
    let c = &r["record"]["calibration"];
    assert!(c["origin"].as_str().unwrap().starts_with("hand-cal.toml"));
    assert!(
        c["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["key"] == "channels.a1.bias_mps2" && p["sigma"] == "0.004"),
        "{c}"
    );
    // The budget takes the calibration's σ (⊕ the board's noise).
    let ea = &r["record"]["error_analysis"];
    let noise = default_channel_noise_mps2();
    for row in ea["spec"].as_array().unwrap() {
        let std = row["std"].as_f64().unwrap();
        let want = if row["unit"] == "m" {
            0.001
        } else {
            (0.004f64.powi(2) + noise * noise).sqrt()
        };
        assert!((std / want - 1.0).abs() < 1e-9, "{row}");
    }
    // Regenerated with --cal: the same bytes; an output onto --cal refused.
    let again = d.join("again");
    let a: Vec<String> = args(&again);
    let o = run(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    for f in FILES {
        assert!(read(&out.join(f)) == read(&again.join(f)), "{f}");
    }
    let o = run(&[
        "report",
        rec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--cal",
        out.join("report.json").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}
