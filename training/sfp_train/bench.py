"""CPU latency of the PyTorch reference: a baseline for the Rust runtime's numbers.

Run as `python -m sfp_train.bench [--out FILE.json]`. Single thread, eval mode, no_grad,
batch 1; reports the median of one steady-state control step (one network evaluation
plus the Euler update) and of the warm-up (W evaluations).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any, Callable

import torch

from .config import SfpConfig
from .policy import SfpPolicy

SIZES: tuple[tuple[tuple[int, ...], int], ...] = (
    ((16, 32, 64), 3),
    ((32, 64, 128), 3),
    ((64, 128, 256), 5),
)


def median_us(fn: Callable[[], Any], warmup: int, repeats: int) -> float:
    """Median wall time of `fn` in microseconds, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - start) / 1e3)
    return statistics.median(samples)


@torch.no_grad()
def bench_one(down_dims: tuple[int, ...], kernel_size: int, repeats: int) -> dict[str, Any]:
    cfg = SfpConfig(action_dim=2, obs_dim=20, n_obs_steps=2, window=16, down_dims=down_dims,
                    kernel_size=kernel_size, n_groups=8, diffusion_step_embed_dim=32, time_embed_scale=100.0)
    torch.manual_seed(0)
    policy = SfpPolicy(cfg).eval()
    cond = torch.randn(1, cfg.n_obs_steps * cfg.obs_dim)
    noise = torch.randn(1, cfg.window, cfg.action_dim)
    a = policy.warmup(noise, cond)
    step_us = median_us(lambda: policy.steady_step(a, cond), warmup=50, repeats=repeats)
    warm_us = median_us(lambda: policy.warmup(noise, cond), warmup=5, repeats=max(repeats // 10, 20))
    return {
        "down_dims": list(down_dims),
        "kernel_size": kernel_size,
        "params": sum(p.numel() for p in policy.model.parameters()),
        "step_us_median": round(step_us, 1),
        "warmup_us_median": round(warm_us, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    parser.add_argument("--repeats", type=int, default=500, help="timed steady-state steps per size")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = [bench_one(dd, k, args.repeats) for dd, k in SIZES]
    print(f"torch {torch.__version__}, 1 thread, batch 1, D=2 O=20 H=2 W=16 dsed=32 n_groups=8")
    print(f"{'down_dims':<16} {'k':>2} {'params':>9} {'step us':>10} {'warm-up us':>12}")
    for r in results:
        print(f"{str(r['down_dims']):<16} {r['kernel_size']:>2} {r['params']:>9} "
              f"{r['step_us_median']:>10.1f} {r['warmup_us_median']:>12.1f}")
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
