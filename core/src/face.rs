//! Bounded faces: a surface, the region of its parameter plane that belongs to the part
//! (the trim), its orientation and its feature label.
use crate::error::CoreError;
use crate::model::FeatureId;
use crate::surface::{Projection, Surface, SurfaceGeometry};
use crate::Point3;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// One curve of a trim loop, in the (u, v) parameter plane of the face's surface.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum TrimCurve {
    /// Straight segment from `from` to `to`.
    Line {
        /// Start (u, v).
        from: [f64; 2],
        /// End (u, v).
        to: [f64; 2],
    },
    /// Circular arc `center + radius·(cos θ, sin θ)`, θ from `start_angle` through
    /// `start_angle + sweep` (sweep < 0 runs clockwise). Used on planes, whose parameter
    /// plane is isometric to the surface.
    Arc {
        /// Centre (u, v).
        center: [f64; 2],
        /// Radius (parameter units, µm on a plane).
        radius: f64,
        /// Start angle, radians.
        start_angle: f64,
        /// Signed sweep, radians.
        sweep: f64,
    },
}

impl TrimCurve {
    /// Start point.
    pub fn start(&self) -> [f64; 2] {
        self.point_at(0.0)
    }
    /// End point.
    pub fn end(&self) -> [f64; 2] {
        self.point_at(1.0)
    }
    /// Point at curve fraction `t ∈ [0, 1]`.
    pub fn point_at(&self, t: f64) -> [f64; 2] {
        match *self {
            TrimCurve::Line { from, to } => {
                [from[0] + t * (to[0] - from[0]), from[1] + t * (to[1] - from[1])]
            }
            TrimCurve::Arc { center, radius, start_angle, sweep } => {
                let a = start_angle + t * sweep;
                [center[0] + radius * a.cos(), center[1] + radius * a.sin()]
            }
        }
    }

