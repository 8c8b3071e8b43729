//! report.html: one self-contained page — inline CSS, the error maps as base64 PNG data
//! URIs, the histogram as inline SVG (no namespace URL: HTML5 does not need one), no
//! scripts and no link to anything outside the file, so it opens offline and archives as
//! one file.
use super::errormap::{map_colour, three_significant, tick_label, ticks, View};
use super::{base64, ColourScale, CompareReport, ReportSection};
use mesometry_core::deviation::DeviationStats;
use std::fmt::Write;

/// Escapes text for HTML element content and attribute values.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// A value for a table cell: fixed decimals for ordinary magnitudes, scientific for tiny
/// ones (a noise-free comparison), a dash when there is none.
pub fn num(x: f64) -> String {
    if !x.is_finite() {
        "—".into()
    } else if x != 0.0 && x.abs() < 1e-3 {
        format!("{x:.2e}")
    } else if x.abs() >= 1e6 {
        format!("{x:.4e}")
    } else {
        format!("{x:.4}")
    }
}

fn opt(x: Option<f64>) -> String {
    x.map_or_else(|| "—".into(), num)
}

const CSS: &str = "body{font-family:system-ui,-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:2em auto;\
max-width:1100px;color:#1a1a1a;padding:0 1em;line-height:1.4}\
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}\
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}\
th,td{border:1px solid #d0d0d0;padding:.25em .6em;text-align:right}th{background:#f2f2f2}\
td.t,th.t{text-align:left}caption{caption-side:bottom;text-align:left;color:#555;font-size:.9em;padding-top:.3em}\
.cards{display:flex;flex-wrap:wrap;gap:.8em}.card{border:1px solid #d0d0d0;border-radius:6px;padding:.5em .9em;min-width:9em}\
.card b{display:block;font-size:1.3em}.muted{color:#666}figure{margin:1em 0}\
figure img{max-width:100%;height:auto;border:1px solid #ddd}figcaption{color:#555;font-size:.9em}\
pre{background:#f7f7f7;padding:.6em;overflow:auto;font-size:.85em}.bad{color:#a50026}.ok{color:#1a7a1a}\
.banner{background:#a50026;color:#fff;padding:.8em 1.2em;border-radius:6px;margin:1em 0}\
.note{background:#fff6d5;padding:.5em 1em;border-radius:6px;margin:1em 0}";

fn stats_cells(s: &DeviationStats) -> String {
    let mut o = format!("<td>{}</td>", s.count);
    for v in [s.mean, s.std, s.min, s.max, s.rms, s.p05, s.p95] {
        let _ = write!(o, "<td>{}</td>", num(v));
    }
    o
}

const STAT_HEAD: &str = "<th>points</th><th>mean</th><th>std</th><th>min</th><th>max</th><th>RMS</th><th>P5</th><th>P95</th>";

fn section_table(s: &ReportSection) -> String {
    let with_ref = s.rows.iter().any(|r| r.reference.is_some());
    let mut o = format!("<h2>{}</h2>\n", escape(&s.title));
    if let Some(src) = &s.source {
        let _ = writeln!(o, "<p class=\"muted\">from {}</p>", escape(src));
    }
    o += "<table><tr><th class=\"t\">quantity</th><th>nominal</th><th>measured</th><th>deviation</th><th>uncertainty (1σ)</th>";
    if with_ref {
        o += "<th>reference</th><th>measured − reference</th>";
    }
    o += "<th class=\"t\">unit</th></tr>\n";
    for r in &s.rows {
        let _ = write!(
            o,
            "<tr><td class=\"t\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
            escape(&r.name),
            opt(r.nominal),
            opt(r.measured),
            opt(r.deviation),
            opt(r.uncertainty)
        );
        if with_ref {
            let diff = r.measured.zip(r.reference).map(|(m, t)| m - t);
            let _ = write!(o, "<td>{}</td><td>{}</td>", opt(r.reference), opt(diff));
        }
        let _ = writeln!(o, "<td class=\"t\">{}</td></tr>", escape(&r.unit));
    }
    o += "</table>\n";
    if !s.notes.is_empty() {
        o += "<ul>";
        for n in &s.notes {
            let _ = write!(o, "<li>{}</li>", escape(n));
        }
        o += "</ul>\n";
    }
    for f in &s.figures {
        // An analysis's SVG is inlined only when it is one plain <svg> element without
        // scripts or links out, so the page stays self-contained and inert.
        if svg_is_inert(&f.svg) {
            let _ = writeln!(o, "<figure class=\"svg\">{}<figcaption>{}</figcaption></figure>", f.svg, escape(&f.caption));
        } else {
            let _ = writeln!(o, "<p class=\"muted\">figure “{}” left out: not a self-contained SVG</p>", escape(&f.caption));
        }
    }
    o
}

