//! Active-set polish of an interior-point solution: exact multipliers for
//! a sharp certificate, and the last digits of the objective where rounding
//! stalls the interior-point method (in `f32`, already near μ ≈ 1e-6).

use super::super::band::{ldl_band, ldl_solve};
use super::{limit, Ipm};
use crate::model::masked_half_sq_error;
use crate::real::Real;

impl<'p, 'a, 'w, T: Real> Ipm<'p, 'a, 'w, T> {
    fn bound(&self, k: usize) -> Bound {
        Bound::from_index(self.var_state[k])
    }

    fn set_bound(&mut self, k: usize, bound: Bound) {
        self.var_state[k] = bound as usize;
    }

    /// Frame `t`'s coverage is held at δ.
    fn tight(&self, t: usize) -> bool {
        self.frame_tight[t] != 0
    }

    fn set_tight(&mut self, t: usize, tight: bool) {
        self.frame_tight[t] = usize::from(tight);
    }

    /// Active-set polish: a few iterations of a primal active-set method
    /// started from the interior-point solution. The working set (which
    /// activations sit at 0 or 1, which coverage constraints are tight) is
    /// first guessed from the iterate; each iteration solves the
    /// equality-constrained QP on the working set exactly (a quasi-definite
    /// KKT system, banded in time order, with iterative refinement), steps
    /// towards it as far as feasibility allows, adds a blocking constraint
    /// or drops one whose multiplier has the wrong sign. Its multipliers
    /// certify far more sharply than the interior-point ones, which rounding
    /// degrades near the end. Every iterate is feasible and the objective
    /// never increases. Returns the objective of `x` and the best lower
    /// bound found.
    pub(super) fn polish(&mut self, objective: T) -> (T, T) {
        let n = self.n();
        let l = self.l;
        // Activations and slacks live on the scale of min(δ, 1).
        let theta = T::of(if T::EPSILON.to_f64() < 1e-10 {
            1e-7
        } else {
            1e-4
        }) * self.problem.delta.min(T::ONE);
        self.update_slacks();
        for k in 0..n {
            let x = self.x[k];
            self.set_bound(
                k,
                if self.free[k] == 0 || x < theta {
                    Bound::AtZero
                } else if T::ONE - x < theta {
                    Bound::AtOne
                } else {
                    Bound::Free
                },
            );
        }
        for t in 0..l {
            self.set_tight(t, self.slack[t] < theta);
        }
        // Bound activations move onto their bound in the first step.
        let mut lower = -T::MAX;
        let mut best = objective;
        self.best.copy_from_slice(self.x);
        self.tmp_l.copy_from_slice(self.u);
        let tol = self.settings.tolerance;
        let mut last_added = None;
        // Bound the polish to a few dozen interior-point factorisations'
        // worth of work, whatever the number of working-set changes.
        let budget = POLISH_WORK
            .saturating_mul(self.m())
            .saturating_mul((self.b() + 1) * (self.b() + 1))
            .max(POLISH_MIN_WORK);
        let mut work = 0usize;
        for _ in 0..POLISH_ITERATIONS {
            let Some((blocking, cost)) = self.active_set_step() else {
                break;
            };
            work = work.saturating_add(cost);
            let (o, g) = self.evaluate(true);
            lower = lower.max(o - g);
            if o <= best {
                best = o;
                self.best.copy_from_slice(self.x);
                self.tmp_l.copy_from_slice(self.u);
            }
            if best - lower <= tol * best || work > budget {
                break;
            }
            match blocking {
                Blocking::Var(k, state) => {
                    self.set_bound(k, state);
                    last_added = Some(k);
                }
                Blocking::Frame(t) => {
                    self.set_tight(t, true);
                    last_added = Some(n + t);
                }
                Blocking::Projected => last_added = None,
                Blocking::None => {
                    // Never release what was just added: that cycles.
                    if !self.release_wrong_sign(last_added) {
                        break;
                    }
                    last_added = None;
                }
            }
        }
        self.x.copy_from_slice(self.best);
        self.u.copy_from_slice(self.tmp_l);
        let (o, g) = self.evaluate(true);
        lower = lower.max(o - g);
        if best - lower > tol * best {
            // Degenerate tight frames leave the KKT multipliers non-unique,
            // and clamping a negative one breaks stationarity: search the
            // nonnegative multipliers directly.
            self.refine_duals(theta);
            let (o, g) = self.evaluate(true);
            lower = lower.max(o - g);
            return (o, lower);
        }
        (o, lower)
    }

