//! Mesh model files (STL, OBJ, glTF/GLB): fixtures written by other software checked
//! against the writer's own report, round trips of our writers with their rounding
//! bounds, cross-checks with independent readers, feature-label sidecars, and hostile
//! input.
use mesometry_core::{Point3, TriMesh, Vector3};
use mesometry_formats::mesh::{
    parse_mesh_bytes, read_feature_labels, read_mesh, write_mesh, write_model_mesh, LabelledMesh,
    MeshReadOptions,
};
use mesometry_formats::{read_model_json, FormatErrorKind, Position};
use std::path::{Path, PathBuf};

fn writers_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/writers")
}

/// 2⁻²⁴: half an ulp of `f32` relative to the value (round to nearest).
const F32_HALF_ULP: f64 = 1.0 / 16_777_216.0;

fn perimeter_sum(m: &TriMesh) -> f64 {
    (0..m.triangles.len())
        .map(|t| {
            let [a, b, c] = m.triangle(t);
            (b - a).norm() + (c - b).norm() + (a - c).norm()
        })
        .sum()
}

fn max_abs_coord(m: &TriMesh) -> f64 {
    m.vertices
        .iter()
        .flat_map(|p| p.iter().map(|c| c.abs()))
        .fold(0.0, f64::max)
}

#[test]
fn fixtures_from_other_writers_match_the_writers_reports() {
    let dir = writers_dir();
    let mut reports: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".report.json"))
        .collect();
    reports.sort();
    assert!(reports.len() >= 8, "{} reports", reports.len());
    let mut kinds = std::collections::BTreeSet::new();
    for rp in &reports {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(rp).unwrap()).unwrap();
        let file = dir.join(r["file"].as_str().unwrap());
        kinds.insert(file.extension().unwrap().to_string_lossy().into_owned());
        let m = read_mesh(&file, &MeshReadOptions::default()).unwrap_or_else(|e| panic!("{e}"));
        // Units: STL/OBJ default to millimetres, glTF is metres.
        let scale = match r["units"].as_str().unwrap() {
            "mm" => 1e3,
            "m" => 1e6,
            u => panic!("unit {u}"),
        };
        assert_eq!(m.unit_scale, scale, "{}", file.display());
        let n = r["triangles"].as_u64().unwrap() as usize;
        assert_eq!(m.mesh.triangles.len(), n, "{}", file.display());
        assert_eq!(m.mesh.face_ids.len(), n);
        let volume = r["volume"].as_f64().unwrap() * scale.powi(3);
        let area = r["area"].as_f64().unwrap() * scale.powi(2);
        // Tolerance: the report is trimesh's on the float64 source; the file holds each
        // coordinate rounded to float32 (≤ |x|·2⁻²⁴ each, so ≤ √3·L·2⁻²⁴ per vertex with
        // L the largest |coordinate|; numpy-stl's ASCII `%.9g` of a float32 is exact,
        // trimesh's OBJ prints 8 decimals, ≤ 5·10⁻⁹ mm, far inside ε below).
        // glTF node transforms are float32 too: a world point R·S·p + t has, besides the
        // rounding of p, each matrix entry rounded (≤ 2⁻²⁴ relative), adding at most
        // ~(3·|R·S|·|p| + |t|)·2⁻²⁴ ≤ 4·L·2⁻²⁴. So every vertex is within ε = 8·L·2⁻²⁴ of the
        // writer's. To first order a vertex displacement ε changes the volume by at most
        // A·ε and a triangle's area by at most ε·perimeter/2; bounds move by at most ε.
        let l = max_abs_coord(&m.mesh);
        let eps = 8.0 * l * F32_HALF_ULP;
        let tol_v = m.mesh.area() * eps;
        let tol_a = 0.5 * perimeter_sum(&m.mesh) * eps;
        let (dv, da) = (m.mesh.volume() - volume, m.mesh.area() - area);
        assert!(
            dv.abs() <= tol_v,
            "{}: volume {} vs {volume} (Δ {dv:e}, tol {tol_v:e})",
            file.display(),
            m.mesh.volume()
        );
        assert!(
            da.abs() <= tol_a,
            "{}: area {} vs {area} (Δ {da:e}, tol {tol_a:e})",
            file.display(),
            m.mesh.area()
        );
        let (lo, hi) = m.mesh.bounds().unwrap();
        let mut db: f64 = 0.0;
        for k in 0..3 {
            let rlo = r["bounds"][0][k].as_f64().unwrap() * scale;
            let rhi = r["bounds"][1][k].as_f64().unwrap() * scale;
            db = db.max((lo[k] - rlo).abs()).max((hi[k] - rhi).abs());
        }
        assert!(
            db <= eps,
            "{}: bounds off by {db:e} µm > {eps:e}",
            file.display()
        );
        if r["watertight"].as_bool().unwrap() {
            let c = m.mesh.check_closed();
            assert!(c.is_closed_and_oriented(), "{}: {c:?}", file.display());
        }
        if let Some(groups) = r.get("groups") {
            let want: Vec<String> = serde_json::from_value(groups.clone()).unwrap();
            assert_eq!(m.groups, want, "{}", file.display());
        }
        if let Some(counts) = r.get("group_triangles") {
            for (g, c) in counts.as_array().unwrap().iter().enumerate() {
                let have = m.mesh.face_ids.iter().filter(|&&f| f == g as u32).count();
                assert_eq!(
                    have as u64,
                    c.as_u64().unwrap(),
                    "{} group {g}",
                    file.display()
                );
            }
        }
        if let Some(vols) = r.get("group_volumes") {
            // Per node volume: the node transform (scale 1.5, rotation) must be applied.
            for (g, v) in vols.as_array().unwrap().iter().enumerate() {
                let sub = TriMesh {
                    vertices: m.mesh.vertices.clone(),
                    triangles: m
                        .mesh
                        .triangles
                        .iter()
                        .zip(&m.mesh.face_ids)
                        .filter(|(_, &f)| f == g as u32)
                        .map(|(t, _)| *t)
                        .collect(),
                    face_ids: vec![],
                };
                let want = v.as_f64().unwrap() * scale.powi(3);
                let dv = sub.volume() - want;
                assert!(
                    dv.abs() <= sub.area() * eps,
                    "{} group {g}: volume Δ {dv:e}",
                    file.display()
                );
            }
        }
        println!(
            "{}: {n} triangles, volume Δ {:.2e} (tol {:.1e}), area Δ {:.2e} (tol {:.1e}), bounds Δ {:.1e} µm (tol {:.1e})",
            r["file"].as_str().unwrap(),
            dv / volume,
            tol_v / volume,
            da / area,
            tol_a / area,
            db,
            eps
        );
    }
    for k in ["stl", "obj", "gltf", "glb"] {
        assert!(kinds.contains(k), "no {k} fixture");
    }
}

