"""The switch between UDAC's fast update and its straightforward reference.

The fast path computes the same losses, gradients and parameter updates as the straightforward
code, to float rounding (``tests/trainers/test_fast_path.py`` checks it on a fixed seed): the
quantile Huber loss forms its gradient in the forward pass
(:func:`~torchrl_udac.objectives.fused_quantile_huber_loss`) and Adam runs as PyTorch's fused
kernel (:func:`~torchrl_udac.trainers.stepper.make_adam`). It is on by default. For
debugging, the straightforward path runs inside :func:`straightforward`, or everywhere when the
environment variable ``TORCHRL_UDAC_STRAIGHTFORWARD=1`` is set (``udac train`` included). The
optimisers are chosen when a stepper is built, the loss at every call.

Examples:
    >>> enabled()
    True
    >>> with straightforward():
    ...     enabled()
    False
    >>> enabled()
    True
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["enabled", "set_enabled", "straightforward"]

_ENV = "TORCHRL_UDAC_STRAIGHTFORWARD"
_enabled = os.environ.get(_ENV, "0").strip().lower() in ("", "0", "false", "no")


def enabled() -> bool:
    """Whether the fast path is on."""
    return _enabled


def set_enabled(value: bool) -> None:
    """Turns the fast path on or off for the whole process."""
    global _enabled
    _enabled = bool(value)


@contextmanager
def straightforward() -> Iterator[None]:
    """Runs the straightforward reference implementation inside the block."""
    previous = _enabled
    set_enabled(False)
    try:
        yield
    finally:
        set_enabled(previous)
