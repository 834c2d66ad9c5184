//! What a board binary tells the host about itself, kept in its ELF.
//!
//! Every board calls [`board_info!`](crate::board_info) once. The macro puts `key=value` lines
//! in a `static` named `SFP_BOARD`; the host harness reads that symbol from the ELF to start
//! QEMU with the right machine and to label its reports, so a board needs no entry in any
//! table on the host.

/// The bytes of a board's description (`key=value` lines).
pub type BoardInfo = &'static [u8];

/// The blob precisions this build runs, as `sfp_core::Precision::name`s (f32 only with the
/// `f32` feature).
const BUILD_TEXT: &str =
    if cfg!(feature = "f32") { "precisions=f32 int8x16 int8x8\n" } else { "precisions=int8x16 int8x8\n" };

/// What this build of the library runs (`key=value` lines), read from the ELF by the host
/// with the board's `SFP_BOARD` and `SFP_ARENA`.
#[no_mangle]
pub static SFP_BUILD: [u8; BUILD_TEXT.len()] = bytes(BUILD_TEXT);

/// Copies `text` into an array (used by [`board_info!`](crate::board_info) in a `static`).
pub const fn bytes<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let src = text.as_bytes();
    let mut i = 0;
    while i < N && i < src.len() {
        out[i] = src[i];
        i += 1;
    }
    out
}

/// Declares the board's description: `name` (the board's name in `--board`), `cpu` (the
/// core, also QEMU's `-cpu`), `qemu_machine` (QEMU's `-machine`, or `none` for a board QEMU
/// does not emulate), `clock` (how SysTick ticks map to instructions). Defines `SFP_BOARD`.
#[macro_export]
macro_rules! board_info {
    ($($key:ident = $value:expr),* $(,)?) => {
        const SFP_BOARD_TEXT: &str = concat!($(stringify!($key), "=", $value, "\n"),*);
        /// This board's description, read from the ELF by the host harness.
        #[no_mangle]
        pub static SFP_BOARD: [u8; SFP_BOARD_TEXT.len()] = $crate::board::bytes(SFP_BOARD_TEXT);
    };
}
