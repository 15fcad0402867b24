//! Streaming a recorded sequence through the `stprim-core` streaming
//! encoder, frame by frame, exactly as a device would.
//!
//! The host instantiates the core types once with generous capacities
//! ([`HostDictionary`], [`HostEncoder`]); a device instantiates them with
//! its own.

use crate::error::{Error, Result};
use crate::io::csv::Activation;
use crate::io::dictionary::Dictionary;
use stprim_core::dictionary::Dictionary as Fixed;
use stprim_core::stream::{Counters, Event, FrameReport, Output, StreamConfig, StreamEncoder};

/// Channel capacity of the host's streaming encoder.
pub const MAX_CHANNELS: usize = 16;
/// Primitive capacity.
pub const MAX_PRIMITIVES: usize = 8;
/// Primitive length capacity.
pub const MAX_LENGTH: usize = 256;
/// Raw channel capacity (for stored projections).
pub const MAX_RAW: usize = 64;
/// Window capacity `N`.
pub const MAX_WINDOW: usize = 1024;

/// Free-set capacity `F` of the host's encoder: the smeared optima of
/// smooth primitives on real motion hold hundreds of nonzero live
/// activations at long windows.
pub const MAX_FREE: usize = 256;
/// Held-frame capacity `H` of the host's encoder.
pub const MAX_HELD: usize = 256;

/// The longest default window.
pub const DEFAULT_MAX_WINDOW: usize = MAX_WINDOW;

/// Default window, in lengths of the longest primitive: a longer latency is
/// what brings the stream closer to the batch optimum.
pub const DEFAULT_WINDOW_PRIMITIVES: usize = 8;

/// The fixed-capacity dictionary the host streams with.
pub type HostDictionary = Fixed<MAX_CHANNELS, MAX_PRIMITIVES, MAX_LENGTH, MAX_RAW>;
/// The host's streaming encoder.
pub type HostEncoder =
    StreamEncoder<MAX_CHANNELS, MAX_PRIMITIVES, MAX_LENGTH, MAX_WINDOW, MAX_FREE, MAX_HELD>;

/// Streaming settings; `None` takes the default.
#[derive(Debug, Clone, Default)]
pub struct StreamOptions {
    /// Window `N` (bounds the latency: `Λ + max Q ≤ N`) [default: [`DEFAULT_WINDOW_PRIMITIVES`] max Q,
    /// at most [`DEFAULT_MAX_WINDOW`]; at most [`MAX_WINDOW`]].
    pub window: Option<usize>,
    /// Latency `Λ` [default: window − max Q].
    pub latency: Option<usize>,
    /// Working-set iterations per frame at most.
    pub iterations: Option<usize>,
    /// Exact gradients renewed per frame in rotation.
    pub pricing: Option<usize>,
    /// Most free activations [default: the host's capacity, MAX_FREE].
    pub free_limit: Option<usize>,
    /// Certify every frame's optimum (see [`StreamConfig::certify`]).
    pub certify: bool,
    /// Event threshold (on an occurrence's total strength).
    pub threshold: Option<f32>,
    /// Least observed fraction of an event's support.
    pub min_observed: Option<f32>,
    /// Coverage bound δ [default: the dictionary's, else 1.3].
    pub delta: Option<f64>,
}

/// What streaming a sequence produced.
#[derive(Debug, Clone)]
pub struct StreamRun {
    /// Every nonzero final activation, in the order emitted.
    pub finals: Vec<Activation>,
    /// The events (occurrences at least as strong as the threshold), in the
    /// order emitted.
    pub events: Vec<Event>,
    /// One report per accepted frame.
    pub reports: Vec<FrameReport>,
    /// The encoder's counters at the end: frames accepted, rejected and
    /// missing; how the window solves ended.
    pub counters: Counters,
    /// The configuration used.
    pub config: StreamConfig,
    /// Window used.
    pub window: usize,
    /// Seconds spent in the encoder.
    pub seconds: f64,
}

/// Loads `dict` into the host's fixed-capacity dictionary (through the
/// device blob, so the weights are the device's `f32` ones).
pub fn fixed_dictionary(dict: &Dictionary) -> Result<Box<HostDictionary>> {
    let blob = dict.to_blob()?;
    let mut fixed = Box::new(HostDictionary::new());
    fixed.load(&blob).map_err(|e| {
        Error::new(format!(
            "the dictionary does not fit the host's streaming capacity \
             (D ≤ {MAX_CHANNELS}, P ≤ {MAX_PRIMITIVES}, Q ≤ {MAX_LENGTH}, M ≤ {MAX_RAW}): {e}"
        ))
    })?;
    Ok(fixed)
}

