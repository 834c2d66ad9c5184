"""Chunked flow matching: the paper's "Flow Matching Policy" baseline on the SAME network.

Training (`chunked_loss`): plain conditional flow matching on the whole chunk — one
`t ~ U[0, 1]` per item, time vector `[t] * W` for every window position, interpolant
`A^t = (1 - t) A⁰ + t A¹`, target `A¹ - A⁰` (docs/spec.md §2's interpolant and target, without the shift).

Sampling (`ChunkedSampler`, `chunked_rollout`): at each replanning step start from a fresh
noise block `[W, D]`, run `K = euler_steps` Euler steps with time vector `[k/K] * W`
(`k = 0 … K-1`, `dt = 1/K`), then execute the first `execute` actions of the plan, one per
control step, before replanning with the newest observation history. The history is updated
at every control step (first observation repeated before the start, as in docs/spec.md §3), so a
replan at step `k` conditions on observations `k-H+1 … k`. No clipping anywhere.

Golden file (`make_chunked_io`, `python -m sfp_train.chunked`), all f32, raw space:
- `roll.obs [T, O]`: one observation per control step;
- `roll.noise [ceil(T/execute) * W, D]`: the noise stream, one `[W, D]` block per replan —
  rows `r*W … r*W + W-1` start the plan made at control step `r * execute` (row `w` of the
  block fills window position `w`); the last block is used even if fewer than `execute`
  of its actions are executed;
- `roll.action [T, D]`: the reference actions.
File metadata: `sampler = "chunked"`, `execute`, `euler_steps`, `window` (as decimal strings).
docs/spec.md §6 defines `roll.noise` for the shifted sampler only; this is the chunked counterpart.

A chunked bundle's `config.json` carries `"sampler": "chunked", "execute": 8,
"euler_steps": 10` next to every docs/spec.md §5 field (a shifted one says `"sampler": "shifted"`).
"""

from __future__ import annotations

import argparse
import json
import math
from collections import deque
from pathlib import Path
from typing import Callable, Iterator

import torch
from safetensors.torch import save_file

from .bundle import CONFIG_FILE, load_bundle
from .policy import SfpPolicy

DEFAULT_EXECUTE = 8
DEFAULT_EULER_STEPS = 10


def chunk_time(t: torch.Tensor, window: int) -> torch.Tensor:
    """The chunked time vector: `t [B]` repeated at every position, `[B, W]`."""
    return t.unsqueeze(-1).expand(t.shape[0], window)


