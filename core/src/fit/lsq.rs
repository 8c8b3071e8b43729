//! A small Levenberg–Marquardt solver for the element fits.
//!
//! The problems have few parameters (≤ 6) and many residuals, so the solver works on
//! the normal equations, accumulated point by point without storing the Jacobian. The
//! step is found in Marquardt's column-scaled form `(Â + λ I) δ̂ = −ĝ` with
//! `Â = D⁻¹ JᵀJ D⁻¹`, `D = diag(JᵀJ)^½`: squaring the condition number only affects the
//! step, never the converged point, which is fixed by the exactly evaluated gradient
//! `Jᵀr = 0`; the parametrisations are local and centred, so `Â` stays well conditioned.
//!
//! A problem supplies the exact residuals of a state, the Jacobian in a local
//! parametrisation about a state (`δ = 0` ↔ that state) and the map `apply(state, δ)`.
use crate::error::CoreError;
use nalgebra::{SMatrix, SVector};

/// A nonlinear least-squares problem with `P` parameters.
pub(crate) trait Problem<const P: usize> {
    /// The element being fitted.
    type State: Clone;
    /// Exact signed residuals of `s` into `out` (cleared first); `false` if `s` is
    /// outside the valid domain (e.g. a cone half-angle ≥ 90°).
    fn residuals(&self, s: &Self::State, out: &mut Vec<f64>) -> bool;
    /// Calls `f(residual, jacobian_row)` for every point, Jacobian in the local
    /// parametrisation about `s`.
    fn linearise(&self, s: &Self::State, f: &mut impl FnMut(f64, &SVector<f64, P>));
    /// The state for local parameters `delta` about `s`, re-normalised (unit
    /// directions, axis point nearest the centroid, …).
    fn apply(&self, s: &Self::State, delta: &SVector<f64, P>) -> Self::State;
    /// A length scale for absolute tolerances: the data's RMS distance from their
    /// centroid (the problems work on centred coordinates, so the residuals of exact
    /// data round to `ε·scale`).
    fn scale(&self) -> f64;
    /// The magnitude of the coordinates and sizes a residual of `s` is computed from
    /// (e.g. `scale + |radius|`: a residual `ρ − r` of an arc of radius 150 µm spanning
    /// 20 µm rounds to `ε·150`, not `ε·20`). The residuals of exact data round to a
    /// fraction of `ε·magnitude` each; this sets the rounding floor of the cost.
    fn magnitude(&self, _s: &Self::State) -> f64 {
        self.scale()
    }
    /// Number of residuals.
    fn len(&self) -> usize;
}

/// A converged solution.
pub(crate) struct Solution<S, const P: usize> {
    /// The optimal state.
    pub state: S,
    /// Its residuals.
    pub residuals: Vec<f64>,
    /// `JᵀJ` in the local parametrisation about `state`.
    pub jtj: SMatrix<f64, P, P>,
    /// Sum of squared residuals.
    pub cost: f64,
    /// Levenberg–Marquardt iterations (accepted steps) taken from the start.
    pub iterations: usize,
}

/// Normal equations `JᵀJ`, `Jᵀr`, `Σr²` about `s`.
fn normal_equations<const P: usize, Pr: Problem<P>>(
    pr: &Pr,
    s: &Pr::State,
) -> (SMatrix<f64, P, P>, SVector<f64, P>, f64) {
    let mut a = SMatrix::<f64, P, P>::zeros();
    let mut g = SVector::<f64, P>::zeros();
    let mut c = 0.0;
    pr.linearise(s, &mut |r, row| {
        for i in 0..P {
            let ri = row[i];
            if ri == 0.0 {
                continue;
            }
            for j in i..P {
                a[(i, j)] += ri * row[j];
            }
            g[i] += ri * r;
        }
        c += r * r;
    });
    for i in 0..P {
        for j in 0..i {
            a[(i, j)] = a[(j, i)];
        }
    }
    (a, g, c)
}

fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Column scaling `D = diag(JᵀJ)^½` (1 for a column without influence) and the scaled
/// system `Â = D⁻¹ JᵀJ D⁻¹`, `ĝ = D⁻¹ Jᵀr`.
fn scaled<const P: usize>(
    a: &SMatrix<f64, P, P>,
    g: &SVector<f64, P>,
) -> (SVector<f64, P>, SMatrix<f64, P, P>, SVector<f64, P>) {
    let d: SVector<f64, P> = SVector::from_fn(|k, _| {
        let v = a[(k, k)].sqrt();
        if v > 0.0 {
            v
        } else {
            1.0
        }
    });
    let a_hat = SMatrix::<f64, P, P>::from_fn(|i, j| a[(i, j)] / (d[i] * d[j]));
    let g_hat = SVector::<f64, P>::from_fn(|i, _| g[i] / d[i]);
    (d, a_hat, g_hat)
}

