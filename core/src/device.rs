//! The device application: bytes in from a serial line, [`wire`] packets
//! decoded, frames through the [`stream`](crate::stream) encoder, events and status
//! encoded back out. Board-independent: a board supplies the bytes and a
//! sink for the answers (or any [`embedded_io`] port, see
//! [`Device::serve_once`]), so the same logic runs on a Cortex-M and in host
//! tests against an in-memory serial port.
//!
//! The device keeps a built-in dictionary blob (in flash on a board) and
//! can take a new one over the protocol ([`Message::DictBegin`],
//! [`Message::DictChunk`], [`Message::DictCommit`]). The upload is written
//! into the dictionary in place, since a device has no room for a second
//! copy; while it lasts frames are refused, and if it fails the built-in
//! dictionary is loaded again.
//!
//! Memory is the encoder's, the dictionary's and one packet buffer: no
//! allocation, no recursion; every input is validated and no input panics.

use crate::dictionary::ProjectError;
use crate::dictionary::{Dictionary, Upload};

use crate::stream::{Event, Output, StreamConfig, StreamEncoder, StreamError};
use crate::wire;
use crate::wire::{
    Code, Decoder, DeviceCounters, Info, Kind, Message, Space, Values, WireError, MAX_PACKET,
    PROTOCOL_VERSION,
};

/// The event threshold a device starts with.
pub const DEFAULT_THRESHOLD: f32 = 0.5;

/// The last frame's answer, kept so that a resent frame gets it again.
#[derive(Debug, Clone, Copy)]
struct LastFrame {
    seq: u32,
    index: i64,
    residual_norm: f32,
    finals: u16,
    events: u16,
}

/// Everything but the packet decoder, so that the decoder's callback can
/// borrow it.
#[derive(Debug)]
// The device's shape (channels, primitives, length, window, raw channels,
// free set, held frames): Rust repeats const parameters on every impl block.
struct Engine<
    'b,
    const D: usize,
    const P: usize,
    const Q: usize,
    const N: usize,
    const M: usize,
    const F: usize,
    const H: usize,
> {
    builtin: Option<&'b [u8]>,
    dict: Dictionary<D, P, Q, M>,
    encoder: StreamEncoder<D, P, Q, N, F, H>,
    upload: Upload,
    uploading: bool,
    threshold: f32,
    last: Option<LastFrame>,
    counters: DeviceCounters,
}

/// The device: capacities `D`, `P`, `Q`, window `N`, raw channels `M`,
/// and the encoder's free set `F` and held frames `H`.
///
/// All fields of [`Device::new`] are zero, so a `static` device lives in
/// `.bss` and costs no flash; [`Device::start`] loads the built-in
/// dictionary in place.
#[derive(Debug)]
pub struct Device<
    'b,
    const D: usize,
    const P: usize,
    const Q: usize,
    const N: usize,
    const M: usize,
    const F: usize = 32,
    const H: usize = 16,
> {
    decoder: Decoder,
    engine: Engine<'b, D, P, Q, N, M, F, H>,
}

// The device's shape: Rust repeats const parameters on every impl block.
impl<
        const D: usize,
        const P: usize,
        const Q: usize,
        const N: usize,
        const M: usize,
        const F: usize,
        const H: usize,
    > Default for Device<'_, D, P, Q, N, M, F, H>
{
    fn default() -> Self {
        Self::new()
    }
}

/// Why [`Device::start`] could not load the built-in dictionary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum StartError {
    /// The blob was refused.
    Blob(crate::blob::BlobError),
    /// The encoder refused the dictionary (a primitive longer than the window).
    Stream(StreamError),
}

impl core::fmt::Display for StartError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            StartError::Blob(e) => write!(f, "dictionary blob refused: {e}"),
            StartError::Stream(e) => write!(f, "the encoder refused the dictionary: {e}"),
        }
    }
}

impl core::error::Error for StartError {}

