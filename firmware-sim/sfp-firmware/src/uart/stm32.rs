//! The STM32F2/F4 USART (USART1 of the STM32F405 on `netduinoplus2`), as an `embedded_io` link.
//!
//! Polled like the CMSDK driver. [`Stm32Usart::usart1_pa9_pa10`] also does what a real part
//! needs and QEMU does not model: the peripheral clocks (RCC), the pins (PA9 TX, PA10 RX,
//! alternate function 7) and the baud rate for APB2's clock (16 MHz at reset, 84 MHz with the
//! silicon build's clock tree, see `stm32f4_clock`). QEMU ignores the RCC and GPIO writes
//! (unimplemented devices) and the rate.

use core::ptr::{read_volatile, write_volatile};

const SR: usize = 0x00;
const DR: usize = 0x04;
const BRR: usize = 0x08;
const CR1: usize = 0x0c;

const SR_RXNE: u32 = 1 << 5;
const SR_TXE: u32 = 1 << 7;
const CR1_UE: u32 = 1 << 13;
const CR1_TE: u32 = 1 << 3;
const CR1_RE: u32 = 1 << 2;

/// USART1's register block on the STM32F405.
const USART1: usize = 0x4001_1000;
const RCC_AHB1ENR: usize = 0x4002_3830;
const RCC_APB2ENR: usize = 0x4002_3844;
const GPIOA_MODER: usize = 0x4002_0000;
const GPIOA_AFRH: usize = 0x4002_0024;
const RCC_AHB1ENR_GPIOAEN: u32 = 1 << 0;
const RCC_APB2ENR_USART1EN: u32 = 1 << 4;
/// APB2's clock after reset (the 16 MHz HSI, undivided).
pub const RESET_CLOCK_HZ: u32 = 16_000_000;
/// The link's baud rate on a real board.
pub const BAUD: u32 = 115_200;

/// One USART, enabled for transmit and receive.
pub struct Stm32Usart {
    base: usize,
}

fn read(addr: usize) -> u32 {
    // SAFETY: every address passed is a register of the STM32F405's RCC, GPIOA or a USART
    // (the constants above, or `base + offset` under `Stm32Usart`'s contract), a valid,
    // aligned MMIO word.
    unsafe { read_volatile(addr as *const u32) }
}

fn write(addr: usize, value: u32) {
    // SAFETY: as in `read`; the registers written belong to the USART this value owns, or to
    // its clock and pins, which nothing else in the firmware configures.
    unsafe { write_volatile(addr as *mut u32, value) }
}

impl Stm32Usart {
    /// USART1 on PA9 (TX) and PA10 (RX), 115 200 baud 8N1 with APB2 at `pclk2_hz`
    /// (`BRR = pclk2_hz / baud`, oversampling by 16): clocks on, pins to alternate function 7,
    /// then transmit and receive enabled. QEMU drops bytes that
    /// arrive before RE is set, so this runs before the host is answered anything.
    ///
    /// # Safety
    /// Nothing else in the firmware may use USART1, GPIOA pins 9 and 10, or those clock bits.
    pub unsafe fn usart1_pa9_pa10(pclk2_hz: u32) -> Self {
        write(RCC_AHB1ENR, read(RCC_AHB1ENR) | RCC_AHB1ENR_GPIOAEN);
        write(RCC_APB2ENR, read(RCC_APB2ENR) | RCC_APB2ENR_USART1EN);
        // MODER: 2 bits per pin, 0b10 = alternate function; AFRH: 4 bits per pin 8-15.
        write(GPIOA_MODER, (read(GPIOA_MODER) & !(0b1111 << 18)) | (0b1010 << 18));
        write(GPIOA_AFRH, (read(GPIOA_AFRH) & !(0xff << 4)) | (0x77 << 4));
        let usart = Self { base: USART1 };
        write(usart.base + BRR, (pclk2_hz + BAUD / 2) / BAUD);
        write(usart.base + CR1, CR1_UE | CR1_TE | CR1_RE);
        usart
    }
}

impl embedded_io::ErrorType for Stm32Usart {
    type Error = core::convert::Infallible;
}

impl embedded_io::Read for Stm32Usart {
    /// Waits for the next byte (the link is idle between requests) and returns it.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let Some(first) = buf.first_mut() else { return Ok(0) };
        while read(self.base + SR) & SR_RXNE == 0 {}
        *first = read(self.base + DR) as u8;
        Ok(1)
    }
}

impl embedded_io::Write for Stm32Usart {
    /// Sends the bytes, waiting while the transmit register is full.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        for &byte in buf {
            while read(self.base + SR) & SR_TXE == 0 {}
            write(self.base + DR, byte as u32);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}
