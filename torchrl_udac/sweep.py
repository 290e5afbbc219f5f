"""``udac sweep``: a grid of ``udac train`` runs, each cell a Ray task, and the grid's report.

A grid is methods x datasets x any ``udac train`` flag with a list of values x seeds, given as a
small TOML or JSON file, as flags, or both (flags win)::

    # grid.toml
    methods = ["udac", "iql"]
    seeds = [0, 1, 2, 3, 4]
    lam = [0.1, 0.25]          # any field of TrainConfig: a list is an axis of the grid ...
    steps = 10000              # ... and a single value is passed to every run

    udac sweep grid.toml --output runs/grid
    udac sweep --methods udac,iql --seeds 0,1,2 --set lam=0.1,0.25 --train-args "--steps 10000"

Each cell is one ``udac train`` (:func:`torchrl_udac.cli.main`) into its own folder under
``--output`` (``<method>/[<dataset>/][<flag>=<value>/...]seed<seed>``), run as a Ray task that
declares ``--cpus-per-run`` CPUs and ``--gpus-per-run`` GPUs and trains on ``--threads`` torch
threads (default: its CPUs). Ray runs locally by default (``--num-cpus``: the CPUs it may use,
default all of them) and on a running cluster with ``--address`` (or ``RAY_ADDRESS``). A cell's
output goes to ``train.log`` in its folder, and ``run.json`` beside it records the command and
its wall time. A cell whose folder holds a ``results.json`` is kept (``--force`` redoes it); one
that an interrupted attempt left with a checkpoint continues from it (``udac train --resume``).
Every cell is checked before Ray starts (an unknown flag or value is refused before any run); a
cell that fails while running is reported and the others go on. At the end the command prints
the risk table of the finished cells, one row per method and setting, each cell mean (std) over
the seeds (the layout of ``udac report``), and writes it to ``<output>/report.md``.

Ray is an optional extra: ``pip install torchrl_udac[sweep]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import sys
import time
import traceback
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_udac._atomic import atomic_write_text
from torchrl_udac.sweep_grid import (  # noqa: F401  (MANAGED: offered here too)
    ALIASES,
    MANAGED,
    Cell,
    _field_name,
    check_cells,
    grid_axes,
    load_grid_file,
    plan_cells,
    print_plan,
)

__all__ = [
    "Cell",
    "add_grid_run_flags",
    "add_sweep_parser",
    "check_grid_run_flags",
    "grid_axes",
    "import_ray",
    "load_grid_file",
    "plan_cells",
    "print_plan",
    "ray_init_kwargs",
    "run_cell",
    "run_cells",
    "sweep_report",
]

#: How to get Ray, the optional extra of ``udac sweep``.
INSTALL_HINT = "pip install torchrl_udac[sweep]"
#: Columns of the report, as in ``udac report``.
COLUMNS = ["mean", "median", "cvar_0.1", "violations", "duration"]


def import_ray():
    """The ``ray`` module, or an ``ImportError`` that says how to install it."""
    try:
        import ray
    except ImportError as err:
        raise ImportError(
            f"`udac sweep` runs its cells on Ray, which is not installed: {INSTALL_HINT}"
        ) from err
    return ray


def ray_init_kwargs(address: str | None, num_cpus: int | None) -> dict[str, Any]:
    """The arguments of ``ray.init``: a running cluster at ``address`` (else ``$RAY_ADDRESS``), or
    a local Ray of ``num_cpus`` CPUs (``None``: all) without its dashboard. Task output stays in
    each cell's ``train.log``.

    Examples:
        >>> ray_init_kwargs("ray://head:10001", None)
        {'address': 'ray://head:10001', 'log_to_driver': False}
    """
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is not None:
        if num_cpus is not None:
            raise ValueError(
                "--num-cpus sizes a local Ray; a cluster (--address or RAY_ADDRESS) has its own "
                "CPUs. Pass one of them."
            )
        return {"address": address, "log_to_driver": False}
    return {"num_cpus": num_cpus, "include_dashboard": False, "log_to_driver": False}


# ------------------------------------------------------------------------------ execution
@contextlib.contextmanager
def _working_directory(path: str | None) -> Iterator[None]:
    """Runs the block in ``path`` when it exists here (a cell's relative paths then mean what
    they meant to the driver), and comes back afterwards."""
    before = os.getcwd()
    if path is not None and os.path.isdir(path):
        os.chdir(path)
    try:
        yield
    finally:
        os.chdir(before)


def run_cell(
    cell: Cell, *, force: bool = False, log: bool = True, extra: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Runs one cell: ``udac train`` into its folder, continuing a checkpoint an interrupted
    attempt left (``--resume``) or, with ``force`` or over a finished run, replacing it
    (``--overwrite``). With ``log`` its output goes to :attr:`Cell.log_file` (appended to when
    it resumes), else to this process's. Returns the record also written to ``run.json``: the
    command, its wall time in seconds, for a resumed run the step it resumed at, and ``extra``.

    Raises ``RuntimeError`` when the run fails (its log then ends with the traceback).
    """
    from torchrl_udac.cli import main

    step = cell.resume_step(force=force)
    argv = list(cell.argv)
    if step is not None:
        argv.append("--resume")
    elif cell.done or cell.checkpoint.is_file():
        argv.append("--overwrite")
    cell.output_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if log:
            handle = stack.enter_context(open(cell.log_file, "a" if step is not None else "w"))
            stack.enter_context(contextlib.redirect_stdout(handle))
            stack.enter_context(contextlib.redirect_stderr(handle))
        try:
            status = main(argv)
        except (Exception, SystemExit) as err:
            traceback.print_exc(file=sys.stderr)
            where = f"; its output is in {cell.log_file}" if log else ""
            raise RuntimeError(
                f"`{shlex.join(['udac', *argv])}` failed: {type(err).__name__}: {err}{where}"
            ) from None
    if status != 0:
        raise RuntimeError(f"`{shlex.join(['udac', *argv])}` exited with status {status}.")
    record: dict[str, Any] = {"command": cell.command, "wall_time_s": time.perf_counter() - start}
    if step is not None:
        record["resumed_at_step"] = step
    record.update(extra or {})
    atomic_write_text(cell.output_dir / "run.json", json.dumps(record, indent=1), parents=True)
    return record


