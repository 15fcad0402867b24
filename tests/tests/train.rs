//! Training: the objective never increases from one alternating iteration
//! to the next (each step is an exact or monotone convex minimization).

use stprim::learn::train::{train, TrainOptions};
use stprim::synth::{generate, SynthSpec};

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
            ..Default::default()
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
                stprim::learn::wstep::Loss::Paper
            } else {
                stprim::learn::wstep::Loss::Squared
            },
            ..Default::default()
        };
        let (_, report) =
            train(std::slice::from_ref(&s.frames), 2, &options, |_, _, _| {}).unwrap();
        println!(
            "k {k}: {:?}, selections {:?}",
            report.objective, report.selections
        );
        // Alternation never increases it; a selection may, by at most the
        // pruning tolerance unless it removed a too-short primitive.
        for (i, w) in report.objective.windows(2).enumerate() {
            if report.selections.iter().any(|s| s.iteration == i + 1) {
                continue;
            }
            assert!(w[1] <= w[0] * (1.0 + 1e-12), "increase: {w:?}");
        }
        for s in &report.selections {
            assert!(
                s.short || s.after <= s.before * (1.0 + options.prune),
                "{s:?}"
            );
        }
    }
}

/// With a warm-up (η rising, δ falling to their values), what the summary
/// reports after it is the trained objective: it never increases from the
/// first iteration after it on (the warm-up's last activations are
/// feasible at δ) and every started primitive lives through it; the
/// objectives within it are at the smaller η and may rise. Selection is off
/// here: its trials are what makes training slow, and their increases have
/// their test above.
#[test]
fn after_the_warm_up_the_objective_never_increases() {
    let base = stprim_tests::seed_base(640);
    for k in 0..2u64 {
        // Four primitives of 20-60 frames, started as five of 90: the
        // shapes of the `stprim synth` instance in DESIGN's training row
        // (whose first W-step without a warm-up zeroes one; these seeds'
        // need not).
        let s = generate(&SynthSpec {
            channels: 4,
            lengths: vec![20, 60, 30, 45],
            frames: 1500,
            noise: 0.05,
            seed: base + k,
            ..Default::default()
        });
        let warmup = 5;
        let options = TrainOptions {
            lengths: vec![90; 5],
            warmup,
            max_iterations: warmup + 3,
            tolerance: 0.0,
            prune: -1.0,
            seed: base + k,
            ..Default::default()
        };
        let mut alive = Vec::new();
        let (_, report) = train(std::slice::from_ref(&s.frames), 4, &options, |_, _, n| {
            alive.push(n)
        })
        .unwrap();
        println!("k {k}: {:?}, alive {alive:?}", report.objective);
        assert!(alive[..=warmup].iter().all(|&n| n == 5), "{alive:?}");
        for (i, w) in report.objective.windows(2).enumerate().skip(warmup) {
            assert!(w[1] <= w[0] * (1.0 + 1e-12), "increase at {i}: {w:?}");
        }
    }
}

