//! The matching-pursuit baseline of the paper's §3 (SPEC §7), after
//! d'Avella & Bizzi: a greedy H-step over all `P (L + Q − 1)` shifted
//! primitives, with or without a refractory period, alternating with the
//! least-squares W-step.
//!
//! The pursuit: with unit-norm atoms (each shifted primitive normalized over
//! the observed frames it covers), pick the atom with the largest scalar
//! product with the residual, add its least-squares coefficient, subtract,
//! and repeat until the largest scalar product is below the threshold. With
//! the refractory period, an atom once chosen removes every atom of the
//! same primitive that overlaps it in time (itself included) from the
//! candidates. Only the atoms overlapping the one just chosen change their
//! scalar products, so each pick costs `O(P · Q² · D)`.

use stprim_core::model::Primitives;

/// The greedy H-step: activations in the layout of
/// `Primitives::activation_index` for `frames` (`L · D` values; `mask`
/// marks the observed frames). Stops when no atom's scalar product with the
/// residual reaches `threshold`, or after `max_atoms` picks.
pub fn pursuit(
    prims: &Primitives<'_, f64>,
    frames: &[f64],
    mask: Option<&[bool]>,
    threshold: f64,
    refractory: bool,
    max_atoms: usize,
) -> Vec<f64> {
    let d = prims.channels();
    let l = frames.len() / d.max(1);
    let observed = |t: isize| t >= 0 && (t as usize) < l && mask.is_none_or(|m| m[t as usize]);
    let mut residual: Vec<f64> = frames
        .chunks_exact(d)
        .enumerate()
        .flat_map(|(t, f)| {
            let keep = observed(t as isize);
            f.iter().map(move |&v| if keep { v } else { 0.0 })
        })
        .collect();
    let n = prims.activation_len(l);
    let mut acts = vec![0.0; n];
    // Per atom: its norm over observed frames, its scalar product with the
    // residual (unit atom), and whether it may still be picked.
    let mut norms = vec![0.0; n];
    let mut products = vec![0.0; n];
    let mut allowed = vec![true; n];
    let atom = |p: usize, s: isize| prims.activation_index(p, s, l);
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let product = |residual: &[f64], p: usize, s: isize, norm: f64| {
        if norm == 0.0 {
            return 0.0;
        }
        let mut c = 0.0;
        for q in 0..prims.length(p) {
            let t = s + q as isize;
            if observed(t) {
                let t = t as usize;
                c += dot(&residual[t * d..(t + 1) * d], prims.column(p, q));
            }
        }
        c / norm
    };
    for p in 0..prims.count() {
        let q_len = prims.length(p) as isize;
        for s in 1 - q_len..l as isize {
            let i = atom(p, s);
            let mut nn = 0.0;
            for q in 0..prims.length(p) {
                if observed(s + q as isize) {
                    let w = prims.column(p, q);
                    nn += dot(w, w);
                }
            }
            norms[i] = nn.sqrt();
            allowed[i] = norms[i] > 0.0;
            products[i] = product(&residual, p, s, norms[i]);
        }
    }
    let gram = LagGram::new(prims);
    // seen[t]: observed frames before t.
    let seen: Vec<usize> = std::iter::once(0)
        .chain((0..l as isize).scan(0, |n, t| {
            *n += usize::from(observed(t));
            Some(*n)
        }))
        .collect();
    for _ in 0..max_atoms {
        let mut best: Option<(usize, isize, f64)> = None;
        for p in 0..prims.count() {
            let q_len = prims.length(p) as isize;
            for s in 1 - q_len..l as isize {
                let i = atom(p, s);
                if allowed[i] && best.is_none_or(|b| products[i] > b.2) {
                    best = Some((p, s, products[i]));
                }
            }
        }
        let Some((p, s, c)) = best else { break };
        if c < threshold {
            break;
        }
        let i = atom(p, s);
        let alpha = c / norms[i];
        acts[i] += alpha;
        for q in 0..prims.length(p) {
            let t = s + q as isize;
            if observed(t) {
                let t = t as usize;
                for (r, &w) in residual[t * d..(t + 1) * d]
                    .iter_mut()
                    .zip(prims.column(p, q))
                {
                    *r -= alpha * w;
                }
            }
        }
        // The residual lost alpha·atom_i: every overlapping atom's product
        // loses alpha·<atom_i, atom_j>, from the Gram table (atom i is
        // restricted to the observed frames, and so is r; atom j sees all
        // of its frames).
        let qi = prims.length(p) as isize;
        let last = s + qi - 1;
        for pp in 0..prims.count() {
            let qq = prims.length(pp) as isize;
            for ss in (s - qq + 1).max(1 - qq)..=last.min(l as isize - 1) {
                let j = atom(pp, ss);
                // An atom of which a frame is missing or out of the
                // sequence is recomputed: its product is exact, so ties
                // between atoms that see the same frames stay ties.
                let whole = ss >= 0
                    && ss + qq <= l as isize
                    && seen[(ss + qq) as usize] - seen[ss as usize] == qq as usize;
                if whole && norms[j] > 0.0 {
                    products[j] -= alpha * gram.get(p, pp, ss - s) / norms[j];
                } else {
                    products[j] = product(&residual, pp, ss, norms[j]);
                }
                if refractory && pp == p {
                    allowed[j] = false;
                }
            }
        }
    }
    acts
}

