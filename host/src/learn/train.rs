//! Training (SPEC §4): alternating minimization of the paper's objective
//! over the activations of every sequence (the exact solver of
//! `stprim-core`, δ_train) and the shared dictionary ([`crate::learn::wstep`]),
//! with selection of the number and lengths of the primitives.
//!
//! Each iteration is an exact H-step, a W-step, and two exact moves that
//! cannot raise the objective: columns the group norm zeroed at either end
//! of a primitive are dropped (a zero tail would still use up coverage), and
//! each primitive is scaled down with its activations scaled up as far as
//! the constraints allow. So the objective never increases from one
//! iteration to the next (after the warm-up, [`TrainOptions::warmup`],
//! when there is one).
//!
//! Selection, once alternation settles: the objective alone does not pick
//! the number of primitives, since a short primitive can always fit some of
//! what the others leave (the noise, their shrinkage) in the coverage they
//! leave free, and the ℓ₂,₁,₁ norm does not charge for splitting a primitive
//! in two. A primitive is therefore removed when doing without it — dropped,
//! merged back into the primitive it occurs with, or dropped with room for
//! the others to grow — costs at most [`TrainOptions::prune`] of the
//! objective after a few alternations, or when it is shorter than
//! [`TrainOptions::min_length`] of the longest; alternation then goes on.
//! Every removal is recorded ([`Selection`]), with its cost. Last, the ends
//! below `trim` of a primitive's largest column are trimmed.
//!
//! Alternation finds local minima: [`TrainOptions::restarts`] trains from
//! several seeds and keeps the lowest objective.
//!
//! Frames are expected preprocessed (PCA, for instance); training scales them
//! to unit RMS internally, so that λ and η mean the same for any data, and
//! undoes the scaling on the weights it returns.

use super::lengths::principal_period;
use super::state::State;
use crate::error::{Error, Result};
use crate::io::dictionary::Dictionary;
use crate::learn::wstep::{GroupNorm, Loss};
use crate::synth::SplitMix;
use serde_json::json;

/// How primitives start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Init {
    /// Sums of three sinusoids whose frequencies avoid the data's principal
    /// one (the paper's initialization).
    Sines,
    /// Smoothed Gaussian noise.
    Random,
    /// Segments of the data that recur: for each primitive, a window of
    /// its length that explains its best matches elsewhere, averaged with
    /// them and cut to what they have in common (see
    /// [`super::segments::recurring`]); sines where none is left.
    Segments,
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
    /// Iterations at the start over which the group-norm weight rises in
    /// equal steps from `η / (warmup + 1)` to η, and the coverage bound
    /// falls in equal steps from near `P · δ` to δ, reached at the
    /// warm-up's last iteration (a continuation: the objective trained is
    /// the same). At the full η and δ from the first iteration, primitives
    /// started longer than any motion compete for each frame's coverage,
    /// and the group norm zeroes those left without activations before
    /// they had a chance to find a motion (on issue 16's generator, 6 of 6
    /// started primitives down to 2 after one iteration). `0` (the
    /// default) starts at the full η and δ, as the paper does.
    pub warmup: usize,
    /// Cap on alternating iterations.
    pub max_iterations: usize,
    /// Cap on alternations in all, selection's trial alternations included
    /// (`None`: only `max_iterations` bounds training).
    pub max_alternations: Option<usize>,
    /// Stop when the objective's relative decrease falls below this.
    pub tolerance: f64,
    /// Frames whose column norm is below `trim · (largest column norm)` are
    /// trimmed from either end; primitives left empty are removed.
    pub trim: f64,
    /// Selection also removes every primitive shorter than this fraction of
    /// the longest, whatever it costs: a primitive of a few frames patches
    /// what the others miss, frame by frame, rather than describing a
    /// motion (0 keeps them).
    pub min_length: f64,
    /// Selection also removes every primitive whose second strongest
    /// occurrence (its activations within a tenth of its length of one
    /// onset, summed) stays below this, whatever it costs: a primitive used
    /// only at small strengths spread over many onsets fits noise in the
    /// coverage the others leave, rather than describing a motion that
    /// recurs (0 keeps them; the paper's experiments run without this
    /// rule).
    pub min_strength: f64,
    /// Training runs from this many seeds and keeps the lowest objective
    /// (alternation finds local minima).
    pub restarts: usize,
    /// Start from these primitives (in the data's units) instead of
    /// `lengths` and `init`: to continue training, or to compare with a
    /// known solution.
    pub start: Option<Dictionary>,
    /// Selection of the number of primitives: once alternation settles, the
    /// primitive whose removal costs least is removed (and alternation goes
    /// on) if the objective after a few alternating iterations without it
    /// is at most `1 + prune` times the objective with it. `0` removes only
    /// on a decrease; a negative value never removes (the group norm and
    /// the trimming still can).
    pub prune: f64,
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
            warmup: DEFAULT_WARMUP,
            max_iterations: 50,
            max_alternations: None,
            tolerance: 1e-4,
            trim: 0.05,
            prune: DEFAULT_PRUNE,
            restarts: 1,
            min_length: DEFAULT_MIN_LENGTH,
            min_strength: 0.0,
            start: None,
        }
    }
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The objective's relative decrease fell below
    /// [`TrainOptions::tolerance`] and selection, run to the end of every
    /// trial, changed nothing more.
    Converged,
    /// [`TrainOptions::max_iterations`] iterations ran first.
    IterationCap,
    /// [`TrainOptions::max_alternations`] alternations (selection's trials
    /// included) ran first, also when they cut short a selection trial of
    /// the iteration in which the objective settled.
    AlternationBudget,
    /// A baseline's fixed number of iterations ran.
    Completed,
}

