//! Tensor-product NURBS surface: definition, validation, and evaluation with first and
//! second derivatives (Piegl & Tiller, *The NURBS Book*, 2nd ed., A2.3 for the basis
//! function derivatives and A4.4 / Eq. 4.20 for the rational quotient rule).
//!
//! Degrees ≤ 3 (the common case) are evaluated from a piecewise power form built at
//! construction: per knot-span pair the homogeneous patch as a polynomial in the span's
//! centred local parameters, so one evaluation is two Horner passes with no division.
//!
//! Construction also precomputes the acceleration data of the global point projection
//! ([`crate::query`]): every knot span is converted to Bézier form by knot insertion
//! (A5.1), split into a few sub-patches ("leaves") when its control net turns much, and
//! each leaf gets a box that provably contains it (convex-hull property, weights > 0), a
//! grid of seed samples, and a place in a bounding-volume hierarchy.
// Index loops mirror the textbook algorithms (P&T) over several parallel arrays.
#![allow(clippy::needless_range_loop)]
use crate::error::CoreError;
use crate::surface::{Projection, Surface, SurfaceDerivs, SurfaceKind};
use crate::{Point3, Vector3};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::sync::Arc;

/// Highest supported degree in either direction. CAD exchange formats cap degrees at 25
/// (OpenCASCADE) or lower; the limit keeps the per-evaluation basis tables on the stack.
pub const NURBS_MAX_DEGREE: usize = 31;

/// A leaf stops being split once its control polygon turns by less than this (radians)
/// in each direction: within such a piece the distance to a point is unimodal except
/// for points near its focal surface, which is what the per-leaf Newton search relies on.
const LEAF_MAX_TURN: f64 = 20.0 * std::f64::consts::PI / 180.0;
/// At most this many leaves per knot span and direction.
const LEAF_MAX_SPLIT: usize = 8;

/// Tensor-product NURBS surface with clamped knot vectors,
/// S(u, v) = Σᵢⱼ Nᵢ,ₚ(u) Nⱼ,q(v) wᵢⱼ Pᵢⱼ / Σᵢⱼ Nᵢ,ₚ(u) Nⱼ,q(v) wᵢⱼ.
///
/// The fields are public for inspection and for the model file. Queries use data
/// validated and precomputed by [`NurbsSurface::try_new`] (and by deserialisation), so a
/// field edited in place has no effect until [`NurbsSurface::rebuilt`] is called; build
/// a new surface instead. Equality compares the fields.
///
/// The natural normal is `S_u × S_v`, normalised.
#[derive(Clone)]
pub struct NurbsSurface {
    /// Degree in u (1 ..= 31, `NURBS_MAX_DEGREE`).
    pub degree_u: usize,
    /// Degree in v (1 ..= 31, `NURBS_MAX_DEGREE`).
    pub degree_v: usize,
    /// Knot vector in u (clamped, non-decreasing, `count_u + degree_u + 1` knots).
    pub knots_u: Vec<f64>,
    /// Knot vector in v.
    pub knots_v: Vec<f64>,
    /// Number of control points along u.
    pub count_u: usize,
    /// Number of control points along v.
    pub count_v: usize,
    /// Control points, row-major: index `i * count_v + j` for u-index i, v-index j.
    pub control_points: Vec<Point3>,
    /// Positive weights in the same order, `None` for a non-rational B-spline.
    pub weights: Option<Vec<f64>>,
    cache: Arc<NurbsCache>,
}

impl NurbsSurface {
    /// A checked NURBS surface. Errors ([`CoreError::InvalidNurbs`]) unless: both degrees
    /// are in 1 ..= 31, the value of `NURBS_MAX_DEGREE`; there are at least `degree + 1` control points
    /// per direction and `count_u · count_v` of them, all finite; each knot vector has
    /// `count + degree + 1` finite, non-decreasing knots, clamped (the first and last knot
    /// repeated exactly `degree + 1` times) with interior multiplicities ≤ `degree`; and
    /// weights, when given, are one per control point, finite and positive.
    ///
    /// # Example
    /// A bilinear patch, the unit square in the plane z = 0:
    /// ```
    /// use mesometry_core::{NurbsSurface, Point3, Surface};
    /// let s = NurbsSurface::try_new(
    ///     1, 1,
    ///     vec![0.0, 0.0, 1.0, 1.0], vec![0.0, 0.0, 1.0, 1.0],
    ///     2, 2,
    ///     vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0),
    ///          Point3::new(1.0, 0.0, 0.0), Point3::new(1.0, 1.0, 0.0)],
    ///     None,
    /// ).unwrap();
    /// assert_eq!(s.domain(), ([0.0, 1.0], [0.0, 1.0]));
    /// let p = s.project(&Point3::new(0.25, 0.5, 2.0));
    /// assert!((p.signed_distance - 2.0).abs() < 1e-12);
    /// assert!((p.uv[0] - 0.25).abs() < 1e-12 && (p.uv[1] - 0.5).abs() < 1e-12);
    /// // Three knots in u are one too few:
    /// assert!(NurbsSurface::try_new(1, 1, vec![0.0, 1.0, 1.0], vec![0.0, 0.0, 1.0, 1.0],
    ///     2, 2, vec![Point3::origin(); 4], None).is_err());
    /// ```
    #[allow(clippy::too_many_arguments)]
    pub fn try_new(
        degree_u: usize,
        degree_v: usize,
        knots_u: Vec<f64>,
        knots_v: Vec<f64>,
        count_u: usize,
        count_v: usize,
        control_points: Vec<Point3>,
        weights: Option<Vec<f64>>,
    ) -> Result<Self, CoreError> {
        validate_direction("u", degree_u, count_u, &knots_u)?;
        validate_direction("v", degree_v, count_v, &knots_v)?;
        let n = count_u
            .checked_mul(count_v)
            .ok_or_else(|| bad(format!("{count_u} × {count_v} control points overflow")))?;
        if control_points.len() != n {
            return Err(bad(format!(
                "{} control points given, count_u · count_v = {count_u} · {count_v} = {n} expected",
                control_points.len()
            )));
        }
        if let Some(i) = control_points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(bad(format!("control point {i} is not finite")));
        }
        if let Some(w) = &weights {
            if w.len() != n {
                return Err(bad(format!("{} weights given, {n} expected", w.len())));
            }
            if let Some(i) = w.iter().position(|w| !(w.is_finite() && *w > 0.0)) {
                return Err(bad(format!("weight {i} = {} is not finite and positive", w[i])));
            }
        }
        let cache = NurbsCache::build(degree_u, degree_v, &knots_u, &knots_v, count_u, count_v, &control_points, weights.as_deref())?;
        Ok(NurbsSurface {
            degree_u,
            degree_v,
            knots_u,
            knots_v,
            count_u,
            count_v,
            control_points,
            weights,
            cache: Arc::new(cache),
        })
    }

    /// Re-validates the public fields and rebuilds the evaluation and projection data
    /// from them (needed only after editing fields in place).
    pub fn rebuilt(self) -> Result<Self, CoreError> {
        NurbsSurface::try_new(
            self.degree_u,
            self.degree_v,
            self.knots_u,
            self.knots_v,
            self.count_u,
            self.count_v,
            self.control_points,
            self.weights,
        )
    }

    /// Parameter domain `([u_min, u_max], [v_min, v_max])`.
    pub fn domain(&self) -> ([f64; 2], [f64; 2]) {
        let e = &self.cache.eval;
        (e.domain_u, e.domain_v)
    }

    /// Whether the surface carries weights (a true NURBS rather than a B-spline).
    pub fn is_rational(&self) -> bool {
        self.weights.is_some()
    }

    /// Diagonal of the control points' bounding box (µm): the length scale that relative
    /// tolerances refer to. The surface lies inside that box.
    pub fn size(&self) -> f64 {
        self.cache.size
    }

    /// Seed samples per leaf side (a G × G grid including the leaf's edges).
    pub(crate) const SAMPLE_GRID: usize = 5;

    pub(crate) fn cache(&self) -> &NurbsCache {
        &self.cache
    }
}

