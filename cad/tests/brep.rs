//! truck-modeling B-rep ↔ Model: a washer with keyway flats and the gear profile built by
//! truck's builder come back with the same face kinds and volume as our own extrusion.
use mesometry_cad::brep::{extrude_to_truck, truck_solid_to_model};
use mesometry_cad::gear::{gear_profile, FlankKind, GearParams};
use mesometry_cad::{extrude, CadError, ExtrudeOptions, Profile, ProfileEdge, ProfileLoop, ProfileSegment};
use mesometry_core::{Surface, SurfaceGeometry};
use std::f64::consts::PI;

/// Washer: outer circle r = 300 (two half arcs), bore r = 100 with flats y = ±90.
fn washer() -> Profile {
    let arc = |r: f64, a0: f64, sw: f64| ProfileSegment::Arc { center: [0.0, 0.0], radius: r, start_angle: a0, sweep: sw };
    let (r, d) = (100.0f64, 90.0f64);
    let x = (r * r - d * d).sqrt();
    let b = (d / r).asin();
    Profile {
        loops: vec![
            ProfileLoop {
                edges: vec![ProfileEdge::new(arc(300.0, 0.0, PI), Some("rim")), ProfileEdge::new(arc(300.0, PI, PI), Some("rim"))],
            },
            ProfileLoop {
                edges: vec![
                    ProfileEdge::new(arc(r, -b, 2.0 * b), Some("bore")),
                    ProfileEdge::new(ProfileSegment::Line { from: [x, d], to: [-x, d] }, Some("flat")),
                    ProfileEdge::new(arc(r, PI - b, 2.0 * b), Some("bore")),
                    ProfileEdge::new(ProfileSegment::Line { from: [-x, -d], to: [x, -d] }, Some("flat")),
                ],
            },
        ],
    }
}

#[test]
fn washer_round_trips_through_truck_with_exact_faces() {
    let p = washer();
    let opts = ExtrudeOptions::default();
    let solid = extrude_to_truck(&p, &opts).unwrap();
    let (m, info) = truck_solid_to_model(&solid, "washer", 0.05).unwrap();
    let ours = extrude(&p, &opts).unwrap();
    eprintln!("washer via truck: {:?} {info:?}; ours {:?}", m.face_kind_counts(), ours.face_kind_counts());
    assert_eq!(m.face_kind_counts(), ours.face_kind_counts());
    assert_eq!(info.polyline_trim_curves, 0);
    let r = m.mesh.check_closed();
    assert!(r.is_closed_and_oriented(), "{r:?}");
    // Exact area: annulus minus the two bore segments beyond the flats.
    let (rb, d) = (100.0f64, 90.0f64);
    let seg = rb * rb * (d / rb).acos() - d * (rb * rb - d * d).sqrt();
    let area = PI * (300.0f64.powi(2) - rb * rb) + 2.0 * seg;
    let exact = area * 150.0;
    // Chords within 0.05 µm of the arcs: at most perimeter·tol·h ≈ 1.2e-4 relative.
    for (name, v) in [("truck", m.mesh.volume()), ("ours", ours.mesh.volume())] {
        let rel = (v - exact) / exact;
        eprintln!("{name}: volume rel. error {rel:.2e}");
        assert!(rel.abs() < 2e-4, "{name}: {rel}");
    }
    // Cylinders carry the drawn radii, bores point their outward normal at the axis.
    for f in &m.faces {
        if let SurfaceGeometry::Cylinder(c) = &f.surface {
            assert!((c.radius - 300.0).abs() < 1e-9 || (c.radius - 100.0).abs() < 1e-9, "{}", c.radius);
            assert_eq!(f.reversed, (c.radius - 100.0).abs() < 1e-9);
            assert!((c.placement.axis.z.abs() - 1.0).abs() < 1e-12);
        }
    }
    // Every mesh vertex lies on its face's exact surface (truck-meshalgo puts them on the
    // B-rep; cylinders recognised from truck's rational arcs are exact to rounding).
    for (t, tri) in m.mesh.triangles.iter().enumerate() {
        let f = &m.faces[m.mesh.face_ids[t] as usize];
        for &v in tri {
            let q = m.mesh.vertices[v as usize];
            assert!(f.surface.signed_distance(&q).abs() < 1e-7, "{:?}", f.surface.kind());
        }
    }
}

