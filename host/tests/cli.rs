//! The real `stprim` binary: exit codes and messages as a shell sees them.

use std::process::Command;

fn stprim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_stprim"))
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("run stprim")
}

#[test]
fn help_lists_the_commands() {
    let out = stprim(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for cmd in ["encode", "export", "inspect", "synth"] {
        assert!(text.contains(cmd), "{text}");
    }
    let out = stprim(&["encode", "--help"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("--mask"));
}

#[test]
fn bundled_example_encodes() {
    let out = stprim(&[
        "encode",
        "--dict",
        "data/example/dict.json",
        "--input",
        "data/example/frames.csv",
        "--mask",
        "data/example/mask.csv",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["outcome"], "Converged");
    assert_eq!(v["frames"], 600);
    assert_eq!(v["masked_frames"], 30);
}

#[test]
fn usage_errors_exit_2_and_input_errors_exit_1() {
    let out = stprim(&["encode", "--dict"]);
    assert_eq!(out.status.code(), Some(2));
    let out = stprim(&[
        "encode",
        "--dict",
        "nope.json",
        "--input",
        "data/example/frames.csv",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("error: nope.json: cannot read"), "{err}");
    let out = stprim(&["inspect", "data/example/frames.csv"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("data/example/frames.csv: not a dictionary"),
        "{err}"
    );
}

#[test]
fn max_memory_bounds_the_batch_solve_and_is_checked() {
    let encode = |gib: &str| {
        stprim(&[
            "--max-memory",
            gib,
            "encode",
            "--dict",
            "data/example/dict.json",
            "--input",
            "data/example/frames.csv",
        ])
    };
    // The example needs a few MiB.
    assert!(encode("0.1").status.success());
    let out = encode("0.0001");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("data/example/frames.csv") && err.contains("over the limit of 0 MiB"),
        "{err}"
    );
    for bad in ["0", "-1", "nan"] {
        assert_eq!(encode(bad).status.code(), Some(2), "--max-memory {bad}");
    }
}

#[test]
fn train_writes_dictionary_and_report() {
    let dir = std::env::temp_dir().join(format!("stprim-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let dict = dir.join("walk.json");
    let report = dir.join("report");
    let out = stprim(&[
        "train",
        "--input",
        "data/cmu/35_01.amc",
        "--max-iters",
        "3",
        "--out",
        dict.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(v["iterations"], 3);
    let objective = v["objective"].as_array().unwrap();
    assert!(objective.windows(2).all(|w| w[1].as_f64() <= w[0].as_f64()));
    for f in [
        "index.html",
        "primitives.svg",
        "activations.svg",
        "reconstruction.svg",
        "objective.svg",
    ] {
        let text = std::fs::read_to_string(report.join(f)).unwrap();
        assert!(
            text.contains(if f.ends_with("html") { "<img" } else { "<svg" }),
            "{f}"
        );
    }
    // The dictionary stores the PCA: encode takes the raw AMC.
    let enc = stprim(&[
        "encode",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        "data/cmu/35_02.amc",
        "--json",
    ]);
    assert!(
        enc.status.success(),
        "{}",
        String::from_utf8_lossy(&enc.stderr)
    );
    let e: serde_json::Value = serde_json::from_slice(&enc.stdout).unwrap();
    assert_eq!(e["frames"], 406);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_reads_inputs_as_the_format_says_and_logs_each_iteration() {
    let dir = std::env::temp_dir().join(format!("stprim-format-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // An AMC file without its extension, its skeleton named by --asf.
    let motion = dir.join("walk.dat");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/../data/cmu/35_01.amc"),
        &motion,
    )
    .unwrap();
    let dict = dir.join("d.json");
    let args = |format: &str| {
        vec![
            "train".to_string(),
            "--input".into(),
            motion.to_str().unwrap().into(),
            "--format".into(),
            format.into(),
            "--asf".into(),
            "data/cmu/35.asf".into(),
            "--max-iters".into(),
            "2".into(),
            "--out".into(),
            dict.to_str().unwrap().into(),
        ]
    };
    let run = |format: &str| {
        let a = args(format);
        stprim(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let out = run("amc");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // Not a terminal: one plain line per iteration, no carriage returns.
    assert!(err.contains("iteration 1: objective"), "{err}");
    assert!(err.contains("iteration 2: objective"), "{err}");
    assert!(!err.contains('\r'), "{err}");
    // Read as CSV, the AMC text is not numbers: the error names the line.
    let out = run("csv");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("walk.dat:"), "{err}");
    // As BVH it is not a hierarchy.
    let out = run("bvh");
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("walk.dat"));
    let out = run("mp3");
    assert_eq!(
        out.status.code(),
        Some(2),
        "an unknown format is a usage error"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_live_stream_from_standard_input_ends_at_ctrl_c_with_its_summary() {
    use std::io::Write;
    use std::process::Stdio;
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let frames = std::fs::read_to_string(format!("{root}/data/example/frames.csv")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_stprim"))
        .args([
            "stream",
            "--dict",
            "data/example/dict.json",
            "--input",
            "-",
            "--json",
        ])
        .current_dir(root)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run stprim");
    let mut stdin = child.stdin.take().unwrap();
    // Half the frames, then Ctrl-C while more keep coming.
    let lines: Vec<&str> = frames.lines().collect();
    for line in &lines[..300] {
        writeln!(stdin, "{line}").unwrap();
    }
    stdin.flush().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(500));
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    if !sent.is_ok_and(|s| s.success()) {
        let _ = child.kill();
        let _ = child.wait();
        eprintln!("kill unavailable: Ctrl-C test skipped");
        return;
    }
    // The next line wakes the reader, which sees the interrupt.
    for line in &lines[300..310] {
        if writeln!(stdin, "{line}").is_err() {
            break;
        }
    }
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let summary: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    let frames = summary["summary"]["frames"].as_u64().unwrap();
    assert!((299..310).contains(&frames), "{summary}");
}

#[test]
fn frames_piped_into_standard_input_give_the_file_run_events() {
    use std::io::Write;
    use std::process::Stdio;
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let frames = std::fs::read(format!("{root}/data/example/frames.csv")).unwrap();
    let events = |out: &[u8]| -> Vec<String> {
        String::from_utf8_lossy(out)
            .lines()
            .filter(|l| l.starts_with("{\"event\""))
            .map(str::to_string)
            .collect()
    };
    let file = Command::new(env!("CARGO_BIN_EXE_stprim"))
        .args([
            "stream",
            "--dict",
            "data/example/dict.json",
            "--input",
            "data/example/frames.csv",
            "--no-batch",
        ])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(file.status.success());
    let expected = events(&file.stdout);
    assert!(!expected.is_empty());
    let mut child = Command::new(env!("CARGO_BIN_EXE_stprim"))
        .args(["stream", "--dict", "data/example/dict.json", "--input", "-"])
        .current_dir(root)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin.write_all(&frames).unwrap();
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(events(&out.stdout), expected);
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(
        summary.contains("live from standard input (0 bad lines"),
        "{summary}"
    );
}
