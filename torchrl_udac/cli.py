"""The ``udac`` command line: build datasets, train, evaluate and report.

* ``udac collect <recipe>``: build a dataset recipe (see :data:`torchrl_udac.data.RECIPES`).
* ``udac train``: the default job is Risky PointMass end to end: load the dataset build that
  ships with the package (:mod:`torchrl_udac.data.shipped`; other recipes, seeds and budgets are
  built if they are not cached), train UDAC (or, with ``--method``, one of its ablations ``udac-neutral`` and
  ``udac-noguidance`` or one of TorchRL's ``iql``, ``cql``, ``td3bc``), evaluate 100 episodes, print the risk table (mean, median, CVaR_0.1,
  violations, duration) and write the figures (trajectories, return histogram, learning
  curves) and ``results.json`` into ``--output-dir``. Every field of :class:`TrainConfig` is a
  flag (``--steps``, ``--seed``, ``--lam``, ``--distortion``, ``--device``, ...).
* ``udac evaluate --checkpoint FILE``: evaluate a checkpoint written by ``udac train``.
* ``udac report RUN_DIR ...``: the risk table (mean (std) over runs of the same method) and the
  learning curves of finished runs.
* ``udac sweep``: a grid of ``udac train`` runs on Ray, and its risk table (see
  :mod:`torchrl_udac.sweep`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

from torchrl_udac.evaluation.report import report_runs
from torchrl_udac.flags import add_dataclass_flags, optional
from torchrl_udac.trainers.config import DEFAULT_STEPS, RESUMABLE_SETTINGS, TrainConfig
from torchrl_udac.trainers.config_flags import CONFIG_FLAG_CHOICES, CONFIG_FLAG_HELP
from torchrl_udac.trainers.presets import (
    DEFAULT_PRESET,
    PRESETS,
    preset_values,
)
from torchrl_udac.trainers.reload import (
    evaluate_checkpoint,
    evaluation_env,
    load_trained,
    report_checkpoint,
)
from torchrl_udac.trainers.run import _make_logger, run_training
from torchrl_udac.trainers.run_data import _recipe_env
from torchrl_udac.trainers.threads import torch_threads
from torchrl_udac.trainers.validation import _CRITIC_REDUCTIONS, _DATASET_SOURCES, _ESTIMATORS

__all__ = [
    "DEFAULT_STEPS",
    "RESUMABLE_SETTINGS",
    "TrainConfig",
    "build_parser",
    "evaluate_checkpoint",
    "evaluation_env",
    "load_trained",
    "main",
    "train_config",
]

# The library's names that this module offered before it only parsed and dispatched.
_REEXPORTED = (
    _CRITIC_REDUCTIONS,
    _DATASET_SOURCES,
    _ESTIMATORS,
    _make_logger,
    _recipe_env,
    torch_threads,
)


def _add_config_flags(parser: argparse.ArgumentParser, preset: str | None, method: str) -> None:
    add_dataclass_flags(
        parser,
        TrainConfig,
        choices=CONFIG_FLAG_CHOICES,
        help=CONFIG_FLAG_HELP,
        defaults={"preset": preset, **preset_values(preset, method)},
    )


def _named_preset(argv: Sequence[str]) -> tuple[str | None, str]:
    """The preset and the method a ``udac train`` command line names: the defaults of its
    other flags depend on them. A name the parser refuses gives the default here."""
    from torchrl_udac.baselines import canonical_method

    if not argv or argv[0] != "train":
        return DEFAULT_PRESET, TrainConfig.method
    first = argparse.ArgumentParser(add_help=False)
    first.add_argument("--preset", default=DEFAULT_PRESET)
    first.add_argument("--method", default=TrainConfig.method)
    named, _ = first.parse_known_args(list(argv[1:]))
    preset = optional(str)(named.preset)
    if preset is not None and preset not in PRESETS:
        preset = DEFAULT_PRESET
    try:
        method = canonical_method(named.method)
    except ValueError:  # refused by the config's validation, with the list of methods
        method = TrainConfig.method
    return preset, method


def train_config(argv: Sequence[str]) -> TrainConfig:
    """The :class:`TrainConfig` of a ``udac train`` command line (``argv`` from ``"train"`` on):
    its preset's settings, then the flags it gives.

    Examples:
        >>> train_config(["train", "--preset", "published", "--steps", "5"]).steps
        5
        >>> train_config(["train", "--preset", "published"]).lam
        0.25
        >>> train_config(["train"]).n_step, train_config(["train", "--method", "iql"]).n_step
        (10, 1)
    """
    args = build_parser(*_named_preset(argv)).parse_args(list(argv))
    return TrainConfig(**{f.name: getattr(args, f.name) for f in fields(TrainConfig)})


def build_parser(
    preset: str | None = DEFAULT_PRESET, method: str = TrainConfig.method
) -> argparse.ArgumentParser:
    """The ``udac`` argument parser; the defaults of ``udac train``'s flags are those of
    ``preset`` for ``method`` (see :mod:`torchrl_udac.trainers.presets`).

    Examples:
        >>> args = build_parser().parse_args(["train", "--steps", "5", "--clip-grad-norm", "none"])
        >>> args.steps, args.clip_grad_norm, args.lam
        (5, None, 1.0)
        >>> build_parser("published").parse_args(["train"]).lam
        0.25
        >>> build_parser(None).parse_args(["train"]).steps  # --preset none: TrainConfig's
        2000
    """
    parser = argparse.ArgumentParser(prog="udac", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    collect = sub.add_parser("collect", help="build a dataset recipe")
    collect.add_argument("recipe", help="a recipe name (e.g. riskypointmass)")
    collect.add_argument("--seed", type=int, default=0)
    collect.add_argument("--budget", type=optional(int), default=None)
    collect.add_argument("--datasets-root", default=None)
    collect.add_argument("--force", action="store_true", help="rebuild a stored dataset")

    train = sub.add_parser("train", help="train UDAC, evaluate, write tables and figures")
    _add_config_flags(train, preset, method)

    evaluate = sub.add_parser("evaluate", help="evaluate a checkpoint of `udac train`")
    evaluate.add_argument("--checkpoint", required=True)
    evaluate.add_argument(
        "--episodes", type=int, default=None, help="default: the run's --eval-episodes"
    )
    evaluate.add_argument("--seed", type=int, default=None, help="default: the run's eval seed")
    evaluate.add_argument("--output-dir", default=None, help="default: <run>/evaluation")
    evaluate.add_argument("--device", default="cpu")
    evaluate.add_argument(
        "--threads",
        type=optional(int),
        default=None,
        help="torch threads (default: the run's --threads, so that on the machine that trained "
        "it the run's final evaluation repeats exactly)",
    )
    evaluate.add_argument("--guidance-scale", type=optional(float), default=None)
    evaluate.add_argument(
        "--action-candidates",
        type=int,
        default=None,
        help="actions the policy chooses from, by the critic's distorted value (default: the "
        "run's --action-candidates)",
    )
    evaluate.add_argument(
        "--risk-level",
        type=float,
        default=None,
        help="the level (e.g. CVaR alpha) a risk-conditioned model acts at, within the range "
        "it was trained on (default: the range's default level; output in "
        "<run>/evaluation-risk-<level>)",
    )
    evaluate.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True)
    evaluate.add_argument(
        "--stochastic",
        action="store_true",
        help="evaluate under TorchRL's RANDOM exploration (UDAC: sampled behaviour actions) "
        "instead of the deterministic policy",
    )

    report = sub.add_parser("report", help="tables and figures from finished runs")
    report.add_argument("runs", nargs="+", help="run directories of `udac train`")
    report.add_argument("--output-dir", default=None, help="where to write the report")
    report.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True)

    from torchrl_udac.sweep import add_sweep_parser

    add_sweep_parser(sub)
    return parser


def _collect(args: argparse.Namespace) -> int:
    from torchrl_udac.data import build_dataset, dataset_digest
    from torchrl_udac.data.provenance import provenance_lines
    from torchrl_udac.data.shipped import shipped_comparison

    dataset_id = build_dataset(
        args.recipe, seed=args.seed, budget=args.budget, root=args.datasets_root, force=args.force
    )
    for line in provenance_lines(dataset_id, args.datasets_root):
        print(line, file=sys.stderr)
    digest = dataset_digest(dataset_id, args.datasets_root)
    shipped = shipped_comparison(args.recipe, seed=args.seed, budget=args.budget, digest=digest)
    if shipped is not None:
        print(shipped, file=sys.stderr)
    print(dataset_id)
    return 0


def _evaluate(args: argparse.Namespace) -> dict[str, Any]:
    return report_checkpoint(
        args.checkpoint,
        episodes=args.episodes,
        seed=args.seed,
        output_dir=args.output_dir,
        device=args.device,
        threads=args.threads,
        guidance_scale=args.guidance_scale,
        action_candidates=args.action_candidates,
        risk_level=args.risk_level,
        plots=args.plots,
        stochastic=args.stochastic,
    )


def _report(args: argparse.Namespace) -> str:
    return report_runs(args.runs, args.output_dir, args.plots)


def _train(config: TrainConfig) -> dict[str, Any]:
    return run_training(config)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``udac`` console script; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(*_named_preset(argv))
    args = parser.parse_args(argv)
    if args.command == "collect":
        from torchrl_udac.trainers.run import terminate_cleanly

        with terminate_cleanly():
            return _collect(args)
    if args.command == "train":
        values = {f.name: getattr(args, f.name) for f in fields(TrainConfig)}
        preset = "none (the library's defaults)" if args.preset is None else args.preset
        print(f"[train] preset {preset} (`udac train --help` lists it)", file=sys.stderr)
        _train(TrainConfig(**values))
        return 0
    if args.command == "evaluate":
        _evaluate(args)
        return 0
    if args.command == "sweep":
        from torchrl_udac.sweep import run_sweep

        return run_sweep(args)
    _report(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
