//! 2-D evaluation of profile segments: lines, circular arcs and clamped B-spline / NURBS
//! curves (de Boor's algorithm for points, basis-function derivatives for tangents), plus
//! the offset carriers (lines and circles) and their intersections used to draft
//! sidewalls.
//!
//! Points and vectors are `[f64; 2]` in the profile's x–y plane (µm).
use crate::error::CadError;
use crate::profile::ProfileSegment;
use std::f64::consts::TAU;

/// A 2-D point or vector (µm).
pub type P2 = [f64; 2];

#[inline]
pub(crate) fn sub(a: P2, b: P2) -> P2 {
    [a[0] - b[0], a[1] - b[1]]
}
#[inline]
pub(crate) fn add(a: P2, b: P2) -> P2 {
    [a[0] + b[0], a[1] + b[1]]
}
#[inline]
pub(crate) fn scale(a: P2, s: f64) -> P2 {
    [a[0] * s, a[1] * s]
}
#[inline]
pub(crate) fn dot(a: P2, b: P2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
#[inline]
pub(crate) fn cross(a: P2, b: P2) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
#[inline]
pub(crate) fn norm(a: P2) -> f64 {
    a[0].hypot(a[1])
}
#[inline]
pub(crate) fn dist(a: P2, b: P2) -> f64 {
    norm(sub(a, b))
}
#[inline]
pub(crate) fn unit(a: P2) -> P2 {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        [0.0, 0.0]
    }
}
/// The right-hand normal `(y, −x)` of a direction: for a loop traversed with the material
/// on its left this points out of the material.
#[inline]
pub fn right_normal(t: P2) -> P2 {
    [t[1], -t[0]]
}

/// Index `k` of the knot span `[knots[k], knots[k+1])` containing `t` (Piegl & Tiller
/// A2.1), for a clamped knot vector with `n_ctrl` control points; `t` at the upper end
/// of the domain maps to the last non-empty span.
pub fn find_span(n_ctrl: usize, degree: usize, t: f64, knots: &[f64]) -> usize {
    let n = n_ctrl - 1;
    if t >= knots[n + 1] {
        // Last non-empty span.
        let mut k = n;
        while k > degree && knots[k] >= knots[n + 1] {
            k -= 1;
        }
        return k;
    }
    if t <= knots[degree] {
        let mut k = degree;
        while k < n && knots[k + 1] <= knots[degree] {
            k += 1;
        }
        return k;
    }
    let (mut lo, mut hi) = (degree, n + 1);
    let mut mid = (lo + hi) / 2;
    while t < knots[mid] || t >= knots[mid + 1] {
        if t < knots[mid] {
            hi = mid;
        } else {
            lo = mid;
        }
        mid = (lo + hi) / 2;
    }
    mid
}

