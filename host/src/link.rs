//! The host side of the serial protocol ([`stprim_core::wire`]): opening a
//! port with errors a person can act on, a [`Link`] that sends requests and
//! collects a device's answers (resending what a corrupt line lost), the
//! capture format `stprim listen --record` writes, and the `replay` and
//! `listen` loops behind the commands.
//!
//! # Capture format, version 1
//!
//! What crossed the line, byte for byte, with the time it was seen, so that a
//! session can be decoded again later (`stprim listen --input FILE`).
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `b"STPCAP1\n"` |
//! | 8 | … | records, to the end of the file |
//!
//! A record: `micros: u64` (since the capture began), `direction: u8` (0 =
//! from the device, 1 = to the device), `len: u32`, then `len` bytes, all
//! little-endian. A file that ends inside a record is truncated: the reader
//! names the byte offset of the record and keeps what came before.

use crate::error::{Error, Result};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};
use stprim_core::wire::{
    Code, Decoder, Event, Info, Kind, Message, Space, Status, Values, MAX_CHUNK, MAX_PACKET,
};

/// Magic bytes of a capture file.
pub const CAPTURE_MAGIC: [u8; 8] = *b"STPCAP1\n";

/// Opens a serial device (a tty, a pty, a USB adapter) at `baud`, with a
/// short read timeout so that the caller can keep its own deadlines.
pub fn open_port(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(20))
        .open()
        .map_err(|e| port_error(path, &e))
}

/// What a person should read when `path` cannot be opened.
pub fn port_error(path: &str, e: &serialport::Error) -> Error {
    use serialport::ErrorKind as K;
    use std::io::ErrorKind as Io;
    let why = match e.kind() {
        K::NoDevice | K::Io(Io::NotFound) => "no such serial port".to_string(),
        K::Io(Io::PermissionDenied) => {
            "permission denied (is your user in the `dialout` group?)".to_string()
        }
        K::InvalidInput => format!("not a usable serial port: {}", e.description),
        _ => format!("cannot open: {}", e.description),
    };
    Error::new(format!("{path}: {why}"))
}

/// Which way bytes went, in a capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Sent by the device.
    FromDevice,
    /// Sent to the device.
    ToDevice,
}

/// Writes a capture file as bytes pass.
pub struct CaptureWriter {
    file: std::io::BufWriter<std::fs::File>,
    path: std::path::PathBuf,
    start: Instant,
}

impl CaptureWriter {
    /// Creates `path` and writes the magic.
    pub fn create(path: &Path) -> Result<Self> {
        let file = std::fs::File::create(path)
            .map_err(|e| Error::file(path, format!("cannot create: {e}")))?;
        let mut w = CaptureWriter {
            file: std::io::BufWriter::new(file),
            path: path.to_path_buf(),
            start: Instant::now(),
        };
        w.put(&CAPTURE_MAGIC)?;
        Ok(w)
    }

    fn put(&mut self, bytes: &[u8]) -> Result<()> {
        self.file
            .write_all(bytes)
            .map_err(|e| Error::file(&self.path, format!("cannot write: {e}")))
    }

    /// Appends one record (and flushes it, so an interrupted capture keeps
    /// everything up to the interruption).
    pub fn record(&mut self, direction: Direction, bytes: &[u8]) -> Result<()> {
        let micros = self.start.elapsed().as_micros() as u64;
        self.put(&micros.to_le_bytes())?;
        self.put(&[u8::from(direction == Direction::ToDevice)])?;
        self.put(&(bytes.len() as u32).to_le_bytes())?;
        self.put(bytes)?;
        self.file
            .flush()
            .map_err(|e| Error::file(&self.path, format!("cannot write: {e}")))
    }
}

/// One record of a capture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CaptureRecord {
    /// Microseconds since the capture began.
    pub micros: u64,
    /// Which way the bytes went.
    pub direction: Direction,
    /// The bytes.
    pub bytes: Vec<u8>,
}

/// Reads a capture file: its records, and an error if it ends inside one
/// (the records before it are still returned).
pub fn read_capture(path: &Path) -> Result<(Vec<CaptureRecord>, Option<Error>)> {
    parse_capture(&crate::error::read_file(path)?, path)
}

