//! `pusht`: diffusion_policy's Push-T on rapier2d.
//!
//! A kinematic disc agent (radius 15) pushes a T block — bar `(−60, 0)–(60, 30)`, stem
//! `(−15, 30)–(15, 120)` in its body frame, mass 1, friction 0, centre of gravity at the mean of
//! the two boxes' centres `(0, 45)` — inside walls of a 512 × 512 workspace (pusht_env's segments
//! from 5 to 506 have radius 2: inner faces at 7 and 504), to the
//! goal pose `(256, 256, π/4)`. Zero space damping: the block stops the moment nothing pushes
//! it. Physics runs at 100 Hz, 10 steps per action.
//!
//! - **Action**: absolute agent target `(x, y)` in `[0, 512]²`.
//! - **Observation** (20, diffusion_policy's low-dimensional Push-T layout): the 9 keypoints
//!   [`KEYPOINTS`] of the block in world coordinates, `(x, y)` each, then the agent's `(x, y)`.
//!   Keypoints rather than the 5-number state: they are continuous in the block's pose (the
//!   angle wraps at ±π), all in one unit (pixels), and they are what diffusion_policy's
//!   low-dimensional results were trained on.
//! - **Reward**: `clip(coverage / 0.95, 0, 1)` with coverage = area(block ∩ goal T) / area(goal
//!   T), computed exactly by convex clipping of the rectangle pairs.
//! - **Done**: coverage > 0.95 (success) or 300 steps. **Score**: the best reward so far.
//! - **Reset** (as pusht_env): agent `(x, y)` uniform integers in `[50, 450)`, block `(x, y)`
//!   uniform integers in `[100, 400)`, block angle `randn·2π − π`, placed as diffusion_policy's
//!   Push-T evaluation places it (`legacy_test: True` in its `pusht_lowdim` task): the body origin
//!   goes to `(x, y)` at angle 0, then the block turns about its centre of gravity, so the centre
//!   of gravity ends at `(x, y + 45)`; then one physics step so that an initial overlap is
//!   resolved before the first observation.
//!
//! Contact and mass properties are the source environment's, not the T's physical ones
//! (diffusion_policy's `pusht_env`, read from its source): **friction 0** (pusht_env sets `friction` on its bodies,
//! which pymunk ignores; its shapes keep pymunk's default 0, so contacts push only along the
//! normal) and **moment of inertia 3 000** (pusht_env adds `moment_for_poly(1, bar)` twice, each
//! 1 500 about the vertices' origin; the true inertia of the T about `(0, 45)` would be
//! 1 912.5). The published Push-T results come from that environment, so ours copies it.

use crate::episode::{EpisodeState, Outcome, Progress, TaskModel};
use crate::geom::{t_coverage, wrap_angle, Pose, Pt, T_OUTLINE};
use crate::physics::{BlockSpec, PushSim, AGENT_RADIUS, WORKSPACE};
use crate::planner::{BlockGeometry, PushObjective, PushPlanner};
use crate::rng::Rng;
use crate::{Expert, Role, Shape, Snapshot};

/// Goal pose of the block.
pub const GOAL: Pose = Pose::new(256.0, 256.0, std::f64::consts::FRAC_PI_4);
/// Coverage above which an episode succeeds.
pub const SUCCESS_COVERAGE: f64 = 0.95;
/// The 9 observation keypoints in the block frame: the 8 corners of the T's outline
/// (counter-clockwise from the bar's lower-left) and its centre of gravity.
pub const KEYPOINTS: [Pt; 9] = [
    T_OUTLINE[0],
    T_OUTLINE[1],
    T_OUTLINE[2],
    T_OUTLINE[3],
    T_OUTLINE[4],
    T_OUTLINE[5],
    T_OUTLINE[6],
    T_OUTLINE[7],
    [0.0, 45.0],
];
const TASK_STREAM: u64 = 11;

