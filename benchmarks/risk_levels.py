"""One risk-conditioned UDAC against UDAC trained at each CVaR level, on Risky PointMass.

The grid is ``udac train`` runs, one folder each under ``--output``: for every training seed
of ``--seeds``, one risk-conditioned model (``--distortion cvar --distortion-params
'{"alpha": [lo, hi]}'``, the range of ``--range``) in ``<output>/conditioned/seed<seed>``,
and one model trained at each fixed level of ``--alphas`` (``--distortion cvar
--distortion-params '{"alpha": A}'``; alpha = 1 is CVaR_1, the risk-neutral mean) in
``<output>/fixed/alpha<A>/seed<seed>``. Every run has the same gradient budget (``--steps``,
default ``udac train``'s own) and the same other flags (``--train-args``), so that training
the conditioned model costs one fifth of training the five fixed levels. The runs are cells
of ``udac sweep``'s grid runner (:mod:`torchrl_udac.sweep`): Ray tasks on a local Ray
(``--num-cpus``) or a cluster (``--address``), or one after the other with ``--in-process``.
Finished runs (a ``results.json``) are kept unless ``--force``; an interrupted one continues
from its checkpoint.

Then each conditioned checkpoint is evaluated at every level of ``--alphas``
(:func:`torchrl_udac.trainers.reload.report_checkpoint` with ``risk_level``, into
``<run>/evaluation-risk-<A>``, with the run's own episodes and evaluation seed; a level whose
evaluation is newer than the checkpoint is kept), and every fixed run is read from its own
final evaluation. Per level the report gives CVaR_alpha of the returns (the package's
:func:`~torchrl_udac.evaluation.cvar`: the mean of the ``floor(alpha * M)`` lowest of ``M``
returns, at least one) and the mean return: the fixed models' mean (std) and [min, max] over
seeds, the conditioned model's mean (std) over seeds, and whether the conditioned mean lies in
the fixed seeds' [min, max]; then the total training wall time of each side
(``train_wall_time_s`` of the runs' ``results.json``) and their ratio. It is printed and
written to ``<output>/risk_levels.md``, ``risk_levels.json`` and the figure
``risk_levels.png`` (skipped with a notice without matplotlib).

Usage::

    python benchmarks/risk_levels.py --output runs/risk-levels [--seeds 0,1,2] \\
        [--alphas 0.05,0.1,0.25,0.5,1] [--range 0.05,1] [--steps N] [--threads 1] \\
        [--num-cpus N] [--address HOST:PORT] [--in-process] [--dry-run] [--report-only] \\
        [--force] [--train-args "--datasets-root DIR ..."]

``--dry-run`` prints the commands (``# kept`` for a finished run) and runs nothing;
``--report-only`` trains and evaluates nothing and reports what is there.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_udac._atomic import atomic_write_text, save_pyplot_figure
from torchrl_udac.evaluation import cvar, mean_std, plotting_available
from torchrl_udac.flags import comma_list
from torchrl_udac.sweep import (
    Cell,
    add_grid_run_flags,
    check_grid_run_flags,
    print_plan,
    run_cells,
)

#: The flags this script sets on every run; ``--train-args`` may not set them.
MANAGED = ("--seed", "--output-dir", "--distortion", "--distortion-params", "--method", "--steps")
DECIMALS = 2
METRICS = ("cvar", "mean")


@dataclass(frozen=True)
class Run:
    """One ``udac train`` of the grid.

    Attributes:
        side: ``"conditioned"`` (one model for the range) or ``"fixed"`` (one level).
        seed: the training seed.
        alpha: the fixed run's CVaR level (``None`` for a conditioned run).
        cell: the run as a cell of :mod:`torchrl_udac.sweep`, which runs it.
    """

    side: str
    seed: int
    alpha: float | None
    cell: Cell

    @property
    def output_dir(self) -> Path:
        return self.cell.output_dir

    def evaluation_file(self, alpha: float) -> Path:
        """Where the run's evaluation at ``alpha`` lies: a fixed run's own final evaluation, a
        conditioned run's ``evaluation-risk-<alpha>``."""
        if self.side == "fixed":
            return self.cell.results_file
        return self.output_dir / f"evaluation-risk-{alpha:g}" / "results.json"

    def evaluated(self, alpha: float) -> bool:
        """Whether the finished run has an evaluation at ``alpha`` of its current checkpoint (a
        conditioned run's evaluation older than its checkpoint is of a run since redone)."""
        path = self.evaluation_file(alpha)
        if not (self.cell.done and path.is_file()):
            return False
        return self.side == "fixed" or path.stat().st_mtime >= self.cell.checkpoint.stat().st_mtime


