"""The datasets that ship with the package: one canonical build of a recipe, compressed.

A recipe's bits follow the CPU's floating-point kernels (:mod:`~torchrl_udac.data.provenance`),
so two machines build two draws of the same recipe. The package therefore carries one build of
the Risky PointMass recipe, ``canonical/<recipe>-seed<seed>.npz`` (its arrays, compressed) with
``canonical/<recipe>-seed<seed>.json`` beside it (the digest of its arrays, the SHA-256 of the
file and the provenance the build recorded: recipe, seed, transitions, episodes, behaviour
return, torch version, CPU kernels and threads), and every default run trains on it.

:func:`install_shipped_dataset` checks the file against both digests, then writes the episodes as
an ordinary Minari dataset under the datasets root (``<namespace>/shipped-<name>``, beside the
recipe's own id, which a local build keeps), so that the shipped data go through the same loader
(:func:`~torchrl_udac.data.load_minari_buffer`) as a local build. That copy is checked against
the shipped digest every time it is used, and rewritten from the package's file when it
differs. :func:`resolve_dataset` is the one entry point of ``udac train``: the shipped build
where one ships for the recipe, seed and budget, else the recipe builds it locally.
:func:`export_shipped_dataset` writes the shipped files from a local build (how the package's
file was made; see ``docs/datasets.md``).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_udac._atomic import atomic_write_text, temporary_beside
from torchrl_udac.data.episodes import Episode
from torchrl_udac.data.provenance import dataset_digest, episodes_digest, stored_episodes
from torchrl_udac.data.recipes import build_dataset, recipe_dataset_id, recipe_env_id
from torchrl_udac.data.store import dataset_exists, dataset_path

__all__ = [
    "DATASET_SOURCES",
    "SHIPPED",
    "SHIPPED_FOLDER",
    "ShippedDataError",
    "check_dataset_source",
    "export_shipped_dataset",
    "install_shipped_dataset",
    "load_shipped_episodes",
    "resolve_dataset",
    "shipped_comparison",
    "shipped_dataset_id",
    "shipped_for",
    "shipped_provenance",
]

#: Recipe -> seed of the build that ships with the package (at the recipe's default budget).
SHIPPED: dict[str, int] = {"riskypointmass": 0}
#: Where ``udac train`` takes a recipe's data from (``--dataset-source``).
DATASET_SOURCES = ("shipped", "recipe")
#: The package folder that holds the shipped files.
SHIPPED_FOLDER = Path(__file__).with_name("canonical")
_FIELDS = ("observations", "actions", "rewards", "terminations", "truncations")


class ShippedDataError(ValueError):
    """The package's shipped dataset file is missing, unreadable or not the build it names."""


def _stem(recipe: str) -> str:
    if recipe not in SHIPPED:
        raise KeyError(
            f"No dataset of recipe {recipe!r} ships with the package (shipped: "
            f"{', '.join(sorted(SHIPPED))}); build it with `udac collect {recipe}`."
        )
    return f"{recipe}-seed{SHIPPED[recipe]}"


def _shipped_file(recipe: str, suffix: str) -> Path:
    return SHIPPED_FOLDER / f"{_stem(recipe)}{suffix}"


def shipped_for(recipe: str, *, seed: int = 0, budget: int | None = None) -> bool:
    """Whether the package ships the build of ``recipe`` at this seed and budget.

    Examples:
        >>> shipped_for("riskypointmass"), shipped_for("riskypointmass", seed=1)
        (True, False)
        >>> shipped_for("riskypointmass", budget=50), shipped_for("riskyant")
        (False, False)
    """
    if recipe not in SHIPPED or int(seed) != SHIPPED[recipe]:
        return False
    return recipe_dataset_id(recipe, seed=seed, budget=budget) == recipe_dataset_id(
        recipe, seed=seed
    )


