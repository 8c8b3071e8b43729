//! # mesometry-plugin-sidewall
//!
//! The `sidewall` analysis: the angle of every sidewall face of an extruded (LIGA) part to
//! the part axis, per face and averaged per feature — the paper's Table 4 ("sidewall
//! deviation values for each individual surface were determined and subsequently
//! averaged", Chinn et al. 2004).
//!
//! # Method
//! * **Part axis.** Planes are fitted robustly to the points of the datum features `top`
//!   and `bottom` (names given by the options `top`/`bottom`); the axis is the mean of the
//!   top's outward normal and the negated bottom's outward normal. The *nominal* axis is
//!   the same construction on the model's planar top and bottom faces.
//! * **Sidewall faces.** A face is a sidewall when its nominal surface is a plane whose
//!   normal is within 10° of perpendicular to the nominal axis, or a cylinder or cone whose
//!   axis is within 10° of it — and its feature carries a `draft` nominal (option
//!   `all=true`: every such face). Other sidewall surfaces (NURBS flanks) are counted in a
//!   note, not measured.
//! * **Per face.** The face's inlier points (not moved to the face edge) are taken, less
//!   those whose foot point lies within an evaluation margin of the face's edge (option
//!   `edge_margin`, µm, default 2; from the side edges at most a quarter of the face's
//!   largest edge distance, so that 2 µm wide facets keep most of their points): near an
//!   edge, points of the neighbouring face or of the top/bottom end up assigned to the
//!   face — at a joint of two walls with different drafts the as-built walls cross the
//!   nominal edge by `h·tan Δdraft` ≈ 0.8 µm. Planes: robust `fit_plane`. Cylinders and
//!   cones: a robust least-squares cone started from the nominal surface
//!   ([`wall::seeded_cone`], i.e. the library's `fit_cone_from`; the unseeded `fit_cone`
//!   searches the axis direction from scratch, which the nominal makes unnecessary), falling back to `fit_cone` and
//!   then `fit_cylinder` when it fails; then the fitted wall's normal at the radial
//!   direction of the points' centroid. "Robust": points beyond 3.5 robust sigmas of the median residual are
//!   dropped and the fit repeated. The normal is oriented like the nominal outward normal
//!   (the correspondences' normals). The signed angle is `−asin(n_out·axis)`, in the
//!   model's draft convention: positive = the wall tilts away from the material going up.
//!   Faces with fewer than `min_points` points (default 30) are skipped and counted.
//! * **Per feature.** The mean of its faces' angles (the paper's way), the spread
//!   max − min, the number of faces.
//!
//! # Uncertainty (standard, 1σ)
//! * Per face, statistical: the Gauss-Newton covariance of the fit evaluated for the wall
//!   angle alone (see [`wall`] for why not the fits' scalar sigmas), `u_fit`.
//! * Per face, surface (type B): a tilt is the difference of two positions at heights
//!   `h_face` apart, each uncertain by the common surface uncertainty `u_s` of the
//!   instrument (`AnalysisContext::surface_uncertainty_um`), independent at the two ends:
//!   `u_B = √2·u_s / h_face` (rad), `h_face` the height spanned by the face's points.
//! * Axis: each of the two datum normals' tilt components has a statistical sigma
//!   `σ_top`, `σ_bottom`; the axis (their mean) has `σ_A = ½·√(σ_top² + σ_bottom²)` per
//!   component. A tilt `δA` of the axis changes a face's angle by `−n_h·δA` (`n_h` the
//!   horizontal part of its outward normal), so `u_axis = |n_h|·σ_A`.
//! * Per face total: `√(u_fit² + u_B² + u_axis²)`.
//! * Feature mean of N faces: random part `u_rand = max(√(Σ u_fit,i²)/N, s/√N)` — `s` the
//!   standard deviation of the face angles, which already contains the fit noise plus any
//!   real face-to-face difference, floored by the propagated fit uncertainty because a
//!   standard deviation of 2 faces (the inner hub) is itself too uncertain to rely on;
//!   surface part `mean(u_B,i)`, taken as fully correlated between the faces of a feature
//!   (a slice-dependent edge-threshold bias tilts every wall alike); axis part
//!   `|mean(n_h,i)|·σ_A` (axis errors cancel between faces facing opposite ways).
//!   Total `√(u_rand² + u_B² + u_axis²)`.
//!
//! # Example
//! ```
//! use mesometry_plugin_sidewall::SidewallAnalysis;
//! use mesometry_core::analysis::{AnalysisContext, AnalysisError, FeatureAnalysis};
//! use mesometry_core::{Face, Feature, Model, Plane, Point3, Trim, TriMesh, Vector3};
//! use std::collections::BTreeMap;
//!
//! // A model without "top"/"bottom" datum features cannot be measured.
//! let plane = Plane::try_new(Point3::origin(), Vector3::x()).unwrap();
//! let model = Model {
//!     name: "wall".into(), units: Default::default(),
//!     faces: vec![Face::new(plane, false, Trim::Rect { u: [0.0, 1.0], v: [0.0, 1.0] }, None)],
//!     features: vec![Feature::new("web arm", None).with_nominal("draft", 0.0, "deg")],
//!     mesh: TriMesh::default(), chordal_tolerance: 0.0, analyses: vec![],
//! };
//! let options = BTreeMap::new();
//! let ctx = AnalysisContext {
//!     model: &model, points: &[], normals: None, correspondences: &[], inliers: &[],
//!     scan_to_model: nalgebra::Isometry3::identity(), volume: None, options: &options,
//!     surface_uncertainty_um: 0.0,
//! };
//! let a = SidewallAnalysis;
//! assert_eq!(a.name(), "sidewall");
//! assert_eq!(a.analyze(&ctx), Err(AnalysisError::MissingFeature("top".into())));
//! ```
//! A measurement of a synthetic as-built gear is in the crate's tests
//! (`tests/as_built_gear.rs`).
#![warn(missing_docs)]

