//! Per-face wall angle: a robust least-squares fit of the face's points, the fitted wall's
//! outward normal, its signed angle to the part axis, and the standard uncertainty of that
//! angle propagated from the fit residuals through the linearised surface model.
//!
//! # Why not the fits' scalar sigmas
//! `PlaneFit::normal_sigma_rad` and `ConeFit::direction_sigma_rad`/`half_angle_sigma`
//! describe a whole normal or axis. The sidewall angle is one direction of it — the tilt of
//! the wall about its horizontal tangent — and on the faces of a LIGA part the other
//! directions are much less well determined: a gear-flank facet is ~2 µm wide and 150 µm
//! tall, so its normal's rotation about the vertical is ill-defined while its tilt is
//! not; on a partial arc (a 60° hub arc, a 90° fillet) the cone's axis tilt and half angle
//! are strongly anti-correlated while the local wall angle is not. Taking those sigmas in
//! quadrature overstates the angle's uncertainty by up to an order of magnitude. Here the
//! angle's variance is `σ²·gᵀ(XᵀX)⁻¹g`: `X` the Jacobian of the residuals with respect to
//! the surface's parameters (for a plane: offset and two tilts; for a cone: radius, half
//! angle, axis shift and axis tilt; for a cylinder the same without the half angle), `g`
//! the gradient of the wall angle at the evaluation point, `σ²` the residual variance with
//! `n − p` degrees of freedom. This is the Gauss-Newton covariance of the fit itself,
//! evaluated for the one quantity reported.
use mesometry_core::fit::{fit_cone, fit_cone_from, fit_cylinder, fit_plane, ConeStart};
use mesometry_core::{CoreError, Point3, Vector3};
use nalgebra::{SMatrix, SVector};

/// Which fit measured a wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallFit {
    /// Least-squares plane.
    Plane,
    /// Least-squares cone.
    Cone,
    /// Least-squares cylinder (the cone fit failed).
    Cylinder,
}

/// The angle of one wall and what it was measured from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WallEstimate {
    /// Signed wall angle to the axis (rad): positive = tilts away from the material going up.
    pub angle: f64,
    /// Statistical standard uncertainty of `angle` (rad).
    pub u_fit: f64,
    /// Fitted outward unit normal at the evaluation point.
    pub normal_out: Vector3,
    /// Points used after trimming.
    pub n_used: usize,
    /// RMS residual of the final fit (µm).
    pub rms: f64,
    /// Height spanned by the used points along the axis (µm).
    pub height: f64,
    /// The fit used.
    pub fit: WallFit,
}

/// Residuals beyond this many robust standard deviations (1.4826·MAD) of the median are
/// rejected before refitting: 3.5σ keeps 99.95 % of Gaussian noise (the trimming then
/// biases nothing measurably) and removes points assigned to the wrong face at face edges.
pub(crate) const TRIM_K: f64 = 3.5;
/// Refits after trimming at most this often.
const MAX_REFITS: usize = 3;

fn median(v: &mut [f64]) -> f64 {
    let m = v.len() / 2;
    let (_, x, _) = v.select_nth_unstable_by(m, f64::total_cmp);
    *x
}

/// Median and robust standard deviation (1.4826·MAD) of `r`.
pub(crate) fn robust_location_scale(r: &[f64]) -> (f64, f64) {
    if r.is_empty() {
        return (0.0, 0.0);
    }
    let mut v = r.to_vec();
    let med = median(&mut v);
    for x in &mut v {
        *x = (*x - med).abs();
    }
    (med, 1.4826 * median(&mut v))
}

/// The points whose residual lies within [`TRIM_K`] robust sigmas of the median, or `None`
/// when none is rejected. The threshold never falls below 1 nm so that exact synthetic
/// data (MAD ≈ 0) is not trimmed on rounding noise.
fn trim(points: &[Point3], residuals: &[f64]) -> Option<Vec<Point3>> {
    let (med, s) = robust_location_scale(residuals);
    let thr = (TRIM_K * s).max(1e-3);
    let kept: Vec<Point3> = points
        .iter()
        .zip(residuals)
        .filter(|(_, r)| (**r - med).abs() <= thr)
        .map(|(p, _)| *p)
        .collect();
    (kept.len() < points.len()).then_some(kept)
}