/// Synthetic ground truth (two smooth primitives of
/// 30 and 45 frames, non-overlapping occurrences at random gaps and
/// strengths, 5 % noise). Training starts with three primitives of 60 frames
/// and must keep exactly two, each within 10 % of a true length (the span
/// of its columns above `trim` of its largest, as training measures its
/// own), shaped like it (normalized cross-correlation ≥ 0.95 at the best
/// lag), and find the held-out onsets (F1 ≥ 0.95 at ±3 frames, after the
/// lag). Every one of 10 seeds; `STPRIM_TEST_SEED` moves them. About two
/// minutes in `cargo test` (CI runs it); to look at one,
/// `cargo test --release -p stprim-tests --test train recovers -- --nocapture`
/// (`STPRIM_RECOVERY_SEEDS=1,2` runs only those, `STPRIM_RECOVERY_RESTARTS`
/// changes the restarts).
#[test]
fn recovers_synthetic_primitives() {
    use stprim::synth::{align, f1, match_onsets};
    let truth_lengths = [30usize, 45];
    let (d, half) = (3usize, 900usize);
    let base = stprim_tests::seed_base(0);
    let mut failures = Vec::new();
    // `STPRIM_RECOVERY_SEEDS=4,5` runs only those (to look into one).
    let only: Option<Vec<u64>> = std::env::var("STPRIM_RECOVERY_SEEDS")
        .ok()
        .map(|v| v.split(',').filter_map(|x| x.trim().parse().ok()).collect());
    for seed in base + 1..=base + 10 {
        if only.as_ref().is_some_and(|o| !o.contains(&seed)) {
            continue;
        }
        let s = generate(&SynthSpec {
            channels: d,
            lengths: truth_lengths.to_vec(),
            frames: 2 * half,
            noise: 0.05,
            seed,
            taper: 0.1,
        });
        let (train_frames, test_frames) = s.frames.split_at(half * d);
        let options = TrainOptions {
            lengths: vec![60; truth_lengths.len() + 1],
            max_iterations: 60,
            seed: seed * 7919,
            eta: 1.0,
            restarts: std::env::var("STPRIM_RECOVERY_RESTARTS")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(4),
            ..Default::default()
        };
        let (dict, report) = train(&[train_frames.to_vec()], d, &options, |_, _, _| {}).unwrap();
        let columns = |dict: &stprim::io::dictionary::Dictionary, p: usize| -> Vec<Vec<f64>> {
            let prims = dict.primitives();
            (0..prims.length(p))
                .map(|q| prims.column(p, q).to_vec())
                .collect()
        };
        // Each learned primitive to the true one it correlates with best.
        let matches: Vec<(usize, f64, isize)> = (0..dict.lengths.len())
            .map(|p| {
                (0..truth_lengths.len())
                    .map(|t| {
                        let (c, lag) = align(&columns(&s.dictionary, t), &columns(&dict, p));
                        (t, c, lag)
                    })
                    .fold(
                        (0, f64::NEG_INFINITY, 0),
                        |b, c| if c.1 > b.1 { c } else { b },
                    )
            })
            .collect();
        let enc = stprim::infer::encode::encode(&dict, test_frames, None, 1.0).unwrap();
        // Occurrences with at least 3 frames inside the held-out half, true
        // and found alike (fewer cannot be told from noise).
        let visible =
            |&(p, o): &(usize, isize)| o > 3 - truth_lengths[p] as isize && o < half as isize - 3;
        let found: Vec<(usize, isize)> = stprim::infer::encode::occurrences(&enc.nonzero(&dict), 2)
            .iter()
            .filter(|a| a.strength >= 0.3)
            .map(|a| (matches[a.primitive].0, a.onset - matches[a.primitive].2))
            .filter(visible)
            .collect();
        let truth: Vec<(usize, isize)> = s
            .truth
            .iter()
            .map(|a| (a.primitive, a.onset - half as isize))
            .filter(visible)
            .collect();
        let onsets = f1(match_onsets(&truth, &found, 3));
        // A true primitive's length as training measures its own: the span
        // of columns above `trim` of its largest (the tapered ends of a
        // generated primitive can be near zero: seed 108's first ends
        // 0.18, 0.06, 0.05, 0.01 of its largest column).
        let trim = TrainOptions::default().trim;
        let truth_prims = s.dictionary.primitives();
        let effective: Vec<usize> = (0..truth_lengths.len())
            .map(|t| {
                let norms: Vec<f64> = (0..truth_prims.length(t))
                    .map(|q| {
                        truth_prims
                            .column(t, q)
                            .iter()
                            .map(|v| v * v)
                            .sum::<f64>()
                            .sqrt()
                    })
                    .collect();
                let top = norms.iter().copied().fold(0.0, f64::max);
                let first = norms.iter().position(|&n| n >= trim * top).unwrap_or(0);
                let last = norms.iter().rposition(|&n| n >= trim * top).unwrap_or(0);
                last + 1 - first
            })
            .collect();
        let line = format!(
            "seed {seed}: kept {:?} of lengths {:?} (truth {effective:?}; selections {}, \
             restarts {:.1?}); matches (truth, correlation, lag) {:.3?}; onset F1 {onsets:.3}",
            dict.lengths.len(),
            dict.lengths,
            report.selections.len(),
            report.restarts,
            matches,
        );
        println!("{line}");
        let mut covered = vec![false; truth_lengths.len()];
        let mut ok = dict.lengths.len() == truth_lengths.len() && onsets >= 0.95;
        for (p, &(t, c, _)) in matches.iter().enumerate() {
            let q = effective[t] as f64;
            ok &= !covered[t] && c >= 0.95 && (dict.lengths[p] as f64 - q).abs() <= 0.1 * q;
            covered[t] = true;
        }
        if !ok {
            failures.push(line);
        }
    }
    assert!(
        failures.is_empty(),
        "not recovered:\n{}",
        failures.join("\n")
    );
}

