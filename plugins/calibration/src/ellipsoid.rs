//! Least-squares fit of an axis-aligned ellipsoid (x−cx)²/a² + (y−cy)²/b² + (z−cz)²/c² = 1
//! — the shape a sphere takes in an instrument whose three axes have different scale
//! errors.
//!
//! # Method
//! 1. **Algebraic start.** With the points centred on their centroid and divided by their
//!    RMS distance from it (conditioning), the linear least-squares problem
//!    A·x² + B·y² + C·z² + D·x + E·y + F·z = 1 is solved (6 unknowns, normal equations,
//!    Cholesky). Completing the squares gives the centre cᵢ = −Dᵢ/(2Aᵢ) and the semi-axes
//!    aᵢ = √(G/Aᵢ) with G = 1 + Σ Aᵢcᵢ². A, B, C and G must be positive (an ellipsoid);
//!    otherwise the points do not describe one and the fit is refused.
//! 2. **Geometric refinement** (Levenberg–Marquardt, analytic Jacobian) of the *radial*
//!    residual r = |d| − |d|/ρ, d = p − c, ρ = √(Σ dᵢ²/aᵢ²): the signed distance from the
//!    point to the ellipsoid along the ray from the centre. On a sphere the ray is the
//!    normal, so r equals the orthogonal distance; on a near-sphere of eccentricity e the
//!    ray and the normal differ by an angle O(e), and r = d_⊥·(1 + O(e²)) — for the
//!    0.1–1 % scale errors of an instrument the difference is ≤ 10⁻⁴ of a residual, far
//!    below any noise. Its derivatives are
//!    ∂r/∂cᵢ = −(dᵢ/|d|)(1 − 1/ρ) − |d|·dᵢ/(aᵢ²ρ³) and ∂r/∂aᵢ = −|d|·dᵢ²/(aᵢ³ρ³).
//! 3. **Uncertainty.** The covariance of the parameters is s²·(JᵀJ)⁻¹ at the solution with
//!    s² = Σr²/(n − 6), the usual Gauss–Newton estimate (residuals independent, equal
//!    variance). For n points spread uniformly over a sphere of noise σ it gives
//!    u(aᵢ) = σ·√(6/n) (the unit test checks this closed form).
use mesometry_core::{CoreError, Point3, Vector3};
use nalgebra::{Matrix6, Vector6};
use serde::{Deserialize, Serialize};

/// Points an ellipsoid fit needs at least (6 parameters, and some redundancy so the
/// residual variance is estimated at all).
pub const MIN_POINTS: usize = 9;

/// Result of [`fit_axis_aligned_ellipsoid`]. Lengths in the points' unit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EllipsoidFit {
    /// Centre.
    pub center: Point3,
    /// Semi-axes along x, y and z.
    pub semi_axes: [f64; 3],
    /// Standard uncertainties (1σ) of the semi-axes.
    pub semi_axes_sigma: [f64; 3],
    /// Standard uncertainties (1σ) of the centre coordinates.
    pub center_sigma: [f64; 3],
    /// Root-mean-square residual.
    pub rms: f64,
    /// Form error about the ellipsoid: max − min residual.
    pub form_error: f64,
    /// Points used.
    pub n: usize,
    /// Levenberg–Marquardt iterations taken.
    pub iterations: usize,
    /// Signed radial residuals (+ outside), one per point.
    pub residuals: Vec<f64>,
}

