//! The serial protocol between a host and a device running the streaming
//! encoder: packet layout, framing, and streaming encoder/decoder state
//! machines that need no allocation.
//!
//! # Framing
//!
//! A packet on the wire is `0x00 · COBS(payload) · 0x00`. The leading
//! delimiter ends whatever a corrupted predecessor left half-received, so a
//! receiver resynchronizes at the next packet after any garbage. COBS
//! (consistent overhead byte stuffing) removes every zero from the payload;
//! a decoded payload longer than [`MAX_PAYLOAD`] is discarded.
//!
//! # Payload, version 1
//!
//! All fields little-endian.
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 1 | kind (below) |
//! | 1 | n | body, fixed by the kind |
//! | 1 + n | 4 | CRC-32 (ISO-HDLC, as in the [`blob`](crate::blob)) of kind and body |
//!
//! A payload whose CRC does not match, whose body length does not fit its
//! kind, or whose kind is unknown is *corrupt*: it is counted
//! ([`DecoderCounters::corrupt`]) and never acted upon.
//!
//! Host to device:
//!
//! | kind | message | body |
//! |---|---|---|
//! | `0x01` | [`Message::Hello`] | empty; the device answers [`Message::Info`] |
//! | `0x02` | [`Message::Reset`] | empty; drops the stream state and counters |
//! | `0x03` | [`Message::Flush`] | empty; the stream ended: final events, then `Ack` |
//! | `0x04` | [`Message::Frame`] | `seq: u32`, `space: u8` (0 dictionary channels, 1 raw channels), `f32` values |
//! | `0x05` | [`Message::SetThreshold`] | `threshold: f32` |
//! | `0x06` | [`Message::DictBegin`] | `len: u32`, the blob's length |
//! | `0x07` | [`Message::DictChunk`] | `offset: u32`, then up to [`MAX_CHUNK`] blob bytes |
//! | `0x08` | [`Message::DictCommit`] | empty; validate and use the uploaded blob |
//! | `0x09` | [`Message::DictBuiltin`] | empty; back to the built-in dictionary |
//!
//! Device to host:
//!
//! | kind | message | body |
//! |---|---|---|
//! | `0x81` | [`Message::Info`] | see [`Info`]: 2 + 9·2 + 3·4 bytes |
//! | `0x82` | [`Message::Event`] | `seq: u32` (the frame that made it final), `primitive: u16`, `first: i64` (first onset), `centre: f32` (strength-weighted mean onset after it), `strength: f32`, `observed: f32` |
//! | `0x83` | [`Message::Status`] | `seq: u32`, `residual_norm: f32`, `finals: u16`, `events: u16`, then `u32` counters: frames, rejected, missing, corrupt, dropped |
//! | `0x84` | [`Message::Ack`] | `request: u8` (the [`Kind`] answered, 0 for a corrupt packet), `code: u8` ([`Code`]), `detail: u32` |
//!
//! Every request gets exactly one answer: `Info` for `Hello`, `Status` or a
//! failing `Ack` for `Frame`, an `Ack` for the rest; a corrupt packet gets
//! an `Ack` with [`Code::Corrupt`], so a host resends without waiting for a
//! timeout. Frame sequence numbers increase by one per frame; a skipped
//! number marks that frame missing, a repeat of the last accepted number
//! (a resend whose answer was lost) is answered with the same `Status`
//! again and not encoded twice. Sequence numbers wrap at 2³²: the device
//! extends them to 64-bit frame indices by the forward difference.
//!
//! # Versioning
//!
//! [`PROTOCOL_VERSION`] is reported in `Info` and bumped on any change of
//! layout or meaning; kinds this version does not define are corrupt.

mod decoder;
#[cfg(test)]
mod tests;

pub use decoder::{Decoder, DecoderCounters};

use crate::blob::crc32;

/// Protocol version reported in [`Info`].
pub const PROTOCOL_VERSION: u8 = 2;
/// Most values in one frame.
pub const MAX_VALUES: usize = 64;
/// Most blob bytes in one [`Message::DictChunk`].
pub const MAX_CHUNK: usize = 256;
/// Longest payload (kind, body, CRC) of any message: a frame of
/// [`MAX_VALUES`] values (a chunk of [`MAX_CHUNK`] bytes is shorter).
pub const MAX_PAYLOAD: usize = 1 + 4 + 1 + 4 * MAX_VALUES + 4;
const _: () = assert!(1 + 4 + MAX_CHUNK + 4 <= MAX_PAYLOAD);
/// Longest packet on the wire: both delimiters and the COBS overhead.
pub const MAX_PACKET: usize = MAX_PAYLOAD + MAX_PAYLOAD / 254 + 3;

