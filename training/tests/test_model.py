"""Network structure against docs/spec.md §4/§5: names, shapes, the time encoder, shape validation."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from conftest import SHAPES
from sfp_train import SfpConfig, SfpPolicy


def spec_tensors(c: SfpConfig) -> dict[str, tuple[int, ...]]:
    """Every `model.*` tensor docs/spec.md §5 names, with its shape, derived from the docs/spec.md text alone."""
    k, dsed, cond = c.kernel_size, c.diffusion_step_embed_dim, c.diffusion_step_embed_dim + c.n_obs_steps * c.obs_dim
    out: dict[str, tuple[int, ...]] = {
        "model.diffusion_step_encoder.1.weight": (4 * dsed, c.window * dsed),
        "model.diffusion_step_encoder.1.bias": (4 * dsed,),
        "model.diffusion_step_encoder.3.weight": (dsed, 4 * dsed),
        "model.diffusion_step_encoder.3.bias": (dsed,),
    }

    def conv_block(p: str, i: int, o: int, kk: int) -> None:
        out[f"{p}.block.0.weight"] = (o, i, kk)
        out[f"{p}.block.0.bias"] = (o,)
        out[f"{p}.block.1.weight"] = (o,)
        out[f"{p}.block.1.bias"] = (o,)

    def res_block(p: str, i: int, o: int) -> None:
        conv_block(f"{p}.blocks.0", i, o, k)
        conv_block(f"{p}.blocks.1", o, o, k)
        out[f"{p}.cond_encoder.1.weight"] = (2 * o, cond)
        out[f"{p}.cond_encoder.1.bias"] = (2 * o,)
        if i != o:
            out[f"{p}.residual_conv.weight"] = (o, i, 1)
            out[f"{p}.residual_conv.bias"] = (o,)

    dims = [c.action_dim, *c.down_dims]
    n = len(c.down_dims)
    for l in range(n):
        res_block(f"model.down_modules.{l}.0", dims[l], dims[l + 1])
        res_block(f"model.down_modules.{l}.1", dims[l + 1], dims[l + 1])
        if l != n - 1:
            out[f"model.down_modules.{l}.2.conv.weight"] = (dims[l + 1], dims[l + 1], 3)
            out[f"model.down_modules.{l}.2.conv.bias"] = (dims[l + 1],)
    for m in range(2):
        res_block(f"model.mid_modules.{m}", dims[n], dims[n])
    for u in range(n - 1):
        res_block(f"model.up_modules.{u}.0", 2 * dims[n - u], dims[n - u - 1])
        res_block(f"model.up_modules.{u}.1", dims[n - u - 1], dims[n - u - 1])
        out[f"model.up_modules.{u}.2.conv.weight"] = (dims[n - u - 1], dims[n - u - 1], 4)
        out[f"model.up_modules.{u}.2.conv.bias"] = (dims[n - u - 1],)
    conv_block("model.final_conv.0", dims[1], dims[1], k)
    out["model.final_conv.1.weight"] = (c.action_dim, dims[1], 1)
    out["model.final_conv.1.bias"] = (c.action_dim,)
    return out


def normalizer_tensors(c: SfpConfig) -> dict[str, tuple[int, ...]]:
    out = {}
    for key, dim in (("obs", c.obs_dim), ("action", c.action_dim)):
        for name in ("scale", "offset", "input_stats.min", "input_stats.max", "input_stats.mean", "input_stats.std"):
            out[f"normalizer.params_dict.{key}.{name}"] = (dim,)
    return out


@pytest.mark.parametrize("cfg", SHAPES, ids=lambda c: str(list(c.down_dims)))
def test_state_dict_matches_spec(cfg: SfpConfig) -> None:
    got = {k: tuple(v.shape) for k, v in SfpPolicy(cfg).state_dict().items()}
    assert got == {**spec_tensors(cfg), **normalizer_tensors(cfg)}


@pytest.mark.parametrize("cfg", SHAPES, ids=lambda c: str(list(c.down_dims)))
def test_structure_quirks(cfg: SfpConfig) -> None:
    model = SfpPolicy(cfg).model
    n = len(cfg.down_dims)
    sd = model.state_dict()
    assert f"down_modules.{n - 1}.2.conv.weight" not in sd  # no Downsample at the last level
    for u in range(n - 1):  # Upsample at every up level, including the last one
        assert isinstance(model.up_modules[u][2].conv, torch.nn.ConvTranspose1d)
    final_norm = model.final_conv[0].block[1]
    assert isinstance(final_norm, torch.nn.GroupNorm) and final_norm.num_groups == 8
    first_norm = model.down_modules[0][0].blocks[0].block[1]
    assert first_norm.num_groups == cfg.n_groups and first_norm.eps == 1e-5


@pytest.mark.parametrize("cfg", SHAPES, ids=lambda c: str(list(c.down_dims)))
def test_forward_shape(cfg: SfpConfig) -> None:
    model = SfpPolicy(cfg).model
    b = 3
    v = model(torch.randn(b, cfg.window, cfg.action_dim), torch.rand(b, cfg.window),
               torch.randn(b, cfg.n_obs_steps * cfg.obs_dim))
    assert v.shape == (b, cfg.window, cfg.action_dim) and torch.isfinite(v).all()


def test_forward_rejects_wrong_inputs() -> None:
    cfg = SHAPES[1]
    model = SfpPolicy(cfg).model
    good = (torch.randn(2, cfg.window, cfg.action_dim), torch.rand(2, cfg.window),
            torch.randn(2, cfg.n_obs_steps * cfg.obs_dim))
    for idx, bad in ((0, torch.randn(2, cfg.window + 1, cfg.action_dim)), (1, torch.rand(2)),
                     (2, torch.randn(2, cfg.obs_dim))):
        args = list(good)
        args[idx] = bad
        with pytest.raises(ValueError):
            model(*args)


def test_time_encoder_formula() -> None:
    """SinEmb per position of timestep * time_embed_scale, concatenated in position order."""
    cfg = SHAPES[1]
    enc = SfpPolicy(cfg).model.diffusion_step_encoder[0]
    t = torch.rand(2, cfg.window, dtype=torch.float64)
    got = enc(t)
    n, h = cfg.diffusion_step_embed_dim, cfg.diffusion_step_embed_dim // 2
    assert got.shape == (2, cfg.window * n)
    for b in range(2):
        for w in range(cfg.window):
            x = float(t[b, w]) * cfg.time_embed_scale
            f = [math.exp(-j * math.log(10000) / (h - 1)) for j in range(h)]
            ref = [math.sin(x * fj) for fj in f] + [math.cos(x * fj) for fj in f]
            assert got[b, w * n:(w + 1) * n].tolist() == pytest.approx(ref, abs=1e-12)


def test_film_order_scale_then_bias() -> None:
    """cond_encoder output rows [0, o) scale the conv output, rows [o, 2o) are added."""
    cfg = SHAPES[3]
    block = SfpPolicy(cfg).model.down_modules[0][1]
    o = block.out_channels
    x = torch.randn(1, o, cfg.window)
    g = torch.randn(1, cfg.diffusion_step_embed_dim + cfg.n_obs_steps * cfg.obs_dim)
    film = block.cond_encoder(g)[0]
    h = block.blocks[0](x) * film[:o, None] + film[o:, None]
    assert torch.allclose(block(x, g), block.blocks[1](h) + x, atol=1e-6)


BASE = SfpConfig(2, 3, 2, 8, (8, 16), 3, 4, 8, 10.0)


@pytest.mark.parametrize("change", [
    {"window": 6, "down_dims": (8, 16, 32)},  # 6 not divisible by 4
    {"kernel_size": 4},
    {"diffusion_step_embed_dim": 7},
    {"diffusion_step_embed_dim": 2},
    {"n_groups": 3, "down_dims": (24, 16)},  # 3 does not divide 16
    {"n_groups": 4, "down_dims": (12, 16)},  # 8 does not divide d0
    {"down_dims": ()},
    {"down_dims": (8, 0)},
    {"action_dim": 0},
    {"window": 0},
    {"time_embed_scale": float("nan")},
])
def test_invalid_shapes_raise(change: dict) -> None:
    with pytest.raises(ValueError):
        SfpPolicy(dataclasses.replace(BASE, **change))


def test_valid_edge_shapes() -> None:
    SfpPolicy(dataclasses.replace(BASE, window=12, down_dims=(8, 16, 24), n_groups=8))
    SfpPolicy(dataclasses.replace(BASE, window=3, down_dims=(8,), kernel_size=1, diffusion_step_embed_dim=4))
