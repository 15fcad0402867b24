//! The exact activation solver against Clarabel on random instances.

use stprim::infer::encode::solve_allocated;
use stprim_core::solver::{solve, Outcome, Settings, Workspace};
use stprim_tests::{oracle, random_instance, Instance, Shape};

fn ours_f64(inst: &Instance) -> (stprim_core::solver::Certificate<f64>, Vec<f64>) {
    let problem = inst.problem();
    let mut a = vec![0.0; problem.activation_len()];
    let cert = solve_allocated(&problem, &Settings::default(), &mut a);
    (cert, a)
}

#[test]
fn matches_clarabel_on_random_instances() {
    let mut worst: f64 = 0.0;
    let base = stprim_tests::seed_base(0);
    for seed in base..base + 40 {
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
        let rel = inst.relative_excess(ours, orc.objective, 1e-14);
        worst = worst.max(rel.abs());
        println!(
            "seed {seed}: ours {ours:.12e} oracle {:.12e} rel {rel:.2e} gap {:.2e} iters {} {:?} {:?}",
            orc.objective, cert.gap, cert.iterations, cert.outcome, orc.status
        );
        assert_eq!(cert.outcome, Outcome::Converged, "seed {seed}");
        // Both ways: an oracle that stopped short would show as ours below it.
        assert!(
            rel.abs() < 1e-6,
            "seed {seed}: ours {ours} oracle {}",
            orc.objective
        );
        assert!(inst.dense_violation(&a) <= 1e-9, "seed {seed}");
        assert!((cert.objective - ours).abs() <= 1e-9 * ours.max(1.0));
    }
    println!("worst relative difference {worst:.2e}");
}

fn ours_f32(inst: &Instance) -> (stprim_core::solver::Certificate<f32>, Vec<f64>) {
    let w: Vec<f32> = inst.weights.iter().map(|&v| v as f32).collect();
    let y: Vec<f32> = inst.frames.iter().map(|&v| v as f32).collect();
    let prims =
        stprim_core::model::Primitives::new(inst.channels, &inst.lengths, &w, inst.stride).unwrap();
    let problem = stprim_core::problem::Problem {
        primitives: prims,
        frames: &y,
        mask: inst.mask.as_deref(),
        delta: inst.delta as f32,
    };
    let mut a = vec![0.0f32; problem.activation_len()];
    let cert = solve_allocated(&problem, &Settings::default(), &mut a);
    (cert, a.iter().map(|&v| v as f64).collect())
}

