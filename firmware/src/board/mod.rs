//! Board support: one module per board, selected by a cargo feature. A
//! board supplies a [`Uart`] (four register operations), `take_serial`,
//! `exit` and the `report!` macro; the [`embedded_io`] port the device
//! application runs on is built here, once, for every board.

use core::convert::Infallible;

#[cfg(all(feature = "mps2-an386", not(feature = "stm32f405")))]
mod mps2_an386;
#[cfg(all(feature = "mps2-an386", not(feature = "stm32f405")))]
pub use mps2_an386::*;

#[cfg(feature = "stm32f405")]
mod stm32f405;
#[cfg(feature = "stm32f405")]
pub use stm32f405::*;

/// What a board's UART offers: byte-wise, polled.
pub trait Uart {
    /// A received byte is waiting (and counts an overrun the hardware
    /// flagged).
    fn rx_ready(&mut self) -> bool;
    /// Pops the received byte.
    fn read_byte(&mut self) -> u8;
    /// The transmitter takes another byte.
    fn tx_ready(&mut self) -> bool;
    /// Sends one byte.
    fn write_byte(&mut self, byte: u8);
    /// Overruns counted since the last call.
    fn take_overruns(&mut self) -> u32;
}

/// A board's UART as an [`embedded_io`] port.
pub struct Serial<U: Uart>(U);

impl<U: Uart> Serial<U> {
    /// Wraps an initialised UART.
    pub fn new(uart: U) -> Self {
        Serial(uart)
    }

    /// Bytes lost to receiver overruns since the last call.
    pub fn take_overruns(&mut self) -> u32 {
        self.0.take_overruns()
    }
}

impl<U: Uart> embedded_io::ErrorType for Serial<U> {
    type Error = Infallible;
}

impl<U: Uart> embedded_io::Read for Serial<U> {
    /// Blocks for the first byte, then takes what else has arrived.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
        if buf.is_empty() {
            return Ok(0);
        }
        while !self.0.rx_ready() {}
        let mut n = 0;
        while n < buf.len() && self.0.rx_ready() {
            buf[n] = self.0.read_byte();
            n += 1;
        }
        Ok(n)
    }
}

impl<U: Uart> embedded_io::Write for Serial<U> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        for &b in buf {
            while !self.0.tx_ready() {}
            self.0.write_byte(b);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}
