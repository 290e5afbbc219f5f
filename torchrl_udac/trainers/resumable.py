"""Checkpoints of an :class:`~torchrl_udac.trainers.OfflineTrainer`: writing one, and resuming
from one exactly where the run stopped."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from torchrl_udac.trainers.checkpoint import (
    CheckpointError,
    check_state_dict_matches,
    load_checkpoint,
    save_checkpoint,
    set_rng_state,
)
from torchrl_udac.trainers.guards import check_finite, floating_tensors

__all__ = ["ResumableMixin"]


class ResumableMixin:
    """:meth:`save` and :meth:`resume` of :class:`~torchrl_udac.trainers.OfflineTrainer`, which
    provides the attributes they read (``loss``, ``stepper``, ``replay_buffer``,
    ``checkpoint_path``, ``total_steps``, ``config``, ``extra``, ``evaluations``, ``step``)."""

    def _sampler_state(self) -> dict[str, Any]:
        sampler = getattr(self.replay_buffer, "sampler", None)
        state: dict[str, Any] = {}
        if sampler is not None and hasattr(sampler, "state_dict"):
            state["sampler"] = sampler.state_dict()
        rng = getattr(self.replay_buffer, "_rng", None)
        if isinstance(rng, torch.Generator):
            state["generator"] = rng.get_state()
        return state

    def save(self, path: str | os.PathLike | None = None) -> Path:
        """Writes a checkpoint (atomically) to ``path`` or ``checkpoint_path``.

        Raises:
            NonFiniteError: when a network, target network or optimiser state holds a NaN or an
                infinity; nothing is written, so the file keeps the last finite checkpoint.
        """
        path = path if path is not None else self.checkpoint_path
        if path is None:
            raise ValueError("No checkpoint path: pass one or set checkpoint_path.")
        optimizers = self.stepper.state_dict()["optimizers"]
        state = {"loss": self.loss.state_dict(), "optimizers": optimizers}
        check_finite(
            dict(floating_tensors(state)),
            step=self.step,
            what="checkpoint",
            hint=f"Refusing to write it: {path} keeps the last finite checkpoint.",
        )
        return save_checkpoint(
            path,
            step=self.step,
            loss=self.loss,
            optimizers=optimizers,
            sampler_state=self._sampler_state(),
            config=self.config,
            extra={**self.extra, "evaluations": self.evaluations},
        )

    def resume(self, path: str | os.PathLike | None = None) -> int:
        """Loads a checkpoint (networks, targets, optimisers, sampler, RNG states, step) so that
        :meth:`train` continues the run exactly where it stopped. Returns the step.

        Raises:
            CheckpointError: when the file is corrupt or does not fit this trainer's model.
        """
        path = path if path is not None else self.checkpoint_path
        if path is None:
            raise ValueError("No checkpoint path: pass one or set checkpoint_path.")
        # On the CPU: RNG and sampler states must be CPU tensors; the loss and the optimisers
        # copy their entries onto their parameters' device.
        payload = load_checkpoint(path, map_location="cpu")
        check_state_dict_matches(self.loss, payload["loss"], what=f"checkpoint {path}")
        if payload["step"] > self.total_steps:
            raise CheckpointError(
                f"Checkpoint {path} is at step {payload['step']}, beyond this run's "
                f"total_steps={self.total_steps}."
            )
        self.loss.load_state_dict(payload["loss"])
        try:
            self.stepper.load_state_dict(
                {"steps_done": payload["step"], "optimizers": payload["optimizers"]}
            )
        except (ValueError, KeyError, RuntimeError) as err:
            raise CheckpointError(f"Checkpoint {path} does not fit this trainer: {err}") from err
        sampler_state = payload["sampler"]
        if "sampler" in sampler_state:
            self.replay_buffer.sampler.load_state_dict(sampler_state["sampler"])
        if "generator" in sampler_state:
            self.replay_buffer._rng.set_state(sampler_state["generator"])
        set_rng_state(payload["rng"])
        self.evaluations = list(payload["extra"].get("evaluations", []))
        return self.step
