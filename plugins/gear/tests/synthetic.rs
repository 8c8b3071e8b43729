//! The gear analysis on synthetic scans with known truth: the as-built gear is sampled
//! (exact surfaces), Gaussian noise is added along the surface normal, and correspondences
//! are computed against the NOMINAL gear — what the host gives an analysis.
use mesometry_cad::curve2d::Curve2d;
use mesometry_cad::gear::{gear_profile, liga_gear, FlankKind, GearParams};
use mesometry_cad::{calibration_ball, BallParams};
use mesometry_core::analysis::{AnalysisContext, AnalysisError, FeatureAnalysis, ReportSection};
use mesometry_core::deviation::point_deviations;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::Correspondence;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Point3};
use mesometry_plugin_gear::{rows, GearAnalysis, GearMeasurement, Side};
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};
use std::time::Instant;

struct Scan {
    nominal: Model,
    points: Vec<Point3>,
    corr: Vec<Option<Correspondence>>,
    inliers: Vec<bool>,
    face_ids: Vec<usize>,
}

/// Samples `built` at `spacing`, adds N(0, σ²) noise along the normal, and corresponds the
/// points to the nominal gear.
fn scan(built: &GearParams, spacing: f64, sigma: f64, seed: u64) -> Scan {
    let nominal = liga_gear(&GearParams::default()).unwrap();
    let model = liga_gear(built).unwrap();
    let cloud = sample_surface(
        &model,
        &SampleOptions {
            spacing,
            face_ids: true,
        },
    )
    .unwrap();
    let normals = cloud.normals.as_ref().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut gauss = || {
        // Box–Muller.
        let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
    };
    let points: Vec<Point3> = cloud
        .points
        .iter()
        .zip(normals)
        .map(|(p, n)| p + n * (sigma * gauss()))
        .collect();
    let index = ModelIndex::new(&nominal).unwrap();
    // Reach 30 µm: the largest as-built offset is the 11 µm thicker top.
    let corr = point_deviations(&points, &index, 30.0);
    let inliers = vec![true; points.len()];
    let face_ids = cloud.scalars[0]
        .values
        .iter()
        .map(|&v| v as usize)
        .collect();
    Scan {
        nominal,
        points,
        corr,
        inliers,
        face_ids,
    }
}

fn run(s: &Scan, u_s: f64) -> (GearMeasurement, ReportSection, f64) {
    let options = BTreeMap::new();
    let ctx = AnalysisContext {
        model: &s.nominal,
        points: &s.points,
        normals: None,
        correspondences: &s.corr,
        inliers: &s.inliers,
        scan_to_model: Isometry3::identity(),
        volume: None,
        options: &options,
        surface_uncertainty_um: u_s,
    };
    let t0 = Instant::now();
    let section = GearAnalysis.analyze(&ctx).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    (GearAnalysis.measure(&ctx).unwrap(), section, secs)
}

/// Tooth thickness (arc at the pitch circle) of tooth 0 of a gear's profile, from the
/// crossings of its flank polylines with the pitch circle (bisection) — independent of
/// the analysis.
fn profile_tooth_thickness(p: &GearParams) -> f64 {
    let rp = p.pitch_radius();
    let tau = TAU / p.teeth as f64;
    let prof = gear_profile(p).unwrap();
    let mut angles = Vec::new();
    for e in prof.loops[0]
        .edges
        .iter()
        .filter(|e| e.feature.as_deref() == Some("gear profile"))
    {
        let c = Curve2d::from_segment(&e.segment).unwrap();
        let [t0, t1] = c.parameter_range();
        let f = |t: f64| {
            let q = c.point(t);
            q[0].hypot(q[1]) - rp
        };
        if f(t0) * f(t1) > 0.0 {
            continue;
        }
        let (mut a, mut b) = (t0, t1);
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if f(a) * f(m) <= 0.0 {
                b = m;
            } else {
                a = m;
            }
        }
        let q = c.point(0.5 * (a + b));
        let ang = q[1].atan2(q[0]);
        if ang.abs() < tau / 2.0 {
            angles.push(ang);
        }
    }
    assert_eq!(angles.len(), 2);
    rp * (angles[0] - angles[1]).abs()
}