impl Stop {
    /// As the summary and `--json` say it.
    pub fn name(self) -> &'static str {
        match self {
            Stop::Converged => "converged",
            Stop::IterationCap => "iteration cap",
            Stop::AlternationBudget => "alternation budget",
            Stop::Completed => "completed",
        }
    }
}

/// What training did.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// Why it stopped.
    pub stop: Stop,
    /// Alternations run in all: the iterations and selection's trials.
    pub alternations: usize,
    /// Objective after every alternating iteration (scaled data), starting
    /// with the objective after the first activation step.
    pub objective: Vec<f64>,
    /// Lengths of the primitives kept.
    pub lengths: Vec<usize>,
    /// Primitives kept out of those started with.
    pub kept: usize,
    /// Final objective of every restart (empty without restarts).
    pub restarts: Vec<f64>,
    /// Primitives removed by selection ([`TrainOptions::prune`]), in order;
    /// the others that vanished were zeroed by the group norm or
    /// [`TrainReport::left_out`].
    pub selections: Vec<Selection>,
    /// Primitives alive at the end but left out of the dictionary: too
    /// short ([`TrainOptions::min_length`]) or diffuse
    /// ([`TrainOptions::min_strength`]), which selection would have removed
    /// had the budget let it try.
    pub left_out: usize,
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
            "stop": self.stop.name(),
            "converged": self.stop == Stop::Converged,
            "alternations": self.alternations,
            "objective": self.objective,
            "iterations": self.objective.len(),
            "primitives": self.kept,
            "selections": self
                .selections
                .iter()
                .map(|s| {
                    json!({
                        "iteration": s.iteration,
                        "before": s.before,
                        "after": s.after,
                        "short": s.short,
                    })
                })
                .collect::<Vec<_>>(),
            "lengths": self.lengths,
            "left_out": self.left_out,
            "scale": self.scale,
            "seconds": self.seconds,
            "wstep_gap": self.wstep_gap,
            "restarts": self.restarts,
        })
    }
}

