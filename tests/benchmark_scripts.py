"""Imports a script of ``benchmarks/`` as a module, for the tests of its functions, and trains the
tiny ``udac train`` runs whose checkpoints those scripts read."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def tiny_checkpoint(datasets_root: str, output_dir: Path, *flags: str) -> str:
    """Trains a tiny ``udac train`` run (``tests.test_cli.TINY``, figures off) on the tiny dataset
    into ``output_dir``, with ``flags`` added; returns its checkpoint's path."""
    from tests.test_cli import TINY
    from torchrl_udac.cli import main

    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(output_dir)]
    assert main([*argv, "--no-plots", *flags]) == 0
    return str(Path(output_dir) / "checkpoint.pt")


@contextmanager
def imported_benchmark(name: str) -> Iterator[ModuleType]:
    """``benchmarks/<name>.py`` as the module ``name`` for the duration of the block (registered in
    ``sys.modules`` meanwhile: a script's dataclasses look their module up there)."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(name, None)