// The device's shape: Rust repeats const parameters on every impl block.
impl<
        'b,
        const D: usize,
        const P: usize,
        const Q: usize,
        const N: usize,
        const M: usize,
        const F: usize,
        const H: usize,
    > Device<'b, D, P, Q, N, M, F, H>
{
    /// A device with no dictionary (every frame refused until
    /// [`start`](Self::start)).
    pub const fn new() -> Self {
        Device {
            decoder: Decoder::new(),
            engine: Engine {
                builtin: None,
                dict: Dictionary::new(),
                encoder: StreamEncoder::idle(),
                upload: Upload::NONE,
                uploading: false,
                threshold: 0.0,
                last: None,
                counters: DeviceCounters {
                    frames: 0,
                    rejected: 0,
                    missing: 0,
                    corrupt: 0,
                    dropped: 0,
                },
            },
        }
    }

    /// Loads `builtin` (a dictionary blob) and binds the encoder to it, with
    /// the window `N`, the longest latency it allows and
    /// [`DEFAULT_THRESHOLD`].
    pub fn start(&mut self, builtin: &'b [u8]) -> Result<(), StartError> {
        let e = &mut self.engine;
        e.builtin = Some(builtin);
        e.threshold = DEFAULT_THRESHOLD;
        e.load_builtin()
    }

    /// Sets the encoder up with `config` for the dictionary in use (a
    /// window shorter than `N`, more iterations: a host emulating a device
    /// with its own settings), the stream started afresh. Binding another
    /// dictionary (an upload, the built-in one) goes back to the defaults.
    pub fn configure(&mut self, config: StreamConfig) -> Result<(), StreamError> {
        let e = &mut self.engine;
        e.last = None;
        e.encoder.rebuild(&e.dict, config)?;
        e.threshold = config.threshold;
        Ok(())
    }

    /// The encoder's settings now.
    pub fn config(&self) -> &StreamConfig {
        self.engine.encoder.config()
    }

    /// The dictionary in use.
    pub fn dictionary(&self) -> &Dictionary<D, P, Q, M> {
        &self.engine.dict
    }

    /// What the device would answer to `Hello`.
    pub fn info(&self) -> Info {
        self.engine.info()
    }

    /// Counters as reported in `Status`.
    pub fn counters(&self) -> DeviceCounters {
        self.engine.counters
    }

    /// Records bytes the board lost before they reached the device (a
    /// receiver overrun).
    pub fn note_dropped(&mut self, bytes: u32) {
        self.engine.counters.dropped = self.engine.counters.dropped.saturating_add(bytes);
    }

    /// Handles received bytes; every answer packet is passed to `send`
    /// whole (at most [`MAX_PACKET`] bytes each).
    pub fn receive(&mut self, bytes: &[u8], send: &mut impl FnMut(&[u8])) {
        let engine = &mut self.engine;
        let decoder = &mut self.decoder;
        decoder.feed(bytes, |packet| engine.handle(packet, send));
    }

    /// Reads what `port` has (blocking until at least one byte), handles
    /// it and writes the answers.
    pub fn serve_once<S>(&mut self, port: &mut S) -> Result<(), S::Error>
    where
        S: embedded_io::Read + embedded_io::Write,
    {
        let mut buf = [0u8; 64];
        let n = port.read(&mut buf)?;
        let mut result = Ok(());
        self.receive(&buf[..n], &mut |packet| {
            if result.is_ok() {
                result = port.write_all(packet);
            }
        });
        result?;
        port.flush()
    }
}

// Out of line, behind `dyn`: one copy of the encoding for every answer the
// device sends (a device's flash is tight).
#[inline(never)]
fn send_message(message: &Message<'_>, send: &mut dyn FnMut(&[u8])) {
    let mut buf = [0u8; MAX_PACKET];
    // Every message the device sends fits MAX_PACKET by construction.
    if let Ok(n) = message.encode(&mut buf) {
        send(&buf[..n]);
    }
}

fn ack(request: impl Into<Option<Kind>>, code: Code, detail: u32, send: &mut impl FnMut(&[u8])) {
    send_message(
        &Message::Ack {
            request: request.into(),
            code,
            detail,
        },
        send,
    );
}

