"""Streaming Diffusion Policy on the SFP network (`sfp_train.sdp`): the per-position DDPM step
against diffusers' scheduler, the schedule's levels and periodicity, the loss, and a training
run into a bundle the runtime takes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from conftest import ddpm_scheduler, nudged
from sfp_train import SfpConfig, SfpPolicy, load_bundle
from sfp_train.demos import save_demos
from sfp_train.dp import alphas_cumprod
from sfp_train.sdp import (CONSTANT_WEIGHT, StreamingSampler, chunks, ddpm_step, evaluations_per_call, noise_rows,
                           regime_is_constant, sdp_loss, start_levels, streaming_rollout, training_levels)
from sfp_train.toy import expert_demos
from sfp_train.train import TrainConfig, train

diffusers = pytest.importorskip("diffusers")
pytestmark = pytest.mark.usefixtures("one_thread")

CONFIG = SfpConfig(action_dim=2, obs_dim=4, n_obs_steps=2, window=8, down_dims=(8, 16), kernel_size=3,
                   n_groups=4, diffusion_step_embed_dim=8, time_embed_scale=1.0)


def random_policy(seed: int = 5) -> SfpPolicy:
    return nudged(SfpPolicy, CONFIG, seed)


ddpm = ddpm_scheduler


def test_levels_rise_chunk_by_chunk_and_the_schedule_is_periodic() -> None:
    assert start_levels(16, 8).tolist() == [49] * 8 + [99] * 8
    assert start_levels(8, 4).tolist() == [49] * 4 + [99] * 4
    assert start_levels(16, 4).tolist() == [24] * 4 + [49] * 4 + [74] * 4 + [99] * 4
    assert start_levels(16, 16).tolist() == [99] * 16  # one chunk: plain 100-step DDPM
    assert start_levels(10, 4).tolist() == [49] * 4 + [99] * 6  # the tail joins the last chunk
    for window, execute in ((16, 8), (16, 4), (8, 4), (10, 4)):
        h, e, levels = chunks(window, execute), evaluations_per_call(window, execute), start_levels(window, execute)
        assert e * h == 100
        # After a call, the kept chunks 1 … h−1 sit where chunks 0 … h−2 start the next one.
        keep = (h - 1) * execute
        assert torch.equal(levels[execute:execute + keep] - e, levels[:keep])
        assert int(levels[:execute].min()) - (e - 1) == 0  # the executed chunk's last step is k = 0
    with pytest.raises(ValueError, match="divide"):
        chunks(16, 5)  # h = 3 does not divide 100
    with pytest.raises(ValueError, match="execute"):
        chunks(8, 9)
    assert noise_rows(9, 8, 4) == 3 * 51 * 8


@pytest.mark.parametrize("k", [0, 1, 49, 50, 98, 99])
def test_a_step_is_diffusers_ddpm(k: int) -> None:
    gen = torch.Generator().manual_seed(k)
    x = torch.randn(CONFIG.window, CONFIG.action_dim, generator=gen) * 1.5
    eps = torch.randn(CONFIG.window, CONFIG.action_dim, generator=gen)
    s = ddpm()
    s.set_timesteps(100)
    expected = s.step(eps, k, x, generator=torch.Generator().manual_seed(77)).prev_sample
    z = torch.randn(x.shape, generator=torch.Generator().manual_seed(77))
    ks = torch.full((CONFIG.window,), k, dtype=torch.long)
    assert torch.allclose(ddpm_step(x, eps, ks, z), expected, rtol=1e-5, atol=1e-6)


def test_mixed_levels_step_each_position_as_its_own_level() -> None:
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(CONFIG.window, CONFIG.action_dim, generator=gen)
    eps = torch.randn(CONFIG.window, CONFIG.action_dim, generator=gen)
    z = torch.randn(CONFIG.window, CONFIG.action_dim, generator=gen)
    ks = torch.tensor([0, 3, 17, 49, 50, 64, 98, 99])
    mixed = ddpm_step(x, eps, ks, z)
    for p, k in enumerate(ks.tolist()):
        alone = ddpm_step(x, eps, torch.full_like(ks, k), z)
        assert torch.equal(mixed[p], alone[p])


def test_the_loss_noises_each_position_at_its_level() -> None:
    policy = random_policy()
    actions = torch.rand(4, CONFIG.window, CONFIG.action_dim) * 2 - 1
    obs = torch.rand(4, CONFIG.n_obs_steps, CONFIG.obs_dim)
    noise = torch.randn_like(actions)
    t = torch.tensor([0.0, 0.3, 0.7, 0.999])
    for constant in (True, False):
        k = training_levels(t, CONFIG.window, 4, constant)
        if constant:
            assert k.tolist() == [[v] * 8 for v in (0, 30, 70, 99)]
        else:  # j = ⌊50 t⌋: 0, 15, 35, 49 below the staircase [49]*4 + [99]*4
            assert k.tolist() == [[49 - j] * 4 + [99 - j] * 4 for j in (0, 15, 35, 49)]
        noisy = torch.stack([ddpm().add_noise(actions[b], noise[b], k[b]) for b in range(4)])
        expected = torch.nn.functional.mse_loss(policy.model(noisy, k.float(), policy.global_cond(obs)), noise)
        assert torch.allclose(sdp_loss(policy, actions, obs, constant, 4, noise, t), expected, rtol=1e-6, atol=1e-7)


def test_regimes_are_drawn_per_step_at_the_official_weights() -> None:
    draws = [regime_is_constant(0, s) for s in range(4000)]
    assert draws == [regime_is_constant(0, s) for s in range(4000)]  # a pure function
    assert abs(sum(draws) / len(draws) - CONSTANT_WEIGHT) < 0.02


def test_a_rollout_is_the_calls_it_describes() -> None:
    """The rollout against a hand-written loop of the documented calls."""
    policy = random_policy()
    execute, steps = 4, 9
    gen = torch.Generator().manual_seed(11)
    obs = torch.rand(steps, CONFIG.obs_dim, generator=gen)
    noise = torch.randn(noise_rows(steps, CONFIG.window, execute), CONFIG.action_dim, generator=gen)
    got = streaming_rollout(policy, obs, noise, execute)
    blocks = noise.view(3, 51, CONFIG.window, CONFIG.action_dim)
    levels = start_levels(CONFIG.window, execute)
    ac = alphas_cumprod()
    norm = policy.normalizer
    x = None
    expected = []
    for call in range(3):
        if x is None:
            x = (1 - ac[levels]).sqrt().unsqueeze(-1) * blocks[call, 0]
        else:
            x = torch.cat([x[4:8], blocks[call, 0, 4:]])
        k_obs = [max(call * execute - 1, 0), call * execute]
        cond = policy.global_cond(norm.normalize("obs", obs[k_obs].unsqueeze(0)))
        with torch.no_grad():
            for i in range(50):
                eps = policy.model(x.unsqueeze(0), (levels - i).float().unsqueeze(0), cond)[0]
                x = ddpm_step(x, eps, levels - i, blocks[call, 1 + i])
        expected.extend(norm.unnormalize("action", x[r]) for r in range(execute))
    assert torch.equal(got, torch.stack(expected)[:steps])
    with pytest.raises(ValueError, match="noise must be"):
        streaming_rollout(policy, obs, noise[:-1], execute)
    assert StreamingSampler(policy, execute).evals == 50


def test_sdp_trains_into_a_spec_bundle(tmp_path: Path) -> None:
    demos = save_demos(expert_demos(8, seed=0), tmp_path / "toy.safetensors")
    cfg = TrainConfig(mode="sdp", window=8, n_obs_steps=2, down_dims=(8, 16), kernel_size=3, n_groups=4, dsed=8,
                      steps=40, batch=32, lr=3e-3, warmup=2, execute=4, calib_episodes=2, calib_steps=9,
                      progress=False, threads=1)
    res = train(cfg, demos, tmp_path / "sdp")
    assert res.finished and sum(res.losses[-5:]) < sum(res.losses[:5])
    config = json.loads((tmp_path / "sdp" / "config.json").read_text())
    assert (config["sampler"], config["execute"], config["time_embed_scale"]) == ("streaming", 4, 1.0)
    load_bundle(tmp_path / "sdp")  # a plain docs/spec.md §5 bundle
    with pytest.raises(ValueError, match="divide"):
        TrainConfig(mode="sdp", window=16, execute=5)
    sfp = pytest.importorskip("sfp", reason="the sfp package is not installed (scripts/setup.sh builds it)")
    blob = sfp.Blob.convert(tmp_path / "sdp")  # the runtime takes the SDP bundle as it is
    assert (blob.config["sampler"], blob.config["execute"]) == ("streaming", 4)
    runtime = sfp.Policy(blob)
    runtime.reset(0)
    assert runtime.evaluations_next_step == 50
