//! Denoising (the paper's Figs. 3-4) on CMU walking and running.

use super::common::{
    created, draw_split, load_trials, mean_std, pooled, reconstruct, rms, sequentially,
    series_by_method, with_noise, Fit, DENOISE_TESTS, FULL_ITERATIONS, METHODS,
};
use super::Settings;
use crate::error::{say, write_file, Result};
use crate::report::plot;
use serde_json::json;
use std::io::Write;

/// Denoising (the paper's Figs. 3-4): subject 35 walking and running, two
/// trials to train and the rest to test in random splits, Gaussian noise in
/// PCA space, errors against the clean test data in PCA space and in the 59
/// original channels (per-entry RMS, SPEC §6), for every method.
pub(super) fn run(o: &Settings, out: &mut dyn Write) -> Result<()> {
    let walk: Vec<String> = (2..=11).map(|k| format!("35_{k:02}")).collect();
    let run: Vec<String> = [17, 18, 20, 21, 22, 23]
        .iter()
        .map(|k| format!("35_{k}"))
        .collect();
    let (splits, noises, dims, iterations, max_test) = if o.quick {
        (1, vec![0.0, 100.0], vec![2], 3, 2)
    } else {
        (
            o.splits.max(1),
            // The paper's noise variances are 50 and 100; 0 is the clean
            // reference.
            vec![0.0, 50.0, 100.0],
            // The paper's Fig. 4 is at 4-D and 10-D; 2-D is its §3.1 and
            // Fig. 3's first point (every dimension costs 10 trainings a
            // method: the full grid would not fit the run's half hour).
            vec![2, 4, 10],
            FULL_ITERATIONS,
            // Test trials a split (walking has 8, running 4): 10 splits
            // still encode every trial several times.
            DENOISE_TESTS,
        )
    };
    let asf = crate::io::mocap::read_asf(&o.data.join("35.asf"))?;
    let dir = created(o.out.join("denoise"))?;
    let mut activities = Vec::new();
    for (activity, names) in [("walk", walk), ("run", run)] {
        let trials = load_trials(&o.data, &asf, &names)?;
        if trials.len() < 3 {
            say(
                out,
                format!(
                    "denoise: {activity}: {} trials in {}, need 3: skipped",
                    trials.len(),
                    o.data.display()
                ),
            )?;
            continue;
        }
        activities.push((activity, trials));
    }
    let m = 59;
    // Every (activity, split) is a job of one pool: walking's take longer,
    // and running's fill the cores at the end.
    let rows = pooled(
        activities.len() * splits,
        "denoise",
        &|k| format!("{} split {}", activities[k / splits].0, k % splits + 1),
        out,
        |k| {
            let (activity, trials) = (&activities[k / splits].0, &activities[k / splits].1);
            let split = k % splits;
            let mut rows = Vec::new();
            let mut drawn = draw_split(o.seed, split, trials.len());
            drawn.test.truncate(max_test);
            for &dim in &dims {
                let (pre, train_v) = drawn.pca(trials, m, dim);
                // The four methods in parallel.
                let dicts: Vec<Result<crate::Dictionary>> = sequentially(&METHODS, |&method| {
                    Fit::paper(iterations, o.seed).train(method, &train_v, dim)
                });
                for (method, dict) in METHODS.iter().zip(dicts) {
                    let dict = dict?;
                    for &noise in &noises {
                        for &ti in &drawn.test {
                            let clean = pre.project(&trials[ti].1, dim);
                            let noisy = with_noise(&clean, noise, &mut drawn.rng);
                            let yhat = reconstruct(&dict, &noisy, None, *method)?;
                            let e_pca = rms(&clean, &yhat);
                            let e_orig = rms(&trials[ti].1, &pre.back_project(&yhat, dim));
                            rows.push(json!({
                                "activity": activity, "split": split, "dims": dim,
                                "noise_variance": noise, "method": method.name(),
                                "test": trials[ti].0, "e_pca": e_pca, "e_orig": e_orig,
                            }));
                        }
                    }
                }
            }
            Ok(rows)
        },
    )?;
    // Means and spreads per setting.
    let mut table = Vec::new();
    let key = |r: &serde_json::Value| {
        (
            r["activity"].as_str().unwrap_or("").to_string(),
            r["dims"].as_u64().unwrap_or(0),
            r["noise_variance"].as_f64().unwrap_or(0.0).to_bits(),
            r["method"].as_str().unwrap_or("").to_string(),
        )
    };
    let mut keys: Vec<_> = rows.iter().map(key).collect();
    keys.sort();
    keys.dedup();
    for k in &keys {
        let sel: Vec<&serde_json::Value> = rows.iter().filter(|r| &key(r) == k).collect();
        let pca: Vec<f64> = sel.iter().filter_map(|r| r["e_pca"].as_f64()).collect();
        let orig: Vec<f64> = sel.iter().filter_map(|r| r["e_orig"].as_f64()).collect();
        let (pm, ps) = mean_std(&pca);
        let (om, os) = mean_std(&orig);
        table.push(json!({
            "activity": k.0, "dims": k.1, "noise_variance": f64::from_bits(k.2), "method": k.3,
            "e_pca_mean": pm, "e_pca_std": ps, "e_orig_mean": om, "e_orig_std": os, "n": sel.len(),
        }));
    }
    // Figures: error against noise, per activity, at the smallest dimension.
    for activity in ["walk", "run"] {
        for (metric, what) in [
            ("e_pca_mean", "PCA space"),
            ("e_orig_mean", "59 original channels"),
        ] {
            let series = series_by_method(
                &table,
                |r| r["activity"] == activity && r["dims"] == dims[0],
                "noise_variance",
                metric,
            );
            if series.is_empty() {
                continue;
            }
            let name = format!(
                "{activity}-{}.svg",
                if metric.starts_with("e_pca") {
                    "pca"
                } else {
                    "orig"
                }
            );
            write_file(
                &dir.join(&name),
                plot(
                    &format!(
                        "Denoising, {activity}, {}-D PCA: RMS error in {what}",
                        dims[0]
                    ),
                    &crate::report::Axes {
                        x: "noise variance",
                        y: "RMS error",
                    },
                    &series,
                )
                .as_bytes(),
            )?;
        }
    }
    let results = json!({
        "experiment": "denoise", "splits": splits, "noise_variances": noises, "dims": dims,
        "iterations": iterations, "seed": o.seed, "summary": table, "runs": rows,
    });
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    for r in &table {
        say(
            out,
            format!(
                "{:>5} D={:<2} σ²={:<5} {:>14}: e_pca {:.3} ± {:.3}, e_orig {:.3} ± {:.3}",
                r["activity"].as_str().unwrap_or(""),
                r["dims"],
                r["noise_variance"],
                r["method"].as_str().unwrap_or(""),
                r["e_pca_mean"].as_f64().unwrap_or(0.0),
                r["e_pca_std"].as_f64().unwrap_or(0.0),
                r["e_orig_mean"].as_f64().unwrap_or(0.0),
                r["e_orig_std"].as_f64().unwrap_or(0.0),
            ),
        )?;
    }
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}
