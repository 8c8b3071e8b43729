//! E57 and PCD clouds: files written by independent software (pye57/libE57Format, Open3D)
//! read back with the writer's own report as the truth, closed-form checks of the spherical
//! conversion and pose, round trips, hand-built records of every PCD type, and a seeded
//! mutation run asserting no panic.
use mesometry_core::cloud::ScalarField;
use mesometry_core::{Point3, PointCloud, Vector3};
use mesometry_formats::{
    pcd, read_cloud, write_cloud, CloudFormat, CloudReadOptions, CloudWriteOptions, FormatErrorKind,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

fn clouds_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/clouds")
}

fn report(name: &str) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(clouds_dir().join(format!("{name}.json"))).unwrap(),
    )
    .unwrap()
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    std::array::from_fn(|i| v[i].as_f64().unwrap())
}

fn bounds_and_centroid(c: &PointCloud) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let (lo, hi) = c.bounds().unwrap();
    let sum = c.points.iter().fold(Vector3::zeros(), |a, p| a + p.coords);
    let m = sum / c.len() as f64;
    ([lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z], [m.x, m.y, m.z])
}

fn assert_close(what: &str, got: [f64; 3], want: [f64; 3], tol: f64) {
    for i in 0..3 {
        assert!(
            (got[i] - want[i]).abs() <= tol,
            "{what}[{i}]: {} vs {} (tolerance {tol})",
            got[i],
            want[i]
        );
    }
}

#[test]
fn e57_from_pye57_matches_the_writers_report() {
    let path = clouds_dir().join("gear-two-scans.e57");
    let r = report("gear-two-scans.e57");
    let c = read_cloud(&path, &CloudReadOptions::default()).unwrap();
    // Both scans, the 5 records flagged invalid dropped.
    assert_eq!(c.len() as u64, r["points"].as_u64().unwrap());
    let scans = r["scans"].as_array().unwrap();
    let per_scan: Vec<usize> = (0..2)
        .map(|k| {
            c.scalar("scan")
                .unwrap()
                .iter()
                .filter(|&&s| s == k as f64)
                .count()
        })
        .collect();
    assert_eq!(
        per_scan,
        [
            scans[0]["valid"].as_u64().unwrap() as usize,
            scans[1]["valid"].as_u64().unwrap() as usize
        ]
    );
    // Metres by the specification → µm. Both readers widen the same float32 values and
    // apply the same pose in double precision; coordinates are ≤ 4 mm, so the two
    // computations differ by a few ulp of 4e-3 m ≈ 1e-18 m = 1e-12 µm. 1e-9 µm leaves a
    // factor 1000 for the different order of operations (quaternion → matrix, mean).
    let (lo, hi, m) = bounds_and_centroid(&c);
    let um = |v: [f64; 3]| v.map(|x| x * 1e6);
    assert_close("lower bound", lo, um(vec3(&r["bounds_m"][0])), 1e-9);
    assert_close("upper bound", hi, um(vec3(&r["bounds_m"][1])), 1e-9);
    assert_close("centroid", m, um(vec3(&r["centroid_m"])), 1e-9);
    // The gear is 664 µm across its addendum and 150 µm thick: the poses were applied
    // (without them the two scans would sit millimetres apart).
    assert!(
        (hi[2] - lo[2] - 150.0).abs() < 1e-3,
        "thickness {}",
        hi[2] - lo[2]
    );
    // Intensity and colour kept as raw scalars (first valid point of each scan).
    let first1 = scans[0]["valid"].as_u64().unwrap() as usize;
    for (k, i) in [(0usize, 0usize), (1, first1)] {
        let want_i = scans[k]["intensity_first"].as_f64().unwrap();
        assert!(
            (c.scalar("intensity").unwrap()[i] - want_i).abs() < 1e-6,
            "intensity of scan {k}"
        );
        assert_eq!(
            c.scalar("red").unwrap()[i],
            scans[k]["red_first"].as_f64().unwrap()
        );
        assert_eq!(c.scalar("blue").unwrap()[i], 200.0);
    }
    // `--cloud-units m` said explicitly gives the same; `um` says the file is in µm.
    let same = read_cloud(&path, &CloudReadOptions::in_units(1e6)).unwrap();
    assert_eq!(same.points, c.points);
    let raw = read_cloud(&path, &CloudReadOptions::in_units(1.0)).unwrap();
    assert!((raw.points[7].x * 1e6 - c.points[7].x).abs() <= 1e-9 * c.points[7].x.abs());
}

