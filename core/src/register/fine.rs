//! Fine registration: least-squares point-to-surface alignment of a cloud onto a model's
//! exact faces (the paper's Eq. 1–19, with the complete gradient in closed form).
//!
//! The residual of point i is the signed distance `r_i = d(q_i)` of `q_i = R·p_i + t` to
//! the exact face it is assigned to. Its gradient with respect to `q` is the face's outward
//! unit normal `n_i` at the foot point, *exactly*: the foot point `S(u_c, v_c)` moves
//! tangentially when `q` moves (`S_u·n = S_v·n = 0` and `(q − S) ∥ n`), so the terms with
//! `∂u_c/∂ξ`, `∂v_c/∂ξ` of the paper's Eq. 16–17 drop out of the distance's derivative.
//! Under a left-multiplied incremental rotation `ω` about the model origin and a
//! translation `δt`, `q → exp([ω]ₓ)·q + δt`, the Jacobian row is therefore
//!
//! ```text
//! ∂r_i/∂(ω, δt) = n_iᵀ [ −[q_i]ₓ | I ] = [ (q_i × n_i)ᵀ, n_iᵀ ]
//! ```
//!
//! ([`distance_jacobian`]). A point beyond its face's trim is measured to the trim
//! boundary; its gradient is then the unit vector from the boundary foot point to the
//! point, exact for the same reason (the foot slides along the boundary curve).
//!
//! The minimisation is Gauss–Newton with Levenberg–Marquardt damping (Marquardt's
//! diagonal scaling; steps accepted only if they lower the weighted sum of squares
//! `Σ w_i r_i²` with the weights frozen at the current pose, λ adapted ×10 / ÷10),
//! iteratively reweighted (Huber or Tukey weights re-estimated every iteration) to shed
//! missing data, particles and burrs, then a plain least-squares pass on the inliers.
//!
//! # Robust weights relative to each face's population
//! A systematic offset of a whole face — a part 11 µm thicker than nominal, a bore 1 µm
//! wider — is a size or form deviation to be *measured*, not an outlier: after a
//! least-squares fit such a face sits several µm off nominal while the others fit to the
//! noise, and a scale taken over all residuals would reject the whole face, leave the pose
//! weakly determined along its normal and hide the very deviation the report is for.
//! Outliers are points far from *their own face's* population (particles, burrs,
//! missing-data artefacts, scattered noise). So the weight of point i on face f is taken at
//! the face-centred standardised residual
//!
//! ```text
//! u_i = (r_i − m_f) / s,   m_f = median{ r_j : j on f },   s = 1.4826 · median_i |r_i − m_f(i)|
//! ```
//!
//! (faces with fewer than 8 usable points are centred at `m_f = 0`, the global rule; `s`
//! is floored at 1e-9 of the coordinates' extent, below which data count as noise-free). Only the weights and the inlier mask use `u_i`: the
//! Gauss–Newton residuals and the Jacobian stay the plain signed distances, so every phase
//! still minimises `Σ w_i r_i²` and the final plain least-squares pass on the inliers gives
//! the unbiased least-squares pose. Because the residuals carry a face's offset while the
//! weights do not, weights that vary across an offset face would exert a torque on the
//! pose that grows with a tilt of it; Tukey's phase therefore uses its cut-off as a hard
//! rejection with full weight inside (Huber's weight is flat within k scales anyway), so
//! its fixed point is least squares on the points within `c·s` of their face's median. For a part with a face offset that pose is the
//! least-squares compromise, as in the paper: the 11 µm of extra thickness of the as-built
//! gear is split between its top and bottom faces (+5.5 µm each, equal areas), which is
//! how its deviation map reports it. Convergence follows the paper's Eq. 8: the relative gradient
//! `√(gᵀH⁻¹g / f)` — the fraction of the weighted residual that one more Gauss–Newton step
//! could remove — or the step (largest displacement of any cloud point) falls below its
//! tolerance; Eq. 9 holds by construction (`JᵀWJ` is positive definite or the problem is
//! reported as [`CoreError::Unconstrained`]).
//!
//! # Speed
//! The normal equations are a rayon map-reduce of fixed-size 6×6 / 6 sums over chunks,
//! added in chunk order (the result does not depend on the thread count). Faces are
//! re-queried (`ClosestFace::closest`, the expensive call) only every
//! [`RegisterOptions::reassign_every`] iterations and only once the points have moved
//! enough to matter, the search bounded by the distance to the face assigned so far; in
//! between, points are projected onto their assigned face. Clouds of more than 4 ×
//! 16 384 points are registered coarse to fine: the robust phases first run on a stride
//! subsample, then the full cloud starts from that pose — inside its noise — takes its
//! inliers at the subsample's robust scale and needs about one re-query and a few
//! least-squares iterations.
use super::{ClosestFace, Correspondence};
use crate::deviation::{Exclusion, PointAccounting};
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::{Cholesky, Isometry3, Matrix3, Matrix6, SymmetricEigen, Translation3, UnitQuaternion, Vector6};
use rayon::prelude::*;

/// Names of the six rigid parameters in the order used everywhere in this module:
/// rotations about the model x, y, z axes through the model origin, then translations.
pub const DOF_NAMES: [&str; 6] = ["rx", "ry", "rz", "tx", "ty", "tz"];

/// Consistency factor turning a median absolute residual into a standard deviation for
/// Gaussian data (1 / Φ⁻¹(3/4)).
const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Tukey's biweight constant for 95 % Gaussian efficiency; also the inlier cut-off (in MAD
/// scales) used after a Huber-only fit.
const TUKEY_C: f64 = 4.685;

/// Huber's constant for 95 % Gaussian efficiency.
const HUBER_K: f64 = 1.345;

/// Robust loss of the iteratively reweighted fit. Constants are in units of the robust
/// scale `s = 1.4826 · median |r_i − m_f(i)|` of the face-centred residuals (`m_f` the
/// median residual of face f; see the module documentation), re-estimated every
/// iteration; weights are taken at `(r_i − m_f(i)) / s`, so a whole face offset from
/// nominal is measured, not rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Robust {
    /// Plain least squares on every point within the correspondence distance.
    None,
    /// Huber: weight 1 for `|u| ≤ k`, `k/|u|` beyond, `u` the face-centred standardised
    /// residual (never rejects a point; after the fit, points beyond 4.685 scales from
    /// their face's median are not inliers of the final least-squares pass).
    Huber {
        /// Threshold in robust scales (1.345: 95 % efficiency on Gaussian data).
        k: f64,
    },
    /// Tukey's biweight cut-off: points more than `c·s` from their face's median
    /// (`|u| > c`) are outliers, weight 0; inside, the fit keeps them at full weight rather
    /// than the biweight's `(1 − (u/c)²)²` taper, which on a face offset from nominal turns
    /// a small pose tilt into a growing torque (see the module documentation).
    /// Redescending, so it needs a start near the solution.
    Tukey {
        /// Cut-off in robust scales (4.685: 95 % efficiency on Gaussian data).
        c: f64,
    },
    /// The default: Huber (convex, safe from a rough start) for up to `huber_iterations`
    /// iterations or until it converges, then Tukey to reject outliers completely.
    HuberThenTukey {
        /// Huber threshold in robust scales.
        k: f64,
        /// Tukey cut-off in robust scales.
        c: f64,
        /// Largest number of Huber iterations before switching to Tukey.
        huber_iterations: usize,
    },
}

impl Default for Robust {
    /// `HuberThenTukey { k: 1.345, c: 4.685, huber_iterations: 10 }`.
    fn default() -> Self {
        Robust::HuberThenTukey { k: HUBER_K, c: TUKEY_C, huber_iterations: 10 }
    }
}

/// Options of [`register`].
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterOptions {
    /// Largest number of Gauss–Newton iterations (linearisations), all phases together.
    pub max_iterations: usize,
    /// Convergence on the gradient (the paper's Eq. 8), dimensionless: stop when
    /// `√(gᵀH⁻¹g / f) ≤ gradient_tolerance`, `g = JᵀWr`, `H = JᵀWJ`, `f = rᵀWr`.
    pub gradient_tolerance: f64,
    /// Convergence on the step (µm): stop when the Gauss–Newton step moves no cloud point
    /// by more than this (bound `|ω|·max|q| + |δt|` for the step as an increment ω, δt
    /// about the model origin).
    pub step_tolerance: f64,
    /// Points farther than this (µm) from every face are ignored; `None` = no limit.
    pub max_correspondence_distance: Option<f64>,
    /// Robust loss (default: Huber first, then Tukey; see [`Robust::HuberThenTukey`]).
    pub robust: Robust,
    /// After the robust fit, a plain (a-priori weighted) least-squares pass on the inliers;
    /// its residuals give `sigma0` and the covariance. Default true.
    pub final_least_squares: bool,
    /// Locked degrees of freedom, in [`DOF_NAMES`] order. The pose is parametrised
    /// relative to the initial one, `R = exp([θ]ₓ)·R₀`, `t = t₀ + τ`, X = (θ, τ); a locked
    /// parameter of X stays exactly zero, so a locked translation keeps its initial value
    /// and a locked rotation axis gets no rotation component.
    pub locked: [bool; 6],
    /// A-priori weight of each point (≥ 0, one per point); `None` = all 1. A point of
    /// weight w counts as w points of unit weight; `sigma0` is then the standard
    /// deviation of unit weight.
    pub weights: Option<Vec<f64>>,
    /// Re-query the nearest face of every point (`ClosestFace::closest`) every this many
    /// iterations, ≥ 1; in between, points are projected onto their assigned face
    /// (`project_onto_face`). A re-query is skipped while the points have moved less than
    /// the step tolerance (or a quarter of the robust scale) since the last one, and is always
    /// made before convergence is accepted after such a move.
    pub reassign_every: usize,
    /// What to do when the data leave a motion of the pose undetermined — a sphere's
    /// rotations about its centre, a single cylinder's rotation about and slide along its
    /// axis: `false` (the default) fails with [`CoreError::Unconstrained`]; `true` holds
    /// those motions at the initial pose (Gauss–Newton steps and the covariance are taken
    /// on the determined subspace, the minimum-norm solution) and names them in
    /// [`Registration::held_dofs`]. The deviations do not depend on a held motion: it
    /// moves no point off the surfaces.
    pub hold_unconstrained: bool,
}

