//! The streaming encoder: feasibility, exact bookkeeping, bad input,
//! reproducibility, and its distance to the batch optimum (within 1 % at
//! the defaults, going to 1 as window and budget grow, and the window
//! solver against each frame's window solved by Clarabel). CMU walking is
//! in `stream_cmu.rs`.

use stprim::infer::stream::{evaluate_activations, fixed_dictionary, stream_frames, StreamOptions};
use stprim::synth::{generate, SynthSpec};
use stprim_core::stream::{Output, StreamConfig, StreamError};

fn spec(seed: u64) -> SynthSpec {
    SynthSpec {
        channels: 3,
        lengths: vec![20, 30],
        frames: 400,
        noise: 0.05,
        seed,
        ..Default::default()
    }
}

/// Streams a synthetic sequence with the default options.
fn run_default(s: &stprim::synth::Synthetic, channels: usize) -> stprim::infer::stream::StreamRun {
    stream_frames(
        &s.dictionary,
        &s.frames,
        channels,
        None,
        &StreamOptions::default(),
        |_| {},
    )
    .unwrap()
}

#[test]
fn streamed_activations_are_feasible_and_explain_the_data() {
    let base = stprim_tests::seed_base(40);
    for seed in base..base + 6 {
        let s = generate(&spec(seed));
        let run = run_default(&s, 3);
        let (f, violation) = evaluate_activations(&s.dictionary, &s.frames, None, &run.finals, 1.3);
        assert!(violation <= 1e-5, "seed {seed}");
        // Better than no activations at all (how close it comes to the
        // batch optimum: `default_streaming_is_within_one_percent_of_batch`).
        let (zero, _) = evaluate_activations(&s.dictionary, &s.frames, None, &[], 1.3);
        assert!(f < 0.5 * zero, "seed {seed}: {f} vs {zero}");
        assert_eq!(run.counters.rejected, 0);
        assert_eq!(run.reports.len(), 400);
    }
}

#[test]
fn clean_separated_occurrences_become_events_at_their_onsets() {
    // One primitive, occurrences apart, no noise: every true onset is an
    // event (±2 frames), and there is no other event.
    let spec = SynthSpec {
        channels: 2,
        lengths: vec![20],
        frames: 300,
        noise: 0.0,
        seed: 3,
        ..Default::default()
    };
    let s = generate(&spec);
    let run = run_default(&s, 2);
    let events: Vec<isize> = run
        .events
        .iter()
        .map(|e| e.onset().round() as isize)
        .collect();
    for t in &s.truth {
        assert!(
            events.iter().any(|&e| (e - t.onset).abs() <= 2),
            "missed {:?} in {events:?}",
            t.onset
        );
    }
    for e in &events {
        assert!(
            s.truth.iter().any(|t| (t.onset - e).abs() <= 2),
            "false event {e}"
        );
    }
}

#[test]
fn bad_frames_are_rejected_counted_and_change_nothing() {
    let s = generate(&spec(7));
    let fixed = fixed_dictionary(&s.dictionary).unwrap();
    let config = StreamConfig::for_dictionary(&*fixed, 120);
    let run = |inject: bool| {
        let mut enc = stprim::infer::stream::new_encoder(&fixed, config).unwrap();
        let mut out = Vec::new();
        for (t, row) in s.frames.chunks_exact(3).enumerate() {
            let y: Vec<f32> = row.iter().map(|&v| v as f32).collect();
            if inject && t % 17 == 5 {
                let mut bad = y.clone();
                bad[1] = f32::NAN;
                assert_eq!(
                    enc.push(&fixed, t as i64, &bad, |a| out.push(a)),
                    Err(StreamError::NonFinite { channel: 1 })
                );
                assert_eq!(
                    enc.push(&fixed, t as i64, &y[..2], |a| out.push(a)),
                    Err(StreamError::WrongLength {
                        expected: 3,
                        actual: 2
                    })
                );
                let inf = [f32::INFINITY, 0.0, 0.0];
                assert!(enc.push(&fixed, t as i64, &inf, |a| out.push(a)).is_err());
            }
            enc.push(&fixed, t as i64, &y, |a| out.push(a)).unwrap();
            if inject && t % 23 == 9 {
                // Out of order: the same index again, and an older one.
                assert!(matches!(
                    enc.push(&fixed, t as i64, &y, |a| out.push(a)),
                    Err(StreamError::OutOfOrder { .. })
                ));
                assert!(matches!(
                    enc.push(&fixed, t as i64 - 3, &y, |a| out.push(a)),
                    Err(StreamError::OutOfOrder { .. })
                ));
            }
        }
        enc.flush(&fixed, |a| out.push(a));
        (out, enc.counters())
    };
    let (clean, c0) = run(false);
    let (dirty, c1) = run(true);
    assert_eq!(clean, dirty, "rejected frames leave no trace");
    assert_eq!(c0.rejected, 0);
    let injected =
        (0..400).filter(|t| t % 17 == 5).count() * 3 + (0..400).filter(|t| t % 23 == 9).count() * 2;
    assert_eq!(c1.rejected as usize, injected);
    assert_eq!(c1.frames, 400);
}