/// Fits with `fit`, trims residual outliers and refits (at most [`MAX_REFITS`] times).
fn robust_fit<F>(
    points: &[Point3],
    min_points: usize,
    fit: impl Fn(&[Point3]) -> Result<F, CoreError>,
    residuals: impl Fn(&F) -> &[f64],
) -> Result<(F, Vec<Point3>), CoreError> {
    let mut pts = points.to_vec();
    let mut f = fit(&pts)?;
    for _ in 0..MAX_REFITS {
        match trim(&pts, residuals(&f)) {
            Some(kept) if kept.len() >= min_points => {
                pts = kept;
                f = fit(&pts)?;
            }
            _ => break,
        }
    }
    Ok((f, pts))
}

fn centroid(points: &[Point3]) -> Point3 {
    let mut c = Vector3::zeros();
    for p in points {
        c += p.coords;
    }
    Point3::from(c / points.len() as f64)
}

/// `σ²·gᵀ(XᵀX)⁻¹g` for rows `x_i` of the Jacobian `X`; `None` when `XᵀX` is singular. The
/// columns are scaled to unit norm before the Cholesky factorisation so that columns of
/// very different magnitude (1 and a height of 100 µm) do not spoil the conditioning.
pub(crate) fn linear_variance<const P: usize>(
    rows: impl Iterator<Item = [f64; P]>,
    g: &[f64; P],
    sigma2: f64,
) -> Option<f64> {
    let mut m = SMatrix::<f64, P, P>::zeros();
    for r in rows {
        let x = SVector::<f64, P>::from_row_slice(&r);
        m += x * x.transpose();
    }
    let mut d = SVector::<f64, P>::zeros();
    for i in 0..P {
        let s = m[(i, i)];
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        d[i] = 1.0 / s.sqrt();
    }
    let scaled = SMatrix::<f64, P, P>::from_fn(|i, j| m[(i, j)] * d[i] * d[j]);
    let ch = scaled.cholesky()?;
    let gs = SVector::<f64, P>::from_fn(|i, _| g[i] * d[i]);
    let v = gs.dot(&ch.solve(&gs)) * sigma2;
    (v.is_finite() && v >= 0.0).then_some(v)
}

fn residual_variance(residuals: &[f64], params: usize) -> f64 {
    let dof = residuals.len().saturating_sub(params).max(1);
    residuals.iter().map(|r| r * r).sum::<f64>() / dof as f64
}

fn rms(residuals: &[f64]) -> f64 {
    (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len().max(1) as f64).sqrt()
}

fn height_span(points: &[Point3], axis: &Vector3) -> f64 {
    let (lo, hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let h = p.coords.dot(axis);
            (lo.min(h), hi.max(h))
        });
    hi - lo
}

/// Signed wall angle of outward unit normal `n` to `axis`: `−asin(n·axis)`.
pub(crate) fn wall_angle(n: &Vector3, axis: &Vector3) -> f64 {
    -(n.dot(axis).clamp(-1.0, 1.0)).asin()
}

/// A unit vector perpendicular to `a`.
fn any_perpendicular(a: &Vector3) -> Vector3 {
    let t = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    a.cross(&t).normalize()
}

/// A planar wall: robust [`fit_plane`], normal oriented like `orient` (the nominal outward
/// normal), angle to `axis`. The uncertainty is that of the tilt about the wall's
/// horizontal tangent `s = axis × n` in the model residual = offset + a·s + b·t
/// (t = n × s, the in-wall direction up the slope).
pub(crate) fn plane_wall(
    points: &[Point3],
    orient: &Vector3,
    axis: &Vector3,
    min_points: usize,
) -> Result<WallEstimate, CoreError> {
    let (fit, pts) = robust_fit(points, min_points, fit_plane, |f| &f.residuals)?;
    let n = if fit.normal.dot(orient) < 0.0 {
        -fit.normal
    } else {
        fit.normal
    };
    let angle = wall_angle(&n, axis);
    let sx = axis.cross(&n);
    let s = if sx.norm() > 1e-9 {
        sx.normalize()
    } else {
        any_perpendicular(&n)
    };
    let t = n.cross(&s);
    let c = centroid(&pts);
    let sigma2 = residual_variance(&fit.residuals, 3);
    let rows = pts.iter().map(|p| {
        let q = p - c;
        [1.0, q.dot(&s), q.dot(&t)]
    });
    let u_fit = linear_variance(rows, &[0.0, 0.0, 1.0], sigma2)
        .map(f64::sqrt)
        .unwrap_or(fit.normal_sigma_rad);
    Ok(WallEstimate {
        angle,
        u_fit,
        normal_out: n,
        n_used: pts.len(),
        rms: rms(&fit.residuals),
        height: height_span(&pts, axis),
        fit: WallFit::Plane,
    })
}