/// A training that the alternation budget ends is never said to have
/// converged: with any budget below what the unbounded run took, the run is
/// the same until the budget runs out (training is deterministic), so it
/// ends by the budget, also when the budget cuts a selection trial short
/// in the iteration that converged (that used to be reported as
/// converged: the trial counted as merely unacceptable).
#[test]
fn a_training_the_budget_cut_short_never_says_converged() {
    use stprim::learn::train::Stop;
    let base = stprim_tests::seed_base(650);
    for k in 0..3u64 {
        let s = generate(&SynthSpec {
            channels: 2,
            lengths: vec![20, 28],
            frames: 400,
            noise: 0.05,
            seed: base + k,
            ..Default::default()
        });
        let options = TrainOptions {
            lengths: vec![36, 36, 36],
            max_iterations: 200,
            seed: base + k,
            ..Default::default()
        };
        let run = |budget: Option<usize>| {
            let options = TrainOptions {
                max_alternations: budget,
                ..options.clone()
            };
            train(std::slice::from_ref(&s.frames), 2, &options, |_, _, _| {})
                .unwrap()
                .1
        };
        let unbounded = run(None);
        assert_eq!(unbounded.stop, Stop::Converged, "seed {}", base + k);
        let total = unbounded.alternations;
        // Selection ran trials after the objective settled: the budgets
        // below cut into them.
        assert!(
            !unbounded.selections.is_empty() || total > unbounded.objective.len(),
            "seed {}: no selection trials ({total} alternations)",
            base + k
        );
        for budget in [total - 1, total - 3, unbounded.objective.len()] {
            let bounded = run(Some(budget));
            assert_eq!(
                bounded.stop,
                Stop::AlternationBudget,
                "seed {}: budget {budget} of {total}",
                base + k
            );
            assert!(bounded.alternations <= budget);
        }
    }
}

/// A primitive alive at the end that selection had no budget to remove
/// (here too short against the longest) is left out of the dictionary and
/// counted as left out, apart from the zeroed ones and those selection
/// removed, in the report and its JSON.
#[test]
fn what_training_leaves_out_at_the_end_is_counted() {
    let base = stprim_tests::seed_base(660);
    let s = generate(&SynthSpec {
        channels: 2,
        lengths: vec![30],
        frames: 300,
        noise: 0.05,
        seed: base,
        ..Default::default()
    });
    let options = TrainOptions {
        lengths: vec![40, 4],
        max_iterations: 3,
        max_alternations: Some(3),
        seed: base,
        ..Default::default()
    };
    let (dict, report) = train(std::slice::from_ref(&s.frames), 2, &options, |_, _, _| {}).unwrap();
    assert_eq!(report.left_out, 1, "{report:?}");
    assert_eq!(report.kept, 1);
    assert_eq!(dict.lengths.len(), 1);
    assert!(report.kept + report.selections.len() + report.left_out <= options.lengths.len());
    assert_eq!(report.to_json()["left_out"], 1);
}
