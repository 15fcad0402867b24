//! `stprim demo`: trains on bundled CMU walking, encodes the held-out
//! trial and says what was learned.

use super::{say, train::Progress};
use crate::error::{write_file, Error, Result};
use crate::infer::encode::encode;
use crate::io::csv::format_activations;
use crate::io::input::{load_training, read_input, InputFormat, TrainingData};
use crate::learn::train::cycle_lengths;
use crate::report::write_training_report;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub(super) struct Args {
    /// Where to write the dictionary and the activations.
    #[arg(long, value_name = "DIR", default_value = "demo-out")]
    pub out_dir: PathBuf,
}

pub(super) fn run(out_dir: &Path, out: &mut dyn Write, err: &mut dyn Write) -> Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("data/cmu");
    let root = if root.is_dir() {
        root
    } else {
        PathBuf::from("data/cmu")
    };
    let train_path = root.join("35_01.amc");
    let test_path = root.join("35_02.amc");
    std::fs::create_dir_all(out_dir)
        .map_err(|e| Error::file(out_dir, format!("cannot create: {e}")))?;
    say(
        out,
        format!(
            "training on {} (2-D PCA, 2 primitives: a cycle long and 50% longer) …",
            train_path.display()
        ),
    )?;
    let TrainingData {
        sequences: seqs,
        channels,
        preprocessing: pre,
        ..
    } = load_training(
        std::slice::from_ref(&train_path),
        None,
        InputFormat::Auto,
        Some(2),
    )?;
    let lengths = cycle_lengths(&seqs[0], channels, 2);
    let options = crate::learn::train::TrainOptions {
        lengths: lengths.clone(),
        max_iterations: 40,
        ..Default::default()
    };
    let mut progress = Progress::new(options.max_iterations, err);
    let (mut dict, report) =
        crate::learn::train::train(&seqs, channels, &options, |k, f, alive| {
            progress.iteration(k, f, alive)
        })?;
    progress.finish();
    let report_dir = out_dir.join("report");
    write_training_report(&report_dir, &dict, &report, &seqs[0], options.delta, true)?;
    dict.preprocessing = pre;
    let dict_path = out_dir.join("walk.json");
    write_file(&dict_path, dict.to_json().as_bytes())?;
    let rate = crate::io::mocap::CMU_RATE;
    let mut s = format!(
        "started with lengths {:?} frames; kept {} primitive(s): {}\n",
        lengths,
        report.kept,
        report
            .lengths
            .iter()
            .map(|&q| format!("{q} frames ({:.2} s)", q as f64 / rate))
            .collect::<Vec<_>>()
            .join(", ")
    );
    // Held-out trial: raw 59-channel frames through the stored PCA.
    let test = read_input(&test_path, &[59])?;
    let v = dict
        .preprocessing
        .as_ref()
        .map(|p| p.project(&test.values, dict.channels))
        .unwrap_or_default();
    let enc = encode(&dict, &v, None, 1.3)?;
    let acts = enc.nonzero(&dict);
    let acts_path = out_dir.join("35_02-activations.csv");
    write_file(&acts_path, format_activations(&acts).as_bytes())?;
    let frames = v.len() / dict.channels;
    for p in 0..dict.lengths.len() {
        // Smeared activations grouped into occurrences (within a tenth of
        // the primitive's length).
        let mine: Vec<_> = acts.iter().filter(|a| a.primitive == p).cloned().collect();
        let strong: Vec<String> =
            crate::infer::encode::occurrences(&mine, (dict.lengths[p] / 10).max(1) as isize)
                .iter()
                .filter(|a| a.strength >= 0.5)
                .map(|a| format!("{} ({:.2})", a.onset, a.strength))
                .collect();
        let total: f64 = acts
            .iter()
            .filter(|a| a.primitive == p)
            .map(|a| a.strength)
            .sum();
        let cycles = frames as f64 / dict.lengths[p] as f64;
        s += &format!(
            "held-out 35_02 ({frames} frames, {cycles:.1} cycles of primitive {p}): total activation {total:.2} \
             ({:.2} per cycle); occurrences of strength ≥ 0.5 at frames {}\n",
            total / cycles,
            strong.join(", ")
        );
    }
    s += &format!(
        "objective on 35_02: {:.4e} ({:?}); dictionary {}, activations {}\nreport: open {} in a browser",
        enc.certificate.objective,
        enc.certificate.outcome,
        dict_path.display(),
        acts_path.display(),
        report_dir.join("index.html").display()
    );
    say(out, s)
}
