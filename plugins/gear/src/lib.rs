//! The `gear` analysis: the dimensions of the paper's Table 3 (Chinn et al. 2004) — hub,
//! web circle, addendum and root radii, gear thickness — and the gear quantities the paper
//! names as the next step: tooth thickness at the pitch circle, single and cumulative
//! pitch deviations (ISO 1328-1) and radial runout (ISO 1328-2 style), measured on a
//! registered scan of a LIGA gear against its labelled CAD model.
//!
//! # Frame
//! * **Part axis**: the mean of the outward normals of least-squares planes fitted to the
//!   points of features "top" and "bottom" (`n_top − n_bottom`, normalised).
//! * **Centre line**: through the axis point of the inner hub fit, along the part axis (the
//!   model's own axis — the centroid of its "gear profile" tessellation about the nominal
//!   top normal — when the model has no "inner hub").
//! * **Gear thickness**: the distance between the two fitted planes along the part axis,
//!   where the centre line meets them. **Mid-height**: midway between those two points;
//!   the part centre is there.
//! * Angles: counter-clockwise about the part axis from the model's +x projected ⟂ it.
//!
//! # Radii of drafted walls
//! LIGA walls are drafted (0.1–0.4° in the paper's Table 4): cones, not cylinders. Each
//! radius is therefore reported **at mid-height**: a least-squares cone (`fit_cone`) is
//! fitted to the feature's inlier points (`points of the feature's faces`, foot points
//! inside the face) and its radius evaluated in the plane ⟂ the part axis through the
//! centre. When the cone fit fails or is ill-conditioned (half-angle beyond 5° or its
//! uncertainty beyond 0.5°) a cylinder (`fit_cylinder`) is used and a note says so. A
//! wall's radius at height z above the bottom is `r(0) + s·z·tan(draft)`, with s = +1
//! where the material lies inside the wall (outer hub, tooth tips, roots) and s = −1
//! where it lies outside (bore, web ring): a positive draft tilts the wall away from the
//! material going up.
//!
//! # Which points (and why not simply all points of a feature)
//! The host assigns every scan point to its nearest *nominal* face. Where two nominal faces
//! compete — within |deviation| of an edge — the noise decides which one a point goes
//! to, so the points a feature keeps there are biased (a bore 1 µm oversize loses, near
//! the top edge, exactly the points whose noise pushes them outward). Every selection is
//! therefore made by a quantity the noise along the normal does not move, with a margin
//! ([`options::EDGE_MARGIN_UM`], default 5 µm, which must exceed the walls' deviations):
//! * top / bottom planes: the points assigned to them whose lateral position lies more
//!   than the margin from the face's edges (a part thicker than drawn also puts the upper
//!   ends of all its walls onto the nominal top, just inside its edges);
//! * walls (hubs, web ring, keyway flats) and flanks: the inlier points assigned to the
//!   feature's faces (foot point inside the face) lying more than the margin below the
//!   fitted and the nominal top and above both bottoms, with their foot point more than
//!   the margin from the face's joints with its neighbours; flank points near the pitch
//!   circle are chosen by the radius of their foot point;
//! * tooth tips and roots: by position — points of the toothed outline ("gear profile"
//!   and "addendum circle" faces) within a central window of half the nominal tip
//!   half-width about each tooth's measured centre line (and outside the pitch circle),
//!   or of half the root half-gap about each tooth space's centre (inside the pitch
//!   circle). Within these windows the tip (root) is the only surface of the outline, so
//!   the radial limit can lie far (here ≥ 5 µm) from it and the noise never decides. A tip
//!   smaller than drawn has its corners assigned to the flanks, which a per-face
//!   selection would get wrong.
//!
//! All fits are refitted once more without residuals beyond 5 robust σ (1.4826·MAD) of
//! their median, should there be any (burrs, particles the registration kept).
//!
//! # Rows and their uncertainties (1σ)
//! `u_s` is [`AnalysisContext::surface_uncertainty_um`], the surface-position
//! uncertainty common to all points of a surface (not reduced by averaging):
//! * radii (cone/cylinder fits): `√(u_fit² + u_s²)`, `u_fit` from the fit's covariance at
//!   mid-height (`u(R₀)² + (s·u(ψ)/cos²ψ)²`);
//! * **addendum circle radius (ten diameters, three sections)** — the paper's manual
//!   method: in three sections at ¼, ½ and ¾ of the thickness, the centroids of each
//!   tip's points within ± half-width of the section (projected ⟂ the axis) give ten
//!   tip-to-opposite-tip distances (pairs spread over the half-turn); radius = mean/2,
//!   `u = √((s_D/√n / 2)² + u_s²)` from the scatter s_D of the n diameters. For an odd
//!   tooth count there is no opposite tip: each "diameter" is then the sum of the radii
//!   (from the part axis) of tip k and tip k + (z−1)/2;
//! * **gear thickness**: `√(u_top² + u_bottom² + 2u_s²)`, each plane's height uncertainty
//!   at the centre line being its offset σ plus its tilt σ times the lateral distance of
//!   its centroid;
//! * **tooth thickness at pitch circle** (arc length `r_p·(θ_left − θ_right)`, mean over
//!   the teeth): `u_stat = r_p·√(Σ σ_θ²)/N` over the 2N flank positions, and
//!   `√(u_stat² + 2·(u_s/cos α)²)`: a normal offset ε of a flank moves its crossing with
//!   the pitch circle by ε/cos α along the circle (α the pressure angle), two flanks,
//!   and the offset is common to all teeth so averaging does not reduce it;
//! * **pitch quantities** (f_pt, F_p, F_r): from the flank positions' σ, each
//!   `√(σ_stat² + (u_s/(r_p cos α))²)` (rad): an offset common to *all* flanks would
//!   cancel in same-side pitches, but the edge bias of a volume scan depends on a
//!   surface's orientation to the voxel grid, so each flank has its own; f_pt:
//!   `r_p·√(σ_k² + σ_{k−1}²)`, F_p and F_r:
//!   `√(σ_max² + σ_min²)` of the two extreme positions. F_p and F_r are extremes (max −
//!   min) of noisy values: on a perfect gear they are not 0 but a few σ.
//!
//! # Pitch and runout (ISO 1328)
//! The flank positions θ are measured on the pitch circle at mid-height (module
//! [`flanks`]); teeth are numbered **counter-clockwise from the tooth whose centre line is
//! nearest the +x axis** (tooth 0), the convention of `GearParams::shifted_tooth` in
//! mesometry-cad.
//! * single pitch deviation of tooth k on one side: `f_pt,k = r_p·(θ_k − θ_{k−1}) − 2πr_p/z`
//!   (the pitch from tooth k−1 to tooth k, counter-clockwise); the row is the largest
//!   |f_pt| over all teeth and both sides, with its sign;
//! * cumulative: `F_p,k = Σ_{j≤k} f_pt,j`, equivalently the positional deviation
//!   `r_p·(θ_k − θ_0 − kτ)`; `F_p = max − min` per side, the larger side reported;
//! * worst tooth: of the two teeth bounding the worst pitch, the one whose positional
//!   deviation (about the mean of the side) is larger in magnitude — a single displaced
//!   tooth changes both its adjacent pitches (by +e and −e), and it is the tooth itself
//!   that stands out;
//! * radial runout: a ball resting in tooth space k (between the left flank of tooth k and
//!   the right flank of tooth k+1) touches both flanks; its size is chosen so that on the
//!   nominal gear it touches them on the pitch circle. The normal of an involute flank at
//!   any point is the "string" tangent to the base circle (r_b), so the normal through the
//!   contact point passes through the ball centre C (radius R_C) and makes the angle
//!   α_C = acos(r_b/R_C) with the tangential direction *at C*: n_L = cos α_C·e_θ +
//!   sin α_C·e_r, n_R = −cos α_C·e_θ + sin α_C·e_r (pointing into the space, at C). A
//!   rotation of an involute flank by Δθ moves it along its normal by r_b·Δθ exactly, and
//!   moves its crossing with every circle — the pitch circle included — by the same Δθ.
//!   With the left flank turned by Δθ_L (into the space) and the right by Δθ_R (away from
//!   it) the flanks move away from the ball by ε_L = −r_b·Δθ_L and ε_R = r_b·Δθ_R; keeping
//!   the ball's distance to both (n_L·ΔC = −ε_L, n_R·ΔC = −ε_R) gives the radial
//!   displacement `ΔR = −(ε_L + ε_R)/(2 sin α_C) = −r_b·Δη/(2 sin α_C)`, η = θ_R,k+1 − θ_L,k
//!   the angular space width on the pitch circle. The nominal ball centre follows from the
//!   string geometry: L_C = √(R_C² − r_b²) = r_b·tan(τ/2 − ψ_b + tan α_p), with
//!   ψ_b = s/(2r_p) + inv α_p the half tooth angle at the base circle (the string of the
//!   right flank of tooth k+1 through the pitch point must reach the space's bisector), so
//!   sin α_C = L_C/R_C. To first order `R_k = const − r_b·(η_k − η̄)/(2 sin α_C)`
//!   (used for the uncertainty); the value itself is the exact solution for rigidly
//!   turned involute flanks — a point at distance L along a string lies L − r_b·t from
//!   the involute of roll angle t on it, so the ball centre obeys
//!   `L − r_b·atan(L/r_b) = ρ + r_b·(ψ_b − τ/2 − (η_k − η_nom)/2)`, ρ = L_C − r_b·tan α_p
//!   the ball radius, R_k = √(L² + r_b²) — which removes the linearisation's 0.4 % error
//!   for a 3 µm tooth shift. `F_r = max R_k − min R_k`.
//!
//! Per-tooth pitch deviations are drawn in a figure (SVG bar chart) of the section.
//!
//! # Example
//! ```
//! use mesometry_cad::gear::{liga_gear, GearParams};
//! use mesometry_core::analysis::{AnalysisContext, FeatureAnalysis};
//! use mesometry_core::deviation::point_deviations;
//! use mesometry_core::index::ModelIndex;
//! use mesometry_core::sample::{sample_surface, SampleOptions};
//! use mesometry_plugin_gear::{rows, GearAnalysis};
//! use std::collections::BTreeMap;
//!
//! let nominal = liga_gear(&GearParams::default()).unwrap();
//! // An as-built gear: bore 101 µm, 161 µm thick.
//! let built = liga_gear(&GearParams { bore_radius: 101.0, thickness: 161.0, ..Default::default() }).unwrap();
//! let scan = sample_surface(&built, &SampleOptions { spacing: 3.0, face_ids: false }).unwrap();
//! let index = ModelIndex::new(&nominal).unwrap();
//! let corr = point_deviations(&scan.points, &index, 30.0);
//! let inliers = vec![true; scan.points.len()];
//! let options = BTreeMap::new();
//! let ctx = AnalysisContext {
//!     model: &nominal, points: &scan.points, normals: None, correspondences: &corr,
//!     inliers: &inliers, scan_to_model: nalgebra::Isometry3::identity(), volume: None,
//!     options: &options, surface_uncertainty_um: 0.0,
//! };
//! let section = GearAnalysis.analyze(&ctx).unwrap();
//! let bore = section.row(rows::INNER_HUB_RADIUS).unwrap();
//! assert!((bore.measured.unwrap() - 101.0).abs() < 0.01);
//! let t = section.row(rows::GEAR_THICKNESS).unwrap();
//! assert!((t.deviation.unwrap() - 11.0).abs() < 0.01);
//! ```
#![warn(missing_docs)]