impl Default for RegisterOptions {
    /// 100 iterations; gradient tolerance 1e-10; step tolerance 1e-3 µm (1 nm — with the
    /// quadratic convergence near the solution and the last sub-tolerance step taken, exact
    /// data come out to rounding); no correspondence limit; Huber then Tukey; a final
    /// least-squares pass; nothing locked; unit weights; re-query faces every 2 iterations.
    fn default() -> Self {
        RegisterOptions {
            max_iterations: 100,
            gradient_tolerance: 1e-10,
            step_tolerance: 1e-3,
            max_correspondence_distance: None,
            robust: Robust::default(),
            final_least_squares: true,
            locked: [false; 6],
            weights: None,
            reassign_every: 2,
            hold_unconstrained: false,
        }
    }
}

/// Result of [`register`].
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// The rigid transform mapping cloud points into the model frame, `p' = R·p + t`.
    pub transform: Isometry3<f64>,
    /// Root mean square of the final signed distances over the inliers (µm).
    pub rms: f64,
    /// Gauss–Newton iterations (linearisations) made.
    pub iterations: usize,
    /// Whether the last phase met the gradient or step tolerance.
    pub converged: bool,
    /// Number of input points.
    pub points: usize,
    /// Number of inliers: points used with positive weight in the final pass.
    pub inliers: usize,
    /// Covariance of the six pose parameters in [`DOF_NAMES`] order, `σ₀²(JᵀWJ)⁻¹` at the
    /// solution: a left perturbation `q → exp([ω]ₓ)·q + δt` of the registered cloud,
    /// rotation `ω` (rad) about the model origin, translation `δt` (µm). With locked
    /// parameters it is that of the free ones mapped into these coordinates.
    pub covariance: Matrix6<f64>,
    /// Standard uncertainty of the rotation about x, y, z (µrad).
    pub rotation_sigma_urad: [f64; 3],
    /// Standard uncertainty of the translation along x, y, z (µm).
    pub translation_sigma_um: [f64; 3],
    /// A-posteriori standard deviation of unit weight (µm): `√(Σ w r² / (n − u))` over the
    /// final pass, u the number of free parameters.
    pub sigma0: f64,
    /// Per input point: used in the final pass.
    pub inlier: Vec<bool>,
    /// Per input point: the face it was last assigned to (`None` when no face lies within
    /// the correspondence distance).
    pub faces: Vec<Option<u32>>,
    /// Per input point: `None` for an inlier, else why the final pass left it out.
    pub exclusions: Vec<Option<Exclusion>>,
    /// The counts of [`Registration::exclusions`]: every input point used (`used ==
    /// inliers`) or excluded under one reason.
    pub accounting: PointAccounting,
    /// Degrees of freedom the data left undetermined, held at the initial pose (only with
    /// [`RegisterOptions::hold_unconstrained`]; empty otherwise), named as in
    /// [`CoreError::Unconstrained`]: the parameters with a large share in a motion that
    /// changes no distance, in the covariance's coordinates. Their entries in
    /// `rotation_sigma_urad` / `translation_sigma_um` are NaN (not estimated); the
    /// covariance is the pseudo-inverse on the determined subspace, zero along the held
    /// motions.
    pub held_dofs: Vec<String>,
}

/// The Jacobian row of the signed distance of `q` (model frame) to its correspondence `c`
/// with respect to a left-multiplied incremental rotation about the model origin and a
/// translation, in [`DOF_NAMES`] order: `gᵀ[−[q]ₓ | I] = [(q × g)ᵀ, gᵀ]`, where `g` is the
/// gradient of the distance — the outward normal, or for a foot point on the trim
/// boundary the signed unit vector from the foot point to `q`.
///
/// # Example
/// ```
/// use mesometry_core::register::{distance_jacobian, Correspondence};
/// use mesometry_core::{Point3, Vector3};
/// // A point 2 µm above the plane z = 0, at x = 3.
/// let c = Correspondence { face: 0, foot_point: Point3::new(3.0, 0.0, 0.0), normal: Vector3::z(),
///                          signed_distance: 2.0, uv: [3.0, 0.0], on_boundary: false };
/// let row = distance_jacobian(&Point3::new(3.0, 0.0, 2.0), &c);
/// // Rotating about y by ω lowers z at x = 3 by 3ω; translating along z raises it.
/// assert_eq!(row, [0.0, -3.0, 0.0, 0.0, 0.0, 1.0]);
/// ```
pub fn distance_jacobian(q: &Point3, c: &Correspondence) -> [f64; 6] {
    let g = distance_gradient(q, c);
    let m = q.coords.cross(&g);
    [m.x, m.y, m.z, g.x, g.y, g.z]
}

/// Gradient of the signed distance with respect to the point.
fn distance_gradient(q: &Point3, c: &Correspondence) -> Vector3 {
    if c.on_boundary {
        let d = q - c.foot_point;
        let l = d.norm();
        // Below rounding of the coordinates the direction is meaningless; the face normal
        // is then the limit from inside the trim.
        if l > 1e-12 * (1.0 + q.coords.norm()) && c.signed_distance != 0.0 {
            return d * (c.signed_distance.signum() / l);
        }
    }
    c.normal
}

/// Distance (µm) beyond a face's edge below which a boundary foot point still counts
/// (points exactly on an edge, up to rounding).
const EDGE_TOLERANCE: f64 = 1e-6;

/// Largest number of nearest-face re-assignments in one phase (see `reassignments`).
const MAX_REASSIGNMENTS: usize = 12;

/// Iterations of a phase during which the robust weights are re-estimated (see the
/// phase loop).
const MAX_REWEIGHTINGS: usize = 25;

/// Per-point state at one pose.
#[derive(Debug, Clone, Copy)]
struct Pt {
    /// Transformed point (model frame).
    q: [f64; 3],
    /// Gradient of the distance.
    g: [f64; 3],
    /// Signed distance.
    r: f64,
    /// Has a face and a finite residual.
    counted: bool,
}

const EMPTY: Pt = Pt { q: [0.0; 3], g: [0.0; 3], r: 0.0, counted: false };

/// The loss of one phase.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Loss {
    Ls,
    Huber(f64),
    Tukey(f64),
}

impl Loss {
    /// IRLS weight at standardised residual `u`.
    fn weight(self, u: f64) -> f64 {
        match self {
            Loss::Ls => 1.0,
            Loss::Huber(k) => {
                let a = u.abs();
                if a <= k {
                    1.0
                } else {
                    k / a
                }
            }
            Loss::Tukey(c) => {
                let z = u / c;
                if z.abs() < 1.0 {
                    let w = 1.0 - z * z;
                    w * w
                } else {
                    0.0
                }
            }
        }
    }
    /// The weight the solver gives a point at face-centred standardised residual `u`:
    /// [`Loss::weight`], except that Tukey's keeps only its rejection — 1 inside the
    /// cut-off, 0 beyond. The residuals of the fit are the plain distances, so on a face
    /// offset from nominal as a whole (r ≈ m_f ≠ 0) weights that vary across the face
    /// exert a torque `m_f·Σ w_i ∂r_i/∂θ`; a pose tilt spreads the face's centred
    /// residuals, the biweight's taper then concentrates the weight where the tilt brings
    /// the face closest to its median, and the torque grows with the tilt (seen on the
    /// 161 µm gear: the top and bottom faces' spread went from 0.3 to 2.3 µm in six
    /// iterations and never settled). A flat weight inside the cut-off has no such
    /// feedback while the spread is below it, and its fixed point is least squares on the
    /// points within the cut-off — what the final pass computes. Huber's weight is 1 within
    /// k scales and tapers only in the tails, where it is kept.
    fn fit_weight(self, u: f64) -> f64 {
        match self {
            Loss::Tukey(c) => {
                if u.abs() < c {
                    1.0
                } else {
                    0.0
                }
            }
            _ => self.weight(u),
        }
    }
    /// ρ(u), with ρ'(u) = u·w(u): the loss whose IRLS weight [`Loss::weight`] is. The
    /// solver's acceptance test is the frozen-weight sum of squares (the weights are taken
    /// at face-centred residuals while the cost is in the plain ones, so Σρ is not the
    /// objective); ρ stays as the unit tests' check of the weights.
    #[cfg(test)]
    fn rho(self, u: f64) -> f64 {
        match self {
            Loss::Ls => 0.5 * u * u,
            Loss::Huber(k) => {
                let a = u.abs();
                if a <= k {
                    0.5 * u * u
                } else {
                    k * a - 0.5 * k * k
                }
            }
            Loss::Tukey(c) => {
                let z = (u / c).abs().min(1.0);
                let w = 1.0 - z * z;
                c * c / 6.0 * (1.0 - w * w * w)
            }
        }
    }
    /// Residuals beyond this many scales are not inliers after the phase.
    fn cutoff(self) -> f64 {
        match self {
            Loss::Ls => f64::INFINITY,
            Loss::Huber(_) => TUKEY_C,
            Loss::Tukey(c) => c,
        }
    }
}

