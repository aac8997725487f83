//! CSV input (`t`, `a1`…`a8`, optional `reference`) and the `estimate` output
//! (`t,knee,valid[,reference,error]`), both a row at a time, so memory does
//! not grow with the file. Input is untrusted: every error names the file,
//! the line (counting the header as line 1) and the column; no line may be
//! longer than [`MAX_LINE_BYTES`] (a cell is never echoed whole); a header
//! naming a column twice is refused; a channel value beyond
//! `max_abs_accel_mps2` (the rig file's `[estimator]`) is not physical and
//! is refused.

use std::io::{Read, Write};
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use estimator::{AccelSample, N_CHANNELS};

use crate::output::{io_cause, OutFile};
use crate::text::{clip, num};

/// Longest CSV line accepted, bytes (a row of ten numbers is under 300).
pub const MAX_LINE_BYTES: usize = 64 << 10;

/// Largest |reference| accepted, rad: an angle, unwrapped, of a knee.
pub const MAX_ABS_REFERENCE_RAD: f64 = 1000.0;

/// Largest |t| accepted, s.
pub const MAX_ABS_T_S: f64 = 1e9;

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

/// One row of a CSV input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CsvRow {
    /// Time, s.
    pub t_s: f64,
    /// Calibrated channels.
    pub sample: AccelSample,
    /// Reference knee angle, rad, when the file has a `reference` column.
    pub reference_rad: Option<f64>,
}

const CHANNEL_NAMES: [&str; N_CHANNELS] = ["a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8"];

/// Read a whole run from a CSV file (every row in memory; [`CsvReader`]
/// reads a row at a time).
pub fn read_csv(path: &Path) -> Result<CsvRun> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    read_csv_from(file, &path.display().to_string())
}

/// Read a whole run from any reader; `origin` names it in errors. Channel
/// values are limited to the nominal rig's `max_abs_accel_mps2`.
pub fn read_csv_from(reader: impl Read, origin: &str) -> Result<CsvRun> {
    let mut rdr = CsvReader::new(reader, origin, estimator_defaults_max_accel())?;
    let mut run = CsvRun {
        reference_rad: rdr.has_reference().then(Vec::new),
        ..Default::default()
    };
    while let Some(row) = rdr.next_row()? {
        run.t_s.push(row.t_s);
        run.samples.push(row.sample);
        if let (Some(r), Some(v)) = (run.reference_rad.as_mut(), row.reference_rad) {
            r.push(v);
        }
    }
    Ok(run)
}

fn estimator_defaults_max_accel() -> f64 {
    crate::config::DEFAULT_MAX_ABS_ACCEL_MPS2
}

/// A CSV input read a row at a time.
pub struct CsvReader<R: Read> {
    rdr: csv::Reader<LineLimit<R>>,
    origin: String,
    t_col: usize,
    ch_cols: [usize; N_CHANNELS],
    ref_col: Option<usize>,
    max_abs_accel_mps2: f64,
    record: csv::StringRecord,
    prev_t: Option<(f64, String)>,
    rows: u64,
}

impl<R: Read> std::fmt::Debug for CsvReader<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CsvReader")
            .field("origin", &self.origin)
            .field("rows", &self.rows)
            .finish_non_exhaustive()
    }
}

impl<R: Read> CsvReader<R> {
    /// Reads and checks the header of `reader` (named `origin` in errors);
    /// channel values beyond `max_abs_accel_mps2` will be refused.
    pub fn new(reader: R, origin: &str, max_abs_accel_mps2: f64) -> Result<Self> {
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(true)
            .trim(csv::Trim::All)
            .from_reader(LineLimit::new(reader));
        let headers = rdr
            .headers()
            .map_err(|e| csv_error(origin, e, "cannot read the header row"))?
            .clone();
        if headers.len() <= 1 && headers.get(0).is_none_or(|h| h.is_empty()) {
            bail!("{origin}: empty, or no header row: a CSV with columns t, a1 … a8 is needed");
        }
        for (i, h) in headers.iter().enumerate() {
            if let Some(j) = headers.iter().take(i).position(|other| other == h) {
                bail!(
                    "{origin}, line 1: column `{}` appears twice (columns {} and {}): which one \
                     is meant cannot be told",
                    clip(h, 40),
                    j + 1,
                    i + 1
                );
            }
        }
        let find = |name: &str| headers.iter().position(|h| h == name);
        let missing = |name: &str| {
            anyhow!(
                "{origin}, line 1: missing column `{name}` (header: {})",
                clip(&join(&headers), 200)
            )
        };
        let t_col = find("t").ok_or_else(|| missing("t"))?;
        let mut ch_cols = [0usize; N_CHANNELS];
        for (i, name) in CHANNEL_NAMES.iter().enumerate() {
            ch_cols[i] = find(name).ok_or_else(|| missing(name))?;
        }
        Ok(Self {
            rdr,
            origin: origin.to_string(),
            t_col,
            ch_cols,
            ref_col: find("reference"),
            max_abs_accel_mps2,
            record: csv::StringRecord::new(),
            prev_t: None,
            rows: 0,
        })
    }

