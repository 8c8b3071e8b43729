//! STEP import and export (`mesometry_cad::step`).
//!
//! Truth for the import: the STEP files written by OpenCascade 7.9 in
//! `tests/data/step-opencascade/` with OpenCascade's own face types, volumes and areas
//! (README there), and the radii written in the files' own entities.
use mesometry_cad::step::{parse_step, parse_step_with, read_step, write_step, StepImportReport, StepReadOptions, TRIANGLE_BUDGET};
use mesometry_cad::{calibration_ball, helical_spring, liga_gear, BallParams, CadError, GearParams, SpringParams};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::{register, RegisterOptions};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Surface, SurfaceGeometry, Units};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-opencascade").join(name)
}

fn counts(pairs: &[(&str, usize)]) -> BTreeMap<String, usize> {
    pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect()
}

/// Largest distance from the tessellation to the exact face surface, sampled at every
/// triangle's centroid and edge mid points (the points farthest from a curved surface
/// for a triangle whose corners lie on it), in µm.
fn max_mesh_deviation(m: &Model) -> f64 {
    let mut worst: f64 = 0.0;
    for t in 0..m.mesh.triangles.len() {
        let [a, b, c] = m.mesh.triangle(t);
        let f = &m.faces[m.mesh.face_ids[t] as usize];
        for p in [
            nalgebra::Point3::from((a.coords + b.coords + c.coords) / 3.0),
            nalgebra::Point3::from((a.coords + b.coords) / 2.0),
            nalgebra::Point3::from((b.coords + c.coords) / 2.0),
            nalgebra::Point3::from((c.coords + a.coords) / 2.0),
        ] {
            worst = worst.max(f.surface.project(&p).signed_distance.abs());
        }
    }
    worst
}

struct Occ {
    file: &'static str,
    kinds: &'static [(&'static str, usize)],
    volume_mm3: f64,
    area_mm2: f64,
}

const OCC: &[Occ] = &[
    Occ { file: "washer.step", kinds: &[("plane", 3), ("cylinder", 2)], volume_mm3: 0.0360110285, area_mm2: 0.854175838 },
    Occ { file: "gear.step", kinds: &[("plane", 62), ("cylinder", 1)], volume_mm3: 0.089531793, area_mm2: 1.91836159 },
    Occ { file: "sphere.step", kinds: &[("sphere", 1)], volume_mm3: 2.09478678, area_mm2: 7.91730436 },
    Occ {
        file: "filletbox.step",
        kinds: &[("plane", 6), ("cylinder", 12), ("sphere", 8)],
        volume_mm3: 0.381595865,
        area_mm2: 2.99380521,
    },
    Occ { file: "splinex.step", kinds: &[("plane", 5), ("nurbs", 1)], volume_mm3: 0.099, area_mm2: 1.64046014 },
];

fn radii(m: &Model, kind: &str) -> Vec<f64> {
    let mut r: Vec<f64> = m
        .faces
        .iter()
        .filter_map(|f| match (&f.surface, kind) {
            (SurfaceGeometry::Cylinder(c), "cylinder") => Some(c.radius),
            (SurfaceGeometry::Sphere(s), "sphere") => Some(s.radius),
            _ => None,
        })
        .collect();
    r.sort_by(f64::total_cmp);
    r
}

