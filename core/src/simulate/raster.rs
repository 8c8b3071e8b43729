//! Exact-area, anti-aliased coverage rasterisation of closed polygons and discs.
//!
//! Coordinates are in *pixel units*: pixel (i, j) is the square [i, i+1] × [j, j+1].
//! For every directed edge the rasteriser adds, cell by cell, the signed area between the
//! edge and the right-hand end of the row (the "accumulation buffer" method of font
//! rasterisers); a prefix sum along each row then gives, for every pixel, the exact
//! integral over the pixel of the loops' winding number. For the cross-section of a
//! closed, non-self-intersecting solid the winding number is 1 inside and 0 outside, so
//! the result is the exact area fraction of each pixel (in x *and* y — no sub-scanline
//! sampling), up to floating-point rounding. Where several closed shells overlap the
//! integral exceeds one inside the overlap and is clamped by the caller; coverage is
//! then exact except in pixels crossed by the boundaries of two coincident shells.
//!
//! Discs (the sections of spherical voids and particles) are drawn as regular polygons
//! fine enough that their chords deviate from the ellipse by ≤ 10⁻³ pixel, with the
//! radius scaled so that the polygon's area equals the ellipse's exactly.

/// An inclusive pixel box (i0, i1, j0, j1).
pub type PixelBox = (usize, usize, usize, usize);

/// A coverage image being accumulated: winding-number integral per pixel, row-major
/// `i + nx·j`.
#[derive(Debug, Clone)]
pub struct Coverage {
    /// Columns.
    pub nx: usize,
    /// Rows.
    pub ny: usize,
    /// Accumulated coverage (valid after [`Coverage::finish`]).
    pub data: Vec<f64>,
    /// Per-row accumulation buffers, `nx + 1` per row.
    acc: Vec<f64>,
    /// Bounding box of touched cells: (i0, i1, j0, j1), inclusive; empty when i0 > i1.
    bbox: PixelBox,
}

/// Largest chordal deviation of a rasterised disc from the true ellipse (pixels).
const DISC_CHORD_TOLERANCE_PX: f64 = 1e-3;

impl Coverage {
    /// An all-zero coverage image of `nx × ny` pixels.
    pub fn new(nx: usize, ny: usize) -> Coverage {
        Coverage {
            nx,
            ny,
            data: vec![0.0; nx * ny],
            acc: vec![0.0; (nx + 1) * ny],
            bbox: (usize::MAX, 0, usize::MAX, 0),
        }
    }

    /// Inclusive bounding box (i0, i1, j0, j1) of the pixels that may be non-zero, `None`
    /// if nothing was drawn.
    pub fn touched(&self) -> Option<PixelBox> {
        (self.bbox.0 <= self.bbox.1 && self.bbox.2 <= self.bbox.3).then_some(self.bbox)
    }

    /// Adds `weight` × the winding-number integral of closed directed loops given as
    /// segments `[x0, y0, x1, y1]` (pixel units; counter-clockwise = positive). The
    /// segments need not be ordered, only to form closed loops together.
    pub fn add_segments(&mut self, segments: &[[f64; 4]], weight: f64) {
        for s in segments {
            self.add_edge(s[0], s[1], s[2], s[3], weight);
        }
    }

    /// Adds `weight` × the coverage of the ellipse with centre (cx, cy) and semi-axes
    /// (rx, ry) in pixel units (a sphere's section when the pixels are not square).
    pub fn add_ellipse(&mut self, cx: f64, cy: f64, rx: f64, ry: f64, weight: f64) {
        if !(rx > 0.0 && ry > 0.0 && rx.is_finite() && ry.is_finite()) {
            return;
        }
        // Chord deviation r·(1 − cos(π/n)) ≤ tol.
        let r = rx.max(ry);
        let n = if r <= DISC_CHORD_TOLERANCE_PX {
            8
        } else {
            let half = (1.0 - DISC_CHORD_TOLERANCE_PX / r).acos();
            ((std::f64::consts::PI / half).ceil() as usize).clamp(8, 1 << 16)
        };
        // The inscribed n-gon has area (n/2)·sin(2π/n)·rx·ry; scale to π·rx·ry.
        let step = std::f64::consts::TAU / n as f64;
        let scale = (std::f64::consts::TAU / (n as f64 * step.sin())).sqrt();
        let pt = |m: usize| {
            let a = step * (m % n) as f64;
            (cx + scale * rx * a.cos(), cy + scale * ry * a.sin())
        };
        let mut p = pt(0);
        for m in 1..=n {
            let q = pt(m);
            self.add_edge(p.0, p.1, q.0, q.1, weight);
            p = q;
        }
    }

