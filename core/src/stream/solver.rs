//! The streaming solver: a primal active-set (working-set) method on the
//! live activations, warm-started from the frame before, that reaches each
//! frame's receding-horizon optimum (SPEC §8): the problem of SPEC §2 over
//! the frames seen so far, the final activations fixed, the coverage of the
//! frames to come kept feasible.
//!
//! # Why a working set
//!
//! The optimum is sparse: of the `P·(Λ+1)` live activations only a few
//! dozen are nonzero. The solver keeps those in a *free set* of at most `F`
//! activations, with their Hessian `H` (the exact Gram matrix of their
//! shifted primitives over the frames seen so far, dense, `F × F`) and
//! their exact gradients. Frames whose coverage sits at δ are *held*
//! (equality constraints, at most [`F`]). Each iteration solves the
//! working set's equality-constrained problem exactly (Cholesky of `H`, the
//! held frames through their Schur complement, one step of iterative
//! refinement), then steps as far as the box and every frame's coverage
//! allow, adding the constraint that blocks, or at the working set's
//! optimum releases a held frame whose multiplier has the wrong sign, or
//! frees the activation whose gradient most violates optimality. When none
//! does, the frame is at its receding-horizon optimum. This is the method
//! of qpOASES' online active set strategy, on a problem whose working set
//! changes little from one frame to the next.
//!
//! # Gradients outside the free set
//!
//! Pricing needs the gradient of every activation on a bound. Keeping them
//! all exact would cost a correlation of every step's residual change with
//! every shifted primitive. Instead each keeps the gradient last computed
//! exactly (from the window's residuals, `Q_p·D` multiply-adds) plus the
//! new frames' exact data terms; a rotation renews a share of them every
//! frame, and pricing verifies a candidate exactly before it enters. With
//! `certify` every pricing pass computes them all exactly, so that a frame
//! that ends `Optimal` is at its receding-horizon optimum to the tolerance.
//! A periodic refresh of the free set's gradients and of the coverage
//! bounds the rounding drift of `f32`.
//!
//! # Memory
//!
//! The free set's Hessian lives in the upper triangle of one `F × F`
//! matrix and its Cholesky factor in the strictly lower one (its diagonal
//! apart): the factor is rebuilt from `H` every iteration. The held frames'
//! Schur complement is `H × H`; the solves it needs are redone rather
//! than stored. Functions called from several places are kept out of line
//! (`#[inline(never)]`): one copy of each fits a device's flash.

// Dense linear algebra over index ranges reads as the formulas do.
#![allow(clippy::needless_range_loop)]

use super::ring::{slot, Rings};
use crate::model::{dot, Primitives};

/// Ridge added to the diagonal of `H` before it is factored, relative to
/// its largest diagonal entry: shifts of a smooth primitive a frame apart
/// are nearly collinear. Iterative refinement removes its effect on the
/// step wherever `H` is better conditioned than `1 / RIDGE`.
const RIDGE: f32 = 1e-6;

/// A held frame whose Schur complement pivot is below this fraction of its
/// diagonal entry depends on the other held frames (held rows become
/// dependent when the free set changes).
const DEPENDENT: f32 = 1e-5;

/// Optimality tolerance of a gradient, relative to the activation's
/// curvature over the frames seen: its optimal move is then below this in
/// strength units.
pub const OPTIMALITY: f32 = 1e-5;

/// A step moving no activation by more than this is the working set's
/// optimum (activations are in `[0, 1]`, in `f32`).
const ROUNDING_MOVE: f32 = 1e-6;

/// A frame's coverage change below this is rounding (the held frames' rows
/// are satisfied to about this).
const COVERAGE_ROUNDING: f32 = 1e-6;

/// The coverage the solver keeps is this fraction inside δ.
const COVERAGE_MARGIN: f32 = 3e-5;

/// Activations on a bound verified per pricing pass, worst estimate first.
const CANDIDATES: usize = 8;

/// A step within this fraction of the full Newton step lands on the working
/// set's optimum.
const FULL_STEP: f32 = 1e-3;

/// What the working set did, counted over an encoder's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SolverCounters {
    /// Activations freed by pricing.
    pub entered: u64,
    /// Free activations that reached a bound.
    pub bounded: u64,
    /// Frames whose coverage became held.
    pub held: u64,
    /// Held frames released (wrong-sign multiplier, or dependent).
    pub released: u64,
    /// Exact gradients computed for pricing (rotation included).
    pub exact_gradients: u64,
    /// Newton steps (factorisations).
    pub steps: u64,
    /// The largest free set.
    pub largest_free: u64,
    /// The most frames held at once.
    pub most_held: u64,
}

impl SolverCounters {
    /// All zero.
    pub const ZERO: SolverCounters = SolverCounters {
        entered: 0,
        bounded: 0,
        held: 0,
        released: 0,
        exact_gradients: 0,
        steps: 0,
        largest_free: 0,
        most_held: 0,
    };
}

/// One activation `a_p(s)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Item {
    pub p: usize,
    pub s: i64,
}

/// How a frame's iterations ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// At the receding-horizon optimum (to the stored gradients; certified
    /// with `certify`).
    Optimal,
    /// The iteration budget ran out first (feasible, and no worse than
    /// where it started).
    Budget,
    /// The free set or the held frames are at capacity.
    Full,
}

/// The frames the objective and the constraints range over.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Horizon {
    /// The stream's first frame.
    pub first: i64,
    /// The last frame seen.
    pub now: i64,
    /// Latency `Λ`.
    pub latency: i64,
    /// The stream has ended: no frame after `now` exists (or will).
    pub ended: bool,
    /// Coverage bound δ.
    pub delta: f32,
    /// Most free activations (≤ `F`).
    pub free_limit: usize,
    /// Most held frames (≤ `H`).
    pub held_limit: usize,
}

