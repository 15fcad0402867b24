//! Banded factorisations in row-major lower band storage: entry `(i, j)`,
//! `i − b ≤ j ≤ i`, of an `n × n` symmetric matrix with half-bandwidth `b`
//! sits at `i·(b+1) + j + b − i`.

use crate::model::{dot, DOT_LANES};
use crate::real::Real;

/// In-place Cholesky factorisation `K = LLᵀ` of a symmetric band matrix in
/// row-major lower band storage (half-bandwidth `b`); `false` on a
/// nonpositive pivot.
///
/// Only each row's envelope is worked on: row `i` of `K` is zero before
/// column `envelope[i]` (the caller knows it from the structure), and so is
/// row `i` of `L` (fill stays inside the envelope), so those entries are
/// left as the zeros they are and the dot products skip them. The
/// interior-point method's Newton matrices fill a quarter to a half of
/// their band on the reference instance (the band is set by the densest
/// stretch of candidates). The dot products skip whole blocks of [`dot`]'s
/// lanes ([`DOT_LANES`]), so every sum adds the same nonzero terms in the
/// same lanes as over the whole band: the factor is the same, bit for bit.
pub(crate) fn cholesky_band<T: Real>(a: &mut [T], n: usize, b: usize, envelope: &[usize]) -> bool {
    let w = b + 1;
    // Column by column: the entries of a column divide by the same pivot and
    // do not depend on each other, so their divisions overlap where a row
    // at a time waits for each one. Every entry is the same expression of
    // the same finished entries in either order, so the factor is too.
    for j in 0..n {
        // L[i][k] at i·w + k + b − i; L[j][k] at j·w + k + b − j.
        let rj = j * w + b - j;
        let j0 = j.saturating_sub(b);
        let first = envelope[j].clamp(j0, j);
        let k0 = lane_aligned(j0, first);
        let s = a[rj + j] - dot(&a[rj + k0..rj + j], &a[rj + k0..rj + j]);
        if s <= T::ZERO || !s.is_finite() {
            return false;
        }
        let pivot = s.sqrt();
        a[rj + j] = pivot;
        let below = j + 1..n.min(j + b + 1);
        for (i, &row_first) in below.clone().zip(&envelope[below]) {
            let i0 = i - b.min(i);
            let first = row_first.clamp(i0, i);
            if first > j {
                // Before row i's envelope: a zero, left as it is.
                continue;
            }
            let ri = i * w + b - i;
            let k0 = lane_aligned(i0.max(j.saturating_sub(b)), first);
            let s = a[ri + j] - dot(&a[ri + k0..ri + j], &a[rj + k0..rj + j]);
            a[ri + j] = s / pivot;
        }
    }
    true
}

/// The latest start at or before `first` whose distance from `start` is a
/// whole number of [`dot`]'s lanes: a dot product from there adds each term
/// in the lane it had from `start`.
#[inline]
fn lane_aligned(start: usize, first: usize) -> usize {
    start + first.saturating_sub(start) / DOT_LANES * DOT_LANES
}

/// Solves `LLᵀ x = r` in place with a factor from [`cholesky_band`] (and
/// the same envelope).
pub(crate) fn band_solve<T: Real>(l: &[T], n: usize, b: usize, envelope: &[usize], r: &mut [T]) {
    let w = b + 1;
    for i in 0..n {
        let j0 = i.saturating_sub(b);
        let k0 = lane_aligned(j0, envelope[i].clamp(j0, i));
        let ri = i * w + b - i;
        let s = r[i] - dot(&l[ri + k0..ri + i], &r[k0..i]);
        r[i] = s / l[i * w + b];
    }
    for i in (0..n).rev() {
        let xi = r[i] / l[i * w + b];
        r[i] = xi;
        let j0 = envelope[i].clamp(i.saturating_sub(b), i);
        let ri = i * w + b - i;
        for (rk, &lik) in r[j0..i].iter_mut().zip(&l[ri + j0..ri + i]) {
            *rk -= lik * xi;
        }
    }
}

