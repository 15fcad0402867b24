//! The exact activation solver of SPEC §2 (the "H-step", also inference).
//!
//! ```text
//! minimize_a  ½ Σ_t m_t ||y_t − ŷ_t||²
//! subject to  0 ≤ a_p(s) ≤ 1,   c_t(a) = Σ_p Σ_q a_p(t−q) ≤ δ  (t = 0..L-1)
//! ```
//!
//! [`solve`] is a primal-dual interior-point method (Mehrotra predictor-
//! corrector) on this convex QP. The primal iterate is kept strictly feasible
//! (the slacks `a`, `1 − a`, `δ − c(a)` are recomputed from `a`, never carried
//! as separate variables), so every iterate is a feasible activation. Ordered
//! by onset, activations only interact with those whose support overlaps
//! theirs, so the Newton matrix `H + diag + AᵀWA` is banded with half-bandwidth
//! about `P · max Q_p`, and each Newton step is a banded Cholesky
//! factorisation: `O(n b²)` for `n = Σ_p (L + Q_p − 1)` activations.
//!
//! The result carries a [`Certificate`]: the objective, a rigorous bound
//! `gap ≥ f(a) − f*` (see [`certify`]), the iteration count, the largest
//! constraint violation and an [`Outcome`]. Nothing here allocates or panics:
//! memory comes from the caller through a [`Workspace`] sized by
//! [`Problem::workspace_len`], and bad input is an [`Outcome::BadInput`].

use crate::model::{masked_half_sq_error, Primitives};
use crate::problem::{InputError, Problem};

pub(crate) mod band;
pub mod descent;
mod ipm;
mod workspace;

use crate::real::Real;
use ipm::Ipm;

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Outcome {
    /// The certified gap is within the tolerance.
    Converged,
    /// The iteration cap was reached first; the activations are feasible.
    IterationLimit,
    /// Rounding stopped progress before the tolerance was met (happens in
    /// `f32` with very tight tolerances); the activations are feasible and the
    /// certificate says how good they are.
    Stalled,
    /// The input was rejected; the activations are untouched.
    BadInput(InputError),
}

/// What a solve certifies about its activations.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Certificate<T> {
    /// How the solve ended.
    pub outcome: Outcome,
    /// `½ Σ_t m_t ||y_t − ŷ_t||²` at the returned activations.
    pub objective: T,
    /// An upper bound on `objective − optimum` (see [`certify`]).
    pub gap: T,
    /// Interior-point iterations taken.
    pub iterations: usize,
    /// Largest violation of `0 ≤ a ≤ 1` and `c_t ≤ δ` (0 when feasible).
    pub max_violation: T,
    /// Number of nonzero activations.
    pub active: usize,
}

impl<T: Real> Certificate<T> {
    pub(super) fn rejected(e: InputError) -> Self {
        Certificate {
            outcome: Outcome::BadInput(e),
            objective: T::ZERO,
            gap: T::MAX,
            iterations: 0,
            max_violation: T::ZERO,
            active: 0,
        }
    }
}

/// Solver settings: values at run time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings<T> {
    /// Relative tolerance: stop once
    /// `gap ≤ tolerance · objective + energy_tolerance · ½ Σ_t m_t ||y_t||²`.
    pub tolerance: T,
    /// Absolute tolerance in units of the data energy `½ Σ_t m_t ||y_t||²`;
    /// it matters only when the optimum is (nearly) an exact fit, where the
    /// gap cannot fall below the rounding level of the gradient.
    pub energy_tolerance: T,
    /// Cap on interior-point iterations.
    pub max_iterations: usize,
}

impl<T: Real> Default for Settings<T> {
    /// `tolerance` 1e-8 for `f64` (as Clarabel's default relative gap) and
    /// 2e-5 for `f32`; `energy_tolerance` 1e-14 for `f64` and 1e-7 for
    /// `f32`; 100 iterations.
    fn default() -> Self {
        let double = T::EPSILON.to_f64() < 1e-10;
        Settings {
            tolerance: T::of(if double { 1e-8 } else { 2e-5 }),
            energy_tolerance: T::of(if double { 1e-14 } else { 1e-7 }),
            max_iterations: 100,
        }
    }
}

/// Sizes of the two workspace buffers a solve needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorkspaceLen {
    /// Scalars (`T`).
    pub reals: usize,
    /// Indices (`usize`).
    pub indices: usize,
}

/// Caller-provided memory for [`solve`].
#[derive(Debug)]
pub struct Workspace<'w, T> {
    /// At least [`WorkspaceLen::reals`] scalars.
    pub reals: &'w mut [T],
    /// At least [`WorkspaceLen::indices`] indices.
    pub indices: &'w mut [usize],
}

impl<T: Real> Problem<'_, T> {
    /// Workspace [`solve`] needs for this problem.
    pub fn workspace_len(&self) -> WorkspaceLen {
        let order = Order::new(&self.primitives, self.frame_count());
        workspace::Layout::new(self, &order).len()
    }
}

