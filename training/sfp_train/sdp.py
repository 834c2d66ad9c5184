"""Streaming Diffusion Policy (SDP, arXiv 2406.04806), the seed's second baseline, on the same network.

SDP keeps a persistent buffer of `W` actions whose positions sit at different DDPM noise
levels, rising chunk by chunk along the horizon; each call denoises the whole buffer until its
first chunk is clean, executes that chunk, shifts, and appends fresh noise (`docs/baselines.md`
says where this comes from). Its network is diffusion_policy's ConditionalUnet1D with a
per-position step vector embedded and concatenated: exactly docs/spec.md §4's vector time encoder with
`time_embed_scale = 1`, so an SDP bundle is a docs/spec.md §5 bundle with `"sampler": "streaming"`.

Adapted to this runtime, whose window starts at the action to execute now (no past-side
positions): with `E = execute` actions per call and `h = ⌊W / E⌋` chunks, position `p` belongs
to chunk `c(p) = min(⌊p / E⌋, h − 1)` (a tail beyond `h·E` joins the last chunk) and starts a
call at DDPM step `L(c) = N·(c + 1)/h − 1`, `N = 100`. A call makes `N/h` evaluations; the
`i`-th sees the time vector `L(c(p)) − i` and steps every position from its level to the next
with diffusers' DDPM posterior (ε-prediction, x̂₀ clipped to ±1, `fixed_small` variance, noise
added where the level is above 0). `h` must divide `N`, so that each call starts from the same
levels (the official code then needs no per-position state either).

Training (`sdp_loss`): one regime per batch, as the official configs weight them: with
probability 0.2 one step `k ~ U{0 … N−1}` for the whole window (DP's), else the inference
staircase shifted by `j ~ U{0 … N/h − 1}` (`k_p = L(c(p)) − j`); ε-prediction MSE over every
position.

Golden file (`streaming_rollout`): `roll.noise` holds one block of `(1 + N/h)·W` rows per call
(a call every `execute` control steps). Rows `0 … W−1` of a block start the call: at the first
call they are the initial buffer's noise (zeros noised to each position's level:
`√(1 − ᾱ_L)·n`), later they refill positions `(h − 1)·E … W − 1` with pure noise (the other rows
are unused); block `1 + i` is the posterior noise of evaluation `i`, one row per position.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .chunked import ChunkedSampler, recorded_path_inputs
from .dp import TRAIN_STEPS, alphas_cumprod
from .policy import SfpPolicy

#: Actions executed per call: the official low-dim config's `n_action_steps`, and what the FMP
#: and DP baselines here execute (W = 16 gives h = 2 chunks, as the official horizon does).
DEFAULT_EXECUTE = 8
#: Probability of the temporally constant (DP) regime in a training batch; the rest is
#: chunk-wise (every shipped official config: 0.2 / 0.8).
CONSTANT_WEIGHT = 0.2
CLIP = 1.0


def chunks(window: int, execute: int) -> int:
    """`h`, the number of complete chunks; checks that the schedule is periodic."""
    if not 1 <= execute <= window:
        raise ValueError(f"execute must be in 1..{window} (the window), got {execute}")
    h = window // execute
    if TRAIN_STEPS % h:
        raise ValueError(f"the streaming sampler needs W / execute = {h} chunks to divide {TRAIN_STEPS}")
    return h


def evaluations_per_call(window: int, execute: int) -> int:
    """`N / h` network evaluations per call."""
    return TRAIN_STEPS // chunks(window, execute)


def start_levels(window: int, execute: int) -> torch.Tensor:
    """`L(c(p))` for every position `p`, `[W]` long: the DDPM step each starts a call at."""
    h = chunks(window, execute)
    c = torch.clamp(torch.arange(window) // execute, max=h - 1)
    return TRAIN_STEPS * (c + 1) // h - 1


def noise_rows(steps: int, window: int, execute: int) -> int:
    """Rows of noise a `steps`-long rollout consumes: one `(1 + N/h)·W` block per call."""
    calls = -(-steps // execute)
    return calls * (1 + evaluations_per_call(window, execute)) * window


def regime_is_constant(seed: int, step: int) -> bool:
    """The batch's regime, a pure function of the run's seed and the step (the same on every
    rank and after a resume)."""
    gen = torch.Generator().manual_seed(seed * 1_000_003 + step)
    return bool(torch.rand((), generator=gen) < CONSTANT_WEIGHT)


def training_levels(t: torch.Tensor, window: int, execute: int, constant: bool) -> torch.Tensor:
    """The per-position DDPM steps `[B, W]` of a batch from its `t ~ U[0, 1)` per item."""
    if constant:
        k = (t * TRAIN_STEPS).long().clamp(0, TRAIN_STEPS - 1)
        return k.unsqueeze(-1).expand(t.shape[0], window)
    per_call = evaluations_per_call(window, execute)
    j = (t * per_call).long().clamp(0, per_call - 1)
    return start_levels(window, execute).to(t.device).unsqueeze(0) - j.unsqueeze(-1)


def sdp_loss(policy: SfpPolicy, actions: torch.Tensor, obs_hist: torch.Tensor, constant: bool,
             execute: int = DEFAULT_EXECUTE, noise: torch.Tensor | None = None, t: torch.Tensor | None = None,
             generator: torch.Generator | None = None) -> torch.Tensor:
    """ε-prediction MSE at per-position steps (`training_levels`)."""
    noise, t = policy.loss_inputs(actions, noise, t, generator)
    k = training_levels(t, policy.config.window, execute, constant)
    ab = alphas_cumprod().to(actions.device)[k].unsqueeze(-1).to(actions.dtype)
    noisy = ab.sqrt() * actions + (1 - ab).sqrt() * noise
    eps = policy.model(noisy, k.to(actions.dtype), policy.global_cond(obs_hist))
    return F.mse_loss(eps, noise)


def ddpm_step(x: torch.Tensor, eps: torch.Tensor, k: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """diffusers' `DDPMScheduler.step` (ε-prediction, clipped x̂₀, `fixed_small`), one step per
    position: `x, eps, z [..., W, D]`, `k [W]` long (every entry ≥ 0)."""
    ac = alphas_cumprod().to(x.device)
    ab_t = ac[k].unsqueeze(-1)
    ab_prev = torch.where(k > 0, ac[(k - 1).clamp(min=0)], torch.ones_like(ac[k])).unsqueeze(-1)
    beta_t, beta_prev = 1 - ab_t, 1 - ab_prev
    cur_alpha = ab_t / ab_prev
    cur_beta = 1 - cur_alpha
    x0 = ((x - beta_t.sqrt() * eps) / ab_t.sqrt()).clamp(-CLIP, CLIP)
    mean = (ab_prev.sqrt() * cur_beta / beta_t) * x0 + (cur_alpha.sqrt() * beta_prev / beta_t) * x
    sigma = (beta_prev / beta_t * cur_beta).clamp(min=1e-20).sqrt()
    return torch.where((k > 0).unsqueeze(-1), mean + sigma * z, mean)


class StreamingSampler(ChunkedSampler):
    """The SDP control loop (batch of one, raw in, raw out): `ChunkedSampler`'s loop, whose
    plan keeps the previous one's buffer instead of starting from fresh noise."""

    def __init__(self, policy: SfpPolicy, execute: int = DEFAULT_EXECUTE) -> None:
        c = policy.config
        super().__init__(policy, execute, evaluations_per_call(c.window, execute))
        self.h = chunks(c.window, execute)
        self.evals = self.euler_steps
        self.levels = start_levels(c.window, execute)
        self.block_rows = (1 + self.evals) * c.window

    def plan(self, block: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """One call from a `[1, (1 + N/h)·W, D]` noise block (layout in the module docstring)."""
        c = self.policy.config
        block = block[0].view(1 + self.evals, c.window, c.action_dim)
        if self.chunk is None:
            ab = alphas_cumprod()[self.levels].unsqueeze(-1)
            x = (1 - ab).sqrt() * block[0]
        else:
            keep = (self.h - 1) * self.execute
            x = torch.cat([self.chunk[self.execute:self.execute + keep], block[0][keep:]])
        for i in range(self.evals):
            k = self.levels - i
            eps = self.policy.model(x.unsqueeze(0), k.to(x.dtype).unsqueeze(0), cond)[0]
            x = ddpm_step(x, eps, k, block[1 + i])
        return x.unsqueeze(0)


@torch.no_grad()
def streaming_rollout(policy: SfpPolicy, obs_seq: torch.Tensor, noise: torch.Tensor,
                      execute: int = DEFAULT_EXECUTE) -> torch.Tensor:
    """Raw observations `[T, O]` and noise `[noise_rows(T, W, execute), D]` → raw actions `[T, D]`."""
    c = policy.config
    rows = noise_rows(obs_seq.shape[0], c.window, execute)
    if noise.shape != (rows, c.action_dim):
        raise ValueError(f"noise must be [{rows}, {c.action_dim}], got {list(noise.shape)}")
    per_call = (1 + evaluations_per_call(c.window, execute)) * c.window
    blocks = iter(noise.view(-1, per_call, c.action_dim))
    sampler = StreamingSampler(policy, execute)
    return torch.stack([sampler.step(obs_seq[k], lambda: next(blocks)) for k in range(obs_seq.shape[0])])


def streaming_path_inputs(policy: SfpPolicy, observations: list[torch.Tensor], seed: int,
                          execute: int = DEFAULT_EXECUTE) -> dict[str, torch.Tensor]:
    """Every network input seen on seeded streaming rollouts (docs/spec.md §6 `net.*`), for calibration."""
    w = policy.config.window
    return recorded_path_inputs(policy, observations, seed, execute,
                                lambda obs, noise: streaming_rollout(policy, obs, noise, execute),
                                rows=lambda steps: noise_rows(steps, w, execute))