    /// Nearest point of the curve to `q`, and its squared distance.
    pub fn nearest(&self, q: [f64; 2]) -> ([f64; 2], f64) {
        let d2 = |a: [f64; 2]| (a[0] - q[0]).powi(2) + (a[1] - q[1]).powi(2);
        match *self {
            TrimCurve::Line { from, to } => {
                let e = [to[0] - from[0], to[1] - from[1]];
                let l2 = e[0] * e[0] + e[1] * e[1];
                let t = if l2 > 0.0 {
                    (((q[0] - from[0]) * e[0] + (q[1] - from[1]) * e[1]) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let p = self.point_at(t);
                (p, d2(p))
            }
            TrimCurve::Arc { center, radius, start_angle, sweep } => {
                let a = (q[1] - center[1]).atan2(q[0] - center[0]);
                let mut best = (self.start(), d2(self.start()));
                let e = self.end();
                if d2(e) < best.1 {
                    best = (e, d2(e));
                }
                if angle_in_sweep(a, start_angle, sweep) {
                    let p = [center[0] + radius * a.cos(), center[1] + radius * a.sin()];
                    if d2(p) < best.1 {
                        best = (p, d2(p));
                    }
                }
                best
            }
        }
    }

    /// Signed crossing count of the ray from `q` towards +u (for winding numbers).
    fn winding_contribution(&self, q: [f64; 2]) -> i32 {
        let mut w = 0;
        self.crossings_at(q[1], |x, sign| {
            if x > q[0] {
                w += sign;
            }
        });
        w
    }

    /// Calls `f(u, sign)` for each crossing of the curve with the line v = `v`, with the
    /// half-open rule of [`TrimLoop::winding_number`] (a curve end on the line is counted
    /// with the piece above it): `sign` is +1 where the curve runs towards +v. The one
    /// implementation behind both the point-in-trim test here and the trim grid of
    /// [`crate::index`], so the two always agree.
    #[inline]
    pub(crate) fn crossings_at(&self, v: f64, mut f: impl FnMut(f64, i32)) {
        match *self {
            TrimCurve::Line { from: a, to: b } => {
                if (a[1] <= v) != (b[1] <= v) {
                    let t = (v - a[1]) / (b[1] - a[1]);
                    f(a[0] + t * (b[0] - a[0]), if b[1] > a[1] { 1 } else { -1 });
                }
            }
            TrimCurve::Arc { center, radius, start_angle, sweep } => {
                // Split the arc at its extremes in v (θ = π/2 + kπ) into pieces monotone
                // in v and count each piece with the same half-open rule as a line
                // segment. An arc end lying on the line is then counted exactly once
                // together with the neighbouring curve, as for polygon vertices.
                if !(v >= center[1] - radius && v < center[1] + radius) {
                    return; // all of the circle is on one side of the line (or NaN)
                }
                let end_angle = start_angle + sweep;
                let dir = sweep.signum();
                // Index of the first extreme strictly beyond the start in the sweep direction.
                let k0 = (start_angle - FRAC_PI_2) / PI;
                let mut k = if dir > 0.0 { k0.floor() + 1.0 } else { k0.ceil() - 1.0 };
                let mut a = (start_angle, self.start()[1]);
                // A valid arc sweeps at most 2π, i.e. has at most 3 interior extremes; the
                // cap only keeps corrupt (huge or NaN) sweeps from looping for long.
                for _ in 0..8 {
                    let th = FRAC_PI_2 + k * PI;
                    let interior = if dir > 0.0 { th < end_angle } else { th > end_angle };
                    let b = if interior {
                        // sin(π/2 + kπ) = (−1)^k: the top or bottom of the circle, exactly.
                        let top = k.rem_euclid(2.0) == 0.0;
                        (th, if top { center[1] + radius } else { center[1] - radius })
                    } else {
                        (end_angle, self.end()[1])
                    };
                    if (a.1 <= v) != (b.1 <= v) {
                        // cos θ has one sign on the piece: that of its middle angle.
                        let side = (0.5 * (a.0 + b.0)).cos().signum();
                        let dv = v - center[1];
                        f(center[0] + side * (radius * radius - dv * dv).max(0.0).sqrt(), if b.1 > a.1 { 1 } else { -1 });
                    }
                    if !interior {
                        break;
                    }
                    a = b;
                    k += dir;
                }
            }
        }
    }
}

/// Whether angle `a` lies on the arc starting at `start` with signed `sweep`.
fn angle_in_sweep(a: f64, start: f64, sweep: f64) -> bool {
    if sweep.abs() >= TAU {
        return true;
    }
    let rel = if sweep >= 0.0 { (a - start).rem_euclid(TAU) } else { (start - a).rem_euclid(TAU) };
    rel <= sweep.abs()
}

/// A closed loop of trim curves, each starting where the previous one ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrimLoop {
    /// The curves in order.
    pub curves: Vec<TrimCurve>,
}

impl TrimLoop {
    /// A loop, checked to be closed within `1e-9` of its extent; arcs must have a finite
    /// positive radius and sweep at most one turn.
    pub fn try_new(curves: Vec<TrimCurve>) -> Result<Self, CoreError> {
        if curves.is_empty() {
            return Err(CoreError::InvalidTrim("empty trim loop".into()));
        }
        let ext = curves
            .iter()
            .flat_map(|c| [c.start(), c.end()])
            .flat_map(|p| [p[0].abs(), p[1].abs()])
            .fold(1.0f64, f64::max);
        for (i, c) in curves.iter().enumerate() {
            if let TrimCurve::Arc { radius, start_angle, sweep, .. } = *c {
                // A negative radius would mirror the arc and break `nearest`; a sweep
                // beyond one turn would have to be counted with multiplicity.
                let turn = TAU * (1.0 + 1e-12);
                if !(radius.is_finite() && radius > 0.0 && start_angle.is_finite() && sweep.abs() <= turn) {
                    return Err(CoreError::InvalidTrim(format!(
                        "trim arc {i} needs a finite positive radius and |sweep| ≤ 2π \
                         (radius {radius}, start {start_angle}, sweep {sweep})"
                    )));
                }
            }
            let n = &curves[(i + 1) % curves.len()];
            let (e, s) = (c.end(), n.start());
            if !e.iter().chain(s.iter()).all(|x| x.is_finite()) {
                return Err(CoreError::InvalidTrim(format!("trim curve {i} is not finite")));
            }
            if (e[0] - s[0]).hypot(e[1] - s[1]) > 1e-9 * ext {
                return Err(CoreError::InvalidTrim(format!(
                    "trim loop is open between curve {i} and curve {}",
                    (i + 1) % curves.len()
                )));
            }
        }
        Ok(TrimLoop { curves })
    }