/// The interior-point ordering of activations: by onset, then primitive.
/// Activations whose supports overlap are then at most `bandwidth` apart.
pub(super) struct Order<'p, 'a, T> {
    prims: &'p Primitives<'a, T>,
    frames: usize,
    pub(super) n: usize,
    pub(super) bandwidth: usize,
}

impl<'p, 'a, T: Real> Order<'p, 'a, T> {
    pub(super) fn new(prims: &'p Primitives<'a, T>, frames: usize) -> Self {
        let n = prims.activation_len(frames);
        let mut order = Order {
            prims,
            frames,
            n,
            bandwidth: 0,
        };
        // The last activation overlapping (p, s) is the last one with onset
        // ≤ the end of (p, s)'s support.
        let mut i = 0;
        let mut bandwidth = 0;
        order.for_each(|p, s| {
            let end = (s + prims.length(p) as isize - 1).min(frames as isize - 1);
            let last = order.before(end + 1) - 1;
            bandwidth = bandwidth.max(last - i);
            i += 1;
        });
        order.bandwidth = bandwidth;
        order
    }

    /// Number of activations with onset `< s` (for `s ≤ L`).
    fn before(&self, s: isize) -> usize {
        self.prims
            .lengths()
            .iter()
            .map(|&q| (s - (1 - q as isize)).max(0) as usize)
            .sum()
    }

    /// Calls `f(p, s)` for every activation, in order.
    pub(super) fn for_each(&self, mut f: impl FnMut(usize, isize)) {
        let first = 1 - self.prims.max_length() as isize;
        for s in first..self.frames as isize {
            for p in 0..self.prims.count() {
                if s >= self.prims.first_onset(p) {
                    f(p, s);
                }
            }
        }
    }
}

/// Scalars of the factor buffer: the interior-point band `n (b + 1)`, or
/// the polish's reduced KKT band, whose unknowns interleave up to `L` frames
/// with the activations and so has half-bandwidth at most `b + max Q + 1`.
pub(super) fn polish_band_len(n: usize, l: usize, b: usize, qmax: usize) -> usize {
    n.saturating_add(l).saturating_mul(b + qmax + 2)
}

/// Splits `n` scalars off the front of a buffer.
pub(super) fn take<'w, T>(buf: &mut &'w mut [T], n: usize) -> &'w mut [T] {
    let (head, tail) = core::mem::take(buf).split_at_mut(n);
    *buf = tail;
    head
}

/// A rigorous bound on the suboptimality of feasible activations `a`.
///
/// With `g = ∇f(a)`, convexity gives `f* ≥ f(a) + min_{x∈C} gᵀ(x − a)`, and
/// for any `u ≥ 0` (one per frame) LP weak duality bounds the inner minimum:
/// `min_{x∈C} gᵀx ≥ Σ_i min(0, g_i + (Aᵀu)_i) − δ Σ_t u_t`. So
///
/// ```text
/// gap(a, u) = gᵀa − Σ_i min(0, g_i + (Aᵀu)_i) + δ Σ_t u_t  ≥  f(a) − f*.
/// ```
///
/// It is zero at an optimum with its KKT multipliers `u`. Returns
/// `(objective, gap)`; `u = None` uses `u = 0`. `scratch` needs
/// `2·L·D + 2·n + L + 1` scalars (a too short scratch gives `(NaN, NaN)`).
pub fn certify<T: Real>(
    problem: &Problem<'_, T>,
    activations: &[T],
    frame_duals: Option<&[T]>,
    scratch: &mut [T],
) -> (T, T) {
    let l = problem.frame_count();
    let d = problem.primitives.channels();
    let n = problem.activation_len();
    let nan = T::NAN;
    if scratch.len() < 2 * l * d + 2 * n + l + 1 || activations.len() != n {
        return (nan, nan);
    }
    let mut rest = scratch;
    let yhat = take(&mut rest, l * d);
    let resid = take(&mut rest, l * d);
    let grad = take(&mut rest, n);
    let atu = take(&mut rest, n);
    let prefix = take(&mut rest, l + 1);
    let objective = residual_and_gradient(problem, activations, yhat, resid, grad);
    let gap = match frame_duals {
        Some(u) => {
            problem.primitives.coverage_adjoint(u, prefix, atu);
            linearized_gap(grad, activations, atu, u, problem.delta)
        }
        None => {
            atu.iter_mut().for_each(|v| *v = T::ZERO);
            linearized_gap(grad, activations, atu, &[], problem.delta)
        }
    };
    (objective, gap)
}

