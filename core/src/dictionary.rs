//! A fixed-capacity dictionary for devices: shapes in const generics, loaded
//! from a [`blob`](crate::blob), immutable once loaded.
//!
//! `Dictionary<D, P, Q, M>` holds exactly `D` channels, up to `P` primitives
//! of up to `Q` frames each, and (optionally) a projection from exactly `M`
//! raw channels. All storage is inline: `4·(P·Q·D + M + M·D)` bytes plus a
//! few words.

use crate::blob::{BlobError, BlobView, Dimension};
use crate::model::Primitives;

/// Why a raw frame could not be projected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ProjectError {
    /// The dictionary stores no preprocessing.
    NoPreprocessing,
    /// The frame does not have `M` values.
    WrongLength {
        /// Values expected.
        expected: usize,
        /// Values given.
        actual: usize,
    },
    /// A raw value is NaN or infinite.
    NonFinite {
        /// Raw channel.
        channel: usize,
    },
}

/// A dictionary with capacity in its type.
///
/// # Examples
/// ```
/// use stprim_core::blob::write;
/// use stprim_core::dictionary::Dictionary;
/// use stprim_core::model::Primitives;
/// let prims = Primitives::new(2, &[3], &[0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0], 6).unwrap();
/// let mut blob = [0u8; 128];
/// let n = write(&prims, None, 1.3, 1.0, &mut blob).unwrap();
/// let mut dict = Dictionary::<2, 4, 8, 0>::new();
/// dict.load(&blob[..n]).unwrap();
/// assert_eq!(dict.primitives().count(), 1);
/// assert_eq!(dict.primitives().column(0, 2), &[4.0, 5.0]);
/// ```
#[derive(Debug, Clone)]
pub struct Dictionary<const D: usize, const P: usize, const Q: usize, const M: usize> {
    weights: [[[f32; D]; Q]; P],
    lengths: [usize; P],
    count: usize,
    mean: [f32; M],
    basis: [[f32; D]; M],
    preprocessing: bool,
    delta: f32,
    scale: f32,
    crc: u32,
}

impl<const D: usize, const P: usize, const Q: usize, const M: usize> Default
    for Dictionary<D, P, Q, M>
{
    fn default() -> Self {
        Self::new()
    }
}

impl<const D: usize, const P: usize, const Q: usize, const M: usize> Dictionary<D, P, Q, M> {
    /// An empty dictionary (no primitives), δ = 1.
    pub const fn new() -> Self {
        Dictionary {
            weights: [[[0.0; D]; Q]; P],
            lengths: [1; P],
            count: 0,
            mean: [0.0; M],
            basis: [[0.0; D]; M],
            preprocessing: false,
            delta: 1.0,
            scale: 1.0,
            crc: 0,
        }
    }

    /// Replaces the contents with a blob's. On error nothing changes.
    pub fn load(&mut self, bytes: &[u8]) -> Result<(), BlobError> {
        let blob = BlobView::parse(bytes)?;
        if blob.channels() != D {
            return Err(BlobError::OverCapacity {
                what: Dimension::Channels,
                value: blob.channels(),
                capacity: D,
            });
        }
        if blob.primitive_count() > P {
            return Err(BlobError::OverCapacity {
                what: Dimension::Primitives,
                value: blob.primitive_count(),
                capacity: P,
            });
        }
        for p in 0..blob.primitive_count() {
            if blob.length(p) > Q {
                return Err(BlobError::OverCapacity {
                    what: Dimension::Length,
                    value: blob.length(p),
                    capacity: Q,
                });
            }
        }
        if blob.has_preprocessing() && blob.raw_channels() != M {
            return Err(BlobError::OverCapacity {
                what: Dimension::RawChannels,
                value: blob.raw_channels(),
                capacity: M,
            });
        }
        self.weights = [[[0.0; D]; Q]; P];
        self.lengths = [1; P];
        for p in 0..blob.primitive_count() {
            self.lengths[p] = blob.length(p);
            let frames = self.weights[p].iter_mut().flat_map(|f| f.iter_mut());
            for (w, v) in frames.zip(blob.primitive_weights(p)) {
                *w = v;
            }
        }
        self.count = blob.primitive_count();
        self.preprocessing = blob.has_preprocessing();
        for m in 0..M {
            let on = self.preprocessing;
            self.mean[m] = if on { blob.mean(m) } else { 0.0 };
            for d in 0..D {
                self.basis[m][d] = if on { blob.basis(m, d) } else { 0.0 };
            }
        }
        self.delta = blob.delta();
        self.scale = blob.scale();
        self.crc = blob.crc();
        Ok(())
    }

    /// The primitives, as the view every solver takes.
    pub fn primitives(&self) -> Primitives<'_, f32> {
        let flat = self.weights.as_flattened().as_flattened();
        Primitives::from_validated(
            D,
            &self.lengths[..self.count],
            &flat[..self.count * Q * D],
            Q * D,
        )
    }

    /// The default coverage bound δ stored with the dictionary.
    pub fn delta(&self) -> f32 {
        self.delta
    }

    /// RMS of the training data.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// CRC of the blob it was loaded from (0 if never loaded).
    pub fn crc(&self) -> u32 {
        self.crc
    }

    /// Whether raw frames can be projected.
    pub fn has_preprocessing(&self) -> bool {
        self.preprocessing
    }

    /// Projects a raw frame: `out = Bᵀ(raw − mean)`.
    pub fn project(&self, raw: &[f32], out: &mut [f32; D]) -> Result<(), ProjectError> {
        if !self.preprocessing {
            return Err(ProjectError::NoPreprocessing);
        }
        if raw.len() != M {
            return Err(ProjectError::WrongLength {
                expected: M,
                actual: raw.len(),
            });
        }
        if let Some(channel) = raw.iter().position(|v| !v.is_finite()) {
            return Err(ProjectError::NonFinite { channel });
        }
        *out = [0.0; D];
        for ((&x, &mu), row) in raw.iter().zip(&self.mean).zip(&self.basis) {
            let c = x - mu;
            for (o, &b) in out.iter_mut().zip(row) {
                *o += b * c;
            }
        }
        Ok(())
    }
}