/// A one-byte enum of the protocol: the enum, `as u8` for its byte and
/// `from_byte` for the way back, written once from one list (a byte this
/// version does not define is `None`: a corrupt packet).
macro_rules! byte_enum {
    ($(#[$meta:meta])* pub enum $name:ident { $($(#[$vmeta:meta])* $variant:ident = $byte:literal,)* }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[cfg_attr(feature = "defmt", derive(defmt::Format))]
        #[repr(u8)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $byte,)*
        }

        impl $name {
            /// The value of a byte, if this version defines it.
            pub fn from_byte(byte: u8) -> Option<$name> {
                match byte {
                    $($byte => Some($name::$variant),)*
                    _ => None,
                }
            }
        }
    };
}

byte_enum! {
    /// What an [`Message::Ack`] says of the request it answers (one byte on
    /// the wire; a byte this version does not define is a corrupt packet).
    pub enum Code {
        /// Done.
        Ok = 0,
        /// A corrupt packet arrived (`detail`: corrupt packets so far).
        Corrupt = 1,
        /// A frame of the wrong length (`detail`: values expected).
        WrongLength = 2,
        /// A frame with NaN or infinity (`detail`: the channel).
        NonFinite = 3,
        /// A frame sequence number before the last accepted one (`detail`: the last).
        OutOfOrder = 4,
        /// No dictionary is loaded, or raw frames without a stored projection.
        NoDictionary = 5,
        /// An uploaded blob was refused (`detail`: byte offset or length at fault).
        BadDictionary = 6,
        /// A request out of place (a chunk without `DictBegin`, a gap in offsets).
        BadRequest = 7,
        /// A setting the encoder refuses (a non-finite threshold).
        BadConfig = 8,
    }
}

/// As the wire carries it: its byte.
impl core::fmt::Display for Code {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}", *self as u8)
    }
}

byte_enum! {
    /// Message kinds, the payload's first byte (a byte this version does not
    /// define is a corrupt packet).
    pub enum Kind {
        /// [`Message::Hello`].
        Hello = 0x01,
        /// [`Message::Reset`].
        Reset = 0x02,
        /// [`Message::Flush`].
        Flush = 0x03,
        /// [`Message::Frame`].
        Frame = 0x04,
        /// [`Message::SetThreshold`].
        SetThreshold = 0x05,
        /// [`Message::DictBegin`].
        DictBegin = 0x06,
        /// [`Message::DictChunk`].
        DictChunk = 0x07,
        /// [`Message::DictCommit`].
        DictCommit = 0x08,
        /// [`Message::DictBuiltin`].
        DictBuiltin = 0x09,
        /// [`Message::Info`].
        Info = 0x81,
        /// [`Message::Event`].
        Event = 0x82,
        /// [`Message::Status`].
        Status = 0x83,
        /// [`Message::Ack`].
        Ack = 0x84,
    }
}

/// An event as the wire carries it: an occurrence that reached the
/// threshold, once final.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Event {
    /// Frame whose arrival made it final.
    pub seq: u32,
    /// Primitive.
    pub primitive: u16,
    /// First onset of the occurrence.
    pub first: i64,
    /// Its strength-weighted mean onset, after `first`.
    pub centre: f32,
    /// Total strength.
    pub strength: f32,
    /// Strength-weighted share of its support in observed frames.
    pub observed: f32,
}

impl Event {
    /// An encoder's event as sent when the frame `seq` made it final (a
    /// primitive index beyond `u16` saturates).
    pub fn new(seq: u32, e: &crate::stream::Event) -> Event {
        Event {
            seq,
            primitive: u16::try_from(e.primitive).unwrap_or(u16::MAX),
            first: e.first,
            centre: e.centre,
            strength: e.strength,
            observed: e.observed,
        }
    }

