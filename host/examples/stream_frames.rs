//! Streams the reference instance (synthetic, D = 8, P = 4, Q = 64, 2000
//! frames) through a core `StreamEncoder<8, 4, 64, N>` with `N = 128` or
//! `256`, for instruction counts under callgrind:
//!
//! ```sh
//! cargo build --release -p stprim --example stream_frames
//! valgrind --tool=callgrind --toggle-collect='*StreamEncoder*push*' \
//!     target/release/examples/stream_frames 256 [REPEAT]
//! ```
//!
//! The instructions collected divided by the frames printed is the cost of
//! one `push`. `REPEAT` loops the recording (indices continue), so that the
//! start of the stream, where activations with onsets before the first frame
//! need extra bookkeeping, weighs less: the steady-state cost.

use stprim::synth::{generate, SynthSpec};
use stprim_core::dictionary::Dictionary;
use stprim_core::stream::{StreamConfig, StreamEncoder};

fn run<const N: usize>(frames: &[f32], blob: &[u8], repeat: usize) -> (usize, usize) {
    let mut dict = Box::new(Dictionary::<8, 4, 64, 0>::new());
    dict.load(blob).expect("blob");
    let mut config = StreamConfig::for_dictionary(&*dict, N);
    if let Some(k) = std::env::var("STPRIM_ITERATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        config.iterations = k;
    }
    if let Some(k) = std::env::var("STPRIM_PRICING")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        config.pricing = k;
    }
    let mut enc = Box::new(StreamEncoder::<8, 4, 64, N>::new(&*dict, config).expect("config"));
    let mut finals = 0;
    for (t, y) in frames
        .chunks_exact(8)
        .cycle()
        .take(repeat * frames.len() / 8)
        .enumerate()
    {
        let _ = enc.push(&*dict, t as i64, y, |_| finals += 1);
    }
    if std::env::var_os("STPRIM_COUNTERS").is_some() {
        eprintln!("{:?}", enc.counters());
    }
    enc.flush(&*dict, |_| finals += 1);
    (repeat * frames.len() / 8, finals)
}

fn main() {
    let window: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(128);
    let s = generate(&SynthSpec::reference(1));
    let blob = s.dictionary.to_blob().expect("blob");
    let frames: Vec<f32> = s.frames.iter().map(|&v| v as f32).collect();
    let repeat: usize = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let (n, finals) = match window {
        256 => run::<256>(&frames, &blob, repeat),
        _ => run::<128>(&frames, &blob, repeat),
    };
    println!("window {window}: {n} frames, {finals} final activations");
}
