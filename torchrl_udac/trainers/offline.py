"""Offline UDAC training on a fixed dataset, run by TorchRL's :class:`~torchrl.trainers.Trainer`.

TorchRL's ``Trainer`` drives its loop from a collector. An offline run collects nothing, so
:class:`OfflineCollector` yields one empty batch per gradient step and the ``Trainer`` runs one
optimisation step per batch; the batch it trains on is sampled from the dataset's replay buffer
in the ``"process_optim_batch"`` hook, the gradient step itself is :class:`UDACStepper` (critics,
then diffusion model and classifier, then actor, then the soft target update: the targets move
once per gradient step, not once per outer iteration as with ``Trainer``'s
``target_net_updater``), and logging, evaluation and checkpoints run in the ``"post_steps"``
hook. The ``Trainer``'s own progress bar, logging and checkpointing are switched off: the
progress bar here shows the losses, the logger receives every metric under its gradient step,
and checkpoints hold what resuming needs (see :mod:`torchrl_udac.trainers.checkpoint`).

A non-finite loss, gradient or parameter stops the run with a
:class:`~torchrl_udac.trainers.NonFiniteError` naming it and the step (the stepper's guard,
:mod:`torchrl_udac.trainers.guards`), and a checkpoint whose networks, targets or optimiser
states hold a NaN or an infinity is never written: the last finite checkpoint stays.
"""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.objectives import LossModule
from torchrl.record.loggers import Logger
from torchrl.trainers import Trainer
from torchrl.trainers.trainers import OptimizationStepper
from tqdm.auto import tqdm

from torchrl_udac.evaluation import EvaluationResult, evaluate_policy
from torchrl_udac.objectives import UDACLoss
from torchrl_udac.trainers.resumable import ResumableMixin
from torchrl_udac.trainers.stepper import UDACStepper

__all__ = ["OfflineCollector", "OfflineTrainer", "seed_everything"]