/// Non-zero B-spline basis functions and their derivatives up to order `n_derivs` at `t`
/// in knot span `span` (Piegl & Tiller A2.3). `result[k][j]` is the k-th derivative of
/// `N_{span−degree+j, degree}`.
pub fn basis_function_derivatives(span: usize, t: f64, degree: usize, n_derivs: usize, knots: &[f64]) -> Vec<Vec<f64>> {
    let p = degree;
    let mut ndu = vec![vec![0.0; p + 1]; p + 1];
    let mut left = vec![0.0; p + 1];
    let mut right = vec![0.0; p + 1];
    ndu[0][0] = 1.0;
    for j in 1..=p {
        left[j] = t - knots[span + 1 - j];
        right[j] = knots[span + j] - t;
        let mut saved = 0.0;
        for r in 0..j {
            ndu[j][r] = right[r + 1] + left[j - r];
            let temp = ndu[r][j - 1] / ndu[j][r];
            ndu[r][j] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        ndu[j][j] = saved;
    }
    let nd = n_derivs.min(p);
    let mut ders = vec![vec![0.0; p + 1]; n_derivs + 1];
    for j in 0..=p {
        ders[0][j] = ndu[j][p];
    }
    let mut a = [vec![0.0; p + 1], vec![0.0; p + 1]];
    for r in 0..=p {
        let (mut s1, mut s2) = (0usize, 1usize);
        a[0][0] = 1.0;
        for k in 1..=nd {
            let mut d = 0.0;
            let rk = r as isize - k as isize;
            let pk = p - k;
            if r >= k {
                a[s2][0] = a[s1][0] / ndu[pk + 1][rk as usize];
                d = a[s2][0] * ndu[rk as usize][pk];
            }
            let j1 = if rk >= -1 { 1 } else { (-rk) as usize };
            let j2 = if (r as isize - 1) <= pk as isize { k - 1 } else { p - r };
            for j in j1..=j2 {
                let idx = (rk + j as isize) as usize;
                a[s2][j] = (a[s1][j] - a[s1][j - 1]) / ndu[pk + 1][idx];
                d += a[s2][j] * ndu[idx][pk];
            }
            if r <= pk {
                a[s2][k] = -a[s1][k - 1] / ndu[pk + 1][r];
                d += a[s2][k] * ndu[r][pk];
            }
            ders[k][r] = d;
            std::mem::swap(&mut s1, &mut s2);
        }
    }
    let mut f = p as f64;
    for (k, row) in ders.iter_mut().enumerate().take(nd + 1).skip(1) {
        for v in row.iter_mut() {
            *v *= f;
        }
        f *= (p - k) as f64;
    }
    ders
}

/// A planar clamped B-spline or NURBS curve, checked.
///
/// # Example
/// ```
/// use mesometry_cad::curve2d::SplineCurve2d;
/// // Quadratic rational quarter circle of radius 10.
/// let w = std::f64::consts::FRAC_1_SQRT_2;
/// let c = SplineCurve2d::try_new(
///     2,
///     vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
///     vec![[10.0, 0.0], [10.0, 10.0], [0.0, 10.0]],
///     Some(vec![1.0, w, 1.0]),
/// )
/// .unwrap();
/// let p = c.point(0.37);
/// assert!((p[0].hypot(p[1]) - 10.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SplineCurve2d {
    /// Degree ≥ 1.
    pub degree: usize,
    /// Clamped, non-decreasing knot vector of `control_points.len() + degree + 1` knots.
    pub knots: Vec<f64>,
    /// Control points.
    pub control_points: Vec<P2>,
    /// Positive weights, `None` for a non-rational B-spline.
    pub weights: Option<Vec<f64>>,
}

impl SplineCurve2d {
    /// A curve, checked: degree ≥ 1, enough control points, knot count, clamped and
    /// non-decreasing knots with a non-empty domain, finite values, positive weights.
    pub fn try_new(degree: usize, knots: Vec<f64>, control_points: Vec<P2>, weights: Option<Vec<f64>>) -> Result<Self, CadError> {
        let bad = |m: String| Err(CadError::InvalidProfile(m));
        let n = control_points.len();
        if degree == 0 {
            return bad("spline degree must be at least 1".into());
        }
        if n < degree + 1 {
            return bad(format!("spline of degree {degree} needs at least {} control points, has {n}", degree + 1));
        }
        if knots.len() != n + degree + 1 {
            return bad(format!("spline has {} knots, needs {}", knots.len(), n + degree + 1));
        }
        if !knots.iter().all(|k| k.is_finite()) || !control_points.iter().flatten().all(|c| c.is_finite()) {
            return bad("spline has a non-finite knot or control point".into());
        }
        if knots.windows(2).any(|w| w[1] < w[0]) {
            return bad("spline knots are not non-decreasing".into());
        }
        let (a, b) = (knots[degree], knots[n]);
        if knots[..=degree].iter().any(|&k| k != a) || knots[n..].iter().any(|&k| k != b) {
            return bad("spline knot vector is not clamped".into());
        }
        if b <= a {
            return bad("spline knot domain is empty".into());
        }
        // Interior multiplicity above the degree would make the curve discontinuous.
        let mut i = degree + 1;
        while i < n {
            let mut m = 1;
            while i + m < n && knots[i + m] == knots[i] {
                m += 1;
            }
            if knots[i] == a || knots[i] == b || m > degree {
                return bad(format!("spline knot {} has multiplicity above the degree", knots[i]));
            }
            i += m;
        }
        if let Some(w) = &weights {
            if w.len() != n {
                return bad(format!("spline has {} weights for {n} control points", w.len()));
            }
            if !w.iter().all(|w| w.is_finite() && *w > 0.0) {
                return bad("spline weights must be finite and positive".into());
            }
        }
        Ok(SplineCurve2d { degree, knots, control_points, weights })
    }

    /// Parameter domain `[t_min, t_max]`.
    pub fn domain(&self) -> [f64; 2] {
        [self.knots[self.degree], self.knots[self.control_points.len()]]
    }

    fn weight(&self, i: usize) -> f64 {
        self.weights.as_ref().map_or(1.0, |w| w[i])
    }

