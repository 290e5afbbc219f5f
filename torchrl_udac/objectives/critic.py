"""Quantile Huber loss of UDAC's twin implicit quantile critics."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value.functional import td0_return_estimate

from torchrl_udac.modules.actor import PerturbationActor
from torchrl_udac.objectives._common import (
    CarriesItsNetworks,
    TD0QuantileTargets,
    TorchRLConventions,
    check_reduction,
    evaluate_quantiles,
    get_key,
    share_behavior_with_target,
)
from torchrl_udac.objectives.functional import conservative_gap

__all__ = ["QuantileCriticLoss"]


class QuantileCriticLoss(CarriesItsNetworks, TorchRLConventions, TD0QuantileTargets, LossModule):
    """Distributional TD loss of twin implicit quantile critics (UDAC, Chen et al.).

    From "Diffusion Policies for Risk-Averse Behavior Modeling in Offline Reinforcement Learning"
    (https://arxiv.org/abs/2403.17646) and IQN (https://arxiv.org/abs/1806.06923). For each sample,
    ``N`` levels ``tau_i`` and ``K`` levels ``tau'_j`` are drawn from ``U(0, 1)``; the target action
    ``a' = pi_target(s')`` is a fresh behaviour sample at ``s'`` perturbed by the *target* perturbation
    network; the targets are ``y_j = r + gamma (1 - terminated) min_k Z'_k(s', a'; tau'_j)`` (TD(0),
    through TorchRL's ``td0_return_estimate``; truncation is not termination) and each critic pays
    :func:`~torchrl_udac.objectives.quantile_huber_loss` of its quantiles ``Z_k(s, a; tau_i)``
    against them. ``loss_qvalue`` is the sum over critics.

    With a risk-conditioned actor (a ``risk_range``) the target action of each sample is the
    target policy's at a level drawn from the range for that sample, and so are the
    conservative term's policy actions. The critic itself takes no level: it learns the return
    distribution of the policy that draws a fresh level from the range at every step: each
    level's own where transitions terminate (one-step problems), elsewhere an approximation
    whose error grows with how far the levels' policies differ (at most ``lambda a_max`` per
    action), which keeps the critic and its cost as they are.

    With ``conservative_weight > 0`` (not in the paper, off by default) the critics are also made
    conservative as in CODAC (Ma et al., 2021, https://arxiv.org/abs/2107.06106): each pays
    ``conservative_weight`` times :func:`~torchrl_udac.objectives.conservative_gap`,
    CQL(H)'s soft maximum over sampled actions minus the dataset action, at every level
    ``tau_i``. The sampled actions are ``num_conservative_actions`` uniform actions in the
    behaviour model's bounds and ``num_policy_actions`` actions of the current policy at ``s``
    (fresh behaviour samples, perturbed, without gradient; each costs a diffusion chain). The
    term reads the first ``num_conservative_quantiles`` of the ``N`` levels ``tau_i`` (they are
    independent uniform draws, so these are a uniform draw too): each sampled action costs a
    critic evaluation per level, so this bounds the term's cost.

    On a quantile critic the term shifts quantile levels. Its gradient is ``-conservative_weight``
    on the data action's quantiles and ``+conservative_weight``, shared by softmax weight, on the
    sampled actions', per unit of level, beside the quantile loss's ``P(y < Z) - tau``. So where
    TD errors exceed ``kappa`` (the loss is linear there) and the critic tells the data action
    from the sampled ones, it learns at the data action the quantile at level
    ``tau + conservative_weight`` of the return instead of ``tau``, and at a sampled action of
    softmax share ``p`` the one at ``tau - conservative_weight p``. Levels without such a
    quantile (``tau + conservative_weight >= 1`` at the data action) are held only by the
    critic's generalisation, so a weight of 1 holds none. Useful weights are a fraction of the
    levels the actor reads (CVaR_0.1 reads ``tau < 0.1``).

    The output then holds ``loss_conservative`` (the sum over critics, gradient to the critics
    only; minimise it with ``loss_qvalue``) and ``conservative_gap`` (the gap's mean over
    samples and critics, detached).

    Args:
        actor_network (PerturbationActor): the policy (behaviour model and perturbation).
        qvalue_network (TensorDictModule): a quantile critic reading ``(observation, action, tau)``
            and writing ``quantiles`` of shape ``[..., num_critics, n_tau]``, e.g.
            :func:`~torchrl_udac.modules.make_quantile_critic`.

    Keyword Args:
        num_quantiles (int): ``N``, levels of the predicted quantiles. Defaults to 32.
        num_target_quantiles (int): ``K``, levels of the target quantiles. Defaults to 32.
        kappa (float): Huber threshold. Defaults to 1.
        gamma (float): discount. Defaults to 0.99.
        reduction (str, optional): ``"mean"``, ``"sum"`` or ``"none"`` (per sample); ``None``
            (the default) is ``"mean"``, as in TorchRL.
        conservative_weight (float): weight of the conservative term, in ``[0, 1)``. Defaults
            to 0 (none, as published).
        num_conservative_actions (int): uniform actions per sample in the conservative term
            (``>= 0``). Defaults to 10, as CQL's ``num_random``.
        num_policy_actions (int): actions of the current policy per sample in the conservative
            term (``>= 0``; at least one action in all). Defaults to 1.
        num_conservative_quantiles (int): levels of the conservative term (at most
            ``num_quantiles`` are used). Defaults to 8.
        conservative_temperature (float): the soft maximum's temperature. Defaults to 1.

    Target parameters for the critics and the perturbation network are created here, so
    ``SoftUpdate(loss, tau=0.005)`` (or ``HardUpdate``) works as with TorchRL's losses, built
    before or after a first forward pass.

    As TorchRL's losses, the loss can be called without a tensordict, with its ``in_keys`` as
    keyword arguments (nested keys joined by ``_``: ``next_observation``, ``next_reward``, ...);
    it then returns the tuple of its ``out_keys`` (see ``select_out_keys``). Transitions that
    ``("collector", "mask")`` marks invalid do not count. On a sample of a prioritized replay
    buffer (an input holding ``priority_weight``), the loss is weighted by those importance
    weights and writes each transition's TD error ``max_k |mean_j y_j - mean_i Z_k(s, a; tau_i)|``
    under ``"td_error"`` (``tensor_keys.priority``) into its input, for
    ``buffer.update_tensordict_priority(sample)``. Only TD(0) targets are supported by
    ``make_value_estimator``: the targets are return distributions per sampled level, which
    TorchRL's multi-step estimators of scalar values do not build (multi-step transitions are
    supported through ``steps_to_next_obs``). ``copy.deepcopy(loss)`` is a loss with networks
    of its own that trains like the original.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_udac.modules import (
        ...     DiffusionBehaviorModel, NoisePredictor, PerturbationActor, make_quantile_critic)
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> behavior = DiffusionBehaviorModel(3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)))
        >>> actor = PerturbationActor(behavior)
        >>> critic = make_quantile_critic(3, 2, feature_sizes=(16,), head_sizes=(16,))
        >>> loss = QuantileCriticLoss(actor, critic, num_quantiles=8, num_target_quantiles=8)
        >>> updater = SoftUpdate(loss, tau=0.005)
        >>> data = TensorDict({
        ...     "observation": torch.randn(10, 3), "action": torch.rand(10, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(10, 3), ("next", "reward"): torch.randn(10, 1),
        ...     ("next", "done"): torch.zeros(10, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(10, 1, dtype=torch.bool)}, batch_size=[10])
        >>> out = loss(data)
        >>> sorted(out.keys())
        ['loss_qvalue', 'quantile_mean', 'target_quantile_mean', 'td_error']
        >>> out["loss_qvalue"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            observation (NestedKey): the observation (also read under ``"next"``).
                Defaults to ``"observation"``.
            action (NestedKey): the dataset action. Defaults to ``"action"``.
            reward (NestedKey): the reward, read under ``"next"``. Defaults to ``"reward"``.
            done (NestedKey): the done flag, read under ``"next"``. Defaults to ``"done"``.
            terminated (NestedKey): the termination flag, read under ``"next"``; it alone stops
                bootstrapping. Defaults to ``"terminated"``.
            tau (NestedKey): the quantile levels fed to the critic. Defaults to ``"tau"``.
            quantiles (NestedKey): the critic's output. Defaults to ``"quantiles"``.
            steps_to_next_obs (NestedKey): optional; the steps ``m`` from the observation to
                the next one in multi-step transitions
                (:func:`~torchrl_udac.data.n_step_transitions_`), whose targets bootstrap with
                ``gamma^m``. Absent, every transition is one step. Being optional, it is not
                among ``in_keys`` (as TorchRL leaves its optional ``priority_weight`` out), so a
                ``data.select(*loss.in_keys)`` of multi-step data must select it too. Defaults
                to ``"steps_to_next_obs"``.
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
        steps_to_next_obs: NestedKey = "steps_to_next_obs"
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    _conservative_keys = ["loss_conservative", "conservative_gap"]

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
        num_quantiles: int = 32,
        num_target_quantiles: int = 32,
        kappa: float = 1.0,
        gamma: float = 0.99,
        reduction: str | None = None,
        conservative_weight: float = 0.0,
        num_conservative_actions: int = 10,
        num_policy_actions: int = 1,
        num_conservative_quantiles: int = 8,
        conservative_temperature: float = 1.0,
    ) -> None:
        super().__init__()
        if num_quantiles < 1 or num_target_quantiles < 1:
            raise ValueError("num_quantiles and num_target_quantiles must be at least 1.")
        if not 0 <= conservative_weight < 1:
            raise ValueError(
                "conservative_weight must lie in [0, 1) (0 turns the term off; from 1 on the data "
                f"action's quantiles grow without bound), got {conservative_weight}."
            )
        if min(num_conservative_actions, num_policy_actions) < 0 or (
            num_conservative_actions + num_policy_actions < 1
        ):
            raise ValueError(
                "num_conservative_actions and num_policy_actions must be >= 0 with at least one "
                f"action in all, got {num_conservative_actions} and {num_policy_actions}."
            )
        if num_conservative_quantiles < 1:
            raise ValueError(
                f"num_conservative_quantiles must be at least 1, got {num_conservative_quantiles}."
            )
        if conservative_temperature <= 0:
            raise ValueError(
                f"conservative_temperature must be positive, got {conservative_temperature}."
            )
        if kappa <= 0:
            raise ValueError(f"kappa must be positive, got {kappa}.")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
        self.convert_to_functional(actor_network, "actor_network", create_target_params=True)
        share_behavior_with_target(self)
        self.convert_to_functional(qvalue_network, "qvalue_network", create_target_params=True)
        self.num_quantiles = int(num_quantiles)
        self.num_target_quantiles = int(num_target_quantiles)
        self.kappa = float(kappa)
        self.gamma = float(gamma)
        self.reduction = check_reduction(reduction)
        self.conservative_weight = float(conservative_weight)
        self.num_conservative_actions = int(num_conservative_actions)
        self.num_conservative_quantiles = int(num_conservative_quantiles)
        self.num_policy_actions = int(num_policy_actions)
        self.conservative_temperature = float(conservative_temperature)

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)
        self._tie_shared_parameters()  # a cast gives the live tensors new storage
        return out

    def _tie_shared_parameters(self) -> None:
        share_behavior_with_target(self)

    @property
    def _out_keys(self):
        keys = ["loss_qvalue", "quantile_mean", "target_quantile_mean", "td_error"]
        return keys + (self._conservative_keys if self.conservative_weight > 0 else [])

    def target_quantiles(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``y_j = r + gamma (1 - terminated) min_k Z'_k(s', pi_target(s'); tau'_j)``: ``[..., K]``.

        For multi-step transitions (a ``steps_to_next_obs`` entry ``m``), ``r`` is their
        discounted reward sum and the discount is ``gamma^m``."""
        keys = self.tensor_keys
        next_obs, reward, terminated = self.next_transition(tensordict)
        batch = next_obs.shape[:-1]
        with torch.no_grad():
            beta = self.actor_network.sample_behavior(next_obs)
            level = self.actor_network.sample_risk_levels(
                batch, device=next_obs.device, dtype=next_obs.dtype
            )
            # ``.data``: swapping the target buffers themselves in would make them Parameters
            with self.target_actor_network_params.data.to_module(self.actor_network):
                next_action = self.actor_network.perturb(next_obs, beta, level)
            tau = torch.rand(
                *batch, self.num_target_quantiles, device=next_obs.device, dtype=next_obs.dtype
            )
            with self.target_qvalue_network_params.data.to_module(self.qvalue_network):
                next_q = evaluate_quantiles(self.qvalue_network, keys, next_obs, next_action, tau)
            next_q = next_q.min(dim=-2).values
            reward = reward.reshape(*batch, 1).to(next_q.dtype).expand_as(next_q)
            terminated = terminated.reshape(*batch, 1).bool().expand_as(next_q)
            steps = tensordict.get(keys.steps_to_next_obs, None)
            gamma = self.gamma
            if steps is not None:
                gamma = self.gamma ** steps.reshape(*batch, 1).to(next_q.dtype).expand_as(next_q)
            return td0_return_estimate(gamma, next_q, reward, terminated)

    def conservative_actions(self, observation: torch.Tensor) -> torch.Tensor:
        """The conservative term's actions at ``observation`` ``[..., obs]``: ``[M + P, ..., act]``.

        The first ``M = num_conservative_actions`` are uniform in the behaviour model's bounds,
        the last ``P = num_policy_actions`` the current policy's (fresh behaviour samples,
        perturbed), all without gradient."""
        behavior = self.actor_network.behavior
        low, high = behavior.action_low, behavior.action_high
        batch = observation.shape[:-1]
        with torch.no_grad():
            uniform = low + (high - low) * torch.rand(
                self.num_conservative_actions,
                *batch,
                low.shape[-1],
                device=observation.device,
                dtype=low.dtype,
            )
            if not self.num_policy_actions:
                return uniform
            obs = observation.expand(self.num_policy_actions, *observation.shape)
            level = self.actor_network.sample_risk_levels(
                obs.shape[:-1], device=obs.device, dtype=obs.dtype
            )
            policy = self.actor_network.perturb(obs, self.actor_network.sample_behavior(obs), level)
        return torch.cat([uniform, policy], dim=0)

    def conservative_loss(
        self, observation: torch.Tensor, tau: torch.Tensor, quantiles: torch.Tensor
    ) -> torch.Tensor:
        """The conservative gap of each critic, ``[..., num_critics]``, at the first
        ``num_conservative_quantiles`` levels of ``tau`` ``[..., N]`` and of the data action's
        ``quantiles`` ``[..., num_critics, N]``."""
        levels = min(self.num_conservative_quantiles, tau.shape[-1])
        tau, quantiles = tau[..., :levels], quantiles[..., :levels]
        actions = self.conservative_actions(observation)  # [M + P, ..., act]
        num, batch = actions.shape[0], observation.shape[:-1]

        def flat(x: torch.Tensor) -> torch.Tensor:  # [M + P, ..., d] -> [(M + P) * prod(...), d]
            return x.expand(num, *x.shape[-(len(batch) + 1) :]).reshape(-1, x.shape[-1])

        sampled = evaluate_quantiles(
            self.qvalue_network, self.tensor_keys, flat(observation), flat(actions), flat(tau)
        )
        sampled = sampled.reshape(num, *batch, *sampled.shape[-2:])  # [M + P, ..., E, levels]
        return conservative_gap(quantiles, sampled, self.conservative_temperature)

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """The quantile Huber loss summed over critics, and detached diagnostics (and, with a
        conservative weight, ``loss_conservative`` among them, with its gradient)."""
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
            "td_error": td_error.mean(),
        }
        if self.conservative_weight > 0:
            gap = self.conservative_loss(obs, tau, quantiles)
            metadata["loss_conservative"] = self._reduce(
                self.conservative_weight * gap.sum(-1), tensordict
            )
            metadata["conservative_gap"] = gap.detach().mean()
        return self._reduce(loss, tensordict), metadata

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss, metadata = self.qvalue_loss(tensordict)
        return TensorDict({"loss_qvalue": loss, **metadata}, batch_size=[])
