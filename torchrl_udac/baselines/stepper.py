"""A gradient step for TorchRL's own loss modules: one forward, grouped optimisers, delays."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule, SoftUpdate
from torchrl.trainers.trainers import OptimizationStepper

from torchrl_udac.trainers.guards import check_due, check_finite
from torchrl_udac.trainers.guards import check_finite_every as _check_every
from torchrl_udac.trainers.stepper import OptimizerStateMixin, clip_gradients

__all__ = ["LossStepper", "UpdateGroup", "parameters_of"]


@dataclass(frozen=True)
class UpdateGroup:
    """An optimiser and the loss entries whose sum it minimises.

    Attributes:
        optimizer: the optimiser of this group's parameters.
        loss_keys: entries of the loss module's output summed into this group's objective.
        every: the group steps on gradient steps ``0, every, 2 * every, ...`` (TD3's delayed
            actor). Defaults to 1.
    """

    optimizer: torch.optim.Optimizer
    loss_keys: tuple[str, ...]
    every: int = 1

    def __post_init__(self) -> None:
        if not self.loss_keys:
            raise ValueError("an UpdateGroup needs at least one loss key.")
        if int(self.every) != self.every or self.every < 1:
            raise ValueError(f"every must be a positive integer, got {self.every}.")

    @property
    def parameters(self) -> list[nn.Parameter]:
        """The parameters the optimiser updates."""
        return [p for group in self.optimizer.param_groups for p in group["params"]]


class LossStepper(OptimizerStateMixin, OptimizationStepper):
    """One gradient step of a TorchRL loss module, as TorchRL's offline recipes do it.

    Each :meth:`step` runs the loss module once on the (optionally transformed) batch, sums the
    loss entries of every group due on this step, back-propagates that sum once, steps the due
    optimisers, then soft-updates the target networks when they are due
    (``SoftUpdate(loss, tau)`` every ``target_every`` steps). TorchRL's losses detach what each
    entry must not train (IQL's and TD3+BC's actor losses use detached critics, targets are
    computed without gradient), so one backward pass of the sum gives each group its own gradient,
    exactly like the single ``backward`` of TorchRL's IQL and CQL offline scripts. TorchRL's
    TD3+BC script differs: it steps the critics first and computes the actor loss afterwards,
    with the updated critics; here the actor loss reads the critics as they were before this
    step's update.

    The non-finite guard (:mod:`torchrl_udac.trainers.guards`), as in
    :class:`~torchrl_udac.trainers.UDACStepper`: on a checked step, the step raises
    :class:`~torchrl_udac.trainers.NonFiniteError` (naming the entry and the step) when a
    parameter of the loss module, a summed loss entry or a due group's gradient norm is NaN or
    infinite, before any optimiser steps. Each check is one read from the device (a host
    synchronisation on a GPU); ``check_finite_every`` spaces them out.

    The interface matches :class:`~torchrl_udac.trainers.UDACStepper` (``steps_done``,
    ``last_output``, ``state_dict()`` with ``"steps_done"`` and ``"optimizers"``), so
    :class:`~torchrl_udac.trainers.OfflineTrainer` trains, checkpoints and resumes it.

    Args:
        loss: a TorchRL loss module.
        groups: ``{name: UpdateGroup}``.

    Keyword Args:
        tau: soft target update rate. Defaults to 0.005.
        target_every: steps between target updates. Defaults to 1.
        clip_grad_norm: clip each group's gradient norm to this value (``None``: no clipping).
        batch_fn: applied to each batch before the loss (e.g. the map of actions to ``[-1, 1]``).
        check_finite_every: steps between two non-finite checks (1: every step, 0: never).
            Defaults to 1.

    Examples:
        >>> from torchrl_udac.baselines import make_td3bc
        >>> algo = make_td3bc(3, 2, hidden=8)
        >>> batch = TensorDict({
        ...     "observation": torch.randn(4, 3), "action": torch.rand(4, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(4, 3), ("next", "reward"): torch.randn(4, 1),
        ...     ("next", "done"): torch.zeros(4, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool)}, [4])
        >>> algo.stepper.due(0), algo.stepper.due(1)
        (['qvalue', 'actor'], ['qvalue'])
        >>> out = algo.stepper.step(None, batch)
        >>> algo.stepper.steps_done, bool(out["loss_qvalue"].isfinite())
        (1, True)
    """

    #: Called with the parameters of the groups due, after the backward pass and before
    #: clipping (``None``: nothing); see :attr:`~torchrl_udac.trainers.UDACStepper.gradient_hook`.
    gradient_hook: Callable[[list[nn.Parameter]], None] | None = None

    def __init__(
        self,
        loss: LossModule,
        groups: Mapping[str, UpdateGroup],
        *,
        tau: float = 0.005,
        target_every: int = 1,
        clip_grad_norm: float | None = None,
        batch_fn: Callable[[TensorDictBase], TensorDictBase] | None = None,
        check_finite_every: int = 1,
    ) -> None:
        self.check_finite_every = _check_every(check_finite_every)
        if not groups:
            raise ValueError("LossStepper needs at least one UpdateGroup.")
        if not 0 < tau <= 1:
            raise ValueError(f"tau must lie in (0, 1], got {tau}.")
        if int(target_every) != target_every or target_every < 1:
            raise ValueError(f"target_every must be a positive integer, got {target_every}.")
        if clip_grad_norm is not None and not clip_grad_norm > 0:
            raise ValueError(f"clip_grad_norm must be positive or None, got {clip_grad_norm}.")
        self.loss = loss
        self.groups = dict(groups)
        self.tau = float(tau)
        self.target_every = int(target_every)
        self.clip_grad_norm = clip_grad_norm
        self.batch_fn = batch_fn
        self.steps_done = 0
        #: The metrics of the latest step.
        self.last_output: TensorDictBase = TensorDict({}, batch_size=[])
        self.optimizers = {name: group.optimizer for name, group in self.groups.items()}
        self.target_updater = SoftUpdate(loss, tau=self.tau)

    def due(self, step: int | None = None) -> list[str]:
        """The groups that step on gradient step ``step`` (default: the next one)."""
        step = self.steps_done if step is None else step
        return [name for name, group in self.groups.items() if step % group.every == 0]

    def step(self, trainer: Any, sub_batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on ``sub_batch``; returns the detached losses and gradient norms."""
        checked = check_due(self.check_finite_every, self.steps_done)
        if checked:
            check_finite(
                dict(self.loss.named_parameters()), step=self.steps_done + 1, what="parameter"
            )
        batch = self.batch_fn(sub_batch) if self.batch_fn is not None else sub_batch
        output = self.loss(batch)
        due = self.due()
        terms: dict[str, torch.Tensor] = {}
        for name in due:
            for key in self.groups[name].loss_keys:
                value = output.get(key, None)
                if value is None:
                    raise KeyError(
                        f"The loss module wrote no {key!r} entry for group {name!r}; it wrote "
                        f"{sorted(output.keys())}."
                    )
                terms[key] = value
        for optimizer in self.optimizers.values():
            optimizer.zero_grad(set_to_none=True)
        torch.stack([t.sum() for t in terms.values()]).sum().backward()
        if self.gradient_hook is not None:
            self.gradient_hook([p for name in due for p in self.groups[name].parameters])
        metrics: dict[str, torch.Tensor] = {}
        for name in due:
            metrics[f"grad_norm_{name}"] = clip_gradients(
                self.groups[name].parameters, self.clip_grad_norm
            ).detach()
        if checked:  # before any optimiser steps
            norms = {f"gradient norm of {name}": metrics[f"grad_norm_{name}"] for name in due}
            check_finite(
                {key: t.detach().sum() for key, t in terms.items()} | norms,
                step=self.steps_done + 1,
                hint="No optimiser stepped on it. Look for extreme values in the batch, or "
                "lower the learning rates or clip the gradients (clip_grad_norm).",
            )
        for name in due:
            self.groups[name].optimizer.step()
        if self.steps_done % self.target_every == 0:
            self.target_updater.step()
        for key, value in output.items():
            if isinstance(value, torch.Tensor) and value.numel() == 1:
                metrics[key] = value.detach().reshape(())
        self.steps_done += 1
        self.last_output = TensorDict(metrics, batch_size=[])
        return self.last_output


def parameters_of(*sources: Any) -> list[nn.Parameter]:
    """The parameters of modules, ``TensorDictParams`` or single tensors, in order, deduplicated.

    Examples:
        >>> lin = nn.Linear(2, 1)
        >>> len(parameters_of(lin, lin.weight))
        2
    """
    seen: set[int] = set()
    out: list[nn.Parameter] = []
    for source in sources:
        if isinstance(source, torch.Tensor):
            items: Sequence[torch.Tensor] = [source]
        elif hasattr(source, "values") and hasattr(source, "flatten_keys"):
            items = list(source.flatten_keys().values())
        else:
            items = list(source.parameters())
        for item in items:
            if id(item) not in seen:
                seen.add(id(item))
                out.append(item)
    return out
