//! The W-step's solvers: monotone FISTA with backtracking on the squared
//! loss ([`solve`]), about a quadratic model of the data term that makes a
//! gradient one product with a small matrix, and the paper's unsquared loss
//! as a sequence of squared W-steps ([`solve_paper`]).

use super::{norm, straighten, WProblem, WReport};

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

/// Solves the W-step of the paper's loss ([`Loss::Paper`](super::Loss::Paper)) from `w`, in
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
        // A primitive whose curvature is under the floor gets a weight so
        // large that the round's proximal-gradient steps hardly move
        // anything else (their step tests pass at once): the
        // majorization stalls short of a straight optimum. The round is
        // then also tried with those primitives straight by constraint
        // (under `L211` their frame groups majorized like the other
        // norms, which leaves their prox a projection).
        let stiff: Vec<bool> = problem
            .curvature_sq(w)
            .iter()
            .map(|c| c.sqrt() <= floor)
            .collect();
        if problem.lambda > 0.0 && stiff.contains(&true) {
            let (tau0, mut lambdas) = weighted_at(w, floor);
            let (d, stride) = (problem.channels, problem.stride());
            let qmax = stride / d.max(1);
            let mut majorized = vec![0.0; problem.lengths.len() * qmax];
            candidate.copy_from_slice(w);
            for (p, &q_len) in problem.lengths.iter().enumerate() {
                if stiff[p] {
                    lambdas[p] = f64::INFINITY;
                    let prim = &mut candidate[p * stride..p * stride + q_len * d];
                    straighten(prim, d);
                    for (q, group) in prim.chunks_exact(d).enumerate() {
                        majorized[p * qmax + q] = problem.eta * tau0 / norm(group).max(floor);
                    }
                }
            }
            let straight = WProblem {
                lambda_per_primitive: Some(&lambdas),
                majorized: Some(&majorized),
                eta: problem.eta * tau0,
                ..*problem
            };
            solve(&straight, &mut candidate, 1e-10, 20_000);
            let f = problem.paper_objective(&candidate);
            if f < best {
                best = f;
                w.copy_from_slice(&candidate);
            }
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