    /// C(t) by de Boor's algorithm in homogeneous coordinates; `t` is clamped to the
    /// domain.
    pub fn point(&self, t: f64) -> P2 {
        let [a, b] = self.domain();
        let t = t.clamp(a, b);
        let p = self.degree;
        let k = find_span(self.control_points.len(), p, t, &self.knots);
        // d[j] = homogeneous control point P_{k−p+j}.
        let mut d: Vec<[f64; 3]> = (0..=p)
            .map(|j| {
                let i = k - p + j;
                let w = self.weight(i);
                let c = self.control_points[i];
                [c[0] * w, c[1] * w, w]
            })
            .collect();
        for r in 1..=p {
            for j in (r..=p).rev() {
                let i = k - p + j;
                let den = self.knots[i + p + 1 - r] - self.knots[i];
                let alpha = if den > 0.0 { (t - self.knots[i]) / den } else { 0.0 };
                let prev = d[j - 1];
                for (c, pc) in d[j].iter_mut().zip(prev) {
                    *c = (1.0 - alpha) * pc + alpha * *c;
                }
            }
        }
        let h = d[p];
        [h[0] / h[2], h[1] / h[2]]
    }

    /// `[C, C', C'', …]` up to order `n` at `t` (clamped to the domain), rational
    /// derivatives by the quotient rule on the homogeneous curve (Piegl & Tiller A4.2).
    pub fn derivatives(&self, t: f64, n: usize) -> Vec<P2> {
        let [a, b] = self.domain();
        let t = t.clamp(a, b);
        let p = self.degree;
        let k = find_span(self.control_points.len(), p, t, &self.knots);
        let nd = basis_function_derivatives(k, t, p, n, &self.knots);
        // Homogeneous derivatives A^(m) and w^(m).
        let mut aw: Vec<[f64; 3]> = vec![[0.0; 3]; n + 1];
        for (m, row) in nd.iter().enumerate() {
            for (j, &nj) in row.iter().enumerate() {
                let i = k - p + j;
                let w = self.weight(i);
                let c = self.control_points[i];
                aw[m][0] += nj * c[0] * w;
                aw[m][1] += nj * c[1] * w;
                aw[m][2] += nj * w;
            }
        }
        let mut ck: Vec<P2> = Vec::with_capacity(n + 1);
        for m in 0..=n {
            let mut v = [aw[m][0], aw[m][1]];
            let mut binom = 1.0;
            for i in 1..=m {
                binom = binom * (m - i + 1) as f64 / i as f64;
                let c = ck[m - i];
                v[0] -= binom * aw[i][2] * c[0];
                v[1] -= binom * aw[i][2] * c[1];
            }
            ck.push([v[0] / aw[0][2], v[1] / aw[0][2]]);
        }
        ck
    }

    /// The same curve traversed backwards (t ↦ a + b − t).
    pub fn reversed(&self) -> Self {
        let [a, b] = self.domain();
        SplineCurve2d {
            degree: self.degree,
            knots: self.knots.iter().rev().map(|k| a + b - k).collect(),
            control_points: self.control_points.iter().rev().copied().collect(),
            weights: self.weights.as_ref().map(|w| w.iter().rev().copied().collect()),
        }
    }

    /// Distinct interior knots (span boundaries) inside the domain, ascending.
    pub fn interior_knots(&self) -> Vec<f64> {
        let [a, b] = self.domain();
        let mut v: Vec<f64> = self.knots.iter().copied().filter(|&k| k > a && k < b).collect();
        v.dedup();
        v
    }
}

/// A profile segment prepared for evaluation, parametrised by `t ∈ [t0, t1]`
/// ([`Curve2d::parameter_range`]): lines and arcs by the fraction `[0, 1]`, splines by
/// their knot domain.
#[derive(Debug, Clone, PartialEq)]
pub enum Curve2d {
    /// Segment `from → to`.
    Line {
        /// Start.
        from: P2,
        /// End.
        to: P2,
    },
    /// Arc `center + radius·(cos θ, sin θ)`, θ = `start_angle + t·sweep`.
    Arc {
        /// Centre.
        center: P2,
        /// Radius.
        radius: f64,
        /// Start angle (rad).
        start_angle: f64,
        /// Signed sweep (rad).
        sweep: f64,
    },
    /// A B-spline / NURBS curve.
    Spline(SplineCurve2d),
}

