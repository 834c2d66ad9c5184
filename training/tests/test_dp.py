"""Diffusion Policy on the SFP network (`sfp_train.dp`): the scheduler maths against diffusers'
own schedulers, the folded bundle layout against the scalar encoder, and a training run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from conftest import ddpm_scheduler, nudged
from sfp_train import SfpConfig, load_bundle
from sfp_train.demos import save_demos
from sfp_train.dp import (DEFAULT_DDIM_STEPS, DdimSampler, DpPolicy, alphas_cumprod, chunk_steps, ddim_plan,
                          ddim_rollout, ddim_timesteps, dp_loss)
from sfp_train.toy import evaluate, expert_demos
from sfp_train.train import TrainConfig, train

diffusers = pytest.importorskip("diffusers")
pytestmark = pytest.mark.usefixtures("one_thread")

CONFIG = SfpConfig(action_dim=2, obs_dim=4, n_obs_steps=2, window=8, down_dims=(8, 16), kernel_size=3,
                   n_groups=4, diffusion_step_embed_dim=8, time_embed_scale=1.0)


def random_dp(seed: int = 3) -> DpPolicy:
    return nudged(DpPolicy, CONFIG, seed)


ddpm = ddpm_scheduler


def ddim() -> object:
    return diffusers.DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                                   set_alpha_to_one=True, steps_offset=0, prediction_type="epsilon")


def test_the_schedule_is_diffusers() -> None:
    assert torch.equal(alphas_cumprod(), ddpm().alphas_cumprod)
    for steps in (1, 4, 10, 16, 100):
        s = ddim()
        s.set_timesteps(steps)
        assert ddim_timesteps(steps) == s.timesteps.tolist()


def test_the_training_noise_is_diffusers_add_noise() -> None:
    policy = random_dp()
    actions = torch.rand(5, CONFIG.window, CONFIG.action_dim) * 2 - 1
    obs = torch.rand(5, CONFIG.n_obs_steps, CONFIG.obs_dim)
    noise = torch.randn_like(actions)
    t = torch.tensor([0.0, 0.2, 0.555, 0.999, 0.5])
    k = torch.tensor([0, 20, 55, 99, 50])
    noisy = ddpm().add_noise(actions, noise, k)
    expected = torch.nn.functional.mse_loss(
        policy.model(noisy, chunk_steps(k, CONFIG.window), policy.global_cond(obs)), noise)
    assert torch.allclose(dp_loss(policy, actions, obs, noise, t), expected, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("steps", [1, 5, DEFAULT_DDIM_STEPS])
def test_a_plan_is_diffusers_ddim(steps: int) -> None:
    policy = random_dp()
    gen = torch.Generator().manual_seed(steps)
    block = torch.randn(3, CONFIG.window, CONFIG.action_dim, generator=gen)
    cond = torch.rand(3, CONFIG.n_obs_steps * CONFIG.obs_dim, generator=gen) * 2 - 1
    s = ddim()
    s.set_timesteps(steps)
    a = block.clone()
    with torch.no_grad():
        for k in s.timesteps:
            eps = policy.model(a, torch.full((3, CONFIG.window), float(k)), cond)
            a = s.step(eps, k, a, eta=0.0).prev_sample
    assert torch.allclose(ddim_plan(policy, block, cond, steps), a, rtol=1e-5, atol=1e-6)


def test_the_folded_network_is_the_same_function() -> None:
    policy = random_dp()
    plain = policy.folded().eval()
    assert plain.model.diffusion_step_encoder[1].weight.shape == (4 * 8, CONFIG.window * 8)
    gen = torch.Generator().manual_seed(1)
    sample = torch.randn(6, CONFIG.window, CONFIG.action_dim, generator=gen)
    k = torch.tensor([0, 10, 30, 50, 90, 99])
    cond = torch.rand(6, CONFIG.n_obs_steps * CONFIG.obs_dim, generator=gen)
    with torch.no_grad():
        a = policy.model(sample, chunk_steps(k, CONFIG.window), cond)
        b = plain.model(sample, chunk_steps(k, CONFIG.window), cond)
    assert torch.allclose(a, b, rtol=1e-5, atol=1e-6), float((a - b).abs().max())
    obs = torch.rand(11, CONFIG.obs_dim, generator=gen)
    noise = torch.randn(16, CONFIG.action_dim, generator=gen)
    assert torch.allclose(ddim_rollout(policy, obs, noise), ddim_rollout(plain, obs, noise), atol=1e-5)
    with pytest.raises(ValueError, match="one diffusion step"):
        policy.model(sample, torch.rand(6, CONFIG.window), cond)


def test_dp_trains_into_a_spec_bundle(tmp_path: Path) -> None:
    demos = save_demos(expert_demos(8, seed=0), tmp_path / "toy.safetensors")
    cfg = TrainConfig(mode="dp", window=8, n_obs_steps=2, down_dims=(8, 16), kernel_size=3, n_groups=4, dsed=8,
                      steps=40, batch=32, lr=3e-3, warmup=2, calib_episodes=2, calib_steps=10, progress=False,
                      threads=1)
    res = train(cfg, demos, tmp_path / "dp")
    assert res.finished and sum(res.losses[-5:]) < sum(res.losses[:5])
    config = json.loads((tmp_path / "dp" / "config.json").read_text())
    assert (config["sampler"], config["execute"], config["ddim_steps"]) == ("ddim", 8, 10)
    assert config["time_embed_scale"] == 1.0
    policy = load_bundle(tmp_path / "dp")  # a plain docs/spec.md §5 bundle
    result = evaluate(policy, "ddim", n_episodes=2, execute=8, euler_steps=10)
    assert 0.0 <= result["success_rate"] <= 1.0
    sampler = DdimSampler(policy)
    assert sampler.euler_steps == DEFAULT_DDIM_STEPS
    sfp = pytest.importorskip("sfp", reason="the sfp package is not installed (scripts/setup.sh builds it)")
    blob = sfp.Blob.convert(tmp_path / "dp")  # the runtime takes the DP bundle as it is
    assert (blob.config["sampler"], blob.config["execute"], blob.config["ddim_steps"]) == ("ddim", 8, 10)
    runtime = sfp.Policy(blob)
    runtime.reset(0)
    assert runtime.evaluations_next_step == 10
