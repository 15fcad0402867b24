//! The streaming encoder on held-out CMU walking (subject 35), raw
//! 59-channel frames projected on the fly, against the batch optimum: with
//! one gait cycle cut from the training trial 35_01 as the dictionary, and
//! with the dictionary `stprim demo` trains on it, on each of the 12
//! held-out walks 35_02-35_13 and on all of them one after another.

use std::sync::OnceLock;
use stprim::infer::stream::{evaluate_activations, stream_frames, StreamOptions};
use stprim::io::mocap::{read_amc, read_asf};
use stprim::Dictionary;
use stprim_tests::{repo, run_cli, temp_dir, Instance};

/// Period of a signal: the lag of the autocorrelation peak in `lo..hi`.
fn period(x: &[f64], lo: usize, hi: usize) -> usize {
    let n = x.len();
    (lo..hi.min(n / 2))
        .max_by(|&a, &b| {
            let c = |lag: usize| {
                (0..n - lag).map(|t| x[t] * x[t + lag]).sum::<f64>() / (n - lag) as f64
            };
            c(a).total_cmp(&c(b))
        })
        .unwrap_or(lo)
}

/// The raw 59-channel frames of a trial and their projection.
fn trial(dict: &Dictionary, name: &str) -> (Vec<f64>, Vec<f64>) {
    let sk = read_asf(&repo("data/cmu/35.asf")).unwrap();
    let path = repo(&format!("data/cmu/{name}.amc"));
    let path = if path.exists() {
        path
    } else {
        repo(&format!("data/cmu/held-out/{name}.amc"))
    };
    let raw = read_amc(&path, &sk)
        .unwrap()
        .without_root_translation()
        .values;
    let v = dict.preprocessing.as_ref().unwrap().project(&raw, 2);
    (raw, v)
}

/// Streams a trial's raw frames; the ratio of the streamed objective to the
/// batch optimum.
fn streamed_ratio(dict: &Dictionary, name: &str, options: &StreamOptions) -> f64 {
    let (raw, v) = trial(dict, name);
    streamed_ratio_of(dict, name, &raw, &v, options)
}

/// [`streamed_ratio`] of given raw frames and their projection `v`.
fn streamed_ratio_of(
    dict: &Dictionary,
    name: &str,
    raw: &[f64],
    v: &[f64],
    options: &StreamOptions,
) -> f64 {
    streamed_run(dict, name, raw, v, options).0
}

/// The ratio and the events of streaming given raw frames (projection `v`).
fn streamed_run(
    dict: &Dictionary,
    name: &str,
    raw: &[f64],
    v: &[f64],
    options: &StreamOptions,
) -> (f64, Vec<stprim_core::stream::Event>) {
    let delta = dict.delta.unwrap();
    let run = stream_frames(dict, raw, 59, None, options, |_| {}).unwrap();
    let l = v.len() / 2;
    assert!(run.counters.rejected == 0 && run.reports.len() == l);
    // Activations made final while the stream went on, not at its end.
    let early: usize = run.reports.iter().map(|r| r.finals).sum();
    let (streamed, violation) = evaluate_activations(dict, v, None, &run.finals, delta);
    assert!(violation <= 1e-5, "{name}: infeasible by {violation}");
    let batch = stprim::infer::encode::encode(dict, v, None, delta)
        .unwrap()
        .certificate
        .objective;
    let ratio = streamed / batch;
    println!(
        "{name}: {l} frames, streamed {streamed:.4e} batch {batch:.4e} ratio {ratio:.4}; \
         {early} activations final before the end; frames {} optimal, {} unfinished, {} full; largest free set {}, {} events",
        run.counters.optimal, run.counters.unfinished, run.counters.full,
        run.counters.solver.largest_free, run.events.len()
    );
    (ratio, run.events)
}

/// One gait cycle of 35_01 in its 2-D PCA space, δ = 1.3.
fn one_cycle() -> Dictionary {
    let sk = read_asf(&repo("data/cmu/35.asf")).unwrap();
    let train = read_amc(&repo("data/cmu/35_01.amc"), &sk)
        .unwrap()
        .without_root_translation();
    let pre = stprim::learn::pca::fit(&train.values, 59, 2);
    let y = pre.project(&train.values, 2);
    let pc1: Vec<f64> = y.chunks_exact(2).map(|f| f[0]).collect();
    let q = period(&pc1, 60, 200);
    let cycle: Vec<Vec<f64>> = y.chunks_exact(2).take(q).map(<[f64]>::to_vec).collect();
    let mut dict = Dictionary::from_frames(2, &[cycle]);
    dict.preprocessing = Some(pre);
    dict.delta = Some(1.3);
    dict
}

