//! DXF blocks, bulges and drafts, on drawings made in memory with the `dxf` crate.
use dxf::entities::{Circle, Entity, EntityType, Insert, LwPolyline};
use dxf::{Block, Drawing, LwPolylineVertex, Point};
use mesometry_cad::ProfileSegment;
use mesometry_mask::dxf::{parse_dxf, DxfOptions};
use mesometry_mask::{build_model, BuildOptions, LayerSpec};

fn drawing() -> Drawing {
    let mut d = Drawing::new();
    d.header.version = dxf::enums::AcadVersion::R2000;
    d.header.default_drawing_units = dxf::enums::Units::Microns;
    d
}

/// A block "PIN": a circle of radius 5 at (20, 0) about the base point (10, 0).
fn pin_block() -> Block {
    let mut b = Block { name: "PIN".into(), base_point: Point::new(10.0, 0.0, 0.0), ..Default::default() };
    b.entities.push(Entity::new(EntityType::Circle(Circle::new(Point::new(20.0, 0.0, 0.0), 5.0))));
    b
}

fn insert(x: f64, y: f64, rot: f64, sx: f64, sy: f64) -> Entity {
    let mut i = Insert { name: "PIN".into(), location: Point::new(x, y, 0.0), rotation: rot, ..Default::default() };
    i.x_scale_factor = sx;
    i.y_scale_factor = sy;
    let mut e = Entity::new(EntityType::Insert(i));
    e.common.layer = "PINS".into();
    e
}

fn circle_of(l: &mesometry_mask::MaskLoop) -> ([f64; 2], f64) {
    match l.edges.as_slice() {
        [ProfileSegment::Arc { center, radius, .. }] => (*center, *radius),
        e => panic!("not one arc: {e:?}"),
    }
}

#[test]
fn insert_places_the_block_with_base_point_rotation_scale_and_mirror() {
    let mut d = drawing();
    d.add_block(pin_block());
    d.add_entity(insert(100.0, 0.0, 90.0, 2.0, 2.0)); // (20,0)−(10,0) = (10,0) → ×2 → rot 90° → (0,20) + (100,0)
    d.add_entity(insert(0.0, 0.0, 0.0, -1.0, 1.0)); // mirrored: (−10, 0)
    let l = parse_dxf(&d, "pins.dxf", &DxfOptions::default()).unwrap();
    assert_eq!(l.report.placements, 2);
    assert_eq!(l.loops.len(), 2);
    let (c0, r0) = circle_of(&l.loops[0]);
    assert!((c0[0] - 100.0).abs() < 1e-12 && (c0[1] - 20.0).abs() < 1e-12 && (r0 - 10.0).abs() < 1e-12, "{c0:?} {r0}");
    let (c1, r1) = circle_of(&l.loops[1]);
    assert!((c1[0] + 10.0).abs() < 1e-12 && c1[1].abs() < 1e-12 && (r1 - 5.0).abs() < 1e-12, "{c1:?} {r1}");
    // Layer-0 entities of a block take the INSERT's layer; the block names the loop.
    assert!(l.loops.iter().all(|lp| lp.layer == "PINS" && lp.block.as_deref() == Some("PIN")));
    // A non-uniform scale would make the circle an ellipse: refused, naming the entity.
    let mut d = drawing();
    d.add_block(pin_block());
    d.add_entity(insert(0.0, 0.0, 0.0, 2.0, 1.0));
    let err = parse_dxf(&d, "pins.dxf", &DxfOptions::default()).unwrap_err().to_string();
    assert!(err.contains("CIRCLE") && err.contains("ellipse"), "{err}");
}

/// A 100 µm slot with semicircular ends as a closed LWPOLYLINE with two bulges of 1.
fn slot() -> Drawing {
    let mut d = drawing();
    let mut p = LwPolyline::default();
    for (x, y, bulge) in [(0.0, 0.0, 0.0), (100.0, 0.0, 1.0), (100.0, 40.0, 0.0), (0.0, 40.0, 1.0)] {
        p.vertices.push(LwPolylineVertex { x, y, bulge, ..Default::default() });
    }
    p.set_is_closed(true);
    let mut e = Entity::new(EntityType::LwPolyline(p));
    e.common.layer = "SLOT".into();
    d.add_entity(e);
    d
}

#[test]
fn bulges_are_exact_half_cylinders_and_a_draft_makes_cones() {
    let l = parse_dxf(&slot(), "slot.dxf", &DxfOptions::default()).unwrap();
    let layer = LayerSpec { sources: vec!["SLOT".into()], top: 50.0, ..Default::default() };
    let m = build_model(&l, &[layer.clone()], &BuildOptions::default()).unwrap();
    let kinds = m.face_kind_counts();
    assert_eq!((kinds["plane"], kinds["cylinder"]), (4, 2), "{kinds:?}");
    // Area 100 × 40 + π·20²; the mesh's chords of sagitta ≤ 0.05 µm on r = 20 lose at
    // most (4/3)·0.05/20 of the end disk's area.
    let exact = (100.0 * 40.0 + std::f64::consts::PI * 400.0) * 50.0;
    let v = m.mesh.volume();
    assert!(v < exact && exact - v < 4.0 / 3.0 * 0.05 / 20.0 * std::f64::consts::PI * 400.0 * 50.0, "{v} vs {exact}");
    let drafted = LayerSpec { draft_deg: 0.5, ..layer };
    let m = build_model(&l, &[drafted], &BuildOptions::default()).unwrap();
    let kinds = m.face_kind_counts();
    assert_eq!((kinds["plane"], kinds["cone"]), (4, 2), "{kinds:?}");
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    assert!(m.mesh.volume() > v, "a positive draft widens the outline going up");
}
