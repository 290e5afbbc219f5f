"""Write episodes as a Minari dataset, atomically.

The dataset is built with :func:`minari.create_dataset_from_buffers` (which, unlike Minari's
``DataCollector``, does not need jax) inside a hidden staging folder of the datasets root, then
moved into place with a rename once it is complete and re-read. A write that fails midway
leaves the previous dataset with the same id untouched. A replaced dataset (``force``) is
swapped with the new one in one atomic step where the system can (Linux's ``renameat2``);
elsewhere it is renamed aside first, so a crash between the two renames leaves it in a hidden
``.replaced-*`` folder of the datasets root rather than under its id.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import uuid
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import minari
import numpy as np
from minari.data_collector.episode_buffer import EpisodeBuffer
from minari.dataset.minari_storage import MinariStorage

from torchrl_udac._atomic import atomic_write_text, exchange_paths
from torchrl_udac.data.episodes import Episode, episode_returns
from torchrl_udac.data.provenance import build_environment, episodes_digest
from torchrl_udac.data.store import dataset_exists, dataset_path, datasets_root

__all__ = [
    "box_space",
    "spaces_from_env",
    "summarize_episodes",
    "write_env_dataset",
    "write_minari_dataset",
]

_NAMESPACE_FILE = "namespace_metadata.json"


def box_space(low: Any, high: Any, shape: Sequence[int] | None = None) -> gym.spaces.Box:
    """A float32 :class:`gymnasium.spaces.Box` from bounds (infinite bounds allowed).

    Examples:
        >>> box_space(-0.1, 0.1, (2,))
        Box(-0.1, 0.1, (2,), float32)
    """
    low = np.asarray(low, dtype=np.float32)
    high = np.asarray(high, dtype=np.float32)
    if shape is None:
        shape = np.broadcast_shapes(low.shape, high.shape)
    return gym.spaces.Box(
        np.broadcast_to(low, shape), np.broadcast_to(high, shape), tuple(shape), np.float32
    )


def spaces_from_env(env: Any) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """Observation and action spaces (float32 boxes) of a TorchRL or Gymnasium env.

    Args:
        env: a TorchRL ``EnvBase`` whose ``observation_spec`` has an ``"observation"`` entry,
            or a ``gymnasium.Env`` with box spaces.

    Returns:
        ``(observation_space, action_space)``.
    """
    if isinstance(env, gym.Env):
        spaces = (env.observation_space, env.action_space)
        if not all(isinstance(s, gym.spaces.Box) for s in spaces):
            raise TypeError(f"Only Box spaces are supported, got {spaces}.")
        return tuple(box_space(s.low, s.high, s.shape) for s in spaces)  # type: ignore[return-value]
    obs_spec = env.observation_spec["observation"]
    act_spec = env.action_spec
    out = []
    for spec in (obs_spec, act_spec):
        space = getattr(spec, "space", None)
        low = getattr(space, "low", -math.inf)
        high = getattr(space, "high", math.inf)
        out.append(box_space(_to_numpy(low), _to_numpy(high), tuple(spec.shape)))
    return out[0], out[1]


def _to_numpy(x: Any) -> Any:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else x


def summarize_episodes(episodes: Sequence[Episode]) -> dict[str, Any]:
    """Sizes and returns of a list of episodes, as JSON-friendly numbers.

    Examples:
        >>> ep = Episode(np.zeros((3, 1)), np.zeros((2, 1)), np.array([1.0, 1.0]),
        ...              np.array([False, True]), np.array([False, False]))
        >>> s = summarize_episodes([ep])
        >>> s["num_transitions"], s["num_terminations"], s["behavior_mean_return"]
        (2, 1, 2.0)
    """
    returns = episode_returns(episodes)
    summary: dict[str, Any] = {
        "num_episodes": len(episodes),
        "num_transitions": int(sum(len(e) for e in episodes)),
        "num_terminations": int(sum(int(np.sum(e.terminations)) for e in episodes)),
        "num_truncations": int(sum(int(np.sum(e.truncations)) for e in episodes)),
        "behavior_mean_return": float(returns.mean()) if len(returns) else None,
        "behavior_std_return": float(returns.std()) if len(returns) else None,
        "behavior_min_return": float(returns.min()) if len(returns) else None,
        "behavior_max_return": float(returns.max()) if len(returns) else None,
    }
    return summary


def _check_finite(episodes: Sequence[Episode]) -> None:
    for i, ep in enumerate(episodes):
        arrays = {
            "observations": ep.observations,
            "actions": ep.actions,
            "rewards": ep.rewards,
            **{f"infos[{k!r}]": v for k, v in ep.infos.items()},
        }
        for name, value in arrays.items():
            value = np.asarray(value)
            if np.issubdtype(value.dtype, np.floating):
                bad = int(np.size(value) - np.count_nonzero(np.isfinite(value)))
                if bad:
                    raise ValueError(
                        f"Episode {i} has {bad} non-finite values in {name}; refusing to write "
                        "a dataset with NaN or inf entries."
                    )


def _to_buffer(ep: Episode) -> EpisodeBuffer:
    infos = {}
    for key, value in ep.infos.items():
        value = np.asarray(value)
        # Minari's convention: infos[0] is the reset info, infos[t + 1] follows step t.
        infos[key] = np.concatenate([np.zeros((1,) + value.shape[1:], value.dtype), value])
    return EpisodeBuffer(
        seed=ep.seed,
        observations=np.asarray(ep.observations),
        actions=np.asarray(ep.actions),
        rewards=np.asarray(ep.rewards),
        terminations=np.asarray(ep.terminations, dtype=bool),
        truncations=np.asarray(ep.truncations, dtype=bool),
        infos=infos or None,
    )


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Point Minari's global ``MINARI_DATASETS_PATH`` at ``root`` for the duration."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _ensure_namespaces(dataset_id: str, staging: Path, root: Path) -> None:
    parts = dataset_id.split("/")[:-1]
    for depth in range(1, len(parts) + 1):
        rel = Path(*parts[:depth])
        target = root / rel / _NAMESPACE_FILE
        if target.exists():
            continue
        source = staging / rel / _NAMESPACE_FILE
        content = source.read_text() if source.exists() else "{}"
        atomic_write_text(target, content, parents=True)


def _env_spec(env_id: str | None) -> gym.envs.registration.EnvSpec | None:
    if env_id is None:
        return None
    if env_id.startswith("torchrl_udac/"):
        import torchrl_udac.envs  # noqa: F401  (registers the package's environments)
    return gym.spec(env_id)


def _project_metadata(
    episodes: Sequence[Episode], metadata: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The ``"torchrl_udac"`` metadata of a dataset of ``episodes`` (see
    :func:`write_minari_dataset`), after checking that the episodes are finite and the
    metadata JSON-serialisable."""
    _check_finite(episodes)
    extra = dict(summarize_episodes(episodes))
    extra["data_sha256"] = episodes_digest(episodes)
    extra["build"] = build_environment()
    extra.update(dict(metadata or {}))
    try:
        json.dumps(extra)
    except TypeError as err:
        raise ValueError(f"metadata must be JSON-serialisable: {err}") from err
    return extra


