//! The state alternation works on (lengths, weights, every sequence's
//! activations) and its moves: one alternation (exact H-step, W-step), the
//! exact rescaling, and the changes selection tries (drop, merge, pad,
//! trim a primitive's span).

use super::train::{data_objective, TrainOptions, PAPER_GAP, PAPER_ROUNDS};
use super::wstep::{self, Loss, WProblem};
use crate::error::Result;
use crate::infer::encode::encode_near;
use crate::io::dictionary::Dictionary;

/// What alternation works on: the primitives' lengths, their weights in the
/// stride layout (`stride = max Q · D`), and every sequence's activations.
pub(super) struct State {
    pub(super) lengths: Vec<usize>,
    pub(super) w: Vec<f64>,
    pub(super) acts: Vec<Vec<f64>>,
}

impl State {
    /// One alternating iteration: the exact H-step for every sequence (the
    /// old activations kept where the new ones are not better, so nothing
    /// increases at solver tolerance), then the W-step. Returns the
    /// objective.
    pub(super) fn alternate(
        &mut self,
        scaled: &[Vec<f64>],
        d: usize,
        options: &TrainOptions,
        worst_gap: &mut f64,
    ) -> Result<f64> {
        let dict = Dictionary {
            channels: d,
            lengths: self.lengths.clone(),
            weights: self.w.clone(),
            names: vec![None; self.lengths.len()],
            channel_names: None,
            delta: None,
            scale: None,
            preprocessing: None,
            training: None,
        };
        for (acts, s) in self.acts.iter_mut().zip(scaled) {
            let enc = encode_near(&dict, s, None, options.delta, acts)?;
            if enc.certificate.objective <= data_objective(&dict, s, acts) {
                *acts = enc.activations;
            }
        }
        let seqs = wstep::unmasked(scaled, &self.acts);
        let problem = WProblem {
            channels: d,
            lengths: &self.lengths,
            sequences: &seqs,
            lambda: options.lambda,
            lambda_per_primitive: None,
            majorized: None,
            eta: options.eta,
            norm: options.norm,
        };
        Ok(match options.loss {
            Loss::Squared => {
                wstep::solve(&problem, &mut self.w, 1e-6, 2000);
                problem.objective(&self.w)
            }
            Loss::Paper => {
                let r = wstep::solve_paper(&problem, &mut self.w, PAPER_GAP, PAPER_ROUNDS);
                *worst_gap = worst_gap.max(r.step);
                problem.paper_objective(&self.w)
            }
        })
    }

    /// Scales each primitive down and its activations up by the same
    /// factor, as far as the box and coverage constraints allow. The
    /// reconstruction is unchanged and both the smoothness and the group
    /// norm shrink with the primitive, so this is an exact step along a
    /// direction alternation crawls: a primitive learned too large, used at
    /// low strength, would otherwise pay the group norm on its excess for
    /// many iterations.
    pub(super) fn rescale(&mut self, d: usize, sequences: &[Vec<f64>], delta: f64) {
        let stride = self.stride(d);
        for p in 0..self.lengths.len() {
            // The smallest factor c ≤ 1 with a_p / c feasible everywhere.
            let mut c = 0.0f64;
            for (a, s) in self.acts.iter().zip(sequences) {
                let frames = s.len() / d;
                let offsets = activation_offsets(&self.lengths, frames);
                let coverage = |k: usize, t: usize| -> f64 {
                    // Σ_q a_k(t − q): onsets t − Q_k + 1 ..= t, indices t ..= t + Q_k − 1.
                    let q = self.lengths[k];
                    a[offsets[k] + t..offsets[k] + t + q].iter().sum()
                };
                let own = &a[offsets[p]..offsets[p] + frames + self.lengths[p] - 1];
                c = c.max(own.iter().copied().fold(0.0, f64::max));
                for t in 0..frames {
                    let mine = coverage(p, t);
                    if mine > 0.0 {
                        let others: f64 = (0..self.lengths.len())
                            .filter(|&k| k != p)
                            .map(|k| coverage(k, t))
                            .sum();
                        let room = delta - others;
                        c = c.max(if room > 0.0 { mine / room } else { 1.0 });
                    }
                }
            }
            // Below 1 by a margin only: a factor of 1 − ε buys nothing and
            // would let rounding push an activation past its bound.
            if c > 0.0 && c < 1.0 - 1e-9 {
                for v in &mut self.w[p * stride..p * stride + self.lengths[p] * d] {
                    *v *= c;
                }
                for (a, s) in self.acts.iter_mut().zip(sequences) {
                    let frames = s.len() / d;
                    let offset = activation_offsets(&self.lengths, frames)[p];
                    for v in &mut a[offset..offset + frames + self.lengths[p] - 1] {
                        *v = (*v / c).min(1.0);
                    }
                }
            }
        }
    }

