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
//!
//! The paper's unsquared form ([`Loss::Paper`]) is [`solve_paper`]: a
//! sequence of such squared problems that majorize it, stopped by a duality
//! gap.

mod fista;

use stprim_core::model::{masked_half_sq_error, Primitives};

pub use fista::{solve, solve_paper, TAU_FLOOR};

/// The tensor group norm Ω.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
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

/// Fully observed sequences, each with its activations.
pub fn unmasked<'a>(frames: &'a [Vec<f64>], activations: &'a [Vec<f64>]) -> Vec<Sequence<'a>> {
    frames
        .iter()
        .zip(activations)
        .map(|(f, a)| Sequence {
            frames: f,
            mask: None,
            activations: a,
        })
        .collect()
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
    /// Per-primitive smoothness weights, replacing λ if given (the paper's
    /// loss is solved as a sequence of such problems). An infinite weight
    /// keeps the primitive straight (zero curvature: `W_p(q) = α + β q`)
    /// as a constraint: under `L221` the prox is then the projection onto
    /// straight primitives, then the shrink; under `L211` (no such prox)
    /// the groups of a straight primitive need [`majorized`](Self::majorized).
    pub lambda_per_primitive: Option<&'a [f64]>,
    /// Under `L211`, the group terms `η ||w_{p,q}||` of straight
    /// primitives replaced by quadratics `(c_{p,q}/2) ||w_{p,q}||²`
    /// (`c` at `p · max Q + q`; the majorizer of the paper's loss, its
    /// constant left out), so that their prox is the projection alone.
    pub majorized: Option<&'a [f64]>,
    /// Group-norm weight η.
    pub eta: f64,
    /// Which group norm.
    pub norm: GroupNorm,
}

