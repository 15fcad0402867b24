//! What an encoder reports: its outputs (final activations and events),
//! what each frame did, and the counters over its life.

use super::{Event, SolverCounters};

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
}

/// What the encoder emits: every nonzero final activation, and the events
/// (occurrences) once final.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Output {
    /// A nonzero activation became final.
    Activation(FinalActivation),
    /// An occurrence reached the threshold and is final.
    Event(Event),
}

/// What one frame did.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameReport {
    /// Index of the frame.
    pub index: i64,
    /// `‖ŷ_t − y_t‖` after this frame's iterations (novelty).
    pub residual_norm: f32,
    /// Working-set iterations taken.
    pub iterations: usize,
    /// Nonzero activations that became final.
    pub finals: usize,
    /// Events emitted.
    pub events: usize,
    /// With [`StreamConfig::certify`](super::StreamConfig::certify): a
    /// bound on how far the window's objective (over the frames seen, the
    /// final activations fixed) is above its optimum, from exact gradients
    /// (`f32` arithmetic: plus its rounding).
    pub gap: Option<f32>,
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
    /// Frames that reached their receding-horizon optimum.
    pub optimal: u64,
    /// Frames whose iterations ran out first (feasible, and no worse than
    /// where they started; the next frame goes on from there).
    pub unfinished: u64,
    /// Frames that stopped because the free set or the held frames were at
    /// their limit ([`StreamConfig::free_limit`](super::StreamConfig::free_limit), [`StreamConfig::held_limit`](super::StreamConfig::held_limit)).
    pub full: u64,
    /// Working-set iterations of all frames.
    pub iterations: u64,
    /// Occurrences under the threshold or observed too little: not events.
    pub dropped_occurrences: u64,
    /// What the working set did.
    pub solver: SolverCounters,
}
