"""`config.json` of a checkpoint bundle (docs/spec.md §5), parsed strictly so errors name the field.

`SfpConfig` is the one description of a policy's shape on the Python side: the network
(`ConditionalUnet1D`), the policy and the bundle writer all take it, and it checks docs/spec.md §4
"Valid shapes" when it is made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from .encoder import EncoderConfig

FINAL_CONV_GROUPS = 8
"""diffusion_policy builds the final Conv1dBlock with its default 8 groups, whatever n_groups says."""

FORMAT = "sfp-policy"
VERSION = 1
#: The optional sampler fields training adds to `config.json` (`sfp_train.chunked`, `.dp`, `.sdp`).
SAMPLER_FIELDS = ("sampler", "execute", "euler_steps", "ddim_steps")
#: Fields only the exporter or a client reads (docs/reliability.md, docs/spec.md §5): accepted,
#: not used by the network. `input_features` names the observation's parts in order (LeRobot's
#: convention: `{key: {"type": ..., "shape": [...]}}`), so a client can build the vector.
EXPORT_FIELDS = ("obs_limit", "input_features")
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
    #: A camera policy's observation encoder (docs/encoder.md); `obs_dim` is then its
    #: `features + state_dim`.
    obs_encoder: EncoderConfig | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "down_dims", tuple(self.down_dims))
        object.__setattr__(self, "time_embed_scale", float(self.time_embed_scale))
        self.validate()

    @property
    def cond_dim(self) -> int:
        return self.diffusion_step_embed_dim + self.n_obs_steps * self.obs_dim

    def validate(self) -> None:
        """Raise ValueError for any shape docs/spec.md §4 "Valid shapes" rules out."""
        for name in _INT_FIELDS:
            value = getattr(self, name)
            if _not_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        dims = self.down_dims
        if len(dims) == 0:
            raise ValueError("down_dims must not be empty")
        if any(_not_int(d) or d < 1 for d in dims):
            raise ValueError(f"down_dims entries must be positive integers, got {list(dims)}")
        levels = len(dims)
        if self.window % (2 ** (levels - 1)) != 0:
            raise ValueError(
                f"window {self.window} must be divisible by 2^(len(down_dims)-1) = {2 ** (levels - 1)}"
            )
        if self.kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {self.kernel_size}")
        dsed = self.diffusion_step_embed_dim
        if dsed % 2 != 0 or dsed < 4:
            raise ValueError(f"diffusion_step_embed_dim must be even and >= 4, got {dsed}")
        for d in dims:
            if d % self.n_groups != 0:
                raise ValueError(f"n_groups {self.n_groups} must divide every down_dims entry, not {d}")
        if dims[0] % FINAL_CONV_GROUPS != 0:
            raise ValueError(
                f"down_dims[0] = {dims[0]} must be divisible by {FINAL_CONV_GROUPS} (final GroupNorm)"
            )
        if not math.isfinite(self.time_embed_scale):
            raise ValueError(f"time_embed_scale must be finite, got {self.time_embed_scale!r}")
        if self.obs_encoder is not None and self.obs_encoder.obs_dim != self.obs_dim:
            raise ValueError(f"obs_encoder features + state_dim = {self.obs_encoder.obs_dim} must equal "
                             f"obs_dim {self.obs_dim}")

    @property
    def state_dim(self) -> int:
        """What the normaliser maps: the whole observation, or a camera policy's state vector."""
        return self.obs_dim if self.obs_encoder is None else self.obs_encoder.state_dim

    def to_dict(self) -> dict[str, Any]:
        """The exact `config.json` object, keys in docs/spec.md §5 order."""
        out = {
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
        if self.obs_encoder is not None:
            out["obs_encoder"] = self.obs_encoder.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], strict: bool = True) -> "SfpConfig":
        """Parse a `config.json` object; a missing or ill-typed field raises ValueError naming it.

        With `strict=False`, `format` and `version` may be omitted (so a plain
        hyper-parameter dict works), but must still be right when present. A key that is
        neither a docs/spec.md §5 field nor a sampler field (a typo such as `"samplr"`) raises,
        naming it, as `sfp-export` does.
        """
        known = ("format", "version", *_INT_FIELDS, "down_dims", "time_embed_scale", "obs_encoder",
                 *SAMPLER_FIELDS, *EXPORT_FIELDS)
        for name in d:
            if name not in known:
                raise ValueError(f"config field {name!r} is unknown (expected one of {', '.join(known)})")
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
        encoder = d.get("obs_encoder")
        if encoder is not None and not isinstance(encoder, Mapping):
            raise ValueError(f"config field 'obs_encoder' must be an object, got {encoder!r}")
        encoder = None if encoder is None else EncoderConfig.from_dict(encoder)
        return cls(down_dims=tuple(dd), time_embed_scale=float(tes), obs_encoder=encoder, **ints)


def _not_int(x: Any) -> bool:
    return isinstance(x, bool) or not isinstance(x, int)
