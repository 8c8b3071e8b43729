//! A helical microspring: a circle of wire radius `a` swept along a helix of coil radius
//! `R` and pitch `p`, closed by two planar end caps.
//!
//! # Geometry
//! The helix is C(θ) = (R cos θ, R sin θ, h θ), h = p/2π, θ ∈ [0, 2π·turns], with the
//! Frenet frame T, N = −(cos θ, sin θ, 0), B = (h sin θ, −h cos θ, R)/L, L = √(R² + h²).
//! The exact tube is S(θ, φ) = C(θ) + a(cos φ·N − sin φ·B) (the minus sign makes
//! S_θ × S_φ point out of the wire).
//!
//! # Representation
//! One tensor-product NURBS face, degree 3 in u (= θ, radians) and rational quadratic in v
//! (the exact 9-point circle, weights 1, √2/2, …). For a fixed weight pattern, each of the
//! nine circle control points traces a curve c_k(θ) = C(θ) + a(x_k N − y_k B), which is
//! again a helix (radius √((R − a x_k)² + (a y_k h/L)²), same pitch). Each c_k is
//! replaced by its piecewise cubic Hermite interpolant on equal θ pieces (values and
//! tangents exact at the knots, triple knots, C¹). Because the rational circle is a convex
//! combination of its control points, the surface lies within max_k |c̃_k − c_k| of the
//! exact tube; the Hermite error bound (Δθ)⁴/384 · max|c_k''''| = (Δθ)⁴/384 · ρ_k sets the
//! piece count from [`SpringParams::fit_tolerance`]. At every knot — in particular at both
//! ends — the NURBS circle is exactly the tube's normal circle, so the planar end caps (on
//! exact [`Plane`]s, trimmed by a circle of radius a) close the solid without gaps.
//!
//! Measured with the default spring (`cad/tests/spring.rs`, 192 048 samples of the NURBS
//! against the exact tube, foot points on the helix by Newton): max deviation 9.39e-4 µm,
//! a-priori bound 9.83e-4 µm, `fit_tolerance` 1e-3 µm (157 cubic pieces over 5 turns).
use crate::error::CadError;
use mesometry_core::{
    Face, Feature, FeatureId, Model, NurbsSurface, Placement, Plane, Point3, TriMesh, Trim, TrimCurve, TrimLoop,
    Units, Vector3,
};
use std::f64::consts::{FRAC_1_SQRT_2, PI, TAU};

/// Parameters of the helical spring (µm). `Default`: wire radius 25, coil radius 200,
/// pitch 100, 5 turns.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpringParams {
    /// Wire (tube) radius a.
    pub wire_radius: f64,
    /// Coil radius R: distance of the wire centre line from the spring axis.
    pub coil_radius: f64,
    /// Axial advance per turn.
    pub pitch: f64,
    /// Number of turns (need not be an integer), > 0.
    pub turns: f64,
    /// Base point of the spring axis; the helix starts at `base + (R, 0, 0)`, axis +z.
    pub base: Point3,
    /// Largest allowed distance (µm) between the NURBS coil and the exact swept tube.
    pub fit_tolerance: f64,
    /// Chordal tolerance of the tessellation (µm).
    pub chordal_tolerance: f64,
}

impl Default for SpringParams {
    fn default() -> Self {
        SpringParams {
            wire_radius: 25.0,
            coil_radius: 200.0,
            pitch: 100.0,
            turns: 5.0,
            base: Point3::origin(),
            fit_tolerance: 1e-3,
            chordal_tolerance: 0.1,
        }
    }
}

/// The helix and its Frenet frame.
#[derive(Debug, Clone, Copy)]
struct Helix {
    r: f64,
    h: f64,
    base: Point3,
}

