//! The reference LIGA gear: labels, closed tessellation, volume against a closed-form
//! area, involute geometry, as-built variants.
use mesometry_cad::curve2d::Curve2d;
use mesometry_cad::gear::{gear_profile, liga_gear, FlankKind, GearParams, SPLINE_FLANK_TOLERANCE};
use mesometry_cad::{CadError, ProfileSegment};
use mesometry_core::{Surface, SurfaceGeometry};
use std::f64::consts::{PI, TAU};

/// inv α = tan α − α.
fn inv(a: f64) -> f64 {
    a.tan() - a
}

/// Independent standard gear quantities.
struct Std {
    z: f64,
    rb: f64,
    rp: f64,
    ra: f64,
    rf: f64,
    /// Half angular tooth thickness at radius r (textbook: s/(2r_p) + inv α − inv α_r).
    psi: Box<dyn Fn(f64) -> f64>,
}

fn std_gear(p: &GearParams) -> Std {
    let z = p.teeth as f64;
    let rp = p.module * z / 2.0;
    let alpha = p.pressure_angle_deg.to_radians();
    let rb = rp * alpha.cos();
    let s = PI * p.module / 2.0 - p.backlash;
    let psi = move |r: f64| s / (2.0 * rp) + inv(alpha) - inv((rb / r).acos());
    Std { z, rb, rp, ra: p.addendum_radius, rf: p.root_radius, psi: Box::new(psi) }
}

/// Closed-form area inside the toothed outline with the tips and roots as arcs: per
/// tooth, ½∮r²dφ = two flanks r_b²(t_a³ − t_f³)/6 each (r² = r_b²(1+t²), dφ = t²/(1+t²)dt
/// along an involute) + tip sector ½r_a²·2ψ_a + root sector ½r_f²(2π/z − 2ψ_f).
fn outline_area(g: &Std) -> f64 {
    let t = |r: f64| ((r / g.rb).powi(2) - 1.0).sqrt();
    let flank = g.rb * g.rb * (t(g.ra).powi(3) - t(g.rf).powi(3)) / 6.0;
    let tip = g.ra * g.ra * (g.psi)(g.ra);
    let root = 0.5 * g.rf * g.rf * (TAU / g.z - 2.0 * (g.psi)(g.rf));
    g.z * (2.0 * flank + tip + root)
}

/// Bore: circle minus the two segments beyond the flats y = ±d.
fn bore_area(r: f64, d: f64) -> f64 {
    PI * r * r - 2.0 * (r * r * (d / r).acos() - d * (r * r - d * d).sqrt())
}

/// ½∮(x dy − y dx) of a loop of lines and arcs (exact for both).
fn green_area(segs: &[ProfileSegment]) -> f64 {
    let cross = |a: [f64; 2], b: [f64; 2]| a[0] * b[1] - a[1] * b[0];
    segs.iter()
        .map(|s| match *s {
            ProfileSegment::Line { from, to } => 0.5 * cross(from, to),
            ProfileSegment::Arc { center, radius, start_angle, sweep } => {
                let p = |a: f64| [center[0] + radius * a.cos(), center[1] + radius * a.sin()];
                let (p0, p1) = (p(start_angle), p(start_angle + sweep));
                0.5 * (radius * radius * sweep + cross(center, [p1[0] - p0[0], p1[1] - p0[1]]))
            }
            ProfileSegment::Spline { .. } => panic!("no splines in windows"),
        })
        .sum()
}

fn windows_area(p: &GearParams) -> f64 {
    let prof = gear_profile(p).unwrap();
    prof.loops[1..1 + p.web_arms]
        .iter()
        .map(|l| green_area(&l.edges.iter().map(|e| e.segment.clone()).collect::<Vec<_>>()).abs())
        .sum()
}

