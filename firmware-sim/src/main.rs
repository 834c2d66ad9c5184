//! sfp firmware for a Cortex-M4F: serves a Shifted Flow Policy over UART0.
//!
//! Boot: start the SysTick instruction counter, find and check the blob in the model
//! partition (magic, version, length, CRC-32, shapes; see `memory.x` for where it lives), lay
//! the policy out in a static arena, then answer requests forever. All protocol logic is the
//! shared, host-tested `sfp_link::Server`; this crate only supplies the UART, the counters and
//! the memory. A blob that does not load is not fatal: every request is answered with
//! `Error{NoModel}` naming why, so a host can tell what to reflash.
#![no_std]
#![no_main]

mod clock;
mod fatal;
mod log;
mod partition;
mod platform;
mod stack;
mod uart;

use core::ptr::addr_of_mut;
use core::sync::atomic::{AtomicBool, Ordering};

use cortex_m_rt::entry;
// The RTT transport defmt logs through (linked for its side effect).
#[cfg(feature = "defmt")]
use defmt_rtt as _;
use sfp_link::{Handler, Server};

/// Working memory for the policy, in f32 words: 64 KiB, the largest blob this firmware runs.
/// The default policy (`down_dims [32, 64, 128]`, W 16) needs about 8 K words; a blob that needs
/// more than this is refused with `Error{NoModel, ArenaTooSmall}`.
pub const ARENA_WORDS: usize = 16 * 1024;

static mut ARENA: [f32; ARENA_WORDS] = [0.0; ARENA_WORDS];

/// The arena, handed out once.
fn arena() -> &'static mut [f32] {
    static TAKEN: AtomicBool = AtomicBool::new(false);
    if TAKEN.swap(true, Ordering::AcqRel) {
        fatal::fatal("arena taken twice");
    }
    // SAFETY: the guard above makes this the only reference ever created to ARENA, and no
    // interrupt handler touches it.
    unsafe { &mut *addr_of_mut!(ARENA) }
}

#[entry]
fn main() -> ! {
    let Some(core) = cortex_m::Peripherals::take() else { fatal::fatal("core peripherals taken twice") };
    clock::start(core.SYST);
    let mut uart = uart::Uart0::take();

    let loaded = sfp_link::load(partition::bytes(), ARENA_WORDS);
    match &loaded {
        Ok(l) => log::info_loaded(l.info.blob_bytes, l.info.arena_words),
        Err(fault) => log::info_no_model(*fault as u32),
    }
    let handler = Handler::new(loaded.as_ref().map_err(|f| *f), arena(), platform::Mcu);
    let mut server = Server::new(handler);
    stack::end_of_boot();
    loop {
        let byte = uart.read_byte();
        server.on_byte(byte, |b| uart.write_byte(b));
    }
}
