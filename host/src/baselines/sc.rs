//! The sparse-coding baseline of the paper's §3 (SPEC §7), after Lee,
//! Battle, Raina & Ng (2007): frames coded one at a time against `K` atoms
//! in `R^D`, with no temporal structure,
//!
//! ```text
//! minimize_{B, X}  ½ ||Y − B X||²_F + β Σ |X|   subject to ||b_j||₂ ≤ c
//! ```
//!
//! - [`feature_sign`]: the codes of one frame for a fixed `B` (the ℓ1
//!   regularized least squares problem), by feature-sign search: an active
//!   set with guessed signs, the closed-form minimizer on it, a discrete line
//!   search over sign changes; exact at termination (the optimality
//!   conditions are its stopping test).
//! - [`dictionary_dual`]: `B` for fixed codes under the column-norm bound, by
//!   Newton's method on the Lagrange dual over the `K` multipliers.
//!
//! As a dictionary, `K = Σ_p Q_p` atoms are primitives of length 1; their
//! strengths may be negative.

use crate::error::{Error, Result};
use nalgebra::{DMatrix, DVector};

/// Codes of one frame: `argmin_x ½||y − B x||² + β ||x||₁`, with `B` the
/// `D × K` atoms (column-major in `atoms`, atom `j` at `j·D`).
pub fn feature_sign(atoms: &[f64], d: usize, y: &[f64], beta: f64) -> Vec<f64> {
    SparseCoder::new(atoms, d).code(y, beta)
}

/// Feature-sign search for many frames against the same atoms: the Gram
/// matrix `BᵀB` is computed once.
#[derive(Debug, Clone)]
pub struct SparseCoder<'a> {
    atoms: &'a [f64],
    d: usize,
    k: usize,
    gram: Vec<f64>,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()
}

impl<'a> SparseCoder<'a> {
    /// For `atoms` (`D × K`, column-major).
    pub fn new(atoms: &'a [f64], d: usize) -> Self {
        let k = atoms.len() / d.max(1);
        let col = |j: usize| &atoms[j * d..(j + 1) * d];
        let gram = (0..k * k).map(|ij| dot(col(ij / k), col(ij % k))).collect();
        SparseCoder { atoms, d, k, gram }
    }

    /// Codes of frame `y` (see [`feature_sign`]).
    pub fn code(&self, y: &[f64], beta: f64) -> Vec<f64> {
        self.code_from(y, beta, &vec![0.0; self.k])
    }

