//! Every board's kernel-check binary (each board's Cargo.toml points its `kernel-check` [[bin]]
//! here, as it points its build script at `board-build.rs`): `sfp_firmware::kernel_check`, the
//! backend's integer kernels against the scalar reference on the board's own core, reported
//! through semihosting with exit status 0 on success. `sfp-harness kernel-check` runs it in
//! QEMU for `ci.sh`. The board's `memory.x` places it like the firmware.
#![no_std]
#![no_main]

sfp_firmware::kernel_check_main!();
