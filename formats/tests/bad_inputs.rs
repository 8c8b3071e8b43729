//! Hostile input: the malformed-file corpus under `tests/data/bad/` (each file's expected
//! error kind and position in `EXPECTED.txt`), and a seeded random mutation run over
//! valid files asserting that no reader panics.
use mesometry_core::cloud::ScalarField;
use mesometry_core::{Point3, PointCloud, Vector3};
use mesometry_formats::ply::{PlyEncoding, PlyPrecision, PlyWriteOptions};
use mesometry_formats::{
    ds, model_json, ply, read_cloud, read_model_json, xyz, CloudReadOptions, CloudWriteOptions, FormatError,
    Position,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad")
}

fn parse_position(s: &str) -> Position {
    if s == "-" {
        return Position::Unknown;
    }
    if let Some(b) = s.strip_prefix("byte:") {
        return Position::Byte(b.parse().unwrap());
    }
    let l = s.strip_prefix("line:").unwrap_or_else(|| panic!("bad position {s}"));
    match l.split_once(",col:") {
        Some((line, col)) => Position::LineColumn { line: line.parse().unwrap(), column: col.parse().unwrap() },
        None => Position::Line(l.parse().unwrap()),
    }
}

fn read_any(path: &Path) -> Result<(), FormatError> {
    if path.extension().is_some_and(|e| e == "json") {
        read_model_json(path).map(drop)
    } else if path.extension().is_some_and(|e| ["stl", "obj", "gltf", "glb"].contains(&&*e.to_string_lossy())) {
        mesometry_formats::mesh::read_mesh(path, &Default::default()).map(drop)
    } else {
        read_cloud(path, &CloudReadOptions::default()).map(drop)
    }
}

#[test]
fn every_malformed_file_gives_its_expected_error() {
    let dir = corpus_dir();
    let table = std::fs::read_to_string(dir.join("EXPECTED.txt")).unwrap();
    let mut listed = std::collections::HashSet::new();
    let mut failures = Vec::new();
    for line in table.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')) {
        let cols: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(cols.len(), 3, "EXPECTED.txt line {line:?}");
        let (file, kind, pos) = (cols[0], cols[1], parse_position(cols[2]));
        listed.insert(file.to_owned());
        let path = dir.join(file);
        assert!(path.exists(), "{file} is listed but missing");
        match read_any(&path) {
            Ok(()) => failures.push(format!("{file}: read without error")),
            Err(e) => {
                let msg = e.to_string();
                // Every message starts with the file name and is a single line.
                assert!(msg.starts_with(&path.display().to_string()), "{msg}");
                assert!(!msg.contains('\n'), "{msg:?}");
                assert_eq!(e.path(), path);
                if e.kind().name() != kind || e.position() != pos {
                    failures.push(format!("{file}: expected {kind} at {pos:?}, got {} at {:?}: {msg}", e.kind(), e.position()));
                }
                println!("{msg}");
            }
        }
    }
    // Every corpus file is in the table (bar the generator and the table itself).
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        if name != "EXPECTED.txt" && name != "make_corpus.py" {
            assert!(listed.contains(&name), "{name} is not in EXPECTED.txt");
        }
    }
    assert!(listed.len() >= 15);
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

#[test]
fn messages_name_file_and_line() {
    let dir = corpus_dir();
    let e = read_cloud(dir.join("non_numeric.xyz"), &CloudReadOptions::default()).unwrap_err();
    assert_eq!(e.to_string(), format!("{}: line 7: expected a number, found \"abc\"", dir.join("non_numeric.xyz").display()));
    let e = xyz::parse_xyz(b"1 2 3\n4 5\n", Path::new("cloud.xyz")).unwrap_err();
    assert_eq!(e.to_string(), "cloud.xyz: line 2: expected 3 fields, found 2");
    let e = read_cloud(dir.join("truncated_face_list.ply"), &CloudReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains(": byte 254: truncated: 'face' record 1 of 2 (from byte 233) is incomplete"), "{e}");
    let e = read_cloud(dir.join("huge_claim_binary.ply"), &CloudReadOptions::default()).unwrap_err();
    assert!(
        e.to_string().ends_with(
            "byte 145: header declares 1000000000000 'vertex' records (at least 24000000000000 bytes) \
             but only 48 bytes follow (file truncated or header corrupt)"
        ),
        "{e}"
    );
}

