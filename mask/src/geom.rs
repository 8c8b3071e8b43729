//! Plane geometry shared by the readers: similarity transforms of lines and arcs, loop
//! chaining within a tolerance, and the self-intersection check that names the source.
use mesometry_cad::ProfileSegment;
use std::f64::consts::TAU;

/// A 2-D affine map `p ↦ m·p + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Affine {
    pub m: [[f64; 2]; 2],
    pub t: [f64; 2],
}

impl Affine {
    pub const IDENTITY: Affine = Affine { m: [[1.0, 0.0], [0.0, 1.0]], t: [0.0, 0.0] };

    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        [self.m[0][0] * p[0] + self.m[0][1] * p[1] + self.t[0], self.m[1][0] * p[0] + self.m[1][1] * p[1] + self.t[1]]
    }

    /// `self ∘ other` (apply `other` first).
    pub fn then_after(&self, other: &Affine) -> Affine {
        let a = &self.m;
        let b = &other.m;
        let m = [
            [a[0][0] * b[0][0] + a[0][1] * b[1][0], a[0][0] * b[0][1] + a[0][1] * b[1][1]],
            [a[1][0] * b[0][0] + a[1][1] * b[1][0], a[1][0] * b[0][1] + a[1][1] * b[1][1]],
        ];
        let t = self.apply(other.t);
        Affine { m, t }
    }

    /// Translation, then rotation by `angle` rad, uniform scale `s`, optional mirror in
    /// the x axis first: `p ↦ t + s·R(angle)·F·p`.
    pub fn placement(t: [f64; 2], angle: f64, s: f64, mirror_x: bool) -> Affine {
        let (sn, cs) = angle.sin_cos();
        let f = if mirror_x { -1.0 } else { 1.0 };
        Affine { m: [[s * cs, -s * sn * f], [s * sn, s * cs * f]], t }
    }

    pub fn det(&self) -> f64 {
        self.m[0][0] * self.m[1][1] - self.m[0][1] * self.m[1][0]
    }

    /// The uniform scale when the map is a similarity (within 1e-12 relative), else None.
    pub fn similarity_scale(&self) -> Option<f64> {
        let c0 = self.m[0][0].hypot(self.m[1][0]);
        let c1 = self.m[0][1].hypot(self.m[1][1]);
        let dotp = self.m[0][0] * self.m[0][1] + self.m[1][0] * self.m[1][1];
        let s = c0.max(c1);
        ((c0 - c1).abs() <= 1e-12 * s && dotp.abs() <= 1e-12 * s * s && s > 0.0).then_some(s)
    }
}

/// Start and end point of a segment (lines and arcs only).
pub(crate) fn ends(s: &ProfileSegment) -> ([f64; 2], [f64; 2]) {
    match s {
        ProfileSegment::Line { from, to } => (*from, *to),
        &ProfileSegment::Arc { center, radius, start_angle, sweep } => {
            let at = |a: f64| [center[0] + radius * a.cos(), center[1] + radius * a.sin()];
            (at(start_angle), at(start_angle + sweep))
        }
        ProfileSegment::Spline { control_points, .. } => (control_points[0], control_points[control_points.len() - 1]),
    }
}

pub(crate) fn reversed(s: &ProfileSegment) -> ProfileSegment {
    match s {
        ProfileSegment::Line { from, to } => ProfileSegment::Line { from: *to, to: *from },
        &ProfileSegment::Arc { center, radius, start_angle, sweep } => {
            ProfileSegment::Arc { center, radius, start_angle: start_angle + sweep, sweep: -sweep }
        }
        ProfileSegment::Spline { degree, knots, control_points, weights } => {
            let (a, b) = (knots[0], knots[knots.len() - 1]);
            ProfileSegment::Spline {
                degree: *degree,
                knots: knots.iter().rev().map(|k| a + b - k).collect(),
                control_points: control_points.iter().rev().copied().collect(),
                weights: weights.as_ref().map(|w| w.iter().rev().copied().collect()),
            }
        }
    }
}