/// Spherical coordinates and a pose, written with the `e57` crate's writer, read back
/// against the closed form p = R·(r cos e cos a, r cos e sin a, r sin e) + t.
#[test]
fn e57_spherical_scan_with_pose_matches_closed_form() {
    use e57::{
        E57Writer, Quaternion, Record, RecordDataType, RecordName, RecordValue, Transform,
        Translation,
    };
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("sph.e57");
    // A rotation of 40° about (1, 2, 2)/3 and a translation (m).
    let (half, axis) = (20f64.to_radians(), Vector3::new(1.0, 2.0, 2.0) / 3.0);
    let (w, v) = (half.cos(), axis * half.sin());
    let t = Vector3::new(0.004, -0.002, 0.001);
    let samples: Vec<(f64, f64, f64)> = (0..50)
        .map(|i| {
            (
                0.001 + 1e-5 * i as f64,
                0.13 * i as f64 - 3.0,
                0.03 * i as f64 - 0.7,
            )
        })
        .collect();
    {
        let mut wr = E57Writer::from_file(&p, "{test-file}").unwrap();
        let d = || RecordDataType::Double {
            min: None,
            max: None,
        };
        let proto = vec![
            Record {
                name: RecordName::SphericalRange,
                data_type: d(),
            },
            Record {
                name: RecordName::SphericalAzimuth,
                data_type: d(),
            },
            Record {
                name: RecordName::SphericalElevation,
                data_type: d(),
            },
        ];
        let mut pc = wr.add_pointcloud("{test-scan}", proto).unwrap();
        pc.set_transform(Some(Transform {
            rotation: Quaternion {
                w,
                x: v.x,
                y: v.y,
                z: v.z,
            },
            translation: Translation {
                x: t.x,
                y: t.y,
                z: t.z,
            },
        }));
        for &(r, a, e) in &samples {
            pc.add_point(vec![
                RecordValue::Double(r),
                RecordValue::Double(a),
                RecordValue::Double(e),
            ])
            .unwrap();
        }
        pc.finalize().unwrap();
        wr.finalize().unwrap();
    }
    let c = read_cloud(&p, &CloudReadOptions::default()).unwrap();
    assert_eq!(c.len(), samples.len());
    let rot =
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, v.x, v.y, v.z));
    let mut worst = 0f64;
    for (q, &(r, a, e)) in c.points.iter().zip(&samples) {
        let local = Vector3::new(r * e.cos() * a.cos(), r * e.cos() * a.sin(), r * e.sin());
        let want = (rot * local + t) * 1e6;
        worst = worst.max((q.coords - want).norm());
    }
    // Coordinates ≤ 5 mm computed in double by two formulas: a few ulp of 5e-3 m, i.e.
    // ~1e-12 µm; 1e-9 µm bounds it with margin.
    assert!(worst < 1e-9, "worst {worst} µm");
    println!("E57 spherical + pose vs closed form: worst {worst:.2e} µm");
}

#[test]
fn e57_round_trip_through_write_cloud() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rt.e57");
    let pts: Vec<Point3> = (0..200)
        .map(|i| {
            Point3::new(
                i as f64 * 1.37 - 100.0,
                (i as f64).sin() * 300.0,
                0.5 * i as f64,
            )
        })
        .collect();
    write_cloud(
        &p,
        &PointCloud::from_points(pts.clone()),
        &CloudWriteOptions::default(),
    )
    .unwrap();
    let back = read_cloud(&p, &CloudReadOptions::default()).unwrap();
    // µm → m (÷10⁶) → µm (×10⁶): two correctly rounded operations, ≤ 2 ulp.
    for (a, b) in pts.iter().zip(&back.points) {
        assert!(
            (a - b).norm() <= 4.0 * f64::EPSILON * a.coords.norm().max(1e-300),
            "{a} vs {b}"
        );
    }
    assert_eq!(CloudFormat::from_path(&p).unwrap(), CloudFormat::E57);
}

#[test]
fn pcd_from_open3d_matches_the_writers_report() {
    for name in ["gear-ascii.pcd", "gear-binary.pcd"] {
        let r = report(name);
        let c = read_cloud(clouds_dir().join(name), &CloudReadOptions::default()).unwrap();
        assert_eq!(c.len() as u64, r["points"].as_u64().unwrap(), "{name}");
        assert_eq!(
            c.normals.is_some(),
            r["normals"].as_bool().unwrap(),
            "{name}"
        );
        // Same text parsed by two correctly rounded parsers (ASCII), or the same float32
        // widened exactly (binary): the bounds agree to the bit, up to the JSON's
        // shortest round-trip printing (exact for doubles). The centroid is a mean of
        // 3814 values ≤ 332 µm summed in different orders: ≤ 1e-12 µm apart.
        let (lo, hi, m) = bounds_and_centroid(&c);
        assert_close(name, lo, vec3(&r["bounds_um"][0]), 0.0);
        assert_close(name, hi, vec3(&r["bounds_um"][1]), 0.0);
        assert_close(name, m, vec3(&r["centroid_um"]), 1e-9);
        let n0 = c.normals.as_ref().unwrap()[0];
        assert_close(name, [n0.x, n0.y, n0.z], vec3(&r["first_normal"]), 0.0);
    }
}

