//! Helpers shared by the integration tests of `mesometry-core`: tolerance assertions,
//! seeded random numbers, random rigid frames (built independently of
//! [`mesometry_core::Placement`]'s own transforms) and worst-error bookkeeping.
//!
//! Each test file includes it with `mod common;`; not every file uses every helper.
#![allow(dead_code)]

use mesometry_core::{Placement, Point3, Vector3};
use nalgebra::{Matrix3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Machine epsilon of f64, the unit of every rounding-error budget.
pub const EPS: f64 = f64::EPSILON;

/// Tolerance for a quantity computed with about `ops` rounded operations on values of
/// magnitude `scale`: each operation contributes at most ε·scale (standard forward error
/// bound), and `headroom` covers the constant factors the bound leaves out.
pub fn rounding_tol(scale: f64, ops: f64, headroom: f64) -> f64 {
    ops * headroom * EPS * scale
}

/// Panics with `what`, both values, their difference and the tolerance unless
/// `|a − b| ≤ tol` (NaN never passes).
#[track_caller]
pub fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    let d = (a - b).abs();
    assert!(d <= tol, "{what}: {a} vs {b} differ by {d:e} > tol {tol:e}");
}

/// Vector version of [`assert_close`] on the Euclidean norm of the difference.
#[track_caller]
pub fn assert_close_vec(a: &Vector3, b: &Vector3, tol: f64, what: &str) {
    let d = (a - b).norm();
    assert!(d <= tol, "{what}: {a:?} vs {b:?} differ by {d:e} > tol {tol:e}");
}

/// Point version of [`assert_close`] on the Euclidean distance.
#[track_caller]
pub fn assert_close_point(a: &Point3, b: &Point3, tol: f64, what: &str) {
    let d = (a - b).norm();
    assert!(d <= tol, "{what}: {a:?} vs {b:?} differ by {d:e} > tol {tol:e}");
}

/// Panics unless every component is finite.
#[track_caller]
pub fn assert_finite(values: &[f64], what: &str) {
    assert!(values.iter().all(|x| x.is_finite()), "{what}: non-finite value in {values:?}");
}

/// A reproducible random-number generator for test `seed`.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Uniform in `[lo, hi)`.
pub fn uniform(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Log-uniform in `[lo, hi)`, both positive: every order of magnitude equally likely.
pub fn log_uniform(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + (hi.ln() - lo.ln()) * rng.random::<f64>()).exp()
}

/// A uniformly distributed rotation (Shoemake's subgroup algorithm for a uniform unit
/// quaternion from three uniforms).
pub fn random_rotation(rng: &mut impl Rng) -> Matrix3<f64> {
    rotation_from_uniforms(rng.random(), rng.random(), rng.random())
}

/// The rotation Shoemake's algorithm makes of three uniforms in [0, 1) (uniformly
/// distributed over rotations when they are); for proptest strategies.
pub fn rotation_from_uniforms(u1: f64, u2: f64, u3: f64) -> Matrix3<f64> {
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = nalgebra::Quaternion::new(b * (tau * u3).cos(), a * (tau * u2).sin(), a * (tau * u2).cos(), b * (tau * u3).sin());
    UnitQuaternion::from_quaternion(q).to_rotation_matrix().into_inner()
}

/// Uniform point in the cube `[−half, half]³`.
pub fn random_in_cube(rng: &mut impl Rng, half: f64) -> Vector3 {
    Vector3::new(uniform(rng, -half, half), uniform(rng, -half, half), uniform(rng, -half, half))
}

/// Uniform unit vector.
pub fn random_unit_vector(rng: &mut impl Rng) -> Vector3 {
    random_rotation(rng).column(2).into_owned()
}

/// A rigid frame kept as a rotation matrix and an origin: local → global is
/// `origin + rot·l`, and global → local `rotᵀ·(p − origin)`. The test's own transform, so
/// that results do not rest on [`Placement`]'s.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    /// Columns: local x, y, z axes in global coordinates.
    pub rot: Matrix3<f64>,
    /// Local origin in global coordinates.
    pub origin: Point3,
}

impl Frame {
    /// The global frame, shifted to `origin`.
    pub fn axis_aligned(origin: Point3) -> Self {
        Frame { rot: Matrix3::identity(), origin }
    }

    /// A uniformly random rotation about a random origin in `[−origin_half, origin_half]³`.
    pub fn random(rng: &mut impl Rng, origin_half: f64) -> Self {
        Frame { rot: random_rotation(rng), origin: Point3::from(random_in_cube(rng, origin_half)) }
    }

    /// Local coordinates → global point.
    pub fn to_global(self, l: &Vector3) -> Point3 {
        self.origin + self.rot * l
    }

    /// Global point → local coordinates.
    pub fn to_local(self, p: &Point3) -> Vector3 {
        self.rot.transpose() * (p - self.origin)
    }

    /// Local vector → global vector.
    pub fn vec_to_global(&self, v: &Vector3) -> Vector3 {
        self.rot * v
    }

    /// Global vector → local vector.
    pub fn vec_to_local(&self, v: &Vector3) -> Vector3 {
        self.rot.transpose() * v
    }

    /// The same frame as a [`Placement`] (axis = local z, reference direction = local x).
    pub fn placement(&self) -> Placement {
        Placement::try_new(self.origin, self.rot.column(2).into_owned(), self.rot.column(0).into_owned())
            .expect("a rotation's columns make a valid placement")
    }
}

/// The largest value of one error measure seen so far, with a description of where.
#[derive(Debug, Clone)]
pub struct Worst {
    /// What is measured (printed).
    pub what: &'static str,
    /// Largest value so far.
    pub value: f64,
    /// Where it occurred.
    pub at: String,
}

impl Worst {
    /// A fresh record (value 0).
    pub fn new(what: &'static str) -> Self {
        Worst { what, value: 0.0, at: String::new() }
    }

    /// Records `value` if it is the largest so far; `at` is only formatted then.
    pub fn update(&mut self, value: f64, at: impl FnOnce() -> String) {
        if value > self.value || value.is_nan() {
            self.value = value;
            self.at = at();
        }
    }
}

impl std::fmt::Display for Worst {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:<34} {:>10.3e}  {}", self.what, self.value, self.at)
    }
}
