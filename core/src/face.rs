//! Bounded faces: a surface, the region of its parameter plane that belongs to the part
//! (the trim), its orientation and its feature label.
use crate::error::CoreError;
use crate::model::FeatureId;
use crate::surface::{Projection, Surface, SurfaceGeometry};
use crate::Point3;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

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
        match *self {
            TrimCurve::Line { from, to } => crossing(from, to, q),
            TrimCurve::Arc { center, radius, start_angle, sweep } => {
                // Exact ray–circle intersections, each counted with the arc's direction
                // of travel in v there.
                let dv = q[1] - center[1];
                if dv.abs() >= radius {
                    return 0;
                }
                let du = (radius * radius - dv * dv).sqrt();
                let mut w = 0;
                for (x, ang) in [(center[0] + du, dv.atan2(du)), (center[0] - du, dv.atan2(-du))] {
                    if x > q[0] && angle_in_sweep(ang, start_angle, sweep) {
                        // Direction of travel in v at this angle: d/dθ sin θ = cos θ, times sign(sweep).
                        let dir = ang.cos() * sweep.signum();
                        if dir > 0.0 {
                            w += 1;
                        } else if dir < 0.0 {
                            w -= 1;
                        }
                    }
                }
                w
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

/// Crossing number of segment a→b with the ray from q towards +u, half-open in v so a
/// vertex on the ray is counted once.
fn crossing(a: [f64; 2], b: [f64; 2], q: [f64; 2]) -> i32 {
    if (a[1] <= q[1]) != (b[1] <= q[1]) {
        let t = (q[1] - a[1]) / (b[1] - a[1]);
        let x = a[0] + t * (b[0] - a[0]);
        if x > q[0] {
            return if b[1] > a[1] { 1 } else { -1 };
        }
    }
    0
}

/// A closed loop of trim curves, each starting where the previous one ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrimLoop {
    /// The curves in order.
    pub curves: Vec<TrimCurve>,
}

impl TrimLoop {
    /// A loop, checked to be closed within `1e-9` of its extent.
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
    pub fn nearest_boundary(&self, uv: [f64; 2], u_period: Option<f64>) -> [f64; 2] {
        let mut best = ([f64::NAN; 2], f64::INFINITY);
        for q in self.shifts(uv, u_period) {
            let (p, d) = match self {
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
