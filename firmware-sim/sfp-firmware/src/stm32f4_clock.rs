//! The STM32F405's clock tree for the silicon build: the core at 168 MHz from the crystal
//! (HSE) through the main PLL, with the flash wait states, prefetch and caches that speed
//! needs, AHB at 168 MHz, APB1 at 42 MHz and APB2 (USART1) at 84 MHz.
//!
//! [`Stm32Clock`] holds the register values; a board keeps the one it programs in a `static`
//! named `SFP_CLOCK` ([`Stm32Clock::words`]), so the host checks the very values the part is
//! given from the ELF (`sfp-harness check-silicon`). QEMU's `netduinoplus2` does not model the
//! RCC (an unimplemented device: writes ignored, reads 0), so the QEMU build never calls
//! [`Stm32Clock::apply`]; the silicon build run in QEMU (CI) finds neither oscillator ready,
//! gives up after a bounded wait and runs on as at reset.

use core::ptr::{read_volatile, write_volatile};

const RCC_CR: usize = 0x4002_3800;
const RCC_PLLCFGR: usize = 0x4002_3804;
const RCC_CFGR: usize = 0x4002_3808;
const RCC_APB1ENR: usize = 0x4002_3840;
const PWR_CR: usize = 0x4000_7000;
const FLASH_ACR: usize = 0x4002_3c00;

const CR_HSEON: u32 = 1 << 16;
const CR_HSERDY: u32 = 1 << 17;
const CR_PLLON: u32 = 1 << 24;
const CR_PLLRDY: u32 = 1 << 25;
const APB1ENR_PWREN: u32 = 1 << 28;
const PWR_CR_VOS: u32 = 1 << 14;
const PLLCFGR_SRC_HSE: u32 = 1 << 22;
/// Bit 29 of PLLCFGR is reserved and reads 1 after reset; it is written back as 1.
const PLLCFGR_RESERVED: u32 = 1 << 29;
const CFGR_SW_PLL: u32 = 0b10;
const CFGR_SWS_MASK: u32 = 0b11 << 2;
const CFGR_SWS_PLL: u32 = 0b10 << 2;
/// Polls of a ready flag before giving up (HSE starts in about 2 ms, the PLL in 0.1 ms; at
/// the 16 MHz reset clock this bound is several times that).
const READY_POLLS: u32 = 200_000;

/// What the clock set-up ended on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClockSource {
    /// The PLL from the crystal, at [`Stm32Clock::sysclk_hz`].
    HsePll,
    /// The crystal did not start: the PLL from the 16 MHz internal oscillator, same rates.
    HsiPll,
    /// Neither PLL locked (QEMU): the 16 MHz reset clock.
    Reset,
}

impl ClockSource {
    /// APB2's clock on this source, for the USART's baud rate.
    pub const fn pclk2_hz(self, clock: &Stm32Clock) -> u32 {
        match self {
            ClockSource::HsePll | ClockSource::HsiPll => clock.pclk2_hz,
            ClockSource::Reset => 16_000_000,
        }
    }
}

/// A clock configuration: the crystal and the register values that give 168 MHz from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stm32Clock {
    /// The crystal's frequency (Netduino Plus 2: 25 MHz; pyboard v1.1 and Feather STM32F405:
    /// 12 MHz).
    pub hse_hz: u32,
    /// RCC_PLLCFGR with the HSE as source.
    pub pllcfgr: u32,
    /// RCC_CFGR with the bus prescalers (SW = HSI; the PLL is selected once it locks).
    pub cfgr: u32,
    /// FLASH_ACR: wait states, prefetch, instruction and data caches.
    pub flash_acr: u32,
    /// The core clock this gives (SysTick counts it).
    pub sysclk_hz: u32,
    /// APB2's clock (USART1's baud rate generator).
    pub pclk2_hz: u32,
}

