"""The committed fixtures agree with this reference and have the docs/spec.md §6 layout."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from conftest import FIXTURES_DIR
from sfp_train import load_bundle
from sfp_train.golden import EXTRA_STEPS, FIXTURES, NET_BATCH, make_io, random_policy
from sfp_train.schedule import tau


@pytest.mark.parametrize("fx", FIXTURES, ids=lambda f: f.name)
@torch.no_grad()
def test_fixture_reproduces(fx) -> None:
    d: Path = FIXTURES_DIR / fx.name
    if not (d / "io.safetensors").exists():
        pytest.skip(f"fixture {d} not generated (run python -m sfp_train.golden)")
    policy = load_bundle(d).eval()
    assert policy.config == fx.config
    io = load_file(str(d / "io.safetensors"))
    c = fx.config
    T = c.window + EXTRA_STEPS
    shapes = {
        "net.sample": (NET_BATCH, c.window, c.action_dim), "net.timestep": (NET_BATCH, c.window),
        "net.global_cond": (NET_BATCH, c.n_obs_steps * c.obs_dim), "net.velocity": (NET_BATCH, c.window, c.action_dim),
        "roll.obs": (T, c.obs_dim), "roll.noise": (c.window + T - 1, c.action_dim), "roll.action": (T, c.action_dim),
    }
    assert {k: tuple(v.shape) for k, v in io.items()} == shapes
    assert all(v.dtype == torch.float32 for v in io.values())
    assert torch.equal(io["net.timestep"][0], tau(0, c.window))
    assert any(torch.equal(row, tau(c.window - 1, c.window)) for row in io["net.timestep"])

    v = policy.model(io["net.sample"], io["net.timestep"], io["net.global_cond"])
    assert torch.allclose(v, io["net.velocity"], rtol=0, atol=1e-5)
    a = policy.rollout(io["roll.obs"], io["roll.noise"])
    assert torch.allclose(a, io["roll.action"], rtol=0, atol=1e-5)
    # Observations stay inside the normaliser's range, so normalised obs lie in (-1, 1).
    assert policy.normalizer.normalize("obs", io["roll.obs"]).abs().max() < 1.0


@pytest.mark.parametrize("fx", FIXTURES[1:], ids=lambda f: f.name)
def test_generation_is_deterministic(fx) -> None:
    a = make_io(random_policy(fx.config, fx.seed), fx.seed)
    b = make_io(random_policy(fx.config, fx.seed), fx.seed)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_policies_are_perturbed() -> None:
    policy = random_policy(FIXTURES[1].config, FIXTURES[1].seed)
    for name, p in policy.state_dict().items():
        assert not torch.all(p == 0), name
        assert not torch.all(p == 1), name
    nrm = policy.normalizer.params_dict["action"]
    assert len(set(nrm["scale"].tolist())) == policy.config.action_dim


# ---- the golden writer for any bundle (`python -m sfp_train.golden --bundle DIR -o FILE`) ----
import os
import shutil
import subprocess

from safetensors.torch import save_file

from sfp_train.golden import main as golden_main, write_bundle_golden
from sfp_train.samplers import BundleSampler

SAMPLER_FIXTURES = ["default", "dp/ddim_w8", "sdp/streaming_w8"]


def _sfp_export() -> Path | None:
    """The sfp-export binary of this checkout (`cargo build --release -p sfp-export`), if built."""
    env = os.environ.get("SFP_EXPORT")
    if env:
        return Path(env)
    found = FIXTURES_DIR.parents[1] / "target" / "release" / "sfp-export"
    return found if found.exists() else None


@pytest.mark.parametrize("name", SAMPLER_FIXTURES)
def test_bundle_golden_reproduces_its_sampler(name, tmp_path, one_thread) -> None:
    bundle = FIXTURES_DIR / name
    out = tmp_path / "io.safetensors"
    golden_main(["--bundle", str(bundle), "-o", str(out), "--batch", "6", "--seed", "3"])
    io = load_file(str(out))
    s = BundleSampler.load(bundle)
    c = s.policy.config
    T = io["roll.obs"].shape[0]
    assert T == (c.window + 8 if s.sampler == "shifted" else 3 * s.execute + 3)
    assert io["roll.noise"].shape == (s.noise_rows(T), c.action_dim)
    assert io["net.sample"].shape == (6, c.window, c.action_dim)
    assert io["net.timestep"].shape == (6, c.window)
    # The references are the bundle's own sampler and network on those inputs.
    assert torch.equal(s.rollout(io["roll.obs"], io["roll.noise"]), io["roll.action"])
    v = s.policy.model(io["net.sample"], io["net.timestep"], io["net.global_cond"])
    assert torch.allclose(v, io["net.velocity"], rtol=0, atol=1e-6)
    if s.sampler == "shifted":  # net items come from the rollout: schedule vectors only
        sched = [tau(i, c.window) for i in range(c.window)]
        assert all(any(torch.equal(row, t) for t in sched) for row in io["net.timestep"])
        assert torch.equal(io["net.timestep"][0], tau(0, c.window))
    # Seeded: the same call writes the same tensors.
    again = write_bundle_golden(bundle, tmp_path / "again.safetensors", batch=6, seed=3)
    assert all(torch.equal(again[k], io[k]) for k in io)


def test_bundle_golden_rejects_a_bad_request(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        golden_main(["--bundle", str(tmp_path / "missing"), "-o", str(tmp_path / "x.safetensors")])
    assert e.value.code == 2 and "error:" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        golden_main(["--bundle", str(FIXTURES_DIR / "default")])  # no -o


@pytest.mark.skipif(_sfp_export() is None, reason="sfp-export not built (cargo build --release -p sfp-export)")
def test_sfp_export_eval_passes_on_the_written_golden_and_fails_on_a_perturbed_blob(tmp_path, one_thread) -> None:
    exe = str(_sfp_export())
    bundle = FIXTURES_DIR / "small_w8_k5"
    io = tmp_path / "io.safetensors"
    write_bundle_golden(bundle, io)
    blob = tmp_path / "f32.sfp"
    subprocess.run([exe, "convert", str(bundle), "-o", str(blob)], check=True, capture_output=True)
    ok = subprocess.run([exe, "eval", str(blob), "--io", str(io)], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "roll.action: max |error|" in ok.stdout and "net.velocity: max |error|" in ok.stdout
    assert "of the action range" in ok.stdout and ok.stdout.rstrip().endswith("pass")

    # The same bundle with one weight tensor off by 2 %: its blob must fail the f32 tolerance.
    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copy(bundle / "config.json", bad / "config.json")
    tensors = load_file(str(bundle / "model.safetensors"))
    tensors["model.final_conv.1.weight"] = tensors["model.final_conv.1.weight"] * 1.02
    save_file(tensors, str(bad / "model.safetensors"))
    bad_blob = tmp_path / "bad.sfp"
    subprocess.run([exe, "convert", str(bad), "-o", str(bad_blob)], check=True, capture_output=True)
    fail = subprocess.run([exe, "eval", str(bad_blob), "--io", str(io)], capture_output=True, text=True)
    assert fail.returncode == 1, fail.stdout + fail.stderr
    assert "FAIL" in fail.stdout
