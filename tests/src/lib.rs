//! Shared helpers of the integration tests: seeded random instances of the
//! activation problem, and an independent oracle that solves it with the
//! Clarabel conic interior-point solver in a different formulation.
//!
//! The oracle does not use `stprim-core`'s maps: it builds the shift matrix Φ
//! explicitly, entry by entry from SPEC §1, and solves
//! `min ½||r||²  s.t.  r = M(Φa − y), 0 ≤ a ≤ 1, Aa ≤ δ` over `(a, r)`.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// An owned activation problem.
#[derive(Debug, Clone)]
pub struct Instance {
    /// Channels D.
    pub channels: usize,
    /// Lengths Q_p.
    pub lengths: Vec<usize>,
    /// Weights with stride `max Q · D`.
    pub weights: Vec<f64>,
    /// Stride between primitives.
    pub stride: usize,
    /// Frames, `L · D`.
    pub frames: Vec<f64>,
    /// Observed frames.
    pub mask: Option<Vec<bool>>,
    /// Coverage bound.
    pub delta: f64,
}

/// Shape of a random instance.
#[derive(Debug, Clone)]
pub struct Shape {
    /// Channels.
    pub channels: usize,
    /// Primitive lengths.
    pub lengths: Vec<usize>,
    /// Frames.
    pub frames: usize,
    /// δ.
    pub delta: f64,
    /// Probability that a frame is missing (0: no mask).
    pub missing: f64,
    /// Noise standard deviation relative to the signal.
    pub noise: f64,
}

impl Instance {
    /// Number of frames L.
    pub fn frame_count(&self) -> usize {
        self.frames.len() / self.channels
    }

    /// `w_{p,q}[d]`.
    pub fn w(&self, p: usize, q: usize, d: usize) -> f64 {
        self.weights[p * self.stride + q * self.channels + d]
    }

    /// The core view of the primitives.
    pub fn primitives(&self) -> stprim_core::model::Primitives<'_, f64> {
        stprim_core::model::Primitives::new(
            self.channels,
            &self.lengths,
            &self.weights,
            self.stride,
        )
        .expect("valid primitives")
    }

    /// The core problem.
    pub fn problem(&self) -> stprim_core::problem::Problem<'_, f64> {
        stprim_core::problem::Problem {
            primitives: self.primitives(),
            frames: &self.frames,
            mask: self.mask.as_deref(),
            delta: self.delta,
        }
    }

    /// `(p, s)` of every activation, in the layout of SPEC §1 (primitive by
    /// primitive, onsets `-(Q_p-1) ..= L-1`).
    pub fn activations(&self) -> Vec<(usize, isize)> {
        let l = self.frame_count() as isize;
        let mut v = Vec::new();
        for (p, &q) in self.lengths.iter().enumerate() {
            for s in (1 - q as isize)..l {
                v.push((p, s));
            }
        }
        v
    }

    /// A stream's final activations in the layout of [`activations`](Self::activations).
    pub fn dense_finals(&self, finals: &[stprim::io::csv::Activation]) -> Vec<f64> {
        let acts = self.activations();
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

    fn observed(&self, t: usize) -> bool {
        self.mask.as_ref().is_none_or(|m| m[t])
    }

    /// `½ Σ_t m_t ||y_t − ŷ_t||²` computed densely from the definition.
    pub fn dense_objective(&self, a: &[f64]) -> f64 {
        let l = self.frame_count();
        let d = self.channels;
        let mut yhat = vec![0.0; l * d];
        for (k, &(p, s)) in self.activations().iter().enumerate() {
            for q in 0..self.lengths[p] {
                let t = s + q as isize;
                if t >= 0 && (t as usize) < l {
                    for c in 0..d {
                        yhat[t as usize * d + c] += a[k] * self.w(p, q, c);
                    }
                }
            }
        }
        let mut f = 0.0;
        for t in 0..l {
            if self.observed(t) {
                for c in 0..d {
                    let e = self.frames[t * d + c] - yhat[t * d + c];
                    f += e * e;
                }
            }
        }
        0.5 * f
    }

    /// `½ Σ_t m_t ||y_t||²`, the objective of zero activations.
    pub fn energy(&self) -> f64 {
        self.dense_objective(&vec![0.0; self.activations().len()])
    }

    /// Relative difference of an objective from the oracle's, with the
    /// floor `floor · energy` below which differences are rounding (the
    /// optimum can be an exact fit, 0 up to rounding).
    pub fn relative_excess(&self, ours: f64, oracle: f64, floor: f64) -> f64 {
        (ours - oracle) / oracle.max(floor * self.energy()).max(f64::MIN_POSITIVE)
    }

    /// Largest violation of the box and coverage constraints.
    pub fn dense_violation(&self, a: &[f64]) -> f64 {
        let l = self.frame_count();
        let mut cov = vec![0.0; l];
        let mut worst: f64 = 0.0;
        for (k, &(p, s)) in self.activations().iter().enumerate() {
            worst = worst.max(-a[k]).max(a[k] - 1.0);
            for q in 0..self.lengths[p] {
                let t = s + q as isize;
                if t >= 0 && (t as usize) < l {
                    cov[t as usize] += a[k];
                }
            }
        }
        for c in cov {
            worst = worst.max(c - self.delta);
        }
        worst
    }
}

