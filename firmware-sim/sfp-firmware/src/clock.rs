//! Instruction counting with SysTick.
//!
//! Under QEMU `-icount shift=0` each guest instruction advances virtual time by exactly 1 ns,
//! and SysTick on a board's core clock ticks every `1e9 / f` ns (mps2-an386: 25 MHz, 40 ns;
//! netduinoplus2: 168 MHz, 125/21 ns), so `ticks × rate` is the number of executed
//! instructions: deterministic, run after run. On real silicon SysTick counts core cycles
//! instead (a board passes [`TickRate::per_tick`]`(1)`).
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
/// `instructions` per `ticks` ticks, set once by [`start`].
static INSTRUCTIONS: AtomicU32 = AtomicU32::new(1);
static TICKS: AtomicU32 = AtomicU32::new(1);

/// How many instructions (or cycles) SysTick ticks stand for: `instructions` every `ticks`
/// ticks, a fraction because a core clock need not divide 1 GHz.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickRate {
    instructions: u32,
    ticks: u32,
}

impl TickRate {
    /// `n` instructions per tick.
    pub const fn per_tick(n: u32) -> Self {
        Self { instructions: n, ticks: 1 }
    }

    /// `instructions` every `ticks` ticks (`ticks` ≥ 1; 0 is taken as 1).
    pub const fn ratio(instructions: u32, ticks: u32) -> Self {
        Self { instructions, ticks: if ticks == 0 { 1 } else { ticks } }
    }
}

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Starts the free-running counter at `rate`.
pub fn start(mut syst: SYST, rate: TickRate) {
    INSTRUCTIONS.store(rate.instructions, Ordering::Relaxed);
    TICKS.store(rate.ticks, Ordering::Relaxed);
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
    let (per, ticks_per) = (INSTRUCTIONS.load(Ordering::Relaxed) as u64, TICKS.load(Ordering::Relaxed) as u64);
    // `ticks · per` overflows after 2^64 / per ticks: centuries at any clock and rate.
    ticks() * per / ticks_per.max(1)
}
