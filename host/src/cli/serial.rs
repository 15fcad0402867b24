//! `stprim replay` and `stprim listen`: the serial tools.

use super::say;
use crate::error::{Error, Result};
use crate::io::input::read_input;
use crate::link::{
    frames_for_device, open_port, read_capture, replay_frames, CaptureWriter, Direction, Inbox,
    Link,
};
use crate::Dictionary;
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use stprim_core::wire::{Event, Info, Message, Status};

/// Options of `stprim replay`.
#[derive(Debug, clap::Args)]
pub(super) struct ReplayOptions {
    /// The device's serial port.
    #[arg(long, value_name = "PATH")]
    pub port: String,
    /// Baud rate (ignored by ptys).
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// Frames: AMC, BVH or CSV, as for `stream`.
    #[arg(long, value_name = "FILE")]
    pub input: PathBuf,
    /// Dictionary whose stored PCA projects raw frames before sending
    /// (and whose CRC is checked against the device's).
    #[arg(long, value_name = "D.json")]
    pub dict: Option<PathBuf>,
    /// Frames per second to send at [default: as fast as the device answers].
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Event threshold to set on the device first.
    #[arg(long)]
    pub threshold: Option<f32>,
    /// Upload the --dict dictionary to the device first.
    #[arg(long, requires = "dict")]
    pub upload: bool,
    /// Capture everything that crosses the line to this file.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Testing aid: change each byte sent with this probability.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub inject_errors: f64,
    /// Seed of --inject-errors.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Milliseconds to wait for an answer before sending again.
    #[arg(long, default_value_t = 500)]
    pub timeout_ms: u64,
    /// Print the summary as JSON too.
    #[arg(long)]
    pub json: bool,
}

use super::{device_event_line, round_onset};

fn describe(info: &Info) -> String {
    format!(
        "device: protocol {}, dictionary CRC-32 {:#010x} ({} channels, {} raw, {} primitives), window {}, latency {}, threshold {}, capacity D={} P={} Q={} M={}",
        info.protocol,
        info.dictionary_crc,
        info.channels,
        info.raw_channels,
        info.primitives,
        info.window,
        info.latency,
        info.threshold,
        info.capacity_channels,
        info.capacity_primitives,
        info.capacity_length,
        info.capacity_raw
    )
}

pub(super) fn cmd_replay(
    o: &ReplayOptions,
    out: &mut dyn Write,
    err: &mut dyn Write,
) -> Result<()> {
    let dict = o.dict.as_deref().map(Dictionary::load).transpose()?;
    let mut accepted = Vec::new();
    if let Some(d) = &dict {
        accepted.push(d.channels);
        if let Some(pre) = &d.preprocessing {
            accepted.push(pre.raw_channels());
        }
    }
    let mut frames = read_input(&o.input, &accepted)?;
    let mask = frames.observed(&o.input, None)?;
    let port = open_port(&o.port, o.baud)?;
    let mut link = Link::new(port, o.port.clone());
    link.answer_timeout = Duration::from_millis(o.timeout_ms);
    if let Some(path) = &o.record {
        link.record_to(CaptureWriter::create(path)?);
    }
    let mut info = link.hello()?;
    let _ = writeln!(err, "{}", describe(&info));
    if let Some(d) = &dict {
        let mut bare = d.clone();
        bare.preprocessing = None;
        let full = d.to_blob()?;
        let bare_blob = bare.to_blob()?;
        let crcs = crate::link::dictionary_crcs(d)?;
        if o.upload {
            let fits_raw = d
                .preprocessing
                .as_ref()
                .is_some_and(|p| p.raw_channels() <= usize::from(info.capacity_raw));
            let blob = if fits_raw { &full } else { &bare_blob };
            let got = link.upload(blob)?;
            let _ = writeln!(err, "uploaded {} bytes, CRC-32 {got:#010x}", blob.len());
            info = link.hello()?;
        } else if !crcs.contains(&info.dictionary_crc) {
            let _ = writeln!(
                err,
                "warning: the device's dictionary (CRC-32 {:#010x}) is not {}'s ({:#010x}); use --upload to send it",
                info.dictionary_crc,
                o.dict.as_deref().map(Path::display).map(|d| d.to_string()).unwrap_or_default(),
                crcs[0]
            );
        }
    }
    let (values, channels, space) = frames_for_device(dict.as_ref(), &frames, &info, &o.input)?;
    if let Some(t) = o.threshold {
        link.set_threshold(t)?;
    }
    if o.inject_errors > 0.0 {
        link.inject_errors(o.inject_errors, o.seed);
    }
    let total = values.len() / channels.max(1);
    let run = replay_frames(&mut link, &values, channels, mask.as_deref(), space, o.rate)?;
    for (k, code, detail) in &run.refused {
        let _ = writeln!(
            err,
            "frame {k} refused by the device (code {code}, detail {detail})"
        );
    }
    let events = run.events;
    let refused = run.refused.len();
    let c = run.counters;
    let seconds = run.seconds;
    for e in &events {
        say(out, device_event_line(e))?;
    }
    let summary = json!({"summary": {
        "frames": total,
        "encoded": c.frames,
        "refused": refused,
        "missing": c.missing,
        "events": events.len(),
        "corrupt_packets_seen_by_device": c.corrupt,
        "bytes_dropped_by_device": c.dropped,
        "bytes_corrupted_on_the_way": link.corrupted_bytes,
        "packets_corrupted_on_the_way": link.corrupted_packets,
        "delimiters_corrupted_on_the_way": link.corrupted_delimiters,
        "resends": link.resends,
        "corrupt_packets_from_device": link.corrupt_received(),
        "seconds": seconds,
        "frames_per_second": total as f64 / seconds.max(1e-9),
    }});
    if o.json {
        say(out, summary.to_string())
    } else {
        let _ = writeln!(
            err,
            "replayed {total} frames in {seconds:.2} s: {} encoded, {refused} refused, {} events; {} resends, {} corrupt packets seen by the device",
            c.frames,
            events.len(),
            link.resends,
            c.corrupt
        );
        Ok(())
    }
}