    /// A closed polygon through the given (u, v) points.
    pub fn polygon(points: &[[f64; 2]]) -> Result<Self, CoreError> {
        if points.len() < 3 {
            return Err(CoreError::InvalidTrim("a polygon needs three points".into()));
        }
        Self::try_new(
            (0..points.len())
                .map(|i| TrimCurve::Line { from: points[i], to: points[(i + 1) % points.len()] })
                .collect(),
        )
    }

    /// Winding number of the loop around `q`.
    pub fn winding_number(&self, q: [f64; 2]) -> i32 {
        self.curves.iter().map(|c| c.winding_contribution(q)).sum()
    }
}

/// The part of a surface's parameter plane that belongs to a face.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Trim {
    /// The rectangle `u ∈ [u[0], u[1]]`, `v ∈ [v[0], v[1]]`.
    Rect {
        /// u range.
        u: [f64; 2],
        /// v range.
        v: [f64; 2],
    },
    /// Closed loops; a parameter point belongs to the face when the loops' winding
    /// numbers add up to a non-zero value (outer loops counter-clockwise, holes clockwise).
    Loops {
        /// The loops.
        loops: Vec<TrimLoop>,
    },
}

impl Trim {
    /// Whether parameter point `uv` is inside the trim. For a surface periodic in u
    /// (`u_period`), `uv` is tried at every period shift that can reach the trim.
    pub fn contains(&self, uv: [f64; 2], u_period: Option<f64>) -> bool {
        self.shifts(uv, u_period).any(|q| self.contains_exact(q))
    }

    fn contains_exact(&self, q: [f64; 2]) -> bool {
        match self {
            Trim::Rect { u, v } => q[0] >= u[0] && q[0] <= u[1] && q[1] >= v[0] && q[1] <= v[1],
            Trim::Loops { loops } => loops.iter().map(|l| l.winding_number(q)).sum::<i32>() != 0,
        }
    }

    fn shifts(&self, uv: [f64; 2], u_period: Option<f64>) -> impl Iterator<Item = [f64; 2]> {
        let ks: &[f64] = if u_period.is_some() { &[0.0, -1.0, 1.0, -2.0, 2.0] } else { &[0.0] };
        let p = u_period.unwrap_or(0.0);
        ks.iter().map(move |k| [uv[0] + k * p, uv[1]])
    }

