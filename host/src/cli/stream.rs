//! `stprim stream`: a recording through the device's streaming encoder,
//! its events as JSON lines and a summary against the batch optimum.

use super::{event_line, say};
use crate::error::{write_file, Error, Result};
use crate::infer::encode::encode;
use crate::infer::stream::{evaluate_activations, stream_frames, StreamOptions};
use crate::io::csv::format_activations;
use crate::io::dictionary::Dictionary;
use crate::io::input::{in_dictionary_space, read_input};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;

/// How frames arrive on a live input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(super) enum Framing {
    /// One text line a frame.
    Text,
    /// Wire protocol packets.
    Packets,
}

#[derive(Debug, clap::Args)]
pub(super) struct Args {
    /// Dictionary: JSON, or a blob from `stprim export`.
    #[arg(long, value_name = "D.json")]
    pub dict: PathBuf,
    /// Frames: a file, as for `encode`; or `-` (standard input) or a FIFO,
    /// read live: one text line a frame (commas, spaces or tabs between
    /// values), each event printed the moment it is final.
    #[arg(long, value_name = "Y.csv", required_unless_present = "port")]
    pub input: Option<PathBuf>,
    /// A serial port to read frames from live, one text line a frame.
    #[arg(long, value_name = "PATH", conflicts_with = "input")]
    pub port: Option<String>,
    /// Baud rate of --port (ignored by ptys).
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// How frames arrive on live input: text lines, or the wire protocol's
    /// frame packets (what `stprim replay` and a stprim board send, COBS
    /// framed). Packets go through the device's own code; on --port it
    /// answers as a device does, so `stprim replay` can drive it.
    #[arg(long, value_enum, default_value_t = Framing::Text)]
    pub framing: Framing,
    /// On --port: when the port goes away (an adapter unplugged), wait for
    /// it to come back and go on instead of ending.
    #[arg(long, requires = "port")]
    pub reconnect: bool,
    /// Read the input live (frame by frame; lines that are not frames are
    /// counted and skipped as missing frames) even when it is a regular
    /// file: how a recording made with --record replays.
    #[arg(long)]
    pub live: bool,
    /// Keep every line a live stream received, as it arrived, in this file
    /// (and each line's arrival, in seconds, in FILE.times), to replay with
    /// `--input FILE --live`.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Stop a live stream after this many seconds (checked as lines arrive).
    #[arg(long, value_name = "SECS")]
    pub duration: Option<f64>,
    /// Window N in frames (bounds the latency: latency + max Q ≤ N)
    /// [default: 8 × the longest primitive, at most 1024; at most 1024].
    #[arg(long)]
    pub window: Option<usize>,
    /// Latency in frames before an activation is final [default: N − max Q].
    #[arg(long)]
    pub latency: Option<usize>,
    /// Working-set iterations per frame at most (what is left carries
    /// over to the next frame) [default: 6, as on a device].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Exact gradients of activations on a bound renewed per frame, in
    /// rotation [default: the live ones every 8 frames].
    #[arg(long)]
    pub pricing: Option<usize>,
    /// Most activations the solver moves at once (the free set; a
    /// device's is fixed at build time: 32 for the reference firmware,
    /// whose events `--free-limit 32` reproduces bit for bit; held
    /// frames: half as many) [default: 256, the host's capacity].
    #[arg(long)]
    pub free_limit: Option<usize>,
    /// Certify every frame's receding-horizon optimum (exact pricing on
    /// every frame; slower): each frame's window objective is then bounded
    /// above its optimum by a gap computed from exact gradients, and the
    /// summary gives the largest.
    #[arg(long)]
    pub certify: bool,
    /// Occurrences at least this strong (their activations' total) are
    /// events [default: 0.5].
    #[arg(long)]
    pub threshold: Option<f32>,
    /// Least share of an occurrence's support that must have been
    /// observed for it to be an event (0 keeps occurrences at the
    /// stream's edges) [default: 0.5].
    #[arg(long)]
    pub min_observed: Option<f32>,
    /// Coverage bound δ [default: the dictionary's, else 1.3].
    #[arg(long)]
    pub delta: Option<f64>,
    /// Write the final activations as CSV `primitive,onset,strength`.
    #[arg(long, value_name = "A.csv")]
    pub out: Option<PathBuf>,
    /// Skip the batch solve (no `batch_objective` in the summary).
    #[arg(long)]
    pub no_batch: bool,
    /// Print the summary as JSON too.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(a: &Args, out: &mut dyn Write, err: &mut dyn Write) -> Result<()> {
    let options = StreamOptions {
        window: a.window,
        latency: a.latency,
        iterations: a.iterations,
        pricing: a.pricing,
        free_limit: a.free_limit,
        certify: a.certify,
        threshold: a.threshold,
        min_observed: a.min_observed,
        delta: a.delta,
    };
    let live = a.port.is_some()
        || a.live
        || a.framing == Framing::Packets
        || a.input.as_deref().is_some_and(|p| {
            p.as_os_str() == "-" || std::fs::metadata(p).is_ok_and(|m| !m.is_file())
        });
    if live {
        return super::live::run(a, &options, out, err);
    }
    if a.record.is_some() || a.duration.is_some() {
        return Err(Error::new(
            "--record and --duration are for live input (-, a FIFO, --port or --live)",
        ));
    }
    stream(a, &options, out)
}

