"""Benchmark environments: the risky navigation tasks and the stochastic MuJoCo rewards.

Importing this package registers the Gymnasium ids ``"torchrl_udac/RiskyPointMass-v0"``
(horizon 100) and ``"torchrl_udac/RiskyAnt-v0"`` (horizon 200); their ``info`` dicts carry
``"risky"`` and ``"penalty"`` on every step. :func:`make_env` builds the TorchRL environments,
:func:`relabel_rewards` relabels datasets with the same stochastic-reward rules the environment
transforms use.
"""

from __future__ import annotations

import gymnasium

from torchrl_udac.envs.batched import BatchedRiskyEnv
from torchrl_udac.envs.make import (
    RISK_INFO_KEYS,
    RISKY_ANT_ID,
    RISKY_ENV_IDS,
    RISKY_POINTMASS_ID,
    RiskInfoDictReader,
    make_env,
)
from torchrl_udac.envs.regions import inside_disc, sample_outside_disc
from torchrl_udac.envs.relabel import relabel_rewards, split_episode_ids
from torchrl_udac.envs.reward_transform import SeededTransformedEnv, StochasticRewardTransform
from torchrl_udac.envs.risky_ant import RiskyAntEnv, ant_reward, risky_ant_xml
from torchrl_udac.envs.risky_pointmass import RiskyPointMassEnv, pointmass_reward
from torchrl_udac.envs.stochastic_rewards import (
    RewardRule,
    RuleOutcome,
    apply_reward_rule,
    env_family,
    get_reward_rule,
    penalty_generator,
    resolve_reward_rule,
    reward_level,
)
from torchrl_udac.envs.tasks import NAVIGATION_TASKS

_REGISTRATIONS = {
    RISKY_POINTMASS_ID: ("torchrl_udac.envs.risky_pointmass:RiskyPointMassEnv", 100),
    RISKY_ANT_ID: ("torchrl_udac.envs.risky_ant:RiskyAntEnv", 200),
}

for _env_id, (_entry_point, _horizon) in _REGISTRATIONS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(id=_env_id, entry_point=_entry_point, max_episode_steps=_horizon)

__all__ = [
    "NAVIGATION_TASKS",
    "RISKY_ANT_ID",
    "RISKY_ENV_IDS",
    "RISKY_POINTMASS_ID",
    "RISK_INFO_KEYS",
    "BatchedRiskyEnv",
    "RewardRule",
    "RiskInfoDictReader",
    "RiskyAntEnv",
    "RiskyPointMassEnv",
    "RuleOutcome",
    "SeededTransformedEnv",
    "StochasticRewardTransform",
    "ant_reward",
    "apply_reward_rule",
    "env_family",
    "get_reward_rule",
    "inside_disc",
    "make_env",
    "penalty_generator",
    "pointmass_reward",
    "relabel_rewards",
    "resolve_reward_rule",
    "reward_level",
    "risky_ant_xml",
    "sample_outside_disc",
    "split_episode_ids",
]
