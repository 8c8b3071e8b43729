//! NURBS evaluation and global projection, checked against independent truths: a
//! recursive Cox–de Boor evaluator written here, finite differences, closed-form
//! distances (cylinder, planar quadrilateral) and brute-force dense sampling with local
//! refinement.
// Index loops mirror the textbook algorithms (P&T) over several parallel arrays.
#![allow(clippy::needless_range_loop)]
use mesometry_core::query::NurbsProjectionOptions;
use mesometry_core::{CoreError, NurbsSurface, Point3, Surface, SurfaceGeometry, SurfaceKind, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

// ---------------------------------------------------------------------------------------
// Independent reference evaluator: the recursive definitions (P&T Eqs. 2.5 and 2.9),
// summed over all control points, quotient rule for the rational case.

struct Reference {
    p: usize,
    q: usize,
    ku: Vec<f64>,
    kv: Vec<f64>,
    nu: usize,
    nv: usize,
    pw: Vec<[f64; 4]>,
}

/// The k-th derivative of N_{i,p} at t, by recursion; the last nonempty span is closed.
fn basis(k: &[f64], i: usize, p: usize, t: f64, d: usize) -> f64 {
    if d > p {
        return 0.0;
    }
    if p == 0 {
        let last = k[k.len() - 1];
        let inside = (k[i] <= t && t < k[i + 1]) || (t == last && k[i] < k[i + 1] && k[i + 1] == last);
        return if inside { 1.0 } else { 0.0 };
    }
    let (a, b) = (k[i + p] - k[i], k[i + p + 1] - k[i + 1]);
    if d == 0 {
        let l = if a > 0.0 { (t - k[i]) / a * basis(k, i, p - 1, t, 0) } else { 0.0 };
        let r = if b > 0.0 { (k[i + p + 1] - t) / b * basis(k, i + 1, p - 1, t, 0) } else { 0.0 };
        l + r
    } else {
        let l = if a > 0.0 { basis(k, i, p - 1, t, d - 1) / a } else { 0.0 };
        let r = if b > 0.0 { basis(k, i + 1, p - 1, t, d - 1) / b } else { 0.0 };
        p as f64 * (l - r)
    }
}

type Derivs6 = [Vector3; 6]; // S, Su, Sv, Suu, Suv, Svv

impl Reference {
    fn new(s: &NurbsSurface) -> Self {
        let pw = s
            .control_points
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let w = s.weights.as_ref().map_or(1.0, |w| w[k]);
                [c.x * w, c.y * w, c.z * w, w]
            })
            .collect();
        Reference {
            p: s.degree_u,
            q: s.degree_v,
            ku: s.knots_u.clone(),
            kv: s.knots_v.clone(),
            nu: s.count_u,
            nv: s.count_v,
            pw,
        }
    }

    fn eval(&self, u: f64, v: f64) -> Derivs6 {
        let bu: Vec<[f64; 3]> = (0..self.nu).map(|i| std::array::from_fn(|d| basis(&self.ku, i, self.p, u, d))).collect();
        let bv: Vec<[f64; 3]> = (0..self.nv).map(|j| std::array::from_fn(|d| basis(&self.kv, j, self.q, v, d))).collect();
        // Homogeneous sums A_(a,b) = Σ N_i^(a) N_j^(b) Pw_ij for (a, b) in the six orders.
        let orders = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)];
        let mut h = [[0.0f64; 4]; 6];
        for i in 0..self.nu {
            for j in 0..self.nv {
                let pw = self.pw[i * self.nv + j];
                for (o, &(a, b)) in orders.iter().enumerate() {
                    let f = bu[i][a] * bv[j][b];
                    for c in 0..4 {
                        h[o][c] += f * pw[c];
                    }
                }
            }
        }
        let a = |o: usize| Vector3::new(h[o][0], h[o][1], h[o][2]);
        let w = |o: usize| h[o][3];
        let s = a(0) / w(0);
        let su = (a(1) - s * w(1)) / w(0);
        let sv = (a(2) - s * w(2)) / w(0);
        let suu = (a(3) - su * 2.0 * w(1) - s * w(3)) / w(0);
        let suv = (a(4) - su * w(2) - sv * w(1) - s * w(4)) / w(0);
        let svv = (a(5) - sv * 2.0 * w(2) - s * w(5)) / w(0);
        [s, su, sv, suu, suv, svv]
    }
}

// ---------------------------------------------------------------------------------------
// Independent brute force: a dense grid of surface points, then Newton refinement (own
// code, own evaluator) of every grid local minimum that could be the global one —
// interior basins in 2-D, edges in 1-D, corners as they are.

struct Brute {
    r: Reference,
    g: usize,
    us: Vec<f64>,
    vs: Vec<f64>,
    pts: Vec<[f64; 3]>,
    /// Half the largest grid-cell diagonal in space: a grid point lies within it of any
    /// surface point, so the grid overestimates every basin's minimum by at most this.
    slack: f64,
    width: [f64; 2],
}

