"""SfpPolicy: normaliser + velocity network, the docs/spec.md §2 loss and the docs/spec.md §3 sampler."""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .config import SfpConfig
from .encoder import ObsEncoder
from .model import ConditionalUnet1D
from .schedule import shifted_time, steady_state_tau, tau, warmup_dt

STAT_NAMES = ("min", "max", "mean", "std")


def _frozen(value: torch.Tensor) -> nn.Parameter:
    return nn.Parameter(value, requires_grad=False)


def _field(dim: int) -> nn.ParameterDict:
    return nn.ParameterDict({
        "scale": _frozen(torch.ones(dim)),
        "offset": _frozen(torch.zeros(dim)),
        "input_stats": nn.ParameterDict({k: _frozen(torch.zeros(dim)) for k in STAT_NAMES}),
    })


class LinearNormalizer(nn.Module):
    """diffusion_policy-style affine normaliser: `x_norm = x * scale + offset` per dimension.

    State-dict names are `params_dict.{obs,action}.{scale,offset,input_stats.*}`, as in
    diffusion_policy checkpoints; `input_stats` is carried for provenance only.
    """

    def __init__(self, obs_dim: int, action_dim: int) -> None:
        super().__init__()
        self.params_dict = nn.ParameterDict({"obs": _field(obs_dim), "action": _field(action_dim)})

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        p = self.params_dict[key]
        return x * p["scale"] + p["offset"]

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        p = self.params_dict[key]
        return (x - p["offset"]) / p["scale"]

    @torch.no_grad()
    def set_limits(self, key: str, x_min: torch.Tensor, x_max: torch.Tensor,
                   mean: torch.Tensor | None = None, std: torch.Tensor | None = None,
                   range_eps: float = 1e-4) -> None:
        """"limits" mode: map [min, max] onto [-1, 1]; a (near-)constant dimension is only centred."""
        p = self.params_dict[key]
        x_min = x_min.to(p["scale"])
        x_max = x_max.to(p["scale"])
        span = x_max - x_min
        flat = span < range_eps
        span = torch.where(flat, torch.full_like(span, 2.0), span)
        scale = 2.0 / span
        offset = torch.where(flat, -x_min, -1.0 - scale * x_min)
        p["scale"].copy_(scale)
        p["offset"].copy_(offset)
        stats = p["input_stats"]
        stats["min"].copy_(x_min)
        stats["max"].copy_(x_max)
        stats["mean"].copy_((x_min + x_max) / 2 if mean is None else mean)
        stats["std"].copy_(span / 4 if std is None else std)

    def fit(self, key: str, data: torch.Tensor) -> None:
        """Fit "limits" mode from samples `[N, dim]` (or any shape ending in dim)."""
        flat = data.reshape(-1, data.shape[-1])
        self.set_limits(key, flat.amin(0), flat.amax(0), flat.mean(0), flat.std(0, unbiased=False))


class LossTerms(NamedTuple):
    total: torch.Tensor
    cfm: torch.Tensor
    window: torch.Tensor


