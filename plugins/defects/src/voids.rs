//! Interior voids of a volume scan, placed on the model: position in the model frame,
//! the face they lie under, and the uncertainty of their size.
//!
//! # Volume uncertainty
//! A void's volume is its voxel count × the voxel volume: a voxel belongs to the void when
//! its centre does, so the voxelised boundary lies up to half a voxel inside or outside the
//! true one. With the boundary offset rectangular over ±a/2 (a = the mean voxel size
//! (sx + sy + sz)/3), its standard uncertainty is u_q = a/(2√3). The offset is taken as
//! common to the whole void surface (it comes from the one segmentation threshold), so
//! u(V) = S·√(u_q² + u_s²), with S = π·d² the surface of the sphere of the same volume
//! (d the equivalent diameter; a lower bound for other shapes) and u_s the instrument's
//! common surface-position uncertainty ([`AnalysisContext::surface_uncertainty_um`]).
//! In voxel terms this is the "surface voxels × half a voxel volume" bound (S/a² voxels ×
//! a³/2 = S·a/2) divided by √3. The equivalent diameter d = (6V/π)^⅓ inherits
//! u(d) = d·u(V)/(3V). The depth (centre of the nearest void voxel to the centre of the
//! nearest exterior voxel) depends on two boundaries: u = √(2·u_q² + 2·u_s²).
//!
//! # Which face a void lies under
//! The face of the scan point nearest to the void's centroid (model frame) — that
//! point's correspondence. Cheaper than a query of the model and good enough to name the
//! feature: the scan samples every reachable face, and the nearest sample to an interior
//! point lies on the face nearest to it up to the sampling spacing.
use crate::Point3;
use mesometry_core::analysis::AnalysisContext;
use mesometry_core::volume::voids::Void;
use rayon::prelude::*;
use serde::Serialize;

/// A void of [`mesometry_core::volume::voids::VoidReport`] placed on the model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VoidFinding {
    /// Rank, 1 = largest.
    pub rank: usize,
    /// Number of voxels.
    pub voxels: usize,
    /// Volume (µm³).
    pub volume_um3: f64,
    /// Standard uncertainty of the volume (µm³, module documentation).
    pub volume_uncertainty_um3: f64,
    /// Equivalent (same-volume sphere) diameter (µm).
    pub equivalent_diameter_um: f64,
    /// Its standard uncertainty (µm).
    pub diameter_uncertainty_um: f64,
    /// Depth below the outer surface, centre to centre (µm).
    pub depth_um: f64,
    /// Its standard uncertainty (µm).
    pub depth_uncertainty_um: f64,
    /// Estimated wall between void and outer surface (µm).
    pub wall_um: f64,
    /// Centroid, model frame (µm).
    pub centroid: Point3,
    /// Face the void lies under (the nearest scan point's correspondence), if any point
    /// with a correspondence exists.
    pub face: Option<u32>,
    /// That face's feature name (`face N` when unlabelled).
    pub feature: Option<String>,
    /// Distance from the centroid to that nearest scan point (µm).
    pub nearest_point_um: Option<f64>,
}

/// Mean voxel size (µm).
fn mean_voxel(voxel_um: [f64; 3]) -> f64 {
    (voxel_um[0] + voxel_um[1] + voxel_um[2]) / 3.0
}

/// Standard uncertainty (µm³) of a voxel-counted void volume `volume_um3` at voxel size
/// `voxel_um`, with the instrument's common surface uncertainty `surface_um` (module
/// documentation).
///
/// # Example
/// ```
/// use mesometry_plugin_defects::voids::void_volume_uncertainty;
/// // A 1000 µm³ void at 1 µm voxels: S = π·d², d = 12.41 µm, u = S/(2√3).
/// let d = (6.0 * 1000.0 / std::f64::consts::PI).cbrt();
/// let u = void_volume_uncertainty(1000.0, [1.0; 3], 0.0);
/// assert!((u - std::f64::consts::PI * d * d / (2.0 * 3f64.sqrt())).abs() < 1e-9);
/// ```
pub fn void_volume_uncertainty(volume_um3: f64, voxel_um: [f64; 3], surface_um: f64) -> f64 {
    let d = (6.0 * volume_um3.max(0.0) / std::f64::consts::PI).cbrt();
    let s = std::f64::consts::PI * d * d;
    let u_q = mean_voxel(voxel_um) / (2.0 * 3f64.sqrt());
    s * u_q.hypot(surface_um)
}