/// Normal equations of the increment parametrisation, summed over one evaluation.
#[derive(Debug, Clone, Copy)]
struct Acc {
    /// Upper triangle of JᵀWJ, row-major.
    a: [f64; 21],
    /// JᵀWr.
    b: [f64; 6],
    /// Frozen-weight cost Σ w·min(r², dmax²) (clamped to stay continuous when a point
    /// crosses the correspondence distance between two evaluations).
    cost: f64,
    /// Σ w r² over points of positive weight.
    wss: f64,
    /// Σ r² over points of positive weight.
    ss: f64,
    /// Points of positive weight.
    n: usize,
    /// Largest |q| over the counted points.
    reach: f64,
}

impl Acc {
    const ZERO: Acc = Acc { a: [0.0; 21], b: [0.0; 6], cost: 0.0, wss: 0.0, ss: 0.0, n: 0, reach: 0.0 };
    fn add(&mut self, o: &Acc) {
        for k in 0..21 {
            self.a[k] += o.a[k];
        }
        for k in 0..6 {
            self.b[k] += o.b[k];
        }
        self.cost += o.cost;
        self.wss += o.wss;
        self.ss += o.ss;
        self.n += o.n;
        self.reach = self.reach.max(o.reach);
    }
    fn matrix(&self) -> Matrix6<f64> {
        let mut m = Matrix6::zeros();
        let mut k = 0;
        for i in 0..6 {
            for j in i..6 {
                m[(i, j)] = self.a[k];
                m[(j, i)] = self.a[k];
                k += 1;
            }
        }
        m
    }
}

/// What one accumulation pass sees of the problem.
struct Ctx<'a> {
    apriori: Option<&'a [f64]>,
    dmax: f64,
}

const CHUNK: usize = 4096;

/// Frozen-weight cost (and, with `normal`, the normal equations) over the points, `w` the
/// per-point weights (a-priori × robust, 0 = not used) — deterministic: chunk sums are
/// computed in parallel and added in order.
fn accumulate(pts: &[Pt], w: &[f64], ctx: &Ctx, normal: bool) -> Acc {
    let d2 = ctx.dmax * ctx.dmax;
    let parts: Vec<Acc> = pts
        .par_chunks(CHUNK)
        .zip(w.par_chunks(CHUNK))
        .map(|(chunk, wc)| {
            let mut acc = Acc::ZERO;
            for (pt, &w) in chunk.iter().zip(wc) {
                if !pt.counted {
                    continue;
                }
                acc.reach = acc.reach.max((pt.q[0] * pt.q[0] + pt.q[1] * pt.q[1] + pt.q[2] * pt.q[2]).sqrt());
                if w <= 0.0 {
                    continue;
                }
                let r = pt.r;
                acc.cost += w * (r * r).min(d2);
                if r.abs() > ctx.dmax {
                    continue;
                }
                acc.wss += w * r * r;
                acc.ss += r * r;
                acc.n += 1;
                if normal {
                    let (q, g) = (pt.q, pt.g);
                    let row = [
                        q[1] * g[2] - q[2] * g[1],
                        q[2] * g[0] - q[0] * g[2],
                        q[0] * g[1] - q[1] * g[0],
                        g[0],
                        g[1],
                        g[2],
                    ];
                    let mut idx = 0;
                    for x in 0..6 {
                        let wx = w * row[x];
                        acc.b[x] += wx * r;
                        for y in x..6 {
                            acc.a[idx] += wx * row[y];
                            idx += 1;
                        }
                    }
                }
            }
            acc
        })
        .collect();
    let mut total = Acc::ZERO;
    for p in &parts {
        total.add(p);
    }
    total
}

/// Faces with fewer usable points than this are centred at 0 (the global rule): the
/// median of a handful of residuals is itself noise, and a face that small cannot hide
/// many points either way.
const MIN_FACE_POINTS: usize = 8;

/// The residual populations at one pose: each face's robust location and the robust scale
/// of the face-centred residuals.
struct Population {
    /// Per face: the median residual of its usable points (0 below [`MIN_FACE_POINTS`]).
    centre: Vec<f64>,
    /// `1.4826 · median |r_i − m_f(i)|` over the usable points; `None` without any.
    scale: Option<f64>,
}

impl Population {
    /// The face-centred residual of a point.
    fn centred(&self, p: &Pt, face: Option<u32>) -> f64 {
        p.r - face.and_then(|f| self.centre.get(f as usize)).copied().unwrap_or(0.0)
    }
}

/// A point enters the statistics and the fit: a face, a finite residual within the
/// correspondence distance, in the mask, positive a-priori weight.
fn usable(i: usize, p: &Pt, mask: Option<&[bool]>, ctx: &Ctx) -> bool {
    p.counted && p.r.abs() <= ctx.dmax && mask.is_none_or(|m| m[i]) && ctx.apriori.is_none_or(|w| w[i] > 0.0)
}

/// Per-face medians (a counting sort by face, then one `select_nth_unstable` per face, in
/// parallel — the values do not depend on the order) and the MAD scale of the
/// face-centred residuals, both over the usable points of a deterministic stride
/// subsample of at most ~200k points: the scale's relative error is then < 1 %, a face's
/// median error ≈ 1.25·σ/√(its sampled points), a few hundredths of σ on the gear. Medians
/// are the upper middle element for even counts. Faces whose residuals do not cluster
/// (own MAD scale above [`FACE_SPREAD_LIMIT`] global ones, the global one floored at
/// `scale_floor`) keep the centre 0. The scale is that of the residuals centred on every
/// face's median, taken before that test (a face that fails it is rare and small).
fn population(
    pts: &[Pt],
    faces: &[Option<u32>],
    nf: usize,
    mask: Option<&[bool]>,
    ctx: &Ctx,
    scale_floor: f64,
) -> Population {
    let stride = (pts.len() / 200_000).max(1);
    // The usable residuals of the subsample, compactly, in index order (the one pass over
    // the full point array, in parallel).
    let sample: Vec<(u32, f64)> = (0..pts.len().div_ceil(stride))
        .into_par_iter()
        .with_min_len(4096)
        .filter_map(|k| {
            let i = k * stride;
            let p = &pts[i];
            usable(i, p, mask, ctx).then(|| (faces[i].filter(|&f| (f as usize) < nf).unwrap_or(u32::MAX), p.r))
        })
        .collect();
    // Counting sort by face (faceless points, which usable() excludes anyway, would be
    // bucket nf and centred at 0).
    let mut start = vec![0usize; nf + 2];
    for &(f, _) in &sample {
        start[(f as usize).min(nf) + 1] += 1;
    }
    for f in 0..=nf {
        start[f + 1] += start[f];
    }
    let mut buf = vec![0.0f64; sample.len()];
    let mut next = start.clone();
    for &(f, r) in &sample {
        let f = (f as usize).min(nf);
        buf[next[f]] = r;
        next[f] += 1;
    }
    let mut slices: Vec<&mut [f64]> = Vec::with_capacity(nf);
    let mut rest = buf.as_mut_slice();
    for f in 0..nf {
        let (a, b) = rest.split_at_mut(start[f + 1] - start[f]);
        slices.push(a);
        rest = b;
    }
    // Per face: (median, the face's own MAD scale about it).
    let located: Vec<(f64, f64)> = slices
        .into_par_iter()
        .with_min_len(16)
        .map(|v| {
            if v.len() < MIN_FACE_POINTS {
                return (0.0, 0.0);
            }
            let mid = v.len() / 2;
            let m = *v.select_nth_unstable_by(mid, f64::total_cmp).1;
            for x in v.iter_mut() {
                *x = (*x - m).abs();
            }
            (m, MAD_TO_SIGMA * *v.select_nth_unstable_by(mid, f64::total_cmp).1)
        })
        .collect();
    let mut pop = Population { centre: located.iter().map(|l| l.0).collect(), scale: None };
    // Reuse the buffer for the face-centred magnitudes.
    let centre = &pop.centre;
    buf.par_iter_mut().zip(sample.par_iter()).with_min_len(4096).for_each(|(v, &(f, r))| {
        *v = (r - centre.get(f as usize).copied().unwrap_or(0.0)).abs();
    });
    if !buf.is_empty() {
        let mid = buf.len() / 2;
        let (_, m, _) = buf.select_nth_unstable_by(mid, f64::total_cmp);
        pop.scale = Some(MAD_TO_SIGMA * *m);
    }
    // A face whose residuals do not cluster is no surface's population — typically a face
    // with no data of its own (hidden, or in a missing sector) that only collects stray
    // outliers of its neighbours, spread over tens of µm: centring on their median would
    // accept them. Such a face falls back to the global rule. The test is the majority
    // rule — a median is a population's centre only if at least half of the face's points
    // lie within the Tukey cut-off of it — and is deliberately loose: a genuine face fails
    // it only if half its points are 4.7σ off (never, for Gaussian noise), and a face
    // tilted by a pose error still in the iterations (the gear's top face under a 4 mrad
    // tilt spreads over ±1.4 µm) must not flip between trusted and not, or the robust
    // phases cycle; stray outliers spread over 5–30 µm fail it by far.
    let limit = FACE_SPREAD_LIMIT * pop.scale.unwrap_or(0.0).max(scale_floor);
    for (c, l) in pop.centre.iter_mut().zip(&located) {
        if l.1 > limit {
            *c = 0.0;
        }
    }
    pop
}

