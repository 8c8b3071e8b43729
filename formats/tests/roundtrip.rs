//! Round trips (bit-exact for f64), reads of files written by hand (float PLY, extra
//! properties, CSV, `.ds`), extension dispatch, unit scale and atomic writes.
use mesometry_core::cloud::ScalarField;
use mesometry_core::face::{Trim, TrimCurve, TrimLoop};
use mesometry_core::{
    Cone, Cylinder, Face, Feature, FeatureId, Model, NurbsSurface, Placement, Plane, Point3, PointCloud, Sphere,
    Torus, TriMesh, Units, Vector3,
};
use mesometry_formats::ply::{parse_ply, read_ply, write_ply, PlyEncoding, PlyPrecision, PlyWriteOptions};
use mesometry_formats::{
    ds, read_cloud, read_model_json, write_cloud, write_model_json, xyz, CloudFormat, CloudReadOptions,
    CloudWriteOptions, FormatErrorKind,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// A finite f64 drawn from all of its bit patterns (so every exponent, subnormals and
/// both zeros occur), or one of the awkward values that break naive printing.
fn awkward_f64(rng: &mut ChaCha8Rng) -> f64 {
    const SPECIAL: [f64; 10] =
        [0.0, -0.0, 1.0 / 3.0, 0.1, -2.5e-7, 1e300, -1.7976931348623157e308, 5e-324, 2.2250738585072014e-308, 123456.789];
    if rng.random_bool(0.2) {
        return SPECIAL[rng.random_range(0..SPECIAL.len())];
    }
    loop {
        let v = f64::from_bits(rng.random());
        if v.is_finite() {
            return v;
        }
    }
}

fn awkward_cloud(n: usize, seed: u64) -> PointCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut r = || awkward_f64(&mut rng);
    let points = (0..n).map(|_| Point3::new(r(), r(), r())).collect();
    let normals = (0..n).map(|_| Vector3::new(r(), r(), r())).collect();
    let scalars = vec![
        ScalarField { name: "deviation".into(), values: (0..n).map(|_| r()).collect() },
        ScalarField { name: "face_id".into(), values: (0..n).map(|_| r()).collect() },
    ];
    PointCloud::try_new(points, Some(normals), scalars).unwrap()
}

/// Bitwise equality of every coordinate, normal component and scalar (PartialEq would
/// equate 0.0 with -0.0).
fn assert_bit_exact(a: &PointCloud, b: &PointCloud) {
    assert_eq!(a.len(), b.len());
    for (p, q) in a.points.iter().zip(&b.points) {
        for k in 0..3 {
            assert_eq!(p[k].to_bits(), q[k].to_bits(), "{p:?} vs {q:?}");
        }
    }
    assert_eq!(a.normals.is_some(), b.normals.is_some());
    if let (Some(na), Some(nb)) = (&a.normals, &b.normals) {
        for (p, q) in na.iter().zip(nb) {
            for k in 0..3 {
                assert_eq!(p[k].to_bits(), q[k].to_bits());
            }
        }
    }
    assert_eq!(a.scalars.len(), b.scalars.len());
    for (s, t) in a.scalars.iter().zip(&b.scalars) {
        assert_eq!(s.name, t.name);
        assert!(s.values.iter().zip(&t.values).all(|(x, y)| x.to_bits() == y.to_bits()), "scalar {}", s.name);
    }
}

#[test]
fn xyz_round_trip_is_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = awkward_cloud(2000, 1);
    let p = dir.path().join("c.xyz");
    xyz::write_xyz(&p, &cloud).unwrap();
    assert_bit_exact(&cloud, &xyz::read_xyz(&p).unwrap());
    // Points only, through the dispatcher and the other text extensions.
    let bare = PointCloud::from_points(cloud.points.clone());
    for ext in ["txt", "asc", "csv"] {
        let p = dir.path().join(format!("c.{ext}"));
        write_cloud(&p, &bare, &CloudWriteOptions::default()).unwrap();
        assert_bit_exact(&bare, &read_cloud(&p, &CloudReadOptions::default()).unwrap());
    }
}

#[test]
fn ply_round_trips_are_bit_exact_for_double() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = awkward_cloud(2000, 2);
    for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
        let p = dir.path().join(format!("c-{enc:?}.ply"));
        write_ply(&p, &cloud, &PlyWriteOptions { encoding: enc, precision: PlyPrecision::Double }).unwrap();
        assert_bit_exact(&cloud, &read_ply(&p).unwrap());
    }
    // Default options: binary little-endian double.
    let p = dir.path().join("d.ply");
    write_cloud(&p, &cloud, &CloudWriteOptions::default()).unwrap();
    let head = std::fs::read(&p).unwrap();
    assert!(head.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
    assert!(String::from_utf8_lossy(&head[..400]).contains("property double nz\nproperty double deviation\n"));
}

