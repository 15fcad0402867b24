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
//! frees the activations whose gradients most violate optimality (up to
//! four a pass: activations whose support is only partly seen keep
//! entering as frames arrive, several a frame). When none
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

mod pricing;
mod step;
mod working_set;

use super::ring::{slot, Rings};
use crate::model::{dot, Primitives};
pub(crate) use working_set::WorkingSet;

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

/// The same when every frame is certified (`certify`): shifts of a smooth
/// primitive are so nearly collinear that gradients within [`OPTIMALITY`]
/// left a window 1.3e-4 above its optimum (Clarabel's, in the tests); this
/// bounds it to 1e-5 there.
pub const CERTIFIED_OPTIMALITY: f32 = 1e-6;

/// A step moving no activation by more than this is the working set's
/// optimum (activations are in `[0, 1]`, in `f32`).
const ROUNDING_MOVE: f32 = 1e-6;

/// A frame's coverage change below this fraction of the step's largest
/// move is the rounding of one that is zero in exact arithmetic.
const RELATIVE_ROUNDING: f32 = 1e-5;

/// A frame's coverage change below this is rounding (the held frames' rows
/// are satisfied to about this).
const COVERAGE_ROUNDING: f32 = 1e-6;

/// The coverage the solver keeps is this fraction inside δ, so that what
/// it emits is feasible in exact arithmetic too (sums of hundreds of
/// activations in `f32` were measured 1e-5 of δ off on CMU walking). Where
/// the coverage binds, this costs each held frame its multiplier times
/// `COVERAGE_MARGIN · δ` of objective: on walking most of what the
/// certified gap ([`FrameReport::gap`](crate::stream::FrameReport::gap))
/// bounds.
pub const COVERAGE_MARGIN: f32 = 3e-5;

/// Iterations between two sums of the coverage ring afresh: each adds at
/// most a few half-ulps of δ to a frame's coverage (moves far below δ's
/// ulp round away), so this many keep the drift within a third of
/// [`COVERAGE_MARGIN`] (the long end-of-stream solves run thousands).
const REBUILD_ITERATIONS: u32 = 64;

/// Unblocked steps in a row after which the working set counts as at its
/// optimum: on an ill-conditioned free set (shifts of a smooth primitive,
/// frames missing) the ridged Newton steps approach it only slowly, while a
/// held frame's multiplier of the wrong sign, or a gradient that prices in,
/// waits for it.
const SLOW_STEPS: usize = 3;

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

/// How a frame's solve ended.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Solve {
    pub outcome: Outcome,
    /// Iterations taken.
    pub iterations: usize,
    /// With `certify`: a bound on the window objective's distance to its
    /// optimum ([`Solver::window_gap`], every gradient exact).
    pub gap: Option<f32>,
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
    /// The gradients' optimality tolerance ([`OPTIMALITY`], or
    /// [`CERTIFIED_OPTIMALITY`]).
    pub optimality: f32,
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
        s >= self.oldest_live(q) && s <= self.now
    }

    /// The oldest live onset of a primitive of length `q`: not final, and
    /// its support not wholly before the stream's first frame.
    #[inline]
    pub fn oldest_live(&self, q: usize) -> i64 {
        self.oldest().max(self.first - q as i64 + 1)
    }

    /// Frame `τ`'s coverage is constrained.
    #[inline]
    pub fn constrained(&self, t: i64) -> bool {
        t >= self.first && (!self.ended || t <= self.now)
    }
}

/// The frames held most recently (the last [`RECENT`]).
#[derive(Default)]
pub(super) struct Recent {
    frames: [Option<i64>; RECENT],
    next: usize,
}

/// Held frames protected from release.
const RECENT: usize = 4;

/// A few activations, by identity: those that entered since the last step
/// that moved, and those of them that a step which moved nothing took
/// straight back to a bound. The second are kept out of pricing until a
/// step moves: near a working set's optimum in `f32` (frames missing:
/// curvatures down to 1e-8 of the largest) an entering activation's
/// violation can be the rounding of its gradient, and the step then takes
/// it back to its bound, for ever.
#[derive(Default)]
pub(super) struct FewItems {
    items: [(usize, i64); FEW_ITEMS],
    len: usize,
}

/// Most activations a [`FewItems`] holds; more are not recorded.
const FEW_ITEMS: usize = 8;

impl FewItems {
    fn push(&mut self, item: Item) {
        if self.len < FEW_ITEMS {
            self.items[self.len] = (item.p, item.s);
            self.len += 1;
        }
    }

    fn contains(&self, p: usize, s: i64) -> bool {
        self.items[..self.len].contains(&(p, s))
    }

    /// `(p, s)` was refused, and its violation is within
    /// [`REFUSED_ROUNDING`] of its tolerance: the rounding, not a reason to
    /// enter again.
    pub(super) fn excuses(&self, p: usize, s: i64, violation: f32, tolerance: f32) -> bool {
        violation <= REFUSED_ROUNDING * tolerance && self.contains(p, s)
    }

    fn clear(&mut self) {
        self.len = 0;
    }
}

