//! Datum (3-2-1) alignment: the cloud placed on named model features the way a CMM user
//! aligns a part — level to a plane, rotate to a line, set the origin at a point.
//!
//! # Inputs
//! The caller names three model features ([`DatumSpec`]) and gives, for each, the cloud
//! points measured on it ([`DatumPoints`]) — picked by the user, or selected with an
//! approximate alignment. The same least-squares element is fitted to the measured points
//! and to the nominal feature (the exact area moments of its tessellation, or its exact
//! axis):
//!
//! | datum | element | fixes |
//! | --- | --- | --- |
//! | primary | least-squares plane of the points | 2 rotations, the translation along its normal (3 DOF) |
//! | secondary | least-squares line of the points projected onto the primary plane | the rotation about the normal, the translation across the line in the plane (2 DOF) |
//! | tertiary | a point: the centre of the least-squares circle of the projected points when the nominal feature is a set of coaxial cylinders/cones whose axis is along the primary normal (a hub, a bore), else the centroid | the translation along the line (1 DOF) |
//!
//! The secondary line is the principal direction of the projected points. For one flat
//! face perpendicular to the primary plane it is the face's trace; for a pair of parallel
//! flats (a keyway) it runs *across* them through their common centroid, so its position
//! then depends on the measured points covering both flats alike. Its direction must be
//! well defined: the points' spread along it must exceed the spread across it by 10 %.
//!
//! # Sign ambiguities
//! Points alone do not say which way a fitted plane's normal or a line's direction
//! points. Of the four sign choices, each of which makes the datums coincide, the one that
//! puts the whole `cloud` best onto the model (truncated RMS distance to the model's
//! tessellation) is returned. When the datums are one-sided (a bottom plane, a side face)
//! the wrong choices put the part on the wrong side of a datum and score badly; when they
//! are symmetric (two keyway flats and the bore centre) the part's other features decide.
use super::coarse::{area_moments, point_moments, sorted_eigen};
use crate::error::CoreError;
use crate::mesh_query::MeshQuery;
use crate::model::Model;
use crate::surface::SurfaceGeometry;
use crate::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix2, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector2};

/// Names of the three model features of a 3-2-1 alignment.
///
/// # Example
/// ```
/// use mesometry_core::register::datum::DatumSpec;
/// let spec = DatumSpec::new("bottom", "keyway flat", "inner hub");
/// assert_eq!(spec.secondary, "keyway flat");
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatumSpec {
    /// Plane feature levelling the part, e.g. `"bottom"`.
    pub primary: String,
    /// Feature whose fitted line fixes the rotation about the primary normal, e.g.
    /// `"keyway flat"`.
    pub secondary: String,
    /// Feature whose point (circle centre or centroid) fixes the last translation, e.g.
    /// `"inner hub"`.
    pub tertiary: String,
}

impl DatumSpec {
    /// A spec from three feature names.
    pub fn new(primary: &str, secondary: &str, tertiary: &str) -> Self {
        DatumSpec { primary: primary.into(), secondary: secondary.into(), tertiary: tertiary.into() }
    }
}

/// The cloud points (cloud frame) measured on each datum feature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DatumPoints<'a> {
    /// Points on the primary plane feature (≥ 3, not collinear).
    pub primary: &'a [Point3],
    /// Points on the secondary feature (≥ 2).
    pub secondary: &'a [Point3],
    /// Points on the tertiary feature (≥ 1; ≥ 3 for a circle).
    pub tertiary: &'a [Point3],
}

