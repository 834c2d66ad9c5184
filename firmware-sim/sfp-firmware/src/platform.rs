//! How the shared device loop measures a Cortex-M.

use sfp_link::{Platform, StackUse};

use crate::{clock, stack};

/// A Cortex-M core: SysTick instruction counts and the painted stack.
pub struct Mcu;

impl Platform for Mcu {
    fn instructions(&mut self) -> u64 {
        clock::instructions()
    }

    fn stack(&mut self) -> StackUse {
        stack::usage()
    }

    /// Under semihosting (QEMU) the emulator's camera file; a board without one has none.
    #[cfg(all(feature = "semihosting", feature = "camera"))]
    fn capture(&mut self, camera: u8, frame: &mut [u8]) -> bool {
        crate::semihosting_camera::capture(camera, frame)
    }
}