    /// Nearest point of the trim boundary to `uv` in parameter space (period-aware).
    ///
    /// A rectangle spanning a whole period of a periodic u (a full cylinder, cone or
    /// sphere band) has no boundary in u — its u sides are the seam, interior to the
    /// face — so only its v sides are boundary, and the returned point keeps `uv`'s u.
    pub fn nearest_boundary(&self, uv: [f64; 2], u_period: Option<f64>) -> [f64; 2] {
        let mut best = ([f64::NAN; 2], f64::INFINITY);
        for q in self.shifts(uv, u_period) {
            let (p, d) = match self {
                Trim::Rect { u, v } if u_period.is_some_and(|per| u[1] - u[0] >= per * (1.0 - 1e-12)) => {
                    let c = [q[0], q[1].clamp(v[0], v[1])];
                    let p = if c == q {
                        let (d0, d1) = (q[1] - v[0], v[1] - q[1]);
                        [q[0], if d0 <= d1 { v[0] } else { v[1] }]
                    } else {
                        c
                    };
                    // Only the first (unshifted) copy matters: the distance is u-independent.
                    (p, (p[1] - q[1]).powi(2))
                }
                Trim::Rect { u, v } => {
                    let c = [q[0].clamp(u[0], u[1]), q[1].clamp(v[0], v[1])];
                    // Inside points go to the nearest side.
                    if c == q {
                        let cands = [[u[0], q[1]], [u[1], q[1]], [q[0], v[0]], [q[0], v[1]]];
                        cands
                            .iter()
                            .map(|c| (*c, (c[0] - q[0]).powi(2) + (c[1] - q[1]).powi(2)))
                            .fold(([f64::NAN; 2], f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a })
                    } else {
                        (c, (c[0] - q[0]).powi(2) + (c[1] - q[1]).powi(2))
                    }
                }
                Trim::Loops { loops } => loops
                    .iter()
                    .flat_map(|l| l.curves.iter())
                    .map(|c| c.nearest(q))
                    .fold(([f64::NAN; 2], f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a }),
            };
            if d < best.1 {
                best = (p, d);
            }
        }
        best.0
    }
}

/// A bounded, oriented face of a model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Face {
    /// The exact surface the face lies on.
    pub surface: SurfaceGeometry,
    /// `true` when the face's outward normal (pointing out of the material) is opposite to
    /// the surface's natural normal — a bore is a cylinder whose outward normal points at
    /// the axis.
    #[serde(default)]
    pub reversed: bool,
    /// The region of the surface's parameter plane that is the face.
    pub trim: Trim,
    /// The feature this face belongs to, if labelled.
    #[serde(default)]
    pub feature: Option<FeatureId>,
}

impl Face {
    /// A face; the trim is not checked against the surface.
    pub fn new(surface: impl Into<SurfaceGeometry>, reversed: bool, trim: Trim, feature: Option<FeatureId>) -> Self {
        Face { surface: surface.into(), reversed, trim, feature }
    }

    /// Projection onto the face's (unbounded) surface with the normal and signed distance
    /// oriented outward from the material: positive distance = outside the part.
    pub fn project(&self, p: &Point3) -> Projection {
        let mut pr = self.surface.project(p);
        if self.reversed {
            pr.normal = -pr.normal;
            pr.signed_distance = -pr.signed_distance;
        }
        pr
    }