/// The 3-2-1 transform (cloud → model) that makes the measured datum elements coincide
/// with the nominal ones (see the [module documentation](self)).
///
/// `cloud` is the whole measured cloud, used only to choose among the sign ambiguities of
/// the fitted elements; when it is empty the datum points stand in for it.
///
/// Errors: a feature name the model lacks, a feature without surface, too few or
/// non-finite points, a degenerate element (collinear primary points, a secondary line
/// without a direction).
pub fn datum_align(
    cloud: &[Point3],
    datums: &DatumPoints<'_>,
    model: &Model,
    spec: &DatumSpec,
) -> Result<Isometry3<f64>, CoreError> {
    model.validate()?;
    for (what, pts) in [("primary", datums.primary), ("secondary", datums.secondary), ("tertiary", datums.tertiary), ("cloud", cloud)] {
        if let Some(i) = pts.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(CoreError::InvalidGeometry(format!("{what} point {i} is not finite")));
        }
    }
    if datums.primary.len() < 3 || datums.secondary.len() < 2 || datums.tertiary.is_empty() {
        return Err(CoreError::InvalidGeometry(format!(
            "datum alignment needs ≥ 3 primary, ≥ 2 secondary and ≥ 1 tertiary points (got {}, {}, {})",
            datums.primary.len(),
            datums.secondary.len(),
            datums.tertiary.len()
        )));
    }

    // Nominal elements.
    let (_, g_pm, c_pm) = feature_moments(model, &spec.primary)?;
    let n_m = plane_normal(&c_pm, &format!("nominal primary '{}'", spec.primary))?;
    let (_, g_sm, c_sm) = feature_moments(model, &spec.secondary)?;
    let d_m = line_direction(&c_sm, &n_m, &format!("nominal secondary '{}'", spec.secondary))?;
    let circle_axis = coaxial_axis(model, &spec.tertiary, &n_m)?;
    let g_tm = match circle_axis {
        Some((p, a)) => p + a * (n_m.dot(&(g_pm - p)) / n_m.dot(&a)), // axis ∩ primary plane
        None => feature_moments(model, &spec.tertiary)?.1,
    };

    // Measured elements.
    let (g_pc, c_pc) = point_moments(datums.primary);
    let n_c = plane_normal(&c_pc, &format!("measured primary '{}'", spec.primary))?;
    let (g_sc, c_sc) = point_moments(datums.secondary);
    let d_c = line_direction(&c_sc, &n_c, &format!("measured secondary '{}'", spec.secondary))?;
    let g_tc = if circle_axis.is_some() {
        circle_center(datums.tertiary, &g_pc, &n_c, &spec.tertiary)?
    } else {
        point_moments(datums.tertiary).0
    };

    let nominal_frame = |n: Vector3, d: Vector3| Matrix3::from_columns(&[d, n.cross(&d), n]);
    let f_m = nominal_frame(n_m, d_m);
    let u_m = n_m.cross(&d_m);
    let mut candidates = Vec::with_capacity(4);
    for sn in [1.0, -1.0] {
        for sd in [1.0, -1.0] {
            let f_c = nominal_frame(sn * n_c, sd * d_c);
            let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&(f_m * f_c.transpose())));
            // Each datum fixes the translation along its own axis of the nominal frame.
            let t = n_m * n_m.dot(&(g_pm.coords - rot * g_pc.coords))
                + u_m * u_m.dot(&(g_sm.coords - rot * g_sc.coords))
                + d_m * d_m.dot(&(g_tm.coords - rot * g_tc.coords));
            candidates.push(Isometry3::from_parts(Translation3::from(t), rot));
        }
    }

    let query = MeshQuery::new(&model.mesh)?;
    let (lo, hi) = model.mesh.bounds().ok_or_else(|| CoreError::InvalidGeometry("model mesh is empty".into()))?;
    let tau = 0.05 * (hi - lo).norm();
    let fallback: Vec<Point3>;
    let judge: &[Point3] = if cloud.is_empty() {
        fallback = [datums.primary, datums.secondary, datums.tertiary].concat();
        &fallback
    } else {
        cloud
    };
    let stride = judge.len().div_ceil(2000).max(1);
    let score = |pose: &Isometry3<f64>| -> f64 {
        judge.iter().step_by(stride).map(|p| query.distance(&(pose * p)).min(tau).powi(2)).sum()
    };
    let mut best = (f64::INFINITY, candidates[0]);
    for c in candidates {
        let s = score(&c);
        if s < best.0 {
            best = (s, c);
        }
    }
    Ok(best.1)
}

/// Area moments of the triangles of feature `name`.
fn feature_moments(model: &Model, name: &str) -> Result<(f64, Point3, Matrix3<f64>), CoreError> {
    let id = model
        .feature_id(name)
        .ok_or_else(|| CoreError::InvalidGeometry(format!("model '{}' has no feature named '{name}'", model.name)))?;
    let faces = &model.faces;
    let mesh = &model.mesh;
    let m = area_moments(mesh, |t| faces[mesh.face_ids[t] as usize].feature == Some(id));
    if !(m.0 > 0.0) {
        return Err(CoreError::InvalidGeometry(format!("feature '{name}' has no tessellated surface")));
    }
    Ok(m)
}

/// Normal of the least-squares plane (smallest principal axis) of a covariance.
fn plane_normal(cov: &Matrix3<f64>, what: &str) -> Result<Vector3, CoreError> {
    let (vals, vecs) = sorted_eigen(cov);
    // The middle eigenvalue vanishes for collinear points: no plane.
    if !(vals[1] > 1e-12 * vals[2].max(f64::MIN_POSITIVE)) || !(vals[2] > 0.0) {
        return Err(CoreError::InvalidGeometry(format!("{what}: points are collinear, no plane")));
    }
    Ok(vecs.column(0).into_owned())
}

/// In-plane basis (e₁, e₂) perpendicular to unit `n`.
fn plane_basis(n: &Vector3) -> (Vector3, Vector3) {
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = n.cross(&helper).normalize();
    (e1, n.cross(&e1))
}

