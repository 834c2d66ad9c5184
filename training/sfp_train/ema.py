"""Exponential moving average of the weights, diffusion_policy's `EMAModel` schedule.

The decay warms up as `1 - (1 + step/inv_gamma)^-power` (0 at the first step, 0.99 after
~460 steps, 0.999 after ~10k with power 0.75) and is capped at `max_value`. Short CPU runs
therefore average over a window that grows with the run instead of being dominated by the
random init, which a fixed 0.999 decay would be for the first few thousand steps.
Frozen parameters (the normaliser) are copied, not averaged.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn


class EmaModel:
    """Holds `averaged`, a deep copy of the model whose weights trail the trained ones."""

    def __init__(self, model: nn.Module, power: float = 0.75, inv_gamma: float = 1.0,
                 min_value: float = 0.0, max_value: float = 0.9999, update_after_step: int = 0) -> None:
        self.averaged = copy.deepcopy(model).eval().requires_grad_(False)
        self.power = power
        self.inv_gamma = inv_gamma
        self.min_value = min_value
        self.max_value = max_value
        self.update_after_step = update_after_step
        self.optimization_step = 0
        self.decay = 0.0

    def get_decay(self, optimization_step: int) -> float:
        step = max(0, optimization_step - self.update_after_step - 1)
        if step <= 0:
            return 0.0
        value = 1.0 - (1.0 + step / self.inv_gamma) ** -self.power
        return max(self.min_value, min(value, self.max_value))

    @torch.no_grad()
    def step(self, model: nn.Module) -> None:
        """Fold the current weights of `model` (same architecture) into the average."""
        self.decay = self.get_decay(self.optimization_step)
        for p, e in zip(model.parameters(), self.averaged.parameters(), strict=True):
            if p.requires_grad:
                e.lerp_(p.detach(), 1.0 - self.decay)
            else:
                e.copy_(p.detach())
        for b, e in zip(model.buffers(), self.averaged.buffers(), strict=True):
            e.copy_(b)
        self.optimization_step += 1

    def state_dict(self) -> dict[str, Any]:
        return {"averaged": self.averaged.state_dict(), "optimization_step": self.optimization_step,
                "decay": self.decay}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.averaged.load_state_dict(state["averaged"])
        self.optimization_step = int(state["optimization_step"])
        self.decay = float(state["decay"])