impl Horizon {
    /// The coverage bound the solver keeps: δ less a margin for the `f32`
    /// rounding of sums over hundreds of activations (measured 1e-5 of δ
    /// on CMU walking), so that what is emitted is feasible in exact
    /// arithmetic too.
    #[inline]
    pub fn bound(&self) -> f32 {
        self.delta * (1.0 - COVERAGE_MARGIN)
    }

    /// The oldest live onset.
    #[inline]
    pub fn oldest(&self) -> i64 {
        self.now - self.latency
    }

    /// `a_p(s)` is live: not final, and an onset of this stream.
    #[inline]
    pub fn live(&self, q: usize, s: i64) -> bool {
        s >= self.oldest() && s <= self.now && s > self.first - q as i64
    }

    /// Frame `τ`'s coverage is constrained.
    #[inline]
    pub fn constrained(&self, t: i64) -> bool {
        t >= self.first && (!self.ended || t <= self.now)
    }
}

/// The free set (at most `F`) and the held frames (at most `H`), with the
/// free set's Hessian.
#[derive(Debug, Clone)]
pub(crate) struct WorkingSet<const F: usize, const H: usize> {
    len: usize,
    items: [Item; F],
    // H in the upper triangle and on the diagonal, its Cholesky factor L
    // strictly below (its diagonal in `pivots`).
    matrix: [[f32; F]; F],
    pivots: [f32; F],
    gradient: [f32; F],
    direction: [f32; F],
    correction: [f32; F],
    rhs: [f32; F],
    // Moves not yet applied to the residuals.
    pending: [f32; F],
    held_len: usize,
    held: [i64; H],
    multipliers: [f32; H],
    multiplier_correction: [f32; H],
    // The held frames' Schur complement `A K⁻¹ Aᵀ`, factored in place.
    schur: [[f32; H]; H],
}

impl<const F: usize, const H: usize> WorkingSet<F, H> {
    /// Empty: every field zero.
    pub const fn new() -> Self {
        WorkingSet {
            len: 0,
            items: [Item { p: 0, s: 0 }; F],
            matrix: [[0.0; F]; F],
            pivots: [0.0; F],
            gradient: [0.0; F],
            direction: [0.0; F],
            correction: [0.0; F],
            rhs: [0.0; F],
            pending: [0.0; F],
            held_len: 0,
            held: [0; H],
            multipliers: [0.0; H],
            multiplier_correction: [0.0; H],
            schur: [[0.0; H]; H],
        }
    }

    /// Forgets everything (a new stream).
    pub fn clear(&mut self) {
        self.len = 0;
        self.held_len = 0;
    }

    /// `H_ij`.
    #[inline]
    fn h(&self, i: usize, j: usize) -> f32 {
        if i <= j {
            self.matrix[i][j]
        } else {
            self.matrix[j][i]
        }
    }

    /// `H_ij = H_ji = v`.
    #[inline]
    fn set_h(&mut self, i: usize, j: usize, v: f32) {
        if i <= j {
            self.matrix[i][j] = v;
        } else {
            self.matrix[j][i] = v;
        }
    }

    /// `(H x)_i` over the free set.
    #[inline(never)]
    fn h_times(&self, i: usize, x: &[f32; F]) -> f32 {
        let mut v = 0.0;
        for j in 0..i {
            v += self.matrix[j][i] * x[j];
        }
        for j in i..self.len {
            v += self.matrix[i][j] * x[j];
        }
        v
    }

    /// `L_ij` for `j ≤ i`.
    #[inline]
    fn l(&self, i: usize, j: usize) -> f32 {
        if i == j {
            self.pivots[i]
        } else {
            self.matrix[i][j]
        }
    }

    /// Solves `L Lᵀ x = b` in place over the free set.
    #[inline(never)]
    fn solve(&self, x: &mut [f32; F]) {
        let n = self.len;
        for i in 0..n {
            let mut v = x[i];
            for k in 0..i {
                v -= self.matrix[i][k] * x[k];
            }
            x[i] = v / self.pivots[i];
        }
        for i in (0..n).rev() {
            let mut v = x[i];
            for k in i + 1..n {
                v -= self.matrix[k][i] * x[k];
            }
            x[i] = v / self.pivots[i];
        }
    }

    /// Cholesky of `H + ridge·I` into the lower triangle; `false` if it
    /// fails.
    #[inline(never)]
    fn factorize(&mut self, ridge: f32) -> bool {
        let n = self.len;
        for i in 0..n {
            for j in 0..=i {
                let mut v = self.matrix[j][i];
                if i == j {
                    v += ridge;
                }
                for k in 0..j {
                    v -= self.l(i, k) * self.l(j, k);
                }
                if i == j {
                    if !(v > 0.0 && v.is_finite()) {
                        return false;
                    }
                    self.pivots[i] = libm::sqrtf(v);
                } else {
                    self.matrix[i][j] = v / self.pivots[j];
                }
            }
        }
        true
    }
}

/// One frame's work on the rings and the working set.
pub(crate) struct Solver<
    'a,
    const D: usize,
    const P: usize,
    const Q: usize,
    const N: usize,
    const F: usize,
    const H: usize,
> {
    pub rings: &'a mut Rings<D, P, N>,
    pub set: &'a mut WorkingSet<F, H>,
    pub prims: &'a Primitives<'a, f32>,
    pub horizon: Horizon,
    /// `‖W_p‖_F` of each primitive.
    pub norms: &'a [f32; P],
    /// `Σ_{q' ≤ q} ‖w_{p,q'}‖²`: the curvature of an activation whose
    /// support is seen over a range of lags is a difference of two.
    pub energies: &'a [[f32; Q]; P],
    /// Frame-indexed scratch (coverage changes, multiplier sums).
    pub scratch: &'a mut [f32; N],
    /// The step length of the last move.
    pub last_alpha: f32,
    /// What the working set did.
    pub counters: &'a mut SolverCounters,
}

