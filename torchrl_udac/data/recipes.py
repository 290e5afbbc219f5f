"""Recipes that build the benchmark datasets locally, as Minari datasets.

Every recipe is a function ``recipe(*, seed=0, budget=None, root=None, force=False) -> id``
that returns the id of the dataset it built, or of the one already stored (datasets are cached:
a recipe does nothing when its dataset exists, unless ``force``). :data:`RECIPES` maps recipe
names to them and :func:`build_dataset` is the one entry point.

* ``riskypointmass`` (after CODAC's Risky PointMass): the full replay buffer of online
  risk-neutral SAC (fixed entropy weight 0.2) on ``torchrl_udac/RiskyPointMass-v0``: 1 000
  uniform-random steps, then 99 epochs of 100 steps, one update per step: 10 900 transitions,
  terminations and time-outs stored apart. ``budget`` = transitions.
* ``riskypointmass-dsac``: the same run with the prior work's distributional behaviour policy,
  risk-neutral SAC over twin implicit quantile critics
  (:class:`~torchrl_udac.objectives.DistributionalSACLoss`, :data:`DSAC_QUANTILES` levels per
  sample), written as ``torchrl_udac/riskypointmass/dsac-replay-seed<seed>-v0``.
* ``riskypointmass-dsac32``: the same with DSAC's own :data:`DSAC_PUBLISHED_QUANTILES` levels
  per sample (about four times the compute), written as
  ``torchrl_udac/riskypointmass/dsac32-replay-seed<seed>-v0``.
* ``riskyant`` (after CODAC's Risky Ant): the same on ``torchrl_udac/RiskyAnt-v0`` with epochs
  of 200 steps, 1 000 + 5 000 x 200 = 1 000 800 transitions by default (hours of CPU).
* ``<env>-medium`` / ``<env>-expert`` / ``<env>-mixed`` for env in halfcheetah, hopper,
  walker2d (Gymnasium v5): one SAC run (learned entropy weight, 10 000 random steps, epochs of
  1 000 steps) of ``budget`` steps (default 1 000 000) with checkpoints every 5 % of the run
  after the warm-up, each evaluated on 5 deterministic episodes. *expert* = rollouts of the
  final checkpoint, *medium* = rollouts of the checkpoint whose evaluation return is closest to
  half the final one, *mixed* = the replay buffer up to that checkpoint (D4RL's
  "medium-replay"). Rollouts are ``budget`` steps of sampled (not deterministic) actions,
  complete episodes only (at least one). The SAC run is cached under the hidden folder
  ``<root>/.torchrl_udac-sac/`` so the three datasets share it.

Small budgets (below one default warm-up plus one epoch) are for tests and smoke runs: they must
be multiples of 10 and use a tenth of the budget per epoch, with two epochs of warm-up; the
MuJoCo levels then checkpoint every fifth of the run and evaluate one episode of at most
``budget`` steps.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Callable
from dataclasses import asdict
from functools import partial
from pathlib import Path
from typing import Any

from tensordict import TensorDict

from torchrl_udac.data.collectors import collect_episodes
from torchrl_udac.data.episodes import split_episodes
from torchrl_udac.data.recipe_specs import (
    _SPECS,
    DSAC_PUBLISHED_QUANTILES,
    DSAC_QUANTILES,
    MUJOCO_ENVS,
    _spec,
    recipe_dataset_id,
    recipe_env_id,
    sac_schedule,
)
from torchrl_udac.data.sac import SACConfig, train_sac
from torchrl_udac.data.store import dataset_exists, datasets_root
from torchrl_udac.data.writer import write_env_dataset
from torchrl_udac.envs import make_env

__all__ = [
    "DSAC_PUBLISHED_QUANTILES",
    "DSAC_QUANTILES",
    "MUJOCO_ENVS",
    "RECIPES",
    "build_dataset",
    "medium_checkpoint",
    "recipe_dataset_id",
    "recipe_env_id",
    "sac_schedule",
]


def _make_env(env_id: str, seed: int | None = None):
    return make_env(env_id, seed=seed)


def _target(recipe: str, seed: int, budget: int | None) -> tuple[Any, int, str]:
    """A recipe's spec, its budget (the spec's default for ``None``) and its dataset id."""
    spec = _spec(recipe)
    budget = spec.default_budget if budget is None else int(budget)
    return spec, budget, recipe_dataset_id(recipe, seed=seed, budget=budget)


def _already_built(dataset_id: str, root: Any, force: bool) -> bool:
    if dataset_exists(dataset_id, root) and not force:
        print(f"[recipe] {dataset_id} is already built; reusing it (force=True rebuilds).")
        return True
    return False


def _replay_recipe(
    recipe: str,
    *,
    seed: int = 0,
    budget: int | None = None,
    root: str | os.PathLike | None = None,
    force: bool = False,
) -> str:
    spec, budget, dataset_id = _target(recipe, seed, budget)
    if _already_built(dataset_id, root, force):
        return dataset_id
    random_steps, epoch = sac_schedule(budget, 1_000, spec.epoch)
    critic, env_id = spec.critic, spec.env_id
    config = SACConfig(
        total_steps=budget,
        random_steps=random_steps,
        steps_per_epoch=epoch,
        alpha=0.2,
        critic=critic,
        **({"num_quantiles": spec.num_quantiles} if critic == "quantile" else {}),
        seed=seed,
        log_every=max(epoch, budget // 20),
    )
    env = _make_env(env_id)
    run = train_sac(env, config)
    episodes = split_episodes(run.replay, incomplete="truncate")
    kind = spec.behaviour
    loss_name = "DistributionalSACLoss" if critic == "quantile" else "torchrl SACLoss"
    metadata = {
        "recipe": recipe,
        "seed": seed,
        "budget": budget,
        "behavior_policy": f"online {kind} (risk-neutral, fixed entropy weight 0.2), replay buffer",
        "sac_config": _jsonable(asdict(config)),
        "sac_updates": run.updates,
        "sac_wall_time_s": run.wall_time,
        "last_episode_cut_by_end_of_training": _cut(run.replay),
    }
    write_env_dataset(
        dataset_id,
        episodes,
        env,
        env_id=env_id,
        root=root,
        metadata=metadata,
        algorithm_name=f"{kind} ({loss_name}), full replay buffer",
        description=f"Replay buffer of an online {kind} run on {env_id} ({budget} transitions).",
    )
    return dataset_id


def _cut(replay: TensorDict) -> bool:
    return not bool(replay["next", "done"][-1])


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(d, default=lambda o: list(o) if isinstance(o, tuple) else str(o)))


# --------------------------------------------------------------------------- MuJoCo levels


def _run_dir(root: Any, env: str, seed: int, budget: int) -> Path:
    return datasets_root(root) / ".torchrl_udac-sac" / f"{env}-budget{budget}-seed{seed}"


def _mujoco_config(budget: int, seed: int) -> SACConfig:
    random_steps, epoch = sac_schedule(budget, 10_000, 1_000)
    small = budget < 11_000
    every = max(epoch, (budget // (5 if small else 20)) // epoch * epoch)
    return SACConfig(
        total_steps=budget,
        random_steps=random_steps,
        steps_per_epoch=epoch,
        alpha=None,
        seed=seed,
        checkpoint_every=every,
        eval_episodes=1 if small else 5,
        eval_max_steps=min(1_000, budget) if small else 1_000,
        log_every=max(epoch, budget // 50),
    )


def _mujoco_run(env: str, seed: int, budget: int, root: Any) -> dict[str, Any]:
    """Train (or reuse) the SAC run shared by the three levels of one MuJoCo task."""
    folder = _run_dir(root, env, seed, budget)
    summary_file = folder / "run.json"
    if summary_file.is_file():
        summary = json.loads(summary_file.read_text())
        summary["folder"] = str(folder)
        return summary
    env_id = MUJOCO_ENVS[env]
    config = _mujoco_config(budget, seed)
    staging = folder.with_name(f".{folder.name}.{uuid.uuid4().hex}.tmp")
    staging.mkdir(parents=True)
    try:
        run = train_sac(
            _make_env(env_id),
            config,
            eval_env=_make_env(env_id),
            checkpoint_dir=staging / "checkpoints",
        )
        run.replay.memmap(staging / "replay")
        summary = {
            "env_id": env_id,
            "seed": seed,
            "budget": budget,
            "sac_config": _jsonable(asdict(config)),
            "updates": run.updates,
            "wall_time_s": run.wall_time,
            "checkpoints": [
                {
                    "file": info.path.name,
                    "step": info.step,
                    "eval_return": info.eval_return,
                    "train_return": info.train_return,
                }
                for info in run.checkpoints
            ],
        }
        (staging / "run.json").write_text(json.dumps(summary, indent=1))
        if folder.exists():
            shutil.rmtree(folder)
        os.rename(staging, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    summary["folder"] = str(folder)
    return summary


def medium_checkpoint(checkpoints: list[dict[str, Any]]) -> dict[str, Any]:
    """The checkpoint (before the final one) whose eval return is closest to half the final's.

    Examples:
        >>> cks = [{"step": 1, "eval_return": 100.0}, {"step": 2, "eval_return": 480.0},
        ...        {"step": 3, "eval_return": 700.0}, {"step": 4, "eval_return": 1000.0}]
        >>> medium_checkpoint(cks)["step"]
        2
    """
    if len(checkpoints) < 2:
        raise ValueError("Choosing a medium checkpoint needs at least two checkpoints.")
    target = 0.5 * checkpoints[-1]["eval_return"]
    return min(checkpoints[:-1], key=lambda c: abs(c["eval_return"] - target))


def _mujoco_recipe(
    recipe: str,
    *,
    seed: int = 0,
    budget: int | None = None,
    root: str | os.PathLike | None = None,
    force: bool = False,
) -> str:
    env, level = recipe.rsplit("-", 1)
    spec, budget, dataset_id = _target(recipe, seed, budget)
    if _already_built(dataset_id, root, force):
        return dataset_id
    env_id = spec.env_id
    run = _mujoco_run(env, seed, budget, root)
    folder = Path(run["folder"])
    final = run["checkpoints"][-1]
    medium = medium_checkpoint(run["checkpoints"])
    rollout_env = _make_env(env_id)
    metadata: dict[str, Any] = {
        "recipe": recipe,
        "seed": seed,
        "budget": budget,
        "sac_config": run["sac_config"],
        "expert_checkpoint": final,
        "medium_checkpoint": medium,
    }
    if level == "mixed":
        replay = TensorDict.load_memmap(folder / "replay")[: medium["step"]]
        episodes = split_episodes(replay, incomplete="truncate")
        metadata["behavior_policy"] = f"SAC replay buffer up to step {medium['step']}"
    else:
        chosen = final if level == "expert" else medium
        policy = folder / "checkpoints" / chosen["file"]
        episodes = collect_episodes(
            rollout_env, policy, num_steps=budget, seed=seed + 1, info_keys=()
        )
        if not episodes:  # a budget shorter than one episode: keep one whole episode
            episodes = collect_episodes(
                rollout_env, policy, num_episodes=1, seed=seed + 1, info_keys=()
            )
        metadata["behavior_policy"] = f"SAC checkpoint at step {chosen['step']} (sampled actions)"
        metadata["behavior_checkpoint_eval_return"] = chosen["eval_return"]
    write_env_dataset(
        dataset_id,
        episodes,
        rollout_env,
        env_id=env_id,
        root=root,
        metadata=metadata,
        algorithm_name="SAC (torchrl SACLoss)",
        description=f"{level} data on {env_id}, built locally (budget {budget}).",
    )
    return dataset_id


def _registry() -> dict[str, Callable[..., str]]:
    recipes: dict[str, Callable[..., str]] = {}
    for name, spec in _SPECS.items():
        if spec.epoch:
            fn = partial(_replay_recipe, name)
            levels = f" ({spec.num_quantiles} quantile levels)" if spec.critic == "quantile" else ""
            fn.__doc__ = (
                f"Replay buffer of online {spec.behaviour}{levels} on {spec.env_id}, "
                f"{spec.default_budget} transitions by default (see the module docstring)."
            )
        else:
            fn = partial(_mujoco_recipe, name)
            level = name.rsplit("-", 1)[1]
            fn.__doc__ = (
                f"{level.capitalize()} dataset on {spec.env_id} (see the module docstring)."
            )
        recipes[name] = fn
    return recipes


#: Recipe name -> ``recipe(*, seed, budget, root, force) -> dataset_id``.
RECIPES: dict[str, Callable[..., str]] = _registry()


def build_dataset(
    recipe: str,
    *,
    seed: int = 0,
    budget: int | None = None,
    root: str | os.PathLike | None = None,
    force: bool = False,
) -> str:
    """Build the dataset of ``recipe`` (or reuse the stored one) and return its Minari id.

    Args:
        recipe: a key of :data:`RECIPES`.

    Keyword Args:
        seed: seed of the data collection.
        budget: recipe-specific size (transitions or SAC steps); ``None`` = the benchmark's.
        root: datasets root (default ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        force: rebuild even when the dataset is already stored.

    Returns:
        The dataset id, loadable with :func:`~torchrl_udac.data.minari.load_minari_buffer`.
    """
    if recipe not in RECIPES:
        raise KeyError(f"Unknown recipe {recipe!r}; known recipes: {', '.join(sorted(RECIPES))}.")
    return RECIPES[recipe](seed=seed, budget=budget, root=root, force=force)
