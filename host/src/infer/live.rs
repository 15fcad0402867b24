//! A live stream through the device's streaming encoder: frames as they
//! arrive (from a pipe, a FIFO, a serial port), each event out the moment
//! it is final, with the frame that made it final and how long after that
//! frame's arrival it came out. Frames come as text lines
//! ([`stream_live`]) or as the wire protocol's packets ([`stream_packets`],
//! through the device's own application code). Lines or packets that are
//! not frames are counted and skipped as missing frames; the stream goes
//! on.

use crate::error::{Error, Result};
use crate::infer::stream::{
    config_for, fixed_dictionary, new_encoder, StreamOptions, MAX_CHANNELS, MAX_FREE, MAX_HELD,
    MAX_LENGTH, MAX_PRIMITIVES, MAX_RAW, MAX_WINDOW,
};
use crate::io::dictionary::Dictionary;
use crate::io::lines::{Arrival, Line};
use std::io::Read;
use std::time::Instant;
use stprim_core::device::Device;
use stprim_core::stream::{Counters, Output, StreamConfig};
use stprim_core::wire::{self, Code, Decoder, Kind, Message, MAX_PACKET};

/// An event as it came out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveEvent {
    /// The occurrence, as a device sends it (`seq` is the frame that made
    /// it final, modulo 2³²).
    pub event: wire::Event,
    /// The frame whose arrival made it final (the last frame at the end of
    /// input).
    pub frame: i64,
    /// Milliseconds from that frame's arrival to the event.
    pub delay_ms: f64,
}

/// What a live stream did.
#[derive(Debug, Clone)]
pub struct LiveRun {
    /// Frames pushed (bad lines not counted).
    pub frames: usize,
    /// Lines that were not frames: their numbers and why.
    pub bad: Vec<(usize, String)>,
    /// Events, in order.
    pub events: Vec<LiveEvent>,
    /// The encoder's counters.
    pub counters: Counters,
    /// The encoder's settings.
    pub config: StreamConfig,
    /// Its window.
    pub window: usize,
    /// Seconds from the first line to the end.
    pub seconds: f64,
}

impl LiveRun {
    /// The median and the largest delay from a frame's arrival to the
    /// events it made final, in milliseconds (`None` without events).
    pub fn delays(&self) -> Option<(f64, f64)> {
        let mut d: Vec<f64> = self.events.iter().map(|e| e.delay_ms).collect();
        if d.is_empty() {
            return None;
        }
        d.sort_by(f64::total_cmp);
        let median = if d.len() % 2 == 1 {
            d[d.len() / 2]
        } else {
            0.5 * (d[d.len() / 2 - 1] + d[d.len() / 2])
        };
        Some((median, d[d.len() - 1]))
    }
}

/// Streams `lines` through the encoder of `dict` until they end (or
/// `stop` says so after a line): frames of the dictionary's width are
/// encoded as they are, frames of its stored projection's raw width
/// projected first. Every line that is a frame or a bad line takes the next
/// frame index, so a bad line is a missing frame. `on_line` sees every
/// line as it arrives (to record it), `on_event` every event the moment it
/// is final.
pub fn stream_live(
    dict: &Dictionary,
    lines: impl Iterator<Item = Arrival>,
    options: &StreamOptions,
    mut stop: impl FnMut() -> bool,
    mut on_line: impl FnMut(&Arrival),
    mut on_event: impl FnMut(&LiveEvent),
) -> Result<LiveRun> {
    let fixed = fixed_dictionary(dict)?;
    let (config, window) = config_for(&fixed, options)?;
    let mut encoder = new_encoder(&fixed, config)?;
    let mut run = LiveRun {
        frames: 0,
        bad: Vec::new(),
        events: Vec::new(),
        counters: Counters::default(),
        config,
        window,
        seconds: 0.0,
    };
    let start = Instant::now();
    let mut index: i64 = 0;
    let mut last = (0i64, start);
    let mut buf = Vec::new();
    for arrival in lines {
        on_line(&arrival);
        match &arrival.line {
            Line::Header(_) => {}
            Line::Bad(why) => {
                run.bad.push((arrival.number, why.clone()));
                index += 1;
            }
            Line::Frame(values) => {
                buf.clear();
                buf.extend(values.iter().map(|&v| v as f32));
                let (frame, at) = (index, arrival.at);
                let mut emit = |o: Output| deliver(o, frame, at, &mut on_event, &mut run.events);
                // A frame the encoder refuses (values too large) is counted
                // by it and becomes a missing frame, as a bad line does.
                let _ = if values.len() == dict.channels {
                    encoder.push(&fixed, index, &buf, &mut emit)
                } else {
                    encoder.push_raw(&fixed, index, &buf, &mut emit)
                };
                run.frames += 1;
                last = (index, at);
                index += 1;
            }
        }
        if stop() {
            break;
        }
    }
    let (frame, at) = last;
    encoder.flush(&fixed, |o| {
        deliver(o, frame, at, &mut on_event, &mut run.events)
    });
    run.counters = encoder.counters();
    run.seconds = start.elapsed().as_secs_f64();
    Ok(run)
}

