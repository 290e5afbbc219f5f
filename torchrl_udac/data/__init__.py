"""Offline datasets: loading (Minari, D4RL), normalisation, guidance labels, multi-step
transitions, building datasets locally (collectors, online SAC behaviour policies, Minari
writer, recipes), their provenance (a digest of the arrays, the build's software), and the
canonical Risky PointMass build that ships with the package (:mod:`~torchrl_udac.data.shipped`).

Transitions use TorchRL's keys: "observation", "action", "episode", ("next", "observation"),
("next", "reward"), ("next", "terminated"), ("next", "truncated"), ("next", "done"), and, when
known, ("next", "risky") and ("next", "penalty"); guidance labels live under "guidance_label",
and the steps of multi-step transitions under "steps_to_next_obs".
"""

from __future__ import annotations

from torchrl_udac.data.collectors import (
    ScriptedPolicy,
    as_policy,
    collect_dataset,
    collect_episodes,
)
from torchrl_udac.data.d4rl import (
    d4rl_arrays_to_tensordict,
    episode_index_from_done,
    load_d4rl_buffer,
    torchrl_d4rl_to_tensordict,
)
from torchrl_udac.data.episodes import Episode, episode_returns, split_episodes
from torchrl_udac.data.labels import (
    GUIDANCE_LABEL_KEY,
    episode_segments,
    no_risk_label,
    top_return_label,
)
from torchrl_udac.data.minari import (
    DatasetReplayBuffer,
    check_dataset_matches_env,
    load_minari_buffer,
    minari_to_tensordict,
    prepare_transitions_,
)
from torchrl_udac.data.multistep import STEPS_KEY, n_step_transitions_
from torchrl_udac.data.normalization import (
    denormalize_observations_,
    load_observation_stats,
    normalize_observations_,
    observation_norm_transform,
    observation_stats,
    save_observation_stats,
    scale_rewards_,
)
from torchrl_udac.data.provenance import build_environment, dataset_digest, episodes_digest
from torchrl_udac.data.recipes import (
    RECIPES,
    build_dataset,
    medium_checkpoint,
    recipe_dataset_id,
    recipe_env_id,
    sac_schedule,
)
from torchrl_udac.data.sac import (
    CheckpointInfo,
    SACConfig,
    SACResult,
    evaluate_policy,
    load_sac_actor,
    make_dsac_critic,
    make_sac_actor,
    make_sac_critic,
    save_sac_checkpoint,
    train_sac,
)
from torchrl_udac.data.shipped import (
    DATASET_SOURCES,
    SHIPPED,
    ShippedDataError,
    install_shipped_dataset,
    load_shipped_episodes,
    resolve_dataset,
    shipped_dataset_id,
    shipped_provenance,
)
from torchrl_udac.data.store import (
    dataset_exists,
    dataset_path,
    datasets_root,
    validate_dataset_id,
)
from torchrl_udac.data.writer import (
    box_space,
    spaces_from_env,
    summarize_episodes,
    write_env_dataset,
    write_minari_dataset,
)

__all__ = [
    "DATASET_SOURCES",
    "GUIDANCE_LABEL_KEY",
    "RECIPES",
    "SHIPPED",
    "STEPS_KEY",
    "CheckpointInfo",
    "DatasetReplayBuffer",
    "Episode",
    "SACConfig",
    "SACResult",
    "ScriptedPolicy",
    "ShippedDataError",
    "as_policy",
    "box_space",
    "build_dataset",
    "build_environment",
    "check_dataset_matches_env",
    "collect_dataset",
    "collect_episodes",
    "d4rl_arrays_to_tensordict",
    "dataset_digest",
    "dataset_exists",
    "dataset_path",
    "datasets_root",
    "denormalize_observations_",
    "episode_index_from_done",
    "episode_returns",
    "episode_segments",
    "episodes_digest",
    "evaluate_policy",
    "install_shipped_dataset",
    "load_d4rl_buffer",
    "load_minari_buffer",
    "load_observation_stats",
    "load_sac_actor",
    "load_shipped_episodes",
    "make_dsac_critic",
    "make_sac_actor",
    "make_sac_critic",
    "medium_checkpoint",
    "minari_to_tensordict",
    "n_step_transitions_",
    "no_risk_label",
    "normalize_observations_",
    "observation_norm_transform",
    "observation_stats",
    "prepare_transitions_",
    "recipe_dataset_id",
    "recipe_env_id",
    "resolve_dataset",
    "sac_schedule",
    "save_observation_stats",
    "save_sac_checkpoint",
    "scale_rewards_",
    "shipped_dataset_id",
    "shipped_provenance",
    "spaces_from_env",
    "split_episodes",
    "summarize_episodes",
    "top_return_label",
    "torchrl_d4rl_to_tensordict",
    "train_sac",
    "validate_dataset_id",
    "write_env_dataset",
    "write_minari_dataset",
]
