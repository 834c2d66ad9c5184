"""Closed-loop evaluation of an arm task: the simulator here, the policy on the host runtime
(`sfp.Policy`) or on the emulated MCU over the serial link (`sfp.Device`).

Writes the same JSON record `sfp-eval run` writes (`sfp-eval/src/record.rs`: the keys, one
record per task/policy/target/board merged into the file), so `sfp-eval table` renders arm
rows beside the 2-D ones. An episode ends at the task's success or its horizon; a step the
runtime refuses (an observation beyond the blob's limit, no finite action) ends it as a
failure, and the count of such episodes is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import queue
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .tasks import ArmEnv, task


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval, as `sfp-eval` reports it."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _episode(env: ArmEnv, seed: int, actor) -> dict:
    """One episode; `actor(obs, k)` returns `(action, evals, instructions)` or raises."""
    obs = env.reset(seed)
    steps = evals = instructions = peak = 0
    refused = None
    for k in range(env.spec.horizon):
        try:
            action, e, n = actor(obs, k)
        except Exception as err:  # a refused step (sfp.InputError, sfp.PolicyFailure) ends the episode
            import sfp

            if not isinstance(err, sfp.SfpError) or isinstance(err, sfp.DeviceError):
                raise
            refused = f"{type(err).__name__}: {err}"
            break
        steps += 1
        evals += e
        instructions += n
        if k > 0:
            peak = max(peak, n)
        obs = env.step(np.asarray(action))
        if env.success():
            break
    success = env.success() and refused is None
    return {
        "seed": seed, "success": bool(success), "score": 1.0 if success else 0.0, "steps": steps,
        "evals": evals, "mcu_instructions": instructions, "peak": peak, "refused": refused,
    }


def _bar(total: int, desc: str, enabled: bool):
    """A tqdm bar on stderr over episodes (`None` when disabled)."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="episode", dynamic_ncols=True)


def _tick(progress) -> None:
    if progress is not None:
        progress.put(1) if hasattr(progress, "put") else progress.update(1)


def _expert_episodes(name: str, seeds: list[int], progress=None) -> list[dict]:
    from .experts import expert

    env = ArmEnv(task(name))
    out = []
    for seed in seeds:
        holder = {}

        def actor(obs, k):
            if k == 0:
                holder["x"] = expert(env)
            return holder["x"].act(), 0, 0

        out.append(_episode(env, seed, actor))
        _tick(progress)
    return out


def _host_episodes(name: str, blob_path: str, seeds: list[int], progress=None) -> tuple[list[dict], float, int]:
    import sfp

    env = ArmEnv(task(name))
    policy = sfp.Policy(sfp.Blob.load(blob_path))
    spent = 0.0
    actions = 0

    def actor(obs, k):
        nonlocal spent, actions
        e = policy.evaluations_next_step
        t = time.perf_counter()
        a = policy.step(obs)
        spent += time.perf_counter() - t
        actions += 1
        return a, e, 0

    out = []
    for seed in seeds:
        policy.reset(seed)
        out.append(_episode(env, seed, actor))
        _tick(progress)
    return out, spent, actions


def _mcu_episodes(name: str, blob_path: str, firmware: str, seeds: list[int], progress=None) -> tuple[list[dict], str]:
    import sfp

    env = ArmEnv(task(name))
    blob = sfp.Blob.load(blob_path)
    out = []
    with sfp.Device.qemu(firmware, blob) as device:

        def actor(obs, k):
            a = device.step(obs)
            return a, device.last_evaluations, device.last_instructions

        for seed in seeds:
            device.reset(seed)
            out.append(_episode(env, seed, actor))
            _tick(progress)
        board = device.description
    return out, board


def _board_name(description: str) -> str:
    """The board's name as `sfp-eval` records it (`mps2-an386`), from the device's description
    (`QEMU mps2-an386 (cortex-m4), -icount shift=0`)."""
    words = description.split()
    return words[1] if len(words) > 1 and words[0] == "QEMU" else description


