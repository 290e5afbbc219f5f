"""One place that assembles UDAC's networks and its loss module."""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import torch

from torchrl_udac.distortions import Distortion, RiskRange, distortion_or_range
from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    GuidanceClassifier,
    NoisePredictor,
    PerturbationActor,
    ValueSelectingPolicy,
    make_quantile_critic,
)
from torchrl_udac.modules.mlp import make_mlp
from torchrl_udac.objectives import UDACLoss
from torchrl_udac.objectives.actor import check_risk_range_estimator
from torchrl_udac.trainers.stepper import UDACStepper

if TYPE_CHECKING:
    from torchrl_udac.baselines.algorithm import OfflineAlgorithm

__all__ = ["build_udac", "check_udac_distortion", "make_udac", "udac_policy"]


def check_udac_distortion(
    distortion: str, distortion_params: dict | None, estimator: str = "sample"
) -> Distortion | RiskRange:
    """The distortion :func:`make_udac` builds from these arguments (the distortion's own
    defaults, e.g. CVaR's ``alpha`` 0.1, when no parameters are given), or the
    :class:`~torchrl_udac.distortions.RiskRange` of a risk-conditioned actor when a parameter is
    a range; a clear error for anything it cannot build, before any network is.

    Examples:
        >>> check_udac_distortion("cvar", None)
        CVaR(alpha=0.1)
        >>> check_udac_distortion("cvar", {"alpha": [0.05, 1.0]}, "weights")
        Traceback (most recent call last):
            ...
        ValueError: estimator='weights' uses one level's fixed quantile weights and cannot train a range of levels (alpha in [0.05, 1.0]); use estimator='sample', or one level.
    """
    described = distortion_or_range(distortion, distortion_params)
    if isinstance(described, RiskRange):
        check_risk_range_estimator(described, estimator)
    return described


