//! The streaming solver against an independent receding horizon: after
//! every frame the window problem solved by Clarabel, the final
//! activations fixed (`stprim_tests::receding_horizon`).

use stprim::infer::stream::{stream_frames, StreamOptions};
use stprim::synth::{generate, SynthSpec};
use stprim_tests::Instance;

/// A synthetic sequence of `frames` frames (2 channels, primitives of 12
/// and 18 frames, 10 % noise) and the oracle's instance of it with `mask`,
/// δ = 1.3.
fn two_primitive_instance(
    seed: u64,
    frames: usize,
    mask: Option<Vec<bool>>,
) -> (stprim::synth::Synthetic, Instance) {
    let spec = SynthSpec {
        channels: 2,
        lengths: vec![12, 18],
        frames,
        noise: 0.1,
        seed,
        ..Default::default()
    };
    let s = generate(&spec);
    let inst = Instance {
        channels: 2,
        lengths: s.dictionary.lengths.clone(),
        weights: s.dictionary.weights.clone(),
        stride: 18 * 2,
        frames: s.frames.clone(),
        mask,
        delta: 1.3,
    };
    (s, inst)
}

#[test]
fn certified_stream_is_the_exact_receding_horizon() {
    let base = stprim_tests::seed_base(300);
    for seed in base..base + 4 {
        let mask: Option<Vec<bool>> = (seed == base + 3).then(|| {
            (0..110)
                .map(|t| !(40..65).contains(&t) && t % 7 != 3)
                .collect()
        });
        let (s, inst) = two_primitive_instance(seed, 110, mask.clone());
        let dict = &s.dictionary;
        let delta = inst.delta;
        let qmax = 18;
        let acts = inst.activations();
        let exact = |window: usize, latency: Option<usize>| StreamOptions {
            window: Some(window),
            latency,
            iterations: Some(500),
            certify: true,
            delta: Some(delta),
            ..Default::default()
        };
        let oracle = stprim_tests::oracle(&inst);
        let batch = oracle.objective;
        let run = stream_frames(
            dict,
            &s.frames,
            2,
            mask.as_deref(),
            &exact(256, None),
            |_| {},
        )
        .unwrap();
        let whole = inst.dense_objective(&inst.dense_finals(&run.finals));
        let ours = inst.dense_finals(&run.finals);
        let (worst, gap) = kkt(&inst, &ours);
        for (k, &(p, s)) in acts.iter().enumerate() {
            if (ours[k] - oracle.activations[k]).abs() > 2e-3 {
                println!(
                    "  ({p}, {s}): ours {:.4} oracle {:.4}",
                    ours[k], oracle.activations[k]
                );
            }
        }
        println!(
            "seed {seed}: all live {whole:.6e} batch {batch:.6e}; KKT residuals at most {worst:.2} of \
             the solver's tolerance, linearized gap {gap:.2e} {:?}",
            run.counters
        );
        // f32 residuals round at about 1e-7 of the data's energy.
        let floor = 2e-7 * inst.energy();
        // At its optimum to the solver's tolerance (checked here from the
        // frames), and so within 1e-5 of the batch optimum or, where the
        // free set is ill-conditioned (frames missing: curvatures down to
        // 3e-10 of the largest), within what those residuals bound.
        assert!(
            worst <= 1.0,
            "seed {seed}: KKT residuals {worst} of the tolerance"
        );
        assert!(
            whole - batch <= 1e-5 * batch + floor + gap && batch - whole <= floor,
            "seed {seed}: all live {whole} vs batch {batch} (gap bound {gap})"
        );
        let latency = 2 * qmax;
        let run = stream_frames(
            dict,
            &s.frames,
            2,
            mask.as_deref(),
            &exact(64, Some(latency)),
            |_| {},
        )
        .unwrap();
        let streamed = inst.dense_objective(&inst.dense_finals(&run.finals));
        let receding = stprim_tests::receding_horizon(&inst, latency).objective;
        println!(
            "seed {seed}: streamed {streamed:.6e}, receding horizon {receding:.6e}, batch {batch:.6e} {:?}",
            run.counters
        );
        // With frames missing a window's optimum is not unique (an
        // activation over missing frames only costs coverage), and which
        // one a solver picks changes what is final later (measured 1.1e-3,
        // ours the lower).
        let tolerance = if mask.is_some() { 2e-3 } else { 1e-5 };
        assert!(
            (streamed - receding).abs() <= tolerance * receding + floor,
            "seed {seed}: streamed {streamed} vs exact receding horizon {receding}"
        );
    }
}