/// The T block's physical description.
pub fn t_block() -> BlockSpec {
    BlockSpec {
        boxes: vec![[-60.0, 0.0, 60.0, 30.0], [-15.0, 30.0, 15.0, 120.0]],
        com: [0.0, 45.0],
        mass: 1.0,
        // pusht_env's value: 2 × moment_for_poly(1, bar) = 2 × (120²/12 + 30²/3) (module docs).
        inertia: 3000.0,
        // pusht_env's effective friction (module docs).
        friction: 0.0,
        // pusht_env's wall segments at 5 and 506 are 2 px thick on each side.
        walls: [7.0, 504.0],
    }
}

/// The `pusht` task (see the module docs).
#[derive(Clone)]
pub struct PushT {
    sim: PushSim,
    coverage: f64,
    episode: EpisodeState,
}

impl Default for PushT {
    fn default() -> Self {
        Self::new()
    }
}

impl PushT {
    /// Step limit of an evaluation episode.
    pub const MAX_STEPS: usize = 300;

    /// A task; call [`crate::Task::reset`] before stepping.
    pub fn new() -> Self {
        let sim = PushSim::new(&t_block(), [256.0, 400.0], Pose::new(256.0, 300.0, 0.0));
        let mut task = Self { sim, coverage: 0.0, episode: EpisodeState::over() };
        task.start(0);
        task.episode.done = true;
        task
    }

    /// A task started from an explicit state (agent position, block pose), for tests and tools.
    pub fn from_state(agent: Pt, block: Pose) -> Self {
        let mut task = Self::new();
        task.set_state(agent, block);
        task
    }

    fn set_state(&mut self, agent: Pt, block: Pose) {
        self.sim = PushSim::new(&t_block(), agent, block);
        self.sim.physics_step([agent[0] as f32, agent[1] as f32]);
        self.coverage = t_coverage(&self.sim.block_pose(), &GOAL);
        self.episode = EpisodeState::begin(agent, Progress::Reward { best: reward_of(self.coverage) });
        self.episode.success = self.coverage > SUCCESS_COVERAGE;
    }

    /// The simulator (for planners, which step copies of it).
    pub fn sim(&self) -> &PushSim {
        &self.sim
    }

    /// Block pose.
    pub fn block_pose(&self) -> Pose {
        self.sim.block_pose()
    }

    /// Agent position.
    pub fn agent(&self) -> Pt {
        self.sim.agent_pos()
    }

    /// Current goal coverage.
    pub fn coverage(&self) -> f64 {
        self.coverage
    }
}

/// The pose pusht_env's legacy reset gives a block sent to `(x, y)` and then to angle `theta`:
/// pymunk turns a body about its centre of gravity, so the centre of gravity stays where the
/// origin's move put it and the origin swings around it.
pub fn legacy_reset_pose(x: f64, y: f64, theta: f64) -> Pose {
    let com = KEYPOINTS[8];
    let turned = Pose::new(0.0, 0.0, theta).apply(com);
    Pose::new(x + com[0] - turned[0], y + com[1] - turned[1], theta)
}

/// Push-T's reward for a coverage.
pub fn reward_of(coverage: f64) -> f64 {
    (coverage / SUCCESS_COVERAGE).clamp(0.0, 1.0)
}

/// The 20-number observation for a block pose and agent position.
pub fn keypoint_obs(block: &Pose, agent: Pt) -> Vec<f32> {
    let mut obs = Vec::with_capacity(20);
    for kp in KEYPOINTS {
        let w = block.apply(kp);
        obs.extend([w[0] as f32, w[1] as f32]);
    }
    obs.extend([agent[0] as f32, agent[1] as f32]);
    obs
}

fn outline_world(pose: &Pose) -> Vec<[f32; 2]> {
    T_OUTLINE.iter().map(|&p| pose.apply(p)).map(|p| [p[0] as f32, p[1] as f32]).collect()
}

