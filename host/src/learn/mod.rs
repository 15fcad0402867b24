//! Learning a dictionary: training by alternating minimization of the
//! paper's objective ([`train`]), its dictionary update ([`wstep`]), and
//! the training data ([`data`]) and the PCA it can be projected with first
//! ([`pca`]); where training starts: the primitives' lengths ([`lengths`])
//! and segments of the data that recur ([`segments`]).

pub mod data;
pub mod lengths;
pub mod pca;
pub mod segments;
mod state;
pub mod train;
pub mod wstep;