#[test]
fn skipped_indices_are_missing_frames() {
    let s = generate(&spec(8));
    let mask: Vec<bool> = (0..400).map(|t| !(100..130).contains(&t)).collect();
    let run = stream_frames(
        &s.dictionary,
        &s.frames,
        3,
        Some(&mask),
        &StreamOptions::default(),
        |_| {},
    )
    .unwrap();
    assert_eq!(run.counters.missing, 30);
    assert_eq!(run.reports.len(), 370);
    let (_, violation) = evaluate_activations(&s.dictionary, &s.frames, None, &run.finals, 1.3);
    assert!(violation <= 1e-5);
}

#[test]
fn rerun_is_bit_identical() {
    let s = generate(&spec(9));
    let a = stream_frames(
        &s.dictionary,
        &s.frames,
        3,
        None,
        &StreamOptions::default(),
        |_| {},
    )
    .unwrap();
    let b = stream_frames(
        &s.dictionary,
        &s.frames,
        3,
        None,
        &StreamOptions::default(),
        |_| {},
    )
    .unwrap();
    assert_eq!(a.finals, b.finals);
    let na: Vec<u32> = a
        .reports
        .iter()
        .map(|r| r.residual_norm.to_bits())
        .collect();
    let nb: Vec<u32> = b
        .reports
        .iter()
        .map(|r| r.residual_norm.to_bits())
        .collect();
    assert_eq!(na, nb);
}

/// One encoder, two streams (a device serves one after another): the
/// second is the first again, bit for bit.
#[test]
fn a_second_stream_through_the_same_encoder_is_the_first() {
    let s = generate(&spec(14));
    let fixed = fixed_dictionary(&s.dictionary).unwrap();
    let config = StreamConfig::for_dictionary(&*fixed, 128);
    let mut enc = stprim::infer::stream::new_encoder(&fixed, config).unwrap();
    let mut once = || {
        let mut out = Vec::new();
        for (t, row) in s.frames.chunks_exact(3).enumerate().take(300) {
            let y: Vec<f32> = row.iter().map(|&v| v as f32).collect();
            let r = enc
                .push(&fixed, 1000 + t as i64, &y, |o| out.push(o))
                .unwrap();
            out.push(Output::Activation(stprim_core::stream::FinalActivation {
                primitive: usize::MAX,
                onset: r.index,
                strength: r.residual_norm,
            }));
        }
        enc.flush(&fixed, |o| out.push(o));
        out
    };
    let first = once();
    let second = once();
    assert!(first.len() > 300);
    assert_eq!(first, second);
}

#[test]
fn configuration_and_dictionary_errors() {
    let s = generate(&spec(10));
    let fixed = fixed_dictionary(&s.dictionary).unwrap();
    let mut config = StreamConfig::for_dictionary(&*fixed, 120);
    config.latency = 2000;
    assert!(matches!(
        stprim::infer::stream::boxed_encoder(&fixed, config),
        Err(StreamError::LatencyTooLong { .. })
    ));
    config.latency = 10;
    config.delta = f32::NAN;
    assert_eq!(
        stprim::infer::stream::boxed_encoder(&fixed, config).err(),
        Some(StreamError::BadConfig)
    );
    config.delta = 1.3;
    let mut enc = stprim::infer::stream::new_encoder(&fixed, config).unwrap();
    let other = fixed_dictionary(&generate(&spec(11)).dictionary).unwrap();
    assert_eq!(
        enc.push(&other, 0, &[0.0; 3], |_| {}),
        Err(StreamError::DictionaryMismatch)
    );
    assert_eq!(enc.counters().rejected, 1);
}

/// The free set's stored gradients are the exact gradients of the frames
/// seen so far, recomputed here from the frames and every activation (the
/// final ones as emitted, the live ones as the encoder holds them) after
/// every frame, with gaps on the way.
#[test]
fn free_gradients_are_exact() {
    check_bookkeeping(&spec(12));
    check_bookkeeping(&SynthSpec {
        channels: 2,
        lengths: vec![30],
        frames: 800,
        noise: 0.05,
        seed: 102,
        ..Default::default()
    });
}