/// The dictionary `stprim demo` trains (35_01, one primitive of 134
/// frames), trained once for the tests here.
fn demo_dictionary() -> &'static Dictionary {
    static DICT: OnceLock<Dictionary> = OnceLock::new();
    DICT.get_or_init(|| {
        let dir = temp_dir("stream-cmu-demo");
        let (code, out, err) = run_cli(&["demo", "--out-dir", dir.to_str().unwrap()]);
        assert_eq!(code, 0, "{out}{err}");
        Dictionary::load(&dir.join("walk.json")).unwrap()
    })
}

/// Frames of 35_02 the Clarabel comparisons take.
const FRAMES: usize = 240;

/// The first [`FRAMES`] raw frames of 35_02 and the instance of their
/// projection through `dict` (one primitive, 2-D PCA).
fn first_frames_of_35_02(dict: &Dictionary) -> (Vec<f64>, Instance) {
    let q = dict.lengths[0];
    let (mut raw, mut v) = trial(dict, "35_02");
    raw.truncate(FRAMES * 59);
    v.truncate(FRAMES * 2);
    let inst = Instance {
        channels: 2,
        lengths: dict.lengths.clone(),
        weights: dict.weights.clone(),
        stride: q * 2,
        frames: v,
        mask: None,
        delta: dict.delta.unwrap(),
    };
    (raw, inst)
}

/// The held-out walks of subject 35.
fn held_out_walks() -> Vec<String> {
    (2..=13).map(|k| format!("35_{k:02}")).collect()
}

#[test]
fn held_out_walking_streams_within_one_percent_with_one_cycle() {
    let dict = one_cycle();
    for name in ["35_02", "35_03", "35_04"] {
        let ratio = streamed_ratio(&dict, name, &StreamOptions::default());
        assert!(ratio <= 1.01, "{name}: ratio {ratio}");
    }
}

/// With the trained dictionary the batch optimum smears each cycle over
/// hundreds of small activations, and where it puts them depends on frames
/// far ahead: at a latency of one cycle (134 frames) the exact receding
/// horizon is 2.2 times the batch optimum on 35_02's first 240 frames
/// (`certified_stream_on_walking_is_the_exact_receding_horizon` below), and
/// at 378 (a 512-frame window) it was measured up to 4 % above it on
/// 35_02-04. The default window
/// for this dictionary is 1024 frames (latency 890, 7.4 s at 120 Hz): each
/// walk stays live to its end, where the window solver runs to the optimum;
/// streamed one after another (4998 frames) the activations do become final
/// along the way, and the stream stays within 1 %.
#[test]
fn held_out_walks_stream_within_one_percent_with_the_demo_dictionary() {
    let dict = demo_dictionary();
    let defaults = StreamOptions::default();
    let (mut raw, mut v) = (Vec::new(), Vec::new());
    let (mut lowest, mut highest) = (f64::MAX, 0.0f64);
    let q = dict.lengths[0] as f64;
    let (mut events, mut spacings) = (0, Vec::new());
    for name in held_out_walks() {
        let (r, x) = trial(dict, &name);
        let (ratio, found) = streamed_run(dict, &name, &r, &x, &defaults);
        assert!(ratio <= 1.01, "{name}: ratio {ratio}");
        // One event a gait cycle: consecutive ones a cycle apart (within
        // 15 % of the primitive's length), and no room for a whole cycle
        // before the first or after the last.
        let onsets: Vec<f64> = found.iter().map(|e| e.onset()).collect();
        let frames = (x.len() / 2) as f64;
        assert!(!onsets.is_empty(), "{name}: no event");
        for pair in onsets.windows(2) {
            let spacing = pair[1] - pair[0];
            assert!(
                (0.85 * q..=1.15 * q).contains(&spacing),
                "{name}: events at {onsets:?}, {spacing} apart (the primitive is {q} frames)"
            );
            spacings.push(spacing.round());
        }
        assert!(
            onsets[0] < 0.85 * q && frames - (onsets[onsets.len() - 1] + q) < 0.85 * q,
            "{name}: a whole cycle without an event ({} frames, events at {onsets:?})",
            frames
        );
        events += onsets.len();
        (lowest, highest) = (lowest.min(ratio), highest.max(ratio));
        raw.extend(r);
        v.extend(x);
    }
    // The range docs/DESIGN.md states, to its 4 decimals.
    let row = stprim_tests::design_row("held-out CMU walks 35_02-35_13 with the dictionary");
    let stated = stprim_tests::cell_numbers(&row[1]);
    assert!(
        (lowest - stated[0]).abs() <= 1e-4 && (highest - stated[1]).abs() <= 1e-4,
        "ratios {lowest:.5}-{highest:.5}, docs/DESIGN.md states {}-{}",
        stated[0],
        stated[1]
    );
    // The events docs/DESIGN.md states: how many, and the spacings' range.
    let row = stprim_tests::design_row("the same, events (`--threshold 0.5`");
    let stated = stprim_tests::cell_numbers(&row[1]);
    let narrowest = spacings.iter().copied().fold(f64::MAX, f64::min);
    let widest = spacings.iter().copied().fold(0.0, f64::max);
    assert_eq!(
        (events as f64, narrowest, widest),
        (stated[0], stated[2], stated[3]),
        "docs/DESIGN.md states {:?}",
        row[1]
    );
    let ratio = streamed_ratio_of(dict, "35_02-35_13", &raw, &v, &defaults);
    assert!(
        ratio <= 1.01,
        "the 12 walks one after another: ratio {ratio}"
    );
}