#[test]
fn every_face_is_labelled_with_table_2_features() {
    let p = GearParams::default();
    let m = liga_gear(&p).unwrap();
    m.validate().unwrap();
    assert!(m.faces.iter().all(|f| f.feature.is_some()), "unlabelled face");
    let mut names: Vec<&str> = m.features.iter().map(|f| f.name.as_str()).collect();
    names.sort();
    assert_eq!(
        names,
        ["addendum circle", "bottom", "gear profile", "inner hub", "keyway flat", "outer hub", "top", "web arm", "web ring"]
    );
    for (name, letter) in [
        ("inner hub", "A"),
        ("outer hub", "B"),
        ("web ring", "C"),
        ("addendum circle", "D"),
        ("keyway flat", "E"),
        ("web arm", "F"),
        ("gear profile", "G"),
    ] {
        let f = m.feature(m.feature_id(name).unwrap()).unwrap();
        assert_eq!(f.label.as_deref(), Some(letter), "{name}");
        assert!(m.faces_of_feature(m.feature_id(name).unwrap()).count() > 0);
    }
    let kinds = m.face_kind_counts();
    eprintln!("default gear: {kinds:?}, {} triangles", m.mesh.triangles.len());
    // 62·(2·13 flank facets + 1 tip + 2 root) + 10 arm sides + 2 flats + top + bottom.
    assert_eq!(kinds["plane"], 1812);
    // 2 inner hub + 5 outer hub + 5 web ring + 20 window fillets.
    assert_eq!(kinds["cylinder"], 32);
    assert_eq!(kinds.len(), 2);
    let gp = m.feature(m.feature_id("gear profile").unwrap()).unwrap();
    assert_eq!(gp.nominal("teeth"), Some(62.0));
    assert_eq!(gp.nominal("module"), Some(664.0 / 64.0));
    let ih = m.feature(m.feature_id("inner hub").unwrap()).unwrap();
    assert_eq!(ih.nominal("radius"), Some(100.0));
    // Inner-hub faces are the two bore arcs, on the exact bore cylinder.
    for i in m.faces_of_feature(m.feature_id("inner hub").unwrap()) {
        let SurfaceGeometry::Cylinder(c) = &m.faces[i].surface else { panic!() };
        assert_eq!(c.radius, 100.0);
        assert!(m.faces[i].reversed, "a bore's outward normal points at the axis");
    }
}

#[test]
fn mesh_is_closed_oriented_and_encloses_area_times_thickness() {
    for flank in [FlankKind::Facets(13), FlankKind::Spline] {
        let p = GearParams { flank, ..Default::default() };
        let m = liga_gear(&p).unwrap();
        let r = m.mesh.check_closed();
        assert!(r.is_closed_and_oriented(), "{flank:?}: {r:?}");
        let g = std_gear(&p);
        let area = outline_area(&g) - bore_area(p.bore_radius, p.keyway_flat_distance) - windows_area(&p);
        let v = m.mesh.volume();
        let rel = (v - area * p.thickness) / (area * p.thickness);
        eprintln!("{flank:?}: profile area {area:.3} µm², volume/(area·h) − 1 = {rel:.2e}");
        // Facet chords (≤ 5e-3 µm sagitta on the flanks, 0.02 µm on tips and roots) and the
        // 0.05 µm chordal tessellation of the arcs change the area by ~1e-4 relative;
        // 0.1 % is the required agreement.
        assert!(rel.abs() < 1e-3, "{flank:?}: {rel}");
    }
}

#[test]
fn involute_facet_vertices_lie_on_the_true_involute() {
    let p = GearParams::default();
    let g = std_gear(&p);
    let prof = gear_profile(&p).unwrap();
    let (mut flank_facets, mut roots, mut tips) = (0, 0, 0);
    let pitch = TAU / g.z;
    // Distance of a point from the nearest flank: r·|angle − (tooth centre ± ψ(r))|.
    let off_flank = |q: [f64; 2]| {
        let r = q[0].hypot(q[1]);
        let a = q[1].atan2(q[0]);
        let psi = (g.psi)(r);
        let rel = (a / pitch).round();
        let da = a - rel * pitch;
        r * (da.abs() - psi).abs()
    };
    for e in &prof.loops[0].edges {
        let ProfileSegment::Line { from, to } = e.segment else { panic!("facets are lines") };
        let (r0, r1) = (from[0].hypot(from[1]), to[0].hypot(to[1]));
        match e.feature.as_deref() {
            Some("addendum circle") => {
                tips += 1;
                assert!((r0 - g.ra).abs() < 1e-9 && (r1 - g.ra).abs() < 1e-9);
            }
            Some("gear profile") if (r0 - g.rf).abs() < 1e-9 && (r1 - g.rf).abs() < 1e-9 => roots += 1,
            Some("gear profile") => {
                flank_facets += 1;
                for q in [from, to] {
                    // Rounding of coordinates ~300 µm through a few trig calls: ~1e-12.
                    assert!(off_flank(q) < 1e-9, "vertex {q:?} is {} off the involute", off_flank(q));
                }
            }
            other => panic!("unexpected outline feature {other:?}"),
        }
    }
    assert_eq!((flank_facets, tips, roots), (62 * 26, 62, 62 * 2));
}