fn bad(msg: String) -> CoreError {
    CoreError::InvalidNurbs(msg)
}

fn validate_direction(dir: &str, p: usize, n: usize, knots: &[f64]) -> Result<(), CoreError> {
    if p == 0 || p > NURBS_MAX_DEGREE {
        return Err(bad(format!("degree in {dir} is {p}, must be 1 ..= {NURBS_MAX_DEGREE}")));
    }
    if n < p + 1 {
        return Err(bad(format!("{n} control points in {dir} are too few for degree {p} (need {})", p + 1)));
    }
    if Some(knots.len()) != n.checked_add(p + 1) {
        return Err(bad(format!(
            "knot vector in {dir} has {} knots, count + degree + 1 = {} expected",
            knots.len(),
            n as u128 + p as u128 + 1
        )));
    }
    if let Some(i) = knots.iter().position(|k| !k.is_finite()) {
        return Err(bad(format!("knot {i} in {dir} is not finite")));
    }
    if let Some(i) = knots.windows(2).position(|w| w[1] < w[0]) {
        return Err(bad(format!("knots in {dir} decrease at index {}", i + 1)));
    }
    // Clamped: first and last knot of multiplicity exactly p + 1.
    let first_mult = knots.iter().take_while(|&&k| k == knots[0]).count();
    let last = knots[knots.len() - 1];
    let last_mult = knots.iter().rev().take_while(|&&k| k == last).count();
    if first_mult != p + 1 || last_mult != p + 1 {
        return Err(bad(format!(
            "knot vector in {dir} is not clamped: end multiplicities {first_mult} and {last_mult}, {} expected",
            p + 1
        )));
    }
    let mut i = p + 1;
    while i < n {
        let m = knots[i..n].iter().take_while(|&&k| k == knots[i]).count();
        if m > p {
            return Err(bad(format!("interior knot {} in {dir} has multiplicity {m} > degree {p}", knots[i])));
        }
        i += m;
    }
    Ok(())
}

impl PartialEq for NurbsSurface {
    fn eq(&self, o: &Self) -> bool {
        self.degree_u == o.degree_u
            && self.degree_v == o.degree_v
            && self.knots_u == o.knots_u
            && self.knots_v == o.knots_v
            && self.count_u == o.count_u
            && self.count_v == o.count_v
            && self.control_points == o.control_points
            && self.weights == o.weights
    }
}

impl std::fmt::Debug for NurbsSurface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NurbsSurface")
            .field("degree_u", &self.degree_u)
            .field("degree_v", &self.degree_v)
            .field("knots_u", &self.knots_u)
            .field("knots_v", &self.knots_v)
            .field("count_u", &self.count_u)
            .field("count_v", &self.count_v)
            .field("control_points", &self.control_points)
            .field("weights", &self.weights)
            .finish_non_exhaustive()
    }
}

/// The serialised form: exactly the public fields.
#[derive(Serialize)]
struct NurbsSurfaceRef<'a> {
    degree_u: usize,
    degree_v: usize,
    knots_u: &'a [f64],
    knots_v: &'a [f64],
    count_u: usize,
    count_v: usize,
    control_points: &'a [Point3],
    weights: &'a Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct NurbsSurfaceDef {
    degree_u: usize,
    degree_v: usize,
    knots_u: Vec<f64>,
    knots_v: Vec<f64>,
    count_u: usize,
    count_v: usize,
    control_points: Vec<Point3>,
    #[serde(default)]
    weights: Option<Vec<f64>>,
}

impl Serialize for NurbsSurface {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        NurbsSurfaceRef {
            degree_u: self.degree_u,
            degree_v: self.degree_v,
            knots_u: &self.knots_u,
            knots_v: &self.knots_v,
            count_u: self.count_u,
            count_v: self.count_v,
            control_points: &self.control_points,
            weights: &self.weights,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for NurbsSurface {
    /// Deserialises the fields and validates them as [`NurbsSurface::try_new`] does.
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let x = NurbsSurfaceDef::deserialize(d)?;
        NurbsSurface::try_new(
            x.degree_u,
            x.degree_v,
            x.knots_u,
            x.knots_v,
            x.count_u,
            x.count_v,
            x.control_points,
            x.weights,
        )
        .map_err(serde::de::Error::custom)
    }
}

impl Surface for NurbsSurface {
    fn kind(&self) -> SurfaceKind {
        SurfaceKind::Nurbs
    }
    /// The global foot point on the patch (see [`NurbsSurface::project_with`]).
    fn project(&self, p: &Point3) -> Projection {
        self.project_with(p, &Default::default()).projection
    }
    /// S and its derivatives; parameters outside the domain are clamped to it.
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        self.cache.eval.eval(u, v)
    }
}

// ---------------------------------------------------------------------------------------
// Precomputed data.

/// Everything queries need, validated and laid out for speed.
pub(crate) struct NurbsCache {
    pub(crate) eval: Evaluator,
    /// Diagonal of the control points' bounding box.
    pub(crate) size: f64,
    /// Leaves in BVH order.
    pub(crate) leaves: Vec<Leaf>,
    /// Sub-patch boxes, [`LEAF_SUB`]² per leaf (see [`Leaf::sub_first`]): de Casteljau
    /// halves of the leaf's Bézier net, each box aligned with its own centre normal, so
    /// thinner than the leaf's box and a sharper bound.
    sub_boxes: Vec<Obb>,
    /// `NurbsSurface::SAMPLE_GRID`² seed samples per leaf, row-major in (u, v); `leaves[k]` owns
    /// `samples[k·G² .. (k+1)·G²]`.
    pub(crate) samples: Vec<Sample>,
    /// S_u and S_v at every sample, same order (read only for the chosen seed).
    sample_tangents: Vec<[[f64; 3]; 2]>,
    /// BVH over the leaves; node 0 is the root.
    pub(crate) nodes: Vec<BvhNode>,
}

/// Non-rational or homogeneous evaluation data.
pub(crate) struct Evaluator {
    p: usize,
    q: usize,
    count_u: usize,
    count_v: usize,
    knots_u: Vec<f64>,
    knots_v: Vec<f64>,
    /// Homogeneous control points (w·x, w·y, w·z, w), row-major like the public field.
    pw: Vec<[f64; 4]>,
    pub(crate) domain_u: [f64; 2],
    pub(crate) domain_v: [f64; 2],
    /// Piecewise power form for degrees ≤ 3 (the hot path), `None` above.
    power: Option<PowerForm>,
    rational: bool,
}

/// Highest degree evaluated through the piecewise power form. On the centred span
/// parameter t ∈ [−1, 1] the cubic power basis is well conditioned (coefficients at most a
/// few times the control values), so rounding stays ~eps·size; higher degrees keep the
/// B-spline recurrence (A2.3), which is stable for every degree.
const POWER_MAX_DEGREE: usize = 3;

/// Per knot-span pair, the homogeneous patch as Σ_ab C_ab s^a t^b in the span's centred
/// local parameters s = (u − u_mid)/h_u, t = (v − v_mid)/h_v ∈ [−1, 1]: evaluation is a few
/// hundred multiply-adds with no division and no knot search beyond one binary search.
struct PowerForm {
    /// Distinct breakpoints of the domain in u and v.
    bu: Vec<f64>,
    bv: Vec<f64>,
    /// Per span: (centre, 1 / half-width).
    su: Vec<[f64; 2]>,
    sv: Vec<[f64; 2]>,
    /// 16 coefficients per span pair (index a·4 + b), span pair (i, j) at 16·(i·n_v + j).
    coef: Vec<[f64; 4]>,
}