/// The Gauss–Newton step `δ` (unscaled) and the Newton decrement `‖J δ‖`, if `JᵀJ` is
/// positive definite.
fn gauss_newton<const P: usize>(a: &SMatrix<f64, P, P>, g: &SVector<f64, P>) -> Option<(SVector<f64, P>, f64)> {
    let (d, a_hat, g_hat) = scaled(a, g);
    let s_hat = -a_hat.cholesky()?.solve(&g_hat);
    let dec = (-s_hat.dot(&g_hat)).abs().sqrt();
    Some((SVector::from_fn(|i, _| s_hat[i] / d[i]), dec))
}

/// At the rounding floor of the cost, where no damped step can be seen to lower it,
/// the gradient (and with it the Newton decrement) is still accurate: take plain
/// Gauss–Newton steps while they lower the decrement, at most 10.
fn polish<const P: usize, Pr: Problem<P>>(pr: &Pr, mut state: Pr::State, mut decrement: f64) -> Pr::State {
    let mut trial = Vec::new();
    let (a, g, _) = normal_equations(pr, &state);
    let Some((mut step, _)) = gauss_newton(&a, &g) else { return state };
    for _ in 0..10 {
        let cand = pr.apply(&state, &step);
        if !pr.residuals(&cand, &mut trial) {
            break;
        }
        let (a2, g2, _) = normal_equations(pr, &cand);
        match gauss_newton(&a2, &g2) {
            Some((next, dec)) if dec < 0.5 * decrement => {
                state = cand;
                decrement = dec;
                step = next;
            }
            _ => break,
        }
    }
    state
}

/// Per-residual rounding floor, in units of `ε·magnitude`: residuals of exact data
/// measure 0.2–1 `ε·magnitude` RMS (a handful of roundings of operands of that size);
/// a residual vector within 64× of that carries no information the arithmetic can
/// resolve, yet is still 1e-14 relative to the size, far below any measurable form error.
const FLOOR_ULPS: f64 = 64.0;

