//! The dictionary update of training (SPEC §3, the "W-step"): for fixed
//! activations of one or more sequences,
//!
//! ```text
//! minimize_W  ½ Σ_seq Σ_t m_t ||y_t − ŷ_t||²  +  (λ/2) Σ_p ||∇² W_p||²_F  +  η Ω(W)
//! ```
//!
//! with `∇²` the second difference along each primitive's frames and `Ω`
//! the tensor group norm: `ℓ_{2,1,1}(W) = Σ_p Σ_q ||w_{p,q}||₂` (per-frame
//! groups: primitives shrink and can vanish) or `ℓ_{2,2,1}(W) = Σ_p ||W_p||_F`.
//!
//! Solved by monotone FISTA (Beck & Teboulle's MFISTA) with backtracking: the
//! smooth part's gradient is the correlation of activations with residuals
//! plus `λ ∇²ᵀ∇² W`, the prox of `Ω` is an exact block soft-threshold, and
//! the objective never increases from one iteration to the next. The stopping
//! test is the norm of the proximal-gradient step (zero exactly at the
//! optimum).

use stprim_core::model::{masked_half_sq_error, Primitives};

/// The tensor group norm Ω.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroupNorm {
    /// `Σ_p Σ_q ||w_{p,q}||₂`: one group per frame of a primitive.
    L211,
    /// `Σ_p ||W_p||_F`: one group per primitive.
    L221,
}

/// One training sequence with its (fixed) activations.
#[derive(Debug, Clone, Copy)]
pub struct Sequence<'a> {
    /// Frames, `L · D` values.
    pub frames: &'a [f64],
    /// Observed frames (`None`: all).
    pub mask: Option<&'a [bool]>,
    /// Activations in the layout of `Primitives::activation_index`.
    pub activations: &'a [f64],
}

/// The W-step problem.
#[derive(Debug, Clone, Copy)]
pub struct WProblem<'a> {
    /// Channels `D`.
    pub channels: usize,
    /// Lengths `Q_p`.
    pub lengths: &'a [usize],
    /// Sequences and their activations.
    pub sequences: &'a [Sequence<'a>],
    /// Smoothness weight λ.
    pub lambda: f64,
    /// Group-norm weight η.
    pub eta: f64,
    /// Which group norm.
    pub norm: GroupNorm,
}

/// How the W-step ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WReport {
    /// Objective at the returned weights.
    pub objective: f64,
    /// Objective at the starting weights.
    pub initial: f64,
    /// Iterations taken.
    pub iterations: usize,
    /// Relative norm of the proximal-gradient step at the returned weights
    /// (when last checked).
    pub step: f64,
    /// Whether `step ≤ tolerance`.
    pub converged: bool,
}

impl WProblem<'_> {
    /// Scalars of `W` in the stride layout (`stride = max Q · D`).
    pub fn stride(&self) -> usize {
        self.lengths.iter().copied().max().unwrap_or(0) * self.channels
    }

    fn view<'w>(&'w self, w: &'w [f64]) -> Primitives<'w, f64> {
        Primitives::new(self.channels, self.lengths, w, self.stride()).expect("valid W-step shapes")
    }

    /// The smooth part: data + smoothness.
    pub fn smooth(&self, w: &[f64]) -> f64 {
        let prims = self.view(w);
        let mut f = 0.0;
        for seq in self.sequences {
            let mut yhat = vec![0.0; seq.frames.len()];
            prims.reconstruct(seq.activations, &mut yhat);
            f += masked_half_sq_error(seq.frames, &yhat, seq.mask, self.channels);
        }
        f + 0.5 * self.lambda * self.curvature_sq(w)
    }

    /// `Σ_p ||∇² W_p||²_F`.
    fn curvature_sq(&self, w: &[f64]) -> f64 {
        let d = self.channels;
        let stride = self.stride();
        let mut s = 0.0;
        for (p, &q_len) in self.lengths.iter().enumerate() {
            for q in 1..q_len.saturating_sub(1) {
                for c in 0..d {
                    let at = |k: usize| w[p * stride + k * d + c];
                    let v = at(q + 1) - 2.0 * at(q) + at(q - 1);
                    s += v * v;
                }
            }
        }
        s
    }

    /// `Ω(W)`.
    pub fn group_norm(&self, w: &[f64]) -> f64 {
        let d = self.channels;
        let stride = self.stride();
        let mut s = 0.0;
        for (p, &q_len) in self.lengths.iter().enumerate() {
            let prim = &w[p * stride..p * stride + q_len * d];
            match self.norm {
                GroupNorm::L211 => {
                    s += prim.chunks_exact(d).map(norm).sum::<f64>();
                }
                GroupNorm::L221 => s += norm(prim),
            }
        }
        s
    }

    /// The full objective.
    pub fn objective(&self, w: &[f64]) -> f64 {
        self.smooth(w) + self.eta * self.group_norm(w)
    }

    /// Gradient of the smooth part into `g` (same layout as `w`).
    pub fn gradient(&self, w: &[f64], g: &mut [f64]) {
        let d = self.channels;
        let stride = self.stride();
        g.iter_mut().for_each(|v| *v = 0.0);
        let prims = self.view(w);
        for seq in self.sequences {
            let l = seq.frames.len() / d;
            let mut r = vec![0.0; seq.frames.len()];
            prims.reconstruct(seq.activations, &mut r);
            for t in 0..l {
                let keep = seq.mask.is_none_or(|m| m[t]);
                for c in 0..d {
                    r[t * d + c] = if keep {
                        r[t * d + c] - seq.frames[t * d + c]
                    } else {
                        0.0
                    };
                }
            }
            // ∂/∂w_{p,q} = Σ_s a_p(s) r_{s+q}.
            let mut k = 0;
            for (p, &q_len) in self.lengths.iter().enumerate() {
                let first = 1 - q_len as isize;
                for j in 0..prims.onsets(p, l) {
                    let a = seq.activations[k];
                    k += 1;
                    if a == 0.0 {
                        continue;
                    }
                    let s = first + j as isize;
                    for q in (-s).max(0) as usize..q_len.min((l as isize - s) as usize) {
                        let t = (s + q as isize) as usize;
                        let gq = &mut g[p * stride + q * d..p * stride + (q + 1) * d];
                        for (gv, &rv) in gq.iter_mut().zip(&r[t * d..(t + 1) * d]) {
                            *gv += a * rv;
                        }
                    }
                }
            }
        }
        // λ ∇²ᵀ ∇² W.
        if self.lambda > 0.0 {
            for (p, &q_len) in self.lengths.iter().enumerate() {
                for q in 1..q_len.saturating_sub(1) {
                    for c in 0..d {
                        let at = |k: usize| p * stride + k * d + c;
                        let v = self.lambda * (w[at(q + 1)] - 2.0 * w[at(q)] + w[at(q - 1)]);
                        g[at(q + 1)] += v;
                        g[at(q)] -= 2.0 * v;
                        g[at(q - 1)] += v;
                    }
                }
            }
        }
    }

    /// The exact prox of `t·η·Ω`: block soft-thresholding, in place.
    pub fn prox(&self, w: &mut [f64], t: f64) {
        let d = self.channels;
        let stride = self.stride();
        let kappa = t * self.eta;
        for (p, &q_len) in self.lengths.iter().enumerate() {
            let prim = &mut w[p * stride..p * stride + q_len * d];
            match self.norm {
                GroupNorm::L211 => {
                    for c in prim.chunks_exact_mut(d) {
                        shrink(c, kappa);
                    }
                }
                GroupNorm::L221 => shrink(prim, kappa),
            }
        }
    }
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `v ← max(0, 1 − κ/||v||) v`.
fn shrink(v: &mut [f64], kappa: f64) {
    let n = norm(v);
    let f = if n > kappa { 1.0 - kappa / n } else { 0.0 };
    v.iter_mut().for_each(|x| *x *= f);
}

