"""Tiny quantile critics whose outputs are known in closed form, and the quantiles of a known
return distribution, shared by the loss tests."""

from __future__ import annotations

from statistics import NormalDist

import torch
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