fn saturating_u16(v: usize) -> u16 {
    u16::try_from(v).unwrap_or(u16::MAX)
}

fn saturating_u32(v: usize) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

/// The `Ack` code and detail for a refused frame.
fn refusal(e: StreamError) -> (Code, u32) {
    match e {
        StreamError::WrongLength { expected, .. }
        | StreamError::Project(ProjectError::WrongLength { expected, .. }) => {
            (Code::WrongLength, saturating_u32(expected))
        }
        StreamError::NonFinite { channel }
        | StreamError::Project(ProjectError::NonFinite { channel }) => {
            (Code::NonFinite, saturating_u32(channel))
        }
        StreamError::OutOfOrder { .. } => (Code::OutOfOrder, 0),
        StreamError::DictionaryMismatch
        | StreamError::EmptyDictionary
        | StreamError::WeightsTooLarge
        | StreamError::Project(ProjectError::NoPreprocessing) => (Code::NoDictionary, 0),
        StreamError::LatencyTooLong { .. }
        | StreamError::BadConfig
        | StreamError::WindowNotPowerOfTwo => (Code::BadConfig, 0),
    }
}

// The device's shape: Rust repeats const parameters on every impl block.
impl<
        const D: usize,
        const P: usize,
        const Q: usize,
        const N: usize,
        const M: usize,
        const F: usize,
        const H: usize,
    > Engine<'_, D, P, Q, N, M, F, H>
{
    fn load_builtin(&mut self) -> Result<(), StartError> {
        self.uploading = false;
        self.last = None;
        let blob = self.builtin.unwrap_or(&[]);
        self.dict.load(blob).map_err(StartError::Blob)?;
        self.bind().map_err(StartError::Stream)
    }

    fn bind(&mut self) -> Result<(), StreamError> {
        let mut config = StreamConfig::for_dictionary(&self.dict, N);
        config.threshold = self.threshold;
        self.last = None;
        self.encoder.rebuild(&self.dict, config)
    }

    fn info(&self) -> Info {
        let config = self.encoder.config();
        Info {
            protocol: PROTOCOL_VERSION,
            capacity_channels: saturating_u16(D),
            capacity_primitives: saturating_u16(P),
            capacity_length: saturating_u16(Q),
            capacity_raw: saturating_u16(M),
            window: saturating_u16(N),
            latency: saturating_u16(config.latency),
            channels: saturating_u16(self.dict.channels()),
            raw_channels: saturating_u16(self.dict.raw_channels()),
            primitives: saturating_u16(self.dict.primitives().count()),
            dictionary_crc: self.dict.crc(),
            threshold: self.threshold,
            delta: config.delta,
        }
    }

    fn handle(&mut self, packet: Result<Message<'_>, WireError>, send: &mut impl FnMut(&[u8])) {
        let message = match packet {
            Ok(m) => m,
            Err(e) => {
                let _: WireError = e;
                self.counters.corrupt = self.counters.corrupt.saturating_add(1);
                ack(None, Code::Corrupt, self.counters.corrupt, send);
                return;
            }
        };
        match message {
            Message::Hello => send_message(&Message::Info(self.info()), send),
            Message::Reset => {
                self.encoder.reset();
                self.last = None;
                self.counters = DeviceCounters::default();
                ack(Kind::Reset, Code::Ok, 0, send);
            }
            Message::Flush => {
                let seq = self.last.map_or(0, |l| l.seq);
                let mut events = 0u32;
                self.encoder.flush(&self.dict, |o| {
                    if let Output::Event(e) = o {
                        events += 1;
                        send_event(seq, e, send);
                    }
                });
                self.last = None;
                ack(Kind::Flush, Code::Ok, events, send);
            }
            Message::Frame { seq, space, values } => self.frame(seq, space, values, send),
            Message::SetThreshold(t) => match self.encoder.set_threshold(t) {
                Ok(()) => {
                    self.threshold = t;
                    ack(Kind::SetThreshold, Code::Ok, 0, send);
                }
                Err(_) => ack(Kind::SetThreshold, Code::BadConfig, 0, send),
            },
            Message::DictBegin { len } => {
                self.last = None;
                self.encoder.reset();
                self.upload = self.dict.begin_upload(len as usize);
                self.uploading = true;
                ack(Kind::DictBegin, Code::Ok, len, send);
            }
            Message::DictChunk { offset, data } => {
                if !self.uploading {
                    ack(Kind::DictChunk, Code::BadRequest, offset, send);
                    return;
                }
                let upload = &mut self.upload;
                if offset as usize != upload.received() {
                    // A resend of a chunk already taken is acknowledged
                    // again; anything else is a gap.
                    let code = if (offset as usize) < upload.received() {
                        Code::Ok
                    } else {
                        Code::BadRequest
                    };
                    ack(
                        Kind::DictChunk,
                        code,
                        saturating_u32(upload.received()),
                        send,
                    );
                    return;
                }
                match self.dict.upload_chunk(upload, data) {
                    Ok(()) => ack(
                        Kind::DictChunk,
                        Code::Ok,
                        saturating_u32(upload.received()),
                        send,
                    ),
                    Err(e) => {
                        let _ = self.load_builtin();
                        ack(Kind::DictChunk, Code::BadDictionary, blob_detail(e), send);
                    }
                }
            }
            Message::DictCommit => {
                if !self.uploading {
                    ack(Kind::DictCommit, Code::BadRequest, 0, send);
                    return;
                }
                self.uploading = false;
                let result = self.dict.finish_upload(&self.upload);
                match result
                    .map_err(blob_detail)
                    .and_then(|()| self.bind().map_err(|e| refusal(e).1))
                {
                    Ok(()) => ack(Kind::DictCommit, Code::Ok, self.dict.crc(), send),
                    Err(detail) => {
                        let _ = self.load_builtin();
                        ack(Kind::DictCommit, Code::BadDictionary, detail, send);
                    }
                }
            }
            Message::DictBuiltin => {
                let code = match self.load_builtin() {
                    Ok(()) => Code::Ok,
                    Err(_) => Code::BadDictionary,
                };
                ack(Kind::DictBuiltin, code, self.dict.crc(), send);
            }
            // Device-to-host messages arriving here are out of place.
            Message::Info(_) | Message::Event(_) | Message::Status(_) | Message::Ack { .. } => {
                ack(message.kind(), Code::BadRequest, 0, send)
            }
        }
    }

    fn frame(&mut self, seq: u32, space: Space, values: Values<'_>, send: &mut impl FnMut(&[u8])) {
        if self.uploading || self.dict.is_empty() {
            self.refuse(Code::NoDictionary, 0, send);
            return;
        }
        let index = match self.last {
            None => i64::from(seq),
            Some(last) => {
                let ahead = seq.wrapping_sub(last.seq) as i32;
                if ahead == 0 {
                    // A resend whose answer was lost: answer again.
                    self.send_status(last, send);
                    return;
                }
                if ahead < 0 {
                    self.refuse(Code::OutOfOrder, last.seq, send);
                    return;
                }
                last.index + i64::from(ahead)
            }
        };
        let mut finals = 0u16;
        let mut events = 0u16;
        let mut emit = |o: Output| match o {
            Output::Activation(_) => finals = finals.saturating_add(1),
            Output::Event(e) => {
                events = events.saturating_add(1);
                send_event(seq, e, send);
            }
        };
        let result = match space {
            Space::Dictionary => {
                let mut frame = [0.0f32; D];
                match values.copy_to(&mut frame) {
                    Some(n) => self.encoder.push(&self.dict, index, &frame[..n], &mut emit),
                    None => Err(StreamError::WrongLength {
                        expected: self.dict.channels(),
                        actual: values.len(),
                    }),
                }
            }
            Space::Raw => {
                let mut raw = [0.0f32; M];
                match values.copy_to(&mut raw) {
                    Some(n) => self
                        .encoder
                        .push_raw(&self.dict, index, &raw[..n], &mut emit),
                    None => Err(StreamError::Project(ProjectError::WrongLength {
                        expected: self.dict.raw_channels(),
                        actual: values.len(),
                    })),
                }
            }
        };
        match result {
            Ok(report) => {
                if let Some(last) = self.last {
                    let skipped = (index - last.index - 1).max(0);
                    self.counters.missing = self
                        .counters
                        .missing
                        .saturating_add(u32::try_from(skipped).unwrap_or(u32::MAX));
                }
                self.counters.frames = self.counters.frames.saturating_add(1);
                let last = LastFrame {
                    seq,
                    index,
                    residual_norm: report.residual_norm,
                    finals,
                    events,
                };
                self.last = Some(last);
                self.send_status(last, send);
            }
            Err(e) => {
                let (code, detail) = refusal(e);
                self.refuse(code, detail, send);
            }
        }
    }

    fn refuse(&mut self, code: Code, detail: u32, send: &mut impl FnMut(&[u8])) {
        self.counters.rejected = self.counters.rejected.saturating_add(1);
        ack(Kind::Frame, code, detail, send);
    }

    fn send_status(&self, last: LastFrame, send: &mut impl FnMut(&[u8])) {
        send_message(
            &Message::Status(wire::Status {
                seq: last.seq,
                residual_norm: last.residual_norm,
                finals: last.finals,
                events: last.events,
                counters: self.counters,
            }),
            send,
        );
    }
}

