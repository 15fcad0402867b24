//! The device: serves the stprim serial protocol on the board's UART with
//! the built-in dictionary (replaceable over the protocol).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
#[cfg(feature = "defmt")]
use defmt_semihosting as _;
use stprim_firmware::{board, ReferenceDevice, BUILTIN};

// All-zero initializer: the device lives in .bss and costs no flash.
static mut DEVICE: ReferenceDevice = ReferenceDevice::new();

#[entry]
fn main() -> ! {
    // SAFETY: the only reference to DEVICE, taken once before the loop.
    let device = unsafe { &mut *core::ptr::addr_of_mut!(DEVICE) };
    let mut serial = board::take_serial();
    // A refused built-in blob leaves the device answering every frame
    // with NO_DICTIONARY until one is uploaded.
    let started = device.start(BUILTIN);
    #[cfg(feature = "defmt")]
    defmt::info!("stprim: {}, device {}", started, device.info());
    let _ = started;
    loop {
        let Ok(()) = device.serve_once(&mut serial);
        let overruns = serial.take_overruns();
        if overruns > 0 {
            #[cfg(feature = "defmt")]
            defmt::warn!("UART overrun: {} bytes lost", overruns);
            device.note_dropped(overruns);
        }
    }
}
