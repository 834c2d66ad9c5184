"""The `sfp` package: blobs, the host policy, typed errors, the emulated MCU, and the
examples of docs/python.md run as written.

The device tests need `SFP_FIRMWARE` (an ELF from `firmware-sim/build-firmware`) and
`qemu-system-arm`; they are skipped without them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import zlib
from pathlib import Path

import numpy as np
import pytest

import sfp

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = ROOT / "policies" / "default"


@pytest.fixture(scope="module")
def int8() -> sfp.Blob:
    return sfp.Blob.convert(DEFAULT, quantize="int8", calib=DEFAULT / "calib.safetensors")


def observations(n: int, seed: int) -> np.ndarray:
    """Reach-like observations (agent in the workspace's lower half, goal at the top)."""
    rng = np.random.default_rng(seed)
    agent = np.cumsum(rng.normal(0, 0.03, (n, 2)), axis=0) + [0.0, -0.75]
    goal = np.tile(rng.uniform([-0.15, 0.7], [0.15, 0.85]), (n, 1))
    return np.concatenate([agent, goal], axis=1).astype(np.float32)


def firmware() -> str:
    elf = os.environ.get("SFP_FIRMWARE")
    if not elf or shutil.which("qemu-system-arm") is None:
        pytest.skip("SFP_FIRMWARE is not set or qemu-system-arm is missing")
    return elf


def test_blob_round_trip_and_config(int8: sfp.Blob, tmp_path: Path) -> None:
    config = json.loads((DEFAULT / "config.json").read_text())
    c = int8.config
    assert (c["action_dim"], c["obs_dim"], c["window"]) == (config["action_dim"], config["obs_dim"], config["window"])
    assert c["down_dims"] == config["down_dims"] and c["precision"] == "int8x16" and c["sampler"] == "shifted"
    int8.save(tmp_path / "p.sfp")
    assert sfp.Blob.load(tmp_path / "p.sfp").to_bytes() == int8.to_bytes() == (tmp_path / "p.sfp").read_bytes()
    assert len(int8) == len(int8.to_bytes()) and sfp.Blob.convert(DEFAULT).config["precision"] == "f32"


def test_policy_steps_like_the_runtime(int8: sfp.Blob) -> None:
    obs = observations(30, 1)
    policy = sfp.Policy(int8)
    policy.reset(seed=7)
    assert policy.evaluations_next_step == int8.config["window"]  # the warm-up
    first = np.stack([policy.step(o) for o in obs])
    assert first.dtype == np.float32 and first.shape == (30, 2) and np.isfinite(first).all()
    assert policy.steps_taken == 30 and policy.evaluations_next_step == 1
    assert policy.window().shape == (int8.config["window"], 2)
    policy.reset(seed=7)
    assert np.array_equal(np.stack([policy.step(o) for o in obs]), first)  # same seed, same actions
    policy.reset(seed=8)
    assert not np.array_equal(np.stack([policy.step(o) for o in obs]), first)


def test_errors_are_typed(int8: sfp.Blob, tmp_path: Path) -> None:
    policy = sfp.Policy(int8)
    with pytest.raises(sfp.InputError, match="Observation buffer has length 3, expected 4"):
        policy.step([0.0, 0.0, 0.0])
    with pytest.raises(sfp.InputError, match="NaN"):
        policy.step([0.0, float("nan"), 0.0, 0.8])
    with pytest.raises(sfp.InputError):
        policy.step([1e6, 0.0, 0.0, 0.8])
    # Millimetres where the policy was trained on metres: refused by the blob's observation
    # limit (±4 normalised by default), not acted on.
    with pytest.raises(sfp.InputError, match=r"outside ±4"):
        policy.step([1000.0 * v for v in observations(1, 0)[0]])
    policy.step(observations(1, 0)[0])  # still usable after refused inputs
    data = int8.to_bytes()
    with pytest.raises(sfp.BlobError, match="truncated"):
        sfp.Blob.from_bytes(data[: len(data) // 2])
    corrupt = bytearray(data)
    corrupt[len(corrupt) // 2] ^= 0x40
    with pytest.raises(sfp.BlobError):
        sfp.Blob.from_bytes(bytes(corrupt))
    with pytest.raises(sfp.ExportError):
        sfp.Blob.convert(tmp_path / "no-such-bundle")
    with pytest.raises(ValueError, match="quantize"):
        sfp.Blob.convert(DEFAULT, quantize="int4")
    with pytest.raises(FileNotFoundError):
        sfp.Blob.load(tmp_path / "missing.sfp")
    with pytest.raises(sfp.DeviceError):
        sfp.Device.qemu(tmp_path / "missing.elf", int8)
    assert issubclass(sfp.InputError, sfp.SfpError) and issubclass(sfp.DeviceError, sfp.SfpError)


def test_the_emulated_mcu_matches_the_host_bit_for_bit(int8: sfp.Blob) -> None:
    elf = firmware()
    policy = sfp.Policy(int8)
    with sfp.Device.qemu(elf, int8) as device:
        assert "mps2-an386" in device.description
        for seed in (3, 4):
            info = device.reset(seed)
            assert (info["obs_dim"], info["window"]) == (4, int8.config["window"])
            policy.reset(seed)
            for k, o in enumerate(observations(12, seed)):
                assert np.array_equal(device.step(o), policy.step(o)), (seed, k)
                assert device.last_evaluations == (int8.config["window"] if k == 0 else 1)
                assert device.last_instructions > 0
        device.close()
        with pytest.raises(sfp.DeviceError, match="closed"):
            device.step(observations(1, 0)[0])


def test_frames_go_to_the_emulated_mcu_and_leave_its_actions_alone(int8: sfp.Blob) -> None:
    elf = firmware()
    rng = np.random.default_rng(5)
    with sfp.Device.qemu(elf, int8) as plain, sfp.Device.qemu(elf, int8) as camera:
        for device in (plain, camera):
            info = device.reset(9)
        assert info["frame_capacity_bytes"] > 96 * 96 * 3
        for k, o in enumerate(observations(4, 9)):
            assert camera.next_k == k
            rgb = rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)
            held = camera.send_frame(0, k, rgb)
            assert (held["camera"], held["k"], held["width"], held["height"], held["format"]) == (0, k, 96, 96, 1)
            assert held["bytes"] == rgb.size and held["crc"] == zlib.crc32(rgb.tobytes())
            gray = rng.integers(0, 256, (84, 84), dtype=np.uint8)
            assert camera.send_frame(1, k, gray)["format"] == 0
            assert np.array_equal(camera.step(o), plain.step(o)), k
        with pytest.raises(sfp.InputError):
            camera.send_frame(0, 4, np.zeros((8, 8, 3), dtype=np.float32))
        with pytest.raises(sfp.InputError):
            camera.send_frame(0, 4, np.zeros((8, 8, 4), dtype=np.uint8))
        with pytest.raises(sfp.DeviceError, match="expected k = 4"):
            camera.send_frame(0, 7, np.zeros((8, 8), dtype=np.uint8))
        with pytest.raises(sfp.DeviceError, match="frame too large"):
            camera.send_frame(0, 4, np.zeros((2048, 2048, 3), dtype=np.uint8))


def _doc_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "python.md").read_text(), flags=re.S)


def test_the_docs_examples_run(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(ROOT)
    host, device = _doc_blocks()
    scope: dict[str, object] = {}
    exec(compile(host, "docs/python.md (host)", "exec"), scope)
    line = capsys.readouterr().out
    successes = int(line.split("/")[0])
    assert successes >= 5, line  # the bundled policy on a Python port of its task
    if os.environ.get("SFP_FIRMWARE") and shutil.which("qemu-system-arm"):
        exec(compile(device, "docs/python.md (device)", "exec"), scope)
        assert "instructions for the last step" in capsys.readouterr().out


ENCODER_FIXTURE = ROOT / "tests" / "fixtures" / "encoder" / "mono48x64_crop45x61"


def camera_observations(blob: sfp.Blob, n: int, seed: int) -> list[dict[str, np.ndarray]]:
    """Dict observations in the LeRobot style: a mono frame and two state keys (3 values)."""
    c, h, w = blob.config["obs_encoder"]["image_shape"]
    rng = np.random.default_rng(seed)
    return [{"observation.images.cam": rng.integers(0, 256, (h, w), dtype=np.uint8),
             "observation.state": rng.normal(0, 0.5, 2).astype(np.float32),
             "observation.gripper": rng.normal(0, 0.5, 1).astype(np.float32)} for _ in range(n)]


def test_a_camera_policy_takes_dict_observations_and_refuses_others() -> None:
    blob = sfp.Blob.convert(ENCODER_FIXTURE, quantize="int8", calib=ENCODER_FIXTURE / "calib.safetensors")
    enc = blob.config["obs_encoder"]
    assert (enc["image_shape"], enc["state_dim"]) == ([1, 48, 64], 3)
    policy = sfp.Policy(blob)
    policy.reset(2)
    obs = camera_observations(blob, 4, 2)
    actions = [policy.step(o) for o in obs]
    assert all(a.shape == (blob.config["action_dim"],) and np.isfinite(a).all() for a in actions)
    # The same dict with the state keys concatenated by hand and the frame as [H, W, 1].
    again = sfp.Policy(blob)
    again.reset(2)
    for o, a in zip(obs, actions):
        state = np.concatenate([o["observation.state"], o["observation.gripper"]])
        assert np.array_equal(again.step({"image": o["observation.images.cam"][..., None], "s": state}), a)
    with pytest.raises(sfp.InputError, match="dict observation"):
        policy.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(sfp.InputError, match="exactly one frame"):
        policy.step({"observation.state": np.zeros(3, dtype=np.float32)})
    with pytest.raises(sfp.InputError, match="uint8 image"):
        policy.step({"cam": np.zeros((47, 64), dtype=np.uint8), "s": np.zeros(3, dtype=np.float32)})
    with pytest.raises(sfp.InputError, match="3"):
        policy.step({"cam": np.zeros((48, 64), dtype=np.uint8), "s": np.zeros(2, dtype=np.float32)})
    # A state policy takes a dict of state values too, and no images.
    state = sfp.Policy(sfp.Blob.convert(DEFAULT))
    o = observations(1, 0)[0]
    assert np.array_equal(state.step({"agent": o[:2], "goal": o[2:]}), sfp.Policy(sfp.Blob.convert(DEFAULT)).step(o))
    with pytest.raises(sfp.InputError, match="no camera"):
        state.step({"cam": np.zeros((8, 8, 3), dtype=np.uint8), "s": o})


def test_a_camera_policy_on_the_emulated_mcu_matches_the_host_bit_for_bit() -> None:
    elf = firmware()
    blob = sfp.Blob.convert(ENCODER_FIXTURE, quantize="int8", calib=ENCODER_FIXTURE / "calib.safetensors")
    policy = sfp.Policy(blob)
    with sfp.Device.qemu(elf, blob) as device:
        device.reset(5)
        policy.reset(5)
        for k, o in enumerate(camera_observations(blob, 5, 5)):
            assert np.array_equal(device.step(o), policy.step(o)), k
        # Without its frame the device refuses the step by name and the episode goes on.
        state = np.zeros(3, dtype=np.float32)
        with pytest.raises(sfp.DeviceError, match="no camera frame held for step 5"):
            device._device.step(state.tolist())
        o = camera_observations(blob, 1, 6)[0]
        assert np.array_equal(device.step(o), policy.step(o))
