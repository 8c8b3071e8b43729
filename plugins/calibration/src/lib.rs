//! The `calibration` analysis: calibrating a volumetric instrument's scale from a scan of
//! a ball of certified diameter.
//!
//! The reference paper (Chinn 2004, "System Calibration") scanned 1/16 in brass balls
//! and measured 1.571 and 1.568 mm in X and Y — the instrument's scale is checked, and
//! corrected, per axis. A scale error s = (sx, sy, sz) of the instrument maps a true
//! position x to the apparent x' = sx·x (and so on), so a ball of diameter D appears as an
//! axis-aligned ellipsoid of diameters (sx·D, sy·D, sz·D) *along the scan axes*. This
//! crate
//!
//! * fits the overall sphere (`mesometry_core::fit::fit_sphere`): diameter and form
//!   error (sphericity, max − min residual);
//! * fits an axis-aligned ellipsoid ([`ellipsoid`]) for the diameters along x, y and z
//!   with their uncertainties;
//! * reports the correction factors `scale_xyz[i] = nominal / diameterᵢ`: multiplying the
//!   scan's coordinates by them (`mesometry extract --scale`) removes the scale error.
//!
//! [`measure_ball`] is the measurement on a bare point set (what `mesometry calibrate`
//! runs); [`CalibrationAnalysis`] is the same measurement as a report section of a
//! registered scan of the `ball` model.
//!
//! # Example
//! ```
//! use mesometry_core::{Point3, Vector3};
//! use mesometry_plugin_calibration::measure_ball;
//! // A 1587.5 µm ball seen by an instrument 0.2 % long in x.
//! let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
//! let pts: Vec<Point3> = (0..2000)
//!     .map(|i| {
//!         let z = 1.0 - (2.0 * i as f64 + 1.0) / 2000.0;
//!         let (s, c) = (golden * i as f64).sin_cos();
//!         let u = Vector3::new((1.0 - z * z).sqrt() * c, (1.0 - z * z).sqrt() * s, z);
//!         Point3::new(1.002 * 793.75 * u.x, 793.75 * u.y, 793.75 * u.z)
//!     })
//!     .collect();
//! let m = measure_ball(&pts, Some(1587.5)).unwrap();
//! assert!((m.diameter_xyz[0] - 1.002 * 1587.5).abs() < 1e-6);
//! assert!((m.scale_xyz[0] - 1.0 / 1.002).abs() < 1e-9);
//! assert!((m.scale_xyz[1] - 1.0).abs() < 1e-9);
//! ```
#![warn(missing_docs)]

pub mod ellipsoid;

use ellipsoid::fit_axis_aligned_ellipsoid;
use mesometry_core::analysis::{AnalysisContext, AnalysisError, FeatureAnalysis, ReportRow, ReportSection};
use mesometry_core::fit::fit_sphere;
use mesometry_core::{CoreError, Point3};
use serde::{Deserialize, Serialize};

/// The name of the model feature measured: the ball of `mesometry_cad::ball`.
pub const BALL_FEATURE: &str = "ball";

/// What a ball scan says about the instrument. Lengths in the points' unit (µm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BallMeasurement {
    /// Points measured.
    pub n: usize,
    /// Centre of the least-squares sphere.
    pub center: Point3,
    /// Diameter of the least-squares sphere.
    pub diameter: f64,
    /// Its standard uncertainty (1σ, fit statistics only).
    pub diameter_sigma: f64,
    /// Form error (sphericity): max − min orthogonal residual about the sphere.
    pub form_error: f64,
    /// RMS residual about the sphere.
    pub rms: f64,
    /// Diameters along x, y, z of the least-squares axis-aligned ellipsoid.
    pub diameter_xyz: [f64; 3],
    /// Their standard uncertainties (1σ, fit statistics only).
    pub diameter_xyz_sigma: [f64; 3],
    /// RMS residual about the ellipsoid.
    pub ellipsoid_rms: f64,
    /// The certified (nominal) diameter, when given.
    pub nominal_diameter: Option<f64>,
    /// Correction factors per axis: `reference / diameter_xyz[i]`, the reference being the
    /// nominal diameter — or, without one, the sphere's diameter (then only the
    /// anisotropy is corrected, not the mean scale). Multiply scan coordinates by them.
    pub scale_xyz: [f64; 3],
    /// Standard uncertainties of the factors, `scale·u(dᵢ)/dᵢ` (the nominal taken exact).
    pub scale_xyz_sigma: [f64; 3],
}

