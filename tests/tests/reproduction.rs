//! The committed full run (`docs/reproduction/`, every
//! experiment's `results.json`) and `docs/REPRODUCTION.md` agree — the
//! document is regenerated from the committed results and must come out
//! the same, so a number in the text cannot drift from the data under it.

use std::path::{Path, PathBuf};
use stprim_tests::{run_cli, temp_dir};

fn docs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs")
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn reproduction_md_is_what_the_committed_results_give() {
    let results = docs().join("reproduction");
    let committed = std::fs::read_to_string(docs().join("REPRODUCTION.md")).unwrap();
    let dir = temp_dir("reproduction");
    copy_tree(&results, &dir);
    let (code, out, err) = run_cli(&["experiment", "report", "--out", dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    let regenerated = std::fs::read_to_string(dir.join("REPRODUCTION.md")).unwrap();
    assert!(
        regenerated == committed,
        "docs/REPRODUCTION.md differs from what docs/reproduction/*/results.json give: \
         regenerate with `stprim experiment report --out docs/reproduction` and copy it"
    );
    // A full run, not the quick one.
    let denoise: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(results.join("denoise/results.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(denoise["splits"], 10);
}

/// The trials the data section says a run used.
fn trials_listed(report: &str) -> Vec<String> {
    let line = report
        .lines()
        .find(|l| l.contains("The trials this run used: "))
        .expect("the data section lists the trials used");
    let list = line.split("The trials this run used: ").nth(1).unwrap();
    list.trim_end_matches('.')
        .split(", ")
        .map(str::to_string)
        .collect()
}

#[test]
fn a_quick_runs_report_says_so_and_lists_only_the_trials_it_used() {
    let dir = temp_dir("reproduction-quick-report");
    copy_tree(&docs().join("reproduction-quick"), &dir);
    let (code, out, err) = run_cli(&[
        "experiment",
        "report",
        "--quick",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let report = std::fs::read_to_string(dir.join("REPRODUCTION.md")).unwrap();
    assert!(report.contains("**A quick run**"), "{report}");
    let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cmu");
    let trials = trials_listed(&report);
    assert!(trials.len() >= 3, "{trials:?}");
    for trial in &trials {
        assert!(
            bundled.join(format!("{trial}.amc")).is_file(),
            "{trial} is listed but not bundled"
        );
    }
    // The full run's document is not marked quick.
    let full = std::fs::read_to_string(docs().join("REPRODUCTION.md")).unwrap();
    assert!(!full.contains("**A quick run**"));
    assert!(trials_listed(&full).len() > trials.len());
}

#[test]
fn experiments_find_the_bundled_trials_or_say_where_to_point_data() {
    // The tests run in `tests/`, which has no `data/cmu`: the default is the
    // repository's bundled trials.
    assert!(!Path::new("data/cmu").exists());
    let dir = temp_dir("experiment-default-data");
    let (code, out, err) = run_cli(&[
        "experiment",
        "primitives",
        "--quick",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(dir.join("primitives/results.json").is_file());
    let missing = dir.join("no-such-trials");
    let (code, _, err) = run_cli(&[
        "experiment",
        "denoise",
        "--quick",
        "--data",
        missing.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains(&*missing.to_string_lossy()) && err.contains("point --data at"),
        "{err}"
    );
}
