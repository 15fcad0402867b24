//! Activations from a fixed dictionary: the exact batch solve of a whole
//! sequence and its occurrences ([`encode`]), a recording streamed through
//! the device's streaming encoder ([`stream`]) or live as frames arrive
//! ([`live`]), and the paper's relaxed
//! activation model ([`soft`]).

pub mod encode;
pub mod live;
pub mod soft;
pub mod stream;
