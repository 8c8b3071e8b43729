//! Making meshes exact (`mesometry_core::exact`): meshes built here with known geometry —
//! a box, a capped cylinder, a sphere, a dome, a cone frustum — must come back as the
//! faces they were tessellated from, with the surfaces' parameters recovered from the
//! vertices, trims that the model index can use, and feature labels respected.
use mesometry_core::exact::{exact_model_from_mesh, ExactOptions, ExactReport};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::ClosestFace;
use mesometry_core::{Model, Point3, Surface, SurfaceGeometry, TriMesh, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, TAU};

struct Builder {
    mesh: TriMesh,
}

impl Builder {
    fn new() -> Self {
        Builder {
            mesh: TriMesh::default(),
        }
    }
    fn v(&mut self, p: Point3) -> u32 {
        self.mesh.vertices.push(p);
        self.mesh.vertices.len() as u32 - 1
    }
    fn tri(&mut self, a: u32, b: u32, c: u32) {
        self.mesh.triangles.push([a, b, c]);
        self.mesh.face_ids.push(0);
    }
    /// Quad a-b-c-d counter-clockwise seen from outside.
    fn quad(&mut self, a: u32, b: u32, c: u32, d: u32) {
        self.tri(a, b, c);
        self.tri(a, c, d);
    }
    /// Grid of (n+1)² vertices over the parallelogram o + s·e1 + t·e2, triangles oriented
    /// with normal e1 × e2.
    fn grid(&mut self, o: Point3, e1: Vector3, e2: Vector3, n: usize) {
        let base = self.mesh.vertices.len() as u32;
        for j in 0..=n {
            for i in 0..=n {
                self.v(o + e1 * (i as f64 / n as f64) + e2 * (j as f64 / n as f64));
            }
        }
        let id = |i: usize, j: usize| base + (j * (n + 1) + i) as u32;
        for j in 0..n {
            for i in 0..n {
                self.quad(id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            }
        }
    }
    /// Fan closing ring `ring` (counter-clockwise about `normal` when `ccw`) at `centre`.
    fn fan(&mut self, centre: Point3, ring: &[u32], ccw: bool) {
        let c = self.v(centre);
        for k in 0..ring.len() {
            let (a, b) = (ring[k], ring[(k + 1) % ring.len()]);
            if ccw {
                self.tri(c, a, b);
            } else {
                self.tri(c, b, a);
            }
        }
    }
    fn finish(mut self) -> TriMesh {
        self.mesh.weld(1e-9);
        let r = self.mesh.check_closed();
        assert!(r.is_closed_and_oriented(), "test mesh not closed: {r:?}");
        self.mesh
    }
}

/// A w × d × h box, each side a 4 × 4 grid (32 triangles per side).
fn box_mesh(w: f64, d: f64, h: f64) -> TriMesh {
    let mut b = Builder::new();
    let (x, y, z) = (Vector3::x() * w, Vector3::y() * d, Vector3::z() * h);
    let o = Point3::origin();
    b.grid(o, y, x, 4); // bottom, normal −z
    b.grid(o + z, x, y, 4); // top, +z
    b.grid(o, x, z, 4); // front y = 0, normal −y
    b.grid(o + y, z, x, 4); // back, +y
    b.grid(o, z, y, 4); // left x = 0, −x
    b.grid(o + x, y, z, 4); // right, +x
    b.finish()
}

/// Surface of revolution about z through the profile points (radius, z), from bottom to
/// top, `n` segments round, closed by fans at both ends (a zero radius closes at a point).
fn revolve(profile: &[(f64, f64)], n: usize, phase: f64) -> TriMesh {
    let mut b = Builder::new();
    let mut rings: Vec<Vec<u32>> = Vec::new();
    for &(r, z) in profile {
        rings.push(
            (0..n)
                .map(|k| {
                    let a = phase + TAU * k as f64 / n as f64;
                    b.v(Point3::new(r * a.cos(), r * a.sin(), z))
                })
                .collect(),
        );
    }
    for w in rings.windows(2) {
        for k in 0..n {
            let k1 = (k + 1) % n;
            b.quad(w[0][k], w[0][k1], w[1][k1], w[1][k]);
        }
    }
    let (first, last) = (&rings[0], &rings[rings.len() - 1]);
    b.fan(Point3::new(0.0, 0.0, profile[0].1), first, false);
    b.fan(
        Point3::new(0.0, 0.0, profile[profile.len() - 1].1),
        last,
        true,
    );
    b.finish()
}

/// Icosphere of radius `r` about `c`, subdivided `level` times, vertices on the sphere.
fn icosphere(c: Point3, r: f64, level: usize) -> TriMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<Vector3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p| Vector3::new(p[0], p[1], p[2]).normalize())
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..level {
        let mut mid = std::collections::HashMap::new();
        let mut m = |a: u32, b: u32, v: &mut Vec<Vector3>| {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                v.push(((v[a as usize] + v[b as usize]) * 0.5).normalize());
                v.len() as u32 - 1
            })
        };
        let mut g = Vec::new();
        for [a, b, cc] in f {
            let (ab, bc, ca) = (m(a, b, &mut v), m(b, cc, &mut v), m(cc, a, &mut v));
            g.extend([[a, ab, ca], [b, bc, ab], [cc, ca, bc], [ab, bc, ca]]);
        }
        f = g;
    }
    let n = f.len();
    let mesh = TriMesh {
        vertices: v.iter().map(|d| c + d * r).collect(),
        triangles: f,
        face_ids: vec![0; n],
    };
    assert!(mesh.check_closed().is_closed_and_oriented());
    mesh
}