/// True for one `<svg>…</svg>` element with no script, event handler, foreign object
/// or external reference.
fn svg_is_inert(svg: &str) -> bool {
    let t = svg.trim();
    let lower = t.to_ascii_lowercase();
    t.starts_with("<svg")
        && t.ends_with("</svg>")
        && !["<script", "javascript:", "<foreignobject", " on", "href=\"http", "href='http", "<iframe", "<image"]
            .iter()
            .any(|bad| {
                if *bad == " on" {
                    // Event-handler attributes (onload=, onclick= …).
                    lower.match_indices(" on").any(|(i, _)| {
                        let rest = &lower[i + 3..];
                        let name_len = rest.chars().take_while(|c| c.is_ascii_alphabetic()).count();
                        name_len > 0 && rest[name_len..].trim_start().starts_with('=')
                    })
                } else {
                    lower.contains(bad)
                }
            })
}

fn analysis_failures(report: &CompareReport) -> String {
    if report.analysis_errors.is_empty() {
        return String::new();
    }
    let mut o = String::from("<h2>Analyses without a result</h2>\n<ul>");
    for f in &report.analysis_errors {
        let what = if f.not_applicable { "not applicable" } else { "failed" };
        let _ = write!(o, "<li><b>{}</b> {what}: {}</li>", escape(&f.plugin), escape(&f.message));
    }
    o += "</ul>\n";
    o
}

/// Number of histogram bins over [−range, range].
pub const HIST_BINS: usize = 48;

/// Counts of `values` in [`HIST_BINS`] equal bins over [−range, range] (the last bin
/// closed), and the counts below and above.
pub fn histogram(values: &[f64], range: f64) -> (Vec<usize>, usize, usize) {
    let mut bins = vec![0usize; HIST_BINS];
    let (mut below, mut above) = (0, 0);
    let w = 2.0 * range / HIST_BINS as f64;
    for &v in values {
        if v < -range {
            below += 1;
        } else if v > range {
            above += 1;
        } else {
            let k = (((v + range) / w).floor() as usize).min(HIST_BINS - 1);
            bins[k] += 1;
        }
    }
    (bins, below, above)
}

