//! Training (SPEC §4): alternating minimization of the paper's objective
//! over the activations of every sequence (the exact solver of
//! `stprim-core`, δ_train) and the shared dictionary ([`crate::wstep`]),
//! then trimming of low-energy leading and trailing frames and removal of
//! vanished primitives, so that the number and the lengths of the
//! primitives are outputs.
//!
//! Frames are expected preprocessed (PCA, for instance); training scales them
//! to unit RMS internally, so that λ and η mean the same for any data, and
//! undoes the scaling on the weights it returns.

use crate::dictionary::Dictionary;
use crate::encode::encode;
use crate::error::{Error, Result};
use crate::synth::SplitMix;
use crate::wstep::{self, GroupNorm, Loss, Sequence, WProblem};
use serde_json::json;

/// How primitives start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Init {
    /// Sums of three sinusoids whose frequencies avoid the data's principal
    /// one (the paper's initialization).
    Sines,
    /// Smoothed Gaussian noise.
    Random,
}

/// Training settings.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Primitive lengths (their number is the initial `P`).
    pub lengths: Vec<usize>,
    /// Smoothness weight λ.
    pub lambda: f64,
    /// Group-norm weight η.
    pub eta: f64,
    /// Coverage bound during training (δ_train).
    pub delta: f64,
    /// Group norm.
    pub norm: GroupNorm,
    /// Squared terms (SPEC §3) or the paper's unsquared norms.
    pub loss: Loss,
    /// Initialization.
    pub init: Init,
    /// Seed of the initialization.
    pub seed: u64,
    /// Cap on alternating iterations.
    pub max_iterations: usize,
    /// Stop when the objective's relative decrease falls below this.
    pub tolerance: f64,
    /// Frames whose column norm is below `trim · (largest column norm)` are
    /// trimmed from either end; primitives left empty are removed.
    pub trim: f64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            lengths: vec![60],
            lambda: 1.0,
            eta: 0.05,
            delta: 1.0,
            norm: GroupNorm::L211,
            loss: Loss::Squared,
            init: Init::Sines,
            seed: 1,
            max_iterations: 50,
            tolerance: 1e-4,
            trim: 0.05,
        }
    }
}

/// What training did.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// Objective after every alternating iteration (scaled data), starting
    /// with the objective after the first activation step.
    pub objective: Vec<f64>,
    /// Lengths of the primitives kept.
    pub lengths: Vec<usize>,
    /// Primitives kept out of those started with.
    pub kept: usize,
    /// RMS the data was scaled by.
    pub scale: f64,
    /// Seconds.
    pub seconds: f64,
    /// With the paper's loss: the largest relative duality gap a W-step
    /// ended with (0 for the squared loss, whose W-steps run to their
    /// optimality test).
    pub wstep_gap: f64,
}

impl TrainReport {
    /// A JSON summary.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "objective": self.objective,
            "iterations": self.objective.len(),
            "primitives": self.kept,
            "lengths": self.lengths,
            "scale": self.scale,
            "seconds": self.seconds,
            "wstep_gap": self.wstep_gap,
        })
    }
}

/// Principal period of a signal (frames): the lag in `lo..hi` of the largest
/// autocorrelation of its mean-removed values.
pub fn principal_period(x: &[f64], lo: usize, hi: usize) -> usize {
    let n = x.len();
    let mean = x.iter().sum::<f64>() / n.max(1) as f64;
    let c = |lag: usize| {
        (0..n - lag)
            .map(|t| (x[t] - mean) * (x[t + lag] - mean))
            .sum::<f64>()
            / (n - lag) as f64
    };
    let hi = hi.min(n.saturating_sub(1) / 2 + 1).max(lo + 1);
    (lo..hi)
        .max_by(|&a, &b| c(a).total_cmp(&c(b)))
        .unwrap_or(lo)
}