impl Brute {
    fn new(s: &NurbsSurface, g: usize) -> Self {
        let r = Reference::new(s);
        let (du, dv) = s.domain();
        let us: Vec<f64> = (0..g).map(|i| du[0] + (du[1] - du[0]) * i as f64 / (g - 1) as f64).collect();
        let vs: Vec<f64> = (0..g).map(|i| dv[0] + (dv[1] - dv[0]) * i as f64 / (g - 1) as f64).collect();
        let bu: Vec<Vec<f64>> = us.iter().map(|&u| (0..r.nu).map(|i| basis(&r.ku, i, r.p, u, 0)).collect()).collect();
        let bv: Vec<Vec<f64>> = vs.iter().map(|&v| (0..r.nv).map(|j| basis(&r.kv, j, r.q, v, 0)).collect()).collect();
        let mut pts = Vec::with_capacity(g * g);
        for a in 0..g {
            for b in 0..g {
                let mut h = [0.0; 4];
                for i in 0..r.nu {
                    for j in 0..r.nv {
                        let f = bu[a][i] * bv[b][j];
                        for c in 0..4 {
                            h[c] += f * r.pw[i * r.nv + j][c];
                        }
                    }
                }
                pts.push([h[0] / h[3], h[1] / h[3], h[2] / h[3]]);
            }
        }
        let d = |x: [f64; 3], y: [f64; 3]| ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt();
        let mut slack: f64 = 0.0;
        for a in 0..g - 1 {
            for b in 0..g - 1 {
                let c = d(pts[a * g + b], pts[(a + 1) * g + b + 1]).max(d(pts[(a + 1) * g + b], pts[a * g + b + 1]));
                slack = slack.max(0.5 * c);
            }
        }
        Brute { r, g, us, vs, pts, slack, width: [du[1] - du[0], dv[1] - dv[0]] }
    }

    /// Distance from p to the patch.
    fn distance(&self, p: &Point3, buf: &mut Vec<f64>) -> f64 {
        let g = self.g;
        buf.clear();
        let mut min = f64::INFINITY;
        for x in &self.pts {
            let d2 = (x[0] - p.x).powi(2) + (x[1] - p.y).powi(2) + (x[2] - p.z).powi(2);
            min = min.min(d2);
            buf.push(d2);
        }
        // Twice the slack: a basin whose true minimum beats the best grid point has a grid
        // point within `slack` of it.
        let thr = (min.sqrt() + 2.0 * self.slack).powi(2);
        let mut best = min.sqrt();
        let (du, dv) = (self.us[0], self.vs[0]);
        let (du1, dv1) = (self.us[g - 1], self.vs[g - 1]);
        for a in 0..g {
            for b in 0..g {
                let d2 = buf[a * g + b];
                if d2 > thr {
                    continue;
                }
                let edge_u = a == 0 || a == g - 1;
                let edge_v = b == 0 || b == g - 1;
                let at = |a: isize, b: isize| {
                    if a < 0 || b < 0 || a >= g as isize || b >= g as isize {
                        f64::INFINITY
                    } else {
                        buf[a as usize * g + b as usize]
                    }
                };
                let (ai, bi) = (a as isize, b as isize);
                if edge_u && edge_v {
                    // A corner: the minimum may lie on either edge between it and the
                    // next grid point.
                    let (u, v) = (self.us[a], self.vs[b]);
                    best = best.min(self.newton_1d(p, [u, v], 0)).min(self.newton_1d(p, [u, v], 1));
                    continue;
                }
                if edge_u {
                    // 1-D along v on the edge u = const.
                    if d2 <= at(ai, bi - 1) && d2 <= at(ai, bi + 1) {
                        let u = if a == 0 { du } else { du1 };
                        best = best.min(self.newton_1d(p, [u, self.vs[b]], 1));
                    }
                } else if edge_v && d2 <= at(ai - 1, bi) && d2 <= at(ai + 1, bi) {
                    let v = if b == 0 { dv } else { dv1 };
                    best = best.min(self.newton_1d(p, [self.us[a], v], 0));
                }
                // Interior basins (also from grid points on an edge: the basin's minimum
                // may be interior and close to the edge).
                let mut is_min = true;
                for da in -1..=1 {
                    for db in -1..=1 {
                        if (da, db) != (0, 0) && at(ai + da, bi + db) < d2 {
                            is_min = false;
                        }
                    }
                }
                if is_min {
                    best = best.min(self.newton_2d(p, [self.us[a], self.vs[b]]));
                }
            }
        }
        best
    }

    fn in_domain(&self, uv: [f64; 2]) -> bool {
        uv[0] >= self.us[0] && uv[0] <= self.us[self.g - 1] && uv[1] >= self.vs[0] && uv[1] <= self.vs[self.g - 1]
    }

    /// Interior Newton with the full Hessian; INFINITY when it leaves the domain (that
    /// basin's minimum is then on the boundary, which the 1-D searches cover).
    fn newton_2d(&self, p: &Point3, mut uv: [f64; 2]) -> f64 {
        let f = |uv: [f64; 2]| (self.r.eval(uv[0], uv[1])[0] - p.coords).norm_squared();
        for _ in 0..100 {
            let [s, su, sv, suu, suv, svv] = self.r.eval(uv[0], uv[1]);
            let r = s - p.coords;
            let (gu, gv) = (r.dot(&su), r.dot(&sv));
            let (a, b, c) = (su.dot(&su) + r.dot(&suu), su.dot(&sv) + r.dot(&suv), sv.dot(&sv) + r.dot(&svv));
            let det = a * c - b * b;
            let (mut du, mut dv) = if a > 0.0 && det > 0.0 {
                ((-gu * c + gv * b) / det, (-gv * a + gu * b) / det)
            } else {
                (-gu / su.norm_squared().max(1e-300), -gv / sv.norm_squared().max(1e-300))
            };
            let f0 = r.norm_squared();
            let mut k = 0;
            while f([uv[0] + du, uv[1] + dv]) > f0 && k < 60 {
                du *= 0.5;
                dv *= 0.5;
                k += 1;
            }
            uv = [uv[0] + du, uv[1] + dv];
            if !self.in_domain(uv) {
                return f64::INFINITY;
            }
            if du.abs() < 1e-15 * self.width[0] && dv.abs() < 1e-15 * self.width[1] {
                break;
            }
        }
        f(uv).sqrt()
    }

