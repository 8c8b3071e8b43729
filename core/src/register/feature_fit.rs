//! Alignment on named features, as CMM users align on datum features: the pose set by a
//! few features of the part instead of all of it, so that the deviations of the others
//! are measured from those datums.
//!
//! * [`datum_align_on_features`]: 3-2-1 ([`datum_align`]) on a primary plane, a secondary
//!   line or plane pair, a tertiary point.
//! * [`register_on_features`]: the least-squares registration ([`register`]) restricted to
//!   the points on the named features; the caller then evaluates the deviations of *all*
//!   points at that pose.
//!
//! # Which points lie on a feature
//! Both start from an approximate pose (a global best fit, good to a few µm and a degree
//! or so) and take a point to lie on a feature when its nearest face belongs to it and it
//! is close to that face, judged on the residual scale as the fine registration judges its
//! inliers: `|r_i − m_f| ≤ c·s`, `r_i` the signed distance to the nearest face `f`, `m_f`
//! the median distance of that face's points, `s = 1.4826 · median |r_i − m_f(i)|` over the
//! cloud (floored at 1e-9 of the cloud's extent), `c` = 4.685 by default (Tukey's cut-off).
//! Centring on the face's median keeps a datum face whose as-built surface stands off
//! nominal as a whole (a part thicker than drawn, or a pose the other features pulled off);
//! the scale rejects particles, burrs and points of other surfaces. Points beyond the edge
//! of their nearest face are not selected: no datum surface lies under them.
//!
//! An approximate pose mislabels the points within its error of a face edge, so selection
//! and alignment alternate: select at the pose, align on the selection, select again at
//! the new pose, until the selection no longer changes or the pose moves no point by more
//! than the registration's step tolerance ([`FeatureAlignOptions::max_rounds`] at most).
//!
//! # Refusals
//! A name the model lacks ([`CoreError::UnknownFeature`], listing the model's features), a
//! feature with fewer than [`FeatureAlignOptions::min_points`] selected points
//! ([`CoreError::InvalidInput`], naming it), and named features that leave a motion of the
//! pose free which the whole part fixes ([`CoreError::Unconstrained`], e.g. a lone plane:
//! the rotation about its normal and the translations in it). A motion the whole part
//! leaves free too (a ball's rotations) is held at the approximate pose, as the best fit
//! holds it ([`RegisterOptions::hold_unconstrained`]).
use super::datum::{datum_align, unknown_feature, DatumPoints, DatumSpec};
use super::fine::{distance_jacobian, register, RegisterOptions, Registration, DOF_NAMES};
use super::{ClosestFace, Correspondence};
use crate::error::CoreError;
use crate::index::ModelIndex;
use crate::model::{FeatureId, Model};
use crate::Point3;
use nalgebra::{Isometry3, Matrix6, SymmetricEigen, Vector6};
use rayon::prelude::*;

/// Consistency factor of the MAD for Gaussian data (1 / Φ⁻¹(3/4)).
const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Faces with fewer selected candidates than this are centred at 0: the median of a
/// handful of distances is itself noise (the fine registration's rule).
const MIN_FACE_POINTS: usize = 8;

/// A motion whose share of the (lever-scaled, per-point) normal matrix is below this
/// fraction of the largest eigenvalue is not determined: geometric null motions (a plane's
/// in-plane slide) come out at rounding level, ~1e-16, while the weakest real constraint
/// of a part (the gear's rotation about its axis from two keyway flats 90 µm off it) is of
/// order 1e-2.
const FREE_MOTION: f64 = 1e-10;

/// Options of [`select_feature_points`], [`datum_align_on_features`] and
/// [`register_on_features`].
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureAlignOptions {
    /// Distance gate in robust scales of the face-centred residuals (see the module
    /// documentation). Default 4.685, the fine registration's Tukey cut-off.
    pub gate_scales: f64,
    /// Fewest selected points a named feature must have. Default 6: twice what a plane or
    /// a circle needs, and the fine registration's minimum.
    pub min_points: usize,
    /// Largest number of select → align rounds. Default 6; exact and noisy gear scans
    /// settle in 2–3.
    pub max_rounds: usize,
    /// Options of the restricted registration of [`register_on_features`] (its
    /// `weights` and `hold_unconstrained` are set there); its `step_tolerance` also ends
    /// the rounds and its `max_correspondence_distance` bounds the selection.
    pub register: RegisterOptions,
}

