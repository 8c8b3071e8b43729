//! Global point projection onto NURBS surfaces.
//!
//! The foot point of p is the minimiser of F(u, v) = ½‖S(u, v) − p‖² over the parameter
//! rectangle. Local solver: Newton's method on ∇F = (r·S_u, r·S_v), r = S − p, with the
//! full Hessian including the second-derivative terms (Piegl & Tiller §6.1:
//! `[S_u·S_u + r·S_uu, S_u·S_v + r·S_uv; …, S_v·S_v + r·S_vv]`), falling back to
//! Gauss–Newton where that Hessian is not positive definite, damped by a backtracking line
//! search on F, and clamped to its rectangle with an active set: a parameter sitting on a
//! bound whose gradient pushes outwards is frozen (constrained 1-D Newton along an edge;
//! both frozen at a corner is a Karush–Kuhn–Tucker point).
//!
//! Global search: branch and bound over the surface's leaves (Bézier sub-patches of the
//! knot spans, precomputed by [`NurbsSurface::try_new`]). With positive weights a leaf lies
//! in the convex hull of its control points, hence in their oriented box, so the distance
//! to that box is a rigorous lower bound; leaves (and hierarchy nodes) whose bound is not
//! below the best distance are pruned. Two passes:
//!
//! 1. The hierarchy is walked nearer child first, collecting every leaf whose box is
//!    nearer than the nearest of the 5 × 5 seed samples seen so far (samples lie on the
//!    surface, so that is an upper bound of the distance).
//! 2. One Newton run over the whole domain starts from the nearest sample moved by a
//!    Gauss–Newton step in its tangent plane (stored, so free). Its distance prunes the
//!    collected leaves again, first by their boxes, then by the boxes of their 2 × 2
//!    sub-patches; the survivors are visited nearest box first. A leaf on
//!    which F is provably convex for this query (the distance found is below the leaf's
//!    convexity radius on the query's side, see below) is skipped when it holds the
//!    foot point found, else searched by one Newton run restricted to it; any other leaf
//!    is searched from every sample that is a local minimum of its sample grid and close
//!    enough to hide a better point (plus 1-D runs along the domain boundary).
//!
//! Convexity: on the surface the Hessian of F is g + (r·n)·II (first and second
//! fundamental forms, r = S − p), positive definite while |r·n| times the principal
//! curvatures bending towards p stays below 1. Each leaf stores half the least radius of
//! curvature on each side (from a 5 × 5 grid); the side of p is read off the leaf's
//! normal-aligned box. Leaves are small enough (their control polygon turns < 20°) that
//! where F is convex on the part of the leaf within the best distance, a local minimum is
//! the leaf's minimum; past a focal point competing minima are possible and the
//! multi-seed search handles them.
// Index loops mirror the textbook algorithms (P&T) over several parallel arrays.
#![allow(clippy::needless_range_loop)]
use crate::shape::NurbsSurface;
use crate::surface::{Projection, Surface, SurfaceDerivs};
use crate::{Point3, Vector3};

/// Options of the NURBS point projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NurbsProjectionOptions {
    /// Newton stops when its step moves the surface point by at most this fraction of
    /// [`NurbsSurface::size`] (the step is then below it and, Newton converging
    /// quadratically, so is the error). Also the slack of the branch-and-bound pruning.
    /// Default 1e-12.
    pub tolerance: f64,
    /// Newton iterations allowed per local solve. Default 50.
    pub max_iterations: usize,
}

impl Default for NurbsProjectionOptions {
    fn default() -> Self {
        NurbsProjectionOptions { tolerance: 1e-12, max_iterations: 50 }
    }
}

