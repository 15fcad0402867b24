//! `stprim stream` on live input (`-`, a FIFO, `--port`, `--live`), as text
//! lines or wire packets (`--framing`): each event printed the moment it is
//! final, bad lines or packets reported and skipped, everything received
//! kept with `--record`, a port that goes away waited for with
//! `--reconnect`, a summary at the end (of the input, of `--duration`, or
//! at Ctrl-C).

use super::stream::{Args, Framing};
use super::{device_event_fields, device_event_line, say};
use crate::error::{Error, Result};
use crate::infer::live::{
    stream_live, stream_packets, Chunk, LiveEvent, LiveRun, OneWay, PacketLine, PacketSink,
};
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
/// through; at the deadline it reads as ended). With `reconnect`, a port
/// that goes away is waited for and opened again.
struct Port {
    port: Box<dyn serialport::SerialPort>,
    path: String,
    baud: u32,
    deadline: Option<Instant>,
    reconnect: bool,
    /// Times it came back.
    reconnects: std::rc::Rc<std::cell::Cell<u32>>,
}

impl Port {
    fn ended(&self) -> bool {
        interrupted() || self.deadline.is_some_and(|d| Instant::now() >= d)
    }

    /// Waits for the port to come back; `false` if the stream ended first.
    /// (Said on the process's standard error as it happens: the port
    /// is read inside the line reader, away from the command's writers.)
    fn reopen(&mut self, why: &str) -> bool {
        eprintln!(
            "{}: {why}; waiting for it to come back (--reconnect)",
            self.path
        );
        while !self.ended() {
            std::thread::sleep(Duration::from_millis(100));
            if let Ok(port) = crate::link::open_port(&self.path, self.baud) {
                self.port = port;
                self.reconnects.set(self.reconnects.get() + 1);
                eprintln!("{}: back", self.path);
                return true;
            }
        }
        false
    }
}

impl Read for Port {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        loop {
            match self.port.read(buf) {
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    if self.ended() {
                        return Ok(0);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                // A port reads nothing only when it is gone (a timeout is
                // an error): the end of the stream, unless it comes back.
                Ok(0) if self.reconnect => {
                    if !self.reopen("the port closed") {
                        return Ok(0);
                    }
                }
                Err(e) if self.reconnect => {
                    if !self.reopen(&format!("the port failed ({e})")) {
                        return Ok(0);
                    }
                }
                other => return other,
            }
        }
    }
}

impl PacketLine for Port {
    fn answer(&mut self, packet: &[u8]) -> std::io::Result<()> {
        self.port.write_all(packet)?;
        self.port.flush()
    }
}

/// The live input `a` names, and what to call it.
fn open_input(
    a: &Args,
    deadline: Option<Instant>,
    reconnects: &std::rc::Rc<std::cell::Cell<u32>>,
) -> Result<(Input, String)> {
    match (&a.port, &a.input) {
        (Some(port), _) => Ok((
            Input::Port(Port {
                port: crate::link::open_port(port, a.baud)?,
                path: port.clone(),
                baud: a.baud,
                deadline,
                reconnect: a.reconnect,
                reconnects: reconnects.clone(),
            }),
            port.clone(),
        )),
        (None, Some(path)) if path.as_os_str() == "-" => Ok((
            Input::Other(Box::new(std::io::stdin())),
            "standard input".into(),
        )),
        (None, Some(path)) => Ok((
            Input::Other(Box::new(std::fs::File::open(path).map_err(|e| {
                Error::file(path, format!("cannot read: {e}")).caused_by(e)
            })?)),
            path.display().to_string(),
        )),
        (None, None) => Err(Error::new("--input or --port is needed")),
    }
}

/// A live input: a port takes answers, the rest do not.
enum Input {
    Port(Port),
    Other(Box<dyn Read>),
}

/// `--record FILE`: what arrived in FILE, when it arrived in FILE.times.
struct Recording {
    path: std::path::PathBuf,
    data: std::io::BufWriter<std::fs::File>,
    times: std::io::BufWriter<std::fs::File>,
    error: Option<std::io::Error>,
}

impl Recording {
    fn create(path: Option<&std::path::Path>) -> Result<Option<Recording>> {
        let Some(path) = path else {
            return Ok(None);
        };
        let file = |p: &std::path::Path| {
            std::fs::File::create(p)
                .map(std::io::BufWriter::new)
                .map_err(|e| Error::file(p, format!("cannot write: {e}")).caused_by(e))
        };
        let mut times = path.to_path_buf().into_os_string();
        times.push(".times");
        Ok(Some(Recording {
            path: path.to_path_buf(),
            data: file(path)?,
            times: file(std::path::Path::new(&times))?,
            error: None,
        }))
    }

    /// Keeps `bytes`, and `label,seconds` in the times file.
    fn keep(&mut self, bytes: &[u8], label: usize, seconds: f64) {
        let written = self
            .data
            .write_all(bytes)
            .and_then(|()| writeln!(self.times, "{label},{seconds:.6}"))
            .and_then(|()| self.data.flush());
        if let Err(e) = written {
            self.error.get_or_insert(e);
        }
    }

    fn finish(mut self) -> Result<()> {
        let flushed = self.data.flush().and_then(|()| self.times.flush());
        match self.error.or(flushed.err()) {
            Some(e) => Err(Error::file(&self.path, format!("cannot write: {e}")).caused_by(e)),
            None => Ok(()),
        }
    }
}

/// An event as `stream` prints it live.
fn live_event_line(e: &LiveEvent, json: bool) -> String {
    if json {
        json!({
            "event": device_event_fields(&e.event),
            "frame": e.frame,
            "delay_ms": (e.delay_ms * 1000.0).round() / 1000.0,
        })
        .to_string()
    } else {
        device_event_line(&e.event)
    }
}