#[test]
fn float_ply_rounds_each_value_to_nearest_f32() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 500;
    let mut r = || rng.random_range(-1e4..1e4);
    let cloud = PointCloud::try_new(
        (0..n).map(|_| Point3::new(r(), r(), r())).collect(),
        Some((0..n).map(|_| Vector3::new(r(), r(), r())).collect()),
        vec![ScalarField { name: "q".into(), values: (0..n).map(|_| r()).collect() }],
    )
    .unwrap();
    // Independent truth: `as f32` is IEEE round-to-nearest; widening back is exact.
    let expect = |v: f64| v as f32 as f64;
    for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
        let p = dir.path().join(format!("f-{enc:?}.ply"));
        write_ply(&p, &cloud, &PlyWriteOptions { encoding: enc, precision: PlyPrecision::Float }).unwrap();
        let back = read_ply(&p).unwrap();
        for (a, b) in cloud.points.iter().zip(&back.points) {
            for k in 0..3 {
                assert_eq!(expect(a[k]).to_bits(), b[k].to_bits());
            }
        }
        let (na, nb) = (cloud.normals.as_ref().unwrap(), back.normals.as_ref().unwrap());
        assert!(na.iter().zip(nb).all(|(a, b)| (0..3).all(|k| expect(a[k]) == b[k])));
        assert!(cloud.scalars[0].values.iter().zip(&back.scalars[0].values).all(|(a, b)| expect(*a) == *b));
    }
    // Values beyond the float range are refused, and nothing is written.
    let big = PointCloud::from_points(vec![Point3::new(1e39, 0.0, 0.0)]);
    let p = dir.path().join("big.ply");
    let e = write_ply(&p, &big, &PlyWriteOptions { precision: PlyPrecision::Float, ..Default::default() }).unwrap_err();
    assert_eq!(e.kind(), FormatErrorKind::Unwritable);
    assert!(!p.exists());
}

#[test]
fn hand_written_float_ply_with_extra_properties() {
    // ASCII, float coordinates in a non-standard order, integer and float extras, and a
    // face element with a list that must be skipped.
    let ascii = b"ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nelement vertex 3\r\nproperty uchar red\r\n\
property float z\r\nproperty float x\r\nproperty float y\r\nproperty float nx\r\nproperty float ny\r\n\
property float nz\r\nproperty int id\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
255 0.5 0.1 -3 0 0 1 -7\r\n0 1e-3 2 4.25 1 0 0 8\r\n12 3 0 0 0 1 0 2147483647\r\n3 0 1 2\r\n";
    let c = parse_ply(ascii, Path::new("hand.ply")).unwrap();
    assert_eq!(c.len(), 3);
    // 0.1 as a float is 0.100000001490116…: read as f32, widened exactly.
    assert_eq!(c.points[0], Point3::new(0.1f32 as f64, -3.0, 0.5));
    assert_eq!(c.points[1], Point3::new(2.0, 4.25, 1e-3f32 as f64));
    assert_eq!(c.normals.as_ref().unwrap()[1], Vector3::new(1.0, 0.0, 0.0));
    assert_eq!(c.scalars.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["red", "id"]);
    assert_eq!(c.scalar("red").unwrap(), &[255.0, 0.0, 12.0]);
    assert_eq!(c.scalar("id").unwrap(), &[-7.0, 8.0, 2147483647.0]);

    // The same as binary little- and big-endian, bytes laid out here, not by the writer.
    for big in [false, true] {
        let mut b = format!(
            "ply\nformat {} 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
property ushort intensity\nproperty double dev\nend_header\n",
            if big { "binary_big_endian" } else { "binary_little_endian" }
        )
        .into_bytes();
        for (xyz, i, d) in [([1.5f32, -2.0, 1e-7], 65535u16, -0.25f64), ([3.0, 4.0, 5.0], 7, 1.0 / 3.0)] {
            for v in xyz {
                b.extend_from_slice(&if big { v.to_be_bytes() } else { v.to_le_bytes() });
            }
            b.extend_from_slice(&if big { i.to_be_bytes() } else { i.to_le_bytes() });
            b.extend_from_slice(&if big { d.to_be_bytes() } else { d.to_le_bytes() });
        }
        let c = parse_ply(&b, Path::new("hand.ply")).unwrap();
        assert_eq!(c.points[0], Point3::new(1.5, -2.0, 1e-7f32 as f64));
        assert!(c.normals.is_none());
        assert_eq!(c.scalar("intensity").unwrap(), &[65535.0, 7.0]);
        assert_eq!(c.scalar("dev").unwrap(), &[-0.25, 1.0 / 3.0]);
    }
}