    /// Codes of frame `y`, the search started from `start` (`K` codes,
    /// their signs the first guess): the codes of a neighbouring frame, or
    /// of the same frame under the previous atoms. The result is the same
    /// optimum (up to its tolerance, and the choice among equal optima);
    /// a start near it saves most of the sign changes on the way, which with
    /// many nearly collinear atoms are thousands a frame from zero.
    pub fn code_from(&self, y: &[f64], beta: f64, start: &[f64]) -> Vec<f64> {
        let (atoms, d, k, gram) = (self.atoms, self.d, self.k, &self.gram);
        let col = |j: usize| &atoms[j * d..(j + 1) * d];
        let by: Vec<f64> = (0..k).map(|j| dot(col(j), y)).collect();
        // The gradient of the smooth part, ∂/∂x_j ½||y − Bx||² = (BᵀB x − Bᵀy)_j,
        // kept for every atom and updated by the columns of what moved: a
        // step touches the active atoms only, so it costs K per active atom
        // rather than K² for the whole vector.
        let mut grad: Vec<f64> = by.iter().map(|v| -v).collect();
        let mut x: Vec<f64> = (0..k)
            .map(|j| {
                start
                    .get(j)
                    .copied()
                    .filter(|v| v.is_finite())
                    .unwrap_or(0.0)
            })
            .collect();
        let mut theta: Vec<f64> = x
            .iter()
            .map(|v| v.signum() * f64::from(u8::from(*v != 0.0)))
            .collect();
        let tol = 1e-12 * (1.0 + by.iter().fold(0.0f64, |m, v| m.max(v.abs())));
        // Over the nonzero coefficients' indices (the search keeps them
        // listed: scanning all K atoms each step was most of its time).
        let optimal_nonzero = |nonzero: &[usize], x: &[f64], grad: &[f64]| {
            nonzero
                .iter()
                .all(|&j| x[j] == 0.0 || (grad[j] + beta * x[j].signum()).abs() <= tol)
        };
        // The atoms with a sign (theta ≠ 0), in increasing order: the
        // nonzero coefficients and the one just picked.
        let mut active: Vec<usize> = Vec::with_capacity(k);
        for _ in 0..10 * k + 10 {
            // Afresh from the nonzeros, so that rounding in the updates
            // cannot accumulate across the search.
            let nonzero: Vec<(usize, f64)> = x
                .iter()
                .enumerate()
                .filter(|(_, &xi)| xi != 0.0)
                .map(|(i, &xi)| (i, xi))
                .collect();
            for (j, g) in grad.iter_mut().enumerate() {
                let row = &gram[j * k..(j + 1) * k];
                *g = -by[j];
                for &(i, xi) in &nonzero {
                    *g += row[i] * xi;
                }
            }
            // Step 2: activate the zero coefficient that violates optimality most.
            let mut pick = None;
            let mut worst = beta + tol;
            for j in 0..k {
                if x[j] == 0.0 && grad[j].abs() > worst {
                    worst = grad[j].abs();
                    pick = Some((j, grad[j]));
                }
            }
            active.clear();
            active.extend(nonzero.iter().map(|&(i, _)| i));
            if let Some((j, g)) = pick {
                theta[j] = -g.signum();
                let at = active.partition_point(|&i| i < j);
                active.insert(at, j);
            } else if optimal_nonzero(&active, &x, &grad) {
                // Step 4 (b): every condition holds.
                break;
            }
            // Step 3: feature-sign steps until the nonzero conditions hold.
            for _ in 0..10 * k + 10 {
                if active.is_empty() {
                    break;
                }
                let n = active.len();
                // More active atoms than channels make the active Gram matrix
                // singular: a tiny ridge picks the least-norm minimizer (it
                // changes the objective by about 1e-12 relative).
                let scale = (0..n)
                    .map(|r| gram[active[r] * k + active[r]])
                    .fold(0.0f64, f64::max);
                let a = DMatrix::from_fn(n, n, |r, c| {
                    gram[active[r] * k + active[c]]
                        + if r == c { 1e-12 * (1.0 + scale) } else { 0.0 }
                });
                let b = DVector::from_fn(n, |r, _| by[active[r]] - beta * theta[active[r]]);
                let Some(ch) = a.cholesky() else { break };
                let solved = ch.solve(&b);
                // Discrete line search from x_A to the new point: the end and
                // every point where a coefficient crosses zero. Along
                // x(t) = old + t·Δ the smooth part is the quadratic
                // f(old) + t·gᵀΔ + ½t²·ΔᵀGΔ, so each point costs n.
                let old: Vec<f64> = active.iter().map(|&j| x[j]).collect();
                let delta: Vec<f64> = (0..n).map(|m| solved[m] - old[m]).collect();
                let slope: f64 = (0..n).map(|m| grad[active[m]] * delta[m]).sum();
                let mut curvature = 0.0;
                for r in 0..n {
                    let row = &gram[active[r] * k..(active[r] + 1) * k];
                    let mut gd = 0.0;
                    for c in 0..n {
                        gd += row[active[c]] * delta[c];
                    }
                    curvature += delta[r] * gd;
                }
                // Relative to the value at x: only differences matter.
                let value_at = |t: f64, zero: Option<usize>| -> f64 {
                    let l1: f64 = (0..n)
                        .map(|m| {
                            if Some(m) == zero {
                                0.0
                            } else {
                                (old[m] + t * delta[m]).abs()
                            }
                        })
                        .sum();
                    t * slope + 0.5 * t * t * curvature + beta * l1
                };
                let mut best_t = 1.0;
                let mut best_zero = None;
                let mut best_f = value_at(1.0, None);
                for i in 0..n {
                    let (o, s) = (old[i], solved[i]);
                    if o != 0.0 && o.signum() != s.signum() {
                        let t = o / (o - s);
                        let f = value_at(t, Some(i));
                        if f < best_f {
                            best_f = f;
                            best_t = t;
                            best_zero = Some(i);
                        }
                    }
                }
                for (m, &j) in active.iter().enumerate() {
                    let v = if Some(m) == best_zero {
                        0.0
                    } else {
                        old[m] + best_t * delta[m]
                    };
                    let v = if v.abs() <= 1e-15 { 0.0 } else { v };
                    let change = v - x[j];
                    if change != 0.0 {
                        let column = &gram[j * k..(j + 1) * k];
                        for (g, &gij) in grad.iter_mut().zip(column) {
                            *g += gij * change;
                        }
                    }
                    x[j] = v;
                    theta[j] = x[j].signum() * f64::from(u8::from(x[j] != 0.0));
                }
                active.retain(|&j| theta[j] != 0.0);
                // Step 4 (a): optimality of the nonzero coefficients.
                if optimal_nonzero(&active, &x, &grad) {
                    break;
                }
            }
        }
        x
    }
}

