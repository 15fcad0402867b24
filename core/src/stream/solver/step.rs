//! One iteration's step: the working set's equality-constrained problem
//! solved exactly (Cholesky of the free set's Hessian, the held frames
//! through their Schur complement, one refinement step), then the exact
//! line minimum as far as the box and the coverage allow, and the
//! constraint that blocked added to the working set.

// Dense linear algebra over index ranges reads as the formulas do.
#![allow(clippy::needless_range_loop)]

use super::{
    slot, Block, Moves, Solver, Target, COVERAGE_ROUNDING, DEPENDENT, RELATIVE_ROUNDING, RIDGE,
    ROUNDING_MOVE,
};

/// The least squared distance of a held frame's row of `A` (0 or 1 for
/// each free activation) from the span of the other held rows that counts
/// as independent: rows of integers that differ are at least about
/// `1 / H` apart, and their Gram matrix's rounding is far below this.
const STRUCTURAL: f32 = 1e-2;

// The encoder's shape (channels, primitives, length, window, free set,
// held frames): Rust repeats const parameters on every impl block.
impl<
        const D: usize,
        const P: usize,
        const Q: usize,
        const N: usize,
        const F: usize,
        const H: usize,
    > Solver<'_, D, P, Q, N, F, H>
{
    /// `a_k`, the indicator over the free set of the activations covering
    /// held frame `k`.
    pub(super) fn held_row(&self, k: usize, out: &mut [f32; F]) -> bool {
        let t = self.set.held[k];
        let mut covered = false;
        for m in 0..self.set.len {
            let c = self.covers(self.set.items[m], t);
            covered |= c;
            out[m] = if c { 1.0 } else { 0.0 };
        }
        covered
    }

    /// Factors the held frames' Schur complement `S = A K⁻¹ Aᵀ` in place.
    /// A held frame whose row depends on the others' (no free activation
    /// tells them apart, or none covers it) is released: the others hold
    /// it where it is.
    #[inline(never)]
    pub(super) fn factorize_held(&mut self) {
        let n = self.set.len;
        let mut k = 0;
        let mut y = [0.0f32; F];
        while k < self.set.held_len {
            let covered = self.held_row(k, &mut y);
            self.set.solve(&mut y);
            // Row k of S, then of its Cholesky factor.
            for l in 0..=k {
                let tl = self.set.held[l];
                let mut v = 0.0;
                for m in 0..n {
                    if self.covers(self.set.items[m], tl) {
                        v += y[m];
                    }
                }
                self.set.schur[k][l] = v;
            }
            let diagonal = self.set.schur[k][k];
            let s = &mut self.set.schur;
            for l in 0..k {
                let mut v = s[k][l];
                for j in 0..l {
                    v -= s[k][j] * s[l][j];
                }
                s[k][l] = v / s[l][l];
            }
            let mut v = s[k][k];
            for j in 0..k {
                v -= s[k][j] * s[k][j];
            }
            // A small pivot relative to the diagonal is dependence only if
            // the rows are: over activations of nearly no curvature (frames
            // missing) `K⁻¹` inflates the diagonal, and a row released as
            // dependent that is not blocks the next step at once, for ever.
            let kept = covered
                && v > 0.0
                && v.is_finite()
                && (v > DEPENDENT * diagonal || self.gram_factor(k + 1));
            if kept {
                let s = &mut self.set.schur;
                s[k][k] = libm::sqrtf(v);
                k += 1;
                continue;
            }
            // Dependent: release it; the last held frame takes its place.
            self.counters.released += 1;
            let t = self.set.held[k];
            self.rings.held[slot::<N>(t)] = false;
            self.set.held_len -= 1;
            let last = self.set.held_len;
            self.set.held[k] = self.set.held[last];
        }
    }

    /// Factors the Gram matrix `A Aᵀ` of the first `rows` held frames' rows
    /// of `A` (its entries count the free activations covering both frames,
    /// exact in `f32`); `false` if a row is within [`STRUCTURAL`] of the
    /// others' span. The factor lives in the strictly upper triangle of the
    /// Schur complement's array (its lower one holds that factor) and its
    /// pivots in `multiplier_correction` (written afresh by the step's
    /// refinement).
    #[inline(never)]
    fn gram_factor(&mut self, rows: usize) -> bool {
        let n = self.set.len;
        for i in 0..rows {
            let ti = self.set.held[i];
            for j in 0..=i {
                let tj = self.set.held[j];
                let mut v = 0.0f32;
                for m in 0..n {
                    let it = self.set.items[m];
                    if self.covers(it, ti) && self.covers(it, tj) {
                        v += 1.0;
                    }
                }
                let s = &self.set.schur;
                for l in 0..j {
                    v -= s[l][i] * s[l][j];
                }
                if i == j {
                    if v < STRUCTURAL {
                        return false;
                    }
                    self.set.multiplier_correction[i] = libm::sqrtf(v);
                } else {
                    self.set.schur[j][i] = v / self.set.multiplier_correction[j];
                }
            }
        }
        true
    }

    /// Solves the working set's KKT system `[K Aᵀ; A 0] [x; λ] = [b; c]`
    /// with the factors of `factorize` and `factorize_held`; `b` in `rhs`.
    pub(super) fn kkt_solve(&mut self, c: &[f32; H], out: Target) {
        let n = self.set.len;
        let h = self.set.held_len;
        let mut x = self.set.rhs;
        self.set.solve(&mut x);
        let mut lambda = [0.0f32; H];
        for k in 0..h {
            let t = self.set.held[k];
            let mut v = -c[k];
            for m in 0..n {
                if self.covers(self.set.items[m], t) {
                    v += x[m];
                }
            }
            lambda[k] = v;
        }
        // S λ = A x₀ − c, then x = x₀ − K⁻¹ Aᵀ λ.
        let s = &self.set.schur;
        for i in 0..h {
            let mut v = lambda[i];
            for k in 0..i {
                v -= s[i][k] * lambda[k];
            }
            lambda[i] = v / s[i][i];
        }
        for i in (0..h).rev() {
            let mut v = lambda[i];
            for k in i + 1..h {
                v -= s[k][i] * lambda[k];
            }
            lambda[i] = v / s[i][i];
        }
        if h > 0 {
            let mut w = [0.0f32; F];
            for m in 0..n {
                let it = self.set.items[m];
                for k in 0..h {
                    if self.covers(it, self.set.held[k]) {
                        w[m] += lambda[k];
                    }
                }
            }
            self.set.solve(&mut w);
            for m in 0..n {
                x[m] -= w[m];
            }
        }
        match out {
            Target::Step => {
                self.set.direction = x;
                self.set.multipliers = lambda;
            }
            Target::Correction => {
                self.set.correction = x;
                self.set.multiplier_correction = lambda;
            }
        }
    }

    /// The working set's step `d` (towards its optimum) and multipliers,
    /// refined once against the unridged system; `false` if the system
    /// will not factor.
    #[inline(never)]
    pub(super) fn newton_step(&mut self) -> bool {
        self.counters.steps += 1;
        let n = self.set.len;
        let mut largest = 0.0f32;
        for m in 0..n {
            largest = largest.max(self.set.h(m, m));
        }
        let mut ridge = RIDGE * largest.max(f32::MIN_POSITIVE);
        let mut factored = false;
        for _ in 0..4 {
            if self.set.factorize(ridge) {
                self.factorize_held();
                factored = true;
                break;
            }
            ridge *= 100.0;
        }
        if !factored {
            return false;
        }
        for m in 0..n {
            self.set.rhs[m] = -self.set.gradient[m];
        }
        self.kkt_solve(&[0.0; H], Target::Step);
        // One step of refinement: the residual of the unridged system.
        let h = self.set.held_len;
        for m in 0..n {
            let mut v = -self.set.gradient[m] - self.set.h_times(m, &self.set.direction);
            let it = self.set.items[m];
            for k in 0..h {
                if self.covers(it, self.set.held[k]) {
                    v -= self.set.multipliers[k];
                }
            }
            self.set.rhs[m] = v;
        }
        let mut c = [0.0f32; H];
        for (k, ck) in c.iter_mut().enumerate().take(h) {
            let t = self.set.held[k];
            let mut v = 0.0;
            for m in 0..n {
                if self.covers(self.set.items[m], t) {
                    v -= self.set.direction[m];
                }
            }
            *ck = v;
        }
        self.kkt_solve(&c, Target::Correction);
        for m in 0..n {
            self.set.direction[m] += self.set.correction[m];
        }
        for k in 0..h {
            self.set.multipliers[k] += self.set.multiplier_correction[k];
        }
        self.keep_held_coverage();
        true
    }

    /// The step keeps the held frames' coverage only up to the solve's
    /// error, which `K⁻¹` inflates where the free set is ill-conditioned
    /// (frames missing: curvatures down to 1e-8 of the largest), to more
    /// than the moves' rounding: that error is projected out of the step
    /// with the well-conditioned `A Aᵀ`, `d ← d − Aᵀ (A Aᵀ)⁻¹ A d`.
    #[inline(never)]
    fn keep_held_coverage(&mut self) {
        let n = self.set.len;
        let h = self.set.held_len;
        let mut largest_move = 0.0f32;
        for m in 0..n {
            largest_move = largest_move.max(self.set.direction[m].abs());
        }
        let mut error = [0.0f32; H];
        let mut worst = 0.0f32;
        for (k, e) in error.iter_mut().enumerate().take(h) {
            let t = self.set.held[k];
            for m in 0..n {
                if self.covers(self.set.items[m], t) {
                    *e += self.set.direction[m];
                }
            }
            worst = worst.max(e.abs());
        }
        if worst <= RELATIVE_ROUNDING * largest_move || !self.gram_factor(h) {
            return;
        }
        // (A Aᵀ) y = A d by the factor L (L[i][j] at schur[j][i], i > j;
        // its diagonal in `multiplier_correction`).
        let s = &self.set.schur;
        let pivots = &self.set.multiplier_correction;
        for i in 0..h {
            for j in 0..i {
                error[i] -= s[j][i] * error[j];
            }
            error[i] /= pivots[i];
        }
        for i in (0..h).rev() {
            for j in i + 1..h {
                error[i] -= s[i][j] * error[j];
            }
            error[i] /= pivots[i];
        }
        for m in 0..n {
            let it = self.set.items[m];
            for (k, y) in error.iter().enumerate().take(h) {
                if self.covers(it, self.set.held[k]) {
                    self.set.direction[m] -= y;
                }
            }
        }
    }

    /// Steps along `direction` by the exact line minimum or as far as
    /// feasibility allows; returns what blocked (if anything) and whether
    /// anything moved.
    #[inline(never)]
    pub(super) fn line_step(&mut self) -> (Option<Block>, bool) {
        let n = self.set.len;
        let mut slope = 0.0f32;
        let mut curvature = 0.0f32;
        let mut largest_move = 0.0f32;
        for m in 0..n {
            let dm = self.set.direction[m];
            slope += self.set.gradient[m] * dm;
            curvature += dm * self.set.h_times(m, &self.set.direction);
            largest_move = largest_move.max(dm.abs());
        }
        if largest_move <= ROUNDING_MOVE || slope >= 0.0 {
            return (None, false);
        }
        let mut alpha = if curvature > 0.0 {
            -slope / curvature
        } else {
            f32::MAX
        };
        let mut block = None;
        // The box.
        for m in 0..n {
            let it = self.set.items[m];
            let x = self.rings.activation(it.p, it.s);
            let dm = self.set.direction[m];
            // An activation on its bound whose move out of the box is the
            // rounding of zero does not block (it stays there): an entrant
            // stationary at its bound once the frames it covers are held
            // would otherwise leave, and enter again, for ever.
            let outward = (x <= 0.0 && dm < 0.0) || (x >= 1.0 && dm > 0.0);
            if outward && dm.abs() <= RELATIVE_ROUNDING * largest_move {
                continue;
            }
            let (limit, bound) = if dm < 0.0 {
                (-x / dm, 0.0)
            } else if dm > 0.0 {
                ((1.0 - x) / dm, 1.0)
            } else {
                continue;
            };
            if limit < alpha {
                alpha = limit.max(0.0);
                block = Some(Block::Bound(m, bound));
            }
        }
        // The coverage, of the frames to come too.
        let (lo, hi) = self.span();
        self.coverage_changes(lo, hi, Moves::Step);
        let delta = self.horizon.bound();
        let slack = COVERAGE_ROUNDING * delta.max(1.0);
        // The solve's own error: the change of the frames it holds, which
        // is zero in exact arithmetic.
        let mut held_error = 0.0f32;
        for h in 0..self.set.held_len {
            held_error = held_error.max(self.scratch[slot::<N>(self.set.held[h])].abs());
        }
        let resolved = held_error.max(RELATIVE_ROUNDING * largest_move);
        let len = (hi - lo + 1).max(0) as usize;
        let (c0, c1) = self.constrained_offsets(lo, len);
        let mut k = slot::<N>(lo);
        for i in 0..len {
            let at = k;
            k = (k + 1) & (N - 1);
            let dc = self.scratch[at];
            // A change within the rounding of the moves or the solve's
            // error does not block either (what it leaves over δ,
            // `restore_coverage` gives back): a held frame's (within
            // `held_error` by its definition), or one whose row depends on
            // theirs, is that error (large where `K⁻¹` is, over frames
            // missing), and holding it (again) would be released as
            // dependent and block again, for ever.
            if dc <= resolved || i < c0 || i >= c1 {
                continue;
            }
            // A move that keeps the frame within δ up to rounding does not
            // block (a held frame's own change is rounding: its row is in
            // the step's equations; so is a dependent one's).
            let room = delta - self.rings.coverage[at];
            if alpha * dc <= room + slack {
                continue;
            }
            alpha = (room / dc).max(0.0);
            block = Some(Block::Frame(lo + i as i64));
        }
        if alpha == f32::MAX {
            // No curvature and nothing blocks: cannot happen with a bounded
            // box; treat as stationary.
            return (None, false);
        }
        // Move; the blocking activation lands exactly on its bound.
        for m in 0..n {
            let it = self.set.items[m];
            let x = self.rings.activation_mut(it.p, it.s);
            let old = *x;
            *x = match block {
                Some(Block::Bound(b, bound)) if b == m => bound,
                _ => (old + alpha * self.set.direction[m]).clamp(0.0, 1.0),
            };
            self.set.correction[m] = *x - old;
        }
        let over = self.apply_moves();
        self.last_alpha = alpha;
        if !over {
            // Nothing to give back (what `restore_coverage` leaves then).
            self.set.correction = [0.0; F];
        } else if self.restore_coverage(lo, hi) > ROUNDING_MOVE {
            // Off the working set's optimum: another step is needed.
            self.last_alpha = 0.0;
        }
        (block, alpha * largest_move > ROUNDING_MOVE)
    }

    /// The change of every frame's coverage in `lo ..= hi` (the free set's
    /// span) that the free set's moves make (see [`Moves`]), into `scratch`: a difference array over the
    /// supports' ends, summed once, rather than a move a frame of every
    /// support. A frame no moving support covers gets exactly 0 (not the
    /// rounding left over from a sum that cancels). The moves in
    /// `correction` are also added to the coverage ring in the same pass;
    /// then `true` if a frame of the span is left over δ (what
    /// [`Solver::restore_coverage`] gives back where it is constrained).
    #[inline(never)]
    pub(super) fn coverage_changes(&mut self, lo: i64, hi: i64, moves: Moves) -> bool {
        if lo > hi {
            return false;
        }
        // The frames' slots run from `lo`'s, wrapping at `N` (a span is at
        // most `N` frames: `Λ + max Q ≤ N`).
        let (start, len) = (slot::<N>(lo), ((hi - lo + 1) as usize).min(N));
        let first_run = len.min(N - start);
        self.scratch[start..start + first_run].fill(0.0);
        self.scratch[..len - first_run].fill(0.0);
        // Supports that start at each frame minus those that ended before
        // it: a frame with none left is untouched.
        let mut covering = [0i16; N];
        for m in 0..self.set.len {
            let d = match moves {
                Moves::Step => self.set.direction[m],
                Moves::Correction => self.set.correction[m],
            };
            if d == 0.0 {
                continue;
            }
            let it = self.set.items[m];
            let (a, b) = (slot::<N>(it.s), slot::<N>(self.end(it) + 1));
            self.scratch[a] += d;
            covering[a] += 1;
            if self.end(it) < hi {
                self.scratch[b] -= d;
                covering[b] -= 1;
            }
        }
        let (mut sum, mut count) = (0.0f32, 0i16);
        let apply = matches!(moves, Moves::Correction);
        // The largest coverage of the span's frames, constrained or not:
        // above δ, `restore_coverage` looks at the constrained ones.
        let mut largest = f32::MIN;
        let mut k = start;
        for _ in 0..len {
            sum += self.scratch[k];
            count += covering[k];
            if count == 0 {
                // Exactly: no rounding residue of the supports that ended.
                sum = 0.0;
            }
            self.scratch[k] = sum;
            if apply {
                let c = self.rings.coverage[k] + sum;
                self.rings.coverage[k] = c;
                if c > largest {
                    largest = c;
                }
            }
            k = (k + 1) & (N - 1);
        }
        let delta = self.horizon.bound();
        apply && largest - delta > COVERAGE_ROUNDING * delta.max(1.0)
    }

    /// Held frames keep their coverage only up to rounding: where a step
    /// left a frame over δ, the free activations covering it give back the
    /// excess (each in proportion to its value), so that what is emitted
    /// is feasible.
    #[inline(never)]
    pub(super) fn restore_coverage(&mut self, lo: i64, hi: i64) -> f32 {
        let delta = self.horizon.bound();
        let n = self.set.len;
        let mut any = false;
        for m in 0..n {
            self.set.correction[m] = 0.0;
        }
        // Within rounding of δ is feasible enough (and common: held
        // frames sit there).
        let slack = COVERAGE_ROUNDING * delta.max(1.0);
        for t in lo..=hi {
            let excess = self.rings.coverage[slot::<N>(t)] - delta;
            if excess <= slack || !self.horizon.constrained(t) {
                continue;
            }
            // The free activations covering the frame give back shares in
            // proportion to their values (none more than it has), a
            // little more than the excess: the shares are rounded too.
            let mut covering = 0.0f32;
            for m in 0..n {
                let it = self.set.items[m];
                if self.covers(it, t) {
                    covering += self.rings.activation(it.p, it.s);
                }
            }
            if covering <= 0.0 {
                continue;
            }
            let fraction = (excess * (1.0 + 1e-3) / covering + f32::EPSILON).min(1.0);
            for m in 0..n {
                let it = self.set.items[m];
                if self.covers(it, t) {
                    let give = fraction * self.rings.activation(it.p, it.s);
                    self.set.correction[m] = self.set.correction[m].min(-give);
                }
            }
            any = true;
        }
        if !any {
            return 0.0;
        }
        let mut largest = 0.0f32;
        for m in 0..n {
            let it = self.set.items[m];
            let x = self.rings.activation_mut(it.p, it.s);
            let old = *x;
            *x = (old + self.set.correction[m]).max(0.0);
            self.set.correction[m] = *x - old;
            largest = largest.max(self.set.correction[m].abs());
        }
        self.apply_moves();
        largest
    }

    /// Brings the coverage and the free set's gradients up to date with the
    /// moves in `correction`; the residuals' share waits in `pending` until
    /// an exact gradient needs them ([`Solver::flush_residuals`]): most
    /// steps are followed by another step, not by a look at the residuals.
    /// `true` if a frame the free set covers is left over δ.
    pub(super) fn apply_moves(&mut self) -> bool {
        let n = self.set.len;
        if n == 0 {
            return false;
        }
        let (lo, hi) = self.span();
        let over = self.coverage_changes(lo, hi, Moves::Correction);
        for m in 0..n {
            self.set.pending[m] += self.set.correction[m];
        }
        for m in 0..n {
            self.set.rhs[m] = self.set.h_times(m, &self.set.correction);
        }
        for m in 0..n {
            self.set.gradient[m] += self.set.rhs[m];
            let it = self.set.items[m];
            self.rings.gradients[it.p][slot::<N>(it.s)] = self.set.gradient[m];
        }
        over
    }

    /// The free set's reduced gradient `g + Aᵀλ` is within each
    /// activation's tolerance.
    pub(super) fn stationary(&self) -> bool {
        for m in 0..self.set.len {
            let it = self.set.items[m];
            let mut r = self.set.gradient[m];
            for k in 0..self.set.held_len {
                if self.covers(it, self.set.held[k]) {
                    r += self.set.multipliers[k];
                }
            }
            if r.abs() > self.horizon.optimality * self.set.h(m, m).max(f32::MIN_POSITIVE) {
                return false;
            }
        }
        true
    }

    /// Applies a blocking constraint; `false` if there is no room for it.
    pub(super) fn apply_block(&mut self, block: Block) -> bool {
        match block {
            Block::Bound(m, bound) => {
                let it = self.set.items[m];
                // Restoring the coverage may have moved it off its bound:
                // then it stays free.
                if self.rings.activation(it.p, it.s) == bound {
                    self.remove(it.p, it.s);
                    self.counters.bounded += 1;
                }
                true
            }
            Block::Frame(t) => {
                if self.set.held_len >= H.min(self.horizon.held_limit) {
                    return false;
                }
                self.set.held[self.set.held_len] = t;
                self.set.held_len += 1;
                self.rings.held[slot::<N>(t)] = true;
                self.counters.held += 1;
                self.counters.most_held = self.counters.most_held.max(self.set.held_len as u64);
                true
            }
        }
    }

    /// Releases the held frame whose multiplier is most negative (below
    /// the tolerance), except `keep`; `true` if one was.
    pub(super) fn release_held(&mut self, keep: &super::Recent) -> bool {
        let tol = self.horizon.optimality * self.scale();
        let mut worst = None;
        let mut value = -tol;
        for k in 0..self.set.held_len {
            if keep.contains(self.set.held[k]) {
                continue;
            }
            if self.set.multipliers[k] < value {
                value = self.set.multipliers[k];
                worst = Some(k);
            }
        }
        let Some(k) = worst else {
            return false;
        };
        let t = self.set.held[k];
        self.rings.held[slot::<N>(t)] = false;
        self.set.held_len -= 1;
        self.set.held[k] = self.set.held[self.set.held_len];
        self.set.multipliers[k] = self.set.multipliers[self.set.held_len];
        self.counters.released += 1;
        true
    }
}
