//! `cargo xtask TASK`: the firmware's build, QEMU tests and measurements,
//! as one command each.
//!
//! - `firmware`: builds the firmware (release) for both boards.
//! - `qemu`: builds it and runs the QEMU tests (`tests/tests/qemu.rs`): the
//!   ELF under `qemu-system-arm -machine mps2-an386`, driven by `stprim
//!   replay` over a pty; then boots the defmt build and decodes its log
//!   with `defmt-print` (if installed). Exits 0 only if all pass.
//! - `bench`: the instruction count per frame under QEMU with `-icount`,
//!   and the stack high-water mark; fails when the mean or the worst frame
//!   is more than 2 % off the figures docs/DESIGN.md states (the stack
//!   10 %).
//! - `size`: flash and RAM of the firmware ELF, held to docs/DESIGN.md's
//!   figures within 2 %.
//!
//! Needs `flip-link` (`cargo install flip-link`) and the
//! `thumbv7em-none-eabihf` target; `qemu` and `bench` need
//! `qemu-system-arm`.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

fn elf(name: &str) -> PathBuf {
    root()
        .join("firmware/target/thumbv7em-none-eabihf/release")
        .join(name)
}

fn run(what: &str, cmd: &mut Command) -> Result<(), String> {
    eprintln!("xtask: {what}");
    let status = cmd
        .status()
        .map_err(|e| format!("{what}: cannot start {:?}: {e}", cmd.get_program()))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{what}: failed ({status})"))
    }
}

fn check_tool(tool: &str, hint: &str) -> Result<(), String> {
    match Command::new(tool).arg("--version").output() {
        Ok(_) => Ok(()),
        Err(_) => Err(format!("{tool} not found: {hint}")),
    }
}

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

fn firmware() -> Result<(), String> {
    check_tool("flip-link", "cargo install --locked flip-link")?;
    let dir = root().join("firmware");
    run(
        "build the firmware (mps2-an386)",
        cargo().current_dir(&dir).args(["build", "--release"]),
    )?;
    run(
        "build the bench (mps2-an386)",
        cargo().current_dir(&dir).args([
            "build",
            "--release",
            "--features",
            "bench",
            "--bin",
            "bench",
        ]),
    )?;
    run(
        "build the firmware with defmt logging (decode: qemu ... | defmt-print -e ELF)",
        cargo()
            .current_dir(&dir)
            .args([
                "build",
                "--profile",
                "defmt",
                "--features",
                "defmt",
                "--target-dir",
                "target/defmt",
            ])
            .env("DEFMT_LOG", "info"),
    )?;
    run(
        "build the firmware for the second board (stm32f405)",
        cargo().current_dir(&dir).args([
            "build",
            "--release",
            "--no-default-features",
            "--features",
            "stm32f405",
            "--target-dir",
            "target/stm32f405",
        ]),
    )
}

fn qemu() -> Result<(), String> {
    check_tool("qemu-system-arm", "apt-get install qemu-system-arm")?;
    firmware()?;
    run(
        "QEMU tests",
        cargo()
            .current_dir(root())
            .args([
                "test",
                "-p",
                "stprim-tests",
                "--test",
                "qemu",
                "--",
                "--test-threads",
                "1",
            ])
            .env("STPRIM_REQUIRE_QEMU", "1")
            .env("STPRIM_FIRMWARE_ELF", elf("stprim-fw")),
    )?;
    defmt_log()
}

/// Boots the defmt build under QEMU and decodes its log with defmt-print:
/// the start-up line must say the built-in dictionary loaded.
fn defmt_log() -> Result<(), String> {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    if check_tool("defmt-print", "").is_err() {
        if std::env::var("STPRIM_REQUIRE_QEMU").as_deref() == Ok("1") {
            return Err("defmt-print not found: cargo install --locked defmt-print".into());
        }
        eprintln!("xtask: defmt-print not installed: the defmt log is not decoded");
        return Ok(());
    }
    eprintln!("xtask: the defmt build under QEMU, decoded by defmt-print");
    let elf = root().join("firmware/target/defmt/thumbv7em-none-eabihf/defmt/stprim-fw");
    let mut qemu = Command::new("qemu-system-arm")
        .args(["-machine", "mps2-an386", "-cpu", "cortex-m4"])
        .args(["-display", "none", "-monitor", "none", "-serial", "null"])
        .args(["-semihosting-config", "enable=on,target=native", "-kernel"])
        .arg(&elf)
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("qemu-system-arm: {e}"))?;
    let log = qemu.stdout.take().ok_or("no QEMU output")?;
    let mut print = Command::new("defmt-print")
        .arg("-e")
        .arg(&elf)
        .stdin(log)
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("defmt-print: {e}"))?;
    let out = print.stdout.take().ok_or("no defmt-print output")?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let found = rx.recv_timeout(std::time::Duration::from_secs(20));
    let _ = qemu.kill();
    let _ = print.kill();
    let _ = qemu.wait();
    let _ = print.wait();
    match found {
        Ok(line) if line.contains("stprim: Ok(())") => {
            eprintln!("xtask: defmt: {line}");
            Ok(())
        }
        Ok(line) => Err(format!("unexpected defmt log line: {line}")),
        Err(_) => Err("no defmt log line within 20 s".into()),
    }
}

