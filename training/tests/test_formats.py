"""Demonstrations in LeRobot and Zarr layouts, written by the real libraries (pyarrow,
zarr-python) and by `sfp-tasks demos --format`, read back into the same `Demos`, batches and
training run as the safetensors file of the same data.

The `sfp-tasks` tests need `SFP_TASKS` (a built binary); the closed-loop one also `SFP_EXPORT`
and `SFP_EVAL`. Each is skipped without them.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
import zarr

from sfp_train.demos import Demos, load_demos, save_demos
from sfp_train.formats import detect, save_lerobot, save_zarr
from sfp_train.toy import expert_demos
from sfp_train.train import TrainConfig, train

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def demos() -> Demos:
    return expert_demos(6, seed=1)


def assert_same(a: Demos, b: Demos) -> None:
    assert torch.equal(a.obs, b.obs) and torch.equal(a.action, b.action)
    assert torch.equal(a.episode_ends, b.episode_ends)


def write_all(demos: Demos, root: Path) -> dict[str, Path]:
    """The same demonstrations in every layout the trainer reads."""
    paths = {
        "safetensors": save_demos(demos, root / "d.safetensors"),
        "lerobot v2.1": save_lerobot(demos, root / "v21"),
        "lerobot v3.0": save_lerobot(demos, root / "v30", episodes_per_file=4),
        "zarr v2": save_zarr(demos, root / "d2.zarr", zarr_format=2),
        "zarr v3": save_zarr(demos, root / "d3.zarr", zarr_format=3),
    }
    # Rows need not be stored in order: reverse the first multi-episode file's.
    first = root / "v30" / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(first)
    pq.write_table(table.take(list(range(table.num_rows))[::-1]), first)
    return paths


def test_every_layout_reads_as_the_same_demos(demos: Demos, tmp_path: Path) -> None:
    paths = write_all(demos, tmp_path)
    assert [detect(p) for p in paths.values()] == ["safetensors", "lerobot", "lerobot", "zarr", "zarr"]
    for name, path in paths.items():
        got = load_demos(path)
        assert_same(got, demos)
        assert got.metadata["task"] == "toy_reach" and got.metadata["control_hz"] == "10", name


def test_every_layout_trains_the_same_batches(demos: Demos, tmp_path: Path) -> None:
    """Same data, same seed: the loss of every step and the trained weights are identical,
    which they are only if every batch is."""
    paths = write_all(demos, tmp_path)
    cfg = TrainConfig(window=8, n_obs_steps=2, down_dims=(8, 16), kernel_size=3, n_groups=4, dsed=8, steps=6,
                      batch=16, warmup=1, calib_episodes=2, calib_steps=10, log_every=3, progress=False, threads=1)
    runs = {name: train(cfg, path, tmp_path / f"out-{i}") for i, (name, path) in enumerate(paths.items())}
    reference = runs.pop("safetensors")
    weights = (reference.out / "model.safetensors").read_bytes()
    for name, run in runs.items():
        assert run.losses == reference.losses, name
        assert (run.out / "model.safetensors").read_bytes() == weights, name


def test_observation_keys_concatenate(tmp_path: Path) -> None:
    """diffusion_policy's Push-T low-dim observation is `keypoint` [N, 9, 2] beside `state`."""
    n = 7
    keypoint = np.arange(n * 6, dtype=np.float32).reshape(n, 3, 2)
    state = -np.arange(n * 2, dtype=np.float32).reshape(n, 2)
    root = zarr.open_group(str(tmp_path / "dp.zarr"), mode="w", zarr_format=2)
    data, meta = root.require_group("data"), root.require_group("meta")
    data.create_array("keypoint", data=keypoint)
    data.create_array("state", data=state)
    data.create_array("action", data=np.ones((n, 2), dtype=np.float64))
    meta.create_array("episode_ends", data=np.array([3, 7], dtype=np.int64))
    got = load_demos(tmp_path / "dp.zarr", obs_key="keypoint,state")
    assert torch.equal(got.obs, torch.from_numpy(np.concatenate([keypoint.reshape(n, 6), state], axis=1)))
    assert got.action.dtype == torch.float32 and got.episode_ends.tolist() == [3, 7]
    assert got.metadata["obs_keys"] == "keypoint,state" and got.metadata["control_hz"] == "unstated"


def test_bad_datasets_are_named(demos: Demos, tmp_path: Path) -> None:
    lerobot = save_lerobot(demos, tmp_path / "lr")
    with pytest.raises(ValueError, match="no feature 'observation.environment_state'"):
        load_demos(lerobot, obs_key="observation.environment_state")
    zarr_path = save_zarr(demos, tmp_path / "d.zarr")
    with pytest.raises(ValueError, match=r"no 'data/state'.*\['action', 'obs'\]"):
        load_demos(zarr_path, obs_key="state")
    with pytest.raises(ValueError, match="--obs-key / --action-key / --image-key apply to LeRobot and Zarr"):
        load_demos(save_demos(demos, tmp_path / "d.safetensors"), obs_key="state")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="neither a LeRobot dataset"):
        load_demos(tmp_path / "empty")
    # A dropped frame would splice two moments of an episode into one training window.
    first = lerobot / "data" / "chunk-000" / "episode_000000.parquet"
    table = pq.read_table(first)
    pq.write_table(table.filter(np.arange(table.num_rows) != 2), first)
    with pytest.raises(ValueError, match="episode 0's frame_index is not 0, 1, 2"):
        load_demos(lerobot)


