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
//! `O(Q_p · D)`. The frames live behind the [`FrameState`] trait, so the
//! same step serves a whole sequence in flat buffers ([`DescentState`], the
//! interior-point polish) and a sliding window in ring buffers (the
//! streaming encoder). Coordinate descent alone can stop short of the
//! optimum when coverage constraints couple activations.

use crate::model::{dot, Primitives};
use crate::problem::Problem;
use crate::real::Real;

/// Where a coordinate step finds the frames: absolute frame indices `t`.
pub trait FrameState<T> {
    /// Frame `t` has been seen and is observed: it enters the data term.
    fn observed(&self, t: isize) -> bool;
    /// Frame `t` is part of the sequence: its coverage is constrained.
    fn constrained(&self, t: isize) -> bool;
    /// Frame `t` is not seen yet but will be (a streaming window's future):
    /// a step counts the change it makes to the prediction of that frame in
    /// its curvature, as if the frame will turn out as now predicted. This
    /// keeps a barely seen activation from overfitting its first frames.
    fn predicted(&self, t: isize) -> bool {
        let _ = t;
        false
    }
    /// Residual `ŷ_t − y_t` of an observed frame (`D` values).
    fn residual_mut(&mut self, t: isize) -> &mut [T];
    /// Coverage `c_t` of a constrained frame.
    fn coverage_mut(&mut self, t: isize) -> &mut T;
}

/// What one coordinate step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<T> {
    /// Change of the activation.
    pub change: T,
    /// Decrease of the objective (≥ 0).
    pub decrease: T,
    /// Partial derivative before the step.
    pub gradient: T,
    /// Curvature over the observed frames: the partial derivative after the
    /// step is `gradient + change · observed_curvature`.
    pub observed_curvature: T,
}

/// One exact, feasible coordinate step on `a = a_p(s)` (`onset = s`).
pub fn coordinate_step<T: Real, S: FrameState<T>>(
    prims: &Primitives<'_, T>,
    delta: T,
    state: &mut S,
    p: usize,
    onset: isize,
    a: &mut T,
) -> Step<T> {
    let q_len = prims.length(p);
    let mut g = T::ZERO;
    let mut h = T::ZERO;
    let mut h_seen = T::ZERO;
    let mut room = T::MAX;
    for q in 0..q_len {
        let t = onset + q as isize;
        let w = prims.column(p, q);
        if state.observed(t) {
            g += dot(state.residual_mut(t), w);
            let ww = dot(w, w);
            h += ww;
            h_seen += ww;
        } else if state.predicted(t) {
            h += dot(w, w);
        }
        if state.constrained(t) {
            room = room.min(delta - *state.coverage_mut(t));
        }
    }
    let old = *a;
    let none = Step {
        change: T::ZERO,
        decrease: T::ZERO,
        gradient: g,
        observed_curvature: h_seen,
    };
    if h <= T::ZERO || h.is_nan() {
        return none;
    }
    let upper = (old + room.max(T::ZERO)).min(T::ONE);
    let new = (old - g / h).max(T::ZERO).min(upper);
    let step = new - old;
    if step == T::ZERO {
        return none;
    }
    *a = new;
    for q in 0..q_len {
        let t = onset + q as isize;
        if state.observed(t) {
            for (r, &w) in state.residual_mut(t).iter_mut().zip(prims.column(p, q)) {
                *r += step * w;
            }
        }
        if state.constrained(t) {
            *state.coverage_mut(t) += step;
        }
    }
    // f(a + step·e) − f(a) = step·g + ½ step² h (h with the predicted
    // frames: the decrease of the objective including them).
    Step {
        change: step,
        decrease: -(step * g + T::of(0.5) * step * step * h),
        gradient: g,
        observed_curvature: h_seen,
    }
}

/// Flat buffers for a whole sequence of `L` frames.
#[derive(Debug)]
pub struct DescentState<'w, 'p, T> {
    /// Masked residual `M(Φa − y)`, `L · D` scalars.
    pub residual: &'w mut [T],
    /// Coverage `c_t`, `L` scalars.
    pub coverage: &'w mut [T],
    /// Observed frames (`None`: all).
    pub mask: Option<&'p [bool]>,
}

impl<'w, 'p, T: Real> DescentState<'w, 'p, T> {
    /// Buffers for `problem`, recomputed from `activations`.
    pub fn new(
        problem: &Problem<'p, T>,
        activations: &[T],
        residual: &'w mut [T],
        coverage: &'w mut [T],
    ) -> Self {
        let mut state = DescentState {
            residual,
            coverage,
            mask: problem.mask,
        };
        state.reset(problem, activations);
        state
    }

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

    fn frames(&self) -> isize {
        self.coverage.len() as isize
    }
}

impl<T: Real> FrameState<T> for DescentState<'_, '_, T> {
    fn observed(&self, t: isize) -> bool {
        t >= 0 && t < self.frames() && self.mask.is_none_or(|m| m[t as usize])
    }

    fn constrained(&self, t: isize) -> bool {
        t >= 0 && t < self.frames()
    }

    fn residual_mut(&mut self, t: isize) -> &mut [T] {
        let d = self.residual.len() / self.coverage.len().max(1);
        let t = t as usize;
        &mut self.residual[t * d..(t + 1) * d]
    }

    fn coverage_mut(&mut self, t: isize) -> &mut T {
        &mut self.coverage[t as usize]
    }
}

/// One sweep over every activation of a sequence, in onset order; returns
/// the total decrease.
pub fn sweep<T: Real>(
    problem: &Problem<'_, T>,
    activations: &mut [T],
    state: &mut DescentState<'_, '_, T>,
) -> T {
    let prims = &problem.primitives;
    let l = state.coverage.len();
    let mut decrease = T::ZERO;
    let mut k = 0;
    for p in 0..prims.count() {
        for s in prims.first_onset(p)..l as isize {
            let step = coordinate_step(prims, problem.delta, state, p, s, &mut activations[k]);
            decrease += step.decrease;
            k += 1;
        }
    }
    decrease
}
