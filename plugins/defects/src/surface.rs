//! Surface defects: connected regions of the deviation map beyond a tolerance.
//!
//! # Which points are defective
//! A point is *defective* when it has a correspondence whose foot point lies inside its
//! face (not `on_boundary`: beyond a face's edge the distance is Euclidean, not a
//! deviation along the normal), and its signed deviation d satisfies
//! `tolerance < |d| ≤ max_distance`. Registration outliers count too — a burr or a pit is
//! exactly what a robust registration rejects — but points farther than `max_distance`
//! are left out as particles (dust, debris).
//!
//! The default tolerance is `max(3·σ̂, 1 µm)` with σ̂ = 1.4826·MAD of the deviations of the
//! registration's inliers (inside their faces): for Gaussian noise σ̂ estimates σ even when
//! a few percent of the points are defects, and 3σ̂ leaves about 0.27 % of clean points
//! beyond it — scattered single points, far too sparse to form regions of `min_points`
//! (with ~20 neighbours per point in the linking ball the chance that a clean point has a
//! defective neighbour is ~5 %). The 1 µm floor (about a voxel of a block-face volume,
//! where the deviation map is quantised) keeps very smooth scans from flagging sub-voxel
//! form error as defects.
//!
//! # Deviation from what
//! By default (`reference=nominal`) a point's deviation is its signed distance to the
//! nominal surface. With `reference=feature` it is measured from its *feature's*
//! as-built surface instead: the signed distance minus the feature's median distance (over the
//! registration's inliers inside their faces; faces without a feature label are taken one
//! by one; groups of fewer than 20 such points keep 0). A whole feature standing off
//! nominal — a part 11 µm thicker than drawn, an addendum circle 2.5 µm small, a hub
//! 1.4 µm large — is a size or position deviation, which the per-feature statistics and
//! the gear tables report; a defect is what stands out of its own surface. The median is
//! robust: a defect covering less than half of its feature does not move it. (Not the
//! default: on a block-face scan the noise estimate then drops to the voxel quantisation
//! of a face's own form, which the default tolerance floor turns into regions — on the
//! demo gear 110 regions instead of 73. Give a `tolerance` with it.) The noise σ̂, the
//! classification, and a region's mean and peak all use the chosen deviation; the
//! particle cut (`max_distance`) uses the plain distance to the nominal.
//!
//! # Regions
//! Two defective points of the same sign are neighbours when they are at most the linking
//! radius apart (3-D distance of the measured points); regions are the connected
//! components, found with a uniform grid hash and a concurrent union–find
//! ([`crate::grid::Grid::components`]). Protrusions (d > 0, material outside nominal) and
//! pits (d < 0) are separate regions even where they touch. Regions of fewer than
//! `min_points` points are counted and ignored as noise.
//!
//! The default linking radius is 2.5 s, with s = 1/√ρ the *mean* spacing of the cloud's
//! foot points (ρ their median density over a deterministic sample of 4096 points, by the
//! kernel estimate of the next section at a scale of 5 median nearest-neighbour
//! distances, [`crate::grid::Grid::median_nearest_neighbour`]). Then every point has
//! ρπ(2.5 s)² ≈ 20 neighbours in its linking ball *whatever the pattern*: the
//! nearest-neighbour distance is not a safe unit for it — it is s for a square lattice,
//! 0.65 s for the R2 sampling of a simulated scan, 0.47 s for a Poisson pattern, and far
//! less for the line-like sampling of long sliver triangles — and 2.5 × it leaves a
//! Poisson pattern with ~4.4 neighbours, right at the continuum-percolation threshold
//! (≈ 4.5), where a defect falls apart into fragments; on the gear's bore (sliver
//! tessellation) it split a 12 µm burr in two (`tests/gear.rs`).
//!
//! # Area
//! A region's area is the area of nominal surface it covers: its point count × the area
//! per point, `1/ρ`, with ρ the local density of the foot points. ρ is measured around up
//! to 32 of the region's points (the median over them) by a kernel sum over the foot
//! points within R = 2 × the linking radius, with the Epanechnikov weight w = 1 − d²/R²
//! (integral πR²/2 over the disc): ρ = Σw/(πR²/2). Foot points are used, not measured
//! points, so a raised plateau or a pit does not thin out its own neighbourhood (its
//! measured points sit `d` away from their unraised neighbours).
//!
//! Where the kernel is centred matters. By Campbell's theorem the kernel sum at a location
//! independent of the pattern has mean ρ∫w for *any* stationary pattern; at a point of the
//! pattern it does not (a Poisson pattern then adds the point itself, +1, a lattice does
//! not). So the kernel is centred off the point, 0.3 × the linking radius from the foot
//! point along the surface (perpendicular to the face normal), in a direction turning by
//! the golden angle from one sampled point to the next. The smooth weight makes the sum
//! over a lattice-like sampling (volume-scan edge points, a scanner grid, the R2 sampling
//! of a simulation) insensitive to where the disc's rim cuts the lattice (a hard disc of 5
//! spacings fluctuates by ±3 %, the Gauss circle problem). Where the disc meets a 90° edge
//! of the part, the two half discs (one per face) add up to a full one again.
//!
//! The uncertainty of the area is the quantisation of the region's boundary: the true
//! edge of the defect lies somewhere between the last defective and the first clean point,
//! a band one spacing s = √(1/ρ) wide, so (rectangular, half-width s/2) the boundary is
//! placed with u = s/(2√3); taken as common to the whole perimeter P (a conservative, fully
//! correlated sum) u(A) = P·s/(2√3), with P = 2√(πA), the perimeter of the circle of the
//! same area (a lower bound for other shapes). The standard error of the median kernel
//! sum (1.2533 × their standard deviation / √samples) is added in quadrature as the
//! density's part.
use crate::grid::{median_spacing, surface_cell, Grid, GridError};
use crate::Point3;
use mesometry_core::analysis::{AnalysisContext, AnalysisError};
use mesometry_core::Vector3;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;

