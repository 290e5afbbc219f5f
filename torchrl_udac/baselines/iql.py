"""TorchRL's :class:`~torchrl.objectives.IQLLoss` with the settings of TorchRL's offline recipe."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.objectives import IQLLoss

from torchrl_udac.baselines.action_scaling import scaled_policy, unit_batch_fn
from torchrl_udac.baselines.algorithm import (
    OfflineAlgorithm,
    as_bounds,
    builder_config,
    hidden_sizes,
)
from torchrl_udac.baselines.networks import make_qvalue, make_state_value, make_tanh_normal_actor
from torchrl_udac.baselines.stepper import LossStepper, UpdateGroup, parameters_of

__all__ = ["make_iql"]


def make_iql(
    observation_dim: int,
    action_dim: int,
    action_low: float | Sequence[float] | torch.Tensor = -1.0,
    action_high: float | Sequence[float] | torch.Tensor = 1.0,
    *,
    hidden: int = 256,
    num_layers: int = 2,
    expectile: float = 0.7,
    temperature: float = 3.0,
    gamma: float = 0.99,
    lr: float = 3e-4,
    tau: float = 0.005,
    loss_function: str = "l2",
    clip_grad_norm: float | None = None,
) -> OfflineAlgorithm:
    """Implicit Q-Learning (Kostrikov et al., 2021, https://arxiv.org/abs/2110.06169).

    TorchRL's offline IQL recipe: a TanhNormal actor, twin Q networks and a state value network,
    ReLU MLPs of ``num_layers`` x ``hidden``; expectile 0.7, temperature 3.0 (the paper's
    inverse temperature beta: the actor weights are ``exp(beta * advantage)``), squared-error
    losses, Adam with learning rate 3e-4 for the actor, the Q networks and the value network,
    one backward of the summed losses, soft target update 0.005 every step. Actions are learnt
    in ``[-1, 1]``; the policy maps them back.

    Args:
        observation_dim: size of the observation.
        action_dim: size of the action.
        action_low: lower action bound(s). Defaults to -1.
        action_high: upper action bound(s). Defaults to 1.

    Keyword Args:
        hidden: width of the hidden layers. Defaults to 256.
        num_layers: hidden layers of every network. Defaults to 2.
        expectile: expectile of the value loss. Defaults to 0.7.
        temperature: inverse temperature ``beta`` of the actor's weights
            ``exp(beta * advantage)`` (TorchRL's name). Defaults to 3.0.
        gamma: discount. Defaults to 0.99.
        lr: Adam learning rate of every network. Defaults to 3e-4.
        tau: soft target update rate. Defaults to 0.005.
        loss_function: the Q loss (``"l2"``, ``"l1"``, ``"smooth_l1"``). Defaults to ``"l2"``.
        clip_grad_norm: clip each network's gradient norm (``None``: no clipping).

    Returns:
        An :class:`~torchrl_udac.baselines.OfflineAlgorithm`.

    Examples:
        >>> algo = make_iql(4, 2, -0.1, 0.1, hidden=8)
        >>> type(algo.loss).__name__, sorted(algo.stepper.optimizers)
        ('IQLLoss', ['actor', 'qvalue', 'value'])
    """
    config = builder_config(locals())
    if not 0 < expectile < 1:
        raise ValueError(f"expectile must lie in (0, 1), got {expectile}.")
    if not temperature > 0:
        raise ValueError(f"temperature must be positive, got {temperature}.")
    if not lr > 0:
        raise ValueError(f"lr must be positive, got {lr}.")
    low, high = as_bounds(action_dim, action_low, action_high)
    sizes = hidden_sizes(hidden, num_layers)
    actor = make_tanh_normal_actor(observation_dim, action_dim, sizes)
    loss = IQLLoss(
        actor,
        make_qvalue(observation_dim, action_dim, sizes),
        make_state_value(observation_dim, sizes),
        loss_function=loss_function,
        temperature=temperature,
        expectile=expectile,
    )
    loss.make_value_estimator(gamma=gamma)
    groups = {
        "actor": UpdateGroup(
            torch.optim.Adam(parameters_of(loss.actor_network_params), lr=lr), ("loss_actor",)
        ),
        "qvalue": UpdateGroup(
            torch.optim.Adam(parameters_of(loss.qvalue_network_params), lr=lr), ("loss_qvalue",)
        ),
        "value": UpdateGroup(
            torch.optim.Adam(parameters_of(loss.value_network_params), lr=lr), ("loss_value",)
        ),
    }
    stepper = LossStepper(
        loss, groups, tau=tau, clip_grad_norm=clip_grad_norm, batch_fn=unit_batch_fn(low, high)
    )
    return OfflineAlgorithm("IQL", scaled_policy(actor, low, high), loss, stepper, config)
