//! Board support: one module per board, selected by a cargo feature, each
//! with the same surface: `Serial` (an [`embedded_io`] port with an overrun
//! count), `Serial::take`, and `exit`.

#[cfg(all(feature = "mps2-an386", not(feature = "stm32f405")))]
mod mps2_an386;
#[cfg(all(feature = "mps2-an386", not(feature = "stm32f405")))]
pub use mps2_an386::*;

#[cfg(feature = "stm32f405")]
mod stm32f405;
#[cfg(feature = "stm32f405")]
pub use stm32f405::*;
