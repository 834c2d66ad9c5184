//! The policy's working memory: the RAM the board's `memory.x` sets aside for it.
//!
//! Every board's `memory.x` splits its RAM in two regions: `RAM` (the statics and the stack,
//! what cortex-m-rt places) and `ARENA`, which nothing is linked into and whose bounds the
//! linker exports as `_sfp_arena_start` / `_sfp_arena_end`. The `ARENA` region is the
//! device's working memory, so the firmware runs any blob whose arena fits the board's RAM
//! (not only the policies it was built for), and the host reads the same two symbols from the
//! ELF (`sfp-harness`'s `elf.rs`) to tell a user, before anything runs, whether a blob fits.
//! It is handed out once, whole, to the link's handler: the policy takes the first
//! `arena_words` the blob needs and the camera frame buffer everything after them
//! (`sfp_link::Handler::new`; `Ready` reports its size), so frames cost no fixed RAM.

use core::ptr::{addr_of, addr_of_mut};
use core::sync::atomic::{AtomicBool, Ordering};

extern "C" {
    static mut _sfp_arena_start: u64;
    static _sfp_arena_end: u64;
}

static TAKEN: AtomicBool = AtomicBool::new(false);

/// The region's start and length in bytes.
fn region() -> (*mut u8, usize) {
    // Only the symbols' addresses are taken, never their values.
    let start = addr_of_mut!(_sfp_arena_start) as *mut u8;
    let end = addr_of!(_sfp_arena_end) as usize;
    (start, end.saturating_sub(start as usize))
}

/// The whole region, zeroed, as 8-byte words, the first time; `None` ever after.
pub fn take_u64() -> Option<&'static mut [u64]> {
    if TAKEN.swap(true, Ordering::AcqRel) {
        return None;
    }
    let (start, bytes) = region();
    // SAFETY: memory.x defines ARENA as a RAM region of exactly these bounds, 8-byte aligned
    // (checked by its ASSERT), that no section is linked into, so no other code or static
    // uses it; the flag above makes this the only reference ever created to it. Zeroing it
    // first makes every word a valid u64 (and f32) before a reference to it exists.
    unsafe {
        core::ptr::write_bytes(start, 0, bytes);
        Some(core::slice::from_raw_parts_mut(start as *mut u64, bytes / 8))
    }
}

/// The whole region, zeroed, as f32 words (the policy's arena), the first time; `None` ever
/// after.
pub fn take() -> Option<&'static mut [f32]> {
    let words = take_u64()?;
    let len = words.len() * 2;
    // SAFETY: the same memory, exclusively borrowed for 'static; f32 has half u64's size and
    // alignment, and all-zero bits are 0.0.
    Some(unsafe { core::slice::from_raw_parts_mut(words.as_mut_ptr() as *mut f32, len) })
}