impl Default for FeatureAlignOptions {
    /// Gate 4.685 scales, 6 points per feature, 6 rounds, default registration options.
    fn default() -> Self {
        FeatureAlignOptions { gate_scales: 4.685, min_points: 6, max_rounds: 6, register: RegisterOptions::default() }
    }
}

/// The cloud points on each named feature at one pose.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeatureSelection {
    /// Per named feature, in the order named: indices of the cloud points on it.
    pub points: Vec<Vec<usize>>,
    /// The distance gate used (µm): `gate_scales` robust scales.
    pub gate_um: f64,
}

/// Result of [`datum_align_on_features`] and [`register_on_features`].
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureAlignment {
    /// The transform (cloud → model) set by the named features.
    pub transform: Isometry3<f64>,
    /// The points on each named feature at `transform` (the last selection).
    pub selection: FeatureSelection,
    /// Select → align rounds made.
    pub rounds: usize,
    /// Whether the rounds settled (the selection repeated, or the pose stopped moving)
    /// within `max_rounds`.
    pub settled: bool,
    /// The restricted registration ([`register_on_features`] only): its residuals,
    /// covariance and inliers are those of the feature points, its `inlier` and `faces`
    /// per cloud point (false / `None` for the points not on a named feature).
    pub registration: Option<Registration>,
}

/// A cloud point at one pose: its nearest face and the point in the model frame.
type Near = Option<(Correspondence, Point3)>;

/// Per point at one pose: its nearest face (within the reach), unless the point lies
/// beyond that face's edge.
fn nearest_faces(cloud: &[Point3], index: &ModelIndex, pose: &Isometry3<f64>, reach: f64) -> Vec<Near> {
    cloud
        .par_iter()
        .with_min_len(256)
        .map(|p| {
            let q = pose * p;
            index
                .closest(&q, reach)
                .filter(|c| !c.on_boundary && c.signed_distance.is_finite())
                .map(|c| (c, q))
        })
        .collect()
}

/// The feature ids of `names`, refusing an unknown name.
fn feature_ids(model: &Model, names: &[String]) -> Result<Vec<FeatureId>, CoreError> {
    if names.is_empty() {
        return Err(CoreError::InvalidInput("no feature named to align on".into()));
    }
    names.iter().map(|n| model.feature_id(n).ok_or_else(|| unknown_feature(model, n))).collect()
}

