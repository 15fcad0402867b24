//! The firmware's application (`stprim_core::device` in the firmware's
//! configuration) on the host, against an in-memory serial port, fed a
//! recorded CMU walk through the same `Link` that `stprim replay` uses: its
//! events are `stprim stream`'s, bit for bit, on a clean line and on a line
//! that corrupts 1% of the bytes; and the firmware's data files are what
//! the documented commands produce.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use stprim::infer::stream::{stream_frames, StreamOptions};
use stprim::link::{frames_for_device, replay_frames, Link};
use stprim::Dictionary;
use stprim_core::device::Device;
use stprim_tests::repo;

/// The firmware's configuration (checked against `firmware/src/lib.rs`).
type FirmwareDevice = Device<'static, 8, 4, 64, 128, 0>;

fn firmware(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../firmware")
        .join(path)
}

/// The device side of an in-memory serial line (embedded-io).
#[derive(Default)]
struct Wire {
    to_device: VecDeque<u8>,
    to_host: VecDeque<u8>,
}

impl embedded_io::ErrorType for Wire {
    type Error = core::convert::Infallible;
}

impl embedded_io::Read for Wire {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let n = buf.len().min(self.to_device.len());
        for (b, v) in buf.iter_mut().zip(self.to_device.drain(..n)) {
            *b = v;
        }
        Ok(n)
    }
}