pub(super) fn run(
    a: &Args,
    options: &StreamOptions,
    out: &mut dyn Write,
    err: &mut dyn Write,
) -> Result<()> {
    let dict = Dictionary::load(&a.dict)?;
    let start = Instant::now();
    let deadline = a
        .duration
        .map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let reconnects = std::rc::Rc::new(std::cell::Cell::new(0));
    let (input, name) = open_input(a, deadline, &reconnects)?;
    let record = Recording::create(a.record.as_deref())?;
    catch_interrupts();
    let stop = move || interrupted() || deadline.is_some_and(|d| Instant::now() >= d);
    let session = Session {
        name: &name,
        json: a.json,
        start,
        record,
        stop,
        out: &mut *out,
        err,
    };
    let ((run, error), unit) = match a.framing {
        Framing::Text => (run_lines(&dict, input, options, session)?, "lines"),
        Framing::Packets => (run_packets(&dict, input, options, session)?, "packets"),
    };
    let delays = run.delays();
    if a.json {
        say(
            out,
            json!({"summary": {
                "live": true,
                "framing": unit,
                "frames": run.frames,
                ("bad_".to_string() + unit): run.bad.len(),
                "rejected": run.counters.rejected,
                "missing": run.counters.missing,
                "events": run.events.len(),
                "delay_ms_median": delays.map(|d| d.0),
                "delay_ms_max": delays.map(|d| d.1),
                "window": run.window,
                "latency": run.config.latency,
                "reconnects": reconnects.get(),
                "seconds": run.seconds,
            }})
            .to_string(),
        )?;
    } else {
        say(
            out,
            format!(
                "streamed {} frames live from {name} ({} bad {unit} skipped, {} rejected, {} missing{}; window {}, latency {}): \
                 {} events{}",
                run.frames,
                run.bad.len(),
                run.counters.rejected,
                run.counters.missing,
                match reconnects.get() {
                    0 => String::new(),
                    1 => "; the port went away and came back".to_string(),
                    n => format!("; the port went away and came back {n} times"),
                },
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
    match error {
        Some(e) => Err(Error::new(format!("{name}: the input failed: {e}")).caused_by(e)),
        None => Ok(()),
    }
}

/// What a live run prints and keeps as it goes.
struct Session<'a, S> {
    name: &'a str,
    json: bool,
    start: Instant,
    record: Option<Recording>,
    stop: S,
    out: &'a mut dyn Write,
    err: &'a mut dyn Write,
}

impl<S> Session<'_, S> {
    fn print(&mut self, e: &LiveEvent) {
        let _ = writeln!(self.out, "{}", live_event_line(e, self.json));
        let _ = self.out.flush();
    }

    fn finish(self) -> Result<()> {
        self.record.map_or(Ok(()), Recording::finish)
    }
}

impl<S: FnMut() -> bool> PacketSink for Session<'_, S> {
    fn chunk(&mut self, chunk: &Chunk<'_>) {
        let seconds = chunk.at.duration_since(self.start).as_secs_f64();
        if let Some(r) = self.record.as_mut() {
            r.keep(chunk.bytes, chunk.offset, seconds);
        }
    }

    fn bad(&mut self, offset: usize, why: &str) {
        let _ = writeln!(self.err, "{}: byte {offset}: {why}", self.name);
    }

    fn event(&mut self, e: &LiveEvent) {
        self.print(e);
    }

    fn stop(&mut self) -> bool {
        (self.stop)()
    }
}

/// Text lines, one frame each.
fn run_lines(
    dict: &Dictionary,
    input: Input,
    options: &StreamOptions,
    mut session: Session<'_, impl FnMut() -> bool>,
) -> Result<(LiveRun, Option<std::io::Error>)> {
    let mut accepted = vec![dict.channels];
    if let Some(pre) = &dict.preprocessing {
        accepted.push(pre.raw_channels());
    }
    let reader: Box<dyn BufRead> = match input {
        Input::Port(port) => Box::new(BufReader::new(port)),
        Input::Other(r) => Box::new(BufReader::new(r)),
    };
    let mut lines = Lines::new(reader, &accepted);
    // The callbacks share the session: one at a time, through a cell.
    let session_cell = std::cell::RefCell::new(&mut session);
    let run = stream_live(
        dict,
        &mut lines,
        options,
        || (session_cell.borrow_mut().stop)(),
        |arrival| {
            let mut s = session_cell.borrow_mut();
            let seconds = arrival.at.duration_since(s.start).as_secs_f64();
            if let Some(r) = s.record.as_mut() {
                let mut text = arrival.text.clone().into_bytes();
                text.push(b'\n');
                r.keep(&text, arrival.number, seconds);
            }
            if let crate::io::lines::Line::Bad(why) = &arrival.line {
                let name = s.name;
                let _ = writeln!(
                    s.err,
                    "{name}: line {}: {why} (skipped: a missing frame)",
                    arrival.number
                );
            }
        },
        |e| session_cell.borrow_mut().print(e),
    )?;
    session.finish()?;
    Ok((run, lines.error))
}

/// Wire packets, through the host's emulation of a device.
fn run_packets(
    dict: &Dictionary,
    input: Input,
    options: &StreamOptions,
    mut session: Session<'_, impl FnMut() -> bool>,
) -> Result<(LiveRun, Option<std::io::Error>)> {
    let (run, error) = match input {
        Input::Port(mut port) => stream_packets(dict, &mut port, options, &mut session)?,
        Input::Other(r) => stream_packets(dict, &mut OneWay(r), options, &mut session)?,
    };
    session.finish()?;
    Ok((run, error))
}
