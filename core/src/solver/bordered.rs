//! Solves with a symmetric band matrix `K₀` after rows and columns were
//! added to it or taken out of it, without refactoring `K₀`: the Schur
//! complement method of active-set QP solvers (Gill, Murray, Saunders and
//! Wright; Bartlett and Biegler's QPSchur).
//!
//! The system solved is the bordered one
//!
//! ```text
//! [ K₀  V ] [x]   [b₀]
//! [ Vᵀ  Z ] [y] = [b₁]
//! ```
//!
//! where each border column is either an added item (its couplings `v` with
//! the items of `K₀`, and `z` with the other border items) or an item of
//! `K₀` taken out (`v = e_k`, `z = 0`: it pins `x_k = 0` and its multiplier
//! `y` absorbs row `k`'s equation). With `Y = K₀⁻¹V` kept from when each
//! column came, a solve is one band solve with `K₀`'s factor plus a dense
//! solve with the small Schur complement `S = Z − VᵀY`:
//! `y = S⁻¹(b₁ − Vᵀ K₀⁻¹ b₀)`, `x = K₀⁻¹ b₀ − Y y`.
//!
//! `K₀` of an active-set method is often nearly singular (its rows of
//! held constraints nearly dependent, kept apart by a small ridge), and the
//! Schur complement then subtracts large numbers: [`Bordered::solve`]
//! refines the solution against the bordered system itself (kept
//! unfactored), which brings it back to what a fresh factorisation gives.
//!
//! Memory is the caller's: one slice, split by [`Bordered::new`].

use super::band::{ldl_band, ldl_solve};

/// `K₀`'s `LDLᵀ` factor and up to `cap` border columns.
pub(crate) struct Bordered<'w> {
    n: usize,
    b: usize,
    cap: usize,
    len: usize,
    factor: &'w mut [f64],
    matrix: &'w mut [f64],
    columns: &'w mut [f64],
    solved: &'w mut [f64],
    schur: &'w mut [f64],
    coupling: &'w mut [f64],
    lu: &'w mut [f64],
    scratch: &'w mut [f64],
}

/// Refinement steps of a bordered solve.
const REFINEMENTS: usize = 2;

impl<'w> Bordered<'w> {
    /// The `f64` values a `Bordered` of `n` items, half-bandwidth `b` and
    /// `cap` border columns needs.
    pub(crate) const fn len(n: usize, b: usize, cap: usize) -> usize {
        2 * n * (b + 1) + Self::border_len(n, cap)
    }

    /// What [`len`](Self::len) needs besides the two band matrices.
    const fn border_len(n: usize, cap: usize) -> usize {
        2 * cap * n + 3 * cap * cap + 4 * (n + cap)
    }

    /// Splits `memory` for up to `items` items in `K₀` and `cap` border
    /// columns, `K₀` and its factor taking what the columns leave (at least
    /// [`len`](Self::len)`(items, b, cap)` values hold them for a
    /// half-bandwidth `b`); `None` if nothing is left for them.
    pub(crate) fn new(memory: &'w mut [f64], items: usize, cap: usize) -> Option<Self> {
        let border = Self::border_len(items, cap);
        if memory.len() < border {
            return None;
        }
        let (columns, rest) = memory.split_at_mut(cap * items);
        let (solved, rest) = rest.split_at_mut(cap * items);
        let (schur, rest) = rest.split_at_mut(cap * cap);
        let (coupling, rest) = rest.split_at_mut(cap * cap);
        let (lu, rest) = rest.split_at_mut(cap * cap);
        let (scratch, rest) = rest.split_at_mut(4 * (items + cap));
        let half = rest.len() / 2;
        let (factor, matrix) = rest.split_at_mut(half);
        Some(Bordered {
            n: 0,
            b: 0,
            cap,
            len: 0,
            factor,
            matrix,
            columns,
            solved,
            schur,
            coupling,
            lu,
            scratch,
        })
    }

