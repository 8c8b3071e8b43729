//! Closed-form verification of the analytic primitives (plane, cylinder, cone, sphere,
//! torus): projection, parametric evaluation and constructors.
//!
//! Every check compares the library against a truth computed here independently of the
//! projection code: the implicit equation of each surface, a closed-form distance, the
//! documented parametrisation written out again, a dense brute-force parametric search,
//! and finite differences. Surfaces are placed with random rotations and origins through
//! this file's own rotation matrices ([`common::Frame`]), not through `Placement`'s
//! transforms.
//!
//! Tolerances. Coordinates have magnitude `S = |origin| + extent` (up to ≈ 7000 µm here).
//! Every compared quantity passes through at most ~20 rounded operations on values of
//! magnitude ≤ S (global→local transform, a hypot/atan2/sin/cos or two, local→global),
//! each contributing at most ε·S, so the budget is `GEOM_OPS = 20` operations with a
//! headroom factor `HEADROOM = 4` for the constants the forward-error bound omits:
//! 80 ε S ≈ 1.8e-14·S (≈ 1e-10 µm). Unit vectors get the same budget with S = 1 scaled by
//! S / (distance to the axis) where a direction is computed from coordinates of that size.
//! The brute-force and finite-difference tolerances are derived where they are used.
mod common;

use common::{assert_close, assert_finite, log_uniform, rng, rounding_tol, uniform, Frame, Worst, EPS};
use mesometry_core::{
    Cone, CoreError, Cylinder, Placement, Plane, Point3, Projection, Sphere, Surface, SurfaceGeometry, Torus, Vector3,
};
use proptest::prelude::*;
use rand::Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// Rounded operations budgeted for a geometric quantity (see the module docs).
const GEOM_OPS: f64 = 20.0;
/// Headroom over the first-order forward-error bound.
const HEADROOM: f64 = 4.0;
/// Random surfaces per primitive, and query points per surface: 50 × 200 = 10⁴ points.
const SURFACES: usize = 50;
const POINTS_PER_SURFACE: usize = 200;
/// Coarse brute-force grid (per parameter) and refinement starts.
const GRID: usize = 64;
const STARTS: usize = 3;
/// The pattern search stops when its step is this fraction of a grid cell.
const FINAL_STEP: f64 = 1.0 / (1u64 << 40) as f64;

/// The primitive under test, in its local frame (axis = local z).
#[derive(Debug, Clone, Copy)]
enum Shape {
    /// The plane z = 0; query box half-width `half`.
    Plane { half: f64 },
    Cylinder { r: f64 },
    /// Box centred on the apex or on the reference circle.
    Cone { r0: f64, alpha: f64, around_apex: bool },
    Sphere { r: f64 },
    Torus { big: f64, small: f64 },
}

/// A placed primitive: its closed forms (this file's) and the library surface.
#[derive(Debug, Clone)]
struct Case {
    name: &'static str,
    shape: Shape,
    frame: Frame,
    geom: SurfaceGeometry,
}

impl Case {
    fn new(name: &'static str, shape: Shape, frame: Frame) -> Self {
        let pl = frame.placement();
        let geom: SurfaceGeometry = match shape {
            Shape::Plane { .. } => Plane::from_placement(pl).into(),
            Shape::Cylinder { r } => Cylinder::try_new(pl, r).unwrap().into(),
            Shape::Cone { r0, alpha, .. } => Cone::try_new(pl, r0, alpha).unwrap().into(),
            Shape::Sphere { r } => Sphere::try_new(pl, r).unwrap().into(),
            Shape::Torus { big, small } => Torus::try_new(pl, big, small).unwrap().into(),
        };
        Case { name, shape, frame, geom }
    }

    /// A random instance of the primitive `name` ("cone+" / "cone−" fix the angle's sign).
    fn random(name: &'static str, rng: &mut impl Rng) -> Self {
        let shape = match name {
            "plane" => Shape::Plane { half: log_uniform(rng, 10.0, 1000.0) },
            "cylinder" => Shape::Cylinder { r: log_uniform(rng, 10.0, 1000.0) },
            "cone+" | "cone-" => {
                let sign = if name == "cone+" { 1.0 } else { -1.0 };
                // Drafts from 0.3° up to 83°; one cone in ten has its apex at the origin.
                let r0 = if rng.random::<f64>() < 0.1 { 0.0 } else { log_uniform(rng, 10.0, 500.0) };
                let alpha = sign * log_uniform(rng, 0.005, 1.45);
                Shape::Cone { r0, alpha, around_apex: rng.random::<bool>() }
            }
            "sphere" => Shape::Sphere { r: log_uniform(rng, 10.0, 1000.0) },
            "torus" => {
                let big = log_uniform(rng, 20.0, 1000.0);
                Shape::Torus { big, small: big * uniform(rng, 0.05, 0.9) }
            }
            _ => unreachable!("unknown primitive {name}"),
        };
        Case::new(name, shape, Frame::random(rng, 2000.0))
    }

    /// (sin α, cos α, apex height) of a cone.
    fn cone_consts(r0: f64, alpha: f64) -> (f64, f64, f64) {
        let (sa, ca) = alpha.sin_cos();
        (sa, ca, -r0 * ca / sa)
    }

