"""The Risky PointMass results: methods x seeds, and UDAC's lambda ablation, as ``udac train`` runs.

Each run is one ``udac train`` into its own folder of ``--output``, a cell of ``udac sweep``'s
grid runner (:mod:`torchrl_udac.sweep`): a Ray task on a local Ray by default (``--num-cpus``: its
CPUs), on a running Ray cluster with ``--address`` (or ``RAY_ADDRESS``), or, with
``--in-process``, one run after the other in this process without Ray. Runs that already hold a
``results.json`` are kept (pass ``--force`` to redo them) and a run that an interrupted attempt
left with a checkpoint continues from it (``udac train --resume``), so an interrupted grid
continues where it stopped. Then the script writes a Markdown report (default
``<output>/results.md``; ``docs/experiments/pointmass-grid.md`` is one): the table of the paper (mean /
median / CVaR_0.1 / violations over ``--eval-episodes`` episodes, mean (std) over seeds), the
measured rows beside the rows quoted from the paper, the exact command and wall time of every
run (with the step it resumed at, if it did), and the lambda figure (CVaR_0.1 of UDAC against
lambda, a PNG beside the report). The report ends with the line :data:`HAND_WRITTEN`;
whatever follows that line in an existing report (an analysis written by hand) is kept when the
report is regenerated, and an existing file without that line (a page written by hand, such as
``docs/results.md``) is refused before anything runs.

Usage::

    python benchmarks/pointmass_results.py --output runs/pointmass \\
        [--methods udac,udac-neutral,udac-noguidance,iql,cql,td3bc] [--seeds 0,1,2,3,4] \\
        [--steps 10000] [--lams 0,0.1,0.25,0.5,0.75,1.0] [--eval-episodes 100] \\
        [--guidance-scale 1.0] [--eval-interval N] [--threads 1] [--num-cpus N] \\
        [--address HOST:PORT] [--in-process] [--dry-run] [--report-only] \\
        [--train-args "--datasets-root DIR ..."]

``--dry-run`` prints the commands (``# kept`` for a finished run) and runs nothing;
``--lams ""`` skips the lambda ablation.
A run on Ray writes its output to ``train.log`` in its folder (an ``--in-process`` run prints
it). Each Ray task declares ``--threads`` CPUs and trains on as many torch threads, so a local
Ray of ``--num-cpus`` CPUs runs ``num_cpus // threads`` runs at a time (on two cores,
``--num-cpus 2 --threads 1`` runs two). The UDAC
rows are guided (``--guidance-scale`` is passed to ``udac`` and ``udac-neutral``;
``udac-noguidance`` samples with scale 0 whatever the flag), and the lambda ablation trains ``udac`` at each lambda (the main
``udac`` runs are reused for the lambda they were trained with).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_udac._atomic import atomic_write_text, save_pyplot_figure
from torchrl_udac.baselines import METHODS, canonical_method
from torchrl_udac.evaluation import (
    PAPER_RISKY_NAVIGATION,
    aggregate_metrics,
    format_metric,
    results_table,
)
from torchrl_udac.flags import comma_list
from torchrl_udac.sweep import (
    Cell,
    add_grid_run_flags,
    check_grid_run_flags,
    print_plan,
    run_cells,
)
from torchrl_udac.trainers.presets import preset_config

TASK = "RiskyPointMass"
PAPER_COLUMNS = ["mean", "median", "cvar_0.1", "violations"]
COLUMNS = [*PAPER_COLUMNS, "duration"]
#: Every run starts from UDAC as published (``udac train --preset published``), whose lambda is
#: this one; ``--train-args`` may override any of its flags.
PRESET = "published"
DEFAULT_LAM = preset_config(PRESET).lam
#: The last generated line of the report; what follows it is kept on regeneration.
HAND_WRITTEN = "<!-- Generated above by benchmarks/pointmass_results.py; written by hand below. -->"


@dataclass
class Run:
    """One ``udac train`` of the grid.

    Attributes:
        group: ``"main"`` (a method row) or ``"lambda"`` (the lambda ablation).
        method: the method's command-line name.
        seed: the training seed.
        lam: UDAC's lambda (``None`` for a baseline).
        output_dir: the run's ``--output-dir``.
        argv: the arguments after ``udac``.
    """

    group: str
    method: str
    seed: int
    lam: float | None
    output_dir: Path
    argv: list[str] = field(default_factory=list)

    @property
    def cell(self) -> Cell:
        """The run as a cell of :mod:`torchrl_udac.sweep`, which runs it."""
        values = {"method": self.method, "seed": self.seed}
        return Cell(self.output_dir, tuple(self.argv), values)

    @property
    def command(self) -> str:
        """The shell command of the run."""
        return self.cell.command

    @property
    def log_file(self) -> Path:
        """Where the run's output goes when it runs on Ray."""
        return self.cell.log_file

    @property
    def results_file(self) -> Path:
        return self.cell.results_file

    @property
    def done(self) -> bool:
        return self.cell.done

    def resume_step(self, *, force: bool = False) -> int | None:
        """The step an unfinished run continues from (see :meth:`Cell.resume_step`)."""
        return self.cell.resume_step(force=force)


