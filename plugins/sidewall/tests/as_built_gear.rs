//! The sidewall analysis on synthetic scans of the LIGA gear with known sidewall drafts:
//! the as-built gear of the paper (Table 3 dimensions, Table 4 drafts) sampled exactly,
//! Gaussian noise along the normal, correspondences against the NOMINAL gear as the host
//! computes them.
use mesometry_cad::{liga_gear, GearParams};
use mesometry_core::analysis::{AnalysisContext, AnalysisError, FeatureAnalysis, ReportSection};
use mesometry_core::deviation::point_deviations;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::Correspondence;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Point3};
use mesometry_plugin_sidewall::{
    measure_sidewalls, SidewallAnalysis, SidewallMeasurement, SidewallOptions, SECTION_TITLE,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::time::Instant;

/// Noise of the synthetic scan along the surface normal (µm).
const NOISE: f64 = 0.2;

struct Scan {
    points: Vec<Point3>,
    corr: Vec<Option<Correspondence>>,
    inliers: Vec<bool>,
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Samples `as_built` at `spacing`, adds noise along the normal, and finds each point's
/// correspondence on `nominal`.
fn scan(as_built: &GearParams, nominal: &Model, spacing: f64, seed: u64) -> Scan {
    let built = liga_gear(as_built).unwrap();
    let cloud = sample_surface(
        &built,
        &SampleOptions {
            spacing,
            face_ids: false,
        },
    )
    .unwrap();
    let normals = cloud.normals.unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let points: Vec<Point3> = cloud
        .points
        .iter()
        .zip(&normals)
        .map(|(p, n)| p + n * (NOISE * gauss(&mut rng)))
        .collect();
    let index = ModelIndex::new(nominal).unwrap();
    let corr = point_deviations(&points, &index, 30.0);
    let inliers = vec![true; points.len()];
    Scan {
        points,
        corr,
        inliers,
    }
}

fn context<'a>(
    m: &'a Model,
    s: &'a Scan,
    opts: &'a BTreeMap<String, String>,
    u_s: f64,
) -> AnalysisContext<'a> {
    AnalysisContext {
        model: m,
        points: &s.points,
        normals: None,
        correspondences: &s.corr,
        inliers: &s.inliers,
        scan_to_model: nalgebra::Isometry3::identity(),
        volume: None,
        options: opts,
        surface_uncertainty_um: u_s,
    }
}

fn paper_as_built() -> GearParams {
    let n = GearParams::default();
    GearParams {
        bore_radius: n.bore_radius + 1.0,
        outer_hub_radius: n.outer_hub_radius + 1.0,
        addendum_radius: n.addendum_radius - 2.5,
        thickness: n.thickness + 11.0,
        inner_hub_draft_deg: 0.4,
        outer_hub_draft_deg: 0.3,
        web_ring_draft_deg: 0.2,
        web_arm_draft_deg: 0.3,
        keyway_flat_draft_deg: 0.1,
        ..n
    }
}

