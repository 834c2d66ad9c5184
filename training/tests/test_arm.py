"""The arm tasks over robosuite: seeding, observations, experts, demos and the closed loop."""

from __future__ import annotations

import json
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")

from sfp_train.arm import evaluate as arm_eval  # noqa: E402
from sfp_train.arm.demos import input_features, record  # noqa: E402
from sfp_train.arm.experts import expert  # noqa: E402
from sfp_train.arm.tasks import TASKS, ArmEnv, observation, physical_obs_limit, task  # noqa: E402
from sfp_train.demos import load_demos, save_demos  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def lift() -> ArmEnv:
    return ArmEnv(task("lift"))


def test_a_seed_gives_the_same_start_whatever_ran_before(lift):
    first = lift.reset(5)
    lift.reset(6)
    for _ in range(10):
        lift.step(np.full(7, 0.5))
    again = lift.reset(5)
    other = lift.reset(6)
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)


def test_the_observation_is_the_named_keys_in_order(lift):
    lift.reset(1)
    vector = lift.observe()
    spec = task("lift")
    assert vector.shape == (spec.obs_dim,) and vector.dtype == np.float32
    at = 0
    for key, n in spec.obs_keys:
        np.testing.assert_array_equal(vector[at:at + n], np.asarray(lift.raw[key], dtype=np.float32))
        at += n
    features = input_features(spec)
    assert list(features) == [k for k, _ in spec.obs_keys]
    assert sum(f["shape"][0] for f in features.values()) == spec.obs_dim
    broken = dict(lift.raw, cube_quat=np.zeros(3))
    with pytest.raises(ValueError, match="cube_quat"):
        observation(spec, broken)


def test_every_task_observes_robosuites_proprioception_and_object_state_in_order():
    for spec in TASKS.values():
        env = ArmEnv(spec)
        vector = env.reset(0)
        robot = np.concatenate([np.asarray(env.raw[k], dtype=np.float32) for k, _ in spec.obs_keys[:3]])
        np.testing.assert_array_equal(vector, np.concatenate([robot, env.raw["object-state"].astype(np.float32)]))
        assert spec.object_dim == env.raw["object-state"].shape[0], spec.name
        assert all(spec.obs_keys[0:3][i][0].startswith("robot0_") for i in range(3))


def test_the_physical_obs_limit_admits_every_quaternion(tmp_path):
    import torch
    from safetensors.torch import save_file

    spec = task("lift")
    scale = torch.ones(spec.obs_dim)
    offset = torch.zeros(spec.obs_dim)
    scale[12], offset[12] = 224.3, 0.17  # a cube quaternion component the demos held at ±0.0045
    scale[2], offset[2] = 900.0, 0.0  # a position: not a quaternion, not counted
    save_file({"normalizer.params_dict.obs.scale": scale, "normalizer.params_dict.obs.offset": offset},
              str(tmp_path / "model.safetensors"))
    assert 12 in spec.quaternion_dims() and 2 not in spec.quaternion_dims()
    assert physical_obs_limit(spec, tmp_path) == 225.0
    scale[12] = 0.5
    save_file({"normalizer.params_dict.obs.scale": scale, "normalizer.params_dict.obs.offset": offset},
              str(tmp_path / "model.safetensors"))
    assert physical_obs_limit(spec, tmp_path) == 4.0  # never below the runtime's default


def test_the_lift_expert_lifts(lift):
    for seed in (100, 101):
        lift.reset(seed)
        ex = expert(lift)
        for _ in range(task("lift").horizon):
            lift.step(ex.act())
            if lift.success():
                break
        assert lift.success(), seed


def test_demos_round_trip_with_their_features(tmp_path):
    demos, summary = record(task("lift"), 2, first_seed=200)
    assert summary["successes"] == 2 and summary["dropped_seeds"] == []
    path = save_demos(demos, tmp_path / "lift.safetensors")
    back = load_demos(path)
    assert back.obs.shape == (int(back.episode_ends[-1]), task("lift").obs_dim)
    assert back.action.shape[1] == 7 and float(back.action.abs().max()) <= 1.0
    assert json.loads(back.metadata["input_features"]) == input_features(task("lift"))


def test_the_expert_evaluation_writes_an_sfp_eval_record(tmp_path):
    out = tmp_path / "results.json"
    args = Namespace(task="lift", policy="expert", blob=None, label=None, target="host", firmware=None, jobs=1,
                     episodes=2, seed=1000, json=str(out), no_progress=True)
    record_ = arm_eval.main(args)
    written = json.loads(out.read_text())
    assert written == [record_]
    keys = ["task", "policy", "target", "episodes", "success_rate", "ci95", "mean_score", "evals_per_action",
            "host_us_per_action", "mcu_instructions_per_action", "mcu_peak_instructions_per_step", "board",
            "precision", "per_episode"]
    assert list(record_) == keys
    assert [e["seed"] for e in record_["per_episode"]] == [1000, 1001]
    # A second run of the same record replaces it.
    arm_eval.main(args)
    assert len(json.loads(out.read_text())) == 1