/// Minimises `Σ r²` from `start` by Levenberg–Marquardt.
///
/// Convergence is judged by the Newton decrement `‖J δ_GN‖` — how much a full
/// Gauss–Newton step would still change the residual vector. It is independent of the
/// damping and of the parameter scaling. Converged when it is below
/// `1e-12‖r‖ + 1e-15·scale·√n` (the absolute part is a few times the rounding of the
/// residuals, so exact data usually converge here).
///
/// Rounding can keep the computed decrement above that. With the rounding floor of the
/// residual vector `f = ε·magnitude·√n` (see [`Problem::magnitude`]) the iteration also
/// ends at a minimum up to rounding: at once when the residual is at the floor, else
/// when no step lowers the cost or the decrement has stopped falling (3 iterations
/// without a 10 % drop), provided that
/// * the residual itself is at the floor, `‖r‖ ≤ 64 f`: a zero residual is a minimum,
///   whatever a gradient criterion of rounding noise says (for exact data the
///   computed decrement of an ill-conditioned fit, a short arc, need not be below
///   `‖r‖`, as it is in exact arithmetic) — accepted at once; or
/// * the cost reduction a full Gauss–Newton step predicts, `dec²`, is below the
///   worst-case rounding of the computed cost, `|δ Σr²| ≤ 2‖r‖ f + f²`: no step can be
///   seen to lower the cost; or
/// * (heuristic) `dec ≤ 1e-6‖r‖ + 1e-13·scale·√n`.
///
/// Plain Gauss–Newton steps judged by the (still accurate) gradient then polish the
/// result. At most 200 iterations, otherwise [`CoreError::NoConvergence`]; a stall with a
/// clearly non-zero decrement is [`CoreError::NoConvergence`] too.
pub(crate) fn minimise<const P: usize, Pr: Problem<P>>(
    pr: &Pr,
    start: Pr::State,
    what: &str,
) -> Result<Solution<Pr::State, P>, CoreError> {
    const MAX_ITER: usize = 200;
    let abs = pr.scale().max(f64::MIN_POSITIVE) * (pr.len() as f64).sqrt();
    let mut state = start;
    let mut trial = Vec::with_capacity(pr.len());
    let mut lambda = 1e-4;
    let (mut a, mut g, mut cost) = normal_equations(pr, &state);
    if !cost.is_finite() {
        return Err(CoreError::NoConvergence(format!("{what}: non-finite residuals at the start")));
    }
    let (mut previous, mut stagnant) = (f64::INFINITY, 0);
    for iteration in 0..MAX_ITER {
        let (d, a_hat, g_hat) = scaled(&a, &g);
        let decrement = gauss_newton(&a, &g).map_or(f64::INFINITY, |(_, dec)| dec);
        let rn = cost.sqrt();
        if decrement <= 1e-12 * rn + 1e-15 * abs {
            if iteration > 0 {
                // `trial` and `a` hold the residuals and `JᵀJ` of the accepted state: the
                // values `finish` would recompute, bit for bit.
                return Ok(Solution { state, residuals: trial, jtj: a, cost, iterations: iteration });
            }
            return finish(pr, state, what, iteration);
        }
        // Rounding floor of ‖r‖ at this state (scale-aware: the magnitude of the
        // operands of the residuals, not the spread of the data).
        let floor = f64::EPSILON * pr.magnitude(&state).abs().max(pr.scale()) * (pr.len() as f64).sqrt();
        let at_floor = rn <= FLOOR_ULPS * floor;
        // Worst-case (Cauchy–Schwarz) rounding of the computed cost, `2‖r‖‖δr‖ + ‖δr‖²`
        // with `‖δr‖ ≤ floor`: a predicted reduction below it cannot be seen.
        let unresolvable = decrement * decrement <= 2.0 * rn * floor + floor * floor;
        let loose = at_floor || unresolvable || decrement <= 1e-6 * rn + 1e-13 * abs;
        if at_floor {
            // A zero residual (to rounding) is a minimum: no step can improve it.
            return finish(pr, polish(pr, state, decrement), what, iteration);
        }
        stagnant = if loose && decrement > 0.9 * previous { stagnant + 1 } else { 0 };
        if stagnant >= 3 {
            return finish(pr, polish(pr, state, decrement), what, iteration);
        }
        previous = decrement;
        // Raise λ until a step lowers the cost.
        let mut accepted = false;
        while lambda < 1e16 {
            let m = a_hat + SMatrix::<f64, P, P>::identity() * lambda;
            let Some(ch) = m.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step_hat = -ch.solve(&g_hat);
            let step = SVector::<f64, P>::from_fn(|i, _| step_hat[i] / d[i]);
            let cand = pr.apply(&state, &step);
            if pr.residuals(&cand, &mut trial) {
                let c_new = sum_sq(&trial);
                if c_new.is_finite() && c_new < cost {
                    state = cand;
                    lambda = (lambda / 5.0).max(1e-12);
                    accepted = true;
                    (a, g, cost) = normal_equations(pr, &state);
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !accepted {
            // No step lowers the cost: at the minimum up to rounding, unless a full
            // Gauss–Newton step would still clearly change the residuals.
            if loose {
                return finish(pr, polish(pr, state, decrement), what, iteration);
            }
            if decrement.is_infinite() {
                return Err(CoreError::Degenerate(format!("{what}: the data do not determine all parameters")));
            }
            return Err(CoreError::NoConvergence(format!(
                "{what}: Levenberg–Marquardt stalled away from a stationary point"
            )));
        }
    }
    Err(CoreError::NoConvergence(format!("{what}: no convergence in {MAX_ITER} iterations")))
}

fn finish<const P: usize, Pr: Problem<P>>(
    pr: &Pr,
    state: Pr::State,
    what: &str,
    iterations: usize,
) -> Result<Solution<Pr::State, P>, CoreError> {
    let mut residuals = Vec::with_capacity(pr.len());
    if !pr.residuals(&state, &mut residuals) {
        return Err(CoreError::NoConvergence(format!("{what}: converged outside the valid domain")));
    }
    let (jtj, _, cost) = normal_equations(pr, &state);
    Ok(Solution { state, residuals, jtj, cost, iterations })
}

/// `σ̂² (JᵀJ)⁻¹`, or [`CoreError::Degenerate`] when `JᵀJ` is singular (parameters the
/// data do not determine).
pub(crate) fn covariance<const P: usize>(
    jtj: &SMatrix<f64, P, P>,
    sigma2: f64,
    what: &str,
) -> Result<SMatrix<f64, P, P>, CoreError> {
    // Invert in the scaled form for conditioning.
    let d = SVector::<f64, P>::from_fn(|k, _| jtj[(k, k)].sqrt());
    if d.iter().any(|&v| v.is_nan() || v <= 0.0) {
        return Err(CoreError::Degenerate(format!("{what}: a parameter has no influence on the residuals")));
    }
    let a_hat = SMatrix::<f64, P, P>::from_fn(|i, j| jtj[(i, j)] / (d[i] * d[j]));
    let ch = a_hat
        .cholesky()
        .ok_or_else(|| CoreError::Degenerate(format!("{what}: the data do not determine all parameters")))?;
    let inv = ch.inverse();
    if inv.iter().any(|v| !v.is_finite()) || inv.diagonal().max() > 1e24 {
        return Err(CoreError::Degenerate(format!("{what}: the data do not determine all parameters")));
    }
    Ok(SMatrix::<f64, P, P>::from_fn(|i, j| sigma2 * inv[(i, j)] / (d[i] * d[j])))
}