/// Checks every feature of `truth` (name, injected draft): the mean within 0.05° and
/// within 3 reported standard uncertainties of the truth. Faces: the hub, ring, arm and
/// flat faces (thousands of points each) within 0.05° and within 4 of their standard
/// uncertainties. The gear-profile and addendum facets are 2 µm wide with 30–120 points,
/// σ ≈ 0.035°, so 0.05° would be a 1.4σ bound; with σ estimated from so few residuals
/// their z-scores follow Student's t (heavier tails than Gaussian), so they are checked
/// for gross errors (|z| ≤ 6), tail weight (≤ 1.5 % beyond 3σ; Gaussian 0.27 %, t with
/// 30 degrees of freedom 0.5 %) and calibration: mean z² within 0.15 + 4·√(2/N) of 1 (1
/// for a calibrated σ; t adds ν/(ν−2) ≈ 1.04 and the TLS fit of a 2 µm strip a few %
/// more; √(2/N) is the standard error of the mean of N values of z²).
/// Returns the worst |error| of a feature mean (deg).
fn check(m: &SidewallMeasurement, truth: &[(&str, f64)]) -> f64 {
    let mut worst: f64 = 0.0;
    for (name, t) in truth {
        let f = m
            .features
            .iter()
            .find(|f| f.feature == *name)
            .unwrap_or_else(|| panic!("no feature {name}"));
        let err = f.mean_deg - t;
        println!(
            "{name:16} {:4} faces  mean {:+.5}°  truth {t:+.3}°  error {err:+.5}°  u {:.5}°  ({:+.2} u)  spread {:.4}°",
            f.faces.len(),
            f.mean_deg,
            f.uncertainty_deg,
            err / f.uncertainty_deg,
            f.spread_deg
        );
        assert!(err.abs() < 0.05, "{name}: mean {} vs truth {t}", f.mean_deg);
        assert!(
            err.abs() <= 3.0 * f.uncertainty_deg,
            "{name}: error {err}° vs u {}°",
            f.uncertainty_deg
        );
        worst = worst.max(err.abs());
        let facets = *name == "gear profile" || *name == "addendum circle";
        let z: Vec<f64> = f
            .faces
            .iter()
            .map(|fa| (fa.angle_deg - t) / fa.uncertainty_deg)
            .collect();
        for (fa, z) in f.faces.iter().zip(&z) {
            if facets {
                assert!(z.abs() <= 6.0, "{name} face {}: {z} σ", fa.face);
            } else {
                assert!(
                    (fa.angle_deg - t).abs() < 0.05,
                    "{name} face {}: {}° vs {t}°",
                    fa.face,
                    fa.angle_deg
                );
                assert!(z.abs() <= 4.0, "{name} face {}: {z} σ", fa.face);
            }
            assert!(
                fa.rms_um < 1.5 * NOISE,
                "{name} face {}: rms {} µm",
                fa.face,
                fa.rms_um
            );
        }
        if facets {
            let chi2 = z.iter().map(|z| z * z).sum::<f64>() / z.len() as f64;
            let tail = z.iter().filter(|z| z.abs() > 3.0).count() as f64 / z.len() as f64;
            println!(
                "{name:16} mean z² {chi2:.3}, beyond 3σ {:.2} %",
                100.0 * tail
            );
            let tol = 0.15 + 4.0 * (2.0 / z.len() as f64).sqrt();
            assert!(
                (chi2 - 1.0).abs() < tol,
                "{name}: mean z² {chi2} over {} faces",
                z.len()
            );
            assert!(tail <= 0.015, "{name}: {tail} beyond 3σ");
        }
    }
    worst
}

#[test]
fn paper_gear_sidewall_angles_are_recovered() {
    let nominal = liga_gear(&GearParams::default()).unwrap();
    let s = scan(&paper_as_built(), &nominal, 2.0, 1);
    let opts = BTreeMap::new();
    let ctx = context(&nominal, &s, &opts, 0.0);
    let t = Instant::now();
    let section = SidewallAnalysis.analyze(&ctx).unwrap();
    println!("{} points: analysis {:?}", s.points.len(), t.elapsed());
    let m = measure_sidewalls(&ctx, &SidewallOptions::default()).unwrap();
    let truth = [
        ("inner hub", 0.4),
        ("outer hub", 0.3),
        ("web ring", 0.2),
        ("web arm", 0.3),
        ("keyway flat", 0.1),
        ("gear profile", 0.0),
        ("addendum circle", 0.0),
    ];
    let worst = check(&m, &truth);
    println!("worst feature error {worst:.5}°");
    // Expected face counts of the default gear (cad/src/gear.rs): 2 bore arcs, 5 hub arcs,
    // 5 ring arcs, 10 arm sides + 20 fillets, 2 flats, 62 tips, 62·(26 + 2) profile facets.
    let count = |n: &str| {
        m.features
            .iter()
            .find(|f| f.feature == n)
            .unwrap()
            .faces
            .len()
            + m.skipped.iter().filter(|x| x.feature == n).count()
    };
    assert_eq!(
        [
            count("inner hub"),
            count("outer hub"),
            count("web ring"),
            count("web arm"),
            count("keyway flat"),
            count("addendum circle"),
            count("gear profile")
        ],
        [2, 5, 5, 30, 2, 62, 62 * 28]
    );

    // The section: title, rows in Table 4 order, per-face rows only for small features.
    assert_eq!(section.title, SECTION_TITLE);
    let names: Vec<&str> = section.rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        &names[..7],
        [
            "inner hub sidewall angle",
            "outer hub sidewall angle",
            "web ring sidewall angle",
            "web arm sidewall angle",
            "keyway flat sidewall angle",
            // The others in model order.
            "gear profile sidewall angle",
            "addendum circle sidewall angle"
        ]
    );
    assert_eq!(names.len(), 7 + 2 + 5 + 5 + 2, "{names:?}");
    assert_eq!(names[7], "inner hub face 1 sidewall angle");
    assert!(section.row("keyway flat face 2 sidewall angle").is_some());
    assert!(section.row("web arm face 1 sidewall angle").is_none());
    assert!(section.row("gear profile face 1 sidewall angle").is_none());
    for r in &section.rows {
        assert_eq!(r.unit, "deg");
        assert_eq!(
            r.nominal,
            Some(0.0),
            "{}: nominal drafts of the nominal gear are 0",
            r.name
        );
        assert!((r.deviation.unwrap() - r.measured.unwrap()).abs() < 1e-12);
        assert!(r.uncertainty.unwrap() > 0.0);
    }
    let ih = section.row("inner hub sidewall angle").unwrap();
    assert!((ih.measured.unwrap() - 0.4).abs() < 0.05);
    assert!(
        section
            .notes
            .iter()
            .any(|n| n.starts_with("web arm: 30 faces")),
        "{:#?}",
        section.notes
    );
    for n in &section.notes {
        println!("note: {n}");
    }
    check_figure(&section);
}

