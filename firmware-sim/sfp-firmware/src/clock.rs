//! Instruction counting with SysTick.
//!
//! Under QEMU `-icount shift=0` each guest instruction advances virtual time by exactly 1 ns,
//! and SysTick on a board's core clock ticks every `1e9 / f` ns (mps2-an386: 25 MHz, 40 ns),
//! so `ticks × instructions_per_tick` is the number of executed instructions: deterministic,
//! run after run. On real silicon SysTick counts core cycles instead (a board passes 1).
//!
//! The counter is 24 bits wide (671 M instructions at 40 per tick); a warm-up of a larger
//! policy lasts longer, so the SysTick exception counts wraps and [`instructions`] combines
//! both into a 64-bit count.

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::{SCB, SYST};
use cortex_m_rt::exception;

/// Largest SysTick reload value (24-bit counter).
const RELOAD: u32 = 0x00ff_ffff;
static WRAPS: AtomicU32 = AtomicU32::new(0);
/// Instructions (or cycles) per tick, set once by [`start`].
static PER_TICK: AtomicU32 = AtomicU32::new(1);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Starts the free-running counter; each tick stands for `instructions_per_tick`.
pub fn start(mut syst: SYST, instructions_per_tick: u32) {
    PER_TICK.store(instructions_per_tick, Ordering::Relaxed);
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
}

/// Ticks since [`start`], as a 64-bit count.
fn ticks() -> u64 {
    let mut best = 0;
    // A wrap between reading the wrap count and the counter would be counted 2^24 ticks
    // short; retry while a wrap is pending or was just handled. Bounded, so it cannot hang.
    for _ in 0..4 {
        let before = WRAPS.load(Ordering::Acquire);
        let current = SYST::get_current() & RELOAD;
        let pending = SCB::is_pendst_pending();
        let after = WRAPS.load(Ordering::Acquire);
        best = before as u64 * (RELOAD as u64 + 1) + (RELOAD - current) as u64;
        if before == after && !pending {
            break;
        }
    }
    best
}

/// Instructions executed since [`start`] (at one tick's resolution).
pub fn instructions() -> u64 {
    ticks() * PER_TICK.load(Ordering::Relaxed) as u64
}