mod figure;
pub mod wall;

use mesometry_core::analysis::{
    AnalysisContext, AnalysisError, FeatureAnalysis, ReportRow, ReportSection,
};
use mesometry_core::{FeatureId, Point3, Surface, SurfaceGeometry, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
pub use wall::WallFit;

/// Title of the section the analysis returns.
pub const SECTION_TITLE: &str = "Sidewall angles (Table 4)";

/// The features of the paper's Table 4, in its order; other measured features follow in
/// model order.
pub const TABLE4_ORDER: [&str; 5] = [
    "inner hub",
    "outer hub",
    "web ring",
    "web arm",
    "keyway flat",
];

/// Largest angle (degrees) between a sidewall's nominal direction and the ideal one: a
/// plane's normal within this of perpendicular to the axis, a cylinder's or cone's axis
/// within this of the part axis.
pub const SIDEWALL_TOLERANCE_DEG: f64 = 10.0;

/// The options of the analysis (`--plugin-option sidewall.key=value`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SidewallOptions {
    /// Datum feature whose outward normal points along the part axis (`top`).
    pub top: String,
    /// Datum feature whose outward normal points against the part axis (`bottom`).
    pub bottom: String,
    /// Measure every sidewall face, not only those of features with a `draft` nominal.
    pub all: bool,
    /// Fewest points a face needs to be measured (`min_points`, default 30).
    pub min_points: usize,
    /// Evaluation margin (µm): points whose nominal foot point lies closer than this to
    /// the face's edge are left out (`edge_margin`, default 2; at most a quarter of the
    /// face's largest edge distance).
    pub edge_margin: f64,
    /// Features with at most this many measured faces get one row per face
    /// (`max_listed_faces`, default 20).
    pub max_listed_faces: usize,
}

impl Default for SidewallOptions {
    fn default() -> Self {
        SidewallOptions {
            top: "top".into(),
            bottom: "bottom".into(),
            all: false,
            min_points: 30,
            edge_margin: 2.0,
            max_listed_faces: 20,
        }
    }
}

impl SidewallOptions {
    /// The options given to the analysis, defaults for the rest;
    /// [`AnalysisError::InvalidOption`] for unparsable or unusable values.
    pub fn from_context(ctx: &AnalysisContext) -> Result<Self, AnalysisError> {
        let d = SidewallOptions::default();
        let o = SidewallOptions {
            top: ctx.option::<String>("top")?.unwrap_or(d.top),
            bottom: ctx.option::<String>("bottom")?.unwrap_or(d.bottom),
            all: ctx.option::<bool>("all")?.unwrap_or(d.all),
            min_points: ctx.option::<usize>("min_points")?.unwrap_or(d.min_points),
            edge_margin: ctx.option::<f64>("edge_margin")?.unwrap_or(d.edge_margin),
            max_listed_faces: ctx
                .option::<usize>("max_listed_faces")?
                .unwrap_or(d.max_listed_faces),
        };
        let bad = |key: &str, value: String| {
            Err(AnalysisError::InvalidOption {
                key: key.into(),
                value,
            })
        };
        if o.min_points < 7 {
            // A cone has 6 parameters: at least one degree of freedom is needed for σ.
            return bad("min_points", o.min_points.to_string());
        }
        if !(o.edge_margin.is_finite() && o.edge_margin >= 0.0) {
            return bad("edge_margin", o.edge_margin.to_string());
        }
        if o.top.trim().is_empty() {
            return bad("top", o.top);
        }
        if o.bottom.trim().is_empty() || o.bottom == o.top {
            return bad("bottom", o.bottom);
        }
        Ok(o)
    }
}

