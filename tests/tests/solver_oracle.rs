//! The exact activation solver against Clarabel on random instances.

use stprim_core::solver::{solve, Outcome, Settings, Workspace};
use stprim_tests::{oracle, random_instance, Instance, Shape};

fn ours_f64(inst: &Instance) -> (stprim_core::solver::Certificate<f64>, Vec<f64>) {
    let problem = inst.problem();
    let len = problem.workspace_len();
    let mut reals = vec![0.0; len.reals];
    let mut indices = vec![0; len.indices];
    let mut a = vec![0.0; problem.activation_len()];
    let cert = solve(
        &problem,
        &Settings::default(),
        &mut a,
        Workspace { reals: &mut reals, indices: &mut indices },
    );
    (cert, a)
}

#[test]
fn matches_clarabel_on_random_instances() {
    let mut worst: f64 = 0.0;
    for seed in 0..40u64 {
        let shape = Shape {
            channels: 1 + (seed as usize % 4),
            lengths: match seed % 4 {
                0 => vec![5],
                1 => vec![4, 7],
                2 => vec![3, 6, 9],
                _ => vec![8, 8],
            },
            frames: 20 + (seed as usize * 7) % 40,
            delta: if seed % 2 == 0 { 1.0 } else { 1.3 },
            missing: if seed % 3 == 0 { 0.2 } else { 0.0 },
            noise: 0.1,
        };
        let inst = random_instance(seed, &shape);
        let (cert, a) = ours_f64(&inst);
        let orc = oracle(&inst);
        let ours = inst.dense_objective(&a);
        let rel = (ours - orc.objective) / orc.objective.max(1e-12);
        worst = worst.max(rel.abs());
        println!(
            "seed {seed}: ours {ours:.12e} oracle {:.12e} rel {rel:.2e} gap {:.2e} iters {} {:?} {:?}",
            orc.objective, cert.gap, cert.iterations, cert.outcome, orc.status
        );
        assert_eq!(cert.outcome, Outcome::Converged, "seed {seed}");
        assert!(rel < 1e-6, "seed {seed}: ours {ours} oracle {}", orc.objective);
        assert!(inst.dense_violation(&a) <= 1e-9, "seed {seed}");
        assert!((cert.objective - ours).abs() <= 1e-9 * ours.max(1.0));
    }
    println!("worst relative difference {worst:.2e}");
}
