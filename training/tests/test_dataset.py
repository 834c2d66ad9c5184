"""Demo files, training windows (padding at episode starts and ends) and the fitted normaliser."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from sfp_train.dataset import DemoWindows, EpochSampler, fit_normalizer, window_indices
from sfp_train.demos import Demos, load_demos, save_demos
from sfp_train.policy import LinearNormalizer
from sfp_train.toy import expert_demos

META = {"task": "unit", "control_hz": "10"}


def indexed_demos(ends: list[int]) -> Demos:
    """obs[k] = [k, 100 + k], action[k] = [-k, 0.5 k]: every value names its row."""
    n = ends[-1]
    k = torch.arange(n, dtype=torch.float32)
    return Demos(torch.stack([k, 100 + k], 1), torch.stack([-k, 0.5 * k], 1),
                 torch.tensor(ends, dtype=torch.int64), META)


def test_window_indices_pad_at_both_ends() -> None:
    # Episodes [0, 3) and [3, 8); W = 4, H = 3.
    action_idx, obs_idx = window_indices(torch.tensor([3, 8]), window=4, n_obs_steps=3)
    assert action_idx.shape == (8, 4) and obs_idx.shape == (8, 3)
    assert action_idx[0].tolist() == [0, 1, 2, 2]  # past the end: last action repeated
    assert action_idx[2].tolist() == [2, 2, 2, 2]
    assert action_idx[3].tolist() == [3, 4, 5, 6]  # never crosses into the next episode ...
    assert action_idx[5].tolist() == [5, 6, 7, 7]
    assert action_idx[7].tolist() == [7, 7, 7, 7]
    assert obs_idx[0].tolist() == [0, 0, 0]  # before the start: first observation repeated
    assert obs_idx[1].tolist() == [0, 0, 1]
    assert obs_idx[2].tolist() == [0, 1, 2]
    assert obs_idx[3].tolist() == [3, 3, 3]  # ... nor back into the previous one
    assert obs_idx[4].tolist() == [3, 3, 4]
    assert obs_idx[7].tolist() == [5, 6, 7]


def test_items_follow_the_spec_windows() -> None:
    demos = indexed_demos([5, 6, 12])  # includes a one-step episode
    W, H = 4, 2
    data = DemoWindows(demos, W, H, LinearNormalizer(2, 2))  # identity normaliser: raw values
    assert len(data) == 12
    starts, ends = [0, 5, 6], [5, 6, 12]
    for k in range(12):
        e = next(i for i in range(3) if k < ends[i])
        item = data[k]
        expect_a = [min(k + j, ends[e] - 1) for j in range(W)]
        expect_o = [max(k - H + 1 + j, starts[e]) for j in range(H)]
        assert item["action"][:, 0].tolist() == [-float(i) for i in expect_a], k
        assert item["obs"][:, 0].tolist() == [float(i) for i in expect_o], k
    obs, act = data.gather(torch.tensor([5, 11]))
    assert obs.shape == (2, H, 2) and act.shape == (2, W, 2)
    assert act[0, :, 0].tolist() == [-5.0] * W  # the one-step episode: its only action, held
    assert torch.equal(obs[1], data[11]["obs"])


def test_normaliser_fitted_to_the_data_limits() -> None:
    demos = expert_demos(6, seed=1)
    obs = torch.cat([demos.obs, torch.full((demos.obs.shape[0], 1), 3.0)], 1)  # a constant dim
    demos = Demos(obs, demos.action, demos.episode_ends, demos.metadata)
    nrm = LinearNormalizer(demos.obs_dim, demos.action_dim)
    fit_normalizer(nrm, demos)
    data = DemoWindows(demos, 8, 2, nrm)
    for x, raw in ((data.obs, demos.obs), (data.action, demos.action)):
        varying = raw.amax(0) - raw.amin(0) > 1e-4
        assert torch.allclose(x[:, varying].amin(0), torch.tensor(-1.0), atol=1e-5)
        assert torch.allclose(x[:, varying].amax(0), torch.tensor(1.0), atol=1e-5)
    assert torch.all(data.obs[:, -1] == 0)  # constant dimension only centred
    stats = nrm.params_dict["action"]["input_stats"]
    assert torch.equal(stats["min"], demos.action.amin(0)) and torch.equal(stats["max"], demos.action.amax(0))
    # Windows of normalised data stay inside [-1, 1]: padding repeats values, never invents them.
    obs_b, act_b = data.gather(torch.arange(len(data)))
    assert act_b.abs().max() <= 1 + 1e-5 and obs_b.abs().max() <= 1 + 1e-5


def test_epoch_sampler_covers_each_epoch_and_resumes() -> None:
    s = EpochSampler(10, 4, seed=3)
    first = torch.cat([s.next() for _ in range(5)])  # 20 indices = two epochs exactly
    assert sorted(first[:10].tolist()) == list(range(10)) and sorted(first[10:].tolist()) == list(range(10))
    state = s.state_dict()
    ahead = [s.next() for _ in range(3)]
    t = EpochSampler(10, 4, seed=99)
    t.load_state_dict(state)
    assert all(torch.equal(a, t.next()) for a in ahead)


def test_demo_file_roundtrip_and_validation(tmp_path: Path) -> None:
    demos = expert_demos(3, seed=2)
    path = save_demos(demos, tmp_path / "d.safetensors")
    back = load_demos(path)
    assert torch.equal(back.obs, demos.obs) and torch.equal(back.action, demos.action)
    assert torch.equal(back.episode_ends, demos.episode_ends)
    assert back.metadata["task"] == "toy_reach" and back.metadata["control_hz"] == "10"
    o, a = back.episode(1)
    assert o.shape[0] == int(demos.episode_ends[1] - demos.episode_ends[0]) == a.shape[0]

    obs, act = demos.obs, demos.action
    n = obs.shape[0]
    with pytest.raises(ValueError, match="episode_ends"):
        Demos(obs, act, torch.tensor([n - 1]), META)  # does not end at N
    with pytest.raises(ValueError, match="episode_ends"):
        Demos(obs, act, torch.tensor([5, 5, n]), META)  # empty episode
    with pytest.raises(ValueError, match="action"):
        Demos(obs, act[:-1], torch.tensor([n]), META)
    with pytest.raises(ValueError, match="obs"):
        Demos(obs.double(), act, torch.tensor([n]), META)
    save_file({"obs": obs, "action": act, "episode_ends": torch.tensor([n])}, str(tmp_path / "m.safetensors"),
              metadata={"task": "x"})
    with pytest.raises(ValueError, match="control_hz"):
        load_demos(tmp_path / "m.safetensors")
    save_file({"obs": obs, "episode_ends": torch.tensor([n])}, str(tmp_path / "n.safetensors"), metadata=META)
    with pytest.raises(ValueError, match="'action'"):
        load_demos(tmp_path / "n.safetensors")


def test_demo_metadata_that_disagrees_with_the_tensors_is_refused(tmp_path: Path) -> None:
    demos = indexed_demos([3, 8])
    for key, value in [("obs_dim", "18"), ("action_dim", "3"), ("episodes", "5"), ("obs_dim", "two")]:
        path = save_demos(Demos(demos.obs, demos.action, demos.episode_ends, {**META, key: value}),
                          tmp_path / f"{key}-{value}.safetensors")
        with pytest.raises(ValueError, match=f"metadata '{key}' is '{value}' but the tensors have"):
            load_demos(path)
    agreeing = {**META, "obs_dim": "2", "action_dim": "2", "episodes": "2"}
    path = save_demos(Demos(demos.obs, demos.action, demos.episode_ends, agreeing), tmp_path / "ok.safetensors")
    assert load_demos(path).obs_dim == 2


def test_the_trainer_reports_user_errors_in_one_line_with_status_2(tmp_path: Path) -> None:
    import subprocess
    import sys

    demos = indexed_demos([3, 8])
    bad = save_demos(Demos(demos.obs, demos.action, demos.episode_ends, {**META, "obs_dim": "20"}),
                     tmp_path / "bad.safetensors")
    for demos_path in [bad, tmp_path / "missing.safetensors"]:
        run = subprocess.run([sys.executable, "-m", "sfp_train.train", "--demos", str(demos_path),
                              "--out", str(tmp_path / "out"), "--steps", "1"],
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 2, run.stderr
        # One error line (the trainer may also warn first, e.g. about a loaded machine).
        errors = [line for line in run.stderr.splitlines() if line.startswith("error: ")]
        assert len(errors) == 1, run.stderr
        assert run.stderr.strip().splitlines()[-1] == errors[0], run.stderr
        assert "Traceback" not in run.stderr