/// Least-squares axis-aligned ellipsoid through `points` (see the module documentation).
///
/// Errors: fewer than [`MIN_POINTS`] points or a non-finite one
/// ([`CoreError::InvalidInput`]); points that do not determine an ellipsoid — coplanar,
/// collinear, a saddle or cylinder-like spread ([`CoreError::InvalidGeometry`]); no
/// convergence ([`CoreError::NoConvergence`]).
///
/// # Example
/// ```
/// use mesometry_core::Point3;
/// use mesometry_plugin_calibration::ellipsoid::fit_axis_aligned_ellipsoid;
/// // Points on the ellipsoid with semi-axes (3, 2, 1) centred at (1, 1, 1).
/// let mut pts = Vec::new();
/// for i in 0..20 {
///     for j in 0..10 {
///         let (lon, lat) = (i as f64 * 0.314, -1.4 + j as f64 * 0.31);
///         pts.push(Point3::new(1.0 + 3.0 * lat.cos() * lon.cos(), 1.0 + 2.0 * lat.cos() * lon.sin(), 1.0 + lat.sin()));
///     }
/// }
/// let f = fit_axis_aligned_ellipsoid(&pts).unwrap();
/// for (a, t) in f.semi_axes.iter().zip([3.0, 2.0, 1.0]) {
///     assert!((a - t).abs() < 1e-9);
/// }
/// ```
pub fn fit_axis_aligned_ellipsoid(points: &[Point3]) -> Result<EllipsoidFit, CoreError> {
    let n = points.len();
    if n < MIN_POINTS {
        return Err(CoreError::InvalidInput(format!("an ellipsoid fit needs at least {MIN_POINTS} points, got {n}")));
    }
    if let Some(i) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(CoreError::InvalidInput(format!("point {i} is not finite")));
    }
    let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let scale = (points.iter().map(|p| (p.coords - mean).norm_squared()).sum::<f64>() / n as f64).sqrt();
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(CoreError::InvalidGeometry("the points coincide; they determine no ellipsoid".into()));
    }
    let (c0, a0) = algebraic_start(points, &mean, scale)?;
    // Parameters: centre relative to the centroid, then semi-axes.
    let mut x = Vector6::new(c0.x, c0.y, c0.z, a0[0], a0[1], a0[2]);
    let (mut jtj, mut jtr, mut cost) = normal_equations(points, &mean, &x)?;
    let mut lambda = 1e-6;
    let mut iterations = 0;
    let mut converged = false;
    for it in 1..=100 {
        iterations = it;
        let mut damped = jtj;
        for k in 0..6 {
            damped[(k, k)] += lambda * jtj[(k, k)].max(f64::MIN_POSITIVE);
        }
        let Some(ch) = damped.cholesky() else {
            return Err(degenerate());
        };
        let step = ch.solve(&(-jtr));
        let trial = x + step;
        if trial[3] <= 0.0 || trial[4] <= 0.0 || trial[5] <= 0.0 {
            lambda *= 10.0;
            continue;
        }
        match normal_equations(points, &mean, &trial) {
            Ok((j2, r2, c2)) if c2 <= cost => {
                let small = step.norm() <= 1e-13 * scale;
                let flat = cost - c2 <= 1e-15 * cost.max(f64::MIN_POSITIVE);
                x = trial;
                jtj = j2;
                jtr = r2;
                cost = c2;
                lambda = (lambda * 0.1).max(1e-12);
                if small || flat {
                    converged = true;
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e12 {
                    // No decrease possible: at a minimum to machine precision.
                    converged = true;
                    break;
                }
            }
        }
    }
    if !converged {
        return Err(CoreError::NoConvergence(format!("ellipsoid fit did not converge in {iterations} iterations")));
    }
    let cov_unit = jtj.cholesky().ok_or_else(degenerate)?.inverse();
    let residuals: Vec<f64> = points.iter().map(|p| radial(p, &mean, &x).map(|(r, _)| r)).collect::<Result<_, _>>()?;
    let ss: f64 = residuals.iter().map(|r| r * r).sum();
    let s2 = if n > 6 { ss / (n - 6) as f64 } else { 0.0 };
    let sig = |k: usize| (s2 * cov_unit[(k, k)]).max(0.0).sqrt();
    let (lo, hi) = residuals.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &r| (l.min(r), h.max(r)));
    let fit = EllipsoidFit {
        center: Point3::from(mean + Vector3::new(x[0], x[1], x[2])),
        semi_axes: [x[3], x[4], x[5]],
        semi_axes_sigma: [sig(3), sig(4), sig(5)],
        center_sigma: [sig(0), sig(1), sig(2)],
        rms: (ss / n as f64).sqrt(),
        form_error: hi - lo,
        n,
        iterations,
        residuals,
    };
    if !(fit.semi_axes.iter().chain(&fit.semi_axes_sigma).all(|v| v.is_finite()) && fit.rms.is_finite()) {
        return Err(CoreError::NoConvergence("ellipsoid fit produced non-finite parameters".into()));
    }
    Ok(fit)
}

fn degenerate() -> CoreError {
    CoreError::InvalidGeometry(
        "the points do not determine an axis-aligned ellipsoid (coplanar, collinear or too narrow a patch)".into(),
    )
}

