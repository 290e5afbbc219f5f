"""TorchRL environments of the benchmarks: the risky navigation tasks and stochastic MuJoCo.

:func:`make_env` returns a TorchRL ``GymEnv`` for

* ``"torchrl_udac/RiskyPointMass-v0"`` and ``"torchrl_udac/RiskyAnt-v0"``: the Gymnasium
  environments of this package, with :class:`RiskInfoDictReader` reading ``info["risky"]`` and
  ``info["penalty"]`` into ``("next", "risky")`` and ``("next", "penalty")`` (bool ``[*B, 1]``);
* any Gymnasium MuJoCo id (``"HalfCheetah-v5"``, ``"Hopper-v5"``, ``"Walker2d-v5"``, ...), with
  ``DoubleToFloat`` (float32 observations, as the datasets store them) and, when
  ``reward_preset`` is given, the :class:`~torchrl_udac.envs.reward_transform.StochasticRewardTransform`
  of that preset and the benchmark's horizon (200 HalfCheetah, 500 Hopper/Walker2d) as the
  Gymnasium time limit. Without a preset no risky/penalty keys are written and Gymnasium's own
  horizon applies (1 000 for the MuJoCo tasks).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs import DoubleToFloat, EnvBase, GymEnv
from torchrl.envs.gym_like import BaseInfoDictReader

from torchrl_udac.envs.reward_transform import SeededTransformedEnv, StochasticRewardTransform
from torchrl_udac.envs.stochastic_rewards import (
    RewardRule,
    resolve_reward_rule,
)

RISKY_POINTMASS_ID = "torchrl_udac/RiskyPointMass-v0"
RISKY_ANT_ID = "torchrl_udac/RiskyAnt-v0"
RISKY_ENV_IDS = (RISKY_POINTMASS_ID, RISKY_ANT_ID)
RISK_INFO_KEYS = ("risky", "penalty")


class RiskInfoDictReader(BaseInfoDictReader):
    """Reads boolean ``info`` entries into bool ``[*batch, 1]`` tensors.

    TorchRL's ``default_info_dict_reader`` writes a Python bool as a ``[]`` tensor; the project's
    convention (and TorchRL's own done flags) is ``[*batch, 1]``. A missing entry reads as
    ``False``.

    Args:
        keys: the info keys to read.
        batch_size: batch size of the environment (``()`` for a single Gymnasium env).

    Examples:
        >>> from tensordict import TensorDict
        >>> reader = RiskInfoDictReader()
        >>> td = reader({"risky": True}, TensorDict())
        >>> td["risky"].tolist(), td["penalty"].tolist()
        ([True], [False])
    """

    def __init__(
        self, keys: tuple[str, ...] = RISK_INFO_KEYS, batch_size: tuple[int, ...] = ()
    ) -> None:
        self.keys = tuple(keys)
        self.batch_size = tuple(batch_size)
        self._info_spec = Composite(
            {
                key: Categorical(2, shape=(*self.batch_size, 1), dtype=torch.bool)
                for key in self.keys
            },
            shape=self.batch_size,
        )

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict.batch_size, 1)
        for key in self.keys:
            value = info_dict.get(key, False)
            flag = torch.as_tensor(np.asarray(value, dtype=bool), device=tensordict.device)
            tensordict.set(key, flag.reshape(shape))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._info_spec


def make_env(
    env_id: str,
    *,
    seed: int | None = None,
    reward_preset: str | RewardRule | None = None,
    level: str | None = None,
    device: str | torch.device = "cpu",
    max_episode_steps: int | None = None,
) -> EnvBase:
    """A TorchRL environment for one of the benchmarks.

    Args:
        env_id: ``"torchrl_udac/RiskyPointMass-v0"``, ``"torchrl_udac/RiskyAnt-v0"`` or a
            Gymnasium id such as ``"HalfCheetah-v5"``.

    Keyword Args:
        seed: when given, ``env.set_seed(seed)`` is called (it seeds the Gymnasium environment
            and the penalty draws of the stochastic-reward transform).
        reward_preset: ``"paper"``, ``"oraac"`` or a :class:`RewardRule`, for HalfCheetah, Hopper
            and Walker2d ids only.
        level: dataset level for the presets (HalfCheetah's velocity threshold depends on it);
            ``None`` reads it from ``env_id`` (:func:`~torchrl_udac.envs.reward_level`), which
            for an environment id is ``"medium"``.
        device: device of the TorchRL environment.
        max_episode_steps: overrides the horizon (otherwise the registered horizon, or the
            preset's benchmark horizon).

    Returns:
        A ``GymEnv`` (risky environments), or a :class:`SeededTransformedEnv` over one
        (MuJoCo ids), whose steps carry ``("next", "risky")`` and ``("next", "penalty")`` where
        the task defines them.

    Examples:
        >>> env = make_env("torchrl_udac/RiskyPointMass-v0", seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "risky"].shape, td["next", "penalty"].dtype
        (torch.Size([3, 1]), torch.bool)
    """
    kwargs: dict[str, Any] = {}
    if max_episode_steps is not None:
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be at least 1, got {max_episode_steps}.")
        kwargs["max_episode_steps"] = int(max_episode_steps)

    if env_id in RISKY_ENV_IDS:
        if reward_preset is not None:
            raise ValueError(
                f"{env_id} has its own risky region; reward presets are for HalfCheetah, Hopper "
                f"and Walker2d only. Drop reward_preset."
            )
        env: EnvBase = GymEnv(env_id, device=device, **kwargs)
        env.set_info_dict_reader(RiskInfoDictReader(batch_size=tuple(env.batch_size)))
        if seed is not None:
            env.set_seed(seed)
        return env

    rule = None
    if reward_preset is not None:
        rule = resolve_reward_rule(env_id, reward_preset, level)
        kwargs.setdefault("max_episode_steps", rule.horizon)
    base = GymEnv(env_id, device=device, **kwargs)
    env = SeededTransformedEnv(base, DoubleToFloat())
    if rule is not None:
        obs_shape = env.observation_spec["observation"].shape
        if obs_shape[-1] != rule.obs_dim:
            raise ValueError(
                f"{env_id} has {obs_shape[-1]}-d observations but the {rule.env_family} rule "
                f"expects {rule.obs_dim}-d ones (Gymnasium v5 layout, x position excluded)."
            )
        env.append_transform(StochasticRewardTransform(rule))
    if seed is not None:
        env.set_seed(seed)
    return env
