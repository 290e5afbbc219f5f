"""Rows over training seeds from finished ``udac train`` runs, several builds of a dataset in one
Markdown table (the layout of ``docs/experiments/builds-at-a-glance.md``).

Each ``--row BUILD=FOLDER`` is one row: ``FOLDER`` holds one sub-folder per training seed (the
``<output>/<method>`` folder of ``benchmarks/pointmass_results.py``; several folders, separated by
commas, make one row of their runs together), and every sub-folder with a ``results.json`` is a
seed of the row; sub-folders without one (unfinished runs) are left out and named on stderr.
``BUILD`` labels the dataset build the runs trained on. The row's method, its gradient steps and
its data digest are read from the runs' ``results.json``, and the script refuses a row whose runs
disagree on any of them, or a build whose rows trained on different data. Cells are mean (std)
over seeds, the sample std (the value alone for one seed); in bold the best CVaR_0.1 among each
build's rows of ``--bold-seeds`` seeds (default 5).
``--alias NAME=LABEL`` shows the method ``NAME`` (a run's ``--name``) as ``LABEL``.

Usage::

    python benchmarks/results_glance.py \\
        --row "the seed-2 draw=runs/draw2-udac/udac" \\
        --row "the seed-2 draw=runs/draw2-baselines/iql" \\
        [--alias "UDAC + 10-step targets + pre-tanh penalty 0.01, lambda 1=the variant"] [--bold-seeds 5]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_udac.evaluation import aggregate_metrics, format_metric

COLUMNS = {"mean": "Mean", "median": "Median", "cvar_0.1": "CVaR_0.1", "violations": "Violations"}
HEADER = (
    "| build | method | steps | seeds | " + " | ".join(COLUMNS.values()) + " |\n"
    "|---|---|---|---|" + "---|" * len(COLUMNS)
)


@dataclass(frozen=True)
class GlanceRow:
    """One row: a method's finished runs on one build, one per training seed.

    Attributes:
        build: the label of the dataset build.
        method: the method's name, as its runs recorded it.
        steps: the runs' gradient steps.
        digest: the first 16 hex digits of the data's digest (``""`` where unrecorded).
        seeds: the training seeds, ascending.
        metrics: each seed's evaluation metrics, in the order of ``seeds``.
    """

    build: str
    method: str
    steps: int
    digest: str
    seeds: tuple[int, ...]
    metrics: tuple[Mapping[str, float], ...]

    def cvar(self) -> float:
        """The mean CVaR_0.1 over the row's seeds."""
        return aggregate_metrics(list(self.metrics))["cvar_0.1"].mean


def _agreed(values: Sequence[Any], what: str, where: str) -> Any:
    if len(set(values)) > 1:
        raise ValueError(
            f"the runs under {where} disagree on the {what} ({sorted(set(map(str, values)))}); "
            "give each setting its own --row."
        )
    return values[0]


REQUIRED = ("method", "seed", "steps", "metrics")


def load_row(
    build: str, folders: str | Path | Sequence[str | Path]
) -> tuple[GlanceRow, list[Path]]:
    """The row of the finished runs under ``folders`` (each with one sub-folder per seed), and
    the sub-folders left out because they hold no ``results.json``."""
    if isinstance(folders, (str, Path)):
        folders = [folders]
    folders = [Path(folder) for folder in folders]
    where = ", ".join(map(str, folders))
    summaries, unfinished = [], []
    for folder in folders:
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder} is not a folder of runs (one sub-folder per seed).")
        for sub in sorted(path for path in folder.iterdir() if path.is_dir()):
            results = sub / "results.json"
            if not results.is_file():
                unfinished.append(sub)
                continue
            summary = json.loads(results.read_text())
            lacking = [key for key in REQUIRED if key not in summary]
            if lacking:
                raise ValueError(
                    f"{results} lacks {lacking}: not the results.json of a `udac train` run."
                )
            summaries.append(summary)
    if not summaries:
        raise ValueError(f"no finished run under {where}: no sub-folder holds a results.json.")
    summaries.sort(key=lambda summary: summary["seed"])
    method = _agreed([s["method"] for s in summaries], "method", where)
    steps = int(_agreed([s["steps"] for s in summaries], "gradient steps", where))
    digest = _agreed([s.get("dataset_sha256", "")[:16] for s in summaries], "data", where)
    seeds = tuple(int(summary["seed"]) for summary in summaries)
    if len(set(seeds)) < len(seeds):
        raise ValueError(f"two runs under {where} share a training seed ({list(seeds)}).")
    metrics = tuple(summary["metrics"] for summary in summaries)
    return GlanceRow(build, method, steps, digest, seeds, metrics), unfinished


