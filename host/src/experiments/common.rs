//! What the experiments share: the CMU trials and their random splits,
//! PCA, fitting and reconstructing with every method, the thread pool the
//! splits run on, and the error measures (SPEC §6).

use crate::baselines::Method;
use crate::error::{say, Error, Result};
use crate::learn::lengths::cycle_lengths;
use crate::learn::train::TrainOptions;
use std::io::Write;

/// The four methods, in the order the results list them.
pub(super) const METHODS: [Method; 4] =
    [Method::Ours, Method::Mp, Method::MpRefractory, Method::Sc];

/// Onsets of a primitive's occurrences ([`crate::infer::encode::occurrences`],
/// onsets merged within a tenth of its length) at least half as strong as
/// its strongest, in order.
pub(super) fn occurrences(acts: &[crate::io::csv::Activation], p: usize, q: usize) -> Vec<isize> {
    let mine: Vec<crate::io::csv::Activation> =
        acts.iter().filter(|a| a.primitive == p).cloned().collect();
    let found = crate::infer::encode::occurrences(&mine, (q / 10).max(1) as isize);
    let top = found.iter().map(|a| a.strength.abs()).fold(0.0, f64::max);
    found
        .iter()
        .filter(|a| a.strength.abs() >= 0.5 * top && top > 0.0)
        .map(|a| a.onset)
        .collect()
}

/// `f` of every job, each on its own thread (the methods of an experiment
/// train independently).
pub(super) fn in_parallel<J: Sync, T: Send>(
    jobs: &[J],
    f: impl Fn(&J) -> Result<T> + Sync,
) -> Vec<Result<T>> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = jobs.iter().map(|j| scope.spawn(|| f(j))).collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(Error::new("a training thread panicked")))
            })
            .collect()
    })
}

/// Alternating iterations of every training in a full run (the paper: ours
/// "converges after only a few iterations"; the selection of primitives
/// then adds its trial alternations).
pub(super) const FULL_ITERATIONS: usize = 10;

/// Test trials of a denoising split at most.
pub(super) const DENOISE_TESTS: usize = 4;

/// Splits of the sensitivity experiment at most.
pub(super) const SENSITIVITY_SPLITS: usize = 3;

/// `f` of every job in turn (inside a split: the splits are the parallel
/// unit).
pub(super) fn sequentially<J, T>(jobs: &[J], f: impl Fn(&J) -> Result<T>) -> Vec<Result<T>> {
    jobs.iter().map(f).collect()
}

/// Runs `job` for every split on a pool of as many threads as the machine
/// has cores (splits are independent, each seeded by its index), saying
/// when each is done; the rows come back in split order, so results do not
/// depend on the number of threads.
pub(super) fn over_splits(
    splits: usize,
    name: &str,
    out: &mut dyn Write,
    job: impl Fn(usize) -> Result<Vec<serde_json::Value>> + Sync,
) -> Result<Vec<serde_json::Value>> {
    pooled(
        splits,
        name,
        &|split| format!("split {}", split + 1),
        out,
        job,
    )
}

/// Runs `job(0..count)` on a pool of as many threads as the machine has
/// cores, saying when each is done (`label` names a job); the rows come
/// back in job order. Jobs small enough that the pool stays busy to the end
/// keep both cores of a 2-core machine working.
pub(super) fn pooled(
    count: usize,
    name: &str,
    label: &(dyn Fn(usize) -> String + Sync),
    out: &mut dyn Write,
    job: impl Fn(usize) -> Result<Vec<serde_json::Value>> + Sync,
) -> Result<Vec<serde_json::Value>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, count.max(1));
    let next = AtomicUsize::new(0);
    let started = std::time::Instant::now();
    let (tx, rx) = std::sync::mpsc::channel();
    let mut results: Vec<Option<Result<Vec<serde_json::Value>>>> =
        (0..count).map(|_| None).collect();
    std::thread::scope(|scope| -> Result<()> {
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, job) = (&next, &job);
            scope.spawn(move || loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                if k >= count {
                    break;
                }
                let rows = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(k)))
                    .unwrap_or_else(|_| {
                        Err(Error::new(format!("{}: a training panicked", label(k))))
                    });
                if tx.send((k, rows)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        for (done, (k, rows)) in rx.into_iter().enumerate() {
            say(
                out,
                format!(
                    "{name}: {} done ({} of {count}, {:.0} s)",
                    label(k),
                    done + 1,
                    started.elapsed().as_secs_f64()
                ),
            )?;
            results[k] = Some(rows);
        }
        Ok(())
    })?;
    let mut rows = Vec::new();
    for r in results.into_iter().flatten() {
        rows.extend(r?);
    }
    Ok(rows)
}