/// `<w_p shifted by 0, w_pp shifted by lag>` for every pair of primitives
/// and every lag at which they overlap.
struct LagGram {
    count: usize,
    span: usize,
    qmax: isize,
    values: Vec<f64>,
}

impl LagGram {
    fn new(prims: &Primitives<'_, f64>) -> Self {
        let count = prims.count();
        let qmax = prims.max_length() as isize;
        let span = 2 * qmax as usize - 1;
        let mut values = vec![0.0; count * count * span];
        for p in 0..count {
            let qp = prims.length(p) as isize;
            for pp in 0..count {
                let qq = prims.length(pp) as isize;
                for lag in 1 - qq..qp {
                    let v: f64 = (lag.max(0)..qp.min(lag + qq))
                        .map(|t| {
                            let a = prims.column(p, t as usize);
                            let b = prims.column(pp, (t - lag) as usize);
                            a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()
                        })
                        .sum();
                    values[(p * count + pp) * span + (lag + qmax - 1) as usize] = v;
                }
            }
        }
        LagGram {
            count,
            span,
            qmax,
            values,
        }
    }

    /// The value for atom `pp` starting `lag` frames after atom `p`.
    fn get(&self, p: usize, pp: usize, lag: isize) -> f64 {
        self.values[(p * self.count + pp) * self.span + (lag + self.qmax - 1) as usize]
    }
}

/// MP's W-step: `W = argmin Σ_seq ½||Y − Ŷ(W)||²` for fixed activations,
/// by the normal equations, one right-hand side per channel (the same
/// matrix `Σ AᵀA` of size `Σ_p Q_p` for all). Entries no activation reaches
/// keep their value in `w` (a tiny pull towards it makes the system
/// definite and leaves the least-squares fit otherwise unchanged).
pub fn least_squares_w(lengths: &[usize], d: usize, sequences: &[(&[f64], &[f64])], w: &mut [f64]) {
    let stride = lengths.iter().copied().max().unwrap_or(0) * d;
    let offsets: Vec<usize> = lengths
        .iter()
        .scan(0, |acc, &q| {
            let o = *acc;
            *acc += q;
            Some(o)
        })
        .collect();
    let n: usize = lengths.iter().sum();
    let mut g = nalgebra::DMatrix::<f64>::zeros(n, n);
    let mut b = nalgebra::DMatrix::<f64>::zeros(n, d);
    for &(frames, acts) in sequences {
        let l = frames.len() / d.max(1);
        // Nonzero activations: (primitive, onset, strength).
        let mut nonzero = Vec::new();
        let mut k = 0;
        for (p, &q) in lengths.iter().enumerate() {
            for j in 0..l + q - 1 {
                let a = acts[k + j];
                if a != 0.0 {
                    nonzero.push((p, j as isize - (q as isize - 1), a));
                }
            }
            k += l + q - 1;
        }
        for &(p, s, a) in &nonzero {
            for q in 0..lengths[p] {
                let t = s + q as isize;
                if t < 0 || t as usize >= l {
                    continue;
                }
                let row = offsets[p] + q;
                for c in 0..d {
                    b[(row, c)] += a * frames[t as usize * d + c];
                }
            }
            for &(pp, ss, aa) in &nonzero {
                for q in 0..lengths[p] {
                    let t = s + q as isize;
                    let qq = t - ss;
                    if t < 0 || t as usize >= l || qq < 0 || qq as usize >= lengths[pp] {
                        continue;
                    }
                    g[(offsets[p] + q, offsets[pp] + qq as usize)] += a * aa;
                }
            }
        }
    }
    let scale = (0..n).map(|i| g[(i, i)]).fold(0.0f64, f64::max).max(1e-300);
    let eps = 1e-10 * scale;
    for (p, &q_len) in lengths.iter().enumerate() {
        for q in 0..q_len {
            let i = offsets[p] + q;
            g[(i, i)] += eps;
            for c in 0..d {
                b[(i, c)] += eps * w[p * stride + q * d + c];
            }
        }
    }
    if let Some(ch) = g.cholesky() {
        let x = ch.solve(&b);
        for (p, &q_len) in lengths.iter().enumerate() {
            for q in 0..q_len {
                for c in 0..d {
                    w[p * stride + q * d + c] = x[(offsets[p] + q, c)];
                }
            }
        }
    }
}
