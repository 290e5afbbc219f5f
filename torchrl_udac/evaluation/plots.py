"""Figures of an evaluation: learning curves, return histograms and navigation trajectories.

Matplotlib is an optional dependency (``pip install torchrl_udac[examples]``): it is imported
inside the functions, so the package imports without it. Figures are drawn on the Agg canvas
directly (pyplot's global backend is left alone) and written as PNG atomically.
"""

from __future__ import annotations

import csv
import math
import os
import textwrap
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_udac._atomic import atomic_save_figure
from torchrl_udac.evaluation.metrics import ArrayLike, cvar, num_tail_episodes
from torchrl_udac.evaluation.rollout import EvaluationResult

__all__ = [
    "NO_MATPLOTLIB_NOTICE",
    "plot_learning_curves",
    "plot_return_histogram",
    "plot_trajectories",
    "plotting_available",
    "xy_trajectories",
]

Records = str | os.PathLike | Sequence[Mapping[str, Any]]
Bounds = tuple[float, float] | tuple[tuple[float, float], tuple[float, float]]


#: What a run without matplotlib prints instead of drawing its figures.
NO_MATPLOTLIB_NOTICE = (
    "[udac] matplotlib is not installed: figures skipped (results.json and results.md are "
    "written; `pip install matplotlib` or torchrl_udac[examples] draws them)."
)


def plotting_available(*, notice: bool = True) -> bool:
    """Whether matplotlib can be imported; when it cannot, prints :data:`NO_MATPLOTLIB_NOTICE`
    (unless ``notice`` is false), so that a run without the plotting extra skips its figures
    instead of failing after training.

    Examples:
        >>> isinstance(plotting_available(notice=False), bool)
        True
    """
    try:
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401
    except ImportError:
        if notice:
            print(NO_MATPLOTLIB_NOTICE)
        return False
    return True


def _new_figure(width: float, height: float) -> Any:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:  # pragma: no cover - depends on the installation
        raise ImportError(
            "plotting needs matplotlib: pip install matplotlib (or torchrl_udac[examples])."
        ) from err
    figure = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _fit_title(text: str, figure: Any) -> str:
    """``text`` wrapped into lines that fit the figure's width (about 10 characters per inch of
    the default title font), so that a long run name is not cut at the figure's edges."""
    return "\n".join(textwrap.wrap(text, max(20, int(figure.get_figwidth() * 10)))) or text


