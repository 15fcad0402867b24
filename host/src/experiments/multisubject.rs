//! Several subjects (the paper's Fig. 5): running of subjects 09 and 35.

use super::common::{
    created, load_trials, mean_std, over_splits, reconstruct, rms, sequentially, series_by_method,
    with_noise, Fit, FULL_ITERATIONS, METHODS,
};
use super::Settings;
use crate::error::{say, write_file, Error, Result};
use crate::report::plot;
use serde_json::json;
use std::io::Write;

/// Several subjects (the paper's Fig. 5): running of subjects 09 (09_03-09_06)
/// and 35 (35_21-35_23), one trial of each subject to train (2-D PCA fitted on
/// both), the others to test with Gaussian noise of variance 100 in PCA
/// space, P = 1, 2, 3 primitives; e_pca and e_orig for every method.
pub(super) fn run(o: &Settings, out: &mut dyn Write) -> Result<()> {
    let (splits, iterations, ps) = if o.quick {
        (1, 3, vec![1, 2])
    } else {
        (o.splits.max(1), FULL_ITERATIONS, vec![1, 2, 3])
    };
    let mut subjects = Vec::new();
    for (subject, names) in [
        ("09", vec!["09_03", "09_04", "09_05", "09_06"]),
        ("35", vec!["35_21", "35_22", "35_23"]),
    ] {
        let asf = crate::io::mocap::read_asf(&o.data.join(format!("{subject}.asf")))?;
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let trials = load_trials(&o.data, &asf, &names)?;
        if trials.len() < 2 {
            return Err(Error::file(
                &o.data,
                format!("subject {subject}: {} running trials, need 2", trials.len()),
            ));
        }
        subjects.push(trials);
    }
    let dir = created(o.out.join("multisubject"))?;
    let (m, dim, noise) = (59, 2, 100.0f64);
    let mut rows = Vec::new();
    let done = over_splits(splits, "multisubject", out, |split| {
        let mut rows = Vec::new();
        let mut rng =
            crate::synth::SplitMix::new(o.seed.wrapping_mul(1000).wrapping_add(split as u64));
        // One training trial per subject, the rest to test.
        let mut train_raw = Vec::new();
        let mut train_sets = Vec::new();
        let mut tests = Vec::new();
        for trials in &subjects {
            let pick = (rng.next_u64() % trials.len() as u64) as usize;
            for (i, t) in trials.iter().enumerate() {
                if i == pick {
                    train_raw.extend_from_slice(&t.1);
                    train_sets.push(&t.1);
                } else {
                    tests.push(t);
                }
            }
        }
        let pre = crate::learn::pca::fit(&train_raw, m, dim);
        let train_v: Vec<Vec<f64>> = train_sets.iter().map(|t| pre.project(t, dim)).collect();
        for &p in &ps {
            let dicts: Vec<Result<crate::Dictionary>> = sequentially(&METHODS, |&method| {
                let fit = Fit {
                    primitives: p,
                    ..Fit::paper(iterations, o.seed)
                };
                fit.train(method, &train_v, dim)
            });
            for (method, dict) in METHODS.iter().zip(dicts) {
                let dict = dict?;
                for (name, raw) in &tests {
                    let clean = pre.project(raw, dim);
                    let noisy = with_noise(&clean, noise, &mut rng);
                    let yhat = reconstruct(&dict, &noisy, None, *method)?;
                    rows.push(json!({
                        "split": split, "primitives": p, "method": method.name(), "test": name,
                        "e_pca": rms(&clean, &yhat), "e_orig": rms(raw, &pre.back_project(&yhat, dim)),
                    }));
                }
            }
        }
        Ok(rows)
    })?;
    rows.extend(done);
    let mut table = Vec::new();
    for &p in &ps {
        for method in METHODS {
            let sel: Vec<&serde_json::Value> = rows
                .iter()
                .filter(|r| r["primitives"] == p && r["method"] == method.name())
                .collect();
            let pca: Vec<f64> = sel.iter().filter_map(|r| r["e_pca"].as_f64()).collect();
            let orig: Vec<f64> = sel.iter().filter_map(|r| r["e_orig"].as_f64()).collect();
            let (pm, psd) = mean_std(&pca);
            let (om, osd) = mean_std(&orig);
            say(
                out,
                format!(
                    "P={p} {:>14}: e_pca {pm:.3} ± {psd:.3}, e_orig {om:.3} ± {osd:.3}",
                    method.name()
                ),
            )?;
            table.push(
                json!({"primitives": p, "method": method.name(), "e_pca_mean": pm, "e_pca_std": psd,
                "e_orig_mean": om, "e_orig_std": osd, "n": sel.len()}),
            );
        }
    }
    let series = series_by_method(&table, |_| true, "primitives", "e_pca_mean");
    write_file(
        &dir.join("multisubject.svg"),
        plot(
            "Two subjects running, noise variance 100: RMS error in PCA space",
            &crate::report::Axes {
                x: "primitives P",
                y: "RMS error (PCA units)",
            },
            &series,
        )
        .as_bytes(),
    )?;
    let results = json!({"experiment": "multisubject", "splits": splits, "iterations": iterations,
        "noise_variance": noise, "seed": o.seed, "summary": table, "runs": rows});
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}
