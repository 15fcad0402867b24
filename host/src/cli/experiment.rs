//! `stprim experiment NAME`: the paper's experiments on real CMU data,
//! writing JSON results and SVG figures (issue 4). `primitives` (the
//! paper's Figs. 1-2) is here; the others are not yet.

use super::{load_training, parse_lengths, say, write_training_report, InputFormat};
use crate::baselines::{encode_with_method, train_baseline, Method};
use crate::error::{write_file, Error, Result};
use crate::report::{plot, Series};
use crate::train::{train, TrainOptions};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;

/// Options of `stprim experiment`.
#[derive(Debug, clap::Args)]
pub(super) struct ExperimentOptions {
    /// primitives (Figs. 1-2), denoise (Figs. 3-4), multisubject (Fig. 5),
    /// missing (Fig. 6), sensitivity (Fig. 7: η, P and the soft diagonal α),
    /// or report (REPRODUCTION.md in --out from the results already there).
    pub name: String,
    /// Directory of the CMU trials (`35.asf`, `35_01.amc`, …).
    #[arg(long, value_name = "DIR", default_value = "data/cmu")]
    pub data: PathBuf,
    /// Where to write results and figures.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed of the initializations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Random splits of the trials into training and test (denoise).
    #[arg(long, default_value_t = 10)]
    pub splits: usize,
    /// Fewer iterations, splits and settings (for CI).
    #[arg(long)]
    pub quick: bool,
}

/// Options of `stprim reproduce`.
#[derive(Debug, clap::Args)]
pub(super) struct ReproduceOptions {
    /// Directory of the CMU trials (`35.asf`, `35_01.amc`, …).
    #[arg(long, value_name = "DIR", default_value = "data/cmu")]
    pub data: PathBuf,
    /// Where to write results and figures.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed of the initializations and splits.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Random splits of the trials into training and test.
    #[arg(long, default_value_t = 10)]
    pub splits: usize,
    /// Fewer iterations, splits and settings (for CI).
    #[arg(long)]
    pub quick: bool,
}

const METHODS: [Method; 4] = [Method::Ours, Method::Mp, Method::MpRefractory, Method::Sc];

pub(super) fn cmd_experiment(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    match o.name.as_str() {
        "primitives" => primitives(o, out),
        "denoise" => denoise(o, out),
        "missing" => missing(o, out),
        "multisubject" => multisubject(o, out),
        "sensitivity" => sensitivity(o, out),
        "report" => {
            let path = o.out.join("REPRODUCTION.md");
            write_file(&path, super::reproduction::render(&o.out)?.as_bytes())?;
            say(out, format!("report: {}", path.display()))
        }
        other => Err(Error::new(format!(
            "experiment {other:?}: expected primitives, denoise, multisubject, missing, sensitivity or report"
        ))),
    }
}

/// Onsets of a primitive's occurrences ([`crate::encode::occurrences`],
/// onsets merged within a tenth of its length) at least half as strong as
/// its strongest, in order.
fn occurrences(acts: &[crate::csv::Activation], p: usize, q: usize) -> Vec<isize> {
    let mine: Vec<crate::csv::Activation> =
        acts.iter().filter(|a| a.primitive == p).cloned().collect();
    let found = crate::encode::occurrences(&mine, (q / 10).max(1) as isize);
    let top = found.iter().map(|a| a.strength.abs()).fold(0.0, f64::max);
    found
        .iter()
        .filter(|a| a.strength.abs() >= 0.5 * top && top > 0.0)
        .map(|a| a.onset)
        .collect()
}