/// The atoms for fixed codes: `argmin_B ½||Y − B X||²_F` subject to
/// `||b_j|| ≤ c`, with `Y` as `L` frames of `D` (frame-major) and `X` as
/// `L` codes of `K` (frame-major). Newton's method on the Lagrange dual
/// `max_{λ ≥ 0} −½ tr(YXᵀ (XXᵀ + Λ)⁻¹ XYᵀ) − ½ c² Σλ` (Lee et al.), then
/// `B = YXᵀ (XXᵀ + Λ)⁻¹`. Returns the atoms column-major (atom `j` at `j·D`).
pub fn dictionary_dual(
    frames: &[f64],
    d: usize,
    codes: &[f64],
    k: usize,
    c: f64,
) -> Result<Vec<f64>> {
    dictionary_dual_from(frames, d, codes, k, c, &mut vec![0.0; k])
}

/// A dot product in eight independent sums: the compiler vectorizes it (a
/// single running sum it must keep in order).
#[inline]
fn dot8(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let rest: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + rest
}

/// The Cholesky factor `L` (row-major, `n × n`, lower) of a symmetric
/// positive definite matrix of the dual's size (hundreds of atoms): each
/// entry one contiguous dot product of two rows, where nalgebra's column
/// updates took most of the baseline's training time.
struct Factor {
    l: Vec<f64>,
    n: usize,
}

impl Factor {
    /// Factors the row-major `a`; `None` on a nonpositive pivot.
    fn new(a: &[f64], n: usize) -> Option<Factor> {
        let mut l = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let s = a[i * n + j] - dot8(&l[i * n..i * n + j], &l[j * n..j * n + j]);
                if i == j {
                    if !s.is_finite() || s <= 0.0 {
                        return None;
                    }
                    l[i * n + i] = s.sqrt();
                } else {
                    l[i * n + j] = s / l[j * n + j];
                }
            }
        }
        Some(Factor { l, n })
    }

    /// The inverse of `L Lᵀ` (row-major, `n × n`) from `X = L⁻¹` and
    /// `M⁻¹ = Xᵀ X`, both by contiguous row updates (a third of the work
    /// of `n` solves).
    fn inverse(&self, out: &mut [f64]) {
        let (l, n) = (&self.l, self.n);
        let mut x = vec![0.0; n * n];
        for i in 0..n {
            let (done, row) = x.split_at_mut(i * n);
            let row = &mut row[..n];
            row[i] = 1.0;
            for m in 0..i {
                let lim = l[i * n + m];
                if lim != 0.0 {
                    for (r, &xm) in row[..=m].iter_mut().zip(&done[m * n..m * n + m + 1]) {
                        *r -= lim * xm;
                    }
                }
            }
            let pivot = l[i * n + i];
            row[..=i].iter_mut().for_each(|v| *v /= pivot);
        }
        out[..n * n].iter_mut().for_each(|v| *v = 0.0);
        for m in 0..n {
            let xm = &x[m * n..m * n + m + 1];
            for i in 0..=m {
                let xmi = xm[i];
                if xmi != 0.0 {
                    for (o, &v) in out[i * n..i * n + i + 1].iter_mut().zip(&xm[..=i]) {
                        *o += xmi * v;
                    }
                }
            }
        }
        for i in 0..n {
            for j in 0..i {
                out[j * n + i] = out[i * n + j];
            }
        }
    }

    /// Solves `L Lᵀ x = r` in place.
    fn solve(&self, r: &mut [f64]) {
        let (l, n) = (&self.l, self.n);
        for i in 0..n {
            let s = r[i] - dot8(&l[i * n..i * n + i], &r[..i]);
            r[i] = s / l[i * n + i];
        }
        for i in (0..n).rev() {
            let xi = r[i] / l[i * n + i];
            r[i] = xi;
            for (rk, &lik) in r[..i].iter_mut().zip(&l[i * n..i * n + i]) {
                *rk -= lik * xi;
            }
        }
    }
}

