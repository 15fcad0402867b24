//! A fixed-capacity dictionary for devices: shapes in const generics, loaded
//! from a [`blob`](crate::blob), immutable once loaded.
//!
//! `Dictionary<D, P, Q, M>` holds up to `D` channels, `P` primitives of up
//! to `Q` frames each, and (optionally) a projection from up to `M` raw
//! channels. All storage is inline: `4·(P·Q·D + M + M·D)` bytes plus a few
//! words. The actual dimensions are values, read from the blob.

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
    // Per primitive a region of Q·D scalars; its columns are packed at a
    // stride of `channels` (the inner arrays only size the region).
    weights: [[[f32; D]; Q]; P],
    lengths: [usize; P],
    count: usize,
    channels: usize,
    mean: [f32; M],
    // Packed the same way: entry (m, d) at m · channels + d.
    basis: [[f32; D]; M],
    raw: usize,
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
            channels: D,
            mean: [0.0; M],
            basis: [[0.0; D]; M],
            raw: 0,
            delta: 1.0,
            scale: 1.0,
            crc: 0,
        }
    }

    /// Replaces the contents with a blob's. On error nothing changes.
    pub fn load(&mut self, bytes: &[u8]) -> Result<(), BlobError> {
        let blob = BlobView::parse(bytes)?;
        if blob.channels() > D {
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
        if blob.raw_channels() > M {
            return Err(BlobError::OverCapacity {
                what: Dimension::RawChannels,
                value: blob.raw_channels(),
                capacity: M,
            });
        }
        let d = blob.channels();
        self.weights = [[[0.0; D]; Q]; P];
        self.lengths = [1; P];
        for p in 0..blob.primitive_count() {
            self.lengths[p] = blob.length(p);
            let region = self.weights[p].as_flattened_mut();
            for (w, v) in region.iter_mut().zip(blob.primitive_weights(p)) {
                *w = v;
            }
        }
        self.count = blob.primitive_count();
        self.channels = d;
        self.raw = blob.raw_channels();
        self.mean = [0.0; M];
        self.basis = [[0.0; D]; M];
        let basis = self.basis.as_flattened_mut();
        for m in 0..self.raw {
            self.mean[m] = blob.mean(m);
            for c in 0..d {
                basis[m * d + c] = blob.basis(m, c);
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
            self.channels,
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

    /// Channels `D` of the frames the dictionary encodes.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Raw channels `M` of the stored projection (0 without one).
    pub fn raw_channels(&self) -> usize {
        self.raw
    }

    /// Whether raw frames can be projected.
    pub fn has_preprocessing(&self) -> bool {
        self.raw > 0
    }

    /// Projects a raw frame of `M` values: `out[..D] = Bᵀ(raw − mean)`.
    pub fn project(&self, raw: &[f32], out: &mut [f32; D]) -> Result<(), ProjectError> {
        if self.raw == 0 {
            return Err(ProjectError::NoPreprocessing);
        }
        if raw.len() != self.raw {
            return Err(ProjectError::WrongLength {
                expected: self.raw,
                actual: raw.len(),
            });
        }
        if let Some(channel) = raw.iter().position(|v| !v.is_finite()) {
            return Err(ProjectError::NonFinite { channel });
        }
        let d = self.channels;
        *out = [0.0; D];
        let basis = self.basis.as_flattened();
        for (m, (&x, &mu)) in raw.iter().zip(&self.mean).enumerate() {
            let c = x - mu;
            for (o, &b) in out[..d].iter_mut().zip(&basis[m * d..(m + 1) * d]) {
                *o += b * c;
            }
        }
        Ok(())
    }
}
