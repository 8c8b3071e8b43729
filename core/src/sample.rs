//! Sampling points on a model's exact surfaces — nominal point clouds for tests,
//! simulations and export.
use crate::cloud::{PointCloud, ScalarField};
use crate::error::CoreError;
use crate::face::Face;
use crate::index::TrimIndex;
use crate::model::Model;
use crate::surface::Surface;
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
/// exactly on its face — on the exact surface and within the face's trim — with the
/// face's outward normal: a point of the tessellation projected onto the exact surface,
/// moved to the nearest point of the trim boundary in (u, v) when the projection falls
/// outside the trim (where a chord of a concave trim arc, e.g. a bore's rim, cuts across
/// the boundary).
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
    // Containment through the index's trim structures: a cap of the gear has thousands
    // of trim curves, which a direct winding test would visit for every sample.
    let trims = model.faces.iter().map(TrimIndex::new).collect::<Result<Vec<_>, _>>()?;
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
            let (point, normal) = on_trimmed_face(face, &trims[face_index], &q);
            points.push(point);
            normals.push(normal);
            if opts.face_ids {
                ids.push(face_index as f64);
            }
        }
    }
    let scalars = if opts.face_ids { vec![ScalarField { name: "face_id".into(), values: ids }] } else { vec![] };
    PointCloud::try_new(points, Some(normals), scalars)
}

/// The point of `face` for the tessellation point `q` and its outward normal: the foot
/// point on the exact surface when it lies within the trim, else the nearest trim boundary
/// point in (u, v).
///
/// Why: a triangle of the tessellation spans the chord of a trim arc, not the arc, so
/// near a concave arc (a bore's or a cut-out's rim on a cap) part of it lies beyond the
/// trim — up to the chordal tolerance — and the projection of a point there is on the
/// surface but off the face. Such a sample would stand up to τ off the model's nearest
/// exact point (the neighbouring wall or the edge), not on it. For a plane the parameter
/// plane is isometric, so the boundary point is also the nearest one of the face in 3-D.
fn on_trimmed_face(face: &Face, trim: &TrimIndex, q: &Point3) -> (Point3, Vector3) {
    let pr = face.project(q);
    if !pr.uv.iter().all(|x| x.is_finite()) || trim.locate(pr.uv, face.surface.u_period()).is_some() {
        return (pr.foot_point, pr.normal);
    }
    let uv = face.trim.nearest_boundary(pr.uv, face.surface.u_period());
    let point = face.surface.point_at(uv[0], uv[1]);
    if !point.iter().all(|x| x.is_finite()) {
        return (pr.foot_point, pr.normal);
    }
    let normal = match face.surface.normal_at(uv[0], uv[1]) {
        Some(n) if face.reversed => -n,
        Some(n) => n,
        None => pr.normal, // a singular boundary point (a cone's apex)
    };
    (point, normal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::face::{Trim, TrimCurve, TrimLoop};
    use crate::mesh::TriMesh;
    use crate::shape::Plane;
    use std::f64::consts::PI;

    /// A 20 × 20 µm square in z = 0 with a bore of radius 5 µm, tessellated as the full
    /// square: the samples the triangles put into the bore must come out on its rim.
    #[test]
    fn samples_beyond_the_trim_move_to_its_boundary() {
        let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
        let outer = TrimLoop::polygon(&[[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]]).unwrap();
        // Clockwise: a hole.
        let bore = TrimLoop::try_new(vec![
            TrimCurve::Arc { center: [0.0, 0.0], radius: 5.0, start_angle: 0.0, sweep: -PI },
            TrimCurve::Arc { center: [0.0, 0.0], radius: 5.0, start_angle: -PI, sweep: -PI },
        ])
        .unwrap();
        let face = Face::new(plane, false, Trim::Loops { loops: vec![outer, bore] }, None);
        let mesh = TriMesh {
            vertices: vec![
                Point3::new(-10.0, -10.0, 0.0),
                Point3::new(10.0, -10.0, 0.0),
                Point3::new(10.0, 10.0, 0.0),
                Point3::new(-10.0, 10.0, 0.0),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            face_ids: vec![0, 0],
        };
        let model = Model {
            name: "bored square".into(),
            units: Default::default(),
            faces: vec![face],
            features: vec![],
            mesh,
            chordal_tolerance: 0.0,
            analyses: vec![],
        };
        let cloud = sample_surface(&model, &SampleOptions { spacing: 0.5, face_ids: false }).unwrap();
        assert_eq!(cloud.len(), 1600);
        let normals = cloud.normals.as_ref().unwrap();
        let mut on_rim = 0;
        for (p, n) in cloud.points.iter().zip(normals) {
            let r = p.x.hypot(p.y);
            // Closed-form truth: outside the bore or on its rim, to the rounding of a
            // cos/sin evaluation at radius 5 (a few ulps of 5 µm).
            assert!(r >= 5.0 - 1e-14, "{p:?} lies in the bore (r = {r})");
            assert!(p.x.abs() <= 10.0 && p.y.abs() <= 10.0 && p.z == 0.0, "{p:?}");
            assert_eq!(*n, Vector3::z());
            on_rim += ((r - 5.0).abs() < 1e-14) as usize;
        }
        // The bore covers π·25/400 ≈ 20 % of the square's samples; all are on the rim.
        let expected = 1600.0 * PI * 25.0 / 400.0;
        assert!((on_rim as f64 - expected).abs() < 0.05 * expected, "{on_rim} samples on the rim, expected ≈ {expected:.0}");
    }
}
