//! Small SVG line plots, for report folders: line series on linear or
//! logarithmic axes, ticks (decades with 2…9 minor ticks on a log axis,
//! 1-2-5 steps on a linear one), axis labels with units, a legend, optional
//! vertical error bars, and min/max decimation per pixel column, so a
//! series of millions of points draws as a few thousand without losing
//! its extremes. A series too long to hold is drawn from an [`Envelope`]:
//! per pixel column the first, lowest, highest and last point, accumulated
//! one point at a time (the series itself is never kept).
//!
//! ```
//! use rig::svg::{Axis, Plot, Series};
//!
//! let plot = Plot::new("Allan deviation", Axis::log("τ (s)"), Axis::log("σ(τ) (µg)"))
//!     .series(Series::line("a1", vec![(0.01, 30.0), (0.1, 10.0), (1.0, 3.0)]));
//! let svg = plot.to_svg();
//! assert!(svg.starts_with("<svg") && svg.contains("a1"));
//! ```
//!
//! Nothing here writes a file: the caller passes the text to
//! [`crate::output::write_whole`].

use std::fmt::Write as _;

/// How an axis maps values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// Linear.
    Linear,
    /// Base-10 logarithmic; values ≤ 0 are left out.
    Log,
}

/// One axis: its label (with the unit), scale and, if fixed, range.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Label, e.g. `frequency (Hz)`.
    pub label: String,
    /// Linear or logarithmic.
    pub scale: Scale,
    /// Fixed range; `None`: from the data.
    pub range: Option<(f64, f64)>,
}

impl Axis {
    /// A linear axis.
    pub fn linear(label: &str) -> Self {
        Self {
            label: label.to_owned(),
            scale: Scale::Linear,
            range: None,
        }
    }

    /// A logarithmic axis.
    pub fn log(label: &str) -> Self {
        Self {
            scale: Scale::Log,
            ..Self::linear(label)
        }
    }

    /// The same axis over `lo..hi`.
    pub fn range(mut self, lo: f64, hi: f64) -> Self {
        self.range = Some((lo, hi));
        self
    }

    fn map(&self, v: f64) -> Option<f64> {
        match self.scale {
            Scale::Linear => v.is_finite().then_some(v),
            Scale::Log => (v > 0.0 && v.is_finite()).then(|| v.log10()),
        }
    }
}

/// One line series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend name.
    pub name: String,
    /// Points `(x, y)`, in order of x.
    pub points: Vec<(f64, f64)>,
    /// Vertical error bars `(lo, hi)`, one per point, if any.
    pub errors: Option<Vec<(f64, f64)>>,
    /// Stroke colour; `None`: from the palette.
    pub color: Option<String>,
    /// Dashed (a model or limit beside measured data).
    pub dashed: bool,
}

impl Series {
    /// A solid line.
    pub fn line(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.to_owned(),
            points,
            errors: None,
            color: None,
            dashed: false,
        }
    }

    /// With error bars, one `(lo, hi)` per point.
    pub fn with_errors(mut self, errors: Vec<(f64, f64)>) -> Self {
        self.errors = Some(errors);
        self
    }

    /// Dashed.
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }

    /// In `color` (any SVG colour).
    pub fn color(mut self, color: &str) -> Self {
        self.color = Some(color.to_owned());
        self
    }
}

/// A plot: a title, two axes, series.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// Title.
    pub title: String,
    /// Horizontal axis.
    pub x: Axis,
    /// Vertical axis.
    pub y: Axis,
    /// The series, drawn in order.
    pub series: Vec<Series>,
    /// Size, px.
    pub width: u32,
    /// Size, px.
    pub height: u32,
    /// Prefix of the element ids (several plots in one HTML page need
    /// distinct ones).
    pub id: String,
}

/// Colours for series without one (Tableau 10).
pub const PALETTE: [&str; 10] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
    "#9c755f", "#bab0ac",
];

