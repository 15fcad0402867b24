//! The W-step (dictionary update) against Clarabel solving the same problem
//! as a second-order cone program, written independently: explicit forward
//! map, explicit second differences, one cone per group.

use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SecondOrderConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use stprim::learn::wstep::{solve, GroupNorm, Sequence, WProblem};
use stprim_tests::csc;

struct Data {
    d: usize,
    lengths: Vec<usize>,
    seqs: Vec<(Vec<f64>, Vec<f64>)>, // frames, activations
}

fn instance(seed: u64) -> Data {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d = 2 + (seed % 2) as usize;
    let lengths = vec![4 + (seed % 3) as usize, 6];
    let mut seqs = Vec::new();
    for _ in 0..2 {
        let l = 25 + (rng.random::<u32>() % 10) as usize;
        let n: usize = lengths.iter().map(|q| l + q - 1).sum();
        let acts: Vec<f64> = (0..n)
            .map(|_| {
                if rng.random::<f64>() < 0.15 {
                    rng.random::<f64>()
                } else {
                    0.0
                }
            })
            .collect();
        let frames: Vec<f64> = (0..l * d)
            .map(|_| rng.random::<f64>() * 2.0 - 1.0)
            .collect();
        seqs.push((frames, acts));
    }
    Data { d, lengths, seqs }
}

/// The W-step objective of `w` (packed with `stride` values a primitive),
/// evaluated here from SPEC §3's definitions, not by the product: the data
/// term (squared and halved, or the paper's plain norm), the smoothness
/// (likewise, λ/2 Σ ||∇²W_p||² or λ Σ ||∇²W_p||) and η Ω(W).
fn independent_objective(
    data: &Data,
    w: &[f64],
    stride: usize,
    (lambda, eta, norm): (f64, f64, GroupNorm),
    paper: bool,
) -> f64 {
    let d = data.d;
    let col = |p: usize, q: usize| &w[p * stride + q * d..p * stride + (q + 1) * d];
    let mut residual = 0.0;
    for (frames, acts) in &data.seqs {
        let l = frames.len() / d;
        for t in 0..l {
            for c in 0..d {
                let mut y_hat = 0.0;
                let mut offset = 0;
                for (p, &q_len) in data.lengths.iter().enumerate() {
                    for q in 0..q_len {
                        // a_p(s), s = t - q, stored at s + Q_p - 1.
                        let s = t as isize - q as isize;
                        y_hat += acts[offset + (s + q_len as isize - 1) as usize] * col(p, q)[c];
                    }
                    offset += l + q_len - 1;
                }
                residual += (frames[t * d + c] - y_hat).powi(2);
            }
        }
    }
    let mut curvature = 0.0;
    let mut group = 0.0;
    for (p, &q_len) in data.lengths.iter().enumerate() {
        let mut c2 = 0.0;
        for q in 1..q_len.saturating_sub(1) {
            for c in 0..d {
                c2 += (col(p, q + 1)[c] - 2.0 * col(p, q)[c] + col(p, q - 1)[c]).powi(2);
            }
        }
        curvature += if paper { c2.sqrt() } else { 0.5 * c2 };
        let norms = (0..q_len).map(|q| col(p, q).iter().map(|v| v * v).sum::<f64>());
        group += match norm {
            GroupNorm::L211 => norms.map(f64::sqrt).sum(),
            GroupNorm::L221 => norms.sum::<f64>().sqrt(),
        };
    }
    let data_term = if paper {
        residual.sqrt()
    } else {
        0.5 * residual
    };
    data_term + lambda * curvature + eta * group
}

/// The returned W's objective evaluated here, which must be what the solver
/// reports, and its relative distance from the oracle's optimum.
fn evaluated_against(
    data: &Data,
    w: &[f64],
    stride: usize,
    parameters: (f64, f64, GroupNorm),
    paper: bool,
    (reported, oracle): (f64, Optimum),
) -> (f64, f64, f64) {
    let evaluated = independent_objective(data, w, stride, parameters, paper);
    let scale = oracle.primal.abs().max(1e-12);
    assert!(
        (evaluated - reported).abs() <= 1e-12 * scale,
        "reports {reported} for a W worth {evaluated}"
    );
    (
        evaluated,
        (evaluated - oracle.primal) / scale,
        (evaluated - oracle.dual) / scale,
    )
}