#[test]
fn pcd_round_trip_is_bit_exact_and_scales() {
    let dir = tempfile::tempdir().unwrap();
    let n = 40;
    let cloud = PointCloud::try_new(
        (0..n)
            .map(|i| Point3::new(0.1 * i as f64, -1.0 / (i as f64 + 1.0), 1e3 * i as f64))
            .collect(),
        Some(
            (0..n)
                .map(|i| Vector3::new((i as f64).cos(), (i as f64).sin(), 0.0))
                .collect(),
        ),
        vec![ScalarField {
            name: "deviation".into(),
            values: (0..n).map(|i| i as f64 * 1e-3 - 0.01).collect(),
        }],
    )
    .unwrap();
    let p = dir.path().join("rt.pcd");
    write_cloud(&p, &cloud, &CloudWriteOptions::default()).unwrap();
    let back = read_cloud(&p, &CloudReadOptions::default()).unwrap();
    assert_eq!(back.points, cloud.points);
    assert_eq!(back.normals, cloud.normals);
    assert_eq!(
        back.scalar("deviation").unwrap(),
        cloud.scalar("deviation").unwrap()
    );
    // Written in mm, read as mm: the same µm values (÷1000 then ×1000, ≤ 2 ulp).
    let q = dir.path().join("mm.pcd");
    write_cloud(
        &q,
        &cloud,
        &CloudWriteOptions {
            unit_scale: 1000.0,
            ..Default::default()
        },
    )
    .unwrap();
    let mm = read_cloud(
        &q,
        &CloudReadOptions {
            unit_scale: 1000.0,
            ..Default::default()
        },
    )
    .unwrap();
    for (a, b) in cloud.points.iter().zip(&mm.points) {
        assert!((a - b).norm() <= 4.0 * f64::EPSILON * a.coords.norm().max(1e-300));
    }
}

/// Every TYPE/SIZE, COUNT > 1, padding, packed colour and NaN (no-measurement) records,
/// built by hand with known values.
#[test]
fn pcd_binary_types_padding_colour_and_nan_points() {
    let mut d = b"# hand-built\nVERSION .7\nFIELDS x y z _ rgb label hist\nSIZE 8 4 2 1 4 1 2\nTYPE F F I U F U U\n\
COUNT 1 1 1 3 1 1 2\nWIDTH 2\nHEIGHT 2\nPOINTS 4\nDATA binary\n"
        .to_vec();
    let rgb = f32::from_bits(0x00_12_34_56);
    for i in 0..4i16 {
        let x = if i == 2 { f64::NAN } else { 1.5 + i as f64 };
        d.extend_from_slice(&x.to_le_bytes());
        d.extend_from_slice(&(-0.25f32 * i as f32).to_le_bytes());
        d.extend_from_slice(&(-300 * i).to_le_bytes());
        d.extend_from_slice(&[9, 9, 9]);
        d.extend_from_slice(&rgb.to_le_bytes());
        d.push(200 + i as u8);
        d.extend_from_slice(&(60000u16 + i as u16).to_le_bytes());
        d.extend_from_slice(&(7u16).to_le_bytes());
    }
    let c = pcd::parse_pcd(&d, Path::new("t.pcd")).unwrap();
    assert_eq!(
        c.len(),
        3,
        "the NaN record (pixel without a measurement) is skipped"
    );
    assert_eq!(c.points[2], Point3::new(4.5, -0.75, -900.0));
    assert_eq!(c.scalar("red").unwrap(), [18.0; 3]);
    assert_eq!(c.scalar("green").unwrap(), [52.0; 3]);
    assert_eq!(c.scalar("blue").unwrap(), [86.0; 3]);
    assert_eq!(c.scalar("label").unwrap(), [200.0, 201.0, 203.0]);
    assert_eq!(c.scalar("hist_0").unwrap(), [60000.0, 60001.0, 60003.0]);
    assert_eq!(c.scalar("hist_1").unwrap(), [7.0; 3]);
    assert!(c.normals.is_none());
    // ASCII with packed colour as PCL writes it (the float whose bits are 0x00RRGGBB).
    let a = format!(
        "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3 {:e}\n",
        rgb
    );
    let c = pcd::parse_pcd(a.as_bytes(), Path::new("a.pcd")).unwrap();
    assert_eq!(
        (c.scalar("red").unwrap()[0], c.scalar("blue").unwrap()[0]),
        (18.0, 86.0)
    );
}