/// A face's residuals are centred on their median only while their own MAD scale is at
/// most this many global scales, i.e. while at least half of them lie within Tukey's
/// cut-off of it (see [`population`]).
const FACE_SPREAD_LIMIT: f64 = MAD_TO_SIGMA * TUKEY_C;

/// The weights of one iteration, frozen at the current pose: a-priori weight × the loss's
/// IRLS weight at the face-centred standardised residual `(r − m_f)/s` (`pop` is needed
/// for any loss but least squares); 0 for points not usable (see [`usable`]). The cost's
/// distance clamp needs no special case: a point beyond the correspondence distance here
/// gets weight 0.
#[allow(clippy::too_many_arguments)]
fn robust_weights(
    pts: &[Pt],
    faces: &[Option<u32>],
    pop: Option<&Population>,
    mask: Option<&[bool]>,
    ctx: &Ctx,
    loss: Loss,
    s: f64,
    out: &mut [f64],
) {
    out.par_iter_mut().enumerate().with_min_len(4096).for_each(|(i, w)| {
        let p = &pts[i];
        *w = if usable(i, p, mask, ctx) {
            let a = ctx.apriori.map_or(1.0, |w| w[i]);
            match (loss, pop) {
                (Loss::Ls, _) => a,
                (_, Some(pop)) => a * loss.fit_weight(pop.centred(p, faces[i]) / s),
                // Not reached (callers pass the populations for robust losses); the
                // uncentred residual is the global rule.
                (_, None) => a * loss.weight(p.r / s),
            }
        } else {
            0.0
        };
    });
}

/// Transforms the cloud by (rot, t) and evaluates every point against its face: assigning
/// faces anew (`assign`) or projecting onto the assigned ones.
#[allow(clippy::too_many_arguments)]
fn evaluate(
    cloud: &[Point3],
    rot: &Matrix3<f64>,
    t: &Vector3,
    model: &dyn ClosestFace,
    faces: &mut [Option<u32>],
    assign: bool,
    dmax: f64,
    out: &mut [Pt],
) {
    let nf = model.face_count();
    out.par_iter_mut().zip(faces.par_iter_mut()).zip(cloud.par_iter()).with_min_len(256).for_each(
        |((pt, face), p)| {
            let q = Point3::from(rot * p.coords + t);
            let c = if assign {
                // The distance to the face assigned so far bounds the nearest one's: the
                // search then only visits a small ball around the point.
                let prev = face
                    .filter(|&f| (f as usize) < nf)
                    .map(|f| model.project_onto_face(f, &q))
                    .filter(|c| c.signed_distance.is_finite());
                let bound = prev.map_or(dmax, |c| dmax.min(c.signed_distance.abs() * (1.0 + 1e-9) + 1e-9));
                let c = model
                    .closest(&q, bound)
                    .filter(|c| (c.face as usize) < nf)
                    .or(prev.filter(|c| c.signed_distance.abs() <= dmax));
                // A point beyond the edge of its nearest face (foot point on the trim
                // boundary, off by more than rounding) has no nominal surface under it —
                // e.g. the as-built wall of a part thicker than drawn, standing past the
                // nominal top edge. Its Euclidean distance to the edge says nothing about
                // the pose along the surface normal and would pull the fit sideways, so it
                // takes no part until the next assignment (decided only here, so the cost
                // compares the same points between assignments; its deviation is still
                // reported by the deviation map).
                let c = c.filter(|c| !(c.on_boundary && c.signed_distance.abs() > EDGE_TOLERANCE));
                *face = c.map(|c| c.face);
                c
            } else {
                face.filter(|&f| (f as usize) < nf).map(|f| model.project_onto_face(f, &q))
            };
            *pt = match c {
                Some(c) if c.signed_distance.is_finite() => {
                    let g = distance_gradient(&q, &c);
                    Pt { q: [q.x, q.y, q.z], g: [g.x, g.y, g.z], r: c.signed_distance, counted: g.iter().all(|x| x.is_finite()) }
                }
                _ => EMPTY,
            };
        },
    );
}

/// A new face assignment ([`evaluate`] with `assign`) inside a phase. When the phase
/// works on an inlier mask (the final least-squares pass), a point that changes face is
/// judged anew, against its new face's population at the mask's cut-off: an edge point
/// equally near a sidewall and a cap, an inlier of the sidewall, must not enter the pass
/// as an inlier of the cap where it stands off the cap's population (a gear 1 µm thicker
/// than drawn: a flank point at the cap's nominal height, 0.5 µm under the as-built cap,
/// made the cap's peak-to-valley 0.52 µm instead of 0.04 µm).
#[allow(clippy::too_many_arguments)]
fn reassign(
    cloud: &[Point3],
    rot: &Matrix3<f64>,
    t: &Vector3,
    model: &dyn ClosestFace,
    faces: &mut [Option<u32>],
    dmax: f64,
    out: &mut [Pt],
    mask: Option<(&mut Vec<bool>, f64)>,
    ctx: &Ctx,
    scale_floor: f64,
) {
    let Some((mask, cut)) = mask else {
        evaluate(cloud, rot, t, model, faces, true, dmax, out);
        return;
    };
    let before = faces.to_vec();
    evaluate(cloud, rot, t, model, faces, true, dmax, out);
    let pop = population(out, faces, model.face_count(), None, ctx, scale_floor);
    for (i, (old, new)) in before.iter().zip(faces.iter()).enumerate() {
        if old != new {
            let p = &out[i];
            mask[i] = p.counted && p.r.abs() <= dmax && pop.centred(p, *new).abs() <= cut;
        }
    }
}

/// `[v]ₓ`.
fn skew(v: &Vector3) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Left Jacobian of SO(3): `exp([θ + dθ]ₓ) ≈ exp([J_l(θ)·dθ]ₓ)·exp([θ]ₓ)`.
fn left_jacobian(theta: &Vector3) -> Matrix3<f64> {
    let a = theta.norm();
    let k = skew(theta);
    let (c1, c2) = if a < 1e-4 {
        // Series to the order where the truncation is below rounding for a < 1e-4.
        (0.5 - a * a / 24.0, 1.0 / 6.0 - a * a / 120.0)
    } else {
        ((1.0 - a.cos()) / (a * a), (a - a.sin()) / (a * a * a))
    };
    Matrix3::identity() + k * c1 + k * k * c2
}

/// The pose at parameters X = (θ, τ) relative to the initial one.
fn pose_at(q0: &UnitQuaternion<f64>, t0: &Vector3, x: &Vector6<f64>) -> (UnitQuaternion<f64>, Vector3) {
    let th = Vector3::new(x[0], x[1], x[2]);
    (UnitQuaternion::from_scaled_axis(th) * q0, t0 + Vector3::new(x[3], x[4], x[5]))
}

/// `M = ∂(ω, δt)/∂X` at X: the increment-space row times M is the X-space row.
fn increment_to_x(x: &Vector6<f64>, t: &Vector3) -> Matrix6<f64> {
    let jl = left_jacobian(&Vector3::new(x[0], x[1], x[2]));
    let mut m = Matrix6::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&jl);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&(skew(t) * jl));
    m
}

/// Largest displacement of any cloud point caused by step `d` at X = `x` (a bound): the
/// step moves `q` by `ω × q + (δτ − ω × t)` to first order, `ω = J_l(θ)·δθ`, and no point
/// lies farther than `reach` from the model origin.
fn displacement(d: &Vector6<f64>, x: &Vector6<f64>, t: &Vector3, reach: f64) -> f64 {
    let w = left_jacobian(&Vector3::new(x[0], x[1], x[2])) * Vector3::new(d[0], d[1], d[2]);
    w.norm() * reach + (Vector3::new(d[3], d[4], d[5]) - w.cross(t)).norm()
}