fn check_bookkeeping(spec: &SynthSpec) {
    let s = generate(spec);
    let d = spec.channels;
    let dict = &s.dictionary;
    let fixed = fixed_dictionary(dict).unwrap();
    let config = StreamConfig::for_dictionary(&*fixed, 128);
    let latency = config.latency as i64;
    let mut enc = stprim::infer::stream::new_encoder(&fixed, config).unwrap();
    let scale = dict.weights.iter().map(|w| w * w).sum::<f64>().sqrt();
    let mut finals: Vec<(usize, i64, f64)> = Vec::new();
    let mut observed = vec![false; spec.frames];
    let (mut worst, mut checked) = (0.0f64, 0usize);
    for (t, row) in s.frames.chunks_exact(d).enumerate() {
        if t % 50 == 25 || (200..230).contains(&t) {
            continue;
        }
        observed[t] = true;
        let y: Vec<f32> = row.iter().map(|&v| v as f32).collect();
        enc.push(&fixed, t as i64, &y, |o| {
            if let Output::Activation(a) = o {
                finals.push((a.primitive, a.onset, f64::from(a.strength)));
            }
        })
        .unwrap();
        if t % 7 != 0 {
            continue;
        }
        let now = t as i64;
        let mut acts = finals.clone();
        for p in 0..dict.lengths.len() {
            for s0 in now - latency..=now {
                if let Some(a) = enc.live(p, s0) {
                    acts.push((p, s0, f64::from(a.strength)));
                }
            }
        }
        let residual = |tau: usize, c: usize| {
            let mut r = -s.frames[tau * d + c];
            for &(p, s0, a) in &acts {
                let q = tau as i64 - s0;
                if q >= 0 && (q as usize) < dict.lengths[p] {
                    r += a * dict.weights[p * dict.stride() + q as usize * d + c];
                }
            }
            r
        };
        for tau in (now - latency).max(0)..=now {
            if let Some(r) = enc.residual(tau) {
                if observed[tau as usize] {
                    for (c, &rc) in r.iter().enumerate().take(d) {
                        let e = (f64::from(rc) - residual(tau as usize, c)).abs();
                        assert!(e <= 1e-4, "frame {t}: residual of {tau} off by {e}");
                    }
                }
            }
        }
        for p in 0..dict.lengths.len() {
            for s0 in now - latency..=now {
                let Some(a) = enc.live(p, s0) else { continue };
                if !a.free {
                    // Outside the free set an activation sits on a bound.
                    assert!(
                        a.strength == 0.0 || a.strength == 1.0,
                        "frame {t}: ({p}, {s0}) at {} but not free",
                        a.strength
                    );
                    continue;
                }
                let mut g = 0.0;
                for q in 0..dict.lengths[p] {
                    let tau = s0 + q as i64;
                    if tau < 0 || tau > now || !observed[tau as usize] {
                        continue;
                    }
                    for c in 0..d {
                        g +=
                            dict.weights[p * dict.stride() + q * d + c] * residual(tau as usize, c);
                    }
                }
                let error = (f64::from(a.gradient) - g).abs();
                worst = worst.max(error);
                checked += 1;
                assert!(
                    error <= 1e-4 * scale,
                    "frame {t}, ({p}, {s0}): {} vs exact {g}",
                    a.gradient
                );
            }
        }
    }
    println!("{checked} free gradients checked, worst error {worst:.3e} (scale {scale:.3})");
    assert!(checked > 100);
}

fn streamed_and_batch(
    spec: &SynthSpec,
    options: &StreamOptions,
) -> (
    f64,
    f64,
    stprim::infer::stream::StreamRun,
    stprim::infer::encode::Encoding,
    stprim::Dictionary,
) {
    let s = generate(spec);
    let run = stream_frames(
        &s.dictionary,
        &s.frames,
        spec.channels,
        None,
        options,
        |_| {},
    )
    .unwrap();
    let (streamed, violation) =
        evaluate_activations(&s.dictionary, &s.frames, None, &run.finals, 1.3);
    assert!(
        violation <= 1e-5,
        "streamed activations infeasible by {violation}"
    );
    let enc = stprim::infer::encode::encode(&s.dictionary, &s.frames, None, 1.3).unwrap();
    (streamed, enc.certificate.objective, run, enc, s.dictionary)
}

