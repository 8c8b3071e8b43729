//! Helical microspring: NURBS coil against the exact swept tube, closed tessellation.
use mesometry_cad::spring::{helical_spring, SpringParams};
use mesometry_cad::CadError;
use mesometry_core::{Point3, Surface, SurfaceGeometry, SurfaceKind};
use std::f64::consts::{PI, TAU};

/// Distance from `q` to the exact tube of `p`: |dist(q, helix)| − a, with the foot point on
/// the helix found by Newton's method on |q − C(θ)|²/2 from the turn nearest in z.
fn tube_distance(p: &SpringParams, q: &Point3) -> f64 {
    let (r, h) = (p.coil_radius, p.pitch / TAU);
    let d = q - p.base;
    let phi = d.y.atan2(d.x);
    let k = ((d.z / h - phi) / TAU).round();
    let mut t = (phi + TAU * k).clamp(0.0, p.sweep());
    let c = |t: f64| Point3::new(r * t.cos(), r * t.sin(), h * t) + p.base.coords;
    for _ in 0..30 {
        let e = q - c(t);
        let d1 = nalgebra::Vector3::new(-r * t.sin(), r * t.cos(), h);
        let d2 = nalgebra::Vector3::new(-r * t.cos(), -r * t.sin(), 0.0);
        let g = -e.dot(&d1);
        let hss = d1.norm_squared() - e.dot(&d2);
        let step = g / hss;
        t = (t - step).clamp(0.0, p.sweep());
        if step.abs() < 1e-15 {
            break;
        }
    }
    (q - c(t)).norm() - p.wire_radius
}

#[test]
fn spring_faces_features_and_closed_mesh() {
    let p = SpringParams::default();
    let m = helical_spring(&p).unwrap();
    m.validate().unwrap();
    assert_eq!(m.faces.len(), 3);
    assert_eq!(m.faces[0].surface.kind(), SurfaceKind::Nurbs);
    assert_eq!(m.faces[1].surface.kind(), SurfaceKind::Plane);
    assert_eq!(m.faces[2].surface.kind(), SurfaceKind::Plane);
    assert_eq!(m.feature_name_of_face(0), Some("coil"));
    assert_eq!(m.feature_name_of_face(1), Some("end"));
    assert_eq!(m.feature_name_of_face(2), Some("end"));
    let r = m.mesh.check_closed();
    assert!(r.is_closed_and_oriented(), "{r:?}");
}

#[test]
fn coil_vertices_lie_on_the_exact_tube_within_the_fit_bound() {
    let p = SpringParams::default();
    let m = helical_spring(&p).unwrap();
    let bound = p.fit_deviation_bound();
    assert!(bound <= p.fit_tolerance);
    let mut worst: f64 = 0.0;
    for (t, tri) in m.mesh.triangles.iter().enumerate() {
        if m.mesh.face_ids[t] != 0 {
            continue;
        }
        for &v in tri {
            worst = worst.max(tube_distance(&p, &m.mesh.vertices[v as usize]).abs());
        }
    }
    eprintln!("spring: max |coil vertex − exact tube| = {worst:.3e} µm (a-priori bound {bound:.3e})");
    // The vertices are points of the NURBS (evaluated from its Bézier pieces); rounding
    // of coordinates ~10³ µm adds ~1e-12.
    assert!(worst <= bound + 1e-9, "{worst} > {bound}");
}

