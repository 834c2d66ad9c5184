"""Desktop training: demos in, a bundle for `sfp-export` out.

    python -m sfp_train.train --demos DEMOS.safetensors --out BUNDLE_DIR [--mode sfp|chunked|dp|sdp]
        [--config HPARAMS.json] [--steps N] [--batch B] [--lr LR] [--seed S] [--holdout N] [--resume]
    python -m sfp_train.train evaluate --bundle BUNDLE_DIR --demos DEMOS [--episodes 40:50]
    torchrun --nproc_per_node N -m sfp_train.train ...   (data-parallel: sfp_train.distributed)

Mode `sfp` minimises docs/spec.md §2's `L_CFM + L_Window` (`SfpPolicy.compute_loss`); mode `chunked`
trains the same network with plain flow matching (`sfp_train.chunked.chunked_loss`), the
paper's "Flow Matching Policy" baseline; mode `dp` trains Diffusion Policy (`sfp_train.dp`:
DDPM epsilon-prediction with diffusion_policy's scalar time encoder, folded into the docs/spec.md §4
layout in the bundle, sampler "ddim"); mode `sdp` trains Streaming Diffusion Policy
(`sfp_train.sdp`: DDPM epsilon-prediction at per-position steps, sampler "streaming"). Optimiser as in diffusion_policy: AdamW
(betas 0.95/0.999, weight decay 1e-6), cosine schedule with linear warm-up, power-schedule
EMA of the weights (`sfp_train.ema`); the bundle holds the EMA weights.

Outputs in BUNDLE_DIR: `config.json` + `model.safetensors` (docs/spec.md §5, plus the `sampler`
fields of `sfp_train.chunked`), `calib.safetensors` (network inputs along the bundle's own
sampler path on training observations, for `sfp-export convert --quantize int8 --calib`),
`train.json` (hyper-parameters, data summary, timing), `log.jsonl` (loss curve) and
`checkpoints/latest.pt` (everything `--resume` needs to continue bit-exactly).

`evaluate` (`sfp_train.offline`) replays held-out episodes (`--holdout N` keeps the last N out
of training and records them in `train.json`) through the bundle's sampler and reports the
action error per step and per horizon position.

Threads: on CPU the trainer uses `--threads` threads, else `OMP_NUM_THREADS` when set, else
every core it may run on; `OMP_WAIT_POLICY` defaults to PASSIVE (set by `sfp_train` before
torch loads; export another value to override), so a busy machine does not stall the steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import torch
from safetensors import SafetensorError
from safetensors.torch import save_file

from .bundle import CONFIG_FILE, save_bundle
from .calib import sampler_path_inputs
from .chunked import DEFAULT_EULER_STEPS, DEFAULT_EXECUTE, chunked_loss, chunked_path_inputs
from .dp import DpPolicy, ddim_path_inputs, dp_loss
from .sdp import chunks, regime_is_constant, sdp_loss, streaming_path_inputs
from .config import SfpConfig
from .encoder import EncoderConfig
from .dataset import DemoWindows, EpochSampler, fit_normalizer
from .demos import Demos, load_demos
from . import distributed
from .distributed import World
from .ema import EmaModel
from .policy import SfpPolicy

CALIB_FILE = "calib.safetensors"
#: A camera policy's calibration frames per episode when `calib_steps` is not given.
CALIB_FRAMES_PER_EPISODE = 8
CKPT_DIR = "checkpoints"
CKPT_FILE = "latest.pt"
LOG_FILE = "log.jsonl"
SUMMARY_FILE = "train.json"
MODES = ("sfp", "chunked", "dp", "sdp")
#: A camera policy's encoder when the run names none: docs/encoder.md's small network (conv
#: 5x5/2 x8, 3x3/2 x16, 3x3 x16, 3x3/2 x32, 16 keypoints, 32 features; 3.2 M MACs per 84x84 RGB
#: frame), the crop 7/8 of the frame.
DEFAULT_ENCODER: dict[str, Any] = {"image_key": "image", "conv": [[8, 5, 2], [16, 3, 2], [16, 3, 1], [32, 3, 2]],
                                   "keypoints": 16, "features": 32}


@dataclass
class TrainConfig:
    """Every knob of a run. Fields marked "run" may change on `--resume`; the rest must not."""

    # network (docs/spec.md §4/§5; action_dim / obs_dim come from the demos)
    window: int = 16
    n_obs_steps: int = 2
    down_dims: tuple[int, ...] = (32, 64, 128)
    kernel_size: int = 3
    n_groups: int = 8
    dsed: int = 32
    time_embed_scale: float = 100.0
    # objective and optimisation
    mode: str = "sfp"
    steps: int = 6000
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-6
    warmup: int | None = None  # default min(500, steps // 10)
    ema_power: float = 0.75
    ema_max: float = 0.9999
    seed: int = 0
    holdout: int = 0  # the last N episodes are kept out of training (for `evaluate`)
    # chunked sampler (written to config.json, used for its calib path)
    execute: int = DEFAULT_EXECUTE
    euler_steps: int = DEFAULT_EULER_STEPS
    # calibration file
    calib_episodes: int = 8
    calib_steps: int | None = None  # default 2 * window
    # A camera policy's observation encoder (docs/encoder.md): `image_key`, `crop`, `conv`,
    # `keypoints`, `features`; `image_shape` and `state_dim` come from the demos. Demos with
    # frames and no `obs_encoder` get DEFAULT_ENCODER.
    obs_encoder: dict[str, Any] | None = None
    # run (may change on resume)
    ckpt_every: int = 500
    log_every: int = 50
    stop_after: int | None = None
    device: str | None = None
    threads: int | None = None
    progress: bool = True
    # config.json's `obs_limit` (the device's refusal bound on normalised observations); None:
    # the runtime's default. Not used by training.
    obs_limit: float | None = None

    RUN_FIELDS = ("steps", "ckpt_every", "log_every", "stop_after", "device", "threads", "progress",
                  "execute", "euler_steps", "calib_episodes", "calib_steps", "obs_limit")

    def __post_init__(self) -> None:
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "sdp":
            chunks(self.window, self.execute)  # the streaming schedule must be periodic
        if self.holdout < 0:
            raise ValueError(f"holdout must be >= 0, got {self.holdout}")
        for name in ("steps", "batch", "ckpt_every", "log_every", "calib_episodes", "execute", "euler_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.obs_limit is not None and not 1.0 <= self.obs_limit <= 10000.0:
            raise ValueError(f"obs_limit must be between 1 and 10000 (the runtime's bounds), got {self.obs_limit}")

    @property
    def warmup_steps(self) -> int:
        return min(500, self.steps // 10) if self.warmup is None else self.warmup

    def encoder_config(self, demos: Demos) -> EncoderConfig | None:
        """The camera policy's encoder for these demos (None for state demos)."""
        if demos.frames is None:
            if self.obs_encoder is not None:
                raise ValueError("obs_encoder is set but the demos have no frames (a 'frames' tensor)")
            return None
        if self.mode not in ("sfp", "chunked"):
            raise ValueError(f"mode {self.mode!r} is not trained with a camera yet: use sfp or chunked")
        # The frames' name in the dataset (a LeRobot feature, a Zarr array) names the bundle's too.
        named = {"image_key": demos.metadata["image_key"]} if "image_key" in demos.metadata else {}
        fields = {**DEFAULT_ENCODER, **named, **(self.obs_encoder or {})}
        for name, actual in (("image_shape", list(demos.image_shape)), ("state_dim", demos.obs_dim)):
            stated = fields.pop(name, actual)  # a bundle's config.json states them: they must agree
            if (list(stated) if isinstance(stated, (list, tuple)) else stated) != actual:
                raise ValueError(f"obs_encoder.{name} is {stated} but the demos have {actual}")
        if "crop" not in (self.obs_encoder or {}):
            _, h, w = demos.image_shape
            fields["crop"] = [round(h * 0.875), round(w * 0.875)]  # diffusion_policy's 84 of 96
        return EncoderConfig.from_dict({**fields, "image_shape": list(demos.image_shape),
                                        "state_dim": demos.obs_dim})

    def sfp_config(self, demos: Demos) -> SfpConfig:
        # DP and SDP embed raw diffusion steps (sfp_train.dp, .sdp): their time scale is 1.
        scale = 1.0 if self.mode in ("dp", "sdp") else self.time_embed_scale
        encoder = self.encoder_config(demos)
        obs_dim = demos.obs_dim if encoder is None else encoder.obs_dim
        return SfpConfig(demos.action_dim, obs_dim, self.n_obs_steps, self.window, self.down_dims,
                         self.kernel_size, self.n_groups, self.dsed, scale, encoder)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d