impl embedded_io::Write for Wire {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        self.to_host.extend(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// The host side: what the host writes runs the device until it has
/// consumed it; reads take what the device wrote (timing out when none).
struct Simulated {
    device: Box<FirmwareDevice>,
    wire: Wire,
}

impl std::io::Write for Simulated {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.wire.to_device.extend(buf);
        while !self.wire.to_device.is_empty() {
            let Ok(()) = self.device.serve_once(&mut self.wire);
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl std::io::Read for Simulated {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.wire.to_host.is_empty() {
            return Err(std::io::ErrorKind::TimedOut.into());
        }
        let n = buf.len().min(self.wire.to_host.len());
        for (b, v) in buf.iter_mut().zip(self.wire.to_host.drain(..n)) {
            *b = v;
        }
        Ok(n)
    }
}

fn simulated() -> Simulated {
    let blob: &'static [u8] = Box::leak(
        std::fs::read(firmware("data/cmu35.bin"))
            .unwrap()
            .into_boxed_slice(),
    );
    let mut device = Box::new(FirmwareDevice::new());
    device.start(blob).unwrap();
    Simulated {
        device,
        wire: Wire::default(),
    }
}

fn walk(trial: &str) -> stprim::io::csv::Frames {
    let sk = stprim::io::mocap::read_asf(&repo("data/cmu/35.asf")).unwrap();
    let m = stprim::io::mocap::read_amc(&repo(&format!("data/cmu/{trial}.amc")), &sk)
        .unwrap()
        .without_root_translation();
    stprim::io::csv::Frames {
        channels: m.channels.len(),
        values: m.values,
        names: None,
        gaps: Vec::new(),
    }
}

/// Every occurrence is an event at threshold 0, so the comparison covers
/// them all, not only the strong ones.
const THRESHOLD: f32 = 0.0;

/// An event as bits: primitive, onset, strength, observed fraction.
type EventBits = (u16, u64, u32, u32);

fn host_events(dict: &Dictionary, frames: &stprim::io::csv::Frames) -> Vec<EventBits> {
    // The host runs the device's solver with the device's settings.
    let options = StreamOptions {
        window: Some(128),
        threshold: Some(THRESHOLD),
        free_limit: Some(32),
        ..StreamOptions::default()
    };
    let run = stream_frames(
        dict,
        &frames.values,
        frames.channels,
        None,
        &options,
        |_| {},
    )
    .unwrap();
    // The same limits as the device's (the free set, the held frames), so
    // the same stops at them: the events must agree bit for bit even so.
    assert_eq!((run.config.free_limit, run.config.held_limit), (32, 16));
    run.events
        .iter()
        .map(|e| {
            (
                e.primitive as u16,
                e.onset().to_bits(),
                e.strength.to_bits(),
                e.observed.to_bits(),
            )
        })
        .collect()
}

fn device_events(
    trial: &str,
    corrupt: Option<(f64, u64)>,
) -> (Vec<EventBits>, stprim::link::ReplayRun, [u64; 2], u64) {
    let dict = Dictionary::load(&firmware("data/cmu35.json")).unwrap();
    let frames = walk(trial);
    let mut link = Link::new(simulated(), "simulated device");
    link.answer_timeout = std::time::Duration::from_millis(5);
    let info = link.hello().unwrap();
    let (values, channels, space) =
        frames_for_device(Some(&dict), &frames, &info, Path::new(trial)).unwrap();
    link.set_threshold(THRESHOLD).unwrap();
    if let Some((rate, seed)) = corrupt {
        link.inject_errors(rate, seed);
    }
    let run = replay_frames(&mut link, &values, channels, None, space, None).unwrap();
    let events = run
        .events
        .iter()
        .map(|e| {
            (
                e.primitive,
                e.onset().to_bits(),
                e.strength.to_bits(),
                e.observed.to_bits(),
            )
        })
        .collect();
    (
        events,
        run,
        [link.corrupted_packets, link.corrupted_delimiters],
        link.resends,
    )
}

#[test]
fn the_device_reports_the_hosts_events_bit_for_bit() {
    let dict = Dictionary::load(&firmware("data/cmu35.json")).unwrap();
    for trial in ["35_02", "35_03"] {
        let expect = host_events(&dict, &walk(trial));
        let (got, run, _, _) = device_events(trial, None);
        assert!(expect.len() > 2, "{trial}: {} events", expect.len());
        assert_eq!(got, expect, "{trial}");
        assert_eq!(run.counters.frames as usize, walk(trial).values.len() / 59);
        assert_eq!((run.counters.corrupt, run.counters.rejected), (0, 0));
        assert!(run.refused.is_empty());
    }
}

#[test]
fn a_line_corrupting_one_byte_in_a_hundred_loses_nothing() {
    let dict = Dictionary::load(&firmware("data/cmu35.json")).unwrap();
    let base = stprim_tests::seed_base(3);
    for seed in base..base + 3 {
        let expect = host_events(&dict, &walk("35_02"));
        let (got, run, [corrupted, merged], resends) = device_events("35_02", Some((0.01, seed)));
        // Every corrupted packet was noticed and counted by the device (a
        // corrupted byte can make one into two, a corrupted delimiter two
        // into one), sent again, and no event differs from the clean run.
        assert!(corrupted > 50, "seed {seed}: {corrupted}");
        // A packet whose delimiter was hit runs into the next: one for the
        // device.
        assert!(
            u64::from(run.counters.corrupt) >= corrupted - merged,
            "seed {seed}: {} of {corrupted} ({merged} delimiters)",
            run.counters.corrupt
        );
        assert!(resends >= corrupted, "seed {seed}");
        assert_eq!(got, expect, "seed {seed}");
        assert_eq!(run.counters.missing, 0);
    }
}

#[test]
fn the_test_configuration_is_the_firmwares() {
    let lib = std::fs::read_to_string(firmware("src/lib.rs")).unwrap();
    for (name, value) in [
        ("CHANNELS", 8),
        ("PRIMITIVES", 4),
        ("LENGTH", 64),
        ("WINDOW", 128),
        ("RAW", 0),
    ] {
        let line = format!("pub const {name}: usize = {value};");
        assert!(lib.contains(&line), "firmware/src/lib.rs lacks `{line}`");
    }
}

/// The firmware's data files are what `firmware/data/README.md` says.
#[test]
fn the_firmware_data_files_are_reproducible() {
    let dict = Dictionary::load(&firmware("data/cmu35.json")).unwrap();
    let mut bare = dict.clone();
    bare.preprocessing = None;
    assert_eq!(
        bare.to_blob().unwrap(),
        std::fs::read(firmware("data/cmu35.bin")).unwrap()
    );
    let s = stprim::synth::generate(&stprim::synth::SynthSpec::reference(1));
    assert_eq!(
        s.dictionary.to_blob().unwrap(),
        std::fs::read(firmware("data/reference.bin")).unwrap()
    );
    let frames = std::fs::read(firmware("data/reference-frames.bin")).unwrap();
    assert_eq!(frames.len(), 400 * 8 * 4);
    for (k, w) in frames.chunks_exact(4).enumerate() {
        let v = f32::from_le_bytes([w[0], w[1], w[2], w[3]]);
        // The frames went through `stprim synth`'s CSV (6 decimals).
        assert!(
            (f64::from(v) - s.frames[k]).abs() <= 5e-7 + 1e-7 * s.frames[k].abs(),
            "value {k}"
        );
    }
}
