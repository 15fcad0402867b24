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
    /// The starting lengths: `T`, `1.5 T`, `2 T`, … on periodic motion, `T`
    /// for each primitive otherwise, each at most `longest`.
    pub lengths: Vec<usize>,
    /// Whether the data repeats at `T` back to back (periodic motion);
    /// else `T` is the length of the segments that recur apart.
    pub periodic: bool,
    /// The fraction of the frames that recur at the autocorrelation's
    /// period back to back, for three periods or more.
    pub periodic_fraction: f64,
}

impl AutoLength {
    /// What a person reads: the choice and its reason.
    pub fn explain(&self) -> String {
        if !self.periodic {
            return format!(
                "--length auto: T = {} frames, the length of the segments that recur apart \
                 (windows of {AUTO_SHORTEST} frames at least {:.0} % alike, strongest where \
                 the match ends before the lag; only {:.0} % of the frames repeat back to back \
                 as periodic motion would; lags {}..{}, up to half the shortest sequence); \
                 starting lengths {:?}, trimmed or grown by training",
                self.period,
                100.0 * AUTO_MATCH,
                100.0 * self.periodic_fraction,
                AUTO_SHORTEST,
                self.longest,
                self.lengths
            );
        }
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
            "--length auto: T = {} frames, the period of periodic motion ({why}; {:.0} % of the \
             frames repeat back to back at it; lags {}..{}, up to half the shortest sequence); \
             starting lengths {:?}, trimmed or grown by training",
            self.period,
            100.0 * self.periodic_fraction,
            AUTO_SHORTEST,
            self.longest,
            self.lengths
        )
    }
}

/// Windows of [`AUTO_SHORTEST`] frames at two lags match when their cosine
/// similarity reaches this.
pub const AUTO_MATCH: f64 = 0.5;

/// A window of [`AUTO_SHORTEST`] frames with less than this fraction of a
/// window's mean energy is quiet: a run of matches stops there.
pub const AUTO_QUIET: f64 = 0.05;

/// A quiet window (see [`AUTO_QUIET`]) cuts a run of the recurrence plot
/// only where the window it is compared with has more than this many times
/// the quiet level: moving against rest, not a quiet moment against the
/// same moment, its noise a little louder, one period on.
pub const AUTO_QUIET_CONTRAST: f64 = 4.0;

/// The data is periodic when at least this fraction of its frames repeats
/// back to back at the autocorrelation's period, for three periods or more.
pub const AUTO_PERIODIC: f64 = 0.5;

/// `--length auto` looks at no more than this many frames of a sequence.
pub const AUTO_FRAMES: usize = 4096;

/// `--length auto`: the motif's length, from how the data recurs.
///
/// First the period of the autocorrelation of the mean-removed frames
/// (biased: lag `k` sums `n − k` products over `n`, which keeps long lags
/// from looking strong on few products), summed over channels and sequences
/// (each with itself): the first local maximum after the first zero
/// crossing that reaches [`AUTO_PEAK`] of lag 0's. On periodic motion (when
/// at least [`AUTO_PERIODIC`] of the frames repeat back to back at that lag
/// for three periods or more) that is the length.
///
/// A motif that recurs apart, with gaps or other motion between, has no
/// such period: its autocorrelation peaks wherever its own harmonics do,
/// and its onsets' distances vary. Its length is that of the runs of
/// matching windows along the lags of the recurrence plot (the stretches
/// where the data at `t` and `t + lag` are alike), of those that end
/// before their lag (a run longer than its lag is the motif followed by
/// itself): the length whose runs, within a tenth, hold most of the
/// matching energy. Training then trims or grows it to what the data
/// supports. Then `T`, `1.5 T`, … for `primitives` on periodic motion (the
/// paper's start), `T` for each otherwise, never longer than half the
/// shortest sequence.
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
    let autocorrelation_period = found
        .or_else(|| (AUTO_SHORTEST..=longest).max_by(|&a, &b| c[a].total_cmp(&c[b])))
        .unwrap_or(AUTO_SHORTEST);
    let recurrences = Recurrences::of(sequences, channels, longest);
    let periodic_fraction = recurrences.periodic_fraction(autocorrelation_period);
    let periodic = periodic_fraction >= AUTO_PERIODIC;
    let period = if periodic {
        autocorrelation_period
    } else {
        recurrences
            .segment_length()
            .unwrap_or(autocorrelation_period)
            .clamp(AUTO_SHORTEST, longest)
    };
    AutoLength {
        period,
        strength: if c[0] > 0.0 {
            c[autocorrelation_period] / c[0]
        } else {
            0.0
        },
        peak: found.is_some(),
        longest,
        // T, 1.5 T, … is the paper's start on periodic motion (a cycle and
        // more); a motif that recurs apart is what T frames hold, and any
        // other motif is found by a later primitive's recurring segment.
        lengths: (0..primitives)
            .map(|p| {
                if periodic {
                    period + period * p / 2
                } else {
                    period
                }
                .min(longest)
            })
            .collect(),
        periodic,
        periodic_fraction,
    }
}

/// One run of the recurrence plot: at `lag`, `length` windows in a row
/// that match, from `first`, holding `energy` (the sum of the frames'
/// inner products with the frames `lag` later, over the run).
#[derive(Debug, Clone, Copy)]
struct Run {
    lag: usize,
    length: usize,
    energy: f64,
}

