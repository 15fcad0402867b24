//! Segments of the data that recur, to start primitives from
//! (`--init segments`, the CLI's default).
//!
//! A primitive started from a motif is placed by the first H-step where the
//! motif occurs, at about full strength, and alternation keeps that
//! alignment. Started a few frames into the motif, it ends with the motif's
//! first frames built from a ramp at its start and activations spread
//! before it (the smoothness term does not see a linear ramp, and the
//! objective of that local minimum is lower than the aligned one's); started
//! from sines, alternation may settle on a primitive several times too
//! large, used at small strengths spread over every onset. So a segment
//! must be the motif, placed to a frame or two, at its own length.
//!
//! Windows of a motif's own length match each other about as well shifted
//! by a few frames (the gap beside a motif has little energy), so the
//! window that matches best only finds the motif's occurrences; their
//! average, over a wider span, holds the motif with less noise, and its
//! frames that stand out of the noise are the motif.

/// Matches a window is scored by: a few, so that a motif seen a handful of
/// times is found, and the best of them, so that windows of noise (which
/// match nothing well) lose.
pub const MATCHES: usize = 4;

/// Work bound of the search (multiply-adds): beyond it candidate windows
/// are spaced out.
pub const WORK: f64 = 4e8;

/// A window whose cosine similarity with a pick's window is at least this
/// is an occurrence of it.
pub const OCCURS: f64 = 0.7;

/// A pick scoring less than this fraction of the first is not a motif
/// (what is left once the motifs are taken).
pub const WEAK: f64 = 0.25;

/// A frame of the occurrences' average is part of the motif when its norm
/// is at least this many times what their noise leaves in an average:
/// noise alone passes 2 standard deviations per channel about once in 130
/// frames with 3 channels.
pub const SIGNIFICANT: f64 = 2.0;

/// Quiet frames in a row inside a motif that its extent bridges.
pub const BRIDGE: usize = 2;

/// A window of `q` frames of the data: its sequence, first frame and
/// energy.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Window {
    sequence: usize,
    first: usize,
    energy: f64,
}

/// A window's match: how much of it the window explains (`⟨x, y⟩² / |x|²`)
/// and the match itself.
#[derive(Debug, Clone, Copy)]
struct Match {
    explained: f64,
    window: Window,
}

/// The data's windows of one length, and the frames earlier picks took.
struct Search<'a> {
    scaled: &'a [Vec<f64>],
    d: usize,
    q: usize,
    windows: Vec<Window>,
}

impl Search<'_> {
    fn frames(&self, w: &Window) -> &[f64] {
        &self.scaled[w.sequence][w.first * self.d..(w.first + self.q) * self.d]
    }

    /// Whether two windows start closer than half a window apart.
    fn near(&self, a: &Window, b: &Window) -> bool {
        a.sequence == b.sequence && a.first.abs_diff(b.first) < self.q / 2
    }

    /// The windows `x` explains, at least half a window from it, best
    /// explained first.
    fn matches(&self, x: &Window) -> Vec<Match> {
        let frames = self.frames(x);
        let mut out: Vec<Match> = self
            .windows
            .iter()
            .filter(|y| !self.near(x, y))
            .filter_map(|y| {
                let dot: f64 = frames.iter().zip(self.frames(y)).map(|(a, b)| a * b).sum();
                (dot > 0.0).then(|| Match {
                    explained: dot * dot / x.energy,
                    window: *y,
                })
            })
            .collect();
        out.sort_by(|a, b| b.explained.total_cmp(&a.explained));
        out
    }

    /// The window explaining most of its [`MATCHES`] best matches (apart
    /// from each other), with its score and those matches.
    fn best(&self) -> Option<(f64, Window, Vec<Window>)> {
        let work = (self.windows.len() as f64).powi(2) * (self.q * self.d) as f64;
        let spacing = ((work / WORK).ceil() as usize).clamp(1, self.q.div_ceil(4));
        let mut best: Option<(f64, Window, Vec<Window>)> = None;
        for x in self.windows.iter().step_by(spacing) {
            let mut chosen: Vec<Window> = Vec::new();
            let mut score = 0.0;
            for m in self.matches(x) {
                if chosen.len() == MATCHES {
                    break;
                }
                if !chosen.iter().any(|c| self.near(c, &m.window)) {
                    score += m.explained;
                    chosen.push(m.window);
                }
            }
            if score > 0.0 && best.as_ref().is_none_or(|b| score > b.0) {
                best = Some((score, *x, chosen));
            }
        }
        best
    }

    /// `x`, its matches and every window at least [`OCCURS`] alike, apart
    /// from each other, best explained first.
    fn occurrences(&self, x: &Window, matches: &[Window]) -> Vec<Window> {
        let mut out = vec![*x];
        for m in self.matches(x) {
            let alike = m.explained >= OCCURS * OCCURS * m.window.energy;
            if (alike || matches.contains(&m.window))
                && !out.iter().any(|o| self.near(o, &m.window))
            {
                out.push(m.window);
            }
        }
        out
    }
}

