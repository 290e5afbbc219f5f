"""TorchRL's :class:`~torchrl.objectives.CQLLoss` with the settings of TorchRL's offline recipe."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.objectives import CQLLoss

from torchrl_udac.baselines.action_scaling import scaled_policy, unit_batch_fn
from torchrl_udac.baselines.algorithm import (
    OfflineAlgorithm,
    as_bounds,
    builder_config,
    hidden_sizes,
)
from torchrl_udac.baselines.networks import make_qvalue, make_tanh_normal_actor, unit_action_spec
from torchrl_udac.baselines.stepper import LossStepper, UpdateGroup, parameters_of

__all__ = ["CQLStepper", "make_cql"]


def _check_schedule(*, bc_steps: int, **learning_rates: float) -> None:
    """Refuses a learning rate that is not positive or a negative or fractional ``bc_steps``."""
    for name, value in learning_rates.items():
        if not value > 0:
            raise ValueError(f"{name} must be positive, got {value}.")
    if int(bc_steps) != bc_steps or bc_steps < 0:
        raise ValueError(f"bc_steps must be a non-negative integer, got {bc_steps}.")


def make_cql(
    observation_dim: int,
    action_dim: int,
    action_low: float | Sequence[float] | torch.Tensor = -1.0,
    action_high: float | Sequence[float] | torch.Tensor = 1.0,
    *,
    hidden: int = 256,
    num_layers: int = 2,
    gamma: float = 0.99,
    actor_lr: float = 3e-4,
    critic_lr: float = 3e-4,
    alpha_lr: float = 3e-4,
    tau: float = 0.005,
    temperature: float = 1.0,
    min_q_weight: float = 1.0,
    num_random: int = 10,
    max_q_backup: bool = False,
    deterministic_backup: bool = False,
    loss_function: str = "l2",
    bc_steps: int = 0,
    clip_grad_norm: float | None = None,
) -> OfflineAlgorithm:
    """Conservative Q-Learning (Kumar et al., 2020, https://arxiv.org/abs/2006.04779), CQL(H).

    TorchRL's continuous CQL recipe: a TanhNormal actor (SAC-style, learnt entropy weight with
    target entropy ``-action_dim``), twin Q networks with the CQL(H) regulariser (``num_random``
    = 10 uniform actions plus current and next policy actions, temperature 1, weight
    ``min_q_weight`` = 1), stochastic backup, squared-error Q loss, ReLU MLPs of ``num_layers`` x
    ``hidden``, Adam 3e-4 for the actor, the critics and the entropy weight, soft target update
    0.005 every step. The Lagrange variant (automatic ``min_q_weight``) is not offered: TorchRL's
    ``loss_alpha_prime`` also sends gradient into the critics, so summing it as the recipes do
    changes the critic objective. For the first ``bc_steps`` steps the actor minimises the
    behaviour-cloning loss ``loss_actor_bc`` instead (the recipes' ``policy_eval_start``; 0 by
    default here, against 40 000 of a 1M-step D4RL run). Actions are learnt in ``[-1, 1]``, where
    CQL draws its uniform actions; the policy maps them back.

    Args:
        observation_dim: size of the observation.
        action_dim: size of the action.
        action_low: lower action bound(s). Defaults to -1.
        action_high: upper action bound(s). Defaults to 1.

    Keyword Args:
        hidden, num_layers: hidden width and number of hidden layers. Default to 256 and 2.
        gamma: discount. Defaults to 0.99.
        actor_lr, critic_lr, alpha_lr: Adam learning rates. Default to 3e-4.
        tau: soft target update rate. Defaults to 0.005.
        temperature, min_q_weight, num_random, max_q_backup, deterministic_backup,
            loss_function: see :class:`~torchrl.objectives.CQLLoss`.
        bc_steps: steps of behaviour cloning of the actor first. Defaults to 0.
        clip_grad_norm: clip each group's gradient norm (``None``: no clipping).

    Returns:
        An :class:`~torchrl_udac.baselines.OfflineAlgorithm`.

    Examples:
        >>> algo = make_cql(4, 2, -0.1, 0.1, hidden=8)
        >>> type(algo.loss).__name__, sorted(algo.stepper.optimizers)
        ('CQLLoss', ['actor', 'alpha', 'qvalue'])
    """
    config = builder_config(locals(), bc_steps=int(bc_steps))
    _check_schedule(actor_lr=actor_lr, critic_lr=critic_lr, alpha_lr=alpha_lr, bc_steps=bc_steps)
    low, high = as_bounds(action_dim, action_low, action_high)
    sizes = hidden_sizes(hidden, num_layers)
    actor = make_tanh_normal_actor(observation_dim, action_dim, sizes)
    loss = CQLLoss(
        actor,
        make_qvalue(observation_dim, action_dim, sizes),
        loss_function=loss_function,
        action_spec=unit_action_spec(action_dim),
        temperature=temperature,
        min_q_weight=min_q_weight,
        max_q_backup=max_q_backup,
        deterministic_backup=deterministic_backup,
        num_random=num_random,
        with_lagrange=False,
    )
    loss.make_value_estimator(gamma=gamma)
    actor_opt = torch.optim.Adam(parameters_of(loss.actor_network_params), lr=actor_lr)
    groups = {
        "qvalue": UpdateGroup(
            torch.optim.Adam(parameters_of(loss.qvalue_network_params), lr=critic_lr),
            ("loss_qvalue", "loss_cql"),
        ),
        "actor": UpdateGroup(actor_opt, ("loss_actor",)),
        "alpha": UpdateGroup(torch.optim.Adam([loss.log_alpha], lr=alpha_lr), ("loss_alpha",)),
    }
    stepper = CQLStepper(
        loss,
        groups,
        bc_steps=int(bc_steps),
        tau=tau,
        clip_grad_norm=clip_grad_norm,
        batch_fn=unit_batch_fn(low, high),
    )
    return OfflineAlgorithm("CQL", scaled_policy(actor, low, high), loss, stepper, config)


class CQLStepper(LossStepper):
    """:class:`LossStepper` whose actor minimises ``loss_actor_bc`` for the first ``bc_steps``."""

    def __init__(self, *args, bc_steps: int = 0, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.bc_steps = int(bc_steps)
        self._actor = self.groups["actor"]

    def step(self, trainer, sub_batch):
        keys = ("loss_actor_bc",) if self.steps_done < self.bc_steps else ("loss_actor",)
        self.groups["actor"] = UpdateGroup(self._actor.optimizer, keys, self._actor.every)
        return super().step(trainer, sub_batch)