/// Options of [`find_surface_defects`], read from the analysis options by
/// [`DefectOptions::from_context`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DefectOptions {
    /// `tolerance`: |deviation| beyond which a point is defective (µm); `None` = from the
    /// noise, `max(3σ̂, 1 µm)` (see the module documentation).
    pub tolerance_um: Option<f64>,
    /// `max_distance`: points deviating more are particles, not defects (µm), default 50.
    pub max_distance_um: f64,
    /// `link`: linking radius of a region (µm); `None` = 2.5 × the mean point spacing
    /// (module documentation).
    pub link_um: Option<f64>,
    /// `min_points`: regions of fewer points are noise, default 10.
    pub min_points: usize,
    /// `reference`: what deviations are measured from (module documentation), default
    /// [`DefectReference::Nominal`].
    pub reference: DefectReference,
}

/// What a surface defect's deviation is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DefectReference {
    /// The feature's as-built surface: the nominal shifted by the feature's median
    /// deviation (`reference=feature`).
    Feature,
    /// The nominal surfaces (`reference=nominal`).
    Nominal,
}

/// Fewest inlier points a feature needs for its median offset to be used.
pub const MIN_OFFSET_POINTS: usize = 20;

impl Default for DefectOptions {
    fn default() -> Self {
        DefectOptions {
            tolerance_um: None,
            max_distance_um: 50.0,
            link_um: None,
            min_points: 10,
            reference: DefectReference::Nominal,
        }
    }
}

/// Floor of the default tolerance (µm).
pub const TOLERANCE_FLOOR_UM: f64 = 1.0;
/// Default linking radius in units of the mean point spacing 1/√ρ.
pub const LINK_SPACINGS: f64 = 2.5;
/// Points sampled for the median spacing.
const SPACING_SAMPLE: usize = 4096;
/// Region points sampled for the local density.
const DENSITY_SAMPLE: usize = 32;

