"""IQN-style implicit quantile critics for continuous actions."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn

from torchrl_udac.modules.activations import Mish
from torchrl_udac.modules.embeddings import cosine_features
from torchrl_udac.modules.mlp import EnsembleLinear

__all__ = ["QuantileCritic", "make_quantile_critic"]


class QuantileCritic(nn.Module):
    """An ensemble of implicit quantile networks ``Z_k(s, a; tau)``, ``k = 1..num_critics``.

    Each member embeds the state-action pair, ``psi(s, a)``, once per sample and each quantile level
    with IQN's cosine basis, ``phi(tau) = activation(Linear(cos(pi i tau)))`` for ``i = 1..64``,
    merges them by an elementwise product, and maps the result to one quantile value through a
    small head. The members are independent networks (separate, normally initialised parameters)
    evaluated together as batched matrix products.

    Args:
        observation_dim (int): size of the observation.
        action_dim (int): size of the action.

    Keyword Args:
        num_critics (int): number of members (2 for UDAC's twin critics). Defaults to 2.
        feature_sizes (sequence of int): hidden sizes of ``psi``; its last size is the embedding
            size shared with ``phi``. Defaults to ``(64, 64)``.
        head_sizes (sequence of int): hidden sizes of the head after the merge. Defaults to
            ``(64,)``: three hidden layers of 64 in all, the critic of the paper's critic
            paragraph. The head and ``phi`` run once per (sample, level) pair, so these widths
            set most of the critic's cost.
        num_cosines (int): size of the cosine basis. Defaults to 64.
        activation (nn.Module class): activation after every hidden layer. Defaults to
            :class:`~torchrl_udac.modules.Mish`.
        layer_norm (bool): a LayerNorm (without affine parameters) before each activation of
            ``psi`` and the head. Defaults to ``False``.

    Shapes: ``observation [..., obs_dim]``, ``action [..., act_dim]``, ``tau [..., n_tau]``
    (any number of levels per sample) give ``[..., num_critics, n_tau]``.

    Examples:
        >>> critic = QuantileCritic(3, 2)
        >>> critic(torch.zeros(4, 3), torch.zeros(4, 2), torch.rand(4, 8)).shape
        torch.Size([4, 2, 8])
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        num_critics: int = 2,
        feature_sizes: Sequence[int] = (64, 64),
        head_sizes: Sequence[int] = (64,),
        num_cosines: int = 64,
        activation: type[nn.Module] = Mish,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        if not feature_sizes:
            raise ValueError("feature_sizes needs at least one hidden size (the embedding size).")
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.num_critics = num_critics
        self.num_cosines = num_cosines
        self.embedding_size = feature_sizes[-1]
        self.features = self._stack(
            observation_dim + action_dim, feature_sizes, layer_norm, activation
        )
        self.cosine = EnsembleLinear(num_critics, num_cosines, self.embedding_size)
        self.head = self._stack(self.embedding_size, head_sizes, layer_norm, activation)
        self.out = EnsembleLinear(
            num_critics, head_sizes[-1] if head_sizes else self.embedding_size, 1
        )
        self.activation = activation()

    def _stack(
        self, width: int, sizes: Sequence[int], layer_norm: bool, activation: type[nn.Module]
    ) -> nn.Sequential:
        """``EnsembleLinear -> [LayerNorm] -> activation`` for each hidden size."""
        blocks = []
        for size in sizes:
            block = [EnsembleLinear(self.num_critics, width, size)]
            if layer_norm:
                block.append(nn.LayerNorm(size, elementwise_affine=False))
            blocks.append(nn.Sequential(*block, activation()))
            width = size
        return nn.Sequential(*blocks)

    def state_action_features(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> torch.Tensor:
        """``psi(s, a)`` of every member, shape ``[num_critics, M, embedding]`` for ``M`` samples."""
        x = torch.cat([observation, action], dim=-1).reshape(
            -1, self.observation_dim + self.action_dim
        )
        return self.features(x)

    def quantiles_from_features(self, features: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """Quantile values ``[M, num_critics, n]`` from ``psi`` features and levels ``tau [M, n]``."""
        m, n = tau.shape
        phi = self.activation(self.cosine(cosine_features(tau.reshape(m * n), self.num_cosines)))
        merged = features.unsqueeze(2) * phi.view(self.num_critics, m, n, -1)
        h = self.head(merged.view(self.num_critics, m * n, -1))
        return self.out(h).view(self.num_critics, m, n).transpose(0, 1)

    def forward(
        self, observation: torch.Tensor, action: torch.Tensor, tau: torch.Tensor
    ) -> torch.Tensor:
        batch = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1], tau.shape[:-1])
        observation = observation.expand(*batch, observation.shape[-1])
        action = action.expand(*batch, action.shape[-1])
        n = tau.shape[-1]
        tau = tau.expand(*batch, n).reshape(-1, n)
        features = self.state_action_features(observation, action)
        return self.quantiles_from_features(features, tau).reshape(*batch, self.num_critics, n)


def make_quantile_critic(
    observation_dim: int,
    action_dim: int,
    *,
    in_keys: Sequence[NestedKey] = ("observation", "action", "tau"),
    out_keys: Sequence[NestedKey] = ("quantiles",),
    **kwargs,
) -> TensorDictModule:
    """A :class:`QuantileCritic` wrapped as a ``TensorDictModule`` reading
    ``(observation, action, tau)`` and writing ``quantiles`` (``[..., num_critics, n_tau]``).

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = make_quantile_critic(3, 2, feature_sizes=(16,), head_sizes=(16,))
        >>> td = TensorDict(
        ...     {"observation": torch.zeros(4, 3), "action": torch.zeros(4, 2), "tau": torch.rand(4, 5)},
        ...     batch_size=[4],
        ... )
        >>> critic(td)["quantiles"].shape
        torch.Size([4, 2, 5])
    """
    return TensorDictModule(
        QuantileCritic(observation_dim, action_dim, **kwargs),
        in_keys=list(in_keys),
        out_keys=list(out_keys),
    )
