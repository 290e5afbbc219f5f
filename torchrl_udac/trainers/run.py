"""One training run from a :class:`~torchrl_udac.trainers.config.TrainConfig`, end to end: the
dataset built or reused, the method trained by :class:`~torchrl_udac.trainers.OfflineTrainer`,
its final evaluation, and the report written into the run's folder. ``udac train`` is this
function behind its flags.
"""

from __future__ import annotations

import contextlib
import json
import signal
from collections.abc import Callable, Iterator
from dataclasses import asdict
from functools import partial
from pathlib import Path
from typing import Any

import torch

from torchrl_udac._atomic import atomic_write_text
from torchrl_udac.trainers.config import TrainConfig
from torchrl_udac.trainers.reload import _make_eval_env
from torchrl_udac.trainers.resume import _check_resumable, _check_same_data
from torchrl_udac.trainers.run_data import _describe_data, _load_data, _RunData
from torchrl_udac.trainers.threads import _close_keeping_threads, torch_threads
from torchrl_udac.trainers.validation import _LOGGERS

__all__ = ["run_training", "terminate_cleanly"]


def run_training(config: TrainConfig) -> dict[str, Any]:
    """Trains, evaluates and reports the run that ``config`` describes (what ``udac train``
    does), and returns its summary, the content of its ``results.json``.

    The config is validated first (:meth:`TrainConfig.validate`), before any dataset is built
    or file written. The run goes on ``config.threads`` torch threads, holding the lock of its
    ``output_dir``; the caller's count is back afterwards (a notebook or a grid run in one
    process keeps its own). A SIGTERM ends the run like a Ctrl-C (``SystemExit``), so that the
    dataset's scratch copy is removed and the lock released. Started by ``torchrun``, the run is
    data-parallel over its processes (see :mod:`torchrl_udac.trainers.distributed`); only rank 0
    holds the lock, writes files and returns the results (the other ranks return ``{}``).

    Examples:
        >>> run_training(TrainConfig(distortion="cvarr"))
        Traceback (most recent call last):
        ...
        ValueError: --distortion 'cvarr': Unknown distortion 'cvarr'; choose one of ['cpw', 'cvar', 'neutral', 'pow', 'wang'].
    """  # noqa: E501
    from torchrl_udac._run_folder import lock_run_folder
    from torchrl_udac.trainers.distributed import DataParallel

    config.validate()  # before any dataset is built or file written
    parallel = DataParallel.from_env(config.device)
    try:
        parallel.share(config.batch_size)
        lock = lock_run_folder(config.output_dir) if parallel.is_main else contextlib.nullcontext()
        with terminate_cleanly(), torch_threads(config.threads), lock:
            return _train_validated(config, parallel)
    finally:
        parallel.close()


#: The trainer that runs now, if any: a SIGTERM asks it to stop after its current step.
_TRAINING: list[Any] = []