/// How far the measured instructions a frame may be from the figures
/// docs/DESIGN.md states (QEMU's `-icount` counts the same on every run:
/// this is room for a small change, not for noise).
const BENCH_TOLERANCE: f64 = 0.02;

/// The numbers of one DESIGN.md table row, in order (`437 697` is one).
fn row_numbers(row: &str) -> Vec<u64> {
    let mut out = Vec::new();
    let mut digits = String::new();
    let mut chars = row.chars().peekable();
    while let Some(c) = chars.next() {
        if c.is_ascii_digit() {
            digits.push(c);
            // A space between digit groups is a thousands separator.
            if chars.peek() == Some(&' ') {
                let mut ahead = chars.clone();
                ahead.next();
                let group: String = ahead.take_while(char::is_ascii_digit).collect();
                if group.len() == 3 {
                    chars.next();
                }
            }
        } else if !digits.is_empty() {
            out.extend(digits.parse::<u64>().ok());
            digits.clear();
        }
    }
    out.extend(digits.parse::<u64>().ok());
    out
}

/// The numbers of the "measured" cell of the row of docs/DESIGN.md's
/// device table that starts with `start`.
fn stated(start: &str) -> Result<Vec<u64>, String> {
    let path = root().join("docs/DESIGN.md");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let row = text
        .lines()
        .find(|l| l.starts_with(start))
        .ok_or_else(|| format!("{}: no row `{start}`", path.display()))?;
    let cells: Vec<&str> = row.split('|').collect();
    Ok(row_numbers(cells.get(2).copied().unwrap_or_default()))
}

/// `measured` against the `stated` figure: within [`BENCH_TOLERANCE`]
/// (`tolerance` for the stack), or a line saying how far off.
fn held(what: &str, measured: u64, stated: u64, tolerance: f64) -> Option<String> {
    let ratio = measured as f64 / stated.max(1) as f64;
    eprintln!("xtask: {what} {measured}, docs/DESIGN.md states {stated} ({ratio:.4}×)");
    ((ratio - 1.0).abs() > tolerance).then(|| {
        format!("{what} {measured} is {ratio:.3}× the stated {stated} (tolerance {tolerance})")
    })
}

fn verdict(wrong: Vec<String>, what: &str) -> Result<(), String> {
    if wrong.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "{what}: {}; measure again and restate docs/DESIGN.md",
            wrong.join("; ")
        ))
    }
}

/// The number after `key` in the bench's output.
fn after(out: &str, key: &str) -> Option<u64> {
    let at = out.find(key)? + key.len();
    out[at..].split_whitespace().next()?.parse().ok()
}

/// Runs the bench under QEMU and holds its figures to docs/DESIGN.md's,
/// both ways: more than [`BENCH_TOLERANCE`] over is a regression, more
/// than it under leaves the stated figure stale.
fn bench() -> Result<(), String> {
    check_tool("qemu-system-arm", "apt-get install qemu-system-arm")?;
    firmware()?;
    eprintln!("xtask: bench under qemu-system-arm -icount shift=10");
    let output = Command::new("qemu-system-arm")
        .args(["-machine", "mps2-an386", "-cpu", "cortex-m4", "-nographic"])
        .args(["-semihosting-config", "enable=on,target=native"])
        .args(["-icount", "shift=10", "-kernel"])
        .arg(elf("bench"))
        .output()
        .map_err(|e| format!("qemu-system-arm: {e}"))?;
    let out = String::from_utf8_lossy(&output.stdout);
    print!("{out}");
    if !output.status.success() {
        return Err(format!("bench: failed ({})", output.status));
    }
    let (mean, max) = match (after(&out, "answer): mean"), after(&out, " max ")) {
        (Some(mean), Some(max)) => (mean, max),
        _ => return Err("bench: no `mean M max W` line in its output".into()),
    };
    let cost = stated("| instructions per frame on the target")?;
    let ram = stated("| RAM: statics")?;
    let stack = after(&out, "bench: stack:");
    let (Some(&stated_mean), Some(&stated_max), Some(&stated_stack), Some(stack)) =
        (cost.first(), cost.get(1), ram.get(1), stack)
    else {
        return Err("bench: the stated figures or the stack line are missing".into());
    };
    let wrong: Vec<String> = [
        held(
            "mean instructions a frame",
            mean,
            stated_mean,
            BENCH_TOLERANCE,
        ),
        held(
            "worst instructions a frame",
            max,
            stated_max,
            BENCH_TOLERANCE,
        ),
        // The stack's high-water mark moves with inlining: a looser hold.
        held("stack bytes", stack, stated_stack, 0.1),
    ]
    .into_iter()
    .flatten()
    .collect();
    verdict(wrong, "bench")
}