#[test]
fn xyz_layouts() {
    let p = Path::new("t.xyz");
    // Seven or more columns: normals plus scalar_0…
    let c = xyz::parse_xyz(b"1 2 3 0 0 1 9 8\n4 5 6 0 1 0 7 6\n", p).unwrap();
    assert_eq!(c.scalars.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["scalar_0", "scalar_1"]);
    assert_eq!(c.scalar("scalar_1").unwrap(), &[8.0, 6.0]);
    // A fields header names columns and allows four; NaN is fine in a scalar column.
    let c = xyz::parse_xyz(b"# fields: x y z intensity\n1 2 3 NaN\n4\t5\t6\t0.5 # trailing comment\n", p).unwrap();
    assert!(c.normals.is_none());
    assert!(c.scalar("intensity").unwrap()[0].is_nan());
    // CSV with spaces around commas and CRLF line ends.
    let c = xyz::parse_xyz(b"1, 2, 3\r\n-4.5e3,5,6\r\n", p).unwrap();
    assert_eq!(c.points[1], Point3::new(-4500.0, 5.0, 6.0));
    // A CSV header row names the columns.
    let c = xyz::parse_xyz(b"X,Y,Z,deviation\n1,2,3,-0.5\n", p).unwrap();
    assert_eq!(c.scalar("deviation").unwrap(), &[-0.5]);
    assert_eq!(c.points[0], Point3::new(1.0, 2.0, 3.0));
    // NaN scalars survive an XYZ round trip.
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("n.xyz");
    xyz::write_xyz(&f, &c.clone()).unwrap();
    assert_eq!(xyz::read_xyz(&f).unwrap(), c);
}

#[test]
fn nist_ds_read_and_write() {
    let dir = tempfile::tempdir().unwrap();
    let c = ds::parse_ds(b"3\n1.5\t-2\t3\n\n4 5 6\n7\t 8 9\n", Path::new("a.ds")).unwrap();
    assert_eq!(c.points, vec![Point3::new(1.5, -2.0, 3.0), Point3::new(4.0, 5.0, 6.0), Point3::new(7.0, 8.0, 9.0)]);
    let cloud = awkward_cloud(300, 4);
    let p = dir.path().join("a.ds");
    write_cloud(&p, &cloud, &CloudWriteOptions::default()).unwrap();
    let back = read_cloud(&p, &CloudReadOptions::default()).unwrap();
    assert_bit_exact(&PointCloud::from_points(cloud.points.clone()), &back);
}

#[test]
fn dispatch_and_unit_scale() {
    assert_eq!(CloudFormat::from_path("a.XYZ").unwrap(), CloudFormat::Xyz);
    assert_eq!(CloudFormat::from_path("a.ds").unwrap(), CloudFormat::NistDs);
    assert_eq!(CloudFormat::from_path("a").unwrap_err().kind(), FormatErrorKind::UnknownFormat);
    let dir = tempfile::tempdir().unwrap();
    let cloud = PointCloud::from_points(vec![Point3::new(1500.0, -250.0, 0.125)]);
    for ext in ["xyz", "ply", "ds"] {
        let p = dir.path().join(format!("mm.{ext}"));
        // Written in millimetres, read back to micrometres: 1500 µm / 1000 = 1.5 mm, and
        // 1.5 · 1000 = 1500 exactly (both are exact in binary at these magnitudes).
        let w = CloudWriteOptions { unit_scale: 1000.0, ..Default::default() };
        write_cloud(&p, &cloud, &w).unwrap();
        let raw = read_cloud(&p, &CloudReadOptions::default()).unwrap();
        assert_eq!(raw.points[0], Point3::new(1.5, -0.25, 0.000125));
        let back = read_cloud(&p, &CloudReadOptions { unit_scale: 1000.0, ..Default::default() }).unwrap();
        assert!((back.points[0] - cloud.points[0]).norm() <= 1e-12 * 1500.0, "{ext}");
    }
    // A format override reads a file whatever its name.
    let p = dir.path().join("points.dat");
    std::fs::write(&p, "1 2 3\n").unwrap();
    let o = CloudReadOptions { format: Some(CloudFormat::Xyz), ..Default::default() };
    assert_eq!(read_cloud(&p, &o).unwrap().len(), 1);
    assert_eq!(read_cloud(&p, &CloudReadOptions::default()).unwrap_err().kind(), FormatErrorKind::UnknownFormat);
    for s in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let o = CloudReadOptions { unit_scale: s, ..Default::default() };
        assert_eq!(read_cloud(&p, &o).unwrap_err().kind(), FormatErrorKind::InvalidOption);
    }
}

