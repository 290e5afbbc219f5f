"""A tiny Risky PointMass dataset for the tests that run ``udac`` on it."""

from __future__ import annotations

from torchrl_udac.data import (
    collect_episodes,
    recipe_dataset_id,
    spaces_from_env,
    write_minari_dataset,
)
from torchrl_udac.envs import RISKY_POINTMASS_ID, make_env

BUDGET = 50
DATASET_ID = recipe_dataset_id("riskypointmass", budget=BUDGET)


def write_pointmass(root, seed: int = 0) -> None:
    """A random-policy Risky PointMass dataset of three episodes under the recipe's id at
    ``BUDGET`` (replacing one), in ``root``."""
    env = make_env(RISKY_POINTMASS_ID)
    obs_space, act_space = spaces_from_env(env)
    write_minari_dataset(
        DATASET_ID,
        collect_episodes(env, None, num_episodes=3, seed=seed),
        observation_space=obs_space,
        action_space=act_space,
        env_id=RISKY_POINTMASS_ID,
        root=root,
        force=True,
    )


def pointmass_root(tmp_path_factory) -> str:
    """A fresh datasets folder holding :func:`write_pointmass`'s dataset (seed 0)."""
    root = tmp_path_factory.mktemp("datasets")
    write_pointmass(root)
    return str(root)
