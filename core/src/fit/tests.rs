//! Unit tests of the element fits against closed-form synthetic elements.
use super::*;
use crate::error::CoreError;
use nalgebra::{Rotation3, Unit};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Standard normal deviate (Box–Muller).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

fn angle(a: &Vector3, b: &Vector3) -> f64 {
    a.cross(b).norm().atan2(a.dot(b).abs())
}

/// An oblique frame for the synthetic elements: axis `w`, completed by `(e1, e2)`.
fn frame() -> (Point3, Vector3, Vector3, Vector3) {
    let w = Vector3::new(0.3, -0.2, 0.93).normalize();
    let (e1, e2) = complete_basis(&w);
    (Point3::new(1200.0, -350.0, 80.0), w, e1, e2)
}

/// Points on a cone/cylinder about the frame's axis: radius `r0 + z·tan ψ` at height z,
/// azimuths from `arcs` (degrees), radial noise `sigma`.
fn axial_points(
    r0: f64,
    psi: f64,
    height: f64,
    arcs: &[(f64, f64)],
    n: usize,
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<Point3> {
    let (o, w, e1, e2) = frame();
    (0..n)
        .map(|i| {
            let (a0, a1) = arcs[i % arcs.len()];
            let a = rng.random_range(a0..a1).to_radians();
            let z = rng.random_range(0.0..height);
            let r = r0 + z * psi.tan();
            let radial = e1 * a.cos() + e2 * a.sin();
            // Noise along the surface normal.
            let normal = (radial * psi.cos() - w * psi.sin()).normalize();
            o + radial * r + w * z + normal * (sigma * gauss(rng))
        })
        .collect()
}

/// The gear bore: radius 100 µm, 161 µm tall, two ~150° arcs (the keyway and a clamp
/// hide the rest).
const BORE_ARCS: [(f64, f64); 2] = [(10.0, 160.0), (195.0, 345.0)];

#[test]
fn short_partial_arc_cylinder_exact_and_noisy() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (o, w, _, _) = frame();
    let exact = axial_points(100.0, 0.0, 161.0, &BORE_ARCS, 800, 0.0, &mut rng);
    let f = fit_cylinder(&exact).unwrap();
    // Exact data: only rounding (coordinates ~1e3, ε·1e3 ≈ 2e-13) remains.
    assert!((f.radius - 100.0).abs() < 1e-9, "radius {}", f.radius);
    assert!(angle(&f.direction, &w) < 1e-11);
    let foot = o + w * (f.point - o).dot(&w);
    assert!((f.point - foot).norm() < 1e-9);
    assert!(f.form_error < 1e-9);

    let noisy = axial_points(100.0, 0.0, 161.0, &BORE_ARCS, 2000, 0.2, &mut rng);
    let f = fit_cylinder(&noisy).unwrap();
    // 5 standard uncertainties (a 1-in-10⁶ event for a Gaussian estimate); the
    // uncertainty itself must be small for 2000 points of σ = 0.2 µm.
    assert!(f.radius_sigma < 0.05 && f.direction_sigma_rad < 1e-3, "{} {}", f.radius_sigma, f.direction_sigma_rad);
    assert!((f.radius - 100.0).abs() < 5.0 * f.radius_sigma, "radius {} ± {}", f.radius, f.radius_sigma);
    assert!(angle(&f.direction, &w) < 5.0 * f.direction_sigma_rad);
    // rms of the residuals ≈ σ (2000 samples: ±5 % at 3σ).
    assert!((f.rms - 0.2).abs() < 0.02, "rms {}", f.rms);
    assert_eq!(f.residuals.len(), 2000);
}

#[test]
fn long_cylinder() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (_, w, _, _) = frame();
    let pts = axial_points(20.0, 0.0, 900.0, &[(0.0, 360.0)], 600, 0.0, &mut rng);
    let f = fit_cylinder(&pts).unwrap();
    assert!((f.radius - 20.0).abs() < 1e-9 && angle(&f.direction, &w) < 1e-11);
    // Far from the origin (coordinates ~2e4: rounding ε·2e4 ≈ 5e-12 per coordinate),
    // exact data still converge, to ~1e-9.
    let far: Vec<Point3> = pts.iter().map(|p| p + Vector3::new(1e4, -2e4, 5e3)).collect();
    let f = fit_cylinder(&far).unwrap();
    assert!((f.radius - 20.0).abs() < 1e-8 && angle(&f.direction, &w) < 1e-10);
    let f = fit_cone(&far).unwrap();
    assert!(f.half_angle < 1e-9 && (f.radius_at_point - 20.0).abs() < 1e-8);
}

