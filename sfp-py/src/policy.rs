//! `sfp.Policy`: `sfp_core::Policy` owned by a Python object.
//!
//! `sfp_core::Policy` borrows its model, which borrows the tensors it was repacked into
//! (`Model::packed`: the host's fastest kernels, bit-identical), and its arena: a Python
//! object must own all four. They are heap allocations made here, never moved or
//! touched otherwise while the policy lives, and freed in `Drop` after the policy. That is
//! the only `unsafe` of the package.
#![allow(unsafe_code)]

use pyo3::prelude::*;
use sfp_core::{GaussianNoise, Model};

use crate::blob::Blob;
use crate::errors::core_error;

/// A policy on the host runtime, with the Gaussian noise the firmware uses (seeded per episode
/// by `reset(seed)`, so the same seed gives the device's actions).
#[pyclass(module = "sfp._native", unsendable)]
pub struct Policy {
    /// `None` only while dropping (it must go before what it borrows).
    policy: Option<sfp_core::Policy<'static, 'static>>,
    noise: GaussianNoise,
    action: Vec<f32>,
    model: *mut Model<'static>,
    arena: *mut [f32],
    /// The blob's tensors, repacked for the host's kernels.
    words: *mut [f32],
}

impl Policy {
    fn policy(&mut self) -> &mut sfp_core::Policy<'static, 'static> {
        self.policy.as_mut().expect("present until drop")
    }

    fn model(&self) -> &Model<'static> {
        // SAFETY: `model` is live from construction until `Drop` (see the module doc).
        unsafe { &*self.model }
    }
}

#[pymethods]
impl Policy {
    /// A policy over a copy of `blob`'s bytes, reset with `seed`.
    #[new]
    #[pyo3(signature = (blob, seed = 0))]
    fn new(blob: &Blob, seed: u64) -> PyResult<Self> {
        let loaded = Model::from_blob(blob.bytes.as_bytes()).map_err(core_error)?;
        let words = Box::into_raw(vec![0.0f32; loaded.packed_words()].into_boxed_slice());
        // SAFETY: `words` was just allocated and lives until `Drop` frees it (or below, on error).
        let model = match loaded.packed(unsafe { &mut *words }) {
            Ok(model) => Box::into_raw(Box::new(model)),
            Err(e) => {
                // SAFETY: nothing borrows `words` any more.
                drop(unsafe { Box::from_raw(words) });
                return Err(core_error(e));
            }
        };
        // SAFETY: `model` was just allocated; read-only from now on.
        let arena_words = unsafe { (*model).arena_len() };
        let arena = Box::into_raw(vec![0.0f32; arena_words].into_boxed_slice());
        // SAFETY: `model` and `arena` stay where they are until `Drop`, which drops the policy
        // first; nothing else touches `arena`.
        let policy = sfp_core::Policy::new(unsafe { &*model }, unsafe { &mut *arena });
        let action_dim = unsafe { (*model).config().action_dim as usize };
        let mut this = Policy {
            policy: None,
            noise: GaussianNoise::new(seed),
            action: vec![0.0; action_dim],
            model,
            arena,
            words,
        };
        // On error `this` drops here and frees the three allocations.
        this.policy = Some(policy.map_err(core_error)?);
        Ok(this)
    }

    /// Starts an episode: the next step warms the window up again, the noise is reseeded.
    fn reset(&mut self, seed: u64) {
        self.policy().reset();
        self.noise = GaussianNoise::new(seed);
    }

    /// One control step: the raw observation in, the raw action to execute now out.
    /// Errors are `sfp.InputError` (wrong length, NaN, out of range) or `sfp.PolicyFailure`.
    fn step(&mut self, observation: Vec<f32>) -> PyResult<Vec<f32>> {
        let policy = self.policy.as_mut().expect("present until drop");
        policy.step(&observation, &mut self.noise, &mut self.action).map_err(core_error)?;
        Ok(self.action.clone())
    }

    /// A camera policy's step: `frame` the camera's `[H, W, C]` bytes, `state` the raw state
    /// vector (`Policy::step_frame`).
    fn step_frame(&mut self, frame: Vec<u8>, state: Vec<f32>) -> PyResult<Vec<f32>> {
        let policy = self.policy.as_mut().expect("present until drop");
        policy.step_frame(&frame, &state, &mut self.noise, &mut self.action).map_err(core_error)?;
        Ok(self.action.clone())
    }

    /// The action window, raw, row by row in logical order (`W` rows of `action_dim`): the
    /// shifted sampler's future actions, later rows noisier.
    fn window(&self) -> Vec<Vec<f32>> {
        let policy = self.policy.as_ref().expect("present until drop");
        let model = self.model();
        let d = model.config().action_dim as usize;
        (0..model.config().window as usize)
            .map(|w| {
                let mut raw = vec![0.0; d];
                model.normalizer().unnormalize_action(policy.window_row(w), &mut raw);
                raw
            })
            .collect()
    }

    /// Network evaluations the next step will run (`W` for the warm-up, then 1).
    fn evaluations_next_step(&self) -> u32 {
        self.policy.as_ref().expect("present until drop").evaluations_next_step()
    }

    /// Control steps since the last reset.
    fn steps_taken(&self) -> u32 {
        self.policy.as_ref().expect("present until drop").steps_taken()
    }
}

impl Drop for Policy {
    fn drop(&mut self) {
        self.policy = None;
        // SAFETY: the policy, the only borrower, is gone; each pointer came from Box::into_raw
        // in `new` and is freed once.
        unsafe {
            drop(Box::from_raw(self.model));
            drop(Box::from_raw(self.arena));
            drop(Box::from_raw(self.words));
        }
    }
}
