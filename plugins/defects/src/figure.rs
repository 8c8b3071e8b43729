//! The defect map: a top view (x–y, model frame) of the scan with the surface defects
//! coloured and numbered and the voids drawn as circles of their equivalent diameter.
//!
//! The SVG is self-contained (no scripts, no external references, text escaped) and
//! small: points are dots of one `<path>` per colour (`M x y h0` with round caps) at
//! integer pixel positions, each pixel drawn once, from at most 14 000 background points
//! and 6 000 defect points taken at a fixed stride (deterministic) — about 11 bytes a dot,
//! so the drawing stays near 200 kB whatever the scan's size.
use crate::surface::{DefectSign, SurfaceDefects};
use crate::voids::VoidFinding;
use crate::Point3;
use std::collections::HashSet;
use std::fmt::Write;

/// Background (grey) points drawn at most.
pub const MAX_BACKGROUND_POINTS: usize = 14_000;
/// Defect points drawn at most.
pub const MAX_DEFECT_POINTS: usize = 6_000;
const WIDTH: f64 = 800.0;
const MARGIN: f64 = 30.0;
const LEGEND: f64 = 50.0;
const RED: &str = "#d62728";
const BLUE: &str = "#1f77b4";
const ORANGE: &str = "#ff7f0e";

/// Escapes text for SVG character data and attribute values.
///
/// # Example
/// ```
/// use mesometry_plugin_defects::figure::escape;
/// assert_eq!(escape("a<b & \"c\" 'd'>"), "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;");
/// ```
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 && c != '\n' && c != '\t' => o.push(' '),
            c => o.push(c),
        }
    }
    o
}

/// A round scale-bar length (1, 2 or 5 × 10ⁿ µm) near a fifth of `extent`.
fn scale_bar(extent: f64) -> f64 {
    let t = (extent / 5.0).max(1e-9);
    let e = 10f64.powf(t.log10().floor());
    [5.0, 2.0, 1.0]
        .into_iter()
        .map(|m| m * e)
        .find(|&v| v <= t)
        .unwrap_or(e)
}

/// Dots of one colour as a path, each pixel once.
struct Dots {
    d: String,
    seen: HashSet<(i32, i32)>,
}

impl Dots {
    fn new() -> Self {
        Dots {
            d: String::new(),
            seen: HashSet::new(),
        }
    }
    fn add(&mut self, x: f64, y: f64) {
        let p = (x.round() as i32, y.round() as i32);
        if self.seen.insert(p) {
            let _ = write!(self.d, "M{} {}h0", p.0, p.1);
        }
    }
    fn write(&self, svg: &mut String, colour: &str, width: f64) {
        if !self.d.is_empty() {
            let _ = write!(
                svg,
                r#"<path d="{}" fill="none" stroke="{colour}" stroke-width="{width}" stroke-linecap="round"/>"#,
                self.d
            );
        }
    }
}

