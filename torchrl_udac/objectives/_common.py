"""Helpers shared by the UDAC loss modules."""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key, unravel_key_list
from torch import nn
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


DEFAULT_REDUCTION = "mean"


class TorchRLConventions:
    """What TorchRL's own losses do beside computing the loss, for losses whose networks share
    their parameters with the loss (UDAC's losses call their networks' methods directly; see
    :class:`CarriesItsNetworks`). A mixin placed before :class:`~torchrl.objectives.LossModule`;
    ``_carried_networks`` names the networks given to ``convert_to_functional``.

    - ``copy.deepcopy(loss)`` gives a loss that trains: the copied networks and the copy's
      registered ``<name>_params`` are the same tensors again (as in the original, and across
      the losses of :class:`~torchrl_udac.objectives.UDACLoss`), and parameters a target shares
      with its live network stay shared.
    - ``reset_parameters_recursive()`` re-initialises every network of the loss (each module's
      own ``reset_parameters``) and sets each target to its live copy, as at construction.
    - ``select_out_keys`` works on ``out_keys`` that depend on the configuration (``_out_keys``
      gives the full list).
    - ``set_vmap_randomness`` is accepted and kept in ``vmap_randomness``; the losses call no
      ``vmap`` of their own (the twin critics are one batched module), so there is nothing to
      rebuild. It defaults to ``"different"``: the losses draw quantile levels, diffusion noise and
      behaviour samples.
    - Reductions honour the validity masks TorchRL writes (``("collector", "mask")``, see
      ``loss_mask_key``) and, when the input holds ``priority_weight`` (a sample of a prioritized
      replay buffer), its importance weights (``use_prioritized_weights``).
    """

    _carried_networks: tuple[str, ...] = ()
    _vmap_randomness = "different"

    # ----------------------------------------------------------------------------- deep copies

    def __deepcopy__(self, memo):
        cls = type(self)
        new = cls.__new__(cls)
        memo[id(self)] = new
        state = self.__dict__
        # Copy the networks first; the copy's registered parameters are then the copied
        # networks' own, wherever the original's are referenced (sub-losses included).
        for name in self._carried_networks:
            network = state.get(name)
            params = state["_modules"].get(f"{name}_params")
            if network is None or params is None:
                continue
            copied = copy.deepcopy(network, memo)
            if id(params) not in memo:
                memo[id(params)] = TensorDict.from_module(copied, as_module=True)
        for key, value in state.items():
            if not key.startswith("_cache"):
                new.__dict__[key] = copy.deepcopy(value, memo)
        new._tie_shared_parameters()
        return new

    def _tie_shared_parameters(self) -> None:
        """Re-establishes storage a target shares with its live network (after a copy or cast)."""

    # ------------------------------------------------------------------------------ resetting

    def _own_networks(self) -> list[nn.Module]:
        return [self.__dict__[n] for n in self._carried_networks if n in self.__dict__]

    def _target_pairs(self) -> list[tuple[TensorDictBase, TensorDictBase]]:
        """``(live, target)`` parameters of each network that has a target."""
        pairs = []
        for name in self._carried_networks:
            target = self._modules.get(f"target_{name}_params")
            if target is not None:
                pairs.append((self._modules[f"{name}_params"], target))
        return pairs

    def reset_parameters_recursive(self) -> None:
        """Re-initialises every network of the loss, then sets each target to its live copy."""
        reset_networks(self._own_networks())
        for live, target in self._target_pairs():
            target.data.update_(live.data)

    # -------------------------------------------------------------------------------- out_keys

    @property
    def _out_keys(self) -> list[NestedKey]:
        raise NotImplementedError

    @property
    def out_keys(self) -> list[NestedKey]:
        selected = self.__dict__.get("_out_keys_apparent")
        return list(selected) if selected is not None else list(self._out_keys)

    @out_keys.setter
    def out_keys(self, value) -> None:
        value = unravel_key_list(list(value))
        if value == unravel_key_list(list(self._out_keys)):
            self.__dict__.pop("_out_keys_apparent", None)
        else:
            self.__dict__["_out_keys_apparent"] = value

    # ------------------------------------------------------------------------------------ vmap

    def _make_vmap(self) -> None:
        """Nothing to rebuild: the losses call no ``vmap`` of their own."""

    # ------------------------------------------------------------------------------ reduction

    def _reduce(self, loss: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """``loss`` reduced by ``self.reduction`` over the input's valid samples, weighted by
        its importance weights when it holds them."""
        weights = None
        if self.use_prioritized_weights in (True, "auto"):
            weights = tensordict.get(self.tensor_keys.priority_weight, None)
            if weights is not None:
                weights = weights.reshape(loss.shape).to(loss.dtype)
        return self._reduce_loss(loss, tensordict, weights=weights)


def reset_networks(networks) -> None:
    """Calls ``reset_parameters`` once on every distinct module of ``networks``."""
    seen = set()
    for network in networks:
        for module in network.modules():
            if id(module) in seen:
                continue
            seen.add(id(module))
            reset = getattr(module, "reset_parameters", None)
            if callable(reset):
                reset()


def check_reduction(reduction: str | None) -> str:
    """Validates a loss's ``reduction`` at construction; ``None`` is the default, ``"mean"``, as
    TorchRL's losses read it."""
    if reduction is None:
        return DEFAULT_REDUCTION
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


def check_td0(loss, value_type: ValueEstimators | None) -> ValueEstimators:
    """``ValueEstimators.TD0`` for ``None`` or TD0; any other estimator is refused."""
    value_type = ValueEstimators.TD0 if value_type is None else value_type
    if value_type != ValueEstimators.TD0:
        raise NotImplementedError(
            f"{type(loss).__name__} builds one-step (TD0) distributional targets; "
            f"{value_type} is not supported (use multi-step transitions through "
            "steps_to_next_obs for n-step targets)."
        )
    return value_type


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
        """Only TD(0) targets are supported for the distributional critic (``gamma=...``).

        The targets are whole return distributions, one per sampled level, bootstrapped from
        the target critics at the next state; TorchRL's multi-step estimators (TD(1),
        TD(lambda), GAE, V-trace) combine scalar values along trajectories and do not apply.
        Multi-step transitions are supported through ``steps_to_next_obs`` instead.
        """
        value_type = check_td0(self, value_type)
        gamma = hyperparams.pop("gamma", self.gamma)
        if hyperparams:
            raise TypeError(f"Unknown value-estimator hyperparameters {sorted(hyperparams)}.")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
        self.gamma = float(gamma)
        self.value_type = value_type
        return self

    def write_priority(self, tensordict: TensorDictBase, td_error: torch.Tensor) -> None:
        """Writes the per-sample ``td_error`` under ``tensor_keys.priority`` into the input, for
        ``TensorDictPrioritizedReplayBuffer.update_tensordict_priority``, when the input is a
        sample of a prioritized buffer (it holds ``tensor_keys.priority_weight``). Other inputs
        are left untouched."""
        if tensordict.get(self.tensor_keys.priority_weight, None) is not None:
            tensordict.set(self.tensor_keys.priority, td_error.detach())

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