_floats = comma_list(float)  # an empty string: an empty list
_ints = comma_list(int, "integers")


def _methods(text: str) -> list[str]:
    try:
        return [canonical_method(v) for v in text.split(",") if v.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def lam_label(lam: float) -> str:
    """A folder-safe label of a lambda value.

    Examples:
        >>> lam_label(0.25), lam_label(1.0), lam_label(0)
        ('0.25', '1', '0')
    """
    return f"{lam:g}"


def plan_runs(args: argparse.Namespace) -> list[Run]:
    """The runs of the grid, in the order they run: method rows first, then the lambda ablation."""
    out = Path(args.output)
    interval = args.eval_interval if args.eval_interval is not None else max(args.steps // 20, 1)
    common = ["--steps", str(args.steps), "--eval-episodes", str(args.eval_episodes)]
    common += ["--eval-interval", str(interval), "--checkpoint-interval", str(interval)]
    if args.threads:
        common += ["--threads", str(args.threads)]
    common += ["--no-progress", *shlex.split(args.train_args)]
    runs: list[Run] = []
    for method in args.methods:
        udac = method.startswith("udac")
        for seed in args.seeds:
            folder = out / method / f"seed{seed}"
            argv = ["train", "--method", method, "--seed", str(seed), "--preset", PRESET]
            if udac and method != "udac-noguidance":  # that variant samples without guidance
                argv += ["--guidance-scale", f"{args.guidance_scale:g}"]
            argv += [*common, "--output-dir", str(folder)]
            runs.append(Run("main", method, seed, DEFAULT_LAM if udac else None, folder, argv))
    for lam in args.lams:
        if not 0 <= lam <= 1:
            raise ValueError(f"--lams must lie in [0, 1], got {lam}.")
        for seed in args.seeds:
            if "udac" in args.methods and math.isclose(lam, DEFAULT_LAM):
                continue  # the main UDAC run of this seed is the lambda = 0.25 point
            folder = out / "lambda" / f"lam{lam_label(lam)}" / f"seed{seed}"
            argv = [
                "train", "--method", "udac", "--seed", str(seed), "--preset", PRESET,
                "--lam", f"{lam:g}",
                "--name", f"UDAC (lambda={lam:g})", "--guidance-scale", f"{args.guidance_scale:g}",
                *common, "--output-dir", str(folder),
            ]  # fmt: skip
            runs.append(Run("lambda", "udac", seed, lam, folder, argv))
    return runs


def _load(run: Run) -> dict[str, Any]:
    summary = json.loads(run.results_file.read_text())
    extra = run.output_dir / "run.json"
    summary["run"] = json.loads(extra.read_text()) if extra.is_file() else {}
    return summary


def _lambda_points(
    runs: Sequence[Run], summaries: dict[Path, dict], lams: Sequence[float]
) -> dict[float, dict[int, float]]:
    """``{lambda: {seed: CVaR_0.1}}`` of the finished UDAC runs at the lambdas of ``lams``."""
    points: dict[float, dict[int, float]] = {}
    for run in runs:
        if run.method != "udac" or run.lam is None or run.output_dir not in summaries:
            continue
        if any(math.isclose(run.lam, lam) for lam in lams):
            cvar = summaries[run.output_dir]["metrics"]["cvar_0.1"]
            points.setdefault(run.lam, {})[run.seed] = cvar
    return {lam: dict(sorted(by_seed.items())) for lam, by_seed in sorted(points.items())}


def plot_lambda(points: dict[float, dict[int, float]], path: Path) -> None:
    """CVaR_0.1 against lambda (mean and std over seeds, and each run as a dot), saved
    atomically as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lams = np.array(list(points))
    stats = [
        aggregate_metrics([{"cvar": v} for v in by_seed.values()])["cvar"]
        for by_seed in points.values()
    ]
    mean = np.array([s.mean for s in stats])
    std = np.array([s.std for s in stats])
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(lams, mean, marker="o", label="UDAC (measured): mean and std")
    ax.fill_between(lams, mean - std, mean + std, alpha=0.25)
    dots = [(lam, v) for lam, by_seed in points.items() for v in by_seed.values()]
    ax.scatter(*zip(*dots), s=12, color="black", alpha=0.6, label="one run (seed)")
    quoted = PAPER_RISKY_NAVIGATION[TASK]["UDAC"]["cvar_0.1"][0]
    ax.axhline(quoted, color="gray", linestyle="--", label="UDAC, paper (quoted)")
    ax.set_xlabel("lambda")
    ax.set_ylabel("CVaR_0.1 of the return")
    ax.set_title("Risky PointMass: CVaR_0.1 against lambda")
    ax.legend()
    fig.tight_layout()
    save_pyplot_figure(fig, path, dpi=120)


def dataset_note(summaries: Iterable[dict[str, Any]]) -> str:
    """Which data the runs trained on, by the digest their ``results.json`` records (its first
    16 hex digits): one digest, or several, each with its count of runs (a table that mixes
    datasets); runs that predate the record are counted apart.

    Examples:
        >>> dataset_note([{"dataset_sha256": "ab" * 32}, {"dataset_sha256": "ab" * 32}])
        ' (data digest abababababababab)'
        >>> dataset_note([{"dataset_sha256": "ab" * 32}, {}])
        ' (data digest abababababababab; 1 run recorded none)'
        >>> dataset_note([{"dataset_sha256": "ab" * 32}, {"dataset_sha256": "cd" * 32}])
        ' (runs on different data: abababababababab 1 run, cdcdcdcdcdcdcdcd 1 run)'
        >>> dataset_note([{}])
        ''
    """
    counts: dict[str, int] = {}
    unrecorded = 0
    for summary in summaries:
        digest = summary.get("dataset_sha256")
        if digest:
            counts[digest[:16]] = counts.get(digest[:16], 0) + 1
        else:
            unrecorded += 1
    if not counts:
        return ""
    if len(counts) == 1:
        note = f"data digest {next(iter(counts))}"
    else:
        note = "runs on different data: " + ", ".join(
            f"{key} {n} run{'s' if n > 1 else ''}" for key, n in counts.items()
        )
    if unrecorded:
        note += f"; {unrecorded} run{'s' if unrecorded > 1 else ''} recorded none"
    return f" ({note})"


def build_report(args: argparse.Namespace, runs: Sequence[Run], figure: Path) -> str:
    """The Markdown report of the finished runs (missing runs are listed, not guessed)."""
    summaries = {run.output_dir: _load(run) for run in runs if run.done}
    rows: dict[str, list[dict[str, float]]] = {}
    seeds: dict[str, list[int]] = {}
    for run in runs:
        if run.group == "main" and run.output_dir in summaries:
            summary = summaries[run.output_dir]
            name = summary.get("method") or METHODS[run.method]  # a `--name` given to the run
            rows.setdefault(name, []).append(summary["metrics"])
            seeds.setdefault(name, []).append(run.seed)
    paper = PAPER_RISKY_NAVIGATION[TASK]
    table = results_table(
        rows,
        COLUMNS,
        decimals={"violations": 1, "duration": 1},
        paper=paper,
        paper_label="{method} (paper, quoted)",
    )
    first = next(iter(summaries.values()), {})
    config = first.get("config", {})
    lines = [
        "# Risky PointMass results",
        "",
        f"Measured here: seeds {', '.join(map(str, args.seeds))} where finished (the count of "
        f"each row is below the table), {args.steps} gradient steps of batch {config.get('batch_size', '?')}, "
        f"{args.eval_episodes} evaluation episodes of the final checkpoint per run, dataset "
        f"`{first.get('dataset_id', '?')}`{dataset_note(summaries.values())}. Cells are mean "
        "(std) over seeds (the value alone "
        "for a row of one seed). Rows marked "
        '"(paper, quoted)" are copied from the UDAC paper (5 seeds, 100 episodes); every other '
        "row was measured by the commands below. UDAC and UDAC-neutral sample with classifier "
        f"guidance scale {args.guidance_scale:g}; UDAC-noguidance with 0. Violations are the "
        "steps spent in the risky region, summed over the evaluation episodes.",
        "",
        table.to_markdown().rstrip("\n"),
        "",
    ]
    if seeds:
        per_row = "; ".join(
            f"{name} {len(values)} ({', '.join(map(str, values))})"
            for name, values in seeds.items()
        )
        lines += [f"Seeds per measured row: {per_row}.", ""]
    missing = [run for run in runs if not run.done]
    if missing:
        lines += [f"Missing runs (not finished, not in the table): {len(missing)}.", ""]
    points = _lambda_points(runs, summaries, args.lams)
    if points:
        plot_lambda(points, figure)
        lines += [
            "## UDAC: CVaR_0.1 against lambda",
            "",
            f"![CVaR_0.1 against lambda]({os.path.relpath(figure, Path(args.doc).parent)})",
            "",
            "| lambda | CVaR_0.1 | runs | each seed |",
            "|---|---|---|---|",
        ]
        for lam, by_seed in points.items():
            stat = aggregate_metrics([{"c": v} for v in by_seed.values()])["c"]
            each = ", ".join(f"{seed}: {value:.1f}" for seed, value in by_seed.items())
            lines.append(f"| {lam:g} | {format_metric(stat)} | {len(by_seed)} | {each} |")
        lines.append("")
    lines += ["## Runs", "", "| run | command | wall time (s) | updates/s |", "|---|---|---|---|"]
    for run in runs:
        summary = summaries.get(run.output_dir)
        if summary is None:
            lines.append(f"| {run.output_dir} | `{run.command}` | not run | - |")
            continue
        command = summary["run"].get("command", run.command)  # the command that ran
        wall = summary["run"].get("wall_time_s")
        wall_text = f"{wall:.1f}" if wall is not None else "-"
        if "resumed_at_step" in summary["run"]:
            wall_text += f" (resumed at step {summary['run']['resumed_at_step']})"
        rate = summary.get("updates_per_second")
        rate_text = f"{rate:.2f}" if rate is not None else "-"
        lines.append(f"| {run.output_dir} | `{command}` | {wall_text} | {rate_text} |")
    return "\n".join(lines) + "\n"


def run_grid(
    runs: Sequence[Run],
    *,
    force: bool,
    in_process: bool,
    threads: int = 1,
    address: str | None = None,
    num_cpus: int | None = None,
) -> None:
    """Runs the unfinished runs through :func:`torchrl_udac.sweep.run_cells` (Ray tasks of
    ``threads`` CPUs each, or one after the other ``in_process``); a failed run does not stop
    the others, and the grid raises after all have ended if any failed."""
    cells = [run.cell for run in runs]
    todo = sum(force or not cell.done for cell in cells)
    failures = run_cells(
        cells,
        force=force,
        in_process=in_process,
        cpus_per_run=max(threads, 1),
        address=address,
        num_cpus=num_cpus,
    )
    if failures:
        where = "" if in_process else "; see their train.log"
        raise RuntimeError(f"{len(failures)} of {todo} runs failed{where}.")


def hand_written_part(doc: Path) -> str:
    """What follows :data:`HAND_WRITTEN` in an existing report (``""`` if none)."""
    if not doc.is_file():
        return ""
    text = doc.read_text(encoding="utf-8")
    marker = text.find(HAND_WRITTEN + "\n")
    return "" if marker < 0 else text[marker + len(HAND_WRITTEN) + 1 :]


def check_doc(doc: Path) -> None:
    """Refuses to write the report over an existing file that lacks :data:`HAND_WRITTEN`: all of
    it would be replaced, and a file without that line is not a report of this script."""
    if doc.is_file() and HAND_WRITTEN + "\n" not in doc.read_text(encoding="utf-8"):
        raise SystemExit(
            f"--doc {doc} exists and has no line {HAND_WRITTEN!r}, so the report would replace "
            "all of it. Pass another --doc (the grid's page in the docs is "
            "docs/experiments/pointmass-grid.md), or move the file away."
        )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="runs/pointmass", help="root of the run folders")
    parser.add_argument("--methods", type=_methods, default=list(METHODS))
    parser.add_argument("--seeds", type=_ints, default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--lams", type=_floats, default=[0.0, 0.1, 0.25, 0.5, 0.75, 1.0])
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--guidance-scale", type=float, default=1.0)
    parser.add_argument(
        "--eval-interval",
        type=int,
        default=None,
        help="steps between periodic evaluations and checkpoints (default: steps // 20)",
    )
    parser.add_argument("--doc", default=None, help="the report (default <output>/results.md)")
    add_grid_run_flags(parser, report_help="write the report, run nothing")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.steps < 1 or args.eval_episodes < 1:
        raise SystemExit("--steps and --eval-episodes must be positive.")
    check_grid_run_flags(args)
    args.doc = args.doc or str(Path(args.output) / "results.md")
    if not args.dry_run:
        check_doc(Path(args.doc))
    runs = plan_runs(args)
    if args.dry_run:
        print_plan([run.cell for run in runs], force=args.force, noun="runs")
        return 0
    if not args.report_only:
        run_grid(
            runs,
            force=args.force,
            in_process=args.in_process,
            threads=args.threads,
            address=args.address,
            num_cpus=args.num_cpus,
        )
    doc = Path(args.doc)
    text = build_report(args, runs, doc.with_name("lambda_cvar.png"))
    atomic_write_text(doc, text + HAND_WRITTEN + "\n" + hand_written_part(doc), parents=True)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
