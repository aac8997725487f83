//! CSV input (`t`, `a1`…`a8`, optional `reference`) and the `estimate` output
//! (`t,knee,valid[,reference,error]`). Input is untrusted: every error names
//! the file, the line (counting the header as line 1) and the column.

use std::io::Write;
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use estimator::{AccelSample, N_CHANNELS};

use crate::output::OutFile;

/// A CSV run: calibrated channels, optional reference.
#[derive(Debug, Clone, Default)]
pub struct CsvRun {
    /// Sample times, s, strictly increasing.
    pub t_s: Vec<f64>,
    /// Calibrated channels.
    pub samples: Vec<AccelSample>,
    /// Reference knee angle, rad, when the file has a `reference` column.
    pub reference_rad: Option<Vec<f64>>,
}

const CHANNEL_NAMES: [&str; N_CHANNELS] = ["a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8"];

/// Read a run from a CSV file.
pub fn read_csv(path: &Path) -> Result<CsvRun> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    read_csv_from(file, &path.display().to_string())
}

/// Read a run from any reader; `origin` names it in errors.
pub fn read_csv_from(reader: impl std::io::Read, origin: &str) -> Result<CsvRun> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(reader);
    let headers = rdr
        .headers()
        .map_err(|e| anyhow!("{origin}, line 1: cannot read the header row: {e}"))?
        .clone();
    let find = |name: &str| headers.iter().position(|h| h == name);
    let t_col = find("t").ok_or_else(|| {
        anyhow!(
            "{origin}, line 1: missing column `t` (header: {})",
            join(&headers)
        )
    })?;
    let mut ch_cols = [0usize; N_CHANNELS];
    for (i, name) in CHANNEL_NAMES.iter().enumerate() {
        ch_cols[i] = find(name).ok_or_else(|| {
            anyhow!(
                "{origin}, line 1: missing column `{name}` (header: {})",
                join(&headers)
            )
        })?;
    }
    let ref_col = find("reference");
    let mut run = CsvRun {
        reference_rad: ref_col.map(|_| Vec::new()),
        ..Default::default()
    };
    let mut record = csv::StringRecord::new();
    loop {
        let more = rdr.read_record(&mut record).map_err(|e| {
            let line = e.position().map(|p| p.line()).unwrap_or(0);
            anyhow!("{origin}, line {line}: {e}")
        })?;
        if !more {
            break;
        }
        let line = record.position().map(|p| p.line()).unwrap_or(0);
        let cell = |col: usize, name: &str| -> Result<f64> {
            let text = record.get(col).ok_or_else(|| {
                anyhow!("{origin}, line {line}, column `{name}`: the row is too short")
            })?;
            let v: f64 = text.parse().map_err(|_| {
                anyhow!("{origin}, line {line}, column `{name}`: `{text}` is not a number")
            })?;
            if !v.is_finite() {
                bail!("{origin}, line {line}, column `{name}`: `{text}` is not finite");
            }
            Ok(v)
        };
        let t = cell(t_col, "t")?;
        if let Some(&prev) = run.t_s.last() {
            if t <= prev {
                bail!("{origin}, line {line}, column `t`: {t} s does not increase (previous row {prev} s)");
            }
        }
        let mut accel = [0.0; N_CHANNELS];
        for (i, a) in accel.iter_mut().enumerate() {
            *a = cell(ch_cols[i], CHANNEL_NAMES[i])?;
        }
        if let (Some(col), Some(r)) = (ref_col, run.reference_rad.as_mut()) {
            r.push(cell(col, "reference")?);
        }
        run.t_s.push(t);
        run.samples.push(AccelSample::new(accel));
    }
    if run.t_s.is_empty() {
        bail!("{origin}: no data rows after the header");
    }
    Ok(run)
}

fn join(headers: &csv::StringRecord) -> String {
    headers.iter().collect::<Vec<_>>().join(",")
}

/// One row of `estimate` output.
#[derive(Debug, Clone, Copy)]
pub struct EstimateRow {
    /// Time, s.
    pub t_s: f64,
    /// ψ, rad; `None` when the sample is invalid (written as `NaN`, never a confident number).
    pub knee_rad: Option<f64>,
    /// Reference, rad.
    pub reference_rad: Option<f64>,
}

