"""Demonstration files: diffusion_policy's replay-buffer layout in one safetensors file.

Tensors:
- `obs` f32 `[N, O]` — one observation per control step, episodes concatenated;
- `action` f32 `[N, D]` — the action taken at that step;
- `episode_ends` i64 `[E]` — exclusive cumulative end index of each episode (the last is N),
  exactly diffusion_policy's `meta/episode_ends`;
- `frames` u8 `[N, H, W, C]` (a task seen through a camera only) — the frame seen with each
  `obs` row, as the camera delivers it (docs/encoder.md); `obs` is then the state vector.

Metadata (safetensors' string map): at least `task` and `control_hz`; anything else is kept
as provenance. The Rust demo generator writes the same layout, so both sides read one format.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

REQUIRED_METADATA = ("task", "control_hz")


@dataclass(frozen=True)
class Demos:
    """A validated replay buffer: raw (unnormalised) obs and actions, episode boundaries."""

    obs: torch.Tensor
    action: torch.Tensor
    episode_ends: torch.Tensor
    metadata: dict[str, str] = field(default_factory=dict)
    #: u8 `[N, H, W, C]`, one frame per step, for demonstrations seen through a camera.
    frames: torch.Tensor | None = None

    def __post_init__(self) -> None:
        validate(self.obs, self.action, self.episode_ends)
        if self.frames is not None:
            f = self.frames
            if f.dtype != torch.uint8 or f.ndim != 4 or f.shape[0] != self.obs.shape[0]:
                raise ValueError(f"demos 'frames' must be u8 [N = {self.obs.shape[0]}, H, W, C], got "
                                 f"{f.dtype} {list(f.shape)}")

    @property
    def image_shape(self) -> tuple[int, int, int] | None:
        """`[C, H, W]` of the frames (the encoder's `image_shape`), or None without frames."""
        if self.frames is None:
            return None
        _, h, w, c = self.frames.shape
        return (int(c), int(h), int(w))

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.action.shape[1])

    @property
    def n_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    def episode_starts(self) -> torch.Tensor:
        """Start index of each episode, `[E]`."""
        return torch.cat([torch.zeros(1, dtype=torch.int64), self.episode_ends[:-1]])

    def episode(self, e: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw `(obs [T, O], action [T, D])` of episode `e`."""
        start = int(self.episode_starts()[e])
        end = int(self.episode_ends[e])
        return self.obs[start:end], self.action[start:end]


#: Largest magnitude a demonstration value may have: far beyond any sensor reading or command in
#: SI units, millimetres or encoder counts, and far below where f32 ranges overflow.
MAX_DEMO_MAGNITUDE = 1e9


def validate(obs: torch.Tensor, action: torch.Tensor, episode_ends: torch.Tensor) -> None:
    """Raise ValueError naming the tensor for anything the dataset could silently misread."""
    if obs.ndim != 2 or obs.dtype != torch.float32:
        raise ValueError(f"demos 'obs' must be f32 [N, O], got {obs.dtype} {list(obs.shape)}")
    if action.ndim != 2 or action.dtype != torch.float32:
        raise ValueError(f"demos 'action' must be f32 [N, D], got {action.dtype} {list(action.shape)}")
    if obs.shape[0] != action.shape[0]:
        raise ValueError(f"demos 'obs' has {obs.shape[0]} rows but 'action' has {action.shape[0]}")
    if episode_ends.ndim != 1 or episode_ends.dtype != torch.int64 or episode_ends.numel() == 0:
        raise ValueError(
            f"demos 'episode_ends' must be non-empty i64 [E], got {episode_ends.dtype} {list(episode_ends.shape)}"
        )
    steps = torch.diff(episode_ends, prepend=torch.zeros(1, dtype=torch.int64))
    if bool((steps <= 0).any()):
        raise ValueError("demos 'episode_ends' must be strictly increasing and positive (no empty episode)")
    if int(episode_ends[-1]) != obs.shape[0]:
        raise ValueError(f"demos 'episode_ends' ends at {int(episode_ends[-1])}, not at N = {obs.shape[0]}")
    for name, x in (("obs", obs), ("action", action)):
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"demos '{name}' holds NaN or infinite values")
        # Finite but absurd (3.4e38, an uninitialised buffer or a unit gone wrong): the
        # normaliser built from it would put every real value outside the device's limit.
        big = x.abs() > MAX_DEMO_MAGNITUDE
        if bool(big.any()):
            row, col = (int(i) for i in big.nonzero()[0])
            raise ValueError(f"demos '{name}' row {row} column {col} is {float(x[row, col]):.4g}, beyond "
                             f"±{MAX_DEMO_MAGNITUDE:.0e}: not a physical reading (uninitialised data or a wrong unit?)")


def load_demos(path: str | Path, obs_key: str | None = None, action_key: str | None = None,
               image_key: str | None = None, image_size: tuple[int, int] | None = None) -> Demos:
    """Read demonstrations: this project's safetensors file, a LeRobot dataset directory or a
    diffusion_policy Zarr replay buffer (`formats.detect` tells them apart). `obs_key` and
    `action_key` pick the columns of the latter two (`formats.DEFAULT_KEYS` without them),
    `image_key` their camera frames, resized to `image_size` `(H, W)` when given (a
    safetensors file's frames are its `frames` tensor). Missing tensors, columns or metadata
    fields raise ValueError naming them."""
    from . import formats

    kind = formats.detect(path)
    if kind == "lerobot":
        demos = formats.load_lerobot(path, obs_key, action_key, image_key, image_size)
    elif kind == "zarr":
        demos = formats.load_zarr(path, obs_key, action_key, image_key, image_size)
    else:
        if obs_key not in (None, "obs") or action_key not in (None, "action") or image_key not in (None, "frames"):
            raise ValueError(f"demo file {path} is safetensors: its tensors are 'obs', 'action' and 'frames', "
                             "--obs-key / --action-key / --image-key apply to LeRobot and Zarr datasets")
        if image_size is not None:
            raise ValueError(f"demo file {path} is safetensors: its frames are used as stored (no --image-size)")
        return _load_safetensors(path)
    check_metadata(demos, path)
    return demos


def _load_safetensors(path: str | Path) -> Demos:
    """This project's own demo file (the module docstring's layout)."""
    with safe_open(str(path), framework="pt") as f:
        names = set(f.keys())
        for name in ("obs", "action", "episode_ends"):
            if name not in names:
                raise ValueError(f"demo file {path} has no '{name}' tensor")
        metadata = dict(f.metadata() or {})
        tensors = {name: f.get_tensor(name) for name in ("obs", "action", "episode_ends")}
        frames = f.get_tensor("frames") if "frames" in names else None
    for key in REQUIRED_METADATA:
        if key not in metadata:
            raise ValueError(f"demo file {path} has no '{key}' metadata field")
    demos = Demos(tensors["obs"], tensors["action"], tensors["episode_ends"], metadata, frames)
    check_metadata(demos, path)
    return demos


def check_metadata(demos: Demos, path: str | Path) -> None:
    """The widths and episode count the metadata states (when it states them, as the Rust demo
    writer does) must be the tensors' own: a file that disagrees with itself is refused rather
    than trained into a bundle of the wrong shape."""
    stated = {"obs_dim": demos.obs_dim, "action_dim": demos.action_dim, "episodes": demos.n_episodes}
    for key, actual in stated.items():
        if key not in demos.metadata:
            continue
        value = demos.metadata[key]
        if not value.isdigit() or int(value) != actual:
            raise ValueError(f"demo file {path}: metadata '{key}' is {value!r} but the tensors have {actual}")


def save_demos(demos: Demos, path: str | Path) -> Path:
    """Write `demos` in the layout `load_demos` reads (used for tests and synthetic data)."""
    for key in REQUIRED_METADATA:
        if key not in demos.metadata:
            raise ValueError(f"demos metadata needs a '{key}' field")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tensors = {
        "obs": demos.obs.contiguous(),
        "action": demos.action.contiguous(),
        "episode_ends": demos.episode_ends.contiguous(),
    }
    if demos.frames is not None:
        tensors["frames"] = demos.frames.contiguous()
    save_file(
        tensors,
        str(out),
        metadata={k: str(v) for k, v in demos.metadata.items()},
    )
    return out