    /// The strength-weighted mean onset frame (`first + centre`, in `f64`
    /// so that a long stream's frame numbers keep their fraction).
    pub fn onset(&self) -> f64 {
        self.first as f64 + f64::from(self.centre)
    }
}

/// What a frame did, as a device reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Status {
    /// The frame.
    pub seq: u32,
    /// Residual norm after the frame (novelty).
    pub residual_norm: f32,
    /// Activations that became final.
    pub finals: u16,
    /// Of those, events.
    pub events: u16,
    /// Counters so far.
    pub counters: DeviceCounters,
}

/// Which channels a frame's values are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Space {
    /// The dictionary's channels (after its projection, if any).
    Dictionary,
    /// The raw channels, projected by the device with the stored PCA.
    Raw,
}

/// A frame's values, borrowed from a packet or from the sender.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Values<'a> {
    /// Little-endian `f32` bytes as received (a multiple of 4).
    Bytes(&'a [u8]),
    /// Values to send.
    Floats(&'a [f32]),
}

impl Values<'_> {
    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            Values::Bytes(b) => b.len() / 4,
            Values::Floats(f) => f.len(),
        }
    }

    /// No values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Value `i`, if there is one.
    pub fn get(&self, i: usize) -> Option<f32> {
        match self {
            Values::Bytes(b) => b
                .get(4 * i..4 * i + 4)
                .map(|w| f32::from_le_bytes([w[0], w[1], w[2], w[3]])),
            Values::Floats(f) => f.get(i).copied(),
        }
    }

    /// Copies the values into `out`; returns how many, or `None` if `out`
    /// is too short.
    pub fn copy_to(&self, out: &mut [f32]) -> Option<usize> {
        let n = self.len();
        let dest = out.get_mut(..n)?;
        for (i, v) in dest.iter_mut().enumerate() {
            *v = self.get(i)?;
        }
        Some(n)
    }
}

/// What a device reports of itself.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Info {
    /// [`PROTOCOL_VERSION`] of the device.
    pub protocol: u8,
    /// Capacity: channels `D`.
    pub capacity_channels: u16,
    /// Capacity: primitives `P`.
    pub capacity_primitives: u16,
    /// Capacity: primitive length `Q`.
    pub capacity_length: u16,
    /// Capacity: raw channels `M`.
    pub capacity_raw: u16,
    /// Window `N` of the encoder.
    pub window: u16,
    /// Latency `Λ` of the encoder.
    pub latency: u16,
    /// Channels of the loaded dictionary.
    pub channels: u16,
    /// Raw channels of the loaded dictionary (0 without projection).
    pub raw_channels: u16,
    /// Primitives of the loaded dictionary.
    pub primitives: u16,
    /// CRC of the loaded dictionary blob (0 if none).
    pub dictionary_crc: u32,
    /// Event threshold.
    pub threshold: f32,
    /// Coverage bound δ.
    pub delta: f32,
}

/// Counters a device reports with every [`Message::Status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DeviceCounters {
    /// Frames encoded.
    pub frames: u32,
    /// Frames refused (wrong length, not finite, out of order).
    pub rejected: u32,
    /// Frames marked missing (skipped sequence numbers).
    pub missing: u32,
    /// Corrupt packets received.
    pub corrupt: u32,
    /// Bytes lost before decoding (receiver overrun, oversized packets).
    pub dropped: u32,
}

/// A protocol message; see the module docs for the layout of each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message<'a> {
    /// Ask for [`Message::Info`].
    Hello,
    /// Drop the stream state and counters.
    Reset,
    /// End of stream: the remaining activations become final.
    Flush,
    /// One frame.
    Frame {
        /// Sequence number.
        seq: u32,
        /// Channels of the values.
        space: Space,
        /// The values.
        values: Values<'a>,
    },
    /// Set the event threshold.
    SetThreshold(f32),
    /// Start uploading a blob of `len` bytes.
    DictBegin {
        /// Blob length.
        len: u32,
    },
    /// A piece of the blob being uploaded.
    DictChunk {
        /// Byte offset in the blob.
        offset: u32,
        /// The bytes.
        data: &'a [u8],
    },
    /// Validate and use the uploaded blob.
    DictCommit,
    /// Use the built-in dictionary again.
    DictBuiltin,
    /// The device's answer to `Hello`.
    Info(Info),
    /// An occurrence (see [`crate::stream::occurrence`]) that reached the
    /// threshold, once final.
    Event(Event),
    /// What a frame did.
    Status(Status),
    /// Outcome of a request.
    Ack {
        /// Kind of the request answered (`None` for a corrupt packet: 0 on
        /// the wire).
        request: Option<Kind>,
        /// What it says.
        code: Code,
        /// Detail, by code.
        detail: u32,
    },
}