impl DefectOptions {
    /// The options given to the analysis (`tolerance`, `max_distance`, `link`,
    /// `min_points`); [`AnalysisError::InvalidOption`] for a value that does not parse or
    /// is out of range (non-positive lengths, `min_points` 0, `max_distance` not above
    /// the tolerance).
    pub fn from_context(ctx: &AnalysisContext) -> Result<Self, AnalysisError> {
        let mut o = DefectOptions::default();
        let positive = |key: &str| -> Result<Option<f64>, AnalysisError> {
            match ctx.option::<f64>(key)? {
                Some(v) if !(v.is_finite() && v > 0.0) => Err(AnalysisError::InvalidOption {
                    key: key.into(),
                    value: ctx.options[key].clone(),
                }),
                v => Ok(v),
            }
        };
        o.tolerance_um = positive("tolerance")?;
        if let Some(m) = positive("max_distance")? {
            o.max_distance_um = m;
        }
        o.link_um = positive("link")?;
        if let Some(n) = ctx.option::<usize>("min_points")? {
            if n == 0 {
                return Err(AnalysisError::InvalidOption {
                    key: "min_points".into(),
                    value: "0".into(),
                });
            }
            o.min_points = n;
        }
        if let Some(r) = ctx.options.get("reference") {
            o.reference = match r.as_str() {
                "feature" => DefectReference::Feature,
                "nominal" => DefectReference::Nominal,
                _ => return Err(AnalysisError::InvalidOption { key: "reference".into(), value: r.clone() }),
            };
        }
        o.validate()?;
        Ok(o)
    }

    /// Checks the ranges (see [`DefectOptions::from_context`]).
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let bad = |key: &str, v: f64| AnalysisError::InvalidOption {
            key: key.into(),
            value: v.to_string(),
        };
        if let Some(t) = self.tolerance_um {
            if !(t.is_finite() && t > 0.0) {
                return Err(bad("tolerance", t));
            }
            if !(self.max_distance_um > t) {
                return Err(bad("max_distance", self.max_distance_um));
            }
        }
        if !(self.max_distance_um.is_finite() && self.max_distance_um > 0.0) {
            return Err(bad("max_distance", self.max_distance_um));
        }
        if let Some(l) = self.link_um {
            if !(l.is_finite() && l > 0.0) {
                return Err(bad("link", l));
            }
        }
        if self.min_points == 0 {
            return Err(bad("min_points", 0.0));
        }
        Ok(())
    }
}

/// Sign of a surface defect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DefectSign {
    /// Material outside nominal (d > 0): a burr, a bump, adhering material.
    Protrusion,
    /// Material missing (d < 0): a pit, a chip, a scratch.
    Pit,
}

impl DefectSign {
    /// `protrusion` / `pit`.
    pub fn name(self) -> &'static str {
        match self {
            DefectSign::Protrusion => "protrusion",
            DefectSign::Pit => "pit",
        }
    }
}

/// One connected region of the deviation map beyond the tolerance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SurfaceDefect {
    /// Protrusion or pit.
    pub sign: DefectSign,
    /// Indices of its points (into the context's points), ascending.
    pub points: Vec<usize>,
    /// Area of nominal surface covered (µm²): points × area per point.
    pub area_um2: f64,
    /// Standard uncertainty of the area (µm², boundary quantisation; module docs).
    pub area_uncertainty_um2: f64,
    /// Area per point from the local foot-point density (µm²).
    pub area_per_point_um2: f64,
    /// Deviation of largest magnitude from the reference, signed (µm).
    pub peak_um: f64,
    /// Mean deviation of its points from the reference (µm).
    pub mean_um: f64,
    /// Mean of its measured points (model frame, µm).
    pub centroid: Point3,
    /// The face most of its points correspond to.
    pub face: u32,
    /// Feature names of its points' faces with point counts, most points first
    /// (unlabelled faces as `face N`).
    pub features: Vec<(String, usize)>,
}

impl SurfaceDefect {
    /// The feature most of its points lie on.
    pub fn feature(&self) -> &str {
        self.features.first().map_or("", |f| f.0.as_str())
    }
}

/// How the tolerance was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ToleranceSource {
    /// Given as the `tolerance` option.
    Given,
    /// 3 × the robust σ of the inlier deviations.
    Noise,
    /// The 1 µm floor (3σ̂ was smaller, or there were no inliers to estimate σ̂ from).
    Floor,
}