fn run(mesh: &TriMesh, opts: &ExactOptions) -> (Model, ExactReport) {
    let (model, report) = exact_model_from_mesh(mesh, &[], &[], "test", opts).expect("exact model");
    model.validate().expect("valid model");
    assert_eq!(model.mesh.triangles.len(), mesh.triangles.len());
    (model, report)
}

fn kinds(report: &ExactReport) -> Vec<(String, usize)> {
    report
        .faces_by_kind
        .iter()
        .map(|(k, v)| (k.clone(), *v))
        .collect()
}

fn k(list: &[(&str, usize)]) -> Vec<(String, usize)> {
    list.iter().map(|(a, b)| (a.to_string(), *b)).collect()
}

#[test]
fn box_becomes_six_planes_with_working_trims() {
    let mesh = box_mesh(100.0, 60.0, 40.0);
    let (model, report) = run(&mesh, &ExactOptions::default());
    println!("box: {report:?}");
    assert_eq!(kinds(&report), k(&[("plane", 6)]));
    // The vertices are exact; the plane fit is exact to rounding.
    assert!(report.max_fit_error < 1e-10, "{}", report.max_fit_error);
    assert_eq!(report.approximate_trims, 0);
    // Every face is labelled by its own generated feature.
    let names: Vec<&str> = model.features.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names.len(), 6);
    assert!(names.contains(&"plane 0") && names.contains(&"plane 5"));
    // Exact-surface queries: inside a face, and beyond the edge of the top face.
    let index = ModelIndex::new(&model).expect("index");
    let c = index
        .closest(&Point3::new(50.0, 30.0, 42.0), f64::INFINITY)
        .unwrap();
    assert!((c.signed_distance - 2.0).abs() < 1e-12 && !c.on_boundary);
    // 3 µm beyond x = 100, 4 µm above the top: the nearest point is the edge, at 5 µm.
    let c = index
        .closest(&Point3::new(103.0, 30.0, 44.0), f64::INFINITY)
        .unwrap();
    assert!((c.signed_distance - 5.0).abs() < 1e-12, "{c:?}");
    assert!((c.foot_point - Point3::new(100.0, 30.0, 40.0)).norm() < 1e-12);
    // Inside the material, nearest the top.
    let c = index
        .closest(&Point3::new(50.0, 30.0, 39.0), f64::INFINITY)
        .unwrap();
    assert!((c.signed_distance + 1.0).abs() < 1e-12);
}

