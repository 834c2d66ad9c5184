//! Injected noise: rows the host sent, consumed in order by the sampler.

use heapless::Deque;
use sfp_core::{Error, NoiseSource};

use crate::protocol::NOISE_QUEUE_VALUES;

/// A FIFO of injected noise values, bounded by [`NOISE_QUEUE_VALUES`].
#[derive(Default)]
pub struct NoiseQueue {
    values: Deque<f32, NOISE_QUEUE_VALUES>,
}

impl NoiseQueue {
    /// An empty queue.
    pub const fn new() -> Self {
        Self { values: Deque::new() }
    }

    /// Values waiting.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// Whether no values are waiting.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Room left, in values.
    pub fn free(&self) -> usize {
        NOISE_QUEUE_VALUES - self.values.len()
    }

    /// Appends all of `values`, or none of them if they do not fit (returns `false`).
    pub fn extend(&mut self, values: &[f32]) -> bool {
        if values.len() > self.free() {
            return false;
        }
        for &v in values {
            // Cannot fail: room was checked above.
            let _ = self.values.push_back(v);
        }
        true
    }

    /// The next `count` values (at least that many are queued) are all usable noise
    /// ([`sfp_core::check_noise`]); checked before a step pops any of them, so a step refused
    /// for a bad value leaves the queue as it was.
    pub fn check_next(&self, count: usize) -> Result<(), Error> {
        sfp_core::check_noise(self.values.iter().take(count))
    }

    /// Drops every queued value.
    pub fn clear(&mut self) {
        self.values.clear();
    }
}

impl NoiseSource for NoiseQueue {
    /// Takes the next `out.len()` values, or none at all if fewer are queued or one of them
    /// is out of range, so a failed step leaves the queue as it was.
    fn fill(&mut self, out: &mut [f32]) -> Result<(), Error> {
        if out.len() > self.values.len() {
            return Err(Error::NoiseExhausted);
        }
        self.check_next(out.len())?;
        for v in out {
            *v = self.values.pop_front().unwrap_or(0.0);
        }
        Ok(())
    }
}
