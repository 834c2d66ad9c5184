"""The observation encoder of a camera policy (docs/encoder.md): frame in, features out.

`obs_encoder` in `config.json` describes it; `ObsEncoder` is the network the runtime runs
(`sfp-core`'s encoder segment, op for op):

    u8 frame [C, H, W] -> centre crop (random crop in training) -> p * 2/255 - 1
    -> Conv2d(k, stride, padding k // 2) + ReLU, per `conv` entry
    -> Conv2d 1x1 to `keypoints` maps -> spatial softmax (expected (x, y) on a [-1, 1] grid)
    -> Linear(2 * keypoints, features)

The observation the denoiser sees is `[features; normalised state]` per step, the order of
diffusion_policy's `MultiImageObsEncoder` (image keys, then low-dim keys). The checkpoint names
are `obs_encoder.convs.{i}.*`, `obs_encoder.keypoints.*` and `obs_encoder.features.*`.

`ResNet18Encoder` is diffusion_policy's image Push-T encoder (ResNet-18 without pretrained
weights, every BatchNorm a `GroupNorm(C/16, C)`, spatial softmax with 32 keypoints, Linear
64 -> 64): a host-only comparison, far beyond any microcontroller (11.2 M parameters).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import nn

ENCODER_FIELDS = ("image_key", "image_shape", "crop", "conv", "keypoints", "features", "state_dim")
MAX_CONVS = 8
MAX_STRIDE = 4
MAX_KERNEL = 9


@dataclass(frozen=True)
class EncoderConfig:
    """`obs_encoder` of `config.json`; the rules are those `sfp-core`'s `EncoderConfig` checks."""

    image_key: str
    image_shape: tuple[int, int, int]
    crop: tuple[int, int]
    conv: tuple[tuple[int, int, int], ...]
    keypoints: int
    features: int
    state_dim: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "image_shape", tuple(self.image_shape))
        object.__setattr__(self, "crop", tuple(self.crop))
        object.__setattr__(self, "conv", tuple(tuple(c) for c in self.conv))
        self.validate()

    @property
    def obs_dim(self) -> int:
        return self.features + self.state_dim

    def size_after(self, i: int) -> tuple[int, int]:
        """(height, width) after the first `i` convolutions (odd kernel, padding k // 2)."""
        h, w = self.crop
        for _, _, s in self.conv[:i]:
            h, w = (h - 1) // s + 1, (w - 1) // s + 1
        return h, w

    def validate(self) -> None:
        c, h, w = self.image_shape
        if not isinstance(self.image_key, str) or not self.image_key:
            raise ValueError("obs_encoder.image_key must be a non-empty string")
        if not 1 <= c <= 4 or not 1 <= h <= 512 or not 1 <= w <= 512:
            raise ValueError(f"obs_encoder.image_shape {list(self.image_shape)} must be [1..4, 1..512, 1..512]")
        ch, cw = self.crop
        if not (1 <= ch <= h and 1 <= cw <= w):
            raise ValueError(f"obs_encoder.crop {list(self.crop)} must fit the frame {h}x{w}")
        if len(self.conv) > MAX_CONVS:
            raise ValueError(f"obs_encoder.conv has {len(self.conv)} entries; at most {MAX_CONVS}")
        for out, k, s in self.conv:
            if out < 1 or k % 2 != 1 or k > MAX_KERNEL or not 1 <= s <= MAX_STRIDE:
                raise ValueError(f"obs_encoder.conv entry {[out, k, s]}: channels >= 1, odd kernel <= "
                                 f"{MAX_KERNEL}, stride 1..{MAX_STRIDE}")
        if self.keypoints < 1 or self.features < 1 or self.state_dim < 0:
            raise ValueError("obs_encoder.keypoints and .features must be >= 1, .state_dim >= 0")

    def to_dict(self) -> dict[str, Any]:
        return {
            "image_key": self.image_key,
            "image_shape": list(self.image_shape),
            "crop": list(self.crop),
            "conv": [list(c) for c in self.conv],
            "keypoints": self.keypoints,
            "features": self.features,
            "state_dim": self.state_dim,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "EncoderConfig":
        for name in d:
            if name not in ENCODER_FIELDS:
                raise ValueError(f"config field 'obs_encoder.{name}' is unknown "
                                 f"(expected one of {', '.join(ENCODER_FIELDS)})")
        for name in ENCODER_FIELDS:
            if name not in d:
                raise ValueError(f"config field 'obs_encoder.{name}' is missing")
        return cls(d["image_key"], tuple(d["image_shape"]), tuple(d["crop"]),
                   tuple(tuple(c) for c in d["conv"]), int(d["keypoints"]), int(d["features"]),
                   int(d["state_dim"]))


def crop_start(n: int, crop: int) -> int:
    """torchvision's CenterCrop corner: `int(round((n - crop) / 2))` (Python rounds half to even)."""
    return int(round((n - crop) / 2.0))


def centre_crop(frames: torch.Tensor, crop: tuple[int, int]) -> torch.Tensor:
    """`[..., H, W]` -> `[..., ch, cw]`, diffusion_policy's evaluation crop."""
    h, w = frames.shape[-2:]
    top, left = crop_start(h, crop[0]), crop_start(w, crop[1])
    return frames[..., top:top + crop[0], left:left + crop[1]]


def random_crop(frames: torch.Tensor, crop: tuple[int, int], generator: torch.Generator | None = None) -> torch.Tensor:
    """A random `crop` of each `[C, H, W]` frame of `[N, C, H, W]` (diffusion_policy's training crop)."""
    n, _, h, w = frames.shape
    tops = torch.randint(0, h - crop[0] + 1, (n,), generator=generator)
    lefts = torch.randint(0, w - crop[1] + 1, (n,), generator=generator)
    return torch.stack([f[:, t:t + crop[0], l:l + crop[1]] for f, t, l in zip(frames, tops.tolist(), lefts.tolist())])


def pixels(frames: torch.Tensor) -> torch.Tensor:
    """u8 (or float 0..255) pixels -> `[-1, 1]`: `p * 2/255 - 1`, as `sfp-core` computes it in f32."""
    return frames.to(torch.float32) * (2.0 / 255.0) - 1.0


def spatial_softmax(maps: torch.Tensor) -> torch.Tensor:
    """robomimic's SpatialSoftmax (temperature 1): `[N, K, h, w]` -> `[N, 2K]` as (x0, y0, x1, y1, ...)."""
    n, k, h, w = maps.shape
    pos_x, pos_y = torch.meshgrid(torch.linspace(-1.0, 1.0, w), torch.linspace(-1.0, 1.0, h), indexing="xy")
    attention = F.softmax(maps.reshape(n * k, h * w), dim=-1)
    ex = (attention * pos_x.reshape(1, -1).to(maps)).sum(-1, keepdim=True)
    ey = (attention * pos_y.reshape(1, -1).to(maps)).sum(-1, keepdim=True)
    return torch.cat([ex, ey], dim=-1).reshape(n, 2 * k)


class ObsEncoder(nn.Module):
    """The small encoder the runtime runs (module docstring)."""

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        channels = config.image_shape[0]
        convs = []
        for out, k, s in config.conv:
            convs.append(nn.Conv2d(channels, out, k, stride=s, padding=k // 2))
            channels = out
        self.convs = nn.ModuleList(convs)
        self.keypoints = nn.Conv2d(channels, config.keypoints, 1)
        self.features = nn.Linear(2 * config.keypoints, config.features)

    def forward(self, frames: torch.Tensor, train_crop: bool = False,
                generator: torch.Generator | None = None) -> torch.Tensor:
        """u8 frames `[N, C, H, W]` -> features `[N, features]` (random crops when `train_crop`)."""
        crop = self.config.crop
        x = random_crop(frames, crop, generator) if train_crop else centre_crop(frames, crop)
        x = pixels(x)
        for conv in self.convs:
            x = F.relu(conv(x))
        return self.features(spatial_softmax(self.keypoints(x)))

    def macs(self) -> int:
        """Multiply-accumulates of one frame (zero-padding taps counted)."""
        c = self.config
        total, channels = 0, c.image_shape[0]
        for i, (out, k, _) in enumerate(c.conv):
            h, w = c.size_after(i + 1)
            total += out * channels * k * k * h * w
            channels = out
        h, w = c.size_after(len(c.conv))
        return total + c.keypoints * channels * h * w + 2 * c.keypoints * c.features


class _BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.GroupNorm(cout // 16, cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.GroupNorm(cout // 16, cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.GroupNorm(cout // 16, cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(out)) + identity)


class ResNet18Encoder(nn.Module):
    """diffusion_policy's image encoder (module docstring), for host-only comparison rows.

    Its config's `conv` is ignored; `keypoints` and `features` are used (32 and 64 in the source).
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        self.stem = nn.Sequential(nn.Conv2d(config.image_shape[0], 64, 7, 2, 3, bias=False), nn.GroupNorm(4, 64),
                                  nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        layers, cin = [], 64
        for cout, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
            layers += [_BasicBlock(cin, cout, stride), _BasicBlock(cout, cout, 1)]
            cin = cout
        self.layers = nn.Sequential(*layers)
        self.keypoints = nn.Conv2d(512, config.keypoints, 1)
        self.features = nn.Linear(2 * config.keypoints, config.features)

    def forward(self, frames: torch.Tensor, train_crop: bool = False,
                generator: torch.Generator | None = None) -> torch.Tensor:
        crop = self.config.crop
        x = random_crop(frames, crop, generator) if train_crop else centre_crop(frames, crop)
        x = self.layers(self.stem(pixels(x)))
        return self.features(spatial_softmax(self.keypoints(x)))
