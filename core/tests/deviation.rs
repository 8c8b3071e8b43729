//! Deviation maps: the sign convention on a box (points outside the material are
//! positive), and the statistics against values computed by hand.
//!
//! The nearest-face query here is the test's own brute force over the six faces (project
//! onto each plane, fall back to the trim boundary), independent of the model index.
mod common;

use common::{rng, uniform};
use mesometry_core::deviation::{percentile, point_deviations, summarize, DeviationStats};
use mesometry_core::register::{ClosestFace, Correspondence};
use mesometry_core::{Face, Feature, FeatureId, Model, Placement, Plane, Point3, Surface, Trim, TriMesh, Vector3};

const A: f64 = 300.0;
const B: f64 = 200.0;
const C: f64 = 100.0;

/// The box [0, A] × [0, B] × [0, C] as six plane faces. Each plane's origin is the face
/// centre, so the trims are symmetric rectangles; face order +x, −x, +y, −y, +z, −z.
/// Features: 0 `sides` (the four x/y faces), 1 `top`, 2 `bottom`, 3 `engraving` (no faces).
fn box_model() -> Model {
    let (a, b, c) = (A, B, C);
    // (origin, outward axis, ref direction, u half-extent, v half-extent, feature)
    let spec = [
        (Point3::new(a, b / 2.0, c / 2.0), Vector3::x(), Vector3::y(), b / 2.0, c / 2.0, 0),
        (Point3::new(0.0, b / 2.0, c / 2.0), -Vector3::x(), Vector3::y(), b / 2.0, c / 2.0, 0),
        (Point3::new(a / 2.0, b, c / 2.0), Vector3::y(), Vector3::z(), c / 2.0, a / 2.0, 0),
        (Point3::new(a / 2.0, 0.0, c / 2.0), -Vector3::y(), Vector3::z(), c / 2.0, a / 2.0, 0),
        (Point3::new(a / 2.0, b / 2.0, c), Vector3::z(), Vector3::x(), a / 2.0, b / 2.0, 1),
        (Point3::new(a / 2.0, b / 2.0, 0.0), -Vector3::z(), Vector3::x(), a / 2.0, b / 2.0, 2),
    ];
    let faces = spec
        .iter()
        .map(|&(o, n, r, hu, hv, f)| {
            let plane = Plane::from_placement(Placement::try_new(o, n, r).unwrap());
            Face::new(plane, false, Trim::Rect { u: [-hu, hu], v: [-hv, hv] }, Some(FeatureId(f)))
        })
        .collect();
    Model {
        name: "box".into(),
        units: Default::default(),
        faces,
        features: vec![
            Feature::new("sides", Some("S")),
            Feature::new("top", Some("T")),
            Feature::new("bottom", None),
            Feature::new("engraving", None),
        ],
        mesh: TriMesh::default(),
        chordal_tolerance: 0.0,
        analyses: Vec::new(),
    }
}

/// Brute-force nearest face: every face's exact projection, or its trim boundary when the
/// foot point falls outside the trim.
struct BruteForce<'a>(&'a Model);

impl BruteForce<'_> {
    fn onto(&self, f: usize, p: &Point3) -> Correspondence {
        let face = &self.0.faces[f];
        let pr = face.project(p);
        if face.contains_uv(pr.uv) {
            return Correspondence {
                face: f as u32,
                foot_point: pr.foot_point,
                normal: pr.normal,
                signed_distance: pr.signed_distance,
                uv: pr.uv,
                on_boundary: false,
            };
        }
        let uv = face.trim.nearest_boundary(pr.uv, face.surface.u_period());
        let q = face.surface.point_at(uv[0], uv[1]);
        let d = (p - q).norm();
        let sign = if (p - q).dot(&pr.normal) >= 0.0 { 1.0 } else { -1.0 };
        Correspondence { face: f as u32, foot_point: q, normal: pr.normal, signed_distance: sign * d, uv, on_boundary: true }
    }
}

impl ClosestFace for BruteForce<'_> {
    fn closest(&self, p: &Point3, max_distance: f64) -> Option<Correspondence> {
        (0..self.0.faces.len())
            .map(|f| self.onto(f, p))
            .filter(|c| c.signed_distance.abs() <= max_distance)
            .min_by(|a, b| a.signed_distance.abs().total_cmp(&b.signed_distance.abs()))
    }
    fn project_onto_face(&self, face: u32, p: &Point3) -> Correspondence {
        self.onto(face as usize, p)
    }
    fn face_count(&self) -> usize {
        self.0.faces.len()
    }
}

/// Coordinates are ≤ 320 µm and each deviation is a handful of operations on them
/// (a subtraction and a three-term dot product): 16 ε·320 µm is a generous rounding bound.
const ROUND_TOL: f64 = 16.0 * f64::EPSILON * 320.0;

