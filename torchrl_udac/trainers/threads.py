"""Torch's thread count around a run or an evaluation: set for a block, then restored."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = ["close_keeping_threads", "torch_threads"]


@contextmanager
def torch_threads(count: int | None) -> Iterator[None]:
    """Runs the block on ``count`` torch threads (``None`` or 0: the current count, as ``udac
    train`` reads ``--threads``), then restores the count it found. Evaluating a checkpoint on its
    run's ``--threads`` repeats the run's numbers on the machine that trained it: another count
    rounds the networks' sums differently, which can move the returns."""
    if count is not None and count < 0:
        raise ValueError(f"The torch thread count must be positive (or 0: keep it), got {count}.")
    before = torch.get_num_threads()
    if count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _close_keeping_threads(env, *, quiet: bool = False) -> None:
    """Closes an evaluation environment now, not whenever it is garbage-collected, and keeps
    torch's thread count. TorchRL's batched environments (``SerialEnv``, ``ParallelEnv``) set
    the count when they close, to the smaller of the count when torchrl was imported and the
    current count plus their number of environments; left to the collector, a ``--threads 1``
    command run in a process that goes on (a notebook, the tests) would change the caller's
    count at some later moment. ``quiet``: an error of the closing itself is dropped (while
    another error is on its way, so that it is the one shown)."""
    threads = torch.get_num_threads()
    try:
        if not getattr(env, "is_closed", False):
            env.close()
    except Exception:
        if not quiet:
            raise
    finally:
        torch.set_num_threads(threads)


close_keeping_threads = _close_keeping_threads