/// `out += K x` for a symmetric band matrix `K` in row-major lower band
/// storage (half-bandwidth `b`) whose row `i` is zero before column
/// `envelope[i]`.
///
/// Rows go in pairs: a row's sum is a chain of dependent additions, and
/// two chains side by side overlap. Every entry of `out` takes the same
/// terms in the same order as a row at a time would give it (its own row's
/// sum, then the rows below in turn), so the product is the same bit for
/// bit.
pub(crate) fn band_symv_add<T: Real>(
    a: &[T],
    n: usize,
    b: usize,
    envelope: &[usize],
    x: &[T],
    out: &mut [T],
) {
    let w = b + 1;
    let mut i = 0;
    while i + 1 < n {
        // Row i covers columns [e0, i], row i + 1 columns [e1, i + 1].
        let e0 = envelope[i].clamp(i.saturating_sub(b), i);
        let e1 = envelope[i + 1].clamp((i + 1).saturating_sub(b), i + 1);
        let row0 = &a[i * w + b - i..];
        let row1 = &a[(i + 1) * w + b - i - 1..];
        let (x0, x1) = (x[i], x[i + 1]);
        let mut acc0 = row0[i] * x0;
        let mut acc1 = row1[i + 1] * x1;
        let shared = e0.max(e1).min(i);
        for j in e0..shared {
            let h = row0[j];
            acc0 += h * x[j];
            out[j] += h * x0;
        }
        for j in e1..shared {
            let h = row1[j];
            acc1 += h * x[j];
            out[j] += h * x1;
        }
        for j in shared..i {
            let (h0, h1) = (row0[j], row1[j]);
            acc0 += h0 * x[j];
            acc1 += h1 * x[j];
            out[j] += h0 * x0;
            out[j] += h1 * x1;
        }
        out[i] += acc0;
        if e1 <= i {
            let h = row1[i];
            acc1 += h * x0;
            out[i] += h * x1;
        }
        out[i + 1] += acc1;
        i += 2;
    }
    if i < n {
        let e = envelope[i].clamp(i.saturating_sub(b), i);
        let row = &a[i * w + b - i..];
        let mut acc = row[i] * x[i];
        for j in e..i {
            let h = row[j];
            acc += h * x[j];
            out[j] += h * x[i];
        }
        out[i] += acc;
    }
}

/// In-place `LDLᵀ` factorisation of a symmetric quasi-definite band matrix
/// (row-major lower band storage, half-bandwidth `b`); `D` goes on the
/// diagonal. `false` on a zero or non-finite pivot.
pub(crate) fn ldl_band<T: Real>(a: &mut [T], n: usize, b: usize) -> bool {
    let w = b + 1;
    for i in 0..n {
        let j0 = i.saturating_sub(b);
        let ri = i * w + b - i;
        // While row i is computed it holds `L_ij·D_j`: each entry is then one
        // dot product with row j of L (contiguous, unlike `L_ik·L_jk·D_k`).
        for j in j0..i {
            let k0 = j0.max(j.saturating_sub(b));
            let rj = j * w + b - j;
            let s = a[ri + j] - dot(&a[ri + k0..ri + j], &a[rj + k0..rj + j]);
            a[ri + j] = s;
        }
        let mut d = a[i * w + b];
        for j in j0..i {
            let u = a[ri + j];
            let l = u / a[j * w + b];
            d -= u * l;
            a[ri + j] = l;
        }
        if d == T::ZERO || !d.is_finite() {
            return false;
        }
        a[i * w + b] = d;
    }
    true
}

