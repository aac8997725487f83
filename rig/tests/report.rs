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
