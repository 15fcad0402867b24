//! The paper's relaxed activation model (its Fig. 7, right): the activation
//! *tensor* `H_{p,q,t}` — the weight of frame `q` of primitive `p` in frame
//! `t` — with the diagonal constraint softened to
//!
//! ```text
//! |H_{p,q,t} − H_{p,q+1,t+1}| ≤ α,
//! ```
//!
//! and otherwise the constraints of SPEC §2: `0 ≤ H ≤ 1`, coverage
//! `Σ_{p,q} H_{p,q,t} ≤ δ` at every frame, objective
//! `½ Σ_t m_t ||y_t − Σ_{p,q} H_{p,q,t} w_{p,q}||²`. At `α = 0` every
//! diagonal is one activation, `H_{p,q,t} = a_p(t − q)`, and this is the
//! exact H-step of [`crate::infer::encode`] (a test checks the two agree).
//!
//! It is an inference model only: stprim does not train with it (the
//! sensitivity experiment encodes held-out walks with the dictionary trained
//! by the hard model). It has `Σ_p Q_p` variables a frame instead of `P`, so
//! it is solved by Clarabel, an interior-point conic solver, on the sparse
//! formulation with residual variables `e_t = y_t − ŷ_t` (the Hessian is then
//! diagonal): no hand-written solver for a model that is only compared
//! against.

use crate::error::{Error, Result};
use crate::io::dictionary::Dictionary;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};

/// A relaxed encoding.
#[derive(Debug, Clone)]
pub struct SoftEncoding {
    /// `½ Σ_t m_t ||y_t − ŷ_t||²` at the solution.
    pub objective: f64,
    /// The reconstruction `ŷ`, `L · D` values.
    pub reconstruction: Vec<f64>,
    /// Largest `|H_{p,q,t} − H_{p,q+1,t+1}|` at the solution.
    pub largest_slip: f64,
}