/// [`read_capture`] of a file's bytes (`path` names it in errors).
pub fn parse_capture(data: &[u8], path: &Path) -> Result<(Vec<CaptureRecord>, Option<Error>)> {
    if data.len() < CAPTURE_MAGIC.len() || data[..8] != CAPTURE_MAGIC {
        return Err(Error::file(
            path,
            "not a stprim capture (expected the magic STPCAP1 at byte 0)",
        ));
    }
    let mut records = Vec::new();
    let mut at = 8;
    while at < data.len() {
        let header = data.get(at..at + 13);
        let Some(h) = header else {
            let e = Error::file(
                path,
                format!(
                    "truncated record header at byte {at} ({} of 13 bytes)",
                    data.len() - at
                ),
            );
            return Ok((records, Some(e)));
        };
        let micros = u64::from_le_bytes(h[..8].try_into().unwrap_or([0; 8]));
        let direction = match h[8] {
            0 => Direction::FromDevice,
            1 => Direction::ToDevice,
            d => {
                let e = Error::file(path, format!("bad direction {d} at byte {}", at + 8));
                return Ok((records, Some(e)));
            }
        };
        let len = u32::from_le_bytes(h[9..13].try_into().unwrap_or([0; 4])) as usize;
        let Some(bytes) = data.get(at + 13..(at + 13).saturating_add(len)) else {
            let e = Error::file(
                path,
                format!(
                    "truncated record at byte {at}: {len} bytes declared, {} present",
                    data.len() - at - 13
                ),
            );
            return Ok((records, Some(e)));
        };
        records.push(CaptureRecord {
            micros,
            direction,
            bytes: bytes.to_vec(),
        });
        at += 13 + len;
    }
    Ok((records, None))
}

/// Decodes bytes from a device into owned messages, counting corrupt ones.
#[derive(Debug, Default)]
pub struct Inbox {
    decoder: Decoder,
    queue: VecDeque<Message<'static>>,
}

impl Inbox {
    /// Feeds received bytes.
    pub fn feed(&mut self, bytes: &[u8]) {
        let queue = &mut self.queue;
        self.decoder.feed(bytes, |m| {
            if let Some(m) = m.ok().and_then(Message::detach) {
                queue.push_back(m);
            }
        });
    }

    /// The next decoded message.
    pub fn pop(&mut self) -> Option<Message<'static>> {
        self.queue.pop_front()
    }

    /// Packets that arrived corrupt.
    pub fn corrupt(&self) -> u32 {
        self.decoder.counters().corrupt
    }
}

/// A conversation with a device over a byte port.
pub struct Link<P: Read + Write> {
    port: P,
    name: String,
    inbox: Inbox,
    capture: Option<CaptureWriter>,
    /// How long to wait for an answer before sending again.
    pub answer_timeout: Duration,
    /// How many times to send a request before giving up.
    pub attempts: usize,
    /// Requests sent again (after a corrupt-packet notice or a timeout).
    pub resends: u64,
    corrupt_rate: f64,
    rng: crate::synth::SplitMix,
    /// Bytes the injector changed.
    pub corrupted_bytes: u64,
    /// Packets the injector changed (each one the device must count, but
    /// see `corrupted_delimiters`).
    pub corrupted_packets: u64,
    /// Of those, packets whose delimiter (a zero byte: COBS leaves no other)
    /// the injector changed: such a packet runs into the next one, and the
    /// device counts the two as one corrupt packet.
    pub corrupted_delimiters: u64,
}

/// How a frame fared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameOutcome {
    /// Encoded; the device's status.
    Encoded {
        /// Residual norm after the frame.
        residual_norm: f32,
        /// The device's counters after it.
        counters: stprim_core::wire::DeviceCounters,
    },
    /// Refused by the device (its `Ack`'s [`Code`] and detail).
    Refused(Code, u32),
}