    /// The strength of `p`'s second strongest occurrence (0 if it has
    /// fewer than two): occurrences are sums of its activations over onsets
    /// within a tenth of its length of one onset, taken strongest first,
    /// each at least its length from those before, over every sequence. The
    /// second, because a primitive describes a motion that recurs: one
    /// strong occurrence (at a sequence's edge, say) with weak ones
    /// elsewhere is a patch.
    pub(super) fn second_occurrence(&self, p: usize, d: usize, sequences: &[Vec<f64>]) -> f64 {
        let q = self.lengths[p];
        let radius = q / 10;
        // (sequence, onset index, strength) of every onset's neighbourhood.
        let mut sums: Vec<(usize, usize, f64)> = Vec::new();
        for (k, (a, s)) in self.acts.iter().zip(sequences).enumerate() {
            let frames = s.len() / d;
            let offset = activation_offsets(&self.lengths, frames)[p];
            let own = &a[offset..offset + frames + q - 1];
            let mut sum: f64 = own.iter().take(radius).sum();
            for i in 0..own.len() {
                if i + radius < own.len() {
                    sum += own[i + radius];
                }
                if i > radius {
                    sum -= own[i - radius - 1];
                }
                if sum > 0.0 {
                    sums.push((k, i, sum));
                }
            }
        }
        sums.sort_by(|a, b| b.2.total_cmp(&a.2));
        let Some(&(k, i, _)) = sums.first() else {
            return 0.0;
        };
        sums.iter()
            .find(|&&(j, u, _)| j != k || u.abs_diff(i) >= q)
            .map_or(0.0, |s| s.2)
    }

