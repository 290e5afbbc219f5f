"""What every method's builder returns: the policy, the loss module and its gradient step."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import LossModule
from torchrl.trainers.trainers import OptimizationStepper

__all__ = ["OfflineAlgorithm", "as_bounds", "builder_config", "hidden_sizes"]


@dataclass
class OfflineAlgorithm:
    """An offline method ready for :class:`~torchrl_udac.trainers.OfflineTrainer`.

    Attributes:
        name: the method's name in tables (e.g. ``"IQL"``).
        policy: the evaluation policy, acting in the environment's action box.
        loss: the TorchRL loss module (networks and target networks; what checkpoints hold).
        stepper: its gradient step (a :class:`~torchrl_udac.baselines.LossStepper`, or UDAC's
            :class:`~torchrl_udac.trainers.UDACStepper`).
        config: the builder's arguments, plain types (to rebuild the method from a checkpoint).
    """

    name: str
    policy: TensorDictModuleBase
    loss: LossModule
    stepper: OptimizationStepper
    config: dict[str, Any] = field(default_factory=dict)

    def trainer_kwargs(self) -> dict[str, Any]:
        """``loss``, ``stepper`` and ``policy`` keyword arguments of ``OfflineTrainer``."""
        return {"loss": self.loss, "stepper": self.stepper, "policy": self.policy}


def as_bounds(
    action_dim: int,
    low: float | Sequence[float] | torch.Tensor,
    high: float | Sequence[float] | torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The action bounds as float32 tensors of shape ``[action_dim]``.

    Examples:
        >>> as_bounds(2, -0.1, 0.1)
        (tensor([-0.1000, -0.1000]), tensor([0.1000, 0.1000]))
    """
    low_t = torch.as_tensor(low, dtype=torch.float32).expand(action_dim).clone()
    high_t = torch.as_tensor(high, dtype=torch.float32).expand(action_dim).clone()
    if not bool((high_t > low_t).all()):
        raise ValueError(
            f"every action upper bound must exceed its lower bound, got {low_t.tolist()} and "
            f"{high_t.tolist()}."
        )
    return low_t, high_t


def hidden_sizes(hidden: int, num_layers: int) -> tuple[int, ...]:
    """``num_layers`` hidden layers of ``hidden`` units.

    Examples:
        >>> hidden_sizes(256, 2)
        (256, 256)
    """
    if hidden < 1 or num_layers < 1:
        raise ValueError(
            f"hidden and num_layers must be positive, got hidden={hidden}, num_layers={num_layers}."
        )
    return (int(hidden),) * int(num_layers)


#: The arguments of every builder that describe the data, not the method.
_DATA_ARGUMENTS = ("observation_dim", "action_dim", "action_low", "action_high")


def builder_config(arguments: dict[str, Any], **converted: Any) -> dict[str, Any]:
    """A builder's :attr:`OfflineAlgorithm.config`: its keyword ``arguments`` (its
    ``locals()`` on entry) less those describing the data, with ``converted`` values replacing
    their entries.

    Examples:
        >>> builder_config({"observation_dim": 4, "action_dim": 2, "hidden": 8, "delay": 2.0},
        ...                delay=2)
        {'hidden': 8, 'delay': 2}
    """
    config = {key: value for key, value in arguments.items() if key not in _DATA_ARGUMENTS}
    return {**config, **converted}
