//! How an encoder is set up ([`StreamConfig`], its defaults) and why it
//! refuses a configuration or a frame ([`StreamError`]).

use crate::dictionary::{Dictionary, ProjectError};

/// Run-time settings of a [`StreamEncoder`](super::StreamEncoder).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StreamConfig {
    /// Latency `Λ` in frames: an activation is final once its onset is more
    /// than `Λ` frames old. Needs `Λ + max Q_p ≤ N`.
    pub latency: usize,
    /// Working-set iterations per frame at most (the frame's optimum is
    /// usually reached in one or two; what is left carries over).
    pub iterations: usize,
    /// Exact gradients of activations on a bound recomputed each frame, in
    /// rotation over the live ones (the new frames' data terms keep them
    /// exact in between; the moves of the free set do not).
    pub pricing: usize,
    /// Price with certified bounds: every activation on a bound whose
    /// gradient could violate optimality gets its exact gradient, so that a
    /// frame ends at its receding-horizon optimum (or is counted
    /// unfinished). Costs a correlation of the window on most frames.
    pub certify: bool,
    /// Occurrences at least this strong are events.
    pub threshold: f32,
    /// Coverage bound δ.
    pub delta: f32,
    /// An occurrence is an event only if at least this fraction of its
    /// support was observed.
    pub min_observed: f32,
    /// Most free activations: the capacity `F` if larger (so that a host
    /// can stop where a device with a smaller `F` stops).
    pub free_limit: usize,
    /// Most frames held at δ: the capacity `H` if larger.
    pub held_limit: usize,
}

impl StreamConfig {
    /// Defaults for a dictionary and a window of `window` frames: the
    /// longest latency the window allows, `Λ = window − max Q_p`,
    /// [`DEFAULT_ITERATIONS`], the live activations' exact gradients
    /// renewed every [`DEFAULT_ROTATION`] frames, threshold 0.5, the
    /// dictionary's δ, events observed at least half, the working set as
    /// large as the encoder's capacities.
    pub fn for_dictionary<const D: usize, const P: usize, const Q: usize, const M: usize>(
        dict: &Dictionary<D, P, Q, M>,
        window: usize,
    ) -> Self {
        let prims = dict.primitives();
        let latency = window.saturating_sub(prims.max_length());
        StreamConfig {
            latency,
            iterations: DEFAULT_ITERATIONS,
            pricing: (prims.count() * (latency + 1)).div_ceil(DEFAULT_ROTATION),
            certify: false,
            free_limit: usize::MAX,
            held_limit: usize::MAX,
            threshold: 0.5,
            delta: dict.delta(),
            min_observed: 0.5,
        }
    }
}

/// Working-set iterations per frame by default.
pub const DEFAULT_ITERATIONS: usize = 6;

/// Frames over which the exact gradients of all live activations are
/// renewed by default.
pub const DEFAULT_ROTATION: usize = 8;

/// Most iterations a stream's end gives the live activations.
pub const FLUSH_ITERATIONS: usize = 4000;

/// The free set's gradients are computed afresh every this many frames.
pub const REFRESH_FRAMES: u64 = 32;

/// Why the encoder refused a configuration or a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum StreamError {
    /// `Λ + max Q_p` exceeds the window capacity `N`.
    LatencyTooLong {
        /// Largest latency the window allows.
        max: usize,
    },
    /// δ, the threshold or the observed fraction is not a finite number
    /// (or δ < 0), or no iterations.
    BadConfig,
    /// The window capacity `N` is not a power of two.
    WindowNotPowerOfTwo,
    /// The dictionary has no primitives.
    EmptyDictionary,
    /// The dictionary's weights are so large that its own sums overflow
    /// `f32` (no frame value would be safe: see [`value_limit`]).
    WeightsTooLarge,
    /// A frame does not have one value per channel.
    WrongLength {
        /// Values expected.
        expected: usize,
        /// Values given.
        actual: usize,
    },
    /// A frame value is NaN or infinite, or so large that the frame's
    /// energy overflows.
    NonFinite {
        /// Channel of the first such value.
        channel: usize,
    },
    /// A frame index not after the previous one.
    OutOfOrder {
        /// Index of the previous frame.
        previous: i64,
        /// Index given.
        index: i64,
    },
    /// The dictionary passed is not the one the encoder was built for.
    DictionaryMismatch,
    /// A raw frame could not be projected.
    Project(ProjectError),
}

impl core::fmt::Display for StreamError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            StreamError::LatencyTooLong { max } => {
                write!(f, "latency too long for the window: at most {max} frames")
            }
            StreamError::BadConfig => f.write_str(
                "bad configuration: δ, the threshold and the observed fraction must be finite (δ ≥ 0), iterations ≥ 1",
            ),
            StreamError::WindowNotPowerOfTwo => f.write_str("the window is not a power of two"),
            StreamError::EmptyDictionary => f.write_str("the dictionary has no primitives"),
            StreamError::WeightsTooLarge => {
                f.write_str("the dictionary's weights are too large for the encoder's f32 arithmetic")
            }
            StreamError::WrongLength { expected, actual } => {
                write!(f, "a frame of {actual} values, expected {expected}")
            }
            StreamError::NonFinite { channel } => write!(
                f,
                "channel {channel} is not a finite number (or is beyond the encoder's value limit)"
            ),
            StreamError::OutOfOrder { previous, index } => {
                write!(f, "frame {index} does not come after frame {previous}")
            }
            StreamError::DictionaryMismatch => {
                f.write_str("not the dictionary the encoder was built for")
            }
            StreamError::Project(e) => write!(f, "cannot project the raw frame: {e}"),
        }
    }
}

impl core::error::Error for StreamError {}

/// Frame values beyond this are always refused: the squared norm of a
/// frame of `D ≤ 2¹⁶` such values, and of its residual, stays finite in
/// `f32`. A dictionary can lower the limit ([`value_limit`]).
pub const MAX_VALUE: f32 = 1e15;

/// The largest frame value an encoder takes with a dictionary whose largest
/// weight is `largest_weight`, `support` values (`max Q · D`) to a
/// primitive and `window` values (`N · D`) in its window, at coverage bound
/// `delta`: a residual is then at most the value plus `delta ·
/// largest_weight` (the coverage bounds the reconstruction), and with a
/// factor of 4 to spare neither the window's squared residuals nor a
/// gradient (a support's weights times residuals) overflows `f32`.
/// Never more than [`MAX_VALUE`]; 0 if the weights alone overflow.
pub fn value_limit(largest_weight: f32, support: usize, window: usize, delta: f32) -> f32 {
    let reconstruction = delta * largest_weight;
    let energy = libm::sqrtf(f32::MAX / (4.0 * window.max(1) as f32));
    let gradient = f32::MAX / (4.0 * support.max(1) as f32 * largest_weight.max(f32::MIN_POSITIVE));
    let limit = energy.min(gradient) - reconstruction;
    if limit.is_finite() && limit > 0.0 {
        limit.min(MAX_VALUE)
    } else {
        0.0
    }
}