class SfpPolicy(nn.Module):
    """A Shifted Flow Policy in the checkpoint layout `sfp-export` reads (`model.*`, `normalizer.*`)."""

    def __init__(self, config: SfpConfig) -> None:
        super().__init__()
        self.config = config
        self.model = ConditionalUnet1D(config)
        # A camera policy normalises its state vector; the image features are the encoder's.
        self.normalizer = LinearNormalizer(config.state_dim, config.action_dim)
        self.obs_encoder = None if config.obs_encoder is None else ObsEncoder(config.obs_encoder)

    # ---- observations ----------------------------------------------------------------------
    def observation_rows(self, state: torch.Tensor, frames: torch.Tensor | None = None,
                         train_crop: bool = False, generator: torch.Generator | None = None) -> torch.Tensor:
        """Raw observations -> what the denoiser sees per step, `[..., O]`.

        A state policy: `normalize(state)`. A camera policy (docs/encoder.md): `[features;
        normalize(state)]`, the features of u8 `frames [..., C, H, W]` (random crops when
        `train_crop`, else the centre crop the runtime takes).
        """
        normalized = self.normalizer.normalize("obs", state)
        if self.obs_encoder is None:
            if frames is not None:
                raise ValueError("this policy has no obs_encoder: it takes no frames")
            return normalized
        if frames is None:
            raise ValueError("a camera policy needs frames with its observations")
        lead = frames.shape[:-3]
        features = self.obs_encoder(frames.reshape(-1, *frames.shape[-3:]), train_crop, generator)
        return torch.cat([features.reshape(*lead, -1), normalized], dim=-1)

    # ---- conditioning -------------------------------------------------------------------
    def global_cond(self, obs_hist_norm: torch.Tensor) -> torch.Tensor:
        """Flatten normalised histories `[B, H, O]` (oldest first) into `[B, H*O]`."""
        c = self.config
        if obs_hist_norm.shape[1:] != (c.n_obs_steps, c.obs_dim):
            raise ValueError(
                f"obs history must be [B, {c.n_obs_steps}, {c.obs_dim}], got {list(obs_hist_norm.shape)}"
            )
        return obs_hist_norm.reshape(obs_hist_norm.shape[0], -1)

    # ---- training (docs/spec.md §2) -------------------------------------------------------------
    def loss_inputs(self, actions: torch.Tensor, noise: torch.Tensor | None, t: torch.Tensor | None,
                    generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Checks the window shape; draws A^0 `[B,W,D]` and `t` `[B]` from `generator` where not given."""
        c = self.config
        if actions.shape[1:] != (c.window, c.action_dim):
            raise ValueError(f"actions must be [B, {c.window}, {c.action_dim}], got {list(actions.shape)}")
        opts = dict(dtype=actions.dtype, device=actions.device)
        if noise is None:
            noise = torch.randn(actions.shape, generator=generator, **opts)
        if t is None:
            t = torch.rand((actions.shape[0],), generator=generator, **opts)
        return noise, t

    def flow_matching_mse(self, actions: torch.Tensor, noise: torch.Tensor, time: torch.Tensor,
                          cond: torch.Tensor) -> torch.Tensor:
        """MSE of v(A^t, time, cond) against A^1 − A^0, with A^t interpolated per position at `time [B,W]`."""
        tw = time.unsqueeze(-1)
        a_t = (1.0 - tw) * noise + tw * actions
        return F.mse_loss(self.model(a_t, time, cond), actions - noise)

    def compute_loss(self, actions: torch.Tensor, obs_hist: torch.Tensor,
                     noise: torch.Tensor | None = None, t: torch.Tensor | None = None,
                     generator: torch.Generator | None = None) -> LossTerms:
        """`L_CFM + L_Window` for normalised action windows `[B,W,D]` and obs histories `[B,H,O]`.

        `noise` (A^0, `[B,W,D]`) and `t` (`[B]`) are drawn from `generator` when not given;
        both loss terms use the same noise sample.
        """
        c = self.config
        noise, t = self.loss_inputs(actions, noise, t, generator)
        cond = self.global_cond(obs_hist)
        cfm = self.flow_matching_mse(actions, noise, shifted_time(t, c.window), cond)
        steady = steady_state_tau(c.window, actions.dtype).to(actions.device).expand(actions.shape[0], c.window)
        win = self.flow_matching_mse(actions, noise, steady, cond)
        return LossTerms(cfm + win, cfm, win)

    # ---- sampling (docs/spec.md §3) -------------------------------------------------------------
    def warmup(self, a: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """W Euler steps along tau^0..tau^W from noise `a [B,W,D]`; position 0 ends at t = 1."""
        w = self.config.window
        dt = warmup_dt(w, a.dtype).to(a.device)
        for i in range(w):
            t_i = tau(i, w, a.dtype).to(a.device).expand(a.shape[0], w)
            a = a + self.model(a, t_i, cond) * dt[i].unsqueeze(-1)
        return a

    def steady_step(self, a: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """One network evaluation at tau^{W-1} and the Euler update `A += v / W`."""
        w = self.config.window
        t = steady_state_tau(w, a.dtype).to(a.device).expand(a.shape[0], w)
        return a + self.model(a, t, cond) * (1.0 / w)

    @torch.no_grad()
    def rollout(self, obs_seq: torch.Tensor, noise: torch.Tensor, frames: torch.Tensor | None = None) -> torch.Tensor:
        """Raw observations `[T,O]` (a camera policy's states `[T,S]` and u8 `frames [T,C,H,W]`)
        and noise stream `[W+T-1,D]` -> raw actions `[T,D]`."""
        c = self.config
        steps = obs_seq.shape[0]
        if obs_seq.ndim != 2 or obs_seq.shape[1] != c.state_dim or steps < 1:
            raise ValueError(f"obs_seq must be [T>=1, {c.state_dim}], got {list(obs_seq.shape)}")
        if noise.shape != (c.window + steps - 1, c.action_dim):
            raise ValueError(
                f"noise must be [{c.window + steps - 1}, {c.action_dim}], got {list(noise.shape)}"
            )
        frame = (lambda k: None) if frames is None else (lambda k: frames[k])
        sampler = SfpSampler(self)
        out = [sampler.start(obs_seq[0], noise[: c.window], frame(0))]
        for k in range(1, steps):
            out.append(sampler.step(obs_seq[k], noise[c.window + k - 1], frame(k)))
        return torch.stack(out)


class SfpSampler:
    """Stateful docs/spec.md §3 control loop over one episode (batch of one), raw in, raw out."""

    def __init__(self, policy: SfpPolicy) -> None:
        self.policy = policy
        # What the denoiser sees per step (normalised; a camera policy's frames encoded once).
        self.history: deque[torch.Tensor] = deque(maxlen=policy.config.n_obs_steps)
        self.a: torch.Tensor | None = None

    def _row(self, obs: torch.Tensor, frame: torch.Tensor | None) -> torch.Tensor:
        return self.policy.observation_rows(obs.unsqueeze(0), None if frame is None else frame.unsqueeze(0)).reshape(-1)

    def _cond(self) -> torch.Tensor:
        hist = torch.stack(list(self.history)).unsqueeze(0)  # [1, H, O], oldest first
        return self.policy.global_cond(hist)

    def _emit(self) -> torch.Tensor:
        assert self.a is not None
        return self.policy.normalizer.unnormalize("action", self.a[0, 0])

    @torch.no_grad()
    def start(self, obs0: torch.Tensor, noise_window: torch.Tensor, frame0: torch.Tensor | None = None) -> torch.Tensor:
        """Warm-up from `noise_window [W,D]` with O_0 (obs0, and a camera policy's frame0,
        repeated H times)."""
        self.history.clear()
        self.history.extend([self._row(obs0, frame0)] * self.policy.config.n_obs_steps)
        self.a = self.policy.warmup(noise_window.unsqueeze(0), self._cond())
        return self._emit()

    @torch.no_grad()
    def step(self, obs: torch.Tensor, noise_row: torch.Tensor, frame: torch.Tensor | None = None) -> torch.Tensor:
        """Shift the window left, append fresh noise, one evaluation, emit position 0."""
        if self.a is None:
            raise RuntimeError("call start() before step()")
        self.history.append(self._row(obs, frame))
        self.a = torch.cat([self.a[:, 1:], noise_row.view(1, 1, -1)], dim=1)
        self.a = self.policy.steady_step(self.a, self._cond())
        return self._emit()
