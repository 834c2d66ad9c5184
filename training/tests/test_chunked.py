"""The chunked flow-matching baseline: loss, sampler and its golden file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from torch import nn

from conftest import small_config
from sfp_train import SfpPolicy
from sfp_train.chunked import (chunked_loss, chunked_path_inputs, chunked_rollout, noise_rows,
                               write_chunked_golden)
from sfp_train.golden import random_policy


# Batch-1 loops and tiny nets (the fixture is in conftest.py).
pytestmark = pytest.mark.usefixtures("one_thread")


def hand_chunked(policy: SfpPolicy, obs: torch.Tensor, noise: torch.Tensor, execute: int, K: int) -> torch.Tensor:
    """The chunked control loop written out from scratch with explicit indices."""
    c = policy.config
    W, H, T = c.window, c.n_obs_steps, obs.shape[0]
    nrm = policy.normalizer.params_dict
    o_scale, o_off = nrm["obs"]["scale"], nrm["obs"]["offset"]
    a_scale, a_off = nrm["action"]["scale"], nrm["action"]["offset"]
    out = []
    chunk = None
    for k in range(T):
        if k % execute == 0:
            r = k // execute
            hist = [obs[max(0, k - H + 1 + j)] * o_scale + o_off for j in range(H)]
            cond = torch.cat(hist).unsqueeze(0)
            a = noise[r * W:(r + 1) * W].clone().unsqueeze(0)
            for i in range(K):
                t = torch.tensor([[i / K] * W])
                a = a + policy.model(a, t, cond) / K
            chunk = a[0]
        assert chunk is not None
        out.append((chunk[k % execute] - a_off) / a_scale)
    return torch.stack(out)


@pytest.mark.parametrize("execute,K,T", [(3, 4, 11), (8, 10, 16), (1, 2, 3)])
@torch.no_grad()
def test_chunked_rollout_matches_hand_unrolled(execute: int, K: int, T: int) -> None:
    cfg = small_config()
    policy = random_policy(cfg, seed=5)
    lo = policy.normalizer.params_dict["obs"]["input_stats"]["min"]
    obs = lo + torch.rand(T, cfg.obs_dim)
    noise = torch.randn(noise_rows(T, cfg.window, execute), cfg.action_dim)
    assert noise.shape[0] == math.ceil(T / execute) * cfg.window
    got = chunked_rollout(policy, obs, noise, execute, K)
    assert got.shape == (T, cfg.action_dim)
    assert torch.allclose(got, hand_chunked(policy, obs, noise, execute, K), rtol=1e-5, atol=1e-5)


def test_chunked_rollout_rejects_bad_arguments() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    obs = torch.zeros(5, cfg.obs_dim)
    with pytest.raises(ValueError, match="noise"):
        chunked_rollout(policy, obs, torch.zeros(cfg.window, cfg.action_dim), execute=2)
    with pytest.raises(ValueError, match="execute"):
        chunked_rollout(policy, obs, torch.zeros(cfg.window, cfg.action_dim), execute=cfg.window + 1)


class Recorder(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor(0.5))
        self.timesteps: list[torch.Tensor] = []

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        self.timesteps.append(timestep.detach().clone())
        return self.w * sample


def test_chunked_loss_uses_one_t_for_every_position() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    rec = Recorder()
    policy.model = rec  # type: ignore[assignment]
    B, W = 5, cfg.window
    actions = torch.randn(B, W, cfg.action_dim)
    obs = torch.randn(B, cfg.n_obs_steps, cfg.obs_dim)
    noise = torch.randn(B, W, cfg.action_dim)
    t = torch.tensor([0.0, 0.1, 0.5, 0.9, 1.0])
    loss = chunked_loss(policy, actions, obs, noise=noise, t=t)
    assert len(rec.timesteps) == 1  # one term, no L_Window
    assert torch.equal(rec.timesteps[0], t[:, None].expand(B, W))
    a_t = (1 - t)[:, None, None] * noise + t[:, None, None] * actions
    assert torch.allclose(loss, ((0.5 * a_t - (actions - noise)) ** 2).mean())
    # Drawn times: still one per item, the same at every position.
    rec.timesteps.clear()
    chunked_loss(policy, actions, obs, generator=torch.Generator().manual_seed(1))
    ts = rec.timesteps[0]
    assert torch.equal(ts, ts[:, :1].expand(B, W)) and ts[:, 0].unique().numel() == B


def test_chunked_loss_matches_the_real_network_by_hand() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    B, W = 3, cfg.window
    actions = torch.randn(B, W, cfg.action_dim)
    obs = torch.randn(B, cfg.n_obs_steps, cfg.obs_dim)
    noise = torch.randn(B, W, cfg.action_dim)
    t = torch.tensor([0.2, 0.6, 0.95])
    tv = t[:, None].expand(B, W)
    x = (1 - tv[..., None]) * noise + tv[..., None] * actions
    expect = ((policy.model(x, tv, obs.reshape(B, -1)) - (actions - noise)) ** 2).mean()
    assert torch.allclose(chunked_loss(policy, actions, obs, noise=noise, t=t), expect, atol=1e-6)


def test_golden_file_layout(tmp_path: Path) -> None:
    cfg = small_config()
    policy = random_policy(cfg, seed=9)
    T, execute, K = 10, 4, 3
    lo = policy.normalizer.params_dict["obs"]["input_stats"]["min"]
    obs = lo + torch.rand(T, cfg.obs_dim)
    path = write_chunked_golden(policy, tmp_path / "io.safetensors", obs, seed=4, execute=execute, euler_steps=K)
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        io = {k: f.get_tensor(k) for k in f.keys()}
    assert meta == {"sampler": "chunked", "execute": "4", "euler_steps": "3", "window": str(cfg.window)}
    assert set(io) == {"roll.obs", "roll.noise", "roll.action"}
    assert io["roll.noise"].shape == (3 * cfg.window, cfg.action_dim)  # ceil(10 / 4) = 3 replans
    assert io["roll.action"].shape == (T, cfg.action_dim)
    assert all(v.dtype == torch.float32 for v in io.values())
    with torch.no_grad():
        again = hand_chunked(policy, io["roll.obs"], io["roll.noise"], execute, K)
    assert torch.allclose(io["roll.action"], again, rtol=1e-5, atol=1e-5)


def test_chunked_calibration_follows_the_sampler_path() -> None:
    cfg = small_config()
    policy = random_policy(cfg, seed=2)
    execute, K = 4, 5
    obs = [torch.rand(9, cfg.obs_dim), torch.rand(4, cfg.obs_dim)]
    calib = chunked_path_inputs(policy, obs, seed=0, execute=execute, euler_steps=K)
    n = (3 + 1) * K  # ceil(9/4) + ceil(4/4) plans, K evaluations each
    assert calib["net.sample"].shape == (n, cfg.window, cfg.action_dim)
    assert calib["net.global_cond"].shape == (n, cfg.n_obs_steps * cfg.obs_dim)
    expect_t = torch.tensor([i / K for i in range(K)] * 4)
    assert torch.equal(calib["net.timestep"], expect_t[:, None].expand(n, cfg.window))
