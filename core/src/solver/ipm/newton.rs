//! The interior-point Newton system: the banded matrix `H + diag + AᵀWA`
//! of the activations in onset order (assembled from the primitives' Gram
//! entries, their coverage weights and the barrier terms), its banded
//! Cholesky factor, and the solves and products of each Newton step.

use super::super::band::{band_solve, cholesky_band};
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
        self.order.for_each(|p, s| {
            let k = prims.activation_index(p, s, l);
            let lo = s.max(0) as usize;
            let hi = ((s + prims.length(p) as isize) as usize).min(l);
            let member = is_candidate(candidate[k]) && (lo..hi).any(|t| problem.observed(t));
            free[k] = usize::from(member);
            if member {
                public[i] = k;
                position[k] = i;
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
        for k in 0..self.n() {
            if self.free[k] == 0 {
                self.x[k] = T::ZERO;
                self.dx[k] = T::ZERO;
                self.dxa[k] = T::ZERO;
            }
        }
    }

    /// `H = Φᵀ M Φ` over the members, in band storage (interior-point
    /// order).
    pub(super) fn assemble_hessian(&mut self) {
        let prims = self.problem.primitives;
        let l = self.l;
        let b = self.b();
        let w = b + 1;
        self.hess[..self.members * w]
            .iter_mut()
            .for_each(|v| *v = T::ZERO);
        for t in 0..l {
            if !self.problem.observed(t) {
                continue;
            }
            // The members covering t, with the column of theirs at t.
            let mut m = 0;
            for p in 0..prims.count() {
                for q in 0..prims.length(p) {
                    let s = t as isize - q as isize;
                    let i = self.position[prims.activation_index(p, s, l)];
                    if i != OUTSIDE {
                        // Pair (i, p, q) packed: position, then the column.
                        self.covering[m] = i;
                        self.items[m] = p * prims.max_length() + q;
                        m += 1;
                    }
                }
            }
            for ka in 0..m {
                let ia = self.covering[ka];
                let (pa, qa) = (
                    self.items[ka] / prims.max_length(),
                    self.items[ka] % prims.max_length(),
                );
                let wa = prims.column(pa, qa);
                for kb in 0..m {
                    let ib = self.covering[kb];
                    if ib <= ia {
                        let (pb, qb) = (
                            self.items[kb] / prims.max_length(),
                            self.items[kb] % prims.max_length(),
                        );
                        self.hess[ia * w + ib + b - ia] += dot(wa, prims.column(pb, qb));
                    }
                }
            }
        }
    }

    /// `(AᵀWA)_ii` for the weights last factored.
    pub(super) fn cov_diag(&self, i: usize) -> T {
        if self.free[self.public[i]] == 0 {
            return T::ZERO;
        }
        let (lo, hi) = self.support(i);
        self.prefix[hi] - self.prefix[lo]
    }

    /// Support `[lo, hi)` of the activation at interior-point position `i`.
    pub(super) fn support(&self, i: usize) -> (usize, usize) {
        let (p, s) = self.position(i);
        let lo = s.max(0) as usize;
        let hi = ((s + self.problem.primitives.length(p) as isize) as usize).min(self.l);
        (lo, hi)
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
    pub(super) fn newton_solve(&mut self, affine: bool) {
        let n = self.m();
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
    pub(super) fn apply_newton_matrix(&mut self) {
        let n = self.m();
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

    /// `sol = H rhs_int` (interior-point order, free activations only).
    pub(super) fn hess_matvec(&mut self) {
        let n = self.m();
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
}
