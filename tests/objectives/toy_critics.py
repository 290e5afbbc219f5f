"""Tiny quantile critics whose outputs are known in closed form, shared by the loss tests."""

from __future__ import annotations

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
