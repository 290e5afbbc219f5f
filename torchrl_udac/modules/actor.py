"""UDAC's policy: a diffusion behaviour sample plus a learned, bounded perturbation."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_udac.distortions import RiskRange
from torchrl_udac.modules.diffusion import DiffusionBehaviorModel, sampling_is_deterministic
from torchrl_udac.modules.mlp import make_mlp

if TYPE_CHECKING:
    from torchrl_udac.modules.selection import ValueSelectingPolicy

__all__ = ["FixedRiskPolicy", "PerturbationActor", "at_risk_level"]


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

    **Risk-conditioned actor.** With a ``risk_range`` (a
    :class:`~torchrl_udac.distortions.RiskRange`, e.g. ``make_risk_range("cvar", alpha=(0.05,
    1.0))``), ``xi`` also sees the risk level: ``xi(s, beta, f(level))`` with ``f`` the range's
    :meth:`~torchrl_udac.distortions.RiskRange.feature` (the level's position in the range, in
    ``[-1, 1]``), so one network holds the policy of every level of the range. The losses draw
    each sample's level from the range (:meth:`sample_risk_levels`). :meth:`at_level` fixes a
    level for rollouts; :meth:`forward` acts at the level of the input's ``"risk_level"``
    entry when it has one, else at the range's
    :attr:`~torchrl_udac.distortions.RiskRange.default`. Without a range (the default) the
    actor is UDAC's, with no level anywhere.

    Args:
        behavior (DiffusionBehaviorModel): the behaviour model (its bounds are the action bounds).

    Keyword Args:
        lam (float): ``lambda`` in ``[0, 1]``. Defaults to 0.25.
        perturbation (nn.Module, optional): ``xi``, mapping ``[s, beta]`` to ``action_dim`` values;
            defaults to an MLP with three hidden layers of 256 and Mish.
        sampling (str): ``"auto"`` (default: TorchRL's exploration type decides), ``"stochastic"``
            or ``"deterministic"`` behaviour sampling in :meth:`forward`.
        risk_range (RiskRange, optional): the risk levels of a risk-conditioned actor (then
            the default ``xi`` maps ``[s, beta, f(level)]``). Defaults to ``None`` (none).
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

        One actor for every CVaR level in ``[0.05, 1]``, fixed at 0.1 for a rollout:

        >>> from torchrl_udac.distortions import make_risk_range
        >>> conditioned = PerturbationActor(
        ...     behavior, risk_range=make_risk_range("cvar", alpha=(0.05, 1.0)))
        >>> policy = conditioned.at_level(0.1)
        >>> policy(TensorDict({"observation": torch.randn(4, 3)}, batch_size=[4]))["action"].shape
        torch.Size([4, 2])
        >>> conditioned.at_level(0.01)
        Traceback (most recent call last):
            ...
        ValueError: Risk level alpha=0.01 lies outside the range [0.05, 1.0] this cvar actor was trained on; choose a level in it.
    """

    #: The input entry :meth:`forward` reads a risk-conditioned actor's level from.
    risk_level_key: NestedKey = "risk_level"

    def __init__(
        self,
        behavior: DiffusionBehaviorModel,
        *,
        lam: float = 0.25,
        perturbation: nn.Module | None = None,
        sampling: str = "auto",
        risk_range: RiskRange | None = None,
        in_keys: Sequence[NestedKey] = ("observation",),
        out_keys: Sequence[NestedKey] = ("action", "behavior_action"),
    ) -> None:
        super().__init__()
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"lam (the perturbation scale lambda) must lie in [0, 1], got {lam}.")
        sampling_is_deterministic(sampling)  # validates
        if len(out_keys) != 2:
            raise ValueError("out_keys must name the action and the behaviour action.")
        if risk_range is not None and not isinstance(risk_range, RiskRange):
            raise TypeError(
                "risk_range must be a RiskRange (make_risk_range('cvar', alpha=(0.05, 1.0))), "
                f"got {type(risk_range).__name__}."
            )
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)
        self.behavior = behavior
        obs_dim, act_dim = behavior.observation_dim, behavior.action_dim
        self.risk_range = risk_range
        extra = 0 if risk_range is None else 1
        self.perturbation = perturbation or make_mlp(obs_dim + act_dim + extra, act_dim)
        self.lam = float(lam)
        self.sampling = sampling

    @property
    def risk_conditioned(self) -> bool:
        """Whether ``xi`` takes a risk level as an input (the actor has a ``risk_range``)."""
        return self.risk_range is not None

    def sample_risk_levels(
        self, batch: torch.Size, *, device=None, dtype=None
    ) -> torch.Tensor | None:
        """One level per sample, ``[..., 1]``, drawn from the range (``None`` for an actor
        without one): what the losses train each sample at."""
        if self.risk_range is None:
            return None
        return self.risk_range.sample((*batch, 1), device=device, dtype=dtype)

    def at_level(self, level: float) -> FixedRiskPolicy:
        """The policy at one risk ``level`` of the range (a TorchRL module for
        ``env.rollout(policy=...)``), sharing this actor's networks; a level outside the range
        is refused."""
        if self.risk_range is None:
            raise ValueError(
                "This actor was trained at one risk level and takes none; build it with a "
                "risk_range (make_udac(distortion_params={'alpha': (0.05, 1.0)})) to choose "
                "the level at deployment."
            )
        return FixedRiskPolicy(self, self.risk_range.check(level))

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
        self,
        observation: torch.Tensor,
        behavior_action: torch.Tensor,
        level: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``xi(s, beta)`` (``xi(s, beta, f(level))`` for a risk-conditioned actor, with
        ``level`` ``[..., 1]``): the perturbation network's output, before the ``tanh``."""
        if self.risk_range is None:
            if level is not None:
                raise ValueError(
                    "This actor takes no risk level (it has no risk_range); call it without one."
                )
            return self.perturbation(torch.cat([observation, behavior_action], dim=-1))
        if level is None:
            raise ValueError(
                f"This actor is risk-conditioned ({self.risk_range.param} in "
                f"[{self.risk_range.low}, {self.risk_range.high}]) and needs a level [..., 1]."
            )
        feature = self.risk_range.feature(level).to(observation.dtype)
        feature = feature.expand(*observation.shape[:-1], 1)
        return self.perturbation(torch.cat([observation, behavior_action, feature], dim=-1))

    def direction(
        self,
        observation: torch.Tensor,
        behavior_action: torch.Tensor,
        level: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``tanh(xi(s, beta))`` in ``[-1, 1]``: the perturbation as a share of its bound."""
        return torch.tanh(self.preactivation(observation, behavior_action, level))

    @property
    def bound(self) -> torch.Tensor:
        """``lambda a_max`` per action dimension: the largest move away from ``beta``."""
        return self.lam * 0.5 * (self.behavior.action_high - self.behavior.action_low)

    def shift(self, behavior_action: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """``clip(beta + lambda a_max direction)`` for a ``direction`` in ``[-1, 1]``."""
        low, high = self.behavior.action_low, self.behavior.action_high
        return torch.maximum(torch.minimum(behavior_action + self.bound * direction, high), low)

    def perturb(
        self,
        observation: torch.Tensor,
        behavior_action: torch.Tensor,
        level: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``clip(beta + lambda a_max tanh(xi(s, beta)))`` (at ``level`` for a risk-conditioned
        actor)."""
        return self.shift(behavior_action, self.direction(observation, behavior_action, level))

    def act(self, tensordict: TensorDictBase, level: float | None = None) -> TensorDictBase:
        """Writes the action and the behaviour action of ``tensordict``'s observation (at
        ``level``, for a risk-conditioned actor: else the input's ``"risk_level"`` entry, else
        the range's default)."""
        observation = tensordict.get(self.in_keys[0])
        beta = self.sample_behavior(
            observation, deterministic=sampling_is_deterministic(self.sampling)
        )
        levels = self.acting_levels(tensordict, observation, level)
        tensordict.set(self.out_keys[0], self.perturb(observation, beta, levels))
        tensordict.set(self.out_keys[1], beta)
        return tensordict

    def acting_levels(
        self, tensordict: TensorDictBase, observation: torch.Tensor, level: float | None = None
    ) -> torch.Tensor | None:
        """The levels ``[..., 1]`` :meth:`act` acts at (``None`` for an actor without a range):
        ``level`` when given, else the input's ``"risk_level"`` entry, else the range's
        default."""
        if self.risk_range is None:
            return None
        given = None if level is not None else tensordict.get(self.risk_level_key, None)
        if given is None:
            level = self.risk_range.default if level is None else level
            return torch.full_like(observation[..., :1], level)
        # not checked against the range here: that would synchronise a device
        return given.to(observation.dtype).reshape(*observation.shape[:-1], 1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.act(tensordict)


class FixedRiskPolicy(TensorDictModuleBase):
    """A risk-conditioned :class:`PerturbationActor` fixed at one risk level: a TorchRL policy
    (reads ``observation``, writes ``action`` and ``behavior_action``) that shares the actor's
    networks. Built by :meth:`PerturbationActor.at_level`, which checks the level.

    Args:
        actor (PerturbationActor): the risk-conditioned actor.
        level (float): the risk level (e.g. CVaR's ``alpha``).
    """

    def __init__(self, actor: PerturbationActor, level: float) -> None:
        super().__init__()
        self.actor = actor
        self.level = float(level)
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.actor.act(tensordict, self.level)

    def extra_repr(self) -> str:
        return f"level={self.level}"


def at_risk_level(
    policy: TensorDictModuleBase, level: float
) -> FixedRiskPolicy | ValueSelectingPolicy:
    """``policy`` fixed at the risk ``level`` (:meth:`PerturbationActor.at_level`, or
    :meth:`~torchrl_udac.modules.ValueSelectingPolicy.at_level` for a policy that selects among
    the actor's candidate actions), or a clear
    error when ``policy`` is no risk-conditioned actor or ``level`` lies outside its range.

    Examples:
        >>> from torch import nn
        >>> at_risk_level(nn.Linear(2, 2), 0.1)
        Traceback (most recent call last):
            ...
        ValueError: A risk level applies to a risk-conditioned UDAC actor (trained with a range of levels, e.g. distortion_params={'alpha': (0.05, 1.0)}); this policy is a Linear.
    """
    from torchrl_udac.modules.selection import ValueSelectingPolicy  # it builds on the actor

    if not isinstance(policy, (PerturbationActor, ValueSelectingPolicy)):
        raise ValueError(
            "A risk level applies to a risk-conditioned UDAC actor (trained with a range of "
            "levels, e.g. distortion_params={'alpha': (0.05, 1.0)}); this policy is a "
            f"{type(policy).__name__}."
        )
    return policy.at_level(level)
