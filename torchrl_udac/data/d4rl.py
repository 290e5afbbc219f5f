"""D4RL datasets, when they are present locally, as transitions with the project's keys.

Two local sources are understood:

* TorchRL's D4RL cache, ``<root>/<dataset_id>`` (a memory-mapped TensorDict written by
  :class:`torchrl.data.datasets.D4RLExperienceReplay` on a machine with network access; root
  defaults to TorchRL's ``~/.cache/torchrl/d4rl``), read through ``D4RLExperienceReplay``
  with ``download=False``;
* a raw D4RL HDF5 file (``observations``, ``actions``, ``rewards``, ``terminals``,
  ``timeouts``, optionally ``next_observations``), e.g. from ``~/.d4rl/datasets``.

Nothing is downloaded. The conversion from D4RL's arrays is a pure function,
:func:`d4rl_arrays_to_tensordict`, so it can be tested without the data.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorStorage
from torchrl.data.replay_buffers.samplers import RandomSampler, Sampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from torchrl_udac.data.prepare import LabelFn, prepare_transitions_
from torchrl_udac.data.replay import DatasetReplayBuffer

__all__ = [
    "d4rl_arrays_to_tensordict",
    "episode_index_from_done",
    "load_d4rl_buffer",
    "torchrl_d4rl_to_tensordict",
]

_REQUIRED = ("observations", "actions", "rewards", "terminals")


def episode_index_from_done(done: torch.Tensor) -> torch.Tensor:
    """Episode index of each transition of a stream where ``done`` ends an episode.

    Examples:
        >>> episode_index_from_done(torch.tensor([0, 1, 0, 0, 1, 0]).bool()).tolist()
        [0, 0, 1, 1, 1, 2]
    """
    done = done.reshape(done.shape[0], -1)[:, 0].bool()
    idx = torch.zeros(done.shape[0], dtype=torch.int64)
    idx[1:] = done[:-1].long().cumsum(0)
    return idx


def _check_finite(td: TensorDictBase, source: str) -> None:
    problems = []
    for key, value in td.items(include_nested=True, leaves_only=True):
        if value.is_floating_point():
            bad = int((~torch.isfinite(value)).sum())
            if bad:
                problems.append(f"{key}: {bad}")
    if problems:
        raise ValueError(
            f"D4RL data {source} contains non-finite (NaN or inf) values ({', '.join(problems)})."
        )


def _end_before_dropped(keep: np.ndarray, ended: np.ndarray) -> np.ndarray:
    """Rows that become an episode's last kept row when the row after them is dropped.

    Examples:
        >>> keep = np.array([True, True, False, True, False])
        >>> _end_before_dropped(keep, np.zeros(5, bool)).tolist()
        [1, 3]
    """
    prev = np.flatnonzero(~keep) - 1
    prev = prev[prev >= 0]
    return prev[keep[prev] & ~ended[prev]]


def d4rl_arrays_to_tensordict(arrays: Mapping[str, np.ndarray]) -> TensorDict:
    """Convert D4RL's flat arrays into transitions with the project's keys.

    D4RL stores one row per step: ``observations[t]``, ``actions[t]``, ``rewards[t]``,
    ``terminals[t]`` (the step reached a terminal state), ``timeouts[t]`` (the episode was cut
    after the step) and, in most files, ``next_observations[t]``. Mapping: observations ->
    "observation", actions -> "action", rewards -> ("next", "reward"), terminals ->
    ("next", "terminated"), timeouts -> ("next", "truncated") (``timeouts & ~terminals``),
    ("next", "done") = terminated | truncated, next_observations -> ("next", "observation").
    "episode" counts the episodes ended by done.

    Without ``next_observations`` the next observation is ``observations[t + 1]``; rows whose
    successor is unknown (a time-out, or the last row when it is not terminal) are dropped, and
    terminal rows get a zero next observation (it is never used: the target is masked).

    Args:
        arrays: a mapping with at least observations, actions, rewards, terminals.

    Returns:
        A float32/bool/int64 ``TensorDict`` of shape ``[N]``.

    Examples:
        >>> arrays = {
        ...     "observations": np.arange(8, dtype=np.float64).reshape(4, 2),
        ...     "actions": np.zeros((4, 1)),
        ...     "rewards": np.array([1.0, 2.0, 3.0, 4.0]),
        ...     "terminals": np.array([0, 1, 0, 0], bool),
        ...     "timeouts": np.array([0, 0, 0, 1], bool),
        ...     "next_observations": np.arange(2, 10, dtype=np.float64).reshape(4, 2),
        ... }
        >>> td = d4rl_arrays_to_tensordict(arrays)
        >>> td["episode"].tolist(), td["next", "done"].squeeze(-1).tolist()
        ([0, 0, 1, 1], [False, True, False, True])
    """
    missing = [k for k in _REQUIRED if k not in arrays]
    if missing:
        raise KeyError(
            f"D4RL arrays lack {missing}; expected observations, actions, rewards, terminals "
            "(and usually timeouts, next_observations)."
        )
    obs = np.asarray(arrays["observations"])
    n = obs.shape[0]
    lengths = {k: len(np.asarray(v)) for k, v in arrays.items() if isinstance(v, np.ndarray)}
    wrong = {k: v for k, v in lengths.items() if v != n and not k.startswith("metadata")}
    if wrong:
        raise ValueError(f"D4RL arrays disagree in length with observations ({n}): {wrong}.")
    terminated = np.asarray(arrays["terminals"]).reshape(n).astype(bool)
    if "timeouts" in arrays:
        truncated = np.asarray(arrays["timeouts"]).reshape(n).astype(bool) & ~terminated
    else:
        truncated = np.zeros(n, dtype=bool)
    keep = np.ones(n, dtype=bool)
    if "next_observations" in arrays:
        next_obs = np.asarray(arrays["next_observations"])
    else:
        next_obs = np.zeros_like(obs)
        next_obs[:-1] = obs[1:]
        next_obs[terminated] = 0
        keep &= ~truncated
        if n and not terminated[-1]:
            keep[-1] = False
        # a dropped row still ended its episode: the kept row before it becomes the end
        truncated[_end_before_dropped(keep, terminated)] = True

    def f32(x):
        return torch.as_tensor(np.asarray(x)[keep], dtype=torch.float32)

    term = torch.as_tensor(terminated[keep]).unsqueeze(-1)
    trunc = torch.as_tensor(truncated[keep]).unsqueeze(-1)
    done = term | trunc
    m = int(keep.sum())
    td = TensorDict(
        {
            "observation": f32(obs),
            "action": f32(arrays["actions"]).reshape(m, -1),
            "episode": episode_index_from_done(done) if m else torch.zeros(0, dtype=torch.long),
            "next": {
                "observation": f32(next_obs),
                "reward": f32(arrays["rewards"]).reshape(m, 1),
                "terminated": term,
                "truncated": trunc,
                "done": done,
            },
        },
        batch_size=[m],
    )
    _check_finite(td, "arrays")
    return td


def torchrl_d4rl_to_tensordict(data: TensorDictBase) -> TensorDict:
    """Convert the storage of TorchRL's ``D4RLExperienceReplay`` to the project's keys.

    TorchRL's loader zeroes ``("next", "observation")`` on every done step, which is harmless
    after a termination but loses the real successor of a time-out; such rows are dropped
    (the previous row, if it belongs to the same episode, becomes the truncated end).

    Args:
        data: TorchRL's D4RL transitions (``"observation"``, ``"action"``,
            ``("next", "observation" | "reward" | "terminated" | "truncated" | "done")``).

    Returns:
        A ``TensorDict`` ``[N']`` with the same layout as :func:`d4rl_arrays_to_tensordict`.
    """
    nxt = data.get("next")
    n = data.shape[0]
    terminated = nxt.get("terminated").reshape(n).bool().cpu().numpy()
    if "truncated" in nxt.keys():
        truncated = nxt.get("truncated").reshape(n).bool().cpu().numpy()
    else:
        truncated = nxt.get("done").reshape(n).bool().cpu().numpy() & ~terminated
    arrays = {
        "observations": data.get("observation").cpu().numpy(),
        "actions": data.get("action").cpu().numpy(),
        "rewards": nxt.get("reward").reshape(n).cpu().numpy(),
        "terminals": terminated,
        "timeouts": truncated,
        "next_observations": nxt.get("observation").cpu().numpy(),
    }
    td = d4rl_arrays_to_tensordict(arrays)
    keep = ~td["next", "truncated"].squeeze(-1).numpy()
    ends = torch.as_tensor(
        _end_before_dropped(keep, td["next", "done"].squeeze(-1).numpy()), dtype=torch.long
    )
    td["next", "truncated"][ends] = True
    td["next", "done"][ends] = True
    td = td[torch.as_tensor(keep)]
    td["episode"] = episode_index_from_done(td["next", "done"])
    return td


def _read_hdf5(path: Path) -> dict[str, np.ndarray]:
    import h5py

    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        for key in (*_REQUIRED, "timeouts", "next_observations"):
            if key in f:
                out[key] = f[key][()]
    return out


def load_d4rl_buffer(
    dataset_id: str,
    *,
    batch_size: int = 256,
    root: str | os.PathLike | None = None,
    hdf5_path: str | os.PathLike | None = None,
    normalize_observations: bool = False,
    reward_scale: float = 1.0,
    label_fn: LabelFn | None = None,
    n_steps: int = 1,
    gamma: float = 0.99,
    sampler: Sampler | None = None,
    device: str | torch.device = "cpu",
) -> DatasetReplayBuffer:
    """Load a locally present D4RL dataset as a read-only replay buffer.

    Args:
        dataset_id: D4RL name, e.g. ``"hopper-medium-v2"``.

    Keyword Args:
        batch_size: default batch size of ``sample()``.
        root: TorchRL's D4RL cache root (default: TorchRL's own, ``~/.cache/torchrl/d4rl``).
        hdf5_path: a raw D4RL HDF5 file to read instead of TorchRL's cache.
        normalize_observations, reward_scale, label_fn, n_steps, gamma, sampler, device: as in
            :func:`~torchrl_udac.data.minari.load_minari_buffer`.

    Returns:
        A :class:`~torchrl_udac.data.minari.DatasetReplayBuffer`.

    Raises:
        FileNotFoundError: neither TorchRL's cache nor ``hdf5_path`` holds the data (nothing
            is downloaded).
    """
    if hdf5_path is not None:
        path = Path(hdf5_path)
        if not path.is_file():
            raise FileNotFoundError(f"D4RL HDF5 file {path} does not exist.")
        td = d4rl_arrays_to_tensordict(_read_hdf5(path))
    else:
        from torchrl.data.datasets import D4RLExperienceReplay
        from torchrl.data.datasets.utils import _get_root_dir

        cache_root = Path(root) if root is not None else Path(_get_root_dir("d4rl"))
        if not (cache_root / dataset_id).exists():
            raise FileNotFoundError(
                f"D4RL dataset {dataset_id!r} is not available locally (no TorchRL cache at "
                f"{cache_root / dataset_id}) and this machine cannot download it. Copy TorchRL's "
                "D4RL cache there, pass hdf5_path= to a raw D4RL file, or use a locally built "
                "Minari dataset (`udac collect <recipe>`)."
            )
        replay = D4RLExperienceReplay(
            dataset_id, batch_size=batch_size, root=cache_root, download=False
        )
        td = torchrl_d4rl_to_tensordict(replay.storage._storage)
    stats = prepare_transitions_(
        td,
        label_fn=label_fn,
        reward_scale=reward_scale,
        normalize_observations=normalize_observations,
        n_steps=n_steps,
        gamma=gamma,
    )
    device = torch.device(device)
    return DatasetReplayBuffer(
        dataset_id=dataset_id,
        metadata={"source": "d4rl"},
        observation_stats=stats,
        reward_scale=reward_scale,
        storage=TensorStorage(td.to(device), device=device),
        sampler=sampler if sampler is not None else RandomSampler(),
        writer=ImmutableDatasetWriter(),
        batch_size=batch_size,
    )
