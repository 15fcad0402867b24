//! The interior-point solve's memory, described once: [`Layout`] lists
//! every buffer's length in the order [`Carver`] hands them out, so that
//! [`Problem::workspace_len`](crate::problem::Problem) (their sums) and the
//! solver (which carves them) cannot disagree.

use super::{polish_band_len, Order, WorkspaceLen};

/// Lags between two onsets whose supports overlap, for primitives of at
/// most `qmax` frames: `−(qmax − 1) ..= qmax − 1`.
pub(super) fn lags(qmax: usize) -> usize {
    (2 * qmax).saturating_sub(1)
}
use crate::problem::Problem;
use crate::real::Real;

/// Scalar buffers of a solve, in carving order.
pub(super) const REAL_BUFFERS: usize = 28;
/// Index buffers of a solve, in carving order.
pub(super) const INDEX_BUFFERS: usize = 10;

/// The length of every buffer a solve carves from its [`Workspace`](super::Workspace).
pub(super) struct Layout {
    pub reals: [usize; REAL_BUFFERS],
    pub indices: [usize; INDEX_BUFFERS],
}

impl Layout {
    /// The buffers of `problem`'s solve. The order is the order of the
    /// fields `Ipm::new` fills, one `next()` each.
    pub fn new<T: Real>(problem: &Problem<'_, T>, order: &Order<'_, '_, T>) -> Self {
        let n = order.n;
        let l = problem.frame_count();
        let d = problem.primitives.channels();
        let band = n.saturating_mul(order.bandwidth + 1);
        let chol = polish_band_len(n, l, order.bandwidth, problem.primitives.max_length());
        let count = problem.primitives.count();
        let gram = (count * count).saturating_mul(lags(problem.primitives.max_length()));
        Layout {
            reals: [
                band,  // hess
                chol,  // chol
                n,     // x
                n,     // z0
                n,     // z1
                n,     // grad
                n,     // dx
                n,     // dxa
                n,     // rhs
                n,     // tmp
                n,     // aux
                n,     // best
                n,     // best_alt
                n,     // rhs_int
                n,     // sol
                n,     // kdiag
                n + l, // pol_rhs
                n + l, // pol_sol
                n + l, // pol_res
                l,     // u
                l,     // slack
                l,     // adx
                l,     // adxa
                l,     // weight
                l,     // tmp_l
                l + 1, // prefix
                l * d, // frames_buf
                gram,  // gram
            ],
            indices: [
                n,     // public
                n,     // free
                n + l, // items
                n,     // var_state
                l,     // frame_tight
                n,     // candidate
                n,     // position
                n,     // support_lo
                n,     // support_hi
                n,     // envelope
            ],
        }
    }

    /// What the buffers add up to.
    pub fn len(&self) -> WorkspaceLen {
        let sum = |v: &[usize]| v.iter().fold(0usize, |a, &b| a.saturating_add(b));
        WorkspaceLen {
            reals: sum(&self.reals),
            indices: sum(&self.indices),
        }
    }
}

/// Hands out the buffers of a [`Layout`] from one slice, front to back.
pub(super) struct Carver<'w, 'l, U> {
    rest: &'w mut [U],
    lengths: core::slice::Iter<'l, usize>,
}

impl<'w, 'l, U> Carver<'w, 'l, U> {
    /// Carves `buf` (at least the layout's total) by `lengths`.
    pub fn new(buf: &'w mut [U], lengths: &'l [usize]) -> Self {
        Carver {
            rest: buf,
            lengths: lengths.iter(),
        }
    }

    /// The next buffer (empty once the layout is used up).
    pub fn next(&mut self) -> &'w mut [U] {
        let n = self.lengths.next().copied().unwrap_or(0);
        let n = n.min(self.rest.len());
        let (head, tail) = core::mem::take(&mut self.rest).split_at_mut(n);
        self.rest = tail;
        head
    }

    /// Buffers of the layout not handed out yet.
    pub fn left(&self) -> usize {
        self.lengths.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Primitives;

    #[test]
    fn the_carver_hands_out_exactly_the_layout() {
        let w = [0.5f64; 2 * 10];
        let prims = Primitives::new(2, &[3, 5], &w, 10).unwrap();
        let frames = [0.0f64; 2 * 40];
        let problem = Problem {
            primitives: prims,
            frames: &frames,
            mask: None,
            delta: 1.3,
        };
        let order = Order::new(&problem.primitives, 40);
        let layout = Layout::new(&problem, &order);
        let len = layout.len();
        assert_eq!(len, problem.workspace_len());
        assert_eq!(len.reals, layout.reals.iter().sum::<usize>());
        // One more scalar than needed: the spare stays behind.
        let mut reals = vec![0.0f64; len.reals + 1];
        let mut carver = Carver::new(&mut reals, &layout.reals);
        for &n in &layout.reals {
            assert_eq!(carver.next().len(), n);
        }
        assert_eq!(carver.left(), 0);
        assert!(carver.next().is_empty(), "nothing after the layout");
    }
}
