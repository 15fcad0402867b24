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
        let optimal_nonzero = |x: &[f64], grad: &[f64]| {
            (0..k).all(|j| x[j] == 0.0 || (grad[j] + beta * x[j].signum()).abs() <= tol)
        };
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
            if let Some((j, g)) = pick {
                theta[j] = -g.signum();
            } else if optimal_nonzero(&x, &grad) {
                // Step 4 (b): every condition holds.
                break;
            }
            // Step 3: feature-sign steps until the nonzero conditions hold.
            for _ in 0..10 * k + 10 {
                let active: Vec<usize> = (0..k).filter(|&j| theta[j] != 0.0).collect();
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
                // Step 4 (a): optimality of the nonzero coefficients.
                if optimal_nonzero(&x, &grad) {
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
    let xxt = &x * x.transpose();
    let yxt = &y * x.transpose(); // D × K
    let c2 = c * c;
    let atoms_for = |lambda: &DVector<f64>| -> Option<DMatrix<f64>> {
        let mut m = xxt.clone();
        for j in 0..k {
            m[(j, j)] += lambda[j];
        }
        // A code never used leaves a zero row: a tiny ridge keeps the
        // system solvable (its atom is then 0, within the bound).
        let ridge = 1e-12 * (1.0 + m.diagonal().max());
        for j in 0..k {
            m[(j, j)] += ridge;
        }
        // B = YXᵀ M⁻¹, i.e. M Bᵀ = (YXᵀ)ᵀ (M symmetric).
        Some(m.cholesky()?.solve(&yxt.transpose()).transpose())
    };
    let dual = |lambda: &DVector<f64>| -> Option<f64> {
        let b = atoms_for(lambda)?;
        // −½ tr(B XYᵀ) − ½ c² Σλ (+ ½||Y||², a constant, left out)
        Some(-0.5 * (b.component_mul(&yxt)).sum() - 0.5 * c2 * lambda.sum())
    };
    // Without constraints the least-squares atoms may already fit.
    let zero = DVector::<f64>::zeros(k);
    if let Some(b) = atoms_for(&zero) {
        if (0..k).all(|j| b.column(j).norm() <= c * (1.0 + 1e-12)) {
            lambda_io.iter_mut().for_each(|v| *v = 0.0);
            return Ok(b.as_slice().to_vec());
        }
    }
    let mut lambda = DVector::from_iterator(k, lambda_io.iter().map(|v| v.max(0.0)));
    let mut value = dual(&lambda).ok_or_else(|| Error::new("dictionary_dual: singular"))?;
    if let Some(v0) = dual(&zero) {
        // A stale start worse than zero is dropped.
        if v0 > value {
            lambda = zero.clone();
            value = v0;
        }
    }
    for _ in 0..200 {
        let mut m = xxt.clone();
        for j in 0..k {
            m[(j, j)] += lambda[j] + 1e-12 * (1.0 + xxt.diagonal().max());
        }
        let Some(ch) = m.cholesky() else { break };
        let inv = ch.inverse();
        let b = &yxt * &inv;
        // ∂D/∂λ_j = ½||b_j||² − ½c²; ∂²D/∂λ_i∂λ_j = −(BᵀB)_{ij} (M⁻¹)_{ij}
        let g = DVector::from_fn(k, |j, _| 0.5 * (b.column(j).norm_squared() - c2));
        let h = -(b.transpose() * &b).component_mul(&inv);
        // Projected Newton: fixed at 0 where the bound is slack.
        let free: Vec<usize> = (0..k).filter(|&j| lambda[j] > 0.0 || g[j] > 0.0).collect();
        if free.iter().all(|&j| g[j].abs() <= 1e-12 * c2.max(1e-300)) {
            break;
        }
        let n = free.len();
        let hf = DMatrix::from_fn(n, n, |r, s| -h[(free[r], free[s])]);
        let gf = DVector::from_fn(n, |r, _| g[free[r]]);
        let step = match hf.clone().cholesky() {
            Some(ch) => ch.solve(&gf),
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
    lambda_io.copy_from_slice(lambda.as_slice());
    let mut b = atoms_for(&lambda).ok_or_else(|| Error::new("dictionary_dual: singular"))?;
    // The dual's atoms meet the bound up to its accuracy: scale the few that
    // exceed it back onto it, so the result is feasible.
    for j in 0..k {
        let n = b.column(j).norm();
        if n > c {
            b.column_mut(j).scale_mut(c / n);
        }
    }
    Ok(b.as_slice().to_vec())
}
