//! sfp firmware for Arm's MPS2 AN505 FPGA image (Cortex-M33, Armv8-M Mainline with the DSP
//! extension, in the IoTKit subsystem), as QEMU `mps2-an505` emulates it: the stand-in for
//! Cortex-M33 parts (STM32U5, nRF5340, RP2350). It runs Secure and privileged, as it boots.
//! Everything but the UART's address, the clock rate and the memory map (`memory.x`) is the
//! shared `sfp_firmware` library.
#![no_std]
#![no_main]

use sfp_firmware::uart::CmsdkUart;
use sfp_firmware::TickRate;

sfp_firmware::board_info! {
    name = "mps2-an505",
    cpu = "cortex-m33",
    qemu_machine = "mps2-an505",
    clock = "SysTick on the 20 MHz core clock: 50 instructions per tick under -icount shift=0",
}

/// UART0's registers (Secure alias): the link to the host.
const UART0: usize = 0x5020_0000;

/// SysTick ticks every 50 ns on the 20 MHz MAINCLK; QEMU's `-icount shift=0` runs one
/// instruction per ns.
const TICK_RATE: TickRate = TickRate::per_tick(50);

sfp_firmware::firmware_main! {
    tick_rate = TICK_RATE,
    // SAFETY: UART0 of the IoTKit is the CMSDK UART at Secure 0x5020_0000 (QEMU's serial0),
    // and nothing else in this firmware touches it.
    uart = unsafe { CmsdkUart::new(UART0) },
}