/// Polynomial with at most 4 coefficients (degree ≤ 3), lowest order first.
type Poly4 = [f64; 4];

/// The p + 1 basis functions nonzero on the span `[knots[s], knots[s + 1])`, as polynomials
/// in t with u = m + h·t (Cox–de Boor on polynomials; 0/0 = 0 as in P&T Eq. 2.5).
fn span_basis_polys(knots: &[f64], p: usize, s: usize, m: f64, h: f64) -> Vec<Poly4> {
    // n[r] = N_{s − d + r, d} for the current degree d.
    let mut n: Vec<Poly4> = vec![[1.0, 0.0, 0.0, 0.0]];
    for d in 1..=p {
        let mut next = vec![[0.0; 4]; d + 1];
        for r in 0..=d {
            let i = s + r - d; // N_{i, d}
            let mut acc = [0.0; 4];
            // (u − k_i) / (k_{i+d} − k_i) · N_{i, d−1}: N_{i, d−1} = n[r − 1] when r ≥ 1.
            if r >= 1 {
                let den = knots[i + d] - knots[i];
                if den > 0.0 {
                    let (c0, c1) = ((m - knots[i]) / den, h / den);
                    mul_linear_add(&mut acc, &n[r - 1], c0, c1);
                }
            }
            // (k_{i+d+1} − u) / (k_{i+d+1} − k_{i+1}) · N_{i+1, d−1} = n[r] when r < d.
            if r < d {
                let den = knots[i + d + 1] - knots[i + 1];
                if den > 0.0 {
                    let (c0, c1) = ((knots[i + d + 1] - m) / den, -h / den);
                    mul_linear_add(&mut acc, &n[r], c0, c1);
                }
            }
            next[r] = acc;
        }
        n = next;
    }
    n
}

/// acc += a · (c0 + c1·t).
fn mul_linear_add(acc: &mut Poly4, a: &Poly4, c0: f64, c1: f64) {
    for k in (0..4).rev() {
        acc[k] += c0 * a[k] + if k > 0 { c1 * a[k - 1] } else { 0.0 };
    }
}

impl PowerForm {
    #[allow(clippy::too_many_arguments)]
    fn build(p: usize, q: usize, knots_u: &[f64], knots_v: &[f64], count_u: usize, count_v: usize, pw: &[[f64; 4]]) -> Self {
        // Per direction: (knot index of each nonempty span, breakpoints, centre and scale).
        let dir = |knots: &[f64], p: usize, n: usize| {
            let spans: Vec<usize> = (p..n).filter(|&k| knots[k] < knots[k + 1]).collect();
            let mut bp: Vec<f64> = spans.iter().map(|&k| knots[k]).collect();
            bp.push(knots[n]);
            let sc: Vec<[f64; 2]> = spans
                .iter()
                .map(|&k| {
                    let (a, b) = (knots[k], knots[k + 1]);
                    [0.5 * (a + b), 2.0 / (b - a)]
                })
                .collect();
            let polys: Vec<Vec<Poly4>> = spans
                .iter()
                .zip(&sc)
                .map(|(&k, c)| span_basis_polys(knots, p, k, c[0], 1.0 / c[1]))
                .collect();
            (spans, bp, sc, polys)
        };
        let (spans_u, bu, su, pu) = dir(knots_u, p, count_u);
        let (spans_v, bv, sv, pv) = dir(knots_v, q, count_v);
        let mut coef = vec![[0.0; 4]; 16 * spans_u.len() * spans_v.len()];
        for (iu, &ku) in spans_u.iter().enumerate() {
            for (iv, &kv) in spans_v.iter().enumerate() {
                let c = &mut coef[16 * (iu * spans_v.len() + iv)..][..16];
                for r in 0..=p {
                    for l in 0..=q {
                        let cp = pw[(ku - p + r) * count_v + (kv - q + l)];
                        for a in 0..=p {
                            for b in 0..=q {
                                let f = pu[iu][r][a] * pv[iv][l][b];
                                for k in 0..4 {
                                    c[a * 4 + b][k] += f * cp[k];
                                }
                            }
                        }
                    }
                }
            }
        }
        PowerForm { bu, bv, su, sv, coef }
    }
}

/// A Bézier sub-patch over `[u0, u1] × [v0, v1]` and an oriented box containing it.
#[derive(Clone, Copy)]
pub(crate) struct Leaf {
    pub(crate) u: [f64; 2],
    pub(crate) v: [f64; 2],
    /// Box frame: origin and orthonormal axes (rows).
    pub(crate) origin: [f64; 3],
    pub(crate) axes: [[f64; 3]; 3],
    /// Extent of the control points along each axis, relative to `origin`.
    pub(crate) lo: [f64; 3],
    pub(crate) hi: [f64; 3],
    /// Axis-aligned box of the control points (for the hierarchy).
    aabb_lo: [f64; 3],
    aabb_hi: [f64; 3],
    /// Convexity radii. On the surface the Hessian of F = ½‖S − p‖² is g + (r·n)·II
    /// (r = S − p, g and II the first and second fundamental forms; coordinate-free, and
    /// equal to the parametric Hessian at every critical point), positive definite while
    /// |r·n|·κ < 1 for the principal curvatures κ that bend towards p. `convex_radius_pos`
    /// is for query points on the +n side (n the natural normal), half of 1 / max(κ₁, 0)
    /// over a 5 × 5 grid of the leaf; `convex_radius_neg` for the −n side, with
    /// max(−κ₂, 0); the factor ½ covers the variation between grid points.
    pub(crate) convex_radius_pos: f64,
    pub(crate) convex_radius_neg: f64,
    /// tan of (1.5 ×) the largest angle between the natural normal on the leaf's grid
    /// and the box's third axis (the normal at the centre); infinite when the box is not
    /// normal-aligned. A query point at height h above the box sees r·n of one sign on
    /// every leaf point within distance d when h > d·tan.
    pub(crate) normal_spread_tan: f64,
    /// Half the largest sample-cell diagonal in space: every point of the leaf is this
    /// close to a sample (up to the cells' curvature).
    pub(crate) sample_slack: f64,
    /// Index of the first of the leaf's [`LEAF_SUB`]² sub-patch boxes in
    /// [`NurbsCache::sub_boxes`].
    sub_first: u32,
}

/// Sub-patches per leaf side for the refined lower bound (a power of 2).
const LEAF_SUB: usize = 2;

/// An oriented box containing a sub-patch: origin, orthonormal axes (rows), extents.
#[derive(Clone, Copy)]
struct Obb {
    origin: [f64; 3],
    axes: [[f64; 3]; 3],
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Obb {
    #[inline]
    fn lower_bound2(&self, p: &[f64; 3]) -> f64 {
        let d = [p[0] - self.origin[0], p[1] - self.origin[1], p[2] - self.origin[2]];
        let mut s = 0.0;
        for k in 0..3 {
            let a = &self.axes[k];
            let t = a[0] * d[0] + a[1] * d[1] + a[2] * d[2];
            let e = (self.lo[k] - t).max(t - self.hi[k]).max(0.0);
            s += e * e;
        }
        s
    }
}

impl Leaf {
    /// The distance below which F is provably convex on the leaf for the query `p`,
    /// given that only leaf points within `d` of `p` matter (the sublevel set of the
    /// best distance found): the radius of the side `p` is on when the box tells it,
    /// else the smaller one.
    #[inline]
    pub(crate) fn convex_radius(&self, p: &[f64; 3], d: f64) -> f64 {
        let both = self.convex_radius_pos.min(self.convex_radius_neg);
        if !(d * self.normal_spread_tan).is_finite() {
            return both;
        }
        let a = &self.axes[2];
        let t = a[0] * (p[0] - self.origin[0]) + a[1] * (p[1] - self.origin[1]) + a[2] * (p[2] - self.origin[2]);
        // (p − S)·n ≥ gap·cos β − ‖p − S‖·sin β > 0 for every leaf point S within d.
        let need = d * self.normal_spread_tan;
        if t - self.hi[2] > need {
            self.convex_radius_pos
        } else if self.lo[2] - t > need {
            self.convex_radius_neg
        } else {
            both
        }
    }

