//! STEP files whose structure would overflow the stack in ruststep or truck-stepio (an
//! abort no `catch_unwind` sees): refused with a message before they get there.
use mesometry_cad::step::read_step;
use mesometry_cad::CadError;
use mesometry_core::SurfaceGeometry;
use std::path::Path;

fn message(e: CadError) -> String {
    e.to_string()
}

/// Found by the fuzz harness (seed 101): a mutant of the OpenCascade box whose entities
/// #341 and #342 refer to each other; truck-stepio's resolution recursed until the stack
/// overflowed. Now one line naming the cycle.
#[test]
fn a_reference_cycle_is_refused_naming_it() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz-found/reference-cycle.step");
    let e = message(read_step(&p).unwrap_err());
    assert!(e.contains("reference-cycle.step"), "{e}");
    assert!(e.contains("#341 → #342 → #341") && e.contains("reference cycle"), "{e}");
}

/// 20 000 nested parentheses overflowed ruststep's recursive-descent parser (measured
/// before the guard); the file is refused at the line where the nesting passes 32.
#[test]
fn deep_nesting_is_refused_with_its_line() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("deep.step");
    let text = format!(
        "ISO-10303-21;\nHEADER;\nFILE_DESCRIPTION((''),'2;1');\nFILE_NAME('','',(''),(''),'','','');\n\
         FILE_SCHEMA(('X'));\nENDSEC;\nDATA;\n#1=A({}1.{});\nENDSEC;\nEND-ISO-10303-21;\n",
        "(".repeat(20_000),
        ")".repeat(20_000)
    );
    std::fs::write(&p, text).unwrap();
    match read_step(&p).unwrap_err() {
        CadError::File { line, message, .. } => {
            assert_eq!(line, Some(8));
            assert!(message.contains("nest deeper than 32"), "{message}");
        }
        e => panic!("{e}"),
    }
}

/// Found by the fuzz harness (seed 202): `sphere.step` with its axis written as the
/// direction ratios (65535, 0, 1). ISO 10303-42 normalises direction ratios; truck took
/// them as written and tessellated a ball 100 m across for 4.5 s. Now the same ball as
/// the original file, at the same tessellation, but turned to the new axis.
#[test]
fn unnormalised_direction_ratios_mean_the_same_direction() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-opencascade");
    let text = std::fs::read_to_string(dir.join("sphere.step")).unwrap();
    // At 1 µm: the tolerance does not enter the question and the default 0.05 µm makes
    // 156k triangles per import.
    let opts = mesometry_cad::step::StepReadOptions { chordal_tolerance: 1.0, ..Default::default() };
    let (m0, _) = mesometry_cad::step::parse_step_with(&text, Path::new("sphere.step"), &opts).unwrap();
    let old = "#25 = DIRECTION('',(0.,0.,1.));";
    assert!(text.contains(old), "fixture changed");
    for ratios in ["(0.,0.,65535.)", "(0,0,3)", "(65535,0.,1.)"] {
        let t = text.replace(old, &format!("#25 = DIRECTION('',{ratios});"));
        let (m, rep) = mesometry_cad::step::parse_step_with(&t, Path::new("mutant.step"), &opts).unwrap();
        let (lo, hi) = m.mesh.bounds().unwrap();
        // A ball of radius 793.75 µm about the origin, whatever its axis.
        assert!((hi - lo).amax() < 2.0 * 793.75 + 1e-6, "{ratios}: bounds {lo:?} {hi:?}");
        assert!(rep.mesh_closed, "{ratios}: {:?}", rep.closedness);
        // Same tessellation density, so the same volume to its rounding (the triangles are
        // the original's up to a rotation) — well inside the chordal bound area × 2ε.
        let bound = m0.mesh.area() * 2.0 * m0.chordal_tolerance;
        assert!((m.mesh.volume() - m0.mesh.volume()).abs() < bound, "{ratios}: {} vs {}", m.mesh.volume(), m0.mesh.volume());
    }
    let zero = text.replace(old, "#25 = DIRECTION('',(0.,0.,0.));");
    let e = mesometry_cad::step::parse_step(&zero, Path::new("zero.step")).unwrap_err().to_string();
    assert!(e.contains("DIRECTION #25") && e.contains("no direction"), "{e}");
}

