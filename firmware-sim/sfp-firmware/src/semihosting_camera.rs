//! The emulator's camera: under QEMU a frame is read, in one semihosting call, from the file
//! `sfp-camera-<N>.bin` in QEMU's working directory, which the host writes before each
//! `FrameCapture` (`sfp_harness::qemu`). It stands in for a camera port's DMA into the frame
//! buffer — the frame arrives whole, without crossing the UART — and the link then carries only
//! the state and the action, as on a board with a camera. Its instructions are outside every
//! step's count (the capture is its own request).
//!
//! QEMU's emulated UART moves one byte per handshake between its threads (about 17 KB/s
//! measured here), so a 96 × 96 RGB frame takes 1.6 s over the link; this takes milliseconds.

use cortex_m_semihosting::{nr, syscall};

/// `sfp-camera-<camera>.bin`, NUL-terminated.
fn file_name(camera: u8) -> [u8; 17] {
    let mut name = *b"sfp-camera-0.bin\0";
    name[11] = b'0' + camera % 10;
    name
}

/// Fills `frame` from the camera file of `camera`; `false` if it is missing or too short.
pub fn capture(camera: u8, frame: &mut [u8]) -> bool {
    let name = file_name(camera);
    // SAFETY: semihosting calls with their documented argument blocks: a NUL-terminated name
    // and its length without the NUL; then a handle, a buffer this function borrows mutably
    // and its length; then the handle. No other code runs semihosting file calls.
    unsafe {
        let fd = syscall!(OPEN, name.as_ptr(), nr::open::R_BINARY, name.len() - 1) as isize;
        if fd < 0 {
            return false;
        }
        let not_read = syscall!(READ, fd, frame.as_mut_ptr(), frame.len());
        syscall!(CLOSE, fd);
        not_read == 0
    }
}