def shipped_dataset_id(recipe: str) -> str:
    """The Minari id the shipped build is installed under: the recipe's id with ``shipped-``
    before its name, so that a local build (under the recipe's own id) stays apart.

    Examples:
        >>> shipped_dataset_id("riskypointmass")
        'torchrl_udac/riskypointmass/shipped-sac-replay-seed0-v0'
    """
    namespace, name = recipe_dataset_id(recipe, seed=SHIPPED[recipe]).rsplit("/", 1)
    _stem(recipe)
    return f"{namespace}/shipped-{name}"


def shipped_provenance(recipe: str) -> dict[str, Any]:
    """The record beside the shipped file: ``data_sha256`` (digest of the arrays),
    ``file_sha256``, and the build's own metadata (``recipe``, ``seed``, ``num_transitions``,
    ``num_episodes``, ``behavior_mean_return``, ``build`` with torch version, CPU kernels and
    threads, ...).

    Examples:
        >>> record = shipped_provenance("riskypointmass")
        >>> record["recipe"], record["seed"], record["num_transitions"]
        ('riskypointmass', 0, 10900)
    """
    path = _shipped_file(recipe, ".json")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ShippedDataError(
            f"The provenance record of the shipped {recipe} dataset ({path}) cannot be read "
            f"({err}); reinstall torchrl_udac, or build the data locally with `udac collect "
            f"{recipe}` (`udac train --dataset-source recipe`)."
        ) from err


def _corrupt(recipe: str, path: Path, what: str) -> ShippedDataError:
    return ShippedDataError(
        f"The shipped {recipe} dataset {path} is corrupt: {what}. Reinstall torchrl_udac, or "
        f"build the data locally with `udac collect {recipe}` (`udac train --dataset-source "
        "recipe`)."
    )


def load_shipped_episodes(recipe: str) -> list[Episode]:
    """The shipped build's episodes, after checking the file's SHA-256 and the digest of the
    arrays against the record beside it.

    Raises:
        ShippedDataError: the file is missing or unreadable, or a digest differs.

    Examples:
        >>> episodes = load_shipped_episodes("riskypointmass")
        >>> sum(len(ep) for ep in episodes)
        10900
    """
    record = shipped_provenance(recipe)
    path = _shipped_file(recipe, ".npz")
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise _corrupt(recipe, path, f"it cannot be read ({err})") from err
    file_sha = hashlib.sha256(raw).hexdigest()
    if file_sha != record["file_sha256"]:
        raise _corrupt(recipe, path, f"its SHA-256 is {file_sha}, not {record['file_sha256']}")
    try:
        episodes = _episodes_from_npz(path)
    except (OSError, KeyError, ValueError) as err:
        raise _corrupt(recipe, path, f"its arrays cannot be read ({err})") from err
    digest = episodes_digest(episodes)
    if digest != record["data_sha256"]:
        raise _corrupt(recipe, path, f"its arrays digest to {digest}, not {record['data_sha256']}")
    return episodes


def _episodes_from_npz(path: Path) -> list[Episode]:
    with np.load(path, allow_pickle=False) as npz:
        arrays = {key: npz[key] for key in npz.files}
    lengths = arrays.pop("lengths").astype(np.int64)
    steps = np.concatenate([[0], np.cumsum(lengths)])
    observations = arrays.pop("observations")
    info_keys = sorted(k for k in arrays if k.startswith("infos."))
    episodes = []
    for i in range(len(lengths)):
        a, b = int(steps[i]), int(steps[i + 1])
        episodes.append(
            Episode(
                observations=observations[a + i : b + i + 1],
                actions=arrays["actions"][a:b],
                rewards=arrays["rewards"][a:b],
                terminations=arrays["terminations"][a:b],
                truncations=arrays["truncations"][a:b],
                infos={key[len("infos.") :]: arrays[key][a:b] for key in info_keys},
            )
        )
    if int(steps[-1]) != len(arrays["rewards"]) or len(observations) != steps[-1] + len(lengths):
        raise ValueError("the episode lengths do not add up to the stored steps")
    return episodes