/// Section sizes of an ELF32 (little-endian), read from its section headers.
fn sections(path: &Path) -> Result<Vec<(String, u32, u32)>, String> {
    let b = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let bad = || format!("{}: not a little-endian ELF32 file", path.display());
    if b.len() < 52 || &b[..4] != b"\x7fELF" || b[4] != 1 || b[5] != 1 {
        return Err(bad());
    }
    let u16_at = |at: usize| b.get(at..at + 2).map(|s| u16::from_le_bytes([s[0], s[1]]));
    let u32_at = |at: usize| {
        b.get(at..at + 4)
            .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    };
    let shoff = u32_at(32).ok_or_else(bad)? as usize;
    let shentsize = usize::from(u16_at(46).ok_or_else(bad)?);
    let shnum = usize::from(u16_at(48).ok_or_else(bad)?);
    let shstrndx = usize::from(u16_at(50).ok_or_else(bad)?);
    let header = |i: usize| shoff + i * shentsize;
    let strtab = u32_at(header(shstrndx) + 16).ok_or_else(bad)? as usize;
    let mut out = Vec::new();
    for i in 0..shnum {
        let h = header(i);
        let name_at = strtab + u32_at(h).ok_or_else(bad)? as usize;
        let flags = u32_at(h + 8).ok_or_else(bad)?;
        let size = u32_at(h + 20).ok_or_else(bad)?;
        let kind = u32_at(h + 4).ok_or_else(bad)?;
        let name: String = b[name_at..]
            .iter()
            .take_while(|&&c| c != 0)
            .map(|&c| char::from(c))
            .collect();
        // Allocated sections only (SHF_ALLOC); kind 8 is NOBITS (.bss).
        if flags & 2 != 0 {
            out.push((name, size, kind));
        }
    }
    Ok(out)
}

fn size() -> Result<(), String> {
    firmware()?;
    for (board, path) in [
        ("mps2-an386", elf("stprim-fw")),
        (
            "stm32f405",
            root().join("firmware/target/stm32f405/thumbv7em-none-eabihf/release/stprim-fw"),
        ),
    ] {
        let s = sections(&path)?;
        let flash: u32 = s
            .iter()
            .filter(|(_, _, k)| *k != 8)
            .map(|(_, n, _)| n)
            .sum();
        let ram: u32 = s
            .iter()
            .filter(|(name, _, _)| name == ".data" || name == ".bss" || name == ".uninit")
            .map(|(_, n, _)| n)
            .sum();
        println!(
            "{board}: flash {flash} bytes ({:.1} KiB of 64), static RAM {ram} bytes ({:.1} KiB of 32; the stack takes the rest)",
            f64::from(flash) / 1024.0,
            f64::from(ram) / 1024.0
        );
        for (name, n, _) in &s {
            println!("  {name:<16} {n:>7}");
        }
        if board == "mps2-an386" {
            let (Some(&stated_flash), Some(&stated_ram)) = (
                stated("| flash (")?.first(),
                stated("| RAM: statics")?.first(),
            ) else {
                return Err("size: docs/DESIGN.md states no flash or RAM figure".into());
            };
            let wrong: Vec<String> = [
                held(
                    "flash bytes",
                    u64::from(flash),
                    stated_flash,
                    BENCH_TOLERANCE,
                ),
                held(
                    "static RAM bytes",
                    u64::from(ram),
                    stated_ram,
                    BENCH_TOLERANCE,
                ),
            ]
            .into_iter()
            .flatten()
            .collect();
            verdict(wrong, "size")?;
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let task = std::env::args().nth(1).unwrap_or_default();
    let result = match task.as_str() {
        "firmware" => firmware(),
        "qemu" => qemu(),
        "bench" => bench(),
        "size" => size(),
        _ => Err("usage: cargo xtask firmware | qemu | bench | size".to_string()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xtask: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn table_numbers_read_with_thousands_separators() {
        assert_eq!(
            super::row_numbers(" mean 437 697, max 706 484 "),
            [437_697, 706_484]
        );
        assert_eq!(
            super::row_numbers("27 720 + 1 648 bytes (28.7 KiB)"),
            [27_720, 1_648, 28, 7]
        );
        assert_eq!(super::after("x: mean 12 max 34 instr", " max "), Some(34));
    }
}
