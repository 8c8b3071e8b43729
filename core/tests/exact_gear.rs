//! Making a mesh exact where the LIGA gear's web arms made it split: a window fillet — a
//! 10 µm, 90° cylinder band tangent to the planar arm side (same feature label) and to
//! the web ring (another label) — must come back as one cylinder and the two walls,
//! whichever strip of the band the region growing happens to seed first and whatever the
//! triangle order.
//!
//! Why this is a test: the fillet's strips are equal by design, so which one seeds first
//! was decided by rounding noise in the triangle areas. Seeded on the end strip next to
//! the (already grown) arm side, a region had one smooth neighbour triangle to try a
//! cylinder with — 5 vertices, below the 6 a cylinder fit needs — and stayed a 2-triangle
//! plane. The gear's OBJ came back with 8 such strips (1821 planes instead of 1812).
use mesometry_core::exact::{exact_model_from_mesh, ExactOptions};
use mesometry_core::{Model, Point3, SurfaceGeometry, TriMesh, Vector3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Wall length (µm) on each side of the fillet, fillet radius, height (the gear's
/// dimensions: 10 µm fillets on 150 µm thick walls).
const WALL: f64 = 100.0;
const R: f64 = 10.0;
const H: f64 = 150.0;

/// Open band extruded along z from the polyline: wall A along +x ending at the origin
/// (outward normal −y), a quarter circle of radius [`R`] about (0, R) in segments of
/// `seg_deg` degrees (summing to 90), wall B up from (R, R) (outward normal +x). One quad
/// (two triangles) per polyline segment, counter-clockwise seen from outside. Labels:
/// wall A and the fillet 0 ("web arm"), wall B 1 ("web ring"), as in the gear. Returns
/// the mesh and each triangle's part (0 = A, 1 = fillet, 2 = B).
fn fillet_band(seg_deg: &[f64]) -> (TriMesh, Vec<Option<u32>>, Vec<usize>) {
    let mut path = vec![Point3::new(-WALL, 0.0, 0.0), Point3::new(0.0, 0.0, 0.0)];
    let mut theta = 0.0f64;
    for d in seg_deg {
        theta += d.to_radians();
        path.push(Point3::new(R * theta.sin(), R - R * theta.cos(), 0.0));
    }
    path.push(Point3::new(R, R + WALL, 0.0));
    let mut mesh = TriMesh::default();
    for p in &path {
        mesh.vertices.push(*p);
        mesh.vertices.push(p + Vector3::new(0.0, 0.0, H));
    }
    let mut part = Vec::new();
    for i in 0..path.len() - 1 {
        // Segment i runs from path[i] to path[i + 1]; its part is A for the first, B for
        // the last, the fillet in between.
        let which = if i == 0 {
            0
        } else if i == path.len() - 2 {
            2
        } else {
            1
        };
        let (a, b, c, d) = (
            2 * i as u32,
            2 * i as u32 + 2,
            2 * i as u32 + 3,
            2 * i as u32 + 1,
        );
        for t in [[a, b, c], [a, c, d]] {
            mesh.triangles.push(t);
            mesh.face_ids.push(0);
            part.push(which);
        }
    }
    let labels = part.iter().map(|&p| Some(u32::from(p == 2))).collect();
    (mesh, labels, part)
}

/// The same mesh with its triangles in another order (labels and parts permuted along).
fn shuffled(
    mesh: &TriMesh,
    labels: &[Option<u32>],
    part: &[usize],
    seed: u64,
) -> (TriMesh, Vec<Option<u32>>, Vec<usize>) {
    let mut order: Vec<usize> = (0..mesh.triangles.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let m = TriMesh {
        vertices: mesh.vertices.clone(),
        triangles: order.iter().map(|&t| mesh.triangles[t]).collect(),
        face_ids: vec![0; order.len()],
    };
    (
        m,
        order.iter().map(|&t| labels[t]).collect(),
        order.iter().map(|&t| part[t]).collect(),
    )
}

/// Checks that the exact model is the three designed faces: each part's triangles on one
/// face, planes for the walls, the fillet's cylinder with its radius and axis.
fn check(model: &Model, part: &[usize], what: &str) {
    assert_eq!(
        model.faces.len(),
        3,
        "{what}: {:?}",
        model.face_kind_counts()
    );
    let mut face_of = [u32::MAX; 3];
    for (t, &p) in part.iter().enumerate() {
        let f = model.mesh.face_ids[t];
        if face_of[p] == u32::MAX {
            face_of[p] = f;
        }
        assert_eq!(f, face_of[p], "{what}: part {p} spread over faces");
    }
    for (p, &f) in face_of.iter().enumerate() {
        let s = &model.faces[f as usize].surface;
        match (p, s) {
            (0 | 2, SurfaceGeometry::Plane(_)) => {}
            (1, SurfaceGeometry::Cylinder(c)) => {
                // The vertices lie on the circle up to f64 rounding (~1e-15 · 100 µm); a
                // least-squares cylinder through them recovers the radius and axis far
                // better than 1e-6 µm, while a wrong fit (e.g. across the strips) would be
                // off by micrometres.
                assert!((c.radius - R).abs() < 1e-6, "{what}: radius {}", c.radius);
                assert!(
                    c.placement.axis.cross(&Vector3::z()).norm() < 1e-6,
                    "{what}: axis {:?}",
                    c.placement.axis
                );
                let o = c.placement.origin;
                assert!(
                    o.x.abs() < 1e-6 && (o.y - R).abs() < 1e-6,
                    "{what}: axis through {o:?}"
                );
            }
            _ => panic!("{what}: part {p} became {s:?}"),
        }
    }
}

fn run(mesh: &TriMesh, labels: &[Option<u32>]) -> Model {
    let names = ["web arm".to_string(), "web ring".to_string()];
    // Vertices are exact to f64 rounding; 1e-4 µm is the tolerance the gear's STL is made
    // exact with, and far below the 0.15 µm a fillet strip departs from its neighbour's
    // plane, so no strip can pass for a continuation of a wall.
    let opts = ExactOptions {
        tolerance: 1e-4,
        ..Default::default()
    };
    let (model, report) =
        exact_model_from_mesh(mesh, labels, &names, "fillet", &opts).expect("exact model");
    assert!(report.max_fit_error <= opts.tolerance);
    model
}

/// The end strip next to wall A is the widest (12° against 9.75°), so it seeds first
/// among the fillet's triangles: the case that used to stay a 2-triangle plane.
#[test]
fn fillet_seeded_on_its_end_strip_is_one_cylinder() {
    let mut seg = vec![12.0];
    seg.extend(std::iter::repeat_n(78.0 / 8.0, 8));
    let (mesh, labels, part) = fillet_band(&seg);
    check(
        &run(&mesh, &labels),
        &part,
        "end strip at the arm side widest",
    );
    // The same at the other end (next to wall B, another label).
    seg.reverse();
    let (mesh, labels, part) = fillet_band(&seg);
    check(
        &run(&mesh, &labels),
        &part,
        "end strip at the web ring widest",
    );
}

/// Equal strips (the gear's tessellation): the seed is whichever rounding makes largest;
/// any triangle order gives the same three faces.
#[test]
fn fillet_faces_do_not_depend_on_triangle_order() {
    for n in [5usize, 9, 14] {
        let seg = vec![90.0 / n as f64; n];
        let (mesh, labels, part) = fillet_band(&seg);
        check(&run(&mesh, &labels), &part, &format!("{n} strips"));
        for seed in 0..8 {
            let (m, l, p) = shuffled(&mesh, &labels, &part, seed);
            check(&run(&m, &l), &p, &format!("{n} strips, order {seed}"));
        }
    }
}

/// Without labels the fillet's tangent neighbour on the other side is a plane of the same
/// (absent) label too; the fillet still comes back whole and the walls stay planes.
#[test]
fn unlabelled_fillet_is_one_cylinder() {
    let mut seg = vec![12.0];
    seg.extend(std::iter::repeat_n(78.0 / 8.0, 8));
    let (mesh, _, part) = fillet_band(&seg);
    let opts = ExactOptions {
        tolerance: 1e-4,
        ..Default::default()
    };
    let (model, _) = exact_model_from_mesh(&mesh, &[], &[], "fillet", &opts).expect("exact model");
    check(&model, &part, "unlabelled");
}
