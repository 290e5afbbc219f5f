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

import errno
import os
import shutil
import socket
import tempfile
import warnings
import weakref
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from minari import MinariDataset
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers.samplers import RandomSampler, Sampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from torchrl_udac.data.labels import GUIDANCE_LABEL_KEY
from torchrl_udac.data.multistep import check_n_step_arguments, n_step_transitions_
from torchrl_udac.data.normalization import (
    check_reward_scale,
    normalize_observations_,
    observation_norm_transform,
    observation_stats,
    scale_rewards_,
)
from torchrl_udac.data.store import COLLECT_HINT, dataset_exists, dataset_path, datasets_root

__all__ = [
    "DatasetReplayBuffer",
    "check_dataset_matches_env",
    "load_minari_buffer",
    "minari_to_tensordict",
    "prepare_transitions_",
]

LabelFn = Callable[[TensorDictBase], torch.Tensor]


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
_SCRATCH_PREFIX = "udac-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _scratch_owner() -> str:
    """``<pid>@<host>@``: whose scratch copy a folder is (the host keeps machines that share a
    temporary folder apart)."""
    return f"{os.getpid()}@{socket.gethostname().replace('@', '_')}@"


def remove_stale_scratch(scratch_dir: str | os.PathLike | None = None) -> list[str]:
    """Removes the scratch copies (``udac-<pid>@<host>@...`` folders) that processes of this
    host no longer alive left in ``scratch_dir`` (default: the system temporary folder), e.g.
    after a ``kill -9``; returns the removed paths. Copies of live processes or of other hosts,
    and other files, are left alone.
    """
    parent = tempfile.gettempdir() if scratch_dir is None else os.fspath(scratch_dir)
    host = _scratch_owner().split("@")[1]
    removed = []
    try:
        names = os.listdir(parent)
    except OSError:
        return removed
    for name in names:
        parts = name[len(_SCRATCH_PREFIX) :].split("@", 2)
        if not name.startswith(_SCRATCH_PREFIX) or len(parts) != 3 or parts[1] != host:
            continue
        path = os.path.join(parent, name)
        if parts[0].isdigit() and not _pid_alive(int(parts[0])) and os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def _make_scratch(scratch_dir: str | os.PathLike | None, dataset_id: str) -> str:
    if scratch_dir is not None:
        os.makedirs(scratch_dir, exist_ok=True)
    remove_stale_scratch(scratch_dir)
    prefix = _SCRATCH_PREFIX + _scratch_owner() + dataset_id.replace("/", "_") + "-"
    return tempfile.mkdtemp(prefix=prefix, dir=scratch_dir)


def _scratch_full_error(folder: str, needed: int, free: int | None) -> OSError:
    have = "" if free is None else f", {free / 2**20:.1f} MiB free"
    return OSError(
        errno.ENOSPC,
        f"Not enough space for the dataset's scratch copy in {os.path.dirname(folder)} "
        f"({needed / 2**20:.1f} MiB needed{have}). Free some space, or point TMPDIR (or "
        "scratch_dir=) to a disk with room.",
    )


def _reserve(folder: str, needed: int) -> None:
    """Allocates the memory-mapped files' blocks now, so that a full disk is an error here
    rather than a SIGBUS at the first write into a page the disk cannot hold."""
    free = shutil.disk_usage(folder).free
    if free < needed:
        raise _scratch_full_error(folder, needed, free)
    for parent, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(parent, name)
            size = os.path.getsize(path)
            if size == 0 or not hasattr(os, "posix_fallocate"):
                continue
            fd = os.open(path, os.O_RDWR)
            try:
                os.posix_fallocate(fd, 0, size)
            except OSError as err:
                if err.errno in (errno.ENOSPC, errno.EDQUOT):
                    raise _scratch_full_error(folder, needed, None) from err
                if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                    raise
            finally:
                os.close(fd)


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

    def _empty(shape, dtype=torch.float32):
        return torch.empty((), dtype=dtype).expand(n, *shape)

    layout = TensorDict(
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
    prefix = _make_scratch(scratch_dir, dataset_id)
    try:
        td = layout.memmap_like(prefix)
        _reserve(prefix, int(layout.bytes()))
    except OSError as err:
        shutil.rmtree(prefix, ignore_errors=True)
        if err.errno in (errno.ENOSPC, errno.EDQUOT) and "scratch copy" not in str(err):
            raise _scratch_full_error(prefix, int(layout.bytes()), None) from err
        raise
    except BaseException:
        shutil.rmtree(prefix, ignore_errors=True)
        raise
    weakref.finalize(td, shutil.rmtree, prefix, True)

    nonfinite = {"observations": 0, "actions": 0, "rewards": 0}
    offset = 0
    nxt = td.get("next")
    for episode in dataset.iterate_episodes():
        steps = len(episode.rewards)
        if steps == 0:
            continue
        if offset + steps > n:
            raise ValueError(
                f"Minari dataset {dataset_id!r} holds more steps than its metadata says ({n})."
            )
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
        sl = slice(offset, offset + steps)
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
                    f"{first.id} has; pass info_keys=() to skip it."
                )
            value = torch.from_numpy(np.ascontiguousarray(value[:, :1])).to(dtype)
            if dtype == torch.float32:
                nonfinite.setdefault(f"infos[{key!r}]", 0)
                nonfinite[f"infos[{key!r}]"] += int((~torch.isfinite(value)).sum())
            nxt[key][sl] = value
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
