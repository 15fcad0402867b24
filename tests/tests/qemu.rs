//! The real firmware ELF under `qemu-system-arm -machine mps2-an386`, its
//! UART on a pty, driven by `stprim replay`: the events equal `stprim
//! stream`'s on the same input, also when 1% of the bytes sent are
//! corrupted (then every corrupt packet is counted and the device lives on).
//!
//! `cargo xtask qemu` builds the firmware and runs these with
//! `STPRIM_FIRMWARE_ELF` and `STPRIM_REQUIRE_QEMU=1`; without QEMU or the
//! ELF they say so and pass, unless that variable is set (CI sets it).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use stprim_tests::{event_lines, repo, run_cli};

struct Qemu {
    child: Child,
    pty: String,
}

impl Drop for Qemu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn required() -> bool {
    std::env::var("STPRIM_REQUIRE_QEMU").as_deref() == Ok("1")
}

fn boot() -> Option<Qemu> {
    // Only an ELF named by the caller (xtask builds it first): a stale one
    // left in firmware/target must not be tested by accident.
    let Some(elf) = std::env::var_os("STPRIM_FIRMWARE_ELF").map(PathBuf::from) else {
        assert!(!required(), "STPRIM_FIRMWARE_ELF is not set");
        eprintln!("STPRIM_FIRMWARE_ELF not set (run `cargo xtask qemu`): skipped");
        return None;
    };
    if !elf.exists() {
        assert!(!required(), "no firmware at {}", elf.display());
        eprintln!(
            "no firmware at {} (run `cargo xtask qemu`): skipped",
            elf.display()
        );
        return None;
    }
    let spawned = Command::new("qemu-system-arm")
        .args(["-machine", "mps2-an386", "-cpu", "cortex-m4"])
        .args(["-display", "none", "-monitor", "none"])
        .args(["-semihosting-config", "enable=on,target=native"])
        .args(["-serial", "pty", "-kernel"])
        .arg(&elf)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match spawned {
        Ok(c) => c,
        Err(e) => {
            assert!(!required(), "qemu-system-arm is required here: {e}");
            eprintln!("qemu-system-arm not found ({e}): skipped");
            return None;
        }
    };
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let pty = loop {
        let line = lines.next().expect("QEMU's output").unwrap();
        if let Some(at) = line.find("/dev/pts/") {
            let rest = &line[at..];
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    Some(Qemu { child, pty })
}

fn stream(trial: &str) -> Vec<String> {
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        repo("firmware/data/cmu35.json").to_str().unwrap(),
        "--input",
        repo(&format!("data/cmu/{trial}.amc")).to_str().unwrap(),
        "--window",
        "128",
        // The reference firmware's free set.
        "--free-limit",
        "32",
        "--threshold",
        "0",
        "--no-batch",
    ]);
    assert_eq!(code, 0, "{err}");
    event_lines(&out)
}

fn replay(q: &Qemu, trial: &str, extra: &[&str]) -> (Vec<String>, serde_json::Value, String) {
    let mut args = vec!["replay", "--port", &q.pty, "--input"];
    let input = repo(&format!("data/cmu/{trial}.amc"));
    let dict = repo("firmware/data/cmu35.json");
    args.push(input.to_str().unwrap());
    args.extend([
        "--dict",
        dict.to_str().unwrap(),
        "--threshold",
        "0",
        "--json",
    ]);
    args.extend(extra);
    let (code, out, err) = run_cli(&args);
    assert_eq!(code, 0, "{err}");
    let summary = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    (event_lines(&out), summary, err)
}

#[test]
fn the_firmware_under_qemu_reports_the_hosts_events() {
    let Some(mut q) = boot() else { return };
    for trial in ["35_02", "35_03"] {
        let (got, summary, err) = replay(&q, trial, &[]);
        assert!(err.contains("capacity D=8 P=4 Q=64 M=0"), "{err}");
        let expect = stream(trial);
        assert!(expect.len() > 2, "{trial}: {}", expect.len());
        assert_eq!(got, expect, "{trial}");
        assert_eq!(summary["summary"]["encoded"], summary["summary"]["frames"]);
        assert_eq!(summary["summary"]["corrupt_packets_seen_by_device"], 0);
    }
    assert!(q.child.try_wait().unwrap().is_none(), "QEMU exited");
}

