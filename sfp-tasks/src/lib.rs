//! Host-side tasks for closed-loop evaluation of Shifted Flow Policies.
//!
//! Every task is a deterministic function of its seed, runs at 10 Hz control with low-dimensional
//! `f32` observations, and takes *absolute target positions* as actions (as diffusion_policy's
//! Push-T does). Each ships with a scripted expert that writes demonstrations
//! ([`demos`]) and an evaluation loop ([`evaluate`]) that runs any policy closed-loop and
//! reports success with a Wilson 95 % interval.
//!
//! - [`reach::Reach`]: a multimodal reach — the expert passes an obstacle on the left or the
//!   right, 50/50 per episode, so a policy that averages modes crashes.
//! - [`pusht::PushT`]: diffusion_policy's Push-T on the rapier2d physics engine.
//! - [`pushbox::PushBox`]: a simpler contact task (push a square to a goal position).
//! - [`pusht_image::PushTImage`]: Push-T seen through its camera ([`camera`]): a 96 × 96 RGB
//!   [`Frame`] per step beside the agent's position.
//!
//! ```
//! use sfp_tasks::{reach::Reach, Task};
//! let mut task = Reach::new();
//! let obs = task.reset(3);
//! assert_eq!(obs.len(), task.obs_dim());
//! let step = task.step(&[0.0, 0.0]).unwrap();
//! assert_eq!(step.observation.len(), task.obs_dim());
//! ```

pub mod camera;
pub mod demos;
pub mod episode;
pub mod eval;
pub mod geom;
pub mod physics;
pub mod planner;
pub mod pushbox;
pub mod pusht;
pub mod pusht_image;
pub mod reach;
pub mod rng;

pub use camera::Frame;
pub use eval::{
    evaluate, evaluate_fn, run_expert_episode, wilson_interval, ClosedLoopPolicy, Episode, EpisodeResult, EvalError,
    EvalSummary,
};

/// Control rate of every task, in Hz (one action per 0.1 s).
pub const CONTROL_HZ: u32 = 10;

/// What one control step returns.
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    /// The observation after the step.
    pub observation: Vec<f32>,
    /// The step's reward (task-specific; see each task).
    pub reward: f32,
    /// Whether the episode is over (success, failure or the step limit).
    pub done: bool,
}

/// Errors from stepping a task.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TaskError {
    /// The action had the wrong number of components.
    #[error("action has {got} components, the task takes {expected}")]
    ActionDim {
        /// Components the task takes.
        expected: usize,
        /// Components given.
        got: usize,
    },
    /// The action had a NaN or infinite component.
    #[error("action component {index} is not finite")]
    NonFiniteAction {
        /// Index of the first bad component.
        index: usize,
    },
    /// `step` was called on a finished episode (or before the first `reset`).
    #[error("the episode is over; call reset")]
    EpisodeOver,
}

/// What a shape in a [`Snapshot`] stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// The controlled agent.
    Agent,
    /// An object the agent moves (the T, the box).
    Object,
    /// Where the object or agent must go.
    Goal,
    /// Something that must not be touched.
    Obstacle,
    /// The latest commanded target position.
    Target,
}

/// A drawable shape in task coordinates.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A disc.
    Circle {
        /// Centre.
        center: [f32; 2],
        /// Radius.
        radius: f32,
        /// What it is.
        role: Role,
    },
    /// A filled simple polygon (vertex list, counter-clockwise).
    Polygon {
        /// Vertices.
        points: Vec<[f32; 2]>,
        /// What it is.
        role: Role,
    },
}

/// Everything needed to draw the current state: the workspace bounds and the shapes in it.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// Lower-left corner of the workspace.
    pub min: [f32; 2],
    /// Upper-right corner of the workspace.
    pub max: [f32; 2],
    /// Shapes, back to front.
    pub shapes: Vec<Shape>,
    /// Control steps taken this episode.
    pub step: usize,
}