const MARGIN_LEFT: f64 = 78.0;
const MARGIN_RIGHT: f64 = 24.0;
const MARGIN_TOP: f64 = 36.0;
const MARGIN_BOTTOM: f64 = 52.0;
/// Height of one legend row, px.
const LEGEND_ROW: f64 = 18.0;
/// Width of a character of the 12 px sans-serif text, px: an upper bound
/// of the common fonts' average, so that estimated widths do not overlap.
const CHAR_W: f64 = 7.0;

/// Estimated width of `text` at 12 px, px.
fn text_width(text: &str) -> f64 {
    text.chars().count() as f64 * CHAR_W
}

/// The legend's items laid out in rows below the plot: `(x, row)` of
/// each, within `width` px starting at `left`.
fn legend_layout(names: &[&str], left: f64, width: f64) -> Vec<(f64, usize)> {
    let mut out = Vec::with_capacity(names.len());
    let (mut x, mut row) = (left, 0);
    for name in names {
        let w = 40.0 + text_width(name) + 18.0;
        if x > left && x + w > left + width {
            x = left;
            row += 1;
        }
        out.push((x, row));
        x += w;
    }
    out
}

impl Plot {
    /// An empty plot of 800 × 500 px.
    pub fn new(title: &str, x: Axis, y: Axis) -> Self {
        Self {
            title: title.to_owned(),
            x,
            y,
            series: Vec::new(),
            width: 800,
            height: 500,
            id: "plot".to_owned(),
        }
    }

    /// With element ids prefixed `id` (unique within a page).
    pub fn id(mut self, id: &str) -> Self {
        self.id = id.to_owned();
        self
    }

    /// Of `width` × `height` px.
    pub fn size(mut self, width: u32, height: u32) -> Self {
        self.width = width;
        self.height = height;
        self
    }

    /// The number of pixel columns of the frame: an [`Envelope`] of this
    /// many columns draws at full resolution.
    pub fn columns(&self) -> usize {
        (f64::from(self.width) - MARGIN_LEFT - MARGIN_RIGHT).max(1.0) as usize
    }