    /// Accumulates one directed edge.
    fn add_edge(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, weight: f64) {
        if y0 == y1 || !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return; // horizontal edges enclose no area between rows
        }
        // A counter-clockwise loop runs downwards (−y) on its left side: those edges add.
        let (d, xa, ya, xb, yb) = if y0 > y1 { (weight, x1, y1, x0, y0) } else { (-weight, x0, y0, x1, y1) };
        let nyf = self.ny as f64;
        if yb <= 0.0 || ya >= nyf {
            return;
        }
        let dxdy = (xb - xa) / (yb - ya);
        let y_start = ya.max(0.0);
        let y_end = yb.min(nyf);
        let j0 = y_start.floor() as usize;
        let j1 = ((y_end.ceil() as usize).max(j0 + 1)).min(self.ny);
        for j in j0..j1 {
            let r0 = y_start.max(j as f64);
            let r1 = y_end.min((j + 1) as f64);
            if r1 <= r0 {
                continue;
            }
            let xr0 = xa + (r0 - ya) * dxdy;
            let xr1 = xa + (r1 - ya) * dxdy;
            self.add_row_piece(j, xr0, r0, xr1, r1, d);
        }
    }

    /// Accumulates the part of an edge inside row `j`, from (x0, y0) to (x1, y1), y1 > y0.
    fn add_row_piece(&mut self, j: usize, x0: f64, y0: f64, x1: f64, y1: f64, d: f64) {
        let nxf = self.nx as f64;
        let base = j * (self.nx + 1);
        let (lo, hi) = if x0 < x1 { (x0, x1) } else { (x1, x0) };
        self.bbox.2 = self.bbox.2.min(j);
        self.bbox.3 = self.bbox.3.max(j);
        // Pieces of the edge left of the image shade the whole row from column 0; pieces
        // right of it shade nothing inside.
        let c0 = lo.floor().clamp(-1.0, nxf) as i64;
        let c1 = hi.floor().clamp(-1.0, nxf) as i64;
        self.bbox.0 = self.bbox.0.min(c0.clamp(0, self.nx as i64 - 1) as usize);
        self.bbox.1 = self.bbox.1.max(c1.clamp(0, self.nx as i64 - 1) as usize);
        if c0 == c1 || x0 == x1 {
            self.add_cell(base, c0, 0.5 * (x0 + x1), (y1 - y0) * d);
            return;
        }
        // Walk the columns: split at every integer x between x0 and x1.
        let dydx = (y1 - y0) / (x1 - x0);
        let mut c = c0;
        let mut xp = lo;
        let mut yp = if x0 < x1 { y0 } else { y1 };
        while c <= c1 {
            let xn = if c == c1 { hi } else { (c + 1) as f64 };
            let yn = if c == c1 { if x0 < x1 { y1 } else { y0 } } else { y0 + (xn - x0) * dydx };
            self.add_cell(base, c, 0.5 * (xp + xn), (yn - yp).abs() * d);
            xp = xn;
            yp = yn;
            c += 1;
        }
    }

    /// Adds height `h` of edge at mean abscissa `xm` in column `c` of the row at `base`.
    #[inline]
    fn add_cell(&mut self, base: usize, c: i64, xm: f64, h: f64) {
        if c < 0 {
            self.acc[base] += h;
        } else if (c as usize) < self.nx {
            let f = (xm - c as f64).clamp(0.0, 1.0);
            let c = c as usize;
            self.acc[base + c] += h * (1.0 - f);
            self.acc[base + c + 1] += h * f;
        }
    }

    /// Integrates the accumulation buffers into [`Coverage::data`] and clears them.
    pub fn finish(&mut self) {
        let Some((i0, i1, j0, j1)) = self.touched() else { return };
        for j in j0..=j1 {
            let a = &mut self.acc[j * (self.nx + 1)..(j + 1) * (self.nx + 1)];
            let row = &mut self.data[j * self.nx..(j + 1) * self.nx];
            // Cells left of i0 hold nothing: i0 ≤ every touched cell.
            let mut s = 0.0;
            for i in i0..=i1 {
                s += a[i];
                a[i] = 0.0;
                row[i] += s;
            }
            for v in a[i1 + 1..].iter_mut() {
                *v = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<[f64; 4]> {
        vec![[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]
    }

    #[test]
    fn axis_aligned_rectangle_is_exact() {
        let mut c = Coverage::new(10, 10);
        let (x0, y0, x1, y1) = (1.25, 2.3, 7.75, 6.1);
        c.add_segments(&rect(x0, y0, x1, y1), 1.0);
        c.finish();
        let sum: f64 = c.data.iter().sum();
        assert!((sum - (x1 - x0) * (y1 - y0)).abs() < 1e-12);
        // Pixel (1, 2): x overlap 0.75, y overlap 0.7.
        assert!((c.data[1 + 10 * 2] - 0.75 * 0.7).abs() < 1e-12);
        assert!((c.data[4 + 10 * 4] - 1.0).abs() < 1e-12);
        assert!(c.data[8 + 10 * 4].abs() < 1e-15);
    }

    #[test]
    fn clipped_and_clockwise_loops() {
        // A rectangle hanging off the left and top of the image: only the inside counts.
        let mut c = Coverage::new(6, 5);
        c.add_segments(&rect(-3.0, -2.0, 2.5, 1.5), 1.0);
        c.finish();
        assert!((c.data.iter().sum::<f64>() - 2.5 * 1.5).abs() < 1e-12);
        // A clockwise loop subtracts.
        let mut c = Coverage::new(6, 5);
        let cw: Vec<[f64; 4]> = rect(1.0, 1.0, 3.0, 3.0).iter().map(|s| [s[2], s[3], s[0], s[1]]).collect();
        c.add_segments(&cw, 1.0);
        c.finish();
        assert!((c.data.iter().sum::<f64>() + 4.0).abs() < 1e-12);
    }

    #[test]
    fn triangle_pixels_match_exact_clipping() {
        // Triangle (0.3, 0.2), (3.7, 1.1), (1.4, 3.6): each pixel's coverage equals the
        // area of the triangle clipped to the pixel (Sutherland–Hodgman, independent).
        let tri = [(0.3, 0.2), (3.7, 1.1), (1.4, 3.6)];
        let mut c = Coverage::new(4, 4);
        let segs: Vec<[f64; 4]> = (0..3).map(|k| [tri[k].0, tri[k].1, tri[(k + 1) % 3].0, tri[(k + 1) % 3].1]).collect();
        c.add_segments(&segs, 1.0);
        c.finish();
        for j in 0..4 {
            for i in 0..4 {
                let mut poly: Vec<(f64, f64)> = tri.to_vec();
                let clip = |poly: Vec<(f64, f64)>, inside: &dyn Fn((f64, f64)) -> f64| {
                    let mut out = Vec::new();
                    for k in 0..poly.len() {
                        let (p, q) = (poly[k], poly[(k + 1) % poly.len()]);
                        let (dp, dq) = (inside(p), inside(q));
                        if dp >= 0.0 {
                            out.push(p);
                        }
                        if (dp >= 0.0) != (dq >= 0.0) {
                            let t = dp / (dp - dq);
                            out.push((p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1)));
                        }
                    }
                    out
                };
                let (fi, fj) = (i as f64, j as f64);
                poly = clip(poly, &|p| p.0 - fi);
                poly = clip(poly, &|p| fi + 1.0 - p.0);
                poly = clip(poly, &|p| p.1 - fj);
                poly = clip(poly, &|p| fj + 1.0 - p.1);
                let mut a = 0.0;
                for k in 0..poly.len() {
                    let (p, q) = (poly[k], poly[(k + 1) % poly.len()]);
                    a += 0.5 * (p.0 * q.1 - q.0 * p.1);
                }
                assert!((c.data[i + 4 * j] - a).abs() < 1e-12, "pixel ({i},{j}): {} vs {a}", c.data[i + 4 * j]);
            }
        }
    }

    #[test]
    fn ellipse_area_is_exact() {
        let mut c = Coverage::new(40, 30);
        c.add_ellipse(17.3, 14.1, 9.2, 6.5, 1.0);
        c.finish();
        let a = std::f64::consts::PI * 9.2 * 6.5;
        assert!((c.data.iter().sum::<f64>() - a).abs() < 1e-9 * a);
    }
}
