//! The fuzz targets' bodies, one function a target: `fuzz/` runs them under
//! libFuzzer (`cargo +nightly fuzz run NAME`), `tests/tests/fuzz.rs` runs
//! them on the stable toolchain over the seed corpus and a seeded random
//! stream of mutations. Each takes arbitrary bytes, must not panic, and
//! checks what must hold of any input (round trips, finite and feasible
//! activations, counters that add up).

use std::path::Path;
use stprim_core::dictionary::Dictionary;
use stprim_core::stream::{Output, StreamConfig, StreamEncoder};
use stprim_core::wire::{Decoder, Message, MAX_PACKET};

/// The firmware's capacities: D = 8, P = 4, Q = 64, raw channels 59.
type DeviceDictionary = Dictionary<8, 4, 64, 59>;

/// The built-in dictionary of the firmware (a real, valid blob).
pub fn builtin_blob() -> &'static [u8] {
    include_bytes!("../../firmware/data/cmu35.bin")
}

/// A blob parsed whole and uploaded in chunks whose sizes the input's bytes
/// pick: both succeed or fail alike, and a loaded dictionary has finite
/// weights and a CRC that matches a reload.
pub fn blob(data: &[u8]) {
    let mut whole = Box::new(DeviceDictionary::new());
    let direct = whole.load(data);
    let mut chunked = Box::new(DeviceDictionary::new());
    let mut upload = chunked.begin_upload(data.len());
    let mut rest = data;
    let mut size = 1 + usize::from(data.first().copied().unwrap_or(0));
    let mut refused = false;
    while !rest.is_empty() {
        let n = size.min(rest.len());
        if chunked.upload_chunk(&mut upload, &rest[..n]).is_err() {
            refused = true;
            break;
        }
        rest = &rest[n..];
        size = 1 + (size * 7 + 3) % 300;
    }
    let finished = !refused && chunked.finish_upload(&upload).is_ok();
    assert_eq!(
        direct.is_ok(),
        finished,
        "a blob loads whole ({direct:?}) but not in chunks, or back"
    );
    if direct.is_ok() {
        assert_eq!(whole.crc(), chunked.crc());
        let prims = whole.primitives();
        for p in 0..prims.count() {
            assert!(prims.primitive(p).iter().all(|w| w.is_finite()));
        }
    }
}

/// Bytes through the streaming decoder, in chunks: every message it returns
/// encodes back to a packet that decodes to the same message.
pub fn wire(data: &[u8]) {
    let mut decoder = Decoder::new();
    let mut packets = 0u64;
    let mut out = [0u8; MAX_PACKET];
    let mut check = |m: Message<'_>| {
        let n = m.encode(&mut out).expect("a decoded message fits a packet");
        let mut again = None;
        Decoder::new().feed(&out[..n], |r| again = Some(r.map(message_bits)));
        assert_eq!(again, Some(Ok(message_bits(m))), "round trip");
    };
    for chunk in data.chunks(1 + usize::from(data.first().copied().unwrap_or(0) % 64)) {
        decoder.feed(chunk, |r| {
            packets += 1;
            if let Ok(m) = r {
                check(m);
            }
        });
    }
    let c = decoder.counters();
    assert!(u64::from(c.corrupt) <= packets);
}

/// A message as comparable bytes (frames carry borrowed values).
fn message_bits(m: Message<'_>) -> Vec<u8> {
    let mut out = vec![0u8; MAX_PACKET];
    let n = m.encode(&mut out).unwrap_or(0);
    out.truncate(n);
    out
}

/// The firmware's application fed the bytes: every byte it sends back is a
/// well-formed message.
pub fn device(data: &[u8]) {
    type FirmwareDevice = stprim_core::device::Device<'static, 8, 4, 64, 128, 0>;
    let mut device = Box::new(FirmwareDevice::new());
    device
        .start(builtin_blob())
        .expect("the built-in dictionary");
    let mut sent = Vec::new();
    for chunk in data.chunks(1 + data.len() % 97) {
        device.receive(chunk, &mut |b: &[u8]| sent.extend_from_slice(b));
    }
    let mut decoder = Decoder::new();
    decoder.feed(&sent, |r| {
        assert!(r.is_ok(), "the device sent a corrupt packet: {r:?}");
    });
}

