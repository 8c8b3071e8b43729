//! The model index on the LIGA gear (≈1850 faces: 1812 planes, 32 cylinders) against a
//! brute force over every face written here from the face definitions alone: the exact
//! projection, the library's trim test (`Face::contains_uv`), and when the foot point is
//! outside the trim the closed-form distance to the trim boundary mapped to 3-D
//! (segments and circular arcs). Plus the sign against inside/outside of the closed mesh,
//! and (ignored by default) the timing of 670k queries on two cores.
use mesometry_cad::liga_gear;
use mesometry_core::index::ModelIndex;
use mesometry_core::mesh_query::MeshQuery;
use mesometry_core::register::ClosestFace;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Face, Model, Point3, SurfaceGeometry, Trim, TrimCurve, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::f64::consts::TAU;

/// Distance from `p` to the segment a–b.
fn segment_distance(p: &Point3, a: &Point3, b: &Point3) -> f64 {
    let e = b - a;
    let l2 = e.norm_squared();
    let t = if l2 > 0.0 { ((p - a).dot(&e) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + e * t)).norm()
}

/// Distance from `p` to the circular arc about `centre` in the plane with unit axes
/// `x`, `y` (normal `x × y`), radius `r`, angles `a0 + [0, sweep]` (sweep may be < 0):
/// the radial point when its angle is on the arc, else the nearer end.
fn arc_distance(p: &Point3, centre: &Point3, x: &Vector3, y: &Vector3, r: f64, a0: f64, sweep: f64) -> f64 {
    let d = p - centre;
    let n = x.cross(y);
    let (lx, ly, lz) = (d.dot(x), d.dot(y), d.dot(&n));
    let phi = ly.atan2(lx);
    let on_arc = sweep.abs() >= TAU || {
        let rel = if sweep >= 0.0 { (phi - a0).rem_euclid(TAU) } else { (a0 - phi).rem_euclid(TAU) };
        rel <= sweep.abs()
    };
    let at = |a: f64| centre + (x * a.cos() + y * a.sin()) * r;
    let ends = (p - at(a0)).norm().min((p - at(a0 + sweep)).norm());
    if on_arc {
        (lx.hypot(ly) - r).hypot(lz).min(ends)
    } else {
        ends
    }
}

/// Distance from `p` to the boundary of face `f`'s trim, in 3-D, in closed form for the
/// gear's faces: planes (isometric (u, v), so trim lines and arcs map to segments and arcs
/// of the same size) and cylinders with rectangular trims (generators and rim arcs).
fn boundary_distance(f: &Face, p: &Point3) -> f64 {
    match (&f.surface, &f.trim) {
        (SurfaceGeometry::Plane(pl), trim) => {
            let pm = &pl.placement;
            let (x, y) = (pm.ref_direction, pm.y_direction());
            let s = |q: [f64; 2]| pm.origin + x * q[0] + y * q[1];
            let curve = |c: &TrimCurve| match *c {
                TrimCurve::Line { from, to } => segment_distance(p, &s(from), &s(to)),
                TrimCurve::Arc { center, radius, start_angle, sweep } => {
                    arc_distance(p, &s(center), &x, &y, radius, start_angle, sweep)
                }
            };
            match trim {
                Trim::Rect { u, v } => {
                    let c = [[u[0], v[0]], [u[1], v[0]], [u[1], v[1]], [u[0], v[1]]];
                    (0..4).map(|k| segment_distance(p, &s(c[k]), &s(c[(k + 1) % 4]))).fold(f64::INFINITY, f64::min)
                }
                Trim::Loops { loops } => loops.iter().flat_map(|l| l.curves.iter()).map(curve).fold(f64::INFINITY, f64::min),
            }
        }
        (SurfaceGeometry::Cylinder(cy), Trim::Rect { u, v }) => {
            let pm = &cy.placement;
            let (x, y, z) = (pm.ref_direction, pm.y_direction(), pm.axis);
            let at = |a: f64, h: f64| pm.origin + (x * a.cos() + y * a.sin()) * cy.radius + z * h;
            let mut d = f64::INFINITY;
            if u[1] - u[0] < TAU {
                d = d.min(segment_distance(p, &at(u[0], v[0]), &at(u[0], v[1])));
                d = d.min(segment_distance(p, &at(u[1], v[0]), &at(u[1], v[1])));
            }
            for h in [v[0], v[1]] {
                d = d.min(arc_distance(p, &(pm.origin + z * h), &x, &y, cy.radius, u[0], u[1] - u[0]));
            }
            d
        }
        other => panic!("the gear test expects planes and rectangular cylinders, found {other:?}"),
    }
}