    /// The band storage (row-major lower, see [`super::band`]) to fill with
    /// `K₀` before [`factor`](Self::factor), for `n ≤` the capacity items
    /// and half-bandwidth `b ≤` the capacity's.
    pub(crate) fn band_mut(&mut self, n: usize, b: usize) -> Option<&mut [f64]> {
        if n * (b + 1) > self.factor.len() || n * self.cap > self.columns.len() {
            self.n = 0;
            self.len = 0;
            return None;
        }
        self.n = n;
        self.b = b;
        self.len = 0;
        Some(&mut self.factor[..n * (b + 1)])
    }

    /// Factors the band filled through [`band_mut`](Self::band_mut) and
    /// drops every border column; `false` on a zero pivot.
    pub(crate) fn factor(&mut self) -> bool {
        self.len = 0;
        let size = self.n * (self.b + 1);
        self.matrix[..size].copy_from_slice(&self.factor[..size]);
        ldl_band(&mut self.factor[..size], self.n, self.b)
    }

    /// Border columns in use.
    pub(crate) fn columns(&self) -> usize {
        self.len
    }

    /// Whether another column fits.
    pub(crate) fn full(&self) -> bool {
        self.len == self.cap
    }

    /// Adds a border column: `v` its couplings with `K₀`'s items (`n`
    /// values), `z` with the border columns so far and itself (`columns() +
    /// 1` values). `false` if there is no room.
    pub(crate) fn push(&mut self, v: &[f64], z: &[f64]) -> bool {
        let (n, j) = (self.n, self.len);
        if j == self.cap || v.len() != n || z.len() != j + 1 {
            return false;
        }
        self.columns[j * n..(j + 1) * n].copy_from_slice(v);
        let y = &mut self.solved[j * n..(j + 1) * n];
        y.copy_from_slice(v);
        ldl_solve(&self.factor[..n * (self.b + 1)], n, self.b, y);
        for (l, &zl) in z.iter().enumerate() {
            let yl = &self.solved[l * n..(l + 1) * n];
            let s = zl - dot(v, yl);
            self.schur[j * self.cap + l] = s;
            self.schur[l * self.cap + j] = s;
            self.coupling[j * self.cap + l] = zl;
            self.coupling[l * self.cap + j] = zl;
        }
        self.len += 1;
        true
    }

    /// Removes border column `j`; the later ones move down by one.
    pub(crate) fn remove(&mut self, j: usize) {
        if j >= self.len {
            return;
        }
        let (n, cap) = (self.n, self.cap);
        self.columns.copy_within((j + 1) * n..self.len * n, j * n);
        self.solved.copy_within((j + 1) * n..self.len * n, j * n);
        for table in [&mut *self.schur, &mut *self.coupling] {
            for r in 0..self.len {
                table.copy_within(r * cap + j + 1..r * cap + self.len, r * cap + j);
            }
            table.copy_within((j + 1) * cap..self.len * cap, j * cap);
        }
        self.len -= 1;
    }

    /// Solves the bordered system in place: `x` (the `n` items of `K₀`) is
    /// `b₀` on entry, `y` (one per border column) is `b₁`; then refines
    /// the solution [`REFINEMENTS`] times against the system itself.
    /// `false` if the Schur complement is singular.
    pub(crate) fn solve(&mut self, x: &mut [f64], y: &mut [f64]) -> bool {
        let (n, m) = (self.n, self.len);
        if x.len() < n || y.len() < m {
            return false;
        }
        if m == 0 {
            // A fresh factorisation needs no refinement.
            return self.solve_once(x, y);
        }
        let scratch = core::mem::take(&mut self.scratch);
        let (rhs, residual) = scratch.split_at_mut(n + m);
        let residual = &mut residual[..n + m];
        rhs[..n].copy_from_slice(&x[..n]);
        rhs[n..].copy_from_slice(&y[..m]);
        let mut solved = self.solve_once(x, y);
        for _ in 0..REFINEMENTS {
            if !solved {
                break;
            }
            // r = b − M [x; y], M = [K₀ V; Vᵀ Z]; then [x; y] += M⁻¹ r.
            residual.copy_from_slice(rhs);
            let (r0, r1) = residual.split_at_mut(n);
            band_multiply_sub(&self.matrix[..n * (self.b + 1)], n, self.b, &x[..n], r0);
            for j in 0..m {
                let v = &self.columns[j * n..(j + 1) * n];
                let yj = y[j];
                for (ri, &vi) in r0.iter_mut().zip(v) {
                    *ri -= vi * yj;
                }
                r1[j] -= dot(v, &x[..n]);
                for (l, &yl) in y[..m].iter().enumerate() {
                    r1[j] -= self.coupling[j * self.cap + l] * yl;
                }
            }
            solved = self.solve_once(r0, r1);
            for (xi, &d) in x[..n].iter_mut().zip(r0.iter()) {
                *xi += d;
            }
            for (yi, &d) in y[..m].iter_mut().zip(r1.iter()) {
                *yi += d;
            }
        }
        self.scratch = scratch;
        solved
    }

