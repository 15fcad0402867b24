//! The matching-pursuit H-step against a naive reference written
//! independently: every atom an explicit vector over the whole sequence,
//! every scalar product recomputed from scratch at every pick.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use stprim::baselines::mp::pursuit;
use stprim_core::model::Primitives;

#[allow(clippy::too_many_arguments)] // a reference implementation, spelled out
fn naive(
    d: usize,
    lengths: &[usize],
    w: &[f64],
    stride: usize,
    y: &[f64],
    mask: &[bool],
    threshold: f64,
    refractory: bool,
) -> (Vec<(usize, isize, f64)>, Option<usize>) {
    let l = y.len() / d;
    // Atoms: (p, s, vector over L·D restricted to observed frames).
    let mut atoms = Vec::new();
    for (p, &q_len) in lengths.iter().enumerate() {
        for s in 1 - q_len as isize..l as isize {
            let mut v = vec![0.0; l * d];
            for q in 0..q_len {
                let t = s + q as isize;
                if t >= 0 && (t as usize) < l && mask[t as usize] {
                    for c in 0..d {
                        v[t as usize * d + c] = w[p * stride + q * d + c];
                    }
                }
            }
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if n > 0.0 {
                atoms.push((p, s, v.iter().map(|x| x / n).collect::<Vec<f64>>(), n));
            }
        }
    }
    let mut r: Vec<f64> = (0..l * d)
        .map(|i| if mask[i / d] { y[i] } else { 0.0 })
        .collect();
    let mut allowed = vec![true; atoms.len()];
    let mut picks = Vec::new();
    let mut tie = None;
    for _ in 0..10_000 {
        let mut best = None;
        let mut second = f64::NEG_INFINITY;
        for (k, (_, _, v, _)) in atoms.iter().enumerate() {
            if !allowed[k] {
                continue;
            }
            let c: f64 = v.iter().zip(&r).map(|(a, b)| a * b).sum();
            match best {
                Some((_, bc)) if c <= bc => second = second.max(c),
                _ => {
                    second = second.max(best.map_or(f64::NEG_INFINITY, |(_, bc)| bc));
                    best = Some((k, c));
                }
            }
        }
        let Some((k, c)) = best else { break };
        if c < threshold {
            break;
        }
        // Two atoms within rounding of the best (exact ties are common: with
        // one channel, every atom that sees a single frame is that frame's
        // unit vector): either pick is matching pursuit, and the two
        // implementations' rounding decides.
        if tie.is_none() && c - second <= 1e-9 * (1.0 + c.abs()) {
            tie = Some(picks.len());
        }
        let (p, s, v, n) = &atoms[k];
        for (ri, vi) in r.iter_mut().zip(v) {
            *ri -= c * vi;
        }
        picks.push((*p, *s, c / n));
        if refractory {
            for (j, (pp, ss, _, _)) in atoms.iter().enumerate() {
                if pp == p && (ss - s).abs() < lengths[*p] as isize {
                    allowed[j] = false;
                }
            }
        }
    }
    (picks, tie)
}

#[test]
fn pursuit_matches_a_naive_reference() {
    let base = stprim_tests::seed_base(1100);
    let mut compared_cases = 0usize;
    for case in 0..24u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(base + case);
        let d = 1 + (case % 3) as usize;
        let lengths = vec![3 + (case % 4) as usize, 5];
        let stride = 8 * d;
        let w: Vec<f64> = (0..2 * stride).map(|_| rng.random::<f64>() - 0.3).collect();
        let l = 20 + (case % 5) as usize;
        let y: Vec<f64> = (0..l * d)
            .map(|_| rng.random::<f64>() * 2.0 - 0.5)
            .collect();
        let mask: Vec<bool> = (0..l)
            .map(|t| case % 3 != 0 || !(5..9).contains(&t))
            .collect();
        let refractory = case % 2 == 1;
        let threshold = 0.05 + 0.05 * (case % 3) as f64;
        let prims = Primitives::new(d, &lengths, &w, stride).unwrap();
        let (mut picks, tie) = naive(d, &lengths, &w, stride, &y, &mask, threshold, refractory);
        // Compared up to the first near tie (and as many picks of it on).
        let compared = tie.unwrap_or(picks.len());
        picks.truncate(compared);
        let acts = pursuit(&prims, &y, Some(&mask), threshold, refractory, compared);
        let mut expect = vec![0.0; acts.len()];
        for &(p, s, a) in &picks {
            expect[prims.activation_index(p, s, l)] += a;
        }
        // A tie at the first pick leaves nothing to compare in that case.
        compared_cases += usize::from(!picks.is_empty());
        for (i, (a, b)) in acts.iter().zip(&expect).enumerate() {
            assert!(
                (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                "case {case} atom {i}: {a} vs {b}"
            );
        }
        if refractory {
            // At most one pick per primitive in any window of its length.
            for (p, &q) in lengths.iter().enumerate() {
                let onsets: Vec<isize> = picks.iter().filter(|x| x.0 == p).map(|x| x.1).collect();
                for a in &onsets {
                    for b in &onsets {
                        assert!(a == b || (a - b).abs() >= q as isize, "case {case}");
                    }
                }
            }
        }
    }
    assert!(
        compared_cases >= 20,
        "only {compared_cases} of 24 cases had picks before a tie"
    );
}

/// MP's least-squares W-step (normal equations) reaches the objective of the
/// W-step solver with no smoothness and no group norm, an independent
/// method (proximal gradient), and its gradient vanishes.
#[test]
fn the_least_squares_w_step_is_optimal() {
    use stprim::learn::wstep::{solve, GroupNorm, Sequence, WProblem};
    let base = stprim_tests::seed_base(1200);
    for case in 0..8u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(base + case);
        let d = 1 + (case % 3) as usize;
        let lengths = vec![4 + (case % 3) as usize, 6];
        let stride = 6 * d;
        let l = 40;
        let seqs_data: Vec<(Vec<f64>, Vec<f64>)> = (0..2)
            .map(|_| {
                let n: usize = lengths.iter().map(|q| l + q - 1).sum();
                let acts = (0..n)
                    .map(|_| {
                        if rng.random::<f64>() < 0.2 {
                            rng.random::<f64>()
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let frames = (0..l * d)
                    .map(|_| rng.random::<f64>() * 2.0 - 1.0)
                    .collect();
                (frames, acts)
            })
            .collect();
        let pairs: Vec<(&[f64], &[f64])> = seqs_data
            .iter()
            .map(|(f, a)| (f.as_slice(), a.as_slice()))
            .collect();
        let mut w = vec![0.1; 2 * stride];
        stprim::baselines::mp::least_squares_w(&lengths, d, &pairs, &mut w);
        let seqs: Vec<Sequence> = seqs_data
            .iter()
            .map(|(f, a)| Sequence {
                frames: f,
                mask: None,
                activations: a,
            })
            .collect();
        let problem = WProblem {
            channels: d,
            lengths: &lengths,
            sequences: &seqs,
            lambda: 0.0,
            lambda_per_primitive: None,
            majorized: None,
            eta: 0.0,
            norm: GroupNorm::L211,
        };
        let ours = problem.smooth(&w);
        let mut v = vec![0.1; 2 * stride];
        let report = solve(&problem, &mut v, 1e-10, 200_000);
        assert!(
            ours <= report.objective * (1.0 + 1e-8) + 1e-12,
            "case {case}: {ours} vs {}",
            report.objective
        );
        let mut g = vec![0.0; w.len()];
        problem.gradient(&w, &mut g);
        let gn = g.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(gn <= 1e-6 * (1.0 + ours), "case {case}: gradient {gn}");
    }
}
