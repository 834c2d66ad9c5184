//! `pushbox`: a simpler contact task — push a square block to a goal position, orientation free.
//!
//! Same simulator, agent and control as [`crate::pusht`]; the block is a 50 × 50 square (mass 1,
//! friction 1, centred on its body origin). Goal: the block's centre within
//! [`GOAL_TOLERANCE`] of `(256, 256)`.
//!
//! - **Action**: absolute agent target `(x, y)` in `[0, 512]²`.
//! - **Observation** (4): block centre `(x, y)`, agent `(x, y)`.
//! - **Done**: success, or [`PushBox::MAX_STEPS`] steps.
//! - **Reward**: 1 on the step that succeeds, else 0.
//! - **Score**: 1 on success, else `0.5 · clamp(1 − d_best / d_start, 0, 1)` of the block's
//!   distance to the goal.
//! - **Reset**: agent uniform integers in `[50, 450)`, block centre in `[100, 400)`, block angle
//!   uniform in `[−π, π)`; redrawn while the block centre is within `2 · GOAL_TOLERANCE` of the goal
//!   (an episode never starts solved).

use crate::geom::{norm, rect, sub, Pose, Pt};
use crate::physics::{BlockSpec, PushSim, AGENT_RADIUS, WORKSPACE};
use crate::planner::{BlockGeometry, PushObjective, PushPlanner};
use crate::rng::Rng;
use crate::{checked_action, Expert, Role, Shape, Snapshot, StepResult, Task, TaskError};

/// Goal position of the block's centre.
pub const GOAL: Pt = [256.0, 256.0];
/// Success distance of the block's centre to the goal.
pub const GOAL_TOLERANCE: f64 = 8.0;
/// Half side of the block.
pub const HALF: f64 = 25.0;
const TASK_STREAM: u64 = 21;

fn spec() -> BlockSpec {
    let h = HALF as f32;
    BlockSpec {
        boxes: vec![[-h, -h, h, h]],
        com: [0.0, 0.0],
        mass: 1.0,
        inertia: (2.0 * h) * (2.0 * h) * 2.0 / 12.0,
        friction: 1.0,
    }
}

/// The `pushbox` task (see the module docs).
#[derive(Clone)]
pub struct PushBox {
    sim: PushSim,
    target: Pt,
    steps: usize,
    start_dist: f64,
    best_dist: f64,
    success: bool,
    done: bool,
}

impl Default for PushBox {
    fn default() -> Self {
        Self::new()
    }
}

impl PushBox {
    /// Episode step limit.
    pub const MAX_STEPS: usize = 200;

    /// A task; call [`Task::reset`] before stepping.
    pub fn new() -> Self {
        let mut task = Self {
            sim: PushSim::new(&spec(), [100.0, 100.0], Pose::new(300.0, 300.0, 0.0)),
            target: [100.0, 100.0],
            steps: 0,
            start_dist: 1.0,
            best_dist: 1.0,
            success: false,
            done: true,
        };
        task.reset(0);
        task.done = true;
        task
    }

    /// The simulator.
    pub fn sim(&self) -> &PushSim {
        &self.sim
    }

    fn dist(&self) -> f64 {
        let p = self.sim.block_pose();
        norm(sub([p.x, p.y], GOAL))
    }
}

