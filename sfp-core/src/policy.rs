//! The shifted-flow sampler of docs/spec.md §3: a W-evaluation warm-up on the first observation,
//! then exactly one network evaluation per control step.

use crate::error::Buffer;
use crate::exec::{NoObserver, Observer, Time};
use crate::model::ArenaPlan;
use crate::model::Model;
use crate::noise::{check_noise, NoiseSource};
use crate::schedule::{alphas_cumprod, tau_vector, SamplerKind, DDPM_STEPS};
use crate::window::Ring;
use crate::Error;

/// The encoder over `frame` into `features`, which must come out finite. One function, not
/// inlined into each sampler's call (a state policy's firmware carries it once).
#[inline(never)]
#[cfg(feature = "camera")]
fn encode_features(
    model: &Model<'_>,
    frame: &[u8],
    scratch: &mut [f32],
    features: &mut [f32],
    observer: &mut impl Observer,
) -> Result<(), Error> {
    model.encode(frame, scratch, features, observer)?;
    if all_finite(features) {
        Ok(())
    } else {
        Err(Error::NonFiniteOutput)
    }
}

/// One observation: a state policy's vector, or a camera policy's frame and state.
#[derive(Clone, Copy)]
enum Observation<'o> {
    State(&'o [f32]),
    #[cfg(feature = "camera")]
    Frame {
        frame: &'o [u8],
        state: &'o [f32],
    },
}

/// A running policy: the window state of docs/spec.md §3 over caller-owned memory.
///
/// ```
/// # fn demo(model: &sfp_core::Model<'_>, arena: &mut [f32], obs: &[f32]) -> Result<(), sfp_core::Error> {
/// use sfp_core::{GaussianNoise, Policy};
/// let mut policy = Policy::new(model, arena)?;
/// let mut noise = GaussianNoise::new(42);
/// let mut action = [0.0f32; 2];
/// policy.step(obs, &mut noise, &mut action)?; // first call: warm-up (W evaluations)
/// policy.step(obs, &mut noise, &mut action)?; // then one evaluation per action
/// # Ok(()) }
/// ```
///
/// Bad inputs are refused before any state changes, so the caller can hold its last action and
/// retry with the next observation: a non-finite observation ([`Error::NonFiniteObservation`]),
/// one that normalises beyond ±[`OBSERVATION_LIMIT`](crate::normalizer::OBSERVATION_LIMIT)
/// ([`Error::ObservationOutOfRange`]), a
/// noise value that is non-finite or beyond ±[`NOISE_LIMIT`](crate::noise::NOISE_LIMIT)
/// ([`Error::NoiseOutOfRange`]; a recorded source keeps the value, so a retry meets it again).
/// Every step that returns `Ok` wrote a finite action; should the network ever produce a
/// non-finite value, the step returns [`Error::NonFiniteOutput`] and the next one warms up
/// again (`docs/reliability.md`).
pub struct Policy<'m, 'w> {
    model: &'m Model<'m>,
    window: Ring<'w>,
    history: Ring<'w>,
    velocity: &'w mut [f32],
    timestep: &'w mut [f32],
    global_cond: &'w mut [f32],
    scratch: &'w mut [f32],
    steps: u32,
    /// Chunked sampler: chunk rows executed since the last replan.
    chunk_position: u32,
    /// The time row of the last evaluation, whose time conditioning `scratch` still holds.
    conditioned: Option<u32>,
}

impl<'m, 'w> Policy<'m, 'w> {
    /// Lays the policy's state out in `arena` (at least [`Model::arena_len`] words).
    pub fn new(model: &'m Model<'m>, arena: &'w mut [f32]) -> Result<Self, Error> {
        let cfg = model.config();
        let plan = ArenaPlan::with_scratch(cfg, model.scratch_len());
        if arena.len() < plan.total() {
            return Err(Error::ArenaTooSmall { needed: plan.total() as u32, available: arena.len() as u32 });
        }
        let (window, rest) = arena.split_at_mut(plan.window);
        let (history, rest) = rest.split_at_mut(plan.history);
        let (velocity, rest) = rest.split_at_mut(plan.velocity);
        let (timestep, rest) = rest.split_at_mut(plan.timestep);
        let (global_cond, rest) = rest.split_at_mut(plan.global_cond);
        let scratch = &mut rest[..plan.scratch];
        Ok(Self {
            model,
            window: Ring::new(window, cfg.action_dim as usize),
            history: Ring::new(history, cfg.obs_dim as usize),
            velocity,
            timestep,
            global_cond,
            scratch,
            steps: 0,
            chunk_position: 0,
            conditioned: None,
        })
    }

