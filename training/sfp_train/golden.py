"""Golden I/O files (docs/spec.md §6): for your own bundle, and the repository's fixtures.

    python -m sfp_train.golden --bundle DIR -o io.safetensors [--steps T] [--batch B] [--seed S]

writes a golden file for any bundle (its own sampler: shifted, chunked, ddim or streaming):
`roll.obs` (a smooth random walk inside the normaliser's observation range, or the first
episode of `--demos`), the noise stream `roll.noise`, the reference `roll.action`, and `B`
network items `net.*` recorded along that rollout (so every time vector is one a quantised
blob tabulates) with their reference `net.velocity`. Check an export against it with
`sfp-export eval BLOB --io io.safetensors` (prints the error, exits 1 beyond the tolerance).

    python -m sfp_train.golden [--out DIR]

regenerates the repository's fixtures (`tests/fixtures`): random-init bundles the Rust runtime
must reproduce. Everything is seeded, so a rerun with the same torch gives the same files (up
to last-bit float differences across CPUs).
"""

from __future__ import annotations

import argparse
import copy
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import save_file
from torch import nn

from .bundle import save_bundle
from .config import SfpConfig
from .encoder import EncoderConfig
from .policy import SfpPolicy
from .schedule import tau

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "tests" / "fixtures"
IO_FILE = "io.safetensors"
CALIB_FILE = "calib.safetensors"
CHUNKED_FILE = "chunked_io.safetensors"
# The chunked sampler's golden run of the `small_w8_k5` policy (execute 5 of W = 8, 4 Euler
# steps: replans fall mid-window and the last plan is cut short).
CHUNKED_FIXTURE, CHUNKED_EXECUTE, CHUNKED_EULER_STEPS, CHUNKED_STEPS = "small_w8_k5", 5, 4, 17
# Diffusion Policy's golden run (`sfp_train.dp`): its own fixture under dp/ (a DP network embeds
# the raw diffusion step, time_embed_scale 1), execute 5 of W = 8, 4 DDIM steps per plan.
DP_FIXTURE, DP_SEED = "dp/ddim_w8", 1005
DP_CONFIG = SfpConfig(2, 5, 2, 8, (16, 32), 3, 4, 8, 1.0)
DP_EXECUTE, DP_DDIM_STEPS, DP_STEPS = 5, 4, 17
# Streaming Diffusion Policy's golden run (`sfp_train.sdp`): execute 2 of W = 8, so h = 4 chunks
# at steps 24/49/74/99 and 25 evaluations per call; T = 7 is four calls, the last cut short. A
# call's noise (26 windows, 416 values) fits the device's injected-noise queue.
SDP_FIXTURE, SDP_SEED = "sdp/streaming_w8", 1006
SDP_EXECUTE, SDP_STEPS = 2, 7
NET_BATCH = 8
CALIB_BATCH = 32
EXTRA_STEPS = 8  # T = W + 8, so the ring buffer wraps at least once


@dataclass(frozen=True)
class Fixture:
    name: str
    seed: int
    config: SfpConfig
    purpose: str


FIXTURES: tuple[Fixture, ...] = (
    Fixture("default", 1001, SfpConfig(2, 20, 2, 16, (32, 64, 128), 3, 8, 32, 100.0),
            "the docs/spec.md §5 example shape: three levels, kernel 3, n_groups 8"),
    Fixture("small_w8_k5", 1002, SfpConfig(3, 5, 3, 8, (16, 32), 5, 4, 16, 50.0),
            "two levels, kernel 5, n_groups 4 (final GroupNorm still 8), H = 3"),
    Fixture("deep_h1", 1003, SfpConfig(4, 7, 1, 16, (16, 24, 32, 40), 3, 4, 8, 10.0),
            "four levels down to length 2, non-power-of-two channels, H = 1"),
    Fixture("single_level_w5_k7", 1004, SfpConfig(1, 3, 2, 5, (8,), 7, 2, 4, 1.0),
            "one level: no Downsample, no up level; odd window 5, kernel 7 > W, dsed 4"),
)