/// Face-centred robust gate over the nearest-face distances (module documentation):
/// per point, whether it passes, and the gate (µm).
fn gate(near: &[Near], faces: usize, extent: f64, scales: f64) -> (Vec<bool>, f64) {
    let mut per_face: Vec<Vec<f64>> = vec![Vec::new(); faces];
    for (c, _) in near.iter().flatten() {
        if let Some(v) = per_face.get_mut(c.face as usize) {
            v.push(c.signed_distance);
        }
    }
    let median = |v: &mut [f64]| -> f64 {
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    let centre: Vec<f64> =
        per_face.iter_mut().map(|v| if v.len() < MIN_FACE_POINTS { 0.0 } else { median(v) }).collect();
    let centred = |(c, _): &(Correspondence, Point3)| (c.signed_distance - centre.get(c.face as usize).copied().unwrap_or(0.0)).abs();
    let mut dev: Vec<f64> = near.iter().flatten().map(centred).collect();
    let s = if dev.is_empty() { 0.0 } else { MAD_TO_SIGMA * median(&mut dev) };
    let g = scales * s.max(1e-9 * extent);
    (near.iter().map(|n| n.as_ref().is_some_and(|n| centred(n) <= g)).collect(), g)
}

/// The cloud points on each of the named features at `pose` (cloud → model): nearest
/// face of the feature, within the face-centred robust gate (module documentation).
///
/// Errors: an unknown feature name ([`CoreError::UnknownFeature`]), no name, a feature
/// with fewer than `opts.min_points` points ([`CoreError::InvalidInput`]).
pub fn select_feature_points(
    cloud: &[Point3],
    model: &Model,
    index: &ModelIndex,
    pose: &Isometry3<f64>,
    names: &[String],
    opts: &FeatureAlignOptions,
) -> Result<FeatureSelection, CoreError> {
    let ids = feature_ids(model, names)?;
    let near = nearest_faces(cloud, index, pose, opts.register.max_correspondence_distance.unwrap_or(f64::INFINITY));
    Ok(select_from(model, &near, cloud_extent(cloud), names, &ids, opts)?.0)
}

fn cloud_extent(cloud: &[Point3]) -> f64 {
    let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut hi = -lo;
    for p in cloud {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if cloud.is_empty() { 0.0 } else { (hi - lo).norm() }
}

/// The selection from the nearest faces, with the gate mask.
fn select_from(
    model: &Model,
    near: &[Near],
    extent: f64,
    names: &[String],
    ids: &[FeatureId],
    opts: &FeatureAlignOptions,
) -> Result<(FeatureSelection, Vec<bool>), CoreError> {
    let (pass, gate_um) = gate(near, model.faces.len(), extent, opts.gate_scales);
    let mut points = vec![Vec::new(); ids.len()];
    for (i, n) in near.iter().enumerate() {
        let Some((c, _)) = n else { continue };
        if !pass[i] {
            continue;
        }
        let feature = model.faces.get(c.face as usize).and_then(|face| face.feature);
        for (k, id) in ids.iter().enumerate() {
            if feature == Some(*id) {
                points[k].push(i);
            }
        }
    }
    for (k, p) in points.iter().enumerate() {
        if p.len() < opts.min_points {
            return Err(CoreError::InvalidInput(format!(
                "feature '{}': {} cloud points lie on it (within {gate_um:.3e} µm of its faces); at least {} are needed",
                names[k],
                p.len(),
                opts.min_points
            )));
        }
    }
    Ok((FeatureSelection { points, gate_um }, pass))
}

/// A bound on the displacement between two poses of a cloud point near the model (its
/// tessellation's farthest corner from the origin as the lever).
fn pose_change(model: &Model, a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let reach = model.mesh.bounds().map_or(1.0, |(lo, hi)| lo.coords.norm().max(hi.coords.norm()));
    let d = b * a.inverse();
    d.rotation.angle() * reach + d.translation.vector.norm()
}

/// 3-2-1 alignment ([`datum_align`]) on the points the approximate pose puts on the named
/// datum features, selection and alignment alternating until they settle (module
/// documentation). The whole cloud decides the datums' sign ambiguities.
///
/// # Example
/// ```
/// use mesometry_core::index::ModelIndex;
/// use mesometry_core::register::datum::DatumSpec;
/// use mesometry_core::register::feature_fit::{datum_align_on_features, FeatureAlignOptions};
/// use mesometry_core::sample::{sample_surface, SampleOptions};
/// # use mesometry_core::{Face, Feature, FeatureId, Model, Placement, Plane, Point3, TriMesh, Trim, Vector3};
/// # // A 40 × 30 × 20 µm box, corner at the origin; features: bottom, the x = 0 side,
/// # // the y = 0 side, and the rest.
/// # let (a, b, c) = (40.0, 30.0, 20.0);
/// # let v = |x: f64, y: f64, z: f64| Point3::new(x * a, y * b, z * c);
/// # let vertices = vec![v(0.,0.,0.), v(1.,0.,0.), v(1.,1.,0.), v(0.,1.,0.), v(0.,0.,1.), v(1.,0.,1.), v(1.,1.,1.), v(0.,1.,1.)];
/// # // (outward normal, ref direction, centre, half extents, quad, feature)
/// # let spec = [
/// #     (-Vector3::z(), Vector3::x(), v(0.5, 0.5, 0.), [a / 2., b / 2.], [0, 3, 2, 1], 0),
/// #     (-Vector3::x(), Vector3::y(), v(0., 0.5, 0.5), [b / 2., c / 2.], [0, 4, 7, 3], 1),
/// #     (-Vector3::y(), Vector3::z(), v(0.5, 0., 0.5), [c / 2., a / 2.], [0, 1, 5, 4], 2),
/// #     (Vector3::z(), Vector3::x(), v(0.5, 0.5, 1.), [a / 2., b / 2.], [4, 5, 6, 7], 3),
/// #     (Vector3::x(), Vector3::y(), v(1., 0.5, 0.5), [b / 2., c / 2.], [1, 2, 6, 5], 3),
/// #     (Vector3::y(), Vector3::z(), v(0.5, 1., 0.5), [c / 2., a / 2.], [3, 7, 6, 2], 3),
/// # ];
/// # let mut faces = Vec::new();
/// # let mut mesh = TriMesh { vertices, triangles: Vec::new(), face_ids: Vec::new() };
/// # for (k, (n, r, o, h, q, f)) in spec.iter().enumerate() {
/// #     let plane = Plane::from_placement(Placement::try_new(*o, *n, *r).unwrap());
/// #     faces.push(Face::new(plane, false, Trim::Rect { u: [-h[0], h[0]], v: [-h[1], h[1]] }, Some(FeatureId(*f))));
/// #     mesh.triangles.extend([[q[0], q[1], q[2]], [q[0], q[2], q[3]]]);
/// #     mesh.face_ids.extend([k as u32, k as u32]);
/// # }
/// # let features = ["bottom", "side x", "side y", "rest"].iter().map(|n| Feature::new(*n, None)).collect();
/// # let model = Model { name: "box".into(), units: Default::default(), faces, features, mesh,
/// #                    chordal_tolerance: 0.0, analyses: Vec::new() };
/// let index = ModelIndex::new(&model).unwrap();
/// let nominal = sample_surface(&model, &SampleOptions { spacing: 1.0, face_ids: false }).unwrap();
/// // The scan: the box moved by a known pose; the best fit is 0.5° and 1 µm off it.
/// let truth = nalgebra::Isometry3::new(nalgebra::Vector3::new(3.0, -2.0, 5.0), nalgebra::Vector3::new(0.1, -0.2, 0.3));
/// let cloud: Vec<Point3> = nominal.points.iter().map(|p| truth.inverse_transform_point(p)).collect();
/// let approx = nalgebra::Isometry3::new(nalgebra::Vector3::new(1.0, 0.0, 0.0), nalgebra::Vector3::new(0.0, 0.0, 0.5f64.to_radians())) * truth;
/// let spec = DatumSpec::new("bottom", "side x", "side y");
/// let found = datum_align_on_features(&cloud, &model, &index, &approx, &spec, &FeatureAlignOptions::default()).unwrap();
/// assert!(found.settled);
/// assert!((found.transform.translation.vector - truth.translation.vector).norm() < 1e-9);
/// assert!(found.transform.rotation.angle_to(&truth.rotation) < 1e-11);
/// ```
///
/// Errors: those of [`select_feature_points`] and [`datum_align`].
pub fn datum_align_on_features(
    cloud: &[Point3],
    model: &Model,
    index: &ModelIndex,
    approximate: &Isometry3<f64>,
    spec: &DatumSpec,
    opts: &FeatureAlignOptions,
) -> Result<FeatureAlignment, CoreError> {
    let names = [spec.primary.clone(), spec.secondary.clone(), spec.tertiary.clone()];
    let ids = feature_ids(model, &names)?;
    let reach = opts.register.max_correspondence_distance.unwrap_or(f64::INFINITY);
    let extent = cloud_extent(cloud);
    let mut pose = *approximate;
    let mut last: Option<FeatureSelection> = None;
    for round in 1..=opts.max_rounds.max(1) {
        let near = nearest_faces(cloud, index, &pose, reach);
        let (selection, _) = select_from(model, &near, extent, &names, &ids, opts)?;
        if last.as_ref() == Some(&selection) {
            return Ok(FeatureAlignment { transform: pose, selection, rounds: round - 1, settled: true, registration: None });
        }
        let pick = |k: usize| -> Vec<Point3> { selection.points[k].iter().map(|&i| cloud[i]).collect() };
        let (p, s, t) = (pick(0), pick(1), pick(2));
        let next = datum_align(cloud, &DatumPoints { primary: &p, secondary: &s, tertiary: &t }, model, spec)?;
        let moved = pose_change(model, &pose, &next);
        pose = next;
        if moved <= opts.register.step_tolerance {
            return Ok(FeatureAlignment { transform: pose, selection, rounds: round, settled: true, registration: None });
        }
        last = Some(selection);
    }
    let near = nearest_faces(cloud, index, &pose, reach);
    let (selection, _) = select_from(model, &near, extent, &names, &ids, opts)?;
    let settled = last.as_ref() == Some(&selection);
    Ok(FeatureAlignment { transform: pose, selection, rounds: opts.max_rounds.max(1), settled, registration: None })
}

/// The mean lever-scaled normal matrix of the distances of points (model frame, with
/// their nearest faces): rotation columns divided by the lever (the largest |q|), so every
/// entry of a row is at most 1.
fn normal_matrix<'a>(rows: impl Iterator<Item = &'a (Correspondence, Point3)>, lever: f64) -> Matrix6<f64> {
    let mut a = Matrix6::zeros();
    let mut n = 0usize;
    for (c, q) in rows {
        let j = distance_jacobian(q, c);
        let r = Vector6::new(j[0] / lever, j[1] / lever, j[2] / lever, j[3], j[4], j[5]);
        a += r * r.transpose();
        n += 1;
    }
    if n > 0 {
        a /= n as f64;
    }
    a
}

/// The motions (unit vectors in lever-scaled coordinates) a normal matrix leaves free.
fn free_motions(a: &Matrix6<f64>) -> Vec<Vector6<f64>> {
    let e = SymmetricEigen::new(*a);
    let top = e.eigenvalues.max().max(f64::MIN_POSITIVE);
    (0..6).filter(|&k| e.eigenvalues[k] < FREE_MOTION * top).map(|k| e.eigenvectors.column(k).into_owned()).collect()
}

/// Refuses named features that leave free a motion the whole part fixes; true when they
/// leave free only motions the part leaves free too (to be held).
fn check_constrained(near: &[Near], pass: &[bool], selected: &[bool]) -> Result<bool, CoreError> {
    let lever = near.iter().flatten().map(|n| n.1.coords.norm()).fold(1.0, f64::max);
    let rows = |keep: &dyn Fn(usize) -> bool| -> Matrix6<f64> {
        normal_matrix(near.iter().enumerate().filter(|(i, _)| keep(*i)).filter_map(|(_, n)| n.as_ref()), lever)
    };
    let restricted = rows(&|i| selected[i]);
    let free = free_motions(&restricted);
    if free.is_empty() {
        return Ok(false);
    }
    let whole = rows(&|i| pass[i]);
    let top = SymmetricEigen::new(whole).eigenvalues.max().max(f64::MIN_POSITIVE);
    // The whole part's information on each free motion of the named features.
    let mut dofs: Vec<usize> = Vec::new();
    for v in &free {
        if v.dot(&(whole * v)) >= FREE_MOTION * top {
            for j in 0..6 {
                if v[j].abs() > 0.2 && !dofs.contains(&j) {
                    dofs.push(j);
                }
            }
        }
    }
    if dofs.is_empty() {
        return Ok(true);
    }
    dofs.sort_unstable();
    Err(CoreError::Unconstrained { dofs: dofs.iter().map(|&j| DOF_NAMES[j].to_string()).collect() })
}

/// Least-squares registration ([`register`]) on the points the approximate pose puts on
/// the named features only (a-priori weight 1 on them, 0 elsewhere), selection and
/// registration alternating until they settle (module documentation). The deviations of
/// all points are then to be evaluated at the returned pose: features not named do not
/// move it.
///
/// # Example
/// ```
/// use mesometry_core::index::ModelIndex;
/// use mesometry_core::register::feature_fit::{register_on_features, FeatureAlignOptions};
/// use mesometry_core::sample::{sample_surface, SampleOptions};
/// use mesometry_core::CoreError;
/// # use mesometry_core::{Face, Feature, FeatureId, Model, Placement, Plane, Point3, TriMesh, Trim, Vector3};
/// # let (a, b, c) = (40.0, 30.0, 20.0);
/// # let v = |x: f64, y: f64, z: f64| Point3::new(x * a, y * b, z * c);
/// # let vertices = vec![v(0.,0.,0.), v(1.,0.,0.), v(1.,1.,0.), v(0.,1.,0.), v(0.,0.,1.), v(1.,0.,1.), v(1.,1.,1.), v(0.,1.,1.)];
/// # let spec = [
/// #     (-Vector3::z(), Vector3::x(), v(0.5, 0.5, 0.), [a / 2., b / 2.], [0, 3, 2, 1], 0),
/// #     (-Vector3::x(), Vector3::y(), v(0., 0.5, 0.5), [b / 2., c / 2.], [0, 4, 7, 3], 1),
/// #     (-Vector3::y(), Vector3::z(), v(0.5, 0., 0.5), [c / 2., a / 2.], [0, 1, 5, 4], 2),
/// #     (Vector3::z(), Vector3::x(), v(0.5, 0.5, 1.), [a / 2., b / 2.], [4, 5, 6, 7], 3),
/// #     (Vector3::x(), Vector3::y(), v(1., 0.5, 0.5), [b / 2., c / 2.], [1, 2, 6, 5], 3),
/// #     (Vector3::y(), Vector3::z(), v(0.5, 1., 0.5), [c / 2., a / 2.], [3, 7, 6, 2], 3),
/// # ];
/// # let mut faces = Vec::new();
/// # let mut mesh = TriMesh { vertices, triangles: Vec::new(), face_ids: Vec::new() };
/// # for (k, (n, r, o, h, q, f)) in spec.iter().enumerate() {
/// #     let plane = Plane::from_placement(Placement::try_new(*o, *n, *r).unwrap());
/// #     faces.push(Face::new(plane, false, Trim::Rect { u: [-h[0], h[0]], v: [-h[1], h[1]] }, Some(FeatureId(*f))));
/// #     mesh.triangles.extend([[q[0], q[1], q[2]], [q[0], q[2], q[3]]]);
/// #     mesh.face_ids.extend([k as u32, k as u32]);
/// # }
/// # let features = ["bottom", "side x", "side y", "rest"].iter().map(|n| Feature::new(*n, None)).collect();
/// # let model = Model { name: "box".into(), units: Default::default(), faces, features, mesh,
/// #                    chordal_tolerance: 0.0, analyses: Vec::new() };
/// // A 40 × 30 × 20 µm box whose top (feature "rest", with the far sides) is 2 µm high.
/// let index = ModelIndex::new(&model).unwrap();
/// let mut scan = sample_surface(&model, &SampleOptions { spacing: 1.0, face_ids: false }).unwrap().points;
/// for p in scan.iter_mut().filter(|p| (p.z - c).abs() < 1e-9) {
///     p.z += 2.0;
/// }
/// let names = ["bottom".to_string(), "side x".into(), "side y".into()];
/// let found = register_on_features(&scan, &model, &index, &nalgebra::Isometry3::identity(), &names,
///                                  &FeatureAlignOptions::default()).unwrap();
/// // Set by the three datum faces alone: the identity, the top's 2 µm left to measure.
/// assert!(found.transform.translation.vector.norm() < 1e-9);
/// assert!(found.transform.rotation.angle() < 1e-11);
/// // The bottom alone leaves the rotation about z and the slides in x and y free.
/// let lone = register_on_features(&scan, &model, &index, &nalgebra::Isometry3::identity(),
///                                 &["bottom".to_string()], &FeatureAlignOptions::default());
/// assert!(matches!(lone, Err(CoreError::Unconstrained { .. })));
/// ```
///
/// Errors: those of [`select_feature_points`] and [`register`]; named features that leave
/// a motion free which the whole part fixes ([`CoreError::Unconstrained`], naming it).
pub fn register_on_features(
    cloud: &[Point3],
    model: &Model,
    index: &ModelIndex,
    approximate: &Isometry3<f64>,
    names: &[String],
    opts: &FeatureAlignOptions,
) -> Result<FeatureAlignment, CoreError> {
    let ids = feature_ids(model, names)?;
    let reach = opts.register.max_correspondence_distance.unwrap_or(f64::INFINITY);
    let extent = cloud_extent(cloud);
    let mut pose = *approximate;
    let mut last: Option<(FeatureSelection, Registration)> = None;
    let mut rounds = 0;
    let mut settled = false;
    while rounds < opts.max_rounds.max(1) {
        let near = nearest_faces(cloud, index, &pose, reach);
        let (selection, pass) = select_from(model, &near, extent, names, &ids, opts)?;
        if last.as_ref().is_some_and(|l| l.0 == selection) {
            settled = true;
            break;
        }
        let mut selected = vec![false; cloud.len()];
        for &i in selection.points.iter().flatten() {
            selected[i] = true;
        }
        let hold = check_constrained(&near, &pass, &selected)?;
        let weights: Vec<f64> = selected.iter().map(|&s| if s { 1.0 } else { 0.0 }).collect();
        let ropts = RegisterOptions { weights: Some(weights), hold_unconstrained: hold, ..opts.register.clone() };
        let reg = register(cloud, index, &pose, &ropts)?;
        rounds += 1;
        let moved = pose_change(model, &pose, &reg.transform);
        pose = reg.transform;
        last = Some((selection, reg));
        if moved <= opts.register.step_tolerance {
            settled = true;
            break;
        }
    }
    let (selection, reg) = last.expect("at least one round");
    Ok(FeatureAlignment { transform: pose, selection, rounds, settled, registration: Some(reg) })
}
