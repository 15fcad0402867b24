//! Training: the objective never increases from one alternating iteration
//! to the next (each step is an exact or monotone convex minimization).

use stprim::synth::{generate, SynthSpec};
use stprim::train::{train, TrainOptions};

#[test]
fn objective_never_increases() {
    let base = stprim_tests::seed_base(600);
    for k in 0..3u64 {
        let s = generate(&SynthSpec {
            channels: 2,
            lengths: vec![24],
            frames: 300,
            noise: 0.05,
            seed: base + k,
        });
        let options = TrainOptions {
            lengths: vec![30, 36],
            max_iterations: 12,
            tolerance: 0.0,
            seed: base + k,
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
