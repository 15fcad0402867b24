//! `stprim stream` on live input: frames through a pipe or a FIFO give the
//! events a file run gives, the moment they are final; lines that are not
//! frames are counted with their numbers and skipped as missing frames;
//! a recording replays to the same events.

use std::io::Write;
use std::time::{Duration, Instant};
use stprim::infer::live::stream_live;
use stprim::infer::stream::{stream_frames, StreamOptions};
use stprim::io::lines::Lines;
use stprim::synth::{generate, SynthSpec};
use stprim_core::wire;
use stprim_tests::{event_lines, run_cli, seed_base, temp_dir};

fn reference_options() -> StreamOptions {
    StreamOptions {
        window: Some(128),
        ..Default::default()
    }
}

/// The frames as CSV text lines, with a header.
fn csv_lines(frames: &[f64], channels: usize) -> Vec<String> {
    let mut lines = vec![(0..channels)
        .map(|c| format!("ch{c}"))
        .collect::<Vec<_>>()
        .join(",")];
    for f in frames.chunks_exact(channels) {
        lines.push(
            f.iter()
                .map(|v| format!("{v}"))
                .collect::<Vec<_>>()
                .join(","),
        );
    }
    lines
}

/// The events of `stprim stream` on the file, at the reference window.
fn file_run_events(dict: &std::path::Path, file: &std::path::Path) -> Vec<String> {
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        file.to_str().unwrap(),
        "--window",
        "128",
        "--no-batch",
    ]);
    assert_eq!(code, 0, "{err}");
    event_lines(&out)
}

#[test]
fn bad_lines_are_missing_frames_and_the_rest_is_the_file_run() {
    let base = seed_base(5100);
    for seed in base..base + 2 {
        let s = generate(&SynthSpec::reference(seed));
        let d = 8;
        let l = s.frames.len() / d;
        let mut lines = csv_lines(&s.frames, d);
        // 1 % of the frames corrupted, four ways, at spread-out frames.
        let mut bad = Vec::new();
        for (k, t) in (0..l).step_by(97).skip(1).enumerate() {
            let line = &mut lines[t + 1];
            *line = match k % 4 {
                0 => "garbage in the middle".into(),
                1 => "1.0, 2.0, 3.0".into(),
                2 => line
                    .replacen(|c: char| c.is_ascii_digit(), "NaN", 1)
                    .replacen("NaN", "nan", 1),
                _ => format!("{line},7"),
            };
            bad.push(t);
        }
        // Spaces and tabs separate as commas do.
        lines[5] = lines[5].replace(',', " \t");
        let text = lines.join("\n") + "\n";
        let mut mask = vec![true; l];
        for &t in &bad {
            mask[t] = false;
        }
        let dict = &s.dictionary;
        let file = stream_frames(
            dict,
            &s.frames,
            d,
            Some(&mask),
            &reference_options(),
            |_| {},
        )
        .unwrap();
        let mut events = Vec::new();
        let run = stream_live(
            dict,
            Lines::new(std::io::Cursor::new(text), &[d]),
            &reference_options(),
            || false,
            |_| {},
            |e| events.push(wire::Event { seq: 0, ..e.event }),
        )
        .unwrap();
        assert_eq!(run.frames, l - bad.len());
        let numbers: Vec<usize> = run.bad.iter().map(|b| b.0).collect();
        let expected: Vec<usize> = bad.iter().map(|t| t + 2).collect();
        assert_eq!(numbers, expected, "{:?}", run.bad);
        assert_eq!(run.counters.missing, file.counters.missing);
        assert!(!events.is_empty());
        let expected: Vec<wire::Event> =
            file.events.iter().map(|e| wire::Event::new(0, e)).collect();
        assert_eq!(events, expected, "seed {seed}");
    }
}

#[test]
fn a_partial_last_line_is_a_bad_line_not_an_error() {
    let s = generate(&SynthSpec::reference(seed_base(5200)));
    let mut text = csv_lines(&s.frames[..300 * 8], 8).join("\n");
    text.truncate(text.len() - 3);
    let run = stream_live(
        &s.dictionary,
        Lines::new(std::io::Cursor::new(text), &[8]),
        &reference_options(),
        || false,
        |_| {},
        |_| {},
    )
    .unwrap();
    assert_eq!(run.frames, 299);
    assert_eq!(run.bad.len(), 1);
    assert_eq!(run.bad[0].0, 301);
    assert!(run.bad[0].1.contains("partial line"), "{:?}", run.bad);
}

