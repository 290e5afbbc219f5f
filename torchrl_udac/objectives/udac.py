"""UDAC's three losses as one TorchRL loss module."""

from __future__ import annotations

from dataclasses import dataclass, fields

from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators

from torchrl_udac.distortions import DistortionLike
from torchrl_udac.modules.actor import PerturbationActor
from torchrl_udac.modules.classifier import GuidanceClassifier
from torchrl_udac.objectives._common import (
    TorchRLConventions,
    check_reduction,
    check_td0,
    reset_networks,
)
from torchrl_udac.objectives.actor import DistortedActorLoss
from torchrl_udac.objectives.critic import QuantileCriticLoss
from torchrl_udac.objectives.diffusion import GuidedDiffusionBCLoss

__all__ = ["UDACLoss"]


class UDACLoss(TorchRLConventions, LossModule):
    """All of UDAC in one loss module: critic, diffusion behaviour cloning (with guidance) and actor.

    From "Diffusion Policies for Risk-Averse Behavior Modeling in Offline Reinforcement Learning"
    (https://arxiv.org/abs/2403.17646). Holds a :class:`QuantileCriticLoss` (``critic_loss``), a
    :class:`GuidedDiffusionBCLoss` (``behavior_loss``) and a :class:`DistortedActorLoss`
    (``actor_objective``) built on the same networks, and returns all their ``loss_*`` entries and
    diagnostics: ``loss_qvalue``, ``loss_diffusion``, ``loss_classifier`` (when a classifier and
    labels are present) and ``loss_actor``. Each entry sends gradient only to its own network, so
    their sum can be back-propagated at once; optimise each network with its own learning rate.
    The critic loss's target parameters are exposed here, so ``SoftUpdate(loss, tau=0.005)`` updates
    the target critics and the target perturbation network.

    Args:
        actor_network (PerturbationActor): the policy; its ``behavior`` is the diffusion model.
        qvalue_network (TensorDictModule): the quantile critic.

    Keyword Args:
        classifier (GuidanceClassifier, optional): defaults to the behaviour model's classifier.
        distortion, distortion_params, num_tau_samples, estimator, critic_reduction,
        behavior_grad: see :class:`DistortedActorLoss`. A range of levels
        (``distortion_params={"alpha": (0.05, 1.0)}``) trains a risk-conditioned actor (built
        with the same ``risk_range``): the actor loss reads the critic at each sample's own
        level and the critic's targets follow the policy at levels drawn from the range.
        num_quantiles, num_target_quantiles, kappa, gamma, conservative_weight,
        num_conservative_actions, num_policy_actions, num_conservative_quantiles,
        conservative_temperature: see :class:`QuantileCriticLoss`
        (a conservative weight adds ``loss_conservative``, the critics' own, to the output).
        reduction (str, optional): ``"mean"``, ``"sum"`` or ``"none"``; ``None`` (the default) is
            ``"mean"``, as in TorchRL.

    It follows TorchRL's conventions as its three losses do: a call without a tensordict (its
    ``in_keys`` as keyword arguments, nested keys joined by ``_``) returns the tuple of its
    ``out_keys``; ``select_out_keys`` trims the output; ``("collector", "mask")`` excludes
    invalid transitions; a sample of a prioritized replay buffer is weighted by its
    ``priority_weight`` and receives the critic's per-transition ``"td_error"`` for
    ``update_tensordict_priority``; ``make_value_estimator`` accepts TD(0) (the critic's
    targets; other estimators are refused, see :class:`QuantileCriticLoss`);
    ``copy.deepcopy`` gives a loss with networks of its own that trains;
    ``reset_parameters_recursive`` re-initialises all networks and sets the targets to them.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_udac.modules import (
        ...     DiffusionBehaviorModel, NoisePredictor, PerturbationActor, make_quantile_critic)
        >>> behavior = DiffusionBehaviorModel(3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)))
        >>> actor = PerturbationActor(behavior, lam=0.25)
        >>> critic = make_quantile_critic(3, 2, feature_sizes=(16,), head_sizes=(16,))
        >>> loss = UDACLoss(actor, critic, distortion="cvar", distortion_params={"alpha": 0.1})
        >>> updater = SoftUpdate(loss, tau=0.005)
        >>> data = TensorDict({
        ...     "observation": torch.randn(10, 3), "action": torch.rand(10, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(10, 3), ("next", "reward"): torch.randn(10, 1),
        ...     ("next", "done"): torch.zeros(10, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(10, 1, dtype=torch.bool)}, batch_size=[10])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_diffusion', 'loss_qvalue']
        >>> sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
        >>> updater.step()
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            observation (NestedKey): Defaults to ``"observation"``.
            action (NestedKey): Defaults to ``"action"``.
            reward (NestedKey): read under ``"next"``. Defaults to ``"reward"``.
            done (NestedKey): read under ``"next"``. Defaults to ``"done"``.
            terminated (NestedKey): read under ``"next"``. Defaults to ``"terminated"``.
            tau (NestedKey): quantile levels fed to the critic. Defaults to ``"tau"``.
            quantiles (NestedKey): the critic's output. Defaults to ``"quantiles"``.
            label (NestedKey): the guidance label. Defaults to ``"guidance_label"``.
            steps_to_next_obs (NestedKey): optional; the steps of multi-step transitions (see
                :class:`~torchrl_udac.objectives.QuantileCriticLoss`); not among ``in_keys``,
                so a ``data.select(*loss.in_keys)`` of multi-step data must select it too.
                Defaults to ``"steps_to_next_obs"``.
            priority (NestedKey): where the critic's per-sample TD error is written for
                prioritized replay. Defaults to ``"td_error"``.
            priority_weight (NestedKey): the importance weights of a prioritized sample.
                Defaults to ``"priority_weight"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        tau: NestedKey = "tau"
        quantiles: NestedKey = "quantiles"
        label: NestedKey = "guidance_label"
        steps_to_next_obs: NestedKey = "steps_to_next_obs"
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0

    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: PerturbationActor,
        qvalue_network: TensorDictModule,
        *,
        classifier: GuidanceClassifier | None = None,
        distortion: DistortionLike = "cvar",
        distortion_params: dict | None = None,
        num_tau_samples: int = 8,
        estimator: str = "sample",
        critic_reduction: str = "min",
        behavior_grad: bool = False,
        perturbation_penalty: float = 0.0,
        num_quantiles: int = 32,
        num_target_quantiles: int = 32,
        kappa: float = 1.0,
        gamma: float = 0.99,
        conservative_weight: float = 0.0,
        num_conservative_actions: int = 10,
        num_policy_actions: int = 1,
        num_conservative_quantiles: int = 8,
        conservative_temperature: float = 1.0,
        reduction: str | None = None,
    ) -> None:
        super().__init__()
        self.critic_loss = QuantileCriticLoss(
            actor_network,
            qvalue_network,
            num_quantiles=num_quantiles,
            num_target_quantiles=num_target_quantiles,
            kappa=kappa,
            gamma=gamma,
            conservative_weight=conservative_weight,
            num_conservative_actions=num_conservative_actions,
            num_policy_actions=num_policy_actions,
            num_conservative_quantiles=num_conservative_quantiles,
            conservative_temperature=conservative_temperature,
            reduction=reduction,
        )
        self.behavior_loss = GuidedDiffusionBCLoss(
            actor_network.behavior, classifier=classifier, reduction=reduction
        )
        self.actor_objective = DistortedActorLoss(
            actor_network,
            qvalue_network,
            distortion=distortion,
            distortion_params=distortion_params,
            num_tau_samples=num_tau_samples,
            estimator=estimator,
            critic_reduction=critic_reduction,
            behavior_grad=behavior_grad,
            perturbation_penalty=perturbation_penalty,
            reduction=reduction,
        )
        self._expose_parameters()
        self._has_update_associated = self.critic_loss._has_update_associated
        self.reduction = check_reduction(reduction)

    def _expose_parameters(self) -> None:
        """The parameters and targets live in the critic loss; they are exposed here too, under
        the same names, for ``SoftUpdate(self, ...)``."""
        for name in ("actor_network", "qvalue_network"):
            setattr(self, f"{name}_params", getattr(self.critic_loss, f"{name}_params"))
            setattr(
                self, f"target_{name}_params", self.critic_loss._modules[f"target_{name}_params"]
            )

    @property
    def actor_network(self) -> PerturbationActor:
        return self.critic_loss.actor_network

    @property
    def qvalue_network(self) -> TensorDictModule:
        return self.critic_loss.qvalue_network

    @property
    def losses(self) -> tuple[LossModule, ...]:
        return (self.critic_loss, self.behavior_loss, self.actor_objective)

    def set_keys(self, **kwargs) -> None:
        super().set_keys(**kwargs)
        for loss in self.losses:
            accepted = {f.name for f in fields(loss._AcceptedKeys)}
            loss.set_keys(**{k: v for k, v in kwargs.items() if k in accepted})

    @property
    def in_keys(self):
        keys = []
        for loss in self.losses:
            keys += [k for k in loss.in_keys if k not in keys]
        return keys

    @property
    def _out_keys(self):
        keys = []
        for loss in self.losses:
            keys += [k for k in loss._out_keys if k not in keys]
        return keys

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """TD(0) only (``gamma=...``), as :meth:`QuantileCriticLoss.make_value_estimator`: the
        critic's targets are return distributions per sampled level, which TorchRL's multi-step
        estimators of scalar values do not build."""
        value_type = check_td0(self, value_type)
        self.critic_loss.make_value_estimator(value_type, **hyperparams)
        self.value_type = value_type
        return self

    def set_vmap_randomness(self, value) -> None:
        super().set_vmap_randomness(value)
        for loss in self.losses:
            loss.set_vmap_randomness(value)

    def reset_parameters_recursive(self) -> None:
        """Re-initialises the critic, the behaviour model (and its classifier) and the
        perturbation network, then sets the targets to the live networks."""
        reset_networks([net for loss in self.losses for net in loss._own_networks()])
        for live, target in self.critic_loss._target_pairs():
            target.data.update_(live.data)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        critic = self.critic_loss(tensordict)
        behavior = self.behavior_loss(tensordict)
        actor = self.actor_objective(tensordict)
        return TensorDict({**critic, **behavior, **actor}, batch_size=[])