    /// Whether the file has a `reference` column.
    pub fn has_reference(&self) -> bool {
        self.ref_col.is_some()
    }

    /// Rows read so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// The next row, checked; `None` at the end (an error if the file has
    /// no data row at all).
    pub fn next_row(&mut self) -> Result<Option<CsvRow>> {
        let origin = &self.origin;
        let more = self
            .rdr
            .read_record(&mut self.record)
            .map_err(|e| csv_error(origin, e, "cannot read the row"))?;
        if !more {
            if self.rows == 0 {
                bail!("{origin}: no data rows after the header");
            }
            return Ok(None);
        }
        let line = self.record.position().map(|p| p.line()).unwrap_or(0);
        let record = &self.record;
        let cell = |col: usize, name: &str| -> Result<(f64, &str)> {
            let text = record.get(col).ok_or_else(|| {
                anyhow!("{origin}, line {line}, column `{name}`: the row is too short")
            })?;
            let v: f64 = text.parse().map_err(|_| {
                anyhow!(
                    "{origin}, line {line}, column `{name}`: `{}` is not a number",
                    clip(text, 40)
                )
            })?;
            if !v.is_finite() {
                bail!(
                    "{origin}, line {line}, column `{name}`: `{}` is not finite",
                    clip(text, 40)
                );
            }
            Ok((v, text))
        };
        let (t, t_text) = cell(self.t_col, "t")?;
        if t.abs() > MAX_ABS_T_S {
            bail!(
                "{origin}, line {line}, column `t`: {} s is not a plausible time (at most {} s)",
                num(t),
                num(MAX_ABS_T_S)
            );
        }
        if let Some((prev, prev_text)) = &self.prev_t {
            if t <= *prev {
                bail!(
                    "{origin}, line {line}, column `t`: {} s does not increase (previous row {} s)",
                    clip(t_text, 40),
                    clip(prev_text, 40)
                );
            }
        }
        let mut accel = [0.0; N_CHANNELS];
        for (i, a) in accel.iter_mut().enumerate() {
            let (v, _) = cell(self.ch_cols[i], CHANNEL_NAMES[i])?;
            if v.abs() > self.max_abs_accel_mps2 {
                bail!(
                    "{origin}, line {line}, column `{}`: {} m/s² is not physical: beyond any \
                     accelerometer's range (limit {} m/s², `max_abs_accel_mps2` in the rig \
                     file's [estimator])",
                    CHANNEL_NAMES[i],
                    num(v),
                    num(self.max_abs_accel_mps2)
                );
            }
            *a = v;
        }
        let reference_rad = match self.ref_col {
            Some(col) => {
                let (r, _) = cell(col, "reference")?;
                if r.abs() > MAX_ABS_REFERENCE_RAD {
                    bail!(
                        "{origin}, line {line}, column `reference`: {} rad is not a plausible \
                         knee angle (at most {} rad)",
                        num(r),
                        num(MAX_ABS_REFERENCE_RAD)
                    );
                }
                Some(r)
            }
            None => None,
        };
        self.prev_t = Some((t, t_text.to_string()));
        self.rows += 1;
        Ok(Some(CsvRow {
            t_s: t,
            sample: AccelSample::new(accel),
            reference_rad,
        }))
    }
}

/// A CSV error in words, with its line when the parser knows it. A line
/// too long is named with its byte offset (and never echoed).
fn csv_error(origin: &str, e: csv::Error, what: &str) -> anyhow::Error {
    let line = e.position().map(|p| p.line());
    if let csv::ErrorKind::Io(io) = e.kind() {
        if let Some(long) = io.get_ref().and_then(|r| r.downcast_ref::<LineTooLong>()) {
            return anyhow!(
                "{origin}, line {} (from byte {}): longer than {} KiB: not a CSV of numbers",
                long.line,
                long.start_offset,
                MAX_LINE_BYTES >> 10
            );
        }
        return anyhow!("cannot read {origin}: {io}");
    }
    match line {
        Some(l) => anyhow!("{origin}, line {l}: {what}: {}", clip(&e.to_string(), 200)),
        None => anyhow!("{origin}: {what}: {}", clip(&e.to_string(), 200)),
    }
}