/// The measured angle of one sidewall face.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaceAngle {
    /// Index of the face in the model.
    pub face: usize,
    /// 1-based number of the face within its feature's measured faces (model order).
    pub ordinal: usize,
    /// Nominal angle (deg): the feature's `draft` nominal, else the nominal geometry's.
    pub nominal_deg: f64,
    /// Angle of the nominal face itself, from the correspondences' normals (deg).
    pub geometric_nominal_deg: f64,
    /// Measured signed angle to the part axis (deg).
    pub angle_deg: f64,
    /// Statistical standard uncertainty from the fit (deg).
    pub u_fit_deg: f64,
    /// Type-B standard uncertainty from the surface uncertainty, `√2·u_s/h_face` (deg).
    pub u_surface_deg: f64,
    /// Standard uncertainty from the measured axis (deg).
    pub u_axis_deg: f64,
    /// Combined standard uncertainty (deg).
    pub uncertainty_deg: f64,
    /// Points used by the final fit.
    pub points: usize,
    /// Height spanned by those points along the axis (µm).
    pub height_um: f64,
    /// RMS residual of the fit (µm).
    pub rms_um: f64,
    /// The fit used.
    pub fit: WallFit,
    /// Horizontal part of the outward normal (for the axis uncertainty of a mean).
    #[serde(skip, default = "Vector3::zeros")]
    normal_horizontal: Vector3,
}

/// The sidewall angle of one feature: the mean over its measured faces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureAngle {
    /// Feature name.
    pub feature: String,
    /// Nominal angle (deg): the `draft` nominal, else the mean geometric nominal.
    pub nominal_deg: f64,
    /// Mean of the faces' angles (deg).
    pub mean_deg: f64,
    /// Combined standard uncertainty of the mean (deg).
    pub uncertainty_deg: f64,
    /// Random part `max(√Σu_fit²/N, s/√N)` (deg).
    pub u_random_deg: f64,
    /// Surface (type B) part, correlated between faces (deg).
    pub u_surface_deg: f64,
    /// Axis part (deg).
    pub u_axis_deg: f64,
    /// Standard deviation of the face angles (deg); 0 for one face.
    pub std_dev_deg: f64,
    /// Largest minus smallest face angle (deg).
    pub spread_deg: f64,
    /// The measured faces.
    pub faces: Vec<FaceAngle>,
}

/// A face that was not measured, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedFace {
    /// Index of the face in the model.
    pub face: usize,
    /// Its feature.
    pub feature: String,
    /// Points available.
    pub points: usize,
    /// Why (`too few points`, a fit error).
    pub reason: String,
}

/// Everything the analysis measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SidewallMeasurement {
    /// Nominal part axis (unit).
    pub nominal_axis: Vector3,
    /// Measured part axis (unit).
    pub axis: Vector3,
    /// Per-component standard uncertainty of the measured axis (rad).
    pub axis_sigma_rad: f64,
    /// Angle between the top's normal and the negated bottom's normal (deg): the wedge of
    /// the part.
    pub datum_wedge_deg: f64,
    /// Points used by the top and bottom datum fits.
    pub datum_points: [usize; 2],
    /// The features, in report order.
    pub features: Vec<FeatureAngle>,
    /// Faces not measured.
    pub skipped: Vec<SkippedFace>,
    /// Sidewall faces of draft features on surfaces other than planes, cylinders and cones.
    pub unsupported_faces: usize,
    /// The surface uncertainty `u_s` used (µm).
    pub surface_uncertainty_um: f64,
}

/// How a nominal face qualifies as a sidewall.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WallKind {
    Plane,
    Revolved,
}

