"""The training data of a run: the dataset built or reused, loaded as the run trains on it
(relabelled, normalised, scaled, labelled, ``n``-step), and what the networks and the
evaluation need of it."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import torch

from torchrl_udac.trainers.config import TrainConfig
from torchrl_udac.trainers.validation import _LABELS

__all__ = ["RunData", "describe_data", "load_data"]


def _recipe_env(recipe: str) -> str:
    from torchrl_udac.data import recipe_env_id

    try:
        return recipe_env_id(recipe)
    except KeyError:
        raise ValueError(f"No environment is known for recipe {recipe!r}; pass --env-id.") from None


def _label_fn(config: TrainConfig):
    from torchrl_udac.data import no_risk_label, top_return_label

    if config.label not in _LABELS:
        raise ValueError(f"--label must be one of {_LABELS}, got {config.label!r}.")
    if config.label == "top_return":
        return top_return_label
    if config.label == "no_risk":
        return partial(no_risk_label, horizon=config.label_horizon)
    return None


@dataclass
class _RunData:
    """The training data of a run and what the networks and the evaluation need of it."""

    dataset_id: str
    digest: str
    env_id: str
    level: str
    buffer: Any
    obs_dim: int
    act_dim: int
    low: Any
    high: Any
    stats: Any


def _load_data(
    config: TrainConfig, parallel: Any, device: torch.device
) -> tuple[str, str, str, str, Any]:
    """Builds (rank 0 first) or reuses the dataset and loads it as the run trains on it:
    relabelled with the reward preset, normalised, scaled, labelled, ``n``-step. Returns the
    dataset's id, the digest of its arrays, the evaluation environment's id, the reward level
    and the replay buffer."""
    from torchrl_udac.baselines import is_baseline
    from torchrl_udac.data import dataset_digest, load_minari_buffer, resolve_dataset
    from torchrl_udac.data.relabel_buffer import relabel_buffer
    from torchrl_udac.envs import reward_level

    with parallel.main_first():  # rank 0 builds the data the others read
        dataset_id = config.dataset_id or resolve_dataset(
            config.recipe,
            seed=config.dataset_seed,
            budget=config.dataset_budget,
            root=config.datasets_root,
            source=config.dataset_source,
        )
    env_id = config.env_id or _recipe_env(config.recipe)
    level = reward_level(config.dataset_id or config.recipe)
    prepare = {
        "normalize_observations": config.normalize_observations,
        "reward_scale": config.reward_scale,
        "label_fn": None if is_baseline(config.method_key) else _label_fn(config),
        "n_steps": config.n_step,
        "gamma": config.gamma,
    }
    raw = config.reward_preset is not None
    buffer = load_minari_buffer(
        dataset_id,
        batch_size=parallel.share(config.batch_size),
        root=config.datasets_root,
        device=device,
        **({} if raw else prepare),
    )
    if raw:  # the same rule as the evaluation environment, drawn once before training
        buffer = relabel_buffer(
            buffer, env_id, config.reward_preset, seed=config.dataset_seed, level=level, **prepare
        )
        penalties = int(buffer.data["next", "penalty"].sum())
        print(
            f"[udac] relabelled {len(buffer)} transitions ({config.reward_preset}, {level}): "
            f"{penalties} penalties drawn"
        )
    # from the stored arrays, not the metadata's record: data changed in place are caught
    digest = dataset_digest(dataset_id, config.datasets_root, recompute=True)
    return dataset_id, digest, env_id, level, buffer


def _describe_data(
    config: TrainConfig, dataset_id: str, digest: str, env_id: str, level: str, buffer: Any
) -> _RunData:
    """The dimensions, action bounds and observation statistics of the loaded ``buffer``."""
    from torchrl_udac.data import STEPS_KEY

    data = buffer.data
    if config.n_step != 1:
        steps = data[STEPS_KEY].float().mean()
        print(f"[udac] {config.n_step}-step critic targets: {steps:.2f} steps per transition")
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    space = buffer.action_space
    low = torch.as_tensor(space.low, dtype=torch.float32) if space is not None else -1.0
    high = torch.as_tensor(space.high, dtype=torch.float32) if space is not None else 1.0
    stats = buffer.observation_stats
    return _RunData(dataset_id, digest, env_id, level, buffer, obs_dim, act_dim, low, high, stats)


RunData = _RunData
load_data = _load_data
describe_data = _describe_data