impl Stm32Clock {
    /// 168 MHz from a crystal of `hse_mhz` MHz (a whole number, 4 to 26): PLLM = `hse_mhz`
    /// (a 1 MHz PLL input), PLLN = 336 (VCO 336 MHz), PLLP = 2 (168 MHz), PLLQ = 7 (48 MHz
    /// for USB); AHB /1, APB1 /4 (42 MHz), APB2 /2 (84 MHz); 5 flash wait states (RM0090
    /// table 10: 150-168 MHz at 2.7-3.6 V), prefetch, I- and D-cache on.
    pub const fn mhz168(hse_mhz: u32) -> Self {
        let (m, n, p_bits, q) = (hse_mhz, 336, 0b00, 7);
        let pllcfgr = PLLCFGR_RESERVED | (q << 24) | PLLCFGR_SRC_HSE | (p_bits << 16) | (n << 6) | m;
        // HPRE bits 7:4 = 0 (/1), PPRE1 bits 12:10 = 0b101 (/4), PPRE2 bits 15:13 = 0b100 (/2).
        let cfgr = (0b100 << 13) | (0b101 << 10);
        // LATENCY bits 2:0 = 5, PRFTEN bit 8, ICEN bit 9, DCEN bit 10.
        let flash_acr = 5 | (1 << 8) | (1 << 9) | (1 << 10);
        Self { hse_hz: hse_mhz * 1_000_000, pllcfgr, cfgr, flash_acr, sysclk_hz: 168_000_000, pclk2_hz: 84_000_000 }
    }

    /// The values as the `SFP_CLOCK` words the host reads: magic `CLK1`, HSE Hz, PLLCFGR,
    /// CFGR, FLASH_ACR, SYSCLK Hz, PCLK2 Hz.
    pub const fn words(&self) -> [u32; 7] {
        [
            u32::from_le_bytes(*b"CLK1"),
            self.hse_hz,
            self.pllcfgr,
            self.cfgr,
            self.flash_acr,
            self.sysclk_hz,
            self.pclk2_hz,
        ]
    }

    /// Programs the clock tree (call once, first thing, before the USART and SysTick).
    ///
    /// # Safety
    /// Nothing else may be configuring the RCC, PWR or flash interface, and the part must be
    /// an STM32F405/407 (these addresses).
    pub unsafe fn apply(&self) -> ClockSource {
        write(RCC_APB1ENR, read(RCC_APB1ENR) | APB1ENR_PWREN);
        write(PWR_CR, read(PWR_CR) | PWR_CR_VOS);
        write(RCC_CR, read(RCC_CR) | CR_HSEON);
        let mut pllcfgr = self.pllcfgr;
        let mut source = ClockSource::HsePll;
        if !wait(RCC_CR, CR_HSERDY, CR_HSERDY) {
            // No crystal: the internal 16 MHz oscillator, PLLM = 16, same VCO and outputs.
            write(RCC_CR, read(RCC_CR) & !CR_HSEON);
            pllcfgr = (pllcfgr & !(PLLCFGR_SRC_HSE | 0x3f)) | 16;
            source = ClockSource::HsiPll;
        }
        // Wait states first: the flash must be slow enough before the core speeds up.
        write(FLASH_ACR, self.flash_acr);
        write(RCC_CFGR, self.cfgr);
        write(RCC_PLLCFGR, pllcfgr);
        write(RCC_CR, read(RCC_CR) | CR_PLLON);
        if wait(RCC_CR, CR_PLLRDY, CR_PLLRDY) {
            write(RCC_CFGR, self.cfgr | CFGR_SW_PLL);
            if wait(RCC_CFGR, CFGR_SWS_MASK, CFGR_SWS_PLL) {
                return source;
            }
        }
        // Still on the HSI: undivided buses, as at reset.
        write(RCC_CFGR, 0);
        ClockSource::Reset
    }
}

fn read(addr: usize) -> u32 {
    // SAFETY: callers pass the RCC, PWR and FLASH registers above: valid, aligned MMIO words.
    unsafe { read_volatile(addr as *const u32) }
}

fn write(addr: usize, value: u32) {
    // SAFETY: as in `read`, under `apply`'s contract that nothing else configures them.
    unsafe { write_volatile(addr as *mut u32, value) }
}

/// Polls `addr` until `value & mask == want`, at most [`READY_POLLS`] times.
fn wait(addr: usize, mask: u32, want: u32) -> bool {
    (0..READY_POLLS).any(|_| read(addr) & mask == want)
}
