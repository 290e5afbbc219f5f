"""UDAC's policy: a diffusion behaviour sample plus a learned, bounded perturbation."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_udac.modules.diffusion import DiffusionBehaviorModel, sampling_is_deterministic
from torchrl_udac.modules.mlp import make_mlp

__all__ = ["PerturbationActor"]


class PerturbationActor(TensorDictModuleBase):
    """``pi(s) = clip(beta + lambda a_max tanh(xi(s, beta)), a_low, a_high)``, ``beta ~ d(. | s)``.

    The behaviour action ``beta`` comes from the diffusion model ``behavior`` (sampled without
    gradient by default); the perturbation network ``xi`` (``perturbation``) sees the state and
    ``beta``. ``a_max`` is the half-range ``(a_high - a_low) / 2`` of each action dimension (the
    usual ``max_action`` for symmetric bounds). ``lam = 0`` imitates the behaviour model,
    ``lam = 1`` lets the perturbation reach any action.

    As a ``TensorDictModule`` it reads ``observation`` and writes ``action`` and ``behavior_action``.
    The losses call :meth:`sample_behavior` and :meth:`perturb` directly, so that their sampling does
    not depend on TorchRL's exploration type (under which losses run deterministically).

    Args:
        behavior (DiffusionBehaviorModel): the behaviour model (its bounds are the action bounds).

    Keyword Args:
        lam (float): ``lambda`` in ``[0, 1]``. Defaults to 0.25.
        perturbation (nn.Module, optional): ``xi``, mapping ``[s, beta]`` to ``action_dim`` values;
            defaults to an MLP with three hidden layers of 256 and Mish.
        sampling (str): ``"auto"`` (default: TorchRL's exploration type decides), ``"stochastic"``
            or ``"deterministic"`` behaviour sampling in :meth:`forward`.
        in_keys: Defaults to ``["observation"]``.
        out_keys: Defaults to ``["action", "behavior_action"]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_udac.modules import DiffusionBehaviorModel, NoisePredictor
        >>> behavior = DiffusionBehaviorModel(
        ...     3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)))
        >>> actor = PerturbationActor(behavior, lam=0.25)
        >>> td = actor(TensorDict({"observation": torch.randn(4, 3)}, batch_size=[4]))
        >>> td["action"].shape, bool(((td["action"] - td["behavior_action"]).abs() <= 0.25).all())
        (torch.Size([4, 2]), True)
        >>> actor.bound  # lambda a_max: 0.25 of the half-range 1 of the default bounds [-1, 1]
        tensor([0.2500, 0.2500])
    """

    def __init__(
        self,
        behavior: DiffusionBehaviorModel,
        *,
        lam: float = 0.25,
        perturbation: nn.Module | None = None,
        sampling: str = "auto",
        in_keys: Sequence[NestedKey] = ("observation",),
        out_keys: Sequence[NestedKey] = ("action", "behavior_action"),
    ) -> None:
        super().__init__()
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"lam (the perturbation scale lambda) must lie in [0, 1], got {lam}.")
        sampling_is_deterministic(sampling)  # validates
        if len(out_keys) != 2:
            raise ValueError("out_keys must name the action and the behaviour action.")
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)
        self.behavior = behavior
        obs_dim, act_dim = behavior.observation_dim, behavior.action_dim
        self.perturbation = perturbation or make_mlp(obs_dim + act_dim, act_dim)
        self.lam = float(lam)
        self.sampling = sampling

    def sample_behavior(
        self,
        observation: torch.Tensor,
        *,
        deterministic: bool = False,
        grad: bool = False,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """``beta ~ d(. | s)``; without gradient unless ``grad=True``."""
        return self.behavior.sample(
            observation, deterministic=deterministic, grad=grad, generator=generator
        )

    def preactivation(
        self, observation: torch.Tensor, behavior_action: torch.Tensor
    ) -> torch.Tensor:
        """``xi(s, beta)``: the perturbation network's output, before the ``tanh``."""
        return self.perturbation(torch.cat([observation, behavior_action], dim=-1))

    def direction(self, observation: torch.Tensor, behavior_action: torch.Tensor) -> torch.Tensor:
        """``tanh(xi(s, beta))`` in ``[-1, 1]``: the perturbation as a share of its bound."""
        return torch.tanh(self.preactivation(observation, behavior_action))

    @property
    def bound(self) -> torch.Tensor:
        """``lambda a_max`` per action dimension: the largest move away from ``beta``."""
        return self.lam * 0.5 * (self.behavior.action_high - self.behavior.action_low)

    def shift(self, behavior_action: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """``clip(beta + lambda a_max direction)`` for a ``direction`` in ``[-1, 1]``."""
        low, high = self.behavior.action_low, self.behavior.action_high
        return torch.maximum(torch.minimum(behavior_action + self.bound * direction, high), low)

    def perturb(self, observation: torch.Tensor, behavior_action: torch.Tensor) -> torch.Tensor:
        """``clip(beta + lambda a_max tanh(xi(s, beta)))``."""
        return self.shift(behavior_action, self.direction(observation, behavior_action))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.in_keys[0])
        beta = self.sample_behavior(
            observation, deterministic=sampling_is_deterministic(self.sampling)
        )
        tensordict.set(self.out_keys[0], self.perturb(observation, beta))
        tensordict.set(self.out_keys[1], beta)
        return tensordict