#[test]
fn a_fifo_at_120_hz_gives_the_file_run_events_as_they_happen_and_replays() {
    let dir = temp_dir("live-fifo");
    let s = generate(&SynthSpec {
        frames: 480,
        ..SynthSpec::reference(seed_base(5300))
    });
    let dict = dir.join("dict.json");
    std::fs::write(&dict, s.dictionary.to_json()).unwrap();
    let lines = csv_lines(&s.frames, 8);
    let file = dir.join("frames.csv");
    std::fs::write(&file, lines.join("\n") + "\n").unwrap();
    let fifo = dir.join("frames.fifo");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("mkfifo unavailable: FIFO test skipped");
        return;
    }
    let expected = file_run_events(&dict, &file);
    assert!(expected.len() >= 4, "{expected:?}");

    let writer = {
        let fifo = fifo.clone();
        std::thread::spawn(move || {
            let mut f = std::fs::OpenOptions::new().write(true).open(fifo).unwrap();
            let start = Instant::now();
            for (k, line) in lines.iter().enumerate() {
                let due = start + Duration::from_secs_f64(k as f64 / 120.0);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
                writeln!(f, "{line}").unwrap();
                f.flush().unwrap();
            }
        })
    };
    let record = dir.join("live.csv");
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        fifo.to_str().unwrap(),
        "--window",
        "128",
        "--record",
        record.to_str().unwrap(),
        "--json",
    ]);
    writer.join().unwrap();
    assert_eq!(code, 0, "{err}");
    let live: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let summary = &live.last().unwrap()["summary"];
    let events: Vec<String> = live
        .iter()
        .filter(|v| v.get("event").is_some())
        .map(|v| serde_json::json!({"event": v["event"]}).to_string())
        .collect();
    assert_eq!(events, expected, "the file run's events, in order");
    assert_eq!(summary["frames"], 480);
    assert_eq!(summary["bad_lines"], 0);
    // Every event but those the end of input made final came out within
    // 50 ms of its frame's arrival (the median, measured by the tool).
    let median = summary["delay_ms_median"].as_f64().unwrap();
    assert!(median < 50.0, "{summary}");
    for v in live.iter().filter(|v| v.get("event").is_some()) {
        let frame = v["frame"].as_i64().unwrap();
        let onset = v["event"]["onset"].as_f64().unwrap();
        assert!(frame as f64 >= onset, "{v}");
    }
    // The recording replays to the same events.
    let times = std::fs::read_to_string(dir.join("live.csv.times")).unwrap();
    assert_eq!(
        times.lines().count(),
        481,
        "a time for every line, header too"
    );
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        record.to_str().unwrap(),
        "--live",
        "--window",
        "128",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(event_lines(&out), expected);
}

#[test]
fn a_serial_port_at_120_hz_gives_the_file_run_events() {
    let Some(pair) = stprim_tests::pty_pair() else {
        return;
    };
    let dir = temp_dir("live-port");
    let s = generate(&SynthSpec {
        frames: 360,
        ..SynthSpec::reference(seed_base(5400))
    });
    let dict = dir.join("dict.json");
    std::fs::write(&dict, s.dictionary.to_json()).unwrap();
    let lines = csv_lines(&s.frames, 8);
    let file = dir.join("frames.csv");
    std::fs::write(&file, lines.join("\n") + "\n").unwrap();
    let expected = file_run_events(&dict, &file);
    assert!(!expected.is_empty());
    let sensor = {
        let end = pair.device_end.clone();
        std::thread::spawn(move || {
            // Give the host time to open its end first: a pty drops what
            // nobody reads.
            std::thread::sleep(Duration::from_millis(300));
            let mut port = std::fs::OpenOptions::new().write(true).open(end).unwrap();
            let start = Instant::now();
            for (k, line) in lines.iter().enumerate() {
                let due = start + Duration::from_secs_f64(k as f64 / 120.0);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
                write!(port, "{line}\r\n").unwrap();
            }
            port.flush().unwrap();
        })
    };
    let seconds = (360.0 / 120.0 + 1.5).to_string();
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--port",
        &pair.host_end,
        "--duration",
        &seconds,
        "--window",
        "128",
    ]);
    sensor.join().unwrap();
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("streamed 360 frames live"), "{out}");
    assert_eq!(event_lines(&out), expected);
}

/// The JSON lines' events (`{"event": …}` only, whatever else a line holds).
fn events_of(out: &str) -> Vec<String> {
    out.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("event").is_some())
        .map(|v| serde_json::json!({"event": v["event"]}).to_string())
        .collect()
}

