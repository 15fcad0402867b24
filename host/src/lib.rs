//! `stprim`, the host side: dictionary formats; CSV, AMC and BVH input;
//! batch encoding with the exact solver of `stprim-core` and streaming
//! through its streaming encoder; PCA and training (ours and the paper's
//! baselines, [`baselines`], [`mp`], [`sc`]); the serial tools that talk to
//! a device ([`serial`]); synthetic ground truth; and the `stprim` command
//! line with the paper's experiments.

pub mod baselines;
pub mod bvh;
pub mod cli;
pub mod csv;
pub mod dictionary;
pub mod encode;
pub mod error;
pub mod mocap;
pub mod mp;
pub mod pca;
pub mod report;
pub mod sc;
pub mod serial;
pub mod soft;
pub mod stream;
pub mod synth;
pub mod train;
pub mod wstep;

pub use dictionary::Dictionary;
pub use error::{Error, Result};
