//! The primal-dual interior-point method behind [`solve`](super::solve),
//! its workspace layout, and the final certification (with the polish of
//! [`polish`] when rounding stalls the interior-point iterations).

use super::descent::{self, DescentState};
use super::workspace::{Carver, Layout};
use super::{
    linearized_gap, max_violation, Certificate, Order, Outcome, Problem, Settings, Workspace,
};
use crate::model::{dot, masked_half_sq_error};
use crate::real::Real;

mod newton;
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
    // `Σ_q w_{p,q} · w_{p',q−λ}` for every pair of primitives and lag λ
    // (see [`Ipm::gram_index`]): the Hessian entry of two activations
    // whose overlap lies inside the sequence and is observed.
    gram: &'w mut [T],
    // Indices: public index of each activation in interior-point order, and
    // whether it is free (its support sees an observed frame).
    public: &'w mut [usize],
    free: &'w mut [usize],
    // Polish: the unknowns of the reduced KKT system in time order (an
    // activation's interior-point position, or n + t for frame t).
    items: &'w mut [usize],
    // Polish working set: per activation its `polish::Bound` (public
    // layout), per frame 1 if its coverage constraint is held tight; read
    // through `Ipm::bound` and `Ipm::tight`.
    var_state: &'w mut [usize],
    frame_tight: &'w mut [usize],
    // Per activation (public layout): 1 if it is a candidate of the
    // current round, and its interior-point position ([`OUTSIDE`] if it is
    // not in the order).
    candidate: &'w mut [usize],
    position: &'w mut [usize],
    // The frames `[lo, hi)` of the sequence the support of the activation
    // at each interior-point position covers.
    support_lo: &'w mut [usize],
    support_hi: &'w mut [usize],
    // The first member whose support overlaps that of the member at each
    // interior-point position: the rows of the Newton matrix, and of its
    // factor, are zero before it (their envelope).
    envelope: &'w mut [usize],
    /// Activations in the interior-point order: the round's candidates
    /// whose support sees an observed frame.
    members: usize,
    /// Half-bandwidth of the band matrices in that order.
    bandwidth: usize,
    /// The gap `evaluate` computes is the round's problem's (the members'
    /// terms only), not the whole problem's.
    reduced: bool,
}

/// The position of an activation outside the interior-point order.
pub(super) const OUTSIDE: usize = usize::MAX;

impl<'p, 'a, 'w, T: Real> Ipm<'p, 'a, 'w, T> {
    pub(super) fn new(
        problem: &'p Problem<'a, T>,
        settings: &'p Settings<T>,
        work: Workspace<'w, T>,
    ) -> Self {
        let l = problem.frame_count();
        let order = Order::new(&problem.primitives, l);
        let layout = Layout::new(problem, &order);
        let mut r = Carver::new(work.reals, &layout.reals);
        let mut k = Carver::new(work.indices, &layout.indices);
        let ipm = Ipm {
            problem,
            settings,
            l,
            hess: r.next(),
            chol: r.next(),
            x: r.next(),
            z0: r.next(),
            z1: r.next(),
            grad: r.next(),
            dx: r.next(),
            dxa: r.next(),
            rhs: r.next(),
            tmp: r.next(),
            aux: r.next(),
            best: r.next(),
            best_alt: r.next(),
            rhs_int: r.next(),
            sol: r.next(),
            kdiag: r.next(),
            pol_rhs: r.next(),
            pol_sol: r.next(),
            pol_res: r.next(),
            u: r.next(),
            slack: r.next(),
            adx: r.next(),
            adxa: r.next(),
            weight: r.next(),
            tmp_l: r.next(),
            prefix: r.next(),
            frames_buf: r.next(),
            gram: r.next(),
            public: k.next(),
            free: k.next(),
            items: k.next(),
            var_state: k.next(),
            frame_tight: k.next(),
            candidate: k.next(),
            position: k.next(),
            support_lo: k.next(),
            support_hi: k.next(),
            envelope: k.next(),
            members: 0,
            bandwidth: 0,
            reduced: false,
            order,
        };
        debug_assert_eq!(
            (r.left(), k.left()),
            (0, 0),
            "the layout lists every buffer"
        );
        ipm
    }