/// Options of `stprim listen`.
#[derive(Debug, clap::Args)]
pub(super) struct ListenOptions {
    /// The device's serial port.
    #[arg(
        long,
        value_name = "PATH",
        required_unless_present = "input",
        conflicts_with = "input"
    )]
    pub port: Option<String>,
    /// A capture written by `--record` (decoded instead of a port).
    #[arg(long, value_name = "FILE")]
    pub input: Option<PathBuf>,
    /// Baud rate (ignored by ptys).
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// The dictionary the device should hold: a warning if its CRC is not
    /// the device's.
    #[arg(long, value_name = "D.json")]
    pub dict: Option<PathBuf>,
    /// Capture everything that crosses the line to this file.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Stop after this many seconds [default: until the device goes].
    #[arg(long, value_name = "SECS")]
    pub duration: Option<f64>,
    /// Do not greet the device first (a device's bytes are lost while
    /// no host listens, so a Hello is sent by default).
    #[arg(long)]
    pub no_hello: bool,
    /// Print every frame's status and every acknowledgement too.
    #[arg(long)]
    pub status: bool,
    /// JSON lines instead of text.
    #[arg(long)]
    pub json: bool,
}

struct Printer<'o> {
    out: &'o mut dyn Write,
    // CRCs of the blobs of --dict (with and without its PCA).
    expected: Vec<u32>,
    json: bool,
    status: bool,
    events: u64,
    /// Events with a value that is not a finite number, skipped.
    bad_events: u64,
    statuses: u64,
    last: Option<stprim_core::wire::DeviceCounters>,
}

