"""The grid of ``udac sweep``: its axes from a file or flags, and its cells, each one ``udac
train`` command into its own folder, checked before any runs (see :mod:`torchrl_udac.sweep`)."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import re
import shlex
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

__all__ = [
    "ALIASES",
    "MANAGED",
    "Cell",
    "check_cells",
    "grid_axes",
    "load_grid_file",
    "plan_cells",
    "print_plan",
]

#: Plural names a grid may use for the three usual axes, and the ``udac train`` field of each.
ALIASES = {"methods": "method", "seeds": "seed", "datasets": "dataset_id"}
#: ``udac train`` fields a grid may not set: the sweep manages each run's folder itself.
MANAGED = ("output_dir", "resume", "overwrite")


def _train_fields() -> dict[str, str]:
    """The ``udac train`` settings a grid may set, and the type of each."""
    from torchrl_udac.trainers import TrainConfig

    return {f.name: str(f.type) for f in fields(TrainConfig) if f.name not in MANAGED}


def _field_name(key: str) -> str:
    name = key.strip().lstrip("-").replace("-", "_")
    return ALIASES.get(name, name)


def _flag_value(name: str, value: Any, kind: str) -> str | bool | None:
    """A grid value as ``udac train`` reads it: text, or ``True``/``False`` for a boolean flag."""
    if kind == "bool":
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("true", "yes", "1", "on"):
            return True
        if text in ("false", "no", "0", "off"):
            return False
        raise ValueError(f"{name} is a boolean flag; got {value!r} (use true or false).")
    if value is None:
        return None
    return repr(value) if isinstance(value, float) else str(value)


def grid_axes(
    grid: Mapping[str, Any],
) -> tuple[dict[str, list[str | bool | None]], dict[str, str | bool | None]]:
    """Splits a grid into its axes (fields with a list of values) and its fixed settings.

    Keys are ``udac train`` fields or flags (``lam``, ``--batch-size``, ``batch_size``), or the
    plurals ``methods``, ``seeds`` and ``datasets``. Methods (default ``["udac"]``) and seeds
    (default ``[0]``) are always axes; the axes are ordered method, dataset, the others as given,
    seed last. Values become the text ``udac train`` parses (booleans stay booleans).

    Examples:
        >>> axes, fixed = grid_axes({"seeds": [0, 1], "lam": [0.1, 0.25], "steps": 100})
        >>> axes
        {'method': ['udac'], 'lam': ['0.1', '0.25'], 'seed': ['0', '1']}
        >>> fixed
        {'steps': '100'}
    """
    known = _train_fields()
    axes: dict[str, list[Any]] = {}
    fixed: dict[str, Any] = {}
    for key, value in grid.items():
        name = _field_name(key)
        if name in MANAGED:
            raise ValueError(
                f"The grid sets {key!r}, which the sweep manages itself (each cell has its own "
                "folder under --output, kept or resumed); remove it."
            )
        if name not in known:
            raise ValueError(
                f"The grid sets {key!r}, which is not a `udac train` flag; known: "
                f"{', '.join(sorted(known))} (and methods, seeds, datasets)."
            )
        if name in axes or name in fixed:
            raise ValueError(f"The grid sets {name!r} twice (as {key!r} and another spelling).")
        kind = known[name].replace(" ", "")
        if isinstance(value, (list, tuple)):
            if not value:
                raise ValueError(f"The grid's {key!r} is an empty list; give at least one value.")
            values = [_flag_value(name, v, kind) for v in value]
            if len(set(values)) != len(values):
                raise ValueError(f"The grid's {key!r} repeats a value: {list(value)}.")
            axes[name] = values
        else:
            fixed[name] = _flag_value(name, value, kind)
    for name, default in (("method", "udac"), ("seed", "0")):
        if name not in axes:
            axes[name] = [fixed.pop(name, default)]
    if "method" in axes:
        from torchrl_udac.baselines import canonical_method

        axes["method"] = [canonical_method(str(m)) for m in axes["method"]]
    order = [
        "method",
        "dataset_id",
        *[k for k in axes if k not in ("method", "dataset_id", "seed")],
    ]
    ordered = {k: axes[k] for k in order if k in axes}
    ordered["seed"] = axes["seed"]
    return ordered, fixed


def load_grid_file(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a grid file: TOML (``.toml``) or JSON (``.json``), one table of ``udac train``
    fields (see :func:`grid_axes`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No grid file {path}.")
    suffix = path.suffix.lower()
    if suffix == ".toml":
        try:
            import tomllib
        except ImportError:  # Python 3.10
            raise ImportError(
                f"Reading {path} needs Python 3.11's tomllib; write the grid as JSON instead."
            ) from None
        grid = tomllib.loads(path.read_text(encoding="utf-8"))
    elif suffix == ".json":
        grid = json.loads(path.read_text(encoding="utf-8"))
    else:
        raise ValueError(f"Cannot tell the format of the grid file {path}: use .toml or .json.")
    if not isinstance(grid, dict):
        raise ValueError(f"The grid file {path} must hold one table (a JSON object).")
    return grid


def _flags(settings: Mapping[str, str | bool | None]) -> list[str]:
    out: list[str] = []
    for name, value in settings.items():
        flag = name.replace("_", "-")
        if isinstance(value, bool):
            out.append(f"--{flag}" if value else f"--no-{flag}")
        else:
            out += [f"--{flag}", "none" if value is None else value]
    return out


def _folder_part(name: str, value: str | bool | None) -> str:
    text = {"method": "{v}", "dataset_id": "{v}", "seed": "seed{v}"}.get(name, f"{name}={{v}}")
    return re.sub(r"[^A-Za-z0-9._=+-]", "-", text.format(v=value))


@dataclass(frozen=True)
class Cell:
    """One ``udac train`` of a grid.

    Attributes:
        output_dir: the run's folder (its ``--output-dir``).
        argv: the arguments after ``udac`` (``train ...``).
        values: the cell's value on each axis of its grid (``{"method": "udac", "seed": "0"}``).
    """

    output_dir: Path
    argv: tuple[str, ...]
    values: Mapping[str, Any] = field(default_factory=dict)

    @property
    def command(self) -> str:
        """The shell command of the run."""
        return shlex.join(["udac", *self.argv])

    @property
    def log_file(self) -> Path:
        return self.output_dir / "train.log"

    @property
    def results_file(self) -> Path:
        return self.output_dir / "results.json"

    @property
    def checkpoint(self) -> Path:
        return self.output_dir / "checkpoint.pt"

    @property
    def done(self) -> bool:
        """Whether the run has finished (its folder holds a ``results.json``)."""
        return self.results_file.is_file()

    def resume_step(self, *, force: bool = False) -> int | None:
        """The step an unfinished run continues from: that of the checkpoint an interrupted
        attempt left (``None``: no checkpoint, a finished run, or ``force``, which starts over)."""
        if force or self.done or not self.checkpoint.is_file():
            return None
        from torchrl_udac.trainers import load_checkpoint

        return int(load_checkpoint(self.checkpoint)["step"])

    def planned(self, *, force: bool = False) -> str:
        """The command the run starts with: ``--resume`` when it continues a checkpoint."""
        step = self.resume_step(force=force)
        return self.command if step is None else f"{self.command} --resume  # from step {step}"


def print_plan(cells: Sequence[Cell], *, force: bool = False, noun: str = "cells") -> None:
    """A dry run: each cell's :meth:`Cell.planned` command (``# kept <folder>`` for a finished
    one, unless ``force`` starts it over) on stdout, then ``# <count> <noun>`` on stderr."""
    for cell in cells:
        print(f"# kept {cell.output_dir}" if cell.done and not force else cell.planned(force=force))
    print(f"# {len(cells)} {noun}", file=sys.stderr)


