//! Surface defects on synthetic scans with injected bumps and pits of known size.
mod common;

use common::{plate, scan, Bump};
use mesometry_core::analysis::{AnalysisContext, FeatureAnalysis};
use mesometry_core::register::Correspondence;
use mesometry_core::{Face, Feature, FeatureId, Model, Plane, Point3, TriMesh, Trim, Vector3};
use mesometry_plugin_defects::surface::{
    find_surface_defects, DefectOptions, DefectSign, ToleranceSource,
};
use mesometry_plugin_defects::DefectsAnalysis;
use nalgebra::Isometry3;
use std::collections::BTreeMap;
use std::f64::consts::PI;

fn ctx<'a>(
    model: &'a Model,
    points: &'a [Point3],
    corr: &'a [Option<Correspondence>],
    inliers: &'a [bool],
    options: &'a BTreeMap<String, String>,
) -> AnalysisContext<'a> {
    AnalysisContext {
        model,
        points,
        normals: None,
        correspondences: corr,
        inliers,
        scan_to_model: Isometry3::identity(),
        volume: None,
        options,
        surface_uncertainty_um: 0.0,
    }
}

const SIGMA: f64 = 0.1;

/// The plate with a plateau of +5 µm, radius 15 µm, on the top face and a pit of −4 µm,
/// radius 10 µm, on the front wall.
fn bumps() -> [Bump; 2] {
    [
        Bump {
            center: Point3::new(80.0, 60.0, 60.0),
            normal: Vector3::z(),
            radius: 15.0,
            height: 5.0,
        },
        Bump {
            center: Point3::new(140.0, 0.0, 30.0),
            normal: -Vector3::y(),
            radius: 10.0,
            height: -4.0,
        },
    ]
}

#[test]
fn injected_plateau_and_pit_are_found_with_their_size_height_place_and_feature() {
    let model = plate();
    let b = bumps();
    let s = scan(&model, 2.0, SIGMA, &b, 11);
    // A robust registration rejects the defects' points: mark them outliers; they must
    // still be found.
    let inliers: Vec<bool> = s.bump_of.iter().map(Option::is_none).collect();
    let opts = BTreeMap::new();
    let c = ctx(&model, &s.points, &s.correspondences, &inliers, &opts);
    let found = find_surface_defects(&c, &DefectOptions::default()).unwrap();
    // Noise σ 0.1 → 3σ̂ ≈ 0.3 µm, below the 1 µm floor.
    assert_eq!(found.tolerance_source, ToleranceSource::Floor);
    assert!(
        (found.robust_sigma_um.unwrap() - SIGMA).abs() < 0.01,
        "{:?}",
        found.robust_sigma_um
    );
    assert_eq!(
        found.defects.len(),
        2,
        "{:#?}",
        found
            .defects
            .iter()
            .map(|d| (d.sign, d.points.len()))
            .collect::<Vec<_>>()
    );

    let truth = [
        (DefectSign::Protrusion, "top", Point3::new(80.0, 60.0, 65.0)),
        (DefectSign::Pit, "front wall", Point3::new(140.0, 4.0, 30.0)),
    ];
    for (k, (d, (sign, feature, centre))) in found.defects.iter().zip(truth).enumerate() {
        let bump = &b[k];
        let n = d.points.len();
        println!(
            "defect {}: {:?} n={n} area {:.1} ± {:.1} (truth {:.1}) peak {:.3} mean {:.4} centroid {:?} on {}",
            k + 1,
            d.sign,
            d.area_um2,
            d.area_uncertainty_um2,
            PI * bump.radius * bump.radius,
            d.peak_um,
            d.mean_um,
            d.centroid,
            d.feature()
        );
        assert_eq!(d.sign, sign);
        assert_eq!(d.feature(), feature);
        assert_eq!(d.features.len(), 1, "{:?}", d.features);
        // Every moved point is in the region and nothing else: the step (4–5 µm) is 40σ
        // beyond the 1 µm tolerance and clean points are 10σ inside it.
        let moved: Vec<usize> = (0..s.points.len())
            .filter(|&i| s.bump_of[i] == Some(k))
            .collect();
        assert_eq!(d.points, moved);
        // Area: truth πr². The region's edge is quantised to the point spacing s = 2 µm:
        // at worst a band perimeter × s/2 (2π·15·1 = 94 µm², 13 % for the plateau; 20 %
        // for the pit), in standard terms u(A) = P·s/(2√3) which the analysis reports;
        // the R2 sampling's discrepancy keeps the actual error far below that bound. The
        // test asks for 2u (≈ 15 % of the plateau's area).
        let area = PI * bump.radius * bump.radius;
        assert!(
            (d.area_um2 - area).abs() < 2.0 * d.area_uncertainty_um2,
            "area {} vs {area}",
            d.area_um2
        );
        assert!((d.area_uncertainty_um2 / area) < 0.12);
        // Peak: height + the largest of n noise values along the normal; the maximum of
        // n ≈ 80–180 standard normals exceeds 4σ with probability < n·3.2e-5 < 0.6 %,
        // so |peak − h| < 4σ = 0.4 µm (the brief's 0.3 µm is 3σ, which the max of
        // 180 points exceeds one time in five).
        assert!(
            (d.peak_um - bump.height).abs() < 4.0 * SIGMA,
            "peak {}",
            d.peak_um
        );
        assert!(
            d.peak_um.abs() > bump.height.abs(),
            "the peak is the largest deviation"
        );
        // Mean: h ± σ/√n (≤ 0.011); 5 standard errors.
        assert!(
            (d.mean_um - bump.height).abs() < 5.0 * SIGMA / (n as f64).sqrt(),
            "mean {}",
            d.mean_um
        );
        // Centroid: the centre of the moved samples (the R2 sampling is even to well
        // under a spacing over the disc) plus noise σ/√n: 2 µm is a full spacing.
        assert!(
            (d.centroid - centre).norm() < 2.0,
            "centroid {:?} vs {centre:?}",
            d.centroid
        );
    }
}

