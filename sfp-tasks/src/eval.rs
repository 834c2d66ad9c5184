//! Closed-loop evaluation of a policy on a [`Task`], and expert rollouts.

use crate::{Expert, Frame, Task, TaskError};

/// A policy run closed-loop: reset once per episode, then one action per observation.
pub trait ClosedLoopPolicy {
    /// Starts a new episode (clear observation history, reseed noise, ...).
    fn reset(&mut self, seed: u64);
    /// The action for the current observation: the state vector, and the camera's frame for a
    /// task seen through one ([`Task::frame`]).
    fn act(&mut self, obs: &[f32], frame: Option<&Frame>) -> Result<Vec<f32>, String>;
}

/// A stateless policy as a closure: observation in, action (or an error) out.
pub type PolicyFn<'a, E> = dyn FnMut(&[f32]) -> Result<Vec<f32>, E> + 'a;

/// Wraps a closure as a [`ClosedLoopPolicy`] with no per-episode state.
struct FnPolicy<'a, E> {
    f: &'a mut PolicyFn<'a, E>,
}

impl<E: std::fmt::Display> ClosedLoopPolicy for FnPolicy<'_, E> {
    fn reset(&mut self, _seed: u64) {}
    fn act(&mut self, obs: &[f32], _frame: Option<&Frame>) -> Result<Vec<f32>, String> {
        (self.f)(obs).map_err(|e| e.to_string())
    }
}

/// Errors from [`evaluate`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The policy returned an error.
    #[error("policy failed in episode {episode} at step {step}: {message}")]
    Policy {
        /// Episode index.
        episode: usize,
        /// Control step within the episode.
        step: usize,
        /// The policy's message.
        message: String,
    },
    /// The task rejected the policy's action (wrong length, not finite).
    #[error("episode {episode}: {source}")]
    Task {
        /// Episode index.
        episode: usize,
        /// The task's error.
        source: TaskError,
    },
}

/// One evaluated episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeResult {
    /// The seed the task was reset with.
    pub seed: u64,
    /// Whether it succeeded.
    pub success: bool,
    /// The task's episode score.
    pub score: f32,
    /// Control steps taken.
    pub steps: usize,
}

/// Summary of a closed-loop evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalSummary {
    /// Task name.
    pub task: String,
    /// Successes / episodes.
    pub success_rate: f64,
    /// Wilson score 95 % interval of the success rate.
    pub ci95: (f64, f64),
    /// Mean episode score.
    pub mean_score: f64,
    /// Every episode, in order.
    pub per_episode: Vec<EpisodeResult>,
}

impl std::fmt::Display for EvalSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.per_episode.len();
        let k = self.per_episode.iter().filter(|e| e.success).count();
        write!(
            f,
            "{}: success {k}/{n} = {:.3} (95% Wilson CI {:.3}–{:.3}), mean score {:.3}",
            self.task, self.success_rate, self.ci95.0, self.ci95.1, self.mean_score
        )
    }
}

/// Wilson score interval at 95 % (z = 1.959964) for `k` successes out of `n`.
///
/// ```
/// let (lo, hi) = sfp_tasks::wilson_interval(50, 50);
/// assert!(lo > 0.92 && hi == 1.0);
/// ```
pub fn wilson_interval(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n_f = n as f64;
    let p = k as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * ((p * (1.0 - p) + z * z / (4.0 * n_f)) / n_f).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Seed of episode `i` of an evaluation started from `seed`: `seed + i`, so that any single
/// episode can be replayed with `task.reset(seed + i)`.
pub fn episode_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_add(i as u64)
}

/// Runs `policy` closed-loop for `episodes` episodes (seeds `seed`, `seed + 1`, ...), each until
/// the task says done, and summarises success and score.
pub fn evaluate<T: Task + ?Sized, P: ClosedLoopPolicy + ?Sized>(
    task: &mut T,
    policy: &mut P,
    episodes: usize,
    seed: u64,
) -> Result<EvalSummary, EvalError> {
    evaluate_reporting(task, policy, episodes, seed, &mut |_| {})
}

