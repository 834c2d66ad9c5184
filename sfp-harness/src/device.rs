//! Opening a device: QEMU, a serial port, or the in-process loop, behind one client type.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};

use crate::client::Client;
use crate::elf::{BoardInfo, Firmware, Sizes};
use crate::in_process::InProcess;
use crate::qemu::{Qemu, QemuOptions};
use crate::transport::{SerialPort, Transport};

/// Which device runs the policy.
#[derive(Clone, Debug)]
pub enum Device {
    /// The firmware ELF in QEMU, on the machine its board description names.
    Qemu {
        /// The `qemu-system-arm` executable.
        qemu: PathBuf,
        /// The firmware ELF.
        firmware: PathBuf,
    },
    /// The device loop compiled into this process (no instruction or stack figures).
    InProcess,
    /// A board on a serial port already flashed with the firmware and the blob.
    Serial {
        /// The port, e.g. `/dev/ttyACM0`.
        path: PathBuf,
        /// Its baud rate.
        baud: u32,
        /// The firmware ELF, for the size figures (optional).
        firmware: Option<PathBuf>,
    },
}

/// Bytes of the in-process device's frame buffer (beside the policy's arena, which is exactly
/// what the blob needs): room for nine 96 × 96 RGB888 frames.
pub const IN_PROCESS_FRAME_BYTES: usize = 256 * 1024;

/// A client over whichever transport the device uses.
pub type AnyClient<'a> = Client<&'a mut dyn Transport>;

/// What was learnt about the device besides the session itself.
#[derive(Clone, Debug)]
pub struct Opened {
    /// Section sizes of the firmware image, where known.
    pub sizes: Option<Sizes>,
    /// The board the firmware was built for, where known.
    pub board: Option<BoardInfo>,
    /// A description of the device, for reports.
    pub description: String,
}

/// A client that owns its transport: an open device kept across calls (the Python package's
/// `sfp.Device`).
pub type OwnedClient = Client<Box<dyn Transport>>;

/// Starts a QEMU or serial `device` as [`with_device`] does and returns the client, which
/// stops the device when dropped. The in-process loop borrows its arena and is only
/// available through [`with_device`].
pub fn open(device: &Device, blob_path: &Path, blob: &[u8], timeout: Duration) -> Result<(OwnedClient, Opened)> {
    let (transport, opened) = open_transport(device, blob_path, blob)?;
    Ok((Client::new(transport, timeout)?, opened))
}

/// The transport of a QEMU or serial device, started (QEMU with the blob in its partition).
fn open_transport(device: &Device, blob_path: &Path, blob: &[u8]) -> Result<(Box<dyn Transport>, Opened)> {
    match device {
        Device::InProcess => bail!("the in-process device loop runs only inside with_device"),
        Device::Qemu { qemu, firmware } => {
            let image = Firmware::read(firmware)?;
            let (start, _) = image.partition.context("the firmware ELF has no _model_start/_model_end symbols")?;
            let board = image.board.clone().context("the firmware ELF has no board description (SFP_BOARD)")?;
            if board.qemu_machine == "none" {
                bail!("board {} is not emulated by QEMU; run it with --device serial", board.name);
            }
            crate::fit::check(&image, blob)?;
            let options = QemuOptions {
                qemu: qemu.clone(),
                machine: board.qemu_machine.clone(),
                cpu: board.cpu.clone(),
                firmware: firmware.clone(),
                blob: blob_path.to_path_buf(),
                partition_base: start,
            };
            let transport = Qemu::start(&options)?;
            let description = format!("QEMU {} ({}), -icount shift=0", board.qemu_machine, board.cpu);
            Ok((Box::new(transport), Opened { sizes: Some(image.sizes), board: Some(board), description }))
        }
        Device::Serial { path, baud, firmware } => {
            let image = firmware.as_deref().map(Firmware::read).transpose()?;
            if let (Some(image), false) = (&image, blob.is_empty()) {
                crate::fit::check(image, blob)?;
            }
            let transport = SerialPort::open(path, *baud)?;
            let (sizes, board) = image.map_or((None, None), |i| (Some(i.sizes), i.board));
            let description = format!("serial port {}", path.display());
            Ok((Box::new(transport), Opened { sizes, board, description }))
        }
    }
}

/// Starts `device` with the blob (`blob_path` on disk, `blob` its bytes, 4-byte aligned) in
/// its model partition and runs `session` against it; the device is stopped afterwards.
/// (A serial board must already hold the blob.)
pub fn with_device<R>(
    device: &Device,
    blob_path: &Path,
    blob: &[u8],
    timeout: Duration,
    session: impl FnOnce(&mut AnyClient<'_>) -> Result<R>,
) -> Result<(R, Opened)> {
    match device {
        Device::InProcess => {
            let words = sfp_core::Model::from_blob(blob).map(|m| m.arena_len()).unwrap_or(0);
            // The policy's arena and, after it, the frame buffer (as on a board).
            let words = words + IN_PROCESS_FRAME_BYTES / 4;
            let loaded = sfp_link::load(blob, words);
            let mut arena = vec![0.0f32; words];
            let mut transport = InProcess::new(loaded.as_ref().map_err(|f| *f), &mut arena);
            let mut client = Client::new(&mut transport as &mut dyn Transport, timeout)?;
            let opened = Opened { sizes: None, board: None, description: "in-process device loop".into() };
            Ok((session(&mut client)?, opened))
        }
        Device::Qemu { .. } | Device::Serial { .. } => {
            let (mut transport, opened) = open_transport(device, blob_path, blob)?;
            let mut client = Client::new(&mut *transport as &mut dyn Transport, timeout)?;
            Ok((session(&mut client)?, opened))
        }
    }
}
