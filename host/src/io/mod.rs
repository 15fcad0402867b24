//! Reading and writing what stprim works on: frames as CSV ([`csv`]) or
//! NumPy arrays ([`npy`]), CMU
//! motion capture ([`mocap`]), BVH ([`bvh`]), dictionaries as JSON or the
//! device blob ([`dictionary`]), and activations as CSV. Every error names
//! the file and the line (or byte) it is about.

pub mod bvh;
pub mod csv;
pub mod dictionary;
pub mod input;
pub mod lines;
pub mod mocap;
pub mod npy;
