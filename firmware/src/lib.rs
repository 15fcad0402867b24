//! stprim firmware: the board glue around [`stprim_core::device`].
//!
//! Everything a device does (decode packets, encode frames, send events)
//! is in `stprim-core`, generic over [`embedded_io`] ports and tested on the
//! host. This crate adds only what a board needs: a serial port, the
//! memory map (`memory/<board>.x`, which the linker enforces), the built-in
//! dictionary and a way to stop. Porting to another board is a new module
//! in [`board`] and a memory map; nothing else changes.
#![no_std]

pub mod board;

// Links cortex-m (its critical-section implementation) into every binary.
use cortex_m as _;

use stprim_core::device::Device;

/// Channels `D` of the reference configuration.
pub const CHANNELS: usize = 8;
/// Primitives `P`.
pub const PRIMITIVES: usize = 4;
/// Longest primitive `Q`.
pub const LENGTH: usize = 64;
/// Window `N` (latency `N − Q`).
pub const WINDOW: usize = 128;
/// Raw channels `M`: none. Frames arrive in the dictionary's PCA channels
/// (the host projects them): a raw CMU frame is 59 values, 236 bytes, more
/// than a 115 200 baud line carries 120 times a second, and its projection
/// would cost RAM the budget does not have.
pub const RAW: usize = 0;

/// The device of the reference configuration.
pub type ReferenceDevice = Device<'static, CHANNELS, PRIMITIVES, LENGTH, WINDOW, RAW>;

/// The built-in dictionary: a blob written by
/// `stprim export --no-preprocessing` from `data/cmu35.json` (see
/// `data/README.md`).
pub static BUILTIN: &[u8] = include_bytes!("../data/cmu35.bin");