    /// Projected coordinate descent on the frame multipliers `u ≥ 0` of the
    /// tight frames (`slack < θ`), for fixed `x` and `grad = g(x)`: it
    /// minimizes `Σ_i φ_i(g_i + (Aᵀu)_i)` with `φ_i(r) = r²` for a free
    /// activation, `min(0, r)²` at 0 and `max(0, r)²` at 1, the squared
    /// violation of the optimality conditions the certificate measures.
    fn refine_duals(&mut self, theta: T) {
        let n = self.n();
        let l = self.l;
        let prims = self.problem.primitives;
        self.update_slacks();
        for t in 0..l {
            if self.slack[t] >= theta {
                self.u[t] = T::ZERO;
            }
        }
        prims.coverage_adjoint(self.u, self.prefix, self.tmp);
        for k in 0..n {
            // r = g + Aᵀu in tmp.
            self.tmp[k] += self.grad[k];
        }
        let kind = |x: T| -> Bound {
            if x <= T::ZERO {
                Bound::AtZero
            } else if x >= T::ONE {
                Bound::AtOne
            } else {
                Bound::Free
            }
        };
        for _ in 0..DUAL_SWEEPS {
            let mut moved = T::ZERO;
            for t in 0..l {
                if self.slack[t] >= theta {
                    continue;
                }
                // Minimize the convex piecewise quadratic in the shift d of
                // u_t by Newton steps (finite for piecewise quadratics).
                let mut d = T::ZERO;
                for _ in 0..8 {
                    let (mut slope, mut curv) = (T::ZERO, T::ZERO);
                    let mut offset = 0;
                    for p in 0..prims.count() {
                        let start = offset + t;
                        for k in start..start + prims.length(p) {
                            if self.free[k] == 0 {
                                continue;
                            }
                            let r = self.tmp[k] + d;
                            let active = match kind(self.x[k]) {
                                Bound::Free => true,
                                Bound::AtZero => r < T::ZERO,
                                _ => r > T::ZERO,
                            };
                            if active {
                                slope += r;
                                curv += T::ONE;
                            }
                        }
                        offset += prims.onsets(p, l);
                    }
                    if curv == T::ZERO {
                        break;
                    }
                    let next = (d - slope / curv).max(-self.u[t]);
                    if next == d {
                        break;
                    }
                    d = next;
                }
                if d != T::ZERO {
                    self.u[t] += d;
                    moved = moved.max(d.abs());
                    let mut offset = 0;
                    for p in 0..prims.count() {
                        let start = offset + t;
                        for k in start..start + prims.length(p) {
                            self.tmp[k] += d;
                        }
                        offset += prims.onsets(p, l);
                    }
                }
            }
            if moved == T::ZERO {
                break;
            }
        }
    }

    /// Drops the working-set constraint whose multiplier has the most wrong
    /// sign; `false` if none has (the working set is optimal).
    fn release_wrong_sign(&mut self, keep: Option<usize>) -> bool {
        let n = self.n();
        // grad holds g(x) and u the working-set multipliers (evaluate()
        // ran after the step). Reduced gradient r = g + Aᵀu.
        let prims = self.problem.primitives;
        prims.coverage_adjoint(self.u, self.prefix, self.tmp);
        let mut worst = T::ZERO;
        let mut pick = None;
        for k in 0..n {
            let r = self.grad[k] + self.tmp[k];
            let wrong = match self.bound(k) {
                Bound::AtZero if self.free[k] == 1 => -r,
                Bound::AtOne => r,
                _ => T::ZERO,
            };
            if wrong > worst && keep != Some(k) {
                worst = wrong;
                pick = Some(Blocking::Var(k, Bound::Free));
            }
        }
        for t in 0..self.l {
            if self.tight(t) && -self.pol_frame(t) > worst && keep != Some(n + t) {
                worst = -self.pol_frame(t);
                pick = Some(Blocking::Frame(t));
            }
        }
        match pick {
            Some(Blocking::Var(k, s)) => {
                self.set_bound(k, s);
                true
            }
            Some(Blocking::Frame(t)) => {
                self.set_tight(t, false);
                true
            }
            _ => false,
        }
    }

