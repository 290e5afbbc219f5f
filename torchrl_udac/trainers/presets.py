"""Named starting points of ``udac train``: ``--preset published`` is UDAC as the paper describes
it, and ``--preset default`` (what ``udac train`` runs without the flag) is the configuration
chosen on held-out training seeds of the shipped Risky PointMass data.

A preset only sets the defaults of the flags: any flag given on the command line (or any keyword
given to :func:`preset_config`) overrides its preset. The library's own classes keep the paper's
defaults (:class:`~torchrl_udac.trainers.TrainConfig` included); presets live here and in the
command line.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

from torchrl_udac.trainers.config import TrainConfig

__all__ = [
    "DEFAULT_PRESET",
    "PRESETS",
    "Preset",
    "describe_presets",
    "preset_config",
    "preset_values",
]


@dataclass(frozen=True)
class Preset:
    """Settings of ``udac train`` that differ from :class:`TrainConfig`'s defaults.

    Attributes:
        summary: one line on what the preset is.
        common: settings of every method (the gradient budget: every method of one table gets
            the same one).
        udac: settings of the UDAC methods only (a TorchRL baseline builds its own networks and
            targets, so these would not apply to it).
        reasons: why each setting departs from the paper, by field name.
    """

    summary: str
    common: Mapping[str, Any] = field(default_factory=dict)
    udac: Mapping[str, Any] = field(default_factory=dict)
    reasons: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        known = {f.name for f in fields(TrainConfig)}
        unknown = (set(self.common) | set(self.udac) | set(self.reasons)) - (known - {"preset"})
        if unknown:
            raise TypeError(f"Preset settings {sorted(unknown)} are not TrainConfig fields.")


#: UDAC as the paper describes it: the library's defaults (the specification's), with the
#: classifier guidance the paper samples with (scale 1) and the prior work's Risky PointMass
#: budget of 10 000 gradient steps.
_PUBLISHED = Preset(
    summary="UDAC as the paper describes it, at the prior work's budget of 10 000 steps",
    common={"steps": 10_000},
    udac={"guidance_scale": 1.0},
)

#: The configuration chosen on held-out training seeds (5, 6 and 7) of the shipped Risky
#: PointMass build, never on the reported seeds 0-4; docs/experiments/presets.md has the runs.
_DEFAULT = Preset(
    summary=(
        "the configuration chosen on held-out training seeds of the shipped Risky PointMass "
        "data; it departs from the paper as follows"
    ),
    common={"steps": 10_000, "eval_interval": 500, "checkpoint_interval": 500},
    udac={
        "action_candidates": 30,
        "n_step": 10,
        "perturbation_penalty": 0.01,
        "lam": 1.0,
        "actor_lr": 3e-4,
        "diffusion_steps": 3,
        "guidance_scale": 0.0,
        "label": "none",
    },
    reasons={
        "n_step": (
            "10-step critic targets carry the penalty of a crossing of the disc back to the "
            "states that lead there; with one-step targets the policy stays in the data's "
            "corner past the goal"
        ),
        "perturbation_penalty": (
            "a penalty on the perturbation's pre-tanh output keeps it off the bound, where its "
            "gradient vanishes and one push serves every state"
        ),
        "lam": (
            "lambda 1 (the paper: 0.25) lets the actor's correction move the behaviour's "
            "actions out of the corners where the data pushes into the walls"
        ),
        "actor_lr": (
            "3e-4 (the paper: 1e-4): on the held-out seeds the actor left the data's corner "
            "within 3 000 to 5 000 steps"
        ),
        "diffusion_steps": "3 reverse steps (the paper: 5) make each update about 20% cheaper",
        "guidance_scale": (
            "no classifier guidance (with --label none, no classifier): about 20% cheaper "
            "again; without it the held-out seed still left the corner sooner than with it"
        ),
        "label": "no guidance labels, so no classifier to train",
        "action_candidates": (
            "the policy acts with the best of 30 of its actions by the critic's CVaR value "
            "(BCQ's and Diffusion-QL's selection; the paper acts with one): on the held-out "
            "seeds 5, 6 and 7 it raised CVaR_0.1 by 0.7 to 1.0, and 50 did no better; it "
            "changes how the trained networks act, not how they train"
        ),
        "steps": "the prior work's budget, 10 000 steps",
        "eval_interval": (
            "a 10-episode evaluation every 500 steps rather than every 50 (the training is "
            "the same: evaluations run under their own seeded generator)"
        ),
        "checkpoint_interval": "a checkpoint every 500 steps rather than every 50",
    },
)

#: The presets of ``udac train --preset``, by name.
PRESETS: Mapping[str, Preset] = MappingProxyType({"default": _DEFAULT, "published": _PUBLISHED})

#: The preset ``udac train`` starts from without ``--preset``.
DEFAULT_PRESET = "default"


def _preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"Unknown preset {name!r}; choose one of {sorted(PRESETS)}.")
    return PRESETS[name]


def preset_values(name: str | None = DEFAULT_PRESET, method: str = "udac") -> dict[str, Any]:
    """The settings the preset ``name`` gives a run of ``method``: its common settings, and its
    UDAC settings when ``method`` is one of the UDAC methods. ``None`` (``udac train --preset
    none``) is no preset: none, the library's defaults as they are.

    Examples:
        >>> preset_values("published")
        {'steps': 10000, 'guidance_scale': 1.0}
        >>> preset_values("published", method="iql")
        {'steps': 10000}
        >>> preset_values(None)
        {}
        >>> preset_values("paper")
        Traceback (most recent call last):
        ...
        ValueError: Unknown preset 'paper'; choose one of ['default', 'published'].
    """
    from torchrl_udac.baselines import canonical_method, is_baseline

    if name is None:
        return {}
    preset = _preset(name)
    values = dict(preset.common)
    if not is_baseline(canonical_method(method)):
        values.update(preset.udac)
    return values


def preset_config(name: str | None = DEFAULT_PRESET, **overrides: Any) -> TrainConfig:
    """The :class:`TrainConfig` of ``udac train --preset name`` with ``overrides`` (field names
    and values) given as flags: what the command line builds, from Python.

    Examples:
        >>> config = preset_config("published", steps=500)
        >>> config.steps, config.guidance_scale, config.lam
        (500, 1.0, 0.25)
        >>> preset_config("default", method="td3bc").n_step
        1
    """
    values = preset_values(name, overrides.get("method", TrainConfig.method))
    values["preset"] = name
    values.update(overrides)
    return TrainConfig(**values)


def describe_presets() -> str:
    """The help text of ``--preset``: each preset, and what the default changes from the paper
    and why."""
    lines = []
    for name, preset in PRESETS.items():
        settings = {**preset.common, **preset.udac}
        shown = ", ".join(f"--{key.replace('_', '-')} {value}" for key, value in settings.items())
        lines.append(f"{name}: {preset.summary} ({shown})")
        for key, why in preset.reasons.items():
            lines.append(f"  --{key.replace('_', '-')}: {why}")
    return "; ".join(lines)
