//! sfp firmware for Arm's MPS3 AN547 FPGA image (Cortex-M55, Armv8.1-M with the DSP extension
//! and Helium, in the SSE-300 subsystem), as QEMU `mps3-an547` emulates it: the stand-in for
//! Cortex-M55 parts. It runs Secure and privileged, as it boots; cortex-m-rt enables the FPU
//! (CP10/CP11, which Helium shares) before `main`. Everything but the UART's address, the
//! clock rate and the memory map (`memory.x`) is the shared `sfp_firmware` library.
#![no_std]
#![no_main]

use sfp_firmware::uart::CmsdkUart;
use sfp_firmware::TickRate;

sfp_firmware::board_info! {
    name = "mps3-an547",
    cpu = "cortex-m55",
    qemu_machine = "mps3-an547",
    clock = "SysTick on the 32 MHz core clock: 125 instructions per 4 ticks under -icount shift=0",
}

/// UART0's registers (Secure alias): the link to the host.
const UART0: usize = 0x5930_3000;

/// SysTick ticks every 31.25 ns on the 32 MHz core clock (125 instructions per 4 ticks);
/// QEMU's `-icount shift=0` runs one instruction per ns.
const TICK_RATE: TickRate = TickRate::ratio(125, 4);

sfp_firmware::firmware_main! {
    tick_rate = TICK_RATE,
    // SAFETY: UART0 of the SSE-300 image is the CMSDK UART at Secure 0x5930_3000 (QEMU's
    // serial0), and nothing else in this firmware touches it.
    uart = unsafe { CmsdkUart::new(UART0) },
}