/// Crossing of the pitch circle with a polyline / curve, by bisection on |p| − r_p.
fn pitch_crossing(c: &Curve2d, rp: f64) -> Option<[f64; 2]> {
    let [t0, t1] = c.parameter_range();
    let f = |t: f64| {
        let q = c.point(t);
        q[0].hypot(q[1]) - rp
    };
    let (mut a, mut b) = (t0, t1);
    if f(a) * f(b) > 0.0 {
        return None;
    }
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if f(a) * f(m) <= 0.0 {
            b = m;
        } else {
            a = m;
        }
    }
    Some(c.point(0.5 * (a + b)))
}

#[test]
fn tooth_thickness_at_the_pitch_circle_is_half_the_circular_pitch() {
    // Facets: the chord lies inside the involute by at most its sagitta L²/(8ρ) ≈ 5e-3 µm
    // (L ≈ 1.9 µm, ρ = r_b·t ≈ 100 µm), moving each crossing by ≤ that/cos 20°; both flanks
    // → 0.012 µm. Spline: 2·1e-4/cos 20° µm.
    for (flank, tol) in [(FlankKind::Facets(13), 0.012), (FlankKind::Spline, 2.2 * SPLINE_FLANK_TOLERANCE)] {
        let p = GearParams { flank, ..Default::default() };
        let g = std_gear(&p);
        let prof = gear_profile(&p).unwrap();
        // Tooth 0 is centred on +x: its right flank crosses at negative, its left at positive angle.
        let mut angles = Vec::new();
        for e in prof.loops[0].edges.iter().filter(|e| e.feature.as_deref() == Some("gear profile")) {
            let c = Curve2d::from_segment(&e.segment).unwrap();
            if let Some(q) = pitch_crossing(&c, g.rp) {
                let a = q[1].atan2(q[0]);
                if a.abs() < PI / g.z {
                    angles.push(a);
                }
            }
        }
        assert_eq!(angles.len(), 2, "{flank:?}: {angles:?}");
        let s = g.rp * (angles[0] - angles[1]).abs();
        let nominal = PI * p.module / 2.0;
        eprintln!("{flank:?}: tooth thickness at pitch {s:.6} µm (π·m/2 = {nominal:.6})");
        assert!((s - nominal).abs() < tol, "{flank:?}: {s} vs {nominal}");
    }
}

#[test]
fn spline_flanks_match_the_exact_involute() {
    let p = GearParams { flank: FlankKind::Spline, ..Default::default() };
    let g = std_gear(&p);
    let prof = gear_profile(&p).unwrap();
    let mut worst: f64 = 0.0;
    let mut n = 0;
    let pitch = TAU / g.z;
    for e in &prof.loops[0].edges {
        let ProfileSegment::Spline { degree, knots, .. } = &e.segment else { continue };
        assert_eq!(*degree, 3);
        // Clamped: end knots repeated degree + 1 times.
        assert!(knots[..4].iter().all(|k| *k == knots[0]) && knots[knots.len() - 4..].iter().all(|k| *k == knots[knots.len() - 1]));
        n += 1;
        let c = Curve2d::from_segment(&e.segment).unwrap();
        let [t0, t1] = c.parameter_range();
        for i in 0..=2000 {
            let q = c.point(t0 + (t1 - t0) * i as f64 / 2000.0);
            // Involutes of one base circle are parallel curves: two of them rotated by δ are
            // r_b·δ apart along their common normals. So the distance of q from the flank is
            // r_b·|angle offset| at q's radius.
            let r = q[0].hypot(q[1]);
            let a = q[1].atan2(q[0]);
            let rel = a - (a / pitch).round() * pitch;
            let d = g.rb * (rel.abs() - (g.psi)(r)).abs();
            worst = worst.max(d);
        }
    }
    eprintln!("spline flanks: max distance from the exact involute {worst:.2e} µm");
    assert_eq!(n, 124);
    assert!(worst <= SPLINE_FLANK_TOLERANCE, "{worst}");
    let m = liga_gear(&p).unwrap();
    let kinds = m.face_kind_counts();
    assert_eq!((kinds["nurbs"], kinds["cylinder"], kinds["plane"]), (124, 32, 62 * 3 + 14));
}

