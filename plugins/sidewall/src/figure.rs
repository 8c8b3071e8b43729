//! The section's figure: a dot plot of the face angles per feature (SVG, self-contained).
use crate::SidewallMeasurement;
use mesometry_core::analysis::Figure;
use std::fmt::Write;

/// Features with more faces than this are drawn as a box (min–max whisker, ±1 standard
/// deviation box) instead of one dot per face, to keep the SVG small.
const MAX_DOTS: usize = 200;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// One column per feature: the face angles (dots, or a box for many faces), the mean
/// (black bar) and the nominal draft (red dashes). `None` when nothing was measured.
pub(crate) fn face_angle_plot(m: &SidewallMeasurement) -> Option<Figure> {
    if m.features.is_empty() {
        return None;
    }
    let (w, h) = (120.0 * m.features.len() as f64 + 90.0, 340.0);
    let (left, right, top, bottom) = (70.0, 20.0, 20.0, 60.0);
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for f in &m.features {
        for v in f
            .faces
            .iter()
            .map(|x| x.angle_deg)
            .chain([f.nominal_deg, f.mean_deg])
        {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    let pad = ((hi - lo) * 0.08).max(0.01);
    let (lo, hi) = (lo - pad, hi + pad);
    let y = |v: f64| top + (hi - v) / (hi - lo) * (h - top - bottom);
    let col_w = (w - left - right) / m.features.len() as f64;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}" font-family="sans-serif" font-size="11">"#
    );
    let _ = write!(
        s,
        r#"<rect x="0" y="0" width="{w:.0}" height="{h:.0}" fill="white"/>"#
    );
    // Y axis with 5 ticks.
    for k in 0..=4 {
        let v = lo + (hi - lo) * k as f64 / 4.0;
        let yy = y(v);
        let _ = write!(
            s,
            r##"<line x1="{left}" y1="{yy:.1}" x2="{:.1}" y2="{yy:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{v:.3}</text>"##,
            w - right,
            left - 6.0,
            yy + 4.0
        );
    }
    let _ = write!(
        s,
        r#"<text x="14" y="{:.1}" transform="rotate(-90 14 {:.1})" text-anchor="middle">sidewall angle (deg)</text>"#,
        (top + h - bottom) / 2.0,
        (top + h - bottom) / 2.0
    );
    for (j, f) in m.features.iter().enumerate() {
        let cx = left + col_w * (j as f64 + 0.5);
        let half = col_w * 0.3;
        if f.faces.len() <= MAX_DOTS {
            for (k, fa) in f.faces.iter().enumerate() {
                // Deterministic jitter (golden-ratio sequence) across the column.
                let jit = ((k as f64 * 0.618_033_988_75).fract() - 0.5) * 2.0 * half;
                let _ = write!(
                    s,
                    r##"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="#3465a4" fill-opacity="0.7"><title>face {} ({:.4}°)</title></circle>"##,
                    cx + jit,
                    y(fa.angle_deg),
                    fa.face,
                    fa.angle_deg
                );
            }
        } else {
            let (mn, mx) = f
                .faces
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                    (a.min(x.angle_deg), b.max(x.angle_deg))
                });
            let _ = write!(
                s,
                r##"<line x1="{cx:.1}" y1="{:.1}" x2="{cx:.1}" y2="{:.1}" stroke="#3465a4"/><rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#3465a4" fill-opacity="0.3" stroke="#3465a4"/>"##,
                y(mx),
                y(mn),
                cx - half / 2.0,
                y(f.mean_deg + f.std_dev_deg),
                half,
                (y(f.mean_deg - f.std_dev_deg) - y(f.mean_deg + f.std_dev_deg)).max(0.5)
            );
        }
        let _ = write!(
            s,
            r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="black" stroke-width="2.5"/>"##,
            cx - half,
            y(f.mean_deg),
            cx + half,
            y(f.mean_deg)
        );
        let _ = write!(
            s,
            r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#cc0000" stroke-width="1.5" stroke-dasharray="4 3"/>"##,
            cx - half,
            y(f.nominal_deg),
            cx + half,
            y(f.nominal_deg)
        );
        let _ = write!(
            s,
            r##"<text x="{cx:.1}" y="{:.1}" text-anchor="middle">{}</text><text x="{cx:.1}" y="{:.1}" text-anchor="middle" fill="#555">{} faces</text>"##,
            h - bottom + 16.0,
            esc(&f.feature),
            h - bottom + 30.0,
            f.faces.len()
        );
    }
    let _ = write!(
        s,
        r##"<text x="{left}" y="{:.1}" fill="#555">dots: faces · black: mean · red dashes: nominal draft</text></svg>"##,
        h - 8.0
    );
    Some(Figure {
        caption: "Sidewall angle of every face, per feature".into(),
        svg: s,
    })
}