/// Result of [`find_surface_defects`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SurfaceDefects {
    /// Regions of at least `min_points` points, largest area first.
    pub defects: Vec<SurfaceDefect>,
    /// Tolerance used (µm).
    pub tolerance_um: f64,
    /// Where the tolerance came from.
    pub tolerance_source: ToleranceSource,
    /// Robust σ (1.4826·MAD) of the inlier deviations (µm), when there were inliers.
    pub robust_sigma_um: Option<f64>,
    /// Median nearest-neighbour distance of the foot points (µm), when estimated (no
    /// `link` given).
    pub nearest_neighbour_um: Option<f64>,
    /// Mean spacing 1/√ρ of the foot points (µm), when estimated (no `link` given).
    pub spacing_um: Option<f64>,
    /// Linking radius used (µm); `None` when it could not be estimated (fewer than two
    /// points on the surface) and none was given — then no regions are formed.
    pub link_um: Option<f64>,
    /// `max_distance` used (µm).
    pub max_distance_um: f64,
    /// `min_points` used.
    pub min_points: usize,
    /// Number of defective points (both signs, before the size filter).
    pub defective_points: usize,
    /// Regions smaller than `min_points`: (protrusions, pits).
    pub ignored_regions: (usize, usize),
    /// Points in those regions.
    pub ignored_points: usize,
    /// Points inside their face beyond `max_distance` (left out as particles).
    pub beyond_max_distance: usize,
    /// What the deviations were measured from.
    pub reference: DefectReference,
    /// With [`DefectReference::Feature`]: each feature's (or unlabelled face's) median
    /// deviation that was taken off, largest magnitude first (µm).
    pub offsets_um: Vec<(String, f64)>,
}

impl SurfaceDefects {
    /// The region of largest area, if any.
    pub fn largest(&self) -> Option<&SurfaceDefect> {
        self.defects.first()
    }

    /// The region whose peak has the largest magnitude, if any.
    pub fn worst_peak(&self) -> Option<&SurfaceDefect> {
        self.defects
            .iter()
            .max_by(|a, b| a.peak_um.abs().total_cmp(&b.peak_um.abs()))
    }
}

/// Robust σ, 1.4826 × the median absolute deviation from the median; `None` if empty.
pub fn robust_sigma(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let med = median_in_place(&mut v);
    for x in v.iter_mut() {
        *x = (*x - med).abs();
    }
    Some(1.4826 * median_in_place(&mut v))
}