/// The same unbounded surface: planes compare geometrically (a plane's frame origin sits at
/// the start of its edge, which moves when a neighbour's radius changes), others exactly.
fn same_surface(a: &SurfaceGeometry, b: &SurfaceGeometry) -> bool {
    match (a, b) {
        (SurfaceGeometry::Plane(p), SurfaceGeometry::Plane(q)) => {
            (p.normal() - q.normal()).norm() < 1e-14 && (q.placement.origin - p.placement.origin).dot(&p.normal()).abs() < 1e-12
        }
        _ => a == b,
    }
}

#[test]
fn as_built_variant_differs_exactly_where_its_fields_differ() {
    let nominal = liga_gear(&GearParams::default()).unwrap();
    // Bore radius 101 and a 0.4° inner-hub draft: only the inner-hub surfaces change.
    let v = liga_gear(&GearParams { bore_radius: 101.0, inner_hub_draft_deg: 0.4, ..Default::default() }).unwrap();
    assert_eq!(v.faces.len(), nominal.faces.len());
    assert_eq!(v.features.len(), nominal.features.len());
    let ih = v.feature_id("inner hub").unwrap();
    let mut changed = 0;
    for (i, (a, b)) in nominal.faces.iter().zip(&v.faces).enumerate() {
        assert_eq!(nominal.feature_name_of_face(i), v.feature_name_of_face(i));
        if b.feature == Some(ih) {
            changed += 1;
            let SurfaceGeometry::Cone(c) = &b.surface else { panic!("drafted bore is a cone") };
            // Radius 101 at the bottom (z = 0) and a 0.4° half angle; a positive draft puts
            // the top outline away from the material, i.e. into the hole: the bore narrows
            // towards the top.
            assert!((c.radius_at(-c.placement.origin.z / c.half_angle.cos()) - 101.0).abs() < 1e-9);
            assert!((c.half_angle.abs() - 0.4f64.to_radians()).abs() < 1e-12);
            let top = c.radius_at((150.0 - c.placement.origin.z) / c.half_angle.cos());
            assert!((top - (101.0 - 150.0 * 0.4f64.to_radians().tan())).abs() < 1e-9, "{top}");
        } else {
            assert!(same_surface(&a.surface, &b.surface), "face {i} ({:?}) changed", v.feature_name_of_face(i));
            if a.surface == b.surface || v.feature_name_of_face(i) == Some("keyway flat") {
                continue;
            }
            panic!("face {i} moved its frame");
        }
    }
    assert_eq!(changed, 2);
    assert_eq!(v.feature(ih).unwrap().nominal("radius"), Some(101.0));
    assert_eq!(v.feature(ih).unwrap().nominal("draft"), Some(0.4));

    // Thickness 161: only the top plane's surface moves (sidewall trims get taller).
    let t = liga_gear(&GearParams { thickness: 161.0, ..Default::default() }).unwrap();
    let top = t.feature_id("top").unwrap();
    for (i, (a, b)) in nominal.faces.iter().zip(&t.faces).enumerate() {
        if b.feature == Some(top) {
            assert!((b.surface.point_at(0.0, 0.0).z - 161.0).abs() < 1e-12);
        } else {
            assert!(same_surface(&a.surface, &b.surface), "face {i} changed");
            if t.feature_name_of_face(i) == Some("bottom") {
                assert_eq!(a.trim, b.trim, "the bottom outline does not depend on the thickness");
            }
        }
    }
    let bb = t.mesh.bounds().unwrap();
    assert!((bb.1.z - 161.0).abs() < 1e-12 && bb.0.z.abs() < 1e-12);
}

