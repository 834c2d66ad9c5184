"""The camera policy's observation encoder (docs/encoder.md): config, crops, spatial softmax,
the bundle round trip and the export through the Rust CLI."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import torch

from sfp_train import SfpConfig, load_bundle, save_bundle
from sfp_train.encoder import EncoderConfig, ObsEncoder, ResNet18Encoder, centre_crop, crop_start, spatial_softmax
from sfp_train.golden import ENCODER_FIXTURES, random_policy

ENCODER = EncoderConfig("image", (3, 32, 40), (28, 36), ((4, 5, 2), (8, 3, 2)), 6, 10, 2)
CONFIG = SfpConfig(2, 12, 2, 8, (16, 32), 3, 4, 16, 100.0, ENCODER)


def test_config_round_trips_and_names_bad_fields() -> None:
    d = CONFIG.to_dict()
    assert d["obs_encoder"] == {"image_key": "image", "image_shape": [3, 32, 40], "crop": [28, 36],
                                "conv": [[4, 5, 2], [8, 3, 2]], "keypoints": 6, "features": 10, "state_dim": 2}
    assert SfpConfig.from_dict(d) == CONFIG
    assert CONFIG.state_dim == 2
    bad = json.loads(json.dumps(d))
    bad["obs_encoder"]["kernels"] = 3
    with pytest.raises(ValueError, match="obs_encoder.kernels"):
        SfpConfig.from_dict(bad)
    with pytest.raises(ValueError, match="features \\+ state_dim"):
        SfpConfig(2, 13, 2, 8, (16, 32), 3, 4, 16, 100.0, ENCODER)
    with pytest.raises(ValueError, match="crop"):
        EncoderConfig("image", (3, 32, 40), (33, 36), (), 6, 10, 2)
    with pytest.raises(ValueError, match="odd kernel"):
        EncoderConfig("image", (3, 32, 40), (28, 36), ((4, 4, 2),), 6, 10, 2)


def test_centre_crop_rounds_half_to_even_as_torchvision() -> None:
    # (48 - 45) / 2 = 1.5 -> 2; (64 - 61) / 2 = 1.5 -> 2; (9 - 4) / 2 = 2.5 -> 2; 7 / 2 -> 4.
    assert [crop_start(48, 45), crop_start(64, 61), crop_start(9, 4), crop_start(11, 4)] == [2, 2, 2, 4]
    frames = torch.arange(9 * 11).reshape(1, 1, 9, 11)
    assert centre_crop(frames, (4, 4))[0, 0, 0, 0].item() == 2 * 11 + 4


def test_spatial_softmax_finds_the_peak_on_a_minus_one_to_one_grid() -> None:
    maps = torch.zeros(1, 2, 3, 5)
    maps[0, 0, 2, 4] = 50.0  # bottom right
    xy = spatial_softmax(maps)
    assert torch.allclose(xy, torch.tensor([[1.0, 1.0, 0.0, 0.0]]), atol=1e-6)


def test_a_camera_bundle_round_trips(tmp_path: Path) -> None:
    policy = random_policy(CONFIG, seed=3)
    save_bundle(policy, CONFIG, tmp_path)
    names = set(policy.state_dict())
    assert {"obs_encoder.convs.0.weight", "obs_encoder.keypoints.bias", "obs_encoder.features.weight"} <= names
    assert policy.normalizer.params_dict["obs"]["scale"].shape == (2,)
    loaded = load_bundle(tmp_path).eval()
    frames = torch.randint(0, 256, (2, 2, 3, 32, 40), dtype=torch.uint8)
    state = torch.randn(2, 2, 2)
    with torch.no_grad():
        rows = loaded.observation_rows(state, frames)
        assert rows.shape == (2, 2, 12)
        assert torch.equal(rows, policy.observation_rows(state, frames))
        # Training crops move the features; evaluation's centre crop is deterministic.
        crop = policy.observation_rows(state, frames, train_crop=True, generator=torch.Generator().manual_seed(0))
        assert not torch.equal(crop, rows)
    with pytest.raises(ValueError, match="needs frames"):
        policy.observation_rows(state)


def test_encoder_macs_and_the_resnet_option() -> None:
    enc = ObsEncoder(ENCODER)
    # 4*3*25*14*18 + 8*4*9*7*9 + 6*8*7*9 + 12*10.
    assert enc.macs() == 4 * 3 * 25 * 14 * 18 + 8 * 4 * 9 * 7 * 9 + 6 * 8 * 7 * 9 + 12 * 10
    resnet = ResNet18Encoder(EncoderConfig("image", (3, 96, 96), (84, 84), (), 32, 64, 2))
    assert 11_000_000 < sum(p.numel() for p in resnet.parameters()) < 11_500_000
    with torch.no_grad():
        assert resnet(torch.zeros(1, 3, 96, 96, dtype=torch.uint8)).shape == (1, 64)


@pytest.mark.skipif("SFP_EXPORT" not in os.environ, reason="needs the sfp-export binary (scripts/test.sh sets it)")
def test_the_exporter_writes_camera_blobs(tmp_path: Path) -> None:
    bundle = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / ENCODER_FIXTURES[0].name
    exe = os.environ["SFP_EXPORT"]
    done = subprocess.run([exe, "convert", str(bundle), "-o", str(tmp_path / "f32.sfp")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "f32.sfp").read_bytes()[4] == 3  # format version 3: the encoder follows the header
    done = subprocess.run([exe, "convert", str(bundle), "-o", str(tmp_path / "q.sfp"), "--quantize", "int8"],
                          capture_output=True, text=True)
    assert done.returncode != 0 and "calib.frames" in done.stderr
    done = subprocess.run([exe, "convert", str(bundle), "-o", str(tmp_path / "q.sfp"), "--quantize", "int8",
                           "--calib", str(bundle / "calib.safetensors")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