/// The sequences scaled to unit RMS (over all of them), and the scale, so
/// that λ, η and thresholds mean the same for any data.
pub(crate) fn unit_rms(sequences: &[Vec<f64>]) -> Result<(f64, Vec<Vec<f64>>)> {
    let count: usize = sequences.iter().map(Vec::len).sum();
    let scale =
        (sequences.iter().flatten().map(|v| v * v).sum::<f64>() / count.max(1) as f64).sqrt();
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(Error::new("training data is all zero or not finite"));
    }
    let scaled = sequences
        .iter()
        .map(|s| s.iter().map(|v| v / scale).collect())
        .collect();
    Ok((scale, scaled))
}

/// Relative duality gap the W-step of the paper's loss is solved to.
pub const PAPER_GAP: f64 = 1e-4;

/// Most majorization rounds per W-step of the paper's loss (each a squared
/// W-step); the gap reached is reported.
pub const PAPER_ROUNDS: usize = 20;

/// Trains a dictionary on `sequences` (`L_i · D` values each); `progress`
/// is called after every iteration with (iteration, objective, primitives
/// alive).
pub fn train(
    sequences: &[Vec<f64>],
    channels: usize,
    options: &TrainOptions,
    mut progress: impl FnMut(usize, f64, usize),
) -> Result<(Dictionary, TrainReport)> {
    let start = std::time::Instant::now();
    if sequences.is_empty() || options.lengths.is_empty() || options.lengths.contains(&0) {
        return Err(Error::new(
            "training needs at least one sequence and primitive lengths ≥ 1",
        ));
    }
    let (scale, scaled) = unit_rms(sequences)?;
    let d = channels;
    let lengths = options.lengths.clone();
    let stride = lengths.iter().copied().max().unwrap_or(1) * d;
    let mut w = initial_weights(&scaled, d, &lengths, options);
    let mut acts: Vec<Vec<f64>> = scaled
        .iter()
        .map(|s| vec![0.0; lengths.iter().map(|q| s.len() / d + q - 1).sum()])
        .collect();
    let mut history = Vec::new();
    let mut previous = f64::INFINITY;
    let mut worst_gap = 0.0f64;
    for iteration in 0..options.max_iterations {
        // H-step: exact, per sequence; keep the old activations if the new
        // ones are not better (solver tolerance), so nothing ever increases.
        let dict = Dictionary {
            channels: d,
            lengths: lengths.clone(),
            weights: w.clone(),
            names: vec![None; lengths.len()],
            channel_names: None,
            delta: None,
            scale: None,
            preprocessing: None,
            training: None,
        };
        for (k, s) in scaled.iter().enumerate() {
            let enc = encode(&dict, s, None, options.delta)?;
            let old = data_objective(&dict, s, &acts[k]);
            if enc.certificate.objective <= old {
                acts[k] = enc.activations;
            }
        }
        // W-step.
        let seqs: Vec<Sequence> = scaled
            .iter()
            .zip(&acts)
            .map(|(f, a)| Sequence {
                frames: f,
                mask: None,
                activations: a,
            })
            .collect();
        let problem = WProblem {
            channels: d,
            lengths: &lengths,
            sequences: &seqs,
            lambda: options.lambda,
            lambda_per_primitive: None,
            eta: options.eta,
            norm: options.norm,
        };
        let f = match options.loss {
            Loss::Squared => {
                wstep::solve(&problem, &mut w, 1e-6, 2000);
                problem.objective(&w)
            }
            Loss::Paper => {
                let r = wstep::solve_paper(&problem, &mut w, PAPER_GAP, PAPER_ROUNDS);
                worst_gap = worst_gap.max(r.step);
                problem.paper_objective(&w)
            }
        };
        history.push(f);
        let alive = (0..lengths.len())
            .filter(|&p| {
                w[p * stride..p * stride + lengths[p] * d]
                    .iter()
                    .any(|&v| v != 0.0)
            })
            .count();
        progress(iteration + 1, f, alive);
        if previous.is_finite() && (previous - f) <= options.tolerance * previous.abs() {
            break;
        }
        previous = f;
    }
    // Select: trim low-energy ends, drop vanished primitives.
    let mut frames = Vec::new();
    let mut kept_lengths = Vec::new();
    for (p, &q) in lengths.iter().enumerate() {
        let cols: Vec<Vec<f64>> = (0..q)
            .map(|k| {
                w[p * stride + k * d..p * stride + (k + 1) * d]
                    .iter()
                    .map(|v| v * scale)
                    .collect()
            })
            .collect();
        let norms: Vec<f64> = cols
            .iter()
            .map(|c| c.iter().map(|v| v * v).sum::<f64>().sqrt())
            .collect();
        let top = norms.iter().copied().fold(0.0, f64::max);
        if top == 0.0 {
            continue;
        }
        let keep = |n: f64| n >= options.trim * top;
        let first = norms.iter().position(|&n| keep(n)).unwrap_or(0);
        let last = norms.iter().rposition(|&n| keep(n)).unwrap_or(q - 1);
        kept_lengths.push(last - first + 1);
        frames.push(cols[first..=last].to_vec());
    }
    let mut dict = Dictionary::from_frames(d, &frames);
    dict.delta = Some(crate::dictionary::DEFAULT_DELTA);
    dict.scale = Some(scale);
    let report = TrainReport {
        objective: history,
        kept: kept_lengths.len(),
        lengths: kept_lengths,
        scale,
        seconds: start.elapsed().as_secs_f64(),
        wstep_gap: worst_gap,
    };
    dict.training = Some(json!({
        "method": "ours",
        "lambda": options.lambda,
        "eta": options.eta,
        "delta_train": options.delta,
        "norm": format!("{:?}", options.norm),
        "loss": format!("{:?}", options.loss),
        "init": format!("{:?}", options.init),
        "seed": options.seed,
        "initial_lengths": options.lengths,
        "report": report.to_json(),
    }));
    Ok((dict, report))
}