#[test]
fn capped_cylinder_becomes_one_cylinder_and_two_planes() {
    let (r, h, n) = (100.0, 50.0, 64);
    let profile: Vec<(f64, f64)> = (0..=3).map(|i| (r, h * i as f64 / 3.0)).collect();
    let mesh = revolve(&profile, n, 0.3);
    let (model, report) = run(&mesh, &ExactOptions::default());
    println!("cylinder: {report:?}");
    assert_eq!(kinds(&report), k(&[("cylinder", 1), ("plane", 2)]));
    let cyl = model
        .faces
        .iter()
        .find_map(|f| match &f.surface {
            SurfaceGeometry::Cylinder(c) => Some((c, f)),
            _ => None,
        })
        .unwrap();
    // The polygon's vertices lie ON the circle, so the least-squares vertex fit recovers
    // R itself — not R − k·sagitta as a fit to points spread over the facets would
    // (sagitta R(1 − cos π/n) = 0.12 µm here). Only rounding remains: the fit converges
    // to ~1e-12 relative, 1e-9 µm leaves a margin of 10.
    assert!((cyl.0.radius - r).abs() < 1e-9, "radius {}", cyl.0.radius);
    assert!(cyl.0.placement.axis.z.abs() > 1.0 - 1e-12);
    let axis_point = cyl.0.placement.origin;
    assert!(axis_point.x.hypot(axis_point.y) < 1e-9);
    assert!(
        !cyl.1.reversed,
        "a boss's cylinder has its natural normal outward"
    );
    assert!(report.max_fit_error < 1e-9);
    assert_eq!(report.approximate_trims, 0);
    // The trim: the band of the full circle between z = 0 and z = h (a seam-joined loop).
    let face = cyl.1;
    for (a, z, inside) in [
        (0.0, 25.0, true),
        (3.0, 1.0, true),
        (-3.1, 49.0, true),
        (1.0, 51.0, false),
        (2.0, -1.0, false),
    ] {
        let p = Point3::new(r * f64::cos(a), r * f64::sin(a), z);
        let uv = face.surface.project(&p).uv;
        assert_eq!(face.contains_uv(uv), inside, "angle {a}, z {z}");
    }
    let index = ModelIndex::new(&model).expect("index");
    // On the wall, 2 µm out: exact cylinder distance, not the facet's.
    let c = index
        .closest(
            &Point3::new(102.0 * 0.2f64.cos(), 102.0 * 0.2f64.sin(), 20.0),
            f64::INFINITY,
        )
        .unwrap();
    assert!((c.signed_distance - 2.0).abs() < 1e-9, "{c:?}");
    // Beyond the top rim, outside: distance to the rim circle.
    let c = index
        .closest(&Point3::new(103.0, 0.0, h + 4.0), f64::INFINITY)
        .unwrap();
    assert!((c.signed_distance - 5.0).abs() < 1e-9, "{c:?}");
}

#[test]
fn bore_cylinder_is_reversed() {
    // A tube: outer r = 100, inner r = 60, both 64-gons, height 30 — 2 cylinders, 2 annuli.
    let mut b = Builder::new();
    let n = 64;
    let ring = |b: &mut Builder, r: f64, z: f64| -> Vec<u32> {
        (0..n)
            .map(|k| {
                b.v(Point3::new(
                    r * (TAU * k as f64 / n as f64).cos(),
                    r * (TAU * k as f64 / n as f64).sin(),
                    z,
                ))
            })
            .collect()
    };
    let (o0, o1, i0, i1) = (
        ring(&mut b, 100.0, 0.0),
        ring(&mut b, 100.0, 30.0),
        ring(&mut b, 60.0, 0.0),
        ring(&mut b, 60.0, 30.0),
    );
    for k in 0..n {
        let k1 = (k + 1) % n;
        b.quad(o0[k], o0[k1], o1[k1], o1[k]); // outer wall, outward
        b.quad(i0[k1], i0[k], i1[k], i1[k1]); // bore wall, normal towards the axis
        b.quad(o1[k], o1[k1], i1[k1], i1[k]); // top annulus, +z
        b.quad(o0[k1], o0[k], i0[k], i0[k1]); // bottom annulus, −z
    }
    let mesh = b.finish();
    let (model, report) = run(&mesh, &ExactOptions::default());
    println!("tube: {report:?}");
    assert_eq!(kinds(&report), k(&[("cylinder", 2), ("plane", 2)]));
    let index = ModelIndex::new(&model).expect("index");
    // In the bore (outside the material), 2 µm from the bore wall: +2 µm.
    let c = index
        .closest(&Point3::new(58.0, 0.0, 15.0), f64::INFINITY)
        .unwrap();
    assert!((c.signed_distance - 2.0).abs() < 1e-9, "{c:?}");
    // In the material, 5 µm from the bore and 2 µm below the top: the top wins, −2 µm.
    let c = index
        .closest(&Point3::new(0.0, 65.0, 28.0), f64::INFINITY)
        .unwrap();
    assert!((c.signed_distance + 2.0).abs() < 1e-9, "{c:?}");
    // The top annulus trim: a point above the bore is not on the top face.
    let top = model
        .faces
        .iter()
        .find(|f| matches!(f.surface, SurfaceGeometry::Plane(p) if p.placement.axis.z > 0.5))
        .unwrap();
    let uv = |p: Point3| top.surface.project(&p).uv;
    assert!(top.contains_uv(uv(Point3::new(80.0, 0.0, 30.0))));
    assert!(!top.contains_uv(uv(Point3::new(10.0, 5.0, 30.0))));
    assert!(!top.contains_uv(uv(Point3::new(110.0, 5.0, 30.0))));
}

