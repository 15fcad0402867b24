//! Synthetic ground truth: smooth random primitives, non-overlapping onsets,
//! noise. Seeded and deterministic, for examples, tests and benchmarks.

use crate::csv::Activation;
use crate::dictionary::Dictionary;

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

/// Generates smooth primitives (sums of three sinusoids under a raised-cosine
/// window) and a sequence of back-to-back occurrences with random gaps and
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
                        let window = 0.5 - 0.5 * (std::f64::consts::TAU * x).cos();
                        col[c] += a * window * (std::f64::consts::TAU * f * x + ph).sin();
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
