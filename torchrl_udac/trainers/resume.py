"""What ``--resume`` checks before a run continues from its checkpoint: the same settings and
the same data."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from torchrl_udac.trainers.config import RESUMABLE_SETTINGS, TrainConfig
from torchrl_udac.trainers.validation import _flag

__all__ = ["check_resumable", "check_same_data"]


def _check_resumable(
    checkpoint: Path, saved: Mapping[str, Any], step: int, config: TrainConfig
) -> None:
    """Refuses to resume the checkpoint (its ``saved`` config, at ``step``) with settings that
    differ from its own, except :data:`RESUMABLE_SETTINGS`, naming each."""
    from torchrl_udac.trainers import CheckpointError

    differ = []
    for field in fields(TrainConfig):
        if field.name in RESUMABLE_SETTINGS or (field.name == "preset" and field.name not in saved):
            continue  # a checkpoint older than presets: its settings are compared one by one
        before = saved.get(field.name, field.default)  # a setting newer than the checkpoint
        now = getattr(config, field.name)
        if field.name == "method":
            from torchrl_udac.baselines import canonical_method

            before, now = canonical_method(before), canonical_method(now)
        if before != now:
            differ.append(f"{_flag(field.name)} {now!r} (the checkpoint's: {before!r})")
    before_steps = saved.get("steps", config.steps)
    old = replace(
        config,
        steps=before_steps,
        classifier_pretrain_steps=saved.get(
            "classifier_pretrain_steps", config.classifier_pretrain_steps
        ),
    )
    if not differ and old.pretrain_steps != config.pretrain_steps:
        differ.append(
            f"--steps {config.steps} changes the classifier's pre-training from "
            f"{old.pretrain_steps} to {config.pretrain_steps} steps"
        )
    if differ:
        raise CheckpointError(
            f"--resume refuses settings that differ from those {checkpoint} was trained with: "
            f"{'; '.join(differ)}. Only {', '.join(_flag(n) for n in RESUMABLE_SETTINGS)} may "
            "change on --resume; pass the checkpoint's settings (its config.json), or start a "
            "new run in another --output-dir."
        )
    if config.steps < step:
        raise CheckpointError(
            f"{checkpoint} is at step {step}, beyond --steps {config.steps}; pass --steps "
            f"{step} or more."
        )


def _check_same_data(
    checkpoint: Path, trained_on: str | None, dataset_id: str, digest: str
) -> None:
    """Refuses to resume a run on other data than it was trained on (a rebuilt dataset, or
    arrays changed in place): ``trained_on`` is the checkpoint's digest, ``digest`` the one
    computed from the stored arrays now."""
    from torchrl_udac.trainers import CheckpointError

    if trained_on is not None and trained_on != digest:
        raise CheckpointError(
            f"{checkpoint} was trained on data with digest {trained_on}, but {dataset_id!r} "
            f"now holds data with digest {digest} (computed from its arrays): the dataset was "
            "rebuilt or changed, and another machine's kernels build other data from the same "
            "seed. Resume with the data it was trained on, or start a new run in another "
            "--output-dir."
        )


check_resumable = _check_resumable
check_same_data = _check_same_data
