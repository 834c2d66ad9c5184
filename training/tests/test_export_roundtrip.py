"""End to end against the Rust exporter: bundle -> `sfp-export convert` -> `sfp-export eval`.

Needs `SFP_EXPORT` (path to a built `sfp-export` binary); skipped without it.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from sfp_train import SfpConfig, save_bundle
from sfp_train.calib import sampler_path_inputs
from sfp_train.golden import make_io, random_policy, smooth_obs

# A shape no fixture uses: 5-dim actions, H = 4, W = 12, three levels, kernel 5, 2 groups, dsed 6.
CONFIG = SfpConfig(action_dim=5, obs_dim=4, n_obs_steps=4, window=12, down_dims=(8, 16, 24),
                   kernel_size=5, n_groups=2, diffusion_step_embed_dim=6, time_embed_scale=37.5)
SEED = 4242


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} exited {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")


def _exporter() -> str:
    exe = os.environ.get("SFP_EXPORT")
    if not exe:
        pytest.skip("SFP_EXPORT is not set (path to a built sfp-export binary)")
    if not Path(exe).is_file():
        pytest.fail(f"SFP_EXPORT={exe} is not a file")
    return exe


def test_export_roundtrip(tmp_path: Path) -> None:
    exe = _exporter()

    policy = random_policy(CONFIG, SEED)
    bundle = save_bundle(policy, CONFIG, tmp_path / "bundle")
    ref = make_io(policy, SEED)
    io_path = tmp_path / "io.safetensors"
    save_file(ref, str(io_path))

    sfp = tmp_path / "p.sfp"
    out = tmp_path / "out.safetensors"
    _run([exe, "convert", str(bundle), "-o", str(sfp)])
    _run([exe, "eval", str(sfp), "--io", str(io_path), "-o", str(out)])
    got = load_file(str(out))

    assert "net.velocity" in got or "roll.action" in got, f"eval wrote neither output: {sorted(got)}"
    if "net.velocity" in got:
        v_ref, v = ref["net.velocity"], got["net.velocity"]
        assert v.shape == v_ref.shape
        err = float((v - v_ref).abs().max())
        assert err <= 1e-4 * (1 + float(v_ref.abs().max())), f"net.velocity max error {err}"
    if "roll.action" in got:
        a_ref, a = ref["roll.action"], got["roll.action"]
        assert a.shape == a_ref.shape
        span = 2.0 / policy.normalizer.params_dict["action"]["scale"].detach().abs()
        err = (a - a_ref).abs().amax(0)
        assert torch.all(err <= 1e-3 * span), f"roll.action max error per dim {err.tolist()}, allowed {(1e-3 * span).tolist()}"


@torch.no_grad()
def test_quantised_export_of_an_unseen_shape_stays_within_3_percent(tmp_path: Path) -> None:
    """Calibrate on the policy's own sampler path, evaluate on held-out sampler-path inputs."""
    exe = _exporter()
    policy = random_policy(CONFIG, SEED)
    bundle = save_bundle(policy, CONFIG, tmp_path / "bundle")
    gen = torch.Generator().manual_seed(SEED + 10)
    steps = 2 * CONFIG.window
    calib = sampler_path_inputs(policy, [smooth_obs(policy, steps, gen) for _ in range(4)], seed=1)
    held_out = sampler_path_inputs(policy, [smooth_obs(policy, steps, gen) for _ in range(2)], seed=2)
    velocity = policy.model(held_out["net.sample"], held_out["net.timestep"], held_out["net.global_cond"])
    held_out["net.velocity"] = velocity.contiguous()
    save_file(calib, str(tmp_path / "calib.safetensors"))
    save_file(held_out, str(tmp_path / "io.safetensors"))
    sfp, out = tmp_path / "q.sfp", tmp_path / "out.safetensors"
    _run([exe, "convert", str(bundle), "-o", str(sfp), "--quantize", "int8", "--calib", str(tmp_path / "calib.safetensors")])
    _run([exe, "eval", str(sfp), "--io", str(tmp_path / "io.safetensors"), "-o", str(out)])
    v, v_ref = load_file(str(out))["net.velocity"], held_out["net.velocity"]
    assert not torch.isnan(v).any(), "sampler-path inputs use schedule time vectors only"
    rel = float(((v - v_ref).pow(2).mean() / v_ref.pow(2).mean()).sqrt())
    print(f"int8x16 relative RMSE on held-out sampler-path inputs: {100 * rel:.3f} %")
    assert rel <= 0.03, f"relative RMSE {rel:.4f} > 3 %"
