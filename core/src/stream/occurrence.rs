//! Occurrences: the events a user acts on (SPEC §8).
//!
//! The exact optimum often spreads one occurrence of a primitive over
//! neighbouring onsets (shifts of a smooth primitive a frame apart are
//! nearly collinear), and on real motion over most of the onsets between
//! occurrences too, at small strengths, so a single activation is not an
//! event, and neither is a run of nonzero ones (it can bridge two cycles).
//! An occurrence is centred at a *peak* of a primitive's activation mass
//! `m(c) = Σ_{|s − c| ≤ r} a(s)`, `r` a tenth of its length: an onset whose
//! mass is positive, at least that of every onset within `r` after it and
//! more than that of every onset within `r` before it (the first of a
//! plateau). Its members are the activations within `r` of the peak that
//! an earlier peak did not take; its strength is their sum, its onset their
//! strength-weighted mean, and its observed fraction the strength-weighted
//! share of their supports in observed frames. An occurrence whose strength
//! reaches the threshold and whose observed fraction reaches the minimum is
//! an event. Activations within `r` of no peak belong to no occurrence.
//!
//! The grouping is the same for a stream and a batch: [`group`] takes a
//! primitive's activations in onset order, and the streaming encoder feeds
//! its final activations to a [`Grouper`] one onset at a time, which
//! decides onset `c` once the activations up to `c + 2r` are final (its
//! members' and its neighbours' masses are known then).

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
    /// The radius `r` of an occurrence: a tenth of the primitive's length,
    /// at least one frame; 0 (every activation its own occurrence) for a
    /// primitive under 5 frames, so that the `4r + 1` onsets a decision
    /// looks at always fit in the primitive's length.
    pub fn radius(&self) -> i64 {
        if self.length < 5 {
            0
        } else {
            ((self.length / 10) as i64).max(1)
        }
    }
}

/// An occurrence of a primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Event {
    /// Primitive index.
    pub primitive: usize,
    /// The strength-weighted mean onset, after the first member's onset (so
    /// that a device needs no `f64`: see [`Event::onset`]).
    pub centre: f32,
    /// Total strength.
    pub strength: f32,
    /// Strength-weighted share of the supports in observed frames.
    pub observed: f32,
    /// Onset of the first nonzero member.
    pub first: i64,
    /// Onset of the last nonzero member.
    pub last: i64,
}

impl Event {
    /// The strength-weighted mean onset.
    pub fn onset(&self) -> f64 {
        self.first as f64 + f64::from(self.centre)
    }
}

/// An occurrence found in a window of activations, in the window's
/// indices.
struct Found {
    first: usize,
    last: usize,
    centre: f32,
    strength: f32,
    observed: f32,
}

/// Consecutive onsets' `(strength, observed fraction)` as two slices, one
/// after the other (a ring buffer from its oldest entry, or one slice).
#[derive(Clone, Copy)]
struct Window<'a>(&'a [(f32, f32)], &'a [(f32, f32)]);

impl Window<'_> {
    fn len(&self) -> usize {
        self.0.len() + self.1.len()
    }

    fn get(&self, i: usize) -> (f32, f32) {
        match i.checked_sub(self.0.len()) {
            None => self.0[i],
            Some(k) => self.1.get(k).copied().unwrap_or((0.0, 0.0)),
        }
    }
}