/// A NURBS projection with its convergence record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NurbsProjection {
    /// Foot point, natural normal, parameters and signed distance. The signed distance is
    /// ±‖p − foot point‖ with the sign of `(p − foot point) · normal` (+ when zero), so
    /// its magnitude is the distance also where the foot point lies on the patch
    /// boundary and `p − foot point` is not along the normal.
    pub projection: Projection,
    /// Newton iterations of the local solve that produced the foot point (with the final
    /// polish over the whole domain, when one was needed).
    pub iterations: usize,
    /// Whether that solve met [`NurbsProjectionOptions::tolerance`] (or stopped at a
    /// Karush–Kuhn–Tucker point of the domain boundary).
    pub converged: bool,
    /// Local solves run: leaves that survived the bound (1 when nothing competed).
    pub local_solves: usize,
    /// Whether the foot point lies on the boundary of the parameter domain (to within
    /// ten times the tolerance, measured along the surface).
    pub on_boundary: bool,
    /// Whether `S_u × S_v` vanishes at the foot point (collapsed edge, pole); the normal
    /// is then the limit of the natural normal approached from the domain centre,
    /// estimated a relative parameter step of 1e-6 inwards; failing that, the direction
    /// from the foot point to the query point; failing that, +z.
    pub singular: bool,
}

impl NurbsSurface {
    /// The global foot point of `p` on the patch, with the convergence record.
    ///
    /// A non-finite `p` gives a NaN signed distance and `converged == false`.
    ///
    /// # Example
    /// A bicubic Bézier patch over the unit square, the graph of z = x·y:
    /// ```
    /// use mesometry_core::{NurbsSurface, Point3};
    /// use mesometry_core::query::NurbsProjectionOptions;
    /// let k = vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0];
    /// let cps = (0..4)
    ///     .flat_map(|i| (0..4).map(move |j| (i as f64 / 3.0, j as f64 / 3.0)))
    ///     .map(|(x, y)| Point3::new(x, y, x * y))
    ///     .collect();
    /// let s = NurbsSurface::try_new(3, 3, k.clone(), k, 4, 4, cps, None).unwrap();
    /// let r = s.project_with(&Point3::new(0.5, 0.5, 1.0), &NurbsProjectionOptions::default());
    /// assert!(r.converged && r.iterations <= 10);
    /// // By symmetry the foot point is on the diagonal; it satisfies |p − S| ⟂ S_u.
    /// let f = r.projection.foot_point;
    /// assert!((f.x - f.y).abs() < 1e-12 && (f.z - f.x * f.y).abs() < 1e-12);
    /// assert!(r.projection.signed_distance > 0.0);
    /// ```
    pub fn project_with(&self, p: &Point3, options: &NurbsProjectionOptions) -> NurbsProjection {
        project(self, p, options)
    }
}

/// Result of one local solve.
#[derive(Clone, Copy)]
struct Local {
    uv: [f64; 2],
    d2: f64,
    iterations: usize,
    converged: bool,
    /// S and its derivatives at `uv` (saves re-evaluating the winner).
    d: SurfaceDerivs,
}

/// 1-D Newton step for g = F', h = F''; Gauss–Newton (`a` = ‖S_t‖²) when h ≤ 0.
#[inline]
fn step1(g: f64, h: f64, a: f64) -> f64 {
    if h > 0.0 {
        -g / h
    } else if a > 0.0 {
        -g / a
    } else {
        0.0
    }
}

/// 2-D step: Newton where the Hessian is positive definite, else Gauss–Newton, else
/// scaled steepest descent.
#[inline]
#[allow(clippy::too_many_arguments)]
fn step2(gu: f64, gv: f64, huu: f64, huv: f64, hvv: f64, a: f64, b: f64, c: f64) -> [f64; 2] {
    let det = huu * hvv - huv * huv;
    if huu > 0.0 && det > 0.0 {
        return [(-gu * hvv + gv * huv) / det, (-gv * huu + gu * huv) / det];
    }
    let dg = a * c - b * b;
    if dg > 1e-12 * a * c {
        return [(-gu * c + gv * b) / dg, (-gv * a + gu * b) / dg];
    }
    let s = a + c;
    if s > 0.0 {
        [-gu / s, -gv / s]
    } else {
        [0.0, 0.0]
    }
}