    fn solve_once(&mut self, x: &mut [f64], y: &mut [f64]) -> bool {
        let (n, m, cap) = (self.n, self.len, self.cap);
        ldl_solve(&self.factor[..n * (self.b + 1)], n, self.b, &mut x[..n]);
        if m == 0 {
            return true;
        }
        for (j, yj) in y[..m].iter_mut().enumerate() {
            *yj -= dot(&self.columns[j * n..(j + 1) * n], &x[..n]);
        }
        // Gaussian elimination with partial pivoting on a copy of S: it is
        // symmetric but indefinite, and small.
        for r in 0..m {
            self.lu[r * m..(r + 1) * m].copy_from_slice(&self.schur[r * cap..r * cap + m]);
        }
        let lu = &mut self.lu[..m * m];
        let scale = lu.iter().fold(0.0f64, |a, &v| a.max(libm::fabs(v)));
        for c in 0..m {
            let mut best = c;
            for r in c + 1..m {
                if libm::fabs(lu[r * m + c]) > libm::fabs(lu[best * m + c]) {
                    best = r;
                }
            }
            let p = lu[best * m + c];
            // (A NaN pivot fails too.)
            if libm::fabs(p) <= scale * 1e-14 || p.is_nan() {
                return false;
            }
            if best != c {
                for k in 0..m {
                    lu.swap(c * m + k, best * m + k);
                }
                y.swap(c, best);
            }
            for r in c + 1..m {
                let f = lu[r * m + c] / p;
                if f != 0.0 {
                    for k in c + 1..m {
                        lu[r * m + k] -= f * lu[c * m + k];
                    }
                    y[r] -= f * y[c];
                }
            }
        }
        for c in (0..m).rev() {
            let mut s = y[c];
            for k in c + 1..m {
                s -= lu[c * m + k] * y[k];
            }
            y[c] = s / lu[c * m + c];
        }
        for (j, &yj) in y[..m].iter().enumerate() {
            if yj != 0.0 {
                for (xi, &v) in x[..n].iter_mut().zip(&self.solved[j * n..(j + 1) * n]) {
                    *xi -= yj * v;
                }
            }
        }
        true
    }
}

