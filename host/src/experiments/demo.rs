//! The demo: two primitives (a gait cycle long, and 50 % longer) trained on
//! bundled CMU walking (trial 35_01, 2-D PCA), the held-out trial 35_02
//! encoded through the stored PCA, and what came of it.

use crate::error::{write_file, Error, Result};
use crate::infer::encode::{encode, occurrences};
use crate::io::csv::format_activations;
use crate::io::input::{read_input, InputFormat};
use crate::learn::data::{load_training, TrainingData};
use crate::learn::lengths::cycle_lengths;
use crate::learn::train::{train, TrainOptions};
use crate::report::{write_report, View};
use std::path::{Path, PathBuf};
use stprim_core::solver::Outcome;

/// The trials the demo uses.
#[derive(Debug, Clone)]
pub struct Demo {
    /// The training trial (AMC, its ASF beside it).
    pub train: PathBuf,
    /// The held-out trial.
    pub test: PathBuf,
}

/// What a primitive did on the held-out trial.
#[derive(Debug, Clone)]
pub struct OnTest {
    /// Its length in frames.
    pub length: usize,
    /// The total of its activations.
    pub total: f64,
    /// Its occurrences (activations within a tenth of its length grouped)
    /// of strength at least 0.5: onset and strength.
    pub strong: Vec<(isize, f64)>,
}

/// What the demo did and wrote.
#[derive(Debug, Clone)]
pub struct DemoRun {
    /// The lengths training started from.
    pub start: Vec<usize>,
    /// The lengths of the primitives kept.
    pub kept: Vec<usize>,
    /// Frames of the held-out trial.
    pub frames: usize,
    /// Each kept primitive on it.
    pub on_test: Vec<OnTest>,
    /// The held-out trial's objective and how its solve ended.
    pub objective: f64,
    /// How the held-out solve ended.
    pub outcome: Outcome,
    /// The dictionary written.
    pub dictionary: PathBuf,
    /// The held-out activations written.
    pub activations: PathBuf,
    /// The training report's folder.
    pub report: PathBuf,
}

/// `data/cmu` of the repository this binary was built from, where it is
/// still there, else `data/cmu` of the working directory.
pub fn bundled_cmu() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("data/cmu");
    if root.is_dir() {
        root
    } else {
        PathBuf::from("data/cmu")
    }
}

impl Demo {
    /// The bundled trials: `data/cmu` of this repository, else of the
    /// working directory.
    pub fn bundled() -> Demo {
        let root = bundled_cmu();
        Demo {
            train: root.join("35_01.amc"),
            test: root.join("35_02.amc"),
        }
    }

    /// Trains (`progress` after every iteration), encodes the held-out
    /// trial, and writes the dictionary, the activations and the report
    /// into `out_dir`.
    pub fn run(&self, out_dir: &Path, progress: impl FnMut(usize, f64, usize)) -> Result<DemoRun> {
        std::fs::create_dir_all(out_dir)
            .map_err(|e| Error::file(out_dir, format!("cannot create: {e}")))?;
        let TrainingData {
            sequences: seqs,
            channels,
            preprocessing: pre,
            ..
        } = load_training(
            std::slice::from_ref(&self.train),
            None,
            InputFormat::Auto,
            Some(2),
        )?;
        let start = cycle_lengths(&seqs[0], channels, 2);
        let options = TrainOptions {
            lengths: start.clone(),
            max_iterations: 40,
            ..Default::default()
        };
        let (mut dict, report) = train(&seqs, channels, &options, progress)?;
        let report_dir = out_dir.join("report");
        dict.preprocessing = pre;
        let dict_path = out_dir.join("walk.json");
        write_file(&dict_path, dict.to_json().as_bytes())?;
        // Held-out trial: raw 59-channel frames through the stored PCA.
        let test = read_input(&self.test, &[59])?;
        let v = dict
            .preprocessing
            .as_ref()
            .map(|p| p.project(&test.values, dict.channels))
            .unwrap_or_default();
        let enc = encode(&dict, &v, None, 1.3)?;
        // The report shows the held-out trial, as the summary does.
        let name = self
            .test
            .file_stem()
            .map_or("the held-out trial".into(), |n| {
                format!("held-out {}", n.to_string_lossy())
            });
        write_report(
            &report_dir,
            &dict,
            &report,
            &View {
                name,
                frames: &v,
                activations: &enc.activations,
                objective: enc.certificate.objective,
                delta: 1.3,
            },
            Some(crate::io::mocap::CMU_RATE),
        )?;
        let acts = enc.nonzero(&dict);
        let acts_path = out_dir.join("35_02-activations.csv");
        write_file(&acts_path, format_activations(&acts).as_bytes())?;
        let on_test = (0..dict.lengths.len())
            .map(|p| {
                let mine: Vec<_> = acts.iter().filter(|a| a.primitive == p).cloned().collect();
                OnTest {
                    length: dict.lengths[p],
                    total: mine.iter().map(|a| a.strength).sum(),
                    strong: occurrences(&mine, (dict.lengths[p] / 10).max(1) as isize)
                        .iter()
                        .filter(|a| a.strength >= 0.5)
                        .map(|a| (a.onset, a.strength))
                        .collect(),
                }
            })
            .collect();
        Ok(DemoRun {
            start,
            kept: report.lengths,
            frames: v.len() / dict.channels,
            on_test,
            objective: enc.certificate.objective,
            outcome: enc.certificate.outcome,
            dictionary: dict_path,
            activations: acts_path,
            report: report_dir,
        })
    }
}