impl Curve2d {
    /// Checks and converts a profile segment (finite values, positive radius,
    /// 0 < |sweep| ≤ 2π, a valid spline).
    pub fn from_segment(seg: &ProfileSegment) -> Result<Self, CadError> {
        match seg {
            ProfileSegment::Line { from, to } => {
                if !from.iter().chain(to).all(|c| c.is_finite()) {
                    return Err(CadError::InvalidProfile("line has a non-finite coordinate".into()));
                }
                Ok(Curve2d::Line { from: *from, to: *to })
            }
            &ProfileSegment::Arc { center, radius, start_angle, sweep } => {
                if !(center.iter().all(|c| c.is_finite()) && start_angle.is_finite() && sweep.is_finite()) {
                    return Err(CadError::InvalidProfile("arc has a non-finite value".into()));
                }
                if !(radius.is_finite() && radius > 0.0) {
                    return Err(CadError::InvalidProfile(format!("arc radius {radius} is not positive")));
                }
                if sweep == 0.0 || sweep.abs() > TAU * (1.0 + 1e-12) {
                    return Err(CadError::InvalidProfile(format!("arc sweep {sweep} rad is not in 0 < |sweep| ≤ 2π")));
                }
                Ok(Curve2d::Arc { center, radius, start_angle, sweep: sweep.clamp(-TAU, TAU) })
            }
            ProfileSegment::Spline { degree, knots, control_points, weights } => Ok(Curve2d::Spline(
                SplineCurve2d::try_new(*degree, knots.clone(), control_points.clone(), weights.clone())?,
            )),
        }
    }

    /// Parameter range `[t0, t1]`.
    pub fn parameter_range(&self) -> [f64; 2] {
        match self {
            Curve2d::Spline(s) => s.domain(),
            _ => [0.0, 1.0],
        }
    }

    /// Point at parameter `t`.
    pub fn point(&self, t: f64) -> P2 {
        match self {
            Curve2d::Line { from, to } => add(*from, scale(sub(*to, *from), t)),
            &Curve2d::Arc { center, radius, start_angle, sweep } => {
                let a = start_angle + t * sweep;
                [center[0] + radius * a.cos(), center[1] + radius * a.sin()]
            }
            Curve2d::Spline(s) => s.point(t),
        }
    }

    /// First derivative dC/dt.
    pub fn derivative(&self, t: f64) -> P2 {
        match self {
            Curve2d::Line { from, to } => sub(*to, *from),
            &Curve2d::Arc { radius, start_angle, sweep, .. } => {
                let a = start_angle + t * sweep;
                [-radius * sweep * a.sin(), radius * sweep * a.cos()]
            }
            Curve2d::Spline(s) => s.derivatives(t, 1)[1],
        }
    }

    /// Unit tangent at `t` (direction of travel).
    pub fn unit_tangent(&self, t: f64) -> P2 {
        unit(self.derivative(t))
    }

    /// Start point.
    pub fn start(&self) -> P2 {
        self.point(self.parameter_range()[0])
    }

    /// End point.
    pub fn end(&self) -> P2 {
        self.point(self.parameter_range()[1])
    }

    /// The same curve traversed backwards (parameter range unchanged).
    pub fn reversed(&self) -> Self {
        match self {
            Curve2d::Line { from, to } => Curve2d::Line { from: *to, to: *from },
            &Curve2d::Arc { center, radius, start_angle, sweep } => {
                Curve2d::Arc { center, radius, start_angle: start_angle + sweep, sweep: -sweep }
            }
            Curve2d::Spline(s) => Curve2d::Spline(s.reversed()),
        }
    }

    /// A characteristic length: line length, arc length, control-polygon length.
    pub fn characteristic_length(&self) -> f64 {
        match self {
            Curve2d::Line { from, to } => dist(*from, *to),
            Curve2d::Arc { radius, sweep, .. } => radius * sweep.abs(),
            Curve2d::Spline(s) => s.control_points.windows(2).map(|w| dist(w[0], w[1])).sum(),
        }
    }
}

/// The carrier of a line or arc edge after offsetting: an infinite line or a full circle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Carrier2d {
    /// The line through `point` along the unit `direction`.
    Line {
        /// A point on the line.
        point: P2,
        /// Unit direction.
        direction: P2,
    },
    /// The circle about `center` of `radius`.
    Circle {
        /// Centre.
        center: P2,
        /// Radius, > 0.
        radius: f64,
    },
}