def make_udac(
    observation_dim: int,
    action_dim: int,
    action_low: float | Sequence[float] | torch.Tensor = -1.0,
    action_high: float | Sequence[float] | torch.Tensor = 1.0,
    *,
    lam: float = 0.25,
    num_steps: int = 5,
    schedule: str = "vp",
    hidden: int = 256,
    num_layers: int = 3,
    critic_hidden: int | None = 64,
    guidance_scale: float = 0.0,
    guidance_class: int = 1,
    num_classes: int | None = 2,
    **loss_kwargs: Any,
) -> tuple[PerturbationActor, torch.nn.Module, UDACLoss]:
    """Builds UDAC's actor, twin quantile critic and :class:`~torchrl_udac.objectives.UDACLoss`.

    The actor is a :class:`~torchrl_udac.modules.PerturbationActor` over a
    :class:`~torchrl_udac.modules.DiffusionBehaviorModel` (with a
    :class:`~torchrl_udac.modules.GuidanceClassifier` unless ``num_classes`` is ``None``); the
    critic is :func:`~torchrl_udac.modules.make_quantile_critic` with two members. Every network
    has ``num_layers`` hidden layers with Mish: ``hidden`` units (the paper's 256) for the
    behaviour model, the classifier and the perturbation network, ``critic_hidden`` units (the
    64 of the paper's critic paragraph) for the critic, which splits its layers between the
    state-action features and the head after the quantile merge. The critic's head runs once
    per (sample, quantile level) pair, ``N + K = 64`` times per sample in the critic loss, so
    its width sets most of an update's cost.

    Args:
        observation_dim: size of the observation.
        action_dim: size of the action.
        action_low: lower action bound(s). Defaults to -1.
        action_high: upper action bound(s). Defaults to 1.

    Keyword Args:
        lam: perturbation scale ``lambda`` in ``[0, 1]``. Defaults to 0.25.
        num_steps: diffusion steps. Defaults to 5.
        schedule: ``"vp"``, ``"linear"`` or ``"cosine"``. Defaults to ``"vp"``.
        hidden: width of the behaviour, classifier and perturbation networks' hidden layers.
            Defaults to 256.
        num_layers: number of hidden layers (at least 2). Defaults to 3.
        critic_hidden: width of the critic's hidden layers (``None``: ``hidden``). Defaults
            to 64.
        guidance_scale: classifier guidance scale ``w`` (0 disables guidance). Defaults to 0.
        guidance_class: the wanted class ``y*``. Defaults to 1.
        num_classes: classes of the guidance classifier; ``None`` builds no classifier.
            Defaults to 2.
        **loss_kwargs: the keyword arguments of :class:`~torchrl_udac.objectives.UDACLoss`,
            passed through with its defaults: ``distortion`` (``"cvar"``, ``"wang"``,
            ``"cpw"``, ``"pow"``, ``"neutral"``; ``"cvar"`` by default) and
            ``distortion_params`` (``None``: the distortion's defaults, e.g. CVaR's
            ``alpha = 0.1``; a range ``(low, high)`` instead of a number, e.g.
            ``{"alpha": (0.05, 1.0)}``, builds a risk-conditioned actor: ``actor.at_level(0.1)``
            then gives the policy at one level of the range); ``num_tau_samples``, ``estimator``, ``critic_reduction``,
            ``behavior_grad``, ``perturbation_penalty`` (see
            :class:`~torchrl_udac.objectives.DistortedActorLoss`); ``num_quantiles``,
            ``num_target_quantiles``, ``kappa``, ``gamma``, ``conservative_weight`` (0, as
            published), ``num_conservative_actions``, ``num_policy_actions``,
            ``num_conservative_quantiles``, ``conservative_temperature`` (see
            :class:`~torchrl_udac.objectives.QuantileCriticLoss`).

    Returns:
        ``(actor, critic, loss)``.

    Examples:
        >>> actor, critic, loss = make_udac(4, 2, -0.1, 0.1, hidden=16, num_steps=3)
        >>> type(loss).__name__, actor.lam, actor.behavior.num_steps
        ('UDACLoss', 0.25, 3)
        >>> loss.actor_objective.distortion
        CVaR(alpha=0.1)
        >>> _, _, loss = make_udac(4, 2, hidden=8, kappa=2.0, conservative_temperature=0.5)
        >>> loss.critic_loss.kappa, loss.critic_loss.conservative_temperature
        (2.0, 0.5)
        >>> actor, critic, loss = make_udac(
        ...     4, 2, hidden=16, num_steps=3, distortion_params={"alpha": (0.05, 1.0)})
        >>> actor.risk_range.low, actor.risk_range.high, actor.at_level(0.5).level
        (0.05, 1.0, 0.5)
    """
    if observation_dim < 1 or action_dim < 1:
        raise ValueError(
            f"observation_dim and action_dim must be positive, got {observation_dim} and "
            f"{action_dim}."
        )
    if hidden < 1 or num_layers < 2 or (critic_hidden is not None and critic_hidden < 1):
        raise ValueError(
            "hidden and critic_hidden must be >= 1 and num_layers >= 2, got "
            f"hidden={hidden}, critic_hidden={critic_hidden}, num_layers={num_layers}."
        )
    described = check_udac_distortion(
        loss_kwargs.get("distortion", "cvar"),
        loss_kwargs.get("distortion_params"),
        loss_kwargs.get("estimator", "sample"),
    )
    sizes = (hidden,) * num_layers
    actor = _make_actor(
        observation_dim,
        action_dim,
        action_low,
        action_high,
        sizes,
        lam=lam,
        num_steps=num_steps,
        schedule=schedule,
        num_classes=num_classes,
        guidance_scale=guidance_scale,
        guidance_class=guidance_class,
        risk_range=described if isinstance(described, RiskRange) else None,
    )
    critic_sizes = sizes if critic_hidden is None else (critic_hidden,) * num_layers
    critic = make_quantile_critic(
        observation_dim,
        action_dim,
        feature_sizes=critic_sizes[: num_layers - 1],
        head_sizes=critic_sizes[num_layers - 1 :],
    )
    loss = UDACLoss(actor, critic, **loss_kwargs)
    return actor, critic, loss