#[test]
fn default_streaming_is_within_one_percent_of_batch() {
    // Issue 5: every sequence within 1 % of the batch optimum with the
    // default settings (the window solver on).
    let base = stprim_tests::seed_base(100);
    let mut ratios = Vec::new();
    for k in 0..8u64 {
        let (channels, lengths, frames) = match k % 4 {
            0 => (4, vec![40, 60], 1200),
            1 => (8, vec![64; 4], 1200),
            2 => (2, vec![30], 800),
            _ => (3, vec![20, 30], 1000),
        };
        let spec = SynthSpec {
            channels,
            lengths,
            frames,
            noise: 0.05,
            seed: base + k,
            ..Default::default()
        };
        let (streamed, batch, ..) = streamed_and_batch(&spec, &StreamOptions::default());
        ratios.push(streamed / batch);
    }
    ratios.sort_by(f64::total_cmp);
    println!("ratios {ratios:?}");
    assert!(ratios[7] <= 1.01, "over 1 %: {ratios:?}");
    if std::env::var_os("STPRIM_TEST_SEED").is_none() {
        // At the fixed seeds, the worst is the figure docs/DESIGN.md states.
        let row = stprim_tests::design_row("the 8 sequences of");
        let stated = stprim_tests::cell_numbers(&row[1])[0];
        assert!(
            (ratios[7] - stated).abs() <= 1e-4,
            "worst {:.5}, docs/DESIGN.md states {stated}",
            ratios[7]
        );
    }
}

#[test]
fn ratio_falls_as_window_latency_and_budget_grow() {
    let base = stprim_tests::seed_base(200);
    // (window, working-set iterations a frame)
    let settings = [(128usize, 4usize), (256, 8), (256, 16), (512, 64)];
    let mut mean = vec![0.0; settings.len()];
    for k in 0..4u64 {
        let spec = SynthSpec {
            channels: 4,
            lengths: vec![30, 40],
            frames: 800,
            noise: 0.05,
            seed: base + k,
            ..Default::default()
        };
        for (i, &(window, budget)) in settings.iter().enumerate() {
            let options = StreamOptions {
                window: Some(window),
                iterations: Some(budget),
                ..Default::default()
            };
            let (streamed, batch, ..) = streamed_and_batch(&spec, &options);
            mean[i] += (streamed / batch) / 4.0;
        }
    }
    println!("mean ratio by (window, iterations) {settings:?}: {mean:?}");
    assert!(mean.windows(2).all(|w| w[1] <= w[0] * 1.001), "{mean:?}");
    assert!(mean[settings.len() - 1] <= 1.005, "{mean:?}");
}

#[test]
fn events_agree_with_batch_occurrences() {
    // F1 of the stream's events against the batch optimum's occurrences of
    // the same threshold (grouped the same way), onsets within a tenth of
    // the primitive's length.
    let base = stprim_tests::seed_base(300);
    let (mut tp, mut fp, mut fneg) = (0usize, 0usize, 0usize);
    for k in 0..6u64 {
        let spec = SynthSpec {
            channels: 4,
            lengths: vec![40, 60],
            frames: 1200,
            noise: 0.05,
            seed: base + k,
            ..Default::default()
        };
        let (_, _, run, enc, dict) = streamed_and_batch(&spec, &StreamOptions::default());
        let batch = stprim::infer::encode::events(&dict, &enc.nonzero(&dict), 1200, None, 0.5, 0.5);
        let (m, e, missed) =
            stprim::infer::encode::match_events(&batch, &run.events, &dict.lengths);
        tp += m;
        fp += e;
        fneg += missed;
    }
    let f1 = stprim::synth::f1((tp, fp, fneg));
    println!("events: {tp} matched, {fp} extra, {fneg} missed, F1 {f1:.3}");
    assert!(f1 >= 0.95, "F1 {f1}");
}

