//! The virtual DVI instrument: renders a [`Model`]'s closed tessellation, in a pose, into
//! a stack of block-face section images whose truth is known exactly.
//!
//! # Image formation
//!
//! It follows the reference paper's *reflection mode*: the metal part reflects and is
//! imaged bright and saturated (the paper: "the vast majority of pixel intensity values
//! … are in the 254–255 range" inside the part), the embedding is dark, edges are
//! partial-volume gray. Defaults are the paper's: 1.77 µm pixels (Table 1, the CCD
//! resolution used for the gear) and 0.55 µm sections ("a 0.55-micron-thick section was
//! cut").
//!
//! * **Scan frame** (DESIGN.md): voxel (i, j, k) has its centre at ((i+½)·sx, (j+½)·sy,
//!   (k+½)·sz) with sx = sy = `pixel_um`, sz = `slice_um`; pixel (i, j) of section k
//!   covers [i·sx, (i+1)·sx] × [j·sy, (j+1)·sy] and the section images the slab
//!   [k·sz, (k+1)·sz]. The model is mapped by `model_to_scan`; with
//!   [`SimulateOptions::place_in_stack`] (default) the simulator then translates the
//!   posed part so its bounding box (particles included) starts `margin_um` from the scan
//!   origin, and the stack ends `margin_um` past it. A full camera frame
//!   ([`SimulateOptions::frame`], [`SimulateOptions::sections`]) makes the stack larger
//!   and centres that box in it instead. The truth records the composite.
//! * **Scale error.** [`SimulateOptions::scale_error`] s makes the instrument show a true
//!   position x at s ⊙ x (a mis-calibrated stage or magnification): the posed
//!   tessellation is stretched before it is rendered, so the stack shows the part
//!   stretched along the scan axes — what a calibration ball measures
//!   ([`Simulator::from_mesh`] has the details for voids and particles).
//! * **Partial volume.** Coverage c ∈ [0, 1] of a pixel is the fraction of its
//!   pixel × slab box inside the solid, estimated as the mean over `subsamples_z` planes
//!   z = (k + (m + ½)/M)·sz (a midpoint rule in z) of the fraction of the pixel inside
//!   the plane's cross-section. Each plane's cross-section is the mesh ∩ plane polygon
//!   ([`mod@slice`], robust to vertices on the plane by a half-open rule), rasterised with
//!   the *exact* area of the polygon in each pixel ([`raster`]: the integral of the
//!   loops' winding number over the pixel — exact in x and y, which is stronger than
//!   sampling sub-scanlines). Voids subtract the exact area of the sphere's sections on
//!   the same planes, particles add it; c is clamped to [0, 1].
//! * **Gray level.** g = bg + (part − bg)·c, then an in-plane separable Gaussian blur of
//!   `blur_sigma_px` (the optics' point-spread function; 0.6 px ≈ 1.1 µm by default, a
//!   diffraction-limited spot at the paper's low magnification; the kernel sums to one,
//!   so blur conserves the integral of c), then knife striations
//!   ([`StriationSpec`]: a multiplicative stripe pattern on g − bg, visible on the part and
//!   not on the embedding), then camera noise: independent Gaussian deviates of
//!   `noise_sigma` gray levels from a ChaCha8 generator seeded by `seed` on stream `k`.
//!   The result is clipped to 0..255 and rounded to `u8` (the clip is what makes the part
//!   saturated: with part = 255 half the noise is clipped away).
//! * **Acquisition artefacts.** A section shift ([`ShiftSpec`]) moves the finished image
//!   of every section from `from_section` on by whole pixels, the uncovered border filled
//!   with embedding plus noise; a stuck pixel ([`BadPixelSpec`]) is then written into every
//!   section (the camera does not move with the block).
//!
//! Every section depends only on (options, seed, k), so sections can be rendered in
//! parallel and in any order ([`Simulator::render_all`] uses rayon).
//!
//! # Example
//! ```
//! use mesometry_core::simulate::{SimulateOptions, Simulator};
//! use mesometry_core::{Model, Point3, TriMesh, Units};
//! // A 20 µm cube.
//! let vertices = (0..8)
//!     .map(|i| Point3::new((i & 1) as f64 * 20.0, ((i >> 1) & 1) as f64 * 20.0, ((i >> 2) & 1) as f64 * 20.0))
//!     .collect();
//! let q = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
//! let triangles = q.iter().flat_map(|f| [[f[0], f[1], f[2]], [f[0], f[2], f[3]]]).collect();
//! let mesh = TriMesh { vertices, triangles, face_ids: vec![0; 12] };
//! let model = Model { name: "cube".into(), units: Units::Micrometre, faces: vec![], features: vec![], mesh, chordal_tolerance: 0.0, analyses: vec![] };
//! let sim = Simulator::try_new(&model, &SimulateOptions::default()).unwrap();
//! let [nx, ny, nz] = sim.dims();
//! assert_eq!(nx, ((20.0 + 2.0 * 10.0) / 1.77f64).ceil() as usize);
//! assert_eq!(nz, ((20.0 + 2.0 * 10.0) / 0.55f64).ceil() as usize);
//! let mut img = vec![0u8; nx * ny];
//! sim.render_section(nz / 2, &mut img);
//! assert!(img[nx / 2 + nx * (ny / 2)] >= 245); // inside the part: saturated
//! assert!(img[0] < 60); // the embedding
//! ```
use crate::error::CoreError;
use crate::mesh::TriMesh;
use crate::mesh_query::MeshQuery;
use crate::model::Model;
use crate::volume::Volume;
use crate::{Point3, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

pub mod artefacts;
pub mod raster;
pub mod slice;
pub mod truth;

pub use truth::{BadPixelSpec, ParticleSpec, ShiftSpec, SimulationTruth, StriationSpec, VoidSpec};

/// Sections per triangle bucket: a triangle is listed in every bucket its z-range meets.
const SECTIONS_PER_BUCKET: usize = 4;
/// Largest section image (pixels) the simulator accepts; a bigger one is almost always a
/// unit mix-up (a model in mm read as µm).
const MAX_SECTION_PIXELS: usize = 1 << 28;
/// Largest number of sections.
const MAX_SECTIONS: usize = 1 << 24;
/// Least clearance (µm) between a placed void or particle and the part surface or another
/// one: ≈ 3 pixels at the default 1.77 µm, so blur and averaging keep them separate.
pub const MIN_CLEARANCE_UM: f64 = 5.0;

/// Everything that defines a simulated stack.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateOptions {
    /// In-plane pixel size sx = sy (µm); default 1.77 (the paper's Table 1).
    pub pixel_um: f64,
    /// Section thickness sz (µm); default 0.55 (the paper's sections).
    pub slice_um: f64,
    /// Pose: model µm → (posed) scan µm.
    pub model_to_scan: Isometry3<f64>,
    /// Translate the posed part so its bounding box starts `margin_um` from the scan
    /// origin (default true). When false the pose is used as given and must put the part
    /// at non-negative coordinates.
    pub place_in_stack: bool,
    /// Empty border around the posed part (µm); default 10.
    pub margin_um: f64,
    /// Gray level of the embedding; default 40.
    pub background_level: f64,
    /// Gray level of the part before clipping; default 255 (saturated).
    pub part_level: f64,
    /// Standard deviation of the optical blur, in-plane (pixels); default 0.6.
    pub blur_sigma_px: f64,
    /// Standard deviation of the camera noise (gray levels); default 3.
    pub noise_sigma: f64,
    /// Seed of the camera noise (and recorded in the truth).
    pub seed: u64,
    /// Voids of embedding inside the part; centres in the posed frame (see
    /// [`SimulateOptions::place_in_stack`]).
    pub voids: Vec<VoidSpec>,
    /// Bright particles in the embedding; centres in the posed frame.
    pub particles: Vec<ParticleSpec>,
    /// A pixel stuck in every section.
    pub bad_pixel: Option<BadPixelSpec>,
    /// An interrupted run displacing the later sections.
    pub shift: Option<ShiftSpec>,
    /// Knife striations.
    pub striations: Option<StriationSpec>,
    /// Planes averaged per section thickness (partial volume in z); default 3.
    pub subsamples_z: usize,
    /// Least section size (nx, ny) in pixels — a full camera frame (the paper's CCD:
    /// 2029 × 2044) rather than a stack cropped to the part. The stack is at least this
    /// large; with [`SimulateOptions::place_in_stack`] the part is centred in x–y in it.
    /// Default `None`: the part's bounding box plus the margin.
    pub frame: Option<[usize; 2]>,
    /// Least number of sections; with `place_in_stack` the part is centred in z.
    /// Default `None`: the part's extent plus the margin.
    pub sections: Option<usize>,
    /// The instrument's scale error (sx, sy, sz) along the scan axes; default [1, 1, 1]
    /// (none). The virtual instrument maps a true position x (after the pose and the
    /// placement) to the apparent x' = sx·x, y' = sy·y, z' = sz·z: the part appears
    /// stretched by s along the scan axes, as a real instrument with a mis-calibrated
    /// stage or magnification shows it. See [`Simulator::from_mesh`] for what it does to
    /// voids and particles. Each factor must lie in 0.5–2.
    pub scale_error: [f64; 3],
}

