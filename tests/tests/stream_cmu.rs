//! The streaming encoder on held-out CMU walking (subject 35), raw
//! 59-channel frames projected on the fly, against the batch optimum: with
//! one gait cycle cut from the training trial 35_01 as the dictionary, and
//! with the dictionary `stprim demo` trains on it.

use std::path::{Path, PathBuf};
use stprim::mocap::{read_amc, read_asf};
use stprim::stream::{evaluate_activations, stream_frames, StreamOptions};
use stprim::Dictionary;
use stprim_tests::{run_cli, temp_dir, Instance};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p)
}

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
    let raw = read_amc(&repo(&format!("data/cmu/{name}.amc")), &sk)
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
    let delta = dict.delta.unwrap();
    let run = stream_frames(dict, &raw, 59, None, options, |_, _| {}).unwrap();
    let l = v.len() / 2;
    assert!(run.rejected == 0 && run.reports.len() == l);
    let (streamed, violation) = evaluate_activations(dict, &v, &run.finals, delta);
    assert!(violation <= 1e-5, "{name}: infeasible by {violation}");
    let batch = stprim::encode::encode(dict, &v, None, delta)
        .unwrap()
        .certificate
        .objective;
    let ratio = streamed / batch;
    println!("{name}: {l} frames, streamed {streamed:.4e} batch {batch:.4e} ratio {ratio:.4}");
    ratio
}

/// One gait cycle of 35_01 in its 2-D PCA space, δ = 1.3.
fn one_cycle() -> Dictionary {
    let sk = read_asf(&repo("data/cmu/35.asf")).unwrap();
    let train = read_amc(&repo("data/cmu/35_01.amc"), &sk)
        .unwrap()
        .without_root_translation();
    let pre = stprim::pca::fit(&train.values, 59, 2);
    let y = pre.project(&train.values, 2);
    let pc1: Vec<f64> = y.chunks_exact(2).map(|f| f[0]).collect();
    let q = period(&pc1, 60, 200);
    let cycle: Vec<Vec<f64>> = y.chunks_exact(2).take(q).map(<[f64]>::to_vec).collect();
    let mut dict = Dictionary::from_frames(2, &[cycle]);
    dict.preprocessing = Some(pre);
    dict.delta = Some(1.3);
    dict
}

/// The dictionary `stprim demo` trains (35_01, one primitive of 134 frames).
fn demo_dictionary() -> Dictionary {
    let dir = temp_dir("stream-cmu-demo");
    let (code, out, err) = run_cli(&["demo", "--out-dir", dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    Dictionary::load(&dir.join("walk.json")).unwrap()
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
/// far ahead: at the default latency (378 frames, the most the host's
/// 512-frame window allows) on walks of 406-433 frames, the stream is what
/// an exact solve of every frame's window gives (see
/// `receding_horizon_bound` below: 1.0123 / 1.0035 / 1.0060), 35_02 just
/// over 1 %. With the longest window the host allows (1024 frames, a
/// latency longer than the walks) every activation stays live to the end of
/// the walk, where the window solver runs to the optimum.
#[test]
fn held_out_walking_streams_at_the_receding_horizon_with_the_demo_dictionary() {
    let dict = demo_dictionary();
    let longest = StreamOptions {
        window: Some(stprim::stream::MAX_WINDOW),
        ..Default::default()
    };
    for (name, bound) in [("35_02", 1.02), ("35_03", 1.01), ("35_04", 1.01)] {
        let ratio = streamed_ratio(&dict, name, &StreamOptions::default());
        assert!(ratio <= bound, "{name}: ratio {ratio}");
        let ratio = streamed_ratio(&dict, name, &longest);
        assert!(ratio <= 1.0001, "{name} at N = 1024: ratio {ratio}");
    }
}

/// What any streaming encoder with this latency can reach: each frame's
/// window problem (the frames seen so far, the final activations fixed)
/// solved exactly by Clarabel, the activations leaving the latency fixed at
/// that solution, the rest solved at the end; its objective over the batch
/// optimum. About 5 minutes:
/// `cargo test --release -p stprim-tests --test stream_cmu -- --ignored --nocapture`.
#[test]
#[ignore = "diagnostic, about 5 minutes (one Clarabel solve per frame)"]
fn receding_horizon_bound() {
    let dict = demo_dictionary();
    let q = dict.lengths[0];
    let latency = stprim::stream::DEFAULT_MAX_WINDOW - q;
    for name in ["35_02", "35_03", "35_04"] {
        let (_, v) = trial(&dict, name);
        let inst = Instance {
            channels: 2,
            lengths: dict.lengths.clone(),
            weights: dict.weights.clone(),
            stride: q * 2,
            frames: v.clone(),
            mask: None,
            delta: dict.delta.unwrap(),
        };
        let batch = stprim_tests::oracle(&inst).objective;
        let ideal = stprim_tests::receding_horizon(&inst, latency);
        let ratio = ideal.objective / batch;
        println!(
            "{name}: exact receding horizon at latency {latency}: ratio {ratio:.4} ({:?})",
            ideal.status
        );
        assert!(ratio >= 1.0 - 1e-6);
    }
}
