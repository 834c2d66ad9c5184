//! The device side of the link: one [`Request`] in, one [`Response`] out.
//!
//! This is plain `no_std` code with no hardware in it: the firmware wraps it around its UART,
//! and the host harness runs the very same code in-process for fast checks without QEMU. What
//! differs between the two is only the [`Platform`] (how instructions and stack are measured).
//!
//! Every request either succeeds or leaves the episode exactly as it was and answers with an
//! [`Response::Error`]; nothing here panics or blocks.

use heapless::Vec;
use sfp_core::program::MAX_LAYERS;
use sfp_core::{GaussianNoise, NoiseSource, Policy, SamplerKind};

use crate::camera::{FrameStore, LinkCamera};
use crate::frame::{FrameError, MAX_FRAME};
use crate::noise_queue::NoiseQueue;
use crate::partition::LoadedModel;
use crate::protocol::{
    noise_values_for_step, BlobInfo, DeviceStats, ErrorCode, FrameInfo, ModelFault, Request, Response, StackUse,
    MAX_ACTION_VALUES,
};

/// What the handler needs from the machine it runs on.
pub trait Platform {
    /// A monotonic count of executed instructions (or core cycles); `0` where not measured.
    fn instructions(&mut self) -> u64;
    /// Stack use so far; all zero where not measured.
    fn stack(&mut self) -> StackUse;
    /// Fills `frame` (exactly one frame's bytes) from camera `camera` of the device itself,
    /// for [`Request::FrameCapture`]; `false` where the device has no such camera (the default)
    /// or it delivered nothing.
    fn capture(&mut self, camera: u8, frame: &mut [u8]) -> bool {
        let _ = (camera, frame);
        false
    }
}

/// A platform that measures nothing (the in-process host build).
#[derive(Clone, Copy, Debug, Default)]
pub struct Unmeasured;

impl Platform for Unmeasured {
    fn instructions(&mut self) -> u64 {
        0
    }
    fn stack(&mut self) -> StackUse {
        StackUse::default()
    }
}

/// The state of the current episode over a loaded model.
struct Episode<'m, 'w> {
    info: BlobInfo,
    sampler: SamplerKind,
    policy: Policy<'m, 'w>,
    rng: GaussianNoise,
    queue: NoiseQueue,
    /// Whether this episode takes its noise from the queue (set by the first `Noise`).
    injected: bool,
    /// The `k` the next observation must carry; `None` until the first `Reset`.
    next_k: Option<u32>,
}

// No allocator on the device: the episode lives inline, whatever the size difference.
#[allow(clippy::large_enum_variant)]
enum State<'m, 'w> {
    Loaded(Episode<'m, 'w>),
    NoModel(ModelFault),
}

/// Serves requests for one model (or reports, to every request, why there is none).
pub struct Handler<'m, 'w, P> {
    state: State<'m, 'w>,
    /// The camera frames: the arena the policy leaves free (empty without a model).
    frames: FrameStore<'w>,
    platform: P,
    steps: u32,
    /// Instructions per program layer in the last step.
    profile: Vec<u64, MAX_LAYERS>,
}

/// Counts the instructions of each layer of a step through the platform's counter.
struct LayerTimer<'p, P> {
    platform: &'p mut P,
    last: u64,
    layers: &'p mut Vec<u64, MAX_LAYERS>,
}

impl<P: Platform> sfp_core::exec::Observer for LayerTimer<'_, P> {
    #[inline(always)]
    fn observe(&mut self, _: sfp_core::program::Site, _: &[f32]) {}

    fn evaluation_begin(&mut self) {
        self.last = self.platform.instructions();
    }

    fn layer_done(&mut self, index: usize) {
        let now = self.platform.instructions();
        let spent = now.wrapping_sub(self.last);
        self.last = now;
        while self.layers.len() <= index {
            if self.layers.push(0).is_err() {
                return;
            }
        }
        self.layers[index] = self.layers[index].wrapping_add(spent);
    }
}

/// Why a request was refused: what becomes its `Error` reply (kept small, so the handler's
/// results do not carry a whole reply around).
#[derive(Clone, Copy, Debug)]
struct Refusal {
    code: ErrorCode,
    detail: u32,
}