/// 10⁶ frames (a 2000-frame recording looped, its indices continuing):
/// memory is the encoder's fixed size by construction; the output must be
/// bit-identical on a rerun and the counters exact. Slow in a debug build:
/// `cargo test --release -p stprim-tests --test stream -- --ignored soak`.
/// A long stream twice, through fixed memory: bit-identical, nothing
/// rejected, every final activation in the box. 200 000 frames in CI
/// (a few seconds); `STPRIM_SOAK_FRAMES=10000000` for the 10⁷ soak.
#[test]
fn soak() {
    let frames_total: i64 = match std::env::var("STPRIM_SOAK_FRAMES") {
        Ok(v) => v
            .parse()
            .unwrap_or_else(|_| panic!("STPRIM_SOAK_FRAMES={v:?}: not a frame count")),
        Err(_) => 200_000,
    };
    use std::hash::{Hash, Hasher};
    let s = generate(&SynthSpec {
        channels: 3,
        lengths: vec![20, 30],
        frames: 2000,
        noise: 0.05,
        seed: 5,
        ..Default::default()
    });
    let fixed = fixed_dictionary(&s.dictionary).unwrap();
    let config = StreamConfig::for_dictionary(&*fixed, 128);
    let run = || {
        let mut enc = Box::new(
            stprim_core::stream::StreamEncoder::<16, 8, 256, 128>::new(&fixed, config).unwrap(),
        );
        let mut h = std::collections::hash_map::DefaultHasher::new();
        let mut count = 0u64;
        let frames: Vec<f32> = s.frames.iter().map(|&v| v as f32).collect();
        for t in 0..frames_total {
            let y = &frames[(t as usize % 2000) * 3..][..3];
            let r = enc.push(&fixed, t, y, |o| {
                if let Output::Activation(a) = o {
                    assert!((0.0..=1.0).contains(&a.strength), "{a:?}");
                    a.primitive.hash(&mut h);
                    a.onset.hash(&mut h);
                    a.strength.to_bits().hash(&mut h);
                    count += 1;
                }
            });
            r.unwrap().residual_norm.to_bits().hash(&mut h);
        }
        (h.finish(), count, enc.counters())
    };
    let a = run();
    let b = run();
    println!("soak: {} final activations, hash {:016x}", a.1, a.0);
    assert_eq!(a.0, b.0, "bit-identical rerun");
    assert_eq!(a.2.frames, frames_total as u64);
    assert_eq!(a.2.rejected, 0);
    // About one final activation in four frames on this recording.
    assert!(a.1 as i64 > frames_total / 20, "{} final activations", a.1);
}

#[test]
fn dictionary_over_capacity_is_an_error() {
    let refused = |lengths: Vec<usize>, frames: usize| {
        let s = generate(&SynthSpec {
            channels: 2,
            lengths,
            frames,
            noise: 0.0,
            seed: 1,
            ..Default::default()
        });
        stream_frames(
            &s.dictionary,
            &s.frames,
            2,
            None,
            &StreamOptions::default(),
            |_| {},
        )
        .unwrap_err()
        .to_string()
    };
    // Nine primitives: one more than the host encoder holds.
    let err = refused(vec![5; 9], 50);
    assert!(err.contains("capacity") && err.contains("P ≤ 8"), "{err}");
    // A primitive longer than the host's 256 frames.
    let err = refused(vec![300], 400);
    assert!(err.contains("Length"), "{err}");
}

/// The results depend on the dictionary, the configuration and the frames,
/// not on the capacities the encoder was built with: a device
/// (`StreamEncoder<8, 4, 64, 128>`) and the host (`HostEncoder`) agree bit
/// for bit, which is what lets `stprim stream` check a device's events.
#[test]
fn capacities_do_not_change_a_single_bit() {
    use stprim_core::dictionary::Dictionary as Fixed;
    use stprim_core::stream::StreamEncoder;
    let base = stprim_tests::seed_base(70);
    for seed in base..base + 3 {
        let s = generate(&SynthSpec {
            channels: 8,
            lengths: vec![64; 4],
            frames: 700,
            noise: 0.05,
            seed,
            ..Default::default()
        });
        let blob = s.dictionary.to_blob().unwrap();
        let mut small = Box::new(Fixed::<8, 4, 64, 0>::new());
        small.load(&blob).unwrap();
        let host = fixed_dictionary(&s.dictionary).unwrap();
        let mut config = StreamConfig::for_dictionary(&*small, 128);
        // The device's working set (its capacities), for the host too.
        (config.free_limit, config.held_limit) = (32, 16);
        let mut device = Box::new(StreamEncoder::<8, 4, 64, 128>::new(&*small, config).unwrap());
        let mut wide = stprim::infer::stream::new_encoder(&host, config).unwrap();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (t, y) in s.frames.chunks_exact(8).enumerate() {
            let y: Vec<f32> = y.iter().map(|&v| v as f32).collect();
            // Skip a few frames (missing data) and send a bad one.
            if t % 97 == 5 {
                continue;
            }
            let ra = device.push(&*small, t as i64, &y, |f| a.push(f)).unwrap();
            let rb = wide.push(&*host, t as i64, &y, |f| b.push(f)).unwrap();
            assert_eq!(
                ra.residual_norm.to_bits(),
                rb.residual_norm.to_bits(),
                "seed {seed} frame {t}"
            );
        }
        device.flush(&*small, |f| a.push(f));
        wide.flush(&*host, |f| b.push(f));
        // The same limits, so the same stops at them too.
        assert_eq!(device.counters(), wide.counters(), "seed {seed}");
        assert!(a.len() > 20);
        assert_eq!(a.len(), b.len(), "seed {seed}");
        assert_eq!(a, b, "seed {seed}");
    }
}