/// `ŷ = Φa`, `r = M(ŷ − y)`, `g = Φᵀ r`; returns `½ ||r||²`.
fn residual_and_gradient<T: Real>(
    problem: &Problem<'_, T>,
    activations: &[T],
    yhat: &mut [T],
    resid: &mut [T],
    grad: &mut [T],
) -> T {
    let d = problem.primitives.channels();
    problem.primitives.reconstruct(activations, yhat);
    for (t, (r, (yh, y))) in resid
        .chunks_exact_mut(d)
        .zip(yhat.chunks_exact(d).zip(problem.frames.chunks_exact(d)))
        .enumerate()
    {
        let keep = problem.observed(t);
        for (rv, (&a, &b)) in r.iter_mut().zip(yh.iter().zip(y)) {
            *rv = if keep { a - b } else { T::ZERO };
        }
    }
    problem.primitives.correlate(resid, grad);
    masked_half_sq_error(problem.frames, yhat, problem.mask, d)
}

pub(super) fn linearized_gap<T: Real>(grad: &[T], a: &[T], atu: &[T], u: &[T], delta: T) -> T {
    let mut gap = T::ZERO;
    for ((&g, &x), &c) in grad.iter().zip(a).zip(atu) {
        gap += g * x;
        let reduced = g + c;
        if reduced < T::ZERO {
            gap -= reduced;
        }
    }
    let usum: T = u.iter().fold(T::ZERO, |acc, &v| acc + v);
    gap + delta * usum
}

/// Largest violation of the box and coverage constraints; `coverage` needs `L`
/// scalars of scratch.
pub fn max_violation<T: Real>(
    primitives: &Primitives<'_, T>,
    activations: &[T],
    delta: T,
    coverage: &mut [T],
) -> T {
    let mut worst = T::ZERO;
    for &a in activations {
        worst = worst.max(-a).max(a - T::ONE);
    }
    primitives.coverage(activations, coverage);
    for &c in coverage.iter() {
        worst = worst.max(c - delta);
    }
    worst
}

/// Solves the activation problem; `activations` receives `a` in the layout of
/// [`Primitives::activation_index`]. Never panics; bad input leaves
/// `activations` untouched and returns [`Outcome::BadInput`].
///
/// # Examples
/// ```
/// use stprim_core::model::Primitives;
/// use stprim_core::problem::Problem;
/// use stprim_core::solver::{solve, Settings, Workspace, Outcome};
/// // One 1-channel primitive [1, 1]; the data is that primitive at onset 1.
/// let prims = Primitives::new(1, &[2], &[1.0f64, 1.0], 2).unwrap();
/// let frames = [0.0, 1.0, 1.0, 0.0];
/// let problem = Problem { primitives: prims, frames: &frames, mask: None, delta: 1.0 };
/// let len = problem.workspace_len();
/// let (mut reals, mut indices) = (vec![0.0; len.reals], vec![0; len.indices]);
/// let mut a = vec![0.0; problem.activation_len()];
/// let cert = solve(&problem, &Settings::default(), &mut a,
///                  Workspace { reals: &mut reals, indices: &mut indices });
/// assert_eq!(cert.outcome, Outcome::Converged);
/// assert!((a[prims.activation_index(0, 1, 4)] - 1.0).abs() < 1e-6);
/// assert!(cert.objective < 1e-9);
/// ```
pub fn solve<T: Real>(
    problem: &Problem<'_, T>,
    settings: &Settings<T>,
    activations: &mut [T],
    work: Workspace<'_, T>,
) -> Certificate<T> {
    match check(problem, activations, &work) {
        Err(rejected) => rejected,
        Ok(()) => Ipm::new(problem, settings, work).run(activations, false),
    }
}

/// What [`solve`] checks before it starts: the problem, the activations'
/// length and the workspace's.
fn check<T: Real>(
    problem: &Problem<'_, T>,
    activations: &[T],
    work: &Workspace<'_, T>,
) -> Result<(), Certificate<T>> {
    if let Err(e) = problem.validate() {
        return Err(Certificate::rejected(e));
    }
    let n = problem.activation_len();
    if activations.len() != n {
        return Err(Certificate::rejected(InputError::ActivationsLength {
            expected: n,
            actual: activations.len(),
        }));
    }
    let need = problem.workspace_len();
    if work.reals.len() < need.reals || work.indices.len() < need.indices {
        return Err(Certificate::rejected(InputError::WorkspaceTooSmall {
            reals: need.reals,
            indices: need.indices,
        }));
    }
    Ok(())
}

/// [`solve`] for a problem near one already solved (the next alternation
/// of training, a dictionary changed a little): the activations nonzero in
/// `activations` on entry, with their neighbours, are among the first
/// round's candidates, so that the rounds start from the old optimum's
/// support. The answer is the same optimum to the same certified tolerance;
/// only the work differs. Any entries are accepted (NaN counts as nonzero).
pub fn solve_near<T: Real>(
    problem: &Problem<'_, T>,
    settings: &Settings<T>,
    activations: &mut [T],
    work: Workspace<'_, T>,
) -> Certificate<T> {
    match check(problem, activations, &work) {
        Err(rejected) => rejected,
        Ok(()) => Ipm::new(problem, settings, work).run(activations, true),
    }
}