fn error(code: ErrorCode, detail: u32) -> Refusal {
    Refusal { code, detail }
}

impl<'m, 'w, P: Platform> Handler<'m, 'w, P> {
    /// A handler over `loaded` (the result of [`crate::partition::load`]) with `arena` as its
    /// working memory: the policy takes the first `arena_words` of it, the camera frames
    /// ([`FrameStore`]) the rest, whose size `Ready` reports (`frame_capacity_bytes`).
    pub fn new(loaded: Result<&'m LoadedModel<'m>, ModelFault>, arena: &'w mut [f32], platform: P) -> Self {
        let mut frames = FrameStore::new(&mut []);
        let state = match loaded {
            Err(fault) => State::NoModel(fault),
            Ok(loaded) => {
                let words = loaded.model.arena_len().min(arena.len());
                let (arena, rest) = arena.split_at_mut(words);
                match Policy::new(&loaded.model, arena) {
                    Err(e) => State::NoModel(ModelFault::of(&e)),
                    Ok(policy) => {
                        frames = FrameStore::new(bytemuck::cast_slice_mut(rest));
                        State::Loaded(Episode {
                            info: BlobInfo { frame_capacity_bytes: frames.capacity() as u32, ..loaded.info },
                            sampler: loaded.model.sampler(),
                            policy,
                            rng: GaussianNoise::new(0),
                            queue: NoiseQueue::new(),
                            injected: false,
                            next_k: None,
                        })
                    }
                }
            }
        };
        Self { state, frames, platform, steps: 0, profile: Vec::new() }
    }

    /// The model summary, if a model is loaded.
    pub fn info(&self) -> Option<&BlobInfo> {
        match &self.state {
            State::Loaded(e) => Some(&e.info),
            State::NoModel(_) => None,
        }
    }

