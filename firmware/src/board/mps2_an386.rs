//! QEMU's mps2-an386 (Cortex-M4F, 25 MHz): CMSDK APB UART0 at 0x4000_4000,
//! semihosting for the exit code.

use super::{Serial, Uart};
use core::ptr::{read_volatile, write_volatile};

const UART0: usize = 0x4000_4000;
const DATA: usize = 0x0;
const STATE: usize = 0x4;
const CTRL: usize = 0x8;
const BAUDDIV: usize = 0x10;
const TX_FULL: u32 = 1 << 0;
const RX_FULL: u32 = 1 << 1;
const RX_OVERRUN: u32 = 1 << 3;

/// CMSDK UART0.
pub struct Uart0 {
    overruns: u32,
}

fn reg(offset: usize) -> *mut u32 {
    (UART0 + offset) as *mut u32
}

/// Enables UART0 (TX and RX). QEMU drops output with BAUDDIV < 16.
pub fn take_serial() -> Serial<Uart0> {
    // SAFETY: UART0's registers, used by this driver only.
    unsafe {
        write_volatile(reg(BAUDDIV), 16);
        write_volatile(reg(CTRL), 0b11);
    }
    Serial::new(Uart0 { overruns: 0 })
}

impl Uart0 {
    fn state(&mut self) -> u32 {
        // SAFETY: reading UART0's status register has no side effect.
        let s = unsafe { read_volatile(reg(STATE)) };
        if s & RX_OVERRUN != 0 {
            self.overruns += 1;
            // SAFETY: writing 1 clears the overrun flag.
            unsafe { write_volatile(reg(STATE), RX_OVERRUN) };
        }
        s
    }
}

impl Uart for Uart0 {
    fn rx_ready(&mut self) -> bool {
        self.state() & RX_FULL != 0
    }

    fn read_byte(&mut self) -> u8 {
        // SAFETY: reading DATA pops the received byte.
        unsafe { read_volatile(reg(DATA)) as u8 }
    }

    fn tx_ready(&mut self) -> bool {
        self.state() & TX_FULL == 0
    }

    fn write_byte(&mut self, byte: u8) {
        // SAFETY: writing DATA sends one byte.
        unsafe { write_volatile(reg(DATA), u32::from(byte)) };
    }

    fn take_overruns(&mut self) -> u32 {
        core::mem::take(&mut self.overruns)
    }
}

/// Ends the program; under QEMU with semihosting, its exit code.
pub fn exit(code: i32) -> ! {
    semihosting::process::exit(code)
}

/// Prints a line on the semihosting console (QEMU's stdout).
#[macro_export]
macro_rules! report {
    ($($arg:tt)*) => { semihosting::println!($($arg)*) };
}

/// A panic ends QEMU with exit code 101, so a test sees it. Nothing is
/// formatted: `core::fmt` would cost kilobytes of flash for a path that
/// `stprim-core` is written never to take.
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    exit(101)
}