/// On real walking the certified stream is the exact receding horizon:
/// the first `FRAMES` frames of 35_02 through the demo dictionary at a
/// window of twice its primitive's length (latency 134), against every
/// frame's window solved by Clarabel with the frames after it unseen and
/// the final activations fixed (`stprim_tests::receding_horizon`), both
/// objectives evaluated here from the definition. The receding horizon is
/// above the batch optimum, and Clarabel's batch optimum is the product's.
#[test]
fn certified_stream_on_walking_is_the_exact_receding_horizon() {
    let dict = demo_dictionary();
    let q = dict.lengths[0];
    let (raw, inst) = first_frames_of_35_02(dict);
    let (raw, v) = (&raw[..], &inst.frames[..]);
    let delta = inst.delta;
    let options = StreamOptions {
        window: Some(2 * q),
        iterations: Some(500),
        certify: true,
        ..Default::default()
    };
    let run = stream_frames(dict, raw, 59, None, &options, |_| {}).unwrap();
    let streamed = inst.dense_objective(&inst.dense_finals(&run.finals));
    let receding = stprim_tests::receding_horizon(&inst, q);
    let batch = stprim_tests::oracle(&inst);
    let ours_batch = stprim::infer::encode::encode(dict, v, None, delta)
        .unwrap()
        .certificate
        .objective;
    println!(
        "35_02, {FRAMES} frames, latency {q}: streamed {streamed:.8e}, receding horizon \
         {:.8e} ({:?}), batch {:.8e} ({:?}), ours {ours_batch:.8e}; {:?}",
        receding.objective, receding.status, batch.objective, batch.status, run.counters
    );
    // Within the row's figure both ways, plus f32 rounding (about 1e-7 of
    // the data's energy). The shifts of one smooth primitive make each
    // window's optimum ill-conditioned, so the two paths of finals part by
    // more than the synthetic sequences' 1e-5 (Clarabel's windows end
    // `AlmostSolved` here).
    let row = stprim_tests::design_row("CMU 35_02's first 240 frames");
    let stated = stprim_tests::cell_numbers(&row[1]);
    let (within, horizon_over_batch) = (stated[1], stated[2]);
    let floor = 2e-7 * inst.energy();
    assert!(
        (streamed - receding.objective).abs() <= within * receding.objective + floor,
        "streamed {streamed} vs the exact receding horizon {}: docs/DESIGN.md states within {within}",
        receding.objective
    );
    let ratio = receding.objective / batch.objective;
    assert!(
        (ratio - horizon_over_batch).abs() <= 5e-3,
        "the receding horizon is {ratio:.4} times the batch optimum, docs/DESIGN.md states {horizon_over_batch}"
    );
    assert!(
        (ours_batch - batch.objective).abs() <= 1e-6 * batch.objective,
        "batch: ours {ours_batch}, Clarabel's {}",
        batch.objective
    );
}

