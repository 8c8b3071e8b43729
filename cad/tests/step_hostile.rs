//! STEP inputs the fuzz harness found endless (docs/robustness.md): numbers no part has —
//! a control point 2³¹ mm away, a sphere of radius 2³² mm, an axis component 2⁶³, a knot
//! multiplicity 2⁶³ — are refused at once with the entity named, instead of tessellating
//! for ever.
use mesometry_cad::step::parse_step;
use std::path::Path;
use std::time::Instant;

fn mutated(file: &str, from: &str, to: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-opencascade").join(file);
    let text = std::fs::read_to_string(p).unwrap();
    assert!(text.contains(from), "{file} has no {from}");
    text.replacen(from, to, 1)
}

#[test]
fn absurd_magnitudes_are_refused_naming_the_entity() {
    let cases = [
        ("splinex.step", "#131 = CARTESIAN_POINT('',(0.9,0.1,0.));", "#131 = CARTESIAN_POINT('',(0.9,0.1,2147483648));", "#131"),
        ("sphere.step", "#22 = SPHERICAL_SURFACE('',#23,0.79375);", "#22 = SPHERICAL_SURFACE('',#23,4294967296);", "#22"),
        ("sphere.step", "#25 = DIRECTION('',(0.,0.,1.));", "#25 = DIRECTION('',(0.,0.,9223372036854775807));", "#25"),
        ("splinex.step", "(4,1,1,4)", "(4,1,9223372036854775807,4)", "9223372036854775807"),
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