/// The average of `members` (windows of `q` frames) with `margin` frames
/// more at either end, where their sequences have them: frame by frame,
/// the mean and the number of members it is over.
struct Average {
    d: usize,
    mean: Vec<f64>,
    count: Vec<usize>,
    /// The standard deviation per channel of the members about the mean (a
    /// frame's, the median over the span: neighbours that differ from one
    /// occurrence to the next raise a few frames only).
    noise: f64,
}

impl Average {
    fn of(scaled: &[Vec<f64>], d: usize, members: &[Window], q: usize, margin: usize) -> Average {
        let span = q + 2 * margin;
        // The frame of `w`'s sequence at index `i` of the span.
        let frame = |w: &Window, i: usize| {
            let f = (w.first + i).checked_sub(margin)?;
            scaled[w.sequence].get(f * d..(f + 1) * d)
        };
        let mut mean = vec![0.0; span * d];
        let mut count = vec![0usize; span];
        for w in members {
            for i in 0..span {
                if let Some(y) = frame(w, i) {
                    mean[i * d..(i + 1) * d]
                        .iter_mut()
                        .zip(y)
                        .for_each(|(a, v)| *a += v);
                    count[i] += 1;
                }
            }
        }
        for i in 0..span {
            let c = count[i].max(1) as f64;
            mean[i * d..(i + 1) * d].iter_mut().for_each(|v| *v /= c);
        }
        let mut spread: Vec<f64> = (0..span)
            .filter(|&i| count[i] > 1)
            .map(|i| {
                let m = &mean[i * d..(i + 1) * d];
                let squares: f64 = members
                    .iter()
                    .filter_map(|w| frame(w, i))
                    .map(|y| y.iter().zip(m).map(|(a, b)| (a - b) * (a - b)).sum::<f64>())
                    .sum();
                (squares / (d * (count[i] - 1)) as f64).sqrt()
            })
            .collect();
        spread.sort_by(f64::total_cmp);
        let noise = spread.get(spread.len() / 2).copied().unwrap_or(0.0);
        Average {
            d,
            mean,
            count,
            noise,
        }
    }

