//! The `stprim` command line: one module a command, each parsing its
//! options, calling the library and printing what came of it.

mod demo;
mod dictionary;
mod encode;
mod live;
mod serial;
mod stream;
mod synth;
mod train;

use crate::error::Result;
use crate::experiments::{self, Experiment, Settings};
use clap::{Parser, Subcommand};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;

pub(crate) use crate::error::say;

/// Learn and detect interpretable spatio-temporal motion primitives.
#[derive(Debug, Parser)]
#[command(name = "stprim", version, about, long_about = None)]
pub struct Cli {
    /// Most memory, in GiB, a batch solve (encode, train, the experiments,
    /// stream's batch comparison) may allocate; a larger problem is
    /// refused before anything is allocated, with its sizes.
    #[arg(long, global = true, value_name = "GIB", default_value_t = 4.0)]
    max_memory: f64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Solve for the activations of a sequence (SPEC §2, exact).
    Encode(encode::Args),
    /// Stream a recording frame by frame through the streaming encoder (the
    /// one a device runs) and compare with the batch optimum.
    ///
    /// Prints each event as a JSON line, then a summary: the objective, the
    /// batch optimum and their ratio, frames per second, rejected frames and
    /// how the frames' solves ended. Every frame runs up to `--iterations`
    /// working-set iterations towards its receding-horizon optimum (what is
    /// left carries over); `--certify` proves that optimum on every frame.
    /// How close the stream comes to the batch optimum then depends on the
    /// latency (`--window`, `--latency`).
    Stream(stream::Args),
    /// Learn a dictionary of primitives from sequences (SPEC §4).
    Train(train::Args),
    /// Train on bundled CMU walking (subject 35, trial 01) in 2-D PCA with
    /// two primitives (a cycle long, and 50% longer), encode the held-out
    /// trial 02, and show what was learned.
    Demo(demo::Args),
    /// Send a recording's frames to a device over a serial port (a tty, a
    /// pty, QEMU's UART) and collect its events.
    ///
    /// Prints the events as JSON lines, the same lines `stprim stream`
    /// prints, so the two can be compared; then a summary. Each frame waits
    /// for the device's answer and is sent again if the line corrupted it.
    Replay(serial::ReplayOptions),
    /// Decode a device's serial stream (events, status, counters) live, or
    /// from a capture file.
    Listen(serial::ListenOptions),
    /// Run one of the paper's experiments on real CMU data; writes JSON
    /// results and SVG figures.
    Experiment(ExperimentArgs),
    /// Run every experiment (primitives, denoise, multisubject, missing,
    /// sensitivity).
    Reproduce(Settings),
    /// Write the device blob of a dictionary.
    Export(dictionary::ExportArgs),
    /// Show the dimensions, sizes and checksum of a dictionary (JSON or blob).
    Inspect(dictionary::InspectArgs),
    /// Generate a synthetic sequence from random smooth primitives with known
    /// onsets: dict.json, frames.csv and truth.csv in a directory.
    Synth(synth::Args),
}

/// The dictionary and the frames `encode` takes.
#[derive(Debug, clap::Args)]
struct Sources {
    /// Dictionary: JSON, or a blob from `stprim export`.
    #[arg(long, value_name = "D.json")]
    dict: PathBuf,
    /// Frames, one per row, D comma-separated values (a header row of
    /// names is allowed; a NaN or empty value makes the frame missing); M
    /// raw values when the dictionary stores a projection; a `.npy` array
    /// (frames × channels); or an AMC or BVH motion (an AMC's ASF beside
    /// it) for a dictionary trained on motion capture.
    #[arg(long, value_name = "Y.csv")]
    input: PathBuf,
}

/// Options of `stprim experiment`.
#[derive(Debug, clap::Args)]
struct ExperimentArgs {
    /// Which experiment.
    #[arg(value_enum)]
    name: Experiment,
    #[command(flatten)]
    settings: Settings,
}

/// Runs the CLI with `args` (program name first); returns the exit code.
pub fn run<I, S>(args: I, out: &mut dyn Write, err: &mut dyn Write) -> i32
where
    I: IntoIterator<Item = S>,
    S: Into<std::ffi::OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let text = e.render().to_string();
            let _ = if e.use_stderr() {
                write!(err, "{text}")
            } else {
                write!(out, "{text}")
            };
            return code;
        }
    };
    if !(cli.max_memory.is_finite() && cli.max_memory > 0.0) {
        let _ = writeln!(
            err,
            "error: --max-memory {}: expected a number of GiB above 0",
            cli.max_memory
        );
        return 2;
    }
    crate::infer::encode::set_max_workspace((cli.max_memory * (1u64 << 30) as f64) as u64);
    match dispatch(cli.command, out, err) {
        Ok(()) => 0,
        Err(e) => {
            let _ = writeln!(err, "error: {e}");
            1
        }
    }
}

fn dispatch(command: Command, out: &mut dyn Write, err: &mut dyn Write) -> Result<()> {
    match command {
        Command::Encode(a) => encode::run(a, out, err),
        Command::Stream(a) => stream::run(&a, out, err),
        Command::Train(a) => train::run(a, out, err),
        Command::Demo(a) => demo::run(&a.out_dir, out, err),
        Command::Replay(o) => serial::cmd_replay(&o, out, err),
        Command::Listen(o) => serial::cmd_listen(&o, out, err),
        Command::Experiment(a) => experiments::run(a.name, &a.settings, out),
        Command::Reproduce(s) => experiments::reproduce(&s, out),
        Command::Export(a) => dictionary::export(a, out),
        Command::Inspect(a) => dictionary::inspect(&a, out),
        Command::Synth(a) => synth::run(a, out),
    }
}

/// An event as a JSON line.
pub(super) fn event_line(e: &stprim_core::stream::Event) -> String {
    event_json(e.primitive, e.onset(), e.strength, e.observed)
}

/// The JSON line of an event a device sent (the same as [`event_line`]).
pub(super) fn device_event_line(e: &stprim_core::wire::Event) -> String {
    event_json(usize::from(e.primitive), e.onset(), e.strength, e.observed)
}

/// What the JSON line of an event a device sent holds under `"event"`.
pub(super) fn device_event_fields(e: &stprim_core::wire::Event) -> serde_json::Value {
    event_value(usize::from(e.primitive), e.onset(), e.strength, e.observed)
}

fn event_value(primitive: usize, onset: f64, strength: f32, observed: f32) -> serde_json::Value {
    json!({
        "primitive": primitive,
        "onset": round_onset(onset),
        "strength": f64::from(strength),
        "observed": f64::from(observed),
    })
}

/// The JSON line of an event, the same for `stream`, `replay` and `listen`
/// (so that their outputs compare line by line).
pub(super) fn event_json(primitive: usize, onset: f64, strength: f32, observed: f32) -> String {
    json!({"event": event_value(primitive, onset, strength, observed)}).to_string()
}

/// An onset to a hundredth of a frame.
pub(super) fn round_onset(onset: f64) -> f64 {
    (onset * 100.0).round() / 100.0
}