#[test]
fn nearly_cylindrical_cone_with_draft() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (o, w, _, _) = frame();
    let psi = 0.3f64.to_radians();
    let exact = axial_points(100.0, psi, 161.0, &[(0.0, 360.0)], 1000, 0.0, &mut rng);
    let f = fit_cone(&exact).unwrap();
    assert!((f.half_angle - psi).abs() < 1e-11, "half-angle {}", f.half_angle.to_degrees());
    assert!(f.direction.dot(&w) > 1.0 - 1e-15, "direction towards increasing radius");
    // Radius at the reported axis point, from the truth.
    let z = (f.point - o).dot(&w);
    assert!((f.radius_at_point - (100.0 + z * psi.tan())).abs() < 1e-9);
    assert!((f.distance_to_surface - f.radius_at_point * psi.cos()).abs() < 1e-12);
    assert!((f.apex_angle_deg() - 0.6).abs() < 1e-9);

    let noisy = axial_points(100.0, psi, 161.0, &[(0.0, 360.0)], 3000, 0.15, &mut rng);
    let f = fit_cone(&noisy).unwrap();
    assert!(f.half_angle_sigma < 1e-3);
    assert!((f.half_angle - psi).abs() < 5.0 * f.half_angle_sigma, "{} ± {}", f.half_angle, f.half_angle_sigma);
    assert!(angle(&f.direction, &w) < 5.0 * f.direction_sigma_rad);
}

#[test]
fn wide_partial_cone() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (_, w, _, _) = frame();
    let psi = 65f64.to_radians();
    let pts = axial_points(30.0, psi, 40.0, &[(20.0, 200.0)], 300, 0.0, &mut rng);
    let f = fit_cone(&pts).unwrap();
    assert!((f.half_angle - psi).abs() < 1e-10, "{}", f.half_angle.to_degrees());
    assert!(f.direction.dot(&w) > 1.0 - 1e-12);
}

#[test]
fn sphere_cap() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (o, w, e1, e2) = frame();
    let cap = |n: usize, sigma: f64, rng: &mut ChaCha8Rng| -> Vec<Point3> {
        (0..n)
            .map(|_| {
                // Polar angle ≤ 40° about w, radius 500.
                let th = rng.random_range(0.0..40f64.to_radians());
                let ph = rng.random_range(0.0..2.0 * PI);
                let d = w * th.cos() + (e1 * ph.cos() + e2 * ph.sin()) * th.sin();
                o + d * (500.0 + sigma * gauss(rng))
            })
            .collect()
    };
    let f = fit_sphere(&cap(400, 0.0, &mut rng)).unwrap();
    assert!((f.radius - 500.0).abs() < 1e-9 && (f.center - o).norm() < 1e-9);
    let f = fit_sphere(&cap(2000, 0.1, &mut rng)).unwrap();
    assert!((f.radius - 500.0).abs() < 5.0 * f.radius_sigma, "{} ± {}", f.radius, f.radius_sigma);
    let c = f.center - o;
    for k in 0..3 {
        assert!(c[k].abs() < 5.0 * f.center_sigma[k]);
    }
    // A 40° cap couples centre and radius strongly: σ_r ≫ σ/√n = 0.002.
    assert!(f.radius_sigma > 0.01 && f.radius_sigma < 1.0);
}

#[test]
fn plane_line_circle_closed_forms() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (o, w, e1, e2) = frame();
    let pts: Vec<Point3> =
        (0..200).map(|_| o + e1 * rng.random_range(-50.0..50.0) + e2 * rng.random_range(-20.0..20.0)).collect();
    let f = fit_plane(&pts).unwrap();
    assert!(angle(&f.normal, &w) < 1e-13 && f.flatness < 1e-10);
    let line: Vec<Point3> = (0..50).map(|i| o + e2 * (i as f64 * 3.0)).collect();
    let f = fit_line(&line).unwrap();
    assert!(angle(&f.direction, &e2) < 1e-13 && f.straightness < 1e-10);
    // A tilted circle of radius 7 about o, 3 points only (exact).
    let circ: Vec<Point3> = [0.3, 2.0, 4.1].iter().map(|a: &f64| o + (e1 * a.cos() + e2 * a.sin()) * 7.0).collect();
    let f = fit_circle(&circ).unwrap();
    assert!((f.radius - 7.0).abs() < 1e-10 && (f.center - o).norm() < 1e-10 && angle(&f.normal, &w) < 1e-12);
    // No residual degree of freedom: uncertainties reported as 0, not NaN.
    assert_eq!(f.radius_sigma, 0.0);
}