#[test]
fn icosphere_becomes_one_sphere() {
    let c = Point3::new(10.0, -20.0, 5.0);
    let mesh = icosphere(c, 200.0, 3);
    let (model, report) = run(&mesh, &ExactOptions::default());
    println!("sphere: {report:?}");
    assert_eq!(kinds(&report), k(&[("sphere", 1)]));
    let SurfaceGeometry::Sphere(s) = &model.faces[0].surface else {
        panic!()
    };
    // Vertices on the sphere: radius and centre to rounding.
    assert!(
        (s.radius - 200.0).abs() < 1e-9 && (s.center() - c).norm() < 1e-9,
        "{s:?}"
    );
    let index = ModelIndex::new(&model).expect("index");
    for d in [
        Vector3::new(1.0, 2.0, 3.0),
        Vector3::new(0.0, 0.0, -1.0),
        Vector3::new(-1.0, 0.0, 0.0),
    ] {
        let p = c + d.normalize() * 203.0;
        let q = index.closest(&p, f64::INFINITY).unwrap();
        assert!(
            (q.signed_distance - 3.0).abs() < 1e-9 && !q.on_boundary,
            "{q:?}"
        );
    }
}

#[test]
fn dome_becomes_sphere_cap_and_disc() {
    // Hemisphere r = 100 on the plane z = 0; latitude rings, pole fan, disc fan at the base.
    let r = 100.0;
    let profile: Vec<(f64, f64)> = (0..=12)
        .map(|i| i as f64 * FRAC_PI_2 / 12.0)
        .map(|lat| (r * lat.cos(), r * lat.sin()))
        .collect();
    // The last ring (latitude 90°) has radius ~0: the weld collapses it to the pole.
    let mesh = revolve(&profile, 48, 0.0);
    let (model, report) = run(&mesh, &ExactOptions::default());
    println!("dome: {report:?}");
    assert_eq!(kinds(&report), k(&[("plane", 1), ("sphere", 1)]));
    let (sph, face) = model
        .faces
        .iter()
        .find_map(|f| match &f.surface {
            SurfaceGeometry::Sphere(s) => Some((s, f)),
            _ => None,
        })
        .unwrap();
    assert!((sph.radius - r).abs() < 1e-9 && sph.center().coords.norm() < 1e-9);
    // The cap's trim closes through the pole: points above the equator are inside, below
    // outside.
    for (lat, lon, inside) in [
        (0.5, 0.1, true),
        (1.5, 2.0, true),
        (0.05, -2.5, true),
        (-0.2, 1.0, false),
        (-1.2, 3.0, false),
    ] {
        let p = Point3::new(
            r * f64::cos(lat) * f64::cos(lon),
            r * f64::cos(lat) * f64::sin(lon),
            r * f64::sin(lat),
        );
        let uv = face.surface.project(&p).uv;
        assert_eq!(face.contains_uv(uv), inside, "lat {lat} lon {lon}");
    }
    let index = ModelIndex::new(&model).expect("index");
    let q = index
        .closest(&Point3::new(0.0, 0.0, 104.0), f64::INFINITY)
        .unwrap();
    assert!((q.signed_distance - 4.0).abs() < 1e-9, "{q:?}");
}

