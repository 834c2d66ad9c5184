//! `sfp-firmware`: the board-agnostic firmware of sfp, a `no_std` library every board binary
//! (`firmware-sim/boards/*`) runs.
//!
//! A board supplies only what differs between parts: its memory map (`memory.x`), a serial
//! link implementing `embedded_io::{Read, Write}`, the rate of its SysTick clock, and a
//! `ARENA` region in its `memory.x` ([`arena`]). [`run`] does the rest: starts the instruction counter, finds and checks
//! the blob in the model partition (magic, version, length, CRC-32, shapes), lays the policy
//! out in the arena, and answers requests forever with the shared, host-tested
//! `sfp_link::Server`. A blob that does not load is not fatal: every request is answered with
//! `Error{NoModel}` naming why, so a host can tell what to reflash.
//!
//! Also here, shared by every Cortex-M board: the SysTick instruction counter ([`clock`]),
//! stack high-water marks ([`stack`]), the panic and fault handlers ([`fatal`]), and the
//! camera interface a board with a camera port implements ([`camera`]).
#![no_std]

pub mod arena;
pub mod board;
pub mod camera;
pub mod clock;
pub mod fatal;
pub mod kernel_check;
mod log;
mod partition;
mod platform;
#[cfg(all(feature = "semihosting", feature = "camera"))]
mod semihosting_camera;
pub mod stack;
pub mod stm32f4_clock;
pub mod uart;

// The RTT transport defmt logs through (linked for its side effect).
#[cfg(feature = "defmt")]
use defmt_rtt as _;
use sfp_link::{Handler, Server};

pub use board::BoardInfo;
pub use clock::TickRate;

/// The entry point every board's `main.rs` shares: takes the core peripherals and the arena
/// (the `ARENA` region of the board's `memory.x`, see [`arena`]), builds the link with `uart`
/// (an expression, evaluated first thing) and calls [`run`] with the board's `SFP_BOARD`
/// ([`board_info!`]) and SysTick `tick_rate`. The board crate depends on `cortex-m` and
/// `cortex-m-rt`.
#[macro_export]
macro_rules! firmware_main {
    (tick_rate = $rate:expr, uart = $uart:expr $(,)?) => {
        #[cortex_m_rt::entry]
        fn main() -> ! {
            let Some(core) = cortex_m::Peripherals::take() else {
                $crate::fatal::fatal("core peripherals taken twice")
            };
            let Some(arena) = $crate::arena::take() else { $crate::fatal::fatal("arena taken twice") };
            let link = $uart;
            $crate::run(&SFP_BOARD, core.SYST, $rate, link, arena)
        }
    };
}

/// Serves the policy in the model partition over `link`, with `arena` as its working memory,
/// counting SysTick ticks at `rate` (see [`clock`]). `board` is the board's
/// `SFP_BOARD` ([`board_info!`]), kept in the image for the host. Never returns.
pub fn run<L: embedded_io::Read + embedded_io::Write>(
    board: BoardInfo,
    syst: cortex_m::peripheral::SYST,
    rate: clock::TickRate,
    mut link: L,
    arena: &'static mut [f32],
) -> ! {
    // Referenced from code, so the linker keeps the descriptions in the image.
    core::hint::black_box(board);
    core::hint::black_box(&board::SFP_BUILD);
    clock::start(syst, rate);
    let loaded = sfp_link::load(partition::bytes(), arena.len());
    match &loaded {
        Ok(l) => log::info_loaded(l.info.blob_bytes, l.info.arena_words),
        Err(fault) => log::info_no_model(*fault),
    }
    // The policy takes the arena's first `arena_words`, the camera frames the rest.
    let handler = Handler::new(loaded.as_ref().map_err(|f| *f), arena, platform::Mcu);
    let mut server = Server::new(handler);
    stack::end_of_boot();
    let mut byte = [0u8; 1];
    loop {
        // A link error (e.g. a UART overrun) loses bytes; the framing resynchronises at the
        // next delimiter, so reading simply goes on.
        if let Ok(1) = link.read(&mut byte) {
            server.on_byte(byte[0], |b| {
                let _ = link.write_all(&[b]);
            });
        }
    }
}