/// Median (mean of the two middle values for an even count) by selection, O(n).
fn median_in_place(v: &mut [f64]) -> f64 {
    let n = v.len();
    let m = n / 2;
    let (_, hi, _) = v.select_nth_unstable_by(m, f64::total_cmp);
    let hi = *hi;
    if n % 2 == 1 {
        hi
    } else {
        let lo = v[..m].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

/// Finds the surface defects of a registered scan (see the module documentation).
///
/// # Example
/// ```
/// use mesometry_core::analysis::AnalysisContext;
/// use mesometry_core::register::Correspondence;
/// use mesometry_core::{Face, Feature, FeatureId, Model, Plane, Point3, TriMesh, Trim, Vector3};
/// use mesometry_plugin_defects::surface::{find_surface_defects, DefectOptions, DefectSign};
/// use nalgebra::Isometry3;
/// // A 100 × 100 µm plane sampled on a 1 µm lattice, a 10 × 10 µm square raised by 3 µm.
/// let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
/// let model = Model { name: "plate".into(), units: Default::default(),
///     faces: vec![Face::new(plane, false, Trim::Rect { u: [0.0, 100.0], v: [0.0, 100.0] }, Some(FeatureId(0)))],
///     features: vec![Feature::new("top", None)], mesh: TriMesh::default(), chordal_tolerance: 0.0, analyses: vec![] };
/// let mut points = Vec::new();
/// let mut corr = Vec::new();
/// for i in 0..100 { for j in 0..100 {
///     let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
///     let d = if (40.0..50.0).contains(&x) && (40.0..50.0).contains(&y) { 3.0 } else { 0.0 };
///     points.push(Point3::new(x, y, d));
///     corr.push(Some(Correspondence { face: 0, foot_point: Point3::new(x, y, 0.0), normal: Vector3::z(),
///         signed_distance: d, uv: [x, y], on_boundary: false }));
/// } }
/// let inliers = vec![true; points.len()];
/// let options = Default::default();
/// let ctx = AnalysisContext { model: &model, points: &points, normals: None, correspondences: &corr,
///     inliers: &inliers, scan_to_model: Isometry3::identity(), volume: None, options: &options,
///     surface_uncertainty_um: 0.0 };
/// let found = find_surface_defects(&ctx, &DefectOptions::default()).unwrap();
/// assert_eq!(found.defects.len(), 1);
/// let d = &found.defects[0];
/// assert_eq!((d.sign, d.points.len(), d.feature()), (DefectSign::Protrusion, 100, "top"));
/// // The area per point is 1 µm²: the kernel sum over a lattice is exact to < 1 %.
/// assert!((d.area_um2 - 100.0).abs() < 2.0, "{}", d.area_um2);
/// ```
pub fn find_surface_defects(
    ctx: &AnalysisContext,
    opts: &DefectOptions,
) -> Result<SurfaceDefects, AnalysisError> {
    ctx.validate()?;
    opts.validate()?;
    let n = ctx.points.len();
    let inside = |i: usize| {
        ctx.correspondences[i].filter(|c| !c.on_boundary && c.signed_distance.is_finite())
    };

    // The group a point's offset is taken over: its face's feature, else the face itself.
    let group_of = |face: u32| -> (bool, u32) {
        match ctx.model.faces.get(face as usize).and_then(|f| f.feature) {
            Some(id) => (true, id.0),
            None => (false, face),
        }
    };
    let mut offset_of: BTreeMap<(bool, u32), f64> = BTreeMap::new();
    let mut offsets_um = Vec::new();
    if opts.reference == DefectReference::Feature {
        let mut groups: BTreeMap<(bool, u32), Vec<f64>> = BTreeMap::new();
        for i in (0..n).filter(|&i| ctx.inliers[i]) {
            if let Some(c) = inside(i).filter(|c| c.signed_distance.abs() <= opts.max_distance_um) {
                groups.entry(group_of(c.face)).or_default().push(c.signed_distance);
            }
        }
        for (g, mut d) in groups {
            if d.len() >= MIN_OFFSET_POINTS {
                let m = median_in_place(&mut d);
                offset_of.insert(g, m);
                let name = match g {
                    (true, id) => ctx
                        .model
                        .feature(mesometry_core::FeatureId(id))
                        .map_or_else(|| format!("feature {id}"), |f| f.name.clone()),
                    (false, f) => format!("face {f}"),
                };
                offsets_um.push((name, m));
            }
        }
        offsets_um.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0)));
    }
    // The deviation of point i from the reference (NaN where it has no correspondence).
    let local: Vec<f64> = (0..n)
        .map(|i| match ctx.correspondences[i] {
            Some(c) => c.signed_distance - offset_of.get(&group_of(c.face)).copied().unwrap_or(0.0),
            None => f64::NAN,
        })
        .collect();
    let inlier_d: Vec<f64> = (0..n).filter(|&i| ctx.inliers[i] && inside(i).is_some()).map(|i| local[i]).collect();
    let robust_sigma_um = robust_sigma(&inlier_d);
    let (tolerance_um, tolerance_source) = match (opts.tolerance_um, robust_sigma_um) {
        (Some(t), _) => (t, ToleranceSource::Given),
        (None, Some(s)) if 3.0 * s > TOLERANCE_FLOOR_UM => (3.0 * s, ToleranceSource::Noise),
        (None, _) => (TOLERANCE_FLOOR_UM, ToleranceSource::Floor),
    };
    if !(opts.max_distance_um > tolerance_um) {
        return Err(AnalysisError::InvalidOption {
            key: "max_distance".into(),
            value: opts.max_distance_um.to_string(),
        });
    }

    // Foot points of the surface points (inside their face, within max_distance).
    let surface: Vec<usize> = (0..n)
        .into_par_iter()
        .with_min_len(4096)
        .filter(|&i| inside(i).is_some_and(|c| c.signed_distance.abs() <= opts.max_distance_um))
        .collect();
    let foot: Vec<Point3> = surface
        .par_iter()
        .map(|&i| ctx.correspondences[i].map_or(Point3::origin(), |c| c.foot_point))
        .collect();
    // Linking radius: given, or 2.5 × the mean spacing from the median density of the
    // foot points at a kernel scale of 5 nearest-neighbour distances.
    let mut density: Option<Grid> = None;
    let grid_err = |e: GridError| AnalysisError::Failed(format!("defects: {e}"));
    let (nearest_neighbour_um, spacing_um) = if opts.link_um.is_none() {
        // One grid for the spacing and the densities: cell 2√(A/n) of the foot points'
        // bounding box (the nearest neighbour search is exact within a cell), else the
        // doubling search of `median_spacing`.
        let mut grid = None;
        let mut nn = None;
        if let Some((lo, hi)) = bounds(&foot) {
            let g = Grid::new(&foot, 2.0 * surface_cell(&lo, &hi, foot.len())).map_err(grid_err)?;
            nn = g.median_nearest_neighbour(SPACING_SAMPLE);
            grid = Some(g);
        }
        if nn.is_none() {
            nn = median_spacing(&foot, SPACING_SAMPLE);
        }
        match (nn, grid) {
            (Some(nn), Some(grid)) => {
                let r0 = 5.0 * nn;
                let stride = surface.len().div_ceil(SPACING_SAMPLE).max(1);
                let centres: Vec<(Point3, Vector3)> = surface
                    .iter()
                    .step_by(stride)
                    .filter_map(|&i| ctx.correspondences[i].map(|c| (c.foot_point, c.normal)))
                    .collect();
                let (sum, _) = kernel_sum(&grid, &centres, r0);
                let rho = sum / (0.5 * std::f64::consts::PI * r0 * r0);
                density = Some(grid);
                (Some(nn), (rho > 0.0).then(|| 1.0 / rho.sqrt()))
            }
            _ => (None, None),
        }
    } else {
        (None, None)
    };
    let link_um = opts.link_um.or(spacing_um.map(|s| LINK_SPACINGS * s));

    let mut pos = Vec::new();
    let mut neg = Vec::new();
    let mut beyond_max_distance = 0;
    for i in 0..n {
        if let Some(c) = inside(i) {
            if c.signed_distance.abs() > opts.max_distance_um {
                beyond_max_distance += 1;
            } else if local[i].abs() > tolerance_um {
                if local[i] > 0.0 {
                    pos.push(i);
                } else {
                    neg.push(i);
                }
            }
        }
    }
    let mut out = SurfaceDefects {
        defects: Vec::new(),
        tolerance_um,
        tolerance_source,
        robust_sigma_um,
        nearest_neighbour_um,
        spacing_um,
        link_um,
        max_distance_um: opts.max_distance_um,
        min_points: opts.min_points,
        defective_points: pos.len() + neg.len(),
        ignored_regions: (0, 0),
        ignored_points: 0,
        beyond_max_distance,
        reference: opts.reference,
        offsets_um,
    };
    let Some(link) = link_um else {
        return Ok(out);
    };
    let mut regions: Vec<(DefectSign, Vec<usize>)> = Vec::new();
    for (sign, set) in [(DefectSign::Protrusion, &pos), (DefectSign::Pit, &neg)] {
        if set.is_empty() {
            continue;
        }
        let pts: Vec<Point3> = set.iter().map(|&i| ctx.points[i]).collect();
        let labels = Grid::new(&pts, link).map_err(grid_err)?.components(link);
        let mut groups: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (k, &l) in labels.iter().enumerate() {
            groups.entry(l).or_default().push(set[k]);
        }
        for (_, g) in groups {
            if g.len() >= opts.min_points {
                regions.push((sign, g));
            } else {
                match sign {
                    DefectSign::Protrusion => out.ignored_regions.0 += 1,
                    DefectSign::Pit => out.ignored_regions.1 += 1,
                }
                out.ignored_points += g.len();
            }
        }
    }
    if regions.is_empty() {
        return Ok(out);
    }
    let radius = 2.0 * link;
    let density = match density {
        Some(g) => g,
        None => Grid::new(&foot, radius).map_err(grid_err)?,
    };
    let mut defects: Vec<SurfaceDefect> = regions
        .into_par_iter()
        .map(|(sign, pts)| describe(ctx, &local, &density, radius, sign, pts))
        .collect();
    defects.sort_by(|a, b| {
        b.area_um2
            .total_cmp(&a.area_um2)
            .then(a.points[0].cmp(&b.points[0]))
    });
    out.defects = defects;
    Ok(out)
}

