//! Criterion benchmark of the streaming encoder on the reference instance
//! (synthetic, D = 8, P = 4, Q = 64, seed 1, 5% noise): frames per second
//! of `StreamEncoder::push` (the one solver, the device's and the host's)
//! with windows N = 128 (the reference device) and 256, at the default
//! configuration.
//!
//! `cargo bench -p stprim --bench stream`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use stprim::synth::{generate, SynthSpec};
use stprim_core::dictionary::Dictionary;
use stprim_core::stream::{StreamConfig, StreamEncoder};

fn bench_window<const N: usize>(c: &mut Criterion, frames: &[f32], dict: &Dictionary<8, 4, 64, 0>) {
    let config = StreamConfig::for_dictionary(dict, N);
    // The free set grows with the window (see `StreamConfig::free_limit`).
    let encoder =
        Box::new(StreamEncoder::<8, 4, 64, N, 64, 32>::new(dict, config).expect("config"));
    let mut group = c.benchmark_group("stream_D8_P4_Q64");
    group.sample_size(10);
    group.throughput(Throughput::Elements((frames.len() / 8) as u64));
    group.bench_function(format!("N{N}"), |b| {
        b.iter(|| {
            let mut enc = encoder.clone();
            let mut finals = 0usize;
            for (t, y) in frames.chunks_exact(8).enumerate() {
                let _ = enc.push(dict, t as i64, black_box(y), |_| finals += 1);
            }
            enc.flush(dict, |_| finals += 1);
            finals
        })
    });
    group.finish();
}

fn benches(c: &mut Criterion) {
    let s = generate(&SynthSpec::reference(1));
    let blob = s.dictionary.to_blob().expect("blob");
    let mut dict = Box::new(Dictionary::<8, 4, 64, 0>::new());
    dict.load(&blob).expect("blob");
    let frames: Vec<f32> = s.frames.iter().map(|&v| v as f32).collect();
    bench_window::<128>(c, &frames, &dict);
    bench_window::<256>(c, &frames, &dict);
}

criterion_group!(stream, benches);
criterion_main!(stream);
