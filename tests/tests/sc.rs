//! The sparse-coding baseline's two sub-problems against Clarabel, written
//! independently: the ℓ1-regularized least squares of a frame (feature-sign
//! search) as a QP in split variables, and the dictionary under the column
//! norm bound (the Lagrange dual) as a second-order cone program.

use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, NonnegativeConeT, SecondOrderConeT, SupportedConeT,
    ZeroConeT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use stprim::baselines::sc::{dictionary_dual, feature_sign};
use stprim_tests::csc;

fn settings() -> clarabel::solver::DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .max_iter(300)
        .build()
        .unwrap()
}

fn lasso_objective(atoms: &[f64], d: usize, y: &[f64], beta: f64, x: &[f64]) -> f64 {
    let mut r = y.to_vec();
    for (j, &xj) in x.iter().enumerate() {
        for c in 0..d {
            r[c] -= xj * atoms[j * d + c];
        }
    }
    0.5 * r.iter().map(|v| v * v).sum::<f64>() + beta * x.iter().map(|v| v.abs()).sum::<f64>()
}

/// min ½||y − B(u − v)||² + β 1ᵀ(u + v), u, v ≥ 0.
fn lasso_oracle(atoms: &[f64], d: usize, y: &[f64], beta: f64) -> f64 {
    let k = atoms.len() / d;
    let n = 2 * k;
    let g = |i: usize, j: usize| {
        (0..d)
            .map(|c| atoms[i * d + c] * atoms[j * d + c])
            .sum::<f64>()
    };
    let mut p = Vec::new();
    for i in 0..k {
        for j in 0..=i {
            let v = g(i, j);
            p.push((j, i, v));
            p.push((k + j, k + i, v));
            p.push((j, k + i, -v));
            if i != j {
                p.push((i, k + j, -v));
            }
        }
    }
    let pm = csc(n, n, &p);
    let by: Vec<f64> = (0..k)
        .map(|j| (0..d).map(|c| atoms[j * d + c] * y[c]).sum())
        .collect();
    let mut q = vec![0.0; n];
    for j in 0..k {
        q[j] = beta - by[j];
        q[k + j] = beta + by[j];
    }
    let a = csc(n, n, &(0..n).map(|i| (i, i, -1.0)).collect::<Vec<_>>());
    let b = vec![0.0; n];
    let cones = [NonnegativeConeT(n)];
    let mut solver = DefaultSolver::new(&pm, &q, &a, &b, &cones, settings()).unwrap();
    stprim_tests::clarabel_solved(&mut solver);
    solver.solution.obj_val + 0.5 * y.iter().map(|v| v * v).sum::<f64>()
}

#[test]
fn feature_sign_matches_clarabel() {
    let base = stprim_tests::seed_base(900);
    for case in 0..200u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(base + case);
        let d = 2 + (case % 7) as usize;
        let k = 1 + (case % 11) as usize;
        let atoms: Vec<f64> = (0..d * k)
            .map(|_| rng.random::<f64>() * 2.0 - 1.0)
            .collect();
        let y: Vec<f64> = (0..d).map(|_| rng.random::<f64>() * 4.0 - 2.0).collect();
        let beta = [0.01, 0.1, 0.5, 2.0][(case % 4) as usize];
        let x = feature_sign(&atoms, d, &y, beta);
        let ours = lasso_objective(&atoms, d, &y, beta, &x);
        let orc = lasso_oracle(&atoms, d, &y, beta);
        assert!(
            ours - orc <= 1e-8 * (1.0 + orc.abs()),
            "case {case} (D {d}, K {k}, β {beta}): {ours} vs {orc}"
        );
        assert!(
            ours >= orc - 1e-7 * (1.0 + orc.abs()),
            "case {case}: below the optimum?"
        );
    }
}

/// Warm starts (`code_from`) reach the same optimum from anywhere: random
/// starts with wrong signs, and the many-atom, few-channel shape of the
/// experiments (K ≫ D, tiny β) where the start matters most.
#[test]
fn feature_sign_from_any_start_matches_clarabel() {
    let base = stprim_tests::seed_base(950);
    for case in 0..120u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(base + case);
        let d = 2 + (case % 5) as usize;
        let k = if case % 2 == 0 {
            3 + (case % 9) as usize
        } else {
            20 + (case % 30) as usize
        };
        let atoms: Vec<f64> = (0..d * k)
            .map(|_| rng.random::<f64>() * 2.0 - 1.0)
            .collect();
        let y: Vec<f64> = (0..d).map(|_| rng.random::<f64>() * 4.0 - 2.0).collect();
        let beta = [0.01, 0.1, 0.5][(case % 3) as usize];
        let start: Vec<f64> = (0..k)
            .map(|_| {
                if rng.random::<f64>() < 0.5 {
                    0.0
                } else {
                    rng.random::<f64>() * 4.0 - 2.0
                }
            })
            .collect();
        let coder = stprim::baselines::sc::SparseCoder::new(&atoms, d);
        let x = coder.code_from(&y, beta, &start);
        let ours = lasso_objective(&atoms, d, &y, beta, &x);
        let orc = lasso_oracle(&atoms, d, &y, beta);
        assert!(
            (ours - orc).abs() <= 1e-7 * (1.0 + orc.abs()),
            "case {case} (D {d}, K {k}, β {beta}): {ours} vs {orc}"
        );
    }
}

