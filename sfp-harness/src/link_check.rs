//! Link robustness on a live device: every kind of bad frame gets its `Error` reply and the
//! device goes on serving. Run against QEMU by `sfp-harness link-check` (CI) and in-process by
//! the tests, so the firmware's UART path is held to the same contract as the host build.

use anyhow::{bail, ensure, Result};
use sfp_core::ModelConfig;
use sfp_link::frame::{write_frame, CRC_LEN, MAX_FRAME};
use sfp_link::protocol::{ErrorCode, ModelFault, Request, Response, MAX_PAYLOAD};

use crate::client::Client;
use crate::transport::Transport;

fn frame(request: &Request) -> Vec<u8> {
    let mut out = Vec::new();
    // Requests built here always fit (the protocol tests check the maxima).
    let _ = write_frame(request, &mut [0u8; MAX_PAYLOAD + CRC_LEN], |b| out.push(b));
    out
}

fn expect_error(reply: Response, codes: &[ErrorCode], what: &str) -> Result<String> {
    match reply {
        Response::Error { code, detail } if codes.contains(&code) => {
            Ok(format!("{what}: Error {{ {code:?}, {detail} }}"))
        }
        other => bail!("{what}: expected an error {codes:?}, got {other:?}"),
    }
}

fn observation(values: &[f32], k: u32) -> Request {
    Request::Observation { k, values: values.iter().copied().collect() }
}

/// Sends bad frames and bad requests, checking each reply, then takes two good steps.
/// Returns one line per check.
pub fn link_check<T: Transport>(client: &mut Client<T>, config: &ModelConfig) -> Result<Vec<String>> {
    let o = config.obs_dim as usize;
    let good_obs: Vec<f32> = (0..o).map(|i| (i as f32 * 0.1).sin()).collect();
    let mut log = Vec::new();

    let r = client.request(&observation(&good_obs, 0))?;
    log.push(expect_error(r, &[ErrorCode::NotReset], "observation before reset")?);

    // A flood with no delimiter, three receive buffers long, then the delimiter.
    let mut flood: Vec<u8> = (0..MAX_FRAME * 3).map(|i| (i % 251 + 1) as u8).collect();
    flood.push(0);
    log.push(expect_error(client.send_raw(&flood, "flood")?, &[ErrorCode::Oversized], "oversized flood")?);

    let garbage = [0x13, 0x37, 0xc0, 0xde, 0x00];
    let r = client.send_raw(&garbage, "garbage")?;
    log.push(expect_error(r, &[ErrorCode::Framing, ErrorCode::Checksum], "short garbage")?);

    let mut corrupted = frame(&Request::Reset { seed: 5 });
    corrupted[1] ^= 0x20;
    let r = client.send_raw(&corrupted, "corrupted frame")?;
    log.push(expect_error(r, &[ErrorCode::Checksum, ErrorCode::Framing], "corrupted frame")?);

    // An intact frame whose payload is no request (unknown variant tag 200).
    let mut alien = Vec::new();
    let _ = write_frame(&(200u8, 1u8), &mut [0u8; MAX_PAYLOAD + CRC_LEN], |b| alien.push(b));
    log.push(expect_error(client.send_raw(&alien, "unknown request")?, &[ErrorCode::Decode], "unknown request")?);

    let info = client.reset(1)?;
    ensure!(info.config == *config, "device runs another policy");
    log.push(format!("reset: Ready (blob {} bytes, {} arena words)", info.blob_bytes, info.arena_words));

    let r = client.request(&observation(&good_obs, 3))?;
    log.push(expect_error(r, &[ErrorCode::OutOfOrder], "observation k=3 first")?);
    let r = client.request(&observation(&good_obs[..o - 1], 0))?;
    log.push(expect_error(r, &[ErrorCode::ObservationLength], "short observation")?);
    let mut nan = good_obs.clone();
    nan[o - 1] = f32::NAN;
    let r = client.request(&observation(&nan, 0))?;
    log.push(expect_error(r, &[ErrorCode::NonFiniteObservation], "NaN observation")?);
    if config.action_dim > 1 {
        let r = client.request(&Request::Noise { rows: [0.5f32].into_iter().collect() })?;
        log.push(expect_error(r, &[ErrorCode::NoiseShape], "partial noise row")?);
    }

    // The episode is intact: warm-up and one more step on the device's PRNG.
    for k in 0..2 {
        let step = client.observe(k, &good_obs)?;
        ensure!(step.action.iter().all(|v| v.is_finite()), "non-finite action");
        log.push(format!("step {k}: {} evaluations, action {:?}", step.evaluations, step.action));
    }
    let stats = client.stats()?;
    log.push(format!("stats: {} steps, stack peak {} bytes", stats.steps, stats.stack.peak));
    Ok(log)
}

/// Checks that a device whose partition holds a corrupted blob says so, to every request,
/// and still answers.
pub fn corrupted_blob_check<T: Transport>(client: &mut Client<T>) -> Result<Vec<String>> {
    let mut log = Vec::new();
    for request in [Request::Reset { seed: 0 }, observation(&[0.0], 0), Request::Noise { rows: Default::default() }] {
        match client.request(&request)? {
            Response::Error { code: ErrorCode::NoModel, detail } if detail == ModelFault::Checksum as u32 => {
                log.push(format!("corrupted blob, {request:?}: Error {{ NoModel, Checksum }}"));
            }
            other => bail!("corrupted blob: expected NoModel(Checksum), got {other:?}"),
        }
    }
    ensure!(matches!(client.request(&Request::Stats)?, Response::Stats(_)), "no stats without a model");
    log.push("corrupted blob, Stats: answered".into());
    Ok(log)
}

/// Runs [`link_check`] on `device` with the blob at `blob_path`, then (except on a serial
/// board, which cannot be reflashed from here) boots it again with a copy of the blob that
/// has one byte flipped and runs [`corrupted_blob_check`].
pub fn link_check_run(
    device: &crate::device::Device,
    blob_path: &std::path::Path,
    timeout: std::time::Duration,
) -> Result<Vec<String>> {
    use crate::device::{with_device, Device};
    let blob = sfp_export::AlignedBytes::read(blob_path)?;
    let model = sfp_core::Model::from_blob(blob.as_bytes())?;
    let config = *model.config();
    let (mut log, _) = with_device(device, blob_path, blob.as_bytes(), timeout, |c| link_check(c, &config))?;
    if matches!(device, Device::Serial { .. }) {
        return Ok(log);
    }
    let mut bytes = blob.as_bytes().to_vec();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x01;
    let corrupted = std::env::temp_dir().join(format!("sfp-link-check-{}.sfp", std::process::id()));
    std::fs::write(&corrupted, &bytes)?;
    let aligned = sfp_export::AlignedBytes::new(&bytes);
    // The closure is needed: the client's lifetime is chosen inside `with_device`, which a
    // generic fn item named directly cannot follow.
    #[allow(clippy::redundant_closure)]
    let result = with_device(device, &corrupted, aligned.as_bytes(), timeout, |c| corrupted_blob_check(c));
    let _ = std::fs::remove_file(&corrupted);
    log.extend(result?.0);
    Ok(log)
}
