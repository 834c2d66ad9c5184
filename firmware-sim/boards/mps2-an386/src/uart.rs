//! UART0 of mps2-an386: an Arm CMSDK APB UART at `0x4000_4000`, as an `embedded_io` link.
//!
//! This is the data path to the host. Under QEMU `-serial stdio` its bytes are QEMU's stdin
//! and stdout. Polled, not interrupt-driven: the link is strictly request → reply, so the
//! host never sends while the device computes and nothing can overrun.

use core::ptr::{read_volatile, write_volatile};

const BASE: usize = 0x4000_4000;
const DATA: usize = BASE;
const STATE: usize = BASE + 0x04;
const CTRL: usize = BASE + 0x08;
const BAUDDIV: usize = BASE + 0x10;

const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;
const CTRL_TX_EN: u32 = 1 << 0;
const CTRL_RX_EN: u32 = 1 << 1;

/// The one UART instance; [`Uart0::take`] hands it out once.
pub struct Uart0 {
    _private: (),
}

fn read(addr: usize) -> u32 {
    // SAFETY: `addr` is one of the UART0 registers above, a valid, aligned MMIO word on
    // mps2-an386; reading it has no effect beyond the UART's documented behaviour.
    unsafe { read_volatile(addr as *const u32) }
}

fn write(addr: usize, value: u32) {
    // SAFETY: as in `read`; the UART is owned by the single `Uart0` value.
    unsafe { write_volatile(addr as *mut u32, value) }
}

impl Uart0 {
    /// Enables transmit and receive. `BAUDDIV` 16 is the smallest valid divider; QEMU ignores
    /// the rate, a board would set it from its clock.
    pub fn take() -> Self {
        write(BAUDDIV, 16);
        write(CTRL, CTRL_TX_EN | CTRL_RX_EN);
        Self { _private: () }
    }
}

impl embedded_io::ErrorType for Uart0 {
    type Error = core::convert::Infallible;
}

impl embedded_io::Read for Uart0 {
    /// Waits for the next byte (the link is idle between requests) and returns it.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let Some(first) = buf.first_mut() else { return Ok(0) };
        while read(STATE) & STATE_RX_FULL == 0 {}
        *first = read(DATA) as u8;
        Ok(1)
    }
}

impl embedded_io::Write for Uart0 {
    /// Sends the bytes, waiting while the transmit buffer is full.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        for &byte in buf {
            while read(STATE) & STATE_TX_FULL != 0 {}
            write(DATA, byte as u32);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}