def chunked_loss(policy: SfpPolicy, actions: torch.Tensor, obs_hist: torch.Tensor,
                 noise: torch.Tensor | None = None, t: torch.Tensor | None = None,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """Flow-matching MSE for normalised windows `[B,W,D]` and histories `[B,H,O]`, one `t` per item."""
    noise, t = policy.loss_inputs(actions, noise, t, generator)
    return policy.flow_matching_mse(actions, noise, chunk_time(t, policy.config.window), policy.global_cond(obs_hist))


def _check_sampler(policy: SfpPolicy, execute: int, euler_steps: int) -> None:
    if not 1 <= execute <= policy.config.window:
        raise ValueError(f"execute must be in 1..{policy.config.window} (the window), got {execute}")
    if euler_steps < 1:
        raise ValueError(f"euler_steps must be >= 1, got {euler_steps}")


def noise_rows(steps: int, window: int, execute: int) -> int:
    """Rows of noise a `steps`-long chunked rollout consumes: one `[W, D]` block per replan."""
    return math.ceil(steps / execute) * window


@torch.no_grad()
def plan(policy: SfpPolicy, noise_block: torch.Tensor, cond: torch.Tensor, euler_steps: int) -> torch.Tensor:
    """K Euler steps from `noise_block [B,W,D]` at times `[k/K]*W`; returns the normalised chunk."""
    w = policy.config.window
    a = noise_block
    dt = 1.0 / euler_steps
    for k in range(euler_steps):
        t = torch.full((a.shape[0], w), k / euler_steps, dtype=a.dtype, device=a.device)
        a = a + policy.model(a, t, cond) * dt
    return a


class ChunkedSampler:
    """Stateful chunked control loop over one episode (batch of one), raw in, raw out."""

    def __init__(self, policy: SfpPolicy, execute: int = DEFAULT_EXECUTE,
                 euler_steps: int = DEFAULT_EULER_STEPS) -> None:
        _check_sampler(policy, execute, euler_steps)
        self.policy = policy
        self.execute = execute
        self.euler_steps = euler_steps
        self.history: deque[torch.Tensor] = deque(maxlen=policy.config.n_obs_steps)
        self.chunk: torch.Tensor | None = None  # normalised [W, D]
        self.k = 0
        #: Noise rows one plan draws (a `[W, D]` block; the streaming sampler draws more).
        self.block_rows = policy.config.window

    def plan(self, block: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """One plan from a noise block `[1, W, D]` (overridden by the DP sampler)."""
        return plan(self.policy, block, cond, self.euler_steps)

    def reset(self) -> None:
        self.history.clear()
        self.chunk = None
        self.k = 0

    def _cond(self) -> torch.Tensor:
        hist = torch.stack(list(self.history)).unsqueeze(0)  # [1, H, O], oldest first
        return self.policy.global_cond(self.policy.normalizer.normalize("obs", hist))

    @torch.no_grad()
    def step(self, obs: torch.Tensor, draw_noise: Callable[[], torch.Tensor]) -> torch.Tensor:
        """Take observation `obs [O]`; replan (drawing one block of `block_rows`) every `execute` steps."""
        if not self.history:
            self.history.extend([obs] * self.policy.config.n_obs_steps)
        else:
            self.history.append(obs)
        offset = self.k % self.execute
        if offset == 0:
            block = draw_noise()
            c = self.policy.config
            if block.shape != (self.block_rows, c.action_dim):
                raise ValueError(f"noise block must be [{self.block_rows}, {c.action_dim}], got {list(block.shape)}")
            self.chunk = self.plan(block.unsqueeze(0), self._cond())[0]
        self.k += 1
        assert self.chunk is not None
        return self.policy.normalizer.unnormalize("action", self.chunk[offset])


@torch.no_grad()
def chunked_rollout(policy: SfpPolicy, obs_seq: torch.Tensor, noise: torch.Tensor,
                    execute: int = DEFAULT_EXECUTE, euler_steps: int = DEFAULT_EULER_STEPS) -> torch.Tensor:
    """Raw observations `[T,O]` and noise `[ceil(T/execute)*W, D]` -> raw actions `[T,D]`."""
    c = policy.config
    _check_sampler(policy, execute, euler_steps)
    steps = obs_seq.shape[0]
    if obs_seq.ndim != 2 or obs_seq.shape[1] != c.obs_dim or steps < 1:
        raise ValueError(f"obs_seq must be [T>=1, {c.obs_dim}], got {list(obs_seq.shape)}")
    rows = noise_rows(steps, c.window, execute)
    if noise.shape != (rows, c.action_dim):
        raise ValueError(f"noise must be [{rows}, {c.action_dim}], got {list(noise.shape)}")
    blocks: Iterator[torch.Tensor] = iter(noise.view(-1, c.window, c.action_dim))
    sampler = ChunkedSampler(policy, execute, euler_steps)
    return torch.stack([sampler.step(obs_seq[k], lambda: next(blocks)) for k in range(steps)])


@torch.no_grad()
def recorded_path_inputs(policy: SfpPolicy, observations: list[torch.Tensor], seed: int, execute: int,
                         rollout: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                         rows: Callable[[int], int] | None = None) -> dict[str, torch.Tensor]:
    """Every network input seen while `rollout(obs, noise)` runs each raw observation sequence
    with seeded noise, as docs/spec.md §6 `net.*` tensors (for calibration); `rows(T)` is the noise a
    `T`-step rollout takes (default: the chunk layout's)."""
    c = policy.config
    rows = rows or (lambda steps: noise_rows(steps, c.window, execute))
    seen: dict[str, list[torch.Tensor]] = {"net.sample": [], "net.timestep": [], "net.global_cond": []}

    def record(_module, args):
        for name, x in zip(("net.sample", "net.timestep", "net.global_cond"), args):
            seen[name].append(x.detach().clone())

    handle = policy.model.register_forward_pre_hook(record)
    try:
        gen = torch.Generator().manual_seed(seed)
        for obs in observations:
            rollout(obs, torch.randn(rows(obs.shape[0]), c.action_dim, generator=gen))
    finally:
        handle.remove()
    return {k: torch.cat(v).to(torch.float32).contiguous() for k, v in seen.items()}


def chunked_path_inputs(policy: SfpPolicy, observations: list[torch.Tensor], seed: int,
                        execute: int = DEFAULT_EXECUTE,
                        euler_steps: int = DEFAULT_EULER_STEPS) -> dict[str, torch.Tensor]:
    """`sfp_train.calib.sampler_path_inputs` for the chunked sampler: every network input seen
    on seeded chunked rollouts of the raw observation sequences, as docs/spec.md §6 `net.*` tensors."""
    return recorded_path_inputs(policy, observations, seed, execute,
                                lambda obs, noise: chunked_rollout(policy, obs, noise, execute, euler_steps))


@torch.no_grad()
def make_chunked_io(policy: SfpPolicy, obs_seq: torch.Tensor, noise: torch.Tensor,
                    execute: int = DEFAULT_EXECUTE,
                    euler_steps: int = DEFAULT_EULER_STEPS) -> dict[str, torch.Tensor]:
    """The golden tensors (layout in the module docstring) for one chunked rollout."""
    action = chunked_rollout(policy, obs_seq, noise, execute, euler_steps)
    io = {"roll.obs": obs_seq, "roll.noise": noise, "roll.action": action}
    return {k: v.to(torch.float32).contiguous() for k, v in io.items()}


def write_chunked_golden(policy: SfpPolicy, path: str | Path, obs_seq: torch.Tensor, seed: int,
                         execute: int = DEFAULT_EXECUTE, euler_steps: int = DEFAULT_EULER_STEPS) -> Path:
    """Draw the noise stream from `seed`, roll out, and write the golden file to `path`."""
    c = policy.config
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randn(noise_rows(obs_seq.shape[0], c.window, execute), c.action_dim, generator=gen)
    io = make_chunked_io(policy, obs_seq.to(torch.float32), noise, execute, euler_steps)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"sampler": "chunked", "execute": str(execute), "euler_steps": str(euler_steps),
            "window": str(c.window)}
    save_file(io, str(out), metadata=meta)
    return out


def sampler_fields(bundle_dir: str | Path) -> tuple[str, int, int]:
    """`(sampler, execute, euler_steps)` from a bundle's config.json; docs/spec.md §5 bundles are "shifted"."""
    cfg = json.loads((Path(bundle_dir) / CONFIG_FILE).read_text())
    sampler = cfg.get("sampler", "shifted")
    if sampler not in ("shifted", "chunked", "ddim", "streaming"):
        raise ValueError(f"config field 'sampler' must be \"shifted\", \"chunked\", \"ddim\" or \"streaming\", got {sampler!r}")
    execute = cfg.get("execute", DEFAULT_EXECUTE)
    # A DP bundle's steps per plan are its DDIM steps (sfp_train.dp).
    euler_steps = cfg.get("ddim_steps", DEFAULT_EULER_STEPS) if sampler == "ddim" else cfg.get(
        "euler_steps", DEFAULT_EULER_STEPS)
    for name, v in (("execute", execute), ("euler_steps", euler_steps)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"config field {name!r} must be a positive integer, got {v!r}")
    return sampler, execute, euler_steps


def main() -> None:
    from .golden import smooth_obs

    parser = argparse.ArgumentParser(description="Write a chunked-sampler golden file for a bundle.")
    parser.add_argument("--bundle", type=Path, required=True, help="bundle directory (config.json, model.safetensors)")
    parser.add_argument("--out", type=Path, required=True, help="golden file to write (safetensors)")
    parser.add_argument("--steps", type=int, default=None, help="control steps T (default 3*execute + 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--execute", type=int, default=None, help="default: config.json's, else 8")
    parser.add_argument("--euler-steps", type=int, default=None, help="default: config.json's, else 10")
    args = parser.parse_args()
    policy = load_bundle(args.bundle).eval()
    _, execute, euler_steps = sampler_fields(args.bundle)
    execute = args.execute or execute
    euler_steps = args.euler_steps or euler_steps
    steps = args.steps or 3 * execute + 3
    obs = smooth_obs(policy, steps, torch.Generator().manual_seed(args.seed + 1))
    write_chunked_golden(policy, args.out, obs, args.seed, execute, euler_steps)
    print(f"wrote {args.out}: T = {steps}, execute {execute}, euler_steps {euler_steps}")


if __name__ == "__main__":
    main()
