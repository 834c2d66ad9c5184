"""Bundle save/load (docs/spec.md §5) and config parsing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors import safe_open

from conftest import FIXTURES_DIR, SHAPES
from sfp_train import SfpConfig, load_bundle, save_bundle
from sfp_train.golden import random_policy

SPEC_KEYS = ["format", "version", "action_dim", "obs_dim", "n_obs_steps", "window", "down_dims",
             "kernel_size", "n_groups", "diffusion_step_embed_dim", "time_embed_scale"]


@pytest.mark.parametrize("cfg", SHAPES[1:4], ids=lambda c: str(list(c.down_dims)))
def test_roundtrip(cfg: SfpConfig, tmp_path: Path) -> None:
    policy = random_policy(cfg, seed=11)
    save_bundle(policy, cfg.to_dict(), tmp_path)
    raw = json.loads((tmp_path / "config.json").read_text())
    assert list(raw) == SPEC_KEYS
    assert raw["format"] == "sfp-policy" and raw["version"] == 1
    assert isinstance(raw["time_embed_scale"], float) and raw["down_dims"] == list(cfg.down_dims)
    with safe_open(str(tmp_path / "model.safetensors"), framework="pt") as f:
        assert set(f.keys()) == set(policy.state_dict())
        assert all(f.get_tensor(k).dtype == torch.float32 for k in f.keys())

    loaded = load_bundle(tmp_path)
    assert loaded.config == cfg
    for k, v in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    x = torch.randn(2, cfg.window, cfg.action_dim)
    t = torch.rand(2, cfg.window)
    g = torch.randn(2, cfg.n_obs_steps * cfg.obs_dim)
    with torch.no_grad():
        assert torch.equal(loaded.eval().model(x, t, g), policy.model(x, t, g))


def test_save_rejects_mismatched_config(tmp_path: Path) -> None:
    cfg = SHAPES[3]
    policy = random_policy(cfg, seed=1)
    other = cfg.to_dict() | {"time_embed_scale": 2.0}
    with pytest.raises(ValueError):
        save_bundle(policy, other, tmp_path)


def test_load_rejects_tensor_mismatch(tmp_path: Path) -> None:
    from safetensors.torch import load_file, save_file

    cfg = SHAPES[3]
    save_bundle(random_policy(cfg, seed=1), cfg, tmp_path)
    tensors = load_file(str(tmp_path / "model.safetensors"))
    save_file({**tensors, "model.extra": torch.zeros(1)}, str(tmp_path / "model.safetensors"))
    with pytest.raises(ValueError, match="model.extra"):
        load_bundle(tmp_path)
    bad = dict(tensors)
    bad["model.final_conv.1.bias"] = torch.zeros(cfg.action_dim + 1)
    save_file(bad, str(tmp_path / "model.safetensors"))
    with pytest.raises(ValueError, match="model.final_conv.1.bias"):
        load_bundle(tmp_path)


@pytest.mark.parametrize("field", SPEC_KEYS)
def test_config_missing_field_is_named(field: str) -> None:
    d = SHAPES[0].to_dict()
    del d[field]
    with pytest.raises(ValueError, match=field):
        SfpConfig.from_dict(d)


@pytest.mark.parametrize("field,value", [
    ("action_dim", 2.0), ("window", "16"), ("n_groups", True), ("down_dims", [32, 64.5]),
    ("down_dims", 32), ("time_embed_scale", "100"), ("format", "other"), ("version", 2),
])
def test_config_ill_typed_field_is_named(field: str, value: object) -> None:
    d = SHAPES[0].to_dict() | {field: value}
    with pytest.raises(ValueError, match=field):
        SfpConfig.from_dict(d)


def test_config_unknown_key_is_named() -> None:
    d = SHAPES[0].to_dict() | {"samplr": "chunked"}
    with pytest.raises(ValueError, match="'samplr' is unknown"):
        SfpConfig.from_dict(d)
    with pytest.raises(ValueError, match="samplr"):
        SfpConfig.from_dict(d, strict=False)


def test_every_shipped_config_still_loads() -> None:
    """Every config.json under policies/ and tests/fixtures/ passes the strict reader."""
    root = FIXTURES_DIR.parents[1]
    paths = sorted([*root.glob("policies/**/config.json"), *root.glob("tests/fixtures/**/config.json")])
    assert len(paths) >= 15
    for path in paths:
        SfpConfig.from_dict(json.loads(path.read_text()))


def test_config_accepts_integer_time_scale() -> None:
    d = SHAPES[0].to_dict() | {"time_embed_scale": 100}
    assert SfpConfig.from_dict(d).time_embed_scale == 100.0


def test_save_accepts_plain_hyperparameters(tmp_path: Path) -> None:
    cfg = SHAPES[3]
    d = {k: v for k, v in cfg.to_dict().items() if k not in ("format", "version")}
    save_bundle(random_policy(cfg, seed=1), d, tmp_path)
    assert json.loads((tmp_path / "config.json").read_text()) == cfg.to_dict()