impl Carrier2d {
    /// Intersection points of two carriers (0, 1 or 2). Parallel or coincident lines and
    /// concentric circles give none; tangency (within `1e-12` relative) gives one point.
    ///
    /// # Example
    /// ```
    /// use mesometry_cad::curve2d::Carrier2d;
    /// let l = Carrier2d::Line { point: [0.0, 3.0], direction: [1.0, 0.0] };
    /// let c = Carrier2d::Circle { center: [0.0, 0.0], radius: 5.0 };
    /// let mut x = l.intersect(&c);
    /// x.sort_by(|a, b| a[0].total_cmp(&b[0]));
    /// assert!((x[0][0] + 4.0).abs() < 1e-12 && (x[1][0] - 4.0).abs() < 1e-12);
    /// ```
    pub fn intersect(&self, other: &Carrier2d) -> Vec<P2> {
        match (*self, *other) {
            (Carrier2d::Line { point: p, direction: d }, Carrier2d::Line { point: q, direction: e }) => {
                let den = cross(d, e);
                if den.abs() < 1e-14 {
                    return Vec::new();
                }
                let s = cross(sub(q, p), e) / den;
                vec![add(p, scale(d, s))]
            }
            (Carrier2d::Line { point, direction }, Carrier2d::Circle { center, radius })
            | (Carrier2d::Circle { center, radius }, Carrier2d::Line { point, direction }) => {
                // Foot of the centre on the line, then ± the half chord.
                let s0 = dot(sub(center, point), direction);
                let foot = add(point, scale(direction, s0));
                let h2 = radius * radius - dot(sub(center, foot), sub(center, foot));
                if h2 < -1e-12 * radius * radius {
                    Vec::new()
                } else if h2 <= 1e-12 * radius * radius {
                    vec![foot]
                } else {
                    let h = h2.sqrt();
                    vec![add(foot, scale(direction, h)), add(foot, scale(direction, -h))]
                }
            }
            (Carrier2d::Circle { center: c1, radius: r1 }, Carrier2d::Circle { center: c2, radius: r2 }) => {
                let dv = sub(c2, c1);
                let dd = norm(dv);
                let scale_r = r1.max(r2);
                if dd <= 1e-14 * scale_r {
                    return Vec::new();
                }
                let a = (r1 * r1 - r2 * r2 + dd * dd) / (2.0 * dd);
                let h2 = r1 * r1 - a * a;
                let ex = scale(dv, 1.0 / dd);
                let base = add(c1, scale(ex, a));
                if h2 < -1e-12 * scale_r * scale_r {
                    Vec::new()
                } else if h2 <= 1e-12 * scale_r * scale_r {
                    vec![base]
                } else {
                    let h = h2.sqrt();
                    let ey = [-ex[1], ex[0]];
                    vec![add(base, scale(ey, h)), add(base, scale(ey, -h))]
                }
            }
        }
    }
}

/// Wraps an angle into `(−π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let r = a.rem_euclid(TAU);
    if r > std::f64::consts::PI {
        r - TAU
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn de_boor_matches_basis_sum_and_derivative_matches_difference() {
        let c = SplineCurve2d::try_new(
            3,
            vec![0.0, 0.0, 0.0, 0.0, 0.3, 0.7, 1.0, 1.0, 1.0, 1.0],
            vec![[0.0, 0.0], [1.0, 2.0], [3.0, 3.0], [4.0, 0.0], [6.0, -1.0], [7.0, 2.0]],
            Some(vec![1.0, 0.5, 2.0, 1.0, 0.7, 1.0]),
        )
        .unwrap();
        for i in 0..=50 {
            let t = i as f64 / 50.0;
            let d = c.derivatives(t, 2);
            let p = c.point(t);
            assert!(dist(p, d[0]) < 1e-12, "{t}");
            // Central difference: O(h²) truncation ~1e-8 at h = 1e-5, rounding ~1e-11.
            let h = 1e-5;
            let (a, b) = (c.point((t - h).max(0.0)), c.point((t + h).min(1.0)));
            let dt = (t + h).min(1.0) - (t - h).max(0.0);
            let fd = scale(sub(b, a), 1.0 / dt);
            if t > 2.0 * h && t < 1.0 - 2.0 * h && (t - 0.3).abs() > 2.0 * h && (t - 0.7).abs() > 2.0 * h {
                assert!(dist(fd, d[1]) < 1e-6 * norm(d[1]).max(1.0), "{t}: {fd:?} vs {:?}", d[1]);
            }
        }
        let r = c.reversed();
        for i in 0..=10 {
            let t = i as f64 / 10.0;
            assert!(dist(r.point(t), c.point(1.0 - t)) < 1e-12);
        }
    }
}
