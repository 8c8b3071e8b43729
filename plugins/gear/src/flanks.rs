//! The teeth of the nominal model (which face is which tooth's which flank, tip or root)
//! and the angular positions of the as-built flanks on the pitch circle.
//!
//! # Identifying faces
//! Each face of feature "gear profile" is classified from its nominal geometry: the
//! centroid of its tessellation triangles' vertices, projected onto the exact face, gives a
//! foot point (radius r, angle φ about the model's axis) and the outward normal N.
//! * **root**: N is radial (N·e_r > 0.9) and r is within 2 µm of the root radius;
//! * **flank**: |N·e_θ| > 0.5 — an involute's normal makes the local pressure angle
//!   (≤ 25° here) with the tangential direction, so |N·e_θ| ≥ cos 25° on every flank. The
//!   side is the sign: a **right** flank (the clockwise side of its tooth, the tooth
//!   lying counter-clockwise of it) faces −e_θ, a **left** flank +e_θ.
//!
//! The tooth centre a flank belongs to is `φ ± ψ(r)` (right: +, left: −) with the
//! involute half tooth angle `ψ(r) = s/(2r_p) + inv α − inv α_r` of the nominals; the
//! phase of tooth 0 is the circular mean of `z·centre` over all flank faces divided by z,
//! which lies in (−τ/2, τ/2] (τ = 2π/z): **tooth 0 is the tooth whose centre line is
//! nearest the +x axis, numbers increase counter-clockwise** (the convention of
//! `GearParams::tooth_centre_angle` and `GearParams::shifted_tooth` in mesometry-cad).
//! (Tips and roots are selected by position, see the crate docs.)
//!
//! # Flank position on the pitch circle
//! For each flank, the scan points assigned to its faces whose foot point has
//! |r − r_p| < band (all heights, away from the top and bottom) are used. Each point's angle θᵢ is compared with the angle the *nominal* face
//! has at the point's own radius and height, from the tangent plane at its foot point
//! (exact for the planar involute facets): Δᵢ = θᵢ − θ_nom(rᵢ, hᵢ). A least-squares fit
//! Δ = a + b(r_f − r_p) + c·h_f (r_f, h_f: radius and height of the point's foot point,
//! h from mid-height; the points are those whose foot point lies within the band) gives
//! the displacement at the pitch circle and mid-height, and the as-built flank angle is θ_nom(r_p, 0) + a, with
//! θ_nom(r_p, 0) the exact crossing of the nominal face with that circle. Transporting
//! each point along the nominal flank shape, rather than fitting θ(r) directly, makes the
//! estimate exact for the faceted involute (a straight-line fit of θ(r) across facet
//! kinks is biased by up to the facets' 0.005 µm sagitta, the same on every flank — a
//! bias in the tooth thickness that no averaging removes). A rigid rotation of a tooth
//! moves every Δᵢ by the same angle, so a shifted tooth is measured exactly too.
use crate::frame::PartFrame;
use mesometry_core::analysis::AnalysisContext;
use mesometry_core::{Model, Point3, Surface, Vector3};
use nalgebra::{Matrix3, Vector3 as V3};
use std::f64::consts::{PI, TAU};

/// Which flank of a tooth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// The clockwise flank of the tooth (the tooth lies counter-clockwise of it).
    Right,
    /// The counter-clockwise flank.
    Left,
}

impl Side {
    /// Both sides, in the order of the per-side arrays ([`Side::index`]).
    pub const BOTH: [Side; 2] = [Side::Right, Side::Left];

    /// Index of the side in per-side arrays: right 0, left 1.
    pub fn index(self) -> usize {
        match self {
            Side::Right => 0,
            Side::Left => 1,
        }
    }

    /// `right` / `left`.
    pub fn name(self) -> &'static str {
        match self {
            Side::Right => "right",
            Side::Left => "left",
        }
    }
}

