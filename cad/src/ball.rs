//! The calibration ball: a sphere of nominal diameter 1/16 in = 1587.5 µm, as used in the
//! reference paper to calibrate the volumetric imaging scale (brass ball bearings).
//!
//! One face on an exact [`Sphere`], tessellated as a UV sphere (latitude rings, pole fans)
//! fine enough that no triangle lies more than the chordal tolerance inside the sphere.
use crate::error::CadError;
use mesometry_core::{Face, Feature, Model, Placement, Point3, Sphere, TriMesh, Trim, Units, Vector3};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Parameters of the calibration ball. `Default` is the 1/16 in ball centred on the origin.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BallParams {
    /// Nominal diameter (µm).
    pub diameter: f64,
    /// Centre (µm).
    pub center: Point3,
    /// Chordal tolerance of the tessellation (µm): every triangle lies within this
    /// distance inside the sphere.
    pub chordal_tolerance: f64,
}

impl Default for BallParams {
    fn default() -> Self {
        BallParams { diameter: 1587.5, center: Point3::origin(), chordal_tolerance: 0.05 }
    }
}

/// Longitude and latitude segment counts of the UV tessellation of a sphere of radius `r`
/// within chordal tolerance `tol`.
///
/// A triangle of the UV grid has its circumscribed circle no larger than half the
/// diagonal of its grid cell; for a cell of angular size Δ×Δ at the equator (smaller
/// elsewhere) that is the angle ψ/2 with ψ = √2·Δ, and the sagitta of a circle of angular
/// radius ψ/2 on the sphere is r·(1 − cos(ψ/2)). Choosing r·(1 − cos(ψ/2)) ≤ tol bounds the
/// depth of every triangle below the sphere.
pub fn uv_sphere_segments(r: f64, tol: f64) -> (usize, usize) {
    let psi = 2.0 * (1.0 - (tol / r).min(1.0)).acos();
    let delta = (psi / 2f64.sqrt()).max(1e-6);
    let n_lat = ((PI / delta).ceil() as usize).max(2);
    let n_lon = ((TAU / delta).ceil() as usize).max(3);
    (n_lon, n_lat)
}

/// Builds the calibration ball model: one face on the exact sphere, feature `ball` with
/// nominal `diameter` and `radius`, a closed outward-oriented UV tessellation.
///
/// # Example
/// ```
/// use mesometry_cad::ball::{calibration_ball, BallParams};
/// let m = calibration_ball(&BallParams::default()).unwrap();
/// assert_eq!(m.faces.len(), 1);
/// assert_eq!(m.features[0].nominal("diameter"), Some(1587.5));
/// assert!(m.mesh.check_closed().is_closed_and_oriented());
/// ```
pub fn calibration_ball(p: &BallParams) -> Result<Model, CadError> {
    if !(p.diameter.is_finite() && p.diameter > 0.0) {
        return Err(CadError::InvalidParameter(format!("ball diameter {} must be positive", p.diameter)));
    }
    if !p.center.iter().all(|c| c.is_finite()) {
        return Err(CadError::InvalidParameter("ball centre must be finite".into()));
    }
    let r = p.diameter / 2.0;
    if !(p.chordal_tolerance.is_finite() && p.chordal_tolerance > 0.0 && p.chordal_tolerance < r) {
        return Err(CadError::InvalidParameter(format!(
            "chordal tolerance {} must be positive and below the radius {r}",
            p.chordal_tolerance
        )));
    }
    let sphere = Sphere::try_new(Placement::try_new(p.center, Vector3::z(), Vector3::x())?, r)?;
    let (n_lon, n_lat) = uv_sphere_segments(r, p.chordal_tolerance);
    let mesh = uv_sphere_mesh(&sphere, n_lon, n_lat, 0);
    let face = Face::new(sphere, false, Trim::Rect { u: [0.0, TAU], v: [-FRAC_PI_2, FRAC_PI_2] }, Some(mesometry_core::FeatureId(0)));
    let model = Model {
        name: "calibration-ball".into(),
        units: Units::Micrometre,
        faces: vec![face],
        features: vec![Feature::new("ball", None)
            .with_nominal("diameter", p.diameter, "um")
            .with_nominal("radius", r, "um")],
        mesh,
        chordal_tolerance: p.chordal_tolerance,
        analyses: ["calibration", "defects"].map(String::from).to_vec(),
    };
    model.validate()?;
    Ok(model)
}

/// UV tessellation of a whole sphere: `n_lat − 1` latitude rings of `n_lon` vertices
/// plus the two poles, triangle fans at the poles, counter-clockwise seen from outside.
/// Every triangle gets face id `face_id`.
pub fn uv_sphere_mesh(s: &Sphere, n_lon: usize, n_lat: usize, face_id: u32) -> TriMesh {
    use mesometry_core::Surface;
    let mut m = TriMesh::default();
    let south = 0u32;
    m.vertices.push(s.point_at(0.0, -FRAC_PI_2));
    for i in 1..n_lat {
        let v = -FRAC_PI_2 + PI * i as f64 / n_lat as f64;
        for j in 0..n_lon {
            m.vertices.push(s.point_at(TAU * j as f64 / n_lon as f64, v));
        }
    }
    let north = m.vertices.len() as u32;
    m.vertices.push(s.point_at(0.0, FRAC_PI_2));
    let ring = |i: usize, j: usize| (1 + (i - 1) * n_lon + j % n_lon) as u32;
    for j in 0..n_lon {
        m.triangles.push([south, ring(1, j + 1), ring(1, j)]);
    }
    for i in 1..n_lat - 1 {
        for j in 0..n_lon {
            let (a, b, c, d) = (ring(i, j), ring(i, j + 1), ring(i + 1, j + 1), ring(i + 1, j));
            m.triangles.push([a, b, c]);
            m.triangles.push([a, c, d]);
        }
    }
    for j in 0..n_lon {
        m.triangles.push([ring(n_lat - 1, j), ring(n_lat - 1, j + 1), north]);
    }
    m.face_ids = vec![face_id; m.triangles.len()];
    m
}
