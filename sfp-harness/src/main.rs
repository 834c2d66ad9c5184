//! The `sfp-harness` command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand, ValueEnum};
use sfp_harness::{golden_run, Device, GoldenOptions};

/// Drives an sfp device (QEMU, a board on a serial port, or the in-process device loop)
/// over the sfp-link protocol.
#[derive(Parser)]
#[command(name = "sfp-harness", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Kind {
    /// The firmware ELF in qemu-system-arm (mps2-an386).
    Qemu,
    /// A board on a serial port, flashed with the firmware and the blob.
    Serial,
    /// The device loop in this process (no emulator; no instruction counts).
    InProcess,
}

#[derive(Subcommand)]
enum Command {
    /// Run a golden file's roll.obs with roll.noise injected on the device, write roll.action,
    /// and report cost and accuracy against the host library's rollout of the same blob.
    ///
    /// Exits with status 1 if the device's actions differ from the host's beyond tolerance
    /// (bit-exact for quantised blobs, 1e-5 relative for f32).
    Golden {
        /// The blob (*.sfp).
        blob: PathBuf,
        /// Golden I/O file (safetensors with roll.obs and roll.noise).
        #[arg(long)]
        io: PathBuf,
        /// Where to write roll.action (safetensors, as `sfp-export eval` writes it).
        #[arg(short, long)]
        output: PathBuf,
        /// Where to write the JSON report (it is also printed).
        #[arg(long)]
        report: Option<PathBuf>,
        #[command(flatten)]
        device: DeviceArgs,
    },
    /// Check the link's robustness on a device: oversized, corrupted, garbage and
    /// out-of-order frames must each get an Error reply and leave the device serving; then
    /// (not on a serial board) boot it with a corrupted copy of the blob, which every request
    /// must be told about.
    LinkCheck {
        /// The blob (*.sfp).
        blob: PathBuf,
        #[command(flatten)]
        device: DeviceArgs,
    },
    /// Run a board's on-target kernel check: its `kernel-check` binary (beside the firmware)
    /// in QEMU on the board's machine; exits with status 1 on any mismatch.
    KernelCheck {
        /// The board's firmware ELF (its description names the QEMU machine).
        #[arg(long)]
        firmware: PathBuf,
        /// The QEMU executable.
        #[arg(long, default_value = "qemu-system-arm")]
        qemu: PathBuf,
    },
    /// Check a silicon build of an STM32F405 board from its ELF: the clock tree it programs
    /// (168 MHz from the crystal through the PLL, flash wait states, bus clocks), its vector
    /// table and that the image lies below the model partition; prints the flash addresses.
    CheckSilicon {
        /// The silicon firmware ELF (`build-firmware --board netduinoplus2 --silicon`).
        #[arg(long)]
        firmware: PathBuf,
    },
    /// Check a board image's arena region (ARENA in its memory.x) against policies, in every
    /// precision the image runs (`SFP_BUILD`); exits with status 1 if one does not fit.
    /// `firmware-sim/build-firmware` runs it with the default fixture on every build.
    CheckBuild {
        /// The firmware ELF.
        #[arg(long)]
        firmware: PathBuf,
        /// A policy directory (with config.json) the board must hold; repeatable.
        #[arg(long = "sized-for", required = true)]
        sized_for: Vec<PathBuf>,
    },
}

/// How to reach the device (shared by the subcommands).
#[derive(clap::Args)]
struct DeviceArgs {
    /// Which device runs the policy.
    #[arg(long, value_enum, default_value = "qemu")]
    device: Kind,
    /// The firmware ELF (needed for qemu; gives the size figures for serial).
    #[arg(long)]
    firmware: Option<PathBuf>,
    /// The QEMU executable.
    #[arg(long, default_value = "qemu-system-arm")]
    qemu: PathBuf,
    /// The serial port of a board (with --device serial); opened and set up raw, 8N1.
    #[arg(long)]
    port: Option<PathBuf>,
    /// The serial port's baud rate (with --device serial).
    #[arg(long, default_value_t = sfp_harness::transport::DEFAULT_BAUD)]
    baud: u32,
    /// Longest wait for one reply, in seconds.
    #[arg(long, default_value_t = 120)]
    timeout: u64,
}

impl DeviceArgs {
    fn device(self) -> anyhow::Result<(Device, Duration)> {
        let device = match self.device {
            Kind::InProcess => Device::InProcess,
            Kind::Qemu => Device::Qemu {
                qemu: self.qemu,
                firmware: self.firmware.ok_or_else(|| anyhow::anyhow!("--device qemu needs --firmware <ELF>"))?,
            },
            Kind::Serial => Device::Serial {
                path: self.port.ok_or_else(|| anyhow::anyhow!("--device serial needs --port <PATH>"))?,
                baud: self.baud,
                firmware: self.firmware,
            },
        };
        Ok((device, Duration::from_secs(self.timeout)))
    }
}

fn run(cli: Cli) -> anyhow::Result<bool> {
    let (blob, io, output, report, device) = match cli.command {
        Command::Golden { blob, io, output, report, device } => (blob, io, output, report, device),
        Command::LinkCheck { blob, device } => {
            let (device, timeout) = device.device()?;
            for line in sfp_harness::link_check::link_check_run(&device, &blob, timeout)? {
                sfp_export::outln!("ok  {line}");
            }
            sfp_export::outln!("link-check: all checks passed");
            return Ok(true);
        }
        Command::KernelCheck { firmware, qemu } => {
            sfp_export::outln!("{}", sfp_harness::kernel_check::run_kernel_check(&qemu, &firmware)?);
            return Ok(true);
        }
        Command::CheckSilicon { firmware } => {
            sfp_export::outln!("{}", sfp_harness::silicon::check_silicon(&firmware, 168_000_000)?);
            return Ok(true);
        }
        Command::CheckBuild { firmware, sized_for } => {
            let check = sfp_harness::build_check::check_build(&firmware, &sized_for)?;
            eprint!("{check}");
            return Ok(check.fits());
        }
    };
    let (device, timeout) = device.device()?;
    let options = GoldenOptions { blob, io, device, timeout };
    let run = golden_run(&options)?;
    sfp_export::write_file(&output, &run.output_file()?)?;
    let json = serde_json::to_string_pretty(&run.report.0)?;
    if let Some(path) = report {
        sfp_export::write_file(&path, format!("{json}\n").as_bytes())?;
    }
    sfp_export::outln!("{json}");
    if !run.vs_host.passes {
        eprintln!(
            "error: the device's actions differ from the host's: max abs diff {:e}, max rel diff {:e}",
            run.vs_host.max_abs_diff, run.vs_host.max_rel_diff
        );
    }
    Ok(run.vs_host.passes)
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
