//! `sfp-harness`: the host end of the sfp serial link.
//!
//! It drives a device that runs a Shifted Flow Policy through the `sfp-link` protocol, byte
//! for byte as an environment would drive a robot's controller, over any [`Transport`]:
//!
//! - [`qemu::Qemu`]: the firmware in QEMU `mps2-an386` (`-serial stdio`, `-icount shift=0`);
//! - [`transport::SerialPort`]: a board on a serial port (any path opened read-write);
//! - [`in_process::InProcess`]: the firmware's own device loop compiled into this process,
//!   for fast checks with no emulator.
//!
//! [`golden::golden_run`] feeds a docs/spec.md §6 golden file through a device with the recorded
//! noise injected, compares the actions with the host library's rollout of the same blob, and
//! builds the [`report::Report`] (instructions per step and per MAC, flash, RAM, stack).
//! Every wait has a deadline, so a silent or crashed device is an error, never a hang.
//! [`fit::check`] refuses a blob a firmware image cannot hold (flash partition, arena region,
//! precision) before the device starts, naming need, room and fix; [`build_check::check_build`]
//! checks a board image's arena region against the default fixture.

pub mod build_check;
pub mod client;
pub mod device;
pub mod elf;
pub mod fit;
pub mod golden;
pub mod in_process;
pub mod kernel_check;
pub mod link_check;
pub mod qemu;
pub mod report;
pub mod silicon;
pub mod transport;

pub use client::{Client, Step};
pub use device::{open, with_device, Device, OwnedClient};
pub use golden::{drive_rollout, golden_run, GoldenOptions, GoldenRun};
pub use transport::Transport;