    /// Newton along an edge in parameter `k` (the other held), clamped to the edge.
    fn newton_1d(&self, p: &Point3, mut uv: [f64; 2], k: usize) -> f64 {
        let lo = if k == 0 { self.us[0] } else { self.vs[0] };
        let hi = if k == 0 { self.us[self.g - 1] } else { self.vs[self.g - 1] };
        let f = |uv: [f64; 2]| (self.r.eval(uv[0], uv[1])[0] - p.coords).norm_squared();
        for _ in 0..100 {
            let d = self.r.eval(uv[0], uv[1]);
            let (st, stt) = if k == 0 { (d[1], d[3]) } else { (d[2], d[5]) };
            let r = d[0] - p.coords;
            let g = r.dot(&st);
            let h = st.dot(&st) + r.dot(&stt);
            let mut step = if h > 0.0 { -g / h } else { -g / st.norm_squared().max(1e-300) };
            let f0 = r.norm_squared();
            let next = |s: f64| {
                let mut x = uv;
                x[k] = (x[k] + s).clamp(lo, hi);
                x
            };
            let mut n = 0;
            while f(next(step)) > f0 && n < 60 {
                step *= 0.5;
                n += 1;
            }
            let x = next(step);
            let moved = (x[k] - uv[k]).abs();
            uv = x;
            if moved < 1e-15 * self.width[k] {
                break;
            }
        }
        f(uv).sqrt()
    }
}

// ---------------------------------------------------------------------------------------
// Test surfaces.

fn clamped_uniform(p: usize, n: usize) -> Vec<f64> {
    let spans = n - p;
    let mut k = vec![0.0; p + 1];
    k.extend((1..spans).map(|i| i as f64 / spans as f64));
    k.extend(vec![1.0; p + 1]);
    k
}

/// A wavy bicubic B-spline over 1000 × 1000 µm, 16 × 16 control points, non-uniform
/// knots in v, waves of 60 + 25 µm amplitude.
fn wavy() -> NurbsSurface {
    let n = 16;
    let ku = clamped_uniform(3, n);
    let mut kv = clamped_uniform(3, n);
    for (i, k) in kv.iter_mut().enumerate().take(n).skip(4) {
        *k += 0.02 * (i as f64 * 1.7).sin() / 13.0; // keeps them increasing
    }
    let mut cps = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (1000.0 * i as f64 / 15.0, 1000.0 * j as f64 / 15.0);
            let z = 60.0 * (std::f64::consts::TAU * x / 400.0).sin() * (std::f64::consts::TAU * y / 550.0).cos()
                + 25.0 * (std::f64::consts::TAU * (x + 0.6 * y) / 300.0).sin();
            cps.push(Point3::new(x, y, z));
        }
    }
    NurbsSurface::try_new(3, 3, ku, kv, n, n, cps, None).unwrap()
}

/// Exact quarter cylinder of radius `r`, height `h` about the z axis, angles 0 ..= 90°:
/// rational quadratic in u (weights 1, √½, 1), linear in v.
fn quarter_cylinder(r: f64, h: f64) -> NurbsSurface {
    let w = std::f64::consts::FRAC_1_SQRT_2;
    let ring = [Point3::new(r, 0.0, 0.0), Point3::new(r, r, 0.0), Point3::new(0.0, r, 0.0)];
    let mut cps = Vec::new();
    let mut ws = Vec::new();
    for (i, c) in ring.iter().enumerate() {
        for z in [0.0, h] {
            cps.push(Point3::new(c.x, c.y, z));
            ws.push(if i == 1 { w } else { 1.0 });
        }
    }
    NurbsSurface::try_new(2, 1, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0], vec![0.0, 0.0, 1.0, 1.0], 3, 2, cps, Some(ws)).unwrap()
}

/// Degree (5, 4), 9 × 7 control points, non-uniform knots with a double interior knot.
fn quintic() -> NurbsSurface {
    let ku = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.55, 0.55, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
    let kv = vec![-2.0, -2.0, -2.0, -2.0, -2.0, -0.5, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0];
    let (nu, nv) = (9, 7);
    let mut cps = Vec::new();
    for i in 0..nu {
        for j in 0..nv {
            let (x, y) = (100.0 * i as f64, 120.0 * j as f64);
            let z = 80.0 * ((i * 7 + j * 3) % 5) as f64 / 4.0 - 40.0 + 0.05 * x;
            cps.push(Point3::new(x + 10.0 * (j as f64).sin(), y, z));
        }
    }
    NurbsSurface::try_new(5, 4, ku, kv, nu, nv, cps, None).unwrap()
}

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn bbox(s: &NurbsSurface) -> (Point3, Point3) {
    let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut hi = -lo;
    for c in &s.control_points {
        for k in 0..3 {
            lo[k] = lo[k].min(c[k]);
            hi[k] = hi[k].max(c[k]);
        }
    }
    (lo, hi)
}

/// Points uniform in the control box enlarged by `grow` of the size on every side.
fn box_points(s: &NurbsSurface, n: usize, grow: f64, seed: u64) -> Vec<Point3> {
    let (lo, hi) = bbox(s);
    let g = grow * s.size();
    let mut r = rng(seed);
    (0..n)
        .map(|_| Point3::from(Vector3::from_fn(|k, _| r.random_range(lo[k] - g..hi[k] + g))))
        .collect()
}

