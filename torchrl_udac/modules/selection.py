"""Acting with the best of several candidate actions of a perturbation actor, by a value."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_udac.modules.actor import PerturbationActor
from torchrl_udac.modules.diffusion import sampling_is_deterministic

__all__ = ["ValueSelectingPolicy"]

#: ``value(observation, action, risk_level) -> [...]``: how a candidate action scores.
ActionValue = Callable[[torch.Tensor, torch.Tensor, "torch.Tensor | None"], torch.Tensor]


class ValueSelectingPolicy(TensorDictModuleBase):
    """A :class:`~torchrl_udac.modules.PerturbationActor` that acts with the best of
    ``num_candidates`` actions: candidate 0 is the actor's own action (its behaviour sample, in
    the actor's sampling mode, perturbed); each other candidate perturbs a behaviour sample
    drawn with noise; the policy writes the candidate whose ``value(observation, action,
    risk_level)`` is highest, and the behaviour action it came from. This is BCQ's and
    Diffusion-QL's action selection; for UDAC the value is the critic's distorted expectation
    at fixed levels, :meth:`~torchrl_udac.objectives.DistortedActorLoss.selection_value`
    (:func:`~torchrl_udac.trainers.make_udac`'s policy with ``action_candidates > 1``).

    It changes how the trained networks act, not how they train: with ``num_candidates = 1``
    it acts exactly as the actor. As a ``TensorDictModule`` it reads ``observation`` and writes
    ``action`` and ``behavior_action``, for ``env.rollout(policy=...)``.

    Args:
        actor (PerturbationActor): the actor whose actions are the candidates.
        value (callable): ``value(observation, action, risk_level)`` ``[...]`` for
            observations and actions ``[..., dim]`` (``risk_level`` ``[..., 1]``, ``None``
            for an actor without a risk range).
        num_candidates (int): the number of candidates, at least 1.

    Keyword Args:
        level (float, optional): the risk level of a risk-conditioned actor (use
            :meth:`at_level`, which checks it); ``None`` acts at the input's ``"risk_level"``
            entry, else at the range's default, as the actor does.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_udac.modules import DiffusionBehaviorModel, NoisePredictor
        >>> behavior = DiffusionBehaviorModel(
        ...     3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)))
        >>> actor = PerturbationActor(behavior, lam=0.25)
        >>> leftmost = ValueSelectingPolicy(actor, lambda s, a, level: -a[..., 0], 16)
        >>> td = leftmost(TensorDict({"observation": torch.randn(5, 3)}, batch_size=[5]))
        >>> td["action"].shape, td["behavior_action"].shape
        (torch.Size([5, 2]), torch.Size([5, 2]))
    """

    def __init__(
        self,
        actor: PerturbationActor,
        value: ActionValue,
        num_candidates: int,
        *,
        level: float | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(actor, PerturbationActor):
            raise TypeError(
                f"ValueSelectingPolicy chooses among a PerturbationActor's actions, got "
                f"{type(actor).__name__}."
            )
        if isinstance(num_candidates, bool) or int(num_candidates) != num_candidates:
            raise ValueError(f"num_candidates must be an integer, got {num_candidates!r}.")
        if num_candidates < 1:
            raise ValueError(
                f"num_candidates must be at least 1 (1: the actor's own action), got "
                f"{num_candidates}."
            )
        self.actor = actor
        self.value = value
        self.num_candidates = int(num_candidates)
        self.level = None if level is None else float(level)
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)

    def at_level(self, level: float) -> ValueSelectingPolicy:
        """The same selection at one risk ``level`` of a risk-conditioned actor's range (a
        level outside the range, or an actor without one, is refused)."""
        checked = self.actor.at_level(level).level
        return ValueSelectingPolicy(self.actor, self.value, self.num_candidates, level=checked)

    def candidates(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``(actions, behaviour actions, levels)``: the candidates ``[..., n, dim]`` of the
        input's observations ``[..., obs_dim]`` and the levels ``[..., n, 1]`` they act at
        (``None`` without a risk range)."""
        actor, n = self.actor, self.num_candidates
        observation = tensordict.get(self.in_keys[0])
        own = actor.sample_behavior(
            observation, deterministic=sampling_is_deterministic(actor.sampling)
        )
        repeated = observation.unsqueeze(-2).expand(*observation.shape[:-1], n, -1)
        noisy = actor.sample_behavior(repeated[..., 1:, :], deterministic=False)
        beta = torch.cat([own.unsqueeze(-2), noisy], dim=-2)
        levels = actor.acting_levels(tensordict, observation, self.level)
        if levels is not None:
            levels = levels.unsqueeze(-2).expand(*observation.shape[:-1], n, 1)
        return actor.perturb(repeated, beta, levels), beta, levels

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.num_candidates == 1:
            return self.actor.act(tensordict, self.level)
        observation = tensordict.get(self.in_keys[0])
        with torch.no_grad():
            actions, beta, levels = self.candidates(tensordict)
            repeated = observation.unsqueeze(-2).expand(*actions.shape[:-1], -1)
            best = self.value(repeated, actions, levels).argmax(dim=-1, keepdim=True)
            index = best.unsqueeze(-1).expand(*best.shape, actions.shape[-1])
        tensordict.set(self.out_keys[0], actions.gather(-2, index).squeeze(-2))
        tensordict.set(self.out_keys[1], beta.gather(-2, index).squeeze(-2))
        return tensordict

    def extra_repr(self) -> str:
        level = "" if self.level is None else f", level={self.level}"
        return f"num_candidates={self.num_candidates}{level}"