/// Why a message could not be encoded or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum WireError {
    /// The output buffer is too small.
    BufferTooSmall,
    /// A frame with more than [`MAX_VALUES`] values or a chunk over [`MAX_CHUNK`] bytes.
    TooLong,
    /// COBS framing broken (a delimiter inside a run).
    Framing,
    /// A payload over [`MAX_PAYLOAD`] bytes.
    Oversized,
    /// Shorter than a kind and a CRC.
    Short,
    /// The CRC does not match.
    Crc,
    /// A kind this protocol version does not define.
    UnknownKind(u8),
    /// An `Ack` code this protocol version does not define.
    UnknownCode(u8),
    /// The body's length does not fit the kind.
    BadLength {
        /// The kind.
        kind: u8,
    },
}

impl core::fmt::Display for WireError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            WireError::BufferTooSmall => f.write_str("the output buffer is too small"),
            WireError::TooLong => write!(
                f,
                "more than {MAX_VALUES} values in a frame, or a chunk over {MAX_CHUNK} bytes"
            ),
            WireError::Framing => f.write_str("COBS framing broken"),
            WireError::Oversized => write!(f, "a payload over {MAX_PAYLOAD} bytes"),
            WireError::Short => f.write_str("a packet shorter than a kind and a CRC"),
            WireError::Crc => f.write_str("CRC mismatch"),
            WireError::UnknownKind(k) => write!(f, "unknown message kind {k:#04x}"),
            WireError::UnknownCode(c) => write!(f, "unknown ack code {c}"),
            WireError::BadLength { kind } => {
                write!(f, "the body's length does not fit message kind {kind:#04x}")
            }
        }
    }
}

impl core::error::Error for WireError {}

struct Writer<'b> {
    buf: &'b mut [u8],
    len: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) -> Result<(), WireError> {
        let dest = self
            .buf
            .get_mut(self.len..self.len + b.len())
            .ok_or(WireError::BufferTooSmall)?;
        dest.copy_from_slice(b);
        self.len += b.len();
        Ok(())
    }
}

struct Reader<'b> {
    body: &'b [u8],
    at: usize,
    kind: u8,
}

impl<'b> Reader<'b> {
    fn take(&mut self, n: usize) -> Result<&'b [u8], WireError> {
        let b = self
            .body
            .get(self.at..self.at + n)
            .ok_or(WireError::BadLength { kind: self.kind })?;
        self.at += n;
        Ok(b)
    }
    fn word<const K: usize>(&mut self) -> Result<[u8; K], WireError> {
        let mut w = [0u8; K];
        w.copy_from_slice(self.take(K)?);
        Ok(w)
    }
    fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.word::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, WireError> {
        Ok(u16::from_le_bytes(self.word()?))
    }
    fn u32(&mut self) -> Result<u32, WireError> {
        Ok(u32::from_le_bytes(self.word()?))
    }
    fn f32(&mut self) -> Result<f32, WireError> {
        Ok(f32::from_le_bytes(self.word()?))
    }
    fn i64(&mut self) -> Result<i64, WireError> {
        Ok(i64::from_le_bytes(self.word()?))
    }
    fn rest(&mut self) -> &'b [u8] {
        let r = self.body.get(self.at..).unwrap_or(&[]);
        self.at = self.body.len();
        r
    }
    fn end(&self) -> Result<(), WireError> {
        if self.at == self.body.len() {
            Ok(())
        } else {
            Err(WireError::BadLength { kind: self.kind })
        }
    }
}

