"""The Risky PointMass results: methods x seeds, and UDAC's lambda ablation, as ``udac train`` runs.

Each run is one ``udac train`` into its own folder of ``--output`` (a child process by default,
``--in-process`` to call the command line in this process). Runs that already hold a
``results.json`` are kept (pass ``--force`` to redo them) and a run that an interrupted attempt
left with a checkpoint continues from it (``udac train --resume``), so an interrupted grid
continues where it stopped. Then the script writes a Markdown report (default
``<output>/results.md``, the layout of ``docs/results.md``): the table of the paper (mean /
median / CVaR_0.1 / violations over ``--eval-episodes`` episodes, mean (std) over seeds), the
measured rows beside the rows quoted from the paper, the exact command and wall time of every
run (with the step it resumed at, if it did), and the lambda figure (CVaR_0.1 of UDAC against
lambda, a PNG beside the report). The report ends with the line :data:`HAND_WRITTEN`;
whatever follows that line in an existing report (an analysis written by hand) is kept when the
report is regenerated.

Usage::

    python benchmarks/pointmass_results.py --output runs/pointmass \\
        [--methods udac,udac-neutral,udac-noguidance,iql,cql,td3bc] [--seeds 0,1,2,3,4] \\
        [--steps 10000] [--lams 0,0.1,0.25,0.5,0.75,1.0] [--eval-episodes 100] \\
        [--guidance-scale 1.0] [--eval-interval N] [--threads 1] [--jobs 1] [--dry-run] \\
        [--report-only] [--train-args "--datasets-root DIR ..."]

``--dry-run`` prints the commands (``# kept`` for a finished run) and runs nothing;
``--lams ""`` skips the lambda ablation.
Every child process writes its output to ``train.log`` in its run's folder (one run at a time
also shows it on the console). ``--jobs N`` runs N child processes at a time (each with
``--threads`` torch threads; on two cores, ``--jobs 2 --threads 1``). The UDAC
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
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from torchrl_udac._atomic import atomic_save_figure, atomic_write_text
from torchrl_udac.baselines import METHODS, canonical_method
from torchrl_udac.evaluation import (
    PAPER_RISKY_NAVIGATION,
    aggregate_metrics,
    format_metric,
    results_table,
)

TASK = "RiskyPointMass"
PAPER_COLUMNS = ["mean", "median", "cvar_0.1", "violations"]
COLUMNS = [*PAPER_COLUMNS, "duration"]
DEFAULT_LAM = 0.25  # ``udac train --lam`` default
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
    def command(self) -> str:
        """The shell command of the run."""
        return shlex.join(["udac", *self.argv])

    @property
    def log_file(self) -> Path:
        """Where a child process's output goes."""
        return self.output_dir / "train.log"

    @property
    def results_file(self) -> Path:
        return self.output_dir / "results.json"

    @property
    def done(self) -> bool:
        return self.results_file.is_file()

    @property
    def checkpoint(self) -> Path:
        return self.output_dir / "checkpoint.pt"

    def resume_step(self, *, force: bool = False) -> int | None:
        """The step an unfinished run continues from: that of the checkpoint an interrupted
        attempt left (``None``: no checkpoint, a finished run, or ``force``, which starts over)."""
        if force or self.done or not self.checkpoint.is_file():
            return None
        from torchrl_udac.trainers import load_checkpoint

        return int(load_checkpoint(self.checkpoint)["step"])


def _floats(text: str) -> list[float]:
    """Comma-separated numbers; an empty string is an empty list (no lambda ablation)."""
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def _ints(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from err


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
            argv = ["train", "--method", method, "--seed", str(seed)]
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
                "train", "--method", "udac", "--seed", str(seed), "--lam", f"{lam:g}",
                "--name", f"UDAC (lambda={lam:g})", "--guidance-scale", f"{args.guidance_scale:g}",
                *common, "--output-dir", str(folder),
            ]  # fmt: skip
            runs.append(Run("lambda", "udac", seed, lam, folder, argv))
    return runs


def execute(
    run: Run,
    *,
    in_process: bool,
    echo: bool = False,
    resume_from: int | None = None,
) -> float:
    """Runs one ``udac train``; returns its wall time (seconds), also stored beside its results.

    ``resume_from``: the step of the checkpoint an earlier, unfinished attempt left
    (:meth:`Run.resume_step`); the run then continues from it (``udac train --resume``, which
    restores the optimisation exactly), and its stored wall time is that of this attempt, with
    the step it resumed at.

    A child process writes its output to :attr:`Run.log_file` (a resumed run appends to it);
    ``echo`` also copies it to this process's (one run at a time).
    """
    run.output_dir.mkdir(parents=True, exist_ok=True)
    if resume_from is not None:
        argv = [*run.argv, "--resume"]
    else:  # a new run, or one redone with --force: what the folder holds is replaced
        argv = [*run.argv, "--overwrite"] if run.done or run.checkpoint.is_file() else run.argv
    start = time.perf_counter()
    if in_process:
        from torchrl_udac.cli import main

        status = main(argv)
    else:
        command = [sys.executable, "-m", "torchrl_udac.cli", *argv]
        with open(run.log_file, "ab" if resume_from is not None else "wb") as handle:
            status = _run_logged(command, handle, echo=echo)
    wall = time.perf_counter() - start
    if status != 0:
        where = "" if in_process else f"; its output is in {run.log_file}"
        raise RuntimeError(
            f"`{shlex.join(['udac', *argv])}` failed with exit status {status}{where}."
        )
    record: dict[str, Any] = {"command": run.command, "wall_time_s": wall}
    if resume_from is not None:
        record["resumed_at_step"] = resume_from
    atomic_write_text(run.output_dir / "run.json", json.dumps(record, indent=1), parents=True)
    return wall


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
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)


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


