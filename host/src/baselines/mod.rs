//! The paper's baselines as training methods and encoders (SPEC §7):
//! matching pursuit with and without the refractory period ([`crate::baselines::mp`])
//! and frame-wise sparse coding ([`crate::baselines::sc`]), trained and used through
//! the same commands as ours. A dictionary records its method and
//! parameters in its `training` object, and [`encode_with_method`] codes
//! with that method's own inference; the activations mean the same for all
//! (`ŷ_t = Σ strength · w_{p, t − onset}`; sparse-coding atoms are
//! primitives of length 1 whose strengths may be negative).

pub mod mp;
pub mod sc;

use crate::error::{Error, Result};
use crate::io::csv::Activation;
use crate::io::dictionary::Dictionary;
use crate::learn::train::{TrainOptions, TrainReport};
use crate::learn::wstep::{GroupNorm, WProblem};
use serde_json::json;

/// How a dictionary is trained and how it encodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// The paper's model (SPEC §2-4).
    Ours,
    /// Matching pursuit.
    Mp,
    /// Matching pursuit with the refractory period.
    MpRefractory,
    /// Sparse coding (Lee et al.).
    Sc,
}

impl Method {
    /// The name used on the command line and in dictionaries.
    pub fn name(self) -> &'static str {
        match self {
            Method::Ours => "ours",
            Method::Mp => "mp",
            Method::MpRefractory => "mp-refractory",
            Method::Sc => "sc",
        }
    }

    /// Parses a name.
    pub fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "ours" => Method::Ours,
            "mp" => Method::Mp,
            "mp-refractory" => Method::MpRefractory,
            "sc" => Method::Sc,
            other => {
                return Err(Error::new(format!(
                    "method {other:?}: expected ours, mp, mp-refractory or sc"
                )))
            }
        })
    }

    /// The method a dictionary records: a baseline's name, else ours (a
    /// dictionary of ours, of synthetic ground truth, or with no record is
    /// coded with the exact solver).
    pub fn of(dict: &Dictionary) -> Self {
        match dict
            .training
            .as_ref()
            .and_then(|t| t.get("method"))
            .and_then(|m| m.as_str())
        {
            Some("mp") => Method::Mp,
            Some("mp-refractory") => Method::MpRefractory,
            Some("sc") => Method::Sc,
            _ => Method::Ours,
        }
    }
}

impl Method {
    /// Trains a dictionary with this method: ours by
    /// [`crate::learn::train::train`], a baseline by [`train_baseline`].
    /// `progress` gets the iteration, the objective and the number of
    /// primitives (atoms, for sparse coding) alive.
    pub fn train(
        self,
        sequences: &[Vec<f64>],
        channels: usize,
        options: &TrainOptions,
        progress: impl FnMut(usize, f64, usize),
    ) -> Result<(Dictionary, TrainReport)> {
        match self {
            Method::Ours => crate::learn::train::train(sequences, channels, options, progress),
            baseline => train_baseline(sequences, channels, options, baseline, progress),
        }
    }

    /// Codes `frames` (`L · D`, the dictionary's channels) with this
    /// method's own inference: ours the exact solve at coverage bound
    /// `delta` (its objective), a baseline by [`encode_with_method`] (which
    /// ignores `delta`). Returns the nonzero activations and the objective.
    pub fn encode(
        self,
        dict: &Dictionary,
        frames: &[f64],
        mask: Option<&[bool]>,
        delta: f64,
    ) -> Result<(Vec<Activation>, f64)> {
        match self {
            Method::Ours => {
                let enc = crate::infer::encode::encode(dict, frames, mask, delta)?;
                Ok((enc.nonzero(dict), enc.certificate.objective))
            }
            baseline => encode_with_method(dict, frames, mask, baseline),
        }
    }
}

/// MP's threshold on the scalar product of the residual with a unit atom,
/// relative to the RMS of the (training) data: the paper's 0.1.
pub const MP_THRESHOLD: f64 = 0.1;
/// SC's sparsity weight β on unit-RMS data (the paper's 0.01).
pub const SC_BETA: f64 = 0.01;

fn param(dict: &Dictionary, key: &str, default: f64) -> f64 {
    dict.training
        .as_ref()
        .and_then(|t| t.get(key))
        .and_then(|v| v.as_f64())
        .unwrap_or(default)
}

