//! Closed-loop evaluation on the host, on the MCU, and of the task's expert.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use sfp_core::{GaussianNoise, Model, Policy, SamplerKind};
use sfp_harness::device::AnyClient;
use sfp_harness::golden::frame_shape;
use sfp_harness::{with_device, Device};
use sfp_link::camera::FrameShape;
use sfp_tasks::eval::evaluate_reporting;
use sfp_tasks::eval::{episode_seed, summarise};
use sfp_tasks::{ClosedLoopPolicy, EpisodeResult, EvalSummary, Frame, Task, TaskKind};

use crate::progress::Progress;
use crate::record::{EpisodeRecord, Record};

/// Where the policy runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// The host library (`sfp-core`), wall time measured.
    Host,
    /// The device over `sfp-link` (QEMU by default), instructions measured.
    Mcu,
}

/// Network evaluations and actions of one episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EpisodeCost {
    /// Network evaluations.
    pub evaluations: u64,
    /// Actions (control steps).
    pub actions: u64,
    /// Instructions the device measured (0 on the host or where the device measures none).
    pub instructions: u64,
    /// The most instructions one step took after the episode's first (the first holds the
    /// shifted sampler's warm-up, which a controller runs before it moves): the worst-case
    /// control latency in motion. 0 where the device measures none.
    pub peak_instructions: u64,
}

/// An evaluation's result: the task's summary, the per-episode cost, and the record.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// Success, score and per-episode results.
    pub summary: EvalSummary,
    /// Per-episode evaluations and actions, in episode order (empty for the expert).
    pub costs: Vec<EpisodeCost>,
    /// The record.
    pub record: Record,
}

/// Network evaluations `sampler` runs over an episode of `steps` actions with window `window`:
/// shifted `W + steps − 1` (a `W`-evaluation warm-up, then one per action), chunked
/// and DDIM `⌈steps / execute⌉ ·` their steps per plan.
pub fn expected_evaluations(sampler: SamplerKind, window: u32, steps: u64) -> u64 {
    if steps == 0 {
        return 0;
    }
    match sampler.chunking() {
        None => window as u64 + steps - 1,
        Some((execute, per_plan)) => steps.div_ceil(execute as u64) * per_plan as u64,
    }
}

/// Mean over episodes of evaluations / actions (episodes without actions are skipped).
pub fn evals_per_action(costs: &[EpisodeCost]) -> Option<f64> {
    let ratios: Vec<f64> =
        costs.iter().filter(|c| c.actions > 0).map(|c| c.evaluations as f64 / c.actions as f64).collect();
    (!ratios.is_empty()).then(|| ratios.iter().sum::<f64>() / ratios.len() as f64)
}

fn record(summary: &EvalSummary, label: &str, target: &str) -> Record {
    Record {
        task: summary.task.clone(),
        policy: label.to_string(),
        target: target.to_string(),
        episodes: summary.per_episode.len(),
        success_rate: summary.success_rate,
        ci95: summary.ci95,
        mean_score: summary.mean_score,
        evals_per_action: None,
        host_us_per_action: None,
        mcu_instructions_per_action: None,
        mcu_peak_instructions_per_step: None,
        board: None,
        precision: None,
        per_episode: summary
            .per_episode
            .iter()
            .map(|e| EpisodeRecord {
                seed: e.seed,
                success: e.success,
                score: e.score,
                steps: e.steps,
                evals: None,
                mcu_instructions: None,
            })
            .collect(),
    }
}

/// Fills each episode's evaluations (and the device's instructions, where it measured them)
/// from the costs, which are in episode order.
fn add_costs(record: &mut Record, costs: &[EpisodeCost], mcu: bool) {
    for (episode, cost) in record.per_episode.iter_mut().zip(costs) {
        episode.evals = Some(cost.evaluations);
        episode.mcu_instructions = (mcu && cost.instructions > 0).then_some(cost.instructions);
    }
}