/// The normal matrix restricted to the free parameters, Jacobi-scaled: `C = D·A·D` with
/// unit diagonal on the free block and the identity on locked rows and columns.
struct Scaled {
    c: Matrix6<f64>,
    d: Vector6<f64>,
    /// With held motions: the eigen-decomposition of `c` and which eigenvectors span the
    /// undetermined subspace (solves then skip them).
    held: Option<(SymmetricEigen<f64, nalgebra::U6>, [bool; 6])>,
    /// The undetermined parameters, in [`DOF_NAMES`] order (empty unless held).
    held_dofs: Vec<usize>,
}

/// Scales the free block of `a` and checks that it is positive definite well above
/// rounding; otherwise names the undetermined degrees of freedom.
///
/// `lever` (µm) makes rotation and translation columns commensurable for the zero-column
/// test: a rotation of ε rad moves the cloud by up to ε·lever µm.
fn scale_and_check(a: &Matrix6<f64>, free: &[bool; 6], lever: f64, hold: bool) -> Result<Scaled, CoreError> {
    let unit = |j: usize| if j < 3 { lever.max(1.0) } else { 1.0 };
    let max_diag = (0..6).filter(|&j| free[j]).map(|j| a[(j, j)] / (unit(j) * unit(j))).fold(0.0, f64::max);
    let mut dofs: Vec<usize> = Vec::new();
    let mut d = Vector6::zeros();
    for j in 0..6 {
        if !free[j] {
            continue;
        }
        let ajj = a[(j, j)];
        // A column at rounding level relative to the strongest one carries no information.
        if !(ajj.is_finite() && ajj / (unit(j) * unit(j)) > 1e-14 * max_diag && ajj > 0.0) {
            dofs.push(j);
        } else {
            d[j] = 1.0 / ajj.sqrt();
        }
    }
    let mut c = Matrix6::identity();
    for i in 0..6 {
        for j in 0..6 {
            if free[i] && free[j] && d[i] > 0.0 && d[j] > 0.0 {
                c[(i, j)] = if i == j { 1.0 } else { d[i] * a[(i, j)] * d[j] };
            }
        }
    }
    // A zero column (d = 0) already gets a zero step and zero variance; when held, the
    // eigen test below runs on the rest.
    if dofs.is_empty() || hold {
        let eig = SymmetricEigen::new(c);
        let mut null = [false; 6];
        // Relative to the unit diagonal: an eigenvalue of 1e-11 means a combination of
        // parameters whose variance is 1e11 times that of a single well-fixed one — a
        // degeneracy of the geometry, not of noise.
        for k in 0..6 {
            if eig.eigenvalues[k] < 1e-11 {
                null[k] = true;
                let v = eig.eigenvectors.column(k);
                for j in 0..6 {
                    if free[j] && v[j].abs() > 0.2 && !dofs.contains(&j) {
                        dofs.push(j);
                    }
                }
            }
        }
        dofs.sort_unstable();
        if hold {
            let held = null.iter().any(|&b| b).then_some((eig, null));
            return Ok(Scaled { c, d, held, held_dofs: dofs });
        }
    }
    if !dofs.is_empty() {
        return Err(CoreError::Unconstrained { dofs: dofs.iter().map(|&j| DOF_NAMES[j].to_string()).collect() });
    }
    Ok(Scaled { c, d, held: None, held_dofs: Vec::new() })
}

/// `(C + λI)⁻¹·rhs` on the determined subspace of a [`Scaled`] with held motions.
fn solve_determined(eig: &SymmetricEigen<f64, nalgebra::U6>, null: &[bool; 6], rhs: &Vector6<f64>, lambda: f64) -> Vector6<f64> {
    let mut y = Vector6::zeros();
    for k in (0..6).filter(|&k| !null[k]) {
        let v = eig.eigenvectors.column(k);
        y += v * (v.dot(rhs) / (eig.eigenvalues[k] + lambda));
    }
    y
}

/// Solves `(A + λ·diag A)·δ = −b` on the free parameters (Marquardt scaling).
fn lm_step(sc: &Scaled, b: &Vector6<f64>, free: &[bool; 6], lambda: f64) -> Option<Vector6<f64>> {
    let mut m = sc.c;
    let mut rhs = Vector6::zeros();
    for j in 0..6 {
        if free[j] {
            m[(j, j)] += lambda;
            rhs[j] = -sc.d[j] * b[j];
        }
    }
    let y = match &sc.held {
        None => Cholesky::new(m)?.solve(&rhs),
        Some((eig, null)) => solve_determined(eig, null, &rhs, lambda),
    };
    let mut d = Vector6::zeros();
    for j in 0..6 {
        if free[j] {
            d[j] = sc.d[j] * y[j];
        }
    }
    d.iter().all(|v| v.is_finite()).then_some(d)
}

/// `A⁻¹` on the free block (zeros elsewhere) from its scaled form.
fn free_inverse(sc: &Scaled, free: &[bool; 6]) -> Option<Matrix6<f64>> {
    let ci = match &sc.held {
        None => Cholesky::new(sc.c)?.inverse(),
        Some((eig, null)) => Matrix6::from_fn(|i, j| {
            (0..6).filter(|&k| !null[k]).map(|k| eig.eigenvectors[(i, k)] * eig.eigenvectors[(j, k)] / eig.eigenvalues[k]).sum()
        }),
    };
    let mut m = Matrix6::zeros();
    for i in 0..6 {
        for j in 0..6 {
            if free[i] && free[j] {
                m[(i, j)] = sc.d[i] * ci[(i, j)] * sc.d[j];
            }
        }
    }
    Some(m)
}

fn check_inputs(cloud: &[Point3], initial: &Isometry3<f64>, opts: &RegisterOptions) -> Result<(), CoreError> {
    if cloud.is_empty() {
        return Err(CoreError::InvalidInput("the cloud to register is empty".into()));
    }
    if let Some(i) = cloud.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(CoreError::InvalidGeometry(format!("cloud point {i} is not finite: {:?}", cloud[i])));
    }
    let iso_ok = initial.translation.vector.iter().chain(initial.rotation.coords.iter()).all(|c| c.is_finite());
    if !iso_ok {
        return Err(CoreError::InvalidInput("the initial transform is not finite".into()));
    }
    let bad = |what: &str, v: f64| CoreError::InvalidInput(format!("{what} must be finite and ≥ 0, got {v}"));
    if !(opts.gradient_tolerance.is_finite() && opts.gradient_tolerance >= 0.0) {
        return Err(bad("gradient_tolerance", opts.gradient_tolerance));
    }
    if !(opts.step_tolerance.is_finite() && opts.step_tolerance >= 0.0) {
        return Err(bad("step_tolerance", opts.step_tolerance));
    }
    if let Some(d) = opts.max_correspondence_distance {
        if d.is_nan() || d <= 0.0 {
            return Err(CoreError::InvalidInput(format!("max_correspondence_distance must be > 0, got {d}")));
        }
    }
    let positive = |what: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(CoreError::InvalidInput(format!("robust constant {what} must be finite and > 0, got {v}")))
        }
    };
    match opts.robust {
        Robust::None => {}
        Robust::Huber { k } => positive("k", k)?,
        Robust::Tukey { c } => positive("c", c)?,
        Robust::HuberThenTukey { k, c, .. } => {
            positive("k", k)?;
            positive("c", c)?;
        }
    }
    if opts.reassign_every == 0 {
        return Err(CoreError::InvalidInput("reassign_every must be ≥ 1".into()));
    }
    if let Some(w) = &opts.weights {
        if w.len() != cloud.len() {
            return Err(CoreError::InvalidInput(format!("{} weights for {} points", w.len(), cloud.len())));
        }
        if let Some(i) = w.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
            return Err(CoreError::InvalidInput(format!("weight {i} is {} (must be finite and ≥ 0)", w[i])));
        }
    }
    Ok(())
}