/// A line longer than [`MAX_LINE_BYTES`]: where it starts.
#[derive(Debug)]
struct LineTooLong {
    line: u64,
    start_offset: u64,
}

impl std::fmt::Display for LineTooLong {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "line {} (from byte {}) is longer than {} bytes",
            self.line, self.start_offset, MAX_LINE_BYTES
        )
    }
}

impl std::error::Error for LineTooLong {}

/// A reader that fails on a line longer than [`MAX_LINE_BYTES`] (so a file
/// without newlines, `/dev/zero`, cannot grow the parser's buffers).
struct LineLimit<R> {
    inner: R,
    offset: u64,
    line: u64,
    line_start: u64,
}

impl<R> LineLimit<R> {
    fn new(inner: R) -> Self {
        Self {
            inner,
            offset: 0,
            line: 1,
            line_start: 0,
        }
    }
}

impl<R: Read> Read for LineLimit<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        for (i, &b) in buf[..n].iter().enumerate() {
            if b == b'\n' {
                self.line += 1;
                self.line_start = self.offset + i as u64 + 1;
            }
        }
        self.offset += n as u64;
        if self.offset - self.line_start > MAX_LINE_BYTES as u64 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                LineTooLong {
                    line: self.line,
                    start_offset: self.line_start,
                },
            ));
        }
        Ok(n)
    }
}

fn join(headers: &csv::StringRecord) -> String {
    headers.iter().collect::<Vec<_>>().join(",")
}

/// One row of `estimate` output.
#[derive(Debug, Clone, Copy, PartialEq)]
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
    let mut w = EstimateWriter::create(path, with_reference)?;
    for row in rows {
        w.write(row)?;
    }
    w.commit()
}

/// The `estimate` output written a row at a time (on an [`OutFile`]: under
/// a temporary name, renamed into place by [`commit`](Self::commit)). `W`
/// should buffer.
#[derive(Debug)]
pub struct EstimateWriter<W: Write> {
    w: W,
    with_reference: bool,
    /// The file in messages.
    name: String,
    /// What a failure leaves behind, for the end of a message.
    kept: String,
    rows: u64,
}

impl EstimateWriter<OutFile> {
    /// Creates `path` (through a temporary file) and writes the header.
    pub fn create(path: &Path, with_reference: bool) -> Result<Self> {
        let out = OutFile::temp(path)?;
        let (name, kept) = (out.describe(), out.kept());
        Self::start(out, name, kept, with_reference)
    }

    /// Writes everything out and renames the file into place.
    pub fn commit(self) -> Result<()> {
        self.w.commit()
    }
}

impl<W: Write> EstimateWriter<W> {
    /// On any writer (`name` in errors); writes the header.
    pub fn new(w: W, name: &str, with_reference: bool) -> Result<Self> {
        Self::start(w, name.to_string(), String::new(), with_reference)
    }

    fn start(w: W, name: String, kept: String, with_reference: bool) -> Result<Self> {
        let mut me = Self {
            w,
            with_reference,
            name,
            kept,
            rows: 0,
        };
        let header = if with_reference {
            "t,knee,valid,reference,error"
        } else {
            "t,knee,valid"
        };
        writeln!(me.w, "{header}").map_err(|e| me.io(&e))?;
        Ok(me)
    }

    fn io(&self, e: &std::io::Error) -> anyhow::Error {
        anyhow!("cannot write {}: {}{}", self.name, io_cause(e), self.kept)
    }

    /// One row.
    pub fn write(&mut self, row: &EstimateRow) -> Result<()> {
        let knee = fmt_opt(row.knee_rad);
        let valid = u8::from(row.knee_rad.is_some());
        let result = if self.with_reference {
            let error = match (row.knee_rad, row.reference_rad) {
                (Some(k), Some(r)) => Some(estimator::angle::wrap_pi(k - r)),
                _ => None,
            };
            writeln!(
                self.w,
                "{},{knee},{valid},{},{}",
                row.t_s,
                fmt_opt(row.reference_rad),
                fmt_opt(error)
            )
        } else {
            writeln!(self.w, "{},{knee},{valid}", row.t_s)
        };
        result.map_err(|e| self.io(&e))?;
        self.rows += 1;
        Ok(())
    }

    /// Rows written.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Flushes; the output is complete.
    pub fn finish(mut self) -> Result<()> {
        self.w.flush().map_err(|e| self.io(&e))
    }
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