/// Solves `LDLᵀ x = r` in place with a factor from [`ldl_band`].
pub(crate) fn ldl_solve<T: Real>(l: &[T], n: usize, b: usize, r: &mut [T]) {
    let w = b + 1;
    for i in 0..n {
        let j0 = i.saturating_sub(b);
        let ri = i * w + b - i;
        let s = r[i] - dot(&l[ri + j0..ri + i], &r[j0..i]);
        r[i] = s;
    }
    for i in 0..n {
        r[i] /= l[i * w + b];
    }
    for i in (0..n).rev() {
        let xi = r[i];
        let j0 = i.saturating_sub(b);
        let ri = i * w + b - i;
        for (rk, &lik) in r[j0..i].iter_mut().zip(&l[ri + j0..ri + i]) {
            *rk -= lik * xi;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random symmetric band matrix (dense) and its band storage.
    fn random_band(n: usize, b: usize, seed: u64, definite: bool) -> (Vec<f64>, Vec<f64>) {
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut dense = vec![0.0; n * n];
        for i in 0..n {
            for j in i.saturating_sub(b)..i {
                let v = next();
                dense[i * n + j] = v;
                dense[j * n + i] = v;
            }
            // Diagonally dominant; alternating signs for the quasi-definite case.
            let sign = if definite || i % 3 != 0 { 1.0 } else { -1.0 };
            dense[i * n + i] = sign * (2.0 * b as f64 + 1.0 + next());
        }
        let w = b + 1;
        let mut band = vec![0.0; n * w];
        for i in 0..n {
            for j in i.saturating_sub(b)..=i {
                band[i * w + j + b - i] = dense[i * n + j];
            }
        }
        (dense, band)
    }

    fn residual(dense: &[f64], n: usize, x: &[f64], r: &[f64]) -> f64 {
        (0..n)
            .map(|i| {
                let ax: f64 = (0..n).map(|j| dense[i * n + j] * x[j]).sum();
                (ax - r[i]).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn cholesky_solves_band_systems() {
        for (n, b) in [(1, 0), (5, 1), (20, 4), (33, 32), (40, 7)] {
            let (dense, mut band) = random_band(n, b, n as u64 * 31 + b as u64, true);
            let whole: Vec<usize> = (0..n).map(|i| i.saturating_sub(b)).collect();
            assert!(cholesky_band(&mut band, n, b, &whole));
            let r: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
            let mut x = r.clone();
            band_solve(&band, n, b, &whole, &mut x);
            assert!(residual(&dense, n, &x, &r) < 1e-12, "n {n} b {b}");
        }
    }

    #[test]
    fn ldl_solves_quasi_definite_systems() {
        for (n, b) in [(1, 0), (6, 2), (25, 5), (30, 29)] {
            let (dense, mut band) = random_band(n, b, n as u64 * 7 + b as u64, false);
            assert!(ldl_band(&mut band, n, b));
            let r: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).cos()).collect();
            let mut x = r.clone();
            ldl_solve(&band, n, b, &mut x);
            assert!(residual(&dense, n, &x, &r) < 1e-10, "n {n} b {b}");
        }
    }

    /// The factorisation and solve over the whole band, as they were before
    /// they kept to each row's envelope.
    fn cholesky_whole_band(a: &mut [f64], n: usize, b: usize) -> bool {
        let w = b + 1;
        for i in 0..n {
            let j0 = i.saturating_sub(b);
            for j in j0..=i {
                let k0 = j0.max(j.saturating_sub(b));
                let ri = i * w + b - i;
                let rj = j * w + b - j;
                let s = a[ri + j] - dot(&a[ri + k0..ri + j], &a[rj + k0..rj + j]);
                if j == i {
                    if s <= 0.0 || !s.is_finite() {
                        return false;
                    }
                    a[i * w + b] = s.sqrt();
                } else {
                    a[ri + j] = s / a[j * w + b];
                }
            }
        }
        true
    }

    fn solve_whole_band(l: &[f64], n: usize, b: usize, r: &mut [f64]) {
        let w = b + 1;
        for i in 0..n {
            let j0 = i.saturating_sub(b);
            let ri = i * w + b - i;
            let s = r[i] - dot(&l[ri + j0..ri + i], &r[j0..i]);
            r[i] = s / l[i * w + b];
        }
        for i in (0..n).rev() {
            let xi = r[i] / l[i * w + b];
            r[i] = xi;
            let j0 = i.saturating_sub(b);
            let ri = i * w + b - i;
            for (rk, &lik) in r[j0..i].iter_mut().zip(&l[ri + j0..ri + i]) {
                *rk -= lik * xi;
            }
        }
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// A random definite band matrix (dense and band storage) whose rows
    /// are zero before a drawn envelope (`envelope_seed`), as the
    /// interior-point method's candidates make them; with `rising`, each
    /// row's envelope starts at or after the row above's, as in the
    /// interior-point order.
    fn enveloped_band(
        n: usize,
        b: usize,
        seed: u64,
        envelope_seed: u64,
        rising: bool,
    ) -> (Vec<f64>, Vec<f64>, Vec<usize>) {
        let (mut dense, mut band) = random_band(n, b, seed, true);
        let w = b + 1;
        let mut state = envelope_seed;
        let mut envelope = vec![0; n];
        for i in 0..n {
            state = state
                .wrapping_mul(2862933555777941757)
                .wrapping_add(3037000493);
            let j0 = i.saturating_sub(b);
            let drawn = (j0 + (state >> 33) as usize % (b + 1)).min(i);
            envelope[i] = if rising && i > 0 {
                drawn.max(envelope[i - 1])
            } else {
                drawn
            };
            for j in j0..envelope[i] {
                band[i * w + j + b - i] = 0.0;
                dense[i * n + j] = 0.0;
                dense[j * n + i] = 0.0;
            }
        }
        (dense, band, envelope)
    }

    #[test]
    fn the_envelope_factor_and_solve_are_the_whole_band_ones_bit_for_bit() {
        // Rows whose envelope starts anywhere in the band (ragged, as the
        // interior-point method's candidates make them), at bandwidths
        // around multiples of the dot product's lanes.
        for (n, b) in [(60, 7), (80, 8), (90, 17), (120, 40), (50, 49)] {
            let (dense, mut band, envelope) =
                enveloped_band(n, b, n as u64 * 13 + b as u64, b as u64 + 5, false);
            let mut whole = band.clone();
            assert!(cholesky_whole_band(&mut whole, n, b));
            assert!(cholesky_band(&mut band, n, b, &envelope));
            assert!(same_bits(&band, &whole), "n {n} b {b}: the factors differ");
            let r: Vec<f64> = (0..n).map(|i| (i as f64 * 0.3).sin()).collect();
            let (mut x, mut y) = (r.clone(), r.clone());
            band_solve(&band, n, b, &envelope, &mut x);
            solve_whole_band(&whole, n, b, &mut y);
            assert!(same_bits(&x, &y), "n {n} b {b}: the solutions differ");
            assert!(residual(&dense, n, &x, &r) < 1e-12, "n {n} b {b}");
        }
    }

    /// `out += K x` a row at a time over the whole band, as the
    /// interior-point method's products were computed before they went in
    /// pairs of rows.
    fn symv_add_whole_band(a: &[f64], n: usize, b: usize, x: &[f64], out: &mut [f64]) {
        let w = b + 1;
        for i in 0..n {
            let row = &a[i * w..i * w + w];
            let mut acc = row[b] * x[i];
            for j in i.saturating_sub(b)..i {
                let h = row[j + b - i];
                acc += h * x[j];
                out[j] += h * x[i];
            }
            out[i] += acc;
        }
    }

    #[test]
    fn the_paired_band_product_is_the_row_at_a_time_one_bit_for_bit() {
        // Odd and even sizes (a row left over, or none), envelopes that rise
        // as the interior-point order's do and ragged ones that do not.
        for (n, b) in [(1, 0), (2, 1), (7, 3), (60, 7), (81, 8), (90, 17), (50, 49)] {
            for monotone in [true, false] {
                let (dense, band, envelope) = enveloped_band(
                    n,
                    b,
                    n as u64 * 17 + b as u64,
                    n as u64 * 3 + b as u64,
                    monotone,
                );
                let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7 + 0.2).sin()).collect();
                let start: Vec<f64> = (0..n).map(|i| (i as f64 * 0.4).cos()).collect();
                let (mut paired, mut rows) = (start.clone(), start.clone());
                band_symv_add(&band, n, b, &envelope, &x, &mut paired);
                symv_add_whole_band(&band, n, b, &x, &mut rows);
                assert!(
                    same_bits(&paired, &rows),
                    "n {n} b {b} monotone {monotone}: the products differ"
                );
                for i in 0..n {
                    let kx: f64 = (0..n).map(|j| dense[i * n + j] * x[j]).sum();
                    assert!(
                        (paired[i] - start[i] - kx).abs() < 1e-12,
                        "n {n} b {b} row {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn cholesky_rejects_indefinite() {
        let (_, mut band) = random_band(10, 2, 3, false);
        let whole: Vec<usize> = (0..10usize).map(|i| i.saturating_sub(2)).collect();
        assert!(!cholesky_band(&mut band, 10, 2, &whole));
    }
}