    /// The documented parametrisation S(u, v), local coordinates, written out afresh.
    fn local_point(&self, u: f64, v: f64) -> Vector3 {
        let (su, cu) = u.sin_cos();
        match self.shape {
            Shape::Plane { .. } => Vector3::new(u, v, 0.0),
            Shape::Cylinder { r } => Vector3::new(r * cu, r * su, v),
            Shape::Cone { r0, alpha, .. } => {
                let (sa, ca) = alpha.sin_cos();
                let rv = r0 + v * sa;
                Vector3::new(rv * cu, rv * su, v * ca)
            }
            Shape::Sphere { r } => {
                let (sv, cv) = v.sin_cos();
                Vector3::new(r * cv * cu, r * cv * su, r * sv)
            }
            Shape::Torus { big, small } => {
                let (sv, cv) = v.sin_cos();
                let w = big + small * cv;
                Vector3::new(w * cu, w * su, small * sv)
            }
        }
    }

    /// The outward unit normal at (u, v) in local coordinates, from the geometry (away
    /// from the axis / centre / core circle, +z for the plane); `None` at the apex.
    fn local_normal(&self, u: f64, v: f64) -> Option<Vector3> {
        let (su, cu) = u.sin_cos();
        match self.shape {
            Shape::Plane { .. } => Some(Vector3::z()),
            Shape::Cylinder { .. } => Some(Vector3::new(cu, su, 0.0)),
            Shape::Cone { r0, alpha, .. } => {
                let (sa, ca) = alpha.sin_cos();
                // Perpendicular to the generator (sin α, cos α) in the meridian plane.
                (r0 + v * sa > 0.0).then(|| Vector3::new(ca * cu, ca * su, -sa))
            }
            Shape::Sphere { .. } => {
                let (sv, cv) = v.sin_cos();
                Some(Vector3::new(cv * cu, cv * su, sv))
            }
            Shape::Torus { .. } => {
                let (sv, cv) = v.sin_cos();
                Some(Vector3::new(cv * cu, cv * su, sv))
            }
        }
    }

    /// Implicit function in length units: zero exactly on the surface, negative inside
    /// (towards the axis / centre / core, below the plane), positive outside.
    fn implicit(&self, l: &Vector3) -> f64 {
        let rho = l.x.hypot(l.y);
        match self.shape {
            Shape::Plane { .. } => l.z,
            Shape::Cylinder { r } => rho - r,
            // ρ cos α − (r₀ cos α + z sin α) = cos α (ρ − (r₀ + z tan α)). It vanishes on
            // the nappe only: on the other nappe ρ = −(r₀ + z tan α) > 0 and it is −2ρ cos α.
            // Beyond the apex r₀ + z tan α < 0, so it is positive: outside.
            Shape::Cone { r0, alpha, .. } => {
                let (sa, ca) = alpha.sin_cos();
                rho * ca - (r0 * ca + l.z * sa)
            }
            Shape::Sphere { r } => l.norm() - r,
            Shape::Torus { big, small } => (rho - big).hypot(l.z) - small,
        }
    }

    /// Exact distance from local point `l` to the surface, in closed form.
    fn closed_form_distance(&self, l: &Vector3) -> f64 {
        let rho = l.x.hypot(l.y);
        match self.shape {
            Shape::Cone { r0, alpha, .. } => {
                // Meridian half-plane: distance from (ρ, z) to the half-line leaving the apex
                // A = (0, z_A) along d = (|sin α|, sign α · cos α), written from the apex
                // (unlike the library, which works from the reference circle).
                let (sa, ca, za) = Self::cone_consts(r0, alpha);
                let d = (sa.abs(), sa.signum() * ca);
                let q = (rho, l.z - za);
                let t = q.0 * d.0 + q.1 * d.1;
                if t <= 0.0 {
                    q.0.hypot(q.1)
                } else {
                    (q.0 * d.1 - q.1 * d.0).abs()
                }
            }
            _ => self.implicit(l).abs(),
        }
    }

    /// Half-extents of the local query box and its centre's z.
    fn query_box(&self) -> (Vector3, f64) {
        match self.shape {
            Shape::Plane { half } => (Vector3::new(half, half, half), 0.0),
            Shape::Cylinder { r } => (Vector3::new(2.5 * r, 2.5 * r, 2.0 * r), 0.0),
            Shape::Cone { r0, alpha, around_apex } => {
                let (_, _, za) = Self::cone_consts(r0, alpha);
                let zc = if around_apex { za } else { 0.0 };
                let h = 1.5 * r0.max(50.0);
                let t = alpha.tan();
                let rmax = [zc - h, zc + h].iter().map(|z| (r0 + z * t).max(0.0)).fold(0.0, f64::max);
                let w = 1.3 * rmax + 0.5 * h;
                (Vector3::new(w, w, h), zc)
            }
            Shape::Sphere { r } => (Vector3::new(2.0 * r, 2.0 * r, 2.0 * r), 0.0),
            Shape::Torus { big, small } => {
                let w = big + 2.0 * small;
                (Vector3::new(w, w, 2.0 * small), 0.0)
            }
        }
    }

    /// Largest |local coordinate vector| in the query box.
    fn extent(&self) -> f64 {
        let (h, zc) = self.query_box();
        (h + Vector3::new(0.0, 0.0, zc.abs())).norm()
    }

    /// Magnitude S of the global coordinates involved (rounding-error scale).
    fn scale(&self) -> f64 {
        self.frame.origin.coords.norm() + self.extent()
    }

