//! Instruction counting with SysTick.
//!
//! Under QEMU `-icount shift=0` each guest instruction advances virtual time by exactly 1 ns,
//! and SysTick on the core clock of mps2-an386 (25 MHz) ticks every 40 ns, so
//! `ticks × 40` is the number of executed instructions: deterministic, run after run. On a
//! board SysTick counts core cycles instead (set [`INSTRUCTIONS_PER_TICK`] to 1 there).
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
/// Instructions per SysTick tick: 1 ns per instruction under `-icount shift=0`, 40 ns per
/// tick of mps2-an386's 25 MHz core clock.
pub const INSTRUCTIONS_PER_TICK: u64 = 40;

static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Starts the free-running counter.
pub fn start(mut syst: SYST) {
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

/// Instructions executed since [`start`] (at [`INSTRUCTIONS_PER_TICK`] resolution).
pub fn instructions() -> u64 {
    ticks() * INSTRUCTIONS_PER_TICK
}
