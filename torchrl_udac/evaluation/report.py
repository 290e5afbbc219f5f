"""The report of a run or of finished runs: the risk table, ``results.json``, ``results.md``
and the figures (what ``udac train``, ``udac evaluate`` and ``udac report`` write)."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from torchrl_udac._atomic import atomic_write_text

__all__ = ["display_name", "report_runs", "risk_table", "write_csv", "write_results"]


def _write_csv(path: Path, records: Sequence[dict[str, Any]]) -> None:
    if not records:
        return
    keys = list(records[0])
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=keys)
    writer.writeheader()
    writer.writerows(records)
    atomic_write_text(path, buffer.getvalue(), parents=True)


def _table(metrics_by_method: dict[str, list[dict[str, float]]], env_id: str):
    from torchrl_udac.envs import NAVIGATION_TASKS
    from torchrl_udac.evaluation import PAPER_RISKY_NAVIGATION, results_table

    task = NAVIGATION_TASKS.get(env_id, {}).get("task")
    paper = None
    if task in PAPER_RISKY_NAVIGATION:
        quoted = PAPER_RISKY_NAVIGATION[task]
        paper = {m: quoted[m] for m in ("UDAC", *metrics_by_method) if m in quoted}
    columns = ["mean", "median", "cvar_0.1", "violations", "duration"]
    return results_table(metrics_by_method, columns, paper=paper)


def _display_name(method: str) -> str:
    from torchrl_udac.baselines import METHODS, canonical_method

    return METHODS[canonical_method(method)]


def _env_observations(result: Any, stats: Any) -> Any:
    """``result`` with its recorded observations as the environment gives them, before the
    observation normalisation of the evaluation environment (``stats``: its ``loc`` and
    ``scale``, or ``None`` when there is none), so that the trajectory figure shows positions.

    Examples:
        >>> import numpy as np
        >>> from tensordict import TensorDict
        >>> from torchrl_udac.evaluation import EvaluationResult
        >>> result = EvaluationResult(np.zeros(1), np.ones(1, int), np.zeros(1, bool),
        ...                           observations=[np.array([[0.0, 1.0], [2.0, -1.0]])])
        >>> stats = TensorDict({"loc": torch.tensor([0.5, 1.0]),
        ...                     "scale": torch.tensor([0.25, 2.0])}, [])
        >>> _env_observations(result, stats).observations[0].tolist()
        [[0.5, 3.0], [1.0, -1.0]]
    """
    from tensordict import TensorDict

    from torchrl_udac.data import denormalize_observations_

    if stats is None or result.observations is None:
        return result
    stats = stats.cpu()
    raw = [
        denormalize_observations_(
            TensorDict({"observation": torch.from_numpy(path.copy())}, [len(path)]),
            stats,
            keys=["observation"],
        )["observation"].numpy()
        for path in result.observations
    ]
    return replace(result, observations=raw)


def _finish(
    result: Any,
    *,
    env_id: str,
    method: str,
    output_dir: Path,
    history: Sequence[dict[str, Any]],
    plots: bool,
    extra: dict[str, Any],
    observation_stats: Any = None,
) -> dict[str, Any]:
    """Prints the risk table and writes results.json, results.md and the figures.

    ``observation_stats``: the normalisation of the evaluation environment's observations, if
    any; the trajectory figure undoes it.
    """
    metrics = {k: float(v) for k, v in result.metrics.items()}
    table = _table({method: [metrics]}, env_id)
    print(table.to_markdown(), end="")
    summary = {
        "method": method,
        "env_id": env_id,
        "metrics": metrics,
        "returns": [float(r) for r in result.returns],
        "lengths": [int(n) for n in result.lengths],
        **extra,
    }
    output_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(output_dir / "results.json", json.dumps(summary, indent=1))
    table.write(output_dir / "results.md")
    from torchrl_udac.evaluation import plotting_available

    if plots and plotting_available():
        from torchrl_udac.envs import NAVIGATION_TASKS
        from torchrl_udac.evaluation import (
            plot_learning_curves,
            plot_return_histogram,
            plot_trajectories,
        )

        plot_return_histogram(result.returns, output_dir / "return_histogram.png", title=method)
        nav = NAVIGATION_TASKS.get(env_id)
        if nav is not None and result.observations is not None:
            plot_trajectories(
                _env_observations(result, observation_stats),
                output_dir / "trajectories.png",
                risky_center=nav["risky_center"],
                risky_radius=nav["risky_radius"],
                goal=nav["goal"],
                goal_radius=nav["goal_radius"],
                bounds=nav["bounds"],
                title=f"{method} on {nav['task']}",
            )
        if history:
            plot_learning_curves(list(history), output_dir / "learning_curves.png", title=method)
    return summary


def report_runs(
    runs: Sequence[str | Path], output_dir: str | Path | None = None, plots: bool = True
) -> str:
    """The risk table (mean (std) over the runs of each method) of finished ``udac train`` runs,
    printed and returned as Markdown; with ``output_dir``, also written there (``report.md``)
    with the runs' learning curves (``learning_curves.png``, unless ``plots`` is off)."""
    rows: dict[str, list[dict[str, float]]] = {}
    curves: dict[str, list[dict[str, Any]]] = {}
    env_ids = set()
    for run in runs:
        file = Path(run) / "results.json"
        if not file.is_file():
            raise FileNotFoundError(
                f"{run} holds no results.json; is it the --output-dir of a finished `udac train`?"
            )
        summary = json.loads(file.read_text())
        rows.setdefault(summary["method"], []).append(summary["metrics"])
        env_ids.add(summary["env_id"])
        if summary.get("evaluations"):
            curves[Path(run).name] = summary["evaluations"]
    env_id = env_ids.pop() if len(env_ids) == 1 else ""
    table = _table(rows, env_id)
    text = table.to_markdown()
    print(text, end="")
    output_dir = Path(output_dir) if output_dir else None
    if output_dir is not None:
        output_dir.mkdir(parents=True, exist_ok=True)
        table.write(output_dir / "report.md")
        from torchrl_udac.evaluation import plotting_available

        if plots and curves and plotting_available():
            from torchrl_udac.evaluation import plot_learning_curves

            plot_learning_curves(curves, output_dir / "learning_curves.png")
    return text


write_csv = _write_csv
risk_table = _table
display_name = _display_name
write_results = _finish