/// The defect map of `points` (model frame) with `surface` defects (numbered as ranked,
/// the first `listed`) and `voids`; `None` when there is nothing to draw.
///
/// # Example
/// ```
/// use mesometry_plugin_defects::figure::defect_map;
/// use nalgebra::Point3;
/// let pts: Vec<Point3<f64>> = (0..100).map(|i| Point3::new(i as f64, (i % 7) as f64, 0.0)).collect();
/// let svg = defect_map(&pts, None, &[], 20).unwrap();
/// assert!(svg.starts_with("<svg") && svg.ends_with("</svg>") && !svg.contains("<script"));
/// ```
pub fn defect_map(
    points: &[Point3],
    surface: Option<&SurfaceDefects>,
    voids: &[VoidFinding],
    listed: usize,
) -> Option<String> {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut grow = |x: f64, y: f64, r: f64| {
        if x.is_finite() && y.is_finite() {
            lo = [lo[0].min(x - r), lo[1].min(y - r)];
            hi = [hi[0].max(x + r), hi[1].max(y + r)];
        }
    };
    for p in points {
        grow(p.x, p.y, 0.0);
    }
    for v in voids {
        grow(v.centroid.x, v.centroid.y, 0.5 * v.equivalent_diameter_um);
    }
    if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
        return None;
    }
    let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-6);
    let scale = (WIDTH - 2.0 * MARGIN) / extent;
    let w = WIDTH;
    let h = ((hi[1] - lo[1]) * scale + 2.0 * MARGIN).ceil() + LEGEND;
    let px = |x: f64| MARGIN + (x - lo[0]) * scale;
    let py = |y: f64| MARGIN + (hi[1] - y) * scale;

    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(
        svg,
        r##"<rect x="0" y="0" width="{w}" height="{h}" fill="#ffffff"/>"##
    );
    let mut grey = Dots::new();
    let stride = points.len().div_ceil(MAX_BACKGROUND_POINTS).max(1);
    for p in points.iter().step_by(stride) {
        if p.x.is_finite() && p.y.is_finite() {
            grey.add(px(p.x), py(p.y));
        }
    }
    grey.write(&mut svg, "#c8c8c8", 2.0);

    let mut labels = String::new();
    if let Some(s) = surface {
        let shown = &s.defects[..s.defects.len().min(listed)];
        let total: usize = shown.iter().map(|d| d.points.len()).sum();
        let stride = total.div_ceil(MAX_DEFECT_POINTS).max(1);
        let (mut red, mut blue) = (Dots::new(), Dots::new());
        for (k, d) in shown.iter().enumerate() {
            let dots = if d.sign == DefectSign::Protrusion {
                &mut red
            } else {
                &mut blue
            };
            for &i in d.points.iter().step_by(stride) {
                dots.add(px(points[i].x), py(points[i].y));
            }
            let colour = if d.sign == DefectSign::Protrusion {
                RED
            } else {
                BLUE
            };
            let _ = write!(
                labels,
                r##"<text x="{:.1}" y="{:.1}" fill="{colour}" stroke="#ffffff" stroke-width="3" paint-order="stroke" font-weight="bold">{}</text>"##,
                px(d.centroid.x) + 6.0,
                py(d.centroid.y) - 6.0,
                k + 1
            );
        }
        red.write(&mut svg, RED, 3.0);
        blue.write(&mut svg, BLUE, 3.0);
    }
    for v in voids {
        let (cx, cy) = (px(v.centroid.x), py(v.centroid.y));
        let r = (0.5 * v.equivalent_diameter_um * scale).max(3.0);
        let _ = write!(
            svg,
            r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="none" stroke="{ORANGE}" stroke-width="1.5"/>"#
        );
        let _ = write!(
            labels,
            r##"<text x="{:.1}" y="{:.1}" fill="{ORANGE}" stroke="#ffffff" stroke-width="3" paint-order="stroke">V{}</text>"##,
            cx + r + 2.0,
            cy + 4.0,
            v.rank
        );
    }
    svg.push_str(&labels);

    // Scale bar and legend below the map.
    let bar = scale_bar(extent);
    let y0 = h - LEGEND + 18.0;
    let _ = write!(
        svg,
        r##"<path d="M{:.1} {y0:.1}h{:.1}" stroke="#000000" stroke-width="2"/><text x="{:.1}" y="{:.1}">{}</text>"##,
        MARGIN,
        bar * scale,
        MARGIN,
        y0 + 16.0,
        escape(&format!("{} µm", fmt_len(bar)))
    );
    let colours = match surface {
        Some(s) => format!("red: protrusion > +{t:.2} µm, blue: pit < −{t:.2} µm, orange: void (equivalent diameter)", t = s.tolerance_um),
        None => "orange: void (equivalent diameter)".to_owned(),
    };
    for (k, line) in ["top view (x–y, model frame)", colours.as_str()]
        .into_iter()
        .enumerate()
    {
        let _ = write!(
            svg,
            r##"<text x="{:.1}" y="{:.1}" fill="#333333">{}</text>"##,
            (MARGIN + bar * scale + 20.0).max(MARGIN + 110.0),
            y0 + 16.0 * k as f64,
            escape(line)
        );
    }
    svg.push_str("</svg>");
    Some(svg)
}

fn fmt_len(v: f64) -> String {
    if v >= 1.0 {
        format!("{v:.0}")
    } else {
        format!("{v}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_bars_are_round() {
        assert_eq!(scale_bar(1000.0), 200.0);
        assert_eq!(scale_bar(300.0), 50.0);
        assert_eq!(scale_bar(50.0), 10.0);
        assert_eq!(scale_bar(7.0), 1.0);
    }
}