#[test]
fn the_firmware_survives_a_line_corrupting_one_byte_in_a_hundred() {
    let Some(mut q) = boot() else { return };
    let expect = stream("35_03");
    let seed = stprim_tests::seed_base(11).to_string();
    let (got, summary, err) = replay(
        &q,
        "35_03",
        &[
            "--inject-errors",
            "0.01",
            "--seed",
            &seed,
            "--timeout-ms",
            "200",
        ],
    );
    let s = &summary["summary"];
    let corrupted = s["packets_corrupted_on_the_way"].as_u64().unwrap();
    let counted = s["corrupt_packets_seen_by_device"].as_u64().unwrap();
    // A packet whose delimiter was hit runs into the next: one for the
    // device.
    let merged = s["delimiters_corrupted_on_the_way"].as_u64().unwrap();
    assert!(corrupted > 50, "{s}");
    assert!(counted >= corrupted - merged, "{s}\n{err}");
    // No event the clean run lacks (nor one it has that this lacks).
    assert_eq!(got, expect);
    assert_eq!(s["missing"], 0);
    // The device lives on: a clean replay afterwards still matches.
    let (again, _, _) = replay(&q, "35_03", &[]);
    assert_eq!(again, expect);
    assert!(q.child.try_wait().unwrap().is_none(), "QEMU exited");
}

/// A dictionary uploaded over the protocol replaces the built-in one in the
/// firmware, and the events are then that dictionary's, as the host streams
/// them.
#[test]
fn the_firmware_takes_a_dictionary_over_the_line() {
    let Some(mut q) = boot() else { return };
    let dir = stprim_tests::temp_dir("qemu-upload");
    let seed = stprim_tests::seed_base(21).to_string();
    let (code, _, err) = run_cli(&[
        "synth",
        "--out-dir",
        dir.to_str().unwrap(),
        "--channels",
        "8",
        "--lengths",
        "64,40,25",
        "--frames",
        "500",
        "--seed",
        &seed,
    ]);
    assert_eq!(code, 0, "{err}");
    let dict = dir.join("dict.json");
    let frames = dir.join("frames.csv");
    let (code, out, err) = run_cli(&[
        "replay",
        "--port",
        &q.pty,
        "--input",
        frames.to_str().unwrap(),
        "--dict",
        dict.to_str().unwrap(),
        "--upload",
        "--threshold",
        "0",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("uploaded"), "{err}");
    assert!(
        err.contains("3 primitives"),
        "the device reports the new dictionary: {err}"
    );
    let (code, expect, err2) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        frames.to_str().unwrap(),
        "--window",
        "128",
        // The reference firmware's free set.
        "--free-limit",
        "32",
        "--threshold",
        "0",
        "--no-batch",
    ]);
    assert_eq!(code, 0, "{err2}");
    let got = event_lines(&out);
    assert!(got.len() > 20, "{}", got.len());
    assert_eq!(got, event_lines(&expect));
    assert!(q.child.try_wait().unwrap().is_none(), "QEMU exited");
}

/// Huge (up to the value limit), subnormal and alternating-sign frames,
/// and frames over the limit, sent over the wire: the firmware refuses and
/// counts what is over the limit, its events are finite and the host's
/// (which refuses the same frames), and it lives on.
#[test]
fn the_firmware_takes_extreme_frames_and_refuses_what_is_over_the_limit() {
    let Some(mut q) = boot() else { return };
    let dir = stprim_tests::temp_dir("qemu-extreme");
    let limit = stprim_core::stream::MAX_VALUE;
    let mut csv = String::new();
    let mut over = 0;
    for t in 0..400 {
        let sign = if t % 2 == 0 { 1.0f32 } else { -1.0 };
        let frame: Vec<f32> = match (t / 40) % 4 {
            0 => (0..8)
                .map(|c| {
                    if c % 2 == 0 {
                        sign * limit
                    } else {
                        -sign * limit * 0.5
                    }
                })
                .collect(),
            1 => (0..8).map(|c| f32::from_bits(1 + c) * sign).collect(),
            2 if t % 5 == 0 => {
                over += 1;
                vec![sign * limit * 4.0; 8]
            }
            _ => (0..8).map(|c| sign * (c as f32 - 3.5)).collect(),
        };
        let fields: Vec<String> = frame.iter().map(|v| format!("{v:e}")).collect();
        csv += &(fields.join(",") + "\n");
    }
    let input = dir.join("extreme.csv");
    std::fs::write(&input, csv).unwrap();
    let dict = repo("firmware/data/cmu35.json");
    let (code, out, err) = run_cli(&[
        "replay",
        "--port",
        &q.pty,
        "--input",
        input.to_str().unwrap(),
        "--dict",
        dict.to_str().unwrap(),
        "--threshold",
        "0",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["summary"]["refused"], over, "{summary}");
    let events = event_lines(&out);
    for e in &events {
        let v: serde_json::Value = serde_json::from_str(e).unwrap();
        let strength = v["event"]["strength"].as_f64().unwrap();
        assert!(strength.is_finite() && strength >= 0.0, "{e}");
    }
    let (code, host, err) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
        "--window",
        "128",
        "--free-limit",
        "32",
        "--threshold",
        "0",
        "--no-batch",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(host.contains(&format!("({over} rejected")), "{host}");
    assert_eq!(events, event_lines(&host), "the host's events");
    // The device lives on.
    let (again, _, _) = replay(&q, "35_03", &[]);
    assert_eq!(again, stream("35_03"));
    assert!(q.child.try_wait().unwrap().is_none(), "QEMU exited");
}