impl Default for SimulateOptions {
    fn default() -> Self {
        SimulateOptions {
            pixel_um: 1.77,
            slice_um: 0.55,
            model_to_scan: Isometry3::identity(),
            place_in_stack: true,
            margin_um: 10.0,
            background_level: 40.0,
            part_level: 255.0,
            blur_sigma_px: 0.6,
            noise_sigma: 3.0,
            seed: 0,
            voids: Vec::new(),
            particles: Vec::new(),
            bad_pixel: None,
            shift: None,
            striations: None,
            subsamples_z: 3,
            frame: None,
            sections: None,
            scale_error: [1.0; 3],
        }
    }
}

/// A prepared virtual instrument: the posed tessellation bucketed by section.
#[derive(Debug, Clone)]
pub struct Simulator {
    opts: SimulateOptions,
    model_name: String,
    dims: [usize; 3],
    /// Final model → scan transform (pose then placement offset).
    model_to_scan: Isometry3<f64>,
    offset: Vector3,
    /// Posed vertices: (x/sx, y/sy) in pixel units, z in µm.
    xy_px: Vec<[f64; 2]>,
    z_um: Vec<f64>,
    triangles: Vec<[u32; 3]>,
    bucket_start: Vec<u32>,
    bucket_triangles: Vec<u32>,
    voids: Vec<VoidSpec>,
    particles: Vec<ParticleSpec>,
    kernel: Vec<f64>,
}

