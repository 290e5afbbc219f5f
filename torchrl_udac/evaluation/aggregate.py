"""Aggregation of evaluation metrics over seeds, and result tables in the paper's layout.

Over seeds, every metric is reported as ``mean (std)``, the std being the *sample* standard
deviation (``ddof=1``) as in the papers; a single seed has no spread, so :func:`mean_std` gives
it a std of ``0`` and a table cell shows its value alone. :func:`results_table` renders one row
per method and one column per metric, as Markdown or CSV, cells like ``-5.8 (1.2)`` (``-6.1``
for one seed), optionally with the paper's quoted numbers as extra rows labelled
``"<method> (paper)"``.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from torchrl_udac._atomic import atomic_write_text

__all__ = [
    "DEFAULT_COLUMNS",
    "MeanStd",
    "ResultsTable",
    "aggregate_metrics",
    "format_mean_std",
    "format_metric",
    "mean_std",
    "results_table",
]

#: Metric key -> column label of the paper's navigation table (plus duration, where episodes end).
DEFAULT_COLUMNS: dict[str, str] = {
    "mean": "Mean",
    "median": "Median",
    "cvar_0.1": "CVaR_0.1",
    "violations": "Violations",
    "duration": "Duration",
}

PaperCell = tuple[float, float] | float


class MeanStd(NamedTuple):
    """A metric aggregated over seeds: mean, std (``ddof=1`` when ``n >= 2``, else 0), seed count."""

    mean: float
    std: float
    n: int


def mean_std(values: Sequence[float] | np.ndarray) -> MeanStd:
    """Mean and sample standard deviation (``ddof=1``; 0 for a single value) of finite values.

    Examples:
        >>> mean_std([1.0, 2.0, 3.0])
        MeanStd(mean=2.0, std=1.0, n=3)
        >>> mean_std([4.0]).std
        0.0
    """
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.size == 0:
        raise ValueError("mean_std needs at least one value (one per seed).")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"mean_std got non-finite values {array.tolist()}.")
    std = float(array.std(ddof=1)) if array.size >= 2 else 0.0
    return MeanStd(float(array.mean()), std, int(array.size))


def aggregate_metrics(runs: Sequence[Mapping[str, float]]) -> dict[str, MeanStd]:
    """Aggregates per-seed metric dictionaries (e.g. from ``risk_metrics``) key by key.

    Args:
        runs: one metrics dictionary per seed; every run must have the same keys.

    Returns:
        ``{key: MeanStd}`` in the key order of the first run.

    Examples:
        >>> agg = aggregate_metrics([{"mean": -5.0, "cvar_0.1": -12.0}, {"mean": -7.0, "cvar_0.1": -14.0}])
        >>> agg["mean"]
        MeanStd(mean=-6.0, std=1.4142135623730951, n=2)
    """
    if isinstance(runs, Mapping) or len(runs) == 0:
        raise ValueError(
            "aggregate_metrics needs a non-empty sequence of metric dicts, one per seed."
        )
    keys = list(runs[0])
    for i, run in enumerate(runs):
        if set(run) != set(keys):
            raise ValueError(
                f"run {i} has metrics {sorted(run)} but run 0 has {sorted(keys)}; every seed "
                f"must report the same metrics."
            )
    return {key: mean_std([float(run[key]) for run in runs]) for key in keys}


def _format_number(value: float, decimals: int) -> str:
    if isinstance(decimals, bool) or not isinstance(decimals, (int, np.integer)) or decimals < 0:
        raise ValueError(f"decimals must be a non-negative integer, got {decimals!r}.")
    text = f"{value:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def format_mean_std(mean: float, std: float, decimals: int = 1) -> str:
    """Formats a cell as ``"mean (std)"`` with a fixed number of decimals (no ``-0.0``).

    Examples:
        >>> format_mean_std(-5.8123, 1.2, 1), format_mean_std(-0.01, 0.0, 1), format_mean_std(276.4, 29.2, 0)
        ('-5.8 (1.2)', '0.0 (0.0)', '276 (29)')
    """
    return f"{_format_number(mean, decimals)} ({_format_number(std, decimals)})"


def format_metric(value: MeanStd, decimals: int = 1) -> str:
    """Formats an aggregated metric as a table cell: ``mean (std)`` over several seeds, the value
    alone for one seed (it has no spread).

    Examples:
        >>> format_metric(mean_std([-5.0, -7.0])), format_metric(mean_std([-6.1]))
        ('-6.0 (1.4)', '-6.1')
    """
    if value.n == 1:
        return _format_number(value.mean, decimals)
    return format_mean_std(value.mean, value.std, decimals)


@dataclass(frozen=True)
class ResultsTable:
    """A rendered results table: a header and rows of cell strings.

    Attributes:
        header: the column labels, the first being ``"Method"``.
        rows: one tuple of cell strings per method row.
    """

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    def to_markdown(self) -> str:
        """The table as GitHub-flavoured Markdown (``|`` in cells escaped), ending in a newline."""

        def line(cells: Sequence[str]) -> str:
            return "| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |"

        lines = [line(self.header), "|" + "|".join("---" for _ in self.header) + "|"]
        lines += [line(row) for row in self.rows]
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        """The table as CSV text (same cells as the Markdown), ``\\n`` line endings."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(self.header)
        writer.writerows(self.rows)
        return buffer.getvalue()

    def write(self, path: str | os.PathLike) -> None:
        """Writes the table atomically, as CSV for a ``.csv`` path and Markdown for ``.md``."""
        suffix = os.path.splitext(os.fspath(path))[1].lower()
        if suffix == ".csv":
            atomic_write_text(path, self.to_csv())
        elif suffix in (".md", ".markdown"):
            atomic_write_text(path, self.to_markdown())
        else:
            raise ValueError(
                f"cannot tell the table format from {os.fspath(path)!r}: use .csv or .md."
            )


