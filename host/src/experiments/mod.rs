//! The paper's experiments on real CMU data (SPEC §6), one module an
//! experiment, each writing JSON results and SVG figures under its own
//! folder of the output directory; [`reproduce`] runs them all and
//! [`reproduction`] renders `REPRODUCTION.md` from their results. The
//! [`demo`] is the smallest of them.

mod common;
pub mod demo;
mod denoise;
mod missing;
mod multisubject;
mod primitives;
pub mod reproduction;
mod sensitivity;

use crate::error::{say, write_file, Result};
use std::io::Write;
use std::path::PathBuf;

/// One of the paper's experiments, or the report of those already run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Experiment {
    /// The primitives of walking (Figs. 1-2).
    Primitives,
    /// Denoising (Figs. 3-4).
    Denoise,
    /// Several subjects (Fig. 5).
    Multisubject,
    /// Missing frames (Fig. 6).
    Missing,
    /// Sensitivity to η, P and the soft diagonal α (Fig. 7).
    Sensitivity,
    /// REPRODUCTION.md in the output directory, from the results already there.
    Report,
}

impl Experiment {
    /// The experiments `reproduce` runs, in order.
    pub const ALL: [Experiment; 5] = [
        Experiment::Primitives,
        Experiment::Denoise,
        Experiment::Multisubject,
        Experiment::Missing,
        Experiment::Sensitivity,
    ];

    /// Its name on the command line and its folder of results.
    pub fn name(self) -> &'static str {
        match self {
            Experiment::Primitives => "primitives",
            Experiment::Denoise => "denoise",
            Experiment::Multisubject => "multisubject",
            Experiment::Missing => "missing",
            Experiment::Sensitivity => "sensitivity",
            Experiment::Report => "report",
        }
    }
}

/// Where the experiments read and write, and how much they do.
#[derive(Debug, Clone, clap::Args)]
pub struct Settings {
    /// Directory of the CMU trials (`35.asf`, `35_01.amc`, …).
    #[arg(long, value_name = "DIR", default_value = "data/cmu")]
    pub data: PathBuf,
    /// Where to write results and figures.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed of the initializations and splits.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Random splits of the trials into training and test.
    #[arg(long, default_value_t = 10)]
    pub splits: usize,
    /// Fewer iterations, splits and settings (for CI).
    #[arg(long)]
    pub quick: bool,
}

/// Runs one experiment, saying what it wrote on `out`.
pub fn run(experiment: Experiment, o: &Settings, out: &mut dyn Write) -> Result<()> {
    match experiment {
        Experiment::Primitives => primitives::run(o, out),
        Experiment::Denoise => denoise::run(o, out),
        Experiment::Missing => missing::run(o, out),
        Experiment::Multisubject => multisubject::run(o, out),
        Experiment::Sensitivity => sensitivity::run(o, out),
        Experiment::Report => {
            let path = o.out.join("REPRODUCTION.md");
            write_file(&path, reproduction::render(&o.out)?.as_bytes())?;
            say(out, format!("report: {}", path.display()))
        }
    }
}

/// Every experiment in turn, with how long each took; the full run (not
/// `quick`) ends with `REPRODUCTION.md`.
pub fn reproduce(o: &Settings, out: &mut dyn Write) -> Result<()> {
    let start = std::time::Instant::now();
    for experiment in Experiment::ALL {
        let step = std::time::Instant::now();
        run(experiment, o, out)?;
        say(
            out,
            format!(
                "reproduce: {} took {:.1} s",
                experiment.name(),
                step.elapsed().as_secs_f64()
            ),
        )?;
    }
    if !o.quick {
        let path = o.out.join("REPRODUCTION.md");
        write_file(&path, reproduction::render(&o.out)?.as_bytes())?;
        say(out, format!("reproduce: {}", path.display()))?;
    }
    say(
        out,
        format!(
            "reproduce: all experiments in {:.1} s; results under {}",
            start.elapsed().as_secs_f64(),
            o.out.display()
        ),
    )
}
