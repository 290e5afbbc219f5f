"""A dataset buffer relabelled once with a stochastic-reward rule, ready for training.

The risk-sensitive MuJoCo benchmark trains on a dataset whose rewards were relabelled **once**
with a seeded generator (:func:`~torchrl_udac.envs.relabel_rewards`) and evaluates in an
environment with the same rule (``make_env(..., reward_preset=...)``). The relabelling reads the
raw next observations and changes the rewards (and, for pitch-terminating rules, the episode
ends), so it must come before guidance labels, reward scaling and observation normalisation:
:func:`relabel_buffer` takes a buffer loaded raw and does the four steps in that order.
"""

from __future__ import annotations

import torch
from torchrl.data import TensorStorage
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from torchrl_udac.data.labels import GUIDANCE_LABEL_KEY
from torchrl_udac.data.multistep import STEPS_KEY
from torchrl_udac.data.prepare import LabelFn, prepare_transitions_
from torchrl_udac.data.replay import DatasetReplayBuffer
from torchrl_udac.envs import RewardRule, relabel_rewards, reward_level

__all__ = ["relabel_buffer"]


def relabel_buffer(
    buffer: DatasetReplayBuffer,
    env_name: str,
    preset: str | RewardRule,
    *,
    seed: int,
    level: str | None = None,
    label_fn: LabelFn | None = None,
    reward_scale: float = 1.0,
    normalize_observations: bool = False,
    n_steps: int = 1,
    gamma: float = 0.99,
) -> DatasetReplayBuffer:
    """Relabels a raw dataset buffer's rewards once, then labels, scales and normalises it.

    Args:
        buffer: a :class:`~torchrl_udac.data.DatasetReplayBuffer` loaded raw (e.g.
            ``load_minari_buffer(dataset_id)`` with no ``label_fn``, ``reward_scale=1`` and no
            normalisation). The returned buffer shares its storage (nothing is copied), so
            ``buffer`` must not be used afterwards.
        env_name: environment or dataset name whose rule applies (``"HalfCheetah-v5"``, ...).
        preset: ``"paper"``, ``"oraac"`` or a :class:`~torchrl_udac.envs.RewardRule`.

    Keyword Args:
        seed: seed of the penalty draws (one uniform per transition, in storage order).
        level: dataset level of the preset (``"medium"``, ``"mixed"``, ``"expert"``); ``None``
            reads it from the buffer's dataset id, or from ``env_name`` where it has none
            (:func:`~torchrl_udac.envs.reward_level`).
        label_fn, reward_scale, normalize_observations, n_steps, gamma: as in
            :func:`~torchrl_udac.data.load_minari_buffer`, applied after the relabelling.

    Returns:
        A new buffer over the relabelled transitions (``("next", "reward_original")``,
        ``("next", "risky")`` and ``("next", "penalty")`` beside the new reward), whose
        ``metadata`` records the preset, level and seed.

    Raises:
        ValueError: when ``buffer`` already holds labels, scaled rewards or normalised
            observations, or was relabelled before.

    Examples:
        >>> import tempfile, numpy as np
        >>> from torchrl_udac.data import Episode, box_space, load_minari_buffer
        >>> from torchrl_udac.data import write_minari_dataset
        >>> obs = np.zeros((4, 17), np.float32); obs[1:, 8] = 5.0  # fast: risky under "paper"
        >>> ep = Episode(obs, np.zeros((3, 6), np.float32), np.ones(3, np.float32),
        ...              np.zeros(3, bool), np.array([0, 0, 1], bool))
        >>> root = tempfile.mkdtemp()
        >>> _ = write_minari_dataset("demo/cheetah-v0", [ep], root=root,
        ...     observation_space=box_space(-np.inf, np.inf, (17,)),
        ...     action_space=box_space(-1, 1, (6,)))
        >>> rb = relabel_buffer(load_minari_buffer("demo/cheetah-v0", root=root),
        ...                     "HalfCheetah-v5", "paper", seed=0)
        >>> rb.data["next", "risky"].squeeze(-1).tolist(), rb.metadata["relabel_seed"]
        ([True, True, True], 0)
    """
    td = _raw_transitions(buffer)
    device = torch.device(buffer.storage.device)
    if device.type != "cpu":
        # The labels, statistics and multi-step sums are computed on the CPU, as
        # load_minari_buffer computes them, and the result moves to the buffer's device.
        td = td.cpu()
    level = reward_level(buffer.dataset_id or env_name, level)
    relabelled = relabel_rewards(td, env_name, preset, seed=seed, level=level)
    stats = prepare_transitions_(
        relabelled,
        label_fn=label_fn,
        reward_scale=reward_scale,
        normalize_observations=normalize_observations,
        n_steps=n_steps,
        gamma=gamma,
    )
    storage = (
        TensorStorage(relabelled)
        if device.type == "cpu"
        else TensorStorage(relabelled.to(device), device=device)
    )
    return DatasetReplayBuffer(
        dataset_id=buffer.dataset_id,
        observation_space=buffer.observation_space,
        action_space=buffer.action_space,
        metadata={
            **buffer.metadata,
            "reward_preset": preset if isinstance(preset, str) else preset.preset,
            "reward_level": level,
            "relabel_seed": int(seed),
        },
        observation_stats=stats,
        reward_scale=reward_scale,
        storage=storage,
        sampler=buffer.sampler,
        writer=ImmutableDatasetWriter(),
        batch_size=buffer._batch_size,
    )


def _raw_transitions(buffer: DatasetReplayBuffer):
    """The transitions of ``buffer``, refused unless it was loaded raw (no labels, scaling,
    normalisation or multi-step sums), as :func:`relabel_buffer` needs them."""
    if not isinstance(buffer, DatasetReplayBuffer):
        raise TypeError(f"buffer must be a DatasetReplayBuffer, got {type(buffer).__name__}.")
    td = buffer.data
    if (
        buffer.observation_stats is not None
        or buffer.reward_scale != 1.0
        or GUIDANCE_LABEL_KEY in td.keys()
        or STEPS_KEY in td.keys()
    ):
        raise ValueError(
            "relabel_buffer needs the raw dataset: load it without label_fn, with "
            "reward_scale=1, without normalize_observations and n_steps, and pass those options to "
            "relabel_buffer instead (the relabelling reads raw observations and rewards)."
        )
    return td