def _binary(var: str) -> str:
    exe = os.environ.get(var)
    if not exe:
        pytest.skip(f"{var} is not set (path to a built binary)")
    if not Path(exe).is_file():
        pytest.fail(f"{var}={exe} is not a file")
    return exe


def _run(cmd: list[str | Path]) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        pytest.fail(f"{cmd} exited {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    return proc


def test_sfp_tasks_writes_every_format(tmp_path: Path) -> None:
    exe = _binary("SFP_TASKS")
    paths = {fmt: tmp_path / f"pusht.{fmt}" for fmt in ("safetensors", "lerobot", "zarr")}
    for fmt, path in paths.items():
        _run([exe, "demos", "--task", "pusht", "-n", "3", "--format", fmt, "-o", path])
    reference = load_demos(paths["safetensors"])
    for fmt in ("lerobot", "zarr"):
        got = load_demos(paths[fmt])
        assert_same(got, reference)
        assert {k: got.metadata[k] for k in reference.metadata} == reference.metadata, fmt
    info = json.loads((paths["lerobot"] / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["total_frames"] == reference.obs.shape[0]
    stats = [json.loads(line) for line in (paths["lerobot"] / "meta" / "episodes_stats.jsonl").read_text().splitlines()]
    first = reference.episode(0)[1]
    assert np.allclose(stats[0]["stats"]["action"]["mean"], first.double().mean(0).numpy())
    assert stats[0]["stats"]["action"]["count"] == [first.shape[0]]


@pytest.mark.parametrize("fmt", ["lerobot", "zarr"])
def test_a_dataset_trains_a_policy_that_runs_closed_loop(fmt: str, tmp_path: Path) -> None:
    tasks, export, evaluate = _binary("SFP_TASKS"), _binary("SFP_EXPORT"), _binary("SFP_EVAL")
    data = tmp_path / f"reach.{fmt}"
    _run([tasks, "demos", "--task", "reach", "-n", "10", "--format", fmt, "-o", data])
    cfg = TrainConfig(window=8, n_obs_steps=2, down_dims=(8, 16), kernel_size=3, n_groups=4, dsed=8, steps=30,
                      batch=32, warmup=3, calib_episodes=2, calib_steps=10, progress=False, threads=1)
    bundle = train(cfg, data, tmp_path / "bundle").out
    blob = tmp_path / "reach.sfp"
    _run([export, "convert", bundle, "-o", blob, "--quantize", "int8", "--calib", bundle / "calib.safetensors"])
    record = tmp_path / "eval.json"
    _run([evaluate, "run", "--task", "reach", "--blob", blob, "-n", "2", "--target", "host", "--json", record])
    (row,) = json.loads(record.read_text())
    assert row["task"] == "reach" and row["episodes"] == 2 and row["evals_per_action"] >= 1.0, row
    assert [e["seed"] for e in row["per_episode"]] and all(e["steps"] > 0 for e in row["per_episode"])


def test_sfp_tasks_writes_camera_frames_in_every_format(tmp_path: Path) -> None:
    """pusht-image's frames: the safetensors `frames`, LeRobot's `observation.image` (PNG) and
    the Zarr `data/img` hold the same bytes; a policy trained on the LeRobot one runs
    closed-loop on the task (its frames from the task's camera)."""
    exe = _binary("SFP_TASKS")
    paths = {fmt: tmp_path / f"pti.{fmt}" for fmt in ("safetensors", "lerobot", "zarr")}
    for fmt, path in paths.items():
        _run([exe, "demos", "--task", "pusht-image", "-n", "2", "--format", fmt, "-o", path])
    reference = load_demos(paths["safetensors"])
    assert reference.frames is not None and reference.frames.shape[1:] == (96, 96, 3)
    for fmt, key in (("lerobot", "observation.image"), ("zarr", "img")):
        got = load_demos(paths[fmt], image_key=key)
        assert_same(got, reference)
        assert torch.equal(got.frames, reference.frames), fmt
    info = json.loads((paths["lerobot"] / "meta" / "info.json").read_text())
    assert info["features"]["observation.image"]["dtype"] == "image"
    export, evaluate = _binary("SFP_EXPORT"), _binary("SFP_EVAL")
    cfg = TrainConfig(window=8, n_obs_steps=2, down_dims=(8, 16), kernel_size=3, n_groups=4, dsed=8, steps=3,
                      batch=8, warmup=1, calib_episodes=1, calib_steps=4, progress=False, threads=1,
                      obs_encoder={"conv": [[4, 5, 4]], "keypoints": 4, "features": 4})
    bundle = train(cfg, paths["lerobot"], tmp_path / "bundle", image_key="observation.image").out
    blob = tmp_path / "pti.sfp"
    _run([export, "convert", bundle, "-o", blob, "--quantize", "int8", "--calib", bundle / "calib.safetensors"])
    record = tmp_path / "eval.json"
    _run([evaluate, "run", "--task", "pusht-image", "--blob", blob, "-n", "1", "--target", "host", "--json", record])
    (row,) = json.loads(record.read_text())
    assert row["task"] == "pusht-image" and row["per_episode"][0]["steps"] > 0
