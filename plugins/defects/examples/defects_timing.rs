//! Timing of the defects analysis on 10⁶ points (a 1000 × 1000 µm plate sampled on a
//! jittered 1 µm grid, noise 0.1 µm): a typical scan with 26 defects, and a stress case
//! where a quarter of the points are defective, in 5041 squares of 7 × 7 µm.
//!
//! `cargo run --release -p mesometry-plugin-defects --example defects_timing`
use mesometry_core::analysis::{AnalysisContext, FeatureAnalysis};
use mesometry_core::register::Correspondence;
use mesometry_core::{Face, Feature, FeatureId, Model, Plane, Point3, TriMesh, Trim, Vector3};
use mesometry_plugin_defects::surface::{find_surface_defects, DefectOptions};
use mesometry_plugin_defects::DefectsAnalysis;
use nalgebra::Isometry3;
use std::collections::BTreeMap;
use std::time::Instant;

fn main() {
    let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
    let model = Model {
        name: "plate".into(),
        units: Default::default(),
        faces: vec![Face::new(
            plane,
            false,
            Trim::Rect {
                u: [0.0, 1000.0],
                v: [0.0, 1000.0],
            },
            Some(FeatureId(0)),
        )],
        features: vec![Feature::new("top", None)],
        mesh: TriMesh::default(),
        chordal_tolerance: 0.0,
        analyses: vec![],
    };
    let mut s = 0x1234_5678_9abc_def0u64;
    let mut u = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    for (case, stress) in [
        ("typical (26 defects)", false),
        ("stress (25 % defective, 5041 regions)", true),
    ] {
        let mut points = Vec::with_capacity(1_000_000);
        let mut corr = Vec::with_capacity(1_000_000);
        for j in 0..1000 {
            for i in 0..1000 {
                let (x, y) = (i as f64 + 0.3 + 0.4 * u(), j as f64 + 0.3 + 0.4 * u());
                let noise = 0.1 * ((u() + u() + u() + u() - 2.0) * 3f64.sqrt());
                let bump = if stress {
                    if (x / 7.0).floor() as i64 % 2 == 0 && (y / 7.0).floor() as i64 % 2 == 0 {
                        3.0
                    } else {
                        0.0
                    }
                } else if (0..26).any(|k| {
                    let (cx, cy) = (
                        100.0 + 160.0 * (k % 5) as f64,
                        100.0 + 160.0 * (k / 5) as f64,
                    );
                    (x - cx).hypot(y - cy) < 4.0 + k as f64
                }) {
                    3.0
                } else {
                    0.0
                };
                let d = bump + noise;
                points.push(Point3::new(x, y, d));
                corr.push(Some(Correspondence {
                    face: 0,
                    foot_point: Point3::new(x, y, 0.0),
                    normal: Vector3::z(),
                    signed_distance: d,
                    uv: [x, y],
                    on_boundary: false,
                }));
            }
        }
        let inliers = vec![true; points.len()];
        let options = BTreeMap::new();
        let ctx = AnalysisContext {
            model: &model,
            points: &points,
            normals: None,
            correspondences: &corr,
            inliers: &inliers,
            scan_to_model: Isometry3::identity(),
            volume: None,
            options: &options,
            surface_uncertainty_um: 0.0,
        };
        let foot: Vec<Point3> = corr.iter().map(|c| c.unwrap().foot_point).collect();
        let t = Instant::now();
        let g = mesometry_plugin_defects::grid::Grid::new(&foot, 5.0).unwrap();
        let t_grid = t.elapsed();
        let t = Instant::now();
        let nn = mesometry_plugin_defects::grid::median_spacing(&foot, 4096).unwrap();
        let t_nn = t.elapsed();
        let d: Vec<f64> = corr.iter().map(|c| c.unwrap().signed_distance).collect();
        let t = Instant::now();
        let sig = mesometry_plugin_defects::surface::robust_sigma(&d).unwrap();
        println!(
            "  parts: grid of 10⁶ {:.0} ms ({} points), median spacing {:.0} ms ({nn:.3}), robust σ {:.0} ms ({sig:.3})",
            t_grid.as_secs_f64() * 1e3,
            g.len(),
            t_nn.as_secs_f64() * 1e3,
            t.elapsed().as_secs_f64() * 1e3
        );
        for _ in 0..2 {
            let t = Instant::now();
            let found = find_surface_defects(&ctx, &DefectOptions::default()).unwrap();
            let t_find = t.elapsed();
            let t = Instant::now();
            let section = DefectsAnalysis.analyze(&ctx).unwrap();
            let t_all = t.elapsed();
            println!(
                "{case}: {} points, {} defective, {} regions; find_surface_defects {:.0} ms, whole analysis {:.0} ms, svg {} kB",
                points.len(),
                found.defective_points,
                found.defects.len(),
                t_find.as_secs_f64() * 1e3,
                t_all.as_secs_f64() * 1e3,
                section.figures[0].svg.len() / 1000
            );
        }
    }
}