fn primitives(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    let trial = o.data.join("35_01.amc");
    let (seqs, channels, pre) = load_training(
        std::slice::from_ref(&trial),
        Some(&o.data.join("35.asf")),
        InputFormat::Amc,
        Some(2),
    )?;
    let lengths = parse_lengths("auto", 2, &seqs[0], channels)?;
    let cycle = lengths[0];
    let frames = seqs[0].len() / channels;
    let cycles = frames as f64 / cycle as f64;
    let dir = o.out.join("primitives");
    std::fs::create_dir_all(&dir).map_err(|e| Error::file(&dir, format!("cannot create: {e}")))?;
    say(
        out,
        format!(
            "primitives: {} ({frames} frames, gait cycle {cycle} frames, {cycles:.1} cycles), 2-D PCA, P = 2 of lengths {lengths:?}",
            trial.display()
        ),
    )?;
    let iterations = if o.quick { 3 } else { 30 };
    // The four methods in parallel (each trains alone).
    let results: Vec<Result<(Method, crate::Dictionary, crate::train::TrainReport)>> =
        in_parallel(&METHODS, |&m| {
            let options = TrainOptions {
                lengths: lengths.clone(),
                max_iterations: iterations,
                seed: o.seed,
                tolerance: 0.0,
                ..Default::default()
            };
            let (dict, report) = if m == Method::Ours {
                train(&seqs, channels, &options, |_, _, _| {})?
            } else {
                train_baseline(&seqs, channels, &options, m, |_, _, _| {})?
            };
            Ok((m, dict, report))
        });
    let mut summary = Vec::new();
    let mut curves = Vec::new();
    for r in results {
        let (method, mut dict, report) = r?;
        let name = method.name();
        let (acts, data_error) = if method == Method::Ours {
            let enc = crate::encode::encode(&dict, &seqs[0], None, 1.0)?;
            let acts = enc.nonzero(&dict);
            (acts, enc.certificate.objective)
        } else {
            encode_with_method(&dict, &seqs[0], None, method)?
        };
        // Which kept primitive is a cycle long (within 15%)?
        let cycle_long: Vec<usize> = (0..dict.lengths.len())
            .filter(|&p| (dict.lengths[p] as f64 - cycle as f64).abs() <= 0.15 * cycle as f64)
            .collect();
        let onsets: Vec<Vec<isize>> = (0..dict.lengths.len())
            .map(|p| occurrences(&acts, p, dict.lengths[p]))
            .collect();
        let per_cycle: Vec<f64> = onsets.iter().map(|o| o.len() as f64 / cycles).collect();
        // One activation a cycle: consecutive occurrences a cycle apart
        // (within 15%), however many partial cycles the ends hold.
        let spacings: Vec<Vec<isize>> = onsets
            .iter()
            .map(|o| o.windows(2).map(|w| w[1] - w[0]).collect())
            .collect();
        let once_per_cycle: Vec<bool> = spacings
            .iter()
            .map(|s| {
                !s.is_empty()
                    && s.iter()
                        .all(|&g| (g as f64 - cycle as f64).abs() <= 0.15 * cycle as f64)
            })
            .collect();
        let method_dir = dir.join(name);
        if method == Method::Ours {
            write_training_report(&method_dir, &dict, &report, &seqs[0], 1.0, true)?;
        } else if method != Method::Sc {
            // The report shows the method's own activations.
            let dense = crate::stream::dense_activations(&dict, frames, &acts);
            crate::report::write_report(
                &method_dir,
                &dict,
                &report,
                &seqs[0],
                &dense,
                Some(crate::mocap::CMU_RATE),
            )?;
        } else {
            std::fs::create_dir_all(&method_dir)
                .map_err(|e| Error::file(&method_dir, format!("cannot create: {e}")))?;
        }
        dict.preprocessing = pre.clone();
        write_file(
            &method_dir.join("dictionary.json"),
            dict.to_json().as_bytes(),
        )?;
        write_file(
            &method_dir.join("activations.csv"),
            crate::csv::format_activations(&acts).as_bytes(),
        )?;
        curves.push(Series {
            label: name.to_string(),
            points: report
                .objective
                .iter()
                .enumerate()
                .map(|(k, &f)| ((k + 1) as f64, f / report.objective[0].max(1e-300)))
                .collect(),
            stems: false,
        });
        let line = if method == Method::Sc {
            format!(
                "{name:>14}: {} atoms of length 1 (no temporal structure); data error {data_error:.4e}; {:.1} s",
                report.kept, report.seconds
            )
        } else {
            format!(
                "{name:>14}: kept {} of lengths {:?}; cycle-long primitives {:?}; occurrences at {onsets:?} (spacings {spacings:?}, one a cycle: {once_per_cycle:?}); data error {data_error:.4e}; {:.1} s",
                report.kept,
                report.lengths,
                cycle_long,
                report.seconds
            )
        };
        say(out, line)?;
        summary.push(json!({
            "method": name,
            "kept": report.kept,
            "lengths": report.lengths,
            "cycle_long_primitives": cycle_long,
            "occurrences_per_cycle": per_cycle,
            "occurrence_onsets": onsets,
            "occurrence_spacings": spacings,
            "one_occurrence_per_cycle": once_per_cycle,
            "data_error": data_error,
            "objective": report.objective,
            "seconds": report.seconds,
        }));
    }
    write_file(
        &dir.join("objective.svg"),
        plot(
            "Training objective per iteration, relative to the first (Fig. 1 right)",
            "iteration",
            &curves,
        )
        .as_bytes(),
    )?;
    let results = json!({
        "experiment": "primitives",
        "trial": trial.display().to_string(),
        "frames": frames,
        "cycle": cycle,
        "cycles": cycles,
        "initial_lengths": lengths,
        "iterations": iterations,
        "seed": o.seed,
        "methods": summary,
    });
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    let mut html = String::from(
        "<!doctype html><meta charset=\"utf-8\"><title>stprim: primitives (Figs. 1-2)</title>\n<h1>Primitives recovered from CMU 35_01 (2-D PCA, P = 2)</h1>\n<img src=\"objective.svg\">\n",
    );
    for m in METHODS {
        if m != Method::Sc {
            html.push_str(&format!(
                "<h2>{0}</h2><img src=\"{0}/primitives.svg\"><img src=\"{0}/activations.svg\">\n",
                m.name()
            ));
        }
    }
    html.push_str(&format!(
        "<pre>{}</pre>\n",
        serde_json::to_string_pretty(&results).unwrap_or_default()
    ));
    write_file(&dir.join("index.html"), html.as_bytes())?;
    say(
        out,
        format!(
            "results: {}; figures: {}",
            dir.join("results.json").display(),
            dir.join("index.html").display()
        ),
    )
}