    /// Parameter domain searched by brute force, and which parameters are periodic. It
    /// contains the foot point of every point of the query box.
    fn domain(&self) -> ([[f64; 2]; 2], [bool; 2]) {
        let ang = [-PI, PI];
        match self.shape {
            // Feet of box points have |x|, |y| ≤ half.
            Shape::Plane { half } => ([[-1.2 * half, 1.2 * half], [-1.2 * half, 1.2 * half]], [false, false]),
            // Feet keep the point's z.
            Shape::Cylinder { r } => ([ang, [-2.2 * r, 2.2 * r]], [true, false]),
            Shape::Cone { r0, alpha, .. } => {
                // The foot lies on the half-line from the apex no farther from the apex than
                // the point (projection onto a half-line from its end shortens distances),
                // so |v − v_A| ≤ max |p − apex| over the box.
                let (sa, _, za) = Self::cone_consts(r0, alpha);
                let (h, zc) = self.query_box();
                let far = (2.0 * h.x * h.x + ((zc - za).abs() + h.z).powi(2)).sqrt() * 1.01;
                let va = -r0 / sa;
                let v = if sa > 0.0 { [va, va + far] } else { [va - far, va] };
                ([ang, v], [true, false])
            }
            Shape::Sphere { .. } => ([ang, [-FRAC_PI_2, FRAC_PI_2]], [true, false]),
            Shape::Torus { .. } => ([ang, ang], [true, true]),
        }
    }

    /// Largest |S_u| and |S_v| over the domain (for step → distance conversions).
    fn speeds(&self) -> [f64; 2] {
        let ([_, v], _) = self.domain();
        match self.shape {
            Shape::Plane { .. } => [1.0, 1.0],
            Shape::Cylinder { r } => [r, 1.0],
            Shape::Cone { r0, alpha, .. } => {
                let s = alpha.sin();
                [(r0 + v[0] * s).abs().max((r0 + v[1] * s).abs()), 1.0]
            }
            Shape::Sphere { r } => [r, r],
            Shape::Torus { big, small } => [big + small, small],
        }
    }

    /// A degenerate or special point (local): on the axis, the centre, the apex, the core
    /// circle — where the foot point is not unique or the surface is singular.
    fn special_point(&self, rng: &mut impl Rng) -> Vector3 {
        let (h, zc) = self.query_box();
        let z = zc + uniform(rng, -h.z, h.z);
        match self.shape {
            Shape::Plane { half } => Vector3::new(uniform(rng, -half, half), uniform(rng, -half, half), 0.0),
            Shape::Cylinder { .. } => Vector3::new(0.0, 0.0, z),
            Shape::Cone { r0, alpha, .. } => {
                let (_, _, za) = Self::cone_consts(r0, alpha);
                // The apex itself, or the axis on either side of it (inside / beyond).
                if rng.random::<f64>() < 0.2 {
                    Vector3::new(0.0, 0.0, za)
                } else {
                    Vector3::new(0.0, 0.0, za + uniform(rng, -h.z, h.z))
                }
            }
            Shape::Sphere { .. } => {
                if rng.random::<bool>() {
                    Vector3::zeros()
                } else {
                    Vector3::new(0.0, 0.0, z)
                }
            }
            Shape::Torus { big, .. } => {
                if rng.random::<bool>() {
                    Vector3::new(0.0, 0.0, z)
                } else {
                    let t = uniform(rng, -PI, PI);
                    Vector3::new(big * t.cos(), big * t.sin(), 0.0)
                }
            }
        }
    }

    /// Query points in local coordinates: 5 % special, 5 % on the surface, 5 % within
    /// 1e-6 of the extent of it, the rest uniform in the box (inside and outside).
    fn query_point(&self, i: usize, rng: &mut impl Rng) -> Vector3 {
        let (h, zc) = self.query_box();
        let ([du, dv], _) = self.domain();
        match i % 20 {
            0 => self.special_point(rng),
            1 | 2 => {
                let (u, v) = (uniform(rng, du[0], du[1]), uniform(rng, dv[0], dv[1]));
                let on = self.local_point(u, v);
                if i % 20 == 1 {
                    on
                } else {
                    on + common::random_unit_vector(rng) * (1e-6 * self.extent() * rng.random::<f64>())
                }
            }
            _ => Vector3::new(uniform(rng, -h.x, h.x), uniform(rng, -h.y, h.y), zc + uniform(rng, -h.z, h.z)),
        }
    }

    /// Whether a projection's foot is the cone apex (no surface normal there).
    fn foot_is_apex(&self, pr: &Projection) -> bool {
        match self.shape {
            Shape::Cone { r0, alpha, .. } => (r0 + pr.uv[1] * alpha.sin()).abs() <= 1e-12 * self.extent(),
            _ => false,
        }
    }
}

/// Dense brute-force search of the surface for the nearest point: a coarse parametric grid
/// (shared by all query points of one surface) and a compass pattern search from the best
/// few grid samples. Returns the smallest distance of any sampled surface point.
struct Brute<'a> {
    case: &'a Case,
    grid: Vec<(f64, f64, Vector3)>,
    dom: [[f64; 2]; 2],
    periodic: [bool; 2],
    cell: [f64; 2],
}

