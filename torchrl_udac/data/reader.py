"""Read a local Minari dataset into a memory-mapped TensorDict of transitions.

TorchRL 0.14.1's ``MinariExperienceReplay`` fills its storage with zeros (it builds the data in
memory and then calls ``memmap_like``, which makes an *empty* copy), so this reader goes through
Minari's own episode iterator instead and writes the data, one episode at a time, into a
preallocated memory-mapped TensorDict: a million transitions never sit in RAM twice.

The transitions use the project's keys: "observation", "action", "episode",
("next", "observation"), ("next", "reward"), ("next", "terminated"), ("next", "truncated"),
("next", "done") = terminated | truncated, and, when the dataset's infos carry them,
("next", "risky") and ("next", "penalty").
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from minari import MinariDataset
from tensordict import TensorDict

from torchrl_udac.data.scratch import _scratch_copy
from torchrl_udac.data.store import COLLECT_HINT, dataset_exists, dataset_path, datasets_root

__all__ = ["ACTION_TOLERANCE", "minari_to_tensordict"]


def _missing_dataset_error(dataset_id: str, root: str | os.PathLike | None) -> FileNotFoundError:
    return FileNotFoundError(
        f"Minari dataset {dataset_id!r} is not available locally (looked in "
        f"{dataset_path(dataset_id, root)}, datasets root {datasets_root(root)}); datasets "
        f"cannot be downloaded on this machine: {COLLECT_HINT}, or set MINARI_DATASETS_PATH "
        "(or root=) to the folder that holds it."
    )


def _box_shape(space: gym.Space, name: str) -> tuple[int, ...]:
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(
            f"The dataset's {name} space is {space}; only Box spaces are supported. "
            "Flatten dict/tuple observations before writing the dataset."
        )
    return tuple(space.shape)


def _info_array(infos: dict | None, key: str, steps: int, episode: int) -> np.ndarray | None:
    if not infos or key not in infos:
        return None
    value = np.asarray(infos[key])
    if value.shape[0] == steps + 1:  # Minari's convention: infos[0] is the reset info
        value = value[1:]
    elif value.shape[0] != steps:
        raise ValueError(
            f"Episode {episode}: info {key!r} has {value.shape[0]} entries for {steps} steps."
        )
    return value.reshape(steps, -1)


#: How far outside the action space (as a share of its width) an action may lie before the
#: loader warns.
ACTION_TOLERANCE = 0.1


def _warn_far_actions(dataset_id: str, actions: torch.Tensor, space: gym.Space) -> None:
    low = torch.as_tensor(np.asarray(space.low, dtype=np.float32)).reshape(-1)
    high = torch.as_tensor(np.asarray(space.high, dtype=np.float32)).reshape(-1)
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        return
    slack = ACTION_TOLERANCE * (high - low)
    flat = actions.reshape(len(actions), -1)
    far = (flat < low - slack) | (flat > high + slack)
    count = int(far.any(-1).sum())
    if count:
        excess = torch.maximum(low - flat, flat - high).max()
        warnings.warn(
            f"Minari dataset {dataset_id!r}: {count} of {len(flat)} actions lie more than "
            f"{ACTION_TOLERANCE:.0%} of the action space's width outside it (up to "
            f"{float(excess):.3g} beyond a bound); the policy's actions are clipped to the space, "
            "so check the dataset's actions or its action space.",
            stacklevel=3,
        )


def _layout(
    n: int, obs_shape: tuple[int, ...], act_shape: tuple[int, ...], flag_dtypes: dict
) -> TensorDict:
    """The fields of ``n`` transitions, as expanded empty tensors (no memory yet)."""

    def _empty(shape, dtype=torch.float32):
        return torch.empty((), dtype=dtype).expand(n, *shape)

    return TensorDict(
        {
            "observation": _empty(obs_shape),
            "action": _empty(act_shape),
            "episode": _empty((), torch.int64),
            "next": {
                "observation": _empty(obs_shape),
                "reward": _empty((1,)),
                "terminated": _empty((1,), torch.bool),
                "truncated": _empty((1,), torch.bool),
                "done": _empty((1,), torch.bool),
                **{k: _empty((1,), dt) for k, dt in flag_dtypes.items()},
            },
        },
        batch_size=[n],
    )


def _copy_episode(
    td: TensorDict,
    sl: slice,
    episode: Any,
    flag_dtypes: dict,
    nonfinite: dict[str, int],
    context: tuple[str, tuple[int, ...], tuple[int, ...], int],
) -> None:
    """Writes one Minari episode into the transitions ``td[sl]`` and counts its non-finite
    values into ``nonfinite``; ``context``: the dataset's id, its observation and action shapes
    and the first episode's id (for the errors)."""
    dataset_id, obs_shape, act_shape, first_id = context
    steps = sl.stop - sl.start
    nxt = td.get("next")
    obs = np.asarray(episode.observations, dtype=np.float32)
    act = np.asarray(episode.actions, dtype=np.float32)
    rew = np.asarray(episode.rewards, dtype=np.float32)
    if obs.shape != (steps + 1, *obs_shape) or act.shape != (steps, *act_shape):
        raise ValueError(
            f"Episode {episode.id} of {dataset_id!r}: observations {obs.shape} / actions "
            f"{act.shape} do not match {steps} steps of spaces {obs_shape} / {act_shape}."
        )
    for name, arr in (("observations", obs), ("actions", act), ("rewards", rew)):
        nonfinite[name] += int(arr.size - np.count_nonzero(np.isfinite(arr)))
    term = np.asarray(episode.terminations, dtype=bool).reshape(steps, 1)
    trunc = np.asarray(episode.truncations, dtype=bool).reshape(steps, 1)
    td["observation"][sl] = torch.from_numpy(obs[:-1])
    nxt["observation"][sl] = torch.from_numpy(obs[1:])
    td["action"][sl] = torch.from_numpy(act)
    td["episode"][sl] = int(episode.id)
    nxt["reward"][sl] = torch.from_numpy(rew).reshape(steps, 1)
    nxt["terminated"][sl] = torch.from_numpy(term)
    nxt["truncated"][sl] = torch.from_numpy(trunc)
    nxt["done"][sl] = torch.from_numpy(term | trunc)
    for key, dtype in flag_dtypes.items():
        value = _info_array(episode.infos, key, steps, int(episode.id))
        if value is None:
            raise ValueError(
                f"Episode {episode.id} of {dataset_id!r} lacks info {key!r} that episode "
                f"{first_id} has; pass info_keys=() to skip it."
            )
        value = torch.from_numpy(np.ascontiguousarray(value[:, :1])).to(dtype)
        if dtype == torch.float32:
            nonfinite.setdefault(f"infos[{key!r}]", 0)
            nonfinite[f"infos[{key!r}]"] += int((~torch.isfinite(value)).sum())
        nxt[key][sl] = value


