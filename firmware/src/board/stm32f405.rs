//! STM32F405 (e.g. a Netduino Plus 2 or a Feather STM32F405): USART1 on
//! PA9 (TX) / PA10 (RX), 115 200 baud from the 16 MHz HSI clock after
//! reset. No semihosting on a board in the field: `exit` halts.

use super::{Serial, Uart};
use core::ptr::{read_volatile, write_volatile};
use panic_halt as _;

const RCC: usize = 0x4002_3800;
const RCC_AHB1ENR: usize = RCC + 0x30;
const RCC_APB2ENR: usize = RCC + 0x44;
const GPIOA: usize = 0x4002_0000;
const GPIOA_MODER: usize = GPIOA;
const GPIOA_AFRH: usize = GPIOA + 0x24;
const USART1: usize = 0x4001_1000;
const SR: usize = USART1;
const DR: usize = USART1 + 0x04;
const BRR: usize = USART1 + 0x08;
const CR1: usize = USART1 + 0x0c;
const SR_RXNE: u32 = 1 << 5;
const SR_TXE: u32 = 1 << 7;
const SR_ORE: u32 = 1 << 3;

/// USART1.
pub struct Usart1 {
    overruns: u32,
}

fn modify(addr: usize, clear: u32, set: u32) {
    // SAFETY: read-modify-write of a peripheral register this driver owns.
    unsafe {
        let v = read_volatile(addr as *const u32);
        write_volatile(addr as *mut u32, (v & !clear) | set);
    }
}

/// Clocks GPIOA and USART1, routes PA9/PA10 to AF7, enables TX and RX.
pub fn take_serial() -> Serial<Usart1> {
    modify(RCC_AHB1ENR, 0, 1 << 0);
    modify(RCC_APB2ENR, 0, 1 << 4);
    modify(GPIOA_MODER, 0b1111 << 18, 0b1010 << 18);
    modify(GPIOA_AFRH, 0xff << 4, 0x77 << 4);
    // 16 MHz / 115 200 = 138.9: mantissa 8, fraction 11.
    // SAFETY: USART1's baud and control registers.
    unsafe {
        write_volatile(BRR as *mut u32, (8 << 4) | 11);
        write_volatile(CR1 as *mut u32, (1 << 13) | (1 << 3) | (1 << 2));
    }
    Serial::new(Usart1 { overruns: 0 })
}

impl Usart1 {
    fn status(&mut self) -> u32 {
        // SAFETY: reading the status register.
        let s = unsafe { read_volatile(SR as *const u32) };
        if s & SR_ORE != 0 {
            // Reading DR after SR clears the overrun.
            self.overruns += 1;
        }
        s
    }
}

impl Uart for Usart1 {
    fn rx_ready(&mut self) -> bool {
        self.status() & SR_RXNE != 0
    }

    fn read_byte(&mut self) -> u8 {
        // SAFETY: reading DR pops the received byte.
        unsafe { read_volatile(DR as *const u32) as u8 }
    }

    fn tx_ready(&mut self) -> bool {
        self.status() & SR_TXE != 0
    }

    fn write_byte(&mut self, byte: u8) {
        // SAFETY: writing DR sends one byte.
        unsafe { write_volatile(DR as *mut u32, u32::from(byte)) };
    }

    fn take_overruns(&mut self) -> u32 {
        core::mem::take(&mut self.overruns)
    }
}

/// Stops: a board in the field has no host to return to.
pub fn exit(_code: i32) -> ! {
    loop {
        cortex_m::asm::wfi();
    }
}

/// No console on this board.
#[macro_export]
macro_rules! report {
    ($($arg:tt)*) => {{}};
}
