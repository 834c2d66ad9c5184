"""Schedule identities of docs/spec.md §1 and §3 that the sampler relies on."""

from __future__ import annotations

import pytest
import torch

from sfp_train.schedule import schedule, shifted_time, steady_state_tau, tau, warmup_dt

WINDOWS = [1, 2, 5, 8, 16]


@pytest.mark.parametrize("W", WINDOWS)
def test_tau_values(W: int) -> None:
    for i in range(W + 1):
        expected = [min(max((i - w) / W, 0.0), 1.0) for w in range(W)]
        assert tau(i, W, torch.float64).tolist() == expected


@pytest.mark.parametrize("W", WINDOWS)
def test_tau_is_shift_invariant(W: int) -> None:
    """tau^i_w == tau^{i-1}_{w-1}: the schedule slides along the window."""
    for i in range(1, W + 1):
        assert torch.equal(tau(i, W)[1:], tau(i - 1, W)[:-1])


@pytest.mark.parametrize("W", WINDOWS)
def test_endpoints(W: int) -> None:
    assert torch.all(tau(0, W) == 0)
    assert tau(W, W)[0] == 1.0  # after warm-up the next action is clean
    expected = torch.tensor([(W - w) / W for w in range(W)], dtype=torch.float64)
    assert torch.equal(tau(W, W, torch.float64), expected)
    steady = torch.tensor([(W - 1 - w) / W for w in range(W)], dtype=torch.float64)
    assert torch.equal(steady_state_tau(W, torch.float64), steady)


@pytest.mark.parametrize("W", WINDOWS)
def test_shift_lands_on_steady_state(W: int) -> None:
    """Shifting tau^W left and appending a fresh t = 0 gives tau^{W-1}; so does every later step."""
    t = tau(W, W, torch.float64)
    for _ in range(3):
        t = torch.cat([t[1:], torch.zeros(1, dtype=t.dtype)])
        assert torch.allclose(t, steady_state_tau(W, torch.float64), rtol=0, atol=1e-15)
        t = t + 1.0 / W  # one steady-state Euler step of length 1/W
        assert t[0] == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("W", WINDOWS)
def test_warmup_dt(W: int) -> None:
    dt = warmup_dt(W, torch.float64)
    assert dt.shape == (W, W)
    for i in range(W):
        for w in range(W):
            assert dt[i, w] == (1.0 / W if w <= i else 0.0)
    # Telescoping: warm-up moves position w from 0 to tau^W_w; position 0 gets a full unit.
    assert torch.allclose(dt.sum(0), tau(W, W, torch.float64))
    assert dt.sum(0)[0] == pytest.approx(1.0)


@pytest.mark.parametrize("W", WINDOWS)
def test_shifted_time(W: int) -> None:
    t = torch.tensor([0.0, 0.3, (W - 1) / W, 1.0], dtype=torch.float64)
    tw = shifted_time(t, W)
    assert tw.shape == (4, W)
    for b in range(4):
        for w in range(W):
            assert tw[b, w] == pytest.approx(min(max(float(t[b]) - w / W, 0.0), 1.0))
    assert torch.allclose(tw[2], steady_state_tau(W, torch.float64))
    assert torch.allclose(schedule(W, torch.float64)[W - 1], tw[2])


def test_invalid() -> None:
    with pytest.raises(ValueError):
        tau(-1, 4)
    with pytest.raises(ValueError):
        tau(5, 4)
    with pytest.raises(ValueError):
        tau(0, 0)
