//! sfp firmware for the STM32F405RG (Cortex-M4F), the binary a user flashes onto an STM32F405
//! board (Netduino Plus 2, pyboard v1.1, Adafruit Feather STM32F405) and the one QEMU's
//! `netduinoplus2` runs in the golden runs. The link is USART1 on PA9 (TX) / PA10 (RX) at
//! 115 200 baud; the core runs at its reset clock (16 MHz HSI) on a real part, where SysTick
//! then counts core cycles (`build-firmware --silicon`, see Cargo.toml). int8
//! blobs only (no f32 feature: it would not fit the flash).
//! Everything but the USART, the clock rate and the memory map (`memory.x`) is the shared
//! `sfp_firmware` library.
#![no_std]
#![no_main]

use sfp_firmware::uart::Stm32Usart;
use sfp_firmware::TickRate;

sfp_firmware::board_info! {
    name = "netduinoplus2",
    cpu = "cortex-m4",
    qemu_machine = "netduinoplus2",
    clock = "SysTick on the 168 MHz core clock: 125 instructions per 21 ticks under -icount shift=0",
}

/// In QEMU SysTick ticks on the 168 MHz core clock, every 125/21 ns (125 instructions per 21
/// ticks under `-icount shift=0`).
#[cfg(feature = "qemu")]
const TICK_RATE: TickRate = TickRate::ratio(125, 21);
/// On the part SysTick counts core cycles, and the reports' "instructions" are cycles.
#[cfg(not(feature = "qemu"))]
const TICK_RATE: TickRate = TickRate::per_tick(1);

/// Working memory for the policy, in f32 words: exactly what the largest policy this board is
/// meant for needs (`sized-for` in Cargo.toml) in int8x16, the largest format it runs.
/// `build-firmware` checks the figure against those policies and fails if it is short; a
/// bigger blob is refused at boot with `Error{NoModel, ArenaTooSmall}`.
pub const ARENA_WORDS: usize = 6188;

sfp_firmware::firmware_main! {
    arena_words = ARENA_WORDS,
    tick_rate = TICK_RATE,
    // SAFETY: USART1, PA9/PA10 and their clock bits are used by nothing else in this firmware.
    uart = unsafe { Stm32Usart::usart1_pa9_pa10() },
}