/// The optimality of activations `a` of the whole problem, computed here
/// from the frames (in `f64`): each activation's KKT residual with the best
/// nonnegative multipliers of the frames whose coverage is at δ (coordinate
/// descent on their squared residuals), over what the streaming solver
/// allows it (its `OPTIMALITY`, 1e-5, of its curvature over the observed
/// frames plus of the largest primitive energy, the tolerance of a held
/// frame's multiplier; doubled for `f32` rounding), the worst of those
/// ratios; and the linearized duality gap those multipliers give, an upper
/// bound on the objective's excess over the optimum.
fn kkt(inst: &Instance, a: &[f64]) -> (f64, f64) {
    kkt_within(inst, a, &vec![true; a.len()])
}

/// [`kkt`] with only the activations `free` marks variable: the others are
/// fixed where they are (final in a stream's window), in the residuals and
/// the coverage but not in the conditions or the gap.
fn kkt_within(inst: &Instance, a: &[f64], free: &[bool]) -> (f64, f64) {
    let l = inst.frame_count();
    let d = inst.channels;
    let acts = inst.activations();
    let observed = |t: usize| inst.mask.as_ref().is_none_or(|m| m[t]);
    let mut r = vec![0.0; l * d];
    for t in (0..l).filter(|&t| observed(t)) {
        for c in 0..d {
            r[t * d + c] = -inst.frames[t * d + c];
        }
    }
    let mut cov = vec![0.0; l];
    let support =
        |s: isize, q: usize| (s.max(0) as usize)..((s + q as isize).max(0) as usize).min(l);
    for (k, &(p, s)) in acts.iter().enumerate() {
        for t in support(s, inst.lengths[p]) {
            cov[t] += a[k];
            if observed(t) {
                let q = (t as isize - s) as usize;
                for c in 0..d {
                    r[t * d + c] += a[k] * inst.w(p, q, c);
                }
            }
        }
    }
    let (mut g, mut h) = (vec![0.0; acts.len()], vec![0.0; acts.len()]);
    for (k, &(p, s)) in acts.iter().enumerate() {
        for t in support(s, inst.lengths[p]).filter(|&t| observed(t)) {
            let q = (t as isize - s) as usize;
            for c in 0..d {
                g[k] += inst.w(p, q, c) * r[t * d + c];
                h[k] += inst.w(p, q, c).powi(2);
            }
        }
    }
    let tight: Vec<usize> = (0..l)
        .filter(|&t| cov[t] > inst.delta * (1.0 - 1e-4))
        .collect();
    // The activations covering each frame at δ, found once.
    let covering: Vec<Vec<usize>> = tight
        .iter()
        .map(|&t| {
            (0..acts.len())
                .filter(|&k| free[k] && support(acts[k].1, inst.lengths[acts[k].0]).contains(&t))
                .collect()
        })
        .collect();
    let violation = |k: usize, reduced: f64| {
        if a[k] <= 0.0 {
            (-reduced).max(0.0)
        } else if a[k] >= 1.0 {
            reduced.max(0.0)
        } else {
            reduced.abs()
        }
    };
    let reduced = |u: &[f64]| -> Vec<f64> {
        let mut r = g.clone();
        for (mine, &uj) in covering.iter().zip(u) {
            for &k in mine {
                r[k] += uj;
            }
        }
        r
    };
    // Coordinate descent on the multipliers: each minimizes the squared
    // residuals of the activations covering its frame exactly (they are
    // piecewise quadratic in it: Newton steps end in a few).
    let mut u = vec![0.0; tight.len()];
    let mut rg = reduced(&u);
    for _ in 0..500 {
        let mut moved = 0.0f64;
        for (j, mine) in covering.iter().enumerate() {
            let mut shift = 0.0f64;
            for _ in 0..16 {
                let (mut slope, mut curvature) = (0.0, 0.0);
                for &k in mine {
                    let v = rg[k] + shift;
                    let active = if a[k] <= 0.0 {
                        v < 0.0
                    } else if a[k] >= 1.0 {
                        v > 0.0
                    } else {
                        true
                    };
                    if active {
                        slope += v;
                        curvature += 1.0;
                    }
                }
                if curvature == 0.0 {
                    break;
                }
                let next = (shift - slope / curvature).max(-u[j]);
                if next == shift {
                    break;
                }
                shift = next;
            }
            if shift != 0.0 {
                u[j] += shift;
                for &k in mine {
                    rg[k] += shift;
                }
                moved = moved.max(shift.abs());
            }
        }
        if moved < 1e-15 {
            break;
        }
    }
    let rg = reduced(&u);
    // A held frame's multiplier may be negative down to 1e-5 of the largest
    // primitive energy before the solver releases it.
    let scale = (0..inst.lengths.len())
        .map(|p| {
            (0..inst.lengths[p])
                .flat_map(|q| (0..d).map(move |c| (q, c)))
                .map(|(q, c)| inst.w(p, q, c).powi(2))
                .sum::<f64>()
        })
        .fold(0.0, f64::max);
    let worst = (0..acts.len())
        .filter(|&k| free[k])
        .map(|k| violation(k, rg[k]) / (2e-5 * (h[k] + scale)))
        .fold(0.0, f64::max);
    // gap = Σ_k max_{z ∈ [0, 1]} r_k (a_k − z) + Σ_t u_t (δ − c_t) ≥ f(a) − f*.
    let gap: f64 = (0..acts.len())
        .filter(|&k| free[k])
        .map(|k| rg[k] * a[k] - rg[k].min(0.0))
        .sum::<f64>()
        + tight
            .iter()
            .zip(&u)
            .map(|(&t, &ut)| ut * (inst.delta - cov[t]))
            .sum::<f64>();
    (worst, gap.max(0.0))
}