impl<'a> Brute<'a> {
    fn new(case: &'a Case) -> Self {
        let (dom, periodic) = case.domain();
        let cell = [(dom[0][1] - dom[0][0]) / GRID as f64, (dom[1][1] - dom[1][0]) / GRID as f64];
        // Cell-centred samples: none on a parametric singularity at the domain's edge
        // (cone apex, sphere poles), where all u give one point and the tie would start
        // the search at an arbitrary u from which the flat u direction cannot be left.
        let mut grid = Vec::with_capacity(GRID * GRID);
        for i in 0..GRID {
            for j in 0..GRID {
                let (u, v) = (dom[0][0] + (i as f64 + 0.5) * cell[0], dom[1][0] + (j as f64 + 0.5) * cell[1]);
                grid.push((u, v, case.local_point(u, v)));
            }
        }
        Brute { case, grid, dom, periodic, cell }
    }

    fn clamp(&self, k: usize, x: f64) -> f64 {
        if self.periodic[k] {
            x
        } else {
            x.clamp(self.dom[k][0], self.dom[k][1])
        }
    }

    /// Smallest sampled distance from local point `l`.
    fn min_distance(&self, l: &Vector3) -> f64 {
        let d2 = |u: f64, v: f64| (self.case.local_point(u, v) - l).norm_squared();
        let mut best = [(f64::INFINITY, 0.0, 0.0); STARTS];
        for &(u, v, q) in &self.grid {
            let f = (q - l).norm_squared();
            if f < best[STARTS - 1].0 {
                best[STARTS - 1] = (f, u, v);
                best.sort_by(|a, b| a.0.total_cmp(&b.0));
            }
        }
        let mut overall = best[0].0;
        for &(f0, u0, v0) in &best {
            let (mut f, mut u, mut v) = (f0, u0, v0);
            let mut step = 1.0;
            let mut iters = 0;
            while step > FINAL_STEP && iters < 4000 {
                iters += 1;
                let mut moved = false;
                for (a, b) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0)] {
                    let uu = self.clamp(0, u + a * step * self.cell[0]);
                    let vv = self.clamp(1, v + b * step * self.cell[1]);
                    let ff = d2(uu, vv);
                    if ff < f {
                        (f, u, v, moved) = (ff, uu, vv, true);
                    }
                }
                if !moved {
                    step *= 0.5;
                }
            }
            overall = overall.min(f);
        }
        overall.sqrt()
    }

    /// How far (in distance) the refined search may stay above the true minimum: the
    /// final step in arc length, doubled.
    fn resolution(&self) -> f64 {
        let s = self.case.speeds();
        2.0 * FINAL_STEP * (s[0] * self.cell[0]).hypot(s[1] * self.cell[1])
    }
}

/// Worst errors of one primitive.
struct Report {
    implicit: Worst,
    parallel: Worst,
    distance: Worst,
    closed_form: Worst,
    brute_above: Worst,
    brute_below: Worst,
    eval_point: Worst,
    eval_normal: Worst,
    inside: usize,
    outside: usize,
    /// Points whose foot is the cone apex (beyond the apex).
    apex_feet: usize,
    /// Degenerate points (axis, centre, core circle) strictly inside the surface.
    special_inside: usize,
}

