//! The binary dictionary blob: what a device loads (from flash, or over the
//! serial protocol). Parsed and validated without allocation.
//!
//! # Format, version 1
//!
//! All fields little-endian; every section is a whole number of 4-byte words.
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `b"STPD"` |
//! | 4 | 2 | format version, `1` |
//! | 6 | 2 | flags: bit 0 set = preprocessing present; other bits must be 0 |
//! | 8 | 4 | total length of the blob in bytes, CRC included (`u32`) |
//! | 12 | 2 | channels `D` (≥ 1) |
//! | 14 | 2 | primitives `P` (may be 0) |
//! | 16 | 2 | raw channels `M` (≥ 1 with preprocessing, else 0) |
//! | 18 | 2 | reserved, 0 |
//! | 20 | 4 | δ, the default coverage bound for encoding (`f32`, finite, ≥ 0) |
//! | 24 | 4 | scale: RMS of the training data (`f32`, finite, > 0; 1 if unknown) |
//! | 28 | 4·P | lengths `Q_p` (`u32`, ≥ 1) |
//! | … | 4·D·ΣQ_p | weights `w_{p,q}[d]` (`f32`), primitive, then frame, then channel |
//! | … | 4·M | preprocessing mean (`f32`), if flag bit 0 |
//! | … | 4·M·D | projection basis `B[m][d]` (`f32`), raw channel-major, if flag bit 0 |
//! | end−4 | 4 | CRC-32 (ISO-HDLC, the zlib/PNG CRC) of every byte before it |
//!
//! With preprocessing a raw frame `x ∈ R^M` is encoded as `y = Bᵀ(x − mean)`.
//!
//! # Versioning
//!
//! The version is bumped on any change of layout or meaning; a parser
//! accepts only versions it knows ([`BlobError::UnsupportedVersion`]). Bits
//! in `flags` that a parser does not know are rejected, never ignored.
//!
//! # Validation
//!
//! [`BlobView::parse`] checks, in this order: the header is present, magic,
//! version, flags, declared length against the bytes given (truncation or
//! trailing bytes), CRC, dimensions against the declared length, then that
//! every value is finite and in range. After `Ok` no accessor panics for
//! in-range indices.

use crate::model::Primitives;

/// Magic bytes at the start of a blob.
pub const MAGIC: [u8; 4] = *b"STPD";
/// The format version this crate writes and reads.
pub const VERSION: u16 = 1;
/// Flag bit: mean and projection basis are present.
pub const FLAG_PREPROCESSING: u16 = 1;
/// Bytes before the lengths.
pub const HEADER_LEN: usize = 28;

static CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// CRC-32 (ISO-HDLC) of `bytes`, as stored at the end of a blob.
pub fn crc32(bytes: &[u8]) -> u32 {
    CRC32.checksum(bytes)
}

/// CRC-32 of `prefix · bytes` from `crc` = [`crc32`]`(prefix)`: a CRC
/// computed piece by piece, with no state but the value so far.
pub fn crc32_continue(crc: u32, bytes: &[u8]) -> u32 {
    // ISO-HDLC is reflected with all-ones output XOR: the register after
    // `prefix` is `!crc`, and `digest_with_initial` reflects what it is given.
    let mut digest = CRC32.digest_with_initial((!crc).reverse_bits());
    digest.update(bytes);
    digest.finalize()
}

