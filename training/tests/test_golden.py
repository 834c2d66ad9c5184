"""The committed fixtures agree with this reference and have the docs/spec.md §6 layout."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from conftest import FIXTURES_DIR
from sfp_train import load_bundle
from sfp_train.golden import EXTRA_STEPS, FIXTURES, NET_BATCH, make_io, random_policy
from sfp_train.schedule import tau


@pytest.mark.parametrize("fx", FIXTURES, ids=lambda f: f.name)
@torch.no_grad()
def test_fixture_reproduces(fx) -> None:
    d: Path = FIXTURES_DIR / fx.name
    if not (d / "io.safetensors").exists():
        pytest.skip(f"fixture {d} not generated (run python -m sfp_train.golden)")
    policy = load_bundle(d).eval()
    assert policy.config == fx.config
    io = load_file(str(d / "io.safetensors"))
    c = fx.config
    T = c.window + EXTRA_STEPS
    shapes = {
        "net.sample": (NET_BATCH, c.window, c.action_dim), "net.timestep": (NET_BATCH, c.window),
        "net.global_cond": (NET_BATCH, c.n_obs_steps * c.obs_dim), "net.velocity": (NET_BATCH, c.window, c.action_dim),
        "roll.obs": (T, c.obs_dim), "roll.noise": (c.window + T - 1, c.action_dim), "roll.action": (T, c.action_dim),
    }
    assert {k: tuple(v.shape) for k, v in io.items()} == shapes
    assert all(v.dtype == torch.float32 for v in io.values())
    assert torch.equal(io["net.timestep"][0], tau(0, c.window))
    assert any(torch.equal(row, tau(c.window - 1, c.window)) for row in io["net.timestep"])

    v = policy.model(io["net.sample"], io["net.timestep"], io["net.global_cond"])
    assert torch.allclose(v, io["net.velocity"], rtol=0, atol=1e-5)
    a = policy.rollout(io["roll.obs"], io["roll.noise"])
    assert torch.allclose(a, io["roll.action"], rtol=0, atol=1e-5)
    # Observations stay inside the normaliser's range, so normalised obs lie in (-1, 1).
    assert policy.normalizer.normalize("obs", io["roll.obs"]).abs().max() < 1.0


@pytest.mark.parametrize("fx", FIXTURES[1:], ids=lambda f: f.name)
def test_generation_is_deterministic(fx) -> None:
    a = make_io(random_policy(fx.config, fx.seed), fx.seed)
    b = make_io(random_policy(fx.config, fx.seed), fx.seed)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_policies_are_perturbed() -> None:
    policy = random_policy(FIXTURES[1].config, FIXTURES[1].seed)
    for name, p in policy.state_dict().items():
        assert not torch.all(p == 0), name
        assert not torch.all(p == 1), name
    nrm = policy.normalizer.params_dict["action"]
    assert len(set(nrm["scale"].tolist())) == policy.config.action_dim