/// A random instance: smooth random primitives, data made of a few random
/// occurrences plus noise, optional random missing frames.
pub fn random_instance(seed: u64, shape: &Shape) -> Instance {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d = shape.channels;
    let qmax = shape.lengths.iter().copied().max().unwrap_or(1);
    let stride = qmax * d;
    let mut weights = vec![0.0; shape.lengths.len() * stride];
    for (p, &q) in shape.lengths.iter().enumerate() {
        for c in 0..d {
            let f1: f64 = rng.random_range(0.5..2.5);
            let ph: f64 = rng.random_range(0.0..6.3);
            let amp: f64 = rng.random_range(0.3..1.5);
            let off: f64 = rng.random_range(-0.3..0.3);
            for k in 0..q {
                let x = k as f64 / q.max(2) as f64;
                weights[p * stride + k * d + c] =
                    amp * (std::f64::consts::TAU * f1 * x + ph).sin() + off;
            }
        }
    }
    let l = shape.frames;
    let mut frames = vec![0.0; l * d];
    let occurrences = 1 + l / (qmax + 1);
    for _ in 0..occurrences {
        let p = rng.random_range(0..shape.lengths.len());
        let q = shape.lengths[p];
        let s = rng.random_range((1 - q as i64)..l as i64) as isize;
        let a: f64 = rng.random_range(0.2..1.2);
        for k in 0..q {
            let t = s + k as isize;
            if t >= 0 && (t as usize) < l {
                for c in 0..d {
                    frames[t as usize * d + c] += a * weights[p * stride + k * d + c];
                }
            }
        }
    }
    for v in frames.iter_mut() {
        let n: f64 = rng.random_range(-1.0..1.0);
        *v += shape.noise * n;
    }
    let mask = (shape.missing > 0.0).then(|| {
        (0..l)
            .map(|_| rng.random_range(0.0..1.0) >= shape.missing)
            .collect()
    });
    Instance {
        channels: d,
        lengths: shape.lengths.clone(),
        weights,
        stride,
        frames,
        mask,
        delta: shape.delta,
    }
}

/// Solves with Clarabel and insists that it solved: an oracle that
/// stopped early (iteration limit, numerical trouble, an infeasibility
/// certificate) would make every comparison against it meaningless.
pub fn clarabel_solved(solver: &mut DefaultSolver<f64>) -> SolverStatus {
    solver.solve();
    clarabel_checked(solver)
}

/// [`clarabel_solved`] of a solver that has run.
pub fn clarabel_checked(solver: &DefaultSolver<f64>) -> SolverStatus {
    let status = solver.solution.status;
    assert!(
        matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved),
        "the Clarabel oracle did not solve: {status:?}"
    );
    status
}

/// What the oracle found.
#[derive(Debug, Clone)]
pub struct OracleSolution {
    /// Activations in the SPEC layout.
    pub activations: Vec<f64>,
    /// Objective recomputed densely at those activations.
    pub objective: f64,
    /// Clarabel's own status.
    pub status: SolverStatus,
}

