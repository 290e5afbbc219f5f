"""The replay buffer of an offline dataset, and the check that a dataset fits its evaluation
environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer

from torchrl_udac.data.normalization import observation_norm_transform

__all__ = ["DatasetReplayBuffer", "check_dataset_matches_env"]


class DatasetReplayBuffer(TensorDictReplayBuffer):
    """A read-only :class:`~torchrl.data.TensorDictReplayBuffer` over an offline dataset.

    Besides sampling, it remembers where its data came from and how it was transformed, so the
    evaluation side can reproduce it.

    Attributes:
        dataset_id: the dataset's id.
        observation_space: the dataset's observation space (a gymnasium space), if known.
        action_space: the dataset's action space, if known (its bounds clip the policy).
        metadata: the dataset's metadata dict (JSON-like), if any.
        observation_stats: ``TensorDict(loc, scale)`` when observations were normalised.
        reward_scale: the factor the rewards were multiplied by.
    """

    def __init__(
        self,
        *,
        dataset_id: str,
        observation_space: gym.Space | None = None,
        action_space: gym.Space | None = None,
        metadata: dict[str, Any] | None = None,
        observation_stats: TensorDictBase | None = None,
        reward_scale: float = 1.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.dataset_id = dataset_id
        self.observation_space = observation_space
        self.action_space = action_space
        self.metadata = dict(metadata or {})
        self.observation_stats = observation_stats
        self.reward_scale = reward_scale

    @property
    def data(self) -> TensorDictBase:
        """All transitions, as the storage's TensorDict (no copy)."""
        return self.storage._storage[: len(self)]

    def observation_norm(self):
        """The :class:`~torchrl.envs.ObservationNorm` matching the training data, or ``None``."""
        if self.observation_stats is None:
            return None
        return observation_norm_transform(self.observation_stats)


def _sizes_of_data(td_or_buffer: Any) -> tuple[int, int]:
    if isinstance(td_or_buffer, TensorDictReplayBuffer):
        sample = td_or_buffer[:1]
    elif isinstance(td_or_buffer, TensorDictBase):
        sample = td_or_buffer
    else:
        raise TypeError(
            f"Expected a TensorDict or a TensorDictReplayBuffer, got {type(td_or_buffer).__name__}."
        )
    return int(sample.get("observation").shape[-1]), int(sample.get("action").shape[-1])


def _sizes_of_env(env: Any) -> tuple[int, int]:
    if isinstance(env, gym.Env):
        return int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    return int(env.observation_spec["observation"].shape[-1]), int(env.action_spec.shape[-1])


def check_dataset_matches_env(td_or_buffer: Any, env: Any) -> None:
    """Raise if the dataset's observation or action size differs from the environment's.

    Args:
        td_or_buffer: transitions (TensorDict) or a replay buffer of them.
        env: a TorchRL environment (``observation_spec["observation"]``, ``action_spec``) or a
            gymnasium environment.

    Raises:
        ValueError: naming both sizes of each mismatch.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"observation": torch.zeros(2, 4), "action": torch.zeros(2, 2)}, [2])
        >>> env = gym.make("Pendulum-v1")  # observation 3, action 1
        >>> check_dataset_matches_env(td, env)
        Traceback (most recent call last):
        ...
        ValueError: Dataset and environment do not match: observation size 4 in the dataset vs 3 in the environment; action size 2 in the dataset vs 1 in the environment.
    """
    data_obs, data_act = _sizes_of_data(td_or_buffer)
    env_obs, env_act = _sizes_of_env(env)
    problems = []
    if data_obs != env_obs:
        problems.append(
            f"observation size {data_obs} in the dataset vs {env_obs} in the environment"
        )
    if data_act != env_act:
        problems.append(f"action size {data_act} in the dataset vs {env_act} in the environment")
    if problems:
        raise ValueError("Dataset and environment do not match: " + "; ".join(problems) + ".")