#[test]
fn noisy_plane_and_line_uncertainties() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (o, w, e1, e2) = frame();
    // Plane: residual σ = 0.5 over ±50 × ±20; offset σ = 0.5/√n exactly in expectation.
    let pts: Vec<Point3> = (0..1000)
        .map(|_| {
            o + e1 * rng.random_range(-50.0..50.0) + e2 * rng.random_range(-20.0..20.0) + w * (0.5 * gauss(&mut rng))
        })
        .collect();
    let f = fit_plane(&pts).unwrap();
    assert!((f.offset_sigma - 0.5 / (1000f64).sqrt()).abs() < 0.1 * f.offset_sigma);
    assert!(angle(&f.normal, &w) < 5.0 * f.normal_sigma_rad);
    assert!(((f.point - o).dot(&w)).abs() < 5.0 * f.offset_sigma);
    // Line: transverse noise 0.3 per axis.
    let pts: Vec<Point3> = (0..500)
        .map(|i| o + w * (i as f64 * 0.2) + e1 * (0.3 * gauss(&mut rng)) + e2 * (0.3 * gauss(&mut rng)))
        .collect();
    let f = fit_line(&pts).unwrap();
    assert!(angle(&f.direction, &w) < 5.0 * f.direction_sigma_rad && f.direction_sigma_rad < 1e-3);
}

#[test]
fn too_few_points_are_typed_errors() {
    let p = |i: usize| Point3::new(i as f64, (i * i) as f64, (i * i * i) as f64 * 0.1 + 1.0);
    let pts: Vec<Point3> = (0..6).map(p).collect();
    let need = |e: CoreError| match e {
        CoreError::TooFewPoints { need, got } => (need, got),
        e => panic!("unexpected {e:?}"),
    };
    assert_eq!(need(fit_plane(&pts[..2]).unwrap_err()), (3, 2));
    assert_eq!(need(fit_line(&pts[..1]).unwrap_err()), (2, 1));
    assert_eq!(need(fit_circle(&pts[..2]).unwrap_err()), (3, 2));
    assert_eq!(need(fit_sphere(&pts[..3]).unwrap_err()), (4, 3));
    assert_eq!(need(fit_cylinder(&pts[..4]).unwrap_err()), (5, 4));
    assert_eq!(need(fit_cone(&pts[..5]).unwrap_err()), (6, 5));
    assert_eq!(need(fit_sphere(&[]).unwrap_err()), (4, 0));
}

#[test]
fn degenerate_sets_are_typed_errors() {
    let collinear: Vec<Point3> = (0..10).map(|i| Point3::new(1.0 + i as f64, 2.0 + 2.0 * i as f64, 3.0)).collect();
    let coplanar: Vec<Point3> =
        (0..20).map(|i| Point3::new((i as f64 * 0.7).cos() * 5.0, (i as f64 * 0.7).sin() * 5.0, 2.0)).collect();
    let same = vec![Point3::new(4.0, 5.0, 6.0); 10];
    let deg = |r: Result<(), CoreError>| matches!(r, Err(CoreError::Degenerate(_)));
    assert!(deg(fit_plane(&collinear).map(|_| ())));
    assert!(deg(fit_circle(&collinear).map(|_| ())));
    assert!(deg(fit_cylinder(&collinear).map(|_| ())));
    assert!(deg(fit_sphere(&coplanar).map(|_| ())));
    assert!(deg(fit_cone(&coplanar).map(|_| ())));
    assert!(deg(fit_line(&same).map(|_| ())));
    assert!(deg(fit_plane(&same).map(|_| ())));
}

/// A flat patch has no finite best cylinder or cone (the radius runs off to infinity):
/// the fits must end with a typed error or a huge radius, never a panic or a small
/// bogus element.
#[test]
fn flat_patch_gives_no_small_cylinder() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let pts: Vec<Point3> = (0..200)
        .map(|_| Point3::new(rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0), 0.01 * gauss(&mut rng)))
        .collect();
    match fit_cylinder(&pts) {
        Ok(f) => assert!(f.radius > 1e4, "radius {}", f.radius),
        Err(e) => assert!(matches!(e, CoreError::NoConvergence(_) | CoreError::Degenerate(_)), "{e:?}"),
    }
}

