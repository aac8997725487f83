//! The report's three files from its [`Doc`]: HTML (inline SVG and CSS, no
//! script, no external resource; `@media print` for A4), Markdown and
//! JSON. Numbers have a fixed format ([`num`], [`fixed`]); everything is
//! escaped ([`crate::svg::escape`]).

use std::fmt::Write as _;

use serde_json::json;

use super::gather::{Doc, PlotDoc};
use crate::svg::escape;
use crate::validate::Stats;

/// A number for people: up to 6 decimals (trailing zeros trimmed) between
/// 1e-3 and 1e6, else 4 digits in exponent form. Deterministic.
pub fn num(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e6).contains(&a) {
        let s = format!("{v:.6}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    } else {
        format!("{v:.4e}")
    }
}

/// `v` with `d` decimals.
pub fn fixed(v: f64, d: usize) -> String {
    let s = format!("{v:.d$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// The traceability block's rows, the same in the HTML and the Markdown.
fn trace_rows(doc: &Doc) -> Vec<(&'static str, String)> {
    let t = &doc.record.trace;
    vec![
        ("recording", t.recording.clone()),
        ("SHA-256 recording", t.recording_sha256.clone()),
        ("software (recording)", opt(&t.software)),
        ("software commit", opt(&t.software_commit)),
        ("report made by", t.report_software.clone()),
        ("plan", opt(&t.plan)),
        ("SHA-256 plan", opt(&t.plan_sha256)),
        ("SHA-256 rig file", opt(&t.rig_sha256)),
        ("SHA-256 calibration", opt(&t.calibration_sha256)),
        ("SHA-256 board file (simulated)", opt(&t.board_sha256)),
        ("board firmware", opt(&t.firmware)),
        ("source", opt(&t.source)),
        ("seed", t.seed.map_or("—".into(), |s| s.to_string())),
        ("station", opt(&t.station)),
        ("DUT", opt(&t.dut)),
        ("operator", opt(&t.operator)),
        ("start (UTC)", opt(&t.start)),
        ("end (UTC)", opt(&t.end)),
        ("SHA-256 canonical record", doc.record_sha256.clone()),
    ]
}

fn opt(v: &Option<String>) -> String {
    v.clone().unwrap_or_else(|| "—".into())
}

const CSS: &str = "body{font-family:sans-serif;max-width:60em;margin:1em auto;padding:0 1em;color:#111;line-height:1.35}\
h1{font-size:1.5em}h2{font-size:1.25em;border-bottom:1px solid #999;margin-top:1.6em}h3{font-size:1.05em}\
table{border-collapse:collapse;margin:.5em 0;font-size:.9em}td,th{border:1px solid #bbb;padding:.2em .45em;text-align:left;vertical-align:top}\
th{background:#eee}td.n{text-align:right;font-variant-numeric:tabular-nums}\
.PASS{background:#d9f2d9}.FAIL{background:#f8d0d0}.UNSET,.DATA_QUALITY,.ERROR,.ABORTED{background:#fbe7c0}\
.verdict{font-size:1.3em;padding:.5em;border:2px solid #333}\
figure{margin:.8em 0;page-break-inside:avoid;break-inside:avoid}figure svg{max-width:100%;height:auto}figcaption{font-size:.85em;color:#333}\
code{font-family:monospace,monospace;font-size:.85em;word-break:break-all}\
@media print{@page{size:A4;margin:15mm}body{max-width:none;margin:0;font-size:10pt}h2{page-break-after:avoid;break-after:avoid}\
section.phase{page-break-before:always;break-before:page}table{page-break-inside:avoid;break-inside:avoid}tr{break-inside:avoid}a{color:inherit;text-decoration:none}}";

fn stats_rows(out: &mut String, rows: &[(&str, Option<&Stats>)]) {
    out.push_str("<table><tr><th></th><th>n</th><th>mean °</th><th>std °</th><th>rms °</th><th>max |e| °</th><th>p95 |e| °</th><th>rms rad</th></tr>");
    for (label, s) in rows {
        match s {
            Some(s) => {
                let _ = write!(
                    out,
                    "<tr><td>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td></tr>",
                    escape(label),
                    s.n,
                    fixed(s.mean.to_degrees(), 4),
                    fixed(s.std.to_degrees(), 4),
                    fixed(s.rms.to_degrees(), 4),
                    fixed(s.max_abs.to_degrees(), 4),
                    fixed(s.p95_abs.to_degrees(), 4),
                    num(s.rms)
                );
            }
            None => {
                let _ = write!(
                    out,
                    "<tr><td>{}</td><td colspan=7>no samples</td></tr>",
                    escape(label)
                );
            }
        }
    }
    out.push_str("</table>");
}

fn figure(out: &mut String, p: &PlotDoc) {
    let _ = write!(
        out,
        "<figure id=\"{}\">{}<figcaption>{}</figcaption></figure>",
        escape(&p.id),
        p.svg.trim_end(),
        escape(&p.caption)
    );
}

/// `report.html`.
pub fn html(doc: &Doc) -> String {
    let r = &doc.record;
    let t = &r.trace;
    let mut o = String::new();
    o.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>");
    let _ = write!(
        o,
        "Acceptance report: {} — {}</title><style>{CSS}</style></head><body>",
        escape(&opt(&t.plan)),
        escape(&r.verdict.outcome)
    );
    let _ = write!(
        o,
        "<h1>Acceptance report: {}</h1>",
        escape(&opt(&t.plan).replace('—', &t.recording))
    );
    // Verdict first.
    let _ = write!(
        o,
        "<p class=\"verdict {0}\" id=\"verdict\">Verdict: <b>{0}</b>{1}</p><ul>",
        escape(&r.verdict.outcome),
        if r.verdict.marginal {
            " (marginal)"
        } else {
            ""
        }
    );
    for w in &r.verdict.why {
        let _ = write!(o, "<li>{}</li>", escape(w));
    }
    o.push_str("</ul>");
    // Requirements.
    o.push_str("<h2 id=\"requirements\">Requirements</h2><table><tr><th>id</th><th>phase</th><th>description</th><th>limit</th><th>value</th><th>units</th><th>outcome</th><th>evidence</th></tr>");
    for q in &r.requirements {
        let _ = write!(
            o,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=n>{}</td><td>{}</td><td class=\"{}\">{}{}</td><td><a href=\"#{}\">plot</a></td></tr>",
            escape(&q.id),
            escape(&q.phase),
            escape(&q.description),
            escape(&q.limit),
            q.value.map_or("—".into(), num),
            escape(&q.units),
            escape(&q.outcome),
            escape(&q.outcome),
            if q.marginal { " (marginal)" } else { "" },
            escape(&q.evidence)
        );
    }
    o.push_str(if t.plan.is_some() {
        "</table><p>Requirement values are the run's own measurements (over each phase's measured windows, as <code>rig run</code> took them); the figures below are the validation's over whole phases.</p>"
    } else {
        "</table><p>A recording without a plan: the requirements are <code>rig validate</code>'s limits, the values its figures over the whole recording.</p>"
    });
    // Traceability.
    o.push_str("<h2 id=\"traceability\">Traceability</h2><table>");
    let rows = trace_rows(doc);
    for (k, v) in rows {
        let _ = write!(
            o,
            "<tr><th>{}</th><td><code>{}</code></td></tr>",
            escape(k),
            escape(&v)
        );
    }
    o.push_str("</table>");
    // Whole run.
    let v = &r.validation;
    let _ = write!(
        o,
        "<h2 id=\"overview\">Whole run</h2><p>{} samples, {} used, {} excluded; error = estimate − resolver; {} Hz zero-phase low-pass.</p>",
        v.total,
        v.samples,
        v.excluded,
        num(v.lowpass_hz)
    );
    stats_rows(
        &mut o,
        &[
            ("raw", v.raw.as_ref()),
            ("low-pass", v.lowpass.as_ref()),
            ("raw, delay-compensated", v.aligned.raw.as_ref()),
            ("low-pass, delay-compensated", v.aligned.lowpass.as_ref()),
        ],
    );
    for p in &doc.overview {
        figure(&mut o, p);
    }
    let _ = write!(
        o,
        "<h2 id=\"delay\">Delay</h2><p>Delay of the estimate behind the resolver (whole run): <b>{}</b>.</p>",
        v.aligned
            .delay_s
            .map_or("not determinable (too little motion)".into(), |d| format!("{} ms", fixed(d * 1e3, 3)))
    );
    if let Some(p) = &doc.forced_plot {
        o.push_str("<h2 id=\"frequency\">Error against frequency</h2><table><tr><th>phase</th><th>frequency Hz</th><th>rms raw °</th><th>rms low-pass °</th><th>max |e| low-pass °</th></tr>");
        for f in &r.forced {
            let g = |s: Option<&Stats>, h: fn(&Stats) -> f64| {
                s.map_or("—".into(), |s| fixed(h(s).to_degrees(), 4))
            };
            let _ = write!(
                o,
                "<tr><td>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td></tr>",
                escape(&f.phase),
                num(f.frequency_hz),
                g(f.raw.as_ref(), |s| s.rms),
                g(f.lowpass.as_ref(), |s| s.rms),
                g(f.lowpass.as_ref(), |s| s.max_abs)
            );
        }
        o.push_str("</table>");
        figure(&mut o, p);
    }
    // Data quality.
    let q = &r.quality;
    o.push_str("<h2 id=\"quality\">Data quality</h2><table>");
    let mut dq: Vec<(String, String)> = vec![
        ("samples read".into(), q.total.to_string()),
        ("used".into(), q.used.to_string()),
        ("excluded".into(), q.excluded.to_string()),
        (
            "lost (sequence gaps)".into(),
            q.lost.map_or("—".into(), |n| n.to_string()),
        ),
        (
            "repeated or backwards".into(),
            q.repeated_or_backwards
                .map_or("—".into(), |n| n.to_string()),
        ),
        (
            "sample period µs".into(),
            q.period_us.map_or("—".into(), num),
        ),
    ];
    for (k, n) in &q.excluded_by_reason {
        dq.push((format!("excluded: {k}"), n.to_string()));
    }
    for (k, n) in &q.decode_problems {
        dq.push((format!("decode problem: {k}"), n.to_string()));
    }
    if q.decode_problems.is_empty() {
        dq.push(("decode problems".into(), "0".into()));
    }
    for (k, n) in &q.timing {
        dq.push((format!("timing: {k}"), n.to_string()));
    }
    for (k, n) in &q.decode_totals {
        dq.push((format!("decoder total: {k}"), n.clone()));
    }
    for (k, n) in dq {
        let _ = write!(
            o,
            "<tr><th>{}</th><td class=n>{}</td></tr>",
            escape(&k),
            escape(&n)
        );
    }
    o.push_str("</table>");
    if !q.findings.is_empty() {
        o.push_str("<ul>");
        for f in &q.findings {
            let _ = write!(o, "<li>{}</li>", escape(f));
        }
        o.push_str("</ul>");
    }
    // Calibration.
    let c = &r.calibration;
    o.push_str("<h2 id=\"calibration\">Calibration</h2>");
    if c.parameters.is_empty() && c.residuals.is_empty() {
        let _ = write!(
            o,
            "<p>The recording holds no calibration (<code>rig.calibration</code>). {}</p>",
            escape(c.note.as_deref().unwrap_or(""))
        );
    } else {
        let _ = write!(
            o,
            "<p>From {} (SHA-256 <code>{}</code>).</p><table><tr><th>parameter</th><th>value</th><th>σ</th></tr>",
            escape(&opt(&c.origin)),
            escape(&opt(&c.sha256))
        );
        for p in &c.parameters {
            let _ = write!(
                o,
                "<tr><td><code>{}</code></td><td class=n>{}</td><td class=n>{}</td></tr>",
                escape(&p.key),
                escape(&p.value),
                escape(&opt(&p.sigma))
            );
        }
        o.push_str("</table><h3>Residuals</h3><table>");
        for p in &c.residuals {
            let _ = write!(
                o,
                "<tr><td><code>{}</code></td><td class=n>{}</td></tr>",
                escape(&p.key),
                escape(&p.value)
            );
        }
        o.push_str("</table>");
    }
    o.push_str("<h2 id=\"analysis\">Sensitivity and error budget</h2>");
    error_analysis_html(&mut o, r);
    for (name, entries) in &r.analysis {
        let _ = write!(o, "<h3>{}</h3><table>", escape(name));
        for (k, v) in entries {
            let _ = write!(o, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(v));
        }
        o.push_str("</table>");
    }
    // Phases.
    for (p, plots) in r.phases.iter().zip(&doc.phase_plots) {
        let end = p.end_s.map_or("end".into(), num);
        let _ = write!(
            o,
            "<section class=\"phase\" id=\"{}\"><h2>Phase {}</h2><p>{}[{}, {}) s{}</p>",
            escape(&p.anchor),
            escape(&p.name),
            p.kind
                .as_ref()
                .map_or(String::new(), |k| format!("{}, ", escape(k))),
            num(p.start_s),
            end,
            p.frequency_hz
                .map_or(String::new(), |f| format!(", forced at {} Hz", num(f)))
        );
        if let Some(pr) = v.phases.get(&p.name) {
            let _ = write!(
                o,
                "<p>{} samples used, {} excluded.</p>",
                pr.samples, pr.excluded
            );
            stats_rows(
                &mut o,
                &[
                    ("raw", pr.raw.as_ref()),
                    ("low-pass", pr.lowpass.as_ref()),
                    ("raw, delay-compensated", pr.aligned.raw.as_ref()),
                    ("low-pass, delay-compensated", pr.aligned.lowpass.as_ref()),
                ],
            );
        }
        for f in plots {
            figure(&mut o, f);
        }
        o.push_str("</section>");
    }
    let _ = writeln!(
        o,
        "<hr><p>Regenerate with <code>rig report {} --out DIR</code>: the files are byte-identical. Canonical record SHA-256 <code>{}</code> (in report.json).</p></body></html>",
        escape(&t.recording),
        doc.record_sha256
    );
    o
}

/// `° (rad)` of an angle in rad.
fn deg_rad(v: f64) -> String {
    format!("{}° ({} rad)", num(v.to_degrees()), num(v))
}

/// The sensitivity and budget section ([`super::budget`]).
fn error_analysis_html(o: &mut String, r: &super::gather::Record) {
    let a = &r.error_analysis;
    let _ = write!(
        o,
        "<p>Computed for this recording (<code>rig sensitivity</code> and <code>rig budget</code>, the paper's eqs. 9–13) with the rig file: {}; calibration: {}; over {} of its {} samples{}.</p>",
        escape(&a.rig),
        escape(a.calibration.as_deref().unwrap_or("none")),
        a.samples_used,
        a.samples_seen,
        if a.every > 1 {
            format!(" (every {}th, uniformly: these are summaries of coefficients along the motion; every number of the knee error above is over all samples)", a.every)
        } else {
            String::new()
        }
    );
    for n in &a.notes {
        let _ = write!(o, "<p>{}</p>", escape(n));
    }
    if let Some(s) = &a.sensitivity {
        let _ = write!(
            o,
            "<h3 id=\"sensitivity\">Sensitivity of the knee angle ψ</h3><p>Mean and std over {} valid samples of ∂ψ per unit error of each source (the paper's Fig. 8): closed form, and by {}. Site error = true distance minus the rig file's.</p><table><tr><th>source</th><th>unit</th><th>mean</th><th>std</th><th>numeric mean</th><th>numeric std</th></tr>",
            s.valid_samples,
            escape(&a.perturbation)
        );
        for name in estimator::sensitivity::SOURCE_NAMES {
            if let Some(p) = s.per_unit.get(name) {
                let _ = write!(
                    o,
                    "<tr><td>{name}</td><td>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td><td class=n>{}</td></tr>",
                    if name.starts_with('a') { "rad per m/s²" } else { "rad per m" },
                    num(p.analytic_mean),
                    num(p.analytic_std),
                    num(p.numeric_mean),
                    num(p.numeric_std)
                );
            }
        }
        o.push_str("</table>");
    }
    let _ = write!(
        o,
        "<h3 id=\"budget\">Error budget</h3><p>Error specification: {}.</p>",
        escape(&a.spec_origin)
    );
    if !a.spec.is_empty() {
        o.push_str(
            "<table><tr><th>source</th><th>mean</th><th>std</th><th>unit</th><th>from</th></tr>",
        );
        for s in &a.spec {
            let _ = write!(
                o,
                "<tr><td>{}</td><td class=n>{}</td><td class=n>{}</td><td>{}</td><td>{}</td></tr>",
                escape(&s.source),
                num(s.mean),
                num(s.std),
                escape(&s.unit),
                escape(&s.from)
            );
        }
        o.push_str("</table>");
    }
    if let Some(b) = &a.budget {
        let v = &r.validation;
        let measured = |s: Option<&Stats>| {
            s.map_or("—".into(), |s| {
                format!("mean {}, std {}", deg_rad(s.mean), deg_rad(s.std))
            })
        };
        let _ = write!(
            o,
            "<table><tr><th>predicted knee error (over {} samples)</th><td>mean {}, std {}</td></tr><tr><th>of which random</th><td>std {}</td></tr><tr><th>systematic (the means, as their cost changes)</th><td>std {}</td></tr><tr><th>measured, raw</th><td>{}</td></tr><tr><th>measured, raw, delay-compensated</th><td>{}</td></tr></table>",
            b.samples,
            deg_rad(b.predicted.mean_rad),
            deg_rad(b.predicted.std_rad),
            deg_rad(b.random_std_rad),
            deg_rad(b.systematic_std_rad),
            measured(v.raw.as_ref()),
            measured(v.aligned.raw.as_ref())
        );
        o.push_str("<table><tr><th>source alone</th><th>mean °</th><th>std °</th></tr>");
        for (k, p) in &b.per_source {
            let _ = write!(
                o,
                "<tr><td>{}</td><td class=n>{}</td><td class=n>{}</td></tr>",
                escape(k),
                num(p.mean_rad.to_degrees()),
                num(p.std_rad.to_degrees())
            );
        }
        o.push_str("</table><p>The prediction covers the sensor errors of eq. 9 alone; the measured error also holds the estimator's delay and everything outside that model.</p>");
    }
    if !a.not_covered.is_empty() {
        o.push_str("<p>Board errors outside the first-order budget (not predicted):</p><ul>");
        for n in &a.not_covered {
            let _ = write!(o, "<li>{}</li>", escape(n));
        }
        o.push_str("</ul>");
    }
    if r.analysis.is_empty() {
        o.push_str("<p>The recording stores no <code>rig.sensitivity</code> or <code>rig.budget</code> record of its own.</p>");
    }
}

/// `report.md`.
pub fn markdown(doc: &Doc) -> String {
    let r = &doc.record;
    let t = &r.trace;
    let md = |s: &str| s.replace('|', "\\|").replace('\n', " ");
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# Acceptance report: {}\n",
        md(&opt(&t.plan).replace('—', &t.recording))
    );
    let _ = writeln!(
        o,
        "**Verdict: {}{}**\n",
        r.verdict.outcome,
        if r.verdict.marginal {
            " (marginal)"
        } else {
            ""
        }
    );
    for w in &r.verdict.why {
        let _ = writeln!(o, "- {}", md(w));
    }
    o.push_str("\n## Requirements\n\n| id | phase | description | limit | value | units | outcome | evidence |\n|---|---|---|---|---:|---|---|---|\n");
    for q in &r.requirements {
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} | {}{} | report.html#{} |",
            md(&q.id),
            md(&q.phase),
            md(&q.description),
            md(&q.limit),
            q.value.map_or("—".into(), num),
            md(&q.units),
            q.outcome,
            if q.marginal { " (marginal)" } else { "" },
            q.evidence
        );
    }
    o.push_str("\n## Traceability\n\n| | |\n|---|---|\n");
    for (k, v) in trace_rows(doc) {
        let _ = writeln!(o, "| {k} | `{}` |", md(&v));
    }
    let v = &r.validation;
    o.push_str("\n## Error statistics (°)\n\n| selection | n | mean | std | rms | max | p95 |\n|---|---:|---:|---:|---:|---:|---:|\n");
    let mut row = |label: String, s: Option<&Stats>| {
        if let Some(s) = s {
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} |",
                md(&label),
                s.n,
                fixed(s.mean.to_degrees(), 4),
                fixed(s.std.to_degrees(), 4),
                fixed(s.rms.to_degrees(), 4),
                fixed(s.max_abs.to_degrees(), 4),
                fixed(s.p95_abs.to_degrees(), 4)
            );
        }
    };
    row("whole run, raw".into(), v.raw.as_ref());
    row("whole run, low-pass".into(), v.lowpass.as_ref());
    for p in &r.phases {
        if let Some(pr) = v.phases.get(&p.name) {
            row(format!("{}, raw", p.name), pr.raw.as_ref());
            row(format!("{}, low-pass", p.name), pr.lowpass.as_ref());
        }
    }
    let _ = writeln!(
        o,
        "\nDelay: {}\n",
        v.aligned
            .delay_s
            .map_or("not determinable".into(), |d| format!(
                "{} ms",
                fixed(d * 1e3, 3)
            ))
    );
    let q = &r.quality;
    let _ = writeln!(
        o,
        "## Data quality\n\n{} samples, {} used, {} excluded, lost {}, decode problems {}.\n",
        q.total,
        q.used,
        q.excluded,
        q.lost.map_or("—".into(), |n| n.to_string()),
        q.decode_problems.values().sum::<u64>()
    );
    for f in &q.findings {
        let _ = writeln!(o, "- {}", md(f));
    }
    let a = &r.error_analysis;
    let _ = writeln!(
        o,
        "\n## Sensitivity and error budget\n\nOver {} of {} samples; error specification: {}.\n",
        a.samples_used,
        a.samples_seen,
        md(&a.spec_origin)
    );
    if let Some(b) = &a.budget {
        let _ = writeln!(
            o,
            "Predicted knee error: mean {}, std {} (random {}, systematic {}).\n",
            deg_rad(b.predicted.mean_rad),
            deg_rad(b.predicted.std_rad),
            deg_rad(b.random_std_rad),
            deg_rad(b.systematic_std_rad)
        );
    }
    for n in &a.notes {
        let _ = writeln!(o, "- {}", md(n));
    }
    let _ = writeln!(
        o,
        "\nThe plots and the sensitivity table are in report.html."
    );
    o
}

/// `report.json`: the canonical record, its SHA-256, and the plots' anchors.
pub fn json(doc: &Doc) -> String {
    let record: serde_json::Value =
        serde_json::from_str(&doc.record_json).unwrap_or(serde_json::Value::Null);
    let v = json!({
        "schema": "rig.report/1",
        "record_sha256": doc.record_sha256,
        "record": record,
    });
    serde_json::to_string_pretty(&v).unwrap_or_default() + "\n"
}