/// The occurrence centred at index `c` of `window` (valid from `c − 2r` to
/// `c + 2r`), if `c` is a peak; the entries before `unclaimed` an earlier
/// occurrence took. One copy for the stream and the batch, over indices (a
/// device's flash is tight).
#[inline(never)]
fn occurrence_at(r: usize, window: Window<'_>, c: usize, unclaimed: usize) -> Option<Found> {
    // What earlier occurrences took is not mass: a second activation on
    // the plateau of the first's mass is still a peak of its own.
    let weight = |i: usize| {
        if i >= unclaimed {
            window.get(i).0
        } else {
            0.0
        }
    };
    let hi = c + 2 * r;
    if c < 2 * r || hi >= window.len() {
        return None;
    }
    // Every mass summed the same way, from its first onset to its last:
    // the same number whichever centre asks (a sliding sum would round
    // differently from one centre to the next, and could lose a plateau's
    // every onset).
    let mass = |centre: usize| -> f32 {
        let mut m = 0.0f32;
        for i in centre - r..=centre + r {
            m += weight(i);
        }
        m
    };
    let own = mass(c);
    if own <= 0.0 {
        return None;
    }
    for k in 1..=r {
        if mass(c - k) >= own || mass(c + k) > own {
            return None;
        }
    }
    let mut found = Found {
        first: 0,
        last: 0,
        centre: 0.0,
        strength: 0.0,
        observed: 0.0,
    };
    let mut moment = 0.0f32;
    for i in (c - r).max(unclaimed)..=c + r {
        let (a, observed) = window.get(i);
        if a == 0.0 {
            continue;
        }
        if found.strength == 0.0 {
            found.first = i;
        }
        found.last = i;
        found.strength += a;
        // Onsets relative to the first member: small, exact in f32.
        moment += a * (i - found.first) as f32;
        found.observed += a * observed;
    }
    if found.strength <= 0.0 {
        return None;
    }
    found.centre = moment / found.strength;
    found.observed /= found.strength;
    Some(found)
}

impl OccurrenceConfig {
    /// `found` (indices from onset `base`) as an event, and whether it is
    /// one.
    fn event(&self, found: &Found, base: i64) -> (Event, bool) {
        let event = Event {
            primitive: self.primitive,
            centre: found.centre,
            strength: found.strength,
            observed: found.observed,
            first: base + found.first as i64,
            last: base + found.last as i64,
        };
        let qualifies = event.strength >= self.threshold && event.observed >= self.min_observed;
        (event, qualifies)
    }
}

/// One primitive's final activations of the last `W` onsets, and where
/// its grouping stands.
#[derive(Debug, Clone, Copy)]
struct Peaks<const W: usize> {
    /// `(strength, observed fraction)` of onset `s` at `s mod W`; onsets
    /// before the first are zero.
    ring: [(f32, f32); W],
    started: bool,
    /// The first onset pushed.
    first: i64,
    /// The next onset expected.
    next: i64,
    /// The first onset no occurrence took.
    unclaimed: i64,
}

impl<const W: usize> Peaks<W> {
    // All zero: an encoder in a device's `.bss` stays there (a nonzero
    // field would move it, whole, to `.data` and its image into flash).
    const EMPTY: Self = Peaks {
        ring: [(0.0, 0.0); W],
        started: false,
        first: 0,
        next: 0,
        unclaimed: 0,
    };

    /// Onset `s` final (onsets in increasing order; skipped ones are zero).
    fn push(
        &mut self,
        config: &OccurrenceConfig,
        s: i64,
        strength: f32,
        observed: f32,
        out: &mut dyn FnMut(Option<Event>),
    ) {
        let r = config.radius();
        // The encoder's capacity `Q` bounds every length, so that
        // `4r + 1 ≤ W` always holds there.
        if 4 * r + 1 > W as i64 {
            return;
        }
        if !self.started {
            *self = Peaks {
                started: true,
                first: s,
                next: s,
                unclaimed: s,
                ..Self::EMPTY
            };
        }
        if s < self.next {
            return;
        }
        // Skipped onsets are zero; after 4r + 1 of them nothing is left to
        // decide until the next nonzero one.
        if s - self.next > 4 * r + 1 {
            let from = self.next;
            for k in 0..=4 * r {
                self.step(config, from + k, (0.0, 0.0), s, out);
            }
            self.ring = [(0.0, 0.0); W];
            self.next = s;
        }
        while self.next < s {
            self.step(config, self.next, (0.0, 0.0), s, out);
        }
        self.step(config, s, (strength, observed), s, out);
    }

