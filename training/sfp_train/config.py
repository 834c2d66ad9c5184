"""`config.json` of a checkpoint bundle (SPEC §5), parsed strictly so errors name the field."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from .model import NetShape

FORMAT = "sfp-policy"
VERSION = 1
_INT_FIELDS = ("action_dim", "obs_dim", "n_obs_steps", "window", "kernel_size", "n_groups",
               "diffusion_step_embed_dim")


@dataclass(frozen=True)
class SfpConfig:
    action_dim: int
    obs_dim: int
    n_obs_steps: int
    window: int
    down_dims: tuple[int, ...]
    kernel_size: int
    n_groups: int
    diffusion_step_embed_dim: int
    time_embed_scale: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "down_dims", tuple(self.down_dims))
        object.__setattr__(self, "time_embed_scale", float(self.time_embed_scale))

    @property
    def net_shape(self) -> NetShape:
        return NetShape(self.action_dim, self.obs_dim, self.n_obs_steps, self.window,
                        self.down_dims, self.kernel_size, self.n_groups, self.diffusion_step_embed_dim)

    def to_dict(self) -> dict[str, Any]:
        """The exact `config.json` object, keys in SPEC order."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "action_dim": self.action_dim,
            "obs_dim": self.obs_dim,
            "n_obs_steps": self.n_obs_steps,
            "window": self.window,
            "down_dims": list(self.down_dims),
            "kernel_size": self.kernel_size,
            "n_groups": self.n_groups,
            "diffusion_step_embed_dim": self.diffusion_step_embed_dim,
            "time_embed_scale": self.time_embed_scale,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], strict: bool = True) -> "SfpConfig":
        """Parse a `config.json` object; a missing or ill-typed field raises ValueError naming it.

        With `strict=False`, `format` and `version` may be omitted (so a plain
        hyper-parameter dict works), but must still be right when present.
        """
        if strict:
            for name in ("format", "version"):
                if name not in d:
                    raise ValueError(f"config field {name!r} is missing")
        if "format" in d and d["format"] != FORMAT:
            raise ValueError(f"config field 'format' must be {FORMAT!r}, got {d['format']!r}")
        if "version" in d and (_not_int(d["version"]) or d["version"] != VERSION):
            raise ValueError(f"config field 'version' must be {VERSION}, got {d['version']!r}")
        ints: dict[str, int] = {}
        for name in _INT_FIELDS:
            if name not in d:
                raise ValueError(f"config field {name!r} is missing")
            if _not_int(d[name]):
                raise ValueError(f"config field {name!r} must be an integer, got {d[name]!r}")
            ints[name] = d[name]
        if "down_dims" not in d:
            raise ValueError("config field 'down_dims' is missing")
        dd = d["down_dims"]
        if not isinstance(dd, (list, tuple)) or any(_not_int(x) for x in dd):
            raise ValueError(f"config field 'down_dims' must be a list of integers, got {dd!r}")
        if "time_embed_scale" not in d:
            raise ValueError("config field 'time_embed_scale' is missing")
        tes = d["time_embed_scale"]
        if isinstance(tes, bool) or not isinstance(tes, (int, float)) or not math.isfinite(tes):
            raise ValueError(f"config field 'time_embed_scale' must be a finite number, got {tes!r}")
        return cls(down_dims=tuple(dd), time_embed_scale=float(tes), **ints)


def _not_int(x: Any) -> bool:
    return isinstance(x, bool) or not isinstance(x, int)