/// `f` of every job, each on its own thread (the methods of an experiment
/// train independently).
fn in_parallel<J: Sync, T: Send>(jobs: &[J], f: impl Fn(&J) -> Result<T> + Sync) -> Vec<Result<T>> {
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
const FULL_ITERATIONS: usize = 10;

/// Test trials of a denoising split at most.
const DENOISE_TESTS: usize = 4;

/// Splits of the sensitivity experiment at most.
const SENSITIVITY_SPLITS: usize = 3;

/// `f` of every job in turn (inside a split: the splits are the parallel
/// unit).
fn sequentially<J, T>(jobs: &[J], f: impl Fn(&J) -> Result<T>) -> Vec<Result<T>> {
    jobs.iter().map(f).collect()
}

/// Runs `job` for every split on a pool of as many threads as the machine
/// has cores (splits are independent, each seeded by its index), saying
/// when each is done; the rows come back in split order, so results do not
/// depend on the number of threads.
fn over_splits(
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
fn pooled(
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
fn with_noise(clean: &[f64], variance: f64, rng: &mut crate::synth::SplitMix) -> Vec<f64> {
    let sigma = variance.sqrt();
    clean.iter().map(|v| v + sigma * rng.normal()).collect()
}

/// The trials among `names` present in `data` (59 channels, root
/// translation dropped), read with `asf`.
fn load_trials(
    data: &std::path::Path,
    asf: &crate::mocap::Skeleton,
    names: &[String],
) -> Result<Vec<(String, Vec<f64>)>> {
    names
        .iter()
        .filter_map(|n| {
            let path = data.join(format!("{n}.amc"));
            path.exists().then(|| {
                crate::mocap::read_amc(&path, asf)
                    .map(|m| (n.clone(), m.without_root_translation().values))
            })
        })
        .collect()
}

/// One split of single-subject trials: two to train and the rest to test,
/// drawn with the split's seed; `rng` continues from the draw (denoising
/// takes its noise from it).
struct Split {
    rng: crate::synth::SplitMix,
    train: Vec<usize>,
    test: Vec<usize>,
}

fn draw_split(seed: u64, split: usize, trials: usize) -> Split {
    let mut rng = crate::synth::SplitMix::new(seed.wrapping_mul(1000).wrapping_add(split as u64));
    let mut order = shuffled(trials, &mut rng);
    let test = order.split_off(2.min(order.len()));
    Split {
        rng,
        train: order,
        test,
    }
}

/// A PCA to `dim` of `m` channels fitted on the `train` trials only, and
/// those trials projected.
fn pca_on(
    trials: &[(String, Vec<f64>)],
    train: &[usize],
    m: usize,
    dim: usize,
) -> (crate::dictionary::Preprocessing, Vec<Vec<f64>>) {
    let raw: Vec<f64> = train
        .iter()
        .flat_map(|&i| trials[i].1.iter().copied())
        .collect();
    let pre = crate::pca::fit(&raw, m, dim);
    let projected = train
        .iter()
        .map(|&i| pre.project(&trials[i].1, dim))
        .collect();
    (pre, projected)
}

/// `0..n` in a random order (Fisher–Yates with `rng`).
fn shuffled(n: usize, rng: &mut crate::synth::SplitMix) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
    }
    order
}

/// Trains `method` on `train` (PCA frames, `d` channels): P = 2 of a cycle
/// and 1.5 cycles.
fn fit_method(
    method: Method,
    train_seqs: &[Vec<f64>],
    d: usize,
    iterations: usize,
    seed: u64,
    init: crate::train::Init,
) -> Result<crate::Dictionary> {
    fit_method_p(method, train_seqs, d, iterations, seed, init, 2)
}

/// [`fit_method`] with `primitives` primitives (lengths T, 1.5 T, 2 T, …).
fn fit_method_p(
    method: Method,
    train_seqs: &[Vec<f64>],
    d: usize,
    iterations: usize,
    seed: u64,
    init: crate::train::Init,
    primitives: usize,
) -> Result<crate::Dictionary> {
    let lengths = parse_lengths("auto", primitives, &train_seqs[0], d)?;
    let options = TrainOptions {
        lengths,
        max_iterations: iterations,
        seed,
        init,
        ..Default::default()
    };
    Ok(if method == Method::Ours {
        train(train_seqs, d, &options, |_, _, _| {})?.0
    } else {
        train_baseline(train_seqs, d, &options, method, |_, _, _| {})?.0
    })
}

/// `Ŷ` of `frames` (`L · D`) as the method encodes them (from the observed
/// frames only, if `mask` is given).
fn reconstruct(
    dict: &crate::Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    method: Method,
) -> Result<Vec<f64>> {
    let d = dict.channels;
    let l = frames.len() / d;
    let dense = if method == Method::Ours {
        crate::encode::encode(dict, frames, mask, crate::dictionary::DEFAULT_DELTA)?.activations
    } else {
        let (acts, _) = encode_with_method(dict, frames, mask, method)?;
        crate::stream::dense_activations(dict, l, &acts)
    };
    let mut yhat = vec![0.0; frames.len()];
    dict.primitives().reconstruct(&dense, &mut yhat);
    Ok(yhat)
}

/// The mask of `l` frames with a gap of `gap` missing in the middle.
fn gap_mask(l: usize, gap: usize) -> Vec<bool> {
    let start = l.saturating_sub(gap) / 2;
    (0..l).map(|t| !(start..start + gap).contains(&t)).collect()
}

/// RMS of `a − b` (frames of `width` values) over the frames `keep` picks.
fn rms_where(a: &[f64], b: &[f64], width: usize, keep: &dyn Fn(usize) -> bool) -> f64 {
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

fn rms(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>() / a.len().max(1) as f64).sqrt()
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n).sqrt(),
    )
}

