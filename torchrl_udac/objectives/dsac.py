"""Risk-neutral distributional SAC: soft actor-critic over implicit quantile critics."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value.functional import td0_return_estimate

from torchrl_udac.objectives._common import (
    CarriesItsNetworks,
    TD0QuantileTargets,
    TorchRLConventions,
    check_reduction,
    evaluate_quantiles,
    get_key,
)

__all__ = ["DistributionalSACLoss"]


class DistributionalSACLoss(CarriesItsNetworks, TorchRLConventions, TD0QuantileTargets, LossModule):
    """Soft actor-critic with twin implicit quantile critics, risk-neutral (DSAC).

    The online behaviour policy of the prior work's Risky PointMass and Risky Ant datasets
    (Ma et al., "DSAC: Distributional Soft Actor Critic for Risk-Sensitive Reinforcement
    Learning", https://arxiv.org/abs/2004.14547, as used by CODAC). For each sample, ``N`` levels
    ``tau_i`` and ``K`` levels ``tau'_j`` are drawn from ``U(0, 1)``, the next action is sampled
    from the current policy, ``a' ~ pi(. | s')``, and the soft targets are

    ``y_j = r + gamma (1 - terminated) (min_k Z'_k(s', a'; tau'_j) - alpha log pi(a' | s'))``

    (TD(0) through TorchRL's ``td0_return_estimate``; truncation is not termination). Each critic
    pays :func:`~torchrl_udac.objectives.quantile_huber_loss` of ``Z_k(s, a; tau_i)`` against
    them; ``loss_qvalue`` is the sum over critics. The actor minimises
    ``alpha log pi(a | s) - mean_i min_k Z_k(s, a; tau_i)`` with ``a ~ pi(. | s)``
    reparameterised: the mean of ``N`` uniform levels estimates the expectation, so the actor is
    risk-neutral. The critics are held fixed in the actor's loss. The entropy weight ``alpha`` is
    fixed.

    Args:
        actor_network (ProbabilisticActor): a stochastic actor whose distribution supports
            ``rsample`` and ``log_prob`` (e.g. :func:`~torchrl_udac.data.make_sac_actor`).
        qvalue_network (TensorDictModule): a quantile critic reading ``(observation, action, tau)``
            and writing ``quantiles`` of shape ``[..., num_critics, n_tau]``, e.g.
            :func:`~torchrl_udac.modules.make_quantile_critic`.

    Keyword Args:
        alpha (float): the entropy weight (``> 0``). Defaults to 0.2.
        num_quantiles (int): ``N``, levels of the predicted quantiles and of the actor's
            estimate. Defaults to 32.
        num_target_quantiles (int): ``K``, levels of the target quantiles. Defaults to 32.
        kappa (float): Huber threshold. Defaults to 1.
        gamma (float): discount. Defaults to 0.99.
        reduction (str, optional): ``"mean"``, ``"sum"`` or ``"none"`` (per sample); ``None``
            (the default) is ``"mean"``, as in TorchRL.

    Target parameters are created for the critics only (SAC has no target actor), so
    ``SoftUpdate(loss, tau=0.005)`` works as with TorchRL's ``SACLoss``, built before or after a
    first forward pass. The TorchRL conventions of
    :class:`~torchrl_udac.objectives.QuantileCriticLoss` hold here too: tensordict-free calls,
    ``select_out_keys``, ``("collector", "mask")``, prioritized samples (importance weights,
    and the per-transition ``"td_error"`` written back), TD(0) as the only value estimator,
    trainable deep copies and ``reset_parameters_recursive``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_udac.data import make_sac_actor
        >>> from torchrl_udac.modules import make_quantile_critic
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> actor = make_sac_actor(3, -torch.ones(2), torch.ones(2), (16,))
        >>> critic = make_quantile_critic(3, 2, feature_sizes=(16,), head_sizes=(16,))
        >>> loss = DistributionalSACLoss(actor, critic, num_quantiles=8, num_target_quantiles=8)
        >>> updater = SoftUpdate(loss, tau=0.005)
        >>> data = TensorDict({
        ...     "observation": torch.randn(10, 3), "action": torch.rand(10, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(10, 3), ("next", "reward"): torch.randn(10, 1),
        ...     ("next", "done"): torch.zeros(10, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(10, 1, dtype=torch.bool)}, batch_size=[10])
        >>> out = loss(data)
        >>> sorted(out.keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_qvalue', 'quantile_mean', 'target_quantile_mean']
        >>> (out["loss_actor"] + out["loss_qvalue"]).backward()
        >>> updater.step()
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            observation (NestedKey): the observation (also read under ``"next"``).
                Defaults to ``"observation"``.
            action (NestedKey): the dataset action, and the actor's output. Defaults to
                ``"action"``.
            reward (NestedKey): the reward, read under ``"next"``. Defaults to ``"reward"``.
            done (NestedKey): the done flag, read under ``"next"``. Defaults to ``"done"``.
            terminated (NestedKey): the termination flag, read under ``"next"``; it alone stops
                bootstrapping. Defaults to ``"terminated"``.
            tau (NestedKey): the quantile levels fed to the critic. Defaults to ``"tau"``.
            quantiles (NestedKey): the critic's output. Defaults to ``"quantiles"``.
            priority (NestedKey): where the per-sample TD error is written for prioritized
                replay. Defaults to ``"td_error"``.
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
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    _carried_networks = ("actor_network", "qvalue_network")
    _out_keys = [
        "loss_actor",
        "loss_qvalue",
        "alpha",
        "entropy",
        "quantile_mean",
        "target_quantile_mean",
    ]

    actor_network: ProbabilisticActor
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: None
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: ProbabilisticActor,
        qvalue_network: TensorDictModule,
        *,
        alpha: float = 0.2,
        num_quantiles: int = 32,
        num_target_quantiles: int = 32,
        kappa: float = 1.0,
        gamma: float = 0.99,
        reduction: str | None = None,
    ) -> None:
        super().__init__()
        if not alpha > 0 or not math.isfinite(alpha):
            raise ValueError(
                f"alpha (the entropy weight) must be positive and finite, got {alpha}."
            )
        if num_quantiles < 1 or num_target_quantiles < 1:
            raise ValueError("num_quantiles and num_target_quantiles must be at least 1.")
        if kappa <= 0:
            raise ValueError(f"kappa must be positive, got {kappa}.")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
        self.convert_to_functional(actor_network, "actor_network")
        self.convert_to_functional(qvalue_network, "qvalue_network", create_target_params=True)
        self.register_buffer("log_alpha", torch.tensor(math.log(alpha)))
        self.num_quantiles = int(num_quantiles)
        self.num_target_quantiles = int(num_target_quantiles)
        self.kappa = float(kappa)
        self.gamma = float(gamma)
        self.reduction = check_reduction(reduction)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def sample_action(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action ``a ~ pi(. | s)`` and ``log pi(a | s)`` (shape ``[...]``).

        Sampled whatever the global exploration type (TorchRL runs loss forwards under the
        deterministic one)."""
        keys = self.tensor_keys
        td = TensorDict({keys.observation: observation}, batch_size=observation.shape[:-1])
        with (
            set_exploration_type(ExplorationType.RANDOM),
            self.actor_network_params.to_module(self.actor_network),
        ):
            dist = self.actor_network.get_dist(td)
            action = dist.rsample()
            log_prob = dist.log_prob(action)
        return action, log_prob.reshape(observation.shape[:-1])

    def target_quantiles(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``y_j = r + gamma (1 - terminated) (min_k Z'_k(s', a'; tau'_j) - alpha log pi(a'|s'))``
        with ``a' ~ pi(. | s')``: ``[..., K]``."""
        keys = self.tensor_keys
        next_obs, reward, terminated = self.next_transition(tensordict)
        batch = next_obs.shape[:-1]
        with torch.no_grad():
            next_action, next_log_prob = self.sample_action(next_obs)
            tau = torch.rand(
                *batch, self.num_target_quantiles, device=next_obs.device, dtype=next_obs.dtype
            )
            with self.target_qvalue_network_params.data.to_module(self.qvalue_network):
                next_q = evaluate_quantiles(self.qvalue_network, keys, next_obs, next_action, tau)
            next_q = next_q.min(dim=-2).values - self.alpha * next_log_prob.unsqueeze(-1)
            reward = reward.reshape(*batch, 1).to(next_q.dtype).expand_as(next_q)
            terminated = terminated.reshape(*batch, 1).bool().expand_as(next_q)
            return td0_return_estimate(self.gamma, next_q, reward, terminated)

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """The quantile Huber loss summed over critics, and detached diagnostics."""
        keys = self.tensor_keys
        obs = get_key(tensordict, keys.observation)
        action = get_key(tensordict, keys.action)
        target = self.target_quantiles(tensordict)  # [..., K]
        batch = obs.shape[:-1]
        tau = torch.rand(*batch, self.num_quantiles, device=obs.device, dtype=obs.dtype)
        quantiles = evaluate_quantiles(self.qvalue_network, keys, obs, action, tau)  # [..., E, N]
        loss = self.critics_quantile_loss(quantiles, target, tau)
        td_error = (target.mean(-1, keepdim=True) - quantiles.detach().mean(-1)).abs()
        self.write_priority(tensordict, td_error.max(-1).values)
        metadata = {
            "quantile_mean": quantiles.detach().mean(),
            "target_quantile_mean": target.mean(),
        }
        return self._reduce(loss, tensordict), metadata

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``alpha log pi(a | s) - mean_i min_k Z_k(s, a; tau_i)``, ``a ~ pi(. | s)``, with the
        critics held fixed; and the policy's entropy estimate ``-log pi`` (detached)."""
        keys = self.tensor_keys
        obs = get_key(tensordict, keys.observation)
        action, log_prob = self.sample_action(obs)
        tau = torch.rand(*obs.shape[:-1], self.num_quantiles, device=obs.device, dtype=obs.dtype)
        with self.qvalue_network_params.detach().to_module(self.qvalue_network):
            quantiles = evaluate_quantiles(self.qvalue_network, keys, obs, action, tau)
        value = quantiles.min(dim=-2).values.mean(-1)
        loss = self.alpha * log_prob - value
        return self._reduce(loss, tensordict), {"entropy": -log_prob.detach().mean()}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss_qvalue, q_meta = self.qvalue_loss(tensordict)
        loss_actor, a_meta = self.actor_loss(tensordict)
        return TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_qvalue": loss_qvalue,
                "alpha": self.alpha.detach(),
                **a_meta,
                **q_meta,
            },
            batch_size=[],
        )
