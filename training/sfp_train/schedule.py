"""Time bookkeeping of a Shifted Flow Policy (docs/spec.md §1, §3).

Flow time runs from 0 (noise) to 1 (clean action); window position w lags the
global time by w/W, so the action executed next (w = 0) is always the cleanest.
"""

from __future__ import annotations

import torch


def shifted_time(t: torch.Tensor, window: int) -> torch.Tensor:
    """Per-position time `t_w = clip(t - w/W, 0, 1)`.

    `t` has any shape `[...]`; the result is `[..., W]`, position w on the last axis.
    """
    _check_window(window)
    w = torch.arange(window, dtype=t.dtype, device=t.device)
    return (t.unsqueeze(-1) - w / window).clamp(0.0, 1.0)


def tau(i: int, window: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Sampling-schedule time vector `tau^i_w = clip((i - w)/W, 0, 1)`, shape `[W]`."""
    _check_window(window)
    if not 0 <= i <= window:
        raise ValueError(f"schedule index i must be in 0..{window}, got {i}")
    w = torch.arange(window, dtype=torch.float64)
    return ((i - w) / window).clamp(0.0, 1.0).to(dtype)


def schedule(window: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """All schedule vectors `tau^0 ... tau^W` stacked, shape `[W+1, W]`."""
    return torch.stack([tau(i, window, dtype) for i in range(window + 1)])


def steady_state_tau(window: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """`tau^{W-1} = [(W-1)/W, ..., 1/W, 0]`: where every window sits after a shift."""
    return tau(window - 1, window, dtype)


def warmup_dt(window: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Per-position Euler steps `tau^{i+1} - tau^i` of the warm-up, shape `[W, W]` (row i).

    Exactly `1/W` where `w <= i` and 0 elsewhere (the difference's exact value, rather than
    a difference of rounded times), so the warm-up steps equal the steady-state `1/W`.
    """
    _check_window(window)
    i = torch.arange(window).unsqueeze(1)
    w = torch.arange(window).unsqueeze(0)
    return (w <= i).to(dtype) * (1.0 / window)


def _check_window(window: int) -> None:
    if not isinstance(window, int) or window < 1:
        raise ValueError(f"window must be a positive integer, got {window!r}")