#[test]
fn gear_profile_round_trips_through_truck() {
  for flank in [FlankKind::Facets(13), FlankKind::Spline] {
    let gp = GearParams { flank, ..Default::default() };
    let p = gear_profile(&gp).unwrap();
    let opts = ExtrudeOptions { z_top: gp.thickness, ..Default::default() };
    let solid = extrude_to_truck(&p, &opts).unwrap();
    let (m, info) = truck_solid_to_model(&solid, "gear", 0.05).unwrap();
    let ours = extrude(&p, &opts).unwrap();
    eprintln!("gear via truck: {:?} {info:?}", m.face_kind_counts());
    assert_eq!(m.face_kind_counts(), ours.face_kind_counts());
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    let (vt, vo) = (m.mesh.volume(), ours.mesh.volume());
    eprintln!("gear volume truck {vt:.1} ours {vo:.1} rel {:.2e}", (vt - vo) / vo);
    // Both tessellate the same exact solid within 0.05 µm chords.
    assert!(((vt - vo) / vo).abs() < 5e-4);
  }
}

#[test]
fn drafts_are_unsupported_in_truck_extrusion() {
    let mut p = washer();
    p.loops[0].edges[0].draft_deg = 0.5;
    assert!(matches!(extrude_to_truck(&p, &ExtrudeOptions::default()), Err(CadError::Unsupported(_))));
    let bad = ExtrudeOptions { z_top: -1.0, ..Default::default() };
    assert!(matches!(extrude_to_truck(&washer(), &bad), Err(CadError::InvalidParameter(_))));
}

/// Model → truck → Model: same faces (count and kinds), a closed truck shell, and the
/// re-tessellated volume equal to the original's.
fn round_trip(m: &mesometry_core::Model, name: &str) -> mesometry_core::Model {
    use mesometry_cad::brep::{model_to_truck, truck_shell_to_model};
    use truck_modeling::topology::ShellCondition;
    let shell = model_to_truck(m).unwrap();
    assert_eq!(shell.len(), m.faces.len());
    assert_eq!(shell.shell_condition(), ShellCondition::Closed, "{name}");
    let (back, info) = truck_shell_to_model(&shell, name, 0.05).unwrap();
    eprintln!("{name}: {:?} → {:?} {info:?}", m.face_kind_counts(), back.face_kind_counts());
    assert_eq!(back.faces.len(), m.faces.len());
    assert!(back.mesh.check_closed().is_closed_and_oriented(), "{name}");
    let (vb, vm) = (back.mesh.volume(), m.mesh.volume());
    let rel = (vb - vm) / vm;
    eprintln!("{name}: volume truck {vb:.1} model {vm:.1} rel {rel:.2e}");
    // Both tessellate the same solid with chords within 0.05 µm of it: the volume error of
    // each is at most perimeter·tol·h / (area·h) ≲ 2e-4 (see the washer test).
    assert!(rel.abs() < 5e-4, "{name}: {rel}");
    back
}

#[test]
fn model_to_truck_round_trips_washer_and_gears() {
    let washer_model = extrude(&washer(), &ExtrudeOptions::default()).unwrap();
    let back = round_trip(&washer_model, "washer");
    assert_eq!(back.face_kind_counts(), washer_model.face_kind_counts());
    let gear = mesometry_cad::liga_gear(&GearParams::default()).unwrap();
    let back = round_trip(&gear, "gear");
    assert_eq!(back.face_kind_counts(), gear.face_kind_counts());
    // Drafted bore and keyway flats: cones and tilted planes meeting along chords.
    let drafted = GearParams { inner_hub_draft_deg: 0.4, keyway_flat_draft_deg: 0.3, ..Default::default() };
    let dg = mesometry_cad::liga_gear(&drafted).unwrap();
    let back = round_trip(&dg, "drafted gear");
    assert_eq!(back.face_kind_counts(), dg.face_kind_counts());
}

#[test]
fn model_to_truck_names_what_truck_cannot_hold() {
    let ball = mesometry_cad::calibration_ball(&Default::default()).unwrap();
    match mesometry_cad::brep::model_to_truck(&ball) {
        Err(CadError::Unsupported(msg)) => assert!(msg.contains("face 0") && msg.contains("Sphere"), "{msg}"),
        other => panic!("expected Unsupported, got {other:?}"),
    }
    // Different drafts at a tangent joint (web-arm fillet on the web ring) leave the
    // stepped sliver of the model's mesh uncovered by any face: the truck shell is open
    // there, exactly as the model's faces are.
    use truck_modeling::topology::ShellCondition;
    let stepped = GearParams { web_ring_draft_deg: 0.5, ..Default::default() };
    let shell = mesometry_cad::brep::model_to_truck(&mesometry_cad::liga_gear(&stepped).unwrap()).unwrap();
    assert_eq!(shell.shell_condition(), ShellCondition::Oriented);
}
