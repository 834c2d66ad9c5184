//! The firmware in QEMU (the machine and CPU its board description names), driven over the
//! board's first UART.
//!
//! QEMU's stdin/stdout carry UART0 (`-chardev stdio`, without `-nographic`'s multiplexer,
//! which would swallow `0x01` bytes as its escape key). Semihosting, which the firmware uses
//! only for fatal messages and exit, goes to a separate log file so it can never mix with the
//! framed byte stream. `-icount shift=0` makes SysTick count instructions deterministically.
//!
//! QEMU runs in a working directory of its own, which also holds the emulator's camera files
//! (`sfp-camera-<N>.bin`, [`Transport::camera_file`]): the firmware built with semihosting
//! reads a `FrameCapture`'s frame from there in one call, because QEMU's UART moves one byte
//! per handshake between its threads (17 KB/s measured: 1.6 s for a 96 × 96 RGB frame).

use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::Instant;

use anyhow::{bail, Context, Result};

use crate::transport::{ByteReader, Silence, TimedOut, Transport};

/// How to start QEMU.
#[derive(Clone, Debug)]
pub struct QemuOptions {
    /// The `qemu-system-arm` executable.
    pub qemu: PathBuf,
    /// QEMU's `-machine`.
    pub machine: String,
    /// QEMU's `-cpu`.
    pub cpu: String,
    /// The firmware ELF.
    pub firmware: PathBuf,
    /// The blob to load into the model partition.
    pub blob: PathBuf,
    /// Base address of the model partition (the ELF's `_model_start`).
    pub partition_base: u32,
}

/// A running QEMU; killed when dropped.
pub struct Qemu {
    child: Child,
    stdin: ChildStdin,
    reader: ByteReader,
    log: PathBuf,
    /// QEMU's working directory (the log and the camera files); removed on drop.
    dir: PathBuf,
}

impl Qemu {
    /// Starts QEMU with the firmware and the blob.
    pub fn start(options: &QemuOptions) -> Result<Self> {
        let dir = std::env::temp_dir().join(format!("sfp-qemu-{}-{}", std::process::id(), unique()));
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let log = dir.join("semihosting.log");
        // QEMU runs in `dir`: the paths it is given must not depend on the working directory.
        let absolute = |p: &PathBuf| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
        let qemu = if options.qemu.components().count() > 1 { absolute(&options.qemu) } else { options.qemu.clone() };
        let (firmware, blob) = (absolute(&options.firmware), absolute(&options.blob));
        let mut child = Command::new(&qemu)
            .current_dir(&dir)
            .args(["-machine", &options.machine, "-cpu", &options.cpu, "-display", "none", "-monitor", "none"])
            .args(["-icount", "shift=0"])
            .args(["-chardev", "stdio,id=uart0,signal=off", "-serial", "chardev:uart0"])
            .arg("-chardev")
            .arg(format!("file,id=semihosting,path={}", log.display()))
            .args(["-semihosting-config", "enable=on,target=native,chardev=semihosting"])
            .arg("-kernel")
            .arg(&firmware)
            .arg("-device")
            .arg(format!("loader,file={},addr={:#x},force-raw=on", blob.display(), options.partition_base))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {}", options.qemu.display()))?;
        let stdin = child.stdin.take().context("QEMU stdin")?;
        let stdout = child.stdout.take().context("QEMU stdout")?;
        Ok(Self { child, stdin, reader: ByteReader::spawn(stdout), log, dir })
    }

    /// What the firmware printed through semihosting (fatal messages only).
    pub fn semihosting_log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn exited(&mut self) -> String {
        let status = match self.child.wait() {
            Ok(s) => s.to_string(),
            Err(e) => e.to_string(),
        };
        let log = self.semihosting_log();
        format!("QEMU exited ({status}); firmware said: {}", if log.is_empty() { "nothing" } else { log.trim() })
    }
}

fn unique() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

impl Transport for Qemu {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        use std::io::Write;
        if let Err(e) = self.stdin.write_all(bytes).and_then(|()| self.stdin.flush()) {
            bail!("cannot write to QEMU ({e}): {}", self.exited());
        }
        Ok(())
    }

    fn recv(&mut self, deadline: Instant) -> Result<u8> {
        match self.reader.next(deadline) {
            Ok(b) => Ok(b),
            Err(Silence::Timeout) => {
                Err(anyhow::Error::new(TimedOut).context("no reply from the firmware before the deadline"))
            }
            Err(Silence::Closed) => bail!("{}", self.exited()),
        }
    }

    fn camera_file(&self, camera: u8) -> Option<PathBuf> {
        // The firmware's name (`sfp-firmware`'s semihosting camera): one digit per camera.
        (camera < 10).then(|| self.dir.join(format!("sfp-camera-{camera}.bin")))
    }
}

impl Drop for Qemu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