# Names a --config file may use besides the TrainConfig fields: a bundle's config.json works too.
_ALIASES = {"diffusion_step_embed_dim": "dsed"}
_IGNORED = ("format", "version", "sampler", "input_features")
#: Fields a --config may state that the demos decide: checked against them, never ignored.
DEMO_DIMS = ("action_dim", "obs_dim")


def config_from_json(d: dict[str, Any]) -> dict[str, Any]:
    """TrainConfig overrides from a JSON object; unknown keys raise so typos do not go unnoticed."""
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    out: dict[str, Any] = {}
    for key, value in d.items():
        key = _ALIASES.get(key, key)
        if key in _IGNORED or key in DEMO_DIMS:
            continue
        if key not in names:
            raise ValueError(f"--config: unknown field {key!r}")
        out[key] = value
    return out


# ---- schedule ------------------------------------------------------------------------------
def cosine_with_warmup(warmup: int, total: int) -> Any:
    """LR multiplier: linear 0 -> 1 over `warmup` steps, then half a cosine down to 0 at `total`."""

    def factor(step: int) -> float:
        if step < warmup:
            return step / max(1, warmup)
        progress = (step - warmup) / max(1, total - warmup)
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress))))

    return factor


# ---- the run -------------------------------------------------------------------------------
@dataclass
class TrainResult:
    out: Path
    step: int
    losses: list[float] = field(default_factory=list)  # per optimisation step of this run
    steps_per_s: float = 0.0
    finished: bool = False