/// Points within ±`band` · size of the surface along its normal.
fn near_points(s: &NurbsSurface, n: usize, band: f64, seed: u64) -> Vec<Point3> {
    let ((u0, u1), (v0, v1)) = {
        let (du, dv) = s.domain();
        ((du[0], du[1]), (dv[0], dv[1]))
    };
    let mut r = rng(seed);
    (0..n)
        .map(|_| {
            let (u, v) = (r.random_range(u0..u1), r.random_range(v0..v1));
            let d = s.eval(u, v);
            d.point + d.normal().unwrap() * (band * s.size() * r.random_range(-1.0..1.0))
        })
        .collect()
}

/// Compares the projection with brute force on `pts`; returns (max |Δd| / size,
/// fraction converged within 10 iterations, mean iterations, mean local solves).
fn compare_with_brute(s: &NurbsSurface, pts: &[Point3], grid: usize) -> (f64, f64, f64, f64) {
    let brute = Brute::new(s, grid);
    let opts = NurbsProjectionOptions::default();
    let rows: Vec<(f64, usize, bool, usize)> = pts
        .par_iter()
        .map_init(Vec::new, |buf, p| {
            let r = s.project_with(p, &opts);
            let pr = r.projection;
            assert!(pr.signed_distance.is_finite() && pr.normal.iter().all(|x| x.is_finite()));
            assert!(((pr.normal.norm()) - 1.0).abs() < 1e-12);
            // The foot point is S(uv) and the distance is |p − foot|.
            assert!((s.point_at(pr.uv[0], pr.uv[1]) - pr.foot_point).norm() <= 1e-12 * s.size());
            assert!(((p - pr.foot_point).norm() - pr.signed_distance.abs()).abs() <= 1e-12 * s.size());
            let d = brute.distance(p, buf);
            ((pr.signed_distance.abs() - d).abs() / s.size(), r.iterations, r.converged, r.local_solves)
        })
        .collect();
    let worst = rows.iter().map(|r| r.0).fold(0.0, f64::max);
    let within10 = rows.iter().filter(|r| r.1 <= 10 && r.2).count() as f64 / rows.len() as f64;
    let mean_it = rows.iter().map(|r| r.1 as f64).sum::<f64>() / rows.len() as f64;
    let mean_solves = rows.iter().map(|r| r.3 as f64).sum::<f64>() / rows.len() as f64;
    (worst, within10, mean_it, mean_solves)
}

// ---------------------------------------------------------------------------------------
// Tests.

#[test]
fn wavy_bicubic_projection_matches_brute_force_for_10k_points() {
    let s = wavy();
    // Half uniform in the box grown by 10 % of the size (up to ~230 µm off the surface,
    // beyond the ~70 µm radii of curvature of the crests: competing minima), half in a
    // ±5 % band about the surface.
    let mut pts = box_points(&s, 5000, 0.1, 11);
    pts.extend(near_points(&s, 5000, 0.05, 12));
    // 301² grid (cells ≈ 3.3 µm): fine enough that every basin has a grid local minimum;
    // the refinement then converges to rounding, so 1e-9 of the size (1.4e-6 µm) is a
    // margin of ~10⁴ over the f64 rounding of distances of ~10³ µm.
    let (worst, within10, mean_it, mean_solves) = compare_with_brute(&s, &pts, 301);
    println!(
        "wavy bicubic, {} points: max |d − d_brute| = {:.3e} of size {:.1} µm; \
         Newton ≤ 10 iterations for {:.3} %; mean iterations {:.2}; mean local solves {:.2}",
        pts.len(),
        worst,
        s.size(),
        100.0 * within10,
        mean_it,
        mean_solves
    );
    assert!(worst <= 1e-9, "max deviation from brute force {worst:e} of size");
    assert!(within10 >= 0.99, "only {within10} of points converged within 10 iterations");
}

#[test]
fn evaluation_matches_independent_cox_de_boor() {
    let mut r = rng(3);
    for s in [wavy(), quarter_cylinder(250.0, 150.0), quintic()] {
        let refe = Reference::new(&s);
        let (du, dv) = s.domain();
        let (wu, wv) = (du[1] - du[0], dv[1] - dv[0]);
        // Include the domain corners and edges, where the last span is closed.
        let mut uvs = vec![[du[0], dv[0]], [du[1], dv[1]], [du[0], dv[1]], [du[1], dv[0]]];
        uvs.extend((0..300).map(|_| [r.random_range(du[0]..=du[1]), r.random_range(dv[0]..=dv[1])]));
        for [u, v] in uvs {
            let a = s.eval(u, v);
            let b = refe.eval(u, v);
            let got = [a.point.coords, a.du, a.dv, a.duu, a.duv, a.dvv];
            // Order k derivative scales as size / width^k; both evaluations sum a few
            // dozen terms of that size, so agreement is to ~1e-13 relative.
            let scale = [1.0, wu, wv, wu * wu, wu * wv, wv * wv];
            for k in 0..6 {
                let tol = 1e-11 * s.size() / scale[k];
                assert!((got[k] - b[k]).norm() <= tol, "derivative {k} at ({u}, {v}): {} vs {}", got[k], b[k]);
            }
        }
    }
}