    /// With one more series.
    pub fn series(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    /// The data range of one axis, mapped (log10 on a log axis), padded.
    fn extent(&self, axis: &Axis, pick: impl Fn(&Series) -> Vec<f64>) -> (f64, f64) {
        if let Some((lo, hi)) = axis.range {
            if let (Some(a), Some(b)) = (axis.map(lo), axis.map(hi)) {
                if b > a {
                    return (a, b);
                }
            }
        }
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for s in &self.series {
            for v in pick(s).into_iter().filter_map(|v| axis.map(v)) {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        match axis.scale {
            Scale::Log => (
                lo.floor(),
                if hi.ceil() > lo.floor() {
                    hi.ceil()
                } else {
                    lo.floor() + 1.0
                },
            ),
            Scale::Linear => {
                let pad = if hi > lo {
                    0.05 * (hi - lo)
                } else {
                    lo.abs().max(1.0) * 0.5
                };
                (lo - pad, hi + pad)
            }
        }
    }

    /// The plot as an SVG document: the frame of `width` × `height` px
    /// with its axes, and below it the legend in as many rows as its names
    /// need (the document is that much taller).
    pub fn to_svg(&self) -> String {
        let w = f64::from(self.width);
        let xr = self.extent(&self.x, |s| s.points.iter().map(|p| p.0).collect());
        let yr = self.extent(&self.y, |s| {
            let mut v: Vec<f64> = s.points.iter().map(|p| p.1).collect();
            if let Some(e) = &s.errors {
                v.extend(e.iter().flat_map(|&(a, b)| [a, b]));
            }
            v
        });
        // Room on the left for the widest tick label beside the axis title.
        let widest = ticks(self.y.scale, yr)
            .iter()
            .filter(|t| t.1)
            .map(|t| text_width(&label(self.y.scale, t.0)))
            .fold(0.0, f64::max);
        let (x0, x1) = (MARGIN_LEFT.max(32.0 + widest + 9.0), w - MARGIN_RIGHT);
        let names: Vec<&str> = self.series.iter().map(|s| s.name.as_str()).collect();
        let legend = legend_layout(&names, x0, x1 - x0);
        let rows = legend.last().map_or(0, |l| l.1 + 1);
        let h = f64::from(self.height);
        let (y0, y1) = (h - MARGIN_BOTTOM, MARGIN_TOP);
        let total_h = h + rows as f64 * LEGEND_ROW + if rows > 0 { 8.0 } else { 0.0 };
        let px = |v: f64| x0 + (v - xr.0) / (xr.1 - xr.0) * (x1 - x0);
        let py = |v: f64| y0 + (v - yr.0) / (yr.1 - yr.0) * (y1 - y0);
        let mut out = String::new();
        let _ = write!(
            out,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{total_h}" viewBox="0 0 {w} {total_h}" font-family="sans-serif" font-size="12">"#
        );
        let _ = write!(
            out,
            r#"<rect width="{w}" height="{total_h}" fill="white"/>"#
        );
        let _ = write!(
            out,
            r#"<text x="{}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
            (x0 + x1) / 2.0,
            escape(&self.title)
        );
        // Grid and ticks.
        for (v, major) in ticks(self.x.scale, xr) {
            let x = px(v);
            let (stroke, len) = tick_style(major);
            let _ = write!(
                out,
                r#"<line x1="{x:.1}" y1="{y1}" x2="{x:.1}" y2="{y0}" stroke="{stroke}"/><line x1="{x:.1}" y1="{y0}" x2="{x:.1}" y2="{:.1}" stroke="black"/>"#,
                y0 + len
            );
            if major {
                let _ = write!(
                    out,
                    r#"<text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                    y0 + 20.0,
                    label(self.x.scale, v)
                );
            }
        }
        for (v, major) in ticks(self.y.scale, yr) {
            let y = py(v);
            let (stroke, len) = tick_style(major);
            let _ = write!(
                out,
                r#"<line x1="{x0}" y1="{y:.1}" x2="{x1}" y2="{y:.1}" stroke="{stroke}"/><line x1="{:.1}" y1="{y:.1}" x2="{x0}" y2="{y:.1}" stroke="black"/>"#,
                x0 - len
            );
            if major {
                let _ = write!(
                    out,
                    r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
                    x0 - 9.0,
                    y + 4.0,
                    label(self.y.scale, v)
                );
            }
        }
        let _ = write!(
            out,
            r#"<rect x="{x0}" y="{y1}" width="{}" height="{}" fill="none" stroke="black"/>"#,
            x1 - x0,
            y0 - y1
        );
        let _ = write!(
            out,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            (x0 + x1) / 2.0,
            h - 12.0,
            escape(&self.x.label)
        );
        let _ = write!(
            out,
            r#"<text transform="translate(18 {}) rotate(-90)" text-anchor="middle">{}</text>"#,
            (y0 + y1) / 2.0,
            escape(&self.y.label)
        );
        // Series, clipped to the frame.
        let _ = write!(
            out,
            r#"<clipPath id="{id}-frame"><rect x="{x0}" y="{y1}" width="{}" height="{}"/></clipPath><g clip-path="url(#{id}-frame)">"#,
            x1 - x0,
            y0 - y1,
            id = escape(&self.id)
        );
        for (i, s) in self.series.iter().enumerate() {
            let color = s.color.as_deref().unwrap_or(PALETTE[i % PALETTE.len()]);
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter_map(|&(x, y)| Some((px(self.x.map(x)?), py(self.y.map(y)?))))
                .collect();
            let pts = decimate(&pts);
            if !pts.is_empty() {
                let mut d = String::new();
                for (k, (x, y)) in pts.iter().enumerate() {
                    let _ = write!(d, "{}{x:.1},{y:.1}", if k == 0 { "M" } else { " L" });
                }
                let dash = if s.dashed {
                    r#" stroke-dasharray="6 4""#
                } else {
                    ""
                };
                let _ = write!(
                    out,
                    r#"<path d="{d}" fill="none" stroke="{color}" stroke-width="1.5"{dash}/>"#
                );
            }
            if let Some(errors) = &s.errors {
                for (&(x, _), &(lo, hi)) in s.points.iter().zip(errors) {
                    let (Some(x), Some(lo), Some(hi)) =
                        (self.x.map(x), self.y.map(lo), self.y.map(hi))
                    else {
                        continue;
                    };
                    let x = px(x);
                    let _ = write!(
                        out,
                        r#"<line x1="{x:.1}" y1="{:.1}" x2="{x:.1}" y2="{:.1}" stroke="{color}"/>"#,
                        py(lo),
                        py(hi)
                    );
                }
            }
        }
        out.push_str("</g>");
        // Legend, below the axis label.
        for (i, (s, &(lx, row))) in self.series.iter().zip(&legend).enumerate() {
            let color = s.color.as_deref().unwrap_or(PALETTE[i % PALETTE.len()]);
            let y = h + 6.0 + LEGEND_ROW * row as f64;
            let dash = if s.dashed {
                r#" stroke-dasharray="6 4""#
            } else {
                ""
            };
            let _ = write!(
                out,
                r#"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{color}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}">{}</text>"#,
                lx,
                lx + 24.0,
                lx + 30.0,
                y + 4.0,
                escape(&s.name)
            );
        }
        out.push_str("</svg>\n");
        out
    }
}

/// A streaming min/max-per-column accumulator over `x` in `[lo, hi)`:
/// for each of `columns` columns the first, lowest, highest and last point
/// pushed into it. Memory is four points per column whatever the length of
/// the series; [`Envelope::points`] gives them in order of x, ready for
/// [`Series::line`]. Points outside the range or not finite are left out.
#[derive(Debug, Clone, PartialEq)]
pub struct Envelope {
    lo: f64,
    hi: f64,
    /// Columns per unit of x.
    scale: f64,
    cols: Vec<Option<[(f64, f64); 4]>>,
}

impl Envelope {
    /// An empty envelope of `columns` columns over `[lo, hi)`.
    pub fn new(lo: f64, hi: f64, columns: usize) -> Self {
        let n = columns.max(1);
        Self {
            lo,
            hi,
            scale: n as f64 / (hi - lo),
            cols: vec![None; n],
        }
    }

    /// One more point, in order of x.
    pub fn push(&mut self, x: f64, y: f64) {
        if let Some(c) = self.column(x) {
            self.push_in(c, x, y);
        }
    }

    /// The column of `x`; `None` outside the range or not finite. Envelopes
    /// of the same range and columns share it: [`Envelope::push_in`].
    pub fn column(&self, x: f64) -> Option<usize> {
        if !x.is_finite() || x < self.lo || x > self.hi || self.hi <= self.lo {
            return None;
        }
        Some((((x - self.lo) * self.scale) as usize).min(self.cols.len() - 1))
    }

    /// One more point in column `c` (from [`Envelope::column`] of `x`);
    /// a `y` not finite is left out.
    pub fn push_in(&mut self, c: usize, x: f64, y: f64) {
        if !y.is_finite() {
            return;
        }
        let Some(slot) = self.cols.get_mut(c) else {
            return;
        };
        match slot {
            None => *slot = Some([(x, y); 4]),
            Some([_, lo, hi, last]) => {
                if y < lo.1 {
                    *lo = (x, y);
                }
                if y > hi.1 {
                    *hi = (x, y);
                }
                *last = (x, y);
            }
        }
    }

    /// The kept points in order of x (duplicates dropped).
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut out: Vec<(f64, f64)> = Vec::new();
        for c in self.cols.iter().flatten() {
            let mut p = *c;
            p.sort_by(|a, b| a.0.total_cmp(&b.0));
            for q in p {
                if out.last() != Some(&q) {
                    out.push(q);
                }
            }
        }
        out
    }
}

/// Points in pixels reduced to at most four per pixel column (the first,
/// the lowest, the highest and the last of the column, in order), so the
/// drawn envelope is the data's.
pub fn decimate(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    if points.len() <= 4 {
        return points.to_vec();
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < points.len() {
        let col = points[i].0.floor();
        let mut j = i;
        let (mut lo, mut hi) = (i, i);
        while j < points.len() && points[j].0.floor() == col {
            if points[j].1 < points[lo].1 {
                lo = j;
            }
            if points[j].1 > points[hi].1 {
                hi = j;
            }
            j += 1;
        }
        let mut keep = vec![i, lo, hi, j - 1];
        keep.sort_unstable();
        keep.dedup();
        out.extend(keep.into_iter().map(|k| points[k]));
        i = j;
    }
    out
}

/// Grid colour and tick length, px, of a major or minor tick.
fn tick_style(major: bool) -> (&'static str, f64) {
    if major {
        ("#ddd", 6.0)
    } else {
        ("#f0f0f0", 3.0)
    }
}

/// Tick positions (in mapped units) with whether each is major.
fn ticks(scale: Scale, (lo, hi): (f64, f64)) -> Vec<(f64, bool)> {
    let mut out = Vec::new();
    match scale {
        Scale::Log => {
            let (a, b) = (lo.floor() as i32, hi.ceil() as i32);
            let every = ((b - a) / 8 + 1).max(1);
            for d in a..=b {
                if d as f64 >= lo - 1e-9 && d as f64 <= hi + 1e-9 && (d - a) % every == 0 {
                    out.push((f64::from(d), true));
                }
                if every == 1 {
                    for k in 2..10 {
                        let v = f64::from(d) + f64::from(k).log10();
                        if v > lo && v < hi {
                            out.push((v, false));
                        }
                    }
                }
            }
        }
        Scale::Linear => {
            let span = hi - lo;
            if !(span > 0.0 && span.is_finite()) {
                return out;
            }
            let raw = span / 6.0;
            let mag = 10f64.powf(raw.log10().floor());
            let step = [1.0, 2.0, 5.0, 10.0]
                .into_iter()
                .map(|m| m * mag)
                .find(|s| *s >= raw)
                .unwrap_or(10.0 * mag);
            let mut v = (lo / step).ceil() * step;
            while v <= hi + 1e-9 * step {
                out.push((if v.abs() < 1e-12 * step { 0.0 } else { v }, true));
                v += step;
            }
        }
    }
    out
}

/// A tick label: `10^k` written out on a log axis, a short number on a linear one.
fn label(scale: Scale, v: f64) -> String {
    match scale {
        Scale::Log => {
            let k = v.round() as i32;
            if (-3..=4).contains(&k) {
                format!("{}", 10f64.powi(k))
            } else {
                format!("1e{k}")
            }
        }
        Scale::Linear => {
            let s = format!("{v:.6}");
            let s = s.trim_end_matches('0').trim_end_matches('.');
            if s == "-0" {
                "0".into()
            } else {
                s.into()
            }
        }
    }
}

/// `text` with XML's special characters escaped.
pub fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes_and_order() {
        let pts: Vec<(f64, f64)> = (0..10_000)
            .map(|i| (i as f64 / 100.0, ((i * 37) % 101) as f64))
            .collect();
        let d = decimate(&pts);
        assert!(d.len() <= 400, "{}", d.len());
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0));
        let max = d.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        let min = d.iter().map(|p| p.1).fold(f64::MAX, f64::min);
        assert_eq!((min, max), (0.0, 100.0));
    }