/// The firmware's reference configuration (D = 8, P = 4, Q = 64, a window
/// of N = 128 frames, latency 64) on `stprim synth --channels 8 --lengths
/// 64,64,64,64 --frames 2000` sequences: within 1 % of the batch optimum,
/// and every true occurrence an event (onset within ±3 frames, the same
/// primitive) with F1 ≥ 0.95; no event at the sequence's edges.
#[test]
fn reference_configuration_is_within_one_percent_and_finds_the_occurrences() {
    let base = stprim_tests::seed_base(1);
    let (mut tp, mut fp, mut fneg) = (0, 0, 0);
    for seed in base..base + 3 {
        let spec = SynthSpec::reference(seed);
        let options = StreamOptions {
            window: Some(128),
            ..Default::default()
        };
        let (streamed, batch, run, ..) = streamed_and_batch(&spec, &options);
        let ratio = streamed / batch;
        let truth: Vec<(usize, isize)> = generate(&spec)
            .truth
            .iter()
            .map(|t| (t.primitive, t.onset))
            .collect();
        let found: Vec<(usize, isize)> = run
            .events
            .iter()
            .map(|e| (e.primitive, e.onset().round() as isize))
            .collect();
        let (m, e, missed) = stprim::synth::match_onsets(&truth, &found, 3);
        println!(
            "seed {seed}: ratio {ratio:.5}; events {m} matched, {e} extra, {missed} missed; {:?}",
            run.counters
        );
        assert!(ratio <= 1.01, "seed {seed}: ratio {ratio}");
        // Near the edges a partly seen support is easy to fit by chance:
        // every event there must be a true occurrence.
        for &(p, onset) in &found {
            if (32..2000 - 64).contains(&onset) {
                continue;
            }
            assert!(
                truth
                    .iter()
                    .any(|&(tp, to)| tp == p && (to - onset).abs() <= 3),
                "seed {seed}: a false event at the edge, primitive {p} onset {onset}"
            );
        }
        tp += m;
        fp += e;
        fneg += missed;
    }
    let f1 = stprim::synth::f1((tp, fp, fneg));
    println!("events against the truth: F1 {f1:.3}");
    assert!(f1 >= 0.95, "F1 {f1}");
}

/// Huge (up to the value limit), tiny (subnormal) and alternating-sign
/// frames, with a dictionary of ordinary weights and one of huge weights:
/// every final activation is finite and in the box, every frame's coverage
/// within δ, and what is over the limit is refused and counted.
#[test]
fn extreme_frames_give_finite_feasible_activations_and_the_limit_follows_the_dictionary() {
    let s = generate(&spec(11));
    for weight_scale in [1.0f64, 1e9] {
        let mut dict = s.dictionary.clone();
        dict.weights.iter_mut().for_each(|w| *w *= weight_scale);
        let fixed = fixed_dictionary(&dict).unwrap();
        let config = StreamConfig::for_dictionary(&*fixed, 120);
        let mut enc = stprim::infer::stream::new_encoder(&fixed, config).unwrap();
        let limit = enc.value_limit();
        let largest = dict.weights.iter().fold(0.0f64, |m, w| m.max(w.abs())) as f32;
        assert_eq!(
            limit,
            stprim_core::stream::value_limit(
                largest,
                3 * dict.lengths.iter().max().unwrap(),
                3 * stprim::infer::stream::MAX_WINDOW,
                config.delta
            )
        );
        assert!(
            limit > 0.0 && limit <= stprim_core::stream::MAX_VALUE,
            "{limit}"
        );
        let mut finals = Vec::new();
        let mut rejected = 0;
        for t in 0..600i64 {
            let sign = if t % 2 == 0 { 1.0 } else { -1.0 };
            let frame: [f32; 3] = match (t / 50) % 4 {
                0 => [sign * limit, -sign * limit, sign * limit * 0.5],
                1 => [f32::from_bits(1), -f32::from_bits(7), 1e-38],
                2 => [sign * limit * 2.0, 0.0, 0.0],
                _ => [sign, -sign, 0.5 * sign],
            };
            match enc.push(&fixed, t, &frame, |o| finals.push(o)) {
                Ok(_) => {}
                Err(StreamError::NonFinite { channel: 0 }) => rejected += 1,
                Err(e) => panic!("frame {t}: {e}"),
            }
        }
        enc.flush(&fixed, |o| finals.push(o));
        assert_eq!(rejected, 150, "the frames over the limit");
        assert_eq!(enc.counters().rejected, 150);
        let mut coverage = std::collections::BTreeMap::<i64, f32>::new();
        for o in &finals {
            if let stprim_core::stream::Output::Activation(a) = o {
                assert!(
                    a.strength.is_finite() && (0.0..=1.0).contains(&a.strength),
                    "{a:?}"
                );
                for t in a.onset..a.onset + dict.lengths[a.primitive] as i64 {
                    *coverage.entry(t).or_default() += a.strength;
                }
            }
        }
        for (t, v) in coverage {
            assert!(v <= config.delta * (1.0 + 1e-4), "frame {t}: {v}");
        }
    }
}

