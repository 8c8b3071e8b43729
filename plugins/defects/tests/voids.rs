//! Interior voids: rows, model-frame position, face, and the volume uncertainty rule,
//! against voids of known size and place in synthetic masks.
mod common;

use common::{plate, scan};
use mesometry_core::analysis::{AnalysisContext, FeatureAnalysis, VolumeFindings};
use mesometry_core::volume::voids::{find_voids, Void, VoidReport};
use mesometry_core::volume::Mask;
use mesometry_core::{Point3, Vector3};
use mesometry_plugin_defects::voids::{locate_voids, void_volume_uncertainty};
use mesometry_plugin_defects::DefectsAnalysis;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::collections::BTreeMap;
use std::f64::consts::PI;

const VOXEL: [f64; 3] = [1.5, 1.5, 0.5];

/// A 40³ mask, part at voxels 2..38 on every axis, with a 4×4×4 void at i, j 10..14,
/// k 20..24 and a one-voxel void at (30, 30, 10).
fn mask() -> Mask {
    let mut m = Mask::empty([40, 40, 40], VOXEL);
    for k in 2..38 {
        for j in 2..38 {
            for i in 2..38 {
                let in_cube =
                    (10..14).contains(&i) && (10..14).contains(&j) && (20..24).contains(&k);
                m.set(i, j, k, !(in_cube || (i, j, k) == (30, 30, 10)));
            }
        }
    }
    m
}

#[test]
fn voids_are_reported_placed_in_the_model_frame_and_under_their_face() {
    let report = find_voids(&mask());
    assert_eq!(report.voids.len(), 2);
    // Scan frame centre of the cube void: voxel centres (i + ½)·s for i = 10..13 → 12·s.
    let c_scan = Point3::new(12.0 * 1.5, 12.0 * 1.5, 22.0 * 0.5);
    // Pose: 30° about z, placing the cube void 6 µm under the plate's top (z = 60).
    let target = Point3::new(100.0, 60.0, 54.0);
    let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI / 6.0);
    let pose = Isometry3::from_parts(Translation3::from(target.coords - rot * c_scan.coords), rot);

    let model = plate();
    let s = scan(&model, 2.0, 0.0, &[], 1);
    let inliers = vec![true; s.points.len()];
    let options = BTreeMap::new();
    let ctx = AnalysisContext {
        model: &model,
        points: &s.points,
        normals: None,
        correspondences: &s.correspondences,
        inliers: &inliers,
        scan_to_model: pose,
        volume: Some(VolumeFindings {
            voids: &report,
            voxel_um: VOXEL,
        }),
        options: &options,
        surface_uncertainty_um: 0.2,
    };
    let found = locate_voids(&ctx, 20);
    assert_eq!(found.len(), 2);
    let v = &found[0];
    assert!((v.centroid - target).norm() < 1e-9, "{:?}", v.centroid);
    assert_eq!(v.feature.as_deref(), Some("top"));
    // Nearest sample of the top face lies within a spacing of the point above the void.
    assert!((v.nearest_point_um.unwrap() - 6.0).abs() < 2.0);
    let b_scan = Point3::new(30.5 * 1.5, 30.5 * 1.5, 10.5 * 0.5);
    assert!((found[1].centroid - pose * b_scan).norm() < 1e-9);
    assert_eq!(found[1].feature.as_deref(), Some("top")); // 11.75 µm under it, 22 µm from the back wall

    let section = DefectsAnalysis.analyze(&ctx).unwrap();
    let row = |n: &str| {
        section
            .row(n)
            .unwrap_or_else(|| panic!("row {n}: {:#?}", section.rows))
    };
    let voxel = 1.5 * 1.5 * 0.5;
    assert_eq!(row("void count").measured, Some(2.0));
    // Porosity: 65 void voxels of 36³ (part + voids).
    let porosity = 100.0 * 65.0 / 36f64.powi(3);
    assert!((row("porosity").measured.unwrap() - porosity).abs() < 1e-12);
    assert_eq!(row("void 1 volume").measured, Some(64.0 * voxel));
    assert_eq!(row("void 2 volume").measured, Some(voxel));
    let d1 = (6.0 * 64.0 * voxel / PI).cbrt();
    assert!((row("largest void equivalent diameter").measured.unwrap() - d1).abs() < 1e-12);
    assert!((row("void 1 equivalent diameter").measured.unwrap() - d1).abs() < 1e-12);
    // Depth: from the void's top layer k = 23 to the exterior layer k = 38, 15 × 0.5 µm
    // (the bottom, k = 20 → 1, is 9.5 µm; the sides in x and y ≥ 9 × 1.5 µm).
    assert!((row("void 1 depth").measured.unwrap() - 7.5).abs() < 1e-12);
    // Uncertainties follow the documented rule, with the 0.2 µm surface uncertainty.
    let u1 = void_volume_uncertainty(64.0 * voxel, VOXEL, 0.2);
    assert!((row("void 1 volume").uncertainty.unwrap() - u1).abs() < 1e-12);
    assert!(
        (row("void 1 equivalent diameter").uncertainty.unwrap() - d1 * u1 / (3.0 * 64.0 * voxel))
            .abs()
            < 1e-12
    );
    let note = section
        .notes
        .iter()
        .find(|n| n.starts_with("void 1:"))
        .unwrap();
    assert!(
        note.contains("(100.0, 60.0, 54.0) µm (model frame)") && note.contains("under 'top'"),
        "{note}"
    );
    assert_eq!(row("surface defect count").measured, Some(0.0));
    let svg = &section.figures[0].svg;
    assert!(svg.starts_with("<svg") && svg.ends_with("</svg>") && !svg.contains("<script"));
    assert_eq!(svg.matches("<circle").count(), 2);
    assert!(svg.contains(">V1</text>") && svg.contains(">V2</text>"));
    assert!(section.figures[0].caption.contains("voids"));
}