impl Helix {
    fn l(&self) -> f64 {
        self.r.hypot(self.h)
    }
    fn point(&self, t: f64) -> Point3 {
        self.base + Vector3::new(self.r * t.cos(), self.r * t.sin(), self.h * t)
    }
    fn d1(&self, t: f64) -> Vector3 {
        Vector3::new(-self.r * t.sin(), self.r * t.cos(), self.h)
    }
    fn tangent(&self, t: f64) -> Vector3 {
        self.d1(t) / self.l()
    }
    fn normal(&self, t: f64) -> Vector3 {
        Vector3::new(-t.cos(), -t.sin(), 0.0)
    }
    fn d_normal(&self, t: f64) -> Vector3 {
        Vector3::new(t.sin(), -t.cos(), 0.0)
    }
    fn binormal(&self, t: f64) -> Vector3 {
        Vector3::new(self.h * t.sin(), -self.h * t.cos(), self.r) / self.l()
    }
    fn d_binormal(&self, t: f64) -> Vector3 {
        Vector3::new(self.h * t.cos(), self.h * t.sin(), 0.0) / self.l()
    }
}

/// Control points (in the N, −B frame, unit radius) and weights of the 9-point rational
/// quadratic circle, with its knot vector.
const CIRCLE_XY: [[f64; 2]; 9] =
    [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [-1.0, 1.0], [-1.0, 0.0], [-1.0, -1.0], [0.0, -1.0], [1.0, -1.0], [1.0, 0.0]];
const CIRCLE_W: [f64; 9] = [1.0, FRAC_1_SQRT_2, 1.0, FRAC_1_SQRT_2, 1.0, FRAC_1_SQRT_2, 1.0, FRAC_1_SQRT_2, 1.0];
const CIRCLE_KNOTS: [f64; 12] = [0.0, 0.0, 0.0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1.0, 1.0, 1.0];

impl SpringParams {
    fn helix(&self) -> Helix {
        Helix { r: self.coil_radius, h: self.pitch / TAU, base: self.base }
    }

    /// Total sweep angle 2π·turns (radians).
    pub fn sweep(&self) -> f64 {
        TAU * self.turns
    }

    /// Checks the parameters: positive sizes, a wire thinner than the coil radius, and
    /// adjacent turns that do not touch (pitch > 2a·L/R, the axial extent of the tilted
    /// wire section).
    pub fn validate(&self) -> Result<(), CadError> {
        let bad = |m: String| Err(CadError::InvalidParameter(m));
        for (n, v) in [
            ("wire_radius", self.wire_radius),
            ("coil_radius", self.coil_radius),
            ("pitch", self.pitch),
            ("turns", self.turns),
            ("fit_tolerance", self.fit_tolerance),
            ("chordal_tolerance", self.chordal_tolerance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{n} = {v} must be finite and positive"));
            }
        }
        if !self.base.iter().all(|c| c.is_finite()) {
            return bad("base point must be finite".into());
        }
        if self.wire_radius >= self.coil_radius {
            return bad(format!(
                "wire_radius {} must be below coil_radius {}",
                self.wire_radius, self.coil_radius
            ));
        }
        let hx = self.helix();
        if self.pitch <= 2.0 * self.wire_radius * hx.l() / hx.r {
            return bad(format!("pitch {} is too small: adjacent turns of the wire touch", self.pitch));
        }
        if self.chordal_tolerance >= self.wire_radius {
            return bad("chordal_tolerance must be below the wire radius".into());
        }
        if self.turns > 1e4 {
            return bad(format!("turns = {} is too many", self.turns));
        }
        Ok(())
    }

    /// Number of equal θ pieces of the cubic fit, from the Hermite error bound
    /// (Δθ)⁴/384 · ρ_max ≤ fit_tolerance with ρ_max = R + a√2 bounding the radius of every
    /// control helix.
    pub fn fit_pieces(&self) -> usize {
        let rho = self.coil_radius + self.wire_radius * 2f64.sqrt();
        let dt = (384.0 * self.fit_tolerance / rho).powf(0.25);
        ((self.sweep() / dt).ceil() as usize).max(1)
    }

    /// A-priori bound (µm) on the distance between the NURBS coil and the exact tube.
    pub fn fit_deviation_bound(&self) -> f64 {
        let dt = self.sweep() / self.fit_pieces() as f64;
        dt.powi(4) / 384.0 * (self.coil_radius + self.wire_radius * 2f64.sqrt())
    }
}

/// The control net of the coil: Bézier pieces (4 points per piece, the last shared) of
/// each of the 9 control helices.
struct CoilNet {
    pieces: usize,
    sweep: f64,
    /// `rows[i][k]`: u-index i (3·pieces + 1 of them), circle index k.
    rows: Vec<[Point3; 9]>,
}