#[test]
fn writes_are_atomic() {
    let dir = tempfile::tempdir().unwrap();
    let good = PointCloud::from_points(vec![Point3::new(1.0, 2.0, 3.0)]);
    let bad = PointCloud::from_points(vec![Point3::new(1.0, f64::NAN, 3.0)]);
    for ext in ["xyz", "ply", "ds"] {
        let p = dir.path().join(format!("keep.{ext}"));
        write_cloud(&p, &good, &CloudWriteOptions::default()).unwrap();
        let before = std::fs::read(&p).unwrap();
        // A failing write leaves the existing file untouched.
        assert_eq!(write_cloud(&p, &bad, &CloudWriteOptions::default()).unwrap_err().kind(), FormatErrorKind::Unwritable);
        assert_eq!(std::fs::read(&p).unwrap(), before);
        // A failure in the middle of the payload (point 500 of 1000 cannot be written to
        // float) leaves neither the file nor a temporary behind.
        let mut pts = vec![Point3::new(1.0, 2.0, 3.0); 1000];
        pts[500].x = 1e300;
        let fresh = dir.path().join(format!("fresh.{ext}"));
        let o = CloudWriteOptions { ply: PlyWriteOptions { precision: PlyPrecision::Float, ..Default::default() }, unit_scale: 1e-300, ..Default::default() };
        assert!(write_cloud(&fresh, &PointCloud::from_points(pts), &o).is_err());
        assert!(!fresh.exists());
    }
    // Unwritable scalar names and a missing directory.
    let mut named = good.clone();
    named.scalars.push(ScalarField { name: "two words".into(), values: vec![1.0] });
    assert_eq!(write_cloud(dir.path().join("n.ply"), &named, &CloudWriteOptions::default()).unwrap_err().kind(), FormatErrorKind::Unwritable);
    let e = write_cloud(dir.path().join("no/such/dir/x.xyz"), &good, &CloudWriteOptions::default()).unwrap_err();
    assert_eq!(e.kind(), FormatErrorKind::Io);
    assert!(e.to_string().contains("no/such/dir/x.xyz"), "{e}");
    let left: Vec<String> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    let mut left_sorted = left.clone();
    left_sorted.sort();
    assert_eq!(left_sorted, ["keep.ds", "keep.ply", "keep.xyz"], "no temporaries left: {left:?}");
}

fn placement(o: [f64; 3], axis: [f64; 3], r: [f64; 3]) -> Placement {
    Placement::try_new(Point3::from(o), Vector3::from(axis), Vector3::from(r)).unwrap()
}