def plan_cells(
    axes: Mapping[str, Sequence[Any]],
    fixed: Mapping[str, Any],
    output: str | os.PathLike,
    *,
    train_args: Sequence[str] = (),
) -> list[Cell]:
    """The cells of a grid (every combination of the axes' values, seeds innermost), each with
    its folder under ``output`` and its ``udac train`` arguments: ``fixed``, then ``train_args``
    (more flags, as text), then the cell's values, then its ``--output-dir``.

    Examples:
        >>> axes, fixed = grid_axes({"methods": ["udac", "iql"], "seeds": [0, 1], "steps": 5})
        >>> cells = plan_cells(axes, fixed, "runs/grid")
        >>> [str(c.output_dir) for c in cells][:2], cells[0].command
        (['runs/grid/udac/seed0', 'runs/grid/udac/seed1'], 'udac train --steps 5 --method udac --seed 0 --output-dir runs/grid/udac/seed0')
    """
    cells = []
    names = list(axes)
    for combination in itertools.product(*(axes[n] for n in names)):
        values = dict(zip(names, combination))
        folder = Path(output).joinpath(*(_folder_part(n, v) for n, v in values.items()))
        argv = ["train", *_flags(fixed), *train_args, *_flags(values), "--output-dir", str(folder)]
        cells.append(Cell(folder, tuple(argv), values))
    folders = [c.output_dir for c in cells]
    if len(set(folders)) != len(folders):
        raise ValueError("Two cells of the grid map to the same folder; give distinct values.")
    return cells


def check_cells(cells: Sequence[Cell]) -> None:
    """Parses and validates every cell's ``udac train`` arguments (as ``udac train`` does before
    any work), so that a wrong flag or value is refused before the grid starts."""
    from torchrl_udac.cli import train_config

    for cell in cells:
        try:
            with contextlib.redirect_stderr(sys.stdout):
                config = train_config(cell.argv)
        except SystemExit:
            raise ValueError(f"`{cell.command}` is refused by `udac train` (above).") from None
        try:
            config.validate()
        except ValueError as err:
            raise ValueError(f"`{cell.command}`: {err}") from None