#[test]
fn a_walk_sent_into_a_pty_at_120_hz_gives_the_file_run_events_within_50_ms() {
    let Some(pair) = stprim_tests::pty_pair() else {
        return;
    };
    let dict = demo_dictionary();
    let dir = temp_dir("stream-cmu-pty");
    let dict_path = dir.join("walk.json");
    std::fs::write(&dict_path, dict.to_json()).unwrap();
    let (raw, _) = trial(dict, "35_02");
    let lines: Vec<String> = raw
        .chunks_exact(59)
        .map(|f| {
            f.iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect();
    let file = dir.join("35_02.txt");
    std::fs::write(&file, lines.join("\n") + "\n").unwrap();
    // A window of two primitive lengths, so that events are final while
    // the walk goes on (at the default window nothing is before its end).
    let window = (2 * dict.lengths.iter().max().unwrap()).to_string();
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        dict_path.to_str().unwrap(),
        "--input",
        file.to_str().unwrap(),
        "--window",
        &window,
        "--no-batch",
    ]);
    assert_eq!(code, 0, "{err}");
    let expected = stprim_tests::event_lines(&out);
    assert!(!expected.is_empty(), "35_02 gives events: {out}");
    let sensor = {
        let end = pair.device_end.clone();
        std::thread::spawn(move || {
            use std::io::Write;
            std::thread::sleep(std::time::Duration::from_millis(300));
            let mut port = std::fs::OpenOptions::new().write(true).open(end).unwrap();
            let start = std::time::Instant::now();
            for (k, line) in lines.iter().enumerate() {
                let due = start + std::time::Duration::from_secs_f64(k as f64 / 120.0);
                std::thread::sleep(due.saturating_duration_since(std::time::Instant::now()));
                write!(port, "{line}\r\n").unwrap();
            }
            port.flush().unwrap();
        })
    };
    let seconds = (raw.len() as f64 / 59.0 / 120.0 + 2.0).to_string();
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        dict_path.to_str().unwrap(),
        "--port",
        &pair.host_end,
        "--duration",
        &seconds,
        "--window",
        &window,
        "--json",
    ]);
    sensor.join().unwrap();
    assert_eq!(code, 0, "{err}");
    let live: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let events: Vec<String> = live
        .iter()
        .filter(|v| v.get("event").is_some())
        .map(|v| serde_json::json!({"event": v["event"]}).to_string())
        .collect();
    assert_eq!(events, expected, "the file run's events");
    let summary = &live.last().unwrap()["summary"];
    assert_eq!(summary["frames"], raw.len() / 59, "{summary}");
    let median = summary["delay_ms_median"].as_f64().unwrap();
    assert!(median < 50.0, "{summary}");
}