#[test]
fn the_value_limit_follows_the_dictionary_and_absurd_weights_are_refused() {
    use stprim_core::stream::{value_limit, MAX_VALUE};
    // Ordinary weights: the fixed cap.
    assert_eq!(value_limit(2.0, 512, 1024, 1.3), MAX_VALUE);
    // Weights near f32's range: the window's squared residuals bound it,
    // sqrt(f32::MAX / (4 · window)), less the reconstruction δ · w.
    let w = 1.275e17f32;
    let expected = (f32::MAX / (4.0 * 3072.0)).sqrt() - 1.3 * w;
    let got = value_limit(w, 180, 3072, 1.3);
    assert!(got > 0.0 && got < MAX_VALUE, "{got}");
    assert!(
        (got - expected).abs() <= 1e-3 * expected,
        "{got} vs {expected}"
    );
    // Beyond: no value is safe, and the encoder refuses the dictionary.
    assert_eq!(value_limit(1e18, 180, 3072, 1.3), 0.0);
    let s = generate(&spec(11));
    let mut dict = s.dictionary.clone();
    dict.weights.iter_mut().for_each(|w| *w *= 1e19);
    let fixed = fixed_dictionary(&dict).unwrap();
    let config = StreamConfig::for_dictionary(&*fixed, 120);
    assert_eq!(
        stprim::infer::stream::boxed_encoder(&fixed, config).err(),
        Some(StreamError::WeightsTooLarge)
    );
}

/// Pricing and the free set's stationarity judge a gradient by the same
/// curvature, that of the observed frames: when they did not (frames
/// missing in a support), pricing freed activations the free set at once
/// found optimal, and the end-of-stream solve entered and bounded the same
/// few until its iteration cap (found by fuzzing: the example CSV's bytes
/// read as frames for the built-in dictionary, a third of them missing).
#[test]
fn with_frames_missing_the_end_of_stream_solve_reaches_the_optimum_without_cycling() {
    use stprim_core::dictionary::Dictionary;
    use stprim_core::stream::{StreamEncoder, FLUSH_ITERATIONS};
    let mut dict = Box::new(Dictionary::<8, 4, 64, 0>::new());
    dict.load(stprim_tests::fuzz::builtin_blob()).unwrap();
    let bytes = std::fs::read(stprim_tests::repo("data/example/frames.csv")).unwrap();
    let (mut rng, base) = (0u64, stprim_tests::seed_base(0));
    for variant in 0..3u64 {
        let config = StreamConfig::for_dictionary(&*dict, 128);
        let mut enc = Box::new(StreamEncoder::<8, 4, 64, 128>::new(&*dict, config).unwrap());
        let mut index = 0i64;
        for (k, chunk) in bytes.chunks(33).enumerate() {
            // The fuzz input's own index steps first; then random gaps.
            let step = if variant == 0 {
                i64::from(chunk[0] as i8 % 4).max(1)
            } else {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(base + variant);
                1 + (rng >> 62) as i64
            };
            index += step;
            let mut frame = [0.0f32; 8];
            for (v, b) in frame.iter_mut().zip(chunk[1..].chunks_exact(4)) {
                let x = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                *v = if x.is_finite() && x.abs() < 1e3 {
                    x
                } else {
                    (k % 7) as f32 * 1e-3
                };
            }
            enc.push(&*dict, index, &frame, |_| {}).unwrap();
        }
        let before = enc.counters();
        assert!(before.missing > 50, "{before:?}");
        enc.flush(&*dict, |_| {});
        let after = enc.counters();
        assert_eq!(
            after.optimal,
            before.optimal + 1,
            "variant {variant}: {after:?}"
        );
        let used = after.iterations - before.iterations;
        assert!(
            used < FLUSH_ITERATIONS as u64 / 20,
            "variant {variant}: the end-of-stream solve took {used} iterations"
        );
    }
}

