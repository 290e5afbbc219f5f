"""The transforms applied once to a dataset's transitions before training: guidance labels,
reward scaling, observation normalisation and multi-step transitions."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase

from torchrl_udac.data.labels import GUIDANCE_LABEL_KEY
from torchrl_udac.data.multistep import check_n_step_arguments, n_step_transitions_
from torchrl_udac.data.normalization import (
    check_reward_scale,
    normalize_observations_,
    observation_stats,
    scale_rewards_,
)

__all__ = ["LabelFn", "prepare_transitions_"]

#: A labelling function: transitions ``[N]`` to one integer guidance label each.
LabelFn = Callable[[TensorDictBase], torch.Tensor]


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