fn finite3(p: &[f64; 3]) -> bool {
    p.iter().all(|c| c.is_finite())
}

fn check_mesh(mesh: &TriMesh) -> Result<(), CoreError> {
    if mesh.triangles.is_empty() {
        return Err(CoreError::InvalidGeometry("the model has no tessellation to render".into()));
    }
    let nv = mesh.vertices.len();
    if let Some(t) = mesh.triangles.iter().position(|t| t.iter().any(|&i| i as usize >= nv)) {
        return Err(CoreError::InconsistentModel(format!("triangle {t} refers to a vertex beyond the {nv} vertices")));
    }
    if let Some(i) = mesh.vertices.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(CoreError::InconsistentModel(format!("vertex {i} is not finite")));
    }
    let r = mesh.check_closed();
    if r.boundary_edges > 0 || r.misoriented_edges > 0 {
        return Err(CoreError::InconsistentModel(format!(
            "the tessellation is not a closed, consistently oriented surface ({} open and {} misoriented edges); \
             cross-sections would not be closed",
            r.boundary_edges, r.misoriented_edges
        )));
    }
    let v = mesh.volume();
    if v.is_nan() || v <= 0.0 {
        return Err(CoreError::InconsistentModel("the tessellation encloses no positive volume (inside out?)".into()));
    }
    Ok(())
}

fn check_options(o: &SimulateOptions) -> Result<(), CoreError> {
    let pos = |v: f64, what: &str| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(CoreError::InvalidGeometry(format!("{what} must be positive and finite, got {v}")))
        }
    };
    let nonneg = |v: f64, what: &str| {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(CoreError::InvalidGeometry(format!("{what} must be non-negative and finite, got {v}")))
        }
    };
    pos(o.pixel_um, "pixel size")?;
    pos(o.slice_um, "section thickness")?;
    nonneg(o.margin_um, "margin")?;
    nonneg(o.blur_sigma_px, "blur sigma")?;
    nonneg(o.noise_sigma, "noise sigma")?;
    if !(o.background_level.is_finite() && o.part_level.is_finite()) {
        return Err(CoreError::InvalidGeometry("gray levels must be finite".into()));
    }
    if !(1..=64).contains(&o.subsamples_z) {
        return Err(CoreError::InvalidGeometry(format!("subsamples_z must be 1..=64, got {}", o.subsamples_z)));
    }
    let iso = &o.model_to_scan;
    if !(iso.translation.vector.iter().all(|c| c.is_finite()) && iso.rotation.coords.iter().all(|c| c.is_finite())) {
        return Err(CoreError::InvalidGeometry("pose is not finite".into()));
    }
    for (n, v) in o.voids.iter().enumerate() {
        if !finite3(&v.center_um) {
            return Err(CoreError::InvalidGeometry(format!("void {n} has a non-finite centre")));
        }
        pos(v.radius_um, &format!("radius of void {n}"))?;
    }
    for (n, p) in o.particles.iter().enumerate() {
        if !finite3(&p.center_um) {
            return Err(CoreError::InvalidGeometry(format!("particle {n} has a non-finite centre")));
        }
        pos(p.radius_um, &format!("radius of particle {n}"))?;
    }
    if let Some(a) = o.scale_error.iter().position(|s| !(s.is_finite() && (0.5..=2.0).contains(s))) {
        return Err(CoreError::InvalidGeometry(format!(
            "scale error {} along axis {a} must be a finite factor within 0.5–2",
            o.scale_error[a]
        )));
    }
    if let Some(s) = &o.striations {
        pos(s.period_px, "striation period")?;
        if !(s.amplitude.is_finite() && s.direction_deg.is_finite()) {
            return Err(CoreError::InvalidGeometry("striation amplitude and direction must be finite".into()));
        }
    }
    Ok(())
}

impl Simulator {
    /// Prepares the instrument for `model` (its closed tessellation `model.mesh`): poses
    /// it, sizes the stack from the posed bounding box plus the margin, and buckets the
    /// triangles by section. Errors on invalid options, an open or empty tessellation, a
    /// stack that would be absurdly large, or a bad pixel outside the image.
    pub fn try_new(model: &Model, opts: &SimulateOptions) -> Result<Simulator, CoreError> {
        Self::from_mesh(&model.mesh, &model.name, opts)
    }