/// Measures a ball: sphere fit (diameter, sphericity) and axis-aligned ellipsoid fit
/// (diameters along the points' x, y, z axes), and the scale factors that correct the
/// instrument (see [`BallMeasurement::scale_xyz`]).
///
/// The axes are those of the points' frame: give points in the *scan* frame (or rotated
/// back to it) for the instrument's axes.
///
/// Errors ([`CoreError`]): a nominal diameter that is not positive and finite, too few or
/// non-finite points, points that determine no sphere or ellipsoid, no convergence.
pub fn measure_ball(points: &[Point3], nominal_diameter: Option<f64>) -> Result<BallMeasurement, CoreError> {
    if let Some(d) = nominal_diameter {
        if !(d.is_finite() && d > 0.0) {
            return Err(CoreError::InvalidInput(format!("nominal diameter {d} must be positive and finite")));
        }
    }
    let sphere = fit_sphere(points)?;
    let ell = fit_axis_aligned_ellipsoid(points)?;
    let diameter = 2.0 * sphere.radius;
    let diameter_xyz = ell.semi_axes.map(|a| 2.0 * a);
    let diameter_xyz_sigma = ell.semi_axes_sigma.map(|u| 2.0 * u);
    let reference = nominal_diameter.unwrap_or(diameter);
    let scale_xyz = diameter_xyz.map(|d| reference / d);
    let scale_xyz_sigma = [0, 1, 2].map(|i| scale_xyz[i] * diameter_xyz_sigma[i] / diameter_xyz[i]);
    let m = BallMeasurement {
        n: points.len(),
        center: sphere.center,
        diameter,
        diameter_sigma: 2.0 * sphere.radius_sigma,
        form_error: sphere.form_error,
        rms: sphere.rms,
        diameter_xyz,
        diameter_xyz_sigma,
        ellipsoid_rms: ell.rms,
        nominal_diameter,
        scale_xyz,
        scale_xyz_sigma,
    };
    let finite = [m.diameter, m.diameter_sigma, m.form_error, m.rms, m.ellipsoid_rms]
        .iter()
        .chain(&m.diameter_xyz)
        .chain(&m.diameter_xyz_sigma)
        .chain(&m.scale_xyz)
        .chain(&m.scale_xyz_sigma)
        .all(|v| v.is_finite());
    if !finite || !(m.diameter > 0.0) {
        return Err(CoreError::NoConvergence("the ball measurement produced non-finite values".into()));
    }
    Ok(m)
}