def minari_to_tensordict(
    dataset_id: str,
    *,
    root: str | os.PathLike | None = None,
    scratch_dir: str | os.PathLike | None = None,
    info_keys: Sequence[str] = ("risky", "penalty"),
) -> TensorDict:
    """Read a local Minari dataset into a memory-mapped TensorDict of transitions.

    Args:
        dataset_id: Minari id, e.g. ``"torchrl_udac/riskypointmass/sac-replay-seed0-v0"``.

    Keyword Args:
        root: datasets root (default ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        scratch_dir: parent folder of the memory-mapped copy (default: the system temporary
            folder). The copy lives in a fresh sub-folder ``udac-<pid>@<host>@...`` that is deleted
            when the returned TensorDict is garbage collected or the process exits; folders
            left by processes that died without cleaning up (``kill -9``) are removed first.
            Its disk space is reserved up front: a full disk is an ``OSError`` that says so.
        info_keys: Minari info entries copied to ``("next", key)`` when the dataset has them
            (bool infos stay bool, others become float32), each ``[N, 1]``.

    Returns:
        A locked, memory-mapped ``TensorDict`` with batch size ``[N]`` (N = total steps):
        float32 "observation", "action", ("next", "observation"), ("next", "reward")
        ``[N, 1]``; bool ("next", "terminated"), ("next", "truncated"), ("next", "done")
        ``[N, 1]``; int64 "episode" ``[N]`` (Minari's episode id). ``td.metadata`` is not set;
        the Minari metadata is available from :func:`load_minari_buffer`.

    Raises:
        FileNotFoundError: the dataset is not stored locally (it names ``udac collect``).
        ValueError: the data hold NaN or inf values (the message names each field and count),
            or the episodes are inconsistent with the metadata.
        OSError: the scratch folder's disk has no room for the copy.

    Warns:
        UserWarning: when actions lie far outside the dataset's (bounded) action space.
    """
    if not dataset_exists(dataset_id, root):
        raise _missing_dataset_error(dataset_id, root)
    dataset = MinariDataset(dataset_path(dataset_id, root) / "data")
    obs_shape = _box_shape(dataset.observation_space, "observation")
    act_shape = _box_shape(dataset.action_space, "action")
    n = int(dataset.total_steps)
    if n == 0:
        raise ValueError(f"Minari dataset {dataset_id!r} holds no transitions.")

    first = next(iter(dataset.iterate_episodes([int(dataset.episode_indices[0])])))
    flag_dtypes = {}
    for key in info_keys:
        value = _info_array(first.infos, key, len(first.rewards), int(first.id))
        if value is not None:
            flag_dtypes[key] = torch.bool if value.dtype == np.bool_ else torch.float32
    td = _scratch_copy(_layout(n, obs_shape, act_shape, flag_dtypes), scratch_dir, dataset_id)
    nonfinite = {"observations": 0, "actions": 0, "rewards": 0}
    offset = 0
    for episode in dataset.iterate_episodes():
        steps = len(episode.rewards)
        if steps == 0:
            continue
        if offset + steps > n:
            raise ValueError(
                f"Minari dataset {dataset_id!r} holds more steps than its metadata says ({n})."
            )
        context = (dataset_id, obs_shape, act_shape, int(first.id))
        _copy_episode(td, slice(offset, offset + steps), episode, flag_dtypes, nonfinite, context)
        offset += steps
    if offset != n:
        raise ValueError(
            f"Minari dataset {dataset_id!r} holds {offset} steps but its metadata says {n}."
        )
    bad = {k: v for k, v in nonfinite.items() if v}
    if bad:
        detail = ", ".join(f"{k}: {v}" for k, v in bad.items())
        raise ValueError(
            f"Minari dataset {dataset_id!r} contains non-finite (NaN or inf) values "
            f"({detail}); clean the dataset or rebuild it."
        )
    _warn_far_actions(dataset_id, td["action"], dataset.action_space)
    return td