@contextlib.contextmanager
def terminate_cleanly() -> Iterator[None]:
    """Within the block, SIGTERM raises ``SystemExit(143)`` in the main thread (elsewhere it is
    left alone), so that ``finally`` blocks and exit handlers run (``udac train`` and ``udac
    collect``: a stopped build removes its staging folder). While a trainer runs (see
    :data:`_TRAINING`), it stops at the end of the gradient step under way instead: an exception
    raised from a signal handler deep inside an update (in autograd, say) may reach the top as
    another exception."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _exit(signum: int, frame: Any) -> None:
        if _TRAINING:
            _TRAINING[-1].stop_requested = signum
            return
        raise SystemExit(128 + signum)

    before = signal.signal(signal.SIGTERM, _exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def _make_logger(kind: str, output_dir: Path):
    """The TorchRL logger named ``kind``, writing under ``output_dir/logs``."""
    from torchrl.record.loggers import get_logger

    if kind not in _LOGGERS:
        raise ValueError(f"--logger must be one of {_LOGGERS}, got {kind!r}.")
    try:
        return get_logger(kind, logger_name=str(output_dir), experiment_name="logs")
    except ImportError as err:
        raise ImportError(
            f"--logger {kind} needs its package (`pip install {kind}`); --logger csv needs none."
        ) from err


def _check_run_folder(config: TrainConfig, main_rank: bool) -> tuple[Path, bool, str | None]:
    """The run's checkpoint, whether the run resumes from it and the digest of the data it was
    trained on; refuses a folder that holds a run unless ``--resume`` or ``--overwrite``, and a
    checkpoint whose settings differ (before any data is built)."""
    from torchrl_udac.trainers import load_checkpoint

    output_dir = Path(config.output_dir)
    held = [name for name in ("checkpoint.pt", "results.json") if (output_dir / name).is_file()]
    if held and not (config.resume or config.overwrite) and main_rank:
        raise FileExistsError(
            f"{output_dir} holds a run ({', '.join(held)}); pass --resume to continue it, "
            "--overwrite to start over and replace it, or another --output-dir."
        )
    checkpoint = output_dir / "checkpoint.pt"
    resuming = config.resume and checkpoint.is_file()
    trained_on = None
    if resuming:  # before any data is built: the checkpoint's settings and its digest
        payload = load_checkpoint(checkpoint)
        _check_resumable(checkpoint, payload["config"], payload["step"], config)
        trained_on = payload["extra"].get("dataset_sha256")
        del payload
    return checkpoint, resuming, trained_on


def _build_method(
    config: TrainConfig, run_data: _RunData, device: torch.device
) -> tuple[Any, dict[str, Any]]:
    """The method's :class:`~torchrl_udac.baselines.OfflineAlgorithm` (loss module and policy
    on ``device``) and the builder's arguments the checkpoint records."""
    from torchrl_udac.baselines import make_method

    method = config.method_key
    algorithm = make_method(
        method,
        run_data.obs_dim,
        run_data.act_dim,
        run_data.low,
        run_data.high,
        **config.builder_kwargs(),
    )
    algorithm.stepper.check_finite_every = config.check_finite_every  # baselines take it here
    algorithm.loss.to(device)
    algorithm.policy.to(device)
    return algorithm, {"method": method, **algorithm.config}


def _checkpoint_extra(run_data: _RunData, model_kwargs: dict[str, Any]) -> dict[str, Any]:
    """What a checkpoint records beside the networks, to rebuild and evaluate the method."""
    act_dim, stats = run_data.act_dim, run_data.stats
    return {
        "model": {
            "observation_dim": run_data.obs_dim,
            "action_dim": act_dim,
            "action_low": torch.as_tensor(run_data.low).expand(act_dim).clone(),
            "action_high": torch.as_tensor(run_data.high).expand(act_dim).clone(),
            **model_kwargs,
        },
        "dataset_id": run_data.dataset_id,
        "dataset_sha256": run_data.digest,
        "env_id": run_data.env_id,
        "reward_level": run_data.level,
        "observation_stats": None if stats is None else stats.to_dict(),
    }


def _make_trainer(
    config: TrainConfig,
    parallel: Any,
    run_data: _RunData,
    env: Any,
    checkpoint: Path,
    device: torch.device,
):
    """The run's :class:`~torchrl_udac.trainers.OfflineTrainer`, from the same seeds and
    networks on every rank; with ``--overwrite``, the old run's files are set aside first."""
    from torchrl_udac._run_folder import set_aside
    from torchrl_udac.evaluation.report import _write_csv
    from torchrl_udac.trainers import OfflineTrainer, seed_everything

    main_rank = parallel.is_main
    output_dir = Path(config.output_dir)
    seed_everything(config.seed)
    algorithm, model_kwargs = _build_method(config, run_data, device)
    parallel.broadcast(algorithm.loss)  # every rank starts from rank 0's networks
    if config.overwrite and main_rank:  # the old run's files go before the new run's
        moved = set_aside(output_dir)
        if moved is not None:
            print(f"[udac] --overwrite: the previous run's files are now in {moved}")
    history_file = output_dir / "eval_history.csv"
    trainer = OfflineTrainer(
        **algorithm.trainer_kwargs(),  # the loss, its gradient step and the policy
        replay_buffer=run_data.buffer,
        total_steps=config.steps,
        seed=parallel.seed(config.seed),
        device=device,
        logger=_make_logger(config.logger, output_dir) if main_rank else None,
        log_interval=config.log_interval,
        eval_env=env,
        eval_interval=config.eval_interval if main_rank else 0,
        eval_episodes=config.eval_interval_episodes,
        eval_seed=config.eval_seed,
        checkpoint_path=checkpoint if main_rank else None,  # rank 0 alone writes
        checkpoint_interval=config.checkpoint_interval,
        config=asdict(config),
        extra=_checkpoint_extra(run_data, model_kwargs),
        progress_bar=config.progress and main_rank,
        on_evaluation=lambda step, result: _write_csv(history_file, trainer.evaluations),
    )
    parallel.attach(trainer.stepper)  # gradients averaged over the ranks before each step
    return trainer