/// A model with one face of every surface type, trims of every kind, features with
/// nominal values, and a small mesh.
fn hand_built_model() -> Model {
    let tilted = placement([10.0, -20.0, 30.5], [0.1, 0.2, 0.97], [1.0, 0.0, 0.0]);
    let plane = Plane::from_placement(placement([0.0, 0.0, 150.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]));
    let cyl = Cylinder::try_new(placement([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]), 100.0).unwrap();
    let cone = Cone::try_new(tilted, 275.0, 0.4f64.to_radians()).unwrap();
    let sphere = Sphere::try_new(Placement::identity(), 793.75).unwrap();
    let torus = Torus::try_new(tilted, 200.0, 25.0).unwrap();
    // A rational biquadratic patch (weights ≠ 1, interior knot) — serde only, no evaluation.
    let (cu, cv) = (4, 3);
    let cps: Vec<Point3> =
        (0..cu * cv).map(|k| Point3::new((k / cv) as f64 * 10.0, (k % cv) as f64 * 7.5, ((k * 7) % 5) as f64 / 3.0)).collect();
    let weights: Vec<f64> = (0..cu * cv).map(|k| 1.0 + (k % 3) as f64 * 0.25).collect();
    let nurbs = NurbsSurface::try_new(
        2,
        2,
        vec![0.0, 0.0, 0.0, 0.5, 1.0, 1.0, 1.0],
        vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
        cu,
        cv,
        cps,
        Some(weights),
    )
    .unwrap();
    let outer = TrimLoop::try_new(vec![
        TrimCurve::Line { from: [-50.0, -50.0], to: [50.0, -50.0] },
        TrimCurve::Arc { center: [50.0, 0.0], radius: 50.0, start_angle: -std::f64::consts::FRAC_PI_2, sweep: std::f64::consts::PI },
        TrimCurve::Line { from: [50.0, 50.0], to: [-50.0, 50.0] },
        TrimCurve::Line { from: [-50.0, 50.0], to: [-50.0, -50.0] },
    ])
    .unwrap();
    let hole = TrimLoop::polygon(&[[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0]]).unwrap();
    let rect = |u: [f64; 2], v: [f64; 2]| Trim::Rect { u, v };
    let tau = std::f64::consts::TAU;
    let faces = vec![
        Face::new(plane, false, Trim::Loops { loops: vec![outer, hole] }, Some(FeatureId(0))),
        Face::new(cyl, true, rect([0.0, tau], [0.0, 150.0]), Some(FeatureId(1))),
        Face::new(cone, false, rect([0.0, tau], [-1.0, 161.0]), Some(FeatureId(2))),
        Face::new(sphere, false, rect([0.0, tau], [-1.5, 1.5]), None),
        Face::new(torus, false, rect([0.0, 1.0 / 3.0], [0.0, tau]), Some(FeatureId(2))),
        Face::new(nurbs, true, rect([0.0, 1.0], [0.0, 1.0]), Some(FeatureId(0))),
    ];
    let features = vec![
        Feature::new("top", None).with_nominal("height", 150.0, "um"),
        Feature::new("inner hub", Some("A")).with_nominal("radius", 100.0, "um"),
        Feature::new("web ring", Some("C")).with_nominal("radius", 275.0, "um").with_nominal("sidewall_angle", 0.4, "deg"),
    ];
    let mesh = TriMesh {
        vertices: vec![Point3::new(0.1, 0.2, 0.3), Point3::new(-0.0, 1e-310, 1.0 / 3.0), Point3::new(5.0, 6.0, -7.0)],
        triangles: vec![[0, 1, 2], [2, 1, 0]],
        face_ids: vec![0, 5],
    };
    Model { name: "hand-built".into(), units: Units::Millimetre, faces, features, mesh, chordal_tolerance: 0.05, analyses: vec!["gear".into(), "sidewall".into()] }
}

#[test]
fn model_json_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let m = hand_built_model();
    let p = dir.path().join("m.json");
    write_model_json(&p, &m).unwrap();
    let back = read_model_json(&p).unwrap();
    assert_eq!(back, m);
    // Bitwise: serialising the read-back model gives the same text (PartialEq alone
    // would equate -0.0 and 0.0).
    assert_eq!(serde_json::to_string(&back).unwrap(), serde_json::to_string(&m).unwrap());
    assert!(serde_json::to_string(&m).unwrap().contains("-0.0"));
    // An invalid model is refused on write, and nothing is written.
    let mut bad = m.clone();
    bad.faces[0].feature = Some(FeatureId(9));
    let q = dir.path().join("bad.json");
    assert_eq!(write_model_json(&q, &bad).unwrap_err().kind(), FormatErrorKind::InvalidModel);
    assert!(!q.exists());
}

#[test]
fn documented_example_matches_the_sample_file_and_round_trips() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let sample = read_model_json(root.join("tests/data/good/small_model.json")).unwrap();
    assert_eq!(sample.faces.len(), 3);
    assert!(sample.mesh.check_closed().is_closed_and_oriented());
    assert_eq!(sample.feature_name_of_face(2), Some("outer hub"));
    // The example in docs/model-format.md is this file.
    let doc = std::fs::read_to_string(root.join("../docs/model-format.md")).unwrap();
    let start = doc.find("```json\n").expect("a json block in the doc") + 8;
    let end = start + doc[start..].find("```").unwrap();
    let from_doc = mesometry_formats::model_json::parse_model_json(&doc.as_bytes()[start..end], Path::new("doc")).unwrap();
    assert_eq!(from_doc, sample);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("again.json");
    write_model_json(&p, &sample).unwrap();
    assert_eq!(read_model_json(&p).unwrap(), sample);
}
