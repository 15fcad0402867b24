//! The streaming encoder (SPEC §8): frames arrive one at a time, activations
//! come out at a fixed latency, with fixed memory and bounded work per frame.
//!
//! - `ring` (private): the ring buffers of residuals, coverage and
//!   activations, by frame or onset modulo `N`.
//! - `solver` (private): the working-set method that brings each frame to
//!   its receding-horizon optimum.
//! - [`occurrence`]: final activations grouped into occurrences, the
//!   events a user acts on.
//! - this module: the encoder's API ([`StreamEncoder`]), its configuration
//!   and what it reports.
//!
//! # What a frame does
//!
//! For the current frame `t` and latency `Λ`, the *live* activations are
//! `a_p(s)` for onsets `t − Λ ≤ s ≤ t`; older ones are final.
//!
//! 1. The activations with onset `t − Λ − 1` become final and are emitted
//!    (the nonzero ones), and go to the occurrence grouper.
//! 2. New activations `a_p(t) = 0` enter.
//! 3. The frame's residual is formed and its data term enters the gradient
//!    of every live activation covering it (`P·Q·D` multiply-adds: the
//!    floor of any exact encoder) and the free set's Hessian.
//! 4. Up to [`StreamConfig::iterations`] iterations of the working-set
//!    method (see the `solver` module's documentation) bring the live
//!    activations to the optimum of the frames seen so far, the final ones
//!    fixed and the coverage of the frames to come kept feasible.
//!
//! Every step is an exact line minimum that stays feasible, so the
//! objective of the frames seen so far never increases during a frame.
//! [`StreamEncoder::flush`] ends a stream: no frame comes after the last,
//! so the coverage of later frames no longer binds; the live activations go
//! to that optimum and are emitted.
//!
//! # Memory and work
//!
//! Capacities are const generics: `D` channels, `P` primitives of up to `Q`
//! frames, a window of `N` frames (a power of two, `N ≥ Λ + max Q_p`), a
//! free set of `F` activations, `H` held frames. The encoder holds about
//! `N·(D + 3P + 3)` scalars of rings, `F²` of working set (the free set's
//! Hessian and its factor) and `H²` for the held frames; nothing
//! allocates. A frame costs the `P·Q·D` of step 3 plus, per iteration,
//! about `n³/6 + 4n²` for a free set of `n` and its moves' coverage (one
//! pass over the free set's span, by a difference array), and
//! pricing: a test for each of the `P·(Λ+1)` live activations, and `Q·D`
//! for each exact gradient (the rotation's `P·(Λ+1) / 8`, and at most
//! `4 × iterations` candidates a frame), with the residual updates they
//! wait for.
//!
//! # Bad input
//!
//! A frame of the wrong length, with a NaN or infinity, with values so
//! large that their squares overflow `f32`, or with an index not after the
//! previous one is rejected and counted, and leaves the state untouched. A
//! gap in the indices marks the skipped frames missing (they leave the
//! data term, as a mask does in the batch problem). Nothing here allocates
//! or panics.

mod config;
pub mod occurrence;
mod report;
mod ring;
mod solver;

use crate::dictionary::Dictionary;
use crate::model::dot;
use ring::{slot, Rings};
use solver::{Horizon, Outcome, Solver, WorkingSet};

pub use config::{
    value_limit, StreamConfig, StreamError, DEFAULT_ITERATIONS, DEFAULT_ROTATION, FLUSH_ITERATIONS,
    MAX_VALUE, REFRESH_FRAMES,
};
pub use occurrence::{Event, OccurrenceConfig};
pub use report::{Counters, FinalActivation, FrameReport, Output};
pub use solver::{SolverCounters, CERTIFIED_OPTIMALITY, COVERAGE_MARGIN, OPTIMALITY};

