//! `reach`: a multimodal point reach around an obstacle.
//!
//! Workspace `[−1, 1]²`. A disc agent (radius 0.04) starts near the bottom
//! (`x ∈ [−0.15, 0.15)`, `y ∈ [−0.85, −0.7)`), the goal is near the top (`x ∈ [−0.15, 0.15)`,
//! `y ∈ [0.7, 0.85)`), and a box obstacle `[−0.3, 0.3] × [−0.12, 0.12]` stands between them.
//! The expert passes the obstacle on the left or on the right, 50/50 per episode (drawn from the
//! seed): the mean of the two modes drives straight into the obstacle.
//!
//! - **Action**: absolute target position `(x, y)`, clamped to `[−1, 1]²`.
//! - **Dynamics**: Push-T's agent control — 100 Hz, 10 physics steps per action, each
//!   `v += (100·(target − p) − 20·v)·dt; p += v·dt` (critically damped), the agent kept inside
//!   the workspace.
//! - **Observation** (4): agent `x, y`, goal `x, y`.
//! - **Done**: success when the agent's centre is within 0.05 of the goal after a step; failure
//!   when the agent touches the obstacle at any physics step (the episode ends at once), or after
//!   [`Reach::MAX_STEPS`] steps.
//! - **Reward**: 1 on the step that succeeds, else 0.
//! - **Score**: 1 on success; otherwise `0.5 · clamp(1 − d_best / d_start, 0, 1)` where `d` is
//!   the distance to the goal — progress made, never above 0.5.

use crate::episode::{EpisodeState, Outcome, Progress, TaskModel};
use crate::geom::{norm, point_convex_distance, rect, sub, Pt};
use crate::rng::Rng;
use crate::{Expert, Role, Shape, Snapshot};

/// Agent radius.
pub const AGENT_RADIUS: f64 = 0.04;
/// Half extents of the obstacle box, centred at the origin.
pub const OBSTACLE_HALF: [f64; 2] = [0.3, 0.12];
/// Success radius around the goal.
pub const GOAL_RADIUS: f64 = 0.05;
const DT: f64 = 0.01;
const SUBSTEPS: usize = 10;
const KP: f64 = 100.0;
const KD: f64 = 20.0;
const TASK_STREAM: u64 = 1;
const EXPERT_STREAM: u64 = 2;

/// The `reach` task (see the module docs).
#[derive(Clone, Debug)]
pub struct Reach {
    pos: Pt,
    vel: Pt,
    goal: Pt,
    collided: bool,
    episode: EpisodeState,
}

impl Default for Reach {
    fn default() -> Self {
        Self::new()
    }
}

impl Reach {
    /// Episode length limit (8 s).
    pub const MAX_STEPS: usize = 80;

    /// A task; call [`crate::Task::reset`] before stepping.
    pub fn new() -> Self {
        let mut task =
            Self { pos: [0.0; 2], vel: [0.0; 2], goal: [0.0; 2], collided: false, episode: EpisodeState::over() };
        task.start(0);
        task.episode.done = true;
        task
    }

    /// Agent position.
    pub fn agent(&self) -> Pt {
        self.pos
    }

    /// Goal position.
    pub fn goal(&self) -> Pt {
        self.goal
    }

    /// Whether the episode ended by touching the obstacle.
    pub fn collided(&self) -> bool {
        self.collided
    }

    fn obstacle() -> Vec<Pt> {
        rect(-OBSTACLE_HALF[0], -OBSTACLE_HALF[1], OBSTACLE_HALF[0], OBSTACLE_HALF[1])
    }
}

impl TaskModel for Reach {
    const NAME: &'static str = "reach";
    const OBS_DIM: usize = 4;
    const MAX_STEPS: usize = Reach::MAX_STEPS;
    const ACTION_RANGE: [f32; 2] = [-1.0, 1.0];

    fn episode(&self) -> &EpisodeState {
        &self.episode
    }
    fn episode_mut(&mut self) -> &mut EpisodeState {
        &mut self.episode
    }

    fn start(&mut self, seed: u64) {
        let mut rng = Rng::new(seed, TASK_STREAM);
        self.pos = [rng.range(-0.15, 0.15), rng.range(-0.85, -0.7)];
        self.goal = [rng.range(-0.15, 0.15), rng.range(0.7, 0.85)];
        self.vel = [0.0; 2];
        self.collided = false;
        let start = norm(sub(self.goal, self.pos));
        self.episode = EpisodeState::begin(self.pos, Progress::Distance { start, best: start });
    }