    /// The frames the device holds (`None` without a model).
    pub fn frames(&self) -> Option<&FrameStore<'w>> {
        match &self.state {
            State::Loaded(_) => Some(&self.frames),
            State::NoModel(_) => None,
        }
    }

    /// Camera `camera` as the link feeds it: the [`crate::camera::CameraSource`] of the frames
    /// the host sends (`None` without a model).
    pub fn camera(&self, camera: u8) -> Option<LinkCamera<'_, 'w>> {
        self.frames().map(|f| LinkCamera::new(f, camera))
    }

    /// The platform (e.g. to read its counters).
    pub fn platform_mut(&mut self) -> &mut P {
        &mut self.platform
    }

    /// Answers one decoded request.
    pub fn handle(&mut self, request: &Request) -> Response {
        let result = match request {
            Request::Stats => Ok(self.stats()),
            Request::Reset { seed } => self.reset(*seed),
            Request::Noise { rows } => self.noise(rows),
            Request::Observation { k, values } => self.observe(*k, values),
            Request::Profile => Ok(Response::Profile { layers: self.profile.clone() }),
            Request::FrameBegin(info) => self.frame_begin(info),
            Request::FrameChunk { camera, seq, bytes } => self.frame_chunk(*camera, *seq, bytes),
            #[cfg(feature = "camera")]
            Request::FrameCapture(info) => self.frame_capture(info),
        };
        result.unwrap_or_else(|r| Response::Error { code: r.code, detail: r.detail })
    }

    fn stats(&mut self) -> Response {
        Response::Stats(DeviceStats { stack: self.platform.stack(), steps: self.steps })
    }

    /// The episode and the platform, or the `NoModel` reply.
    fn parts(&mut self) -> Result<(&mut Episode<'m, 'w>, &mut P), Refusal> {
        match &mut self.state {
            State::Loaded(episode) => Ok((episode, &mut self.platform)),
            State::NoModel(fault) => Err(error(ErrorCode::NoModel, *fault as u32)),
        }
    }

    fn reset(&mut self, seed: u64) -> Result<Response, Refusal> {
        let (episode, _) = self.parts()?;
        episode.policy.reset();
        episode.rng = GaussianNoise::new(seed);
        episode.queue.clear();
        episode.injected = false;
        episode.next_k = Some(0);
        let info = episode.info;
        self.frames.clear();
        Ok(Response::Ready(info))
    }

    // Cold: kept out of line, so the frame code is in the image once (`netduinoplus2` has little
    // flash to spare), and so the optimiser weighs the control step's path as before.
    #[cold]
    #[inline(never)]
    fn frame_begin(&mut self, info: &FrameInfo) -> Result<Response, Refusal> {
        let expected = self.parts()?.0.next_k.ok_or(error(ErrorCode::NotReset, 0))?;
        if info.k != expected {
            return Err(error(ErrorCode::OutOfOrder, expected));
        }
        self.frames.begin(info).map_err(|(code, detail)| error(code, detail))
    }

    #[cfg(feature = "camera")]
    #[cold]
    #[inline(never)]
    fn frame_capture(&mut self, info: &FrameInfo) -> Result<Response, Refusal> {
        self.frame_begin(info)?;
        let platform = &mut self.platform;
        self.frames
            .capture(info, |frame| platform.capture(info.camera, frame))
            .map_err(|(code, detail)| error(code, detail))
    }

    #[cold]
    #[inline(never)]
    fn frame_chunk(&mut self, camera: u8, seq: u32, bytes: &[u8]) -> Result<Response, Refusal> {
        if self.parts()?.0.next_k.is_none() {
            return Err(error(ErrorCode::NotReset, 0));
        }
        self.frames.chunk(camera, seq, bytes).map_err(|(code, detail)| error(code, detail))
    }

    fn noise(&mut self, rows: &[f32]) -> Result<Response, Refusal> {
        let (episode, _) = self.parts()?;
        let d = episode.info.config.action_dim;
        if episode.next_k.is_none() {
            return Err(error(ErrorCode::NotReset, 0));
        }
        if rows.len() % d as usize != 0 {
            return Err(error(ErrorCode::NoiseShape, d));
        }
        if !episode.queue.extend(rows) {
            return Err(error(ErrorCode::NoiseOverflow, episode.queue.free() as u32));
        }
        episode.injected = true;
        Ok(Response::Queued { values: episode.queue.len() as u32 })
    }

    fn observe(&mut self, k: u32, observation: &[f32]) -> Result<Response, Refusal> {
        let profile = &mut self.profile;
        let (episode, platform) = match &mut self.state {
            State::Loaded(episode) => (episode, &mut self.platform),
            State::NoModel(fault) => return Err(error(ErrorCode::NoModel, *fault as u32)),
        };
        let response = Self::step(episode, platform, profile, &self.frames, k, observation)?;
        self.steps = self.steps.saturating_add(1);
        Ok(response)
    }

    fn step(
        episode: &mut Episode<'m, 'w>,
        platform: &mut P,
        profile: &mut Vec<u64, MAX_LAYERS>,
        frames: &FrameStore<'w>,
        k: u32,
        observation: &[f32],
    ) -> Result<Response, Refusal> {
        let cfg = episode.info.config;
        let expected = episode.next_k.ok_or(error(ErrorCode::NotReset, 0))?;
        if k != expected {
            return Err(error(ErrorCode::OutOfOrder, expected));
        }
        if observation.len() != cfg.normalized_obs_dim() as usize {
            return Err(error(ErrorCode::ObservationLength, cfg.normalized_obs_dim()));
        }
        // A camera policy's frame: camera 0's, held for this very step.
        #[cfg(feature = "camera")]
        let frame = match &cfg.encoder {
            Some(encoder) => Some(camera_frame(frames, encoder, k)?),
            None => None,
        };
        #[cfg(not(feature = "camera"))]
        let _ = frames;
        let d = cfg.action_dim as usize;
        let evaluations = episode.policy.evaluations_next_step();
        let needed = noise_values_for_step(&cfg, episode.sampler, episode.policy.steps_taken());
        if episode.injected {
            // The step's whole noise checked before the policy pops any (a streaming call pops
            // value by value), so a refusal leaves the queue, like the policy, as it was.
            if episode.queue.len() < needed {
                return Err(error(ErrorCode::NoiseExhausted, needed as u32));
            }
            if let Err(sfp_core::Error::NoiseOutOfRange { index }) = episode.queue.check_next(needed) {
                return Err(error(ErrorCode::NoiseOutOfRange, index));
            }
        }
        let noise: &mut dyn NoiseSource = if episode.injected { &mut episode.queue } else { &mut episode.rng };
        let mut action = [0.0f32; MAX_ACTION_VALUES];
        let mut layers = Vec::new();
        let start = platform.instructions();
        let mut timer = LayerTimer { platform, last: start, layers: &mut layers };
        let noise = &mut DynNoise(noise);
        #[cfg(feature = "camera")]
        let result = match frame {
            Some(frame) => episode.policy.step_frame_observed(frame, observation, noise, &mut action[..d], &mut timer),
            None => episode.policy.step_observed(observation, noise, &mut action[..d], &mut timer),
        };
        #[cfg(not(feature = "camera"))]
        let result = episode.policy.step_observed(observation, noise, &mut action[..d], &mut timer);
        let instructions = timer.platform.instructions().wrapping_sub(start);
        match result {
            Ok(()) => {
                *profile = layers;
                episode.next_k = Some(k.wrapping_add(1));
                let values = Vec::from_slice(&action[..d]).unwrap_or_default();
                Ok(Response::Action { k, values, evaluations, instructions })
            }
            Err(sfp_core::Error::NonFiniteObservation { index }) => Err(error(ErrorCode::NonFiniteObservation, index)),
            Err(sfp_core::Error::ObservationOutOfRange { index, .. }) => {
                Err(error(ErrorCode::ObservationOutOfRange, index))
            }
            Err(sfp_core::Error::NoiseOutOfRange { index }) => Err(error(ErrorCode::NoiseOutOfRange, index)),
            Err(sfp_core::Error::NonFiniteOutput) => Err(error(ErrorCode::NonFiniteOutput, 0)),
            Err(sfp_core::Error::NoiseExhausted) => Err(error(ErrorCode::NoiseExhausted, needed as u32)),
            Err(e) => Err(error(ErrorCode::Runtime, ModelFault::of(&e) as u32)),
        }
    }

    /// The reply to a frame that could not be read.
    pub fn frame_error(&self, e: FrameError) -> Response {
        match e {
            FrameError::Oversized => Response::Error { code: ErrorCode::Oversized, detail: MAX_FRAME as u32 },
            FrameError::Framing | FrameError::Short => Response::Error { code: ErrorCode::Framing, detail: 0 },
            FrameError::Checksum { computed } => Response::Error { code: ErrorCode::Checksum, detail: computed },
            FrameError::Decode | FrameError::Encode => Response::Error { code: ErrorCode::Decode, detail: 0 },
        }
    }
}