    /// [`Simulator::try_new`] for a bare closed mesh.
    ///
    /// # Scale error
    /// With [`SimulateOptions::scale_error`] s ≠ (1, 1, 1) the posed vertices are
    /// stretched to s ⊙ (pose·p) *before* the stack is sized and the tessellation is
    /// bucketed, so the partial-volume rasteriser renders the stretched (apparent) part
    /// exactly; the placement then works on the apparent bounding box. Void and particle
    /// centres are stretched the same way. A sphere under an anisotropic scale becomes an
    /// ellipsoid of semi-axes sᵢ·r; voids and particles are kept *spherical* with the
    /// volume-preserving radius r·(sx·sy·sz)^⅓ (the difference from the true ellipsoid is
    /// at most |sᵢ − 1|·r along an axis: 0.03 µm for a 0.3 % error on a 10 µm void, far
    /// below the voxel), and the truth records these apparent centres and radii. The
    /// truth's `model_to_scan` stays rigid — the true pose and placement — and the
    /// apparent position of a model point p is s ⊙ (model_to_scan·p).
    pub fn from_mesh(mesh: &TriMesh, name: &str, opts: &SimulateOptions) -> Result<Simulator, CoreError> {
        check_options(opts)?;
        check_mesh(mesh)?;
        let pose = opts.model_to_scan;
        let se = opts.scale_error;
        let stretch = |p: Point3| Point3::new(se[0] * p.x, se[1] * p.y, se[2] * p.z);
        let stretch3 = |c: [f64; 3]| [se[0] * c[0], se[1] * c[1], se[2] * c[2]];
        let radius_scale = (se[0] * se[1] * se[2]).cbrt();
        let posed: Vec<Point3> = mesh.vertices.iter().map(|p| stretch(pose * p)).collect();
        let opt_particles: Vec<ParticleSpec> = opts
            .particles
            .iter()
            .map(|p| ParticleSpec { center_um: stretch3(p.center_um), radius_um: p.radius_um * radius_scale })
            .collect();
        let opt_voids: Vec<VoidSpec> = opts
            .voids
            .iter()
            .map(|v| VoidSpec { center_um: stretch3(v.center_um), radius_um: v.radius_um * radius_scale })
            .collect();
        let (mut lo, mut hi) = crate::mesh::bounds_of(&posed).expect("mesh checked non-empty");
        for p in &opt_particles {
            let c = Point3::from(p.center_um);
            lo = lo.inf(&(c - Vector3::repeat(p.radius_um)));
            hi = hi.sup(&(c + Vector3::repeat(p.radius_um)));
        }
        let m = opts.margin_um;
        let (mut offset, extent) = if opts.place_in_stack {
            (Vector3::repeat(m) - lo.coords, hi - lo + Vector3::repeat(2.0 * m))
        } else {
            if lo.iter().any(|&c| c < 0.0) {
                return Err(CoreError::InvalidGeometry(format!(
                    "the posed part reaches below the scan origin (minimum corner {:?} µm); \
                     enable place_in_stack or move the pose",
                    [lo.x, lo.y, lo.z]
                )));
            }
            (Vector3::zeros(), hi.coords + Vector3::repeat(m))
        };
        let s = [opts.pixel_um, opts.pixel_um, opts.slice_um];
        let least = [opts.frame.map(|f| f[0]), opts.frame.map(|f| f[1]), opts.sections];
        let mut dims = [0usize; 3];
        for a in 0..3 {
            let n = (extent[a] / s[a]).ceil();
            if !(n.is_finite() && n <= MAX_SECTIONS as f64) {
                return Err(CoreError::InvalidGeometry(format!(
                    "the stack would be {n} voxels along axis {a}: check the model's units and the pixel size"
                )));
            }
            dims[a] = (n as usize).max(1);
            if let Some(f) = least[a].filter(|&f| f > dims[a]) {
                if f > MAX_SECTIONS {
                    return Err(CoreError::InvalidGeometry(format!("a stack of {f} voxels along axis {a} is too large")));
                }
                dims[a] = f;
                if opts.place_in_stack {
                    // Centre the part (margins included) in the larger frame.
                    offset[a] += 0.5 * (f as f64 * s[a] - extent[a]);
                }
            }
        }
        if dims[0].saturating_mul(dims[1]) > MAX_SECTION_PIXELS {
            return Err(CoreError::InvalidGeometry(format!(
                "sections of {} × {} pixels are too large: check the model's units and the pixel size",
                dims[0], dims[1]
            )));
        }
        if let Some(b) = &opts.bad_pixel {
            if b.i >= dims[0] || b.j >= dims[1] {
                return Err(CoreError::InvalidGeometry(format!(
                    "bad pixel ({}, {}) is outside the {} × {} image",
                    b.i, b.j, dims[0], dims[1]
                )));
            }
        }
        let xy_px: Vec<[f64; 2]> =
            posed.iter().map(|p| [(p.x + offset.x) / s[0], (p.y + offset.y) / s[1]]).collect();
        let z_um: Vec<f64> = posed.iter().map(|p| p.z + offset.z).collect();
        let triangles = mesh.triangles.clone();
        let (bucket_start, bucket_triangles) = bucket_by_section(&z_um, &triangles, dims[2], opts.slice_um);
        let shift_center = |c: [f64; 3]| [c[0] + offset.x, c[1] + offset.y, c[2] + offset.z];
        let voids = opt_voids.iter().map(|v| VoidSpec { center_um: shift_center(v.center_um), ..*v }).collect();
        let particles =
            opt_particles.iter().map(|p| ParticleSpec { center_um: shift_center(p.center_um), ..*p }).collect();
        // `offset` moves apparent positions; the true (rigid) placement is offset ⊘ s, so
        // that apparent = s ⊙ (pose·p + offset ⊘ s) = s ⊙ (pose·p) + offset.
        let offset = Vector3::new(offset.x / se[0], offset.y / se[1], offset.z / se[2]);
        let model_to_scan = Translation3::from(offset) * pose;
        Ok(Simulator {
            kernel: artefacts::gaussian_kernel(opts.blur_sigma_px),
            opts: opts.clone(),
            model_name: name.to_owned(),
            dims,
            model_to_scan,
            offset,
            xy_px,
            z_um,
            triangles,
            bucket_start,
            bucket_triangles,
            voids,
            particles,
        })
    }

    /// (nx, ny, sections).
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Voxel size (sx, sy, sz) of the stack (µm).
    pub fn voxel_size(&self) -> [f64; 3] {
        [self.opts.pixel_um, self.opts.pixel_um, self.opts.slice_um]
    }

