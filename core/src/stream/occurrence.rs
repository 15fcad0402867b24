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

#[cfg(test)]
mod tests {
    use super::*;

    fn config(length: usize) -> OccurrenceConfig {
        OccurrenceConfig {
            primitive: 1,
            length,
            threshold: 0.5,
            min_observed: 0.5,
        }
    }

    fn grouped(config: &OccurrenceConfig, acts: &[(i64, f32, f32)]) -> Vec<(Event, bool)> {
        let mut out = Vec::new();
        group(config, acts.iter().copied(), |e, q| out.push((e, q)));
        out
    }

    #[test]
    fn onsets_more_than_a_tenth_of_the_length_apart_are_two_occurrences() {
        // Length 50: consecutive onsets at most 5 apart belong together.
        let acts = [
            (10, 0.25, 1.0),
            (12, 0.25, 1.0),
            (14, 0.0, 1.0), // a zero inside the run neither ends nor joins it
            (17, 0.5, 1.0),
            (23, 0.5, 1.0),
            (24, 0.25, 1.0),
        ];
        let out = grouped(&config(50), &acts);
        assert_eq!(out.len(), 2, "{out:?}");
        let (first, is_event) = out[0];
        assert!(is_event);
        assert_eq!((first.first, first.last, first.primitive), (10, 17, 1));
        assert_eq!(first.strength, 1.0);
        // (0.25·0 + 0.25·2 + 0.5·7) / 1.0 frames after the first onset.
        assert!((first.centre - 4.0).abs() < 1e-6);
        assert!((first.onset() - 14.0).abs() < 1e-6);
        let (second, is_event) = out[1];
        assert!(is_event);
        assert_eq!((second.first, second.last), (23, 24));
        assert!((second.strength - 0.75).abs() < 1e-6);
    }

    #[test]
    fn weak_or_mostly_unobserved_occurrences_are_not_events() {
        let c = config(20);
        let weak = grouped(&c, &[(0, 0.2, 1.0), (1, 0.2, 1.0)]);
        assert_eq!(weak.len(), 1);
        assert!(!weak[0].1, "0.4 is under the threshold");
        let unseen = grouped(&c, &[(0, 0.5, 0.2), (2, 0.5, 0.6)]);
        assert!((unseen[0].0.observed - 0.4).abs() < 1e-6);
        assert!(!unseen[0].1, "observed 0.4 < 0.5");
        let radius_one = config(5);
        assert_eq!(radius_one.radius(), 1, "at least one frame");
        assert_eq!(
            grouped(&radius_one, &[(0, 1.0, 1.0), (2, 1.0, 1.0)]).len(),
            2
        );
    }

    #[test]
    fn the_stream_grouper_finds_what_the_batch_grouping_finds() {
        let c = config(30);
        // A deterministic mixture of runs, gaps and zeros.
        let mut state = 12345u64;
        let mut acts = Vec::new();
        for onset in 0..400 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (state >> 40) as f32 / (1u64 << 24) as f32;
            let strength = if u < 0.6 { 0.0 } else { u - 0.5 };
            acts.push((onset, strength, 0.25 + 0.75 * u));
        }
        let batch: Vec<Event> = grouped(&c, &acts)
            .into_iter()
            .filter(|x| x.1)
            .map(|x| x.0)
            .collect();
        let mut grouper = Grouper::<2>::new();
        let mut streamed = Vec::new();
        for &(onset, strength, observed) in &acts {
            grouper.push(&c, onset, strength, observed, |e| streamed.extend(e));
        }
        grouper.close(&c, |e| streamed.extend(e));
        assert!(
            batch.len() > 5,
            "the test needs occurrences: {}",
            batch.len()
        );
        assert_eq!(streamed, batch);
    }
}