def _run_logged(command: list[str], handle: BinaryIO, *, echo: bool) -> int:
    """Runs ``command`` with its output (stdout and stderr) written to ``handle`` and, with
    ``echo``, to this process's stdout as well; returns its exit status."""
    if not echo:
        return subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT).returncode
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT) as child:
        assert child.stdout is not None
        sys.stdout.flush()
        console = getattr(sys.stdout, "buffer", None)  # a text-only stdout gets decoded text
        for chunk in iter(lambda: child.stdout.read1(1 << 16), b""):
            handle.write(chunk)
            handle.flush()
            if console is None:
                sys.stdout.write(chunk.decode(errors="replace"))
            else:
                console.write(chunk)
            sys.stdout.flush()
    return child.returncode


def _planned(run: Run, step: int | None) -> str:
    """The command an unfinished run is started with: ``--resume`` when it continues from
    ``step``."""
    return run.command if step is None else f"{run.command} --resume  # from step {step}"


def run_grid(runs: Sequence[Run], *, jobs: int, force: bool, in_process: bool) -> None:
    """Runs the unfinished runs, ``jobs`` at a time; a failed run does not stop the others, and
    the grid raises after all have ended if any failed."""
    todo = []
    for index, run in enumerate(runs, 1):
        if run.done and not force:
            print(f"[{index}/{len(runs)}] kept {run.output_dir}", flush=True)
        else:
            todo.append((index, run))
    if jobs == 1:
        for index, run in todo:
            step = run.resume_step(force=force)
            where = "" if in_process else f" (output also in {run.log_file})"
            print(f"[{index}/{len(runs)}] {_planned(run, step)}{where}", flush=True)
            wall = execute(run, in_process=in_process, echo=True, resume_from=step)
            print(f"[{index}/{len(runs)}] {wall:.1f} s", flush=True)
        return

    lock = threading.Lock()

    def say(line: str) -> None:  # one line at a time from the worker threads and this one
        with lock:
            print(line, flush=True)

    def start(index: int, run: Run) -> float:
        step = run.resume_step(force=force)
        say(f"[{index}/{len(runs)}] {_planned(run, step)} (output: {run.log_file})")
        return execute(run, in_process=False, resume_from=step)

    failures = []
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(start, index, run): (index, run) for index, run in todo}
        for future in as_completed(futures):
            index, run = futures[future]
            try:
                say(f"[{index}/{len(runs)}] {future.result():.1f} s {run.output_dir}")
            except RuntimeError as err:
                say(f"[{index}/{len(runs)}] failed: {err}")
                failures.append(err)
    if failures:
        raise RuntimeError(f"{len(failures)} of {len(todo)} runs failed; see their train.log.")


def hand_written_part(doc: Path) -> str:
    """What follows :data:`HAND_WRITTEN` in an existing report (``""`` if none)."""
    if not doc.is_file():
        return ""
    text = doc.read_text(encoding="utf-8")
    marker = text.find(HAND_WRITTEN + "\n")
    return "" if marker < 0 else text[marker + len(HAND_WRITTEN) + 1 :]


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
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (0: leave)")
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (child processes)")
    parser.add_argument("--train-args", default="", help="more `udac train` flags, one string")
    parser.add_argument("--doc", default=None, help="the report (default <output>/results.md)")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    parser.add_argument("--report-only", action="store_true", help="write the report, run nothing")
    parser.add_argument("--force", action="store_true", help="redo runs that have results")
    parser.add_argument("--in-process", action="store_true", help="run in this process")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.steps < 1 or args.eval_episodes < 1:
        raise SystemExit("--steps and --eval-episodes must be positive.")
    if args.jobs < 1:
        raise SystemExit(f"--jobs must be at least 1, got {args.jobs}.")
    if args.jobs > 1 and args.in_process:
        raise SystemExit("--jobs runs child processes; it cannot be combined with --in-process.")
    args.doc = args.doc or str(Path(args.output) / "results.md")
    runs = plan_runs(args)
    if args.dry_run:
        for run in runs:
            done = run.done and not args.force
            print(
                f"# kept {run.output_dir}"
                if done
                else _planned(run, run.resume_step(force=args.force))
            )
        print(f"# {len(runs)} runs", file=sys.stderr)
        return 0
    if not args.report_only:
        run_grid(runs, jobs=args.jobs, force=args.force, in_process=args.in_process)
    doc = Path(args.doc)
    text = build_report(args, runs, doc.with_name("lambda_cvar.png"))
    atomic_write_text(doc, text + HAND_WRITTEN + "\n" + hand_written_part(doc), parents=True)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
