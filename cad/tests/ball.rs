//! Calibration ball: exact sphere face, closed tessellation within the chordal bound.
use mesometry_cad::ball::{calibration_ball, BallParams};
use mesometry_cad::CadError;
use mesometry_core::{Point3, Surface, SurfaceGeometry};
use std::f64::consts::PI;

#[test]
fn nominal_ball_is_one_labelled_sphere_face() {
    let m = calibration_ball(&BallParams::default()).unwrap();
    assert_eq!(m.faces.len(), 1);
    match &m.faces[0].surface {
        SurfaceGeometry::Sphere(s) => assert_eq!(s.radius, 1587.5 / 2.0),
        other => panic!("expected a sphere, got {other:?}"),
    }
    assert_eq!(m.feature_name_of_face(0), Some("ball"));
    assert_eq!(m.features[0].nominal("diameter"), Some(1587.5));
    m.validate().unwrap();
}

#[test]
fn tessellation_is_closed_and_within_the_chordal_bound() {
    let c = Point3::new(10.0, -20.0, 30.0);
    let p = BallParams { center: c, ..Default::default() };
    let m = calibration_ball(&p).unwrap();
    let mesh = &m.mesh;
    assert!(mesh.check_closed().is_closed_and_oriented(), "{:?}", mesh.check_closed());
    let r = p.diameter / 2.0;
    let tol = p.chordal_tolerance;
    // Vertices lie on the sphere (to rounding of r ≈ 800 µm: a few ulps).
    for v in &mesh.vertices {
        assert!(((v - c).norm() - r).abs() < 1e-9);
        assert!(m.faces[0].surface.signed_distance(v).abs() < 1e-9);
    }
    // Every triangle's plane lies within the tolerance of the sphere: the distance from the
    // centre to the plane is ≥ r − tol, with the normal pointing away from the centre.
    for t in 0..mesh.triangles.len() {
        let [a, _, _] = mesh.triangle(t);
        let n = mesh.triangle_normal(t).normalize();
        let d = (a - c).dot(&n);
        assert!(d >= r - tol, "triangle {t} is {} deep", r - d);
    }
    // Hence the convex polyhedron lies between the balls of radius r − tol and r.
    let v = mesh.volume();
    let (lo, hi) = (4.0 / 3.0 * PI * (r - tol).powi(3), 4.0 / 3.0 * PI * r.powi(3));
    assert!(v > lo && v < hi, "volume {v} outside [{lo}, {hi}]");
    // The relative shortfall is at most 3·tol/r = 1.9e-4.
    assert!((hi - v) / hi < 3.0 * tol / r);
}

#[test]
fn coarser_tolerance_gives_fewer_triangles_still_bounded() {
    let p = BallParams { chordal_tolerance: 2.0, ..Default::default() };
    let m = calibration_ball(&p).unwrap();
    let fine = calibration_ball(&BallParams::default()).unwrap();
    assert!(m.mesh.triangles.len() < fine.mesh.triangles.len() / 10);
    let r = p.diameter / 2.0;
    let v = m.mesh.volume();
    assert!(v > 4.0 / 3.0 * PI * (r - 2.0).powi(3) && v < 4.0 / 3.0 * PI * r.powi(3));
}

#[test]
fn bad_parameters_are_typed_errors() {
    for p in [
        BallParams { diameter: -1.0, ..Default::default() },
        BallParams { diameter: f64::NAN, ..Default::default() },
        BallParams { chordal_tolerance: 0.0, ..Default::default() },
        BallParams { chordal_tolerance: 1e4, ..Default::default() },
        BallParams { center: Point3::new(f64::INFINITY, 0.0, 0.0), ..Default::default() },
    ] {
        assert!(matches!(calibration_ball(&p), Err(CadError::InvalidParameter(_))), "{p:?}");
    }
}