/// Radial runout of a gear whose only error is one tooth turned by `shift` µm of pitch
/// arc, for a ball that touches the nominal flanks on the pitch circle — exact for ideal
/// involute flanks. A point C at distance L along a base-circle tangent ("string") from its
/// tangent point lies at L − r_b·t from the involute of roll angle t on that string; for
/// the right flank of the tooth centred at τ (turned by δ_R) and the left flank of the
/// tooth centred at 0 (turned by δ_L), equal distances put C on the bisector at angle
/// (τ + δ_L + δ_R)/2 and require L − r_b·atan(L/r_b) = ρ + r_b·(ψ_b − τ/2 + (δ_L − δ_R)/2),
/// solved here by bisection; R_C = √(L² + r_b²).
fn exact_runout_of_one_shifted_tooth(p: &GearParams, shift: f64) -> f64 {
    let (rb, rp) = (p.base_radius(), p.pitch_radius());
    let alpha = p.pressure_angle_deg.to_radians();
    let tau = TAU / p.teeth as f64;
    let psi_b = p.pitch_tooth_thickness() / (2.0 * rp) + alpha.tan() - alpha;
    let l0 = rb * (tau / 2.0 - psi_b + alpha.tan()).tan();
    let rho = l0 - rb * alpha.tan(); // centre beyond the pitch-point contact along the string
    let f = |l: f64| l - rb * (l / rb).atan();
    let centre_radius = |dl: f64, dr: f64| {
        let target = rho + rb * (psi_b - tau / 2.0 + (dl - dr) / 2.0);
        let (mut a, mut b) = (0.0, 10.0 * l0);
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if f(m) < target {
                a = m;
            } else {
                b = m;
            }
        }
        (0.5 * (a + b)).hypot(rb)
    };
    let d = shift / rp;
    // Space before the tooth: its right flank turned away (δ_R = d): the ball sinks.
    // Space after it: its left flank turned in (δ_L = d): the ball rises.
    centre_radius(d, 0.0) - centre_radius(0.0, d)
}

fn measured(s: &ReportSection, name: &str) -> (f64, f64) {
    let r = s.row(name).unwrap_or_else(|| panic!("no row '{name}'"));
    (r.measured.unwrap(), r.uncertainty.unwrap_or(0.0))
}

/// The truth of every row and the test tolerance (µm): the brief's figures (0.2 µm for
/// radii, 0.3 µm for thickness and the pitch quantities).
fn check(section: &ReportSection, name: &str, truth: f64, tol: f64, coverage: bool) {
    let (m, u) = measured(section, name);
    let err = m - truth;
    eprintln!("{name:58} measured {m:12.5}  truth {truth:12.5}  error {err:+.5}  u {u:.5}  error/u {:+.2}", err / u);
    assert!(err.abs() < tol, "{name}: measured {m}, truth {truth}");
    if coverage {
        // With the surface uncertainty 0 on noise-only data the statistical σ alone must
        // cover the truth: |error| ≤ 3u (an unbiased estimator fails this 0.3 % of the time).
        assert!(
            err.abs() <= 3.0 * u,
            "{name}: error {err} exceeds 3u = {}",
            3.0 * u
        );
    }
}