/// Codes `frames` (`L · D`, the dictionary's channels) with a baseline's
/// own inference; returns the nonzero activations and `½ Σ m_t ||y_t − ŷ_t||²`.
pub fn encode_with_method(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    method: Method,
) -> Result<(Vec<Activation>, f64)> {
    let d = dict.channels;
    let l = frames.len() / d.max(1);
    let scale = dict.scale.unwrap_or(1.0);
    let prims = dict.primitives();
    let dense = match method {
        Method::Ours => return Err(Error::new("encode_with_method: ours is the exact solver")),
        Method::Mp | Method::MpRefractory => crate::baselines::mp::pursuit(
            &prims,
            frames,
            mask,
            param(dict, "threshold", MP_THRESHOLD) * scale,
            method == Method::MpRefractory,
            20 * (l + prims.max_length()),
        ),
        Method::Sc => {
            if dict.lengths.iter().any(|&q| q != 1) {
                return Err(Error::new(
                    "a sparse-coding dictionary has atoms of length 1",
                ));
            }
            let atoms: Vec<f64> = (0..dict.lengths.len())
                .flat_map(|p| prims.column(p, 0).to_vec())
                .collect();
            let beta = param(dict, "beta", SC_BETA) * scale * scale;
            let mut dense = vec![0.0; prims.activation_len(l)];
            let coder = crate::baselines::sc::SparseCoder::new(&atoms, d);
            // Each frame's search starts from the previous frame's codes.
            let mut previous = vec![0.0; atoms.len() / d.max(1)];
            for (t, y) in frames.chunks_exact(d).enumerate() {
                if mask.is_some_and(|m| !m[t]) {
                    continue;
                }
                previous = coder.code_from(y, beta, &previous);
                for (j, &x) in previous.iter().enumerate() {
                    dense[prims.activation_index(j, t as isize, l)] = x;
                }
            }
            dense
        }
    };
    let mut yhat = vec![0.0; frames.len()];
    prims.reconstruct(&dense, &mut yhat);
    let objective = stprim_core::model::masked_half_sq_error(frames, &yhat, mask, d);
    let mut acts = Vec::new();
    for p in 0..prims.count() {
        let q = prims.length(p) as isize;
        for s in 1 - q..l as isize {
            let a = dense[prims.activation_index(p, s, l)];
            if a != 0.0 {
                acts.push(Activation {
                    primitive: p,
                    onset: s,
                    strength: a,
                });
            }
        }
    }
    Ok((acts, objective))
}