fn check_drafts(p: &GearParams) {
    let m = liga_gear(p).unwrap();
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    let nominal = liga_gear(&GearParams::default()).unwrap();
    for (i, f) in m.faces.iter().enumerate() {
        let name = m.feature_name_of_face(i).unwrap();
        let expect = match name {
            "inner hub" => p.inner_hub_draft_deg,
            "outer hub" => p.outer_hub_draft_deg,
            "web ring" => p.web_ring_draft_deg,
            "web arm" => p.web_arm_draft_deg,
            "keyway flat" => p.keyway_flat_draft_deg,
            "gear profile" => p.gear_profile_draft_deg,
            "addendum circle" => p.addendum_draft_deg,
            _ => 0.0,
        };
        match (expect, &f.surface) {
            (0.0, s) => {
                if name != "top" && name != "bottom" {
                    assert_eq!(s, &nominal.faces[i].surface, "{name}");
                }
            }
            (d, SurfaceGeometry::Cone(c)) => assert!((c.half_angle.abs() - f64::to_radians(d)).abs() < 1e-12),
            (d, SurfaceGeometry::Plane(pl)) => {
                // A wall tilted by the draft: its normal makes the draft angle with the xy plane.
                assert!((pl.normal().z.abs().asin() - f64::to_radians(d)).abs() < 1e-9, "{name}");
            }
            (_, other) => panic!("{name}: unexpected {:?}", other.kind()),
        }
    }
}

#[test]
fn drafted_sidewalls_follow_their_fields() {
    check_drafts(&GearParams {
        inner_hub_draft_deg: 0.4,
        outer_hub_draft_deg: 0.3,
        web_ring_draft_deg: 0.2,
        keyway_flat_draft_deg: 0.1,
        gear_profile_draft_deg: 0.3,
        addendum_draft_deg: 0.1,
        ..Default::default()
    });
    // Equal drafts on the whole window (arms, fillets, ring, hub).
    check_drafts(&GearParams {
        outer_hub_draft_deg: 0.3,
        web_ring_draft_deg: 0.3,
        web_arm_draft_deg: 0.3,
        ..Default::default()
    });
}

/// All of the paper's Table 4 sidewall angles at once: the drafted window fillets meet
/// the web ring with a different draft, which extrude closes with documented steps.
#[test]
fn paper_table_4_sidewall_angles() {
    check_drafts(&GearParams {
        inner_hub_draft_deg: 0.4,
        outer_hub_draft_deg: 0.3,
        web_ring_draft_deg: 0.2,
        web_arm_draft_deg: 0.3,
        keyway_flat_draft_deg: 0.1,
        ..Default::default()
    });
}

#[test]
fn bad_parameters_are_typed_errors() {
    let d = GearParams::default();
    for p in [
        GearParams { bore_radius: 160.0, ..d },
        GearParams { keyway_flat_distance: 100.0, ..d },
        GearParams { teeth: 2, ..d },
        GearParams { flank: FlankKind::Facets(0), ..d },
        GearParams { thickness: -1.0, ..d },
        GearParams { thickness: f64::NAN, ..d },
        GearParams { web_arms: 0, ..d },
        GearParams { web_arms: 12, web_arm_width: 80.0, ..d },
        GearParams { root_radius: 340.0, ..d },
        GearParams { web_ring_radius: 320.0, ..d },
        GearParams { addendum_radius: 400.0, ..d }, // pointed teeth
        GearParams { inner_hub_draft_deg: 50.0, ..d },
        GearParams { tip_facets: 0, ..d },
    ] {
        assert!(matches!(liga_gear(&p), Err(CadError::InvalidParameter(_))), "{p:?}");
    }
    // A draft on a spline flank cannot be drawn exactly.
    let p = GearParams { flank: FlankKind::Spline, gear_profile_draft_deg: 0.5, ..d };
    assert!(matches!(liga_gear(&p), Err(CadError::Unsupported(_))));
}

