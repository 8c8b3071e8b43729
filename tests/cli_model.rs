//! End-to-end: `mesometry model` run as a user runs it.
use std::path::Path;
use std::process::{Command, Output};

fn mesometry(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mesometry")).args(args).output().expect("run mesometry")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn every_subcommand_has_help() {
    for sub in [vec!["--help"], vec!["model", "--help"], vec!["info", "--help"]] {
        let o = mesometry(&sub);
        assert!(o.status.success(), "{sub:?}: {}", stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains("Usage"), "{sub:?}");
    }
}

#[test]
fn gear_model_json_is_written_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gear.json");
    let o = mesometry(&["model", "--part", "liga-gear", "--out", out.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("--json prints one JSON object");
    let model = mesometry_formats::read_model_json(&out).expect("model JSON reads back");
    assert_eq!(summary["faces"].as_u64().unwrap() as usize, model.faces.len());
    let kinds = model.face_kind_counts();
    // The paper's model: 1814 planes and 32 cylinders; ours is parametric, of that order.
    let planes = kinds.get("plane").copied().unwrap_or(0);
    let cylinders = kinds.get("cylinder").copied().unwrap_or(0);
    assert!((1500..=2200).contains(&planes), "{kinds:?}");
    assert!((10..=80).contains(&cylinders), "{kinds:?}");
    assert!(model.faces.iter().all(|f| f.feature.is_some()), "every gear face is labelled");
    assert!(model.mesh.check_closed().is_closed_and_oriented());
}

#[test]
fn sampled_gear_cloud_lies_on_the_model() {
    let dir = tempfile::tempdir().unwrap();
    for ext in ["ply", "xyz"] {
        let out = dir.path().join(format!("gear.{ext}"));
        let o = mesometry(&["model", "--part", "liga-gear", "--sample", "4", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        let cloud = mesometry_formats::read_cloud(&out, &Default::default()).expect("cloud reads back");
        assert!(cloud.len() > 10_000, "{} points", cloud.len());
        let normals = cloud.normals.as_ref().expect("normals written");
        // Every sample is on the gear: inside the addendum circle (r ≤ 332 µm) and the
        // thickness (0…150 µm), with unit normals.
        for (p, n) in cloud.points.iter().zip(normals) {
            assert!(p.x.hypot(p.y) <= 332.0 + 1e-6, "{p:?}");
            assert!(p.z >= -1e-9 && p.z <= 150.0 + 1e-9, "{p:?}");
            assert!((n.norm() - 1.0).abs() < 1e-9);
        }
    }
}

#[test]
fn ball_and_spring_models_build() {
    let dir = tempfile::tempdir().unwrap();
    for part in ["ball", "spring"] {
        let out = dir.path().join(format!("{part}.json"));
        let o = mesometry(&["model", "--part", part, "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{part}: {}", stderr(&o));
        let model = mesometry_formats::read_model_json(&out).unwrap();
        assert!(model.mesh.check_closed().is_closed_and_oriented(), "{part}");
    }
}

#[test]
fn bad_requests_exit_2_with_a_message_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.json");
    let cases: Vec<Vec<String>> = vec![
        vec!["model".into(), "--part".into(), "teapot".into(), "--out".into(), out.display().to_string()],
        vec!["model".into(), "--part".into(), "ball".into(), "--sample".into(), "-1".into(), "--out".into(), dir.path().join("x.ply").display().to_string()],
        vec!["model".into(), "--part".into(), "ball".into(), "--sample".into(), "nan".into(), "--out".into(), dir.path().join("x.ply").display().to_string()],
        vec!["model".into(), "--part".into(), "ball".into(), "--out".into(), dir.path().join("x.docx").display().to_string()],
        vec!["model".into(), "--part".into(), "ball".into(), "--out".into(), dir.path().join("no/such/dir/x.json").display().to_string()],
    ];
    for args in cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = mesometry(&a);
        assert_eq!(o.status.code(), Some(2), "{a:?}: {}", stderr(&o));
        assert!(!stderr(&o).trim().is_empty(), "{a:?} printed no error");
        assert!(!stderr(&o).contains("panicked"), "{a:?}: {}", stderr(&o));
    }
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert!(left.is_empty(), "no output left behind: {left:?}");
    assert!(!Path::new("x.json").exists());
}
