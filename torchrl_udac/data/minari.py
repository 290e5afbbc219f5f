"""Load a local Minari dataset into a TorchRL replay buffer of transitions.

TorchRL 0.14.1's ``MinariExperienceReplay`` fills its storage with zeros (it builds the data in
memory and then calls ``memmap_like``, which makes an *empty* copy), so this loader reads the
data through Minari's own episode iterator instead and writes it, one episode at a time, into
a preallocated memory-mapped TensorDict: a million transitions never sit in RAM twice.

The transitions use the project's keys: "observation", "action", "episode",
("next", "observation"), ("next", "reward"), ("next", "terminated"), ("next", "truncated"),
("next", "done") = terminated | truncated, and, when the dataset's infos carry them,
("next", "risky") and ("next", "penalty").
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from minari import MinariDataset
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorStorage
from torchrl.data.replay_buffers.samplers import RandomSampler, Sampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from torchrl_udac.data.labels import GUIDANCE_LABEL_KEY
from torchrl_udac.data.multistep import check_n_step_arguments, n_step_transitions_
from torchrl_udac.data.normalization import (
    check_reward_scale,
    normalize_observations_,
    observation_stats,
    scale_rewards_,
)
from torchrl_udac.data.replay import DatasetReplayBuffer, check_dataset_matches_env
from torchrl_udac.data.scratch import _scratch_copy, remove_stale_scratch  # noqa: F401
from torchrl_udac.data.store import COLLECT_HINT, dataset_exists, dataset_path, datasets_root

__all__ = [
    "DatasetReplayBuffer",
    "check_dataset_matches_env",
    "load_minari_buffer",
    "minari_to_tensordict",
    "prepare_transitions_",
]

LabelFn = Callable[[TensorDictBase], torch.Tensor]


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


def prepare_transitions_(
    td: TensorDictBase,
    *,
    label_fn: LabelFn | None = None,
    reward_scale: float = 1.0,
    normalize_observations: bool = False,
    n_steps: int = 1,
    gamma: float = 0.99,
) -> TensorDictBase | None:
    """In place, in this order: store guidance labels, scale rewards, normalise observations,
    and, for ``n_steps > 1``, make ``n_steps``-step transitions discounted by ``gamma``
    (:func:`~torchrl_udac.data.n_step_transitions_`).

    Labels are computed from the raw data. Returns the observation statistics
    (``TensorDict(loc, scale)``) when observations are normalised, else ``None``.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"episode": torch.tensor([0, 0, 1]),
        ...                  ("next", "reward"): torch.tensor([[1.0], [1.0], [3.0]])}, [3])
        >>> from torchrl_udac.data.labels import top_return_label
        >>> prepare_transitions_(td, label_fn=top_return_label, reward_scale=0.5)
        >>> td["guidance_label"].tolist(), td["next", "reward"].squeeze(-1).tolist()
        ([0, 0, 1], [0.5, 0.5, 1.5])
    """
    check_reward_scale(reward_scale)
    if n_steps != 1:  # before anything is modified, so that bad arguments leave td as it was
        check_n_step_arguments(td, n_steps, gamma)
    if label_fn is not None:
        labels = torch.as_tensor(label_fn(td))
        if labels.shape != (td.shape[0],) or labels.is_floating_point():
            raise ValueError(
                f"label_fn must return one integer label per transition ([{td.shape[0]}]), got "
                f"shape {tuple(labels.shape)} and dtype {labels.dtype}."
            )
        with td.unlock_():
            td.set(GUIDANCE_LABEL_KEY, labels.to(torch.int64))
    scale_rewards_(td, reward_scale)
    stats = None
    if normalize_observations:
        stats = observation_stats(td)
        normalize_observations_(td, stats)
    if n_steps != 1:
        n_step_transitions_(td, n_steps, gamma)
    return stats


def load_minari_buffer(
    dataset_id: str,
    *,
    batch_size: int = 256,
    root: str | os.PathLike | None = None,
    scratch_dir: str | os.PathLike | None = None,
    normalize_observations: bool = False,
    reward_scale: float = 1.0,
    label_fn: LabelFn | None = None,
    n_steps: int = 1,
    gamma: float = 0.99,
    sampler: Sampler | None = None,
    device: str | torch.device = "cpu",
    info_keys: Sequence[str] = ("risky", "penalty"),
) -> DatasetReplayBuffer:
    """Load a local Minari dataset as a read-only TorchRL replay buffer.

    Steps, in order: read the episodes (:func:`minari_to_tensordict`), compute guidance
    labels from the raw data, scale the rewards, normalise the observations, make multi-step
    transitions. The transforms are applied once to the memory-mapped copy (the dataset on disk
    is never modified).

    Args:
        dataset_id: Minari id of a locally stored dataset.

    Keyword Args:
        batch_size: default batch size of ``sample()``.
        root: datasets root (default ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        scratch_dir: parent folder of the memory-mapped copy (default: system temp folder).
        normalize_observations: normalise "observation" and ("next", "observation") with the
            dataset's mean and ``std + 1e-3``; the statistics are kept as
            ``buffer.observation_stats`` and ``buffer.observation_norm()`` gives the matching
            TorchRL transform for the evaluation environment.
        reward_scale: multiply ("next", "reward") by this factor.
        label_fn: a labelling function (e.g. :func:`~torchrl_udac.data.labels.top_return_label`
            or ``functools.partial(no_risk_label, horizon=10)``) whose ``[N]`` integer output
            is stored under "guidance_label" (int64).
        n_steps: steps of each transition (1: as stored); more makes ``n_steps``-step
            transitions (:func:`~torchrl_udac.data.n_step_transitions_`) for n-step critic
            targets, with rewards discounted by ``gamma`` (pass the critic's).
        gamma: the discount of the multi-step reward sums.
        sampler: TorchRL sampler (default :class:`~torchrl.data.RandomSampler`).
        device: where sampled batches live. On ``"cpu"`` the storage stays memory-mapped;
            on another device the whole dataset is moved there once.
        info_keys: see :func:`minari_to_tensordict`.

    Returns:
        A :class:`DatasetReplayBuffer`.

    Examples:
        >>> import tempfile, numpy as np
        >>> from torchrl_udac.data.episodes import Episode
        >>> from torchrl_udac.data.writer import box_space, write_minari_dataset
        >>> root = tempfile.mkdtemp()
        >>> ep = Episode(np.zeros((4, 2), np.float32), np.zeros((3, 1), np.float32),
        ...              np.ones(3, np.float32), np.array([0, 0, 1], bool), np.zeros(3, bool))
        >>> _ = write_minari_dataset("demo/tiny-v0", [ep, ep], root=root,
        ...     observation_space=box_space(-1, 1, (2,)), action_space=box_space(-1, 1, (1,)))
        >>> rb = load_minari_buffer("demo/tiny-v0", root=root, batch_size=4)
        >>> len(rb), rb.sample()["next", "reward"].shape
        (6, torch.Size([4, 1]))
    """
    check_reward_scale(reward_scale)
    td = minari_to_tensordict(dataset_id, root=root, scratch_dir=scratch_dir, info_keys=info_keys)
    dataset = MinariDataset(dataset_path(dataset_id, root) / "data")
    metadata = {
        k: v
        for k, v in dataset.storage.metadata.items()
        if k not in ("observation_space", "action_space")
    }
    stats = prepare_transitions_(
        td,
        label_fn=label_fn,
        reward_scale=reward_scale,
        normalize_observations=normalize_observations,
        n_steps=n_steps,
        gamma=gamma,
    )
    device = torch.device(device)
    if device.type == "cpu":
        storage = TensorStorage(td)
    else:
        storage = TensorStorage(td.to(device), device=device)
    return DatasetReplayBuffer(
        dataset_id=dataset_id,
        observation_space=dataset.observation_space,
        action_space=dataset.action_space,
        metadata=metadata,
        observation_stats=stats,
        reward_scale=reward_scale,
        storage=storage,
        sampler=sampler if sampler is not None else RandomSampler(),
        writer=ImmutableDatasetWriter(),
        batch_size=batch_size,
    )
