"""Offline evaluation of a bundle on held-out demonstrations: how far its actions are from the dataset's.

    python -m sfp_train.train evaluate --bundle BUNDLE --demos DEMOS [--episodes 40:50] [--json FILE]

Each selected episode is replayed open loop: the bundle's own sampler (shifted, chunked, ddim
or streaming, as its `config.json` says) sees the episode's recorded observations, one per
control step, with seeded noise, and its actions are compared with the recorded actions.

- **per step**: the executed action `a_k` against the demonstration's action `k`, every step
  of every episode (and, in the JSON, the RMSE by step index `k`);
- **per horizon position** `w`: the plan's entry `w` against the demonstration's action
  `k + w`. For the shifted sampler the plan is the window after each step, whose position
  `w` sits at flow time `1 − w/W` (only position 0 is fully denoised); for the chunked, DDIM
  and streaming samplers it is each fresh plan, at every replan.

Errors are in raw action units and as a fraction of the action range (the raw width the
bundle's normaliser maps onto `[-1, 1]`, the unit `sfp-export eval` uses). Without
`--episodes`, the episodes the bundle was trained without (`train.json`'s
`holdout_episodes`, from `python -m sfp_train.train --holdout N`) are used, else every episode
(with a warning: those are training data).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .samplers import BundleSampler


@dataclass
class _Acc:
    """Running sums of squared / absolute errors (raw and relative) and the maximum."""

    n: int = 0
    sq: float = 0.0
    sq_rel: float = 0.0
    abs_sum: float = 0.0
    rel_sum: float = 0.0
    max_rel: float = 0.0

    def add(self, err: torch.Tensor, rel: torch.Tensor) -> None:
        self.n += err.numel()
        self.sq += float((err ** 2).sum())
        self.sq_rel += float((rel ** 2).sum())
        self.abs_sum += float(err.abs().sum())
        self.rel_sum += float(rel.sum())
        if rel.numel():
            self.max_rel = max(self.max_rel, float(rel.abs().max()))

    def summary(self) -> dict[str, float]:
        n = max(1, self.n)
        return {"values": self.n, "rmse": math.sqrt(self.sq / n), "mae": self.abs_sum / n,
                "rmse_of_range": math.sqrt(self.sq_rel / n), "max_of_range": self.max_rel,
                "mean_of_range": self.rel_sum / n}


@dataclass
class OfflineResult:
    bundle: str
    sampler: str
    episodes: list[int]
    steps: int
    per_step: dict[str, float]
    per_dim_rmse_of_range: list[float]
    per_position: list[dict[str, float]]
    by_step_rmse_of_range: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def parse_episodes(spec: str, n_episodes: int) -> list[int]:
    """`"3"`, `"40:50"` (Python slice, negative allowed: `"-5:"`), or a comma list of those."""
    picks: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if ":" in part:
            lo, hi = part.split(":", 1)
            picks.extend(range(n_episodes)[slice(int(lo) if lo else None, int(hi) if hi else None)])
        elif part:
            e = int(part)
            if not -n_episodes <= e < n_episodes:
                raise ValueError(f"--episodes: episode {e} is out of range (the demos have {n_episodes})")
            picks.append(e % n_episodes)
    if not picks:
        raise ValueError(f"--episodes {spec!r} selects no episode (the demos have {n_episodes})")
    return sorted(set(picks))


@torch.no_grad()
def evaluate(bundle: str | Path, demos: Any, episodes: list[int], seed: int = 0) -> OfflineResult:
    """Replay `episodes` of `demos` (a `Demos`) through the bundle's sampler (module docstring)."""
    s = BundleSampler.load(bundle)
    c = s.policy.config
    if demos.obs_dim != c.obs_dim or demos.action_dim != c.action_dim:
        raise ValueError(f"the demos have O = {demos.obs_dim}, D = {demos.action_dim}; the bundle expects "
                         f"O = {c.obs_dim}, D = {c.action_dim}")
    scale = s.policy.normalizer.params_dict["action"]["scale"].detach()
    action_range = 2.0 / scale.abs()
    per_step, per_dim_sq = _Acc(), torch.zeros(c.action_dim, dtype=torch.float64)
    positions = [_Acc() for _ in range(c.window)]
    by_step: list[_Acc] = []
    gen = torch.Generator().manual_seed(seed)
    total = 0
    for e in episodes:
        obs, act = demos.episode(e)
        T = obs.shape[0]
        for k, (action, plan) in enumerate(s.episode(obs, gen)):
            err = action - act[k]
            rel = err / action_range
            per_step.add(err, rel)
            per_dim_sq += rel.double() ** 2
            while len(by_step) <= k:
                by_step.append(_Acc())
            by_step[k].add(err, rel)
            if plan is not None:
                for w in range(min(c.window, T - k)):
                    perr = plan[w] - act[k + w]
                    positions[w].add(perr, perr / action_range)
        total += T
    return OfflineResult(
        bundle=str(bundle), sampler=s.sampler, episodes=episodes, steps=total, per_step=per_step.summary(),
        per_dim_rmse_of_range=[math.sqrt(float(v) / max(1, total)) for v in per_dim_sq],
        per_position=[p.summary() for p in positions if p.n],
        by_step_rmse_of_range=[b.summary()["rmse_of_range"] for b in by_step],
    )