def _make_actor(
    observation_dim: int,
    action_dim: int,
    action_low: float | Sequence[float] | torch.Tensor,
    action_high: float | Sequence[float] | torch.Tensor,
    sizes: tuple[int, ...],
    *,
    lam: float,
    num_steps: int,
    schedule: str,
    num_classes: int | None,
    guidance_scale: float,
    guidance_class: int,
    risk_range: RiskRange | None = None,
) -> PerturbationActor:
    """UDAC's actor (see :func:`make_udac`): the perturbation network over the diffusion
    behaviour model and its guidance classifier, built in this order."""
    classifier = (
        None
        if num_classes is None
        else GuidanceClassifier(
            observation_dim, action_dim, num_classes=num_classes, hidden_sizes=sizes
        )
    )
    behavior = DiffusionBehaviorModel(
        observation_dim,
        action_dim,
        action_low=torch.as_tensor(action_low, dtype=torch.float32),
        action_high=torch.as_tensor(action_high, dtype=torch.float32),
        num_steps=num_steps,
        schedule=schedule,
        noise_predictor=NoisePredictor(observation_dim, action_dim, hidden_sizes=sizes),
        classifier=classifier,
        guidance_scale=guidance_scale,
        guidance_class=guidance_class,
    )
    return PerturbationActor(
        behavior,
        lam=lam,
        perturbation=make_mlp(
            observation_dim + action_dim + (risk_range is not None), action_dim, sizes
        ),
        risk_range=risk_range,
    )


#: The keyword arguments of :func:`build_udac` that go to UDAC's gradient step.
_STEP_ARGUMENTS = frozenset(inspect.signature(UDACStepper).parameters) - {"loss"}


def build_udac(
    observation_dim: int,
    action_dim: int,
    action_low: float | Sequence[float] | torch.Tensor = -1.0,
    action_high: float | Sequence[float] | torch.Tensor = 1.0,
    **kwargs: Any,
) -> OfflineAlgorithm:
    """UDAC as the same kind of bundle as the baselines' builders return: the policy, the loss
    module, its gradient step and the builder's arguments.

    Each keyword argument goes to the one that takes it, with that one's default: the gradient
    step, a :class:`~torchrl_udac.trainers.UDACStepper` (``critic_lr``, ``behavior_lr``,
    ``actor_lr``, ``tau``, ``clip_grad_norm``, ``classifier_pretrain_steps``,
    ``actor_warmup_steps``, ``check_finite_every``), the policy, :func:`udac_policy`
    (``action_candidates``, default 1: the actor itself), or the networks and the loss,
    :func:`make_udac` (every other one).

    Returns:
        An :class:`~torchrl_udac.baselines.OfflineAlgorithm` named ``"UDAC"``, whose ``config``
        holds its keyword arguments but the gradient step's (what rebuilds the policy and the
        networks from a checkpoint).

    Examples:
        >>> algorithm = build_udac(4, 2, -0.1, 0.1, hidden=8, num_steps=2, actor_lr=3e-4)
        >>> algorithm.name, type(algorithm.stepper).__name__, algorithm.config
        ('UDAC', 'UDACStepper', {'hidden': 8, 'num_steps': 2})
        >>> algorithm.policy is algorithm.loss.actor_network
        True
    """
    from torchrl_udac.baselines.algorithm import OfflineAlgorithm

    step = {name: kwargs.pop(name) for name in list(kwargs) if name in _STEP_ARGUMENTS}
    network_kwargs = {k: v for k, v in kwargs.items() if k != "action_candidates"}
    actor, _, loss = make_udac(
        observation_dim, action_dim, action_low, action_high, **network_kwargs
    )
    policy = udac_policy(actor, loss, kwargs.get("action_candidates", 1))
    return OfflineAlgorithm("UDAC", policy, loss, UDACStepper(loss, **step), kwargs)


def udac_policy(
    actor: PerturbationActor, loss: UDACLoss, action_candidates: int = 1
) -> PerturbationActor | ValueSelectingPolicy:
    """UDAC's policy: the ``actor`` itself (``action_candidates = 1``, as published), or a
    :class:`~torchrl_udac.modules.ValueSelectingPolicy` that acts with the best of
    ``action_candidates`` of the actor's actions by the critic's distorted value
    (:meth:`~torchrl_udac.objectives.DistortedActorLoss.selection_value` of ``loss``). The
    choice changes how the trained networks act, not how they train.

    Examples:
        >>> actor, _, loss = make_udac(4, 2, hidden=8, num_steps=2)
        >>> udac_policy(actor, loss) is actor
        True
        >>> policy = udac_policy(actor, loss, 10)
        >>> type(policy).__name__, policy.num_candidates, policy.actor is actor
        ('ValueSelectingPolicy', 10, True)
    """
    if action_candidates == 1:
        return actor
    return ValueSelectingPolicy(actor, loss.actor_objective.selection_value, action_candidates)
