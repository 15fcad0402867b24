//! Training: the objective never increases from one alternating iteration
//! to the next (each step is an exact or monotone convex minimization).

use stprim::synth::{generate, SynthSpec};
use stprim::train::{train, TrainOptions};

#[test]
fn objective_never_increases() {
    let base = stprim_tests::seed_base(600);
    for k in 0..4u64 {
        let s = generate(&SynthSpec {
            channels: 2,
            lengths: vec![24],
            frames: 300,
            noise: 0.05,
            seed: base + k,
        });
        let paper = k % 2 == 1;
        let options = TrainOptions {
            lengths: vec![30, 36],
            // The paper's loss is slower (each W-step is a sequence of
            // squared ones).
            max_iterations: if paper { 4 } else { 12 },
            tolerance: 0.0,
            seed: base + k,
            // The paper's unsquared loss on every other sequence.
            loss: if paper {
                stprim::wstep::Loss::Paper
            } else {
                stprim::wstep::Loss::Squared
            },
            ..Default::default()
        };
        let (_, report) =
            train(std::slice::from_ref(&s.frames), 2, &options, |_, _, _| {}).unwrap();
        println!("k {k}: {:?}", report.objective);
        for w in report.objective.windows(2) {
            assert!(w[1] <= w[0] * (1.0 + 1e-12), "increase: {w:?}");
        }
    }
}

/// Exploration of synthetic recovery (issue 3's acceptance), not yet a
/// claim: `cargo test --release -p stprim-tests --test train -- --ignored --nocapture`.
#[test]
#[ignore]
fn explore_recovery_untapered() {
    use stprim::synth::SplitMix;
    for eta in [0.5f64, 1.0, 2.0] {
        for seed in 1..4u64 {
            let mut rng = SplitMix::new(seed);
            let (d, q, l) = (3usize, 30usize, 600usize);
            // An untapered smooth primitive.
            let mut w = vec![vec![0.0; d]; q];
            for c in 0..d {
                for _ in 0..2 {
                    let f = rng.range(0.5, 1.5);
                    let ph = rng.range(0.0, std::f64::consts::TAU);
                    for (k, col) in w.iter_mut().enumerate() {
                        col[c] += (std::f64::consts::TAU * f * k as f64 / q as f64 + ph).sin();
                    }
                }
            }
            let mut frames = vec![0.0; l * d];
            let mut t = 3usize;
            while t + q < l {
                let a = rng.range(0.7, 1.0);
                for (k, col) in w.iter().enumerate() {
                    for c in 0..d {
                        frames[(t + k) * d + c] += a * col[c];
                    }
                }
                t += q + (rng.uniform() * 10.0) as usize;
            }
            for v in frames.iter_mut() {
                *v += 0.05 * rng.normal();
            }
            let options = TrainOptions {
                lengths: vec![36, 45],
                max_iterations: 40,
                seed,
                eta,
                ..Default::default()
            };
            let (_, report) =
                train(std::slice::from_ref(&frames), d, &options, |_, _, _| {}).unwrap();
            println!(
                "eta {eta} seed {seed}: kept {} lengths {:?} (truth 1 × {q}) iterations {}",
                report.kept,
                report.lengths,
                report.objective.len()
            );
        }
    }
}
