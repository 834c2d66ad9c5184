//! The host end of the link: typed requests over any [`Transport`].

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use sfp_link::camera::{frame_chunks, frame_info, FrameShape};
use sfp_link::frame::{decode, write_frame, EncodeBuffer, FrameDecoder, CRC_LEN};
use sfp_link::protocol::{
    BlobInfo, DeviceStats, ErrorCode, FrameInfo, ModelFault, Request, Response, MAX_CHUNK_BYTES, MAX_NOISE_VALUES,
    MAX_PAYLOAD,
};

use crate::transport::Transport;

/// How long [`Client::sync`] waits for an answer before it probes again.
pub const SYNC_RETRY: Duration = Duration::from_millis(500);

/// One control step as the device answered it.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The raw action.
    pub action: Vec<f32>,
    /// Network evaluations the step ran (`W` for the warm-up).
    pub evaluations: u32,
    /// Instructions the device measured for the step (0 where it measures nothing).
    pub instructions: u64,
}

/// Sends requests and waits for their replies, one at a time.
pub struct Client<T> {
    transport: T,
    rx: FrameDecoder,
    scratch: EncodeBuffer,
    timeout: Duration,
}

/// A readable description of an error reply.
pub fn describe(code: ErrorCode, detail: u32) -> String {
    match code {
        ErrorCode::NoModel => match ModelFault::from_code(detail) {
            Some(ModelFault::ArenaTooSmall) => "the device has no usable model: ArenaTooSmall (the policy's arena \
                 needs more RAM than the firmware's arena region has; `sfp-export inspect BLOB` prints the blob's \
                 need and each board's room; fix: int8 instead of f32, smaller down_dims or window, or a board \
                 with more RAM)"
                .to_string(),
            Some(fault) => format!("the device has no usable model: {fault:?}"),
            None => format!("the device has no usable model (fault {detail})"),
        },
        ErrorCode::OutOfOrder => {
            format!("observation (or frame) out of order: the device expected k = {detail}")
        }
        ErrorCode::ObservationLength => format!("observation length wrong: the device expects {detail} values"),
        ErrorCode::FrameTooLarge => format!(
            "frame too large: the device's frame buffer has {detail} bytes for it (the arena the policy leaves \
             free, less the frames other cameras hold)"
        ),
        ErrorCode::FrameShape => format!("frame size wrong: width × height × bytes per pixel is {detail}"),
        ErrorCode::FrameCamera => format!("wrong camera (detail {detail}: the number of cameras, or the open frame's)"),
        ErrorCode::FrameSequence => format!("frame chunk out of order: the device expected chunk {detail}"),
        ErrorCode::FrameChunkSize => format!("frame chunk empty or too long: the frame expects {detail} more bytes"),
        ErrorCode::FrameChecksum => format!("frame CRC mismatch: the device computed {detail:#010x}"),
        ErrorCode::NoFrame => {
            format!("no camera frame held for step {detail}: a camera policy needs one per observation")
        }
        ErrorCode::FrameMismatch => {
            format!("the held frame is not the policy's camera frame ({detail} bytes, obs_encoder's width × height × channels)")
        }
        ErrorCode::NoCameraSource => {
            format!("camera {detail} of the device delivered no frame (no camera of its own, or its file is missing)")
        }
        code => format!("device error {code:?} (detail {detail})"),
    }
}

impl<T: Transport> Client<T> {
    /// A client over `transport`; each reply must come within `timeout`.
    ///
    /// First it makes sure the device is listening ([`Client::sync`]), so a device still
    /// booting when the host starts talking — a board reset by the port opening, a UART that
    /// drops bytes until it is enabled (the STM32's does) — costs a retry, not the session.
    pub fn new(transport: T, timeout: Duration) -> Result<Self> {
        let mut client = Self { transport, rx: FrameDecoder::new(), scratch: [0; MAX_PAYLOAD + CRC_LEN], timeout };
        client.sync()?;
        Ok(client)
    }

    /// Sends `0x00` (ending whatever partial frame the device may hold: a host that died
    /// mid-frame, line noise at power-up) and a `Stats` request, every [`SYNC_RETRY`] until
    /// any reply comes, within the client's timeout. A reply to a repeated probe may follow
    /// the first; after a retry, replies keep being read and dropped until the line has been
    /// quiet for [`SYNC_RETRY`], so the next request's reply is its own.
    pub fn sync(&mut self) -> Result<()> {
        let mut probe = vec![0u8];
        write_frame(&Request::Stats, &mut self.scratch, |b| probe.push(b))
            .map_err(|e| anyhow!("cannot encode: {e:?}"))?;
        let give_up = Instant::now() + self.timeout;
        let mut probes = 0;
        loop {
            self.transport.send(&probe)?;
            probes += 1;
            let deadline = (Instant::now() + SYNC_RETRY).min(give_up);
            if self.read_frame(deadline)? {
                break;
            }
            if Instant::now() >= give_up {
                bail!("the device did not answer within {:?} ({probes} probes)", self.timeout);
            }
        }
        if probes > 1 {
            while self.read_frame(Instant::now() + SYNC_RETRY)? {}
        }
        self.rx = FrameDecoder::new();
        Ok(())
    }