/// Which data and smoothness terms the W-step (and training) minimize.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Loss {
    /// `½ Σ m_t ||y_t − ŷ_t||² + (λ/2) Σ_p ||∇²W_p||²_F + ηΩ(W)` (SPEC §3).
    Squared,
    /// The paper's unsquared norms:
    /// `||M(Y − Ŷ)||_F + λ Σ_p ||∇²W_p||_F + ηΩ(W)`.
    Paper,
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
        f + self.smoothness(w)
    }

    /// `(λ/2) Σ_p ||∇²W_p||²_F` over the primitives that are not straight,
    /// and the [`majorized`](Self::majorized) groups' quadratics.
    fn smoothness(&self, w: &[f64]) -> f64 {
        let curvature = self.curvature_sq(w);
        let curved = 0.5
            * (0..self.lengths.len())
                .filter(|&p| !self.straight(p))
                .map(|p| self.lambda_of(p) * curvature[p])
                .sum::<f64>();
        let mut quadratic = 0.0;
        self.each_majorized(|at, c| {
            quadratic += 0.5 * c * w[at..at + self.channels].iter().map(|v| v * v).sum::<f64>();
        });
        curved + quadratic
    }

    /// Calls `f(offset, c)` for every group of a straight primitive
    /// whose term is [`majorized`](Self::majorized).
    fn each_majorized(&self, mut f: impl FnMut(usize, f64)) {
        let (Some(weights), GroupNorm::L211) = (self.majorized, self.norm) else {
            return;
        };
        let d = self.channels;
        let qmax = self.stride() / d.max(1);
        for (p, &q_len) in self.lengths.iter().enumerate() {
            if self.straight(p) {
                for q in 0..q_len {
                    f(p * qmax * d + q * d, weights[p * qmax + q]);
                }
            }
        }
    }

    /// Whether primitive `p`'s groups are in [`majorized`](Self::majorized)
    /// rather than in the group norm.
    fn groups_majorized(&self, p: usize) -> bool {
        self.majorized.is_some() && self.norm == GroupNorm::L211 && self.straight(p)
    }

    /// Whether primitive `p` is constrained to zero curvature.
    fn straight(&self, p: usize) -> bool {
        self.lambda_of(p) == f64::INFINITY
    }

    /// λ of primitive `p`.
    fn lambda_of(&self, p: usize) -> f64 {
        self.lambda_per_primitive
            .and_then(|l| l.get(p).copied())
            .unwrap_or(self.lambda)
    }

    /// `||∇² W_p||²_F` of every primitive.
    fn curvature_sq(&self, w: &[f64]) -> Vec<f64> {
        let d = self.channels;
        let stride = self.stride();
        let mut out = vec![0.0; self.lengths.len()];
        for (p, &q_len) in self.lengths.iter().enumerate() {
            for q in 1..q_len.saturating_sub(1) {
                for c in 0..d {
                    let at = |k: usize| w[p * stride + k * d + c];
                    let v = at(q + 1) - 2.0 * at(q) + at(q - 1);
                    out[p] += v * v;
                }
            }
        }
        out
    }

    /// `Σ_seq Σ_t m_t ||y_t − ŷ_t||²`.
    fn residual_sq(&self, w: &[f64]) -> f64 {
        let prims = self.view(w);
        let mut f = 0.0;
        for seq in self.sequences {
            let mut yhat = vec![0.0; seq.frames.len()];
            prims.reconstruct(seq.activations, &mut yhat);
            f += 2.0 * masked_half_sq_error(seq.frames, &yhat, seq.mask, self.channels);
        }
        f
    }

    /// `Σ_seq Σ_t m_t <ŷ_t − y_t, y_t>`.
    fn residual_dot_frames(&self, w: &[f64]) -> f64 {
        let prims = self.view(w);
        let d = self.channels;
        let mut f = 0.0;
        for seq in self.sequences {
            let mut yhat = vec![0.0; seq.frames.len()];
            prims.reconstruct(seq.activations, &mut yhat);
            for (t, (a, y)) in yhat
                .chunks_exact(d)
                .zip(seq.frames.chunks_exact(d))
                .enumerate()
            {
                if seq.mask.is_none_or(|m| m[t]) {
                    f += a.iter().zip(y).map(|(a, y)| (a - y) * y).sum::<f64>();
                }
            }
        }
        f
    }

    /// The dual point of the paper's W-step at `w` (see [`solve_paper`]):
    /// returns `τ₀ = ||R||` and the factor `θ ≤ 1` that makes
    /// `θ (R/τ₀, y_p)` dual feasible. For each primitive the curvature part
    /// `y_p` (any point of the λ-ball) is chosen to bring the group norm's
    /// dual constraint within `η`: the direction of `∇²W_p` if it is
    /// clearly nonzero, else found by projected gradient (a primitive whose
    /// curvature the norm drove to zero has a whole ball of choices).
    fn paper_dual_scale(&self, w: &[f64], floor: f64, g: &mut [f64]) -> (f64, f64) {
        let d = self.channels;
        let stride = self.stride();
        let tau0 = self.residual_sq(w).sqrt().max(floor);
        let zeros = vec![0.0; self.lengths.len()];
        let data_only = WProblem {
            lambda_per_primitive: Some(&zeros),
            ..*self
        };
        data_only.gradient(w, g);
        let curvature = self.curvature_sq(w);
        let mut worst = 0.0f64;
        for (p, &q_len) in self.lengths.iter().enumerate() {
            let c: Vec<f64> = g[p * stride..p * stride + q_len * d]
                .iter()
                .map(|v| v / tau0)
                .collect();
            let inner = q_len.saturating_sub(2) * d;
            // u ∈ R^{(Q−2)·D}, ||u|| ≤ λ; v = c + ∇²ᵀu.
            let second = |x: &[f64], q: usize, k: usize| {
                x[(q + 1) * d + k] - 2.0 * x[q * d + k] + x[(q - 1) * d + k]
            };
            let mut u = vec![0.0; inner];
            let cn = curvature[p].sqrt();
            if cn > 1e-9 * norm(&w[p * stride..p * stride + q_len * d]).max(1e-300) {
                let wp = &w[p * stride..p * stride + q_len * d];
                for q in 1..q_len - 1 {
                    for k in 0..d {
                        u[(q - 1) * d + k] = self.lambda * second(wp, q, k) / cn;
                    }
                }
            }
            let v_of = |u: &[f64]| {
                let mut v = c.clone();
                for q in 1..q_len.saturating_sub(1) {
                    for k in 0..d {
                        let x = u[(q - 1) * d + k];
                        v[(q + 1) * d + k] += x;
                        v[q * d + k] -= 2.0 * x;
                        v[(q - 1) * d + k] += x;
                    }
                }
                v
            };
            let groups = |v: &[f64]| -> f64 {
                match self.norm {
                    GroupNorm::L211 => v.chunks_exact(d).map(norm).fold(0.0, f64::max),
                    GroupNorm::L221 => norm(v),
                }
            };
            let mut v = v_of(&u);
            if inner > 0 && self.lambda > 0.0 && groups(&v) > self.eta {
                // The optimality conditions fix v on the nonzero groups,
                // `v_g = −η w_g/||w_g||`; aim at 0 on the others. Least
                // squares in u: (∇²∇²ᵀ) u = ∇² (target − c), per channel.
                let wp = &w[p * stride..p * stride + q_len * d];
                let mut target = vec![0.0; q_len * d];
                match self.norm {
                    GroupNorm::L211 => {
                        for (t, wq) in target.chunks_exact_mut(d).zip(wp.chunks_exact(d)) {
                            let n = norm(wq);
                            if n > 0.0 {
                                t.iter_mut()
                                    .zip(wq)
                                    .for_each(|(a, b)| *a = -self.eta * b / n);
                            }
                        }
                    }
                    GroupNorm::L221 => {
                        let n = norm(wp);
                        if n > 0.0 {
                            target
                                .iter_mut()
                                .zip(wp)
                                .for_each(|(a, b)| *a = -self.eta * b / n);
                        }
                    }
                }
                let m = q_len - 2;
                let mut normal = nalgebra::DMatrix::<f64>::zeros(m, m);
                for i in 0..m {
                    for (off, val) in [(-2i64, 1.0), (-1, -4.0), (0, 6.0), (1, -4.0), (2, 1.0)] {
                        let j = i as i64 + off;
                        if j >= 0 && (j as usize) < m {
                            normal[(i, j as usize)] = val;
                        }
                    }
                }
                if let Some(chol) = normal.clone().cholesky() {
                    let rhs: Vec<f64> = target.iter().zip(&c).map(|(t, c)| t - c).collect();
                    for k in 0..d {
                        let b = nalgebra::DVector::from_iterator(
                            m,
                            (1..q_len - 1).map(|q| second(&rhs, q, k)),
                        );
                        let x = chol.solve(&b);
                        for q in 0..m {
                            u[q * d + k] = x[q];
                        }
                    }
                    let un = norm(&u);
                    if un > self.lambda {
                        u.iter_mut().for_each(|x| *x *= self.lambda / un);
                    }
                    v = v_of(&u);
                }
                if groups(&v) > self.eta {
                    // Still outside (a primitive at zero, or the ball is
                    // tight): accelerated projected gradient on
                    // Σ_g max(0, ||v_g|| − η')² over the ball, η' a hair
                    // inside η (the squared distance is smooth, with a
                    // Lipschitz gradient: `Σ max(0, ||v_g||² − η²)` is not,
                    // and made the iterates wander off).
                    let inside = self.eta * (1.0 - 1e-9);
                    let hinge_grad = |v: &[f64]| {
                        let mut dv = vec![0.0; v.len()];
                        let chunk = match self.norm {
                            GroupNorm::L211 => d,
                            GroupNorm::L221 => v.len(),
                        };
                        for (gq, vq) in dv.chunks_exact_mut(chunk).zip(v.chunks_exact(chunk)) {
                            let n = norm(vq);
                            if n > inside {
                                let f = 2.0 * (n - inside) / n;
                                gq.iter_mut().zip(vq).for_each(|(a, b)| *a = f * b);
                            }
                        }
                        dv
                    };
                    let project = |u: &mut [f64]| {
                        let un = norm(u);
                        if un > self.lambda {
                            u.iter_mut().for_each(|x| *x *= self.lambda / un);
                        }
                    };
                    let (mut x, mut t) = (u.clone(), 1.0f64);
                    let mut yv = u.clone();
                    for _ in 0..3000 {
                        let dv = hinge_grad(&v_of(&yv));
                        let mut next = yv.clone();
                        for q in 1..q_len - 1 {
                            for k in 0..d {
                                next[(q - 1) * d + k] -= second(&dv, q, k) / 32.0;
                            }
                        }
                        project(&mut next);
                        let t_next = (1.0 + (1.0 + 4.0 * t * t).sqrt()) / 2.0;
                        for i in 0..next.len() {
                            yv[i] = next[i] + (t - 1.0) / t_next * (next[i] - x[i]);
                        }
                        project(&mut yv);
                        x = next;
                        t = t_next;
                        if groups(&v_of(&x)) <= self.eta {
                            break;
                        }
                    }
                    if groups(&v_of(&x)) < groups(&v) {
                        v = v_of(&x);
                    }
                }
            }
            worst = worst.max(groups(&v));
        }
        let theta = if worst > self.eta {
            self.eta / worst
        } else {
            1.0
        };
        (tau0, theta)
    }

    /// The dual norm of `Ω` at `v` (same layout as `W`): the largest group
    /// norm.
    pub fn group_dual_norm(&self, v: &[f64]) -> f64 {
        let d = self.channels;
        let stride = self.stride();
        let mut m = 0.0f64;
        for (p, &q_len) in self.lengths.iter().enumerate() {
            let prim = &v[p * stride..p * stride + q_len * d];
            match self.norm {
                GroupNorm::L211 => {
                    for c in prim.chunks_exact(d) {
                        m = m.max(norm(c));
                    }
                }
                GroupNorm::L221 => m = m.max(norm(prim)),
            }
        }
        m
    }

    /// The paper's objective: `||M(Y − Ŷ)||_F + λ Σ_p ||∇²W_p||_F + ηΩ(W)`.
    pub fn paper_objective(&self, w: &[f64]) -> f64 {
        let smooth: f64 = self.curvature_sq(w).iter().map(|c| c.sqrt()).sum();
        self.residual_sq(w).sqrt() + self.lambda * smooth + self.eta * self.group_norm(w)
    }

    /// `Ω(W)`.
    pub fn group_norm(&self, w: &[f64]) -> f64 {
        let d = self.channels;
        let stride = self.stride();
        let mut s = 0.0;
        for (p, &q_len) in self.lengths.iter().enumerate() {
            let prim = &w[p * stride..p * stride + q_len * d];
            match self.norm {
                GroupNorm::L211 if self.groups_majorized(p) => {}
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
        self.data_gradient(w, g);
        self.add_smoothness_gradient(w, g);
    }

    /// `½ Σ_seq Σ_t m_t ||y_t − ŷ_t||²`.
    fn data_term(&self, w: &[f64]) -> f64 {
        0.5 * self.residual_sq(w)
    }

    /// Gradient of the data term into `g`.
    fn data_gradient(&self, w: &[f64], g: &mut [f64]) {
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
    }

    /// `g += λ ∇²ᵀ∇² W`, the smoothness term's gradient.
    fn add_smoothness_gradient(&self, w: &[f64], g: &mut [f64]) {
        let d = self.channels;
        let stride = self.stride();
        for (p, &q_len) in self.lengths.iter().enumerate() {
            let lambda = self.lambda_of(p);
            if lambda > 0.0 && lambda.is_finite() {
                for q in 1..q_len.saturating_sub(1) {
                    for c in 0..d {
                        let at = |k: usize| p * stride + k * d + c;
                        let v = lambda * (w[at(q + 1)] - 2.0 * w[at(q)] + w[at(q - 1)]);
                        g[at(q + 1)] += v;
                        g[at(q)] -= 2.0 * v;
                        g[at(q - 1)] += v;
                    }
                }
            }
        }
        self.each_majorized(|at, c| {
            for k in at..at + d {
                g[k] += c * w[k];
            }
        });
    }

    /// The exact prox of `t·η·Ω`: block soft-thresholding, in place.
    pub fn prox(&self, w: &mut [f64], t: f64) {
        let d = self.channels;
        let stride = self.stride();
        let kappa = t * self.eta;
        for (p, &q_len) in self.lengths.iter().enumerate() {
            let prim = &mut w[p * stride..p * stride + q_len * d];
            if self.straight(p) {
                assert!(
                    self.norm == GroupNorm::L221 || self.groups_majorized(p),
                    "a straight primitive's frame groups must be majorized"
                );
                straighten(prim, d);
            }
            match self.norm {
                GroupNorm::L211 if self.groups_majorized(p) => {}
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

/// Projects a primitive (`Q·D` values, frame-major) onto the straight ones,
/// `w_q = α + β q`, channel by channel.
pub(crate) fn straighten(prim: &mut [f64], d: usize) {
    let q_len = prim.len() / d.max(1);
    let mean = (q_len as f64 - 1.0) / 2.0;
    let spread: f64 = (0..q_len).map(|q| (q as f64 - mean).powi(2)).sum();
    for c in 0..d {
        let level = (0..q_len).map(|q| prim[q * d + c]).sum::<f64>() / q_len as f64;
        let slope = if spread > 0.0 {
            (0..q_len)
                .map(|q| (q as f64 - mean) * prim[q * d + c])
                .sum::<f64>()
                / spread
        } else {
            0.0
        };
        for q in 0..q_len {
            prim[q * d + c] = level + slope * (q as f64 - mean);
        }
    }
}

/// `v ← max(0, 1 − κ/||v||) v`.
fn shrink(v: &mut [f64], kappa: f64) {
    let n = norm(v);
    let f = if n > kappa { 1.0 - kappa / n } else { 0.0 };
    v.iter_mut().for_each(|x| *x *= f);
}