#[test]
fn derivatives_match_finite_differences() {
    let mut r = rng(4);
    for s in [wavy(), quarter_cylinder(250.0, 150.0), quintic()] {
        let (du, dv) = s.domain();
        let (wu, wv) = (du[1] - du[0], dv[1] - dv[0]);
        let (hu, hv) = (1e-5 * wu, 1e-5 * wv);
        for _ in 0..300 {
            let u = r.random_range(du[0] + hu..du[1] - hu);
            let v = r.random_range(dv[0] + hv..dv[1] - hv);
            let d = s.eval(u, v);
            let e = |a: f64, b: f64| s.eval(u + a * hu, v + b * hv);
            let fu = (e(1.0, 0.0).point - e(-1.0, 0.0).point) / (2.0 * hu);
            let fv = (e(0.0, 1.0).point - e(0.0, -1.0).point) / (2.0 * hv);
            let fuu = (e(1.0, 0.0).du - e(-1.0, 0.0).du) / (2.0 * hu);
            let fuv = (e(0.0, 1.0).du - e(0.0, -1.0).du) / (2.0 * hv);
            let fvv = (e(0.0, 1.0).dv - e(0.0, -1.0).dv) / (2.0 * hv);
            // Central differences: truncation h²/6·|S'''| ≲ 1e-10·(size/width^k)·(spans)³
            // ≈ 1e-6 relative for 13 spans (and O(h) where a third derivative jumps at a
            // knot); rounding eps·size/h ≈ 1e-11 relative. 1e-5 relative covers both.
            let tol = |k1: f64, k2: f64| 1e-5 * s.size() / (k1 * k2);
            assert!((fu - d.du).norm() <= tol(wu, 1.0), "S_u {fu} vs {}", d.du);
            assert!((fv - d.dv).norm() <= tol(wv, 1.0), "S_v {fv} vs {}", d.dv);
            assert!((fuu - d.duu).norm() <= tol(wu, wu), "S_uu {fuu} vs {}", d.duu);
            assert!((fuv - d.duv).norm() <= tol(wu, wv), "S_uv {fuv} vs {}", d.duv);
            assert!((fvv - d.dvv).norm() <= tol(wv, wv), "S_vv {fvv} vs {}", d.dvv);
        }
    }
}

#[test]
fn rational_quarter_cylinder_matches_closed_form() {
    let (rad, h) = (250.0, 150.0);
    let s = quarter_cylinder(rad, h);
    assert!(s.is_rational());
    // Exactness of the NURBS circle: every surface point is at radius R.
    for k in 0..=100 {
        let p = s.point_at(k as f64 / 100.0, 0.3);
        assert!((p.x.hypot(p.y) - rad).abs() < 1e-12 * rad);
    }
    let mut r = rng(5);
    for _ in 0..3000 {
        let p = Point3::new(r.random_range(-200.0..400.0), r.random_range(-200.0..400.0), r.random_range(-100.0..250.0));
        // Closed form: |p − S|² = |p_xy − R e(θ)|² + (p_z − z)² separates; z* = clamp,
        // θ* = atan2 inside the quarter, else the nearer end of the arc.
        let zs = p.z.clamp(0.0, h);
        let th = p.y.atan2(p.x);
        let dxy = |t: f64| (p.x - rad * t.cos()).hypot(p.y - rad * t.sin());
        let ts = if (0.0..=std::f64::consts::FRAC_PI_2).contains(&th) {
            th
        } else if dxy(0.0) <= dxy(std::f64::consts::FRAC_PI_2) {
            0.0
        } else {
            std::f64::consts::FRAC_PI_2
        };
        let d = dxy(ts).hypot(p.z - zs);
        let pr = s.project(&p);
        // Distances ≲ 700 µm in f64: rounding ~1e-13; 1e-9 of the size is generous.
        assert!((pr.signed_distance.abs() - d).abs() <= 1e-9 * s.size(), "{p}: {} vs {d}", pr.signed_distance);
        let rho = p.x.hypot(p.y);
        if ts == th && (0.0..=h).contains(&p.z) && rho > 1.0 {
            // Foot point on the face proper: radial, outward normal, sign of ρ − R.
            let foot = Point3::new(rad * th.cos(), rad * th.sin(), p.z);
            let ef = (pr.foot_point - foot).norm();
            assert!(ef <= 1e-9 * s.size(), "{p}: foot off by {ef:e}: {:?}", s.project_with(&p, &NurbsProjectionOptions::default()));
            let en = (pr.normal - Vector3::new(th.cos(), th.sin(), 0.0)).norm();
            assert!(en < 1e-9, "{p}: normal {} off by {en:e}", pr.normal);
            assert!((pr.signed_distance - (rho - rad)).abs() <= 1e-9 * s.size());
        }
    }
}

#[test]
fn bilinear_planar_quad_matches_closed_form() {
    // A tilted, non-rectangular convex planar quadrilateral as a degree (1, 1) patch.
    let (e1, e2) = (Vector3::new(1.0, 0.0, 0.3).normalize(), Vector3::new(0.0, 1.0, -0.2).normalize());
    let e2 = (e2 - e1 * e1.dot(&e2)).normalize();
    let n = e1.cross(&e2);
    let o = Point3::new(5.0, -3.0, 2.0);
    let q = |a: f64, b: f64| o + e1 * a + e2 * b;
    let (c00, c01, c10, c11) = (q(0.0, 0.0), q(20.0, 100.0), q(150.0, -10.0), q(120.0, 130.0));
    let k = vec![0.0, 0.0, 1.0, 1.0];
    let s = NurbsSurface::try_new(1, 1, k.clone(), k, 2, 2, vec![c00, c01, c10, c11], None).unwrap();
    let poly = [c00, c10, c11, c01]; // boundary in order
    let seg = |p: &Point3, a: &Point3, b: &Point3| {
        let t = ((p - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
        (p - (a + (b - a) * t)).norm()
    };
    let mut r = rng(6);
    for _ in 0..3000 {
        let p = q(r.random_range(-60.0..210.0), r.random_range(-60.0..190.0)) + n * r.random_range(-80.0..80.0);
        let h = (p - o).dot(&n);
        let inplane = p - n * h;
        // Inside the convex quad iff on the left of every edge (counter-clockwise in e1, e2).
        let inside = (0..4).all(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % 4]);
            (b - a).cross(&(inplane - a)).dot(&n) >= 0.0
        });
        let d = if inside { h.abs() } else { (0..4).map(|i| seg(&p, &poly[i], &poly[(i + 1) % 4])).fold(f64::INFINITY, f64::min) };
        let pr = s.project(&p);
        // Distances ≲ 300 µm: rounding ~1e-13; tolerance 1e-9 of the size.
        assert!((pr.signed_distance.abs() - d).abs() <= 1e-9 * s.size(), "{p}: {} vs {d}", pr.signed_distance);
        assert!((pr.normal - n).norm() < 1e-9, "normal {}", pr.normal);
        if inside {
            assert!((pr.signed_distance - h).abs() <= 1e-9 * s.size());
        }
    }
}

