//! The `stprim` command line.

mod experiment;
mod reproduction;
mod serial;

use crate::csv::{format_activations, read_frames, read_mask};
use crate::dictionary::{Dictionary, DEFAULT_DELTA};
use crate::encode::encode;
use crate::error::{read_file, write_file, Error, Result};
use crate::stream::{evaluate_activations, stream_frames, StreamOptions};
use crate::synth::{generate, SynthSpec};
use clap::{Parser, Subcommand};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use stprim_core::blob::{self, BlobView};

/// Learn and detect interpretable spatio-temporal motion primitives.
#[derive(Debug, Parser)]
#[command(name = "stprim", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Solve for the activations of a sequence (SPEC §2, exact).
    Encode {
        /// Dictionary: JSON, or a blob from `stprim export`.
        #[arg(long, value_name = "D.json")]
        dict: PathBuf,
        /// Frames, one per row, D comma-separated values (a header row of
        /// names is allowed); M raw values when the dictionary stores a
        /// projection; or an AMC motion (its ASF beside it) for a dictionary
        /// trained on mocap.
        #[arg(long, value_name = "Y.csv")]
        input: PathBuf,
        /// One 0/1 per row (0 = missing frame).
        #[arg(long, value_name = "M.csv")]
        mask: Option<PathBuf>,
        /// Coverage bound δ [default: the dictionary's, else 1.3].
        #[arg(long)]
        delta: Option<f64>,
        /// Write the nonzero activations as CSV `primitive,onset,strength`.
        #[arg(long, value_name = "A.csv")]
        out: Option<PathBuf>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Stream a recording frame by frame through the streaming encoder (the
    /// one a device runs) and compare with the batch optimum.
    ///
    /// Prints each event as a JSON line, then a summary: the objective, the
    /// batch optimum and their ratio, frames per second, rejected frames and
    /// how the window solves ended. With the window solver (the host's
    /// default) every frame's window problem is solved to its optimum (up
    /// to `--window-iterations`); how close the stream comes to the batch
    /// optimum then depends on the latency (`--window`, `--latency`).
    Stream {
        /// Dictionary: JSON, or a blob from `stprim export`.
        #[arg(long, value_name = "D.json")]
        dict: PathBuf,
        /// Frames, as for `encode`.
        #[arg(long, value_name = "Y.csv")]
        input: PathBuf,
        /// Window N in frames (bounds the latency: latency + max Q ≤ N)
        /// [default: 8 × the longest primitive, at most 1024; at most 1024].
        #[arg(long)]
        window: Option<usize>,
        /// Latency in frames before an activation is final [default: N − max Q].
        #[arg(long)]
        latency: Option<usize>,
        /// Working-set iterations per frame at most (what is left carries
        /// over to the next frame) [default: 8, as on a device].
        #[arg(long)]
        iterations: Option<usize>,
        /// Exact gradients of activations on a bound renewed per frame, in
        /// rotation [default: the live ones every 8 frames].
        #[arg(long)]
        pricing: Option<usize>,
        /// Most activations the solver moves at once (the free set; a
        /// device's is fixed at build time: 32 for the reference firmware,
        /// whose events `--free-limit 32` reproduces bit for bit; held
        /// frames: half as many) [default: 256, the host's capacity].
        #[arg(long)]
        free_limit: Option<usize>,
        /// Certify every frame's receding-horizon optimum (exact pricing on
        /// every frame; slower).
        #[arg(long)]
        certify: bool,
        /// Occurrences at least this strong (their activations' total) are
        /// events [default: 0.5].
        #[arg(long)]
        threshold: Option<f32>,
        /// Least share of an occurrence's support that must have been
        /// observed for it to be an event (0 keeps occurrences at the
        /// stream's edges) [default: 0.5].
        #[arg(long)]
        min_observed: Option<f32>,
        /// Coverage bound δ [default: the dictionary's, else 1.3].
        #[arg(long)]
        delta: Option<f64>,
        /// Write the final activations as CSV `primitive,onset,strength`.
        #[arg(long, value_name = "A.csv")]
        out: Option<PathBuf>,
        /// Skip the batch solve (no `batch_objective` in the summary).
        #[arg(long)]
        no_batch: bool,
        /// Print the summary as JSON too.
        #[arg(long)]
        json: bool,
    },
    /// Learn a dictionary of primitives from sequences (SPEC §4).
    Train {
        /// Training sequences: AMC motions (with their ASF), BVH files or CSV
        /// frames.
        #[arg(long, required = true, num_args = 1.., value_name = "FILE")]
        input: Vec<PathBuf>,
        /// ASF skeleton of AMC inputs [default: NN.asf beside NN_xx.amc].
        #[arg(long, value_name = "S.asf")]
        asf: Option<PathBuf>,
        /// How to read the inputs [default: by the extension].
        #[arg(long, value_enum, default_value = "auto")]
        format: InputFormat,
        /// PCA dimensions fitted on the training data [default: 2 for AMC,
        /// none for CSV].
        #[arg(long)]
        pca_dim: Option<usize>,
        /// Number of primitives to start with.
        #[arg(long, default_value_t = 2)]
        primitives: usize,
        /// Primitive length in frames, a comma-separated list, or `auto`
        /// (the principal period T of the data: T, 1.5 T, 2 T, …).
        #[arg(long, default_value = "auto")]
        length: String,
        /// Smoothness weight λ.
        #[arg(long, default_value_t = 1.0)]
        lambda: f64,
        /// Group-norm weight η.
        #[arg(long, default_value_t = 0.05)]
        eta: f64,
        /// Coverage bound during training (δ_train).
        #[arg(long, default_value_t = 1.0)]
        delta: f64,
        /// Group norm: l211 (per frame) or l221 (per primitive).
        #[arg(long, default_value = "l211")]
        norm: String,
        /// ours (the paper's model), or a baseline: mp, mp-refractory
        /// (matching pursuit), sc (sparse coding, atoms of length 1).
        #[arg(long, default_value = "ours")]
        method: String,
        /// squared (SPEC §3: squared data and smoothness terms) or paper
        /// (the paper's unsquared norms, W-step to a certified duality gap).
        #[arg(long, default_value = "squared")]
        loss: String,
        /// Initialization: sines or random.
        #[arg(long, default_value = "sines")]
        init: String,
        /// Seed of the initialization.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Cap on alternating iterations.
        #[arg(long, default_value_t = 50)]
        max_iters: usize,
        /// Train from this many seeds (seed, seed+1, …; in parallel) and
        /// keep the lowest objective.
        #[arg(long, default_value_t = 1)]
        restarts: usize,
        /// Selection: remove a primitive whose removal raises the objective
        /// by at most this fraction (after the others took over); 0 only on
        /// a decrease, negative never.
        #[arg(long, default_value_t = crate::train::DEFAULT_PRUNE, allow_negative_numbers = true)]
        prune: f64,
        /// Output dictionary (JSON).
        #[arg(long, value_name = "D.json")]
        out: PathBuf,
        /// Write SVG plots and an index.html here.
        #[arg(long, value_name = "DIR")]
        report: Option<PathBuf>,
        /// Print the training summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Train on bundled CMU walking (subject 35, trial 01) in 2-D PCA with
    /// two primitives (a cycle long, and 50% longer), encode the held-out
    /// trial 02, and show what was learned.
    Demo {
        /// Where to write the dictionary and the activations.
        #[arg(long, value_name = "DIR", default_value = "demo-out")]
        out_dir: PathBuf,
    },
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
    Experiment(experiment::ExperimentOptions),
    /// Run every experiment (primitives, denoise, multisubject, missing,
    /// sensitivity).
    Reproduce(experiment::ReproduceOptions),
    /// Write the device blob of a dictionary.
    Export {
        /// Dictionary (JSON).
        #[arg(long, value_name = "D.json")]
        dict: PathBuf,
        /// Output blob.
        #[arg(long, value_name = "D.bin")]
        out: PathBuf,
        /// Leave the stored PCA out: the device then takes frames in the
        /// dictionary's channels (`stprim replay --dict D.json` projects
        /// them on the host), and needs no room for the projection.
        #[arg(long)]
        no_preprocessing: bool,
    },
    /// Show the dimensions, sizes and checksum of a dictionary (JSON or blob).
    Inspect {
        /// The dictionary file.
        path: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Generate a synthetic sequence from random smooth primitives with known
    /// onsets: dict.json, frames.csv and truth.csv in a directory.
    Synth {
        /// Output directory (created if missing).
        #[arg(long, value_name = "DIR")]
        out_dir: PathBuf,
        /// Channels D.
        #[arg(long, default_value_t = 4)]
        channels: usize,
        /// Primitive lengths, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = vec![40usize, 60])]
        lengths: Vec<usize>,
        /// Frames L.
        #[arg(long, default_value_t = 600)]
        frames: usize,
        /// Noise standard deviation relative to the signal RMS.
        #[arg(long, default_value_t = 0.05)]
        noise: f64,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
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
        Command::Encode {
            dict,
            input,
            mask,
            delta,
            out: out_path,
            json,
        } => cmd_encode(
            &dict,
            &input,
            mask.as_deref(),
            delta,
            out_path.as_deref(),
            json,
            out,
            err,
        ),
        Command::Replay(o) => serial::cmd_replay(&o, out, err),
        Command::Experiment(o) => experiment::cmd_experiment(&o, out),
        Command::Reproduce(o) => experiment::cmd_reproduce(&o, out),
        Command::Listen(o) => serial::cmd_listen(&o, out, err),
        Command::Stream {
            dict,
            input,
            window,
            latency,
            iterations,
            pricing,
            free_limit,
            certify,
            threshold,
            min_observed,
            delta,
            out: out_path,
            no_batch,
            json,
        } => {
            let options = StreamOptions {
                window,
                latency,
                iterations,
                pricing,
                free_limit,
                certify,
                threshold,
                min_observed,
                delta,
            };
            cmd_stream(
                &dict,
                &input,
                &options,
                out_path.as_deref(),
                no_batch,
                json,
                out,
            )
        }
        Command::Train {
            input,
            asf,
            format,
            pca_dim,
            primitives,
            length,
            lambda,
            eta,
            delta,
            norm,
            method,
            loss,
            init,
            seed,
            max_iters,
            restarts,
            prune,
            out: path,
            report: report_dir,
            json,
        } => {
            let norm = match norm.as_str() {
                "l211" => crate::wstep::GroupNorm::L211,
                "l221" => crate::wstep::GroupNorm::L221,
                other => {
                    return Err(Error::new(format!(
                        "--norm {other:?}: expected l211 or l221"
                    )))
                }
            };
            let loss = match loss.as_str() {
                "squared" => crate::wstep::Loss::Squared,
                "paper" => crate::wstep::Loss::Paper,
                other => {
                    return Err(Error::new(format!(
                        "--loss {other:?}: expected squared or paper"
                    )))
                }
            };
            let init = match init.as_str() {
                "sines" => crate::train::Init::Sines,
                "random" => crate::train::Init::Random,
                other => {
                    return Err(Error::new(format!(
                        "--init {other:?}: expected sines or random"
                    )))
                }
            };
            let (seqs, channels, pre) = load_training(&input, asf.as_deref(), format, pca_dim)?;
            let lengths = parse_lengths(&length, primitives, &seqs[0], channels)?;
            let options = crate::train::TrainOptions {
                lengths,
                lambda,
                eta,
                delta,
                norm,
                loss,
                init,
                seed,
                max_iterations: max_iters,
                restarts,
                prune,
                ..Default::default()
            };
            let method = crate::baselines::Method::parse(&method)?;
            let mut progress = Progress::new(max_iters, err);
            let (mut dict, report) = if method == crate::baselines::Method::Ours {
                crate::train::train(&seqs, channels, &options, |k, f, alive| {
                    progress.iteration(k, f, alive)
                })?
            } else {
                crate::baselines::train_baseline(&seqs, channels, &options, method, |k, f, _| {
                    progress.iteration(k, f, options.lengths.len())
                })?
            };
            progress.finish();
            if let Some(dir) = &report_dir {
                write_training_report(dir, &dict, &report, &seqs[0], delta, is_mocap(&input))?;
            }
            dict.preprocessing = pre;
            write_file(&path, dict.to_json().as_bytes())?;
            if json {
                say(out, report.to_json().to_string())
            } else {
                let kept = if method == crate::baselines::Method::Sc {
                    format!("{} atoms (sparse coding)", report.kept)
                } else {
                    format!(
                        "{} primitive(s) kept of {}, lengths {:?} frames ({} removed by selection{})",
                        report.kept,
                        options.lengths.len(),
                        report.lengths,
                        report.selections.len(),
                        if report.restarts.is_empty() {
                            String::new()
                        } else {
                            format!(
                                "; best of {} restarts, objectives {:.4?}",
                                report.restarts.len(),
                                report.restarts
                            )
                        }
                    )
                };
                say(
                    out,
                    format!(
                        "trained on {} sequence(s) of {channels} channels ({}): {kept}; \
                         {} iterations, objective {:.6e} → {:.6e}, {:.2} s; wrote {}",
                        seqs.len(),
                        method.name(),
                        report.objective.len(),
                        report.objective.first().copied().unwrap_or(0.0),
                        report.objective.last().copied().unwrap_or(0.0),
                        report.seconds,
                        path.display()
                    ),
                )
            }
        }
        Command::Demo { out_dir } => cmd_demo(&out_dir, out, err),
        Command::Export {
            dict,
            out: path,
            no_preprocessing,
        } => {
            let mut d = Dictionary::load(&dict)?;
            if no_preprocessing {
                d.preprocessing = None;
            }
            let bytes = d.to_blob().map_err(|e| Error::file(&dict, e))?;
            write_file(&path, &bytes)?;
            let crc = BlobView::parse(&bytes).map(|b| b.crc()).unwrap_or(0);
            say(
                out,
                format!(
                    "wrote {} ({} bytes, CRC-32 {crc:#010x})",
                    path.display(),
                    bytes.len()
                ),
            )
        }
        Command::Inspect { path, json } => cmd_inspect(&path, json, out),
        Command::Synth {
            out_dir,
            channels,
            lengths,
            frames,
            noise,
            seed,
        } => {
            if channels == 0 || lengths.is_empty() || lengths.contains(&0) || frames == 0 {
                return Err(Error::new(
                    "synth: channels, lengths and frames must be ≥ 1",
                ));
            }
            let s = generate(&SynthSpec {
                channels,
                lengths,
                frames,
                noise,
                seed,
                ..Default::default()
            });
            std::fs::create_dir_all(&out_dir)
                .map_err(|e| Error::file(&out_dir, format!("cannot create: {e}")))?;
            let mut dict = s.dictionary.clone();
            dict.delta = Some(DEFAULT_DELTA);
            dict.training =
                Some(json!({"method": "synthetic ground truth", "seed": seed, "noise": noise}));
            write_file(&out_dir.join("dict.json"), dict.to_json().as_bytes())?;
            let mut csv = (0..channels)
                .map(|c| format!("ch{c}"))
                .collect::<Vec<_>>()
                .join(",")
                + "\n";
            for f in s.frames.chunks_exact(channels) {
                let row: Vec<String> = f.iter().map(|v| format!("{v:.6}")).collect();
                csv += &row.join(",");
                csv.push('\n');
            }
            write_file(&out_dir.join("frames.csv"), csv.as_bytes())?;
            write_file(
                &out_dir.join("truth.csv"),
                format_activations(&s.truth).as_bytes(),
            )?;
            say(
                out,
                format!(
                    "wrote {dir}/dict.json, {dir}/frames.csv ({frames} frames), {dir}/truth.csv ({n} occurrences)",
                    dir = out_dir.display(),
                    n = s.truth.len()
                ),
            )
        }
    }
}

fn say(out: &mut dyn Write, line: String) -> Result<()> {
    writeln!(out, "{line}").map_err(|e| Error::new(format!("cannot write output: {e}")))
}

#[allow(clippy::too_many_arguments)]
fn cmd_encode(
    dict_path: &Path,
    input: &Path,
    mask_path: Option<&Path>,
    delta: Option<f64>,
    out_path: Option<&Path>,
    json: bool,
    out: &mut dyn Write,
    err: &mut dyn Write,
) -> Result<()> {
    let dict = Dictionary::load(dict_path)?;
    let d = dict.channels;
    let mut accepted = vec![d];
    if let Some(pre) = &dict.preprocessing {
        accepted.push(pre.raw_channels());
    }
    let frames = read_input(input, &accepted)?;
    let values = in_dictionary_space(&dict, &frames);
    let l = values.len() / d;
    let mask = match mask_path {
        Some(p) => {
            let m = read_mask(p)?;
            if m.len() != l {
                return Err(Error::file(
                    p,
                    format!(
                        "{} mask rows, but {} has {l} frames",
                        m.len(),
                        input.display()
                    ),
                ));
            }
            Some(m)
        }
        None => None,
    };
    let delta = delta.or(dict.delta).unwrap_or(DEFAULT_DELTA);
    if !(delta.is_finite() && delta >= 0.0) {
        return Err(Error::new(format!(
            "--delta {delta}: expected a finite number ≥ 0"
        )));
    }
    let method = crate::baselines::Method::of(&dict);
    if method != crate::baselines::Method::Ours {
        let start = Instant::now();
        let (acts, objective) =
            crate::baselines::encode_with_method(&dict, &values, mask.as_deref(), method)?;
        if let Some(p) = out_path {
            write_file(p, format_activations(&acts).as_bytes())?;
        }
        let seconds = start.elapsed().as_secs_f64();
        return if json {
            say(
                out,
                json!({"method": method.name(), "objective": objective, "frames": l,
                    "channels": d, "primitives": dict.lengths.len(), "active": acts.len(),
                    "seconds": seconds})
                .to_string(),
            )
        } else {
            say(
                out,
                format!(
                    "encoded {l} frames with {} ({} activations): objective {objective:.6e}",
                    method.name(),
                    acts.len()
                ),
            )
        };
    }
    let start = Instant::now();
    let enc = encode(&dict, &values, mask.as_deref(), delta)?;
    let seconds = start.elapsed().as_secs_f64();
    let cert = enc.certificate;
    let acts = enc.nonzero(&dict);
    if let Some(p) = out_path {
        write_file(p, format_activations(&acts).as_bytes())?;
    }
    let outcome = format!("{:?}", cert.outcome);
    if !matches!(cert.outcome, stprim_core::solver::Outcome::Converged) {
        let _ = writeln!(
            err,
            "warning: the solver stopped with outcome {outcome}; the certified gap is {:.3e}",
            cert.gap
        );
    }
    if json {
        let v = json!({
            "objective": cert.objective,
            "gap": cert.gap,
            "iterations": cert.iterations,
            "outcome": outcome,
            "frames": l,
            "channels": d,
            "primitives": dict.lengths.len(),
            "delta": delta,
            "active": cert.active,
            "max_violation": cert.max_violation,
            "masked_frames": mask.as_ref().map_or(0, |m| m.iter().filter(|&&x| !x).count()),
            "seconds": seconds,
        });
        say(out, v.to_string())
    } else {
        say(
            out,
            format!(
                "encoded {l} frames of {d} channels against {} primitives (δ = {delta})\n\
                 objective {:.6e}, certified gap {:.2e} ({} interior-point iterations, {outcome})\n\
                 {} nonzero activations{}; {:.3} s",
                dict.lengths.len(),
                cert.objective,
                cert.gap,
                cert.iterations,
                cert.active,
                out_path.map_or(String::new(), |p| format!(", written to {}", p.display())),
                seconds
            ),
        )
    }
}

fn is_mocap(inputs: &[PathBuf]) -> bool {
    inputs
        .iter()
        .all(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("amc")))
}

/// The report of a training run, on its first sequence (re-encoded with the
/// final dictionary at δ_train).
fn write_training_report(
    dir: &Path,
    dict: &Dictionary,
    report: &crate::train::TrainReport,
    frames: &[f64],
    delta: f64,
    mocap: bool,
) -> Result<()> {
    let enc = encode(dict, frames, None, delta)?;
    crate::report::write_report(
        dir,
        dict,
        report,
        frames,
        &enc.activations,
        mocap.then_some(crate::mocap::CMU_RATE),
    )
}

fn cmd_demo(out_dir: &Path, out: &mut dyn Write, err: &mut dyn Write) -> Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("data/cmu");
    let root = if root.is_dir() {
        root
    } else {
        PathBuf::from("data/cmu")
    };
    let train_path = root.join("35_01.amc");
    let test_path = root.join("35_02.amc");
    std::fs::create_dir_all(out_dir)
        .map_err(|e| Error::file(out_dir, format!("cannot create: {e}")))?;
    say(
        out,
        format!(
            "training on {} (2-D PCA, 2 primitives: a cycle long and 50% longer) …",
            train_path.display()
        ),
    )?;
    let (seqs, channels, pre) = load_training(
        std::slice::from_ref(&train_path),
        None,
        InputFormat::Auto,
        Some(2),
    )?;
    let lengths = parse_lengths("auto", 2, &seqs[0], channels)?;
    let options = crate::train::TrainOptions {
        lengths: lengths.clone(),
        max_iterations: 40,
        ..Default::default()
    };
    let mut progress = Progress::new(options.max_iterations, err);
    let (mut dict, report) = crate::train::train(&seqs, channels, &options, |k, f, alive| {
        progress.iteration(k, f, alive)
    })?;
    progress.finish();
    let report_dir = out_dir.join("report");
    write_training_report(&report_dir, &dict, &report, &seqs[0], options.delta, true)?;
    dict.preprocessing = pre;
    let dict_path = out_dir.join("walk.json");
    write_file(&dict_path, dict.to_json().as_bytes())?;
    let rate = crate::mocap::CMU_RATE;
    let mut s = format!(
        "started with lengths {:?} frames; kept {} primitive(s): {}\n",
        lengths,
        report.kept,
        report
            .lengths
            .iter()
            .map(|&q| format!("{q} frames ({:.2} s)", q as f64 / rate))
            .collect::<Vec<_>>()
            .join(", ")
    );
    // Held-out trial: raw 59-channel frames through the stored PCA.
    let test = read_input(&test_path, &[59])?;
    let v = dict
        .preprocessing
        .as_ref()
        .map(|p| p.project(&test.values, dict.channels))
        .unwrap_or_default();
    let enc = encode(&dict, &v, None, 1.3)?;
    let acts = enc.nonzero(&dict);
    let acts_path = out_dir.join("35_02-activations.csv");
    write_file(&acts_path, format_activations(&acts).as_bytes())?;
    let frames = v.len() / dict.channels;
    for p in 0..dict.lengths.len() {
        // Smeared activations grouped into occurrences (within a tenth of
        // the primitive's length).
        let mine: Vec<_> = acts.iter().filter(|a| a.primitive == p).cloned().collect();
        let strong: Vec<String> =
            crate::encode::occurrences(&mine, (dict.lengths[p] / 10).max(1) as isize)
                .iter()
                .filter(|a| a.strength >= 0.5)
                .map(|a| format!("{} ({:.2})", a.onset, a.strength))
                .collect();
        let total: f64 = acts
            .iter()
            .filter(|a| a.primitive == p)
            .map(|a| a.strength)
            .sum();
        let cycles = frames as f64 / dict.lengths[p] as f64;
        s += &format!(
            "held-out 35_02 ({frames} frames, {cycles:.1} cycles of primitive {p}): total activation {total:.2} \
             ({:.2} per cycle); occurrences of strength ≥ 0.5 at frames {}\n",
            total / cycles,
            strong.join(", ")
        );
    }
    s += &format!(
        "objective on 35_02: {:.4e} ({:?}); dictionary {}, activations {}\nreport: open {} in a browser",
        enc.certificate.objective,
        enc.certificate.outcome,
        dict_path.display(),
        acts_path.display(),
        report_dir.join("index.html").display()
    );
    say(out, s)
}

/// How an input file is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum InputFormat {
    /// By the extension: `.amc`, `.bvh`, anything else CSV.
    Auto,
    /// CMU ASF/AMC motion (the ASF from `--asf`, else `NN.asf` beside it).
    Amc,
    /// BVH motion.
    Bvh,
    /// CSV, one frame a row.
    Csv,
}