/// The `max` largest voids of the context's volume (none without a volume), each placed
/// in the model frame (`ctx.scan_to_model`) and on its nearest face.
pub fn locate_voids(ctx: &AnalysisContext, max: usize) -> Vec<VoidFinding> {
    let Some(vol) = ctx.volume else {
        return Vec::new();
    };
    let mut voids: Vec<&Void> = vol.voids.voids.iter().collect();
    // VoidReport lists them largest first; sort again so a hand-made report is ranked too.
    voids.sort_by(|a, b| b.volume_um3.total_cmp(&a.volume_um3));
    voids.truncate(max);
    let centroids: Vec<Point3> = voids
        .iter()
        .map(|v| {
            ctx.scan_to_model * Point3::new(v.centroid_um[0], v.centroid_um[1], v.centroid_um[2])
        })
        .collect();
    let nearest = nearest_assigned_points(ctx, &centroids);
    let u_s = ctx.surface_uncertainty_um.max(0.0);
    let u_q = mean_voxel(vol.voxel_um) / (2.0 * 3f64.sqrt());
    voids
        .iter()
        .zip(centroids)
        .zip(nearest)
        .enumerate()
        .map(|(k, ((v, centroid), near))| {
            let u_v = void_volume_uncertainty(v.volume_um3, vol.voxel_um, u_s);
            let d = v.equivalent_diameter_um;
            let face = near.and_then(|(i, _)| ctx.correspondences[i].map(|c| c.face));
            VoidFinding {
                rank: k + 1,
                voxels: v.voxels,
                volume_um3: v.volume_um3,
                volume_uncertainty_um3: u_v,
                equivalent_diameter_um: d,
                diameter_uncertainty_um: if v.volume_um3 > 0.0 {
                    d * u_v / (3.0 * v.volume_um3)
                } else {
                    0.0
                },
                depth_um: v.depth_um,
                depth_uncertainty_um: (2.0 * (u_q * u_q + u_s * u_s)).sqrt(),
                wall_um: v.wall_um,
                centroid,
                face,
                feature: face.map(|f| {
                    ctx.model
                        .feature_name_of_face(f as usize)
                        .map_or_else(|| format!("face {f}"), str::to_owned)
                }),
                nearest_point_um: near.map(|(_, d2)| d2.sqrt()),
            }
        })
        .collect()
}

/// For each query, the nearest point with a correspondence: (index, squared distance).
/// Brute force in parallel over the points — only the listed voids (≤ 20) are queried.
fn nearest_assigned_points(ctx: &AnalysisContext, queries: &[Point3]) -> Vec<Option<(usize, f64)>> {
    if queries.is_empty() {
        return Vec::new();
    }
    let init = || vec![None::<(usize, f64)>; queries.len()];
    let better = |a: Option<(usize, f64)>, b: Option<(usize, f64)>| match (a, b) {
        (Some(x), Some(y)) => Some(if y.1 < x.1 || (y.1 == x.1 && y.0 < x.0) {
            y
        } else {
            x
        }),
        (x, None) => x,
        (None, y) => y,
    };
    (0..ctx.points.len())
        .into_par_iter()
        .with_min_len(4096)
        .filter(|&i| ctx.correspondences[i].is_some())
        .fold(init, |mut best, i| {
            for (q, b) in queries.iter().zip(best.iter_mut()) {
                *b = better(*b, Some((i, (ctx.points[i] - q).norm_squared())));
            }
            best
        })
        .reduce(init, |a, b| {
            a.into_iter().zip(b).map(|(x, y)| better(x, y)).collect()
        })
}