    /// The primitive `p` occurs with, if any, and where: the other primitive
    /// whose occurrences hold at least half of `p`'s activation mass, and
    /// for each onset offset (`p`'s onset minus the other's) the share of
    /// the other's mass that `p` adds there. Co-occurrence is counted as
    /// `min(a_p(s), a_other(s − offset))` over onsets whose occurrences
    /// overlap or touch; a piece of a split primitive sits at one offset, a
    /// short primitive patching a longer one at several.
    pub(super) fn partner(
        &self,
        p: usize,
        sequences: &[Vec<f64>],
        d: usize,
    ) -> Option<(usize, Vec<(isize, f64)>)> {
        let count = self.lengths.len();
        let mut mass = vec![0.0; count];
        let mut histograms: Vec<std::collections::BTreeMap<isize, f64>> =
            vec![Default::default(); count];
        for (a, s) in self.acts.iter().zip(sequences) {
            let frames = s.len() / d;
            let offsets = activation_offsets(&self.lengths, frames);
            let onsets = |k: usize| {
                let q = self.lengths[k];
                a[offsets[k]..offsets[k] + frames + q - 1]
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| **v > 0.0)
                    .map(move |(i, v)| (i as isize - (q as isize - 1), *v))
            };
            for (k, m) in mass.iter_mut().enumerate() {
                *m += onsets(k).map(|(_, v)| v).sum::<f64>();
            }
            for (sp, ap) in onsets(p) {
                for other in (0..count).filter(|&k| k != p) {
                    let reach = (self.lengths[other] + self.lengths[p]) as isize;
                    for (so, ao) in onsets(other) {
                        if (sp - so).abs() <= reach {
                            *histograms[other].entry(sp - so).or_default() += ap.min(ao);
                        }
                    }
                }
            }
        }
        let (other, h) = histograms
            .into_iter()
            .enumerate()
            .filter(|(k, _)| *k != p)
            .max_by(|a, b| {
                a.1.values()
                    .sum::<f64>()
                    .total_cmp(&b.1.values().sum::<f64>())
            })?;
        let shared: f64 = h.values().sum();
        if !(mass[p] > 0.0 && shared >= 0.5 * mass[p] && mass[other] > 0.0) {
            return None;
        }
        // Around the strongest offset only (not the overlaps with the
        // neighbouring occurrences), where the share is real.
        let (&centre, _) = h.iter().max_by(|a, b| a.1.total_cmp(b.1))?;
        let reach = self.lengths[p].max(self.lengths[other].div_ceil(4)) as isize;
        let near: Vec<(isize, f64)> = h
            .into_iter()
            .filter(|&(offset, _)| (offset - centre).abs() <= reach)
            .collect();
        let total: f64 = near.iter().map(|o| o.1).sum();
        let placed = near
            .into_iter()
            .filter(|&(_, m)| m >= 0.05 * total)
            .map(|(offset, m)| (offset, m / mass[other]))
            .collect();
        Some((other, placed))
    }

    /// This state with `p` merged into `other`: one primitive whose columns
    /// are `other`'s plus, at each offset of `placed`, `p`'s times its
    /// share (a tenth of the longer one's length of zeros at either end, as
    /// the pieces may have lost theirs), and no activations (the longer
    /// primitive's coverage may not admit the old ones).
    pub(super) fn merged(
        &self,
        p: usize,
        other: usize,
        placed: &[(isize, f64)],
        sequences: &[Vec<f64>],
        d: usize,
    ) -> State {
        let mut out = self.without(p, sequences, d);
        let at = if other > p { other - 1 } else { other };
        let pad = self.lengths[other].max(self.lengths[p]).div_ceil(10) as isize;
        let lowest = placed.iter().map(|o| o.0).min().unwrap_or(0);
        let highest = placed.iter().map(|o| o.0).max().unwrap_or(0);
        let start = lowest.min(0) - pad;
        let end = (self.lengths[other] as isize).max(highest + self.lengths[p] as isize) + pad;
        let spans: Vec<Span> = (0..out.lengths.len())
            .map(|k| Span {
                primitive: k,
                first: if k == at { start } else { 0 },
                length: if k == at {
                    (end - start) as usize
                } else {
                    out.lengths[k]
                },
            })
            .collect();
        out.respan(d, sequences, &spans);
        let (old_stride, new_stride) = (self.stride(d), out.stride(d));
        for &(offset, share) in placed {
            for q in 0..self.lengths[p] {
                let j = (offset - start) as usize + q;
                for c in 0..d {
                    out.w[at * new_stride + j * d + c] +=
                        share * self.w[p * old_stride + q * d + c];
                }
            }
        }
        out.acts.iter_mut().flatten().for_each(|a| *a = 0.0);
        out
    }

    /// This state without primitive `p` (its weights and activations).
    pub(super) fn without(&self, p: usize, sequences: &[Vec<f64>], d: usize) -> State {
        let mut lengths = self.lengths.clone();
        lengths.remove(p);
        let stride = self.lengths.iter().copied().max().unwrap_or(1) * d;
        let new_stride = lengths.iter().copied().max().unwrap_or(1) * d;
        let mut w = vec![0.0; new_stride * lengths.len()];
        for (n, k) in (0..self.lengths.len()).filter(|&k| k != p).enumerate() {
            let q = self.lengths[k] * d;
            w[n * new_stride..n * new_stride + q]
                .copy_from_slice(&self.w[k * stride..k * stride + q]);
        }
        let acts = self
            .acts
            .iter()
            .zip(sequences)
            .map(|(a, s)| {
                let frames = s.len() / d;
                let offset = activation_offsets(&self.lengths, frames)[p];
                let count = frames + self.lengths[p] - 1;
                let mut kept = a[..offset].to_vec();
                kept.extend_from_slice(&a[offset + count..]);
                kept
            })
            .collect();
        State { lengths, w, acts }
    }

    /// Drops the all-zero leading and trailing columns of every primitive,
    /// and the primitives that are zero throughout: the weights are
    /// restrided to the new longest length and each sequence's activations
    /// moved to the onsets that give the same reconstruction (an onset whose
    /// visible part falls outside the sequence is dropped with its zero
    /// contribution).
    ///
    /// Why during training and not only at the end: a zero tail still counts
    /// against the coverage bound and would block the next occurrence.
    /// Dropping it changes no reconstruction, removes smoothness terms and
    /// loosens the coverage constraints, so the objective cannot increase.
    pub(super) fn drop_zero_ends(&mut self, d: usize, sequences: &[Vec<f64>]) {
        let stride = self.stride(d);
        let column = |p: usize, k: usize| &self.w[p * stride + k * d..p * stride + (k + 1) * d];
        let spans: Vec<Span> = self
            .lengths
            .iter()
            .enumerate()
            .filter_map(|(p, &q)| {
                let nonzero = |k: &usize| column(p, *k).iter().any(|&v| v != 0.0);
                let first = (0..q).find(nonzero)?;
                let last = (0..q).rev().find(nonzero)?;
                Some(Span {
                    primitive: p,
                    first: first as isize,
                    length: last - first + 1,
                })
            })
            .collect();
        let unchanged = spans.len() == self.lengths.len()
            && spans
                .iter()
                .all(|s| s.first == 0 && s.length == self.lengths[s.primitive]);
        if !unchanged {
            self.respan(d, sequences, &spans);
        }
    }

    /// Every primitive with `pad` zero columns added at either end (room to
    /// grow back into, for a trial move) and no activations: the padded
    /// coverage constraints are tighter, so the old ones might not be
    /// feasible.
    pub(super) fn padded(&self, d: usize, sequences: &[Vec<f64>], pad: usize) -> State {
        // No primitive grows longer than the longest sequence: it could not
        // occur once whole.
        let cap = sequences
            .iter()
            .map(|s| s.len() / d.max(1))
            .max()
            .unwrap_or(0);
        let spans: Vec<Span> = (0..self.lengths.len())
            .map(|p| {
                let q = self.lengths[p];
                let grow = cap.saturating_sub(q).min(2 * pad);
                Span {
                    primitive: p,
                    first: -((grow / 2) as isize),
                    length: q + grow,
                }
            })
            .collect();
        let mut out = State {
            lengths: self.lengths.clone(),
            w: self.w.clone(),
            acts: self.acts.clone(),
        };
        out.respan(d, sequences, &spans);
        // Zero activations are feasible, so the next H-step replaces them.
        out.acts.iter_mut().flatten().for_each(|a| *a = 0.0);
        out
    }

    pub(super) fn stride(&self, d: usize) -> usize {
        self.lengths.iter().copied().max().unwrap_or(1) * d
    }

    /// Keeps the primitives of `spans` (in order), each as the old columns
    /// `first .. first + length` (zero where outside the old primitive),
    /// and moves every activation to the onset that keeps its
    /// reconstruction: old onset `s` becomes `s + first`.
    pub(super) fn respan(&mut self, d: usize, sequences: &[Vec<f64>], spans: &[Span]) {
        let stride = self.stride(d);
        let new_lengths: Vec<usize> = spans.iter().map(|s| s.length).collect();
        let new_stride = new_lengths.iter().copied().max().unwrap_or(1) * d;
        let mut new_w = vec![0.0; new_stride * new_lengths.len()];
        for (n, span) in spans.iter().enumerate() {
            let q_old = self.lengths[span.primitive] as isize;
            for j in 0..span.length {
                let k = j as isize + span.first;
                if (0..q_old).contains(&k) {
                    let from = span.primitive * stride + k as usize * d;
                    let to = n * new_stride + j * d;
                    new_w[to..to + d].copy_from_slice(&self.w[from..from + d]);
                }
            }
        }
        for (a, s) in self.acts.iter_mut().zip(sequences) {
            let frames = s.len() / d;
            let offsets = activation_offsets(&self.lengths, frames);
            let mut moved = Vec::with_capacity(new_lengths.iter().map(|q| frames + q - 1).sum());
            for span in spans {
                let q_old = self.lengths[span.primitive];
                let count = (frames + q_old - 1) as isize;
                for s_new in -(span.length as isize - 1)..frames as isize {
                    // Index of old onset s_new − first (index = onset + Q − 1).
                    let i_old = s_new - span.first + q_old as isize - 1;
                    moved.push(if (0..count).contains(&i_old) {
                        a[offsets[span.primitive] + i_old as usize]
                    } else {
                        0.0
                    });
                }
            }
            *a = moved;
        }
        self.lengths = new_lengths;
        self.w = new_w;
    }
}

/// Index of each primitive's first activation in a sequence of `frames`
/// (the layout of `Primitives::activation_index`).
pub(super) fn activation_offsets(lengths: &[usize], frames: usize) -> Vec<usize> {
    lengths
        .iter()
        .scan(0, |o, &q| {
            let at = *o;
            *o += frames + q - 1;
            Some(at)
        })
        .collect()
}

/// Which columns of a primitive a [`State::respan`] keeps.
pub(super) struct Span {
    pub(super) primitive: usize,
    pub(super) first: isize,
    pub(super) length: usize,
}