mod edges;
pub mod flanks;
mod frame;
mod svg;

pub use flanks::{FlankPosition, Side};
pub use frame::{PartFrame, WallFit, WallRadius};

use flanks::{
    face_centroids, measure_flank, nominal_crossing, nominal_teeth, wrap, GearNominals,
    NominalFrame,
};
use frame::{fit_planes, fit_wall, part_frame, robust_fit, FittedWall, REJECT_SIGMAS};
use mesometry_core::analysis::{
    AnalysisContext, AnalysisError, FeatureAnalysis, Figure, ReportRow, ReportSection,
};
use mesometry_core::fit::{fit_plane, PlaneFit};
use mesometry_core::{Model, Point3, Vector3};

/// The names of the rows of the section (the demo attaches injected truths by name).
pub mod rows {
    /// Inner hub (bore) radius at mid-height (µm).
    pub const INNER_HUB_RADIUS: &str = "inner hub radius";
    /// Outer hub radius at mid-height (µm).
    pub const OUTER_HUB_RADIUS: &str = "outer hub radius";
    /// Web circle (feature "web ring") radius at mid-height (µm).
    pub const WEB_CIRCLE_RADIUS: &str = "web circle radius";
    /// Addendum circle radius from a cone/cylinder fit of all tooth-tip points (µm).
    pub const ADDENDUM_CIRCLE_RADIUS: &str = "addendum circle radius";
    /// Addendum circle radius by the paper's manual method (µm).
    pub const ADDENDUM_CIRCLE_RADIUS_DIAMETERS: &str =
        "addendum circle radius (ten diameters, three sections)";
    /// Root circle radius from the root faces of "gear profile" (µm).
    pub const ROOT_CIRCLE_RADIUS: &str = "root circle radius";
    /// Distance of the keyway flats from the axis at mid-height, mean of the flats (µm).
    pub const KEYWAY_FLAT_DISTANCE: &str = "keyway flat distance";
    /// Gear thickness at the part centre (µm).
    pub const GEAR_THICKNESS: &str = "gear thickness";
    /// Mean tooth thickness (arc) at the pitch circle (µm).
    pub const TOOTH_THICKNESS: &str = "tooth thickness at pitch circle";
    /// Largest single pitch deviation, signed (µm).
    pub const SINGLE_PITCH_DEVIATION: &str = "single pitch deviation fpt";
    /// Total cumulative pitch deviation (µm).
    pub const CUMULATIVE_PITCH_DEVIATION: &str = "cumulative pitch deviation Fp";
    /// Radial runout (µm).
    pub const RADIAL_RUNOUT: &str = "radial runout Fr";
    /// Number of the tooth with the largest single pitch deviation (count).
    pub const WORST_PITCH_TOOTH: &str = "worst pitch deviation tooth";
}

