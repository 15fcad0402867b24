//! `stprim demo`: trains on bundled CMU walking, encodes the held-out
//! trial and says what was learned.

use super::{say, train::Progress};
use crate::error::Result;
use crate::experiments::demo::Demo;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub(super) struct Args {
    /// Where to write the dictionary and the activations.
    #[arg(long, value_name = "DIR", default_value = "demo-out")]
    pub out_dir: PathBuf,
}

pub(super) fn run(out_dir: &Path, out: &mut dyn Write, err: &mut dyn Write) -> Result<()> {
    let demo = Demo::bundled();
    say(
        out,
        format!(
            "training on {} (2-D PCA, 2 primitives: a cycle long and 50% longer) …",
            demo.train.display()
        ),
    )?;
    let mut progress = Progress::new(40, err);
    let run = demo.run(out_dir, |k, f, alive| progress.iteration(k, f, alive));
    progress.finish();
    let run = run?;
    let rate = crate::io::mocap::CMU_RATE;
    let mut s = format!(
        "started with lengths {:?} frames; kept {} primitive(s): {}\n",
        run.start,
        run.kept.len(),
        run.kept
            .iter()
            .map(|&q| format!("{q} frames ({:.2} s)", q as f64 / rate))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let frames = run.frames;
    for (p, on) in run.on_test.iter().enumerate() {
        let strong: Vec<String> = on
            .strong
            .iter()
            .map(|(onset, strength)| format!("{onset} ({strength:.2})"))
            .collect();
        let cycles = frames as f64 / on.length as f64;
        s += &format!(
            "held-out 35_02 ({frames} frames, {cycles:.1} cycles of primitive {p}): total activation {:.2} \
             ({:.2} per cycle); occurrences of strength ≥ 0.5 at frames {}\n",
            on.total,
            on.total / cycles,
            strong.join(", ")
        );
    }
    s += &format!(
        "objective on 35_02: {:.4e} ({:?}); dictionary {}, activations {}\nreport: open {} in a browser",
        run.objective,
        run.outcome,
        run.dictionary.display(),
        run.activations.display(),
        run.report.join("index.html").display()
    );
    say(out, s)
}
