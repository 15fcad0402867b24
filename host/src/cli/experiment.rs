//! `stprim experiment NAME`: the paper's experiments on real CMU data,
//! writing JSON results and SVG figures (issue 4). `primitives` (the
//! paper's Figs. 1-2) is here; the others are not yet.

use super::{load_training, parse_lengths, say, write_training_report, InputFormat};
use crate::baselines::{encode_with_method, train_baseline, Method};
use crate::error::{write_file, Error, Result};
use crate::report::{plot, Series};
use crate::train::{train, TrainOptions};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;

/// Options of `stprim experiment`.
#[derive(Debug, clap::Args)]
pub(super) struct ExperimentOptions {
    /// primitives (Figs. 1-2); denoise, multisubject, missing and
    /// sensitivity are not implemented yet.
    pub name: String,
    /// Directory of the CMU trials (`35.asf`, `35_01.amc`, …).
    #[arg(long, value_name = "DIR", default_value = "data/cmu")]
    pub data: PathBuf,
    /// Where to write results and figures.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed of the initializations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Fewer iterations (for CI).
    #[arg(long)]
    pub quick: bool,
}

const METHODS: [Method; 4] = [Method::Ours, Method::Mp, Method::MpRefractory, Method::Sc];

pub(super) fn cmd_experiment(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    match o.name.as_str() {
        "primitives" => primitives(o, out),
        "denoise" | "multisubject" | "missing" | "sensitivity" => Err(Error::new(format!(
            "experiment {:?} is not implemented yet (issue 4); `primitives` is",
            o.name
        ))),
        other => Err(Error::new(format!(
            "experiment {other:?}: expected primitives, denoise, multisubject, missing or sensitivity"
        ))),
    }
}

/// Onsets of a primitive's activations at least half as strong as its
/// strongest, after merging onsets closer than a tenth of its length (a
/// smeared activation counts once).
fn occurrences(acts: &[crate::csv::Activation], p: usize, q: usize) -> usize {
    let mut onsets: Vec<(isize, f64)> = acts
        .iter()
        .filter(|a| a.primitive == p)
        .map(|a| (a.onset, a.strength))
        .collect();
    onsets.sort_by_key(|a| a.0);
    // Mass per cluster of nearby onsets.
    let gap = (q / 10).max(1) as isize;
    let mut clusters: Vec<f64> = Vec::new();
    let mut last = isize::MIN / 2;
    for (s, a) in onsets {
        if s - last > gap || clusters.is_empty() {
            clusters.push(0.0);
        }
        if let Some(c) = clusters.last_mut() {
            *c += a.abs();
        }
        last = s;
    }
    let top = clusters.iter().copied().fold(0.0, f64::max);
    clusters
        .iter()
        .filter(|&&c| c >= 0.5 * top && c > 0.0)
        .count()
}

fn primitives(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    let trial = o.data.join("35_01.amc");
    let (seqs, channels, pre) = load_training(
        std::slice::from_ref(&trial),
        Some(&o.data.join("35.asf")),
        InputFormat::Amc,
        Some(2),
    )?;
    let lengths = parse_lengths("auto", 2, &seqs[0], channels)?;
    let cycle = lengths[0];
    let frames = seqs[0].len() / channels;
    let cycles = frames as f64 / cycle as f64;
    let dir = o.out.join("primitives");
    std::fs::create_dir_all(&dir).map_err(|e| Error::file(&dir, format!("cannot create: {e}")))?;
    say(
        out,
        format!(
            "primitives: {} ({frames} frames, gait cycle {cycle} frames, {cycles:.1} cycles), 2-D PCA, P = 2 of lengths {lengths:?}",
            trial.display()
        ),
    )?;
    let iterations = if o.quick { 3 } else { 30 };
    // The four methods in parallel (each trains alone).
    let results: Vec<Result<(Method, crate::Dictionary, crate::train::TrainReport)>> =
        std::thread::scope(|scope| {
            let handles: Vec<_> = METHODS
                .iter()
                .map(|&m| {
                    let seqs = &seqs;
                    let lengths = lengths.clone();
                    scope.spawn(move || {
                        let options = TrainOptions {
                            lengths,
                            max_iterations: iterations,
                            seed: o.seed,
                            tolerance: 0.0,
                            ..Default::default()
                        };
                        let (dict, report) = if m == Method::Ours {
                            train(seqs, channels, &options, |_, _, _| {})?
                        } else {
                            train_baseline(seqs, channels, &options, m, |_, _, _| {})?
                        };
                        Ok((m, dict, report))
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(Error::new("a training thread panicked")))
                })
                .collect()
        });
    let mut summary = Vec::new();
    let mut curves = Vec::new();
    for r in results {
        let (method, mut dict, report) = r?;
        let name = method.name();
        let (acts, data_error) = if method == Method::Ours {
            let enc = crate::encode::encode(&dict, &seqs[0], None, 1.0)?;
            let acts = enc.nonzero(&dict);
            (acts, enc.certificate.objective)
        } else {
            encode_with_method(&dict, &seqs[0], None, method)?
        };
        // Which kept primitive is a cycle long (within 15%)?
        let cycle_long: Vec<usize> = (0..dict.lengths.len())
            .filter(|&p| (dict.lengths[p] as f64 - cycle as f64).abs() <= 0.15 * cycle as f64)
            .collect();
        let per_cycle: Vec<f64> = (0..dict.lengths.len())
            .map(|p| occurrences(&acts, p, dict.lengths[p]) as f64 / cycles)
            .collect();
        let method_dir = dir.join(name);
        if method == Method::Ours {
            write_training_report(&method_dir, &dict, &report, &seqs[0], 1.0, true)?;
        } else if method != Method::Sc {
            // The report shows the method's own activations.
            let dense = crate::stream::dense_activations(&dict, frames, &acts);
            crate::report::write_report(
                &method_dir,
                &dict,
                &report,
                &seqs[0],
                &dense,
                Some(crate::mocap::CMU_RATE),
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
            crate::csv::format_activations(&acts).as_bytes(),
        )?;
        curves.push(Series {
            label: name.to_string(),
            points: report
                .objective
                .iter()
                .enumerate()
                .map(|(k, &f)| ((k + 1) as f64, f / report.objective[0].max(1e-300)))
                .collect(),
            stems: false,
        });
        let line = if method == Method::Sc {
            format!(
                "{name:>14}: {} atoms of length 1 (no temporal structure); data error {data_error:.4e}; {:.1} s",
                report.kept, report.seconds
            )
        } else {
            format!(
                "{name:>14}: kept {} of lengths {:?}; cycle-long primitives {:?}; occurrences per cycle {:?}; data error {data_error:.4e}; {:.1} s",
                report.kept,
                report.lengths,
                cycle_long,
                per_cycle.iter().map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>(),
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
            "data_error": data_error,
            "objective": report.objective,
            "seconds": report.seconds,
        }));
    }
    write_file(
        &dir.join("objective.svg"),
        plot(
            "Training objective per iteration, relative to the first (Fig. 1 right)",
            "iteration",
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