impl<P: Read + Write> Link<P> {
    /// A link over `port`; `name` is used in messages.
    pub fn new(port: P, name: impl Into<String>) -> Self {
        Link {
            port,
            name: name.into(),
            inbox: Inbox::default(),
            capture: None,
            answer_timeout: Duration::from_millis(500),
            attempts: 20,
            resends: 0,
            corrupt_rate: 0.0,
            rng: crate::synth::SplitMix::new(1),
            corrupted_bytes: 0,
            corrupted_packets: 0,
            corrupted_delimiters: 0,
        }
    }

    /// Records everything that crosses the link.
    pub fn record_to(&mut self, capture: CaptureWriter) {
        self.capture = Some(capture);
    }

    /// Changes each byte sent with probability `rate` (a test of the
    /// device's and the protocol's handling of a bad line), seeded.
    pub fn inject_errors(&mut self, rate: f64, seed: u64) {
        self.corrupt_rate = rate;
        self.rng = crate::synth::SplitMix::new(seed);
    }

    /// Corrupt packets received from the device.
    pub fn corrupt_received(&self) -> u32 {
        self.inbox.corrupt()
    }

    fn gone(&self, e: impl std::fmt::Display) -> Error {
        Error::new(format!("{}: device gone: {e}", self.name))
    }

    /// Sends one message.
    pub fn send(&mut self, message: &Message<'_>) -> Result<()> {
        let mut buf = [0u8; MAX_PACKET];
        let n = message
            .encode(&mut buf)
            .map_err(|e| Error::new(format!("cannot encode {message:?}: {e}")))?;
        let bytes = &mut buf[..n];
        if self.corrupt_rate > 0.0 {
            let before = self.corrupted_bytes;
            let mut delimiter = false;
            for b in bytes.iter_mut() {
                if self.rng.uniform() < self.corrupt_rate {
                    delimiter |= *b == 0;
                    *b ^= (self.rng.next_u64() % 255 + 1) as u8;
                    self.corrupted_bytes += 1;
                }
            }
            self.corrupted_packets += u64::from(self.corrupted_bytes > before);
            self.corrupted_delimiters += u64::from(delimiter);
        }
        if let Some(c) = self.capture.as_mut() {
            c.record(Direction::ToDevice, bytes)?;
        }
        self.port.write_all(bytes).map_err(|e| self.gone(e))?;
        self.port.flush().map_err(|e| self.gone(e))
    }