def report(r: OfflineResult) -> str:
    p = r.per_step
    lines = [
        f"{r.bundle} ({r.sampler} sampler) on {len(r.episodes)} episodes, {r.steps} steps, open loop:",
        f"  per step: RMSE {p['rmse']:.4g} ({p['rmse_of_range']:.4f} of the action range), MAE {p['mae']:.4g}, "
        f"max {p['max_of_range']:.4f} of the range, mean (bias) {p['mean_of_range']:+.4f} of the range",
        "  per dimension, RMSE of the range: " + ", ".join(f"{v:.4f}" for v in r.per_dim_rmse_of_range),
        "  per horizon position w (plan entry w against demo action k + w), RMSE of the range:",
    ]
    row = [f"{w}: {q['rmse_of_range']:.4f}" for w, q in enumerate(r.per_position)]
    lines += ["    " + "  ".join(row[i:i + 8]) for i in range(0, len(row), 8)]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from .demos import load_demos

    p = argparse.ArgumentParser(prog="python -m sfp_train.train evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bundle", type=Path, required=True, help="bundle directory (config.json, model.safetensors)")
    p.add_argument("--demos", type=Path, required=True, help="demonstrations, any format the trainer reads")
    p.add_argument("--obs-key", help="LeRobot / Zarr: the observation column(s), as for training")
    p.add_argument("--action-key", help="LeRobot / Zarr: the action column, as for training")
    p.add_argument("--episodes", help="episodes to replay: '7', '40:50', '-5:' or a comma list "
                                      "(default: the bundle's held-out episodes, else all)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--json", type=Path, help="also write the full result (incl. RMSE by step index) here")
    args = p.parse_args(argv)
    try:
        demos = load_demos(args.demos, args.obs_key, args.action_key)
        if args.episodes:
            episodes = parse_episodes(args.episodes, demos.n_episodes)
        else:
            summary = args.bundle / "train.json"
            held = json.loads(summary.read_text()).get("holdout_episodes") if summary.exists() else None
            if held:
                episodes = [int(e) for e in held]
                if max(episodes) >= demos.n_episodes:
                    raise ValueError(f"train.json's holdout_episodes go up to {max(episodes)}, but the demos "
                                     f"have {demos.n_episodes} episodes: pass --episodes")
            else:
                episodes = list(range(demos.n_episodes))
                print("evaluate: the bundle records no held-out episodes (train with --holdout N, or pass "
                      "--episodes): evaluating on every episode, training data included", file=sys.stderr)
        result = evaluate(args.bundle, demos, episodes, args.seed)
    except (ValueError, FileNotFoundError, NotADirectoryError, PermissionError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    print(report(result))
    if args.json:
        args.json.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        print(f"wrote {args.json}")