/// The encoder: capacity `D` channels, `P` primitives of up to `Q`
/// frames, a window of `N` frames, a free set of `F` activations.
///
/// # Examples
/// ```
/// use stprim_core::blob::Contents;
/// use stprim_core::dictionary::Dictionary;
/// use stprim_core::model::Primitives;
/// use stprim_core::stream::{Output, StreamConfig, StreamEncoder};
/// // One primitive of 3 frames over 1 channel; the stream contains it twice.
/// let w = [1.0f32, 2.0, 1.0];
/// let prims = Primitives::new(1, &[3], &w, 3).unwrap();
/// let mut blob = [0u8; 64];
/// let contents = Contents { primitives: &prims, preprocessing: None, delta: 1.0, scale: 1.0 };
/// let n = contents.write(&mut blob).unwrap();
/// let mut dict = Dictionary::<1, 1, 4, 0>::new();
/// dict.load(&blob[..n]).unwrap();
/// let mut enc = StreamEncoder::<1, 1, 4, 8>::new(&dict, StreamConfig::for_dictionary(&dict, 8)).unwrap();
/// let mut events = Vec::new();
/// let mut keep = |o: Output| if let Output::Event(e) = o { events.push(e.onset().round()) };
/// for (t, y) in [0.0f32, 1.0, 2.0, 1.0, 0.0, 1.0, 2.0, 1.0, 0.0].iter().enumerate() {
///     enc.push(&dict, t as i64, &[*y], &mut keep).unwrap();
/// }
/// enc.flush(&dict, &mut keep);
/// assert_eq!(events, [1.0, 5.0]);
/// ```
#[derive(Debug, Clone)]
pub struct StreamEncoder<
    const D: usize,
    const P: usize,
    const Q: usize,
    const N: usize,
    const F: usize = 32,
    const H: usize = 16,
> {
    config: StreamConfig,
    crc: u32,
    // Bound to a dictionary by `rebuild`.
    bound: bool,
    // The largest frame value taken (see `value_limit`).
    value_limit: f32,
    norms: [f32; P],
    energies: [[f32; Q]; P],
    rings: Rings<D, P, N>,
    set: WorkingSet<F, H>,
    scratch: [f32; N],
    grouper: occurrence::Grouper<P, Q>,
    // Where the rotation of exact gradients goes on.
    cursor: usize,
    started: bool,
    first: i64,
    now: i64,
    counters: Counters,
}