/// Registers `cloud` onto `model`: the rigid transform (cloud → model) minimising the
/// robust sum of squared signed distances to the exact faces, starting from `initial`
/// (which must be within the basin of the solution — a few degrees and tens of µm on a
/// part like the LIGA gear; coarse alignment is [`crate::register::coarse`]'s job).
///
/// Phases: the robust loss of `opts.robust` (Huber then Tukey by default), each iterated
/// to convergence, then — unless `opts.robust` is `None` or `final_least_squares` is off —
/// a plain least-squares pass on the inliers (points within the last robust phase's
/// cut-off of their own face's median residual, so that a face offset from nominal as a
/// whole stays in and is split by least squares). Intermediate phases stop at a step of 1 % of the robust scale; the last one at
/// the given tolerances. Large clouds run the robust phases on a subsample first (see the
/// module documentation); `iterations` counts both levels.
///
/// Errors: an empty cloud or bad options ([`CoreError::InvalidInput`]), a non-finite point
/// ([`CoreError::InvalidGeometry`]), fewer than 6 usable points or no more usable points
/// than free parameters (`InvalidInput`), a normal matrix that does not fix every free
/// parameter ([`CoreError::Unconstrained`], naming them). Running out of iterations is not
/// an error: the result says `converged: false`.
///
/// # Example
/// ```
/// use mesometry_core::register::{register, ClosestFace, Correspondence, RegisterOptions};
/// use mesometry_core::{Point3, Vector3};
/// use nalgebra::{Isometry3, Translation3, UnitQuaternion};
///
/// /// The three coordinate planes x = 0, y = 0, z = 0 (unbounded), outward = positive side.
/// struct Corner;
/// impl ClosestFace for Corner {
///     fn closest(&self, p: &Point3, max: f64) -> Option<Correspondence> {
///         let f = (0..3).min_by(|&a, &b| p[a].abs().total_cmp(&p[b].abs()))?;
///         (p[f].abs() <= max).then(|| self.project_onto_face(f as u32, p))
///     }
///     fn project_onto_face(&self, f: u32, p: &Point3) -> Correspondence {
///         let n = Vector3::ith(f as usize, 1.0);
///         Correspondence { face: f, foot_point: p - n * p[f as usize], normal: n,
///                          signed_distance: p[f as usize], uv: [0.0; 2], on_boundary: false }
///     }
///     fn face_count(&self) -> usize { 3 }
/// }
/// // Points on the three planes, moved by a small known transform.
/// let mut pts = Vec::new();
/// for i in 1..8 { for j in 1..8 {
///     let (a, b) = (i as f64 * 10.0, j as f64 * 10.0);
///     pts.extend([Point3::new(0.0, a, b), Point3::new(a, 0.0, b), Point3::new(a, b, 0.0)]);
/// } }
/// let truth = Isometry3::from_parts(Translation3::new(0.5, -0.3, 0.2),
///                                   UnitQuaternion::from_euler_angles(0.01, -0.02, 0.015));
/// let cloud: Vec<Point3> = pts.iter().map(|p| truth.inverse_transform_point(p)).collect();
/// let reg = register(&cloud, &Corner, &Isometry3::identity(), &RegisterOptions::default()).unwrap();
/// assert!(reg.converged);
/// assert!((reg.transform.translation.vector - truth.translation.vector).norm() < 1e-9);
/// assert!(reg.transform.rotation.angle_to(&truth.rotation) < 1e-12);
/// ```
pub fn register(
    cloud: &[Point3],
    model: &dyn ClosestFace,
    initial: &Isometry3<f64>,
    opts: &RegisterOptions,
) -> Result<Registration, CoreError> {
    check_inputs(cloud, initial, opts)?;
    let n = cloud.len();
    if n < 4 * COARSE_POINTS {
        return solve(cloud, model, initial, opts, Level::Only).map(|r| r.0);
    }
    // Coarse to fine: the far part of the path, where faces change often and every
    // re-assignment is a full nearest-face search, runs on a stride subsample (whose
    // robust solution is within a few σ₀/√COARSE_POINTS of the full one); the full cloud
    // then starts inside the noise and needs about one re-assignment.
    let stride = n / COARSE_POINTS;
    let sub: Vec<Point3> = cloud.iter().step_by(stride).copied().collect();
    let sub_opts = RegisterOptions {
        weights: opts.weights.as_ref().map(|w| w.iter().step_by(stride).copied().collect()),
        final_least_squares: false,
        ..opts.clone()
    };
    match solve(&sub, model, initial, &sub_opts, Level::Coarse) {
        Ok((coarse, scale)) => {
            // Each point starts from the face of its subsample neighbour: projecting onto
            // it bounds the nearest-face search (any face's distance is an upper bound).
            let prior: Vec<Option<u32>> = (0..n).map(|i| coarse.faces[(i / stride).min(coarse.faces.len() - 1)]).collect();
            let fine_opts = RegisterOptions { max_iterations: opts.max_iterations.saturating_sub(coarse.iterations), ..opts.clone() };
            let (mut reg, _) = solve(cloud, model, &coarse.transform, &fine_opts, Level::Fine { prior, scale })?;
            reg.iterations += coarse.iterations;
            Ok(reg)
        }
        // The subsample may be too thin to constrain the pose where the full cloud is not.
        Err(CoreError::Unconstrained { .. } | CoreError::InvalidInput(_)) => {
            solve(cloud, model, initial, opts, Level::Only).map(|r| r.0)
        }
        Err(e) => Err(e),
    }
}

/// A face re-assignment is due once the points have moved by this fraction of the robust
/// scale since the last one. On the 670 000-point gear (σ 0.2 µm) 0.25 spares a full
/// nearest-face pass (0.17 s of 0.6 s) that 0.05 made, and moves the pose by 0.03 µrad —
/// 1 % of its standard uncertainty.
const STALE_FRACTION: f64 = 0.25;

/// Subsample size of the coarse level of [`register`]; clouds below four times this are
/// registered in one level.
const COARSE_POINTS: usize = 16_384;

/// Which level of the coarse-to-fine scheme a [`solve`] call is.
enum Level {
    /// Single level.
    Only,
    /// The subsample.
    Coarse,
    /// The full cloud after a coarse level, which ran the robust phases: faces to start
    /// the search from and the coarse level's final robust scale. With a final
    /// least-squares pass, the inliers are taken at once with that scale and only the
    /// pass runs; without, only the last robust loss.
    Fine {
        prior: Vec<Option<u32>>,
        scale: f64,
    },
}