    /// Forgets the episode: the next [`Policy::step`] warms up again.
    pub fn reset(&mut self) {
        self.steps = 0;
    }

    /// Control steps taken since the last reset.
    pub fn steps_taken(&self) -> u32 {
        self.steps
    }

    /// Row `w` of the action window in logical order, in the network's normalised space:
    /// position `w` of the shifted window, or chunk row `w` of the chunked sampler (for
    /// visualising what the policy intends; unnormalise with the model's normaliser).
    pub fn window_row(&self, w: usize) -> &[f32] {
        self.window.view().row(w)
    }

    /// Network evaluations the next [`Policy::step`] will run: for the shifted sampler `W`
    /// for the warm-up, then 1; for the chunked and DDIM ones their steps per plan at each
    /// replan, else 0.
    pub fn evaluations_next_step(&self) -> u32 {
        match self.model.sampler().chunking() {
            None if self.steps == 0 => self.model.config().window,
            None => 1,
            Some((execute, per_plan)) => {
                if self.steps == 0 || self.chunk_position >= execute {
                    per_plan
                } else {
                    0
                }
            }
        }
    }

    /// Takes one raw observation and writes the raw action to execute now.
    pub fn step(&mut self, observation: &[f32], noise: &mut impl NoiseSource, action: &mut [f32]) -> Result<(), Error> {
        self.step_observed(observation, noise, action, &mut NoObserver)
    }

    /// [`Policy::step`], showing the network's quantisation sites to `observer` (used by the
    /// exporter to calibrate along the sampler's own path).
    pub fn step_observed(
        &mut self,
        observation: &[f32],
        noise: &mut impl NoiseSource,
        action: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        self.step_with(Observation::State(observation), noise, action, observer)
    }

    /// A camera policy's step (docs/encoder.md): `frame` is the camera's `[H, W, C]` bytes
    /// (the blob's `obs_encoder` frame: rows top to bottom, channels interleaved, as a camera
    /// and the gymnasium/LeRobot convention deliver it), `state` the raw state vector that
    /// follows the image features. The frame is encoded once, into the observation history,
    /// so a step costs one encoder pass and the sampler's evaluations. A frame or state of the
    /// wrong length, a non-finite or out-of-range state is refused before any state changes.
    #[cfg(feature = "camera")]
    pub fn step_frame(
        &mut self,
        frame: &[u8],
        state: &[f32],
        noise: &mut impl NoiseSource,
        action: &mut [f32],
    ) -> Result<(), Error> {
        self.step_frame_observed(frame, state, noise, action, &mut NoObserver)
    }

    /// [`Policy::step_frame`], showing the encoder's and the denoiser's sites to `observer`
    /// (the exporter calibrates a camera policy along its own path).
    #[cfg(feature = "camera")]
    pub fn step_frame_observed(
        &mut self,
        frame: &[u8],
        state: &[f32],
        noise: &mut impl NoiseSource,
        action: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        self.step_with(Observation::Frame { frame, state }, noise, action, observer)
    }

