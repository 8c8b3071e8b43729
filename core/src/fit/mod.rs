//! Least-squares (Gaussian, orthogonal-distance) fits of geometric elements.
//!
//! Each `fit_*` function takes a measured point set and returns the element that
//! minimises the sum of squared orthogonal distances (the ISO 10360-6 "Gaussian"
//! association), its form error and the standard uncertainties of its parameters. No
//! starting values are needed (the `*_from` variants accept one): every fit finds its
//! own start and is equivariant under rigid motions of the data (move the points, the
//! element moves with them).
//!
//! * [`fit_plane`], [`fit_line`]: centroid plus an eigenvector of the scatter matrix —
//!   the exact L2 solution, no iteration.
//! * [`fit_circle`]: the NIST 3-D convention — L2 plane, projection onto it, then a 2-D
//!   orthogonal-distance circle (algebraic Kåsa start, Levenberg–Marquardt refinement).
//! * [`fit_sphere`]: algebraic start, Levenberg–Marquardt.
//! * [`fit_cylinder`], [`fit_cone`]: a search of axis directions (a coarse hemisphere
//!   grid in the data's principal frame, the best few grid directions refined locally)
//!   scored by an algebraic fit of the projected points of a subsample, then
//!   Levenberg–Marquardt on the full problem in the local axis-aligned parametrisation
//!   of Forbes (NPL report DITC 140/89), which stays regular for any axis direction and,
//!   for the cone, at half-angle 0.
//! * [`fit_cylinder_from`], [`fit_cone_from`]: the same Levenberg–Marquardt refinement
//!   (same residuals, outputs and covariance) from a given start — for callers who know
//!   the nominal surface, e.g. analyses of a registered part. Without a nominal the
//!   unseeded fits are the choice: a seeded fit only finds the minimum whose basin holds
//!   its start.
//!
//! Residuals are signed orthogonal distances: positive outside a sphere, cylinder or
//! cone, positive along the normal of a plane; for a line they are (unsigned) distances
//! to the line. Form error (flatness, roundness, sphericity, cylindricity) is the spread
//! `max − min` of the signed residuals; straightness of a 3-D line is the diameter of
//! the smallest cylinder about the fitted line that holds all points, `2·max distance`.
//!
//! Uncertainties are 1σ standard uncertainties from the Gauss–Newton covariance
//! `σ̂² (JᵀJ)⁻¹`, `σ̂² = Σr² / (n − p)` with `p` free parameters (Type A, assuming
//! independent, equal-variance residuals). With no residual degree of freedom
//! (`n == p`, e.g. a sphere through 4 points) `σ̂` is reported as 0, not NaN: the data
//! then carry no information on the scatter.
//!
//! # Example
//! ```
//! use mesometry_core::fit::fit_sphere;
//! use mesometry_core::Point3;
//! // 6 points on a sphere of radius 50 about (1, 2, 3).
//! let c = Point3::new(1.0, 2.0, 3.0);
//! let pts: Vec<Point3> = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
//!     [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]
//!     .iter().map(|d| c + 50.0 * nalgebra::Vector3::new(d[0], d[1], d[2])).collect();
//! let s = fit_sphere(&pts).unwrap();
//! assert!((s.radius - 50.0).abs() < 1e-9);
//! assert!((s.center - c).norm() < 1e-9);
//! assert!(s.form_error < 1e-9);
//! ```
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::{Matrix3, SymmetricEigen};

mod fit_circle;
mod fit_cone;
mod fit_cylinder;
mod fit_line;
mod fit_plane;
mod fit_sphere;
mod lsq;
#[cfg(test)]
mod tests;

pub use fit_circle::{fit_circle, CircleFit};
pub use fit_cone::{fit_cone, fit_cone_from, ConeFit, ConeStart};
pub use fit_cylinder::{fit_cylinder, fit_cylinder_from, CylinderFit, CylinderStart};
pub use fit_line::{fit_line, LineFit};
pub use fit_plane::{fit_plane, PlaneFit};
pub use fit_sphere::{fit_sphere, SphereFit};

