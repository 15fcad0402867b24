//! `stprim replay` and `stprim listen` on real ptys (a socat pair), against
//! the device application running on the other end; and their errors: no
//! such port, a device gone mid-stream, a truncated capture.
//!
//! Needs `socat`; without it the tests say so and pass, unless
//! `STPRIM_REQUIRE_SERIAL=1` (CI sets it), where its absence fails them.

use std::io::{Read, Write};
use stprim_core::device::Device;
use stprim_core::wire::{self, Code, Decoder, DeviceCounters, Info, Message, MAX_PACKET};
use stprim_tests::{event_lines, pty_pair, repo, run_cli, temp_dir};

/// The firmware's application on one end of the pair, until the line dies.
fn run_device(path: &str) -> std::thread::JoinHandle<u64> {
    let blob: &'static [u8] = Box::leak(
        std::fs::read(repo("firmware/data/cmu35.bin"))
            .unwrap()
            .into_boxed_slice(),
    );
    let path = path.to_string();
    std::thread::spawn(move || {
        let mut device = Box::new(Device::<'static, 8, 4, 64, 128, 0>::new());
        device.start(blob).unwrap();
        let mut port = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
            .unwrap();
        let mut served = 0u64;
        let mut buf = [0u8; 256];
        loop {
            let n = match port.read(&mut buf) {
                Ok(0) | Err(_) => return served,
                Ok(n) => n,
            };
            let mut answers = Vec::new();
            device.receive(&buf[..n], &mut |p| answers.extend_from_slice(p));
            served += n as u64;
            if port.write_all(&answers).is_err() {
                return served;
            }
        }
    })
}

