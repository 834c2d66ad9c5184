//! sfp firmware for Arm's MPS2 AN500 FPGA image (Cortex-M7 with a double-precision FPU), as
//! QEMU `mps2-an500` emulates it: the stand-in for Cortex-M7 parts (STM32F7/H7, i.MX RT).
//! The image has the AN386's memory map and UART; only the core differs. Everything but the
//! UART's address, the clock rate and the memory map (`memory.x`) is the shared `sfp_firmware`
//! library.
#![no_std]
#![no_main]

use sfp_firmware::uart::CmsdkUart;
use sfp_firmware::TickRate;

sfp_firmware::board_info! {
    name = "mps2-an500",
    cpu = "cortex-m7",
    qemu_machine = "mps2-an500",
    clock = "SysTick on the 25 MHz core clock: 40 instructions per tick under -icount shift=0",
}

/// UART0's registers: the link to the host.
const UART0: usize = 0x4000_4000;

/// SysTick ticks every 40 ns on the 25 MHz core clock; QEMU's `-icount shift=0` runs one
/// instruction per ns.
const TICK_RATE: TickRate = TickRate::per_tick(40);

sfp_firmware::firmware_main! {
    tick_rate = TICK_RATE,
    // SAFETY: UART0 of the MPS2 FPGA images is the CMSDK UART at 0x4000_4000 (QEMU's serial0),
    // and nothing else in this firmware touches it.
    uart = unsafe { CmsdkUart::new(UART0) },
}