/// Options (`--plugin-option gear.KEY=VALUE`).
pub mod options {
    /// Half-width (µm) of the radial band about the pitch circle whose points give a
    /// flank's position (default 2).
    pub const PITCH_BAND_UM: &str = "pitch_band_um";
    /// Half-height (µm) of the slab of a cross-section of the ten-diameter method
    /// (default 2.5).
    pub const SECTION_HALF_WIDTH_UM: &str = "section_half_width_um";
    /// Lateral margin (µm) about the edges of the top and bottom faces inside which points
    /// are left out of the plane fits (default 5; must exceed the walls' lateral
    /// deviations).
    pub const EDGE_MARGIN_UM: &str = "edge_margin_um";
}

/// The `gear` analysis: Table 3 dimensions, tooth thickness, pitch and runout.
#[derive(Debug, Clone, Copy, Default)]
pub struct GearAnalysis;

/// A measured value with its uncertainties (µm unless stated).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Measured {
    /// The value.
    pub value: f64,
    /// Statistical (type A) standard uncertainty from the fit or the scatter.
    pub u_fit: f64,
    /// Combined standard uncertainty (with the surface uncertainty where it applies).
    pub uncertainty: f64,
}

/// A wall radius with its nominal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadiusRow {
    /// Nominal radius.
    pub nominal: f64,
    /// The measurement.
    pub measured: WallRadius,
}

/// The positions of one tooth's flanks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToothFlanks {
    /// Nominal centre angle (rad, counter-clockwise from +x).
    pub centre_angle: f64,
    /// Flank positions indexed by [`Side::index`] (`None` when too few points).
    pub flanks: [Option<FlankPosition>; 2],
}

/// A per-tooth deviation with its standard uncertainty (µm).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ToothValue {
    /// Value (µm).
    pub value: f64,
    /// Standard uncertainty (µm).
    pub sigma: f64,
}

/// The worst single pitch deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorstPitch {
    /// f_pt (µm, signed) and its uncertainty.
    pub fpt: ToothValue,
    /// Flank side it was found on.
    pub side: Side,
    /// The pitch runs from tooth `pitch_end − 1` to tooth `pitch_end`.
    pub pitch_end: usize,
    /// The tooth held responsible (see the crate docs).
    pub tooth: usize,
}

/// Everything the analysis measures, before it is written as a report section.
#[derive(Debug, Clone, PartialEq)]
pub struct GearMeasurement {
    /// The part frame.
    pub frame: PartFrame,
    /// Nominal and measured thickness.
    pub thickness: (f64, Measured),
    /// Inner hub radius (`None` when the model has no such feature or it has too few points).
    pub inner_hub: Option<RadiusRow>,
    /// Outer hub radius.
    pub outer_hub: Option<RadiusRow>,
    /// Web circle radius.
    pub web_ring: Option<RadiusRow>,
    /// Addendum radius from the fit of all tip points.
    pub addendum: Option<RadiusRow>,
    /// Addendum radius by ten diameters in three sections, with the diameters (µm).
    pub addendum_diameters: Option<(f64, Measured, Vec<f64>)>,
    /// Root radius.
    pub root: Option<RadiusRow>,
    /// Keyway flat distance (nominal, mean measured).
    pub keyway: Option<(f64, Measured)>,
    /// Nominal pitch radius (µm).
    pub pitch_radius: f64,
    /// Nominal pressure angle (rad).
    pub pressure_angle: f64,
    /// Per tooth, numbered from the tooth nearest +x counter-clockwise.
    pub teeth: Vec<ToothFlanks>,
    /// Nominal and mean measured tooth thickness at the pitch circle (arc, µm).
    pub tooth_thickness: Option<(f64, Measured)>,
    /// Single pitch deviations `[side][k]` (pitch from tooth k−1 to k).
    pub single_pitch: [Vec<Option<ToothValue>>; 2],
    /// Positional (cumulative) deviations `[side][k]`, about the mean of the side.
    pub positional: [Vec<Option<ToothValue>>; 2],
    /// The worst single pitch deviation.
    pub worst_pitch: Option<WorstPitch>,
    /// F_p (the larger of the two sides) and the side.
    pub cumulative: Option<(Measured, Side)>,
    /// Radial ball positions of each tooth space k (after tooth k), about their mean (µm).
    pub ball_positions: Vec<Option<ToothValue>>,
    /// Radial runout F_r.
    pub runout: Option<Measured>,
    /// Pressure angle of the involute at the nominal ball centre (rad).
    pub ball_pressure_angle: f64,
    /// Remarks (fallbacks, missing data).
    pub notes: Vec<String>,
}

fn positive_option(ctx: &AnalysisContext, key: &str, default: f64) -> Result<f64, AnalysisError> {
    match ctx.option::<f64>(key)? {
        None => Ok(default),
        Some(v) if v.is_finite() && v > 0.0 => Ok(v),
        Some(v) => Err(AnalysisError::InvalidOption {
            key: key.into(),
            value: v.to_string(),
        }),
    }
}

/// Inlier points assigned inside each face, by face (one pass over the scan).
fn points_by_face(ctx: &AnalysisContext) -> Vec<Vec<u32>> {
    let mut by_face = vec![Vec::new(); ctx.model.faces.len()];
    for (i, c) in ctx.correspondences.iter().enumerate() {
        if let Some(c) = c {
            if ctx.inliers[i] && !c.on_boundary {
                if let Some(v) = by_face.get_mut(c.face as usize) {
                    v.push(i as u32);
                }
            }
        }
    }
    by_face
}

fn faces_named(model: &Model, name: &str) -> Option<Vec<usize>> {
    model
        .feature_id(name)
        .map(|id| model.faces_of_feature(id).collect())
}

fn gather(ctx: &AnalysisContext, by_face: &[Vec<u32>], faces: &[usize]) -> Vec<Point3> {
    faces
        .iter()
        .flat_map(|&f| by_face[f].iter().map(|&i| ctx.points[i as usize]))
        .collect()
}