/// Tests 1–4 and 6 for one primitive: 10⁴ points on 50 random placements.
fn check_projection(name: &'static str, seed: u64) {
    let mut rng = rng(seed);
    let mut rep = Report {
        implicit: Worst::new("|F(foot)| / S"),
        parallel: Worst::new("|(p−foot)×n| / S"),
        distance: Worst::new("||sd| − |p−foot|| / S"),
        closed_form: Worst::new("||sd| − closed form| / S"),
        brute_above: Worst::new("(d − brute force) / S"),
        brute_below: Worst::new("(brute force − d) / resolution"),
        eval_point: Worst::new("|eval(uv) − foot| / S"),
        eval_normal: Worst::new("|normal_at(uv) − n|"),
        inside: 0,
        outside: 0,
        apex_feet: 0,
        special_inside: 0,
    };
    for s in 0..SURFACES {
        let case = Case::random(name, &mut rng);
        let brute = Brute::new(&case);
        let scale = case.scale();
        let tol = rounding_tol(scale, GEOM_OPS, HEADROOM);
        for i in 0..POINTS_PER_SURFACE {
            let l = case.query_point(i, &mut rng);
            let p = case.frame.to_global(&l);
            let pr = case.geom.project(&p);
            let at = || format!("surface {s} {:?}, local point {:?}", case.shape, l.as_slice());
            let n = &pr.normal;
            assert_finite(
                &[pr.foot_point.x, pr.foot_point.y, pr.foot_point.z, n.x, n.y, n.z, pr.uv[0], pr.uv[1], pr.signed_distance],
                &format!("{name} projection at {}", at()),
            );
            assert_close(n.norm(), 1.0, rounding_tol(1.0, GEOM_OPS, HEADROOM), "|normal|");
            let lf = case.frame.to_local(&pr.foot_point);
            let diff = p - pr.foot_point;
            let dist = diff.norm();

            // 1. The foot point satisfies the implicit equation.
            let fi = case.implicit(&lf).abs();
            rep.implicit.update(fi / scale, at);
            assert!(fi <= tol, "{name}: foot off the surface by {fi:e} > {tol:e} at {}", at());

            // 2. p − foot ∥ n, |sd| = |p − foot|, sd = (p − foot)·n, sign from the implicit test.
            let par = diff.cross(n).norm();
            rep.parallel.update(par / scale, at);
            assert!(par <= tol, "{name}: (p−foot)×n = {par:e} > {tol:e} at {}", at());
            let dd = (pr.signed_distance.abs() - dist).abs();
            rep.distance.update(dd / scale, at);
            assert!(dd <= tol, "{name}: |sd| − |p−foot| = {dd:e} at {}", at());
            assert_close(pr.signed_distance, diff.dot(n), tol, "signed distance = (p − foot)·n");
            let fp = case.implicit(&l);
            if fp.abs() > tol {
                assert_eq!(pr.signed_distance > 0.0, fp > 0.0, "{name}: inside/outside sign at {}", at());
                if fp > 0.0 {
                    rep.outside += 1;
                } else {
                    rep.inside += 1;
                    if i % 20 == 0 {
                        rep.special_inside += 1;
                    }
                }
            }
            let cf = (pr.signed_distance.abs() - case.closed_form_distance(&l)).abs();
            rep.closed_form.update(cf / scale, at);
            assert!(cf <= tol, "{name}: distance differs from closed form by {cf:e} at {}", at());

            // 3. Global minimality against brute force. Every sample is a surface point, so
            // its distance is ≥ the true one ≥ 0: the reported distance may exceed the
            // sampled minimum only by rounding (tol). Conversely the refined search ends
            // within `resolution` of the minimum it was started near; staying above by more
            // would mean the grid missed the basin, i.e. the check lacked power.
            let bf = brute.min_distance(&l);
            let d = pr.signed_distance.abs();
            rep.brute_above.update((d - bf) / scale, at);
            assert!(d <= bf + tol, "{name}: not the global foot: d = {d}, brute force {bf} at {}", at());
            let res = brute.resolution() + tol;
            rep.brute_below.update((bf - d) / res, at);
            assert!(bf - d <= res, "{name}: brute force {bf} above d = {d} by more than {res:e} at {}", at());

            // 4. eval(uv) reproduces the foot point and normal; so does the documented
            // parametrisation written out here.
            let ev = case.geom.eval(pr.uv[0], pr.uv[1]);
            let ep = (ev.point - pr.foot_point).norm().max((case.frame.to_global(&case.local_point(pr.uv[0], pr.uv[1])) - pr.foot_point).norm());
            rep.eval_point.update(ep / scale, at);
            assert!(ep <= tol, "{name}: eval(uv) misses the foot by {ep:e} at {}", at());
            if case.foot_is_apex(&pr) {
                rep.apex_feet += 1;
                // Documented: at the apex the normal is the distance gradient (p − apex)/|p − apex|.
                if dist > tol {
                    common::assert_close_vec(n, &(diff / dist), tol / dist, "apex normal = (p − apex)/|p − apex|");
                }
            } else {
                let na = case.geom.normal_at(pr.uv[0], pr.uv[1]).expect("regular point");
                let nl = case.frame.vec_to_global(&case.local_normal(pr.uv[0], pr.uv[1]).expect("regular point"));
                let en = (na - n).norm().max((nl - n).norm());
                rep.eval_normal.update(en, at);
                // Both normals are computed from the same (u, v) the projection derived from
                // its own normal (atan2 of its components, then sin/cos): a well-conditioned
                // round trip of unit vectors, so the budget has scale 1.
                let tn = rounding_tol(1.0, GEOM_OPS, HEADROOM);
                assert!(en <= tn, "{name}: normal_at(uv) differs from n by {en:e} > {tn:e} at {}", at());
            }
        }
    }
    assert!(rep.inside > 500 && rep.outside > 500, "{name}: inside {} / outside {}", rep.inside, rep.outside);
    if name.starts_with("cone") {
        assert!(rep.apex_feet > 100, "{name}: only {} points beyond the apex", rep.apex_feet);
    }
    if name != "plane" {
        assert!(rep.special_inside > 50, "{name}: only {} degenerate inside points", rep.special_inside);
    }
    eprintln!(
        "\n== {name}: {} points, {} inside, {} outside, {} degenerate inside (axis / centre / core circle), {} with the apex as foot",
        SURFACES * POINTS_PER_SURFACE,
        rep.inside,
        rep.outside,
        rep.special_inside,
        rep.apex_feet
    );
    for w in [&rep.implicit, &rep.parallel, &rep.distance, &rep.closed_form, &rep.brute_above, &rep.brute_below, &rep.eval_point, &rep.eval_normal] {
        eprintln!("   {w}");
    }
}

#[test]
fn plane_projection_matches_closed_form() {
    check_projection("plane", 1);
}

#[test]
fn cylinder_projection_matches_closed_form() {
    check_projection("cylinder", 2);
}

#[test]
fn cone_widening_projection_matches_closed_form() {
    check_projection("cone+", 3);
}

#[test]
fn cone_narrowing_projection_matches_closed_form() {
    check_projection("cone-", 4);
}

#[test]
fn sphere_projection_matches_closed_form() {
    check_projection("sphere", 5);
}

#[test]
fn torus_projection_matches_closed_form() {
    check_projection("torus", 6);
}

/// Largest |S(u, v) − origin| over the domain: 9 × 9 samples including the corners, where
/// |S| peaks for these primitives (constant on the sphere, largest at v = 0 on the
/// torus, convex in v on cylinder, cone and plane).
fn max_local_norm(case: &Case) -> f64 {
    let (dom, _) = case.domain();
    let mut m = 0.0f64;
    for i in 0..=8 {
        for j in 0..=8 {
            let u = dom[0][0] + (dom[0][1] - dom[0][0]) * i as f64 / 8.0;
            let v = dom[1][0] + (dom[1][1] - dom[1][0]) * j as f64 / 8.0;
            m = m.max(case.local_point(u, v).norm());
        }
    }
    m
}