#[test]
fn caps_are_exact_normal_discs_at_the_helix_ends() {
    let p = SpringParams { turns: 2.5, base: Point3::new(5.0, 6.0, 7.0), ..Default::default() };
    let m = helical_spring(&p).unwrap();
    let (r, h) = (p.coil_radius, p.pitch / TAU);
    for (face, t, sign) in [(1usize, 0.0f64, -1.0), (2, p.sweep(), 1.0)] {
        let SurfaceGeometry::Plane(pl) = &m.faces[face].surface else { panic!("cap is not a plane") };
        let c = p.base + nalgebra::Vector3::new(r * t.cos(), r * t.sin(), h * t);
        let tan = nalgebra::Vector3::new(-r * t.sin(), r * t.cos(), h).normalize() * sign;
        assert!((pl.placement.origin - c).norm() < 1e-9);
        assert!((pl.normal() - tan).norm() < 1e-12);
    }
    // Cap vertices: the centre and a ring of radius a in the cap plane.
    for (t, tri) in m.mesh.triangles.iter().enumerate() {
        let f = m.mesh.face_ids[t] as usize;
        if f == 0 {
            continue;
        }
        let SurfaceGeometry::Plane(pl) = &m.faces[f].surface else { unreachable!() };
        for &v in tri {
            let q = m.mesh.vertices[v as usize];
            assert!(pl.signed_distance(&q).abs() < 1e-9);
            let rr = (q - pl.placement.origin).norm();
            assert!(rr < 1e-9 || (rr - p.wire_radius).abs() < 1e-9, "{rr}");
        }
    }
}

#[test]
fn enclosed_volume_is_the_tube_volume() {
    // Tube formula: a tube of radius a about a curve of length ℓ (a below the curve's
    // radius of curvature) has volume πa²ℓ exactly; the helix has ℓ = sweep·√(R² + h²).
    let p = SpringParams::default();
    let m = helical_spring(&p).unwrap();
    let h = p.pitch / TAU;
    let exact = PI * p.wire_radius.powi(2) * p.sweep() * p.coil_radius.hypot(h);
    let v = m.mesh.volume();
    // The tessellation lies within the chordal tolerance inside the surface, so the volume
    // misses at most area × tol = 2πaℓ·tol, i.e. a relative 2·tol/a (0.8 % here); the NURBS
    // fit adds ≤ 1e-3/25 relative.
    let rel = (exact - v) / exact;
    eprintln!("spring: volume {v:.1} vs πa²ℓ {exact:.1}, relative shortfall {rel:.2e}");
    assert!(rel >= -1e-6 && rel <= 2.0 * p.chordal_tolerance / p.wire_radius, "{rel}");
}

#[test]
fn bad_parameters_are_typed_errors() {
    for p in [
        SpringParams { wire_radius: 0.0, ..Default::default() },
        SpringParams { wire_radius: 250.0, ..Default::default() },
        SpringParams { pitch: 40.0, ..Default::default() }, // turns touch: 2a·L/R ≈ 50.3
        SpringParams { turns: f64::NAN, ..Default::default() },
        SpringParams { fit_tolerance: -1.0, ..Default::default() },
        SpringParams { chordal_tolerance: 30.0, ..Default::default() },
    ] {
        assert!(matches!(helical_spring(&p), Err(CadError::InvalidParameter(_))), "{p:?}");
    }
}

/// Evaluates the coil through mesometry-core's `NurbsSurface::eval` (not the builder's own
/// Bézier evaluation used for the mesh).
#[test]
fn nurbs_coil_evaluates_onto_the_exact_tube() {
    let p = SpringParams::default();
    let m = helical_spring(&p).unwrap();
    let SurfaceGeometry::Nurbs(s) = &m.faces[0].surface else { panic!("coil is not NURBS") };
    let (du, dv) = s.domain();
    let mut worst: f64 = 0.0;
    let (nu, nv) = (4000, 48);
    for i in 0..=nu {
        let u = du[0] + (du[1] - du[0]) * i as f64 / nu as f64;
        for j in 0..nv {
            let v = dv[0] + (dv[1] - dv[0]) * j as f64 / nv as f64;
            let d = s.eval(u, v);
            worst = worst.max(tube_distance(&p, &d.point).abs());
            // Outward normal: away from the wire centre line.
            let n = d.normal().unwrap();
            let (r, h) = (p.coil_radius, p.pitch / TAU);
            let c = Point3::new(r * u.cos(), r * u.sin(), h * u);
            assert!(n.dot(&(d.point - c)) > 0.0);
        }
    }
    eprintln!("spring: max |NURBS − exact tube| = {worst:.3e} µm over {} samples", (nu + 1) * nv);
    assert!(worst <= p.fit_deviation_bound() + 1e-9);
}
