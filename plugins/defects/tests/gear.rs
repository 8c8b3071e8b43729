//! Surface defects on the nominal LIGA gear: a burr on the curved bore ("inner hub") and
//! a pit on the hub's top face.
mod common;

use common::{scan, Bump};
use mesometry_cad::{liga_gear, GearParams};
use mesometry_core::analysis::{AnalysisContext, FeatureAnalysis};
use mesometry_core::{Point3, Vector3};
use mesometry_plugin_defects::surface::{find_surface_defects, DefectOptions};
use mesometry_plugin_defects::DefectsAnalysis;
use nalgebra::Isometry3;
use std::collections::BTreeMap;
use std::f64::consts::PI;

#[test]
fn a_burr_in_the_bore_and_a_pit_on_the_top_are_found_on_their_features() {
    let model = liga_gear(&GearParams::default()).unwrap();
    let bumps = [
        // The bore (r = 100 µm) at +x, between the keyway flats (y = ±90): outward
        // normal −x; +3 µm is material standing into the bore.
        Bump {
            center: Point3::new(100.0, 0.0, 75.0),
            normal: -Vector3::x(),
            radius: 12.0,
            height: 3.0,
        },
        // The hub's top (z = 150) between bore and outer hub (r 100–150).
        Bump {
            center: Point3::new(-125.0, 0.0, 150.0),
            normal: Vector3::z(),
            radius: 9.0,
            height: -3.0,
        },
    ];
    let t = std::time::Instant::now();
    let s = scan(&model, 3.0, 0.1, &bumps, 21);
    println!(
        "{} points sampled and assigned in {:?}",
        s.points.len(),
        t.elapsed()
    );
    let inliers = vec![true; s.points.len()];
    let options = BTreeMap::new();
    let ctx = AnalysisContext {
        model: &model,
        points: &s.points,
        normals: None,
        correspondences: &s.correspondences,
        inliers: &inliers,
        scan_to_model: Isometry3::identity(),
        volume: None,
        options: &options,
        surface_uncertainty_um: 0.0,
    };
    let t = std::time::Instant::now();
    let section = DefectsAnalysis.analyze(&ctx).unwrap();
    println!("analysis {:?}", t.elapsed());
    for n in &section.notes {
        println!("{n}");
    }
    let row = |n: &str| {
        section
            .row(n)
            .unwrap_or_else(|| panic!("no row {n}"))
            .measured
            .unwrap()
    };
    assert_eq!(row("surface defect count"), 2.0);
    // Burr: area of the patch within 12 µm (3-D) of its centre on the r = 100 µm
    // cylinder, πr² to 0.4 % (the cylinder's curvature over the patch); at 3 µm spacing
    // the boundary quantisation bound is P·s/2 = 113 µm² (25 %), its standard value
    // P·s/(2√3) the reported uncertainty — within 2u.
    let burr = PI * 144.0;
    let a1 = section.row("defect 1 area").unwrap();
    assert!(
        (a1.measured.unwrap() - burr).abs() < 2.0 * a1.uncertainty.unwrap(),
        "{a1:?}"
    );
    // Peaks: height + the max of ~50–100 noise values, < 4σ (see surface_defects.rs).
    assert!((row("defect 1 peak deviation") - 3.0).abs() < 0.4);
    assert!((row("defect 2 peak deviation") + 3.0).abs() < 0.4);
    let a2 = section.row("defect 2 area").unwrap();
    println!(
        "burr area {a1:?} (truth {burr:.1}); pit area {a2:?} (truth {:.1})",
        PI * 81.0
    );
    assert!(
        (a2.measured.unwrap() - PI * 81.0).abs() < 2.0 * a2.uncertainty.unwrap(),
        "{a2:?}"
    );
    let n1 = section
        .notes
        .iter()
        .find(|n| n.starts_with("defect 1:"))
        .unwrap();
    assert!(
        n1.contains("protrusion") && n1.contains("on 'inner hub'"),
        "{n1}"
    );
    let n2 = section
        .notes
        .iter()
        .find(|n| n.starts_with("defect 2:"))
        .unwrap();
    assert!(n2.contains("pit") && n2.contains("on 'top'"), "{n2}");
    // Centroids: the moved samples' centre (3 µm off the nominal surface) within 2 µm,
    // under a sampling spacing (3 µm) — the R2 sample over a 12 µm patch is even to
    // about s/√n.
    let found = find_surface_defects(&ctx, &DefectOptions::default()).unwrap();
    let truth = [
        Point3::new(97.0, 0.0, 75.0),
        Point3::new(-125.0, 0.0, 147.0),
    ];
    for (d, t) in found.defects.iter().zip(truth) {
        assert!((d.centroid - t).norm() < 2.0, "{:?} vs {t:?}", d.centroid);
    }
}