def seed_everything(seed: int) -> None:
    """Seeds torch, NumPy and Python's ``random``."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


class OfflineCollector:
    """A collector for TorchRL's ``Trainer`` that collects nothing: ``num_batches`` empty batches.

    Each batch has batch size ``[1]``, so the ``Trainer`` counts one "frame" per batch.

    Examples:
        >>> [td.batch_size for td in OfflineCollector(2)]
        [torch.Size([1]), torch.Size([1])]
    """

    init_random_frames = 0

    def __init__(self, num_batches: int) -> None:
        if num_batches < 0:
            raise ValueError(f"num_batches must be >= 0, got {num_batches}.")
        self.num_batches = int(num_batches)

    def __iter__(self):
        for _ in range(self.num_batches):
            yield TensorDict({}, batch_size=[1])

    def __len__(self) -> int:
        return self.num_batches

    def shutdown(self) -> None:
        """Nothing to release."""


def _scalars(metrics: TensorDictBase | Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for key, value in metrics.items():
        if isinstance(value, torch.Tensor) and value.numel() == 1:
            out[key if isinstance(key, str) else "/".join(key)] = float(value)
    return out


#: steps between two refreshes of the progress bar's losses when no training record is logged
_PROGRESS_INTERVAL = 10


def _check_schedule(
    total_steps: int,
    *,
    log_interval: int,
    eval_interval: int,
    checkpoint_interval: int,
    has_eval_env: bool,
) -> None:
    """Refuses a step count or interval of :class:`OfflineTrainer` that cannot run."""
    if int(total_steps) != total_steps or total_steps < 0:
        raise ValueError(f"total_steps must be a non-negative integer, got {total_steps}.")
    for name, value in (
        ("log_interval", log_interval),
        ("eval_interval", eval_interval),
        ("checkpoint_interval", checkpoint_interval),
    ):
        if int(value) != value or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value}.")
    if eval_interval and not has_eval_env:
        raise ValueError("eval_interval > 0 needs an eval_env.")


def _check_warmup(stepper: OptimizationStepper, total_steps: int) -> None:
    """Refuses a stepper whose steps before the actor's first update (its
    ``classifier_pretrain_steps`` and ``actor_warmup_steps``, where it has them) exceed the run."""
    pretrain = getattr(stepper, "classifier_pretrain_steps", 0)
    warmup = getattr(stepper, "actor_warmup_steps", 0)
    if pretrain + warmup > total_steps:
        raise ValueError(
            f"classifier_pretrain_steps + actor_warmup_steps ({pretrain} + {warmup}) cannot "
            f"exceed total_steps ({total_steps})."
        )


def _gradient_step(
    loss: UDACLoss | LossModule,
    stepper: OptimizationStepper | None,
    step_arguments: Mapping[str, Any],
) -> OptimizationStepper:
    """The given ``stepper``, or a :class:`UDACStepper` of ``loss`` with ``step_arguments``;
    refuses step arguments beside a given stepper, which would silently not apply."""
    if stepper is None:
        return UDACStepper(loss, **step_arguments)
    if step_arguments:
        raise ValueError(
            f"{', '.join(step_arguments)}: arguments of the UDAC step, which the given stepper "
            "replaces; configure the stepper itself and leave them at their defaults (not passed)."
        )
    return stepper


class OfflineTrainer(ResumableMixin):
    """Trains UDAC offline from a replay buffer, with evaluation, logging and checkpoints.

    Any other TorchRL loss module trains the same way when its gradient step is given as
    ``stepper`` (see :mod:`torchrl_udac.baselines`).

    Args:
        loss (UDACLoss or LossModule): the loss module (e.g. from
            :func:`~torchrl_udac.trainers.make_udac`); checkpoints hold its ``state_dict``.
        replay_buffer: a TorchRL replay buffer over the dataset; ``sample()`` gives one batch.

    Keyword Args:
        total_steps (int): gradient steps of the run, classifier pre-training included.
        seed (int, optional): seeds torch, NumPy and ``random`` when a run starts from step 0.
        device: where batches are moved before the step. Defaults to ``"cpu"``.
        logger (torchrl Logger, optional): receives every metric (``train/...`` every
            ``log_interval`` steps, ``eval/...`` at each evaluation).
        log_interval (int): steps between two logged training records. Defaults to 100.
        eval_env (EnvBase, optional): environment of the periodic evaluation.
        eval_interval (int): steps between evaluations (0: none). Defaults to 0.
        eval_episodes (int): episodes per periodic evaluation. Defaults to 10.
        eval_seed (int): seed of each periodic evaluation. Defaults to 0.
        checkpoint_path (path, optional): file of the latest checkpoint.
        checkpoint_interval (int): steps between checkpoints (0: only at the end). Defaults to 0.
        config (mapping, optional): stored in the checkpoint (plain types).
        extra (mapping, optional): more checkpoint content (tensors, plain types).
        progress_bar (bool): show a tqdm bar with the current losses. Defaults to ``True``.
        on_evaluation (callable, optional): called with ``(step, EvaluationResult)``.
        stepper (OptimizationStepper, optional): the gradient step to run instead of a
            :class:`UDACStepper` of ``loss`` (e.g. a baseline's
            :class:`~torchrl_udac.baselines.LossStepper`). It must offer ``steps_done``,
            ``last_output`` and ``state_dict()``/``load_state_dict()`` with ``"steps_done"`` and
            ``"optimizers"`` entries, as :class:`UDACStepper` does. Where it has
            ``classifier_pretrain_steps`` and ``actor_warmup_steps``, together they may not
            exceed ``total_steps``.
        policy (module, optional): the evaluated policy. Defaults to ``loss.actor_network``.
        **step_arguments: without a ``stepper``, the arguments of the :class:`UDACStepper`
            built for ``loss`` (``critic_lr``, ``behavior_lr``, ``actor_lr``, ``tau``,
            ``clip_grad_norm``, ``classifier_pretrain_steps``, ``actor_warmup_steps``,
            ``check_finite_every``), with its defaults; beside a ``stepper`` they raise
            ``ValueError`` (configure the stepper itself).

    Examples:
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from torchrl_udac.trainers.builder import make_udac
        >>> actor, critic, loss = make_udac(3, 2, hidden=8, num_steps=2)
        >>> data = TensorDict({
        ...     "observation": torch.randn(16, 3), "action": torch.rand(16, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(16, 3), ("next", "reward"): torch.randn(16, 1),
        ...     ("next", "done"): torch.zeros(16, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(16, 1, dtype=torch.bool)}, batch_size=[16])
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(16), batch_size=4)
        >>> _ = rb.extend(data)
        >>> trainer = OfflineTrainer(loss, rb, total_steps=3, seed=0, progress_bar=False)
        >>> trainer.train()["step"]
        3
    """

    #: a signal number once a signal asked the run to stop; it stops after the current step
    stop_requested: int | None = None

    def __init__(
        self,
        loss: UDACLoss | LossModule,
        replay_buffer: Any,
        *,
        total_steps: int,
        seed: int | None = None,
        device: str | torch.device = "cpu",
        logger: Logger | None = None,
        log_interval: int = 100,
        eval_env: EnvBase | None = None,
        eval_interval: int = 0,
        eval_episodes: int = 10,
        eval_seed: int = 0,
        checkpoint_path: str | os.PathLike | None = None,
        checkpoint_interval: int = 0,
        config: Mapping[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
        progress_bar: bool = True,
        on_evaluation: Callable[[int, EvaluationResult], None] | None = None,
        stepper: OptimizationStepper | None = None,
        policy: TensorDictModuleBase | None = None,
        **step_arguments: Any,
    ) -> None:
        _check_schedule(
            total_steps,
            log_interval=log_interval,
            eval_interval=eval_interval,
            checkpoint_interval=checkpoint_interval,
            has_eval_env=eval_env is not None,
        )
        self.loss = loss
        self.replay_buffer = replay_buffer
        self.total_steps = int(total_steps)
        self.stepper = _gradient_step(loss, stepper, step_arguments)
        _check_warmup(self.stepper, self.total_steps)
        self._policy = policy
        self.device = torch.device(device)
        self.logger = logger
        self.log_interval = int(log_interval)
        self.eval_env = eval_env
        self.eval_interval = int(eval_interval)
        self.eval_episodes = int(eval_episodes)
        self.eval_seed = int(eval_seed)
        self.checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
        self.checkpoint_interval = int(checkpoint_interval)
        self.config = dict(config or {})
        self.extra = dict(extra or {})
        self.progress_bar = progress_bar
        self.on_evaluation = on_evaluation
        self.evaluations: list[dict[str, float]] = []
        self.wall_time = 0.0
        self._pbar = None
        if seed is not None:
            seed_everything(seed)

    @property
    def step(self) -> int:
        """Gradient steps done."""
        return self.stepper.steps_done

    @property
    def last_metrics(self) -> dict[str, float]:
        """The scalar metrics of the latest gradient step (losses, gradient norms, diagnostics)."""
        return _scalars(self.stepper.last_output)

    @property
    def policy(self):
        """The evaluated policy (a TorchRL module writing ``"action"``): the ``policy`` given,
        else the loss module's actor."""
        return self._policy if self._policy is not None else self.loss.actor_network

    # ------------------------------------------------------------------ training
    def evaluate(
        self, num_episodes: int | None = None, *, env: EnvBase | None = None, **kwargs: Any
    ) -> EvaluationResult:
        """:func:`~torchrl_udac.evaluation.evaluate_policy` of the current policy on ``env``
        (default ``eval_env``; e.g. a larger batch for a final evaluation), ``eval_episodes``
        episodes, seed ``eval_seed`` unless given."""
        env = env if env is not None else self.eval_env
        if env is None:
            raise ValueError("No eval_env to evaluate on.")
        kwargs.setdefault("seed", self.eval_seed)
        return evaluate_policy(
            env,
            self.policy,
            num_episodes=self.eval_episodes if num_episodes is None else num_episodes,
            **kwargs,
        )

    def _sample(self, batch: TensorDictBase) -> TensorDictBase:
        return self.replay_buffer.sample().to(self.device)

    def _after_step(self) -> None:
        if self.stop_requested is not None:  # a signal asked for a stop: here, between steps
            raise SystemExit(128 + self.stop_requested)
        step = self.step
        # the step's metrics stay on the device until a record or the progress bar reads them:
        # a float() of each one per step would wait for the device at every step on a GPU
        shown_every = self.log_interval or _PROGRESS_INTERVAL
        metrics = None
        if step % shown_every == 0 or step == self.total_steps:
            metrics = _scalars(self.stepper.last_output)
        if self.logger is not None and self.log_interval and step % self.log_interval == 0:
            for key, value in metrics.items():
                self.logger.log_scalar(f"train/{key}", value, step=step)
        if self.eval_interval and step % self.eval_interval == 0:
            result = self.evaluate()
            record = {"step": step, **result.metrics}
            self.evaluations.append(record)
            if self.logger is not None:
                for key, value in result.metrics.items():
                    self.logger.log_scalar(f"eval/{key}", value, step=step)
            if self.on_evaluation is not None:
                self.on_evaluation(step, result)
        if (
            self.checkpoint_path is not None
            and self.checkpoint_interval
            and step % self.checkpoint_interval == 0
        ):
            self.save()
        if self._pbar is not None:
            self._pbar.update(1)
        if self._pbar is not None and metrics is not None:
            shown = {
                k.removeprefix("loss_"): f"{v:.3g}"
                for k, v in metrics.items()
                if k.startswith("loss_")
            }
            if self.evaluations:
                shown["eval"] = f"{self.evaluations[-1]['mean']:.3g}"
            self._pbar.set_postfix(shown, refresh=False)

    def train(self) -> dict[str, Any]:
        """Runs the remaining gradient steps (all of them, or those after :meth:`resume`).

        Returns:
            ``{"step", "wall_time", "updates_per_second", "metrics", "evaluations"}``.
        """
        remaining = self.total_steps - self.step
        stepper = self.stepper
        trainer = Trainer(
            collector=OfflineCollector(remaining),
            total_frames=max(remaining, 1),
            frame_skip=1,
            optim_steps_per_batch=1,
            loss_module=self.loss,
            optimization_stepper=stepper,
            logger=None,
            progress_bar=False,
            save_trainer_interval=10**12,
            log_interval=10**12,
            auto_log_optim_steps=False,
        )
        trainer.register_op("process_optim_batch", self._sample)
        trainer.register_op("post_steps", self._after_step)
        if self.progress_bar:
            self._pbar = tqdm(total=self.total_steps, initial=self.step, desc="udac", leave=True)
        start = time.perf_counter()
        try:
            trainer.train()
        finally:
            if self._pbar is not None:
                self._pbar.close()
                self._pbar = None
        self.wall_time = time.perf_counter() - start
        if self.checkpoint_path is not None:
            self.save()
        return {
            "step": self.step,
            "wall_time": self.wall_time,
            "updates_per_second": remaining / self.wall_time if self.wall_time > 0 else 0.0,
            "metrics": self.last_metrics,
            "evaluations": list(self.evaluations),
        }
