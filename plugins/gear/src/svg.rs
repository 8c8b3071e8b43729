//! The per-tooth pitch deviation chart (self-contained SVG, no scripts).
use crate::ToothValue;
use std::fmt::Write;

/// A bar chart of f_pt per tooth, right flanks and left flanks side by side; `None` when
/// nothing was measured.
pub(crate) fn pitch_chart(single: &[Vec<Option<ToothValue>>; 2]) -> Option<String> {
    let z = single[0].len();
    let max = single
        .iter()
        .flatten()
        .flatten()
        .map(|v| v.value.abs())
        .fold(0.0f64, f64::max);
    if z == 0 || !single.iter().flatten().any(Option::is_some) {
        return None;
    }
    let scale_max = if max > 0.0 { max * 1.1 } else { 1.0 };
    let (w, h, left, top, bottom) = (760.0, 260.0, 50.0, 20.0, 40.0);
    let plot_w = w - left - 10.0;
    let plot_h = h - top - bottom;
    let y0 = top + plot_h / 2.0;
    let y = |v: f64| y0 - v / scale_max * plot_h / 2.0;
    let slot = plot_w / z as f64;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="10">"#
    );
    let _ = write!(
        s,
        r##"<rect x="0" y="0" width="{w}" height="{h}" fill="#ffffff"/>"##
    );
    // Axes and grid.
    for frac in [-1.0, -0.5, 0.0, 0.5, 1.0] {
        let v = frac * scale_max;
        let yy = y(v);
        let _ = write!(
            s,
            r##"<line x1="{left}" y1="{yy:.2}" x2="{:.2}" y2="{yy:.2}" stroke="{}" stroke-width="0.5"/><text x="{:.2}" y="{:.2}" text-anchor="end">{v:+.2}</text>"##,
            left + plot_w,
            if frac == 0.0 { "#000000" } else { "#cccccc" },
            left - 4.0,
            yy + 3.0
        );
    }
    let colours = ["#1f77b4", "#d62728"];
    for (side, values) in single.iter().enumerate() {
        for (k, v) in values.iter().enumerate() {
            let Some(v) = v else { continue };
            let x = left + slot * k as f64 + slot * (0.1 + 0.4 * side as f64);
            let (ya, yb) = (y(v.value.max(0.0)), y(v.value.min(0.0)));
            let _ = write!(
                s,
                r#"<rect x="{x:.2}" y="{ya:.2}" width="{:.2}" height="{:.2}" fill="{}"><title>tooth {k} {}: {:+.3} µm</title></rect>"#,
                slot * 0.4,
                (yb - ya).max(0.5),
                colours[side],
                if side == 0 { "right" } else { "left" },
                v.value
            );
        }
    }
    for k in (0..z).step_by(5) {
        let _ = write!(
            s,
            r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">{k}</text>"#,
            left + slot * (k as f64 + 0.5),
            top + plot_h + 14.0
        );
    }
    let _ = write!(
        s,
        r##"<text x="{:.2}" y="{:.2}" text-anchor="middle">tooth (pitch from tooth k−1 to k)</text><text x="12" y="{y0:.2}" transform="rotate(-90 12 {y0:.2})" text-anchor="middle">f_pt (µm)</text><rect x="{:.2}" y="6" width="10" height="8" fill="{}"/><text x="{:.2}" y="14">right flanks</text><rect x="{:.2}" y="6" width="10" height="8" fill="{}"/><text x="{:.2}" y="14">left flanks</text></svg>"##,
        left + plot_w / 2.0,
        h - 6.0,
        left + plot_w - 180.0,
        colours[0],
        left + plot_w - 166.0,
        left + plot_w - 90.0,
        colours[1],
        left + plot_w - 76.0
    );
    Some(s)
}