/// Denoising (the paper's Figs. 3-4): subject 35 walking and running, two
/// trials to train and the rest to test in random splits, Gaussian noise in
/// PCA space, errors against the clean test data in PCA space and in the 59
/// original channels (per-entry RMS, SPEC §6), for every method.
fn denoise(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    let walk: Vec<String> = (2..=11).map(|k| format!("35_{k:02}")).collect();
    let run: Vec<String> = [17, 18, 20, 21, 22, 23]
        .iter()
        .map(|k| format!("35_{k}"))
        .collect();
    let (splits, noises, dims, iterations, max_test) = if o.quick {
        (1, vec![0.0, 100.0], vec![2], 3, 2)
    } else {
        (
            o.splits.max(1),
            // The paper's noise variances are 50 and 100; 0 is the clean
            // reference.
            vec![0.0, 50.0, 100.0],
            // The paper's Fig. 4 is at 4-D and 10-D; 2-D is its §3.1 and
            // Fig. 3's first point (every dimension costs 10 trainings a
            // method: the full grid would not fit the run's half hour).
            vec![2, 4, 10],
            FULL_ITERATIONS,
            // Test trials a split (walking has 8, running 4): 10 splits
            // still encode every trial several times.
            DENOISE_TESTS,
        )
    };
    let asf = crate::mocap::read_asf(&o.data.join("35.asf"))?;
    let dir = o.out.join("denoise");
    std::fs::create_dir_all(&dir).map_err(|e| Error::file(&dir, format!("cannot create: {e}")))?;
    let mut activities = Vec::new();
    for (activity, names) in [("walk", walk), ("run", run)] {
        let trials = load_trials(&o.data, &asf, &names)?;
        if trials.len() < 3 {
            say(
                out,
                format!(
                    "denoise: {activity}: {} trials in {}, need 3: skipped",
                    trials.len(),
                    o.data.display()
                ),
            )?;
            continue;
        }
        activities.push((activity, trials));
    }
    let m = 59;
    // Every (activity, split) is a job of one pool: walking's take longer,
    // and running's fill the cores at the end.
    let rows = pooled(
        activities.len() * splits,
        "denoise",
        &|k| format!("{} split {}", activities[k / splits].0, k % splits + 1),
        out,
        |k| {
            let (activity, trials) = (&activities[k / splits].0, &activities[k / splits].1);
            let split = k % splits;
            let mut rows = Vec::new();
            let Split {
                mut rng,
                train: train_idx,
                test: test_idx,
            } = draw_split(o.seed, split, trials.len());
            let test_idx: Vec<usize> = test_idx.into_iter().take(max_test).collect();
            for &dim in &dims {
                let (pre, train_v) = pca_on(trials, &train_idx, m, dim);
                // The four methods in parallel.
                let dicts: Vec<Result<crate::Dictionary>> = sequentially(&METHODS, |&method| {
                    fit_method(
                        method,
                        &train_v,
                        dim,
                        iterations,
                        o.seed,
                        crate::train::Init::Sines,
                    )
                });
                for (method, dict) in METHODS.iter().zip(dicts) {
                    let dict = dict?;
                    for &noise in &noises {
                        for &ti in &test_idx {
                            let clean = pre.project(&trials[ti].1, dim);
                            let noisy = with_noise(&clean, noise, &mut rng);
                            let yhat = reconstruct(&dict, &noisy, None, *method)?;
                            let e_pca = rms(&clean, &yhat);
                            let e_orig = rms(&trials[ti].1, &pre.back_project(&yhat, dim));
                            rows.push(json!({
                                "activity": activity, "split": split, "dims": dim,
                                "noise_variance": noise, "method": method.name(),
                                "test": trials[ti].0, "e_pca": e_pca, "e_orig": e_orig,
                            }));
                        }
                    }
                }
            }
            Ok(rows)
        },
    )?;
    // Means and spreads per setting.
    let mut table = Vec::new();
    let key = |r: &serde_json::Value| {
        (
            r["activity"].as_str().unwrap_or("").to_string(),
            r["dims"].as_u64().unwrap_or(0),
            r["noise_variance"].as_f64().unwrap_or(0.0).to_bits(),
            r["method"].as_str().unwrap_or("").to_string(),
        )
    };
    let mut keys: Vec<_> = rows.iter().map(key).collect();
    keys.sort();
    keys.dedup();
    for k in &keys {
        let sel: Vec<&serde_json::Value> = rows.iter().filter(|r| &key(r) == k).collect();
        let pca: Vec<f64> = sel.iter().filter_map(|r| r["e_pca"].as_f64()).collect();
        let orig: Vec<f64> = sel.iter().filter_map(|r| r["e_orig"].as_f64()).collect();
        let (pm, ps) = mean_std(&pca);
        let (om, os) = mean_std(&orig);
        table.push(json!({
            "activity": k.0, "dims": k.1, "noise_variance": f64::from_bits(k.2), "method": k.3,
            "e_pca_mean": pm, "e_pca_std": ps, "e_orig_mean": om, "e_orig_std": os, "n": sel.len(),
        }));
    }
    // Figures: error against noise, per activity, at the smallest dimension.
    for activity in ["walk", "run"] {
        for (metric, what) in [
            ("e_pca_mean", "PCA space"),
            ("e_orig_mean", "59 original channels"),
        ] {
            let series: Vec<Series> = METHODS
                .iter()
                .map(|m| Series {
                    label: m.name().to_string(),
                    points: table
                        .iter()
                        .filter(|r| {
                            r["activity"] == activity
                                && r["method"] == m.name()
                                && r["dims"] == dims[0]
                        })
                        .map(|r| {
                            (
                                r["noise_variance"].as_f64().unwrap_or(0.0),
                                r[metric].as_f64().unwrap_or(0.0),
                            )
                        })
                        .collect(),
                    stems: false,
                })
                .filter(|s| !s.points.is_empty())
                .collect();
            if series.is_empty() {
                continue;
            }
            let name = format!(
                "{activity}-{}.svg",
                if metric.starts_with("e_pca") {
                    "pca"
                } else {
                    "orig"
                }
            );
            write_file(
                &dir.join(&name),
                plot(
                    &format!(
                        "Denoising, {activity}, {}-D PCA: RMS error in {what}",
                        dims[0]
                    ),
                    "noise variance",
                    &series,
                )
                .as_bytes(),
            )?;
        }
    }
    let results = json!({
        "experiment": "denoise", "splits": splits, "noise_variances": noises, "dims": dims,
        "iterations": iterations, "seed": o.seed, "summary": table, "runs": rows,
    });
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    for r in &table {
        say(
            out,
            format!(
                "{:>5} D={:<2} σ²={:<5} {:>14}: e_pca {:.3} ± {:.3}, e_orig {:.3} ± {:.3}",
                r["activity"].as_str().unwrap_or(""),
                r["dims"],
                r["noise_variance"],
                r["method"].as_str().unwrap_or(""),
                r["e_pca_mean"].as_f64().unwrap_or(0.0),
                r["e_pca_std"].as_f64().unwrap_or(0.0),
                r["e_orig_mean"].as_f64().unwrap_or(0.0),
                r["e_orig_std"].as_f64().unwrap_or(0.0),
            ),
        )?;
    }
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}

