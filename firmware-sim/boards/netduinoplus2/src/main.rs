//! sfp firmware for the STM32F405RG (Cortex-M4F), the binary a user flashes onto an STM32F405
//! board (Netduino Plus 2, pyboard v1.1, Adafruit Feather STM32F405) and the one QEMU's
//! `netduinoplus2` runs in the golden runs. The link is USART1 on PA9 (TX) / PA10 (RX) at
//! 115 200 baud. The silicon build (`build-firmware --silicon`, see Cargo.toml) clocks the
//! core to 168 MHz from the crystal (`sfp_firmware::stm32f4_clock`), where SysTick then counts
//! core cycles; the QEMU build leaves the clock alone (QEMU does not model the RCC). int8
//! blobs only (no f32 feature: it would not fit the flash).
//! Everything but the USART, the clock rate and the memory map (`memory.x`) is the shared
//! `sfp_firmware` library.
#![no_std]
#![no_main]

use sfp_firmware::uart::Stm32Usart;
use sfp_firmware::TickRate;

#[cfg(feature = "qemu")]
sfp_firmware::board_info! {
    name = "netduinoplus2",
    cpu = "cortex-m4",
    qemu_machine = "netduinoplus2",
    clock = "SysTick on the 168 MHz core clock: 125 instructions per 21 ticks under -icount shift=0",
}
#[cfg(all(not(feature = "qemu"), not(feature = "hse-12mhz")))]
sfp_firmware::board_info! {
    name = "netduinoplus2",
    cpu = "cortex-m4",
    qemu_machine = "netduinoplus2",
    clock = "silicon build: core at 168 MHz from the 25 MHz crystal (HSE, PLL M=25 N=336 P=2, 5 flash wait states, prefetch and caches on; the 16 MHz HSI feeds the PLL if the crystal does not start), SysTick counts core cycles",
}
#[cfg(all(not(feature = "qemu"), feature = "hse-12mhz"))]
sfp_firmware::board_info! {
    name = "netduinoplus2",
    cpu = "cortex-m4",
    qemu_machine = "netduinoplus2",
    clock = "silicon build: core at 168 MHz from the 12 MHz crystal (HSE, PLL M=12 N=336 P=2, 5 flash wait states, prefetch and caches on; the 16 MHz HSI feeds the PLL if the crystal does not start), SysTick counts core cycles",
}

/// In QEMU SysTick ticks on the 168 MHz core clock, every 125/21 ns (125 instructions per 21
/// ticks under `-icount shift=0`).
#[cfg(feature = "qemu")]
const TICK_RATE: TickRate = TickRate::ratio(125, 21);
/// On the part SysTick counts core cycles (168 MHz, see `CLOCK`), and the reports'
/// "instructions" are cycles.
#[cfg(not(feature = "qemu"))]
const TICK_RATE: TickRate = TickRate::per_tick(1);

/// The crystal: 25 MHz on the Netduino Plus 2, 12 MHz on the pyboard v1.1 and the Feather
/// STM32F405 (build with `--features hse-12mhz`).
#[cfg(not(feature = "qemu"))]
const HSE_MHZ: u32 = if cfg!(feature = "hse-12mhz") { 12 } else { 25 };
/// The silicon build's clock tree: 168 MHz core, 84 MHz APB2.
#[cfg(not(feature = "qemu"))]
const CLOCK: sfp_firmware::stm32f4_clock::Stm32Clock = sfp_firmware::stm32f4_clock::Stm32Clock::mhz168(HSE_MHZ);
/// The register values `clock_tree` programs, for the host's check of the ELF
/// (`sfp-harness check-silicon`).
#[cfg(not(feature = "qemu"))]
#[no_mangle]
pub static SFP_CLOCK: [u32; 7] = CLOCK.words();

/// Sets the clock tree up and returns APB2's clock for the USART.
#[cfg(not(feature = "qemu"))]
fn clock_tree() -> u32 {
    core::hint::black_box(&SFP_CLOCK);
    // SAFETY: called once, first thing in main, before anything else touches RCC, PWR or the
    // flash interface.
    let source = unsafe { CLOCK.apply() };
    source.pclk2_hz(&CLOCK)
}

/// QEMU: no clock set-up (its RCC is not modelled); the USART's rate is ignored.
#[cfg(feature = "qemu")]
fn clock_tree() -> u32 {
    sfp_firmware::uart::stm32::RESET_CLOCK_HZ
}

sfp_firmware::firmware_main! {
    tick_rate = TICK_RATE,
    // SAFETY: USART1, PA9/PA10 and their clock bits are used by nothing else in this firmware.
    uart = unsafe { Stm32Usart::usart1_pa9_pa10(clock_tree()) },
}