    /// Appends onset `s` (`s ≤ last` a real one) and decides the onset
    /// `2r` before it.
    fn step(
        &mut self,
        config: &OccurrenceConfig,
        s: i64,
        value: (f32, f32),
        last: i64,
        out: &mut dyn FnMut(Option<Event>),
    ) {
        // The oldest entry is the slot after onset `s`'s.
        let head = (s + 1).rem_euclid(W as i64) as usize;
        self.ring[s.rem_euclid(W as i64) as usize] = value;
        self.next = s + 1;
        let r = config.radius();
        let c = s - 2 * r;
        if c < self.first || c > last {
            return;
        }
        // Index `W − 1` of the window is onset `s`.
        let base = s - (W as i64 - 1);
        let unclaimed = (self.unclaimed - base).max(0) as usize;
        let centre = (c - base) as usize;
        let (newer, older) = self.ring.split_at(head);
        let window = Window(older, newer);
        if let Some(found) = occurrence_at(r as usize, window, centre, unclaimed) {
            self.unclaimed = c + r + 1;
            let (event, qualifies) = config.event(&found, base);
            out(qualifies.then_some(event));
        }
    }

    /// The onsets after the last one are zero: decides the last `2r`.
    fn close(&mut self, config: &OccurrenceConfig, out: &mut dyn FnMut(Option<Event>)) {
        if !self.started {
            return;
        }
        let last = self.next - 1;
        for k in 1..=2 * config.radius() {
            self.step(config, last + k, (0.0, 0.0), last, out);
        }
        *self = Self::EMPTY;
    }
}

/// Groups final activations into occurrences as they come, a primitive at
/// a time, in fixed memory: the last `W` onsets of each (`W` at least the
/// longest primitive's length).
#[derive(Debug, Clone)]
pub struct Grouper<const P: usize, const W: usize> {
    peaks: [Peaks<W>; P],
}

impl<const P: usize, const W: usize> Default for Grouper<P, W> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const P: usize, const W: usize> Grouper<P, W> {
    /// Nothing pushed.
    pub const fn new() -> Self {
        Grouper {
            peaks: [Peaks::EMPTY; P],
        }
    }

    /// Forgets everything pushed.
    pub fn clear(&mut self) {
        self.peaks = [Peaks::EMPTY; P];
    }

    /// The final activation `a_p(onset)` of `config.primitive` (zero or
    /// not; onsets in increasing order, a skipped one is zero): `out` gets
    /// `Some(event)` for an occurrence that is an event, `None` for one that
    /// is not.
    pub fn push(
        &mut self,
        config: &OccurrenceConfig,
        onset: i64,
        strength: f32,
        observed: f32,
        mut out: impl FnMut(Option<Event>),
    ) {
        if let Some(peaks) = self.peaks.get_mut(config.primitive) {
            peaks.push(config, onset, strength, observed, &mut out);
        }
    }

    /// The stream of `config.primitive` ended: its last onsets are decided.
    pub fn close(&mut self, config: &OccurrenceConfig, mut out: impl FnMut(Option<Event>)) {
        if let Some(peaks) = self.peaks.get_mut(config.primitive) {
            peaks.close(config, &mut out);
        }
    }
}

/// The onsets [`group`] needs around a sequence's activations: `2r` zeros
/// before its first onset and after its last.
pub fn padding(config: &OccurrenceConfig) -> usize {
    2 * config.radius() as usize
}

