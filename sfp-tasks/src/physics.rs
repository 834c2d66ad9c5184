//! The pushing simulator shared by [`crate::pusht`] and [`crate::pushbox`]: a kinematic disc
//! agent under Push-T's PD target control and one quasi-static dynamic block inside walls, on
//! rapier2d (single-threaded, fixed `dt`, so bit-for-bit deterministic on one build).

use rapier2d::prelude::*;

use crate::geom::{Pose, Pt};

/// Physics rate: 100 Hz.
pub const DT: f32 = 0.01;
/// Physics steps per control step (10 Hz control).
pub const SUBSTEPS: usize = 10;
/// Agent radius (Push-T: 15).
pub const AGENT_RADIUS: f32 = 15.0;
/// Position gain of the agent's target control.
pub const KP: f32 = 100.0;
/// Velocity gain of the agent's target control.
pub const KD: f32 = 20.0;
/// Side of the square workspace.
pub const WORKSPACE: f32 = 512.0;

/// A block made of axis-aligned boxes in its body frame, with explicit mass properties, and the
/// walls it meets.
#[derive(Clone, Debug)]
pub struct BlockSpec {
    /// Boxes as `(x0, y0, x1, y1)` in the body frame.
    pub boxes: Vec<[f32; 4]>,
    /// Centre of gravity in the body frame.
    pub com: [f32; 2],
    /// Mass.
    pub mass: f32,
    /// Moment of inertia about the centre of gravity.
    pub inertia: f32,
    /// Friction coefficient of the block (and the agent: rapier averages the two).
    pub friction: f32,
    /// Inner faces `[lo, hi]` of the four walls, on both axes. Only the block meets them: the
    /// kinematic agent passes through, as in pymunk.
    pub walls: [f32; 2],
}

/// The simulated world.
pub struct PushSim {
    pipeline: PhysicsPipeline,
    params: IntegrationParameters,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    agent: RigidBodyHandle,
    block: RigidBodyHandle,
    agent_vel: [f32; 2],
}

impl Clone for PushSim {
    /// A full copy of the physics state (the pipeline is scratch space and starts fresh).
    fn clone(&self) -> Self {
        Self {
            pipeline: PhysicsPipeline::new(),
            params: self.params,
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            soft_bodies: self.soft_bodies.clone(),
            ccd: self.ccd.clone(),
            agent: self.agent,
            block: self.block,
            agent_vel: self.agent_vel,
        }
    }
}

impl PushSim {
    /// A world with the agent at `agent` and the block at `block`, both at rest.
    pub fn new(spec: &BlockSpec, agent: Pt, block: Pose) -> Self {
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let walls = bodies.insert(RigidBodyBuilder::fixed());
        let t = 50.0; // wall thickness, so that nothing tunnels through
        let [lo, hi] = spec.walls;
        let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo) + t);
        for (cx, cy, hx, hy) in [
            (lo - t / 2.0, mid, t / 2.0, half),
            (hi + t / 2.0, mid, t / 2.0, half),
            (mid, lo - t / 2.0, half, t / 2.0),
            (mid, hi + t / 2.0, half, t / 2.0),
        ] {
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(hx, hy).translation(Vector::new(cx, cy)).friction(0.0),
                walls,
                &mut bodies,
            );
        }
        let agent_h = bodies.insert(
            RigidBodyBuilder::kinematic_velocity_based()
                .translation(Vector::new(agent[0] as f32, agent[1] as f32))
                .can_sleep(false),
        );
        colliders.insert_with_parent(ColliderBuilder::ball(AGENT_RADIUS).friction(spec.friction), agent_h, &mut bodies);
        let block_h = bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(block.x as f32, block.y as f32))
                .rotation(block.theta as f32)
                .additional_mass_properties(MassProperties::new(
                    Vector::new(spec.com[0], spec.com[1]),
                    spec.mass,
                    spec.inertia,
                ))
                .can_sleep(false),
        );
        for &[x0, y0, x1, y1] in &spec.boxes {
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(0.5 * (x1 - x0), 0.5 * (y1 - y0))
                    .translation(Vector::new(0.5 * (x0 + x1), 0.5 * (y0 + y1)))
                    .density(0.0)
                    .friction(spec.friction),
                block_h,
                &mut bodies,
            );
        }
        let params = IntegrationParameters { dt: DT, length_unit: 100.0, ..IntegrationParameters::default() };
        Self {
            pipeline: PhysicsPipeline::new(),
            params,
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            agent: agent_h,
            block: block_h,
            agent_vel: [0.0; 2],
        }
    }

    /// One physics step with the agent driven towards `target`.
    pub fn physics_step(&mut self, target: [f32; 2]) {
        let p = self.agent_pos_f32();
        for k in 0..2 {
            self.agent_vel[k] += (KP * (target[k] - p[k]) + KD * (0.0 - self.agent_vel[k])) * DT;
        }
        self.bodies[self.agent].set_linvel(Vector::new(self.agent_vel[0], self.agent_vel[1]), true);
        // Zero space damping (pymunk's `damping = 0`): the block keeps no velocity between
        // steps, so it moves only while something pushes it.
        let block = &mut self.bodies[self.block];
        block.set_linvel(Vector::ZERO, true);
        block.set_angvel(0.0, true);
        self.pipeline.step(
            Vector::ZERO,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    /// One control step: [`SUBSTEPS`] physics steps towards `target`.
    pub fn control_step(&mut self, target: [f32; 2]) {
        for _ in 0..SUBSTEPS {
            self.physics_step(target);
        }
    }

    fn agent_pos_f32(&self) -> [f32; 2] {
        let t = self.bodies[self.agent].translation();
        [t.x, t.y]
    }

    /// Agent position.
    pub fn agent_pos(&self) -> Pt {
        let p = self.agent_pos_f32();
        [p[0] as f64, p[1] as f64]
    }

    /// Agent velocity (the control's state).
    pub fn agent_vel(&self) -> Pt {
        [self.agent_vel[0] as f64, self.agent_vel[1] as f64]
    }

    /// Moves the agent to `p` at rest (used by planners on copies of the world).
    pub fn teleport_agent(&mut self, p: Pt) {
        let agent = &mut self.bodies[self.agent];
        agent.set_translation(Vector::new(p[0] as f32, p[1] as f32), true);
        agent.set_linvel(Vector::ZERO, true);
        self.agent_vel = [0.0; 2];
    }

    /// Block pose (its body frame's origin and angle, not its centre of gravity).
    pub fn block_pose(&self) -> Pose {
        let b = &self.bodies[self.block];
        let t = b.translation();
        Pose::new(t.x as f64, t.y as f64, b.rotation().angle() as f64)
    }
}