/// What the oracle proves of the optimum: it lies in `[dual, primal]`.
#[derive(Debug, Clone, Copy)]
struct Optimum {
    primal: f64,
    dual: f64,
}

/// Clarabel's optimum of the W-step (variables: W packed, residuals, second
/// differences, group epigraphs; for the paper's loss also the epigraphs of
/// the residual norm and of each primitive's curvature norm).
fn oracle(data: &Data, lambda: f64, eta: f64, norm: GroupNorm, paper: bool) -> Optimum {
    let d = data.d;
    let offs: Vec<usize> = data
        .lengths
        .iter()
        .scan(0, |acc, &q| {
            let o = *acc;
            *acc += q * d;
            Some(o)
        })
        .collect();
    let nw: usize = data.lengths.iter().map(|q| q * d).sum();
    let widx = |p: usize, q: usize, c: usize| offs[p] + q * d + c;
    let nr: usize = data.seqs.iter().map(|(f, _)| f.len()).sum();
    // Without smoothness (λ = 0) its variables are left out: free at no
    // cost they leave a face of optima that Clarabel can stall on.
    let ns: usize = if lambda > 0.0 {
        data.lengths.iter().map(|&q| q.saturating_sub(2) * d).sum()
    } else {
        0
    };
    let groups: Vec<Vec<usize>> = match norm {
        GroupNorm::L211 => (0..data.lengths.len())
            .flat_map(|p| (0..data.lengths[p]).map(move |q| (p, q)))
            .map(|(p, q)| (0..d).map(|c| widx(p, q, c)).collect())
            .collect(),
        GroupNorm::L221 => (0..data.lengths.len())
            .map(|p| (0..data.lengths[p] * d).map(|k| offs[p] + k).collect())
            .collect(),
    };
    let ng = groups.len();
    let np = data.lengths.len();
    // Paper loss: t₀ ≥ ||r||, t_p ≥ ||s_p|| after the group epigraphs (no
    // t_p without smoothness).
    let curvature_cones = if ns > 0 { np } else { 0 };
    let nvar = nw + nr + ns + ng + if paper { 1 + curvature_cones } else { 0 };
    // Rows: residual equalities (nr), smoothness equalities (ns), cones.
    let mut trip: Vec<(usize, usize, f64)> = Vec::new();
    let mut b = Vec::new();
    let mut row = 0;
    let mut rbase = 0;
    for (frames, acts) in &data.seqs {
        let l = frames.len() / d;
        for t in 0..l {
            for c in 0..d {
                // r_{t,c} − Σ a_p(t−q) w_{p,q,c} = −y_{t,c}
                trip.push((row, nw + rbase + t * d + c, 1.0));
                let mut k = 0;
                for (p, &q_len) in data.lengths.iter().enumerate() {
                    for j in 0..(l + q_len - 1) {
                        let s = j as isize - (q_len as isize - 1);
                        let q = t as isize - s;
                        if q >= 0 && (q as usize) < q_len && acts[k + j] != 0.0 {
                            trip.push((row, widx(p, q as usize, c), -acts[k + j]));
                        }
                    }
                    k += l + q_len - 1;
                }
                b.push(-frames[t * d + c]);
                row += 1;
            }
        }
        rbase += frames.len();
    }
    let mut sk = 0;
    for (p, &q_len) in data.lengths.iter().enumerate().filter(|_| ns > 0) {
        for q in 1..q_len.saturating_sub(1) {
            for c in 0..d {
                trip.push((row, nw + nr + sk, 1.0));
                trip.push((row, widx(p, q + 1, c), -1.0));
                trip.push((row, widx(p, q, c), 2.0));
                trip.push((row, widx(p, q - 1, c), -1.0));
                b.push(0.0);
                row += 1;
                sk += 1;
            }
        }
    }
    let zero_rows = row;
    let mut cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(zero_rows)];
    for (gi, g) in groups.iter().enumerate() {
        trip.push((row, nw + nr + ns + gi, -1.0));
        b.push(0.0);
        row += 1;
        for &v in g {
            trip.push((row, v, -1.0));
            b.push(0.0);
            row += 1;
        }
        cones.push(SecondOrderConeT(1 + g.len()));
    }
    let mut q = vec![0.0; nvar];
    let mut ptrip = Vec::new();
    if paper {
        let t0 = nw + nr + ns + ng;
        let cone = |trip: &mut Vec<(usize, usize, f64)>,
                    b: &mut Vec<f64>,
                    row: &mut usize,
                    t: usize,
                    vars: std::ops::Range<usize>| {
            trip.push((*row, t, -1.0));
            b.push(0.0);
            *row += 1;
            let n = vars.len();
            for v in vars {
                trip.push((*row, v, -1.0));
                b.push(0.0);
                *row += 1;
            }
            SecondOrderConeT(1 + n)
        };
        cones.push(cone(&mut trip, &mut b, &mut row, t0, nw..nw + nr));
        q[t0] = 1.0;
        let mut sk = 0;
        for (p, &q_len) in data.lengths.iter().enumerate() {
            let n = q_len.saturating_sub(2) * d;
            let start = nw + nr + sk;
            if curvature_cones > 0 {
                cones.push(cone(
                    &mut trip,
                    &mut b,
                    &mut row,
                    t0 + 1 + p,
                    start..start + n,
                ));
                q[t0 + 1 + p] = lambda;
            }
            sk += n;
        }
    } else {
        for k in 0..nr {
            ptrip.push((nw + k, nw + k, 1.0));
        }
        for k in 0..ns {
            ptrip.push((nw + nr + k, nw + nr + k, lambda));
        }
    }
    let a = csc(row, nvar, &trip);
    let pm = csc(nvar, nvar, &ptrip);
    for gi in 0..ng {
        q[nw + nr + ns + gi] = eta;
    }
    // Clarabel's primal objective, and its dual one (a lower bound on the
    // optimum): where it ends `AlmostSolved` they are 1e-10 apart. Where it
    // runs into numerical trouble at 1e-12 (seen with every group at its
    // cone's apex, W = 0) it is asked again at 1e-10.
    let solve_to = |tolerance: f64| {
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(tolerance)
            .tol_gap_rel(tolerance)
            .tol_feas(tolerance)
            .max_iter(300)
            .build()
            .unwrap();
        let mut solver = DefaultSolver::new(&pm, &q, &a, &b, &cones, settings).unwrap();
        solver.solve();
        solver
    };
    let mut solver = solve_to(1e-12);
    if solver.solution.status == SolverStatus::NumericalError {
        solver = solve_to(1e-10);
    }
    stprim_tests::clarabel_checked(&solver);
    Optimum {
        primal: solver.info.cost_primal,
        dual: solver.info.cost_dual.min(solver.info.cost_primal),
    }
}