    /// The unclamped multiplier of tight frame `t` from the last KKT solve
    /// (kept in `weight`).
    fn pol_frame(&self, t: usize) -> T {
        self.weight[t]
    }

    /// Solves the KKT system of the working set and moves towards its
    /// solution as far as feasibility allows. `None` if the system could not
    /// be built or solved; else which constraint blocked a full step.
    fn active_set_step(&mut self) -> Option<(Blocking, usize)> {
        let n = self.n();
        let l = self.l;
        let prims = self.problem.primitives;
        let _ = self.evaluate(false);
        self.update_slacks();
        // Unknowns in time order: frames t < max(s, 0) precede the
        // activations with onset s. dx receives the step of the bound
        // activations (onto their bound).
        let mut m = 0;
        let mut vars = 0;
        let mut next_frame = 0usize;
        for i in 0..self.m() {
            let s = self.position(i).1;
            let upto = (s.max(0) as usize).min(l);
            while next_frame < upto {
                if self.tight(next_frame) {
                    self.items[m] = n + next_frame;
                    m += 1;
                }
                next_frame += 1;
            }
            let k = self.public[i];
            self.dx[k] = match self.bound(k) {
                Bound::AtZero => -self.x[k],
                Bound::AtOne => T::ONE - self.x[k],
                _ => {
                    self.items[m] = i;
                    m += 1;
                    vars += 1;
                    T::ZERO
                }
            };
        }
        while next_frame < l {
            if self.tight(next_frame) {
                self.items[m] = n + next_frame;
                m += 1;
            }
            next_frame += 1;
        }
        let items = m;
        // An unknown couples only to unknowns whose time key is within
        // max Q of its own.
        let qmax = prims.max_length() as isize;
        let mut bw = 0;
        let mut first = 0;
        for k in 0..items {
            let kk = self.item_key(self.items[k]);
            while self.item_key(self.items[first]) < kk - qmax {
                first += 1;
            }
            bw = bw.max(k - first);
        }
        let w = bw + 1;
        let cost = items.saturating_mul(w * w);
        if items.saturating_mul(w) > self.chol.len() {
            return None;
        }
        // Right-hand side: −g − (H Δ_B) on activations, δ − c − (A Δ_B) on
        // frames.
        for i in 0..self.m() {
            self.rhs_int[i] = self.dx[self.public[i]];
        }
        self.hess_matvec();
        prims.coverage(self.dx, self.adx);
        let mut hmax = T::ZERO;
        for k in 0..items {
            let it = self.items[k];
            self.pol_rhs[k] = if it >= n {
                self.slack[it - n] - self.adx[it - n]
            } else {
                hmax = hmax.max(self.hess[it * (self.b() + 1) + self.b()]);
                -self.grad[self.public[it]] - self.sol[it]
            };
        }
        if items > 0 {
            // Quasi-definite regularisation, removed again by refinement.
            let rho = T::EPSILON.sqrt() * hmax.max(T::ONE);
            for k in 0..items {
                for j in k.saturating_sub(bw)..=k {
                    let mut v = self.kkt_entry(self.items[k], self.items[j]);
                    if j == k {
                        v += if self.items[k] >= n { -rho } else { rho };
                    }
                    self.chol[k * w + j + bw - k] = v;
                }
            }
            if !ldl_band(&mut self.chol[..items * w], items, bw) {
                return None;
            }
            self.pol_sol[..items].copy_from_slice(&self.pol_rhs[..items]);
            ldl_solve(
                &self.chol[..items * w],
                items,
                bw,
                &mut self.pol_sol[..items],
            );
            for _ in 0..POLISH_REFINEMENT {
                for k in 0..items {
                    let mut acc = T::ZERO;
                    for j in k.saturating_sub(bw)..(k + bw + 1).min(items) {
                        acc += self.kkt_entry(self.items[k], self.items[j]) * self.pol_sol[j];
                    }
                    self.pol_res[k] = self.pol_rhs[k] - acc;
                }
                ldl_solve(
                    &self.chol[..items * w],
                    items,
                    bw,
                    &mut self.pol_res[..items],
                );
                for k in 0..items {
                    self.pol_sol[k] += self.pol_res[k];
                }
            }
        }
        if vars == 0 && items == 0 {
            // Everything at a bound: only the bound step itself.
        }
        self.u.iter_mut().for_each(|v| *v = T::ZERO);
        self.weight.iter_mut().for_each(|v| *v = T::ZERO);
        for k in 0..items {
            let it = self.items[k];
            if it >= n {
                self.weight[it - n] = self.pol_sol[k];
                self.u[it - n] = self.pol_sol[k].max(T::ZERO);
            } else {
                self.dx[self.public[it]] = self.pol_sol[k];
            }
        }
        // Ratio test over the constraints outside the working set; those in
        // it are met by construction (up to rounding).
        prims.coverage(self.dx, self.adx);
        let mut alpha = T::ONE;
        let mut blocking = Blocking::None;
        for k in 0..n {
            if self.bound(k) != Bound::Free {
                continue;
            }
            let (x, d) = (self.x[k], self.dx[k]);
            if d < T::ZERO && x + d < T::ZERO {
                let a = x / -d;
                if a < alpha {
                    alpha = a;
                    blocking = Blocking::Var(k, Bound::AtZero);
                }
            } else if d > T::ZERO && x + d > T::ONE {
                let a = (T::ONE - x) / d;
                if a < alpha {
                    alpha = a;
                    blocking = Blocking::Var(k, Bound::AtOne);
                }
            }
        }
        for t in 0..l {
            if self.tight(t) {
                continue;
            }
            let (s, d) = (self.slack[t].max(T::ZERO), self.adx[t]);
            if d > s {
                let a = s / d;
                if a < alpha {
                    alpha = a;
                    blocking = Blocking::Frame(t);
                }
            }
        }
        // Two candidates: the feasible fraction of the step (a classic
        // active-set step, one new constraint), and the step projected onto
        // the box (projected Newton: every activation that would leave
        // [0, 1] joins the working set at once). Take the better feasible
        // one; the second makes the polish fast when many activations are
        // still off their bounds.
        self.aux.copy_from_slice(self.x);
        self.apply_step(alpha);
        if let Blocking::Var(k, state) = blocking {
            self.x[k] = if state == Bound::AtZero {
                T::ZERO
            } else {
                T::ONE
            };
        }
        self.restore_feasibility();
        let ratio_objective = self.objective_at_x();
        if alpha < T::ONE {
            self.best_alt.copy_from_slice(self.x);
            self.x.copy_from_slice(self.aux);
            self.apply_step(T::ONE);
            // The projected point is in the box; move towards it as far as
            // the coverage constraints allow (they are linear, and the start
            // is feasible).
            let prims = self.problem.primitives;
            for k in 0..n {
                self.dx[k] = self.x[k] - self.aux[k];
            }
            prims.coverage(self.dx, self.adx);
            let mut beta = T::ONE;
            for t in 0..self.l {
                beta = limit(beta, self.slack[t].max(T::ZERO), -self.adx[t]);
            }
            if beta < T::ONE {
                for k in 0..n {
                    self.x[k] = (self.aux[k] + beta * self.dx[k]).max(T::ZERO).min(T::ONE);
                }
            }
            self.restore_feasibility();
            if beta > T::ZERO && self.objective_at_x() < ratio_objective {
                for k in 0..n {
                    if self.bound(k) == Bound::Free {
                        if self.x[k] <= T::ZERO {
                            self.set_bound(k, Bound::AtZero);
                        } else if self.x[k] >= T::ONE {
                            self.set_bound(k, Bound::AtOne);
                        }
                    }
                }
                for t in 0..self.l {
                    if beta < T::ONE && self.slack[t] - beta * self.adx[t] <= T::ZERO {
                        self.set_tight(t, true);
                    }
                }
                return Some((Blocking::Projected, cost));
            }
            self.x.copy_from_slice(self.best_alt);
        }
        Some((blocking, cost))
    }