    /// Activations of the problem (the public layout).
    fn n(&self) -> usize {
        self.order.n
    }

    /// Activations in the interior-point order.
    fn m(&self) -> usize {
        self.members
    }

    fn b(&self) -> usize {
        self.bandwidth
    }

    /// Objective, gradient (into `grad`) and certified gap of `x` with duals
    /// `u`; with `reduced`, the gradients of the members only and the gap
    /// of the round's problem (the other activations held at 0).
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
        if self.reduced {
            for i in 0..self.m() {
                let (p, s) = self.position(i);
                self.grad[self.public[i]] = prims.correlation(self.frames_buf, p, s);
            }
        } else {
            prims.correlate(self.frames_buf, self.grad);
        }
        if use_duals {
            prims.coverage_adjoint(self.u, self.prefix, self.tmp);
        } else {
            self.tmp.iter_mut().for_each(|v| *v = T::ZERO);
        }
        let u: &[T] = if use_duals { self.u } else { &[] };
        let gap = if self.reduced {
            let mut gap = T::ZERO;
            for i in 0..self.m() {
                let k = self.public[i];
                gap += linearized_gap(
                    &self.grad[k..=k],
                    &self.x[k..=k],
                    &self.tmp[k..=k],
                    &[],
                    T::ZERO,
                );
            }
            gap + linearized_gap(&[], &[], &[], u, self.problem.delta)
        } else {
            linearized_gap(self.grad, self.x, self.tmp, u, self.problem.delta)
        };
        (objective, gap.max(T::ZERO))
    }

    /// Solves; with `warm`, the first round's candidates include the
    /// activations nonzero in `activations` on entry (see
    /// [`solve_near`](super::solve_near)).
    pub(super) fn run(mut self, activations: &mut [T], warm: bool) -> Certificate<T> {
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

        // Every activation a candidate: the free flags of the whole problem.
        self.candidate.iter_mut().for_each(|c| *c = JOINED);
        self.build_indices();
        let free_count = self.m();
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
            return self.finish(activations, (0, false), true, energy, objective - gap);
        }
        let tol = self.settings.tolerance;
        let floor = energy * self.settings.energy_tolerance;
        let within = |objective: T, lower: T| objective - lower <= tol * objective + floor;
        // Rounds on a growing set of candidates (the others held at 0),
        // each solved exactly, until the whole problem's certificate holds:
        // the optimum is sparse, and the Newton matrix of a few candidates
        // is far narrower than the whole problem's.
        self.select_candidates(if warm { Some(&*activations) } else { None });
        self.prepare_hessian();
        let (mut iterations, mut rounds) = (0, 0);
        let (mut converged, mut lower, mut capped);
        // A round whose members price every other activation out but whose
        // certificate for the whole problem falls short is solved again
        // with the whole problem's bounds at every iteration (all its
        // gradients computed), as one solve of the whole problem would be
        // certified; if that falls short too, the whole problem is solved.
        let mut stage = Stage::Rounds;
        loop {
            if stage == Stage::Whole {
                self.candidate.iter_mut().for_each(|c| *c = JOINED);
            }
            self.build_indices();
            let whole = self.m() == free_count;
            self.assemble_hessian();
            self.reduced = !whole && stage == Stage::Rounds;
            let (taken, _, round_lower) = self.interior_point(energy, self.settings.max_iterations);
            iterations += taken;
            capped = taken >= self.settings.max_iterations;
            rounds += 1;
            let bounds_whole = !self.reduced;
            self.reduced = false;
            let (objective, gap) = self.evaluate(true);
            lower = if bounds_whole {
                round_lower.max(objective - gap)
            } else {
                objective - gap
            };
            converged = within(objective, lower);
            if converged || whole {
                break;
            }
            stage = match stage {
                Stage::Rounds if rounds >= MAX_ROUNDS => Stage::Whole,
                Stage::Rounds => {
                    let threshold = T::of(0.5) * (tol * objective + floor) / T::of_usize(self.n());
                    if self.next_round(threshold) {
                        Stage::Rounds
                    } else {
                        Stage::Certifying
                    }
                }
                Stage::Certifying | Stage::Whole => Stage::Whole,
            };
        }
        self.finish(activations, (iterations, capped), converged, energy, lower)
    }

    /// The interior-point iterations on the round's members, from the
    /// centre; returns the iterations taken, whether the round's gap met
    /// the tolerance, and the round's best lower bound. Leaves the best
    /// iterate in `x`.
    fn interior_point(&mut self, energy: T, max_iterations: usize) -> (usize, bool, T) {
        let n = self.n();
        let l = self.l;
        let delta = self.problem.delta;
        let prims = self.problem.primitives;
        let free_count = self.m();

        // Strictly interior start: every coverage at most δ/2.
        let total_len: usize = prims.lengths().iter().sum();
        let x0 = (delta / (T::of(2.0) * T::of_usize(total_len))).min(T::of(0.5));
        for (x, &f) in self.x.iter_mut().zip(self.free.iter()) {
            *x = if f == 1 { x0 } else { T::ZERO };
        }
        let (_, _) = self.evaluate(false);
        let mut gmax = T::ZERO;
        for (&g, &f) in self.grad.iter().zip(self.free.iter()) {
            if f == 1 {
                gmax = gmax.max(g.abs());
            }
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
            if iterations >= max_iterations || stalls >= 8 {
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
        (iterations, converged, lower)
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
            alpha = box_limit(alpha, x, dx, (self.z0[i], dz0), (self.z1[i], dz1));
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
            alpha = box_limit(alpha, x, dx, (self.z0[i], dz0), (self.z1[i], dz1));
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
    /// `(iterations, capped)`: the interior-point iterations of every
    /// round, and whether the last round ran out of them.
    fn finish(
        &mut self,
        activations: &mut [T],
        (iterations, capped): (usize, bool),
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
            // The descent may have moved activations outside the round's
            // members: the polish works on the members.
            let mut grown = false;
            for k in 0..self.n() {
                if self.x[k] != T::ZERO && !is_candidate(self.candidate[k]) {
                    self.candidate[k] = RETURNED;
                    grown = true;
                }
            }
            if grown {
                self.build_indices();
                self.assemble_hessian();
            }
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
        } else if capped {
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

impl<T: Real> Ipm<'_, '_, '_, T> {
    /// The first round's candidates, from the gradient at `a = 0`: for each
    /// primitive the onsets whose correlation with the data is largest
    /// within half its length, and their neighbours; and the activations
    /// nonzero in `warm`, if given, and theirs.
    fn select_candidates(&mut self, warm: Option<&[T]>) {
        let prims = self.problem.primitives;
        let l = self.l;
        self.candidate.iter_mut().for_each(|c| *c = OUTSIDE_ROUND);
        // A support to start from: it and its neighbours alone.
        if let Some(a) = warm.filter(|a| a.iter().any(|&v| v != T::ZERO)) {
            for (k, &v) in a.iter().enumerate() {
                if v != T::ZERO {
                    let (first, end) = self.onsets_of(k);
                    for at in k.saturating_sub(1).max(first)..(k + 2).min(end) {
                        self.candidate[at] = JOINED;
                    }
                }
            }
            return;
        }
        self.x.iter_mut().for_each(|v| *v = T::ZERO);
        self.reduced = false;
        let _ = self.evaluate(false);
        let mut offset = 0;
        for p in 0..prims.count() {
            let onsets = prims.onsets(p, l);
            let reach = (prims.length(p) / 2).max(1);
            let g = &self.grad[offset..offset + onsets];
            for k in 0..onsets {
                if g[k] >= T::ZERO {
                    continue;
                }
                let lo = k.saturating_sub(reach);
                let hi = (k + reach + 1).min(onsets);
                if g[lo..hi].iter().all(|&v| v >= g[k]) {
                    let a = k.saturating_sub(NEIGHBOURS);
                    let b = (k + NEIGHBOURS + 1).min(onsets);
                    self.candidate[offset + a..offset + b]
                        .iter_mut()
                        .for_each(|c| *c = JOINED);
                }
            }
            offset += onsets;
        }
    }

    /// The next round's candidates, from the reduced gradients `g + Aᵀu`
    /// at this round's solution (`evaluate(true)` having just run): the
    /// activations outside it whose reduced gradient is below `−threshold`
    /// join, the most violating (per unit of their primitive's norm) first,
    /// at most half as many as there are members (and at least
    /// [`MIN_ADDED`]); members at 0 whose reduced gradient is above
    /// `threshold` leave. `false` if none joins.
    fn next_round(&mut self, threshold: T) -> bool {
        let prims = self.problem.primitives;
        let l = self.l;
        // At a looser tolerance the interior-point method stops with the
        // activations that belong at 0 still about that far above it.
        let zero = T::EPSILON.sqrt().max(self.settings.tolerance);
        let mut count = 0;
        let mut offset = 0;
        for p in 0..prims.count() {
            let w = prims.primitive(p);
            let norm = dot(w, w).sqrt().max(T::MIN_POSITIVE);
            for k in offset..offset + prims.onsets(p, l) {
                let r = self.grad[k] + self.tmp[k];
                if !is_candidate(self.candidate[k]) {
                    if r < -threshold {
                        self.aux[k] = r / norm;
                        self.items[count] = k;
                        count += 1;
                    }
                } else if self.candidate[k] == JOINED && self.x[k] <= zero && r > threshold {
                    self.candidate[k] = LEFT;
                }
            }
            offset += prims.onsets(p, l);
        }
        if count == 0 {
            return false;
        }
        let most = self.m().max(MIN_ADDED);
        if count > most {
            let key = &*self.aux;
            self.items[..count].select_nth_unstable_by(most, |&a, &b| {
                key[a]
                    .partial_cmp(&key[b])
                    .unwrap_or(core::cmp::Ordering::Equal)
            });
            count = most;
        }
        for j in 0..count {
            let c = &mut self.candidate[self.items[j]];
            *c = if *c == LEFT { RETURNED } else { JOINED };
        }
        true
    }

    /// The public indices `first..end` of the primitive activation `k` is of.
    fn onsets_of(&self, k: usize) -> (usize, usize) {
        let prims = &self.problem.primitives;
        let mut first = 0;
        for p in 0..prims.count() {
            let end = first + prims.onsets(p, self.l);
            if k < end {
                return (first, end);
            }
            first = end;
        }
        (first, first)
    }
}

/// Where the rounds are.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Stage {
    /// Rounds on the candidates, each bounded as its own problem.
    Rounds,
    /// The last round again, bounded as the whole problem.
    Certifying,
    /// The whole problem.
    Whole,
}

// An activation's place in the rounds (`candidate`): a member leaves at
// most once, so that the rounds cannot cycle (each adds at least one).
/// Never a candidate yet.
const OUTSIDE_ROUND: usize = 0;
/// A candidate that may leave again.
pub(super) const JOINED: usize = 1;
/// Left once.
const LEFT: usize = 2;
/// A candidate that left once and came back: it stays.
pub(super) const RETURNED: usize = 3;

/// `c` (a `candidate` entry) is a candidate of the current round.
pub(super) fn is_candidate(c: usize) -> bool {
    c == JOINED || c == RETURNED
}

/// Neighbours on either side of a first-round candidate's onset.
const NEIGHBOURS: usize = 2;
/// Rounds before the whole problem is solved at once.
const MAX_ROUNDS: usize = 32;
/// The least number of activations a round adds.
const MIN_ADDED: usize = 64;

const REFINEMENT_ROUNDS: usize = 2;
const POLISH_SWEEPS: usize = 50;

/// [`limit`] for an activation `x` moving by `dx` in `[0, 1]` with its two
/// bound multipliers `(z, Δz)`: the predictor and the corrector both ask it.
#[inline]
fn box_limit<T: Real>(alpha: T, x: T, dx: T, z0: (T, T), z1: (T, T)) -> T {
    let alpha = limit(alpha, x, dx);
    let alpha = limit(alpha, T::ONE - x, -dx);
    let alpha = limit(alpha, z0.0, z0.1);
    limit(alpha, z1.0, z1.1)
}

/// Largest `a ≤ alpha` with `v + a·dv ≥ 0` (for `v > 0`).
#[inline]
pub(super) fn limit<T: Real>(alpha: T, v: T, dv: T) -> T {
    if dv < T::ZERO {
        alpha.min(-v / dv)
    } else {
        alpha
    }
}
