//! The relaxed (soft-diagonal) activation model against the exact H-step:
//! at α = 0 they are the same problem; relaxing can only lower the
//! objective, and the solution uses the room it is given.

use stprim::infer::soft::encode_soft;
use stprim::synth::{generate, SynthSpec};

fn case(
    seed: u64,
    channels: usize,
    lengths: Vec<usize>,
    frames: usize,
) -> stprim::synth::Synthetic {
    generate(&SynthSpec {
        channels,
        lengths,
        frames,
        noise: 0.1,
        seed,
        ..Default::default()
    })
}

#[test]
fn alpha_zero_is_the_exact_h_step() {
    let base = stprim_tests::seed_base(1700);
    for k in 0..4u64 {
        let s = case(base + k, 2 + k as usize % 3, vec![6 + k as usize, 9], 60);
        let l = s.frames.len() / s.dictionary.channels;
        // A mask on some seeds: missing frames leave both data terms alike.
        let mask: Option<Vec<bool>> =
            (k % 2 == 1).then(|| (0..l).map(|t| !(20..27).contains(&t)).collect());
        for delta in [1.0, 1.3] {
            let hard =
                stprim::infer::encode::encode(&s.dictionary, &s.frames, mask.as_deref(), delta)
                    .unwrap();
            let soft = encode_soft(&s.dictionary, &s.frames, mask.as_deref(), delta, 0.0).unwrap();
            let (h, f) = (hard.certificate.objective, soft.objective);
            assert!(
                (h - f).abs() <= 1e-6 * h.abs().max(1e-9) + 1e-9,
                "seed {k}, δ {delta}: hard {h} soft(α=0) {f}"
            );
            assert!(soft.largest_slip <= 1e-6, "slip {}", soft.largest_slip);
        }
    }
}

#[test]
fn relaxing_the_diagonal_only_lowers_the_objective() {
    let base = stprim_tests::seed_base(1750);
    for k in 0..3u64 {
        let s = case(base + k, 3, vec![8, 12], 50);
        let mut previous = f64::INFINITY;
        let mut slips = Vec::new();
        for alpha in [0.0, 0.01, 0.1, 1.0] {
            let soft = encode_soft(&s.dictionary, &s.frames, None, 1.3, alpha).unwrap();
            assert!(
                soft.objective <= previous * (1.0 + 1e-7) + 1e-9,
                "seed {k}: α {alpha} raised the objective {previous} → {}",
                soft.objective
            );
            assert!(soft.largest_slip <= alpha + 1e-6);
            previous = soft.objective;
            slips.push(soft.largest_slip);
        }
        // With noise the frames are not exactly shifted primitives: the
        // relaxed model takes some of the room it has.
        assert!(slips[3] > 0.01, "seed {k}: slips {slips:?}");
    }
}

#[test]
fn bad_alpha_is_an_error() {
    let s = case(1, 2, vec![5], 20);
    for alpha in [-0.1, f64::NAN] {
        let e = encode_soft(&s.dictionary, &s.frames, None, 1.3, alpha).unwrap_err();
        assert!(e.to_string().contains("α"), "{e}");
    }
}
