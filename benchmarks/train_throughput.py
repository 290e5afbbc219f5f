"""End-to-end training speed: ``udac train`` (UDAC) beside ``udac train --method td3bc``.

Runs the two trainings one after the other on the same Risky PointMass data, each in a fresh
process and its own run folder, with the periodic evaluation and the intermediate checkpoints
pushed past the run (``--eval-interval 0 --checkpoint-interval 0``) and a small final
evaluation, then prints each run's own updates per second (``results.json``:
``updates_per_second``, the gradient steps over the training loop's wall time: batch sampling,
the update, logging and the progress bar included) and their ratio. Every other flag is the
default of ``udac train`` (``--train-args`` adds more, to both runs).

Usage::

    python benchmarks/train_throughput.py [--steps 400] [--threads 2] [--output runs/bench-train]
        [--train-args "--datasets-root DIR"]

Machines are noisy: compare the ratio printed at the end, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

METHODS = ("udac", "td3bc")


def run_training(method: str, args: argparse.Namespace) -> dict:
    """One ``udac train`` in a fresh process; returns its ``results.json``."""
    output = Path(args.output) / method
    command = [
        sys.executable,
        "-m",
        "torchrl_udac.cli",
        "train",
        "--method",
        method,
        "--steps",
        str(args.steps),
        "--threads",
        str(args.threads),
        "--eval-interval",
        "0",
        "--checkpoint-interval",
        "0",
        "--eval-episodes",
        str(args.eval_episodes),
        "--no-progress",
        "--no-plots",
        "--overwrite",
        "--output-dir",
        str(output),
        *shlex.split(args.train_args),
    ]
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    results = json.loads((output / "results.json").read_text())
    results["process_wall_time"] = time.perf_counter() - start
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--output", default="runs/bench-train")
    parser.add_argument("--train-args", default="", help="more `udac train` flags, for both runs")
    args = parser.parse_args(argv)
    print(f"config: steps={args.steps} threads={args.threads} train-args={args.train_args!r}")
    rates = {}
    for method in METHODS:
        results = run_training(method, args)
        rates[method] = results["updates_per_second"]
        print(
            f"  udac train --method {method:<6s} {rates[method]:8.2f} updates/s "
            f"(training loop {results['train_wall_time_s']:.1f} s, whole process "
            f"{results['process_wall_time']:.1f} s)"
        )
    print(f"  ratio udac / td3bc: {rates['udac'] / rates['td3bc']:.3f}")


if __name__ == "__main__":
    main()
