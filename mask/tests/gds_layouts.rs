//! GDSII hierarchy, keyholes, unions and malformed streams (files written by gdstk,
//! `tests/data/make_masks.py`).
use mesometry_mask::gds::{flatten_gds, parse_gds, GdsOptions};
use mesometry_mask::recipe::{build_recipe, Recipe};
use mesometry_mask::MaskError;
use std::path::Path;

fn data() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data"))
}

fn bytes(name: &str) -> Vec<u8> {
    std::fs::read(data().join(name)).unwrap()
}

/// A polygon as its vertex cycle starting at its smallest vertex, so that two writers'
/// choices of first vertex compare equal.
fn canonical(mut p: Vec<[i64; 2]>) -> Vec<[i64; 2]> {
    let k = (0..p.len()).min_by_key(|&i| p[i]).unwrap();
    p.rotate_left(k);
    p
}

#[test]
fn sref_with_rotation_reflection_magnification_and_aref_flatten_as_gdstk_does() {
    let (polys, report) = flatten_gds(&bytes("hierarchy.gds"), "hierarchy.gds", &GdsOptions::default()).unwrap();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data().join("hierarchy.expected.json")).unwrap()).unwrap();
    let mut want: Vec<Vec<[i64; 2]>> = expected["polygons"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| canonical(p.as_array().unwrap().iter().map(|q| [q[0].as_i64().unwrap(), q[1].as_i64().unwrap()]).collect()))
        .collect();
    let mut got: Vec<Vec<[i64; 2]>> = polys.into_iter().map(|p| canonical(p.points)).collect();
    want.sort();
    got.sort();
    // 1 SREF + a 3 × 2 AREF = 7 placements of the one L-shaped polygon.
    assert_eq!(report.placements, 7);
    assert_eq!(got.len(), 7);
    // Rotation by 90° and magnification 2 are exact on the grid: equal to the unit.
    assert_eq!(got, want);
    assert_eq!(report.unit_um, 1e-3);
}

fn layer(name: &str) -> mesometry_mask::MaskLayout {
    parse_gds(&bytes("shapes.gds"), "shapes.gds", &GdsOptions { layers: vec![name.into()], ..Default::default() }).unwrap()
}

fn build(layer: &str, top: f64) -> Result<mesometry_core::Model, MaskError> {
    let r: Recipe =
        toml::from_str(&format!("mask = 'shapes.gds'\n[[layers]]\nlayer = '{layer}'\nbottom = 0\ntop = {top}\n")).unwrap();
    build_recipe(&r, data()).map(|b| b.model)
}

#[test]
fn keyhole_polygon_becomes_a_solid_with_a_hole() {
    let l = layer("1/0");
    assert_eq!(l.loops.len(), 2, "{:?}", l.loops);
    assert!(l.loops.iter().all(|lp| lp.edges.len() == 4));
    let m = build("1/0", 50.0).unwrap();
    // Four outer walls, four hole walls, top, bottom.
    assert_eq!(m.faces.len(), 10);
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    let v = (100.0 * 100.0 - 40.0 * 40.0) * 50.0;
    assert!((m.mesh.volume() - v).abs() < 1e-9 * v, "{}", m.mesh.volume());
}

#[test]
fn overlapping_boundaries_become_one_outline() {
    let l = layer("2/0");
    assert_eq!(l.report.polygons_before_union, 2);
    assert_eq!(l.loops.len(), 1);
    assert_eq!(l.loops[0].edges.len(), 8);
    let m = build("2/0", 10.0).unwrap();
    let v = (100.0 * 50.0 + 100.0 * 75.0 - 50.0 * 25.0) * 10.0;
    assert!((m.mesh.volume() - v).abs() < 1e-9 * v, "{}", m.mesh.volume());
}

#[test]
fn self_intersecting_boundary_is_refused_naming_its_record() {
    let err = parse_gds(&bytes("shapes.gds"), "shapes.gds", &GdsOptions::default()).unwrap_err().to_string();
    assert!(err.contains("shapes.gds: byte ") && err.contains("BOUNDARY") && err.contains("crosses itself"), "{err}");
}

#[test]
fn truncated_stream_is_refused_at_every_cut_without_panicking() {
    let full = bytes("gear.gds");
    // Every cut inside the file: an error, never a panic or a model.
    for cut in (0..full.len()).step_by(97).chain([full.len() - 1, full.len() - 2, 3]) {
        let err = flatten_gds(&full[..cut], "gear.gds", &GdsOptions::default()).unwrap_err();
        assert!(matches!(err, MaskError::Malformed { .. }), "cut {cut}: {err}");
        assert!(err.to_string().contains("byte "), "cut {cut}: {err}");
    }
    let err = flatten_gds(&full[..full.len() - 10], "gear.gds", &GdsOptions::default()).unwrap_err().to_string();
    assert!(err.contains("truncated"), "{err}");
}

#[test]
fn unknown_record_type_is_refused_naming_offset_and_type() {
    let mut b = bytes("hierarchy.gds");
    // The second record (BGNLIB, after the 6-byte HEADER) gets type 0x77.
    b[6 + 2] = 0x77;
    let err = flatten_gds(&b, "h.gds", &GdsOptions::default()).unwrap_err().to_string();
    assert!(err.contains("byte 6") && err.contains("unknown record type 0x77"), "{err}");
}

#[test]
fn mutated_streams_never_panic() {
    // A deterministic sweep of 3-byte mutations of a valid stream through the reader and
    // the flattening: every result is polygons or an error. (The union after it is
    // i_overlay's; its cost on thousands of mutually crossing polygons is not bounded
    // here.)
    let base = bytes("hierarchy.gds");
    let mut state = 0x2545F4914F6CDD1Du64;
    for _ in 0..3000 {
        let mut b = base.clone();
        for _ in 0..3 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let i = (state % b.len() as u64) as usize;
            b[i] = (state >> 32) as u8;
        }
        let _ = flatten_gds(&b, "m.gds", &GdsOptions::default());
    }
}
