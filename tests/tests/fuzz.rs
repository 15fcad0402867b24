//! The fuzz targets (`stprim_tests::fuzz`, run by libFuzzer from `fuzz/`)
//! on the stable toolchain: each over the seed corpus (the bundled data,
//! the firmware's blob, packets of every message kind) and a seeded stream
//! of mutations of it (bit flips, byte changes, insertions, deletions,
//! splices, truncations). `STPRIM_TEST_SEED` picks the stream,
//! `STPRIM_FUZZ_RUNS` its length per target (default 300).

use stprim_core::wire::{self, Code, DeviceCounters, Info, Kind, Message, Space, Values};
use stprim_tests::{fuzz, repo, seed_base};

/// SplitMix64: a seeded stream of mutation choices.
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn mutate(mix: &mut Mix, corpus: &[Vec<u8>], limit: usize) -> Vec<u8> {
    let mut v = corpus[mix.below(corpus.len())].clone();
    v.truncate(limit);
    for _ in 0..1 + mix.below(8) {
        let at = mix.below(v.len() + 1);
        match mix.below(7) {
            0 if at < v.len() => v[at] ^= 1 << mix.below(8),
            1 if at < v.len() => v[at] = mix.next() as u8,
            2 => v.insert(at, mix.next() as u8),
            3 if at < v.len() => {
                v.remove(at);
            }
            4 => {
                let other = &corpus[mix.below(corpus.len())];
                let from = mix.below(other.len());
                let n = mix.below(64).min(other.len() - from.min(other.len()));
                let piece: Vec<u8> = other[from..from + n].to_vec();
                v.splice(at..at, piece);
            }
            5 => v.truncate(at),
            _ => {
                // An interesting value over four bytes: NaN, infinity,
                // huge, subnormal, zero, all ones.
                let words: [u32; 6] = [0x7fc0_0000, 0x7f80_0000, 0x7f7f_ffff, 1, 0, u32::MAX];
                let w = words[mix.below(words.len())].to_le_bytes();
                let end = (at + 4).min(v.len());
                v.splice(at..end, w);
            }
        }
    }
    v.truncate(limit);
    v
}

fn file(path: &str, limit: usize) -> Vec<u8> {
    let mut v = std::fs::read(repo(path)).unwrap_or_else(|e| panic!("{path}: {e}"));
    v.truncate(limit);
    v
}

/// A packet of every message kind.
fn packets() -> Vec<Vec<u8>> {
    let values = [1.0f32, -2.5, 0.0, 3.25];
    let messages = [
        Message::Hello,
        Message::Reset,
        Message::Flush,
        Message::Frame {
            seq: 7,
            space: Space::Dictionary,
            values: Values::Floats(&values),
        },
        Message::SetThreshold(0.5),
        Message::DictBegin { len: 6188 },
        Message::DictChunk {
            offset: 0,
            data: &[1, 2, 3],
        },
        Message::DictCommit,
        Message::DictBuiltin,
        Message::Info(Info {
            protocol: 2,
            capacity_channels: 8,
            capacity_primitives: 4,
            capacity_length: 64,
            capacity_raw: 0,
            window: 128,
            latency: 64,
            channels: 8,
            raw_channels: 0,
            primitives: 3,
            dictionary_crc: 1,
            threshold: 0.5,
            delta: 1.3,
        }),
        Message::Event(wire::Event {
            seq: 9,
            primitive: 1,
            first: 40,
            centre: 2.5,
            strength: 0.8,
            observed: 1.0,
        }),
        Message::Status(wire::Status {
            seq: 9,
            residual_norm: 0.1,
            finals: 2,
            events: 1,
            counters: DeviceCounters::default(),
        }),
        Message::Ack {
            request: Some(Kind::Frame),
            code: Code::Ok,
            detail: 0,
        },
    ];
    let mut all = Vec::new();
    let mut stream = Vec::new();
    for m in messages {
        let mut out = [0u8; wire::MAX_PACKET];
        let n = m.encode(&mut out).expect("encode");
        all.push(out[..n].to_vec());
        stream.extend_from_slice(&out[..n]);
    }
    all.push(stream);
    all
}

