//! The kernel check on this board: `sfp_firmware::kernel_check` (the backend's integer kernels
//! against the scalar reference on pseudo-random shapes), reported through semihosting with
//! exit status 0 on success. `firmware-sim/ci.sh` runs it in QEMU.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use sfp_core::backend::self_check::MEMORY_BYTES;

/// The check's working memory (in `.bss`).
static mut MEMORY: [u64; MEMORY_BYTES / 8] = [0; MEMORY_BYTES / 8];

#[entry]
fn main() -> ! {
    // SAFETY: the one reference ever made to MEMORY, taken once at entry; no interrupt
    // handler touches it.
    let memory = unsafe { &mut *core::ptr::addr_of_mut!(MEMORY) };
    sfp_firmware::kernel_check::run(memory)
}