#[test]
fn a_clean_scan_has_no_defects_at_the_default_tolerance() {
    let model = plate();
    for (sigma, source) in [(0.1, ToleranceSource::Floor), (0.5, ToleranceSource::Noise)] {
        let s = scan(&model, 2.0, sigma, &[], 5);
        let inliers = vec![true; s.points.len()];
        let opts = BTreeMap::new();
        let c = ctx(&model, &s.points, &s.correspondences, &inliers, &opts);
        let found = find_surface_defects(&c, &DefectOptions::default()).unwrap();
        assert_eq!(found.tolerance_source, source);
        // 1.4826·MAD estimates σ with a relative standard error ≈ 1.17/√n (n ≈ 21 000
        // points inside their faces: 0.8 %); 5 %.
        let sig = found.robust_sigma_um.unwrap();
        assert!((sig - sigma).abs() < 0.05 * sigma, "σ̂ {sig} vs {sigma}");
        assert!(
            found.defects.is_empty(),
            "{:?}",
            found
                .defects
                .iter()
                .map(|d| d.points.len())
                .collect::<Vec<_>>()
        );
        if source == ToleranceSource::Noise {
            // 3σ̂ leaves ~0.27 % of the points beyond it: isolated single points.
            assert!((found.tolerance_um - 3.0 * sig).abs() < 1e-12);
            assert!(
                found.defective_points > 0 && found.defective_points < 200,
                "{}",
                found.defective_points
            );
            assert!(found.ignored_regions.0 + found.ignored_regions.1 > 0);
        }
        // The linking radius is 2.5 × the mean spacing 1/√ρ: sample_surface puts one point
        // per 4 µm², so s = 2 µm (kernel estimate, 2 %); the R2 sampling's nearest
        // neighbours are closer, ≈ 1.3 µm, less with 0.5 µm of lateral noise (≈ 1.15 µm).
        let sp = found.spacing_um.unwrap();
        assert!((sp - 2.0).abs() < 0.04, "spacing {sp}");
        let nn = found.nearest_neighbour_um.unwrap();
        assert!(nn > 1.0 && nn < 1.5, "nearest neighbour {nn}");
        println!("σ {sigma}: σ̂ {sig:.4}, spacing {sp:.4}, nearest neighbour {nn:.4}, {} defective points", found.defective_points);
        assert!((found.link_um.unwrap() - 2.5 * sp).abs() < 1e-12);
    }
}

