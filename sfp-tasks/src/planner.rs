//! A sampling push planner that uses the simulator itself: the Push-T and push-box experts.
//!
//! Each plan samples *push primitives* — a contact point on the block's outline, a push
//! direction (the inward normal turned by −0.5, 0 or +0.5 rad), a speed (3 or 10 px per step)
//! — and simulates each on a copy of the world with the agent placed at the pre-contact point
//! (2 px off the surface), scoring the block pose after every push step with the task's cost
//! plus a small charge for the approach path's length. The best (primitive, length) is then
//! executed for real:
//!
//! 1. *approach*: leave the block along the outward normal of the nearest edge of its inflated
//!    convex hull, go around that hull on the shortest visibility path, and come back in to the
//!    pre-contact point (every leg checked to stay a radius clear of the block);
//! 2. *settle* at the pre-contact point (at most 6 steps, so the push starts from rest, as
//!    simulated);
//! 3. *push* for the chosen number of steps, then plan again.
//!
//! If no primitive improves the cost once its approach is charged, but one does on its own, that
//! one is taken (a detour: on frictionless Push-T the only improving pushes near the goal are
//! often on the far side); if none improves at all, one of the ten best is picked at random
//! (seeded), which breaks the rare local minimum; if no approach is clear at all (the agent starts pressed into
//! the block), the agent first backs off along the nearest normal of the block's inflated hull.

use crate::geom::{
    add_scaled, convex_hull, dot, norm, offset_convex, point_convex_distance, point_in_convex, segment_crosses_convex,
    sub, Pose, Pt,
};
use crate::physics::{PushSim, AGENT_RADIUS};
use crate::rng::Rng;

const R: f64 = AGENT_RADIUS as f64;
/// Gap between the agent and the block at the pre-contact point.
const PRE_GAP: f64 = 2.0;
/// Extra clearance of the hull that approach paths go around.
const HULL_MARGIN: f64 = 8.0;
/// Cost charged per pixel of approach path.
const PATH_COST: f64 = 0.02;
/// Cost charged per control step (approach steps estimated at 25 px each).
const STEP_COST: f64 = 0.2;
const PUSH_ANGLES: [f64; 3] = [-0.5, 0.0, 0.5];
const PUSH_SPEEDS: [f64; 2] = [3.0, 10.0];
/// Cost below which slow (fine) pushes are sampled too.
const FINE_COST: f64 = 40.0;
const MAX_PUSH_STEPS: usize = 8;
const CONTACT_SPACING: f64 = 10.0;
const CARROT: f64 = 40.0;
const SETTLE_STEPS: usize = 6;

/// The block as the planner sees it (body frame).
#[derive(Clone, Debug)]
pub struct BlockGeometry {
    /// Outline, counter-clockwise.
    pub outline: Vec<Pt>,
    /// Convex parts with disjoint interiors whose union is the block.
    pub parts: Vec<Vec<Pt>>,
}

/// What the planner optimises: lower is better; `solved` poses end the search.
pub trait PushObjective {
    /// Cost of a block pose (pixels-like units).
    fn cost(&self, pose: &Pose) -> f64;
    /// Whether a block pose completes the task.
    fn solved(&self, pose: &Pose) -> bool;
}

#[derive(Clone, Copy, Debug)]
struct Push {
    pre: Pt,
    dir: Pt,
    speed: f64,
    steps: usize,
}

#[derive(Clone, Debug)]
enum Mode {
    Plan,
    Approach { waypoints: Vec<Pt>, next: usize, push: Push, budget: usize },
    Settle { push: Push, count: usize },
    Pushing { push: Push, k: usize },
}

/// Counters for diagnosing the planner.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlannerStats {
    /// Plans made.
    pub plans: usize,
    /// Plans where no primitive improved the cost (a random one was taken).
    pub stuck: usize,
    /// Plans where only a push behind a long approach improved the cost (it was taken).
    pub detours: usize,
    /// Plans with no feasible primitive at all.
    pub infeasible: usize,
    /// Simulated control steps.
    pub sim_steps: usize,
}

/// The planner (see the module docs).
#[derive(Clone, Debug)]
pub struct PushPlanner {
    geometry: BlockGeometry,
    hull: Vec<Pt>,
    mode: Mode,
    planned_pose: Pose,
    rng: Rng,
    /// Diagnostics for the current episode.
    pub stats: PlannerStats,
}

impl PushPlanner {
    /// A planner for a block of this geometry.
    pub fn new(geometry: BlockGeometry) -> Self {
        let hull = convex_hull(&geometry.outline);
        Self {
            geometry,
            hull,
            mode: Mode::Plan,
            planned_pose: Pose::new(0.0, 0.0, 0.0),
            rng: Rng::new(0, 0),
            stats: PlannerStats::default(),
        }
    }

    /// Starts an episode (the seed drives only the tie-breaking exploration).
    pub fn reset(&mut self, seed: u64, stream: u64) {
        self.mode = Mode::Plan;
        self.rng = Rng::new(seed, stream);
        self.stats = PlannerStats::default();
    }