    /// Reads bytes until a whole frame (good or bad) has arrived: `true`, or `false` if the
    /// deadline passed first.
    fn read_frame(&mut self, deadline: Instant) -> Result<bool> {
        loop {
            match self.transport.recv(deadline) {
                Ok(byte) => {
                    if self.rx.push(byte).is_some() {
                        return Ok(true);
                    }
                }
                Err(e) if crate::transport::is_timeout(&e) => return Ok(false),
                Err(e) => return Err(e.context("waiting for the device to answer")),
            }
        }
    }

    /// The transport.
    pub fn transport(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Sends `request` and returns the device's reply, whatever it is.
    pub fn request(&mut self, request: &Request) -> Result<Response> {
        let mut bytes = Vec::with_capacity(64);
        write_frame(request, &mut self.scratch, |b| bytes.push(b)).map_err(|e| anyhow!("cannot encode: {e:?}"))?;
        self.send_raw(&bytes, name(request))
    }

    /// Sends arbitrary bytes (which should end in a delimiter) and returns the one reply.
    pub fn send_raw(&mut self, bytes: &[u8], what: &str) -> Result<Response> {
        self.transport.send(bytes)?;
        let deadline = Instant::now() + self.timeout;
        loop {
            let byte = self.transport.recv(deadline).with_context(|| format!("waiting for the reply to {what}"))?;
            if let Some(frame) = self.rx.push(byte) {
                let payload = frame.map_err(|e| anyhow!("corrupted reply frame: {e:?}"))?;
                return decode::<Response>(payload).map_err(|e| anyhow!("undecodable reply: {e:?}"));
            }
        }
    }

    /// Starts an episode; returns what the device says about its model.
    pub fn reset(&mut self, seed: u64) -> Result<BlobInfo> {
        match self.request(&Request::Reset { seed })? {
            Response::Ready(info) if info.protocol_version != sfp_link::protocol::PROTOCOL_VERSION => bail!(
                "the device speaks link protocol {}, this host {}: rebuild and reflash the firmware",
                info.protocol_version,
                sfp_link::protocol::PROTOCOL_VERSION
            ),
            Response::Ready(info) => Ok(info),
            other => bail!("reset: {}", unexpected(other)),
        }
    }

    /// Queues injected noise (whole rows of `d` values), in as many frames as needed.
    pub fn noise(&mut self, values: &[f32], d: usize) -> Result<()> {
        let per_frame = (MAX_NOISE_VALUES / d.max(1)) * d.max(1);
        for chunk in values.chunks(per_frame.max(1)) {
            let rows = heapless::Vec::from_slice(chunk).map_err(|_| anyhow!("noise chunk too large"))?;
            match self.request(&Request::Noise { rows })? {
                Response::Queued { .. } => {}
                other => bail!("noise: {}", unexpected(other)),
            }
        }
        Ok(())
    }

    /// Sends observation `k` and returns the action.
    pub fn observe(&mut self, k: u32, observation: &[f32]) -> Result<Step> {
        let values = heapless::Vec::from_slice(observation)
            .map_err(|_| anyhow!("observation of {} values exceeds the protocol maximum", observation.len()))?;
        match self.request(&Request::Observation { k, values })? {
            Response::Action { k: got, values, evaluations, instructions } if got == k => {
                Ok(Step { action: values.to_vec(), evaluations, instructions })
            }
            other => bail!("observation {k}: {}", unexpected(other)),
        }
    }

    /// The device's resource use.
    pub fn stats(&mut self) -> Result<DeviceStats> {
        match self.request(&Request::Stats)? {
            Response::Stats(s) => Ok(s),
            other => bail!("stats: {}", unexpected(other)),
        }
    }

    /// Sends `pixels` as camera `camera`'s frame of step `k` (the `k` of the next observation):
    /// a `FrameBegin`, then chunks of [`MAX_CHUNK_BYTES`], each reply checked; returns the frame
    /// the device then holds, which is the one sent (its length and CRC).
    pub fn send_frame(&mut self, camera: u8, k: u32, shape: FrameShape, pixels: &[u8]) -> Result<FrameInfo> {
        self.send_frame_in_chunks(camera, k, shape, pixels, MAX_CHUNK_BYTES)
    }

    /// Gives the device camera `camera`'s frame of step `k` by the fastest path it has: where
    /// the transport names a camera file (QEMU's semihosting camera) the frame is written
    /// there and taken with one `FrameCapture`, else it is sent over the link
    /// ([`Client::send_frame`]). Either way the device then holds exactly `pixels` (its CRC
    /// checked), the frame the next observation of step `k` takes.
    pub fn deliver_frame(&mut self, camera: u8, k: u32, shape: FrameShape, pixels: &[u8]) -> Result<FrameInfo> {
        let Some(file) = self.transport().camera_file(camera) else {
            return self.send_frame(camera, k, shape, pixels);
        };
        let info = checked_frame_info(camera, k, shape, pixels)?;
        std::fs::write(&file, pixels).with_context(|| format!("cannot write the camera file {}", file.display()))?;
        match self.request(&Request::FrameCapture(info))? {
            Response::FrameHeld(held) if held == info => Ok(held),
            other => bail!("frame capture (camera {camera}, k {k}): {}", unexpected(other)),
        }
    }

    /// [`Client::send_frame`] in chunks of `chunk` bytes (1 to [`MAX_CHUNK_BYTES`]).
    pub fn send_frame_in_chunks(
        &mut self,
        camera: u8,
        k: u32,
        shape: FrameShape,
        pixels: &[u8],
        chunk: usize,
    ) -> Result<FrameInfo> {
        let info = checked_frame_info(camera, k, shape, pixels)?;
        match self.request(&Request::FrameBegin(info))? {
            Response::FrameAwaiting { camera: c, seq: 0, remaining } if c == camera && remaining == info.bytes => {}
            other => bail!("frame begin (camera {camera}, k {k}): {}", unexpected(other)),
        }
        let chunks = pixels.len().div_ceil(chunk.clamp(1, MAX_CHUNK_BYTES));
        for (i, request) in frame_chunks(camera, pixels, chunk).enumerate() {
            let last = i + 1 == chunks;
            match self.request(&request)? {
                Response::FrameAwaiting { camera: c, seq, .. } if !last && c == camera && seq as usize == i + 1 => {}
                Response::FrameHeld(held) if last && held == info => return Ok(held),
                other => bail!("frame chunk {i} of {chunks} (camera {camera}, k {k}): {}", unexpected(other)),
            }
        }
        bail!("frame of {} bytes: no chunk completed it", pixels.len())
    }

    /// Instructions per program layer of the device's last control step.
    pub fn profile(&mut self) -> Result<Vec<u64>> {
        match self.request(&Request::Profile)? {
            Response::Profile { layers } => Ok(layers.to_vec()),
            other => bail!("profile: {}", unexpected(other)),
        }
    }
}

/// The header of `pixels` as camera `camera`'s frame of step `k`, refused when `pixels` is not
/// one frame of `shape`.
fn checked_frame_info(camera: u8, k: u32, shape: FrameShape, pixels: &[u8]) -> Result<FrameInfo> {
    if shape.bytes() != pixels.len() as u64 {
        bail!(
            "a {}×{} {:?} frame is {} bytes, not {}",
            shape.width,
            shape.height,
            shape.format,
            shape.bytes(),
            pixels.len()
        );
    }
    Ok(frame_info(camera, k, shape, pixels))
}

fn name(request: &Request) -> &'static str {
    match request {
        Request::Reset { .. } => "Reset",
        Request::Observation { .. } => "Observation",
        Request::Noise { .. } => "Noise",
        Request::Stats => "Stats",
        Request::Profile => "Profile",
        Request::FrameBegin(_) => "FrameBegin",
        Request::FrameChunk { .. } => "FrameChunk",
        Request::FrameCapture(_) => "FrameCapture",
    }
}

fn unexpected(response: Response) -> String {
    match response {
        Response::Error { code, detail } => describe(code, detail),
        other => format!("unexpected reply {other:?}"),
    }
}

/// Everything the device said during one rollout.
#[derive(Clone, Debug)]
pub struct DeviceRollout {
    /// The `Ready` of the episode.
    pub info: BlobInfo,
    /// One entry per control step.
    pub steps: Vec<Step>,
    /// Resource use after the rollout.
    pub stats: DeviceStats,
    /// Instructions per program layer of the last step (a steady-state step when the
    /// rollout has more than one).
    pub layers: Vec<u64>,
}

impl DeviceRollout {
    /// The actions, `[T, D]` row-major.
    pub fn actions(&self) -> Vec<f32> {
        self.steps.iter().flat_map(|s| s.action.iter().copied()).collect()
    }
}