/// Solves the instance with Clarabel (see the module docs for the form).
pub fn oracle(inst: &Instance) -> OracleSolution {
    let n = inst.activations().len();
    oracle_within(inst, &vec![0.0; n], &vec![1.0; n])
}

/// One frame's window of a stream, in the order of
/// [`Instance::activations`]: the box of its problem for [`oracle_within`]
/// and the stream's activations in it.
pub struct StreamedWindow {
    /// Lower bounds.
    pub lo: Vec<f64>,
    /// Upper bounds.
    pub hi: Vec<f64>,
    /// The stream's activations: finals as emitted, live ones as they are.
    pub ours: Vec<f64>,
    /// Live (free in the box).
    pub free: Vec<bool>,
}

/// The window of the frame `now` of a stream whose onsets before `oldest`
/// are final: those fixed a hair inside where the stream emitted them
/// (`emitted`; Clarabel needs an interior, as in [`receding_horizon`]),
/// onsets `oldest..=now` live at `live(p, s)` and free in the box, later
/// ones held at 0.
pub fn streamed_window(
    acts: &[(usize, isize)],
    oldest: i64,
    now: i64,
    emitted: &[f64],
    live: impl Fn(usize, i64) -> f64,
) -> StreamedWindow {
    let n = acts.len();
    let mut w = StreamedWindow {
        lo: vec![0.0; n],
        hi: vec![1.0; n],
        ours: vec![0.0; n],
        free: vec![false; n],
    };
    for (k, &(p, o)) in acts.iter().enumerate() {
        let o = o as i64;
        if o < oldest {
            let a = emitted[k] * (1.0 - 1e-7);
            (w.lo[k], w.hi[k], w.ours[k]) = (a, a, emitted[k]);
        } else if o <= now {
            w.ours[k] = live(p, o);
            w.free[k] = true;
        } else {
            w.hi[k] = 0.0;
        }
    }
    w
}