def _check_written(built: Path, dataset_id: str, num_transitions: int, num_episodes: int) -> None:
    """Refuses a dataset that was not written completely (before it replaces anything)."""
    check = MinariStorage.read(built / "data")
    if check.total_steps != num_transitions or check.total_episodes != num_episodes:
        raise RuntimeError(
            f"Dataset {dataset_id!r} was not written completely ({check.total_steps} of "
            f"{num_transitions} steps); the previous copy, if any, is kept."
        )


def _move_into_place(built: Path, final: Path, root_path: Path) -> Path | None:
    """Puts the complete dataset ``built`` at ``final``, replacing an old one there: by an atomic
    exchange where the system has one (the old dataset then lies at ``built``), else by moving
    the old one aside first and back if the move fails. Returns where the old one was set
    aside, for removal (``None``: nowhere)."""
    if final.exists() and exchange_paths(built, final):
        return None
    backup = None
    if final.exists():  # no atomic exchange here: the old one moves aside first
        backup = root_path / f".replaced-{uuid.uuid4().hex}"
        os.rename(final, backup)
    try:
        os.rename(built, final)
    except BaseException:
        if backup is not None:
            os.rename(backup, final)
        raise
    return backup


def write_minari_dataset(
    dataset_id: str,
    episodes: Sequence[Episode],
    *,
    observation_space: gym.spaces.Space,
    action_space: gym.spaces.Space,
    env_id: str | None = None,
    root: str | os.PathLike | None = None,
    metadata: Mapping[str, Any] | None = None,
    algorithm_name: str | None = None,
    description: str | None = None,
    force: bool = False,
) -> Path:
    """Write ``episodes`` as the Minari dataset ``dataset_id``, atomically.

    Args:
        dataset_id: Minari id, ``(namespace/)name-v<version>``.
        episodes: the episodes, in order; terminations and truncations are stored apart and
            ``Episode.infos`` flags (e.g. "risky", "penalty") as Minari infos (with a zero
            reset entry first, Minari's ``T + 1`` convention).

    Keyword Args:
        observation_space: observation space stored in the metadata.
        action_space: action space stored in the metadata.
        env_id: registered Gymnasium id of the environment, stored as the env spec so that
            ``MinariDataset.recover_environment()`` works; ``None`` stores none.
        root: datasets root (default ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        metadata: extra JSON-serialisable entries (recipe, seed, ...), stored under the
            ``"torchrl_udac"`` metadata key together with :func:`summarize_episodes`, the
            digest of the episodes' arrays (``"data_sha256"``, see
            :func:`~torchrl_udac.data.provenance.episodes_digest`) and the software and CPU
            kernels of the writing process (``"build"``, see
            :func:`~torchrl_udac.data.provenance.build_environment`).
        algorithm_name: Minari's ``algorithm_name`` field.
        description: Minari's ``description`` field.
        force: replace an existing dataset with the same id (only once the new one is
            complete). Without it an existing dataset raises ``FileExistsError``.

    Returns:
        The dataset folder ``<root>/<dataset_id>``.

    Raises:
        FileExistsError: the dataset exists and ``force`` is false.
        ValueError: no episodes, or NaN/inf values in them.
    """
    final = dataset_path(dataset_id, root)
    root_path = datasets_root(root)
    if dataset_exists(dataset_id, root) and not force:
        raise FileExistsError(
            f"Dataset {dataset_id!r} already exists at {final}; pass force=True to replace it."
        )
    if len(episodes) == 0:
        raise ValueError(f"No episodes to write for dataset {dataset_id!r}.")
    extra = _project_metadata(episodes, metadata)

    root_path.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=root_path))
    backup = None
    try:
        env_spec = _env_spec(env_id)
        with _minari_root(staging), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                [_to_buffer(ep) for ep in episodes],
                env=env_spec,
                eval_env=env_spec,
                observation_space=observation_space,
                action_space=action_space,
                algorithm_name=algorithm_name,
                author="torchrl_udac",
                description=description,
            )
            dataset.storage.update_metadata({"torchrl_udac": extra})
        built = staging / dataset_id
        _check_written(built, dataset_id, extra["num_transitions"], len(episodes))
        final.parent.mkdir(parents=True, exist_ok=True)
        _ensure_namespaces(dataset_id, staging, root_path)
        backup = _move_into_place(built, final, root_path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
    return final


def write_env_dataset(
    dataset_id: str,
    episodes: Sequence[Episode],
    env: Any,
    *,
    env_id: str,
    root: str | os.PathLike | None = None,
    metadata: Mapping[str, Any] | None = None,
    algorithm_name: str | None = None,
    description: str | None = None,
) -> Path:
    """:func:`write_minari_dataset` of episodes collected on ``env``, with ``env``'s spaces
    (:func:`spaces_from_env`), replacing a stored dataset of the same id (``force=True``).

    Args:
        dataset_id: Minari id, ``(namespace/)name-v<version>``.
        episodes: the episodes, in order.
        env: the TorchRL or Gymnasium env the episodes come from (only its spaces are read).

    Keyword Args:
        env_id: registered Gymnasium id of ``env``, stored as the env spec.
        root, metadata, algorithm_name, description: as for :func:`write_minari_dataset`.

    Returns:
        The dataset folder ``<root>/<dataset_id>``.
    """
    obs_space, act_space = spaces_from_env(env)
    return write_minari_dataset(
        dataset_id,
        episodes,
        observation_space=obs_space,
        action_space=act_space,
        env_id=env_id,
        root=root,
        metadata=metadata,
        algorithm_name=algorithm_name,
        description=description,
        force=True,
    )