#[test]
fn opencascade_files_import_with_their_face_types_volumes_and_areas() {
    for occ in OCC {
        let (m, rep): (Model, StepImportReport) = read_step(&data(occ.file)).unwrap_or_else(|e| panic!("{}: {e}", occ.file));
        let dev = max_mesh_deviation(&m);
        let (v, a) = (m.mesh.volume(), m.mesh.area());
        let (v_occ, a_occ) = (occ.volume_mm3 * 1e9, occ.area_mm2 * 1e6);
        println!(
            "{}: {:?} unit {:?} closed {} instances {} triangles {} dev {dev:.3e} µm  V {v:.6e} (ΔV/V {:.2e})  A {a:.6e} (ΔA/A {:.2e})",
            occ.file,
            rep.face_counts,
            rep.unit,
            rep.mesh_closed,
            rep.instances.len(),
            m.mesh.triangles.len(),
            (v - v_occ) / v_occ,
            (a - a_occ) / a_occ
        );
        assert_eq!(rep.face_counts, counts(occ.kinds), "{}", occ.file);
        // Far below the triangle budget: meshed at the asked (default) tolerance.
        assert_eq!(rep.tolerance_raised_for, None, "{}", occ.file);
        assert_eq!(rep.tessellation_tolerance_um, StepReadOptions::default().chordal_tolerance, "{}", occ.file);
        assert_eq!(m.chordal_tolerance, rep.tessellation_tolerance_um, "{}", occ.file);
        // The estimate is truck's own full-grid division of each face's (u, v) box: an upper
        // bound on the triangles of the trimmed faces, within a small factor of them.
        let nt = m.mesh.triangles.len();
        assert!(nt <= rep.estimated_triangles && (rep.estimated_triangles as f64) < 4.0 * nt as f64, "{}: {nt} vs {}", occ.file, rep.estimated_triangles);
        assert_eq!(rep.unit, Units::Millimetre);
        assert_eq!(m.units, Units::Millimetre);
        assert!((rep.unit_to_micrometres - 1000.0).abs() < 1e-12);
        assert!(rep.mesh_closed, "{}", occ.file);
        assert_eq!(rep.shells_reoriented, 0, "{}", occ.file);
        // The file's orientation flags and truck's oriented tessellation agree on every face.
        assert_eq!(rep.orientation_flips, 0, "{}", occ.file);
        assert!(m.mesh.check_closed().is_closed_and_oriented());
        // One feature per face.
        assert_eq!(m.features.len(), m.faces.len());
        assert!(m.faces.iter().enumerate().all(|(i, f)| f.feature.map(|x| x.0 as usize) == Some(i)));
        // The tessellation stays within the chordal tolerance of the exact surfaces (plus
        // the 1e-7 mm = 1e-4 µm confusion tolerance OpenCascade writes vertices with).
        let eps = m.chordal_tolerance;
        assert!(dev <= eps + 1e-4, "{}: mesh {dev} µm off the exact surfaces", occ.file);
        // Volume: the mesh and the exact solid differ by a shell no thicker than the chordal
        // deviation over the whole surface, |ΔV| ≤ A·ε. Area: an inscribed facet of a
        // surface of curvature radius ρ with sagitta ≤ ε has an area deficit ≤ 2ε/ρ
        // relative (a spherical cap against its chord disc: ε/(2ρ)), so
        // |ΔA| ≤ A·2ε/ρ_min; with ρ_min ≥ 100 µm (the fillets) and ε = 0.05 µm that is
        // A·1e-3. Both bounds are OpenCascade's own exact figures (9 digits) against ours.
        let eps_b = eps + 1e-4;
        assert!((v - v_occ).abs() <= a_occ * eps_b, "{}: V {v} vs {v_occ}", occ.file);
        let rho_min = 100.0;
        assert!((a - a_occ).abs() <= a_occ * 2.0 * eps_b / rho_min, "{}: A {a} vs {a_occ}", occ.file);
    }
}

