//! `stprim stream` on live input (`-`, a FIFO, `--port`, `--live`): each
//! event printed the moment it is final, bad lines reported and skipped,
//! everything received kept with `--record`, a summary at the end (of the
//! input, of `--duration`, or at Ctrl-C).

use super::stream::Args;
use super::{event_fields, event_line, say};
use crate::error::{Error, Result};
use crate::infer::live::stream_live;
use crate::infer::stream::StreamOptions;
use crate::io::dictionary::Dictionary;
use crate::io::lines::Lines;
use serde_json::json;
use std::io::{BufRead, BufReader, Read, Write};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Ctrl-C presses since the live stream started: the first ends the stream
/// (at the next line, or at once on a port) with its summary, a second
/// ends the process (an input that sends nothing more).
static INTERRUPTS: AtomicU32 = AtomicU32::new(0);

fn interrupted() -> bool {
    INTERRUPTS.load(Ordering::Relaxed) > 0
}

/// Catches Ctrl-C (once per process: a second call keeps the handler).
fn catch_interrupts() {
    INTERRUPTS.store(0, Ordering::Relaxed);
    let _ = ctrlc::set_handler(|| {
        if INTERRUPTS.fetch_add(1, Ordering::Relaxed) > 0 {
            std::process::exit(130);
        }
    });
}

/// A serial port read until `deadline` (its read timeouts are waited
/// through; at the deadline it reads as ended).
struct Port {
    port: Box<dyn serialport::SerialPort>,
    deadline: Option<Instant>,
}

impl Read for Port {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        loop {
            match self.port.read(buf) {
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    if interrupted() || self.deadline.is_some_and(|d| Instant::now() >= d) {
                        return Ok(0);
                    }
                }
                other => return other,
            }
        }
    }
}

pub(super) fn run(
    a: &Args,
    options: &StreamOptions,
    out: &mut dyn Write,
    err: &mut dyn Write,
) -> Result<()> {
    let dict = Dictionary::load(&a.dict)?;
    let mut accepted = vec![dict.channels];
    if let Some(pre) = &dict.preprocessing {
        accepted.push(pre.raw_channels());
    }
    let start = Instant::now();
    let deadline = a
        .duration
        .map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let (reader, name): (Box<dyn BufRead>, String) = match (&a.port, &a.input) {
        (Some(port), _) => (
            Box::new(BufReader::new(Port {
                port: crate::link::open_port(port, a.baud)?,
                deadline,
            })),
            port.clone(),
        ),
        (None, Some(path)) if path.as_os_str() == "-" => (
            Box::new(BufReader::new(std::io::stdin())),
            "standard input".into(),
        ),
        (None, Some(path)) => (
            Box::new(BufReader::new(std::fs::File::open(path).map_err(|e| {
                Error::file(path, format!("cannot read: {e}")).caused_by(e)
            })?)),
            path.display().to_string(),
        ),
        (None, None) => return Err(Error::new("--input or --port is needed")),
    };
    let mut record = match &a.record {
        Some(path) => {
            let file = |p: &std::path::Path| {
                std::fs::File::create(p)
                    .map(std::io::BufWriter::new)
                    .map_err(|e| Error::file(p, format!("cannot write: {e}")).caused_by(e))
            };
            let mut times = path.clone().into_os_string();
            times.push(".times");
            Some((file(path)?, file(std::path::Path::new(&times))?))
        }
        None => None,
    };
    catch_interrupts();
    let mut lines = Lines::new(reader, &accepted);
    let mut write_error = None;
    let run = stream_live(
        &dict,
        &mut lines,
        options,
        || interrupted() || deadline.is_some_and(|d| Instant::now() >= d),
        |arrival| {
            if let Some((frames, times)) = record.as_mut() {
                let seconds = arrival.at.duration_since(start).as_secs_f64();
                let written = writeln!(frames, "{}", arrival.text)
                    .and_then(|()| writeln!(times, "{},{seconds:.6}", arrival.number))
                    .and_then(|()| frames.flush());
                if let Err(e) = written {
                    write_error.get_or_insert(e);
                }
            }
            if let crate::io::lines::Line::Bad(why) = &arrival.line {
                let _ = writeln!(
                    err,
                    "{name}: line {}: {why} (skipped: a missing frame)",
                    arrival.number
                );
            }
        },
        |e| {
            let line = if a.json {
                json!({
                    "event": event_fields(&e.event),
                    "frame": e.frame,
                    "delay_ms": (e.delay_ms * 1000.0).round() / 1000.0,
                })
                .to_string()
            } else {
                event_line(&e.event)
            };
            let _ = writeln!(out, "{line}");
            let _ = out.flush();
        },
    )?;
    if let Some((mut frames, mut times)) = record {
        let flushed = frames.flush().and_then(|()| times.flush());
        if let Some(e) = write_error.or(flushed.err()) {
            let path = a.record.as_deref().unwrap_or(std::path::Path::new(""));
            return Err(Error::file(path, format!("cannot write: {e}")).caused_by(e));
        }
    }
    let delays = run.delays();
    if a.json {
        say(
            out,
            json!({"summary": {
                "live": true,
                "frames": run.frames,
                "bad_lines": run.bad.len(),
                "rejected": run.counters.rejected,
                "missing": run.counters.missing,
                "events": run.events.len(),
                "delay_ms_median": delays.map(|d| d.0),
                "delay_ms_max": delays.map(|d| d.1),
                "window": run.window,
                "latency": run.config.latency,
                "seconds": run.seconds,
            }})
            .to_string(),
        )?;
    } else {
        say(
            out,
            format!(
                "streamed {} frames live from {name} ({} bad lines skipped, {} rejected; window {}, latency {}): \
                 {} events{}",
                run.frames,
                run.bad.len(),
                run.counters.rejected,
                run.window,
                run.config.latency,
                run.events.len(),
                delays.map_or(String::new(), |(median, max)| format!(
                    ", each {median:.2} ms (median), at most {max:.2} ms after the frame that made it final"
                ))
            ),
        )?;
    }
    // A port that went away, or a read that failed: after the summary.
    match lines.error {
        Some(e) => Err(Error::new(format!("{name}: the input failed: {e}")).caused_by(e)),
        None => Ok(()),
    }
}
