"""Reloading a checkpoint of ``udac train`` and evaluating it as its run did: the rebuilt policy
and loss, the run's evaluation environment, and its final evaluation repeated."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from torchrl_udac.trainers.threads import torch_threads

__all__ = [
    "evaluate_checkpoint",
    "evaluation_env",
    "load_trained",
    "make_eval_env",
    "report_checkpoint",
]


def _make_eval_env(
    env_id: str,
    reward_preset: str | None,
    device: str,
    stats: Any,
    num_envs: int | None = 1,
    level: str = "medium",
    episodes: int = 1,
):
    """The evaluation environment of ``episodes`` episodes (``num_envs``: ``--eval-num-envs``)."""
    from torchrl_udac.evaluation import make_evaluation_env

    return make_evaluation_env(
        env_id,
        num_episodes=episodes,
        num_envs=num_envs,
        reward_preset=reward_preset,
        level=level,
        device=device,
        observation_stats=stats,
    )


def load_trained(
    path: str | os.PathLike,
    *,
    device: str | torch.device = "cpu",
    guidance_scale: float | None = None,
    action_candidates: int | None = None,
) -> tuple[Any, Any, dict[str, Any]]:
    """Rebuilds the policy and the loss module of a ``udac train`` checkpoint.

    Returns ``(policy, loss, payload)``: the policy and the loss carry the checkpoint's weights
    (on ``device``), and ``payload`` is the checkpoint (see :mod:`torchrl_udac.trainers`), whose
    ``"config"`` is the run's :class:`TrainConfig` as a dictionary. ``guidance_scale`` replaces the
    run's classifier guidance scale and ``action_candidates`` the number of actions its policy
    chooses from (UDAC only; see :func:`~torchrl_udac.trainers.udac_policy`).
    """
    from torchrl_udac.baselines import is_baseline, make_method
    from torchrl_udac.trainers import check_state_dict_matches, load_checkpoint

    path = Path(path)
    payload = load_checkpoint(path, map_location=device)
    extra = payload["extra"]
    if "model" not in extra or "env_id" not in extra:
        raise ValueError(f"{path} was not written by `udac train` (no model/env description).")
    model = dict(extra["model"])
    method = model.pop("method", "udac")
    obs_dim, act_dim = model.pop("observation_dim"), model.pop("action_dim")
    low, high = model.pop("action_low"), model.pop("action_high")
    overrides = {"guidance_scale": guidance_scale, "action_candidates": action_candidates}
    for name, value in overrides.items():
        if value is None:
            continue
        if is_baseline(method):
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{name} ({flag}) applies to UDAC, not to {method}.")
        model[name] = value
    algorithm = make_method(method, obs_dim, act_dim, low, high, **model)
    policy, loss = algorithm.policy, algorithm.loss
    check_state_dict_matches(loss, payload["loss"], what=f"checkpoint {path}")
    loss.load_state_dict(payload["loss"])
    loss.to(device)
    policy.to(device)
    return policy, loss, payload


def _observation_stats(extra: Mapping[str, Any]):
    """The observation normalisation (``loc``, ``scale``) a checkpoint's run used, or ``None``."""
    from tensordict import TensorDict

    stats = extra.get("observation_stats")
    return None if stats is None else TensorDict(stats, batch_size=[])


def evaluation_env(
    payload: Mapping[str, Any],
    *,
    device: str | torch.device = "cpu",
    episodes: int | None = None,
):
    """The evaluation environment of a ``udac train`` checkpoint (the ``payload`` that
    :func:`load_trained` returns), built as the run built it for its final evaluation (or for
    ``episodes`` episodes): same task, reward preset, batch of environments and observation
    normalisation. ``udac evaluate`` uses it."""
    extra, config = payload["extra"], payload["config"]
    return _make_eval_env(
        extra["env_id"],
        config.get("reward_preset"),
        str(device),
        _observation_stats(extra),
        config.get("eval_num_envs", 1),
        extra.get("reward_level", "medium"),
        episodes=episodes if episodes is not None else config.get("eval_episodes", 100),
    )


def evaluate_checkpoint(
    payload: Mapping[str, Any],
    policy,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    threads: int | None = None,
    deterministic: bool = True,
    alpha: float = 0.1,
    device: str | torch.device = "cpu",
):
    """Evaluates ``policy`` as the ``udac train`` run of ``payload`` (what :func:`load_trained`
    returns) evaluated it, with observations recorded: on :func:`evaluation_env`, over
    ``episodes`` episodes from ``seed`` (``None``: the run's ``--eval-episodes`` and
    ``--eval-seed``), on ``threads`` torch threads (``None``: the run's ``--threads``). The
    environment is closed before it returns and the caller's thread count is kept. With the
    defaults this repeats the run's final evaluation, the returns of its ``results.json``.

    Returns the :class:`~torchrl_udac.evaluation.EvaluationResult`. ``udac evaluate`` uses it.
    """
    from torchrl_udac.evaluation import evaluate_policy

    config = payload["config"]
    episodes = episodes if episodes is not None else config.get("eval_episodes", 100)
    seed = seed if seed is not None else config.get("eval_seed", 0)
    threads = threads if threads is not None else config.get("threads")
    with torch_threads(threads):  # closing the environment inside keeps the caller's count
        env = evaluation_env(payload, device=device, episodes=episodes)
        try:
            return evaluate_policy(
                env,
                policy,
                num_episodes=episodes,
                seed=seed,
                deterministic=deterministic,
                alpha=alpha,
                record_observations=True,
            )
        finally:
            env.close()


make_eval_env = _make_eval_env
observation_stats = _observation_stats


def report_checkpoint(
    checkpoint: str | os.PathLike,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    output_dir: str | os.PathLike | None = None,
    device: str = "cpu",
    threads: int | None = None,
    guidance_scale: float | None = None,
    action_candidates: int | None = None,
    risk_level: float | None = None,
    plots: bool = True,
    stochastic: bool = False,
) -> dict[str, Any]:
    """Evaluates a ``udac train`` checkpoint and writes its report, as ``udac evaluate`` does:
    the run's final evaluation repeated (``episodes`` and ``seed`` default to the run's), at
    ``risk_level`` for a risk-conditioned model (refused outside its range, before any episode),
    with the policy choosing among ``action_candidates`` actions when given,
    under TorchRL's RANDOM exploration when ``stochastic``; the table, ``results.json`` and
    figures go into ``output_dir`` (default ``<run>/evaluation``, or
    ``<run>/evaluation-risk-<level>``). Returns the report's summary."""
    from torchrl_udac.evaluation.report import _display_name, _finish

    path = Path(checkpoint)
    actor, _, payload = load_trained(
        path, device=device, guidance_scale=guidance_scale, action_candidates=action_candidates
    )
    extra, config = payload["extra"], payload["config"]
    if risk_level is not None:
        from torchrl_udac.modules import at_risk_level

        actor = at_risk_level(actor, risk_level)
    result = evaluate_checkpoint(
        payload,
        actor,
        episodes=episodes,
        seed=seed,
        threads=threads,
        deterministic=not stochastic,
        device=device,
    )
    folder = "evaluation" if risk_level is None else f"evaluation-risk-{risk_level:g}"
    return _finish(
        result,
        env_id=extra["env_id"],
        method=config.get("name") or _display_name(config.get("method", "udac")),
        output_dir=Path(output_dir) if output_dir else path.parent / folder,
        history=extra.get("evaluations", []),
        plots=plots,
        observation_stats=_observation_stats(extra),
        extra={
            "checkpoint": str(path),
            "step": payload["step"],
            "seed": config.get("seed"),
            "risk_level": risk_level,
        },
    )