/// Brute force: the smallest distance from `p` to any face (trimmed), and that face.
/// Faces are visited by increasing distance to their unbounded surface, a lower bound of
/// the trimmed distance, so the search stops once no face can be nearer.
fn brute_force(model: &Model, p: &Point3, order: &mut Vec<(f64, usize, bool)>) -> (f64, usize) {
    order.clear();
    for (i, f) in model.faces.iter().enumerate() {
        let pr = f.project(p);
        order.push((pr.signed_distance.abs(), i, f.contains_uv(pr.uv)));
    }
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best = (f64::INFINITY, usize::MAX);
    for &(lower, i, inside) in order.iter() {
        if lower > best.0 {
            break;
        }
        let d = if inside { lower } else { boundary_distance(&model.faces[i], p) };
        if d < best.0 {
            best = (d, i);
        }
    }
    best
}

/// Points near the surface: samples of the exact surface moved along the normal by up to
/// ±`normal_um` and in any direction by up to `jitter_um` (so many land beyond edges).
fn near_surface_points(model: &Model, spacing: f64, normal_um: f64, jitter_um: f64, seed: u64) -> Vec<Point3> {
    let cloud = sample_surface(model, &SampleOptions { spacing, face_ids: false }).unwrap();
    let normals = cloud.normals.as_ref().expect("samples carry normals");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    cloud
        .points
        .iter()
        .zip(normals)
        .map(|(p, n)| {
            let j = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            p + n * rng.random_range(-normal_um..normal_um) + j * jitter_um
        })
        .collect()
}

#[test]
fn gear_closest_matches_brute_force_over_all_faces() {
    let model = liga_gear(&Default::default()).unwrap();
    let index = ModelIndex::new(&model).unwrap();
    assert_eq!(index.face_count(), model.faces.len());
    let tau = index.tessellation_tolerance();
    // The default gear is tessellated to 0.05 µm and has no sliver triangles.
    assert!(tau >= model.chordal_tolerance && tau < 2.0 * model.chordal_tolerance, "τ = {tau}");
    let all = near_surface_points(&model, 1.0, 3.0, 1.5, 11);
    let stride = all.len() / 10_000;
    // Every fourth point is moved to within 2 µm of the top or bottom rim, where the
    // nearest point is often on an edge between a cap and a sidewall.
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let thickness = model.mesh.bounds().unwrap().1.z;
    let points: Vec<Point3> = all
        .iter()
        .step_by(stride)
        .take(10_000)
        .enumerate()
        .map(|(i, p)| {
            let mut p = *p;
            if i % 4 == 0 {
                p.z = if rng.random_bool(0.5) { 0.0 } else { thickness } + rng.random_range(-2.0..2.0);
            }
            p
        })
        .collect();
    assert_eq!(points.len(), 10_000);
    let mesh = MeshQuery::new(&model.mesh).unwrap();
    let results: Vec<(Point3, (f64, usize))> = points
        .par_iter()
        .map_init(Vec::new, |order, p| (*p, brute_force(&model, p, order)))
        .collect();
    let (mut same_face, mut boundary, mut sign_checked) = (0, 0, 0);
    for (p, (d_bf, f_bf)) in results {
        let c = index.closest(&p, f64::INFINITY).expect("no limit");
        let d = c.signed_distance.abs();
        // Both are exact: projections in closed form, boundary distances in closed form
        // (brute force) or Newton-refined to machine precision (index) on coordinates of
        // ≤ 700 µm, i.e. ~1e-13 µm of rounding; 1e-9 µm is the bound the index promises.
        assert!((d - d_bf).abs() <= 1e-9, "{p:?}: index face {} at {d}, brute force face {f_bf} at {d_bf}", c.face);
        same_face += (c.face as usize == f_bf) as usize;
        boundary += c.on_boundary as usize;
        // The sign is the side of the closed solid, except within the tessellation's
        // deviation of the surface, where mesh and exact solid may disagree: skip |d| ≤ 2τ.
        if d > 2.0 * tau {
            assert_eq!(c.signed_distance < 0.0, mesh.contains(&p), "{p:?}: signed distance {}", c.signed_distance);
            sign_checked += 1;
        }
    }
    // Ties (a point beyond an edge, equally far from two faces) may name either face.
    assert!(same_face > 9_000, "only {same_face} identical faces");
    assert!(boundary > 500, "too few points beyond trim edges: {boundary}");
    assert!(sign_checked > 9_000, "{sign_checked}");
}

