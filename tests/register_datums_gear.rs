//! Datum (3-2-1) and feature-based alignment of the LIGA gear on exact samples of its
//! faces, against known poses: bottom / keyway flats / inner hub, with the keyway pair
//! covered unevenly, from a start 1° and 5 µm off the truth; a feature best fit that
//! follows the datum features while a non-datum face is deformed; and the refusals.
use mesometry_cad::liga_gear;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::datum::{datum_align, DatumPoints, DatumSpec};
use mesometry_core::register::{
    datum_align_on_features, register, register_on_features, ClosestFace, FeatureAlignOptions, RegisterOptions,
};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{CoreError, Model, Point3, Vector3};
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The gear and 4 µm exact samples of its faces (model frame), with each sample's face.
fn gear() -> (Model, ModelIndex, Vec<Point3>, Vec<usize>) {
    let model = liga_gear(&Default::default()).unwrap();
    let index = ModelIndex::new(&model).unwrap();
    let c = sample_surface(&model, &SampleOptions { spacing: 4.0, face_ids: true }).unwrap();
    let faces = c.scalar("face_id").unwrap().iter().map(|&f| f as usize).collect();
    (model, index, c.points, faces)
}

fn feature_of(model: &Model, face: usize) -> Option<&str> {
    model.feature_name_of_face(face)
}

/// The two keyway flats' face indices (y = +90 and y = −90 µm).
fn keyway_faces(model: &Model) -> (usize, usize) {
    let id = model.feature_id("keyway flat").unwrap();
    let f: Vec<usize> = model.faces_of_feature(id).collect();
    assert_eq!(f.len(), 2);
    (f[0], f[1])
}

/// Keeps 30 % of the samples of `face` (every one whose rank mod 10 is below 3, a
/// deterministic thinning that is uneven along the flat too: the low-discrepancy order
/// is not spatially uniform), all others.
fn thin_face(points: &[Point3], faces: &[usize], face: usize) -> (Vec<Point3>, Vec<usize>) {
    let mut k = 0usize;
    points
        .iter()
        .zip(faces)
        .filter(|(_, &f)| {
            if f != face {
                return true;
            }
            k += 1;
            k % 10 < 3
        })
        .map(|(p, &f)| (*p, f))
        .unzip()
}

fn random_truth(r: &mut impl Rng) -> Isometry3<f64> {
    let axis = Unit::new_normalize(Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)));
    Isometry3::from_parts(
        Translation3::new(r.random_range(-500.0..500.0), r.random_range(-500.0..500.0), r.random_range(-500.0..500.0)),
        UnitQuaternion::from_axis_angle(&axis, r.random_range(0.0..std::f64::consts::PI)),
    )
}

/// The truth perturbed by 1° about a random axis and 5 µm along a random direction
/// (applied in the model frame).
fn perturbed(truth: &Isometry3<f64>, r: &mut impl Rng) -> Isometry3<f64> {
    let mut dir = || Unit::new_normalize(Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)));
    let (a, t) = (dir(), dir());
    Isometry3::from_parts(Translation3::from(t.into_inner() * 5.0), UnitQuaternion::from_axis_angle(&a, 1f64.to_radians())) * truth
}

/// Rotation error (rad) and the largest displacement error (µm) over the model-frame
/// points `nominal` of `found` against `truth` (both cloud → model).
fn pose_error(found: &Isometry3<f64>, truth: &Isometry3<f64>, nominal: &[Point3]) -> (f64, f64) {
    let e = found * truth.inverse(); // identity when found = truth, acting on the model frame
    let disp = nominal.iter().map(|p| (e * p - p).norm()).fold(0.0, f64::max);
    (e.rotation.angle(), disp)
}

