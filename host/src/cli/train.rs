//! `stprim train`: a dictionary learned from sequences, by our method or a
//! baseline, with a progress bar and an optional HTML report.

use super::say;
use crate::baselines::Method;
use crate::error::{write_file, Error, Result};
use crate::io::input::{is_mocap, InputFormat};
use crate::learn::data::{load_training, TrainingData};
use crate::learn::lengths::{auto_lengths, parse_lengths};
use crate::learn::train::{Init, Stop, TrainOptions, DEFAULT_WARMUP};
use crate::learn::wstep::{GroupNorm, Loss};
use crate::report::write_training_report;
use std::io::Write;
use std::path::PathBuf;

/// `--min-strength`'s default. A quarter, not a half: where occurrences
/// overlap they share each frame's coverage (δ_train), so two overlapping
/// ones come out near half of it each, and a half removed such a primitive
/// whatever its removal cost.
pub const MIN_STRENGTH: f64 = 0.25;

#[derive(Debug, clap::Args)]
pub(super) struct Args {
    /// Training sequences: AMC motions (with their ASF), BVH files or CSV
    /// frames.
    #[arg(long, required = true, num_args = 1.., value_name = "FILE")]
    pub input: Vec<PathBuf>,
    /// ASF skeleton of AMC inputs [default: NN.asf beside NN_xx.amc].
    #[arg(long, value_name = "S.asf")]
    pub asf: Option<PathBuf>,
    /// How to read the inputs [default: by the extension].
    #[arg(long, value_enum, default_value = "auto")]
    pub format: InputFormat,
    /// PCA dimensions fitted on the training data [default: 2 for AMC,
    /// none for CSV].
    #[arg(long)]
    pub pca_dim: Option<usize>,
    /// Number of primitives to start with.
    #[arg(long, default_value_t = 2)]
    pub primitives: usize,
    /// Starting primitive length in frames (training trims and grows it),
    /// a comma-separated list, or `auto`: the data's period T (the first
    /// strong autocorrelation peak, at most half the shortest sequence; the
    /// choice is printed), T, 1.5 T, 2 T, … for the primitives.
    #[arg(long, default_value = "auto")]
    pub length: String,
    /// Smoothness weight λ.
    #[arg(long, default_value_t = 1.0)]
    pub lambda: f64,
    /// Group-norm weight η.
    #[arg(long, default_value_t = 0.05)]
    pub eta: f64,
    /// Iterations at the start of training over which η rises from
    /// η/(N+1) to its value and the coverage bound falls from near P·δ to
    /// δ, so that primitives started far from any motion have time to find
    /// one before the group norm can zero them; fewer than --max-iters (0:
    /// both at their values from the first iteration, as the paper does).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_WARMUP)]
    pub warmup: usize,
    /// Coverage bound during training (δ_train).
    #[arg(long, default_value_t = 1.0)]
    pub delta: f64,
    /// Group norm: l211 (per frame) or l221 (per primitive).
    #[arg(long, default_value = "l211", value_enum)]
    pub norm: GroupNorm,
    /// ours (the paper's model), or a baseline: mp, mp-refractory
    /// (matching pursuit), sc (sparse coding, atoms of length 1).
    #[arg(long, default_value = "ours", value_enum)]
    pub method: Method,
    /// squared (SPEC §3: squared data and smoothness terms) or paper
    /// (the paper's unsquared norms, W-step to a certified duality gap).
    #[arg(long, default_value = "squared", value_enum)]
    pub loss: Loss,
    /// Initialization: segments (windows of the data that recur: a motif
    /// to start from), sines (the paper's) or random.
    #[arg(long, default_value = "segments", value_enum)]
    pub init: Init,
    /// Seed of the initialization.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Cap on alternating iterations in all, the selection's trial
    /// alternations included: training ends by then, converged or not
    /// (the summary says which).
    #[arg(long, default_value_t = 200)]
    pub max_iters: usize,
    /// Train from this many seeds (seed, seed+1, …; in parallel) and
    /// keep the lowest objective.
    #[arg(long, default_value_t = 1)]
    pub restarts: usize,
    /// Selection: remove a primitive whose removal raises the objective
    /// by at most this fraction (after the others took over); 0 only on
    /// a decrease, negative never.
    #[arg(long, default_value_t = crate::learn::train::DEFAULT_PRUNE, allow_negative_numbers = true)]
    pub prune: f64,
    /// Selection: remove a primitive whose second strongest occurrence
    /// (its activations near one onset, summed) stays below this: one used
    /// only weakly, spread over many onsets, fits noise rather than a
    /// motion that recurs (0 keeps them, as the paper's experiments do).
    #[arg(long, default_value_t = MIN_STRENGTH)]
    pub min_strength: f64,
    /// Selection: remove a primitive shorter than this fraction of the
    /// longest, whatever it costs: a primitive of a few frames patches
    /// what the others miss rather than describing a motion (0 keeps them).
    #[arg(long, default_value_t = crate::learn::train::DEFAULT_MIN_LENGTH)]
    pub min_length: f64,
    /// Output dictionary (JSON).
    #[arg(long, value_name = "D.json")]
    pub out: PathBuf,
    /// Write SVG plots and an index.html here.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Print the training summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(a: Args, out: &mut dyn Write, err: &mut dyn Write) -> Result<()> {
    let Args {
        input,
        asf,
        format,
        pca_dim,
        primitives,
        length,
        lambda,
        eta,
        warmup,
        delta,
        norm,
        method,
        loss,
        init,
        seed,
        max_iters,
        restarts,
        prune,
        min_strength,
        min_length,
        out: path,
        report: report_dir,
        json,
    } = a;
    if primitives == 0 {
        return Err(Error::new("--primitives: at least 1"));
    }
    if warmup > 0 && warmup >= max_iters {
        // Training would end inside the warm-up, at a smaller η than asked.
        return Err(Error::new(format!(
            "--warmup {warmup}: must be below --max-iters ({max_iters})"
        )));
    }
    let TrainingData {
        sequences: seqs,
        channels,
        preprocessing: pre,
        names,
    } = load_training(&input, asf.as_deref(), format, pca_dim)?;
    let lengths = if length == "auto" {
        let auto = auto_lengths(&seqs, channels, primitives);
        let _ = writeln!(err, "{}", auto.explain());
        auto.lengths
    } else {
        let lengths = parse_lengths(&length, primitives)?;
        crate::learn::lengths::fit_the_data(&lengths, &seqs, channels, &input)?;
        lengths
    };
    let options = TrainOptions {
        lengths,
        lambda,
        eta,
        warmup,
        delta,
        norm,
        loss,
        init,
        seed,
        max_iterations: max_iters,
        max_alternations: Some(max_iters),
        restarts,
        prune,
        min_strength,
        min_length,
        ..Default::default()
    };
    let mut progress = Progress::new(max_iters, err);
    let (mut dict, report) = method.train(&seqs, channels, &options, |k, f, alive| {
        progress.iteration(k, f, alive)
    })?;
    progress.finish();
    let stop_warning = match report.stop {
        Stop::IterationCap | Stop::AlternationBudget => Some(format!(
            "warning: training stopped at --max-iters {max_iters} ({}, {} alternations) before \
             it converged (the objective still fell by more than the tolerance, or selection \
             was still changing the primitives); a larger --max-iters lets it go on",
            report.stop.name(),
            report.alternations
        )),
        Stop::Converged | Stop::Completed => None,
    };
    if let Some(w) = &stop_warning {
        let _ = writeln!(err, "{w}");
    }
    let grown: Vec<String> = options
        .lengths
        .iter()
        .zip(&report.lengths)
        .filter(|(start, end)| end > start)
        .map(|(start, end)| format!("{start} → {end}"))
        .collect();
    if report.kept == options.lengths.len() && !grown.is_empty() {
        let _ = writeln!(
            err,
            "note: primitives grew beyond their starting lengths ({}): selection gave them room and the objective fell",
            grown.join(", ")
        );
    }
    // The channels keep their names: the dictionary's own, or the raw
    // ones its projection takes.
    match pre {
        Some(mut pre) => {
            pre.raw_channel_names = names.filter(|n| n.len() == pre.raw_channels());
            dict.preprocessing = Some(pre);
        }
        None => dict.channel_names = names.filter(|n| n.len() == dict.channels),
    }
    if let Some(dir) = &report_dir {
        let name = format!("the first training sequence ({})", input[0].display());
        write_training_report(
            dir,
            &dict,
            &report,
            &name,
            &seqs[0],
            delta,
            is_mocap(&input),
        )?;
    }
    write_file(&path, dict.to_json().as_bytes())?;
    if json {
        say(out, report.to_json().to_string())
    } else {
        let kept = if method == Method::Sc {
            format!("{} atoms (sparse coding)", report.kept)
        } else {
            format!(
                "{} primitive(s) kept of {}, lengths {:?} frames ({} removed by selection{}{}{})",
                report.kept,
                options.lengths.len(),
                report.lengths,
                report.selections.len(),
                match options
                    .lengths
                    .len()
                    .saturating_sub(report.kept + report.selections.len() + report.left_out)
                {
                    0 => String::new(),
                    n => format!(", {n} zeroed by the group norm or left unused"),
                },
                match report.left_out {
                    0 => String::new(),
                    n => format!(
                        ", {n} left out at the end as too short or diffuse (under \
                         --min-strength), which selection had no budget left to try removing"
                    ),
                },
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
                     {} iterations ({} alternations, {}), objective {:.6e} → {:.6e}, {:.2} s; wrote {}",
                seqs.len(),
                method.name(),
                report.objective.len(),
                report.alternations,
                report.stop.name(),
                report.objective.first().copied().unwrap_or(0.0),
                report.objective.last().copied().unwrap_or(0.0),
                report.seconds,
                path.display()
            ),
        )
    }
}

/// Training progress: a bar on a terminal, one line per iteration
/// otherwise (a log keeps every line, no carriage returns).
pub(super) struct Progress<'e> {
    bar: Option<indicatif::ProgressBar>,
    err: &'e mut dyn Write,
}

impl<'e> Progress<'e> {
    pub(super) fn new(max_iterations: usize, err: &'e mut dyn Write) -> Self {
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

    pub(super) fn iteration(&mut self, k: usize, objective: f64, alive: usize) {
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

    pub(super) fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}
