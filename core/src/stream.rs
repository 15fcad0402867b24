//! The streaming encoder (SPEC §8): frames arrive one at a time, activations
//! come out at a fixed latency, with fixed memory and bounded work per frame.
//!
//! # What it keeps
//!
//! For the current frame `t` and latency `Λ`, the *live* activations are
//! `a_p(s)` for onsets `t − Λ ≤ s ≤ t`; older ones are final. The encoder
//! keeps, in ring buffers of `N` slots:
//!
//! - the residual `ŷ_τ − y_τ` of the frames the live activations cover,
//! - the coverage `c_τ` of those frames, including the future frames up to
//!   `t + Q − 1` that live activations already cover (so that what is
//!   emitted stays feasible: the constraint holds at every frame),
//! - the activations, and the gradient `g̃` of each live one, kept up to date
//!   incrementally (for a support not yet seen whole it counts the future
//!   frames as if their data were zero).
//!
//! The rings need `N ≥ Λ + max Q_p`. The dictionary is borrowed on every
//! call (it is immutable and may serve several encoders); the encoder keeps
//! only what it derives from it once, the cross-Gram table
//! `G_{pp'}(d) = Σ_q <w_{p,q}, w_{p',q−d}>`, and the dictionary's CRC to
//! refuse a different one.
//!
//! # Per frame
//!
//! 1. The activations with onset `t − Λ − 1` become final and are emitted
//!    (the nonzero ones; an *event* when the strength reaches the threshold).
//! 2. New activations `a_p(t) = 0` enter, with `g̃` from the Gram table.
//! 3. The frame's residual `ŷ_t − y_t` is formed and its data term is taken
//!    out of `g̃` of every live activation covering it.
//! 4. Only *settled* activations move: those whose support has been seen
//!    whole (`s ≤ t − Q_p + 1`). For them `g̃` is the exact gradient and the
//!    Gram matrix the exact Hessian. Up to `newton` active-set Newton
//!    iterations run on the settled free activations (strictly inside the
//!    box) plus the best entering one, as far as the box and the coverage
//!    allow; then up to `budget` Gauss–Southwell–Lipschitz coordinate steps,
//!    each the exact feasible step
//!    ([`descent::coordinate_step`](crate::descent::coordinate_step), the
//!    same step the batch solver polishes with). An activation that wants to
//!    grow but finds the coverage full is traded against the one holding it
//!    (a two-coordinate step along `e_i − e_j`). After every move, `g̃` of
//!    every activation overlapping it changes by `change · G`.
//!
//! 5. With a workspace ([`StreamEncoder::push_with`], the host's default;
//!    a device has no room for it), the *window solver* instead of step 4:
//!    up to [`StreamConfig::window_iterations`] iterations of a primal
//!    active-set method on every live activation at once, for the objective
//!    of the frames seen so far (the batch problem of the sequence up to
//!    now, the final activations fixed: a receding horizon), warm-started
//!    from the frame before. Each iteration solves the equality-constrained
//!    problem of its working set (activations on a bound, frames whose
//!    coverage is held at δ) exactly: a quasi-definite KKT system, banded in
//!    time order, in `f64`; then it steps as far as the box and the coverage
//!    (of the frames to come too) allow, adding the constraint that blocks,
//!    or, at the working set's optimum, releases the constraint whose
//!    multiplier has the wrong sign; when none has, the window is at its
//!    optimum. The KKT system is factored once a frame (the batch solver's
//!    band `LDLᵀ`); each change of the working set after that is a border
//!    row and column of that factor, solved through their Schur complement
//!    ([`BORDER_COLUMNS`] of them before it factors anew), so an iteration
//!    costs a band solve, not a factorisation. Shifts of a smooth primitive
//!    a frame apart are nearly collinear: coordinate steps alone crawl where
//!    a smeared optimum has hundreds of small activations.
//!    [`StreamEncoder::flush_with`] runs it to the optimum (at most
//!    [`FLUSH_ITERATIONS`]) against the frames that exist before the final
//!    sweeps. The window solver does not keep `g̃`; should the device's
//!    step 4 ([`StreamEncoder::push`]) follow it, `g̃` is first recomputed
//!    from the residuals.
//!
//! Every move is an exact or damped minimization that stays feasible, so
//! the objective of the frames seen so far never increases during the
//! optimization of a frame. When the stream ends, [`StreamEncoder::flush`]
//! gives the activations still live exact coordinate sweeps against the
//! frames that exist, then emits them.
//!
//! # Work per frame
//!
//! With `Q = max Q_p`, `D` channels, `P` primitives, latency `Λ`, `K`
//! coordinate steps, `I` Newton iterations over at most `F =`
//! [`FREE_MAX`] free activations, at most about
//!
//! ```text
//! 2·P·Q·D                          (reconstruct the new frame; its data term in g̃)
//! + P·ΣQ_p                         (g̃ of the new activations)
//! + I·(F³/6 + F·(Q·D + P·(2Q−1)))  (Newton: factor, move, update g̃)
//! + K·(P·(Λ+1) + 2·Q·D + P·(2Q−1)) (coordinate steps: select, step, update g̃)
//! ```
//!
//! multiply-adds and comparisons (step 4: the device's path). The window
//! solver instead, over `F ≤ P·(Λ + Q) + Λ + Q` free activations and held
//! frames of half-bandwidth `b ≤ (P + 1)·Q`, `C =` [`BORDER_COLUMNS`], does
//! once a frame, and again after every `C` changes of its working set,
//!
//! ```text
//! F·b·(Q·D) + F·b²/2  +  P·(Λ+Q)·Q·D  +  P·(Λ+2Q)
//! (KKT, LDLᵀ)            (gradients)     (coverage summed afresh)
//! ```
//!
//! and for each of its `I_w` iterations
//!
//! ```text
//! 2·F·b + 2·C·F + C³/3  +  F·(Q·D + Q) + (Λ+2Q)·D  +  3·F·b  +  P·(Λ+Q)·Q·D
//! (band and Schur solve)   (gradients, ratio test,    (border    (multipliers, at a
//!                           moves, residuals)          column)    working set's optimum)
//! ```
//!
//! (a KKT entry comes from the Gram table, or costs up to `Q·D` where the
//! overlap reaches a frame not in the objective: the frames to come, a gap,
//! before the start). All of it is independent of the stream's length (the
//! first `Q` frames of a stream cost more: the Gram table must be corrected
//! for frames before the first). The floor of any exact encoder is `P·Q·D`:
//! a new frame touches that many shifted-primitive entries.
//!
//! # Bad input
//!
//! A frame of the wrong length, with a NaN or infinity, or with an index not
//! after the previous one is rejected and counted, and leaves the state
//! untouched. A gap in the indices marks the skipped frames missing (they
//! leave the data term, as a mask does in the batch problem). Nothing here
//! allocates or panics.

use crate::descent::{coordinate_step, FrameState, Step};
use crate::dictionary::{Dictionary, ProjectError};
use crate::model::{dot, Primitives};
use crate::solver::band::{band_solve, cholesky_band};
use crate::solver::bordered::Bordered;

/// Run-time settings of a [`StreamEncoder`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StreamConfig {
    /// Latency `Λ` in frames: an activation is final once its onset is more
    /// than `Λ` frames old. Needs `Λ + max Q_p ≤ N`.
    pub latency: usize,
    /// Coordinate steps per frame.
    pub budget: usize,
    /// Active-set Newton iterations per frame (before the coordinate steps).
    pub newton: usize,
    /// Active-set iterations per frame of the window solver
    /// ([`StreamEncoder::push_with`]; no effect on [`StreamEncoder::push`]).
    pub window_iterations: usize,
    /// Final activations at least this strong are events.
    pub threshold: f32,
    /// Coverage bound δ.
    pub delta: f32,
}

impl StreamConfig {
    /// Defaults for a dictionary and a window of `window` frames: the
    /// longest latency the window allows, `Λ = window − max Q_p` (an
    /// activation is optimised once its support has been seen whole, until
    /// it is final), the default budgets, threshold 0.5, the dictionary's δ.
    pub fn for_dictionary<const D: usize, const P: usize, const Q: usize, const M: usize>(
        dict: &Dictionary<D, P, Q, M>,
        window: usize,
    ) -> Self {
        StreamConfig {
            latency: window.saturating_sub(dict.primitives().max_length()),
            budget: DEFAULT_BUDGET,
            newton: DEFAULT_NEWTON,
            window_iterations: WINDOW_ITERATIONS,
            threshold: 0.5,
            delta: dict.delta(),
        }
    }
}

/// Coordinate steps per frame by default (the Newton iterations count in).
pub const DEFAULT_BUDGET: usize = 8;

/// Active-set Newton iterations per frame by default.
pub const DEFAULT_NEWTON: usize = 2;

/// Most free activations one Newton iteration works on.
pub const FREE_MAX: usize = 24;

/// Ridge added to the Gram matrix of the free set, relative to its largest
/// diagonal entry: shifts a frame apart are nearly collinear.
const NEWTON_RIDGE: f32 = 1e-5;

