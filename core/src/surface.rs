//! The [`Surface`] trait: exact projection and parametric evaluation, and the closed set
//! of surface types a [`crate::Model`] is made of.
use crate::shape::{Cone, Cylinder, NurbsSurface, Plane, Sphere, Torus};
use crate::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Which primitive a surface is; lets callers take fast paths without downcasting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceKind {
    /// Infinite plane.
    Plane,
    /// Infinite circular cylinder.
    Cylinder,
    /// One nappe of an infinite circular cone.
    Cone,
    /// Sphere.
    Sphere,
    /// Ring torus.
    Torus,
    /// Tensor-product NURBS (B-spline when all weights are equal).
    Nurbs,
}

/// The result of projecting a point onto an (unbounded) surface: its foot point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Nearest point of the surface to the query point (µm).
    pub foot_point: Point3,
    /// Unit normal of the surface at the foot point, in the surface's natural orientation
    /// (`S_u × S_v` normalised, which for the analytic primitives points away from the
    /// axis / centre, or along the plane's axis). A [`crate::Face`] may reverse it.
    pub normal: Vector3,
    /// Surface parameters of the foot point.
    pub uv: [f64; 2],
    /// Signed distance `(p − foot_point) · normal`; its absolute value is the distance.
    pub signed_distance: f64,
}

/// A surface point with its first and second partial derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceDerivs {
    /// S(u, v).
    pub point: Point3,
    /// ∂S/∂u.
    pub du: Vector3,
    /// ∂S/∂v.
    pub dv: Vector3,
    /// ∂²S/∂u².
    pub duu: Vector3,
    /// ∂²S/∂u∂v.
    pub duv: Vector3,
    /// ∂²S/∂v².
    pub dvv: Vector3,
}

impl SurfaceDerivs {
    /// Unit normal `S_u × S_v / |S_u × S_v|`, `None` where the surface is singular.
    pub fn normal(&self) -> Option<Vector3> {
        let n = self.du.cross(&self.dv);
        let l = n.norm();
        (l > 0.0 && l.is_finite()).then(|| n / l)
    }
}

/// An exact, unbounded surface. Queries are in the frame the surface is defined in; poses
/// are applied by callers.
///
/// The trait is object safe: `&dyn Surface` works wherever a concrete type does.
pub trait Surface: Send + Sync + std::fmt::Debug {
    /// Which primitive this is.
    fn kind(&self) -> SurfaceKind;
    /// The global foot point of `p` on the surface.
    fn project(&self, p: &Point3) -> Projection;
    /// S and its first and second derivatives at (u, v).
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs;
    /// The period of `u` if the surface is closed in u (2π for angles), else `None`.
    fn u_period(&self) -> Option<f64> {
        None
    }
    /// The period of `v` if the surface is closed in v, else `None`.
    fn v_period(&self) -> Option<f64> {
        None
    }
    /// Signed distance from `p` to the surface (see [`Projection::signed_distance`]).
    fn signed_distance(&self, p: &Point3) -> f64 {
        self.project(p).signed_distance
    }
    /// S(u, v) only.
    fn point_at(&self, u: f64, v: f64) -> Point3 {
        self.eval(u, v).point
    }
    /// Unit normal at (u, v) in the natural orientation, `None` at a singular point.
    fn normal_at(&self, u: f64, v: f64) -> Option<Vector3> {
        self.eval(u, v).normal()
    }
}

/// Every surface type a model can hold. It is an enum, not a trait object, so that the
/// model file round-trips exactly and hot loops dispatch without virtual calls; it
/// implements [`Surface`] by delegation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum SurfaceGeometry {
    /// A plane.
    Plane(Plane),
    /// A cylinder.
    Cylinder(Cylinder),
    /// A cone.
    Cone(Cone),
    /// A sphere.
    Sphere(Sphere),
    /// A torus.
    Torus(Torus),
    /// A NURBS surface.
    Nurbs(NurbsSurface),
}

macro_rules! dispatch {
    ($self:ident, $s:ident => $e:expr) => {
        match $self {
            SurfaceGeometry::Plane($s) => $e,
            SurfaceGeometry::Cylinder($s) => $e,
            SurfaceGeometry::Cone($s) => $e,
            SurfaceGeometry::Sphere($s) => $e,
            SurfaceGeometry::Torus($s) => $e,
            SurfaceGeometry::Nurbs($s) => $e,
        }
    };
}

impl SurfaceGeometry {
    /// The surface as a trait object.
    pub fn as_surface(&self) -> &dyn Surface {
        dispatch!(self, s => s)
    }
}

impl Surface for SurfaceGeometry {
    fn kind(&self) -> SurfaceKind {
        dispatch!(self, s => s.kind())
    }
    fn project(&self, p: &Point3) -> Projection {
        dispatch!(self, s => s.project(p))
    }
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        dispatch!(self, s => s.eval(u, v))
    }
    fn u_period(&self) -> Option<f64> {
        dispatch!(self, s => s.u_period())
    }
    fn v_period(&self) -> Option<f64> {
        dispatch!(self, s => s.v_period())
    }
}

macro_rules! from_shape {
    ($($t:ident),*) => {$(
        impl From<$t> for SurfaceGeometry {
            fn from(s: $t) -> Self { SurfaceGeometry::$t(s) }
        }
    )*};
}
from_shape!(Plane, Cylinder, Cone, Sphere, Torus);
impl From<NurbsSurface> for SurfaceGeometry {
    fn from(s: NurbsSurface) -> Self {
        SurfaceGeometry::Nurbs(s)
    }
}
