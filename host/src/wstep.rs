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
    /// loss is solved as a sequence of such problems).
    pub lambda_per_primitive: Option<&'a [f64]>,
    /// Group-norm weight η.
    pub eta: f64,
    /// Which group norm.
    pub norm: GroupNorm,
}

/// Which data and smoothness terms the W-step (and training) minimize.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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

    /// `(λ/2) Σ_p ||∇²W_p||²_F`.
    fn smoothness(&self, w: &[f64]) -> f64 {
        let curvature = self.curvature_sq(w);
        0.5 * (0..self.lengths.len())
            .map(|p| self.lambda_of(p) * curvature[p])
            .sum::<f64>()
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
                    // Σ_g max(0, ||v_g||² − η²) over the ball.
                    let eta2 = self.eta * self.eta;
                    let hinge_grad = |v: &[f64]| {
                        let mut dv = vec![0.0; v.len()];
                        let chunk = match self.norm {
                            GroupNorm::L211 => d,
                            GroupNorm::L221 => v.len(),
                        };
                        for (gq, vq) in dv.chunks_exact_mut(chunk).zip(v.chunks_exact(chunk)) {
                            if vq.iter().map(|x| x * x).sum::<f64>() > eta2 {
                                gq.iter_mut().zip(vq).for_each(|(a, b)| *a = 2.0 * b);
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
            if lambda > 0.0 {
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

/// The data term as a quadratic in `W`, for the many evaluations of one
/// W-step: about a reference point `W₀` where value `f₀` and gradient
/// `g₀` are computed exactly (from the reconstruction),
///
/// ```text
/// ½ Σ_seq Σ_t m_t ||y_t − ŷ_t||² = f₀ + <g₀, Δ> + ½ Σ_{r,r'} C_{rr'} <Δ_r, Δ_{r'}>,   Δ = W − W₀,
/// ```
///
/// over the rows `r = (p, q)` of the stride layout (`w_r` at `r·D`), with
/// `C_{(p,q),(p',q')} = Σ_t m_t a_p(t−q) a_{p'}(t−q')`. A gradient is then
/// one product with `C` (`(ΣQ_p)²·D`) instead of a reconstruction and a
/// correlation over every frame and activation (`2·nnz(a)·Q·D`, several
/// times more with the smeared activations of training), and `C` itself
/// costs about as much as one of those: per pair of primitives and lag, a
/// prefix sum of `a_p(u)·a_{p'}(u + lag)` gives every entry of that lag;
/// masked frames are then taken out one by one. Expanding about a recent
/// `W₀` rather than zero keeps the value exact where the fit is close (the
/// form `½WᵀCW − <B, W> + c₀` would cancel to noise); the solver moves
/// `W₀` to its iterate at every optimality check.
struct DataQuadratic {
    used: Vec<usize>,
    c: nalgebra::DMatrix<f64>,
    origin: Vec<f64>,
    value: f64,
    gradient: Vec<f64>,
}

impl DataQuadratic {
    fn new(problem: &WProblem<'_>, origin: &[f64]) -> Self {
        let d = problem.channels;
        let lengths = problem.lengths;
        let qmax = lengths.iter().copied().max().unwrap_or(0);
        let np = lengths.len();
        let rows = np * qmax;
        let used: Vec<usize> = (0..np)
            .flat_map(|p| (0..lengths[p]).map(move |q| p * qmax + q))
            .collect();
        let mut c = vec![0.0; rows * rows];
        for seq in problem.sequences {
            let l = seq.frames.len() / d.max(1);
            let li = l as isize;
            let mut offsets = Vec::with_capacity(np);
            let mut at = 0;
            for &q in lengths {
                offsets.push(at);
                at += l + q - 1;
            }
            let act = |p: usize, s: isize| -> f64 {
                let first = 1 - lengths[p] as isize;
                if s < first || s >= li {
                    0.0
                } else {
                    seq.activations[offsets[p] + (s - first) as usize]
                }
            };
            // Every frame first: Σ_{t=0}^{L−1} a_p(t−q) a_{p'}(t−q') is a
            // window of the lag q − q' products, u = t − q in [−q, L−1−q].
            let mut prefix = Vec::new();
            for (p, &qp) in lengths.iter().enumerate() {
                let lo = 1 - qp as isize;
                for (pp, &qpp) in lengths.iter().enumerate() {
                    for lag in -(qpp as isize - 1)..qp as isize {
                        prefix.clear();
                        prefix.push(0.0);
                        let mut sum = 0.0;
                        for u in lo..li {
                            sum += act(p, u) * act(pp, u + lag);
                            prefix.push(sum);
                        }
                        for q in lag.max(0)..(qp as isize).min(qpp as isize + lag) {
                            let qq = q - lag;
                            let from = (-q - lo) as usize;
                            let to = (li - q - lo) as usize;
                            let r = p * qmax + q as usize;
                            let rr = pp * qmax + qq as usize;
                            c[r * rows + rr] += prefix[to] - prefix[from];
                        }
                    }
                }
            }
            // Then the masked frames out.
            let mut covering = Vec::new();
            for t in (0..l).filter(|&t| seq.mask.is_some_and(|m| !m[t])) {
                covering.clear();
                for (p, &q_len) in lengths.iter().enumerate() {
                    for q in 0..q_len {
                        let a = act(p, t as isize - q as isize);
                        if a != 0.0 {
                            covering.push((p * qmax + q, a));
                        }
                    }
                }
                for &(r, a) in &covering {
                    for &(rr, aa) in &covering {
                        c[r * rows + rr] -= a * aa;
                    }
                }
            }
        }
        let index: Vec<usize> = used.clone();
        let c = nalgebra::DMatrix::from_fn(index.len(), index.len(), |i, j| {
            c[index[i] * rows + index[j]]
        });
        let mut quad = DataQuadratic {
            used,
            c,
            origin: Vec::new(),
            value: 0.0,
            gradient: vec![0.0; origin.len()],
        };
        quad.rebase(problem, origin);
        quad
    }

    /// Moves the reference point to `origin`: value and gradient exactly.
    fn rebase(&mut self, problem: &WProblem<'_>, origin: &[f64]) {
        self.origin = origin.to_vec();
        self.value = problem.data_term(origin);
        problem.data_gradient(origin, &mut self.gradient);
    }

    /// The smooth part of `problem` at `w`, and its gradient into `g`.
    fn smooth_and_gradient(&self, problem: &WProblem<'_>, w: &[f64], g: &mut [f64]) -> f64 {
        let d = problem.channels;
        let k = self.used.len();
        // Δ as a K × D matrix (row i: frame `used[i]`), then CΔ in one
        // matrix product.
        let delta = nalgebra::DMatrix::from_fn(k, d, |i, c| {
            let at = self.used[i] * d + c;
            w[at] - self.origin[at]
        });
        let curved = &self.c * &delta;
        g.copy_from_slice(&self.gradient);
        // g = g₀ + CΔ, f = f₀ + <g₀ + ½CΔ, Δ>.
        let mut f = self.value;
        for (i, &r) in self.used.iter().enumerate() {
            for c in 0..d {
                let at = r * d + c;
                let (dv, cv) = (delta[(i, c)], curved[(i, c)]);
                f += dv * (self.gradient[at] + 0.5 * cv);
                g[at] += cv;
            }
        }
        problem.add_smoothness_gradient(w, g);
        f + problem.smoothness(w)
    }
}

/// Iterations between optimality checks (each costs a gradient).
const CHECK_EVERY: usize = 10;

/// `||x − prox(x − ∇f(x)/L)|| / ||x||`.
fn gradient_mapping(
    problem: &WProblem<'_>,
    quad: &DataQuadratic,
    x: &[f64],
    lipschitz: f64,
    g: &mut [f64],
    z: &mut [f64],
) -> f64 {
    quad.smooth_and_gradient(problem, x, g);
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
    let mut quad = DataQuadratic::new(problem, w);
    let mut scratch = vec![0.0; n];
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
    let mut fz_smooth;
    while iterations < max_iterations {
        iterations += 1;
        let fy = quad.smooth_and_gradient(problem, &y, &mut g);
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
            fz_smooth = quad.smooth_and_gradient(problem, &z, &mut scratch);
            if fz_smooth <= model * (1.0 + 1e-12) + 1e-300 {
                break;
            }
            lipschitz *= 2.0;
        }
        let fz = fz_smooth + problem.eta * problem.group_norm(&z);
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
            quad.rebase(problem, &x);
            step = gradient_mapping(problem, &quad, &x, lipschitz, &mut g, &mut z);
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

/// Smallest `τ` of [`solve_paper`], relative to the data's norm: a norm
/// whose optimum is zero (a primitive the smoothness made linear) is then
/// approached to within this, which keeps the rounds well conditioned and
/// costs at most about `λ · TAU_FLOOR` of the objective (relative), far
/// below the gaps it certifies.
pub const TAU_FLOOR: f64 = 1e-7;

/// Solves the W-step of the paper's loss ([`Loss::Paper`]) from `w`, in
/// place, to a relative duality gap of `tolerance`.
///
/// Each norm is its variational form, `||x|| = min_{τ>0} ||x||²/(2τ) + τ/2`
/// (equal at `τ = ||x||`, an upper bound for any `τ`), so fixing the `τ`s
/// gives a squared W-step with weights `λ_p = λ τ₀/τ_p` and `η τ₀`
/// ([`solve`]) whose objective majorizes the paper's: every round lowers
/// it. The `τ`s are the current norms, floored at a level that starts at the
/// data's norm and shrinks geometrically to [`TAU_FLOOR`] (a norm that
/// reached zero could otherwise never leave it). The stopping test is a duality gap: the
/// residual direction `R/||R||` and the curvature directions
/// `λ ∇²W_p/||∇²W_p||` give a dual point, scaled into feasibility for the
/// group norm; primal minus dual objective bounds the distance to the
/// optimum.
pub fn solve_paper(
    problem: &WProblem<'_>,
    w: &mut [f64],
    tolerance: f64,
    max_rounds: usize,
) -> WReport {
    let initial = problem.paper_objective(w);
    let data_norm: f64 = problem
        .sequences
        .iter()
        .flat_map(|s| s.frames.iter())
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
        .max(1e-300);
    let mut best = initial;
    let mut rounds = 0;
    let mut gap;
    let mut candidate = w.to_vec();
    let mut g = vec![0.0; w.len()];
    loop {
        let floor = (data_norm * 0.5f64.powi(rounds as i32)).max(TAU_FLOOR * data_norm);
        let weighted_at = |w: &[f64], floor: f64| {
            let tau0 = problem.residual_sq(w).sqrt().max(floor);
            let lambdas: Vec<f64> = problem
                .curvature_sq(w)
                .iter()
                .map(|c| problem.lambda * tau0 / c.sqrt().max(floor))
                .collect();
            (tau0, lambdas)
        };
        // The certificate at the current point.
        let (tau0, theta) = problem.paper_dual_scale(w, TAU_FLOOR * data_norm, &mut g);
        let dual = -theta * problem.residual_dot_frames(w) / tau0;
        gap = (best - dual).max(0.0);
        if gap <= tolerance * best.abs().max(1e-300) || rounds >= max_rounds {
            break;
        }
        rounds += 1;
        let (tau0, lambdas) = weighted_at(w, floor);
        let weighted = WProblem {
            lambda_per_primitive: Some(&lambdas),
            eta: problem.eta * tau0,
            ..*problem
        };
        candidate.copy_from_slice(w);
        // Each round's squared problem needs solving only well enough to
        // make progress on the gap: tighter as the gap closes.
        solve(&weighted, &mut candidate, 1e-10, 20_000);
        let f = problem.paper_objective(&candidate);
        if f < best {
            best = f;
            w.copy_from_slice(&candidate);
        }
    }
    WReport {
        objective: best,
        initial,
        iterations: rounds,
        step: gap / best.abs().max(1e-300),
        converged: gap <= tolerance * best.abs().max(1e-300),
    }
}
