//! Principal component analysis of frames: mean and the leading
//! eigenvectors of the covariance, fitted in `f64` on training data only and
//! applied unchanged to test data (stored in a dictionary's preprocessing).

use crate::io::dictionary::Preprocessing;
use nalgebra::{DMatrix, SymmetricEigen};

/// Fits a `dims`-dimensional PCA to `frames` (`L · M` values).
///
/// Each basis vector's sign is fixed so that its largest-magnitude entry
/// is positive, so the result does not depend on the eigen-solver.
pub fn fit(frames: &[f64], channels: usize, dims: usize) -> Preprocessing {
    let l = frames.len() / channels;
    let mut mean = vec![0.0; channels];
    for f in frames.chunks_exact(channels) {
        for (m, &v) in mean.iter_mut().zip(f) {
            *m += v / l as f64;
        }
    }
    let mut cov = DMatrix::<f64>::zeros(channels, channels);
    for f in frames.chunks_exact(channels) {
        for i in 0..channels {
            let a = f[i] - mean[i];
            for j in 0..=i {
                cov[(i, j)] += a * (f[j] - mean[j]) / l.max(1) as f64;
            }
        }
    }
    for i in 0..channels {
        for j in 0..i {
            cov[(j, i)] = cov[(i, j)];
        }
    }
    let eig = SymmetricEigen::new(cov);
    let mut order: Vec<usize> = (0..channels).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let dims = dims.min(channels);
    let mut basis = vec![0.0; channels * dims];
    for (d, &k) in order.iter().take(dims).enumerate() {
        let v = eig.eigenvectors.column(k);
        let big = (0..channels)
            .max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs()))
            .unwrap_or(0);
        let sign = if v[big] < 0.0 { -1.0 } else { 1.0 };
        for m in 0..channels {
            basis[m * dims + d] = sign * v[m];
        }
    }
    Preprocessing {
        mean,
        basis,
        raw_channel_names: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// A seeded uniform in [-1, 1).
    fn noise(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    #[test]
    fn the_basis_is_the_leading_right_singular_vectors_of_the_centred_data() {
        let (l, m, dims) = (240, 6, 3);
        let mut state = 7u64;
        // Correlated channels: three latent signals mixed, plus noise.
        let mix: Vec<f64> = (0..3 * m).map(|_| noise(&mut state)).collect();
        let mut frames = Vec::with_capacity(l * m);
        for t in 0..l {
            let z = [
                (t as f64 * 0.11).sin() * 3.0,
                (t as f64 * 0.037).cos() * 2.0,
                noise(&mut state),
            ];
            for c in 0..m {
                let v: f64 = (0..3).map(|k| z[k] * mix[k * m + c]).sum();
                frames.push(v + 5.0 * c as f64 + 0.01 * noise(&mut state));
            }
        }
        let pre = fit(&frames, m, dims);
        // The reference: an SVD of the centred data matrix (not the
        // covariance's eigendecomposition that `fit` uses).
        let means: Vec<f64> = (0..m)
            .map(|c| (0..l).map(|t| frames[t * m + c]).sum::<f64>() / l as f64)
            .collect();
        for (a, b) in pre.mean.iter().zip(&means) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        let centred = DMatrix::from_fn(l, m, |t, c| frames[t * m + c] - means[c]);
        let svd = centred.svd(false, true);
        let v_t = svd.v_t.unwrap();
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        for (d, &k) in order.iter().take(dims).enumerate() {
            let dot: f64 = (0..m).map(|c| pre.basis[c * dims + d] * v_t[(k, c)]).sum();
            assert!(
                (dot.abs() - 1.0).abs() < 1e-9,
                "component {d}: |cos| = {}",
                dot.abs()
            );
        }
        // The projection's variance per component is σ² / L.
        let y = pre.project(&frames, dims);
        for (d, &k) in order.iter().take(dims).enumerate() {
            let var = (0..l).map(|t| y[t * dims + d].powi(2)).sum::<f64>() / l as f64;
            let expected = svd.singular_values[k].powi(2) / l as f64;
            assert!(
                (var - expected).abs() <= 1e-9 * expected,
                "{var} vs {expected}"
            );
        }
    }
}