#[test]
fn nan_input_names_the_point() {
    let mut pts: Vec<Point3> = (0..10).map(|i| Point3::new(i as f64, (i * i) as f64, (i % 3) as f64)).collect();
    pts[7].y = f64::NAN;
    let fits: [Result<(), CoreError>; 6] = [
        fit_plane(&pts).map(|_| ()),
        fit_line(&pts).map(|_| ()),
        fit_circle(&pts).map(|_| ()),
        fit_sphere(&pts).map(|_| ()),
        fit_cylinder(&pts).map(|_| ()),
        fit_cone(&pts).map(|_| ()),
    ];
    for r in fits {
        match r {
            Err(CoreError::InvalidInput(m)) => assert!(m.contains("point 7"), "{m}"),
            r => panic!("unexpected {r:?}"),
        }
    }
}

/// Monte-Carlo check of the reported standard uncertainties: over N = 200 independent
/// noisy draws, the sample standard deviation of the fitted radius must match the
/// mean reported `radius_sigma`. The sample std of N Gaussian values has relative
/// standard deviation ≈ 1/√(2(N−1)) = 5.0 % (chi distribution with 199 dof), so a
/// ±25 % band is 5 of those — a genuine mismatch of the covariance (a wrong dof, a
/// missing factor, a wrong Jacobian) moves the ratio by far more.
#[test]
fn monte_carlo_radius_sigma() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let draws = 200;
    let check = |name: &str, radii: &[f64], sigmas: &[f64]| {
        let n = radii.len() as f64;
        let mean = radii.iter().sum::<f64>() / n;
        let sd = (radii.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let reported = sigmas.iter().sum::<f64>() / n;
        let ratio = sd / reported;
        println!("{name}: sample std {sd:.4e}, mean reported σ {reported:.4e}, ratio {ratio:.3}");
        assert!((0.75..=1.25).contains(&ratio), "{name}: sample std {sd:.3e} vs reported {reported:.3e}");
    };
    let (mut r, mut s) = (Vec::new(), Vec::new());
    for _ in 0..draws {
        let f = fit_cylinder(&axial_points(100.0, 0.0, 161.0, &BORE_ARCS, 150, 0.3, &mut rng)).unwrap();
        r.push(f.radius);
        s.push(f.radius_sigma);
    }
    check("cylinder", &r, &s);
    let (mut r, mut s) = (Vec::new(), Vec::new());
    let (o, w, e1, e2) = frame();
    for _ in 0..draws {
        let pts: Vec<Point3> = (0..60)
            .map(|_| {
                let th = rng.random_range(0.0..70f64.to_radians());
                let ph = rng.random_range(0.0..2.0 * PI);
                o + (w * th.cos() + (e1 * ph.cos() + e2 * ph.sin()) * th.sin()) * (250.0 + 0.5 * gauss(&mut rng))
            })
            .collect();
        let f = fit_sphere(&pts).unwrap();
        r.push(f.radius);
        s.push(f.radius_sigma);
    }
    check("sphere", &r, &s);
}

#[test]
fn large_cloud_takes_the_subsampled_path() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (_, w, _, _) = frame();
    let pts = axial_points(100.0, 0.0, 161.0, &BORE_ARCS, 100_000, 0.2, &mut rng);
    let t = std::time::Instant::now();
    let f = fit_cylinder(&pts).unwrap();
    let dt = t.elapsed();
    assert!((f.radius - 100.0).abs() < 5.0 * f.radius_sigma && angle(&f.direction, &w) < 5.0 * f.direction_sigma_rad);
    let psi = 0.3f64.to_radians();
    let pts = axial_points(100.0, psi, 161.0, &[(0.0, 360.0)], 100_000, 0.2, &mut rng);
    let t2 = std::time::Instant::now();
    let c = fit_cone(&pts).unwrap();
    let dt2 = t2.elapsed();
    assert!((c.half_angle - psi).abs() < 5.0 * c.half_angle_sigma);
    println!("1e5 points: cylinder {dt:?}, cone {dt2:?}");
}

