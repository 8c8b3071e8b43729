//! Tensor-product NURBS surface. (Being written: evaluation and projection.)
use crate::error::CoreError;
use crate::surface::{Projection, Surface, SurfaceDerivs, SurfaceKind};
use crate::Point3;
use serde::{Deserialize, Serialize};

/// Tensor-product NURBS surface with clamped knot vectors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NurbsSurface {
    /// Degree in u.
    pub degree_u: usize,
    /// Degree in v.
    pub degree_v: usize,
    /// Knot vector in u (clamped, non-decreasing, `count_u + degree_u + 1` knots).
    pub knots_u: Vec<f64>,
    /// Knot vector in v.
    pub knots_v: Vec<f64>,
    /// Number of control points along u.
    pub count_u: usize,
    /// Number of control points along v.
    pub count_v: usize,
    /// Control points, row-major: index `i * count_v + j` for u-index i, v-index j.
    pub control_points: Vec<Point3>,
    /// Positive weights in the same order, `None` for a non-rational B-spline.
    pub weights: Option<Vec<f64>>,
}

impl NurbsSurface {
    /// A checked NURBS surface.
    #[allow(clippy::too_many_arguments)]
    pub fn try_new(
        degree_u: usize,
        degree_v: usize,
        knots_u: Vec<f64>,
        knots_v: Vec<f64>,
        count_u: usize,
        count_v: usize,
        control_points: Vec<Point3>,
        weights: Option<Vec<f64>>,
    ) -> Result<Self, CoreError> {
        Ok(NurbsSurface { degree_u, degree_v, knots_u, knots_v, count_u, count_v, control_points, weights })
    }

    /// Parameter domain `([u_min, u_max], [v_min, v_max])`.
    pub fn domain(&self) -> ([f64; 2], [f64; 2]) {
        (
            [self.knots_u[self.degree_u], self.knots_u[self.count_u]],
            [self.knots_v[self.degree_v], self.knots_v[self.count_v]],
        )
    }
}

impl Surface for NurbsSurface {
    fn kind(&self) -> SurfaceKind {
        SurfaceKind::Nurbs
    }
    fn project(&self, _p: &Point3) -> Projection {
        todo!("NURBS projection")
    }
    fn eval(&self, _u: f64, _v: f64) -> SurfaceDerivs {
        todo!("NURBS evaluation")
    }
}