/// A cone (or cylinder, half angle 0) about an axis: the axis point, the unit axis
/// direction, the radius in the plane through the point ⟂ the axis, and the signed half
/// angle (the radius grows along `direction` when positive). The start of a
/// [`seeded_cone`] fit — typically the nominal surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConeSeed {
    /// A point of the axis.
    pub point: Point3,
    /// Unit axis direction.
    pub direction: Vector3,
    /// Radius in the plane through `point` ⟂ the axis (µm).
    pub radius: f64,
    /// Signed half angle (rad).
    pub half_angle: f64,
}

/// A least-squares cone from [`seeded_cone`].
#[derive(Debug, Clone, PartialEq)]
pub struct SeededConeFit {
    /// The fitted cone, its axis point nearest the points' centroid.
    pub cone: ConeSeed,
    /// Signed orthogonal residuals (+ away from the axis), in input order.
    pub residuals: Vec<f64>,
    /// Levenberg–Marquardt iterations used.
    pub iterations: usize,
}

/// Moves the axis point to the foot of the centroid, keeping the surface.
fn recentre(s: ConeSeed, centroid: &Point3) -> ConeSeed {
    let t = (centroid - s.point).dot(&s.direction);
    ConeSeed {
        point: s.point + s.direction * t,
        radius: s.radius + t * s.half_angle.tan(),
        ..s
    }
}

/// Orthogonal-distance least-squares cone from a close start (the nominal surface of a
/// measured face): [`mesometry_core::fit::fit_cone_from`] — Levenberg–Marquardt on the
/// residual `(ρ − r)·cos ψ − z·sin ψ`, regular at ψ = 0, so nominally cylindrical walls
/// need no special case — reported in the seed's orientation (the half angle is signed
/// along `seed.direction`). The library's [`fit_cone`] finds the same minimum without a
/// start, by searching the axis direction; with the nominal surface as start the search
/// is not needed. Errors when the points are too few, the seed or the fitted cone is
/// degenerate (|ψ| ≥ 60°, radius ≤ 0) or the iteration does not converge.
///
/// # Example
/// ```
/// use mesometry_core::{Point3, Vector3};
/// use mesometry_plugin_sidewall::wall::{seeded_cone, ConeSeed};
/// // A 60° arc of the wall r = 150 + z·tan 0.3° about z, from a cylinder start 1 µm off.
/// let t = 0.3_f64.to_radians().tan();
/// let pts: Vec<Point3> = (0..400)
///     .map(|i| {
///         let (a, z) = (i as f64 * 0.0026, (i * 37 % 150) as f64);
///         Point3::new((150.0 + z * t) * a.cos(), (150.0 + z * t) * a.sin(), z)
///     })
///     .collect();
/// let start = ConeSeed { point: Point3::origin(), direction: Vector3::z(), radius: 151.0, half_angle: 0.0 };
/// let fit = seeded_cone(&pts, &start).unwrap();
/// assert!((fit.cone.half_angle.to_degrees() - 0.3).abs() < 1e-9);
/// assert!(fit.residuals.iter().all(|r| r.abs() < 1e-9));
/// ```
pub fn seeded_cone(points: &[Point3], seed: &ConeSeed) -> Result<SeededConeFit, CoreError> {
    if points.len() < 7 {
        return Err(CoreError::InvalidInput(format!(
            "{} points cannot define a cone",
            points.len()
        )));
    }
    let valid = |s: &ConeSeed| {
        s.half_angle.abs() < 60f64.to_radians() && s.radius > 0.0 && s.radius.is_finite()
    };
    let dir = seed.direction.normalize();
    let s = recentre(
        ConeSeed {
            direction: dir,
            ..*seed
        },
        &centroid(points),
    );
    if !valid(&s) {
        return Err(CoreError::InvalidInput(
            "the seed cone is degenerate".into(),
        ));
    }
    let f = fit_cone_from(
        points,
        &ConeStart {
            point: s.point,
            direction: s.direction,
            radius_at_point: s.radius,
            half_angle: s.half_angle,
        },
    )?;
    // The library reports the direction of increasing radius; keep the seed's.
    let (direction, half_angle) = if f.direction.dot(&dir) < 0.0 {
        (-f.direction, -f.half_angle)
    } else {
        (f.direction, f.half_angle)
    };
    let cone = ConeSeed {
        point: f.point,
        direction,
        radius: f.radius_at_point,
        half_angle,
    };
    if !valid(&cone) {
        return Err(CoreError::InvalidGeometry(
            "the seeded cone fit ran to a degenerate cone".into(),
        ));
    }
    Ok(SeededConeFit {
        cone,
        residuals: f.residuals,
        iterations: f.iterations,
    })
}