    fn advance(&mut self, target: Pt) -> Outcome {
        let obstacle = Self::obstacle();
        let bound = 1.0 - AGENT_RADIUS;
        for _ in 0..SUBSTEPS {
            for (k, &t) in target.iter().enumerate() {
                self.vel[k] += (KP * (t - self.pos[k]) - KD * self.vel[k]) * DT;
                self.pos[k] += self.vel[k] * DT;
                if self.pos[k].abs() > bound {
                    self.pos[k] = self.pos[k].clamp(-bound, bound);
                    self.vel[k] = 0.0;
                }
            }
            if point_convex_distance(self.pos, &obstacle) < AGENT_RADIUS {
                self.collided = true;
                break;
            }
        }
        let dist = norm(sub(self.goal, self.pos));
        let success = !self.collided && dist < GOAL_RADIUS;
        Outcome { success, failed: self.collided, reward: if success { 1.0 } else { 0.0 }, measure: dist }
    }

    fn observe(&self) -> Vec<f32> {
        vec![self.pos[0] as f32, self.pos[1] as f32, self.goal[0] as f32, self.goal[1] as f32]
    }

    fn draw(&self) -> Snapshot {
        let f = |p: Pt| [p[0] as f32, p[1] as f32];
        Snapshot {
            min: [-1.0, -1.0],
            max: [1.0, 1.0],
            shapes: vec![
                Shape::Polygon { points: Self::obstacle().into_iter().map(f).collect(), role: Role::Obstacle },
                Shape::Circle { center: f(self.goal), radius: GOAL_RADIUS as f32, role: Role::Goal },
                Shape::Circle { center: f(self.episode.target), radius: 0.01, role: Role::Target },
                Shape::Circle { center: f(self.pos), radius: AGENT_RADIUS as f32, role: Role::Agent },
            ],
            step: self.episode.steps,
        }
    }
}

/// Which side of the obstacle an expert episode passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// Negative x.
    Left,
    /// Positive x.
    Right,
}

/// The reach expert: waypoints `(±0.55, −0.3)`, `(±0.55, 0.3)`, then the goal, on the side drawn
/// from the seed; it targets the current waypoint and moves on within 0.1 of it.
#[derive(Clone, Debug)]
pub struct ReachExpert {
    forced: Option<Side>,
    side: Side,
    waypoints: Vec<Pt>,
    next: usize,
}

impl Default for ReachExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl ReachExpert {
    /// An expert; its side is drawn at each [`Expert::reset`].
    pub fn new() -> Self {
        Self { forced: None, side: Side::Left, waypoints: Vec::new(), next: 0 }
    }

    /// An expert that always passes on `side` (to build the mode-averaging counterexample).
    pub fn with_side(side: Side) -> Self {
        Self { forced: Some(side), ..Self::new() }
    }

    /// The side chosen for this episode.
    pub fn side(&self) -> Side {
        self.side
    }

    /// The side the expert takes in the episode of `seed` (a fair coin from the seed).
    pub fn side_for_seed(seed: u64) -> Side {
        if Rng::new(seed, EXPERT_STREAM).coin() {
            Side::Right
        } else {
            Side::Left
        }
    }
}

impl Expert<Reach> for ReachExpert {
    fn reset(&mut self, task: &Reach, seed: u64) {
        self.side = self.forced.unwrap_or_else(|| Self::side_for_seed(seed));
        let s = if self.side == Side::Right { 1.0 } else { -1.0 };
        self.waypoints = vec![[0.55 * s, -0.3], [0.55 * s, 0.3], task.goal()];
        self.next = 0;
    }

    fn act(&mut self, task: &Reach) -> Vec<f32> {
        while self.next + 1 < self.waypoints.len() && norm(sub(self.waypoints[self.next], task.agent())) < 0.1 {
            self.next += 1;
        }
        let w = self.waypoints[self.next];
        vec![w[0] as f32, w[1] as f32]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{run_expert_episode, Task};

    #[test]
    fn expert_succeeds_on_both_sides() {
        let mut task = Reach::new();
        let mut expert = ReachExpert::new();
        let mut sides = [0usize; 2];
        for seed in 0..40 {
            let ep = run_expert_episode(&mut task, &mut expert, seed);
            assert!(ep.success, "seed {seed} failed (collided: {})", task.collided());
            sides[(expert.side() == Side::Right) as usize] += 1;
        }
        assert!(sides[0] >= 10 && sides[1] >= 10, "{sides:?}");
    }

    #[test]
    fn mode_average_collides() {
        // A policy that averages the left and right experts' actions drives into the obstacle.
        let mut task = Reach::new();
        let (mut left, mut right) = (ReachExpert::with_side(Side::Left), ReachExpert::with_side(Side::Right));
        for seed in 0..10 {
            task.reset(seed);
            left.reset(&task, seed);
            right.reset(&task, seed);
            while !task.done() {
                let (a, b) = (left.act(&task), right.act(&task));
                task.step(&[(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]).unwrap();
            }
            assert!(!task.success(), "seed {seed}");
            assert!(task.score() < 0.5);
        }
    }
}
