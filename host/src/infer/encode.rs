//! Batch encoding (SPEC §2) of a whole sequence with the exact solver.

use crate::error::{Error, Result};
use crate::io::csv::{Activation, Frames};
use crate::io::dictionary::Dictionary;
use stprim_core::problem::Problem;
use stprim_core::solver::{solve, solve_near, Certificate, Outcome, Settings, Workspace};
use stprim_core::Real;

/// The most memory a batch solve's workspace may take by default, in bytes
/// (4 GiB): a small dictionary of many short primitives, or one very long
/// primitive, can ask for more than a machine has. `stprim --max-memory`
/// raises it.
pub const DEFAULT_MAX_WORKSPACE: u64 = 4 << 30;

static MAX_WORKSPACE: std::sync::atomic::AtomicU64 =
    std::sync::atomic::AtomicU64::new(DEFAULT_MAX_WORKSPACE);

/// Sets the most memory a batch solve's workspace may take, in bytes.
pub fn set_max_workspace(bytes: u64) {
    MAX_WORKSPACE.store(bytes, std::sync::atomic::Ordering::Relaxed);
}

/// The most memory a batch solve's workspace may take, in bytes.
pub fn max_workspace() -> u64 {
    MAX_WORKSPACE.load(std::sync::atomic::Ordering::Relaxed)
}

/// Bytes of `problem`'s workspace, and of its activations.
pub fn workspace_bytes<T: Real>(problem: &Problem<'_, T>) -> u64 {
    let len = problem.workspace_len();
    let reals = len.reals.saturating_add(problem.activation_len());
    (reals as u64)
        .saturating_mul(std::mem::size_of::<T>() as u64)
        .saturating_add((len.indices as u64).saturating_mul(std::mem::size_of::<usize>() as u64))
}

/// An error unless `problem`'s workspace fits [`max_workspace`]: checked
/// before anything is allocated.
pub fn check_workspace<T: Real>(problem: &Problem<'_, T>) -> Result<()> {
    let need = workspace_bytes(problem);
    let limit = max_workspace();
    if need <= limit {
        return Ok(());
    }
    let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
    Err(Error::new(format!(
        "cannot encode: the solver would need {:.0} MiB of memory for {} frames and {} primitives \
         ({} activations, the longest primitive {} frames), over the limit of {:.0} MiB \
         (`stprim --max-memory GIB …` raises it)",
        mib(need),
        problem.frame_count(),
        problem.primitives.count(),
        problem.activation_len(),
        problem.primitives.max_length(),
        mib(limit)
    )))
}

/// Calls the allocation-free solver with a workspace allocated for
/// `problem`: the host's way to use it. `activations` needs
/// `problem.activation_len()` entries.
pub fn solve_allocated<T: Real>(
    problem: &Problem<'_, T>,
    settings: &Settings<T>,
    activations: &mut [T],
) -> Certificate<T> {
    solve_allocated_with(problem, settings, activations, solve)
}

/// [`solve_allocated`] with a solver of `stprim_core::solver`'s signature
/// ([`solve`] or [`solve_near`]).
fn solve_allocated_with<T: Real>(
    problem: &Problem<'_, T>,
    settings: &Settings<T>,
    activations: &mut [T],
    solver: Solver<T>,
) -> Certificate<T> {
    let len = problem.workspace_len();
    let mut reals = vec![T::ZERO; len.reals];
    let mut indices = vec![0; len.indices];
    solver(
        problem,
        settings,
        activations,
        Workspace {
            reals: &mut reals,
            indices: &mut indices,
        },
    )
}

/// The signature of `stprim_core::solver::solve`.
type Solver<T> = fn(&Problem<'_, T>, &Settings<T>, &mut [T], Workspace<'_, T>) -> Certificate<T>;

/// Activations of a sequence and what the solver certifies about them.
#[derive(Debug, Clone)]
pub struct Encoding {
    /// `a_p(s)` in the layout of `Primitives::activation_index`.
    pub activations: Vec<f64>,
    /// The solver's certificate.
    pub certificate: Certificate<f64>,
    /// Frames encoded.
    pub frames: usize,
}

impl Encoding {
    /// The nonzero activations as `(primitive, onset, strength)`.
    pub fn nonzero(&self, dict: &Dictionary) -> Vec<Activation> {
        let prims = dict.primitives();
        let mut out = Vec::new();
        let mut k = 0;
        for p in 0..prims.count() {
            let first = prims.first_onset(p);
            for j in 0..prims.onsets(p, self.frames) {
                let a = self.activations[k];
                if a != 0.0 {
                    out.push(Activation {
                        primitive: p,
                        onset: first + j as isize,
                        strength: a,
                    });
                }
                k += 1;
            }
        }
        out
    }
}