/// The deviation histogram as inline SVG, bars in the error-map colours.
fn histogram_svg(values: &[f64], scale: &ColourScale) -> String {
    let r = scale.range_um;
    let (bins, below, above) = histogram(values, r);
    let (w, h, left, bottom, top) = (760.0, 280.0, 60.0, 40.0, 12.0);
    let (pw, ph) = (w - left - 20.0, h - bottom - top);
    let max = bins.iter().copied().max().unwrap_or(0).max(1) as f64;
    let mut o = format!(
        "<svg width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" role=\"img\" aria-label=\"deviation histogram\" \
         style=\"font-family:sans-serif;font-size:11px\">\n"
    );
    let bw = pw / HIST_BINS as f64;
    for (k, &c) in bins.iter().enumerate() {
        let t = (k as f64 + 0.5) / HIST_BINS as f64;
        let [cr, cg, cb] = map_colour(t);
        let bh = ph * c as f64 / max;
        let _ = writeln!(
            o,
            "<rect x=\"{:.2}\" y=\"{:.2}\" width=\"{:.2}\" height=\"{:.2}\" fill=\"rgb({cr},{cg},{cb})\" stroke=\"#555\" stroke-width=\"0.4\"><title>{}</title></rect>",
            left + k as f64 * bw,
            top + ph - bh,
            bw,
            bh,
            c
        );
    }
    // Axes.
    let _ = writeln!(o, "<line x1=\"{left}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"#222\"/>", top + ph, left + pw, top + ph);
    let _ = writeln!(o, "<line x1=\"{left}\" y1=\"{top}\" x2=\"{left}\" y2=\"{}\" stroke=\"#222\"/>", top + ph);
    let (step, ts) = ticks(r);
    for v in ts {
        let x = left + pw * (v + r) / (2.0 * r);
        let _ = writeln!(
            o,
            "<line x1=\"{x:.2}\" y1=\"{}\" x2=\"{x:.2}\" y2=\"{}\" stroke=\"#222\"/><text x=\"{x:.2}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            top + ph,
            top + ph + 5.0,
            top + ph + 17.0,
            escape(&tick_label(v, step))
        );
    }
    let _ = writeln!(
        o,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">deviation (µm)</text>",
        left + pw / 2.0,
        h - 4.0
    );
    let _ = writeln!(o, "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>", left - 4.0, top + 8.0, max as usize);
    let _ = writeln!(o, "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">0</text>", left - 4.0, top + ph);
    let _ = writeln!(
        o,
        "<text x=\"14\" y=\"{}\" transform=\"rotate(-90 14 {})\" text-anchor=\"middle\">points</text>",
        top + ph / 2.0,
        top + ph / 2.0
    );
    o += "</svg>\n";
    let _ = writeln!(
        o,
        "<p class=\"muted\">{} bins of {} µm over ±{} µm; {} points below and {} above the range are not drawn.</p>",
        HIST_BINS,
        three_significant(2.0 * r / HIST_BINS as f64),
        three_significant(r),
        below,
        above
    );
    o
}

/// The page.
pub fn page(
    report: &CompareReport,
    scale: &ColourScale,
    deviations: &[f64],
    unassigned_points: usize,
    views: &[View; 3],
    pngs: &[Vec<u8>],
) -> String {
    let reg = &report.registration;
    let dev = &report.deviation;
    let ov = &dev.overall;
    let mut o = String::with_capacity(pngs.iter().map(|p| p.len() * 4 / 3 + 100).sum::<usize>() + 64 * 1024);
    o += "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n";
    let _ = writeln!(o, "<title>mesometry report — {}</title>", escape(&report.inputs.scan));
    let _ = writeln!(o, "<style>{CSS}</style>\n</head>\n<body>");
    o += "<h1>Comparison report</h1>\n";
    let _ = writeln!(
        o,
        "<p class=\"muted\">scan <b>{}</b> against model <b>{}</b> ({}); mesometry {}. All lengths in µm.</p>",
        escape(&report.inputs.scan),
        escape(&report.inputs.model),
        escape(&report.inputs.units),
        env!("CARGO_PKG_VERSION")
    );

    if !report.pose_trusted() {
        o += "<div class=\"banner\"><b>The pose is not trusted.</b> Every deviation and dimension below stands on it \
              and may be wrong:<ul>";
        for w in &report.warnings {
            let _ = write!(o, "<li>{}</li>", escape(w));
        }
        o += "</ul></div>\n";
    } else if !report.warnings.is_empty() {
        o += "<div class=\"note\"><ul>";
        for w in &report.warnings {
            let _ = write!(o, "<li>{}</li>", escape(w));
        }
        o += "</ul></div>\n";
    }

    // Summary cards.
    o += "<h2>Summary</h2>\n<div class=\"cards\">\n";
    let conv = if reg.converged { "<span class=\"ok\">converged</span>" } else { "<span class=\"bad\">not converged</span>" };
    let cards = [
        ("deviation RMS", format!("{} µm", num(ov.rms))),
        ("mean ± std", format!("{} ± {} µm", num(ov.mean), num(ov.std))),
        ("P5 … P95", format!("{} … {} µm", num(ov.p05), num(ov.p95))),
        ("min … max", format!("{} … {} µm", num(ov.min), num(ov.max))),
        ("registration RMS", format!("{} µm", num(reg.rms_um))),
        ("points / inliers", format!("{} / {}", reg.points, reg.inliers)),
    ];
    for (k, v) in cards {
        let _ = writeln!(o, "<div class=\"card\"><span class=\"muted\">{k}</span><b>{}</b></div>", escape(&v));
    }
    let _ = writeln!(
        o,
        "<div class=\"card\"><span class=\"muted\">fit</span><b>{conv}</b>{} iterations, {} s</div>\n</div>",
        reg.iterations,
        num(reg.seconds)
    );
    let acc = &report.point_accounting;
    let _ = writeln!(
        o,
        "<p>{} of {} points in the statistics; excluded: {} without a face within the correspondence \
         distance (grey in the maps), {} beyond a face's edge and {} rejected as outliers by the \
         registration, {} not finite. \
         Deviation = signed distance along the outward normal of the nominal surface: positive = \
         material outside nominal.</p>",
        acc.used,
        acc.total,
        acc.excluded.no_face_within_max_distance,
        acc.excluded.beyond_face_edge,
        acc.excluded.outlier_rejected,
        acc.excluded.non_finite
    );

    // Registration.
    o += "<h2>Registration</h2>\n";
    // What set the pose: the whole cloud, or datum/feature alignment on named features.
    let al = &reg.alignment;
    let _ = writeln!(
        o,
        "<p>Alignment: <b>{}</b>{}</p>",
        escape(if al.method.is_empty() { "best-fit" } else { &al.method }),
        if al.features.is_empty() { String::new() } else { format!(" on {}", escape(&al.features.join(", "))) }
    );
    o += "<table><caption>Transform cloud → model, p′ = R·p + t (row-major, µm).</caption>\n";
    for row in &reg.transform {
        o += "<tr>";
        for v in row {
            let _ = write!(o, "<td>{v:.9}</td>");
        }
        o += "</tr>\n";
    }
    o += "</table>\n<table><tr><th class=\"t\">standard uncertainty (1σ)</th><th>x</th><th>y</th><th>z</th></tr>\n";
    let u = &reg.uncertainty;
    let _ = writeln!(
        o,
        "<tr><td class=\"t\">rotation (µrad)</td><td>{}</td><td>{}</td><td>{}</td></tr>",
        num(u.rotation_urad[0]),
        num(u.rotation_urad[1]),
        num(u.rotation_urad[2])
    );
    let _ = writeln!(
        o,
        "<tr><td class=\"t\">translation (µm)</td><td>{}</td><td>{}</td><td>{}</td></tr>\n</table>",
        num(u.translation_um[0]),
        num(u.translation_um[1]),
        num(u.translation_um[2])
    );
    if !reg.held_dofs.is_empty() {
        let _ = writeln!(
            o,
            "<p>Held at the initial pose ({}): the model's shape does not determine them, and they move no point \
             off its surfaces.</p>",
            escape(&reg.held_dofs.join(", "))
        );
    }

    // Per feature.
    o += "<h2>Deviation per feature</h2>\n";
    let _ = writeln!(o, "<table><tr><th class=\"t\">feature</th><th class=\"t\">label</th><th>faces</th>{STAT_HEAD}</tr>");
    for f in &dev.per_feature {
        let _ = writeln!(
            o,
            "<tr><td class=\"t\">{}</td><td class=\"t\">{}</td><td>{}</td>{}</tr>",
            escape(&f.feature),
            escape(f.label.as_deref().unwrap_or("")),
            f.faces,
            stats_cells(&f.stats)
        );
    }
    let _ = writeln!(o, "<tr><th class=\"t\">all</th><td></td><td></td>{}</tr>", stats_cells(ov));
    o += "<caption>µm. std: sample standard deviation; P5/P95: percentiles by linear interpolation \
          between closest ranks.</caption></table>\n";

    // Error maps.
    o += "<h2>Error maps</h2>\n";
    let _ = writeln!(
        o,
        "<p>Colour: blue = material missing, red = material in excess, over ±{} µm (±max(|P2|, |P98|)); \
         beyond that the colours saturate.</p>",
        three_significant(scale.range_um)
    );
    for (v, png) in views.iter().zip(pngs) {
        let _ = writeln!(
            o,
            "<figure><img alt=\"error map, {} view\" width=\"{}\" height=\"{}\" src=\"data:image/png;base64,{}\">\
             <figcaption>errormap-{}.png — {}</figcaption></figure>",
            v.name,
            super::errormap::WIDTH,
            super::errormap::HEIGHT,
            base64::encode(png),
            v.name,
            escape(&v.title.to_lowercase())
        );
    }

    // Histogram.
    o += "<h2 id=\"histogram\">Deviation histogram</h2>\n";
    o += &histogram_svg(deviations, scale);
    if unassigned_points > 0 {
        let _ = writeln!(o, "<p class=\"muted\">{unassigned_points} points without a face are not in the histogram.</p>");
    }

    for s in &report.sections {
        o += &section_table(s);
    }
    o += &analysis_failures(report);

    if let Some(x) = &report.extraction {
        o += "<h2>Extraction</h2>\n<pre>";
        o += &escape(&serde_json::to_string_pretty(x).unwrap_or_default());
        o += "</pre>\n";
    }

    if !report.timings.is_empty() {
        o += "<h2>Timings</h2>\n<table><tr><th class=\"t\">stage</th><th>seconds</th></tr>\n";
        for t in &report.timings {
            let _ = writeln!(o, "<tr><td class=\"t\">{}</td><td>{}</td></tr>", escape(&t.stage), num(t.seconds));
        }
        o += "</table>\n";
    }

    let _ = writeln!(o, "<h2>Deviation per face</h2>\n<details><summary>{} faces with points</summary>", dev.per_face.len());
    let _ = writeln!(o, "<table><tr><th>face</th><th class=\"t\">feature</th>{STAT_HEAD}</tr>");
    for f in &dev.per_face {
        let _ = writeln!(
            o,
            "<tr><td>{}</td><td class=\"t\">{}</td>{}</tr>",
            f.face,
            escape(f.feature.as_deref().unwrap_or("")),
            stats_cells(&f.stats)
        );
    }
    o += "</table></details>\n";
    o += "<p class=\"muted\">Machine-readable: report.json, features.csv, faces.csv, deviations.ply.</p>\n</body>\n</html>\n";
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_numbers() {
        assert_eq!(escape("<a href=\"x\">&'"), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;");
        assert_eq!(num(1.23456), "1.2346");
        assert_eq!(num(f64::NAN), "—");
        assert_eq!(num(2.5e-7), "2.50e-7");
        assert_eq!(num(0.0), "0.0000");
    }

    #[test]
    fn histogram_counts_against_direct_binning() {
        // Range 1, 48 bins of 1/24: −1 → bin 0, 0 → bin 24, 1 → last bin (closed), 0.999 → 47, 0.05 → 25 (1.05·24 = 25.2).
        let (b, lo, hi) = histogram(&[-1.0, 0.0, 1.0, 0.999, -1.5, 2.0, 0.05], 1.0);
        assert_eq!((lo, hi), (1, 1));
        assert_eq!((b[0], b[24], b[47], b[25]), (1, 1, 2, 1));
        assert_eq!(b.iter().sum::<usize>(), 5);
    }
}
