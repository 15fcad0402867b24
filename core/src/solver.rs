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

use crate::descent::{self, DescentState};
use crate::model::{dot, masked_half_sq_error, prefix_sums, Primitives};
use crate::real::Real;

/// Why a problem was not solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum InputError {
    /// `frames.len()` is not a multiple of the channel count.
    FramesLength {
        /// Number of scalars given.
        len: usize,
        /// Channels `D`.
        channels: usize,
    },
    /// The mask does not have one entry per frame.
    MaskLength {
        /// Frames `L`.
        expected: usize,
        /// Entries given.
        actual: usize,
    },
    /// A frame value is NaN or infinite.
    NonFiniteFrame {
        /// Frame index `t`.
        frame: usize,
        /// Channel.
        channel: usize,
    },
    /// δ is negative, NaN or infinite.
    BadDelta,
    /// The activation buffer does not have `Σ_p (L + Q_p − 1)` entries.
    ActivationsLength {
        /// Entries needed.
        expected: usize,
        /// Entries given.
        actual: usize,
    },
    /// A workspace buffer is shorter than [`Problem::workspace_len`].
    WorkspaceTooSmall {
        /// Scalars needed.
        reals: usize,
        /// Indices needed.
        indices: usize,
    },
    /// A sequence with no frames.
    NoFrames,
}

