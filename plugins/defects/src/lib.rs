//! # mesometry-plugin-defects
//!
//! The `defects` analysis: what is wrong with an as-built part beyond its dimensions —
//! **interior voids** of a volume scan and **surface defects**, connected regions of the
//! deviation map beyond a tolerance (burrs and adhering material as protrusions, chips and
//! pits as pits) — with a top-view figure of both.
//!
//! * [`voids`]: the voids found in the volume ([`mesometry_core::volume::voids`]), ranked,
//!   placed in the model frame and under a face, with the uncertainty of their size from
//!   the voxel quantisation.
//! * [`surface`]: the defective points (|deviation| beyond the tolerance, outliers of the
//!   registration included, particles excluded), linked into regions by a uniform grid
//!   hash ([`grid`]), with area, peak, mean deviation, centroid and feature.
//! * [`figure`]: the SVG map.
//!
//! The section ([`DefectsAnalysis`], title "Defects", source "defects") has the rows
//! `void count`, `porosity`, `largest void equivalent diameter`, `void k volume`,
//! `void k equivalent diameter`, `void k depth` (volume scans only),
//! `surface defect count`, `largest surface defect area`, `largest surface defect peak`,
//! `defect k area`, `defect k peak deviation` — at most [`MAX_LISTED`] voids and defects
//! listed one by one, largest first; notes say where each lies and which rules were used.
//! `largest surface defect peak` is the signed peak of largest magnitude over all regions
//! (the worst deviation), not necessarily that of the largest region.
//!
//! Options (`--plugin-option defects.KEY=VALUE`): `tolerance` (µm), `max_distance` (µm,
//! default 50), `link` (µm), `min_points` (default 10), `reference` (`nominal`, the default, or
//! `feature`: deviations from each feature's as-built surface); see [`surface::DefectOptions`].
//!
//! # Example
//! ```
//! use mesometry_core::analysis::{AnalysisContext, FeatureAnalysis};
//! use mesometry_core::register::Correspondence;
//! use mesometry_core::{Face, Feature, FeatureId, Model, Plane, Point3, TriMesh, Trim, Vector3};
//! use mesometry_plugin_defects::DefectsAnalysis;
//! use nalgebra::Isometry3;
//! let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
//! let model = Model { name: "plate".into(), units: Default::default(),
//!     faces: vec![Face::new(plane, false, Trim::Rect { u: [0.0, 60.0], v: [0.0, 60.0] }, Some(FeatureId(0)))],
//!     features: vec![Feature::new("top", None)], mesh: TriMesh::default(), chordal_tolerance: 0.0, analyses: vec![] };
//! // A 1 µm lattice with a pit of 5 × 5 points 2 µm deep.
//! let (mut points, mut corr) = (Vec::new(), Vec::new());
//! for i in 0..60 { for j in 0..60 {
//!     let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
//!     let d = if (20..25).contains(&i) && (30..35).contains(&j) { -2.0 } else { 0.0 };
//!     points.push(Point3::new(x, y, d));
//!     corr.push(Some(Correspondence { face: 0, foot_point: Point3::new(x, y, 0.0), normal: Vector3::z(),
//!         signed_distance: d, uv: [x, y], on_boundary: false }));
//! } }
//! let inliers = vec![true; points.len()];
//! let options = Default::default();
//! let ctx = AnalysisContext { model: &model, points: &points, normals: None, correspondences: &corr,
//!     inliers: &inliers, scan_to_model: Isometry3::identity(), volume: None, options: &options,
//!     surface_uncertainty_um: 0.0 };
//! let section = DefectsAnalysis.analyze(&ctx).unwrap();
//! assert_eq!(section.row("surface defect count").unwrap().measured, Some(1.0));
//! assert_eq!(section.row("defect 1 peak deviation").unwrap().measured, Some(-2.0));
//! assert!(section.figures[0].svg.starts_with("<svg"));
//! ```
#![warn(missing_docs)]

pub mod figure;
pub mod grid;
pub mod surface;
pub mod voids;

use mesometry_core::analysis::{
    AnalysisContext, AnalysisError, FeatureAnalysis, Figure, ReportRow, ReportSection,
};
use surface::{find_surface_defects, DefectOptions, DefectReference, SurfaceDefects, ToleranceSource};
use voids::{locate_voids, VoidFinding};

/// Point type (µm).
pub type Point3 = mesometry_core::Point3;

/// Voids and surface defects listed one by one, at most.
pub const MAX_LISTED: usize = 20;

/// The `defects` analysis: interior voids and surface defects, with a figure.
#[derive(Debug, Clone, Copy, Default)]
pub struct DefectsAnalysis;

impl FeatureAnalysis for DefectsAnalysis {
    fn name(&self) -> &str {
        "defects"
    }