fn wall_kind(surface: &SurfaceGeometry, a0: &Vector3) -> Option<WallKind> {
    let (s, c) = SIDEWALL_TOLERANCE_DEG.to_radians().sin_cos();
    match surface {
        SurfaceGeometry::Plane(p) => (p.normal().dot(a0).abs() < s).then_some(WallKind::Plane),
        SurfaceGeometry::Cylinder(cy) => {
            (cy.placement.axis.dot(a0).abs() > c).then_some(WallKind::Revolved)
        }
        SurfaceGeometry::Cone(co) => {
            (co.placement.axis.dot(a0).abs() > c).then_some(WallKind::Revolved)
        }
        _ => None,
    }
}

/// Mean outward normal of the planar faces of feature `id`.
fn nominal_datum_normal(
    ctx: &AnalysisContext,
    id: FeatureId,
    name: &str,
) -> Result<Vector3, AnalysisError> {
    let mut sum = Vector3::zeros();
    for f in ctx.model.faces_of_feature(id) {
        let face = &ctx.model.faces[f];
        if let SurfaceGeometry::Plane(p) = &face.surface {
            sum += if face.reversed {
                -p.normal()
            } else {
                p.normal()
            };
        }
    }
    if sum.norm() < 1e-9 {
        return Err(AnalysisError::Failed(format!(
            "datum feature '{name}' has no planar face"
        )));
    }
    Ok(sum.normalize())
}

fn deg(x: f64) -> f64 {
    x.to_degrees()
}