/// Groups one primitive's activations into occurrences, the batch side's
/// grouping, the same as a stream's [`Grouper`] makes incrementally:
/// `dense[k]` is `(strength, observed fraction)` of onset `first − pad + k`
/// (`pad` = [`padding`]), the sequence's onsets `first ..= last` and `pad`
/// zeros either side. `out` gets each occurrence with whether it is an
/// event.
pub fn group(
    config: &OccurrenceConfig,
    dense: &[(f32, f32)],
    first: i64,
    last: i64,
    mut out: impl FnMut(Event, bool),
) {
    let r = config.radius() as usize;
    let pad = padding(config);
    let base = first - pad as i64;
    let mut unclaimed = 0usize;
    for c in 0..=(last - first).max(-1) {
        let centre = c as usize + pad;
        if let Some(found) = occurrence_at(r, Window(dense, &[]), centre, unclaimed) {
            unclaimed = centre + r + 1;
            let (event, qualifies) = config.event(&found, base);
            out(event, qualifies);
        }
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

    const FRAMES: i64 = 1000;

    fn grouped(config: &OccurrenceConfig, acts: &[(i64, f32, f32)]) -> Vec<(Event, bool)> {
        let first = 1 - config.length as i64;
        let pad = padding(config);
        let mut dense = vec![(0.0, 0.0); (FRAMES - first) as usize + 2 * pad];
        for &(s, a, o) in acts {
            dense[(s - first) as usize + pad] = (a, o);
        }
        let mut out = Vec::new();
        group(config, &dense, first, FRAMES - 1, |e, q| out.push((e, q)));
        out
    }

    #[test]
    fn an_occurrence_is_the_mass_within_a_tenth_of_the_length_of_a_peak() {
        // Length 50: radius 5.
        let acts = [
            (10, 0.25, 1.0),
            (12, 0.25, 1.0),
            (14, 0.0, 1.0), // a zero counts as nothing
            (17, 0.5, 1.0),
            (40, 0.5, 1.0),
            (41, 0.25, 1.0),
        ];
        let out = grouped(&config(50), &acts);
        assert_eq!(out.len(), 2, "{out:?}");
        let (first, is_event) = out[0];
        assert!(is_event);
        // The peak of the mass is at 12 (10, 12 and 17 within 5 of it).
        assert_eq!((first.first, first.last, first.primitive), (10, 17, 1));
        assert_eq!(first.strength, 1.0);
        // (0.25·0 + 0.25·2 + 0.5·7) / 1.0 frames after the first onset.
        assert!((first.centre - 4.0).abs() < 1e-6);
        assert!((first.onset() - 14.0).abs() < 1e-6);
        let (second, is_event) = out[1];
        assert!(is_event);
        assert_eq!((second.first, second.last), (40, 41));
        assert!((second.strength - 0.75).abs() < 1e-6);
    }

    #[test]
    fn a_smear_between_two_peaks_joins_neither() {
        // Two strong groups 40 onsets apart (length 50, radius 5) bridged
        // by small activations every 3 onsets: a chain of nonzero onsets
        // would make them one occurrence.
        let mut acts = Vec::new();
        for s in 100..=140 {
            let a = match s {
                98..=102 | 138..=142 => 0.2,
                _ if s % 3 == 0 => 0.02,
                _ => 0.0,
            };
            if a > 0.0 {
                acts.push((s, a, 1.0));
            }
        }
        let events: Vec<Event> = grouped(&config(50), &acts)
            .into_iter()
            .filter(|x| x.1)
            .map(|x| x.0)
            .collect();
        assert_eq!(events.len(), 2, "{events:?}");
        assert!((events[0].onset() - 101.0).abs() < 0.5, "{events:?}");
        assert!((events[1].onset() - 139.0).abs() < 0.5, "{events:?}");
        for e in &events {
            assert!(e.strength >= 0.6 && e.strength < 0.7, "{e:?}");
        }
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
            grouped(&radius_one, &[(0, 1.0, 1.0), (3, 1.0, 1.0)]).len(),
            2
        );
        // Under 5 frames every activation is its own occurrence.
        assert_eq!(config(4).radius(), 0);
        assert_eq!(
            grouped(&config(4), &[(0, 1.0, 1.0), (1, 1.0, 1.0)]).len(),
            2
        );
    }

    /// SPEC §8 spelled out over a map of onsets: every mass summed from
    /// its first onset to its last (`f32`, as the product sums).
    fn naive(config: &OccurrenceConfig, acts: &[(i64, f32, f32)]) -> Vec<(i64, f32)> {
        let r = config.radius();
        let at = |s: i64| acts.iter().find(|a| a.0 == s).map_or(0.0, |a| a.1);
        let mut unclaimed = i64::MIN;
        let mut out = Vec::new();
        for c in (1 - config.length as i64)..FRAMES {
            let mass = |x: i64| -> f32 {
                let mut m = 0.0f32;
                for s in x - r..=x + r {
                    if s >= unclaimed {
                        m += at(s);
                    }
                }
                m
            };
            let own = mass(c);
            let peak = own > 0.0 && (1..=r).all(|k| mass(c - k) < own && mass(c + k) <= own);
            if !peak {
                continue;
            }
            let members: Vec<(i64, f32)> = ((c - r).max(unclaimed)..=c + r)
                .map(|s| (s, at(s)))
                .filter(|m| m.1 != 0.0)
                .collect();
            let strength: f32 = members.iter().map(|m| m.1).sum();
            out.push((members[0].0, strength));
            unclaimed = c + r + 1;
        }
        out
    }

    #[test]
    fn the_grouping_is_the_specs_rule_on_a_long_smeared_primitive() {
        // CMU walking's shape: a 134-frame primitive, strong clusters a
        // cycle apart and small activations on most onsets between them.
        let c = OccurrenceConfig {
            threshold: 0.0,
            ..config(134)
        };
        for seed in 0..40u64 {
            let mut state = 99u64 + seed;
            let mut acts = Vec::new();
            for onset in -133..FRAMES {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (state >> 40) as f32 / (1u64 << 24) as f32;
                let near = (onset - 60).rem_euclid(134) < 26;
                let strength = match (near, u) {
                    (true, u) if u < 0.7 => 0.02 + 0.1 * u,
                    (false, u) if u < 0.5 => 0.03 * u,
                    _ => 0.0,
                };
                if strength > 0.0 {
                    acts.push((onset, strength, 1.0));
                }
            }
            let found: Vec<(i64, f32)> = grouped(&c, &acts)
                .into_iter()
                .map(|(e, _)| (e.first, e.strength))
                .collect();
            let expected = naive(&c, &acts);
            assert!(expected.len() >= 7, "{expected:?}");
            assert_eq!(found, expected, "seed {seed}");
        }
    }

    #[test]
    fn the_stream_grouper_finds_what_the_batch_grouping_finds() {
        for length in [4usize, 5, 12, 30, 64] {
            let c = OccurrenceConfig {
                threshold: 0.25,
                ..config(length)
            };
            let first = 1 - length as i64;
            // A deterministic mixture of runs, gaps, zeros and smear.
            let mut state = 12345u64 + length as u64;
            let mut acts = Vec::new();
            for onset in first..FRAMES {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (state >> 40) as f32 / (1u64 << 24) as f32;
                let strength = if u < 0.6 {
                    0.0
                } else if u < 0.8 {
                    u * 0.05
                } else {
                    u - 0.5
                };
                // A long stretch of zeros (skipped by the stream below).
                let strength = if (300..420).contains(&onset) {
                    0.0
                } else {
                    strength
                };
                acts.push((onset, strength, 0.25 + 0.75 * u));
            }
            let nonzero: Vec<(i64, f32, f32)> =
                acts.iter().copied().filter(|a| a.1 != 0.0).collect();
            let batch: Vec<Event> = grouped(&c, &nonzero)
                .into_iter()
                .filter(|x| x.1)
                .map(|x| x.0)
                .collect();
            let mut grouper = Grouper::<2, 64>::new();
            let mut streamed = Vec::new();
            for &(onset, strength, observed) in &acts {
                // Zeros in the long stretch are skipped onsets.
                if (300..420).contains(&onset) && onset != 419 {
                    continue;
                }
                grouper.push(&c, onset, strength, observed, |e| streamed.extend(e));
            }
            grouper.close(&c, |e| streamed.extend(e));
            assert!(
                batch.len() > 5,
                "the test needs occurrences: {}",
                batch.len()
            );
            assert_eq!(streamed, batch, "length {length}");
        }
    }
}