fn solve(
    cloud: &[Point3],
    model: &dyn ClosestFace,
    initial: &Isometry3<f64>,
    opts: &RegisterOptions,
    level: Level,
) -> Result<(Registration, f64), CoreError> {
    let n = cloud.len();
    let dmax = opts.max_correspondence_distance.unwrap_or(f64::INFINITY);
    let ctx = Ctx { apriori: opts.weights.as_deref(), dmax };
    let free: [bool; 6] = opts.locked.map(|l| !l);
    let n_free = free.iter().filter(|&&f| f).count();
    let q0 = initial.rotation;
    let t0 = initial.translation.vector;
    // |R₀·p| = |p|: the lever arm of a rotation about the model origin in X-space.
    let lever = cloud.iter().map(|p| p.coords.norm()).fold(0.0, f64::max);
    // Robust scales below the rounding of the coordinates mean "noise-free".
    // (1e-9 of the coordinates: ~7e-7 µm on the LIGA gear, far below any instrument's
    // noise and far above the projections' rounding.)
    let scale_floor = 1e-9 * (1.0 + lever + t0.norm());

    let mut x = Vector6::<f64>::zeros();
    let coarse_level = matches!(level, Level::Coarse);
    let (mut faces, coarse_scale) = match level {
        Level::Fine { prior, scale } => (prior, Some(scale)),
        _ => (vec![None; n], None),
    };
    let nf = model.face_count();
    let mut cur = vec![EMPTY; n];
    let mut trial = vec![EMPTY; n];
    // The weights of the current iteration, frozen for its trial steps.
    let mut w = vec![0.0f64; n];
    let rot_of = |q: &UnitQuaternion<f64>| q.to_rotation_matrix().into_inner();

    let (mut rq, mut t) = pose_at(&q0, &t0, &x);
    evaluate(cloud, &rot_of(&rq), &t, model, &mut faces, true, dmax, &mut cur);
    let n0 = cur.iter().enumerate().filter(|(i, p)| usable(*i, p, None, &ctx)).count();
    let need = 6.max(n_free + 1);
    if n0 < need {
        return Err(CoreError::InvalidInput(format!(
            "{n0} of {n} points are usable (a face within the correspondence distance, positive weight); \
             registration needs at least {need}"
        )));
    }

    // The phases: (loss, iteration cap, the loss whose cut-off at the current scale
    // defines the inlier mask applied from the phase's start).
    let mut phases: Vec<(Loss, usize, Option<Loss>)> = match opts.robust {
        Robust::None => vec![(Loss::Ls, usize::MAX, None)],
        Robust::Huber { k } => vec![(Loss::Huber(k), usize::MAX, None)],
        Robust::Tukey { c } => vec![(Loss::Tukey(c), usize::MAX, None)],
        Robust::HuberThenTukey { k, c, huber_iterations } => {
            vec![(Loss::Huber(k), huber_iterations, None), (Loss::Tukey(c), usize::MAX, None)]
        }
    };
    if opts.final_least_squares && opts.robust != Robust::None {
        let last = phases[phases.len() - 1].0;
        phases.push((Loss::Ls, usize::MAX, Some(last)));
    }
    if coarse_scale.is_some() {
        phases.drain(..phases.len() - 1);
    }

    let mut mask: Option<Vec<bool>> = None;
    // The cut-off the mask was drawn at, to judge points that change face later.
    let mut mask_cut: Option<f64> = None;
    let mut iterations = 0usize;
    let mut converged = false;
    let mut lambda = 1e-4;
    let mut motion = 0.0; // displacement bound since the last face assignment
    let mut since_assign = 0usize;
    let mut scale =
        coarse_scale.or_else(|| population(&cur, &faces, nf, None, &ctx, scale_floor).scale).unwrap_or(1.0).max(scale_floor);
    let mut last_loss = phases[0].0;
    let n_phases = phases.len();

    'phases: for (pi, &(loss, cap, mask_loss)) in phases.iter().enumerate() {
        let last_phase = pi + 1 == n_phases;
        last_loss = loss;
        if let Some(ml) = mask_loss {
            // Inliers of the previous robust phase, at its final scale, each measured from
            // its own face's population.
            let cut = ml.cutoff() * scale;
            mask_cut = Some(cut);
            let pop = population(&cur, &faces, nf, None, &ctx, scale_floor);
            mask = Some(
                cur.iter()
                    .zip(&faces)
                    .map(|(p, &f)| p.counted && p.r.abs() <= dmax && pop.centred(p, f).abs() <= cut)
                    .collect(),
            );
        }
        converged = false;
        let mut phase_iters = 0usize;
        // Re-assignments in this phase. Points at face edges can flip in and out of the
        // assignment as the pose moves by less than the noise, so the set of counted points
        // can cycle; after MAX_REASSIGNMENTS the assignment is frozen and the phase converges
        // on a fixed least-squares problem.
        let mut reassignments = 0usize;
        if n_free == 0 {
            converged = true;
            continue;
        }
        loop {
            if iterations >= opts.max_iterations {
                break 'phases;
            }
            if phase_iters >= cap {
                // A capped intermediate phase hands over to the next one.
                continue 'phases;
            }
            let m = mask.as_deref();
            // Weights are re-estimated for the first MAX_REWEIGHTINGS iterations of a phase,
            // then frozen: a point right at the robust cut-off can otherwise flip in and out
            // as the pose moves by less than the noise, and the iteration cycles between two
            // sets of inliers instead of converging. Frozen weights leave a fixed weighted
            // least-squares problem, which Levenberg–Marquardt converges on.
            let reweight = phase_iters < MAX_REWEIGHTINGS || loss == Loss::Ls;
            // The final least-squares pass on the inliers needs no populations: its weights
            // are the a-priori ones and its scale (for the re-query threshold) stays the
            // robust phase's.
            let pop = (reweight && (loss != Loss::Ls || m.is_none()))
                .then(|| population(&cur, &faces, nf, m, &ctx, scale_floor));
            if let Some(s) = pop.as_ref().and_then(|p| p.scale) {
                scale = s.max(scale_floor);
            }
            let s = if loss == Loss::Ls { 1.0 } else { scale };
            if reweight {
                robust_weights(&cur, &faces, pop.as_ref(), m, &ctx, loss, s, &mut w);
            }
            let acc = accumulate(&cur, &w, &ctx, true);
            if acc.n < need {
                return Err(CoreError::InvalidInput(format!(
                    "only {} points keep a positive weight; registration needs at least {need}",
                    acc.n
                )));
            }
            // Normal equations in X-space: rows times M.
            let mx = increment_to_x(&x, &t);
            let ax = mx.transpose() * acc.matrix() * mx;
            let bx = mx.transpose() * Vector6::from_row_slice(&acc.b);
            let sc = scale_and_check(&ax, &free, lever, opts.hold_unconstrained)?;
            // Held motions are projected out in the increment coordinates (about the model
            // origin), where a symmetry's motion does not depend on the pose — a sphere
            // centred at the origin: pure rotations, so the rotation stays exactly at the
            // start; in X-space it mixes rotation and translation by the current t and a
            // minimum-norm step there would let the held rotation creep (measured 5e-7 rad).
            let inc = match (&sc.held, n_free) {
                (Some(_), 6) => match mx.try_inverse() {
                    Some(minv) => Some((scale_and_check(&acc.matrix(), &free, acc.reach.max(lever), true)?, minv)),
                    None => None,
                },
                _ => None,
            };
            let b_inc = Vector6::from_row_slice(&acc.b);
            let step_at = |lambda: f64| match &inc {
                Some((sci, minv)) => lm_step(sci, &b_inc, &free, lambda).map(|d| minv * d),
                None => lm_step(&sc, &bx, &free, lambda),
            };
            iterations += 1;
            phase_iters += 1;
            let gn = step_at(0.0).ok_or_else(|| CoreError::Unconstrained { dofs: free_names(&free) })?;
            // Margin for the pose's change during the step (reach is at the current one).
            let reach = acc.reach * 1.01 + 1.0;
            let step = displacement(&gn, &x, &t, reach);
            let grad = (-bx.dot(&gn)).max(0.0) / acc.wss.max(f64::MIN_POSITIVE);
            // A phase that hands over (to the next phase or the fine level) converges until
            // the pose's share of the residuals is far below the scale the next inlier mask
            // is cut at; the last one to the caller's tolerance.
            let tol = if last_phase && !coarse_level { opts.step_tolerance } else { 0.01 * scale };
            // Moves well below the noise cannot change which face is nearest in a way that
            // matters: a point changes face only within the move of the boundary between
            // two faces' nearest regions, where both give it the same distance, so the
            // cost changes at second order. Without noise the floor is the step tolerance.
            let stale = reassignments < MAX_REASSIGNMENTS
                && motion > opts.step_tolerance.max(STALE_FRACTION * if scale > scale_floor { scale } else { 0.0 });
            if step <= tol || grad.sqrt() <= opts.gradient_tolerance {
                if stale {
                    reassign(cloud, &rot_of(&rq), &t, model, &mut faces, dmax, &mut cur, mask.as_mut().zip(mask_cut), &ctx, scale_floor);
                    motion = 0.0;
                    since_assign = 0;
                    reassignments += 1;
                    continue;
                }
                // Take the last, sub-tolerance step of the last phase too when it lowers the
                // cost: with exact data it removes the remaining error almost entirely.
                if last_phase && step <= tol {
                    let (rqt, tt) = pose_at(&q0, &t0, &(x + gn));
                    evaluate(cloud, &rot_of(&rqt), &tt, model, &mut faces, false, dmax, &mut trial);
                    if accumulate(&trial, &w, &ctx, false).cost < acc.cost {
                        x += gn;
                        rq = rqt;
                        t = tt;
                        std::mem::swap(&mut cur, &mut trial);
                    }
                }
                converged = true;
                continue 'phases;
            }
            if since_assign >= opts.reassign_every && stale {
                reassign(cloud, &rot_of(&rq), &t, model, &mut faces, dmax, &mut cur, mask.as_mut().zip(mask_cut), &ctx, scale_floor);
                motion = 0.0;
                since_assign = 0;
                reassignments += 1;
                continue;
            }
            // Levenberg–Marquardt: shrink the step until the cost (same weights, same faces)
            // decreases.
            loop {
                let d = match step_at(lambda) {
                    Some(d) => d,
                    None => break 'phases,
                };
                let xt = x + d;
                let (rqt, tt) = pose_at(&q0, &t0, &xt);
                evaluate(cloud, &rot_of(&rqt), &tt, model, &mut faces, false, dmax, &mut trial);
                let ct = accumulate(&trial, &w, &ctx, false).cost;
                let dstep = displacement(&d, &x, &t, reach);
                if ct < acc.cost {
                    x = xt;
                    rq = rqt;
                    t = tt;
                    std::mem::swap(&mut cur, &mut trial);
                    lambda = (lambda * 0.1).max(1e-12);
                    motion += dstep;
                    since_assign += 1;
                    break;
                }
                lambda *= 10.0;
                if dstep <= tol * 1e-3 || lambda > 1e12 {
                    // No decrease even for a vanishing step: the cost is flat to rounding
                    // here although the tolerances are not met.
                    continue 'phases;
                }
            }
        }
    }

    // Final statistics at the solution, with the weights of the last phase.
    let m = mask.as_deref();
    // Populations are needed for robust weights, and for the scale the coarse level hands
    // over to the fine one.
    let pop = (last_loss != Loss::Ls || coarse_level).then(|| population(&cur, &faces, nf, m, &ctx, scale_floor));
    let s = if last_loss == Loss::Ls { 1.0 } else { scale };
    robust_weights(&cur, &faces, pop.as_ref(), m, &ctx, last_loss, s, &mut w);
    let acc = accumulate(&cur, &w, &ctx, true);
    let inlier: Vec<bool> = w.iter().map(|&w| w > 0.0).collect();
    let inliers = inlier.iter().filter(|&&b| b).count();
    let exclusions = exclusions(cloud, &cur, &w, model, &rot_of(&rq), &t, dmax);
    let accounting = PointAccounting::from_outcomes(exclusions.iter().copied());
    let redundancy = acc.n.saturating_sub(n_free);
    let sigma0 = if redundancy > 0 { (acc.wss / redundancy as f64).sqrt() } else { 0.0 };
    let mut held_dofs: Vec<usize> = Vec::new();
    let covariance = if n_free == 0 {
        Matrix6::zeros()
    } else {
        let a_inc = acc.matrix();
        let hold = opts.hold_unconstrained;
        let cov_inc = if n_free == 6 {
            let sc = scale_and_check(&a_inc, &free, lever, hold)?;
            held_dofs = sc.held_dofs.clone();
            free_inverse(&sc, &free).ok_or_else(|| CoreError::Unconstrained { dofs: free_names(&free) })?
        } else {
            let mx = increment_to_x(&x, &t);
            let ax = mx.transpose() * a_inc * mx;
            let sc = scale_and_check(&ax, &free, lever, hold)?;
            held_dofs = sc.held_dofs.clone();
            let cx = free_inverse(&sc, &free).ok_or_else(|| CoreError::Unconstrained { dofs: free_names(&free) })?;
            mx * cx * mx.transpose()
        };
        cov_inc * (sigma0 * sigma0)
    };
    let sd = |j: usize| if held_dofs.contains(&j) { f64::NAN } else { covariance[(j, j)].max(0.0).sqrt() };
    let rms = if acc.n > 0 { (acc.ss / acc.n as f64).sqrt() } else { 0.0 };
    let reg = Registration {
        transform: Isometry3::from_parts(Translation3::from(t), rq),
        rms,
        iterations,
        converged,
        points: n,
        inliers,
        covariance,
        rotation_sigma_urad: [sd(0) * 1e6, sd(1) * 1e6, sd(2) * 1e6],
        translation_sigma_um: [sd(3), sd(4), sd(5)],
        sigma0,
        inlier,
        faces,
        exclusions,
        accounting,
        held_dofs: held_dofs.iter().map(|&j| DOF_NAMES[j].to_string()).collect(),
    };
    let final_scale = pop.and_then(|p| p.scale).map_or(scale, |v| v.max(scale_floor));
    Ok((reg, final_scale))
}

