"""Shared helpers for the sfp_train tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from sfp_train import SfpConfig

FIXTURES_DIR = Path(__file__).resolve().parents[2] / "tests" / "fixtures"

# Shapes the tests sweep: (D, O, H, W, down_dims, k, n_groups, dsed, time_embed_scale).
SHAPES = [
    SfpConfig(2, 20, 2, 16, (32, 64, 128), 3, 8, 32, 100.0),
    SfpConfig(3, 5, 3, 8, (16, 32), 5, 4, 16, 50.0),
    SfpConfig(4, 7, 1, 16, (16, 24, 32, 40), 3, 4, 8, 10.0),
    SfpConfig(1, 3, 2, 5, (8,), 7, 2, 4, 1.0),
    SfpConfig(8, 2, 2, 4, (8, 8), 3, 8, 6, 3.0),  # down_dims[0] == D is not required; equal dims: no residual_conv
]


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


@pytest.fixture
def one_thread() -> Iterator[None]:
    """One torch thread for the test: with batch-1 loops and tiny nets a second thread only adds
    synchronisation (and stalls on a busy machine). Restores the thread count afterwards."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def small_config() -> SfpConfig:
    return SfpConfig(2, 3, 2, 8, (8, 16), 3, 4, 8, 20.0)


def nudged(policy_class: type, config: SfpConfig, seed: int) -> torch.nn.Module:
    """A seeded `policy_class(config)` in eval mode with every parameter moved off its init
    (`+ 0.05·randn`), so biases and norms are non-trivial in scheduler tests."""
    torch.manual_seed(seed)
    policy = policy_class(config).eval()
    with torch.no_grad():
        for p in policy.model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return policy


def ddpm_scheduler() -> object:
    """diffusers' DDPM scheduler as diffusion_policy configures it (100 steps, squaredcos_cap_v2,
    ε-prediction, clipped, fixed_small): the oracle of the DP and SDP maths."""
    import diffusers

    return diffusers.DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                                   prediction_type="epsilon", variance_type="fixed_small")
