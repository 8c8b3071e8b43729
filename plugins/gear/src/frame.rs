//! The measured part frame (axis from the fitted top and bottom planes, centre from the
//! inner hub) and the radii of drafted walls at mid-height.
use crate::Measured;
use mesometry_core::analysis::AnalysisError;
use mesometry_core::fit::{fit_cone, fit_cylinder, fit_plane, PlaneFit};
use mesometry_core::{Point3, Vector3};

/// Smallest number of points a cone or cylinder fit is attempted on: 6 parameters and a
/// residual scatter estimate need a margin of degrees of freedom.
pub(crate) const MIN_WALL_POINTS: usize = 20;

/// Largest half-angle (rad) accepted from a cone fit of a nominally vertical wall: LIGA
/// drafts are tenths of a degree; 5° means the fit has locked onto something else.
const MAX_CONE_HALF_ANGLE: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// Largest half-angle standard uncertainty (rad) of an acceptable cone fit: 0.5° is a
/// hundred times the drafts' typical uncertainty — beyond it the height span of the data
/// does not determine the taper and the cylinder is the better estimate.
const MAX_CONE_HALF_ANGLE_SIGMA: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// The measured part frame: mid-height centre, axis and an in-plane basis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartFrame {
    /// The part centre at mid-height: on the centre line, midway between the fitted bottom
    /// and top planes.
    pub centre: Point3,
    /// Unit part axis (bottom → top), the mean of the two plane normals.
    pub axis: Vector3,
    /// First in-plane direction (the model's +x projected ⟂ the axis): angles are
    /// measured from it, counter-clockwise about the axis.
    pub e1: Vector3,
    /// Second in-plane direction, `axis × e1`.
    pub e2: Vector3,
    /// Distance between the fitted planes along the axis at the centre (the gear
    /// thickness).
    pub thickness: f64,
}

impl PartFrame {
    /// Local coordinates (x, y, h) of a model-frame point: h is the height above mid-height.
    pub fn local(&self, p: &Point3) -> [f64; 3] {
        let d = p - self.centre;
        [d.dot(&self.e1), d.dot(&self.e2), d.dot(&self.axis)]
    }

    /// Polar coordinates (r, θ, h) of a model-frame point about the part axis.
    pub fn polar(&self, p: &Point3) -> (f64, f64, f64) {
        let [x, y, h] = self.local(p);
        (x.hypot(y), y.atan2(x), h)
    }
}

/// Residuals beyond this many robust standard deviations (1.4826·MAD) from their median
/// are refitted without: a Gaussian residual exceeds 5σ with probability 6·10⁻⁷, so clean
/// data lose nothing, while points of a neighbouring surface assigned to the feature (the
/// upper ends of the walls of a part thicker than drawn, burrs) are removed.
pub(crate) const REJECT_SIGMAS: f64 = 5.0;

/// Median and robust standard deviation 1.4826·MAD of a list.
fn median_mad(r: &[f64]) -> (f64, f64) {
    let mut v = r.to_vec();
    let mid = v.len() / 2;
    let med = *v.select_nth_unstable_by(mid, f64::total_cmp).1;
    let mut d: Vec<f64> = r.iter().map(|x| (x - med).abs()).collect();
    let mad = *d.select_nth_unstable_by(mid, f64::total_cmp).1;
    (med, 1.4826 * mad)
}

/// Fits, then refits on the points whose residual is within [`REJECT_SIGMAS`] robust σ of
/// the median residual, until no point changes side (at most 4 refits). Returns the fit
/// and the number of points left out.
pub(crate) fn robust_fit<T>(
    points: &[Point3],
    fit: impl Fn(&[Point3]) -> Result<T, AnalysisError>,
    residual: impl Fn(&T, &Point3) -> f64,
) -> Result<(T, usize), AnalysisError> {
    let mut current = fit(points)?;
    let mut kept_count = points.len();
    for _ in 0..4 {
        let r: Vec<f64> = points.iter().map(|p| residual(&current, p)).collect();
        let (med, sigma) = median_mad(&r);
        if sigma.is_nan() || sigma <= 0.0 {
            break;
        }
        let keep: Vec<Point3> = points
            .iter()
            .zip(&r)
            .filter(|(_, &x)| (x - med).abs() <= REJECT_SIGMAS * sigma)
            .map(|(p, _)| *p)
            .collect();
        if keep.len() == kept_count {
            break;
        }
        kept_count = keep.len();
        current = fit(&keep)?;
    }
    Ok((current, points.len() - kept_count))
}

/// The frame and the fitted planes, with the thickness and its statistical uncertainty.
pub(crate) struct FrameFit {
    pub frame: PartFrame,
    /// Standard uncertainty of the thickness from the two plane fits.
    pub thickness_u_fit: f64,
}