/// Damped, bound-constrained Newton on F from `uv0` inside the rectangle `bounds`.
fn newton(s: &NurbsSurface, p: &Vector3, uv0: [f64; 2], bounds: [[f64; 2]; 2], tol: f64, max_it: usize) -> Local {
    let clamp = |x: f64, k: usize| x.clamp(bounds[k][0], bounds[k][1]);
    let mut uv = [clamp(uv0[0], 0), clamp(uv0[1], 1)];
    let mut d: SurfaceDerivs = s.eval(uv[0], uv[1]);
    let mut r = d.point.coords - p;
    let mut f = r.norm_squared();
    let mut iterations = 0;
    let converged;
    loop {
        if f.sqrt() <= tol {
            converged = true;
            break;
        }
        let (gu, gv) = (r.dot(&d.du), r.dot(&d.dv));
        let (a, b, c) = (d.du.norm_squared(), d.du.dot(&d.dv), d.dv.norm_squared());
        let (huu, huv, hvv) = (a + r.dot(&d.duu), b + r.dot(&d.duv), c + r.dot(&d.dvv));
        let fix_u = (uv[0] <= bounds[0][0] && gu > 0.0) || (uv[0] >= bounds[0][1] && gu < 0.0);
        let fix_v = (uv[1] <= bounds[1][0] && gv > 0.0) || (uv[1] >= bounds[1][1] && gv < 0.0);
        let step = match (fix_u, fix_v) {
            (true, true) => {
                converged = true;
                break;
            }
            (true, false) => [0.0, step1(gv, hvv, c)],
            (false, true) => [step1(gu, huu, a), 0.0],
            (false, false) => step2(gu, gv, huu, huv, hvv, a, b, c),
        };
        let delta = [clamp(uv[0] + step[0], 0) - uv[0], clamp(uv[1] + step[1], 1) - uv[1]];
        let len = (d.du * delta[0] + d.dv * delta[1]).norm();
        // The step's own rounding floor is ~eps·‖r‖ (far points).
        if len <= tol.max(16.0 * f64::EPSILON * f.sqrt()) {
            converged = true;
            break;
        }
        if iterations >= max_it {
            converged = false;
            break;
        }
        iterations += 1;
        // Predicted decrease of ‖r‖²: once it is below the rounding of ‖r‖² the line
        // search cannot verify it, and the step (in Newton's quadratic regime) is taken
        // as it is.
        let predicted = -(gu * delta[0] + gv * delta[1]);
        // Rounding of ‖r‖²: S carries errors ~eps·‖S‖, so ‖r‖² carries ~2·eps·‖S‖·‖r‖.
        let noise = 64.0 * f64::EPSILON * f.sqrt() * (p.norm() + f.sqrt());
        if predicted <= noise {
            uv = [clamp(uv[0] + delta[0], 0), clamp(uv[1] + delta[1], 1)];
            d = s.eval(uv[0], uv[1]);
            r = d.point.coords - p;
            f = r.norm_squared();
            continue;
        }
        // Backtracking: halve until F does not increase (the box is convex, so every
        // point of the segment is feasible).
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            let cand = [clamp(uv[0] + t * delta[0], 0), clamp(uv[1] + t * delta[1], 1)];
            let dn = s.eval(cand[0], cand[1]);
            let rn = dn.point.coords - p;
            let fn_ = rn.norm_squared();
            if fn_ < f || (fn_ == f && t == 1.0) {
                uv = cand;
                d = dn;
                r = rn;
                f = fn_;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted {
            // No descent along a descent direction: F is flat to rounding here.
            converged = predicted <= 1e3 * noise;
            break;
        }
    }
    Local { uv, d2: f, iterations, converged, d }
}

/// Squared pruning threshold: a bound must beat the best distance by more than `tol`.
#[inline]
fn threshold(d2: f64, tol: f64) -> f64 {
    let t = (d2.sqrt() - tol).max(0.0);
    t * t
}

/// A leaf that survived the first pass: its box bound and its nearest seed sample.
#[derive(Clone, Copy)]
struct Candidate {
    leaf: u32,
    lb: f64,
    sd2: f64,
    /// Global index of the nearest sample.
    sk: u32,
}

/// Per-query work space: the candidate leaves and the hierarchy traversal stack.
#[derive(Default)]
struct Scratch {
    cands: Vec<Candidate>,
    stack: Vec<(u32, f64)>,
}

thread_local! {
    /// Per-thread work space, reused so that a query does not allocate.
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

fn project(s: &NurbsSurface, p: &Point3, o: &NurbsProjectionOptions) -> NurbsProjection {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buf) => project_in(s, p, o, &mut buf),
        Err(_) => project_in(s, p, o, &mut Scratch::default()),
    })
}

