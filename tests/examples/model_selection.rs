//! Model selection on recordings stprim's own generator did not make
//! (issue 16): random draws of primitives and recordings with the variation
//! real data has, trained through the `stprim` command as a user would
//! (more primitives and longer lengths than the truth), judged on the number
//! of primitives, each one's length and the onsets found in a second
//! recording of the same primitives.
//!
//! A measurement run by hand, not a test (a draw trains for seconds to
//! minutes):
//!
//! ```text
//! cargo build --release -p stprim
//! cargo run --release -p stprim-tests --example model_selection -- [FIRST] [COUNT]
//! ```
//!
//! `STPRIM_BIN` names the `stprim` binary to run (default: the release
//! build above). `STPRIM_TRAIN_ARGS` adds options to every `stprim train` (to compare
//! settings), `STPRIM_MODEL_SELECTION_DIR` names the working directory
//! under the system's temporary one (to run two comparisons at once).
//!
//! Each draw: 1-5 primitives of 15-120 frames, D 2-32, each primitive
//! Gaussian-smoothed white noise under a taper (none, raised cosine, sin²,
//! or an asymmetric ramp), 6-10 occurrences of each at amplitudes 0.5-1
//! (0.5-0.65 where occurrences overlap, so that the coverage stays within
//! δ = 1.3), apart by 5-40 frames or overlapping by 10-50 % of a length,
//! noise 0-20 % of the signal's RMS. A draw is right when training keeps
//! exactly the true number, each kept primitive matches a different true
//! one with its length within 15 % of that one's span (its columns at or
//! above 5 % of its largest column norm), and the onsets found in the
//! second recording (occurrences of strength ≥ 0.25, shifted by the
//! matched lag) have F1 ≥ 0.95 at ±3 frames.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::Command;
use stprim::synth::{align, f1, match_onsets};