/// An output of the encoder: an event goes to `on_event` and `events`,
/// timed from the arrival `at` of `frame`, the frame that made it final.
fn deliver(
    output: Output,
    frame: i64,
    at: Instant,
    on_event: &mut impl FnMut(&LiveEvent),
    events: &mut Vec<LiveEvent>,
) {
    if let Output::Event(event) = output {
        let e = LiveEvent {
            event: wire::Event::new(frame as u32, &event),
            frame,
            delay_ms: at.elapsed().as_secs_f64() * 1e3,
        };
        on_event(&e);
        events.push(e);
    }
}

/// The host's emulation of a device: the board's application
/// (`stprim_core::device`, the very code the firmware runs) with the host's
/// capacities, its encoder set up as `stream` sets up its own.
pub type HostDevice<'b> =
    Device<'b, MAX_CHANNELS, MAX_PRIMITIVES, MAX_LENGTH, MAX_WINDOW, MAX_RAW, MAX_FREE, MAX_HELD>;

/// A host device on the heap (out of line: its frame is the only one that
/// holds the device on the way there, and it is too large for several on
/// a thread's stack).
#[inline(never)]
fn boxed_device<'b>() -> Box<HostDevice<'b>> {
    Box::new(Device::new())
}

/// Bytes as they were read from a live input of wire packets.
#[derive(Debug, Clone, Copy)]
pub struct Chunk<'a> {
    /// Offset of the first byte in the stream.
    pub offset: usize,
    /// When they were read.
    pub at: Instant,
    /// The bytes.
    pub bytes: &'a [u8],
}

/// What [`stream_packets`] reports as it goes.
pub trait PacketSink {
    /// Bytes as they arrive (to record them).
    fn chunk(&mut self, _chunk: &Chunk<'_>) {}
    /// A packet that was not acted upon: the offset of the byte that ended
    /// it, and why.
    fn bad(&mut self, _offset: usize, _why: &str) {}
    /// An event, the moment the device sent it.
    fn event(&mut self, _event: &LiveEvent) {}
    /// Whether to stop (asked after every read).
    fn stop(&mut self) -> bool {
        false
    }
}

/// Where wire packets come from, and where the device's answers go.
pub trait PacketLine: Read {
    /// Sends an answer (a pipe or a file has nowhere to send it).
    fn answer(&mut self, _packet: &[u8]) -> std::io::Result<()> {
        Ok(())
    }
}

/// A source that takes no answers: a pipe, a FIFO, a recording.
pub struct OneWay<R>(pub R);

impl<R: Read> Read for OneWay<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.0.read(buf)
    }
}

impl<R: Read> PacketLine for OneWay<R> {}