/// The seeded fits minimise the same sum of squares as the unseeded ones: from a
/// nominal-like start (radius 2 µm off, axis 1° tilted and 3 µm shifted, a nominal
/// cylinder for a drafted cone) they reach the unseeded minimum, with the same outputs.
/// Exact data first (truth to rounding), then noisy data (same minimum as the search).
///
/// Tolerances: two converged Levenberg–Marquardt runs from different starts agree to
/// their convergence tolerance (decrement ≤ 1e-12‖r‖ or the rounding floor): on these
/// 160°–300° arcs of radius 100 that is ≲ 1e-10 µm / 1e-11 rad; 1e-8 µm / 1e-9 rad leave
/// margin, 5 orders below the noise-limited uncertainties (~1e-3 µm, ~1e-5 rad), and a
/// different minimum would differ by far more.
#[test]
fn seeded_fits_reach_the_unseeded_minimum() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (o, w, e1, _) = frame();
    let tilt = 1f64.to_radians();
    let nominal_dir = (w * tilt.cos() + e1 * tilt.sin()).normalize();
    let nominal_point = o + e1 * 3.0;
    for sigma in [0.0, 0.2] {
        let cyl = axial_points(100.0, 0.0, 161.0, &BORE_ARCS, 3000, sigma, &mut rng);
        let start = CylinderStart { point: nominal_point, direction: -nominal_dir * 7.0, radius: 102.0 };
        let a = fit_cylinder_from(&cyl, &start).unwrap();
        let b = fit_cylinder(&cyl).unwrap();
        assert!((a.radius - b.radius).abs() < 1e-8, "radius {} vs {}", a.radius, b.radius);
        assert!(angle(&a.direction, &b.direction) < 1e-9);
        assert!((a.point - b.point).norm() < 1e-8);
        // Sigmas: relative for noisy data; exact data's σ̂ is rounding noise (< 1e-12).
        assert!((a.radius_sigma - b.radius_sigma).abs() <= 1e-6 * b.radius_sigma + 1e-12);
        assert_eq!(a.residuals.len(), cyl.len());
        assert!(a.residuals.iter().zip(&b.residuals).all(|(x, y)| (x - y).abs() < 1e-8));
        if sigma == 0.0 {
            assert!((a.radius - 100.0).abs() < 1e-9 && angle(&a.direction, &w) < 1e-11 && a.form_error < 1e-9);
        }
        // A 0.4° drafted wall (150° arc) from a nominal cylinder, and from a start whose
        // direction points the other way (negative half-angle).
        let psi = 0.4f64.to_radians();
        let cone = axial_points(100.0, psi, 161.0, &[(0.0, 150.0)], 3000, sigma, &mut rng);
        let b = fit_cone(&cone).unwrap();
        for start in [
            ConeStart { point: nominal_point, direction: nominal_dir, radius_at_point: 102.0, half_angle: 0.0 },
            ConeStart { point: nominal_point, direction: -nominal_dir, radius_at_point: 102.0, half_angle: -psi },
        ] {
            let a = fit_cone_from(&cone, &start).unwrap();
            assert!((a.half_angle - b.half_angle).abs() < 1e-9, "ψ {} vs {}", a.half_angle, b.half_angle);
            assert!(a.direction.dot(&b.direction) > 1.0 - 1e-15, "direction towards increasing radius");
            assert!((a.radius_at_point - b.radius_at_point).abs() < 1e-8);
            assert!((a.point - b.point).norm() < 1e-8);
            assert!((a.half_angle_sigma - b.half_angle_sigma).abs() <= 1e-6 * b.half_angle_sigma + 1e-12);
            if sigma == 0.0 {
                assert!((a.half_angle - psi).abs() < 1e-11 && a.direction.dot(&w) > 1.0 - 1e-15);
            }
        }
    }
}

/// Invalid starts of the seeded fits are typed errors, not panics or NaN fits.
#[test]
fn seeded_fits_reject_invalid_starts() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let pts = axial_points(100.0, 0.0, 161.0, &BORE_ARCS, 200, 0.0, &mut rng);
    let (o, w, _, _) = frame();
    let bad_cyl = [
        CylinderStart { point: o, direction: Vector3::zeros(), radius: 100.0 },
        CylinderStart { point: o, direction: w, radius: -1.0 },
        CylinderStart { point: o, direction: w, radius: f64::NAN },
        CylinderStart { point: Point3::new(f64::INFINITY, 0.0, 0.0), direction: w, radius: 100.0 },
    ];
    for s in bad_cyl {
        assert!(matches!(fit_cylinder_from(&pts, &s), Err(CoreError::InvalidInput(_))), "{s:?}");
    }
    let bad_cone = [
        ConeStart { point: o, direction: Vector3::zeros(), radius_at_point: 100.0, half_angle: 0.0 },
        ConeStart { point: o, direction: w, radius_at_point: 100.0, half_angle: 1.6 },
        ConeStart { point: o, direction: w, radius_at_point: f64::NAN, half_angle: 0.0 },
    ];
    for s in bad_cone {
        assert!(matches!(fit_cone_from(&pts, &s), Err(CoreError::InvalidInput(_))), "{s:?}");
    }
    let good = CylinderStart { point: o, direction: w, radius: 100.0 };
    assert!(matches!(fit_cylinder_from(&pts[..4], &good), Err(CoreError::TooFewPoints { need: 5, got: 4 })));
}

