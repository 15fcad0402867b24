//! Criterion benchmark of the streaming encoder on the reference instance
//! (synthetic, D = 8, P = 4, Q = 64, seed 1, 5% noise): frames per second
//! of `StreamEncoder::push` (the device's path) with windows N = 128 and
//! 256 and the default configuration, and of `push_with` (the host's, with
//! the window solver) at N = 128, 256 and 512.
//!
//! `cargo bench -p stprim --bench stream`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use stprim::synth::{generate, SynthSpec};
use stprim_core::dictionary::Dictionary;
use stprim_core::stream::{StreamConfig, StreamEncoder, WindowWork};

fn bench_window<const N: usize>(c: &mut Criterion, frames: &[f32], dict: &Dictionary<8, 4, 64, 0>) {
    let config = StreamConfig::for_dictionary(dict, N);
    let encoder = Box::new(StreamEncoder::<8, 4, 64, N>::new(dict, config).expect("config"));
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

fn bench_window_solver<const N: usize>(
    c: &mut Criterion,
    frames: &[f32],
    dict: &Dictionary<8, 4, 64, 0>,
) {
    let config = StreamConfig::for_dictionary(dict, N);
    let encoder = Box::new(StreamEncoder::<8, 4, 64, N>::new(dict, config).expect("config"));
    let (reals, indices) = encoder.window_work_len(dict);
    let (mut reals, mut indices) = (vec![0.0f64; reals], vec![0usize; indices]);
    let mut group = c.benchmark_group("stream_window_solver_D8_P4_Q64");
    group.sample_size(10);
    group.throughput(Throughput::Elements((frames.len() / 8) as u64));
    group.bench_function(format!("N{N}"), |b| {
        b.iter(|| {
            let mut enc = encoder.clone();
            let mut work = WindowWork {
                reals: &mut reals,
                indices: &mut indices,
            };
            let mut finals = 0usize;
            for (t, y) in frames.chunks_exact(8).enumerate() {
                let _ = enc.push_with(dict, t as i64, black_box(y), &mut work, |_| finals += 1);
            }
            enc.flush_with(dict, &mut work, |_| finals += 1);
            finals
        })
    });
    group.finish();
}

fn benches(c: &mut Criterion) {
    let s = generate(&SynthSpec {
        channels: 8,
        lengths: vec![64; 4],
        frames: 2000,
        noise: 0.05,
        seed: 1,
        ..Default::default()
    });
    let blob = s.dictionary.to_blob().expect("blob");
    let mut dict = Box::new(Dictionary::<8, 4, 64, 0>::new());
    dict.load(&blob).expect("blob");
    let frames: Vec<f32> = s.frames.iter().map(|&v| v as f32).collect();
    bench_window::<128>(c, &frames, &dict);
    bench_window::<256>(c, &frames, &dict);
    bench_window_solver::<128>(c, &frames, &dict);
    bench_window_solver::<256>(c, &frames, &dict);
    bench_window_solver::<512>(c, &frames, &dict);
}

criterion_group!(stream, benches);
criterion_main!(stream);
