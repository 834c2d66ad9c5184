"""Malformed or absurd inputs to the trainer: one `error:` line and exit status 2, never a
traceback, and nothing silently ignored (docs/reliability.md, bad-input class 7)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sfp_train.demos import MAX_DEMO_MAGNITUDE, Demos, load_demos, save_demos, validate
from sfp_train.formats import save_lerobot

META = {"task": "unit", "control_hz": "10"}


def demos(n: int = 12) -> Demos:
    k = torch.arange(n, dtype=torch.float32)
    return Demos(torch.stack([k, 100 + k], 1), torch.stack([-k, 0.5 * k], 1),
                 torch.tensor([n // 2, n], dtype=torch.int64), META)


def run_trainer(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sfp_train.train", *args, "--steps", "1"],
                          capture_output=True, text=True, timeout=300)


def assert_one_error_line(run: subprocess.CompletedProcess[str], needle: str) -> None:
    assert run.returncode == 2, run.stderr
    errors = [line for line in run.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and needle in errors[0], run.stderr
    assert "Traceback" not in run.stderr


def corrupt(root: Path, case: str) -> str:
    """Breaks one meta file of a LeRobot dataset; returns a word the error must name."""
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    if case == "info-list":
        info_path.write_text(json.dumps([info]))
        return "not an object"
    if case == "features-null":
        info["features"] = None
        info_path.write_text(json.dumps(info))
        return "'features'"
    if case == "metadata-list":
        info["sfp_metadata"] = ["task", "unit"]
        info_path.write_text(json.dumps(info))
        return "'sfp_metadata'"
    assert case == "task-missing"
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0}) + "\n")
    return "'task'"


CASES = ["info-list", "features-null", "metadata-list", "task-missing"]


@pytest.mark.parametrize("case", CASES)
def test_malformed_lerobot_meta_files_are_refused_naming_the_problem(tmp_path: Path, case: str) -> None:
    root = save_lerobot(demos(), tmp_path / "ds")
    load_demos(root)  # the dataset as written loads
    needle = corrupt(root, case)
    with pytest.raises(ValueError, match=needle.replace("'", ".")):
        load_demos(root)


def test_the_trainer_reports_a_malformed_meta_file_in_one_line(tmp_path: Path) -> None:
    root = save_lerobot(demos(), tmp_path / "ds")
    needle = corrupt(root, "features-null")
    assert_one_error_line(run_trainer("--demos", str(root), "--out", str(tmp_path / "out")), needle)


def test_absurd_but_finite_demonstrations_are_refused(tmp_path: Path) -> None:
    d = demos()
    for name in ("obs", "action"):
        obs, action = d.obs.clone(), d.action.clone()
        (obs if name == "obs" else action)[3, 1] = 3.4e38
        with pytest.raises(ValueError, match=rf"'{name}' row 3 column 1"):
            validate(obs, action, d.episode_ends)  # what every reader and the writer run
        with pytest.raises(ValueError, match=rf"'{name}' row 3 column 1"):
            save_demos(Demos(obs, action, d.episode_ends, META), tmp_path / f"{name}.safetensors")
    # The bound itself is accepted: large but physical readings train.
    obs = d.obs.clone()
    obs[0, 0] = MAX_DEMO_MAGNITUDE
    load_demos(save_demos(Demos(obs, d.action, d.episode_ends, META), tmp_path / "edge.safetensors"))


def test_a_config_whose_dims_the_demos_contradict_is_refused(tmp_path: Path) -> None:
    path = save_demos(demos(), tmp_path / "d.safetensors")
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"obs_dim": 14, "action_dim": 2, "window": 8, "down_dims": [16, 32]}))
    run = run_trainer("--demos", str(path), "--out", str(tmp_path / "out"), "--config", str(config))
    assert_one_error_line(run, "obs_dim = 14")
    assert not (tmp_path / "out" / "config.json").exists()
