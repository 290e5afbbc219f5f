"""Training checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is a plain dictionary of tensors and Python scalars, strings, lists and dicts,
so that it loads without unpickling arbitrary objects:

* ``"format"``/``"version"``: identify the file;
* ``"step"``: gradient steps done;
* ``"loss"``: the loss module's ``state_dict`` (all networks *and* their target copies);
* ``"optimizers"``: one ``state_dict`` per optimiser;
* ``"sampler"``: the replay buffer sampler's ``state_dict`` (and the buffer's generator state);
* ``"rng"``: torch, NumPy and Python random states, as tensors and plain numbers;
* ``"config"``: the run's configuration (plain types), and ``"extra"``: anything else;
* ``"sha256"``: :func:`payload_digest` of all of the above, checked by :func:`load_checkpoint`,
  so that a flipped bit in a weight (which ``torch.load`` reads without complaint) is refused.
"""

from __future__ import annotations

import hashlib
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
    "payload_digest",
    "save_checkpoint",
    "set_rng_state",
]

CHECKPOINT_FORMAT = "torchrl_udac.checkpoint"
#: Version 2 adds the ``"sha256"`` digest; version 1 files (no digest) are still read.
CHECKPOINT_VERSION = 2
_READABLE_VERSIONS = (1, 2)
_DIGEST_KEY = "sha256"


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


def _hash_into(h: Any, obj: Any, path: str) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().to("cpu").contiguous().reshape(-1)
        h.update(f"{path}:tensor:{obj.dtype}:{tuple(obj.shape)}:".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    elif isinstance(obj, Mapping):
        h.update(f"{path}:dict:{len(obj)}:".encode())
        for key in sorted(obj, key=repr):
            _hash_into(h, obj[key], f"{path}/{key!r}")
    elif isinstance(obj, list | tuple):
        h.update(f"{path}:seq:{len(obj)}:".encode())
        for i, value in enumerate(obj):
            _hash_into(h, value, f"{path}/{i}")
    else:
        h.update(f"{path}:{type(obj).__name__}:{obj!r};".encode())


def payload_digest(payload: Mapping[str, Any]) -> str:
    """SHA-256 of a checkpoint's contents, its ``"sha256"`` entry left out: every tensor's
    dtype, shape and bytes (on the CPU, so the device it was loaded to plays no part) and every
    other value's ``repr``, each under its path, mappings by sorted key.

    Examples:
        >>> a = {"w": torch.ones(2), "step": 3}
        >>> payload_digest(a) == payload_digest({"step": 3, "w": torch.ones(2)})
        True
        >>> payload_digest(a) == payload_digest({"w": torch.tensor([1.0, 1.5]), "step": 3})
        False
    """
    h = hashlib.sha256()
    _hash_into(h, {k: v for k, v in payload.items() if k != _DIGEST_KEY}, "")
    return h.hexdigest()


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
    payload[_DIGEST_KEY] = payload_digest(payload)
    return atomic_torch_save(payload, path)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Reads a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    The contents are checked against the digest the file records (:func:`payload_digest`);
    files of version 1, written before checkpoints carried one, are read unchecked.

    Raises:
        FileNotFoundError: when ``path`` does not exist.
        CheckpointError: when the file is corrupt, truncated or not a checkpoint of this package,
            or when its contents differ from the digest it records.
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
    version = payload.get("version")
    if version not in _READABLE_VERSIONS:
        raise CheckpointError(
            f"{path} has checkpoint version {version}; this version of torchrl_udac reads "
            f"versions {', '.join(map(str, _READABLE_VERSIONS))}."
        )
    if version >= 2:
        recorded = payload.get(_DIGEST_KEY)
        actual = payload_digest(payload)
        if recorded != actual:
            raise CheckpointError(
                f"Checkpoint {path} is damaged: its contents have digest {actual}, but it "
                f"records {recorded} (a changed byte on disk or in a copy). Restore it from a "
                "copy, or delete it and restart the run."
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
