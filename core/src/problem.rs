//! One activation problem of SPEC §2: a dictionary, frames, a mask and the
//! coverage bound, and the checks every solver relies on.
//!
//! ```text
//! minimize_a  ½ Σ_t m_t ||y_t − ŷ_t||²
//! subject to  0 ≤ a_p(s) ≤ 1,   c_t(a) = Σ_p Σ_q a_p(t−q) ≤ δ  (t = 0..L-1)
//! ```

use crate::model::Primitives;
use crate::real::Real;

/// Why a problem was not solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum InputError {
    /// `frames.len()` is not a multiple of the channel count.
    FramesLength {
        /// Number of scalars given.
        len: usize,
        /// Channels `D`.
        channels: usize,
    },
    /// The mask does not have one entry per frame.
    MaskLength {
        /// Frames `L`.
        expected: usize,
        /// Entries given.
        actual: usize,
    },
    /// A frame value is NaN or infinite.
    NonFiniteFrame {
        /// Frame index `t`.
        frame: usize,
        /// Channel.
        channel: usize,
    },
    /// The frames' energy `Σ y²` overflows from this frame on: the
    /// objective would not be a number.
    EnergyOverflow {
        /// Frame index `t`.
        frame: usize,
    },
    /// δ is negative, NaN or infinite.
    BadDelta,
    /// The activation buffer does not have `Σ_p (L + Q_p − 1)` entries.
    ActivationsLength {
        /// Entries needed.
        expected: usize,
        /// Entries given.
        actual: usize,
    },
    /// A workspace buffer is shorter than [`Problem::workspace_len`].
    WorkspaceTooSmall {
        /// Scalars needed.
        reals: usize,
        /// Indices needed.
        indices: usize,
    },
    /// A sequence with no frames.
    NoFrames,
}

impl core::fmt::Display for InputError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            InputError::FramesLength { len, channels } => write!(
                f,
                "{len} frame values are not a whole number of {channels}-channel frames"
            ),
            InputError::MaskLength { expected, actual } => {
                write!(
                    f,
                    "mask has {actual} entries, expected one per frame ({expected})"
                )
            }
            InputError::NonFiniteFrame { frame, channel } => {
                write!(f, "frame {frame}, channel {channel} is not a finite number")
            }
            InputError::EnergyOverflow { frame } => write!(
                f,
                "the frames' energy Σ y² overflows at frame {frame}: values too large to fit"
            ),
            InputError::BadDelta => write!(f, "the coverage bound δ must be finite and ≥ 0"),
            InputError::ActivationsLength { expected, actual } => {
                write!(
                    f,
                    "activation buffer has {actual} entries, expected {expected}"
                )
            }
            InputError::WorkspaceTooSmall { reals, indices } => write!(
                f,
                "workspace too small: needs {reals} scalars and {indices} indices"
            ),
            InputError::NoFrames => write!(f, "the sequence has no frames"),
        }
    }
}

impl core::error::Error for InputError {}

/// One activation problem (SPEC §2).
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a, T> {
    /// The dictionary.
    pub primitives: Primitives<'a, T>,
    /// `L` frames of `D` channels, frame-major (`L · D` scalars).
    pub frames: &'a [T],
    /// `mask[t] == false` marks frame `t` as missing; `None`: all observed.
    pub mask: Option<&'a [bool]>,
    /// The coverage bound δ.
    pub delta: T,
}

impl<'a, T: Real> Problem<'a, T> {
    /// Number of frames `L`.
    pub fn frame_count(&self) -> usize {
        self.frames.len() / self.primitives.channels()
    }

    /// Number of activations `n = Σ_p (L + Q_p − 1)`.
    pub fn activation_len(&self) -> usize {
        self.primitives.activation_len(self.frame_count())
    }

    /// Checks everything [`solve`](crate::solver::solve) relies on.
    pub fn validate(&self) -> Result<(), InputError> {
        let d = self.primitives.channels();
        if !self.frames.len().is_multiple_of(d) {
            return Err(InputError::FramesLength {
                len: self.frames.len(),
                channels: d,
            });
        }
        let l = self.frames.len() / d;
        if l == 0 {
            return Err(InputError::NoFrames);
        }
        if let Some(m) = self.mask {
            if m.len() != l {
                return Err(InputError::MaskLength {
                    expected: l,
                    actual: m.len(),
                });
            }
        }
        if let Some(k) = self.frames.iter().position(|v| !v.is_finite()) {
            return Err(InputError::NonFiniteFrame {
                frame: k / d,
                channel: k % d,
            });
        }
        let mut energy = T::ZERO;
        for (t, y) in self.frames.chunks_exact(d).enumerate() {
            for &v in y {
                energy += v * v;
            }
            if !energy.is_finite() {
                return Err(InputError::EnergyOverflow { frame: t });
            }
        }
        if !(self.delta.is_finite() && self.delta >= T::ZERO) {
            return Err(InputError::BadDelta);
        }
        Ok(())
    }

    pub(crate) fn observed(&self, t: usize) -> bool {
        self.mask.is_none_or(|m| m[t])
    }
}