/// As [`oracle`], with the box `lo ≤ a ≤ hi` instead of `0 ≤ a ≤ 1`
/// (`lo = hi` fixes an activation), in the order of
/// [`Instance::activations`].
pub fn oracle_within(inst: &Instance, lo: &[f64], hi: &[f64]) -> OracleSolution {
    let l = inst.frame_count();
    let d = inst.channels;
    let acts = inst.activations();
    let n = acts.len();
    assert!(lo.len() == n && hi.len() == n, "one bound per activation");
    let observed: Vec<usize> = (0..l).filter(|&t| inst.observed(t)).collect();
    let m = observed.len() * d;
    // Row of residual (t, c) among the equality rows.
    let mut row_of = vec![usize::MAX; l];
    for (k, &t) in observed.iter().enumerate() {
        row_of[t] = k * d;
    }
    let rows = m + 2 * n + l;
    let mut colptr = vec![0usize];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for (k, &(p, s)) in acts.iter().enumerate() {
        let mut col: Vec<(usize, f64)> = Vec::new();
        for q in 0..inst.lengths[p] {
            let t = s + q as isize;
            if t < 0 || t as usize >= l {
                continue;
            }
            let t = t as usize;
            if row_of[t] != usize::MAX {
                for c in 0..d {
                    let w = inst.w(p, q, c);
                    if w != 0.0 {
                        col.push((row_of[t] + c, -w));
                    }
                }
            }
        }
        col.push((m + k, -1.0));
        col.push((m + n + k, 1.0));
        for q in 0..inst.lengths[p] {
            let t = s + q as isize;
            if t >= 0 && (t as usize) < l {
                col.push((m + 2 * n + t as usize, 1.0));
            }
        }
        col.sort_by_key(|e| e.0);
        for (r, v) in col {
            rowval.push(r);
            nzval.push(v);
        }
        colptr.push(rowval.len());
    }
    for j in 0..m {
        rowval.push(j);
        nzval.push(1.0);
        colptr.push(rowval.len());
    }
    let a_mat = CscMatrix::new(rows, n + m, colptr, rowval, nzval);
    let mut b = vec![0.0; rows];
    for (k, &t) in observed.iter().enumerate() {
        for c in 0..d {
            b[k * d + c] = inst.frames[t * d + c];
        }
    }
    for k in 0..n {
        b[m + k] = -lo[k];
        b[m + n + k] = hi[k];
    }
    for t in 0..l {
        b[m + 2 * n + t] = inst.delta;
    }
    // r − Φa = −y would be the natural sign; with r = Φa − y written as
    // −Φa + r = −y, we flip b for the residual rows.
    for v in b[..m].iter_mut() {
        *v = -*v;
    }
    let mut pcol = vec![0usize; n + 1];
    let mut prow = Vec::new();
    let mut pval = Vec::new();
    for j in 0..m {
        prow.push(n + j);
        pval.push(1.0);
        pcol.push(prow.len());
    }
    let p_mat = CscMatrix::new(n + m, n + m, pcol, prow, pval);
    let q = vec![0.0; n + m];
    let cones = [ZeroConeT(m), NonnegativeConeT(2 * n + l)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(400)
        .tol_gap_abs(1e-13)
        .tol_gap_rel(1e-13)
        .tol_feas(1e-12)
        .build()
        .expect("settings");
    let mut solver =
        DefaultSolver::new(&p_mat, &q, &a_mat, &b, &cones, settings).expect("clarabel setup");
    clarabel_solved(&mut solver);
    let activations = solver.solution.x[..n].to_vec();
    let objective = inst.dense_objective(&activations);
    OracleSolution {
        activations,
        objective,
        status: solver.solution.status,
    }
}

/// What an exact streaming encoder with latency `latency` reaches on the
/// instance: after each frame `t` the window problem (frames `0..=t` in the
/// data term, the frames to come missing but their coverage binding, the
/// final activations fixed) solved by [`oracle_within`], onsets `s` with
/// `s + latency ≤ t` fixed at that solution (a hair inside the box, so that
/// rounding keeps the later problems feasible); then the rest solved with
/// every frame. Returns that last solution.
pub fn receding_horizon(inst: &Instance, latency: usize) -> OracleSolution {
    let acts = inst.activations();
    let n = acts.len();
    let l = inst.frame_count();
    let mut window = inst.clone();
    let (mut lo, mut hi) = (vec![0.0; n], vec![1.0; n]);
    let mut fixed = vec![false; n];
    for t in 0..l {
        let due = |s: isize| s + latency as isize <= t as isize;
        if !acts.iter().zip(&fixed).any(|(&(_, s), &f)| !f && due(s)) {
            continue;
        }
        window.mask = Some(
            (0..l)
                .map(|u| u <= t && inst.mask.as_ref().is_none_or(|m| m[u]))
                .collect(),
        );
        let solution = oracle_within(&window, &lo, &hi);
        for (k, &(_, s)) in acts.iter().enumerate() {
            if !fixed[k] && due(s) {
                fixed[k] = true;
                let a = solution.activations[k].clamp(0.0, 1.0) * (1.0 - 1e-7);
                (lo[k], hi[k]) = (a, a);
            }
        }
    }
    window.mask = inst.mask.clone();
    oracle_within(&window, &lo, &hi)
}

/// Base of the seeds a test draws: `STPRIM_TEST_SEED` if set (so a checker
/// can run the suite on instances nobody has seen), else `default`.
pub fn seed_base(default: u64) -> u64 {
    match std::env::var("STPRIM_TEST_SEED") {
        Ok(s) => s
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("STPRIM_TEST_SEED={s:?}: not an unsigned integer")),
        Err(_) => default,
    }
}

/// A path inside the repository (`data/cmu/35.asf`, `firmware/data/...`).
pub fn repo(path: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(path)
}

/// The event lines (`{"event": ...}`) of a command's output, in order:
/// what `stream`, `replay` and `listen` print alike.
pub fn event_lines(out: &str) -> Vec<String> {
    out.lines()
        .filter(|l| l.starts_with("{\"event\""))
        .map(str::to_string)
        .collect()
}