impl InputFormat {
    fn of(self, path: &Path) -> InputFormat {
        let ext = |e: &str| path.extension().is_some_and(|x| x.eq_ignore_ascii_case(e));
        match self {
            InputFormat::Auto if ext("amc") => InputFormat::Amc,
            InputFormat::Auto if ext("bvh") => InputFormat::Bvh,
            InputFormat::Auto => InputFormat::Csv,
            f => f,
        }
    }
}

/// The skeleton of an AMC file: `asf` if given, else `NN.asf` beside
/// `NN_xx.amc`.
fn asf_for(path: &Path, asf: Option<&Path>) -> PathBuf {
    match asf {
        Some(a) => a.to_path_buf(),
        None => {
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default();
            let subject = name.split('_').next().unwrap_or("");
            path.with_file_name(format!("{subject}.asf"))
        }
    }
}

/// Reads an input of frames: an AMC motion (59 channels, its ASF beside it
/// as NN.asf) or CSV accepting the given channel counts.
fn read_input(path: &Path, accepted: &[usize]) -> Result<crate::csv::Frames> {
    read_input_as(path, accepted, InputFormat::Auto, None)
}

/// [`read_input`] with the format and the ASF given.
fn read_input_as(
    path: &Path,
    accepted: &[usize],
    format: InputFormat,
    asf: Option<&Path>,
) -> Result<crate::csv::Frames> {
    let motion = match format.of(path) {
        InputFormat::Amc => {
            let sk = crate::mocap::read_asf(&asf_for(path, asf))?;
            crate::mocap::read_amc(path, &sk)?.without_root_translation()
        }
        InputFormat::Bvh => crate::bvh::read_bvh(path)?,
        _ => return read_frames(path, accepted),
    };
    if !accepted.is_empty() && !accepted.contains(&motion.channels.len()) {
        return Err(Error::file(
            path,
            format!(
                "{} channels, but the dictionary takes {accepted:?}",
                motion.channels.len()
            ),
        ));
    }
    Ok(crate::csv::Frames {
        channels: motion.channels.len(),
        values: motion.values,
        names: Some(motion.channels),
    })
}