fn data_objective(dict: &Dictionary, frames: &[f64], acts: &[f64]) -> f64 {
    let prims = dict.primitives();
    let mut yhat = vec![0.0; frames.len()];
    prims.reconstruct(acts, &mut yhat);
    stprim_core::model::masked_half_sq_error(frames, &yhat, None, dict.channels)
}

/// The initial primitives: sines away from the principal frequency, or
/// smoothed noise (`options.init`), seeded.
pub(crate) fn initial_weights(
    scaled: &[Vec<f64>],
    d: usize,
    lengths: &[usize],
    options: &TrainOptions,
) -> Vec<f64> {
    let stride = lengths.iter().copied().max().unwrap_or(1) * d;
    let mut w = vec![0.0; stride * lengths.len()];
    let mut rng = SplitMix::new(options.seed);
    // The data's principal period, from the first channel of the first
    // sequence.
    let first: Vec<f64> = scaled[0].chunks_exact(d).map(|f| f[0]).collect();
    let period = principal_period(&first, 8, first.len() / 2) as f64;
    for (p, &q) in lengths.iter().enumerate() {
        let principal = q as f64 / period; // cycles of the data per primitive
        for c in 0..d {
            match options.init {
                Init::Sines => {
                    for _ in 0..3 {
                        // A frequency (cycles per primitive) at least 30% away
                        // from the data's principal one.
                        let mut f;
                        loop {
                            f = rng.range(0.3, 3.0);
                            if (f - principal).abs() > 0.3 * principal.max(0.3) {
                                break;
                            }
                        }
                        let phase = rng.range(0.0, std::f64::consts::TAU);
                        let amp = rng.range(0.2, 0.6);
                        for k in 0..q {
                            let x = k as f64 / q as f64;
                            w[p * stride + k * d + c] +=
                                amp * (std::f64::consts::TAU * f * x + phase).sin();
                        }
                    }
                }
                Init::Random => {
                    let mut v = 0.0;
                    for k in 0..q {
                        v = 0.8 * v + 0.2 * rng.normal();
                        w[p * stride + k * d + c] = v;
                    }
                }
            }
        }
    }
    w
}