_floats = comma_list(float)  # an empty string: an empty list
_ints = comma_list(int, "integers")


def alpha_label(alpha: float) -> str:
    """A folder-safe label of a level.

    Examples:
        >>> alpha_label(0.05), alpha_label(1.0)
        ('0.05', '1')
    """
    return f"{alpha:g}"


def check_args(args: argparse.Namespace) -> None:
    """Refuses a bad grid before any run, saying what to change.

    Examples:
        >>> args = build_parser().parse_args(["--alphas", "0.01,0.5", "--range", "0.05,1"])
        >>> check_args(args)
        Traceback (most recent call last):
        ...
        SystemExit: --alphas 0.01 lie outside --range [0.05, 1]: the conditioned model is only evaluated inside its range; widen --range or drop them.
    """
    if not args.seeds:
        raise SystemExit("--seeds is empty: give at least one training seed, e.g. --seeds 0,1,2.")
    if len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
        raise SystemExit(f"--seeds must be distinct non-negative integers, got {args.seeds}.")
    if not args.alphas:
        raise SystemExit("--alphas is empty: give the CVaR levels, e.g. --alphas 0.1,0.5,1.")
    if len(args.range) != 2 or not 0 < args.range[0] < args.range[1] <= 1:
        raise SystemExit(
            f"--range must be two levels lo,hi with 0 < lo < hi <= 1, got {args.range}."
        )
    if len(set(args.alphas)) != len(args.alphas):
        raise SystemExit(f"--alphas has repeated levels: {args.alphas}.")
    low, high = args.range
    outside = [a for a in args.alphas if not low <= a <= high]
    if outside:
        raise SystemExit(
            f"--alphas {', '.join(map(alpha_label, outside))} lie outside --range "
            f"[{low:g}, {high:g}]: the conditioned model is only evaluated inside its range; "
            "widen --range or drop them."
        )
    if args.steps is not None and args.steps < 1:
        raise SystemExit(f"--steps must be positive, got {args.steps}.")
    check_grid_run_flags(args)
    given = [
        flag
        for token in shlex.split(args.train_args)
        for flag in MANAGED
        if token == flag or token.startswith(flag + "=")
    ]
    if given:
        raise SystemExit(
            f"--train-args may not set {', '.join(given)}: the script sets them on every run "
            "(use --seeds, --alphas, --range and --steps)."
        )


def plan_runs(args: argparse.Namespace) -> list[Run]:
    """The runs of the grid: per seed, the conditioned model, then each fixed level."""
    out = Path(args.output)
    common = ["--steps", str(args.steps)] if args.steps is not None else []
    if args.threads:
        common += ["--threads", str(args.threads)]
    common += ["--no-progress", *shlex.split(args.train_args)]
    low, high = args.range
    runs = []
    for seed in args.seeds:
        jobs: list[tuple[str, float | None, Path, dict[str, Any]]] = [
            ("conditioned", None, out / "conditioned" / f"seed{seed}", {"alpha": [low, high]})
        ]
        for alpha in args.alphas:
            folder = out / "fixed" / f"alpha{alpha_label(alpha)}" / f"seed{seed}"
            jobs.append(("fixed", alpha, folder, {"alpha": float(alpha)}))
        for side, alpha, folder, params in jobs:
            argv = ["train", "--method", "udac", "--seed", str(seed), "--distortion", "cvar",
                    "--distortion-params", json.dumps(params), *common,
                    "--output-dir", str(folder)]  # fmt: skip
            values = {"side": side, "seed": seed, "alpha": alpha}
            runs.append(Run(side, seed, alpha, Cell(folder, tuple(argv), values)))
    return runs


def evaluate_conditioned(
    runs: Sequence[Run], alphas: Sequence[float], *, threads: int | None = None
) -> int:
    """Evaluates each finished conditioned run at every level of ``alphas`` (its run's episodes
    and evaluation seed), keeping an evaluation newer than the checkpoint; returns how many
    evaluations ran."""
    from torchrl_udac.trainers.reload import report_checkpoint

    count = 0
    for run in runs:
        if run.side != "conditioned" or not run.cell.done:
            continue
        for alpha in alphas:
            path = run.evaluation_file(alpha)
            if run.evaluated(alpha):
                print(f"kept {path.parent}", flush=True)
                continue
            print(f"evaluating {run.cell.checkpoint} at alpha = {alpha:g}", flush=True)
            report_checkpoint(run.cell.checkpoint, risk_level=alpha, threads=threads, plots=False)
            count += 1
    return count