/// Streams the wire packets read from `line` (what `stprim replay` or a
/// board sends: frames, and any request a device takes) through the host's
/// device emulation, its answers sent back on `line`. Sequence numbers give the frame indices, so a skipped
/// one is a missing frame; a corrupt packet or a refused frame is reported
/// and skipped. At the end of the input the stream is flushed. Returns the
/// run and the read error that ended it, if one did.
pub fn stream_packets(
    dict: &Dictionary,
    line: &mut dyn PacketLine,
    options: &StreamOptions,
    sink: &mut dyn PacketSink,
) -> Result<(LiveRun, Option<std::io::Error>)> {
    let blob = dict.to_blob()?;
    let fixed = fixed_dictionary(dict)?;
    let (config, window) = config_for(&fixed, options)?;
    let mut device = boxed_device();
    device
        .start(&blob)
        .map_err(|e| Error::new(format!("cannot stream: {e}")))?;
    device
        .configure(config)
        .map_err(|e| Error::new(format!("cannot stream: {e}")))?;
    let mut run = LiveRun {
        frames: 0,
        bad: Vec::new(),
        events: Vec::new(),
        counters: Counters::default(),
        config,
        window,
        seconds: 0.0,
    };
    let start = Instant::now();
    let mut answers = Answers {
        decoder: Decoder::new(),
        offset: 0,
        last_frame: start,
        at: start,
        failed: None,
        rebound: false,
    };
    let mut buf = [0u8; 4096];
    let mut offset = 0usize;
    let error = loop {
        let n = match line.read(&mut buf) {
            Ok(0) => break None,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => break Some(e),
        };
        let at = Instant::now();
        sink.chunk(&Chunk {
            offset,
            at,
            bytes: &buf[..n],
        });
        answers.at = at;
        // Byte by byte, so that what a packet caused is known by the
        // offset of the byte that ended it.
        for &b in &buf[..n] {
            answers.offset = offset;
            offset += 1;
            device.receive(&[b], &mut |packet| {
                answers.take(packet, Some(&mut *line), &mut run, sink)
            });
            if std::mem::take(&mut answers.rebound) {
                // A new dictionary (an upload, or back to the first one)
                // binds with the device's defaults: set up as the first
                // one was, if the options fit it.
                if let Ok((c, _)) = config_for(device.dictionary(), options) {
                    let _ = device.configure(c);
                }
            }
        }
        if sink.stop() {
            break None;
        }
    };
    let mut flush = [0u8; MAX_PACKET];
    if let Ok(n) = Message::Flush.encode(&mut flush) {
        answers.offset = offset;
        answers.at = answers.last_frame;
        device.receive(&flush[..n], &mut |packet| {
            answers.take(packet, None, &mut run, sink)
        });
    }
    let c = device.counters();
    run.frames = c.frames as usize;
    run.counters.frames = u64::from(c.frames);
    run.counters.rejected = u64::from(c.rejected);
    run.counters.missing = u64::from(c.missing);
    run.seconds = start.elapsed().as_secs_f64();
    Ok((run, error.or(answers.failed)))
}

/// The device's answers, sent on and read back for what they say.
struct Answers {
    decoder: Decoder,
    /// Offset of the byte being handled.
    offset: usize,
    /// The arrival of the last frame encoded.
    last_frame: Instant,
    /// Arrival of the bytes being handled.
    at: Instant,
    /// Writing an answer failed.
    failed: Option<std::io::Error>,
    /// A dictionary was bound.
    rebound: bool,
}

impl Answers {
    fn take(
        &mut self,
        packet: &[u8],
        line: Option<&mut dyn PacketLine>,
        run: &mut LiveRun,
        sink: &mut dyn PacketSink,
    ) {
        if let Some(line) = line {
            if let Err(e) = line.answer(packet) {
                self.failed.get_or_insert(e);
            }
        }
        let (offset, at) = (self.offset, self.at);
        let last_frame = &mut self.last_frame;
        let rebound = &mut self.rebound;
        self.decoder.feed(packet, |message| match message {
            Ok(Message::Status(_)) => *last_frame = at,
            Ok(Message::Ack {
                request: Some(Kind::DictCommit | Kind::DictBuiltin),
                code: Code::Ok,
                ..
            }) => *rebound = true,
            Ok(Message::Event(e)) => {
                let event = LiveEvent {
                    event: e,
                    frame: i64::from(e.seq),
                    delay_ms: at.elapsed().as_secs_f64() * 1e3,
                };
                sink.event(&event);
                run.events.push(event);
            }
            Ok(Message::Ack {
                request,
                code,
                detail,
            }) if code != Code::Ok => {
                let why = match request {
                    None => "a corrupt packet (skipped)".to_string(),
                    Some(Kind::Frame) => format!("frame refused: {code} ({detail})"),
                    Some(kind) => format!("{kind:?} refused: {code} ({detail})"),
                };
                run.bad.push((offset, why.clone()));
                sink.bad(offset, &why);
            }
            _ => {}
        });
    }
}