impl core::fmt::Display for InputError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            InputError::FramesLength { len, channels } => write!(
                f,
                "{len} frame values are not a whole number of {channels}-channel frames"
            ),
            InputError::MaskLength { expected, actual } => {
                write!(
                    f,
                    "mask has {actual} entries, expected one per frame ({expected})"
                )
            }
            InputError::NonFiniteFrame { frame, channel } => {
                write!(f, "frame {frame}, channel {channel} is not a finite number")
            }
            InputError::BadDelta => write!(f, "the coverage bound δ must be finite and ≥ 0"),
            InputError::ActivationsLength { expected, actual } => {
                write!(
                    f,
                    "activation buffer has {actual} entries, expected {expected}"
                )
            }
            InputError::WorkspaceTooSmall { reals, indices } => write!(
                f,
                "workspace too small: needs {reals} scalars and {indices} indices"
            ),
            InputError::NoFrames => write!(f, "the sequence has no frames"),
        }
    }
}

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
    fn rejected(e: InputError) -> Self {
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

/// One activation problem (SPEC §2).
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a, T> {
    /// The dictionary.
    pub primitives: Primitives<'a, T>,
    /// `L` frames of `D` channels, frame-major (`L · D` scalars).
    pub frames: &'a [T],
    /// `mask[t] == false` marks frame `t` as missing; `None`: all observed.
    pub mask: Option<&'a [bool]>,
    /// The coverage bound δ.
    pub delta: T,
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

impl<'a, T: Real> Problem<'a, T> {
    /// Number of frames `L`.
    pub fn frame_count(&self) -> usize {
        self.frames.len() / self.primitives.channels()
    }

    /// Number of activations `n = Σ_p (L + Q_p − 1)`.
    pub fn activation_len(&self) -> usize {
        self.primitives.activation_len(self.frame_count())
    }

    /// Workspace [`solve`] needs for this problem.
    pub fn workspace_len(&self) -> WorkspaceLen {
        let order = Order::new(&self.primitives, self.frame_count());
        let n = order.n;
        let l = self.frame_count();
        let d = self.primitives.channels();
        let band = n.saturating_mul(order.bandwidth + 1);
        WorkspaceLen {
            reals: 2 * band + 13 * n + 7 * l + 1 + l * d,
            indices: 2 * n + self.primitives.lengths().iter().sum::<usize>(),
        }
    }

    /// Checks everything [`solve`] relies on.
    pub fn validate(&self) -> Result<(), InputError> {
        let d = self.primitives.channels();
        if self.frames.len() % d != 0 {
            return Err(InputError::FramesLength {
                len: self.frames.len(),
                channels: d,
            });
        }
        let l = self.frames.len() / d;
        if l == 0 {
            return Err(InputError::NoFrames);
        }
        if let Some(m) = self.mask {
            if m.len() != l {
                return Err(InputError::MaskLength {
                    expected: l,
                    actual: m.len(),
                });
            }
        }
        if let Some(k) = self.frames.iter().position(|v| !v.is_finite()) {
            return Err(InputError::NonFiniteFrame {
                frame: k / d,
                channel: k % d,
            });
        }
        if !(self.delta.is_finite() && self.delta >= T::ZERO) {
            return Err(InputError::BadDelta);
        }
        Ok(())
    }

    fn observed(&self, t: usize) -> bool {
        self.mask.is_none_or(|m| m[t])
    }
}

/// The interior-point ordering of activations: by onset, then primitive.
/// Activations whose supports overlap are then at most `bandwidth` apart.
struct Order<'p, 'a, T> {
    prims: &'p Primitives<'a, T>,
    frames: usize,
    n: usize,
    bandwidth: usize,
}

impl<'p, 'a, T: Real> Order<'p, 'a, T> {
    fn new(prims: &'p Primitives<'a, T>, frames: usize) -> Self {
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

    /// Position of `a_p(s)` in this order.
    fn index(&self, p: usize, s: isize) -> usize {
        let rank = self.prims.lengths()[..p]
            .iter()
            .filter(|&&q| s >= 1 - q as isize)
            .count();
        self.before(s) + rank
    }

    /// Calls `f(p, s)` for every activation, in order.
    fn for_each(&self, mut f: impl FnMut(usize, isize)) {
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

/// Splits `n` scalars off the front of a buffer.
fn take<'w, T>(buf: &mut &'w mut [T], n: usize) -> &'w mut [T] {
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

fn linearized_gap<T: Real>(grad: &[T], a: &[T], atu: &[T], u: &[T], delta: T) -> T {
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
/// use stprim_core::solver::{solve, Problem, Settings, Workspace, Outcome};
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
    if let Err(e) = problem.validate() {
        return Certificate::rejected(e);
    }
    let n = problem.activation_len();
    if activations.len() != n {
        return Certificate::rejected(InputError::ActivationsLength {
            expected: n,
            actual: activations.len(),
        });
    }
    let need = problem.workspace_len();
    if work.reals.len() < need.reals || work.indices.len() < need.indices {
        return Certificate::rejected(InputError::WorkspaceTooSmall {
            reals: need.reals,
            indices: need.indices,
        });
    }
    Ipm::new(problem, settings, work).run(activations)
}

struct Ipm<'p, 'a, 'w, T> {
    problem: &'p Problem<'a, T>,
    settings: &'p Settings<T>,
    order: Order<'p, 'a, T>,
    l: usize,
    // Band matrices, row-major lower band: entry (i, j), i-b ≤ j ≤ i, at
    // i·(b+1) + j + b − i.
    hess: &'w mut [T],
    chol: &'w mut [T],
    // Per activation, in the public layout.
    x: &'w mut [T],
    z0: &'w mut [T],
    z1: &'w mut [T],
    grad: &'w mut [T],
    dx: &'w mut [T],
    dxa: &'w mut [T],
    rhs: &'w mut [T],
    tmp: &'w mut [T],
    aux: &'w mut [T],
    best: &'w mut [T],
    // Interior-point order: Newton rhs, solution, diagonal of K minus H and
    // AᵀWA.
    rhs_int: &'w mut [T],
    sol: &'w mut [T],
    kdiag: &'w mut [T],
    // Per frame.
    u: &'w mut [T],
    slack: &'w mut [T],
    adx: &'w mut [T],
    adxa: &'w mut [T],
    weight: &'w mut [T],
    tmp_l: &'w mut [T],
    prefix: &'w mut [T],
    // L·D.
    frames_buf: &'w mut [T],
    // Indices: public index of each activation in interior-point order, and
    // whether it is free (its support sees an observed frame).
    public: &'w mut [usize],
    free: &'w mut [usize],
    covering: &'w mut [usize],
}

impl<'p, 'a, 'w, T: Real> Ipm<'p, 'a, 'w, T> {
    fn new(problem: &'p Problem<'a, T>, settings: &'p Settings<T>, work: Workspace<'w, T>) -> Self {
        let l = problem.frame_count();
        let d = problem.primitives.channels();
        let order = Order::new(&problem.primitives, l);
        let n = order.n;
        let band = n * (order.bandwidth + 1);
        let mut r = work.reals;
        let mut k = work.indices;
        Ipm {
            problem,
            settings,
            l,
            hess: take(&mut r, band),
            chol: take(&mut r, band),
            x: take(&mut r, n),
            z0: take(&mut r, n),
            z1: take(&mut r, n),
            grad: take(&mut r, n),
            dx: take(&mut r, n),
            dxa: take(&mut r, n),
            rhs: take(&mut r, n),
            tmp: take(&mut r, n),
            aux: take(&mut r, n),
            best: take(&mut r, n),
            rhs_int: take(&mut r, n),
            sol: take(&mut r, n),
            kdiag: take(&mut r, n),
            u: take(&mut r, l),
            slack: take(&mut r, l),
            adx: take(&mut r, l),
            adxa: take(&mut r, l),
            weight: take(&mut r, l),
            tmp_l: take(&mut r, l),
            prefix: take(&mut r, l + 1),
            frames_buf: take(&mut r, l * d),
            public: take(&mut k, n),
            free: take(&mut k, n),
            covering: take(&mut k, problem.primitives.lengths().iter().sum()),
            order,
        }
    }

    fn n(&self) -> usize {
        self.order.n
    }

    fn b(&self) -> usize {
        self.order.bandwidth
    }

    /// Objective, gradient (into `grad`) and certified gap of `x` with duals
    /// `u`.
    fn evaluate(&mut self, use_duals: bool) -> (T, T) {
        let prims = &self.problem.primitives;
        // frames_buf holds ŷ, then the masked residual.
        prims.reconstruct(self.x, self.frames_buf);
        let d = prims.channels();
        let objective =
            masked_half_sq_error(self.problem.frames, self.frames_buf, self.problem.mask, d);
        for (t, (r, y)) in self
            .frames_buf
            .chunks_exact_mut(d)
            .zip(self.problem.frames.chunks_exact(d))
            .enumerate()
        {
            let keep = self.problem.observed(t);
            for (rv, &yv) in r.iter_mut().zip(y) {
                *rv = if keep { *rv - yv } else { T::ZERO };
            }
        }
        prims.correlate(self.frames_buf, self.grad);
        if use_duals {
            prims.coverage_adjoint(self.u, self.prefix, self.tmp);
        } else {
            self.tmp.iter_mut().for_each(|v| *v = T::ZERO);
        }
        let u: &[T] = if use_duals { self.u } else { &[] };
        let gap = linearized_gap(self.grad, self.x, self.tmp, u, self.problem.delta);
        (objective, gap.max(T::ZERO))
    }

    fn run(mut self, activations: &mut [T]) -> Certificate<T> {
        let n = self.n();
        let l = self.l;
        let delta = self.problem.delta;
        let prims = self.problem.primitives;
        let d = prims.channels();

        // Data energy sets the absolute scale of the stopping test.
        let mut energy = T::ZERO;
        for (t, y) in self.problem.frames.chunks_exact(d).enumerate() {
            if self.problem.observed(t) {
                energy += dot(y, y);
            }
        }
        energy *= T::of(0.5);

        self.build_indices();
        let free_count = self.free.iter().filter(|&&f| f == 1).count();
        if energy == T::ZERO || free_count == 0 || delta == T::ZERO {
            // a = 0 is optimal: it is feasible and ŷ = 0 is the best
            // reconstruction of zero data; with δ = 0 it is the only feasible
            // point; and activations that see no observed frame do not matter.
            self.x.iter_mut().for_each(|v| *v = T::ZERO);
            self.u.iter_mut().for_each(|v| *v = T::ZERO);
            if delta == T::ZERO {
                // Only a = 0 is feasible; duals u ≥ max|g| certify it.
                let _ = self.evaluate(false);
                let gmax = self.grad.iter().fold(T::ZERO, |m, g| m.max(g.abs()));
                self.u.iter_mut().for_each(|v| *v = gmax);
            }
            let (objective, gap) = self.evaluate(true);
            return self.finish(activations, 0, true, energy, objective - gap);
        }
        self.assemble_hessian();

        // Strictly interior start: every coverage at most δ/2.
        let total_len: usize = prims.lengths().iter().sum();
        let x0 = (delta / (T::of(2.0) * T::of_usize(total_len))).min(T::of(0.5));
        for (x, &f) in self.x.iter_mut().zip(self.free.iter()) {
            *x = if f == 1 { x0 } else { T::ZERO };
        }
        let (_, _) = self.evaluate(false);
        let mut gmax = T::ZERO;
        for &g in self.grad.iter() {
            gmax = gmax.max(g.abs());
        }
        let scale = gmax.max(energy * T::EPSILON).max(T::MIN_POSITIVE.sqrt());
        for i in 0..n {
            let on = self.free[i] == 1;
            self.z0[i] = if on { scale } else { T::ZERO };
            self.z1[i] = if on { scale } else { T::ZERO };
        }
        self.u.iter_mut().for_each(|v| *v = scale);

        let complementarity_count = T::of_usize(2 * free_count + l);
        let tol = self.settings.tolerance;
        let floor = energy * self.settings.energy_tolerance;
        // Every iterate is feasible, so the best one is the one with the
        // lowest objective, and every certificate gives a lower bound
        // f* ≥ f_k − gap_k: keep the best of each.
        let mut best_objective = T::MAX;
        let mut lower = -T::MAX;
        let mut iterations = 0;
        let mut converged = false;
        let mut stalls = 0;
        let mut regularization = T::EPSILON * T::of(16.0);
        loop {
            self.update_slacks();
            let (objective, gap) = self.evaluate(true);
            let before = best_objective - lower;
            lower = lower.max(objective - gap);
            if objective < best_objective {
                best_objective = objective;
                self.best.copy_from_slice(self.x);
            }
            if best_objective - lower < before {
                stalls = 0;
            } else {
                stalls += 1;
            }
            if best_objective - lower <= tol * best_objective + floor {
                converged = true;
                break;
            }
            if iterations >= self.settings.max_iterations || stalls >= 8 {
                break;
            }
            iterations += 1;

            let mut mu = T::ZERO;
            for i in 0..n {
                if self.free[i] == 1 {
                    mu += self.x[i] * self.z0[i] + (T::ONE - self.x[i]) * self.z1[i];
                }
            }
            for t in 0..l {
                mu += self.slack[t] * self.u[t];
            }
            mu /= complementarity_count;

            // Newton matrix and its factor.
            let mut factored = false;
            for _ in 0..6 {
                if self.factor(regularization) {
                    factored = true;
                    break;
                }
                regularization *= T::of(100.0);
            }
            if !factored {
                break;
            }

            // Predictor (affine-scaling) direction: rhs = −g.
            for i in 0..n {
                self.rhs[i] = -self.grad[i];
            }
            self.newton_solve(true);
            prims.coverage(self.dxa, self.adxa);
            let alpha_aff = self.step_length(true);
            let mut mu_aff = T::ZERO;
            for i in 0..n {
                if self.free[i] == 1 {
                    let x = self.x[i];
                    let dx = self.dxa[i];
                    let z0 = self.z0[i];
                    let z1 = self.z1[i];
                    let s1 = T::ONE - x;
                    let dz0 = -z0 - z0 / x * dx;
                    let dz1 = -z1 + z1 / s1 * dx;
                    mu_aff += (x + alpha_aff * dx) * (z0 + alpha_aff * dz0)
                        + (s1 - alpha_aff * dx) * (z1 + alpha_aff * dz1);
                }
            }
            for t in 0..l {
                let s = self.slack[t];
                let u = self.u[t];
                let du = -u + u / s * self.adxa[t];
                mu_aff += (s - alpha_aff * self.adxa[t]) * (u + alpha_aff * du);
            }
            mu_aff /= complementarity_count;
            let ratio = (mu_aff / mu).max(T::ZERO).min(T::ONE);
            let sigma_mu = ratio * ratio * ratio * mu;

            // Corrector: rhs = −g + τ0/x − τ1/s1 − Aᵀ(τc/s_c).
            for t in 0..l {
                let s = self.slack[t];
                let u = self.u[t];
                let du = -u + u / s * self.adxa[t];
                self.tmp_l[t] = (sigma_mu + self.adxa[t] * du) / s;
            }
            prims.coverage_adjoint(self.tmp_l, self.prefix, self.tmp);
            for i in 0..n {
                if self.free[i] == 1 {
                    let x = self.x[i];
                    let s1 = T::ONE - x;
                    let dx = self.dxa[i];
                    let dz0 = -self.z0[i] - self.z0[i] / x * dx;
                    let dz1 = -self.z1[i] + self.z1[i] / s1 * dx;
                    let tau0 = sigma_mu - dx * dz0;
                    let tau1 = sigma_mu + dx * dz1;
                    self.rhs[i] = -self.grad[i] + tau0 / x - tau1 / s1 - self.tmp[i];
                    // Keep τ for the dual update.
                    self.dxa[i] = tau0;
                    self.aux[i] = tau1;
                } else {
                    self.rhs[i] = T::ZERO;
                }
            }
            // τc stays in tmp_l (as τc / s_c).
            self.newton_solve(false);
            prims.coverage(self.dx, self.adx);

            // Dual directions, computed in place into the step.
            let alpha_max = self.step_length_corrector();
            let alpha = (alpha_max * T::of(0.99)).min(T::ONE);
            if !self.take_step(alpha) {
                stalls = 8;
            }
        }
        self.x.copy_from_slice(self.best);
        self.finish(activations, iterations, converged, energy, lower)
    }

    /// Writes the public-order index of every activation and marks the ones
    /// whose support contains an observed frame.
    fn build_indices(&mut self) {
        let prims = self.problem.primitives;
        let l = self.l;
        let mut i = 0;
        let problem = self.problem;
        let public = &mut *self.public;
        let free = &mut *self.free;
        self.order.for_each(|p, s| {
            public[i] = prims.activation_index(p, s, l);
            let lo = s.max(0) as usize;
            let hi = ((s + prims.length(p) as isize) as usize).min(l);
            free[i] = usize::from((lo..hi).any(|t| problem.observed(t)));
            i += 1;
        });
        // `free` is read by public index below; permute it.
        for k in 0..self.n() {
            self.tmp[self.public[k]] = T::of_usize(self.free[k]);
        }
        for k in 0..self.n() {
            self.free[k] = usize::from(self.tmp[k] != T::ZERO);
        }
    }

    /// `H = Φᵀ M Φ` in band storage (interior-point order).
    fn assemble_hessian(&mut self) {
        let prims = self.problem.primitives;
        let b = self.b();
        let w = b + 1;
        self.hess.iter_mut().for_each(|v| *v = T::ZERO);
        for t in 0..self.l {
            if !self.problem.observed(t) {
                continue;
            }
            let mut m = 0;
            for p in 0..prims.count() {
                for q in 0..prims.length(p) {
                    let s = t as isize - q as isize;
                    self.covering[m] = self.order.index(p, s);
                    m += 1;
                }
            }
            // Pair (p, q) ↔ covering[k]; walk the pairs.
            let mut ka = 0;
            for pa in 0..prims.count() {
                for qa in 0..prims.length(pa) {
                    let ia = self.covering[ka];
                    let wa = prims.column(pa, qa);
                    let mut kb = 0;
                    for pb in 0..prims.count() {
                        for qb in 0..prims.length(pb) {
                            let ib = self.covering[kb];
                            if ib <= ia {
                                let v = dot(wa, prims.column(pb, qb));
                                self.hess[ia * w + ib + b - ia] += v;
                            }
                            kb += 1;
                        }
                    }
                    ka += 1;
                }
            }
        }
    }

    /// `(AᵀWA)_ii` for the weights last factored.
    fn cov_diag(&self, i: usize) -> T {
        if self.free[self.public[i]] == 0 {
            return T::ZERO;
        }
        let (lo, hi) = self.support(i);
        self.prefix[hi] - self.prefix[lo]
    }

    /// Support `[lo, hi)` of the activation at interior-point position `i`.
    fn support(&self, i: usize) -> (usize, usize) {
        let (p, s) = self.position(i);
        let lo = s.max(0) as usize;
        let hi = ((s + self.problem.primitives.length(p) as isize) as usize).min(self.l);
        (lo, hi)
    }

    /// `(p, s)` of interior-point position `i`.
    fn position(&self, i: usize) -> (usize, isize) {
        let prims = &self.problem.primitives;
        let k = self.public[i];
        let mut offset = 0;
        for p in 0..prims.count() {
            let m = prims.onsets(p, self.l);
            if k < offset + m {
                return (p, prims.first_onset(p) + (k - offset) as isize);
            }
            offset += m;
        }
        (0, 0)
    }

    /// Forms `K = H + diag(z0/x + z1/(1−x)) + Aᵀ diag(u/s_c) A + ρI` and
    /// factors it; `false` if a pivot is not positive.
    fn factor(&mut self, rho: T) -> bool {
        let n = self.n();
        let b = self.b();
        let w = b + 1;
        for t in 0..self.l {
            self.weight[t] = self.u[t] / self.slack[t];
        }
        prefix_sums(self.weight, self.prefix);
        let mut max_diag = T::ZERO;
        for i in 0..n {
            let (lo_i, hi_i) = self.support(i);
            let pi = self.public[i];
            let j0 = i.saturating_sub(b);
            for j in j0..=i {
                let (lo_j, hi_j) = self.support(j);
                let lo = lo_i.max(lo_j);
                let hi = hi_i.min(hi_j);
                let cov = if lo < hi {
                    self.prefix[hi] - self.prefix[lo]
                } else {
                    T::ZERO
                };
                let k = i * w + j + b - i;
                self.chol[k] = self.hess[k] + cov;
            }
            let k = i * w + b;
            if self.free[pi] == 1 {
                let x = self.x[pi];
                self.chol[k] += self.z0[pi] / x + self.z1[pi] / (T::ONE - x);
            } else {
                // A fixed activation: decouple it (its row is zeroed below).
                for j in j0..i {
                    self.chol[i * w + j + b - i] = T::ZERO;
                }
                self.chol[k] = T::ONE;
            }
            max_diag = max_diag.max(self.hess[k]);
        }
        // Fixed activations: zero their column too.
        for i in 0..n {
            if self.free[self.public[i]] == 0 {
                for r in i + 1..(i + b + 1).min(n) {
                    self.chol[r * w + i + b - r] = T::ZERO;
                }
            }
        }
        // Relative to H, not to the barrier terms, which grow without bound
        // near the solution and would bias the Newton step.
        let ridge = rho * max_diag;
        for i in 0..n {
            self.chol[i * w + b] += ridge;
            let h = if self.free[self.public[i]] == 1 {
                self.hess[i * w + b]
            } else {
                T::ZERO
            };
            self.kdiag[i] = self.chol[i * w + b] - h - self.cov_diag(i);
        }
        cholesky_band(self.chol, n, b)
    }

    /// Solves `K dx = rhs` (public layout) into `dxa` (affine) or `dx`, with
    /// two rounds of iterative refinement: near the solution `K` mixes
    /// barrier terms of very different sizes, and without refinement the
    /// residual of the solve would show up as dual infeasibility.
    fn newton_solve(&mut self, affine: bool) {
        let n = self.n();
        let b = self.b();
        for i in 0..n {
            let k = self.public[i];
            let v = if self.free[k] == 1 {
                self.rhs[k]
            } else {
                T::ZERO
            };
            self.rhs_int[i] = v;
            self.sol[i] = v;
        }
        band_solve(self.chol, n, b, self.sol);
        for _ in 0..REFINEMENT_ROUNDS {
            self.apply_newton_matrix();
            for i in 0..n {
                self.tmp[i] = self.rhs_int[i] - self.tmp[i];
            }
            band_solve(self.chol, n, b, self.tmp);
            for i in 0..n {
                self.sol[i] += self.tmp[i];
            }
        }
        let out = if affine {
            &mut *self.dxa
        } else {
            &mut *self.dx
        };
        for i in 0..n {
            out[self.public[i]] = self.sol[i];
        }
    }

    /// `tmp = K sol` (interior-point order) for the matrix last factored.
    fn apply_newton_matrix(&mut self) {
        let n = self.n();
        let b = self.b();
        let w = b + 1;
        for i in 0..n {
            self.tmp[i] = self.kdiag[i] * self.sol[i];
        }
        for i in 0..n {
            if self.free[self.public[i]] == 0 {
                continue;
            }
            let j0 = i.saturating_sub(b);
            let row = &self.hess[i * w..i * w + w];
            let mut acc = row[b] * self.sol[i];
            for j in j0..i {
                if self.free[self.public[j]] == 0 {
                    continue;
                }
                let h = row[j + b - i];
                acc += h * self.sol[j];
                self.tmp[j] += h * self.sol[i];
            }
            self.tmp[i] += acc;
        }
        // Aᵀ W A sol through a difference array over frames.
        let l = self.l;
        self.prefix.iter_mut().for_each(|v| *v = T::ZERO);
        for i in 0..n {
            if self.free[self.public[i]] == 1 {
                let (lo, hi) = self.support(i);
                self.prefix[lo] += self.sol[i];
                self.prefix[hi] -= self.sol[i];
            }
        }
        let mut run = T::ZERO;
        for t in 0..l {
            run += self.prefix[t];
            self.adx[t] = run * self.weight[t];
        }
        prefix_sums(self.adx, self.prefix);
        for i in 0..n {
            if self.free[self.public[i]] == 1 {
                let (lo, hi) = self.support(i);
                self.tmp[i] += self.prefix[hi] - self.prefix[lo];
            }
        }
    }

    /// Largest step in `[0, 1]` along the affine direction keeping all
    /// slacks and duals nonnegative.
    fn step_length(&self, _affine: bool) -> T {
        let mut alpha = T::ONE;
        for i in 0..self.n() {
            if self.free[i] == 0 {
                continue;
            }
            let x = self.x[i];
            let s1 = T::ONE - x;
            let dx = self.dxa[i];
            let dz0 = -self.z0[i] - self.z0[i] / x * dx;
            let dz1 = -self.z1[i] + self.z1[i] / s1 * dx;
            alpha = limit(alpha, x, dx);
            alpha = limit(alpha, s1, -dx);
            alpha = limit(alpha, self.z0[i], dz0);
            alpha = limit(alpha, self.z1[i], dz1);
        }
        for t in 0..self.l {
            let s = self.slack[t];
            let u = self.u[t];
            let du = -u + u / s * self.adxa[t];
            alpha = limit(alpha, s, -self.adxa[t]);
            alpha = limit(alpha, u, du);
        }
        alpha
    }

    /// Computes the corrector's dual directions (into `dxa` for Δz0, `aux`
    /// for Δz1, `tmp_l` for Δu) and returns the largest feasible step.
    fn step_length_corrector(&mut self) -> T {
        let mut alpha = T::ONE;
        for i in 0..self.n() {
            if self.free[i] == 0 {
                self.dxa[i] = T::ZERO;
                self.aux[i] = T::ZERO;
                continue;
            }
            let x = self.x[i];
            let s1 = T::ONE - x;
            let dx = self.dx[i];
            let tau0 = self.dxa[i];
            let tau1 = self.aux[i];
            let dz0 = tau0 / x - self.z0[i] - self.z0[i] / x * dx;
            let dz1 = tau1 / s1 - self.z1[i] + self.z1[i] / s1 * dx;
            self.dxa[i] = dz0;
            self.aux[i] = dz1;
            alpha = limit(alpha, x, dx);
            alpha = limit(alpha, s1, -dx);
            alpha = limit(alpha, self.z0[i], dz0);
            alpha = limit(alpha, self.z1[i], dz1);
        }
        for t in 0..self.l {
            let s = self.slack[t];
            let u = self.u[t];
            let du = self.tmp_l[t] - u + u / s * self.adx[t];
            self.tmp_l[t] = du;
            alpha = limit(alpha, s, -self.adx[t]);
            alpha = limit(alpha, u, du);
        }
        alpha
    }

    /// Moves by `alpha`; halves the step while rounding would leave the
    /// recomputed slacks nonpositive. `false` if no step was possible.
    fn take_step(&mut self, mut alpha: T) -> bool {
        let n = self.n();
        // Save x into `rhs` (free after the Newton solves) to retry from.
        self.rhs.copy_from_slice(self.x);
        for _ in 0..40 {
            let mut ok = true;
            for i in 0..n {
                if self.free[i] == 1 {
                    let x = self.rhs[i] + alpha * self.dx[i];
                    if !(x > T::ZERO && x < T::ONE) {
                        ok = false;
                    }
                    self.x[i] = x;
                }
            }
            if ok {
                self.problem.primitives.coverage(self.x, self.adxa);
                ok = self.adxa.iter().all(|&c| self.problem.delta - c > T::ZERO);
            }
            if ok {
                for i in 0..n {
                    if self.free[i] == 1 {
                        self.z0[i] = (self.z0[i] + alpha * self.dxa[i]).max(T::MIN_POSITIVE);
                        self.z1[i] = (self.z1[i] + alpha * self.aux[i]).max(T::MIN_POSITIVE);
                    }
                }
                for t in 0..self.l {
                    self.u[t] = (self.u[t] + alpha * self.tmp_l[t]).max(T::MIN_POSITIVE);
                }
                return true;
            }
            alpha *= T::of(0.5);
        }
        self.x.copy_from_slice(self.rhs);
        false
    }

    fn update_slacks(&mut self) {
        self.problem.primitives.coverage(self.x, self.slack);
        for s in self.slack.iter_mut() {
            *s = self.problem.delta - *s;
        }
    }

    /// Rounds activations that are zero to tolerance to exactly zero (when
    /// the certificate stays within tolerance), writes them out and
    /// certifies the result against the best lower bound `lower` found.
    fn finish(
        &mut self,
        activations: &mut [T],
        iterations: usize,
        converged: bool,
        energy: T,
        mut lower: T,
    ) -> Certificate<T> {
        let tol = self.settings.tolerance;
        let floor = energy * self.settings.energy_tolerance;
        let within = |obj: T, lower: T| obj - lower <= tol * obj + floor;
        let (mut objective, gap) = self.evaluate(true);
        lower = lower.max(objective - gap);
        if !within(objective, lower) {
            // Short of a certificate (rounding stalls the interior-point
            // method first in f32): polish with feasible coordinate descent,
            // which only ever lowers the objective.
            let mut state = DescentState {
                residual: &mut *self.frames_buf,
                coverage: &mut *self.slack,
            };
            state.reset(self.problem, self.x);
            for _ in 0..POLISH_SWEEPS {
                let decrease = descent::sweep(self.problem, self.x, &mut state);
                if decrease <= tol * objective * T::of(1e-3) || decrease.is_nan() {
                    break;
                }
            }
            let (o, g) = self.evaluate(true);
            objective = o;
            lower = lower.max(o - g);
        }
        let mut kept = objective;
        // Snap tiny activations to 0 (a sparse answer) at the largest
        // threshold that keeps the certificate within tolerance (or, short of
        // convergence, does not worsen the objective).
        self.best.copy_from_slice(self.x);
        let mut threshold = T::of(1e-3);
        while threshold > T::EPSILON {
            for (x, &b) in self.x.iter_mut().zip(self.best.iter()) {
                *x = if b < threshold { T::ZERO } else { b };
            }
            let (o, g) = self.evaluate(true);
            let lb = lower.max(o - g);
            if within(o, lb) || (!converged && o <= objective) {
                lower = lb;
                kept = o;
                break;
            }
            threshold *= T::of(0.01);
        }
        if threshold <= T::EPSILON {
            self.x.copy_from_slice(self.best);
        }
        let objective = kept;
        let gap = (objective - lower).max(T::ZERO);
        activations.copy_from_slice(self.x);
        let violation = max_violation(
            &self.problem.primitives,
            activations,
            self.problem.delta,
            self.slack,
        );
        let outcome = if converged || within(objective, lower) {
            Outcome::Converged
        } else if iterations >= self.settings.max_iterations {
            Outcome::IterationLimit
        } else {
            Outcome::Stalled
        };
        Certificate {
            outcome,
            objective,
            gap,
            iterations,
            max_violation: violation,
            active: activations.iter().filter(|&&a| a != T::ZERO).count(),
        }
    }
}

const REFINEMENT_ROUNDS: usize = 2;
const POLISH_SWEEPS: usize = 50;

/// Largest `a ≤ alpha` with `v + a·dv ≥ 0` (for `v > 0`).
#[inline]
fn limit<T: Real>(alpha: T, v: T, dv: T) -> T {
    if dv < T::ZERO {
        alpha.min(-v / dv)
    } else {
        alpha
    }
}

/// In-place Cholesky factorisation `K = LLᵀ` of a symmetric band matrix in
/// row-major lower band storage (half-bandwidth `b`); `false` on a
/// nonpositive pivot.
pub(crate) fn cholesky_band<T: Real>(a: &mut [T], n: usize, b: usize) -> bool {
    let w = b + 1;
    for i in 0..n {
        let j0 = i.saturating_sub(b);
        for j in j0..=i {
            let k0 = j0.max(j.saturating_sub(b));
            // L[i][k] at i·w + k + b − i; L[j][k] at j·w + k + b − j.
            let ri = i * w + b - i;
            let rj = j * w + b - j;
            let s = a[ri + j] - dot(&a[ri + k0..ri + j], &a[rj + k0..rj + j]);
            if j == i {
                if s <= T::ZERO || !s.is_finite() {
                    return false;
                }
                a[i * w + b] = s.sqrt();
            } else {
                a[ri + j] = s / a[j * w + b];
            }
        }
    }
    true
}

/// Solves `LLᵀ x = r` in place with a factor from [`cholesky_band`].
pub(crate) fn band_solve<T: Real>(l: &[T], n: usize, b: usize, r: &mut [T]) {
    let w = b + 1;
    for i in 0..n {
        let j0 = i.saturating_sub(b);
        let ri = i * w + b - i;
        let s = r[i] - dot(&l[ri + j0..ri + i], &r[j0..i]);
        r[i] = s / l[i * w + b];
    }
    for i in (0..n).rev() {
        let xi = r[i] / l[i * w + b];
        r[i] = xi;
        let j0 = i.saturating_sub(b);
        let ri = i * w + b - i;
        for (rk, &lik) in r[j0..i].iter_mut().zip(&l[ri + j0..ri + i]) {
            *rk -= lik * xi;
        }
    }
}