/// Coverage within this fraction of δ counts as full for a swap.
const SWAP_SLACK: f32 = 1e-4;

/// Most active-set iterations a stream's end gives the live activations
/// ([`StreamEncoder::flush_with`]).
pub const FLUSH_ITERATIONS: usize = 2000;

/// Active-set iterations per frame of the window solver by default
/// ([`StreamConfig::window_iterations`]): on CMU walking it needs 12-17 a
/// frame to reach the window's optimum (at 32, 91 % of frames do).
pub const WINDOW_ITERATIONS: usize = 32;

/// A frame whose coverage is within this fraction of δ starts held.
const TIGHT_FRACTION: f64 = 1e-4;

/// A held frame's coverage may pass δ by this fraction (the rounding of
/// its KKT row) without blocking a step.
const HELD_SLACK: f64 = 1e-6;

/// Ridge of the window's KKT systems, relative to the scale of each block
/// (the Hessian's largest diagonal entry, its inverse): the held frames'
/// rows are dependent whenever more frames than free activations are held.
const WINDOW_RIDGE: f64 = 1e-9;

/// Changes of the window solver's working set solved through the Schur
/// complement of one factorisation before it factors anew: each costs a
/// band solve when it comes and `O(columns)` band-sized work a solve.
pub const BORDER_COLUMNS: usize = 32;

/// Factorisations of one window KKT system, its frames' ridge growing a
/// thousandfold each time one fails.
const RIDGE_GROWTHS: usize = 4;

/// A step of the window's active-set method moving no activation by more
/// than this (activations are in `[0, 1]`, in `f32`) is rounding.
const ROUNDING_MOVE: f32 = 1e-6;

/// A step of the window's active-set method that would lower the
/// objective of its frames by less than this fraction is rounding: the
/// residuals it is computed from are `f32`.
const STATIONARY: f64 = 1e-9;

/// Multipliers of the wrong sign below this fraction of the largest
/// gradient are rounding.
const MULTIPLIER_TOLERANCE: f64 = 1e-5;

/// Active-set states of the window's activations and frames.
const AT_ZERO: usize = 0;
const AT_ONE: usize = 1;
const FREE: usize = 2;
const FIXED: usize = 3;
const LOOSE: usize = 0;
const TIGHT: usize = 1;

/// How an active-set solve on the window ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WindowOutcome {
    /// At the window's optimum.
    Optimal,
    /// The iterations ran out.
    Budget,
    /// The workspace is too small, or the factorisation failed.
    NoRoom,
}

/// Item codes at or above this are frames in a window KKT system.
const FRAME: usize = usize::MAX / 2;

/// Workspace of the window solver ([`StreamEncoder::push_with`]); sizes
/// from
/// [`StreamEncoder::window_work_len`].
#[derive(Debug)]
pub struct WindowWork<'w> {
    /// Scalars (`f64`: the window's KKT systems are ill-conditioned, and the
    /// workspace is a host's).
    pub reals: &'w mut [f64],
    /// Indices.
    pub indices: &'w mut [usize],
}

/// Exact coordinate sweeps over the live activations when a stream ends.
pub const FLUSH_SWEEPS: usize = 50;

/// Why the encoder refused a configuration or a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum StreamError {
    /// `Λ + max Q_p` exceeds the window capacity `N`.
    LatencyTooLong {
        /// Largest latency the window allows.
        max: usize,
    },
    /// δ or the threshold is not a finite number (or δ < 0).
    BadConfig,
    /// The window capacity `N` is not a power of two.
    WindowNotPowerOfTwo,
    /// The dictionary has no primitives.
    EmptyDictionary,
    /// A frame does not have one value per channel.
    WrongLength {
        /// Values expected.
        expected: usize,
        /// Values given.
        actual: usize,
    },
    /// A frame value is NaN or infinite.
    NonFinite {
        /// Channel of the first such value.
        channel: usize,
    },
    /// A frame index not after the previous one.
    OutOfOrder {
        /// Index of the previous frame.
        previous: i64,
        /// Index given.
        index: i64,
    },
    /// The dictionary passed is not the one the encoder was built for.
    DictionaryMismatch,
    /// A raw frame could not be projected.
    Project(ProjectError),
}

/// A final activation: `ŷ_t += strength · w_{primitive, t − onset}`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FinalActivation {
    /// Primitive index.
    pub primitive: usize,
    /// Onset frame index `s`.
    pub onset: i64,
    /// Strength `a_p(s)` (nonzero).
    pub strength: f32,
    /// `strength ≥ threshold`.
    pub event: bool,
}

/// What one frame did.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameReport {
    /// Index of the frame.
    pub index: i64,
    /// `||ŷ_t − y_t||` after this frame's steps (novelty).
    pub residual_norm: f32,
    /// Coordinate steps taken.
    pub steps: usize,
    /// Nonzero activations that became final.
    pub finals: usize,
    /// Of those, events.
    pub events: usize,
}

/// Counters over the encoder's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Counters {
    /// Frames accepted.
    pub frames: u64,
    /// Frames rejected (wrong length, not finite, out of order).
    pub rejected: u64,
    /// Frames marked missing because their indices were skipped.
    pub missing: u64,
    /// Window solves ([`StreamEncoder::push_with`], the flush) that reached
    /// the window's optimum.
    pub window_optimal: u64,
    /// Window solves whose iterations ran out first (feasible, and no
    /// worse than where they started).
    pub window_unfinished: u64,
    /// Window solves skipped: the workspace too small for the window, or
    /// its KKT system would not factor.
    pub window_skipped: u64,
    /// Active-set iterations of all window solves.
    pub window_iterations: u64,
}

/// The encoder state: capacity `D` channels, `P` primitives of up to `Q`
/// frames, a window of `N` frames.
///
/// # Examples
/// ```
/// use stprim_core::blob::write;
/// use stprim_core::dictionary::Dictionary;
/// use stprim_core::model::Primitives;
/// use stprim_core::stream::{StreamConfig, StreamEncoder};
/// // One primitive of 3 frames over 1 channel; the stream contains it twice.
/// let w = [1.0f32, 2.0, 1.0];
/// let prims = Primitives::new(1, &[3], &w, 3).unwrap();
/// let mut blob = [0u8; 64];
/// let n = write(&prims, None, 1.0, 1.0, &mut blob).unwrap();
/// let mut dict = Dictionary::<1, 1, 4, 0>::new();
/// dict.load(&blob[..n]).unwrap();
/// let mut enc = StreamEncoder::<1, 1, 4, 8>::new(&dict, StreamConfig::for_dictionary(&dict, 8)).unwrap();
/// let mut finals = Vec::new();
/// for (t, y) in [0.0f32, 1.0, 2.0, 1.0, 0.0, 1.0, 2.0, 1.0, 0.0].iter().enumerate() {
///     enc.push(&dict, t as i64, &[*y], |a| finals.push(a)).unwrap();
/// }
/// enc.flush(&dict, |a| finals.push(a));
/// let onsets: Vec<i64> = finals.iter().filter(|a| a.event).map(|a| a.onset).collect();
/// assert_eq!(onsets, [1, 5]);
/// ```
#[derive(Debug, Clone)]
pub struct StreamEncoder<const D: usize, const P: usize, const Q: usize, const N: usize> {
    config: StreamConfig,
    crc: u32,
    // Bound to a dictionary by `rebuild`.
    bound: bool,
    // G_{pp'}(d) for d = −(Q−1) ..= Q−1, flattened at d + Q − 1 (2Q values
    // as two arrays of Q: array lengths cannot be 2·Q on stable Rust).
    gram: [[[[f32; Q]; 2]; P]; P],
    residual: [[f32; D]; N],
    coverage: [f32; N],
    observed: [bool; N],
    activations: [[f32; N]; P],
    estimate: [[f32; N]; P],
    blocked: [[bool; N]; P],
    started: bool,
    first: i64,
    now: i64,
    // The last frame not in the objective (before the stream began, or
    // missing): estimates need a correction only for supports reaching it.
    last_gap: i64,
    // The window solver moves activations without keeping `g̃`: the
    // device path recomputes them before it next uses them.
    estimates_stale: bool,
    counters: Counters,
}

/// The ring buffers seen as frames, for the shared coordinate step.
struct Ring<'e, const D: usize, const N: usize> {
    residual: &'e mut [[f32; D]; N],
    coverage: &'e mut [f32; N],
    observed: &'e [bool; N],
    channels: usize,
    first: i64,
    now: i64,
    // The stream has ended: no frame after `now` exists.
    ended: bool,
}

#[inline]
fn slot<const N: usize>(index: i64) -> usize {
    // N is a power of two (checked in `new`): two's complement makes the
    // mask a true modulo for negative indices too.
    (index as usize) & (N - 1)
}