/// In `f32` a solve ends `Converged` within 1e-4 of Clarabel, or
/// `Stalled` (rounding stopped the interior-point method and its polish
/// first: 156 of 1 216 instances over 41 seed bases, docs/DESIGN.md), and
/// then its certified gap bounds how far it is; never below Clarabel.
#[test]
fn f32_matches_clarabel_to_1e4() {
    let base = stprim_tests::seed_base(0) + 100;
    let mut stalled = 0;
    for seed in base..base + 30 {
        let shape = Shape {
            channels: 1 + (seed as usize % 5),
            lengths: match seed % 3 {
                0 => vec![6],
                1 => vec![5, 9],
                _ => vec![4, 4, 10],
            },
            frames: 30 + (seed as usize * 11) % 50,
            delta: if seed % 2 == 0 { 1.0 } else { 1.3 },
            missing: if seed % 4 == 0 { 0.25 } else { 0.0 },
            noise: 0.1,
        };
        let inst = random_instance(seed, &shape);
        let (cert, a) = ours_f32(&inst);
        let orc = oracle(&inst);
        let ours = inst.dense_objective(&a);
        let rel = inst.relative_excess(ours, orc.objective, 1e-7);
        println!(
            "seed {seed}: rel {rel:.2e} gap {:.2e} {:?}",
            cert.gap, cert.outcome
        );
        assert!(
            !matches!(cert.outcome, Outcome::BadInput(_)),
            "seed {seed}: {:?}",
            cert.outcome
        );
        assert!(
            ours - orc.objective
                <= cert.gap as f64 * 1.01 + 1e-6 * orc.objective.max(1e-7 * inst.energy()),
            "seed {seed}: the certificate bounds the error"
        );
        // Within 1e-4 relative, both ways; near an exact fit (an objective
        // under 1 % of the data energy ½ Σ ||y_t||²) within the f32 rounding
        // level of the residual instead, 2e-6 of that energy.
        let near_exact = orc.objective < 1e-2 * inst.energy();
        let slack = if near_exact {
            2e-6 * inst.energy()
        } else {
            0.0
        };
        // Both ways for a converged solve; a stalled one may be above
        // Clarabel by what its certificate says (asserted above), never
        // below it (an oracle that stopped short).
        let above = if cert.outcome == Outcome::Stalled {
            stalled += 1;
            0.0
        } else {
            ours - orc.objective
        };
        assert!(
            above <= 1e-4 * orc.objective + slack
                && orc.objective - ours <= 1e-4 * orc.objective + slack,
            "seed {seed}: ours {ours} oracle {} energy {} ({:?})",
            orc.objective,
            inst.energy(),
            cert.outcome
        );
        // f32 rounding of a coverage sum of ~ΣQ terms.
        assert!(inst.dense_violation(&a) <= 1e-5, "seed {seed}");
    }
    // 13 % of instances stall on average (about 4 of 30); a third would be
    // a regression.
    assert!(stalled <= 10, "{stalled} of 30 solves stalled");
}

#[test]
fn larger_instance_with_mask_matches_clarabel() {
    let shape = Shape {
        channels: 8,
        lengths: vec![12, 16, 20, 16],
        frames: 160,
        delta: 1.3,
        missing: 0.1,
        noise: 0.05,
    };
    let inst = random_instance(7, &shape);
    let (cert, a) = ours_f64(&inst);
    let orc = oracle(&inst);
    let ours = inst.dense_objective(&a);
    assert_eq!(cert.outcome, Outcome::Converged);
    assert!(
        (ours - orc.objective) / orc.objective < 1e-6,
        "{ours} vs {}",
        orc.objective
    );
    assert!(inst.dense_violation(&a) <= 1e-9);
}

fn shape(channels: usize, lengths: Vec<usize>, frames: usize, delta: f64) -> Shape {
    Shape {
        channels,
        lengths,
        frames,
        delta,
        missing: 0.0,
        noise: 0.1,
    }
}

#[test]
fn all_frames_masked_gives_zero_activations() {
    let mut inst = random_instance(3, &shape(3, vec![5, 8], 30, 1.0));
    inst.mask = Some(vec![false; 30]);
    let (cert, a) = ours_f64(&inst);
    assert_eq!(cert.outcome, Outcome::Converged);
    assert_eq!(cert.objective, 0.0);
    assert!(a.iter().all(|&v| v == 0.0));
    assert_eq!(cert.active, 0);
}

#[test]
fn zero_data_gives_zero_activations() {
    let mut inst = random_instance(4, &shape(2, vec![6], 25, 1.3));
    inst.frames.iter_mut().for_each(|v| *v = 0.0);
    let (cert, a) = ours_f64(&inst);
    assert_eq!(cert.outcome, Outcome::Converged);
    assert_eq!(cert.objective, 0.0);
    assert!(a.iter().all(|&v| v == 0.0));
}

#[test]
fn tiny_and_zero_delta() {
    for (seed, delta) in [(5u64, 1e-6), (6, 1e-3), (7, 0.0)] {
        let inst = random_instance(seed, &shape(2, vec![4, 7], 30, delta));
        let (cert, a) = ours_f64(&inst);
        let orc = oracle(&inst);
        let ours = inst.dense_objective(&a);
        assert_eq!(cert.outcome, Outcome::Converged, "δ = {delta}");
        assert!(
            (ours - orc.objective) <= 1e-6 * orc.objective,
            "δ = {delta}: {ours} vs {}",
            orc.objective
        );
        assert!(inst.dense_violation(&a) <= 1e-9 * delta.max(1e-3));
        if delta == 0.0 {
            assert!(a.iter().all(|&v| v == 0.0));
            assert_eq!(cert.gap, 0.0);
        }
    }
}