#[test]
fn unit_override_scales_the_fixture() {
    let p = writers_dir().join("box_numpy-stl_ascii.stl");
    let mm = read_mesh(&p, &MeshReadOptions::default()).unwrap();
    let inch = read_mesh(
        &p,
        &MeshReadOptions {
            unit_scale: Some(25_400.0),
        },
    )
    .unwrap();
    assert_eq!(inch.unit_scale, 25_400.0);
    // 2 × 3 × 4 box: exactly representable, so exact.
    assert_eq!(mm.mesh.volume(), 24e9);
    assert!((inch.mesh.volume() - 24.0 * 25_400f64.powi(3)).abs() < 1e-9 * inch.mesh.volume());
    let e = read_mesh(
        &p,
        &MeshReadOptions {
            unit_scale: Some(-1.0),
        },
    )
    .unwrap_err();
    assert_eq!(e.kind(), FormatErrorKind::InvalidOption);
}

/// A closed, outward mesh with awkward coordinates: a twisted octahedron-like solid
/// (icosahedron) scaled to a ~1.3 mm part away from the origin, two groups.
fn sample_mesh() -> TriMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let raw = [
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
    ];
    let faces: [[u32; 3]; 20] = [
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
    let c = Vector3::new(1234.5678, -987.654321, 31.4159265);
    let vertices = raw
        .iter()
        .map(|v| Point3::new(v[0], v[1], v[2]) * (650.0 / 1.902_113) + c)
        .collect();
    TriMesh {
        vertices,
        triangles: faces.to_vec(),
        face_ids: (0..20).map(|i| (i >= 10) as u32).collect(),
    }
}