/// Test 5 for one primitive: eval's derivatives against central differences.
///
/// A central difference with step h of a function f whose third derivative is bounded by
/// M₃ has truncation error ≤ h²M₃/6; evaluating f with absolute rounding error ≤ c·ε·F
/// (F its magnitude, c ≈ 8 for a few multiply-adds and a sin/cos) adds ≤ c·ε·F/h. Along
/// an angle parameter all derivatives of the trigonometric terms are bounded by the
/// radius of revolution / tube (`speeds`), so M₃ = that radius; along a length parameter
/// (plane u, v; cylinder and cone v) S, S_u and S_v are affine, so M₃ = 0. The step
/// 3e-5 rad (3e-5 × extent for lengths) is near the optimum (6cεF/M₃)^(1/3).
fn check_derivatives(name: &'static str, seed: u64) {
    let mut rng = rng(seed);
    let mut worst = Worst::new("|FD − analytic| / tol");
    for _ in 0..20 {
        let case = Case::random(name, &mut rng);
        let (dom, periodic) = case.domain();
        let speeds = case.speeds();
        let angle = match case.shape {
            Shape::Plane { .. } => [false, false],
            Shape::Sphere { .. } | Shape::Torus { .. } => [true, true],
            _ => [true, false],
        };
        debug_assert!(periodic[0] == angle[0]);
        let h = [0, 1].map(|k| if angle[k] { 3e-5 } else { 3e-5 * case.extent() });
        let m3 = [0, 1].map(|k| if angle[k] { speeds[k] } else { 0.0 });
        let f_point = case.frame.origin.coords.norm() + max_local_norm(&case);
        let f_deriv = speeds[0].max(speeds[1]);
        let tol = |k: usize, f: f64| HEADROOM * (h[k] * h[k] * m3[k] / 6.0 + 8.0 * EPS * f / h[k]);
        for _ in 0..200 {
            let (u, v) = (uniform(&mut rng, dom[0][0], dom[0][1]), uniform(&mut rng, dom[1][0], dom[1][1]));
            let e = case.geom.eval(u, v);
            let (eu_p, eu_m) = (case.geom.eval(u + h[0], v), case.geom.eval(u - h[0], v));
            let (ev_p, ev_m) = (case.geom.eval(u, v + h[1]), case.geom.eval(u, v - h[1]));
            let checks: [(&str, Vector3, Vector3, f64); 7] = [
                ("du", (eu_p.point - eu_m.point) / (2.0 * h[0]), e.du, tol(0, f_point)),
                ("dv", (ev_p.point - ev_m.point) / (2.0 * h[1]), e.dv, tol(1, f_point)),
                ("duu", (eu_p.du - eu_m.du) / (2.0 * h[0]), e.duu, tol(0, f_deriv)),
                ("duv = ∂v du", (ev_p.du - ev_m.du) / (2.0 * h[1]), e.duv, tol(1, f_deriv)),
                ("duv = ∂u dv", (eu_p.dv - eu_m.dv) / (2.0 * h[0]), e.duv, tol(0, f_deriv)),
                ("dvv", (ev_p.dv - ev_m.dv) / (2.0 * h[1]), e.dvv, tol(1, f_deriv)),
                // The point itself against the parametrisation written out here.
                ("point", case.frame.to_global(&case.local_point(u, v)).coords, e.point.coords, rounding_tol(f_point, GEOM_OPS, HEADROOM)),
            ];
            for (what, fd, an, t) in checks {
                let err = (fd - an).norm();
                worst.update(err / t, || format!("{what} at ({u}, {v}) of {:?}", case.shape));
                assert!(err <= t, "{name}: {what} at ({u}, {v}): FD {fd:?} vs {an:?}, error {err:e} > {t:e}");
            }
        }
    }
    eprintln!("== {name} derivatives: {worst}");
}

#[test]
fn derivatives_match_finite_differences() {
    for (i, name) in ["plane", "cylinder", "cone+", "cone-", "sphere", "torus"].into_iter().enumerate() {
        check_derivatives(name, 100 + i as u64);
    }
}

/// Axis-aligned frame with an exactly representable origin, so that local coordinates of
/// the test points are exact and the degenerate configurations are hit exactly.
fn exact_placement() -> (Placement, Point3) {
    let o = Point3::new(3.0, -5.0, 7.0);
    (Placement::try_new(o, Vector3::z(), Vector3::x()).unwrap(), o)
}

fn assert_projection(pr: &Projection, foot: Point3, normal: Vector3, uv: [f64; 2], sd: f64, what: &str) {
    let n = pr.normal;
    assert_finite(&[pr.foot_point.x, pr.foot_point.y, pr.foot_point.z, n.x, n.y, n.z, pr.uv[0], pr.uv[1], pr.signed_distance], what);
    // Values of magnitude ≤ 500 through a handful of operations.
    let tol = rounding_tol(500.0, GEOM_OPS, HEADROOM);
    common::assert_close_point(&pr.foot_point, &foot, tol, &format!("{what}: foot"));
    common::assert_close_vec(&pr.normal, &normal, rounding_tol(1.0, GEOM_OPS, HEADROOM), &format!("{what}: normal"));
    assert_close(pr.uv[0], uv[0], tol, &format!("{what}: u"));
    assert_close(pr.uv[1], uv[1], tol, &format!("{what}: v"));
    assert_close(pr.signed_distance, sd, tol, &format!("{what}: signed distance"));
}

