"""The evaluation environment of a run: how many copies of the task are stepped together.

:func:`make_evaluation_env` builds the environment ``udac train`` evaluates on and ``udac
evaluate`` rebuilds from a checkpoint. On the risky navigation tasks the default runs every
episode of an evaluation at once: a :class:`~torchrl_udac.envs.batched.BatchedRiskyEnv` with one
sub-environment per episode, so the policy is called once per step on the whole batch (at most
100 calls for Risky PointMass's 100-step horizon). Other tasks step
:data:`DEFAULT_SERIAL_ENVS` environments of a :class:`~torchrl.envs.SerialEnv` by default.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import torch
from torchrl.envs import EnvBase, SerialEnv, TransformedEnv

__all__ = ["DEFAULT_SERIAL_ENVS", "evaluation_num_envs", "make_evaluation_env"]

#: Environments stepped together by default on tasks other than the risky navigation ones.
DEFAULT_SERIAL_ENVS = 10


def evaluation_num_envs(env_id: str, num_episodes: int, num_envs: int | None = None) -> int:
    """The number of environments an evaluation of ``num_episodes`` episodes steps together.

    ``num_envs`` when given; else one per episode on the risky navigation tasks (all episodes
    in one batch) and ``min(DEFAULT_SERIAL_ENVS, num_episodes)`` otherwise.

    Examples:
        >>> evaluation_num_envs("torchrl_udac/RiskyPointMass-v0", 100)
        100
        >>> evaluation_num_envs("Hopper-v5", 100), evaluation_num_envs("Hopper-v5", 100, 4)
        (10, 4)
    """
    from torchrl_udac.envs import RISKY_ENV_IDS

    if num_envs is not None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"--eval-num-envs must be at least 1, got {num_envs}.")
        return int(num_envs)
    if int(num_episodes) != num_episodes or num_episodes < 1:
        raise ValueError(f"the number of episodes must be at least 1, got {num_episodes}.")
    if env_id in RISKY_ENV_IDS:
        return int(num_episodes)
    return min(DEFAULT_SERIAL_ENVS, int(num_episodes))


def make_evaluation_env(
    env_id: str,
    *,
    num_episodes: int,
    num_envs: int | None = None,
    reward_preset: str | None = None,
    level: str = "medium",
    device: str | torch.device = "cpu",
    observation_stats: Any = None,
) -> EnvBase:
    """The environment that evaluates ``num_episodes`` episodes of ``env_id``.

    Args:
        env_id: the task (see :func:`~torchrl_udac.envs.make_env`).

    Keyword Args:
        num_episodes: episodes of the evaluation (they set the default batch).
        num_envs: environments stepped together (:func:`evaluation_num_envs`). On the risky
            navigation tasks more than one is a
            :class:`~torchrl_udac.envs.batched.BatchedRiskyEnv` (episodes identical to those of
            a ``SerialEnv`` of the same size and seed); elsewhere a ``SerialEnv``.
        reward_preset: stochastic-reward preset of the MuJoCo tasks.
        level: the dataset level of the preset.
        device: device of the environment.
        observation_stats: ``TensorDict(loc, scale)`` of the training data's observation
            normalisation, applied as an :class:`~torchrl.envs.ObservationNorm`; ``None``: none.

    Examples:
        >>> env = make_evaluation_env("torchrl_udac/RiskyPointMass-v0", num_episodes=100)
        >>> type(env).__name__, env.batch_size
        ('BatchedRiskyEnv', torch.Size([100]))
    """
    from torchrl_udac.data import observation_norm_transform
    from torchrl_udac.envs import RISKY_ENV_IDS, make_env
    from torchrl_udac.envs.batched import BatchedRiskyEnv

    count = evaluation_num_envs(env_id, num_episodes, num_envs)
    factory = partial(make_env, env_id, reward_preset=reward_preset, level=level, device=device)
    if count == 1:
        env: EnvBase = factory()
    elif env_id in RISKY_ENV_IDS and reward_preset is None:
        env = BatchedRiskyEnv(env_id, count, device=device)
    else:
        env = SerialEnv(count, factory)
    if observation_stats is not None:
        env = TransformedEnv(env, observation_norm_transform(observation_stats))
    return env