    #[test]
    fn envelope_keeps_each_columns_extremes_in_bounded_memory() {
        // 2^20 points over [0, 2^20): each point's column, i·100 / 2^20, is exact.
        let n = 1usize << 20;
        let mut e = Envelope::new(0.0, n as f64, 100);
        let f = |i: usize| ((i * 7919) % 1000) as f64 - 500.0;
        for i in 0..n {
            e.push(i as f64, f(i));
        }
        let pts = e.points();
        assert!(pts.len() <= 400, "{}", pts.len());
        assert!(pts.windows(2).all(|w| w[0].0 < w[1].0));
        let col = |i: usize| i * 100 / n;
        for c in 0..100 {
            let data: Vec<f64> = (0..n).filter(|&i| col(i) == c).map(f).collect();
            let kept: Vec<f64> = pts
                .iter()
                .filter(|p| col(p.0 as usize) == c)
                .map(|p| p.1)
                .collect();
            let min = |v: &[f64]| v.iter().copied().fold(f64::MAX, f64::min);
            let max = |v: &[f64]| v.iter().copied().fold(f64::MIN, f64::max);
            assert_eq!(
                (min(&kept), max(&kept)),
                (min(&data), max(&data)),
                "column {c}"
            );
        }
        e.push(f64::NAN, 1.0);
        e.push(2.0 * n as f64, 1.0);
        assert_eq!(e.points().len(), pts.len());
    }