    fn description(&self) -> &str {
        "interior voids and surface defects (regions of the deviation map beyond a tolerance), with a map"
    }

    fn analyze(&self, ctx: &AnalysisContext) -> Result<ReportSection, AnalysisError> {
        ctx.validate()?;
        let opts = DefectOptions::from_context(ctx)?;
        let mut section = ReportSection::new("Defects", self.name());
        let voids = locate_voids(ctx, MAX_LISTED);
        if let Some(vol) = ctx.volume {
            void_rows(
                &mut section,
                vol.voids,
                vol.voxel_um,
                ctx.surface_uncertainty_um.max(0.0),
                &voids,
            );
        }
        let surface = find_surface_defects(ctx, &opts)?;
        surface_rows(&mut section, &surface, ctx.surface_uncertainty_um.max(0.0));
        if let Some(svg) = figure::defect_map(ctx.points, Some(&surface), &voids, MAX_LISTED) {
            let mut caption = format!(
                "Surface defects beyond ±{:.2} µm (red protrusions, blue pits",
                surface.tolerance_um
            );
            if ctx.volume.is_some() {
                caption.push_str(", orange circles voids");
            }
            caption.push_str("), top view, model frame");
            section.figures.push(Figure { caption, svg });
        }
        Ok(section)
    }
}

fn fmt_point(p: &Point3) -> String {
    format!("({:.1}, {:.1}, {:.1}) µm", p.x, p.y, p.z)
}

/// Rows and notes of the voids.
fn void_rows(
    section: &mut ReportSection,
    report: &mesometry_core::volume::voids::VoidReport,
    voxel_um: [f64; 3],
    u_surface: f64,
    listed: &[VoidFinding],
) {
    let n = report.voids.len();
    section
        .rows
        .push(ReportRow::measured("void count", n as f64, "count"));
    let u_sum: f64 = report
        .voids
        .iter()
        .map(|v| voids::void_volume_uncertainty(v.volume_um3, voxel_um, u_surface))
        .sum::<f64>();
    let mut porosity = ReportRow::measured("porosity", 100.0 * report.porosity, "%");
    if report.part_volume_um3 > 0.0 {
        // The voids share the segmentation threshold: their volume errors add.
        porosity = porosity.with_uncertainty(100.0 * u_sum / report.part_volume_um3);
    }
    section.rows.push(porosity);
    if let Some(v) = listed.first() {
        section.rows.push(
            ReportRow::measured(
                "largest void equivalent diameter",
                v.equivalent_diameter_um,
                "um",
            )
            .with_uncertainty(v.diameter_uncertainty_um),
        );
    } else {
        section
            .notes
            .push("No interior voids were found in the volume.".into());
    }
    for v in listed {
        let k = v.rank;
        section.rows.push(
            ReportRow::measured(format!("void {k} volume"), v.volume_um3, "um3")
                .with_uncertainty(v.volume_uncertainty_um3),
        );
        section.rows.push(
            ReportRow::measured(
                format!("void {k} equivalent diameter"),
                v.equivalent_diameter_um,
                "um",
            )
            .with_uncertainty(v.diameter_uncertainty_um),
        );
        section.rows.push(
            ReportRow::measured(format!("void {k} depth"), v.depth_um, "um")
                .with_uncertainty(v.depth_uncertainty_um),
        );
        let under = match (&v.feature, v.face, v.nearest_point_um) {
            (Some(f), Some(face), Some(d)) => {
                format!(", under '{f}' (face {face}; nearest scan point {d:.1} µm away)")
            }
            _ => String::new(),
        };
        section.notes.push(format!(
            "void {k}: {} voxels at {} (model frame){under}, wall ≈ {:.1} µm",
            v.voxels,
            fmt_point(&v.centroid),
            v.wall_um
        ));
    }
    if n > listed.len() {
        let rest = &report.voids[listed.len().min(n)..];
        let vol: f64 = rest.iter().map(|v| v.volume_um3).sum();
        section.notes.push(format!(
            "{} smaller voids not listed ({:.1} µm³ together, largest {:.2} µm equivalent diameter)",
            n - listed.len(),
            vol,
            rest.iter().map(|v| v.equivalent_diameter_um).fold(0.0, f64::max)
        ));
    }
    if n > 0 {
        section.notes.push(
            "Void volume uncertainty: boundary ±½ voxel (rectangular) common to the void's surface, \
             u(V) = π·d²·√((ā/(2√3))² + u_s²) with ā the mean voxel size and u_s the instrument's surface uncertainty; \
             the face a void lies under is that of the scan point nearest to its centroid."
                .into(),
        );
    }
}