def _paper_cell(value: PaperCell, decimals: int) -> str:
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(f"a quoted paper cell must be (mean, std) or a number, got {value!r}.")
        return format_mean_std(float(value[0]), float(value[1]), decimals)
    if isinstance(value, (int, float)) and math.isfinite(value):
        return _format_number(float(value), decimals)
    raise ValueError(f"a quoted paper cell must be (mean, std) or a finite number, got {value!r}.")


def results_table(
    rows: Mapping[str, Sequence[Mapping[str, float]]],
    columns: Sequence[str] | Mapping[str, str] = DEFAULT_COLUMNS,
    *,
    decimals: int | Mapping[str, int] = 1,
    paper: Mapping[str, Mapping[str, PaperCell]] | None = None,
    paper_label: str = "{method} (paper)",
    missing: str = "-",
) -> ResultsTable:
    """Builds a results table: one row per method, ``mean (std)`` over seeds in each cell
    (the value alone for a method with one seed).

    Args:
        rows: ``{method: [metrics of seed 0, metrics of seed 1, ...]}``, each metrics dict as
            returned by :func:`~torchrl_udac.evaluation.risk_metrics`.
        columns: the metric keys to show, in order; a mapping gives ``{key: label}``, a
            sequence uses the labels of :data:`DEFAULT_COLUMNS` (or the key itself).

    Keyword Args:
        decimals: decimals of every cell, or ``{key: decimals}`` (keys not listed use 1).
        paper: optional quoted numbers ``{method: {key: (mean, std) or number}}``, e.g. a task
            of :data:`~torchrl_udac.evaluation.paper_results.PAPER_RISKY_NAVIGATION`; each
            becomes a row labelled with ``paper_label``, placed after the measured row of the
            same method (or after all measured rows).
        paper_label: format of a quoted row's label, with ``{method}``.
        missing: the cell text where a method has no value for a column.

    Returns:
        A :class:`ResultsTable`; call ``to_markdown()``, ``to_csv()`` or ``write(path)``.

    Examples:
        >>> runs = {"UDAC": [{"mean": -5.0, "cvar_0.1": -12.0}, {"mean": -7.0, "cvar_0.1": -13.0}]}
        >>> table = results_table(runs, ["mean", "cvar_0.1", "violations"],
        ...                       paper={"UDAC": {"mean": (-5.8, 1.4), "cvar_0.1": (-12.4, 2.0)}})
        >>> print(table.to_markdown(), end="")
        | Method | Mean | CVaR_0.1 | Violations |
        |---|---|---|---|
        | UDAC | -6.0 (1.4) | -12.5 (0.7) | - |
        | UDAC (paper) | -5.8 (1.4) | -12.4 (2.0) | - |
    """
    if isinstance(columns, Mapping):
        keys, labels = list(columns), list(columns.values())
    else:
        keys = list(columns)
        labels = [DEFAULT_COLUMNS.get(key, key) for key in keys]
    if not keys:
        raise ValueError("results_table needs at least one column.")

    def digits(key: str) -> int:
        return decimals.get(key, 1) if isinstance(decimals, Mapping) else decimals

    def paper_row(method: str) -> tuple[str, ...]:
        quoted = paper[method]
        cells = [
            _paper_cell(quoted[key], digits(key)) if key in quoted else missing for key in keys
        ]
        return (paper_label.format(method=method), *cells)

    table: list[tuple[str, ...]] = []
    quoted_methods = list(paper) if paper is not None else []
    for method, runs in rows.items():
        aggregated = aggregate_metrics(runs)
        cells = [
            format_metric(aggregated[key], digits(key)) if key in aggregated else missing
            for key in keys
        ]
        table.append((str(method), *cells))
        if method in quoted_methods:
            table.append(paper_row(method))
    table += [paper_row(method) for method in quoted_methods if method not in rows]
    return ResultsTable(header=("Method", *labels), rows=tuple(table))