/// The datum elements of exact points equal the nominal ones up to rounding, whatever the
/// coverage: with one keyway flat thinned to 30 %, the 3-2-1 pose is the truth to
/// 1e-12 rad and 1e-10 µm. The budget: each element is an eigenvector or a Gauss–Newton
/// solution from sums over n ≈ 10⁴ points of coordinates ≲ 10³ µm (after the random
/// pose), whose rounding is ~√n·ε·10³ µm ≈ 2e-11 µm (n·ε·10³ ≈ 2e-9 µm in the worst
/// case); over lever arms of ~10² µm that is ~2e-13 rad; ×5 for the constant factors.
/// The projected-line element of the keyway pair was 1.93 mrad and 0.88 µm off on the
/// same data (0.59 mrad, 0.32 µm with both flats fully sampled).
#[test]
fn uneven_keyway_coverage_gives_the_exact_pose() {
    let (model, _, nominal, faces) = gear();
    let (flat_a, _) = keyway_faces(&model);
    let (pts, fcs) = thin_face(&nominal, &faces, flat_a);
    let spec = DatumSpec::new("bottom", "keyway flat", "inner hub");
    let on = |name: &str| -> Vec<Point3> {
        pts.iter().zip(&fcs).filter(|(_, &f)| feature_of(&model, f) == Some(name)).map(|(p, _)| *p).collect()
    };
    let (bottom, keyway, hub) = (on("bottom"), on("keyway flat"), on("inner hub"));
    let mut r = ChaCha8Rng::seed_from_u64(11);
    let mut worst = (0.0f64, 0.0f64);
    for trial in 0..6 {
        let truth = random_truth(&mut r);
        let to_cloud = |v: &[Point3]| -> Vec<Point3> { v.iter().map(|p| truth.inverse() * p).collect() };
        let cloud = to_cloud(&pts);
        let (p, s, t) = (to_cloud(&bottom), to_cloud(&keyway), to_cloud(&hub));
        let found = datum_align(&cloud, &DatumPoints { primary: &p, secondary: &s, tertiary: &t }, &model, &spec).unwrap();
        let (rot, disp) = pose_error(&found, &truth, &nominal);
        assert!(rot < 1e-12 && disp < 1e-10, "trial {trial}: {rot:e} rad, {disp:e} µm");
        worst = (worst.0.max(rot), worst.1.max(disp));
    }
    println!("3-2-1, keyway flat thinned to 30 %: worst {:.2e} rad, {:.2e} µm", worst.0, worst.1);
}

/// From a start 1° and 5 µm off, the selection of the datum features' points and the
/// 3-2-1 alternate to the exact pose (the first selection mislabels the points within
/// ~10 µm of an edge; the second, at a much better pose, is right). Tolerances as above.
#[test]
fn datums_from_an_approximate_pose() {
    let (model, index, nominal, faces) = gear();
    let (flat_a, _) = keyway_faces(&model);
    let (pts, _) = thin_face(&nominal, &faces, flat_a);
    let spec = DatumSpec::new("bottom", "keyway flat", "inner hub");
    let mut r = ChaCha8Rng::seed_from_u64(12);
    for trial in 0..3 {
        let truth = random_truth(&mut r);
        let cloud: Vec<Point3> = pts.iter().map(|p| truth.inverse() * p).collect();
        let start = perturbed(&truth, &mut r);
        let found = datum_align_on_features(&cloud, &model, &index, &start, &spec, &FeatureAlignOptions::default()).unwrap();
        let (rot, disp) = pose_error(&found.transform, &truth, &nominal);
        println!("datums trial {trial}: {} rounds, {rot:.2e} rad, {disp:.2e} µm", found.rounds);
        assert!(found.settled, "trial {trial}: not settled in {} rounds", found.rounds);
        assert!(rot < 1e-12 && disp < 1e-10, "trial {trial}: {rot:e} rad, {disp:e} µm");
    }
}