/// Found by the fuzz harness (seed 304): a mutant with two entities named #341 — the
/// PCURVE of the first finding and a context. The checks saw the context, truck-stepio
/// the PCURVE, whose cycle overflowed the stack. Instance names must be unique: refused,
/// naming the line of the second definition.
#[test]
fn a_duplicate_instance_name_is_refused_with_its_line() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz-found/duplicate-id-cycle.step");
    match read_step(&p).unwrap_err() {
        CadError::File { line, message, .. } => {
            assert_eq!(line, Some(415), "{message}");
            assert!(message.contains("#341 is defined twice"), "{message}");
        }
        e => panic!("{e}"),
    }
}

fn fixture(name: &str) -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-opencascade").join(name)).unwrap()
}

/// Found by the fuzz harness (seed 413): `splinex.step` with a plane placed on a 2-D
/// direction as its axis; truck's curve division then recursed for ever (the watchdog
/// ended it after 50 s). Placements must be built from points and directions of their
/// dimension, and a 3-D placement's two directions must span a frame.
#[test]
fn a_placement_of_the_wrong_dimension_or_without_a_frame_is_refused() {
    let text = fixture("splinex.step");
    let from = "#81 = AXIS2_PLACEMENT_3D('',#82,#83,#84);";
    assert!(text.contains(from));
    for (to, says) in [
        ("#81 = AXIS2_PLACEMENT_3D('',#82,#255,#84);", "DIRECTION #255 has 2 coordinates, the placement needs 3"),
        ("#81 = AXIS2_PLACEMENT_3D('',#82,#84,#84);", "axis and reference direction are parallel"),
        ("#81 = AXIS2_PLACEMENT_3D('',#83,#83,#84);", "#83 is DIRECTION where a CARTESIAN_POINT is required"),
    ] {
        let e = mesometry_cad::step::parse_step(&text.replace(from, to), Path::new("m.step")).unwrap_err().to_string();
        assert!(e.contains("AXIS2_PLACEMENT_3D #81") && e.contains(says), "{to}: {e}");
    }
}

/// Found by the fuzz harness (seed 404): `sphere.step` with radius 256 mm — a valid
/// file, a ball 0.5 m across. The triangle budget holds its mesh to the budget asked:
/// the tolerance is raised and says why.
#[test]
fn a_large_valid_part_is_meshed_within_the_triangle_budget() {
    let text = fixture("sphere.step").replace("#22 = SPHERICAL_SURFACE('',#23,0.79375);", "#22 = SPHERICAL_SURFACE('',#23,256);");
    let opts = mesometry_cad::step::StepReadOptions { chordal_tolerance: 1.0, triangle_budget: 1e5 };
    let (m, rep) = mesometry_cad::step::parse_step_with(&text, Path::new("big.step"), &opts).unwrap();
    let SurfaceGeometry::Sphere(s) = &m.faces[0].surface else { panic!("{:?}", m.faces[0].surface) };
    assert!((s.radius - 256_000.0).abs() < 1e-6);
    assert!(m.mesh.triangles.len() as f64 <= 1e5, "{} triangles", m.mesh.triangles.len());
    assert!(rep.tolerance_raised_for.as_deref().is_some_and(|w| w.starts_with("triangle budget")), "{rep:?}");
    assert!(m.chordal_tolerance > 1.0 && rep.mesh_closed);
    // The mesh still holds the ball's volume to its chordal tolerance: |ΔV| ≤ area × ε.
    let v = 4.0 / 3.0 * std::f64::consts::PI * s.radius.powi(3);
    assert!((m.mesh.volume() - v).abs() <= m.mesh.area() * m.chordal_tolerance, "{} vs {v}", m.mesh.volume());
    // A budget below 100 triangles is refused.
    let bad = mesometry_cad::step::StepReadOptions { triangle_budget: 10.0, ..opts };
    assert!(mesometry_cad::step::parse_step_with(&text, Path::new("big.step"), &bad).is_err());
}
