"""TorchRL's :class:`~torchrl.objectives.TD3BCLoss` with the settings of TorchRL's offline recipe."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.objectives import TD3BCLoss

from torchrl_udac.baselines.action_scaling import scaled_policy, unit_batch_fn
from torchrl_udac.baselines.algorithm import (
    OfflineAlgorithm,
    as_bounds,
    builder_config,
    hidden_sizes,
)
from torchrl_udac.baselines.networks import make_deterministic_actor, make_qvalue, unit_action_spec
from torchrl_udac.baselines.stepper import LossStepper, UpdateGroup, parameters_of

__all__ = ["make_td3bc"]


def make_td3bc(
    observation_dim: int,
    action_dim: int,
    action_low: float | Sequence[float] | torch.Tensor = -1.0,
    action_high: float | Sequence[float] | torch.Tensor = 1.0,
    *,
    hidden: int = 256,
    num_layers: int = 2,
    alpha: float = 2.5,
    policy_noise: float = 0.2,
    noise_clip: float = 0.5,
    policy_delay: int = 2,
    gamma: float = 0.99,
    lr: float = 3e-4,
    tau: float = 0.005,
    loss_function: str = "l2",
    clip_grad_norm: float | None = None,
) -> OfflineAlgorithm:
    """TD3+BC (Fujimoto and Gu, 2021, https://arxiv.org/abs/2106.06860).

    TorchRL's TD3+BC recipe: a deterministic ``tanh`` actor and twin Q networks, ReLU MLPs of
    ``num_layers`` x ``hidden``; ``alpha`` = 2.5; target policy smoothing noise 0.2 clipped at
    0.5; the critics step every gradient step, the actor and the target networks (soft update
    0.005) every ``policy_delay`` = 2 steps; Adam 3e-4; squared-error critic loss. Unlike the
    recipe, the actor loss is computed in the same forward as the critic loss, with the critics
    before (not after) this step's update (see :class:`~torchrl_udac.baselines.LossStepper`).
    Actions are learnt in ``[-1, 1]`` (where the noise settings of the paper are defined); the
    policy maps them back, so on Risky PointMass (``[-0.1, 0.1]^2``) the noise is 0.02 clipped
    at 0.05.

    Args:
        observation_dim: size of the observation.
        action_dim: size of the action.
        action_low: lower action bound(s). Defaults to -1.
        action_high: upper action bound(s). Defaults to 1.

    Keyword Args:
        hidden, num_layers: hidden width and number of hidden layers. Default to 256 and 2.
        alpha: weight of the Q term against behaviour cloning. Defaults to 2.5.
        policy_noise, noise_clip: target policy smoothing, in ``[-1, 1]`` units.
        policy_delay: critic steps per actor and target step. Defaults to 2.
        gamma: discount. Defaults to 0.99.
        lr: Adam learning rate of the actor and the critics. Defaults to 3e-4.
        tau: soft target update rate. Defaults to 0.005.
        loss_function: the critic loss. Defaults to ``"l2"``.
        clip_grad_norm: clip each group's gradient norm (``None``: no clipping).

    Returns:
        An :class:`~torchrl_udac.baselines.OfflineAlgorithm`.

    Examples:
        >>> algo = make_td3bc(4, 2, -0.1, 0.1, hidden=8)
        >>> type(algo.loss).__name__, algo.stepper.groups["actor"].every
        ('TD3BCLoss', 2)
    """
    config = builder_config(locals(), policy_delay=int(policy_delay))
    if not alpha > 0:
        raise ValueError(f"alpha must be positive, got {alpha}.")
    if not lr > 0:
        raise ValueError(f"lr must be positive, got {lr}.")
    if int(policy_delay) != policy_delay or policy_delay < 1:
        raise ValueError(f"policy_delay must be a positive integer, got {policy_delay}.")
    low, high = as_bounds(action_dim, action_low, action_high)
    sizes = hidden_sizes(hidden, num_layers)
    actor = make_deterministic_actor(observation_dim, action_dim, sizes)
    loss = TD3BCLoss(
        actor,
        make_qvalue(observation_dim, action_dim, sizes),
        action_spec=unit_action_spec(action_dim),
        policy_noise=policy_noise,
        noise_clip=noise_clip,
        alpha=alpha,
        loss_function=loss_function,
    )
    loss.make_value_estimator(gamma=gamma)
    groups = {
        "qvalue": UpdateGroup(
            torch.optim.Adam(parameters_of(loss.qvalue_network_params), lr=lr), ("loss_qvalue",)
        ),
        "actor": UpdateGroup(
            torch.optim.Adam(parameters_of(loss.actor_network_params), lr=lr),
            ("loss_actor",),
            every=int(policy_delay),
        ),
    }
    stepper = LossStepper(
        loss,
        groups,
        tau=tau,
        target_every=int(policy_delay),
        clip_grad_norm=clip_grad_norm,
        batch_fn=unit_batch_fn(low, high),
    )
    return OfflineAlgorithm("TD3+BC", scaled_policy(actor, low, high), loss, stepper, config)