/// Measures every sidewall face and averages per feature (see the crate docs for the
/// method and the uncertainty rules).
///
/// Errors: [`AnalysisError::MissingFeature`] when the model lacks a datum feature,
/// [`AnalysisError::TooFewPoints`] when a datum has fewer than `min_points` points,
/// [`AnalysisError::InvalidContext`] for inconsistent input, [`AnalysisError::Failed`]
/// when the model's datums define no axis.
///
/// # Example
/// ```
/// use mesometry_cad::{liga_gear, GearParams};
/// use mesometry_core::analysis::AnalysisContext;
/// use mesometry_core::deviation::point_deviations;
/// use mesometry_core::index::ModelIndex;
/// use mesometry_core::sample::{sample_surface, SampleOptions};
/// use mesometry_plugin_sidewall::{measure_sidewalls, SidewallOptions};
///
/// // An as-built gear whose bore walls are drafted 0.4°, scanned exactly (no noise) and
/// // compared with the nominal (undrafted) gear.
/// let nominal = liga_gear(&GearParams::default()).unwrap();
/// let built = liga_gear(&GearParams { inner_hub_draft_deg: 0.4, ..Default::default() }).unwrap();
/// let scan = sample_surface(&built, &SampleOptions { spacing: 4.0, face_ids: false }).unwrap();
/// let corr = point_deviations(&scan.points, &ModelIndex::new(&nominal).unwrap(), 30.0);
/// let inliers = vec![true; scan.points.len()];
/// let options = Default::default();
/// let ctx = AnalysisContext {
///     model: &nominal, points: &scan.points, normals: None, correspondences: &corr,
///     inliers: &inliers, scan_to_model: nalgebra::Isometry3::identity(), volume: None,
///     options: &options, surface_uncertainty_um: 0.0,
/// };
/// let m = measure_sidewalls(&ctx, &SidewallOptions::default()).unwrap();
/// let hub = m.features.iter().find(|f| f.feature == "inner hub").unwrap();
/// assert_eq!(hub.faces.len(), 2);
/// assert!((hub.mean_deg - 0.4).abs() < 1e-3, "{}", hub.mean_deg);
/// let ring = m.features.iter().find(|f| f.feature == "web ring").unwrap();
/// assert!(ring.mean_deg.abs() < 1e-3);
/// ```
pub fn measure_sidewalls(
    ctx: &AnalysisContext,
    opts: &SidewallOptions,
) -> Result<SidewallMeasurement, AnalysisError> {
    ctx.validate()?;
    let model = ctx.model;
    let top_id = model
        .feature_id(&opts.top)
        .ok_or_else(|| AnalysisError::MissingFeature(opts.top.clone()))?;
    let bottom_id = model
        .feature_id(&opts.bottom)
        .ok_or_else(|| AnalysisError::MissingFeature(opts.bottom.clone()))?;
    let n_top = nominal_datum_normal(ctx, top_id, &opts.top)?;
    let n_bottom = nominal_datum_normal(ctx, bottom_id, &opts.bottom)?;
    let a0 = n_top - n_bottom;
    if a0.norm() < 1e-6 {
        return Err(AnalysisError::Failed(format!(
            "datum features '{}' and '{}' face the same way: no part axis",
            opts.top, opts.bottom
        )));
    }
    let a0 = a0.normalize();

    // Which faces to measure.
    let draft_of = |id: Option<FeatureId>| {
        id.and_then(|i| model.feature(i))
            .and_then(|f| f.nominal("draft"))
    };
    let mut walls: Vec<(usize, WallKind)> = Vec::new();
    let mut unsupported = 0usize;
    for (i, face) in model.faces.iter().enumerate() {
        if face.feature == Some(top_id) || face.feature == Some(bottom_id) {
            continue;
        }
        if !(opts.all || draft_of(face.feature).is_some()) {
            continue;
        }
        match wall_kind(&face.surface, &a0) {
            Some(k) => walls.push((i, k)),
            None if matches!(face.surface, SurfaceGeometry::Nurbs(_)) => unsupported += 1,
            None => {}
        }
    }

    // Points per face, one pass (points_of_face per face would be O(faces × points)).
    let nf = model.faces.len();
    let mut role = vec![0u8; nf]; // 1 wall, 2 top, 3 bottom
    for &(i, _) in &walls {
        role[i] = 1;
    }
    for f in model.faces_of_feature(top_id) {
        role[f] = 2;
    }
    for f in model.faces_of_feature(bottom_id) {
        role[f] = 3;
    }
    let mut by_face: Vec<Vec<u32>> = vec![Vec::new(); nf];
    let (mut top_pts, mut bottom_pts) = (Vec::new(), Vec::new());
    for (i, c) in ctx.correspondences.iter().enumerate() {
        let Some(c) = c else { continue };
        if !ctx.inliers[i] || c.on_boundary {
            continue;
        }
        match role.get(c.face as usize).copied().unwrap_or(0) {
            1 => by_face[c.face as usize].push(i as u32),
            2 => top_pts.push(ctx.points[i]),
            3 => bottom_pts.push(ctx.points[i]),
            _ => {}
        }
    }

    // The part axis from the datum planes.
    let datum =
        |pts: &[Point3], name: &str, orient: &Vector3| -> Result<wall::DatumPlane, AnalysisError> {
            if pts.len() < opts.min_points {
                return Err(AnalysisError::TooFewPoints {
                    what: format!("datum plane '{name}'"),
                    got: pts.len(),
                    need: opts.min_points,
                });
            }
            Ok(wall::datum_plane(pts, orient)?)
        };
    let top = datum(&top_pts, &opts.top, &n_top)?;
    let bottom = datum(&bottom_pts, &opts.bottom, &n_bottom)?;
    let axis = top.normal - bottom.normal;
    if axis.norm() < 1e-6 {
        return Err(AnalysisError::Failed(
            "the fitted datum planes give no part axis".into(),
        ));
    }
    let axis = axis.normalize();
    let axis_sigma = 0.5 * top.tilt_sigma.hypot(bottom.tilt_sigma);
    let wedge = deg(top.normal.dot(&-bottom.normal).clamp(-1.0, 1.0).acos());

    // Every wall face, in parallel.
    let u_s = ctx.surface_uncertainty_um;
    if !(u_s.is_finite() && u_s >= 0.0) {
        return Err(AnalysisError::InvalidContext(format!(
            "surface uncertainty {u_s} µm is not a finite, non-negative value"
        )));
    }
    let results: Vec<Result<(usize, FaceAngle), SkippedFace>> = walls
        .par_iter()
        .map(|&(f, kind)| {
            let feature = model
                .feature_name_of_face(f)
                .unwrap_or("unlabelled")
                .to_owned();
            let idx = &by_face[f];
            let skip = |reason: String| SkippedFace {
                face: f,
                feature: feature.clone(),
                points: idx.len(),
                reason,
            };
            if idx.len() < opts.min_points {
                return Err(skip("too few points".into()));
            }
            let normal_of = |i: u32| {
                ctx.correspondences[i as usize]
                    .map(|c| c.normal)
                    .unwrap_or_default()
            };
            let nominal = idx
                .iter()
                .map(|&i| wall::wall_angle(&normal_of(i), &a0))
                .sum::<f64>()
                / idx.len() as f64;
            // Evaluation zone, on the nominal face: foot points at least the margin above
            // the face's lowest and below its highest foot point (where the bottom and top
            // faces' points end up), and at least the margin from the trim boundary — by
            // at most a quarter of the largest boundary distance, so that 2 µm wide
            // gear-flank facets keep most of their points.
            let face = &model.faces[f];
            let corr_of = |i: u32| {
                ctx.correspondences[i as usize].expect("grouped points have correspondences")
            };
            let edge: Vec<(f64, f64)> = idx
                .iter()
                .map(|&i| {
                    let c = corr_of(i);
                    let b = face.trim.nearest_boundary(c.uv, face.surface.u_period());
                    let d = if b.iter().all(|x| x.is_finite()) {
                        (face.surface.point_at(b[0], b[1]) - c.foot_point).norm()
                    } else {
                        f64::INFINITY
                    };
                    (d, c.foot_point.coords.dot(&a0))
                })
                .collect();
            let d_max = edge
                .iter()
                .map(|e| e.0)
                .filter(|d| d.is_finite())
                .fold(0.0, f64::max);
            let m_lateral = opts.edge_margin.min(0.25 * d_max);
            let (h_lo, h_hi) = edge
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), e| {
                    (l.min(e.1), h.max(e.1))
                });
            let m_height = if h_hi - h_lo > 4.0 * opts.edge_margin {
                opts.edge_margin
            } else {
                0.25 * (h_hi - h_lo)
            };
            let (pts, normals): (Vec<Point3>, Vec<Vector3>) = idx
                .iter()
                .zip(&edge)
                .filter(|(_, &(d, h))| {
                    d >= m_lateral && h >= h_lo + m_height && h <= h_hi - m_height
                })
                .map(|(&i, _)| (ctx.points[i as usize], normal_of(i)))
                .unzip();
            if pts.len() < opts.min_points {
                return Err(skip("too few points inside the evaluation margin".into()));
            }
            let est = match kind {
                WallKind::Plane => {
                    let orient = normals.iter().sum::<Vector3>();
                    wall::plane_wall(&pts, &orient, &axis, opts.min_points)
                }
                WallKind::Revolved => {
                    let seed = match &model.faces[f].surface {
                        SurfaceGeometry::Cylinder(c) => Some(wall::ConeSeed {
                            point: c.placement.origin,
                            direction: c.placement.axis,
                            radius: c.radius,
                            half_angle: 0.0,
                        }),
                        SurfaceGeometry::Cone(c) => Some(wall::ConeSeed {
                            point: c.placement.origin,
                            direction: c.placement.axis,
                            radius: c.radius,
                            half_angle: c.half_angle,
                        }),
                        _ => None,
                    };
                    wall::revolved_wall(&pts, &normals, seed.as_ref(), &axis, opts.min_points)
                }
            }
            .map_err(|e| skip(format!("fit failed: {e}")))?;
            if !(est.angle.is_finite() && est.u_fit.is_finite()) {
                return Err(skip("fit gave a non-finite angle".into()));
            }
            let nh = est.normal_out - axis * est.normal_out.dot(&axis);
            let u_b = if est.height > 0.0 {
                std::f64::consts::SQRT_2 * u_s / est.height
            } else {
                0.0
            };
            let u_axis = nh.norm() * axis_sigma;
            let nominal_deg = draft_of(model.faces[f].feature).unwrap_or(deg(nominal));
            Ok((
                f,
                FaceAngle {
                    face: f,
                    ordinal: 0,
                    nominal_deg,
                    geometric_nominal_deg: deg(nominal),
                    angle_deg: deg(est.angle),
                    u_fit_deg: deg(est.u_fit),
                    u_surface_deg: deg(u_b),
                    u_axis_deg: deg(u_axis),
                    uncertainty_deg: deg((est.u_fit.powi(2) + u_b.powi(2) + u_axis.powi(2)).sqrt()),
                    points: est.n_used,
                    height_um: est.height,
                    rms_um: est.rms,
                    fit: est.fit,
                    normal_horizontal: nh,
                },
            ))
        })
        .collect();

    let mut skipped = Vec::new();
    let mut per_feature: Vec<(Option<FeatureId>, Vec<FaceAngle>)> = Vec::new();
    for r in results {
        match r {
            Ok((f, fa)) => {
                let id = model.faces[f].feature;
                match per_feature.iter_mut().find(|(k, _)| *k == id) {
                    Some((_, v)) => v.push(fa),
                    None => per_feature.push((id, vec![fa])),
                }
            }
            Err(s) => skipped.push(s),
        }
    }
    let rank = |id: &Option<FeatureId>| {
        let name = id
            .and_then(|i| model.feature(i))
            .map(|f| f.name.as_str())
            .unwrap_or("");
        let t = TABLE4_ORDER
            .iter()
            .position(|n| *n == name)
            .unwrap_or(TABLE4_ORDER.len());
        (t, id.map_or(u32::MAX, |i| i.0))
    };
    per_feature.sort_by_key(|(id, _)| rank(id));
    let features = per_feature
        .into_iter()
        .map(|(id, mut faces)| {
            faces.sort_by_key(|f| f.face);
            for (k, f) in faces.iter_mut().enumerate() {
                f.ordinal = k + 1;
            }
            let name = id
                .and_then(|i| model.feature(i))
                .map(|f| f.name.clone())
                .unwrap_or_else(|| "unlabelled".into());
            aggregate(name, draft_of(id), faces, axis_sigma)
        })
        .collect();
    Ok(SidewallMeasurement {
        nominal_axis: a0,
        axis,
        axis_sigma_rad: axis_sigma,
        datum_wedge_deg: wedge,
        datum_points: [top.n_used, bottom.n_used],
        features,
        skipped,
        unsupported_faces: unsupported,
        surface_uncertainty_um: u_s,
    })
}