/// The runs of matching windows of every sequence (its first
/// [`AUTO_FRAMES`] frames), at every lag from [`AUTO_SHORTEST`] to
/// `longest`: the diagonal lines of a recurrence plot, where windows of
/// [`AUTO_SHORTEST`] frames at `t` and `t + lag` have a cosine similarity
/// of at least [`AUTO_MATCH`] (of the frames as they are; a quiet window
/// matches nothing).
struct Recurrences {
    runs: Vec<Run>,
    /// Σ over sequences of `n − lag`, the frames a lag compares, by lag.
    compared: Vec<usize>,
}

impl Recurrences {
    fn of(sequences: &[Vec<f64>], channels: usize, longest: usize) -> Recurrences {
        let w = AUTO_SHORTEST;
        let mut runs = Vec::new();
        let mut compared = vec![0usize; longest + 1];
        for seq in sequences {
            let n = (seq.len() / channels).min(AUTO_FRAMES);
            if n < 2 * w {
                continue;
            }
            // As the model sees the frames, not mean-removed: a motif that
            // recurs apart from rest moves away from zero, and rest, where
            // the mean of the motion would make it alike everywhere, is
            // quiet.
            let y = &seq[..n * channels];
            let energy: Vec<f64> = y
                .chunks_exact(channels)
                .map(|f| f.iter().map(|v| v * v).sum())
                .collect();
            // Window sums of the frames' energy, one a start.
            let window = |x: &[f64]| -> Vec<f64> {
                let mut out = Vec::with_capacity(x.len() + 1 - w);
                let mut sum: f64 = x[..w].iter().sum();
                out.push(sum);
                for t in w..x.len() {
                    sum += x[t] - x[t - w];
                    out.push(sum);
                }
                out
            };
            let energy_windows = window(&energy);
            let quiet_window =
                AUTO_QUIET * energy_windows.iter().sum::<f64>() / energy_windows.len() as f64;
            for (lag, compared) in compared.iter_mut().enumerate().skip(w) {
                if lag + w > n {
                    break;
                }
                *compared += n - lag;
                let products: Vec<f64> = (0..n - lag)
                    .map(|t| {
                        let a = &y[t * channels..(t + 1) * channels];
                        let b = &y[(t + lag) * channels..(t + lag + 1) * channels];
                        a.iter().zip(b).map(|(u, v)| u * v).sum()
                    })
                    .collect();
                let sums = window(&products);
                // A run goes on through fewer than `w` windows in a row that
                // do not match (a motif's quiet moment, where the noise has
                // the windows' energy, does not cut it in two, on one side
                // or on both: periodic motion's quiet moments recur at its
                // period, a little over or under the quiet level), but not
                // through a window quiet on one side only, moving on the
                // other: two occurrences followed, after gaps of about the
                // same length, by two more are two runs, not one.
                let mut run: Option<(usize, usize)> = None; // (first, last matched)
                for t in 0..=sums.len() {
                    let quiet = t == sums.len()
                        || energy_windows[t].min(energy_windows[t + lag]) < quiet_window;
                    let near_quiet_on_both = t < sums.len()
                        && energy_windows[t].max(energy_windows[t + lag])
                            < AUTO_QUIET_CONTRAST * quiet_window;
                    let matched = !quiet && {
                        let scale = (energy_windows[t] * energy_windows[t + lag]).sqrt();
                        sums[t] >= AUTO_MATCH * scale
                    };
                    run = match (matched, run) {
                        (true, None) => Some((t, t)),
                        (true, Some((first, _))) => Some((first, t)),
                        (false, Some((first, last)))
                            if (quiet && !near_quiet_on_both) || t >= last + w =>
                        {
                            let energy: f64 = products[first..last + w].iter().sum();
                            if energy > 0.0 {
                                runs.push(Run {
                                    lag,
                                    length: last + 1 - first,
                                    energy,
                                });
                            }
                            None
                        }
                        (false, run) => run,
                    };
                }
            }
        }
        Recurrences { runs, compared }
    }

    /// The fraction of the frames compared at `period` (or a lag next to
    /// it, the best) that lie in runs at least three periods long.
    fn periodic_fraction(&self, period: usize) -> f64 {
        (period.saturating_sub(1)..=period + 1)
            .filter(|&lag| lag < self.compared.len() && self.compared[lag] > 0)
            .map(|lag| {
                let covered: usize = self
                    .runs
                    .iter()
                    .filter(|r| r.lag == lag && r.length >= 3 * lag)
                    .map(|r| r.length)
                    .sum();
                covered as f64 / self.compared[lag] as f64
            })
            .fold(0.0, f64::max)
    }

    /// The length of the segments that recur apart: among the runs that
    /// end before their lag, the length whose runs within a tenth of it
    /// hold the most energy, as their energy-weighted mean; `None` without
    /// such runs.
    fn segment_length(&self) -> Option<usize> {
        // Energy and energy × length by run length, of the runs apart.
        let top = self.runs.iter().map(|r| r.length).max()?;
        let mut energy = vec![0.0f64; top + 1];
        let mut moment = vec![0.0f64; top + 1];
        for r in self.runs.iter().filter(|r| r.length < r.lag) {
            energy[r.length] += r.energy;
            moment[r.length] += r.energy * r.length as f64;
        }
        let band = |q: usize| (9 * q).div_ceil(10)..=(11 * q / 10).min(top);
        let held = |q: usize| energy[band(q)].iter().sum::<f64>();
        let best = (1..=top)
            .filter(|&q| energy[q] > 0.0)
            .max_by(|&a, &b| held(a).total_cmp(&held(b)).then(a.cmp(&b)))?;
        let (sum, weight) = (moment[band(best)].iter().sum::<f64>(), held(best));
        Some((sum / weight).round() as usize)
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
