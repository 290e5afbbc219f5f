"""Load a local Minari dataset into a TorchRL replay buffer of transitions.

The dataset is read into a memory-mapped TensorDict (:func:`minari_to_tensordict`, in
:mod:`torchrl_udac.data.reader`), the transforms are applied once
(:func:`prepare_transitions_`, in :mod:`torchrl_udac.data.prepare`), and the result is a
read-only :class:`DatasetReplayBuffer`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from minari import MinariDataset
from torchrl.data import TensorStorage
from torchrl.data.replay_buffers.samplers import RandomSampler, Sampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from torchrl_udac.data.normalization import check_reward_scale
from torchrl_udac.data.prepare import LabelFn, prepare_transitions_  # noqa: F401
from torchrl_udac.data.reader import ACTION_TOLERANCE, minari_to_tensordict  # noqa: F401
from torchrl_udac.data.replay import DatasetReplayBuffer, check_dataset_matches_env
from torchrl_udac.data.scratch import _scratch_copy, remove_stale_scratch  # noqa: F401
from torchrl_udac.data.store import dataset_path

__all__ = [
    "DatasetReplayBuffer",
    "check_dataset_matches_env",
    "load_minari_buffer",
    "minari_to_tensordict",
    "prepare_transitions_",
]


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