/// A surface of revolution fitted to a wall: axis point and direction, signed half angle
/// (0 for a cylinder; the radius grows along `direction` when positive), the points used
/// and their residuals.
struct Revolved {
    point: Point3,
    direction: Vector3,
    half_angle: f64,
    radius: f64,
    fit: WallFit,
    points: Vec<Point3>,
    residuals: Vec<f64>,
    fallback_sigma: f64,
}

fn fit_revolved(
    points: &[Point3],
    seed: Option<&ConeSeed>,
    min_points: usize,
) -> Result<Revolved, CoreError> {
    if let Some(seed) = seed {
        let first = seeded_cone(points, seed);
        if let Ok(first) = first {
            let start = std::cell::Cell::new(first.cone);
            let fitted = robust_fit(
                points,
                min_points,
                |pts| {
                    let f = seeded_cone(pts, &start.get())?;
                    start.set(f.cone);
                    Ok(f)
                },
                |f| &f.residuals,
            );
            if let Ok((f, pts)) = fitted {
                return Ok(Revolved {
                    point: f.cone.point,
                    direction: f.cone.direction,
                    half_angle: f.cone.half_angle,
                    radius: f.cone.radius,
                    fit: WallFit::Cone,
                    fallback_sigma: f64::INFINITY,
                    points: pts,
                    residuals: f.residuals,
                });
            }
        }
    }
    let cone = robust_fit(points, min_points, fit_cone, |f| &f.residuals).and_then(|(f, pts)| {
        let ok = f.half_angle.is_finite()
            && f.half_angle.abs() < 1.0
            && f.direction.iter().all(|c| c.is_finite())
            && f.point.iter().all(|c| c.is_finite())
            && f.radius_at_point.is_finite();
        if ok {
            Ok((f, pts))
        } else {
            Err(CoreError::InvalidGeometry(
                "cone fit gave a degenerate cone".into(),
            ))
        }
    });
    match cone {
        Ok((f, pts)) => Ok(Revolved {
            point: f.point,
            direction: f.direction.normalize(),
            half_angle: f.half_angle,
            radius: f.radius_at_point,
            fit: WallFit::Cone,
            fallback_sigma: f.half_angle_sigma.hypot(f.direction_sigma_rad),
            points: pts,
            residuals: f.residuals,
        }),
        Err(_) => {
            let (f, pts) = robust_fit(points, min_points, fit_cylinder, |f| &f.residuals)?;
            Ok(Revolved {
                point: f.point,
                direction: f.direction.normalize(),
                half_angle: 0.0,
                radius: f.radius,
                fit: WallFit::Cylinder,
                fallback_sigma: f.direction_sigma_rad,
                points: pts,
                residuals: f.residuals,
            })
        }
    }
}

