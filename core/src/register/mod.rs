//! Registration: the rigid transform that carries a measured cloud onto the model's exact
//! surfaces — coarse alignment from any pose, datum (3-2-1) alignment, and fine
//! least-squares registration on the point-to-surface distance (the paper's Eq. 1–9).
//!
//! Convention (DESIGN.md): the transform T maps cloud points into the model frame,
//! p' = R·p + t (the paper's Eq. 3).
use crate::{Point3, Vector3};

pub mod coarse;
pub mod datum;
pub mod feature_fit;
pub mod fine;
pub mod global;
pub mod ppf;
pub mod verify;

pub use coarse::{coarse_align, coarse_align_with, CoarseOptions, CoarseResult, ScoredPose};
pub use feature_fit::{datum_align_on_features, register_on_features, select_feature_points, FeatureAlignOptions, FeatureAlignment, FeatureSelection};
pub use fine::{distance_jacobian, register, RegisterOptions, Registration, Robust, DOF_NAMES};
pub use global::{near_symmetries, near_symmetries_with, register_from_any_pose, GlobalOptions, GlobalRegistration, Start};
pub use ppf::{PpfModel, PpfOptions};
pub use verify::{verify_pose, Competitor, Symmetry, Verification, VerifyOptions};



/// A point's correspondence on the model: its nearest face and the foot point on that
/// face's exact surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// Index of the model face.
    pub face: u32,
    /// Foot point on the face (µm, model frame). Inside the face's trim, or on its
    /// boundary when the surface's own foot point falls outside the trim.
    pub foot_point: Point3,
    /// Outward unit normal of the face at the foot point (out of the material).
    pub normal: Vector3,
    /// Signed distance along the outward normal: positive = the point is outside the
    /// material (the as-built surface stands proud of the nominal one).
    pub signed_distance: f64,
    /// Surface parameters of the foot point.
    pub uv: [f64; 2],
    /// True when the foot point was moved to the trim boundary (the point lies beyond the
    /// face's edge); its distance is then Euclidean, not along the normal.
    pub on_boundary: bool,
}

/// What registration and deviation need of a model: nearest-face queries and projection
/// onto a given face. Implemented by [`crate::index::ModelIndex`]; object safe.
pub trait ClosestFace: Send + Sync {
    /// The nearest face to `p` (exact surface within its trim) if one lies within
    /// `max_distance` µm, else `None`.
    fn closest(&self, p: &Point3, max_distance: f64) -> Option<Correspondence>;
    /// Projection of `p` onto face `face` — its exact surface, with the trim fallback —
    /// used between re-assignments while the pose changes little.
    fn project_onto_face(&self, face: u32, p: &Point3) -> Correspondence;
    /// Number of faces.
    fn face_count(&self) -> usize;
}