/// Why each point of the final pass is out (`None`: used, weight `w` > 0): non-finite;
/// not counted by the last face assignment ([`evaluate`]) — no face within `dmax`, or,
/// when those few points queried again at the final pose do have a face within `dmax`,
/// beyond a face's edge (the assignment's only other exclusion; a point drifting into
/// reach after the last assignment would need a pose change the final passes, which move
/// the pose by far less than the noise, do not make); or counted but at zero weight —
/// beyond `dmax`, the robust cut-off or a zero a-priori weight.
fn exclusions(
    cloud: &[Point3],
    pts: &[Pt],
    w: &[f64],
    model: &dyn ClosestFace,
    rot: &Matrix3<f64>,
    t: &Vector3,
    dmax: f64,
) -> Vec<Option<Exclusion>> {
    cloud
        .par_iter()
        .zip(pts.par_iter())
        .zip(w.par_iter())
        .with_min_len(4096)
        .map(|((p, pt), &w)| {
            if w > 0.0 {
                None
            } else if !p.iter().all(|x| x.is_finite()) {
                Some(Exclusion::NonFinite)
            } else if !pt.counted {
                let q = Point3::from(rot * p.coords + t);
                let reach = model.closest(&q, dmax).is_some_and(|c| (c.face as usize) < model.face_count());
                Some(if reach { Exclusion::BeyondFaceEdge } else { Exclusion::NoFaceWithinMaxDistance })
            } else if !(pt.r.abs() <= dmax) {
                Some(Exclusion::NoFaceWithinMaxDistance)
            } else {
                Some(Exclusion::OutlierRejected)
            }
        })
        .collect()
}

fn free_names(free: &[bool; 6]) -> Vec<String> {
    (0..6).filter(|&j| free[j]).map(|j| DOF_NAMES[j].to_string()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn left_jacobian_matches_finite_differences() {
        // exp([θ + h e_k]) exp([θ])ᵀ ≈ exp([h J_l e_k]): compare the rotation vector of the
        // left difference with h·J_l e_k; central differences, error O(h²) ≈ 1e-12.
        for th in [Vector3::new(0.3, -0.2, 0.5), Vector3::new(1e-6, 2e-6, -1e-6), Vector3::new(2.0, 0.1, -1.0)] {
            let jl = left_jacobian(&th);
            let r = UnitQuaternion::from_scaled_axis(th);
            let h = 1e-6;
            for k in 0..3 {
                let e = Vector3::ith(k, h);
                let rp = UnitQuaternion::from_scaled_axis(th + e) * r.inverse();
                let rm = UnitQuaternion::from_scaled_axis(th - e) * r.inverse();
                let fd = (rp.scaled_axis() - rm.scaled_axis()) / (2.0 * h);
                assert!((fd - jl.column(k)).norm() < 1e-8, "θ {th:?} k {k}: {fd:?} vs {:?}", jl.column(k));
            }
        }
    }

    /// A sphere of radius 50 µm about `c`, or (with `axis`) an infinite cylinder of radius
    /// 50 µm along z through `c`: one face, the exact signed distance.
    struct Round {
        c: Point3,
        cylinder: bool,
    }
    impl ClosestFace for Round {
        fn closest(&self, p: &Point3, _max: f64) -> Option<Correspondence> {
            Some(self.project_onto_face(0, p))
        }
        fn project_onto_face(&self, _f: u32, p: &Point3) -> Correspondence {
            let mut v = p - self.c;
            if self.cylinder {
                v.z = 0.0;
            }
            let n = v / v.norm();
            Correspondence {
                face: 0,
                foot_point: p - n * (v.norm() - 50.0),
                normal: n,
                signed_distance: v.norm() - 50.0,
                uv: [0.0; 2],
                on_boundary: false,
            }
        }
        fn face_count(&self) -> usize {
            1
        }
    }

    /// Points on a sphere (or a cylinder's 0 ≤ z < 40 band) about `c`, a golden-angle spiral.
    fn round_points(c: &Point3, cylinder: bool) -> Vec<Point3> {
        (0..2000)
            .map(|i| {
                let f = (i as f64 + 0.5) / 2000.0;
                let phi = i as f64 * 2.399_963_229_728_653;
                if cylinder {
                    c + Vector3::new(50.0 * phi.cos(), 50.0 * phi.sin(), 40.0 * f)
                } else {
                    let z = 1.0 - 2.0 * f;
                    let r = (1.0 - z * z).sqrt();
                    c + Vector3::new(r * phi.cos(), r * phi.sin(), z) * 50.0
                }
            })
            .collect()
    }

    #[test]
    fn motions_a_sphere_or_cylinder_leaves_free_are_refused_or_held() {
        let truth = Isometry3::from_parts(
            Translation3::new(3.0, -2.0, 1.5),
            UnitQuaternion::from_euler_angles(0.02, -0.01, 0.03),
        );
        let hold = RegisterOptions { hold_unconstrained: true, ..Default::default() };
        for (c, cylinder, names) in [
            (Point3::origin(), false, vec!["rx", "ry", "rz"]),
            (Point3::origin(), true, vec!["rz", "tz"]),
            (Point3::new(40.0, -25.0, 10.0), false, vec![]),
        ] {
            let model = Round { c, cylinder };
            let cloud: Vec<Point3> = round_points(&c, cylinder).iter().map(|p| truth.inverse_transform_point(p)).collect();
            // By default the undetermined motions are an error naming them.
            match register(&cloud, &model, &Isometry3::identity(), &Default::default()) {
                Err(CoreError::Unconstrained { dofs }) if !names.is_empty() => assert_eq!(dofs, names),
                Err(CoreError::Unconstrained { .. }) => {}
                other => panic!("expected Unconstrained, got {other:?}"),
            }
            let reg = register(&cloud, &model, &Isometry3::identity(), &hold).unwrap();
            assert!(reg.converged);
            // Exact data: every point back on the surface, to rounding.
            assert!(reg.rms < 1e-9, "rms {}", reg.rms);
            // The determined part of the pose is the truth's: the centre (sphere) or the
            // axis (cylinder) of the cloud lands on the model's.
            let centre = reg.transform * truth.inverse_transform_point(&c);
            let off = centre - c;
            let off = if cylinder { Vector3::new(off.x, off.y, 0.0) } else { off };
            assert!(off.norm() < 1e-9, "centre off by {off:?}");
            if cylinder {
                let axis = reg.transform.rotation * truth.inverse().rotation * Vector3::z();
                assert!((axis - Vector3::z()).norm() < 1e-12, "axis {axis:?}");
            }
            // The held motions are named (about the model origin: pure rotations for a
            // sphere centred there; rotation and slide for the cylinder along z through it)
            // and their σ is not a number; the determined ones get a finite σ.
            if !names.is_empty() {
                assert_eq!(reg.held_dofs, names);
                for j in 0..6 {
                    let sd = if j < 3 { reg.rotation_sigma_urad[j] } else { reg.translation_sigma_um[j - 3] };
                    assert_eq!(sd.is_nan(), names.contains(&DOF_NAMES[j]), "{} σ {sd}", DOF_NAMES[j]);
                }
            } else {
                assert!(!reg.held_dofs.is_empty());
            }
            // The held motion stays at the start: the rotation is not wandering off.
            if !cylinder && c == Point3::origin() {
                assert!(reg.transform.rotation.angle() < 1e-9, "held rotation moved: {}", reg.transform.rotation.angle());
            }
        }
    }

    #[test]
    fn losses_are_consistent() {
        // ρ'(u) = u·w(u): central differences of ρ against u·w.
        for loss in [Loss::Ls, Loss::Huber(1.345), Loss::Tukey(4.685)] {
            for u in [-7.0, -3.0, -1.0, -0.2, 0.3, 1.2, 2.5, 4.0, 6.0] {
                let h = 1e-6;
                let fd = (loss.rho(u + h) - loss.rho(u - h)) / (2.0 * h);
                assert!((fd - u * loss.weight(u)).abs() < 1e-7, "{loss:?} at {u}");
            }
        }
    }
}
