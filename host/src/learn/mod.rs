//! Learning a dictionary: training by alternating minimization of the
//! paper's objective ([`train`]), its dictionary update ([`wstep`]), and
//! the training data ([`data`]) and the PCA it can be projected with first
//! ([`pca`]).

pub mod data;
pub mod lengths;
pub mod pca;
mod state;
pub mod train;
pub mod wstep;