/// Noise-free samples of the gear's exact faces — 678k at 1.5 µm, among them the cap
/// points next to the trim arcs of the bores and cut-outs (radii ≈ 100, 150, 157 and
/// 275 µm) — are on the model, so the nearest face is at distance zero: the index must
/// say so for every one, and a brute force over all faces must agree on a subset.
///
/// Bound 1e-9 µm: a sample is a closed-form foot point or trim boundary point (a cos/sin
/// evaluation) on coordinates of ≤ 700 µm, so its distance to its own face is a few ulps
/// of 700 µm, ~1e-13 µm; 1e-9 µm is the bound the index promises (module tests) and is
/// 10⁷ times below the chord sag (τ = 0.05 µm) that a sample off its face's trim shows.
#[test]
fn gear_surface_samples_are_at_distance_zero() {
    let model = liga_gear(&Default::default()).unwrap();
    let index = ModelIndex::new(&model).unwrap();
    let cloud = sample_surface(&model, &SampleOptions { spacing: 1.5, face_ids: true }).unwrap();
    let ids = &cloud.scalars.iter().find(|s| s.name == "face_id").unwrap().values;
    assert!(cloud.len() > 670_000, "{}", cloud.len());
    let worst: Vec<(Point3, usize, f64, f64, u32)> = cloud
        .points
        .par_iter()
        .zip(ids.par_iter())
        .filter_map(|(p, &f)| {
            let own = &model.faces[f as usize];
            let pr = own.project(p);
            // The truth, from the face alone: on its surface, and inside its trim or on the
            // trim's boundary (closed-form distance in 3-D).
            let off_trim = if own.contains_uv(pr.uv) { 0.0 } else { boundary_distance(own, p) };
            let c = index.closest(p, f64::INFINITY).expect("no limit");
            let bad = pr.signed_distance.abs() > 1e-9 || off_trim > 1e-9 || c.signed_distance.abs() > 1e-9;
            bad.then_some((*p, f as usize, pr.signed_distance.abs().max(off_trim), c.signed_distance, c.face))
        })
        .collect();
    assert!(
        worst.is_empty(),
        "{} samples are not at distance 0, e.g. {:?} (point, own face, its distance to the own face, index distance, index face)",
        worst.len(),
        &worst[..worst.len().min(5)]
    );
    // Brute force over all faces on every 40th sample: nearest distance 0 as well, so the
    // index's face is the brute force's or one at equal distance (within rounding).
    let checked = cloud
        .points
        .par_iter()
        .step_by(40)
        .map_init(Vec::new, |order, p| {
            let (d_bf, f_bf) = brute_force(&model, p, order);
            let c = index.closest(p, f64::INFINITY).unwrap();
            assert!(d_bf <= 1e-9, "{p:?}: brute force finds face {f_bf} at {d_bf}");
            assert!((c.signed_distance.abs() - d_bf).abs() <= 1e-9, "{p:?}: index face {} at {}, brute force face {f_bf} at {d_bf}", c.face, c.signed_distance);
        })
        .count();
    assert!(checked > 16_000, "{checked}");
}