/// Every frame of the certified stream on real walking at its window's
/// optimum: the first `FRAMES` frames of 35_02 through the demo dictionary
/// at a window of twice its primitive's length (latency 134); at each frame
/// the problem of SPEC §8 (the frames seen so far, the activations the
/// stream made final fixed at the values it emitted) solved by Clarabel
/// twice. With every coverage at most the bound the stream keeps, δ less
/// [`COVERAGE_MARGIN`](stprim_core::stream::COVERAGE_MARGIN), the stream's
/// objective with its live activations is within the DESIGN row's
/// tolerance of it both ways; with δ itself, it is above the optimum by at
/// most the gap the stream certified for that frame, and that gap is
/// within the row's share of the objective; each plus `f32` rounding.
/// Unlike a comparison of whole paths, this does not depend on which of
/// several optimal points an earlier window took: the window optima of a
/// smooth primitive's shifts are far from unique.
#[test]
fn each_frame_of_the_certified_stream_on_walking_is_at_its_window_optimum() {
    use stprim::infer::stream::{config_for, fixed_dictionary, new_encoder};
    use stprim_core::stream::{Output, COVERAGE_MARGIN};
    let dict = demo_dictionary();
    let q = dict.lengths[0];
    let (raw, inst) = first_frames_of_35_02(dict);
    let latency = q;
    let options = StreamOptions {
        window: Some(2 * q),
        iterations: Some(500),
        certify: true,
        ..Default::default()
    };
    let fixed = fixed_dictionary(dict).unwrap();
    let (config, _) = config_for(&fixed, &options).unwrap();
    let mut encoder = new_encoder(&fixed, config).unwrap();
    let acts = inst.activations();
    let index = |p: usize, s: i64| {
        acts.iter()
            .position(|&(k, o)| k == p && o as i64 == s)
            .expect("an activation of the instance")
    };
    let row = stprim_tests::design_row("CMU 35_02's first 240 frames, each frame");
    let stated = stprim_tests::cell_numbers(&row[1]);
    // Within `kept` of the optimum at the coverage the stream keeps; at δ,
    // at most the certified gap above it, a gap of at most `share` of the
    // window's objective and `energy_share` of the data's energy.
    let (kept, rounding, share, energy_share) = (stated[0], stated[2], stated[4], stated[5]);
    assert!(
        kept > 0.0
            && share > kept
            && share < 0.01
            && energy_share < 1e-5
            && rounding < 1e-6
            && (f64::from(COVERAGE_MARGIN) - stated[1]).abs() < 1e-12,
        "{row:?}"
    );
    let floor = rounding * inst.energy();
    let mut emitted = vec![0.0f64; acts.len()];
    let (mut worst_kept, mut worst_share, mut tightest, mut not_optimal) =
        (0.0f64, 0.0f64, f64::INFINITY, 0usize);
    for t in 0..FRAMES {
        let frame: Vec<f32> = raw[t * 59..(t + 1) * 59]
            .iter()
            .map(|&x| x as f32)
            .collect();
        let before = encoder.counters().optimal;
        let report = encoder
            .push_raw(&fixed, t as i64, &frame, |o| {
                if let Output::Activation(a) = o {
                    emitted[index(a.primitive, a.onset)] = f64::from(a.strength);
                }
            })
            .expect("a valid frame");
        not_optimal += usize::from(encoder.counters().optimal == before);
        let gap = f64::from(report.gap.expect("a certified stream reports its gap"));
        let oldest = t as i64 - latency as i64;
        let stprim_tests::StreamedWindow { lo, hi, ours, .. } =
            stprim_tests::streamed_window(&acts, oldest, t as i64, &emitted, |p, o| {
                f64::from(encoder.live(p, o).expect("live").strength)
            });
        let mut window = inst.clone();
        window.mask = Some((0..FRAMES).map(|u| u <= t).collect());
        let value = window.dense_objective(&ours);
        let oracle = stprim_tests::oracle_within(&window, &lo, &hi);
        let mut narrower = window.clone();
        narrower.delta *= 1.0 - f64::from(COVERAGE_MARGIN);
        let own = stprim_tests::oracle_within(&narrower, &lo, &hi);
        worst_kept = worst_kept.max((value - own.objective).abs() / floor);
        worst_share =
            worst_share.max(gap / (share * oracle.objective + energy_share * inst.energy()));
        tightest = tightest.min(gap + floor - (value - oracle.objective));
        assert!(
            (value - own.objective).abs() <= kept * own.objective + floor,
            "frame {t}: the stream's window objective {value} vs Clarabel's {} ({:?}) at the coverage it keeps: docs/DESIGN.md states within {kept}",
            own.objective,
            own.status
        );
        assert!(
            value - oracle.objective <= gap + floor
                && gap <= share * oracle.objective + energy_share * inst.energy(),
            "frame {t}: the stream's window objective {value} vs Clarabel's {} ({:?}) at δ, its certified gap {gap}: docs/DESIGN.md states the gap bounds it and is at most {share} of it plus {energy_share} of the data's energy",
            oracle.objective,
            oracle.status
        );
    }
    println!(
        "35_02, {FRAMES} frames, latency {latency}: at the kept coverage Clarabel's optimum at most {worst_kept:.2e} rounding terms away; at δ the certified gap at most {worst_share:.2} of its stated bound, and above the excess by at least {tightest:.2e} with rounding; {not_optimal} frames not certified optimal"
    );
    assert_eq!(
        not_optimal, 0,
        "every frame's solve ends optimal at 500 iterations"
    );
}
