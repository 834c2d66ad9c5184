"""Diffusion Policy (DP), the seed's first baseline, on the same network (docs/spec.md §7).

diffusion_policy's low-dim policy: a ConditionalUnet1D whose time encoder takes ONE diffusion
step `k` per chunk (`SinEmb(k)` → `Linear(dsed, 4·dsed)` → Mish → `Linear(4·dsed, dsed)`),
trained with DDPM ε-prediction over 100 steps of the `squaredcos_cap_v2` schedule and
sampled with DDIM (η = 0, predicted clean sample clipped to [−1, 1]), executed in chunks like
the FMP baseline (`sfp_train.chunked`).

**Why it runs on the SFP runtime unchanged.** docs/spec.md §4's vector time encoder feeds
`[SinEmb(scale·t_0) … SinEmb(scale·t_{W−1})]` to `Linear(W·dsed, 4·dsed)`. With
`time_embed_scale = 1` and the time vector `[k] * W`, a first layer whose weight is
`[M, 0, …, 0]` (DP's `M` in the first `dsed` columns, zeros elsewhere) computes exactly DP's
`M · SinEmb(k)`. So `DpPolicy` trains DP's own scalar encoder, and `DpPolicy.folded()` writes
it into that layout: a DP bundle is a docs/spec.md §5 bundle (any exporter, any backend) whose sampler
is `"ddim"`.

Names: `alphas_cumprod` is diffusers' `ᾱ`; the DDIM timesteps are diffusers' "leading"
spacing with `steps_offset = 0` (`[90, 80, …, 0]` for 10 of 100); the last step's `ᾱ_prev` is
1 (`set_alpha_to_one = True`), as in diffusion_policy's DDIM configs.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from .chunked import ChunkedSampler, DEFAULT_EXECUTE, noise_rows, recorded_path_inputs
from .config import SfpConfig
from .model import SinusoidalPosEmb
from .policy import SfpPolicy

#: DDPM training steps (diffusion_policy's `num_train_timesteps`).
TRAIN_STEPS = 100
#: DDIM steps per plan. diffusion_policy samples with 100 DDPM steps; 10 DDIM steps is the
#: usual fast setting and keeps DP's cost per action (10 / execute) near the FMP baseline's.
DEFAULT_DDIM_STEPS = 10
#: The predicted clean sample is clipped to this range (`clip_sample = True`).
CLIP = 1.0


def alphas_cumprod(train_steps: int = TRAIN_STEPS) -> torch.Tensor:
    """`ᾱ_k` of the `squaredcos_cap_v2` schedule, f32, as diffusers computes it: betas from
    the cosine `ᾱ(t)` in float64, capped at 0.999, then `cumprod(1 − β)` in f32."""
    def bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - bar((i + 1) / train_steps) / bar(i / train_steps), 0.999) for i in range(train_steps)]
    return torch.cumprod(1.0 - torch.tensor(betas, dtype=torch.float32), dim=0)


def ddim_timesteps(steps: int, train_steps: int = TRAIN_STEPS) -> list[int]:
    """The DDIM steps of one plan, descending ("leading" spacing, offset 0)."""
    if not 1 <= steps <= train_steps:
        raise ValueError(f"DDIM steps must be in 1..{train_steps}, got {steps}")
    ratio = train_steps // steps
    return [i * ratio for i in range(steps)][::-1]


class ScalarStepEmbedding(nn.Module):
    """DP's time input: one step `k` per item, read from a `[B, W]` time vector whose entries
    must all be equal (the runtime hands the network a vector; DP's is constant)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.emb = SinusoidalPosEmb(dim)

    def forward(self, timestep: torch.Tensor) -> torch.Tensor:
        k = timestep[:, 0]
        if not bool((timestep == k.unsqueeze(-1)).all()):
            raise ValueError("a DP time vector holds one diffusion step at every position")
        return self.emb(k)


class DpPolicy(SfpPolicy):
    """Normaliser + ConditionalUnet1D with diffusion_policy's scalar time encoder."""

    def __init__(self, config: SfpConfig) -> None:
        if config.time_embed_scale != 1.0:
            raise ValueError(f"a DP network embeds the raw step k: time_embed_scale must be 1, got "
                             f"{config.time_embed_scale}")
        super().__init__(config)
        dsed = config.diffusion_step_embed_dim
        self.model.diffusion_step_encoder[0] = ScalarStepEmbedding(dsed)
        self.model.diffusion_step_encoder[1] = nn.Linear(dsed, 4 * dsed)

    def folded(self) -> SfpPolicy:
        """The same function as a docs/spec.md §4 network: the scalar encoder's first weight in the
        first `dsed` columns of the vector encoder's, zeros elsewhere."""
        plain = SfpPolicy(self.config)
        state = {k: v.detach().clone() for k, v in self.state_dict().items()}
        name = "model.diffusion_step_encoder.1.weight"
        m = state[name]
        wide = torch.zeros(m.shape[0], self.config.window * m.shape[1], dtype=m.dtype)
        wide[:, : m.shape[1]] = m
        state[name] = wide
        plain.load_state_dict(state, strict=True)
        return plain


def chunk_steps(k: torch.Tensor, window: int) -> torch.Tensor:
    """The time vector of diffusion steps `k [B]`: `[k] * W` as floats."""
    return k.to(torch.float32).unsqueeze(-1).expand(k.shape[0], window)


def dp_loss(policy: SfpPolicy, actions: torch.Tensor, obs_hist: torch.Tensor,
            noise: torch.Tensor | None = None, t: torch.Tensor | None = None,
            generator: torch.Generator | None = None) -> torch.Tensor:
    """DDPM ε-prediction MSE over the whole chunk. `t ~ U[0, 1)` per item (the trainer's
    stream) picks the step `k = ⌊100 t⌋`, uniform over 0 … 99."""
    noise, t = policy.loss_inputs(actions, noise, t, generator)
    k = (t * TRAIN_STEPS).long().clamp(0, TRAIN_STEPS - 1)
    ab = alphas_cumprod().to(actions.device)[k].view(-1, 1, 1).to(actions.dtype)
    noisy = ab.sqrt() * actions + (1 - ab).sqrt() * noise
    eps = policy.model(noisy, chunk_steps(k, policy.config.window), policy.global_cond(obs_hist))
    return F.mse_loss(eps, noise)


@torch.no_grad()
def ddim_plan(policy: SfpPolicy, noise_block: torch.Tensor, cond: torch.Tensor,
              steps: int = DEFAULT_DDIM_STEPS) -> torch.Tensor:
    """Denoise `noise_block [B,W,D]` with `steps` DDIM steps (η = 0, clipped x̂₀); returns the
    normalised chunk. Works on a `DpPolicy` and on its `folded()` twin alike."""
    ac = alphas_cumprod()
    ratio = TRAIN_STEPS // steps
    a = noise_block
    for k in ddim_timesteps(steps):
        ab_t = ac[k]
        ab_prev = ac[k - ratio] if k - ratio >= 0 else torch.tensor(1.0)
        eps = policy.model(a, torch.full((a.shape[0], policy.config.window), float(k), dtype=a.dtype), cond)
        x0 = ((a - (1 - ab_t).sqrt() * eps) / ab_t.sqrt()).clamp(-CLIP, CLIP)
        a = ab_prev.sqrt() * x0 + (1 - ab_prev).sqrt() * eps
    return a


class DdimSampler(ChunkedSampler):
    """The chunked control loop with a DDIM plan: replan every `execute` steps from a fresh
    `[W, D]` noise block, execute the plan's first `execute` actions."""

    def __init__(self, policy: SfpPolicy, execute: int = DEFAULT_EXECUTE, ddim_steps: int = DEFAULT_DDIM_STEPS) -> None:
        ddim_timesteps(ddim_steps)
        super().__init__(policy, execute, ddim_steps)

    def plan(self, block: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return ddim_plan(self.policy, block, cond, self.euler_steps)


@torch.no_grad()
def ddim_rollout(policy: SfpPolicy, obs_seq: torch.Tensor, noise: torch.Tensor, execute: int = DEFAULT_EXECUTE,
                 ddim_steps: int = DEFAULT_DDIM_STEPS) -> torch.Tensor:
    """Raw observations `[T, O]` and noise `[ceil(T/execute)·W, D]` → raw actions `[T, D]`
    (the noise layout of `sfp_train.chunked`)."""
    c = policy.config
    rows = noise_rows(obs_seq.shape[0], c.window, execute)
    if noise.shape != (rows, c.action_dim):
        raise ValueError(f"noise must be [{rows}, {c.action_dim}], got {list(noise.shape)}")
    blocks = iter(noise.view(-1, c.window, c.action_dim))
    sampler = DdimSampler(policy, execute, ddim_steps)
    draw: Callable[[], torch.Tensor] = lambda: next(blocks)  # noqa: E731
    return torch.stack([sampler.step(obs_seq[k], draw) for k in range(obs_seq.shape[0])])


def ddim_path_inputs(policy: SfpPolicy, observations: list[torch.Tensor], seed: int, execute: int = DEFAULT_EXECUTE,
                     ddim_steps: int = DEFAULT_DDIM_STEPS) -> dict[str, torch.Tensor]:
    """Every network input seen on seeded DDIM rollouts (docs/spec.md §6 `net.*`), for calibration."""
    return recorded_path_inputs(policy, observations, seed, execute,
                                lambda obs, noise: ddim_rollout(policy, obs, noise, execute, ddim_steps))