fn extreme(values: &[Option<ToothValue>]) -> Option<(ToothValue, ToothValue)> {
    let v: Vec<ToothValue> = values.iter().flatten().copied().collect();
    let max = v
        .iter()
        .copied()
        .max_by(|a, b| a.value.total_cmp(&b.value))?;
    let min = v
        .iter()
        .copied()
        .min_by(|a, b| a.value.total_cmp(&b.value))?;
    Some((max, min))
}

fn spread(values: &[Option<ToothValue>]) -> Option<Measured> {
    let (max, min) = extreme(values)?;
    let u = max.sigma.hypot(min.sigma);
    Some(Measured {
        value: max.value - min.value,
        u_fit: u,
        uncertainty: u,
    })
}

impl GearAnalysis {
    /// Measures the gear (see the crate docs); [`FeatureAnalysis::analyze`] writes the
    /// result as a report section.
    // Loops run over tooth numbers that index several per-tooth arrays at once.
    #[allow(clippy::needless_range_loop)]
    pub fn measure(&self, ctx: &AnalysisContext) -> Result<GearMeasurement, AnalysisError> {
        ctx.validate()?;
        let model = ctx.model;
        let u_s = ctx.surface_uncertainty_um;
        if !(u_s.is_finite() && u_s >= 0.0) {
            return Err(AnalysisError::InvalidContext(format!(
                "surface uncertainty {u_s} µm"
            )));
        }
        let band = positive_option(ctx, options::PITCH_BAND_UM, 2.0)?;
        let half_width = positive_option(ctx, options::SECTION_HALF_WIDTH_UM, 2.5)?;
        let profile = faces_named(model, "gear profile")
            .ok_or_else(|| AnalysisError::MissingFeature("gear profile".into()))?;
        let top_faces =
            faces_named(model, "top").ok_or_else(|| AnalysisError::MissingFeature("top".into()))?;
        let bottom_faces = faces_named(model, "bottom")
            .ok_or_else(|| AnalysisError::MissingFeature("bottom".into()))?;
        let g = GearNominals {
            teeth: {
                let z = ctx.nominal("gear profile", "teeth")?;
                if !(z.is_finite() && z >= 3.0 && z.fract() == 0.0 && z < 1e5) {
                    return Err(AnalysisError::Failed(format!(
                        "gear profile: teeth = {z} is not a tooth count"
                    )));
                }
                z as usize
            },
            pitch_radius: ctx.nominal("gear profile", "pitch_radius")?,
            base_radius: ctx.nominal("gear profile", "base_radius")?,
            root_radius: ctx.nominal("gear profile", "root_radius")?,
            pressure_angle: ctx.nominal("gear profile", "pressure_angle")?.to_radians(),
            tooth_thickness: ctx.nominal("gear profile", "tooth_thickness")?,
        };
        let sane = [
            g.pitch_radius,
            g.base_radius,
            g.root_radius,
            g.tooth_thickness,
        ]
        .iter()
        .all(|v| v.is_finite() && *v > 0.0)
            && g.pressure_angle > 0.0
            && g.pressure_angle < std::f64::consts::FRAC_PI_2;
        if !sane {
            return Err(AnalysisError::Failed(
                "gear profile nominals are not a valid involute gear".into(),
            ));
        }
        let thickness_nominal = ctx.nominal("top", "thickness")?;
        let mut notes = Vec::new();
        let by_face = points_by_face(ctx);
        let centroids = face_centroids(model);

        // Nominal frame: the top face's outward normal, the centroid of the toothed outline.
        let top_normal = top_faces
            .iter()
            .find_map(|&f| centroids[f].map(|c| model.faces[f].project(&c).normal))
            .ok_or_else(|| {
                AnalysisError::Failed("the model's top face has no tessellation".into())
            })?;
        let (sum, n) = profile
            .iter()
            .filter_map(|&f| centroids[f])
            .fold((Vector3::zeros(), 0usize), |(s, n), c| {
                (s + c.coords, n + 1)
            });
        if n == 0 {
            return Err(AnalysisError::Failed(
                "the gear profile has no tessellation".into(),
            ));
        }
        let model_centre = Point3::from(sum / n as f64);
        let model_x = {
            let x = Vector3::x() - top_normal * top_normal.x;
            if x.norm() > 1e-6 {
                x.normalize()
            } else {
                (Vector3::y() - top_normal * top_normal.y).normalize()
            }
        };
        let nframe = NominalFrame {
            centre: model_centre,
            e1: model_x,
            e2: top_normal.cross(&model_x),
        };

        let boundaries = edges::face_boundaries(model);
        let margin = positive_option(ctx, options::EDGE_MARGIN_UM, 5.0)?;

        // Top and bottom planes from points away from the faces' edges (module `edges`).
        let away_from_edges = |faces: &[usize]| {
            let mask = edges::EdgeMask::new(
                model,
                &boundaries,
                faces,
                model_centre,
                nframe.e1,
                nframe.e2,
                margin,
            );
            let all = gather(ctx, &by_face, faces);
            let n = all.len();
            let kept: Vec<Point3> = all.into_iter().filter(|p| !mask.near_edge(p)).collect();
            (n - kept.len(), kept)
        };
        let (near_top, top_pts) = away_from_edges(&top_faces);
        let (near_bottom, bottom_pts) = away_from_edges(&bottom_faces);
        let planes = fit_planes(&top_pts, &bottom_pts, &top_normal)?;
        notes.push(format!(
            "Top/bottom plane fits: {near_top} + {near_bottom} points within {margin} µm of the faces' edges left out (where a wall competes for the assignment), {} further outliers beyond {REJECT_SIGMAS} robust σ.",
            planes.rejected
        ));
        // Nominal top and bottom heights along the nominal axis.
        let nominal_height = |faces: &[usize]| {
            faces.iter().find_map(|&f| {
                centroids[f].map(|c| {
                    (model.faces[f].project(&c).foot_point - model_centre).dot(&top_normal)
                })
            })
        };
        let (nom_top, nom_bottom) =
            match (nominal_height(&top_faces), nominal_height(&bottom_faces)) {
                (Some(t), Some(b)) if t > b => (t, b),
                _ => {
                    return Err(AnalysisError::Failed(
                        "the model's top does not lie above its bottom".into(),
                    ))
                }
            };
        // A wall point counts when it lies `margin` away from the top and bottom, nominal and
        // as-built — near them the nominal top or bottom competes for its assignment and the
        // noise decides, which biases the kept points (see the crate docs).
        let away_from_ends = |p: &Point3| {
            let h = (p - model_centre).dot(&top_normal);
            h > nom_bottom + margin && h < nom_top - margin && planes.inside(p, margin)
        };
        // … and `margin` away from the face's joints with its neighbours (by foot point).
        let wall_points = |faces: &[usize]| -> Vec<Point3> {
            let mut out = Vec::new();
            for &f in faces {
                let joints = edges::joint_edges(model, &boundaries[f], &top_normal);
                for &i in &by_face[f] {
                    let i = i as usize;
                    let p = &ctx.points[i];
                    let Some(c) = &ctx.correspondences[i] else {
                        continue;
                    };
                    if away_from_ends(p)
                        && joints
                            .iter()
                            .all(|e| edges::segment_distance(&c.foot_point, &e[0], &e[1]) > margin)
                    {
                        out.push(*p);
                    }
                }
            }
            out
        };

        // Walls (fits do not need the frame; evaluation at mid-height does).
        let mut walls: Vec<(&str, &str, Option<FittedWall>)> = Vec::new();
        for (feature, row) in [
            ("inner hub", rows::INNER_HUB_RADIUS),
            ("outer hub", rows::OUTER_HUB_RADIUS),
            ("web ring", rows::WEB_CIRCLE_RADIUS),
        ] {
            let fitted = match faces_named(model, feature) {
                None => {
                    notes.push(format!("The model has no feature '{feature}': no {row}."));
                    None
                }
                Some(faces) => match fit_wall(&wall_points(&faces), feature) {
                    Ok(w) => Some(w),
                    Err(e) => {
                        notes.push(format!("{row}: not measured ({e})."));
                        None
                    }
                },
            };
            walls.push((feature, row, fitted));
        }

        // Part frame.
        let hub_point = walls[0].2.map(|w| w.point);
        if hub_point.is_none() {
            notes.push("No inner hub fit: the centre line is the model's axis.".into());
        }
        let ff = part_frame(&planes, &hub_point.unwrap_or(model_centre), &model_x)?;
        let frame = ff.frame;
        let thickness = Measured {
            value: frame.thickness,
            u_fit: ff.thickness_u_fit,
            uncertainty: (ff.thickness_u_fit.powi(2) + 2.0 * u_s * u_s).sqrt(),
        };

        let mut radius_rows: Vec<Option<RadiusRow>> = Vec::new();
        for (feature, row, fitted) in &walls {
            let r = match fitted {
                None => None,
                Some(w) => {
                    if w.fit == WallFit::Cylinder {
                        notes.push(format!("{row}: the cone fit failed or was ill-conditioned; a cylinder was fitted (no height dependence)."));
                    }
                    let nominal = ctx.nominal(feature, "radius")?;
                    Some(RadiusRow {
                        nominal,
                        measured: w.at_mid_height(&frame, u_s, feature)?,
                    })
                }
            };
            radius_rows.push(r);
        }

        // Teeth of the nominal model.
        let tip_faces = faces_named(model, "addendum circle").unwrap_or_default();
        let teeth_faces = nominal_teeth(model, &centroids, &nframe, &g, &profile);
        let z = g.teeth;
        let tau = g.tau();
        let r_p = g.pitch_radius;
        let psi_p = g.tooth_thickness / (2.0 * r_p);

        // Flank positions.
        let mut teeth = Vec::with_capacity(z);
        let mut total_flank_points = 0;
        for k in 0..z {
            let centre = teeth_faces.phase0 + tau * k as f64;
            let mut fl = [None, None];
            for side in Side::BOTH {
                let faces = &teeth_faces.flanks[side.index()][k];
                let expected = wrap(if side == Side::Right {
                    centre - psi_p
                } else {
                    centre + psi_p
                });
                if let Some(nom) = nominal_crossing(model, faces, &frame, r_p, expected) {
                    fl[side.index()] = measure_flank(
                        ctx,
                        &by_face,
                        faces,
                        &frame,
                        r_p,
                        band,
                        nom,
                        &away_from_ends,
                    );
                }
                if let Some(p) = fl[side.index()] {
                    total_flank_points += p.points;
                }
            }
            teeth.push(ToothFlanks {
                centre_angle: wrap(centre),
                flanks: fl,
            });
        }
        let measured_flanks = teeth
            .iter()
            .flat_map(|t| t.flanks.iter())
            .filter(|f| f.is_some())
            .count();
        if measured_flanks < 4 {
            return Err(AnalysisError::TooFewPoints {
                what: format!("gear flanks on the pitch circle (±{band} µm)"),
                got: total_flank_points,
                need: 4 * flanks::MIN_FLANK_POINTS,
            });
        }
        if measured_flanks < 2 * z {
            notes.push(format!(
                "{} of {} flanks have too few points near the pitch circle and are left out.",
                2 * z - measured_flanks,
                2 * z
            ));
        }

        // Tips and roots, selected by position (see the crate docs): points of the toothed
        // outline within a central window of each tooth tip / tooth space.
        let r_a_nom = ctx.nominal("addendum circle", "radius").ok();
        let tooth_centre = |k: usize| match teeth[k].flanks {
            [Some(r), Some(l)] => r.angle + 0.5 * wrap(l.angle - r.angle),
            _ => teeth[k].centre_angle,
        };
        let space_centre = |k: usize| {
            let (l, r) = (
                teeth[k].flanks[Side::Left.index()],
                teeth[(k + 1) % z].flanks[Side::Right.index()],
            );
            match (l, r) {
                (Some(l), Some(r)) => l.angle + 0.5 * wrap(r.angle - l.angle),
                _ => teeth[k].centre_angle + tau / 2.0,
            }
        };
        let tip_window = r_a_nom.map(|ra| 0.5 * ra * g.half_tooth_angle(ra));
        let root_window = 0.5 * g.root_radius * (tau / 2.0 - g.half_tooth_angle(g.root_radius));
        let mut tips_by_tooth: Vec<Vec<Point3>> = vec![Vec::new(); z];
        let mut root_pts: Vec<Point3> = Vec::new();
        for &f in profile.iter().chain(&tip_faces) {
            for &i in &by_face[f] {
                let p = &ctx.points[i as usize];
                if !away_from_ends(p) {
                    continue;
                }
                let (r, th, _) = frame.polar(p);
                let k = ((wrap(th - teeth_faces.phase0) / tau).round() as i64).rem_euclid(z as i64)
                    as usize;
                if let Some(w) = tip_window {
                    if r > r_p && (r * wrap(th - tooth_centre(k)).sin()).abs() < w {
                        tips_by_tooth[k].push(*p);
                        continue;
                    }
                }
                if r < r_p {
                    let ks = ((wrap(th - teeth_faces.phase0 - tau / 2.0) / tau).round() as i64)
                        .rem_euclid(z as i64) as usize;
                    if (r * wrap(th - space_centre(ks)).sin()).abs() < root_window {
                        root_pts.push(*p);
                    }
                }
            }
        }
        let fit_ring =
            |notes: &mut Vec<String>, pts: &[Point3], what: &str, row: &str, nominal: f64| {
                match fit_wall(pts, what) {
                    Ok(w) => {
                        if w.fit == WallFit::Cylinder {
                            notes.push(format!(
                        "{row}: the cone fit failed or was ill-conditioned; a cylinder was fitted."
                    ));
                        }
                        w.at_mid_height(&frame, u_s, what).map(|m| {
                            Some(RadiusRow {
                                nominal,
                                measured: m,
                            })
                        })
                    }
                    Err(e) => {
                        notes.push(format!("{row}: not measured ({e})."));
                        Ok(None)
                    }
                }
            };
        let all_tips: Vec<Point3> = tips_by_tooth.iter().flatten().copied().collect();
        let addendum = match r_a_nom {
            Some(ra) => fit_ring(
                &mut notes,
                &all_tips,
                "addendum circle",
                rows::ADDENDUM_CIRCLE_RADIUS,
                ra,
            )?,
            None => {
                notes.push("The model has no 'addendum circle' radius: no addendum rows.".into());
                None
            }
        };
        let root = fit_ring(
            &mut notes,
            &root_pts,
            "root circle",
            rows::ROOT_CIRCLE_RADIUS,
            g.root_radius,
        )?;

        // Tooth thickness.
        let (cos_a, tan_a) = (g.pressure_angle.cos(), g.pressure_angle.tan());
        let tt: Vec<(f64, f64)> = teeth
            .iter()
            .filter_map(|t| match t.flanks {
                [Some(r), Some(l)] => Some((
                    r_p * wrap(l.angle - r.angle),
                    r.sigma.powi(2) + l.sigma.powi(2),
                )),
                _ => None,
            })
            .collect();
        let tooth_thickness = (!tt.is_empty()).then(|| {
            let n = tt.len() as f64;
            let value = tt.iter().map(|t| t.0).sum::<f64>() / n;
            let u_fit = r_p * tt.iter().map(|t| t.1).sum::<f64>().sqrt() / n;
            (
                g.tooth_thickness,
                Measured {
                    value,
                    u_fit,
                    uncertainty: (u_fit.powi(2) + 2.0 * (u_s / cos_a).powi(2)).sqrt(),
                },
            )
        });

        // Pitch and runout: besides its statistical σ, each flank position carries its own
        // surface offset — the edge bias of a volume scan depends on the surface's
        // orientation to the voxel grid, which differs from flank to flank, so it does not
        // cancel between flanks — and a normal offset ε moves the pitch point by ε/cos α
        // along the circle (tooth thickness above already has it, as a common term).
        let sigma_b = u_s / (r_p * cos_a);
        for t in &mut teeth {
            for f in t.flanks.iter_mut().flatten() {
                f.sigma = f.sigma.hypot(sigma_b);
            }
        }

        // Pitch deviations.
        let mut single_pitch = [vec![None; z], vec![None; z]];
        let mut positional = [vec![None; z], vec![None; z]];
        for side in Side::BOTH {
            let s = side.index();
            let pos = |k: usize| teeth[k].flanks[s];
            for k in 0..z {
                let prev = (k + z - 1) % z;
                if let (Some(a), Some(b)) = (pos(prev), pos(k)) {
                    single_pitch[s][k] = Some(ToothValue {
                        value: r_p * wrap(b.angle - a.angle - tau),
                        sigma: r_p * a.sigma.hypot(b.sigma),
                    });
                }
            }
            // Positional deviation against the ideal positions θ_0 + kτ, about the mean.
            let Some(first) = (0..z).find_map(|k| pos(k).map(|p| (k, p))) else {
                continue;
            };
            let dev: Vec<Option<(f64, f64)>> = (0..z)
                .map(|k| {
                    pos(k).map(|p| {
                        (
                            r_p * wrap(p.angle - first.1.angle - tau * (k as f64 - first.0 as f64)),
                            r_p * p.sigma,
                        )
                    })
                })
                .collect();
            let vals: Vec<f64> = dev.iter().flatten().map(|d| d.0).collect();
            let mean = vals.iter().sum::<f64>() / vals.len() as f64;
            for k in 0..z {
                positional[s][k] = dev[k].map(|(v, sg)| ToothValue {
                    value: v - mean,
                    sigma: sg,
                });
            }
        }
        let mut worst_pitch: Option<WorstPitch> = None;
        for side in Side::BOTH {
            let s = side.index();
            for k in 0..z {
                if let Some(f) = single_pitch[s][k] {
                    if worst_pitch.is_none_or(|w| f.value.abs() > w.fpt.value.abs()) {
                        let prev = (k + z - 1) % z;
                        let mag = |j: usize| positional[s][j].map_or(0.0, |p| p.value.abs());
                        let tooth = if mag(prev) > mag(k) { prev } else { k };
                        worst_pitch = Some(WorstPitch {
                            fpt: f,
                            side,
                            pitch_end: k,
                            tooth,
                        });
                    }
                }
            }
        }
        let cumulative = Side::BOTH
            .iter()
            .filter_map(|&side| {
                let complete = positional[side.index()].iter().all(Option::is_some);
                spread(&positional[side.index()])
                    .filter(|_| complete)
                    .map(|m| (m, side))
            })
            .max_by(|a, b| a.0.value.total_cmp(&b.0.value));
        if cumulative.is_none() {
            notes.push(format!(
                "{}: not all flanks of either side were measured.",
                rows::CUMULATIVE_PITCH_DEVIATION
            ));
        }

        // Radial runout from the tooth-space widths (crate docs): the nominal ball touching
        // the flanks on the pitch circle has its centre where the string through the pitch
        // point meets the space's bisector.
        let inv = |a: f64| a.tan() - a;
        let psi_b = psi_p + inv(g.pressure_angle);
        let l_c = g.base_radius * (tau / 2.0 - psi_b + tan_a).tan();
        if !(l_c.is_finite() && l_c > 0.0) {
            return Err(AnalysisError::Failed(format!(
                "no ball fits the nominal tooth space (string length {l_c})"
            )));
        }
        let sin_alpha_ball = l_c / l_c.hypot(g.base_radius);
        let eta_ref = tau - 2.0 * psi_p;
        let widths: Vec<Option<(f64, f64)>> = (0..z)
            .map(|k| {
                let (l, r) = (
                    teeth[k].flanks[Side::Left.index()]?,
                    teeth[(k + 1) % z].flanks[Side::Right.index()]?,
                );
                Some((
                    eta_ref + wrap(r.angle - l.angle - eta_ref),
                    l.sigma.hypot(r.sigma),
                ))
            })
            .collect();
        // The ball centre for a space width η (exact for rigidly turned involute flanks):
        // L − r_b·atan(L/r_b) = ρ + r_b·(ψ_b − τ/2 − (η − η_nom)/2), R = √(L² + r_b²),
        // ρ = L_C − r_b·tan α_p (crate docs); solved by bisection on the monotonic left side.
        let rb = g.base_radius;
        let string = |l: f64| l - rb * (l / rb).atan();
        let rho = l_c - rb * tan_a;
        let eta_nom = tau - 2.0 * psi_p;
        let ball_radius = |eta: f64| -> Option<f64> {
            let target = rho + rb * (psi_b - tau / 2.0 - (eta - eta_nom) / 2.0);
            let (mut lo, mut hi) = (0.0, 4.0 * l_c + rho.abs());
            if !(string(hi) > target && target > 0.0) {
                return None;
            }
            for _ in 0..100 {
                let m = 0.5 * (lo + hi);
                if string(m) < target {
                    lo = m;
                } else {
                    hi = m;
                }
            }
            Some((0.5 * (lo + hi)).hypot(rb))
        };
        let k_lin = rb / (2.0 * sin_alpha_ball);
        let radii: Vec<Option<(f64, f64)>> = widths
            .iter()
            .map(|w| w.and_then(|(eta, sg)| ball_radius(eta).map(|r| (r, k_lin * sg))))
            .collect();
        let rs: Vec<f64> = radii.iter().flatten().map(|r| r.0).collect();
        let ball_positions: Vec<Option<ToothValue>> = if rs.is_empty() {
            vec![None; z]
        } else {
            let mean = rs.iter().sum::<f64>() / rs.len() as f64;
            radii
                .iter()
                .map(|r| {
                    r.map(|(r, sigma)| ToothValue {
                        value: r - mean,
                        sigma,
                    })
                })
                .collect()
        };
        let runout = if ball_positions.iter().all(Option::is_some) {
            spread(&ball_positions)
        } else {
            notes.push(format!(
                "{}: not every tooth space has both flanks measured.",
                rows::RADIAL_RUNOUT
            ));
            None
        };

        // Addendum by ten diameters in three sections.
        let addendum_diameters =
            r_a_nom.and_then(|ra| ten_diameters(&tips_by_tooth, &frame, half_width, u_s, ra));
        if addendum_diameters.is_none() && !tip_faces.is_empty() {
            notes.push(format!(
                "{}: too few tip points in the sections.",
                rows::ADDENDUM_CIRCLE_RADIUS_DIAMETERS
            ));
        }

        let keyway = keyway_distance(ctx, &wall_points, &frame, u_s, &mut notes)?;
        if teeth_faces.unclassified > 0 {
            notes.push(format!("{} gear profile faces are neither flank nor root (e.g. radial flank extensions below the base circle).", teeth_faces.unclassified));
        }

        Ok(GearMeasurement {
            frame,
            thickness: (thickness_nominal, thickness),
            inner_hub: radius_rows[0],
            outer_hub: radius_rows[1],
            web_ring: radius_rows[2],
            addendum,
            addendum_diameters,
            root,
            keyway,
            pitch_radius: r_p,
            pressure_angle: g.pressure_angle,
            teeth,
            tooth_thickness,
            single_pitch,
            positional,
            worst_pitch,
            cumulative,
            ball_positions,
            runout,
            ball_pressure_angle: sin_alpha_ball.asin(),
            notes,
        })
    }
}