/// A wall on a cylinder or cone: robust [`seeded_cone`] from `seed` (the nominal surface),
/// or — without a seed or when that fails — robust [`fit_cone`] (or [`fit_cylinder`] when
/// the cone fit fails too), then the wall's outward normal `cos α·e − sin α·d` (e the radial direction, d
/// the axis towards increasing radius, α the half angle), oriented like the points'
/// `nominal_normals` (outward, one per point), at the
/// radial direction of the points' centroid. When the centroid lies near the fitted axis
/// (a face spanning most of a circle, where the centroid's radial direction is undefined)
/// the local wall angle is averaged over the points instead.
pub(crate) fn revolved_wall(
    points: &[Point3],
    nominal_normals: &[Vector3],
    seed: Option<&ConeSeed>,
    axis: &Vector3,
    min_points: usize,
) -> Result<WallEstimate, CoreError> {
    let rv = fit_revolved(points, seed, min_points)?;
    let d = rv.direction;
    let (sa, ca) = rv.half_angle.sin_cos();
    let c = centroid(&rv.points);
    let v = c - rv.point;
    let radial = v - d * v.dot(&d);
    let at_centroid = radial.norm() > 0.25 * rv.radius.abs().max(1e-9);
    let e_c = if radial.norm() > 1e-12 {
        radial.normalize()
    } else {
        any_perpendicular(&d)
    };
    let f_c = d.cross(&e_c);
    let away = |e: &Vector3| *e * ca - d * sa;
    // Outward = towards or away from the axis: decided point by point against the nominal
    // outward normals (a mean normal is ~0 on a full circle).
    let agreement: f64 = points
        .iter()
        .zip(nominal_normals)
        .map(|(p, n)| {
            let q = p - rv.point;
            let r = q - d * q.dot(&d);
            if r.norm() > 0.0 {
                away(&r.normalize()).dot(n)
            } else {
                0.0
            }
        })
        .sum();
    let sign = if agreement < 0.0 { -1.0 } else { 1.0 };
    let mut phis = Vec::with_capacity(rv.points.len());
    let mut ws = Vec::with_capacity(rv.points.len());
    for p in &rv.points {
        let q = p - rv.point;
        let w = q.dot(&d);
        let r = q - d * w;
        phis.push(r.dot(&f_c).atan2(r.dot(&e_c)));
        ws.push(w);
    }
    let w_mean = ws.iter().sum::<f64>() / ws.len().max(1) as f64;
    let (angle, normal_out, g_cos, g_sin) = if at_centroid {
        let n = away(&e_c) * sign;
        (wall_angle(&n, axis), n, 1.0, 0.0)
    } else {
        let mut a = 0.0;
        let (mut gc, mut gs) = (0.0, 0.0);
        for &phi in &phis {
            let (s, co) = phi.sin_cos();
            a += wall_angle(&(away(&(e_c * co + f_c * s)) * sign), axis);
            gc += co;
            gs += s;
        }
        let k = phis.len().max(1) as f64;
        (a / k, away(&e_c) * sign, gc / k, gs / k)
    };
    let u_fit = match rv.fit {
        WallFit::Cone => {
            // residual ≈ δρ + δα·w + δx(cos φ − 1) + δy sin φ + w(δa(cos φ − 1) + δb sin φ):
            // the wall slope at φ is δα + δa(cos φ − 1) + δb sin φ.
            let sigma2 = residual_variance(&rv.residuals, 6);
            let rows = ws.iter().zip(&phis).map(|(w, phi)| {
                let (s, co) = phi.sin_cos();
                let w = w - w_mean;
                [1.0, w, co - 1.0, s, w * (co - 1.0), w * s]
            });
            linear_variance(rows, &[0.0, 1.0, 0.0, 0.0, g_cos - 1.0, g_sin], sigma2)
        }
        _ => {
            // residual ≈ δρ + δx(cos φ − 1) + δy sin φ + w(δa cos φ + δb sin φ).
            let sigma2 = residual_variance(&rv.residuals, 5);
            let rows = ws.iter().zip(&phis).map(|(w, phi)| {
                let (s, co) = phi.sin_cos();
                let w = w - w_mean;
                [1.0, co - 1.0, s, w * co, w * s]
            });
            linear_variance(rows, &[0.0, 0.0, 0.0, g_cos, g_sin], sigma2)
        }
    };
    // A residual slope δ along the axis is a wall rotation δ·cos α along the generator.
    let u_fit = u_fit.map(|v| v.sqrt() * ca).unwrap_or(rv.fallback_sigma);
    Ok(WallEstimate {
        angle,
        u_fit,
        normal_out,
        n_used: rv.points.len(),
        rms: rms(&rv.residuals),
        height: height_span(&rv.points, axis),
        fit: rv.fit,
    })
}

/// A datum plane fitted robustly to a top or bottom face whose points may include the
/// upper or lower ends of walls (an as-built part thicker than drawn: the wall points
/// beyond the nominal top are nearest to the top face). The densest 1 µm band of heights
/// along `orient` seeds the fit (the datum face is flat, contaminating wall points are
/// spread over the excess height); the plane is then refitted to every point within
/// [`TRIM_K`] robust sigmas of it until the selection no longer changes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DatumPlane {
    /// Outward unit normal (oriented like `orient`).
    pub normal: Vector3,
    /// Per-component standard uncertainty of the normal's tilt (rad): the larger of the
    /// two in-plane tilt sigmas.
    pub tilt_sigma: f64,
    /// Points used.
    pub n_used: usize,
    /// RMS residual (µm).
    pub rms: f64,
}

/// Width of the height band that seeds a datum fit (µm) and the half-width of the first
/// selection around its centre.
const SEED_BAND: f64 = 1.0;
const SEED_HALF_WIDTH: f64 = 2.0;

