//! Reports. [`summary`]: the validation's JSON document and human table
//! (`rig validate`). [`gather`] and [`render`]: the acceptance report of a
//! recording or a run folder — `report.html` (one self-contained file:
//! inline SVG and CSS, no script, no font, printable on A4), `report.md`
//! and `report.json` — made by `rig report`, `rig validate --report` and at
//! the end of `rig run` (docs/reports.md).
//!
//! Everything in the report comes from the recording alone (its metadata,
//! `/run/events`, `/acc8r/status`, `/acc8r/problems` and the samples, read
//! once in the validation's pass) and from the recording's SHA-256, so the
//! same recording gives byte-identical files: no wall-clock time, fixed
//! float formatting, stable ordering. `report.json` holds the *canonical
//! record* the report was made from (compact JSON, keys sorted) and its
//! SHA-256, which the HTML and Markdown show.
//!
//! Plain Rust string building with escaping, no template engine: the
//! templates are compiled in either way, and this keeps the dependency list
//! (and what an auditor must trust) short.

pub mod budget;
pub mod gather;
pub mod render;
pub mod summary;

pub use summary::{human, json, Report};

use std::path::Path;

use anyhow::{anyhow, Result};

use crate::output;

/// The names of the three files in the report folder.
pub const FILES: [&str; 3] = ["report.html", "report.md", "report.json"];

/// What writing a report produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// Bytes of report.html, report.md, report.json.
    pub bytes: [usize; 3],
    /// The verdict word (PASS, FAIL, …).
    pub outcome: String,
    /// SHA-256 of the canonical record.
    pub record_sha256: String,
}

/// Writes the report of the recording `input` into `dir` (created), every
/// file whole (temporary name, renamed). `input` a recording or a run
/// folder holding `recording.mcap`.
pub fn write(input: &Path, dir: &Path, opts: &gather::Options) -> Result<Written> {
    let recording = if input.is_dir() {
        let r = input.join(crate::run::RECORDING);
        if !r.is_file() {
            return Err(crate::error::UsageError::new(format!(
                "{}: a run folder holds {}; there is none",
                input.display(),
                crate::run::RECORDING
            ))
            .into());
        }
        r
    } else {
        input.to_path_buf()
    };
    if dir.exists() && !dir.is_dir() {
        return Err(crate::error::UsageError::new(format!(
            "--out {}: not a directory",
            dir.display()
        ))
        .into());
    }
    let outputs: Vec<std::path::PathBuf> = FILES.iter().map(|f| dir.join(f)).collect();
    let named: Vec<output::Named<'_>> = outputs
        .iter()
        .zip(FILES)
        .map(|(p, f)| (format!("--out {f}"), p.as_path()))
        .collect();
    let mut inputs: Vec<output::Named<'_>> = vec![("the recording".into(), recording.as_path())];
    inputs.extend(opts.rig.as_deref().map(|p| ("--rig".to_string(), p)));
    inputs.extend(opts.cal.as_deref().map(|p| ("--cal".to_string(), p)));
    output::refuse_same_files(&inputs, &named)?;
    let doc = gather::gather(&recording, opts)?;
    let html = render::html(&doc);
    let md = render::markdown(&doc);
    let json = render::json(&doc);
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow!("cannot create {}: {}", dir.display(), output::io_cause(&e)))?;
    for (path, text) in outputs.iter().zip([&html, &md, &json]) {
        output::write_whole(path, text)?;
    }
    Ok(Written {
        bytes: [html.len(), md.len(), json.len()],
        outcome: doc.record.verdict.outcome.clone(),
        record_sha256: doc.record_sha256.clone(),
    })
}
