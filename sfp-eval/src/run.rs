//! Closed-loop evaluation on the host, on the MCU, and of the task's expert.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use sfp_core::{GaussianNoise, Model, Policy, SamplerKind};
use sfp_harness::device::AnyClient;
use sfp_harness::{with_device, Device};
use sfp_tasks::eval::{episode_seed, summarise};
use sfp_tasks::{evaluate, ClosedLoopPolicy, EpisodeResult, EvalSummary, Task, TaskKind};

use crate::record::Record;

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
/// `⌈steps / execute⌉ · euler_steps`.
pub fn expected_evaluations(sampler: SamplerKind, window: u32, steps: u64) -> u64 {
    if steps == 0 {
        return 0;
    }
    match sampler {
        SamplerKind::Shifted => window as u64 + steps - 1,
        SamplerKind::Chunked { execute, euler_steps } => steps.div_ceil(execute as u64) * euler_steps as u64,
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

    fn act(&mut self, obs: &[f32]) -> Result<Vec<f32>, String> {
        let evaluations = self.policy.evaluations_next_step();
        let start = Instant::now();
        let result = self.policy.step(obs, &mut self.noise, &mut self.action);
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
    let summary = evaluate(task, &mut host, episodes, seed)?;
    let actions: u64 = host.costs.iter().map(|c| c.actions).sum();
    let mut record = record(&summary, label, "host");
    record.evals_per_action = evals_per_action(&host.costs);
    record.host_us_per_action = (actions > 0).then(|| host.step_time.as_secs_f64() * 1e6 / actions as f64);
    Ok(Evaluation { summary, costs: host.costs, record })
}

/// The device as a [`ClosedLoopPolicy`]: `Reset{seed}` per episode (the device reseeds its
/// `GaussianNoise` with it), then `Observation{k}` per step; evaluations and instructions
/// from the `Action` replies.
struct McuPolicy<'c, 'a> {
    client: &'c mut AnyClient<'a>,
    config: sfp_core::ModelConfig,
    k: u32,
    costs: Vec<EpisodeCost>,
    failure: Option<String>,
}

impl ClosedLoopPolicy for McuPolicy<'_, '_> {
    fn reset(&mut self, seed: u64) {
        self.k = 0;
        self.costs.push(EpisodeCost::default());
        self.failure = match self.client.reset(seed) {
            Ok(info) if info.config != self.config => Some(format!(
                "the device runs a different policy: {:?}, the blob file says {:?}",
                info.config, self.config
            )),
            Ok(_) => None,
            Err(e) => Some(format!("{e:#}")),
        };
    }

    fn act(&mut self, obs: &[f32]) -> Result<Vec<f32>, String> {
        if let Some(failure) = &self.failure {
            return Err(failure.clone());
        }
        let step = self.client.observe(self.k, obs).map_err(|e| format!("{e:#}"))?;
        self.k += 1;
        let cost = self.costs.last_mut().ok_or("act before reset")?;
        cost.evaluations += step.evaluations as u64;
        cost.instructions += step.instructions;
        cost.actions += 1;
        Ok(step.action)
    }
}

/// Runs `episodes` episodes of `task` from `seed` with the blob on `device` (started once with
/// the blob at `blob_path`, whose aligned bytes are `blob`).
///
/// `evals_per_action` comes from the devices's replies (or, if they report none, from the
/// sampler: [`expected_evaluations`]); `mcu_instructions_per_action` is the mean of the
/// replies' instruction counts over all actions (warm-ups included), `None` where the device
/// measures nothing (the in-process loop).
pub fn eval_mcu(
    task: &mut dyn Task,
    blob_path: &Path,
    blob: &[u8],
    device: &Device,
    timeout: Duration,
    (episodes, seed): (usize, u64),
    label: &str,
) -> Result<Evaluation> {
    let model = Model::from_blob(blob).with_context(|| format!("cannot load {}", blob_path.display()))?;
    let config = *model.config();
    let (result, _opened) = with_device(device, blob_path, blob, timeout, |client| {
        let mut mcu = McuPolicy { client, config, k: 0, costs: Vec::with_capacity(episodes), failure: None };
        let summary = evaluate(task, &mut mcu, episodes, seed).map_err(|e| anyhow!("{e}"))?;
        Ok((summary, mcu.costs))
    })?;
    let (summary, mut costs) = result;
    let target = if matches!(device, Device::InProcess) { "mcu-in-process" } else { "mcu" };
    let mut record = record(&summary, label, target);
    if costs.iter().all(|c| c.evaluations == 0) {
        for c in &mut costs {
            c.evaluations = expected_evaluations(model.sampler(), config.window, c.actions);
        }
    }
    record.evals_per_action = evals_per_action(&costs);
    let actions: u64 = costs.iter().map(|c| c.actions).sum();
    let instructions: u64 = costs.iter().map(|c| c.instructions).sum();
    record.mcu_instructions_per_action =
        (instructions > 0 && actions > 0).then(|| instructions as f64 / actions as f64);
    Ok(Evaluation { summary, costs, record })
}

/// Runs the task's scripted expert for `episodes` episodes from `seed` (the same seeds as a
/// policy evaluation); no network, so `evals_per_action` is `None`.
pub fn eval_expert(kind: TaskKind, episodes: usize, seed: u64) -> Result<Evaluation> {
    let per_episode: Vec<EpisodeResult> = (0..episodes)
        .map(|i| {
            let ep = kind.expert_episode(episode_seed(seed, i));
            EpisodeResult { seed: ep.seed, success: ep.success, score: ep.score, steps: ep.actions.len() }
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
        policy.step(&obs, &mut noise, &mut action).map_err(|e| anyhow!("step {}: {e}", task.steps()))?;
        obs = task.step(&action)?.observation;
        actions.push(action.clone());
    }
    if actions.is_empty() {
        bail!("the episode ended before the first action");
    }
    Ok(actions)
}