/// `r −= K x` for a symmetric `K` in row-major lower band storage.
fn band_multiply_sub(k: &[f64], n: usize, b: usize, x: &[f64], r: &mut [f64]) {
    let w = b + 1;
    for i in 0..n {
        let j0 = i.saturating_sub(b);
        let row = &k[i * w + j0 + b - i..i * w + b];
        let mut s = k[i * w + b] * x[i];
        for (j, &kij) in (j0..i).zip(row) {
            s += kij * x[j];
            r[j] -= kij * x[i];
        }
        r[i] -= s;
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        }
    }

    /// Solves a dense system by Gaussian elimination with partial pivoting.
    fn dense_solve(mut a: Vec<f64>, mut r: Vec<f64>) -> Vec<f64> {
        let n = r.len();
        for c in 0..n {
            let p = (c..n)
                .max_by(|&i, &j| a[i * n + c].abs().total_cmp(&a[j * n + c].abs()))
                .unwrap();
            for k in 0..n {
                a.swap(c * n + k, p * n + k);
            }
            r.swap(c, p);
            for i in c + 1..n {
                let f = a[i * n + c] / a[c * n + c];
                for k in c..n {
                    a[i * n + k] -= f * a[c * n + k];
                }
                r[i] -= f * r[c];
            }
        }
        for c in (0..n).rev() {
            let s: f64 = (c + 1..n).map(|k| a[c * n + k] * r[k]).sum();
            r[c] = (r[c] - s) / a[c * n + c];
        }
        r
    }

    /// The system of the items `kept` of the dense `total × total` matrix
    /// `k`, solved densely.
    fn solve_kept(k: &[f64], total: usize, kept: &[usize], rhs: &[f64]) -> Vec<f64> {
        let a: Vec<f64> = kept
            .iter()
            .flat_map(|&i| kept.iter().map(move |&j| k[i * total + j]))
            .collect();
        dense_solve(a, kept.iter().map(|&i| rhs[i]).collect())
    }

    /// Loads the leading `n × n` block (half-bandwidth `b`) of the dense
    /// `total × total` matrix `k` as `K₀` and factors it.
    fn factor_leading(sys: &mut Bordered<'_>, k: &[f64], total: usize, n: usize, b: usize) {
        let band = sys.band_mut(n, b).unwrap();
        for i in 0..n {
            for j in i.saturating_sub(b)..=i {
                band[i * (b + 1) + j + b - i] = k[i * total + j];
            }
        }
        assert!(sys.factor());
    }

    /// A quasi-definite band matrix of `n + extra` items (every third
    /// negative): `K₀` is its first `n`, the rest are added as border
    /// columns; then some of `K₀`'s items are taken out and the first
    /// added one is removed again. The bordered solve must match a dense
    /// solve of the system of the items left.
    #[test]
    fn bordered_solves_match_the_modified_system() {
        for (n, b, extra, out, seed) in [(12, 3, 3, 2, 1u64), (40, 6, 5, 4, 2), (9, 8, 4, 3, 3)] {
            let mut rng = Lcg(seed);
            let total = n + extra;
            let mut k = vec![0.0; total * total];
            for i in 0..total {
                for j in 0..i {
                    if i - j <= b || i >= n || j >= n {
                        let v = rng.next();
                        k[i * total + j] = v;
                        k[j * total + i] = v;
                    }
                }
                let sign = if i % 3 == 2 { -1.0 } else { 1.0 };
                k[i * total + i] = sign * (2.0 * (b + extra) as f64 + 2.0 + rng.next());
            }
            let rhs: Vec<f64> = (0..total).map(|i| (i as f64 * 0.37).sin()).collect();
            let mut memory = vec![0.0; Bordered::len(n, b, 16)];
            let mut sys = Bordered::new(&mut memory, n, 16).unwrap();
            factor_leading(&mut sys, &k, total, n, b);
            // Border: the added items, then the removed ones of K₀.
            let mut border: Vec<(bool, usize)> = Vec::new();
            let push =
                |sys: &mut Bordered<'_>, border: &mut Vec<(bool, usize)>, e: (bool, usize)| {
                    let v: Vec<f64> = (0..n)
                        .map(|i| match e {
                            (true, a) => k[a * total + i],
                            (false, r) => f64::from(u8::from(i == r)),
                        })
                        .collect();
                    let z: Vec<f64> = border
                        .iter()
                        .copied()
                        .chain([e])
                        .map(|o| match (e, o) {
                            ((true, a), (true, c)) => k[a * total + c],
                            _ => 0.0,
                        })
                        .collect();
                    assert!(sys.push(&v, &z));
                    border.push(e);
                };
            for a in n..total {
                push(&mut sys, &mut border, (true, a));
            }
            for r in 0..out {
                push(&mut sys, &mut border, (false, 2 * r + 1));
            }
            sys.remove(0);
            border.remove(0);
            let mut x = rhs[..n].to_vec();
            let mut y: Vec<f64> = border
                .iter()
                .map(|&(added, i)| if added { rhs[i] } else { 0.0 })
                .collect();
            assert!(sys.solve(&mut x, &mut y));
            // The items left, solved densely.
            let kept: Vec<usize> = (0..total)
                .filter(|&i| {
                    if i < n {
                        !border.contains(&(false, i))
                    } else {
                        border.contains(&(true, i))
                    }
                })
                .collect();
            let m = kept.len();
            let want = solve_kept(&k, total, &kept, &rhs);
            for (idx, &i) in kept.iter().enumerate() {
                let got = if i < n {
                    x[i]
                } else {
                    y[border.iter().position(|&e| e == (true, i)).unwrap()]
                };
                assert!(
                    (got - want[idx]).abs() < 1e-10,
                    "n {n}: item {i} {got} vs {}",
                    want[idx]
                );
            }
            for &(added, i) in &border {
                if !added {
                    assert!(x[i].abs() < 1e-12, "removed item {i} moved: {}", x[i]);
                }
            }
            assert_eq!(
                m + border.iter().filter(|e| !e.0).count(),
                n + border.iter().filter(|e| e.0).count()
            );
        }
    }

    /// An active-set KKT matrix whose held rows are nearly dependent (two
    /// constraints on the same variables, kept apart by a ridge of 1e-9):
    /// `K₀` has a condition number near 1e9, and after a variable leaves
    /// and another comes the Schur complement alone is off by 4e-8
    /// (relative); refined, the bordered solve matches a dense solve of the
    /// system left to 1e-9.
    #[test]
    fn refinement_recovers_nearly_singular_systems() {
        // Variables 0..6 (H tridiagonal), constraints 6 and 7 both on
        // variables 1..4; variable 8 comes in through the border.
        let (nv, n) = (6usize, 8usize);
        let total = n + 1;
        let mut k = vec![0.0; total * total];
        let mut set = |i: usize, j: usize, v: f64| {
            k[i * total + j] = v;
            k[j * total + i] = v;
        };
        for i in 0..nv {
            set(i, i, 2.0 + 0.1 * i as f64);
            if i + 1 < nv {
                set(i, i + 1, -0.9);
            }
        }
        for c in [6, 7] {
            for v in 1..5 {
                set(c, v, 1.0);
            }
            set(c, c, -1e-9);
        }
        set(8, 8, 1.5);
        set(8, 4, 0.7);
        set(8, 5, -0.3);
        set(8, 7, 1.0);
        let b = n - 1;
        let mut memory = vec![0.0; Bordered::len(n, b, 4)];
        let mut sys = Bordered::new(&mut memory, n, 4).unwrap();
        factor_leading(&mut sys, &k, total, n, b);
        // Variable 2 leaves (pinned), variable 8 comes in.
        let pin: Vec<f64> = (0..n).map(|i| f64::from(u8::from(i == 2))).collect();
        assert!(sys.push(&pin, &[0.0]));
        let couple: Vec<f64> = (0..n).map(|i| k[8 * total + i]).collect();
        assert!(sys.push(&couple, &[0.0, k[8 * total + 8]]));
        let rhs: Vec<f64> = (0..total).map(|i| 1.0 + (i as f64 * 0.9).sin()).collect();
        let mut x = rhs[..n].to_vec();
        x[2] = 0.0;
        let mut y = vec![0.0, rhs[8]];
        assert!(sys.solve(&mut x, &mut y));
        let kept: Vec<usize> = (0..total).filter(|&i| i != 2).collect();
        let want = solve_kept(&k, total, &kept, &rhs);
        let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (idx, &i) in kept.iter().enumerate() {
            let got = if i < n { x[i] } else { y[1] };
            assert!(
                (got - want[idx]).abs() <= 1e-9 * scale,
                "item {i}: {got} vs {} (scale {scale:.1e})",
                want[idx]
            );
        }
    }
}