/// One host step: a camera task's frame and state, or a state task's observation.
fn step(
    policy: &mut Policy<'_, '_>,
    obs: &[f32],
    frame: Option<&Frame>,
    noise: &mut GaussianNoise,
    action: &mut [f32],
) -> Result<(), sfp_core::Error> {
    match frame {
        Some(frame) => policy.step_frame(&frame.pixels, obs, noise, action),
        None => policy.step(obs, noise, action),
    }
}

/// The host policy as a [`ClosedLoopPolicy`]: `Policy::reset` and a fresh
/// `GaussianNoise::new(seed)` per episode; evaluations counted with
/// `Policy::evaluations_next_step`, and the wall time of `Policy::step` alone.
struct HostPolicy<'p, 'm, 'w> {
    policy: &'p mut Policy<'m, 'w>,
    noise: GaussianNoise,
    action: Vec<f32>,
    costs: Vec<EpisodeCost>,
    step_time: Duration,
}

impl ClosedLoopPolicy for HostPolicy<'_, '_, '_> {
    fn reset(&mut self, seed: u64) {
        self.policy.reset();
        self.noise = GaussianNoise::new(seed);
        self.costs.push(EpisodeCost::default());
    }

    fn act(&mut self, obs: &[f32], frame: Option<&Frame>) -> Result<Vec<f32>, String> {
        let evaluations = self.policy.evaluations_next_step();
        let start = Instant::now();
        let result = step(self.policy, obs, frame, &mut self.noise, &mut self.action);
        self.step_time += start.elapsed();
        result.map_err(|e| e.to_string())?;
        let cost = self.costs.last_mut().ok_or("act before reset")?;
        cost.evaluations += evaluations as u64;
        cost.actions += 1;
        Ok(self.action.clone())
    }
}

/// Runs `episodes` episodes of `task` from `seed` with `model` on the host.
pub fn eval_host(
    task: &mut dyn Task,
    model: &Model<'_>,
    episodes: usize,
    seed: u64,
    label: &str,
) -> Result<Evaluation> {
    let mut arena = vec![0.0f32; model.arena_len()];
    let mut policy = Policy::new(model, &mut arena)?;
    let mut host = HostPolicy {
        policy: &mut policy,
        noise: GaussianNoise::new(seed),
        action: vec![0.0; model.config().action_dim as usize],
        costs: Vec::with_capacity(episodes),
        step_time: Duration::ZERO,
    };
    let progress = Progress::new(episodes, label);
    let summary = evaluate_reporting(task, &mut host, episodes, seed, &mut |r| progress.episode_done(r))?;
    let actions: u64 = host.costs.iter().map(|c| c.actions).sum();
    let mut record = record(&summary, label, "host");
    record.precision = Some(model.precision().name().to_string());
    record.evals_per_action = evals_per_action(&host.costs);
    add_costs(&mut record, &host.costs, false);
    record.host_us_per_action = (actions > 0).then(|| host.step_time.as_secs_f64() * 1e6 / actions as f64);
    Ok(Evaluation { summary, costs: host.costs, record })
}

/// The device as a [`ClosedLoopPolicy`]: `Reset{seed}` per episode (the device reseeds its
/// `GaussianNoise` with it), then `Observation{k}` per step; evaluations and instructions
/// from the `Action` replies.
struct McuPolicy<'c, 'a> {
    client: &'c mut AnyClient<'a>,
    config: sfp_core::ModelConfig,
    /// A camera policy's frame shape on the link: each step's frame goes before its observation.
    frame_shape: Option<FrameShape>,
    k: u32,
    costs: Vec<EpisodeCost>,
    failure: Option<String>,
}

impl ClosedLoopPolicy for McuPolicy<'_, '_> {
    fn reset(&mut self, seed: u64) {
        self.k = 0;
        self.costs.push(EpisodeCost::default());
        // The link carries no encoder config (the blob holds it): compared without.
        let expected = sfp_core::ModelConfig { encoder: None, ..self.config };
        self.failure = match self.client.reset(seed) {
            Ok(info) if info.config != expected => Some(format!(
                "the device runs a different policy: {:?}, the blob file says {:?}",
                info.config, self.config
            )),
            Ok(_) => None,
            Err(e) => Some(format!("{e:#}")),
        };
    }