/// Principal direction of the points (covariance `cov`) projected onto the plane with
/// normal `n`: the direction of the least-squares line in that plane.
fn line_direction(cov: &Matrix3<f64>, n: &Vector3, what: &str) -> Result<Vector3, CoreError> {
    let (e1, e2) = plane_basis(n);
    let c2 = Matrix2::new(e1.dot(&(cov * e1)), e1.dot(&(cov * e2)), e2.dot(&(cov * e1)), e2.dot(&(cov * e2)));
    let e = nalgebra::SymmetricEigen::new(c2);
    let (hi, lo) = if e.eigenvalues[0] >= e.eigenvalues[1] { (0, 1) } else { (1, 0) };
    if !(e.eigenvalues[hi] > LINE_RATIO * e.eigenvalues[lo].max(0.0)) {
        return Err(CoreError::InvalidGeometry(format!(
            "{what}: the projected points spread alike in every direction, no line direction"
        )));
    }
    let v = e.eigenvectors.column(hi);
    Ok((e1 * v[0] + e2 * v[1]).normalize())
}

/// Spread along the secondary line must exceed the spread across it by this factor.
const LINE_RATIO: f64 = 1.1;

/// When every face of feature `name` is a cylinder or cone whose axis is parallel to `n`
/// (within 1°) and all the axes coincide (within 1e-6 of the model size), a point on the
/// common axis and its direction.
fn coaxial_axis(model: &Model, name: &str, n: &Vector3) -> Result<Option<(Point3, Vector3)>, CoreError> {
    let id = model
        .feature_id(name)
        .ok_or_else(|| CoreError::InvalidGeometry(format!("model '{}' has no feature named '{name}'", model.name)))?;
    let size = model.mesh.bounds().map(|(lo, hi)| (hi - lo).norm()).unwrap_or(1.0).max(f64::MIN_POSITIVE);
    let mut axis: Option<(Point3, Vector3)> = None;
    let mut any = false;
    for f in model.faces_of_feature(id) {
        let pl = match &model.faces[f].surface {
            SurfaceGeometry::Cylinder(c) => c.placement,
            SurfaceGeometry::Cone(c) => c.placement,
            _ => return Ok(None),
        };
        if pl.axis.dot(n).abs() < 1f64.to_radians().cos() {
            return Ok(None);
        }
        any = true;
        match axis {
            None => axis = Some((pl.origin, pl.axis)),
            Some((p0, a0)) => {
                let off = pl.origin - p0;
                if (off - a0 * off.dot(&a0)).norm() > 1e-6 * size {
                    return Ok(None);
                }
            }
        }
    }
    Ok(if any { axis } else { None })
}

/// Centre of the least-squares circle of `points` projected onto the plane through `o`
/// with normal `n`, returned as a 3-D point of that plane: an algebraic (Kåsa) fit as the
/// start, then Gauss-Newton on the geometric distances.
fn circle_center(points: &[Point3], o: &Point3, n: &Vector3, name: &str) -> Result<Point3, CoreError> {
    let err = || CoreError::InvalidGeometry(format!("tertiary '{name}': points do not define a circle"));
    if points.len() < 3 {
        return Err(err());
    }
    let (e1, e2) = plane_basis(n);
    let mean = points.iter().fold(Vector3::zeros(), |s, p| s + (p - o)) / points.len() as f64;
    // Coordinates relative to the mean, for conditioning.
    let xy: Vec<Vector2<f64>> = points.iter().map(|p| {
        let d = p - o - mean;
        Vector2::new(d.dot(&e1), d.dot(&e2))
    }).collect();
    // Kåsa: x² + y² + D x + E y + F = 0, linear least squares.
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for q in &xy {
        let row = Vector3::new(q.x, q.y, 1.0);
        a += row * row.transpose();
        b -= row * q.norm_squared();
    }
    let sol = a.lu().solve(&b).ok_or_else(err)?;
    let mut c = Vector2::new(-0.5 * sol.x, -0.5 * sol.y);
    let mut r = (c.norm_squared() - sol.z).max(0.0).sqrt();
    if !(r > 0.0 && c.iter().all(|v| v.is_finite())) {
        return Err(err());
    }
    for _ in 0..20 {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        for q in &xy {
            let d = q - c;
            let l = d.norm();
            if !(l > 0.0) {
                continue;
            }
            let j = Vector3::new(-d.x / l, -d.y / l, -1.0);
            h += j * j.transpose();
            g += j * (l - r);
        }
        let Some(step) = h.cholesky().map(|ch| ch.solve(&(-g))) else { break };
        c += Vector2::new(step.x, step.y);
        r += step.z;
        if step.norm() <= 1e-14 * r.abs().max(1.0) {
            break;
        }
    }
    if !(r > 0.0 && c.iter().all(|v| v.is_finite())) {
        return Err(err());
    }
    Ok(o + mean - n * n.dot(&mean) + e1 * c.x + e2 * c.y)
}