    /// Squared distance from `p` to the oriented box: a lower bound of the squared
    /// distance from `p` to the sub-patch.
    #[inline]
    pub(crate) fn lower_bound2(&self, p: &[f64; 3]) -> f64 {
        let d = [p[0] - self.origin[0], p[1] - self.origin[1], p[2] - self.origin[2]];
        let mut s = 0.0;
        for k in 0..3 {
            let a = &self.axes[k];
            let t = a[0] * d[0] + a[1] * d[1] + a[2] * d[2];
            let e = (self.lo[k] - t).max(t - self.hi[k]).max(0.0);
            s += e * e;
        }
        s
    }
}

/// A seed sample: surface point and its parameters.
#[derive(Clone, Copy)]
pub(crate) struct Sample {
    pub(crate) p: [f64; 3],
    pub(crate) uv: [f64; 2],
}

/// BVH node: an axis-aligned box; `count > 0` marks a node holding
/// `leaves[first .. first + count]`, otherwise the children are `self + 1` and `first`.
#[derive(Clone, Copy)]
pub(crate) struct BvhNode {
    lo: [f64; 3],
    hi: [f64; 3],
    pub(crate) first: u32,
    pub(crate) count: u32,
}

impl BvhNode {

    /// Squared distance from `p` to the node's box.
    #[inline]
    pub(crate) fn lower_bound2(&self, p: &[f64; 3]) -> f64 {
        let mut s = 0.0;
        for k in 0..3 {
            let e = (self.lo[k] - p[k]).max(p[k] - self.hi[k]).max(0.0);
            s += e * e;
        }
        s
    }
}

/// A tensor-product net of homogeneous points, `net[i][j]`.
type Net = Vec<Vec<[f64; 4]>>;

impl NurbsCache {
    #[allow(clippy::too_many_arguments)]
    fn build(
        p: usize,
        q: usize,
        knots_u: &[f64],
        knots_v: &[f64],
        count_u: usize,
        count_v: usize,
        cps: &[Point3],
        weights: Option<&[f64]>,
    ) -> Result<Self, CoreError> {
        let pw: Vec<[f64; 4]> = cps
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let w = weights.map_or(1.0, |w| w[k]);
                [c.x * w, c.y * w, c.z * w, w]
            })
            .collect();
        let power = (p.max(q) <= POWER_MAX_DEGREE).then(|| PowerForm::build(p, q, knots_u, knots_v, count_u, count_v, &pw));
        let eval = Evaluator {
            p,
            q,
            count_u,
            count_v,
            knots_u: knots_u.to_vec(),
            knots_v: knots_v.to_vec(),
            pw,
            domain_u: [knots_u[p], knots_u[count_u]],
            domain_v: [knots_v[q], knots_v[count_v]],
            power,
            rational: weights.is_some(),
        };
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for c in cps {
            for k in 0..3 {
                lo[k] = lo[k].min(c[k]);
                hi[k] = hi[k].max(c[k]);
            }
        }
        let size = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt();
        if !size.is_finite() {
            return Err(bad("control points span more than f64 can represent".into()));
        }

        // Bézier form of every knot span (A5.1 knot insertion to multiplicity p / q).
        let net: Net = (0..count_u).map(|i| eval.pw[i * count_v..(i + 1) * count_v].to_vec()).collect();
        let (bu, net) = to_bezier_u(knots_u, p, net, &[]);
        let (bv, net) = to_bezier_v(knots_v, q, net, &[]);
        // Split spans whose control polygon turns much.
        let split_u = splits(&bu, p, &net, true);
        let split_v = splits(&bv, q, &net, false);
        let (bu, net) = to_bezier_u(&knot_vector(&bu, p), p, net, &split_u);
        let (bv, net) = to_bezier_v(&knot_vector(&bv, q), q, net, &split_v);

        let mut leaves = Vec::with_capacity((bu.len() - 1) * (bv.len() - 1));
        let mut sub_boxes = Vec::with_capacity(leaves.capacity() * LEAF_SUB * LEAF_SUB);
        for su in 0..bu.len() - 1 {
            for sv in 0..bv.len() - 1 {
                let pts: Vec<[f64; 3]> = (0..=p)
                    .flat_map(|a| (0..=q).map(move |b| (a, b)))
                    .map(|(a, b)| {
                        let h = net[su * p + a][sv * q + b];
                        [h[0] / h[3], h[1] / h[3], h[2] / h[3]]
                    })
                    .collect();
                let (u, v) = ([bu[su], bu[su + 1]], [bv[sv], bv[sv + 1]]);
                let d = eval.eval(0.5 * (u[0] + u[1]), 0.5 * (v[0] + v[1]));
                let mut leaf = make_leaf(u, v, &pts, &d);
                let block: Net = (0..=p).map(|a| net[su * p + a][sv * q..=sv * q + q].to_vec()).collect();
                leaf.sub_first = sub_boxes.len() as u32;
                for (sub_u, sub_v, sub_net) in subdivide(block, u, v) {
                    let pts: Vec<[f64; 3]> = sub_net.iter().flatten().map(|h| [h[0] / h[3], h[1] / h[3], h[2] / h[3]]).collect();
                    let d = eval.eval(0.5 * (sub_u[0] + sub_u[1]), 0.5 * (sub_v[0] + sub_v[1]));
                    let l = make_leaf(sub_u, sub_v, &pts, &d);
                    sub_boxes.push(Obb { origin: l.origin, axes: l.axes, lo: l.lo, hi: l.hi });
                }
                let normal_aligned = leaf.axes[2] == d.normal().map_or([f64::NAN; 3], |n| [n.x, n.y, n.z]);
                (leaf.convex_radius_pos, leaf.convex_radius_neg, leaf.normal_spread_tan) =
                    convexity(&eval, u, v, normal_aligned.then_some(leaf.axes[2]));
                leaves.push(leaf);
            }
        }
        let nodes = build_bvh(&mut leaves);
        const G: usize = NurbsSurface::SAMPLE_GRID;
        let mut samples = Vec::with_capacity(leaves.len() * G * G);
        let mut sample_tangents = Vec::with_capacity(leaves.len() * G * G);
        for l in leaves.iter_mut() {
            let first = samples.len();
            for a in 0..G {
                for b in 0..G {
                    let uv = [
                        l.u[0] + (l.u[1] - l.u[0]) * a as f64 / (G - 1) as f64,
                        l.v[0] + (l.v[1] - l.v[0]) * b as f64 / (G - 1) as f64,
                    ];
                    let d = eval.eval(uv[0], uv[1]);
                    let s = d.point;
                    samples.push(Sample { p: [s.x, s.y, s.z], uv });
                    sample_tangents.push([[d.du.x, d.du.y, d.du.z], [d.dv.x, d.dv.y, d.dv.z]]);
                }
            }
            let at = |a: usize, b: usize| Vector3::from(samples[first + a * G + b].p);
            let mut slack: f64 = 0.0;
            for a in 0..G - 1 {
                for b in 0..G - 1 {
                    let c = (at(a + 1, b + 1) - at(a, b)).norm().max((at(a + 1, b) - at(a, b + 1)).norm());
                    slack = slack.max(0.5 * c);
                }
            }
            l.sample_slack = slack;
        }
        Ok(NurbsCache { eval, size, leaves, sub_boxes, samples, sample_tangents, nodes })
    }
}