def test_a_bundled_arm_policy_runs_a_host_episode(tmp_path):
    sfp = pytest.importorskip("sfp")
    bundle = ROOT / "policies" / "lift-sfp"
    if not (bundle / "config.json").exists():
        pytest.skip("no bundled lift policy")
    blob = sfp.Blob.convert(str(bundle), quantize="int8", calib=str(bundle / "calib.safetensors"))
    blob.save(str(tmp_path / "lift.sfp"))
    args = Namespace(task="lift", policy=None, blob=str(tmp_path / "lift.sfp"), label="sfp int8x16", target="host",
                     firmware=None, jobs=1, episodes=1, seed=1000, json=None, no_progress=True)
    rec = arm_eval.main(args)
    episode = rec["per_episode"][0]
    assert episode["steps"] >= 1
    # One evaluation per action after the warm-up: W - 1 extra in the first step.
    assert episode["evals"] == episode["steps"] + blob.config["window"] - 1
    assert rec["host_us_per_action"] > 0
    config = json.loads((bundle / "config.json").read_text())
    assert list(config["input_features"]) == [k for k, _ in task("lift").obs_keys]


def test_the_mcu_run_is_compared_with_the_host_run_episode_for_episode():
    def rec(target, steps):
        return {"task": "lift", "policy": "sfp int8x16", "target": target,
                "per_episode": [{"seed": 1000 + i, "success": True, "steps": s, "evals": s + 15}
                                for i, s in enumerate(steps)]}

    host = rec("host", [40, 41])
    assert "equals host" in arm_eval.compare_with_host(rec("mcu", [40, 41]), [host])
    assert "DIFFERS" in arm_eval.compare_with_host(rec("mcu", [40, 42]), [host])
    assert "no host record" in arm_eval.compare_with_host(rec("mcu", [40]), [])


def test_the_arm_tables_render_from_the_records_and_rerender_in_place(tmp_path):
    from sfp_train.arm.tables import render

    (tmp_path / "docs/results").mkdir(parents=True)
    bundle = tmp_path / "policies/lift-sfp"
    bundle.mkdir(parents=True)
    (bundle / "config.json").write_text(json.dumps({"sampler": "shifted", "obs_limit": 225.0}))
    (bundle / "train.json").write_text(json.dumps({"train_config": {"steps": 2000, "batch": 128}, "params": 802151,
                                                   "episodes": 100, "threads": 1,
                                                   "this_run": {"seconds": 1260.0, "steps_per_s": 1.6}}))
    record = {"task": "lift", "policy": "sfp int8x16", "target": "mcu", "board": "mps2-an386", "episodes": 50,
              "success_rate": 0.98, "ci95": [0.9, 1.0], "evals_per_action": 1.35, "host_us_per_action": None,
              "mcu_instructions_per_action": 4999858.0, "mcu_peak_instructions_per_step": 3714080.0}
    (tmp_path / "docs/results/results.json").write_text(json.dumps([record, dict(record, task="reach")]))
    doc = tmp_path / "docs/arm.md"
    sections = ("policies", "results", "control", "netduinoplus2", "seed")
    doc.write_text("".join(f"<!-- arm:{n} -->\nold\n<!-- /arm:{n} -->\n" for n in sections))
    render(tmp_path, doc)
    render(tmp_path, doc)
    text = doc.read_text()
    assert "old" not in text and text.count("<!-- arm:results -->") == 1
    assert "| `policies/lift-sfp` | shifted | 2000 × 128 | 802 151 | 100 | 21 min" in text
    assert "| lift | sfp int8x16 | mcu (mps2-an386) | 50 | 0.980 [0.900, 1.000] | 1.350 | — | 4 999 858 | 3 714 080 |" in text
    assert "| reach |" not in text  # only the arm tasks
    assert "| lift | not in Table I |  |  |  | — | — | — | 98 |" in text
    # The README shows only some sections: those are rendered, a missing one is an error only
    # where every section is required (docs/arm.md).
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- arm:results -->\nold\n<!-- /arm:results -->\nrest\n")
    render(tmp_path, readme, every_section=False)
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith("rest\n") and "old" not in text
    assert "| lift | sfp int8x16 | mcu (mps2-an386) |" in text and "| `policies/lift-sfp` |" not in text
    with pytest.raises(ValueError, match="no <!-- arm:policies --> section"):
        render(tmp_path, readme)


def _merge_many(args):
    from sfp_train.arm.evaluate import merge_into_file

    path, worker = args
    for i in range(20):
        merge_into_file(Path(path), {"task": "lift", "policy": f"w{worker} r{i}", "target": "host", "board": None})


def test_evaluations_finishing_at_once_lose_no_record(tmp_path):
    """Four processes merging 20 records each into one results file: all 80 are there (without
    the lock, read-modify-writes that overlap drop each other's records)."""
    import multiprocessing

    path = tmp_path / "results.json"
    with multiprocessing.get_context("spawn").Pool(4) as pool:
        pool.map(_merge_many, [(str(path), w) for w in range(4)])
    records = json.loads(path.read_text())
    assert sorted(r["policy"] for r in records) == sorted(f"w{w} r{i}" for w in range(4) for i in range(20))
