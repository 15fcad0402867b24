//! Sensitivity (the paper's Fig. 7) to η, to the number of primitives and to
//! the soft diagonal α.

use super::common::{
    created, draw_split, gap_mask, mean_std, pooled, reconstruct, rms, rms_where, walking_trials,
    DENOISE_TESTS, FULL_ITERATIONS, SENSITIVITY_SPLITS,
};
use super::Settings;
use crate::baselines::Method;
use crate::error::{say, write_file, Result};
use crate::learn::lengths::cycle_lengths;
use crate::learn::train::{train, TrainOptions};
use crate::report::{plot, Series};
use serde_json::json;
use std::io::Write;

/// Sensitivity (the paper's Fig. 7), for ours, on walking of subject 35
/// (two trials to train, the others to test, 2-D PCA): the group-norm weight
/// η over a log range (P = 2), the number of primitives P from 1 to 4 (the
/// default η), and the soft diagonal constraint |H_{p,q,t} − H_{p,q+1,t+1}|
/// ≤ α, as a relaxation at inference of the dictionary trained with the hard
/// one ([`crate::infer::soft`], on the first frames of a test trial: it has ΣQ_p
/// variables a frame). As in the paper, errors (RMS, PCA space) on the
/// training trials, on the clean test trials, and on the frames of a gap of
/// Q/2 missing frames in the middle of each test trial.
pub(super) fn run(o: &Settings, out: &mut dyn Write) -> Result<()> {
    // The soft-diagonal panel: α values, and the frames of the test trial
    // it encodes.
    let (alphas, alpha_frames) = if o.quick {
        (vec![0.0, 0.1], 40)
    } else {
        (vec![0.0, 0.02, 0.1, 1.0], 120)
    };
    let (splits, iterations, etas, ps, max_test) = if o.quick {
        (1, 3, vec![0.01, 0.1], vec![1, 2], 1)
    } else {
        (
            // Nine trainings a split: three splits keep the run in its
            // half hour (the paper's claims here are about trends).
            o.splits.clamp(1, SENSITIVITY_SPLITS),
            FULL_ITERATIONS,
            vec![0.001, 0.01, 0.05, 0.5, 5.0],
            vec![1, 2, 3, 4],
            DENOISE_TESTS,
        )
    };
    let trials = walking_trials(&o.data)?;
    let dir = created(o.out.join("sensitivity"))?;
    let (m, dim) = (59, 2);
    let default_eta = TrainOptions::default().eta;
    // (parameter, value, η, P)
    let mut settings: Vec<(&str, f64, f64, usize)> =
        etas.iter().map(|&e| ("eta", e, e, 2)).collect();
    settings.extend(ps.iter().map(|&p| ("primitives", p as f64, default_eta, p)));
    let on_gap =
        |clean: &[f64], yhat: &[f64], mask: &[bool]| rms_where(clean, yhat, dim, &|t| !mask[t]);
    // One training for every distinct (η, P): the default η at P = 2 is a
    // point of both panels, and the α panel relaxes its dictionary.
    let mut trainings: Vec<(f64, usize)> = Vec::new();
    for &(_, _, eta, p) in &settings {
        if !trainings.contains(&(eta, p)) {
            trainings.push((eta, p));
        }
    }
    let per_split = trainings.len();
    // Every (split, training) is a job of one pool.
    let rows = pooled(
        splits * per_split,
        "sensitivity",
        &|k| {
            let (eta, p) = trainings[k % per_split];
            format!("split {} η {eta} P {p}", k / per_split + 1)
        },
        out,
        |k| {
            let (split, (eta, p)) = (k / per_split, trainings[k % per_split]);
            let mut rows = Vec::new();
            let drawn = draw_split(o.seed, split, trials.len());
            let (pre, train_v) = drawn.pca(&trials, m, dim);
            let gap = cycle_lengths(&train_v[0], dim, 1)[0] / 2;
            let options = TrainOptions {
                lengths: cycle_lengths(&train_v[0], dim, p),
                max_iterations: iterations,
                seed: o.seed,
                eta,
                ..Default::default()
            };
            // A large η can shrink every primitive away: that is a result
            // (too much regularization), with nothing to reconstruct from.
            let dict = match train(&train_v, dim, &options, |_, _, _| {}) {
                Ok((d, _)) => Some(d),
                Err(e) if e.to_string().contains("every primitive vanished") => None,
                Err(e) => return Err(e),
            };
            let encoded = |v: &[f64], mask: Option<&[bool]>| match &dict {
                Some(dict) => reconstruct(dict, v, mask, Method::Ours),
                None => Ok(vec![0.0; v.len()]),
            };
            let mut e_train = Vec::new();
            for v in &train_v {
                e_train.push(rms(v, &encoded(v, None)?));
            }
            let mut tests = Vec::new();
            for &ti in drawn.test.iter().take(max_test) {
                let clean = pre.project(&trials[ti].1, dim);
                let mask = gap_mask(clean.len() / dim, gap);
                let e_test = rms(&clean, &encoded(&clean, None)?);
                let e_missing = on_gap(&clean, &encoded(&clean, Some(&mask))?, &mask);
                tests.push((ti, e_test, e_missing));
            }
            for &(parameter, value, _, _) in settings.iter().filter(|s| (s.2, s.3) == (eta, p)) {
                for &(ti, e_test, e_missing) in &tests {
                    rows.push(json!({
                        "split": split, "parameter": parameter, "value": value,
                        "test": trials[ti].0,
                        "kept": dict.as_ref().map_or(0, |d| d.lengths.len()), "gap_frames": gap,
                        "e_train": mean_std(&e_train).0, "e_test": e_test, "e_missing": e_missing,
                    }));
                }
            }
            // The soft diagonal, on the default setting's dictionary.
            if (eta, p) != (default_eta, 2) {
                return Ok(rows);
            }
            if let (Some(dict), Some(&ti)) = (&dict, drawn.test.first()) {
                let clean = pre.project(&trials[ti].1, dim);
                let clean = &clean[..clean.len().min(alpha_frames * dim)];
                let l = clean.len() / dim;
                let mask = gap_mask(l, gap.min(l / 2));
                for &alpha in &alphas {
                    let delta = crate::io::dictionary::DEFAULT_DELTA;
                    let soft = crate::infer::soft::encode_soft(dict, clean, None, delta, alpha)?;
                    let filled =
                        crate::infer::soft::encode_soft(dict, clean, Some(&mask), delta, alpha)?;
                    rows.push(json!({
                        "split": split, "parameter": "alpha", "value": alpha, "test": trials[ti].0,
                        "frames": l, "kept": dict.lengths.len(), "gap_frames": gap.min(l / 2),
                        "largest_slip": soft.largest_slip,
                        "e_test": rms(clean, &soft.reconstruction),
                        "e_missing": on_gap(clean, &filled.reconstruction, &mask),
                    }));
                }
            }
            Ok(rows)
        },
    )?;
    let mut table = Vec::new();
    let alpha_settings: Vec<(&str, f64, f64, usize)> =
        alphas.iter().map(|&a| ("alpha", a, 0.0, 2)).collect();
    for &(parameter, value, _, _) in settings.iter().chain(&alpha_settings) {
        let sel: Vec<&serde_json::Value> = rows
            .iter()
            .filter(|r| r["parameter"] == parameter && r["value"] == value)
            .collect();
        let stat = |field: &str| {
            let v: Vec<f64> = sel.iter().filter_map(|r| r[field].as_f64()).collect();
            if v.is_empty() {
                (None, None)
            } else {
                let (m, s) = mean_std(&v);
                (Some(m), Some(s))
            }
        };
        let (train_m, train_s) = stat("e_train");
        let (test_m, test_s) = stat("e_test");
        let (miss_m, miss_s) = stat("e_missing");
        let shown = |m: Option<f64>, s: Option<f64>| match (m, s) {
            (Some(m), Some(s)) => format!("{m:.3} ± {s:.3}"),
            _ => "-".to_string(),
        };
        say(
            out,
            format!(
                "{parameter} = {value}: train {}, test {}, missing frames {}",
                shown(train_m, train_s),
                shown(test_m, test_s),
                shown(miss_m, miss_s)
            ),
        )?;
        table.push(json!({"parameter": parameter, "value": value,
            "e_train_mean": train_m, "e_train_std": train_s,
            "e_test_mean": test_m, "e_test_std": test_s,
            "e_missing_mean": miss_m, "e_missing_std": miss_s, "n": sel.len()}));
    }
    for (parameter, xlabel, log) in [
        ("eta", "log10 η", true),
        ("primitives", "primitives P", false),
        ("alpha", "α (0: the hard diagonal)", false),
    ] {
        let series = |field: &str, label: &str| Series {
            rules: false,
            label: label.into(),
            points: table
                .iter()
                .filter(|r| r["parameter"] == parameter && r[field].is_f64())
                .map(|r| {
                    let v = r["value"].as_f64().unwrap_or(1.0);
                    (
                        if log { v.log10() } else { v },
                        r[field].as_f64().unwrap_or(0.0),
                    )
                })
                .collect(),
            stems: false,
            dashed: false,
        };
        let mut lines = vec![
            series("e_test_mean", "test"),
            series("e_missing_mean", "test, missing frames"),
        ];
        if parameter != "alpha" {
            lines.insert(0, series("e_train_mean", "training"));
        }
        write_file(
            &dir.join(format!("{parameter}.svg")),
            plot(
                &format!("Sensitivity to {parameter}: RMS error in PCA space (walking, 2-D)"),
                &crate::report::Axes {
                    x: xlabel,
                    y: "RMS error (PCA units)",
                },
                &lines,
            )
            .as_bytes(),
        )?;
    }
    let results = json!({"experiment": "sensitivity", "splits": splits, "iterations": iterations,
        "seed": o.seed, "summary": table, "runs": rows,
        "alpha": {"frames": alpha_frames, "values": alphas,
            "model": "inference only: the dictionary trained with the hard diagonal (P = 2, default η), relaxed by α when encoding (stprim::infer::soft)"}});
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}
