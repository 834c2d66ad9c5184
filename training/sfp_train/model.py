"""The SFP velocity network `v_theta(sample, timestep, global_cond)` (docs/spec.md §4).

A diffusion_policy `ConditionalUnet1D` with FiLM scale+bias and a *vector* time
encoder (one time per window position). Module nesting is chosen so that the
state_dict names are exactly the diffusion_policy names of docs/spec.md §5, which is what
`sfp-export` reads.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import FINAL_CONV_GROUPS, SfpConfig


class SinusoidalPosEmb(nn.Module):
    """`SinEmb(n)(x) = [sin(x f_j)..., cos(x f_j)...]`, `f_j = exp(-j ln(10000)/(n/2 - 1))`."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        step = math.log(10000.0) / (half - 1)
        freqs = torch.exp(torch.arange(half, device=x.device, dtype=x.dtype) * -step)
        arg = x.unsqueeze(-1) * freqs
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class VectorTimeEmbedding(nn.Module):
    """Embeds a per-position time vector `[B, W]` into one flat `[B, W*dsed]` feature."""

    def __init__(self, dim: int, time_embed_scale: float) -> None:
        super().__init__()
        self.time_embed_scale = float(time_embed_scale)
        self.emb = SinusoidalPosEmb(dim)

    def forward(self, timestep: torch.Tensor) -> torch.Tensor:
        e = self.emb(timestep * self.time_embed_scale)  # [B, W, dsed]
        return e.flatten(start_dim=1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish; `block.0` / `block.1` are the checkpoint names."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_ch, eps=1e-5),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM (`h = s * h + b`) from the global feature in between."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.out_channels = out_ch
        self.blocks = nn.ModuleList([
            Conv1dBlock(in_ch, out_ch, kernel_size, n_groups),
            Conv1dBlock(out_ch, out_ch, kernel_size, n_groups),
        ])
        # Index 1 is the Linear so that its name is `cond_encoder.1.*` as in diffusion_policy.
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.residual_conv: nn.Module = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.blocks[0](x)
        film = self.cond_encoder(cond).view(cond.shape[0], 2, self.out_channels, 1)
        h = film[:, 0] * h + film[:, 1]
        h = self.blocks[1](h)
        return h + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, ch: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(ch, ch, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, ch: int) -> None:
        super().__init__()
        self.conv = nn.ConvTranspose1d(ch, ch, 4, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class ConditionalUnet1D(nn.Module):
    """The docs/spec.md §4 network. `sample [B,W,D]`, `timestep [B,W]`, `global_cond [B,H*O]` -> `[B,W,D]`."""

    def __init__(self, shape: SfpConfig) -> None:
        super().__init__()
        self.shape = shape
        dsed = shape.diffusion_step_embed_dim
        k, g, cond_dim = shape.kernel_size, shape.n_groups, shape.cond_dim
        dims = [shape.action_dim, *shape.down_dims]
        n = len(shape.down_dims)

        # Index 0 has no parameters; 1 and 3 give `diffusion_step_encoder.{1,3}.*`.
        self.diffusion_step_encoder = nn.Sequential(
            VectorTimeEmbedding(dsed, shape.time_embed_scale),
            nn.Linear(shape.window * dsed, 4 * dsed),
            nn.Mish(),
            nn.Linear(4 * dsed, dsed),
        )

        def res(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond_dim, k, g)

        self.down_modules = nn.ModuleList([
            nn.ModuleList([
                res(dims[l], dims[l + 1]),
                res(dims[l + 1], dims[l + 1]),
                Downsample1d(dims[l + 1]) if l < n - 1 else nn.Identity(),
            ])
            for l in range(n)
        ])
        self.mid_modules = nn.ModuleList([res(dims[n], dims[n]), res(dims[n], dims[n])])
        # diffusion_policy's `is_last` test never fires here, so every up level upsamples.
        self.up_modules = nn.ModuleList([
            nn.ModuleList([
                res(2 * dims[n - u], dims[n - u - 1]),
                res(dims[n - u - 1], dims[n - u - 1]),
                Upsample1d(dims[n - u - 1]),
            ])
            for u in range(n - 1)
        ])
        self.final_conv = nn.Sequential(
            Conv1dBlock(dims[1], dims[1], k, FINAL_CONV_GROUPS),
            nn.Conv1d(dims[1], shape.action_dim, 1),
        )

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        s = self.shape
        b = sample.shape[0]
        if sample.shape != (b, s.window, s.action_dim):
            raise ValueError(f"sample must be [B, {s.window}, {s.action_dim}], got {list(sample.shape)}")
        if timestep.shape != (b, s.window):
            raise ValueError(f"timestep must be [{b}, {s.window}], got {list(timestep.shape)}")
        if global_cond.shape != (b, s.n_obs_steps * s.obs_dim):
            raise ValueError(
                f"global_cond must be [{b}, {s.n_obs_steps * s.obs_dim}], got {list(global_cond.shape)}"
            )
        x = sample.transpose(1, 2)  # [B, D, W]: convolve over the window axis
        g = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)

        skips: list[torch.Tensor] = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, g), g)
            skips.append(x)
            x = down(x)
        for mid in self.mid_modules:
            x = mid(x, g)
        for res1, res2, up in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(res2(res1(x, g), g))
        return self.final_conv(x).transpose(1, 2)