    fn step_with(
        &mut self,
        observation: Observation<'_>,
        noise: &mut impl NoiseSource,
        action: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        let cfg = *self.model.config();
        let (d, o) = (cfg.action_dim as usize, cfg.normalized_obs_dim() as usize);
        let state = match (observation, &cfg.encoder) {
            (Observation::State(state), None) => state,
            #[cfg(feature = "camera")]
            (Observation::Frame { frame, state }, Some(encoder)) => {
                let (expected, found) = (encoder.frame_len() as u32, frame.len() as u32);
                if expected != found {
                    return Err(Error::BufferLength { buffer: Buffer::Frame, expected, found });
                }
                state
            }
            (_, encoder) => return Err(Error::ObservationKind { needs_frame: encoder.is_some() }),
        };
        if state.len() != o {
            return Err(Error::BufferLength {
                buffer: Buffer::Observation,
                expected: o as u32,
                found: state.len() as u32,
            });
        }
        if action.len() != d {
            return Err(Error::BufferLength { buffer: Buffer::Action, expected: d as u32, found: action.len() as u32 });
        }
        if let Some(index) = state.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFiniteObservation { index: index as u32 });
        }
        let normalizer = *self.model.normalizer();
        normalizer.check_obs(state)?;
        let row = match self.model.sampler() {
            SamplerKind::Shifted => self.shifted_step(observation, noise, observer),
            SamplerKind::Chunked { execute, euler_steps: steps } | SamplerKind::Ddim { execute, steps } => {
                self.chunk_step(observation, noise, observer, execute, steps)
            }
            SamplerKind::Streaming { execute, chunks } => {
                self.streaming_step(observation, noise, observer, execute, chunks)
            }
        };
        let row = row.inspect_err(|e| {
            if *e == Error::NonFiniteOutput {
                // The window holds a non-finite value: start it afresh at the next step.
                self.steps = 0;
            }
        })?;
        normalizer.unnormalize_action(self.window.view().row(row), action);
        if !all_finite(action) {
            self.steps = 0;
            return Err(Error::NonFiniteOutput);
        }
        self.steps = self.steps.saturating_add(1);
        Ok(())
    }

    /// docs/spec.md §3; returns the window row to execute (always 0).
    // Inlined into its one caller, the step's dispatch, as LLVM did by itself until the loader
    // grew: outlined, it and `streaming_step` (and `streaming_call`, its one callee) cost
    // netduinoplus2, with 128 KiB for code, 1.4 KB more flash than it has.
    #[inline(always)]
    fn shifted_step(
        &mut self,
        observation: Observation<'_>,
        noise: &mut impl NoiseSource,
        observer: &mut impl Observer,
    ) -> Result<usize, Error> {
        let cfg = *self.model.config();
        let (d, w_len) = (cfg.action_dim as usize, cfg.window as usize);
        let dt = 1.0 / cfg.window as f32;
        if self.steps == 0 {
            noise.fill(self.window.storage_mut())?;
            check_noise(self.window.values())?;
            self.record_observation(observation, true, observer)?;
            self.history.copy_ordered(self.global_cond);
            for i in 0..cfg.window {
                tau_vector(i, self.timestep);
                self.evaluate(i, observer)?;
                // τ^{i+1} − τ^i is 1/W for the positions already moving (w ≤ i), else 0.
                for w in 0..=(i as usize).min(w_len - 1) {
                    let v = &self.velocity[w * d..(w + 1) * d];
                    for (a, &vi) in self.window.row_mut(w).iter_mut().zip(v) {
                        *a += vi * dt;
                    }
                }
            }
        } else {
            // Draw and check the new noise row before touching any state, so a failing source
            // or a bad row leaves the policy as it was.
            noise.fill(&mut self.velocity[..d])?;
            check_noise(&self.velocity[..d])?;
            self.record_observation(observation, false, observer)?;
            self.history.copy_ordered(self.global_cond);
            // The shift: position 0 (just executed) drops out, fresh noise enters at W-1.
            let fresh = &self.velocity[..d];
            self.window.push(fresh);
            tau_vector(cfg.window - 1, self.timestep);
            self.evaluate(cfg.window - 1, observer)?;
            for w in 0..w_len {
                let v = &self.velocity[w * d..(w + 1) * d];
                for (a, &vi) in self.window.row_mut(w).iter_mut().zip(v) {
                    *a += vi * dt;
                }
            }
        }
        self.check_window()?;
        Ok(0)
    }

    /// The chunked baseline and Diffusion Policy: replan a whole chunk with `steps`
    /// evaluations every `execute` steps; returns the chunk row to execute now. Each
    /// evaluation's output updates the chunk: an Euler step (chunked), or a DDIM step with the
    /// arithmetic of `sfp_train.dp.ddim_plan`, op for op.
    fn chunk_step(
        &mut self,
        observation: Observation<'_>,
        noise: &mut impl NoiseSource,
        observer: &mut impl Observer,
        execute: u32,
        steps: u32,
    ) -> Result<usize, Error> {
        let replan = self.steps == 0 || self.chunk_position >= execute;
        if !replan {
            self.record_observation(observation, false, observer)?;
            self.chunk_position += 1;
            return Ok(self.chunk_position as usize - 1);
        }
        noise.fill(self.window.storage_mut())?;
        check_noise(self.window.values())?;
        self.record_observation(observation, self.steps == 0, observer)?;
        self.history.copy_ordered(self.global_cond);
        let sampler = self.model.sampler();
        // DDIM's schedule, once per plan (a hundred f64 cosines).
        let alphas = matches!(sampler, SamplerKind::Ddim { .. }).then(alphas_cumprod);
        let (dt, ratio) = (1.0 / steps as f32, DDPM_STEPS / steps);
        for i in 0..steps {
            sampler.time_vector(i, self.timestep);
            self.evaluate(i, observer)?;
            let chunk = self.window.storage_mut().iter_mut().zip(self.velocity.iter());
            match &alphas {
                None => {
                    for (a, &v) in chunk {
                        *a += v * dt;
                    }
                }
                Some(alphas) => {
                    let k = SamplerKind::ddim_timestep(steps, i);
                    let ab_t = alphas[k as usize];
                    let ab_prev = if k >= ratio { alphas[(k - ratio) as usize] } else { 1.0 };
                    let (a_t, b_t) = (libm::sqrtf(ab_t), libm::sqrtf(1.0 - ab_t));
                    let (a_prev, b_prev) = (libm::sqrtf(ab_prev), libm::sqrtf(1.0 - ab_prev));
                    for (a, &eps) in chunk {
                        let x0 = ((*a - b_t * eps) / a_t).clamp(-1.0, 1.0);
                        *a = a_prev * x0 + b_prev * eps;
                    }
                }
            }
        }
        self.check_window()?;
        self.chunk_position = 1;
        Ok(0)
    }

    /// Streaming Diffusion Policy (`sfp_train.sdp`): every `execute` steps a call — start or
    /// shift-and-refill the window, then `100 / chunks` evaluations, each followed by the DDPM
    /// posterior step of every position at its own level (`ddpm_step`, drawing one noise row per
    /// position); returns the window row to execute now. The call's first noise block is drawn
    /// and checked before any state changes; should a later draw fail, the window is half
    /// stepped, so the next step starts the episode's window afresh.
    #[inline(always)]
    fn streaming_step(
        &mut self,
        observation: Observation<'_>,
        noise: &mut impl NoiseSource,
        observer: &mut impl Observer,
        execute: u32,
        chunks: u32,
    ) -> Result<usize, Error> {
        let replan = self.steps == 0 || self.chunk_position >= execute;
        if !replan {
            self.record_observation(observation, false, observer)?;
            self.chunk_position += 1;
            return Ok(self.chunk_position as usize - 1);
        }
        let cfg = *self.model.config();
        let (d, w_len) = (cfg.action_dim as usize, cfg.window as usize);
        let alphas = alphas_cumprod();
        let level = |w: usize, i: u32| SamplerKind::streaming_step(execute, chunks, w as u32, i);
        if self.steps == 0 {
            // Zeros noised to each position's starting level: √(1 − ᾱ_L)·n.
            noise.fill(self.window.storage_mut())?;
            check_noise(self.window.values())?;
            for w in 0..w_len {
                let scale = libm::sqrtf(1.0 - alphas[level(w, 0) as usize]);
                for a in self.window.row_mut(w) {
                    *a *= scale;
                }
            }
        } else {
            // Pure noise refills positions (h − 1)·execute … W − 1 after the kept chunks move
            // up by one chunk (a tail beyond h·execute is dropped with the executed chunk).
            noise.fill(self.velocity)?;
            check_noise(&*self.velocity)?;
            let (execute, keep) = (execute as usize, (chunks as usize - 1) * execute as usize);
            for r in 0..keep {
                for j in 0..d {
                    let v = self.window.view().row(execute + r)[j];
                    self.window.row_mut(r)[j] = v;
                }
            }
            for r in keep..w_len {
                self.window.row_mut(r).copy_from_slice(&self.velocity[r * d..(r + 1) * d]);
            }
        }
        self.record_observation(observation, self.steps == 0, observer)?;
        self.history.copy_ordered(self.global_cond);
        let result = self.streaming_call(noise, observer, execute, chunks, &alphas);
        if result.is_err() {
            self.steps = 0;
        }
        result?;
        self.chunk_position = 1;
        Ok(0)
    }

    /// The evaluations of one streaming call over the prepared window.
    #[inline(always)]
    fn streaming_call(
        &mut self,
        noise: &mut impl NoiseSource,
        observer: &mut impl Observer,
        execute: u32,
        chunks: u32,
        alphas: &[f32; DDPM_STEPS as usize],
    ) -> Result<(), Error> {
        let cfg = *self.model.config();
        let (d, w_len) = (cfg.action_dim as usize, cfg.window as usize);
        let sampler = self.model.sampler();
        for i in 0..DDPM_STEPS / chunks {
            sampler.time_vector(i, self.timestep);
            self.evaluate(i, observer)?;
            for w in 0..w_len {
                let k = SamplerKind::streaming_step(execute, chunks, w as u32, i);
                let step = DdpmStep::new(alphas, k);
                for j in 0..d {
                    let mut z = [0.0f32];
                    noise.fill(&mut z)?;
                    check_noise(&z)?;
                    let eps = self.velocity[w * d + j];
                    let a = &mut self.window.row_mut(w)[j];
                    *a = step.apply(*a, eps, z[0]);
                }
            }
        }
        self.check_window()
    }

    /// The last line of defence: every value the window holds is finite.
    fn check_window(&self) -> Result<(), Error> {
        if all_finite(self.window.values()) {
            Ok(())
        } else {
            Err(Error::NonFiniteOutput)
        }
    }

    /// Writes the newest observation into the history: a state policy's normalised state; a
    /// camera policy's encoded frame and normalised state (`observer` sees the encoder's
    /// sites). Before the episode has H observations, the first one stands in for the missing
    /// older ones (docs/spec.md §2). Should the encoder fail (a non-finite feature), the next
    /// step warms up afresh.
    #[cfg_attr(not(feature = "camera"), allow(unused_variables))]
    fn record_observation(
        &mut self,
        observation: Observation<'_>,
        first: bool,
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        let normalizer = *self.model.normalizer();
        if first {
            // Resets the head: the newest row is then the storage's last.
            self.history.storage_mut();
        } else {
            self.history.advance();
        }
        let newest = self.history.len() - 1;
        let row = self.history.row_mut(newest);
        match observation {
            Observation::State(state) => normalizer.normalize_obs(state, row),
            #[cfg(feature = "camera")]
            Observation::Frame { frame, state } => {
                let (features, normalized) = row.split_at_mut(row.len() - state.len());
                if let Err(e) = encode_features(self.model, frame, self.scratch, features, observer) {
                    self.steps = 0;
                    return Err(e);
                }
                normalizer.normalize_obs(state, normalized);
            }
        }
        if first {
            let o = self.model.config().obs_dim as usize;
            let storage = self.history.storage_mut();
            let (older, newest) = storage.split_at_mut(storage.len() - o);
            for row in older.chunks_exact_mut(o) {
                row.copy_from_slice(newest);
            }
        }
        Ok(())
    }

    fn evaluate(&mut self, time_index: u32, observer: &mut impl Observer) -> Result<(), Error> {
        let (window, t, gc) = (self.window.view(), &*self.timestep, &*self.global_cond);
        // Only this policy writes its scratch, so it knows which row's time conditioning the
        // scratch holds: none after a failed evaluation (it may have stopped half-way).
        let time = Time::new(t, Some(time_index));
        let time = if self.conditioned == Some(time_index) { time.repeated() } else { time };
        self.conditioned = None;
        self.model.evaluate_at(window, time, gc, self.scratch, self.velocity, observer)?;
        self.conditioned = Some(time_index);
        if all_finite(self.velocity) {
            Ok(())
        } else {
            Err(Error::NonFiniteOutput)
        }
    }
}