fn check_figure(section: &ReportSection) {
    assert_eq!(section.figures.len(), 1);
    let svg = &section.figures[0].svg;
    assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
    assert!(!svg.contains("<script") && !svg.contains("href"));
    // One dot per face for the small features (2 + 5 + 5 + 30 + 2 + 62), a box for the
    // gear profile.
    assert_eq!(svg.matches("<circle").count(), 106);
    assert_eq!(
        svg.matches("<circle").count(),
        svg.matches("</circle>").count()
    );
}

#[test]
fn negative_drafts_keep_their_sign() {
    let nominal = liga_gear(&GearParams::default()).unwrap();
    let n = GearParams::default();
    let built = GearParams {
        thickness: 155.0,
        inner_hub_draft_deg: -0.2,
        web_arm_draft_deg: -0.2,
        outer_hub_draft_deg: 0.25,
        keyway_flat_draft_deg: -0.2,
        ..n
    };
    let s = scan(&built, &nominal, 2.0, 2);
    let opts = BTreeMap::new();
    let m = measure_sidewalls(
        &context(&nominal, &s, &opts, 0.0),
        &SidewallOptions::default(),
    )
    .unwrap();
    check(
        &m,
        &[
            ("inner hub", -0.2),
            ("web arm", -0.2),
            ("outer hub", 0.25),
            ("keyway flat", -0.2),
            ("web ring", 0.0),
        ],
    );
}

#[test]
fn nominal_scan_reads_zero_and_datums_follow_the_options() {
    let mut nominal = liga_gear(&GearParams::default()).unwrap();
    let s = scan(&GearParams::default(), &nominal, 2.0, 3);
    let opts = BTreeMap::new();
    let m = measure_sidewalls(
        &context(&nominal, &s, &opts, 0.0),
        &SidewallOptions::default(),
    )
    .unwrap();
    let zero: Vec<(&str, f64)> = m
        .features
        .iter()
        .map(|f| (f.feature.as_str(), 0.0))
        .collect();
    assert_eq!(zero.len(), 7);
    check(&m, &zero);
    assert!(
        m.axis.angle(&m.nominal_axis) < 1e-4,
        "axis off by {} rad",
        m.axis.angle(&m.nominal_axis)
    );

    // The surface uncertainty adds √2·u_s/h_face to every face (closed form).
    let m2 = measure_sidewalls(
        &context(&nominal, &s, &opts, 0.5),
        &SidewallOptions::default(),
    )
    .unwrap();
    for (f, f2) in m.features.iter().zip(&m2.features) {
        assert_eq!(f.mean_deg, f2.mean_deg);
        for fa in &f2.faces {
            let expect = (std::f64::consts::SQRT_2 * 0.5 / fa.height_um).to_degrees();
            assert!((fa.u_surface_deg - expect).abs() < 1e-12 * expect);
            assert!(
                fa.height_um > 100.0 && fa.height_um <= 150.0,
                "face {}: {:?}",
                fa.face,
                fa
            );
        }
        assert!(f2.uncertainty_deg > f.uncertainty_deg && f2.uncertainty_deg >= f2.u_surface_deg);
    }

    // Renamed datums: the default names fail, the options find them.
    for f in &mut nominal.features {
        if f.name == "top" {
            f.name = "upper".into();
        } else if f.name == "bottom" {
            f.name = "lower".into();
        }
    }
    let err = SidewallAnalysis
        .analyze(&context(&nominal, &s, &opts, 0.0))
        .unwrap_err();
    assert_eq!(err, AnalysisError::MissingFeature("top".into()));
    let mut named = BTreeMap::new();
    named.insert("top".to_owned(), "upper".to_owned());
    named.insert("bottom".to_owned(), "lower".to_owned());
    let sec = SidewallAnalysis
        .analyze(&context(&nominal, &s, &named, 0.0))
        .unwrap();
    assert_eq!(sec.rows.len(), 7 + 14);
    named.insert("bottom".to_owned(), "missing".to_owned());
    let err = SidewallAnalysis
        .analyze(&context(&nominal, &s, &named, 0.0))
        .unwrap_err();
    assert_eq!(err, AnalysisError::MissingFeature("missing".into()));
}

