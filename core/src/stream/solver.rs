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
//! exactly plus the new frames' exact data terms, and a *drift*: the norm
//! of all residual changes since (a step `αd` changes the residual by
//! `‖Δr‖ = α·sqrt(dᵀHd)`). By Cauchy–Schwarz the true gradient is within
//! `‖W_p‖·drift` of the stored one, so an activation whose bound clears the
//! optimality test cannot enter, and only the others are computed exactly
//! (from the residuals of the window, `Q_p·D` multiply-adds each). A
//! periodic exact refresh of the free set's gradients bounds the rounding
//! drift of `f32`.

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

/// Optimality tolerance of a gradient or multiplier, relative to
/// `‖W_p‖²` (the curvature of a whole seen support): an activation's
/// optimal move is then below this in strength units.
pub const OPTIMALITY: f32 = 1e-5;

/// A step moving no activation by more than this is the working set's
/// optimum (activations are in `[0, 1]`, in `f32`).
const ROUNDING_MOVE: f32 = 1e-6;

/// A frame's coverage change below this is rounding (the held frames' rows
/// are satisfied to about this).
const COVERAGE_ROUNDING: f32 = 1e-6;

/// Activations on a bound verified per pricing pass, worst bound first.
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
    /// Activations freed by pricing whose first step sent them back to
    /// their bound.
    pub bounced: u64,
    /// The largest free set.
    pub largest_free: u64,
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
    /// At the receding-horizon optimum.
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
}

impl Horizon {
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

/// The free set and the held frames, with the free set's Hessian.
#[derive(Debug, Clone)]
pub(crate) struct WorkingSet<const F: usize> {
    len: usize,
    items: [Item; F],
    hessian: [[f32; F]; F],
    factor: [[f32; F]; F],
    gradient: [f32; F],
    direction: [f32; F],
    correction: [f32; F],
    rhs: [f32; F],
    held_len: usize,
    held: [i64; F],
    multipliers: [f32; F],
    multiplier_correction: [f32; F],
    held_solves: [[f32; F]; F],
    schur: [[f32; F]; F],
}

impl<const F: usize> WorkingSet<F> {
    /// Empty: every field zero.
    pub const fn new() -> Self {
        WorkingSet {
            len: 0,
            items: [Item { p: 0, s: 0 }; F],
            hessian: [[0.0; F]; F],
            factor: [[0.0; F]; F],
            gradient: [0.0; F],
            direction: [0.0; F],
            correction: [0.0; F],
            rhs: [0.0; F],
            held_len: 0,
            held: [0; F],
            multipliers: [0.0; F],
            multiplier_correction: [0.0; F],
            held_solves: [[0.0; F]; F],
            schur: [[0.0; F]; F],
        }
    }