/// [`dictionary_dual`] started from the multipliers `lambda` (those of the
/// previous training iteration, say: the dual changes little from one to
/// the next), which it leaves at the optimum.
pub fn dictionary_dual_from(
    frames: &[f64],
    d: usize,
    codes: &[f64],
    k: usize,
    c: f64,
    lambda_io: &mut Vec<f64>,
) -> Result<Vec<f64>> {
    let l = frames.len() / d.max(1);
    lambda_io.resize(k, 0.0);
    if codes.len() != l * k {
        return Err(Error::new("dictionary_dual: codes and frames disagree"));
    }
    let y = DMatrix::from_row_slice(l, d, frames).transpose(); // D × L
    let x = DMatrix::from_row_slice(l, k, codes).transpose(); // K × L
                                                              // Row-major copies: XXᵀ (K × K, symmetric) and YXᵀ (D × K).
    let xxt_m = &x * x.transpose();
    let yxt_m = &y * x.transpose();
    let xxt: Vec<f64> = (0..k * k).map(|ij| xxt_m[(ij / k, ij % k)]).collect();
    let yxt: Vec<f64> = (0..d * k).map(|ij| yxt_m[(ij / k, ij % k)]).collect();
    let xxt_largest = (0..k).map(|j| xxt[j * k + j]).fold(0.0f64, f64::max);
    let c2 = c * c;
    // XXᵀ + Λ, with a tiny ridge: a code never used leaves a zero row (its
    // atom is then 0, within the bound).
    let system = |lambda: &[f64], ridge: f64| -> Vec<f64> {
        let mut m = xxt.clone();
        for j in 0..k {
            m[j * k + j] += lambda[j] + ridge;
        }
        m
    };
    // B = YXᵀ M⁻¹ as atoms (atom j at j·D): M bᵀ = (YXᵀ)ᵀ row by row.
    let atoms_for = |lambda: &[f64]| -> Option<Vec<f64>> {
        let largest = (0..k)
            .map(|j| xxt[j * k + j] + lambda[j])
            .fold(0.0f64, f64::max);
        let factor = Factor::new(&system(lambda, 1e-12 * (1.0 + largest)), k)?;
        let mut atoms = vec![0.0; k * d];
        let mut row = vec![0.0; k];
        for ch in 0..d {
            row.copy_from_slice(&yxt[ch * k..(ch + 1) * k]);
            factor.solve(&mut row);
            for j in 0..k {
                atoms[j * d + ch] = row[j];
            }
        }
        Some(atoms)
    };
    // −½ tr(B XYᵀ) − ½ c² Σλ (+ ½||Y||², a constant, left out)
    let dual = |lambda: &[f64]| -> Option<f64> {
        let atoms = atoms_for(lambda)?;
        let mut fit = 0.0;
        for j in 0..k {
            for ch in 0..d {
                fit += atoms[j * d + ch] * yxt[ch * k + j];
            }
        }
        Some(-0.5 * fit - 0.5 * c2 * lambda.iter().sum::<f64>())
    };
    let norm = |atoms: &[f64], j: usize| {
        dot8(&atoms[j * d..(j + 1) * d], &atoms[j * d..(j + 1) * d]).sqrt()
    };
    // Without constraints the least-squares atoms may already fit.
    let zero = vec![0.0; k];
    if let Some(b) = atoms_for(&zero) {
        if (0..k).all(|j| norm(&b, j) <= c * (1.0 + 1e-12)) {
            lambda_io.iter_mut().for_each(|v| *v = 0.0);
            return Ok(b);
        }
    }
    let mut lambda: Vec<f64> = lambda_io.iter().map(|v| v.max(0.0)).collect();
    let mut value = dual(&lambda).ok_or_else(|| Error::new("dictionary_dual: singular"))?;
    if let Some(v0) = dual(&zero) {
        // A stale start worse than zero is dropped.
        if v0 > value {
            lambda = zero.clone();
            value = v0;
        }
    }
    let mut inverse = vec![0.0; k * k];
    for _ in 0..200 {
        let Some(factor) = Factor::new(&system(&lambda, 1e-12 * (1.0 + xxt_largest)), k) else {
            break;
        };
        factor.inverse(&mut inverse);
        // B = YXᵀ M⁻¹, as rows of channels (D × K).
        let mut b = vec![0.0; d * k];
        for ch in 0..d {
            let yrow = &yxt[ch * k..(ch + 1) * k];
            for j in 0..k {
                b[ch * k + j] = dot8(yrow, &inverse[j * k..(j + 1) * k]);
            }
        }
        // ∂D/∂λ_j = ½||b_j||² − ½c²; ∂²D/∂λ_i∂λ_j = −(BᵀB)_{ij} (M⁻¹)_{ij}
        let g: Vec<f64> = (0..k)
            .map(|j| 0.5 * ((0..d).map(|ch| b[ch * k + j] * b[ch * k + j]).sum::<f64>() - c2))
            .collect();
        // Projected Newton: fixed at 0 where the bound is slack.
        let free: Vec<usize> = (0..k).filter(|&j| lambda[j] > 0.0 || g[j] > 0.0).collect();
        if free.iter().all(|&j| g[j].abs() <= 1e-12 * c2.max(1e-300)) {
            break;
        }
        let n = free.len();
        // −H over the free multipliers: (BᵀB)_{ij} (M⁻¹)_{ij}.
        let mut hf = vec![0.0; n * n];
        for r in 0..n {
            for s in 0..n {
                let (i, j) = (free[r], free[s]);
                let btb: f64 = (0..d).map(|ch| b[ch * k + i] * b[ch * k + j]).sum();
                hf[r * n + s] = btb * inverse[i * k + j];
            }
        }
        let gf: Vec<f64> = free.iter().map(|&j| g[j]).collect();
        let step = match Factor::new(&hf, n) {
            Some(f) => {
                let mut v = gf.clone();
                f.solve(&mut v);
                v
            }
            None => gf.clone(),
        };
        let mut t = 1.0;
        let mut improved = false;
        for _ in 0..60 {
            let mut trial = lambda.clone();
            for (r, &j) in free.iter().enumerate() {
                trial[j] = (lambda[j] + t * step[r]).max(0.0);
            }
            if let Some(v) = dual(&trial) {
                if v >= value {
                    improved = v > value;
                    lambda = trial;
                    value = v;
                    break;
                }
            }
            t *= 0.5;
        }
        if !improved {
            break;
        }
    }
    lambda_io.copy_from_slice(&lambda);
    let mut b = atoms_for(&lambda).ok_or_else(|| Error::new("dictionary_dual: singular"))?;
    // The dual's atoms meet the bound up to its accuracy: scale the few that
    // exceed it back onto it, so the result is feasible.
    for j in 0..k {
        let n = norm(&b, j);
        if n > c {
            b[j * d..(j + 1) * d].iter_mut().for_each(|v| *v *= c / n);
        }
    }
    Ok(b)
}