#[test]
fn options_and_bad_input() {
    let nominal = liga_gear(&GearParams::default()).unwrap();
    let s = scan(&GearParams::default(), &nominal, 3.0, 4);
    let mut opts = BTreeMap::new();
    // Faces with fewer points than min_points are skipped and counted in a note.
    opts.insert("min_points".to_owned(), "400".to_owned());
    let sec = SidewallAnalysis
        .analyze(&context(&nominal, &s, &opts, 0.0))
        .unwrap();
    assert!(
        sec.row("gear profile sidewall angle").is_none(),
        "facets have < 400 points at 3 µm spacing"
    );
    assert!(sec.row("inner hub sidewall angle").is_some());
    assert!(
        sec.notes
            .iter()
            .any(|n| n.contains("with fewer than 400 points")),
        "{:#?}",
        sec.notes
    );
    for (k, v) in [
        ("min_points", "many"),
        ("min_points", "3"),
        ("all", "perhaps"),
        ("edge_margin", "-1"),
        ("bottom", "top"),
    ] {
        let mut o = BTreeMap::new();
        o.insert(k.to_owned(), v.to_owned());
        let err = SidewallAnalysis
            .analyze(&context(&nominal, &s, &o, 0.0))
            .unwrap_err();
        assert!(
            matches!(err, AnalysisError::InvalidOption { .. }),
            "{k}={v}: {err:?}"
        );
    }
    // Inconsistent input is a typed error, not a panic.
    let short = Scan {
        points: s.points.clone(),
        corr: s.corr[..10].to_vec(),
        inliers: s.inliers.clone(),
    };
    let err = SidewallAnalysis
        .analyze(&context(&nominal, &short, &BTreeMap::new(), 0.0))
        .unwrap_err();
    assert!(matches!(err, AnalysisError::InvalidContext(_)));
    let err = SidewallAnalysis
        .analyze(&context(&nominal, &s, &BTreeMap::new(), f64::NAN))
        .unwrap_err();
    assert!(matches!(err, AnalysisError::InvalidContext(_)));
    // No points at all on the datums.
    let none = Scan {
        points: s.points.clone(),
        corr: vec![None; s.points.len()],
        inliers: s.inliers.clone(),
    };
    let err = SidewallAnalysis
        .analyze(&context(&nominal, &none, &BTreeMap::new(), 0.0))
        .unwrap_err();
    assert!(matches!(err, AnalysisError::TooFewPoints { .. }), "{err:?}");
}

/// ~1 M points, ~1800 faces: the budget is 0.5 s on 2 cores. Shared test machines are
/// noisy, so the assertion allows 4× that; the measured time is printed.
#[test]
fn a_million_point_scan_is_fast() {
    let nominal = liga_gear(&GearParams::default()).unwrap();
    let s = scan(&paper_as_built(), &nominal, 1.27, 5);
    let opts = BTreeMap::new();
    let ctx = context(&nominal, &s, &opts, 0.0);
    let t = Instant::now();
    let sec = SidewallAnalysis.analyze(&ctx).unwrap();
    let dt = t.elapsed();
    println!(
        "{} points, {} rows: {dt:?} on {} threads",
        s.points.len(),
        sec.rows.len(),
        rayon::current_num_threads()
    );
    assert!(s.points.len() > 900_000);
    assert!(dt.as_secs_f64() < 2.0, "{dt:?}");
}
