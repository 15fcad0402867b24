//! Projected coordinate descent on the activation problem: feasible,
//! monotone, warm-startable, with a fixed amount of work per coordinate.
//!
//! Each step minimizes the objective exactly over one activation `a_p(s)`
//! within the interval that keeps every constraint satisfied:
//!
//! ```text
//! a ← clamp(a − g/h, 0, min(1, a + min_{t ∈ supp} (δ − c_t)))
//! ```
//!
//! with `g` the partial derivative and `h = Σ_q m_{s+q} ||w_{p,q}||²` the
//! curvature. The state it updates in place (the masked residual
//! `r = M(ŷ − y)` and the coverage `c`) is what makes each step cost
//! `O(Q_p · D)`. Coordinate descent alone can stop short of the optimum
//! when coverage constraints couple activations; the interior-point solver
//! uses it to polish, and it is the building block of bounded-work updates.

use crate::model::dot;
use crate::real::Real;
use crate::solver::Problem;

/// Buffers the descent keeps consistent with the activations.
#[derive(Debug)]
pub struct DescentState<'w, T> {
    /// Masked residual `M(Φa − y)`, `L · D` scalars.
    pub residual: &'w mut [T],
    /// Coverage `c_t`, `L` scalars.
    pub coverage: &'w mut [T],
}

impl<'w, T: Real> DescentState<'w, T> {
    /// Recomputes the residual and coverage of `activations` from scratch.
    pub fn reset(&mut self, problem: &Problem<'_, T>, activations: &[T]) {
        let prims = &problem.primitives;
        let d = prims.channels();
        prims.reconstruct(activations, self.residual);
        for (t, (r, y)) in self
            .residual
            .chunks_exact_mut(d)
            .zip(problem.frames.chunks_exact(d))
            .enumerate()
        {
            let keep = problem.mask.is_none_or(|m| m[t]);
            for (rv, &yv) in r.iter_mut().zip(y) {
                *rv = if keep { *rv - yv } else { T::ZERO };
            }
        }
        prims.coverage(activations, self.coverage);
    }
}

/// One exact coordinate step on `a_p(s)`; returns the decrease of the
/// objective (≥ 0). `activations`, `state` must be consistent.
pub fn coordinate_step<T: Real>(
    problem: &Problem<'_, T>,
    activations: &mut [T],
    state: &mut DescentState<'_, T>,
    p: usize,
    onset: isize,
) -> T {
    let prims = &problem.primitives;
    let d = prims.channels();
    let l = state.coverage.len();
    let index = prims.activation_index(p, onset, l);
    let q_len = prims.length(p);
    let lo = (-onset).max(0) as usize;
    let hi = q_len.min((l as isize - onset) as usize);
    let mut g = T::ZERO;
    let mut h = T::ZERO;
    let mut room = T::MAX;
    for q in lo..hi {
        let t = (onset + q as isize) as usize;
        let w = prims.column(p, q);
        if problem.mask.is_none_or(|m| m[t]) {
            g += dot(&state.residual[t * d..(t + 1) * d], w);
            h += dot(w, w);
        }
        room = room.min(problem.delta - state.coverage[t]);
    }
    let old = activations[index];
    if h <= T::ZERO || h.is_nan() {
        return T::ZERO;
    }
    let upper = (old + room.max(T::ZERO)).min(T::ONE);
    let new = (old - g / h).max(T::ZERO).min(upper);
    let step = new - old;
    if step == T::ZERO {
        return T::ZERO;
    }
    activations[index] = new;
    for q in lo..hi {
        let t = (onset + q as isize) as usize;
        if problem.mask.is_none_or(|m| m[t]) {
            for (r, &w) in state.residual[t * d..(t + 1) * d]
                .iter_mut()
                .zip(prims.column(p, q))
            {
                *r += step * w;
            }
        }
        state.coverage[t] += step;
    }
    // f(a + step·e) − f(a) = step·g + ½ step² h.
    -(step * g + T::of(0.5) * step * step * h)
}

/// One sweep over every activation, in onset order; returns the total
/// decrease.
pub fn sweep<T: Real>(
    problem: &Problem<'_, T>,
    activations: &mut [T],
    state: &mut DescentState<'_, T>,
) -> T {
    let prims = &problem.primitives;
    let l = state.coverage.len();
    let mut decrease = T::ZERO;
    for p in 0..prims.count() {
        for s in prims.first_onset(p)..l as isize {
            decrease += coordinate_step(problem, activations, state, p, s);
        }
    }
    decrease
}
