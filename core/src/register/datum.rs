//! Datum (3-2-1) alignment: the cloud placed on named model features the way a CMM user
//! aligns a part — level to a plane, rotate to a line, set the origin at a point.
//!
//! # Inputs
//! The caller names three model features ([`DatumSpec`]) and gives, for each, the cloud
//! points measured on it ([`DatumPoints`]) — picked by the user, or selected with an
//! approximate alignment ([`super::feature_fit::datum_align_on_features`]). The same
//! least-squares element is fitted to the measured points and to the nominal feature (its
//! exact plane surfaces, the exact area moments of its tessellation, or its exact axis):
//!
//! | datum | element | fixes |
//! | --- | --- | --- |
//! | primary | least-squares plane of the points (the feature must be planar: plane faces, parallel within 1°) | 2 rotations, the translation along its normal (3 DOF) |
//! | secondary | a line in the primary plane: for a feature of parallel plane faces (a side face, a keyway's two flats) the trace of their mid-plane, its direction from the faces' fitted normals; otherwise the least-squares line of the points projected onto the primary plane | the rotation about the normal, the translation across the line in the plane (2 DOF) |
//! | tertiary | a point: the centre of the least-squares circle of the projected points when the nominal feature is a set of coaxial cylinders/cones whose axis is along the primary normal (a hub, a bore), else the centroid | the translation along the line (1 DOF) |
//!
//! # The secondary of parallel flats
//! The principal direction of the projected points depends on how the points cover the
//! feature: for a keyway's two flats it runs *across* them through the points' centroid,
//! and a flat covered more densely than its partner turns it (0.59 mrad and 0.13 µm on
//! exact 4 µm samples of the LIGA gear). A plane's normal does not depend on where on the
//! plane the points lie. So when every face of the secondary feature is a plane whose
//! normal is at least 30° from the primary normal, and all those normals are parallel
//! within 1°, each point is assigned to its nearest nominal plane (at the pose the
//! projected-line element gives, good to a fraction of the flats' spacing), a plane is
//! fitted to each plane's points separately, and the element is the trace on the primary
//! plane of their mid-plane: direction ⟂ to the average of the in-plane parts of the fitted
//! normals (signs aligned), position the mean of the planes' offsets. The nominal element
//! is the same over the same planes, from their exact surfaces. On exact data the result
//! is exact whatever the coverage. A plane whose points are fewer than 3 or collinear is
//! left out (on both sides); with none left, the projected line stands. A secondary
//! parallel to the primary plane fixes nothing and is refused.
//!
//! The projected line's direction must be well defined: the points' spread along it must
//! exceed the spread across it by 10 %.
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
/// Errors: a feature name the model lacks ([`CoreError::UnknownFeature`], listing the
/// model's names); otherwise [`CoreError::InvalidGeometry`]: a primary feature that is not
/// a plane, a secondary parallel to the primary plane, a feature without surface, too few
/// or non-finite points, a degenerate element (collinear primary points, a secondary line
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
    let size = model_size(model);
    check_planar_primary(model, &spec.primary)?;
    let (_, g_pm, c_pm) = feature_moments(model, &spec.primary)?;
    let n_m = plane_normal(&c_pm, &format!("nominal primary '{}'", spec.primary))?;
    let (_, g_sm, c_sm) = feature_moments(model, &spec.secondary)?;
    let planes = parallel_planes(model, spec, &n_m, size)?;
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

    let frame = |n: Vector3, d: Vector3| Matrix3::from_columns(&[d, n.cross(&d), n]);
    // The pose making the elements coincide: measured (n, d, points on the primary plane,
    // the secondary line and the tertiary) onto nominal. Each datum fixes the translation
    // along its own axis of the nominal frame.
    let pose = |n_c: Vector3, d_c: Vector3, g_sc: &Point3, n_m: Vector3, d_m: Vector3, g_sm: &Point3| {
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&(frame(n_m, d_m) * frame(n_c, d_c).transpose())));
        let u_m = n_m.cross(&d_m);
        let t = n_m * n_m.dot(&(g_pm.coords - rot * g_pc.coords))
            + u_m * u_m.dot(&(g_sm.coords - rot * g_sc.coords))
            + d_m * d_m.dot(&(g_tm.coords - rot * g_tc.coords));
        Isometry3::from_parts(Translation3::from(t), rot)
    };
    let mut candidates = Vec::with_capacity(4);
    for sn in [1.0, -1.0] {
        for sd in [1.0, -1.0] {
            let line = pose(sn * n_c, sd * d_c, &g_sc, n_m, d_m, &g_sm);
            let refined = planes.as_ref().and_then(|planes| {
                let (nu_c, g_sc, nu_m, g_sm) = mid_plane_traces(datums.secondary, planes, &line, &(sn * n_c), &g_pc, &n_m, &g_pm)?;
                let n_c = sn * n_c;
                Some(pose(n_c, n_c.cross(&nu_c).normalize(), &g_sc, n_m, n_m.cross(&nu_m).normalize(), &g_sm))
            });
            candidates.push(refined.unwrap_or(line));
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

/// The error for a feature name the model lacks, listing the names it has.
pub(crate) fn unknown_feature(model: &Model, name: &str) -> CoreError {
    CoreError::UnknownFeature {
        name: name.into(),
        model: model.name.clone(),
        available: model.features.iter().map(|f| f.name.clone()).collect(),
    }
}

/// Diagonal of the model's tessellation (µm), the length scale of coincidence tests.
fn model_size(model: &Model) -> f64 {
    model.mesh.bounds().map(|(lo, hi)| (hi - lo).norm()).unwrap_or(1.0).max(f64::MIN_POSITIVE)
}

/// Normals of the faces of feature `name` that are planes (unit, as the surfaces give
/// them, with a point on each), and whether every face is one.
fn plane_faces(model: &Model, name: &str) -> Result<(Vec<(Vector3, Point3)>, bool), CoreError> {
    let id = model.feature_id(name).ok_or_else(|| unknown_feature(model, name))?;
    let mut planes = Vec::new();
    let mut all = true;
    for f in model.faces_of_feature(id) {
        match &model.faces[f].surface {
            SurfaceGeometry::Plane(p) => planes.push((p.placement.axis.normalize(), p.placement.origin)),
            _ => all = false,
        }
    }
    Ok((planes, all))
}

/// Largest angle between parallel (or antiparallel) plane normals of one datum feature:
/// 1°, a drawing's flatness of intent, far above the rounding of any CAD source.
const PARALLEL_COS: f64 = 0.999_847_695_156_391_3; // cos 1°

/// The primary datum must be a plane feature: plane faces, normals parallel within 1°.
fn check_planar_primary(model: &Model, name: &str) -> Result<(), CoreError> {
    let (planes, all) = plane_faces(model, name)?;
    let parallel = planes.iter().all(|(n, _)| n.dot(&planes[0].0).abs() >= PARALLEL_COS);
    if planes.is_empty() || !all || !parallel {
        return Err(CoreError::InvalidGeometry(format!(
            "primary datum '{name}' is not a plane feature (its faces must be planes, parallel within 1°)"
        )));
    }
    Ok(())
}

/// The distinct nominal planes of the secondary feature when it is a set of parallel
/// plane faces standing at least 30° off the primary plane (see the module
/// documentation), each as (unit normal, its signs aligned to the first's, a point on it);
/// `None` when the feature is not such a set. A secondary whose faces are all planes
/// parallel to the primary is refused: it fixes neither the rotation about the primary
/// normal nor a translation in its plane.
fn parallel_planes(model: &Model, spec: &DatumSpec, n_m: &Vector3, size: f64) -> Result<Option<Vec<(Vector3, Point3)>>, CoreError> {
    let (faces, all) = plane_faces(model, &spec.secondary)?;
    if !all || faces.is_empty() {
        return Ok(None);
    }
    if faces.iter().all(|(n, _)| n.dot(n_m).abs() >= PARALLEL_COS) {
        return Err(CoreError::InvalidGeometry(format!(
            "secondary datum '{}' is parallel to the primary plane '{}': it fixes no rotation about the primary normal",
            spec.secondary, spec.primary
        )));
    }
    let first = faces[0].0;
    let mut planes: Vec<(Vector3, Point3)> = Vec::new();
    for &(n, o) in &faces {
        // In-plane part at least sin 30° = 0.5: the face stands off the primary plane.
        if (n - n_m * n.dot(n_m)).norm() < 0.5 || n.dot(&first).abs() < PARALLEL_COS {
            return Ok(None);
        }
        let n = if n.dot(&first) < 0.0 { -n } else { n };
        // Coplanar faces (a flat split by its trim) are one plane of the element.
        let coplanar = |(m, p): &(Vector3, Point3)| (m - n).norm() <= 1e-9 && n.dot(&(o - p)).abs() <= 1e-9 * size;
        if !planes.iter().any(coplanar) {
            planes.push((n, o));
        }
    }
    Ok(Some(planes))
}

/// Offset along the unit in-plane direction `nu` (⟂ `n_p`) of the trace, on the primary
/// plane through `g_p`, of the plane with normal `n` through `o`: the point
/// `g_p + s·nu` lies on it.
fn trace_offset(n: &Vector3, o: &Point3, g_p: &Point3, nu: &Vector3) -> f64 {
    n.dot(&(o - g_p)) / n.dot(nu)
}

/// The mid-plane traces of the secondary's parallel planes (module documentation), at the
/// sign choice of `line` — the pose the projected-line element gives, which assigns each
/// measured point to its nearest nominal plane: `(ν_c, point on the measured trace, ν_m,
/// point on the nominal trace)`, ν the unit in-plane normals (ν_c maps onto ν_m under
/// `line`'s rotation). `None` when no plane gets 3 non-collinear points.
#[allow(clippy::too_many_arguments)]
fn mid_plane_traces(
    points: &[Point3],
    planes: &[(Vector3, Point3)],
    line: &Isometry3<f64>,
    n_c: &Vector3,
    g_pc: &Point3,
    n_m: &Vector3,
    g_pm: &Point3,
) -> Option<(Vector3, Point3, Vector3, Point3)> {
    let mut groups: Vec<Vec<Point3>> = vec![Vec::new(); planes.len()];
    for p in points {
        let q = line * p;
        let nearest = (0..planes.len())
            .min_by(|&a, &b| {
                let d = |k: usize| planes[k].0.dot(&(q - planes[k].1)).abs();
                d(a).total_cmp(&d(b))
            })
            .expect("at least one plane");
        groups[nearest].push(*p);
    }
    // Per plane with usable points: measured (fitted normal, centroid), nominal plane.
    let mut fitted: Vec<(Vector3, Point3, Vector3, Point3)> = Vec::new();
    for (g, &(n, o)) in groups.iter().zip(planes) {
        if g.len() < 3 {
            continue;
        }
        let (c, cov) = point_moments(g);
        let Ok(v) = plane_normal(&cov, "") else { continue };
        // The measured normal's sign: the one `line` turns onto the nominal normal.
        let v = if (line.rotation * v).dot(&n) < 0.0 { -v } else { v };
        fitted.push((v, c, n, o));
    }
    if fitted.is_empty() {
        return None;
    }
    let in_plane = |v: &Vector3, n: &Vector3| (v - n * n.dot(v)).normalize();
    let nu_c = fitted.iter().fold(Vector3::zeros(), |s, f| s + in_plane(&f.0, n_c)).normalize();
    let nu_m = fitted.iter().fold(Vector3::zeros(), |s, f| s + in_plane(&f.2, n_m)).normalize();
    let k = fitted.len() as f64;
    let s_c = fitted.iter().map(|f| trace_offset(&f.0, &f.1, g_pc, &nu_c)).sum::<f64>() / k;
    let s_m = fitted.iter().map(|f| trace_offset(&f.2, &f.3, g_pm, &nu_m)).sum::<f64>() / k;
    Some((nu_c, g_pc + nu_c * s_c, nu_m, g_pm + nu_m * s_m))
}

/// Area moments of the triangles of feature `name`.
fn feature_moments(model: &Model, name: &str) -> Result<(f64, Point3, Matrix3<f64>), CoreError> {
    let id = model.feature_id(name).ok_or_else(|| unknown_feature(model, name))?;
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
    let id = model.feature_id(name).ok_or_else(|| unknown_feature(model, name))?;
    let size = model_size(model);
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