/// Trains a baseline on `sequences` (`L_i · D` values each); `progress` is
/// called after every iteration with (iteration, objective, atoms used).
pub fn train_baseline(
    sequences: &[Vec<f64>],
    channels: usize,
    options: &TrainOptions,
    method: Method,
    mut progress: impl FnMut(usize, f64, usize),
) -> Result<(Dictionary, TrainReport)> {
    let start = std::time::Instant::now();
    let d = channels;
    if options.lengths.is_empty() {
        return Err(Error::new("training needs at least one primitive length"));
    }
    let (scale, scaled) = crate::learn::train::unit_rms(sequences)?;
    let mut history = Vec::new();
    let (frames, params) = match method {
        Method::Ours => return Err(Error::new("train_baseline: ours is `train::train`")),
        Method::Mp | Method::MpRefractory => {
            let (lengths, mut w) =
                crate::learn::train::initial_weights(&scaled, d, &options.lengths, options);
            let stride = lengths.iter().copied().max().unwrap_or(1) * d;
            for iteration in 0..options.max_iterations {
                let prims = stprim_core::model::Primitives::new(d, &lengths, &w, stride)
                    .map_err(|e| Error::new(format!("MP: {e}")))?;
                let acts: Vec<Vec<f64>> = scaled
                    .iter()
                    .map(|s| {
                        let l = s.len() / d;
                        crate::baselines::mp::pursuit(
                            &prims,
                            s,
                            None,
                            MP_THRESHOLD,
                            method == Method::MpRefractory,
                            20 * (l + prims.max_length()),
                        )
                    })
                    .collect();
                // W by least squares (normal equations).
                let pairs: Vec<(&[f64], &[f64])> = scaled
                    .iter()
                    .zip(&acts)
                    .map(|(f, a)| (f.as_slice(), a.as_slice()))
                    .collect();
                crate::baselines::mp::least_squares_w(&lengths, d, &pairs, &mut w);
                let seqs = crate::learn::wstep::unmasked(&scaled, &acts);
                let problem = WProblem {
                    channels: d,
                    lengths: &lengths,
                    sequences: &seqs,
                    lambda: 0.0,
                    lambda_per_primitive: None,
                    majorized: None,
                    eta: 0.0,
                    norm: GroupNorm::L211,
                };
                let f = problem.smooth(&w);
                history.push(f);
                progress(iteration + 1, f, lengths.len());
            }
            let frames: Vec<Vec<Vec<f64>>> = (0..lengths.len())
                .map(|p| {
                    (0..lengths[p])
                        .map(|q| {
                            w[p * stride + q * d..p * stride + (q + 1) * d]
                                .iter()
                                .map(|v| v * scale)
                                .collect()
                        })
                        .collect()
                })
                .collect();
            (frames, json!({"threshold": MP_THRESHOLD}))
        }
        Method::Sc => {
            let k: usize = options.lengths.iter().sum();
            // c: the largest ℓ2 norm of a (scaled) data frame.
            let c = scaled
                .iter()
                .flat_map(|s| s.chunks_exact(d))
                .map(|f| f.iter().map(|v| v * v).sum::<f64>().sqrt())
                .fold(0.0f64, f64::max);
            let mut rng = crate::synth::SplitMix::new(options.seed);
            let mut atoms: Vec<f64> = (0..k * d).map(|_| rng.normal()).collect();
            for a in atoms.chunks_exact_mut(d) {
                let n = a.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
                a.iter_mut().for_each(|v| *v *= c / n);
            }
            let all: Vec<f64> = scaled.iter().flatten().copied().collect();
            let mut multipliers = vec![0.0; k];
            let mut codes = vec![0.0; all.len() / d.max(1) * k];
            for iteration in 0..options.max_iterations {
                let coder = crate::baselines::sc::SparseCoder::new(&atoms, d);
                // Warm starts: a frame's codes under the previous atoms, or
                // in the first iteration the previous frame's.
                let mut previous = vec![0.0; k];
                for (y, x) in all.chunks_exact(d).zip(codes.chunks_exact_mut(k)) {
                    let start = if iteration == 0 {
                        &previous[..]
                    } else {
                        &x[..]
                    };
                    let new = coder.code_from(y, SC_BETA, start);
                    x.copy_from_slice(&new);
                    previous = new;
                }
                atoms = crate::baselines::sc::dictionary_dual_from(
                    &all,
                    d,
                    &codes,
                    k,
                    c,
                    &mut multipliers,
                )?;
                let mut f = SC_BETA * codes.iter().map(|v| v.abs()).sum::<f64>();
                for (y, x) in all.chunks_exact(d).zip(codes.chunks_exact(k)) {
                    for ch in 0..d {
                        let fit: f64 = (0..k).map(|j| atoms[j * d + ch] * x[j]).sum();
                        f += 0.5 * (y[ch] - fit).powi(2);
                    }
                }
                history.push(f);
                progress(iteration + 1, f, options.lengths.len());
            }
            let frames = atoms
                .chunks_exact(d)
                .map(|a| vec![a.iter().map(|v| v * scale).collect::<Vec<f64>>()])
                .collect();
            (frames, json!({"beta": SC_BETA, "c": c}))
        }
    };
    let mut dict = Dictionary::from_frames(d, &frames);
    dict.scale = Some(scale);
    let lengths: Vec<usize> = frames.iter().map(Vec::len).collect();
    let report = TrainReport {
        stop: crate::learn::train::Stop::Completed,
        alternations: history.len(),
        objective: history,
        kept: lengths.len(),
        selections: Vec::new(),
        left_out: 0,
        restarts: Vec::new(),
        lengths,
        scale,
        seconds: start.elapsed().as_secs_f64(),
        wstep_gap: 0.0,
    };
    let mut training = json!({
        "method": method.name(),
        "seed": options.seed,
        "initial_lengths": options.lengths,
        "report": report.to_json(),
    });
    if let (Some(t), Some(p)) = (training.as_object_mut(), params.as_object()) {
        for (k, v) in p {
            t.insert(k.clone(), v.clone());
        }
    }
    dict.training = Some(training);
    Ok((dict, report))
}