/// The feature best fit on bottom, keyway flats and inner hub (together they fix all six
/// degrees of freedom) while the top face stands 5 µm proud (the part is thicker than
/// drawn): the pose follows the datum features to 1e-8 µm and 1e-10 rad — the
/// registration stops once a step moves no point by more than 1e-3 µm and takes that
/// step, which Gauss–Newton's quadratic convergence on exact data leaves ~(1e-3 µm)²/
/// (10² µm lever) = 1e-8 µm off — while the plain best fit splits the extra thickness between top and
/// bottom and is pulled ~2.5 µm off. On the undeformed part both give the truth.
#[test]
fn feature_fit_follows_the_datum_features_only() {
    let (model, index, nominal, faces) = gear();
    let top = model.feature_id("top").unwrap();
    let deformed: Vec<Point3> = nominal
        .iter()
        .zip(&faces)
        .map(|(p, &f)| if model.faces[f].feature == Some(top) { p + Vector3::z() * 5.0 } else { *p })
        .collect();
    let names: Vec<String> = ["bottom", "keyway flat", "inner hub"].iter().map(|s| s.to_string()).collect();
    let mut r = ChaCha8Rng::seed_from_u64(13);
    for (trial, shape) in [&nominal, &deformed, &deformed].into_iter().enumerate() {
        let truth = random_truth(&mut r);
        let cloud: Vec<Point3> = shape.iter().map(|p| truth.inverse() * p).collect();
        let start = perturbed(&truth, &mut r);
        let found = register_on_features(&cloud, &model, &index, &start, &names, &FeatureAlignOptions::default()).unwrap();
        let (rot, disp) = pose_error(&found.transform, &truth, &nominal);
        let reg = found.registration.as_ref().unwrap();
        println!("features trial {trial}: {} rounds, {rot:.2e} rad, {disp:.2e} µm, rms {:.2e}", found.rounds, reg.rms);
        assert!(found.settled && reg.converged, "trial {trial}");
        assert!(rot < 1e-10 && disp < 1e-8, "trial {trial}: {rot:e} rad, {disp:e} µm");
        assert!(reg.held_dofs.is_empty());
        let best = register(&cloud, &index, &start, &RegisterOptions::default()).unwrap();
        let (brot, bdisp) = pose_error(&best.transform, &truth, &nominal);
        println!("  plain best fit: {brot:.2e} rad, {bdisp:.2e} µm");
        if trial == 0 {
            assert!(bdisp < 1e-8, "undeformed best fit {bdisp:e} µm");
        } else {
            assert!(bdisp > 1.0, "the deformed top should pull the best fit off, got {bdisp:e} µm");
        }
    }
}

/// Unknown features (the message lists the model's), a feature with too few points, a
/// plane alone, a plane parallel to the primary as the secondary: typed refusals.
#[test]
fn refusals() {
    let (model, index, nominal, _) = gear();
    let o = FeatureAlignOptions::default();
    let id = Isometry3::identity();
    let names = |v: &[&str]| -> Vec<String> { v.iter().map(|s| s.to_string()).collect() };
    match register_on_features(&nominal, &model, &index, &id, &names(&["bottom", "keyway"]), &o) {
        Err(e @ CoreError::UnknownFeature { .. }) => {
            let m = e.to_string();
            assert!(m.contains("'keyway'") && m.contains("keyway flat") && m.contains("inner hub"), "{m}");
        }
        other => panic!("{other:?}"),
    }
    let spec = DatumSpec::new("bottom", "keyway flats", "inner hub");
    assert!(matches!(datum_align_on_features(&nominal, &model, &index, &id, &spec, &o), Err(CoreError::UnknownFeature { .. })));
    match register_on_features(&nominal, &model, &index, &id, &names(&["bottom"]), &o) {
        Err(CoreError::Unconstrained { dofs }) => assert_eq!(dofs, ["rz", "tx", "ty"]),
        other => panic!("{other:?}"),
    }
    // Bottom and top: still free to turn and slide in the plane.
    assert!(matches!(
        register_on_features(&nominal, &model, &index, &id, &names(&["bottom", "top"]), &o),
        Err(CoreError::Unconstrained { .. })
    ));
    let spec = DatumSpec::new("bottom", "top", "inner hub");
    assert!(matches!(datum_align_on_features(&nominal, &model, &index, &id, &spec, &o), Err(CoreError::InvalidGeometry(_))));
    // A cloud with no keyway points.
    let kf = model.feature_id("keyway flat").unwrap();
    let no_keyway: Vec<Point3> =
        nominal.iter().copied().filter(|p| index.closest(p, 1.0).is_none_or(|c| model.faces[c.face as usize].feature != Some(kf))).collect();
    match register_on_features(&no_keyway, &model, &index, &id, &names(&["bottom", "keyway flat", "inner hub"]), &o) {
        Err(CoreError::InvalidInput(m)) => assert!(m.contains("keyway flat"), "{m}"),
        other => panic!("{other:?}"),
    }
}