    /// Whether surface parameters `uv` lie inside the face's trim.
    pub fn contains_uv(&self, uv: [f64; 2]) -> bool {
        self.trim.contains(uv, self.surface.u_period())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn line(from: [f64; 2], to: [f64; 2]) -> TrimCurve {
        TrimCurve::Line { from, to }
    }

    fn arc(center: [f64; 2], radius: f64, start_angle: f64, sweep: f64) -> TrimCurve {
        TrimCurve::Arc { center, radius, start_angle, sweep }
    }

    /// Counter-clockwise rounded rectangle [0, w] × [0, h] with corner radius `rc`, its
    /// corner arcs built with `TrimCurve::point_at` so the loop closes bit-exactly.
    fn rounded_rect(w: f64, h: f64, rc: f64) -> TrimLoop {
        let corners = [
            ([w - rc, rc], -FRAC_PI_2),
            ([w - rc, h - rc], 0.0),
            ([rc, h - rc], FRAC_PI_2),
            ([rc, rc], PI),
        ];
        let arcs: Vec<TrimCurve> = corners.iter().map(|&(c, a)| arc(c, rc, a, FRAC_PI_2)).collect();
        let mut curves = Vec::new();
        for i in 0..4 {
            curves.push(arcs[i]);
            curves.push(line(arcs[i].end(), arcs[(i + 1) % 4].start()));
        }
        TrimLoop::try_new(curves).unwrap()
    }

    /// Independent membership test of the rounded rectangle: the set of points within `rc`
    /// of the inner rectangle [rc, w − rc] × [rc, h − rc]. Returns the signed distance to
    /// the boundary (negative inside).
    fn rounded_rect_sdf(q: [f64; 2], w: f64, h: f64, rc: f64) -> f64 {
        let cx = q[0].clamp(rc, w - rc);
        let cy = q[1].clamp(rc, h - rc);
        let d_out = (q[0] - cx).hypot(q[1] - cy);
        if d_out > 0.0 {
            d_out - rc
        } else {
            // Inside the inner rectangle: distance to the nearest straight side, negated.
            -(q[0].min(w - q[0]).min(q[1]).min(h - q[1]))
        }
    }

    #[test]
    fn polygon_with_hole_contains_matches_closed_form() {
        let outer = TrimLoop::polygon(&[[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]).unwrap();
        // The hole runs clockwise.
        let hole = TrimLoop::polygon(&[[1.0, 1.0], [1.0, 2.0], [3.0, 2.0], [3.0, 1.0]]).unwrap();
        assert_eq!(outer.winding_number([2.0, 0.5]), 1);
        assert_eq!(hole.winding_number([2.0, 1.5]), -1);
        let trim = Trim::Loops { loops: vec![outer, hole] };
        for i in 0..=40 {
            for j in 0..=30 {
                // Grid including points level with the vertices (v = 1, 2): the rays
                // through vertices must be counted once.
                let q = [i as f64 * 0.1 + 0.05, j as f64 * 0.1];
                let in_outer = q[0] > 0.0 && q[0] < 4.0 && q[1] > 0.0 && q[1] < 3.0;
                let in_hole = q[0] >= 1.0 && q[0] <= 3.0 && q[1] >= 1.0 && q[1] <= 2.0;
                let on_boundary = q[1] == 0.0 || q[1] == 3.0 || ((q[1] == 1.0 || q[1] == 2.0) && in_hole);
                if !on_boundary {
                    assert_eq!(trim.contains(q, None), in_outer && !in_hole, "q = {q:?}");
                }
            }
        }
    }

    #[test]
    fn rounded_rect_winding_is_one_at_arc_end_levels() {
        // The old arc rule counted an arc end on the ray together with the neighbouring
        // line, giving winding 2 at v = rc and v = h − rc.
        let (w, h, rc) = (4.0, 2.0, 0.5);
        let lp = rounded_rect(w, h, rc);
        for v in [rc, h - rc, 0.25, 1.0, 1.75] {
            for u in [0.1, 1.0, 2.0, 3.0, 3.9] {
                assert_eq!(lp.winding_number([u, v]), 1, "({u}, {v})");
            }
            assert_eq!(lp.winding_number([-1.0, v]), 0);
            assert_eq!(lp.winding_number([5.0, v]), 0);
        }
    }

    #[test]
    fn rounded_rect_with_hole_contains_matches_closed_form() {
        let (w, h, rc) = (4.0, 2.0, 0.5);
        // A clockwise circular hole from one full arc, centred at (2, 1), radius 0.5; start
        // angle π/2 puts its start and end at v = 1.5, level with the upper corner arc ends.
        let hole = TrimLoop::try_new(vec![arc([2.0, 1.0], 0.5, FRAC_PI_2, -TAU)]).unwrap();
        assert_eq!(hole.winding_number([2.0, 1.0]), -1);
        let trim = Trim::Loops { loops: vec![rounded_rect(w, h, rc), hole] };
        let n = 161;
        // A regular grid plus the rows level with arc ends and the hole centre.
        let rows: Vec<f64> =
            (0..n).map(|j| -0.5 + 3.0 * j as f64 / (n - 1) as f64).chain([rc, h - rc, 1.0]).collect();
        let mut checked = 0;
        for i in 0..n {
            for &qv in &rows {
                let q = [-0.5 + 5.0 * i as f64 / (n - 1) as f64, qv];
                let d_outer = rounded_rect_sdf(q, w, h, rc);
                let d_hole = (q[0] - 2.0).hypot(q[1] - 1.0) - 0.5;
                // Skip points within rounding of a boundary, where membership is moot.
                if d_outer.abs() < 1e-12 || d_hole.abs() < 1e-12 {
                    continue;
                }
                let truth = d_outer < 0.0 && d_hole > 0.0;
                assert_eq!(trim.contains(q, None), truth, "q = {q:?}");
                checked += 1;
            }
        }
        assert!(checked > 25_000);
    }

    #[test]
    fn arc_orientation_and_partial_arcs() {
        // Half disc: upper semicircle (CCW) closed by the diameter.
        let half = TrimLoop::try_new(vec![arc([0.0, 0.0], 1.0, 0.0, PI), line([-1.0, 0.0], [1.0, 0.0])]).unwrap();
        assert_eq!(half.winding_number([0.0, 0.5]), 1);
        assert_eq!(half.winding_number([0.9, 0.1]), 1);
        assert_eq!(half.winding_number([0.0, -0.5]), 0);
        assert_eq!(half.winding_number([0.0, 1.5]), 0);
        assert_eq!(half.winding_number([-2.0, 0.5]), 0);
        // The same half disc traversed clockwise.
        let cw = TrimLoop::try_new(vec![line([1.0, 0.0], [-1.0, 0.0]), arc([0.0, 0.0], 1.0, PI, -PI)]).unwrap();
        assert_eq!(cw.winding_number([0.0, 0.5]), -1);
        // Ray tangent to the top of a full circle, and through its bottom: outside / inside.
        let disc = TrimLoop::try_new(vec![arc([0.0, 0.0], 1.0, -FRAC_PI_2, TAU)]).unwrap();
        assert_eq!(disc.winding_number([-5.0, 1.0]), 0);
        assert_eq!(disc.winding_number([0.0, 0.999]), 1);
        assert_eq!(disc.winding_number([0.5, -0.5]), 1);
    }

    #[test]
    fn periodic_u_containment() {
        let per = Some(TAU);
        // A band around the seam, written with u in [−0.3, 0.3].
        let rect = Trim::Rect { u: [-0.3, 0.3], v: [0.0, 10.0] };
        assert!(rect.contains([0.2, 5.0], per));
        assert!(rect.contains([TAU - 0.2, 5.0], per));
        assert!(rect.contains([-TAU + 0.1, 5.0], per));
        assert!(!rect.contains([TAU - 0.2, 5.0], None));
        assert!(!rect.contains([PI, 5.0], per));
        assert!(!rect.contains([0.0, 10.5], per));
        // A loop written with u in [5.9, 6.6], straddling 2π; atan2 gives u in (−π, π].
        let lp = TrimLoop::polygon(&[[5.9, 0.0], [6.6, 0.0], [6.6, 1.0], [5.9, 1.0]]).unwrap();
        let loops = Trim::Loops { loops: vec![lp] };
        assert!(loops.contains([0.1, 0.5], per));
        assert!(loops.contains([-0.3, 0.5], per));
        assert!(!loops.contains([0.1, 0.5], None));
        assert!(!loops.contains([0.4, 0.5], per));
    }

    #[test]
    fn nearest_on_arc_matches_brute_force() {
        let c = arc([1.0, -2.0], 3.0, 0.4, 2.5);
        let mut worst = 0.0f64;
        for i in 0..200 {
            let t = i as f64 * 0.731;
            let q = [1.0 + 6.0 * t.cos() * (0.1 + (i % 7) as f64 * 0.3), -2.0 + 6.0 * (1.3 * t).sin()];
            let (_, d2) = c.nearest(q);
            // Dense sampling: with step δ = 2.5 / 2e4 rad on a radius-3 arc, the nearest
            // sample is within 3δ/2 ≈ 1.9e-4 of the true foot, so the sampled distance
            // exceeds the true one by at most that.
            let m = 20_000;
            let bf = (0..=m)
                .map(|k| {
                    let p = c.point_at(k as f64 / m as f64);
                    (p[0] - q[0]).hypot(p[1] - q[1])
                })
                .fold(f64::INFINITY, f64::min);
            let d = d2.sqrt();
            assert!(d <= bf + 1e-12, "nearest {d} > sampled {bf} at {q:?}");
            assert!(bf - d <= 1.9e-4, "nearest {d} far below sampled {bf} at {q:?}");
            worst = worst.max(bf - d);
        }
        assert!(worst.is_finite());
    }

    #[test]
    fn nearest_boundary_rect_loops_and_seam() {
        let rect = Trim::Rect { u: [0.0, 4.0], v: [0.0, 2.0] };
        assert_eq!(rect.nearest_boundary([1.0, 0.5], None), [1.0, 0.0]);
        assert_eq!(rect.nearest_boundary([3.8, 1.0], None), [4.0, 1.0]);
        assert_eq!(rect.nearest_boundary([5.0, 3.0], None), [4.0, 2.0]);
        assert_eq!(rect.nearest_boundary([2.0, -1.0], None), [2.0, 0.0]);
        // Periodic: u = 2π − 0.1 is 0.1 from the side u = 0 of a band [0, 1].
        let band = Trim::Rect { u: [0.0, 1.0], v: [0.0, 2.0] };
        let p = band.nearest_boundary([TAU - 0.1, 1.0], Some(TAU));
        assert!((p[0] - 0.0).abs() < 1e-15 && p[1] == 1.0, "{p:?}");
        // A full turn: the u sides are the seam, not boundary.
        let full = Trim::Rect { u: [0.0, TAU], v: [0.0, 2.0] };
        assert_eq!(full.nearest_boundary([0.01, 0.8], Some(TAU)), [0.01, 0.0]);
        assert_eq!(full.nearest_boundary([6.2, 1.5], Some(TAU)), [6.2, 2.0]);
        assert_eq!(full.nearest_boundary([1.0, 3.0], Some(TAU)), [1.0, 2.0]);
        // Without periodicity the same rectangle's u sides are boundary.
        assert_eq!(full.nearest_boundary([0.01, 0.8], None), [0.0, 0.8]);
        // A disc trim: the nearest boundary point is radial, inside and outside.
        let disc = Trim::Loops { loops: vec![TrimLoop::try_new(vec![arc([1.0, 1.0], 2.0, 0.0, TAU)]).unwrap()] };
        for q in [[1.5, 1.2], [4.0, -3.0], [-0.5, 1.0]] {
            let p = disc.nearest_boundary(q, None);
            let (dx, dy) = (q[0] - 1.0, q[1] - 1.0);
            let l = dx.hypot(dy);
            let truth = [1.0 + 2.0 * dx / l, 1.0 + 2.0 * dy / l];
            assert!((p[0] - truth[0]).abs() < 1e-12 && (p[1] - truth[1]).abs() < 1e-12, "{p:?} vs {truth:?}");
        }
    }

    #[test]
    fn trim_loop_rejects_bad_input() {
        assert!(TrimLoop::try_new(vec![]).is_err());
        assert!(TrimLoop::try_new(vec![line([0.0, 0.0], [1.0, 0.0]), line([1.0, 0.0], [1.0, 1.0])]).is_err());
        assert!(TrimLoop::polygon(&[[0.0, 0.0], [1.0, 0.0]]).is_err());
        assert!(TrimLoop::try_new(vec![arc([0.0, 0.0], -1.0, 0.0, TAU)]).is_err());
        assert!(TrimLoop::try_new(vec![arc([0.0, 0.0], 0.0, 0.0, TAU)]).is_err());
        assert!(TrimLoop::try_new(vec![arc([0.0, 0.0], f64::NAN, 0.0, TAU)]).is_err());
        assert!(TrimLoop::try_new(vec![arc([0.0, 0.0], 1.0, 0.0, 3.0 * TAU)]).is_err());
        assert!(TrimLoop::try_new(vec![line([0.0, f64::NAN], [0.0, f64::NAN])]).is_err());
        assert!(TrimLoop::try_new(vec![arc([0.0, 0.0], 1.0, 0.0, TAU)]).is_ok());
    }
}