impl NurbsCache {
    /// Whether leaf `li` may hold a point at squared distance below `thr2` from `p`:
    /// some sub-patch box is nearer than that (a sharper test than the leaf's box).
    #[inline]
    pub(crate) fn leaf_may_beat(&self, li: usize, p: &[f64; 3], thr2: f64) -> bool {
        let first = self.leaves[li].sub_first as usize;
        self.sub_boxes[first..first + LEAF_SUB * LEAF_SUB].iter().any(|b| b.lower_bound2(p) < thr2)
    }

    /// The nearest of leaf `li`'s seed samples to `pa`: squared distance and the
    /// sample's global index.
    #[inline]
    pub(crate) fn nearest_sample(&self, li: usize, pa: &[f64; 3]) -> (f64, usize) {
        const G2: usize = NurbsSurface::SAMPLE_GRID * NurbsSurface::SAMPLE_GRID;
        let smp = &self.samples[G2 * li..G2 * (li + 1)];
        // Distances first (vectorisable), then the least.
        let mut d2 = [0.0f64; G2];
        for (d, x) in d2.iter_mut().zip(smp) {
            let e = [x.p[0] - pa[0], x.p[1] - pa[1], x.p[2] - pa[2]];
            *d = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
        }
        let (mut sd2, mut k) = (d2[0], 0);
        for (i, &d) in d2.iter().enumerate().skip(1) {
            if d < sd2 {
                sd2 = d;
                k = i;
            }
        }
        (sd2, G2 * li + k)
    }

    /// A Newton seed from sample `k` for `pa`: the sample's parameters moved by the
    /// Gauss–Newton step in its tangent plane (free: S_u, S_v are stored), kept inside
    /// the rectangle `within` so that a far query point cannot throw it into another basin.
    #[inline]
    pub(crate) fn tangent_seed(&self, k: usize, pa: &[f64; 3], within: [[f64; 2]; 2]) -> [f64; 2] {
        let (x, [tu, tv]) = (&self.samples[k], &self.sample_tangents[k]);
        let r = [pa[0] - x.p[0], pa[1] - x.p[1], pa[2] - x.p[2]];
        let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (a, b, c) = (dot(tu, tu), dot(tu, tv), dot(tv, tv));
        let (gu, gv) = (dot(tu, &r), dot(tv, &r));
        let det = a * c - b * b;
        if det.is_nan() || det <= 1e-12 * a * c {
            return x.uv;
        }
        let du = (gu * c - gv * b) / det;
        let dv = (gv * a - gu * b) / det;
        [(x.uv[0] + du).clamp(within[0][0], within[0][1]), (x.uv[1] + dv).clamp(within[1][0], within[1][1])]
    }
}

/// Distinct breakpoints of a knot vector inside its domain, ends included.
fn breakpoints(knots: &[f64], p: usize, n: usize) -> Vec<f64> {
    let mut b: Vec<f64> = knots[p..=n].to_vec();
    b.dedup();
    b
}

/// Inserts one knot `t` into a curve of "points" that are rows of homogeneous points
/// (Piegl & Tiller A5.1 with r = 1), returning the new knots and rows.
fn insert_knot(knots: &[f64], p: usize, rows: &[Vec<[f64; 4]>], t: f64) -> (Vec<f64>, Net) {
    let n = rows.len();
    // Span k: knots[k] ≤ t < knots[k + 1]; t is strictly inside the domain here.
    let k = (p..n).rev().find(|&k| knots[k] <= t).unwrap_or(p);
    let s = knots.iter().filter(|&&x| x == t).count();
    let mut out: Net = Vec::with_capacity(n + 1);
    out.extend(rows[..=k - p].iter().cloned());
    for i in k - p + 1..=k - s {
        let alpha = (t - knots[i]) / (knots[i + p] - knots[i]);
        let row = rows[i]
            .iter()
            .zip(&rows[i - 1])
            .map(|(a, b)| std::array::from_fn(|c| alpha * a[c] + (1.0 - alpha) * b[c]))
            .collect();
        out.push(row);
    }
    out.extend(rows[k - s..].iter().cloned());
    let mut kn = knots.to_vec();
    kn.insert(k + 1, t);
    (kn, out)
}

/// Raises every interior breakpoint and every point of `extra` to multiplicity p along
/// the first index of `net`; returns the breakpoints and the Bézier net.
fn to_bezier_u(knots: &[f64], p: usize, mut net: Net, extra: &[f64]) -> (Vec<f64>, Net) {
    let mut knots = knots.to_vec();
    let n = net.len();
    let mut targets = breakpoints(&knots, p, n);
    targets.extend_from_slice(extra);
    targets.sort_by(f64::total_cmp);
    targets.dedup();
    let (a, b) = (knots[p], knots[n]);
    for &t in &targets {
        if t <= a || t >= b {
            continue;
        }
        while knots.iter().filter(|&&x| x == t).count() < p {
            let (k2, n2) = insert_knot(&knots, p, &net, t);
            knots = k2;
            net = n2;
        }
    }
    let bp = breakpoints(&knots, p, net.len());
    (bp, net)
}

fn transpose(net: Net) -> Net {
    let (m, n) = (net.len(), net[0].len());
    (0..n).map(|j| (0..m).map(|i| net[i][j]).collect()).collect()
}

fn to_bezier_v(knots: &[f64], q: usize, net: Net, extra: &[f64]) -> (Vec<f64>, Net) {
    let (bp, t) = to_bezier_u(knots, q, transpose(net), extra);
    (bp, transpose(t))
}

/// The clamped knot vector of a Bézier-form net with breakpoints `bp`.
fn knot_vector(bp: &[f64], p: usize) -> Vec<f64> {
    let mut k = vec![bp[0]; p + 1];
    for &b in &bp[1..bp.len() - 1] {
        k.extend(std::iter::repeat_n(b, p));
    }
    k.extend(std::iter::repeat_n(bp[bp.len() - 1], p + 1));
    k
}

/// Split points for every Bézier segment whose control polygon (worst row) turns by
/// more than [`LEAF_MAX_TURN`].
fn splits(bp: &[f64], p: usize, net: &Net, along_u: bool) -> Vec<f64> {
    let lines = if along_u { net[0].len() } else { net.len() };
    let at = |i: usize, j: usize| -> Vector3 {
        let h = if along_u { net[i][j] } else { net[j][i] };
        Vector3::new(h[0] / h[3], h[1] / h[3], h[2] / h[3])
    };
    let mut out = Vec::new();
    for s in 0..bp.len() - 1 {
        let mut turn: f64 = 0.0;
        for line in 0..lines {
            let mut t = 0.0;
            let mut prev: Option<Vector3> = None;
            for a in 0..p {
                let leg = at(s * p + a + 1, line) - at(s * p + a, line);
                if leg.norm() == 0.0 {
                    continue;
                }
                if let Some(pl) = prev {
                    t += pl.angle(&leg);
                }
                prev = Some(leg);
            }
            turn = turn.max(t);
        }
        let k = ((turn / LEAF_MAX_TURN).ceil() as usize).clamp(1, LEAF_MAX_SPLIT);
        for i in 1..k {
            out.push(bp[s] + (bp[s + 1] - bp[s]) * i as f64 / k as f64);
        }
    }
    out
}

/// De Casteljau at t = ½ of a homogeneous Bézier curve: the two halves' control points.
fn halve(c: &[[f64; 4]]) -> (Vec<[f64; 4]>, Vec<[f64; 4]>) {
    let mut level = c.to_vec();
    let (mut left, mut right) = (vec![level[0]], vec![level[level.len() - 1]]);
    while level.len() > 1 {
        level = level.windows(2).map(|w| std::array::from_fn(|k| 0.5 * (w[0][k] + w[1][k]))).collect();
        left.push(level[0]);
        right.push(level[level.len() - 1]);
    }
    right.reverse();
    (left, right)
}