fn send_event(seq: u32, e: Event, send: &mut impl FnMut(&[u8])) {
    send_message(&Message::Event(wire::Event::new(seq, &e)), send);
}

fn blob_detail(e: crate::blob::BlobError) -> u32 {
    use crate::blob::BlobError as B;
    match e {
        B::BadDimension { offset } | B::BadValue { offset } => saturating_u32(offset),
        B::Truncated { expected, .. } | B::TrailingBytes { expected, .. } => {
            saturating_u32(expected)
        }
        B::SizeMismatch { implied, .. } => saturating_u32(implied),
        B::CrcMismatch { computed, .. } => computed,
        B::OverCapacity { value, .. } => saturating_u32(value),
        B::BufferTooSmall { needed } => saturating_u32(needed),
        B::BadMagic | B::UnsupportedVersion(_) | B::UnknownFlags(_) | B::Unencodable => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blob::{Contents, Preprocessing};
    use crate::model::Primitives;
    use std::vec::Vec;

    type TestDevice = Device<'static, 2, 2, 8, 32, 3>;

    /// Two primitives over two channels, with a projection from three raw
    /// channels; `salt` varies the weights.
    fn blob(salt: f32) -> Vec<u8> {
        let mut w = [0.0f32; 2 * 16];
        for (k, v) in w.iter_mut().enumerate() {
            *v = libm::sinf(0.7 * k as f32 + salt);
        }
        let prims = Primitives::new(2, &[8, 5], &w, 16).unwrap();
        let mean = [0.1f32, -0.2, 0.3];
        let basis = [1.0f32, 0.0, 0.0, 1.0, 0.5, -0.5];
        let pre = Preprocessing {
            mean: &mean,
            basis: &basis,
        };
        let mut out = vec![0u8; 512];
        let contents = Contents {
            primitives: &prims,
            preprocessing: Some(&pre),
            delta: 1.0,
            scale: 1.0,
        };
        let n = contents.write(&mut out).unwrap();
        out.truncate(n);
        out
    }

    fn builtin() -> &'static [u8] {
        std::boxed::Box::leak(blob(0.0).into_boxed_slice())
    }

    fn frames(n: usize) -> Vec<[f32; 2]> {
        (0..n)
            .map(|t| {
                let t = t as f32;
                [libm::sinf(0.3 * t), libm::cosf(0.11 * t) * 0.5]
            })
            .collect()
    }

    /// Sends messages, returns every answer.
    fn exchange(dev: &mut TestDevice, messages: &[Message<'_>]) -> Vec<Message<'static>> {
        let mut wire = Vec::new();
        for m in messages {
            let mut buf = [0u8; MAX_PACKET];
            let n = m.encode(&mut buf).unwrap();
            wire.extend_from_slice(&buf[..n]);
        }
        raw_exchange(dev, &wire)
    }

    fn raw_exchange(dev: &mut TestDevice, wire: &[u8]) -> Vec<Message<'static>> {
        let mut out = Vec::new();
        dev.receive(wire, &mut |p| out.extend_from_slice(p));
        let mut answers = Vec::new();
        Decoder::new().feed(&out, |m| answers.push(m.unwrap().detach().unwrap()));
        answers
    }

    fn frame(seq: u32, v: &[f32]) -> Message<'_> {
        Message::Frame {
            seq,
            space: Space::Dictionary,
            values: Values::Floats(v),
        }
    }

    fn started() -> TestDevice {
        let mut dev = TestDevice::new();
        dev.start(builtin()).unwrap();
        dev
    }

    #[test]
    fn hello_reports_capacities_and_the_dictionary() {
        let mut dev = started();
        let answers = exchange(&mut dev, &[Message::Hello]);
        let [Message::Info(info)] = answers[..] else {
            panic!("{answers:?}")
        };
        assert_eq!(info.protocol, PROTOCOL_VERSION);
        assert_eq!(
            (
                info.capacity_channels,
                info.capacity_primitives,
                info.capacity_length
            ),
            (2, 2, 8)
        );
        assert_eq!((info.window, info.latency, info.capacity_raw), (32, 24, 3));
        assert_eq!(
            (info.channels, info.raw_channels, info.primitives),
            (2, 3, 2)
        );
        assert_eq!(info.dictionary_crc, dev.dictionary().crc());
        assert_eq!(info.threshold, DEFAULT_THRESHOLD);
    }

    /// The device's events are the encoder's, frame by frame.
    #[test]
    fn events_and_status_match_the_encoder_run_directly() {
        let mut dev = started();
        let mut dict = Dictionary::<2, 2, 8, 3>::new();
        dict.load(builtin()).unwrap();
        let mut enc =
            StreamEncoder::<2, 2, 8, 32>::new(&dict, StreamConfig::for_dictionary(&dict, 32))
                .unwrap();
        enc.set_threshold(0.1).unwrap();
        assert_eq!(
            exchange(&mut dev, &[Message::SetThreshold(0.1)]),
            [Message::Ack {
                request: Some(Kind::SetThreshold),
                code: Code::Ok,
                detail: 0
            }]
        );
        let mut events = 0;
        for (t, y) in frames(200).iter().enumerate() {
            let mut expect = Vec::new();
            let report = enc
                .push(&dict, t as i64, y, |o: Output| {
                    if let Output::Event(e) = o {
                        expect.push(Message::Event(wire::Event {
                            seq: t as u32,
                            primitive: e.primitive as u16,
                            first: e.first,
                            centre: e.centre,
                            strength: e.strength,
                            observed: e.observed,
                        }));
                    }
                })
                .unwrap();
            let answers = exchange(&mut dev, &[frame(t as u32, y)]);
            let (status, got) = answers.split_last().unwrap();
            assert_eq!(got, &expect[..], "frame {t}");
            events += got.len();
            let Message::Status(wire::Status {
                seq,
                residual_norm,
                counters,
                ..
            }) = *status
            else {
                panic!("{status:?}")
            };
            assert_eq!(seq, t as u32);
            assert_eq!(residual_norm.to_bits(), report.residual_norm.to_bits());
            assert_eq!(counters.frames, t as u32 + 1);
        }
        let mut expect = Vec::new();
        enc.flush(&dict, |o| {
            if let Output::Event(e) = o {
                expect.push(Message::Event(wire::Event {
                    seq: 199,
                    primitive: e.primitive as u16,
                    first: e.first,
                    centre: e.centre,
                    strength: e.strength,
                    observed: e.observed,
                }))
            }
        });
        let answers = exchange(&mut dev, &[Message::Flush]);
        let (ack, got) = answers.split_last().unwrap();
        assert_eq!(got, &expect[..]);
        assert!(matches!(
            ack,
            Message::Ack {
                request: Some(Kind::Flush),
                code: Code::Ok,
                ..
            }
        ));
        assert!(events + got.len() > 5, "the test must see events");
    }

    #[test]
    fn a_resent_frame_is_answered_again_not_encoded_twice() {
        let mut dev = started();
        let f = frames(3);
        exchange(&mut dev, &[frame(0, &f[0])]);
        let first = exchange(&mut dev, &[frame(1, &f[1])]);
        let again = exchange(&mut dev, &[frame(1, &f[1])]);
        assert_eq!(first, again);
        assert_eq!(dev.counters().frames, 2);
        // An older one is refused.
        let old = exchange(&mut dev, &[frame(0, &f[0])]);
        assert_eq!(
            old,
            [Message::Ack {
                request: Some(Kind::Frame),
                code: Code::OutOfOrder,
                detail: 1
            }]
        );
        // A skipped number marks a frame missing.
        exchange(&mut dev, &[frame(3, &f[2])]);
        assert_eq!((dev.counters().missing, dev.counters().rejected), (1, 1));
    }

    #[test]
    fn bad_frames_are_refused_and_counted() {
        let mut dev = started();
        let answers = exchange(
            &mut dev,
            &[
                frame(0, &[1.0, f32::NAN]),
                frame(0, &[1.0, 2.0, 3.0]),
                frame(0, &[0.0; 9]),
                Message::Frame {
                    seq: 0,
                    space: Space::Raw,
                    values: Values::Floats(&[1.0, f32::INFINITY, 0.0]),
                },
            ],
        );
        let codes: Vec<(Code, u32)> = answers
            .iter()
            .map(|m| match *m {
                Message::Ack { code, detail, .. } => (code, detail),
                _ => panic!("{m:?}"),
            })
            .collect();
        assert_eq!(
            codes,
            [
                (Code::NonFinite, 1),
                (Code::WrongLength, 2),
                (Code::WrongLength, 2),
                (Code::NonFinite, 1)
            ]
        );
        assert_eq!(dev.counters().rejected, 4);
        assert_eq!(dev.counters().frames, 0);
        // Raw frames are projected by the stored PCA.
        let raw = exchange(
            &mut dev,
            &[Message::Frame {
                seq: 0,
                space: Space::Raw,
                values: Values::Floats(&[1.0, 2.0, 0.5]),
            }],
        );
        assert!(
            matches!(raw[..], [Message::Status(wire::Status { seq: 0, .. })]),
            "{raw:?}"
        );
    }

    #[test]
    fn garbage_is_counted_answered_and_never_an_event() {
        let mut dev = started();
        let mut rng = 0x1234_5678u32;
        let mut garbage = [0u8; 4096];
        for b in garbage.iter_mut() {
            rng ^= rng << 13;
            rng ^= rng >> 17;
            rng ^= rng << 5;
            *b = rng as u8;
        }
        let answers = raw_exchange(&mut dev, &garbage);
        assert!(!answers.is_empty());
        for a in &answers {
            assert!(
                matches!(
                    a,
                    Message::Ack {
                        request: None,
                        code: Code::Corrupt,
                        ..
                    }
                ),
                "{a:?}"
            );
        }
        assert_eq!(dev.counters().corrupt as usize, answers.len());
        assert_eq!(dev.counters().frames, 0);
        // And the device still works: the frame's leading delimiter ends
        // whatever the garbage left half-received.
        let answers = exchange(&mut dev, &[frame(0, &[0.5, 0.5])]);
        let (last, before) = answers.split_last().unwrap();
        assert!(matches!(last, Message::Status(_)), "{answers:?}");
        assert!(before.len() <= 1);
    }

    fn upload_messages(bytes: &[u8]) -> Vec<Message<'_>> {
        let mut m = vec![Message::DictBegin {
            len: bytes.len() as u32,
        }];
        for (k, chunk) in bytes.chunks(100).enumerate() {
            m.push(Message::DictChunk {
                offset: 100 * k as u32,
                data: chunk,
            });
        }
        m.push(Message::DictCommit);
        m
    }

    #[test]
    fn a_dictionary_uploaded_over_the_protocol_replaces_the_builtin() {
        let mut dev = started();
        let builtin_crc = dev.dictionary().crc();
        let other = blob(1.5);
        let answers = exchange(&mut dev, &upload_messages(&other));
        let Some(&Message::Ack { code, detail, .. }) = answers.last() else {
            panic!()
        };
        assert_eq!(code, Code::Ok, "{answers:?}");
        let mut expect = Dictionary::<2, 2, 8, 3>::new();
        expect.load(&other).unwrap();
        assert_eq!(detail, expect.crc());
        assert_eq!(dev.info().dictionary_crc, expect.crc());
        assert_ne!(expect.crc(), builtin_crc);
        // Frames are encoded with it.
        assert!(matches!(
            exchange(&mut dev, &[frame(0, &[0.5, 0.5])])[..],
            [Message::Status(_)]
        ));
        // Back to the built-in one.
        exchange(&mut dev, &[Message::DictBuiltin]);
        assert_eq!(dev.info().dictionary_crc, builtin_crc);
    }

    #[test]
    fn a_corrupt_upload_falls_back_to_the_builtin() {
        let builtin_crc = started().dictionary().crc();
        let good = blob(2.0);
        for at in (0..good.len()).step_by(7) {
            let mut dev = started();
            let mut bad = good.clone();
            bad[at] ^= 0x40;
            let answers = exchange(&mut dev, &upload_messages(&bad));
            let refused = answers.iter().any(|m| {
                matches!(
                    m,
                    Message::Ack {
                        code: Code::BadDictionary,
                        ..
                    }
                )
            });
            assert!(refused, "byte {at}: {answers:?}");
            assert_eq!(dev.info().dictionary_crc, builtin_crc, "byte {at}");
            assert!(matches!(
                exchange(&mut dev, &[frame(0, &[0.5, 0.5])])[..],
                [Message::Status(_)]
            ));
        }
        // Frames during an upload are refused, not encoded.
        let mut dev = started();
        let answers = exchange(
            &mut dev,
            &[Message::DictBegin { len: 64 }, frame(0, &[0.5, 0.5])],
        );
        assert!(matches!(
            answers[1],
            Message::Ack {
                code: Code::NoDictionary,
                ..
            }
        ));
        // A chunk out of place is refused.
        let mut dev = started();
        let answers = exchange(
            &mut dev,
            &[Message::DictChunk {
                offset: 0,
                data: &[1],
            }],
        );
        assert!(matches!(
            answers[0],
            Message::Ack {
                code: Code::BadRequest,
                ..
            }
        ));
    }

    /// An in-memory serial port: what the host wrote, what the device wrote.
    struct MemoryPort {
        rx: std::collections::VecDeque<u8>,
        tx: Vec<u8>,
    }

    impl embedded_io::ErrorType for MemoryPort {
        type Error = core::convert::Infallible;
    }

    impl embedded_io::Read for MemoryPort {
        fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
            let n = buf.len().min(self.rx.len());
            for b in buf[..n].iter_mut() {
                *b = self.rx.pop_front().unwrap_or(0);
            }
            Ok(n)
        }
    }

    impl embedded_io::Write for MemoryPort {
        fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
            self.tx.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> Result<(), Self::Error> {
            Ok(())
        }
    }

    #[test]
    fn serve_once_speaks_over_an_embedded_io_port() {
        let mut dev = started();
        let mut buf = [0u8; MAX_PACKET];
        let n = Message::Hello.encode(&mut buf).unwrap();
        let mut port = MemoryPort {
            rx: buf[..n].iter().copied().collect(),
            tx: Vec::new(),
        };
        while !port.rx.is_empty() {
            dev.serve_once(&mut port).unwrap();
        }
        let mut got = Vec::new();
        Decoder::new().feed(&port.tx, |m| got.push(m.unwrap().kind()));
        assert_eq!(got, [Kind::Info]);
    }
}
