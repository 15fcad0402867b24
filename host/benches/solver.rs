//! Criterion benchmark of the exact batch activation solver on the reference
//! instance: D = 8 channels, P = 4 primitives of Q = 64 frames, L = 2000
//! frames, δ = 1.3, synthetic data (seed 1, 5% noise), in f64 and f32,
//! from the cold start and from the optimum's own support; and
//! `stprim encode`'s solve (`stprim::infer::encode::encode`: the streaming
//! encoder's answer as the start, then the same exact solve from it).
//!
//! `cargo bench -p stprim --bench solver`

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use stprim::synth::{generate, SynthSpec};
use stprim_core::model::Primitives;
use stprim_core::problem::Problem;
use stprim_core::solver::{solve, solve_near, Outcome, Settings, Workspace};
use stprim_core::Real;

fn reference() -> stprim::synth::Synthetic {
    generate(&SynthSpec::reference(1))
}

fn bench_type<T: Real>(c: &mut Criterion, name: &str) {
    let s = reference();
    let d = &s.dictionary;
    let weights: Vec<T> = d.weights.iter().map(|&v| T::of(v)).collect();
    let frames: Vec<T> = s.frames.iter().map(|&v| T::of(v)).collect();
    let prims = Primitives::new(d.channels, &d.lengths, &weights, d.stride()).expect("valid");
    let problem = Problem {
        primitives: prims,
        frames: &frames,
        mask: None,
        delta: T::of(1.3),
    };
    let len = problem.workspace_len();
    let mut reals = vec![T::ZERO; len.reals];
    let mut indices = vec![0usize; len.indices];
    let mut a = vec![T::ZERO; problem.activation_len()];
    let settings = Settings::<T>::default();
    let cert = solve(
        &problem,
        &settings,
        &mut a,
        Workspace {
            reals: &mut reals,
            indices: &mut indices,
        },
    );
    eprintln!(
        "{name}: n = {} activations, outcome {:?}, {} iterations, gap {:.2e}, objective {:.6e}, workspace {} MiB",
        a.len(),
        cert.outcome,
        cert.iterations,
        cert.gap.to_f64(),
        cert.objective.to_f64(),
        (len.reals * core::mem::size_of::<T>() + len.indices * 8) >> 20
    );
    assert!(!matches!(cert.outcome, Outcome::BadInput(_)));
    let mut group = c.benchmark_group("batch_solver_D8_P4_Q64_L2000");
    group.sample_size(10);
    group.bench_function(name, |b| {
        b.iter(|| {
            solve(
                black_box(&problem),
                &settings,
                &mut a,
                Workspace {
                    reals: &mut reals,
                    indices: &mut indices,
                },
            )
        })
    });
    // Training's case: the same problem again, the rounds started from the
    // optimum's support (`solve_near`).
    let optimum = a.clone();
    group.bench_function(format!("{name}, from the optimum's support"), |b| {
        b.iter(|| {
            a.copy_from_slice(&optimum);
            solve_near(
                black_box(&problem),
                &settings,
                &mut a,
                Workspace {
                    reals: &mut reals,
                    indices: &mut indices,
                },
            )
        })
    });
    group.finish();
}

/// What `stprim encode` runs: the stream's final activations as the start
/// of the exact `f64` solve.
fn bench_encode(c: &mut Criterion) {
    let s = reference();
    let first =
        stprim::infer::encode::encode(&s.dictionary, &s.frames, None, 1.3).expect("encodes");
    eprintln!(
        "encode: outcome {:?}, {} iterations, gap {:.2e}, objective {:.6e}",
        first.certificate.outcome,
        first.certificate.iterations,
        first.certificate.gap,
        first.certificate.objective
    );
    let mut group = c.benchmark_group("batch_solver_D8_P4_Q64_L2000");
    group.sample_size(10);
    group.bench_function("encode (f64, from the stream's answer)", |b| {
        b.iter(|| stprim::infer::encode::encode(&s.dictionary, black_box(&s.frames), None, 1.3))
    });
    group.finish();
}

fn benches(c: &mut Criterion) {
    bench_encode(c);
    bench_type::<f64>(c, "f64");
    bench_type::<f32>(c, "f32");
}

criterion_group!(solver, benches);
criterion_main!(solver);