#[test]
fn radii_are_the_files_numbers_in_micrometres() {
    // Values written in the files' CYLINDRICAL_SURFACE / SPHERICAL_SURFACE entities (mm),
    // times 1000; 1e-9 mm = 1e-6 µm.
    let tol = 1e-6;
    let (g, _) = read_step(&data("gear.step")).unwrap();
    let r = radii(&g, "cylinder");
    assert_eq!(r.len(), 1);
    assert!((r[0] - 120.0).abs() < tol, "gear bore {r:?}");
    let (w, _) = read_step(&data("washer.step")).unwrap();
    let r = radii(&w, "cylinder");
    assert!((r[0] - 100.0).abs() < tol && (r[1] - 300.0).abs() < tol, "washer {r:?}");
    let (s, _) = read_step(&data("sphere.step")).unwrap();
    let r = radii(&s, "sphere");
    assert!((r[0] - 793.75).abs() < tol, "ball {r:?}"); // Ø 1.5875 mm = 1/16 in
    let (b, _) = read_step(&data("filletbox.step")).unwrap();
    for k in ["cylinder", "sphere"] {
        assert!(radii(&b, k).iter().all(|r| (r - 100.0).abs() < tol), "fillet {k}");
    }
    // The washer's bore faces the axis: reversed cylinder; the rim does not.
    for f in &w.faces {
        if let SurfaceGeometry::Cylinder(c) = &f.surface {
            assert_eq!(f.reversed, c.radius < 200.0, "r {}", c.radius);
        }
    }
}

#[test]
fn the_files_unit_is_honoured() {
    // The sphere file rewritten in inches and in metres: same ball in µm.
    let text = std::fs::read_to_string(data("sphere.step")).unwrap();
    let inch = text
        .replace("0.79375));", "0.03125));")
        .replace("#22 = SPHERICAL_SURFACE('',#23,0.79375);", "#22 = SPHERICAL_SURFACE('',#23,0.03125);")
        .replace(
            "#28 = ( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT(.MILLI.,.METRE.) );",
            "#28 = ( CONVERSION_BASED_UNIT('INCH',#33) LENGTH_UNIT() NAMED_UNIT(#34) );\n\
             #33 = LENGTH_MEASURE_WITH_UNIT(LENGTH_MEASURE(25.4),#35);\n\
             #34 = DIMENSIONAL_EXPONENTS(1.,0.,0.,0.,0.,0.,0.);\n\
             #35 = ( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT(.MILLI.,.METRE.) );",
        );
    assert!(inch.contains("0.03125);"));
    let (m, rep) = parse_step(&inch, Path::new("sphere-inch.step")).unwrap();
    assert_eq!(rep.unit, Units::Inch);
    assert!((rep.unit_to_micrometres - 25_400.0).abs() < 1e-9);
    assert!((radii(&m, "sphere")[0] - 793.75).abs() < 1e-6);
    let metre = text
        .replace("0.79375);", "7.9375E-04);")
        .replace("SI_UNIT(.MILLI.,.METRE.)", "SI_UNIT($,.METRE.)");
    let (m, rep) = parse_step(&metre, Path::new("sphere-m.step")).unwrap();
    assert_eq!(rep.unit, Units::Metre);
    assert!((radii(&m, "sphere")[0] - 793.75).abs() < 1e-6);
    // The mesh is in µm as well: its volume is the ball's, 4/3 π r³ within A·ε.
    let r: f64 = 793.75;
    let v = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    let a = 4.0 * std::f64::consts::PI * r * r;
    assert!((m.mesh.volume() - v).abs() <= a * (m.chordal_tolerance + 1e-4));
}

#[test]
fn cloud_on_the_imported_washer_registers_like_the_native_model() {
    let (m, _) = read_step(&data("washer.step")).unwrap();
    // 3 µm spacing: ~95 000 samples on 0.854 mm².
    let cloud = sample_surface(&m, &SampleOptions { spacing: 3.0, face_ids: false }).unwrap();
    let truth = Isometry3::from_parts(
        Translation3::new(2.5, -1.75, 1.25),
        UnitQuaternion::from_euler_angles(0.004, -0.003, 0.006),
    );
    let moved: Vec<_> = cloud.points.iter().map(|p| truth.inverse_transform_point(p)).collect();
    let index = ModelIndex::new(&m).unwrap();
    let reg = register(&moved, &index, &Isometry3::identity(), &RegisterOptions::default()).unwrap();
    let dt = (reg.transform.translation.vector - truth.translation.vector).norm();
    let dr = reg.transform.rotation.angle_to(&truth.rotation);
    println!("washer registration: {} points, Δt {dt:.3e} µm, Δθ {dr:.3e} rad, rms {:.3e}", moved.len(), reg.rms);
    assert!(reg.converged);
    // Noise-free points on the exact surfaces: only rounding and the solver's stopping
    // tolerance remain.
    assert!(dt < 1e-6 && dr < 1e-8, "Δt {dt} µm, Δθ {dr} rad");
}

