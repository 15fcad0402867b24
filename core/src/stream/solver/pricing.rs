//! Pricing: which activation on a bound enters the free set. Stored
//! gradients (exact when last computed, plus the new frames' data terms)
//! pick the candidates, each verified exactly before it enters; a rotation
//! renews a share of them every frame.

use super::{slot, FewItems, Solver, CANDIDATES, OPTIMALITY};

// The encoder's shape (channels, primitives, length, window, free set,
// held frames): Rust repeats const parameters on every impl block.
/// Most activations one pricing pass frees.
pub(super) const ENTER: usize = 4;

/// The activations a pricing pass frees, worst estimate first.
#[derive(Default)]
pub(super) struct Entering {
    pub len: usize,
    pub items: [(usize, i64); ENTER],
}

impl Entering {
    fn push(&mut self, p: usize, s: i64) {
        if self.len < ENTER {
            self.items[self.len] = (p, s);
            self.len += 1;
        }
    }
}

impl<
        const D: usize,
        const P: usize,
        const Q: usize,
        const N: usize,
        const F: usize,
        const H: usize,
    > Solver<'_, D, P, Q, N, F, H>
{
    /// The optimality tolerance of `a_p(s)`'s gradient: [`OPTIMALITY`]
    /// times its curvature over the frames seen (so that its optimal move
    /// is below [`OPTIMALITY`] in strength), at least [`OPTIMALITY`]² of
    /// the whole primitive's.
    #[inline(never)]
    pub(super) fn tolerance(&self, p: usize, s: i64) -> f32 {
        let q0 = (self.horizon.first - s).max(0);
        let q1 = (self.horizon.now - s).min(self.prims.length(p) as i64 - 1);
        let whole = self.norms[p] * self.norms[p];
        let floor = OPTIMALITY * OPTIMALITY * whole;
        if q1 < q0 {
            return floor;
        }
        let energy = &self.energies[p];
        let before = |q: i64| if q > 0 { energy[q as usize - 1] } else { 0.0 };
        let seen = if self.all_observed(s + q0, s + q1) {
            energy[q1 as usize] - before(q0)
        } else {
            // The energy of the observed lags alone: the curvature the
            // free set's stationarity is judged by once it enters (a
            // smaller tolerance here would free what is already optimal
            // there, and cycle).
            (q0..=q1)
                .filter(|&q| self.rings.observed[slot::<N>(s + q)])
                .map(|q| energy[q as usize] - before(q))
                .sum()
        };
        (self.horizon.optimality * seen).max(floor)
    }

    /// The largest `‖W_p‖²`: the scale of gradients and multipliers.
    pub(super) fn scale(&self) -> f32 {
        let mut s = 0.0f32;
        for p in 0..self.prims.count() {
            s = s.max(self.norms[p] * self.norms[p]);
        }
        s
    }

    /// How far `a_p(s)` (on a bound) is from optimal by its stored
    /// gradient and the held frames' multipliers (`cumulative`: their
    /// prefix sums over frames from `lo`); positive when it should move.
    #[inline]
    pub(super) fn violation(&self, p: usize, s: i64, held: Option<(i64, i64)>) -> f32 {
        let k = slot::<N>(s);
        let sign = if self.rings.activations[p][k] == 0.0 {
            -1.0
        } else {
            1.0
        };
        let multiplier = match held {
            Some((lo, hi)) => {
                let cumulative = |t: i64| {
                    if t < lo {
                        0.0
                    } else {
                        self.scratch[slot::<N>(t.min(hi))]
                    }
                };
                let q = self.prims.length(p) as i64;
                cumulative(s + q - 1) - cumulative(s - 1)
            }
            None => 0.0,
        };
        sign * (self.rings.gradients[p][k] + multiplier)
    }

    /// The activations on a bound whose exact gradients most violate
    /// optimality, at most [`ENTER`] (one if `single`): empty when no
    /// stored gradient violates (every one exact first, with `certify`),
    /// `Err(())` when the exact-gradient budget ran out before every
    /// candidate was verified. A `refused` activation that
    /// [`FewItems::excuses`] does not count.
    #[inline(never)]
    pub(super) fn price(
        &mut self,
        exact_budget: &mut usize,
        certify: bool,
        refused: &FewItems,
        single: bool,
    ) -> Result<Entering, ()> {
        let most = if single { 1 } else { ENTER };
        // The held frames' multipliers summed over each support, by prefix
        // sums over the frames the live activations cover.
        let lo = self.horizon.oldest();
        let hi = self.horizon.now + self.prims.max_length() as i64 - 1;
        let held = (self.set.held_len > 0).then_some((lo, hi));
        if held.is_some() {
            for t in lo..=hi {
                self.scratch[slot::<N>(t)] = 0.0;
            }
            for k in 0..self.set.held_len {
                self.scratch[slot::<N>(self.set.held[k])] += self.set.multipliers[k];
            }
            let mut sum = 0.0;
            for t in lo..=hi {
                sum += self.scratch[slot::<N>(t)];
                self.scratch[slot::<N>(t)] = sum;
            }
        }
        if certify {
            self.renew_all();
        }
        let mut floor = [0.0f32; P];
        for (p, f) in floor.iter_mut().enumerate().take(self.prims.count()) {
            *f = OPTIMALITY * OPTIMALITY * self.norms[p] * self.norms[p];
        }
        loop {
            // The worst violations by stored gradient: verified exactly
            // (unless just computed) before one enters.
            let mut candidates = [(0.0f32, 0usize, 0i64); CANDIDATES];
            let mut found = 0;
            let mut overflow = false;
            for p in 0..self.prims.count() {
                let q = self.prims.length(p);
                // The live onsets, counted in `usize` (see
                // `constrained_offsets`).
                let oldest = self.horizon.oldest_live(q);
                let count = (self.horizon.now - oldest + 1).max(0) as usize;
                let mut k = slot::<N>(oldest);
                for i in 0..count {
                    let at = k;
                    k = (k + 1) & (N - 1);
                    let x = self.rings.activations[p][at];
                    if self.rings.member[p][at] != 0 || (x != 0.0 && x != 1.0) {
                        // Free, or strictly inside the box but not free
                        // (the free set was full): it stays where it is.
                        continue;
                    }
                    let s = oldest + i as i64;
                    let violation = self.violation(p, s, held);
                    // The cheap test first: no tolerance is below the floor.
                    if violation <= floor[p] {
                        continue;
                    }
                    // Below the worst candidate once one was left out: its
                    // tolerance would change nothing.
                    if overflow && violation <= candidates[CANDIDATES - 1].0 {
                        continue;
                    }
                    let tolerance = self.tolerance(p, s);
                    if violation <= tolerance || refused.excuses(p, s, violation, tolerance) {
                        continue;
                    }
                    if found < CANDIDATES {
                        found += 1;
                    } else if violation <= candidates[CANDIDATES - 1].0 {
                        overflow = true;
                        continue;
                    } else {
                        overflow = true;
                    }
                    let mut at = found - 1;
                    while at > 0 && candidates[at - 1].0 < violation {
                        candidates[at] = candidates[at - 1];
                        at -= 1;
                    }
                    candidates[at] = (violation, p, s);
                }
            }
            let mut entering = Entering::default();
            if found == 0 {
                return Ok(entering);
            }
            if certify {
                // Every gradient is exact: the worst enter.
                for &(_, p, s) in candidates[..found].iter().take(most) {
                    entering.push(p, s);
                }
                return Ok(entering);
            }
            for &(_, p, s) in &candidates[..found] {
                if entering.len == most {
                    break;
                }
                if *exact_budget == 0 {
                    return if entering.len > 0 {
                        Ok(entering)
                    } else {
                        Err(())
                    };
                }
                *exact_budget -= 1;
                self.counters.exact_gradients += 1;
                self.flush_residuals();
                self.rings.gradients[p][slot::<N>(s)] = self.exact_gradient(p, s);
                let violation = self.violation(p, s, held);
                let tolerance = self.tolerance(p, s);
                if violation > tolerance && !refused.excuses(p, s, violation, tolerance) {
                    entering.push(p, s);
                }
            }
            if entering.len > 0 || !overflow {
                return Ok(entering);
            }
        }
    }

    /// Every live activation on a bound gets its exact gradient.
    #[inline(never)]
    pub(super) fn renew_all(&mut self) {
        self.flush_residuals();
        for p in 0..self.prims.count() {
            let q = self.prims.length(p);
            for s in self.horizon.oldest()..=self.horizon.now {
                let k = slot::<N>(s);
                if self.horizon.live(q, s) && self.rings.member[p][k] == 0 {
                    self.rings.gradients[p][k] = self.exact_gradient(p, s);
                    self.counters.exact_gradients += 1;
                }
            }
        }
    }

    /// Recomputes exactly the gradients of `count` live activations on a
    /// bound, going on from `cursor` (a position among the live onsets,
    /// primitive-major), so that every stored gradient is at most a few
    /// frames old.
    #[inline(never)]
    pub(crate) fn rotate(&mut self, count: usize, cursor: &mut usize) {
        let span = (self.horizon.latency + 1) as usize;
        let total = span * self.prims.count();
        if total == 0 {
            return;
        }
        self.flush_residuals();
        let mut done = 0;
        for _ in 0..total {
            if done >= count {
                break;
            }
            *cursor = (*cursor + 1) % total;
            let p = *cursor / span;
            let s = self.horizon.oldest() + (*cursor % span) as i64;
            let q = self.prims.length(p);
            let k = slot::<N>(s);
            if !self.horizon.live(q, s) || self.rings.member[p][k] != 0 {
                continue;
            }
            self.rings.gradients[p][k] = self.exact_gradient(p, s);
            self.counters.exact_gradients += 1;
            done += 1;
        }
    }

    /// A bound on how far the window's objective is above its optimum,
    /// from the stored gradients (exact ones make it a certificate): the
    /// gap of the Lagrangian's linearisation, the held frames' multipliers
    /// (those of the right sign) on the coverage and the box `[0, 1]` kept.
    /// For any feasible `y`, `f(y) ≥ f(x) + g·(y − x) ≥ f(x) + r·y − μ·δ −
    /// g·x` with `r = g + Aᵀμ`, and `r·y ≥ Σ min(0, r)` over the box, so
    /// `f(x) − f* ≤ Σ (r x − min(0, r)) + Σ μ (δ − c)`.
    // Cold: once a frame, and only when certifying; kept small for a
    // device's flash.
    #[cold]
    #[inline(never)]
    pub(crate) fn window_gap(&self) -> f32 {
        let oldest = self.horizon.oldest();
        let mut gap = 0.0f32;
        // Held frames as offsets from the oldest live onset, in `usize`
        // (see `constrained_offsets`); pruned ones are not older.
        let mut held = [(0usize, 0.0f32); H];
        for (k, h) in held.iter_mut().enumerate().take(self.set.held_len) {
            let t = self.set.held[k];
            let mu = self.set.multipliers[k].max(0.0);
            *h = ((t - oldest).max(0) as usize, mu);
            gap += mu * (self.horizon.delta - self.rings.coverage[slot::<N>(t)]).max(0.0);
        }
        let held = &held[..self.set.held_len];
        for p in 0..self.prims.count() {
            let q = self.prims.length(p);
            let first = self.horizon.oldest_live(q);
            let count = (self.horizon.now - first + 1).max(0) as usize;
            let skip = (first - oldest) as usize;
            let mut k = slot::<N>(first);
            for i in skip..skip + count {
                let mut r = self.rings.gradients[p][k];
                for &(t, mu) in held {
                    if i <= t && t < i + q {
                        r += mu;
                    }
                }
                gap += r * self.rings.activations[p][k] - r.min(0.0);
                k = (k + 1) & (N - 1);
            }
        }
        gap
    }
}