    fn act(&mut self, obs: &[f32], frame: Option<&Frame>) -> Result<Vec<f32>, String> {
        if let Some(failure) = &self.failure {
            return Err(failure.clone());
        }
        match (self.frame_shape, frame) {
            (Some(shape), Some(frame)) => {
                self.client.deliver_frame(0, self.k, shape, &frame.pixels).map_err(|e| format!("{e:#}"))?;
            }
            (None, None) => {}
            (Some(_), None) => return Err("a camera policy on a task without a camera".into()),
            (None, Some(_)) => return Err("a task seen through a camera, but the policy takes no frames".into()),
        }
        let step = self.client.observe(self.k, obs).map_err(|e| format!("{e:#}"))?;
        let cost = self.costs.last_mut().ok_or("act before reset")?;
        cost.evaluations += step.evaluations as u64;
        cost.instructions += step.instructions;
        if self.k > 0 {
            cost.peak_instructions = cost.peak_instructions.max(step.instructions);
        }
        cost.actions += 1;
        self.k += 1;
        Ok(step.action)
    }
}

/// How and where [`eval_mcu`] runs the device.
#[derive(Clone, Debug)]
pub struct McuSetup {
    /// The device (QEMU, a board, or the in-process loop).
    pub device: Device,
    /// Longest wait for one reply.
    pub timeout: Duration,
    /// Devices run at once, each on a contiguous share of the episodes (QEMU and in-process
    /// only; a board is one device). Results do not depend on it: an episode depends only on
    /// its seed, which also reseeds the device's noise.
    pub jobs: usize,
}

/// The board a device runs on, for the record: the name in its firmware's description.
fn board_name(device: &Device) -> String {
    let from_elf = |elf: &Path| sfp_harness::elf::Firmware::read(elf).ok().and_then(|f| f.board).map(|b| b.name);
    match device {
        Device::InProcess => "in-process".to_string(),
        Device::Qemu { firmware, .. } => from_elf(firmware).unwrap_or_else(|| "qemu".to_string()),
        Device::Serial { firmware, .. } => {
            firmware.as_deref().and_then(from_elf).unwrap_or_else(|| "serial".to_string())
        }
    }
}