#[test]
fn the_area_per_point_is_the_sampling_density() {
    // sample_surface puts one point per spacing² of area: at 2 µm, 4 µm² per point. A
    // defect covering the whole top face (given tolerance below the +3 µm lift) must
    // measure the face's area, 24 000 µm², up to the ±½-weight ambiguity (1.3 %).
    let model = plate();
    let top = Bump {
        center: Point3::new(100.0, 60.0, 60.0),
        normal: Vector3::z(),
        radius: 1e3,
        height: 3.0,
    };
    let s = scan(&model, 2.0, 0.05, &[top], 3);
    let inliers = vec![true; s.points.len()];
    let opts = BTreeMap::new();
    let c = ctx(&model, &s.points, &s.correspondences, &inliers, &opts);
    let found = find_surface_defects(
        &c,
        &DefectOptions {
            tolerance_um: Some(1.5),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(found.defects.len(), 1);
    let d = &found.defects[0];
    println!(
        "area per point {} µm², area {} µm² (points {})",
        d.area_per_point_um2,
        d.area_um2,
        d.points.len()
    );
    assert!(
        (d.area_per_point_um2 - 4.0).abs() < 0.02 * 4.0,
        "{}",
        d.area_per_point_um2
    );
    // A few top points beyond the edge are on_boundary (noise) and left out: the count
    // is the face's samples; area within 2 %.
    assert!(
        (d.area_um2 - 24_000.0).abs() < 0.02 * 24_000.0,
        "{}",
        d.area_um2
    );
}

/// A one-face plate of `n × n` lattice points (pitch 1 µm) with correspondences made
/// directly (deviation = z).
fn lattice(
    n: usize,
    z: impl Fn(f64, f64) -> f64,
) -> (Model, Vec<Point3>, Vec<Option<Correspondence>>) {
    let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
    let size = n as f64;
    let model = Model {
        name: "plate".into(),
        units: Default::default(),
        faces: vec![Face::new(
            plane,
            false,
            Trim::Rect {
                u: [0.0, size],
                v: [0.0, size],
            },
            Some(FeatureId(0)),
        )],
        features: vec![Feature::new("top <face>", None)],
        mesh: TriMesh::default(),
        chordal_tolerance: 0.0,
        analyses: vec![],
    };
    let mut points = Vec::with_capacity(n * n);
    let mut corr = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
            let d = z(x, y);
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
    (model, points, corr)
}

#[test]
fn touching_protrusion_and_pit_stay_apart_small_regions_and_particles_are_left_out() {
    // A 20 × 10 µm block: left half +2 µm, right half −2 µm (touching); a 3 × 3 speck of
    // +2 µm (9 points < min_points 10); a "particle" of 100 µm (beyond max_distance).
    let (model, points, corr) = lattice(100, |x, y| {
        if (20.0..40.0).contains(&x) && (20.0..30.0).contains(&y) {
            if x < 30.0 {
                2.0
            } else {
                -2.0
            }
        } else if (70.0..73.0).contains(&x) && (70.0..73.0).contains(&y) {
            2.0
        } else if (50.0..51.0).contains(&x) && (80.0..81.0).contains(&y) {
            100.0
        } else {
            0.0
        }
    });
    let inliers = vec![true; points.len()];
    let opts = BTreeMap::new();
    let c = ctx(&model, &points, &corr, &inliers, &opts);
    let found = find_surface_defects(&c, &DefectOptions::default()).unwrap();
    assert_eq!(found.defects.len(), 2);
    let signs: Vec<DefectSign> = found.defects.iter().map(|d| d.sign).collect();
    assert!(signs.contains(&DefectSign::Protrusion) && signs.contains(&DefectSign::Pit));
    assert!(found.defects.iter().all(|d| d.points.len() == 100));
    assert_eq!(found.ignored_regions, (1, 0));
    assert_eq!(found.ignored_points, 9);
    assert_eq!(found.beyond_max_distance, 1);
    // min_points 5 keeps the speck.
    let found = find_surface_defects(
        &c,
        &DefectOptions {
            min_points: 5,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(found.defects.len(), 3);
    // A link radius below the pitch leaves every point alone.
    let found = find_surface_defects(
        &c,
        &DefectOptions {
            link_um: Some(0.9),
            min_points: 2,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(found.defects.is_empty());
    assert_eq!(found.ignored_regions.0, 109);
}

#[test]
fn the_section_has_its_rows_notes_and_a_small_self_contained_figure_on_a_million_points() {
    // 1000 × 1000 lattice points (10⁶), 25 square plateaus of growing size, +3 µm, and a
    // pit; feature name with markup characters (escaped in the SVG, which does not carry
    // it anyway).
    let plateaus: Vec<(f64, f64, f64)> = (0..25)
        .map(|k| {
            (
                100.0 + 160.0 * (k % 5) as f64,
                100.0 + 160.0 * (k / 5) as f64,
                4.0 + k as f64,
            )
        })
        .collect();
    let (model, points, corr) = lattice(1000, |x, y| {
        for &(cx, cy, half) in &plateaus {
            if (x - cx).abs() < half && (y - cy).abs() < half {
                return 3.0;
            }
        }
        if (x - 900.0).hypot(y - 900.0) < 20.0 {
            return -6.0;
        }
        0.0
    });
    let inliers = vec![true; points.len()];
    let mut opts = BTreeMap::new();
    let t = std::time::Instant::now();
    let c = ctx(&model, &points, &corr, &inliers, &opts);
    let section = DefectsAnalysis.analyze(&c).unwrap();
    let dt = t.elapsed();
    println!("defects analysis of 10⁶ points: {dt:?}");
    assert_eq!(section.title, "Defects");
    assert_eq!(section.source.as_deref(), Some("defects"));
    assert_eq!(
        section.row("surface defect count").unwrap().measured,
        Some(26.0)
    );
    // Plateau k is (2·(4 + k))² µm² on a 1 µm lattice: defect 1 is the largest, 56² µm²,
    // up to the ±½-weight ambiguity of the density (1.3 %).
    let largest = section
        .row("largest surface defect area")
        .unwrap()
        .measured
        .unwrap();
    assert!(
        (largest - 56.0 * 56.0).abs() < 0.02 * 56.0 * 56.0,
        "{largest}"
    );
    assert_eq!(
        section.row("defect 1 peak deviation").unwrap().measured,
        Some(3.0)
    );
    // The worst peak is the pit's; the pit (π·20² = 1257 µm²) ranks after the 11
    // plateaus wider than 35.4 µm.
    assert_eq!(
        section.row("largest surface defect peak").unwrap().measured,
        Some(-6.0)
    );
    assert_eq!(
        section.row("defect 12 peak deviation").unwrap().measured,
        Some(-6.0)
    );
    let pit = section.row("defect 12 area").unwrap().measured.unwrap();
    assert!((pit - PI * 400.0).abs() < 0.03 * PI * 400.0, "{pit}");
    assert!(section.row("defect 20 area").is_some() && section.row("defect 21 area").is_none());
    assert!(
        section
            .notes
            .iter()
            .any(|n| n.contains("6 smaller surface defects not listed")),
        "{:#?}",
        section.notes
    );
    assert!(
        section
            .notes
            .iter()
            .any(|n| n.contains("linked within 2.50 µm")),
        "{:#?}",
        section.notes
    );
    assert!(
        section.row("void count").is_none(),
        "no volume, no void rows"
    );
    assert_eq!(section.figures.len(), 1);
    let svg = &section.figures[0].svg;
    assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
    assert!(!svg.contains("<script") && !svg.contains("href"));
    assert!(svg.len() < 300_000, "{} bytes", svg.len());
    assert!(
        svg.contains(">20</text>") && !svg.contains(">21</text>"),
        "labels of the 20 listed defects only"
    );
    // Speed is measured by `cargo run --release -p mesometry-plugin-defects --example
    // defects_timing` (BENCHMARKS.md), not asserted in a test.

    // Bad options are typed errors.
    opts.insert("tolerance".into(), "-1".into());
    let c = ctx(&model, &points, &corr, &inliers, &opts);
    assert!(matches!(
        DefectsAnalysis.analyze(&c),
        Err(mesometry_core::analysis::AnalysisError::InvalidOption { .. })
    ));
}

#[test]
fn empty_and_inconsistent_input() {
    let model = plate();
    let opts = BTreeMap::new();
    let c = ctx(&model, &[], &[], &[], &opts);
    let section = DefectsAnalysis.analyze(&c).unwrap();
    assert_eq!(
        section.row("surface defect count").unwrap().measured,
        Some(0.0)
    );
    assert!(section.figures.is_empty(), "nothing to draw");
    assert!(section
        .notes
        .iter()
        .any(|n| n.contains("no linking radius")));
    // Slices of different lengths: a typed error, no panic.
    let pts = [Point3::origin(); 3];
    let corr = [None, None];
    let inl = [true; 3];
    let c = ctx(&model, &pts, &corr, &inl, &opts);
    assert!(matches!(
        DefectsAnalysis.analyze(&c),
        Err(mesometry_core::analysis::AnalysisError::InvalidContext(_))
    ));
    // Options that do not parse or are out of range.
    for (k, v) in [
        ("min_points", "abc"),
        ("min_points", "0"),
        ("link", "0"),
        ("max_distance", "0.5"),
    ] {
        let mut o = BTreeMap::new();
        o.insert(k.to_owned(), v.to_owned());
        let c = ctx(&model, &[], &[], &[], &o);
        assert!(
            matches!(
                DefectsAnalysis.analyze(&c),
                Err(mesometry_core::analysis::AnalysisError::InvalidOption { .. })
            ),
            "{k}={v}"
        );
    }
}
