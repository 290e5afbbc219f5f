"""UDAC's TorchRL loss modules, the distributional SAC that builds its benchmark datasets, and
the pure loss functions under them."""

from torchrl_udac.objectives.actor import DistortedActorLoss
from torchrl_udac.objectives.critic import QuantileCriticLoss
from torchrl_udac.objectives.diffusion import GuidedDiffusionBCLoss
from torchrl_udac.objectives.dsac import DistributionalSACLoss
from torchrl_udac.objectives.functional import (
    conservative_gap,
    fused_quantile_huber_loss,
    huber,
    quantile_huber_loss,
)
from torchrl_udac.objectives.udac import UDACLoss

__all__ = [
    "DistortedActorLoss",
    "DistributionalSACLoss",
    "GuidedDiffusionBCLoss",
    "QuantileCriticLoss",
    "UDACLoss",
    "conservative_gap",
    "huber",
    "fused_quantile_huber_loss",
    "quantile_huber_loss",
]