/// The four taper shapes, as a function of the position `x ∈ [0, 1]`.
fn taper(kind: usize, x: f64) -> f64 {
    use std::f64::consts::PI;
    match kind {
        0 => 1.0,
        1 => 0.5 - 0.5 * (2.0 * PI * x).cos(),
        2 => (PI * x).sin().powi(2),
        // A fast rise and a slow fall.
        _ => {
            let rise = 0.2;
            if x < rise {
                (0.5 * PI * x / rise).sin()
            } else {
                (0.5 * PI * (1.0 - x) / (1.0 - rise)).sin().powf(0.7)
            }
        }
    }
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let v: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

/// One primitive: `q` frames of `d` channels, frame-major.
fn primitive(rng: &mut ChaCha8Rng, q: usize, d: usize, kind: usize) -> Vec<Vec<f64>> {
    // White noise over a margin, smoothed by a Gaussian of a sixth of the
    // length (a few bumps a primitive), then tapered.
    let sigma = (q as f64 / 6.0).max(1.5);
    let margin = (3.0 * sigma).ceil() as usize;
    let raw: Vec<Vec<f64>> = (0..q + 2 * margin)
        .map(|_| (0..d).map(|_| gaussian(rng)).collect())
        .collect();
    let mut w: Vec<Vec<f64>> = (0..q)
        .map(|t| {
            let mut col = vec![0.0; d];
            let mut total = 0.0;
            for (j, r) in raw.iter().enumerate() {
                let k = (-0.5 * ((j as f64 - (t + margin) as f64) / sigma).powi(2)).exp();
                total += k;
                for (c, v) in col.iter_mut().zip(r) {
                    *c += k * v;
                }
            }
            let x = if q > 1 {
                t as f64 / (q - 1) as f64
            } else {
                0.5
            };
            col.iter().map(|v| v / total * taper(kind, x)).collect()
        })
        .collect();
    let norm: f64 = w.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
    for col in &mut w {
        for v in col.iter_mut() {
            *v *= 10.0 / norm;
        }
    }
    w
}

struct Draw {
    primitives: Vec<Vec<Vec<f64>>>,
    channels: usize,
    overlapping: bool,
    noise: f64,
    tapers: Vec<usize>,
}

/// A recording of `draw`'s primitives: frames and the true (primitive,
/// onset) pairs.
fn recording(rng: &mut ChaCha8Rng, draw: &Draw) -> (Vec<Vec<f64>>, Vec<(usize, isize)>) {
    let k = draw.primitives.len();
    let per = rng.random_range(6..=10);
    let mut order: Vec<usize> = (0..k).flat_map(|p| std::iter::repeat_n(p, per)).collect();
    for i in (1..order.len()).rev() {
        let j = rng.random_range(0..=i);
        order.swap(i, j);
    }
    let mut placed = Vec::new();
    let mut at = rng.random_range(5..40i64) as isize;
    for &p in &order {
        let q = draw.primitives[p].len() as isize;
        let amplitude = if draw.overlapping {
            rng.random_range(0.5..0.65)
        } else {
            rng.random_range(0.5..1.0)
        };
        placed.push((p, at, amplitude));
        at += if draw.overlapping {
            (q as f64 * rng.random_range(0.5..0.9)).round() as isize
        } else {
            q + rng.random_range(5..40i64) as isize
        };
    }
    let longest = draw.primitives.iter().map(Vec::len).max().unwrap() as isize;
    let frames = (at + longest + rng.random_range(5..30i64) as isize) as usize;
    let mut y = vec![vec![0.0; draw.channels]; frames];
    for &(p, s, a) in &placed {
        for (q, col) in draw.primitives[p].iter().enumerate() {
            for (v, w) in y[s as usize + q].iter_mut().zip(col) {
                *v += a * w;
            }
        }
    }
    let rms =
        (y.iter().flatten().map(|v| v * v).sum::<f64>() / (frames * draw.channels) as f64).sqrt();
    for v in y.iter_mut().flatten() {
        *v += draw.noise * rms * gaussian(rng);
    }
    (y, placed.iter().map(|&(p, s, _)| (p, s)).collect())
}

fn draw(seed: u64) -> Draw {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = rng.random_range(1..=5);
    // D log-uniform over 2-32.
    let channels = (2.0f64 * 16f64.powf(rng.random_range(0.0..1.0))).round() as usize;
    let tapers: Vec<usize> = (0..k).map(|_| rng.random_range(0..4)).collect();
    let primitives = tapers
        .iter()
        .map(|&kind| {
            let q = rng.random_range(15..=120);
            primitive(&mut rng, q, channels, kind)
        })
        .collect();
    Draw {
        primitives,
        channels,
        overlapping: rng.random_bool(0.5),
        noise: rng.random_range(0.0..0.2),
        tapers,
    }
}

fn write_csv(path: &Path, y: &[Vec<f64>]) {
    let mut text = String::new();
    for row in y {
        let cells: Vec<String> = row.iter().map(|v| format!("{v:.6}")).collect();
        text.push_str(&cells.join(","));
        text.push('\n');
    }
    std::fs::write(path, text).unwrap();
}

/// A primitive's span: its columns at or above 5 % of its largest norm.
fn span(w: &[Vec<f64>]) -> usize {
    let norms: Vec<f64> = w
        .iter()
        .map(|c| c.iter().map(|v| v * v).sum::<f64>().sqrt())
        .collect();
    let top = norms.iter().copied().fold(0.0, f64::max);
    let first = norms.iter().position(|&n| n >= 0.05 * top).unwrap_or(0);
    let last = norms.iter().rposition(|&n| n >= 0.05 * top).unwrap_or(0);
    last + 1 - first
}

/// The `stprim` binary: `STPRIM_BIN`, else the workspace's release build
/// (a copy named by `STPRIM_BIN` lets the workspace be rebuilt meanwhile).
fn stprim() -> PathBuf {
    std::env::var_os("STPRIM_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/stprim"))
}