#[test]
fn pcd_and_e57_errors_name_file_and_place() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad");
    let e = read_cloud(
        dir.join("cloud-huge_points_binary.pcd"),
        &CloudReadOptions::default(),
    )
    .unwrap_err();
    assert_eq!(e.kind(), FormatErrorKind::HeaderClaimExceedsFile);
    assert!(
        e.to_string()
            .contains("header declares 1000000000000 'point' records"),
        "{e}"
    );
    let e = read_cloud(
        dir.join("cloud-compressed.pcd"),
        &CloudReadOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("binary_compressed"), "{e}");
    let e = read_cloud(
        dir.join("cloud-truncated.e57"),
        &CloudReadOptions::default(),
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .starts_with(&dir.join("cloud-truncated.e57").display().to_string()),
        "{e}"
    );
}

fn mutate(rng: &mut ChaCha8Rng, data: &[u8]) -> Vec<u8> {
    let mut d = data.to_vec();
    match rng.random_range(0..5) {
        0 => d.truncate(rng.random_range(0..=d.len())),
        1 => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(0..d.len());
                d[i] = rng.random();
            }
        }
        2 => {
            let i = rng.random_range(0..d.len());
            d[i] = b"0123456789-.e"[rng.random_range(0..13)];
        }
        3 => {
            let a = rng.random_range(0..d.len());
            let b = rng.random_range(a..=d.len().min(a + 64));
            d.drain(a..b);
        }
        _ => {
            let digits: Vec<usize> = d
                .iter()
                .enumerate()
                .filter(|(_, b)| b.is_ascii_digit())
                .map(|(i, _)| i)
                .collect();
            if !digits.is_empty() {
                let i = digits[rng.random_range(0..digits.len())];
                d.splice(i..i, b"99999999".iter().copied());
            }
        }
    }
    d
}

#[test]
fn random_mutations_of_pcd_and_e57_never_panic() {
    let e57 = std::fs::read(clouds_dir().join("gear-two-scans.e57")).unwrap();
    let ascii = std::fs::read(clouds_dir().join("gear-ascii.pcd")).unwrap();
    let binary = std::fs::read(clouds_dir().join("gear-binary.pcd")).unwrap();
    // Keep the PCD samples small so many mutations run: the header and 20 records.
    let ascii: Vec<u8> = ascii
        .split_inclusive(|&b| b == b'\n')
        .take(31)
        .flatten()
        .copied()
        .collect();
    let ascii = String::from_utf8(ascii)
        .unwrap()
        .replace("WIDTH 3814", "WIDTH 20")
        .replace("POINTS 3814", "POINTS 20");
    let hdr = binary
        .windows(12)
        .position(|w| w == b"DATA binary\n")
        .unwrap()
        + 12;
    let mut small = String::from_utf8(binary[..hdr].to_vec())
        .unwrap()
        .replace("3814", "20")
        .into_bytes();
    small.extend_from_slice(&binary[hdr..hdr + 20 * 24]);
    let samples: Vec<(&str, Vec<u8>)> =
        vec![("e57", e57), ("pcd", ascii.into_bytes()), ("pcd", small)];
    let mut rng = ChaCha8Rng::seed_from_u64(0xe57_0bcd);
    let (mut ok, mut err) = (0usize, 0usize);
    for iter in 0..3000 {
        let (kind, data) = &samples[iter % samples.len()];
        let m = mutate(&mut rng, data);
        let p = Path::new("fuzz");
        let r = std::panic::catch_unwind(|| match *kind {
            "e57" => mesometry_formats::e57::parse_e57(&m, p).map(drop),
            _ => pcd::parse_pcd(&m, p).map(drop),
        });
        match r {
            Ok(Ok(())) => ok += 1,
            Ok(Err(e)) => {
                assert!(e.to_string().starts_with("fuzz"), "{e}");
                err += 1;
            }
            Err(_) => panic!("{kind} parser panicked on mutation {iter}"),
        }
    }
    println!("E57/PCD mutations: {ok} still valid, {err} rejected, 0 panics");
    assert!(err > 500, "{err}");
}