/// The `calibration` analysis: measures the ball of a scan registered onto the
/// calibration-ball model (feature `ball`, nominal `diameter`) and reports the diameter
/// overall and along the scan's x, y and z, the sphericity and the per-axis scale factors.
///
/// # Frames
/// The host gives the points in the *model* frame, after a rigid registration
/// (`ctx.scan_to_model`). A sphere is registered with an arbitrary rotation (every rotation
/// about its centre fits equally well), and an instrument's scale errors act along the
/// *scan* axes — so the per-axis diameters are measured on the points rotated back by the
/// inverse of the registration's rotation. The translation is left out: it moves the
/// centre, not the diameters. The overall diameter and sphericity do not depend on the
/// frame.
///
/// # Uncertainty
/// A common offset b of the surface along its normal (the instrument's edge bias,
/// `ctx.surface_uncertainty_um`) moves the radius by b and so every diameter by 2b, fully
/// correlated across the ball: u(D) = √(u_fit² + (2·u_surface)²), the same for the
/// per-axis diameters; a scale factor gets u(s) = s·u(D)/D. The sphericity row has no
/// uncertainty (an extreme-value statistic).
///
/// # Example
/// ```
/// use mesometry_core::analysis::{AnalysisContext, FeatureAnalysis};
/// use mesometry_core::index::ModelIndex;
/// use mesometry_core::deviation::point_deviations;
/// use mesometry_cad::ball::{calibration_ball, BallParams};
/// use mesometry_plugin_calibration::CalibrationAnalysis;
/// use mesometry_core::Point3;
/// let model = calibration_ball(&BallParams::default()).unwrap();
/// // A perfect ball, 1000 points on the exact sphere.
/// let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
/// let pts: Vec<Point3> = (0..1000)
///     .map(|i| {
///         let z = 1.0 - (2.0 * i as f64 + 1.0) / 1000.0;
///         let (s, c) = (golden * i as f64).sin_cos();
///         let r = (1.0 - z * z).sqrt();
///         Point3::new(793.75 * r * c, 793.75 * r * s, 793.75 * z)
///     })
///     .collect();
/// let index = ModelIndex::new(&model).unwrap();
/// let corr = point_deviations(&pts, &index, 50.0);
/// let inliers = vec![true; pts.len()];
/// let opts = Default::default();
/// let ctx = AnalysisContext {
///     model: &model, points: &pts, normals: None, correspondences: &corr, inliers: &inliers,
///     scan_to_model: nalgebra::Isometry3::identity(), volume: None, options: &opts,
///     surface_uncertainty_um: 0.0,
/// };
/// let s = CalibrationAnalysis.analyze(&ctx).unwrap();
/// assert!((s.row("ball diameter").unwrap().measured.unwrap() - 1587.5).abs() < 1e-6);
/// assert!((s.row("scale factor Z").unwrap().measured.unwrap() - 1.0).abs() < 1e-9);
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct CalibrationAnalysis;

impl FeatureAnalysis for CalibrationAnalysis {
    fn name(&self) -> &str {
        "calibration"
    }

    fn description(&self) -> &str {
        "Ball calibration: diameter overall and along the scan's x, y, z, sphericity, per-axis scale factors"
    }

