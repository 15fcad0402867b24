//! Instruction counts per frame on the target, for the README: the
//! reference configuration (D = 8, P = 4, Q = 64, N = 128) on the synthetic
//! reference sequence, through the whole device path (packet decode,
//! encoder, answers), with the application's memory map; and the most stack
//! it used.
//!
//! Run under `qemu-system-arm ... -icount shift=10` (see `cargo xtask
//! bench`): each instruction then advances the virtual clock by 1024 ns,
//! and SysTick, clocked at 25 MHz, counts 25.6 ticks per instruction, the
//! same on every run.
#![no_std]
#![no_main]

use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use stprim_core::wire::{Message, Space, Values, MAX_PACKET};
use stprim_firmware::{board, report, ReferenceDevice, CHANNELS, LENGTH, PRIMITIVES, WINDOW};

static BLOB: &[u8] = include_bytes!("../../data/reference.bin");
static FRAMES: &[u8] = include_bytes!("../../data/reference-frames.bin");
/// Frames before the window is full are not the steady state.
const WARMUP: usize = WINDOW;

static mut DEVICE: ReferenceDevice = ReferenceDevice::new();
/// Painted over the free stack before the run, to find the deepest use.
const PAINT: u32 = 0x5eed_c0de;
const RAM_START: usize = 0x2000_0000;

static WRAPS: AtomicU32 = AtomicU32::new(0);
const RELOAD: u32 = 0x00ff_ffff;

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// SysTick ticks since it started (it counts down and wraps every 2²⁴).
fn ticks() -> u64 {
    loop {
        let w = WRAPS.load(Ordering::Relaxed);
        let v = cortex_m::peripheral::SYST::get_current();
        if WRAPS.load(Ordering::Relaxed) == w {
            return u64::from(w) * u64::from(RELOAD + 1) + u64::from(RELOAD - v);
        }
    }
}

fn instructions(ticks: u64) -> u64 {
    (ticks * 40 + 512) / 1024
}

fn frame(k: usize) -> [f32; CHANNELS] {
    let mut y = [0.0f32; CHANNELS];
    for (c, v) in y.iter_mut().enumerate() {
        let at = 4 * (k * CHANNELS + c);
        *v = f32::from_le_bytes([FRAMES[at], FRAMES[at + 1], FRAMES[at + 2], FRAMES[at + 3]]);
    }
    y
}

struct Stats {
    total: u64,
    max: u64,
    count: u64,
}

impl Stats {
    fn add(&mut self, v: u64) {
        self.total += v;
        self.max = self.max.max(v);
        self.count += 1;
    }
}

#[entry]
fn main() -> ! {
    let mut core = cortex_m::Peripherals::take().unwrap_or_else(|| board::exit(2));
    core.SYST.set_clock_source(SystClkSource::Core);
    core.SYST.set_reload(RELOAD);
    core.SYST.clear_current();
    core.SYST.enable_interrupt();
    core.SYST.enable_counter();

    // flip-link puts the stack at the bottom of RAM, growing down towards
    // RAM_START: paint what is below the current frame.
    let top = cortex_m::register::msp::read() as usize - 256;
    let mut at = RAM_START;
    while at < top {
        // SAFETY: free stack below the live frames, word aligned.
        unsafe { core::ptr::write_volatile(at as *mut u32, PAINT) };
        at += 4;
    }
    // SAFETY: the only reference to DEVICE, taken once.
    let device = unsafe { &mut *core::ptr::addr_of_mut!(DEVICE) };
    if device.start(BLOB).is_err() {
        report!("bench: the reference blob was refused");
        board::exit(1);
    }
    let frames = FRAMES.len() / (4 * CHANNELS);
    let mut whole = Stats {
        total: 0,
        max: 0,
        count: 0,
    };
    let mut sent = 0usize;
    let mut statuses = 0usize;
    for k in 0..frames {
        let y = frame(k);
        let mut packet = [0u8; MAX_PACKET];
        let message = Message::Frame {
            seq: k as u32,
            space: Space::Dictionary,
            values: Values::Floats(&y),
        };
        let Ok(n) = message.encode(&mut packet) else {
            board::exit(1)
        };
        let t0 = ticks();
        device.receive(&packet[..n], &mut |answer| {
            sent += answer.len();
            // A status packet is the longest answer.
            statuses += usize::from(answer.len() > 30);
        });
        let t1 = ticks();
        if k >= WARMUP {
            whole.add(instructions(t1 - t0));
        }
    }
    if device.counters().frames as usize != frames {
        report!(
            "bench: {} of {} frames encoded",
            device.counters().frames,
            frames
        );
        board::exit(1);
    }
    let mut lowest = RAM_START;
    // SAFETY: reading back the painted region.
    while lowest < top && unsafe { core::ptr::read_volatile(lowest as *const u32) } == PAINT {
        lowest += 4;
    }
    report!(
        "bench: D={} P={} Q={} N={}, {} frames after {} warm-up",
        CHANNELS,
        PRIMITIVES,
        LENGTH,
        WINDOW,
        whole.count,
        WARMUP
    );
    report!(
        "bench: device frame (decode + push + answer): mean {} max {} instructions",
        whole.total / whole.count.max(1),
        whole.max
    );
    report!(
        "bench: stack: {} bytes used at most (of {} free below the statics)",
        top + 256 - lowest,
        top + 256 - RAM_START
    );
    report!("bench: {} answer bytes, {} statuses", sent, statuses);
    board::exit(0)
}
