//! The primal-dual interior-point method behind [`solve`](super::solve),
//! its workspace layout, and the final certification (with the polish of
//! [`polish`] when rounding stalls the interior-point iterations).

use super::band::{band_solve, cholesky_band};
use super::{
    linearized_gap, max_violation, polish_band_len, take, Certificate, Order, Outcome, Problem,
    Settings, Workspace,
};
use crate::descent::{self, DescentState};
use crate::model::{dot, masked_half_sq_error, prefix_sums};
use crate::real::Real;

mod polish;

pub(super) struct Ipm<'p, 'a, 'w, T> {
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
    best_alt: &'w mut [T],
    // Interior-point order: Newton rhs, solution, diagonal of K minus H and
    // AᵀWA.
    rhs_int: &'w mut [T],
    sol: &'w mut [T],
    kdiag: &'w mut [T],
    // Active-set polish: right-hand side, solution, residual (n + L each).
    pol_rhs: &'w mut [T],
    pol_sol: &'w mut [T],
    pol_res: &'w mut [T],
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
    // Polish: the unknowns of the reduced KKT system in time order (an
    // activation's interior-point position, or n + t for frame t).
    items: &'w mut [usize],
    // Polish working set: per activation FREE / AT_ZERO / AT_ONE (public
    // layout), per frame 1 if its coverage constraint is held tight.
    var_state: &'w mut [usize],
    frame_tight: &'w mut [usize],
}

impl<'p, 'a, 'w, T: Real> Ipm<'p, 'a, 'w, T> {
    pub(super) fn new(
        problem: &'p Problem<'a, T>,
        settings: &'p Settings<T>,
        work: Workspace<'w, T>,
    ) -> Self {
        let l = problem.frame_count();
        let d = problem.primitives.channels();
        let order = Order::new(&problem.primitives, l);
        let n = order.n;
        let band = n * (order.bandwidth + 1);
        let chol = polish_band_len(n, l, order.bandwidth, problem.primitives.max_length());
        let mut r = work.reals;
        let mut k = work.indices;
        Ipm {
            problem,
            settings,
            l,
            hess: take(&mut r, band),
            chol: take(&mut r, chol),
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
            best_alt: take(&mut r, n),
            rhs_int: take(&mut r, n),
            sol: take(&mut r, n),
            kdiag: take(&mut r, n),
            pol_rhs: take(&mut r, n + l),
            pol_sol: take(&mut r, n + l),
            pol_res: take(&mut r, n + l),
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
            items: take(&mut k, n + l),
            var_state: take(&mut k, n),
            frame_tight: take(&mut k, l),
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

    pub(super) fn run(mut self, activations: &mut [T]) -> Certificate<T> {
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
        let mut short_step = false;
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
            // After a short step the iterate hugs the boundary: recentre.
            let sigma = if short_step {
                ratio.max(T::of(0.5))
            } else {
                ratio * ratio * ratio
            };
            let sigma_mu = sigma * mu;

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
            let took = self.take_step(alpha);
            short_step = alpha < T::of(0.1);
            if !took {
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

    /// `sol = H rhs_int` (interior-point order, free activations only).
    fn hess_matvec(&mut self) {
        let n = self.n();
        let b = self.b();
        let w = b + 1;
        self.sol[..n].iter_mut().for_each(|v| *v = T::ZERO);
        for i in 0..n {
            let row = &self.hess[i * w..i * w + w];
            let mut acc = row[b] * self.rhs_int[i];
            for j in i.saturating_sub(b)..i {
                let h = row[j + b - i];
                acc += h * self.rhs_int[j];
                self.sol[j] += h * self.rhs_int[i];
            }
            self.sol[i] += acc;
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
            // method, in f32 already near μ ≈ 1e-6): first feasible
            // coordinate descent, which only lowers the objective and puts
            // activations exactly on their bounds, then the active-set
            // polish from there.
            let mut state = DescentState::new(
                self.problem,
                self.x,
                &mut *self.frames_buf,
                &mut *self.slack,
            );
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
        if !within(objective, lower) {
            let (o, lb) = self.polish(objective);
            objective = o;
            lower = lower.max(lb);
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
pub(super) fn limit<T: Real>(alpha: T, v: T, dv: T) -> T {
    if dv < T::ZERO {
        alpha.min(-v / dv)
    } else {
        alpha
    }
}