/// How far past its tolerance a refused activation's violation may be and
/// still be taken for rounding: the cycles seen were within 10 % of it; a
/// violation beyond this is real, and the activation enters again.
const REFUSED_ROUNDING: f32 = 2.0;

impl Recent {
    fn push(&mut self, t: i64) {
        self.frames[self.next % RECENT] = Some(t);
        self.next += 1;
    }

    pub(super) fn contains(&self, t: i64) -> bool {
        self.frames.contains(&Some(t))
    }

    fn any(&self) -> bool {
        self.next > 0
    }
}

/// `y += a·x` (one copy of the loop, for a device's flash).
#[inline(never)]
fn add_scaled(a: f32, x: &[f32], y: &mut [f32]) {
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// One frame's work on the rings and the working set.
// The encoder's shape (channels, primitives, length, window, free set,
// held frames): Rust repeats const parameters on every impl block.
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

/// Which moves [`Solver::coverage_changes`] sums.
#[derive(Clone, Copy)]
enum Moves {
    /// The step's direction.
    Step,
    /// The moves in `correction`.
    Correction,
}

/// Where [`Solver::kkt_solve`] writes.
#[derive(Clone, Copy)]
enum Target {
    Step,
    Correction,
}

// The encoder's shape (channels, primitives, length, window, free set,
// held frames): Rust repeats const parameters on every impl block.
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

    /// The constrained frames of `lo ..= lo + len − 1` as offsets from
    /// `lo`, `c0 .. c1`: hot loops over a span count in `usize` (frame
    /// indices are `i64`, two instructions a step on a 32-bit core).
    fn constrained_offsets(&self, lo: i64, len: usize) -> (usize, usize) {
        let offset = |t: i64| (t - lo).clamp(0, len as i64) as usize;
        let c0 = offset(self.horizon.first);
        let c1 = if self.horizon.ended {
            offset(self.horizon.now + 1)
        } else {
            len
        };
        (c0, c1)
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

    /// The residuals of frames `lo ..= hi` as at most two runs of the
    /// ring, each one slice (frame-major, `D` values a frame), when every
    /// one of them was observed and the dictionary has all `D` channels:
    /// then a support's sums are a loop over whole frames a run, in the
    /// same order (the same bits) as frame by frame.
    fn residual_runs(&self, lo: i64, hi: i64) -> Option<[(usize, usize); 2]> {
        if self.prims.channels() != D || lo > hi || !self.all_observed(lo, hi) {
            return None;
        }
        let (a, len) = (slot::<N>(lo), (hi - lo + 1) as usize);
        let first = len.min(N - a);
        Some([(a * D, first * D), (0, (len - first) * D)])
    }

    /// The exact gradient of `a_p(s)` from the window's residuals.
    #[inline(never)]
    fn exact_gradient(&self, p: usize, s: i64) -> f32 {
        let hi = (s + self.prims.length(p) as i64 - 1).min(self.horizon.now);
        let d = self.prims.channels();
        let lo = s.max(self.horizon.first);
        if lo > hi {
            return 0.0;
        }
        // One accumulator a channel, summed in channel order at the end:
        // the same bits whatever the capacity `D`, and no reduction a frame.
        let mut acc = [0.0f32; D];
        let columns = &self.prims.primitive(p)[(lo - s) as usize * d..];
        if let Some(runs) = self.residual_runs(lo, hi) {
            // The same sums, frame after frame, without a slot or a mask a
            // frame.
            let residuals = self.rings.residuals.as_flattened();
            let mut w = columns;
            for (at, len) in runs {
                let frames = w[..len]
                    .chunks_exact(D)
                    .zip(residuals[at..at + len].chunks_exact(D));
                for (wf, rf) in frames {
                    for c in 0..D {
                        acc[c] += wf[c] * rf[c];
                    }
                }
                w = &w[len..];
            }
            return acc.iter().sum();
        }
        for (t, w) in (lo..=hi).zip(columns.chunks_exact(d)) {
            let k = slot::<N>(t);
            if self.rings.observed[k] {
                for ((a, &wc), &rc) in acc.iter_mut().zip(w).zip(&self.rings.residuals[k]) {
                    *a += wc * rc;
                }
            }
        }
        acc[..d].iter().sum()
    }

    /// The coverage of the frames live activations cover, summed afresh.
    fn rebuild_coverage(&mut self) {
        self.set.since_rebuild = 0;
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
        // Onset `t − q`'s slot, counted down in `usize` (see
        // `constrained_offsets`).
        let onset = |q: usize| k.wrapping_sub(q) & (N - 1);
        for p in 0..self.prims.count() {
            for q in 0..self.prims.length(p) {
                let a = self.rings.activations[p][onset(q)];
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
            // The lags whose onsets `t − q` are live.
            let oldest = self
                .horizon
                .oldest()
                .max(self.horizon.first - len as i64 + 1);
            let q0 = (t - self.horizon.now).max(0);
            let q1 = (t - oldest).min(len as i64 - 1);
            if q1 < q0 {
                continue;
            }
            for q in q0 as usize..=q1 as usize {
                self.rings.gradients[p][onset(q)] += dot(self.prims.column(p, q), &r[..d]);
            }
        }
        for m in 0..self.set.len {
            let it = self.set.items[m];
            self.set.gradient[m] = self.rings.gradients[it.p][slot::<N>(it.s)];
            if !self.covers(it, t) {
                continue;
            }
            self.set.changed_from(m);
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
        if let Some(runs) = self.residual_runs(lo, hi) {
            // The same updates, a run at a time without a slot or a mask
            // a frame.
            let residuals = self.rings.residuals.as_flattened_mut();
            let mut w = columns;
            for (at, len) in runs {
                add_scaled(dx, &w[..len], &mut residuals[at..at + len]);
                w = &w[len..];
            }
            return;
        }
        for (t, w) in (lo..=hi).zip(columns.chunks_exact(d)) {
            let k = slot::<N>(t);
            if self.rings.observed[k] {
                add_scaled(dx, w, &mut self.rings.residuals[k][..d]);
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

    /// Up to `iterations` active-set iterations towards the frame's
    /// optimum, with at most `exact` exact gradients computed for pricing;
    /// `certify` renews every gradient on a bound before each pricing pass
    /// (so that `Optimal` is the receding-horizon optimum to the
    /// tolerance). Returns how they ended and how many ran.
    pub fn run(&mut self, iterations: usize, exact: usize, certify: bool) -> Solve {
        let (outcome, iterations) = self.iterate(iterations, exact, certify);
        // Between frames the residuals are exact.
        self.flush_residuals();
        let gap = certify.then(|| {
            // A frame that ended optimal priced last, with every gradient
            // renewed and nothing moved since.
            if outcome != Outcome::Optimal {
                self.renew_all();
            }
            self.window_gap()
        });
        Solve {
            outcome,
            iterations,
            gap,
        }
    }

    fn iterate(&mut self, iterations: usize, exact: usize, certify: bool) -> (Outcome, usize) {
        self.prune_held();
        let mut exact_budget = exact;
        // Frames held since the last entering, protected from release (a
        // released frame that blocks the next step again is the cycling of
        // degenerate, nearly dependent coverage rows).
        let mut recent = Recent::default();
        // Iterations in a row that moved nothing: each adds or drops one
        // constraint, so more than the working set can hold is cycling on
        // degenerate (nearly dependent) constraints, which ends the solve
        // where it is (feasible; what is left carries over).
        let mut standing = 0usize;
        // What entered since the last step that moved, and which of it a
        // step that moved nothing took straight back to its bound.
        let mut entered = FewItems::default();
        let mut refused = FewItems::default();
        let mut single = false;
        let mut unblocked = 0usize;
        let stall = 2 * (F.min(self.horizon.free_limit) + H.min(self.horizon.held_limit)) + 8;
        for it in 0..iterations {
            self.set.since_rebuild += 1;
            if self.set.since_rebuild >= REBUILD_ITERATIONS {
                self.rebuild_coverage();
            }
            if standing > stall {
                return (Outcome::Budget, it);
            }
            let mut at_optimum = true;
            if self.set.len > 0 {
                if !self.newton_step() {
                    return (Outcome::Full, it);
                }
                let (block, moved) = self.line_step();
                standing = if moved { 0 } else { standing + 1 };
                if moved {
                    refused.clear();
                    entered.clear();
                    single = false;
                }
                if let Some(block) = block {
                    unblocked = 0;
                    if let (Block::Bound(m, _), false) = (block, moved) {
                        let it = self.set.items[m];
                        if entered.contains(it.p, it.s) {
                            refused.push(it);
                        }
                    }
                    if let Block::Frame(t) = block {
                        recent.push(t);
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
                unblocked += 1;
                at_optimum = !moved
                    || ((self.last_alpha - 1.0).abs() <= FULL_STEP && self.stationary())
                    || unblocked >= SLOW_STEPS;
            }
            if at_optimum {
                if self.release_held(&recent) {
                    continue;
                }
                match self.price(&mut exact_budget, certify, &refused, single) {
                    Ok(entering) if entering.len > 0 => {
                        for &(p, s) in &entering.items[..entering.len] {
                            if !self.add(p, s) {
                                return (Outcome::Full, it + 1);
                            }
                            entered.push(Item { p, s });
                        }
                        recent = Recent::default();
                    }
                    // Optimal only with every multiplier of the right
                    // sign, the protected frames' too.
                    Ok(_) if recent.any() && self.release_held(&Recent::default()) => {
                        recent = Recent::default();
                    }
                    // What was refused may be right after all (several
                    // entering at once can take one of them back to its
                    // bound in exact arithmetic too): one at a time, where
                    // a step that moves nothing is the rounding.
                    Ok(_) if refused.len > 0 && !single => {
                        refused.clear();
                        entered.clear();
                        single = true;
                    }
                    Ok(_) => return (Outcome::Optimal, it + 1),
                    Err(()) => return (Outcome::Budget, it + 1),
                }
            }
        }
        (Outcome::Budget, iterations)
    }
}
