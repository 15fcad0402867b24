//! The baselines through the command line, as a user runs them: `stprim
//! train --method mp|mp-refractory|sc`, then `stprim encode` with the
//! method the dictionary records; the activations CSV and the dictionary
//! JSON alone reproduce the reported objective (one meaning of the CSV for
//! every method).

use stprim::io::csv::read_activations;
use stprim::Dictionary;
use stprim_tests::{run_cli, temp_dir};

fn recomputed(dict: &Dictionary, frames: &[f64], acts: &[stprim::io::csv::Activation]) -> f64 {
    let d = dict.channels;
    let mut yhat = vec![0.0; frames.len()];
    for a in acts {
        for q in 0..dict.lengths[a.primitive] {
            let t = a.onset + q as isize;
            if t < 0 || (t as usize) >= frames.len() / d {
                continue;
            }
            for c in 0..d {
                yhat[t as usize * d + c] +=
                    a.strength * dict.weights[a.primitive * dict.stride() + q * d + c];
            }
        }
    }
    0.5 * frames
        .iter()
        .zip(&yhat)
        .map(|(y, f)| (y - f) * (y - f))
        .sum::<f64>()
}

#[test]
fn every_method_trains_encodes_and_means_the_same_by_its_csv() {
    let dir = temp_dir("baselines");
    let seed = stprim_tests::seed_base(5).to_string();
    let (code, _, err) = run_cli(&[
        "synth",
        "--out-dir",
        dir.to_str().unwrap(),
        "--channels",
        "3",
        "--lengths",
        "20",
        "--frames",
        "250",
        "--seed",
        &seed,
    ]);
    assert_eq!(code, 0, "{err}");
    let frames_path = dir.join("frames.csv");
    let frames = stprim::io::csv::read_frames(&frames_path, &[3])
        .unwrap()
        .values;
    for (method, lengths) in [("mp", "20,30"), ("mp-refractory", "20,30"), ("sc", "3,4")] {
        let dict_path = dir.join(format!("{method}.json"));
        let (code, out, err) = run_cli(&[
            "train",
            "--input",
            frames_path.to_str().unwrap(),
            "--method",
            method,
            "--primitives",
            "2",
            "--length",
            lengths,
            "--max-iters",
            "3",
            "--out",
            dict_path.to_str().unwrap(),
            "--json",
        ]);
        assert_eq!(code, 0, "{method}: {err}");
        let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        assert_eq!(summary["iterations"], 3, "{method}");
        let dict = Dictionary::load(&dict_path).unwrap();
        assert_eq!(dict.training.as_ref().unwrap()["method"], method);
        if method == "sc" {
            assert_eq!(dict.lengths, vec![1; 7], "Σ Q_p atoms of length 1");
        }
        let csv = dir.join(format!("{method}.csv"));
        let (code, out, err) = run_cli(&[
            "encode",
            "--dict",
            dict_path.to_str().unwrap(),
            "--input",
            frames_path.to_str().unwrap(),
            "--out",
            csv.to_str().unwrap(),
            "--json",
        ]);
        assert_eq!(code, 0, "{method}: {err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(v["method"], method);
        let acts = read_activations(&csv).unwrap();
        assert!(!acts.is_empty(), "{method}");
        let reported = v["objective"].as_f64().unwrap();
        let again = recomputed(&dict, &frames, &acts);
        assert!(
            (reported - again).abs() <= 1e-6 * reported.max(1e-9),
            "{method}: reported {reported}, from the CSV {again}"
        );
        // It explains the data better than nothing.
        let zero = 0.5 * frames.iter().map(|v| v * v).sum::<f64>();
        assert!(again < 0.8 * zero, "{method}: {again} vs {zero}");
        // A bad --tolerance is refused for a baseline's dictionary too,
        // though its method does not use it.
        let (code, _, err) = run_cli(&[
            "encode",
            "--dict",
            dict_path.to_str().unwrap(),
            "--input",
            frames_path.to_str().unwrap(),
            "--tolerance=0",
        ]);
        assert_ne!(code, 0, "{method}: --tolerance 0 was accepted");
        assert!(err.contains("--tolerance"), "{method}: {err}");
    }
}

/// Issue 3's CMU acceptance, through the paper's Fig. 1-2 experiment (full
/// iterations): on 35_01 walking, 2-D PCA, P = 2 started a cycle and 1.5
/// cycles long, ours keeps one primitive, within 15% of the gait cycle,
/// and its occurrences on the trial are one a cycle apart (within 15%).
/// Two seeds (`STPRIM_TEST_SEED` moves them); measured on seeds 1-4.
#[test]
fn one_cycle_long_primitive_survives_on_cmu_walking() {
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/cmu");
    let base = stprim_tests::seed_base(1);
    for seed in [base, base + 1] {
        let dir = temp_dir("primitives-full");
        let seed = seed.to_string();
        let (code, out, err) = run_cli(&[
            "experiment",
            "primitives",
            "--data",
            data,
            "--out",
            dir.to_str().unwrap(),
            "--seed",
            &seed,
        ]);
        assert_eq!(code, 0, "{err}");
        let results: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("primitives/results.json")).unwrap(),
        )
        .unwrap();
        let ours = &results["methods"][0];
        assert_eq!(ours["method"], "ours");
        assert_eq!(ours["kept"], 1, "seed {seed}: {out}");
        assert_eq!(
            ours["cycle_long_primitives"],
            serde_json::json!([0]),
            "{out}"
        );
        assert_eq!(
            ours["one_occurrence_per_cycle"],
            serde_json::json!([true]),
            "{out}"
        );
    }
}