/// `clean` plus i.i.d. Gaussian noise of `variance`.
pub(super) fn with_noise(
    clean: &[f64],
    variance: f64,
    rng: &mut crate::synth::SplitMix,
) -> Vec<f64> {
    let sigma = variance.sqrt();
    clean.iter().map(|v| v + sigma * rng.normal()).collect()
}

/// The trials among `names` present in `data` (59 channels, root
/// translation dropped), read with `asf`.
pub(super) fn load_trials(
    data: &std::path::Path,
    asf: &crate::io::mocap::Skeleton,
    names: &[String],
) -> Result<Vec<(String, Vec<f64>)>> {
    names
        .iter()
        .filter_map(|n| {
            let path = data.join(format!("{n}.amc"));
            path.exists().then(|| {
                crate::io::mocap::read_amc(&path, asf)
                    .map(|m| (n.clone(), m.without_root_translation().values))
            })
        })
        .collect()
}

/// The walking trials of subject 35 that the data directory has of
/// 35_02-35_11 (at least 3).
pub(super) fn walking_trials(data: &std::path::Path) -> Result<Vec<(String, Vec<f64>)>> {
    let asf = crate::io::mocap::read_asf(&data.join("35.asf"))?;
    let names: Vec<String> = (2..=11).map(|k| format!("35_{k:02}")).collect();
    let trials = load_trials(data, &asf, &names)?;
    if trials.len() < 3 {
        return Err(Error::file(
            data,
            format!(
                "{} walking trials of subject 35 (35_02-35_11), need 3",
                trials.len()
            ),
        ));
    }
    Ok(trials)
}

/// `dir`, created if missing.
pub(super) fn created(dir: std::path::PathBuf) -> Result<std::path::PathBuf> {
    std::fs::create_dir_all(&dir).map_err(|e| Error::file(&dir, format!("cannot create: {e}")))?;
    Ok(dir)
}

/// One split of single-subject trials: two to train and the rest to test,
/// drawn with the split's seed; `rng` continues from the draw (denoising
/// takes its noise from it).
pub(super) struct Split {
    pub(super) rng: crate::synth::SplitMix,
    pub(super) train: Vec<usize>,
    pub(super) test: Vec<usize>,
}

pub(super) fn draw_split(seed: u64, split: usize, trials: usize) -> Split {
    let mut rng = crate::synth::SplitMix::new(seed.wrapping_mul(1000).wrapping_add(split as u64));
    let mut order = shuffled(trials, &mut rng);
    let test = order.split_off(2.min(order.len()));
    Split {
        rng,
        train: order,
        test,
    }
}

impl Split {
    /// A PCA to `dim` of `m` channels fitted on the training trials only,
    /// and those trials projected.
    pub(super) fn pca(
        &self,
        trials: &[(String, Vec<f64>)],
        m: usize,
        dim: usize,
    ) -> (crate::io::dictionary::Preprocessing, Vec<Vec<f64>>) {
        let raw: Vec<f64> = self
            .train
            .iter()
            .flat_map(|&i| trials[i].1.iter().copied())
            .collect();
        let pre = crate::learn::pca::fit(&raw, m, dim);
        let projected = self
            .train
            .iter()
            .map(|&i| pre.project(&trials[i].1, dim))
            .collect();
        (pre, projected)
    }
}