fn coil_net(p: &SpringParams) -> CoilNet {
    let hx = p.helix();
    let a = p.wire_radius;
    let n = p.fit_pieces();
    let sweep = p.sweep();
    let dt = sweep / n as f64;
    let ctrl = |t: f64, k: usize| -> (Point3, Vector3) {
        let [x, y] = CIRCLE_XY[k];
        let pt = hx.point(t) + (hx.normal(t) * x - hx.binormal(t) * y) * a;
        let d = hx.d1(t) + (hx.d_normal(t) * x - hx.d_binormal(t) * y) * a;
        (pt, d)
    };
    let mut rows = Vec::with_capacity(3 * n + 1);
    for i in 0..n {
        let (t0, t1) = (dt * i as f64, dt * (i + 1) as f64);
        let mut r0 = [Point3::origin(); 9];
        let mut r1 = r0;
        let mut r2 = r0;
        let mut r3 = r0;
        for k in 0..9 {
            let ((p0, d0), (p1, d1)) = (ctrl(t0, k), ctrl(t1, k));
            r0[k] = p0;
            r1[k] = p0 + d0 * (dt / 3.0);
            r2[k] = p1 - d1 * (dt / 3.0);
            r3[k] = p1;
        }
        if i == 0 {
            rows.push(r0);
        }
        rows.extend([r1, r2, r3]);
    }
    CoilNet { pieces: n, sweep, rows }
}

impl CoilNet {
    fn surface(&self) -> Result<NurbsSurface, CadError> {
        let mut knots_u = vec![0.0; 4];
        let dt = self.sweep / self.pieces as f64;
        for i in 1..self.pieces {
            let t = dt * i as f64;
            knots_u.extend_from_slice(&[t, t, t]);
        }
        knots_u.extend_from_slice(&[self.sweep; 4]);
        let control_points: Vec<Point3> = self.rows.iter().flat_map(|r| r.iter().copied()).collect();
        let weights = Some(self.rows.iter().flat_map(|_| CIRCLE_W).collect());
        Ok(NurbsSurface::try_new(
            3,
            2,
            knots_u,
            CIRCLE_KNOTS.to_vec(),
            self.rows.len(),
            9,
            control_points,
            weights,
        )?)
    }

    /// The coil NURBS at (θ, s), s ∈ [0, 1] the circle parameter, evaluated directly from
    /// the Bézier pieces (de Casteljau in u, the rational quadratic segments in v).
    fn point(&self, t: f64, s: f64) -> Point3 {
        let dt = self.sweep / self.pieces as f64;
        let i = ((t / dt).floor() as usize).min(self.pieces - 1);
        let u = (t - dt * i as f64) / dt;
        let w = 1.0 - u;
        let b = [w * w * w, 3.0 * w * w * u, 3.0 * w * u * u, u * u * u];
        let mut col = [Vector3::zeros(); 9];
        for (k, c) in col.iter_mut().enumerate() {
            for (m, bm) in b.iter().enumerate() {
                *c += self.rows[3 * i + m][k].coords * *bm;
            }
        }
        // Quarter-circle segment q of the 9-point circle, local parameter r.
        let q = ((s * 4.0).floor() as usize).min(3);
        let r = s * 4.0 - q as f64;
        let (k0, k1, k2) = (2 * q, 2 * q + 1, 2 * q + 2);
        let (b0, b1, b2) = ((1.0 - r) * (1.0 - r), 2.0 * r * (1.0 - r), r * r);
        let (w0, w1, w2) = (b0 * CIRCLE_W[k0], b1 * CIRCLE_W[k1], b2 * CIRCLE_W[k2]);
        Point3::from((col[k0] * w0 + col[k1] * w1 + col[k2] * w2) / (w0 + w1 + w2))
    }
}

