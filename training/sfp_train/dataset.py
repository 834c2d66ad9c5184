"""Training windows from a replay buffer (docs/spec.md §2), padded the way diffusion_policy pads.

For every time index `k` of every episode, one training item:
- `action` `[W, D]`: normalised actions `k … k+W-1`; past the episode's last step the last
  action is repeated (the robot holds still once the demo is done);
- `obs` `[H, O]`: normalised observations `k-H+1 … k`, oldest first; before the episode's
  first step the first observation is repeated (what the sampler's history holds at start).

All index arithmetic is done once into gather tables, so a batch is two tensor gathers: a
DataLoader with worker processes would cost more than it saves on a 2-core machine.
"""

from __future__ import annotations

import torch
from torch.utils.data import Dataset

from .demos import Demos
from .policy import LinearNormalizer


def fit_normalizer(normalizer: LinearNormalizer, demos: Demos) -> None:
    """diffusion_policy "limits" mode on the whole buffer: every dimension's [min, max] -> [-1, 1]."""
    normalizer.fit("obs", demos.obs)
    normalizer.fit("action", demos.action)


def window_indices(episode_ends: torch.Tensor, window: int, n_obs_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Gather tables `(action_idx [N, W], obs_idx [N, H])` into the flat buffer, padding included."""
    if window < 1 or n_obs_steps < 1:
        raise ValueError(f"window and n_obs_steps must be >= 1, got {window}, {n_obs_steps}")
    n = int(episode_ends[-1])
    lengths = torch.diff(episode_ends, prepend=torch.zeros(1, dtype=torch.int64))
    starts = episode_ends - lengths
    start_of = torch.repeat_interleave(starts, lengths)  # [N]
    last_of = torch.repeat_interleave(episode_ends - 1, lengths)  # [N]
    k = torch.arange(n, dtype=torch.int64).unsqueeze(1)
    action_idx = torch.minimum(k + torch.arange(window), last_of.unsqueeze(1))
    obs_idx = torch.maximum(k - n_obs_steps + 1 + torch.arange(n_obs_steps), start_of.unsqueeze(1))
    return action_idx, obs_idx


class DemoWindows(Dataset):
    """All `(obs history, action window)` pairs of a replay buffer, normalised with `normalizer`."""

    def __init__(self, demos: Demos, window: int, n_obs_steps: int, normalizer: LinearNormalizer) -> None:
        if normalizer.params_dict["obs"]["scale"].shape[0] != demos.obs_dim:
            raise ValueError("normalizer obs dimension does not match the demos")
        if normalizer.params_dict["action"]["scale"].shape[0] != demos.action_dim:
            raise ValueError("normalizer action dimension does not match the demos")
        self.window = window
        self.n_obs_steps = n_obs_steps
        with torch.no_grad():
            self.obs = normalizer.normalize("obs", demos.obs).detach().clone()
            self.action = normalizer.normalize("action", demos.action).detach().clone()
        self.action_idx, self.obs_idx = window_indices(demos.episode_ends, window, n_obs_steps)
        # A camera policy's frames as the demos hold them, u8 [N, H, W, C] (not copied).
        self.frames = demos.frames

    def __len__(self) -> int:
        return int(self.action_idx.shape[0])

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        return {"obs": self.obs[self.obs_idx[k]], "action": self.action[self.action_idx[k]]}

    def gather(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A batch `(obs [B, H, O], action [B, W, D])` for item indices `[B]`."""
        return self.obs[self.obs_idx[index]], self.action[self.action_idx[index]]

    def gather_frames(self, index: torch.Tensor) -> torch.Tensor:
        """The u8 frames `[B, H, C, Hf, Wf]` seen with the observation histories of items `[B]`."""
        if self.frames is None:
            raise ValueError("these demonstrations have no frames")
        # PyTorch's order per batch: a batch's frames are megabytes, the buffer can be a gigabyte.
        return self.frames[self.obs_idx[index].to(self.frames.device)].permute(0, 1, 4, 2, 3).contiguous()

    def to(self, device: torch.device | str) -> "DemoWindows":
        """Move the (small) buffer and tables to `device` so batching never leaves it (frames
        stay where they are: a batch's frames are gathered on the host and moved)."""
        for name in ("obs", "action", "action_idx", "obs_idx"):
            setattr(self, name, getattr(self, name).to(device))
        return self


class EpochSampler:
    """Shuffled batches without replacement, epoch after epoch, with a resumable state.

    The state (generator, current permutation, cursor) goes into checkpoints so a resumed run
    sees exactly the batches the uninterrupted run would have seen.
    """

    def __init__(self, n_items: int, batch_size: int, seed: int) -> None:
        if n_items < 1 or batch_size < 1:
            raise ValueError(f"need at least one item and batch size >= 1, got {n_items}, {batch_size}")
        self.n_items = n_items
        self.batch_size = batch_size
        self.generator = torch.Generator().manual_seed(seed)
        self.perm = torch.randperm(n_items, generator=self.generator)
        self.cursor = 0
        self.epoch = 0

    def next(self) -> torch.Tensor:
        """The next `batch_size` indices; an epoch's tail is topped up from the next permutation."""
        parts: list[torch.Tensor] = []
        need = self.batch_size
        while need > 0:
            if self.cursor >= self.n_items:
                self.perm = torch.randperm(self.n_items, generator=self.generator)
                self.cursor = 0
                self.epoch += 1
            take = min(need, self.n_items - self.cursor)
            parts.append(self.perm[self.cursor : self.cursor + take])
            self.cursor += take
            need -= take
        return torch.cat(parts)

    def state_dict(self) -> dict[str, object]:
        return {"generator": self.generator.get_state(), "perm": self.perm.clone(),
                "cursor": self.cursor, "epoch": self.epoch}

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.generator.set_state(state["generator"])  # type: ignore[arg-type]
        self.perm = state["perm"].clone()  # type: ignore[union-attr]
        self.cursor = int(state["cursor"])  # type: ignore[arg-type]
        self.epoch = int(state["epoch"])  # type: ignore[arg-type]
