"""Observation normalisation statistics and reward scaling for offline datasets.

The statistics are computed once from the dataset's observations, applied in place to
"observation" and ("next", "observation"), and kept as a tiny TensorDict (``loc``, ``scale``)
that can be saved next to a checkpoint and turned into a TorchRL
:class:`~torchrl.envs.ObservationNorm` for the evaluation environment, so that training and
evaluation see the same inputs.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.envs import ObservationNorm

from torchrl_udac._atomic import atomic_torch_save

__all__ = [
    "OBSERVATION_KEYS",
    "check_reward_scale",
    "denormalize_observations_",
    "load_observation_stats",
    "normalize_observations_",
    "observation_norm_transform",
    "observation_stats",
    "save_observation_stats",
    "scale_rewards_",
]

#: Keys normalised by :func:`normalize_observations_`.
OBSERVATION_KEYS: tuple[NestedKey, ...] = ("observation", ("next", "observation"))

_CHUNK = 1 << 16


def observation_stats(
    td: TensorDictBase,
    *,
    key: NestedKey = "observation",
    eps: float = 1e-3,
) -> TensorDict:
    """Mean and standard deviation of ``td[key]`` over the batch, with ``scale = std + eps``.

    Computed in chunks with float64 accumulators (two passes), so a memory-mapped dataset of
    millions of rows is never copied whole. The standard deviation is the population one
    (divisor ``N``); ``eps`` keeps constant features finite.

    Args:
        td: transitions ``[N]``.

    Keyword Args:
        key: which entry to summarise.
        eps: added to the standard deviation (positive and finite).

    Returns:
        ``TensorDict(loc=[dim], scale=[dim])`` in float32.

    Examples:
        >>> td = TensorDict({"observation": torch.tensor([[0.0, 5.0], [2.0, 5.0]])}, [2])
        >>> s = observation_stats(td, eps=0.5)
        >>> s["loc"].tolist(), s["scale"].tolist()
        ([1.0, 5.0], [1.5, 0.5])
    """
    if not 0 < eps < math.inf:  # also refuses NaN, which would turn every observation to NaN
        raise ValueError(f"eps must be a positive finite number, got {eps}.")
    data = td.get(key)
    n = data.shape[0]
    if n == 0:
        raise ValueError("Cannot compute observation statistics of an empty dataset.")
    total = torch.zeros(data.shape[1:], dtype=torch.float64)
    for start in range(0, n, _CHUNK):
        total += data[start : start + _CHUNK].to(torch.float64).sum(0)
    mean = total / n
    sq = torch.zeros_like(mean)
    for start in range(0, n, _CHUNK):
        sq += (data[start : start + _CHUNK].to(torch.float64) - mean).pow(2).sum(0)
    std = (sq / n).sqrt()
    return TensorDict(
        {"loc": mean.to(torch.float32), "scale": (std + eps).to(torch.float32)}, batch_size=[]
    )


def _apply(td: TensorDictBase, keys: Sequence[NestedKey], fn) -> None:
    for key in keys:
        data = td.get(key)
        for start in range(0, data.shape[0], _CHUNK):
            chunk = data[start : start + _CHUNK]
            chunk.copy_(fn(chunk))


def normalize_observations_(
    td: TensorDictBase,
    stats: TensorDictBase,
    *,
    keys: Sequence[NestedKey] = OBSERVATION_KEYS,
) -> TensorDictBase:
    """In place: ``obs <- (obs - loc) / scale`` for each key (chunked, works on memmaps).

    Examples:
        >>> td = TensorDict({"observation": torch.tensor([[3.0]]),
        ...                  ("next", "observation"): torch.tensor([[5.0]])}, [1])
        >>> stats = TensorDict({"loc": torch.tensor([1.0]), "scale": torch.tensor([2.0])}, [])
        >>> normalize_observations_(td, stats)["next", "observation"].tolist()
        [[2.0]]
    """
    loc, scale = stats["loc"], stats["scale"]
    _apply(td, keys, lambda x: (x - loc.to(x)) / scale.to(x))
    return td


def denormalize_observations_(
    td: TensorDictBase,
    stats: TensorDictBase,
    *,
    keys: Sequence[NestedKey] = OBSERVATION_KEYS,
) -> TensorDictBase:
    """In place inverse of :func:`normalize_observations_`: ``obs <- obs * scale + loc``."""
    loc, scale = stats["loc"], stats["scale"]
    _apply(td, keys, lambda x: x * scale.to(x) + loc.to(x))
    return td


def check_reward_scale(scale: float) -> None:
    """Raises a clear error unless ``scale`` is a positive finite number.

    A zero, negative or NaN scale would erase the rewards, turn costs into gains or make every
    target NaN.
    """
    if not 0 < scale < math.inf:
        raise ValueError(f"reward_scale must be a positive finite number, got {scale}.")


def scale_rewards_(
    td: TensorDictBase, scale: float, *, key: NestedKey = ("next", "reward")
) -> TensorDictBase:
    """In place: ``reward <- scale * reward``; ``scale`` must be positive and finite.

    Examples:
        >>> td = TensorDict({("next", "reward"): torch.tensor([[2.0]])}, [1])
        >>> scale_rewards_(td, 0.5)["next", "reward"].tolist()
        [[1.0]]
    """
    check_reward_scale(scale)
    if scale != 1.0:
        _apply(td, [key], lambda x: x * scale)
    return td


def observation_norm_transform(
    stats: TensorDictBase, *, in_keys: Sequence[NestedKey] = ("observation",)
) -> ObservationNorm:
    """A TorchRL :class:`~torchrl.envs.ObservationNorm` computing ``(obs - loc) / scale``.

    Append it to the evaluation environment so that the policy sees observations normalised
    exactly as the training data were.

    Examples:
        >>> stats = TensorDict({"loc": torch.tensor([1.0]), "scale": torch.tensor([2.0])}, [])
        >>> t = observation_norm_transform(stats)
        >>> t(TensorDict({"observation": torch.tensor([5.0])}, []))["observation"].tolist()
        [2.0]
    """
    return ObservationNorm(
        loc=stats["loc"].clone(),
        scale=stats["scale"].clone(),
        in_keys=list(in_keys),
        standard_normal=True,
    )


def save_observation_stats(stats: TensorDictBase, path: str | os.PathLike) -> Path:
    """Save ``stats`` (``loc``, ``scale``) with ``torch.save``, atomically."""
    return atomic_torch_save({"loc": stats["loc"].clone(), "scale": stats["scale"].clone()}, path)


def load_observation_stats(path: str | os.PathLike) -> TensorDict:
    """Load statistics saved by :func:`save_observation_stats`."""
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    missing = {"loc", "scale"} - set(state)
    if missing:
        raise ValueError(f"{path} is not an observation-statistics file (missing {missing}).")
    return TensorDict({"loc": state["loc"], "scale": state["scale"]}, batch_size=[])
