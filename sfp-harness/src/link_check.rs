//! Link robustness on a live device: every kind of bad frame gets its `Error` reply and the
//! device goes on serving. Run against QEMU by `sfp-harness link-check` (CI) and in-process by
//! the tests, so the firmware's UART path is held to the same contract as the host build.

use anyhow::{bail, ensure, Result};
use sfp_core::ModelConfig;
use sfp_link::camera::{frame_chunks, frame_info, FrameShape};
use sfp_link::frame::{write_frame, CRC_LEN, MAX_FRAME};
use sfp_link::protocol::{
    BlobInfo, ErrorCode, FrameInfo, ModelFault, PixelFormat, Request, Response, MAX_CAMERAS, MAX_PAYLOAD,
};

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

/// Sends bad frames and bad requests, checking each reply, then takes two good steps with
/// `good_obs` (a raw observation the policy accepts, `obs_dim` values; [`good_observation`]).
/// Returns one line per check.
pub fn link_check<T: Transport>(client: &mut Client<T>, config: &ModelConfig, good_obs: &[f32]) -> Result<Vec<String>> {
    let o = config.obs_dim as usize;
    ensure!(good_obs.len() == o, "the good observation has {} values, the policy takes {o}", good_obs.len());
    let good_obs = good_obs.to_vec();
    let mut log = Vec::new();

    let r = client.request(&observation(&good_obs, 0))?;
    log.push(expect_error(r, &[ErrorCode::NotReset], "observation before reset")?);
    let gray = FrameShape { width: 4, height: 4, format: PixelFormat::Gray8 };
    let r = client.request(&Request::FrameBegin(frame_info(0, 0, gray, &[7; 16])))?;
    log.push(expect_error(r, &[ErrorCode::NotReset], "frame before reset")?);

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
    log.extend(frame_check(client, &info, 0)?);

    // The episode is intact: warm-up and one more step on the device's PRNG.
    for k in 0..2 {
        let step = client.observe(k, &good_obs)?;
        ensure!(step.action.iter().all(|v| v.is_finite()), "non-finite action");
        log.push(format!("step {k}: {} evaluations, action {:?}", step.evaluations, step.action));
    }
    // A frame for the step now due (k = 2), through the client's own chunking.
    let shape = FrameShape { width: 96, height: 96, format: PixelFormat::Gray8 };
    let held = client.send_frame(1, 2, shape, &pattern(shape.bytes() as usize, 5))?;
    log.push(format!("frame: camera 1, k 2, 96x96 gray held ({} bytes, crc {:#010x})", held.bytes, held.crc));
    let stats = client.stats()?;
    log.push(format!("stats: {} steps, stack peak {} bytes", stats.steps, stats.stack.peak));
    Ok(log)
}

/// Deterministic frame bytes.
fn pattern(len: usize, seed: u32) -> Vec<u8> {
    (0..len as u32).map(|i| (i.wrapping_mul(2_654_435_761).wrapping_add(seed) >> 13) as u8).collect()
}

fn expect_awaiting(reply: Response, camera: u8, seq: u32, what: &str) -> Result<()> {
    match reply {
        Response::FrameAwaiting { camera: c, seq: s, .. } if (c, s) == (camera, seq) => Ok(()),
        other => bail!("{what}: expected FrameAwaiting {{ camera {camera}, seq {seq} }}, got {other:?}"),
    }
}