fn stream(a: &Args, options: &StreamOptions, out: &mut dyn Write) -> Result<()> {
    let (dict_path, input, out_path, no_batch, json) = (
        a.dict.as_path(),
        a.input.as_deref().unwrap_or(std::path::Path::new("-")),
        a.out.as_deref(),
        a.no_batch,
        a.json,
    );
    let dict = Dictionary::load(dict_path)?;
    let mut accepted = vec![dict.channels];
    if let Some(pre) = &dict.preprocessing {
        accepted.push(pre.raw_channels());
    }
    let mut frames = read_input(input, &accepted)?;
    let mask = frames.observed(input, None)?;
    let mut lines = Vec::new();
    let run = stream_frames(
        &dict,
        &frames.values,
        frames.channels,
        mask.as_deref(),
        options,
        |o| {
            if let stprim_core::stream::Output::Event(e) = o {
                lines.push(event_line(e));
            }
        },
    )?;
    for l in &lines {
        say(out, l.clone())?;
    }
    let values = in_dictionary_space(&dict, &frames);
    let (objective, violation) = evaluate_activations(
        &dict,
        &values,
        mask.as_deref(),
        &run.finals,
        f64::from(run.config.delta),
    );
    let batch = if no_batch {
        None
    } else {
        Some(
            encode(&dict, &values, mask.as_deref(), f64::from(run.config.delta))?
                .certificate
                .objective,
        )
    };
    if let Some(p) = out_path {
        write_file(p, format_activations(&run.finals).as_bytes())?;
    }
    let fps = run.reports.len() as f64 / run.seconds.max(1e-9);
    // With --certify, the frame whose window is furthest from its optimum
    // by the gap it certified.
    let widest = run
        .reports
        .iter()
        .filter_map(|r| r.gap.map(|g| (r.index, g)))
        .max_by(|a, b| a.1.total_cmp(&b.1));
    let summary = json!({
        "summary": {
            "frames": run.reports.len(),
            "rejected": run.counters.rejected,
            "missing": run.counters.missing,
            "solves": {
                "optimal": run.counters.optimal,
                "unfinished": run.counters.unfinished,
                "full": run.counters.full,
                "iterations": run.counters.iterations,
                "working_set": {
                    "entered": run.counters.solver.entered,
                    "bounded": run.counters.solver.bounded,
                    "held": run.counters.solver.held,
                    "released": run.counters.solver.released,
                    "exact_gradients": run.counters.solver.exact_gradients,
                    "steps": run.counters.solver.steps,
                    "largest_free": run.counters.solver.largest_free,
                    "most_held": run.counters.solver.most_held,
                },
            },
            "window": run.window,
            "latency": run.config.latency,
            "iterations": run.config.iterations,
            "threshold": run.config.threshold,
            "delta": run.config.delta,
            "finals": run.finals.len(),
            "events": run.events.len(),
            "objective": objective,
            "batch_objective": batch,
            "ratio": batch.map(|b| objective / b),
            "max_violation": violation,
            "certified_gap": widest.map(|(index, gap)| json!({"largest": gap, "frame": index})),
            "frames_per_second": fps,
            "seconds": run.seconds,
        }
    });
    if json {
        say(out, summary.to_string())
    } else {
        say(
            out,
            format!(
                "streamed {} frames ({} rejected, {} missing; window {}, latency {}, up to {} iterations a frame) at {fps:.0} frames/s\n\
                 {} final activations, {} events; objective {objective:.6e}{}",
                run.reports.len(),
                run.counters.rejected,
                run.counters.missing,
                run.window,
                run.config.latency,
                run.config.iterations,
                run.finals.len(),
                run.events.len(),
                batch.map_or(String::new(), |b| format!(", batch optimum {b:.6e}, ratio {:.4}", objective / b))
            ) + &window_solves(&run.counters)
                + &widest.map_or(String::new(), |(index, gap)| {
                    format!(
                        "\ncertified: every window's objective within {gap:.3e} of its optimum (the largest gap, at frame {index})"
                    )
                }),
        )
    }
}

/// How the frames' solves ended, for the `stream` summary.
fn window_solves(c: &stprim_core::stream::Counters) -> String {
    let solves = c.optimal + c.unfinished + c.full;
    if solves == 0 {
        return String::new();
    }
    format!(
        "\nsolver: {} of {solves} frames at their receding-horizon optimum, {} out of iterations (carried over), {} at capacity; {:.2} iterations a frame",
        c.optimal,
        c.unfinished,
        c.full,
        c.iterations as f64 / solves as f64
    )
}