#[test]
fn drafted_as_built_gear_with_a_shifted_tooth() {
    let nominal = GearParams::default();
    let shift = 3.0;
    let tooth = 7;
    let built = GearParams {
        bore_radius: 101.0,
        outer_hub_radius: 151.0,
        addendum_radius: nominal.addendum_radius - 2.5,
        thickness: 161.0,
        inner_hub_draft_deg: 0.4,
        outer_hub_draft_deg: 0.3,
        web_ring_draft_deg: 0.2,
        web_arm_draft_deg: 0.3,
        keyway_flat_draft_deg: 0.1,
        shifted_tooth: tooth,
        tooth_shift_um: shift,
        // Fine chords on the as-built tips and roots (sagitta 3e-4 µm instead of 0.02 µm),
        // so that their least-squares radius is the circle radius to 3e-4 µm.
        tip_facets: 8,
        root_facets: 8,
        // Smooth as-built flanks (B-splines within 1e-4 µm of the involute), as on a real
        // part: the tooth thickness truth is then the closed form π·m/2. (Facets drawn
        // between other roll angles than the nominal's would differ from them by a ripple
        // of up to the 0.005 µm facet sagitta that no scan can resolve.)
        flank: FlankKind::Spline,
        ..nominal
    };
    let s = scan(&built, 2.0, 0.2, 1);
    eprintln!("{} points", s.points.len());

    // The draft convention, checked on the as-built model's own (noise-free) samples: the
    // radius of a wall at height z is r(0) + s·z·tan(draft), s = −1 where the material
    // lies outside the wall (bore, web ring, keyway flats), +1 where it lies inside (outer
    // hub). Slope of r against z of the exact surface points, by least squares.
    let model = liga_gear(&built).unwrap();
    let clean = sample_surface(
        &model,
        &SampleOptions {
            spacing: 2.0,
            face_ids: true,
        },
    )
    .unwrap();
    for (feature, draft, sign) in [
        ("inner hub", built.inner_hub_draft_deg, -1.0),
        ("outer hub", built.outer_hub_draft_deg, 1.0),
        ("web ring", built.web_ring_draft_deg, -1.0),
    ] {
        let id = model.feature_id(feature).unwrap();
        let pts: Vec<(f64, f64)> = clean
            .points
            .iter()
            .zip(&clean.scalars[0].values)
            .filter(|(_, &f)| model.faces[f as usize].feature == Some(id))
            .map(|(p, _)| (p.z, p.x.hypot(p.y)))
            .collect();
        let n = pts.len() as f64;
        let (mz, mr) = (
            pts.iter().map(|p| p.0).sum::<f64>() / n,
            pts.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let slope = pts.iter().map(|p| (p.0 - mz) * (p.1 - mr)).sum::<f64>()
            / pts.iter().map(|p| (p.0 - mz).powi(2)).sum::<f64>();
        eprintln!(
            "{feature}: dr/dz = {slope:.6e}, s·tan(draft) = {:.6e}",
            sign * draft.to_radians().tan()
        );
        // Exact surfaces: only rounding; 1e-9 relative to a 5e-3 slope.
        assert!(
            (slope - sign * draft.to_radians().tan()).abs() < 1e-9,
            "{feature}"
        );
    }
    let _ = s.face_ids.len();

    let (m, section, secs) = run(&s, 0.0);
    eprintln!("analysis took {secs:.3} s");
    for n in &section.notes {
        eprintln!("note: {n}");
    }
    let mid = built.thickness / 2.0;
    let at_mid = |r0: f64, draft: f64, sign: f64| r0 + sign * mid * draft.to_radians().tan();
    // Radii at mid-height: 0.2 µm tolerance of the brief.
    check(
        &section,
        rows::INNER_HUB_RADIUS,
        at_mid(101.0, 0.4, -1.0),
        0.2,
        true,
    );
    check(
        &section,
        rows::OUTER_HUB_RADIUS,
        at_mid(151.0, 0.3, 1.0),
        0.2,
        true,
    );
    check(
        &section,
        rows::WEB_CIRCLE_RADIUS,
        at_mid(275.0, 0.2, -1.0),
        0.2,
        true,
    );
    check(
        &section,
        rows::ADDENDUM_CIRCLE_RADIUS,
        built.addendum_radius,
        0.2,
        true,
    );
    check(
        &section,
        rows::ADDENDUM_CIRCLE_RADIUS_DIAMETERS,
        built.addendum_radius,
        0.2,
        true,
    );
    check(
        &section,
        rows::ROOT_CIRCLE_RADIUS,
        built.root_radius,
        0.2,
        true,
    );
    check(
        &section,
        rows::KEYWAY_FLAT_DISTANCE,
        at_mid(90.0, 0.1, -1.0),
        0.2,
        true,
    );
    check(&section, rows::GEAR_THICKNESS, 161.0, 0.3, true);
    // Smooth flanks: the closed form π·m/2 (the drawn spline crossings agree within
    // 2·1e-4/cos 20° µm).
    assert!((profile_tooth_thickness(&built) - built.pitch_tooth_thickness()).abs() < 2.2e-4);
    check(
        &section,
        rows::TOOTH_THICKNESS,
        built.pitch_tooth_thickness(),
        0.2,
        true,
    );
    // Pitch: the shifted tooth changes the pitch into it by +shift and out of it by −shift.
    let (fpt, _) = measured(&section, rows::SINGLE_PITCH_DEVIATION);
    let truth_fpt = shift * fpt.signum();
    check(&section, rows::SINGLE_PITCH_DEVIATION, truth_fpt, 0.3, true);
    for side in Side::BOTH {
        let into = m.single_pitch[side.index()][tooth].unwrap();
        let out = m.single_pitch[side.index()][tooth + 1].unwrap();
        eprintln!(
            "{side:?}: f_pt into tooth {tooth} {:+.4} ± {:.4}, out of it {:+.4} ± {:.4}",
            into.value, into.sigma, out.value, out.sigma
        );
        assert!((into.value - shift).abs() < 3.0 * into.sigma && (into.value - shift).abs() < 0.3);
        assert!((out.value + shift).abs() < 3.0 * out.sigma && (out.value + shift).abs() < 0.3);
        // Every other pitch is nominal.
        for (k, v) in m.single_pitch[side.index()].iter().enumerate() {
            if k != tooth && k != tooth + 1 {
                let v = v.unwrap();
                assert!(v.value.abs() < 5.0 * v.sigma, "{side:?} tooth {k}: {v:?}");
            }
        }
    }
    assert_eq!(measured(&section, rows::WORST_PITCH_TOOTH).0, tooth as f64);
    // Fp: one tooth displaced by `shift`, all others in place → max − min = shift. Fp is
    // an extreme of 62 noisy positions: the min of the 61 undisplaced ones is biased low by
    // ≈ 2.5σ_pos, so the test allows that on top of 3u.
    let (fp, u_fp) = measured(&section, rows::CUMULATIVE_PITCH_DEVIATION);
    eprintln!("Fp {fp:.4} ± {u_fp:.4} (truth {shift})");
    assert!((fp - shift).abs() < 0.3 && (fp - shift).abs() < 3.0 * u_fp + 2.5 * u_fp / 2f64.sqrt());
    // Runout: the spaces either side of the tooth widen/narrow by `shift` of arc, so the
    // ball sinks in one and rises in the other; the exact positions for ideal involute
    // flanks (closed form, not the analysis's linearisation) give the truth.
    let alpha = nominal.pressure_angle_deg.to_radians();
    let fr = exact_runout_of_one_shifted_tooth(&nominal, shift);
    // The same closed form as mesometry-cad's helper (which the demo uses as its truth).
    assert!((fr - built.shifted_tooth_runout()).abs() < 1e-9);
    eprintln!(
        "exact Fr {fr:.5}, linearised at the pitch point shift/tan α = {:.5}",
        shift / alpha.tan()
    );
    check(&section, rows::RADIAL_RUNOUT, fr, 0.3, true);
    // Deviation of the thickness row against the "top" feature's nominal.
    let t = section.row(rows::GEAR_THICKNESS).unwrap();
    assert_eq!(t.nominal, Some(150.0));
    assert!(
        !section.figures.is_empty()
            && section.figures[0].svg.starts_with("<svg")
            && !section.figures[0].svg.contains("<script")
    );

    // With a surface uncertainty the rows carry it as derived in the crate docs.
    let (_, section_us, _) = run(&s, 0.5);
    let u = |sec: &ReportSection, n: &str| sec.row(n).unwrap().uncertainty.unwrap();
    let radius_u = u(&section_us, rows::INNER_HUB_RADIUS);
    assert!((radius_u.powi(2) - u(&section, rows::INNER_HUB_RADIUS).powi(2) - 0.25).abs() < 1e-9);
    let thick_u = u(&section_us, rows::GEAR_THICKNESS);
    assert!(
        (thick_u.powi(2) - u(&section, rows::GEAR_THICKNESS).powi(2) - 2.0 * 0.25).abs() < 1e-9
    );
    let tt_u = u(&section_us, rows::TOOTH_THICKNESS);
    assert!(
        (tt_u.powi(2)
            - u(&section, rows::TOOTH_THICKNESS).powi(2)
            - 2.0 * (0.5 / alpha.cos()).powi(2))
        .abs()
            < 1e-9
    );
    // Each of the pitch's two flanks has its own surface offset, moving it u_s/cos α
    // along the pitch circle.
    let fpt_u = u(&section_us, rows::SINGLE_PITCH_DEVIATION);
    assert!(
        (fpt_u.powi(2)
            - u(&section, rows::SINGLE_PITCH_DEVIATION).powi(2)
            - 2.0 * (0.5 / alpha.cos()).powi(2))
        .abs()
            < 1e-9
    );
}

#[test]
fn nominal_scan_gives_zero_deviations() {
    // Noise-free samples of the nominal gear: every estimator must return the nominal
    // geometry to rounding, except the two radii of chord-faceted circles: a tip or root
    // is a chord of sagitta s = 0.02 µm whose least-squares circle lies 2s/3 ≈ 0.013 µm
    // inside the drawn circle (tips) — bounded by s.
    let p = GearParams::default();
    let s = scan(&p, 2.0, 0.0, 2);
    let (m, section, secs) = run(&s, 0.0);
    eprintln!("analysis took {secs:.3} s");
    for r in &section.rows {
        eprintln!(
            "{:58} nominal {:?} measured {:?} deviation {:?} u {:?}",
            r.name, r.nominal, r.measured, r.deviation, r.uncertainty
        );
    }
    let dev = |n: &str| section.row(n).unwrap().deviation.unwrap();
    // Fits of exact surface points: 1e-6 µm covers rounding and the fits' convergence.
    for n in [
        rows::INNER_HUB_RADIUS,
        rows::OUTER_HUB_RADIUS,
        rows::WEB_CIRCLE_RADIUS,
        rows::KEYWAY_FLAT_DISTANCE,
        rows::GEAR_THICKNESS,
    ] {
        // Exact surface points: the fits return the drawn geometry to rounding and their
        // convergence tolerance, ≪ 1e-6 µm.
        assert!(dev(n).abs() < 1e-6, "{n}: {}", dev(n));
    }
    // The drawn tips and roots are chords. Tip: one chord at distance d = r_a·cos ψ_a
    // (sagitta s = r_a − d ≈ 0.025 µm); the analysis uses its central window |x| < w,
    // w = r_a·ψ_a/2, whose radii √(d² + x²) average d + w²/(6d); the ten-diameter tip
    // points are the window centroids, at d. Root: two chords per space, each of sagitta
    // s_r; the window spans from the shared vertex (on the circle) to the chord midpoints,
    // where the chord lies s_r·(1 − u²) inside (u ∈ [0, 1] from the midpoint): mean 2s_r/3.
    let psi_a = p.half_tooth_angle(p.addendum_radius);
    let d = p.addendum_radius * psi_a.cos();
    let w = 0.5 * p.addendum_radius * psi_a;
    let tip_fit = d + w * w / (6.0 * d) - p.addendum_radius;
    let tip_points = d - p.addendum_radius;
    let half_gap = PI / 62.0 - p.half_tooth_angle(p.root_radius);
    let s_r = p.root_radius * (1.0 - (half_gap / 2.0).cos());
    // 1e-3 µm: the discrete sampling's mean of x² differs from w²/3 by a few per cent of
    // the 0.002 µm window term; the fits are otherwise exact.
    for (n, expect) in [
        (rows::ADDENDUM_CIRCLE_RADIUS, tip_fit),
        (rows::ADDENDUM_CIRCLE_RADIUS_DIAMETERS, tip_points),
        (rows::ROOT_CIRCLE_RADIUS, -2.0 * s_r / 3.0),
    ] {
        eprintln!(
            "{n}: deviation {:+.6}, chord prediction {expect:+.6}",
            dev(n)
        );
        assert!(
            (dev(n) - expect).abs() < 1e-3,
            "{n}: {} vs {expect}",
            dev(n)
        );
    }
    // Tooth thickness against the faceted profile's own crossing (exact estimator), and
    // within the facets' 0.012 µm of π·m/2.
    let (tt, _) = measured(&section, rows::TOOTH_THICKNESS);
    assert!((tt - profile_tooth_thickness(&p)).abs() < 1e-6, "{tt}");
    assert!(dev(rows::TOOTH_THICKNESS).abs() < 0.012);
    for n in [
        rows::SINGLE_PITCH_DEVIATION,
        rows::CUMULATIVE_PITCH_DEVIATION,
        rows::RADIAL_RUNOUT,
    ] {
        assert!(dev(n).abs() < 1e-6, "{n}: {}", dev(n));
    }
    assert!(m.teeth.iter().all(|t| t.flanks.iter().all(Option::is_some)));
    // Tooth 0 is centred on +x in the default gear.
    assert!(
        m.teeth[0].centre_angle.abs() < 1e-9 && (m.teeth[1].centre_angle - TAU / 62.0).abs() < 1e-9
    );
}

#[test]
fn tooth_numbering_follows_the_cad_convention() {
    // A phase of 4° (> half the 5.8° pitch angle): tooth 0 is the one centred at 4° − τ.
    // Shift tooth 0 by −2 µm and find it.
    let p = GearParams {
        tooth_phase_deg: 4.0,
        ..Default::default()
    };
    let built = GearParams {
        shifted_tooth: 0,
        tooth_shift_um: -2.0,
        ..p
    };
    let nominal = liga_gear(&p).unwrap();
    let model = liga_gear(&built).unwrap();
    let cloud = sample_surface(
        &model,
        &SampleOptions {
            spacing: 3.0,
            face_ids: false,
        },
    )
    .unwrap();
    let index = ModelIndex::new(&nominal).unwrap();
    let corr = point_deviations(&cloud.points, &index, 30.0);
    let inliers = vec![true; corr.len()];
    let options = BTreeMap::new();
    let ctx = AnalysisContext {
        model: &nominal,
        points: &cloud.points,
        normals: None,
        correspondences: &corr,
        inliers: &inliers,
        scan_to_model: Isometry3::identity(),
        volume: None,
        options: &options,
        surface_uncertainty_um: 0.0,
    };
    let m = GearAnalysis.measure(&ctx).unwrap();
    assert!((m.teeth[0].centre_angle - p.tooth_centre_angle(0)).abs() < 1e-9);
    assert!((p.tooth_centre_angle(0) - (4f64.to_radians() - TAU / 62.0)).abs() < 1e-12);
    let w = m.worst_pitch.unwrap();
    assert_eq!(w.tooth, 0);
    // Noise-free: exact to rounding.
    assert!((w.fpt.value.abs() - 2.0).abs() < 1e-6, "{w:?}");
    assert!((m.single_pitch[0][0].unwrap().value + 2.0).abs() < 1e-6);
    assert!((m.single_pitch[0][1].unwrap().value - 2.0).abs() < 1e-6);
    let _ = PI;
}

#[test]
fn bad_input_is_a_typed_error() {
    let options = BTreeMap::new();
    let ball = calibration_ball(&BallParams::default()).unwrap();
    let ctx = |model: &'static Model| AnalysisContext {
        model,
        points: &[],
        normals: None,
        correspondences: &[],
        inliers: &[],
        scan_to_model: Isometry3::identity(),
        volume: None,
        options: Box::leak(Box::new(options.clone())),
        surface_uncertainty_um: 0.0,
    };
    let ball: &'static Model = Box::leak(Box::new(ball));
    assert!(matches!(
        GearAnalysis.analyze(&ctx(ball)),
        Err(AnalysisError::MissingFeature(_))
    ));
    let gear: &'static Model = Box::leak(Box::new(liga_gear(&GearParams::default()).unwrap()));
    assert!(matches!(
        GearAnalysis.analyze(&ctx(gear)),
        Err(AnalysisError::TooFewPoints { .. })
    ));
    // Inconsistent slices and a bad option.
    let pts = vec![Point3::origin(); 2];
    let mut c = ctx(gear);
    c.points = &pts;
    assert!(matches!(
        GearAnalysis.analyze(&c),
        Err(AnalysisError::InvalidContext(_))
    ));
    let mut bad = BTreeMap::new();
    bad.insert("pitch_band_um".to_string(), "-1".to_string());
    let mut c = ctx(gear);
    c.options = Box::leak(Box::new(bad));
    assert!(matches!(
        GearAnalysis.analyze(&c),
        Err(AnalysisError::InvalidOption { .. })
    ));
    assert_eq!(GearAnalysis.name(), "gear");
}

