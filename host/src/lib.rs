//! `stprim`, the host side. The folders say what the parts are; a frame
//! goes one way through them, `io` → `infer` → `stprim-core` → output:
//!
//! - [`io`]: the file formats (frames and activations as CSV, CMU ASF/AMC,
//!   BVH, the dictionary's JSON and blob) and the one place an input's
//!   format is told and its frames read.
//! - [`learn`]: training (ours, SPEC §4), its dictionary update, PCA.
//! - [`infer`]: batch encoding with the exact solver, streaming through the
//!   device's streaming encoder, the paper's relaxed (soft) model.
//! - [`baselines`]: the paper's baselines, matching pursuit and sparse coding.
//! - [`link`]: the serial link to a device: replay, listen, captures.
//! - [`report`]: SVG plots and HTML training reports.
//! - [`experiments`]: the paper's experiments on CMU data and the
//!   reproduction report.
//! - [`synth`]: seeded synthetic ground truth.
//! - [`cli`]: the `stprim` command line, one module a command: parse, call
//!   the library, print.

pub mod baselines;
pub mod cli;
pub mod error;
pub mod experiments;
pub mod infer;
pub mod io;
pub mod learn;
pub mod link;
pub mod report;
pub mod synth;

pub use error::{Error, Result};
pub use io::dictionary::Dictionary;