@torch.no_grad()
def perturb(policy: SfpPolicy, gen: torch.Generator) -> None:
    """Move every parameter off its trivial default so any affine bug on the Rust side shows."""
    encoder = getattr(policy, "obs_encoder", None)
    networks = [policy.model] + ([] if encoder is None else [encoder])
    for module in (m for net in networks for m in net.modules()):
        if isinstance(module, nn.GroupNorm):
            module.weight.copy_(1.0 + 0.1 * torch.randn(module.weight.shape, generator=gen))
            module.bias.copy_(0.1 * torch.randn(module.bias.shape, generator=gen))
    for name, p in (item for net in networks for item in net.named_parameters()):
        if name.endswith("bias"):  # default biases are small; make them clearly non-zero
            p.add_(0.05 * torch.randn(p.shape, generator=gen))


@torch.no_grad()
def random_normalizer(policy: SfpPolicy, gen: torch.Generator) -> None:
    """Non-identity "limits" normaliser with a distinct range per dimension."""
    c = policy.config
    for key, dim in (("obs", c.state_dim), ("action", c.action_dim)):
        lo = 2.0 * torch.randn(dim, generator=gen)
        span = 0.5 + 3.5 * torch.rand(dim, generator=gen)
        mean = lo + span * (0.3 + 0.4 * torch.rand(dim, generator=gen))
        std = span * (0.1 + 0.2 * torch.rand(dim, generator=gen))
        policy.normalizer.set_limits(key, lo, lo + span, mean, std)


def random_policy(config: SfpConfig, seed: int) -> SfpPolicy:
    """A seeded random-init policy, perturbed and with a random normaliser, in eval mode."""
    torch.manual_seed(seed)
    policy = SfpPolicy(config)
    gen = torch.Generator().manual_seed(seed + 1)
    perturb(policy, gen)
    random_normalizer(policy, gen)
    return policy.eval()


def smooth_obs(policy: SfpPolicy, steps: int, gen: torch.Generator) -> torch.Tensor:
    """Raw observations `[T,O]`: a smooth random walk kept strictly inside the normaliser range."""
    stats = policy.normalizer.params_dict["obs"]["input_stats"]
    lo, hi = stats["min"], stats["max"]
    walk = torch.cumsum(0.4 * torch.randn(steps, lo.shape[0], generator=gen), dim=0)
    walk = walk + torch.randn(1, lo.shape[0], generator=gen)
    return lo + (hi - lo) * (0.5 + 0.45 * torch.tanh(walk))


