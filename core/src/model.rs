//! The model of SPEC §1: primitives, activations and the linear maps between
//! them and the frames.
//!
//! A [`Primitives`] view borrows the weights of `P` primitives over `D`
//! channels (primitive `p` has `Q_p` frames). Activations of a sequence of `L`
//! frames are laid out primitive by primitive, onset by onset:
//! `a_p(s)` for `s = -(Q_p-1) ..= L-1` sits at
//! [`Primitives::activation_index`]`(p, s, L)`.
//!
//! ```text
//!   ŷ_t = Σ_p Σ_{q=0}^{Q_p-1} a_p(t-q) · w_{p,q}          (reconstruct)
//!   g_p(s) = Σ_{q} <r_{s+q}, w_{p,q}>,  0 ≤ s+q < L        (correlate: Φᵀ r)
//!   c_t = Σ_p Σ_{q} a_p(t-q)                               (coverage)
//! ```
//!
//! These are the building blocks every solver of the crate shares (the batch
//! interior-point solver, the certificate, the streaming encoder).

use crate::real::Real;

/// Why a set of primitives was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ModelError {
    /// The number of channels is zero.
    NoChannels,
    /// Primitive `primitive` has length zero.
    EmptyPrimitive {
        /// Index of the primitive.
        primitive: usize,
    },
    /// The stride between primitives is shorter than the longest primitive.
    StrideTooShort {
        /// Given stride, in scalars.
        stride: usize,
        /// Stride needed: `max Q_p · D`.
        needed: usize,
    },
    /// `weights.len()` is not `P · stride`.
    WeightsLength {
        /// Expected number of scalars.
        expected: usize,
        /// Given number of scalars.
        actual: usize,
    },
    /// A weight is NaN or infinite.
    NonFiniteWeight {
        /// Primitive of the weight.
        primitive: usize,
        /// Frame of the weight within the primitive.
        frame: usize,
        /// Channel of the weight.
        channel: usize,
    },
}

impl core::fmt::Display for ModelError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            ModelError::NoChannels => write!(f, "a dictionary needs at least one channel"),
            ModelError::EmptyPrimitive { primitive } => {
                write!(f, "primitive {primitive} has no frames")
            }
            ModelError::StrideTooShort { stride, needed } => {
                write!(f, "primitive stride {stride} is shorter than {needed}")
            }
            ModelError::WeightsLength { expected, actual } => {
                write!(f, "expected {expected} weights, got {actual}")
            }
            ModelError::NonFiniteWeight {
                primitive,
                frame,
                channel,
            } => write!(
                f,
                "weight of primitive {primitive}, frame {frame}, channel {channel} is not finite"
            ),
        }
    }
}

impl core::error::Error for ModelError {}

/// A borrowed, validated set of primitives: `P` primitives, primitive `p` of
/// `Q_p` frames of `D` channels.
///
/// Weight `w_{p,q}[d]` is `weights[p * stride + q * D + d]`; the scalars past
/// `Q_p · D` in each primitive's stride are ignored (padding).
///
/// # Examples
/// ```
/// use stprim_core::model::Primitives;
/// // Two primitives over one channel: lengths 2 and 1, stride 2.
/// let w = [1.0f64, 2.0, 5.0, 0.0];
/// let prims = Primitives::new(1, &[2, 1], &w, 2).unwrap();
/// assert_eq!(prims.column(0, 1), &[2.0]);
/// assert_eq!(prims.activation_len(10), (10 + 1) + 10);
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Primitives<'a, T> {
    channels: usize,
    lengths: &'a [usize],
    weights: &'a [T],
    stride: usize,
}