/// Why a blob was rejected; each corruption has its own variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BlobError {
    /// Fewer bytes than a header, or fewer than the header declares.
    Truncated {
        /// Bytes needed.
        expected: usize,
        /// Bytes given.
        actual: usize,
    },
    /// More bytes than the header declares.
    TrailingBytes {
        /// Bytes declared.
        expected: usize,
        /// Bytes given.
        actual: usize,
    },
    /// The first four bytes are not `STPD`.
    BadMagic,
    /// A format version this parser does not know.
    UnsupportedVersion(u16),
    /// Flag bits this parser does not know.
    UnknownFlags(u16),
    /// The stored CRC does not match the contents.
    CrcMismatch {
        /// CRC stored in the blob.
        stored: u32,
        /// CRC of the contents.
        computed: u32,
    },
    /// The dimensions imply a different length than declared.
    SizeMismatch {
        /// Length the dimensions imply.
        implied: usize,
        /// Length declared in the header.
        declared: usize,
    },
    /// A dimension is zero where it must not be (or nonzero where it must
    /// be zero); `offset` is the byte offset of the field.
    BadDimension {
        /// Byte offset of the field.
        offset: usize,
    },
    /// A value is NaN or infinite (or, for δ and scale, out of range);
    /// `offset` is its byte offset.
    BadValue {
        /// Byte offset of the value.
        offset: usize,
    },
    /// A dimension exceeds what the receiving dictionary can hold.
    OverCapacity {
        /// Which dimension.
        what: Dimension,
        /// Value in the blob.
        value: usize,
        /// Capacity of the receiver.
        capacity: usize,
    },
    /// The output buffer is too small to write the blob.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
    },
    /// The dictionary to write does not fit the format (a dimension over
    /// `u16::MAX`, mismatched preprocessing, non-finite δ or scale).
    Unencodable,
}

/// A dimension of a dictionary, for [`BlobError::OverCapacity`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Dimension {
    /// Channels `D`.
    Channels,
    /// Primitives `P`.
    Primitives,
    /// Length `Q_p` of a primitive.
    Length,
    /// Raw channels `M`.
    RawChannels,
}

impl core::fmt::Display for BlobError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            BlobError::Truncated { expected, actual } => {
                write!(f, "truncated: {actual} bytes, expected {expected}")
            }
            BlobError::TrailingBytes { expected, actual } => {
                write!(f, "{actual} bytes, but the header declares {expected}")
            }
            BlobError::BadMagic => write!(f, "not a stprim dictionary blob (bad magic at byte 0)"),
            BlobError::UnsupportedVersion(v) => {
                write!(
                    f,
                    "unsupported blob version {v} at byte 4 (this build reads {VERSION})"
                )
            }
            BlobError::UnknownFlags(v) => write!(f, "unknown flag bits {v:#06x} at byte 6"),
            BlobError::CrcMismatch { stored, computed } => write!(
                f,
                "CRC mismatch: stored {stored:#010x}, contents give {computed:#010x}"
            ),
            BlobError::SizeMismatch { implied, declared } => write!(
                f,
                "dimensions imply {implied} bytes but the header declares {declared}"
            ),
            BlobError::BadDimension { offset } => write!(f, "bad dimension at byte {offset}"),
            BlobError::BadValue { offset } => {
                write!(f, "non-finite or out-of-range value at byte {offset}")
            }
            BlobError::OverCapacity {
                what,
                value,
                capacity,
            } => write!(f, "{what:?} = {value} exceeds the capacity {capacity}"),
            BlobError::BufferTooSmall { needed } => {
                write!(f, "output buffer too small: {needed} bytes needed")
            }
            BlobError::Unencodable => write!(f, "dictionary does not fit the blob format"),
        }
    }
}

impl core::error::Error for BlobError {}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// A validated blob, borrowed.
///
/// # Examples
/// ```
/// use stprim_core::blob::{BlobError, BlobView, Contents};
/// use stprim_core::model::Primitives;
/// let prims = Primitives::new(2, &[2], &[1.0f32, 2.0, 3.0, 4.0], 4).unwrap();
/// let contents = Contents { primitives: &prims, preprocessing: None, delta: 1.3, scale: 1.0 };
/// let mut buf = [0u8; 64];
/// let n = contents.write(&mut buf).unwrap();
/// assert_eq!(n, contents.encoded_len());
/// let blob = BlobView::parse(&buf[..n]).unwrap();
/// assert_eq!(blob.weight(0, 1, 0), 3.0);
/// buf[40] ^= 1;
/// assert!(matches!(BlobView::parse(&buf[..n]), Err(BlobError::CrcMismatch { .. })));
/// ```
#[derive(Debug, Clone, Copy)]
pub struct BlobView<'a> {
    bytes: &'a [u8],
    channels: usize,
    primitives: usize,
    raw_channels: usize,
    weights_at: usize,
    mean_at: usize,
    basis_at: usize,
}

