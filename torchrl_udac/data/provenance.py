"""What a dataset holds and what computed it: a digest of its arrays and the build's software.

A recipe's dataset is the replay buffer of an online SAC run, so its bits depend on every
floating-point rounding of that run. The same seed gives the same dataset on the same machine,
but on a CPU whose kernels round differently (torch dispatches to AVX2 or AVX-512 code) the
run drifts, and from there the two datasets are two different draws of the recipe.
:func:`build_environment` records what the writing process ran on, and :func:`episodes_digest`
fingerprints the data themselves, independently of how the file was serialised; both are
stored in the dataset's ``"torchrl_udac"`` metadata, and :func:`dataset_digest` reads the
record back or recomputes the digest from the stored arrays.
"""

from __future__ import annotations

import hashlib
import os
import platform
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

from torchrl_udac.data.episodes import Episode
from torchrl_udac.data.store import dataset_exists, dataset_path, datasets_root

__all__ = [
    "build_environment",
    "dataset_digest",
    "episodes_digest",
    "provenance_lines",
    "stored_episodes",
]

_NUMERIC = "biuf"
_FIELDS = ("observations", "actions", "rewards", "terminations", "truncations")


def build_environment() -> dict[str, Any]:
    """The software and CPU kernels of this process, as JSON-friendly strings and numbers.

    Keys: ``torch``, ``numpy``, ``python``, ``machine`` (``platform.machine()``),
    ``cpu_capability`` (the vector instruction set torch's CPU kernels use, e.g. ``"AVX2"``),
    ``torch_threads`` and ``omp_num_threads`` (the environment variable, ``None`` if unset).

    Examples:
        >>> env = build_environment()
        >>> env["torch"] == torch.__version__ and env["torch_threads"] >= 1
        True
    """
    return {
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }


def _update(h: Any, name: str, value: Any) -> None:
    array = np.asarray(value)
    if array.dtype.kind == "f":
        array = array.astype("<f8")  # float32 -> float64 is exact: storage dtype drops out
    else:  # booleans and integers
        array = array.astype("<i8")
    h.update(f"{name}{array.shape}".encode())
    h.update(np.ascontiguousarray(array).tobytes())


def episodes_digest(episodes: Iterable[Episode]) -> str:
    """SHA-256 of the episodes' arrays, in order: observations, actions, rewards, terminations,
    truncations and every numeric info (flags such as ``"risky"``), by name.

    Values are hashed as float64 (floats) or int64 (integers, booleans), so a float32 dataset
    and its float64 copy share a digest, and the file format (HDF5 chunking, timestamps,
    metadata) plays no part.

    Examples:
        >>> ep = Episode(np.zeros((3, 2), np.float32), np.zeros((2, 1), np.float32),
        ...              np.array([1.0, 2.0], np.float32), np.array([False, True]),
        ...              np.array([False, False]))
        >>> twin = Episode(ep.observations.astype(np.float64), ep.actions, ep.rewards,
        ...                ep.terminations, ep.truncations)
        >>> episodes_digest([ep]) == episodes_digest([twin])
        True
        >>> len(episodes_digest([ep]))
        64
    """
    h = hashlib.sha256()
    for i, ep in enumerate(episodes):
        h.update(f"episode{i}".encode())
        for name in _FIELDS:
            _update(h, name, getattr(ep, name))
        for key in sorted(ep.infos):
            if np.asarray(ep.infos[key]).dtype.kind in _NUMERIC:
                _update(h, f"infos[{key}]", ep.infos[key])
    return h.hexdigest()


def dataset_digest(
    dataset_id: str, root: str | os.PathLike | None = None, *, recompute: bool = False
) -> str:
    """:func:`episodes_digest` of a stored Minari dataset (written by this package or not).

    A dataset written by :func:`~torchrl_udac.data.write_minari_dataset` records its digest in
    its metadata (``"data_sha256"``), and that record is returned unless ``recompute``; other
    datasets are read and digested (a few milliseconds per episode). Minari's reset entry of
    each info array (``infos[k][0]``) is left out, so a recomputed digest equals the recorded
    one. Infos that are not per-step arrays of numbers are skipped.

    Raises:
        FileNotFoundError: no such dataset under the root.
    """
    from minari import MinariDataset

    if not dataset_exists(dataset_id, root):
        raise FileNotFoundError(
            f"No dataset {dataset_id!r} under {datasets_root(root)}; build it with "
            "`udac collect <recipe>` or pass the root it lives in."
        )
    dataset = MinariDataset(dataset_path(dataset_id, root) / "data")
    recorded = (dataset.storage.metadata.get("torchrl_udac") or {}).get("data_sha256")
    if recorded and not recompute:
        return recorded
    return episodes_digest(stored_episodes(dataset))


def stored_episodes(dataset: Any) -> Iterable[Episode]:
    """The episodes of a :class:`minari.MinariDataset` as :class:`Episode` arrays, with its
    per-step numeric infos (Minari's reset entry left out)."""
    for stored in dataset.iterate_episodes():
        steps = len(stored.rewards)
        infos = {
            key: np.asarray(value)[1:]
            for key, value in (stored.infos or {}).items()
            if isinstance(value, np.ndarray)
            and value.dtype.kind in _NUMERIC
            and len(value) == steps + 1
        }
        yield Episode(
            observations=stored.observations,
            actions=stored.actions,
            rewards=stored.rewards,
            terminations=stored.terminations,
            truncations=stored.truncations,
            infos=infos,
        )


def provenance_lines(dataset_id: str, root: str | None = None) -> list[str]:
    """What a stored dataset holds (the digest of its arrays) and what built it, if recorded:
    the lines ``udac collect`` prints."""
    from minari import MinariDataset

    from torchrl_udac.data.store import dataset_path

    lines = [f"[collect] data digest (SHA-256 of the arrays): {dataset_digest(dataset_id, root)}"]
    meta = MinariDataset(dataset_path(dataset_id, root) / "data").storage.metadata
    build = (meta.get("torchrl_udac") or {}).get("build")
    if build:
        lines.append(
            f"[collect] built with torch {build['torch']}, CPU kernels {build['cpu_capability']}, "
            f"{build['torch_threads']} torch threads (a CPU whose kernels round differently "
            "builds other data from the same seed)"
        )
    return lines