/// Runs `stprim experiment NAME --quick` on the bundled trials, every
/// number checked against the committed quick run
/// (`docs/reproduction-quick`, what `stprim reproduce --quick` wrote);
/// returns the output directory, its `results.json` and what the command
/// printed.
fn quick_experiment(name: &str) -> (std::path::PathBuf, serde_json::Value, String) {
    let dir = temp_dir(name);
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/cmu");
    let expected = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/reproduction-quick");
    let (code, out, err) = run_cli(&[
        "experiment",
        name,
        "--data",
        data,
        "--out",
        dir.to_str().unwrap(),
        "--quick",
        "--check",
        expected,
    ]);
    assert_eq!(code, 0, "{err}");
    let path = dir.join(name).join("results.json");
    let results = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    (dir, results, out)
}

#[test]
fn the_primitives_experiment_writes_results_and_figures() {
    let (dir, results, out) = quick_experiment("primitives");
    assert!(out.contains("gait cycle"), "{out}");
    let methods: Vec<&str> = results["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["method"].as_str().unwrap())
        .collect();
    assert_eq!(methods, ["ours", "mp", "mp-refractory", "sc"]);
    let html = std::fs::read_to_string(dir.join("primitives/index.html")).unwrap();
    assert!(html.contains("<img src=\"objective.svg\">"));
    for m in ["ours", "mp", "mp-refractory"] {
        assert!(
            dir.join(format!("primitives/{m}/primitives.svg")).exists(),
            "{m}"
        );
        assert!(
            dir.join(format!("primitives/{m}/dictionary.json")).exists(),
            "{m}"
        );
    }
    let (code, _, err) = run_cli(&["experiment", "nope", "--out", dir.to_str().unwrap()]);
    assert_eq!(code, 2, "a usage error");
    assert!(
        err.contains("'nope'") && err.contains("primitives, denoise"),
        "{err}"
    );
}

#[test]
fn the_denoise_experiment_compares_every_method_on_bundled_walks_and_runs() {
    let (dir, results, out) = quick_experiment("denoise");
    let summary = results["summary"].as_array().unwrap();
    // Two activities × two noise levels × four methods.
    assert_eq!(summary.len(), 16, "{out}");
    for r in summary {
        let e = r["e_pca_mean"].as_f64().unwrap();
        assert!(e.is_finite() && e > 0.0, "{r}");
        assert!(r["e_orig_mean"].as_f64().unwrap().is_finite());
    }
    for f in [
        "walk-pca.svg",
        "walk-orig.svg",
        "run-pca.svg",
        "run-orig.svg",
    ] {
        assert!(dir.join("denoise").join(f).exists(), "{f}");
    }
}

#[test]
fn the_missing_data_experiment_reports_errors_on_the_gap_and_overall() {
    let (dir, results, out) = quick_experiment("missing");
    let summary = results["summary"].as_array().unwrap();
    // Six variants (ours and MP with two inits, MP-refractory, SC) × two gaps.
    assert_eq!(summary.len(), 12, "{out}");
    for r in summary {
        let miss = r["e_missing_mean"].as_f64().unwrap();
        let all = r["e_all_mean"].as_f64().unwrap();
        assert!(miss.is_finite() && all.is_finite() && miss > 0.0, "{r}");
    }
    assert!(dir.join("missing/missing.svg").exists());
}

#[test]
fn the_multisubject_experiment_runs_on_both_subjects() {
    let (_, results, out) = quick_experiment("multisubject");
    // P = 1, 2 × four methods, tested on one trial of each subject.
    let summary = results["summary"].as_array().unwrap();
    assert_eq!(summary.len(), 8, "{out}");
    assert!(summary.iter().all(|r| r["n"] == 2), "{out}");
    let tests: std::collections::BTreeSet<&str> = results["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| &r["test"].as_str().unwrap()[..2])
        .collect();
    assert_eq!(tests.into_iter().collect::<Vec<_>>(), ["09", "35"]);
}

#[test]
fn the_sensitivity_experiment_covers_eta_primitives_and_the_soft_diagonal() {
    let (dir, results, out) = quick_experiment("sensitivity");
    let summary = results["summary"].as_array().unwrap();
    for parameter in ["eta", "primitives", "alpha"] {
        let rows: Vec<_> = summary
            .iter()
            .filter(|r| r["parameter"] == parameter)
            .collect();
        assert!(rows.len() >= 2, "{parameter}: {out}");
        for r in &rows {
            assert!(r["e_test_mean"].as_f64().unwrap() > 0.0, "{r}");
            assert!(r["e_missing_mean"].as_f64().unwrap().is_finite(), "{r}");
        }
        assert!(dir.join(format!("sensitivity/{parameter}.svg")).exists());
    }
    // On clean frames the error is the objective's data term: relaxing the
    // diagonal can only lower it, and α = 0 is the hard model exactly.
    let runs = results["runs"].as_array().unwrap();
    let alpha: Vec<_> = runs.iter().filter(|r| r["parameter"] == "alpha").collect();
    assert!(alpha[0]["value"] == 0.0 && alpha[0]["largest_slip"].as_f64().unwrap() <= 1e-6);
    for pair in alpha.windows(2) {
        let (a, b) = (
            pair[0]["e_test"].as_f64().unwrap(),
            pair[1]["e_test"].as_f64().unwrap(),
        );
        assert!(
            b <= a * (1.0 + 1e-6),
            "α {} → {}: {a} → {b}",
            pair[0]["value"],
            pair[1]["value"]
        );
    }
}
