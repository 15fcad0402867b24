//! A fixed-capacity dictionary for devices: shapes in const generics, loaded
//! from a [`blob`], immutable once loaded.
//!
//! `Dictionary<D, P, Q, M>` holds up to `D` channels, `P` primitives of up
//! to `Q` frames each, and (optionally) a projection from up to `M` raw
//! channels. All storage is inline: `4·(P·Q·D + M + M·D)` bytes plus a few
//! words. The actual dimensions are values, read from the blob.

use crate::blob::{
    self, crc32_continue, BlobError, BlobView, Dimension, Layout, Shape, HEADER_LEN,
};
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

impl core::fmt::Display for ProjectError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ProjectError::NoPreprocessing => f.write_str("the dictionary stores no projection"),
            ProjectError::WrongLength { expected, actual } => {
                write!(f, "a raw frame of {actual} values, expected {expected}")
            }
            ProjectError::NonFinite { channel } => {
                write!(f, "raw channel {channel} is not a finite number")
            }
        }
    }
}

impl core::error::Error for ProjectError {}

/// A dictionary with capacity in its type.
///
/// # Examples
/// ```
/// use stprim_core::blob::Contents;
/// use stprim_core::dictionary::Dictionary;
/// use stprim_core::model::Primitives;
/// let prims = Primitives::new(2, &[3], &[0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0], 6).unwrap();
/// let mut blob = [0u8; 128];
/// let contents = Contents { primitives: &prims, preprocessing: None, delta: 1.3, scale: 1.0 };
/// let n = contents.write(&mut blob).unwrap();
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
    /// An empty dictionary: no primitives, no channels, every field zero
    /// (so that a `static` holding one lives in `.bss`, not in flash).
    pub const fn new() -> Self {
        Dictionary {
            weights: [[[0.0; D]; Q]; P],
            lengths: [0; P],
            count: 0,
            channels: 0,
            mean: [0.0; M],
            basis: [[0.0; D]; M],
            raw: 0,
            delta: 0.0,
            scale: 0.0,
            crc: 0,
        }
    }

    /// No primitives are loaded.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    fn check_shape(shape: &Shape) -> Result<(), BlobError> {
        for (what, value, capacity) in [
            (Dimension::Channels, shape.channels, D),
            (Dimension::Primitives, shape.primitives, P),
            (Dimension::RawChannels, shape.raw_channels, M),
        ] {
            if value > capacity {
                return Err(BlobError::OverCapacity {
                    what,
                    value,
                    capacity,
                });
            }
        }
        Ok(())
    }

    fn check_length(q: usize) -> Result<(), BlobError> {
        if q > Q {
            return Err(BlobError::OverCapacity {
                what: Dimension::Length,
                value: q,
                capacity: Q,
            });
        }
        Ok(())
    }

    /// Replaces the contents with a blob's. On error nothing changes.
    pub fn load(&mut self, bytes: &[u8]) -> Result<(), BlobError> {
        let blob = BlobView::parse(bytes)?;
        Self::check_shape(&Shape {
            channels: blob.channels(),
            primitives: blob.primitive_count(),
            raw_channels: blob.raw_channels(),
            weights_at: 0,
        })?;
        for p in 0..blob.primitive_count() {
            Self::check_length(blob.length(p))?;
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

    /// Starts replacing the contents, in place, with a blob of `len` bytes
    /// that will arrive in pieces ([`upload_chunk`](Self::upload_chunk)).
    /// The dictionary is empty from now until
    /// [`finish_upload`](Self::finish_upload) succeeds; after an error its
    /// contents are undefined (but valid to drop or to [`load`](Self::load)
    /// over).
    pub fn begin_upload(&mut self, len: usize) -> Upload {
        self.count = 0;
        self.crc = 0;
        Upload {
            len,
            ..Upload::NONE
        }
    }

    /// Takes the next bytes of an upload; they must follow the bytes taken
    /// before. Checks everything a blob's bytes can be checked for as soon
    /// as they arrive (the CRC at [`finish_upload`](Self::finish_upload)).
    pub fn upload_chunk(&mut self, upload: &mut Upload, data: &[u8]) -> Result<(), BlobError> {
        if upload.received + data.len() > upload.len {
            return Err(BlobError::TrailingBytes {
                expected: upload.len,
                actual: upload.received + data.len(),
            });
        }
        let crc_at = upload.len.saturating_sub(4);
        let before_crc = crc_at.saturating_sub(upload.received).min(data.len());
        upload.crc = crc32_continue(upload.crc, &data[..before_crc]);
        for &b in data {
            upload.partial[upload.received % 4] = b;
            upload.received += 1;
            if upload.received.is_multiple_of(4) {
                self.upload_word(upload, upload.received - 4, upload.partial)?;
            }
        }
        Ok(())
    }

    fn upload_word(&mut self, up: &mut Upload, at: usize, word: [u8; 4]) -> Result<(), BlobError> {
        let value = f32::from_le_bytes(word);
        if at < HEADER_LEN {
            up.header[at..at + 4].copy_from_slice(&word);
            if at + 4 == HEADER_LEN {
                let pre = blob::preamble(&up.header)?;
                if pre.declared != up.len {
                    return Err(BlobError::SizeMismatch {
                        implied: up.len,
                        declared: pre.declared,
                    });
                }
                let shape = blob::shape(&up.header, pre)?;
                Self::check_shape(&shape)?;
                up.scalars = blob::scalars(&up.header)?;
                self.channels = shape.channels;
                self.raw = 0;
                up.shape = shape;
                up.has_shape = true;
            }
        } else if up.has_shape {
            let shape = up.shape;
            if at < shape.weights_at {
                let q = blob::length(u32::from_le_bytes(word), at)?;
                Self::check_length(q)?;
                let p = (at - HEADER_LEN) / 4;
                *self
                    .lengths
                    .get_mut(p)
                    .ok_or(BlobError::BadDimension { offset: at })? = q;
                up.frames += q;
            } else if up.has_layout {
                let layout = up.layout;
                if at < layout.mean_at {
                    let v = blob::value(value, at)?;
                    let (mut p, mut k) = up.cursor;
                    while k >= self.lengths.get(p).copied().unwrap_or(0) * shape.channels {
                        p += 1;
                        k = 0;
                        if p >= shape.primitives {
                            return Err(BlobError::SizeMismatch {
                                implied: at,
                                declared: up.len,
                            });
                        }
                    }
                    let region = self
                        .weights
                        .get_mut(p)
                        .ok_or(BlobError::BadValue { offset: at })?
                        .as_flattened_mut();
                    *region
                        .get_mut(k)
                        .ok_or(BlobError::BadValue { offset: at })? = v;
                    up.cursor = (p, k + 1);
                } else if at < layout.basis_at {
                    let v = blob::value(value, at)?;
                    let m = (at - layout.mean_at) / 4;
                    *self
                        .mean
                        .get_mut(m)
                        .ok_or(BlobError::BadValue { offset: at })? = v;
                } else if at < layout.end - 4 {
                    let v = blob::value(value, at)?;
                    let k = (at - layout.basis_at) / 4;
                    let basis = self.basis.as_flattened_mut();
                    *basis.get_mut(k).ok_or(BlobError::BadValue { offset: at })? = v;
                } else {
                    up.stored_crc = u32::from_le_bytes(word);
                }
            }
        }
        // The lengths are complete once the word before the weights is in
        // (at once for a blob of no primitives).
        if up.has_shape && !up.has_layout && at + 4 == up.shape.weights_at {
            up.layout = blob::layout(up.shape, up.frames, up.len)?;
            up.has_layout = true;
            self.weights = [[[0.0; D]; Q]; P];
            self.mean = [0.0; M];
            self.basis = [[0.0; D]; M];
        }
        Ok(())
    }

    /// Completes an upload: checks that every byte arrived and the CRC,
    /// then makes the dictionary usable.
    pub fn finish_upload(&mut self, upload: &Upload) -> Result<(), BlobError> {
        if upload.received < upload.len || !upload.has_layout {
            return Err(BlobError::Truncated {
                expected: upload.len.max(HEADER_LEN + 4),
                actual: upload.received,
            });
        }
        let shape = upload.shape;
        let computed = upload.crc;
        if computed != upload.stored_crc {
            return Err(BlobError::CrcMismatch {
                stored: upload.stored_crc,
                computed,
            });
        }
        self.count = shape.primitives;
        self.channels = shape.channels;
        self.raw = shape.raw_channels;
        (self.delta, self.scale) = upload.scalars;
        self.crc = computed;
        Ok(())
    }

    /// The primitives, as the view every solver takes.
    pub fn primitives(&self) -> Primitives<'_, f32> {
        let flat = self.weights.as_flattened().as_flattened();
        // An empty dictionary has no channels; a view needs at least one.
        Primitives::from_validated(
            self.channels.max(1),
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

/// An upload in progress (see [`Dictionary::begin_upload`]).
#[derive(Clone, Copy)]
pub struct Upload {
    len: usize,
    received: usize,
    partial: [u8; 4],
    header: [u8; HEADER_LEN],
    shape: Shape,
    has_shape: bool,
    layout: Layout,
    has_layout: bool,
    frames: usize,
    // (primitive, index in its packed region) of the next weight.
    cursor: (usize, usize),
    scalars: (f32, f32),
    stored_crc: u32,
    // CRC-32 of the bytes before the stored CRC, so far.
    crc: u32,
}

impl Upload {
    // All zero (no Option niches), so that a device holding one in a
    // `static` keeps it in `.bss`.
    pub(crate) const NONE: Upload = Upload {
        len: 0,
        received: 0,
        partial: [0; 4],
        header: [0; HEADER_LEN],
        shape: Shape {
            channels: 0,
            primitives: 0,
            raw_channels: 0,
            weights_at: 0,
        },
        has_shape: false,
        layout: Layout {
            mean_at: 0,
            basis_at: 0,
            end: 0,
        },
        has_layout: false,
        frames: 0,
        cursor: (0, 0),
        scalars: (0.0, 0.0),
        stored_crc: 0,
        crc: 0,
    };

    /// Bytes taken so far.
    pub fn received(&self) -> usize {
        self.received
    }

    /// Bytes the upload declared.
    pub fn len(&self) -> usize {
        self.len
    }

    /// The upload declared no bytes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl core::fmt::Debug for Upload {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Upload")
            .field("len", &self.len)
            .field("received", &self.received)
            .finish_non_exhaustive()
    }
}
