"""Tiny quantile critics whose outputs are known in closed form, and the quantiles of a known
return distribution, shared by the loss tests."""

from __future__ import annotations

from statistics import NormalDist

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn


def as_critic(module: nn.Module) -> TensorDictModule:
    return TensorDictModule(
        module, in_keys=["observation", "action", "tau"], out_keys=["quantiles"]
    )


class LinearInAction(nn.Module):
    """``Z_k(s, a; tau) = tau + offset_k + a . w_k``: two critics whose minimum switches with ``a``."""

    def __init__(self) -> None:
        super().__init__()
        self.offsets = nn.Parameter(torch.tensor([0.0, 0.1]))
        self.w = nn.Parameter(torch.tensor([[1.0, -2.0], [3.0, 0.5]]))

    def forward(self, observation, action, tau):
        slope = (action.unsqueeze(-2) * self.w).sum(-1, keepdim=True)  # [..., 2, 1]
        return tau.unsqueeze(-2) + self.offsets.view(-1, 1) + slope


def mixture_quantile(tau: float, weights, means, sigma: float) -> float:
    """Quantile of a Gaussian mixture by bisection on its CDF."""
    nd = [NormalDist(m, sigma) for m in means]
    lo, hi = min(means) - 10 * sigma, max(means) + 10 * sigma
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        cdf = sum(w * d.cdf(mid) for w, d in zip(weights, nd))
        lo, hi = (mid, hi) if cdf < tau else (lo, mid)
    return 0.5 * (lo + hi)


MIXTURE = ((0.3, 0.7), (-4.0, 2.0), 0.5)  # weights, means, sigma


def assert_learns_mixture_quantiles(loss, critic, steps: int = 1000, batch: int = 128) -> None:
    """Trains ``critic`` through ``loss["loss_qvalue"]`` on one-step (terminated) transitions
    at ``s = 0, a = 0`` whose reward is ``0.3 N(-4, 0.5^2) + 0.7 N(2, 0.5^2)``, so the target
    is the reward whatever the policy, and checks that ``Z(0, 0; tau)`` of both critics is
    within 0.35 of that mixture's quantiles."""
    weights, means, sigma = MIXTURE
    opt = torch.optim.Adam(critic.parameters(), lr=3e-3)
    for _ in range(steps):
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
        loss(td)["loss_qvalue"].backward()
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
        learned = critic(td)["quantiles"][0]  # [num_critics, 5]
    for k, tau in enumerate(levels):
        expected = mixture_quantile(tau, weights, means, sigma)
        for member in range(2):
            assert learned[member, k].item() == pytest.approx(expected, abs=0.35), (tau, member)