impl<'a, T: Real> Primitives<'a, T> {
    /// Validates and wraps primitives: `D = channels`, `Q_p = lengths[p]`.
    pub fn new(
        channels: usize,
        lengths: &'a [usize],
        weights: &'a [T],
        stride: usize,
    ) -> Result<Self, ModelError> {
        if channels == 0 {
            return Err(ModelError::NoChannels);
        }
        let mut longest = 0;
        for (primitive, &q) in lengths.iter().enumerate() {
            if q == 0 {
                return Err(ModelError::EmptyPrimitive { primitive });
            }
            longest = longest.max(q);
        }
        let needed = longest.saturating_mul(channels);
        if stride < needed {
            return Err(ModelError::StrideTooShort { stride, needed });
        }
        let expected = lengths.len().saturating_mul(stride);
        if weights.len() != expected {
            return Err(ModelError::WeightsLength {
                expected,
                actual: weights.len(),
            });
        }
        for (primitive, &q) in lengths.iter().enumerate() {
            let base = primitive * stride;
            for (k, w) in weights[base..base + q * channels].iter().enumerate() {
                if !w.is_finite() {
                    return Err(ModelError::NonFiniteWeight {
                        primitive,
                        frame: k / channels,
                        channel: k % channels,
                    });
                }
            }
        }
        Ok(Primitives {
            channels,
            lengths,
            weights,
            stride,
        })
    }

    /// Wraps primitives already known to be valid (e.g. from a parsed blob).
    pub(crate) fn from_validated(
        channels: usize,
        lengths: &'a [usize],
        weights: &'a [T],
        stride: usize,
    ) -> Self {
        debug_assert!(Self::new(channels, lengths, weights, stride).is_ok());
        Primitives {
            channels,
            lengths,
            weights,
            stride,
        }
    }

    /// Number of channels `D`.
    #[inline]
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Number of primitives `P`.
    #[inline]
    pub fn count(&self) -> usize {
        self.lengths.len()
    }