/// Statistics of one region (points ascending).
fn describe(
    ctx: &AnalysisContext,
    local: &[f64],
    density: &Grid,
    radius: f64,
    sign: DefectSign,
    points: Vec<usize>,
) -> SurfaceDefect {
    let m = points.len();
    let stride = m.div_ceil(DENSITY_SAMPLE).max(1);
    let centres: Vec<(Point3, Vector3)> = points
        .iter()
        .step_by(stride)
        .filter_map(|&i| ctx.correspondences[i].map(|c| (c.foot_point, c.normal)))
        .collect();
    let (median_sum, se_rel) = kernel_sum(density, &centres, radius);
    let kernel_integral = 0.5 * std::f64::consts::PI * radius * radius;
    let area_per_point_um2 = kernel_integral / median_sum;
    let area_um2 = m as f64 * area_per_point_um2;
    let s = area_per_point_um2.sqrt();
    let perimeter = 2.0 * (std::f64::consts::PI * area_um2).sqrt();
    let u_boundary = perimeter * s / (2.0 * 3f64.sqrt());
    let u_density = area_um2 * se_rel;
    let area_uncertainty_um2 = u_boundary.hypot(u_density);

    let mut peak_um = 0.0f64;
    let mut sum = 0.0;
    let mut centroid = Vector3::zeros();
    let mut faces: BTreeMap<u32, usize> = BTreeMap::new();
    for &i in &points {
        let c = ctx.correspondences[i].expect("defective points have correspondences");
        let d = local[i];
        if d.abs() > peak_um.abs() {
            peak_um = d;
        }
        sum += d;
        centroid += ctx.points[i].coords;
        *faces.entry(c.face).or_insert(0) += 1;
    }
    let face = faces
        .iter()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
        .map_or(0, |(f, _)| *f);
    let mut by_feature: BTreeMap<String, usize> = BTreeMap::new();
    for (f, k) in faces {
        let name = ctx
            .model
            .feature_name_of_face(f as usize)
            .map_or_else(|| format!("face {f}"), str::to_owned);
        *by_feature.entry(name).or_insert(0) += k;
    }
    let mut features: Vec<(String, usize)> = by_feature.into_iter().collect();
    features.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    SurfaceDefect {
        sign,
        area_um2,
        area_uncertainty_um2,
        area_per_point_um2,
        peak_um,
        mean_um: sum / m as f64,
        centroid: Point3::from(centroid / m as f64),
        face,
        features,
        points,
    }
}