fn motion(ax: [f64; 3], ang: f64, t: [f64; 3]) -> (Rotation3<f64>, Vector3) {
    let axis = Unit::new_normalize(Vector3::new(ax[0], ax[1], ax[2]));
    (Rotation3::from_axis_angle(&axis, ang), Vector3::new(t[0], t[1], t[2]))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    /// Rigid motion of the data moves the fitted elements with it (the search grid is in
    /// the data's principal frame, so even the starting values are equivariant).
    #[test]
    fn fits_are_equivariant(
        ax in prop::array::uniform3(-1.0f64..1.0).prop_filter("axis", |a| a.iter().map(|x| x * x).sum::<f64>() > 0.01),
        ang in 0.0f64..std::f64::consts::TAU,
        t in prop::array::uniform3(-1000.0f64..1000.0),
        seed in 0u64..1000,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (rot, tr) = motion(ax, ang, t);
        let mv = |p: &Point3| rot * p + tr;
        let cyl = axial_points(100.0, 0.0, 161.0, &BORE_ARCS, 300, 0.3, &mut rng);
        let a = fit_cylinder(&cyl).unwrap();
        let b = fit_cylinder(&cyl.iter().map(mv).collect::<Vec<_>>()).unwrap();
        // Same minimum up to the convergence tolerance (relative 1e-11 of the residual
        // change) and coordinate rounding at |p| ~ 2e3: allow 1e-7 µm / 1e-9 rad.
        prop_assert!((mv(&a.point) - b.point).norm() < 1e-7);
        prop_assert!(angle(&(rot * a.direction), &b.direction) < 1e-9);
        prop_assert!((a.radius - b.radius).abs() < 1e-7);
        let cone = axial_points(60.0, 0.4, 80.0, &[(0.0, 250.0)], 300, 0.3, &mut rng);
        let a = fit_cone(&cone).unwrap();
        let b = fit_cone(&cone.iter().map(mv).collect::<Vec<_>>()).unwrap();
        prop_assert!((mv(&a.point) - b.point).norm() < 1e-7);
        prop_assert!((rot * a.direction).dot(&b.direction) > 1.0 - 1e-15);
        prop_assert!((a.half_angle - b.half_angle).abs() < 1e-9);
        let (o, w, e1, _) = frame();
        let sph: Vec<Point3> = (0..40)
            .map(|_| {
                let d = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng).abs()).normalize();
                o + (e1 * d.x + w.cross(&e1) * d.y + w * d.z) * (50.0 + 0.3 * gauss(&mut rng))
            })
            .collect();
        let a = fit_sphere(&sph).unwrap();
        let b = fit_sphere(&sph.iter().map(mv).collect::<Vec<_>>()).unwrap();
        prop_assert!((mv(&a.center) - b.center).norm() < 1e-6 * a.radius.max(1.0));
    }
}

/// Points on a cone/cylinder `ρ = r0 + z·tan ψ` about the +z axis through the origin
/// (the drafted wall of a LIGA hub in the part frame), a regular grid over azimuths
/// `[0, arc_deg]` and heights `[0, height]` (`na × nz` points), exact (no noise).
fn z_axis_grid(r0: f64, psi: f64, height: f64, arc_deg: f64, na: usize, nz: usize) -> Vec<Point3> {
    let mut pts = Vec::with_capacity(na * nz);
    for i in 0..na {
        let a = (arc_deg * i as f64 / (na - 1) as f64).to_radians();
        for j in 0..nz {
            let z = height * j as f64 / (nz - 1) as f64;
            let r = r0 + z * psi.tan();
            pts.push(Point3::new(r * a.cos(), r * a.sin(), z));
        }
    }
    pts
}

