//! Synthetic scans for the defects tests: a nominal model sampled exactly, Gaussian
//! noise, injected defects, correspondences against the nominal model.
#![allow(dead_code)]
use mesometry_cad::{extrude, ExtrudeOptions, Profile, ProfileEdge, ProfileLoop, ProfileSegment};
use mesometry_core::deviation::point_deviations;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::Correspondence;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Plate 200 × 120 µm, 60 µm thick: features front wall (y = 0), right wall (x = 200),
/// back wall (y = 120), left wall (x = 0), top (z = 60), bottom (z = 0).
pub fn plate() -> Model {
    let e = |a: [f64; 2], b: [f64; 2], f: &str| {
        ProfileEdge::new(ProfileSegment::Line { from: a, to: b }, Some(f))
    };
    let profile = Profile {
        loops: vec![ProfileLoop {
            edges: vec![
                e([0.0, 0.0], [200.0, 0.0], "front wall"),
                e([200.0, 0.0], [200.0, 120.0], "right wall"),
                e([200.0, 120.0], [0.0, 120.0], "back wall"),
                e([0.0, 120.0], [0.0, 0.0], "left wall"),
            ],
        }],
    };
    extrude(
        &profile,
        &ExtrudeOptions {
            z_top: 60.0,
            name: "plate".into(),
            ..Default::default()
        },
    )
    .unwrap()
}

/// Standard normal deviate (Box–Muller).
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A defect to inject: every sample within `radius` of `center` (3-D distance, measured
/// on the nominal surface) whose nominal normal is within 18° of `normal` is moved by
/// `height` along its own normal.
#[derive(Debug, Clone, Copy)]
pub struct Bump {
    pub center: Point3,
    pub normal: Vector3,
    pub radius: f64,
    pub height: f64,
}

/// A synthetic scan of `model`: exact samples at `spacing`, bumps, isotropic noise `sigma`.
pub struct Scan {
    pub points: Vec<Point3>,
    pub correspondences: Vec<Option<Correspondence>>,
    /// Which bump moved each point, if any.
    pub bump_of: Vec<Option<usize>>,
}

pub fn scan(model: &Model, spacing: f64, sigma: f64, bumps: &[Bump], seed: u64) -> Scan {
    let cloud = sample_surface(
        model,
        &SampleOptions {
            spacing,
            face_ids: false,
        },
    )
    .unwrap();
    let normals = cloud.normals.clone().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut bump_of = vec![None; cloud.points.len()];
    let points: Vec<Point3> = cloud
        .points
        .iter()
        .zip(&normals)
        .enumerate()
        .map(|(i, (p, n))| {
            let mut q = *p;
            for (k, b) in bumps.iter().enumerate() {
                if n.dot(&b.normal) > 0.95 && (p - b.center).norm() < b.radius {
                    q += b.height * n;
                    bump_of[i] = Some(k);
                }
            }
            q + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * sigma
        })
        .collect();
    let index = ModelIndex::new(model).unwrap();
    let correspondences = point_deviations(&points, &index, 60.0);
    Scan {
        points,
        correspondences,
        bump_of,
    }
}