def level_metrics(returns: Sequence[float], alpha: float) -> dict[str, float]:
    """CVaR_alpha and the mean of one evaluation's returns.

    Examples:
        >>> level_metrics([4.0, 1.0, 3.0, 2.0], 0.5)
        {'cvar': 1.5, 'mean': 2.5}
    """
    return {"cvar": cvar(returns, alpha), "mean": float(np.mean(returns))}


def _spread(values: Sequence[float]) -> dict[str, float]:
    stat = mean_std(values)
    return {"mean": stat.mean, "std": stat.std, "min": min(values), "max": max(values),
            "n": stat.n}  # fmt: skip


def summarise(runs: Sequence[Run], alphas: Sequence[float]) -> dict[str, Any]:
    """Per level, each side's per-seed CVaR_alpha and mean, their spread over seeds and whether
    the conditioned mean lies in the fixed seeds' [min, max]; then each side's training time."""
    levels = []
    for alpha in alphas:
        level: dict[str, Any] = {"alpha": alpha}
        for side in ("fixed", "conditioned"):
            per_seed = {}
            for run in runs:
                if run.side != side or (side == "fixed" and run.alpha != alpha):
                    continue
                if run.evaluated(alpha):
                    returns = json.loads(run.evaluation_file(alpha).read_text())["returns"]
                    per_seed[run.seed] = level_metrics(returns, alpha)
            level[side] = {"seeds": per_seed}
            if per_seed:
                for key in METRICS:
                    level[side][key] = _spread([m[key] for m in per_seed.values()])
        if "cvar" in level["fixed"] and "cvar" in level["conditioned"]:
            level["within"] = {
                key: level["fixed"][key]["min"]
                <= level["conditioned"][key]["mean"]
                <= level["fixed"][key]["max"]
                for key in METRICS
            }
        levels.append(level)
    cost = {}
    for side in ("fixed", "conditioned"):
        times = [
            json.loads(run.cell.results_file.read_text())["train_wall_time_s"]
            for run in runs
            if run.side == side and run.cell.done
        ]
        cost[side] = {"runs": len(times), "train_wall_time_s": float(sum(times))}
    fixed_s = cost["fixed"]["train_wall_time_s"]
    cost["ratio"] = cost["conditioned"]["train_wall_time_s"] / fixed_s if fixed_s > 0 else None
    return {"levels": levels, "cost": cost}


def _number(value: float) -> str:
    text = f"{value:.{DECIMALS}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _cell(stat: dict[str, float]) -> str:
    """``mean (std)`` over several seeds, the value alone for one."""
    if stat["n"] == 1:
        return _number(stat["mean"])
    return f"{_number(stat['mean'])} ({_number(stat['std'])})"


def build_report(args: argparse.Namespace, runs: Sequence[Run], summary: dict[str, Any]) -> str:
    """The Markdown report: a table per level, then the training cost of each side."""
    low, high = args.range
    lines = [
        "# One risk-conditioned model against a model per CVaR level (Risky PointMass)",
        "",
        f"Training seeds {', '.join(map(str, args.seeds))}; the conditioned model trained on CVaR "
        f"alpha in [{low:g}, {high:g}], the fixed models at alpha "
        f"{', '.join(map(alpha_label, args.alphas))}, each run "
        f"{'the default number of' if args.steps is None else args.steps} gradient steps. "
        "CVaR_alpha is the mean of the floor(alpha * M) lowest of the M evaluation returns (at "
        "least one); the fixed models are read from their own final evaluation, the "
        "conditioned model is evaluated at each level with the same episodes and evaluation "
        "seed. Cells are mean (std) over seeds (the value alone for one seed).",
        "",
    ]
    for level in summary["levels"]:
        alpha, fixed, cond = level["alpha"], level["fixed"], level["conditioned"]
        lines += [
            f"## alpha = {alpha:g}",
            "",
            f"Seeds: fixed {', '.join(map(str, fixed['seeds'])) or 'none'}; conditioned "
            f"{', '.join(map(str, cond['seeds'])) or 'none'}.",
            "",
            "| metric | fixed: mean (std) | fixed: [min, max] | conditioned: mean (std) "
            "| conditioned in fixed [min, max] |",
            "|---|---|---|---|---|",
        ]
        for key, name in (("cvar", f"CVaR_{alpha:g}"), ("mean", "mean")):
            f_cell = _cell(fixed[key]) if key in fixed else "-"
            span = (
                f"[{_number(fixed[key]['min'])}, {_number(fixed[key]['max'])}]"
                if key in fixed
                else "-"
            )
            c_cell = _cell(cond[key]) if key in cond else "-"
            inside = ("yes" if level["within"][key] else "no") if "within" in level else "-"
            lines.append(f"| {name} | {f_cell} | {span} | {c_cell} | {inside} |")
        lines.append("")
    cost = summary["cost"]
    ratio = cost["ratio"]
    lines += [
        "## Training cost",
        "",
        "| side | finished runs | total training wall time (s) |",
        "|---|---|---|",
        f"| fixed | {cost['fixed']['runs']} | {cost['fixed']['train_wall_time_s']:.1f} |",
        f"| conditioned | {cost['conditioned']['runs']} | "
        f"{cost['conditioned']['train_wall_time_s']:.1f} |",
        "",
        f"Ratio conditioned / fixed: {'-' if ratio is None else f'{ratio:.3f}'} (a run that "
        "resumed counts the time of its last attempt only).",
        "",
    ]
    missing = [run for run in runs if not run.cell.done]
    if missing:
        lines += [f"Missing runs (not finished, not in the tables): {len(missing)}.", ""]
    return "\n".join(lines) + "\n"


