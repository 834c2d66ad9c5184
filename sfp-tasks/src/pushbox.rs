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

use crate::episode::{EpisodeState, Outcome, Progress, TaskModel};
use crate::geom::{norm, rect, sub, Pose, Pt};
use crate::physics::{BlockSpec, PushSim, AGENT_RADIUS, WORKSPACE};
use crate::planner::{BlockGeometry, PushObjective, PushPlanner};
use crate::rng::Rng;
use crate::{Expert, Role, Shape, Snapshot};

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
        walls: [5.0, 506.0],
    }
}

/// The `pushbox` task (see the module docs).
#[derive(Clone)]
pub struct PushBox {
    sim: PushSim,
    episode: EpisodeState,
}

impl Default for PushBox {
    fn default() -> Self {
        Self::new()
    }
}

impl PushBox {
    /// Episode step limit.
    pub const MAX_STEPS: usize = 200;

    /// A task; call [`crate::Task::reset`] before stepping.
    pub fn new() -> Self {
        let sim = PushSim::new(&spec(), [100.0, 100.0], Pose::new(300.0, 300.0, 0.0));
        let mut task = Self { sim, episode: EpisodeState::over() };
        task.start(0);
        task.episode.done = true;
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

impl TaskModel for PushBox {
    const NAME: &'static str = "pushbox";
    const OBS_DIM: usize = 4;
    const MAX_STEPS: usize = PushBox::MAX_STEPS;
    const ACTION_RANGE: [f32; 2] = [0.0, WORKSPACE];

    fn episode(&self) -> &EpisodeState {
        &self.episode
    }
    fn episode_mut(&mut self) -> &mut EpisodeState {
        &mut self.episode
    }

    fn start(&mut self, seed: u64) {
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
        let start = self.dist().max(1e-9);
        self.episode = EpisodeState::begin(agent, Progress::Distance { start, best: start });
        self.episode.success = start < GOAL_TOLERANCE;
        self.episode.done = self.episode.success;
    }

    fn advance(&mut self, target: Pt) -> Outcome {
        self.sim.control_step([target[0] as f32, target[1] as f32]);
        let d = self.dist();
        let success = d < GOAL_TOLERANCE;
        Outcome { success, failed: false, reward: if success { 1.0 } else { 0.0 }, measure: d }
    }

    fn observe(&self) -> Vec<f32> {
        let p = self.sim.block_pose();
        let a = self.sim.agent_pos();
        vec![p.x as f32, p.y as f32, a[0] as f32, a[1] as f32]
    }

    fn draw(&self) -> Snapshot {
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
                Shape::Circle { center: f(self.episode.target), radius: 3.0, role: Role::Target },
                Shape::Circle { center: f(agent), radius: AGENT_RADIUS, role: Role::Agent },
            ],
            step: self.episode.steps,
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