#[test]
fn built_in_gear_and_ball_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let gear = liga_gear(&GearParams::default()).unwrap();
    let ball = calibration_ball(&BallParams::default()).unwrap();
    for (name, model) in [("gear", &gear), ("ball", &ball)] {
        let path = dir.path().join(format!("{name}.step"));
        write_step(model, &path).unwrap_or_else(|e| panic!("{name}: {e}"));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("SI_UNIT(.MILLI.,.METRE.)"));
        let (back, rep) = read_step(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (v0, v1) = (model.mesh.volume(), back.mesh.volume());
        let a = model.mesh.area();
        println!("{name}: {:?} → {:?}; V {v0:.6e} → {v1:.6e}", model.face_kind_counts(), rep.face_counts);
        assert_eq!(rep.face_counts, model.face_kind_counts(), "{name}");
        assert!(rep.mesh_closed, "{name}: {:?}", rep.closedness);
        assert_eq!(rep.orientation_flips, 0, "{name}");
        // Same outward sides as the native model, face by face (the writer keeps the order).
        let rev = |m: &Model| m.faces.iter().map(|f| f.reversed).collect::<Vec<_>>();
        assert_eq!(rev(&back), rev(model), "{name}");
        // Radii come back exactly (the cylinders travel as exact rational patches and are
        // recognised again; 1e-6 µm = 1e-9 mm).
        for kind in ["cylinder", "sphere"] {
            let (r0, r1) = (radii(model, kind), radii(&back, kind));
            assert_eq!(r0.len(), r1.len());
            let worst = r0.iter().zip(&r1).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            println!("{name}: worst {kind} radius change {worst:.3e} µm");
            assert!(worst < 1e-6, "{name} {kind}: {worst}");
        }
        // Both meshes are within their chordal tolerances of the same exact solid.
        assert!((v1 - v0).abs() <= a * (model.chordal_tolerance + back.chordal_tolerance), "{name}: {v0} vs {v1}");
    }
}