/// Solves the activation problem for `frames` (`L · D` values) with the
/// default settings.
pub fn encode(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
) -> Result<Encoding> {
    encode_with(dict, frames, mask, delta, &Settings::default())
}

/// As [`encode`], with explicit solver settings.
pub fn encode_with(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
    settings: &Settings<f64>,
) -> Result<Encoding> {
    encode_from(dict, frames, mask, delta, settings, None)
}

/// As [`encode`], for a dictionary near one that encoded the same frames
/// as `previous` (training's next alternation): the solver starts from
/// that support when the layouts match (the same primitive lengths), and
/// certifies the same optimum.
pub fn encode_near(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
    previous: &[f64],
) -> Result<Encoding> {
    encode_from(
        dict,
        frames,
        mask,
        delta,
        &Settings::default(),
        Some(previous),
    )
}

fn encode_from(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
    settings: &Settings<f64>,
    previous: Option<&[f64]>,
) -> Result<Encoding> {
    let problem = Problem {
        primitives: dict.primitives(),
        frames,
        mask,
        delta,
    };
    problem
        .validate()
        .map_err(|e| Error::new(format!("cannot encode: {e}")))?;
    check_workspace(&problem)?;
    let n = problem.activation_len();
    let (mut activations, solver): (Vec<f64>, Solver<f64>) = match previous {
        Some(a) if a.len() == n => (a.to_vec(), solve_near),
        _ => match streamed_start(dict, frames, mask, delta) {
            Some(a) => (a, solve_near),
            None => (vec![0.0; n], solve),
        },
    };
    let certificate = solve_allocated_with(&problem, settings, &mut activations, solver);
    if let Outcome::BadInput(e) = certificate.outcome {
        return Err(Error::new(format!("cannot encode: {e}")));
    }
    Ok(Encoding {
        activations,
        certificate,
        frames: problem.frame_count(),
    })
}

/// The shortest sequence, in lengths of the longest primitive, that
/// [`streamed_start`] streams. The stream ends by solving its last window
/// (two lengths) to the end, so on a short sequence it does most of the
/// batch solve's work again, from a worse start: on five CMU walks of about
/// three lengths each (the demo dictionary) the streamed start took 0.63 s
/// against 0.39 s cold. On the reference instance it paid from 7.8 lengths
/// on (104 against 137 ms at 500 frames, 212 against 377 at 1 000, 445
/// against 668 at 2 000).
const STREAMED_START_LENGTHS: usize = 6;

/// A start for a cold solve: the final activations of the streaming
/// encoder run over the frames at a window of twice the longest primitive,
/// near the optimum on the recordings measured (within a few per cent of
/// its objective) and found at a fraction of the batch solve's cost, so the
/// batch solve's first round starts from about the optimum's support rather
/// than from the data's correlations. `None` for a sequence shorter than
/// [`STREAMED_START_LENGTHS`], a dictionary that does not fit the host's
/// streaming encoder, or a stream that fails: the solve then starts cold;
/// either way it certifies the same optimum.
fn streamed_start(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
) -> Option<Vec<f64>> {
    use crate::infer::stream::{dense_activations, stream_frames, StreamOptions, MAX_WINDOW};
    let d = dict.channels;
    let count = frames.len() / d.max(1);
    let qmax = dict.lengths.iter().copied().max()?;
    if count < STREAMED_START_LENGTHS * qmax {
        return None;
    }
    let options = StreamOptions {
        window: Some((2 * qmax).min(MAX_WINDOW)),
        delta: Some(delta),
        ..StreamOptions::default()
    };
    let run = stream_frames(dict, frames, d, mask, &options, |_| {}).ok()?;
    let a = dense_activations(dict, count, &run.finals);
    a.iter().any(|&v| v != 0.0).then_some(a)
}

/// `ŷ` of `frames` frames (in the dictionary's channels) from activations
/// given as a list: `ŷ_t = Σ strength · w_{p, t − onset}`.
pub fn reconstruction(dict: &Dictionary, frames: usize, acts: &[Activation]) -> Vec<f64> {
    let dense = crate::infer::stream::dense_activations(dict, frames, acts);
    let mut yhat = vec![0.0; frames * dict.channels];
    dict.primitives().reconstruct(&dense, &mut yhat);
    yhat
}