/// Frames in the dictionary's space: raw frames (as many channels as the
/// stored projection takes) are projected, others are taken as they are.
fn in_dictionary_space(dict: &Dictionary, frames: &crate::csv::Frames) -> Vec<f64> {
    match &dict.preprocessing {
        Some(pre) if frames.channels == pre.raw_channels() && frames.channels != dict.channels => {
            pre.project(&frames.values, dict.channels)
        }
        _ => frames.values.clone(),
    }
}

/// Loads training sequences: AMC (59 channels, PCA to `pca_dim`, default 2)
/// or CSV (PCA only if asked). Returns the sequences in the dictionary's
/// frame space, their channel count, and the fitted projection.
#[allow(clippy::type_complexity)]
fn load_training(
    inputs: &[PathBuf],
    asf: Option<&Path>,
    format: InputFormat,
    pca_dim: Option<usize>,
) -> Result<(
    Vec<Vec<f64>>,
    usize,
    Option<crate::dictionary::Preprocessing>,
)> {
    let mut raw = Vec::new();
    let mut width = None;
    for path in inputs {
        let is_amc = format.of(path) == InputFormat::Amc;
        let f = read_input_as(path, &[], format, asf)?;
        let (values, channels) = (f.values, f.channels);
        if let Some(w) = width {
            if w != channels {
                return Err(Error::file(
                    path,
                    format!("{channels} channels, but the first input has {w}"),
                ));
            }
        }
        width = Some(channels);
        raw.push((values, is_amc));
    }
    let channels = width.unwrap_or(0);
    let dims = pca_dim.or(if raw.iter().any(|r| r.1) {
        Some(2)
    } else {
        None
    });
    match dims {
        Some(d) if d > 0 && d <= channels => {
            let all: Vec<f64> = raw.iter().flat_map(|r| r.0.iter().copied()).collect();
            let pre = crate::pca::fit(&all, channels, d);
            let seqs = raw.iter().map(|r| pre.project(&r.0, d)).collect();
            Ok((seqs, d, Some(pre)))
        }
        Some(d) => Err(Error::new(format!(
            "--pca-dim {d}: between 1 and the {channels} channels"
        ))),
        None => Ok((raw.into_iter().map(|r| r.0).collect(), channels, None)),
    }
}

