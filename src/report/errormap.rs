//! Error-map images: the registered cloud rendered orthographically, each point splatted
//! with a z-buffer and coloured by its deviation on a diverging colour map symmetric about
//! zero, with a labelled colour bar, a length scale, an axis tripod and a title.
use super::font;
use super::ReportError;
use mesometry_core::deviation::{percentile, sort_values};
use mesometry_core::{Point3, Vector3};

/// Image width (px).
pub const WIDTH: usize = 900;
/// Image height (px).
pub const HEIGHT: usize = 700;

/// ColorBrewer RdYlBu (11 classes) reversed: dark blue (most negative, material missing)
/// through pale yellow (zero) to dark red (most positive, material in excess). Diverging,
/// colour-blind safe, and its pale centre stays distinct from the grey of unassigned
/// points and from the white background.
pub const STOPS: [[u8; 3]; 11] = [
    [0x31, 0x36, 0x95],
    [0x45, 0x75, 0xb4],
    [0x74, 0xad, 0xd1],
    [0xab, 0xd9, 0xe9],
    [0xe0, 0xf3, 0xf8],
    [0xff, 0xff, 0xbf],
    [0xfe, 0xe0, 0x90],
    [0xfd, 0xae, 0x61],
    [0xf4, 0x6d, 0x43],
    [0xd7, 0x30, 0x27],
    [0xa5, 0x00, 0x26],
];

/// Colour of points without a correspondence.
pub const UNASSIGNED: [u8; 3] = [140, 140, 140];
const BACKGROUND: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [20, 20, 20];

/// The smallest colour range (µm): below a nanometre a map shows only rounding.
pub const MIN_RANGE_UM: f64 = 1e-3;

/// The deviation → colour mapping of every figure and of deviations.ply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourScale {
    /// Deviations in [−range, +range] µm span the map; beyond it colours saturate.
    pub range_um: f64,
}

impl ColourScale {
    /// The robust symmetric range ±max(|P2|, |P98|) of the finite deviations (type-7
    /// percentiles), so a few particles or burrs do not wash out the map; at least
    /// [`MIN_RANGE_UM`], and 1 µm when there are no deviations at all.
    pub fn robust(deviations: &[f64]) -> Self {
        let mut v: Vec<f64> = deviations.iter().copied().filter(|d| d.is_finite()).collect();
        if v.is_empty() {
            return ColourScale { range_um: 1.0 };
        }
        sort_values(&mut v);
        let r = percentile(&v, 0.02).abs().max(percentile(&v, 0.98).abs());
        ColourScale { range_um: r.max(MIN_RANGE_UM) }
    }

    /// Position on the map, 0 at −range, ½ at zero, 1 at +range (clamped).
    pub fn t(&self, d: f64) -> f64 {
        (0.5 + 0.5 * d / self.range_um).clamp(0.0, 1.0)
    }

    /// Colour of deviation `d` (µm); [`UNASSIGNED`] for `None` or a non-finite value.
    pub fn colour(&self, d: Option<f64>) -> [u8; 3] {
        match d {
            Some(d) if d.is_finite() => map_colour(self.t(d)),
            _ => UNASSIGNED,
        }
    }
}

/// Piecewise-linear interpolation of [`STOPS`] at `t ∈ [0, 1]`; the ends give the end
/// stops exactly.
pub fn map_colour(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.5 } else { t.clamp(0.0, 1.0) };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    std::array::from_fn(|k| (f64::from(a[k]) + f * (f64::from(b[k]) - f64::from(a[k]))).round() as u8)
}

/// An orthographic view: the direction the viewer looks along and the world direction
/// that should appear up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// File name stem suffix: `top`, `side`, `iso`.
    pub name: &'static str,
    /// Title drawn on the image.
    pub title: &'static str,
    /// Viewing direction (unit), from the eye into the scene.
    pub forward: Vector3,
    /// World direction to show upwards (not parallel to `forward`).
    pub up_hint: Vector3,
}