/// [`reconstruction`] in the channels of `frames`: back through the
/// dictionary's PCA when the frames are raw.
pub fn reconstruction_in(dict: &Dictionary, frames: &Frames, acts: &[Activation]) -> Vec<f64> {
    let yhat = reconstruction(dict, frames.len(), acts);
    match &dict.preprocessing {
        Some(pre) if frames.channels != dict.channels => pre.back_project(&yhat, dict.channels),
        _ => yhat,
    }
}

/// Groups each primitive's nonzero activations into occurrences (the
/// convex problem may smear one occurrence over neighbouring onsets): the
/// strongest activation not yet taken starts an occurrence and takes every
/// other of the same primitive within `radius` onsets of it, so that two
/// occurrences back to back stay two. An occurrence is reported at its
/// members' strength-weighted mean onset, rounded, with their total
/// strength. Sorted by primitive, then onset.
pub fn occurrences(acts: &[Activation], radius: isize) -> Vec<Activation> {
    let mut order: Vec<&Activation> = acts.iter().filter(|a| a.strength != 0.0).collect();
    order.sort_by(|a, b| b.strength.abs().total_cmp(&a.strength.abs()));
    // (centre, primitive, Σ strength, Σ |strength| · onset, Σ |strength|)
    let mut groups: Vec<(isize, usize, f64, f64, f64)> = Vec::new();
    for a in order {
        let w = a.strength.abs();
        match groups
            .iter_mut()
            .find(|g| g.1 == a.primitive && (g.0 - a.onset).abs() <= radius)
        {
            Some(g) => {
                g.2 += a.strength;
                g.3 += w * a.onset as f64;
                g.4 += w;
            }
            None => groups.push((a.onset, a.primitive, a.strength, w * a.onset as f64, w)),
        }
    }
    let mut out: Vec<Activation> = groups
        .into_iter()
        .map(|(_, primitive, strength, moment, mass)| Activation {
            primitive,
            onset: (moment / mass).round() as isize,
            strength,
        })
        .collect();
    out.sort_by_key(|a| (a.primitive, a.onset));
    out
}

/// The events of a batch solution, grouped exactly as a stream groups its
/// final activations (SPEC §8, [`stprim_core::stream::occurrence`]): per
/// primitive, the activations within a tenth of its length of each peak of
/// their mass; an event when an occurrence's total strength reaches
/// `threshold` and the strength-weighted share of its supports in observed
/// frames (of `frames`, `mask` false = missing) reaches `min_observed`. In
/// primitive, then onset order.
pub fn events(
    dict: &Dictionary,
    acts: &[Activation],
    frames: usize,
    mask: Option<&[bool]>,
    threshold: f32,
    min_observed: f32,
) -> Vec<stprim_core::stream::Event> {
    use stprim_core::stream::occurrence::{group, padding, OccurrenceConfig};
    let observed = |t: isize| t >= 0 && (t as usize) < frames && mask.is_none_or(|m| m[t as usize]);
    let mut out = Vec::new();
    for (p, &q) in dict.lengths.iter().enumerate() {
        let mut mine: Vec<&Activation> = acts.iter().filter(|a| a.primitive == p).collect();
        mine.sort_by_key(|a| a.onset);
        let config = OccurrenceConfig {
            primitive: p,
            length: q,
            threshold,
            min_observed,
        };
        // Every onset of the sequence, 1 − Q ..= frames − 1, and the
        // padding the grouping looks past its ends.
        let (first, last) = (1 - q as i64, frames as i64 - 1);
        let pad = padding(&config);
        let mut dense = vec![(0.0f32, 0.0f32); (last - first + 1) as usize + 2 * pad];
        for a in &mine {
            let seen = (a.onset..a.onset + q as isize)
                .filter(|&t| observed(t))
                .count();
            if let Some(slot) = dense.get_mut((a.onset as i64 - first) as usize + pad) {
                *slot = (a.strength as f32, seen as f32 / q as f32);
            }
        }
        group(&config, &dense, first, last, |e, is_event| {
            if is_event {
                out.push(e);
            }
        });
    }
    out
}

/// Matches events one to one (same primitive, onsets within a tenth of the
/// primitive's length, nearest first): `(matched, extra in found, missed in
/// truth)`.
pub fn match_events(
    truth: &[stprim_core::stream::Event],
    found: &[stprim_core::stream::Event],
    lengths: &[usize],
) -> (usize, usize, usize) {
    crate::synth::match_nearest(truth, found, |t, f| {
        let tolerance = lengths
            .get(f.primitive)
            .map_or(1.0, |&q| (q as f64 / 10.0).max(1.0));
        let d = (t.onset() - f.onset()).abs();
        (t.primitive == f.primitive && d <= tolerance).then_some(d)
    })
}