#[test]
fn primitive_longer_than_sequence() {
    for seed in 10..14u64 {
        let inst = random_instance(seed, &shape(2, vec![25, 6], 12, 1.3));
        let (cert, a) = ours_f64(&inst);
        let orc = oracle(&inst);
        let ours = inst.dense_objective(&a);
        assert_eq!(cert.outcome, Outcome::Converged);
        assert!(
            (ours - orc.objective) <= 1e-6 * orc.objective.max(1e-12),
            "{ours} vs {}",
            orc.objective
        );
        assert!(inst.dense_violation(&a) <= 1e-9);
    }
}

#[test]
fn certificate_bounds_the_true_gap() {
    // With a loose tolerance the solver stops early; the certified gap must
    // still bound the distance to the oracle's optimum.
    for seed in 200..210u64 {
        let inst = random_instance(seed, &shape(3, vec![5, 9], 40, 1.3));
        let problem = inst.problem();
        let mut a = vec![0.0; problem.activation_len()];
        let settings = Settings {
            tolerance: 1e-2,
            ..Settings::default()
        };
        let cert = solve_allocated(&problem, &settings, &mut a);
        let orc = oracle(&inst);
        let true_gap = inst.dense_objective(&a) - orc.objective;
        assert!(
            true_gap <= cert.gap * (1.0 + 1e-9) + 1e-12,
            "seed {seed}: {true_gap} > {}",
            cert.gap
        );
        let capped = Settings {
            tolerance: 1e-12,
            max_iterations: 2,
            ..Settings::default()
        };
        let cert = solve_allocated(&problem, &capped, &mut a);
        // Two interior-point iterations, then the active-set polish: either
        // it certifies the optimum or the cap is reported.
        match cert.outcome {
            Outcome::Converged => assert!(cert.gap <= 1e-8 * cert.objective + 1e-12),
            Outcome::IterationLimit => assert!(cert.gap > 1e-8 * cert.objective),
            other => panic!("seed {seed}: {other:?}"),
        }
        assert!(inst.dense_violation(&a) <= 1e-12, "iterates stay feasible");
        let true_gap = inst.dense_objective(&a) - orc.objective;
        assert!(true_gap <= cert.gap * (1.0 + 1e-9) + 1e-12);
    }
}

#[test]
fn bad_input_is_an_outcome_not_a_panic() {
    use stprim_core::problem::{InputError, Problem};
    let mut inst = random_instance(1, &shape(2, vec![3], 10, 1.0));
    let run = |p: &Problem<'_, f64>, a: &mut Vec<f64>| solve_allocated(p, &Settings::default(), a);
    let mut a = vec![7.0; inst.problem().activation_len()];
    inst.frames[5] = f64::NAN;
    let c = run(&inst.problem(), &mut a);
    assert_eq!(
        c.outcome,
        Outcome::BadInput(InputError::NonFiniteFrame {
            frame: 2,
            channel: 1
        })
    );
    assert!(a.iter().all(|&v| v == 7.0), "activations untouched");
    inst.frames[5] = 0.0;
    inst.mask = Some(vec![true; 3]);
    let c = run(&inst.problem(), &mut a);
    assert_eq!(
        c.outcome,
        Outcome::BadInput(InputError::MaskLength {
            expected: 10,
            actual: 3
        })
    );
    inst.mask = None;
    inst.delta = -1.0;
    assert_eq!(
        run(&inst.problem(), &mut a).outcome,
        Outcome::BadInput(InputError::BadDelta)
    );
    inst.delta = f64::INFINITY;
    assert_eq!(
        run(&inst.problem(), &mut a).outcome,
        Outcome::BadInput(InputError::BadDelta)
    );
    inst.delta = 1.0;
    let mut short = vec![0.0; 3];
    assert!(matches!(
        run(&inst.problem(), &mut short).outcome,
        Outcome::BadInput(InputError::ActivationsLength { .. })
    ));
    let problem = inst.problem();
    let mut reals = vec![0.0; 10];
    let mut indices = vec![0; 10];
    let c = solve(
        &problem,
        &Settings::default(),
        &mut a,
        Workspace {
            reals: &mut reals,
            indices: &mut indices,
        },
    );
    assert!(matches!(
        c.outcome,
        Outcome::BadInput(InputError::WorkspaceTooSmall { .. })
    ));
    let odd = [1.0; 7];
    let p = Problem {
        frames: &odd,
        ..problem
    };
    assert!(matches!(
        run(&p, &mut a).outcome,
        Outcome::BadInput(InputError::FramesLength { .. })
    ));
    let p = Problem {
        frames: &[],
        ..problem
    };
    assert_eq!(
        run(&p, &mut a).outcome,
        Outcome::BadInput(InputError::NoFrames)
    );
}

