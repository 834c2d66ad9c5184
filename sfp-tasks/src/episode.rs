//! What every task shares: the episode's bookkeeping (steps, limit, success, done, the
//! commanded target, the progress its score is made of) and the [`Task`] implementation
//! around it. A task implements [`TaskModel`] (its start, its dynamics, its observation and
//! picture); [`Task`] follows for every `TaskModel`.

use crate::camera::Frame;
use crate::geom::Pt;
use crate::{checked_action, Snapshot, StepResult, Task, TaskError};

/// What an episode's score is made of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Progress {
    /// Reach-style: 1 on success, else `0.5 · clamp(1 − best / start, 0, 1)` of a distance.
    Distance {
        /// Distance at the start.
        start: f64,
        /// Smallest distance so far.
        best: f64,
    },
    /// Push-T-style: the best reward so far.
    Reward {
        /// Best reward so far.
        best: f64,
    },
}

/// The bookkeeping of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeState {
    /// Control steps taken.
    pub steps: usize,
    /// The latest commanded target position (the agent's start before the first step).
    pub target: Pt,
    /// Whether the episode has succeeded.
    pub success: bool,
    /// Whether the episode is over.
    pub done: bool,
    /// What the score is made of.
    pub progress: Progress,
}

/// What one control period did, as the task's dynamics report it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    /// The task is solved.
    pub success: bool,
    /// The episode failed for good (e.g. a collision).
    pub failed: bool,
    /// The step's reward.
    pub reward: f32,
    /// The progress measure: a distance for [`Progress::Distance`] (smaller is better), a
    /// reward for [`Progress::Reward`] (larger is better).
    pub measure: f64,
}

impl EpisodeState {
    /// A fresh episode with the agent at `target` (not solved, not over).
    pub fn begin(target: Pt, progress: Progress) -> Self {
        Self { steps: 0, target, success: false, done: false, progress }
    }

    /// A placeholder before the first reset: over, so `step` refuses to run.
    pub fn over() -> Self {
        Self { done: true, ..Self::begin([0.0; 2], Progress::Reward { best: 0.0 }) }
    }

    /// Records one step's `outcome`; the episode ends on success, failure or `max_steps`.
    pub fn record(&mut self, outcome: &Outcome, max_steps: usize) {
        self.steps += 1;
        match &mut self.progress {
            Progress::Distance { best, .. } => *best = best.min(outcome.measure),
            Progress::Reward { best } => *best = best.max(outcome.measure),
        }
        self.success = outcome.success;
        self.done = outcome.success || outcome.failed || self.steps >= max_steps;
    }

    /// The episode's score so far, in `[0, 1]`.
    pub fn score(&self) -> f32 {
        match self.progress {
            Progress::Distance { .. } if self.success => 1.0,
            Progress::Distance { start, best } => (0.5 * (1.0 - best / start).clamp(0.0, 1.0)) as f32,
            Progress::Reward { best } => best as f32,
        }
    }
}

/// What a task defines; its [`Task`] implementation follows. Actions are absolute 2-D target
/// positions.
pub trait TaskModel {
    /// Short name (`reach`, `pusht`, ...).
    const NAME: &'static str;
    /// Observation length.
    const OBS_DIM: usize;
    /// Control steps after which an episode ends.
    const MAX_STEPS: usize;
    /// Lower and upper bound of both action components.
    const ACTION_RANGE: [f32; 2];
    /// The camera's frame shape `[H, W, C]`, for a task seen through one.
    const CAMERA: Option<[usize; 3]> = None;

    /// The episode's bookkeeping.
    fn episode(&self) -> &EpisodeState;
    /// The episode's bookkeeping, to update.
    fn episode_mut(&mut self) -> &mut EpisodeState;
    /// Draws the start of the episode fixed by `seed` (and sets a fresh [`EpisodeState`]).
    fn start(&mut self, seed: u64);
    /// Runs one control period towards `target` (already clamped into the action range).
    fn advance(&mut self, target: Pt) -> Outcome;
    /// The current observation.
    fn observe(&self) -> Vec<f32>;
    /// Shapes to draw the current state.
    fn draw(&self) -> Snapshot;
    /// The camera's current frame, for a task seen through one.
    fn render(&self) -> Option<Frame> {
        None
    }
}

impl<T: TaskModel> Task for T {
    fn name(&self) -> &'static str {
        T::NAME
    }
    fn obs_dim(&self) -> usize {
        T::OBS_DIM
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn max_steps(&self) -> usize {
        T::MAX_STEPS
    }
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let [lo, hi] = T::ACTION_RANGE;
        (vec![lo; 2], vec![hi; 2])
    }

    fn reset(&mut self, seed: u64) -> Vec<f32> {
        self.start(seed);
        self.observe()
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult, TaskError> {
        if self.episode().done {
            return Err(TaskError::EpisodeOver);
        }
        let (lo, hi) = self.action_bounds();
        let a = checked_action(action, &lo, &hi)?;
        let target = [a[0], a[1]];
        self.episode_mut().target = target;
        let outcome = self.advance(target);
        self.episode_mut().record(&outcome, T::MAX_STEPS);
        Ok(StepResult { observation: self.observe(), reward: outcome.reward, done: self.episode().done })
    }

    fn observation(&self) -> Vec<f32> {
        self.observe()
    }
    fn score(&self) -> f32 {
        self.episode().score()
    }
    fn success(&self) -> bool {
        self.episode().success
    }
    fn done(&self) -> bool {
        self.episode().done
    }
    fn steps(&self) -> usize {
        self.episode().steps
    }
    fn snapshot(&self) -> Snapshot {
        self.draw()
    }
    fn camera(&self) -> Option<[usize; 3]> {
        T::CAMERA
    }
    fn frame(&self) -> Option<Frame> {
        self.render()
    }
}
