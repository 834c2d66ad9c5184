"""The training entry point: a smoke run, bit-exact resume, chunked mode and the CLI config."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from sfp_train import load_bundle
from sfp_train.demos import save_demos
from sfp_train.schedule import schedule
from sfp_train.toy import expert_demos
from sfp_train.train import TrainConfig, cosine_with_warmup, main, parse_args, train


# Batch-1 loops and tiny nets (the fixture is in conftest.py).
pytestmark = pytest.mark.usefixtures("one_thread")


SPEC_KEYS = ["format", "version", "action_dim", "obs_dim", "n_obs_steps", "window", "down_dims",
             "kernel_size", "n_groups", "diffusion_step_embed_dim", "time_embed_scale"]


def tiny(**overrides: object) -> TrainConfig:
    """A network small enough for ~20 steps in well under a second."""
    base: dict[str, object] = dict(window=8, n_obs_steps=2, down_dims=(8, 16), kernel_size=3, n_groups=4,
                                   dsed=8, time_embed_scale=20.0, steps=20, batch=32, lr=3e-3, warmup=2,
                                   calib_episodes=3, calib_steps=10, log_every=5, progress=False, threads=1)
    base.update(overrides)
    return TrainConfig(**base)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def demos_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_demos(expert_demos(8, seed=0), tmp_path_factory.mktemp("demos") / "toy.safetensors")


def test_smoke_sfp(demos_file: Path, tmp_path: Path) -> None:
    torch.set_num_threads(2)
    res = train(tiny(), demos_file, tmp_path / "b")  # tiny() trains on 1 thread
    assert torch.get_num_threads() == 2  # restored after the run
    torch.set_num_threads(1)
    assert res.finished and res.step == 20 and len(res.losses) == 20
    assert all(torch.isfinite(torch.tensor(res.losses)))
    assert sum(res.losses[-5:]) < sum(res.losses[:5])

    out = tmp_path / "b"
    raw = json.loads((out / "config.json").read_text())
    assert list(raw)[: len(SPEC_KEYS)] == SPEC_KEYS and raw["sampler"] == "shifted"
    assert raw["action_dim"] == 2 and raw["obs_dim"] == 4 and raw["window"] == 8
    policy = load_bundle(out)
    ckpt = torch.load(out / "checkpoints" / "latest.pt", weights_only=False)
    ema = ckpt["ema"]["averaged"]
    assert all(torch.equal(policy.state_dict()[k], ema[k].float()) for k in ema)  # the bundle is the EMA
    assert not torch.equal(ema["model.final_conv.1.weight"], ckpt["model"]["model.final_conv.1.weight"])

    calib = load_file(str(out / "calib.safetensors"))
    n = 3 * (8 + 10 - 1)  # 3 rollouts of 10 steps: W warm-up evaluations + T-1 steps each
    assert calib["net.sample"].shape == (n, 8, 2) and calib["net.global_cond"].shape == (n, 8)
    sched = schedule(8)
    assert all(any(torch.equal(row, s) for s in sched) for row in calib["net.timestep"])

    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log] == [5, 10, 15, 20] and {"cfm", "window", "lr"} <= set(log[0])
    summary = json.loads((out / "train.json").read_text())
    assert summary["finished"] and summary["samples"] == load_file(str(demos_file))["obs"].shape[0]


def test_resume_is_bit_exact(demos_file: Path, tmp_path: Path) -> None:
    cfg = tiny(steps=8, ckpt_every=100)
    full = train(cfg, demos_file, tmp_path / "full")
    part = train(tiny(steps=8, ckpt_every=100, stop_after=3), demos_file, tmp_path / "part")
    assert not part.finished and part.step == 3 and not (tmp_path / "part" / "model.safetensors").exists()
    assert torch.load(tmp_path / "part" / "checkpoints" / "latest.pt", weights_only=False)["step"] == 3
    rest = train(cfg, demos_file, tmp_path / "part", resume=True)
    assert rest.finished and rest.step == 8
    assert part.losses + rest.losses == full.losses  # same batches, noise and updates
    a = load_file(str(tmp_path / "full" / "model.safetensors"))
    b = load_file(str(tmp_path / "part" / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "full" / "calib.safetensors").read_bytes() == (tmp_path / "part" / "calib.safetensors").read_bytes()


def test_resume_refuses_other_settings(demos_file: Path, tmp_path: Path) -> None:
    train(tiny(steps=4, stop_after=2), demos_file, tmp_path / "r")
    with pytest.raises(ValueError, match="lr"):
        train(tiny(steps=4, lr=1e-4), demos_file, tmp_path / "r", resume=True)
    with pytest.raises(FileNotFoundError):
        train(tiny(steps=4), demos_file, tmp_path / "nothing", resume=True)


def test_chunked_mode(demos_file: Path, tmp_path: Path) -> None:
    res = train(tiny(mode="chunked", execute=4, euler_steps=3), demos_file, tmp_path / "c")
    assert res.finished and sum(res.losses[-5:]) < sum(res.losses[:5])
    raw = json.loads((tmp_path / "c" / "config.json").read_text())
    assert list(raw)[: len(SPEC_KEYS)] == SPEC_KEYS
    assert (raw["sampler"], raw["execute"], raw["euler_steps"]) == ("chunked", 4, 3)
    load_bundle(tmp_path / "c")
    calib = load_file(str(tmp_path / "c" / "calib.safetensors"))
    t = calib["net.timestep"]
    assert t.shape[0] == 3 * 3 * 3  # 3 rollouts x ceil(10/4) plans x 3 Euler steps
    assert torch.equal(t, t[:, :1].expand_as(t))  # one time for the whole chunk
    assert sorted(set(t[:, 0].tolist())) == torch.tensor([0.0, 1 / 3, 2 / 3]).tolist()
    log = json.loads((tmp_path / "c" / "log.jsonl").read_text().splitlines()[0])
    assert "window" not in log  # no L_Window term in chunked mode


def test_cli_config_precedence(tmp_path: Path) -> None:
    bundle_cfg = {"format": "sfp-policy", "version": 1, "action_dim": 2, "obs_dim": 4, "n_obs_steps": 3,
                  "window": 8, "down_dims": [16, 32], "kernel_size": 5, "n_groups": 4,
                  "diffusion_step_embed_dim": 16, "time_embed_scale": 10.0, "sampler": "shifted", "lr": 5e-4}
    (tmp_path / "c.json").write_text(json.dumps(bundle_cfg))
    cfg, args = parse_args(["--demos", "d", "--out", "o", "--config", str(tmp_path / "c.json"),
                            "--lr", "2e-4", "--down-dims", "8,16", "--mode", "chunked", "--no-progress"])
    assert (cfg.n_obs_steps, cfg.window, cfg.kernel_size, cfg.dsed) == (3, 8, 5, 16)
    assert cfg.lr == 2e-4 and cfg.down_dims == (8, 16) and cfg.mode == "chunked" and not cfg.progress
    default, _ = parse_args(["--demos", "d", "--out", "o"])
    assert default == TrainConfig() and default.down_dims == (32, 64, 128) and default.window == 16
    (tmp_path / "bad.json").write_text(json.dumps({"widnow": 8}))
    with pytest.raises(ValueError, match="widnow"):
        parse_args(["--demos", "d", "--out", "o", "--config", str(tmp_path / "bad.json")])
    with pytest.raises(ValueError, match="mode"):
        TrainConfig(mode="diffusion")


def test_cosine_schedule_with_warmup() -> None:
    f = cosine_with_warmup(10, 110)
    assert f(0) == 0.0 and f(5) == 0.5 and f(10) == 1.0
    assert abs(f(60) - 0.5) < 1e-12 and f(110) == 0.0 and f(200) == 0.0
    assert all(f(s) >= f(s + 1) for s in range(10, 110))


def test_cli_end_to_end(demos_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    flags = ["--demos", str(demos_file), "--out", str(out), "--window", "8", "--down-dims", "8,16",
             "--n-groups", "4", "--dsed", "8", "--steps", "6", "--batch", "16", "--threads", "1",
             "--calib-episodes", "2", "--no-progress"]
    main([*flags, "--stop-after", "4"])
    assert "continue with --resume" in capsys.readouterr().out
    main([*flags, "--resume"])
    assert "bundle written" in capsys.readouterr().out
    assert load_bundle(out).config.down_dims == (8, 16)
    assert [json.loads(line)["step"] for line in (out / "log.jsonl").read_text().splitlines()] == [4, 6]


def test_toy_closed_loop_evaluation_runs(demos_file: Path, tmp_path: Path) -> None:
    from sfp_train.toy import evaluate

    train(tiny(steps=2, mode="chunked", execute=4, euler_steps=2), demos_file, tmp_path / "t")
    policy = load_bundle(tmp_path / "t")
    results = [evaluate(policy, s, n_episodes=2, execute=4, euler_steps=2) for s in ("shifted", "chunked")]
    for r in results:
        assert 0.0 <= r["success_rate"] <= 1.0 and r["mean_final_dist"] >= 0.0
    assert results[0]["mean_start_dist"] == results[1]["mean_start_dist"]  # same goals for both samplers


def _two_process_run(demos_file: Path, cfg: TrainConfig, out: Path) -> None:
    """`torchrun --nproc_per_node 2 -m sfp_train.train` (gloo on CPU) with `cfg`."""
    import subprocess
    import sys

    config = out.parent / f"{out.name}.json"
    config.write_text(json.dumps(cfg.to_dict()))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "sfp_train.train", "--demos", str(demos_file), "--out", str(out), "--config", str(config)]
    subprocess.run(cmd, check=True, timeout=600, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})


@pytest.mark.parametrize("mode", ["sfp", "chunked"])
def test_two_processes_train_as_one(demos_file: Path, tmp_path: Path, mode: str) -> None:
    # The same 6 steps in one process and data-parallel in two: the same loss curve and the
    # same EMA bundle, up to float summation order (two half-batch means vs one batch mean).
    cfg = tiny(mode=mode, steps=6, log_every=1)
    train(cfg, demos_file, tmp_path / "one")
    _two_process_run(demos_file, cfg, tmp_path / "two")
    logs = [[json.loads(line) for line in (tmp_path / d / "log.jsonl").read_text().splitlines()] for d in ("one", "two")]
    assert [e["step"] for e in logs[0]] == [e["step"] for e in logs[1]] == list(range(1, 7))
    for a, b in zip(*logs):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-4)
    one, two = (load_file(str(tmp_path / d / "model.safetensors")) for d in ("one", "two"))
    assert one.keys() == two.keys()
    # Adam moves a parameter by about lr per step whatever its gradient's size, so summation
    # noise in a near-zero gradient can move that one parameter by up to steps·lr; the
    # weights as a whole agree to 1e-3.
    for k in one:
        torch.testing.assert_close(two[k], one[k], rtol=0, atol=cfg.steps * cfg.lr)
    diff = sum(float((two[k] - one[k]).pow(2).sum()) for k in one) ** 0.5
    norm = sum(float(one[k].pow(2).sum()) for k in one) ** 0.5
    assert diff < 1e-3 * norm
    summary = json.loads((tmp_path / "two" / "train.json").read_text())
    assert summary["processes"] == 2 and summary["finished"]


def test_two_processes_need_an_even_split(demos_file: Path, tmp_path: Path) -> None:
    import subprocess

    with pytest.raises(subprocess.CalledProcessError):
        _two_process_run(demos_file, tiny(batch=33, steps=2), tmp_path / "odd")


def test_holdout_and_offline_evaluation(demos_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--holdout 2` trains on 6 of the 8 episodes and records the other two; `evaluate` replays
    exactly those by default and reports per-step and per-position errors."""
    from sfp_train.demos import load_demos
    from sfp_train.offline import evaluate, parse_episodes

    out = tmp_path / "held"
    res = train(tiny(holdout=2, mode="chunked", execute=3, euler_steps=2), demos_file, out)
    demos = load_demos(demos_file)
    summary = json.loads((out / "train.json").read_text())
    assert summary["holdout_episodes"] == [6, 7] and summary["episodes"] == 6
    assert summary["samples"] == int(demos.episode_ends[5]) and res.finished

    main(["evaluate", "--bundle", str(out), "--demos", str(demos_file), "--json", str(tmp_path / "r.json")])
    text = capsys.readouterr().out
    assert "on 2 episodes" in text and "per horizon position" in text
    r = json.loads((tmp_path / "r.json").read_text())
    steps = int(demos.episode_ends[7] - demos.episode_ends[5])
    assert r["episodes"] == [6, 7] and r["steps"] == steps and r["sampler"] == "chunked"
    assert len(r["per_position"]) == 8 and len(r["per_dim_rmse_of_range"]) == 2
    assert r["per_step"]["values"] == 2 * steps and 0 < r["per_step"]["rmse_of_range"] < 10

    # The error is measured against the recorded actions: the same policy with its output moved
    # by one action range (same noise, same plans) errs by exactly one range more on average.
    shifted = tmp_path / "shifted"
    import shutil

    shutil.copytree(out, shifted)
    tensors = load_file(str(shifted / "model.safetensors"))
    scale = tensors["normalizer.params_dict.action.scale"]
    tensors["normalizer.params_dict.action.offset"] = tensors["normalizer.params_dict.action.offset"] - 2.0
    from safetensors.torch import save_file

    save_file(tensors, str(shifted / "model.safetensors"))
    far = evaluate(shifted, demos, [6, 7])
    assert bool((scale != 0).all())
    assert far.per_step["mean_of_range"] == pytest.approx(r["per_step"]["mean_of_range"] + 1.0, abs=1e-4)
    assert far.per_step["rmse_of_range"] >= 1.0 - r["per_step"]["rmse_of_range"]

    assert parse_episodes("-2:", 8) == [6, 7] and parse_episodes("1,3:5", 8) == [1, 3, 4]
    with pytest.raises(ValueError, match="out of range"):
        parse_episodes("9", 8)
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--bundle", str(out), "--demos", str(demos_file), "--episodes", "12"])
    assert e.value.code == 2
    with pytest.raises(ValueError, match="leaves no training episode"):
        train(tiny(holdout=8), demos_file, tmp_path / "none")