/// A fresh empty directory under the system temp dir.
pub fn temp_dir(tag: &str) -> std::path::PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static COUNT: AtomicUsize = AtomicUsize::new(0);
    let k = COUNT.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("stprim-{tag}-{}-{k}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Runs the `stprim` CLI in-process (the function `main` calls); returns
/// `(exit code, stdout, stderr)`.
pub fn run_cli(args: &[&str]) -> (i32, String, String) {
    let mut out = Vec::new();
    let mut err = Vec::new();
    let mut full = vec!["stprim"];
    full.extend_from_slice(args);
    let code = stprim::cli::run(full, &mut out, &mut err);
    (
        code,
        String::from_utf8_lossy(&out).into_owned(),
        String::from_utf8_lossy(&err).into_owned(),
    )
}

impl Instance {
    /// Writes the dictionary as minimal JSON, the frames as CSV with a header
    /// and the mask (if any) as CSV; returns their paths.
    pub fn write_files(&self, dir: &std::path::Path) -> (String, String, Option<String>) {
        let l = self.frame_count();
        let d = self.channels;
        let prims: Vec<String> = self
            .lengths
            .iter()
            .enumerate()
            .map(|(p, &q)| {
                let frames: Vec<String> = (0..q)
                    .map(|k| {
                        let v: Vec<String> =
                            (0..d).map(|c| format!("{:e}", self.w(p, k, c))).collect();
                        format!("[{}]", v.join(","))
                    })
                    .collect();
                format!("{{\"weights\": [{}]}}", frames.join(","))
            })
            .collect();
        let dict = dir.join("dict.json");
        std::fs::write(&dict, format!("{{\"primitives\": [{}]}}", prims.join(","))).expect("write");
        let mut csv = (0..d)
            .map(|c| format!("c{c}"))
            .collect::<Vec<_>>()
            .join(",")
            + "\n";
        for t in 0..l {
            let row: Vec<String> = (0..d)
                .map(|c| format!("{:e}", self.frames[t * d + c]))
                .collect();
            csv += &row.join(",");
            csv += "\n";
        }
        let frames = dir.join("frames.csv");
        std::fs::write(&frames, csv).expect("write");
        let mask = self.mask.as_ref().map(|m| {
            let path = dir.join("mask.csv");
            let text: String = m.iter().map(|&b| if b { "1\n" } else { "0\n" }).collect();
            std::fs::write(&path, text).expect("write");
            path.display().to_string()
        });
        (
            dict.display().to_string(),
            frames.display().to_string(),
            mask,
        )
    }

    /// Activations in the SPEC layout from an activations CSV
    /// (`primitive,onset,strength`).
    pub fn activations_from_csv(&self, path: &std::path::Path) -> Vec<f64> {
        let index: std::collections::HashMap<(usize, isize), usize> = self
            .activations()
            .into_iter()
            .enumerate()
            .map(|(k, ps)| (ps, k))
            .collect();
        let mut a = vec![0.0; index.len()];
        let text = std::fs::read_to_string(path).expect("read");
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let p: usize = f[0].parse().expect("primitive");
            let s: isize = f[1].parse().expect("onset");
            let v: f64 = f[2].parse().expect("strength");
            a[index[&(p, s)]] = v;
        }
        a
    }
}

/// A compressed-sparse-column matrix for Clarabel from `(row, column,
/// value)` triplets (duplicates summed).
pub fn csc(m: usize, n: usize, trip: &[(usize, usize, f64)]) -> clarabel::algebra::CscMatrix<f64> {
    let mut cols: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for &(r, c, v) in trip {
        cols[c].push((r, v));
    }
    let mut colptr = vec![0];
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    for col in cols.iter_mut() {
        col.sort_by_key(|e| e.0);
        let mut merged: Vec<(usize, f64)> = Vec::new();
        for &(r, v) in col.iter() {
            match merged.last_mut() {
                Some(last) if last.0 == r => last.1 += v,
                _ => merged.push((r, v)),
            }
        }
        for (r, v) in merged {
            rowval.push(r);
            nzval.push(v);
        }
        colptr.push(rowval.len());
    }
    clarabel::algebra::CscMatrix::new(m, n, colptr, rowval, nzval)
}

/// A connected pair of ptys; killing socat closes both.
pub struct PtyPair {
    socat: std::process::Child,
    /// The end a device (or a sensor) writes to.
    pub device_end: String,
    /// The end the host tools open.
    pub host_end: String,
}

impl PtyPair {
    /// Cuts the line: both ends go away (a device unplugged).
    pub fn cut(&mut self) {
        let _ = self.socat.kill();
        let _ = self.socat.wait();
    }
}