#[test]
fn twisted_bilinear_and_quintic_match_brute_force() {
    let k = vec![0.0, 0.0, 1.0, 1.0];
    let cps = vec![
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(0.0, 300.0, 120.0),
        Point3::new(300.0, 0.0, 120.0),
        Point3::new(300.0, 300.0, -40.0),
    ];
    let twisted = NurbsSurface::try_new(1, 1, k.clone(), k, 2, 2, cps, None).unwrap();
    for (name, s, n) in [("twisted bilinear", twisted, 1500), ("degree (5, 4)", quintic(), 1500)] {
        let mut pts = box_points(&s, n / 2, 0.15, 21);
        pts.extend(near_points(&s, n / 2, 0.05, 22));
        let (worst, within10, mean_it, _) = compare_with_brute(&s, &pts, 301);
        println!("{name}: max |d − d_brute| = {worst:.3e} of size; ≤ 10 iterations {:.2} %; mean {mean_it:.2}", 100.0 * within10);
        assert!(worst <= 1e-9, "{name}: {worst:e}");
    }
}

#[test]
fn far_points_match_brute_force() {
    let s = wavy();
    let (lo, hi) = bbox(&s);
    let c = lo + (hi - lo) * 0.5;
    let mut r = rng(7);
    let pts: Vec<Point3> = (0..200)
        .map(|k| {
            let dir = Vector3::from_fn(|_, _| r.random_range(-1.0..1.0)).normalize();
            c + dir * (s.size() * 10f64.powf(1.0 + 3.0 * k as f64 / 200.0))
        })
        .collect();
    // Distances up to 1e4 · size: f64 rounding of the distance itself is ~1e-12 of the
    // size, well within 1e-9.
    let (worst, _, _, _) = compare_with_brute(&s, &pts, 301);
    println!("far points (10–10⁴ × size): max |d − d_brute| = {worst:.3e} of size");
    assert!(worst <= 1e-9);
    for p in &pts {
        assert!(s.project_with(p, &NurbsProjectionOptions::default()).converged);
    }
}

#[test]
fn boundary_points_and_points_beyond_the_boundary() {
    let s = wavy();
    let (du, dv) = s.domain();
    let mut r = rng(8);
    // On the boundary: distance 0 (to rounding) and the foot point's parameters.
    for k in 0..200 {
        let t = r.random_range(0.0..1.0);
        let uv = match k % 5 {
            0 => [du[0], dv[0] + t * (dv[1] - dv[0])],
            1 => [du[1], dv[0] + t * (dv[1] - dv[0])],
            2 => [du[0] + t * (du[1] - du[0]), dv[0]],
            3 => [du[0] + t * (du[1] - du[0]), dv[1]],
            _ => [[du[0], du[1]][k % 2], [dv[0], dv[1]][(k / 2) % 2]],
        };
        let p = s.point_at(uv[0], uv[1]);
        let pr = s.project_with(&p, &NurbsProjectionOptions::default());
        assert!(pr.projection.signed_distance.abs() <= 1e-9 * s.size());
        assert!(pr.on_boundary, "{uv:?} -> {:?}", pr.projection.uv);
        assert!((pr.projection.foot_point - p).norm() <= 1e-9 * s.size());
    }
    // Beyond the boundary, in the tangent plane and out of it: foot point on the edge.
    let mut pts = Vec::new();
    for _ in 0..400 {
        let t = r.random_range(0.0..1.0);
        let (uv, out) = match r.random_range(0..4) {
            0 => ([du[0], dv[0] + t * (dv[1] - dv[0])], -1.0),
            1 => ([du[1], dv[0] + t * (dv[1] - dv[0])], 1.0),
            2 => ([du[0] + t * (du[1] - du[0]), dv[0]], -1.0),
            _ => ([du[0] + t * (du[1] - du[0]), dv[1]], 1.0),
        };
        let d = s.eval(uv[0], uv[1]);
        let along = if uv[0] == du[0] || uv[0] == du[1] { d.du } else { d.dv };
        let n = d.normal().unwrap();
        pts.push(d.point + along.normalize() * (out * r.random_range(1.0..100.0)) + n * r.random_range(-50.0..50.0));
    }
    for p in &pts {
        assert!(s.project_with(p, &NurbsProjectionOptions::default()).on_boundary);
    }
    let (worst, _, _, _) = compare_with_brute(&s, &pts, 301);
    println!("beyond the boundary: max |d − d_brute| = {worst:.3e} of size");
    assert!(worst <= 1e-9);
}