/// The feature mean and its uncertainty (rules in the crate docs).
fn aggregate(
    feature: String,
    draft: Option<f64>,
    faces: Vec<FaceAngle>,
    axis_sigma: f64,
) -> FeatureAngle {
    let n = faces.len() as f64;
    let mean = faces.iter().map(|f| f.angle_deg).sum::<f64>() / n;
    let std_dev = if faces.len() > 1 {
        (faces
            .iter()
            .map(|f| (f.angle_deg - mean).powi(2))
            .sum::<f64>()
            / (n - 1.0))
            .sqrt()
    } else {
        0.0
    };
    let u_fit = faces
        .iter()
        .map(|f| f.u_fit_deg.powi(2))
        .sum::<f64>()
        .sqrt()
        / n;
    let u_random = u_fit.max(std_dev / n.sqrt());
    let u_surface = faces.iter().map(|f| f.u_surface_deg).sum::<f64>() / n;
    let nh = faces.iter().map(|f| f.normal_horizontal).sum::<Vector3>() / n;
    let u_axis = deg(nh.norm() * axis_sigma);
    let (lo, hi) = faces
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), f| {
            (l.min(f.angle_deg), h.max(f.angle_deg))
        });
    let nominal =
        draft.unwrap_or_else(|| faces.iter().map(|f| f.geometric_nominal_deg).sum::<f64>() / n);
    FeatureAngle {
        feature,
        nominal_deg: nominal,
        mean_deg: mean,
        uncertainty_deg: (u_random.powi(2) + u_surface.powi(2) + u_axis.powi(2)).sqrt(),
        u_random_deg: u_random,
        u_surface_deg: u_surface,
        u_axis_deg: u_axis,
        std_dev_deg: std_dev,
        spread_deg: hi - lo,
        faces,
    }
}