/// Valid files of every format, as bytes, with the parser for each.
fn valid_samples() -> Vec<(&'static str, Vec<u8>)> {
    let dir = tempfile::tempdir().unwrap();
    let n = 12;
    let points: Vec<Point3> = (0..n).map(|i| Point3::new(i as f64 * 0.37, -1.5 * i as f64, 1.0 / (i as f64 + 3.0))).collect();
    let normals: Vec<Vector3> = (0..n).map(|i| Vector3::new(0.0, (i as f64).sin(), (i as f64).cos())).collect();
    let cloud = PointCloud::try_new(
        points,
        Some(normals),
        vec![ScalarField { name: "deviation".into(), values: (0..n).map(|i| i as f64 * 1e-3).collect() }],
    )
    .unwrap();
    let mut out = Vec::new();
    let mut write = |name: &'static str, file: &str, opts: CloudWriteOptions| {
        let p = dir.path().join(file);
        mesometry_formats::write_cloud(&p, &cloud, &opts).unwrap();
        out.push((name, std::fs::read(&p).unwrap()));
    };
    write("xyz", "a.xyz", CloudWriteOptions::default());
    write("ds", "a.ds", CloudWriteOptions::default());
    for (enc, prec) in [
        (PlyEncoding::Ascii, PlyPrecision::Double),
        (PlyEncoding::BinaryLittleEndian, PlyPrecision::Double),
        (PlyEncoding::BinaryBigEndian, PlyPrecision::Float),
    ] {
        write("ply", "a.ply", CloudWriteOptions { ply: PlyWriteOptions { encoding: enc, precision: prec }, ..Default::default() });
    }
    // A binary mesh PLY with a face list after the vertices, built by hand.
    let mut mesh = b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n\
property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
        .to_vec();
    for v in 0..12 {
        mesh.extend_from_slice(&(v as f32).to_le_bytes());
    }
    for f in [[0i32, 1, 2], [0, 2, 3]] {
        mesh.push(3);
        for i in f {
            mesh.extend_from_slice(&i.to_le_bytes());
        }
    }
    out.push(("ply", mesh));
    let json = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/good/small_model.json")).unwrap();
    out.push(("json", json));
    out
}

fn parse(kind: &str, data: &[u8]) -> Result<(), FormatError> {
    let p = Path::new("fuzz");
    match kind {
        "xyz" => xyz::parse_xyz(data, p).map(|c| c.validate().unwrap()),
        "ds" => ds::parse_ds(data, p).map(|c| c.validate().unwrap()),
        "ply" => ply::parse_ply(data, p).map(|c| c.validate().unwrap()),
        "json" => model_json::parse_model_json(data, p).map(|m| m.validate().unwrap()),
        _ => unreachable!(),
    }
}

fn mutate(rng: &mut ChaCha8Rng, data: &[u8]) -> Vec<u8> {
    let mut d = data.to_vec();
    match rng.random_range(0..6) {
        // Truncate anywhere.
        0 => d.truncate(rng.random_range(0..=d.len())),
        // Flip a few random bytes.
        1 => {
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..d.len());
                d[i] = rng.random();
            }
        }
        // Overwrite a byte with a digit (makes counts and numbers huge or odd).
        2 => {
            let i = rng.random_range(0..d.len());
            d[i] = b"0123456789-.e"[rng.random_range(0..13)];
        }
        // Delete a range.
        3 => {
            let a = rng.random_range(0..d.len());
            let b = rng.random_range(a..=d.len().min(a + 16));
            d.drain(a..b);
        }
        // Insert random bytes.
        4 => {
            let i = rng.random_range(0..=d.len());
            let ins: Vec<u8> = (0..rng.random_range(1..8)).map(|_| rng.random()).collect();
            d.splice(i..i, ins);
        }
        // Inflate a declared count: append digits after a random digit.
        _ => {
            let digits: Vec<usize> = d.iter().enumerate().filter(|(_, b)| b.is_ascii_digit()).map(|(i, _)| i).collect();
            if !digits.is_empty() {
                let i = digits[rng.random_range(0..digits.len())];
                d.splice(i..i, b"99999999".iter().copied());
            }
        }
    }
    d
}

#[test]
fn random_mutations_never_panic() {
    let samples = valid_samples();
    for (kind, data) in &samples {
        parse(kind, data).unwrap_or_else(|e| panic!("the valid {kind} sample does not parse: {e}"));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0x6d65_736f);
    let (mut ok, mut err) = (0usize, 0usize);
    for iter in 0..4000 {
        let (kind, data) = &samples[iter % samples.len()];
        let m = mutate(&mut rng, data);
        let r = std::panic::catch_unwind(|| parse(kind, &m).map_err(|e| e.to_string()));
        match r {
            Ok(Ok(())) => ok += 1,
            Ok(Err(msg)) => {
                assert!(msg.starts_with("fuzz"), "{msg}");
                err += 1;
            }
            Err(_) => panic!("{kind} parser panicked on mutation {iter}: {:?}", String::from_utf8_lossy(&m)),
        }
    }
    println!("random mutations: {ok} still valid, {err} rejected with an error, 0 panics");
    assert!(err > 1000, "mutations should mostly break the files ({err} errors)");
}
