//! The working set: the free activations (at most `F`) with their dense
//! Hessian and its Cholesky factor in one `F × F` array, and the held
//! frames (at most `H`) with their Schur complement.

// Dense linear algebra over index ranges reads as the formulas do.
#![allow(clippy::needless_range_loop)]

use super::Item;

/// The free set (at most `F`) and the held frames (at most `H`), with the
/// free set's Hessian.
#[derive(Debug, Clone)]
pub(crate) struct WorkingSet<const F: usize, const H: usize> {
    pub(super) len: usize,
    pub(super) items: [Item; F],
    // H in the upper triangle and on the diagonal, its Cholesky factor L
    // strictly below (its diagonal in `pivots`).
    pub(super) matrix: [[f32; F]; F],
    pub(super) pivots: [f32; F],
    pub(super) gradient: [f32; F],
    pub(super) direction: [f32; F],
    pub(super) correction: [f32; F],
    pub(super) rhs: [f32; F],
    // Moves not yet applied to the residuals.
    pub(super) pending: [f32; F],
    pub(super) held_len: usize,
    pub(super) held: [i64; H],
    pub(super) multipliers: [f32; H],
    pub(super) multiplier_correction: [f32; H],
    // The held frames' Schur complement `A K⁻¹ Aᵀ`, factored in place.
    pub(super) schur: [[f32; H]; H],
    // Iterations since the coverage ring was last summed afresh.
    pub(super) since_rebuild: u32,
    // Leading rows of the factor that are the Cholesky of the current `H`
    // with `factored_ridge`: a row depends only on the rows of `H` up to
    // it, so a member appended, or a change of `H` from row `k` on, leaves
    // the rows before it as they are.
    pub(super) factored: usize,
    pub(super) factored_ridge: f32,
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
            since_rebuild: 0,
            factored: 0,
            factored_ridge: 0.0,
        }
    }

    /// Forgets everything (a new stream).
    pub fn clear(&mut self) {
        self.len = 0;
        self.held_len = 0;
        self.since_rebuild = 0;
        self.factored = 0;
    }

    /// Rows of `H` from `row` on changed: the factor's rows from there on
    /// are to be computed again.
    #[inline]
    pub(super) fn changed_from(&mut self, row: usize) {
        self.factored = self.factored.min(row);
    }

    /// `H_ij`.
    #[inline]
    pub(super) fn h(&self, i: usize, j: usize) -> f32 {
        if i <= j {
            self.matrix[i][j]
        } else {
            self.matrix[j][i]
        }
    }

    /// `H_ij = H_ji = v`.
    #[inline]
    pub(super) fn set_h(&mut self, i: usize, j: usize, v: f32) {
        self.changed_from(i.max(j));
        if i <= j {
            self.matrix[i][j] = v;
        } else {
            self.matrix[j][i] = v;
        }
    }

    /// `(H x)_i` over the free set.
    #[inline(never)]
    pub(super) fn h_times(&self, i: usize, x: &[f32; F]) -> f32 {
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
    pub(super) fn l(&self, i: usize, j: usize) -> f32 {
        if i == j {
            self.pivots[i]
        } else {
            self.matrix[i][j]
        }
    }

    /// Solves `L Lᵀ x = b` in place over the free set.
    #[inline(never)]
    pub(super) fn solve(&self, x: &mut [f32; F]) {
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
    /// fails. The rows still valid for this ridge are kept (the same bits
    /// as computed again).
    #[inline(never)]
    pub(super) fn factorize(&mut self, ridge: f32) -> bool {
        let n = self.len;
        let start = if ridge.to_bits() == self.factored_ridge.to_bits() {
            self.factored.min(n)
        } else {
            0
        };
        self.factored = start;
        self.factored_ridge = ridge;
        for i in start..n {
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
                        self.factored = i;
                        return false;
                    }
                    self.pivots[i] = libm::sqrtf(v);
                } else {
                    self.matrix[i][j] = v / self.pivots[j];
                }
            }
            self.factored = i + 1;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_factor_solves_the_hessian_it_is_built_from() {
        // H = Bᵀ B + I for a fixed B: symmetric positive definite.
        const N: usize = 5;
        let b = [
            [1.0f32, 2.0, 0.5, -1.0, 0.0],
            [0.0, 1.0, -0.5, 2.0, 1.0],
            [3.0, 0.0, 1.0, 0.0, -2.0],
            [1.0, 1.0, 1.0, 1.0, 1.0],
        ];
        let mut set = WorkingSet::<8, 4>::new();
        set.len = N;
        for i in 0..N {
            for j in i..N {
                let mut v: f32 = (0..4).map(|k| b[k][i] * b[k][j]).sum();
                if i == j {
                    v += 1.0;
                }
                set.set_h(i, j, v);
            }
        }
        assert!(set.factorize(0.0));
        let rhs = [1.0f32, -2.0, 0.5, 3.0, -1.0, 0.0, 0.0, 0.0];
        let mut x = rhs;
        set.solve(&mut x);
        for i in 0..N {
            // The upper triangle still holds H: the factor is below it.
            let back = set.h_times(i, &x);
            assert!(
                (back - rhs[i]).abs() < 1e-4,
                "row {i}: {back} vs {}",
                rhs[i]
            );
        }
        // A matrix that is not positive definite does not factor.
        set.set_h(0, 0, -1.0);
        assert!(!set.factorize(0.0));
    }
}