/// Missing data (the paper's Fig. 6): subject 35 walking, two trials to
/// train (2-D PCA), a run of Q/2 or 2Q/3 consecutive frames masked out of
/// each test trial (Q the gait cycle), activations from the observed frames
/// only; errors in the 59 original channels on the missing frames and on
/// the whole trial (per-entry RMS), for every method, and for ours from
/// sinusoid and random initializations.
fn missing(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    let names: Vec<String> = (2..=11).map(|k| format!("35_{k:02}")).collect();
    let (splits, iterations, max_test) = if o.quick {
        (1, 3, 2)
    } else {
        (o.splits.max(1), FULL_ITERATIONS, usize::MAX)
    };
    let asf = crate::mocap::read_asf(&o.data.join("35.asf"))?;
    let trials = load_trials(&o.data, &asf, &names)?;
    if trials.len() < 3 {
        return Err(Error::file(
            &o.data,
            format!(
                "{} walking trials of subject 35 (35_02-35_11), need 3",
                trials.len()
            ),
        ));
    }
    let dir = o.out.join("missing");
    std::fs::create_dir_all(&dir).map_err(|e| Error::file(&dir, format!("cannot create: {e}")))?;
    let m = 59;
    let dim = 2;
    // (label, method, init)
    let variants = [
        ("ours", Method::Ours, crate::train::Init::Sines),
        ("ours-random-init", Method::Ours, crate::train::Init::Random),
        ("mp", Method::Mp, crate::train::Init::Sines),
        ("mp-random-init", Method::Mp, crate::train::Init::Random),
        (
            "mp-refractory",
            Method::MpRefractory,
            crate::train::Init::Sines,
        ),
        ("sc", Method::Sc, crate::train::Init::Sines),
    ];
    let mut rows = Vec::new();
    let done = over_splits(splits, "missing", out, |split| {
        let mut rows = Vec::new();
        let Split {
            train: train_idx,
            test: test_idx,
            ..
        } = draw_split(o.seed, split, trials.len());
        let (pre, train_v) = pca_on(&trials, &train_idx, m, dim);
        let cycle = parse_lengths("auto", 1, &train_v[0], dim)?[0];
        let dicts: Vec<Result<crate::Dictionary>> =
            sequentially(&variants, |&(_, method, init)| {
                fit_method(method, &train_v, dim, iterations, o.seed, init)
            });
        for ((label, method, _), dict) in variants.iter().zip(dicts) {
            let dict = dict?;
            for (gap_name, gap) in [("Q/2", cycle / 2), ("2Q/3", 2 * cycle / 3)] {
                for &ti in test_idx.iter().take(max_test) {
                    let raw = &trials[ti].1;
                    let v = pre.project(raw, dim);
                    let l = v.len() / dim;
                    let mask = gap_mask(l, gap);
                    let yhat = reconstruct(&dict, &v, Some(&mask), *method)?;
                    let back = pre.back_project(&yhat, dim);
                    let on = |keep: &dyn Fn(usize) -> bool| rms_where(raw, &back, m, keep);
                    rows.push(json!({
                        "split": split, "variant": label, "gap": gap_name, "gap_frames": gap,
                        "test": trials[ti].0,
                        "e_missing": on(&|t| !mask[t]),
                        "e_all": on(&|_| true),
                    }));
                }
            }
        }
        Ok(rows)
    })?;
    rows.extend(done);
    let mut table = Vec::new();
    for (label, _, _) in variants {
        for gap in ["Q/2", "2Q/3"] {
            let sel: Vec<&serde_json::Value> = rows
                .iter()
                .filter(|r| r["variant"] == label && r["gap"] == gap)
                .collect();
            let miss: Vec<f64> = sel.iter().filter_map(|r| r["e_missing"].as_f64()).collect();
            let all: Vec<f64> = sel.iter().filter_map(|r| r["e_all"].as_f64()).collect();
            let (mm, ms) = mean_std(&miss);
            let (am, asd) = mean_std(&all);
            say(out, format!("{label:>16} gap {gap:<4}: missing frames {mm:.3} ± {ms:.3}, all frames {am:.3} ± {asd:.3}"))?;
            table.push(
                json!({"variant": label, "gap": gap, "e_missing_mean": mm, "e_missing_std": ms,
                "e_all_mean": am, "e_all_std": asd, "n": sel.len()}),
            );
        }
    }
    let series: Vec<Series> = ["Q/2", "2Q/3"]
        .iter()
        .enumerate()
        .map(|(g, gap)| Series {
            label: format!("gap {gap}"),
            points: variants
                .iter()
                .enumerate()
                .filter_map(|(k, (label, _, _))| {
                    table
                        .iter()
                        .find(|r| r["variant"] == *label && r["gap"] == *gap)
                        .and_then(|r| r["e_missing_mean"].as_f64())
                        .map(|e| (k as f64 + 0.15 * g as f64, e))
                })
                .collect(),
            stems: true,
        })
        .collect();
    write_file(
        &dir.join("missing.svg"),
        plot(
            "Missing data: RMS error on the missing frames (59 channels); 0 ours, 1 ours (random init), 2 mp, 3 mp-refractory, 4 sc",
            "variant",
            &series,
        )
        .as_bytes(),
    )?;
    let results = json!({"experiment": "missing", "splits": splits, "iterations": iterations,
        "seed": o.seed, "summary": table, "runs": rows});
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}