/// Splits a Bézier net over `u × v` into [`LEAF_SUB`]² sub-nets (row-major in u, v),
/// exactly (halving in homogeneous coordinates is exact for rational patches too).
fn subdivide(net: Net, u: [f64; 2], v: [f64; 2]) -> Vec<([f64; 2], [f64; 2], Net)> {
    // Halve along the first index, `LEAF_SUB` pieces.
    fn split_u(net: Net, u: [f64; 2]) -> Vec<([f64; 2], Net)> {
        let mut pieces = vec![(u, net)];
        while pieces.len() < LEAF_SUB {
            pieces = pieces
                .into_iter()
                .flat_map(|(u, net)| {
                    let cols: Vec<_> = (0..net[0].len()).map(|j| halve(&net.iter().map(|row| row[j]).collect::<Vec<_>>())).collect();
                    let rows = net.len();
                    let l: Net = (0..rows).map(|i| cols.iter().map(|c| c.0[i]).collect()).collect();
                    let r: Net = (0..rows).map(|i| cols.iter().map(|c| c.1[i]).collect()).collect();
                    let m = 0.5 * (u[0] + u[1]);
                    [([u[0], m], l), ([m, u[1]], r)]
                })
                .collect();
        }
        pieces
    }
    let mut out = Vec::with_capacity(LEAF_SUB * LEAF_SUB);
    for (uu, n) in split_u(net, u) {
        for (vv, t) in split_u(transpose(n), v) {
            out.push((uu, vv, transpose(t)));
        }
    }
    out
}

fn make_leaf(u: [f64; 2], v: [f64; 2], pts: &[[f64; 3]], d: &SurfaceDerivs) -> Leaf {
    let (mut alo, mut ahi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for c in pts {
        for k in 0..3 {
            alo[k] = alo[k].min(c[k]);
            ahi[k] = ahi[k].max(c[k]);
        }
    }
    // Oriented box aligned with the tangent plane at the leaf centre: much thinner than
    // the axis-aligned box on a sloped surface. Any frame gives a valid bound.
    let axes = match d.normal() {
        Some(n) => {
            let t = d.du - n * n.dot(&d.du);
            let t = if t.norm() > 0.0 { t.normalize() } else { n.cross(&Vector3::x()).normalize() };
            let b = n.cross(&t);
            [[t.x, t.y, t.z], [b.x, b.y, b.z], [n.x, n.y, n.z]]
        }
        None => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };
    let axes = if axes.iter().flatten().all(|x| x.is_finite()) {
        axes
    } else {
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    };
    let origin = pts[0];
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for c in pts {
        let dd = [c[0] - origin[0], c[1] - origin[1], c[2] - origin[2]];
        for k in 0..3 {
            let t = axes[k][0] * dd[0] + axes[k][1] * dd[1] + axes[k][2] * dd[2];
            lo[k] = lo[k].min(t);
            hi[k] = hi[k].max(t);
        }
    }
    // Widen by the rounding of the projections so the box stays a rigorous bound.
    let scale = (ahi[0] - alo[0]).abs() + (ahi[1] - alo[1]).abs() + (ahi[2] - alo[2]).abs();
    let pad = 8.0 * f64::EPSILON * scale;
    for k in 0..3 {
        lo[k] -= pad;
        hi[k] += pad;
    }
    Leaf { u, v, origin, axes, lo, hi, aabb_lo: alo, aabb_hi: ahi, convex_radius_pos: 0.0, convex_radius_neg: 0.0, normal_spread_tan: f64::INFINITY, sample_slack: 0.0, sub_first: 0 }
}

/// (convex_radius_pos, convex_radius_neg, normal_spread_tan) of a leaf, see [`Leaf`];
/// `axis` is the box's normal axis when it is the centre normal.
fn convexity(eval: &Evaluator, u: [f64; 2], v: [f64; 2], axis: Option<[f64; 3]>) -> (f64, f64, f64) {
    const K: usize = 5;
    let (mut kpos, mut kneg): (f64, f64) = (0.0, 0.0);
    let mut normals = [[None::<Vector3>; K]; K];
    for a in 0..K {
        for b in 0..K {
            let d = eval.eval(u[0] + (u[1] - u[0]) * a as f64 / (K - 1) as f64, v[0] + (v[1] - v[0]) * b as f64 / (K - 1) as f64);
            let (e, f, g) = (d.du.norm_squared(), d.du.dot(&d.dv), d.dv.norm_squared());
            let det = e * g - f * f;
            let n = d.normal();
            let Some(n) = n.filter(|_| det > 1e-24 * e * g && det.is_finite()) else {
                // Singular point: no convexity certificate.
                return (0.0, 0.0, f64::INFINITY);
            };
            normals[a][b] = Some(n);
            // Principal curvatures κ₁ ≥ κ₂ from the mean and Gaussian curvature.
            let (l, m, nn) = (n.dot(&d.duu), n.dot(&d.duv), n.dot(&d.dvv));
            let h = (e * nn - 2.0 * f * m + g * l) / (2.0 * det);
            let k = (l * nn - m * m) / det;
            let disc = (h * h - k).max(0.0).sqrt();
            kpos = kpos.max(h + disc);
            kneg = kneg.max(-(h - disc));
        }
    }
    let radius = |k: f64| if k > 0.0 { 0.5 / k } else { f64::INFINITY };
    let spread = axis.map_or(f64::INFINITY, |ax| {
        let ax = Vector3::from(ax);
        let mut beta: f64 = 0.0;
        for row in &normals {
            for n in row.iter().flatten() {
                beta = beta.max(n.angle(&ax));
            }
        }
        // 1.5 × covers the variation between grid points (the leaf turns < 20°).
        let beta = 1.5 * beta;
        if beta < 80f64.to_radians() { beta.tan() } else { f64::INFINITY }
    });
    (radius(kpos), radius(kneg), spread)
}

/// Median-split bounding-volume hierarchy; reorders `leaves` into tree order.
fn build_bvh(leaves: &mut [Leaf]) -> Vec<BvhNode> {
    fn rec(leaves: &mut [Leaf], offset: usize, nodes: &mut Vec<BvhNode>) {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let (mut clo, mut chi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for l in leaves.iter() {
            for k in 0..3 {
                lo[k] = lo[k].min(l.aabb_lo[k]);
                hi[k] = hi[k].max(l.aabb_hi[k]);
                let c = 0.5 * (l.aabb_lo[k] + l.aabb_hi[k]);
                clo[k] = clo[k].min(c);
                chi[k] = chi[k].max(c);
            }
        }
        let me = nodes.len();
        nodes.push(BvhNode { lo, hi, first: offset as u32, count: leaves.len() as u32 });
        if leaves.len() <= 1 {
            return;
        }
        let axis = (0..3).max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b]))).unwrap_or(0);
        let mid = leaves.len() / 2;
        let key = |l: &Leaf| l.aabb_lo[axis] + l.aabb_hi[axis];
        leaves.select_nth_unstable_by(mid, |a, b| key(a).total_cmp(&key(b)));
        let (left, right) = leaves.split_at_mut(mid);
        rec(left, offset, nodes);
        let r = nodes.len();
        rec(right, offset + mid, nodes);
        nodes[me].first = r as u32;
        nodes[me].count = 0;
    }
    let mut nodes = Vec::with_capacity(2 * leaves.len());
    rec(leaves, 0, &mut nodes);
    nodes
}

// ---------------------------------------------------------------------------------------
// Evaluation.

