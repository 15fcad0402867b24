//! The primitives' starting lengths: the period of periodic motion
//! ([`principal_period`], [`cycle_lengths`], as the paper's experiments
//! start), `--length auto` on any data ([`auto_lengths`]), and explicit
//! `--length` lists ([`parse_lengths`]).

use crate::error::{Error, Result};

/// Principal period of a signal (frames): the lag in `lo..hi` of the largest
/// autocorrelation of its mean-removed values.
pub fn principal_period(x: &[f64], lo: usize, hi: usize) -> usize {
    let n = x.len();
    let mean = x.iter().sum::<f64>() / n.max(1) as f64;
    let c = |lag: usize| {
        (0..n - lag)
            .map(|t| (x[t] - mean) * (x[t + lag] - mean))
            .sum::<f64>()
            / (n - lag) as f64
    };
    let hi = hi.min(n.saturating_sub(1) / 2 + 1).max(lo + 1);
    (lo..hi)
        .max_by(|&a, &b| c(a).total_cmp(&c(b)))
        .unwrap_or(lo)
}

/// Lengths `T`, `1.5 T`, `2 T`, … (one a primitive) from the principal
/// period `T` of the first channel of `first`: the gait cycle of periodic
/// motion such as walking, as the paper's experiments start from it.
pub fn cycle_lengths(first: &[f64], channels: usize, primitives: usize) -> Vec<usize> {
    let x: Vec<f64> = first.chunks_exact(channels).map(|f| f[0]).collect();
    let t = principal_period(&x, 8, x.len() / 2);
    (0..primitives).map(|p| t + t * p / 2).collect()
}

/// The shortest period `--length auto` considers, in frames.
pub const AUTO_SHORTEST: usize = 8;

/// A peak of the autocorrelation is the motif's period when it reaches this
/// fraction of the autocorrelation at lag 0 (the frames' energy).
pub const AUTO_PEAK: f64 = 0.2;

/// What `--length auto` chose and why.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoLength {
    /// The period `T` in frames.
    pub period: usize,
    /// Its autocorrelation relative to the one at lag 0.
    pub strength: f64,
    /// Whether `T` is a peak as the rule asks (else the largest
    /// autocorrelation of the lags searched).
    pub peak: bool,
    /// The longest lag searched (and the longest length chosen): half the
    /// shortest sequence, so that every primitive fits twice.
    pub longest: usize,
    /// The starting lengths: `T`, `1.5 T`, `2 T`, …, each at most `longest`.
    pub lengths: Vec<usize>,
}

impl AutoLength {
    /// What a person reads: the choice and its reason.
    pub fn explain(&self) -> String {
        let why = if self.peak {
            format!(
                "the first autocorrelation peak, over every channel, after its first zero, of at \
                 least {:.0} % of lag 0's and half the strongest, not a harmonic: {:.0} %",
                100.0 * AUTO_PEAK,
                100.0 * self.strength
            )
        } else {
            format!(
                "no autocorrelation peak reaches {:.0} % of lag 0's: the largest, {:.0} %",
                100.0 * AUTO_PEAK,
                100.0 * self.strength
            )
        };
        format!(
            "--length auto: period T = {} frames ({why}; lags {}..{}, up to half the shortest \
             sequence); starting lengths {:?}, trimmed or grown by training",
            self.period, AUTO_SHORTEST, self.longest, self.lengths
        )
    }
}

