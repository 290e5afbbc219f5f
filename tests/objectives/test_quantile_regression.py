"""The critic loss recovers the quantiles of a known return distribution."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate
from toy_critics import mixture_quantile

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
    weights, means, sigma = (0.3, 0.7), (-4.0, 2.0), 0.5
    behavior = DiffusionBehaviorModel(
        1, 1, num_steps=2, noise_predictor=NoisePredictor(1, 1, hidden_sizes=(8,))
    )
    actor = PerturbationActor(behavior)
    critic = make_quantile_critic(
        1, 1, feature_sizes=(32,), head_sizes=(32,), activation=torch.nn.ReLU
    )
    loss_fn = QuantileCriticLoss(actor, critic, num_quantiles=32, num_target_quantiles=8, kappa=0.1)
    SoftUpdate(loss_fn, tau=0.005)  # targets are unused here: every episode terminates
    opt = torch.optim.Adam(critic.parameters(), lr=3e-3)
    batch = 128
    for _ in range(1000):
        comp = (torch.rand(batch, 1) < weights[0]).float()
        reward = comp * means[0] + (1 - comp) * means[1] + sigma * torch.randn(batch, 1)
        td = TensorDict(
            {
                "observation": torch.zeros(batch, 1),
                "action": torch.zeros(batch, 1),
                ("next", "observation"): torch.zeros(batch, 1),
                ("next", "reward"): reward,
                ("next", "done"): torch.ones(batch, 1, dtype=torch.bool),
                ("next", "terminated"): torch.ones(batch, 1, dtype=torch.bool),
            },
            batch_size=[batch],
        )
        opt.zero_grad()
        loss_fn(td)["loss_qvalue"].backward()
        opt.step()
    levels = [0.05, 0.15, 0.5, 0.75, 0.95]
    with torch.no_grad():
        td = TensorDict(
            {
                "observation": torch.zeros(1, 1),
                "action": torch.zeros(1, 1),
                "tau": torch.tensor([levels]),
            },
            batch_size=[1],
        )
        learned = critic(td)["quantiles"][0]  # [2 critics, 5]
    for k, tau in enumerate(levels):
        expected = mixture_quantile(tau, weights, means, sigma)
        for member in range(2):
            assert learned[member, k].item() == pytest.approx(expected, abs=0.35), (tau, member)