/// One removal by selection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Selection {
    /// Index in [`TrainReport::objective`] of the first objective without
    /// the primitive.
    pub iteration: usize,
    /// Objective with it.
    pub before: f64,
    /// Objective without it, after the trial's alternations.
    pub after: f64,
    /// Removed for being short ([`TrainOptions::min_length`]) or diffuse
    /// ([`TrainOptions::min_strength`]), whatever the cost; otherwise
    /// `after ≤ (1 + prune) · before`.
    pub short: bool,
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

/// Default of [`TrainOptions::prune`]: a primitive must lower the
/// objective by more than 5% to be kept. Removing a primitive that carries
/// real structure costs far more (on synthetic ground truth, the objective
/// doubles or more; a piece that only fits noise in the coverage other
/// primitives leave free saves well under 1%).
pub const DEFAULT_PRUNE: f64 = 0.05;

/// Default of [`TrainOptions::warmup`] (the `stprim train` command's too).
pub const DEFAULT_WARMUP: usize = 0;

/// Default of [`TrainOptions::min_length`].
pub const DEFAULT_MIN_LENGTH: f64 = 0.25;

/// Alternating iterations a pruning trial gets before its objective is
/// compared.
const PRUNE_ALTERNATIONS: usize = 8;

/// A merge trial not acceptable after [`PRUNE_ALTERNATIONS`] goes on, up
/// to this many times as long, while an alternation still lowers its
/// objective by [`PRUNE_PROGRESS`] or more (relative) and, at its last
/// decrease, the alternations left could still bring it to the acceptance
/// bound: a merged primitive starts without activations and on synthetic
/// ground truth needed 16 alternations to beat the split it replaced. A
/// drop is not extended: dropping a real primitive keeps falling slowly but
/// never gets there, and extending those made the reproduction a third
/// slower.
const PRUNE_EXTENSION: usize = 3;

/// See [`PRUNE_EXTENSION`].
const PRUNE_PROGRESS: f64 = 1e-3;

/// Relative duality gap the W-step of the paper's loss is solved to.
pub const PAPER_GAP: f64 = 1e-4;

/// Most majorization rounds per W-step of the paper's loss (each a squared
/// W-step); the gap reached is reported.
pub const PAPER_ROUNDS: usize = 20;

/// Trains a dictionary on `sequences` (`L_i · D` values each); `progress`
/// is called after every iteration with (iteration, objective, primitives
/// alive).
///
/// With [`TrainOptions::restarts`] > 1, training runs from that many seeds
/// (`seed`, `seed + 1`, ...; in parallel, one thread a core) and the run of
/// the lowest final objective is returned; `progress` follows the runs made
/// on the calling thread.
pub fn train(
    sequences: &[Vec<f64>],
    channels: usize,
    options: &TrainOptions,
    mut progress: impl FnMut(usize, f64, usize),
) -> Result<(Dictionary, TrainReport)> {
    let runs = if options.start.is_some() {
        1
    } else {
        options.restarts.max(1)
    };
    if runs == 1 {
        return train_once(sequences, channels, options, progress);
    }
    let start = std::time::Instant::now();
    let with_seed = |k: usize| TrainOptions {
        seed: options.seed.wrapping_add(k as u64),
        restarts: 1,
        ..options.clone()
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(runs);
    let next = std::sync::atomic::AtomicUsize::new(1);
    let take = || next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut results: Vec<(usize, Result<(Dictionary, TrainReport)>)> = Vec::new();
    std::thread::scope(|scope| {
        let workers: Vec<_> = (1..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let k = take();
                        if k >= runs {
                            break mine;
                        }
                        mine.push((
                            k,
                            train_once(sequences, channels, &with_seed(k), |_, _, _| {}),
                        ));
                    }
                })
            })
            .collect();
        let mut k = 0;
        while k < runs {
            results.push((
                k,
                train_once(sequences, channels, &with_seed(k), &mut progress),
            ));
            k = take();
        }
        for w in workers {
            results.extend(w.join().unwrap_or_default());
        }
    });
    results.sort_by_key(|r| r.0);
    let finals: Vec<f64> = results
        .iter()
        .map(|(_, r)| {
            r.as_ref()
                .ok()
                .and_then(|(_, rep)| rep.objective.last().copied())
                .unwrap_or(f64::INFINITY)
        })
        .collect();
    let best = (0..runs)
        .min_by(|&a, &b| finals[a].total_cmp(&finals[b]))
        .unwrap_or(0);
    let (_, chosen) = results.swap_remove(best);
    let (mut dict, mut report) = chosen?;
    report.restarts = finals;
    report.seconds = start.elapsed().as_secs_f64();
    if let Some(t) = dict.training.as_mut() {
        t["restarts"] = json!(report.restarts);
        t["report"] = report.to_json();
    }
    Ok((dict, report))
}

