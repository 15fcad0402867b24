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

/// The shell commands of a Markdown text: every line of its ```sh blocks
/// (indented ones too).
fn shell_commands(markdown: &str) -> Vec<String> {
    let mut commands = Vec::new();
    let mut inside = false;
    for line in markdown.lines() {
        let line = line.trim();
        if line.starts_with("```") {
            inside = !inside && line == "```sh";
            continue;
        }
        if inside && !line.is_empty() && !line.starts_with('#') {
            commands.push(line.to_string());
        }
    }
    commands
}

/// A small recording of a 20-frame motif six times with gaps and noise, as
/// CSV with a header: what the "your own data" steps take as a user's.
fn made_up_recording(seed: u64) -> String {
    let mut state = seed;
    let mut uniform = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut text = String::from("x,y,z\n");
    for _ in 0..6 {
        let gap = 3 + (uniform() * 12.0) as usize;
        let motif = (0..20).map(|k| {
            let t = k as f64 / 19.0;
            let taper = (std::f64::consts::PI * t).sin();
            [
                2.0 * (2.0 * std::f64::consts::PI * t).sin() * taper * taper,
                2.0 * (3.0 * std::f64::consts::PI * t).cos() * taper,
                4.0 * (t - 0.5) * taper,
            ]
        });
        for frame in std::iter::repeat_n([0.0; 3], gap).chain(motif) {
            let noisy: Vec<String> = frame
                .iter()
                .map(|v| format!("{:.5}", v + 0.1 * (uniform() - 0.5)))
                .collect();
            text += &(noisy.join(",") + "\n");
        }
    }
    text
}

#[test]
fn every_readme_command_runs_as_written_or_is_run_by_a_named_test() {
    let root = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let commands = shell_commands(&readme);
    assert!(commands.len() >= 10, "{commands:?}");
    // What cannot run here as written (a sensor, a serial adapter, the
    // whole test suite, a 30 s training), and the test that runs it.
    let covered: &[(&str, &str, &str)] = &[
        (
            "cargo run --release -p stprim -- demo",
            "tests/tests/stream_cmu.rs",
            "fn demo_dictionary",
        ),
        ("./ci.sh", ".ci/run", "./ci.sh"),
        (
            "my-sensor | ",
            "host/tests/cli.rs",
            "fn frames_piped_into_standard_input_give_the_file_run_events",
        ),
        (
            "stprim stream --dict primitives.json --port",
            "tests/tests/live.rs",
            "fn a_serial_port_at_120_hz_gives_the_file_run_events",
        ),
        (
            "stprim stream --dict D.json --port",
            "tests/tests/live.rs",
            "fn replay_drives_the_host_device_over_a_pty",
        ),
        (
            "stprim replay --port",
            "tests/tests/live.rs",
            "fn replay_drives_the_host_device_over_a_pty",
        ),
    ];
    let dir = std::env::temp_dir().join(format!("stprim-readme-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::os::unix::fs::symlink(root.join("data"), dir.join("data")).unwrap();
    std::fs::write(dir.join("recording.csv"), made_up_recording(1)).unwrap();
    std::fs::write(dir.join("other.csv"), made_up_recording(2)).unwrap();
    let mut ran = 0;
    for command in &commands {
        if let Some((_, file, needle)) = covered.iter().find(|c| command.starts_with(c.0)) {
            let text = std::fs::read_to_string(root.join(file)).unwrap();
            assert!(
                text.contains(needle),
                "{command}: {file} no longer has {needle}"
            );
            continue;
        }
        let (input, command_line) = match command.split_once(" | ") {
            Some((left, right)) => {
                let file = left.strip_prefix("cat ").expect("only `cat FILE |` pipes");
                (Some(std::fs::read(dir.join(file)).unwrap()), right)
            }
            None => (None, command.as_str()),
        };
        let args = command_line
            .strip_prefix("cargo run --release -p stprim -- ")
            .or_else(|| command_line.strip_prefix("stprim "))
            .unwrap_or_else(|| panic!("not a stprim command, and no test named for it: {command}"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_stprim"))
            .args(args.split_whitespace())
            .current_dir(&dir)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut stdin = child.stdin.take().unwrap();
        if let Some(bytes) = input {
            use std::io::Write;
            stdin.write_all(&bytes).unwrap();
        }
        drop(stdin);
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{command}\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        ran += 1;
    }
    assert!(ran >= 8, "ran {ran} of {}", commands.len());
    // The worked example says what it finds: the nine occurrences, each 2
    // to 3 frames (to the hundredth) after its true onset.
    let truth = std::fs::read_to_string(root.join("data/example/truth.csv")).unwrap();
    let found = std::fs::read_to_string(dir.join("example-occurrences.csv")).unwrap();
    let onsets = |text: &str| -> Vec<(usize, f64)> {
        text.lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[0].parse().unwrap(), f[1].parse().unwrap())
            })
            .collect()
    };
    let (truth, found) = (onsets(&truth), onsets(&found));
    assert_eq!(found.len(), truth.len(), "{found:?}");
    for (p, s) in &truth {
        assert!(
            found
                .iter()
                .any(|(q, t)| q == p && (1.995..=3.149).contains(&(t - s))),
            "true onset {s} of primitive {p} not found: {found:?}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
