"""make_evaluation_env: how many environments an evaluation steps together, and which kind."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv, TransformedEnv

from torchrl_udac.envs import RISKY_ANT_ID, RISKY_POINTMASS_ID, BatchedRiskyEnv
from torchrl_udac.evaluation import DEFAULT_SERIAL_ENVS, evaluation_num_envs, make_evaluation_env


def test_risky_tasks_run_every_episode_in_one_batch_by_default():
    assert evaluation_num_envs(RISKY_POINTMASS_ID, 100) == 100
    assert evaluation_num_envs(RISKY_ANT_ID, 7) == 7
    assert evaluation_num_envs("Hopper-v5", 100) == DEFAULT_SERIAL_ENVS
    assert evaluation_num_envs("Hopper-v5", 3) == 3
    assert evaluation_num_envs(RISKY_POINTMASS_ID, 100, 10) == 10  # an explicit count wins


def test_the_environment_kind_follows_the_count():
    env = make_evaluation_env(RISKY_POINTMASS_ID, num_episodes=100)
    assert isinstance(env, BatchedRiskyEnv) and env.batch_size == torch.Size([100])
    single = make_evaluation_env(RISKY_POINTMASS_ID, num_episodes=100, num_envs=1)
    assert single.batch_size == torch.Size([])
    serial = make_evaluation_env("Pendulum-v1", num_episodes=4, num_envs=2)
    assert isinstance(serial, SerialEnv)
    stats = TensorDict({"loc": torch.zeros(4), "scale": torch.ones(4)}, [])
    normed = make_evaluation_env(RISKY_POINTMASS_ID, num_episodes=5, observation_stats=stats)
    assert isinstance(normed, TransformedEnv) and normed.batch_size == torch.Size([5])


def test_bad_counts_are_refused():
    with pytest.raises(ValueError, match="--eval-num-envs must be at least 1"):
        evaluation_num_envs(RISKY_POINTMASS_ID, 10, 0)
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        evaluation_num_envs(RISKY_POINTMASS_ID, 0)