/// Wraps an angle into (−π, π].
pub(crate) fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}

/// Nominal involute gear parameters (from the "gear profile" nominals).
#[derive(Debug, Clone, Copy)]
pub(crate) struct GearNominals {
    pub teeth: usize,
    pub pitch_radius: f64,
    pub base_radius: f64,
    pub root_radius: f64,
    pub pressure_angle: f64,
    pub tooth_thickness: f64,
}

impl GearNominals {
    pub fn tau(&self) -> f64 {
        TAU / self.teeth as f64
    }

    /// Half the angular tooth thickness at radius r (radial below the base circle).
    pub fn half_tooth_angle(&self, r: f64) -> f64 {
        let inv = |a: f64| a.tan() - a;
        let r = r.max(self.base_radius);
        let ar = (self.base_radius / r).clamp(-1.0, 1.0).acos();
        self.tooth_thickness / (2.0 * self.pitch_radius) + inv(self.pressure_angle) - inv(ar)
    }
}

/// The nominal model's frame: centre and axis used to classify faces.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NominalFrame {
    pub centre: Point3,
    pub e1: Vector3,
    pub e2: Vector3,
}

impl NominalFrame {
    fn polar(&self, p: &Point3) -> (f64, f64, Vector3, Vector3) {
        let d = p - self.centre;
        let (x, y) = (d.dot(&self.e1), d.dot(&self.e2));
        let th = y.atan2(x);
        let (s, c) = th.sin_cos();
        (
            x.hypot(y),
            th,
            self.e1 * c + self.e2 * s,
            self.e2 * c - self.e1 * s,
        )
    }
}

/// The faces of each tooth.
#[derive(Debug, Clone)]
pub(crate) struct NominalTeeth {
    /// Centre angle of tooth 0 (rad, nominal frame), in (−τ/2, τ/2].
    pub phase0: f64,
    /// Faces of each flank: `flanks[side][tooth]`.
    pub flanks: [Vec<Vec<usize>>; 2],
    /// Faces of "gear profile" that are neither (radial flank extensions below the base
    /// circle, …).
    pub unclassified: usize,
}

/// Mean of the tessellation vertices of every face (a point inside each face).
pub(crate) fn face_centroids(model: &Model) -> Vec<Option<Point3>> {
    let mut sum = vec![(Vector3::zeros(), 0usize); model.faces.len()];
    for (t, tri) in model.mesh.triangles.iter().enumerate() {
        let f = model.mesh.face_ids[t] as usize;
        if f < sum.len() {
            for &v in tri {
                sum[f].0 += model.mesh.vertices[v as usize].coords;
                sum[f].1 += 1;
            }
        }
    }
    sum.into_iter()
        .map(|(s, n)| (n > 0).then(|| Point3::from(s / n as f64)))
        .collect()
}

/// Classifies the "gear profile" faces: flanks by tooth and side (roots are recognised and
/// left out).
pub(crate) fn nominal_teeth(
    model: &Model,
    centroids: &[Option<Point3>],
    frame: &NominalFrame,
    g: &GearNominals,
    profile_faces: &[usize],
) -> NominalTeeth {
    let z = g.teeth;
    let tau = g.tau();
    let mut flank_faces: Vec<(usize, Side, f64)> = Vec::new();
    let mut unclassified = 0;
    for &f in profile_faces {
        let Some(c) = centroids[f] else { continue };
        let pr = model.faces[f].project(&c);
        let (r, phi, er, et) = frame.polar(&pr.foot_point);
        let (nr, nt) = (pr.normal.dot(&er), pr.normal.dot(&et));
        if nr > 0.9 && (r - g.root_radius).abs() < 2.0 {
            // A root facet: measured by position with the root circle.
        } else if nt.abs() > 0.5 {
            let side = if nt < 0.0 { Side::Right } else { Side::Left };
            let psi = g.half_tooth_angle(r);
            let centre = if side == Side::Right {
                phi + psi
            } else {
                phi - psi
            };
            flank_faces.push((f, side, centre));
        } else {
            unclassified += 1;
        }
    }
    // Circular mean of z·centre: the common phase of all teeth.
    let (s, c) = flank_faces.iter().fold((0.0, 0.0), |(s, c), &(_, _, a)| {
        let (sa, ca) = (z as f64 * a).sin_cos();
        (s + sa, c + ca)
    });
    let phase0 = if flank_faces.is_empty() {
        0.0
    } else {
        s.atan2(c) / z as f64
    };
    let number = |a: f64| ((wrap(a - phase0) / tau).round() as i64).rem_euclid(z as i64) as usize;
    let mut flanks = [vec![Vec::new(); z], vec![Vec::new(); z]];
    for &(f, side, centre) in &flank_faces {
        flanks[side.index()][number(centre)].push(f);
    }
    NominalTeeth {
        phase0,
        flanks,
        unclassified,
    }
}

