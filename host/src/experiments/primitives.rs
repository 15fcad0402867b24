//! The primitives CMU walking yields (the paper's Figs. 1-2): ours and the
//! baselines trained on trial 35_01, their activations on the held-out walk.

use super::common::{created, in_parallel, occurrences, METHODS};
use super::Settings;
use crate::baselines::Method;
use crate::error::{say, write_file, Error, Result};
use crate::io::input::InputFormat;
use crate::learn::data::{load_training, TrainingData};
use crate::learn::lengths::cycle_lengths;
use crate::learn::train::TrainOptions;
use crate::report::write_training_report;
use crate::report::{plot, Series};
use serde_json::json;
use std::io::Write;

pub(super) fn run(o: &Settings, out: &mut dyn Write) -> Result<()> {
    let trial = o.data.join("35_01.amc");
    let TrainingData {
        sequences: seqs,
        channels,
        preprocessing: pre,
        ..
    } = load_training(
        std::slice::from_ref(&trial),
        Some(&o.data.join("35.asf")),
        InputFormat::Amc,
        Some(2),
    )?;
    let lengths = cycle_lengths(&seqs[0], channels, 2);
    let cycle = lengths[0];
    let frames = seqs[0].len() / channels;
    let cycles = frames as f64 / cycle as f64;
    let dir = created(o.out.join("primitives"))?;
    say(
        out,
        format!(
            "primitives: {} ({frames} frames, gait cycle {cycle} frames, {cycles:.1} cycles), 2-D PCA, P = 2 of lengths {lengths:?}",
            trial.display()
        ),
    )?;
    let iterations = if o.quick { 3 } else { 30 };
    // The four methods in parallel (each trains alone).
    let results: Vec<Result<(Method, crate::Dictionary, crate::learn::train::TrainReport)>> =
        in_parallel(&METHODS, |&m| {
            let options = TrainOptions {
                lengths: lengths.clone(),
                max_iterations: iterations,
                seed: o.seed,
                tolerance: 0.0,
                ..Default::default()
            };
            let (dict, report) = m.train(&seqs, channels, &options, |_, _, _| {})?;
            Ok((m, dict, report))
        });
    let mut summary = Vec::new();
    let mut curves = Vec::new();
    for r in results {
        let (method, mut dict, report) = r?;
        let name = method.name();
        let (acts, data_error) = method.encode(&dict, &seqs[0], None, 1.0)?;
        // Which kept primitive is a cycle long (within 15%)?
        let cycle_long: Vec<usize> = (0..dict.lengths.len())
            .filter(|&p| (dict.lengths[p] as f64 - cycle as f64).abs() <= 0.15 * cycle as f64)
            .collect();
        let onsets: Vec<Vec<isize>> = (0..dict.lengths.len())
            .map(|p| occurrences(&acts, p, dict.lengths[p]))
            .collect();
        let per_cycle: Vec<f64> = onsets.iter().map(|o| o.len() as f64 / cycles).collect();
        // One activation a cycle: consecutive occurrences a cycle apart
        // (within 15%), however many partial cycles the ends hold.
        let spacings: Vec<Vec<isize>> = onsets
            .iter()
            .map(|o| o.windows(2).map(|w| w[1] - w[0]).collect())
            .collect();
        let once_per_cycle: Vec<bool> = spacings
            .iter()
            .map(|s| {
                !s.is_empty()
                    && s.iter()
                        .all(|&g| (g as f64 - cycle as f64).abs() <= 0.15 * cycle as f64)
            })
            .collect();
        let method_dir = dir.join(name);
        if method == Method::Ours {
            write_training_report(
                &method_dir,
                &dict,
                &report,
                "the training trial",
                &seqs[0],
                1.0,
                true,
            )?;
        } else if method != Method::Sc {
            // The report shows the method's own activations.
            let dense = crate::infer::stream::dense_activations(&dict, frames, &acts);
            let objective = crate::learn::train::data_objective(&dict, &seqs[0], &dense);
            crate::report::write_report(
                &method_dir,
                &dict,
                &report,
                &crate::report::View {
                    name: format!("the training trial ({name}'s activations)"),
                    frames: &seqs[0],
                    activations: &dense,
                    objective,
                    delta: 1.0,
                },
                Some(crate::io::mocap::CMU_RATE),
            )?;
        } else {
            std::fs::create_dir_all(&method_dir)
                .map_err(|e| Error::file(&method_dir, format!("cannot create: {e}")))?;
        }
        dict.preprocessing = pre.clone();
        write_file(
            &method_dir.join("dictionary.json"),
            dict.to_json().as_bytes(),
        )?;
        write_file(
            &method_dir.join("activations.csv"),
            crate::io::csv::format_activations(&acts).as_bytes(),
        )?;
        curves.push(Series {
            rules: false,
            label: name.to_string(),
            points: report
                .objective
                .iter()
                .enumerate()
                .map(|(k, &f)| ((k + 1) as f64, f / report.objective[0].max(1e-300)))
                .collect(),
            stems: false,
            dashed: false,
        });
        let line = if method == Method::Sc {
            format!(
                "{name:>14}: {} atoms of length 1 (no temporal structure); data error {data_error:.4e}; {:.1} s",
                report.kept, report.seconds
            )
        } else {
            format!(
                "{name:>14}: kept {} of lengths {:?}; cycle-long primitives {:?}; occurrences at {onsets:?} (spacings {spacings:?}, one a cycle: {once_per_cycle:?}); data error {data_error:.4e}; {:.1} s",
                report.kept,
                report.lengths,
                cycle_long,
                report.seconds
            )
        };
        say(out, line)?;
        summary.push(json!({
            "method": name,
            "kept": report.kept,
            "lengths": report.lengths,
            "cycle_long_primitives": cycle_long,
            "occurrences_per_cycle": per_cycle,
            "occurrence_onsets": onsets,
            "occurrence_spacings": spacings,
            "one_occurrence_per_cycle": once_per_cycle,
            "data_error": data_error,
            "objective": report.objective,
            "seconds": report.seconds,
        }));
    }
    write_file(
        &dir.join("objective.svg"),
        plot(
            "Training objective per iteration, relative to the first (Fig. 1 right)",
            &crate::report::Axes {
                x: "iteration",
                y: "objective / first",
            },
            &curves,
        )
        .as_bytes(),
    )?;
    let results = json!({
        "experiment": "primitives",
        "trial": trial.display().to_string(),
        "frames": frames,
        "cycle": cycle,
        "cycles": cycles,
        "initial_lengths": lengths,
        "iterations": iterations,
        "seed": o.seed,
        "methods": summary,
    });
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    let mut html = String::from(
        "<!doctype html><meta charset=\"utf-8\"><title>stprim: primitives (Figs. 1-2)</title>\n<h1>Primitives recovered from CMU 35_01 (2-D PCA, P = 2)</h1>\n<img src=\"objective.svg\">\n",
    );
    for m in METHODS {
        if m != Method::Sc {
            html.push_str(&format!(
                "<h2>{0}</h2><img src=\"{0}/primitives.svg\"><img src=\"{0}/activations.svg\">\n",
                m.name()
            ));
        }
    }
    html.push_str(&format!(
        "<pre>{}</pre>\n",
        serde_json::to_string_pretty(&results).unwrap_or_default()
    ));
    write_file(&dir.join("index.html"), html.as_bytes())?;
    say(
        out,
        format!(
            "results: {}; figures: {}",
            dir.join("results.json").display(),
            dir.join("index.html").display()
        ),
    )
}
