"""The non-finite guard: a step or a checkpoint with NaN or infinite values stops the run.

A NaN reward, an overflowing learning rate or an exploding gradient turns a loss into NaN or
inf; one optimiser step on it spreads the NaN to every parameter the loss reaches, and from
there into every later checkpoint. :func:`check_finite` raises :class:`NonFiniteError`, naming
the offending entries and the gradient step, so that the steppers
(:class:`~torchrl_udac.trainers.UDACStepper`, :class:`~torchrl_udac.baselines.LossStepper`)
stop before an optimiser steps on a non-finite loss or gradient, and
:class:`~torchrl_udac.trainers.OfflineTrainer` never writes a non-finite checkpoint over a
finite one.

Each check reads one boolean back from the device: free on the CPU, a host synchronisation on a
GPU. :func:`check_due` lets a stepper check every ``every`` steps only (1, the default: every
step; 0: never).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import torch

__all__ = [
    "NonFiniteError",
    "check_due",
    "check_finite",
    "check_finite_every",
    "floating_tensors",
]


class NonFiniteError(FloatingPointError):
    """A loss, gradient or parameter holds NaN or infinite values.

    Attributes:
        step: the gradient step at which the values were found (1 for the first step).
        names: the non-finite entries.
    """

    def __init__(self, message: str, *, step: int | None, names: list[str]) -> None:
        super().__init__(message)
        self.step = step
        self.names = names


def check_finite_every(every: int) -> int:
    """``every`` as a count of steps between two checks, refusing negatives and non-integers.

    Examples:
        >>> check_finite_every(1), check_finite_every(0)
        (1, 0)
        >>> check_finite_every(-1)
        Traceback (most recent call last):
        ...
        ValueError: check_finite_every must be a non-negative integer (1: every step, 0: never), got -1.
    """
    if isinstance(every, bool) or int(every) != every or every < 0:
        raise ValueError(
            "check_finite_every must be a non-negative integer (1: every step, 0: never), "
            f"got {every}."
        )
    return int(every)


def check_due(every: int, steps_done: int) -> bool:
    """Whether the step after ``steps_done`` completed ones is checked (every ``every`` steps,
    the first one included; never when ``every`` is 0).

    Examples:
        >>> [check_due(2, s) for s in range(4)], check_due(0, 0)
        ([True, False, True, False], False)
    """
    return every > 0 and steps_done % every == 0


def _describe(value: torch.Tensor) -> str:
    if value.numel() == 1:
        return str(float(value))
    bad = int((~torch.isfinite(value)).sum())
    return f"{bad} of {value.numel()} values non-finite"


def _finite_flags(tensors: list[torch.Tensor]) -> torch.Tensor:
    """One boolean per tensor: whether all its values are finite. ``0 * x`` is 0 for a finite
    ``x`` and NaN for a NaN or an infinity, and the norm of a tensor of zeros and NaNs is 0 or
    NaN, so two ``foreach`` passes decide every tensor at once, with no overflow of large finite
    values (a plain sum or norm of ``x`` could overflow to infinity)."""
    groups: dict[tuple[torch.device, torch.dtype], list[int]] = {}
    for index, tensor in enumerate(tensors):
        groups.setdefault((tensor.device, tensor.dtype), []).append(index)
    order: list[int] = []
    parts = []
    for indices in groups.values():
        zeros = torch._foreach_mul([tensors[i] for i in indices], 0.0)
        parts.append(torch.isfinite(torch.stack(torch._foreach_norm(zeros))).to(tensors[0].device))
        order += indices
    flags = torch.cat(parts)
    if order != sorted(order):
        flags = flags[torch.as_tensor(order).argsort().to(flags.device)]
    return flags


def check_finite(
    tensors: Mapping[str, torch.Tensor],
    *,
    step: int | None,
    what: str = "loss",
    hint: str = "",
) -> None:
    """Raises :class:`NonFiniteError` when any of ``tensors`` holds a NaN or an infinity.

    All tensors are checked with one read from the device. The message names each offending
    entry (its value when it is a scalar, else how many values are non-finite), the gradient
    ``step`` and, when given, ``hint`` (what to do).

    Args:
        tensors: ``{name: tensor}``; integer and boolean tensors are always finite.

    Keyword Args:
        step: the gradient step (1 for the first one), or ``None`` outside training.
        what: what the tensors are, for the message (``"loss"``, ``"parameter"``, ...).
        hint: appended to the message.

    Examples:
        >>> check_finite({"loss_qvalue": torch.tensor(1.0)}, step=1)
        >>> check_finite({"loss_qvalue": torch.tensor(float("nan")),
        ...               "loss_actor": torch.tensor(0.5)}, step=3)
        Traceback (most recent call last):
        ...
        torchrl_udac.trainers.guards.NonFiniteError: Non-finite loss at gradient step 3: loss_qvalue = nan.
    """
    items = [(name, t) for name, t in tensors.items() if t.is_floating_point() and t.numel()]
    if not items:
        return
    flags = _finite_flags([t.detach() for _, t in items])
    if bool(flags.all()):
        return
    bad = [(name, t) for (name, t), ok in zip(items, flags.tolist(), strict=True) if not ok]
    shown = "; ".join(
        f"{name} = {_describe(t.detach())}" if t.numel() == 1 else f"{name}: {_describe(t)}"
        for name, t in bad[:5]
    )
    more = f" (and {len(bad) - 5} more)" if len(bad) > 5 else ""
    where = f" at gradient step {step}" if step is not None else ""
    count = f"{len(bad)} non-finite {what} tensors" if len(bad) > 1 and what != "loss" else ""
    head = f"Non-finite {what}{where}: " if not count else f"{count}{where}: "
    message = f"{head}{shown}{more}."
    if hint:
        message = f"{message} {hint}"
    raise NonFiniteError(message, step=step, names=[name for name, _ in bad])


def floating_tensors(obj: Any, prefix: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """The floating-point tensors of a nested structure of mappings and sequences, each with its
    path (``"loss/critic.weight"``).

    Examples:
        >>> [name for name, _ in floating_tensors({"a": torch.zeros(1), "b": [torch.ones(2)],
        ...                                         "c": torch.zeros(1, dtype=torch.long)})]
        ['a', 'b/0']
    """
    if isinstance(obj, torch.Tensor):
        if obj.is_floating_point():
            yield prefix, obj
    elif isinstance(obj, Mapping):
        for key, value in obj.items():
            yield from floating_tensors(value, f"{prefix}/{key}" if prefix else str(key))
    elif isinstance(obj, list | tuple):
        for i, value in enumerate(obj):
            yield from floating_tensors(value, f"{prefix}/{i}" if prefix else str(i))