impl Task for PushBox {
    fn name(&self) -> &'static str {
        "pushbox"
    }
    fn obs_dim(&self) -> usize {
        4
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn max_steps(&self) -> usize {
        Self::MAX_STEPS
    }
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        (vec![0.0; 2], vec![WORKSPACE; 2])
    }

    fn reset(&mut self, seed: u64) -> Vec<f32> {
        let mut rng = Rng::new(seed, TASK_STREAM);
        // Redraw (same stream, so still one start per seed) while the block would start inside
        // the goal: such an episode is over before its first step and writes an empty demo.
        let (agent, block) = loop {
            let agent = [rng.int_range(50, 450) as f64, rng.int_range(50, 450) as f64];
            let block = Pose::new(
                rng.int_range(100, 400) as f64,
                rng.int_range(100, 400) as f64,
                rng.range(-std::f64::consts::PI, std::f64::consts::PI),
            );
            if norm(sub([block.x, block.y], GOAL)) >= 2.0 * GOAL_TOLERANCE {
                break (agent, block);
            }
        };
        self.sim = PushSim::new(&spec(), agent, block);
        self.sim.physics_step([agent[0] as f32, agent[1] as f32]);
        self.target = agent;
        self.steps = 0;
        self.start_dist = self.dist().max(1e-9);
        self.best_dist = self.start_dist;
        self.success = self.start_dist < GOAL_TOLERANCE;
        self.done = self.success;
        self.observation()
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult, TaskError> {
        if self.done {
            return Err(TaskError::EpisodeOver);
        }
        let (lo, hi) = self.action_bounds();
        let a = checked_action(action, &lo, &hi)?;
        self.target = [a[0], a[1]];
        self.sim.control_step([a[0] as f32, a[1] as f32]);
        self.steps += 1;
        let d = self.dist();
        self.best_dist = self.best_dist.min(d);
        self.success = d < GOAL_TOLERANCE;
        self.done = self.success || self.steps >= Self::MAX_STEPS;
        let reward = if self.success { 1.0 } else { 0.0 };
        Ok(StepResult { observation: self.observation(), reward, done: self.done })
    }

    fn observation(&self) -> Vec<f32> {
        let p = self.sim.block_pose();
        let a = self.sim.agent_pos();
        vec![p.x as f32, p.y as f32, a[0] as f32, a[1] as f32]
    }

    fn score(&self) -> f32 {
        if self.success {
            1.0
        } else {
            (0.5 * (1.0 - self.best_dist / self.start_dist).clamp(0.0, 1.0)) as f32
        }
    }
    fn success(&self) -> bool {
        self.success
    }
    fn done(&self) -> bool {
        self.done
    }
    fn steps(&self) -> usize {
        self.steps
    }

    fn snapshot(&self) -> Snapshot {
        let pose = self.sim.block_pose();
        let agent = self.sim.agent_pos();
        let square = rect(-HALF, -HALF, HALF, HALF);
        let f = |p: Pt| [p[0] as f32, p[1] as f32];
        Snapshot {
            min: [0.0, 0.0],
            max: [WORKSPACE, WORKSPACE],
            shapes: vec![
                Shape::Circle { center: f(GOAL), radius: GOAL_TOLERANCE as f32, role: Role::Goal },
                Shape::Polygon { points: square.iter().map(|&p| f(pose.apply(p))).collect(), role: Role::Object },
                Shape::Circle { center: f(self.target), radius: 3.0, role: Role::Target },
                Shape::Circle { center: f(agent), radius: AGENT_RADIUS, role: Role::Agent },
            ],
            step: self.steps,
        }
    }
}

/// The push-box objective: distance of the block's centre to the goal.
#[derive(Clone, Copy, Debug, Default)]
pub struct PushBoxObjective;

impl PushObjective for PushBoxObjective {
    fn cost(&self, pose: &Pose) -> f64 {
        norm(sub([pose.x, pose.y], GOAL))
    }
    fn solved(&self, pose: &Pose) -> bool {
        self.cost(pose) < GOAL_TOLERANCE
    }
}

/// The push-box expert: [`PushPlanner`] with [`PushBoxObjective`].
#[derive(Clone, Debug)]
pub struct PushBoxExpert {
    /// The planner (public for its diagnostics).
    pub planner: PushPlanner,
}

impl Default for PushBoxExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl PushBoxExpert {
    /// An expert.
    pub fn new() -> Self {
        let square = rect(-HALF, -HALF, HALF, HALF);
        Self { planner: PushPlanner::new(BlockGeometry { outline: square.clone(), parts: vec![square] }) }
    }
}

impl Expert<PushBox> for PushBoxExpert {
    fn reset(&mut self, _task: &PushBox, seed: u64) {
        self.planner.reset(seed, TASK_STREAM + 1);
    }
    fn act(&mut self, task: &PushBox) -> Vec<f32> {
        let t = self.planner.act(task.sim(), &PushBoxObjective);
        vec![t[0] as f32, t[1] as f32]
    }
}
