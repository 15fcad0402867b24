//! The README's commands as a reader runs them, from a directory laid out
//! as the repository (its `data/`, and a user's `recording.csv` and
//! `other.csv`): every line of its `sh` blocks (`cargo run … -p stprim --
//! …` or `stprim …`, indented ones too) runs as written and exits 0, or is
//! run by the test it names where it needs a sensor or a serial adapter;
//! a block's output shows the lines of the `text` block after it, timings
//! aside; the worked example finds the occurrences it says it finds.
//!
//! One test in this file, as it changes the working directory (the
//! commands' paths are relative to the repository's root).

use stprim_tests::{repo, run_cli, temp_dir};

const PREFIXES: [&str; 2] = ["cargo run --release -p stprim -- ", "stprim "];

/// What cannot run here as written (a sensor, a serial adapter, the whole
/// test suite), and the file and function of the test that runs it.
const COVERED: [(&str, &str, &str); 5] = [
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

/// A fenced block of the README (indented in a list too): its language,
/// its lines, and the line numbers of its opening and closing fences.
struct Block {
    language: String,
    lines: Vec<String>,
    opens: usize,
    closes: usize,
}

fn blocks(readme: &str) -> Vec<Block> {
    let mut out = Vec::new();
    let mut open: Option<Block> = None;
    for (n, line) in readme.lines().enumerate() {
        let line = line.trim();
        match (&mut open, line.strip_prefix("```")) {
            (None, Some(language)) => {
                open = Some(Block {
                    language: language.to_string(),
                    lines: Vec::new(),
                    opens: n,
                    closes: n,
                })
            }
            (Some(block), Some(_)) => {
                block.closes = n;
                out.extend(open.take());
            }
            (Some(block), None) => block.lines.push(line.to_string()),
            (None, None) => {}
        }
    }
    out
}

/// A line with its timings (a number before `s` or `frames/s`) replaced by
/// `#`, and cut at an ellipsis.
fn without_timings(line: &str) -> String {
    let line = line.split('…').next().unwrap_or("");
    let tokens: Vec<&str> = line.split(' ').collect();
    let timing = |i: usize| {
        tokens[i].parse::<f64>().is_ok()
            && tokens
                .get(i + 1)
                .is_some_and(|u| matches!(u.trim_end_matches([';', ',']), "s" | "frames/s"))
    };
    (0..tokens.len())
        .map(|i| if timing(i) { "#" } else { tokens[i] })
        .collect::<Vec<_>>()
        .join(" ")
}

/// Runs one README line (the arguments after one of [`PREFIXES`]); a pipe from
/// `cat FILE` becomes a FIFO the file is written into, the same live input
/// path as standard input. Returns stdout and stderr.
fn run(line: &str, dir: &std::path::Path) -> String {
    let (source, command) = match line.split_once(" | ") {
        Some((cat, command)) => (cat.strip_prefix("cat ").map(str::to_string), command),
        None => (None, line),
    };
    let args: Vec<String> = PREFIXES
        .iter()
        .find_map(|prefix| command.strip_prefix(prefix))
        .unwrap_or_else(|| panic!("not a stprim command, and no test named for it: {line}"))
        .split_whitespace()
        .map(str::to_string)
        .collect();
    let mut args: Vec<&str> = args.iter().map(String::as_str).collect();
    let writer = source.map(|file| {
        let fifo = dir.join("pipe");
        let _ = std::fs::remove_file(&fifo);
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        assert!(made.is_ok_and(|s| s.success()), "mkfifo {}", fifo.display());
        let at = args
            .iter()
            .position(|&a| a == "-")
            .expect("a pipe into --input -");
        let path = fifo.to_str().unwrap().to_string();
        let to = fifo.clone();
        let thread = std::thread::spawn(move || {
            let bytes = std::fs::read(&file).unwrap();
            std::fs::write(&to, bytes).unwrap();
        });
        (at, path, thread)
    });
    let fifo_path;
    if let Some((at, path, _)) = &writer {
        fifo_path = path.clone();
        args[*at] = &fifo_path;
    }
    let (code, out, err) = run_cli(&args);
    if let Some((_, _, thread)) = writer {
        thread.join().unwrap();
    }
    assert_eq!(code, 0, "{line}: {err}");
    out + &err
}

#[test]
fn every_readme_command_runs_and_the_worked_example_prints_what_it_shows() {
    let readme = std::fs::read_to_string(repo("README.md")).unwrap();
    let dir = temp_dir("readme");
    std::os::unix::fs::symlink(repo("data"), dir.join("data")).unwrap();
    std::fs::write(dir.join("recording.csv"), made_up_recording(1)).unwrap();
    std::fs::write(dir.join("other.csv"), made_up_recording(2)).unwrap();
    std::env::set_current_dir(&dir).unwrap();
    let blocks = blocks(&readme);
    let mut ran = 0;
    for (k, block) in blocks.iter().enumerate() {
        if block.language != "sh" {
            continue;
        }
        let mut printed = String::new();
        for line in &block.lines {
            if let Some((_, file, needle)) = COVERED.iter().find(|c| line.starts_with(c.0)) {
                let text = std::fs::read_to_string(repo(file)).unwrap();
                assert!(
                    text.contains(needle),
                    "{line}: {file} no longer has {needle}"
                );
                continue;
            }
            printed += &run(line, &dir);
            ran += 1;
        }
        // A `text` block after a blank line is what the commands print.
        let Some(shown) = blocks.get(k + 1) else {
            continue;
        };
        if shown.language == "text" && shown.opens == block.closes + 2 {
            let printed: Vec<String> = printed.lines().map(without_timings).collect();
            for expected in shown.lines.iter().map(|l| without_timings(l)) {
                assert!(
                    printed.iter().any(|p| p.starts_with(&expected)),
                    "the README shows\n  {expected}\nafter {:?}; printed:\n{}",
                    block.lines,
                    printed.join("\n")
                );
            }
        }
    }
    assert!(ran >= 10, "{ran} README commands found");
    // The worked example says what it finds: the nine occurrences, each 2
    // to 3 frames (to the hundredth) after its true onset.
    let truth = std::fs::read_to_string(repo("data/example/truth.csv")).unwrap();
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
