"""Embeddings of quantile levels and diffusion steps."""

from __future__ import annotations

import math

import torch
from torch import nn

from torchrl_udac.modules.activations import Mish

__all__ = ["SinusoidalStepEmbedding", "cosine_features"]


def cosine_features(tau: torch.Tensor, num_cosines: int = 64) -> torch.Tensor:
    """IQN's cosine basis ``cos(pi i tau)`` for ``i = 1..num_cosines``, shape ``[..., num_cosines]``.

    The ``i = 0`` term of the IQN paper is the constant 1, which the following linear layer's
    bias already provides, so it is left out.

    Examples:
        >>> cosine_features(torch.tensor([0.5]), 4).round(decimals=4)
        tensor([[-0., -1.,  0.,  1.]])
    """
    i = torch.arange(1, num_cosines + 1, device=tau.device, dtype=tau.dtype)
    return torch.cos(math.pi * tau.unsqueeze(-1) * i)


class SinusoidalStepEmbedding(nn.Module):
    """Transformer-style sinusoidal embedding of a (0-based) diffusion step index, then a small MLP.

    ``[sin(i w_k), cos(i w_k)]`` with ``w_k = 10000^(-k / (d/2 - 1))``, followed by
    ``Linear(d, 2d) -> Mish -> Linear(2d, d)`` as in Diffusion-QL.

    Examples:
        >>> emb = SinusoidalStepEmbedding(16)
        >>> emb(torch.tensor([0, 4])).shape
        torch.Size([2, 16])
    """

    def __init__(self, dim: int = 16) -> None:
        super().__init__()
        if dim < 4 or dim % 2:
            raise ValueError(f"The step embedding size must be an even number >= 4, got {dim}.")
        self.dim = dim
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / (half - 1))
        self.register_buffer("freqs", freqs, persistent=False)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), Mish(), nn.Linear(2 * dim, dim))

    def sinusoids(self, step: torch.Tensor) -> torch.Tensor:
        arg = step.to(self.freqs.dtype).unsqueeze(-1) * self.freqs
        return torch.cat([arg.sin(), arg.cos()], dim=-1)

    def forward(self, step: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.sinusoids(step))