/// Rejects too-small and non-finite point sets.
pub(crate) fn check_points(points: &[Point3], need: usize) -> Result<(), CoreError> {
    if points.len() < need {
        return Err(CoreError::TooFewPoints { need, got: points.len() });
    }
    if let Some(i) = points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(CoreError::InvalidInput(format!(
            "point {i} has a non-finite coordinate ({}, {}, {})",
            points[i].x, points[i].y, points[i].z
        )));
    }
    Ok(())
}

/// Centroid and the eigen-decomposition of the centred scatter matrix, eigenvalues
/// ascending (columns of `vectors` in the same order).
pub(crate) struct Principal {
    pub centroid: Point3,
    pub values: [f64; 3],
    pub vectors: [Vector3; 3],
}

/// Centroid and principal axes of a point set.
pub(crate) fn principal(points: &[Point3]) -> Principal {
    let n = points.len() as f64;
    let centroid = Point3::from(points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n);
    // Second pass on centred coordinates (exact-enough mean, no cancellation).
    let mut m = Matrix3::zeros();
    for p in points {
        let d = p - centroid;
        m += d * d.transpose();
    }
    let eig = SymmetricEigen::new(m);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let values = idx.map(|i| eig.eigenvalues[i].max(0.0));
    let vectors = idx.map(|i| eig.eigenvectors.column(i).into_owned().normalize());
    Principal { centroid, values, vectors }
}

/// Ratio of scatter eigenvalues (squared principal extents) below which an extent
/// counts as zero (collinear or coplanar data). The eigenvalues carry an absolute
/// rounding error of a few `ε·λ_max` (ε = 2.2e-16), so 1e-14 (an extent ratio of 1e-7)
/// is safely above rounding, yet far below any real measured shape.
pub(crate) const DEGENERATE_REL: f64 = 1e-14;

/// A right-handed orthonormal basis `(u, v)` completing the unit vector `d`
/// (Duff et al. 2017, continuous except on the plane `d.z = 0` sign switch).
pub(crate) fn complete_basis(d: &Vector3) -> (Vector3, Vector3) {
    let sign = if d.z >= 0.0 { 1.0 } else { -1.0 };
    let a = -1.0 / (sign + d.z);
    let b = d.x * d.y * a;
    let u = Vector3::new(1.0 + sign * d.x * d.x * a, sign * b, -sign * d.x);
    let v = Vector3::new(b, sign + d.y * d.y * a, -d.y);
    (u, v)
}

/// `max − min` of a residual list (0 for an empty list).
pub(crate) fn spread(r: &[f64]) -> f64 {
    if r.is_empty() {
        return 0.0;
    }
    let (lo, hi) = r.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    hi - lo
}

/// Root mean square of a residual list.
pub(crate) fn rms(r: &[f64]) -> f64 {
    if r.is_empty() {
        return 0.0;
    }
    (r.iter().map(|x| x * x).sum::<f64>() / r.len() as f64).sqrt()
}

/// Residual variance estimate `Σr²/(n − p)`, 0 when there is no residual degree of
/// freedom.
pub(crate) fn residual_variance(r: &[f64], p: usize) -> f64 {
    if r.len() <= p {
        return 0.0;
    }
    r.iter().map(|x| x * x).sum::<f64>() / (r.len() - p) as f64
}

/// At most `max` points taken at a regular index stride (deterministic and independent
/// of the coordinates, so it commutes with rigid motions of the data).
pub(crate) fn subsample(points: &[Point3], max: usize) -> Vec<Point3> {
    if points.len() <= max {
        return points.to_vec();
    }
    let stride = points.len().div_ceil(max);
    points.iter().step_by(stride).copied().collect()
}

/// Roughly `n` unit directions spread evenly over the hemisphere `z ≥ 0` of the frame
/// `(e0, e1, e2)` (a Fibonacci lattice).
pub(crate) fn hemisphere_directions(n: usize, frame: &[Vector3; 3]) -> Vec<Vector3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (i as f64 + 0.5) / n as f64; // (0, 1]
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f64;
            let (s, c) = phi.sin_cos();
            (frame[0] * (r * c) + frame[1] * (r * s) + frame[2] * z).normalize()
        })
        .collect()
}