impl Printer<'_> {
    fn message(&mut self, m: &Message<'_>) -> Result<()> {
        match *m {
            Message::Info(info) => {
                if !self.expected.is_empty() && !self.expected.contains(&info.dictionary_crc) {
                    let w = format!(
                        "warning: the device's dictionary (CRC-32 {:#010x}) is not --dict's ({:#010x})",
                        info.dictionary_crc, self.expected[0]
                    );
                    say(
                        self.out,
                        if self.json {
                            json!({"warning": w}).to_string()
                        } else {
                            w
                        },
                    )?;
                }
                if self.json {
                    say(
                        self.out,
                        json!({"info": {"protocol": info.protocol, "dictionary_crc": info.dictionary_crc,
                            "channels": info.channels, "raw_channels": info.raw_channels,
                            "primitives": info.primitives, "window": info.window,
                            "latency": info.latency, "threshold": info.threshold}})
                        .to_string(),
                    )
                } else {
                    say(self.out, describe(&info))
                }
            }
            Message::Event(e) => {
                let Event {
                    seq,
                    primitive,
                    strength,
                    observed,
                    ..
                } = e;
                let onset = e.onset();
                // A device sends finite events; one that is not (a
                // foreign or broken sender, its CRC right) is reported,
                // not passed on as an event.
                if !(onset.is_finite() && strength.is_finite() && observed.is_finite()) {
                    self.bad_events += 1;
                    let w = format!(
                        "an event of primitive {primitive} (final at frame {seq}) with a value that is not a finite number: onset {onset}, strength {strength}, observed {observed} (skipped)"
                    );
                    return say(
                        self.out,
                        if self.json {
                            json!({"warning": w}).to_string()
                        } else {
                            format!("warning: {w}")
                        },
                    );
                }
                self.events += 1;
                if self.json {
                    say(
                        self.out,
                        json!({"event": {"primitive": primitive, "onset": round_onset(onset),
                            "strength": f64::from(strength), "observed": f64::from(observed), "seq": seq}})
                        .to_string(),
                    )
                } else {
                    say(
                        self.out,
                        format!("event: primitive {primitive} at frame {onset:.1}, strength {strength:.3}, {:.0} % observed (final at frame {seq})", 100.0 * observed),
                    )
                }
            }
            Message::Status(Status {
                seq,
                residual_norm,
                finals,
                events,
                counters,
            }) => {
                self.statuses += 1;
                self.last = Some(counters);
                if !self.status {
                    return Ok(());
                }
                if self.json {
                    say(
                        self.out,
                        json!({"status": {"seq": seq, "residual_norm": residual_norm, "finals": finals,
                            "events": events, "frames": counters.frames, "rejected": counters.rejected,
                            "missing": counters.missing, "corrupt": counters.corrupt,
                            "dropped": counters.dropped}})
                        .to_string(),
                    )
                } else {
                    say(self.out, format!("status: frame {seq}, residual {residual_norm:.4}, {finals} final, {events} events"))
                }
            }
            Message::Ack {
                request,
                code,
                detail,
            } => {
                if self.status {
                    say(
                        self.out,
                        format!(
                            "ack: request {:#04x}, code {code}, detail {detail}",
                            request.map_or(0, |k| k as u8)
                        ),
                    )
                } else {
                    Ok(())
                }
            }
            // Host-to-device messages seen on the line (a capture of both
            // directions decoded as one) are not the device's.
            _ => Ok(()),
        }
    }

    fn summary(&mut self, corrupt: u32) -> Result<()> {
        let c = self.last.unwrap_or_default();
        if self.json {
            say(
                self.out,
                json!({"summary": {"events": self.events, "bad_events": self.bad_events, "statuses": self.statuses,
                    "corrupt_packets_received": corrupt, "device_frames": c.frames,
                    "device_rejected": c.rejected, "device_missing": c.missing,
                    "device_corrupt": c.corrupt, "device_dropped": c.dropped}})
                .to_string(),
            )
        } else {
            say(
                self.out,
                format!(
                    "{} events ({} not finite, skipped), {} statuses, {corrupt} corrupt packets received; device counters: {} frames, {} rejected, {} missing, {} corrupt, {} bytes dropped",
                    self.events, self.bad_events, self.statuses, c.frames, c.rejected, c.missing, c.corrupt, c.dropped
                ),
            )
        }
    }
}

pub(super) fn cmd_listen(
    o: &ListenOptions,
    out: &mut dyn Write,
    err: &mut dyn Write,
) -> Result<()> {
    let dict = o.dict.as_deref().map(Dictionary::load).transpose()?;
    let mut expected = Vec::new();
    if let Some(d) = &dict {
        expected = crate::link::dictionary_crcs(d)?;
    }
    let mut printer = Printer {
        out,
        expected,
        json: o.json,
        status: o.status,
        events: 0,
        bad_events: 0,
        statuses: 0,
        last: None,
    };
    if let Some(path) = &o.input {
        let (records, truncated) = read_capture(path)?;
        let mut inbox = Inbox::default();
        for r in records
            .iter()
            .filter(|r| r.direction == Direction::FromDevice)
        {
            inbox.feed(&r.bytes);
            while let Some(m) = inbox.pop() {
                printer.message(&m)?;
            }
        }
        printer.summary(inbox.corrupt())?;
        return match truncated {
            Some(e) => Err(e),
            None => Ok(()),
        };
    }
    let Some(port_name) = &o.port else {
        return Err(Error::new(
            "listen: give --port PATH (a device) or --input FILE (a capture)",
        ));
    };
    let port = open_port(port_name, o.baud)?;
    let mut link = Link::new(port, port_name.clone());
    if let Some(path) = &o.record {
        link.record_to(CaptureWriter::create(path)?);
    }
    if !o.no_hello {
        // A device's bytes are lost while nobody listens: speak first.
        link.send(&Message::Hello)?;
    }
    if let Some(d) = &dict {
        let _ = writeln!(
            err,
            "dictionary {}: {} channels, {} primitives",
            o.dict
                .as_deref()
                .map(Path::display)
                .map(|p| p.to_string())
                .unwrap_or_default(),
            d.channels,
            d.lengths.len()
        );
    }
    let end = o
        .duration
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let result = loop {
        let deadline = match end {
            Some(e) if Instant::now() >= e => break Ok(()),
            Some(e) => e.min(Instant::now() + Duration::from_millis(200)),
            None => Instant::now() + Duration::from_millis(200),
        };
        match link.receive(deadline) {
            Ok(Some(m)) => printer.message(&m)?,
            Ok(None) => {}
            Err(e) => break Err(e),
        }
    };
    printer.summary(link.corrupt_received())?;
    result
}
