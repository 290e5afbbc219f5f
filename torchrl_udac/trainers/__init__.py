"""Offline training of UDAC: network assembly, the gradient step, TorchRL's ``Trainer`` loop
over a fixed dataset, and resumable checkpoints."""

from torchrl_udac.trainers.builder import check_udac_distortion, make_udac
from torchrl_udac.trainers.checkpoint import (
    CheckpointError,
    atomic_torch_save,
    check_state_dict_matches,
    get_rng_state,
    load_checkpoint,
    save_checkpoint,
    set_rng_state,
)
from torchrl_udac.trainers.guards import NonFiniteError, check_finite
from torchrl_udac.trainers.offline import OfflineCollector, OfflineTrainer, seed_everything
from torchrl_udac.trainers.stepper import UDACStepper, clip_gradients

__all__ = [
    "CheckpointError",
    "NonFiniteError",
    "OfflineCollector",
    "OfflineTrainer",
    "UDACStepper",
    "atomic_torch_save",
    "check_finite",
    "check_udac_distortion",
    "check_state_dict_matches",
    "clip_gradients",
    "get_rng_state",
    "load_checkpoint",
    "make_udac",
    "save_checkpoint",
    "seed_everything",
    "set_rng_state",
]