/// The configuration `options` ask for, checked against the window, and
/// the window (of a dictionary as the device holds it: its δ is the
/// blob's, the JSON's or the default).
pub fn config_for(
    fixed: &HostDictionary,
    options: &StreamOptions,
) -> Result<(StreamConfig, usize)> {
    let qmax = fixed.primitives().max_length().max(1);
    let window = options
        .window
        .unwrap_or((DEFAULT_WINDOW_PRIMITIVES * qmax).min(DEFAULT_MAX_WINDOW));
    if window > MAX_WINDOW {
        return Err(Error::new(format!(
            "--window {window}: at most {MAX_WINDOW}"
        )));
    }
    if window < qmax {
        return Err(Error::new(format!(
            "--window {window}: at least the longest primitive ({qmax} frames)"
        )));
    }
    let mut config = StreamConfig::for_dictionary(fixed, window);
    config.latency = options.latency.unwrap_or(window - qmax);
    if config.latency + qmax > window {
        return Err(Error::new(format!(
            "--latency {}: with primitives of {qmax} frames a window of {window} allows at most {}",
            config.latency,
            window - qmax
        )));
    }
    if let Some(n) = options.iterations {
        if n == 0 {
            return Err(Error::new("--iterations: at least 1".to_string()));
        }
        config.iterations = n;
    }
    if let Some(n) = options.free_limit {
        if n == 0 || n > MAX_FREE {
            return Err(Error::new(format!(
                "--free-limit {n}: between 1 and {MAX_FREE}"
            )));
        }
        config.free_limit = n;
        config.held_limit = (n / 2).max(1);
    } else {
        config.free_limit = MAX_FREE;
        config.held_limit = MAX_HELD;
    }
    config.free_limit = config.free_limit.min(MAX_FREE);
    config.held_limit = config.held_limit.min(MAX_HELD);
    if let Some(n) = options.pricing {
        config.pricing = n;
    }
    config.certify = options.certify;
    if let Some(t) = options.threshold {
        config.threshold = t;
    }
    if let Some(f) = options.min_observed {
        config.min_observed = f;
    }
    if let Some(delta) = options.delta {
        config.delta = delta as f32;
    }
    Ok((config, window))
}

/// Streams `frames` (`L · C` values, `C` = D, or M raw channels when the
/// dictionary stores a projection); a `false` in `mask` skips that frame
/// (the encoder then marks it missing). `on_output` sees each final
/// activation and each event as it is emitted.
pub fn stream_frames(
    dict: &Dictionary,
    frames: &[f64],
    channels: usize,
    mask: Option<&[bool]>,
    options: &StreamOptions,
    mut on_output: impl FnMut(&Output),
) -> Result<StreamRun> {
    let fixed = fixed_dictionary(dict)?;
    let (config, window) = config_for(&fixed, options)?;
    let mut encoder = new_encoder(&fixed, config)?;
    let raw = channels != dict.channels;
    let mut finals = Vec::new();
    let mut events = Vec::new();
    let mut reports = Vec::new();
    let mut emit = |o: Output| {
        on_output(&o);
        match o {
            Output::Activation(a) => finals.push(Activation {
                primitive: a.primitive,
                onset: a.onset as isize,
                strength: f64::from(a.strength),
            }),
            Output::Event(e) => events.push(e),
        }
    };
    let start = std::time::Instant::now();
    let mut buf = vec![0.0f32; channels];
    for (t, row) in frames.chunks_exact(channels).enumerate() {
        if mask.is_some_and(|m| !m[t]) {
            continue;
        }
        for (b, &v) in buf.iter_mut().zip(row) {
            *b = v as f32;
        }
        let index = t as i64;
        let result = if raw {
            encoder.push_raw(&fixed, index, &buf, &mut emit)
        } else {
            encoder.push(&fixed, index, &buf, &mut emit)
        };
        // A rejected frame is counted by the encoder and skipped, as a
        // device would.
        if let Ok(report) = result {
            reports.push(report);
        }
    }
    encoder.flush(&fixed, &mut emit);
    let seconds = start.elapsed().as_secs_f64();
    let counters = encoder.counters();
    Ok(StreamRun {
        finals,
        events,
        reports,
        counters,
        config,
        window,
        seconds,
    })
}

/// A host encoder on the heap: it is too large for a test thread's stack.
pub fn boxed_encoder(
    fixed: &HostDictionary,
    config: StreamConfig,
) -> std::result::Result<Box<HostEncoder>, stprim_core::stream::StreamError> {
    let mut encoder = Box::new(HostEncoder::idle());
    encoder.rebuild(fixed, config)?;
    Ok(encoder)
}

/// [`boxed_encoder`], its error worded for a user.
pub fn new_encoder(fixed: &HostDictionary, config: StreamConfig) -> Result<Box<HostEncoder>> {
    boxed_encoder(fixed, config).map_err(|e| Error::new(format!("cannot stream: {e}")))
}

/// Activations in the layout of `Primitives::activation_index` for a
/// sequence of `frames` frames, from a list of nonzero ones.
pub fn dense_activations(dict: &Dictionary, frames: usize, acts: &[Activation]) -> Vec<f64> {
    let prims = dict.primitives();
    let mut a = vec![0.0; prims.activation_len(frames)];
    for x in acts {
        if x.primitive < prims.count()
            && x.onset >= prims.first_onset(x.primitive)
            && x.onset < frames as isize
        {
            a[prims.activation_index(x.primitive, x.onset, frames)] = x.strength;
        }
    }
    a
}

/// The SPEC §2 objective `½ Σ_t ||y_t − ŷ_t||²` of activations given as a
/// list (as streamed), over `frames` in the dictionary's space, and their
/// largest constraint violation for coverage bound `delta`; frames with
/// `mask[t] == false` do not count.
pub fn evaluate_activations(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    acts: &[Activation],
    delta: f64,
) -> (f64, f64) {
    let l = frames.len() / dict.channels;
    let a = dense_activations(dict, l, acts);
    let prims = dict.primitives();
    let mut yhat = vec![0.0; frames.len()];
    prims.reconstruct(&a, &mut yhat);
    let objective = stprim_core::model::masked_half_sq_error(frames, &yhat, mask, dict.channels);
    let mut coverage = vec![0.0; l];
    let violation = stprim_core::solver::max_violation(&prims, &a, delta, &mut coverage);
    (objective, violation)
}