def pick_device(name: str | None) -> torch.device:
    if name:
        return torch.device(name)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def default_threads(world_size: int = 1) -> int:
    """CPU threads when `--threads` is not given: `OMP_NUM_THREADS` if set, else the cores this
    process may run on, shared among `world_size` processes."""
    env = os.environ.get("OMP_NUM_THREADS", "")
    if env.isdigit() and int(env) > 0:
        return int(env)
    return max(1, _cpu_cores() // world_size)


def split_holdout(demos: Demos, holdout: int) -> tuple[Demos, list[int]]:
    """The demos without their last `holdout` episodes, and those episodes' indices."""
    if holdout == 0:
        return demos, []
    if holdout >= demos.n_episodes:
        raise ValueError(f"--holdout {holdout} leaves no training episode (the demos have {demos.n_episodes})")
    keep = demos.n_episodes - holdout
    end = int(demos.episode_ends[keep - 1])
    frames = None if demos.frames is None else demos.frames[:end]
    kept = Demos(demos.obs[:end], demos.action[:end], demos.episode_ends[:keep].clone(), dict(demos.metadata), frames)
    return kept, list(range(keep, demos.n_episodes))


def _cpu_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class Trainer:
    """Holds the model, EMA, optimiser, schedule and RNG streams; checkpoints all of them."""

    def __init__(self, cfg: TrainConfig, demos: Demos, device: torch.device, world: World = World()) -> None:
        self.cfg = cfg
        self.device = device
        self.world = world
        distributed.check_batch(world, cfg.batch)
        torch.manual_seed(cfg.seed)
        self.policy = (DpPolicy if cfg.mode == "dp" else SfpPolicy)(cfg.sfp_config(demos))
        fit_normalizer(self.policy.normalizer, demos)
        self.policy.to(device).train()
        self.data = DemoWindows(demos, cfg.window, cfg.n_obs_steps, self.policy.normalizer).to(device)
        self.sampler = EpochSampler(len(self.data), cfg.batch, cfg.seed + 1)
        self.noise_gen = torch.Generator(device=device).manual_seed(cfg.seed + 2)
        # A camera policy's random crops (drawn on the host, where the frames are).
        self.crop_gen = torch.Generator().manual_seed(cfg.seed + 4)
        self.ema = EmaModel(self.policy, power=cfg.ema_power, max_value=cfg.ema_max)
        self.optimizer = torch.optim.AdamW(self.trainable(), lr=cfg.lr, betas=(0.95, 0.999),
                                           eps=1e-8, weight_decay=cfg.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, cosine_with_warmup(cfg.warmup_steps, cfg.steps))
        self.step = 0

    def trainable(self) -> list[torch.nn.Parameter]:
        """The denoiser's parameters and a camera policy's encoder's (the normaliser is fixed)."""
        params = list(self.policy.model.parameters())
        if self.policy.obs_encoder is not None:
            params += list(self.policy.obs_encoder.parameters())
        return params

    def loss(self, obs: torch.Tensor, action: torch.Tensor, noise: torch.Tensor,
             t: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        if self.cfg.mode == "sfp":
            terms = self.policy.compute_loss(action, obs, noise, t)
            return terms.total, {"cfm": terms.cfm.item(), "window": terms.window.item()}
        if self.cfg.mode == "dp":
            return dp_loss(self.policy, action, obs, noise, t), {}
        if self.cfg.mode == "sdp":
            constant = regime_is_constant(self.cfg.seed, self.step)
            return sdp_loss(self.policy, action, obs, constant, self.cfg.execute, noise, t), {}
        return chunked_loss(self.policy, action, obs, noise, t), {}

    def train_step(self) -> tuple[float, dict[str, float]]:
        # The global batch and its noise, identical on every rank; then this rank's slice.
        index = self.sampler.next()
        obs, action = self.data.gather(index.to(self.device))
        noise, t = self.policy.loss_inputs(action, None, None, self.noise_gen)
        obs, action, noise, t = distributed.shard(self.world, obs, action, noise, t)
        if self.policy.obs_encoder is not None:
            # [features; normalised state] per history step, the frames randomly cropped.
            frames = distributed.shard(self.world, self.data.gather_frames(index))[0].to(self.device)
            b, h = frames.shape[:2]
            features = self.policy.obs_encoder(frames.reshape(b * h, *frames.shape[2:]), True, self.crop_gen)
            obs = torch.cat([features.reshape(b, h, -1), obs], dim=-1)
        loss, parts = self.loss(obs, action, noise, t)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        distributed.average_gradients(self.world, self.trainable())
        self.optimizer.step()
        self.scheduler.step()
        self.ema.step(self.policy)
        self.step += 1
        values = distributed.average(self.world, {"loss": loss.item(), **parts})
        return values.pop("loss"), values

    # ---- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "step": self.step,
            "train_config": self.cfg.to_dict(),
            "model": self.policy.state_dict(),
            "ema": self.ema.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "sampler": self.sampler.state_dict(),
            "noise_generator": self.noise_gen.get_state(),
            "crop_generator": self.crop_gen.get_state(),
            "torch_rng": torch.get_rng_state(),
        }
        if self.device.type == "cuda":
            state["cuda_rng"] = torch.cuda.get_rng_state(self.device)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        # A field added since the checkpoint was written (e.g. holdout) counts as its default.
        saved = {**TrainConfig().to_dict(), **state["train_config"]}
        mine = self.cfg.to_dict()
        changed = [k for k in mine if k not in TrainConfig.RUN_FIELDS and saved.get(k) != mine[k]]
        if changed:
            raise ValueError("cannot resume: the checkpoint was trained with different settings: "
                             + ", ".join(f"{k} {saved.get(k)!r} -> {mine[k]!r}" for k in changed))
        self.policy.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.sampler.load_state_dict(state["sampler"])
        self.noise_gen.set_state(state["noise_generator"])
        if "crop_generator" in state:
            self.crop_gen.set_state(state["crop_generator"])
        torch.set_rng_state(state["torch_rng"])
        if "cuda_rng" in state and self.device.type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng"], self.device)
        self.step = int(state["step"])

    def save_checkpoint(self, path: Path) -> None:
        """Atomic: a run killed mid-write leaves the previous checkpoint intact."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)

    def load_checkpoint(self, path: Path) -> None:
        # CPU first: RNG states must stay CPU tensors; load_state_dict moves the rest to the device.
        self.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))


def _warn_if_contended(threads: int) -> None:
    """torch's OpenMP threads spin-wait; with the cores busy elsewhere a step can get 10x slower."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        return
    cores = _cpu_cores()
    if threads > 1 and load > cores - 0.5 and os.environ.get("OMP_WAIT_POLICY", "").upper() != "PASSIVE":
        print(f"train: load average {load:.1f} on {cores} cores: other processes compete with torch's "
              f"{threads} threads; OMP_WAIT_POLICY=PASSIVE or --threads 1 avoids spin-wait slow-downs",
              file=sys.stderr)


def calib_episodes(demos: Demos, n_episodes: int) -> list[int]:
    """`n_episodes` episode indices spread evenly over the buffer (all of them if it has fewer)."""
    count = min(n_episodes, demos.n_episodes)
    return [int(e) for e in torch.linspace(0, demos.n_episodes - 1, count).round().long().unique()]


def calib_observations(demos: Demos, n_episodes: int, steps: int) -> list[torch.Tensor]:
    """Observation sequences of `n_episodes` episodes spread over the buffer, truncated to `steps`."""
    return [demos.episode(e)[0][:steps].clone() for e in calib_episodes(demos, n_episodes)]


def calib_frames(demos: Demos, n_episodes: int, per_episode: int) -> torch.Tensor:
    """u8 `[N, H, W, C]`: `per_episode` frames evenly spaced over each of `n_episodes` episodes
    spread over the buffer (what `calib_observations` picks), so the calibration sees starts,
    pushes and finishes. The exporter walks its sampler over them in a cycle."""
    assert demos.frames is not None
    starts, ends = demos.episode_starts(), demos.episode_ends
    rows = [torch.linspace(int(starts[e]), int(ends[e]) - 1, per_episode).round().long()
            for e in calib_episodes(demos, n_episodes)]
    return demos.frames[torch.cat(rows)].contiguous()


def write_outputs(trainer: Trainer, demos: Demos, out: Path) -> Path:
    """The bundle of the EMA weights, its sampler fields, and the sampler-path calibration file."""
    cfg = trainer.cfg
    policy = trainer.ema.averaged.to("cpu").eval()
    if isinstance(policy, DpPolicy):
        policy = policy.folded().eval()  # the same function in docs/spec.md §4's layout
    save_bundle(policy, policy.config, out)
    config_path = out / CONFIG_FILE
    config = json.loads(config_path.read_text())
    if cfg.mode == "sfp":
        config["sampler"] = "shifted"
    elif cfg.mode == "dp":
        config.update({"sampler": "ddim", "execute": cfg.execute, "ddim_steps": cfg.euler_steps})
    elif cfg.mode == "sdp":
        config.update({"sampler": "streaming", "execute": cfg.execute})
    else:
        config.update({"sampler": "chunked", "execute": cfg.execute, "euler_steps": cfg.euler_steps})
    if cfg.obs_limit is not None:
        config["obs_limit"] = cfg.obs_limit
    if "input_features" in demos.metadata:  # the demos name the observation's parts: so does the bundle
        config["input_features"] = json.loads(demos.metadata["input_features"])
    elif policy.obs_encoder is not None:  # the frame, then the state, LeRobot's convention
        enc = policy.obs_encoder.config
        state_key = demos.metadata.get("obs_keys", "observation.state")
        config["input_features"] = {enc.image_key: {"type": "VISUAL", "shape": list(enc.image_shape)},
                                    state_key: {"type": "STATE", "shape": [enc.state_dim]}}
    config_path.write_text(json.dumps(config, indent=2) + "\n")
    if policy.obs_encoder is not None:
        # The exporter walks the sampler itself over real frames (sfp-export convert --calib).
        # Frames are large (27 KB at 96x96 RGB): 8 per episode unless calib_steps says otherwise.
        save_file({"calib.frames": calib_frames(demos, cfg.calib_episodes, cfg.calib_steps or CALIB_FRAMES_PER_EPISODE)},
                  str(out / CALIB_FILE))
        trainer.ema.averaged.to(trainer.device)
        return out
    obs = calib_observations(demos, cfg.calib_episodes, cfg.calib_steps or 2 * cfg.window)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # batch-1 rollouts: a second thread only adds synchronisation
    try:
        if cfg.mode == "sfp":
            calib = sampler_path_inputs(policy, obs, seed=cfg.seed + 3)
        elif cfg.mode == "dp":
            calib = ddim_path_inputs(policy, obs, cfg.seed + 3, cfg.execute, cfg.euler_steps)
        elif cfg.mode == "sdp":
            calib = streaming_path_inputs(policy, obs, cfg.seed + 3, cfg.execute)
        else:
            calib = chunked_path_inputs(policy, obs, cfg.seed + 3, cfg.execute, cfg.euler_steps)
    finally:
        torch.set_num_threads(threads)
    save_file(calib, str(out / CALIB_FILE))
    trainer.ema.averaged.to(trainer.device)
    return out


def _progress(total: int, initial: int, enabled: bool) -> Any:
    """A tqdm bar (stderr) when tqdm is installed; `None` otherwise, so training never depends on it."""
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        print("train: tqdm is not installed, no progress bar", file=sys.stderr)
        return None
    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, smoothing=0.05)


