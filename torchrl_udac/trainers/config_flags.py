"""The help and choices of ``udac train``'s flags, one per :class:`TrainConfig` field that
needs more than its default."""

from __future__ import annotations

from torchrl_udac.trainers.config import RESUMABLE_SETTINGS
from torchrl_udac.trainers.presets import PRESETS, describe_presets
from torchrl_udac.trainers.validation import (
    _CRITIC_REDUCTIONS,
    _DATASET_SOURCES,
    _ESTIMATORS,
    _LABELS,
    _LOGGERS,
    _flag,
)

__all__ = ["CONFIG_FLAG_CHOICES", "CONFIG_FLAG_HELP"]

#: The choices of the config's flags that take a name.
CONFIG_FLAG_CHOICES: dict[str, tuple[str, ...]] = {
    "label": _LABELS,
    "logger": _LOGGERS,
    "estimator": _ESTIMATORS,
    "critic_reduction": _CRITIC_REDUCTIONS,
    "dataset_source": _DATASET_SOURCES,
    "preset": (*sorted(PRESETS), None),  # None: --preset none, the library's defaults
}

#: More help text of some of the config's flags.
CONFIG_FLAG_HELP: dict[str, str] = {
    "method": (
        "(udac, udac-neutral, udac-noguidance, iql, cql or td3bc; case-insensitive, "
        "table names such as UDAC or TD3+BC are accepted)"
    ),
    "threads": "(torch threads for the run; 0 or none: the current count)",
    "steps": "(gradient steps, the classifier's pre-training included)",
    "distortion_params": "(empty: the distortion's default parameters, CVaR alpha 0.1)",
    "resume": (
        "(continue the run in --output-dir; every setting must be the checkpoint's "
        f"except {', '.join(_flag(n) for n in RESUMABLE_SETTINGS)}, and the dataset's "
        "arrays must be those it was trained on)"
    ),
    "overwrite": (
        "(start over in a folder that holds a run; its files are moved into "
        "<output-dir>/replaced-<n> first)"
    ),
    "preset": (
        "(the other flags' defaults; any flag overrides its preset; none: the library's "
        f"defaults, TrainConfig's) {describe_presets()}".replace("%", "%%")  # argparse's %
    ),
    "action_candidates": (
        "(actions the policy chooses from when it acts: 1, the actor's own action; n: the best "
        "of n by the critic's distorted value; how the trained networks act, not how they "
        "train)"
    ),
    "check_finite_every": (
        "(steps between two checks that losses, gradients and parameters are "
        "finite; 1: every step, 0: never; on a GPU each check waits for the device)"
    ),
}