/// Builds the spring model: face 0 the coil (NURBS, feature `coil`), faces 1 and 2 the
/// start and end caps (planes, feature `end`), and a closed outward tessellation whose
/// coil vertices lie on the NURBS.
///
/// # Example
/// ```
/// use mesometry_cad::spring::{helical_spring, SpringParams};
/// let m = helical_spring(&SpringParams::default()).unwrap();
/// assert_eq!(m.faces.len(), 3);
/// assert_eq!(m.features[0].nominal("wire_radius"), Some(25.0));
/// assert!(m.mesh.check_closed().is_closed_and_oriented());
/// ```
pub fn helical_spring(p: &SpringParams) -> Result<Model, CadError> {
    p.validate()?;
    let hx = p.helix();
    let a = p.wire_radius;
    let net = coil_net(p);
    let coil = net.surface()?;

    // Tessellation density: half the chordal tolerance around the wire, half along it.
    // Around: a circle of radius a, sagitta a(1 − cos(π/n)). Along: every θ-fibre is a helix
    // of radius ρ ∈ [R − a, R + a] and the same pitch, curvature ρ/(ρ² + h²), arc length
    // √(ρ² + h²)·Δθ per step, so its sagitta κ s²/8 = ρΔθ²/8.
    let half = p.chordal_tolerance / 2.0;
    let n_v = ((PI / (1.0 - half / a).acos()).ceil() as usize).max(8);
    // ρΔθ²/8 ≤ half at the outermost fibre ρ = R + a.
    let step = (8.0 * half / (p.coil_radius + a)).sqrt();
    let n_u = ((net.sweep / step).ceil() as usize).max(net.pieces);

    let mut mesh = TriMesh::default();
    for i in 0..=n_u {
        let t = net.sweep * i as f64 / n_u as f64;
        for j in 0..n_v {
            mesh.vertices.push(net.point(t, j as f64 / n_v as f64));
        }
    }
    let idx = |i: usize, j: usize| (i * n_v + j % n_v) as u32;
    for i in 0..n_u {
        for j in 0..n_v {
            let (q0, q1, q2, q3) = (idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1));
            mesh.triangles.push([q0, q1, q2]);
            mesh.triangles.push([q0, q2, q3]);
        }
    }
    mesh.face_ids = vec![0; mesh.triangles.len()];
    // Caps: fans around the wire centre, sharing the coil's end rings.
    let c0 = mesh.vertices.len() as u32;
    mesh.vertices.push(hx.point(0.0));
    let c1 = c0 + 1;
    mesh.vertices.push(hx.point(net.sweep));
    for j in 0..n_v {
        mesh.triangles.push([c0, idx(0, j), idx(0, j + 1)]);
        mesh.face_ids.push(1);
        mesh.triangles.push([c1, idx(n_u, j + 1), idx(n_u, j)]);
        mesh.face_ids.push(2);
    }

    let circle = Trim::Loops {
        loops: vec![TrimLoop::try_new(vec![TrimCurve::Arc {
            center: [0.0, 0.0],
            radius: a,
            start_angle: 0.0,
            sweep: TAU,
        }])?],
    };
    // Start cap: outward normal −T, in-plane x = N, so the plane's (u, v) = a(cos φ, sin φ)
    // matches the coil's parametrisation of the end circle.
    let t1 = net.sweep;
    let start = Plane::from_placement(Placement::try_new(hx.point(0.0), -hx.tangent(0.0), hx.normal(0.0))?);
    let end = Plane::from_placement(Placement::try_new(hx.point(t1), hx.tangent(t1), hx.normal(t1))?);
    let (du, dv) = coil.domain();
    let faces = vec![
        Face::new(coil, false, Trim::Rect { u: du, v: dv }, Some(FeatureId(0))),
        Face::new(start, false, circle.clone(), Some(FeatureId(1))),
        Face::new(end, false, circle, Some(FeatureId(1))),
    ];
    let features = vec![
        Feature::new("coil", None)
            .with_nominal("wire_radius", a, "um")
            .with_nominal("wire_diameter", 2.0 * a, "um")
            .with_nominal("coil_radius", p.coil_radius, "um")
            .with_nominal("pitch", p.pitch, "um")
            .with_nominal("turns", p.turns, "count")
            .with_nominal("fit_deviation_bound", p.fit_deviation_bound(), "um"),
        Feature::new("end", None).with_nominal("radius", a, "um"),
    ];
    let model = Model {
        name: "helical-spring".into(),
        units: Units::Micrometre,
        faces,
        features,
        mesh,
        chordal_tolerance: p.chordal_tolerance,
        analyses: Vec::new(),
    };
    model.validate()?;
    Ok(model)
}