fn train_once(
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
    let (lengths, w) = match &options.start {
        Some(dict) if dict.channels == d && !dict.lengths.is_empty() => {
            let unscale = 1.0 / scale;
            (
                dict.lengths.clone(),
                dict.weights.iter().map(|v| v * unscale).collect(),
            )
        }
        Some(dict) => {
            let message = format!(
                "the starting dictionary has {} channels; the data has {d}",
                dict.channels
            );
            return Err(Error::new(message));
        }
        None => initial_weights(&scaled, d, &options.lengths, options),
    };
    let mut state = State {
        w,
        acts: scaled
            .iter()
            .map(|s| vec![0.0; lengths.iter().map(|q| s.len() / d + q - 1).sum()])
            .collect(),
        lengths,
    };
    let mut history = Vec::new();
    let mut selections = Vec::new();
    let mut previous = f64::INFINITY;
    let mut worst_gap = 0.0f64;
    let mut alternations = 0usize;
    // One more alternation if the budget allows it (counted), else false.
    let budget = options.max_alternations;
    let turn = |alternations: &mut usize| {
        let allowed = budget.is_none_or(|m| *alternations < m);
        *alternations += usize::from(allowed);
        allowed
    };
    let mut stop = Stop::IterationCap;
    for iteration in 0..options.max_iterations {
        if !turn(&mut alternations) {
            stop = Stop::AlternationBudget;
            break;
        }
        // The warm-up's objectives are at a smaller η: neither comparable
        // with the next nor a sign of convergence.
        let warming = iteration < options.warmup;
        let warm;
        let step = if warming {
            // η rises to its value at the first iteration after the
            // warm-up; δ falls from P·δ to δ at the warm-up's last, whose
            // activations are then feasible for the iterations after it.
            let rise = (iteration + 1) as f64 / (options.warmup + 1) as f64;
            let fall = 1.0 - (iteration + 1) as f64 / options.warmup as f64;
            let others = state.lengths.len().saturating_sub(1) as f64;
            warm = TrainOptions {
                eta: options.eta * rise,
                delta: options.delta * (1.0 + others * fall),
                ..options.clone()
            };
            &warm
        } else {
            options
        };
        let mut f = state.alternate(&scaled, d, step, &mut worst_gap)?;
        state.drop_zero_ends(d, &scaled);
        state.rescale(d, &scaled, step.delta);
        let converged = !warming
            && previous.is_finite()
            && (previous - f) <= options.tolerance * previous.abs();
        // Selection, once the alternation has settled and while the
        // cheapest removal costs at most `prune` of the objective (after
        // the others had room and time to take over what it covered): a
        // duplicate, a short piece that fits noise in the coverage left
        // free, or one half of a split primitive.
        let mut removed = false;
        // A trial the alternation budget cut short: the selection did not
        // finish, so training did not converge (it ran out of budget).
        let mut starved = false;
        if options.prune >= 0.0 && (converged || iteration + 1 == options.max_iterations) {
            while state.lengths.len() > 1 {
                let mut best: Option<(f64, State, bool)> = None;
                let longest = state.lengths.iter().copied().max().unwrap_or(0);
                for p in 0..state.lengths.len() {
                    // Three ways to do without p: drop it and keep the
                    // others as they are (a short primitive patching
                    // others); merge it back into the primitive it occurs
                    // with (a piece of a split primitive); or drop it and
                    // give the others room to take over what it covered
                    // (its length, or a quarter of the longest, at either
                    // end).
                    let pad = state.lengths[p].max(longest.div_ceil(4));
                    // (trial, whether it is a merge)
                    let mut trials = vec![(state.without(p, &scaled, d), false)];
                    trials.push(match state.partner(p, &scaled, d) {
                        Some((other, placed)) => {
                            (state.merged(p, other, &placed, &scaled, d), true)
                        }
                        None => (state.without(p, &scaled, d).padded(d, &scaled, pad), false),
                    });
                    // Too short to be a motion primitive (a patch that
                    // fits what the others miss frame by frame), or not
                    // worth its cost.
                    let short = (state.lengths[p] as f64) < options.min_length * longest as f64
                        || state.second_occurrence(p, d, &scaled) < options.min_strength;
                    let acceptable = |g: f64| short || g <= f * (1.0 + options.prune);
                    for (mut trial, merge) in trials {
                        // A merge starts without activations and can take
                        // a few times longer to settle than a drop: while
                        // still falling it goes on until it is acceptable,
                        // stalls or can no longer get there.
                        let mut g = f64::INFINITY;
                        let budget = if merge {
                            PRUNE_ALTERNATIONS * PRUNE_EXTENSION
                        } else {
                            PRUNE_ALTERNATIONS
                        };
                        for k in 0..budget {
                            if !turn(&mut alternations) {
                                // Unfinished: not acceptable.
                                g = f64::INFINITY;
                                starved = true;
                                break;
                            }
                            let before = g;
                            g = trial.alternate(&scaled, d, options, &mut worst_gap)?;
                            trial.drop_zero_ends(d, &scaled);
                            let decrease = before - g;
                            let stalled = decrease < PRUNE_PROGRESS * g;
                            let out_of_reach = decrease * ((budget - k - 1) as f64)
                                < g - f * (1.0 + options.prune);
                            if k + 1 >= PRUNE_ALTERNATIONS
                                && (acceptable(g) || stalled || out_of_reach)
                            {
                                break;
                            }
                        }
                        let acceptable = acceptable(g);
                        if acceptable && g < best.as_ref().map_or(f64::INFINITY, |b| b.0) {
                            best = Some((g, trial, short));
                        }
                    }
                }
                match best {
                    Some((g, trial, short)) => {
                        selections.push(Selection {
                            iteration: history.len(),
                            before: f,
                            after: g,
                            short,
                        });
                        state = trial;
                        f = g;
                        removed = true;
                    }
                    _ => break,
                }
            }
            // Growth: the zero ends dropped along the way cannot come back
            // by themselves, so every primitive gets a tenth of the longest
            // length back at either end, kept if the objective falls.
            if !removed {
                let longest = state.lengths.iter().copied().max().unwrap_or(0);
                let mut trial = state.padded(d, &scaled, longest.div_ceil(10).max(2));
                let mut g = f64::INFINITY;
                for _ in 0..PRUNE_ALTERNATIONS {
                    if !turn(&mut alternations) {
                        g = f64::INFINITY;
                        starved = true;
                        break;
                    }
                    g = trial.alternate(&scaled, d, options, &mut worst_gap)?;
                    trial.drop_zero_ends(d, &scaled);
                }
                if g < f {
                    state = trial;
                    f = g;
                    removed = true;
                }
            }
        }
        history.push(f);
        progress(iteration + 1, f, state.lengths.len());
        if state.lengths.is_empty() {
            return Err(Error::new(format!(
                "every primitive vanished after {} iteration(s): η = {} is too large for this data",
                iteration + 1,
                options.eta
            )));
        }
        if converged && !removed {
            stop = if starved {
                Stop::AlternationBudget
            } else {
                Stop::Converged
            };
            break;
        }
        previous = if removed || warming { f64::INFINITY } else { f };
    }
    // What selection would remove whatever it costs (too short, or
    // diffuse) but had no budget left to: left out of the dictionary.
    let diffuse: Vec<bool> = (0..state.lengths.len())
        .map(|p| state.second_occurrence(p, d, &scaled) < options.min_strength)
        .collect();
    let State { lengths, w, .. } = state;
    let stride = lengths.iter().copied().max().unwrap_or(1) * d;
    // Select: trim low-energy ends, drop vanished primitives.
    let mut trimmed: Vec<(usize, Vec<Vec<f64>>)> = Vec::new();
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
        trimmed.push((p, cols[first..=last].to_vec()));
    }
    let longest = trimmed.iter().map(|(_, c)| c.len()).max().unwrap_or(0);
    let junk = |(p, c): &(usize, Vec<Vec<f64>>)| {
        (c.len() as f64) < options.min_length * longest as f64 || diffuse[*p]
    };
    let alive = trimmed.len();
    if trimmed.iter().any(|t| !junk(t)) {
        trimmed.retain(|t| !junk(t));
    }
    let left_out = alive - trimmed.len();
    let kept_lengths: Vec<usize> = trimmed.iter().map(|(_, c)| c.len()).collect();
    let frames: Vec<Vec<Vec<f64>>> = trimmed.into_iter().map(|(_, c)| c).collect();
    let mut dict = Dictionary::from_frames(d, &frames);
    dict.delta = Some(crate::io::dictionary::DEFAULT_DELTA);
    dict.scale = Some(scale);
    let report = TrainReport {
        stop,
        alternations,
        objective: history,
        kept: kept_lengths.len(),
        lengths: kept_lengths,
        selections,
        left_out,
        restarts: Vec::new(),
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
    // Only when there is one: the dictionaries and results trained without
    // keep the keys they were committed with.
    if options.warmup > 0 {
        if let Some(t) = dict.training.as_mut() {
            t["warmup"] = json!(options.warmup);
        }
    }
    Ok((dict, report))
}

