//! The streaming solver against an independent receding horizon: after
//! every frame the window problem solved by Clarabel, the final
//! activations fixed (`stprim_tests::receding_horizon`).

use stprim::infer::stream::{stream_frames, StreamOptions};
use stprim::synth::{generate, SynthSpec};
use stprim_tests::Instance;

fn as_vector(acts: &[(usize, isize)], finals: &[stprim::io::csv::Activation]) -> Vec<f64> {
    let mut a = vec![0.0; acts.len()];
    for f in finals {
        let k = acts
            .iter()
            .position(|&(p, s)| p == f.primitive && s == f.onset)
            .expect("an activation of the instance");
        a[k] = f.strength;
    }
    a
}

#[test]
fn certified_stream_is_the_exact_receding_horizon() {
    let base = stprim_tests::seed_base(300);
    for seed in base..base + 4 {
        let spec = SynthSpec {
            channels: 2,
            lengths: vec![12, 18],
            frames: 110,
            noise: 0.1,
            seed,
            ..Default::default()
        };
        let s = generate(&spec);
        let dict = &s.dictionary;
        let qmax = 18;
        let delta = 1.3;
        let mask: Option<Vec<bool>> = (seed == base + 3).then(|| {
            (0..spec.frames)
                .map(|t| !(40..65).contains(&t) && t % 7 != 3)
                .collect()
        });
        let inst = Instance {
            channels: 2,
            lengths: dict.lengths.clone(),
            weights: dict.weights.clone(),
            stride: qmax * 2,
            frames: s.frames.clone(),
            mask: mask.clone(),
            delta,
        };
        let acts = inst.activations();
        let exact = |window: usize, latency: Option<usize>| StreamOptions {
            window: Some(window),
            latency,
            iterations: Some(500),
            certify: true,
            delta: Some(delta),
            ..Default::default()
        };
        let oracle = stprim_tests::oracle(&inst);
        let batch = oracle.objective;
        let run = stream_frames(
            dict,
            &s.frames,
            2,
            mask.as_deref(),
            &exact(256, None),
            |_| {},
        )
        .unwrap();
        let whole = inst.dense_objective(&as_vector(&acts, &run.finals));
        kkt_report(&inst, &as_vector(&acts, &run.finals));
        let ours = as_vector(&acts, &run.finals);
        for (k, &(p, s)) in acts.iter().enumerate() {
            if (ours[k] - oracle.activations[k]).abs() > 2e-3 {
                println!(
                    "  ({p}, {s}): ours {:.4} oracle {:.4}",
                    ours[k], oracle.activations[k]
                );
            }
        }
        println!(
            "seed {seed}: all live {whole:.6e} batch {batch:.6e} {:?}",
            run.counters
        );
        // f32 residuals round at about 1e-7 of the data's energy.
        let floor = 2e-7 * inst.energy();
        assert!(
            (whole - batch).abs() <= 1e-5 * batch + floor,
            "seed {seed}: all live {whole} vs batch {batch}"
        );
        let latency = 2 * qmax;
        let run = stream_frames(
            dict,
            &s.frames,
            2,
            mask.as_deref(),
            &exact(64, Some(latency)),
            |_| {},
        )
        .unwrap();
        let streamed = inst.dense_objective(&as_vector(&acts, &run.finals));
        let receding = stprim_tests::receding_horizon(&inst, latency).objective;
        println!(
            "seed {seed}: streamed {streamed:.6e}, receding horizon {receding:.6e}, batch {batch:.6e} {:?}",
            run.counters
        );
        // With frames missing a window's optimum is not unique (an
        // activation over missing frames only costs coverage), and which
        // one a solver picks changes what is final later (measured 1.1e-3,
        // ours the lower).
        let tolerance = if mask.is_some() { 2e-3 } else { 1e-5 };
        assert!(
            (streamed - receding).abs() <= tolerance * receding + floor,
            "seed {seed}: streamed {streamed} vs exact receding horizon {receding}"
        );
    }
}

fn kkt_report(inst: &Instance, a: &[f64]) {
    let l = inst.frame_count();
    let d = inst.channels;
    let acts = inst.activations();
    let mut r = vec![0.0; l * d];
    for t in 0..l {
        for c in 0..d {
            r[t * d + c] = -inst.frames[t * d + c];
        }
    }
    let mut cov = vec![0.0; l];
    for (k, &(p, s)) in acts.iter().enumerate() {
        for q in 0..inst.lengths[p] {
            let t = s + q as isize;
            if t >= 0 && (t as usize) < l {
                cov[t as usize] += a[k];
                for c in 0..d {
                    r[t as usize * d + c] += a[k] * inst.w(p, q, c);
                }
            }
        }
    }
    let (mut zero, mut free, mut one) = (0.0f64, 0.0f64, 0.0f64);
    let mut wn = 0.0f64;
    for (k, &(p, s)) in acts.iter().enumerate() {
        let mut g = 0.0;
        let mut tight = false;
        let mut w2 = 0.0;
        for q in 0..inst.lengths[p] {
            let t = s + q as isize;
            if t >= 0 && (t as usize) < l {
                tight |= cov[t as usize] > inst.delta - 1e-4;
                for c in 0..d {
                    g += inst.w(p, q, c) * r[t as usize * d + c];
                    w2 += inst.w(p, q, c).powi(2);
                }
            }
        }
        wn = wn.max(w2);
        if tight {
            continue;
        }
        if a[k] == 0.0 {
            zero = zero.max(-g);
        } else if a[k] >= 1.0 {
            one = one.max(g);
        } else {
            free = free.max(g.abs());
        }
    }
    let cmax = cov.iter().cloned().fold(0.0, f64::max);
    println!("kkt (frames not tight): at zero {zero:.3e}, free {free:.3e}, at one {one:.3e}; max coverage {cmax:.4}; max |w|^2 {wn:.3}");
}