/// The report section of a measurement: one row per feature (`<feature> sidewall angle`,
/// deg, nominal = draft, measured = mean of the faces), then one row per face
/// (`<feature> face <k> sidewall angle`) for features with at most
/// `opts.max_listed_faces` measured faces; notes on method, counts, spreads and skipped
/// faces; a dot plot of the face angles.
pub fn sidewall_section(m: &SidewallMeasurement, opts: &SidewallOptions) -> ReportSection {
    let mut s = ReportSection::new(SECTION_TITLE, "sidewall");
    for f in &m.features {
        s.rows.push(ReportRow::against_nominal(
            format!("{} sidewall angle", f.feature),
            f.nominal_deg,
            f.mean_deg,
            Some(f.uncertainty_deg),
            "deg",
        ));
    }
    for f in m
        .features
        .iter()
        .filter(|f| f.faces.len() <= opts.max_listed_faces)
    {
        for fa in &f.faces {
            s.rows.push(ReportRow::against_nominal(
                format!("{} face {} sidewall angle", f.feature, fa.ordinal),
                fa.nominal_deg,
                fa.angle_deg,
                Some(fa.uncertainty_deg),
                "deg",
            ));
        }
    }
    s.notes.push(
        "Signed angle of each sidewall face to the part axis (mean of the fitted top normal and the negated \
         bottom normal), positive = the wall tilts away from the material going up; feature value = mean of \
         its faces' angles (Chinn et al. 2004, Table 4). Planes: plane fit; cylinders/cones: cone fit \
         started from the nominal surface (library cone, then cylinder fit when that fails), wall normal at \
         the points' centroid; 3.5σ residual trimming; points within the edge margin of a face left out."
            .into(),
    );
    s.notes.push(format!(
        "Uncertainty (1σ): per face √(u_fit² + u_B² + u_axis²), u_fit the fit covariance of the wall angle, \
         u_B = √2·u_s/h_face (u_s = {:.3} µm surface uncertainty, h_face the face's point height), u_axis from \
         the datum normals; per feature √(max(√Σu_fit²/N, s/√N)² + mean(u_B)² + u_axis²).",
        m.surface_uncertainty_um
    ));
    s.notes.push(format!(
        "Part axis tilted {:.4}° from the nominal axis (σ {:.2e}° per component); top/bottom wedge {:.4}°; datum \
         points top {} / bottom {}.",
        deg(m.axis.dot(&m.nominal_axis).clamp(-1.0, 1.0).acos()),
        deg(m.axis_sigma_rad),
        m.datum_wedge_deg,
        m.datum_points[0],
        m.datum_points[1]
    ));
    for f in &m.features {
        let cyl = f
            .faces
            .iter()
            .filter(|x| x.fit == WallFit::Cylinder)
            .count();
        let mut line = format!(
            "{}: {} faces, mean {:.4}° (nominal {:.4}°), std dev {:.4}°, spread (max − min) {:.4}°, u = {:.4}° \
             (random {:.4}°, surface {:.4}°, axis {:.4}°)",
            f.feature,
            f.faces.len(),
            f.mean_deg,
            f.nominal_deg,
            f.std_dev_deg,
            f.spread_deg,
            f.uncertainty_deg,
            f.u_random_deg,
            f.u_surface_deg,
            f.u_axis_deg
        );
        if cyl > 0 {
            line.push_str(&format!("; {cyl} faces by cylinder fit (cone fit failed)"));
        }
        if f.faces.len() <= opts.max_listed_faces {
            let ids: Vec<String> = f
                .faces
                .iter()
                .map(|x| format!("{}→{}", x.ordinal, x.face))
                .collect();
            line.push_str(&format!("; face number → model face: {}", ids.join(", ")));
        }
        let inconsistent = f
            .faces
            .iter()
            .filter(|x| (x.geometric_nominal_deg - x.nominal_deg).abs() > 1e-6)
            .count();
        if inconsistent > 0 {
            line.push_str(&format!(
                "; {inconsistent} faces' nominal geometry differs from the draft nominal (deviations are against \
                 the draft nominal)"
            ));
        }
        s.notes.push(line + ".");
    }
    if !m.skipped.is_empty() {
        let few = m
            .skipped
            .iter()
            .filter(|x| x.reason.starts_with("too few"))
            .count();
        let mut line = format!(
            "{} sidewall faces not measured: {few} with fewer than {} points",
            m.skipped.len(),
            opts.min_points
        );
        let failed: Vec<String> = m
            .skipped
            .iter()
            .filter(|x| !x.reason.starts_with("too few"))
            .take(5)
            .map(|x| format!("face {} ({}): {}", x.face, x.feature, x.reason))
            .collect();
        if !failed.is_empty() {
            line.push_str(&format!("; {}", failed.join("; ")));
        }
        s.notes.push(line + ".");
    }
    if m.unsupported_faces > 0 {
        s.notes.push(format!(
            "{} sidewall faces on NURBS surfaces not measured (planes, cylinders and cones only).",
            m.unsupported_faces
        ));
    }
    if let Some(fig) = figure::face_angle_plot(m) {
        s.figures.push(fig);
    }
    s
}

/// The `sidewall` analysis (registered name `sidewall`).
#[derive(Debug, Clone, Copy, Default)]
pub struct SidewallAnalysis;

impl FeatureAnalysis for SidewallAnalysis {
    fn name(&self) -> &str {
        "sidewall"
    }
    fn description(&self) -> &str {
        "Sidewall angle of every face to the part axis, averaged per feature (Table 4)"
    }
    fn analyze(&self, ctx: &AnalysisContext) -> Result<ReportSection, AnalysisError> {
        let opts = SidewallOptions::from_context(ctx)?;
        let m = measure_sidewalls(ctx, &opts)?;
        Ok(sidewall_section(&m, &opts))
    }
}