impl Drop for PtyPair {
    fn drop(&mut self) {
        let _ = self.socat.kill();
        let _ = self.socat.wait();
    }
}

/// A pair of ptys joined by socat, or `None` (and a note) without socat,
/// unless `STPRIM_REQUIRE_SERIAL=1`, where its absence fails the test.
pub fn pty_pair() -> Option<PtyPair> {
    use std::io::BufRead;
    use std::process::{Command, Stdio};
    let spawned = Command::new("socat")
        .args(["-d", "-d", "pty,raw,echo=0", "pty,raw,echo=0"])
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn();
    let mut socat = match spawned {
        Ok(c) => c,
        Err(e) => {
            assert!(
                std::env::var("STPRIM_REQUIRE_SERIAL").as_deref() != Ok("1"),
                "socat is required here: {e}"
            );
            eprintln!("socat not found ({e}): serial tool tests skipped");
            return None;
        }
    };
    let mut lines = std::io::BufReader::new(socat.stderr.take().unwrap()).lines();
    let mut ptys = Vec::new();
    while ptys.len() < 2 {
        let line = lines.next().expect("socat output").unwrap();
        if let Some(at) = line.find("/dev/pts/") {
            ptys.push(line[at..].trim().to_string());
        }
    }
    // Keep draining socat's stderr so it never blocks on it.
    std::thread::spawn(move || for _ in lines {});
    Some(PtyPair {
        socat,
        device_end: ptys[0].clone(),
        host_end: ptys[1].clone(),
    })
}
pub mod fuzz;

/// The cells of the row of a table in `docs/DESIGN.md` that starts with
/// `| {start}`: figures the document states, for tests that hold them.
pub fn design_row(start: &str) -> Vec<String> {
    let text = std::fs::read_to_string(repo("docs/DESIGN.md")).expect("docs/DESIGN.md");
    let row = text
        .lines()
        .find(|l| l.starts_with(&format!("| {start}")))
        .unwrap_or_else(|| panic!("docs/DESIGN.md has no row starting `| {start}`"));
    row.trim_matches('|')
        .split(" | ")
        .map(|c| c.trim().to_string())
        .collect()
}

/// The numbers in a table cell, in order: decimals (`1.0034`), integers
/// with spaces between digit groups (`437 697`) and exponents (`7.2e-5`).
pub fn cell_numbers(cell: &str) -> Vec<f64> {
    let mut out = Vec::new();
    let mut number = String::new();
    let chars: Vec<char> = cell.chars().collect();
    for (k, &c) in chars.iter().enumerate() {
        let grouped = c == ' '
            && !number.is_empty()
            && !number.contains('.')
            && chars
                .get(k + 1..k + 4)
                .is_some_and(|g| g.iter().all(char::is_ascii_digit))
            && chars.get(k + 4).is_none_or(|c| !c.is_ascii_digit());
        let exponent = c == 'e'
            && !number.is_empty()
            && !number.contains('e')
            && chars
                .get(k + 1)
                .is_some_and(|n| n.is_ascii_digit() || *n == '-');
        if c.is_ascii_digit()
            || (c == '.' && !number.is_empty())
            || exponent
            || (c == '-' && number.ends_with('e'))
        {
            number.push(c);
        } else if !grouped && !number.is_empty() {
            out.extend(number.trim_end_matches('.').parse::<f64>().ok());
            number.clear();
        }
    }
    out.extend(number.trim_end_matches('.').parse::<f64>().ok());
    out
}

#[cfg(test)]
mod design_tests {
    #[test]
    fn cell_numbers_read_decimals_and_digit_groups() {
        assert_eq!(
            super::cell_numbers("1.0034 / 1.0047 / 1.0070"),
            [1.0034, 1.0047, 1.0070]
        );
        assert_eq!(
            super::cell_numbers("mean 438 200, max 707 219"),
            [438_200.0, 707_219.0]
        );
        assert_eq!(
            super::cell_numbers("7.2e-5 above it (within 1e-4); 2.21 times, the edge"),
            [7.2e-5, 1e-4, 2.21]
        );
        assert_eq!(
            super::cell_numbers("25 / 26 / 26 / 26 / 25 events, every true occurrence found"),
            [25.0, 26.0, 26.0, 26.0, 25.0]
        );
    }
}
