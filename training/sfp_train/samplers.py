"""A bundle's own sampler, whichever it is (shifted, chunked, ddim, streaming), behind one interface.

`BundleSampler.load(dir)` reads the bundle and its `config.json` sampler fields; it then knows
how many noise rows a `T`-step rollout takes (the layout of docs/spec.md §6 `roll.noise` for that
sampler), how to run a rollout, and how to step one episode while exposing the current plan
(for `sfp_train.offline`). The golden writer and the offline evaluation both build on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import torch

from .bundle import load_bundle
from .chunked import ChunkedSampler, chunked_rollout, noise_rows as chunked_noise_rows, sampler_fields
from .policy import SfpPolicy, SfpSampler


@dataclass
class BundleSampler:
    policy: SfpPolicy
    sampler: str  # "shifted", "chunked", "ddim" or "streaming"
    execute: int
    steps_per_plan: int  # chunked: Euler steps; ddim: DDIM steps; otherwise unused

    @classmethod
    def load(cls, bundle: str | Path) -> "BundleSampler":
        policy = load_bundle(bundle).eval()
        sampler, execute, steps = sampler_fields(bundle)
        return cls(policy, sampler, execute, steps)

    @property
    def window(self) -> int:
        return self.policy.config.window

    def noise_rows(self, steps: int) -> int:
        """Rows of `roll.noise` a `steps`-step rollout draws."""
        if self.sampler == "shifted":
            return self.window + steps - 1
        if self.sampler == "streaming":
            from .sdp import noise_rows

            return noise_rows(steps, self.window, self.execute)
        return chunked_noise_rows(steps, self.window, self.execute)

    def metadata(self) -> dict[str, str]:
        """The golden file's metadata (decimal strings), as the repository's fixtures carry it."""
        meta = {"sampler": self.sampler, "window": str(self.window)}
        if self.sampler != "shifted":
            meta["execute"] = str(self.execute)
        if self.sampler == "chunked":
            meta["euler_steps"] = str(self.steps_per_plan)
        if self.sampler == "ddim":
            meta["ddim_steps"] = str(self.steps_per_plan)
        return meta

    @torch.no_grad()
    def rollout(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Raw observations `[T, O]` and the noise stream → raw actions `[T, D]`."""
        p = self.policy
        if self.sampler == "shifted":
            return p.rollout(obs, noise)
        if self.sampler == "chunked":
            return chunked_rollout(p, obs, noise, self.execute, self.steps_per_plan)
        if self.sampler == "ddim":
            from .dp import ddim_rollout

            return ddim_rollout(p, obs, noise, self.execute, self.steps_per_plan)
        from .sdp import streaming_rollout

        return streaming_rollout(p, obs, noise, self.execute)

    @torch.no_grad()
    def episode(self, obs: torch.Tensor, gen: torch.Generator) -> Iterator[tuple[torch.Tensor, torch.Tensor | None]]:
        """Steps through one episode's raw observations `[T, O]` with noise from `gen`; yields
        `(action [D], plan)` per step, where `plan` is the raw `[W, D]` window after the step
        for the shifted sampler (position `w` at flow time `1 − w/W`), the fresh plan at a
        replan step for the others, and `None` between replans."""
        c = self.policy.config
        unnorm = self.policy.normalizer.unnormalize
        if self.sampler == "shifted":
            s = SfpSampler(self.policy)
            for k in range(obs.shape[0]):
                if k == 0:
                    action = s.start(obs[0], torch.randn(c.window, c.action_dim, generator=gen))
                else:
                    action = s.step(obs[k], torch.randn(c.action_dim, generator=gen))
                assert s.a is not None
                yield action, unnorm("action", s.a[0])
            return
        s2 = self._chunked_sampler()

        def draw() -> torch.Tensor:
            return torch.randn(s2.block_rows, c.action_dim, generator=gen)

        for k in range(obs.shape[0]):
            replan = k % s2.execute == 0
            action = s2.step(obs[k], draw)
            assert s2.chunk is not None
            yield action, (unnorm("action", s2.chunk) if replan else None)

    def _chunked_sampler(self) -> ChunkedSampler:
        if self.sampler == "chunked":
            return ChunkedSampler(self.policy, self.execute, self.steps_per_plan)
        if self.sampler == "ddim":
            from .dp import DdimSampler

            return DdimSampler(self.policy, self.execute, self.steps_per_plan)
        from .sdp import StreamingSampler

        return StreamingSampler(self.policy, self.execute)


def recorded_inputs(policy: SfpPolicy, run: Callable[[], object]) -> dict[str, torch.Tensor]:
    """Every network input seen while `run()` runs, as docs/spec.md §6 `net.*` tensors."""
    seen: dict[str, list[torch.Tensor]] = {"net.sample": [], "net.timestep": [], "net.global_cond": []}

    def record(_module, args):
        for name, x in zip(("net.sample", "net.timestep", "net.global_cond"), args):
            seen[name].append(x.detach().clone())

    handle = policy.model.register_forward_pre_hook(record)
    try:
        run()
    finally:
        handle.remove()
    return {k: torch.cat(v).to(torch.float32) for k, v in seen.items()}