#[test]
fn at_most_twenty_voids_are_listed_the_rest_summarised() {
    // A hand-made report of 25 cubic voids of 1..25 voxels (1 µm voxels), listed in
    // ascending order to check the ranking.
    let voids: Vec<Void> = (1..=25)
        .map(|n| Void {
            voxels: n,
            volume_um3: n as f64,
            equivalent_diameter_um: (6.0 * n as f64 / PI).cbrt(),
            centroid_um: [n as f64, 0.0, 0.0],
            bbox_um: [[0.0; 3], [1.0; 3]],
            depth_um: 3.0,
            wall_um: 2.0,
        })
        .collect();
    let report = VoidReport {
        voids,
        part_volume_um3: 1e4,
        porosity: 325.0 / 1e4,
    };
    let model = plate();
    let options = BTreeMap::new();
    let ctx = AnalysisContext {
        model: &model,
        points: &[],
        normals: None,
        correspondences: &[],
        inliers: &[],
        scan_to_model: Isometry3::translation(1.0, 2.0, 3.0),
        volume: Some(VolumeFindings {
            voids: &report,
            voxel_um: [1.0; 3],
        }),
        options: &options,
        surface_uncertainty_um: 0.0,
    };
    let section = DefectsAnalysis.analyze(&ctx).unwrap();
    assert_eq!(section.row("void count").unwrap().measured, Some(25.0));
    assert!((section.row("porosity").unwrap().measured.unwrap() - 3.25).abs() < 1e-12);
    assert_eq!(section.row("void 1 volume").unwrap().measured, Some(25.0));
    assert_eq!(section.row("void 20 volume").unwrap().measured, Some(6.0));
    assert!(section.row("void 21 volume").is_none());
    let rest = section
        .notes
        .iter()
        .find(|n| n.contains("smaller voids not listed"))
        .unwrap();
    assert!(
        rest.starts_with("5 smaller voids") && rest.contains("15.0 µm³"),
        "{rest}"
    ); // 1+…+5
       // Positions move with the pose; no scan points, so no face is named.
    let note = section
        .notes
        .iter()
        .find(|n| n.starts_with("void 1:"))
        .unwrap();
    assert!(
        note.contains("(26.0, 2.0, 3.0) µm") && !note.contains("under"),
        "{note}"
    );
    // No points, no surface defects, but the voids are drawn.
    assert_eq!(
        section.row("surface defect count").unwrap().measured,
        Some(0.0)
    );
    assert_eq!(section.figures[0].svg.matches("<circle").count(), 20);
}

/// Voxel centres inside a sphere of radius `r` (µm) centred at `c` on a grid of `s`.
fn voxelised_sphere(r: f64, c: [f64; 3], s: [f64; 3]) -> usize {
    let n = [0, 1, 2].map(|a| ((c[a] + r) / s[a]).ceil() as usize + 1);
    let mut count = 0;
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = [
                    (i as f64 + 0.5) * s[0],
                    (j as f64 + 0.5) * s[1],
                    (k as f64 + 0.5) * s[2],
                ];
                if (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f64>() <= r * r {
                    count += 1;
                }
            }
        }
    }
    count
}

#[test]
fn the_volume_uncertainty_covers_the_voxel_quantisation_of_spheres() {
    // Voxel-counted spheres of radius 2–8 voxels at 9 sub-voxel centre offsets, cubic
    // and anisotropic voxels: the counting error must lie within 2u of the exact volume.
    let mut worst: f64 = 0.0;
    for s in [[1.0, 1.0, 1.0], [1.5, 1.5, 0.5]] {
        for r_vox in [2.0, 3.5, 5.0, 8.0] {
            let r = r_vox * s[0];
            for q in 0..9 {
                let f = [
                    0.13 * q as f64 % 1.0,
                    0.37 * q as f64 % 1.0,
                    0.71 * q as f64 % 1.0,
                ];
                let c = [0, 1, 2].map(|a| r + 2.0 * s[a] + f[a] * s[a]);
                let v = voxelised_sphere(r, c, s) as f64 * s[0] * s[1] * s[2];
                let exact = 4.0 / 3.0 * PI * r.powi(3);
                let u = void_volume_uncertainty(v, s, 0.0);
                worst = worst.max((v - exact).abs() / u);
                assert!(
                    (v - exact).abs() < 2.0 * u,
                    "r {r} s {s:?}: {v} vs {exact}, u {u}"
                );
            }
        }
    }
    println!("worst |V − V_exact| / u = {worst:.3}");
    // The rule is an uncertainty of the boundary's position, not only of the counting;
    // it must not be vacuous either: the counting error reaches a sizeable part of it.
    assert!(worst > 0.1, "{worst}");

    // The same through find_voids: a spherical void of radius 5 voxels.
    let mut m = Mask::empty([20, 20, 20], [1.0; 3]);
    let c = [10.3, 9.8, 10.1];
    for k in 1..19 {
        for j in 1..19 {
            for i in 1..19 {
                let p = [i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5];
                let inside = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f64>() <= 25.0;
                m.set(i, j, k, !inside);
            }
        }
    }
    let r = find_voids(&m);
    assert_eq!(r.voids.len(), 1);
    assert_eq!(r.voids[0].voxels, voxelised_sphere(5.0, c, [1.0; 3]));
    let u = void_volume_uncertainty(r.voids[0].volume_um3, [1.0; 3], 0.0);
    assert!((r.voids[0].volume_um3 - 4.0 / 3.0 * PI * 125.0).abs() < 2.0 * u);
}