def _npz_bytes(episodes: Sequence[Episode]) -> bytes:
    import io

    arrays: dict[str, np.ndarray] = {
        "lengths": np.array([len(ep) for ep in episodes], dtype=np.int64),
        **{name: np.concatenate([getattr(ep, name) for ep in episodes]) for name in _FIELDS},
    }
    for key in sorted(episodes[0].infos):
        arrays[f"infos.{key}"] = np.concatenate([ep.infos[key] for ep in episodes])
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def export_shipped_dataset(
    dataset_id: str,
    *,
    recipe: str,
    root: str | os.PathLike | None = None,
    folder: str | os.PathLike | None = None,
) -> Path:
    """Write a locally built recipe dataset as the shipped files ``<recipe>-seed<seed>.npz``
    and ``.json`` into ``folder`` (default: the package's own ``canonical`` folder).

    The record keeps the dataset's ``"torchrl_udac"`` metadata (what built it), the Minari id it
    was built under, and both digests. Returns the ``.npz`` path.

    Raises:
        ValueError: the dataset is not a build of ``recipe`` at the shipped seed and the
            recipe's default budget, or its arrays do not match the digest its metadata
            recorded.
    """
    from minari import MinariDataset

    stem = _stem(recipe)
    data = MinariDataset(dataset_path(dataset_id, root) / "data")
    meta = dict(data.storage.metadata.get("torchrl_udac") or {})
    seed, budget = meta.get("seed"), meta.get("budget")
    if (
        meta.get("recipe") != recipe
        or seed is None
        or not shipped_for(recipe, seed=seed, budget=budget)
    ):
        raise ValueError(
            f"{dataset_id!r} is a build of recipe {meta.get('recipe')!r} with seed {seed!r} and "
            f"budget {budget!r}; the shipped {recipe} build has seed {SHIPPED.get(recipe)} and "
            "the recipe's default budget."
        )
    episodes = list(stored_episodes(data))
    digest = episodes_digest(episodes)
    if meta.get("data_sha256") not in (None, digest):
        raise ValueError(
            f"{dataset_id!r}'s arrays digest to {digest}, not to the {meta['data_sha256']} its "
            "metadata recorded; rebuild it."
        )
    raw = _npz_bytes(episodes)
    record = {
        **meta,
        "data_sha256": digest,
        "file_sha256": hashlib.sha256(raw).hexdigest(),
        "built_as": dataset_id,
        "env_id": recipe_env_id(recipe),
        "algorithm_name": data.storage.metadata.get("algorithm_name"),
        "description": data.storage.metadata.get("description"),
    }
    folder = Path(folder) if folder is not None else SHIPPED_FOLDER
    target = folder / f"{stem}.npz"
    with temporary_beside(target, parents=True) as temporary:
        Path(temporary).write_bytes(raw)
    atomic_write_text(target.with_suffix(".json"), json.dumps(record, indent=1) + "\n")
    return target


def _copy_matches(dataset_id: str, root: Any, digest: str) -> bool:
    if not dataset_exists(dataset_id, root):
        return False
    try:
        return dataset_digest(dataset_id, root, recompute=True) == digest
    except Exception:  # an unreadable copy is rewritten from the package's file
        return False