/// Test 6: the documented choices where the foot point is not unique or the surface is
/// singular, hit exactly.
#[test]
fn degenerate_points_give_documented_choice() {
    let (pl, o) = exact_placement();
    let at = |x: f64, y: f64, z: f64| o + Vector3::new(x, y, z);

    // Cylinder axis: u = 0 (towards ref_direction), v = height, distance −r.
    let cyl = Cylinder::try_new(pl, 100.0).unwrap();
    assert_projection(&cyl.project(&at(0.0, 0.0, 12.0)), at(100.0, 0.0, 12.0), Vector3::x(), [0.0, 12.0], -100.0, "cylinder axis");

    // Sphere centre: (u, v) = (0, 0), distance −r; polar axis: u = 0, v = ±π/2.
    let sph = Sphere::try_new(pl, 50.0).unwrap();
    assert_projection(&sph.project(&o), at(50.0, 0.0, 0.0), Vector3::x(), [0.0, 0.0], -50.0, "sphere centre");
    assert_projection(&sph.project(&at(0.0, 0.0, 20.0)), at(0.0, 0.0, 50.0), Vector3::z(), [0.0, FRAC_PI_2], -30.0, "sphere north axis");
    assert_projection(&sph.project(&at(0.0, 0.0, -80.0)), at(0.0, 0.0, -50.0), -Vector3::z(), [0.0, -FRAC_PI_2], 30.0, "sphere south axis");

    // Cone: on the axis inside, the u = 0 generator at distance r(z)·cos α; beyond the apex
    // the apex, with normal (p − apex)/|p − apex|; at the apex distance 0 and the u = 0
    // generator's normal. Both signs of the angle, apex at the origin (r₀ = 0) so that the
    // apex is exactly representable.
    for alpha in [0.3f64, -0.3] {
        let (sa, ca) = alpha.sin_cos();
        let s = sa.signum();
        let cone = Cone::try_new(pl, 0.0, alpha).unwrap();
        let n0 = Vector3::new(ca, 0.0, -sa);
        // Inside, on the axis at height 100 into the nappe: v = 100·cos α along the generator.
        let pr = cone.project(&at(0.0, 0.0, 100.0 * s));
        let v = 100.0 * s * ca;
        assert_projection(&pr, at(v * sa, 0.0, v * ca), n0, [0.0, v], -100.0 * sa.abs(), "cone axis inside");
        let pr = cone.project(&at(0.0, 0.0, -40.0 * s));
        assert_projection(&pr, o, -Vector3::z() * s, [0.0, 0.0], 40.0, "cone axis beyond the apex");
        let pr = cone.project(&o);
        assert_projection(&pr, o, n0, [0.0, 0.0], 0.0, "cone apex");
        // Off the axis beyond the apex: still the apex, normal towards the point.
        let q = Vector3::new(3.0, 4.0, -40.0 * s);
        let pr = cone.project(&at(q.x, q.y, q.z));
        assert_projection(&pr, o, q / q.norm(), [4.0f64.atan2(3.0), 0.0], q.norm(), "cone beyond the apex");
    }
    // A cone with r₀ > 0: on the axis inside, distance r(z)·cos α, for both angle signs.
    for alpha in [0.2f64, -0.2] {
        let (sa, ca) = alpha.sin_cos();
        let cone = Cone::try_new(pl, 100.0, alpha).unwrap();
        let pr = cone.project(&o);
        let v = -100.0 * sa;
        assert_projection(&pr, at(100.0 + v * sa, 0.0, v * ca), Vector3::new(ca, 0.0, -sa), [0.0, v], -100.0 * ca, "cone r0 axis");
    }

    // Torus axis: u = 0; core circle: v = 0 (outermost), distance −r.
    let tor = Torus::try_new(pl, 200.0, 30.0).unwrap();
    let hyp = 200.0f64.hypot(40.0);
    let w = Vector3::new(-200.0, 0.0, 40.0) / hyp;
    let pr = tor.project(&at(0.0, 0.0, 40.0));
    assert_projection(&pr, at(200.0 + 30.0 * w.x, 0.0, 30.0 * w.z), w, [0.0, 40.0f64.atan2(-200.0)], hyp - 30.0, "torus axis");
    let pr = tor.project(&o);
    assert_projection(&pr, at(170.0, 0.0, 0.0), -Vector3::x(), [0.0, PI], 170.0, "torus centre");
    let pr = tor.project(&at(120.0, 160.0, 0.0));
    let e = Vector3::new(0.6, 0.8, 0.0);
    assert_projection(&pr, at(138.0, 184.0, 0.0), e, [0.8f64.atan2(0.6), 0.0], -30.0, "torus core circle");
}

/// A cone of zero half angle is the cylinder of its radius.
#[test]
fn zero_angle_cone_is_a_cylinder() {
    let mut rng = rng(7);
    for _ in 0..1000 {
        let frame = Frame::random(&mut rng, 1000.0);
        let r = log_uniform(&mut rng, 1.0, 1000.0);
        let cone = Cone::try_new(frame.placement(), r, 0.0).unwrap();
        let cyl = Cylinder::try_new(frame.placement(), r).unwrap();
        let p = frame.to_global(&common::random_in_cube(&mut rng, 3.0 * r));
        let (a, b) = (cone.project(&p), cyl.project(&p));
        let tol = rounding_tol(frame.origin.coords.norm() + 6.0 * r, GEOM_OPS, HEADROOM);
        common::assert_close_point(&a.foot_point, &b.foot_point, tol, "foot");
        assert_close(a.signed_distance, b.signed_distance, tol, "signed distance");
        common::assert_close_vec(&a.normal, &b.normal, rounding_tol(1.0, GEOM_OPS, HEADROOM), "normal");
    }
}