#[test]
fn singular_foot_point_has_a_finite_normal() {
    // Triangle (0,0,0), (100,0,0), (0,100,0) as a bilinear patch whose u = 0 edge is
    // collapsed to the apex; S_u × S_v = (0, 0, u·10⁴) is +z away from the apex.
    let a = Point3::origin();
    let k = vec![0.0, 0.0, 1.0, 1.0];
    let cps = vec![a, a, Point3::new(100.0, 0.0, 0.0), Point3::new(0.0, 100.0, 0.0)];
    let s = NurbsSurface::try_new(1, 1, k.clone(), k, 2, 2, cps, None).unwrap();
    for p in [Point3::new(-10.0, -10.0, 5.0), Point3::new(-10.0, -10.0, -5.0), Point3::new(0.0, 0.0, 0.0)] {
        let r = s.project_with(&p, &NurbsProjectionOptions::default());
        let pr = r.projection;
        assert!(r.singular);
        assert!(pr.foot_point.coords.norm() < 1e-9);
        assert!((pr.normal - Vector3::z()).norm() < 1e-9, "{}", pr.normal);
        assert!((pr.signed_distance - p.z.signum() * p.coords.norm()).abs() < 1e-9 || p == a);
    }
    // A non-finite query point is an answer, not a panic.
    let r = s.project_with(&Point3::new(f64::NAN, 0.0, 0.0), &NurbsProjectionOptions::default());
    assert!(r.projection.signed_distance.is_nan() && !r.converged);
}

#[test]
fn invalid_definitions_are_rejected() {
    let k = || vec![0.0, 0.0, 1.0, 1.0];
    let cps = || vec![Point3::origin(), Point3::new(0.0, 1.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0)];
    type Case = (usize, usize, Vec<f64>, Vec<f64>, usize, usize, Vec<Point3>, Option<Vec<f64>>);
    let ok: Case = (1, 1, k(), k(), 2, 2, cps(), None);
    let build = |c: Case| NurbsSurface::try_new(c.0, c.1, c.2, c.3, c.4, c.5, c.6, c.7);
    assert!(build(ok.clone()).is_ok());
    let mut nan_cp = cps();
    nan_cp[2].y = f64::NAN;
    let cases: Vec<(&str, Case)> = vec![
        ("degree 0", (0, 1, vec![0.0, 0.5, 1.0], k(), 2, 2, cps(), None)),
        ("degree too high", (32, 1, k(), k(), 2, 2, cps(), None)),
        ("too few control points", (2, 1, vec![0.0, 0.0, 0.0, 1.0, 1.0], k(), 2, 2, cps(), None)),
        ("knot count", (1, 1, vec![0.0, 0.0, 1.0], k(), 2, 2, cps(), None)),
        ("decreasing knots", (1, 1, vec![0.0, 0.0, 1.0, 1.0], vec![1.0, 1.0, 0.0, 0.0], 2, 2, cps(), None)),
        ("unclamped", (1, 1, vec![0.0, 0.5, 1.0, 1.5], k(), 2, 2, cps(), None)),
        ("empty domain", (1, 1, vec![0.0, 0.0, 0.0, 0.0], k(), 2, 2, cps(), None)),
        ("NaN knot", (1, 1, vec![0.0, 0.0, f64::NAN, f64::NAN], k(), 2, 2, cps(), None)),
        ("control point count", (1, 1, k(), k(), 2, 2, cps()[..3].to_vec(), None)),
        ("NaN control point", (1, 1, k(), k(), 2, 2, nan_cp, None)),
        ("weight count", (1, 1, k(), k(), 2, 2, cps(), Some(vec![1.0; 3]))),
        ("zero weight", (1, 1, k(), k(), 2, 2, cps(), Some(vec![1.0, 0.0, 1.0, 1.0]))),
        ("negative weight", (1, 1, k(), k(), 2, 2, cps(), Some(vec![1.0, -1.0, 1.0, 1.0]))),
        ("infinite weight", (1, 1, k(), k(), 2, 2, cps(), Some(vec![1.0, f64::INFINITY, 1.0, 1.0]))),
        ("count overflow", (1, 1, k(), k(), usize::MAX, 2, cps(), None)),
    ];
    for (name, c) in cases {
        match build(c) {
            Err(CoreError::InvalidNurbs(msg)) => println!("{name}: {msg}"),
            other => panic!("{name}: expected InvalidNurbs, got {other:?}"),
        }
    }
    // An interior knot of multiplicity p + 1 (a possible gap) is rejected too.
    let cps3: Vec<Point3> = (0..6).map(|i| Point3::new(i as f64, 0.0, 0.0)).chain((0..6).map(|i| Point3::new(i as f64, 1.0, 0.0))).collect();
    let r = NurbsSurface::try_new(1, 1, vec![0.0, 0.0, 0.5, 0.5, 1.0, 1.0, 1.0], k(), 5, 2, cps3[..10].to_vec(), None);
    assert!(matches!(r, Err(CoreError::InvalidNurbs(_))), "{r:?}");
}

#[test]
fn json_round_trip_is_exact_and_validated() {
    for s in [wavy(), quarter_cylinder(250.0, 150.0)] {
        let g = SurfaceGeometry::from(s.clone());
        assert_eq!(g.kind(), SurfaceKind::Nurbs);
        let json = serde_json::to_string(&g).unwrap();
        let back: SurfaceGeometry = serde_json::from_str(&json).unwrap();
        assert_eq!(back, g);
        // The rebuilt acceleration data answers identically.
        let p = Point3::new(321.0, 123.0, 77.0);
        assert_eq!(back.project(&p), s.project(&p));
        assert_eq!(back.eval(0.3, 0.7), s.eval(0.3, 0.7));
    }
    // Deserialisation validates: a zero weight is refused.
    let mut v: serde_json::Value = serde_json::to_value(quarter_cylinder(1.0, 1.0)).unwrap();
    v["weights"][0] = serde_json::json!(0.0);
    let e = serde_json::from_value::<NurbsSurface>(v).unwrap_err();
    assert!(e.to_string().contains("weight"), "{e}");
}

