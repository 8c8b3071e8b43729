//! The ground truth of a simulated stack, and the artefact specifications it records.
use serde::{Deserialize, Serialize};

/// A spherical void of embedding inside the part.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VoidSpec {
    /// Centre (µm). In [`super::SimulateOptions`] the frame is the posed one (the pose
    /// applied to the model); in [`SimulationTruth`] it is the scan frame.
    pub center_um: [f64; 3],
    /// Radius (µm).
    pub radius_um: f64,
}

/// A small bright spherical particle suspended in the embedding (dust, a chip of metal).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParticleSpec {
    /// Centre (µm), in the same frame as [`VoidSpec::center_um`].
    pub center_um: [f64; 3],
    /// Radius (µm).
    pub radius_um: f64,
}

/// A camera pixel stuck at one gray level in every section.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BadPixelSpec {
    /// Column.
    pub i: usize,
    /// Row.
    pub j: usize,
    /// The stuck gray level.
    pub level: u8,
}

/// An interrupted run: every section from `from_section` on is displaced in-plane by
/// (dx, dy) whole pixels — the output pixel (i, j) shows what (i − dx, j − dy) would have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShiftSpec {
    /// First displaced section.
    pub from_section: usize,
    /// Displacement along i (columns), pixels.
    pub dx: i64,
    /// Displacement along j (rows), pixels.
    pub dy: i64,
}

/// Knife striations: stripes across the block face along the cutting direction,
/// modulating the signal above the embedding level.
///
/// The gray level g of a pixel at centre (x, y) (pixel units) becomes
/// bg + (g − bg)·(1 + (amplitude / (part − bg))·sin(2π·(x·cos θ + y·sin θ)/period)),
/// so the stripes reach ±`amplitude` gray levels on fully covered part pixels and vanish
/// on the embedding. They are the same in every section (the blade's nicks do not move).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StriationSpec {
    /// Peak modulation at full part coverage (gray levels).
    pub amplitude: f64,
    /// Stripe period (pixels).
    pub period_px: f64,
    /// Direction θ of the stripe *normal* from +i towards +j (degrees).
    pub direction_deg: f64,
}

/// What a simulated stack is: the pose, sampling, image-formation parameters and every
/// injected artefact, in the scan frame (DESIGN.md: voxel (i, j, k) centre at
/// ((i+½)·sx, (j+½)·sy, (k+½)·sz) µm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulationTruth {
    /// Rigid transform from model µm to scan µm, 4×4 row-major.
    pub model_to_scan: [[f64; 4]; 4],
    /// In-plane pixel size sx = sy (µm).
    pub pixel_um: f64,
    /// Section thickness sz (µm).
    pub slice_um: f64,
    /// (nx, ny, sections).
    pub dims: [usize; 3],
    /// Voids, centres in the scan frame.
    pub voids: Vec<VoidSpec>,
    /// Particles, centres in the scan frame.
    pub particles: Vec<ParticleSpec>,
    /// The stuck pixel, if any.
    pub bad_pixel: Option<BadPixelSpec>,
    /// The section shift, if any.
    pub shift: Option<ShiftSpec>,
    /// The knife striations, if any.
    pub striations: Option<StriationSpec>,
    /// Camera noise standard deviation (gray levels).
    pub noise_sigma: f64,
    /// Optical blur standard deviation (pixels, in-plane).
    pub blur_sigma_px: f64,
    /// Gray level of the embedding.
    pub background_level: f64,
    /// Gray level of the part before clipping.
    pub part_level: f64,
    /// The seed every random choice of the rendering derives from.
    pub seed: u64,
    /// Planes averaged per section (partial volume in z).
    #[serde(default)]
    pub subsamples_z: usize,
    /// Translation (µm) the simulator added after the requested pose to put the part in
    /// the stack (zero when it used the pose as given).
    #[serde(default)]
    pub placement_offset_um: [f64; 3],
    /// Name of the model rendered.
    #[serde(default)]
    pub model_name: String,
    /// The instrument's scale error (sx, sy, sz) along the scan axes (1 = none): the
    /// apparent scan position of a model point p is s ⊙ (`model_to_scan`·p); voids and
    /// particles above are recorded as rendered (apparent centres, volume-preserving
    /// radii). Absent in older truth files, which had none.
    #[serde(default = "no_scale_error")]
    pub scale_error: [f64; 3],
}

fn no_scale_error() -> [f64; 3] {
    [1.0; 3]
}
