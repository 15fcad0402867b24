//! `stprim-core`: the model, the exact activation solver and the dictionary
//! blob of stprim, for devices and hosts alike.
//!
//! `no_std`, no allocation, no `unsafe`, no panics on any input: every buffer
//! comes from the caller and every input is validated at the boundary, with
//! errors returned as values.
//!
//! - [`model`]: primitives, activations, reconstruction and the other linear
//!   maps of SPEC §1.
//! - [`problem`]: one activation problem of SPEC §2 and its validation.
//! - [`solver`]: the exact activation solver of SPEC §2 with its
//!   certificate, and the projected coordinate descent that polishes it.
//! - [`blob`]: the versioned little-endian binary dictionary format.
//! - [`dictionary`]: a fixed-capacity dictionary (shapes in const generics)
//!   loaded from a blob, with its stored preprocessing.
//! - [`stream`]: the streaming encoder: sliding window, fixed latency,
//!   bounded work per frame.
//! - [`wire`]: the serial protocol (COBS-framed, CRC-checked packets) with
//!   streaming encoder and decoder.
//! - [`device`]: the device application (serial bytes in, events out),
//!   board-independent.
//! - [`real`]: the scalar trait (`f32`, `f64`).
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![forbid(unsafe_code)]
#![deny(missing_docs)]
// The device code path must not contain panicking shortcuts.
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod blob;
pub mod device;
pub mod dictionary;
pub mod model;
pub mod problem;
pub mod real;
pub mod solver;
pub mod stream;
pub mod wire;

pub use real::Real;