/// The paper's manual addendum measurement: three sections, ten tip-to-opposite-tip
/// diameters each (see the crate docs).
fn ten_diameters(
    tips: &[Vec<Point3>],
    frame: &PartFrame,
    half_width: f64,
    u_s: f64,
    nominal: f64,
) -> Option<(f64, Measured, Vec<f64>)> {
    let z = tips.len();
    if z < 3 {
        return None;
    }
    let t = frame.thickness;
    // Tip centroids (x, y) per section and tooth.
    let sections = [-t / 4.0, 0.0, t / 4.0];
    let mut sums = vec![[(0.0, 0.0, 0usize); 3]; z];
    for (k, pts) in tips.iter().enumerate() {
        for p in pts {
            let [x, y, h] = frame.local(p);
            for (s, &hs) in sections.iter().enumerate() {
                if (h - hs).abs() < half_width {
                    let e = &mut sums[k][s];
                    *e = (e.0 + x, e.1 + y, e.2 + 1);
                }
            }
        }
    }
    let centroid = |k: usize, s: usize| {
        let (x, y, n) = sums[k % z][s];
        (n > 0).then(|| (x / n as f64, y / n as f64))
    };
    let half = z / 2;
    let mut d = Vec::new();
    for s in 0..3 {
        for i in 0..10 {
            // Ten pairs spread over the half-turn (teeth 0, z/20, 2z/20, …).
            let k = ((i as f64 * z as f64 / 20.0).round() as usize) % z;
            if let (Some(a), Some(b)) = (centroid(k, s), centroid(k + half, s)) {
                d.push(if z.is_multiple_of(2) {
                    // Tip to opposite tip, point to point (the paper's method).
                    (a.0 - b.0).hypot(a.1 - b.1)
                } else {
                    // No opposite tip: the two tips beside the opposite direction are π − τ/2
                    // apart, and their point distance would depend at first order on where
                    // along each tip its point lies; the two tip radii from the part axis
                    // are added instead.
                    a.0.hypot(a.1) + b.0.hypot(b.1)
                });
            }
        }
    }
    if d.len() < 3 {
        return None;
    }
    let n = d.len() as f64;
    let mean = d.iter().sum::<f64>() / n;
    let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let u_fit = sd / n.sqrt() / 2.0;
    Some((
        nominal,
        Measured {
            value: mean / 2.0,
            u_fit,
            uncertainty: u_fit.hypot(u_s),
        },
        d,
    ))
}