    /// `x = aux + alpha · dx`, bound activations on their bounds, clamped
    /// to the box.
    fn apply_step(&mut self, alpha: T) {
        for k in 0..self.n() {
            self.x[k] = match self.bound(k) {
                Bound::AtZero => T::ZERO,
                Bound::AtOne => T::ONE,
                _ => (self.aux[k] + alpha * self.dx[k]).max(T::ZERO).min(T::ONE),
            };
        }
    }

    /// Rounding can leave a tight frame a hair over δ; scales back into the
    /// feasible set (a no-op when nothing is over).
    fn restore_feasibility(&mut self) {
        self.problem.primitives.coverage(self.x, self.adx);
        let delta = self.problem.delta;
        let mut worst = T::ONE;
        for &c in self.adx.iter() {
            if c > delta {
                worst = worst.min(delta / c);
            }
        }
        if worst < T::ONE {
            for x in self.x.iter_mut() {
                *x *= worst;
            }
        }
    }

    /// The objective at `x` (leaves `grad` alone).
    fn objective_at_x(&mut self) -> T {
        let prims = &self.problem.primitives;
        prims.reconstruct(self.x, self.frames_buf);
        masked_half_sq_error(
            self.problem.frames,
            self.frames_buf,
            self.problem.mask,
            prims.channels(),
        )
    }

