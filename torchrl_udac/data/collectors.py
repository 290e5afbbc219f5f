"""Roll out a behaviour policy with TorchRL's collector and keep the complete episodes.

A policy can be ``None``/``"random"`` (uniform actions from the action spec), a callable
``observation tensor -> action tensor`` (a scripted controller), a TorchRL policy module
reading "observation" and writing "action", or the path of a checkpoint saved by
:func:`torchrl_udac.data.sac.save_sac_checkpoint`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, ExplorationType

from torchrl_udac.data.episodes import Episode, split_episodes
from torchrl_udac.data.writer import spaces_from_env, write_minari_dataset

__all__ = ["ScriptedPolicy", "as_policy", "collect_dataset", "collect_episodes", "gym_id_of"]

PolicyLike = None | str | os.PathLike | TensorDictModuleBase | Callable[[torch.Tensor], Any]


class ScriptedPolicy(nn.Module):
    """Wrap ``fn(observation) -> action`` (tensors or arrays) as a module returning a tensor.

    Examples:
        >>> policy = ScriptedPolicy(lambda obs: -obs[..., :2])
        >>> policy(torch.tensor([1.0, 2.0, 3.0])).tolist()
        [-1.0, -2.0]
    """

    def __init__(self, fn: Callable[[torch.Tensor], Any]) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        action = self.fn(observation)
        return torch.as_tensor(np.asarray(action) if not torch.is_tensor(action) else action).to(
            device=observation.device, dtype=torch.float32
        )


def as_policy(policy: PolicyLike, env: EnvBase) -> TensorDictModuleBase | None:
    """Turn any accepted policy form into what the collector takes (``None`` = random).

    Examples:
        >>> from torchrl_udac.envs import make_env
        >>> env = make_env("torchrl_udac/RiskyPointMass-v0")
        >>> as_policy("random", env) is None
        True
        >>> type(as_policy(lambda obs: obs[..., :2] * 0, env)).__name__
        'TensorDictModule'
    """
    if policy is None or (isinstance(policy, str) and policy == "random"):
        return None
    if isinstance(policy, (str, os.PathLike)):
        from torchrl_udac.data.sac import load_sac_actor

        path = Path(policy)
        if not path.is_file():
            raise FileNotFoundError(f"Policy checkpoint {path} does not exist.")
        return load_sac_actor(path, device=env.device or "cpu")
    if isinstance(policy, TensorDictModuleBase):
        return policy
    if callable(policy):
        module = policy if isinstance(policy, nn.Module) else ScriptedPolicy(policy)
        return TensorDictModule(module, in_keys=["observation"], out_keys=["action"])
    raise TypeError(
        f"Unsupported policy {policy!r}: pass None/'random', a callable obs -> action, a TorchRL "
        "policy module or a checkpoint path."
    )


def gym_id_of(env: EnvBase) -> str | None:
    """The Gymnasium id behind a TorchRL ``GymEnv`` (possibly transformed), if any."""
    base = getattr(env, "base_env", env)
    gym_env = getattr(base, "_env", None)
    spec = getattr(gym_env, "spec", None)
    return getattr(spec, "id", None)


def _tail_after_last_done(batch: TensorDictBase) -> TensorDictBase:
    done = batch.get(("next", "done")).reshape(-1)
    ends = done.nonzero()
    start = int(ends[-1]) + 1 if ends.numel() else 0
    return batch[start:]


def collect_episodes(
    env: EnvBase,
    policy: PolicyLike = None,
    *,
    num_steps: int | None = None,
    num_episodes: int | None = None,
    frames_per_batch: int = 1000,
    seed: int | None = None,
    deterministic: bool = False,
    info_keys: Sequence[str] = ("risky", "penalty"),
) -> list[Episode]:
    """Roll ``policy`` out in ``env`` with :class:`torchrl.collectors.Collector`.

    Only complete episodes (ended by a termination or a truncation) are kept; the episode in
    progress when collection stops is discarded.

    Args:
        env: a single (unbatched) TorchRL environment.
        policy: see the module docstring.

    Keyword Args:
        num_steps: stop after this many environment steps (the kept episodes hold at most
            this many transitions).
        num_episodes: stop once this many complete episodes are gathered (then exactly this
            many are returned; fewer when ``num_steps`` runs out first). At least one of
            ``num_steps``/``num_episodes`` is required.
        frames_per_batch: collector batch size.
        seed: seeds torch and the environment.
        deterministic: act with the policy's deterministic action (mode/mean) instead of
            sampling.
        info_keys: ``("next", key)`` flags copied into ``Episode.infos``.

    Returns:
        The complete episodes, in order; terminations and truncations apart.
    """
    if num_steps is None and num_episodes is None:
        raise ValueError("Pass num_steps and/or num_episodes to bound the collection.")
    if env.batch_size != torch.Size([]):
        raise ValueError(
            f"collect_episodes needs an unbatched environment, got batch size {env.batch_size}."
        )
    if seed is not None:
        torch.manual_seed(seed)
        env.set_seed(seed)
    module = as_policy(policy, env)
    frames_per_batch = int(min(frames_per_batch, num_steps or frames_per_batch))
    collector = Collector(
        env,
        module,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        exploration_type=(
            ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        ),
        auto_register_policy_transforms=False,
    )
    episodes: list[Episode] = []
    pending = None
    collected = 0
    try:
        for batch in collector:
            batch = batch.reshape(-1)
            collected += batch.numel()
            last = num_steps is not None and collected >= num_steps
            if last:
                batch = batch[: batch.numel() - (collected - int(num_steps))]
            if pending is not None and pending.numel():
                batch = torch.cat([pending, batch], 0)
            episodes.extend(split_episodes(batch, info_keys=info_keys, incomplete="drop"))
            pending = _tail_after_last_done(batch).clone()
            if num_episodes is not None and len(episodes) >= num_episodes:
                episodes = episodes[:num_episodes]
                break
            if last:
                break
    finally:
        collector.shutdown()
    return episodes


def collect_dataset(
    dataset_id: str,
    env: EnvBase,
    policy: PolicyLike = None,
    *,
    num_steps: int | None = None,
    num_episodes: int | None = None,
    seed: int | None = None,
    deterministic: bool = False,
    root: str | os.PathLike | None = None,
    metadata: Mapping[str, Any] | None = None,
    algorithm_name: str | None = None,
    description: str | None = None,
    force: bool = False,
    env_id: str | None = None,
) -> Path:
    """Collect episodes with :func:`collect_episodes` and write them as a Minari dataset.

    Keyword Args:
        env_id: the Gymnasium id stored as the dataset's env spec (default: the env's own).
        num_steps, num_episodes, seed, deterministic: as in :func:`collect_episodes`.
        root, metadata, algorithm_name, description, force: as in
            :func:`~torchrl_udac.data.writer.write_minari_dataset`.

    Returns:
        The dataset folder.
    """
    episodes = collect_episodes(
        env,
        policy,
        num_steps=num_steps,
        num_episodes=num_episodes,
        seed=seed,
        deterministic=deterministic,
    )
    if not episodes:
        raise RuntimeError(
            f"No episode finished within {num_steps} steps; raise num_steps for {dataset_id!r}."
        )
    obs_space, act_space = spaces_from_env(env)
    extra = {"seed": seed, "deterministic_policy": deterministic}
    if isinstance(policy, (str, os.PathLike)) and policy != "random":
        extra["behavior_policy"] = str(policy)
    elif policy is None or policy == "random":
        extra["behavior_policy"] = "random"
    else:
        extra["behavior_policy"] = type(policy).__name__
    extra.update(dict(metadata or {}))
    return write_minari_dataset(
        dataset_id,
        episodes,
        observation_space=obs_space,
        action_space=act_space,
        env_id=env_id or gym_id_of(env),
        root=root,
        metadata=extra,
        algorithm_name=algorithm_name,
        description=description,
        force=force,
    )