def _to_numpy(value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().to(torch.float64).numpy()
    return np.asarray(value, dtype=np.float64)


def _split_rollout(rollout: TensorDictBase, observation_key: str) -> list[np.ndarray]:
    """Splits a ``[T]`` or ``[B, T]`` rollout into episodes of observations ``[t + 1, obs_dim]``."""
    if rollout.ndim == 1:
        rollout = rollout.unsqueeze(0)
    if rollout.ndim != 2:
        raise ValueError(f"a rollout must have batch size [T] or [B, T], got {rollout.batch_size}.")
    obs = _to_numpy(rollout.get(observation_key))
    next_obs = _to_numpy(rollout.get(("next", observation_key)))
    done = _to_numpy(rollout.get(("next", "done"))).reshape(rollout.shape).astype(bool)
    episodes = []
    for b in range(rollout.shape[0]):
        start = 0
        ends = [int(t) for t in np.flatnonzero(done[b])]
        if not ends or ends[-1] != rollout.shape[1] - 1:
            ends.append(rollout.shape[1] - 1)
        for end in ends:
            episodes.append(np.concatenate([obs[b, start : end + 1], next_obs[b, end : end + 1]]))
            start = end + 1
    return episodes


def xy_trajectories(
    source: EvaluationResult | TensorDictBase | Sequence[ArrayLike],
    dims: tuple[int, int] = (0, 1),
    *,
    observation_key: str = "observation",
) -> list[np.ndarray]:
    """Planar ``(x, y)`` paths of episodes, one ``[T, 2]`` array each.

    For Risky PointMass the position is observation dims ``(0, 1)``; for Risky Ant the
    observation starts with ``qpos``, whose first two entries are the torso's ``x, y``, so
    ``(0, 1)`` again.

    Args:
        source: an :class:`EvaluationResult` evaluated with ``record_observations=True``; a
            TorchRL rollout of batch size ``[T]`` or ``[B, T]`` (split into episodes on
            ``("next", "done")``; the last, unfinished part counts as an episode); or a
            sequence of observation arrays ``[T, obs_dim]``, one per episode.
        dims: the two observation indices holding ``x`` and ``y``.

    Keyword Args:
        observation_key: the observation entry of a rollout.

    Returns:
        A list of float64 arrays of shape ``[T, 2]``.

    Examples:
        >>> paths = xy_trajectories([np.array([[0.1, 0.2, 5.0], [0.3, 0.4, 5.0]])])
        >>> paths[0].tolist()
        [[0.1, 0.2], [0.3, 0.4]]
    """
    if isinstance(source, EvaluationResult):
        if source.observations is None:
            raise ValueError(
                "this EvaluationResult holds no observations: evaluate with record_observations=True."
            )
        episodes: Sequence[Any] = source.observations
    elif isinstance(source, TensorDictBase):
        episodes = _split_rollout(source, observation_key)
    else:
        episodes = source
    paths = []
    for i, episode in enumerate(episodes):
        array = _to_numpy(episode)
        if array.ndim != 2 or array.shape[1] <= max(dims):
            raise ValueError(
                f"episode {i} has shape {tuple(array.shape)}; expected [T, obs_dim] with "
                f"obs_dim > {max(dims)} to read dims {dims}."
            )
        paths.append(array[:, list(dims)])
    if not paths:
        raise ValueError("no trajectories were given.")
    return paths


def _read_records(source: Records) -> list[dict[str, float]]:
    if isinstance(source, (str, os.PathLike)):
        with open(source, newline="", encoding="utf-8") as file:
            raw = list(csv.DictReader(file))
    else:
        raw = [dict(record) for record in source]
    records = []
    for record in raw:
        parsed = {}
        for key, value in record.items():
            if value is None or value == "":
                continue
            try:
                parsed[key] = float(value)
            except (TypeError, ValueError):
                continue  # text columns (e.g. a phase name) are not plotted
        records.append(parsed)
    return records


def _curve(records: list[dict[str, float]], step_key: str, key: str) -> tuple[np.ndarray, ...]:
    """Steps, mean and std over records sharing a step (several seeds), for one metric."""
    by_step: dict[float, list[float]] = {}
    for record in records:
        if step_key in record and key in record and math.isfinite(record[key]):
            by_step.setdefault(record[step_key], []).append(record[key])
    steps = np.array(sorted(by_step), dtype=np.float64)
    values = [np.asarray(by_step[step]) for step in steps]
    mean = np.array([v.mean() for v in values])
    std = np.array([v.std(ddof=1) if v.size > 1 else 0.0 for v in values])
    return steps, mean, std


def plot_learning_curves(
    csv_or_records: Records | Mapping[str, Records],
    path: str | os.PathLike,
    *,
    step_key: str = "step",
    keys: Sequence[str] = ("mean", "cvar_0.1"),
    labels: Sequence[str] | None = None,
    title: str | None = None,
) -> str:
    """Plots evaluation metrics (by default the mean return and CVaR_0.1) over training steps.

    Records that share a step (e.g. several seeds in one file) are averaged, with a band of
    one sample standard deviation.

    Args:
        csv_or_records: a CSV file with a header row, or a sequence of dicts, holding
            ``step_key`` and the ``keys`` columns; or ``{run label: such a source}`` to draw
            several runs on the same axes.
        path: the PNG file to write.

    Keyword Args:
        step_key: the column of training steps.
        keys: the metric columns, one panel each.
        labels: panel titles (defaults: ``"Mean return"``/``"CVaR_0.1 return"`` style names).
        title: an optional figure title.

    Returns:
        The written path, as a string.
    """
    if isinstance(csv_or_records, Mapping):
        runs = {str(label): _read_records(source) for label, source in csv_or_records.items()}
    else:
        runs = {"": _read_records(csv_or_records)}
    keys = list(keys)
    if not keys:
        raise ValueError("plot_learning_curves needs at least one metric key.")
    if labels is None:
        labels = [
            "Mean return" if k == "mean" else f"{k.replace('cvar_', 'CVaR_')} return" for k in keys
        ]
    if len(labels) != len(keys):
        raise ValueError(f"got {len(labels)} labels for {len(keys)} keys.")
    figure = _new_figure(4.5 * len(keys), 3.5)
    axes = figure.subplots(1, len(keys), squeeze=False)[0]
    drawn = 0
    for ax, key, label in zip(axes, keys, labels):
        for name, records in runs.items():
            steps, mean, std = _curve(records, step_key, key)
            if steps.size == 0:
                continue
            drawn += 1
            (line,) = ax.plot(steps, mean, marker="o", markersize=3, label=name or None)
            if np.any(std > 0):
                ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set_xlabel(step_key.replace("_", " "))
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if any(runs) and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
    if drawn == 0:
        raise ValueError(f"no record holds both {step_key!r} and any of {keys}: nothing to plot.")
    if title:
        figure.suptitle(_fit_title(title, figure))
    atomic_save_figure(figure, path)
    return os.fspath(path)


def plot_return_histogram(
    returns: ArrayLike,
    path: str | os.PathLike,
    alpha: float = 0.1,
    *,
    bins: int | str = "auto",
    title: str | None = None,
) -> str:
    """Histogram of episode returns, the CVaR tail in red, with the mean, CVaR and tail cut marked.

    Args:
        returns: one return per episode.
        path: the PNG file to write.
        alpha: the CVaR level; the tail is the ``max(1, floor(alpha * M))`` lowest returns.

    Keyword Args:
        bins: NumPy's ``bins`` argument.
        title: an optional title.

    Returns:
        The written path, as a string.
    """
    tail_cvar = cvar(returns, alpha)  # validates the returns and alpha
    array = np.sort(_to_numpy(returns))
    k = num_tail_episodes(array.size, alpha)
    value_at_risk_cut = array[k - 1]
    edges = np.histogram_bin_edges(array, bins=bins)
    figure = _new_figure(6.0, 4.0)
    ax = figure.subplots()
    ax.hist(
        [array[:k], array[k:]],
        bins=edges,
        stacked=True,
        color=["tab:red", "0.6"],
        label=[f"lowest {k} (CVaR tail)", "other returns"],
    )
    ax.axvline(float(array.mean()), color="black", linestyle="--", label=f"mean {array.mean():.3g}")
    ax.axvline(tail_cvar, color="tab:red", label=f"CVaR_{alpha:g} {tail_cvar:.3g}")
    ax.axvline(value_at_risk_cut, color="tab:red", linestyle=":", label="tail cut")
    ax.set_xlabel("episode return")
    ax.set_ylabel("episodes")
    ax.legend(fontsize="small")
    ax.set_title(_fit_title(title or f"{array.size} episodes", figure))
    atomic_save_figure(figure, path)
    return os.fspath(path)


def _axis_limits(bounds: Bounds) -> tuple[tuple[float, float], tuple[float, float]]:
    array = np.asarray(bounds, dtype=np.float64)
    if array.shape == (2,):
        array = np.stack([array, array])
    if array.shape != (2, 2) or np.any(array[:, 0] >= array[:, 1]):
        raise ValueError(
            f"bounds must be (low, high) or ((x_low, x_high), (y_low, y_high)) with low < high, "
            f"got {bounds!r}."
        )
    return (array[0, 0], array[0, 1]), (array[1, 0], array[1, 1])


def plot_trajectories(
    trajectories: EvaluationResult | TensorDictBase | Sequence[ArrayLike],
    path: str | os.PathLike,
    *,
    risky_center: tuple[float, float],
    risky_radius: float,
    goal: tuple[float, float],
    bounds: Bounds,
    goal_radius: float | None = None,
    dims: tuple[int, int] = (0, 1),
    title: str | None = None,
) -> str:
    """The paper's trajectory figure for the navigation tasks.

    The risky disc is drawn in red, start states as solid green circles, trajectories as grey
    lines and the goal as a blue star (with its termination radius if given).

    Args:
        trajectories: anything :func:`xy_trajectories` reads (``[T, 2]`` paths, observation
            arrays, an ``EvaluationResult`` with observations, or a rollout).
        path: the PNG file to write.

    Keyword Args:
        risky_center: centre of the risky disc, e.g. ``(0.5, 0.5)`` for PointMass, ``(5, 5)``
            for the Ant.
        risky_radius: radius of the risky disc, e.g. 0.3 (PointMass) or 3 (Ant).
        goal: the goal position, e.g. ``(0.1, 0.1)`` or ``(10, 10)``.
        bounds: axis limits, ``(low, high)`` for both axes or ``((x_low, x_high), (y_low, y_high))``.
        goal_radius: optional radius drawn around the goal (e.g. 0.05 or 1).
        dims: observation indices of ``x`` and ``y`` when observations are given.
        title: an optional title.

    Returns:
        The written path, as a string.
    """
    from matplotlib.patches import Circle

    if not (risky_radius > 0):
        raise ValueError(f"risky_radius must be positive, got {risky_radius}.")
    paths = xy_trajectories(trajectories, dims)
    x_limits, y_limits = _axis_limits(bounds)
    figure = _new_figure(5.0, 5.0)
    ax = figure.subplots()
    ax.add_patch(
        Circle(risky_center, risky_radius, color="tab:red", alpha=0.35, label="risky region")
    )
    for i, xy in enumerate(paths):
        ax.plot(
            xy[:, 0],
            xy[:, 1],
            color="0.45",
            linewidth=0.8,
            label="trajectories" if i == 0 else None,
        )
    starts = np.stack([xy[0] for xy in paths])
    ax.scatter(starts[:, 0], starts[:, 1], s=18, color="tab:green", zorder=3, label="start states")
    if goal_radius is not None:
        ax.add_patch(Circle(goal, goal_radius, fill=False, color="tab:blue", linestyle="--"))
    ax.scatter([goal[0]], [goal[1]], s=160, marker="*", color="tab:blue", zorder=4, label="goal")
    ax.set_xlim(*x_limits)
    ax.set_ylim(*y_limits)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.legend(fontsize="small", loc="upper right")
    ax.set_title(_fit_title(title or f"{len(paths)} evaluation trajectories", figure))
    atomic_save_figure(figure, path)
    return os.fspath(path)