    /// Time key of a polish unknown: `max(s, 0)` for an activation, `t` for
    /// frame `t`.
    fn item_key(&self, item: usize) -> isize {
        if item >= self.n() {
            (item - self.n()) as isize
        } else {
            self.position(item).1.max(0)
        }
    }

    /// Entry of the reduced KKT matrix (without regularisation) between two
    /// polish unknowns.
    fn kkt_entry(&self, a: usize, b: usize) -> T {
        let n = self.n();
        match (a >= n, b >= n) {
            (true, true) => T::ZERO,
            (false, false) => {
                let (i, j) = if a >= b { (a, b) } else { (b, a) };
                let bw = self.b();
                if i - j > bw {
                    T::ZERO
                } else {
                    self.hess[i * (bw + 1) + j + bw - i]
                }
            }
            (true, false) | (false, true) => {
                let (t, i) = if a >= n { (a - n, b) } else { (b - n, a) };
                let (lo, hi) = self.support(i);
                if lo <= t && t < hi {
                    T::ONE
                } else {
                    T::ZERO
                }
            }
        }
    }
}

const POLISH_REFINEMENT: usize = 4;
const POLISH_ITERATIONS: usize = 300;
const POLISH_WORK: usize = 40;
/// Small problems may always spend about 0.1 s on the polish.
const POLISH_MIN_WORK: usize = 200_000_000;
const DUAL_SWEEPS: usize = 200;

/// Where the polish's working set keeps an activation. Stored as a `usize`
/// in the caller's index workspace (the solve borrows two slices, reals and
/// indices, so that a device sizes them once); read and written only
/// through [`Ipm::bound`] and [`Ipm::set_bound`].
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Bound {
    /// Free to move.
    Free = 0,
    /// Held at 0.
    AtZero = 1,
    /// Held at 1.
    AtOne = 2,
}

impl Bound {
    fn from_index(v: usize) -> Bound {
        match v {
            1 => Bound::AtZero,
            2 => Bound::AtOne,
            _ => Bound::Free,
        }
    }
}

/// The constraint that stopped an active-set step short.
#[derive(Clone, Copy)]
enum Blocking {
    /// A full step: the working set's own optimum.
    None,
    /// An activation reached 0 or 1.
    Var(usize, Bound),
    /// A frame's coverage reached δ.
    Frame(usize),
    /// The box-projected step was taken; several activations joined.
    Projected,
}
