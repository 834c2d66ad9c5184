"""Checkpoint bundle (docs/spec.md §5): the directory desktop training hands to `sfp-export`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import torch
from safetensors.torch import load_file, save_file

from .config import SfpConfig
from .policy import SfpPolicy

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


def state_tensors(policy: SfpPolicy) -> dict[str, torch.Tensor]:
    """The policy state_dict as detached, contiguous f32 CPU tensors (what safetensors stores)."""
    return {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in policy.state_dict().items()}


def save_bundle(policy: SfpPolicy, config: Mapping[str, Any] | SfpConfig, directory: str | Path) -> Path:
    """Write `config.json` and `model.safetensors` into `directory` (created if needed).

    `config` (a config.json-style dict, `format`/`version` optional, or an SfpConfig) must
    describe `policy`; it is re-parsed so the written JSON is exactly docs/spec.md §5.
    """
    cfg = config if isinstance(config, SfpConfig) else SfpConfig.from_dict(config, strict=False)
    if cfg != policy.config:
        raise ValueError(f"config {cfg} does not describe the policy ({policy.config})")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    (out / CONFIG_FILE).write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    save_file(state_tensors(policy), str(out / WEIGHTS_FILE))
    return out


def load_bundle(directory: str | Path) -> SfpPolicy:
    """Rebuild the policy from a bundle; missing, unexpected or mis-shaped tensors raise."""
    src = Path(directory)
    cfg = SfpConfig.from_dict(json.loads((src / CONFIG_FILE).read_text()))
    policy = SfpPolicy(cfg)
    tensors = load_file(str(src / WEIGHTS_FILE))
    expected = policy.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise ValueError(f"bundle tensors mismatch: missing {missing}, unexpected {unexpected}")
    for name, ref in expected.items():
        if tensors[name].shape != ref.shape:
            raise ValueError(f"tensor {name} has shape {list(tensors[name].shape)}, expected {list(ref.shape)}")
    policy.load_state_dict(tensors, strict=True)
    return policy