/// Magic, version, flags and declared length: the first 12 bytes.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Preamble {
    pub flags: u16,
    pub declared: usize,
}

/// The dimensions in the header, checked against each other.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Shape {
    pub channels: usize,
    pub primitives: usize,
    pub raw_channels: usize,
    pub weights_at: usize,
}

/// Where each section starts, from the lengths.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Layout {
    pub mean_at: usize,
    pub basis_at: usize,
    pub end: usize,
}

/// Checks magic, version and flags of a header (`header.len() ≥ HEADER_LEN`).
pub(crate) fn preamble(header: &[u8]) -> Result<Preamble, BlobError> {
    if header.len() < HEADER_LEN {
        return Err(BlobError::Truncated {
            expected: HEADER_LEN + 4,
            actual: header.len(),
        });
    }
    if header[..4] != MAGIC {
        return Err(BlobError::BadMagic);
    }
    let version = u16_at(header, 4);
    if version != VERSION {
        return Err(BlobError::UnsupportedVersion(version));
    }
    let flags = u16_at(header, 6);
    if flags & !FLAG_PREPROCESSING != 0 {
        return Err(BlobError::UnknownFlags(flags));
    }
    Ok(Preamble {
        flags,
        declared: u32_at(header, 8) as usize,
    })
}

/// Checks the dimensions of a header whose preamble passed.
pub(crate) fn shape(header: &[u8], pre: Preamble) -> Result<Shape, BlobError> {
    let channels = u16_at(header, 12) as usize;
    let primitives = u16_at(header, 14) as usize;
    let raw_channels = u16_at(header, 16) as usize;
    if channels == 0 {
        return Err(BlobError::BadDimension { offset: 12 });
    }
    if (pre.flags & FLAG_PREPROCESSING != 0) != (raw_channels > 0) {
        return Err(BlobError::BadDimension { offset: 16 });
    }
    if u16_at(header, 18) != 0 {
        return Err(BlobError::BadDimension { offset: 18 });
    }
    let weights_at = HEADER_LEN + 4 * primitives;
    if weights_at + 4 > pre.declared {
        return Err(BlobError::SizeMismatch {
            implied: weights_at + 4,
            declared: pre.declared,
        });
    }
    Ok(Shape {
        channels,
        primitives,
        raw_channels,
        weights_at,
    })
}

/// Checks a primitive length at byte `offset`.
pub(crate) fn length(value: u32, offset: usize) -> Result<usize, BlobError> {
    if value == 0 {
        return Err(BlobError::BadDimension { offset });
    }
    Ok(value as usize)
}

/// The sections implied by the lengths, checked against the declared length.
pub(crate) fn layout(shape: Shape, frames: usize, declared: usize) -> Result<Layout, BlobError> {
    let mean_at = shape
        .weights_at
        .saturating_add(frames.saturating_mul(4 * shape.channels));
    let basis_at = mean_at.saturating_add(4 * shape.raw_channels);
    let end = basis_at
        .saturating_add(shape.raw_channels.saturating_mul(4 * shape.channels))
        .saturating_add(4);
    if end != declared {
        return Err(BlobError::SizeMismatch {
            implied: end,
            declared,
        });
    }
    Ok(Layout {
        mean_at,
        basis_at,
        end,
    })
}

/// Checks and returns δ and the scale of a header.
pub(crate) fn scalars(header: &[u8]) -> Result<(f32, f32), BlobError> {
    let delta = f32_at(header, 20);
    if !(delta.is_finite() && delta >= 0.0) {
        return Err(BlobError::BadValue { offset: 20 });
    }
    let scale = f32_at(header, 24);
    if !(scale.is_finite() && scale > 0.0) {
        return Err(BlobError::BadValue { offset: 24 });
    }
    Ok((delta, scale))
}

/// Checks a weight, mean or basis value at byte `offset`.
pub(crate) fn value(v: f32, offset: usize) -> Result<f32, BlobError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(BlobError::BadValue { offset })
    }
}