def main(args: argparse.Namespace) -> dict:
    spec = task(args.task)
    seeds = list(range(args.seed, args.seed + args.episodes))
    record: dict = {"task": spec.name}
    host_us = mcu_per_action = mcu_peak = board = precision = None
    t0 = time.perf_counter()
    bar = _bar(len(seeds), f"{spec.name} {args.label or args.policy or Path(args.blob).stem} {args.target}",
               not args.no_progress)
    if args.policy == "expert":
        episodes = _expert_episodes(spec.name, seeds, bar)
        label, target = "expert", "host"
    else:
        import sfp

        precision = sfp.Blob.load(args.blob).config.get("precision")
        label = args.label or Path(args.blob).stem
        target = args.target
        if target == "host":
            episodes, spent, actions = _host_episodes(spec.name, args.blob, seeds, bar)
            host_us = spent * 1e6 / max(1, actions)
        else:
            jobs = max(1, min(args.jobs, len(seeds)))
            shares = [seeds[i::jobs] for i in range(jobs)]
            with multiprocessing.Manager() as manager, ProcessPoolExecutor(jobs) as pool:
                ticks = manager.Queue() if bar is not None else None
                futures = [pool.submit(_mcu_episodes, spec.name, args.blob, args.firmware, share, ticks)
                           for share in shares]
                done = 0
                while bar is not None and done < len(seeds) and not all(f.done() for f in futures):
                    try:
                        done += ticks.get(timeout=1.0)
                        bar.update(1)
                    except queue.Empty:
                        pass
                parts = [f.result() for f in futures]
            by_seed = {e["seed"]: e for part, _ in parts for e in part}
            episodes = [by_seed[s] for s in seeds]
            board = _board_name(parts[0][1])
            actions = sum(e["steps"] for e in episodes)
            total = sum(e["mcu_instructions"] for e in episodes)
            mcu_per_action = total / actions if actions else None
            mcu_peak = float(max(e["peak"] for e in episodes)) or None
    if bar is not None:
        bar.close()
    successes = sum(e["success"] for e in episodes)
    n = len(episodes)
    ratios = [e["evals"] / e["steps"] for e in episodes if e["steps"] > 0]
    record.update({
        "policy": label,
        "target": target,
        "episodes": n,
        "success_rate": successes / n,
        "ci95": list(wilson(successes, n)),
        "mean_score": sum(e["score"] for e in episodes) / n,
        "evals_per_action": (sum(ratios) / len(ratios)) if ratios and args.policy != "expert" else None,
        "host_us_per_action": host_us,
        "mcu_instructions_per_action": mcu_per_action,
        "mcu_peak_instructions_per_step": mcu_peak,
        "board": board,
        "precision": precision,
        "per_episode": [
            {
                "seed": e["seed"], "success": e["success"], "score": e["score"], "steps": e["steps"],
                "evals": e["evals"] if args.policy != "expert" else None,
                "mcu_instructions": e["mcu_instructions"] if target == "mcu" else None,
            }
            for e in episodes
        ],
    })
    refused = [e for e in episodes if e["refused"]]
    seconds = time.perf_counter() - t0
    print(f"{spec.name} {label} {target}{f' ({board})' if board else ''}: {successes}/{n} "
          f"({record['success_rate']:.2f}), {seconds:.0f} s" + (f"; {len(refused)} episodes ended by a refused step "
                                                              f"(first: seed {refused[0]['seed']}: {refused[0]['refused']})"
                                                              if refused else ""))
    if args.json:
        path = Path(args.json)
        if target == "mcu" and path.exists():
            print(compare_with_host(record, json.loads(path.read_text())))
        merge_into_file(path, record)
    return record


def compare_with_host(mcu: dict, records: list[dict]) -> str:
    """Whether an MCU record equals the host record of the same task and label episode for
    episode (seed, success, steps, evaluations): the int8 runtime is bit-exact across them, so
    any difference is a bug, not noise."""
    host = [r for r in records if (r["task"], r["policy"], r["target"]) == (mcu["task"], mcu["policy"], "host")]
    if not host:
        return f"{mcu['task']} {mcu['policy']}: no host record to compare the MCU run with"
    key = lambda e: (e["seed"], e["success"], e["steps"], e["evals"])  # noqa: E731
    a, b = [key(e) for e in host[0]["per_episode"]], [key(e) for e in mcu["per_episode"]]
    if a == b:
        return f"{mcu['task']} {mcu['policy']}: MCU equals host episode for episode ({len(a)} episodes)"
    first = next((x for x, y in zip(a, b) if x != y), None)
    return f"{mcu['task']} {mcu['policy']}: MCU DIFFERS from host (first: host {first}; {len(a)} vs {len(b)} episodes)"


def merge_into_file(path: Path, record: dict) -> None:
    """`sfp-eval`'s merge: replace the record with the same (task, policy, target, board).

    Several evaluations may finish at once (one per task or method): the read-modify-write
    holds an exclusive lock on `<path>.lock` and replaces the file atomically, so none of their
    records is lost and a reader never sees half a file."""
    import fcntl
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        records = json.loads(path.read_text()) if path.exists() else []
        if not isinstance(records, list):
            raise ValueError(f"{path} is not a JSON list of records")
        key = lambda r: (r["task"], r["policy"], r["target"], r.get("board"))  # noqa: E731
        for i, r in enumerate(records):
            if key(r) == key(record):
                records[i] = record
                break
        else:
            records.append(record)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(records, indent=2, ensure_ascii=False) + "\n")
        os.replace(tmp, path)