impl TaskModel for PushT {
    const NAME: &'static str = "pusht";
    const OBS_DIM: usize = 20;
    const MAX_STEPS: usize = PushT::MAX_STEPS;
    const ACTION_RANGE: [f32; 2] = [0.0, WORKSPACE];

    fn episode(&self) -> &EpisodeState {
        &self.episode
    }
    fn episode_mut(&mut self) -> &mut EpisodeState {
        &mut self.episode
    }

    fn start(&mut self, seed: u64) {
        let mut rng = Rng::new(seed, TASK_STREAM);
        let agent = [rng.int_range(50, 450) as f64, rng.int_range(50, 450) as f64];
        let bx = rng.int_range(100, 400) as f64;
        let by = rng.int_range(100, 400) as f64;
        let theta = wrap_angle(rng.normal() * 2.0 * std::f64::consts::PI - std::f64::consts::PI);
        self.set_state(agent, legacy_reset_pose(bx, by, theta));
    }

    fn advance(&mut self, target: Pt) -> Outcome {
        self.sim.control_step([target[0] as f32, target[1] as f32]);
        self.coverage = t_coverage(&self.sim.block_pose(), &GOAL);
        let reward = reward_of(self.coverage);
        Outcome { success: self.coverage > SUCCESS_COVERAGE, failed: false, reward: reward as f32, measure: reward }
    }

    fn observe(&self) -> Vec<f32> {
        keypoint_obs(&self.sim.block_pose(), self.sim.agent_pos())
    }

    fn draw(&self) -> Snapshot {
        let agent = self.sim.agent_pos();
        let target = self.episode.target;
        Snapshot {
            min: [0.0, 0.0],
            max: [WORKSPACE, WORKSPACE],
            shapes: vec![
                Shape::Polygon { points: outline_world(&GOAL), role: Role::Goal },
                Shape::Polygon { points: outline_world(&self.sim.block_pose()), role: Role::Object },
                Shape::Circle { center: [target[0] as f32, target[1] as f32], radius: 3.0, role: Role::Target },
                Shape::Circle { center: [agent[0] as f32, agent[1] as f32], radius: AGENT_RADIUS, role: Role::Agent },
            ],
            step: self.episode.steps,
        }
    }
}

/// What the Push-T expert minimises: distance between the block's and the goal's centres of
/// gravity plus 50 px per radian of angle error; solved at coverage > 0.95.
#[derive(Clone, Copy, Debug, Default)]
pub struct PushTObjective;

impl PushObjective for PushTObjective {
    fn cost(&self, pose: &Pose) -> f64 {
        let com = KEYPOINTS[8];
        let d = crate::geom::sub(pose.apply(com), GOAL.apply(com));
        crate::geom::norm(d) + 50.0 * wrap_angle(pose.theta - GOAL.theta).abs()
    }
    fn solved(&self, pose: &Pose) -> bool {
        t_coverage(pose, &GOAL) > SUCCESS_COVERAGE
    }
}

/// The Push-T expert: the simulator-sampling [`PushPlanner`] with [`PushTObjective`].
#[derive(Clone, Debug)]
pub struct PushTExpert {
    /// The planner (public for its diagnostics).
    pub planner: PushPlanner,
}

impl Default for PushTExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl PushTExpert {
    /// An expert.
    pub fn new() -> Self {
        let parts = crate::geom::t_parts_local().to_vec();
        Self { planner: PushPlanner::new(BlockGeometry { outline: T_OUTLINE.to_vec(), parts }) }
    }
}

impl Expert<PushT> for PushTExpert {
    fn reset(&mut self, _task: &PushT, seed: u64) {
        self.planner.reset(seed, TASK_STREAM + 1);
    }
    fn act(&mut self, task: &PushT) -> Vec<f32> {
        let t = self.planner.act(task.sim(), &PushTObjective);
        vec![t[0] as f32, t[1] as f32]
    }
}