/// The injected single-pitch error: tooth `shifted_tooth` (numbered from the tooth whose
/// centre is nearest +x, counter-clockwise) turns rigidly by `tooth_shift_um / r_p`.
#[test]
fn shifted_tooth_is_the_nominal_tooth_rotated_and_the_mesh_stays_closed() {
    let tau = TAU / 62.0;
    // Phase 4° > τ/2 = 2.9°: tooth number 0 is then the loop's tooth 61 (centre at
    // 4° − τ), which exercises the numbering convention.
    for (phase, number, shift) in [(0.0, 7usize, 3.0), (4.0, 0, -2.5), (4.0, 61, 1.0)] {
        let nominal = GearParams { tooth_phase_deg: phase, ..Default::default() };
        let shifted = GearParams { shifted_tooth: number, tooth_shift_um: shift, ..nominal };
        let (pn, ps) = (gear_profile(&nominal).unwrap(), gear_profile(&shifted).unwrap());
        let (en, es) = (&pn.loops[0].edges, &ps.loops[0].edges);
        assert_eq!(en.len(), es.len());
        let centre = nominal.tooth_centre_angle(number);
        let delta = shift / nominal.pitch_radius();
        // Independent of the numbering code: the centre of tooth 0 is the multiple of τ
        // offset by the phase that is nearest 0.
        let c0 = nominal.tooth_centre_angle(0);
        assert!(c0.abs() <= tau / 2.0 + 1e-12 && ((c0 - phase.to_radians()) / tau).fract().abs() < 1e-9);
        let (mut moved, mut roots_changed) = (0, 0);
        let ang = |q: [f64; 2]| q[1].atan2(q[0]);
        let wrap = |a: f64| (a + PI).rem_euclid(TAU) - PI;
        for (a, b) in en.iter().zip(es) {
            let (ProfileSegment::Line { from: f0, to: t0 }, ProfileSegment::Line { from: f1, to: t1 }) =
                (&a.segment, &b.segment)
            else {
                panic!("facets are lines")
            };
            let mid = [(f0[0] + t0[0]) / 2.0, (f0[1] + t0[1]) / 2.0];
            let r = |q: &[f64; 2]| q[0].hypot(q[1]);
            let on_root = (r(f0) - nominal.root_radius).abs() < 1e-9 && (r(t0) - nominal.root_radius).abs() < 1e-9;
            let in_tooth = wrap(ang(mid) - centre).abs() < tau / 2.0;
            if in_tooth && !on_root {
                // Flank or tip of the shifted tooth: the nominal vertices rotated by δ.
                moved += 1;
                let rot = |q: &[f64; 2]| {
                    let (s, c) = delta.sin_cos();
                    [c * q[0] - s * q[1], s * q[0] + c * q[1]]
                };
                for (n, s) in [(f0, f1), (t0, t1)] {
                    let e = rot(n);
                    // A few trig evaluations on ~330 µm coordinates: ~1e-13 µm.
                    assert!((e[0] - s[0]).hypot(e[1] - s[1]) < 1e-9, "{n:?} → {s:?}, expected {e:?}");
                }
            } else if a.segment != b.segment {
                // Only the root facets next to the tooth may change; they stay on the root circle.
                assert!(on_root, "edge at angle {} changed", ang(mid));
                assert!((r(f1) - nominal.root_radius).abs() < 1e-9 && (r(t1) - nominal.root_radius).abs() < 1e-9);
                roots_changed += 1;
            }
        }
        assert_eq!(moved, 2 * 13 + 1, "phase {phase}, tooth {number}");
        assert_eq!(roots_changed, 2 * 2, "both roots next to the tooth, 2 facets each");
        let m = liga_gear(&shifted).unwrap();
        let check = m.mesh.check_closed();
        assert!(check.is_closed_and_oriented(), "{check:?}");
        // The volume is unchanged: a rigid rotation of the tooth, the roots remain chords.
        let vn = liga_gear(&nominal).unwrap().mesh.volume();
        assert!((m.mesh.volume() - vn).abs() / vn < 1e-6);
    }
    // Default shift 0: bit-identical to the nominal gear whatever shifted_tooth says.
    let a = liga_gear(&GearParams::default()).unwrap();
    let b = liga_gear(&GearParams { shifted_tooth: 5, ..Default::default() }).unwrap();
    assert_eq!(a, b);
    // Validation: a shift of a quarter tooth space or a tooth number beyond the count.
    let d = GearParams::default();
    let quarter = (PI * d.module / 2.0 + d.backlash) / 4.0;
    for p in [
        GearParams { tooth_shift_um: quarter, ..d },
        GearParams { tooth_shift_um: -quarter * 1.01, ..d },
        GearParams { tooth_shift_um: f64::NAN, ..d },
        GearParams { shifted_tooth: 62, tooth_shift_um: 1.0, ..d },
    ] {
        assert!(matches!(liga_gear(&p), Err(CadError::InvalidParameter(_))), "{p:?}");
    }
}