#[test]
fn cone_frustum_becomes_cone_and_two_planes() {
    // r from 100 at z = 0 to 60 at z = 80: half-angle atan(40/80), narrowing upwards.
    let profile: Vec<(f64, f64)> = (0..=4)
        .map(|i| (100.0 - 10.0 * i as f64, 20.0 * i as f64))
        .collect();
    let mesh = revolve(&profile, 72, 0.1);
    let (model, report) = run(&mesh, &ExactOptions::default());
    println!("cone: {report:?}");
    assert_eq!(kinds(&report), k(&[("cone", 1), ("plane", 2)]));
    let SurfaceGeometry::Cone(c) = model
        .faces
        .iter()
        .find(|f| matches!(f.surface, SurfaceGeometry::Cone(_)))
        .unwrap()
        .surface
    else {
        panic!()
    };
    // Vertices on the cone: angle and apex to rounding (apex at z = 200 on the axis).
    let alpha = (40.0f64 / 80.0).atan();
    assert!(
        (c.half_angle.abs() - alpha).abs() < 1e-9,
        "{}",
        c.half_angle
    );
    let apex = c.apex().unwrap();
    assert!(
        (apex - Point3::new(0.0, 0.0, 200.0)).norm() < 1e-7,
        "{apex:?}"
    );
    let index = ModelIndex::new(&model).expect("index");
    // 3 µm out from the wall at mid-height, along the wall normal.
    let n = Vector3::new(alpha.cos(), 0.0, alpha.sin());
    let p = Point3::new(80.0, 0.0, 40.0) + n * 3.0;
    let q = index.closest(&p, f64::INFINITY).unwrap();
    assert!((q.signed_distance - 3.0).abs() < 1e-9, "{q:?}");
}

#[test]
fn triangle_soup_is_welded_to_the_same_result() {
    // An STL repeats every vertex per triangle.
    let mesh = box_mesh(100.0, 60.0, 40.0);
    let mut soup = TriMesh::default();
    for t in 0..mesh.triangles.len() {
        let b = soup.vertices.len() as u32;
        soup.vertices.extend(mesh.triangle(t));
        soup.triangles.push([b, b + 1, b + 2]);
        soup.face_ids.push(0);
    }
    let (_, report) = run(&soup, &ExactOptions::default());
    assert_eq!(kinds(&report), k(&[("plane", 6)]));
    assert_eq!(report.vertices, mesh.vertices.len());
}

#[test]
fn feature_labels_are_respected() {
    let mesh = box_mesh(100.0, 60.0, 40.0);
    // Top face: triangles 32..64. Label its first half "pad", the second "rest"; the
    // others "body".
    let names: Vec<String> = ["body", "pad", "rest"].map(String::from).to_vec();
    let labels: Vec<Option<u32>> = (0..mesh.triangles.len())
        .map(|t| match t {
            32..=47 => Some(1),
            48..=63 => Some(2),
            _ => Some(0),
        })
        .collect();
    let (model, report) =
        exact_model_from_mesh(&mesh, &labels, &names, "labelled", &ExactOptions::default())
            .unwrap();
    // The top is split at the label boundary: 7 planes.
    assert_eq!(kinds(&report), k(&[("plane", 7)]));
    assert_eq!(model.features.len(), 3);
    for (t, l) in labels.iter().enumerate() {
        let face = model.mesh.face_ids[t] as usize;
        assert_eq!(model.faces[face].feature.map(|f| f.0), *l, "triangle {t}");
    }
    assert_eq!(
        model
            .faces_of_feature(model.feature_id("pad").unwrap())
            .count(),
        1
    );
    assert_eq!(
        model
            .faces_of_feature(model.feature_id("body").unwrap())
            .count(),
        5
    );
    ModelIndex::new(&model).expect("index");
    // Partly labelled: unlabelled faces get generated features that do not clash.
    let names2: Vec<String> = vec!["plane 0".into()];
    let labels2: Vec<Option<u32>> = (0..mesh.triangles.len())
        .map(|t| (t < 32).then_some(0))
        .collect();
    let (m2, _) =
        exact_model_from_mesh(&mesh, &labels2, &names2, "partly", &ExactOptions::default())
            .unwrap();
    m2.validate().unwrap();
    assert_eq!(m2.features.len(), 6);
}

