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
    /// Directory of the CMU trials (`35.asf`, `35_01.amc`, …); where the
    /// working directory has no `data/cmu`, the repository's bundled
    /// trials.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_DATA)]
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
    /// Compare each experiment's results.json with the one under DIR (a
    /// committed run, e.g. docs/reproduction-quick with --quick): every
    /// number within --check-tolerance, timings aside; an error names each
    /// difference.
    #[arg(long, value_name = "DIR")]
    pub check: Option<PathBuf>,
    /// Relative tolerance of --check.
    #[arg(long, value_name = "REL", default_value_t = 1e-6)]
    pub check_tolerance: f64,
}

/// `--data`'s default, relative to the working directory.
const DEFAULT_DATA: &str = "data/cmu";

impl Settings {
    /// These settings with `--data` resolved: the default `data/cmu`, where
    /// the working directory has none, is the repository's bundled trials.
    /// An error, before any work, when the directory holds no CMU skeleton
    /// (`35.asf`), saying where to point `--data`.
    fn with_data_resolved(&self, experiment: Experiment) -> Result<Settings> {
        let mut o = self.clone();
        if experiment == Experiment::Report {
            return Ok(o);
        }
        if o.data == std::path::Path::new(DEFAULT_DATA) && !o.data.is_dir() {
            o.data = demo::bundled_cmu();
        }
        let skeleton = o.data.join("35.asf");
        if !skeleton.is_file() {
            return Err(crate::error::Error::new(format!(
                "{}: no CMU trials there ({} is missing): point --data at the directory of \
                 the CMU trials (data/cmu of the stprim repository holds the bundled ones)",
                o.data.display(),
                skeleton.display()
            )));
        }
        Ok(o)
    }
}

/// Runs one experiment, saying what it wrote on `out` (and, with
/// `--check`, whether its results are the expected ones).
pub fn run(experiment: Experiment, o: &Settings, out: &mut dyn Write) -> Result<()> {
    let o = &o.with_data_resolved(experiment)?;
    run_only(experiment, o, out)?;
    match (&o.check, experiment) {
        (_, Experiment::Report) | (None, _) => Ok(()),
        (Some(expected), _) => {
            let name = experiment.name();
            let differences = compare_results(
                &o.out.join(name).join("results.json"),
                &expected.join(name).join("results.json"),
                o.check_tolerance,
            )?;
            if differences.is_empty() {
                return say(
                    out,
                    format!("check: {name} agrees with {}", expected.display()),
                );
            }
            let shown: Vec<&str> = differences.iter().take(20).map(String::as_str).collect();
            Err(crate::error::Error::new(format!(
                "check: {name}: {} of its numbers differ from {} by more than {} relative:\n  {}",
                differences.len(),
                expected.join(name).join("results.json").display(),
                o.check_tolerance,
                shown.join("\n  ")
            )))
        }
    }
}

/// Keys that hold timings, not results.
const TIMINGS: [&str; 1] = ["seconds"];

/// Where two results.json files differ: numbers beyond `tolerance`
/// (relative, with 1e-12 absolute for zeros), other values that are not
/// equal (paths by their file names), keys only one has; timings aside.
pub fn compare_results(
    actual: &std::path::Path,
    expected: &std::path::Path,
    tolerance: f64,
) -> Result<Vec<String>> {
    let read = |path: &std::path::Path| -> Result<serde_json::Value> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| crate::error::Error::new(format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| crate::error::Error::new(format!("{}: {e}", path.display())))
    };
    let mut differences = Vec::new();
    walk(
        &read(actual)?,
        &read(expected)?,
        "",
        tolerance,
        &mut differences,
    );
    Ok(differences)
}

