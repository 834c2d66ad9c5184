"""Expert demonstrations of an arm task, in the demo formats the 2-D tasks use."""

from __future__ import annotations

import json
import time

import numpy as np
import torch

from ..demos import Demos
from .experts import expert
from .tasks import CONTROL_HZ, ArmEnv, ArmTask


def input_features(spec: ArmTask) -> dict[str, dict]:
    """LeRobot's `input_features` for the task's observation: each robosuite key in the order
    the vector concatenates them (`type` STATE, `shape`)."""
    return {key: {"type": "STATE", "shape": [n]} for key, n in spec.obs_keys}


def record(spec: ArmTask, episodes: int, first_seed: int = 0, progress: bool = False) -> tuple[Demos, dict]:
    """`episodes` expert episodes from seeds `first_seed, ...`; failed ones are dropped (and
    named in the metadata). Returns the demos and a summary (successes, time)."""
    env = ArmEnv(spec)
    obs, act, ends, dropped, lengths = [], [], [], [], []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"{spec.name} expert", unit="episode")
    for seed in range(first_seed, first_seed + episodes):
        o = env.reset(seed)
        ex = expert(env)
        ep_obs, ep_act = [], []
        for _ in range(spec.horizon):
            a = ex.act()
            ep_obs.append(o)
            ep_act.append(a.astype(np.float32))
            o = env.step(a)
            if env.success():
                break
        if env.success():
            obs += ep_obs
            act += ep_act
            ends.append(len(obs))
            lengths.append(len(ep_obs))
        else:
            dropped.append(seed)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0
    if not ends:
        raise RuntimeError(f"{spec.name}: the expert failed every episode")
    summary = {
        "task": spec.name,
        "episodes": episodes,
        "first_seed": first_seed,
        "successes": len(ends),
        "success_rate": len(ends) / episodes,
        "dropped_seeds": dropped,
        "mean_steps": float(np.mean(lengths)),
        "seconds": seconds,
    }
    metadata = {
        "task": spec.name,
        "control_hz": str(CONTROL_HZ),
        "action_dim": "7",
        "obs_dim": str(spec.obs_dim),
        "episodes": str(len(ends)),
        "first_seed": str(first_seed),
        "dropped_seeds": json.dumps(dropped),
        "simulator": "robosuite " + __import__("robosuite").__version__ + ", mujoco " + __import__("mujoco").__version__,
        "input_features": json.dumps(input_features(spec)),
        "generation_seconds": f"{seconds:.1f}",
    }
    demos = Demos(
        torch.from_numpy(np.stack(obs)),
        torch.from_numpy(np.stack(act)),
        torch.tensor(ends, dtype=torch.int64),
        metadata,
    )
    return demos, summary