fn corner_error(a: &TriMesh, b: &LabelledMesh, rel: f64) -> f64 {
    assert_eq!(a.triangles.len(), b.mesh.triangles.len());
    let mut worst: f64 = 0.0;
    for t in 0..a.triangles.len() {
        let (pa, pb) = (a.triangle(t), b.mesh.triangle(t));
        for k in 0..3 {
            for c in 0..3 {
                let d = (pa[k][c] - pb[k][c]).abs();
                assert!(
                    d <= rel * pa[k][c].abs(),
                    "triangle {t} corner {k}: {} vs {}",
                    pa[k][c],
                    pb[k][c]
                );
                worst = worst.max(d / pa[k][c].abs().max(f64::MIN_POSITIVE));
            }
        }
    }
    worst
}

#[test]
fn writers_round_trip_within_their_rounding() {
    let m = sample_mesh();
    assert!(m.check_closed().is_closed_and_oriented());
    let names = vec!["upper cap".to_string(), "lower cap".to_string()];
    let dir = tempfile::tempdir().unwrap();
    for (file, scale) in [
        ("a.stl", 1e3),
        ("a.obj", 1e3),
        ("a.gltf", 1e6),
        ("a.glb", 1e6),
        ("b.obj", 25_400.0),
    ] {
        let p = dir.path().join(file);
        write_mesh(&p, &m, &names, scale).unwrap();
        let r = read_mesh(
            &p,
            &MeshReadOptions {
                unit_scale: Some(scale),
            },
        )
        .unwrap();
        // f32 files: each file-unit coordinate x/s is rounded once to f32 (≤ 2⁻²⁴
        // relative), the division and the multiplication back by s add ≤ 2⁻⁵³ each.
        // OBJ: the shortest round-trip decimal of the f64 x/s is read back exactly, so
        // only the two f64 roundings (≤ 2⁻⁵³ each) remain.
        let rel = if file.ends_with(".obj") {
            2.0 * f64::EPSILON / 2.0 + 1e-30
        } else {
            F32_HALF_ULP + f64::EPSILON
        };
        let worst = corner_error(&m, &r, rel);
        println!("{file}: worst relative corner error {worst:.2e} (bound {rel:.2e})");
        assert_eq!(r.mesh.vertices.len(), 12, "{file}: exact weld");
        assert!(r.mesh.check_closed().is_closed_and_oriented(), "{file}");
        if !file.ends_with(".stl") {
            assert_eq!(r.groups, names, "{file}");
            assert_eq!(r.mesh.face_ids, m.face_ids, "{file}");
        } else {
            assert_eq!(r.groups, ["a"]);
        }
    }
}