    /// Forgets everything (a new stream).
    pub fn clear(&mut self) {
        self.len = 0;
        self.held_len = 0;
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
> {
    pub rings: &'a mut Rings<D, P, N>,
    pub set: &'a mut WorkingSet<F>,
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

impl<const D: usize, const P: usize, const Q: usize, const N: usize, const F: usize>
    Solver<'_, D, P, Q, N, F>
{
    fn end(&self, item: Item) -> i64 {
        item.s + self.prims.length(item.p) as i64 - 1
    }

    /// The exact Hessian entry of two activations: their shifted
    /// primitives' inner product over the objective's frames.
    fn hessian_entry(&self, a: Item, b: Item) -> f32 {
        let lo = a.s.max(b.s).max(self.horizon.first);
        let hi = self.end(a).min(self.end(b)).min(self.horizon.now);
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
    fn exact_gradient(&self, p: usize, s: i64) -> f32 {
        let hi = (s + self.prims.length(p) as i64 - 1).min(self.horizon.now);
        let mut g = 0.0;
        for t in s.max(self.horizon.first)..=hi {
            let k = slot::<N>(t);
            if self.rings.observed[k] {
                g += dot(
                    self.prims.column(p, (t - s) as usize),
                    &self.rings.residuals[k][..self.prims.channels()],
                );
            }
        }
        g
    }

    /// Recomputes the residuals of the window's frames from the frames and
    /// every activation that covers them.
    pub fn rebuild_residuals(&mut self) {
        let d = self.prims.channels();
        let lo = self.horizon.oldest().max(self.horizon.first);
        let now = self.horizon.now;
        for t in lo..=now {
            let k = slot::<N>(t);
            let (r, y) = (&mut self.rings.residuals[k], &self.rings.frames[k]);
            for c in 0..d {
                r[c] = -y[c];
            }
        }
        let qmax = self.prims.max_length() as i64;
        for p in 0..self.prims.count() {
            let q = self.prims.length(p) as i64;
            for s in (lo - qmax + 1).max(self.horizon.first - q + 1)..=now {
                let a = self.rings.activation(p, s);
                if a == 0.0 {
                    continue;
                }
                for t in s.max(lo)..=(s + q - 1).min(now) {
                    let r = &mut self.rings.residuals[slot::<N>(t)];
                    for (rc, &w) in r[..d].iter_mut().zip(self.prims.column(p, (t - s) as usize)) {
                        *rc += a * w;
                    }
                }
            }
        }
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

    /// The residuals, the coverage and the free set's gradients computed
    /// afresh (bounds the rounding drift of `f32`).
    pub fn refresh(&mut self) {
        self.rebuild_residuals();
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
        self.rings.frames[k][..d].copy_from_slice(y);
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
            if it.s > t || self.end(it) < t {
                continue;
            }
            let wm = self.prims.column(it.p, (t - it.s) as usize);
            for n in 0..=m {
                let jt = self.set.items[n];
                if jt.s > t || self.end(jt) < t {
                    continue;
                }
                let h = dot(wm, self.prims.column(jt.p, (t - jt.s) as usize));
                self.set.hessian[m][n] += h;
                if n != m {
                    self.set.hessian[n][m] += h;
                }
            }
        }
    }

    /// Drops `a_p(s)` from the free set (it became final, or reached a
    /// bound); its gradient stays exact as of now.
    pub fn remove(&mut self, p: usize, s: i64) {
        let k = slot::<N>(s);
        let position = usize::from(self.rings.member[p][k]);
        if position == 0 {
            return;
        }
        self.rings.member[p][k] = 0;
        self.rings.drift[p][k] = 0.0;
        let m = position - 1;
        let last = self.set.len - 1;
        if m != last {
            let moved = self.set.items[last];
            self.set.items[m] = moved;
            self.set.gradient[m] = self.set.gradient[last];
            for n in 0..self.set.len {
                self.set.hessian[m][n] = self.set.hessian[last][n];
            }
            for n in 0..self.set.len {
                self.set.hessian[n][m] = self.set.hessian[n][last];
            }
            self.set.hessian[m][m] = self.set.hessian[last][last];
            self.rings.member[moved.p][slot::<N>(moved.s)] = (m + 1) as u16;
        }
        self.set.len = last;
    }

    /// Adds `a_p(s)` (whose gradient is exact) to the free set; `false` if
    /// the set is full.
    fn add(&mut self, p: usize, s: i64) -> bool {
        let m = self.set.len;
        if m >= F || F >= usize::from(u16::MAX) {
            return false;
        }
        let item = Item { p, s };
        for n in 0..m {
            let h = self.hessian_entry(item, self.set.items[n]);
            self.set.hessian[m][n] = h;
            self.set.hessian[n][m] = h;
        }
        self.set.hessian[m][m] = self.hessian_entry(item, item);
        self.set.items[m] = item;
        self.set.gradient[m] = self.rings.gradients[p][slot::<N>(s)];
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

    fn covers(&self, it: Item, t: i64) -> bool {
        it.s <= t && t <= self.end(it)
    }

    /// Cholesky of `H + ridge·I` into `factor`; `false` if it fails.
    fn factorize(&mut self, ridge: f32) -> bool {
        let n = self.set.len;
        let set = &mut *self.set;
        for i in 0..n {
            for j in 0..=i {
                let mut v = set.hessian[i][j];
                if i == j {
                    v += ridge;
                }
                for k in 0..j {
                    v -= set.factor[i][k] * set.factor[j][k];
                }
                if i == j {
                    if !(v > 0.0 && v.is_finite()) {
                        return false;
                    }
                    set.factor[i][i] = libm::sqrtf(v);
                } else {
                    set.factor[i][j] = v / set.factor[j][j];
                }
            }
        }
        true
    }

    /// Solves `(LLᵀ) x = b` in place.
    fn cholesky_solve<const K: usize>(factor: &[[f32; K]; K], n: usize, x: &mut [f32]) {
        for i in 0..n {
            let mut v = x[i];
            for k in 0..i {
                v -= factor[i][k] * x[k];
            }
            x[i] = v / factor[i][i];
        }
        for i in (0..n).rev() {
            let mut v = x[i];
            for k in i + 1..n {
                v -= factor[k][i] * x[k];
            }
            x[i] = v / factor[i][i];
        }
    }

    /// Prepares the held frames' part of the KKT system: `Y = K⁻¹Aᵀ` and
    /// the Schur complement `S = AY`, factored in place. A held frame whose
    /// row depends on the others' (no free activation tells them apart, or
    /// none covers it) is released: the others hold it where it is.
    fn factorize_held(&mut self) {
        let n = self.set.len;
        let mut k = 0;
        while k < self.set.held_len {
            let t = self.set.held[k];
            let mut covered = false;
            for m in 0..n {
                let c = self.covers(self.set.items[m], t);
                covered |= c;
                self.set.held_solves[k][m] = if c { 1.0 } else { 0.0 };
            }
            let (factor, solves) = (&self.set.factor, &mut self.set.held_solves[k]);
            Self::cholesky_solve(factor, n, &mut solves[..n]);
            // Row k of S, then of its Cholesky factor.
            let mut diagonal = 0.0;
            for l in 0..=k {
                let tl = self.set.held[l];
                let mut v = 0.0;
                for m in 0..n {
                    if self.covers(self.set.items[m], tl) {
                        v += self.set.held_solves[k][m];
                    }
                }
                if l == k {
                    diagonal = v;
                }
                self.set.schur[k][l] = v;
            }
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
            self.rings.held[slot::<N>(t)] = false;
            self.set.held_len -= 1;
            let last = self.set.held_len;
            self.set.held[k] = self.set.held[last];
        }
    }

    /// Solves the working set's KKT system `[K Aᵀ; A 0] [x; λ] = [b; c]`
    /// with the factors of `factorize` and `factorize_held`; `b` in `rhs`,
    /// `x` into `out`, `λ` into `lambda`.
    fn kkt_solve(&mut self, c: &[f32], out: Target) {
        let n = self.set.len;
        let h = self.set.held_len;
        let mut x = self.set.rhs;
        Self::cholesky_solve(&self.set.factor, n, &mut x[..n]);
        let mut lambda = [0.0f32; F];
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
        Self::cholesky_solve(&self.set.schur, h, &mut lambda[..h]);
        for k in 0..h {
            for m in 0..n {
                x[m] -= self.set.held_solves[k][m] * lambda[k];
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
    fn newton_step(&mut self) -> bool {
        self.counters.steps += 1;
        let n = self.set.len;
        let mut largest = 0.0f32;
        for m in 0..n {
            largest = largest.max(self.set.hessian[m][m]);
        }
        let mut ridge = RIDGE * largest.max(f32::MIN_POSITIVE);
        let mut factored = false;
        for _ in 0..4 {
            if self.factorize(ridge) {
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
        let zeros = [0.0f32; F];
        self.kkt_solve(&zeros, Target::Step);
        // One step of refinement: the residual of the unridged system.
        let h = self.set.held_len;
        for m in 0..n {
            let mut v = -self.set.gradient[m];
            for l in 0..n {
                v -= self.set.hessian[m][l] * self.set.direction[l];
            }
            let it = self.set.items[m];
            for k in 0..h {
                if self.covers(it, self.set.held[k]) {
                    v -= self.set.multipliers[k];
                }
            }
            self.set.rhs[m] = v;
        }
        let mut c = [0.0f32; F];
        for k in 0..h {
            let t = self.set.held[k];
            let mut v = 0.0;
            for m in 0..n {
                if self.covers(self.set.items[m], t) {
                    v -= self.set.direction[m];
                }
            }
            c[k] = v;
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
    fn line_step(&mut self) -> (Option<Block>, bool) {
        let n = self.set.len;
        let mut slope = 0.0f32;
        let mut curvature = 0.0f32;
        let mut largest_move = 0.0f32;
        for m in 0..n {
            let dm = self.set.direction[m];
            slope += self.set.gradient[m] * dm;
            let mut hd = 0.0;
            for l in 0..n {
                hd += self.set.hessian[m][l] * self.set.direction[l];
            }
            self.set.rhs[m] = hd;
            curvature += dm * hd;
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
        let delta = self.horizon.delta;
        for t in lo..=hi {
            let k = slot::<N>(t);
            let dc = self.scratch[k];
            if dc <= COVERAGE_ROUNDING || self.rings.held[k] || !self.horizon.constrained(t) {
                continue;
            }
            let limit = ((delta - self.rings.coverage[k]) / dc).max(0.0);
            if limit < alpha {
                alpha = limit;
                block = Some(Block::Frame(t));
            }
        }
        if alpha == f32::MAX {
            // No curvature and nothing blocks: cannot happen with a bounded
            // box; treat as stationary.
            return (None, false);
        }
        // Move; the blocking activation lands exactly on its bound.
        let n = self.set.len;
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
        self.restore_coverage(lo, hi);
        self.last_alpha = alpha;
        (block, alpha * largest_move > ROUNDING_MOVE)
    }

    /// Held frames keep their coverage only up to rounding: where a step
    /// left a frame over δ, the free activations covering it give back the
    /// excess (in equal shares, each at most what it has), so that what is
    /// emitted is feasible.
    fn restore_coverage(&mut self, lo: i64, hi: i64) {
        let delta = self.horizon.delta;
        let n = self.set.len;
        let mut any = false;
        for m in 0..n {
            self.set.correction[m] = 0.0;
        }
        for t in lo..=hi {
            let excess = self.rings.coverage[slot::<N>(t)] - delta;
            if excess <= 0.0 || !self.horizon.constrained(t) {
                continue;
            }
            let covering = (0..n).filter(|&m| self.covers(self.set.items[m], t)).count();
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
            return;
        }
        for m in 0..n {
            let it = self.set.items[m];
            let x = self.rings.activation_mut(it.p, it.s);
            let old = *x;
            *x = (old + self.set.correction[m]).max(0.0);
            self.set.correction[m] = *x - old;
        }
        self.apply_moves();
    }

    /// Brings the coverage, the residuals, the free set's gradients and
    /// the others' drift up to date with the moves in `correction`.
    fn apply_moves(&mut self) {
        let n = self.set.len;
        let d = self.prims.channels();
        let now = self.horizon.now;
        let mut energy = 0.0f32;
        for m in 0..n {
            let dx = self.set.correction[m];
            if dx == 0.0 {
                continue;
            }
            let it = self.set.items[m];
            let end = self.end(it);
            for t in it.s..=end {
                self.rings.coverage[slot::<N>(t)] += dx;
            }
            for t in it.s.max(self.horizon.first)..=end.min(now) {
                let k = slot::<N>(t);
                if !self.rings.observed[k] {
                    continue;
                }
                let w = self.prims.column(it.p, (t - it.s) as usize);
                for (r, &wc) in self.rings.residuals[k][..d].iter_mut().zip(w) {
                    *r += dx * wc;
                }
            }
            let mut hdx = 0.0;
            for l in 0..n {
                hdx += self.set.hessian[m][l] * self.set.correction[l];
            }
            energy += dx * hdx;
        }
        for m in 0..n {
            let mut hdx = 0.0;
            for l in 0..n {
                hdx += self.set.hessian[m][l] * self.set.correction[l];
            }
            self.set.gradient[m] += hdx;
            let it = self.set.items[m];
            self.rings.gradients[it.p][slot::<N>(it.s)] = self.set.gradient[m];
        }
        self.add_drift(libm::sqrtf(energy.max(0.0)));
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

    fn add_drift(&mut self, change: f32) {
        if change == 0.0 {
            return;
        }
        for p in 0..self.prims.count() {
            for s in self.horizon.oldest()..=self.horizon.now {
                self.rings.drift[p][slot::<N>(s)] += change;
            }
        }
    }

    /// Applies a blocking constraint; `false` if there is no room for it.
    fn apply_block(&mut self, block: Block) -> bool {
        match block {
            Block::Bound(m, _) => {
                let it = self.set.items[m];
                self.remove(it.p, it.s);
                self.counters.bounded += 1;
                true
            }
            Block::Frame(t) => {
                if self.set.held_len >= F {
                    return false;
                }
                self.set.held[self.set.held_len] = t;
                self.set.held_len += 1;
                self.counters.held += 1;
                self.rings.held[slot::<N>(t)] = true;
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
        let (a, b) = (s + q0, s + q1);
        let total = |t: i64| {
            if t < self.horizon.first {
                0
            } else {
                self.rings.observed_total[slot::<N>(t)]
            }
        };
        if total(b).wrapping_sub(total(a - 1)) as i64 != b - a + 1 {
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

    /// The activation on a bound whose exact gradient most violates
    /// optimality, if any: `Ok(Some)` to free, `Ok(None)` when every bound
    /// activation is optimal, `Err(())` when the exact-gradient budget ran
    /// out before every candidate was verified.
    fn price(
        &mut self,
        exact_budget: &mut usize,
        certify: bool,
    ) -> Result<Option<(usize, i64)>, ()> {
        // The held frames' multipliers summed over each support, by prefix
        // sums over the frames the live activations cover.
        let lo = self.horizon.oldest();
        let hi = self.horizon.now + self.prims.max_length() as i64 - 1;
        let held = self.set.held_len > 0;
        if held {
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
        let cumulative = |scratch: &[f32; N], t: i64| {
            if t < lo {
                0.0
            } else {
                scratch[slot::<N>(t.min(hi))]
            }
        };
        loop {
            // The worst bound violations, of activations whose gradient is
            // not known exactly; and the worst exact violation.
            let mut candidates = [(0.0f32, 0usize, 0i64); CANDIDATES];
            let mut found = 0;
            let mut overflow = false;
            let mut best: Option<(f32, usize, i64)> = None;
            for p in 0..self.prims.count() {
                let q = self.prims.length(p);
                for s in self.horizon.oldest()..=self.horizon.now {
                    if !self.horizon.live(q, s) {
                        continue;
                    }
                    let k = slot::<N>(s);
                    if self.rings.member[p][k] != 0 {
                        continue;
                    }
                    let x = self.rings.activations[p][k];
                    let sign = if x == 0.0 {
                        -1.0
                    } else if x == 1.0 {
                        1.0
                    } else {
                        // Strictly inside the box but not free: the free
                        // set was full. It stays where it is.
                        continue;
                    };
                    let multiplier = if held {
                        cumulative(self.scratch, s + q as i64 - 1)
                            - cumulative(self.scratch, s - 1)
                    } else {
                        0.0
                    };
                    let violation = sign * (self.rings.gradients[p][k] + multiplier);
                    let tol = self.tolerance(p, s);
                    let drift = self.rings.drift[p][k];
                    if drift == 0.0 {
                        if violation > tol && best.is_none_or(|b| violation > b.0) {
                            best = Some((violation, p, s));
                        }
                        continue;
                    }
                    let bound = if certify {
                        violation + self.norms[p] * drift
                    } else {
                        violation
                    };
                    if bound <= tol {
                        continue;
                    }
                    // Keep the CANDIDATES largest bounds, sorted.
                    if found < CANDIDATES {
                        found += 1;
                    } else if bound <= candidates[CANDIDATES - 1].0 {
                        overflow = true;
                        continue;
                    } else {
                        overflow = true;
                    }
                    let mut at = found - 1;
                    while at > 0 && candidates[at - 1].0 < bound {
                        candidates[at] = candidates[at - 1];
                        at -= 1;
                    }
                    candidates[at] = (bound, p, s);
                }
            }
            let mut unverified = overflow;
            for &(bound, p, s) in &candidates[..found] {
                if best.is_some_and(|b| b.0 >= bound) {
                    // No better than what is known exactly.
                    break;
                }
                if *exact_budget == 0 {
                    unverified = true;
                    break;
                }
                *exact_budget -= 1;
                self.counters.exact_gradients += 1;
                let k = slot::<N>(s);
                self.rings.gradients[p][k] = self.exact_gradient(p, s);
                self.rings.drift[p][k] = 0.0;
                let q = self.prims.length(p);
                let multiplier = if held {
                    cumulative(self.scratch, s + q as i64 - 1) - cumulative(self.scratch, s - 1)
                } else {
                    0.0
                };
                let sign = if self.rings.activations[p][k] == 0.0 {
                    -1.0
                } else {
                    1.0
                };
                let violation = sign * (self.rings.gradients[p][k] + multiplier);
                let tol = self.tolerance(p, s);
                if violation > tol && best.is_none_or(|b| violation > b.0) {
                    best = Some((violation, p, s));
                }
            }
            if let Some((_, p, s)) = best {
                return Ok(Some((p, s)));
            }
            if !unverified {
                return Ok(None);
            }
            if *exact_budget == 0 {
                return Err(());
            }
        }
    }

    /// Recomputes exactly the gradients of `count` live activations on a
    /// bound, going on from `cursor` (a position among the live onsets,
    /// primitive-major), so that every stored gradient is at most a few
    /// frames old.
    pub fn rotate(&mut self, count: usize, cursor: &mut usize) {
        let span = (self.horizon.latency + 1) as usize;
        let total = span * self.prims.count();
        if total == 0 {
            return;
        }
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
            self.rings.drift[p][k] = 0.0;
            self.counters.exact_gradients += 1;
            done += 1;
        }
    }

    /// Up to `iterations` active-set iterations towards the frame's
    /// optimum, with at most `exact` exact gradients computed for pricing;
    /// `certify` prices with the drift bounds (every activation on a bound
    /// provably optimal at `Optimal`), else with the stored gradients.
    /// Returns how they ended and how many ran.
    pub fn run(&mut self, iterations: usize, exact: usize, certify: bool) -> (Outcome, usize) {
        self.prune_held();
        let mut exact_budget = exact;
        let mut last_held: Option<i64> = None;
        let mut entering: Option<usize> = None;
        for it in 0..iterations {
            let mut at_optimum = true;
            if self.set.len > 0 {
                if !self.newton_step() {
                    return (Outcome::Full, it);
                }
                let (block, moved) = self.line_step();
                if let (Some(Block::Bound(m, _)), Some(e)) = (block, entering) {
                    if m == e {
                        self.counters.bounced += 1;
                    }
                }
                entering = None;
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
                // the multipliers just computed; a shorter line minimum (the
                // ridge, rounding) needs another step.
                at_optimum = !moved || (self.last_alpha - 1.0).abs() <= FULL_STEP;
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
                        entering = Some(self.set.len - 1);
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

/// Where [`Solver::kkt_solve`] writes.
#[derive(Clone, Copy)]
enum Target {
    Step,
    Correction,
}