/// A gentle bicubic (least radius of curvature ≈ 150 µm, like an involute flank or a
/// free-form LIGA sidewall): 1000 × 1000 µm, waves of 50 and 20 µm amplitude.
fn gentle() -> NurbsSurface {
    let n = 16;
    let k = clamped_uniform(3, n);
    let mut cps = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (1000.0 * i as f64 / 15.0, 1000.0 * j as f64 / 15.0);
            let z = 50.0 * (std::f64::consts::TAU * x / 700.0).sin() * (std::f64::consts::TAU * y / 900.0).cos()
                + 20.0 * (std::f64::consts::TAU * (x + 0.6 * y) / 600.0).sin();
            cps.push(Point3::new(x, y, z));
        }
    }
    NurbsSurface::try_new(3, 3, k.clone(), k, n, n, cps, None).unwrap()
}

#[test]
fn low_degree_fast_evaluator_matches_independent_cox_de_boor() {
    // Degrees ≤ 3 are evaluated from a piecewise power form; check every degree pair,
    // rational (random weights) and not, on non-uniform knots with a repeated interior
    // knot, against the recursive reference.
    let mut r = rng(31);
    for p in 1..=3 {
        for q in 1..=3 {
            for rational in [false, true] {
                let (nu, nv) = (p + 4, q + 3);
                let knots = |deg: usize, n: usize, r: &mut ChaCha8Rng| {
                    let mut inner: Vec<f64> = (0..n - deg - 1).map(|_| r.random_range(0.05..0.95)).collect();
                    inner.sort_by(f64::total_cmp);
                    if deg >= 2 && inner.len() >= 2 {
                        inner[1] = inner[0]; // a double knot (multiplicity ≤ degree)
                    }
                    let mut k = vec![0.0; deg + 1];
                    k.extend(inner);
                    k.extend(vec![1.0; deg + 1]);
                    k
                };
                let (ku, kv) = (knots(p, nu, &mut r), knots(q, nv, &mut r));
                let cps: Vec<Point3> = (0..nu * nv)
                    .map(|_| Point3::new(r.random_range(-300.0..300.0), r.random_range(-300.0..300.0), r.random_range(-300.0..300.0)))
                    .collect();
                let w = rational.then(|| (0..nu * nv).map(|_| r.random_range(0.3..3.0)).collect());
                let s = NurbsSurface::try_new(p, q, ku, kv, nu, nv, cps, w).unwrap();
                let refe = Reference::new(&s);
                for k in 0..400 {
                    let (u, v) = if k < 4 { ((k % 2) as f64, (k / 2) as f64) } else { (r.random_range(0.0..=1.0), r.random_range(0.0..=1.0)) };
                    let a = s.eval(u, v);
                    let b = refe.eval(u, v);
                    let got = [a.point.coords, a.du, a.dv, a.duu, a.duv, a.dvv];
                    // Derivative k scales as size / width^k with width ≥ ~1/(spans) here;
                    // both sides sum ≤ 16 terms of that size (weights within 10×), so
                    // agreement is to ~1e-13 relative; 1e-10 leaves margin for the
                    // quotient rule's amplification by the weight ratio.
                    for (o, g) in got.iter().enumerate() {
                        let scale = b[0].norm().max(s.size()) * [1.0, 10.0, 10.0, 100.0, 100.0, 100.0][o];
                        assert!((g - b[o]).norm() <= 1e-10 * scale, "({p}, {q}) rational {rational}: derivative {o} at ({u}, {v}): {g} vs {}", b[o]);
                    }
                }
            }
        }
    }
}

#[test]
fn scan_like_points_match_brute_force_on_wavy_and_gentle_surfaces() {
    // Points within ±2 µm of the surface (about one voxel, what a measured cloud looks
    // like): the fast path (one Newton run, neighbours pruned by their boxes) must still
    // give the global foot point. Tolerance as in the 10k test (1e-9 of the size, ~10⁴
    // times the rounding of the distances).
    for (name, s) in [("wavy", wavy()), ("gentle", gentle())] {
        let band = 2.0 / s.size();
        let pts = near_points(&s, 2000, band, 41);
        let (worst, within10, mean_it, mean_solves) = compare_with_brute(&s, &pts, 301);
        println!(
            "{name}, ±2 µm: max |d − d_brute| = {worst:.3e} of size; ≤ 10 iterations {:.2} %; mean iterations {mean_it:.2}; mean local solves {mean_solves:.2}",
            100.0 * within10
        );
        assert!(worst <= 1e-9, "{name}: {worst:e}");
        assert!(within10 >= 0.99, "{name}: {within10}");
    }
}

#[test]
fn gentle_surface_matches_brute_force_near_and_in_its_box() {
    // Both sides of the surface, out to beyond the ±5 % band: the sign-aware convexity
    // certificate must not skip a competing minimum.
    let s = gentle();
    let mut pts = box_points(&s, 1500, 0.1, 51);
    pts.extend(near_points(&s, 1500, 0.05, 52));
    let (worst, within10, mean_it, mean_solves) = compare_with_brute(&s, &pts, 301);
    println!("gentle: max |d − d_brute| = {worst:.3e} of size; ≤ 10 iterations {:.2} %; mean iterations {mean_it:.2}; mean local solves {mean_solves:.2}", 100.0 * within10);
    assert!(worst <= 1e-9, "{worst:e}");
    assert!(within10 >= 0.99);
}
