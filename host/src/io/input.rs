//! Where an input's frames come from: its format told from the extension
//! (or given), AMC, BVH and CSV read into one [`Frames`], raw frames
//! projected into a dictionary's space (training data, with its PCA, is
//! [`crate::learn::data`]'s).

use crate::error::{Error, Result};
use crate::io::csv::{read_frames, Frames};
use crate::io::dictionary::Dictionary;
use std::path::{Path, PathBuf};

/// How an input file is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputFormat {
    /// By the extension: `.amc`, `.bvh`, `.npy`, anything else CSV.
    Auto,
    /// CMU ASF/AMC motion (the ASF from `--asf`, else `NN.asf` beside it).
    Amc,
    /// BVH motion.
    Bvh,
    /// CSV, one frame a row.
    Csv,
    /// NumPy `.npy`, a frames × channels array.
    Npy,
}

impl InputFormat {
    /// The format `path` is read as (`Auto` decided by its extension).
    pub fn of(self, path: &Path) -> InputFormat {
        let ext = |e: &str| path.extension().is_some_and(|x| x.eq_ignore_ascii_case(e));
        match self {
            InputFormat::Auto if ext("amc") => InputFormat::Amc,
            InputFormat::Auto if ext("bvh") => InputFormat::Bvh,
            InputFormat::Auto if ext("npy") => InputFormat::Npy,
            InputFormat::Auto => InputFormat::Csv,
            f => f,
        }
    }
}

/// The skeleton of an AMC file: `asf` if given, else `NN.asf` beside
/// `NN_xx.amc`.
pub fn asf_for(path: &Path, asf: Option<&Path>) -> PathBuf {
    match asf {
        Some(a) => a.to_path_buf(),
        None => {
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default();
            let subject = name.split('_').next().unwrap_or("");
            path.with_file_name(format!("{subject}.asf"))
        }
    }
}

/// Reads an input of frames: an AMC motion (59 channels, its ASF beside it
/// as NN.asf), BVH, a `.npy` array or CSV, accepting the given channel
/// counts.
pub fn read_input(path: &Path, accepted: &[usize]) -> Result<Frames> {
    read_input_as(path, accepted, InputFormat::Auto, None)
}

/// [`read_input`] with the format and the ASF given.
pub fn read_input_as(
    path: &Path,
    accepted: &[usize],
    format: InputFormat,
    asf: Option<&Path>,
) -> Result<Frames> {
    let motion = match format.of(path) {
        InputFormat::Amc => {
            let sk = crate::io::mocap::read_asf(&asf_for(path, asf))?;
            crate::io::mocap::read_amc(path, &sk)?.without_root_translation()
        }
        InputFormat::Bvh => crate::io::bvh::read_bvh(path)?,
        InputFormat::Npy => return crate::io::npy::read_npy_frames(path, accepted),
        _ => return read_frames(path, accepted),
    };
    if !accepted.is_empty() && !accepted.contains(&motion.channels.len()) {
        return Err(Error::file(
            path,
            format!(
                "{} channels, but the dictionary takes {accepted:?}",
                motion.channels.len()
            ),
        ));
    }
    Ok(Frames {
        channels: motion.channels.len(),
        values: motion.values,
        names: Some(motion.channels),
        gaps: Vec::new(),
    })
}

/// Frames in the dictionary's space: raw frames (as many channels as the
/// stored projection takes) are projected, others are taken as they are.
pub fn in_dictionary_space(dict: &Dictionary, frames: &Frames) -> Vec<f64> {
    match &dict.preprocessing {
        Some(pre) if frames.channels == pre.raw_channels() && frames.channels != dict.channels => {
            pre.project(&frames.values, dict.channels)
        }
        _ => frames.values.clone(),
    }
}

/// Every input is a CMU AMC motion (reports then count in seconds at
/// 120 Hz).
pub fn is_mocap(inputs: &[PathBuf]) -> bool {
    inputs
        .iter()
        .all(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("amc")))
}