#[test]
fn independent_readers_read_our_files() {
    let m = sample_mesh();
    let dir = tempfile::tempdir().unwrap();
    let stl = dir.path().join("x.stl");
    write_mesh(&stl, &m, &[], 1e3).unwrap();
    let mut f = std::fs::File::open(&stl).unwrap();
    let s = stl_io::read_stl(&mut f).unwrap();
    assert_eq!(s.faces.len(), 20);
    assert_eq!(s.vertices.len(), 12);
    for (t, face) in s.faces.iter().enumerate() {
        for k in 0..3 {
            let v = s.vertices[face.vertices[k]];
            let p = m.vertices[m.triangles[t][k] as usize] / 1e3;
            for c in 0..3 {
                assert_eq!(v[c], p[c] as f32);
            }
        }
    }
    let obj = dir.path().join("x.obj");
    write_mesh(&obj, &m, &["upper cap".into(), "lower cap".into()], 1e3).unwrap();
    let (models, _) = tobj::load_obj(
        &obj,
        &tobj::LoadOptions {
            single_index: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(models.len(), 2);
    let ntri: usize = models.iter().map(|m| m.mesh.indices.len() / 3).sum();
    assert_eq!(ntri, 20);
    for md in &models {
        for &i in &md.mesh.indices {
            let p = &md.mesh.positions[3 * i as usize..3 * i as usize + 3];
            assert!(m
                .vertices
                .iter()
                .any(|v| (0..3)
                    .all(|c| (v[c] / 1e3 - p[c] as f64).abs() <= 1e-6 * (v[c] / 1e3).abs())));
        }
    }
    // And ours reads a tobj-style polygon file the same as tobj (fan triangulation).
    let quad = dir.path().join("q.obj");
    std::fs::write(&quad, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 0.5 1\no pyramid\nf 4 3 2 1\nf 1 2 5\nf 2/1 3/1 5/1\nf 3//1 4//1 -1//1\nf -5 -1 -2\n").unwrap();
    let ours = read_mesh(
        &quad,
        &MeshReadOptions {
            unit_scale: Some(1.0),
        },
    )
    .unwrap();
    let (tm, _) = tobj::load_obj(
        &quad,
        &tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(ours.mesh.triangles.len(), tm[0].mesh.indices.len() / 3);
    assert_eq!(ours.groups, ["pyramid"]);
    assert!(ours.mesh.check_closed().is_closed_and_oriented());
    // Square pyramid, base 1, height 1: volume 1/3.
    assert!((ours.mesh.volume() - 1.0 / 3.0).abs() < 1e-15);
}

#[test]
fn model_tessellation_exports_one_group_per_feature() {
    let model = read_model_json(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/good/small_model.json"),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let feature_of = |t: usize| {
        model.faces[model.mesh.face_ids[t] as usize]
            .feature
            .map(|f| f.0)
    };
    for (file, scale) in [
        ("m.obj", 1e3),
        ("m.glb", 1e6),
        ("m.gltf", 1e6),
        ("m.stl", 1e3),
    ] {
        let p = dir.path().join(file);
        write_model_mesh(&p, &model).unwrap();
        let r = read_mesh(&p, &MeshReadOptions::default()).unwrap();
        assert_eq!(r.unit_scale, scale);
        let n = model.mesh.triangles.len();
        let rel = if file.ends_with(".obj") { 1e-15 } else { 1e-7 };
        if !file.ends_with(".stl") {
            // Each triangle's group is its face's feature name.
            let mut seen = 0;
            for t in 0..n {
                let want = feature_of(t)
                    .map(|f| model.features[f as usize].name.as_str())
                    .unwrap_or("unlabelled");
                // glTF groups triangles node by node; find the triangle by its corners.
                let k = if file.ends_with(".obj") {
                    t
                } else {
                    (0..n)
                        .find(|&k| {
                            (0..3).all(|c| {
                                (r.mesh.triangle(k)[c] - model.mesh.triangle(t)[c]).norm()
                                    <= rel * 1e4
                            })
                        })
                        .unwrap()
                };
                assert_eq!(
                    r.groups[r.mesh.face_ids[k] as usize], want,
                    "{file} triangle {t}"
                );
                seen += 1;
            }
            assert_eq!(seen, n);
        }
        assert_eq!(r.mesh.triangles.len(), n);
        let dv = (r.mesh.volume() - model.mesh.volume()).abs() / model.mesh.volume();
        assert!(dv < 10.0 * rel, "{file}: volume Δ {dv:e}");
    }
}

#[test]
fn feature_labels_from_ranges_and_groups() {
    let dir = tempfile::tempdir().unwrap();
    let m = sample_mesh();
    let p = dir.path().join("part.obj");
    write_mesh(&p, &m, &["upper cap".into(), "lower cap".into()], 1e3).unwrap();
    let lm = read_mesh(&p, &MeshReadOptions::default()).unwrap();
    let side = dir.path().join("part.labels.json");
    std::fs::write(&side, r#"{"features":[{"name":"bore","triangles":[[0,3],[5,5]]},{"name":"bottom","groups":["lower cap"]}]}"#).unwrap();
    let labels = read_feature_labels(&side).unwrap();
    assert_eq!(labels.names(), ["bore", "bottom"]);
    let f = labels.triangle_features(&lm).unwrap();
    let want: Vec<Option<u32>> = (0..20)
        .map(|t| {
            if t <= 3 || t == 5 {
                Some(0)
            } else if t >= 10 {
                Some(1)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(f, want);
    // Errors name the sidecar.
    let cases = [
        (
            r#"{"features":[{"name":"a","triangles":[[0,20]]}]}"#,
            "passes the mesh's last triangle",
        ),
        (
            r#"{"features":[{"name":"a","groups":["nope"]}]}"#,
            "no group 'nope'",
        ),
        (
            r#"{"features":[{"name":"a","triangles":[[0,12]]},{"name":"b","groups":["lower cap"]}]}"#,
            "claimed by features 'a' and 'b'",
        ),
    ];
    for (text, msg) in cases {
        std::fs::write(&side, text).unwrap();
        let e = read_feature_labels(&side)
            .unwrap()
            .triangle_features(&lm)
            .unwrap_err();
        assert!(e.to_string().contains(msg) && e.path() == side, "{e}");
    }
    let parse_cases = [
        (
            r#"{"features":[{"name":"a","triangles":[[3,1]]}]}"#,
            FormatErrorKind::Malformed,
            Position::Unknown,
        ),
        (
            r#"{"features":[{"name":"a"}]}"#,
            FormatErrorKind::Malformed,
            Position::Unknown,
        ),
        (
            r#"{"features":[{"name":"a","groups":["x"]},{"name":"a","groups":["y"]}]}"#,
            FormatErrorKind::Malformed,
            Position::Unknown,
        ),
        (
            "{\"features\":[{\"name\":\"a\",\n\"triangle\":[[0,1]]}]}",
            FormatErrorKind::Malformed,
            Position::LineColumn {
                line: 2,
                column: 10,
            },
        ),
        (
            "{\"features\":[",
            FormatErrorKind::Truncated,
            Position::LineColumn {
                line: 1,
                column: 13,
            },
        ),
        ("  \n", FormatErrorKind::Empty, Position::Unknown),
    ];
    for (text, kind, pos) in parse_cases {
        std::fs::write(&side, text).unwrap();
        let e = read_feature_labels(&side).unwrap_err();
        assert_eq!((e.kind(), e.position()), (kind, pos), "{text}: {e}");
    }
}

#[test]
fn gltf_negative_determinant_keeps_outward_orientation() {
    // A glTF node mirroring the mesh (scale −1 in x) must reverse the winding.
    let m = sample_mesh();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.gltf");
    write_mesh(&p, &m, &[], 1e6).unwrap();
    let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    for n in doc["nodes"].as_array_mut().unwrap() {
        n["scale"] = serde_json::json!([-1.0, 1.0, 1.0]);
    }
    std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
    let r = read_mesh(&p, &MeshReadOptions::default()).unwrap();
    assert!(r.mesh.check_closed().is_closed_and_oriented());
    assert!(r.mesh.volume() > 0.0);
    assert!((r.mesh.volume() - m.volume()).abs() < 1e-6 * m.volume());
    let (lo, _) = r.mesh.bounds().unwrap();
    assert!(lo.x < -1000.0, "mirrored: {lo:?}");
}

#[test]
fn mesh_readers_never_panic_on_mutations() {
    use rand::{Rng, SeedableRng};
    let m = sample_mesh();
    let dir = tempfile::tempdir().unwrap();
    let mut samples = Vec::new();
    for f in ["a.stl", "a.obj", "a.gltf", "a.glb"] {
        let p = dir.path().join(f);
        write_mesh(&p, &m, &["x".into(), "y".into()], 1e3).unwrap();
        samples.push((f, std::fs::read(&p).unwrap()));
    }
    let ascii: String = std::iter::once("solid s\n".to_string())
        .chain((0..4).map(|t| format!("facet normal 0 0 1\nouter loop\nvertex {t} 0 0\nvertex 1 {t} 0\nvertex 0 1 {t}\nendloop\nendfacet\n")))
        .chain(std::iter::once("endsolid s\n".to_string()))
        .collect();
    samples.push(("b.stl", ascii.into_bytes()));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x6d65_7368);
    let mut errors = 0;
    // MESH_FUZZ_ITERS=1000000 for a long run (the default keeps the suite fast).
    let iters: usize = std::env::var("MESH_FUZZ_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000);
    for iter in 0..iters {
        let (name, data) = &samples[iter % samples.len()];
        let mut d = data.clone();
        match rng.random_range(0..4) {
            0 => d.truncate(rng.random_range(0..=d.len())),
            1 => {
                for _ in 0..rng.random_range(1..6) {
                    let i = rng.random_range(0..d.len());
                    d[i] = rng.random();
                }
            }
            2 => {
                let i = rng.random_range(0..d.len());
                d[i] = b"0123456789-.e9"[rng.random_range(0..14)];
            }
            _ => {
                let i = rng.random_range(0..=d.len());
                d.splice(i..i, b"99999999".iter().copied());
            }
        }
        let p = dir.path().join(name);
        let r = std::panic::catch_unwind(|| {
            parse_mesh_bytes(&d, &p, &MeshReadOptions::default()).map(|_| ())
        });
        match r {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                assert_eq!(e.path(), p);
                errors += 1;
            }
            Err(_) => panic!(
                "{name} reader panicked on mutation {iter}: {:?}",
                String::from_utf8_lossy(&d)
            ),
        }
    }
    println!("mesh mutations: {errors} rejected with an error of {iters}, 0 panics");
    assert!(errors > iters / 4, "{errors}");
}

#[test]
fn ascii_stl_solids_and_gltf_nodes_are_groups_for_labels() {
    let dir = tempfile::tempdir().unwrap();
    let facet = |z: f64| {
        format!("  facet normal 0 0 1\n    outer loop\n      vertex 0 0 {z}\n      vertex 1 0 {z}\n      vertex 0 1 {z}\n    endloop\n  endfacet\n")
    };
    let text = format!(
        "solid top face\n{}{}endsolid top face\nSOLID\n{}ENDSOLID\n",
        facet(1.0),
        facet(2.0),
        facet(3.0)
    );
    let p = dir.path().join("two.stl");
    std::fs::write(&p, text).unwrap();
    let m = read_mesh(&p, &MeshReadOptions::default()).unwrap();
    assert_eq!(m.groups, ["top face", "solid 2"]);
    assert_eq!(m.mesh.face_ids, [0, 0, 1]);
    // Shared corners (0,0,z)… differ in z, so only exact duplicates weld: 9 vertices.
    assert_eq!(m.mesh.vertices.len(), 9);
    assert_eq!(m.mesh.vertices[2], Point3::new(0.0, 1000.0, 1000.0));
    // Labels by glTF node name on the pygltflib fixture (node "sphere_feature", parent
    // "holder" carries no mesh).
    let g = read_mesh(
        &writers_dir().join("icosphere_pygltflib_trs.glb"),
        &MeshReadOptions::default(),
    )
    .unwrap();
    let side = dir.path().join("l.json");
    std::fs::write(
        &side,
        r#"{"features":[{"name":"ball","groups":["sphere_feature"]}]}"#,
    )
    .unwrap();
    let f = read_feature_labels(&side)
        .unwrap()
        .triangle_features(&g)
        .unwrap();
    assert_eq!(f.len(), 320);
    assert!(f.iter().all(|&x| x == Some(0)));
    std::fs::write(
        &side,
        r#"{"features":[{"name":"ball","groups":["holder"]}]}"#,
    )
    .unwrap();
    assert!(read_feature_labels(&side)
        .unwrap()
        .triangle_features(&g)
        .is_err());
}