def _ray_cell(cell: Cell, force: bool, cwd: str) -> dict[str, Any]:
    """A cell as a Ray task: in the driver's working directory where it exists; its record
    (``run.json``) names the resources Ray gave it and the node it ran on."""
    import ray

    context = ray.get_runtime_context()
    extra = {"ray_resources": context.get_assigned_resources(), "ray_node": context.get_node_id()}
    with _working_directory(cwd):
        return run_cell(cell, force=force, log=True, extra=extra)


def _run_in_process(
    todo: Sequence[tuple[int, Cell]], total: int, force: bool
) -> list[tuple[Cell, str]]:
    """Runs the numbered cells ``todo`` (of ``total``) one after the other in this process,
    printing their output; returns the failed ones, each with its error."""
    failures = []
    for index, cell in todo:
        print(f"[{index}/{total}] {cell.planned(force=force)}", flush=True)
        try:
            wall = run_cell(cell, force=force, log=False)["wall_time_s"]
            print(f"[{index}/{total}] {wall:.1f} s {cell.output_dir}", flush=True)
        except RuntimeError as err:
            print(f"[{index}/{total}] failed: {err}", flush=True)
            failures.append((cell, str(err)))
    return failures


def run_cells(
    cells: Sequence[Cell],
    *,
    force: bool = False,
    in_process: bool = False,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
    address: str | None = None,
    num_cpus: int | None = None,
) -> list[tuple[Cell, str]]:
    """Runs the unfinished cells and keeps the finished ones (``force`` redoes them).

    Each cell is a Ray task declaring ``cpus_per_run`` CPUs and ``gpus_per_run`` GPUs, on the
    Ray that is already initialised in this process, else on one started with
    :func:`ray_init_kwargs` (``address``, ``num_cpus``) and shut down at the end. With
    ``in_process`` the cells run one after the other in this process, printing their output,
    without Ray. Every cell to run is checked first (:func:`check_cells`). A failed cell is
    reported and the others go on.

    Returns the failed cells, each with its error.
    """
    todo = []
    for index, cell in enumerate(cells, 1):
        if cell.done and not force:
            print(f"[{index}/{len(cells)}] kept {cell.output_dir}", flush=True)
        else:
            todo.append((index, cell))
    if not todo:
        return []
    check_cells([cell for _, cell in todo])
    if in_process:
        return _run_in_process(todo, len(cells), force)
    failures: list[tuple[Cell, str]] = []
    if cpus_per_run <= 0 or gpus_per_run < 0:
        raise ValueError(
            f"--cpus-per-run must be positive and --gpus-per-run at least 0, got {cpus_per_run} "
            f"and {gpus_per_run}."
        )
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        ray.init(**ray_init_kwargs(address, num_cpus))
    try:
        task = ray.remote(_ray_cell).options(num_cpus=cpus_per_run, num_gpus=gpus_per_run)
        cwd = os.getcwd()
        pending = {}
        for index, cell in todo:
            print(f"[{index}/{len(cells)}] {cell.planned(force=force)} (output: {cell.log_file})")
            pending[task.remote(cell, force, cwd)] = (index, cell)
        sys.stdout.flush()
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            index, cell = pending.pop(ref)
            try:
                wall = ray.get(ref)["wall_time_s"]
                print(f"[{index}/{len(cells)}] {wall:.1f} s {cell.output_dir}", flush=True)
            except Exception as err:  # the task's error, or Ray's (a lost worker or node)
                cause = getattr(err, "cause", None) or err
                print(f"[{index}/{len(cells)}] failed: {cause}", flush=True)
                failures.append((cell, str(cause)))
    finally:
        if started:
            ray.shutdown()
    return failures