/// Algebraic fit on conditioned coordinates; returns the centre relative to `mean` and
/// the semi-axes, in the points' unit.
fn algebraic_start(points: &[Point3], mean: &Vector3, scale: f64) -> Result<(Vector3, [f64; 3]), CoreError> {
    let mut m = Matrix6::<f64>::zeros();
    let mut b = Vector6::<f64>::zeros();
    for p in points {
        let q = (p.coords - mean) / scale;
        let row = Vector6::new(q.x * q.x, q.y * q.y, q.z * q.z, q.x, q.y, q.z);
        m += row * row.transpose();
        b += row;
    }
    // Rank check on the (well-scaled) normal matrix: its smallest eigenvalue relative to
    // the largest. Coplanar or collinear points leave a whole column zero.
    let eig = m.symmetric_eigen().eigenvalues;
    let (emin, emax) = eig.iter().fold((f64::INFINITY, 0.0f64), |(l, h), &e| (l.min(e), h.max(e.abs())));
    if !(emin > 1e-12 * emax) {
        return Err(degenerate());
    }
    let th = m.cholesky().ok_or_else(degenerate)?.solve(&b);
    let a = [th[0], th[1], th[2]];
    if a.iter().any(|&v| !(v > 0.0)) {
        return Err(CoreError::InvalidGeometry(
            "the points lie on no ellipsoid (the algebraic fit is a hyperboloid or cylinder)".into(),
        ));
    }
    let c = [-th[3] / (2.0 * a[0]), -th[4] / (2.0 * a[1]), -th[5] / (2.0 * a[2])];
    let g = 1.0 + a[0] * c[0] * c[0] + a[1] * c[1] * c[1] + a[2] * c[2] * c[2];
    if !(g > 0.0) {
        return Err(degenerate());
    }
    let semi = [0, 1, 2].map(|i| (g / a[i]).sqrt() * scale);
    Ok((Vector3::new(c[0], c[1], c[2]) * scale, semi))
}

/// Radial residual of one point and its gradient with respect to (c, a).
fn radial(p: &Point3, mean: &Vector3, x: &Vector6<f64>) -> Result<(f64, Vector6<f64>), CoreError> {
    let d = p.coords - mean - Vector3::new(x[0], x[1], x[2]);
    let a = [x[3], x[4], x[5]];
    let nd = d.norm();
    let rho2 = (0..3).map(|i| d[i] * d[i] / (a[i] * a[i])).sum::<f64>();
    let rho = rho2.sqrt();
    if !(nd > 0.0 && rho > 0.0) {
        return Err(CoreError::InvalidGeometry("a point coincides with the fitted centre".into()));
    }
    let r = nd - nd / rho;
    let rho3 = rho2 * rho;
    let mut g = Vector6::zeros();
    for i in 0..3 {
        g[i] = -(d[i] / nd) * (1.0 - 1.0 / rho) - nd * d[i] / (a[i] * a[i] * rho3);
        g[3 + i] = -nd * d[i] * d[i] / (a[i] * a[i] * a[i] * rho3);
    }
    Ok((r, g))
}