/// Mean distance of the keyway flats from the axis at mid-height (horizontal distance from
/// the centre to each fitted plane).
fn keyway_distance(
    ctx: &AnalysisContext,
    wall_points: &dyn Fn(&[usize]) -> Vec<Point3>,
    frame: &PartFrame,
    u_s: f64,
    notes: &mut Vec<String>,
) -> Result<Option<(f64, Measured)>, AnalysisError> {
    let Some(faces) = faces_named(ctx.model, "keyway flat") else {
        return Ok(None);
    };
    let Ok(nominal) = ctx.nominal("keyway flat", "distance") else {
        return Ok(None);
    };
    let mut values = Vec::new();
    for &f in &faces {
        let pts = wall_points(&[f]);
        if pts.len() < frame::MIN_WALL_POINTS {
            continue;
        }
        let plane = |pts: &[Point3]| fit_plane(pts).map_err(AnalysisError::from);
        let (p, _) = robust_fit(&pts, plane, |f: &PlaneFit, q: &Point3| {
            (q - f.point).dot(&f.normal)
        })?;
        let horizontal = (1.0 - p.normal.dot(&frame.axis).powi(2)).sqrt();
        if horizontal < 0.5 {
            continue;
        }
        let d = frame.centre - p.point;
        let dist = d.dot(&p.normal).abs() / horizontal;
        let lateral = (d - p.normal * d.dot(&p.normal)).norm();
        values.push((
            dist,
            (p.offset_sigma.powi(2) + (lateral * p.normal_sigma_rad).powi(2)).sqrt() / horizontal,
        ));
    }
    if values.is_empty() {
        notes.push(format!(
            "{}: too few points on the keyway flats.",
            rows::KEYWAY_FLAT_DISTANCE
        ));
        return Ok(None);
    }
    let n = values.len() as f64;
    let value = values.iter().map(|v| v.0).sum::<f64>() / n;
    let u_fit = values.iter().map(|v| v.1 * v.1).sum::<f64>().sqrt() / n;
    Ok(Some((
        nominal,
        Measured {
            value,
            u_fit,
            uncertainty: u_fit.hypot(u_s),
        },
    )))
}