/// The solver works in rounds on a growing set of candidate activations
/// (docs/DESIGN.md, "The activation solver"); on sequences long enough for
/// several rounds, from the cold start and from three warm hints (the
/// optimum's own support, a random one, one with NaN), it reaches
/// Clarabel's optimum, both ways, with a certificate.
#[test]
fn rounds_reach_clarabel_cold_and_from_any_hint() {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use stprim_core::solver::solve_near;
    let base = stprim_tests::seed_base(0) + 200;
    for seed in base..base + 6 {
        let shape = Shape {
            channels: 2 + seed as usize % 4,
            lengths: match seed % 3 {
                0 => vec![15, 25],
                1 => vec![10, 20, 30],
                _ => vec![30],
            },
            frames: 250 + (seed as usize * 37) % 150,
            delta: if seed % 2 == 0 { 1.0 } else { 1.3 },
            missing: if seed % 3 == 1 { 0.1 } else { 0.0 },
            noise: 0.05,
        };
        let inst = random_instance(seed, &shape);
        let orc = oracle(&inst);
        let (cold, optimum) = ours_f64(&inst);
        let problem = inst.problem();
        let n = problem.activation_len();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let random: Vec<f64> = (0..n)
            .map(|_| {
                if rng.random_bool(0.1) {
                    rng.random_range(0.0..1.0)
                } else {
                    0.0
                }
            })
            .collect();
        let mut nan = vec![0.0; n];
        for k in (0..n).step_by(7) {
            nan[k] = f64::NAN;
        }
        let len = problem.workspace_len();
        let mut runs = vec![("cold", cold, optimum.clone())];
        for (name, hint) in [("optimum", optimum), ("random", random), ("nan", nan)] {
            let mut a = hint;
            let (mut reals, mut indices) = (vec![0.0; len.reals], vec![0; len.indices]);
            let cert = solve_near(
                &problem,
                &Settings::default(),
                &mut a,
                Workspace {
                    reals: &mut reals,
                    indices: &mut indices,
                },
            );
            runs.push((name, cert, a));
        }
        for (name, cert, a) in runs {
            let ours = inst.dense_objective(&a);
            let rel = inst.relative_excess(ours, orc.objective, 1e-14);
            assert_eq!(cert.outcome, Outcome::Converged, "seed {seed}, {name}");
            assert!(
                rel.abs() < 1e-6,
                "seed {seed}, {name}: ours {ours} oracle {}",
                orc.objective
            );
            assert!(inst.dense_violation(&a) <= 1e-9, "seed {seed}, {name}");
            assert!(
                cert.gap <= 1e-8 * ours + 1e-14 * inst.energy(),
                "seed {seed}, {name}"
            );
        }
    }
}