#[test]
fn points_outside_the_box_are_positive_and_inside_negative() {
    let model = box_model();
    let index = BruteForce(&model);
    let mut r = rng(41);
    let mut points = Vec::new();
    let mut truth = Vec::new(); // (face, signed deviation, outward normal)
    for (f, face) in model.faces.iter().enumerate() {
        let Trim::Rect { u, v } = face.trim else { unreachable!() };
        for _ in 0..200 {
            // At least 25 µm from every edge and |d| ≤ 20 µm: an inside point is then
            // nearer to this face than to its neighbours (and C = 100 µm keeps the
            // opposite face farther still).
            let (fu, fv) = (uniform(&mut r, u[0] + 25.0, u[1] - 25.0), uniform(&mut r, v[0] + 25.0, v[1] - 25.0));
            let d = uniform(&mut r, -20.0, 20.0);
            let s = face.surface.eval(fu, fv);
            let n = s.normal().unwrap();
            points.push(s.point + n * d);
            truth.push((f as u32, d, n));
        }
    }
    let corr = point_deviations(&points, &index, 50.0);
    assert_eq!(corr.len(), points.len());
    let mut worst = 0.0f64;
    for (c, (f, d, n)) in corr.iter().zip(&truth) {
        let c = c.expect("every point is within 20 µm of the box");
        assert_eq!(c.face, *f);
        assert!(!c.on_boundary);
        if d.abs() > ROUND_TOL {
            assert_eq!(c.signed_distance.signum(), d.signum(), "deviation {} for truth {d}", c.signed_distance);
        }
        worst = worst.max((c.signed_distance - d).abs());
        assert!((c.normal - n).norm() < 1e-15, "outward normal");
    }
    assert!(worst <= ROUND_TOL, "worst deviation error {worst:e}");
    println!("box sign test: {} points, worst |deviation − truth| = {worst:e} µm", points.len());

    // Beyond an edge and beyond a corner: outside the material, so positive, and the
    // distance is the Euclidean one to the edge (3-4-5) or the corner (2-3-6 → 7).
    let edge = Point3::new(A + 3.0, B + 4.0, C / 2.0);
    let corner = Point3::new(A + 2.0, B + 3.0, C + 6.0);
    let got = point_deviations(&[edge, corner], &index, 50.0);
    for (g, want) in got.iter().zip([5.0, 7.0]) {
        let g = g.unwrap();
        assert!(g.on_boundary);
        assert!((g.signed_distance - want).abs() <= ROUND_TOL, "{} vs {want}", g.signed_distance);
    }
}

#[test]
fn far_and_non_finite_points_are_unassigned() {
    let model = box_model();
    let index = BruteForce(&model);
    let pts = [
        Point3::new(A / 2.0, B / 2.0, C + 30.0),
        Point3::new(f64::NAN, 1.0, 1.0),
        Point3::new(A / 2.0, B / 2.0, C + 5.0),
    ];
    let c = point_deviations(&pts, &index, 10.0);
    assert!(c[0].is_none() && c[1].is_none());
    assert_eq!(c[2].unwrap().face, 4);
    assert!((c[2].unwrap().signed_distance - 5.0).abs() <= ROUND_TOL);
    let rep = summarize(&model, &c, None);
    assert_eq!(rep.unassigned, 2);
    assert_eq!(rep.overall.count, 1);
}

fn on_face(face: u32, d: f64) -> Option<Correspondence> {
    Some(Correspondence {
        face,
        foot_point: Point3::origin(),
        normal: Vector3::z(),
        signed_distance: d,
        uv: [0.0, 0.0],
        on_boundary: false,
    })
}