impl<'a> Message<'a> {
    /// Its kind.
    pub fn kind(&self) -> Kind {
        match self {
            Message::Hello => Kind::Hello,
            Message::Reset => Kind::Reset,
            Message::Flush => Kind::Flush,
            Message::Frame { .. } => Kind::Frame,
            Message::SetThreshold(_) => Kind::SetThreshold,
            Message::DictBegin { .. } => Kind::DictBegin,
            Message::DictChunk { .. } => Kind::DictChunk,
            Message::DictCommit => Kind::DictCommit,
            Message::DictBuiltin => Kind::DictBuiltin,
            Message::Info(_) => Kind::Info,
            Message::Event(_) => Kind::Event,
            Message::Status(_) => Kind::Status,
            Message::Ack { .. } => Kind::Ack,
        }
    }

    /// The same message with no borrowed contents, if it has none
    /// (everything but frames and chunks): a receiver can keep it after the
    /// packet buffer moves on.
    pub fn detach(self) -> Option<Message<'static>> {
        Some(match self {
            Message::Frame { .. } | Message::DictChunk { .. } => return None,
            Message::Hello => Message::Hello,
            Message::Reset => Message::Reset,
            Message::Flush => Message::Flush,
            Message::SetThreshold(t) => Message::SetThreshold(t),
            Message::DictBegin { len } => Message::DictBegin { len },
            Message::DictCommit => Message::DictCommit,
            Message::DictBuiltin => Message::DictBuiltin,
            Message::Info(i) => Message::Info(i),
            Message::Event(e) => Message::Event(e),
            Message::Status(st) => Message::Status(st),
            Message::Ack {
                request,
                code,
                detail,
            } => Message::Ack {
                request,
                code,
                detail,
            },
        })
    }

    fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), WireError> {
        w.bytes(&[self.kind() as u8])?;
        match *self {
            Message::Hello
            | Message::Reset
            | Message::Flush
            | Message::DictCommit
            | Message::DictBuiltin => {}
            Message::Frame { seq, space, values } => {
                if values.len() > MAX_VALUES {
                    return Err(WireError::TooLong);
                }
                w.bytes(&seq.to_le_bytes())?;
                w.bytes(&[match space {
                    Space::Dictionary => 0,
                    Space::Raw => 1,
                }])?;
                for i in 0..values.len() {
                    let v = values.get(i).ok_or(WireError::TooLong)?;
                    w.bytes(&v.to_le_bytes())?;
                }
            }
            Message::SetThreshold(t) => w.bytes(&t.to_le_bytes())?,
            Message::DictBegin { len } => w.bytes(&len.to_le_bytes())?,
            Message::DictChunk { offset, data } => {
                if data.len() > MAX_CHUNK {
                    return Err(WireError::TooLong);
                }
                w.bytes(&offset.to_le_bytes())?;
                w.bytes(data)?;
            }
            Message::Info(i) => {
                w.bytes(&[i.protocol, 0])?;
                for v in [
                    i.capacity_channels,
                    i.capacity_primitives,
                    i.capacity_length,
                    i.capacity_raw,
                    i.window,
                    i.latency,
                    i.channels,
                    i.raw_channels,
                    i.primitives,
                ] {
                    w.bytes(&v.to_le_bytes())?;
                }
                w.bytes(&i.dictionary_crc.to_le_bytes())?;
                w.bytes(&i.threshold.to_le_bytes())?;
                w.bytes(&i.delta.to_le_bytes())?;
            }
            Message::Event(Event {
                seq,
                primitive,
                first,
                centre,
                strength,
                observed,
            }) => {
                w.bytes(&seq.to_le_bytes())?;
                w.bytes(&primitive.to_le_bytes())?;
                w.bytes(&first.to_le_bytes())?;
                w.bytes(&centre.to_le_bytes())?;
                w.bytes(&strength.to_le_bytes())?;
                w.bytes(&observed.to_le_bytes())?;
            }
            Message::Status(Status {
                seq,
                residual_norm,
                finals,
                events,
                counters: c,
            }) => {
                w.bytes(&seq.to_le_bytes())?;
                w.bytes(&residual_norm.to_le_bytes())?;
                w.bytes(&finals.to_le_bytes())?;
                w.bytes(&events.to_le_bytes())?;
                for v in [c.frames, c.rejected, c.missing, c.corrupt, c.dropped] {
                    w.bytes(&v.to_le_bytes())?;
                }
            }
            Message::Ack {
                request,
                code,
                detail,
            } => {
                w.bytes(&[request.map_or(0, |k| k as u8), code as u8])?;
                w.bytes(&detail.to_le_bytes())?;
            }
        }
        let crc = crc32(w.buf.get(..w.len).ok_or(WireError::BufferTooSmall)?);
        w.bytes(&crc.to_le_bytes())
    }

    /// Writes the framed packet (delimiters, COBS, CRC) into `out`; returns
    /// its length (at most [`MAX_PACKET`]).
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, WireError> {
        let mut payload = [0u8; MAX_PAYLOAD];
        let mut w = Writer {
            buf: &mut payload,
            len: 0,
        };
        self.write_payload(&mut w)?;
        let len = w.len;
        let (first, rest) = out.split_first_mut().ok_or(WireError::BufferTooSmall)?;
        *first = 0;
        let n = cobs::try_encode(&payload[..len], rest).map_err(|_| WireError::BufferTooSmall)?;
        *rest.get_mut(n).ok_or(WireError::BufferTooSmall)? = 0;
        Ok(n + 2)
    }

    /// Parses a decoded payload (kind, body, CRC).
    pub fn parse(payload: &'a [u8]) -> Result<Self, WireError> {
        if payload.len() < 5 {
            return Err(WireError::Short);
        }
        let (content, crc) = payload.split_at(payload.len() - 4);
        let stored = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
        if crc32(content) != stored {
            return Err(WireError::Crc);
        }
        let kind = content[0];
        let mut r = Reader {
            body: &content[1..],
            at: 0,
            kind,
        };
        let m = match Kind::from_byte(kind).ok_or(WireError::UnknownKind(kind))? {
            Kind::Hello => Message::Hello,
            Kind::Reset => Message::Reset,
            Kind::Flush => Message::Flush,
            Kind::DictCommit => Message::DictCommit,
            Kind::DictBuiltin => Message::DictBuiltin,
            Kind::Frame => {
                let seq = r.u32()?;
                let space = match r.u8()? {
                    0 => Space::Dictionary,
                    1 => Space::Raw,
                    _ => return Err(WireError::BadLength { kind }),
                };
                let values = r.rest();
                if !values.len().is_multiple_of(4) || values.len() / 4 > MAX_VALUES {
                    return Err(WireError::BadLength { kind });
                }
                Message::Frame {
                    seq,
                    space,
                    values: Values::Bytes(values),
                }
            }
            Kind::SetThreshold => Message::SetThreshold(r.f32()?),
            Kind::DictBegin => Message::DictBegin { len: r.u32()? },
            Kind::DictChunk => {
                let offset = r.u32()?;
                let data = r.rest();
                if data.len() > MAX_CHUNK {
                    return Err(WireError::BadLength { kind });
                }
                Message::DictChunk { offset, data }
            }
            Kind::Info => {
                let protocol = r.u8()?;
                r.u8()?;
                Message::Info(Info {
                    protocol,
                    capacity_channels: r.u16()?,
                    capacity_primitives: r.u16()?,
                    capacity_length: r.u16()?,
                    capacity_raw: r.u16()?,
                    window: r.u16()?,
                    latency: r.u16()?,
                    channels: r.u16()?,
                    raw_channels: r.u16()?,
                    primitives: r.u16()?,
                    dictionary_crc: r.u32()?,
                    threshold: r.f32()?,
                    delta: r.f32()?,
                })
            }
            Kind::Event => Message::Event(Event {
                seq: r.u32()?,
                primitive: r.u16()?,
                first: r.i64()?,
                centre: r.f32()?,
                strength: r.f32()?,
                observed: r.f32()?,
            }),
            Kind::Status => Message::Status(Status {
                seq: r.u32()?,
                residual_norm: r.f32()?,
                finals: r.u16()?,
                events: r.u16()?,
                counters: DeviceCounters {
                    frames: r.u32()?,
                    rejected: r.u32()?,
                    missing: r.u32()?,
                    corrupt: r.u32()?,
                    dropped: r.u32()?,
                },
            }),
            Kind::Ack => Message::Ack {
                request: match r.u8()? {
                    0 => None,
                    byte => Some(Kind::from_byte(byte).ok_or(WireError::UnknownKind(byte))?),
                },
                code: {
                    let byte = r.u8()?;
                    Code::from_byte(byte).ok_or(WireError::UnknownCode(byte))?
                },
                detail: r.u32()?,
            },
        };
        r.end()?;
        Ok(m)
    }
}