/// Several subjects (the paper's Fig. 5): running of subjects 09 (09_03-09_06)
/// and 35 (35_21-35_23), one trial of each subject to train (2-D PCA fitted on
/// both), the others to test with Gaussian noise of variance 100 in PCA
/// space, P = 1, 2, 3 primitives; e_pca and e_orig for every method.
fn multisubject(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    let (splits, iterations, ps) = if o.quick {
        (1, 3, vec![1, 2])
    } else {
        (o.splits.max(1), FULL_ITERATIONS, vec![1, 2, 3])
    };
    let mut subjects = Vec::new();
    for (subject, names) in [
        ("09", vec!["09_03", "09_04", "09_05", "09_06"]),
        ("35", vec!["35_21", "35_22", "35_23"]),
    ] {
        let asf = crate::mocap::read_asf(&o.data.join(format!("{subject}.asf")))?;
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let trials = load_trials(&o.data, &asf, &names)?;
        if trials.len() < 2 {
            return Err(Error::file(
                &o.data,
                format!("subject {subject}: {} running trials, need 2", trials.len()),
            ));
        }
        subjects.push(trials);
    }
    let dir = o.out.join("multisubject");
    std::fs::create_dir_all(&dir).map_err(|e| Error::file(&dir, format!("cannot create: {e}")))?;
    let (m, dim, noise) = (59, 2, 100.0f64);
    let mut rows = Vec::new();
    let done = over_splits(splits, "multisubject", out, |split| {
        let mut rows = Vec::new();
        let mut rng =
            crate::synth::SplitMix::new(o.seed.wrapping_mul(1000).wrapping_add(split as u64));
        // One training trial per subject, the rest to test.
        let mut train_raw = Vec::new();
        let mut train_sets = Vec::new();
        let mut tests = Vec::new();
        for trials in &subjects {
            let pick = (rng.next_u64() % trials.len() as u64) as usize;
            for (i, t) in trials.iter().enumerate() {
                if i == pick {
                    train_raw.extend_from_slice(&t.1);
                    train_sets.push(&t.1);
                } else {
                    tests.push(t);
                }
            }
        }
        let pre = crate::pca::fit(&train_raw, m, dim);
        let train_v: Vec<Vec<f64>> = train_sets.iter().map(|t| pre.project(t, dim)).collect();
        for &p in &ps {
            let dicts: Vec<Result<crate::Dictionary>> = sequentially(&METHODS, |&method| {
                fit_method_p(
                    method,
                    &train_v,
                    dim,
                    iterations,
                    o.seed,
                    crate::train::Init::Sines,
                    p,
                )
            });
            for (method, dict) in METHODS.iter().zip(dicts) {
                let dict = dict?;
                for (name, raw) in &tests {
                    let clean = pre.project(raw, dim);
                    let noisy = with_noise(&clean, noise, &mut rng);
                    let yhat = reconstruct(&dict, &noisy, None, *method)?;
                    rows.push(json!({
                        "split": split, "primitives": p, "method": method.name(), "test": name,
                        "e_pca": rms(&clean, &yhat), "e_orig": rms(raw, &pre.back_project(&yhat, dim)),
                    }));
                }
            }
        }
        Ok(rows)
    })?;
    rows.extend(done);
    let mut table = Vec::new();
    for &p in &ps {
        for method in METHODS {
            let sel: Vec<&serde_json::Value> = rows
                .iter()
                .filter(|r| r["primitives"] == p && r["method"] == method.name())
                .collect();
            let pca: Vec<f64> = sel.iter().filter_map(|r| r["e_pca"].as_f64()).collect();
            let orig: Vec<f64> = sel.iter().filter_map(|r| r["e_orig"].as_f64()).collect();
            let (pm, psd) = mean_std(&pca);
            let (om, osd) = mean_std(&orig);
            say(
                out,
                format!(
                    "P={p} {:>14}: e_pca {pm:.3} ± {psd:.3}, e_orig {om:.3} ± {osd:.3}",
                    method.name()
                ),
            )?;
            table.push(
                json!({"primitives": p, "method": method.name(), "e_pca_mean": pm, "e_pca_std": psd,
                "e_orig_mean": om, "e_orig_std": osd, "n": sel.len()}),
            );
        }
    }
    let series: Vec<Series> = METHODS
        .iter()
        .map(|m| Series {
            label: m.name().to_string(),
            points: table
                .iter()
                .filter(|r| r["method"] == m.name())
                .map(|r| {
                    (
                        r["primitives"].as_f64().unwrap_or(0.0),
                        r["e_pca_mean"].as_f64().unwrap_or(0.0),
                    )
                })
                .collect(),
            stems: false,
        })
        .collect();
    write_file(
        &dir.join("multisubject.svg"),
        plot(
            "Two subjects running, noise variance 100: RMS error in PCA space",
            "primitives P",
            &series,
        )
        .as_bytes(),
    )?;
    let results = json!({"experiment": "multisubject", "splits": splits, "iterations": iterations,
        "noise_variance": noise, "seed": o.seed, "summary": table, "runs": rows});
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}