/// The frame camera 0 holds for step `k`, if it is the camera policy's frame (`encoder`'s
/// width and height, `Gray8` for one channel, `Rgb888` for three: `[H, W, C]` bytes).
#[cfg(feature = "camera")]
fn camera_frame<'f>(
    frames: &'f FrameStore<'_>,
    encoder: &sfp_core::EncoderConfig,
    k: u32,
) -> Result<&'f [u8], Refusal> {
    let (info, pixels) = frames.held(0).filter(|(info, _)| info.k == k).ok_or(error(ErrorCode::NoFrame, k))?;
    let format = match encoder.channels {
        1 => Some(crate::protocol::PixelFormat::Gray8),
        3 => Some(crate::protocol::PixelFormat::Rgb888),
        _ => None,
    };
    let fits = info.pixel_format() == format
        && u32::from(info.width) == encoder.width
        && u32::from(info.height) == encoder.height
        && pixels.len() == encoder.frame_len();
    if fits {
        Ok(pixels)
    } else {
        Err(error(ErrorCode::FrameMismatch, encoder.frame_len() as u32))
    }
}

/// Lets the sampler take either noise source through one generic instantiation.
struct DynNoise<'a>(&'a mut dyn NoiseSource);

impl NoiseSource for DynNoise<'_> {
    fn fill(&mut self, out: &mut [f32]) -> Result<(), sfp_core::Error> {
        self.0.fill(out)
    }
}
