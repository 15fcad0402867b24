//! Issue 4: the committed full run (`docs/reproduction/`, every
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
