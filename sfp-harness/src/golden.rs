//! The golden run: drive a device through docs/spec.md §6 `roll.*` with the noise injected, and
//! compare its actions with the host library's rollout of the same blob.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use sfp_core::{Model, ModelConfig};
use sfp_export::golden::{eval_rollout, GoldenOutputs, RollInputs};
use sfp_export::{AlignedBytes, GoldenFile};
use sfp_link::camera::FrameShape;
use sfp_link::protocol::{noise_values_for_step, PixelFormat};

use crate::client::Client;
pub use crate::client::DeviceRollout;
use crate::device::{with_device, Device};
use crate::report::{compare, Comparison, Report};
use crate::transport::Transport;

/// What to run.
#[derive(Clone, Debug)]
pub struct GoldenOptions {
    /// The blob.
    pub blob: PathBuf,
    /// The golden I/O file.
    pub io: PathBuf,
    /// The device.
    pub device: Device,
    /// Longest wait for any one reply (a warm-up under emulation is the slowest).
    pub timeout: Duration,
}

/// The outcome of a golden run.
#[derive(Clone, Debug)]
pub struct GoldenRun {
    /// The policy's configuration.
    pub config: ModelConfig,
    /// What the device did.
    pub rollout: DeviceRollout,
    /// Device against the host library.
    pub vs_host: Comparison,
    /// Device against the reference `roll.action` in the I/O file, if it has one.
    pub vs_reference: Option<Comparison>,
    /// The report.
    pub report: Report,
}

impl GoldenRun {
    /// `roll.action` as safetensors, exactly as `sfp-export eval` writes it.
    pub fn output_file(&self) -> Result<Vec<u8>> {
        let outputs =
            GoldenOutputs { net_velocity: None, roll_action: Some((self.rollout.steps.len(), self.rollout.actions())) };
        Ok(outputs.to_safetensors(&self.config)?)
    }
}

/// The link's shape of a camera policy's frames (`None` for a state policy).
pub fn frame_shape(config: &ModelConfig) -> Option<FrameShape> {
    config.encoder.map(|e| {
        let format = if e.channels == 1 { PixelFormat::Gray8 } else { PixelFormat::Rgb888 };
        FrameShape { width: e.width as u16, height: e.height as u16, format }
    })
}

/// Drives one episode: `Reset`, then for each step the noise it will draw (taken in order
/// from `roll.noise`: for the shifted sampler all `W` rows for the warm-up, then row `W+k-1`)
/// and its observation, then `Stats`.
pub fn drive_rollout<T: Transport>(
    client: &mut Client<T>,
    config: &ModelConfig,
    roll: &RollInputs,
) -> Result<DeviceRollout> {
    let mut info = client.reset(0)?;
    // The link carries no observation encoder config (the blob holds it): compared without,
    // then taken from the blob, so the report names the encoder's layers.
    if info.config != (ModelConfig { encoder: None, ..*config }) {
        bail!("the device runs a different policy: {:?}, the blob file says {:?}", info.config, config);
    }
    info.config.encoder = config.encoder;
    let sampler = info.sampler_kind()?;
    let (d, o) = (config.action_dim as usize, config.normalized_obs_dim() as usize);
    // A camera policy's frame of each step, delivered before its observation (over the link,
    // or under QEMU through its semihosting camera: `Client::deliver_frame`, docs/protocol.md).
    let shape = frame_shape(config);
    let mut steps = Vec::with_capacity(roll.steps);
    let mut at = 0;
    for (k, obs) in roll.obs.chunks_exact(o).enumerate() {
        let n = noise_values_for_step(config, sampler, k as u32);
        if n > 0 {
            let rows = roll.noise.get(at..at + n).context("roll.noise is too short for this sampler")?;
            client.noise(rows, d)?;
            at += n;
        }
        if let Some(shape) = shape {
            client.deliver_frame(0, k as u32, shape, roll.frame(k))?;
        }
        steps.push(client.observe(k as u32, obs)?);
    }
    let stats = client.stats()?;
    let layers = client.profile()?;
    Ok(DeviceRollout { info, steps, stats, layers })
}

/// Runs the golden file through the device and compares.
pub fn golden_run(options: &GoldenOptions) -> Result<GoldenRun> {
    let blob = AlignedBytes::read(&options.blob)?;
    let model = Model::from_blob(blob.as_bytes()).with_context(|| format!("cannot load {}", options.blob.display()))?;
    let config = *model.config();
    let io = sfp_export::read_file(&options.io)?;
    // The noise layout is the blob's sampler's (one `[W, D]` block per replan for the chunked
    // and DDIM samplers).
    let file = GoldenFile::parse_for(&io, &config, model.sampler())?;
    let roll = file.roll.as_ref().with_context(|| format!("{} has no roll.* inputs", options.io.display()))?;
    let host = eval_rollout(&model, roll)?;

    let (rollout, opened) = with_device(&options.device, &options.blob, blob.as_bytes(), options.timeout, |client| {
        drive_rollout(client, &config, roll)
    })?;
    let actions = rollout.actions();
    let exact = rollout.info.precision != sfp_core::blob::Precision::F32 as u8;
    let vs_host = compare(&actions, &host, exact);
    let vs_reference = file.roll_action.as_ref().map(|r| compare(&actions, r, false));
    let board = opened.board.as_ref();
    let report = Report::new(&options.blob, &opened.description, board, &rollout, opened.sizes, vs_host, vs_reference);
    Ok(GoldenRun { config, rollout, vs_host, vs_reference, report })
}