/// `auto`, one length, or a comma-separated list.
fn parse_lengths(
    spec: &str,
    primitives: usize,
    first: &[f64],
    channels: usize,
) -> Result<Vec<usize>> {
    if primitives == 0 {
        return Err(Error::new("--primitives: at least 1"));
    }
    if spec == "auto" {
        let x: Vec<f64> = first.chunks_exact(channels).map(|f| f[0]).collect();
        let t = crate::train::principal_period(&x, 8, x.len() / 2);
        return Ok((0..primitives).map(|p| t + t * p / 2).collect());
    }
    let parts: Vec<usize> = spec
        .split(',')
        .map(|s| s.trim().parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            Error::new(format!(
                "--length {spec:?}: expected auto, a number, or numbers separated by commas"
            ))
        })?;
    if parts.contains(&0) {
        return Err(Error::new("--length: lengths must be ≥ 1"));
    }
    Ok(match parts.len() {
        1 => vec![parts[0]; primitives],
        n if n == primitives => parts,
        n => {
            return Err(Error::new(format!(
                "--length lists {n} lengths for {primitives} primitives"
            )))
        }
    })
}

fn cmd_stream(
    dict_path: &Path,
    input: &Path,
    options: &StreamOptions,
    out_path: Option<&Path>,
    no_batch: bool,
    json: bool,
    out: &mut dyn Write,
) -> Result<()> {
    let dict = Dictionary::load(dict_path)?;
    let mut accepted = vec![dict.channels];
    if let Some(pre) = &dict.preprocessing {
        accepted.push(pre.raw_channels());
    }
    let frames = read_input(input, &accepted)?;
    let mut lines = Vec::new();
    let run = stream_frames(&dict, &frames.values, frames.channels, None, options, |o| {
        if let stprim_core::stream::Output::Event(e) = o {
            lines.push(event_line(e));
        }
    })?;
    for l in &lines {
        say(out, l.clone())?;
    }
    let values = in_dictionary_space(&dict, &frames);
    let (objective, violation) =
        evaluate_activations(&dict, &values, &run.finals, f64::from(run.config.delta));
    let batch = if no_batch {
        None
    } else {
        Some(
            encode(&dict, &values, None, f64::from(run.config.delta))?
                .certificate
                .objective,
        )
    };
    if let Some(p) = out_path {
        write_file(p, format_activations(&run.finals).as_bytes())?;
    }
    let fps = run.reports.len() as f64 / run.seconds.max(1e-9);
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
            ) + &window_solves(&run.counters),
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