    /// Lengths `Q_p` of all primitives.
    #[inline]
    pub fn lengths(&self) -> &'a [usize] {
        self.lengths
    }

    /// Length `Q_p` of primitive `p`.
    #[inline]
    pub fn length(&self, p: usize) -> usize {
        self.lengths[p]
    }

    /// Length of the longest primitive (0 without primitives).
    pub fn max_length(&self) -> usize {
        self.lengths.iter().copied().max().unwrap_or(0)
    }

    /// Frame `q` of primitive `p`: `w_{p,q}`, `D` scalars.
    #[inline]
    pub fn column(&self, p: usize, q: usize) -> &'a [T] {
        let start = p * self.stride + q * self.channels;
        &self.weights[start..start + self.channels]
    }

    /// Frames `0..Q_p` of primitive `p`, `Q_p · D` scalars, frame-major.
    #[inline]
    pub fn primitive(&self, p: usize) -> &'a [T] {
        let start = p * self.stride;
        &self.weights[start..start + self.lengths[p] * self.channels]
    }

    /// Number of onsets of primitive `p` over `frames` frames: `L + Q_p - 1`.
    #[inline]
    pub fn onsets(&self, p: usize, frames: usize) -> usize {
        frames + self.lengths[p] - 1
    }

    /// Number of activations over `frames` frames: `Σ_p (L + Q_p - 1)`.
    pub fn activation_len(&self, frames: usize) -> usize {
        (0..self.count()).map(|p| self.onsets(p, frames)).sum()
    }

    /// Index of the first activation of primitive `p` (onset `-(Q_p-1)`).
    pub fn activation_offset(&self, p: usize, frames: usize) -> usize {
        (0..p).map(|k| self.onsets(k, frames)).sum()
    }

    /// Index of `a_p(s)`; `s` must lie in `-(Q_p-1) ..= L-1`.
    #[inline]
    pub fn activation_index(&self, p: usize, onset: isize, frames: usize) -> usize {
        let first = 1 - self.lengths[p] as isize;
        self.activation_offset(p, frames) + (onset - first) as usize
    }

    /// First onset of primitive `p`: `-(Q_p - 1)`.
    #[inline]
    pub fn first_onset(&self, p: usize) -> isize {
        1 - self.lengths[p] as isize
    }

    /// `out = ŷ`, the reconstruction of `frames` frames (`L · D` scalars,
    /// frame-major) from `activations`. Zero activations cost nothing.
    pub fn reconstruct(&self, activations: &[T], out: &mut [T]) {
        let d = self.channels;
        let frames = out.len() / d;
        out.iter_mut().for_each(|v| *v = T::ZERO);
        let mut offset = 0;
        for p in 0..self.count() {
            let q_len = self.lengths[p];
            let first = self.first_onset(p);
            let acts = &activations[offset..offset + self.onsets(p, frames)];
            for (k, &a) in acts.iter().enumerate() {
                if a == T::ZERO {
                    continue;
                }
                let s = first + k as isize;
                let q_lo = (-s).max(0) as usize;
                let q_hi = q_len.min((frames as isize - s) as usize);
                if q_lo >= q_hi {
                    continue;
                }
                // The support's frames and the primitive's columns are both
                // contiguous, frame-major: one update over the whole span.
                let t_lo = (s + q_lo as isize) as usize;
                let w = &self.primitive(p)[q_lo * d..q_hi * d];
                for (o, &wv) in out[t_lo * d..(t_lo + q_hi - q_lo) * d].iter_mut().zip(w) {
                    *o += a * wv;
                }
            }
            offset += acts.len();
        }
    }

    /// `out = Φᵀ r`: the correlation of a residual (`L · D` scalars) with
    /// every shifted primitive, in the activation layout.
    pub fn correlate(&self, residual: &[T], out: &mut [T]) {
        let frames = residual.len() / self.channels;
        let mut offset = 0;
        for p in 0..self.count() {
            let first = self.first_onset(p);
            let n = self.onsets(p, frames);
            for (k, o) in out[offset..offset + n].iter_mut().enumerate() {
                *o = self.correlation(residual, p, first + k as isize);
            }
            offset += n;
        }
    }

    /// `(Φᵀ r)_p(s)`: the correlation of a residual (`L · D` scalars) with
    /// primitive `p` at onset `s`, over the frames of the sequence it covers.
    #[inline]
    pub fn correlation(&self, residual: &[T], p: usize, s: isize) -> T {
        let d = self.channels;
        let frames = residual.len() / d;
        let q_lo = (-s).max(0) as usize;
        let q_hi = self.lengths[p].min((frames as isize - s).max(0) as usize);
        let mut acc = T::ZERO;
        if q_lo >= q_hi || d == 0 {
            return acc;
        }
        let t_lo = (s + q_lo as isize) as usize;
        let r = &residual[t_lo * d..(t_lo + q_hi - q_lo) * d];
        let w = &self.primitive(p)[q_lo * d..q_hi * d];
        // One frame at a time, as the sum is defined (its rounding is the
        // solver's).
        for (rt, wq) in r.chunks_exact(d).zip(w.chunks_exact(d)) {
            acc += dot(rt, wq);
        }
        acc
    }

    /// `out[t] = c_t`, the coverage of every frame (`out.len()` = `L`).
    pub fn coverage(&self, activations: &[T], out: &mut [T]) {
        let frames = out.len();
        out.iter_mut().for_each(|v| *v = T::ZERO);
        let mut offset = 0;
        for p in 0..self.count() {
            let q_len = self.lengths[p];
            let n = self.onsets(p, frames);
            let acts = &activations[offset..offset + n];
            // c_t gets a_p(s) for s in t-Q_p+1 ..= t, which in this layout is
            // the window acts[t .. t+Q_p]: a running sum.
            let mut window = T::ZERO;
            for &a in &acts[..q_len - 1] {
                window += a;
            }
            for (t, c) in out.iter_mut().enumerate() {
                window += acts[t + q_len - 1];
                *c += window;
                window -= acts[t];
            }
            offset += n;
        }
    }

    /// `out = Aᵀ v` for the coverage operator `A`: activation `a_p(s)` gets
    /// `Σ v_t` over the frames it covers. `prefix` needs `L + 1` scalars.
    pub fn coverage_adjoint(&self, v: &[T], prefix: &mut [T], out: &mut [T]) {
        let frames = v.len();
        prefix_sums(v, prefix);
        let mut offset = 0;
        for p in 0..self.count() {
            let first = self.first_onset(p);
            let q_len = self.lengths[p] as isize;
            let n = self.onsets(p, frames);
            for (k, o) in out[offset..offset + n].iter_mut().enumerate() {
                let s = first + k as isize;
                let lo = s.max(0) as usize;
                let hi = (s + q_len).min(frames as isize) as usize;
                *o = prefix[hi] - prefix[lo];
            }
            offset += n;
        }
    }
}

/// `prefix[k] = Σ_{t<k} v_t`, `prefix.len() = v.len() + 1`.
pub(crate) fn prefix_sums<T: Real>(v: &[T], prefix: &mut [T]) {
    let mut acc = T::ZERO;
    prefix[0] = T::ZERO;
    for (p, &x) in prefix[1..].iter_mut().zip(v) {
        acc += x;
        *p = acc;
    }
}

