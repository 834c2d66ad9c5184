"""Sampler (docs/spec.md §3), loss (docs/spec.md §2) and normaliser behaviour."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from conftest import SHAPES, small_config
from sfp_train import SfpConfig, SfpPolicy
from sfp_train.golden import random_policy


def hand_rollout(policy: SfpPolicy, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """docs/spec.md §3 unrolled from scratch: per-position times tracked explicitly, nothing from sfp_train.schedule."""
    c = policy.config
    W, H, T = c.window, c.n_obs_steps, obs.shape[0]
    nrm = policy.normalizer.params_dict
    o_scale, o_off = nrm["obs"]["scale"], nrm["obs"]["offset"]
    a_scale, a_off = nrm["action"]["scale"], nrm["action"]["offset"]

    def cond(k: int) -> torch.Tensor:
        rows = [obs[max(0, k - H + 1 + j)] * o_scale + o_off for j in range(H)]  # oldest first
        return torch.cat(rows).unsqueeze(0)

    def times(global_t: float) -> torch.Tensor:
        return torch.tensor([[min(max(global_t - w / W, 0.0), 1.0) for w in range(W)]])

    actions = []
    a = noise[:W].clone().unsqueeze(0)
    t_now = times(0.0)
    for i in range(W):
        t_next = times((i + 1) / W)
        a = a + policy.model(a, t_now, cond(0)) * (t_next - t_now).unsqueeze(-1)
        t_now = t_next
    actions.append((a[0, 0] - a_off) / a_scale)
    for k in range(1, T):
        a = torch.cat([a[:, 1:], noise[W + k - 1].view(1, 1, -1)], dim=1)
        t_now = torch.cat([t_now[:, 1:], torch.zeros(1, 1)], dim=1)
        t_next = (t_now + 1.0 / W).clamp(max=1.0)
        a = a + policy.model(a, t_now, cond(k)) * (t_next - t_now).unsqueeze(-1)
        t_now = t_next
        actions.append((a[0, 0] - a_off) / a_scale)
    return torch.stack(actions)


@pytest.mark.parametrize("cfg", SHAPES, ids=lambda c: str(list(c.down_dims)))
@torch.no_grad()
def test_rollout_matches_hand_unrolled(cfg: SfpConfig) -> None:
    policy = random_policy(cfg, seed=7)
    T = cfg.window + 5
    lo = policy.normalizer.params_dict["obs"]["input_stats"]["min"]
    obs = lo + torch.rand(T, cfg.obs_dim)
    noise = torch.randn(cfg.window + T - 1, cfg.action_dim)
    got = policy.rollout(obs, noise)
    assert got.shape == (T, cfg.action_dim)
    assert torch.allclose(got, hand_rollout(policy, obs, noise), rtol=1e-5, atol=1e-5)


class ConstantVelocity(nn.Module):
    """Stand-in network: velocity c everywhere; records what the sampler feeds it."""

    def __init__(self, c: torch.Tensor) -> None:
        super().__init__()
        self.c = c
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        self.calls.append((timestep.clone(), global_cond.clone()))
        return self.c.expand_as(sample)


def test_rollout_with_constant_velocity_is_analytic() -> None:
    """With v = c every emitted action is noise row k + c (unnormalised): each row integrates exactly 1."""
    cfg = small_config()
    policy = random_policy(cfg, seed=3)
    c = torch.tensor([0.25, -0.5])
    fake = ConstantVelocity(c)
    policy.model = fake  # type: ignore[assignment]
    W, H, T = cfg.window, cfg.n_obs_steps, cfg.window + 4
    obs = torch.randn(T, cfg.obs_dim)
    noise = torch.randn(W + T - 1, cfg.action_dim)
    got = policy.rollout(obs, noise)
    nrm = policy.normalizer
    assert torch.allclose(got, nrm.unnormalize("action", noise[:T] + c), atol=1e-5)

    assert len(fake.calls) == W + T - 1  # W warm-up evaluations, then one per step
    for i, (t, _) in enumerate(fake.calls):
        expect = torch.tensor([min(max((min(i, W - 1) - w) / W, 0.0), 1.0) for w in range(W)])
        assert torch.allclose(t[0], expect)
    o_norm = nrm.normalize("obs", obs)
    for n_call, (_, g) in enumerate(fake.calls):
        k = max(0, n_call - W + 1)
        hist = [o_norm[max(0, k - H + 1 + j)] for j in range(H)]
        assert torch.allclose(g[0], torch.cat(hist))


def test_rollout_rejects_bad_noise() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    with pytest.raises(ValueError):
        policy.rollout(torch.zeros(4, cfg.obs_dim), torch.zeros(cfg.window + 4, cfg.action_dim))


def test_loss_terms_by_hand() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    W, B = cfg.window, 3
    actions = torch.randn(B, W, cfg.action_dim)
    obs = torch.randn(B, cfg.n_obs_steps, cfg.obs_dim)
    noise = torch.randn(B, W, cfg.action_dim)
    t = torch.tensor([0.0, 0.4, 1.0])
    terms = policy.compute_loss(actions, obs, noise=noise, t=t)
    cond = obs.reshape(B, -1)

    def mse(tw: torch.Tensor) -> torch.Tensor:
        x = (1 - tw[..., None]) * noise + tw[..., None] * actions
        return ((policy.model(x, tw, cond) - (actions - noise)) ** 2).mean()

    w = torch.arange(W) / W
    tw = (t[:, None] - w).clamp(0, 1)
    steady = ((W - 1) / W - w).clamp(0, 1).expand(B, W)
    assert torch.allclose(terms.cfm, mse(tw), atol=1e-6)
    assert torch.allclose(terms.window, mse(steady), atol=1e-6)
    assert torch.allclose(terms.total, terms.cfm + terms.window)
    # L_Window is L_CFM at t = (W-1)/W.
    same = policy.compute_loss(actions, obs, noise=noise, t=torch.full((B,), (W - 1) / W))
    assert torch.allclose(same.cfm, same.window, atol=1e-6)


def test_loss_rng_is_injectable() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    actions = torch.randn(4, cfg.window, cfg.action_dim)
    obs = torch.randn(4, cfg.n_obs_steps, cfg.obs_dim)
    a = policy.compute_loss(actions, obs, generator=torch.Generator().manual_seed(5)).total
    b = policy.compute_loss(actions, obs, generator=torch.Generator().manual_seed(5)).total
    c = policy.compute_loss(actions, obs, generator=torch.Generator().manual_seed(6)).total
    assert a == b and a != c


def test_tiny_overfit_decreases_loss() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    gen = torch.Generator().manual_seed(0)
    actions = torch.randn(4, cfg.window, cfg.action_dim, generator=gen).cumsum(1) * 0.2
    obs = torch.randn(4, cfg.n_obs_steps, cfg.obs_dim, generator=gen)
    # Fixed noise and times make this a plain regression that a tiny net can memorise.
    noise = torch.randn(actions.shape, generator=gen)
    t = torch.rand(4, generator=gen)
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=3e-3)
    losses = []
    for _ in range(40):
        loss = policy.compute_loss(actions, obs, noise=noise, t=t).total
        assert torch.isfinite(loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0], losses
    # The normaliser is data, not a trainable parameter.
    assert not policy.normalizer.params_dict["obs"]["scale"].requires_grad


def test_normalizer_limits() -> None:
    cfg = small_config()
    policy = SfpPolicy(cfg)
    data = torch.randn(100, cfg.obs_dim) * torch.tensor([1.0, 5.0, 0.0]) + 3.0
    nrm = policy.normalizer
    nrm.fit("obs", data)
    x = nrm.normalize("obs", data)
    assert torch.allclose(x[:, :2].amin(0), torch.tensor([-1.0, -1.0]), atol=1e-5)
    assert torch.allclose(x[:, :2].amax(0), torch.tensor([1.0, 1.0]), atol=1e-5)
    assert torch.allclose(x[:, 2], torch.zeros(100))  # constant dimension: centred, scale 1
    p = nrm.params_dict["obs"]
    lo, hi = data.amin(0), data.amax(0)
    assert torch.allclose(p["scale"][:2], 2 / (hi - lo)[:2])
    assert torch.allclose(p["offset"][:2], (-1 - p["scale"] * lo)[:2])
    assert torch.allclose(nrm.unnormalize("obs", x), data, atol=1e-5)