fn walk(a: &serde_json::Value, e: &serde_json::Value, at: &str, tol: f64, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, e) {
        (Value::Object(a), Value::Object(e)) => {
            for (key, ev) in e {
                if TIMINGS.contains(&key.as_str()) {
                    continue;
                }
                match a.get(key) {
                    Some(av) => walk(av, ev, &format!("{at}.{key}"), tol, out),
                    None => out.push(format!("{at}.{key}: missing")),
                }
            }
            for key in a.keys().filter(|k| !e.contains_key(*k)) {
                out.push(format!("{at}.{key}: not expected"));
            }
        }
        (Value::Array(a), Value::Array(e)) if a.len() == e.len() => {
            for (k, (av, ev)) in a.iter().zip(e).enumerate() {
                walk(av, ev, &format!("{at}[{k}]"), tol, out);
            }
        }
        (Value::Number(a), Value::Number(e)) => {
            let (x, y) = (
                a.as_f64().unwrap_or(f64::NAN),
                e.as_f64().unwrap_or(f64::NAN),
            );
            // NaN on either side differs.
            let within = (x - y).abs() <= tol * y.abs() + 1e-12;
            if !within {
                out.push(format!("{at}: {x} (expected {y})"));
            }
        }
        _ if a == e => {}
        // Input paths depend on where the run was started: their file names
        // must agree.
        (Value::String(x), Value::String(y))
            if x.contains('/')
                && y.contains('/')
                && std::path::Path::new(x).file_name() == std::path::Path::new(y).file_name() => {}
        _ => out.push(format!("{at}: {a} (expected {e})")),
    }
}

fn run_only(experiment: Experiment, o: &Settings, out: &mut dyn Write) -> Result<()> {
    match experiment {
        Experiment::Primitives => primitives::run(o, out),
        Experiment::Denoise => denoise::run(o, out),
        Experiment::Missing => missing::run(o, out),
        Experiment::Multisubject => multisubject::run(o, out),
        Experiment::Sensitivity => sensitivity::run(o, out),
        Experiment::Report => {
            let path = o.out.join("REPRODUCTION.md");
            write_file(&path, reproduction::render(&o.out, o.quick)?.as_bytes())?;
            say(out, format!("report: {}", path.display()))
        }
    }
}

/// Every experiment in turn, with how long each took, then
/// `REPRODUCTION.md` (marked as a quick run's with `quick`).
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
    let path = o.out.join("REPRODUCTION.md");
    write_file(&path, reproduction::render(&o.out, o.quick)?.as_bytes())?;
    say(out, format!("reproduce: {}", path.display()))?;
    say(
        out,
        format!(
            "reproduce: all experiments in {:.1} s; results under {}",
            start.elapsed().as_secs_f64(),
            o.out.display()
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::compare_results;

    #[test]
    fn results_compare_number_by_number_with_timings_aside() {
        let dir = std::env::temp_dir().join(format!("stprim-compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, text: &str| {
            let path = dir.join(name);
            std::fs::write(&path, text).unwrap();
            path
        };
        let expected = write(
            "e.json",
            r#"{"runs":[{"e":1.0,"m":"ours","seconds":3.0}],"n":10}"#,
        );
        let same = write(
            "a.json",
            r#"{"runs":[{"e":1.0000001,"m":"ours","seconds":9.0}],"n":10}"#,
        );
        assert!(compare_results(&same, &expected, 1e-6).unwrap().is_empty());
        let moved = write(
            "b.json",
            r#"{"runs":[{"e":1.00001,"m":"mp"}],"n":10,"x":1}"#,
        );
        let d = compare_results(&moved, &expected, 1e-6).unwrap();
        assert_eq!(d.len(), 3, "{d:?}");
        assert!(d[0].starts_with(".runs[0].e: 1.00001"), "{d:?}");
        assert!(d[1].starts_with(".runs[0].m"), "{d:?}");
        assert_eq!(d[2], ".x: not expected");
        assert!(compare_results(&dir.join("none.json"), &expected, 1e-6)
            .unwrap_err()
            .to_string()
            .contains("none.json"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