fn main() {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("FIRST and COUNT are numbers"))
        .collect();
    let first = args.first().copied().unwrap_or(1);
    let count = args.get(1).copied().unwrap_or(40);
    let extra = std::env::var("STPRIM_TRAIN_ARGS").unwrap_or_default();
    let dir = std::env::temp_dir().join(
        std::env::var("STPRIM_MODEL_SELECTION_DIR")
            .unwrap_or_else(|_| "stprim-model-selection".into()),
    );
    std::fs::create_dir_all(&dir).unwrap();
    let mut right = 0;
    for seed in first..first + count {
        let d = draw(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let (train, _) = recording(&mut rng, &d);
        let (test, truth) = recording(&mut rng, &d);
        let (train_csv, test_csv) = (
            dir.join(format!("train{seed}.csv")),
            dir.join(format!("test{seed}.csv")),
        );
        write_csv(&train_csv, &train);
        write_csv(&test_csv, &test);
        let k = d.primitives.len();
        let longest = d.primitives.iter().map(Vec::len).max().unwrap();
        let start = (longest as f64 * 1.5).round() as usize;
        let dict_path = dir.join(format!("dict{seed}.json"));
        let started = std::time::Instant::now();
        let out = Command::new(stprim())
            .args(["train", "--format", "csv", "--input"])
            .arg(&train_csv)
            .args(["--primitives", &(k + 1).to_string()])
            .args(["--length", &start.to_string(), "--json", "--out"])
            .arg(&dict_path)
            .args(extra.split_whitespace())
            .output()
            .unwrap();
        let seconds = started.elapsed().as_secs_f64();
        if !out.status.success() {
            println!(
                "draw {seed}: train failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            continue;
        }
        let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        let dict = stprim::io::dictionary::Dictionary::load(&dict_path).unwrap();
        let learned: Vec<Vec<Vec<f64>>> = (0..dict.lengths.len())
            .map(|p| {
                let prims = dict.primitives();
                (0..prims.length(p))
                    .map(|q| prims.column(p, q).to_vec())
                    .collect()
            })
            .collect();
        let matches: Vec<(usize, f64, isize)> = learned
            .iter()
            .map(|l| {
                (0..k)
                    .map(|t| {
                        let (c, lag) = align(&d.primitives[t], l);
                        (t, c, lag)
                    })
                    .fold(
                        (0, f64::NEG_INFINITY, 0),
                        |b, c| if c.1 > b.1 { c } else { b },
                    )
            })
            .collect();
        let occ_path = dir.join(format!("occ{seed}.csv"));
        let enc = Command::new(stprim())
            .args(["encode", "--dict"])
            .arg(&dict_path)
            .arg("--input")
            .arg(&test_csv)
            .args(["--threshold", "0.25", "--occurrences"])
            .arg(&occ_path)
            .output()
            .unwrap();
        assert!(
            enc.status.success(),
            "{}",
            String::from_utf8_lossy(&enc.stderr)
        );
        let found: Vec<(usize, isize)> = std::fs::read_to_string(&occ_path)
            .unwrap()
            .lines()
            .filter(|l| l.chars().next().is_some_and(|c| c.is_ascii_digit()))
            .filter_map(|l| {
                let cells: Vec<&str> = l.split(',').collect();
                let p: usize = cells.first()?.trim().parse().ok()?;
                let onset: f64 = cells.get(1)?.trim().parse().ok()?;
                let m = matches.get(p)?;
                Some((m.0, onset.round() as isize - m.2))
            })
            .collect();
        let onsets = f1(match_onsets(&truth, &found, 3));
        let spans: Vec<usize> = d.primitives.iter().map(|w| span(w)).collect();
        let mut used = vec![false; k];
        let mut ok = dict.lengths.len() == k && onsets >= 0.95;
        for (p, &(t, _, _)) in matches.iter().enumerate() {
            let q = spans[t] as f64;
            ok &= !used[t] && (dict.lengths[p] as f64 - q).abs() <= 0.15 * q;
            used[t] = true;
        }
        right += usize::from(ok);
        println!(
            "draw {seed}: {} K {k} D {} tapers {:?} {} noise {:.2}: spans {spans:?}, started {} of {start}; \
             kept {:?}, matches {:.2?}, onset F1 {onsets:.3}; {} after {} alternations, {seconds:.1} s",
            if ok { "right" } else { "WRONG" },
            d.channels,
            d.tapers,
            if d.overlapping { "overlapping" } else { "apart" },
            d.noise,
            k + 1,
            dict.lengths,
            matches,
            summary["stop"].as_str().unwrap_or("?"),
            summary["alternations"],
        );
    }
    println!("{right} of {count} draws right");
}
