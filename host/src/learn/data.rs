//! Training data: the sequences of one or more inputs, checked to agree in
//! channels, and projected by a PCA fitted on all of them when asked (AMC
//! motions by default).

use crate::error::{Error, Result};
use crate::io::dictionary::Preprocessing;
use crate::io::input::{read_input_as, InputFormat};
use std::path::{Path, PathBuf};

/// Training sequences as [`load_training`] reads them.
#[derive(Debug, Clone)]
pub struct TrainingData {
    /// The sequences, in the dictionary's frame space.
    pub sequences: Vec<Vec<f64>>,
    /// Their channels.
    pub channels: usize,
    /// The projection fitted (PCA), if any.
    pub preprocessing: Option<Preprocessing>,
    /// The first input's channel names (a CSV header, a motion's
    /// channels), if it has them: the raw channels' when projected.
    pub names: Option<Vec<String>>,
}

/// Loads training sequences: AMC (59 channels, PCA to `pca_dim`, default 2)
/// or CSV (PCA only if asked).
pub fn load_training(
    inputs: &[PathBuf],
    asf: Option<&Path>,
    format: InputFormat,
    pca_dim: Option<usize>,
) -> Result<TrainingData> {
    let mut raw = Vec::new();
    let mut width = None;
    let mut names = None;
    for path in inputs {
        let is_amc = format.of(path) == InputFormat::Amc;
        let f = read_input_as(path, &[], format, asf)?;
        f.complete(path)?;
        if width.is_none() {
            names = f.names.clone();
        }
        let (values, channels) = (f.values, f.channels);
        if let Some(w) = width {
            if w != channels {
                return Err(Error::file(
                    path,
                    format!("{channels} channels, but the first input has {w}"),
                ));
            }
        }
        width = Some(channels);
        raw.push((values, is_amc));
    }
    let channels = width.unwrap_or(0);
    let dims = pca_dim.or(if raw.iter().any(|r| r.1) {
        Some(2)
    } else {
        None
    });
    match dims {
        Some(d) if d > 0 && d <= channels => {
            let all: Vec<f64> = raw.iter().flat_map(|r| r.0.iter().copied()).collect();
            let pre = super::pca::fit(&all, channels, d);
            let sequences = raw.iter().map(|r| pre.project(&r.0, d)).collect();
            Ok(TrainingData {
                sequences,
                channels: d,
                preprocessing: Some(pre),
                names,
            })
        }
        Some(d) => Err(Error::new(format!(
            "--pca-dim {d}: between 1 and the {channels} channels"
        ))),
        None => Ok(TrainingData {
            sequences: raw.into_iter().map(|r| r.0).collect(),
            channels,
            preprocessing: None,
            names,
        }),
    }
}
