"""Plain and ensembled multilayer perceptrons."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_udac.modules.activations import Mish

__all__ = ["EnsembleLinear", "make_mlp"]


def make_mlp(
    in_features: int,
    out_features: int | None,
    hidden_sizes: Sequence[int] = (256, 256, 256),
    activation: type[nn.Module] = Mish,
    layer_norm: bool = False,
) -> nn.Sequential:
    """``Linear -> [LayerNorm] -> activation`` per hidden size, then a last ``Linear`` to
    ``out_features`` (none when ``out_features`` is ``None``: the output is the last hidden layer).

    Examples:
        >>> make_mlp(3, 1, (8, 8))(torch.zeros(2, 3)).shape
        torch.Size([2, 1])
    """
    layers: list[nn.Module] = []
    width = in_features
    for size in hidden_sizes:
        layers.append(nn.Linear(width, size))
        if layer_norm:
            layers.append(nn.LayerNorm(size))
        layers.append(activation())
        width = size
    if out_features is not None:
        layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """``E`` independent linear layers evaluated as one batched matrix product.

    Input ``[E, M, in]`` (or ``[M, in]``, shared by every member), output ``[E, M, out]``. Each
    member is initialised independently like :class:`torch.nn.Linear` (uniform in
    ``+-1/sqrt(in)``), so an ensemble built this way keeps the usual initialisation.

    Examples:
        >>> layer = EnsembleLinear(2, 3, 4)
        >>> layer(torch.zeros(5, 3)).shape
        torch.Size([2, 5, 4])
    """

    def __init__(self, ensemble_size: int, in_features: int, out_features: int) -> None:
        super().__init__()
        if ensemble_size < 1:
            raise ValueError(f"ensemble_size must be at least 1, got {ensemble_size}.")
        self.ensemble_size = ensemble_size
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(ensemble_size, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(ensemble_size, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            # a shared input is broadcast (not copied) to every member: one batched product
            x = x.unsqueeze(0).expand(self.ensemble_size, -1, -1)
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return (
            f"ensemble_size={self.ensemble_size}, in_features={self.in_features}, "
            f"out_features={self.out_features}"
        )