/// Median Epanechnikov kernel sum of radius `radius` over the grid's points, centred
/// 0.15·radius from each of `centres` (foot point, normal) along the surface, the direction
/// turning by the golden angle from one centre to the next (module documentation); and the
/// relative standard error of that median (1.2533·sd/median/√n). (1, 0) without centres.
fn kernel_sum(grid: &Grid, centres: &[(Point3, Vector3)], radius: f64) -> (f64, f64) {
    if centres.is_empty() {
        return (1.0, 0.0);
    }
    let r2 = radius * radius;
    let offset = 0.15 * radius;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut sums: Vec<f64> = centres
        .par_iter()
        .enumerate()
        .map(|(k, (foot, normal))| {
            let centre = foot + offset * tangent(normal, golden * k as f64);
            let mut w = 0.0;
            grid.for_each_within(&centre, radius, |_, d2| w += 1.0 - d2 / r2);
            w
        })
        .collect();
    let ns = sums.len() as f64;
    let mean = sums.iter().sum::<f64>() / ns;
    let sd =
        (sums.iter().map(|w| (w - mean) * (w - mean)).sum::<f64>() / (ns - 1.0).max(1.0)).sqrt();
    // Every centre is 0.15·radius from a point of the grid, so the sum is at least that
    // point's weight; the floor keeps degenerate input finite.
    let med = median_in_place(&mut sums).max(1.0 - 0.15 * 0.15);
    (med, 1.2533 * sd / med / ns.sqrt())
}

/// Bounding box of `points`, `None` if empty.
fn bounds(points: &[Point3]) -> Option<(Point3, Point3)> {
    let first = *points.first()?;
    Some(
        points
            .iter()
            .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))),
    )
}