// The encoder's shape (channels, primitives, length, window, free set,
// held frames): Rust repeats const parameters on every impl block.
impl<
        const D: usize,
        const P: usize,
        const Q: usize,
        const N: usize,
        const F: usize,
        const H: usize,
    > StreamEncoder<D, P, Q, N, F, H>
{
    /// A fresh encoder for `dict`; fails if the configuration does not fit
    /// the window.
    pub fn new<const M: usize>(
        dict: &Dictionary<D, P, Q, M>,
        config: StreamConfig,
    ) -> Result<Self, StreamError> {
        let mut enc = Self::idle();
        enc.rebuild(dict, config)?;
        Ok(enc)
    }

    /// An encoder bound to no dictionary: every field zero, so that a
    /// `static` holding one lives in `.bss`; [`rebuild`](Self::rebuild)
    /// binds it in place. Until then every frame is refused with
    /// [`StreamError::DictionaryMismatch`].
    pub const fn idle() -> Self {
        StreamEncoder {
            config: StreamConfig {
                latency: 0,
                iterations: 0,
                pricing: 0,
                certify: false,
                threshold: 0.0,
                delta: 0.0,
                min_observed: 0.0,
                free_limit: 0,
                held_limit: 0,
            },
            crc: 0,
            bound: false,
            value_limit: 0.0,
            norms: [0.0; P],
            energies: [[0.0; Q]; P],
            rings: Rings::new(),
            set: WorkingSet::new(),
            scratch: [0.0; N],
            grouper: occurrence::Grouper::new(),
            cursor: 0,
            started: false,
            first: 0,
            now: 0,
            counters: Counters {
                frames: 0,
                rejected: 0,
                missing: 0,
                optimal: 0,
                unfinished: 0,
                full: 0,
                iterations: 0,
                dropped_occurrences: 0,
                solver: SolverCounters::ZERO,
            },
        }
    }

    /// Binds the encoder to `dict` with `config`, in place (a device has no
    /// room for a second encoder on its stack): the stream state and the
    /// counters start afresh. On error the encoder is left unbound.
    pub fn rebuild<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        config: StreamConfig,
    ) -> Result<(), StreamError> {
        self.bound = false;
        self.started = false;
        self.counters = Counters::default();
        let prims = dict.primitives();
        if dict.is_empty() {
            return Err(StreamError::EmptyDictionary);
        }
        let qmax = prims.max_length();
        if config.latency + qmax > N {
            return Err(StreamError::LatencyTooLong {
                max: N.saturating_sub(qmax),
            });
        }
        if !(config.delta.is_finite()
            && config.delta >= 0.0
            && config.threshold.is_finite()
            && config.min_observed.is_finite()
            && config.iterations > 0)
        {
            return Err(StreamError::BadConfig);
        }
        if !N.is_power_of_two() {
            return Err(StreamError::WindowNotPowerOfTwo);
        }
        let mut config = config;
        config.free_limit = config.free_limit.min(F);
        config.held_limit = config.held_limit.min(H);
        self.config = config;
        self.crc = dict.crc();
        self.norms = [0.0; P];
        self.energies = [[0.0; Q]; P];
        let mut largest_weight = 0.0f32;
        for p in 0..prims.count() {
            let mut sum = 0.0;
            for q in 0..prims.length(p) {
                let w = prims.column(p, q);
                sum += dot(w, w);
                self.energies[p][q] = sum;
            }
            self.norms[p] = libm::sqrtf(sum);
            for &w in prims.primitive(p) {
                largest_weight = largest_weight.max(w.abs());
            }
        }
        self.value_limit = value_limit(
            largest_weight,
            qmax * dict.channels(),
            N * dict.channels(),
            config.delta,
        );
        if self.value_limit <= 0.0 {
            return Err(StreamError::WeightsTooLarge);
        }
        self.bound = true;
        Ok(())
    }

    /// Drops the stream (live activations are discarded, not emitted) and
    /// the counters; the dictionary binding and configuration stay.
    pub fn reset(&mut self) {
        self.started = false;
        self.counters = Counters::default();
    }

    /// Changes the event threshold (it applies to occurrences that become
    /// final from now on).
    pub fn set_threshold(&mut self, threshold: f32) -> Result<(), StreamError> {
        if !threshold.is_finite() {
            return Err(StreamError::BadConfig);
        }
        self.config.threshold = threshold;
        Ok(())
    }

    /// The working set's capacities `(F, H)`: free activations, held
    /// frames.
    pub const fn capacity(&self) -> (usize, usize) {
        (F, H)
    }

    /// The configuration.
    pub fn config(&self) -> &StreamConfig {
        &self.config
    }

    /// The largest frame value the encoder takes (larger ones are refused
    /// as [`StreamError::NonFinite`]): the smaller of [`MAX_VALUE`] and
    /// what keeps every `f32` sum it forms finite with the dictionary it is
    /// bound to (see [`value_limit`]); 0 when unbound.
    pub fn value_limit(&self) -> f32 {
        self.value_limit
    }

    /// Counters of accepted, rejected and missing frames, and of how the
    /// frames' solves ended.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Index of the last frame accepted, if any.
    pub fn last_index(&self) -> Option<i64> {
        self.started.then_some(self.now)
    }

    /// Encodes a raw frame (`M` values) through the dictionary's stored
    /// projection, then as [`push`](Self::push).
    pub fn push_raw<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        raw: &[f32],
        emit: impl FnMut(Output),
    ) -> Result<FrameReport, StreamError> {
        let mut frame = [0.0f32; D];
        if let Err(e) = dict.project(raw, &mut frame) {
            self.counters.rejected += 1;
            return Err(StreamError::Project(e));
        }
        self.push(dict, index, &frame[..dict.channels()], emit)
    }

    /// Checks a frame; counts it rejected if it is not acceptable.
    fn validate<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        frame: &[f32],
    ) -> Result<(), StreamError> {
        let d = dict.channels();
        let error = if !self.bound || dict.crc() != self.crc {
            Some(StreamError::DictionaryMismatch)
        } else if frame.len() != d {
            Some(StreamError::WrongLength {
                expected: d,
                actual: frame.len(),
            })
        } else if let Some(channel) = frame.iter().position(|v| !v.is_finite()) {
            Some(StreamError::NonFinite { channel })
        } else if let Some(channel) = frame.iter().position(|v| v.abs() > self.value_limit) {
            // Larger values could overflow the residuals' energy or a
            // gradient in `f32`.
            Some(StreamError::NonFinite { channel })
        } else if self.started && index <= self.now {
            Some(StreamError::OutOfOrder {
                previous: self.now,
                index,
            })
        } else {
            None
        };
        match error {
            Some(e) => {
                self.counters.rejected += 1;
                Err(e)
            }
            None => Ok(()),
        }
    }

    /// Encodes frame `index` (`D` values); `emit` receives the activations
    /// that became final and the events.
    pub fn push<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        frame: &[f32],
        mut emit: impl FnMut(Output),
    ) -> Result<FrameReport, StreamError> {
        self.validate(dict, index, frame)?;
        let prims = dict.primitives();
        let mut report = FrameReport {
            index,
            residual_norm: 0.0,
            iterations: 0,
            finals: 0,
            events: 0,
            gap: None,
        };
        if !self.started {
            self.start(index);
        } else {
            let gap = index - self.now - 1;
            // After N + Q missing frames nothing live remains: skip ahead.
            let span = (N + Q) as i64;
            for _ in 0..gap.min(span) {
                let t = self.now + 1;
                self.advance(&prims, t, None, &mut emit, &mut report);
            }
            self.counters.missing += gap.max(0) as u64;
            if gap > span {
                self.flush_occurrences(&prims, &mut emit, &mut report);
                self.start(index);
            }
        }
        self.advance(&prims, index, Some(frame), &mut emit, &mut report);
        // Phased by the stream, not the encoder's life: a stream's result
        // must not depend on what came before it.
        let refresh = ((self.now - self.first + 1) as u64).is_multiple_of(REFRESH_FRAMES);
        let iterations = self.config.iterations;
        let (pricing, certify, mut cursor) =
            (self.config.pricing, self.config.certify, self.cursor);
        let solve = {
            let mut solver = self.solver(&prims, false);
            if refresh {
                solver.refresh();
            }
            solver.rotate(pricing, &mut cursor);
            solver.run(iterations, 4 * iterations, certify)
        };
        self.cursor = cursor;
        self.count(solve.outcome, solve.iterations);
        report.iterations = solve.iterations;
        report.gap = solve.gap;
        report.residual_norm = self.residual_norm(&prims, index);
        self.counters.frames += 1;
        Ok(report)
    }

    fn count(&mut self, outcome: Outcome, iterations: usize) {
        self.counters.iterations += iterations as u64;
        match outcome {
            Outcome::Optimal => self.counters.optimal += 1,
            Outcome::Budget => self.counters.unfinished += 1,
            Outcome::Full => self.counters.full += 1,
        }
    }

    fn solver<'s>(
        &'s mut self,
        prims: &'s crate::model::Primitives<'s, f32>,
        ended: bool,
    ) -> Solver<'s, D, P, Q, N, F, H> {
        Solver {
            rings: &mut self.rings,
            set: &mut self.set,
            prims,
            horizon: Horizon {
                first: self.first,
                now: self.now,
                latency: self.config.latency as i64,
                ended,
                delta: self.config.delta,
                free_limit: self.config.free_limit,
                held_limit: self.config.held_limit,
                optimality: if self.config.certify {
                    solver::CERTIFIED_OPTIMALITY
                } else {
                    OPTIMALITY
                },
            },
            norms: &self.norms,
            energies: &self.energies,
            scratch: &mut self.scratch,
            last_alpha: 0.0,
            counters: &mut self.counters.solver,
        }
    }

    /// `‖ŷ_t − y_t‖` with the activations as they are now.
    fn residual_norm(&self, prims: &crate::model::Primitives<'_, f32>, t: i64) -> f32 {
        let r = &self.rings.residuals[slot::<N>(t)][..prims.channels()];
        libm::sqrtf(dot(r, r))
    }

    /// Emits every live activation as final (after bringing them to the
    /// optimum of the frames that exist: no frame comes after the last)
    /// and every pending occurrence, and ends the stream (the counters are
    /// kept).
    pub fn flush<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        mut emit: impl FnMut(Output),
    ) {
        if !self.started || !self.bound || dict.crc() != self.crc {
            return;
        }
        let prims = dict.primitives();
        let solve = self
            .solver(&prims, true)
            .run(FLUSH_ITERATIONS, usize::MAX, true);
        self.count(solve.outcome, solve.iterations);
        let mut report = FrameReport {
            index: self.now,
            residual_norm: 0.0,
            iterations: 0,
            finals: 0,
            events: 0,
            gap: None,
        };
        let oldest = self.now - self.config.latency as i64;
        for s in oldest..=self.now {
            self.finalize(&prims, s, &mut emit, &mut report);
        }
        self.flush_occurrences(&prims, &mut emit, &mut report);
        self.started = false;
    }

    fn start(&mut self, index: i64) {
        self.started = true;
        self.first = index;
        self.now = index - 1;
        self.rings.clear();
        self.set.clear();
        self.grouper.clear();
        self.cursor = 0;
    }

    /// Emits the nonzero activations of onset `s` (now final) and passes
    /// them to the occurrence grouper.
    // One copy whatever the caller's `emit` (a device's flash is tight).
    #[inline(never)]
    fn finalize(
        &mut self,
        prims: &crate::model::Primitives<'_, f32>,
        s: i64,
        emit: &mut dyn FnMut(Output),
        report: &mut FrameReport,
    ) {
        for p in 0..prims.count() {
            if s <= self.first - prims.length(p) as i64 || s > self.now {
                continue;
            }
            if self.rings.member[p][slot::<N>(s)] != 0 {
                self.solver(prims, false).remove(p, s);
            }
            let a = self.rings.activation(p, s);
            // Only a nonzero activation joins an occurrence.
            let observed = if a != 0.0 {
                self.observed_fraction(prims, p, s)
            } else {
                0.0
            };
            if a != 0.0 {
                report.finals += 1;
                emit(Output::Activation(FinalActivation {
                    primitive: p,
                    onset: s,
                    strength: a,
                }));
            }
            let config = self.occurrence_config(prims, p);
            let counters = &mut self.counters;
            self.grouper.push(&config, s, a, observed, |o| {
                deliver(o, report, counters, emit)
            });
        }
    }

    fn occurrence_config(
        &self,
        prims: &crate::model::Primitives<'_, f32>,
        p: usize,
    ) -> OccurrenceConfig {
        OccurrenceConfig {
            primitive: p,
            length: prims.length(p),
            threshold: self.config.threshold,
            min_observed: self.config.min_observed,
        }
    }

    /// Emits the occurrences still open (the stream ended or skipped).
    fn flush_occurrences(
        &mut self,
        prims: &crate::model::Primitives<'_, f32>,
        emit: &mut dyn FnMut(Output),
        report: &mut FrameReport,
    ) {
        for p in 0..prims.count() {
            let config = self.occurrence_config(prims, p);
            let counters = &mut self.counters;
            self.grouper
                .close(&config, |o| deliver(o, report, counters, emit));
        }
    }

    /// The share of `a_p(s)`'s support in observed frames of the stream.
    fn observed_fraction(
        &self,
        prims: &crate::model::Primitives<'_, f32>,
        p: usize,
        s: i64,
    ) -> f32 {
        let q = prims.length(p) as i64;
        let mut seen = 0usize;
        for t in s.max(self.first)..=(s + q - 1).min(self.now) {
            if self.rings.observed[slot::<N>(t)] {
                seen += 1;
            }
        }
        seen as f32 / q as f32
    }

    /// Moves the window to frame `t` (observed if `frame` is given).
    fn advance(
        &mut self,
        prims: &crate::model::Primitives<'_, f32>,
        t: i64,
        frame: Option<&[f32]>,
        emit: &mut impl FnMut(Output),
        report: &mut FrameReport,
    ) {
        self.now = t;
        let latency = self.config.latency as i64;
        let qmax = prims.max_length() as i64;
        self.finalize(prims, t - latency - 1, emit, report);
        // A new frame enters the coverage horizon; only the new onsets
        // cover it.
        let k = slot::<N>(t + qmax - 1);
        self.rings.coverage[k] = 0.0;
        self.rings.held[k] = false;
        let k = slot::<N>(t);
        for p in 0..prims.count() {
            self.rings.activations[p][k] = 0.0;
            self.rings.gradients[p][k] = 0.0;
            self.rings.member[p][k] = 0;
        }
        let mut solver = self.solver(prims, false);
        solver.prune_held();
        solver.ingest(t, frame);
    }

    /// The live activation `a_p(s)` as the encoder holds it now, with its
    /// stored gradient and whether it is in the free set (`None` if it is
    /// not live): for tests that check the bookkeeping from outside.
    pub fn live(&self, p: usize, s: i64) -> Option<LiveActivation> {
        let oldest = self.now - self.config.latency as i64;
        if !self.started || p >= P || s < oldest || s > self.now {
            return None;
        }
        let k = slot::<N>(s);
        Some(LiveActivation {
            strength: self.rings.activations[p][k],
            gradient: self.rings.gradients[p][k],
            free: self.rings.member[p][k] != 0,
        })
    }

    /// The residual `ŷ_τ − y_τ` of frame `τ` of the window as the encoder
    /// keeps it (`None` outside the window): for tests.
    pub fn residual(&self, t: i64) -> Option<&[f32; D]> {
        let oldest = self.now - self.config.latency as i64;
        (self.started && t >= oldest.max(self.first) && t <= self.now)
            .then(|| &self.rings.residuals[slot::<N>(t)])
    }
}

/// An occurrence that closed: an event is emitted and counted, one that is
/// not is counted as dropped.
fn deliver(
    occurrence: Option<Event>,
    report: &mut FrameReport,
    counters: &mut Counters,
    emit: &mut dyn FnMut(Output),
) {
    match occurrence {
        Some(e) => {
            report.events += 1;
            emit(Output::Event(e));
        }
        None => counters.dropped_occurrences += 1,
    }
}

/// A live activation as [`StreamEncoder::live`] reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveActivation {
    /// `a_p(s)`.
    pub strength: f32,
    /// Its stored gradient: exact (up to rounding) for a free one.
    pub gradient: f32,
    /// In the free set.
    pub free: bool,
}