/// Relative tolerance for values derived from small integers by a sum, one division and
/// one square root: each correctly rounded, so a few ε of the value.
fn close(a: f64, b: f64, what: &str) {
    let tol = 4.0 * f64::EPSILON * b.abs().max(1.0);
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

fn check(s: &DeviationStats, want: [f64; 8], what: &str) {
    assert_eq!(s.count, want[0] as usize, "{what}: count");
    let got = [s.mean, s.std, s.min, s.max, s.rms, s.p05, s.p95];
    let names = ["mean", "std", "min", "max", "rms", "p05", "p95"];
    for i in 0..7 {
        close(got[i], want[i + 1], &format!("{what}: {}", names[i]));
    }
}

#[test]
fn statistics_match_hand_computed_values() {
    let model = box_model();
    // Face 0 (+x, `sides`): 1 2 3 4 10; face 1 (−x, `sides`): 4; face 4 (`top`): −1 −3,
    // and a 100 that the include mask drops; three points without a correspondence, one
    // of them excluded too.
    let corr = vec![
        on_face(0, 1.0),
        on_face(0, 2.0),
        on_face(4, -1.0),
        None,
        on_face(0, 3.0),
        on_face(4, 100.0),
        on_face(0, 4.0),
        on_face(0, 10.0),
        None,
        on_face(1, 4.0),
        on_face(4, -3.0),
        None,
    ];
    let mut include = vec![true; corr.len()];
    include[5] = false; // the 100 on `top`
    include[11] = false; // one unassigned point
    let rep = summarize(&model, &corr, Some(&include));
    assert_eq!(rep.unassigned, 2);

    // Overall: sorted −3 −1 1 2 3 4 4 10, n = 8, Σ = 20 → mean 2.5; Σ(x − 2.5)² = 106
    // → std √(106/7); Σx² = 156 → rms √19.5; type 7: h = 7·0.05 = 0.35 → −3 + 0.35·2 = −2.3,
    // h = 6.65 → 4 + 0.65·6 = 7.9.
    check(&rep.overall, [8.0, 2.5, (106.0f64 / 7.0).sqrt(), -3.0, 10.0, 19.5f64.sqrt(), -2.3, 7.9], "overall");

    assert_eq!(rep.per_feature.len(), 4);
    let sides = &rep.per_feature[0];
    assert_eq!((sides.feature.as_str(), sides.label.as_deref(), sides.faces), ("sides", Some("S"), 4));
    // Sides: 1 2 3 4 4 10, mean 4, Σ(x − 4)² = 50 → std √10, Σx² = 146 → rms √(146/6);
    // h = 0.25 → 1.25, h = 4.75 → 4 + 0.75·6 = 8.5.
    check(&sides.stats, [6.0, 4.0, 10.0f64.sqrt(), 1.0, 10.0, (146.0f64 / 6.0).sqrt(), 1.25, 8.5], "sides");
    // Top: −3 −1 (the 100 excluded): mean −2, std √2, rms √5; h = 0.05 → −2.9, h = 0.95 → −1.1.
    let top = &rep.per_feature[1];
    assert_eq!(top.faces, 1);
    check(&top.stats, [2.0, -2.0, 2.0f64.sqrt(), -3.0, -1.0, 5.0f64.sqrt(), -2.9, -1.1], "top");
    // Bottom has a face but no points; the engraving has neither.
    let (bottom, engr) = (&rep.per_feature[2], &rep.per_feature[3]);
    assert_eq!((bottom.faces, bottom.stats.count, engr.faces, engr.stats.count), (1, 0, 0, 0));
    assert!(bottom.stats.mean.is_nan() && bottom.stats.p95.is_nan());

    // Per face: only faces with points, ascending.
    let faces: Vec<u32> = rep.per_face.iter().map(|f| f.face).collect();
    assert_eq!(faces, [0, 1, 4]);
    // Face 0: 1 2 3 4 10: mean 4, Σ(x − 4)² = 50 → std √12.5, Σx² = 130 → rms √26;
    // h = 0.2 → 1.2, h = 3.8 → 4 + 0.8·6 = 8.8.
    check(&rep.per_face[0].stats, [5.0, 4.0, 12.5f64.sqrt(), 1.0, 10.0, 26.0f64.sqrt(), 1.2, 8.8], "face 0");
    check(&rep.per_face[1].stats, [1.0, 4.0, 0.0, 4.0, 4.0, 4.0, 4.0, 4.0], "face 1");
    assert_eq!(rep.per_face[0].feature.as_deref(), Some("sides"));
    assert_eq!(rep.per_face[2].feature.as_deref(), Some("top"));

    // Without a mask the 100 and the third unassigned point count.
    let all = summarize(&model, &corr, None);
    assert_eq!((all.unassigned, all.overall.count, all.overall.max), (3, 9, 100.0));
    // A shorter mask excludes the points beyond its end.
    let short = summarize(&model, &corr, Some(&include[..3]));
    assert_eq!((short.overall.count, short.unassigned), (3, 0));
}

#[test]
fn a_face_index_beyond_the_model_is_kept_without_a_feature() {
    let model = box_model();
    let rep = summarize(&model, &[on_face(99, 1.5), on_face(0, 0.5)], None);
    assert_eq!(rep.overall.count, 2);
    let last = rep.per_face.last().unwrap();
    assert_eq!((last.face, last.feature.is_none(), last.stats.mean), (99, true, 1.5));
    assert_eq!(rep.per_feature[0].stats.count, 1);
}

#[test]
fn percentiles_against_rank_definition_on_random_data() {
    // Independent check of type 7 on distinct random values: P(k/(n−1)) is exactly the
    // k-th order statistic, and between ranks the value is on the chord.
    let mut r = rng(7);
    let mut v: Vec<f64> = (0..101).map(|_| uniform(&mut r, -50.0, 50.0)).collect();
    v.sort_by(f64::total_cmp);
    // h = 100·(k/100) carries a rounding error of at most ε·100, which moves the result by
    // at most that fraction of a gap between neighbours (< 100 µm): 1e4·ε µm.
    let tol = 1e4 * f64::EPSILON;
    for k in 0..=100 {
        let got = percentile(&v, k as f64 / 100.0);
        assert!((got - v[k]).abs() <= tol, "P({k}%) = {got} vs order statistic {}", v[k]);
    }
    let mid = percentile(&v, 0.055); // h = 5.5
    assert!((mid - 0.5 * (v[5] + v[6])).abs() <= tol, "half-way between ranks");
    let s = DeviationStats::from_values(&v);
    assert_eq!((s.min, s.max), (v[0], v[100]));
    assert!((s.p05 - v[5]).abs() <= tol && (s.p95 - v[95]).abs() <= tol);
}