impl Evaluator {
    /// S and derivatives at (u, v), clamped to the domain.
    #[inline]
    pub(crate) fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        // Monomorphise the basis tables by size so low degrees use tiny stack arrays.
        if let Some(pf) = &self.power {
            // Degrees ≤ 3: the power form, its loops unrolled for the exact degrees.
            return match (self.p, self.q) {
                (3, 3) => self.eval_power::<4, 4>(pf, u, v),
                (2, 2) => self.eval_power::<3, 3>(pf, u, v),
                (1, 1) => self.eval_power::<2, 2>(pf, u, v),
                (2, 1) => self.eval_power::<3, 2>(pf, u, v),
                (1, 2) => self.eval_power::<2, 3>(pf, u, v),
                (3, 1) => self.eval_power::<4, 2>(pf, u, v),
                (1, 3) => self.eval_power::<2, 4>(pf, u, v),
                (3, 2) => self.eval_power::<4, 3>(pf, u, v),
                (2, 3) => self.eval_power::<3, 4>(pf, u, v),
                // Unreachable for degrees ≤ 3; the zero padding makes it exact anyway.
                _ => self.eval_power::<4, 4>(pf, u, v),
            };
        }
        match self.p.max(self.q) + 1 {
            0..=4 => self.eval_n::<4>(u, v),
            5..=6 => self.eval_n::<6>(u, v),
            7..=8 => self.eval_n::<8>(u, v),
            9..=16 => self.eval_n::<16>(u, v),
            _ => self.eval_n::<32>(u, v),
        }
    }

    /// Power-form evaluation; `NU`, `NV` ≥ degree + 1 bound the coefficient loops (the
    /// coefficients beyond the degree are zero).
    #[inline]
    fn eval_power<const NU: usize, const NV: usize>(&self, pf: &PowerForm, u: f64, v: f64) -> SurfaceDerivs {
        let u = u.clamp(self.domain_u[0], self.domain_u[1]);
        let v = v.clamp(self.domain_v[0], self.domain_v[1]);
        // Span: the last breakpoint ≤ u, the last span at the domain's end (and for NaN,
        // which then propagates into the result).
        let iu = pf.bu.partition_point(|&x| x <= u).saturating_sub(1).min(pf.su.len() - 1);
        let iv = pf.bv.partition_point(|&x| x <= v).saturating_sub(1).min(pf.sv.len() - 1);
        let ([mu, hu], [mv, hv]) = (pf.su[iu], pf.sv[iv]);
        let (s, t) = ((u - mu) * hu, (v - mv) * hv);
        let c = &pf.coef[16 * (iu * pf.sv.len() + iv)..][..16];
        // Horner on all four homogeneous components at once (innermost, fixed trip
        // count: vectorises; w is cheap). Rows in t first: R_a, R_a', R_a''.
        type V4 = [f64; 4];
        #[inline(always)]
        fn fma(acc: &mut V4, x: f64, add: &V4, m: f64) {
            for k in 0..4 {
                acc[k] = acc[k] * x + m * add[k];
            }
        }
        let mut r = [[[0.0f64; 4]; 3]; NU];
        for a in 0..NU {
            let (mut f0, mut f1, mut f2) = ([0.0; 4], [0.0; 4], [0.0; 4]);
            for b in (0..NV).rev() {
                fma(&mut f2, t, &f1, 2.0);
                fma(&mut f1, t, &f0, 1.0);
                fma(&mut f0, t, &c[a * 4 + b], 1.0);
            }
            r[a] = [f0, f1, f2];
        }
        // Then in s: h = A, A_s, A_t, A_ss, A_st, A_tt (scaled to u, v below).
        let (mut f0, mut f1, mut f2) = ([0.0; 4], [0.0; 4], [0.0; 4]);
        let (mut g0, mut g1, mut e0) = ([0.0; 4], [0.0; 4], [0.0; 4]);
        for a in (0..NU).rev() {
            fma(&mut f2, s, &f1, 2.0);
            fma(&mut f1, s, &f0, 1.0);
            fma(&mut f0, s, &r[a][0], 1.0);
            fma(&mut g1, s, &g0, 1.0);
            fma(&mut g0, s, &r[a][1], 1.0);
            fma(&mut e0, s, &r[a][2], 1.0);
        }
        let sc = |x: V4, m: f64| -> V4 { std::array::from_fn(|k| x[k] * m) };
        let h = [f0, sc(f1, hu), sc(g0, hv), sc(f2, hu * hu), sc(g1, hu * hv), sc(e0, hv * hv)];
        let vec = |x: &[f64; 4]| Vector3::new(x[0], x[1], x[2]);
        if !self.rational {
            return SurfaceDerivs {
                point: Point3::from(vec(&h[0])),
                du: vec(&h[1]),
                dv: vec(&h[2]),
                duu: vec(&h[3]),
                duv: vec(&h[4]),
                dvv: vec(&h[5]),
            };
        }
        quotient(&h)
    }

    fn eval_n<const N: usize>(&self, u: f64, v: f64) -> SurfaceDerivs {
        let (p, q) = (self.p, self.q);
        let u = u.clamp(self.domain_u[0], self.domain_u[1]);
        let v = v.clamp(self.domain_v[0], self.domain_v[1]);
        let su = find_span(&self.knots_u, p, self.count_u, u);
        let sv = find_span(&self.knots_v, q, self.count_v, v);
        let nu = ders_basis::<N>(&self.knots_u, su, u, p);
        let nv = ders_basis::<N>(&self.knots_v, sv, v, q);
        self.combine::<N, N>(p, q, su, sv, &nu, &nv)
    }

    /// Tensor-product sums of the basis values with the control net, then the rational
    /// quotient rule.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn combine<const NU: usize, const NV: usize>(
        &self,
        p: usize,
        q: usize,
        su: usize,
        sv: usize,
        nu: &[[f64; NU]; 3],
        nv: &[[f64; NV]; 3],
    ) -> SurfaceDerivs {
        // a[0] = A, a[1] = A_u, a[2] = A_v, a[3] = A_uu, a[4] = A_uv, a[5] = A_vv
        // of the homogeneous surface; only the (p+1)(q+1) nonzero terms are visited.
        let mut a = [[0.0f64; 4]; 6];
        for i in 0..=p {
            let start = (su - p + i) * self.count_v + (sv - q);
            let row = &self.pw[start..start + q + 1];
            let (mut s0, mut s1, mut s2) = ([0.0f64; 4], [0.0f64; 4], [0.0f64; 4]);
            for (j, pt) in row.iter().enumerate() {
                let (b0, b1, b2) = (nv[0][j], nv[1][j], nv[2][j]);
                for c in 0..4 {
                    s0[c] += b0 * pt[c];
                    s1[c] += b1 * pt[c];
                    s2[c] += b2 * pt[c];
                }
            }
            let (n0, n1, n2) = (nu[0][i], nu[1][i], nu[2][i]);
            for c in 0..4 {
                a[0][c] += n0 * s0[c];
                a[1][c] += n1 * s0[c];
                a[2][c] += n0 * s1[c];
                a[3][c] += n2 * s0[c];
                a[4][c] += n1 * s1[c];
                a[5][c] += n0 * s2[c];
            }
        }
        quotient(&a)
    }
}

