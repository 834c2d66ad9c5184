"""Training a camera policy (docs/encoder.md, issue #30): demos with frames in, a bundle whose
encoder was trained end to end out, resumable bit for bit, exportable by sfp-export."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from sfp_train import load_bundle
from sfp_train.demos import Demos, load_demos, save_demos
from sfp_train.policy import SfpPolicy
from sfp_train.toy import expert_demos
from sfp_train.train import TrainConfig, split_holdout, train

pytestmark = pytest.mark.usefixtures("one_thread")

SIDE = 16


def tiny(**overrides: object) -> TrainConfig:
    base: dict[str, object] = dict(window=8, n_obs_steps=2, down_dims=(8, 16), kernel_size=3, n_groups=4,
                                   dsed=8, time_embed_scale=20.0, steps=12, batch=16, lr=3e-3, warmup=2,
                                   calib_episodes=3, calib_steps=5, log_every=4, progress=False, threads=1,
                                   obs_encoder={"conv": [[4, 3, 2]], "keypoints": 4, "features": 6})
    base.update(overrides)
    return TrainConfig(**base)  # type: ignore[arg-type]


def with_frames(demos: Demos) -> Demos:
    """The toy demos seen by a camera: a bright 3x3 square where the first two state values put it."""
    n = demos.obs.shape[0]
    frames = torch.zeros(n, SIDE, SIDE, 3, dtype=torch.uint8)
    lo, hi = demos.obs[:, :2].amin(0), demos.obs[:, :2].amax(0)
    pos = ((demos.obs[:, :2] - lo) / (hi - lo + 1e-9) * (SIDE - 3)).long()
    for i in range(n):
        x, y = int(pos[i, 0]), int(pos[i, 1])
        frames[i, y:y + 3, x:x + 3] = torch.tensor([255, 200, 100], dtype=torch.uint8)
    return Demos(demos.obs, demos.action, demos.episode_ends, dict(demos.metadata), frames)


@pytest.fixture(scope="module")
def camera_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_demos(with_frames(expert_demos(6, seed=0)), tmp_path_factory.mktemp("cam") / "cam.safetensors")


def test_frames_round_trip_and_are_checked(camera_demos: Path) -> None:
    demos = load_demos(camera_demos)
    assert demos.frames is not None and demos.image_shape == (3, SIDE, SIDE)
    kept, held = split_holdout(demos, 2)
    assert kept.frames is not None and kept.frames.shape[0] == kept.obs.shape[0] and held == [4, 5]
    with pytest.raises(ValueError, match="frames"):
        Demos(demos.obs, demos.action, demos.episode_ends, {}, demos.frames[:-1])


def test_a_camera_policy_trains_its_encoder_and_writes_calibration_frames(camera_demos: Path, tmp_path: Path) -> None:
    res = train(tiny(), camera_demos, tmp_path / "b")
    assert res.finished and sum(res.losses[-4:]) < sum(res.losses[:4])
    raw = json.loads((tmp_path / "b" / "config.json").read_text())
    enc = raw["obs_encoder"]
    # image_shape and state_dim come from the demos, the crop is 7/8 of the frame (84 of 96).
    assert (enc["image_shape"], enc["crop"], enc["state_dim"]) == ([3, SIDE, SIDE], [14, 14], 4)
    assert raw["obs_dim"] == 6 + 4 and raw["input_features"]["image"] == {"type": "VISUAL", "shape": [3, SIDE, SIDE]}
    policy = load_bundle(tmp_path / "b")
    ckpt = torch.load(tmp_path / "b" / "checkpoints" / "latest.pt", weights_only=False)
    # The encoder was trained (its weights moved from the seed's initialisation) and averaged.
    torch.manual_seed(0)  # the trainer's seed: the initial weights
    init = SfpPolicy(policy.config)
    assert not torch.equal(init.obs_encoder.convs[0].weight, ckpt["model"]["obs_encoder.convs.0.weight"])
    assert torch.equal(policy.state_dict()["obs_encoder.convs.0.weight"], ckpt["ema"]["averaged"]["obs_encoder.convs.0.weight"])
    calib = load_file(str(tmp_path / "b" / "calib.safetensors"))
    assert list(calib) == ["calib.frames"] and calib["calib.frames"].dtype == torch.uint8
    assert calib["calib.frames"].shape == (3 * 5, SIDE, SIDE, 3)  # 3 episodes x 5 steps, HWC


def test_camera_resume_is_bit_exact(camera_demos: Path, tmp_path: Path) -> None:
    full = train(tiny(ckpt_every=100), camera_demos, tmp_path / "full")
    part = train(tiny(ckpt_every=100, stop_after=5), camera_demos, tmp_path / "part")
    rest = train(tiny(ckpt_every=100), camera_demos, tmp_path / "part", resume=True)
    assert part.losses + rest.losses == full.losses  # same crops, batches, noise and updates
    a = load_file(str(tmp_path / "full" / "model.safetensors"))
    b = load_file(str(tmp_path / "part" / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_camera_settings_that_cannot_work_are_refused(camera_demos: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="image_shape"):
        train(tiny(obs_encoder={"image_shape": [1, SIDE, SIDE]}), camera_demos, tmp_path / "x")
    with pytest.raises(ValueError, match="not trained with a camera"):
        train(tiny(mode="dp"), camera_demos, tmp_path / "y")
    state_only = save_demos(expert_demos(2, seed=1), tmp_path / "s.safetensors")
    with pytest.raises(ValueError, match="no frames"):
        train(tiny(), state_only, tmp_path / "z")


def test_the_bundle_exports_and_runs_in_the_runtime(camera_demos: Path, tmp_path: Path) -> None:
    """f32 and int8 blobs of the trained bundle load and step on dict observations (the encoder's
    numerics against PyTorch: tests/tests/encoder.rs)."""
    sfp = pytest.importorskip("sfp")
    exporter = Path(os.environ.get("SFP_EXPORT") or Path(__file__).resolve().parents[2] / "target/release/sfp-export")
    if not exporter.exists():
        pytest.skip("sfp-export is not built (cargo build --release -p sfp-export)")
    train(tiny(), camera_demos, tmp_path / "b")
    bundle = tmp_path / "b"
    for args, name in (([], "f32"), (["--quantize", "int8", "--calib", str(bundle / "calib.safetensors")], "int8")):
        subprocess.run([str(exporter), "convert", str(bundle), "-o", str(tmp_path / f"{name}.sfp"), *args],
                       check=True, capture_output=True)
    demos = load_demos(camera_demos)
    obs, frames = demos.obs[:6], demos.frames[:6]
    window = load_bundle(bundle).config.window
    for name in ("f32", "int8"):
        p = sfp.Policy(sfp.Blob.load(str(tmp_path / f"{name}.sfp")), seed=3)
        assert p.evaluations_next_step == window  # the warm-up
        for k in range(6):
            a = p.step({"image": frames[k].numpy(), "state": obs[k].numpy()})
            assert a.shape == (2,) and bool(torch.isfinite(torch.as_tensor(a)).all())
