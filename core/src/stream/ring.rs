//! The encoder's ring buffers: everything it keeps per frame and per onset,
//! indexed by frame (or onset) modulo the window capacity `N`.
//!
//! The window of frame `t` at latency `Λ` holds the residuals of the frames
//! `t − Λ ..= t` (the supports of the live activations start there), the coverage of the
//! frames up to `t + max Q − 1` that live activations already cover, and the
//! activations with onsets back to `t − Λ − max Q + 1` (final ones still
//! reconstruct frames of the window). All of it fits in `N ≥ Λ + max Q`
//! slots.

/// The slot of frame or onset `index` in a ring of `N` slots (`N` a power
/// of two, checked when an encoder is built): two's complement makes the
/// mask a true modulo for negative indices too.
#[inline]
pub(crate) fn slot<const N: usize>(index: i64) -> usize {
    (index as usize) & (N - 1)
}

/// Per-frame and per-onset state of a stream.
#[derive(Debug, Clone)]
pub(crate) struct Rings<const D: usize, const P: usize, const N: usize> {
    /// The residuals `ŷ_τ − y_τ`, by frame slot, kept up to date with
    /// every move.
    pub residuals: [[f32; D]; N],
    /// Whether frame `τ` was observed (not missing).
    pub observed: [bool; N],
    /// Observed frames of the stream up to and including `τ` (wrapping).
    pub observed_total: [u32; N],
    /// Coverage `c_τ = Σ a_p(τ − q)`, by frame slot.
    pub coverage: [f32; N],
    /// Whether frame `τ`'s coverage is held at δ in the working set.
    pub held: [bool; N],
    /// Activations `a_p(s)`, by onset slot.
    pub activations: [[f32; N]; P],
    /// The gradient of each live activation: exact for the working set's
    /// free activations; for the others as last computed exactly, plus the
    /// data terms of the frames since.
    pub gradients: [[f32; N]; P],
    /// Position + 1 in the free set, or 0.
    pub member: [[u16; N]; P],
}

impl<const D: usize, const P: usize, const N: usize> Rings<D, P, N> {
    /// Every slot zero: a `static` holding it lives in `.bss`.
    pub const fn new() -> Self {
        Rings {
            residuals: [[0.0; D]; N],
            observed: [false; N],
            observed_total: [0; N],
            coverage: [0.0; N],
            held: [false; N],
            activations: [[0.0; N]; P],
            gradients: [[0.0; N]; P],
            member: [[0; N]; P],
        }
    }

    /// Clears every slot (a new stream, or one that skipped past the
    /// window).
    pub fn clear(&mut self) {
        *self = Self::new();
    }

    /// `a_p(s)`.
    #[inline]
    pub fn activation(&self, p: usize, s: i64) -> f32 {
        self.activations[p][slot::<N>(s)]
    }

    /// Mutable `a_p(s)`.
    #[inline]
    pub fn activation_mut(&mut self, p: usize, s: i64) -> &mut f32 {
        &mut self.activations[p][slot::<N>(s)]
    }
}

#[cfg(test)]
mod tests {
    use super::slot;

    #[test]
    fn slots_wrap_for_negative_and_large_indices() {
        assert_eq!(slot::<8>(0), 0);
        assert_eq!(slot::<8>(7), 7);
        assert_eq!(slot::<8>(8), 0);
        assert_eq!(slot::<8>(-1), 7);
        assert_eq!(slot::<8>(-8), 0);
        assert_eq!(slot::<8>(-9), 7);
        for t in -1000i64..1000 {
            assert_eq!(slot::<16>(t) as i64, t.rem_euclid(16));
        }
        assert_eq!(slot::<1024>(i64::MAX) as i64, i64::MAX.rem_euclid(1024));
        assert_eq!(slot::<1024>(i64::MIN) as i64, i64::MIN.rem_euclid(1024));
    }
}