/// Sparse matrix from triplets (duplicates summed).
fn csc(rows: usize, cols: usize, triplets: &[(usize, usize, f64)]) -> CscMatrix<f64> {
    let mut by_column: Vec<Vec<(usize, f64)>> = vec![Vec::new(); cols];
    for &(r, c, v) in triplets {
        by_column[c].push((r, v));
    }
    let mut colptr = vec![0];
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    for column in &mut by_column {
        column.sort_by_key(|e| e.0);
        let mut last: Option<usize> = None;
        for &(r, v) in column.iter() {
            if last == Some(r) {
                *nzval.last_mut().expect("an entry was pushed") += v;
            } else {
                rowval.push(r);
                nzval.push(v);
                last = Some(r);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// Encodes `frames` (`L · D`, the dictionary's units) under the soft diagonal
/// constraint `α ≥ 0` and coverage `δ`, to Clarabel's tolerances (relative
/// gap 1e-9).
pub fn encode_soft(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
    alpha: f64,
) -> Result<SoftEncoding> {
    if !(alpha.is_finite() && alpha >= 0.0 && delta.is_finite() && delta >= 0.0) {
        return Err(Error::new(format!(
            "soft encoding: α = {alpha} and δ = {delta} must be finite and ≥ 0"
        )));
    }
    let prims = dict.primitives();
    let d = prims.channels();
    if d == 0 || !frames.len().is_multiple_of(d) {
        return Err(Error::new(format!(
            "soft encoding: {} values are not frames of {d} channels",
            frames.len()
        )));
    }
    let l = frames.len() / d;
    if mask.is_some_and(|m| m.len() != l) {
        return Err(Error::new(
            "soft encoding: the mask does not have one entry a frame",
        ));
    }
    let lengths: Vec<usize> = (0..prims.count()).map(|p| prims.length(p)).collect();
    let per_frame: usize = lengths.iter().sum();
    // H_{p,q,t} at t·ΣQ + offset_p + q; then e_t (observed frames only).
    let offsets: Vec<usize> = lengths
        .iter()
        .scan(0, |at, &q| {
            let here = *at;
            *at += q;
            Some(here)
        })
        .collect();
    let h = |p: usize, q: usize, t: usize| t * per_frame + offsets[p] + q;
    let observed: Vec<usize> = (0..l).filter(|&t| mask.is_none_or(|m| m[t])).collect();
    let nh = l * per_frame;
    let n = nh + observed.len() * d;
    let quadratic = csc(n, n, &(nh..n).map(|i| (i, i, 1.0)).collect::<Vec<_>>());
    let linear = vec![0.0; n];
    let mut triplets = Vec::new();
    let mut b = Vec::new();
    // e_t + Σ H_{p,q,t} w_{p,q} = y_t.
    for (k, &t) in observed.iter().enumerate() {
        for c in 0..d {
            let row = b.len();
            triplets.push((row, nh + k * d + c, 1.0));
            for (p, &q_len) in lengths.iter().enumerate() {
                for q in 0..q_len {
                    let w = prims.column(p, q)[c];
                    if w != 0.0 {
                        triplets.push((row, h(p, q, t), w));
                    }
                }
            }
            b.push(frames[t * d + c]);
        }
    }
    let equalities = b.len();
    // Box, coverage and the soft diagonal, as A x + s = b, s ≥ 0.
    for t in 0..l {
        for (p, &q_len) in lengths.iter().enumerate() {
            for q in 0..q_len {
                let row = b.len();
                triplets.push((row, h(p, q, t), 1.0));
                b.push(1.0);
                triplets.push((row + 1, h(p, q, t), -1.0));
                b.push(0.0);
                if q + 1 < q_len && t + 1 < l {
                    let row = b.len();
                    triplets.push((row, h(p, q, t), 1.0));
                    triplets.push((row, h(p, q + 1, t + 1), -1.0));
                    b.push(alpha);
                    triplets.push((row + 1, h(p, q, t), -1.0));
                    triplets.push((row + 1, h(p, q + 1, t + 1), 1.0));
                    b.push(alpha);
                }
            }
        }
        let row = b.len();
        for i in 0..per_frame {
            triplets.push((row, t * per_frame + i, 1.0));
        }
        b.push(delta);
    }
    let constraints = csc(b.len(), n, &triplets);
    let cones: Vec<SupportedConeT<f64>> = vec![
        ZeroConeT(equalities),
        NonnegativeConeT(b.len() - equalities),
    ];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_rel(1e-9)
        .tol_gap_abs(1e-12)
        .tol_feas(1e-10)
        .max_iter(200)
        .build()
        .map_err(|e| Error::new(format!("soft encoding: settings: {e:?}")))?;
    let mut solver = DefaultSolver::new(&quadratic, &linear, &constraints, &b, &cones, settings)
        .map_err(|e| Error::new(format!("soft encoding: {e:?}")))?;
    solver.solve();
    let status = solver.solution.status;
    if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
        return Err(Error::new(format!(
            "soft encoding: Clarabel ended {status:?}"
        )));
    }
    let x = &solver.solution.x;
    let mut reconstruction = vec![0.0; l * d];
    let mut largest_slip = 0.0f64;
    for t in 0..l {
        for (p, &q_len) in lengths.iter().enumerate() {
            for q in 0..q_len {
                let v = x[h(p, q, t)].clamp(0.0, 1.0);
                if v != 0.0 {
                    for (y, &w) in reconstruction[t * d..(t + 1) * d]
                        .iter_mut()
                        .zip(prims.column(p, q))
                    {
                        *y += v * w;
                    }
                }
                if q + 1 < q_len && t + 1 < l {
                    largest_slip = largest_slip.max((x[h(p, q, t)] - x[h(p, q + 1, t + 1)]).abs());
                }
            }
        }
    }
    let objective = stprim_core::model::masked_half_sq_error(frames, &reconstruction, mask, d);
    Ok(SoftEncoding {
        objective,
        reconstruction,
        largest_slip,
    })
}