/// min ½||Y − BX||²_F s.t. ||b_j|| ≤ c; variables B (D·K, column-major) and E = Y − BX.
fn dictionary_oracle(frames: &[f64], d: usize, codes: &[f64], k: usize, c: f64) -> f64 {
    let l = frames.len() / d;
    let nb = d * k;
    let ne = d * l;
    let n = nb + ne;
    let mut trip = Vec::new();
    let mut b = Vec::new();
    let mut row = 0;
    // E_{c,t} + Σ_j B_{c,j} X_{j,t} = Y_{c,t}
    for t in 0..l {
        for ch in 0..d {
            trip.push((row, nb + t * d + ch, 1.0));
            for j in 0..k {
                let x = codes[t * k + j];
                if x != 0.0 {
                    trip.push((row, j * d + ch, x));
                }
            }
            b.push(frames[t * d + ch]);
            row += 1;
        }
    }
    let zero = row;
    let mut cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(zero)];
    for j in 0..k {
        b.push(c);
        row += 1;
        for ch in 0..d {
            trip.push((row, j * d + ch, -1.0));
            b.push(0.0);
            row += 1;
        }
        cones.push(SecondOrderConeT(1 + d));
    }
    let a = csc(row, n, &trip);
    let pm = csc(n, n, &(nb..n).map(|i| (i, i, 1.0)).collect::<Vec<_>>());
    let q = vec![0.0; n];
    let mut solver = DefaultSolver::new(&pm, &q, &a, &b, &cones, settings()).unwrap();
    stprim_tests::clarabel_solved(&mut solver);
    solver.solution.obj_val
}

#[test]
fn the_lagrange_dual_dictionary_matches_clarabel() {
    let base = stprim_tests::seed_base(950);
    for case in 0..20u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(base + case);
        let d = 2 + (case % 4) as usize;
        let k = 2 + (case % 5) as usize;
        let l = 30 + (case % 7) as usize * 5;
        let frames: Vec<f64> = (0..l * d)
            .map(|_| rng.random::<f64>() * 4.0 - 2.0)
            .collect();
        let codes: Vec<f64> = (0..l * k)
            .map(|_| {
                if rng.random::<f64>() < 0.4 {
                    rng.random::<f64>() * 2.0 - 1.0
                } else {
                    0.0
                }
            })
            .collect();
        // Tight and loose bounds: some constraints bind, some do not.
        let c = [0.3, 1.0, 3.0, 100.0][(case % 4) as usize];
        let atoms = dictionary_dual(&frames, d, &codes, k, c).unwrap();
        for j in 0..k {
            let n = (0..d)
                .map(|ch| atoms[j * d + ch].powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                n <= c * (1.0 + 1e-12),
                "case {case}: atom {j} norm {n} > {c}"
            );
        }
        let mut ours = 0.0;
        for t in 0..l {
            for ch in 0..d {
                let fit: f64 = (0..k).map(|j| atoms[j * d + ch] * codes[t * k + j]).sum();
                ours += 0.5 * (frames[t * d + ch] - fit).powi(2);
            }
        }
        let orc = dictionary_oracle(&frames, d, &codes, k, c);
        let rel = (ours - orc) / orc.abs().max(1e-12);
        assert!(
            rel.abs() <= 1e-7,
            "case {case} (c {c}): {ours} vs {orc} ({rel:.2e})"
        );
        // Started from stale multipliers, the same optimum.
        let mut stale: Vec<f64> = (0..k).map(|_| rng.random::<f64>() * 10.0).collect();
        let warm =
            stprim::baselines::sc::dictionary_dual_from(&frames, d, &codes, k, c, &mut stale)
                .unwrap();
        for (a, b) in warm.iter().zip(&atoms) {
            assert!(
                (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
                "case {case}: warm {a} vs cold {b}"
            );
        }
    }
}