def net_timesteps(window: int, batch: int, gen: torch.Generator) -> torch.Tensor:
    """Half the batch schedule vectors (incl. tau^0 and tau^{W-1}), half uniform random."""
    n_sched = batch // 2
    idx = sorted({0, 1, window // 2, window - 1})
    while len(idx) < n_sched:
        idx.append(idx[-1])
    rows = [tau(i, window) for i in idx[:n_sched]]
    rows.append(torch.rand(batch - n_sched, window, generator=gen))
    return torch.cat([r.view(-1, window) for r in rows])


@torch.no_grad()
def make_io(policy: SfpPolicy, seed: int) -> dict[str, torch.Tensor]:
    """All docs/spec.md §6 tensors for one policy, reference outputs computed in float32."""
    c = policy.config
    gen = torch.Generator().manual_seed(seed + 2)
    steps = c.window + EXTRA_STEPS
    io = {
        "net.sample": torch.randn(NET_BATCH, c.window, c.action_dim, generator=gen),
        "net.timestep": net_timesteps(c.window, NET_BATCH, gen),
        "net.global_cond": torch.randn(NET_BATCH, c.n_obs_steps * c.obs_dim, generator=gen),
        "roll.obs": smooth_obs(policy, steps, gen),
        "roll.noise": torch.randn(c.window + steps - 1, c.action_dim, generator=gen),
    }
    io["net.velocity"] = policy.model(io["net.sample"], io["net.timestep"], io["net.global_cond"])
    io["roll.action"] = policy.rollout(io["roll.obs"], io["roll.noise"])
    return {k: v.to(torch.float32).contiguous() for k, v in io.items()}


def make_calib(policy: SfpPolicy, seed: int) -> dict[str, torch.Tensor]:
    """Calibration inputs (docs/spec.md §6 `net.*`, no reference outputs) drawn like `io`'s `net.*`
    items but from another seed, with schedule time vectors only: what a quantised blob's
    network sees. The quantisation tests calibrate on these and measure on `io`."""
    c = policy.config
    gen = torch.Generator().manual_seed(seed + 3)
    index = torch.randint(0, c.window, (CALIB_BATCH,), generator=gen)
    calib = {
        "net.sample": torch.randn(CALIB_BATCH, c.window, c.action_dim, generator=gen),
        "net.timestep": torch.stack([tau(int(i), c.window) for i in index]),
        "net.global_cond": torch.randn(CALIB_BATCH, c.n_obs_steps * c.obs_dim, generator=gen),
    }
    return {k: v.to(torch.float32).contiguous() for k, v in calib.items()}


@torch.no_grad()
def f64_deviation(policy: SfpPolicy, io: dict[str, torch.Tensor]) -> tuple[float, float]:
    """Max |f32 - f64| of the velocity and the rollout: how much float error the goldens carry."""
    p64 = copy.deepcopy(policy).double()
    d = {k: v.double() for k, v in io.items()}
    v64 = p64.model(d["net.sample"], d["net.timestep"], d["net.global_cond"])
    a64 = p64.rollout(d["roll.obs"], d["roll.noise"])
    return (float((v64 - d["net.velocity"]).abs().max()), float((a64 - d["roll.action"]).abs().max()))


# Camera policies (docs/encoder.md): encoder + policy goldens, under encoder/ (the state-policy
# tests walk only the top-level fixtures). Two shapes: RGB 96x96 with diffusion_policy's 84x84
# centre crop and a sketch-like strided stack; a mono non-square frame with an odd crop (the
# corner rounds half to even), kernel 7 stride 3 and a 1-stride first layer.
ENCODER_FIXTURES: tuple[Fixture, ...] = (
    Fixture("encoder/rgb96_crop84", 1007,
            SfpConfig(2, 34, 2, 8, (16, 32), 3, 4, 16, 100.0,
                      EncoderConfig("image", (3, 96, 96), (84, 84), ((8, 5, 2), (16, 3, 2), (16, 3, 1), (32, 3, 2)),
                                    16, 32, 2)),
            "RGB 96x96, centre crop 84x84, four convolutions (5x5/2, 3x3/2, 3x3, 3x3/2), 16 keypoints"),
    Fixture("encoder/mono48x64_crop45x61", 1008,
            SfpConfig(3, 15, 3, 8, (16,), 5, 4, 8, 50.0,
                      EncoderConfig("camera", (1, 48, 64), (45, 61), ((6, 3, 1), (8, 7, 3)), 5, 12, 3)),
            "mono 48x64, crop 45x61 (corner 2, 2), 3x3/1 then 7x7/3, 5 keypoints, H = 3"),
)
ENCODER_IO_FILE = "io.safetensors"
ENCODER_BATCH = 4
ENCODER_CALIB_FRAMES = 24


def e_shape(fx: Fixture) -> tuple[int, int, int]:
    return fx.config.obs_encoder.image_shape


@torch.no_grad()
def make_encoder_io(policy: SfpPolicy, seed: int) -> dict[str, torch.Tensor]:
    """A camera policy's goldens: `enc.frames` (u8 `[B, H, W, C]`) and their `enc.features`, and
    a rollout over `roll.frames`/`roll.obs` (the states) with `roll.noise` -> `roll.action`."""
    c = policy.config
    e = c.obs_encoder
    gen = torch.Generator().manual_seed(seed + 2)
    steps = c.window + EXTRA_STEPS
    shape = e.image_shape
    frames = torch.randint(0, 256, (ENCODER_BATCH, *shape), generator=gen, dtype=torch.uint8)
    # The rollout's frames: a bright square drifting over a noisy background, so the features
    # move from step to step as a camera's would.
    roll = torch.randint(0, 96, (steps, *shape), generator=gen, dtype=torch.uint8)
    for k in range(steps):
        y, x = (3 * k) % (shape[1] - 8), (5 * k) % (shape[2] - 8)
        roll[k, :, y:y + 8, x:x + 8] = 255
    # Stored as the device takes them: `[H, W, C]` per frame, channels interleaved.
    hwc = lambda f: f.permute(0, 2, 3, 1).contiguous()  # noqa: E731
    io = {
        "enc.frames": hwc(frames),
        "enc.features": policy.obs_encoder(frames),
        "roll.frames": hwc(roll),
        "roll.obs": smooth_obs(policy, steps, gen),
        "roll.noise": torch.randn(c.window + steps - 1, c.action_dim, generator=gen),
    }
    io["roll.action"] = policy.rollout(io["roll.obs"], io["roll.noise"], roll)
    return {k: (v if v.dtype == torch.uint8 else v.to(torch.float32)).contiguous() for k, v in io.items()}


def generate_encoder(out: Path) -> list[str]:
    """Writes the camera-policy fixtures under `out/encoder/`; returns their README rows."""
    rows = []
    for fx in ENCODER_FIXTURES:
        policy = random_policy(fx.config, fx.seed)
        target = save_bundle(policy, fx.config, out / fx.name)
        io = make_encoder_io(policy, fx.seed)
        save_file(io, str(target / ENCODER_IO_FILE))
        # Calibration frames for int8 exports (`sfp-export convert --calib`): noise and a square
        # drifting the other way, from another seed.
        gen = torch.Generator().manual_seed(fx.seed + 3)
        calib = torch.randint(0, 160, (ENCODER_CALIB_FRAMES, *e_shape(fx)), generator=gen, dtype=torch.uint8)
        for k in range(ENCODER_CALIB_FRAMES):
            y, x = (7 * k) % (calib.shape[2] - 8), (11 * k) % (calib.shape[3] - 8)
            calib[k, :, y:y + 8, x:x + 8] = 255
        save_file({"calib.frames": calib.permute(0, 2, 3, 1).contiguous()}, str(target / CALIB_FILE))
        e = fx.config.obs_encoder
        n_params = sum(p.numel() for p in policy.obs_encoder.parameters())
        rows.append(f"| `{fx.name}` | {list(e.image_shape)} | {list(e.crop)} | {[list(c) for c in e.conv]} | "
                    f"{e.keypoints} | {e.features} | {e.state_dim} | {n_params} | {policy.obs_encoder.macs()} | "
                    f"{fx.purpose} |")
    (out / "encoder" / "README.md").write_text("\n".join([
        "# Camera-policy fixtures",
        "",
        "Written by `python -m sfp_train.golden` (or `--encoder-only`); do not edit by hand. Each",
        "directory is a seeded random-init camera policy (docs/encoder.md): a bundle whose",
        "`config.json` has an `obs_encoder`, and `io.safetensors` with `enc.frames` (u8",
        f"`[{ENCODER_BATCH}, H, W, C]`, uniform noise, channels interleaved as the device takes them) and",
        "their `enc.features`, and a rollout of",
        f"`T = W + {EXTRA_STEPS}` steps: `roll.frames` (a bright square drifting over noise), `roll.obs` (the",
        "raw states), `roll.noise` and `roll.action`, PyTorch float32 (`tests/tests/encoder.rs`).",
        f"`calib.safetensors`: `calib.frames`, {ENCODER_CALIB_FRAMES} frames (noise under a square drifting the other",
        "way, another seed) for `sfp-export convert --quantize int8 --calib`.",
        "",
        "| fixture | frame | crop | conv [out, k, stride] | keypoints | features | state | encoder params | encoder MACs | what it covers |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
    ]))
    return rows


def readme(rows: list[str]) -> str:
    return "\n".join([
        "# Golden fixtures",
        "",
        "Written by `training/sfp_train/golden.py`; do not edit by hand. Regenerate from the repo root",
        "(after `pip install -e 'training[test]'` into `.venv`) with",
        "",
        "```sh",
        ".venv/bin/python -m sfp_train.golden",
        "```",
        "",
        "which writes here by default (`--out DIR` writes elsewhere). Seeded: a rerun reproduces the",
        "files, up to last-bit float differences between CPUs or torch builds.",
        "",
        "Each directory is a checkpoint bundle (docs/spec.md §5: `config.json`, `model.safetensors`) of a",
        "seeded random-init policy, plus `io.safetensors` (docs/spec.md §6) with PyTorch float32 reference",
        "outputs. Every parameter is moved off its trivial default (GroupNorm weight `1 + 0.1·randn`,",
        "bias `0.1·randn`, all biases shifted) and the normaliser is non-identity per dimension, so a",
        "bug in any affine part shows. `net.*`: batch 8, the first 4 time vectors are schedule",
        "vectors `tau^i` (including `tau^0` and `tau^{W-1}`), the last 4 uniform random. `roll.*`:",
        f"`T = W + {EXTRA_STEPS}` control steps (the ring buffer wraps), raw observations a smooth",
        "random walk inside the normaliser's range. `calib.safetensors`: "
        f"{CALIB_BATCH} `net.*` items drawn like",
        "`io`'s from another seed, with schedule time vectors only, for calibrating quantised blobs.",
        f"`{CHUNKED_FIXTURE}/{CHUNKED_FILE}`: the chunked sampler (`sfp_train.chunked`, execute "
        f"{CHUNKED_EXECUTE}, {CHUNKED_EULER_STEPS} Euler",
        f"steps, T = {CHUNKED_STEPS}) on the same policy; its `roll.noise` has one `[W, D]` block per replan.",
        f"`{DP_FIXTURE}/`: a Diffusion Policy bundle (`sfp_train.dp`, sampler \"ddim\", execute {DP_EXECUTE},",
        f"{DP_DDIM_STEPS} DDIM steps, time_embed_scale 1): `ddim_io.safetensors` (T = {DP_STEPS}, the chunked noise",
        "layout), `ddim_schedule.safetensors` (diffusers' `alphas_cumprod`) and DDIM-path `calib.safetensors`.",
        f"`{SDP_FIXTURE}/`: a Streaming Diffusion Policy bundle (`sfp_train.sdp`, sampler \"streaming\", execute",
        f"{SDP_EXECUTE} of W = 8, time_embed_scale 1): `streaming_io.safetensors` (T = {SDP_STEPS}, the streaming noise",
        "layout of `sfp_train.sdp`) and streaming-path `calib.safetensors`.",
        "",
        "| fixture | D | O | H | W | down_dims | k | n_groups | dsed | time_embed_scale | params | f64 dev. velocity / action | what it covers |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
        "\"f64 dev.\" is the largest difference between the float32 reference and the same",
        "computation in float64: a floor for any tolerance a comparison uses.",
        "",
    ])


def generate_dp(out: Path) -> Path:
    """The DP fixture: a seeded random DP network folded into a docs/spec.md §5 bundle (sampler
    "ddim"), its DDIM golden rollout (`ddim_io.safetensors`, chunked noise layout), the
    schedule (`ddim_schedule.safetensors`: `alphas_cumprod [100]`) and DDIM-path calibration."""
    import json

    from .dp import DpPolicy, alphas_cumprod, ddim_path_inputs, ddim_rollout
    from .chunked import noise_rows

    torch.manual_seed(DP_SEED)
    dp = DpPolicy(DP_CONFIG)
    gen = torch.Generator().manual_seed(DP_SEED + 1)
    perturb(dp, gen)
    random_normalizer(dp, gen)
    policy = dp.folded().eval()
    target = save_bundle(policy, DP_CONFIG, out / DP_FIXTURE)
    config = json.loads((target / "config.json").read_text())
    config.update({"sampler": "ddim", "execute": DP_EXECUTE, "ddim_steps": DP_DDIM_STEPS})
    (target / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    obs = smooth_obs(policy, DP_STEPS, torch.Generator().manual_seed(DP_SEED + 2))
    noise = torch.randn(noise_rows(DP_STEPS, DP_CONFIG.window, DP_EXECUTE), DP_CONFIG.action_dim,
                        generator=torch.Generator().manual_seed(DP_SEED + 3))
    action = ddim_rollout(policy, obs, noise, DP_EXECUTE, DP_DDIM_STEPS)
    meta = {"sampler": "ddim", "execute": str(DP_EXECUTE), "ddim_steps": str(DP_DDIM_STEPS),
            "window": str(DP_CONFIG.window)}
    io = {"roll.obs": obs, "roll.noise": noise, "roll.action": action}
    save_file({k: v.to(torch.float32).contiguous() for k, v in io.items()}, str(target / "ddim_io.safetensors"),
              metadata=meta)
    save_file({"alphas_cumprod": alphas_cumprod()}, str(target / "ddim_schedule.safetensors"))
    calib_obs = [smooth_obs(policy, 2 * DP_CONFIG.window, torch.Generator().manual_seed(DP_SEED + 4 + i))
                 for i in range(4)]
    save_file(ddim_path_inputs(policy, calib_obs, DP_SEED + 8, DP_EXECUTE, DP_DDIM_STEPS), str(target / CALIB_FILE))
    print(f"{DP_FIXTURE}: DDIM rollout T = {DP_STEPS}, max|action| {float(action.abs().max()):.3f}")
    return target


def generate_sdp(out: Path) -> Path:
    """The SDP fixture: a seeded random network (the docs/spec.md §4 vector encoder, time_embed_scale 1)
    as a bundle with sampler "streaming", its golden rollout and streaming-path calibration."""
    import json

    from .sdp import noise_rows, streaming_path_inputs, streaming_rollout

    policy = random_policy(DP_CONFIG, SDP_SEED)
    target = save_bundle(policy, DP_CONFIG, out / SDP_FIXTURE)
    config = json.loads((target / "config.json").read_text())
    config.update({"sampler": "streaming", "execute": SDP_EXECUTE})
    (target / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    obs = smooth_obs(policy, SDP_STEPS, torch.Generator().manual_seed(SDP_SEED + 2))
    noise = torch.randn(noise_rows(SDP_STEPS, DP_CONFIG.window, SDP_EXECUTE), DP_CONFIG.action_dim,
                        generator=torch.Generator().manual_seed(SDP_SEED + 3))
    action = streaming_rollout(policy, obs, noise, SDP_EXECUTE)
    meta = {"sampler": "streaming", "execute": str(SDP_EXECUTE), "window": str(DP_CONFIG.window)}
    io = {"roll.obs": obs, "roll.noise": noise, "roll.action": action}
    save_file({k: v.to(torch.float32).contiguous() for k, v in io.items()},
              str(target / "streaming_io.safetensors"), metadata=meta)
    calib_obs = [smooth_obs(policy, 2 * DP_CONFIG.window, torch.Generator().manual_seed(SDP_SEED + 4 + i))
                 for i in range(4)]
    save_file(streaming_path_inputs(policy, calib_obs, SDP_SEED + 8, SDP_EXECUTE), str(target / CALIB_FILE))
    print(f"{SDP_FIXTURE}: streaming rollout T = {SDP_STEPS}, max|action| {float(action.abs().max()):.3f}")
    return target


def generate(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for fx in FIXTURES:
        policy = random_policy(fx.config, fx.seed)
        target = save_bundle(policy, fx.config, out / fx.name)
        io = make_io(policy, fx.seed)
        save_file(io, str(target / IO_FILE))
        save_file(make_calib(policy, fx.seed), str(target / CALIB_FILE))
        if fx.name == CHUNKED_FIXTURE:
            from .chunked import write_chunked_golden

            obs = smooth_obs(policy, CHUNKED_STEPS, torch.Generator().manual_seed(fx.seed + 4))
            write_chunked_golden(policy, target / CHUNKED_FILE, obs, fx.seed + 5, CHUNKED_EXECUTE, CHUNKED_EULER_STEPS)
        dv, da = f64_deviation(policy, io)
        c = fx.config
        n_params = sum(p.numel() for p in policy.model.parameters())
        rows.append(
            f"| `{fx.name}` | {c.action_dim} | {c.obs_dim} | {c.n_obs_steps} | {c.window} | "
            f"{list(c.down_dims)} | {c.kernel_size} | {c.n_groups} | {c.diffusion_step_embed_dim} | "
            f"{c.time_embed_scale} | {n_params} | {dv:.1e} / {da:.1e} | {fx.purpose} |"
        )
        vmax = float(io["net.velocity"].abs().max())
        print(f"{fx.name}: {n_params} params, max|velocity| {vmax:.3f}, f64 deviation {dv:.2e} / {da:.2e}")
        assert math.isfinite(vmax)
    generate_dp(out)
    generate_sdp(out)
    generate_encoder(out)
    (out / "README.md").write_text(readme(rows))


@torch.no_grad()
def bundle_io(bundle: str | Path, steps: int | None = None, batch: int = NET_BATCH, seed: int = 0,
              obs: torch.Tensor | None = None) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """The golden tensors and metadata for any bundle (layout in the module docstring).

    `obs` (raw `[T, O]`) replaces the random walk; `steps` defaults to `T = W + 8` (the shifted
    ring buffer wraps) or three plans and a bit for the chunked samplers."""
    from .samplers import BundleSampler, recorded_inputs

    s = BundleSampler.load(bundle)
    c = s.policy.config
    if obs is None:
        if steps is None:
            steps = c.window + EXTRA_STEPS if s.sampler == "shifted" else 3 * s.execute + 3
        obs = smooth_obs(s.policy, steps, torch.Generator().manual_seed(seed + 1))
    elif steps is not None:
        obs = obs[:steps]
    obs = obs.to(torch.float32)
    if obs.ndim != 2 or obs.shape[1] != c.obs_dim or obs.shape[0] < 1:
        raise ValueError(f"observations must be [T >= 1, {c.obs_dim}], got {list(obs.shape)}")
    if batch < 1:
        raise ValueError(f"--batch must be >= 1, got {batch}")
    noise = torch.randn(s.noise_rows(obs.shape[0]), c.action_dim, generator=torch.Generator().manual_seed(seed + 2))
    io: dict[str, torch.Tensor] = {}
    seen = recorded_inputs(s.policy, lambda: io.update({"roll.action": s.rollout(obs, noise)}))
    # `batch` items spread evenly over the rollout's network evaluations (warm-up and steady state).
    total = seen["net.sample"].shape[0]
    picks = torch.linspace(0, total - 1, min(batch, total)).round().long().unique()
    io.update({k: v[picks] for k, v in seen.items()})
    io["net.velocity"] = s.policy.model(io["net.sample"], io["net.timestep"], io["net.global_cond"])
    io.update({"roll.obs": obs, "roll.noise": noise})
    return {k: v.to(torch.float32).contiguous() for k, v in io.items()}, s.metadata()


def write_bundle_golden(bundle: str | Path, output: str | Path, steps: int | None = None, batch: int = NET_BATCH,
                        seed: int = 0, obs: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Writes `bundle_io(...)` to `output` (parent directories created); returns the tensors."""
    io, meta = bundle_io(bundle, steps, batch, seed, obs)
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(io, str(out), metadata=meta)
    return io


def main(argv: list[str] | None = None) -> None:
    import sys

    parser = argparse.ArgumentParser(prog="python -m sfp_train.golden", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bundle", type=Path, help="write a golden file for this bundle (config.json, "
                                                    "model.safetensors) instead of the fixtures")
    parser.add_argument("-o", "--output", type=Path, help="with --bundle: the golden file to write")
    parser.add_argument("--steps", type=int, help="with --bundle: control steps T (default W + 8 for the shifted "
                                                  "sampler, 3*execute + 3 for the others)")
    parser.add_argument("--batch", type=int, default=NET_BATCH,
                        help=f"with --bundle: net.* items (default {NET_BATCH})")
    parser.add_argument("--seed", type=int, default=0, help="with --bundle: seed of observations and noise")
    parser.add_argument("--demos", type=Path, help="with --bundle: take roll.obs from this demo file's first "
                                                   "episode instead of a random walk (any format the trainer reads)")
    parser.add_argument("--encoder-only", action="store_true",
                        help="without --bundle: write only the camera-policy fixtures (encoder/)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"without --bundle: fixture directory (default {DEFAULT_OUT})")
    args = parser.parse_args(argv)
    if args.bundle is None:
        if args.encoder_only:
            generate_encoder(args.out)
        else:
            generate(args.out)
        return
    if args.output is None:
        parser.error("--bundle needs -o/--output FILE")
    try:
        obs = None
        if args.demos is not None:
            from .demos import load_demos

            obs = load_demos(args.demos).episode(0)[0]
        io = write_bundle_golden(args.bundle, args.output, args.steps, args.batch, args.seed, obs)
    except (ValueError, FileNotFoundError, NotADirectoryError, PermissionError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    print(f"wrote {args.output}: net.* {io['net.sample'].shape[0]} items, roll.* T = {io['roll.obs'].shape[0]} "
          f"steps; check a blob with: sfp-export eval BLOB --io {args.output}")


if __name__ == "__main__":
    main()