/// Frames made of the input's bytes (any `f32`, NaN, huge, subnormal;
/// indices that skip, repeat or go back) through the streaming encoder with
/// the built-in dictionary, ended by a flush when the first byte is odd:
/// every final activation finite and in `[0, 1]`, every frame's coverage of
/// final activations at most δ, and the counters add up.
pub fn stream(data: &[u8]) {
    let mut dict = Box::new(Dictionary::<8, 4, 64, 0>::new());
    // The built-in blob carries no projection: `M = 0` takes it.
    dict.load(builtin_blob()).expect("the built-in dictionary");
    let mut config = StreamConfig::for_dictionary(&*dict, 128);
    // One input in eight certifies every frame (a correlation of the
    // window a pricing pass): its gaps are bounds, finite and ≥ 0.
    config.certify = data.get(1).is_some_and(|b| b & 7 == 7);
    let delta = config.delta;
    let mut encoder =
        Box::new(StreamEncoder::<8, 4, 64, 128>::new(&*dict, config).expect("config"));
    let mut coverage = std::collections::BTreeMap::<i64, f32>::new();
    let lengths: Vec<usize> = dict.primitives().lengths().to_vec();
    let mut finals = |o: Output| {
        if let Output::Activation(a) = o {
            assert!(
                a.strength.is_finite() && (0.0..=1.0).contains(&a.strength),
                "{a:?}"
            );
            for t in a.onset..a.onset + lengths[a.primitive] as i64 {
                *coverage.entry(t).or_default() += a.strength;
            }
        }
    };
    let (mut index, mut pushes) = (0i64, 0u64);
    for chunk in data.chunks(33) {
        let step = i64::from(chunk[0] as i8 % 4);
        index += step;
        let mut frame = [0.0f32; 8];
        for (v, b) in frame.iter_mut().zip(chunk[1..].chunks_exact(4)) {
            *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        pushes += 1;
        if let Ok(report) = encoder.push(&*dict, index, &frame, &mut finals) {
            assert_eq!(report.gap.is_some(), config.certify, "{report:?}");
            assert!(
                report.gap.is_none_or(|g| g.is_finite() && g >= 0.0),
                "{report:?}"
            );
        }
    }
    // The end of a stream runs the certified solve to the last frame's
    // optimum (hundreds of times a frame's work): every other input.
    if data.first().is_some_and(|b| b & 1 == 1) {
        encoder.flush(&*dict, &mut finals);
    }
    let c = encoder.counters();
    assert_eq!(c.frames + c.rejected, pushes, "{c:?}");
    for (t, v) in coverage {
        assert!(
            v <= delta * (1.0 + 1e-4),
            "frame {t}: coverage {v} over δ {delta}"
        );
    }
}

/// The host's parsers on the bytes as text (and as bytes where the format
/// is binary): errors, never a panic.
pub fn host_parsers(data: &[u8]) {
    let path = Path::new("fuzz-input");
    let text = String::from_utf8_lossy(data);
    let _ = stprim::io::csv::parse_frames(&text, path, &[]);
    let _ = stprim::io::csv::parse_frames(&text, path, &[3, 59]);
    let _ = stprim::io::csv::parse_mask(&text, path);
    let _ = stprim::io::csv::parse_activations(&text, path);
    let _ = stprim::io::bvh::parse_bvh(&text, path);
    if let Ok(skeleton) = stprim::io::mocap::parse_asf(&text, path) {
        let _ = stprim::io::mocap::parse_amc(&text, path, &skeleton);
    }
    let _ = stprim::io::dictionary::Dictionary::from_bytes(data, path);
    let _ = stprim::link::parse_capture(data, path);
    for (k, line) in text.lines().enumerate() {
        let _ = stprim::io::lines::parse_line(line, &[3, 8], k == 0);
    }
}

/// AMC text against the bundled CMU skeleton (the AMC parser needs one).
pub fn amc(data: &[u8]) {
    let skeleton = cmu_skeleton();
    let text = String::from_utf8_lossy(data);
    if let Ok(m) = stprim::io::mocap::parse_amc(&text, Path::new("fuzz.amc"), skeleton) {
        assert!(
            m.values.iter().all(|v| v.is_finite()),
            "non-finite AMC value"
        );
    }
}

fn cmu_skeleton() -> &'static stprim::io::mocap::Skeleton {
    static SKELETON: std::sync::OnceLock<stprim::io::mocap::Skeleton> = std::sync::OnceLock::new();
    SKELETON.get_or_init(|| {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cmu/35.asf");
        stprim::io::mocap::read_asf(&path).expect("the bundled skeleton")
    })
}