/// A random case for proptest: primitive, dimensions, frame and a point in its box.
fn arb_case_and_point() -> impl Strategy<Value = (Case, Vector3)> {
    let frame = (prop::array::uniform3(-2000.0..2000.0f64), 0.0..1.0f64, 0.0..1.0f64, 0.0..1.0f64)
        .prop_map(|(o, a, b, c)| Frame { rot: common::rotation_from_uniforms(a, b, c), origin: Point3::from(o) });
    let shape = prop_oneof![
        (10.0..1000.0f64).prop_map(|half| ("plane", Shape::Plane { half })),
        (10.0..1000.0f64).prop_map(|r| ("cylinder", Shape::Cylinder { r })),
        (0.0..500.0f64, 0.005..1.45f64, any::<bool>(), any::<bool>())
            .prop_map(|(r0, a, neg, around_apex)| ("cone", Shape::Cone { r0, alpha: if neg { -a } else { a }, around_apex })),
        (10.0..1000.0f64).prop_map(|r| ("sphere", Shape::Sphere { r })),
        (20.0..1000.0f64, 0.05..0.9f64).prop_map(|(big, k)| ("torus", Shape::Torus { big, small: big * k })),
    ];
    (shape, frame, prop::array::uniform3(-1.0..1.0f64)).prop_map(|((name, shape), frame, t)| {
        let case = Case::new(name, shape, frame);
        let (h, zc) = case.query_box();
        (case, Vector3::new(t[0] * h.x, t[1] * h.y, zc + t[2] * h.z))
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1024))]

    /// Test 7: projection is idempotent — the foot point projects onto itself at distance 0.
    #[test]
    fn projecting_the_foot_point_returns_it((case, l) in arb_case_and_point()) {
        let p = case.frame.to_global(&l);
        let first = case.geom.project(&p);
        let again = case.geom.project(&first.foot_point);
        let tol = rounding_tol(case.scale(), GEOM_OPS, HEADROOM);
        prop_assert!((again.foot_point - first.foot_point).norm() <= tol,
            "{}: foot moved by {:e} > {tol:e}", case.name, (again.foot_point - first.foot_point).norm());
        prop_assert!(again.signed_distance.abs() <= tol, "{}: distance {:e} > {tol:e}", case.name, again.signed_distance);
        prop_assert!(again.normal.iter().chain(again.uv.iter()).all(|x| x.is_finite()));
    }
}

fn is_invalid_geometry<T: std::fmt::Debug>(r: Result<T, CoreError>) -> bool {
    matches!(r, Err(CoreError::InvalidGeometry(_)))
}

/// Test 8: constructors reject zero, negative, NaN and infinite radii, |half angle| ≥ π/2
/// and torus r ≥ R, with a typed error.
#[test]
fn constructors_reject_bad_input() {
    let pl = Placement::identity();
    for r in [0.0, -0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(is_invalid_geometry(Cylinder::try_new(pl, r)), "cylinder r = {r}");
        assert!(is_invalid_geometry(Sphere::try_new(pl, r)), "sphere r = {r}");
    }
    assert!(Cylinder::try_new(pl, 1e-3).is_ok() && Sphere::try_new(pl, 793.75).is_ok());

    for r in [-1.0, f64::NAN, f64::INFINITY] {
        assert!(is_invalid_geometry(Cone::try_new(pl, r, 0.1)), "cone r0 = {r}");
    }
    for a in [FRAC_PI_2, -FRAC_PI_2, 2.0, -3.0, PI, f64::NAN, f64::INFINITY] {
        assert!(is_invalid_geometry(Cone::try_new(pl, 10.0, a)), "cone half angle = {a}");
    }
    assert!(is_invalid_geometry(Cone::try_new(pl, 0.0, 0.0)), "cone with no radius and no angle");
    for (r, a) in [(0.0, 0.1), (10.0, 0.0), (10.0, -1.5), (10.0, 1.5)] {
        assert!(Cone::try_new(pl, r, a).is_ok(), "cone ({r}, {a})");
    }

    for (big, small) in [
        (100.0, 100.0),
        (100.0, 150.0),
        (100.0, 0.0),
        (100.0, -5.0),
        (-10.0, -20.0),
        (f64::NAN, 5.0),
        (100.0, f64::NAN),
        (f64::INFINITY, 5.0),
    ] {
        assert!(is_invalid_geometry(Torus::try_new(pl, big, small)), "torus R = {big}, r = {small}");
    }
    assert!(Torus::try_new(pl, 100.0, 99.9).is_ok());

    assert!(is_invalid_geometry(Plane::try_new(Point3::origin(), Vector3::zeros())));
    assert!(is_invalid_geometry(Plane::try_new(Point3::new(f64::NAN, 0.0, 0.0), Vector3::z())));
    assert!(is_invalid_geometry(Plane::try_new(Point3::origin(), Vector3::new(0.0, f64::INFINITY, 0.0))));
    assert!(Plane::try_new(Point3::origin(), Vector3::new(0.0, 0.0, 2.0)).is_ok());
}