impl<const D: usize, const N: usize> FrameState<f32> for Ring<'_, D, N> {
    fn observed(&self, t: isize) -> bool {
        let t = t as i64;
        t >= self.first && t <= self.now && self.observed[slot::<N>(t)]
    }

    fn constrained(&self, t: isize) -> bool {
        t as i64 >= self.first && (!self.ended || t as i64 <= self.now)
    }

    fn predicted(&self, t: isize) -> bool {
        !self.ended && t as i64 > self.now
    }

    fn residual_mut(&mut self, t: isize) -> &mut [f32] {
        &mut self.residual[slot::<N>(t as i64)][..self.channels]
    }

    fn coverage_mut(&mut self, t: isize) -> &mut f32 {
        &mut self.coverage[slot::<N>(t as i64)]
    }
}

impl<const D: usize, const P: usize, const Q: usize, const N: usize> StreamEncoder<D, P, Q, N> {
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
                budget: 0,
                newton: 0,
                window_iterations: 0,
                threshold: 0.0,
                delta: 0.0,
            },
            crc: 0,
            bound: false,
            gram: [[[[0.0; Q]; 2]; P]; P],
            residual: [[0.0; D]; N],
            coverage: [0.0; N],
            observed: [false; N],
            activations: [[0.0; N]; P],
            estimate: [[0.0; N]; P],
            blocked: [[false; N]; P],
            started: false,
            first: 0,
            now: 0,
            last_gap: 0,
            estimates_stale: false,
            counters: Counters {
                frames: 0,
                rejected: 0,
                missing: 0,
                window_optimal: 0,
                window_unfinished: 0,
                window_skipped: 0,
                window_iterations: 0,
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
        if !(config.delta.is_finite() && config.delta >= 0.0 && config.threshold.is_finite()) {
            return Err(StreamError::BadConfig);
        }
        if !N.is_power_of_two() {
            return Err(StreamError::WindowNotPowerOfTwo);
        }
        self.config = config;
        self.crc = dict.crc();
        self.gram = [[[[0.0; Q]; 2]; P]; P];
        for p in 0..prims.count() {
            for pp in 0..prims.count() {
                for d in -(prims.length(pp) as isize - 1)..prims.length(p) as isize {
                    let q0 = d.max(0) as usize;
                    let q1 = prims
                        .length(p)
                        .min((prims.length(pp) as isize + d) as usize);
                    let mut g = 0.0;
                    for q in q0..q1 {
                        g += dot(
                            prims.column(p, q),
                            prims.column(pp, (q as isize - d) as usize),
                        );
                    }
                    *self.gram_mut(p, pp, d) = g;
                }
            }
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

    /// Changes the event threshold (it applies to activations that become
    /// final from now on).
    pub fn set_threshold(&mut self, threshold: f32) -> Result<(), StreamError> {
        if !threshold.is_finite() {
            return Err(StreamError::BadConfig);
        }
        self.config.threshold = threshold;
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &StreamConfig {
        &self.config
    }

    /// Counters of accepted, rejected and missing frames.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Index of the last frame accepted, if any.
    pub fn last_index(&self) -> Option<i64> {
        self.started.then_some(self.now)
    }

    /// `G_{pp'}(d)` for `d` in `−(Q−1) ..= Q−1`: the table's two halves
    /// read as one run of `2Q` values, `d` at `d + Q − 1`.
    fn gram(&self, p: usize, pp: usize, d: isize) -> f32 {
        self.gram[p][pp].as_flattened()[(d + Q as isize - 1) as usize]
    }

    fn gram_mut(&mut self, p: usize, pp: usize, d: isize) -> &mut f32 {
        &mut self.gram[p][pp].as_flattened_mut()[(d + Q as isize - 1) as usize]
    }

    /// Encodes a raw frame (`M` values) through the dictionary's stored
    /// projection, then as [`push`](Self::push).
    pub fn push_raw<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        raw: &[f32],
        emit: impl FnMut(FinalActivation),
    ) -> Result<FrameReport, StreamError> {
        let frame = self.project(dict, raw)?;
        self.push(dict, index, &frame[..dict.channels()], emit)
    }

    /// A raw frame through the dictionary's stored projection; a frame it
    /// refuses is counted as rejected.
    fn project<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        raw: &[f32],
    ) -> Result<[f32; D], StreamError> {
        let mut frame = [0.0f32; D];
        if let Err(e) = dict.project(raw, &mut frame) {
            self.counters.rejected += 1;
            return Err(StreamError::Project(e));
        }
        Ok(frame)
    }

    /// Encodes frame `index` (`D` values); `emit` receives the activations
    /// that became final.
    pub fn push<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        frame: &[f32],
        emit: impl FnMut(FinalActivation),
    ) -> Result<FrameReport, StreamError> {
        self.push_frame(dict, index, frame, true, emit)
    }

    /// [`push`](Self::push), with the device's coordinate pass or without
    /// it (the window solver follows and does better).
    fn push_frame<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        frame: &[f32],
        device_pass: bool,
        mut emit: impl FnMut(FinalActivation),
    ) -> Result<FrameReport, StreamError> {
        if !self.bound || dict.crc() != self.crc {
            self.counters.rejected += 1;
            return Err(StreamError::DictionaryMismatch);
        }
        let prims = dict.primitives();
        let d = prims.channels();
        if frame.len() != d {
            self.counters.rejected += 1;
            return Err(StreamError::WrongLength {
                expected: d,
                actual: frame.len(),
            });
        }
        if let Some(channel) = frame.iter().position(|v| !v.is_finite()) {
            self.counters.rejected += 1;
            return Err(StreamError::NonFinite { channel });
        }
        if self.started && index <= self.now {
            self.counters.rejected += 1;
            return Err(StreamError::OutOfOrder {
                previous: self.now,
                index,
            });
        }
        let mut report = FrameReport {
            index,
            residual_norm: 0.0,
            steps: 0,
            finals: 0,
            events: 0,
        };
        let mut counted = |a: FinalActivation, r: &mut FrameReport| {
            r.finals += 1;
            r.events += usize::from(a.event);
            emit(a);
        };
        if !self.started {
            self.start(index);
        } else {
            let gap = index - self.now - 1;
            // After N + Q missing frames nothing live remains: skip ahead.
            let span = (N + Q) as i64;
            let replay = gap.min(span);
            for _ in 0..replay {
                let t = self.now + 1;
                self.advance(&prims, t, None, &mut |a| counted(a, &mut report));
            }
            self.counters.missing += gap.max(0) as u64;
            if gap > span {
                self.now = index - 1;
                self.last_gap = index - 1;
                self.clear_rings();
            }
        }
        self.advance(&prims, index, Some(frame), &mut |a| counted(a, &mut report));
        if device_pass {
            if self.estimates_stale {
                self.rebuild_estimates(&prims);
            }
            report.steps = self.optimize(&prims);
        }
        let r = &self.residual[slot::<N>(index)][..d];
        report.residual_norm = libm::sqrtf(dot(r, r));
        self.counters.frames += 1;
        Ok(report)
    }

    /// As [`push`](Self::push), but instead of the device's coordinate
    /// steps up to [`StreamConfig::window_iterations`] iterations of the
    /// window solver (an active-set method on every live activation at
    /// once, towards the optimum of the frames seen so far), with `work` for
    /// its banded KKT systems (see [`window_work_len`](Self::window_work_len);
    /// a workspace too small for the window skips the solver, counted in
    /// [`Counters::window_skipped`]).
    pub fn push_with<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        frame: &[f32],
        work: &mut WindowWork<'_>,
        emit: impl FnMut(FinalActivation),
    ) -> Result<FrameReport, StreamError> {
        let mut report = self.push_frame(dict, index, frame, false, emit)?;
        let prims = dict.primitives();
        self.window_active_set(&prims, true, self.config.window_iterations, work);
        let r = &self.residual[slot::<N>(index)][..prims.channels()];
        report.residual_norm = libm::sqrtf(dot(r, r));
        Ok(report)
    }

    /// As [`push_raw`](Self::push_raw), with the window solver of
    /// [`push_with`](Self::push_with).
    pub fn push_raw_with<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        index: i64,
        raw: &[f32],
        work: &mut WindowWork<'_>,
        emit: impl FnMut(FinalActivation),
    ) -> Result<FrameReport, StreamError> {
        let frame = self.project(dict, raw)?;
        self.push_with(dict, index, &frame[..dict.channels()], work, emit)
    }

    /// As [`flush`](Self::flush), after up to [`FLUSH_ITERATIONS`]
    /// active-set iterations on every live activation against the frames
    /// that exist (to the window's optimum, unless they run out).
    pub fn flush_with<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        work: &mut WindowWork<'_>,
        emit: impl FnMut(FinalActivation),
    ) {
        if self.started && self.bound && dict.crc() == self.crc {
            let prims = dict.primitives();
            self.window_active_set(&prims, false, FLUSH_ITERATIONS, work);
        }
        self.flush(dict, emit);
    }

    /// Sizes of the workspace [`push_with`](Self::push_with) needs for this
    /// encoder's configuration and `dict`: `(reals, indices)`.
    pub fn window_work_len<const M: usize>(&self, dict: &Dictionary<D, P, Q, M>) -> (usize, usize) {
        let prims = dict.primitives();
        let qmax = prims.max_length();
        let items = self.window_items(&prims);
        let span = self.config.latency + 2 * qmax;
        let states = span * (prims.count() + 1);
        // Each item couples to those within max Q onsets; see
        // `window_solve` for the parts.
        let bandwidth = ((prims.count() + 1) * qmax).min(items);
        let border = items + BORDER_COLUMNS;
        (
            4 * border
                + 1
                + span * (1 + prims.channels())
                + Bordered::len(items, bandwidth, BORDER_COLUMNS),
            2 * states + 2 * border,
        )
    }

    /// The most items (free activations and held frames) of a window KKT
    /// system.
    fn window_items(&self, prims: &Primitives<'_, f32>) -> usize {
        let live: usize = (0..prims.count())
            .map(|p| self.config.latency + prims.length(p))
            .sum();
        live + self.config.latency + prims.max_length()
    }

    /// Emits every live activation as final and resets the encoder for a new
    /// stream (the counters are kept).
    pub fn flush<const M: usize>(
        &mut self,
        dict: &Dictionary<D, P, Q, M>,
        mut emit: impl FnMut(FinalActivation),
    ) {
        if !self.started || !self.bound || dict.crc() != self.crc {
            return;
        }
        let prims = dict.primitives();
        let oldest = self.now - self.config.latency as i64;
        // The sequence is complete: the activations still live (their
        // supports partly seen, some never optimised) get exact coordinate
        // sweeps against the frames that exist, with no future to wait for.
        for _ in 0..FLUSH_SWEEPS {
            let mut decrease = 0.0f32;
            let mut total = 0.0f32;
            for p in 0..prims.count() {
                for s in oldest.max(self.first - prims.length(p) as i64 + 1)..=self.now {
                    let step = self.exact_step(&prims, p, s, true);
                    decrease += step.decrease;
                }
            }
            for t in oldest.max(self.first)..=self.now {
                let r = &self.residual[slot::<N>(t)][..prims.channels()];
                total += 0.5 * dot(r, r);
            }
            if decrease <= 1e-6 * total {
                break;
            }
        }
        for s in oldest..=self.now {
            self.finalize(&prims, s, &mut emit);
        }
        self.started = false;
    }

    fn start(&mut self, index: i64) {
        self.started = true;
        self.first = index;
        self.now = index - 1;
        self.last_gap = index - 1;
        self.clear_rings();
    }

    fn clear_rings(&mut self) {
        self.residual = [[0.0; D]; N];
        self.coverage = [0.0; N];
        self.observed = [false; N];
        self.activations = [[0.0; N]; P];
        self.estimate = [[0.0; N]; P];
        self.blocked = [[false; N]; P];
        self.estimates_stale = false;
    }

    fn is_onset(&self, prims: &Primitives<'_, f32>, p: usize, s: i64) -> bool {
        s > self.first - prims.length(p) as i64 && s <= self.now
    }

    fn finalize(
        &mut self,
        prims: &Primitives<'_, f32>,
        s: i64,
        emit: &mut impl FnMut(FinalActivation),
    ) {
        for p in 0..prims.count() {
            if !self.is_onset(prims, p, s) {
                continue;
            }
            let a = self.activations[p][slot::<N>(s)];
            if a != 0.0 {
                emit(FinalActivation {
                    primitive: p,
                    onset: s,
                    strength: a,
                    event: a >= self.config.threshold,
                });
            }
        }
    }

    /// Moves the window to frame `t` (observed if `frame` is given).
    fn advance(
        &mut self,
        prims: &Primitives<'_, f32>,
        t: i64,
        frame: Option<&[f32]>,
        emit: &mut impl FnMut(FinalActivation),
    ) {
        self.now = t;
        let latency = self.config.latency as i64;
        let qmax = prims.max_length() as i64;
        // Final: onset t − Λ − 1.
        self.finalize(prims, t - latency - 1, emit);
        // A new future frame enters the coverage horizon; no activation but
        // the new ones covers it yet.
        self.coverage[slot::<N>(t + qmax - 1)] = 0.0;
        // New activations at onset t, with g̃ from the overlapping ones.
        for p in 0..prims.count() {
            let k = slot::<N>(t);
            self.activations[p][k] = 0.0;
            self.blocked[p].iter_mut().for_each(|b| *b = false);
            let mut g = 0.0;
            for pp in 0..prims.count() {
                let lo =
                    (t - prims.length(pp) as i64 + 1).max(self.first - prims.length(pp) as i64 + 1);
                for s in lo..t {
                    let a = self.activations[pp][slot::<N>(s)];
                    if a != 0.0 {
                        g += a * self.gram(p, pp, (s - t) as isize);
                    }
                }
            }
            self.estimate[p][k] = g;
        }
        // The frame itself.
        let d = prims.channels();
        let k = slot::<N>(t);
        let mut yhat = [0.0f32; D];
        for p in 0..prims.count() {
            for q in 0..prims.length(p) {
                let a = self.activations[p][slot::<N>(t - q as i64)];
                if a != 0.0 && self.is_onset(prims, p, t - q as i64) {
                    for (y, &w) in yhat[..d].iter_mut().zip(prims.column(p, q)) {
                        *y += a * w;
                    }
                }
            }
        }
        let observed = frame.is_some();
        self.observed[k] = observed;
        if !observed {
            self.last_gap = t;
        }
        match frame {
            Some(y) => {
                for ((r, &yh), &yv) in self.residual[k][..d].iter_mut().zip(&yhat[..d]).zip(y) {
                    *r = yh - yv;
                }
            }
            None => self.residual[k][..d].iter_mut().for_each(|r| *r = 0.0),
        }
        // Its data term leaves g̃ of the live activations covering it: −y for
        // an observed frame, −ŷ for a missing one (it leaves the objective).
        let data: &[f32] = match frame {
            Some(y) => y,
            None => &yhat[..d],
        };
        for p in 0..prims.count() {
            for q in 0..prims.length(p) {
                let s = t - q as i64;
                if s < t - latency || !self.is_onset(prims, p, s) {
                    continue;
                }
                let k = slot::<N>(s);
                let w = prims.column(p, q);
                self.estimate[p][k] -= dot(w, data);
            }
        }
    }

    /// Up to `budget` Gauss–Southwell–Lipschitz coordinate steps on the
    /// settled live activations (those whose support has been seen whole);
    /// returns how many were taken.
    fn optimize(&mut self, prims: &Primitives<'_, f32>) -> usize {
        let latency = self.config.latency as i64;
        let oldest = self.now - latency;
        let mut steps = self.newton(prims);
        while steps < self.config.budget {
            let pick = self.best_settled(prims, oldest, true);
            let Some((p, s)) = pick else {
                break;
            };
            steps += 1;
            let k = slot::<N>(s);
            let step = self.exact_step(prims, p, s, false);
            let a = self.activations[p][k];
            if step.change == 0.0 {
                // Wants to grow but the coverage is full: trade it against
                // an activation holding that coverage.
                if !(step.gradient < 0.0 && a < 1.0 && self.swap(prims, p, s, oldest)) {
                    self.blocked[p][k] = true;
                }
                continue;
            }
            self.update_estimates(prims, p, s, step.change, oldest);
        }
        steps
    }

    /// Exact minimization along `e_i − e_j` for `i = a_p(s)`, blocked by a
    /// full coverage, and the settled activation `j` that covers one of the
    /// full frames of `i`'s support and gives the largest decrease. Moving
    /// along that direction leaves the coverage of the frames both cover
    /// unchanged. `false` if no such move lowers the objective.
    fn swap(&mut self, prims: &Primitives<'_, f32>, p: usize, s: i64, oldest: i64) -> bool {
        let delta = self.config.delta;
        let gi = self.estimate[p][slot::<N>(s)];
        let qi = prims.length(p) as i64;
        let mut best = (0.0f32, 0usize, 0i64, 0.0f32);
        for pp in 0..prims.count() {
            let qj = prims.length(pp) as i64;
            let settled = self.now - qj + 1;
            let lo = (s - qj + 1).max(oldest).max(self.first - qj + 1);
            for ss in lo..=(s + qi - 1).min(settled) {
                if pp == p && ss == s {
                    continue;
                }
                let aj = self.activations[pp][slot::<N>(ss)];
                if aj <= 0.0 {
                    continue;
                }
                // Does j cover a full frame of i's support?
                let (from, to) = (s.max(ss).max(self.first), (s + qi).min(ss + qj) - 1);
                let holds =
                    (from..=to).any(|t| delta - self.coverage[slot::<N>(t)] <= SWAP_SLACK * delta);
                if !holds {
                    continue;
                }
                let gj = self.estimate[pp][slot::<N>(ss)];
                let curvature = self.gram(p, p, 0) + self.gram(pp, pp, 0)
                    - 2.0 * self.gram(p, pp, (ss - s) as isize);
                let slope = gi - gj;
                if slope >= 0.0 || curvature <= 0.0 {
                    continue;
                }
                // Room: i's frames outside j's support gain coverage.
                let mut room = 1.0 - self.activations[p][slot::<N>(s)];
                room = room.min(aj);
                for t in s.max(self.first)..s + qi {
                    if t < ss || t >= ss + qj {
                        room = room.min((delta - self.coverage[slot::<N>(t)]).max(0.0));
                    }
                }
                let step = (-slope / curvature).min(room);
                let gain = -(slope * step + 0.5 * curvature * step * step);
                if step > 0.0 && gain > best.0 {
                    best = (gain, pp, ss, step);
                }
            }
        }
        let (gain, pp, ss, step) = best;
        if gain <= 0.0 {
            return false;
        }
        // Take j down first so that i's frames have the room.
        self.move_activation(prims, pp, ss, -step, oldest, true);
        self.move_activation(prims, p, s, step, oldest, true);
        true
    }

    /// Active-set Newton iterations on the settled live activations: the
    /// free ones (strictly inside the box) plus the best entering one
    /// (Gauss–Southwell–Lipschitz), solved jointly with their Gram matrix,
    /// which for settled supports is the exact Hessian. The step goes as far
    /// as the box and coverage constraints allow. Returns the iterations.
    fn newton(&mut self, prims: &Primitives<'_, f32>) -> usize {
        let oldest = self.now - self.config.latency as i64;
        let mut iterations = 0;
        while iterations < self.config.newton {
            // The entering activation first, then the free ones, those near
            // it first (they are the ones it trades off against) while room
            // lasts.
            let enter = self.best_settled(prims, oldest, false);
            let mut free = [(0usize, 0i64); FREE_MAX];
            let mut count = 0;
            if let Some(e) = enter {
                free[0] = e;
                count = 1;
            }
            let qmax = prims.max_length() as i64;
            for pass in 0..2 {
                for p in 0..prims.count() {
                    let settled = self.now - prims.length(p) as i64 + 1;
                    for s in oldest.max(self.first - prims.length(p) as i64 + 1)..=settled {
                        let a = self.activations[p][slot::<N>(s)];
                        if !(a > 0.0 && a < 1.0) || count == FREE_MAX {
                            continue;
                        }
                        let near = enter.is_none_or(|(_, se)| (s - se).abs() < qmax);
                        if near == (pass == 0) {
                            free[count] = (p, s);
                            count += 1;
                        }
                    }
                }
            }
            if count == 0 {
                break;
            }
            iterations += 1;
            // The Gram entries are looked up again for every solve below
            // rather than kept: stack space is scarce on a device.
            let entry = |enc: &Self, i: usize, j: usize| {
                let (pi, si) = free[i];
                let (pj, sj) = free[j];
                let lag = sj - si;
                let overlap = lag > -(prims.length(pj) as i64) && lag < prims.length(pi) as i64;
                if overlap {
                    enc.gram(pi, pj, lag as isize)
                } else {
                    0.0
                }
            };
            let mut step = [0.0f32; FREE_MAX];
            let mut scale = 0.0f32;
            for i in 0..count {
                scale = scale.max(entry(self, i, i));
            }
            let ridge = NEWTON_RIDGE * scale;
            let horizon = self.now + prims.max_length() as i64 - 1;
            // Solve; an activation on a bound whose direction points out of
            // the box is held there and the rest solved again.
            let mut held = [false; FREE_MAX];
            let mut solved = false;
            for _ in 0..count {
                // Dense is band storage with full bandwidth: the batch
                // solver's factorisation serves.
                let mut m = [0.0f32; FREE_MAX * FREE_MAX];
                let b = count - 1;
                for i in 0..count {
                    for j in 0..=i {
                        m[i * count + j + b - i] = if held[i] || held[j] {
                            f32::from(u8::from(i == j))
                        } else if i == j {
                            entry(self, i, i) + ridge
                        } else {
                            entry(self, i, j)
                        };
                    }
                    let (p, s) = free[i];
                    step[i] = if held[i] {
                        0.0
                    } else {
                        -self.estimate[p][slot::<N>(s)]
                    };
                }
                let m = &mut m[..count * count];
                if !cholesky_band(m, count, b) {
                    break;
                }
                band_solve(m, count, b, &mut step[..count]);
                let mut again = false;
                for (i, &(p, s)) in free[..count].iter().enumerate() {
                    let a = self.activations[p][slot::<N>(s)];
                    if !held[i] && ((a <= 0.0 && step[i] < 0.0) || (a >= 1.0 && step[i] > 0.0)) {
                        held[i] = true;
                        again = true;
                    }
                }
                if !again {
                    solved = true;
                    break;
                }
            }
            if !solved {
                break;
            }
            let mut alpha = 1.0f32;
            for (j, &(p, s)) in free[..count].iter().enumerate() {
                let a = self.activations[p][slot::<N>(s)];
                let dj = step[j];
                if dj < 0.0 {
                    alpha = alpha.min(a / -dj);
                } else if dj > 0.0 {
                    alpha = alpha.min((1.0 - a) / dj);
                }
            }
            let mut change = [0.0f32; N];
            for (j, &(p, s)) in free[..count].iter().enumerate() {
                for q in 0..prims.length(p) {
                    let t = s + q as i64;
                    if t >= self.first && t <= horizon {
                        change[slot::<N>(t)] += step[j];
                    }
                }
            }
            for t in oldest.max(self.first)..=horizon {
                let k = slot::<N>(t);
                if change[k] > 0.0 {
                    let room = (self.config.delta - self.coverage[k]).max(0.0);
                    alpha = alpha.min(room / change[k]);
                }
            }
            if alpha <= 0.0 || alpha.is_nan() {
                break;
            }
            for (j, &(p, s)) in free[..count].iter().enumerate() {
                let k = slot::<N>(s);
                let target = (self.activations[p][k] + alpha * step[j]).clamp(0.0, 1.0);
                let delta_a = target - self.activations[p][k];
                if delta_a != 0.0 {
                    self.move_activation(prims, p, s, delta_a, oldest, true);
                }
            }
        }
        iterations
    }

    /// Whether frame `t` is in the objective the window solver minimizes:
    /// seen and observed.
    fn in_window_objective(&self, t: i64) -> bool {
        t >= self.first && t <= self.now && self.observed[slot::<N>(t)]
    }

    /// `<a_p(s), a_pp(ss)>` over the frames of the window objective.
    #[inline]
    fn window_hessian(&self, prims: &Primitives<'_, f32>, a: (usize, i64), b: (usize, i64)) -> f32 {
        let ((p, s), (pp, ss)) = (a, b);
        let lo = s.max(ss);
        let hi = (s + prims.length(p) as i64).min(ss + prims.length(pp) as i64);
        if hi <= lo {
            return 0.0;
        }
        if lo > self.last_gap {
            // The Gram table counts every frame of the overlap; without a
            // gap, the frames up to now are one run of both primitives.
            if hi - 1 <= self.now {
                return self.gram(p, pp, (ss - s) as isize);
            }
            let end = self.now + 1;
            if end <= lo {
                return 0.0;
            }
            let d = prims.channels();
            let run = |p: usize, s: i64| {
                &prims.primitive(p)[(lo - s) as usize * d..(end - s) as usize * d]
            };
            return dot(run(p, s), run(pp, ss));
        }
        let mut h = 0.0f32;
        for t in lo..hi {
            if self.in_window_objective(t) {
                h += dot(
                    prims.column(p, (t - s) as usize),
                    prims.column(pp, (t - ss) as usize),
                );
            }
        }
        h
    }

    /// The residuals of frames `base..` (as many as `out` holds, frame by
    /// frame), zero for a frame not in the window objective.
    fn window_residuals(&self, prims: &Primitives<'_, f32>, base: i64, out: &mut [f64]) {
        let d = prims.channels();
        for (at, row) in out.chunks_exact_mut(d).enumerate() {
            let t = base + at as i64;
            if self.in_window_objective(t) {
                for (o, &r) in row.iter_mut().zip(&self.residual[slot::<N>(t)][..d]) {
                    *o = f64::from(r);
                }
            } else {
                row.iter_mut().for_each(|o| *o = 0.0);
            }
        }
    }

    /// The gradient of activation `p` at onset `base + at` for the window
    /// objective, from residuals laid out by
    /// [`window_residuals`](Self::window_residuals) from `base`.
    fn window_gradient(residuals: &[f64], prims: &Primitives<'_, f32>, p: usize, at: usize) -> f64 {
        let d = prims.channels();
        let start = (at * d).min(residuals.len());
        let n = (prims.length(p) * d).min(residuals.len() - start);
        let (r, w) = (&residuals[start..start + n], &prims.primitive(p)[..n]);
        // Eight sums in turn, as `model::dot`: one would wait on each add.
        let mut acc = [0.0f64; 8];
        let (mut rc, mut wc) = (r.chunks_exact(8), w.chunks_exact(8));
        for (x, y) in (&mut rc).zip(&mut wc) {
            for k in 0..8 {
                acc[k] += x[k] * f64::from(y[k]);
            }
        }
        let tail: f64 = rc
            .remainder()
            .iter()
            .zip(wc.remainder())
            .map(|(&x, &y)| x * f64::from(y))
            .sum();
        ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
    }

    /// A primal active-set method on every live activation at once, for the
    /// objective of the frames seen so far (the batch problem of the
    /// sequence up to now, the final activations fixed: a receding horizon),
    /// warm-started from the current activations: the working set (which
    /// activations sit on a bound, which frames' coverage is held at δ) is
    /// read off them. Each iteration solves the equality-constrained problem
    /// on the working set exactly (a quasi-definite KKT system of the free
    /// activations and the held frames, banded in time order: an activation
    /// couples only to those within `max Q` onsets and to the frames it
    /// covers), and steps towards its solution as far as the box and the
    /// coverage allow (`future`: of the frames to come too, which the live
    /// activations already cover), adding the constraint that blocks; at
    /// the solution it releases the constraint whose multiplier has the
    /// wrong sign, or stops: the window's optimum, certified by its
    /// multipliers. Every iterate is feasible and the objective never rises.
    /// Runs at most `iterations` iterations.
    fn window_active_set(
        &mut self,
        prims: &Primitives<'_, f32>,
        future: bool,
        iterations: usize,
        work: &mut WindowWork<'_>,
    ) -> WindowOutcome {
        let (outcome, used) = self.window_solve(prims, future, iterations, work);
        self.estimates_stale = true;
        self.counters.window_iterations += used as u64;
        match outcome {
            WindowOutcome::Optimal => self.counters.window_optimal += 1,
            WindowOutcome::Budget => self.counters.window_unfinished += 1,
            WindowOutcome::NoRoom => self.counters.window_skipped += 1,
        }
        // Hundreds of activations move a step, each adding to the coverage
        // of its frames in `f32`: the rounding would build up to δ·1e-5 in
        // a few hundred frames, so the window's coverage is summed afresh.
        let qmax = prims.max_length() as i64;
        let from = (self.now - self.config.latency as i64).max(self.first);
        let live = |this: &Self, p: usize, s: i64| {
            if this.is_onset(prims, p, s) {
                f64::from(this.activations[p][slot::<N>(s)])
            } else {
                0.0
            }
        };
        // Each primitive's activations over its length, summed as a
        // window sliding along the frames.
        let mut sums = [0.0f64; P];
        for (p, sum) in sums.iter_mut().enumerate().take(prims.count()) {
            *sum = ((from - prims.length(p) as i64)..from)
                .map(|s| live(self, p, s))
                .sum();
        }
        for t in from..self.now + qmax {
            let mut c = 0.0f64;
            for (p, sum) in sums.iter_mut().enumerate().take(prims.count()) {
                *sum += live(self, p, t) - live(self, p, t - prims.length(p) as i64);
                c += *sum;
            }
            self.coverage[slot::<N>(t)] = c as f32;
        }
        outcome
    }

    /// Item `code` of a window KKT system (see [`window_solve`]): whether it
    /// is a frame, its primitive (activations) and its time.
    ///
    /// [`window_solve`]: Self::window_solve
    #[inline]
    fn window_item(code: usize, base: i64, count: usize) -> (bool, usize, i64) {
        if code >= FRAME {
            (true, 0, base + (code - FRAME) as i64)
        } else {
            (false, code % count, base + (code / count) as i64)
        }
    }

    /// The entry of the window's KKT matrix between items `u` and `v` (no
    /// ridge): the Hessian between two activations, whether an activation
    /// covers a frame, none between frames.
    #[inline]
    fn window_coupling(&self, prims: &Primitives<'_, f32>, base: i64, u: usize, v: usize) -> f64 {
        let count = prims.count();
        let (uf, pu, tu) = Self::window_item(u, base, count);
        let (vf, pv, tv) = Self::window_item(v, base, count);
        match (uf, vf) {
            (false, false) => f64::from(self.window_hessian(prims, (pu, tu), (pv, tv))),
            (true, true) => 0.0,
            (true, false) => f64::from(u8::from(tv <= tu && tu < tv + prims.length(pv) as i64)),
            (false, true) => f64::from(u8::from(tu <= tv && tv < tu + prims.length(pu) as i64)),
        }
    }

    /// The iterations of [`window_active_set`](Self::window_active_set);
    /// returns how they ended and how many ran.
    ///
    /// The KKT matrix of the working set is factored once (its items in time
    /// order: banded); each change of the working set after that is a
    /// border column of that factor (an item added, or one taken out),
    /// solved through the Schur complement ([`Bordered`]), so an iteration
    /// costs one band solve instead of a factorisation, until
    /// [`BORDER_COLUMNS`] changes call for a new one.
    fn window_solve(
        &mut self,
        prims: &Primitives<'_, f32>,
        future: bool,
        iterations: usize,
        work: &mut WindowWork<'_>,
    ) -> (WindowOutcome, usize) {
        let oldest = self.now - self.config.latency as i64;
        let qmax = prims.max_length() as i64;
        let count = prims.count();
        let base = oldest.max(self.first - qmax + 1);
        let horizon = if future {
            self.now + qmax - 1
        } else {
            self.now
        };
        let frames_from = oldest.max(self.first);
        let span = (horizon - base + 1) as usize;
        let delta = f64::from(self.config.delta);
        let states = span * (count + 1);
        let items_cap = self.window_items(prims);
        let reals_cap = items_cap + BORDER_COLUMNS;
        if work.indices.len() < 2 * states + 2 * reals_cap
            || work.reals.len() < 4 * reals_cap + 1 + span * (1 + prims.channels())
        {
            return (WindowOutcome::NoRoom, 0);
        }
        // The active-set states; where each item sits in K₀; K₀'s items,
        // the border's, and the working set's.
        let (act_state, rest) = work.indices.split_at_mut(span * count);
        let (frame_state, rest) = rest.split_at_mut(span);
        let (position, rest) = rest.split_at_mut(states);
        let (codes, rest) = rest.split_at_mut(items_cap);
        let (border, rest) = rest.split_at_mut(BORDER_COLUMNS);
        let current = &mut rest[..reals_cap];
        let (x, rest) = work.reals.split_at_mut(items_cap);
        let (y, rest) = rest.split_at_mut(BORDER_COLUMNS);
        let (step, rest) = rest.split_at_mut(reals_cap);
        let (grad, rest) = rest.split_at_mut(reals_cap);
        let (column, rest) = rest.split_at_mut(items_cap);
        let (couplings, rest) = rest.split_at_mut(BORDER_COLUMNS + 1);
        let (cover, rest) = rest.split_at_mut(span);
        let (residuals, rest) = rest.split_at_mut(span * prims.channels());
        let Some(mut sys) = Bordered::new(rest, items_cap, BORDER_COLUMNS) else {
            return (WindowOutcome::NoRoom, 0);
        };
        self.window_residuals(prims, base, residuals);
        let mut gscale = 0.0f64;
        for tau in base..=horizon {
            let at = (tau - base) as usize;
            for p in 0..count {
                act_state[at * count + p] = if tau < oldest || !self.is_onset(prims, p, tau) {
                    FIXED
                } else {
                    let a = self.activations[p][slot::<N>(tau)];
                    let g = Self::window_gradient(residuals, prims, p, at);
                    gscale = gscale.max(libm::fabs(g));
                    if a <= 0.0 {
                        AT_ZERO
                    } else if a >= 1.0 {
                        AT_ONE
                    } else {
                        FREE
                    }
                };
            }
            let full = f64::from(self.coverage[slot::<N>(tau)]) >= delta - delta * TIGHT_FRACTION;
            frame_state[at] = if tau >= frames_from && full {
                TIGHT
            } else {
                LOOSE
            };
        }
        // Multipliers and gradients below this are rounding, and so are
        // changes of the objective below `negligible`.
        let tolerance = MULTIPLIER_TOLERANCE * gscale;
        let mut objective = 0.0f64;
        for t in frames_from..=self.now {
            if self.in_window_objective(t) {
                let r = &self.residual[slot::<N>(t)][..prims.channels()];
                objective += r.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>();
            }
        }
        let negligible = STATIONARY * 0.5 * objective;
        if tolerance.is_nan() || tolerance <= 0.0 {
            return (WindowOutcome::Optimal, 0);
        }
        let item = |v: usize| Self::window_item(v, base, count);
        // Where an item sits: activation (τ − base)·P + p, frame span·P + τ − base.
        let slot_of = |v: usize| {
            if v >= FRAME {
                span * count + (v - FRAME)
            } else {
                v
            }
        };
        let in_working_set = |act_state: &[usize], frame_state: &[usize], v: usize| {
            if v >= FRAME {
                frame_state[v - FRAME] == TIGHT
            } else {
                act_state[v] == FREE
            }
        };
        // K₀: its size, half-bandwidth and ridges; the border's length.
        let (mut n0, mut ridge, mut rho) = (0usize, 0.0f64, 0.0f64);
        let mut factored = false;
        // A step too small to change an `f32` activation is taken as the
        // working set's solution.
        let mut stuck = false;
        let mut used = 0;
        while used < iterations {
            used += 1;
            if !factored || sys.full() {
                // The working set's items, packed as (τ − base)·P + p for
                // the free activations of onset τ, then FRAME + τ − base if
                // frame τ is held.
                position.iter_mut().for_each(|v| *v = usize::MAX);
                n0 = 0;
                for at in 0..span {
                    for p in 0..count {
                        if act_state[at * count + p] == FREE {
                            if n0 == codes.len() {
                                return (WindowOutcome::NoRoom, used);
                            }
                            codes[n0] = at * count + p;
                            n0 += 1;
                        }
                    }
                    if frame_state[at] == TIGHT {
                        if n0 == codes.len() {
                            return (WindowOutcome::NoRoom, used);
                        }
                        codes[n0] = FRAME + at;
                        n0 += 1;
                    }
                }
                let mut bw = 0;
                let mut lo = 0;
                for k in 0..n0 {
                    position[slot_of(codes[k])] = k;
                    let tk = item(codes[k]).2;
                    while tk - item(codes[lo]).2 >= qmax {
                        lo += 1;
                    }
                    bw = bw.max(k - lo);
                }
                // In the units of each block: the Hessian's for the
                // activations, its inverse's for the frames' multipliers
                // (a Hessian of zeros, every frame missing, has no units).
                let mut scale = 0.0f64;
                for &code in &codes[..n0] {
                    if code < FRAME {
                        scale = scale.max(self.window_coupling(prims, base, code, code));
                    }
                }
                let scale = if scale > 0.0 { scale } else { 1.0 };
                ridge = WINDOW_RIDGE * scale;
                // More frames held than free activations cover make the
                // frames' block singular; should the ridge be too small
                // for the factorisation, it grows.
                rho = WINDOW_RIDGE / scale;
                factored = false;
                for _ in 0..RIDGE_GROWTHS {
                    let w = bw + 1;
                    let Some(band) = sys.band_mut(n0, bw) else {
                        return (WindowOutcome::NoRoom, used);
                    };
                    for k in 0..n0 {
                        for j in k.saturating_sub(bw)..=k {
                            band[k * w + j + bw - k] =
                                self.window_coupling(prims, base, codes[k], codes[j]);
                        }
                        band[k * w + bw] += if codes[k] >= FRAME { -rho } else { ridge };
                    }
                    if sys.factor() {
                        factored = true;
                        break;
                    }
                    rho *= 1e3;
                }
                if !factored {
                    return (WindowOutcome::NoRoom, used);
                }
            }
            // The working set now: K₀'s items still in it, then the ones the
            // border added. Right-hand sides: the negative gradient of a
            // free activation; for a held frame its coverage kept (δ up to
            // rounding; above δ it is brought back: rows of frames the same
            // free activations cover are equal, and stay consistent).
            let mut items = 0usize;
            let mut free = 0usize;
            let mut rhs = |this: &Self, v: usize, items: &mut usize, free: &mut usize| -> f64 {
                let (is_frame, p, t) = item(v);
                current[*items] = v;
                // A frame's `grad` is its right-hand side.
                let value = if is_frame {
                    let over = f64::from(this.coverage[slot::<N>(t)]) - delta;
                    grad[*items] = if over > delta * HELD_SLACK {
                        -over
                    } else {
                        0.0
                    };
                    grad[*items]
                } else {
                    *free += 1;
                    grad[*items] = Self::window_gradient(residuals, prims, p, (t - base) as usize);
                    -grad[*items]
                };
                *items += 1;
                value
            };
            for k in 0..n0 {
                x[k] = if in_working_set(act_state, frame_state, codes[k]) {
                    rhs(self, codes[k], &mut items, &mut free)
                } else {
                    0.0
                };
            }
            for j in 0..sys.columns() {
                y[j] = if position[slot_of(border[j])] == usize::MAX {
                    rhs(self, border[j], &mut items, &mut free)
                } else {
                    0.0
                };
            }
            if free > 0 {
                if !sys.solve(&mut x[..n0], &mut y[..sys.columns()]) {
                    // A singular Schur complement: factor the working set
                    // as it is now.
                    factored = false;
                    continue;
                }
                let mut at = 0;
                for k in 0..n0 {
                    if in_working_set(act_state, frame_state, codes[k]) {
                        step[at] = x[k];
                        at += 1;
                    }
                }
                for j in 0..sys.columns() {
                    if position[slot_of(border[j])] == usize::MAX {
                        step[at] = y[j];
                        at += 1;
                    }
                }
            } else {
                step[..items].iter_mut().for_each(|v| *v = 0.0);
            }
            // The change of the objective along the step, g·d + ½ dᵀHd,
            // with dᵀHd from the KKT rows the step solves:
            // (H + ρₐ)d + Aᵀu = −g, Ad − ρ_f u = r.
            let (mut slope, mut curvature) = (0.0f64, 0.0f64);
            for k in 0..items {
                if item(current[k]).0 {
                    curvature -= step[k] * grad[k] + rho * step[k] * step[k];
                } else {
                    slope += grad[k] * step[k];
                    curvature -= ridge * step[k] * step[k];
                }
            }
            curvature -= slope;
            let descent = !stuck && slope + 0.5 * curvature < -negligible && slope < 0.0;
            stuck = false;
            let mut change = None;
            if !descent {
                // Stationary on the working set: the multipliers of the held
                // frames are the step's frame entries, those of the bounds
                // the gradients plus the frames' multipliers they cover.
                cover.iter_mut().for_each(|v| *v = 0.0);
                let mut worst = tolerance;
                for k in 0..items {
                    let (is_frame, _, t) = item(current[k]);
                    if is_frame {
                        let u = if free > 0 { step[k] } else { 0.0 };
                        cover[(t - base) as usize] = u;
                        if -u > worst {
                            worst = -u;
                            change = Some(FRAME + (t - base) as usize);
                        }
                    }
                }
                for at in 0..span {
                    for p in 0..count {
                        let state = act_state[at * count + p];
                        if state != AT_ZERO && state != AT_ONE {
                            continue;
                        }
                        let mut z = Self::window_gradient(residuals, prims, p, at);
                        let end = (at + prims.length(p)).min(span);
                        z += cover[at..end].iter().sum::<f64>();
                        let wrong = if state == AT_ZERO { -z } else { z };
                        if wrong > worst {
                            worst = wrong;
                            change = Some(at * count + p);
                        }
                    }
                }
                match change {
                    Some(v) if v >= FRAME => frame_state[v - FRAME] = LOOSE,
                    Some(v) => act_state[v] = FREE,
                    None => return (WindowOutcome::Optimal, used),
                }
            } else {
                // As far along the step as the box and the coverage allow.
                cover.iter_mut().for_each(|v| *v = 0.0);
                let mut alpha = 1.0f64;
                for k in 0..items {
                    let (is_frame, p, s) = item(current[k]);
                    if is_frame || step[k] == 0.0 {
                        continue;
                    }
                    let a = f64::from(self.activations[p][slot::<N>(s)]);
                    let d = step[k];
                    let room = if d > 0.0 { 1.0 - a } else { -a };
                    if a + d > 1.0 || a + d < 0.0 {
                        let t = (room / d).max(0.0);
                        if t < alpha {
                            alpha = t;
                            change = Some(current[k]);
                        }
                    }
                    let first = ((s - base) as usize).max((frames_from - base) as usize);
                    let end = ((s - base) as usize + prims.length(p)).min(span);
                    for c in cover[first.min(end)..end].iter_mut() {
                        *c += d;
                    }
                }
                for at in ((frames_from - base) as usize)..span {
                    let rise = cover[at];
                    if rise <= 0.0 {
                        continue;
                    }
                    let coverage = f64::from(self.coverage[slot::<N>(base + at as i64)]);
                    // A held frame's coverage moves by rounding only: it may
                    // pass δ by that much, never more.
                    let cap = if frame_state[at] == TIGHT {
                        delta + delta * HELD_SLACK
                    } else {
                        delta
                    };
                    if coverage + rise <= cap {
                        continue;
                    }
                    let t = (cap - coverage).max(0.0) / rise;
                    if t < alpha {
                        alpha = t;
                        change = (frame_state[at] == LOOSE).then_some(FRAME + at);
                    }
                }
                let mut moved = false;
                let mut largest = 0.0f32;
                for k in 0..items {
                    let (is_frame, p, s) = item(current[k]);
                    if is_frame {
                        continue;
                    }
                    let a = self.activations[p][slot::<N>(s)];
                    let mut next = (f64::from(a) + alpha * step[k]).clamp(0.0, 1.0) as f32;
                    if change == Some(current[k]) {
                        next = if step[k] > 0.0 { 1.0 } else { 0.0 };
                    }
                    if next != a {
                        self.move_activation(prims, p, s, next - a, oldest, false);
                        moved = true;
                        largest = largest.max(libm::fabsf(next - a));
                    }
                }
                if moved {
                    self.window_residuals(prims, base, residuals);
                }
                // Moves at the `f32` resolution of the activations are the
                // working set's solution in all but rounding (taken again,
                // they would go back and forth).
                stuck = largest <= ROUNDING_MOVE && change.is_none();
                match change {
                    Some(v) if v >= FRAME => frame_state[v - FRAME] = TIGHT,
                    Some(v) => {
                        let (_, p, s) = item(v);
                        act_state[v] = if self.activations[p][slot::<N>(s)] >= 1.0 {
                            AT_ONE
                        } else {
                            AT_ZERO
                        };
                    }
                    None => {}
                }
            }
            // The working set changed at `change`: a border column for it,
            // or one fewer if it undoes one.
            let Some(v) = change else {
                continue;
            };
            if let Some(j) = border[..sys.columns()].iter().position(|&b| b == v) {
                border.copy_within(j + 1..sys.columns(), j);
                sys.remove(j);
                continue;
            }
            if sys.full() {
                continue;
            }
            let k0 = position[slot_of(v)];
            let m = sys.columns();
            if k0 != usize::MAX {
                column[..n0].iter_mut().for_each(|c| *c = 0.0);
                column[k0] = 1.0;
                couplings[..=m].iter_mut().for_each(|c| *c = 0.0);
            } else {
                let t = item(v).2;
                for k in 0..n0 {
                    column[k] = if (item(codes[k]).2 - t).abs() < qmax {
                        self.window_coupling(prims, base, v, codes[k])
                    } else {
                        0.0
                    };
                }
                for l in 0..m {
                    couplings[l] = if position[slot_of(border[l])] == usize::MAX {
                        self.window_coupling(prims, base, v, border[l])
                    } else {
                        0.0
                    };
                }
                couplings[m] =
                    self.window_coupling(prims, base, v, v) + if v >= FRAME { -rho } else { ridge };
            }
            if sys.push(&column[..n0], &couplings[..=m]) {
                border[m] = v;
            } else {
                factored = false;
            }
        }
        (WindowOutcome::Budget, used)
    }

    /// `a_p(s) += change`, keeping the residual and coverage of the window
    /// consistent, and the estimates if `track`.
    fn move_activation(
        &mut self,
        prims: &Primitives<'_, f32>,
        p: usize,
        s: i64,
        change: f32,
        oldest: i64,
        track: bool,
    ) {
        let k = slot::<N>(s);
        self.activations[p][k] += change;
        let d = prims.channels();
        for q in 0..prims.length(p) {
            let t = s + q as i64;
            if t < self.first {
                continue;
            }
            let kt = slot::<N>(t);
            if t <= self.now && self.observed[kt] {
                for (r, &w) in self.residual[kt][..d].iter_mut().zip(prims.column(p, q)) {
                    *r += change * w;
                }
            }
            self.coverage[kt] += change;
        }
        if track {
            self.update_estimates(prims, p, s, change, oldest);
        }
    }

    /// The shared exact, feasible coordinate step on `a_p(s)` over the ring
    /// (`ended`: the stream is over, no future frames exist).
    fn exact_step(
        &mut self,
        prims: &Primitives<'_, f32>,
        p: usize,
        s: i64,
        ended: bool,
    ) -> Step<f32> {
        let k = slot::<N>(s);
        let mut ring = Ring {
            residual: &mut self.residual,
            coverage: &mut self.coverage,
            observed: &self.observed,
            channels: prims.channels(),
            first: self.first,
            now: self.now,
            ended,
        };
        let mut a = self.activations[p][k];
        let step = coordinate_step(prims, self.config.delta, &mut ring, p, s as isize, &mut a);
        self.activations[p][k] = a;
        step
    }

    /// Gauss–Southwell–Lipschitz pricing: the settled live activation, not
    /// blocked this frame, whose step along its projected gradient would
    /// decrease the objective most (`free_too`: also those strictly inside
    /// the box, else only those on a bound, which could enter).
    fn best_settled(
        &self,
        prims: &Primitives<'_, f32>,
        oldest: i64,
        free_too: bool,
    ) -> Option<(usize, i64)> {
        let mut best = 0.0f32;
        let mut pick = None;
        for p in 0..prims.count() {
            let settled = self.now - prims.length(p) as i64 + 1;
            for s in oldest.max(self.first - prims.length(p) as i64 + 1)..=settled {
                let k = slot::<N>(s);
                if self.blocked[p][k] {
                    continue;
                }
                let a = self.activations[p][k];
                let g = self.estimate[p][k];
                let projected = if a <= 0.0 {
                    -g
                } else if a >= 1.0 {
                    g
                } else if free_too {
                    libm::fabsf(g)
                } else {
                    continue;
                };
                let score = projected.max(0.0) * projected.max(0.0) / self.gram(p, p, 0);
                if score > best {
                    best = score;
                    pick = Some((p, s));
                }
            }
        }
        pick
    }

    /// After `a_p(s)` moved by `change`: `g̃ += change · G` for every live
    /// activation overlapping it.
    fn update_estimates(
        &mut self,
        prims: &Primitives<'_, f32>,
        p: usize,
        s: i64,
        change: f32,
        oldest: i64,
    ) {
        for pp in 0..prims.count() {
            let lo = (s - prims.length(pp) as i64 + 1)
                .max(oldest)
                .max(self.first - prims.length(pp) as i64 + 1);
            let hi = (s + prims.length(p) as i64 - 1).min(self.now);
            if hi < lo {
                continue;
            }
            let g = &self.gram[p][pp].as_flattened()[(lo - s + Q as i64 - 1) as usize..];
            let estimate = &mut self.estimate[pp];
            let blocked = &mut self.blocked[pp];
            let mut k = slot::<N>(lo);
            for &gv in &g[..(hi - lo + 1) as usize] {
                estimate[k] += change * gv;
                blocked[k] = false;
                k = (k + 1) & (N - 1);
            }
        }
        if s > self.last_gap {
            return;
        }
        // The Gram table counts every frame of an overlap; take back the
        // frames that are not in the objective: before the stream began, or
        // missing. (Only near the start of a stream or a gap.)
        for q in 0..prims.length(p) {
            let t = s + q as i64;
            if t > self.now {
                break;
            }
            if t >= self.first && self.observed[slot::<N>(t)] {
                continue;
            }
            let w = prims.column(p, q);
            for pp in 0..prims.count() {
                let lo = (t - prims.length(pp) as i64 + 1)
                    .max(oldest)
                    .max(self.first - prims.length(pp) as i64 + 1);
                for ss in lo..=t.min(self.now) {
                    let ww = prims.column(pp, (t - ss) as usize);
                    self.estimate[pp][slot::<N>(ss)] -= change * dot(w, ww);
                }
            }
        }
    }

    /// `g̃` of `a_p(s)` from its definition: the gradient over the frames
    /// seen, and over the frames to come as if they were zero.
    fn estimate_of(&self, prims: &Primitives<'_, f32>, p: usize, s: i64) -> f32 {
        let d = prims.channels();
        let qmax = prims.max_length() as i64;
        let mut g = 0.0f32;
        for q in 0..prims.length(p) {
            let t = s + q as i64;
            if t < self.first {
                continue;
            }
            let mut r = [0.0f32; D];
            if t <= self.now {
                if !self.observed[slot::<N>(t)] {
                    continue;
                }
                r[..d].copy_from_slice(&self.residual[slot::<N>(t)][..d]);
            } else {
                // ŷ of a future frame from the activations covering it.
                for pp in 0..prims.count() {
                    for qq in 0..prims.length(pp) {
                        let ss = t - qq as i64;
                        if ss > self.now || ss < t - qmax + 1 || !self.is_onset(prims, pp, ss) {
                            continue;
                        }
                        let a = self.activations[pp][slot::<N>(ss)];
                        for (rv, &w) in r[..d].iter_mut().zip(prims.column(pp, qq)) {
                            *rv += a * w;
                        }
                    }
                }
            }
            g += dot(&r[..d], prims.column(p, q));
        }
        g
    }

    /// The live activations' onsets of primitive `p`.
    fn live_onsets(&self, prims: &Primitives<'_, f32>, p: usize) -> core::ops::RangeInclusive<i64> {
        (self.now - self.config.latency as i64).max(self.first - prims.length(p) as i64 + 1)
            ..=self.now
    }

    /// Every live `g̃` from its definition, after the window solver moved
    /// activations without them.
    fn rebuild_estimates(&mut self, prims: &Primitives<'_, f32>) {
        for p in 0..prims.count() {
            for s in self.live_onsets(prims, p) {
                let g = self.estimate_of(prims, p, s);
                let k = slot::<N>(s);
                self.estimate[p][k] = g;
                self.blocked[p][k] = false;
            }
        }
        self.estimates_stale = false;
    }

    /// Largest difference between the selection estimates `g̃` and their
    /// definition recomputed from scratch (for tests).
    #[doc(hidden)]
    pub fn estimate_error<const M: usize>(&self, dict: &Dictionary<D, P, Q, M>) -> f32 {
        let prims = dict.primitives();
        let mut worst = 0.0f32;
        for p in 0..prims.count() {
            for s in self.live_onsets(&prims, p) {
                let g = self.estimate_of(&prims, p, s);
                worst = worst.max(libm::fabsf(g - self.estimate[p][slot::<N>(s)]));
            }
        }
        worst
    }
}