#[test]
fn w_step_matches_clarabel() {
    let base = stprim_tests::seed_base(500);
    for k in 0..12u64 {
        let data = instance(base + k);
        let (lambda, eta, norm) = match k % 4 {
            0 => (1.0, 0.05, GroupNorm::L211),
            1 => (0.0, 0.5, GroupNorm::L211),
            2 => (1.0, 0.3, GroupNorm::L221),
            _ => (5.0, 0.05, GroupNorm::L221),
        };
        let seqs: Vec<Sequence> = data
            .seqs
            .iter()
            .map(|(f, a)| Sequence {
                frames: f,
                mask: None,
                activations: a,
            })
            .collect();
        let problem = WProblem {
            channels: data.d,
            lengths: &data.lengths,
            sequences: &seqs,
            lambda,
            lambda_per_primitive: None,
            majorized: None,
            eta,
            norm,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(base + k + 1000);
        let mut w: Vec<f64> = (0..problem.stride() * data.lengths.len())
            .map(|_| rng.random::<f64>() - 0.5)
            .collect();
        // Zero the stride padding (it is not part of any primitive).
        let stride = problem.stride();
        for (p, &q) in data.lengths.iter().enumerate() {
            for v in &mut w[p * stride + q * data.d..(p + 1) * stride] {
                *v = 0.0;
            }
        }
        let report = solve(&problem, &mut w, 1e-7, 20_000);
        let orc = oracle(&data, lambda, eta, norm, false);
        // The returned W, evaluated here: what it reports is what it is.
        let (evaluated, over, above_dual) = evaluated_against(
            &data,
            &w,
            stride,
            (lambda, eta, norm),
            false,
            (report.objective, orc),
        );
        println!(
            "k {k}: ours {:.10e} oracle {:.10e} (dual {:.10e}) rel {over:.2e} iters {} step {:.1e}",
            report.objective, orc.primal, orc.dual, report.iterations, report.step
        );
        assert!(report.objective <= report.initial);
        assert!(report.converged, "k {k}: step {}", report.step);
        // Within 1e-10 of the optimum both ways: not above Clarabel's
        // point, not below its dual bound.
        assert!(
            over < 1e-10 && above_dual > -1e-10,
            "k {k}: {evaluated} vs Clarabel's {orc:?}"
        );
    }
}

#[test]
fn paper_loss_w_step_matches_clarabel() {
    let base = stprim_tests::seed_base(700);
    for k in 0..12u64 {
        let data = instance(base + k);
        let (lambda, eta, norm) = match k % 4 {
            0 => (1.0, 0.05, GroupNorm::L211),
            1 => (0.0, 0.5, GroupNorm::L211),
            2 => (1.0, 0.3, GroupNorm::L221),
            _ => (5.0, 0.05, GroupNorm::L221),
        };
        let seqs: Vec<Sequence> = data
            .seqs
            .iter()
            .map(|(f, a)| Sequence {
                frames: f,
                mask: None,
                activations: a,
            })
            .collect();
        let problem = WProblem {
            channels: data.d,
            lengths: &data.lengths,
            sequences: &seqs,
            lambda,
            lambda_per_primitive: None,
            majorized: None,
            eta,
            norm,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(base + k + 2000);
        let stride = problem.stride();
        let mut w: Vec<f64> = (0..stride * data.lengths.len())
            .map(|_| rng.random::<f64>() - 0.5)
            .collect();
        for (p, &q) in data.lengths.iter().enumerate() {
            for v in &mut w[p * stride + q * data.d..(p + 1) * stride] {
                *v = 0.0;
            }
        }
        let report = stprim::learn::wstep::solve_paper(&problem, &mut w, 1e-4, 300);
        let orc = oracle(&data, lambda, eta, norm, true);
        let (_, rel, above_dual) = evaluated_against(
            &data,
            &w,
            stride,
            (lambda, eta, norm),
            true,
            (report.objective, orc),
        );
        println!(
            "k {k}: ours {:.10e} oracle {:.10e} rel {rel:.2e} rounds {} step {:.1e}",
            report.objective, orc.primal, report.iterations, report.step
        );
        assert!((problem.paper_objective(&w) - report.objective).abs() <= 1e-12 * orc.primal);
        assert!(report.objective <= report.initial);
        // Certified: the relative duality gap (`step`) is within the
        // tolerance, and it bounds the distance to Clarabel's optimum.
        assert!(report.converged, "k {k}: gap {}", report.step);
        assert!(
            above_dual >= -1e-9,
            "k {k}: below Clarabel's dual bound? {above_dual}"
        );
        assert!(
            rel <= report.step + 1e-7,
            "k {k}: {rel} beyond the certified gap {}",
            report.step
        );
    }
}