    /// The next message from the device, waiting until `deadline`.
    pub fn receive(&mut self, deadline: Instant) -> Result<Option<Message<'static>>> {
        loop {
            if let Some(m) = self.inbox.pop() {
                return Ok(Some(m));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            let mut buf = [0u8; 1024];
            match self.port.read(&mut buf) {
                Ok(0) => return Err(self.gone("end of stream")),
                Ok(n) => {
                    if let Some(c) = self.capture.as_mut() {
                        c.record(Direction::FromDevice, &buf[..n])?;
                    }
                    self.inbox.feed(&buf[..n]);
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(self.gone(e)),
            }
        }
    }

    /// Sends `request` until an answer `accept` takes arrives (resending
    /// after a corrupt-packet notice or a timeout); events on the way go to
    /// `on_event`.
    fn request<T>(
        &mut self,
        request: &Message<'_>,
        mut accept: impl FnMut(&Message<'static>) -> Option<T>,
        on_event: &mut dyn FnMut(Event),
    ) -> Result<T> {
        for attempt in 0..self.attempts {
            if attempt > 0 {
                self.resends += 1;
            }
            self.send(request)?;
            let deadline = Instant::now() + self.answer_timeout;
            while let Some(m) = self.receive(deadline)? {
                if let Message::Event(e) = m {
                    on_event(e);
                    continue;
                }
                if let Message::Ack {
                    request: None,
                    code: Code::Corrupt,
                    ..
                } = m
                {
                    // The device saw a corrupt packet: ours, most likely.
                    break;
                }
                if let Some(t) = accept(&m) {
                    return Ok(t);
                }
            }
        }
        Err(Error::new(format!(
            "{}: no answer to {:?} after {} tries",
            self.name,
            request.kind(),
            self.attempts
        )))
    }

    /// Asks the device what it is.
    pub fn hello(&mut self) -> Result<Info> {
        self.request(
            &Message::Hello,
            |m| match m {
                Message::Info(i) => Some(*i),
                _ => None,
            },
            &mut |_| {},
        )
    }

    fn simple(
        &mut self,
        request: &Message<'_>,
        on_event: &mut dyn FnMut(Event),
    ) -> Result<(Code, u32)> {
        let want = request.kind();
        self.request(
            request,
            |m| match *m {
                Message::Ack {
                    request,
                    code,
                    detail,
                } if request == Some(want) => Some((code, detail)),
                _ => None,
            },
            on_event,
        )
    }

    /// Drops the device's stream state and counters.
    pub fn reset(&mut self) -> Result<()> {
        match self.simple(&Message::Reset, &mut |_| {})? {
            (Code::Ok, _) => Ok(()),
            (c, d) => Err(Error::new(format!(
                "{}: reset refused (code {c}, {d})",
                self.name
            ))),
        }
    }

    /// Sets the event threshold.
    pub fn set_threshold(&mut self, threshold: f32) -> Result<()> {
        match self.simple(&Message::SetThreshold(threshold), &mut |_| {})? {
            (Code::Ok, _) => Ok(()),
            (c, _) => Err(Error::new(format!(
                "{}: threshold {threshold} refused (code {c})",
                self.name
            ))),
        }
    }

    /// Ends the stream: the remaining events arrive.
    pub fn flush(&mut self, on_event: &mut dyn FnMut(Event)) -> Result<()> {
        self.simple(&Message::Flush, on_event).map(|_| ())
    }

    /// Sends one frame and waits for its fate.
    pub fn frame(
        &mut self,
        seq: u32,
        values: &[f32],
        space: Space,
        on_event: &mut dyn FnMut(Event),
    ) -> Result<FrameOutcome> {
        let message = Message::Frame {
            seq,
            space,
            values: Values::Floats(values),
        };
        self.request(
            &message,
            |m| match *m {
                Message::Status(Status {
                    seq: s,
                    residual_norm,
                    counters,
                    ..
                }) if s == seq => Some(FrameOutcome::Encoded {
                    residual_norm,
                    counters,
                }),
                Message::Ack {
                    request: Some(Kind::Frame),
                    code,
                    detail,
                } => Some(FrameOutcome::Refused(code, detail)),
                _ => None,
            },
            on_event,
        )
    }

    /// Uploads a dictionary blob; returns the CRC the device reports.
    pub fn upload(&mut self, blob: &[u8]) -> Result<u32> {
        let fail = |name: &str, what: &str, c: Code, d: u32| {
            Error::new(format!(
                "{name}: dictionary upload refused at {what} (code {c}, detail {d})"
            ))
        };
        let len = blob.len() as u32;
        match self.simple(&Message::DictBegin { len }, &mut |_| {})? {
            (Code::Ok, _) => {}
            (c, d) => return Err(fail(&self.name, "the start", c, d)),
        }
        for (k, chunk) in blob.chunks(MAX_CHUNK).enumerate() {
            let offset = (k * MAX_CHUNK) as u32;
            match self.simple(
                &Message::DictChunk {
                    offset,
                    data: chunk,
                },
                &mut |_| {},
            )? {
                (Code::Ok, _) => {}
                (c, d) => return Err(fail(&self.name, &format!("byte {offset}"), c, d)),
            }
        }
        match self.simple(&Message::DictCommit, &mut |_| {})? {
            (Code::Ok, crc) => Ok(crc),
            (c, d) => Err(fail(&self.name, "the commit", c, d)),
        }
    }
}

/// What a replay collected.
#[derive(Debug, Clone, Default)]
pub struct ReplayRun {
    /// Events, in the order the device sent them.
    pub events: Vec<Event>,
    /// Frames the device refused: (frame, code, detail).
    pub refused: Vec<(usize, Code, u32)>,
    /// The device's counters after the last frame it encoded.
    pub counters: stprim_core::wire::DeviceCounters,
    /// Seconds from the first frame to the end of the flush.
    pub seconds: f64,
}

/// Streams frames (`channels` values each, frame `k` as sequence number
/// `k`) to a device: reset, every frame (paced to `rate` frames per second
/// if given) but those `mask` marks missing (the skipped sequence numbers
/// tell the device), flush.
pub fn replay_frames<P: Read + Write>(
    link: &mut Link<P>,
    values: &[f32],
    channels: usize,
    mask: Option<&[bool]>,
    space: Space,
    rate: Option<f64>,
) -> Result<ReplayRun> {
    link.reset()?;
    let mut run = ReplayRun::default();
    let start = Instant::now();
    for (k, row) in values.chunks_exact(channels.max(1)).enumerate() {
        if mask.is_some_and(|m| !m.get(k).copied().unwrap_or(true)) {
            continue;
        }
        if let Some(rate) = rate {
            let due = start + Duration::from_secs_f64(k as f64 / rate);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let events = &mut run.events;
        match link.frame(k as u32, row, space, &mut |e| events.push(e))? {
            FrameOutcome::Encoded { counters, .. } => run.counters = counters,
            FrameOutcome::Refused(code, detail) => run.refused.push((k, code, detail)),
        }
    }
    let events = &mut run.events;
    link.flush(&mut |e| events.push(e))?;
    run.seconds = start.elapsed().as_secs_f64();
    Ok(run)
}

/// The frames to send a device, and in which channels: the dictionary's
/// channels, projected here with the dictionary's stored PCA (in `f32`, as
/// the encoder's `push_raw` does, so the device sees the very frames the
/// host encodes) when the input is raw and the device cannot project; raw
/// frames to a device that holds the projection.
pub fn frames_for_device(
    dict: Option<&crate::Dictionary>,
    frames: &crate::io::csv::Frames,
    info: &Info,
    input: &Path,
) -> Result<(Vec<f32>, usize, Space)> {
    let as_f32 = || {
        frames
            .values
            .iter()
            .map(|&v| v as f32)
            .collect::<Vec<f32>>()
    };
    let device_raw = usize::from(info.raw_channels);
    match dict {
        Some(d) if frames.channels != d.channels && device_raw == frames.channels => {
            Ok((as_f32(), frames.channels, Space::Raw))
        }
        Some(d) if frames.channels != d.channels => {
            let fixed = crate::infer::stream::fixed_dictionary(d)?;
            let mut projected = Vec::with_capacity(frames.values.len() / frames.channels.max(1) * d.channels);
            let mut raw = vec![0.0f32; frames.channels];
            for (t, row) in frames.values.chunks_exact(frames.channels.max(1)).enumerate() {
                for (r, &v) in raw.iter_mut().zip(row) {
                    *r = v as f32;
                }
                let mut y = [0.0f32; crate::infer::stream::MAX_CHANNELS];
                fixed
                    .project(&raw, &mut y)
                    .map_err(|e| Error::file(input, format!("frame {t}: cannot project: {e}")))?;
                projected.extend_from_slice(&y[..d.channels]);
            }
            Ok((projected, d.channels, Space::Dictionary))
        }
        _ if frames.channels == usize::from(info.channels) => {
            Ok((as_f32(), frames.channels, Space::Dictionary))
        }
        _ if frames.channels == device_raw && device_raw > 0 => Ok((as_f32(), frames.channels, Space::Raw)),
        _ => Err(Error::file(
            input,
            format!(
                "{} channels, but the device takes {} (or {} raw); pass --dict to project raw frames",
                frames.channels, info.channels, info.raw_channels
            ),
        )),
    }
}

/// CRCs a device reports for `dict`: its blob without the PCA (what a
/// device that takes projected frames holds), and with it.
pub fn dictionary_crcs(dict: &crate::io::dictionary::Dictionary) -> Result<Vec<u32>> {
    let mut bare = dict.clone();
    bare.preprocessing = None;
    let crc = |b: Vec<u8>| stprim_core::blob::crc32(&b[..b.len().saturating_sub(4)]);
    Ok(vec![crc(bare.to_blob()?), crc(dict.to_blob()?)])
}