def check_demo_dims(demos: Demos, expected: dict[str, Any]) -> None:
    """A --config's `obs_dim` / `action_dim` (a bundle's config.json used as a template) must be
    what the demos have: the demos decide the network's input and output sizes."""
    for name in DEMO_DIMS:
        if name in expected and expected[name] != getattr(demos, name):
            raise ValueError(f"--config says {name} = {expected[name]} but the demos have {name} = "
                             f"{getattr(demos, name)}; remove the field or use the matching demos")


def train(cfg: TrainConfig, demos_path: str | Path, out: str | Path, resume: bool = False,
          ckpt: str | Path | None = None, obs_key: str | None = None, action_key: str | None = None,
          expected_dims: dict[str, Any] | None = None, image_key: str | None = None,
          image_size: tuple[int, int] | None = None) -> TrainResult:
    """Train (or continue, with `resume`) and, once `cfg.steps` are done, write the outputs.

    `demos_path` is a safetensors demo file, a LeRobot dataset or a Zarr replay buffer;
    `obs_key` / `action_key` pick the latter's columns and `image_key` / `image_size` their
    camera frames (`demos.load_demos`); `expected_dims`
    (`obs_dim` / `action_dim` of a --config) must match the demos.

    `ckpt` names the checkpoint file (default `out/checkpoints/latest.pt`); `cfg.stop_after`
    ends this run early after that step, with a checkpoint but no bundle.
    """
    threads = torch.get_num_threads()
    world = distributed.launched_world()
    try:
        demos, held = split_holdout(load_demos(demos_path, obs_key, action_key, image_key, image_size), cfg.holdout)
        check_demo_dims(demos, expected_dims or {})
        return _train(cfg, demos, Path(demos_path), Path(out), resume, ckpt, world, held)
    finally:
        torch.set_num_threads(threads)  # a library call leaves the process as it found it
        distributed.stop(world)