/// Camera frames over the link, with the episode's next step `k` due: every bad frame header
/// and chunk is refused with its own code (and leaves the open frame as it was: the right chunk
/// is taken after each refusal), a frame as large as a 96 × 96 RGB image is assembled and held,
/// and one that does not fit names the room the device has.
pub fn frame_check<T: Transport>(client: &mut Client<T>, info: &BlobInfo, k: u32) -> Result<Vec<String>> {
    let mut log = Vec::new();
    let capacity = info.frame_capacity_bytes;
    log.push(format!("frame buffer: {capacity} bytes"));
    let gray = FrameShape { width: 4, height: 4, format: PixelFormat::Gray8 };
    let small = frame_info(0, k, gray, &[7; 16]);
    let cases: [(FrameInfo, ErrorCode, &str); 5] = [
        (FrameInfo { k: k + 1, ..small }, ErrorCode::OutOfOrder, "frame for a later step"),
        (FrameInfo { camera: MAX_CAMERAS as u8, ..small }, ErrorCode::FrameCamera, "frame of an unknown camera"),
        (FrameInfo { format: 9, ..small }, ErrorCode::FrameFormat, "frame of an unknown pixel format"),
        (FrameInfo { bytes: 15, ..small }, ErrorCode::FrameShape, "frame bytes not width x height"),
        (
            FrameInfo { width: u16::MAX, height: u16::MAX, bytes: u16::MAX as u32 * u16::MAX as u32, ..small },
            ErrorCode::FrameTooLarge,
            "frame larger than the frame buffer",
        ),
    ];
    for (bad, code, what) in cases {
        let r = client.request(&Request::FrameBegin(bad))?;
        if code == ErrorCode::FrameTooLarge {
            ensure!(
                r == Response::Error { code, detail: capacity },
                "{what}: expected Error {{ FrameTooLarge, {capacity} }}, got {r:?}"
            );
        }
        log.push(expect_error(r, &[code], what)?);
    }
    let r = client.request(&Request::FrameChunk { camera: 0, seq: 0, bytes: [1u8].into_iter().collect() })?;
    log.push(expect_error(r, &[ErrorCode::NoFrameOpen], "chunk with no frame open")?);

    // An RGB888 frame (the size of a 96 x 96 camera image where the buffer has room for it,
    // else a smaller one), its chunks sent with refusals in between.
    let side = if capacity >= 96 * 96 * 3 { 96 } else { 32 };
    let rgb = FrameShape { width: side, height: side, format: PixelFormat::Rgb888 };
    let pixels = pattern(rgb.bytes() as usize, 1);
    let header = frame_info(0, k, rgb, &pixels);
    // Chunks of 1000 bytes: the last one is short, so one byte more still fits a chunk.
    let chunks: Vec<Request> = frame_chunks(0, &pixels, 1000).collect();
    expect_awaiting(client.request(&Request::FrameBegin(header))?, 0, 0, "frame begin")?;
    let r = client.request(&chunks[1])?;
    log.push(expect_error(r, &[ErrorCode::FrameSequence], "chunk 1 before chunk 0")?);
    let r = client.request(&Request::FrameChunk { camera: 1, seq: 0, bytes: [1u8].into_iter().collect() })?;
    log.push(expect_error(r, &[ErrorCode::FrameCamera], "chunk of another camera")?);
    let r = client.request(&Request::FrameChunk { camera: 0, seq: 0, bytes: Default::default() })?;
    log.push(expect_error(r, &[ErrorCode::FrameChunkSize], "empty chunk")?);
    let n = chunks.len();
    for (i, chunk) in chunks.iter().enumerate().take(n - 1) {
        expect_awaiting(client.request(chunk)?, 0, i as u32 + 1, "frame chunk")?;
    }
    let r = client.request(&chunks[0])?;
    log.push(expect_error(r, &[ErrorCode::FrameSequence], "chunk 0 again")?);
    let Request::FrameChunk { bytes: last, .. } = &chunks[n - 1] else { bail!("not a chunk") };
    let mut longer = last.clone();
    longer.push(0).map_err(|_| anyhow::anyhow!("the last chunk is full"))?;
    let r = client.request(&Request::FrameChunk { camera: 0, seq: n as u32 - 1, bytes: longer })?;
    log.push(expect_error(r, &[ErrorCode::FrameChunkSize], "last chunk one byte too long")?);
    let mut flipped = last.clone();
    flipped[0] ^= 0x01;
    let r = client.request(&Request::FrameChunk { camera: 0, seq: n as u32 - 1, bytes: flipped })?;
    log.push(expect_error(r, &[ErrorCode::FrameChecksum], "frame with one bit flipped")?);
    match client.request(&chunks[n - 1])? {
        Response::FrameHeld(held) if held == header => log.push(format!(
            "frame: camera 0, k {k}, {side}x{side} RGB888 held after the refusals ({} bytes in {n} chunks)",
            held.bytes
        )),
        other => bail!("frame's last chunk: expected FrameHeld({header:?}), got {other:?}"),
    }
    Ok(log)
}

/// A raw observation well inside `model`'s observation range: normalised values of ±0.1
/// (`sin` of the index), whatever the units of the policy's observations.
pub fn good_observation(model: &sfp_core::Model<'_>) -> Vec<f32> {
    let o = model.config().obs_dim as usize;
    let normalised: Vec<f32> = (0..o).map(|i| 0.1 * (i as f32).sin()).collect();
    let mut raw = vec![0.0; o];
    model.normalizer().unnormalize_obs(&normalised, &mut raw);
    raw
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
    let good = good_observation(&model);
    let (mut log, _) = with_device(device, blob_path, blob.as_bytes(), timeout, |c| link_check(c, &config, &good))?;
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
