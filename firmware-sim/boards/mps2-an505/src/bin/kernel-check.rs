//! The kernel check on this board (`sfp_firmware::kernel_check`), reported through
//! semihosting with exit status 0 on success; `firmware-sim/ci.sh` runs it in QEMU.
#![no_std]
#![no_main]

sfp_firmware::kernel_check_main!();