/// The data term ½ Σ_t ||y_t − ŷ_t||² of activations `acts` on `frames`.
pub fn data_objective(dict: &Dictionary, frames: &[f64], acts: &[f64]) -> f64 {
    let prims = dict.primitives();
    let mut yhat = vec![0.0; frames.len()];
    prims.reconstruct(acts, &mut yhat);
    stprim_core::model::masked_half_sq_error(frames, &yhat, None, dict.channels)
}

/// The initial primitives and their lengths: sines away from the principal
/// frequency, smoothed noise, or recurring segments of the data
/// (`options.init`; a segment may be shorter than its length in `lengths`,
/// where the motif is), seeded.
pub(crate) fn initial_weights(
    scaled: &[Vec<f64>],
    d: usize,
    lengths: &[usize],
    options: &TrainOptions,
) -> (Vec<usize>, Vec<f64>) {
    let segments = match options.init {
        Init::Segments => super::segments::recurring(scaled, d, lengths),
        _ => vec![None; lengths.len()],
    };
    let lengths: Vec<usize> = lengths
        .iter()
        .zip(&segments)
        .map(|(&q, s)| s.as_ref().map_or(q, |s| s.len() / d))
        .collect();
    let stride = lengths.iter().copied().max().unwrap_or(1) * d;
    let mut w = vec![0.0; stride * lengths.len()];
    let mut rng = SplitMix::new(options.seed);
    // The data's principal period, from the first channel of the first
    // sequence.
    let first: Vec<f64> = scaled[0].chunks_exact(d).map(|f| f[0]).collect();
    let period = principal_period(&first, 8, first.len() / 2) as f64;
    for (p, &q) in lengths.iter().enumerate() {
        if let Some(segment) = &segments[p] {
            w[p * stride..p * stride + q * d].copy_from_slice(segment);
            continue;
        }
        let principal = q as f64 / period; // cycles of the data per primitive
        for c in 0..d {
            match options.init {
                Init::Sines | Init::Segments => {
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
    (lengths, w)
}