impl<'a> BlobView<'a> {
    /// Validates a blob (see the module docs for the checks).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let actual = bytes.len();
        if actual < HEADER_LEN + 4 {
            return Err(BlobError::Truncated {
                expected: HEADER_LEN + 4,
                actual,
            });
        }
        let pre = preamble(bytes)?;
        let declared = pre.declared;
        if actual < declared {
            return Err(BlobError::Truncated {
                expected: declared,
                actual,
            });
        }
        if actual > declared {
            return Err(BlobError::TrailingBytes {
                expected: declared,
                actual,
            });
        }
        let stored = u32_at(bytes, declared - 4);
        let computed = crc32(&bytes[..declared - 4]);
        if stored != computed {
            return Err(BlobError::CrcMismatch { stored, computed });
        }
        let shape = shape(bytes, pre)?;
        let mut frames = 0usize;
        for p in 0..shape.primitives {
            let at = HEADER_LEN + 4 * p;
            frames = frames.saturating_add(length(u32_at(bytes, at), at)?);
        }
        let layout = layout(shape, frames, declared)?;
        scalars(bytes)?;
        let mut at = shape.weights_at;
        while at < layout.end - 4 {
            value(f32_at(bytes, at), at)?;
            at += 4;
        }
        Ok(BlobView {
            bytes,
            channels: shape.channels,
            primitives: shape.primitives,
            raw_channels: shape.raw_channels,
            weights_at: shape.weights_at,
            mean_at: layout.mean_at,
            basis_at: layout.basis_at,
        })
    }

    /// Channels `D`.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Number of primitives `P`.
    pub fn primitive_count(&self) -> usize {
        self.primitives
    }

    /// Raw channels `M` (0 without preprocessing).
    pub fn raw_channels(&self) -> usize {
        self.raw_channels
    }

    /// Whether a mean and a projection basis are stored.
    pub fn has_preprocessing(&self) -> bool {
        self.raw_channels > 0
    }

    /// Length `Q_p` of primitive `p`.
    pub fn length(&self, p: usize) -> usize {
        u32_at(self.bytes, HEADER_LEN + 4 * p) as usize
    }

    /// The default coverage bound δ.
    pub fn delta(&self) -> f32 {
        f32_at(self.bytes, 20)
    }

    /// RMS of the training data.
    pub fn scale(&self) -> f32 {
        f32_at(self.bytes, 24)
    }

    /// Weight `w_{p,q}[d]`.
    pub fn weight(&self, p: usize, q: usize, d: usize) -> f32 {
        let frames_before: usize = (0..p).map(|k| self.length(k)).sum();
        let at = self.weights_at + 4 * ((frames_before + q) * self.channels + d);
        f32_at(self.bytes, at)
    }

    /// Weights of primitive `p`, frame-major, in order.
    pub fn primitive_weights(&self, p: usize) -> impl Iterator<Item = f32> + 'a {
        let frames_before: usize = (0..p).map(|k| self.length(k)).sum();
        let start = self.weights_at + 4 * frames_before * self.channels;
        let len = self.length(p) * self.channels;
        let bytes = self.bytes;
        (0..len).map(move |k| f32_at(bytes, start + 4 * k))
    }

    /// Preprocessing mean, entry `m`.
    pub fn mean(&self, m: usize) -> f32 {
        f32_at(self.bytes, self.mean_at + 4 * m)
    }

    /// Projection basis entry `B[m][d]`.
    pub fn basis(&self, m: usize, d: usize) -> f32 {
        f32_at(self.bytes, self.basis_at + 4 * (m * self.channels + d))
    }

    /// The CRC stored in the blob.
    pub fn crc(&self) -> u32 {
        u32_at(self.bytes, self.bytes.len() - 4)
    }

    /// Length of the blob in bytes.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// Always `false`: a valid blob has at least a header.
    pub fn is_empty(&self) -> bool {
        false
    }
}