    /// The next agent target for the world `sim`.
    pub fn act(&mut self, sim: &PushSim, objective: &dyn PushObjective) -> Pt {
        let agent = sim.agent_pos();
        let pose = sim.block_pose();
        // A plan is stale once the block moved outside a push.
        if !matches!(self.mode, Mode::Plan | Mode::Pushing { .. }) && pose_moved(&pose, &self.planned_pose) {
            self.mode = Mode::Plan;
        }
        loop {
            match &mut self.mode {
                Mode::Plan => match self.plan(sim, objective) {
                    Some((waypoints, push)) => {
                        self.planned_pose = pose;
                        self.mode = Mode::Approach { waypoints, next: 0, push, budget: 60 };
                    }
                    None => {
                        // No clear approach from here (the agent is pressed into the block):
                        // back off along the nearest hull normal and try again next step.
                        let inner = offset_convex(&self.hull, R + HULL_MARGIN);
                        return pose.apply(exit_point(pose.inverse_apply(agent), &inner));
                    }
                },
                Mode::Approach { waypoints, next, push, budget } => {
                    while *next < waypoints.len() && norm(sub(waypoints[*next], agent)) < 10.0 {
                        *next += 1;
                    }
                    if *next >= waypoints.len() || *budget == 0 {
                        let push = *push;
                        self.mode = Mode::Settle { push, count: 0 };
                        continue;
                    }
                    *budget -= 1;
                    let d = sub(waypoints[*next], agent);
                    let l = norm(d);
                    return if l > CARROT { add_scaled(agent, d, CARROT / l) } else { waypoints[*next] };
                }
                Mode::Settle { push, count } => {
                    let at_rest = norm(sub(agent, push.pre)) < 1.5 && norm(sim.agent_vel()) < 10.0;
                    if at_rest || *count >= SETTLE_STEPS {
                        let push = *push;
                        self.mode = Mode::Pushing { push, k: 0 };
                        continue;
                    }
                    *count += 1;
                    return push.pre;
                }
                Mode::Pushing { push, k } => {
                    if *k >= push.steps {
                        self.mode = Mode::Plan;
                        continue;
                    }
                    *k += 1;
                    return add_scaled(push.pre, push.dir, push.speed * *k as f64);
                }
            }
        }
    }

    /// Chooses a primitive: returns the approach waypoints (world) and the push.
    fn plan(&mut self, sim: &PushSim, objective: &dyn PushObjective) -> Option<(Vec<Pt>, Push)> {
        self.stats.plans += 1;
        let pose = sim.block_pose();
        let agent_local = pose.inverse_apply(sim.agent_pos());
        let base = objective.cost(&pose);
        let outline = &self.geometry.outline;
        let n = outline.len();
        // (total cost, push-only cost, waypoints, push)
        let mut candidates: Vec<(f64, f64, Vec<Pt>, Push)> = Vec::new();
        for i in 0..n {
            let a = outline[i];
            let b = outline[(i + 1) % n];
            let e = sub(b, a);
            let len = norm(e);
            let normal = [e[1] / len, -e[0] / len];
            let count = ((len - 8.0) / CONTACT_SPACING).floor().max(0.0) as usize + 1;
            for j in 0..count {
                let t = if count == 1 { 0.5 } else { (4.0 + (len - 8.0) * j as f64 / (count - 1) as f64) / len };
                let contact = add_scaled(a, e, t);
                let pre = add_scaled(contact, normal, R + PRE_GAP);
                if self.geometry.parts.iter().any(|p| point_convex_distance(pre, p) < R + PRE_GAP - 0.5) {
                    continue;
                }
                let pre_world = pose.apply(pre);
                if !(1.0..=511.0).contains(&pre_world[0]) || !(1.0..=511.0).contains(&pre_world[1]) {
                    continue;
                }
                let Some(path) = self.approach_path(agent_local, pre) else { continue };
                let mut path_len = 0.0;
                let mut prev = agent_local;
                for &p in &path {
                    path_len += norm(sub(p, prev));
                    prev = p;
                }
                let waypoints: Vec<Pt> = path.iter().map(|&p| pose.apply(p)).collect();
                let approach_cost = PATH_COST * path_len + STEP_COST * (path_len / 25.0);
                for &alpha in &PUSH_ANGLES {
                    let (s, c) = alpha.sin_cos();
                    let inward = [-normal[0], -normal[1]];
                    let dir_local = [c * inward[0] - s * inward[1], s * inward[0] + c * inward[1]];
                    let dir = pose.apply_dir(dir_local);
                    for &speed in &PUSH_SPEEDS {
                        // Slow pushes only matter for the final adjustments.
                        if speed < PUSH_SPEEDS[1] && base > FINE_COST {
                            continue;
                        }
                        let mut world = sim.clone();
                        world.teleport_agent(pre_world);
                        let mut best: Option<(f64, usize)> = None;
                        for k in 1..=MAX_PUSH_STEPS {
                            let target = add_scaled(pre_world, dir, speed * k as f64);
                            world.control_step([target[0] as f32, target[1] as f32]);
                            self.stats.sim_steps += 1;
                            let p = world.block_pose();
                            let mut cost = objective.cost(&p) + STEP_COST * k as f64;
                            if objective.solved(&p) {
                                cost -= 1.0e4;
                            }
                            if best.is_none_or(|(c0, _)| cost < c0) {
                                best = Some((cost, k));
                            }
                            if objective.solved(&p) {
                                break;
                            }
                        }
                        let (cost, steps) = best.expect("at least one push step");
                        let push = Push { pre: pre_world, dir, speed, steps };
                        candidates.push((cost + approach_cost, cost, waypoints.clone(), push));
                    }
                }
            }
        }
        if candidates.is_empty() {
            self.stats.infeasible += 1;
            return None;
        }
        candidates.sort_by(|x, y| x.0.total_cmp(&y.0));
        let best_push = (0..candidates.len()).min_by(|&i, &j| candidates[i].1.total_cmp(&candidates[j].1));
        let pick = if candidates[0].0 < base - 0.05 {
            0
        } else if let Some(i) = best_push.filter(|&i| candidates[i].1 < base - 0.05) {
            // Only a long approach improves the pose: worth it, since nothing near does.
            self.stats.detours += 1;
            i
        } else {
            self.stats.stuck += 1;
            self.rng.int_range(0, candidates.len().min(10) as i64) as usize
        };
        let (_, _, waypoints, push) = candidates.swap_remove(pick);
        Some((waypoints, push))
    }

