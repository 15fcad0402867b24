//! Synthetic ground truth: smooth random primitives, non-overlapping onsets,
//! noise. Seeded and deterministic, for examples, tests and benchmarks.

use crate::io::csv::Activation;
use crate::io::dictionary::Dictionary;

/// SplitMix64: a tiny, well-known, seedable generator (enough for test data).
#[derive(Debug, Clone)]
pub struct SplitMix(u64);

impl SplitMix {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.uniform().max(f64::MIN_POSITIVE);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// What to generate.
#[derive(Debug, Clone)]
pub struct SynthSpec {
    /// Channels D.
    pub channels: usize,
    /// Lengths of the true primitives.
    pub lengths: Vec<usize>,
    /// Frames L.
    pub frames: usize,
    /// Noise standard deviation, relative to the signal RMS.
    pub noise: f64,
    /// Seed.
    pub seed: u64,
    /// Fraction of a primitive's length in each of its two cosine ramps
    /// from and to rest: 0.5 is a raised-cosine (Hann) window over the whole
    /// primitive, 0.1 a plateau with short ramps (a Tukey window).
    pub taper: f64,
}

impl Default for SynthSpec {
    fn default() -> Self {
        SynthSpec {
            channels: 3,
            lengths: vec![30],
            frames: 600,
            noise: 0.05,
            seed: 1,
            taper: 0.5,
        }
    }
}

impl SynthSpec {
    /// The firmware's reference configuration (D = 8, P = 4 primitives of
    /// Q = 64 frames, 2000 frames, 5 % noise) at `seed`: what
    /// `stprim synth --channels 8 --lengths 64,64,64,64 --frames 2000 --seed S`
    /// writes, and what the benchmarks and the streaming figures use.
    pub fn reference(seed: u64) -> SynthSpec {
        SynthSpec {
            channels: 8,
            lengths: vec![64; 4],
            frames: 2000,
            noise: 0.05,
            seed,
            ..Default::default()
        }
    }
}

/// The window of [`SynthSpec::taper`] at `x ∈ [0, 1]` along a primitive.
fn window(x: f64, taper: f64) -> f64 {
    let ramp = |u: f64| 0.5 - 0.5 * (std::f64::consts::PI * u / taper).cos();
    if taper >= 0.5 {
        0.5 - 0.5 * (std::f64::consts::TAU * x).cos()
    } else if taper <= 0.0 {
        1.0
    } else if x < taper {
        ramp(x)
    } else if x > 1.0 - taper {
        ramp(1.0 - x)
    } else {
        1.0
    }
}

/// A generated sequence with its truth.
#[derive(Debug, Clone)]
pub struct Synthetic {
    /// The true primitives.
    pub dictionary: Dictionary,
    /// Frames, `L · D`.
    pub frames: Vec<f64>,
    /// The true activations (nonzero ones).
    pub truth: Vec<Activation>,
}

/// Generates smooth primitives (sums of three sinusoids under the window of
/// [`SynthSpec::taper`]) and a sequence of back-to-back occurrences with random gaps and
/// strengths in `[0.6, 1]`, so that coverage never exceeds 1.
pub fn generate(spec: &SynthSpec) -> Synthetic {
    let mut rng = SplitMix::new(spec.seed);
    let d = spec.channels;
    let prims: Vec<Vec<Vec<f64>>> = spec
        .lengths
        .iter()
        .map(|&q| {
            let mut cols = vec![vec![0.0; d]; q];
            for c in 0..d {
                for _ in 0..3 {
                    let f = rng.range(0.5, 3.0);
                    let ph = rng.range(0.0, std::f64::consts::TAU);
                    let a = rng.range(0.3, 1.0);
                    for (k, col) in cols.iter_mut().enumerate() {
                        let x = (k as f64 + 0.5) / q as f64;
                        col[c] +=
                            a * window(x, spec.taper) * (std::f64::consts::TAU * f * x + ph).sin();
                    }
                }
            }
            cols
        })
        .collect();
    let dictionary = Dictionary::from_frames(d, &prims);
    let mut truth = Vec::new();
    let mut t = (rng.uniform() * 10.0) as isize;
    while (t as usize) < spec.frames {
        let p = (rng.next_u64() % spec.lengths.len() as u64) as usize;
        let q = spec.lengths[p] as isize;
        if t + q > spec.frames as isize {
            break;
        }
        truth.push(Activation {
            primitive: p,
            onset: t,
            strength: rng.range(0.6, 1.0),
        });
        t += q + (rng.uniform() * q as f64 * 0.5) as isize;
    }
    let mut frames = vec![0.0; spec.frames * d];
    for a in &truth {
        for (q, col) in prims[a.primitive].iter().enumerate() {
            let t = a.onset as usize + q;
            for c in 0..d {
                frames[t * d + c] += a.strength * col[c];
            }
        }
    }
    let rms = (frames.iter().map(|v| v * v).sum::<f64>() / frames.len().max(1) as f64).sqrt();
    for v in frames.iter_mut() {
        *v += spec.noise * rms * rng.normal();
    }
    Synthetic {
        dictionary,
        frames,
        truth,
    }
}

/// Best alignment of a learned primitive to a true one (columns `Q × D`
/// each): the lag `ℓ` and normalized cross-correlation
/// `⟨truth_{j+ℓ}, learned_j⟩ / (‖truth‖ ‖learned‖)` summed over the columns
/// that overlap, maximized over `ℓ`. A learned onset `s` then corresponds to
/// the true onset `s − ℓ`.
pub fn align(truth: &[Vec<f64>], learned: &[Vec<f64>]) -> (f64, isize) {
    let norm = |w: &[Vec<f64>]| w.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
    let scale = norm(truth) * norm(learned);
    if scale == 0.0 {
        return (0.0, 0);
    }
    let (qt, ql) = (truth.len() as isize, learned.len() as isize);
    (-(ql - 1)..qt)
        .map(|lag| {
            let dot: f64 = (0..ql)
                .filter(|j| (0..qt).contains(&(j + lag)))
                .map(|j| {
                    let (a, b) = (&truth[(j + lag) as usize], &learned[j as usize]);
                    a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()
                })
                .sum();
            (dot / scale, lag)
        })
        .fold(
            (f64::NEG_INFINITY, 0),
            |best, c| if c.0 > best.0 { c } else { best },
        )
}

/// Matches of `found` onsets `(primitive, onset)` to `truth` ones of the same
/// primitive within `tolerance` frames, one to one and greedily in order:
/// (matched, extra, missed).
pub fn match_onsets(
    truth: &[(usize, isize)],
    found: &[(usize, isize)],
    tolerance: isize,
) -> (usize, usize, usize) {
    match_nearest(truth, found, |t, f| {
        let d = (t.1 - f.1).abs();
        (t.0 == f.0 && d <= tolerance).then_some(d as f64)
    })
}

/// One-to-one matching of `found` to `truth`, greedily in `found`'s order,
/// each to the nearest unused truth that `distance` accepts (`None`: not a
/// match): (matched, extra, missed).
pub fn match_nearest<T, U>(
    truth: &[T],
    found: &[U],
    distance: impl Fn(&T, &U) -> Option<f64>,
) -> (usize, usize, usize) {
    let mut used = vec![false; truth.len()];
    let (mut matched, mut extra) = (0, 0);
    for f in found {
        let hit = (0..truth.len())
            .filter(|&i| !used[i])
            .filter_map(|i| distance(&truth[i], f).map(|d| (i, d)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match hit {
            Some((i, _)) => {
                used[i] = true;
                matched += 1;
            }
            None => extra += 1,
        }
    }
    (matched, extra, used.iter().filter(|u| !**u).count())
}

/// F1 score of a `(matched, extra, missed)` count (1 when both are empty).
pub fn f1((matched, extra, missed): (usize, usize, usize)) -> f64 {
    if matched + extra + missed == 0 {
        return 1.0;
    }
    2.0 * matched as f64 / (2 * matched + extra + missed) as f64
}
