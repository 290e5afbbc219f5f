"""Many copies of a risky navigation task as one batched TorchRL environment, in one process.

:class:`BatchedRiskyEnv` holds ``num_envs`` Gymnasium environments made by ``gymnasium.make``
(the registered time limit included) and steps them as one TorchRL environment of batch size
``[num_envs]``: the policy sees one batch of observations per step, and the step builds one
tensordict for the whole batch. A 100-episode evaluation then runs all its episodes at once,
one policy call per step, where a :class:`~torchrl.envs.SerialEnv` of ``GymEnv`` builds a
tensordict per sub-environment and step.

Each sub-environment is the same Gymnasium object that :func:`~torchrl_udac.envs.make_env`
wraps, stepped with the same actions, so its episodes are bit for bit those of a ``SerialEnv``
of :func:`~torchrl_udac.envs.make_env` environments seeded with the same seed: ``set_seed(s)``
seeds sub-environment ``i`` with the ``i``-th seed of TorchRL's seed chain (``s``, then
``torchrl._utils.seed_generator`` of the previous one), as ``SerialEnv.set_seed`` does, and, like
``GymEnv.set_seed``, resets it with that seed.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl._utils import seed_generator
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_udac.envs.make import RISK_INFO_KEYS, RISKY_ENV_IDS

__all__ = ["BatchedRiskyEnv"]


def _box_spec(space: gym.spaces.Box, batch: int, device: Any):
    shape = (batch, *space.shape)
    low = np.array(np.broadcast_to(space.low, space.shape))
    high = np.array(np.broadcast_to(space.high, space.shape))
    if np.all(np.isfinite(low)) and np.all(np.isfinite(high)):
        return Bounded(
            torch.as_tensor(low, dtype=torch.float32).expand(shape),
            torch.as_tensor(high, dtype=torch.float32).expand(shape),
            shape=shape,
            dtype=torch.float32,
            device=device,
        )
    return Unbounded(shape=shape, dtype=torch.float32, device=device)


class BatchedRiskyEnv(EnvBase):
    """``num_envs`` copies of a risky navigation task stepped together (batch ``[num_envs]``).

    Writes what :func:`~torchrl_udac.envs.make_env` writes for these tasks: "observation"
    (float32), ("next", "reward") (float32 ``[B, 1]``), "done", "terminated", "truncated" and the
    risk flags "risky" and "penalty" (bool ``[B, 1]``). Sub-environments are reset only where
    ``"_reset"`` asks (TorchRL's partial resets), so ``step_and_maybe_reset`` keeps each one
    going on its own.

    Args:
        env_id: ``"torchrl_udac/RiskyPointMass-v0"`` or ``"torchrl_udac/RiskyAnt-v0"``.
        num_envs: sub-environments.

    Keyword Args:
        device: device of the tensordicts.
        max_episode_steps: overrides the registered horizon.

    Examples:
        >>> env = BatchedRiskyEnv("torchrl_udac/RiskyPointMass-v0", 3)
        >>> _ = env.set_seed(0)
        >>> td = env.rollout(2)
        >>> td.batch_size, td["next", "risky"].shape
        (torch.Size([3, 2]), torch.Size([3, 2, 1]))
    """

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        *,
        device: str | torch.device = "cpu",
        max_episode_steps: int | None = None,
    ) -> None:
        if env_id not in RISKY_ENV_IDS:
            raise ValueError(
                f"BatchedRiskyEnv runs the risky navigation tasks {RISKY_ENV_IDS}, got "
                f"{env_id!r}; batch other environments with torchrl's SerialEnv."
            )
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}.")
        super().__init__(device=device, batch_size=torch.Size([int(num_envs)]))
        kwargs = {} if max_episode_steps is None else {"max_episode_steps": int(max_episode_steps)}
        self.env_id = env_id
        self._envs = [gym.make(env_id, **kwargs) for _ in range(int(num_envs))]
        first = self._envs[0]
        n = int(num_envs)
        flag = Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device)
        self.observation_spec = Composite(
            observation=_box_spec(first.observation_space, n, self.device),
            **{key: flag.clone() for key in RISK_INFO_KEYS},
            shape=(n,),
            device=self.device,
        )
        self.action_spec = _box_spec(first.action_space, n, self.device)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(n,)
        )
        self._observations = np.zeros(
            (n, *first.observation_space.shape), dtype=first.observation_space.dtype
        )

    @property
    def num_envs(self) -> int:
        """Number of sub-environments."""
        return int(self.batch_size[0])

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Seeds sub-environment ``i`` with the ``i``-th seed of TorchRL's chain from ``seed``
        (resetting it with that seed, as ``GymEnv.set_seed`` does) and returns the next seed."""
        for i, env in enumerate(self._envs):
            if seed is not None:
                self._observations[i] = env.reset(seed=int(seed))[0]
                if not static_seed:
                    seed = seed_generator(seed)
        return seed

    def _set_seed(self, seed: int | None) -> None:  # set_seed is overridden
        raise NotImplementedError

    def _flags(self, rows: list[bool]) -> torch.Tensor:
        return torch.tensor(rows, dtype=torch.bool, device=self.device).reshape(-1, 1)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs).cpu().numpy()
        else:
            mask = np.ones(self.num_envs, dtype=bool)
        for i in np.flatnonzero(mask):
            self._observations[i] = self._envs[i].reset()[0]
        false = self._flags([False] * self.num_envs)
        return TensorDict(
            {
                "observation": torch.as_tensor(self._observations.copy(), device=self.device),
                **{key: false.clone() for key in (*RISK_INFO_KEYS, "done", "terminated")},
                "truncated": false.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").detach().cpu().numpy()
        rewards, terminated, truncated = [], [], []
        flags: dict[str, list[bool]] = {key: [] for key in RISK_INFO_KEYS}
        for i, env in enumerate(self._envs):
            obs, reward, term, trunc, info = env.step(actions[i])
            self._observations[i] = obs
            rewards.append(reward)
            terminated.append(bool(term))
            truncated.append(bool(trunc))
            for key in RISK_INFO_KEYS:
                flags[key].append(bool(info.get(key, False)))
        term_t, trunc_t = self._flags(terminated), self._flags(truncated)
        return TensorDict(
            {
                "observation": torch.as_tensor(self._observations.copy(), device=self.device),
                "reward": torch.as_tensor(
                    np.asarray(rewards, dtype=np.float32), device=self.device
                ).reshape(-1, 1),
                "done": term_t | trunc_t,
                "terminated": term_t,
                "truncated": trunc_t,
                **{key: self._flags(rows) for key, rows in flags.items()},
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self._envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)