    fn norm(&self, i: usize) -> f64 {
        let f = &self.mean[i * self.d..(i + 1) * self.d];
        f.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// Whether frame `i` stands out of what the noise leaves in an average
    /// over its members ([`SIGNIFICANT`]).
    fn significant(&self, i: usize) -> bool {
        let spread = self.noise * (self.d as f64 / self.count[i].max(1) as f64).sqrt();
        self.norm(i) > SIGNIFICANT * spread
    }

    /// The significant frames around the loudest, over quiet stretches of
    /// less than [`BRIDGE`] frames: `(first, last)`.
    fn extent(&self) -> Option<(usize, usize)> {
        let span = self.count.len();
        let loudest = (0..span).max_by(|&a, &b| self.norm(a).total_cmp(&self.norm(b)))?;
        let (mut first, mut last) = (loudest, loudest);
        while let Some(i) = (first.saturating_sub(BRIDGE)..first).find(|&i| self.significant(i)) {
            first = i;
        }
        while let Some(i) = (last + 1..(last + 1 + BRIDGE).min(span))
            .rev()
            .find(|&i| self.significant(i))
        {
            last = i;
        }
        Some((first, last))
    }
}

/// For each primitive of `lengths` (`q` frames), a segment of the data that
/// recurs (`None` where no window is left, or none matches well). Longest
/// first (a shorter window explains most inside a longer motif), each:
///
/// 1. the window of `q` frames that explains most of its [`MATCHES`] best
///    matches elsewhere (`⟨x, y⟩² / |x|²`, matches at least half a window
///    from the window and from each other), in the data with the frames
///    earlier picks took zeroed: a window holding the whole motif explains
///    most;
/// 2. its occurrences (the window, its matches and every window at least
///    [`OCCURS`] alike) averaged, each with a quarter of `q` more at either
///    end: the motif with less noise, and around it what the occurrences'
///    neighbours have in common (little, unless the motion is periodic);
///    where the motif reaches one end of that span and not the other (the
///    window caught it off centre), averaged again with `q` more at either
///    end;
/// 3. of the average, the frames that stand out of the occurrences' noise
///    ([`SIGNIFICANT`]) around the loudest: the motif, at its own length,
///    which takes them from later picks; where they reach the span's ends
///    (periodic motion), its loudest `q`.
pub fn recurring(scaled: &[Vec<f64>], d: usize, lengths: &[usize]) -> Vec<Option<Vec<f64>>> {
    // The data with what earlier picks took zeroed, so that a later pick
    // finds another motif (keeping out the windows that overlap a pick
    // would not do: a motif much shorter than the window overlaps too
    // little of a window around it, and is picked again).
    let mut unexplained: Vec<Vec<f64>> = scaled.to_vec();
    let mut picks = vec![None; lengths.len()];
    let mut first_score: Option<f64> = None;
    let mut order: Vec<usize> = (0..lengths.len()).collect();
    order.sort_by_key(|&p| std::cmp::Reverse(lengths[p]));
    for p in order {
        let q = lengths[p];
        if q == 0 || d == 0 {
            continue;
        }
        let windows: Vec<Window> = unexplained
            .iter()
            .enumerate()
            .flat_map(|(k, s)| {
                let n = s.len() / d;
                (0..(n + 1).saturating_sub(q)).filter_map(move |t| {
                    let energy: f64 = s[t * d..(t + q) * d].iter().map(|v| v * v).sum();
                    (energy.is_finite() && energy > 0.0).then_some(Window {
                        sequence: k,
                        first: t,
                        energy,
                    })
                })
            })
            .collect();
        let search = Search {
            scaled: &unexplained,
            d,
            q,
            windows,
        };
        let Some((score, x, matches)) = search.best() else {
            continue;
        };
        if score < WEAK * *first_score.get_or_insert(score) {
            continue;
        }
        let members = search.occurrences(&x, &matches);
        let (margin, average, extent) = {
            let margin = q / 4;
            let average = Average::of(&unexplained, d, &members, q, margin);
            match average.extent() {
                // Reaching one end of the span and not the other: the
                // window caught the motif off centre (its matches spaced
                // about as it recurs), and the motif goes on past that end.
                Some((first, last)) if (first == 0) != (last + 1 == q + 2 * margin) => {
                    let wider = Average::of(&unexplained, d, &members, q, q);
                    let extent = wider.extent();
                    (q, wider, extent)
                }
                extent => (margin, average, extent),
            }
        };
        let span = q + 2 * margin;
        // What this pick takes, as span indices: the motif, or the whole
        // window where nothing stands out.
        let (lo, hi) = extent.unwrap_or((margin, margin + q - 1));
        for w in &members {
            let frames = &mut unexplained[w.sequence];
            let end = (((w.first + hi).saturating_sub(margin) + 1) * d).min(frames.len());
            let from = ((w.first + lo).saturating_sub(margin) * d).min(end);
            frames[from..end].fill(0.0);
        }
        let Some((first, last)) = extent else {
            continue;
        };
        let delimited = first > 0 && last + 1 < span;
        let (start, length) = if delimited || last + 1 - first <= q {
            (first, last + 1 - first)
        } else {
            let energy = |a: usize| (a..a + q).map(|i| average.norm(i).powi(2)).sum::<f64>();
            let start = (first..=last + 1 - q)
                .max_by(|&a, &b| energy(a).total_cmp(&energy(b)))
                .unwrap_or(first);
            (start, q)
        };
        picks[p] = Some(average.mean[start * d..(start + length) * d].to_vec());
    }
    picks
}

#[cfg(test)]
mod tests {
    use super::recurring;
    use crate::synth::{align, SplitMix};