# -------------------------------------------------------------------------------- reports
def row_label(method: str, cell: Cell) -> str:
    """A report row's label: the run's method name and the cell's settings on the grid's other
    axes (not its method or seed).

    Examples:
        >>> row_label("UDAC", Cell(Path("x"), (), {"method": "udac", "lam": "0.5", "seed": "0"}))
        'UDAC (lam=0.5)'
    """
    settings = [f"{k}={v}" for k, v in cell.values.items() if k not in ("method", "seed")]
    return f"{method} ({', '.join(settings)})" if settings else method


def sweep_report(cells: Sequence[Cell], failures: Sequence[tuple[Cell, str]] = ()) -> str:
    """The Markdown report of a grid's finished cells: the risk table (one row per method and
    setting, mean (std) over its seeds, the value alone for one seed), the seeds of each row, and
    the cells that failed or have not finished."""
    from torchrl_udac.evaluation import results_table

    rows: dict[str, list[dict[str, float]]] = {}
    seeds: dict[str, list[str]] = {}
    for cell in cells:
        if cell.done:
            summary = json.loads(cell.results_file.read_text())
            label = row_label(summary["method"], cell)
            rows.setdefault(label, []).append(summary["metrics"])
            seeds.setdefault(label, []).append(str(cell.values.get("seed", "?")))
    lines = []
    if rows:
        lines += [results_table(rows, COLUMNS, decimals={"violations": 1}).to_markdown().rstrip()]
        per_row = "; ".join(f"{k} {len(v)} ({', '.join(v)})" for k, v in seeds.items())
        lines += ["", f"Seeds per row: {per_row}."]
    else:
        lines += ["No cell of the grid has finished."]
    failed = {cell.output_dir for cell, _ in failures}
    if failures:
        lines += ["", f"Failed cells ({len(failures)}):"]
        lines += [f"- {cell.output_dir}: see {cell.log_file}" for cell, _ in failures]
    missing = [c for c in cells if not c.done and c.output_dir not in failed]
    if missing:
        lines += ["", f"Cells not finished: {len(missing)}."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the command
def _list(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def _setting(text: str) -> tuple[str, list[str]]:
    key, sep, values = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected FLAG=V1,V2,..., got {text!r}")
    return key.strip(), _list(values)


def add_sweep_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Adds the ``sweep`` command to the ``udac`` sub-parsers."""
    parser = subparsers.add_parser(
        "sweep",
        help="a grid of `udac train` runs on Ray",
        description=(
            "Runs every cell of a grid (methods x datasets x flag values x seeds) as one "
            "`udac train` in its own Ray task and folder, keeps finished cells, and prints the "
            "risk table, mean (std) over seeds. A grid file is a TOML or JSON table of "
            "`udac train` fields: a list is an axis, a single value goes to every run."
        ),
    )
    parser.add_argument("grid", nargs="?", default=None, help="a grid file (.toml or .json)")
    parser.add_argument("--methods", type=_list, default=None, help="e.g. udac,iql")
    parser.add_argument("--seeds", type=_list, default=None, help="e.g. 0,1,2,3,4")
    parser.add_argument("--datasets", type=_list, default=None, help="dataset ids (--dataset-id)")
    parser.add_argument(
        "--set",
        type=_setting,
        action="append",
        default=[],
        metavar="FLAG=V1,V2",
        help="a `udac train` flag and its values (an axis of the grid); repeatable",
    )
    parser.add_argument("--train-args", default="", help="more `udac train` flags, one string")
    parser.add_argument("--output", default="runs/sweep", help="root of the cells' folders")
    parser.add_argument("--cpus-per-run", type=float, default=1.0, help="CPUs a cell declares")
    parser.add_argument("--gpus-per-run", type=float, default=0.0, help="GPUs a cell declares")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads per run (default: its CPUs)"
    )
    parser.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray")
    parser.add_argument("--address", default=None, help="a Ray cluster (default $RAY_ADDRESS)")
    parser.add_argument("--force", action="store_true", help="redo cells that have results")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    return parser


def sweep_cells(args: argparse.Namespace) -> list[Cell]:
    """The cells of ``udac sweep``'s arguments: the grid file, then the flags over it."""
    grid = load_grid_file(args.grid) if args.grid else {}
    for key, values in (("methods", args.methods), ("seeds", args.seeds)):
        if values is not None:
            grid = {k: v for k, v in grid.items() if _field_name(k) != ALIASES[key]}
            grid[key] = values
    if args.datasets is not None:
        grid = {k: v for k, v in grid.items() if _field_name(k) != "dataset_id"}
        grid["datasets"] = args.datasets
    for key, values in args.set:
        grid = {k: v for k, v in grid.items() if _field_name(k) != _field_name(key)}
        grid[key] = values
    axes, fixed = grid_axes(grid)
    if "threads" not in axes and "threads" not in fixed:
        fixed["threads"] = str(args.threads or max(int(args.cpus_per_run), 1))
    if args.gpus_per_run > 0 and "device" not in axes and "device" not in fixed:
        fixed["device"] = "cuda"
    return plan_cells(axes, fixed, args.output, train_args=shlex.split(args.train_args))


def run_sweep(args: argparse.Namespace) -> int:
    """``udac sweep``; returns the exit status (1 when a cell failed)."""
    cells = sweep_cells(args)
    if args.dry_run:
        print_plan(cells, force=args.force)
        return 0
    if any(not c.done or args.force for c in cells):
        try:
            import_ray()  # says how to get it before anything runs
        except ImportError as err:
            raise SystemExit(str(err)) from None
    failures = run_cells(
        cells,
        force=args.force,
        cpus_per_run=args.cpus_per_run,
        gpus_per_run=args.gpus_per_run,
        address=args.address,
        num_cpus=args.num_cpus,
    )
    text = sweep_report(cells, failures)
    atomic_write_text(Path(args.output) / "report.md", text, parents=True)
    print(text, end="")
    return 1 if failures else 0


def add_grid_run_flags(parser: argparse.ArgumentParser, *, report_help: str) -> None:
    """Adds the flags that run a grid script's cells (``benchmarks/pointmass_results.py``,
    ``benchmarks/risk_levels.py``): threads per run, where Ray runs, more ``udac train``
    flags, and the dry run, report-only, forced and in-process modes."""
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (0: leave)")
    parser.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray")
    parser.add_argument("--address", default=None, help="a Ray cluster (default $RAY_ADDRESS)")
    parser.add_argument("--train-args", default="", help="more `udac train` flags, one string")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    parser.add_argument("--report-only", action="store_true", help=report_help)
    parser.add_argument("--force", action="store_true", help="redo runs that have results")
    parser.add_argument(
        "--in-process", action="store_true", help="run in this process, one at a time, no Ray"
    )


def check_grid_run_flags(args: argparse.Namespace) -> None:
    """Refuses run flags of :func:`add_grid_run_flags` that contradict each other."""
    if args.in_process and (args.address or args.num_cpus):
        raise SystemExit("--address and --num-cpus size Ray; --in-process runs without it.")