    /// The final model → scan transform (pose, then the placement translation). Rigid:
    /// with a [`SimulateOptions::scale_error`] s the apparent scan position of a model
    /// point p is s ⊙ (model_to_scan·p).
    pub fn model_to_scan(&self) -> Isometry3<f64> {
        self.model_to_scan
    }

    /// Voids in the scan frame.
    pub fn voids(&self) -> &[VoidSpec] {
        &self.voids
    }

    /// Particles in the scan frame.
    pub fn particles(&self) -> &[ParticleSpec] {
        &self.particles
    }

    /// The ground truth of the stack.
    pub fn truth(&self) -> SimulationTruth {
        let h = self.model_to_scan.to_homogeneous();
        let mut m = [[0.0; 4]; 4];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = h[(r, c)];
            }
        }
        let o = &self.opts;
        SimulationTruth {
            model_to_scan: m,
            pixel_um: o.pixel_um,
            slice_um: o.slice_um,
            dims: self.dims,
            voids: self.voids.clone(),
            particles: self.particles.clone(),
            bad_pixel: o.bad_pixel,
            shift: o.shift,
            striations: o.striations,
            noise_sigma: o.noise_sigma,
            blur_sigma_px: o.blur_sigma_px,
            background_level: o.background_level,
            part_level: o.part_level,
            seed: o.seed,
            subsamples_z: o.subsamples_z,
            placement_offset_um: [self.offset.x, self.offset.y, self.offset.z],
            model_name: self.model_name.clone(),
            scale_error: o.scale_error,
        }
    }

    fn check_section(&self, k: usize, len: usize) -> Result<(), CoreError> {
        let n = self.dims[0] * self.dims[1];
        if k >= self.dims[2] {
            return Err(CoreError::InvalidGeometry(format!("section {k} is beyond the {} sections", self.dims[2])));
        }
        if len != n {
            return Err(CoreError::InvalidGeometry(format!("section buffer holds {len} pixels, the image has {n}")));
        }
        Ok(())
    }

    /// Partial-volume coverage of section `k` before blur: the fraction of each
    /// pixel × slab inside the part (voids removed, particles added), row-major.
    /// Returns the coverage and the inclusive bounding box (i0, i1, j0, j1) of its
    /// non-zero pixels (`None` for an empty section).
    pub fn section_coverage(&self, k: usize) -> Result<(Vec<f64>, Option<raster::PixelBox>), CoreError> {
        let [nx, ny, nz] = self.dims;
        if k >= nz {
            return Err(CoreError::InvalidGeometry(format!("section {k} is beyond the {nz} sections")));
        }
        let o = &self.opts;
        let mut cov = raster::Coverage::new(nx, ny);
        let b = k / SECTIONS_PER_BUCKET;
        let cand = &self.bucket_triangles[self.bucket_start[b] as usize..self.bucket_start[b + 1] as usize];
        let m = o.subsamples_z;
        let w = 1.0 / m as f64;
        let mut segs: Vec<[f64; 4]> = Vec::new();
        let (sx, sy) = (o.pixel_um, o.pixel_um);
        for sub in 0..m {
            let z = (k as f64 + (sub as f64 + 0.5) / m as f64) * o.slice_um;
            segs.clear();
            for &t in cand {
                if let Some(sg) = slice::cut_triangle(&self.xy_px, &self.z_um, self.triangles[t as usize], z) {
                    segs.push([sg.a[0], sg.a[1], sg.b[0], sg.b[1]]);
                }
            }
            cov.add_segments(&segs, w);
            for (sign, c, r) in self
                .voids
                .iter()
                .map(|v| (-1.0, v.center_um, v.radius_um))
                .chain(self.particles.iter().map(|p| (1.0, p.center_um, p.radius_um)))
            {
                let dz = z - c[2];
                if dz.abs() < r {
                    let rr = (r * r - dz * dz).sqrt();
                    cov.add_ellipse(c[0] / sx, c[1] / sy, rr / sx, rr / sy, sign * w);
                }
            }
        }
        cov.finish();
        let bbox = cov.touched();
        let mut data = cov.data;
        if let Some((i0, i1, j0, j1)) = bbox {
            for j in j0..=j1 {
                for v in &mut data[j * nx + i0..=j * nx + i1] {
                    *v = v.clamp(0.0, 1.0);
                }
            }
        }
        Ok((data, bbox))
    }

    /// Noise-free gray levels of section `k` as real numbers: partial volume, blur and
    /// striations, before noise, clipping, rounding, shift and the stuck pixel.
    pub fn section_signal(&self, k: usize) -> Result<Vec<f64>, CoreError> {
        let [nx, ny, _] = self.dims;
        let (mut c, bbox) = self.section_coverage(k)?;
        let o = &self.opts;
        if let Some(bb) = bbox {
            artefacts::blur_in_box(&mut c, nx, ny, &self.kernel, bb);
        }
        let (bg, part) = (o.background_level, o.part_level);
        let stripe = o.striations.map(|s| {
            let th = s.direction_deg.to_radians();
            let rel = if part != bg { s.amplitude / (part - bg) } else { 0.0 };
            (th.cos() * std::f64::consts::TAU / s.period_px, th.sin() * std::f64::consts::TAU / s.period_px, rel)
        });
        for j in 0..ny {
            for i in 0..nx {
                let v = &mut c[i + nx * j];
                let mut sig = (part - bg) * *v;
                if let Some((ax, ay, rel)) = stripe {
                    if sig != 0.0 {
                        sig *= 1.0 + rel * (ax * (i as f64 + 0.5) + ay * (j as f64 + 0.5)).sin();
                    }
                }
                *v = bg + sig;
            }
        }
        Ok(c)
    }

    /// Renders section `k` into `out` (`nx·ny` pixels, row-major `i + nx·j`), or errors
    /// for a section beyond the stack or a buffer of the wrong size.
    pub fn try_render_section(&self, k: usize, out: &mut [u8]) -> Result<(), CoreError> {
        self.check_section(k, out.len())?;
        let [nx, ny, _] = self.dims;
        let g = self.section_signal(k)?;
        let o = &self.opts;
        let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
        rng.set_stream(k as u64);
        let sigma = o.noise_sigma;
        // Round half up after clamping: a truncating conversion, no libm call.
        let quantise = |v: f64| (v.clamp(0.0, 255.0) + 0.5) as u8;
        if sigma > 0.0 {
            for (dst, &v) in out.iter_mut().zip(&g) {
                *dst = quantise(v + sigma * artefacts::normal_from_bits(rng.next_u32()));
            }
        } else {
            for (dst, &v) in out.iter_mut().zip(&g) {
                *dst = quantise(v);
            }
        }
        if let Some(s) = &o.shift {
            if k >= s.from_section && (s.dx != 0 || s.dy != 0) {
                let bg = o.background_level;
                artefacts::shift_image(out, nx, ny, s.dx, s.dy, || {
                    let n = if sigma > 0.0 { sigma * artefacts::normal_from_bits(rng.next_u32()) } else { 0.0 };
                    quantise(bg + n)
                });
            }
        }
        if let Some(b) = &o.bad_pixel {
            out[b.i + nx * b.j] = b.level;
        }
        Ok(())
    }

    /// Renders section `k` into `out`. Deterministic for (options, seed, k).
    ///
    /// # Panics
    /// If `k ≥ sections` or `out.len() ≠ nx·ny` — a caller's indexing error, like
    /// `copy_from_slice`; use [`Simulator::try_render_section`] to get an error instead.
    pub fn render_section(&self, k: usize, out: &mut [u8]) {
        if let Err(e) = self.try_render_section(k, out) {
            panic!("render_section: {e}");
        }
    }

    /// Renders the whole stack in parallel (rayon over sections) into a [`Volume`] of
    /// voxel size (pixel, pixel, slice).
    pub fn render_all(&self) -> Result<Volume<u8>, CoreError> {
        let [nx, ny, nz] = self.dims;
        let n = nx * ny;
        let total = n
            .checked_mul(nz)
            .ok_or_else(|| CoreError::InvalidGeometry(format!("stack of {nx}×{ny}×{nz} voxels overflows")))?;
        let mut data = vec![0u8; total];
        data.par_chunks_mut(n).enumerate().try_for_each(|(k, sec)| self.try_render_section(k, sec))?;
        Volume::try_new(self.dims, self.voxel_size(), data)
    }
}

