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


def _exporter() -> Path:
    """`SFP_EXPORT`, else the workspace's release build; the test is skipped without one."""
    exporter = Path(os.environ.get("SFP_EXPORT") or Path(__file__).resolve().parents[2] / "target/release/sfp-export")
    if not exporter.exists():
        pytest.skip("sfp-export is not built (cargo build --release -p sfp-export)")
    return exporter


def test_the_bundle_exports_and_runs_in_the_runtime(camera_demos: Path, tmp_path: Path) -> None:
    """f32 and int8 blobs of the trained bundle load and step on dict observations (the encoder's
    numerics against PyTorch: tests/tests/encoder.rs)."""
    sfp = pytest.importorskip("sfp")
    exporter = _exporter()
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


def _lerobot_with_camera(demos: Demos, root: Path, kind: str) -> Path:
    """A LeRobot v2.1 dataset of `demos` written with pyarrow (and PyAV for video), its frames
    under `observation.image` as `kind` ("image": PNG bytes in the Parquet column; "video": an
    MP4 per episode), as LeRobot records them."""
    import io

    import av
    import pyarrow as pa
    import pyarrow.parquet as pq
    from PIL import Image

    from sfp_train.formats import save_lerobot

    state_only = Demos(demos.obs, demos.action, demos.episode_ends, dict(demos.metadata))
    save_lerobot(state_only, root)
    info = json.loads((root / "meta" / "info.json").read_text())
    info["features"]["observation.image"] = {"dtype": kind, "shape": [SIDE, SIDE, 3],
                                             "names": ["height", "width", "channel"]}
    starts = demos.episode_starts().tolist()
    for e, (start, end) in enumerate(zip(starts, demos.episode_ends.tolist())):
        frames = demos.frames[start:end].numpy()
        if kind == "image":
            path = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
            table = pq.read_table(path)
            cells = []
            for f in frames:
                png = io.BytesIO()
                Image.fromarray(f).save(png, format="PNG")
                cells.append({"bytes": png.getvalue(), "path": None})
            column = pa.array(cells, type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
            pq.write_table(table.append_column("observation.image", column), path)
        else:
            out = root / "videos" / "chunk-000" / "observation.image" / f"episode_{e:06d}.mp4"
            out.parent.mkdir(parents=True, exist_ok=True)
            with av.open(str(out), "w") as container:
                stream = container.add_stream("libx264", rate=10)
                stream.width = stream.height = SIDE
                stream.pix_fmt = "yuv444p"
                stream.options = {"crf": "0"}  # lossless in luma/chroma at 4:4:4
                for f in frames:
                    for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                        container.mux(packet)
                for packet in stream.encode():
                    container.mux(packet)
    if kind == "video":
        info["video_path"] = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
    (root / "meta" / "info.json").write_text(json.dumps(info))
    return root


@pytest.mark.parametrize("kind", ["image", "video"])
def test_lerobot_camera_datasets_train_a_policy_that_exports(kind: str, camera_demos: Path, tmp_path: Path) -> None:
    demos = load_demos(camera_demos)
    root = _lerobot_with_camera(demos, tmp_path / f"lerobot-{kind}", kind)
    loaded = load_demos(root, image_key="observation.image")
    assert loaded.frames is not None and loaded.frames.shape == demos.frames.shape
    err = (loaded.frames.int() - demos.frames.int()).abs()
    if kind == "image":
        assert int(err.max()) == 0  # PNG is lossless
    else:
        assert float(err.float().mean()) < 8.0  # the codec's colour conversion, not other frames
    half = load_demos(root, image_key="observation.image", image_size=(SIDE // 2, SIDE // 2))
    assert half.frames.shape[1:] == (SIDE // 2, SIDE // 2, 3)
    with pytest.raises(ValueError, match="not image or video"):
        load_demos(root, image_key="action")
    res = train(tiny(steps=4), root, tmp_path / "b", image_key="observation.image")
    assert res.finished
    raw = json.loads((tmp_path / "b" / "config.json").read_text())
    assert raw["obs_encoder"]["image_key"] == "observation.image"
    assert list(raw["input_features"]) == ["observation.image", "observation.state"]
    sfp = pytest.importorskip("sfp")
    exporter = _exporter()
    subprocess.run([str(exporter), "convert", str(tmp_path / "b"), "-o", str(tmp_path / "p.sfp"), "--quantize", "int8",
                    "--calib", str(tmp_path / "b" / "calib.safetensors")], check=True, capture_output=True)
    p = sfp.Policy(sfp.Blob.load(str(tmp_path / "p.sfp")), seed=0)
    a = p.step({"observation.image": loaded.frames[0].numpy(), "observation.state": loaded.obs[0].numpy()})
    assert a.shape == (2,)


def test_a_diffusion_policy_image_replay_buffer_gives_frames(camera_demos: Path, tmp_path: Path) -> None:
    """diffusion_policy's image replay buffers keep `data/img` as float32 in 0-255."""
    import zarr

    from sfp_train.formats import save_zarr

    demos = load_demos(camera_demos)
    path = save_zarr(Demos(demos.obs, demos.action, demos.episode_ends, dict(demos.metadata)), tmp_path / "r.zarr",
                     obs_key="state")
    zarr.open_group(str(path), mode="a")["data"].create_array("img", data=demos.frames.numpy().astype("float32"))
    loaded = load_demos(path, obs_key="state", image_key="img")
    assert loaded.frames.dtype == torch.uint8 and torch.equal(loaded.frames, demos.frames)
    assert loaded.metadata["image_key"] == "img"
