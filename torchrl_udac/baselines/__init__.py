"""TorchRL's own offline losses (IQL, CQL, TD3+BC) as baselines trained by the same offline
trainer, evaluation and checkpoints as UDAC, and the names of UDAC's ablations."""

from torchrl_udac.baselines.action_scaling import (
    BoxToUnit,
    UnitToBox,
    box_to_unit,
    scaled_policy,
    unit_batch_fn,
    unit_to_box,
)
from torchrl_udac.baselines.algorithm import OfflineAlgorithm, as_bounds, hidden_sizes
from torchrl_udac.baselines.cql import CQLStepper, make_cql
from torchrl_udac.baselines.iql import make_iql
from torchrl_udac.baselines.methods import (
    BASELINES,
    METHODS,
    UDAC_VARIANTS,
    canonical_method,
    is_baseline,
    make_baseline,
    make_method,
    udac_variant_kwargs,
)
from torchrl_udac.baselines.networks import (
    make_deterministic_actor,
    make_qvalue,
    make_state_value,
    make_tanh_normal_actor,
    unit_action_spec,
)
from torchrl_udac.baselines.stepper import LossStepper, UpdateGroup, parameters_of
from torchrl_udac.baselines.td3bc import make_td3bc

__all__ = [
    "BASELINES",
    "BoxToUnit",
    "CQLStepper",
    "LossStepper",
    "METHODS",
    "OfflineAlgorithm",
    "UDAC_VARIANTS",
    "UnitToBox",
    "UpdateGroup",
    "as_bounds",
    "box_to_unit",
    "canonical_method",
    "hidden_sizes",
    "is_baseline",
    "make_baseline",
    "make_cql",
    "make_deterministic_actor",
    "make_iql",
    "make_method",
    "make_qvalue",
    "make_state_value",
    "make_tanh_normal_actor",
    "make_td3bc",
    "parameters_of",
    "scaled_policy",
    "udac_variant_kwargs",
    "unit_action_spec",
    "unit_batch_fn",
    "unit_to_box",
]
