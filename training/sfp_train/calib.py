"""Calibration inputs along the sampler's own path, for quantised exports.

`sfp-export convert --quantize int8 --calib FILE` takes a docs/spec.md §6 file with `net.sample`,
`net.timestep`, `net.global_cond`; the best such file holds exactly what the network sees
when the policy runs: the window states, schedule time vectors and observation histories of
real rollouts. This records them by hooking the network during `rollout`.
"""

from __future__ import annotations

import torch

from .policy import SfpPolicy


@torch.no_grad()
def sampler_path_inputs(policy: SfpPolicy, observations: list[torch.Tensor], seed: int) -> dict[str, torch.Tensor]:
    """Runs one rollout per raw observation sequence `[T, O]` with seeded noise and returns
    every network input seen, stacked as docs/spec.md §6 `net.*` tensors (float32)."""
    c = policy.config
    seen: dict[str, list[torch.Tensor]] = {"net.sample": [], "net.timestep": [], "net.global_cond": []}

    def record(_module, args):
        sample, timestep, global_cond = args
        seen["net.sample"].append(sample.detach().clone())
        seen["net.timestep"].append(timestep.detach().clone())
        seen["net.global_cond"].append(global_cond.detach().clone())

    handle = policy.model.register_forward_pre_hook(record)
    try:
        gen = torch.Generator().manual_seed(seed)
        for obs in observations:
            noise = torch.randn(c.window + obs.shape[0] - 1, c.action_dim, generator=gen)
            policy.rollout(obs, noise)
    finally:
        handle.remove()
    return {k: torch.cat(v).to(torch.float32).contiguous() for k, v in seen.items()}