#[test]
fn replay_drives_the_host_device_over_a_pty_through_corrupted_bytes_and_the_recording_replays() {
    let Some(pair) = stprim_tests::pty_pair() else {
        return;
    };
    let dir = temp_dir("live-packets");
    let s = generate(&SynthSpec {
        frames: 360,
        ..SynthSpec::reference(seed_base(5500))
    });
    let dict = dir.join("dict.json");
    std::fs::write(&dict, s.dictionary.to_json()).unwrap();
    let file = dir.join("frames.csv");
    std::fs::write(&file, csv_lines(&s.frames, 8).join("\n") + "\n").unwrap();
    let expected = file_run_events(&dict, &file);
    assert!(expected.len() >= 3, "{expected:?}");
    let record = dir.join("packets.bin");
    let device = {
        let (end, dict, record) = (pair.device_end.clone(), dict.clone(), record.clone());
        std::thread::spawn(move || {
            run_cli(&[
                "stream",
                "--dict",
                dict.to_str().unwrap(),
                "--port",
                &end,
                "--framing",
                "packets",
                "--window",
                "128",
                "--duration",
                "9",
                "--record",
                record.to_str().unwrap(),
                "--json",
            ])
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    let (code, replayed, err) = run_cli(&[
        "replay",
        "--port",
        &pair.host_end,
        "--input",
        file.to_str().unwrap(),
        "--dict",
        dict.to_str().unwrap(),
        "--rate",
        "120",
        "--inject-errors",
        "0.01",
        "--seed",
        "7",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("latency 64"),
        "the device says its latency: {err}"
    );
    assert_eq!(event_lines(&replayed), expected, "replay's events");
    let (code, out, err) = device.join().unwrap();
    assert_eq!(code, 0, "{err}");
    assert_eq!(events_of(&out), expected, "the host device's own events");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    let summary = &summary["summary"];
    assert_eq!(summary["frames"], 360, "{summary}");
    assert_eq!(summary["missing"], 0, "{summary}");
    let bad = summary["bad_packets"].as_u64().unwrap();
    assert!(bad > 0, "1 % of the bytes corrupted must show: {summary}");
    assert_eq!(
        err.lines().filter(|l| l.contains(": byte ")).count() as u64,
        bad,
        "each bad packet named by its byte: {err}"
    );
    // What was received, replayed from the file, gives the same events.
    let (code, out, err) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        record.to_str().unwrap(),
        "--framing",
        "packets",
        "--window",
        "128",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(events_of(&out), expected, "the recording's events");
}

/// Two ptys joined by socat under fixed names (so that a new socat brings
/// the same names back), or `None` without socat.
fn linked_ptys(dir: &std::path::Path) -> Option<(std::process::Child, String, String)> {
    let (a, b) = (dir.join("sensor"), dir.join("host"));
    let child = std::process::Command::new("socat")
        .arg("pty,raw,echo=0,link=".to_string() + a.to_str().unwrap())
        .arg("pty,raw,echo=0,link=".to_string() + b.to_str().unwrap())
        .stderr(std::process::Stdio::null())
        .spawn();
    let Ok(child) = child else {
        assert!(
            std::env::var("STPRIM_REQUIRE_SERIAL").as_deref() != Ok("1"),
            "socat is required here"
        );
        return None;
    };
    let start = Instant::now();
    while !(a.exists() && b.exists()) {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "socat made no ptys"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    Some((
        child,
        a.to_str().unwrap().to_string(),
        b.to_str().unwrap().to_string(),
    ))
}

#[test]
fn with_reconnect_a_port_that_goes_away_is_waited_for_and_the_stream_goes_on() {
    let dir = temp_dir("live-reconnect");
    let Some((mut socat, sensor, host)) = linked_ptys(&dir) else {
        return;
    };
    let s = generate(&SynthSpec {
        frames: 240,
        ..SynthSpec::reference(seed_base(5600))
    });
    let dict = dir.join("dict.json");
    std::fs::write(&dict, s.dictionary.to_json()).unwrap();
    let lines = csv_lines(&s.frames, 8);
    let encoder = {
        let (dict, host) = (dict.clone(), host.clone());
        std::thread::spawn(move || {
            run_cli(&[
                "stream",
                "--dict",
                dict.to_str().unwrap(),
                "--port",
                &host,
                "--reconnect",
                "--window",
                "128",
                "--duration",
                "6",
            ])
        })
    };
    let send = |port: &str, lines: &[String]| {
        let mut port = std::fs::OpenOptions::new().write(true).open(port).unwrap();
        for line in lines {
            writeln!(port, "{line}").unwrap();
            port.flush().unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        // Let the reader take everything before the line goes away.
        std::thread::sleep(Duration::from_millis(300));
    };
    std::thread::sleep(Duration::from_millis(300));
    send(&sensor, &lines[..121]);
    let _ = socat.kill();
    let _ = socat.wait();
    std::thread::sleep(Duration::from_millis(500));
    let Some((mut socat, sensor, _)) = linked_ptys(&dir) else {
        return;
    };
    std::thread::sleep(Duration::from_millis(500));
    send(&sensor, &lines[121..]);
    let (code, out, err) = encoder.join().unwrap();
    let _ = socat.kill();
    let _ = socat.wait();
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("streamed 240 frames live")
            && out.contains("the port went away and came back;"),
        "every frame, before and after: {out}"
    );
}