#[test]
fn replay_over_a_pty_gives_the_events_stream_gives() {
    let Some(pair) = pty_pair() else { return };
    let _device = run_device(&pair.device_end);
    let dict = repo("firmware/data/cmu35.json");
    let input = repo("data/cmu/35_03.amc");
    let (code, out, err) = run_cli(&[
        "replay",
        "--port",
        &pair.host_end,
        "--input",
        input.to_str().unwrap(),
        "--dict",
        dict.to_str().unwrap(),
        "--threshold",
        "0",
        "--rate",
        "2000",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("device: protocol 2"), "{err}");
    let (code, expect, err2) = run_cli(&[
        "stream",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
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
    assert!(got.len() > 2, "{}", got.len());
    assert_eq!(got, event_lines(&expect));
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["summary"]["encoded"], summary["summary"]["frames"]);
    assert_eq!(summary["summary"]["refused"], 0);
}

#[test]
fn replay_can_upload_the_dictionary_first() {
    let Some(pair) = pty_pair() else { return };
    let _device = run_device(&pair.device_end);
    // A dictionary the device does not have: it is uploaded, then used.
    let dir = temp_dir("upload");
    let (code, _, err) = run_cli(&[
        "synth",
        "--out-dir",
        dir.to_str().unwrap(),
        "--channels",
        "8",
        "--lengths",
        "64,30",
        "--frames",
        "300",
    ]);
    assert_eq!(code, 0, "{err}");
    let dict = dir.join("dict.json");
    let frames = dir.join("frames.csv");
    let args = |upload: bool| {
        let mut a = vec![
            "replay".to_string(),
            "--port".into(),
            pair.host_end.clone(),
            "--input".into(),
            frames.to_str().unwrap().into(),
            "--dict".into(),
            dict.to_str().unwrap().into(),
            "--threshold".into(),
            "0".into(),
        ];
        if upload {
            a.push("--upload".into());
        }
        a
    };
    let a = args(true);
    let (code, out, err) = run_cli(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("uploaded"), "{err}");
    let (_, expect, _) = run_cli(&[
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
    assert!(event_lines(&out).len() > 5);
    assert_eq!(event_lines(&out), event_lines(&expect));
    // The device now holds the uploaded dictionary: naming another one
    // warns that the events will not be that one's.
    let (code, _, err) = run_cli(&[
        "replay",
        "--port",
        &pair.host_end,
        "--input",
        frames.to_str().unwrap(),
        "--dict",
        repo("firmware/data/cmu35.json").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning: the device's dictionary"), "{err}");
}

/// A scripted device: answers any bytes with an `Info`, then sends events,
/// statuses and some garbage.
fn run_scripted_device(path: &str, events: u16) -> std::thread::JoinHandle<()> {
    let path = path.to_string();
    std::thread::spawn(move || {
        let mut port = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
            .unwrap();
        let mut buf = [0u8; 64];
        if port.read(&mut buf).is_err() {
            return;
        }
        let mut wire = Vec::new();
        let mut put = |m: Message<'_>| {
            let mut b = [0u8; MAX_PACKET];
            let n = m.encode(&mut b).unwrap();
            wire.extend_from_slice(&b[..n]);
        };
        put(Message::Info(Info {
            protocol: 1,
            channels: 8,
            primitives: 3,
            window: 128,
            latency: 64,
            threshold: 0.5,
            ..Info::default()
        }));
        for k in 0..events {
            put(Message::Event(wire::Event {
                seq: 100 + u32::from(k),
                primitive: k % 3,
                first: 36 + i64::from(k),
                centre: 0.5,
                strength: 0.75,
                observed: 1.0,
            }));
            put(Message::Status(wire::Status {
                seq: 100 + u32::from(k),
                residual_norm: 0.1,
                finals: 1,
                events: 1,
                counters: DeviceCounters {
                    frames: 101 + u32::from(k),
                    ..DeviceCounters::default()
                },
            }));
        }
        wire.extend_from_slice(b"\x05garbage\x00");
        let _ = port.write_all(&wire);
        std::thread::sleep(std::time::Duration::from_secs(3));
    })
}

#[test]
fn listen_decodes_a_live_stream_and_its_capture() {
    let Some(pair) = pty_pair() else { return };
    let _device = run_scripted_device(&pair.device_end, 7);
    let dir = temp_dir("listen");
    let capture = dir.join("session.cap");
    let (code, out, err) = run_cli(&[
        "listen",
        "--port",
        &pair.host_end,
        "--duration",
        "1.5",
        "--json",
        "--record",
        capture.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let events: Vec<&str> = out.lines().filter(|l| l.contains("\"event\"")).collect();
    assert_eq!(events.len(), 7, "{out}");
    assert!(out.contains("\"info\""), "{out}");
    let summary = out.lines().last().unwrap();
    assert!(
        summary.contains("\"corrupt_packets_received\":1"),
        "{summary}"
    );
    assert!(summary.contains("\"device_frames\":107"), "{summary}");
    // The capture decodes to the same.
    let (code, again, err) = run_cli(&["listen", "--input", capture.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(again, out);
    // Cut it short: what came before is decoded, then the error names the byte.
    let bytes = std::fs::read(&capture).unwrap();
    let cut = dir.join("cut.cap");
    std::fs::write(&cut, &bytes[..bytes.len() - 3]).unwrap();
    let (code, partial, err) = run_cli(&["listen", "--input", cut.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("cut.cap: truncated record at byte"), "{err}");
    assert!(partial.contains("events"), "{partial}");
    std::fs::write(&cut, b"not a capture").unwrap();
    let (code, _, err) = run_cli(&["listen", "--input", cut.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("not a stprim capture"), "{err}");
}

#[test]
fn no_such_port_is_a_clear_error() {
    for cmd in [
        vec![
            "listen",
            "--port",
            "/dev/stprim-no-such-port",
            "--duration",
            "1",
        ],
        vec![
            "replay",
            "--port",
            "/dev/stprim-no-such-port",
            "--input",
            repo("data/example/frames.csv").to_str().unwrap(),
        ],
    ] {
        let (code, _, err) = run_cli(&cmd);
        assert_eq!(code, 1, "{err}");
        assert!(
            err.contains("/dev/stprim-no-such-port: no such serial port"),
            "{err}"
        );
    }
    // Permission denied cannot be provoked as root; the message it maps to:
    let e = serialport::Error::new(
        serialport::ErrorKind::Io(std::io::ErrorKind::PermissionDenied),
        "Permission denied",
    );
    let msg = stprim::link::port_error("/dev/ttyUSB0", &e).to_string();
    assert!(msg.contains("/dev/ttyUSB0: permission denied"), "{msg}");
}

#[test]
fn a_device_gone_mid_stream_ends_replay_with_an_error() {
    let Some(mut pair) = pty_pair() else { return };
    let _device = run_device(&pair.device_end);
    let port = pair.host_end.clone();
    let input = repo("data/cmu/35_02.amc");
    let dict = repo("firmware/data/cmu35.json");
    let replay = std::thread::spawn(move || {
        run_cli(&[
            "replay",
            "--port",
            &port,
            "--input",
            input.to_str().unwrap(),
            "--dict",
            dict.to_str().unwrap(),
            "--rate",
            "50",
            "--timeout-ms",
            "100",
        ])
    });
    std::thread::sleep(std::time::Duration::from_millis(1500));
    pair.cut();
    let (code, _, err) = replay.join().expect("replay must not panic");
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("device gone") || err.contains("no answer"),
        "{err}"
    );
}

#[test]
fn garbage_on_the_line_is_counted_by_the_device() {
    let Some(pair) = pty_pair() else { return };
    let device = run_device(&pair.device_end);
    let mut host = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&pair.host_end)
        .unwrap();
    host.write_all(b"\x00\x13\x37 line noise \xff\xfe\x00")
        .unwrap();
    let mut b = [0u8; MAX_PACKET];
    let n = Message::Hello.encode(&mut b).unwrap();
    host.write_all(&b[..n]).unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    let mut dec = Decoder::new();
    while !got
        .iter()
        .any(|m: &Message<'static>| matches!(m, Message::Info(_)))
    {
        let n = host.read(&mut buf).unwrap();
        dec.feed(&buf[..n], |m| got.push(m.unwrap().detach().unwrap()));
    }
    assert!(
        matches!(
            got[0],
            Message::Ack {
                request: None,
                code: Code::Corrupt,
                ..
            }
        ),
        "{got:?}"
    );
    drop(pair);
    let _ = device.join();
}

#[test]
fn listen_skips_an_event_whose_values_are_not_finite() {
    let dir = temp_dir("listen-nan");
    let capture = dir.join("nan.cap");
    let mut writer = stprim::link::CaptureWriter::create(&capture).unwrap();
    let event = |strength: f32, centre: f32| wire::Event {
        seq: 10,
        primitive: 1,
        first: 4,
        centre,
        strength,
        observed: 1.0,
    };
    for e in [
        event(0.75, 0.5),
        event(f32::NAN, 0.5),
        event(0.8, f32::INFINITY),
    ] {
        let mut b = [0u8; MAX_PACKET];
        let n = Message::Event(e).encode(&mut b).unwrap();
        writer
            .record(stprim::link::Direction::FromDevice, &b[..n])
            .unwrap();
    }
    drop(writer);
    let (code, out, err) = run_cli(&["listen", "--input", capture.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        out.lines().filter(|l| l.starts_with("{\"event\"")).count(),
        1,
        "{out}"
    );
    assert_eq!(out.matches("not a finite number").count(), 2, "{out}");
    assert!(out.contains("\"bad_events\":2"), "{out}");
}
