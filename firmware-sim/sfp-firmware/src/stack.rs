//! Stack high-water marks.
//!
//! cortex-m-rt's `paint-stack` feature fills the whole stack region (`_stack_end` up to
//! `_stack_start`) with `0xCCCC_CCCC` before `main`; the deepest word no longer holding the
//! paint marks the most stack ever used. After boot, [`end_of_boot`] records that peak (blob
//! check and model build) and repaints everything below the current frame, so later scans
//! show the depth reached while serving requests on its own. The stack sits at the top of the
//! 128 KiB RAM, right above the statics, so these are the numbers a real part must reserve.

use core::ptr::{addr_of, read_volatile, write_volatile};
use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m_rt::STACK_PAINT_VALUE;
use sfp_link::StackUse;

extern "C" {
    static _stack_end: u32;
    static _stack_start: u32;
}

/// Bytes left unpainted below the repainting function's own stack pointer.
const MARGIN: usize = 256;

static BOOT_PEAK: AtomicU32 = AtomicU32::new(0);

fn region() -> (usize, usize) {
    (addr_of!(_stack_end) as usize, addr_of!(_stack_start) as usize)
}

/// Bytes used at the deepest point since the stack was last painted.
fn scan() -> u32 {
    let (end, start) = region();
    let mut at = end;
    // SAFETY: [end, start) is the stack region the linker script reserves in RAM, word
    // aligned (cortex-m-rt asserts it); reading it never faults, and a concurrent write by an
    // exception handler at worst makes this one reading a word less deep.
    while at < start && unsafe { read_volatile(at as *const u32) } == STACK_PAINT_VALUE {
        at += 4;
    }
    (start - at) as u32
}

/// Records the boot peak and repaints the unused stack (call once, at the end of boot).
pub fn end_of_boot() {
    BOOT_PEAK.store(scan(), Ordering::Relaxed);
    cortex_m::interrupt::free(|_| {
        let (end, _) = region();
        let limit = (cortex_m::register::msp::read() as usize).saturating_sub(MARGIN) & !3;
        let mut at = end;
        while at < limit {
            // SAFETY: [end, limit) lies below the current stack pointer by at least MARGIN,
            // so it holds no live frame, and interrupts are off, so no exception frame can be
            // pushed there while it is painted.
            unsafe { write_volatile(at as *mut u32, STACK_PAINT_VALUE) };
            at += 4;
        }
    });
}

/// Stack use so far.
pub fn usage() -> StackUse {
    let (end, start) = region();
    let serving = scan();
    StackUse { peak: serving.max(BOOT_PEAK.load(Ordering::Relaxed)), serving, capacity: (start - end) as u32 }
}