/// `--length auto`: the motif's period from the autocorrelation of the
/// mean-removed frames (biased: lag `k` sums `n − k` products over `n`,
/// which keeps long lags from looking strong on few products), summed over
/// channels and sequences (each with itself): the first local maximum after
/// the first zero crossing that reaches [`AUTO_PEAK`] of lag 0's. Periodic
/// motion gives its period there, and occurrences of a motif apart by gaps
/// the typical distance of their onsets, from where training trims the
/// primitive to what the data supports. Then `T`, `1.5 T`, … for
/// `primitives`, never longer than half the shortest sequence.
pub fn auto_lengths(sequences: &[Vec<f64>], channels: usize, primitives: usize) -> AutoLength {
    let channels = channels.max(1);
    let shortest = sequences
        .iter()
        .map(|s| s.len() / channels)
        .min()
        .unwrap_or(0);
    let longest = (shortest / 2).max(AUTO_SHORTEST + 1);
    let mut c = vec![0.0f64; longest + 2];
    for seq in sequences {
        let n = seq.len() / channels;
        for ch in 0..channels {
            let x: Vec<f64> = seq.iter().skip(ch).step_by(channels).copied().collect();
            let mean = x.iter().sum::<f64>() / n.max(1) as f64;
            for (lag, cl) in c.iter_mut().enumerate().take(n) {
                let sum: f64 = (0..n - lag)
                    .map(|t| (x[t] - mean) * (x[t + lag] - mean))
                    .sum();
                *cl += sum / n as f64;
            }
        }
    }
    let zero = (1..c.len()).find(|&l| c[l] <= 0.0).unwrap_or(c.len());
    let peaks: Vec<usize> = (zero.max(AUTO_SHORTEST)..=longest)
        .filter(|&l| c[0] > 0.0 && c[l] >= c[l - 1] && c[l] >= c[l + 1] && c[l] >= AUTO_PEAK * c[0])
        .collect();
    let strongest = peaks.iter().map(|&l| c[l]).fold(0.0, f64::max);
    // The first peak of at least half the strongest: a longer one is a
    // multiple of the period, or onsets that happen to line up.
    let mut found = peaks.iter().copied().find(|&l| c[l] >= 0.5 * strongest);
    // Unless a peak at twice or three times it is stronger still: then the
    // first was a harmonic (a motif whose second or third harmonic carries
    // most of its energy), and the period is the multiple.
    while let Some(l) = found {
        let multiple = [2, 3].iter().find_map(|&k| {
            peaks
                .iter()
                .copied()
                .filter(|&j| j.abs_diff(k * l) <= 2 && c[j] > c[l])
                .max_by(|&a, &b| c[a].total_cmp(&c[b]))
        });
        match multiple {
            Some(j) => found = Some(j),
            None => break,
        }
    }
    let period = found
        .or_else(|| (AUTO_SHORTEST..=longest).max_by(|&a, &b| c[a].total_cmp(&c[b])))
        .unwrap_or(AUTO_SHORTEST);
    AutoLength {
        period,
        strength: if c[0] > 0.0 { c[period] / c[0] } else { 0.0 },
        peak: found.is_some(),
        longest,
        lengths: (0..primitives)
            .map(|p| (period + period * p / 2).min(longest))
            .collect(),
    }
}

/// The starting lengths of `--length` (not `auto`, see [`auto_lengths`]):
/// one length for every one of `primitives` (≥ 1, checked by the caller),
/// or one each, comma-separated.
pub fn parse_lengths(spec: &str, primitives: usize) -> Result<Vec<usize>> {
    let parts: Vec<usize> = spec
        .split(',')
        .map(|s| s.trim().parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            Error::new(format!(
                "--length {spec:?}: expected auto, a number, or numbers separated by commas"
            ))
        })?;
    if parts.contains(&0) {
        return Err(Error::new("--length: lengths must be ≥ 1"));
    }
    Ok(match parts.len() {
        1 => vec![parts[0]; primitives],
        n if n == primitives => parts,
        n => {
            return Err(Error::new(format!(
                "--length lists {n} lengths for {primitives} primitives"
            )))
        }
    })
}

/// Explicit lengths no longer than the longest training sequence (a
/// primitive must fit at least once).
pub fn fit_the_data(
    lengths: &[usize],
    seqs: &[Vec<f64>],
    channels: usize,
    input: &[std::path::PathBuf],
) -> Result<()> {
    let (at, longest) = seqs
        .iter()
        .map(|s| s.len() / channels)
        .enumerate()
        .max_by_key(|&(_, n)| n)
        .unwrap_or((0, 0));
    match lengths.iter().find(|&&q| q > longest) {
        Some(q) => Err(Error::new(format!(
            "--length {q}: longer than the longest training sequence ({longest} frames, {})",
            input
                .get(at)
                .map_or(String::new(), |p| p.display().to_string())
        ))),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_principal_period_is_the_generators_period() {
        let mut state = 11u64;
        let mut noise = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        };
        for period in [37.0f64, 64.0, 101.0, 133.6] {
            let x: Vec<f64> = (0..(6.0 * period) as usize)
                .map(|t| {
                    let phase = std::f64::consts::TAU * t as f64 / period;
                    phase.sin()
                        + 0.5 * (2.0 * phase + 1.0).sin()
                        + 0.2 * (3.0 * phase).cos()
                        + 0.1 * noise()
                        + 4.0
                })
                .collect();
            let found = principal_period(&x, 8, (1.8 * period) as usize);
            assert!(
                (found as f64 - period).abs() <= 1.0,
                "period {period}: found {found}"
            );
        }
    }
}
