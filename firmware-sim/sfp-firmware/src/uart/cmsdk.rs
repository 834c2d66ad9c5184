//! The Arm CMSDK APB UART (the UART of every MPS2/MPS3 FPGA image: mps2-an386, an500, an505,
//! mps3-an547), as an `embedded_io` link; boards give its base address.
//!
//! This is the data path to the host. Under QEMU `-serial stdio` its bytes are QEMU's stdin
//! and stdout. Polled, not interrupt-driven: the link is strictly request → reply, so the
//! host never sends while the device computes and nothing can overrun.

use core::ptr::{read_volatile, write_volatile};

const DATA: usize = 0x00;
const STATE: usize = 0x04;
const CTRL: usize = 0x08;
const BAUDDIV: usize = 0x10;

const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;
const CTRL_TX_EN: u32 = 1 << 0;
const CTRL_RX_EN: u32 = 1 << 1;

/// One CMSDK UART, enabled for transmit and receive.
pub struct CmsdkUart {
    base: usize,
}

impl CmsdkUart {
    /// Enables transmit and receive of the UART at `base`. `BAUDDIV` 16 is the smallest valid
    /// divider; QEMU ignores the rate, a board would set it from its clock.
    ///
    /// # Safety
    /// `base` must be the register block of a CMSDK APB UART that the caller can access (the
    /// secure alias on a TrustZone part running secure), and no other code may use that UART
    /// while this value lives.
    pub unsafe fn new(base: usize) -> Self {
        let uart = Self { base };
        uart.write(BAUDDIV, 16);
        uart.write(CTRL, CTRL_TX_EN | CTRL_RX_EN);
        uart
    }

    fn read(&self, offset: usize) -> u32 {
        // SAFETY: `base + offset` is one of the UART's registers (the contract of `new`), a
        // valid, aligned MMIO word; reading it has no effect beyond the UART's documented one.
        unsafe { read_volatile((self.base + offset) as *const u32) }
    }

    fn write(&self, offset: usize, value: u32) {
        // SAFETY: as in `read`; this value owns the UART (the contract of `new`).
        unsafe { write_volatile((self.base + offset) as *mut u32, value) }
    }
}

impl embedded_io::ErrorType for CmsdkUart {
    type Error = core::convert::Infallible;
}

impl embedded_io::Read for CmsdkUart {
    /// Waits for the next byte (the link is idle between requests) and returns it.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let Some(first) = buf.first_mut() else { return Ok(0) };
        while CmsdkUart::read(self, STATE) & STATE_RX_FULL == 0 {}
        *first = CmsdkUart::read(self, DATA) as u8;
        Ok(1)
    }
}

impl embedded_io::Write for CmsdkUart {
    /// Sends the bytes, waiting while the transmit buffer is full.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        for &byte in buf {
            while CmsdkUart::read(self, STATE) & STATE_TX_FULL != 0 {}
            CmsdkUart::write(self, DATA, byte as u32);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}