/// Rows and notes of the surface defects.
fn surface_rows(section: &mut ReportSection, s: &SurfaceDefects, u_surface: f64) {
    section.rows.push(ReportRow::measured(
        "surface defect count",
        s.defects.len() as f64,
        "count",
    ));
    if let Some(d) = s.largest() {
        section.rows.push(
            ReportRow::measured("largest surface defect area", d.area_um2, "um2")
                .with_uncertainty(d.area_uncertainty_um2),
        );
    }
    // A peak is one point's deviation: its uncertainty is the noise of a point and the
    // instrument's common surface uncertainty.
    let u_peak = s.robust_sigma_um.map(|sig| sig.hypot(u_surface));
    let peak_row = |name: String, v: f64| {
        let r = ReportRow::measured(name, v, "um");
        match u_peak {
            Some(u) => r.with_uncertainty(u),
            None => r,
        }
    };
    if let Some(d) = s.worst_peak() {
        section
            .rows
            .push(peak_row("largest surface defect peak".into(), d.peak_um));
    }
    for (k, d) in s.defects.iter().take(MAX_LISTED).enumerate() {
        let k = k + 1;
        section.rows.push(
            ReportRow::measured(format!("defect {k} area"), d.area_um2, "um2")
                .with_uncertainty(d.area_uncertainty_um2),
        );
        section
            .rows
            .push(peak_row(format!("defect {k} peak deviation"), d.peak_um));
        let others: Vec<String> = d
            .features
            .iter()
            .skip(1)
            .map(|(f, c)| format!("'{f}' {c}"))
            .collect();
        let also = if others.is_empty() {
            String::new()
        } else {
            format!(" (also {})", others.join(", "))
        };
        section.notes.push(format!(
            "defect {k}: {} of {} points, mean {:+.2} µm, at {} (model frame) on '{}' (face {}){also}",
            d.sign.name(),
            d.points.len(),
            d.mean_um,
            fmt_point(&d.centroid),
            d.feature(),
            d.face
        ));
    }
    if s.defects.len() > MAX_LISTED {
        let rest = &s.defects[MAX_LISTED..];
        section.notes.push(format!(
            "{} smaller surface defects not listed ({:.0} µm² together)",
            rest.len(),
            rest.iter().map(|d| d.area_um2).sum::<f64>()
        ));
    }
    let tol = match s.tolerance_source {
        ToleranceSource::Given => format!("{:.3} µm (given)", s.tolerance_um),
        ToleranceSource::Noise => format!(
            "{:.3} µm = 3 × robust σ of the inlier deviations (1.4826·MAD = {:.3} µm)",
            s.tolerance_um,
            s.robust_sigma_um.unwrap_or(f64::NAN)
        ),
        ToleranceSource::Floor => match s.robust_sigma_um {
            Some(sig) => format!(
                "{:.3} µm (floor; 3 × robust σ = {:.3} µm is below it)",
                s.tolerance_um,
                3.0 * sig
            ),
            None => format!(
                "{:.3} µm (floor; no inliers to estimate the noise from)",
                s.tolerance_um
            ),
        },
    };
    section.notes.push(format!(
        "Surface defects: |deviation| > {tol} and ≤ {:.1} µm (farther points are particles: {} left out), \
         inside their face, registration outliers included.",
        s.max_distance_um, s.beyond_max_distance
    ));
    match s.reference {
        DefectReference::Nominal => section.notes.push("Deviations from the nominal surfaces (reference=nominal).".into()),
        DefectReference::Feature => {
            let listed: Vec<String> =
                s.offsets_um.iter().take(6).map(|(f, m)| format!("{f} {m:+.2} µm")).collect();
            section.notes.push(format!(
                "Deviations from each feature's as-built surface: its median deviation taken off, so a whole feature \
                 off nominal (a size or position deviation) is not a defect (reference=nominal to measure from the \
                 nominal). Largest offsets: {}.",
                if listed.is_empty() { "none".to_string() } else { listed.join(", ") }
            ));
        }
    }
    match s.link_um {
        Some(l) => {
            let how = match (s.spacing_um, s.nearest_neighbour_um) {
                (Some(sp), Some(nn)) => format!(
                    "{l:.2} µm = 2.5 × the mean point spacing √(area per point) {sp:.2} µm (median nearest neighbour {nn:.2} µm)"
                ),
                _ => format!("{l:.2} µm (given)"),
            };
            section.notes.push(format!(
                "Regions: same-sign defective points linked within {how}; {} defective points; \
                 {} protrusion and {} pit regions of fewer than {} points ({} points) ignored as noise. \
                 Area = points × local area per point (foot-point density), u from the boundary quantisation.",
                s.defective_points, s.ignored_regions.0, s.ignored_regions.1, s.min_points, s.ignored_points
            ));
        }
        None => section.notes.push(format!(
            "Regions: no linking radius (too few points on the surface to estimate the spacing; give `link`); \
             {} defective points not grouped.",
            s.defective_points
        )),
    }
}
