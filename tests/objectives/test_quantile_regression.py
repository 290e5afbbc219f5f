"""The critic loss recovers the quantiles of a known return distribution."""

from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate
from toy_critics import assert_learns_mixture_quantiles

from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    NoisePredictor,
    PerturbationActor,
    make_quantile_critic,
)
from torchrl_udac.objectives import QuantileCriticLoss


def test_critic_loss_learns_mixture_quantiles():
    """One-step episodes (terminated): the target is the reward, whose distribution is a mixture
    0.3 N(-4, 0.5^2) + 0.7 N(2, 0.5^2); the learned Z(s, a; tau) must match its quantiles."""
    torch.manual_seed(0)
    behavior = DiffusionBehaviorModel(
        1, 1, num_steps=2, noise_predictor=NoisePredictor(1, 1, hidden_sizes=(8,))
    )
    actor = PerturbationActor(behavior)
    critic = make_quantile_critic(
        1, 1, feature_sizes=(32,), head_sizes=(32,), activation=torch.nn.ReLU
    )
    loss_fn = QuantileCriticLoss(actor, critic, num_quantiles=32, num_target_quantiles=8, kappa=0.1)
    SoftUpdate(loss_fn, tau=0.005)  # targets are unused here: every episode terminates
    assert_learns_mixture_quantiles(loss_fn, critic)
