"""Guidance classifier on noisy actions."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from torchrl_udac.modules.activations import Mish
from torchrl_udac.modules.embeddings import SinusoidalStepEmbedding
from torchrl_udac.modules.mlp import make_mlp

__all__ = ["GuidanceClassifier"]


class GuidanceClassifier(nn.Module):
    """``c(y | a_t, s, t)``: class logits of a transition label from a *noisy* action.

    Input ``[noisy action, step embedding, observation]`` through an MLP (three hidden layers of
    256 with Mish by default) to ``num_classes`` logits. Used by
    :class:`~torchrl_udac.modules.DiffusionBehaviorModel` for classifier guidance and trained by
    :class:`~torchrl_udac.objectives.GuidedDiffusionBCLoss` with cross-entropy on the noisy actions
    of the diffusion loss.

    Args:
        observation_dim (int): size of the observation.
        action_dim (int): size of the action.

    Keyword Args:
        num_classes (int): number of label classes (at least 2). Defaults to 2.
        hidden_sizes (sequence of int): hidden sizes. Defaults to ``(256, 256, 256)``.
        step_embedding_dim (int): size of the step embedding. Defaults to 16.
        activation (nn.Module class): Defaults to :class:`~torchrl_udac.modules.Mish`.

    Examples:
        >>> clf = GuidanceClassifier(3, 2, num_classes=4, hidden_sizes=(16,))
        >>> clf(torch.zeros(5, 2), torch.zeros(5, dtype=torch.long), torch.zeros(5, 3)).shape
        torch.Size([5, 4])
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        num_classes: int = 2,
        hidden_sizes: Sequence[int] = (256, 256, 256),
        step_embedding_dim: int = 16,
        activation: type[nn.Module] = Mish,
    ) -> None:
        super().__init__()
        if num_classes < 2:
            raise ValueError(f"A guidance classifier needs at least 2 classes, got {num_classes}.")
        self.num_classes = num_classes
        self.step_embedding = SinusoidalStepEmbedding(step_embedding_dim)
        self.net = make_mlp(
            action_dim + step_embedding_dim + observation_dim, num_classes, hidden_sizes, activation
        )

    def forward(
        self, noisy_action: torch.Tensor, step: torch.Tensor, observation: torch.Tensor
    ) -> torch.Tensor:
        return self.net(torch.cat([noisy_action, self.step_embedding(step), observation], dim=-1))

    def log_prob_grad(
        self,
        noisy_action: torch.Tensor,
        step: torch.Tensor,
        observation: torch.Tensor,
        target_class: int,
    ) -> torch.Tensor:
        """``grad_a log c(target_class | a, s, t)`` at ``a = noisy_action`` (no parameter gradients)."""
        with torch.enable_grad():
            a = noisy_action.detach().requires_grad_(True)
            log_p = self(a, step, observation.detach()).log_softmax(-1)[..., target_class]
            (grad,) = torch.autograd.grad(log_p.sum(), a)
        return grad