    /// A collision-free path (block frame) from `from` to the pre-contact point `to`, excluding
    /// `from`; `None` when no clear path was found.
    fn approach_path(&self, from: Pt, to: Pt) -> Option<Vec<Pt>> {
        let inner = offset_convex(&self.hull, R + HULL_MARGIN);
        let outer = offset_convex(&self.hull, R + HULL_MARGIN + 2.0);
        let a_out = exit_point(from, &inner);
        let b_out = exit_point(to, &inner);
        // Shortest visibility path a_out → b_out around `inner` through `outer`'s vertices.
        let mut nodes = vec![a_out, b_out];
        nodes.extend_from_slice(&outer);
        let m = nodes.len();
        let clear = |p: Pt, q: Pt| !segment_crosses_convex(p, q, &inner, 1e-6);
        let mut dist = vec![f64::INFINITY; m];
        let mut prev = vec![usize::MAX; m];
        let mut done = vec![false; m];
        dist[0] = 0.0;
        for _ in 0..m {
            let Some(u) =
                (0..m).filter(|&i| !done[i] && dist[i].is_finite()).min_by(|&i, &j| dist[i].total_cmp(&dist[j]))
            else {
                break;
            };
            done[u] = true;
            if u == 1 {
                break;
            }
            for v in 0..m {
                if !done[v] && clear(nodes[u], nodes[v]) {
                    let d = dist[u] + norm(sub(nodes[v], nodes[u]));
                    if d < dist[v] {
                        dist[v] = d;
                        prev[v] = u;
                    }
                }
            }
        }
        if !dist[1].is_finite() {
            return None;
        }
        let mut chain = vec![1usize];
        while *chain.last().expect("non-empty") != 0 {
            chain.push(prev[*chain.last().expect("non-empty")]);
        }
        chain.reverse();
        let mut path: Vec<Pt> = chain.iter().map(|&i| nodes[i]).collect();
        path.push(to);
        // Every leg, from the agent's own position on, must keep a radius off the block (less a
        // pixel, since the agent may start in contact).
        let mut p = from;
        for &q in &path {
            if !self.segment_clear(p, q, R - 1.0) {
                return None;
            }
            p = q;
        }
        Some(path)
    }

    fn segment_clear(&self, a: Pt, b: Pt, clearance: f64) -> bool {
        let len = norm(sub(b, a));
        let samples = (len / 2.0).ceil().max(1.0) as usize;
        (0..=samples).all(|s| {
            let p = add_scaled(a, sub(b, a), s as f64 / samples as f64);
            self.geometry.parts.iter().all(|part| point_convex_distance(p, part) >= clearance)
        })
    }
}

/// The point where `p` leaves the convex polygon `poly` along the outward normal of its nearest
/// edge (1 px outside); `p` itself when it is already outside.
fn exit_point(p: Pt, poly: &[Pt]) -> Pt {
    if !point_in_convex(p, poly) {
        return p;
    }
    let n = poly.len();
    let mut best = (f64::NEG_INFINITY, [0.0, 0.0]);
    for i in 0..n {
        let e = sub(poly[(i + 1) % n], poly[i]);
        let l = norm(e);
        let normal = [e[1] / l, -e[0] / l];
        let sd = dot(normal, sub(p, poly[i]));
        if sd > best.0 {
            best = (sd, normal);
        }
    }
    add_scaled(p, best.1, -best.0 + 1.0)
}

fn pose_moved(a: &Pose, b: &Pose) -> bool {
    (a.x - b.x).abs() > 0.5 || (a.y - b.y).abs() > 0.5 || crate::geom::wrap_angle(a.theta - b.theta).abs() > 0.005
}
