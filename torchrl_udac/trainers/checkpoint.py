"""Training checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is a plain dictionary of tensors and Python scalars, strings, lists and dicts,
so that it loads without unpickling arbitrary objects:

* ``"format"``/``"version"``: identify the file;
* ``"step"``: gradient steps done;
* ``"loss"``: the loss module's ``state_dict`` (all networks *and* their target copies);
* ``"optimizers"``: one ``state_dict`` per optimiser;
* ``"sampler"``: the replay buffer sampler's ``state_dict`` (and the buffer's generator state);
* ``"rng"``: torch, NumPy and Python random states, as tensors and plain numbers;
* ``"config"``: the run's configuration (plain types), and ``"extra"``: anything else.
"""

from __future__ import annotations

import os
import pickle
import random
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torchrl_udac._atomic import atomic_torch_save

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "atomic_torch_save",
    "check_state_dict_matches",
    "get_rng_state",
    "load_checkpoint",
    "save_checkpoint",
    "set_rng_state",
]

CHECKPOINT_FORMAT = "torchrl_udac.checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint cannot be read or does not fit the model it is loaded into."""


def get_rng_state() -> dict[str, Any]:
    """The torch (CPU and CUDA), NumPy and Python random states, as tensors and plain numbers.

    Examples:
        >>> state = get_rng_state()
        >>> a = (torch.rand(1), np.random.rand(), random.random())
        >>> set_rng_state(state)
        >>> (torch.rand(1), np.random.rand(), random.random()) == a
        True
    """
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {
            "version": int(version),
            "internal": torch.tensor(internal, dtype=torch.int64),
            "gauss_next": gauss_next,
        },
    }
    if torch.cuda.is_available():
        state["cuda"] = list(torch.cuda.get_rng_state_all())
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restores the random states saved by :func:`get_rng_state`."""
    torch.set_rng_state(state["torch"])
    npy = state["numpy"]
    np.random.set_state(
        (
            npy["kind"],
            npy["keys"].numpy().astype(np.uint32),
            npy["pos"],
            npy["has_gauss"],
            npy["cached_gaussian"],
        )
    )
    py = state["python"]
    random.setstate((py["version"], tuple(int(v) for v in py["internal"]), py["gauss_next"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    path: str | os.PathLike,
    *,
    step: int,
    loss: nn.Module,
    optimizers: Mapping[str, Any],
    sampler_state: Mapping[str, Any] | None = None,
    config: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Writes a checkpoint (see the module docstring) atomically to ``path``.

    Args:
        path: the file to write.

    Keyword Args:
        step: gradient steps done.
        loss: the loss module; its ``state_dict`` holds the networks and the target networks.
        optimizers: ``{name: state_dict}`` of the optimisers.
        sampler_state: the replay buffer's sampling state.
        config: the run's configuration, plain types only.
        extra: anything else (tensors and plain types only).

    Returns:
        The written path.
    """
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "step": int(step),
        "loss": loss.state_dict(),
        "optimizers": dict(optimizers),
        "sampler": dict(sampler_state or {}),
        "rng": get_rng_state(),
        "config": dict(config or {}),
        "extra": dict(extra or {}),
    }
    return atomic_torch_save(payload, path)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Reads a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    Raises:
        FileNotFoundError: when ``path`` does not exist.
        CheckpointError: when the file is corrupt, truncated or not a checkpoint of this package.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {path}.")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as err:
        raise CheckpointError(
            f"Cannot read checkpoint {path}: the file is corrupt or truncated, or it is not a "
            f"torch checkpoint ({type(err).__name__}: {err}). Delete it and resume from an "
            "earlier checkpoint, or restart the run."
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is a torch file but not a torchrl_udac checkpoint (no "
            f"format={CHECKPOINT_FORMAT!r} entry)."
        )
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint version {payload.get('version')}; this version of "
            f"torchrl_udac reads version {CHECKPOINT_VERSION}."
        )
    return payload


def check_state_dict_matches(
    module: nn.Module, state_dict: Mapping[str, torch.Tensor], what: str = "checkpoint"
) -> None:
    """Raises :class:`CheckpointError` unless ``state_dict`` has exactly ``module``'s entries and
    shapes, listing what differs.

    Examples:
        >>> check_state_dict_matches(nn.Linear(2, 3), nn.Linear(2, 4).state_dict())
        Traceback (most recent call last):
        ...
        torchrl_udac.trainers.checkpoint.CheckpointError: The checkpoint does not match the model: shape of weight is (4, 2) in the checkpoint but (3, 2) in the model; shape of bias is (4,) in the checkpoint but (3,) in the model. Build the model with the configuration the checkpoint was made with.
    """
    own = module.state_dict()
    problems = []
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    if missing:
        problems.append(f"missing entries {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    if unexpected:
        problems.append(
            f"unexpected entries {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}"
        )
    for key in own:
        if key in state_dict and tuple(own[key].shape) != tuple(state_dict[key].shape):
            problems.append(
                f"shape of {key} is {tuple(state_dict[key].shape)} in the {what} but "
                f"{tuple(own[key].shape)} in the model"
            )
    if problems:
        raise CheckpointError(
            f"The {what} does not match the model: {'; '.join(problems)}. Build the model with "
            f"the configuration the {what} was made with."
        )