def plot_levels(summary: dict[str, Any], path: Path) -> bool:
    """CVaR_alpha and the mean return against alpha: each fixed seed as a point with the mean
    over seeds as a line, the conditioned model's mean over seeds with its band (min to max of
    its seeds). Returns whether the figure was written (``False`` without matplotlib)."""
    if not plotting_available(notice=False):
        print(f"matplotlib is not installed: {path.name} skipped.")
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, key, label in zip(axes, METRICS, ("CVaR_alpha of the return", "mean return")):
        for side, color in (("fixed", "tab:blue"), ("conditioned", "tab:orange")):
            levels = [lv for lv in summary["levels"] if key in lv[side]]
            if not levels:
                continue
            x = np.array([lv["alpha"] for lv in levels])
            mean = np.array([lv[side][key]["mean"] for lv in levels])
            name = "one model per level" if side == "fixed" else "one risk-conditioned model"
            ax.plot(x, mean, marker="o", color=color, label=f"{name}: mean over seeds")
            if side == "fixed":
                dots = [(lv["alpha"], m[key]) for lv in levels for m in lv[side]["seeds"].values()]
                ax.scatter(*zip(*dots), s=12, color=color, alpha=0.6, label="one fixed run (seed)")
            else:
                low = [lv[side][key]["min"] for lv in levels]
                high = [lv[side][key]["max"] for lv in levels]
                ax.fill_between(x, low, high, color=color, alpha=0.25, label="its seeds' range")
        ax.set_xscale("log")
        alphas = [lv["alpha"] for lv in summary["levels"]]
        ax.set_xticks(alphas, [alpha_label(a) for a in alphas])
        ax.minorticks_off()
        ax.set_xlabel("alpha")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    fig.suptitle("Risky PointMass: CVaR_alpha and mean return against alpha")
    fig.tight_layout()
    save_pyplot_figure(fig, path, dpi=120)
    return True


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="runs/risk-levels", help="root of the run folders")
    parser.add_argument("--seeds", type=_ints, default=[0, 1, 2])
    parser.add_argument("--alphas", type=_floats, default=[0.05, 0.1, 0.25, 0.5, 1.0])
    parser.add_argument(
        "--range", type=_floats, default=[0.05, 1.0], help="the conditioned model's lo,hi"
    )
    parser.add_argument("--steps", type=int, default=None, help="(default: udac train's)")
    add_grid_run_flags(parser, report_help="train and evaluate nothing; write the report")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_args(args)
    runs = plan_runs(args)
    if args.dry_run:
        print_plan([run.cell for run in runs], force=args.force, noun="runs")
        return 0
    if not args.report_only:
        cells = [run.cell for run in runs]
        todo = sum(args.force or not cell.done for cell in cells)
        failures = run_cells(
            cells,
            force=args.force,
            in_process=args.in_process,
            cpus_per_run=max(args.threads, 1),
            address=args.address,
            num_cpus=args.num_cpus,
        )
        evaluate_conditioned(runs, args.alphas, threads=args.threads or None)
        if failures:
            where = "" if args.in_process else "; see their train.log"
            raise RuntimeError(f"{len(failures)} of {todo} runs failed{where}.")
    out = Path(args.output)
    summary = summarise(runs, args.alphas)
    record = {"range": args.range, "alphas": args.alphas, "seeds": args.seeds,
              "steps": args.steps, **summary}  # fmt: skip
    text = build_report(args, runs, summary)
    if plot_levels(summary, out / "risk_levels.png"):
        text += "\n![CVaR_alpha and mean return against alpha](risk_levels.png)\n"
    atomic_write_text(out / "risk_levels.md", text, parents=True)
    atomic_write_text(out / "risk_levels.json", json.dumps(record, indent=1), parents=True)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
