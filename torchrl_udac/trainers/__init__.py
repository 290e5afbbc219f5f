"""Offline training of UDAC: network assembly, the gradient step, TorchRL's ``Trainer`` loop
over a fixed dataset, resumable checkpoints and their reloading, and a whole run from a
:class:`TrainConfig` (:func:`run_training`, what ``udac train`` runs)."""

from torchrl_udac.trainers.builder import (
    build_udac,
    check_udac_distortion,
    make_udac,
    udac_policy,
)
from torchrl_udac.trainers.checkpoint import (
    CheckpointError,
    atomic_torch_save,
    check_state_dict_matches,
    get_rng_state,
    load_checkpoint,
    save_checkpoint,
    set_rng_state,
)
from torchrl_udac.trainers.config import DEFAULT_STEPS, RESUMABLE_SETTINGS, TrainConfig
from torchrl_udac.trainers.guards import NonFiniteError, check_finite
from torchrl_udac.trainers.offline import OfflineCollector, OfflineTrainer, seed_everything
from torchrl_udac.trainers.reload import evaluate_checkpoint, evaluation_env, load_trained
from torchrl_udac.trainers.run import run_training
from torchrl_udac.trainers.stepper import UDACStepper, clip_gradients
from torchrl_udac.trainers.threads import torch_threads

__all__ = [
    "DEFAULT_STEPS",
    "RESUMABLE_SETTINGS",
    "CheckpointError",
    "NonFiniteError",
    "OfflineCollector",
    "OfflineTrainer",
    "TrainConfig",
    "UDACStepper",
    "atomic_torch_save",
    "build_udac",
    "check_finite",
    "check_udac_distortion",
    "check_state_dict_matches",
    "clip_gradients",
    "evaluate_checkpoint",
    "evaluation_env",
    "get_rng_state",
    "load_checkpoint",
    "load_trained",
    "make_udac",
    "run_training",
    "save_checkpoint",
    "seed_everything",
    "set_rng_state",
    "torch_threads",
    "udac_policy",
]