/// A unit vector perpendicular to `n`, at angle `phi` about it.
fn tangent(n: &Vector3, phi: f64) -> Vector3 {
    let n = n.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let a = n.cross(&helper).normalize();
    let b = n.cross(&a);
    a * phi.cos() + b * phi.sin()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_sigma_of_known_sets() {
        // MAD of {1..5} about 3 is 1.
        assert!((robust_sigma(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap() - 1.4826).abs() < 1e-12);
        // Even count: median 2.5, |x − 2.5| = {1.5, .5, .5, 1.5} → MAD 1.
        assert!((robust_sigma(&[1.0, 2.0, 3.0, 4.0]).unwrap() - 1.4826).abs() < 1e-12);
        // One gross outlier does not move it.
        assert!((robust_sigma(&[1.0, 2.0, 3.0, 4.0, 1e6]).unwrap() - 1.4826).abs() < 1e-12);
        assert!(robust_sigma(&[]).is_none());
    }

    /// A 100 × 100 µm plate 4 µm above nominal with a 10 × 10 µm bump 3 µm higher still:
    /// against the nominal the whole plate is a defect; against the feature's as-built
    /// surface (its median, +4 µm) only the bump is, with its own height.
    #[test]
    fn a_feature_offset_is_a_defect_only_against_the_nominal() {
        use mesometry_core::register::Correspondence;
        use mesometry_core::{Face, Feature, FeatureId, Model, Plane, TriMesh, Trim};
        let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
        let model = Model {
            name: "plate".into(),
            units: Default::default(),
            faces: vec![Face::new(plane, false, Trim::Rect { u: [0.0, 100.0], v: [0.0, 100.0] }, Some(FeatureId(0)))],
            features: vec![Feature::new("top", None)],
            mesh: TriMesh::default(),
            chordal_tolerance: 0.0,
            analyses: vec![],
        };
        let (mut points, mut corr) = (Vec::new(), Vec::new());
        for i in 0..100 {
            for j in 0..100 {
                let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
                let bump = (40.0..50.0).contains(&x) && (40.0..50.0).contains(&y);
                let d = 4.0 + if bump { 3.0 } else { 0.0 };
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
        let options = Default::default();
        let ctx = AnalysisContext {
            model: &model,
            points: &points,
            normals: None,
            correspondences: &corr,
            inliers: &inliers,
            scan_to_model: nalgebra::Isometry3::identity(),
            volume: None,
            options: &options,
            surface_uncertainty_um: 0.0,
        };
        // Against the nominal every point is defective: the plate (its 3 µm step to the
        // bump exceeds the 2.5 µm linking radius, so the bump is a region of its own).
        let nominal = find_surface_defects(&ctx, &DefectOptions::default()).unwrap();
        let sizes: Vec<usize> = nominal.defects.iter().map(|d| d.points.len()).collect();
        assert_eq!(sizes, [9_900, 100]);
        assert!(nominal.offsets_um.is_empty());
        let opts = DefectOptions { reference: DefectReference::Feature, ..Default::default() };
        let feature = find_surface_defects(&ctx, &opts).unwrap();
        assert_eq!(feature.offsets_um, vec![("top".to_string(), 4.0)]);
        assert_eq!(feature.defects.len(), 1);
        let d = &feature.defects[0];
        assert_eq!((d.sign, d.points.len()), (DefectSign::Protrusion, 100));
        assert_eq!((d.peak_um, d.mean_um), (3.0, 3.0));
    }

    #[test]
    fn bad_options_are_refused() {
        let mut o = DefectOptions {
            tolerance_um: Some(60.0),
            ..Default::default()
        };
        assert!(o.validate().is_err()); // max_distance 50 not above the tolerance
        o.tolerance_um = Some(-1.0);
        assert!(o.validate().is_err());
        let o = DefectOptions {
            min_points: 0,
            ..Default::default()
        };
        assert!(o.validate().is_err());
        let o = DefectOptions {
            link_um: Some(f64::NAN),
            ..Default::default()
        };
        assert!(o.validate().is_err());
        assert!(DefectOptions::default().validate().is_ok());
    }
}