/// Sensitivity (the paper's Fig. 7), for ours, on walking of subject 35
/// (two trials to train, the others to test, 2-D PCA): the group-norm weight
/// η over a log range (P = 2), the number of primitives P from 1 to 4 (the
/// default η), and the soft diagonal constraint |H_{p,q,t} − H_{p,q+1,t+1}|
/// ≤ α, as a relaxation at inference of the dictionary trained with the hard
/// one ([`crate::soft`], on the first frames of a test trial: it has ΣQ_p
/// variables a frame). As in the paper, errors (RMS, PCA space) on the
/// training trials, on the clean test trials, and on the frames of a gap of
/// Q/2 missing frames in the middle of each test trial.
fn sensitivity(o: &ExperimentOptions, out: &mut dyn Write) -> Result<()> {
    // The soft-diagonal panel: α values, and the frames of the test trial
    // it encodes.
    let (alphas, alpha_frames) = if o.quick {
        (vec![0.0, 0.1], 40)
    } else {
        (vec![0.0, 0.02, 0.1, 1.0], 120)
    };
    let (splits, iterations, etas, ps, max_test) = if o.quick {
        (1, 3, vec![0.01, 0.1], vec![1, 2], 1)
    } else {
        (
            // Nine trainings a split: three splits keep the run in its
            // half hour (the paper's claims here are about trends).
            o.splits.clamp(1, SENSITIVITY_SPLITS),
            FULL_ITERATIONS,
            vec![0.001, 0.01, 0.05, 0.5, 5.0],
            vec![1, 2, 3, 4],
            DENOISE_TESTS,
        )
    };
    let asf = crate::mocap::read_asf(&o.data.join("35.asf"))?;
    let names: Vec<String> = (2..=11).map(|k| format!("35_{k:02}")).collect();
    let trials = load_trials(&o.data, &asf, &names)?;
    if trials.len() < 3 {
        return Err(Error::file(
            &o.data,
            format!(
                "{} walking trials of subject 35 (35_02-35_11), need 3",
                trials.len()
            ),
        ));
    }
    let dir = o.out.join("sensitivity");
    std::fs::create_dir_all(&dir).map_err(|e| Error::file(&dir, format!("cannot create: {e}")))?;
    let (m, dim) = (59, 2);
    let default_eta = TrainOptions::default().eta;
    // (parameter, value, η, P)
    let mut settings: Vec<(&str, f64, f64, usize)> =
        etas.iter().map(|&e| ("eta", e, e, 2)).collect();
    settings.extend(ps.iter().map(|&p| ("primitives", p as f64, default_eta, p)));
    let on_gap =
        |clean: &[f64], yhat: &[f64], mask: &[bool]| rms_where(clean, yhat, dim, &|t| !mask[t]);
    // One training for every distinct (η, P): the default η at P = 2 is a
    // point of both panels, and the α panel relaxes its dictionary.
    let mut trainings: Vec<(f64, usize)> = Vec::new();
    for &(_, _, eta, p) in &settings {
        if !trainings.contains(&(eta, p)) {
            trainings.push((eta, p));
        }
    }
    let per_split = trainings.len();
    // Every (split, training) is a job of one pool.
    let rows = pooled(
        splits * per_split,
        "sensitivity",
        &|k| {
            let (eta, p) = trainings[k % per_split];
            format!("split {} η {eta} P {p}", k / per_split + 1)
        },
        out,
        |k| {
            let (split, (eta, p)) = (k / per_split, trainings[k % per_split]);
            let mut rows = Vec::new();
            let Split {
                train: train_idx,
                test: test_idx,
                ..
            } = draw_split(o.seed, split, trials.len());
            let (pre, train_v) = pca_on(&trials, &train_idx, m, dim);
            let gap = parse_lengths("auto", 1, &train_v[0], dim)?[0] / 2;
            let options = TrainOptions {
                lengths: parse_lengths("auto", p, &train_v[0], dim)?,
                max_iterations: iterations,
                seed: o.seed,
                eta,
                ..Default::default()
            };
            // A large η can shrink every primitive away: that is a result
            // (too much regularization), with nothing to reconstruct from.
            let dict = match train(&train_v, dim, &options, |_, _, _| {}) {
                Ok((d, _)) => Some(d),
                Err(e) if e.to_string().contains("every primitive vanished") => None,
                Err(e) => return Err(e),
            };
            let encoded = |v: &[f64], mask: Option<&[bool]>| match &dict {
                Some(dict) => reconstruct(dict, v, mask, Method::Ours),
                None => Ok(vec![0.0; v.len()]),
            };
            let mut e_train = Vec::new();
            for v in &train_v {
                e_train.push(rms(v, &encoded(v, None)?));
            }
            let mut tests = Vec::new();
            for &ti in test_idx.iter().take(max_test) {
                let clean = pre.project(&trials[ti].1, dim);
                let mask = gap_mask(clean.len() / dim, gap);
                let e_test = rms(&clean, &encoded(&clean, None)?);
                let e_missing = on_gap(&clean, &encoded(&clean, Some(&mask))?, &mask);
                tests.push((ti, e_test, e_missing));
            }
            for &(parameter, value, _, _) in settings.iter().filter(|s| (s.2, s.3) == (eta, p)) {
                for &(ti, e_test, e_missing) in &tests {
                    rows.push(json!({
                        "split": split, "parameter": parameter, "value": value,
                        "test": trials[ti].0,
                        "kept": dict.as_ref().map_or(0, |d| d.lengths.len()), "gap_frames": gap,
                        "e_train": mean_std(&e_train).0, "e_test": e_test, "e_missing": e_missing,
                    }));
                }
            }
            // The soft diagonal, on the default setting's dictionary.
            if (eta, p) != (default_eta, 2) {
                return Ok(rows);
            }
            if let (Some(dict), Some(&ti)) = (&dict, test_idx.first()) {
                let clean = pre.project(&trials[ti].1, dim);
                let clean = &clean[..clean.len().min(alpha_frames * dim)];
                let l = clean.len() / dim;
                let mask = gap_mask(l, gap.min(l / 2));
                for &alpha in &alphas {
                    let delta = crate::dictionary::DEFAULT_DELTA;
                    let soft = crate::soft::encode_soft(dict, clean, None, delta, alpha)?;
                    let filled = crate::soft::encode_soft(dict, clean, Some(&mask), delta, alpha)?;
                    rows.push(json!({
                        "split": split, "parameter": "alpha", "value": alpha, "test": trials[ti].0,
                        "frames": l, "kept": dict.lengths.len(), "gap_frames": gap.min(l / 2),
                        "largest_slip": soft.largest_slip,
                        "e_test": rms(clean, &soft.reconstruction),
                        "e_missing": on_gap(clean, &filled.reconstruction, &mask),
                    }));
                }
            }
            Ok(rows)
        },
    )?;
    let mut table = Vec::new();
    let alpha_settings: Vec<(&str, f64, f64, usize)> =
        alphas.iter().map(|&a| ("alpha", a, 0.0, 2)).collect();
    for &(parameter, value, _, _) in settings.iter().chain(&alpha_settings) {
        let sel: Vec<&serde_json::Value> = rows
            .iter()
            .filter(|r| r["parameter"] == parameter && r["value"] == value)
            .collect();
        let stat = |field: &str| {
            let v: Vec<f64> = sel.iter().filter_map(|r| r[field].as_f64()).collect();
            if v.is_empty() {
                (None, None)
            } else {
                let (m, s) = mean_std(&v);
                (Some(m), Some(s))
            }
        };
        let (train_m, train_s) = stat("e_train");
        let (test_m, test_s) = stat("e_test");
        let (miss_m, miss_s) = stat("e_missing");
        let shown = |m: Option<f64>, s: Option<f64>| match (m, s) {
            (Some(m), Some(s)) => format!("{m:.3} ± {s:.3}"),
            _ => "-".to_string(),
        };
        say(
            out,
            format!(
                "{parameter} = {value}: train {}, test {}, missing frames {}",
                shown(train_m, train_s),
                shown(test_m, test_s),
                shown(miss_m, miss_s)
            ),
        )?;
        table.push(json!({"parameter": parameter, "value": value,
            "e_train_mean": train_m, "e_train_std": train_s,
            "e_test_mean": test_m, "e_test_std": test_s,
            "e_missing_mean": miss_m, "e_missing_std": miss_s, "n": sel.len()}));
    }
    for (parameter, xlabel, log) in [
        ("eta", "log10 η", true),
        ("primitives", "primitives P", false),
        ("alpha", "α (0: the hard diagonal)", false),
    ] {
        let series = |field: &str, label: &str| Series {
            label: label.into(),
            points: table
                .iter()
                .filter(|r| r["parameter"] == parameter && r[field].is_f64())
                .map(|r| {
                    let v = r["value"].as_f64().unwrap_or(1.0);
                    (
                        if log { v.log10() } else { v },
                        r[field].as_f64().unwrap_or(0.0),
                    )
                })
                .collect(),
            stems: false,
        };
        let mut lines = vec![
            series("e_test_mean", "test"),
            series("e_missing_mean", "test, missing frames"),
        ];
        if parameter != "alpha" {
            lines.insert(0, series("e_train_mean", "training"));
        }
        write_file(
            &dir.join(format!("{parameter}.svg")),
            plot(
                &format!("Sensitivity to {parameter}: RMS error in PCA space (walking, 2-D)"),
                xlabel,
                &lines,
            )
            .as_bytes(),
        )?;
    }
    let results = json!({"experiment": "sensitivity", "splits": splits, "iterations": iterations,
        "seed": o.seed, "summary": table, "runs": rows,
        "alpha": {"frames": alpha_frames, "values": alphas,
            "model": "inference only: the dictionary trained with the hard diagonal (P = 2, default η), relaxed by α when encoding (stprim::soft)"}});
    write_file(&dir.join("results.json"), results.to_string().as_bytes())?;
    say(
        out,
        format!("results: {}", dir.join("results.json").display()),
    )
}

/// `stprim reproduce`: every experiment, in turn.
pub(super) fn cmd_reproduce(o: &ReproduceOptions, out: &mut dyn Write) -> Result<()> {
    let start = std::time::Instant::now();
    for name in [
        "primitives",
        "denoise",
        "multisubject",
        "missing",
        "sensitivity",
    ] {
        let step = std::time::Instant::now();
        let one = ExperimentOptions {
            name: name.to_string(),
            data: o.data.clone(),
            out: o.out.clone(),
            seed: o.seed,
            splits: o.splits,
            quick: o.quick,
        };
        cmd_experiment(&one, out)?;
        say(
            out,
            format!(
                "reproduce: {name} took {:.1} s",
                step.elapsed().as_secs_f64()
            ),
        )?;
    }
    if !o.quick {
        let path = o.out.join("REPRODUCTION.md");
        write_file(&path, super::reproduction::render(&o.out)?.as_bytes())?;
        say(out, format!("reproduce: {}", path.display()))?;
    }
    say(
        out,
        format!(
            "reproduce: all experiments in {:.1} s; results under {}",
            start.elapsed().as_secs_f64(),
            o.out.display()
        ),
    )
}
