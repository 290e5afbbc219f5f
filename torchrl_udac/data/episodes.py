"""Whole episodes as plain arrays, and how to cut a stream of transitions into them.

An :class:`Episode` is what the collectors produce and what the Minari writer stores: ``T``
steps, ``T + 1`` observations (Minari's convention: the last one is the observation after the
final step), terminations and truncations kept apart, and per-step info flags such as
``"risky"`` and ``"penalty"``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase

__all__ = ["Episode", "episode_returns", "split_episodes"]


@dataclass(frozen=True)
class Episode:
    """One episode as numpy arrays.

    Attributes:
        observations: ``[T + 1, obs_dim]``; ``observations[t + 1]`` follows ``actions[t]``.
        actions: ``[T, act_dim]``.
        rewards: ``[T]``.
        terminations: ``[T]`` bool, true where the MDP reached a terminal state.
        truncations: ``[T]`` bool, true where the episode was cut (time limit, end of
            collection) without reaching a terminal state.
        infos: per-step arrays of length ``T`` (``infos[k][t]`` is the info after step ``t``).
        seed: the reset seed of the episode, when known.

    Examples:
        >>> ep = Episode(
        ...     observations=np.zeros((3, 2), np.float32),
        ...     actions=np.zeros((2, 1), np.float32),
        ...     rewards=np.array([1.0, 2.0], np.float32),
        ...     terminations=np.array([False, True]),
        ...     truncations=np.array([False, False]),
        ... )
        >>> len(ep), float(ep.rewards.sum())
        (2, 3.0)
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    seed: int | None = None

    def __post_init__(self) -> None:
        steps = len(self.rewards)
        if steps == 0:
            raise ValueError("An episode needs at least one step; got an empty one.")
        checks = {
            "observations": (len(self.observations), steps + 1),
            "actions": (len(self.actions), steps),
            "terminations": (len(self.terminations), steps),
            "truncations": (len(self.truncations), steps),
        }
        for key, value in self.infos.items():
            checks[f"infos[{key!r}]"] = (len(value), steps)
        for name, (got, want) in checks.items():
            if got != want:
                raise ValueError(
                    f"Episode field {name} has {got} entries, expected {want} for an episode "
                    f"of {steps} steps (observations hold T + 1 entries, the rest T)."
                )

    def __len__(self) -> int:
        return len(self.rewards)


def episode_returns(episodes: Sequence[Episode]) -> np.ndarray:
    """Undiscounted return of each episode (float64).

    Examples:
        >>> ep = Episode(np.zeros((2, 1)), np.zeros((1, 1)), np.array([-1.5]),
        ...              np.array([False]), np.array([True]))
        >>> episode_returns([ep, ep]).tolist()
        [-1.5, -1.5]
    """
    return np.array([float(np.sum(ep.rewards, dtype=np.float64)) for ep in episodes])


def _numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def _end_flags(nxt: TensorDictBase) -> tuple[np.ndarray, np.ndarray]:
    """The flat ``(terminated, truncated)`` flags of ``td["next"]``: truncated from its
    ``"truncated"`` entry, else from ``"done"``, and never where it terminated."""
    terminated = _numpy(nxt.get("terminated")).reshape(-1).astype(bool)
    if "truncated" in nxt.keys():
        truncated = _numpy(nxt.get("truncated")).reshape(-1).astype(bool)
    else:
        truncated = _numpy(nxt.get("done")).reshape(-1).astype(bool) & ~terminated
    return terminated, truncated & ~terminated


def split_episodes(
    td: TensorDictBase,
    *,
    traj_key: str | tuple[str, ...] = ("collector", "traj_ids"),
    info_keys: Sequence[str] = ("risky", "penalty"),
    incomplete: str = "drop",
    seeds: Mapping[int, int] | None = None,
) -> list[Episode]:
    """Cut a time-ordered stream of transitions (a collector's output) into episodes.

    Consecutive transitions with the same trajectory id form one episode. An episode that
    does not end with ``("next", "done")`` (the collection stopped in its middle) is dropped
    (``incomplete="drop"``) or kept with its last step marked as truncated
    (``incomplete="truncate"``, right for a replay buffer whose last episode was cut by the end
    of training: its final next observation is real, only the episode is unfinished).

    Args:
        td: transitions with shape ``[N]`` holding "observation", "action",
            ("next", "observation"), ("next", "reward"), ("next", "terminated"),
            ("next", "truncated") or ("next", "done"), and ``traj_key``.

    Keyword Args:
        traj_key: key of the trajectory ids.
        info_keys: flags to copy from ``("next", key)`` into ``Episode.infos`` when present.
        incomplete: ``"drop"`` or ``"truncate"``, see above.
        seeds: optional trajectory id to reset seed mapping.

    Returns:
        The episodes in order.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({
        ...     "observation": torch.arange(5.0).unsqueeze(-1),
        ...     "action": torch.zeros(5, 1),
        ...     ("collector", "traj_ids"): torch.tensor([0, 0, 1, 1, 1]),
        ...     ("next", "observation"): torch.arange(1.0, 6.0).unsqueeze(-1),
        ...     ("next", "reward"): torch.ones(5, 1),
        ...     ("next", "terminated"): torch.tensor([[False], [True], [False], [False], [False]]),
        ...     ("next", "truncated"): torch.zeros(5, 1, dtype=torch.bool),
        ... }, batch_size=[5])
        >>> [len(e) for e in split_episodes(td)]
        [2]
        >>> eps = split_episodes(td, incomplete="truncate")
        >>> [len(e) for e in eps], eps[1].truncations.tolist()
        ([2, 3], [False, False, True])
    """
    if incomplete not in ("drop", "truncate"):
        raise ValueError(f"incomplete must be 'drop' or 'truncate', got {incomplete!r}.")
    if td.ndim != 1:
        raise ValueError(
            f"split_episodes expects a flat stream of transitions [N], got batch size "
            f"{tuple(td.batch_size)}; reshape(-1) a single-environment collection first."
        )
    if td.numel() == 0:
        return []
    traj = td.get(traj_key, None)
    if traj is None:
        raise KeyError(f"Transitions carry no trajectory ids under {traj_key!r}.")
    traj = _numpy(traj).reshape(-1)
    nxt = td.get("next")
    terminated, truncated = _end_flags(nxt)
    obs = _numpy(td.get("observation"))
    next_obs = _numpy(nxt.get("observation"))
    actions = _numpy(td.get("action"))
    rewards = _numpy(nxt.get("reward")).reshape(len(traj), -1)[:, 0]
    flags = {k: _numpy(nxt.get(k)).reshape(-1) for k in info_keys if k in nxt.keys()}

    starts = np.flatnonzero(np.r_[True, traj[1:] != traj[:-1]])
    ends = np.r_[starts[1:], len(traj)]
    episodes = []
    for start, end in zip(starts, ends):
        term = terminated[start:end].copy()
        trunc = truncated[start:end].copy()
        ended = term[:-1] | trunc[:-1]
        if ended.any():
            raise ValueError(
                f"Trajectory {int(traj[start])} has a done flag before its last step; the "
                "transitions are not one time-ordered stream from a single environment."
            )
        if not (term[-1] or trunc[-1]):
            if incomplete == "drop":
                continue
            trunc[-1] = True
        episodes.append(
            Episode(
                observations=np.concatenate([obs[start:end], next_obs[end - 1 : end]], 0),
                actions=actions[start:end],
                rewards=rewards[start:end],
                terminations=term,
                truncations=trunc,
                infos={k: v[start:end] for k, v in flags.items()},
                seed=None if seeds is None else seeds.get(int(traj[start])),
            )
        )
    return episodes
