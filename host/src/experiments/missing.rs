//! Missing frames (the paper's Fig. 6): a run of frames masked out of each
//! test trial, filled in from the observed ones.

use super::common::{
    created, draw_split, gap_mask, mean_std, over_splits, reconstruct, rms_where, sequentially,
    walking_trials, Fit, FULL_ITERATIONS,
};
use super::Settings;
use crate::baselines::Method;
use crate::error::{say, write_file, Result};
use crate::learn::lengths::cycle_lengths;
use crate::report::{plot, Series};
use serde_json::json;
use std::io::Write;

/// Missing data (the paper's Fig. 6): subject 35 walking, two trials to
/// train (2-D PCA), a run of Q/2 or 2Q/3 consecutive frames masked out of
/// each test trial (Q the gait cycle), activations from the observed frames
/// only; errors in the 59 original channels on the missing frames and on
/// the whole trial (per-entry RMS), for every method, and for ours from
/// sinusoid and random initializations.
pub(super) fn run(o: &Settings, out: &mut dyn Write) -> Result<()> {
    let (splits, iterations, max_test) = if o.quick {
        (1, 3, 2)
    } else {
        (o.splits.max(1), FULL_ITERATIONS, usize::MAX)
    };
    let trials = walking_trials(&o.data)?;
    let dir = created(o.out.join("missing"))?;
    let m = 59;
    let dim = 2;
    // (label, method, init)
    let variants = [
        ("ours", Method::Ours, crate::learn::train::Init::Sines),
        (
            "ours-random-init",
            Method::Ours,
            crate::learn::train::Init::Random,
        ),
        ("mp", Method::Mp, crate::learn::train::Init::Sines),
        (
            "mp-random-init",
            Method::Mp,
            crate::learn::train::Init::Random,
        ),
        (
            "mp-refractory",
            Method::MpRefractory,
            crate::learn::train::Init::Sines,
        ),
        ("sc", Method::Sc, crate::learn::train::Init::Sines),
    ];
    let mut rows = Vec::new();
    let done = over_splits(splits, "missing", out, |split| {
        let mut rows = Vec::new();
        let drawn = draw_split(o.seed, split, trials.len());
        let (pre, train_v) = drawn.pca(&trials, m, dim);
        let cycle = cycle_lengths(&train_v[0], dim, 1)[0];
        let dicts: Vec<Result<crate::Dictionary>> =
            sequentially(&variants, |&(_, method, init)| {
                Fit {
                    init,
                    ..Fit::paper(iterations, o.seed)
                }
                .train(method, &train_v, dim)
            });
        for ((label, method, _), dict) in variants.iter().zip(dicts) {
            let dict = dict?;
            for (gap_name, gap) in [("Q/2", cycle / 2), ("2Q/3", 2 * cycle / 3)] {
                for &ti in drawn.test.iter().take(max_test) {
                    let raw = &trials[ti].1;
                    let v = pre.project(raw, dim);
                    let l = v.len() / dim;
                    let mask = gap_mask(l, gap);
                    let yhat = reconstruct(&dict, &v, Some(&mask), *method)?;
                    let back = pre.back_project(&yhat, dim);
                    let on = |keep: &dyn Fn(usize) -> bool| rms_where(raw, &back, m, keep);
                    rows.push(json!({
                        "split": split, "variant": label, "gap": gap_name, "gap_frames": gap,
                        "test": trials[ti].0,
                        "e_missing": on(&|t| !mask[t]),
                        "e_all": on(&|_| true),
                    }));
                }
            }
        }
        Ok(rows)
    })?;
    rows.extend(done);
    let mut table = Vec::new();
    for (label, _, _) in variants {
        for gap in ["Q/2", "2Q/3"] {
            let sel: Vec<&serde_json::Value> = rows
                .iter()
                .filter(|r| r["variant"] == label && r["gap"] == gap)
                .collect();
            let miss: Vec<f64> = sel.iter().filter_map(|r| r["e_missing"].as_f64()).collect();
            let all: Vec<f64> = sel.iter().filter_map(|r| r["e_all"].as_f64()).collect();
            let (mm, ms) = mean_std(&miss);
            let (am, asd) = mean_std(&all);
            say(out, format!("{label:>16} gap {gap:<4}: missing frames {mm:.3} ± {ms:.3}, all frames {am:.3} ± {asd:.3}"))?;
            table.push(
                json!({"variant": label, "gap": gap, "e_missing_mean": mm, "e_missing_std": ms,
                "e_all_mean": am, "e_all_std": asd, "n": sel.len()}),
            );
        }
    }
    let series: Vec<Series> = ["Q/2", "2Q/3"]
        .iter()
        .enumerate()
        .map(|(g, gap)| Series {
            rules: false,
            dashed: false,
            label: format!("gap {gap}"),
            points: variants
                .iter()
                .enumerate()
                .filter_map(|(k, (label, _, _))| {
                    table
                        .iter()
                        .find(|r| r["variant"] == *label && r["gap"] == *gap)
                        .and_then(|r| r["e_missing_mean"].as_f64())
                        .map(|e| (k as f64 + 0.15 * g as f64, e))
                })
                .collect(),
            stems: true,
        })
        .collect();
    write_file(
        &dir.join("missing.svg"),
        plot(
            "Missing data: RMS error on the missing frames (59 channels); 0 ours, 1 ours (random init), 2 mp, 3 mp-refractory, 4 sc",
            &crate::report::Axes { x: "variant", y: "RMS error (data units)" },
            &series,
        )
        .as_bytes(),
    )?;
    let results = json!({"experiment": "missing", "splits": splits, "iterations": iterations,
        "seed": o.seed, "summary": table, "runs": rows});
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}