/// Exact data are the easiest case: every fit must converge on noise-free points of
/// partial arcs and caps, to the truth up to coordinate rounding. A zero residual is a
/// minimum, so a stall test that is not aware of the rounding floor must not reject it
/// (regression: a 57° arc of a 0.3° drafted hub wall ended with "stalled away from a
/// stationary point").
///
/// Tolerances: coordinates ≤ ~2e3 round to ε·2e3 ≈ 4e-13; over an arc as short as 30°
/// the radius and the half-angle are ill-conditioned (the sagitta of a 30° arc of
/// radius 150 is 5 µm: radius/centre error ≈ rounding × (r/sagitta)² ≈ 4e-13·900 ≈
/// 4e-10, worse for the half-angle of the cone which couples with the axis tilt), so
/// 1e-8 µm on sizes, 1e-9 rad on angles — still 4+ orders below any measurable
/// deviation and far from the 1e-3-level error a wrong or stalled fit leaves.
#[test]
fn exact_partial_arcs_converge() {
    let mut failures = Vec::new();
    // Worst cone errors: half-angle (rad), radius (µm), axis (rad).
    let mut worst = [0.0f64; 3];
    // Cones about +z (the reported case first: 57°, 0.3°, r 150, 161 µm high).
    for &psi_deg in &[0.3, 0.0, 5.0] {
        let psi = f64::to_radians(psi_deg);
        for &arc in &[57.0, 30.0, 45.0, 90.0, 120.0, 180.0] {
            for (tag, pts) in [
                ("grid", z_axis_grid(150.0, psi, 161.0, arc, 40, 12)),
                ("random", {
                    let mut rng = ChaCha8Rng::seed_from_u64((arc * 10.0 + psi_deg * 1000.0) as u64);
                    axial_points(150.0, psi, 161.0, &[(0.0, arc)], 500, 0.0, &mut rng)
                }),
            ] {
                let (axis, origin) = if tag == "grid" {
                    (Vector3::z(), Point3::origin())
                } else {
                    let (o, w, _, _) = frame();
                    (w, o)
                };
                match fit_cone(&pts) {
                    Ok(f) => {
                        let z = (f.point - origin).dot(&axis);
                        let r_true = 150.0 + z * psi.tan();
                        worst[0] = worst[0].max((f.half_angle - psi).abs());
                        worst[1] = worst[1].max((f.radius_at_point - r_true).abs());
                        worst[2] = worst[2].max(angle(&f.direction, &axis));
                        let ok = (f.half_angle - psi).abs() < 1e-9
                            && (f.radius_at_point - r_true).abs() < 1e-8
                            && angle(&f.direction, &axis) < 1e-9
                            && f.form_error < 1e-9;
                        if !ok {
                            failures.push(format!(
                                "cone {tag} arc {arc}° ψ {psi_deg}°: ψ err {:.2e}, r err {:.2e}, axis {:.2e}, form {:.2e}",
                                f.half_angle - psi,
                                f.radius_at_point - r_true,
                                angle(&f.direction, &axis),
                                f.form_error
                            ));
                        }
                    }
                    Err(e) => failures.push(format!("cone {tag} arc {arc}° ψ {psi_deg}°: {e}")),
                }
                if psi_deg == 0.0 {
                    match fit_cylinder(&pts) {
                        Ok(f) => {
                            if !((f.radius - 150.0).abs() < 1e-8 && angle(&f.direction, &axis) < 1e-9 && f.form_error < 1e-9) {
                                failures.push(format!(
                                    "cylinder {tag} arc {arc}°: r err {:.2e}, axis {:.2e}, form {:.2e}",
                                    f.radius - 150.0,
                                    angle(&f.direction, &axis),
                                    f.form_error
                                ));
                            }
                        }
                        Err(e) => failures.push(format!("cylinder {tag} arc {arc}°: {e}")),
                    }
                }
            }
        }
    }
    // Circle arcs (tilted plane) and sphere caps, exact.
    let (o, w, e1, e2) = frame();
    for &arc in &[30.0, 57.0, 90.0, 180.0] {
        let circ: Vec<Point3> = (0..60)
            .map(|i| {
                let a = f64::to_radians(arc * i as f64 / 59.0);
                o + (e1 * a.cos() + e2 * a.sin()) * 150.0
            })
            .collect();
        match fit_circle(&circ) {
            Ok(f) => {
                if !((f.radius - 150.0).abs() < 1e-8 && (f.center - o).norm() < 1e-8 && f.roundness < 1e-9) {
                    failures.push(format!(
                        "circle arc {arc}°: r err {:.2e}, centre {:.2e}, roundness {:.2e}",
                        f.radius - 150.0,
                        (f.center - o).norm(),
                        f.roundness
                    ));
                }
            }
            Err(e) => failures.push(format!("circle arc {arc}°: {e}")),
        }
    }
    for &cap_deg in &[10.0, 20.0, 40.0, 90.0] {
        let mut pts = Vec::new();
        for i in 1..=10 {
            let th = f64::to_radians(cap_deg * i as f64 / 10.0);
            for j in 0..24 {
                let ph = 2.0 * PI * j as f64 / 24.0;
                pts.push(o + (w * th.cos() + (e1 * ph.cos() + e2 * ph.sin()) * th.sin()) * 150.0);
            }
        }
        match fit_sphere(&pts) {
            Ok(f) => {
                if !((f.radius - 150.0).abs() < 1e-8 && (f.center - o).norm() < 1e-8 && f.form_error < 1e-9) {
                    failures.push(format!(
                        "sphere cap {cap_deg}°: r err {:.2e}, centre {:.2e}, form {:.2e}",
                        f.radius - 150.0,
                        (f.center - o).norm(),
                        f.form_error
                    ));
                }
            }
            Err(e) => failures.push(format!("sphere cap {cap_deg}°: {e}")),
        }
    }
    println!("exact cones: worst half-angle {:.1e} rad, radius {:.1e} µm, axis {:.1e} rad", worst[0], worst[1], worst[2]);
    assert!(failures.is_empty(), "{} exact fits failed:\n{}", failures.len(), failures.join("\n"));
}


