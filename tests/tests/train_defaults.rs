//! What `stprim train` does on its defaults with data it has not seen:
//! `--length auto` finds a repeated motif's period and never picks a
//! length the data cannot hold twice; explicit lengths longer than the data
//! are refused; `--max-iters` bounds the whole training and the summary says
//! whether it converged.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use stprim::learn::lengths::auto_lengths;
use stprim::synth::{f1, match_nearest};
use stprim_tests::{run_cli, seed_base, temp_dir};

/// A random smooth motif of `length` frames and `channels` channels: three
/// sines of whole cycles (so that tiling it is smooth), random phases and
/// amplitudes.
fn motif(rng: &mut ChaCha8Rng, length: usize, channels: usize) -> Vec<f64> {
    let mut m = vec![0.0; length * channels];
    for c in 0..channels {
        // The fundamental, so that `length` is the period, and two
        // harmonics that may carry more of the energy.
        for k in 0..3 {
            let cycles = if k == 0 {
                1.0
            } else {
                rng.random_range(1..=3) as f64
            };
            let phase = rng.random_range(0.0..std::f64::consts::TAU);
            let amplitude = rng.random_range(0.5..1.5);
            for t in 0..length {
                let x = std::f64::consts::TAU * cycles * t as f64 / length as f64;
                m[t * channels + c] += amplitude * (x + phase).sin();
            }
        }
        // Unit RMS: sines of one frequency can all but cancel (seed 32: a
        // motif 0.09 in amplitude, under its noise).
        let rms = ((0..length)
            .map(|t| m[t * channels + c].powi(2))
            .sum::<f64>()
            / length as f64)
            .sqrt();
        for t in 0..length {
            m[t * channels + c] /= rms;
        }
    }
    m
}

fn noisy(rng: &mut ChaCha8Rng, frames: &mut [f64], std: f64) {
    for v in frames {
        // Sum of uniforms: near Gaussian, plenty for a test.
        let u: f64 = (0..4).map(|_| rng.random_range(-0.5..0.5)).sum();
        *v += std * u * 3f64.sqrt();
    }
}

#[test]
fn auto_finds_the_period_of_periodic_motion() {
    let base = seed_base(4100);
    for k in 0..6u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(base + k);
        let period = [30, 47, 64, 90, 23, 71][k as usize];
        let channels = 1 + (k as usize % 4);
        let repeats = 6 + (k as usize % 5);
        let one = motif(&mut rng, period, channels);
        let mut frames: Vec<f64> = one
            .iter()
            .copied()
            .cycle()
            .take(one.len() * repeats)
            .collect();
        noisy(&mut rng, &mut frames, 0.1);
        let auto = auto_lengths(std::slice::from_ref(&frames), channels, 2);
        println!("{}", auto.explain());
        assert!(
            auto.period.abs_diff(period) <= 1,
            "seed {}: period {period}, auto chose {}",
            base + k,
            auto.period
        );
        assert_eq!(
            auto.lengths,
            vec![auto.period, auto.period + auto.period / 2]
        );
    }
}

#[test]
fn auto_never_picks_more_than_half_the_shortest_sequence() {
    let mut rng = ChaCha8Rng::seed_from_u64(seed_base(4200));
    let one = motif(&mut rng, 60, 2);
    let long: Vec<f64> = one.iter().copied().cycle().take(one.len() * 5).collect();
    // The second sequence is 90 frames: nothing longer than 45 fits twice.
    let short: Vec<f64> = long[..90 * 2].to_vec();
    let auto = auto_lengths(&[long, short], 2, 3);
    println!("{}", auto.explain());
    assert_eq!(auto.longest, 45);
    assert!(auto.period <= 45, "{}", auto.period);
    assert!(auto.lengths.iter().all(|&q| q <= 45), "{:?}", auto.lengths);
}

/// How a recording of a motif with gaps is made: `repeats` occurrences,
/// each after a gap of `gaps` frames (a range), a tail of `tail`, noise
/// of standard deviation `noise`.
struct Gapped {
    repeats: usize,
    gaps: std::ops::Range<usize>,
    tail: std::ops::Range<usize>,
    noise: f64,
}

/// Eight repeats after gaps of 5-30 frames, noise 0.05.
const QUIET: Gapped = Gapped {
    repeats: 8,
    gaps: 5..30,
    tail: 20..21,
    noise: 0.05,
};

/// What a newcomer brings: ten repeats after gaps of 5-40 frames, noise 0.1.
const NEWCOMER: Gapped = Gapped {
    repeats: 10,
    gaps: 5..40,
    tail: 5..30,
    noise: 0.1,
};

/// A recording of a `length`-frame motif at random onsets with gaps, as CSV
/// with the header `x,y,z`, and the onsets.
fn gapped_recording(seed: u64, length: usize, how: &Gapped) -> (String, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let one = motif(&mut rng, length, 3);
    let mut frames = Vec::new();
    let mut onsets = Vec::new();
    for _ in 0..how.repeats {
        let gap = rng.random_range(how.gaps.clone());
        frames.extend(std::iter::repeat_n(0.0, gap * 3));
        onsets.push(frames.len() / 3);
        frames.extend_from_slice(&one);
    }
    frames.extend(std::iter::repeat_n(
        0.0,
        rng.random_range(how.tail.clone()) * 3,
    ));
    noisy(&mut rng, &mut frames, how.noise);
    let mut csv = String::from("x,y,z\n");
    for f in frames.chunks_exact(3) {
        csv += &format!("{:.5},{:.5},{:.5}\n", f[0], f[1], f[2]);
    }
    (csv, onsets)
}

