"""Multi-step transitions of an offline dataset, for n-step critic targets.

An n-step transition replaces ``(s_t, a_t, r_t, s_{t+1})`` by ``(s_t, a_t, R_t, s_{t+m})`` with
``m = min(n, steps left in the episode)`` and ``R_t = sum_{k < m} gamma^k r_{t+k}``, and stores
``m`` under :data:`STEPS_KEY`, the key TorchRL's ``MultiStep`` uses. A critic then bootstraps
with ``gamma^m`` (:class:`~torchrl_udac.objectives.QuantileCriticLoss` reads the key). The
``m - 1`` intermediate actions are the dataset's, so the target mixes the behaviour's returns
into the learned policy's: it propagates rewards ``n`` times faster, at the price of that bias.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_udac.data.labels import episode_segments

__all__ = ["STEPS_KEY", "check_n_step_arguments", "n_step_transitions_"]

#: Where :func:`n_step_transitions_` stores ``m``, the steps from ``observation`` to
#: ``("next", "observation")`` (int64, ``[N, 1]``).
STEPS_KEY = "steps_to_next_obs"


def check_n_step_arguments(td: TensorDictBase, n_steps: int, gamma: float) -> None:
    """Raise the errors of :func:`n_step_transitions_` for bad arguments, touching nothing.

    Callers that change ``td`` in place before making multi-step transitions check first, so
    that a bad ``n_steps`` or ``gamma`` leaves the data as it was.
    """
    if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be an integer of at least 1, got {n_steps!r}.")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
    if STEPS_KEY in td.keys():
        raise ValueError(
            f"The transitions already hold {STEPS_KEY!r}: they are multi-step already. Load "
            "the dataset again instead of applying the transform twice."
        )


def n_step_transitions_(td: TensorDictBase, n_steps: int, gamma: float) -> TensorDictBase:
    """In place: turns the one-step transitions of ``td`` into ``n_steps``-step ones.

    ``td`` holds ``[N]`` transitions in trajectory order, episodes contiguous (as the loaders
    produce them; episodes are the runs of equal ``"episode"`` ids, or end at
    ``("next", "done")``). For each transition ``t`` with ``m = min(n_steps, steps left in its
    episode)``: ``("next", "reward")`` becomes ``sum_{k < m} gamma^k r_{t+k}``, every other
    ``("next", ...)`` entry (observation, terminated, truncated, done, risk flags) becomes that of
    transition ``t + m - 1``, and :data:`STEPS_KEY` holds ``m``. An episode that ends terminated
    keeps its termination on every transition whose ``m`` steps reach the end; a truncated one
    bootstraps from its last observation. Labels and other top-level entries are unchanged, so
    compute guidance labels before calling this.

    Args:
        td: the transitions (modified in place; a loader's memory-mapped copy is fine).
        n_steps: ``n >= 1``; 1 only adds :data:`STEPS_KEY` (all ones).
        gamma: the discount of the reward sums; pass the critic's.

    Returns:
        ``td``.

    Raises:
        ValueError: for ``n_steps < 1``, ``gamma`` outside ``[0, 1]``, a dataset that already
            holds :data:`STEPS_KEY`, or transitions out of trajectory order (the next
            observation of a transition is not the observation of the one after it).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({
        ...     "observation": torch.tensor([[0.0], [1.0], [2.0], [10.0]]),
        ...     "episode": torch.tensor([0, 0, 0, 1]),
        ...     ("next", "observation"): torch.tensor([[1.0], [2.0], [3.0], [11.0]]),
        ...     ("next", "reward"): torch.tensor([[1.0], [2.0], [4.0], [8.0]]),
        ...     ("next", "terminated"): torch.tensor([[False], [False], [True], [False]]),
        ...     ("next", "done"): torch.tensor([[False], [False], [True], [True]]),
        ... }, [4])
        >>> _ = n_step_transitions_(td, 2, gamma=0.5)
        >>> td["next", "reward"].squeeze(-1).tolist()  # 1 + 0.5 * 2, 2 + 0.5 * 4, 4, 8
        [2.0, 4.0, 4.0, 8.0]
        >>> td["next", "observation"].squeeze(-1).tolist(), td[STEPS_KEY].squeeze(-1).tolist()
        ([2.0, 3.0, 3.0, 11.0], [2, 2, 1, 1])
        >>> td["next", "terminated"].squeeze(-1).tolist()
        [False, True, True, False]
    """
    check_n_step_arguments(td, n_steps, gamma)
    n_steps = int(n_steps)
    n = td.shape[0]
    bounds, segment = episode_segments(td)
    done = td.get(("next", "done")).reshape(n).bool()
    # The last transition of each run: the end of an episode, or a done inside one.
    last = done.clone()
    last[bounds[1:] - 1] = True
    follows = ~last[:-1]  # transitions t whose successor t + 1 continues the trajectory
    obs, next_obs = td.get("observation"), td.get(("next", "observation"))
    if follows.any() and not torch.equal(next_obs[:-1][follows], obs[1:][follows]):
        bad = int((next_obs[:-1] != obs[1:]).flatten(1).any(-1).logical_and(follows).nonzero()[0])
        episode = td.get("episode")[bad] if "episode" in td.keys() else segment[bad]
        raise ValueError(
            f"Transition {bad}'s next observation is not the observation of transition "
            f"{bad + 1}, in the same episode (id {int(episode)}): multi-step targets "
            "need the transitions in trajectory order, as the dataset loaders give them."
        )
    index = torch.arange(n)
    end = torch.where(last, index, n).flip(0).cummin(0).values.flip(0)  # next run end at/after t
    steps = torch.clamp(end - index + 1, max=n_steps)
    reward = td.get(("next", "reward"))
    summed = torch.zeros_like(reward)
    shape = (n,) + (1,) * (reward.ndim - 1)
    for k in range(n_steps):
        weight = (k < steps).to(reward.dtype) * gamma**k
        summed += weight.view(shape) * reward[(index + k).clamp(max=n - 1)]
    shifted = td.get("next")[index + steps - 1].exclude("reward")
    with td.unlock_():
        td.get("next").update_(shifted)
        td.set(("next", "reward"), summed)
        td.set(STEPS_KEY, steps.unsqueeze(-1))
    return td