/// What blocked a step.
#[derive(Debug, Clone, Copy)]
enum Block {
    /// Free activation at this position reaches a bound.
    Bound(usize, f32),
    /// This frame's coverage reaches δ.
    Frame(i64),
}

/// Where [`Solver::kkt_solve`] writes.
#[derive(Clone, Copy)]
enum Target {
    Step,
    Correction,
}

impl<
        const D: usize,
        const P: usize,
        const Q: usize,
        const N: usize,
        const F: usize,
        const H: usize,
    > Solver<'_, D, P, Q, N, F, H>
{
    fn end(&self, item: Item) -> i64 {
        item.s + self.prims.length(item.p) as i64 - 1
    }

    fn covers(&self, it: Item, t: i64) -> bool {
        it.s <= t && t <= self.end(it)
    }

    /// Every frame in `a ..= b` was observed (`a > b`: none to check).
    fn all_observed(&self, a: i64, b: i64) -> bool {
        if a > b {
            return true;
        }
        let total = |t: i64| {
            if t < self.horizon.first {
                0
            } else {
                self.rings.observed_total[slot::<N>(t)]
            }
        };
        a >= self.horizon.first && total(b).wrapping_sub(total(a - 1)) as i64 == b - a + 1
    }

    /// The exact Hessian entry of two activations: their shifted
    /// primitives' inner product over the objective's frames.
    #[inline(never)]
    fn hessian_entry(&self, a: Item, b: Item) -> f32 {
        let lo = a.s.max(b.s).max(self.horizon.first);
        let hi = self.end(a).min(self.end(b)).min(self.horizon.now);
        if lo > hi {
            return 0.0;
        }
        if self.all_observed(lo, hi) {
            // Columns are contiguous, frame-major: one long dot product.
            let d = self.prims.channels();
            let (wa, wb) = (self.prims.primitive(a.p), self.prims.primitive(b.p));
            let (qa, qb) = ((lo - a.s) as usize * d, (lo - b.s) as usize * d);
            let len = (hi - lo + 1) as usize * d;
            return dot(&wa[qa..qa + len], &wb[qb..qb + len]);
        }
        let mut h = 0.0;
        for t in lo..=hi {
            if self.rings.observed[slot::<N>(t)] {
                h += dot(
                    self.prims.column(a.p, (t - a.s) as usize),
                    self.prims.column(b.p, (t - b.s) as usize),
                );
            }
        }
        h
    }

    /// The exact gradient of `a_p(s)` from the window's residuals.
    #[inline(never)]
    fn exact_gradient(&self, p: usize, s: i64) -> f32 {
        let hi = (s + self.prims.length(p) as i64 - 1).min(self.horizon.now);
        let d = self.prims.channels();
        let mut g = 0.0;
        for t in s.max(self.horizon.first)..=hi {
            let k = slot::<N>(t);
            if self.rings.observed[k] {
                g += dot(
                    self.prims.column(p, (t - s) as usize),
                    &self.rings.residuals[k][..d],
                );
            }
        }
        g
    }

    /// The coverage of the frames live activations cover, summed afresh.
    fn rebuild_coverage(&mut self) {
        let lo = self.horizon.oldest();
        let qmax = self.prims.max_length() as i64;
        let hi = self.horizon.now + qmax - 1;
        for t in lo..=hi {
            self.rings.coverage[slot::<N>(t)] = 0.0;
        }
        for p in 0..self.prims.count() {
            let q = self.prims.length(p) as i64;
            for s in (lo - q + 1).max(self.horizon.first - q + 1)..=self.horizon.now {
                let a = self.rings.activation(p, s);
                if a == 0.0 {
                    continue;
                }
                for t in s.max(lo)..=(s + q - 1) {
                    self.rings.coverage[slot::<N>(t)] += a;
                }
            }
        }
    }

    /// The coverage and the free set's gradients computed afresh (bounds
    /// the rounding drift of `f32`; the residuals of a frame are only
    /// updated while it is in the window, a bounded number of times).
    pub fn refresh(&mut self) {
        self.flush_residuals();
        self.rebuild_coverage();
        for m in 0..self.set.len {
            let it = self.set.items[m];
            let g = self.exact_gradient(it.p, it.s);
            self.set.gradient[m] = g;
            self.rings.gradients[it.p][slot::<N>(it.s)] = g;
        }
    }

    /// Frame `t` enters the objective (observed, with values `y`) or is
    /// missing: its residual, its data term in the gradient of every live
    /// activation covering it, and in the free set's Hessian.
    pub fn ingest(&mut self, t: i64, frame: Option<&[f32]>) {
        let d = self.prims.channels();
        let k = slot::<N>(t);
        self.rings.observed[k] = frame.is_some();
        let before = if t > self.horizon.first {
            self.rings.observed_total[slot::<N>(t - 1)]
        } else {
            0
        };
        self.rings.observed_total[k] = before.wrapping_add(u32::from(frame.is_some()));
        let Some(y) = frame else {
            self.rings.residuals[k] = [0.0; D];
            return;
        };
        let mut r = [0.0f32; D];
        for (rc, &yc) in r[..d].iter_mut().zip(y) {
            *rc = -yc;
        }
        for p in 0..self.prims.count() {
            for q in 0..self.prims.length(p) {
                let a = self.rings.activation(p, t - q as i64);
                if a != 0.0 {
                    for (rc, &w) in r[..d].iter_mut().zip(self.prims.column(p, q)) {
                        *rc += a * w;
                    }
                }
            }
        }
        self.rings.residuals[k] = r;
        for p in 0..self.prims.count() {
            let len = self.prims.length(p);
            for q in 0..len {
                let s = t - q as i64;
                if self.horizon.live(len, s) {
                    self.rings.gradients[p][slot::<N>(s)] += dot(self.prims.column(p, q), &r[..d]);
                }
            }
        }
        for m in 0..self.set.len {
            let it = self.set.items[m];
            self.set.gradient[m] = self.rings.gradients[it.p][slot::<N>(it.s)];
            if !self.covers(it, t) {
                continue;
            }
            let wm = self.prims.column(it.p, (t - it.s) as usize);
            for n in m..self.set.len {
                let jt = self.set.items[n];
                if !self.covers(jt, t) {
                    continue;
                }
                self.set.matrix[m][n] += dot(wm, self.prims.column(jt.p, (t - jt.s) as usize));
            }
        }
    }

    /// Drops `a_p(s)` from the free set (it became final, or reached a
    /// bound); its gradient stays exact as of now.
    #[inline(never)]
    pub fn remove(&mut self, p: usize, s: i64) {
        let k = slot::<N>(s);
        let position = usize::from(self.rings.member[p][k]);
        if position == 0 {
            return;
        }
        let m = position - 1;
        self.flush_one(m);
        self.rings.member[p][k] = 0;
        let last = self.set.len - 1;
        if m != last {
            let moved = self.set.items[last];
            self.set.items[m] = moved;
            self.set.gradient[m] = self.set.gradient[last];
            self.set.pending[m] = self.set.pending[last];
            for n in 0..self.set.len {
                if n != m {
                    let v = self.set.h(last, n);
                    self.set.set_h(m, n, v);
                }
            }
            let v = self.set.h(last, last);
            self.set.set_h(m, m, v);
            self.rings.member[moved.p][slot::<N>(moved.s)] = (m + 1) as u16;
        }
        self.set.len = last;
    }

    /// Adds `a_p(s)` (whose gradient is exact) to the free set; `false` if
    /// the set is full.
    fn add(&mut self, p: usize, s: i64) -> bool {
        let m = self.set.len;
        if m >= F.min(self.horizon.free_limit) || F >= usize::from(u16::MAX) {
            return false;
        }
        let item = Item { p, s };
        for n in 0..m {
            let h = self.hessian_entry(item, self.set.items[n]);
            self.set.set_h(n, m, h);
        }
        let h = self.hessian_entry(item, item);
        self.set.set_h(m, m, h);
        self.set.items[m] = item;
        self.set.gradient[m] = self.rings.gradients[p][slot::<N>(s)];
        self.set.pending[m] = 0.0;
        self.set.len = m + 1;
        self.rings.member[p][slot::<N>(s)] = (m + 1) as u16;
        self.counters.entered += 1;
        self.counters.largest_free = self.counters.largest_free.max((m + 1) as u64);
        true
    }

    /// Drops held frames that no live activation covers any more, and
    /// those after the last frame once the stream has ended.
    pub fn prune_held(&mut self) {
        let mut kept = 0;
        for h in 0..self.set.held_len {
            let t = self.set.held[h];
            if t >= self.horizon.oldest() && self.horizon.constrained(t) {
                self.set.held[kept] = t;
                kept += 1;
            } else {
                self.rings.held[slot::<N>(t)] = false;
            }
        }
        self.set.held_len = kept;
    }

    /// `a_k`, the indicator over the free set of the activations covering
    /// held frame `k`.
    fn held_row(&self, k: usize, out: &mut [f32; F]) -> bool {
        let t = self.set.held[k];
        let mut covered = false;
        for m in 0..self.set.len {
            let c = self.covers(self.set.items[m], t);
            covered |= c;
            out[m] = if c { 1.0 } else { 0.0 };
        }
        covered
    }

    /// Factors the held frames' Schur complement `S = A K⁻¹ Aᵀ` in place.
    /// A held frame whose row depends on the others' (no free activation
    /// tells them apart, or none covers it) is released: the others hold
    /// it where it is.
    #[inline(never)]
    fn factorize_held(&mut self) {
        let n = self.set.len;
        let mut k = 0;
        let mut y = [0.0f32; F];
        while k < self.set.held_len {
            let covered = self.held_row(k, &mut y);
            self.set.solve(&mut y);
            // Row k of S, then of its Cholesky factor.
            for l in 0..=k {
                let tl = self.set.held[l];
                let mut v = 0.0;
                for m in 0..n {
                    if self.covers(self.set.items[m], tl) {
                        v += y[m];
                    }
                }
                self.set.schur[k][l] = v;
            }
            let diagonal = self.set.schur[k][k];
            let s = &mut self.set.schur;
            for l in 0..k {
                let mut v = s[k][l];
                for j in 0..l {
                    v -= s[k][j] * s[l][j];
                }
                s[k][l] = v / s[l][l];
            }
            let mut v = s[k][k];
            for j in 0..k {
                v -= s[k][j] * s[k][j];
            }
            if covered && v > DEPENDENT * diagonal && v.is_finite() {
                s[k][k] = libm::sqrtf(v);
                k += 1;
                continue;
            }
            // Dependent: release it; the last held frame takes its place.
            self.counters.released += 1;
            let t = self.set.held[k];
            self.rings.held[slot::<N>(t)] = false;
            self.set.held_len -= 1;
            let last = self.set.held_len;
            self.set.held[k] = self.set.held[last];
        }
    }

    /// Solves the working set's KKT system `[K Aᵀ; A 0] [x; λ] = [b; c]`
    /// with the factors of `factorize` and `factorize_held`; `b` in `rhs`.
    fn kkt_solve(&mut self, c: &[f32; H], out: Target) {
        let n = self.set.len;
        let h = self.set.held_len;
        let mut x = self.set.rhs;
        self.set.solve(&mut x);
        let mut lambda = [0.0f32; H];
        for k in 0..h {
            let t = self.set.held[k];
            let mut v = -c[k];
            for m in 0..n {
                if self.covers(self.set.items[m], t) {
                    v += x[m];
                }
            }
            lambda[k] = v;
        }
        // S λ = A x₀ − c, then x = x₀ − K⁻¹ Aᵀ λ.
        let s = &self.set.schur;
        for i in 0..h {
            let mut v = lambda[i];
            for k in 0..i {
                v -= s[i][k] * lambda[k];
            }
            lambda[i] = v / s[i][i];
        }
        for i in (0..h).rev() {
            let mut v = lambda[i];
            for k in i + 1..h {
                v -= s[k][i] * lambda[k];
            }
            lambda[i] = v / s[i][i];
        }
        if h > 0 {
            let mut w = [0.0f32; F];
            for m in 0..n {
                let it = self.set.items[m];
                for k in 0..h {
                    if self.covers(it, self.set.held[k]) {
                        w[m] += lambda[k];
                    }
                }
            }
            self.set.solve(&mut w);
            for m in 0..n {
                x[m] -= w[m];
            }
        }
        match out {
            Target::Step => {
                self.set.direction = x;
                self.set.multipliers = lambda;
            }
            Target::Correction => {
                self.set.correction = x;
                self.set.multiplier_correction = lambda;
            }
        }
    }

    /// The working set's step `d` (towards its optimum) and multipliers,
    /// refined once against the unridged system; `false` if the system
    /// will not factor.
    #[inline(never)]
    fn newton_step(&mut self) -> bool {
        self.counters.steps += 1;
        let n = self.set.len;
        let mut largest = 0.0f32;
        for m in 0..n {
            largest = largest.max(self.set.h(m, m));
        }
        let mut ridge = RIDGE * largest.max(f32::MIN_POSITIVE);
        let mut factored = false;
        for _ in 0..4 {
            if self.set.factorize(ridge) {
                self.factorize_held();
                factored = true;
                break;
            }
            ridge *= 100.0;
        }
        if !factored {
            return false;
        }
        for m in 0..n {
            self.set.rhs[m] = -self.set.gradient[m];
        }
        self.kkt_solve(&[0.0; H], Target::Step);
        // One step of refinement: the residual of the unridged system.
        let h = self.set.held_len;
        for m in 0..n {
            let mut v = -self.set.gradient[m] - self.set.h_times(m, &self.set.direction);
            let it = self.set.items[m];
            for k in 0..h {
                if self.covers(it, self.set.held[k]) {
                    v -= self.set.multipliers[k];
                }
            }
            self.set.rhs[m] = v;
        }
        let mut c = [0.0f32; H];
        for (k, ck) in c.iter_mut().enumerate().take(h) {
            let t = self.set.held[k];
            let mut v = 0.0;
            for m in 0..n {
                if self.covers(self.set.items[m], t) {
                    v -= self.set.direction[m];
                }
            }
            *ck = v;
        }
        self.kkt_solve(&c, Target::Correction);
        for m in 0..n {
            self.set.direction[m] += self.set.correction[m];
        }
        for k in 0..h {
            self.set.multipliers[k] += self.set.multiplier_correction[k];
        }
        true
    }

    /// Steps along `direction` by the exact line minimum or as far as
    /// feasibility allows; returns what blocked (if anything) and whether
    /// anything moved.
    #[inline(never)]
    fn line_step(&mut self) -> (Option<Block>, bool) {
        let n = self.set.len;
        let mut slope = 0.0f32;
        let mut curvature = 0.0f32;
        let mut largest_move = 0.0f32;
        for m in 0..n {
            let dm = self.set.direction[m];
            slope += self.set.gradient[m] * dm;
            curvature += dm * self.set.h_times(m, &self.set.direction);
            largest_move = largest_move.max(dm.abs());
        }
        if largest_move <= ROUNDING_MOVE || slope >= 0.0 {
            return (None, false);
        }
        let mut alpha = if curvature > 0.0 {
            -slope / curvature
        } else {
            f32::MAX
        };
        let mut block = None;
        // The box.
        for m in 0..n {
            let it = self.set.items[m];
            let x = self.rings.activation(it.p, it.s);
            let dm = self.set.direction[m];
            let (limit, bound) = if dm < 0.0 {
                (-x / dm, 0.0)
            } else if dm > 0.0 {
                ((1.0 - x) / dm, 1.0)
            } else {
                continue;
            };
            if limit < alpha {
                alpha = limit.max(0.0);
                block = Some(Block::Bound(m, bound));
            }
        }
        // The coverage, of the frames to come too.
        let (lo, hi) = self.span();
        for t in lo..=hi {
            self.scratch[slot::<N>(t)] = 0.0;
        }
        for m in 0..n {
            let it = self.set.items[m];
            let dm = self.set.direction[m];
            for t in it.s..=self.end(it) {
                self.scratch[slot::<N>(t)] += dm;
            }
        }
        let delta = self.horizon.bound();
        let slack = COVERAGE_ROUNDING * delta.max(1.0);
        for t in lo..=hi {
            let k = slot::<N>(t);
            let dc = self.scratch[k];
            if dc <= 0.0 || !self.horizon.constrained(t) {
                continue;
            }
            // A move that keeps the frame within δ up to rounding does not
            // block (a held frame's own change is rounding: its row is in
            // the step's equations; so is a dependent one's).
            let room = delta - self.rings.coverage[k];
            if alpha * dc <= room + slack {
                continue;
            }
            alpha = (room / dc).max(0.0);
            block = Some(Block::Frame(t));
        }
        if alpha == f32::MAX {
            // No curvature and nothing blocks: cannot happen with a bounded
            // box; treat as stationary.
            return (None, false);
        }
        // Move; the blocking activation lands exactly on its bound.
        for m in 0..n {
            let it = self.set.items[m];
            let x = self.rings.activation_mut(it.p, it.s);
            let old = *x;
            *x = match block {
                Some(Block::Bound(b, bound)) if b == m => bound,
                _ => (old + alpha * self.set.direction[m]).clamp(0.0, 1.0),
            };
            self.set.correction[m] = *x - old;
        }
        self.apply_moves();
        self.last_alpha = alpha;
        if self.restore_coverage(lo, hi) > ROUNDING_MOVE {
            // Off the working set's optimum: another step is needed.
            self.last_alpha = 0.0;
        }
        (block, alpha * largest_move > ROUNDING_MOVE)
    }

    /// Held frames keep their coverage only up to rounding: where a step
    /// left a frame over δ, the free activations covering it give back the
    /// excess (in equal shares, each at most what it has), so that what is
    /// emitted is feasible.
    #[inline(never)]
    fn restore_coverage(&mut self, lo: i64, hi: i64) -> f32 {
        let delta = self.horizon.bound();
        let n = self.set.len;
        let mut any = false;
        for m in 0..n {
            self.set.correction[m] = 0.0;
        }
        // Within rounding of δ is feasible enough (and common: held
        // frames sit there).
        let slack = COVERAGE_ROUNDING * delta.max(1.0);
        for t in lo..=hi {
            let excess = self.rings.coverage[slot::<N>(t)] - delta;
            if excess <= slack || !self.horizon.constrained(t) {
                continue;
            }
            let covering = (0..n)
                .filter(|&m| self.covers(self.set.items[m], t))
                .count();
            if covering == 0 {
                continue;
            }
            // A little more than the excess: the shares are rounded too.
            let share = excess * (1.0 + 1e-3) / covering as f32 + f32::EPSILON * delta;
            for m in 0..n {
                if self.covers(self.set.items[m], t) {
                    self.set.correction[m] = self.set.correction[m].min(-share);
                }
            }
            any = true;
        }
        if !any {
            return 0.0;
        }
        let mut largest = 0.0f32;
        for m in 0..n {
            let it = self.set.items[m];
            let x = self.rings.activation_mut(it.p, it.s);
            let old = *x;
            *x = (old + self.set.correction[m]).max(0.0);
            self.set.correction[m] = *x - old;
            largest = largest.max(self.set.correction[m].abs());
        }
        self.apply_moves();
        largest
    }

    /// Brings the coverage and the free set's gradients up to date with the
    /// moves in `correction`; the residuals' share waits in `pending` until
    /// an exact gradient needs them ([`Solver::flush_residuals`]): most
    /// steps are followed by another step, not by a look at the residuals.
    fn apply_moves(&mut self) {
        let n = self.set.len;
        for m in 0..n {
            let dx = self.set.correction[m];
            if dx == 0.0 {
                continue;
            }
            let it = self.set.items[m];
            for t in it.s..=self.end(it) {
                self.rings.coverage[slot::<N>(t)] += dx;
            }
            self.set.pending[m] += dx;
        }
        for m in 0..n {
            self.set.rhs[m] = self.set.h_times(m, &self.set.correction);
        }
        for m in 0..n {
            self.set.gradient[m] += self.set.rhs[m];
            let it = self.set.items[m];
            self.rings.gradients[it.p][slot::<N>(it.s)] = self.set.gradient[m];
        }
    }

    /// Applies free activation `m`'s pending moves to the residuals.
    fn flush_one(&mut self, m: usize) {
        let dx = self.set.pending[m];
        if dx == 0.0 {
            return;
        }
        self.set.pending[m] = 0.0;
        let d = self.prims.channels();
        let it = self.set.items[m];
        let (lo, hi) = (
            it.s.max(self.horizon.first),
            self.end(it).min(self.horizon.now),
        );
        if lo > hi {
            return;
        }
        let columns = &self.prims.primitive(it.p)[(lo - it.s) as usize * d..];
        for (t, w) in (lo..=hi).zip(columns.chunks_exact(d)) {
            let k = slot::<N>(t);
            if self.rings.observed[k] {
                for (r, &wc) in self.rings.residuals[k][..d].iter_mut().zip(w) {
                    *r += dx * wc;
                }
            }
        }
    }

    /// Brings the residuals of the window up to date with every pending
    /// move.
    pub fn flush_residuals(&mut self) {
        for m in 0..self.set.len {
            self.flush_one(m);
        }
    }

    /// The frames the free set covers.
    fn span(&self) -> (i64, i64) {
        let mut lo = i64::MAX;
        let mut hi = i64::MIN;
        for m in 0..self.set.len {
            let it = self.set.items[m];
            lo = lo.min(it.s);
            hi = hi.max(self.end(it));
        }
        (lo, hi)
    }

    /// The free set's reduced gradient `g + Aᵀλ` is within each
    /// activation's tolerance.
    fn stationary(&self) -> bool {
        for m in 0..self.set.len {
            let it = self.set.items[m];
            let mut r = self.set.gradient[m];
            for k in 0..self.set.held_len {
                if self.covers(it, self.set.held[k]) {
                    r += self.set.multipliers[k];
                }
            }
            if r.abs() > OPTIMALITY * self.set.h(m, m).max(f32::MIN_POSITIVE) {
                return false;
            }
        }
        true
    }

    /// Applies a blocking constraint; `false` if there is no room for it.
    fn apply_block(&mut self, block: Block) -> bool {
        match block {
            Block::Bound(m, bound) => {
                let it = self.set.items[m];
                // Restoring the coverage may have moved it off its bound:
                // then it stays free.
                if self.rings.activation(it.p, it.s) == bound {
                    self.remove(it.p, it.s);
                    self.counters.bounded += 1;
                }
                true
            }
            Block::Frame(t) => {
                if self.set.held_len >= H.min(self.horizon.held_limit) {
                    return false;
                }
                self.set.held[self.set.held_len] = t;
                self.set.held_len += 1;
                self.rings.held[slot::<N>(t)] = true;
                self.counters.held += 1;
                self.counters.most_held = self.counters.most_held.max(self.set.held_len as u64);
                true
            }
        }
    }

    /// Releases the held frame whose multiplier is most negative (below
    /// the tolerance), except `keep`; `true` if one was.
    fn release_held(&mut self, keep: Option<i64>) -> bool {
        let tol = OPTIMALITY * self.scale();
        let mut worst = None;
        let mut value = -tol;
        for k in 0..self.set.held_len {
            if Some(self.set.held[k]) == keep {
                continue;
            }
            if self.set.multipliers[k] < value {
                value = self.set.multipliers[k];
                worst = Some(k);
            }
        }
        let Some(k) = worst else {
            return false;
        };
        let t = self.set.held[k];
        self.rings.held[slot::<N>(t)] = false;
        self.set.held_len -= 1;
        self.set.held[k] = self.set.held[self.set.held_len];
        self.set.multipliers[k] = self.set.multipliers[self.set.held_len];
        self.counters.released += 1;
        true
    }

    /// The optimality tolerance of `a_p(s)`'s gradient: [`OPTIMALITY`]
    /// times its curvature over the frames seen (so that its optimal move
    /// is below [`OPTIMALITY`] in strength), at least [`OPTIMALITY`]² of
    /// the whole primitive's.
    #[inline(never)]
    fn tolerance(&self, p: usize, s: i64) -> f32 {
        let q0 = (self.horizon.first - s).max(0);
        let q1 = (self.horizon.now - s).min(self.prims.length(p) as i64 - 1);
        let whole = self.norms[p] * self.norms[p];
        let floor = OPTIMALITY * OPTIMALITY * whole;
        if q1 < q0 {
            return floor;
        }
        // With frames missing in the range the curvature is smaller than
        // the lags' energy: only the floor is safe.
        if !self.all_observed(s + q0, s + q1) {
            return floor;
        }
        let energy = &self.energies[p];
        let before = if q0 > 0 { energy[q0 as usize - 1] } else { 0.0 };
        let seen = energy[q1 as usize] - before;
        (OPTIMALITY * seen).max(floor)
    }

    /// The largest `‖W_p‖²`: the scale of gradients and multipliers.
    fn scale(&self) -> f32 {
        let mut s = 0.0f32;
        for p in 0..self.prims.count() {
            s = s.max(self.norms[p] * self.norms[p]);
        }
        s
    }

    /// How far `a_p(s)` (on a bound) is from optimal by its stored
    /// gradient and the held frames' multipliers (`cumulative`: their
    /// prefix sums over frames from `lo`); positive when it should move.
    #[inline]
    fn violation(&self, p: usize, s: i64, held: Option<(i64, i64)>) -> f32 {
        let k = slot::<N>(s);
        let sign = if self.rings.activations[p][k] == 0.0 {
            -1.0
        } else {
            1.0
        };
        let multiplier = match held {
            Some((lo, hi)) => {
                let cumulative = |t: i64| {
                    if t < lo {
                        0.0
                    } else {
                        self.scratch[slot::<N>(t.min(hi))]
                    }
                };
                let q = self.prims.length(p) as i64;
                cumulative(s + q - 1) - cumulative(s - 1)
            }
            None => 0.0,
        };
        sign * (self.rings.gradients[p][k] + multiplier)
    }

    /// The activation on a bound whose exact gradient most violates
    /// optimality, if any: `Ok(Some)` to free, `Ok(None)` when no stored
    /// gradient violates (every one exact first, with `certify`), `Err(())`
    /// when the exact-gradient budget ran out before every candidate was
    /// verified.
    #[inline(never)]
    fn price(
        &mut self,
        exact_budget: &mut usize,
        certify: bool,
    ) -> Result<Option<(usize, i64)>, ()> {
        // The held frames' multipliers summed over each support, by prefix
        // sums over the frames the live activations cover.
        let lo = self.horizon.oldest();
        let hi = self.horizon.now + self.prims.max_length() as i64 - 1;
        let held = (self.set.held_len > 0).then_some((lo, hi));
        if held.is_some() {
            for t in lo..=hi {
                self.scratch[slot::<N>(t)] = 0.0;
            }
            for k in 0..self.set.held_len {
                self.scratch[slot::<N>(self.set.held[k])] += self.set.multipliers[k];
            }
            let mut sum = 0.0;
            for t in lo..=hi {
                sum += self.scratch[slot::<N>(t)];
                self.scratch[slot::<N>(t)] = sum;
            }
        }
        if certify {
            self.renew_all();
        }
        let mut floor = [0.0f32; P];
        for (p, f) in floor.iter_mut().enumerate().take(self.prims.count()) {
            *f = OPTIMALITY * OPTIMALITY * self.norms[p] * self.norms[p];
        }
        loop {
            // The worst violations by stored gradient: verified exactly
            // (unless just computed) before one enters.
            let mut candidates = [(0.0f32, 0usize, 0i64); CANDIDATES];
            let mut found = 0;
            let mut overflow = false;
            for p in 0..self.prims.count() {
                let q = self.prims.length(p);
                for s in self.horizon.oldest()..=self.horizon.now {
                    if !self.horizon.live(q, s) {
                        continue;
                    }
                    let k = slot::<N>(s);
                    let x = self.rings.activations[p][k];
                    if self.rings.member[p][k] != 0 || (x != 0.0 && x != 1.0) {
                        // Free, or strictly inside the box but not free
                        // (the free set was full): it stays where it is.
                        continue;
                    }
                    let violation = self.violation(p, s, held);
                    // The cheap test first: no tolerance is below the floor.
                    if violation <= floor[p] || violation <= self.tolerance(p, s) {
                        continue;
                    }
                    if found < CANDIDATES {
                        found += 1;
                    } else if violation <= candidates[CANDIDATES - 1].0 {
                        overflow = true;
                        continue;
                    } else {
                        overflow = true;
                    }
                    let mut at = found - 1;
                    while at > 0 && candidates[at - 1].0 < violation {
                        candidates[at] = candidates[at - 1];
                        at -= 1;
                    }
                    candidates[at] = (violation, p, s);
                }
            }
            if found == 0 {
                return Ok(None);
            }
            if certify {
                // Every gradient is exact: the worst enters.
                let (_, p, s) = candidates[0];
                return Ok(Some((p, s)));
            }
            let mut best: Option<(f32, usize, i64)> = None;
            for &(estimate, p, s) in &candidates[..found] {
                if best.is_some_and(|b| b.0 >= estimate) {
                    break;
                }
                if *exact_budget == 0 {
                    return match best {
                        Some((_, p, s)) => Ok(Some((p, s))),
                        None => Err(()),
                    };
                }
                *exact_budget -= 1;
                self.counters.exact_gradients += 1;
                self.flush_residuals();
                self.rings.gradients[p][slot::<N>(s)] = self.exact_gradient(p, s);
                let violation = self.violation(p, s, held);
                if violation > self.tolerance(p, s) && best.is_none_or(|b| violation > b.0) {
                    best = Some((violation, p, s));
                }
            }
            if let Some((_, p, s)) = best {
                return Ok(Some((p, s)));
            }
            if !overflow {
                return Ok(None);
            }
        }
    }

    /// Every live activation on a bound gets its exact gradient.
    #[inline(never)]
    fn renew_all(&mut self) {
        self.flush_residuals();
        for p in 0..self.prims.count() {
            let q = self.prims.length(p);
            for s in self.horizon.oldest()..=self.horizon.now {
                let k = slot::<N>(s);
                if self.horizon.live(q, s) && self.rings.member[p][k] == 0 {
                    self.rings.gradients[p][k] = self.exact_gradient(p, s);
                    self.counters.exact_gradients += 1;
                }
            }
        }
    }

    /// Recomputes exactly the gradients of `count` live activations on a
    /// bound, going on from `cursor` (a position among the live onsets,
    /// primitive-major), so that every stored gradient is at most a few
    /// frames old.
    #[inline(never)]
    pub fn rotate(&mut self, count: usize, cursor: &mut usize) {
        let span = (self.horizon.latency + 1) as usize;
        let total = span * self.prims.count();
        if total == 0 {
            return;
        }
        self.flush_residuals();
        let mut done = 0;
        for _ in 0..total {
            if done >= count {
                break;
            }
            *cursor = (*cursor + 1) % total;
            let p = *cursor / span;
            let s = self.horizon.oldest() + (*cursor % span) as i64;
            let q = self.prims.length(p);
            let k = slot::<N>(s);
            if !self.horizon.live(q, s) || self.rings.member[p][k] != 0 {
                continue;
            }
            self.rings.gradients[p][k] = self.exact_gradient(p, s);
            self.counters.exact_gradients += 1;
            done += 1;
        }
    }

    /// Up to `iterations` active-set iterations towards the frame's
    /// optimum, with at most `exact` exact gradients computed for pricing;
    /// `certify` renews every gradient on a bound before each pricing pass
    /// (so that `Optimal` is the receding-horizon optimum to the
    /// tolerance). Returns how they ended and how many ran.
    pub fn run(&mut self, iterations: usize, exact: usize, certify: bool) -> (Outcome, usize) {
        let result = self.iterate(iterations, exact, certify);
        // Between frames the residuals are exact.
        self.flush_residuals();
        result
    }

    fn iterate(&mut self, iterations: usize, exact: usize, certify: bool) -> (Outcome, usize) {
        self.prune_held();
        let mut exact_budget = exact;
        let mut last_held: Option<i64> = None;
        for it in 0..iterations {
            let mut at_optimum = true;
            if self.set.len > 0 {
                if !self.newton_step() {
                    return (Outcome::Full, it);
                }
                let (block, moved) = self.line_step();
                if let Some(block) = block {
                    if let Block::Frame(t) = block {
                        last_held = Some(t);
                    }
                    if !self.apply_block(block) {
                        return (Outcome::Full, it + 1);
                    }
                    continue;
                }
                // A full Newton step lands on the working set's optimum, with
                // the multipliers just computed, when the reduced gradient
                // is within the tolerance there; a shorter line minimum, or
                // a step that rounding spoilt, needs another.
                at_optimum =
                    !moved || ((self.last_alpha - 1.0).abs() <= FULL_STEP && self.stationary());
            }
            if at_optimum {
                if self.release_held(last_held) {
                    last_held = None;
                    continue;
                }
                match self.price(&mut exact_budget, certify) {
                    Ok(Some((p, s))) => {
                        if !self.add(p, s) {
                            return (Outcome::Full, it + 1);
                        }
                        last_held = None;
                    }
                    Ok(None) => return (Outcome::Optimal, it + 1),
                    Err(()) => return (Outcome::Budget, it + 1),
                }
            }
        }
        (Outcome::Budget, iterations)
    }
}