def _train_and_evaluate(
    config: TrainConfig,
    parallel: Any,
    trainer: Any,
    checkpoint: Path,
    resuming: bool,
    eval_env: Callable[..., Any],
) -> tuple[dict[str, Any], Any]:
    """Resumes (when asked), trains and, on rank 0, evaluates the final policy on an
    environment of ``eval_env`` that runs all its episodes in one batch; returns the training's
    summary and the evaluation (``None`` on the other ranks)."""
    from torchrl_udac.trainers import seed_everything

    main_rank = parallel.is_main
    if resuming:
        print(f"[udac] resuming {checkpoint} at step {trainer.resume(checkpoint)}")
        if parallel.world_size > 1:  # each rank's own stream again, from the step resumed at
            seed_everything(parallel.seed(config.seed, trainer.step))
    if main_rank:  # once a resume has been accepted, so that it describes the checkpoint
        output_dir = Path(config.output_dir)
        atomic_write_text(output_dir / "config.json", json.dumps(asdict(config), indent=1))
    start_step = trainer.step
    _TRAINING.append(trainer)
    try:
        run = trainer.train()
    finally:
        _TRAINING.remove(trainer)
    if not main_rank:
        return run, None
    rate = run["updates_per_second"]
    steps = f"{run['step']} steps"
    if start_step:  # a resumed run: this attempt's steps, time and rate
        steps = f"{run['step'] - start_step} steps (from step {start_step} to {run['step']})"
    print(f"[udac] {steps} in {run['wall_time']:.1f} s ({rate:.2f} updates/s)")
    final_env = eval_env(episodes=config.eval_episodes)  # all episodes in one batch
    try:
        result = trainer.evaluate(config.eval_episodes, env=final_env, record_observations=True)
    except BaseException:
        _close_keeping_threads(final_env, quiet=True)  # the error that stopped it is the one shown
        raise
    _close_keeping_threads(final_env)
    return run, result


def _train_validated(config: TrainConfig, parallel: Any = None) -> dict[str, Any]:
    from torchrl_udac.data import check_dataset_matches_env
    from torchrl_udac.trainers.distributed import DataParallel

    parallel = parallel or DataParallel()
    main_rank = parallel.is_main
    device = parallel.device(config.device)
    checkpoint, resuming, trained_on = _check_run_folder(config, main_rank)
    dataset_id, digest, env_id, level, buffer = _load_data(config, parallel, device)
    if resuming:
        _check_same_data(checkpoint, trained_on, dataset_id, digest)
    run_data = _describe_data(config, dataset_id, digest, env_id, level, buffer)
    eval_env = partial(
        _make_eval_env,
        run_data.env_id,
        config.reward_preset,
        device,
        run_data.stats,
        config.eval_num_envs,
        run_data.level,
    )
    # rank 0 alone evaluates
    env = eval_env(episodes=config.eval_interval_episodes) if main_rank else None
    try:
        if env is not None:  # before any network is built or step taken (rank 0 checks)
            check_dataset_matches_env(run_data.buffer, env)
        trainer = _make_trainer(config, parallel, run_data, env, checkpoint, device)
        run, result = _train_and_evaluate(config, parallel, trainer, checkpoint, resuming, eval_env)
        if not main_rank:
            return {}
    except BaseException:
        if env is not None:  # the error that stopped the run is the one shown
            _close_keeping_threads(env, quiet=True)
        raise
    if env is not None:
        _close_keeping_threads(env)
    return _report(config, run_data, trainer, run, result)


def _report(
    config: TrainConfig, run_data: _RunData, trainer: Any, run: dict[str, Any], result: Any
) -> dict[str, Any]:
    """Prints the risk table and writes ``results.json``, ``results.md`` and the figures."""
    from torchrl_udac.evaluation.report import _finish

    return _finish(
        result,
        env_id=run_data.env_id,
        method=config.display_name,
        output_dir=Path(config.output_dir),
        history=trainer.evaluations,
        plots=config.plots,
        observation_stats=run_data.stats,
        extra={
            "dataset_id": run_data.dataset_id,
            "dataset_sha256": run_data.digest,
            "algorithm": config.method_key,
            "seed": config.seed,
            "steps": run["step"],
            "train_wall_time_s": run["wall_time"],
            "updates_per_second": run["updates_per_second"],
            "config": asdict(config),
            "evaluations": trainer.evaluations,
        },
    )
