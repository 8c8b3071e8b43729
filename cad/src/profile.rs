//! 2-D mask profiles: closed loops of lines, circular arcs and planar B-spline curves in
//! the x–y plane (µm), each edge with its own sidewall draft angle and feature label.
//! A LIGA part is drawn as such a mask and extruded.
use serde::{Deserialize, Serialize};

/// One boundary segment of a profile loop, in the x–y plane (µm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ProfileSegment {
    /// Straight segment.
    Line {
        /// Start point.
        from: [f64; 2],
        /// End point.
        to: [f64; 2],
    },
    /// Circular arc `center + radius·(cos θ, sin θ)`, θ from `start_angle` through
    /// `start_angle + sweep` (radians; negative sweep runs clockwise).
    Arc {
        /// Centre.
        center: [f64; 2],
        /// Radius, > 0.
        radius: f64,
        /// Start angle, radians.
        start_angle: f64,
        /// Signed sweep, radians, 0 < |sweep| ≤ 2π.
        sweep: f64,
    },
    /// Planar clamped B-spline (NURBS when `weights` is given) curve.
    Spline {
        /// Degree ≥ 1.
        degree: usize,
        /// Clamped knot vector, `control_points.len() + degree + 1` knots.
        knots: Vec<f64>,
        /// Control points.
        control_points: Vec<[f64; 2]>,
        /// Positive weights, one per control point, `None` for non-rational.
        weights: Option<Vec<f64>>,
    },
}

/// A profile segment with the properties of the sidewall it becomes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProfileEdge {
    /// The segment.
    pub segment: ProfileSegment,
    /// Sidewall draft in degrees: positive tilts the wall away from the material going
    /// up (+z), i.e. the top outline lies `thickness·tan(draft)` outside the bottom one,
    /// measured from the material. 0 = vertical wall.
    #[serde(default)]
    pub draft_deg: f64,
    /// Feature name of the sidewall face (e.g. `inner hub`).
    #[serde(default)]
    pub feature: Option<String>,
}

impl ProfileEdge {
    /// A vertical-walled edge with an optional feature label.
    pub fn new(segment: ProfileSegment, feature: Option<&str>) -> Self {
        ProfileEdge { segment, draft_deg: 0.0, feature: feature.map(str::to_owned) }
    }

    /// Sets the draft (builder style).
    pub fn with_draft(mut self, draft_deg: f64) -> Self {
        self.draft_deg = draft_deg;
        self
    }
}

/// A closed loop of edges, each starting where the previous one ends. Orientation is
/// free: extrusion decides from nesting which loops bound material from outside
/// (outer boundaries) and which are holes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ProfileLoop {
    /// The edges in order.
    pub edges: Vec<ProfileEdge>,
}

/// A mask profile: one outer loop and any number of hole loops (and islands).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Profile {
    /// The loops.
    pub loops: Vec<ProfileLoop>,
}