#[test]
fn built_in_spring_round_trips_with_its_coil_split_at_the_seam() {
    let dir = tempfile::tempdir().unwrap();
    let spring = helical_spring(&SpringParams::default()).unwrap();
    // The exported B-rep: coil cut at its seam into two welded halves, a closed shell.
    let shell = mesometry_cad::brep::model_to_truck(&spring).unwrap();
    assert_eq!(shell.len(), 4);
    assert_eq!(shell.shell_condition(), truck_modeling::topology::ShellCondition::Closed);
    let path = dir.path().join("spring.step");
    write_step(&spring, &path).unwrap();
    // Read at the default options: truck-meshalgo divides each coil half's parameter
    // domain as one tensor grid fine enough for its worst spot, ~10⁷ triangles at the
    // default 0.05 µm (measured 400 s); the triangle budget raises the tolerance.
    let text = std::fs::read_to_string(&path).unwrap();
    let t0 = std::time::Instant::now();
    let (back, rep) = parse_step(&text, &path).unwrap();
    println!(
        "spring: import {:.1} s, {} triangles (estimated {}), tolerance {} µm: {:?}",
        t0.elapsed().as_secs_f64(),
        back.mesh.triangles.len(),
        rep.estimated_triangles,
        rep.tessellation_tolerance_um,
        rep.tolerance_raised_for
    );
    println!("spring: {:?} → {:?}", spring.face_kind_counts(), rep.face_counts);
    // What the budget gives: a doubling of the asked tolerance (never the asked one: 0.05 µm
    // would make ~10⁷), recorded as the model's, whose estimate fits the budget and is
    // an upper bound of the triangles truck made (the coil halves are whole (u, v) rectangles,
    // so the full-grid estimate is nearly exact: within 5 %).
    let asked = StepReadOptions::default().chordal_tolerance;
    let doublings = (rep.tessellation_tolerance_um / asked).log2();
    assert!(doublings >= 1.0 && (doublings - doublings.round()).abs() < 1e-9, "{}", rep.tessellation_tolerance_um);
    assert_eq!(back.chordal_tolerance, rep.tessellation_tolerance_um);
    assert!(rep.tolerance_raised_for.as_deref().is_some_and(|w| w.starts_with("triangle budget")), "{:?}", rep.tolerance_raised_for);
    let nt = back.mesh.triangles.len() as f64;
    assert!(rep.estimated_triangles as f64 <= TRIANGLE_BUDGET, "{}", rep.estimated_triangles);
    assert!(nt <= rep.estimated_triangles as f64 && rep.estimated_triangles as f64 <= 1.05 * nt, "{nt} vs {}", rep.estimated_triangles);
    // The coil (closed in v) travels as two exact NURBS halves, cut at v = 1/2; the caps stay planes.
    assert_eq!(rep.face_counts, counts(&[("nurbs", 2), ("plane", 2)]));
    assert!(rep.mesh_closed, "{:?}", rep.closedness);
    assert!(back.mesh.check_closed().is_closed_and_oriented(), "{:?}", back.mesh.check_closed());
    assert_eq!(rep.orientation_flips, 0);
    // Volume: the native mesh's vertices lie on the NURBS coil and exact caps, the
    // re-imported one's on the same surfaces (to 1e-6 µm, below); each is within its
    // chordal tolerance of that solid everywhere, so the volumes differ by at most
    // area × (sum of the two chordal tolerances).
    let (v0, v1, a) = (spring.mesh.volume(), back.mesh.volume(), spring.mesh.area());
    let bound = a * (spring.chordal_tolerance + back.chordal_tolerance);
    println!("spring: V {v0:.6e} → {v1:.6e} µm³, |ΔV| {:.3e} ≤ {bound:.3e}", (v1 - v0).abs());
    assert!((v1 - v0).abs() <= bound, "{v0} vs {v1}");
    // Every re-imported coil point lies on the native coil surface: the halves are
    // knot-inserted copies of its control net (exact in exact arithmetic), scaled µm → mm → µm.
    let native = &spring.faces[0].surface;
    let mut worst: f64 = 0.0;
    let mut n = 0;
    for f in back.faces.iter().filter(|f| matches!(f.surface, SurfaceGeometry::Nurbs(_))) {
        let SurfaceGeometry::Nurbs(s) = &f.surface else { unreachable!() };
        let (du, dv) = s.domain();
        for i in 0..=200 {
            for j in 0..=8 {
                let u = du[0] + (du[1] - du[0]) * i as f64 / 200.0;
                let v = dv[0] + (dv[1] - dv[0]) * j as f64 / 8.0;
                let p = f.surface.as_surface().point_at(u, v);
                worst = worst.max(native.project(&p).signed_distance.abs());
                n += 1;
            }
        }
    }
    println!("spring: {n} coil samples, worst distance to the native coil {worst:.3e} µm");
    assert_eq!(n, 2 * 201 * 9);
    assert!(worst < 1e-6, "{worst}");
}

fn expect_err(text: &str) -> CadError {
    match parse_step(text, Path::new("bad.step")) {
        Ok(_) => panic!("accepted:\n{}", &text[..text.len().min(300)]),
        Err(e) => e,
    }
}