/// A closed-loop control task.
///
/// Contract: [`Task::reset`] starts an episode that is a pure function of `seed` (same seed,
/// same actions ⇒ the same observations bit for bit); [`Task::step`] applies one action (an
/// absolute target position, clamped to the action bounds) for 0.1 s.
pub trait Task {
    /// Short name (`reach`, `pusht`, ...), as written into demonstration files.
    fn name(&self) -> &'static str;
    /// Observation length.
    fn obs_dim(&self) -> usize;
    /// Action length.
    fn action_dim(&self) -> usize;
    /// Control steps after which an episode ends.
    fn max_steps(&self) -> usize;
    /// Per-component lower and upper action bounds (actions are clamped into them).
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>);
    /// Starts the episode fixed by `seed`; returns the first observation.
    fn reset(&mut self, seed: u64) -> Vec<f32>;
    /// Applies one action for one control period.
    fn step(&mut self, action: &[f32]) -> Result<StepResult, TaskError>;
    /// The current observation.
    fn observation(&self) -> Vec<f32>;
    /// The episode's score so far, in `[0, 1]` (1 exactly on success for reach; best reward for
    /// Push-T).
    fn score(&self) -> f32;
    /// Whether the episode has succeeded.
    fn success(&self) -> bool;
    /// Whether the episode is over.
    fn done(&self) -> bool;
    /// Control steps taken this episode.
    fn steps(&self) -> usize;
    /// Shapes to draw the current state.
    fn snapshot(&self) -> Snapshot;
    /// The frame shape `[H, W, C]` of the task's camera; `None` for a task seen as a state
    /// vector only.
    fn camera(&self) -> Option<[usize; 3]> {
        None
    }
    /// What the camera sees now (a task with a [`Task::camera`] returns a frame of that shape
    /// after every reset and step).
    fn frame(&self) -> Option<Frame> {
        None
    }
}

/// A scripted expert for a task `T`: it sees the task's full state (privileged), not only the
/// observation.
pub trait Expert<T: ?Sized> {
    /// Called after `task.reset(seed)`, before the first action of an episode.
    fn reset(&mut self, task: &T, seed: u64);
    /// The next action.
    fn act(&mut self, task: &T) -> Vec<f32>;
}

/// Checks an action's length and finiteness, then clamps it into `[lo, hi]`.
pub(crate) fn checked_action(action: &[f32], lo: &[f32], hi: &[f32]) -> Result<Vec<f64>, TaskError> {
    if action.len() != lo.len() {
        return Err(TaskError::ActionDim { expected: lo.len(), got: action.len() });
    }
    if let Some(index) = action.iter().position(|a| !a.is_finite()) {
        return Err(TaskError::NonFiniteAction { index });
    }
    Ok(action.iter().zip(lo.iter().zip(hi)).map(|(&a, (&l, &h))| a.clamp(l, h) as f64).collect())
}

/// The tasks this crate knows by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TaskKind {
    // Plain text, no rustdoc links: clap prints these lines as the --task help.
    /// A multimodal point reach around an obstacle (the `reach` module).
    Reach,
    /// diffusion_policy's Push-T: push a T block onto its target pose (the `pusht` module).
    Pusht,
    /// Push a square block to a goal position, orientation free (the `pushbox` module).
    Pushbox,
    /// Push-T seen through its 96x96 RGB camera plus the agent's position (the `pusht_image` module).
    PushtImage,
}

impl TaskKind {
    /// Runs one expert episode of this task from `seed`.
    pub fn expert_episode(self, seed: u64) -> Episode {
        match self {
            TaskKind::Reach => run_expert_episode(&mut reach::Reach::new(), &mut reach::ReachExpert::new(), seed),
            TaskKind::Pusht => run_expert_episode(&mut pusht::PushT::new(), &mut pusht::PushTExpert::new(), seed),
            TaskKind::Pushbox => {
                run_expert_episode(&mut pushbox::PushBox::new(), &mut pushbox::PushBoxExpert::new(), seed)
            }
            TaskKind::PushtImage => {
                run_expert_episode(&mut pusht_image::PushTImage::new(), &mut pusht_image::PushTImageExpert::new(), seed)
            }
        }
    }

    /// A fresh task of this kind.
    pub fn make(self) -> Box<dyn Task> {
        match self {
            TaskKind::Reach => Box::new(reach::Reach::new()),
            TaskKind::Pusht => Box::new(pusht::PushT::new()),
            TaskKind::Pushbox => Box::new(pushbox::PushBox::new()),
            TaskKind::PushtImage => Box::new(pusht_image::PushTImage::new()),
        }
    }
}