def seeds_cell(seeds: Sequence[int], full: int = 5) -> str:
    """The seeds column: the count alone for seeds ``0..full-1``, else the count and the seeds,
    three or more consecutive ones as a range.

    Examples:
        >>> seeds_cell([0, 1, 2, 3, 4]), seeds_cell([0, 1]), seeds_cell([0, 1, 2]), seeds_cell([2, 4])
        ('5', '2 (0, 1)', '3 (0-2)', '2 (2, 4)')
    """
    seeds = sorted(seeds)
    if seeds == list(range(full)):
        return str(full)
    runs: list[list[int]] = []
    for seed in seeds:
        if runs and seed == runs[-1][-1] + 1:
            runs[-1].append(seed)
        else:
            runs.append([seed])
    parts = [f"{run[0]}-{run[-1]}" if len(run) >= 3 else ", ".join(map(str, run)) for run in runs]
    return f"{len(seeds)} ({', '.join(parts)})"


def glance_table(
    rows: Sequence[GlanceRow], aliases: Mapping[str, str] | None = None, bold_seeds: int = 5
) -> str:
    """The Markdown table of ``rows``, in their order; per build, the best mean CVaR_0.1 among
    the rows of ``bold_seeds`` seeds in bold (ties: each of them)."""
    aliases = aliases or {}
    digests: dict[str, set[str]] = {}
    for row in rows:
        digests.setdefault(row.build, set()).add(row.digest)
    for build, found in digests.items():
        if len(found - {""}) > 1:
            raise ValueError(
                f"the rows of build {build!r} trained on different data ({sorted(found - {''})}); "
                "give each build its own label."
            )
    best: dict[str, float] = {}
    for row in rows:
        if len(row.seeds) == bold_seeds:
            best[row.build] = max(best.get(row.build, -float("inf")), round(row.cvar(), 1))
    lines = [HEADER]
    for row in rows:
        stats = aggregate_metrics([{key: m[key] for key in COLUMNS} for m in row.metrics])
        cells = [format_metric(stats[key]) for key in COLUMNS]
        if len(row.seeds) == bold_seeds and round(row.cvar(), 1) == best[row.build]:
            cells[2] = f"**{cells[2]}**"
        steps = f"{row.steps:,}".replace(",", " ")
        method = aliases.get(row.method, row.method)
        head = [row.build, method, steps, seeds_cell(row.seeds, bold_seeds)]
        lines.append("| " + " | ".join(head + cells) + " |")
    return "\n".join(lines)


def _pair(text: str, flag: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key or not value:
        raise argparse.ArgumentTypeError(f"{flag} wants LEFT=RIGHT, got {text!r}.")
    return key, value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--row",
        action="append",
        required=True,
        type=lambda text: _pair(text, "--row"),
        metavar="BUILD=FOLDER[,FOLDER...]",
        help="a row: the build's label and the folders of its runs (one sub-folder per seed)",
    )
    parser.add_argument(
        "--alias",
        action="append",
        default=[],
        type=lambda text: _pair(text, "--alias"),
        metavar="NAME=LABEL",
        help="show the method NAME as LABEL",
    )
    parser.add_argument(
        "--bold-seeds", type=int, default=5, help="seeds of the rows that compete for bold"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    rows = []
    try:
        for build, folders in args.row:
            row, unfinished = load_row(build, folders.split(","))
            for sub in unfinished:
                print(f"left out (no results.json): {sub}", file=sys.stderr)
            rows.append(row)
        print(glance_table(rows, dict(args.alias), args.bold_seeds))
    except (OSError, ValueError) as error:
        print(f"results_glance: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