/// CSR lists of the triangles whose z-range meets each bucket of SECTIONS_PER_BUCKET slabs.
fn bucket_by_section(z: &[f64], tris: &[[u32; 3]], nz: usize, sz: f64) -> (Vec<u32>, Vec<u32>) {
    let nb = nz.div_ceil(SECTIONS_PER_BUCKET).max(1);
    let h = sz * SECTIONS_PER_BUCKET as f64;
    let range = |t: &[u32; 3]| -> Option<(usize, usize)> {
        let zs = t.map(|v| z[v as usize]);
        let (lo, hi) = (zs[0].min(zs[1]).min(zs[2]), zs[0].max(zs[1]).max(zs[2]));
        if lo == hi || hi < 0.0 {
            return None; // a horizontal triangle is never cut under the half-open rule
        }
        let b0 = (lo / h).floor().max(0.0) as usize;
        let b1 = ((hi / h).floor().max(0.0) as usize).min(nb - 1);
        (b0 <= b1).then_some((b0, b1))
    };
    let mut start = vec![0u32; nb + 1];
    for t in tris {
        if let Some((b0, b1)) = range(t) {
            for b in b0..=b1 {
                start[b + 1] += 1;
            }
        }
    }
    for b in 0..nb {
        start[b + 1] += start[b];
    }
    let mut fill = start.clone();
    let mut list = vec![0u32; start[nb] as usize];
    for (ti, t) in tris.iter().enumerate() {
        if let Some((b0, b1)) = range(t) {
            for b in b0..=b1 {
                list[fill[b] as usize] = ti as u32;
                fill[b] += 1;
            }
        }
    }
    (start, list)
}

fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// RNG streams of the placement helpers, far above any section index.
const STREAM_POSE: u64 = u64::MAX;
const STREAM_VOIDS: u64 = u64::MAX - 1;
const STREAM_PARTICLES: u64 = u64::MAX - 2;