#[test]
fn drafted_gear_closest_is_the_minimum_over_all_faces() {
    // Drafts turn the hubs and fillets into cones with polyline trims (their boundary
    // found by the Newton search) and make stepped joints whose sliver triangles stand
    // off their faces: the candidate search must still find the face that the exhaustive
    // projection onto every face finds. (This checks the search, not the projection,
    // which the test above and the closed-form tests in mesometry-core check.)
    let params = mesometry_cad::GearParams {
        inner_hub_draft_deg: 0.4,
        keyway_flat_draft_deg: 0.3,
        outer_hub_draft_deg: 0.2,
        web_ring_draft_deg: 0.1,
        web_arm_draft_deg: 0.3,
        gear_profile_draft_deg: 0.2,
        addendum_draft_deg: 0.1,
        ..Default::default()
    };
    let model = liga_gear(&params).unwrap();
    let kinds = model.face_kind_counts();
    assert!(kinds.get("cone").copied().unwrap_or(0) > 0, "{kinds:?}");
    let index = ModelIndex::new(&model).unwrap();
    println!("drafted gear: {kinds:?}, tessellation tolerance τ = {} µm", index.tessellation_tolerance());
    let all = near_surface_points(&model, 2.0, 3.0, 1.5, 21);
    let stride = all.len() / 2000;
    let n_faces = index.face_count() as u32;
    let checked: Vec<(Point3, f64, f64)> = all
        .par_iter()
        .step_by(stride)
        .map(|p| {
            let exhaustive = (0..n_faces)
                .map(|f| index.project_onto_face(f, p).signed_distance.abs())
                .fold(f64::INFINITY, f64::min);
            (*p, index.closest(p, f64::INFINITY).unwrap().signed_distance.abs(), exhaustive)
        })
        .collect();
    assert!(checked.len() >= 2000);
    for (p, d, exhaustive) in checked {
        // The same projections on both sides: equal up to the tie rule's rounding.
        assert!((d - exhaustive).abs() <= 1e-9, "{p:?}: closest {d} vs exhaustive {exhaustive}");
    }
}

/// The paper's registration load: ≈670k points near the surface, on two cores.
/// `cargo test --release --test model_index_gear -- --ignored --nocapture`
#[test]
#[ignore = "timing; run with --ignored --nocapture"]
fn gear_closest_timing_670k_points_two_cores() {
    let model = liga_gear(&Default::default()).unwrap();
    let t = std::time::Instant::now();
    let index = ModelIndex::new(&model).unwrap();
    let build = t.elapsed().as_secs_f64();
    println!("{index:?}");
    let area = model.mesh.area();
    let spacing = (area / 670_000.0).sqrt();
    let points = near_surface_points(&model, spacing, 2.0, 0.5, 5);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let run = || {
        let (t, cpu) = (std::time::Instant::now(), process_cpu_seconds());
        let found = pool.install(|| points.par_iter().filter(|p| index.closest(p, f64::INFINITY).is_some()).count());
        (t.elapsed().as_secs_f64(), process_cpu_seconds().zip(cpu).map(|(b, a)| b - a), found)
    };
    let _warm = run();
    let (secs, cpu, found) = (0..3).map(|_| run()).min_by(|a, b| a.0.total_cmp(&b.0)).unwrap();
    assert_eq!(found, points.len());
    let n = points.len() as f64;
    println!(
        "model index: {} faces, {} triangles, build {:.3} s; {} points in {:.3} s on 2 threads = {:.3} µs/point/core \
         by wall clock; CPU time {}",
        model.faces.len(),
        model.mesh.triangles.len(),
        build,
        points.len(),
        secs,
        secs * 2.0 / n * 1e6,
        cpu.map_or("unavailable".to_string(), |c| format!("{c:.3} s = {:.3} µs/point", c / n * 1e6)),
    );
}

/// User + system CPU time of this process (all threads) from /proc/self/stat, which a
/// loaded machine does not inflate the way it does wall-clock time; `None` off Linux.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on every Linux configuration in use.
    Some(ticks / 100.0)
}