/// Iterations between optimality checks (each costs a gradient).
const CHECK_EVERY: usize = 10;

/// `||x − prox(x − ∇f(x)/L)|| / ||x||`.
fn gradient_mapping(
    problem: &WProblem<'_>,
    x: &[f64],
    lipschitz: f64,
    g: &mut [f64],
    z: &mut [f64],
) -> f64 {
    problem.gradient(x, g);
    for i in 0..x.len() {
        z[i] = x[i] - g[i] / lipschitz;
    }
    problem.prox(z, 1.0 / lipschitz);
    let d: f64 = x
        .iter()
        .zip(z.iter())
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    d / norm(x).max(1e-300)
}

/// Solves the W-step from `w` (updated in place) to a relative
/// proximal-gradient step of `tolerance`, or `max_iterations`.
pub fn solve(
    problem: &WProblem<'_>,
    w: &mut [f64],
    tolerance: f64,
    max_iterations: usize,
) -> WReport {
    let n = w.len();
    let initial = problem.objective(w);
    let mut best = initial;
    let mut x = w.to_vec(); // x_k: the monotone iterate
    let mut y = w.to_vec(); // the extrapolated point
    let mut z = vec![0.0; n];
    let mut g = vec![0.0; n];
    let mut t_k = 1.0f64;
    // A first step size from the gradient's scale; backtracking corrects it.
    let mut lipschitz = 1.0f64;
    let mut step = f64::INFINITY;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        problem.gradient(&y, &mut g);
        let fy = problem.smooth(&y);
        // Backtracking: the quadratic model must majorize the smooth part.
        loop {
            for i in 0..n {
                z[i] = y[i] - g[i] / lipschitz;
            }
            problem.prox(&mut z, 1.0 / lipschitz);
            let mut model = fy;
            let mut dist = 0.0;
            for i in 0..n {
                let dz = z[i] - y[i];
                model += g[i] * dz;
                dist += dz * dz;
            }
            model += 0.5 * lipschitz * dist;
            if problem.smooth(&z) <= model * (1.0 + 1e-12) + 1e-300 {
                break;
            }
            lipschitz *= 2.0;
        }
        let fz = problem.objective(&z);
        let t_next = (1.0 + (1.0 + 4.0 * t_k * t_k).sqrt()) / 2.0;
        // MFISTA: keep the better of z and x; extrapolate from both.
        let x_old = x.clone();
        if fz <= best {
            best = fz;
            x.copy_from_slice(&z);
        }
        for i in 0..n {
            y[i] =
                x[i] + (t_k / t_next) * (z[i] - x[i]) + ((t_k - 1.0) / t_next) * (x[i] - x_old[i]);
        }
        t_k = t_next;
        // Optimality: the proximal-gradient step at the monotone iterate
        // (zero exactly at the optimum), checked every few iterations.
        if iterations % CHECK_EVERY == 0 || iterations == max_iterations {
            step = gradient_mapping(problem, &x, lipschitz, &mut g, &mut z);
            if step <= tolerance {
                break;
            }
        }
        // Let the step grow back a little (the curvature varies).
        lipschitz *= 0.9;
    }
    w.copy_from_slice(&x);
    WReport {
        objective: best,
        initial,
        iterations,
        step,
        converged: step <= tolerance,
    }
}
