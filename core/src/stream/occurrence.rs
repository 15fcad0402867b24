//! Occurrences: the events a user acts on (SPEC §8).
//!
//! The exact optimum often spreads one occurrence of a primitive over
//! neighbouring onsets (shifts of a smooth primitive a frame apart are
//! nearly collinear), so a single activation is not an event. An
//! *occurrence* is a maximal run of nonzero activations of one primitive
//! whose consecutive onsets lie within a tenth of its length of each other;
//! its strength is their sum, its onset their strength-weighted mean, and
//! its observed fraction the strength-weighted share of their supports in
//! observed frames. An occurrence whose strength reaches the threshold and
//! whose observed fraction reaches the minimum is an event.
//!
//! The grouping is the same for a stream and a batch: [`group`] takes a
//! primitive's activations in onset order, and the streaming encoder feeds
//! its final activations to a [`Grouper`] one onset at a time, which emits
//! an occurrence once every activation it could still absorb is final.

/// What makes an occurrence of one primitive an event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OccurrenceConfig {
    /// The primitive.
    pub primitive: usize,
    /// Its length `Q_p`.
    pub length: usize,
    /// Least strength of an event.
    pub threshold: f32,
    /// Least observed fraction of an event.
    pub min_observed: f32,
}

impl OccurrenceConfig {
    /// Consecutive onsets of one occurrence are at most this far apart: a
    /// tenth of the primitive's length, and at least one frame.
    pub fn radius(&self) -> i64 {
        ((self.length / 10) as i64).max(1)
    }
}

/// An occurrence of a primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Event {
    /// Primitive index.
    pub primitive: usize,
    /// The strength-weighted mean onset, after the run's first onset (so
    /// that a device needs no `f64`: see [`Event::onset`]).
    pub centre: f32,
    /// Total strength.
    pub strength: f32,
    /// Strength-weighted share of the supports in observed frames.
    pub observed: f32,
    /// First onset of the run.
    pub first: i64,
    /// Last onset of the run.
    pub last: i64,
}

impl Event {
    /// The strength-weighted mean onset.
    pub fn onset(&self) -> f64 {
        self.first as f64 + f64::from(self.centre)
    }
}

/// An occurrence being gathered.
#[derive(Debug, Clone, Copy)]
struct Run {
    open: bool,
    first: i64,
    last: i64,
    strength: f32,
    moment: f32,
    observed: f32,
}

impl Run {
    const EMPTY: Run = Run {
        open: false,
        first: 0,
        last: 0,
        strength: 0.0,
        moment: 0.0,
        observed: 0.0,
    };

    fn add(&mut self, onset: i64, strength: f32, observed: f32) {
        if !self.open {
            *self = Run {
                open: true,
                first: onset,
                ..Run::EMPTY
            };
        }
        self.last = onset;
        self.strength += strength;
        // Onsets relative to the first: small, exact in f32.
        self.moment += strength * (onset - self.first) as f32;
        self.observed += strength * observed;
    }

    /// The run as an occurrence, and whether it is an event.
    fn close(&mut self, config: &OccurrenceConfig) -> Option<(Event, bool)> {
        if !self.open {
            return None;
        }
        self.open = false;
        if self.strength <= 0.0 {
            return None;
        }
        let event = Event {
            primitive: config.primitive,
            centre: self.moment / self.strength,
            strength: self.strength,
            observed: self.observed / self.strength,
            first: self.first,
            last: self.last,
        };
        let qualifies = event.strength >= config.threshold && event.observed >= config.min_observed;
        Some((event, qualifies))
    }
}

/// Groups final activations into occurrences as they come, one run a
/// primitive.
#[derive(Debug, Clone)]
pub struct Grouper<const P: usize> {
    runs: [Run; P],
}

impl<const P: usize> Default for Grouper<P> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const P: usize> Grouper<P> {
    /// No open runs.
    pub const fn new() -> Self {
        Grouper {
            runs: [Run::EMPTY; P],
        }
    }

    /// Forgets every open run.
    pub fn clear(&mut self) {
        self.runs = [Run::EMPTY; P];
    }

    /// The final activation `a_p(onset)` of `config.primitive` (zero or
    /// not; onsets in increasing order): `out` gets `Some(event)` for an
    /// occurrence that closed as an event, `None` for one that closed
    /// without being one.
    pub fn push(
        &mut self,
        config: &OccurrenceConfig,
        onset: i64,
        strength: f32,
        observed: f32,
        mut out: impl FnMut(Option<Event>),
    ) {
        let Some(run) = self.runs.get_mut(config.primitive) else {
            return;
        };
        if run.open && onset - run.last > config.radius() {
            if let Some((e, qualifies)) = run.close(config) {
                out(qualifies.then_some(e));
            }
        }
        if strength != 0.0 {
            run.add(onset, strength, observed);
        }
    }

    /// Closes the open run of `config.primitive` (the stream ended).
    pub fn close(&mut self, config: &OccurrenceConfig, mut out: impl FnMut(Option<Event>)) {
        if let Some(run) = self.runs.get_mut(config.primitive) {
            if let Some((e, qualifies)) = run.close(config) {
                out(qualifies.then_some(e));
            }
        }
    }
}

/// Groups one primitive's activations `(onset, strength, observed
/// fraction)`, in increasing onset order, into occurrences: `out` gets each
/// with whether it is an event. The batch side's grouping, and the one a
/// stream's [`Grouper`] does incrementally.
pub fn group(
    config: &OccurrenceConfig,
    activations: impl IntoIterator<Item = (i64, f32, f32)>,
    mut out: impl FnMut(Event, bool),
) {
    let mut run = Run::EMPTY;
    for (onset, strength, observed) in activations {
        if strength == 0.0 {
            continue;
        }
        if run.open && onset - run.last > config.radius() {
            if let Some((e, q)) = run.close(config) {
                out(e, q);
            }
        }
        run.add(onset, strength, observed);
    }
    if let Some((e, q)) = run.close(config) {
        out(e, q);
    }
}