/// The partial sums of [`dot`]: term `k` goes to lane `k % DOT_LANES`, the
/// last `len % DOT_LANES` terms to a tail.
pub(crate) const DOT_LANES: usize = 8;

/// Inner product of two equally long slices.
///
/// Eight independent partial sums let the compiler use SIMD lanes (a single
/// running sum is a serial dependency chain); the result is deterministic.
#[inline]
pub fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [T::ZERO; DOT_LANES];
    let mut ca = a.chunks_exact(DOT_LANES);
    let mut cb = b.chunks_exact(DOT_LANES);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for k in 0..DOT_LANES {
            acc[k] += x[k] * y[k];
        }
    }
    let mut tail = T::ZERO;
    for (&x, &y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// `½ Σ_t m_t ||y_t − ŷ_t||²` given the reconstruction `yhat`; `mask[t]` is
/// `false` for a missing frame.
pub fn masked_half_sq_error<T: Real>(
    frames: &[T],
    yhat: &[T],
    mask: Option<&[bool]>,
    channels: usize,
) -> T {
    let mut acc = T::ZERO;
    for (t, (y, r)) in frames
        .chunks_exact(channels)
        .zip(yhat.chunks_exact(channels))
        .enumerate()
    {
        if mask.is_some_and(|m| !m[t]) {
            continue;
        }
        for (&a, &b) in y.iter().zip(r) {
            let e = a - b;
            acc += e * e;
        }
    }
    acc * T::of(0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `ŷ` and `Φᵀr` one frame of one support at a time, as SPEC §1
    /// writes them: the sums the whole-span forms must reproduce bit for bit.
    fn per_column(
        prims: &Primitives<'_, f64>,
        a: &[f64],
        r: &[f64],
        frames: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let d = prims.channels();
        let mut yhat = vec![0.0; frames * d];
        let mut corr = vec![0.0; a.len()];
        let mut offset = 0;
        for p in 0..prims.count() {
            for k in 0..prims.onsets(p, frames) {
                let s = prims.first_onset(p) + k as isize;
                for q in 0..prims.length(p) {
                    let t = s + q as isize;
                    if t < 0 || t >= frames as isize {
                        continue;
                    }
                    let t = t as usize;
                    let w = prims.column(p, q);
                    if a[offset + k] != 0.0 {
                        for (o, &wv) in yhat[t * d..(t + 1) * d].iter_mut().zip(w) {
                            *o += a[offset + k] * wv;
                        }
                    }
                    corr[offset + k] += dot(&r[t * d..(t + 1) * d], w);
                }
            }
            offset += prims.onsets(p, frames);
        }
        (yhat, corr)
    }

    #[test]
    fn whole_span_reconstruction_and_correlation_are_the_per_frame_sums_bit_for_bit() {
        let mut state = 7u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        // Channels below, at and above the dot product's lanes; primitives
        // longer than the sequence; onsets before its start and past its end.
        for (d, lengths, frames) in [
            (3, vec![5, 2], 20),
            (8, vec![7, 4, 9], 30),
            (10, vec![12], 9),
            (17, vec![3, 6], 14),
        ] {
            let stride = lengths.iter().max().unwrap() * d + 1;
            let weights: Vec<f64> = (0..lengths.len() * stride).map(|_| next()).collect();
            let prims = Primitives::new(d, &lengths, &weights, stride).unwrap();
            let n: usize = (0..lengths.len()).map(|p| prims.onsets(p, frames)).sum();
            let a: Vec<f64> = (0..n)
                .map(|_| {
                    let v = next();
                    if v < 0.0 {
                        0.0
                    } else {
                        v
                    }
                })
                .collect();
            let r: Vec<f64> = (0..frames * d).map(|_| next()).collect();
            let (yhat_ref, corr_ref) = per_column(&prims, &a, &r, frames);
            let mut yhat = vec![f64::NAN; frames * d];
            prims.reconstruct(&a, &mut yhat);
            let mut corr = vec![f64::NAN; n];
            prims.correlate(&r, &mut corr);
            let same =
                |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(u, v)| u.to_bits() == v.to_bits());
            assert!(same(&yhat, &yhat_ref), "D {d}: reconstructions differ");
            assert!(same(&corr, &corr_ref), "D {d}: correlations differ");
        }
    }
}
