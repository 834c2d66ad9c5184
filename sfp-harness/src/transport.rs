//! Byte transports to a device: whatever carries the UART's bytes.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Instant;

use anyhow::{bail, Result};

/// A full-duplex byte stream to a device.
pub trait Transport {
    /// Sends all of `bytes`.
    fn send(&mut self, bytes: &[u8]) -> Result<()>;
    /// The next received byte, waiting no later than `deadline`.
    fn recv(&mut self, deadline: Instant) -> Result<u8>;
    /// The file the device's own camera `camera` reads its frames from, where the host can
    /// write them (QEMU's semihosting camera, [`crate::qemu`]); `None` for a device whose
    /// frames come over the link.
    fn camera_file(&self, camera: u8) -> Option<PathBuf> {
        let _ = camera;
        None
    }
}

impl<T: Transport + ?Sized> Transport for &mut T {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        (**self).send(bytes)
    }
    fn recv(&mut self, deadline: Instant) -> Result<u8> {
        (**self).recv(deadline)
    }
    fn camera_file(&self, camera: u8) -> Option<PathBuf> {
        (**self).camera_file(camera)
    }
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        (**self).send(bytes)
    }
    fn recv(&mut self, deadline: Instant) -> Result<u8> {
        (**self).recv(deadline)
    }
    fn camera_file(&self, camera: u8) -> Option<PathBuf> {
        (**self).camera_file(camera)
    }
}

/// Received bytes, read by a background thread so that a silent device becomes a timeout
/// rather than a blocked harness.
pub struct ByteReader {
    chunks: Receiver<Vec<u8>>,
    pending: std::collections::VecDeque<u8>,
}

/// The error a transport's `recv` gives when the deadline passed with nothing received
/// (wrapped in context saying which device); [`is_timeout`] tells it from a closed link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedOut;

impl std::fmt::Display for TimedOut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("no reply before the deadline")
    }
}

impl std::error::Error for TimedOut {}

/// Whether a `recv` error is a [`TimedOut`] (the device is silent, not gone).
pub fn is_timeout(e: &anyhow::Error) -> bool {
    e.downcast_ref::<TimedOut>().is_some()
}

/// What a [`ByteReader`] found when no byte came.
#[derive(Debug, PartialEq, Eq)]
pub enum Silence {
    /// Nothing arrived before the deadline.
    Timeout,
    /// The stream ended (the device process exited, the port closed).
    Closed,
}

impl ByteReader {
    /// Starts a thread that reads `source` until it ends (or, for a source with a read
    /// timeout, until this reader is dropped).
    pub fn spawn(mut source: impl Read + Send + 'static) -> Self {
        let (tx, chunks) = mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            loop {
                match source.read(&mut buf) {
                    // A read timeout is no data yet; the empty chunk finds out whether anyone
                    // still listens.
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                        if tx.send(Vec::new()).is_err() {
                            break;
                        }
                    }
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        if tx.send(buf[..n].to_vec()).is_err() {
                            break;
                        }
                    }
                }
            }
        });
        Self { chunks, pending: Default::default() }
    }

    /// The next byte, or why there is none.
    pub fn next(&mut self, deadline: Instant) -> std::result::Result<u8, Silence> {
        loop {
            if let Some(b) = self.pending.pop_front() {
                return Ok(b);
            }
            let wait = deadline.saturating_duration_since(Instant::now());
            match self.chunks.recv_timeout(wait) {
                Ok(chunk) => self.pending.extend(chunk),
                Err(RecvTimeoutError::Timeout) => return Err(Silence::Timeout),
                Err(RecvTimeoutError::Disconnected) => return Err(Silence::Closed),
            }
        }
    }
}

/// A board's serial port, opened and set up (raw, 8N1, no flow control) with the
/// `serialport` crate.
pub struct SerialPort {
    writer: Box<dyn serialport::SerialPort>,
    reader: ByteReader,
    path: String,
}

/// The baud rate the boards' firmware sets up (QEMU ignores it; a USB CDC port too).
pub const DEFAULT_BAUD: u32 = 115_200;

impl SerialPort {
    /// Opens `path` at `baud`.
    pub fn open(path: &std::path::Path, baud: u32) -> Result<Self> {
        let name = path.display().to_string();
        let port = serialport::new(&name, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            // The reader thread waits in short slices so it notices when the port closes.
            .timeout(std::time::Duration::from_millis(200))
            .open()
            .map_err(|e| anyhow::anyhow!("cannot open serial port {name}: {e}"))?;
        let reader = ByteReader::spawn(port.try_clone()?);
        Ok(Self { writer: port, reader, path: name })
    }
}

impl Transport for SerialPort {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        self.writer.write_all(bytes)?;
        Ok(self.writer.flush()?)
    }

    fn recv(&mut self, deadline: Instant) -> Result<u8> {
        match self.reader.next(deadline) {
            Ok(b) => Ok(b),
            Err(Silence::Timeout) => Err(anyhow::Error::new(TimedOut).context(format!("no reply from {}", self.path))),
            Err(Silence::Closed) => bail!("{} closed", self.path),
        }
    }
}