#[test]
fn the_summary_says_whether_training_converged_and_max_iters_bounds_it() {
    let dir = temp_dir("train-defaults");
    let (csv, _) = gapped_recording(seed_base(4300), 40, &QUIET);
    let input = dir.join("motif.csv");
    std::fs::write(&input, csv).unwrap();
    let out = dir.join("d.json");
    let (code, stdout, err) = run_cli(&[
        "train",
        "--input",
        input.to_str().unwrap(),
        "--max-iters",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("--length auto: T = "), "{err}");
    assert!(
        err.contains("warning: training stopped at --max-iters 2"),
        "{err}"
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["converged"], false);
    assert_eq!(summary["alternations"], 2, "selection's trials count too");
    assert!(summary["iterations"].as_u64().unwrap() <= 2);
    // The CSV header's names are the dictionary's channels'.
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(written["channel_names"], serde_json::json!(["x", "y", "z"]));

    // The bundled example at its true lengths: alternation and selection
    // settle well within the default cap.
    let example = stprim_tests::repo("data/example/frames.csv");
    let (code, stdout, err) = run_cli(&[
        "train",
        "--input",
        example.to_str().unwrap(),
        "--length",
        "40,60",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("warning: training stopped"), "{err}");
    assert!(!err.contains("--length auto"), "explicit lengths: {err}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["converged"], true, "{summary}");
    let iterations = summary["iterations"].as_u64().unwrap();
    let alternations = summary["alternations"].as_u64().unwrap();
    assert!(iterations < 200 && alternations <= 200, "{summary}");
    assert!(alternations >= iterations, "{summary}");
    assert_eq!(summary["stop"], "converged");
}

#[test]
fn lengths_longer_than_the_data_are_refused() {
    let dir = temp_dir("train-too-long");
    let (csv, _) = gapped_recording(seed_base(4400), 30, &QUIET);
    let input = dir.join("motif.csv");
    std::fs::write(&input, &csv).unwrap();
    let frames = csv.lines().count() - 1;
    let too_long = (frames + 1).to_string();
    let (code, _, err) = run_cli(&[
        "train",
        "--input",
        input.to_str().unwrap(),
        "--length",
        &too_long,
        "--out",
        dir.join("d.json").to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert!(
        err.contains(&format!(
            "--length {too_long}: longer than the longest training sequence ({frames} frames, {})",
            input.display()
        )),
        "{err}"
    );
}

/// A warm-up as long as the iteration cap would end training at a smaller
/// η than asked: refused before anything is trained.
#[test]
fn a_warm_up_as_long_as_the_cap_is_refused() {
    let dir = temp_dir("train-warmup");
    let (csv, _) = gapped_recording(seed_base(4450), 30, &QUIET);
    let input = dir.join("motif.csv");
    std::fs::write(&input, &csv).unwrap();
    let out = dir.join("d.json");
    let (code, _, err) = run_cli(&[
        "train",
        "--input",
        input.to_str().unwrap(),
        "--warmup",
        "20",
        "--max-iters",
        "20",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("--warmup 20: must be below --max-iters (20)"),
        "{err}"
    );
    assert!(!out.exists());
}

/// The README's "Your own data" steps as written, with the default
/// options, on a recording a newcomer brings: a 50-frame motif ten times
/// with random gaps of 5-40 frames and noise, three channels under a
/// header row. One primitive within 15 % of the motif's length comes out,
/// in under 30 s, and its occurrences are the motif's (F1 ≥ 0.9 within 3
/// frames of the true onsets).
#[test]
fn the_readme_own_data_steps_find_a_repeated_motif() {
    let base = seed_base(4500);
    for k in 0..3 {
        let seed = base + k;
        let dir = temp_dir("own-data");
        let (csv, onsets) = gapped_recording(seed, 50, &NEWCOMER);
        let recording = dir.join("recording.csv");
        std::fs::write(&recording, &csv).unwrap();
        let primitives = dir.join("primitives.json");
        let started = std::time::Instant::now();
        let (code, _, err) = run_cli(&[
            "train",
            "--input",
            recording.to_str().unwrap(),
            "--out",
            primitives.to_str().unwrap(),
            "--report",
            dir.join("report").to_str().unwrap(),
        ]);
        let seconds = started.elapsed().as_secs_f64();
        assert_eq!(code, 0, "seed {seed}: {err}");
        let dict: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&primitives).unwrap()).unwrap();
        let lengths: Vec<usize> = dict["primitives"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["weights"].as_array().unwrap().len())
            .collect();
        assert_eq!(lengths.len(), 1, "seed {seed}: lengths {lengths:?}\n{err}");
        assert!(
            lengths[0].abs_diff(50) as f64 <= 0.15 * 50.0,
            "seed {seed}: length {}\n{err}",
            lengths[0]
        );
        // A wall-clock bound, not a benchmark: the "under 30 s" on
        // this 2-core machine, with other tests beside it.
        assert!(seconds < 30.0, "seed {seed}: {seconds:.1} s");
        let occurrences = dir.join("occurrences.csv");
        let (code, _, err) = run_cli(&[
            "encode",
            "--dict",
            primitives.to_str().unwrap(),
            "--input",
            recording.to_str().unwrap(),
            "--occurrences",
            occurrences.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "seed {seed}: {err}");
        let found: Vec<f64> = std::fs::read_to_string(&occurrences)
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
            .collect();
        let f1 = f1(match_nearest(&onsets, &found, |&t, &f| {
            let d = (t as f64 - f).abs();
            (d <= 3.0).then_some(d)
        }));
        println!("seed {seed}: length {} in {seconds:.1} s, occurrences {found:?} against {onsets:?}: F1 {f1:.3}", lengths[0]);
        assert!(
            f1 >= 0.9,
            "seed {seed}: F1 {f1}: {found:?} against {onsets:?}"
        );
    }
}