/// diffusers' `DDPMScheduler.step` from step `k` to `k − 1` (ε-prediction, x̂₀ clipped to ±1,
/// `fixed_small` variance, noise only above step 0), with the arithmetic of
/// `sfp_train.sdp.ddpm_step` op for op.
struct DdpmStep {
    k: u32,
    sqrt_beta: f32,
    sqrt_alpha: f32,
    x0_coef: f32,
    x_coef: f32,
    sigma: f32,
}

impl DdpmStep {
    fn new(alphas: &[f32; DDPM_STEPS as usize], k: u32) -> Self {
        let ab_t = alphas[k as usize];
        let ab_prev = if k > 0 { alphas[k as usize - 1] } else { 1.0 };
        let (beta_t, beta_prev) = (1.0 - ab_t, 1.0 - ab_prev);
        let cur_alpha = ab_t / ab_prev;
        let cur_beta = 1.0 - cur_alpha;
        Self {
            k,
            sqrt_beta: libm::sqrtf(beta_t),
            sqrt_alpha: libm::sqrtf(ab_t),
            x0_coef: libm::sqrtf(ab_prev) * cur_beta / beta_t,
            x_coef: libm::sqrtf(cur_alpha) * beta_prev / beta_t,
            sigma: libm::sqrtf((beta_prev / beta_t * cur_beta).max(1e-20)),
        }
    }

    fn apply(&self, x: f32, eps: f32, z: f32) -> f32 {
        let x0 = ((x - self.sqrt_beta * eps) / self.sqrt_alpha).clamp(-1.0, 1.0);
        let mean = self.x0_coef * x0 + self.x_coef * x;
        if self.k > 0 {
            mean + self.sigma * z
        } else {
            mean
        }
    }
}

fn all_finite(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite())
}