fn project_in(s: &NurbsSurface, p: &Point3, o: &NurbsProjectionOptions, scratch: &mut Scratch) -> NurbsProjection {
    let Scratch { cands, stack } = scratch;
    let c = s.cache();
    let (du, dv) = s.domain();
    let dom = [du, dv];
    let centre = [0.5 * (du[0] + du[1]), 0.5 * (dv[0] + dv[1])];
    let tol = if o.tolerance.is_finite() { o.tolerance.max(0.0) * c.size } else { 0.0 };
    let max_it = o.max_iterations;
    let pv = p.coords;
    if !pv.iter().all(|x| x.is_finite()) {
        let d = s.eval(centre[0], centre[1]);
        let (normal, singular) = natural_normal(s, centre, &d, &Vector3::zeros());
        return NurbsProjection {
            projection: Projection { foot_point: d.point, normal, uv: centre, signed_distance: f64::NAN },
            iterations: 0,
            converged: false,
            local_solves: 0,
            on_boundary: false,
            singular,
        };
    }
    let pa = [p.x, p.y, p.z];
    const G: usize = NurbsSurface::SAMPLE_GRID;

    // Pass 1: every leaf whose box is nearer than the nearest seed sample seen so far
    // (an upper bound of the distance: samples lie on the surface). Depth-first, nearer
    // child first, so the bound shrinks early.
    cands.clear();
    stack.clear();
    let mut ub2 = f64::INFINITY;
    let mut seed: Option<(usize, usize)> = None; // (leaf, sample)
    stack.push((0, c.nodes[0].lower_bound2(&pa)));
    while let Some((ni, lb)) = stack.pop() {
        if lb >= ub2 {
            continue;
        }
        let node = &c.nodes[ni as usize];
        if node.count == 0 {
            let (a, b) = (ni + 1, node.first);
            let (la, lb_) = (c.nodes[a as usize].lower_bound2(&pa), c.nodes[b as usize].lower_bound2(&pa));
            let ((near, ln), (far, lf)) = if la <= lb_ { ((a, la), (b, lb_)) } else { ((b, lb_), (a, la)) };
            if lf < ub2 {
                stack.push((far, lf));
            }
            if ln < ub2 {
                stack.push((near, ln));
            }
            continue;
        }
        for li in node.first as usize..(node.first + node.count) as usize {
            let lb = c.leaves[li].lower_bound2(&pa);
            if lb >= ub2 {
                continue;
            }
            let (sd2, sk) = c.nearest_sample(li, &pa);
            cands.push(Candidate { leaf: li as u32, lb, sd2, sk: sk as u32 });
            if sd2 < ub2 {
                ub2 = sd2;
                seed = Some((li, sk));
            }
        }
    }

    // The nearest sample seeds a Newton run over the whole domain: usually the answer,
    // and in any case a distance that prunes most candidates.
    let start = seed.map_or(centre, |(li, sk)| {
        let l = &c.leaves[li];
        c.tangent_seed(sk, &pa, [l.u, l.v])
    });
    let first = newton(s, &pv, start, dom, tol, max_it);
    let mut local_solves = 1;
    let mut best: (Local, bool) = (first, true); // (solve, ran over the whole domain)
    let mut thr = threshold(first.d2, tol);

    // Pass 2: the candidates that can still beat it, nearest box first.
    cands.retain(|k| k.lb < thr);
    cands.sort_unstable_by(|a, b| a.lb.total_cmp(&b.lb));
    for cand in cands.iter() {
        if cand.lb >= thr {
            continue;
        }
        let li = cand.leaf as usize;
        let leaf = &c.leaves[li];
        if !c.leaf_may_beat(li, &pa, thr) {
            continue;
        }
        let smp = &c.samples[G * G * li..G * G * (li + 1)];
        let sd2 = cand.sd2;
        let leaf_bounds = [leaf.u, leaf.v];
        // Within the leaf's convex radius a local minimum is the leaf's minimum;
        // beyond it (near or past a focal point) competing minima are possible, and
        // every sample that is a local minimum of the sample grid and close enough to
        // hide a better point (within the sample slack) seeds a search; on the domain
        // boundary also a 1-D search along it.
        let db = best.0.d2.sqrt();
        let safe = db <= leaf.convex_radius(&pa, db);
        let tseed = c.tangent_seed(cand.sk as usize, &pa, leaf_bounds);
        // Whether the leaf-restricted run from `tseed` has been done already.
        let mut tseed_done = false;
        if !safe {
            let mut sd = [0.0f64; G * G];
            for (k, x) in smp.iter().enumerate() {
                let e = [x.p[0] - pa[0], x.p[1] - pa[1], x.p[2] - pa[2]];
                sd[k] = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
            }
            let reach = (best.0.d2.sqrt() + leaf.sample_slack).powi(2);
            for k in 0..G * G {
                let (a, b) = (k / G, k % G);
                if sd[k] > reach {
                    continue;
                }
                let mut is_min = true;
                for a2 in a.saturating_sub(1)..=(a + 1).min(G - 1) {
                    for b2 in b.saturating_sub(1)..=(b + 1).min(G - 1) {
                        if sd[a2 * G + b2] < sd[k] {
                            is_min = false;
                        }
                    }
                }
                // Along a domain edge, minima of the edge itself (KKT points there)
                // compete too: 1-D local minima of the samples on it.
                let uv = smp[k].uv;
                let edge_u = uv[0] == du[0] || uv[0] == du[1];
                let edge_v = uv[1] == dv[0] || uv[1] == dv[1];
                let min_along_v = (b == 0 || sd[k - 1] >= sd[k]) && (b == G - 1 || sd[k + 1] >= sd[k]);
                let min_along_u = (a == 0 || sd[k - G] >= sd[k]) && (a == G - 1 || sd[k + G] >= sd[k]);
                let mut runs = [None; 3];
                if is_min {
                    let kg = G * G * li + k;
                    tseed_done |= kg == cand.sk as usize;
                    runs[0] = Some(newton(s, &pv, c.tangent_seed(kg, &pa, leaf_bounds), leaf_bounds, tol, max_it));
                }
                if edge_u && min_along_v {
                    runs[1] = Some(newton(s, &pv, uv, [[uv[0], uv[0]], leaf.v], tol, max_it));
                }
                if edge_v && min_along_u {
                    runs[2] = Some(newton(s, &pv, uv, [leaf.u, [uv[1], uv[1]]], tol, max_it));
                }
                for run in runs.into_iter().flatten() {
                    local_solves += 1;
                    if run.d2 < best.0.d2 {
                        best = (run, false);
                        thr = threshold(run.d2, tol);
                    }
                }
            }
        }
        if cand.lb >= thr || !c.leaf_may_beat(li, &pa, thr) {
            // The seeds found a point that the leaf's boxes cannot beat.
            continue;
        }
        let (b, whole) = best;
        let inside = (leaf.u[0]..=leaf.u[1]).contains(&b.uv[0]) && (leaf.v[0]..=leaf.v[1]).contains(&b.uv[1]);
        if safe && whole && b.converged && inside {
            // b is a local minimum over the domain lying in this leaf: by unimodality it
            // is also the leaf's minimum.
            continue;
        }
        let run = if sd2 < b.d2 {
            (newton(s, &pv, tseed, dom, tol, max_it), true)
        } else {
            // Next to the best foot point the leaf's minimum is usually on the shared
            // edge: start there.
            let (wu, wv) = (leaf.u[1] - leaf.u[0], leaf.v[1] - leaf.v[0]);
            let gap_u = (leaf.u[0] - b.uv[0]).max(b.uv[0] - leaf.u[1]).max(0.0);
            let gap_v = (leaf.v[0] - b.uv[1]).max(b.uv[1] - leaf.v[1]).max(0.0);
            let adjacent = gap_u <= wu && gap_v <= wv;
            if !adjacent && tseed_done {
                continue;
            }
            (newton(s, &pv, if adjacent { b.uv } else { tseed }, leaf_bounds, tol, max_it), false)
        };
        local_solves += 1;
        if run.0.d2 < best.0.d2 {
            best = run;
            thr = threshold(run.0.d2, tol);
        }
    }

    let (mut b, whole) = best;
    if !whole {
        // The best came from a leaf-restricted solve; let it move across leaf edges.
        let polish = newton(s, &pv, b.uv, dom, tol, max_it);
        if polish.d2 <= b.d2 {
            b = Local { iterations: b.iterations + polish.iterations, ..polish };
        }
    }

    let uv = b.uv;
    let d = b.d;
    let r = pv - d.point.coords;
    let dist = r.norm();
    let (normal, singular) = natural_normal(s, uv, &d, &r);
    let signed_distance = if r.dot(&normal) < 0.0 { -dist } else { dist };
    // On the boundary to within the solver's tolerance (a foot point reached from the
    // inside stops up to `tol` short of it).
    let near = |x: f64, b: [f64; 2], speed: f64| (x - b[0]).min(b[1] - x) * speed <= 10.0 * tol;
    let on_boundary = near(uv[0], du, d.du.norm()) || near(uv[1], dv, d.dv.norm());
    NurbsProjection {
        projection: Projection { foot_point: d.point, normal, uv, signed_distance },
        iterations: b.iterations,
        converged: b.converged,
        local_solves,
        on_boundary,
        singular,
    }
}

/// The natural unit normal at `uv`, with the documented fallbacks at a singular point
/// (see [`NurbsProjection::singular`]). `r` is p − S(uv).
fn natural_normal(s: &NurbsSurface, uv: [f64; 2], d: &SurfaceDerivs, r: &Vector3) -> (Vector3, bool) {
    let regular = |d: &SurfaceDerivs| {
        let n = d.du.cross(&d.dv);
        let l = n.norm();
        // Singular when S_u ∥ S_v to rounding, or either vanishes.
        (l > 1e-10 * d.du.norm() * d.dv.norm() && l > 0.0 && l.is_finite()).then(|| n / l)
    };
    if let Some(n) = regular(d) {
        return (n, false);
    }
    let (du, dv) = s.domain();
    let inward = [
        uv[0] + 1e-6 * (0.5 * (du[0] + du[1]) - uv[0]),
        uv[1] + 1e-6 * (0.5 * (dv[0] + dv[1]) - uv[1]),
    ];
    if inward != uv {
        if let Some(n) = regular(&s.eval(inward[0], inward[1])) {
            return (n, true);
        }
    }
    let l = r.norm();
    if l > 0.0 && l.is_finite() {
        return (r / l, true);
    }
    (Vector3::z(), true)
}