/// A uniformly distributed random rotation (Shoemake's method: uniform on the unit
/// quaternions' 3-sphere, so every orientation is equally likely) about the centre of the
/// model's bounding box. The translation keeps that centre fixed; the simulator places
/// the part in the stack anyway.
///
/// # Example
/// ```
/// use mesometry_core::simulate::random_pose;
/// use mesometry_core::{Model, TriMesh, Units};
/// let model = Model { name: "empty".into(), units: Units::Micrometre, faces: vec![], features: vec![], mesh: TriMesh::default(), chordal_tolerance: 0.0, analyses: vec![] };
/// let a = random_pose(&model, 7);
/// assert_eq!(a, random_pose(&model, 7));
/// assert!((a.rotation.quaternion().norm() - 1.0).abs() < 1e-12);
/// ```
pub fn random_pose(model: &Model, seed: u64) -> Isometry3<f64> {
    let mut rng = stream_rng(seed, STREAM_POSE);
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = nalgebra::Quaternion::new(b * (tau * u3).cos(), a * (tau * u2).sin(), a * (tau * u2).cos(), b * (tau * u3).sin());
    let rot = UnitQuaternion::from_quaternion(q);
    let c = model.mesh.bounds().map(|(lo, hi)| nalgebra::center(&lo, &hi)).unwrap_or_else(Point3::origin);
    Isometry3::from_parts(Translation3::from(c.coords - rot * c.coords), rot)
}

fn posed_query(mesh: &TriMesh, pose: &Isometry3<f64>) -> Result<(MeshQuery, Point3, Point3), CoreError> {
    check_mesh(mesh)?;
    let posed = TriMesh {
        vertices: mesh.vertices.iter().map(|p| pose * p).collect(),
        triangles: mesh.triangles.clone(),
        face_ids: mesh.face_ids.clone(),
    };
    let (lo, hi) = posed.bounds().expect("checked non-empty");
    Ok((MeshQuery::new(&posed)?, lo, hi))
}

fn check_radius_range(r: (f64, f64)) -> Result<(), CoreError> {
    if r.0.is_finite() && r.1.is_finite() && r.0 > 0.0 && r.1 >= r.0 {
        Ok(())
    } else {
        Err(CoreError::InvalidGeometry(format!("radius range {r:?} µm must satisfy 0 < min ≤ max")))
    }
}

/// Clearance kept around a placed sphere of radius `r`.
fn clearance(r: f64) -> f64 {
    MIN_CLEARANCE_UM.max(0.5 * r)
}

/// Rejection sampling of up to `count` non-overlapping spheres with radii in `range`,
/// centres uniform in the box [lo, hi], each accepted by `accept(centre, radius, gap)`
/// and at least the clearance gap from the spheres before it; a bounded number of tries.
/// The one loop behind [`place_voids`] and [`place_particles`].
fn place_spheres(
    count: usize,
    range: (f64, f64),
    lo: Point3,
    hi: Point3,
    rng: &mut impl Rng,
    accept: impl Fn(&Point3, f64, f64) -> bool,
) -> Vec<([f64; 3], f64)> {
    let mut out: Vec<([f64; 3], f64)> = Vec::with_capacity(count);
    for _ in 0..count.saturating_mul(2000).max(2000) {
        if out.len() == count {
            break;
        }
        let r = rng.random_range(range.0..=range.1);
        let c = Point3::new(rng.random_range(lo.x..=hi.x), rng.random_range(lo.y..=hi.y), rng.random_range(lo.z..=hi.z));
        let gap = clearance(r);
        if out.iter().any(|(p, rp)| (Point3::from(*p) - c).norm() < r + rp + gap) {
            continue;
        }
        if accept(&c, r, gap) {
            out.push(([c.x, c.y, c.z], r));
        }
    }
    out
}

/// Random spherical voids fully inside the part posed by `pose`, each at least
/// max(5 µm, r/2) clear of the surface and of the others, radii uniform in
/// `radius_range_um`; centres in the posed frame (ready for [`SimulateOptions::voids`]).
/// Rejection sampling with a bounded number of tries: returns fewer than `count` when the
/// part has no room left. Deterministic for `seed`.
pub fn place_voids(
    model: &Model,
    pose: &Isometry3<f64>,
    count: usize,
    radius_range_um: (f64, f64),
    seed: u64,
) -> Result<Vec<VoidSpec>, CoreError> {
    check_radius_range(radius_range_um)?;
    if count == 0 {
        return Ok(Vec::new());
    }
    let (q, lo, hi) = posed_query(&model.mesh, pose)?;
    let mut rng = stream_rng(seed, STREAM_VOIDS);
    // Inside the part, clear of its surface.
    let out = place_spheres(count, radius_range_um, lo, hi, &mut rng, |c, r, gap| q.contains(c) && q.distance(c) >= r + gap)
        .into_iter()
        .map(|(center_um, radius_um)| VoidSpec { center_um, radius_um })
        .collect();
    Ok(out)
}