/// Each frame of the certified stream, one at a time: the window problem
/// of SPEC §8 at that frame (the frames seen so far, the activations the
/// stream made final fixed at the values it emitted, the coverage of every
/// frame, those to come included, at most δ) solved by Clarabel, and the
/// stream's live activations there no worse than its optimum. Unlike the
/// comparison of whole paths above, this does not depend on which of
/// several optimal points an earlier window took (with smooth primitives
/// and frames missing a window's optimum is far from unique).
#[test]
fn each_frame_of_the_certified_stream_is_at_its_window_optimum() {
    use stprim::infer::stream::{config_for, fixed_dictionary, new_encoder};
    use stprim_core::stream::Output;
    let base = stprim_tests::seed_base(400);
    let (mut frames_checked, mut unfinished, mut worst) = (0usize, 0usize, 0.0f64);
    let mut widest = 0.0f64;
    for seed in base..base + 3 {
        // The last instance with frames missing (a gap longer than a
        // primitive, and every seventh frame): its free sets' Hessians
        // have eigenvalues down to 3e-10 of the largest.
        let frames = 90;
        let mask: Option<Vec<bool>> = (seed == base + 2).then(|| {
            (0..frames)
                .map(|t| !(30..50).contains(&t) && t % 7 != 3)
                .collect()
        });
        let (s, inst) = two_primitive_instance(seed, frames, mask.clone());
        let dict = &s.dictionary;
        let (delta, latency) = (inst.delta, 36);
        let acts = inst.activations();
        let options = StreamOptions {
            window: Some(64),
            latency: Some(latency),
            iterations: Some(500),
            certify: true,
            delta: Some(delta),
            ..Default::default()
        };
        let fixed = fixed_dictionary(dict).unwrap();
        let (config, _) = config_for(&fixed, &options).unwrap();
        let mut encoder = new_encoder(&fixed, config).unwrap();
        let mut emitted = vec![0.0f64; acts.len()];
        let index = |p: usize, s: i64| {
            acts.iter()
                .position(|&(q, o)| q == p && o as i64 == s)
                .expect("an activation of the instance")
        };
        let floor = 2e-7 * inst.energy();
        for t in 0..frames {
            if mask.as_ref().is_some_and(|m| !m[t]) {
                continue;
            }
            let frame: Vec<f32> = s.frames[t * 2..t * 2 + 2]
                .iter()
                .map(|&v| v as f32)
                .collect();
            let before = encoder.counters();
            let report = encoder
                .push(&fixed, t as i64, &frame, |o| {
                    if let Output::Activation(a) = o {
                        emitted[index(a.primitive, a.onset)] = f64::from(a.strength);
                    }
                })
                .expect("a valid frame");
            // Onsets before the oldest live one are final: fixed where the
            // stream left them; live ones free in the box.
            let oldest = t as i64 - latency as i64;
            let stprim_tests::StreamedWindow { lo, hi, ours, free } =
                stprim_tests::streamed_window(&acts, oldest, t as i64, &emitted, |p, o| {
                    f64::from(encoder.live(p, o).expect("live").strength)
                });
            let mut window = inst.clone();
            window.mask = Some(
                (0..frames)
                    .map(|u| u <= t && mask.as_ref().is_none_or(|m| m[u]))
                    .collect(),
            );
            let oracle = stprim_tests::oracle_within(&window, &lo, &hi);
            assert!(
                matches!(
                    oracle.status,
                    clarabel::solver::SolverStatus::Solved
                        | clarabel::solver::SolverStatus::AlmostSolved
                ),
                "seed {seed}, frame {t}: Clarabel {:?}",
                oracle.status
            );
            let value = window.dense_objective(&ours);
            let optimal = encoder.counters().optimal > before.optimal;
            let (residuals, gap) = kkt_within(&window, &ours, &free);
            // A frame that ends optimal is certified: its KKT conditions
            // hold to the solver's tolerance (checked here from the
            // frames), so it is within 1e-5 of the window's optimum or, on
            // an ill-conditioned free set, within the gap they bound. One
            // that ran out of iterations is feasible, and within the path
            // tolerance of the test above.
            let allowed = if optimal {
                assert!(
                    residuals <= 1.0,
                    "seed {seed}, frame {t}: ended optimal with KKT residuals {residuals:.2} of the tolerance"
                );
                1e-5 * oracle.objective + floor + gap
            } else {
                unfinished += 1;
                2e-3 * oracle.objective + floor
            };
            assert!(
                value - oracle.objective <= allowed,
                "seed {seed}, frame {t} ({} iterations, {}): window objective {value} vs Clarabel {} (allowed {allowed:.2e} over, gap bound {gap:.2e})",
                report.iterations,
                if optimal { "ended optimal" } else { "not optimal" },
                oracle.objective
            );
            assert!(
                oracle.objective - value <= 1e-6 * oracle.objective + floor,
                "seed {seed}, frame {t}: window objective {value} below Clarabel's optimum {}",
                oracle.objective
            );
            // The gap the stream certifies bounds its distance to the
            // optimum, whether the frame ended optimal or not.
            let certified = f64::from(report.gap.expect("a certified stream reports its gap"));
            assert!(
                value - oracle.objective <= certified + floor,
                "seed {seed}, frame {t}: window objective {value} vs Clarabel {}, beyond the stream's certified gap {certified:.3e}",
                oracle.objective
            );
            widest = widest.max(certified / (1e-5 * oracle.objective + floor));
            if optimal {
                worst = worst.max((value - oracle.objective) / (1e-5 * oracle.objective + floor));
            }
            frames_checked += 1;
        }
    }
    println!(
        "{frames_checked} windows, {unfinished} not optimal; the optimal ones over Clarabel's optimum by at most {worst:.2} × (1e-5 of it + rounding); the certified gaps at most {widest:.2} × that"
    );
    assert!(frames_checked > 200);
    assert!(
        unfinished * 20 <= frames_checked,
        "{unfinished} of {frames_checked} windows not optimal"
    );
}
