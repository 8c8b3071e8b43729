//! Sampling points on a model's exact surfaces — nominal point clouds for tests,
//! simulations and export.
use crate::cloud::{PointCloud, ScalarField};
use crate::error::CoreError;
use crate::model::Model;
use crate::{Point3, Vector3};

/// Options of [`sample_surface`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleOptions {
    /// Mean distance between neighbouring samples (µm): one sample per `spacing²` of area.
    pub spacing: f64,
    /// Whether to add a `face_id` scalar field (index of the model face of each sample).
    pub face_ids: bool,
}

impl Default for SampleOptions {
    fn default() -> Self {
        SampleOptions { spacing: 2.0, face_ids: true }
    }
}

/// Samples the model's surface with one point per `spacing²` of area, each point lying
/// exactly on its face's surface (a point of the tessellation projected onto the exact
/// surface), with the face's outward normal.
///
/// The sampling is deterministic: an additive-recurrence (R2) low-discrepancy sequence
/// over every triangle, the fractional remainder of each triangle's expected count carried
/// to the next so that the total matches area / spacing².
///
/// # Example
/// ```
/// # use mesometry_core::{Model, TriMesh, Face, Plane, Trim, Point3, Vector3};
/// # use mesometry_core::sample::{sample_surface, SampleOptions};
/// // A single 10 × 10 µm square face, two triangles.
/// let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
/// let mesh = TriMesh {
///     vertices: vec![Point3::new(0.,0.,0.), Point3::new(10.,0.,0.), Point3::new(10.,10.,0.), Point3::new(0.,10.,0.)],
///     triangles: vec![[0, 1, 2], [0, 2, 3]],
///     face_ids: vec![0, 0],
/// };
/// let face = Face::new(plane, false, Trim::Rect { u: [0., 10.], v: [0., 10.] }, None);
/// let model = Model { name: "square".into(), units: Default::default(), faces: vec![face],
///                     features: vec![], mesh, chordal_tolerance: 0.0, analyses: vec![] };
/// let cloud = sample_surface(&model, &SampleOptions { spacing: 1.0, face_ids: false }).unwrap();
/// assert_eq!(cloud.len(), 100);
/// assert!(cloud.points.iter().all(|p| p.z == 0.0));
/// ```
pub fn sample_surface(model: &Model, opts: &SampleOptions) -> Result<PointCloud, CoreError> {
    if !(opts.spacing.is_finite() && opts.spacing > 0.0) {
        return Err(CoreError::InvalidGeometry(format!("sample spacing {} is not positive", opts.spacing)));
    }
    model.validate()?;
    let mesh = &model.mesh;
    let area = mesh.area();
    let expected = area / (opts.spacing * opts.spacing);
    if expected > 5e8 {
        return Err(CoreError::InvalidGeometry(format!(
            "spacing {} µm would give {expected:.3e} samples; choose a larger spacing",
            opts.spacing
        )));
    }
    // R2 sequence constants (Roberts 2018): the plastic number's reciprocal powers.
    const G: f64 = 1.324_717_957_244_746;
    const A1: f64 = 1.0 / G;
    const A2: f64 = 1.0 / (G * G);
    let mut points = Vec::with_capacity(expected as usize + 16);
    let mut normals = Vec::with_capacity(expected as usize + 16);
    let mut ids = Vec::new();
    let mut carry = 0.0;
    let mut seq = 0u64;
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.triangle(t);
        let want = 0.5 * (b - a).cross(&(c - a)).norm() / (opts.spacing * opts.spacing) + carry;
        let n = want.floor();
        carry = want - n;
        let face_index = mesh.face_ids[t] as usize;
        let face = &model.faces[face_index];
        for _ in 0..n as u64 {
            seq += 1;
            let (mut r1, mut r2) = ((0.5 + A1 * seq as f64).fract(), (0.5 + A2 * seq as f64).fract());
            if r1 + r2 > 1.0 {
                (r1, r2) = (1.0 - r1, 1.0 - r2);
            }
            let q: Point3 = a + (b - a) * r1 + (c - a) * r2;
            let pr = face.project(&q);
            let normal: Vector3 = pr.normal;
            points.push(pr.foot_point);
            normals.push(normal);
            if opts.face_ids {
                ids.push(face_index as f64);
            }
        }
    }
    let scalars = if opts.face_ids { vec![ScalarField { name: "face_id".into(), values: ids }] } else { vec![] };
    PointCloud::try_new(points, Some(normals), scalars)
}