    #[test]
    fn log_ticks_are_decades_with_minor_ticks() {
        let t = ticks(Scale::Log, (-2.0, 1.0));
        let majors: Vec<f64> = t.iter().filter(|t| t.1).map(|t| t.0).collect();
        assert_eq!(majors, [-2.0, -1.0, 0.0, 1.0]);
        assert_eq!(t.iter().filter(|t| !t.1).count(), 3 * 8);
        assert_eq!(label(Scale::Log, -2.0), "0.01");
        assert_eq!(label(Scale::Log, -6.0), "1e-6");
        let lin: Vec<f64> = ticks(Scale::Linear, (0.0, 10.0))
            .iter()
            .map(|t| t.0)
            .collect();
        assert_eq!(lin, [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
    }

    #[test]
    fn legend_names_fit_the_width_without_overlapping() {
        let names = [
            "accelerometers, raw",
            "resolver",
            "accelerometers, low-pass",
            "resolver, low-pass",
            "a rather long legend name of forty chars",
        ];
        let mut p = Plot::new("t", Axis::linear("x"), Axis::linear("y")).size(800, 300);
        for n in names {
            p = p.series(Series::line(n, vec![(0.0, 1.0), (1.0, 2.0)]));
        }
        let svg = p.to_svg();
        let (x0, x1) = (MARGIN_LEFT, 800.0 - MARGIN_RIGHT);
        let layout = legend_layout(&names, x0, x1 - x0);
        let rows = layout.last().unwrap().1 + 1;
        assert!(rows >= 2, "{layout:?}");
        for (k, (&(x, row), name)) in layout.iter().zip(names).enumerate() {
            // The text (from x + 30) ends inside the document.
            assert!(x + 30.0 + text_width(name) <= 800.0, "{name} at {x}");
            if let Some(&(nx, nrow)) = layout.get(k + 1) {
                if nrow == row {
                    assert!(nx >= x + 30.0 + text_width(name), "{name} overlaps");
                }
            }
        }
        // The document is taller by the legend's rows, and names each.
        let h = 300.0 + rows as f64 * LEGEND_ROW + 8.0;
        assert!(svg.contains(&format!("height=\"{h}\"")), "{h}");
        for n in names {
            assert!(svg.contains(&format!(">{n}<")), "{n}");
        }
    }

    #[test]
    fn plot_has_axes_labels_legend_and_escapes() {
        let p = Plot::new("PSD <a&b>", Axis::log("f (Hz)"), Axis::log("µg/√Hz"))
            .series(Series::line(
                "a1",
                vec![(1.0, 10.0), (10.0, 20.0), (0.0, 5.0)],
            ))
            .series(Series::line("limit", vec![(1.0, 30.0), (10.0, 30.0)]).dashed());
        let svg = p.to_svg();
        assert!(svg.contains("PSD &lt;a&amp;b&gt;"));
        assert!(svg.contains("f (Hz)") && svg.contains("µg/√Hz"));
        assert!(svg.contains(">a1<") && svg.contains(">limit<"));
        assert!(svg.contains("stroke-dasharray"));
        assert!(svg.trim_end().ends_with("</svg>"));
    }
}