/// The segment mapped by a similarity `a` (arcs stay arcs: centre mapped, radius scaled,
/// sweep reversed by a mirror). `None` when `a` is not a similarity and the segment is an
/// arc (it would become an ellipse).
pub(crate) fn transformed(s: &ProfileSegment, a: &Affine) -> Option<ProfileSegment> {
    Some(match s {
        ProfileSegment::Line { from, to } => ProfileSegment::Line { from: a.apply(*from), to: a.apply(*to) },
        &ProfileSegment::Arc { center, radius, sweep, .. } => {
            let k = a.similarity_scale()?;
            let (p0, _) = ends(s);
            let c = a.apply(center);
            let q = a.apply(p0);
            let sign = a.det().signum();
            ProfileSegment::Arc { center: c, radius: radius * k, start_angle: (q[1] - c[1]).atan2(q[0] - c[0]), sweep: sweep * sign }
        }
        ProfileSegment::Spline { degree, knots, control_points, weights } => ProfileSegment::Spline {
            degree: *degree,
            knots: knots.clone(),
            control_points: control_points.iter().map(|p| a.apply(*p)).collect(),
            weights: weights.clone(),
        },
    })
}

pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// An arc from `p0` to `p1` with DXF bulge `b` = tan(sweep/4) (positive: counter-clockwise).
pub(crate) fn bulge_arc(p0: [f64; 2], p1: [f64; 2], b: f64) -> ProfileSegment {
    let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
    let l = dx.hypot(dy);
    let mid = [(p0[0] + p1[0]) / 2.0, (p0[1] + p1[1]) / 2.0];
    // The centre lies on the chord's left normal at signed distance L(1 − b²)/(4b)
    // (the sagitta is b·L/2 and r = L(1 + b²)/(4|b|)).
    let d = l * (1.0 - b * b) / (4.0 * b);
    let n = [-dy / l, dx / l];
    let c = [mid[0] + n[0] * d, mid[1] + n[1] * d];
    let radius = l * (1.0 + b * b) / (4.0 * b.abs());
    ProfileSegment::Arc { center: c, radius, start_angle: (p0[1] - c[1]).atan2(p0[0] - c[0]), sweep: 4.0 * b.atan() }
}

/// Sweep of an arc from `start` to `end` degrees counter-clockwise, in (0, 2π].
pub(crate) fn ccw_sweep_deg(start: f64, end: f64) -> f64 {
    let s = (end - start).to_radians().rem_euclid(TAU);
    if s == 0.0 {
        TAU
    } else {
        s
    }
}

/// A polyline through the segments (arcs by chords of sagitta ≤ 0.01 µm, at most 4096
/// per arc), with, per polyline segment, the index of the segment it came from — for the
/// self-intersection check (finer than the extruder's 0.05 µm chordal tolerance, so it
/// does not see crossings the extruder would not).
pub(crate) fn polyline(segs: &[ProfileSegment]) -> (Vec<[f64; 2]>, Vec<usize>) {
    let mut pts = Vec::new();
    let mut owner = Vec::new();
    for (i, s) in segs.iter().enumerate() {
        match s {
            &ProfileSegment::Arc { center, radius, start_angle, sweep } => {
                let step = 2.0 * (1.0 - (0.01 / radius).min(1.0)).acos();
                let m = ((sweep.abs() / step).ceil() as usize).clamp(2, 4096);
                for k in 0..m {
                    let a = start_angle + sweep * k as f64 / m as f64;
                    pts.push([center[0] + radius * a.cos(), center[1] + radius * a.sin()]);
                    owner.push(i);
                }
            }
            _ => {
                pts.push(ends(s).0);
                owner.push(i);
            }
        }
    }
    (pts, owner)
}

/// The first crossing of two loops (or of a loop with itself) as `(loop, edge, loop,
/// edge)`, on the polylines of [`polyline`].
pub(crate) fn first_crossing(loops: &[&[ProfileSegment]], extent: f64) -> Option<(usize, usize, usize, usize)> {
    let polys: Vec<(Vec<[f64; 2]>, Vec<usize>)> = loops.iter().map(|l| polyline(l)).collect();
    let rings: Vec<Vec<[f64; 2]>> = polys.iter().map(|p| p.0.clone()).collect();
    let (ra, sa, rb, sb) = mesometry_cad::tessellate::find_crossing(&rings, (1e-12 * extent).powi(2))?;
    Some((ra, polys[ra].1[sa], rb, polys[rb].1[sb]))
}

/// An angle wrapped into (−π, π].
pub(crate) fn wrap(a: f64) -> f64 {
    mesometry_cad::curve2d::wrap_angle(a)
}

/// +1 for a counter-clockwise polygon, −1 for clockwise.
pub(crate) fn orientation(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    let a: f64 = (0..n).map(|i| p[i][0] * p[(i + 1) % n][1] - p[(i + 1) % n][0] * p[i][1]).sum();
    if a >= 0.0 {
        1.0
    } else {
        -1.0
    }
}
