"""Data-parallel training under `torchrun`: one process per device, one global batch split
between them, gradients averaged before every optimiser step.

`torchrun --nproc_per_node N -m sfp_train.train ...` sets `WORLD_SIZE`/`RANK`/`LOCAL_RANK`;
without them (a plain `python -m sfp_train.train`) the world is one process and nothing here
does anything. Every process draws the same global batch (same sampler seed) and the same
noise for it (same generator), then trains on its own slice, so a step of N processes
computes the single-process step up to floating-point summation order: the loss is a mean
over equal slices, and the mean of their gradients is the gradient of the whole batch. The
gradients are averaged with one `all_reduce` per parameter (what DDP does, without its
bucketing, which a model of this size does not need; the policy's two forward passes per
step would also break DDP's one-forward-per-backward bookkeeping). Only rank 0 writes logs,
checkpoints and the bundle; every rank can resume from the checkpoint rank 0 wrote.
Backends: gloo on CPU, nccl on CUDA (device `cuda:LOCAL_RANK`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Iterable

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    """This process's place among the training processes."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """The process that writes files."""
        return self.rank == 0


def launched_world() -> World:
    """The world `torchrun` describes in the environment (one process when it did not)."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World()
    return World(int(os.environ["RANK"]), size, int(os.environ.get("LOCAL_RANK", "0")))


def start(world: World, device: torch.device) -> None:
    """Joins the process group (a no-op for one process)."""
    if world.size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")


def stop(world: World) -> None:
    """Waits for every rank, then leaves the process group."""
    if world.size > 1 and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def check_batch(world: World, batch: int) -> None:
    """The global batch must split into equal slices (so that their mean is the batch mean)."""
    if batch % world.size:
        raise ValueError(f"--batch {batch} does not split evenly between {world.size} processes")


def shard(world: World, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """This rank's equal, contiguous slice of each global-batch tensor."""
    if world.size == 1:
        return tensors
    per = tensors[0].shape[0] // world.size
    return tuple(t[world.rank * per:(world.rank + 1) * per] for t in tensors)


def average_gradients(world: World, params: Iterable[torch.nn.Parameter]) -> None:
    """Replaces every gradient by its mean over the ranks."""
    if world.size == 1:
        return
    for p in params:
        if p.grad is not None:
            dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
            p.grad.div_(world.size)


def average(world: World, values: dict[str, float]) -> dict[str, float]:
    """The ranks' mean of each scalar (the whole batch's loss from the slices' losses)."""
    if world.size == 1 or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return {k: float(v) / world.size for k, v in zip(keys, t.tolist())}