/// `0..n` in a random order (Fisher–Yates with `rng`).
pub(super) fn shuffled(n: usize, rng: &mut crate::synth::SplitMix) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
    }
    order
}

/// How an experiment trains each method: `primitives` primitives of
/// lengths T, 1.5 T, 2 T, … (T a cycle of the first training sequence),
/// at most `iterations` alternations.
#[derive(Debug, Clone, Copy)]
pub(super) struct Fit {
    pub iterations: usize,
    pub seed: u64,
    pub init: crate::learn::train::Init,
    pub primitives: usize,
}

impl Fit {
    /// Two primitives, initialised with sines (the paper's setting).
    pub fn paper(iterations: usize, seed: u64) -> Fit {
        Fit {
            iterations,
            seed,
            init: crate::learn::train::Init::Sines,
            primitives: 2,
        }
    }

    /// Trains `method` on `train_seqs` (PCA frames, `d` channels).
    pub fn train(
        &self,
        method: Method,
        train_seqs: &[Vec<f64>],
        d: usize,
    ) -> Result<crate::Dictionary> {
        let options = TrainOptions {
            lengths: cycle_lengths(&train_seqs[0], d, self.primitives),
            max_iterations: self.iterations,
            seed: self.seed,
            init: self.init,
            ..Default::default()
        };
        Ok(method.train(train_seqs, d, &options, |_, _, _| {})?.0)
    }
}

/// `Ŷ` of `frames` (`L · D`) as the method encodes them (from the observed
/// frames only, if `mask` is given).
pub(super) fn reconstruct(
    dict: &crate::Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    method: Method,
) -> Result<Vec<f64>> {
    let d = dict.channels;
    let l = frames.len() / d;
    let (acts, _) = method.encode(dict, frames, mask, crate::io::dictionary::DEFAULT_DELTA)?;
    let dense = crate::infer::stream::dense_activations(dict, l, &acts);
    let mut yhat = vec![0.0; frames.len()];
    dict.primitives().reconstruct(&dense, &mut yhat);
    Ok(yhat)
}

/// The mask of `l` frames with a gap of `gap` missing in the middle.
pub(super) fn gap_mask(l: usize, gap: usize) -> Vec<bool> {
    let start = l.saturating_sub(gap) / 2;
    (0..l).map(|t| !(start..start + gap).contains(&t)).collect()
}

/// RMS of `a − b` (frames of `width` values) over the frames `keep` picks.
pub(super) fn rms_where(a: &[f64], b: &[f64], width: usize, keep: &dyn Fn(usize) -> bool) -> f64 {
    let (mut se, mut n) = (0.0, 0usize);
    for t in 0..a.len() / width.max(1) {
        if keep(t) {
            for k in t * width..(t + 1) * width {
                se += (a[k] - b[k]).powi(2);
                n += 1;
            }
        }
    }
    (se / n.max(1) as f64).sqrt()
}

pub(super) fn rms(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>() / a.len().max(1) as f64).sqrt()
}

pub(super) fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n).sqrt(),
    )
}

/// One plotted line a method: the rows of `table` that `keep` takes and
/// that are that method's, as `(row[x], row[y])` (methods without a row
/// left out).
pub(super) fn series_by_method(
    table: &[serde_json::Value],
    keep: impl Fn(&serde_json::Value) -> bool,
    x: &str,
    y: &str,
) -> Vec<crate::report::Series> {
    METHODS
        .iter()
        .map(|m| crate::report::Series {
            rules: false,
            label: m.name().to_string(),
            points: table
                .iter()
                .filter(|r| r["method"] == m.name() && keep(r))
                .map(|r| (r[x].as_f64().unwrap_or(0.0), r[y].as_f64().unwrap_or(0.0)))
                .collect(),
            stems: false,
            dashed: false,
        })
        .filter(|s| !s.points.is_empty())
        .collect()
}