#[test]
fn malformed_step_gives_typed_errors() {
    let good = std::fs::read_to_string(data("washer.step")).unwrap();
    // Truncated in the middle of the DATA section.
    let e = expect_err(&good[..good.len() / 2]);
    assert!(matches!(e, CadError::File { .. }), "{e}");
    // Garbage.
    let e = expect_err("this is not a STEP file\n\x01\x02");
    assert!(matches!(e, CadError::File { .. }), "{e}");
    assert!(e.to_string().contains("bad.step"));
    let e = expect_err("");
    assert!(matches!(e, CadError::File { .. }), "{e}");
    // A syntax error on a known line: the line is reported.
    let mut lines: Vec<&str> = good.lines().collect();
    let n = lines.iter().position(|l| l.starts_with("#20 ")).unwrap();
    lines[n] = "#20 = VERTEX_POINT('',#21;";
    let e = expect_err(&lines.join("\n"));
    println!("{e}");
    assert!(matches!(e, CadError::File { .. }), "{e}");
    // An OFFSET_SURFACE under a face: named with its entity id.
    let sphere = std::fs::read_to_string(data("sphere.step")).unwrap();
    let offset = sphere.replace(
        "#17 = ADVANCED_FACE('',(#18),#22,.T.);",
        "#17 = ADVANCED_FACE('',(#18),#99,.T.);\n#99 = OFFSET_SURFACE('',#22,0.01,.F.);",
    );
    let e = expect_err(&offset);
    println!("{e}");
    assert!(matches!(&e, CadError::Unsupported(m) if m.contains("#99") && m.contains("OFFSET_SURFACE")), "{e}");
    // An edge on an OFFSET_CURVE_3D: named with its entity id.
    let edge = good.replace(
        "#21 = EDGE_CURVE('',#22,#24,#26,.T.);",
        "#21 = EDGE_CURVE('',#22,#24,#999,.T.);\n#999 = OFFSET_CURVE_3D('',#27,0.01,.F.,#30);",
    );
    let e = expect_err(&edge);
    println!("{e}");
    assert!(matches!(&e, CadError::Unsupported(m) if m.contains("#999") && m.contains("OFFSET_CURVE_3D")), "{e}");
    // No unit.
    let e = expect_err(&sphere.replace("GLOBAL_UNIT_ASSIGNED_CONTEXT(\n(#28,#29,#30))", ""));
    assert!(matches!(e, CadError::File { .. }), "{e}");
    // No solid at all.
    let e = expect_err(&sphere.replace("#16 = CLOSED_SHELL('',(#17));", ""));
    assert!(matches!(e, CadError::File { .. } | CadError::Unsupported(_)), "{e}");
    // A face referring to a missing surface entity.
    let e = expect_err(&sphere.replace("#22 = SPHERICAL_SURFACE('',#23,0.79375);", ""));
    assert!(matches!(&e, CadError::File { message, .. } if message.contains("#22")), "{e}");
    // A negative radius.
    let e = expect_err(&sphere.replace("#22 = SPHERICAL_SURFACE('',#23,0.79375);", "#22 = SPHERICAL_SURFACE('',#23,-0.79375);"));
    assert!(matches!(&e, CadError::File { message, .. } if message.contains("radius")), "{e}");
    // A radius below the tessellation tolerance (truck panics inside): still an error.
    let tiny = sphere.replace("0.79375", "1.0E-08");
    let e = expect_err(&tiny);
    assert!(matches!(&e, CadError::File { message, .. } if message.contains("radius")), "{e}");
    // Every prefix of a real file: an error or a model, never a panic.
    let w = good.as_bytes();
    for cut in (0..w.len()).step_by(w.len() / 40) {
        let _ = parse_step(&String::from_utf8_lossy(&w[..cut]), Path::new("cut.step"));
    }
    // A missing file.
    assert!(matches!(read_step(Path::new("/nonexistent/x.step")), Err(CadError::File { .. })));
}



#[test]
fn asked_tolerance_is_kept_and_recorded_when_within_the_budget() {
    let path = data("washer.step");
    let text = std::fs::read_to_string(&path).unwrap();
    let (m, rep) = parse_step_with(&text, &path, &StepReadOptions { chordal_tolerance: 1.0, ..Default::default() }).unwrap();
    assert_eq!(rep.tolerance_raised_for, None);
    assert_eq!(rep.tessellation_tolerance_um, 1.0);
    assert_eq!(m.chordal_tolerance, 1.0);
    assert!(rep.mesh_closed, "{:?}", rep.closedness);
}
