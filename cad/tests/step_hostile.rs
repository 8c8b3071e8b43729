//! STEP inputs the fuzz harness found endless or memory-hungry (docs/robustness.md):
//! numbers no part has — a control point 2³¹ mm away, a sphere of radius 2³² mm, a knot
//! multiplicity 2⁶³ or −1 — are refused at once with the entity named, instead of
//! tessellating for ever or filling the memory; huge direction ratios are a direction.
use mesometry_cad::step::parse_step;
use std::path::Path;
use std::time::Instant;

fn mutated(file: &str, from: &str, to: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-opencascade").join(file);
    let text = std::fs::read_to_string(p).unwrap();
    assert!(text.contains(from), "{file} has no {from}");
    text.replacen(from, to, 1)
}

/// Direction ratios are normalised (ISO 10303-42), so an axis written (0, 0, 2⁶³ − 1) —
/// once refused as not a direction cosine — is the z axis: the same ball as the file.
#[test]
fn huge_direction_ratios_are_a_direction() {
    let text = mutated("sphere.step", "#25 = DIRECTION('',(0.,0.,1.));", "#25 = DIRECTION('',(0.,0.,9223372036854775807));");
    let (m, rep) = parse_step(&text, Path::new("sphere.step")).unwrap();
    assert!(rep.mesh_closed);
    let (lo, hi) = m.mesh.bounds().unwrap();
    assert!((hi - lo).amax() <= 2.0 * 793.75 + 1e-6, "{lo:?} {hi:?}");
}

#[test]
fn absurd_magnitudes_are_refused_naming_the_entity() {
    let cases = [
        ("splinex.step", "#131 = CARTESIAN_POINT('',(0.9,0.1,0.));", "#131 = CARTESIAN_POINT('',(0.9,0.1,2147483648));", "#131"),
        ("sphere.step", "#22 = SPHERICAL_SURFACE('',#23,0.79375);", "#22 = SPHERICAL_SURFACE('',#23,4294967296);", "#22"),
        ("splinex.step", "(4,1,1,4)", "(4,1,9223372036854775807,4)", "9223372036854775807"),
        // A negative multiplicity made truck-stepio build a knot vector until the memory
        // ran out (24 GB for a 10 KB file); zero is no multiplicity either.
        ("splinex.step", "(4,1,1,4)", "(4,-1,1,4)", "B_SPLINE_CURVE_WITH_KNOTS #33: -1 is not"),
        ("splinex.step", "(4,1,1,4)", "(4,0,1,4)", "#33: 0 is not"),
    ];
    for (file, from, to, named) in cases {
        let text = mutated(file, from, to);
        let t = Instant::now();
        let e = parse_step(&text, Path::new(file)).expect_err(to).to_string();
        eprintln!("{to}: {e} ({:?})", t.elapsed());
        assert!(e.contains(named), "{to}: {e}");
    }
}

/// A part of ordinary size keeps the asked tolerance; the budget only coarsens meshes of
/// parts over 100 mm (2·10⁶ tolerances across).
#[test]
fn ordinary_parts_keep_the_asked_tolerance() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-opencascade/washer.step");
    let (m, _) = mesometry_cad::step::read_step(&p).unwrap();
    assert_eq!(m.chordal_tolerance, 0.05);
}