impl View {
    /// The three views of the report: from above (along −z, x right, y up), from the front
    /// (along +y, x right, z up), and isometric from (+x, −y, +z).
    pub fn standard() -> [View; 3] {
        [
            View { name: "top", title: "TOP VIEW (ALONG -Z)", forward: -Vector3::z(), up_hint: Vector3::y() },
            View { name: "side", title: "SIDE VIEW (ALONG +Y)", forward: Vector3::y(), up_hint: Vector3::z() },
            View {
                name: "iso",
                title: "ISOMETRIC VIEW (FROM +X -Y +Z)",
                forward: Vector3::new(-1.0, 1.0, -1.0).normalize(),
                up_hint: Vector3::z(),
            },
        ]
    }

    /// Screen right, screen up (both unit, in world coordinates).
    fn basis(&self) -> (Vector3, Vector3) {
        let right = self.forward.cross(&self.up_hint).normalize();
        let up = right.cross(&self.forward);
        (right, up)
    }
}

/// An RGB8 image, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        Image { width, height, rgb: fill.iter().copied().cycle().take(width * height * 3).collect() }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = 3 * (y as usize * self.width + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.put(x, y, c);
            }
        }
    }

    fn text(&mut self, s: &str, x: i64, y: i64, scale: usize, c: [u8; 3]) {
        let mut px = Vec::new();
        font::rasterize(s, x, y, scale, |x, y| px.push((x, y)));
        for (x, y) in px {
            self.put(x, y, c);
        }
    }

    /// A line by Bresenham's algorithm, `thick` pixels wide (square pen).
    fn line(&mut self, a: (i64, i64), b: (i64, i64), thick: i64, c: [u8; 3]) {
        let (mut x, mut y) = a;
        let (dx, dy) = ((b.0 - a.0).abs(), -(b.1 - a.1).abs());
        let (sx, sy) = ((b.0 - a.0).signum(), (b.1 - a.1).signum());
        let mut err = dx + dy;
        loop {
            self.rect(x - thick / 2, y - thick / 2, x - thick / 2 + thick, y - thick / 2 + thick, c);
            if (x, y) == b {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// PNG encoding (8-bit RGB).
    pub fn to_png(&self) -> Result<Vec<u8>, ReportError> {
        let mut out = Vec::new();
        let err = |e: png::EncodingError| ReportError::Png(e.to_string());
        {
            let mut enc = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().map_err(err)?;
            w.write_image_data(&self.rgb).map_err(err)?;
            w.finish().map_err(err)?;
        }
        Ok(out)
    }
}

/// Where things go on the image.
struct Layout {
    plot: (i64, i64, i64, i64), // x0, y0, x1, y1
    bar: (i64, i64, i64, i64),
}

const LAYOUT: Layout = Layout { plot: (20, 56, 730, 680), bar: (752, 96, 776, 600) };

/// A "nice" step (1, 2 or 5 × 10ᵏ) near `raw`.
pub fn nice_step(raw: f64) -> f64 {
    if !(raw > 0.0 && raw.is_finite()) {
        return 1.0;
    }
    let e = raw.log10().floor();
    let m = raw / 10f64.powf(e);
    let n = if m < 1.5 {
        1.0
    } else if m < 3.5 {
        2.0
    } else if m < 7.5 {
        5.0
    } else {
        10.0
    };
    n * 10f64.powf(e)
}

/// Tick values k·step within [−range, range] for a nice step giving about 4–9 ticks.
pub fn ticks(range: f64) -> (f64, Vec<f64>) {
    let step = nice_step(2.0 * range / 6.0);
    let k = (range / step + 1e-9).floor() as i64;
    (step, (-k..=k).map(|i| i as f64 * step).collect())
}

/// `v` written with the decimals `step` needs (a sign on positive values, no "-0").
pub fn tick_label(v: f64, step: f64) -> String {
    let dec = (-step.log10() - 1e-9).ceil().max(0.0) as usize;
    let s = format!("{:.*}", dec, v);
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_owned()
    } else if v > 0.0 {
        format!("+{s}")
    } else {
        s
    }
}

/// A positive value with three significant digits (the stated colour range).
pub fn three_significant(v: f64) -> String {
    if !(v.is_finite() && v > 0.0) {
        return format!("{v}");
    }
    let dec = (2.0 - v.log10().floor()).max(0.0) as usize;
    format!("{:.*}", dec, v)
}

/// Renders one view of the points (already in the model frame) coloured by their
/// deviations (`None` = no face). Non-finite points are skipped.
///
/// Hidden surfaces are removed with a z-buffer, but not point by point: in a dense cloud
/// the nearest of the points splatted onto a pixel is the one standing farthest out of
/// the surface, so a plain z-buffer would paint every pixel with its most positive
/// deviation. Instead the front layer — the points within `2·range + splat footprint` of
/// the nearest depth at that pixel, i.e. the same patch of surface — is averaged: each
/// pixel shows the mean deviation of the visible surface under it (grey when most of
/// those points have no face).
pub fn render(view: &View, points: &[Point3], deviations: &[Option<f64>], scale: &ColourScale, subtitle: &str) -> Image {
    let mut img = Image::new(WIDTH, HEIGHT, BACKGROUND);
    let (right, up) = view.basis();
    let (px0, py0, px1, py1) = LAYOUT.plot;

    // Screen coordinates (µm) and depth (larger = nearer the viewer).
    let proj: Vec<Option<(f64, f64, f64)>> = points
        .iter()
        .map(|p| {
            let v = p.coords;
            p.iter().all(|c| c.is_finite()).then(|| (v.dot(&right), v.dot(&up), -v.dot(&view.forward)))
        })
        .collect();
    // Frame the part: the points with a face (all points when none has one), with a
    // margin of 8 % of the larger extent so burrs and loose material next to the part
    // still show; points farther out (a stray particle a millimetre away) are clipped
    // rather than shrinking the part to a speck.
    let any_assigned = deviations.iter().any(|d| d.is_some_and(f64::is_finite));
    let (mut umin, mut umax, mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let mut n = 0usize;
    for (pr, d) in proj.iter().zip(deviations) {
        let Some((u, v, _)) = *pr else { continue };
        n += 1;
        if any_assigned && !d.is_some_and(f64::is_finite) {
            continue;
        }
        umin = umin.min(u);
        umax = umax.max(u);
        vmin = vmin.min(v);
        vmax = vmax.max(v);
    }
    let (pw, ph) = ((px1 - px0) as f64, (py1 - py0) as f64);
    let mut px_per_um = 1.0;
    if n > 0 {
        let m = 0.08 * (umax - umin).max(vmax - vmin);
        let (du, dv) = (umax - umin + 2.0 * m, vmax - vmin + 2.0 * m);
        let s = (0.96 * pw / du).min(0.96 * ph / dv);
        px_per_um = if s.is_finite() && s > 0.0 { s } else { 1.0 };
        let (cu, cv) = (0.5 * (umin + umax), 0.5 * (vmin + vmax));
        let (cx, cy) = (px0 as f64 + 0.5 * pw, py0 as f64 + 0.5 * ph);
        // Splat radius from the mean point spacing on the projected extent: large enough
        // that a surface sampled at that spacing shows no holes, at most 6 px.
        let area_px = (du * px_per_um).max(1.0) * (dv * px_per_um).max(1.0);
        let spacing = (area_px / n as f64).sqrt();
        let r = (0.75 * spacing).ceil().clamp(1.0, 6.0) as i64;
        let layer = 2.0 * scale.range_um + 2.0 * (r as f64 + 1.0) / px_per_um;

        // Each point's pixel centre and depth, once.
        let centres: Vec<Option<(i64, i64, f64)>> = proj
            .iter()
            .map(|pr| {
                pr.map(|(u, v, d)| {
                    // Clamped so a far-off point cannot overflow the offsets below.
                    let x = (cx + (u - cu) * px_per_um).round().clamp(-1e6, 1e6) as i64;
                    let y = (cy - (v - cv) * px_per_um).round().clamp(-1e6, 1e6) as i64;
                    (x, y, d)
                })
            })
            .collect();
        // The pixel offsets of one splat: a disc (the full square for r = 1).
        let offsets: Vec<(i64, i64)> =
            (-r..=r).flat_map(|dy| (-r..=r).map(move |dx| (dx, dy))).filter(|(dx, dy)| dx * dx + dy * dy <= r * r + r).collect();
        let inside = |x: i64, y: i64| x >= px0 && x < px1 && y >= py0 && y < py1;
        let mut depth = vec![f64::NEG_INFINITY; WIDTH * HEIGHT];
        for &(x, y, d) in centres.iter().flatten() {
            for &(dx, dy) in &offsets {
                if inside(x + dx, y + dy) {
                    let i = (y + dy) as usize * WIDTH + (x + dx) as usize;
                    depth[i] = depth[i].max(d);
                }
            }
        }
        let mut sum = vec![0.0f64; WIDTH * HEIGHT];
        let mut cnt = vec![0u32; WIDTH * HEIGHT];
        let mut grey = vec![0u32; WIDTH * HEIGHT];
        for (c, dev) in centres.iter().zip(deviations) {
            let Some((x, y, d)) = *c else { continue };
            let dev = dev.filter(|e| e.is_finite());
            for &(dx, dy) in &offsets {
                if inside(x + dx, y + dy) {
                    let i = (y + dy) as usize * WIDTH + (x + dx) as usize;
                    if d >= depth[i] - layer {
                        match dev {
                            Some(e) => {
                                sum[i] += e;
                                cnt[i] += 1;
                            }
                            None => grey[i] += 1,
                        }
                    }
                }
            }
        }
        for i in 0..WIDTH * HEIGHT {
            let (x, y) = ((i % WIDTH) as i64, (i / WIDTH) as i64);
            if cnt[i] + grey[i] == 0 {
                continue;
            }
            let c = if grey[i] > cnt[i] { UNASSIGNED } else { scale.colour(Some(sum[i] / f64::from(cnt[i]))) };
            img.put(x, y, c);
        }
    }

    // Title and subtitle.
    img.text(view.title, 20, 12, 2, INK);
    img.text(subtitle, 20, 38, 1, INK);

    draw_length_scale(&mut img, px_per_um, n > 0);
    draw_tripod(&mut img, right, up);
    draw_colour_bar(&mut img, scale);
    img
}

/// A length scale bar at the bottom left of the plot, about a fifth of its width.
fn draw_length_scale(img: &mut Image, px_per_um: f64, have_points: bool) {
    if !have_points {
        img.text("NO POINTS", 300, 360, 3, INK);
        return;
    }
    let (px0, _, px1, py1) = LAYOUT.plot;
    let len_um = nice_step(0.2 * (px1 - px0) as f64 / px_per_um);
    let len_px = (len_um * px_per_um).round() as i64;
    let (x0, y) = (px0 + 10, py1 - 14);
    img.rect(x0, y, x0 + len_px, y + 3, INK);
    img.rect(x0, y - 5, x0 + 2, y + 8, INK);
    img.rect(x0 + len_px - 2, y - 5, x0 + len_px, y + 8, INK);
    let label = if len_um >= 1.0 { format!("{len_um:.0} µm") } else { format!("{len_um} µm") };
    img.text(&label, x0, y - 22, 2, INK);
}

/// Screen directions of the model's x, y and z axes, bottom right of the plot.
fn draw_tripod(img: &mut Image, right: Vector3, up: Vector3) {
    let (_, _, px1, py1) = LAYOUT.plot;
    let o = (px1 - 50, py1 - 50);
    for (axis, name) in [(Vector3::x(), "X"), (Vector3::y(), "Y"), (Vector3::z(), "Z")] {
        let (sx, sy) = (axis.dot(&right), axis.dot(&up));
        let len = sx.hypot(sy);
        if len < 0.2 {
            // Along the line of sight: a dot marks it.
            img.rect(o.0 - 2, o.1 - 2, o.0 + 3, o.1 + 3, INK);
            img.text(name, o.0 + 5, o.1 + 5, 1, INK);
            continue;
        }
        let tip = (o.0 + (32.0 * sx).round() as i64, o.1 - (32.0 * sy).round() as i64);
        img.line(o, tip, 2, INK);
        let lab = (o.0 + (42.0 * sx).round() as i64 - 2, o.1 - (42.0 * sy).round() as i64 - 3);
        img.text(name, lab.0, lab.1, 1, INK);
    }
}

/// The vertical colour bar: +range at the top row, −range at the bottom row, ticks
/// labelled in µm, the range stated below, and the unassigned swatch.
fn draw_colour_bar(img: &mut Image, scale: &ColourScale) {
    let (x0, y0, x1, y1) = LAYOUT.bar;
    let h = (y1 - y0 - 1) as f64;
    for y in y0..y1 {
        // Top row t = 1, bottom row t = 0 exactly.
        let t = (y1 - 1 - y) as f64 / h;
        let c = map_colour(t);
        img.rect(x0, y, x1, y + 1, c);
    }
    // Frame.
    img.rect(x0 - 1, y0 - 1, x1 + 1, y0, INK);
    img.rect(x0 - 1, y1, x1 + 1, y1 + 1, INK);
    img.rect(x0 - 1, y0, x0, y1, INK);
    img.rect(x1, y0, x1 + 1, y1, INK);
    img.text("µm", x0, y0 - 26, 2, INK);
    let (step, ts) = ticks(scale.range_um);
    for v in ts {
        let t = scale.t(v);
        let y = (y1 - 1) as f64 - t * h;
        let y = y.round() as i64;
        img.rect(x1 + 1, y, x1 + 6, y + 1, INK);
        img.text(&tick_label(v, step), x1 + 9, y - 7, 2, INK);
    }
    img.text(&format!("RANGE ±{} µm", three_significant(scale.range_um)), x0 - 4, y1 + 14, 1, INK);
    img.text("BEYOND: SATURATED", x0 - 4, y1 + 26, 1, INK);
    img.rect(x0, y1 + 42, x0 + 14, y1 + 52, UNASSIGNED);
    img.text("NO FACE", x0 + 20, y1 + 44, 1, INK);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_map_ends_and_centre() {
        assert_eq!(map_colour(0.0), STOPS[0]);
        assert_eq!(map_colour(1.0), STOPS[10]);
        assert_eq!(map_colour(0.5), STOPS[5]);
        let s = ColourScale { range_um: 2.0 };
        assert_eq!(s.colour(Some(-5.0)), STOPS[0]);
        assert_eq!(s.colour(Some(2.0)), STOPS[10]);
        assert_eq!(s.colour(Some(0.0)), STOPS[5]);
        assert_eq!(s.colour(None), UNASSIGNED);
        assert_eq!(s.colour(Some(f64::NAN)), UNASSIGNED);
    }

    #[test]
    fn robust_range_ignores_a_few_outliers() {
        // 1000 values uniform in [−1, 1] µm and 10 particles at +500 µm: P98 stays ≈ 1.
        let mut v: Vec<f64> = (0..1000).map(|i| -1.0 + 2.0 * i as f64 / 999.0).collect();
        v.extend([500.0; 10]);
        let r = ColourScale::robust(&v).range_um;
        assert!(r > 0.9 && r < 1.0, "{r}");
        assert_eq!(ColourScale::robust(&[]).range_um, 1.0);
        assert_eq!(ColourScale::robust(&[0.0, 0.0]).range_um, MIN_RANGE_UM);
    }

    #[test]
    fn ticks_are_nice_and_symmetric() {
        let (step, t) = ticks(3.7);
        assert_eq!(step, 1.0);
        assert_eq!(t, [-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0]);
        let (step, t) = ticks(0.05);
        assert_eq!(step, 0.02);
        assert_eq!(t.len(), 5);
        assert_eq!(tick_label(t[0], step), "-0.04");
        assert_eq!(tick_label(0.0, step), "0.00");
        assert_eq!(tick_label(-0.0, step), "0.00");
        assert_eq!(tick_label(12.0, 5.0), "+12");
        assert_eq!(tick_label(0.3, 0.1), "+0.3");
        assert_eq!(three_significant(1.2345), "1.23");
        assert_eq!(three_significant(0.0012345), "0.00123");
        assert_eq!(three_significant(1234.4), "1234");
    }
}