pub(crate) fn datum_plane(points: &[Point3], orient: &Vector3) -> Result<DatumPlane, CoreError> {
    if points.len() < 3 {
        return Err(CoreError::InvalidInput(format!(
            "{} points cannot define a plane",
            points.len()
        )));
    }
    let mut h: Vec<f64> = points.iter().map(|p| p.coords.dot(orient)).collect();
    let mut sorted = h.clone();
    sorted.sort_unstable_by(f64::total_cmp);
    let (mut best, mut best_i, mut j) = (0usize, 0usize, 0usize);
    for i in 0..sorted.len() {
        while sorted[i] - sorted[j] > SEED_BAND {
            j += 1;
        }
        if i + 1 - j > best {
            best = i + 1 - j;
            best_i = i;
        }
    }
    let centre = 0.5 * (sorted[best_i] + sorted[best_i + 1 - best]);
    let mut sel: Vec<bool> = h
        .iter()
        .map(|x| (x - centre).abs() <= SEED_HALF_WIDTH)
        .collect();
    let pick = |sel: &[bool]| -> Vec<Point3> {
        points
            .iter()
            .zip(sel)
            .filter(|(_, s)| **s)
            .map(|(p, _)| *p)
            .collect()
    };
    let mut pts = pick(&sel);
    if pts.len() < 3 {
        sel = vec![true; points.len()];
        pts = points.to_vec();
    }
    let mut fit = fit_plane(&pts)?;
    for _ in 0..8 {
        for (hi, p) in h.iter_mut().zip(points) {
            *hi = (p - fit.point).dot(&fit.normal);
        }
        let chosen: Vec<f64> = h
            .iter()
            .zip(&sel)
            .filter(|(_, s)| **s)
            .map(|(r, _)| *r)
            .collect();
        let (_, s) = robust_location_scale(&chosen);
        let thr = (TRIM_K * s).max(1e-3);
        let new_sel: Vec<bool> = h.iter().map(|r| r.abs() <= thr).collect();
        if new_sel == sel || new_sel.iter().filter(|s| **s).count() < 3 {
            break;
        }
        sel = new_sel;
        pts = pick(&sel);
        fit = fit_plane(&pts)?;
    }
    let n = if fit.normal.dot(orient) < 0.0 {
        -fit.normal
    } else {
        fit.normal
    };
    let s = any_perpendicular(&n);
    let t = n.cross(&s);
    let c = centroid(&pts);
    let sigma2 = residual_variance(&fit.residuals, 3);
    let var = |g: [f64; 3]| {
        let rows = pts.iter().map(|p| {
            let q = p - c;
            [1.0, q.dot(&s), q.dot(&t)]
        });
        linear_variance(rows, &g, sigma2)
    };
    let tilt_sigma = match (var([0.0, 1.0, 0.0]), var([0.0, 0.0, 1.0])) {
        (Some(a), Some(b)) => a.max(b).sqrt(),
        _ => fit.normal_sigma_rad,
    };
    Ok(DatumPlane {
        normal: n,
        tilt_sigma,
        n_used: pts.len(),
        rms: rms(&fit.residuals),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Points on a planar wall of width `width` and height `height` whose outward normal
    /// is +x tilted by `draft` (positive = tilts away from the material going up: the
    /// normal gets a −z component), with Gaussian noise `sigma` along the normal.
    fn plane_wall_points(
        draft: f64,
        width: f64,
        height: f64,
        n: usize,
        sigma: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Point3> {
        let normal = Vector3::new(draft.cos(), 0.0, -draft.sin());
        let up = Vector3::new(draft.sin(), 0.0, draft.cos()); // in the wall, going up
        (0..n)
            .map(|_| {
                let (s, t) = (rng.random::<f64>() * width, rng.random::<f64>() * height);
                Point3::new(5.0, 0.0, 0.0)
                    + Vector3::y() * s
                    + up * t
                    + normal * (sigma * gauss(rng))
            })
            .collect()
    }

    /// Points on an arc of a drafted wall of revolution about +z: radius `r0` at z = 0,
    /// angular range `[a0, a0 + sweep]`, height `height`; `bore` = material outside
    /// (outward normal towards the axis). Positive draft tilts the wall away from the
    /// material going up: the radius grows with z for a hub (material inside), shrinks for a
    /// bore.
    #[allow(clippy::too_many_arguments)]
    fn arc_wall_points(
        r0: f64,
        draft: f64,
        bore: bool,
        a0: f64,
        sweep: f64,
        height: f64,
        n: usize,
        sigma: f64,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<Point3>, Vec<Vector3>) {
        let slope = if bore { -draft.tan() } else { draft.tan() };
        let mut pts = Vec::with_capacity(n);
        let mut normals = Vec::with_capacity(n);
        for _ in 0..n {
            let (a, z) = (
                a0 + rng.random::<f64>() * sweep,
                rng.random::<f64>() * height,
            );
            let e = Vector3::new(a.cos(), a.sin(), 0.0);
            // Normal away from the axis of the surface r(z) = r0 + slope·z.
            let away = (e - Vector3::z() * slope).normalize();
            let p = Point3::new(0.0, 0.0, z) + e * (r0 + slope * z) + away * (sigma * gauss(rng));
            pts.push(p);
            normals.push(if bore { -away } else { away });
        }
        (pts, normals)
    }

    /// A start like a nominal surface: a cylinder 1 µm off in radius, its axis 0.2° off
    /// the true one and shifted 0.5 µm.
    fn nominal_like(r: f64) -> ConeSeed {
        let t = 0.2_f64.to_radians();
        ConeSeed {
            point: Point3::new(0.5, 0.0, 0.0),
            direction: Vector3::new(t.sin(), 0.0, t.cos()),
            radius: r + 1.0,
            half_angle: 0.0,
        }
    }

    #[test]
    fn seeded_cone_agrees_with_the_library_cone_fit() {
        // Same L2 objective, independent algorithms: the same minimum.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (pts, _) = arc_wall_points(
            150.0,
            0.3_f64.to_radians(),
            false,
            0.2,
            1.0,
            150.0,
            2000,
            0.2,
            &mut rng,
        );
        let s = seeded_cone(&pts, &nominal_like(150.0)).unwrap();
        let l = fit_cone(&pts).unwrap();
        let (sd, ld) = (s.cone.direction * s.cone.half_angle.signum(), l.direction);
        assert!(sd.angle(&ld) < 1e-7, "axis {sd} vs {ld}");
        assert!((s.cone.half_angle.abs() - l.half_angle).abs() < 1e-8);
        let ss: f64 = s.residuals.iter().map(|r| r * r).sum();
        let ls: f64 = l.residuals.iter().map(|r| r * r).sum();
        assert!((ss - ls).abs() <= 1e-9 * ls, "{ss} vs {ls}");
        assert!(s.iterations < 20, "{} iterations", s.iterations);
    }

    /// Mean and standard deviation of the estimates, and the mean reported u_fit.
    fn monte_carlo(
        trials: usize,
        mut one: impl FnMut(&mut ChaCha8Rng) -> WallEstimate,
    ) -> (f64, f64, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let est: Vec<WallEstimate> = (0..trials).map(|_| one(&mut rng)).collect();
        let n = trials as f64;
        let mean = est.iter().map(|e| e.angle).sum::<f64>() / n;
        let sd = (est.iter().map(|e| (e.angle - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let u = est.iter().map(|e| e.u_fit).sum::<f64>() / n;
        (mean, sd, u)
    }

    // Tolerances of the Monte-Carlo checks: with T trials the sample standard deviation
    // has a relative standard error 1/√(2(T−1)) (5 % for T = 200), so its ratio to the
    // propagated σ must lie within ±20 % (4 standard errors); the mean of T estimates has
    // standard error sd/√T, checked at 4 of them.
    const TRIALS: usize = 200;

    #[test]
    fn plane_wall_angle_and_sigma_match_monte_carlo() {
        let draft = 0.3_f64.to_radians();
        let axis = Vector3::z();
        // A narrow facet (2 µm × 150 µm) — the gear flank case — and a wide wall.
        for width in [2.0, 100.0] {
            let (mean, sd, u) = monte_carlo(TRIALS, |rng| {
                let pts = plane_wall_points(draft, width, 150.0, 150, 0.2, rng);
                plane_wall(&pts, &Vector3::x(), &axis, 30).unwrap()
            });
            assert!(
                (mean - draft).abs() < 4.0 * sd / (TRIALS as f64).sqrt(),
                "width {width}: mean {mean} vs {draft}"
            );
            assert!(
                (sd / u - 1.0).abs() < 0.2,
                "width {width}: Monte-Carlo sd {sd} vs propagated {u}"
            );
            // Closed form for a uniform height distribution: σ/(√n·h/√12).
            let closed = 0.2 / ((150.0_f64).sqrt() * 150.0 / 12f64.sqrt());
            assert!(
                (u / closed - 1.0).abs() < 0.2,
                "width {width}: u {u} vs closed form {closed}"
            );
        }
    }

    #[test]
    fn arc_wall_angle_and_sigma_match_monte_carlo() {
        let axis = Vector3::z();
        // (radius, sweep, bore, draft): a 60° outer-hub arc, a 90° fillet of radius 10, a
        // half bore, a full circle (the centroid is on the axis: averaged local angle).
        let cases = [
            (150.0, 60f64.to_radians(), false, 0.3_f64),
            (10.0, 90f64.to_radians(), false, 0.3),
            (100.0, 128f64.to_radians(), true, 0.4),
            (100.0, std::f64::consts::TAU, true, -0.2),
        ];
        for (r, sweep, bore, d) in cases {
            let draft = d.to_radians();
            let (mean, sd, u) = monte_carlo(TRIALS, |rng| {
                let (pts, orient) =
                    arc_wall_points(r, draft, bore, 0.3, sweep, 150.0, 1500, 0.2, rng);
                revolved_wall(&pts, &orient, Some(&nominal_like(r)), &axis, 30).unwrap()
            });
            assert!(
                (mean - draft).abs() < 4.0 * sd / (TRIALS as f64).sqrt() + 1e-9,
                "r {r} sweep {sweep}: mean {} vs {d}",
                mean.to_degrees()
            );
            assert!(
                (sd / u - 1.0).abs() < 0.2,
                "r {r} sweep {sweep}: Monte-Carlo sd {sd} vs propagated {u}"
            );
        }
    }

    #[test]
    fn exact_walls_give_the_exact_angle() {
        // No noise: the fits are exact, the angle is the injected one to rounding.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pts = plane_wall_points(-0.2_f64.to_radians(), 50.0, 150.0, 300, 0.0, &mut rng);
        let e = plane_wall(&pts, &Vector3::x(), &Vector3::z(), 30).unwrap();
        assert!(
            (e.angle.to_degrees() + 0.2).abs() < 1e-9,
            "{}",
            e.angle.to_degrees()
        );
        let (pts, orient) = arc_wall_points(
            150.0,
            0.3_f64.to_radians(),
            false,
            1.0,
            1.0,
            150.0,
            800,
            0.0,
            &mut rng,
        );
        let e =
            revolved_wall(&pts, &orient, Some(&nominal_like(150.0)), &Vector3::z(), 30).unwrap();
        assert!(
            (e.angle.to_degrees() - 0.3).abs() < 1e-6,
            "{}",
            e.angle.to_degrees()
        );
    }

    #[test]
    fn unseeded_walls_use_the_library_fits() {
        // Without a seed the library cone fit runs from scratch (noisy data: it converges).
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let draft = 0.3_f64.to_radians();
        let (pts, orient) =
            arc_wall_points(150.0, draft, false, 1.0, 1.0, 150.0, 800, 0.2, &mut rng);
        let e = revolved_wall(&pts, &orient, None, &Vector3::z(), 30).unwrap();
        assert_eq!(e.fit, WallFit::Cone);
        assert!(
            (e.angle - draft).abs() < 4.0 * e.u_fit,
            "{} ± {}",
            e.angle.to_degrees(),
            e.u_fit.to_degrees()
        );
    }

    #[test]
    fn outliers_are_trimmed() {
        // 2 % of the points 3 µm off the wall near its foot would tilt a plain fit by
        // ~0.02°; after trimming the angle is within noise of the truth.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let draft = 0.1_f64.to_radians();
        let mut pts = plane_wall_points(draft, 50.0, 150.0, 2000, 0.2, &mut rng);
        for p in pts.iter_mut().take(40) {
            p.z = 5.0 * rng.random::<f64>();
            p.x = 5.0 + 3.0;
        }
        let e = plane_wall(&pts, &Vector3::x(), &Vector3::z(), 30).unwrap();
        assert!(e.n_used <= 1960, "{} points kept", e.n_used);
        assert!(
            (e.angle - draft).abs() < 4.0 * e.u_fit,
            "{} vs {}",
            e.angle.to_degrees(),
            draft.to_degrees()
        );
    }

    #[test]
    fn datum_plane_ignores_wall_ends() {
        // A tilted top (0.05°) with 40 % extra points spread over 11 µm below it (wall
        // points beyond the nominal top): the normal is recovered.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let tilt = 0.05_f64.to_radians();
        let n = Vector3::new(tilt.sin(), 0.0, tilt.cos());
        let mut pts = Vec::new();
        for _ in 0..5000 {
            let (x, y) = (
                rng.random::<f64>() * 600.0 - 300.0,
                rng.random::<f64>() * 600.0 - 300.0,
            );
            let z = 161.0 - (n.x * x) / n.z + 0.2 * gauss(&mut rng);
            pts.push(Point3::new(x, y, z));
        }
        for _ in 0..2000 {
            let a = rng.random::<f64>() * std::f64::consts::TAU;
            pts.push(Point3::new(
                100.0 * a.cos(),
                100.0 * a.sin(),
                150.0 + 11.0 * rng.random::<f64>(),
            ));
        }
        let d = datum_plane(&pts, &Vector3::z()).unwrap();
        let err = d.normal.angle(&n);
        assert!(
            err < 4.0 * d.tilt_sigma,
            "normal off by {err} rad, σ {}",
            d.tilt_sigma
        );
        assert!(
            d.n_used >= 4900 && d.n_used < 5200,
            "{} points used",
            d.n_used
        );
    }
}