/// Runs `episodes` episodes of `kind` from `seed` with the blob on the device (each of
/// `setup.jobs` devices started once with the blob at `blob_path`, whose aligned bytes are
/// `blob`).
///
/// `evals_per_action` comes from the devices's replies (or, if they report none, from the
/// sampler: [`expected_evaluations`]); `mcu_instructions_per_action` is the mean of the
/// replies' instruction counts over all actions (warm-ups included) and
/// `mcu_peak_instructions_per_step` the largest after each episode's first step; both `None`
/// where the device measures nothing (the in-process loop).
pub fn eval_mcu(
    kind: TaskKind,
    blob_path: &Path,
    blob: &[u8],
    setup: &McuSetup,
    (episodes, seed): (usize, u64),
    label: &str,
) -> Result<Evaluation> {
    let model = Model::from_blob(blob).with_context(|| format!("cannot load {}", blob_path.display()))?;
    let config = *model.config();
    if setup.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    if setup.jobs > 1 && matches!(setup.device, Device::Serial { .. }) {
        bail!("--jobs {} needs one device per job; a serial board is one device", setup.jobs);
    }
    let share = episodes.div_ceil(setup.jobs).max(1);
    let ranges: Vec<(usize, usize)> =
        (0..episodes).step_by(share).map(|first| (first, (first + share).min(episodes))).collect();
    let progress = Progress::new(episodes, label);
    let progress = &progress;
    let run_share = |(first, end): (usize, usize)| -> Result<(Vec<EpisodeResult>, Vec<EpisodeCost>)> {
        let mut task = kind.make();
        let (result, _opened) = with_device(&setup.device, blob_path, blob, setup.timeout, |client| {
            let mut mcu = McuPolicy {
                client,
                config,
                frame_shape: frame_shape(&config),
                k: 0,
                costs: Vec::with_capacity(end - first),
                failure: None,
            };
            let summary =
                evaluate_reporting(task.as_mut(), &mut mcu, end - first, episode_seed(seed, first), &mut |r| {
                    progress.episode_done(r)
                })
                .map_err(|e| anyhow!("{e}"))?;
            Ok((summary.per_episode, mcu.costs))
        })?;
        Ok(result)
    };
    let shares: Vec<Result<(Vec<EpisodeResult>, Vec<EpisodeCost>)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = ranges.iter().map(|&range| scope.spawn(move || run_share(range))).collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err(anyhow!("an evaluation thread panicked"))))
            .collect()
    });
    let (mut per_episode, mut costs) = (Vec::with_capacity(episodes), Vec::with_capacity(episodes));
    for share in shares {
        let (results, share_costs) = share?;
        per_episode.extend(results);
        costs.extend(share_costs);
    }
    let summary = summarise(kind.make().name(), per_episode);
    let target = if matches!(setup.device, Device::InProcess) { "mcu-in-process" } else { "mcu" };
    let mut record = record(&summary, label, target);
    record.precision = Some(model.precision().name().to_string());
    record.board = Some(board_name(&setup.device));
    if costs.iter().all(|c| c.evaluations == 0) {
        for c in &mut costs {
            c.evaluations = expected_evaluations(model.sampler(), config.window, c.actions);
        }
    }
    record.evals_per_action = evals_per_action(&costs);
    add_costs(&mut record, &costs, true);
    let actions: u64 = costs.iter().map(|c| c.actions).sum();
    let instructions: u64 = costs.iter().map(|c| c.instructions).sum();
    record.mcu_instructions_per_action =
        (instructions > 0 && actions > 0).then(|| instructions as f64 / actions as f64);
    let peak = costs.iter().map(|c| c.peak_instructions).max().unwrap_or(0);
    record.mcu_peak_instructions_per_step = (peak > 0).then_some(peak as f64);
    Ok(Evaluation { summary, costs, record })
}

/// Runs the task's scripted expert for `episodes` episodes from `seed` (the same seeds as a
/// policy evaluation); no network, so `evals_per_action` is `None`.
pub fn eval_expert(kind: TaskKind, episodes: usize, seed: u64) -> Result<Evaluation> {
    let progress = Progress::new(episodes, "expert");
    let per_episode: Vec<EpisodeResult> = (0..episodes)
        .map(|i| {
            let ep = kind.expert_episode(episode_seed(seed, i));
            let result = EpisodeResult { seed: ep.seed, success: ep.success, score: ep.score, steps: ep.actions.len() };
            progress.episode_done(&result);
            result
        })
        .collect();
    let summary = summarise(kind.make().name(), per_episode);
    let record = record(&summary, "expert", "host");
    Ok(Evaluation { summary, costs: Vec::new(), record })
}

/// The actions of one episode from `seed`: the expert's (replayed from its recorded executed
/// actions) or the host policy's.
pub fn episode_actions(kind: TaskKind, model: Option<&Model<'_>>, seed: u64) -> Result<Vec<Vec<f32>>> {
    let Some(model) = model else {
        return Ok(kind.expert_episode(seed).actions);
    };
    let mut task = kind.make();
    let mut arena = vec![0.0f32; model.arena_len()];
    let mut policy = Policy::new(model, &mut arena)?;
    let mut noise = GaussianNoise::new(seed);
    let mut obs = task.reset(seed);
    let mut action = vec![0.0; model.config().action_dim as usize];
    let mut actions = Vec::new();
    while !task.done() {
        step(&mut policy, &obs, task.frame().as_ref(), &mut noise, &mut action)
            .map_err(|e| anyhow!("step {}: {e}", task.steps()))?;
        obs = task.step(&action)?.observation;
        actions.push(action.clone());
    }
    if actions.is_empty() {
        bail!("the episode ended before the first action");
    }
    Ok(actions)
}