/// The reference figures docs/DESIGN.md states, through the commands it
/// names (`stprim synth`, then `stprim stream --window 128`), seeds 1-5:
/// each ratio to its 4 decimals (the stream is deterministic), each event
/// count exactly.
#[test]
fn the_reference_figures_docs_design_states_hold() {
    let ratios = stprim_tests::design_row("the firmware's reference configuration");
    let counts = stprim_tests::design_row("the same, events against the true onsets");
    let (ratios, counts) = (
        stprim_tests::cell_numbers(&ratios[1]),
        stprim_tests::cell_numbers(&counts[1]),
    );
    assert_eq!(
        (ratios.len(), counts.len()),
        (5, 5),
        "{ratios:?} {counts:?}"
    );
    for seed in 1..=5usize {
        let dir = stprim_tests::temp_dir(&format!("reference-figures-{seed}"));
        let d = dir.to_str().unwrap();
        let (code, out, err) = stprim_tests::run_cli(&[
            "synth",
            "--channels",
            "8",
            "--lengths",
            "64,64,64,64",
            "--frames",
            "2000",
            "--seed",
            &seed.to_string(),
            "--out-dir",
            d,
        ]);
        assert_eq!(code, 0, "{out}{err}");
        let (code, out, err) = stprim_tests::run_cli(&[
            "stream",
            "--dict",
            &format!("{d}/dict.json"),
            "--input",
            &format!("{d}/frames.csv"),
            "--window",
            "128",
            "--json",
        ]);
        assert_eq!(code, 0, "{out}{err}");
        let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        let summary = &summary["summary"];
        let ratio = summary["ratio"].as_f64().unwrap();
        assert!(
            (ratio - ratios[seed - 1]).abs() <= 1e-4,
            "seed {seed}: ratio {ratio:.5}, docs/DESIGN.md states {}",
            ratios[seed - 1]
        );
        assert_eq!(
            summary["events"].as_u64().unwrap(),
            counts[seed - 1] as u64,
            "seed {seed}: events, against docs/DESIGN.md"
        );
    }
}

/// `stream --certify` reports the largest gap its frames certified (text
/// and `--json`); without `--certify` there is none.
#[test]
fn certified_stream_reports_its_largest_gap() {
    let dir = stprim_tests::temp_dir("certified-gap");
    let d = dir.to_str().unwrap();
    let seed = stprim_tests::seed_base(31).to_string();
    let (code, out, err) = stprim_tests::run_cli(&[
        "synth",
        "--channels",
        "3",
        "--lengths",
        "12,20",
        "--frames",
        "300",
        "--seed",
        &seed,
        "--out-dir",
        d,
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let (dict, frames) = (format!("{d}/dict.json"), format!("{d}/frames.csv"));
    let summary = |extra: &[&str]| {
        let mut args = vec![
            "stream", "--dict", &dict, "--input", &frames, "--window", "48",
        ];
        args.extend_from_slice(extra);
        let (code, out, err) = stprim_tests::run_cli(&args);
        assert_eq!(code, 0, "{out}{err}");
        out
    };
    let json: serde_json::Value = serde_json::from_str(
        summary(&["--certify", "--iterations", "200", "--json"])
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    let gap = &json["summary"]["certified_gap"];
    let (largest, frame) = (
        gap["largest"].as_f64().unwrap(),
        gap["frame"].as_i64().unwrap(),
    );
    let objective = json["summary"]["objective"].as_f64().unwrap();
    assert!(
        largest.is_finite() && largest >= 0.0 && largest < 1e-3 * objective,
        "{gap} against the stream's objective {objective}"
    );
    assert!((0..300).contains(&frame), "{gap}");
    let text = summary(&["--certify", "--iterations", "200"]);
    assert!(text.contains(&format!("at frame {frame})")), "{text}");
    let plain: serde_json::Value =
        serde_json::from_str(summary(&["--json"]).lines().last().unwrap()).unwrap();
    assert!(plain["summary"]["certified_gap"].is_null(), "{plain}");
    let _ = std::fs::remove_dir_all(&dir);
}
