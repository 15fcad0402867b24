//! The interior-point Newton system: the banded matrix `H + diag + AᵀWA`
//! of the activations in onset order (assembled from the primitives' Gram
//! entries, their coverage weights and the barrier terms), its banded
//! Cholesky factor, and the solves and products of each Newton step.

use super::super::band::{band_solve, band_symv_add, cholesky_band};
use super::super::workspace::lags;
use super::{is_candidate, Ipm, OUTSIDE, REFINEMENT_ROUNDS};
use crate::model::{dot, prefix_sums};
use crate::real::Real;

impl<T: Real> Ipm<'_, '_, '_, T> {
    /// Orders the round's members (the candidates whose support contains
    /// an observed frame) by onset, then primitive: `public` and
    /// `position` map between the two layouts, `free` marks the members,
    /// and `bandwidth` is the band the order needs. The other activations
    /// are held at 0, with no step.
    pub(super) fn build_indices(&mut self) {
        let prims = self.problem.primitives;
        let l = self.l;
        let mut i = 0;
        let problem = self.problem;
        let public = &mut *self.public;
        let free = &mut *self.free;
        let position = &mut *self.position;
        let candidate = &*self.candidate;
        let support_lo = &mut *self.support_lo;
        let support_hi = &mut *self.support_hi;
        self.order.for_each(|p, s| {
            let k = prims.activation_index(p, s, l);
            let lo = s.max(0) as usize;
            let hi = ((s + prims.length(p) as isize) as usize).min(l);
            let member = is_candidate(candidate[k]) && (lo..hi).any(|t| problem.observed(t));
            free[k] = usize::from(member);
            if member {
                public[i] = k;
                position[k] = i;
                support_lo[i] = lo;
                support_hi[i] = hi;
                i += 1;
            } else {
                position[k] = OUTSIDE;
            }
        });
        self.members = i;
        // The last member overlapping member i is the last one whose onset
        // is at most the end of i's support; onsets rise with position.
        let mut bandwidth = 0;
        let mut last = 0;
        for i in 0..self.members {
            let (p, s) = self.position(i);
            let end = s + prims.length(p) as isize - 1;
            last = last.max(i);
            while last + 1 < self.members && self.position(last + 1).1 <= end {
                last += 1;
            }
            // An earlier member may reach further than this one.
            let mut reach = last;
            while reach > i && self.position(reach).1 > end {
                reach -= 1;
            }
            bandwidth = bandwidth.max(reach - i);
        }
        self.bandwidth = bandwidth;
        // Supports start in position order, so the first member still
        // overlapping member i only moves forward with i.
        let mut first = 0;
        for i in 0..self.members {
            let lo = self.support_lo[i];
            while first < i && self.support_hi[first] <= lo {
                first += 1;
            }
            self.envelope[i] = first;
        }
        for k in 0..self.n() {
            if self.free[k] == 0 {
                self.x[k] = T::ZERO;
                self.dx[k] = T::ZERO;
                self.dxa[k] = T::ZERO;
            }
        }
    }

    /// Where the lag-`λ` entry of primitives `(p, p')` sits in `gram`.
    #[inline]
    fn gram_index(&self, p: usize, pb: usize, lag: isize) -> usize {
        let prims = &self.problem.primitives;
        let qmax = prims.max_length();
        (p * prims.count() + pb) * lags(qmax) + (lag + qmax as isize - 1) as usize
    }

    /// Fills `gram` (once a solve).
    pub(super) fn prepare_hessian(&mut self) {
        let prims = self.problem.primitives;
        for p in 0..prims.count() {
            for pb in 0..prims.count() {
                let (qa, qb) = (prims.length(p) as isize, prims.length(pb) as isize);
                for lag in 1 - qb..qa {
                    // a_p at onset 0, a_pb at onset λ: frames max(0, λ) ..
                    // min(Q_p, λ + Q_pb).
                    let mut v = T::ZERO;
                    for q in lag.max(0)..qa.min(lag + qb) {
                        v += dot(
                            prims.column(p, q as usize),
                            prims.column(pb, (q - lag) as usize),
                        );
                    }
                    let at = self.gram_index(p, pb, lag);
                    self.gram[at] = v;
                }
            }
        }
    }

    /// `H = Φᵀ M Φ` over the members, in band storage (interior-point
    /// order); [`Ipm::prepare_hessian`] must have run. Uses `items`.
    pub(super) fn assemble_hessian(&mut self) {
        let prims = self.problem.primitives;
        let l = self.l as isize;
        let b = self.b();
        let w = b + 1;
        // The number of observed frames before each frame.
        self.items[0] = 0;
        for t in 0..self.l {
            self.items[t + 1] = self.items[t] + usize::from(self.problem.observed(t));
        }
        // Entries before a row's envelope are zero in H and in K (their
        // supports do not overlap) and stay zero in K's factor: they are
        // cleared once a round, and each factorisation writes the envelope
        // only.
        self.hess[..self.members * w].fill(T::ZERO);
        self.chol[..self.members * w].fill(T::ZERO);
        for i in 0..self.members {
            let (pa, sa) = self.position(i);
            let ea = sa + prims.length(pa) as isize;
            for j in self.envelope[i]..=i {
                let (pb, sb) = self.position(j);
                let eb = sb + prims.length(pb) as isize;
                // The supports' overlap, and the part inside the sequence.
                let (lo, hi) = (sa.max(sb), ea.min(eb));
                let (clo, chi) = (lo.max(0), hi.min(l));
                let v = if clo >= chi {
                    T::ZERO
                } else if lo == clo
                    && hi == chi
                    && self.items[chi as usize] - self.items[clo as usize] == (chi - clo) as usize
                {
                    self.gram[self.gram_index(pa, pb, sb - sa)]
                } else {
                    let mut v = T::ZERO;
                    for t in clo..chi {
                        if self.problem.observed(t as usize) {
                            v += dot(
                                prims.column(pa, (t - sa) as usize),
                                prims.column(pb, (t - sb) as usize),
                            );
                        }
                    }
                    v
                };
                self.hess[i * w + j + b - i] = v;
            }
        }
    }

    /// `(AᵀWA)_ii` for the weights last factored.
    pub(super) fn cov_diag(&self, i: usize) -> T {
        let (lo, hi) = self.support(i);
        self.prefix[hi] - self.prefix[lo]
    }

    /// Support `[lo, hi)` of the activation at interior-point position `i`.
    #[inline]
    pub(super) fn support(&self, i: usize) -> (usize, usize) {
        (self.support_lo[i], self.support_hi[i])
    }

    /// `(p, s)` of interior-point position `i`.
    pub(super) fn position(&self, i: usize) -> (usize, isize) {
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
    pub(super) fn factor(&mut self, rho: T) -> bool {
        let n = self.m();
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
            // Before the envelope K stays the zero `assemble_hessian` left.
            for j in self.envelope[i]..=i {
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
            // Every member is free (the others are not in the order).
            let k = i * w + b;
            let x = self.x[pi];
            self.chol[k] += self.z0[pi] / x + self.z1[pi] / (T::ONE - x);
            max_diag = max_diag.max(self.hess[k]);
        }
        // Relative to H, not to the barrier terms, which grow without bound
        // near the solution and would bias the Newton step.
        let ridge = rho * max_diag;
        for i in 0..n {
            self.chol[i * w + b] += ridge;
            self.kdiag[i] = self.chol[i * w + b] - self.hess[i * w + b] - self.cov_diag(i);
        }
        cholesky_band(self.chol, n, b, self.envelope)
    }

    /// Solves `K dx = rhs` (public layout) into `dxa` (affine) or `dx`, with
    /// two rounds of iterative refinement: near the solution `K` mixes
    /// barrier terms of very different sizes, and without refinement the
    /// residual of the solve would show up as dual infeasibility.
    pub(super) fn newton_solve(&mut self, affine: bool) {
        let n = self.m();
        let b = self.b();
        for i in 0..n {
            let v = self.rhs[self.public[i]];
            self.rhs_int[i] = v;
            self.sol[i] = v;
        }
        band_solve(self.chol, n, b, self.envelope, self.sol);
        for _ in 0..REFINEMENT_ROUNDS {
            self.apply_newton_matrix();
            for i in 0..n {
                self.tmp[i] = self.rhs_int[i] - self.tmp[i];
            }
            band_solve(self.chol, n, b, self.envelope, self.tmp);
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
    pub(super) fn apply_newton_matrix(&mut self) {
        let n = self.m();
        let b = self.b();
        for i in 0..n {
            self.tmp[i] = self.kdiag[i] * self.sol[i];
        }
        band_symv_add(self.hess, n, b, self.envelope, self.sol, self.tmp);
        // Aᵀ W A sol through a difference array over frames.
        let l = self.l;
        self.prefix.iter_mut().for_each(|v| *v = T::ZERO);
        for i in 0..n {
            let (lo, hi) = self.support(i);
            self.prefix[lo] += self.sol[i];
            self.prefix[hi] -= self.sol[i];
        }
        let mut run = T::ZERO;
        for t in 0..l {
            run += self.prefix[t];
            self.adx[t] = run * self.weight[t];
        }
        prefix_sums(self.adx, self.prefix);
        for i in 0..n {
            let (lo, hi) = self.support(i);
            self.tmp[i] += self.prefix[hi] - self.prefix[lo];
        }
    }

    /// `sol = H rhs_int` (interior-point order, free activations only).
    pub(super) fn hess_matvec(&mut self) {
        let n = self.m();
        self.sol[..n].iter_mut().for_each(|v| *v = T::ZERO);
        band_symv_add(
            self.hess,
            n,
            self.b(),
            self.envelope,
            self.rhs_int,
            self.sol,
        );
    }
}