/// S and its derivatives from the homogeneous ones `a` (A, A_u, A_v, A_uu, A_uv, A_vv).
#[inline(always)]
fn quotient(a: &[[f64; 4]; 6]) -> SurfaceDerivs {
    let vec = |x: &[f64; 4]| Vector3::new(x[0], x[1], x[2]);
    let (w, wu, wv, wuu, wuv, wvv) = (a[0][3], a[1][3], a[2][3], a[3][3], a[4][3], a[5][3]);
    let iw = 1.0 / w;
    // Quotient rule (P&T Eq. 4.20): S = A / w and its derivatives.
    let s = vec(&a[0]) * iw;
    let su_ = (vec(&a[1]) - s * wu) * iw;
    let sv_ = (vec(&a[2]) - s * wv) * iw;
    let suu = (vec(&a[3]) - su_ * (2.0 * wu) - s * wuu) * iw;
    let suv = (vec(&a[4]) - su_ * wv - sv_ * wu - s * wuv) * iw;
    let svv = (vec(&a[5]) - sv_ * (2.0 * wv) - s * wvv) * iw;
    SurfaceDerivs { point: Point3::from(s), du: su_, dv: sv_, duu: suu, duv: suv, dvv: svv }
}

/// Knot span index (P&T A2.1): the nonempty span `[knots[s], knots[s+1])` holding `u`,
/// the last span for `u` at the domain's end. Never out of range, even for NaN.
#[inline]
fn find_span(knots: &[f64], p: usize, n: usize, u: f64) -> usize {
    if u >= knots[n] {
        return n - 1;
    }
    let (mut lo, mut hi) = (p, n);
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if u < knots[mid] {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    lo
}

/// Nonzero basis functions N_{span−p+r, p}(u) and their first and second derivatives
/// (P&T A2.3 with n = 2), `out[k][r]` for derivative k. `N ≥ p + 1`. Always inlined so
/// that a constant `p` unrolls every loop.
#[inline(always)]
fn ders_basis<const N: usize>(knots: &[f64], span: usize, u: f64, p: usize) -> [[f64; N]; 3] {
    let mut ndu = [[0.0f64; N]; N];
    let mut left = [0.0f64; N];
    let mut right = [0.0f64; N];
    ndu[0][0] = 1.0;
    for j in 1..=p {
        left[j] = u - knots[span + 1 - j];
        right[j] = knots[span + j] - u;
        let mut saved = 0.0;
        for r in 0..j {
            // Lower triangle: knot differences; upper triangle: basis functions.
            ndu[j][r] = right[r + 1] + left[j - r];
            let temp = ndu[r][j - 1] / ndu[j][r];
            ndu[r][j] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        ndu[j][j] = saved;
    }
    let mut ders = [[0.0f64; N]; 3];
    for j in 0..=p {
        ders[0][j] = ndu[j][p];
    }
    let nd = p.min(2);
    let mut a = [[0.0f64; N]; 2];
    for r in 0..=p {
        let (mut s1, mut s2) = (0usize, 1usize);
        a[0][0] = 1.0;
        for k in 1..=nd {
            let mut d = 0.0;
            let rk = r as isize - k as isize;
            let pk = p - k;
            if r >= k {
                let rk = rk as usize;
                a[s2][0] = a[s1][0] / ndu[pk + 1][rk];
                d = a[s2][0] * ndu[rk][pk];
            }
            let j1 = if rk >= -1 { 1 } else { (-rk) as usize };
            let j2 = if r as isize - 1 <= pk as isize { k - 1 } else { p - r };
            for j in j1..=j2 {
                let idx = (rk + j as isize) as usize;
                a[s2][j] = (a[s1][j] - a[s1][j - 1]) / ndu[pk + 1][idx];
                d += a[s2][j] * ndu[idx][pk];
            }
            if r <= pk {
                a[s2][k] = -a[s1][k - 1] / ndu[pk + 1][r];
                d += a[s2][k] * ndu[r][pk];
            }
            ders[k][r] = d;
            std::mem::swap(&mut s1, &mut s2);
        }
    }
    let mut f = p as f64;
    for (k, row) in ders.iter_mut().enumerate().take(nd + 1).skip(1) {
        for x in row.iter_mut().take(p + 1) {
            *x *= f;
        }
        f *= (p - k) as f64;
    }
    ders
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wavy() -> NurbsSurface {
        let n = 16;
        let mut k = vec![0.0; 4];
        k.extend((1..13).map(|i| i as f64 / 13.0));
        k.extend(vec![1.0; 4]);
        let mut cps = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (1000.0 * i as f64 / 15.0, 1000.0 * j as f64 / 15.0);
                let z = 60.0 * (std::f64::consts::TAU * x / 400.0).sin() * (std::f64::consts::TAU * y / 550.0).cos();
                cps.push(Point3::new(x, y, z));
            }
        }
        NurbsSurface::try_new(3, 3, k.clone(), k, n, n, cps, None).unwrap()
    }

    #[test]
    fn leaf_boxes_contain_their_patches() {
        let s = wavy();
        let c = s.cache();
        for l in &c.leaves {
            for a in 0..=10 {
                for b in 0..=10 {
                    let u = l.u[0] + (l.u[1] - l.u[0]) * a as f64 / 10.0;
                    let v = l.v[0] + (l.v[1] - l.v[0]) * b as f64 / 10.0;
                    let p = s.eval(u, v).point;
                    let lb = l.lower_bound2(&[p.x, p.y, p.z]);
                    assert!(lb <= 1e-20, "leaf {:?}×{:?} misses S({u}, {v}): {lb}", l.u, l.v);
                }
            }
        }
    }

    #[test]
    fn sub_boxes_contain_their_sub_patches_and_power_form_matches_recurrence() {
        // Also rational: halving in homogeneous coordinates must stay exact.
        let base = wavy();
        let w: Vec<f64> = (0..base.control_points.len()).map(|k| 0.5 + (k as f64 * 0.37).sin().abs()).collect();
        let rational = NurbsSurface::try_new(3, 3, base.knots_u.clone(), base.knots_v.clone(), 16, 16, base.control_points.clone(), Some(w)).unwrap();
        for s in [base, rational] {
            let c = s.cache();
            for (li, l) in c.leaves.iter().enumerate() {
                let first = l.sub_first as usize;
                for a in 0..=12 {
                    for b in 0..=12 {
                        let u = l.u[0] + (l.u[1] - l.u[0]) * a as f64 / 12.0;
                        let v = l.v[0] + (l.v[1] - l.v[0]) * b as f64 / 12.0;
                        let p = s.eval(u, v).point;
                        let pa = [p.x, p.y, p.z];
                        // The sub-patch holding (u, v) (row-major in u, v) contains S(u, v).
                        let iu = ((a * LEAF_SUB) / 12).min(LEAF_SUB - 1);
                        let iv = ((b * LEAF_SUB) / 12).min(LEAF_SUB - 1);
                        let lb = c.sub_boxes[first + iu * LEAF_SUB + iv].lower_bound2(&pa);
                        assert!(lb <= 1e-20, "leaf {li} sub ({iu}, {iv}) misses S({u}, {v}): {lb}");
                        assert!(c.leaf_may_beat(li, &pa, 1e-18));
                    }
                }
            }
            // The power form (degree ≤ 3) against the B-spline recurrence (A2.3).
            let e = &c.eval;
            for k in 0..500 {
                let (u, v) = ((k as f64 * 0.618_034) % 1.0, (k as f64 * 0.414_214) % 1.0);
                let a = e.eval(u, v);
                let b = e.eval_n::<4>(u, v);
                let pairs = [(a.point.coords, b.point.coords), (a.du, b.du), (a.dv, b.dv), (a.duu, b.duu), (a.duv, b.duv), (a.dvv, b.dvv)];
                // Derivative k scales as size·13^k (13 spans); both forms round at
                // ~1e-15 of that.
                for (o, (x, y)) in pairs.iter().enumerate() {
                    let scale = s.size() * 13f64.powi([0, 1, 1, 2, 2, 2][o]);
                    assert!((x - y).norm() <= 1e-12 * scale, "derivative {o} at ({u}, {v}): {x} vs {y}");
                }
            }
        }
    }
}
