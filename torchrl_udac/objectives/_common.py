"""Helpers shared by the UDAC loss modules."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.objectives.utils import ValueEstimators

from torchrl_udac import fast_path
from torchrl_udac.objectives.functional import (
    REDUCTIONS,
    fused_quantile_huber_loss,
    quantile_huber_loss,
)


def evaluate_quantiles(
    network: TensorDictModuleBase,
    keys,
    observation: torch.Tensor,
    action: torch.Tensor,
    tau: torch.Tensor,
) -> torch.Tensor:
    """Runs a quantile critic module on ``(observation, action, tau)``: ``[..., num_critics, n]``."""
    batch = tau.shape[:-1]
    fed = (keys.observation, keys.action, keys.tau)
    given = {unravel_key(key) for key in fed}
    unfed = [key for key in network.in_keys if unravel_key(key) not in given]
    if unfed:
        raise KeyError(
            f"The quantile critic reads {unfed}, which the loss does not give it: it writes the "
            f"observation, action and levels under its keys {list(fed)} (tensor_keys "
            "observation, action and tau). Build the critic with those in_keys, or set the "
            "loss's keys to the critic's with loss.set_keys(...)."
        )
    td = TensorDict(dict(zip(fed, (observation, action, tau))), batch_size=batch)
    quantiles = network(td).get(keys.quantiles)
    if quantiles.dim() != tau.dim() + 1:
        raise ValueError(
            f"The quantile critic must write {keys.quantiles!r} of shape [..., num_critics, n_tau]; "
            f"got {tuple(quantiles.shape)} for tau of shape {tuple(tau.shape)}."
        )
    return quantiles


class CarriesItsNetworks:
    """Makes ``loss.to(device)`` (and ``.double()``, any ``_apply``) move the networks a loss
    calls directly, not only the parameters it registered.

    ``convert_to_functional`` keeps each network outside the loss's sub-modules and registers a
    copy of its parameters and buffers (``<name>_params``). A cast of the loss moves that copy;
    the parameters, shared with the network, move in place, and the network's own buffers (its
    action bounds, noise schedule, step embedding) would stay behind. UDAC's losses call their
    networks' methods directly (``sample_behavior``, ``perturb``: their sampling must not follow
    TorchRL's exploration type), and the actor is also the policy that is evaluated, so the
    networks named in ``_carried_networks`` are moved with the loss. A mixin placed before
    :class:`~torchrl.objectives.LossModule`.
    """

    _carried_networks: tuple[str, ...] = ()

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)
        for name in self._carried_networks:
            network = self.__dict__.get(name)
            if network is not None:
                network._apply(fn, *args, **kwargs)
        return out


def check_reduction(reduction: str) -> str:
    """Validates a loss's ``reduction`` at construction."""
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}.")
    return reduction


def next_key(key: NestedKey) -> NestedKey:
    """``("next", key)`` as one flat nested key."""
    return unravel_key(("next", key))


def get_next(tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
    """``tensordict["next", key]`` with a clear error when missing."""
    full = next_key(key)
    value = tensordict.get(full, None)
    if value is None:
        raise KeyError(f"The loss needs {full!r} in its input tensordict; it is missing.")
    return value


def get_key(tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"The loss needs {key!r} in its input tensordict; it is missing.")
    return value


def share_behavior_with_target(loss, actor_name: str = "actor_network") -> None:
    """Makes a loss's target policy use the live behaviour model.

    UDAC's target action is ``pi_target(s') = perturb_target(s', beta')`` with ``beta'`` from the
    behaviour model itself (it has no target copy). The target parameters of the behaviour
    sub-module are therefore set to the live tensors; ``SoftUpdate`` recognises shared storage
    and leaves them alone.
    """
    source = getattr(loss, f"{actor_name}_params")
    target = loss._modules[f"target_{actor_name}_params"]
    if "behavior" not in source.keys():
        return
    for key, value in source["behavior"].items(True, True):
        target.set(("behavior", *((key,) if isinstance(key, str) else key)), value.data)


class TD0QuantileTargets:
    """What the distributional TD losses share: their input keys (a transition's observation and
    action, and its next observation, reward, done and terminated flags), one-step (TD0) targets
    only, and the quantile Huber loss of every critic against the same targets.

    A mixin for :class:`~torchrl.objectives.LossModule` subclasses with ``tensor_keys``,
    ``gamma`` and ``kappa`` attributes.
    """

    @property
    def in_keys(self):
        keys = self.tensor_keys
        return [
            keys.observation,
            keys.action,
            next_key(keys.observation),
            next_key(keys.reward),
            next_key(keys.done),
            next_key(keys.terminated),
        ]

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Only TD(0) targets are supported for the distributional critic (``gamma=...``)."""
        value_type = ValueEstimators.TD0 if value_type is None else value_type
        if value_type != ValueEstimators.TD0:
            raise NotImplementedError(
                f"{type(self).__name__} builds one-step (TD0) distributional targets; "
                f"{value_type} is not supported."
            )
        gamma = hyperparams.pop("gamma", self.gamma)
        if hyperparams:
            raise TypeError(f"Unknown value-estimator hyperparameters {sorted(hyperparams)}.")
        self.gamma = float(gamma)
        self.value_type = value_type

    def next_transition(self, tensordict: TensorDictBase):
        """``(next observation, reward, terminated)``; ``done`` stands in for a missing
        ``terminated``."""
        keys = self.tensor_keys
        terminated = tensordict.get(next_key(keys.terminated), None)
        if terminated is None:
            terminated = get_next(tensordict, keys.done)
        return get_next(tensordict, keys.observation), get_next(tensordict, keys.reward), terminated

    def critics_quantile_loss(
        self, quantiles: torch.Tensor, target: torch.Tensor, tau: torch.Tensor
    ) -> torch.Tensor:
        """The quantile Huber loss of each critic's ``quantiles [..., E, N]`` (levels
        ``tau [..., N]``) against the shared ``target [..., K]``, summed over critics: ``[...]``."""
        batch, num_critics = target.shape[:-1], quantiles.shape[-2]
        loss_fn = fused_quantile_huber_loss if fast_path.enabled() else quantile_huber_loss
        return loss_fn(
            quantiles,
            target.unsqueeze(-2).expand(*batch, num_critics, target.shape[-1]),
            tau.unsqueeze(-2).expand_as(quantiles),
            kappa=self.kappa,
            reduction="none",
        ).sum(-1)