#[test]
fn odd_tooth_count_and_a_model_without_inner_hub() {
    // 61 teeth: the ten-diameter method has no opposite tip and adds the radii of tips k
    // and k + 30. Noise-free nominal samples: each tip point is the centroid of a few
    // samples on the drawn tip chord (distance d = r_a·cos ψ_a from the axis) within the
    // central window |x| < w, at radius √(d² + x̄²) ∈ [d, d + w²/(2d)] — the test's bound.
    let d0 = GearParams::default();
    let rp = d0.module * 61.0 / 2.0;
    let p = GearParams {
        teeth: 61,
        addendum_radius: rp + d0.module,
        root_radius: rp - 1.25 * d0.module,
        ..d0
    };
    let mut nominal = liga_gear(&p).unwrap();
    let model = nominal.clone();
    let cloud = sample_surface(
        &model,
        &SampleOptions {
            spacing: 3.0,
            face_ids: false,
        },
    )
    .unwrap();
    // Without an "inner hub" feature the centre line is the model's axis (a note says so).
    let hub = nominal.feature_id("inner hub").unwrap();
    nominal.features[hub.0 as usize].name = "bore".into();
    let index = ModelIndex::new(&nominal).unwrap();
    let corr = point_deviations(&cloud.points, &index, 30.0);
    let inliers = vec![true; corr.len()];
    let options = BTreeMap::new();
    let ctx = AnalysisContext {
        model: &nominal,
        points: &cloud.points,
        normals: None,
        correspondences: &corr,
        inliers: &inliers,
        scan_to_model: Isometry3::identity(),
        volume: None,
        options: &options,
        surface_uncertainty_um: 0.0,
    };
    let section = GearAnalysis.analyze(&ctx).unwrap();
    assert!(section.row(rows::INNER_HUB_RADIUS).is_none());
    assert!(section.notes.iter().any(|n| n.contains("model's axis")));
    let d = p.addendum_radius * p.half_tooth_angle(p.addendum_radius).cos();
    let (ten, _) = measured(&section, rows::ADDENDUM_CIRCLE_RADIUS_DIAMETERS);
    eprintln!("61 teeth: ten-diameter radius {ten:.6}, chord centroid distance {d:.6}");
    let w = 0.5 * p.addendum_radius * p.half_tooth_angle(p.addendum_radius);
    assert!(
        ten >= d - 1e-9 && ten <= d + w * w / (2.0 * d),
        "{ten} vs {d} (+{})",
        w * w / (2.0 * d)
    );
    // The rest is still exact: outer hub, thickness, pitch.
    assert!(
        section
            .row(rows::OUTER_HUB_RADIUS)
            .unwrap()
            .deviation
            .unwrap()
            .abs()
            < 1e-6
    );
    assert!(
        section
            .row(rows::GEAR_THICKNESS)
            .unwrap()
            .deviation
            .unwrap()
            .abs()
            < 1e-6
    );
    assert!(
        section
            .row(rows::CUMULATIVE_PITCH_DEVIATION)
            .unwrap()
            .measured
            .unwrap()
            .abs()
            < 1e-6
    );
}