/// The angle θ at which the plane through `foot` with normal `normal` meets the circle of
/// radius r at height h (part frame), nearest `reference`.
fn plane_circle(
    frame: &PartFrame,
    foot: &Point3,
    normal: &Vector3,
    r: f64,
    h: f64,
    reference: f64,
) -> Option<f64> {
    let (nx, ny, nz) = (
        normal.dot(&frame.e1),
        normal.dot(&frame.e2),
        normal.dot(&frame.axis),
    );
    let d = normal.dot(&(foot - frame.centre));
    let rho = nx.hypot(ny);
    if rho < 1e-9 || r <= 0.0 {
        return None;
    }
    let q = (d - nz * h) / (rho * r);
    if !(-1.0..=1.0).contains(&q) {
        return None;
    }
    let (phi, w) = (ny.atan2(nx), q.acos());
    let (a, b) = (phi + w, phi - w);
    Some(if wrap(a - reference).abs() <= wrap(b - reference).abs() {
        reference + wrap(a - reference)
    } else {
        reference + wrap(b - reference)
    })
}

/// Where the nominal flank (its faces) crosses the circle r at mid-height, near `expected`.
pub(crate) fn nominal_crossing(
    model: &Model,
    faces: &[usize],
    frame: &PartFrame,
    r: f64,
    expected: f64,
) -> Option<f64> {
    let mut best: Option<(f64, f64)> = None; // (uv distance outside the trim, angle)
    for &f in faces {
        let face = &model.faces[f];
        let mut th = expected;
        let mut ok = true;
        // Tangent-plane iteration: exact after one step on a plane, quadratic otherwise.
        for _ in 0..4 {
            let q = frame.centre + (frame.e1 * th.cos() + frame.e2 * th.sin()) * r;
            let pr = face.project(&q);
            match plane_circle(frame, &pr.foot_point, &pr.normal, r, 0.0, th) {
                Some(t) => th = t,
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok || wrap(th - expected).abs() > PI / 4.0 {
            continue;
        }
        let q = frame.centre + (frame.e1 * th.cos() + frame.e2 * th.sin()) * r;
        let pr = face.project(&q);
        let outside = if face.contains_uv(pr.uv) {
            0.0
        } else {
            let b = face.trim.nearest_boundary(pr.uv, face.surface.u_period());
            (b[0] - pr.uv[0]).hypot(b[1] - pr.uv[1])
        };
        if best.is_none_or(|(d, _)| outside < d) {
            best = Some((outside, th));
        }
    }
    best.map(|(_, t)| t)
}

/// The measured position of one flank on the pitch circle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FlankPosition {
    /// As-built angle (rad, part frame, counter-clockwise from e1) at the pitch radius and
    /// mid-height.
    pub angle: f64,
    /// Its standard uncertainty (rad) from the fit's residual scatter.
    pub sigma: f64,
    /// Nominal angle at the same place.
    pub nominal_angle: f64,
    /// Scan points used.
    pub points: usize,
}

/// Minimum points in the pitch band for a flank position: 3 parameters and a scatter.
pub(crate) const MIN_FLANK_POINTS: usize = 8;

/// Measures one flank from the points of its faces (see the module docs); `keep` says
/// which points are away from the competing top and bottom.
#[allow(clippy::too_many_arguments)]
pub(crate) fn measure_flank(
    ctx: &AnalysisContext,
    face_points: &[Vec<u32>],
    faces: &[usize],
    frame: &PartFrame,
    r_p: f64,
    band: f64,
    nominal_angle: f64,
    keep: &dyn Fn(&Point3) -> bool,
) -> Option<FlankPosition> {
    let mut rows: Vec<[f64; 3]> = Vec::new(); // (r − r_p, h, Δ)
    let model = ctx.model;
    // The nominal flank's angle at (r, h), from face `f`: tangent-plane steps from the
    // face's foot point of `p` (exact on a plane after one), and whether the solution lies
    // inside the face.
    let on_face = |f: usize, p: &Point3, r: f64, h: f64, th: f64| -> Option<(f64, bool)> {
        let face = &model.faces[f];
        let mut pr = face.project(p);
        let mut t = th;
        for _ in 0..2 {
            t = plane_circle(frame, &pr.foot_point, &pr.normal, r, h, t)?;
            let q = frame.centre + (frame.e1 * t.cos() + frame.e2 * t.sin()) * r + frame.axis * h;
            pr = face.project(&q);
        }
        Some((t, face.contains_uv(pr.uv)))
    };
    for &f in faces {
        for &i in &face_points[f] {
            let i = i as usize;
            let p = &ctx.points[i];
            let Some(c) = &ctx.correspondences[i] else {
                continue;
            };
            // Selected by the foot point's radius: it does not move with the noise along
            // the normal, so the selection does not bias the kept points' deviations.
            let (r_foot, _, h_foot) = frame.polar(&c.foot_point);
            if (r_foot - r_p).abs() >= band || !keep(p) {
                continue;
            }
            let (r, th, h) = frame.polar(p);
            let th = nominal_angle + wrap(th - nominal_angle);
            // The point's own face first; if the nominal flank at the point's radius lies
            // on a neighbouring facet (the point is displaced past a facet vertex), that
            // facet's plane is the right one — an extended plane would be off by the kink.
            let Some((mut tn, inside)) = on_face(f, p, r, h, th) else {
                continue;
            };
            if !inside {
                if let Some(t) = faces
                    .iter()
                    .filter(|&&g| g != f)
                    .find_map(|&g| on_face(g, p, r, h, th).filter(|x| x.1))
                {
                    tn = t.0;
                }
            }
            // Regressors from the foot point too: the point's own radius carries the noise
            // (its radial part ε·sin α), which is correlated with the noise of Δ (ε/(r cos α))
            // and would bias the slope and, through an off-centre band, the intercept.
            rows.push([r_foot - r_p, h_foot, th - tn]);
        }
    }
    let n = rows.len();
    if n < MIN_FLANK_POINTS {
        return None;
    }
    let mut a = Matrix3::zeros();
    let mut b = V3::zeros();
    for &[x, h, y] in &rows {
        let v = V3::new(1.0, x, h);
        a += v * v.transpose();
        b += v * y;
    }
    let inv = a.try_inverse()?;
    let beta = inv * b;
    let ss: f64 = rows
        .iter()
        .map(|&[x, h, y]| (y - beta[0] - beta[1] * x - beta[2] * h).powi(2))
        .sum();
    let var = ss / (n - 3) as f64;
    let sigma = (var * inv[(0, 0)]).sqrt();
    (beta[0].is_finite() && sigma.is_finite()).then_some(FlankPosition {
        angle: nominal_angle + beta[0],
        sigma,
        nominal_angle,
        points: n,
    })
}
