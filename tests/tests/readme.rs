//! The README's commands as a reader runs them, from a directory laid out
//! as the repository (its `data/`): every `cargo run … -p stprim -- …`
//! line of its `sh` blocks runs as written and exits 0, and the worked
//! example prints the lines the README shows after it, timings aside.
//!
//! One test in this file, as it changes the working directory (the
//! commands' paths are relative to the repository's root).

use stprim_tests::{repo, run_cli, temp_dir};

const PREFIX: &str = "cargo run --release -p stprim -- ";

/// A top-level fenced block of the README: its language, its lines, and
/// the line numbers of its opening and closing fences.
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

/// Runs one README line (the arguments after [`PREFIX`]); a pipe from
/// `cat FILE` becomes a FIFO the file is written into, the same live input
/// path as standard input. Returns stdout and stderr.
fn run(line: &str, dir: &std::path::Path) -> String {
    let (source, command) = match line.split_once(" | ") {
        Some((cat, command)) => (cat.strip_prefix("cat ").map(str::to_string), command),
        None => (None, line),
    };
    let args: Vec<String> = command
        .strip_prefix(PREFIX)
        .unwrap_or_else(|| panic!("not a stprim command: {line}"))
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
    std::env::set_current_dir(&dir).unwrap();
    let blocks = blocks(&readme);
    let mut ran = 0;
    for (k, block) in blocks.iter().enumerate() {
        if block.language != "sh" {
            continue;
        }
        let mut printed = String::new();
        for line in &block.lines {
            // `./ci.sh` is CI itself.
            if line == "./ci.sh" {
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
    assert!(ran >= 7, "{ran} README commands found");
}
