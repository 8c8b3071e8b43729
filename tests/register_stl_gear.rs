//! The LIGA gear handed over as an STL (triangles only, no faces): made exact by region
//! growing (`mesometry_core::exact`), with feature labels transferred per triangle from
//! the native model (the "sidecar labels" case), it must register a measured cloud and
//! report per-feature deviations like the native model does.
use mesometry_cad::{liga_gear, GearParams};
use mesometry_core::deviation::{point_deviations, summarize, DeviationReport};
use mesometry_core::exact::{exact_model_from_mesh, ExactOptions};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::{register, RegisterOptions};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Point3, SurfaceGeometry, TriMesh, Vector3};
use mesometry_formats::mesh::{read_mesh, write_mesh, MeshReadOptions, MM};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;
use std::time::Instant;

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

fn deviations(
    cloud: &[Point3],
    index: &ModelIndex,
    model: &mesometry_core::Model,
    t: &Isometry3<f64>,
) -> DeviationReport {
    let moved: Vec<Point3> = cloud.iter().map(|p| t * p).collect();
    summarize(model, &point_deviations(&moved, index, 20.0), None)
}

#[test]
fn stl_gear_made_exact_registers_like_the_native_model() {
    let native = liga_gear(&GearParams::default()).expect("nominal gear");
    // The STL: positions only, face ids dropped, written in millimetres (binary, f32).
    let soup = TriMesh {
        vertices: native.mesh.vertices.clone(),
        triangles: native.mesh.triangles.clone(),
        face_ids: vec![0; native.mesh.triangles.len()],
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gear.stl");
    write_mesh(&path, &soup, &[], MM).expect("write STL");
    let stl = read_mesh(&path, &MeshReadOptions::default())
        .expect("read STL")
        .mesh;
    assert_eq!(stl.triangles.len(), native.mesh.triangles.len());
    // f32 millimetres: a coordinate of at most 0.34 mm comes back within 0.34·2⁻²⁴ mm =
    // 2·10⁻⁵ µm.
    let (sv, nv) = (&stl.vertices, &native.mesh.vertices);
    let worst_round = stl
        .triangles
        .iter()
        .zip(&native.mesh.triangles)
        .flat_map(|(a, b)| (0..3).map(move |k| (sv[a[k] as usize] - nv[b[k] as usize]).norm()))
        .fold(0.0f64, f64::max);
    assert!(worst_round < 3.5e-5, "STL rounding {worst_round} µm");

    // Sidecar labels: the native triangle's face's feature.
    let labels: Vec<Option<u32>> = native
        .mesh
        .face_ids
        .iter()
        .map(|&f| native.faces[f as usize].feature.map(|id| id.0))
        .collect();
    let names: Vec<String> = native.features.iter().map(|f| f.name.clone()).collect();
    // Tolerance: the STL's vertices are exact CAD points rounded by ≤ 2·10⁻⁵ µm, so every
    // vertex of a designed surface lies within ~1.5·10⁻⁵ µm of the surface fitted to them
    // (measured: max fit error below); 10⁻⁴ µm holds those with a margin of 6 and refuses
    // to replace runs of involute flank facets (planes whose vertices lie on an involute,
    // which departs from any circle by more than 10⁻⁴ µm over the ≥ 4 facets a curved face
    // needs) by a cylinder — the STL then comes back as the faces it was made of.
    let opts = ExactOptions {
        tolerance: 1e-4,
        ..Default::default()
    };
    let t0 = Instant::now();
    let (exact, report) =
        exact_model_from_mesh(&stl, &labels, &names, "gear from STL", &opts).expect("exact model");
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "native: {:?}; from STL in {secs:.2} s: {:?}, max fit error {:.2e} µm, unfitted {}, approximate trims {}",
        native.face_kind_counts(),
        report.faces_by_kind,
        report.max_fit_error,
        report.unfitted_triangles,
        report.approximate_trims
    );
    assert!(report.max_fit_error <= opts.tolerance);
    assert_eq!(report.unfitted_triangles, 0);
    assert_eq!(report.approximate_trims, 0);
    // The designed cylinders come back as cylinders with their radii (vertices on the
    // circles, rounded by 2·10⁻⁵ µm): every native cylinder's radius is matched by a
    // merged one within 10⁻³ µm.
    let radii = |m: &mesometry_core::Model| -> Vec<f64> {
        let mut r: Vec<f64> = m
            .faces
            .iter()
            .filter_map(|f| match &f.surface {
                SurfaceGeometry::Cylinder(c) => Some(c.radius),
                _ => None,
            })
            .collect();
        r.sort_by(f64::total_cmp);
        r
    };
    let (rn, re) = (radii(&native), radii(&exact));
    for a in &rn {
        assert!(
            re.iter().any(|b| (a - b).abs() < 1e-3),
            "native radius {a} not among the merged {re:?}"
        );
    }
    // Labels are transferred: each merged face carries its triangles' native feature.
    for (t, &f) in exact.mesh.face_ids.iter().enumerate() {
        assert_eq!(exact.faces[f as usize].feature.map(|id| id.0), labels[t]);
    }
    // The default tolerance (0.5 µm) merges more: runs of flank facets into planes or
    // cylinders within 0.5 µm of their vertices. Counted for the report; still a valid,
    // indexable model.
    let (coarse, coarse_report) = exact_model_from_mesh(
        &stl,
        &labels,
        &names,
        "gear, default tolerance",
        &ExactOptions::default(),
    )
    .unwrap();
    println!(
        "default tolerance: {:?}, max fit error {:.3} µm",
        coarse_report.faces_by_kind, coarse_report.max_fit_error
    );
    assert!(coarse_report.max_fit_error <= 0.5);
    ModelIndex::new(&coarse).expect("index of the default-tolerance model");
    let native_index = ModelIndex::new(&native).expect("native index");
    let exact_index = ModelIndex::new(&exact).expect("merged index");

    // A measured cloud: sampled on the native exact faces, the outer hub standing 1 µm
    // proud, 0.1 µm noise, moved by a small pose a coarse alignment would hand over.
    let cloud = sample_surface(
        &native,
        &SampleOptions {
            spacing: 5.0,
            face_ids: true,
        },
    )
    .expect("sampling");
    let normals = cloud.normals.clone().expect("normals");
    let face_of = cloud.scalar("face_id").expect("face ids").to_vec();
    let hub = native.feature_id("outer hub").unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = Isometry3::from_parts(
        Translation3::new(3.0, -2.0, 1.5),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.002, -0.001, 0.004)),
    );
    let pts: Vec<Point3> = cloud
        .points
        .iter()
        .zip(&normals)
        .zip(&face_of)
        .map(|((p, n), &f)| {
            let proud = if native.faces[f as usize].feature == Some(hub) {
                1.0
            } else {
                0.0
            };
            let q = p
                + n * proud
                + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.1;
            truth.inverse_transform_point(&q)
        })
        .collect();
    let ro = RegisterOptions::default();
    let t1 = Instant::now();
    let reg_n =
        register(&pts, &native_index, &Isometry3::identity(), &ro).expect("register on native");
    let reg_e =
        register(&pts, &exact_index, &Isometry3::identity(), &ro).expect("register on merged");
    let rsecs = t1.elapsed().as_secs_f64();
    assert!(reg_n.converged && reg_e.converged);
    let d = reg_e.transform * reg_n.transform.inverse();
    let (dr, dt) = (
        d.rotation.angle(),
        (reg_e.transform.translation.vector - reg_n.transform.translation.vector).norm(),
    );
    let (sr, st) = (reg_n.rotation_sigma_urad, reg_n.translation_sigma_um);
    println!(
        "{} points, registered twice in {rsecs:.2} s: merged vs native transform differ by {dr:.2e} rad, {dt:.2e} µm; \
         the native registration's own 1σ: rotation [{:.2}, {:.2}, {:.2}] µrad, translation [{:.1e}, {:.1e}, {:.1e}] µm",
        pts.len(),
        sr[0],
        sr[1],
        sr[2],
        st[0],
        st[1],
        st[2]
    );
    // Rotation: within 1e-6 rad. Translation: within the registration's own step
    // tolerance (1e-4 µm, where it stops iterating — its result is not defined more
    // finely). The residual difference (~1e-7 rad, ~2e-5 µm measured) comes from the
    // merged faces' trims, polylines through the mesh's boundary vertices where the native
    // top and bottom faces carry exact arcs: near a concave arc the 0.05 µm chordal sliver
    // changes which face, and which foot point, a noisy point beside an edge gets. Both
    // are a few percent of the registration's own standard uncertainty printed above.
    assert!(
        dr < 1e-6 && dt < ro.step_tolerance,
        "transforms differ by {dr:e} rad, {dt:e} µm"
    );
    // And far below what the data determine: under 5 % of the smallest 1σ.
    let (min_sr, min_st) = (
        sr.iter().copied().fold(f64::INFINITY, f64::min),
        st.iter().copied().fold(f64::INFINITY, f64::min),
    );
    assert!(
        dr * 1e6 < 0.05 * min_sr && dt < 0.05 * min_st,
        "{dr:e} rad vs σ {min_sr} µrad; {dt:e} µm vs σ {min_st} µm"
    );

    let rep_n = deviations(&pts, &native_index, &native, &reg_n.transform);
    let rep_e = deviations(&pts, &exact_index, &exact, &reg_e.transform);
    let mut worst = 0.0f64;
    for fnat in &rep_n.per_feature {
        let fex = rep_e
            .per_feature
            .iter()
            .find(|f| f.feature == fnat.feature)
            .expect("feature in merged model");
        let diff = (fnat.stats.mean - fex.stats.mean).abs();
        println!(
            "  {:16} native mean {:+.4} µm ({} pts), merged {:+.4} µm ({} pts), |Δ| {diff:.2e}",
            fnat.feature, fnat.stats.mean, fnat.stats.count, fex.stats.mean, fex.stats.count
        );
        assert!(
            diff < 0.1,
            "{}: {} vs {}",
            fnat.feature,
            fnat.stats.mean,
            fex.stats.mean
        );
        worst = worst.max(diff);
    }
    // The proud hub is reported as proud on both.
    let hub_e = rep_e
        .per_feature
        .iter()
        .find(|f| f.feature == "outer hub")
        .unwrap();
    assert!(
        (hub_e.stats.mean - 1.0).abs() < 0.05,
        "outer hub mean {}",
        hub_e.stats.mean
    );
    println!("worst per-feature |Δ mean| {worst:.2e} µm");
}