/// Random spherical particles in the embedding near the part posed by `pose`: in its
/// bounding box grown by 2·r_max + the clearance — so in the bore, the windows and
/// between the teeth of a gear, and just beside a ball — each at least max(5 µm, r/2)
/// clear of the part and of the others. Centres in the posed frame; fewer than `count`
/// when no room is found. Deterministic for `seed`.
pub fn place_particles(
    model: &Model,
    pose: &Isometry3<f64>,
    count: usize,
    radius_range_um: (f64, f64),
    seed: u64,
) -> Result<Vec<ParticleSpec>, CoreError> {
    check_radius_range(radius_range_um)?;
    if count == 0 {
        return Ok(Vec::new());
    }
    let (q, lo, hi) = posed_query(&model.mesh, pose)?;
    let grow = Vector3::repeat(2.0 * radius_range_um.1 + clearance(radius_range_um.1));
    let (lo, hi) = (lo - grow, hi + grow);
    let mut rng = stream_rng(seed, STREAM_PARTICLES);
    // In the embedding, clear of the part.
    let out = place_spheres(count, radius_range_um, lo, hi, &mut rng, |c, r, gap| !q.contains(c) && q.distance(c) >= r + gap)
        .into_iter()
        .map(|(center_um, radius_um)| ParticleSpec { center_um, radius_um })
        .collect();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed, outward-oriented axis-aligned box.
    fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> TriMesh {
        let vertices = (0..8)
            .map(|i| {
                let pick = |b: usize, a: usize| if (i >> b) & 1 == 1 { hi[a] } else { lo[a] };
                Point3::new(pick(0, 0), pick(1, 1), pick(2, 2))
            })
            .collect();
        let q = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let triangles = q.iter().flat_map(|f| [[f[0], f[1], f[2]], [f[0], f[2], f[3]]]).collect();
        TriMesh { vertices, triangles, face_ids: vec![0; 12] }
    }

    #[test]
    fn a_camera_frame_enlarges_the_stack_and_centres_the_part() {
        let mesh = box_mesh([3.0, -4.0, 1.0], [23.0, 12.0, 9.0]);
        let o = SimulateOptions { noise_sigma: 0.0, frame: Some([64, 50]), sections: Some(90), ..Default::default() };
        let sim = Simulator::from_mesh(&mesh, "box", &o).unwrap();
        assert_eq!(sim.dims(), [64, 50, 90]);
        // The box centre (13, 4, 5) must land on the stack centre, exactly up to rounding.
        let c = sim.model_to_scan() * Point3::new(13.0, 4.0, 5.0);
        let want = [64.0 * 1.77 / 2.0, 50.0 * 1.77 / 2.0, 90.0 * 0.55 / 2.0];
        for a in 0..3 {
            assert!((c[a] - want[a]).abs() < 1e-9, "axis {a}: {} vs {}", c[a], want[a]);
        }
        // Coverage sums to the box's cross-section area in pixels (20 × 16 µm) in a
        // section whose three sample planes all lie inside the box (z = 5 ± 4 µm).
        let k = (c.z / 0.55) as usize;
        let area: f64 = sim.section_coverage(k).unwrap().0.iter().sum();
        assert!((area - 20.0 * 16.0 / (1.77 * 1.77)).abs() < 1e-9);
        // A frame smaller than the part's box changes nothing.
        let plain = Simulator::from_mesh(&mesh, "box", &SimulateOptions { noise_sigma: 0.0, ..Default::default() }).unwrap();
        let small = SimulateOptions { frame: Some([2, 2]), sections: Some(1), ..plain.opts.clone() };
        let small = Simulator::from_mesh(&mesh, "box", &small).unwrap();
        assert_eq!(small.dims(), plain.dims());
        assert_eq!(small.model_to_scan(), plain.model_to_scan());
    }

    #[test]
    fn a_scale_error_stretches_the_rendered_part_along_the_scan_axes() {
        // A 20 × 16 × 8 µm box seen 1 % long in x and 2 % short in y.
        let mesh = box_mesh([0.0, 0.0, 0.0], [20.0, 16.0, 8.0]);
        let se = [1.01, 0.98, 1.0];
        let o = SimulateOptions { noise_sigma: 0.0, scale_error: se, ..Default::default() };
        let sim = Simulator::from_mesh(&mesh, "box", &o).unwrap();
        // Apparent extent (20.2 × 15.68 µm) plus the margins sizes the stack.
        assert_eq!(sim.dims()[0], ((20.2 + 20.0) / 1.77f64).ceil() as usize);
        assert_eq!(sim.dims()[1], ((15.68 + 20.0) / 1.77f64).ceil() as usize);
        // A section inside the box covers the stretched cross-section, exactly.
        let k = ((10.0 + 4.0) / 0.55) as usize;
        let area: f64 = sim.section_coverage(k).unwrap().0.iter().sum();
        assert!((area - 20.2 * 15.68 / (1.77 * 1.77)).abs() < 1e-9, "{area}");
        // The truth: rigid model_to_scan, apparent = s ⊙ (model_to_scan·p); the box's
        // corner lands on the margin.
        let t = sim.truth();
        assert_eq!(t.scale_error, se);
        let c = sim.model_to_scan() * Point3::origin();
        for a in 0..3 {
            assert!((se[a] * c[a] - 10.0).abs() < 1e-9, "axis {a}");
        }
        // Old truth files without the field read as no scale error.
        let mut v = serde_json::to_value(&t).unwrap();
        v.as_object_mut().unwrap().remove("scale_error");
        let back: SimulationTruth = serde_json::from_value(v).unwrap();
        assert_eq!(back.scale_error, [1.0; 3]);
        for bad in [[0.0, 1.0, 1.0], [1.0, f64::NAN, 1.0], [1.0, 1.0, 2.5], [-1.0, 1.0, 1.0]] {
            let o = SimulateOptions { scale_error: bad, ..Default::default() };
            assert!(matches!(Simulator::from_mesh(&mesh, "box", &o), Err(CoreError::InvalidGeometry(_))), "{bad:?}");
        }
    }
}