#[test]
fn noisy_and_ill_meshes_do_not_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // Vertex noise of ±1 µm against a 0.5 µm tolerance on the capped cylinder.
    let profile: Vec<(f64, f64)> = (0..=3).map(|i| (100.0, 50.0 * i as f64 / 3.0)).collect();
    let mut mesh = revolve(&profile, 64, 0.0);
    for p in &mut mesh.vertices {
        *p += Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
    }
    let (model, report) = run(&mesh, &ExactOptions::default());
    assert!(report.max_fit_error <= 0.5, "{}", report.max_fit_error);
    ModelIndex::new(&model).expect("index");
    // Degenerate triangles (collinear, repeated vertices), a flipped triangle, a dangling
    // triangle and a duplicated one.
    let mut ill = box_mesh(100.0, 60.0, 40.0);
    let a = ill.vertices.len() as u32;
    ill.vertices.extend([
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(50.0, 0.0, 0.0),
        Point3::new(100.0, 0.0, 0.0),
    ]);
    ill.vertices.push(Point3::new(300.0, 300.0, 300.0));
    ill.triangles.extend([
        [a, a + 1, a + 2],
        [a, a, a + 1],
        [a + 3, a + 3, a + 3],
        [0, 1, a + 3],
    ]);
    let first = ill.triangles[0];
    ill.triangles.push([first[0], first[2], first[1]]);
    ill.triangles.push(first);
    ill.face_ids = vec![0; ill.triangles.len()];
    let (model, report) = run(&ill, &ExactOptions::default());
    println!("ill: {report:?}");
    assert!(report.unfitted_triangles >= 1);
    ModelIndex::new(&model).expect("index");
    // Random triangle soup.
    let soup = TriMesh {
        vertices: (0..60)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random()) * 100.0)
            .collect(),
        triangles: (0..40)
            .map(|_| {
                [
                    rng.random_range(0..60),
                    rng.random_range(0..60),
                    rng.random_range(0..60),
                ]
            })
            .collect(),
        face_ids: vec![0; 40],
    };
    let (model, _) = run(&soup, &ExactOptions::default());
    model.validate().unwrap();
}

#[test]
fn bad_input_is_a_typed_error() {
    let mesh = box_mesh(10.0, 10.0, 10.0);
    let o = ExactOptions::default();
    assert!(exact_model_from_mesh(&TriMesh::default(), &[], &[], "x", &o).is_err());
    let mut nan = mesh.clone();
    nan.vertices[0].x = f64::NAN;
    assert!(exact_model_from_mesh(&nan, &[], &[], "x", &o).is_err());
    let mut oob = mesh.clone();
    oob.triangles[0][1] = 10_000;
    assert!(exact_model_from_mesh(&oob, &[], &[], "x", &o).is_err());
    assert!(exact_model_from_mesh(&mesh, &[Some(0)], &["a".into()], "x", &o).is_err());
    let labels = vec![Some(3); mesh.triangles.len()];
    assert!(exact_model_from_mesh(&mesh, &labels, &["a".into()], "x", &o).is_err());
    let labels = vec![Some(0); mesh.triangles.len()];
    assert!(exact_model_from_mesh(&mesh, &labels, &["a".into(), "a".into()], "x", &o).is_err());
    for bad in [
        ExactOptions {
            tolerance: 0.0,
            ..o
        },
        ExactOptions {
            tolerance: f64::NAN,
            ..o
        },
        ExactOptions {
            angle_deg: 0.0,
            ..o
        },
        ExactOptions {
            weld_tolerance: -1.0,
            ..o
        },
    ] {
        assert!(exact_model_from_mesh(&mesh, &[], &[], "x", &bad).is_err());
    }
}

#[test]
fn curved_faces_below_min_triangles_stay_planar() {
    // The capped cylinder has 384 wall triangles; asking for 1000 refuses the cylinder, so
    // the wall stays planar facets, each holding its vertices within the tolerance.
    let profile: Vec<(f64, f64)> = (0..=3).map(|i| (100.0, 50.0 * i as f64 / 3.0)).collect();
    let mesh = revolve(&profile, 64, 0.0);
    let opts = ExactOptions {
        min_triangles: 1000,
        ..Default::default()
    };
    let (model, report) = run(&mesh, &opts);
    assert_eq!(report.faces_by_kind.keys().collect::<Vec<_>>(), ["plane"]);
    // 64 facet columns (3 coplanar quads each), 5.625° apart. The vertex lines of k
    // adjacent columns span R(cos(θ_in) − cos(θ_out)) across the plane midway between:
    // two columns 100(1 − cos 5.625°) = 0.48 µm (±0.24), three 100(cos 2.8125° −
    // cos 8.4375°) = 0.96 µm (±0.48, still within 0.5), four 100(1 − cos 11.25°) = 1.92 µm
    // (±0.96). So at most three columns per plane: 22 (⌈64/3⌉) to 64 wall planes.
    assert!(
        (2 + 22..=2 + 64).contains(&report.faces),
        "{} faces",
        report.faces
    );
    assert!(report.max_fit_error <= 0.5);
    ModelIndex::new(&model).expect("index");
}