/// Height along `axis` (from `origin`) at which the line `origin + t·axis` meets the plane.
fn line_plane(origin: &Point3, axis: &Vector3, plane: &PlaneFit) -> Option<f64> {
    let den = axis.dot(&plane.normal);
    (den.abs() > 1e-6).then(|| (plane.point - origin).dot(&plane.normal) / den)
}

/// The fitted top and bottom planes, normals oriented out of the material.
pub(crate) struct Planes {
    pub top: PlaneFit,
    pub bottom: PlaneFit,
    /// Points left out of the two fits as outliers.
    pub rejected: usize,
}

impl Planes {
    /// Whether a point lies at least `margin` below the top and above the bottom plane.
    pub fn inside(&self, p: &Point3, margin: f64) -> bool {
        (self.top.point - p).dot(&self.top.normal) > margin
            && (self.bottom.point - p).dot(&self.bottom.normal) > margin
    }
}

/// Fits the top and bottom planes (robustly), orienting them with the nominal outward
/// normal of the top.
pub(crate) fn fit_planes(
    top: &[Point3],
    bottom: &[Point3],
    nominal_up: &Vector3,
) -> Result<Planes, AnalysisError> {
    let need = 10;
    for (what, pts) in [("top", top), ("bottom", bottom)] {
        if pts.len() < need {
            return Err(AnalysisError::TooFewPoints {
                what: format!("gear {what} plane"),
                got: pts.len(),
                need,
            });
        }
    }
    let plane = |pts: &[Point3]| fit_plane(pts).map_err(AnalysisError::from);
    let signed = |f: &PlaneFit, p: &Point3| (p - f.point).dot(&f.normal);
    let (mut t, rejected_top) = robust_fit(top, plane, signed)?;
    let (mut b, rejected_bottom) = robust_fit(bottom, plane, signed)?;
    if t.normal.dot(nominal_up) < 0.0 {
        t.normal = -t.normal;
    }
    if b.normal.dot(nominal_up) > 0.0 {
        b.normal = -b.normal;
    }
    Ok(Planes {
        top: t,
        bottom: b,
        rejected: rejected_top + rejected_bottom,
    })
}

/// Builds the part frame from the fitted planes and a point of the centre line (the hub
/// axis point or the model's centre).
pub(crate) fn part_frame(
    planes: &Planes,
    centre_point: &Point3,
    model_x: &Vector3,
) -> Result<FrameFit, AnalysisError> {
    let (t, b) = (&planes.top, &planes.bottom);
    let axis = (t.normal - b.normal).normalize();
    let (tt, tb) = match (
        line_plane(centre_point, &axis, t),
        line_plane(centre_point, &axis, b),
    ) {
        (Some(a), Some(c)) => (a, c),
        _ => {
            return Err(AnalysisError::Failed(
                "the top and bottom planes are not transverse to the part axis".into(),
            ))
        }
    };
    let thickness = tt - tb;
    if !(thickness.is_finite() && thickness > 0.0) {
        return Err(AnalysisError::Failed(format!(
            "fitted top and bottom planes give thickness {thickness}"
        )));
    }
    let centre = centre_point + axis * (0.5 * (tt + tb));
    // Uncertainty of each plane's height at the centre line: its offset at the centroid
    // plus the tilt uncertainty times the lateral distance of the centroid from the
    // centre line; divided by cos of the plane's tilt to the axis (≈ 1).
    let height_u = |p: &PlaneFit, t: f64| {
        let foot = centre_point + axis * t;
        let d = p.point - foot;
        let lateral = (d - p.normal * d.dot(&p.normal)).norm();
        (p.offset_sigma.powi(2) + (lateral * p.normal_sigma_rad).powi(2)).sqrt()
            / axis.dot(&p.normal).abs()
    };
    let thickness_u_fit = height_u(t, tt).hypot(height_u(b, tb));
    let mut e1 = model_x - axis * model_x.dot(&axis);
    if e1.norm() < 1e-6 {
        e1 = Vector3::y() - axis * axis.y;
    }
    let e1 = e1.normalize();
    let e2 = axis.cross(&e1);
    Ok(FrameFit {
        frame: PartFrame {
            centre,
            axis,
            e1,
            e2,
            thickness,
        },
        thickness_u_fit,
    })
}

/// How a wall radius was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WallFit {
    /// A least-squares cone evaluated at mid-height.
    Cone,
    /// A least-squares cylinder (the cone fit failed or was ill-conditioned).
    Cylinder,
}

/// A fitted wall: a cone (or a cylinder, half-angle 0) with the uncertainties needed to
/// evaluate its radius at another height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FittedWall {
    pub fit: WallFit,
    /// Axis point nearest the data centroid.
    pub point: Point3,
    /// Unit axis, towards increasing radius for a cone.
    pub direction: Vector3,
    pub radius_at_point: f64,
    pub radius_sigma: f64,
    pub half_angle: f64,
    pub half_angle_sigma: f64,
    pub points: usize,
    /// Points left out as outliers.
    pub rejected: usize,
}

