//! `sfp.Device`: a policy on the emulated MCU (the firmware in QEMU) or on a board over a
//! serial port, through the same client `sfp-eval` and `sfp-harness` use.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use sfp_harness::{open, Device as DeviceKind, OwnedClient};

use crate::blob::Blob;
use crate::errors::{device_error, input_error};

/// An open device; closed (QEMU stopped, the port released) by `close()` or when collected.
#[pyclass(module = "sfp._native", unsendable)]
pub struct Device {
    client: Option<OwnedClient>,
    description: String,
    /// Observations sent since the last reset (the protocol's step index).
    k: u32,
    last_evaluations: u32,
    last_instructions: u64,
    /// The blob file QEMU was started with (removed on close).
    blob_file: Option<PathBuf>,
}

impl Device {
    fn client(&mut self) -> PyResult<&mut OwnedClient> {
        self.client.as_mut().ok_or_else(|| device_error("the device is closed"))
    }
}

fn timeout(seconds: f64) -> PyResult<Duration> {
    Duration::try_from_secs_f64(seconds).map_err(|_| {
        pyo3::exceptions::PyValueError::new_err(format!("timeout must be positive seconds, not {seconds}"))
    })
}

#[pymethods]
impl Device {
    /// Starts `firmware` (an ELF from `firmware-sim/build-firmware`) in QEMU on the machine its
    /// board description names, with `blob` in its model partition.
    #[staticmethod]
    #[pyo3(signature = (firmware, blob, qemu = PathBuf::from("qemu-system-arm"), timeout_s = 30.0))]
    fn qemu(firmware: PathBuf, blob: &Blob, qemu: PathBuf, timeout_s: f64) -> PyResult<Self> {
        static OPENED: AtomicU64 = AtomicU64::new(0);
        let n = OPENED.fetch_add(1, Ordering::Relaxed);
        let blob_file = std::env::temp_dir().join(format!("sfp-py-{}-{n}.sfp", std::process::id()));
        std::fs::write(&blob_file, blob.bytes.as_bytes())?;
        let kind = DeviceKind::Qemu { qemu, firmware };
        match open(&kind, &blob_file, blob.bytes.as_bytes(), timeout(timeout_s)?) {
            Ok((client, opened)) => Ok(Device {
                client: Some(client),
                description: opened.description,
                k: 0,
                last_evaluations: 0,
                last_instructions: 0,
                blob_file: Some(blob_file),
            }),
            Err(e) => {
                let _ = std::fs::remove_file(&blob_file);
                Err(device_error(e))
            }
        }
    }

    /// A board on serial port `port`, already flashed with the firmware and a blob
    /// (`firmware-sim/flash`).
    #[staticmethod]
    #[pyo3(signature = (port, baud = 115_200, timeout_s = 5.0))]
    fn serial(port: PathBuf, baud: u32, timeout_s: f64) -> PyResult<Self> {
        let kind = DeviceKind::Serial { path: port.clone(), baud, firmware: None };
        let (client, opened) = open(&kind, &port, &[], timeout(timeout_s)?).map_err(device_error)?;
        Ok(Device {
            client: Some(client),
            description: opened.description,
            k: 0,
            last_evaluations: 0,
            last_instructions: 0,
            blob_file: None,
        })
    }

    /// Starts an episode (the device reseeds its noise with `seed`, as `Policy.reset` does);
    /// returns what the device says it runs.
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyDict>> {
        let info = self.client()?.reset(seed).map_err(device_error)?;
        self.k = 0;
        let d = PyDict::new(py);
        d.set_item("protocol_version", info.protocol_version)?;
        d.set_item("format_version", info.format_version)?;
        d.set_item("precision", info.precision)?;
        d.set_item("action_dim", info.config.action_dim)?;
        d.set_item("obs_dim", info.config.obs_dim)?;
        d.set_item("window", info.config.window)?;
        d.set_item("sampler", info.sampler)?;
        d.set_item("frame_capacity_bytes", info.frame_capacity_bytes)?;
        Ok(d)
    }

    /// Gives the device `pixels` (row-major, `width · height · bytes per pixel` bytes; `format`
    /// 0 gray, 1 RGB888, 2 RGB565) as camera `camera`'s frame of step `k` — over the link in
    /// chunks, or under QEMU through its semihosting camera file (`Client::deliver_frame`);
    /// returns the frame the device then holds.
    // The Python wrapper (`sfp.Device.send_frame`) passes the array's parts one by one.
    #[allow(clippy::too_many_arguments)]
    fn send_frame<'py>(
        &mut self,
        py: Python<'py>,
        camera: u8,
        k: u32,
        width: u16,
        height: u16,
        format: u8,
        pixels: &[u8],
    ) -> PyResult<Bound<'py, PyDict>> {
        let format = sfp_link::protocol::PixelFormat::from_code(format)
            .ok_or_else(|| input_error(format!("pixel format {format} is none of 0 gray, 1 RGB888, 2 RGB565")))?;
        let shape = sfp_link::camera::FrameShape { width, height, format };
        if shape.bytes() != pixels.len() as u64 {
            return Err(input_error(format!(
                "a {width}x{height} {format:?} frame is {} bytes, not {}",
                shape.bytes(),
                pixels.len()
            )));
        }
        let held = self.client()?.deliver_frame(camera, k, shape, pixels).map_err(device_error)?;
        let d = PyDict::new(py);
        d.set_item("camera", held.camera)?;
        d.set_item("k", held.k)?;
        d.set_item("width", held.width)?;
        d.set_item("height", held.height)?;
        d.set_item("format", held.format)?;
        d.set_item("bytes", held.bytes)?;
        d.set_item("crc", held.crc)?;
        Ok(d)
    }

    /// The step index the next `step` sends (observations since the last reset): the `k` a
    /// frame for that step carries.
    #[getter]
    fn next_k(&self) -> u32 {
        self.k
    }

    /// One control step on the device: the raw observation in, the raw action out.
    fn step(&mut self, observation: Vec<f32>) -> PyResult<Vec<f32>> {
        let k = self.k;
        let step = self.client()?.observe(k, &observation).map_err(device_error)?;
        self.k += 1;
        self.last_evaluations = step.evaluations;
        self.last_instructions = step.instructions;
        Ok(step.action)
    }

    /// Network evaluations the last step ran on the device.
    #[getter]
    fn last_evaluations(&self) -> u32 {
        self.last_evaluations
    }

    /// Instructions the device counted for the last step (0 where it counts none).
    #[getter]
    fn last_instructions(&self) -> u64 {
        self.last_instructions
    }

    /// What the device is (e.g. `QEMU mps2-an386 (cortex-m4), -icount shift=0`).
    #[getter]
    fn description(&self) -> String {
        self.description.clone()
    }

    /// Stops the device; later calls raise `sfp.DeviceError`.
    fn close(&mut self) {
        self.client = None;
        if let Some(file) = self.blob_file.take() {
            let _ = std::fs::remove_file(file);
        }
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        self.close();
    }
}
