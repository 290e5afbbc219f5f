"""Distorted-expectation actor loss of UDAC's perturbation network."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, _cache_values

from torchrl_udac.distortions import (
    DistortionLike,
    RiskRange,
    distortion_or_range,
    fixed_quantile_weights,
)
from torchrl_udac.modules.actor import PerturbationActor
from torchrl_udac.objectives._common import (
    CarriesItsNetworks,
    TorchRLConventions,
    check_reduction,
    evaluate_quantiles,
    get_key,
)

__all__ = ["DistortedActorLoss"]

_ESTIMATORS = ("sample", "weights")
_CRITIC_REDUCTIONS = ("min", "first")


def check_risk_range_estimator(risk_range: RiskRange, estimator: str) -> None:
    """Refuses the fixed-quantile estimator for a range of risk levels."""
    if estimator == "weights":
        raise ValueError(
            "estimator='weights' uses one level's fixed quantile weights and cannot train a "
            f"range of levels ({risk_range.param} in [{risk_range.low}, {risk_range.high}]); "
            "use estimator='sample', or one level."
        )


def check_risk_ranges(risk_range: RiskRange, actor: PerturbationActor, estimator: str) -> None:
    """Refuses a loss's range of risk levels that its actor or estimator cannot train."""
    check_risk_range_estimator(risk_range, estimator)
    if actor.risk_range != risk_range:
        raise ValueError(
            f"The loss trains the risk levels {risk_range}, but the actor was built with "
            f"risk_range={actor.risk_range}; build the actor with "
            f"PerturbationActor(..., risk_range=make_risk_range({risk_range.name!r}, "
            f"{risk_range.param}=({risk_range.low}, {risk_range.high}))), as make_udac does."
        )