    /// An untapered motif of `q` frames: white noise smoothed by a
    /// Gaussian of a sixth of its length, frame-major.
    fn motif(rng: &mut SplitMix, q: usize, d: usize) -> Vec<f64> {
        let sigma = q as f64 / 6.0;
        let margin = (3.0 * sigma).ceil() as usize;
        let raw: Vec<f64> = (0..(q + 2 * margin) * d).map(|_| rng.normal()).collect();
        (0..q)
            .flat_map(|t| {
                let raw = &raw;
                (0..d).map(move |c| {
                    (0..q + 2 * margin)
                        .map(|j| {
                            let x = (j as f64 - (t + margin) as f64) / sigma;
                            (-0.5 * x * x).exp() * raw[j * d + c]
                        })
                        .sum::<f64>()
                        / sigma
                })
            })
            .collect()
    }

    /// `count` occurrences of each motif in a random order, at amplitudes
    /// 0.5-1, 5-40 quiet frames apart, with noise of standard deviation
    /// `noise`.
    fn recording(
        rng: &mut SplitMix,
        motifs: &[Vec<f64>],
        d: usize,
        count: usize,
        noise: f64,
    ) -> Vec<f64> {
        let mut order: Vec<usize> = (0..motifs.len()).flat_map(|m| vec![m; count]).collect();
        for i in (1..order.len()).rev() {
            order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let mut out = Vec::new();
        for m in order {
            let gap = 5 + (rng.next_u64() % 36) as usize;
            out.extend(std::iter::repeat_n(0.0, gap * d));
            let amplitude = rng.range(0.5, 1.0);
            out.extend(motifs[m].iter().map(|v| amplitude * v));
        }
        out.extend(std::iter::repeat_n(0.0, 20 * d));
        out.iter().map(|v| v + noise * rng.normal()).collect()
    }

    /// How alike `pick` and `motif` (frame-major) are at the best lag
    /// ([`align`]).
    fn similarity(pick: &[f64], motif: &[f64], d: usize) -> f64 {
        let columns = |w: &[f64]| w.chunks(d).map(<[f64]>::to_vec).collect::<Vec<_>>();
        align(&columns(motif), &columns(pick)).0
    }

    /// Whether a pick of `q` frames is a motif of `want` at its own length:
    /// within 15 % of it.
    fn about_its_length(q: usize, want: usize) -> bool {
        q.abs_diff(want) as f64 <= 0.15 * want as f64
    }

    /// Two motifs much shorter than the windows: each is picked once, at
    /// about its own length, not the first one again for every primitive.
    #[test]
    fn motifs_shorter_than_the_window_are_each_picked_once() {
        for seed in 1..=4 {
            let mut rng = SplitMix::new(seed);
            let d = 3;
            let motifs = [motif(&mut rng, 16, d), motif(&mut rng, 36, d)];
            let y = recording(&mut rng, &motifs, d, 8, 0.05);
            let picks = recurring(&[y], d, &[60, 60, 60]);
            let mut found = [false; 2];
            for pick in picks.iter().flatten() {
                let (best, s) = (0..2)
                    .map(|m| (m, similarity(pick, &motifs[m], d)))
                    .fold((0, f64::NEG_INFINITY), |b, c| if c.1 > b.1 { c } else { b });
                let (q, want) = (pick.len() / d, motifs[best].len() / d);
                assert!(
                    s > 0.9,
                    "seed {seed}: a pick of {q} frames is no motif ({s:.2})"
                );
                assert!(
                    !found[best],
                    "seed {seed}: the motif of {want} frames picked twice"
                );
                assert!(
                    about_its_length(q, want),
                    "seed {seed}: the motif of {want} frames picked at {q}"
                );
                found[best] = true;
            }
            assert_eq!(found, [true, true], "seed {seed}");
        }
    }

    /// A long motif whose best window starts inside it (the window is half
    /// as long again, the gaps short): the pick is still the whole motif.
    #[test]
    fn a_motif_caught_off_centre_is_picked_whole() {
        for seed in 1..=8 {
            let mut rng = SplitMix::new(seed);
            let d = 12;
            let motifs = [motif(&mut rng, 112, d)];
            let y = recording(&mut rng, &motifs, d, 7, 0.02);
            let picks = recurring(&[y], d, &[168]);
            let pick = picks[0].as_ref().expect("a pick");
            let q = pick.len() / d;
            assert!(about_its_length(q, 112), "seed {seed}: picked {q} frames");
            assert!(similarity(pick, &motifs[0], d) > 0.9, "seed {seed}");
        }
    }
}