def install_shipped_dataset(recipe: str, root: str | os.PathLike | None = None) -> str:
    """The Minari id of the shipped build of ``recipe`` under ``root``, written there from the
    package's file unless a copy whose arrays match the shipped digest is already stored.

    Keyword Args:
        root: datasets root (default ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).

    Raises:
        ShippedDataError: the package's file is missing or corrupt.
    """
    from torchrl_udac.data.writer import write_env_dataset
    from torchrl_udac.envs import make_env

    dataset_id = shipped_dataset_id(recipe)
    record = shipped_provenance(recipe)
    digest = record["data_sha256"]
    if _copy_matches(dataset_id, root, digest):
        return dataset_id
    episodes = load_shipped_episodes(recipe)

    env_id = record["env_id"]
    keep = ("data_sha256", "file_sha256", "algorithm_name", "description", "env_id")
    write_env_dataset(
        dataset_id,
        episodes,
        make_env(env_id),
        env_id=env_id,
        root=root,
        metadata={
            **{k: v for k, v in record.items() if k not in keep},
            "shipped": {"file": f"{_stem(recipe)}.npz", "file_sha256": record["file_sha256"]},
        },
        algorithm_name=record.get("algorithm_name"),
        description=record.get("description"),
    )
    written = dataset_digest(dataset_id, root, recompute=True)
    if written != digest:
        raise ShippedDataError(
            f"The shipped {recipe} dataset written under {dataset_path(dataset_id, root)} reads "
            f"back with digest {written}, not {digest}."
        )
    print(f"[data] installed the shipped {recipe} build as {dataset_id} (digest {digest[:16]}...)")
    return dataset_id


def resolve_dataset(
    recipe: str,
    *,
    seed: int = 0,
    budget: int | None = None,
    root: str | os.PathLike | None = None,
    source: str = "shipped",
) -> str:
    """The Minari id ``udac train`` trains on for a recipe: with ``source="shipped"`` the
    package's build (:func:`install_shipped_dataset`, no collection) where one ships for this
    recipe, seed and budget, else the recipe's local build; with ``source="recipe"`` always the
    local build (:func:`~torchrl_udac.data.build_dataset`, which reuses a stored one).

    Raises:
        ValueError: ``source`` is not one of :data:`DATASET_SOURCES`.
    """
    check_dataset_source(source)
    if source == "shipped" and shipped_for(recipe, seed=seed, budget=budget):
        dataset_id = install_shipped_dataset(recipe, root)
        digest = shipped_provenance(recipe)["data_sha256"]
        print(
            f"[data] {recipe}: the build that ships with the package, {dataset_id} (digest "
            f"{digest[:16]}...); `--dataset-source recipe` builds the recipe locally instead"
        )
        return dataset_id
    return build_dataset(recipe, seed=seed, budget=budget, root=root)


def check_dataset_source(source: str) -> None:
    """Refuses a ``--dataset-source`` other than :data:`DATASET_SOURCES`.

    Examples:
        >>> check_dataset_source("local")
        Traceback (most recent call last):
        ...
        ValueError: --dataset-source must be one of shipped, recipe; got 'local'.
    """
    if source not in DATASET_SOURCES:
        raise ValueError(
            f"--dataset-source must be one of {', '.join(DATASET_SOURCES)}; got {source!r}."
        )


def shipped_comparison(recipe: str, *, seed: int, budget: int | None, digest: str) -> str | None:
    """What ``udac collect`` says about a rebuild: whether its digest matches the shipped
    build's (``None`` when no build of this recipe, seed and budget ships).

    Examples:
        >>> shipped_comparison("riskypointmass", seed=1, budget=None, digest="00") is None
        True
        >>> shipped_comparison("riskypointmass", seed=0, budget=None, digest="00")[:38]
        '[collect] this build DIFFERS from the '
    """
    if not shipped_for(recipe, seed=seed, budget=budget):
        return None
    record = shipped_provenance(recipe)
    shipped = record["data_sha256"]
    build = record.get("build") or {}
    if digest == shipped:
        return f"[collect] this build matches the shipped {recipe} build (digest {shipped[:16]}...)"
    return (
        f"[collect] this build DIFFERS from the shipped {recipe} build (digest {shipped[:16]}..., "
        f"built with torch {build.get('torch')}, CPU kernels {build.get('cpu_capability')}): "
        "this machine's kernels round differently; `udac train` uses the shipped build unless "
        "given --dataset-source recipe."
    )