/// An event as a JSON line.
pub(crate) fn event_line(e: &stprim_core::stream::Event) -> String {
    event_json(e.primitive, e.onset(), e.strength, e.observed)
}

/// The JSON line of an event, the same for `stream`, `replay` and `listen`
/// (so that their outputs compare line by line).
pub(crate) fn event_json(primitive: usize, onset: f64, strength: f32, observed: f32) -> String {
    json!({"event": {
        "primitive": primitive,
        "onset": round_onset(onset),
        "strength": f64::from(strength),
        "observed": f64::from(observed),
    }})
    .to_string()
}

/// An onset to a hundredth of a frame.
pub(crate) fn round_onset(onset: f64) -> f64 {
    (onset * 100.0).round() / 100.0
}

fn cmd_inspect(path: &Path, json: bool, out: &mut dyn Write) -> Result<()> {
    let bytes = read_file(path)?;
    let is_blob = bytes.starts_with(&blob::MAGIC);
    let (dict, blob_bytes) = if is_blob {
        let d = Dictionary::from_blob(&bytes).map_err(|e| Error::file(path, e))?;
        (d, bytes.clone())
    } else {
        let d = Dictionary::from_json(&bytes, path)?;
        let b = d.to_blob().map_err(|e| Error::file(path, e))?;
        (d, b)
    };
    let view = BlobView::parse(&blob_bytes).map_err(|e| Error::file(path, e))?;
    let frames: usize = dict.lengths.iter().sum();
    let raw = dict.preprocessing.as_ref().map_or(0, |p| p.raw_channels());
    if json {
        let v = json!({
            "path": path.display().to_string(),
            "kind": if is_blob { "blob" } else { "json" },
            "file_bytes": bytes.len(),
            "blob_bytes": blob_bytes.len(),
            "blob_version": blob::VERSION,
            "crc32": format!("{:#010x}", view.crc()),
            "channels": dict.channels,
            "primitives": dict.lengths.len(),
            "lengths": dict.lengths,
            "weights": frames * dict.channels,
            "raw_channels": raw,
            "delta": dict.delta,
            "scale": dict.scale,
        });
        return say(out, v.to_string());
    }
    let mut s = if is_blob {
        format!(
            "{}: stprim dictionary blob v{}, {} bytes, CRC-32 {:#010x} (valid)\n",
            path.display(),
            blob::VERSION,
            bytes.len(),
            view.crc()
        )
    } else {
        format!(
            "{}: stprim dictionary JSON, {} bytes; its blob: {} bytes, CRC-32 {:#010x}\n",
            path.display(),
            bytes.len(),
            blob_bytes.len(),
            view.crc()
        )
    };
    s += &format!(
        "channels {}, primitives {}, lengths {:?} ({frames} frames, {} weights)\n",
        dict.channels,
        dict.lengths.len(),
        dict.lengths,
        frames * dict.channels
    );
    s += &match &dict.preprocessing {
        Some(_) => format!(
            "preprocessing: {raw} raw channels → {} (mean and basis)\n",
            dict.channels
        ),
        None => "preprocessing: none (frames are encoded as given)\n".into(),
    };
    s += &format!(
        "delta {}, scale {}",
        dict.delta
            .map_or("unset (1.3 when encoding)".into(), |d| d.to_string()),
        dict.scale.map_or("unset".into(), |d| d.to_string())
    );
    say(out, s)
}

/// Training progress: a bar on a terminal, one line per iteration
/// otherwise (a log keeps every line, no carriage returns).
struct Progress<'e> {
    bar: Option<indicatif::ProgressBar>,
    err: &'e mut dyn Write,
}

impl<'e> Progress<'e> {
    fn new(max_iterations: usize, err: &'e mut dyn Write) -> Self {
        use std::io::IsTerminal;
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(max_iterations as u64);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "training {bar:30} {pos}/{len} iterations, {elapsed}: {msg}",
            ) {
                bar.set_style(style);
            }
            bar
        });
        Progress { bar, err }
    }

    fn iteration(&mut self, k: usize, objective: f64, alive: usize) {
        let msg = format!("objective {objective:.6e}, {alive} primitives alive");
        match &self.bar {
            Some(bar) => {
                bar.set_position(k as u64);
                bar.set_message(msg);
            }
            None => {
                let _ = writeln!(self.err, "iteration {k}: {msg}");
            }
        }
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}