class DistortedActorLoss(CarriesItsNetworks, TorchRLConventions, LossModule):
    """``-E_s[ D(Z(s, pi(s))) ]`` for a distortion risk measure ``D`` (UDAC, Chen et al.).

    From "Diffusion Policies for Risk-Averse Behavior Modeling in Offline Reinforcement Learning"
    (https://arxiv.org/abs/2403.17646). ``pi(s)`` perturbs a fresh behaviour sample at ``s``; ``D`` is
    estimated either by sampling (``estimator="sample"``, IQN's convention: ``tau = g(u)``,
    ``u ~ U(0, 1)``, average of ``Z(s, pi(s); tau)``) or on a fixed grid of quantile levels weighted
    by the distortion's density (``estimator="weights"``). The quantiles are the element-wise
    minimum over the critics (or the first critic's). Gradients flow into the perturbation network
    only: the critic parameters are detached and the behaviour sample is drawn without gradient
    unless ``behavior_grad=True`` (Diffusion-QL style, then the actor loss also trains the
    diffusion model).

    ``perturbation_penalty = c > 0`` adds ``c * mean(xi(s, beta)^2)`` on the perturbation
    network's pre-``tanh`` output to the loss (as SAC's original code regularised its pre-``tanh``
    mean). It is not part of UDAC as published, and is off by default. Without it an objective
    whose gradient points one way at most states can drive ``xi`` far past the ``tanh``'s knee,
    where the factor ``1 - tanh^2`` of the gradient vanishes and the states that ask for the
    other way can no longer turn the perturbation back; the penalty keeps ``xi`` where the
    ``tanh`` still has a slope.

    **Risk-conditioned actor.** When a parameter of ``distortion_params`` is a range ``(low,
    high)``, e.g. ``distortion="cvar", distortion_params={"alpha": (0.05, 1.0)}``, the loss
    trains one policy for every level of the range: each state draws its own level from the
    range (CVaR's ``alpha`` log-uniformly, Wang's ``eta`` uniformly, see
    :data:`~torchrl_udac.distortions.RANGED_PARAMETERS`), the perturbation network sees it and
    the critic is read at that state's own distorted levels ``tau = g_level(u)``. The actor must
    have been built with the same range (``PerturbationActor(..., risk_range=...)``;
    :func:`~torchrl_udac.trainers.make_udac` does it). ``[0.05, 1]`` is a sensible CVaR range:
    it spans the paper's 0.1 and the risk-neutral mean, and below 0.05 only a few percent of
    the return distribution's samples inform the value. ``[-1.5, 0]`` is one for Wang (IQN's
    -0.75 in the middle, risk-neutral at 0). The fixed-quantile estimator
    (``estimator="weights"``) is refused with a range: its weights belong to one level.

    Args:
        actor_network (PerturbationActor): the policy.
        qvalue_network (TensorDictModule): the quantile critic (``[..., num_critics, n_tau]``).

    Keyword Args:
        distortion: a name (``"neutral"``, ``"cvar"``, ``"wang"``, ``"cpw"``, ``"pow"``), a
            :class:`~torchrl_udac.distortions.Distortion` or any callable ``u -> tau``.
            Defaults to ``"cvar"`` (with ``alpha = 0.1``).
        distortion_params (dict, optional): parameters of a named distortion, e.g.
            ``{"alpha": 0.1}`` or ``{"eta": -0.75}``; a range ``{"alpha": (0.05, 1.0)}``
            trains a risk-conditioned actor (above).
        num_tau_samples (int): quantile levels per state. Defaults to 8.
        estimator (str): ``"sample"`` (default) or ``"weights"``.
        critic_reduction (str): ``"min"`` over critics (default) or ``"first"``.
        behavior_grad (bool): let the loss flow into the diffusion model. Defaults to ``False``.
        perturbation_penalty (float): weight ``c >= 0`` of the penalty on ``xi``'s pre-``tanh``
            output. Defaults to 0 (none, as published).
        reduction (str, optional): ``"mean"``, ``"sum"`` or ``"none"``; ``None`` (the default) is
            ``"mean"``, as in TorchRL.

    As TorchRL's losses, the loss can be called without a tensordict (``loss(observation=...)``
    returns the tuple of its ``out_keys``), ignores the states ``("collector", "mask")`` marks
    invalid, and weights a prioritized sample by its ``priority_weight``. It reads no value
    estimate (the critic is evaluated at the policy's action, without targets), so
    ``make_value_estimator`` is refused.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_udac.modules import (
        ...     DiffusionBehaviorModel, NoisePredictor, PerturbationActor, make_quantile_critic)
        >>> behavior = DiffusionBehaviorModel(3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)))
        >>> actor = PerturbationActor(behavior)
        >>> critic = make_quantile_critic(3, 2, feature_sizes=(16,), head_sizes=(16,))
        >>> loss = DistortedActorLoss(actor, critic, distortion="wang", distortion_params={"eta": -0.75})
        >>> out = loss(TensorDict({"observation": torch.randn(6, 3)}, batch_size=[6]))
        >>> sorted(out.keys())
        ['distorted_value', 'loss_actor', 'perturbation_preactivation', 'perturbation_size']

        One actor for every CVaR level in ``[0.05, 1]``:

        >>> from torchrl_udac.distortions import make_risk_range
        >>> levels = make_risk_range("cvar", alpha=(0.05, 1.0))
        >>> actor = PerturbationActor(behavior, risk_range=levels)
        >>> loss = DistortedActorLoss(
        ...     actor, critic, distortion="cvar", distortion_params={"alpha": (0.05, 1.0)})
        >>> loss(TensorDict({"observation": torch.randn(6, 3)}, batch_size=[6]))["loss_actor"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            observation (NestedKey): the observation. Defaults to ``"observation"``.
            action (NestedKey): the action fed to the critic. Defaults to ``"action"``.
            tau (NestedKey): the quantile levels fed to the critic. Defaults to ``"tau"``.
            quantiles (NestedKey): the critic's output. Defaults to ``"quantiles"``.
            priority_weight (NestedKey): the importance weights of a prioritized sample.
                Defaults to ``"priority_weight"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        tau: NestedKey = "tau"
        quantiles: NestedKey = "quantiles"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    _out_keys = ["loss_actor", "distorted_value", "perturbation_size", "perturbation_preactivation"]

    _carried_networks = ("actor_network", "qvalue_network")
    actor_network: PerturbationActor
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: PerturbationActor,
        qvalue_network: TensorDictModule,
        *,
        distortion: DistortionLike = "cvar",
        distortion_params: dict | None = None,
        num_tau_samples: int = 8,
        estimator: str = "sample",
        critic_reduction: str = "min",
        behavior_grad: bool = False,
        perturbation_penalty: float = 0.0,
        reduction: str | None = None,
    ) -> None:
        super().__init__()
        if not perturbation_penalty >= 0.0:
            raise ValueError(
                "perturbation_penalty (the weight of the penalty on the perturbation's pre-tanh "
                f"output) must be >= 0, got {perturbation_penalty}; use 0 for none."
            )
        if estimator not in _ESTIMATORS:
            raise ValueError(f"estimator must be one of {_ESTIMATORS}, got {estimator!r}.")
        if critic_reduction not in _CRITIC_REDUCTIONS:
            raise ValueError(
                f"critic_reduction must be one of {_CRITIC_REDUCTIONS}, got {critic_reduction!r}."
            )
        if num_tau_samples < 1:
            raise ValueError(f"num_tau_samples must be at least 1, got {num_tau_samples}.")
        described = distortion_or_range(distortion, distortion_params)
        #: The risk levels of a risk-conditioned actor (``None`` for one level).
        self.risk_range: RiskRange | None = None
        #: The distortion at the one level (``None`` for a risk-conditioned actor).
        self.distortion = described
        if isinstance(described, RiskRange):
            check_risk_ranges(described, actor_network, estimator)
            self.risk_range, self.distortion = described, None
        elif actor_network.risk_range is not None:
            raise ValueError(
                f"The actor is risk-conditioned ({actor_network.risk_range}) but the loss was "
                f"given one level ({described!r}); pass the same range, e.g. "
                f"distortion_params={{{actor_network.risk_range.param!r}: "
                f"({actor_network.risk_range.low}, {actor_network.risk_range.high})}}."
            )
        self.num_tau_samples = int(num_tau_samples)
        self.estimator = estimator
        self.critic_reduction = critic_reduction
        self.behavior_grad = bool(behavior_grad)
        self.perturbation_penalty = float(perturbation_penalty)
        self.reduction = check_reduction(reduction)
        self.convert_to_functional(actor_network, "actor_network")
        self.convert_to_functional(qvalue_network, "qvalue_network")
        if estimator == "weights":
            taus, weights = fixed_quantile_weights(self.distortion, self.num_tau_samples)
            self.register_buffer("_grid_taus", taus)
            self.register_buffer("_grid_weights", weights)

    @property
    def in_keys(self):
        return [self.tensor_keys.observation]

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Refused: the actor loss reads the critic at the policy's action and has no targets
        to estimate."""
        raise NotImplementedError(
            f"{type(self).__name__} reads no value estimate (it evaluates the critic at the "
            "policy's action, without targets); set the value estimator on the critic loss "
            "(QuantileCriticLoss or UDACLoss), which supports TD0."
        )

    @property
    @_cache_values
    def _detached_qvalue_params(self):
        return self.qvalue_network_params.detach()

    def quantile_levels(
        self,
        batch: torch.Size,
        device=None,
        dtype=None,
        risk_level: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The levels ``[..., n]`` at which the critic is read for the distorted expectation
        (for a risk-conditioned actor, each sample's at its own ``risk_level`` ``[..., 1]``)."""
        if self.estimator == "weights":
            return self._grid_taus.expand(*batch, self.num_tau_samples)
        u = torch.rand(*batch, self.num_tau_samples, device=device, dtype=dtype)
        if self.risk_range is None:
            return self.distortion(u).clamp(0.0, 1.0)
        if risk_level is None:
            raise ValueError("A risk-conditioned loss reads the critic at each sample's level.")
        return self.risk_range.distortion(risk_level)(u).clamp(0.0, 1.0)

    def distorted_value(self, quantiles: torch.Tensor) -> torch.Tensor:
        """``D(Z)`` from quantiles ``[..., n]`` read at :meth:`quantile_levels`."""
        if self.estimator == "weights":
            return (quantiles * self._grid_weights).sum(-1)
        return quantiles.mean(-1)

    def critic_quantiles(
        self, observation: torch.Tensor, action: torch.Tensor, tau: torch.Tensor
    ) -> torch.Tensor:
        """``Z(s, a; tau)`` ``[..., n]`` at the levels ``tau`` ``[..., n]``, reduced over the
        critics as the actor reads them (``critic_reduction``). Gradients flow into ``action``
        and not into the critic's parameters."""
        with self._detached_qvalue_params.to_module(self.qvalue_network):
            quantiles = evaluate_quantiles(
                self.qvalue_network, self.tensor_keys, observation, action, tau
            )
        if self.critic_reduction == "min":
            return quantiles.min(dim=-2).values
        return quantiles[..., 0, :]

    def distorted_objective(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        risk_level: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``D(Z(s, a))`` ``[...]`` as the actor maximises it: :meth:`critic_quantiles` at
        :meth:`quantile_levels` (at each sample's ``risk_level`` for a risk-conditioned actor),
        then :meth:`distorted_value`. Gradients flow into ``action`` and not into the critic's
        parameters."""
        tau = self.quantile_levels(
            observation.shape[:-1],
            device=observation.device,
            dtype=observation.dtype,
            risk_level=risk_level,
        )
        return self.distorted_value(self.critic_quantiles(observation, action, tau))

    def selection_value(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        risk_level: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``D(Z(s, a))`` ``[...]`` at fixed levels, to choose between actions
        (:class:`~torchrl_udac.modules.ValueSelectingPolicy`): the ``"weights"`` estimator reads
        its grid; ``"sample"`` reads the distortion at the ``K = num_tau_samples`` midpoints
        ``u = (i + 1/2) / K`` rather than at random levels, so that the same state and action
        always score the same. At each sample's ``risk_level`` ``[..., 1]`` for a
        risk-conditioned actor."""
        if self.estimator == "weights":
            return self.distorted_objective(observation, action, risk_level)
        batch, k = observation.shape[:-1], self.num_tau_samples
        u = (torch.arange(k, device=observation.device, dtype=observation.dtype) + 0.5) / k
        u = u.expand(*batch, k)
        if self.risk_range is None:
            tau = self.distortion(u)
        elif risk_level is None:
            raise ValueError("A risk-conditioned loss reads the critic at each sample's level.")
        else:
            tau = self.risk_range.distortion(risk_level)(u)
        return self.critic_quantiles(observation, action, tau.clamp(0.0, 1.0)).mean(-1)

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        obs = get_key(tensordict, self.tensor_keys.observation)
        beta = self.actor_network.sample_behavior(obs, grad=self.behavior_grad)
        level = self.actor_network.sample_risk_levels(
            obs.shape[:-1], device=obs.device, dtype=obs.dtype
        )
        xi = self.actor_network.preactivation(obs, beta, level)
        action = self.actor_network.shift(beta, torch.tanh(xi))
        value = self.distorted_objective(obs, action, level)
        loss = -value
        if self.perturbation_penalty:
            loss = loss + self.perturbation_penalty * xi.pow(2).mean(-1)
        metadata = {
            "distorted_value": value.detach().mean(),
            "perturbation_size": (action - beta).detach().abs().mean(),
            "perturbation_preactivation": xi.detach().abs().mean(),
        }
        return self._reduce(loss, tensordict), metadata

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss, metadata = self.actor_loss(tensordict)
        return TensorDict({"loss_actor": loss, **metadata}, batch_size=[])