/// A wall radius at mid-height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallRadius {
    /// Radius at mid-height; `u_fit` is the fit's statistical 1σ, `uncertainty` adds the
    /// common surface uncertainty.
    pub radius: Measured,
    /// Fit used.
    pub fit: WallFit,
    /// Cone half-angle (deg), 0 for a cylinder; positive = the radius grows towards the top.
    pub taper_deg: f64,
    /// Points fitted.
    pub points: usize,
    /// Points left out of the fit as outliers.
    pub rejected: usize,
}

/// Fits a cone to a wall, or a cylinder when the cone fit fails or is ill-conditioned
/// (each with the outlier refit of [`robust_fit`]).
pub(crate) fn fit_wall(points: &[Point3], what: &str) -> Result<FittedWall, AnalysisError> {
    if points.len() < MIN_WALL_POINTS {
        return Err(AnalysisError::TooFewPoints {
            what: what.into(),
            got: points.len(),
            need: MIN_WALL_POINTS,
        });
    }
    let cone = |pts: &[Point3]| -> Result<FittedWall, AnalysisError> {
        let c = fit_cone(pts)?;
        let ok = c.half_angle.is_finite()
            && c.half_angle.abs() < MAX_CONE_HALF_ANGLE
            && c.half_angle_sigma.is_finite()
            && c.half_angle_sigma < MAX_CONE_HALF_ANGLE_SIGMA
            && c.radius_sigma.is_finite()
            && c.radius_at_point.is_finite();
        if !ok {
            return Err(AnalysisError::Failed(format!(
                "{what}: ill-conditioned cone fit"
            )));
        }
        Ok(FittedWall {
            fit: WallFit::Cone,
            point: c.point,
            direction: c.direction,
            radius_at_point: c.radius_at_point,
            radius_sigma: c.radius_sigma,
            half_angle: c.half_angle,
            half_angle_sigma: c.half_angle_sigma,
            points: pts.len(),
            rejected: 0,
        })
    };
    let cylinder = |pts: &[Point3]| -> Result<FittedWall, AnalysisError> {
        let c = fit_cylinder(pts)?;
        Ok(FittedWall {
            fit: WallFit::Cylinder,
            point: c.point,
            direction: c.direction,
            radius_at_point: c.radius,
            radius_sigma: c.radius_sigma,
            half_angle: 0.0,
            half_angle_sigma: 0.0,
            points: pts.len(),
            rejected: 0,
        })
    };
    let (mut w, rejected) = match robust_fit(points, cone, FittedWall::residual) {
        Ok(x) => x,
        Err(_) => robust_fit(points, cylinder, FittedWall::residual)?,
    };
    w.rejected = rejected;
    Ok(w)
}

impl FittedWall {
    /// Signed orthogonal distance of a point from the fitted surface (+ outside).
    pub fn residual(&self, p: &Point3) -> f64 {
        let v = p - self.point;
        let a = v.dot(&self.direction);
        let rho = (v - self.direction * a).norm();
        (rho - (self.radius_at_point + a * self.half_angle.tan())) * self.half_angle.cos()
    }

    /// The radius in the mid-height plane of `frame` (⟂ the part axis through the centre),
    /// with its statistical uncertainty; `u_surface` is added in quadrature.
    pub fn at_mid_height(
        &self,
        frame: &PartFrame,
        u_surface: f64,
        what: &str,
    ) -> Result<WallRadius, AnalysisError> {
        let den = self.direction.dot(&frame.axis);
        if den.abs() < 0.5 {
            return Err(AnalysisError::Failed(format!(
                "{what}: the fitted axis is not along the part axis"
            )));
        }
        // Parameter s of the mid-height plane along the fitted axis (from the axis point
        // nearest the data centroid); the cone radius grows by tan ψ per unit of s.
        let s = (frame.centre - self.point).dot(&frame.axis) / den;
        let value = self.radius_at_point + s * self.half_angle.tan();
        // u² = u(R₀)² + (s·u(ψ)/cos²ψ)²: R₀ is taken at the data centroid, where it is
        // nearly uncorrelated with ψ, and s is small (the data span the wall height).
        let u_fit = self
            .radius_sigma
            .hypot(s * self.half_angle_sigma / self.half_angle.cos().powi(2));
        Ok(WallRadius {
            radius: Measured {
                value,
                u_fit,
                uncertainty: u_fit.hypot(u_surface),
            },
            fit: self.fit,
            taper_deg: den.signum() * self.half_angle.to_degrees(),
            points: self.points,
            rejected: self.rejected,
        })
    }
}