/// A location problem `r_i = (a_i + x) − b_i` with `b_i ≈ a_i + x₀` to an ulp: its
/// residuals at `x₀` are rounding-level for operands of size `|a_i| ≈ 1e5`, while the
/// spread `scale()` of the "data" is 1 — the situation of a short arc of a large
/// radius (operands `ρ ≈ r` ≫ the spread of the points).
struct Offsets {
    a: Vec<f64>,
    b: Vec<f64>,
}

impl lsq::Problem<1> for Offsets {
    type State = f64;
    fn residuals(&self, x: &f64, out: &mut Vec<f64>) -> bool {
        out.clear();
        out.extend(self.a.iter().zip(&self.b).map(|(a, b)| (a + x) - b));
        true
    }
    fn linearise(&self, x: &f64, f: &mut impl FnMut(f64, &nalgebra::SVector<f64, 1>)) {
        for (a, b) in self.a.iter().zip(&self.b) {
            f((a + x) - b, &nalgebra::SVector::<f64, 1>::new(1.0));
        }
    }
    fn apply(&self, x: &f64, d: &nalgebra::SVector<f64, 1>) -> f64 {
        x + d[0]
    }
    fn scale(&self) -> f64 {
        1.0
    }
    fn magnitude(&self, _x: &f64) -> f64 {
        1e5
    }
    fn len(&self) -> usize {
        self.a.len()
    }
}

/// The solver accepts a residual at the rounding floor as a minimum even when the
/// computed gradient (rounding noise of operands ≫ `scale`) fails the decrement tests.
#[test]
fn rounding_level_residual_is_a_minimum() {
    for n in [2usize, 3, 10, 100, 1000] {
        let a: Vec<f64> = (0..n).map(|i| 1e5 * (1.0 + (i as f64 * 0.618_033_988_75).fract())).collect();
        let x0 = 0.1;
        // b_i = a_i + x0 dithered by ±ε·1e5 (1–2 ulps of a_i ∈ [1e5, 2e5)):
        // the residuals live on the ulp grid of the operands, no x makes them all zero,
        // and the minimum of the computed cost is x0 to about an ulp.
        let ulp = 1e5 * f64::EPSILON;
        let b: Vec<f64> = a.iter().enumerate().map(|(i, a)| a + x0 + [ulp, ulp, -ulp][i % 3]).collect();
        let sol = lsq::minimise(&Offsets { a, b }, 0.3, "offsets").unwrap_or_else(|e| panic!("n {n}: {e}"));
        // The computed cost is quantised to the ulp grid of the operands (≤ 2.9e-11 for
        // a_i < 2e5) and the dither shifts the exact minimum by ulp/3: x0 to 3 ulps.
        assert!((sol.state - x0).abs() < 3.0 * f64::EPSILON * 2e5, "n {n}: x {}", sol.state - x0);
        println!("n {n}: x − x0 {:.2e}, cost {:.2e}", sol.state - x0, sol.cost);
    }
}
