//! The built-in gear's mask, drawn by independent writers (ezdxf: arcs as bulges; gdstk:
//! arcs as vertex runs on a 1 pm grid, holes as keyholes; `tests/data/make_masks.py`),
//! rebuilt into the same exact model.
use mesometry_cad::{liga_gear, GearParams};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::{register, RegisterOptions};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::Model;
use mesometry_mask::recipe::{build_recipe, Recipe, RecipeResult};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::Path;
use std::time::Instant;

fn data() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data"))
}

fn build(mask: &str, layer: &str) -> RecipeResult {
    let r: Recipe = toml::from_str(&format!(
        "mask = '{mask}'\n[[layers]]\nlayer = '{layer}'\nname = 'gear'\nbottom = 0.0\ntop = 150.0\n"
    ))
    .unwrap();
    let t = Instant::now();
    let built = build_recipe(&r, data()).unwrap();
    println!("{mask}: built in {:.3} s, {:?}", t.elapsed().as_secs_f64(), built.report);
    built
}

/// The model's face counts and volume against the built-in gear, then a noise-free scan
/// of the built-in gear registered onto it from a 1° / 10 µm perturbed start.
fn matches_builtin_gear(m: &Model, what: &str) {
    let gear = liga_gear(&GearParams::default()).unwrap();
    let kinds = m.face_kind_counts();
    assert_eq!((kinds["plane"], kinds["cylinder"]), (1812, 32), "{what}: {kinds:?}");
    assert_eq!(kinds.len(), 2, "{what}: {kinds:?}");
    assert!(m.mesh.check_closed().is_closed_and_oriented(), "{what}");
    let (v, v0) = (m.mesh.volume(), gear.mesh.volume());
    let rel = (v - v0).abs() / v0;
    println!("{what}: volume {v:.6} µm³ against {v0:.6} µm³, relative error {rel:.2e}");
    assert!(rel < 1e-6, "{what}: relative volume error {rel:e}");

    let cloud = sample_surface(&gear, &SampleOptions { spacing: 6.0, face_ids: false }).unwrap();
    let index = ModelIndex::new(m).unwrap();
    let init = Isometry3::from_parts(
        Translation3::new(6.0, -5.0, 5.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.5, 0.8).normalize() * 1f64.to_radians()),
    );
    let t = Instant::now();
    let reg = register(&cloud.points, &index, &init, &RegisterOptions::default()).unwrap();
    let (er, et) = (reg.transform.rotation.angle(), reg.transform.translation.vector.norm());
    println!(
        "{what}: {} points registered in {:.2} s: rotation error {er:.2e} rad, translation error {et:.2e} µm, rms {:.2e} µm",
        cloud.points.len(),
        t.elapsed().as_secs_f64(),
        reg.rms
    );
    assert!(reg.converged, "{what}");
    assert!(er < 1e-8 && et < 1e-6, "{what}: {er:e} rad, {et:e} µm");
}

#[test]
fn gear_from_dxf_bulges_is_the_builtin_gear() {
    let built = build("gear.dxf", "GEAR");
    assert_eq!(built.report.unit_um, 1.0);
    matches_builtin_gear(&built.model, "gear.dxf");
}

#[test]
fn gear_from_gdsii_vertex_runs_is_the_builtin_gear_after_arc_recovery() {
    let built = build("gear.gds", "1/0");
    // 2 inner hub arcs, and per window an outer hub arc, a web ring arc, 4 fillets.
    assert_eq!(built.report.arcs_recovered, 32);
    assert_eq!(built.report.polygons_before_union, 1);
    matches_builtin_gear(&built.model, "gear.gds");
}
