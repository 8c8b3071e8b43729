//! End-to-end: `mesometry model --recipe` / `--mask`, a recipe as `compare --model`, and
//! malformed masks → exit 2 naming the file and the record or entity, no output file.
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("mask/tests/data").join(name)
}

fn mesometry(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mesometry")).args(args).output().unwrap()
}

fn summary(o: &Output) -> serde_json::Value {
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn recipe_and_mask_shorthand_build_the_gear() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gear.json");
    let recipe = data("gear_dxf.toml");
    let o = mesometry(&["model", "--json", "--recipe", recipe.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let s = summary(&o);
    assert_eq!((s["surface_kinds"]["plane"].as_u64(), s["surface_kinds"]["cylinder"].as_u64()), (Some(1812), Some(32)));
    // Feature naming by loop: 7 loops, plus top and bottom.
    assert_eq!(s["features"].as_array().unwrap().len(), 9, "{s}");
    assert!(out.is_file());

    let gds = data("gear.gds");
    let out2 = dir.path().join("gear-gds.json");
    let o = mesometry(&[
        "model", "--json", "--mask", gds.to_str().unwrap(), "--layer", "1/0", "--thickness", "150", "--out",
        out2.to_str().unwrap(),
    ]);
    let s = summary(&o);
    assert_eq!(s["mask"]["arcs_recovered"].as_u64(), Some(32), "{s}");
    assert_eq!((s["surface_kinds"]["plane"].as_u64(), s["surface_kinds"]["cylinder"].as_u64()), (Some(1812), Some(32)));
    let v = s["volume_um3"].as_f64().unwrap();
    assert!((v - 22_760_027.576818).abs() < 1e-6 * v, "{v}");
}

#[test]
fn a_recipe_is_accepted_as_compare_model() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = dir.path().join("gear.xyz");
    let o = mesometry(&["model", "--part", "liga-gear", "--sample", "12", "--out", cloud.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let report = dir.path().join("report");
    let recipe = data("gear_gds.toml");
    let o = mesometry(&[
        "compare", "--quiet", "--init", "none", "--scan", cloud.to_str().unwrap(), "--model", recipe.to_str().unwrap(),
        "--out", report.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(report.join("report.json").is_file());
}

/// Exit code 2, the file and `needle` in the one error message, no output written.
fn refused(args: &[&str], file: &Path, needle: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("part.json");
    let mut all: Vec<&str> = args.to_vec();
    all.extend(["--out", out.to_str().unwrap()]);
    let o = mesometry(&all);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(&file.display().to_string()), "{args:?}: does not name the file: {err}");
    assert!(err.contains(needle), "{args:?}: expected '{needle}' in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "{args:?}: output written on error");
}

#[test]
fn malformed_masks_exit_2_naming_the_record_or_entity() {
    let dir = tempfile::tempdir().unwrap();
    // A GDSII stream cut inside a record.
    let full = std::fs::read(data("gear.gds")).unwrap();
    let cut = dir.path().join("cut.gds");
    std::fs::write(&cut, &full[..full.len() / 2]).unwrap();
    let c = cut.to_str().unwrap();
    refused(&["model", "--mask", c, "--layer", "1/0", "--thickness", "150"], &cut, "truncated file");
    // An unknown record type (the second record, after the 6-byte HEADER).
    let mut b = std::fs::read(data("hierarchy.gds")).unwrap();
    b[8] = 0x77;
    let unknown = dir.path().join("unknown.gds");
    std::fs::write(&unknown, &b).unwrap();
    let u = unknown.to_str().unwrap();
    refused(&["model", "--mask", u, "--layer", "5/0", "--thickness", "50"], &unknown, "byte 6 (type 0x77 record)");
    // A DXF loop that does not close: the LINE at the dangling end, by handle.
    let open = data("open_loop.dxf");
    let o = open.to_str().unwrap();
    refused(&["model", "--mask", o, "--layer", "OPEN", "--thickness", "50"], &open, "open loop on layer 'OPEN'");
    refused(&["model", "--mask", o, "--layer", "OPEN", "--thickness", "50"], &open, "LINE ");
    // A self-intersecting boundary (the bow-tie of layer 3/0).
    let shapes = data("shapes.gds");
    let s = shapes.to_str().unwrap();
    refused(&["model", "--mask", s, "--layer", "3/0", "--thickness", "50"], &shapes, "(BOUNDARY or PATH record): the polygon on layer 3/0 crosses itself");
    // Zero thickness.
    refused(&["model", "--mask", s, "--layer", "1/0", "--thickness", "0"], &shapes, "has no thickness");
}