impl GearMeasurement {
    /// The report section "Gear dimensions (Table 3)".
    pub fn section(&self, source: &str) -> ReportSection {
        let mut s = ReportSection::new("Gear dimensions (Table 3)", source);
        let row = |name: &str, nominal: f64, m: &Measured, unit: &str| {
            ReportRow::against_nominal(name, nominal, m.value, Some(m.uncertainty), unit)
        };
        for (name, r) in [
            (rows::INNER_HUB_RADIUS, &self.inner_hub),
            (rows::OUTER_HUB_RADIUS, &self.outer_hub),
            (rows::WEB_CIRCLE_RADIUS, &self.web_ring),
            (rows::ADDENDUM_CIRCLE_RADIUS, &self.addendum),
        ] {
            if let Some(r) = r {
                s.rows.push(row(name, r.nominal, &r.measured.radius, "um"));
            }
        }
        if let Some((nom, m, _)) = &self.addendum_diameters {
            s.rows
                .push(row(rows::ADDENDUM_CIRCLE_RADIUS_DIAMETERS, *nom, m, "um"));
        }
        if let Some(r) = &self.root {
            s.rows.push(row(
                rows::ROOT_CIRCLE_RADIUS,
                r.nominal,
                &r.measured.radius,
                "um",
            ));
        }
        if let Some((nom, m)) = &self.keyway {
            s.rows.push(row(rows::KEYWAY_FLAT_DISTANCE, *nom, m, "um"));
        }
        s.rows.push(row(
            rows::GEAR_THICKNESS,
            self.thickness.0,
            &self.thickness.1,
            "um",
        ));
        if let Some((nom, m)) = &self.tooth_thickness {
            s.rows.push(row(rows::TOOTH_THICKNESS, *nom, m, "um"));
        }
        if let Some(w) = &self.worst_pitch {
            s.rows.push(ReportRow::against_nominal(
                rows::SINGLE_PITCH_DEVIATION,
                0.0,
                w.fpt.value,
                Some(w.fpt.sigma),
                "um",
            ));
        }
        if let Some((m, _)) = &self.cumulative {
            s.rows
                .push(row(rows::CUMULATIVE_PITCH_DEVIATION, 0.0, m, "um"));
        }
        if let Some(m) = &self.runout {
            s.rows.push(row(rows::RADIAL_RUNOUT, 0.0, m, "um"));
        }
        if let Some(w) = &self.worst_pitch {
            s.rows.push(ReportRow::measured(
                rows::WORST_PITCH_TOOTH,
                w.tooth as f64,
                "count",
            ));
        }

        let mut walls = Vec::new();
        for (name, r) in [
            ("inner hub", &self.inner_hub),
            ("outer hub", &self.outer_hub),
            ("web ring", &self.web_ring),
            ("addendum circle", &self.addendum),
            ("root circle", &self.root),
        ] {
            if let Some(r) = r {
                let how = match r.measured.fit {
                    WallFit::Cone => format!("cone, taper {:+.3}°", r.measured.taper_deg),
                    WallFit::Cylinder => "cylinder".to_string(),
                };
                walls.push(format!(
                    "{name}: {how}, {} points ({} outliers left out)",
                    r.measured.points, r.measured.rejected
                ));
            }
        }
        s.notes.push(format!(
            "Radii are evaluated at mid-height ({:.3} µm above the fitted bottom plane) from least-squares cones fitted to the feature's inlier points (a cylinder when the cone fit fails or is ill-conditioned): {}.",
            self.frame.thickness / 2.0,
            walls.join("; ")
        ));
        s.notes.push("Part axis: mean normal of the fitted top and bottom planes; centre: the inner hub's axis. Gear thickness is measured along the axis at the centre.".into());
        s.notes.push(format!(
            "Teeth are numbered 0…{} counter-clockwise (seen from the top) from the tooth whose centre line is nearest the model's +x axis. Flank positions are taken on the pitch circle (r_p = {:.3} µm) at mid-height. f_pt of tooth k is the pitch from tooth k−1 to tooth k minus 2π·r_p/z (ISO 1328-1); Fp is max − min of the cumulative pitch deviations, the larger of the two flank sides; the worst tooth is the one of the two teeth bounding the worst pitch whose own position deviates more.",
            self.teeth.len().saturating_sub(1),
            self.pitch_radius
        ));
        s.notes.push(format!(
            "Radial runout Fr: the radial position of a ball touching both flanks of each tooth space on the pitch circle, from the flank positions there: R_k ≈ R_C − r_b·(η_k − η_nom)/(2·sin α_C) (solved exactly for involute flanks), η_k the angular space width, α_C = {:.3}° the involute's pressure angle at the ball centre.",
            self.ball_pressure_angle.to_degrees()
        ));
        if let Some(w) = &self.worst_pitch {
            s.notes.push(format!(
                "Worst single pitch deviation {:+.3} µm on the {} flanks, pitch from tooth {} to tooth {}.",
                w.fpt.value,
                w.side.name(),
                (w.pitch_end + self.teeth.len() - 1) % self.teeth.len(),
                w.pitch_end
            ));
        }
        if let Some((_, _, d)) = &self.addendum_diameters {
            s.notes.push(format!(
                "Addendum by the paper's manual method: {} tip-to-opposite-tip diameters in sections at ¼, ½ and ¾ of the thickness (tip point = centroid of the tip's points in the section).",
                d.len()
            ));
        }
        s.notes.extend(self.notes.iter().cloned());
        if let Some(svg) = svg::pitch_chart(&self.single_pitch) {
            s.figures.push(Figure {
                caption: "Single pitch deviation f_pt per tooth (µm), right and left flanks".into(),
                svg,
            });
        }
        s
    }
}

impl FeatureAnalysis for GearAnalysis {
    fn name(&self) -> &str {
        "gear"
    }

    fn description(&self) -> &str {
        "Gear dimensions (paper Table 3): hub, web, addendum and root radii at mid-height, thickness, tooth thickness, pitch deviations and runout"
    }

    fn analyze(&self, ctx: &AnalysisContext) -> Result<ReportSection, AnalysisError> {
        Ok(self.measure(ctx)?.section(self.name()))
    }
}