def _train(cfg: TrainConfig, demos: Demos, demos_path: Path, out: Path, resume: bool, ckpt: str | Path | None,
           world: World, holdout_episodes: list[int] | None = None) -> TrainResult:
    ckpt_path = Path(ckpt) if ckpt else out / CKPT_DIR / CKPT_FILE
    device = pick_device(cfg.device)
    if device.type == "cuda" and world.size > 1:
        device = torch.device("cuda", world.local_rank)
    if device.type == "cpu":
        # Under torchrun the processes share the cores.
        torch.set_num_threads(cfg.threads or default_threads(world.size))
        _warn_if_contended(torch.get_num_threads())
    distributed.start(world, device)
    trainer = Trainer(cfg, demos, device, world)
    if resume:
        if not ckpt_path.exists():
            raise FileNotFoundError(f"--resume: no checkpoint at {ckpt_path}")
        trainer.load_checkpoint(ckpt_path)
    out.mkdir(parents=True, exist_ok=True)
    end = cfg.steps if cfg.stop_after is None else min(cfg.steps, cfg.stop_after)
    result = TrainResult(out, trainer.step)
    main_rank = world.is_main
    bar = _progress(cfg.steps, trainer.step, cfg.progress and trainer.step < end and main_rank)
    log = (out / LOG_FILE).open("a" if resume else "w") if main_rank else open(os.devnull, "w")
    window_loss: list[float] = []
    t0 = time.perf_counter()
    first_step = trainer.step
    try:
        while trainer.step < end:
            loss, parts = trainer.train_step()
            if not math.isfinite(loss):
                raise FloatingPointError(f"loss became {loss} at step {trainer.step}")
            result.losses.append(loss)
            window_loss.append(loss)
            lr = trainer.scheduler.get_last_lr()[0]
            if bar is not None:
                bar.update(1)
                if trainer.step % 10 == 0:
                    bar.set_postfix(loss=f"{sum(window_loss[-10:]) / len(window_loss[-10:]):.4f}", lr=f"{lr:.2e}")
            if trainer.step % cfg.log_every == 0 or trainer.step == end:
                rate = (trainer.step - first_step) / max(1e-9, time.perf_counter() - t0)
                entry = {"step": trainer.step, "loss": sum(window_loss) / len(window_loss), **parts,
                         "lr": lr, "ema_decay": trainer.ema.decay, "steps_per_s": rate}
                log.write(json.dumps(entry) + "\n")
                log.flush()
                window_loss.clear()
            if (trainer.step % cfg.ckpt_every == 0 or trainer.step == end) and main_rank:
                trainer.save_checkpoint(ckpt_path)
    finally:
        log.close()
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - t0
    result.step = trainer.step
    result.steps_per_s = (trainer.step - first_step) / elapsed if elapsed > 0 and trainer.step > first_step else 0.0
    if trainer.step >= cfg.steps:
        if main_rank:
            write_outputs(trainer, demos, out)
        result.finished = True
    summary = {
        "train_config": cfg.to_dict(), "demos": str(demos_path), "demos_metadata": demos.metadata,
        "episodes": demos.n_episodes, "holdout_episodes": holdout_episodes or [], "samples": len(trainer.data), "device": str(device),
        "threads": torch.get_num_threads(), "step": trainer.step, "finished": result.finished,
        "this_run": {"steps": trainer.step - first_step, "seconds": elapsed, "steps_per_s": result.steps_per_s},
        "params": sum(p.numel() for p in trainer.trainable()),
        "processes": world.size,
    }
    if main_rank:
        (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    return result


# ---- CLI -----------------------------------------------------------------------------------
def _size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise argparse.ArgumentTypeError(f"an image size is HxW, e.g. 96x96, not {text!r}")
    return int(parts[0]), int(parts[1])


def _int_list(text: str) -> list[int]:
    return [int(x) for x in text.replace(",", " ").split()]


def parse_args(argv: Iterable[str] | None = None) -> tuple[TrainConfig, argparse.Namespace]:
    p = argparse.ArgumentParser(prog="python -m sfp_train.train",
                                description="Train a Shifted Flow Policy (or the chunked baseline) from demos. "
                                            "`python -m sfp_train.train evaluate --help`: the offline "
                                            "evaluation of a bundle on held-out demonstrations.")
    p.add_argument("--demos", type=Path, required=True,
                   help="demonstrations: a safetensors demo file, a LeRobot dataset directory (v2.x or v3.0) "
                        "or a diffusion_policy Zarr replay buffer (directory or .zip)")
    p.add_argument("--obs-key", help="LeRobot / Zarr: the observation column(s), comma-separated to concatenate "
                                     "(default observation.state / obs)")
    p.add_argument("--action-key", help="LeRobot / Zarr: the action column (default action)")
    p.add_argument("--image-key", help="LeRobot / Zarr: the camera feature (LeRobot dtype image or video, a Zarr "
                                       "[N, H, W, C] array) that makes this a camera policy (docs/encoder.md)")
    p.add_argument("--image-size", type=_size, help="resize the frames to HxW (e.g. 96x96), as the board's camera "
                                                    "window would deliver them")
    p.add_argument("--out", type=Path, required=True, help="bundle directory to write")
    p.add_argument("--config", type=Path, help="JSON object of TrainConfig fields (a bundle config.json works)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint (see --ckpt)")
    p.add_argument("--ckpt", type=Path, help="checkpoint file (default OUT/checkpoints/latest.pt)")
    d = TrainConfig()
    flags: list[tuple[str, Any, str]] = [
        ("mode", str, f"sfp (L_CFM + L_Window), chunked (plain flow matching) dp (Diffusion Policy: DDPM "
                      f"epsilon-prediction, DDIM sampling) or sdp (Streaming Diffusion Policy); default {d.mode}"),
        ("window", int, f"W (default {d.window})"),
        ("n_obs_steps", int, f"H, observation history (default {d.n_obs_steps})"),
        ("down_dims", _int_list, "U-Net channels, e.g. '32,64,128' (default)"),
        ("kernel_size", int, f"(default {d.kernel_size})"),
        ("n_groups", int, f"GroupNorm groups (default {d.n_groups})"),
        ("dsed", int, f"diffusion_step_embed_dim (default {d.dsed})"),
        ("time_embed_scale", float, f"(default {d.time_embed_scale})"),
        ("steps", int, f"optimisation steps in total (default {d.steps})"),
        ("batch", int, f"(default {d.batch})"),
        ("lr", float, f"peak learning rate (default {d.lr})"),
        ("weight_decay", float, f"AdamW weight decay (default {d.weight_decay})"),
        ("warmup", int, "LR warm-up steps (default min(500, steps/10))"),
        ("ema_power", float, f"EMA warm-up power (default {d.ema_power})"),
        ("seed", int, f"(default {d.seed})"),
        ("holdout", int, "keep the last N episodes out of training, for `evaluate` (default 0)"),
        ("execute", int, f"chunked, dp, sdp: actions executed per plan (sdp: per call) (default {d.execute})"),
        ("euler_steps", int, f"chunked: Euler steps per plan; dp: DDIM steps per plan (default {d.euler_steps})"),
        ("calib_episodes", int, f"episodes whose observations drive calib.safetensors (default {d.calib_episodes})"),
        ("calib_steps", int, "control steps per calibration rollout (default 2*W)"),
        ("ckpt_every", int, f"checkpoint period in steps (default {d.ckpt_every})"),
        ("log_every", int, f"log.jsonl period in steps (default {d.log_every})"),
        ("stop_after", int, "end this run after this step (checkpoint, no bundle); continue with --resume"),
        ("device", str, "cpu or cuda (default cuda when available)"),
        ("obs_limit", float, "config.json's obs_limit: how far (in the normalised units where the demos span "
                             "±1) an observation may lie before the device refuses it (default: the runtime's, 4)"),
        ("threads", int, "CPU threads (default: OMP_NUM_THREADS if set, else every core; OMP_WAIT_POLICY "
                         "defaults to PASSIVE)"),
    ]
    for name, typ, help_text in flags:
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, default=None, help=help_text)
    p.add_argument("--no-progress", dest="progress", action="store_false", default=None, help="no tqdm bar")
    args = p.parse_args(None if argv is None else list(argv))
    values: dict[str, Any] = {}
    args.expected_dims = {}
    if args.config:
        file = json.loads(args.config.read_text())
        if not isinstance(file, dict):
            raise ValueError(f"--config {args.config} is a JSON {type(file).__name__}, not an object")
        values.update(config_from_json(file))
        args.expected_dims = {k: file[k] for k in DEMO_DIMS if k in file}
    for name, _, _ in flags:
        if getattr(args, name) is not None:
            values[name] = getattr(args, name)
    if args.progress is not None:
        values["progress"] = args.progress
    return TrainConfig(**values), args


#: What a user can get wrong (a bad demos file, a missing path, a config that breaks docs/spec.md §4):
#: reported as one line and exit status 2, like a usage error, not as a traceback.
USER_ERRORS = (ValueError, FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError,
               SafetensorError)


def main(argv: Iterable[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["evaluate"]:
        from .offline import main as evaluate_main

        evaluate_main(argv[1:])
        return
    try:
        cfg, args = parse_args(argv)
        result = train(cfg, args.demos, args.out, resume=args.resume, ckpt=args.ckpt, obs_key=args.obs_key,
                       action_key=args.action_key, expected_dims=args.expected_dims, image_key=args.image_key,
                       image_size=args.image_size)
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    tail = result.losses[-50:]
    msg = f"step {result.step}/{cfg.steps}, {result.steps_per_s:.2f} steps/s"
    if tail:
        msg += f", loss {sum(tail) / len(tail):.4f}"
    msg += f"; bundle written to {result.out}" if result.finished else "; checkpoint saved, continue with --resume"
    if distributed.launched_world().is_main:
        print(msg)


if __name__ == "__main__":
    main()
