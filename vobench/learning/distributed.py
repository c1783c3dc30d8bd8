"""Distributed data-parallel plumbing of the trainer (torchrun, gloo on CPU, nccl on GPU).

Under ``torchrun --nproc_per_node N [--nnodes M ...]`` the environment holds ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK`` and the rendezvous address; :func:`setup_distributed` then joins
the process group (backend ``nccl`` when the process drives a CUDA device, else ``gloo``).
Without those variables everything runs in one process with the same code path (world size 1).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.utils.data import Sampler

__all__ = ["DistContext", "setup_distributed", "teardown_distributed", "EpochShardSampler", "all_min",
           "broadcast_float"]


@dataclass
class DistContext:
    """Where this process sits: ``rank`` of ``world_size``, its ``device``, and whether it created
    the process group (then it also destroys it)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None
    owns_group: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def setup_distributed(device: str | None = None) -> DistContext:
    """Join the torchrun process group if the environment defines one.

    Args:
        device: ``cpu``, ``cuda`` or None (CUDA when available). Under DDP on CUDA each process
            uses ``cuda:LOCAL_RANK``.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = (device or ("cuda" if torch.cuda.is_available() else "cpu")).startswith("cuda")
    dev = torch.device(f"cuda:{local_rank}" if use_cuda else "cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    if world <= 1:
        return DistContext(device=dev)
    backend = "nccl" if use_cuda else "gloo"
    owns = False
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, rank=rank, world_size=world)
        owns = True
    if not use_cuda:
        # torchrun starts N processes on one machine's cores: share them rather than oversubscribe.
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", world))
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // local_world))
    return DistContext(rank, world, local_rank, dev, backend, owns)


def teardown_distributed(ctx: DistContext) -> None:
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def all_min(value: float, ctx: DistContext) -> float:
    """Minimum of ``value`` over all processes (itself when not distributed)."""
    if not ctx.distributed:
        return float(value)
    t = torch.tensor([float(value)], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t, op=dist.ReduceOp.MIN)
    return float(t.item())


def broadcast_float(value: float | None, ctx: DistContext) -> float | None:
    """Rank 0's ``value`` on every process (None travels as NaN)."""
    if not ctx.distributed:
        return value
    t = torch.tensor([float("nan") if value is None else float(value)], dtype=torch.float64, device=ctx.device)
    dist.broadcast(t, src=0)
    out = float(t.item())
    return None if out != out else out


class EpochShardSampler(Sampler):
    """Shuffled indices of one epoch, sharded over processes, resumable mid-epoch.

    The permutation is ``torch.randperm(n, generator=seed + epoch)`` (as ``DistributedSampler``
    draws it), padded by wrapping to a multiple of ``world_size``; process ``rank`` takes
    ``perm[rank::world_size]``, then drops its first ``skip`` items (those a resumed run already
    trained on). The order depends only on (seed, epoch), never on a saved RNG state.
    """

    def __init__(self, n: int, seed: int, epoch: int, rank: int = 0, world_size: int = 1,
                 skip: int = 0, shuffle: bool = True):
        self.n, self.seed, self.epoch = int(n), int(seed), int(epoch)
        self.rank, self.world_size, self.skip, self.shuffle = int(rank), int(world_size), int(skip), shuffle

    def shard(self) -> list[int]:
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed + self.epoch)
            perm = torch.randperm(self.n, generator=g).tolist()
        else:
            perm = list(range(self.n))
        total = -(-self.n // self.world_size) * self.world_size
        perm += perm[: total - self.n] if total - self.n <= len(perm) else (perm * self.world_size)[: total - self.n]
        return perm[self.rank::self.world_size]

    def __iter__(self):
        return iter(self.shard()[self.skip:])

    def __len__(self) -> int:
        return max(0, -(-self.n // self.world_size) - self.skip)