/// [`evaluate`], calling `done` with each episode's result as it ends (a progress bar's hook).
pub fn evaluate_reporting<T: Task + ?Sized, P: ClosedLoopPolicy + ?Sized>(
    task: &mut T,
    policy: &mut P,
    episodes: usize,
    seed: u64,
    done: &mut dyn FnMut(&EpisodeResult),
) -> Result<EvalSummary, EvalError> {
    let mut per_episode = Vec::with_capacity(episodes);
    for episode in 0..episodes {
        let s = episode_seed(seed, episode);
        let mut obs = task.reset(s);
        policy.reset(s);
        while !task.done() {
            let frame = task.frame();
            let action = policy.act(&obs, frame.as_ref()).map_err(|message| EvalError::Policy {
                episode,
                step: task.steps(),
                message,
            })?;
            obs = task.step(&action).map_err(|source| EvalError::Task { episode, source })?.observation;
        }
        let result = EpisodeResult { seed: s, success: task.success(), score: task.score(), steps: task.steps() };
        done(&result);
        per_episode.push(result);
    }
    Ok(summarise(task.name(), per_episode))
}

/// [`evaluate`] for a stateless closure policy.
pub fn evaluate_fn<T: Task + ?Sized, E: std::fmt::Display>(
    task: &mut T,
    policy: &mut PolicyFn<'_, E>,
    episodes: usize,
    seed: u64,
) -> Result<EvalSummary, EvalError> {
    evaluate(task, &mut FnPolicy { f: policy }, episodes, seed)
}

/// Builds a summary from per-episode results.
pub fn summarise(task: &str, per_episode: Vec<EpisodeResult>) -> EvalSummary {
    let n = per_episode.len();
    let k = per_episode.iter().filter(|e| e.success).count();
    let mean_score = if n == 0 { 0.0 } else { per_episode.iter().map(|e| e.score as f64).sum::<f64>() / n as f64 };
    EvalSummary {
        task: task.to_string(),
        success_rate: if n == 0 { 0.0 } else { k as f64 / n as f64 },
        ci95: wilson_interval(k, n),
        mean_score,
        per_episode,
    }
}

/// One recorded expert episode: `observations[t]` is what the expert saw when it chose
/// `actions[t]` (the clamped action actually executed).
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// The seed.
    pub seed: u64,
    /// Observations, one per step.
    pub observations: Vec<Vec<f32>>,
    /// Executed actions, one per step.
    pub actions: Vec<Vec<f32>>,
    /// The camera's frames, one per step (`[H, W, C]` bytes); empty for a task without a camera.
    pub frames: Vec<Vec<u8>>,
    /// Whether the episode succeeded.
    pub success: bool,
    /// Episode score.
    pub score: f32,
}

/// Runs `expert` on `task` from `seed` until done, recording observations and executed actions.
pub fn run_expert_episode<T: Task, X: Expert<T>>(task: &mut T, expert: &mut X, seed: u64) -> Episode {
    let mut obs = task.reset(seed);
    expert.reset(task, seed);
    let (lo, hi) = task.action_bounds();
    let mut observations = Vec::new();
    let mut actions = Vec::new();
    let mut frames = Vec::new();
    while !task.done() {
        if let Some(frame) = task.frame() {
            frames.push(frame.pixels);
        }
        let raw = expert.act(task);
        let action: Vec<f32> = raw.iter().zip(lo.iter().zip(&hi)).map(|(&a, (&l, &h))| a.clamp(l, h)).collect();
        let next = task.step(&action).expect("experts emit valid actions").observation;
        observations.push(std::mem::replace(&mut obs, next));
        actions.push(action);
    }
    Episode { seed, observations, actions, frames, success: task.success(), score: task.score() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_known_values() {
        let (lo, hi) = wilson_interval(5, 10);
        assert!((lo - 0.2366).abs() < 1e-3 && (hi - 0.7634).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson_interval(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-3, "{hi}");
        assert_eq!(wilson_interval(0, 0), (0.0, 1.0));
    }
}
