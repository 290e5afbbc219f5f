"""Data-parallel training of one run over ``torch.distributed`` ranks (gloo on CPU, NCCL on GPU).

Every rank holds the whole model and samples its own share of the batch (``batch_size //
world_size`` transitions, from its own random stream); after each backward pass the gradients
of the parameters about to be stepped are averaged over the ranks (:func:`average_gradients`,
one all-reduce per optimiser step), so every rank takes the same optimiser step and, starting
from the same parameters (:func:`broadcast_parameters`, from rank 0), holds the same networks
and the same target networks after every step. The mean of the ranks' batch means is the mean
over the whole batch, so one step on ``N`` ranks of ``B / N`` transitions is one step on ``B``.

``udac train`` runs this way when started by ``torchrun`` (the ``WORLD_SIZE``, ``RANK`` and
``LOCAL_RANK`` variables it sets)::

    torchrun --nproc-per-node 2 -m torchrl_udac.cli train --batch-size 512 ...

Rank 0 alone writes the run's files (checkpoints, logs, evaluations, results); every rank reads
the checkpoint when resuming.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

__all__ = ["DataParallel", "average_gradients", "broadcast_parameters", "rank_seed"]


def average_gradients(parameters: Iterable[torch.Tensor]) -> None:
    """Replaces each parameter's gradient by its mean over the ranks of the default process
    group, in one all-reduce per device and dtype. Parameters without a gradient are skipped
    (every rank must then skip the same ones, as ranks running the same step do); a parameter
    listed twice is averaged once. Without an initialised process group it does nothing.
    """
    if not dist.is_available() or not dist.is_initialized():
        return
    world = dist.get_world_size()
    seen: set[int] = set()
    buckets: dict[tuple[torch.device, torch.dtype], list[torch.Tensor]] = {}
    for param in parameters:
        if param.grad is None or id(param) in seen:
            continue
        seen.add(id(param))
        buckets.setdefault((param.grad.device, param.grad.dtype), []).append(param.grad)
    for grads in buckets.values():
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        flat.div_(world)
        offset = 0
        for grad in grads:
            grad.copy_(flat[offset : offset + grad.numel()].view_as(grad))
            offset += grad.numel()


def broadcast_parameters(module: nn.Module, src: int = 0) -> None:
    """Copies rank ``src``'s parameters and buffers (target networks included) to every rank."""
    if not dist.is_available() or not dist.is_initialized():
        return
    with torch.no_grad():
        for tensor in module.state_dict(keep_vars=True).values():
            if isinstance(tensor, torch.Tensor):
                dist.broadcast(tensor.data, src=src)


def rank_seed(seed: int, rank: int, step: int = 0) -> int:
    """The seed of rank ``rank``'s random stream (batch sampling and the loss's noise) from step
    ``step``: ``seed`` itself for rank 0 of a run started at step 0, so a single process (rank 0
    of one) keeps the run's usual stream.

    Examples:
        >>> rank_seed(7, 0), rank_seed(7, 1) != rank_seed(7, 0), rank_seed(7, 0, 100) != 7
        (7, True, True)
    """
    return seed + 1_000_003 * rank + 7_919 * step


@dataclass
class DataParallel:
    """The data-parallel layout of this process: its rank among ``world_size`` processes.

    A world of one (no ``torchrun``) is a plain single-process run: every method then does
    nothing or returns its input.

    Attributes:
        rank: this process's rank (0: the one that writes files).
        world_size: processes of the run.
        local_rank: rank on this machine (the GPU it uses).
        owns_group: whether :meth:`from_env` started the process group (and :meth:`close` ends it).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @classmethod
    def from_env(cls, device: str | torch.device = "cpu") -> DataParallel:
        """The layout ``torchrun`` describes in the environment (``WORLD_SIZE``, ``RANK``,
        ``LOCAL_RANK``), joining its process group (NCCL for a CUDA ``device``, gloo otherwise)
        unless one is already initialised; a world of one without them."""
        if dist.is_available() and dist.is_initialized():
            local = int(os.environ.get("LOCAL_RANK", dist.get_rank()))
            return cls(dist.get_rank(), dist.get_world_size(), local)
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        cuda = torch.device(device).type == "cuda"
        dist.init_process_group(backend="nccl" if cuda else "gloo")
        return cls(dist.get_rank(), dist.get_world_size(), int(os.environ["LOCAL_RANK"]), True)

    @property
    def is_main(self) -> bool:
        """Whether this process writes the run's files (rank 0)."""
        return self.rank == 0

    def device(self, device: str | torch.device) -> str:
        """This rank's device: ``cuda`` becomes ``cuda:<local rank>`` (one GPU per process)."""
        device = torch.device(device)
        if self.world_size > 1 and device.type == "cuda" and device.index is None:
            torch.cuda.set_device(self.local_rank)
            return f"cuda:{self.local_rank}"
        return str(device)

    def share(self, batch_size: int) -> int:
        """This rank's share of a batch of ``batch_size`` transitions (an equal share each)."""
        if batch_size % self.world_size:
            raise ValueError(
                f"--batch-size {batch_size} does not split into {self.world_size} equal shares, "
                f"one per process; use a multiple of {self.world_size}."
            )
        return batch_size // self.world_size

    def seed(self, seed: int, step: int = 0) -> int:
        """This rank's seed from step ``step`` (:func:`rank_seed`)."""
        return seed if self.world_size == 1 else rank_seed(seed, self.rank, step)

    def attach(self, stepper: object) -> None:
        """Averages the stepper's gradients over the ranks before each optimiser step (its
        ``gradient_hook``)."""
        if self.world_size > 1:
            stepper.gradient_hook = average_gradients

    def broadcast(self, module: nn.Module) -> None:
        """Gives every rank rank 0's parameters and buffers."""
        if self.world_size > 1:
            broadcast_parameters(module)

    def barrier(self) -> None:
        if self.world_size > 1:
            dist.barrier()

    @contextmanager
    def main_first(self) -> Iterator[None]:
        """Runs the block on rank 0 first and on the other ranks once it is done (e.g. building a
        dataset that every rank then reads)."""
        if not self.is_main:
            self.barrier()
        yield
        if self.is_main:
            self.barrier()

    def close(self) -> None:
        """Ends the process group if :meth:`from_env` started it."""
        if self.owns_group and dist.is_initialized():
            dist.destroy_process_group()