/// Write `t,knee,valid` (+ `reference,error` when `with_reference`) in
/// shortest round-trip form. `error` is `wrap(knee − reference)`. Written
/// under a temporary name and renamed into place when complete
/// ([`OutFile::temp`]): an existing file is never half-replaced.
pub fn write_estimates(path: &Path, rows: &[EstimateRow], with_reference: bool) -> Result<()> {
    let mut w = OutFile::temp(path)?;
    let (name, kept) = (w.describe(), w.kept());
    let io =
        |e: std::io::Error| anyhow!("cannot write {name}: {}{kept}", crate::output::io_cause(&e));
    if with_reference {
        writeln!(w, "t,knee,valid,reference,error").map_err(io)?;
    } else {
        writeln!(w, "t,knee,valid").map_err(io)?;
    }
    for row in rows {
        let knee = fmt_opt(row.knee_rad);
        let valid = u8::from(row.knee_rad.is_some());
        if with_reference {
            let error = match (row.knee_rad, row.reference_rad) {
                (Some(k), Some(r)) => Some(estimator::angle::wrap_pi(k - r)),
                _ => None,
            };
            writeln!(
                w,
                "{},{knee},{valid},{},{}",
                row.t_s,
                fmt_opt(row.reference_rad),
                fmt_opt(error)
            )
            .map_err(io)?;
        } else {
            writeln!(w, "{},{knee},{valid}", row.t_s).map_err(io)?;
        }
    }
    w.commit()
}

/// Rust's `{}` for f64 is the shortest string that parses back to the same value.
fn fmt_opt(v: Option<f64>) -> String {
    match v {
        Some(x) => format!("{x}"),
        None => "NaN".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<CsvRun> {
        read_csv_from(text.as_bytes(), "in.csv")
    }

    const HEAD: &str = "a8,a7,a6,a5,a4,a3,a2,a1,t,extra\n";

    #[test]
    fn any_column_order_and_extra_columns() {
        let run = parse(&format!(
            "{HEAD}8,7,6,5,4,3,2,1,0.0,x\n8,7,6,5,4,3,2,1.5,0.002,y\n"
        ))
        .unwrap();
        assert_eq!(run.t_s, vec![0.0, 0.002]);
        assert_eq!(run.samples[1].accel_mps2, [1.5, 2., 3., 4., 5., 6., 7., 8.]);
        assert!(run.reference_rad.is_none());
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse("t,a1,a2,a3,a4,a5,a6,a7\n0,1,2,3,4,5,6,7\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1") && e.contains("a8"), "{e}");
        let e = parse(&format!(
            "{HEAD}8,7,6,5,4,3,2,1,0,x\n8,7,6,5,4,abc,2,1,1,x\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 3") && e.contains("`a3`") && e.contains("abc"),
            "{e}"
        );
        let e = parse(&format!("{HEAD}8,7,6,5,4,3,2,inf,0,x\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("not finite"), "{e}");
        let e = parse(&format!("{HEAD}8,7,6,5,4,3,2,1,1,x\n8,7,6,5,4,3,2,1,1,x\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 3") && e.contains("does not increase"),
            "{e}"
        );
        let e = parse(HEAD).unwrap_err().to_string();
        assert!(e.contains("no data rows"), "{e}");
        let e = parse(&format!("{HEAD}8,7,6\n")).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
    }

    #[test]
    fn shortest_round_trip_output() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.csv");
        let x = 0.1 + 0.2; // 0.30000000000000004
        write_estimates(
            &p,
            &[EstimateRow {
                t_s: 1.0 / 3.0,
                knee_rad: Some(x),
                reference_rad: Some(0.3),
            }],
            true,
        )
        .unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(row[0].parse::<f64>().unwrap(), 1.0 / 3.0);
        assert_eq!(row[1].parse::<f64>().unwrap(), x);
        assert_eq!(row[2], "1");
    }
}