    fn analyze(&self, ctx: &AnalysisContext) -> Result<ReportSection, AnalysisError> {
        ctx.validate()?;
        let nominal = ctx.nominal(BALL_FEATURE, "diameter")?;
        let in_model = ctx.points_of_feature_flat(BALL_FEATURE)?;
        if in_model.len() < ellipsoid::MIN_POINTS {
            return Err(AnalysisError::TooFewPoints {
                what: "ball".into(),
                got: in_model.len(),
                need: ellipsoid::MIN_POINTS,
            });
        }
        // Back to the scan axes (rotation only; see the type's documentation).
        let back = ctx.scan_to_model.rotation.inverse();
        let in_scan_axes: Vec<Point3> = in_model.iter().map(|p| back * p).collect();
        let m = measure_ball(&in_scan_axes, Some(nominal))?;
        let u_s = ctx.surface_uncertainty_um.max(0.0);
        let u_d = |u_fit: f64| (u_fit * u_fit + 4.0 * u_s * u_s).sqrt();
        let mut s = ReportSection::new("Ball calibration", self.name());
        s.rows.push(ReportRow::against_nominal(
            "ball diameter",
            nominal,
            m.diameter,
            Some(u_d(m.diameter_sigma)),
            "um",
        ));
        for (i, axis) in ["X", "Y", "Z"].iter().enumerate() {
            s.rows.push(ReportRow::against_nominal(
                format!("ball diameter {axis}"),
                nominal,
                m.diameter_xyz[i],
                Some(u_d(m.diameter_xyz_sigma[i])),
                "um",
            ));
        }
        s.rows.push(ReportRow::against_nominal("sphericity (form error)", 0.0, m.form_error, None, "um"));
        for (i, axis) in ["X", "Y", "Z"].iter().enumerate() {
            let u = m.scale_xyz[i] * u_d(m.diameter_xyz_sigma[i]) / m.diameter_xyz[i];
            s.rows.push(ReportRow::against_nominal(format!("scale factor {axis}"), 1.0, m.scale_xyz[i], Some(u), "1"));
        }
        s.notes.push(format!(
            "{} points of feature '{BALL_FEATURE}'. Diameter and sphericity from the least-squares sphere; \
             diameters along the scan axes from a least-squares axis-aligned ellipsoid on the points rotated \
             back to the scan frame. Scale factor = nominal / diameter along the axis: multiply the scan's \
             coordinates by it to correct the instrument (mesometry extract --scale).",
            m.n
        ));
        s.notes.push(format!(
            "Uncertainties combine the fit's statistics with the instrument's surface uncertainty \
             ({u_s:.3} µm, common to the whole surface, so 2× on a diameter)."
        ));
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mesometry_cad::ball::{calibration_ball, BallParams};
    use mesometry_core::deviation::point_deviations;
    use mesometry_core::index::ModelIndex;
    use mesometry_core::Vector3;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use std::collections::BTreeMap;

    fn fibonacci(n: usize) -> Vec<Vector3> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
                let (s, c) = (golden * i as f64).sin_cos();
                let r = (1.0 - z * z).sqrt();
                Vector3::new(r * c, r * s, z)
            })
            .collect()
    }

    #[test]
    fn scale_factors_undo_an_anisotropic_instrument() {
        let (d, s) = (1587.5, [1.003, 0.998, 1.0005]);
        let pts: Vec<Point3> = fibonacci(5000)
            .into_iter()
            .map(|u| {
                Point3::new(100.0 + s[0] * d / 2.0 * u.x, -50.0 + s[1] * d / 2.0 * u.y, 7.0 + s[2] * d / 2.0 * u.z)
            })
            .collect();
        let m = measure_ball(&pts, Some(d)).unwrap();
        for i in 0..3 {
            // Exact data: the ellipsoid is recovered to rounding.
            assert!((m.diameter_xyz[i] - s[i] * d).abs() < 1e-7, "axis {i}");
            assert!((m.scale_xyz[i] * s[i] - 1.0).abs() < 1e-10, "axis {i}");
        }
        // The sphere sees the mean size; the ellipticity shows as form error ≈ the spread of
        // the radii, (s_max − s_min)·d/2 = 3.95 µm (the ellipsoid's extreme radii lie on the axes).
        assert!((m.form_error - 0.005 * d / 2.0).abs() < 0.1, "{}", m.form_error);
        // Without a nominal: the reference is the sphere's diameter — only anisotropy.
        let rel = measure_ball(&pts, None).unwrap();
        for i in 0..3 {
            assert!((rel.scale_xyz[i] - rel.diameter / rel.diameter_xyz[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_nominal_or_points_are_typed_errors() {
        let pts: Vec<Point3> = fibonacci(100).into_iter().map(|u| Point3::from(u * 50.0)).collect();
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(measure_ball(&pts, Some(bad)), Err(CoreError::InvalidInput(_))), "{bad}");
        }
        assert!(measure_ball(&pts[..3], Some(100.0)).is_err());
        let flat: Vec<Point3> = pts.iter().map(|p| Point3::new(p.x, p.y, 0.0)).collect();
        assert!(measure_ball(&flat, Some(100.0)).is_err());
    }

    fn context_section(pts_scan: &[Point3], scan_to_model: Isometry3<f64>, u_surface: f64) -> ReportSection {
        let model = calibration_ball(&BallParams::default()).unwrap();
        let pts: Vec<Point3> = pts_scan.iter().map(|p| scan_to_model * p).collect();
        let index = ModelIndex::new(&model).unwrap();
        let corr = point_deviations(&pts, &index, 50.0);
        let inliers = vec![true; pts.len()];
        let opts = BTreeMap::new();
        let ctx = AnalysisContext {
            model: &model,
            points: &pts,
            normals: None,
            correspondences: &corr,
            inliers: &inliers,
            scan_to_model,
            volume: None,
            options: &opts,
            surface_uncertainty_um: u_surface,
        };
        CalibrationAnalysis.analyze(&ctx).unwrap()
    }

    #[test]
    fn per_axis_diameters_are_along_the_scan_axes_whatever_the_registration() {
        // The scan: the 1/16 in ball stretched 0.3 % along scan x, centred at the origin
        // (so the registration is a pure rotation — a sphere fits in any orientation).
        let (d, s) = (1587.5, [1.003, 1.0, 0.999]);
        let scan: Vec<Point3> = fibonacci(4000)
            .into_iter()
            .map(|u| Point3::new(s[0] * d / 2.0 * u.x, s[1] * d / 2.0 * u.y, s[2] * d / 2.0 * u.z))
            .collect();
        let rot = UnitQuaternion::from_euler_angles(0.7, -0.4, 1.9);
        let reg = Isometry3::from_parts(Translation3::identity(), rot);
        let sec = context_section(&scan, reg, 0.25);
        let names = [
            "ball diameter",
            "ball diameter X",
            "ball diameter Y",
            "ball diameter Z",
            "sphericity (form error)",
            "scale factor X",
            "scale factor Y",
            "scale factor Z",
        ];
        assert_eq!(sec.rows.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), names);
        for (i, axis) in ["X", "Y", "Z"].iter().enumerate() {
            let dr = sec.row(&format!("ball diameter {axis}")).unwrap();
            assert!((dr.measured.unwrap() - s[i] * d).abs() < 1e-6, "{axis}: {:?}", dr.measured);
            assert!((dr.deviation.unwrap() - (s[i] - 1.0) * d).abs() < 1e-6);
            // Exact data: the fit's own sigma is ~0, so u = 2·u_surface.
            assert!((dr.uncertainty.unwrap() - 0.5).abs() < 1e-6, "{:?}", dr.uncertainty);
            let sr = sec.row(&format!("scale factor {axis}")).unwrap();
            assert!((sr.measured.unwrap() - 1.0 / s[i]).abs() < 1e-10);
            assert_eq!(sr.unit, "1");
        }
        // Without rotating back, the model-frame axes would mix the stretch: check that the
        // model-frame diameters really differ (the test would catch a missing inverse).
        let model_pts: Vec<Point3> = scan.iter().map(|p| reg * p).collect();
        let mixed = measure_ball(&model_pts, Some(d)).unwrap();
        assert!((mixed.diameter_xyz[0] - s[0] * d).abs() > 0.5, "{:?}", mixed.diameter_xyz);
    }

    #[test]
    fn missing_feature_or_too_few_points_is_an_analysis_error() {
        let model = calibration_ball(&BallParams::default()).unwrap();
        let pts: Vec<Point3> = fibonacci(5).into_iter().map(|u| Point3::from(u * 793.75)).collect();
        let index = ModelIndex::new(&model).unwrap();
        let corr = point_deviations(&pts, &index, 50.0);
        let inliers = vec![true; pts.len()];
        let opts = BTreeMap::new();
        let ctx = AnalysisContext {
            model: &model,
            points: &pts,
            normals: None,
            correspondences: &corr,
            inliers: &inliers,
            scan_to_model: Isometry3::identity(),
            volume: None,
            options: &opts,
            surface_uncertainty_um: 0.0,
        };
        assert!(matches!(CalibrationAnalysis.analyze(&ctx), Err(AnalysisError::TooFewPoints { .. })));
        let mut other = model.clone();
        other.features[0].name = "bore".into();
        let ctx = AnalysisContext { model: &other, ..ctx };
        assert!(matches!(CalibrationAnalysis.analyze(&ctx), Err(AnalysisError::MissingFeature(_))));
    }
}