/// Frames of the bundled example as the stream target reads them: a
/// step byte, then eight little-endian `f32`.
fn stream_corpus() -> Vec<Vec<u8>> {
    let text = String::from_utf8(file("data/example/frames.csv", usize::MAX)).unwrap();
    let mut v = Vec::new();
    for line in text.lines().skip(1).take(120) {
        v.push(1u8);
        let mut values: Vec<f32> = line
            .split(',')
            .filter_map(|x| x.trim().parse().ok())
            .collect();
        values.resize(8, 0.0);
        for x in values {
            v.extend_from_slice(&x.to_le_bytes());
        }
    }
    vec![v]
}

fn runs() -> usize {
    match std::env::var("STPRIM_FUZZ_RUNS") {
        Ok(v) => v
            .parse()
            .unwrap_or_else(|_| panic!("STPRIM_FUZZ_RUNS={v:?}: not a count")),
        Err(_) => 300,
    }
}

fn drive(name: &str, salt: u64, corpus: &[Vec<u8>], limit: usize, target: fn(&[u8])) {
    for input in corpus {
        target(&input[..input.len().min(limit)]);
    }
    let seed = seed_base(1) ^ salt;
    let mut mix = Mix(seed);
    for run in 0..runs() {
        let input = mutate(&mut mix, corpus, limit);
        let outcome = std::panic::catch_unwind(|| target(&input));
        assert!(
            outcome.is_ok(),
            "{name}: run {run} (STPRIM_TEST_SEED base {seed:#x}) panicked on {} bytes: {:02x?}",
            input.len(),
            &input[..input.len().min(256)]
        );
    }
}

#[test]
fn blob_target() {
    let corpus = vec![
        fuzz::builtin_blob().to_vec(),
        file("firmware/data/reference.bin", usize::MAX),
    ];
    drive("blob", 1, &corpus, 16 << 10, fuzz::blob);
}

#[test]
fn wire_target() {
    drive("wire", 2, &packets(), 4 << 10, fuzz::wire);
}

#[test]
fn device_target() {
    let mut corpus = packets();
    corpus.push(file("firmware/data/reference-frames.bin", 2048));
    drive("device", 3, &corpus, 4 << 10, fuzz::device);
}

#[test]
fn stream_target() {
    drive("stream", 4, &stream_corpus(), 2 << 10, fuzz::stream);
}

/// Inputs libFuzzer found a fault with (`fuzz/regressions/TARGET/`), each
/// through its target again.
#[test]
fn what_libfuzzer_found_stays_fixed() {
    type Target = fn(&[u8]);
    let targets: [(&str, Target); 1] = [("stream", fuzz::stream)];
    let mut ran = 0;
    for (name, target) in targets {
        let dir = repo(&format!("fuzz/regressions/{name}"));
        for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let path = entry.expect("directory entry").path();
            let input = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let outcome = std::panic::catch_unwind(|| target(&input));
            assert!(outcome.is_ok(), "{name}: {} fails again", path.display());
            ran += 1;
        }
    }
    assert!(ran > 0, "no regression inputs found");
}

#[test]
fn host_parsers_target() {
    let corpus = vec![
        file("data/example/frames.csv", 4096),
        file("data/example/mask.csv", 4096),
        file("data/example/truth.csv", 4096),
        file("data/example/dict.json", 1 << 20),
        file("data/cmu/35.asf", 1 << 20),
        b"STPCAP1\0".to_vec(),
    ];
    drive("host_parsers", 5, &corpus, 64 << 10, fuzz::host_parsers);
}

#[test]
fn amc_target() {
    let corpus = vec![file("data/cmu/35_01.amc", 8 << 10)];
    drive("amc", 6, &corpus, 16 << 10, fuzz::amc);
}
