"""Networks of UDAC: quantile critics, the diffusion behaviour model, its guidance classifier and
the perturbation actor."""

from torchrl_udac.modules.activations import Mish, mish
from torchrl_udac.modules.actor import FixedRiskPolicy, PerturbationActor, at_risk_level
from torchrl_udac.modules.classifier import GuidanceClassifier
from torchrl_udac.modules.critic import QuantileCritic, make_quantile_critic
from torchrl_udac.modules.diffusion import DiffusionBehaviorModel, NoisePredictor
from torchrl_udac.modules.embeddings import SinusoidalStepEmbedding, cosine_features
from torchrl_udac.modules.mlp import EnsembleLinear, make_mlp
from torchrl_udac.modules.schedules import (
    DiffusionSchedule,
    cosine_beta_schedule,
    linear_beta_schedule,
    make_beta_schedule,
    vp_beta_schedule,
)
from torchrl_udac.modules.selection import ValueSelectingPolicy

__all__ = [
    "DiffusionBehaviorModel",
    "DiffusionSchedule",
    "EnsembleLinear",
    "FixedRiskPolicy",
    "GuidanceClassifier",
    "Mish",
    "NoisePredictor",
    "PerturbationActor",
    "QuantileCritic",
    "SinusoidalStepEmbedding",
    "ValueSelectingPolicy",
    "at_risk_level",
    "cosine_beta_schedule",
    "linear_beta_schedule",
    "make_beta_schedule",
    "make_mlp",
    "make_quantile_critic",
    "mish",
    "cosine_features",
    "vp_beta_schedule",
]
