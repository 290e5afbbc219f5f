"""Validation of a :class:`~torchrl_udac.trainers.config.TrainConfig`, in one place: every name
known (the distortion built with its parameters) and every number finite and in range, before any
data is built or loaded."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import TYPE_CHECKING

import torch

from torchrl_udac.data.shipped import DATASET_SOURCES
from torchrl_udac.objectives.actor import _CRITIC_REDUCTIONS, _ESTIMATORS

if TYPE_CHECKING:
    from torchrl_udac.trainers.config import TrainConfig

__all__ = ["check_names", "check_numbers", "flag_name"]

_LABELS = ("top_return", "no_risk", "none")
_LOGGERS = ("csv", "tensorboard", "wandb")
_DATASET_SOURCES = DATASET_SOURCES  # as resolve_dataset accepts them


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


flag_name = _flag


#: ``{field: (lowest, highest, lowest included)}``: ``None`` is no bound; the highest bound is
#: always included.
_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "steps": (1, None, True),
    "batch_size": (1, None, True),
    "dataset_budget": (1, None, True),
    "lam": (0, 1, True),
    "hidden": (1, None, True),
    "critic_hidden": (1, None, True),
    "diffusion_steps": (1, None, True),
    "guidance_scale": (0, None, True),
    "action_candidates": (1, None, True),
    "label_horizon": (1, None, True),
    "classifier_pretrain_steps": (0, None, True),
    "actor_warmup_steps": (0, None, True),
    "critic_lr": (0, None, False),
    "behavior_lr": (0, None, False),
    "actor_lr": (0, None, False),
    "tau": (0, 1, False),
    "clip_grad_norm": (0, None, False),
    "gamma": (0, 1, True),
    "num_quantiles": (1, None, True),
    "num_tau_samples": (1, None, True),
    "perturbation_penalty": (0, None, True),
    "conservative_weight": (0, None, True),
    "n_step": (1, None, True),
    "reward_scale": (0, None, False),
    "eval_episodes": (1, None, True),
    "eval_interval": (0, None, True),
    "eval_interval_episodes": (1, None, True),
    "eval_num_envs": (1, None, True),
    "log_interval": (0, None, True),
    "checkpoint_interval": (0, None, True),
    "check_finite_every": (0, None, True),
}


def _check_numbers(config: TrainConfig) -> None:
    """Every number of ``config`` finite and in its range (:data:`_RANGES`)."""
    for field in fields(config):
        value = getattr(config, field.name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if not math.isfinite(value):
            raise ValueError(f"{_flag(field.name)} must be a finite number, got {value}.")
        if field.name not in _RANGES:
            continue
        low, high, closed = _RANGES[field.name]
        too_low = low is not None and (value < low if closed else value <= low)
        if too_low or (high is not None and value > high):
            if high is None:
                wanted = f"{'at least' if closed else 'greater than'} {low}"
            else:
                wanted = f"in {'[' if closed else '('}{low}, {high}]"
            raise ValueError(f"{_flag(field.name)} must be {wanted}, got {value}.")


def _check_names(config: TrainConfig) -> None:
    """Every name of ``config`` known: method, recipe, reward preset, distortion (built with its
    parameters), label, estimator, critic reduction, logger and device."""
    from torchrl_udac.data import RECIPES
    from torchrl_udac.envs.stochastic_rewards import PRESETS
    from torchrl_udac.trainers.builder import check_udac_distortion

    _ = config.method_key  # raises on an unknown method
    if config.dataset_id is None and config.recipe not in RECIPES:
        raise ValueError(
            f"Unknown --recipe {config.recipe!r}: choose one of {', '.join(RECIPES)}, or pass "
            "--dataset-id."
        )
    if config.reward_preset is not None and config.reward_preset not in PRESETS:
        raise ValueError(
            f"--reward-preset must be one of {', '.join(PRESETS)} (or none), got "
            f"{config.reward_preset!r}."
        )
    for name, allowed in (
        ("label", _LABELS),
        ("estimator", _ESTIMATORS),
        ("critic_reduction", _CRITIC_REDUCTIONS),
        ("logger", _LOGGERS),
    ):
        if getattr(config, name) not in allowed:
            raise ValueError(
                f"{_flag(name)} must be one of {', '.join(allowed)}, got {getattr(config, name)!r}."
            )
    try:
        check_udac_distortion(
            config.distortion, config.parsed_distortion_params(), config.estimator
        )
    except (TypeError, ValueError) as err:
        raise ValueError(f"--distortion {config.distortion!r}: {err}") from None
    try:
        torch.device(config.device)
    except RuntimeError as err:
        raise ValueError(f"--device {config.device!r} is not a torch device: {err}") from None


check_numbers = _check_numbers
check_names = _check_names
