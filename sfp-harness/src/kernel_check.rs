//! Runs a board's on-target kernel check (`sfp_firmware::kernel_check`): the `kernel-check`
//! binary built beside the board's firmware, in QEMU on the machine and CPU the firmware's
//! `SFP_BOARD` names, with semihosting for its verdict and exit status.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};

use crate::elf::Firmware;

/// The check binary beside `firmware` (cargo builds every binary of the board crate into the
/// same directory).
pub fn check_binary(firmware: &Path) -> PathBuf {
    firmware.with_file_name("kernel-check")
}

/// Runs the check for the board whose firmware ELF is `firmware`; returns what it printed
/// (one line naming the cases and outputs compared), or an error with its message.
pub fn run_kernel_check(qemu: &Path, firmware: &Path) -> Result<String> {
    let image = Firmware::read(firmware)?;
    let board = image.board.context("the firmware has no SFP_BOARD description")?;
    if board.qemu_machine == "none" {
        bail!("board {} is not emulated by QEMU", board.name);
    }
    let check = check_binary(firmware);
    if !check.is_file() {
        bail!("no kernel-check binary at {} (the board crate's src/bin/kernel-check.rs)", check.display());
    }
    let output = Command::new(qemu)
        .args(["-machine", &board.qemu_machine, "-cpu", &board.cpu, "-display", "none", "-monitor", "none"])
        .args(["-icount", "shift=0", "-serial", "null", "-semihosting-config", "enable=on,target=native"])
        .arg("-kernel")
        .arg(&check)
        .output()
        .with_context(|| format!("cannot start {}", qemu.display()))?;
    let text = String::from_utf8_lossy(&output.stdout).trim().to_string();
    if !output.status.success() {
        bail!("kernel check on {} failed ({}): {text}", board.name, output.status);
    }
    Ok(text)
}