def test_shifted_offline_evaluation_covers_every_position(demos_file: Path, tmp_path: Path) -> None:
    from sfp_train.demos import load_demos
    from sfp_train.offline import evaluate, report

    out = tmp_path / "sfp"
    train(tiny(steps=4), demos_file, out)
    r = evaluate(out, load_demos(demos_file), [0])
    assert r.sampler == "shifted" and len(r.per_position) == 8 and "0: " in report(r)
    # Position 0 is the executed action: its error is the per-step error.
    assert r.per_position[0]["rmse_of_range"] == pytest.approx(r.per_step["rmse_of_range"], rel=1e-6)


def test_threads_and_wait_policy_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from sfp_train.train import _cpu_cores, default_threads

    assert os.environ.get("OMP_WAIT_POLICY")  # set by sfp_train before torch loaded (PASSIVE unless exported)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert default_threads() == 3
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert default_threads() == _cpu_cores() and default_threads(world_size=64) == 1


def test_the_bundle_carries_the_obs_limit_and_the_demos_input_features(tmp_path: Path) -> None:
    demos = expert_demos(4, seed=1)
    features = {"agent": {"type": "STATE", "shape": [demos.obs_dim - 1]}, "goal": {"type": "STATE", "shape": [1]}}
    named = save_demos(type(demos)(demos.obs, demos.action, demos.episode_ends,
                                   {**demos.metadata, "input_features": json.dumps(features)}),
                       tmp_path / "named.safetensors")
    train(tiny(steps=2, obs_limit=50.0), named, tmp_path / "b")
    config = json.loads((tmp_path / "b" / "config.json").read_text())
    assert config["obs_limit"] == 50.0
    assert config["input_features"] == features and list(config["input_features"]) == ["agent", "goal"]
    # A bundle's config.json used as --config carries its obs_limit into the next run.
    cfg, _ = parse_args(["--demos", str(named), "--out", str(tmp_path / "c"), "--config",
                         str(tmp_path / "b" / "config.json")])
    assert cfg.obs_limit == 50.0
    train(tiny(steps=2), save_demos(demos, tmp_path / "plain.safetensors"), tmp_path / "p")
    plain = json.loads((tmp_path / "p" / "config.json").read_text())
    assert "obs_limit" not in plain and "input_features" not in plain
    for bad in (0.5, 1e5, float("nan")):
        with pytest.raises(ValueError, match="obs_limit"):
            tiny(obs_limit=bad)