/// JᵀJ, Jᵀr and Σr² at parameters `x`.
fn normal_equations(
    points: &[Point3],
    mean: &Vector3,
    x: &Vector6<f64>,
) -> Result<(Matrix6<f64>, Vector6<f64>, f64), CoreError> {
    let mut jtj = Matrix6::zeros();
    let mut jtr = Vector6::zeros();
    let mut cost = 0.0;
    for p in points {
        let (r, g) = radial(p, mean, x)?;
        jtj += g * g.transpose();
        jtr += g * r;
        cost += r * r;
    }
    Ok((jtj, jtr, cost))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic standard normal deviates (xorshift64* + Box–Muller).
    pub(crate) struct Gauss(u64);
    impl Gauss {
        pub(crate) fn new(seed: u64) -> Self {
            Gauss(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
        }
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        pub(crate) fn next(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    /// n unit vectors spread uniformly over the sphere (Fibonacci lattice).
    pub(crate) fn fibonacci(n: usize) -> Vec<Vector3> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let t = golden * i as f64;
                Vector3::new(r * t.cos(), r * t.sin(), z)
            })
            .collect()
    }

    /// Points on the ellipsoid (centre c, semi-axes a), moved by `noise` along the
    /// ellipsoid's normal.
    fn ellipsoid_points(c: Point3, a: [f64; 3], n: usize, noise: f64, seed: u64) -> Vec<Point3> {
        let mut g = Gauss::new(seed);
        fibonacci(n)
            .into_iter()
            .map(|u| {
                let s = Vector3::new(a[0] * u.x, a[1] * u.y, a[2] * u.z);
                let normal = Vector3::new(s.x / (a[0] * a[0]), s.y / (a[1] * a[1]), s.z / (a[2] * a[2])).normalize();
                c + s + normal * (noise * g.next())
            })
            .collect()
    }

    #[test]
    fn exact_ellipsoid_is_recovered_to_rounding() {
        let c = Point3::new(812.0, -35.5, 410.25);
        let a = [301.2, 299.1, 300.45];
        let f = fit_axis_aligned_ellipsoid(&ellipsoid_points(c, a, 3000, 0.0, 1)).unwrap();
        for i in 0..3 {
            // Exact data: only rounding remains (1e-12 relative on 10³ µm numbers).
            assert!((f.semi_axes[i] - a[i]).abs() < 1e-8, "axis {i}: {} vs {}", f.semi_axes[i], a[i]);
            assert!((f.center[i] - c[i]).abs() < 1e-8, "centre {i}");
        }
        assert!(f.rms < 1e-9 && f.form_error < 1e-8, "{} {}", f.rms, f.form_error);
    }

    #[test]
    fn strongly_eccentric_ellipsoid_is_recovered() {
        // The radial residual is zero on the ellipsoid whatever the eccentricity, so exact
        // data are fitted exactly even far from a sphere (semi-axes 3 : 2 : 1).
        let c = Point3::new(1.0, 2.0, 3.0);
        let a = [30.0, 20.0, 10.0];
        let f = fit_axis_aligned_ellipsoid(&ellipsoid_points(c, a, 500, 0.0, 2)).unwrap();
        for i in 0..3 {
            assert!((f.semi_axes[i] - a[i]).abs() < 1e-9, "axis {i}: {}", f.semi_axes[i]);
        }
    }

    #[test]
    fn noisy_ellipsoid_within_its_uncertainty_and_the_closed_form_sigma() {
        let c = Point3::new(10.0, 20.0, -30.0);
        let a = [300.9, 300.0, 299.4];
        let (n, sigma) = (20_000, 0.2);
        let f = fit_axis_aligned_ellipsoid(&ellipsoid_points(c, a, n, sigma, 7)).unwrap();
        // For points uniform on a sphere the Gauss–Newton covariance gives
        // u(aᵢ) = σ·√(6/n) (JᵀJ's semi-axis block is n/15·[[3,1,1],[1,3,1],[1,1,3]]);
        // the estimated σ and the tiny eccentricity change it by well under 5 %.
        let u_closed = sigma * (6.0 / n as f64).sqrt();
        for i in 0..3 {
            let u = f.semi_axes_sigma[i];
            assert!((u / u_closed - 1.0).abs() < 0.05, "axis {i}: u = {u}, closed form {u_closed}");
            // 4σ: a false failure has probability < 10⁻⁴ per axis; the radial-vs-normal
            // residual difference biases aᵢ by O(σ²/R) ≈ 10⁻⁴ µm, negligible.
            assert!((f.semi_axes[i] - a[i]).abs() < 4.0 * u, "axis {i}: {} vs {}", f.semi_axes[i], a[i]);
            assert!((f.center[i] - c[i]).abs() < 4.0 * f.center_sigma[i], "centre {i}");
        }
        assert!((f.rms / sigma - 1.0).abs() < 0.03, "rms {}", f.rms);
    }

    #[test]
    fn sphere_gives_equal_axes() {
        let r = 793.75;
        let pts: Vec<Point3> = fibonacci(2000).into_iter().map(|u| Point3::new(5.0, 6.0, 7.0) + u * r).collect();
        let f = fit_axis_aligned_ellipsoid(&pts).unwrap();
        for i in 0..3 {
            assert!((f.semi_axes[i] - r).abs() < 1e-8, "axis {i}: {}", f.semi_axes[i]);
        }
    }

    #[test]
    fn too_few_degenerate_or_non_finite_points_are_refused() {
        let sphere: Vec<Point3> = fibonacci(100).into_iter().map(|u| Point3::from(u * 10.0)).collect();
        assert!(matches!(fit_axis_aligned_ellipsoid(&sphere[..8]), Err(CoreError::InvalidInput(_))));
        assert!(matches!(fit_axis_aligned_ellipsoid(&[]), Err(CoreError::InvalidInput(_))));
        // A circle: coplanar points.
        let circle: Vec<Point3> =
            (0..50).map(|i| (i as f64 * 0.4).sin_cos()).map(|(s, c)| Point3::new(10.0 * c, 10.0 * s, 3.0)).collect();
        assert!(matches!(fit_axis_aligned_ellipsoid(&circle), Err(CoreError::InvalidGeometry(_))));
        // Collinear.
        let line: Vec<Point3> = (0..50).map(|i| Point3::new(i as f64, 2.0 * i as f64, 0.5 * i as f64)).collect();
        assert!(matches!(fit_axis_aligned_ellipsoid(&line), Err(CoreError::InvalidGeometry(_))));
        // A cylinder x² + y² = 100 for |z| ≤ 5: the algebraic fit gives C ≤ 0.
        let cyl: Vec<Point3> = (0..400)
            .map(|i| {
                let t = i as f64 * 0.37;
                Point3::new(10.0 * t.cos(), 10.0 * t.sin(), (i % 11) as f64 - 5.0)
            })
            .collect();
        assert!(fit_axis_aligned_ellipsoid(&cyl).is_err());
        let mut bad = sphere.clone();
        bad[3].y = f64::NAN;
        assert!(matches!(fit_axis_aligned_ellipsoid(&bad), Err(CoreError::InvalidInput(_))));
        // All the same point.
        assert!(fit_axis_aligned_ellipsoid(&[Point3::new(1.0, 1.0, 1.0); 20]).is_err());
    }
}
