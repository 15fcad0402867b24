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