/// Stored preprocessing: `y = Bᵀ(x − mean)`, with `mean` of `M` values and
/// `basis` of `M · D` values, raw channel-major.
#[derive(Debug, Clone, Copy)]
pub struct Preprocessing<'a> {
    /// Mean of the raw channels (`M` values).
    pub mean: &'a [f32],
    /// Projection basis `B[m][d]` at `m · D + d`.
    pub basis: &'a [f32],
}

/// What a blob holds: the primitives, the optional projection of raw
/// frames, the coverage bound δ and the data scale.
#[derive(Debug, Clone, Copy)]
pub struct Contents<'p, 'a> {
    /// The primitives.
    pub primitives: &'p Primitives<'a, f32>,
    /// The projection of raw frames, if stored.
    pub preprocessing: Option<&'p Preprocessing<'a>>,
    /// Coverage bound δ.
    pub delta: f32,
    /// The scale of the training data (1 when unscaled).
    pub scale: f32,
}

impl Contents<'_, '_> {
    /// Bytes the blob takes.
    pub fn encoded_len(&self) -> usize {
        let primitives = self.primitives;
        let d = primitives.channels();
        let frames: usize = primitives.lengths().iter().sum();
        let m = self.preprocessing.map_or(0, |p| p.mean.len());
        HEADER_LEN + 4 * primitives.count() + 4 * frames * d + 4 * m + 4 * m * d + 4
    }

    /// Writes the blob into `out`; returns its length.
    pub fn write(&self, out: &mut [u8]) -> Result<usize, BlobError> {
        let (primitives, pre, delta, scale) =
            (self.primitives, self.preprocessing, self.delta, self.scale);
        write(self.encoded_len(), primitives, pre, delta, scale, out)
    }
}

fn write(
    len: usize,
    primitives: &Primitives<'_, f32>,
    pre: Option<&Preprocessing<'_>>,
    delta: f32,
    scale: f32,
    out: &mut [u8],
) -> Result<usize, BlobError> {
    let d = primitives.channels();
    let m = pre.map_or(0, |p| p.mean.len());
    let fits16 = |v: usize| v <= u16::MAX as usize;
    if !fits16(d) || !fits16(primitives.count()) || !fits16(m) {
        return Err(BlobError::Unencodable);
    }
    if let Some(p) = pre {
        if m == 0 || p.basis.len() != m * d || p.mean.iter().chain(p.basis).any(|v| !v.is_finite())
        {
            return Err(BlobError::Unencodable);
        }
    }
    if !(delta.is_finite() && delta >= 0.0 && scale.is_finite() && scale > 0.0) {
        return Err(BlobError::Unencodable);
    }
    if len > u32::MAX as usize || primitives.lengths().iter().any(|&q| q > u32::MAX as usize) {
        return Err(BlobError::Unencodable);
    }
    if out.len() < len {
        return Err(BlobError::BufferTooSmall { needed: len });
    }
    let mut at = 0;
    let mut put = |bytes: &[u8]| {
        out[at..at + bytes.len()].copy_from_slice(bytes);
        at += bytes.len();
    };
    put(&MAGIC);
    put(&VERSION.to_le_bytes());
    put(&(if pre.is_some() { FLAG_PREPROCESSING } else { 0 }).to_le_bytes());
    put(&(len as u32).to_le_bytes());
    put(&(d as u16).to_le_bytes());
    put(&(primitives.count() as u16).to_le_bytes());
    put(&(m as u16).to_le_bytes());
    put(&0u16.to_le_bytes());
    put(&delta.to_le_bytes());
    put(&scale.to_le_bytes());
    for &q in primitives.lengths() {
        put(&(q as u32).to_le_bytes());
    }
    for p in 0..primitives.count() {
        for &w in primitives.primitive(p) {
            put(&w.to_le_bytes());
        }
    }
    if let Some(p) = pre {
        for &v in p.mean.iter().chain(p.basis) {
            put(&v.to_le_bytes());
        }
    }
    let crc = crc32(&out[..len - 4]);
    out[len - 4..len].copy_from_slice(&crc.to_le_bytes());
    Ok(len)
}
