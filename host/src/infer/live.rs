//! A live stream through the device's streaming encoder: frames as they
//! arrive (from a pipe, a FIFO, a serial port), each event out the moment
//! it is final, with the frame that made it final and how long after that
//! frame's arrival it came out. Lines that are not frames are counted and
//! skipped as missing frames; the stream goes on.

use crate::error::Result;
use crate::infer::stream::{config_for, fixed_dictionary, new_encoder, StreamOptions};
use crate::io::dictionary::Dictionary;
use crate::io::lines::{Arrival, Line};
use std::time::Instant;
use stprim_core::stream::{Counters, Event, Output, StreamConfig};

/// An event as it came out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveEvent {
    /// The occurrence.
    pub event: Event,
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
    let (config, window) = config_for(dict, &fixed, options)?;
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
            event,
            frame,
            delay_ms: at.elapsed().as_secs_f64() * 1e3,
        };
        on_event(&e);
        events.push(e);
    }
}
