"""Where the worst episodes of a Risky PointMass evaluation go: the CVaR tail, one row each.

For each ``udac train`` checkpoint (any method), this script repeats the run's final evaluation
(its evaluation seed and episode count, or ``--seed`` and ``--episodes``; deterministic unless
``--stochastic``) and prints the lowest ``ceil(alpha * M)`` returns, the episodes that make up
CVaR_alpha, with where each started and ended:

* ``return``, ``steps`` (``100``: the time-out), ``violations`` (steps in the disc) and
  ``penalties`` (the -50 draws);
* ``start`` and ``end``: the first and last position;
* ``last move``: the length of the last step's move. A point held in place by its policy moves
  by about 0 until the time-out; one that is still travelling moves by up to ``0.1 * sqrt(2)``.

A line per checkpoint gives the episodes and the seed, where its time-outs (every episode of
100 steps, not only the tail's) end, the most common end positions first, to two decimals, and,
when the evaluation repeats the run's final one, whether the returns equal those of its
``results.json``. Every evaluation runs on the run's torch thread count (its ``--threads``):
another count rounds the networks' sums differently, which can move the returns. Positions are
read from the raw observations, so runs that normalise their observations are refused.

Usage::

    python benchmarks/tail_episodes.py runs/pointmass/udac/seed*/checkpoint.pt \\
        [--episodes 100] [--seed 1000] [--stochastic] [--alpha 0.1]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from torchrl_udac.envs import RISKY_POINTMASS_ID
from torchrl_udac.evaluation import EvaluationResult, num_tail_episodes
from torchrl_udac.trainers import evaluate_checkpoint, load_trained

HEADER = (
    "| checkpoint | rank | return | steps | violations | penalties | start | end | last move |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def tail_rows(result: EvaluationResult, alpha: float) -> list[dict[str, object]]:
    """The ``ceil(alpha * M)`` lowest-return episodes of ``result`` (recorded observations
    needed), lowest first: return, steps, violations, penalties, start and end positions and
    the length of the last move."""
    if result.observations is None:
        raise ValueError("the evaluation must record observations (record_observations=True).")
    k = num_tail_episodes(result.num_episodes, alpha)
    rows = []
    for index in np.argsort(result.returns, kind="stable")[:k]:
        xy = np.asarray(result.observations[index])[:, :2]
        rows.append(
            {
                "return": float(result.returns[index]),
                "steps": int(result.lengths[index]),
                "violations": None if result.violations is None else int(result.violations[index]),
                "penalties": None if result.penalties is None else int(result.penalties[index]),
                "start": tuple(float(v) for v in xy[0]),
                "end": tuple(float(v) for v in xy[-1]),
                "last_move": float(np.linalg.norm(xy[-1] - xy[-2])) if len(xy) > 1 else 0.0,
            }
        )
    return rows


def time_out_ends(result: EvaluationResult, horizon: int = 100) -> list[tuple[tuple, int]]:
    """Where the episodes of ``horizon`` steps (the time-outs) end, rounded to two decimals:
    ``[(position, count), ...]``, the most common first (ties by position)."""
    if result.observations is None:
        raise ValueError("the evaluation must record observations (record_observations=True).")
    counts: dict[tuple, int] = {}
    for index in np.flatnonzero(np.asarray(result.lengths) >= horizon):
        end = np.asarray(result.observations[index])[-1, :2]
        key = tuple(round(float(v), 2) + 0.0 for v in end)
        counts[key] = counts.get(key, 0) + 1
    return sorted(counts.items(), key=lambda item: (-item[1], item[0]))


def format_ends(ends: Sequence[tuple[tuple, int]]) -> str:
    """``"3 time-outs: 2 at (0.00, 1.00), 1 at (0.10, 0.00)"``, or ``"no time-out"``."""
    if not ends:
        return "no time-out"
    total = sum(count for _, count in ends)
    where = ", ".join(f"{count} at {_position(p)}" for p, count in ends)
    return f"{total} time-out{'s' if total > 1 else ''}: {where}"


def _position(p: tuple[float, float]) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f})"


def format_rows(name: str, rows: Sequence[dict[str, object]]) -> list[str]:
    """Markdown rows of :func:`tail_rows` for the checkpoint ``name``."""
    return [
        f"| {name} | {rank} | {row['return']:.1f} | {row['steps']} | {row['violations']} | "
        f"{row['penalties']} | {_position(row['start'])} | {_position(row['end'])} | "
        f"{row['last_move']:.4f} |"
        for rank, row in enumerate(rows, start=1)
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint.pt files of `udac train`")
    parser.add_argument("--episodes", type=int, default=None, help="default: the run's")
    parser.add_argument("--seed", type=int, default=None, help="default: the run's eval seed")
    parser.add_argument("--stochastic", action="store_true", help="sample behaviour actions")
    parser.add_argument("--alpha", type=float, default=0.1)
    args = parser.parse_args(argv)
    if not 0 < args.alpha <= 1:
        parser.error(f"--alpha must lie in (0, 1], got {args.alpha}.")
    lines, notes = [HEADER], []
    for path in args.checkpoints:
        policy, _, payload = load_trained(path)
        config, extra = payload["config"], payload["extra"]
        if extra["env_id"] != RISKY_POINTMASS_ID:
            parser.error(f"{path} is a run on {extra['env_id']}, not on {RISKY_POINTMASS_ID}.")
        if extra.get("observation_stats") is not None:
            parser.error(f"{path} normalises its observations; positions need raw observations.")
        seed = args.seed if args.seed is not None else config.get("eval_seed", 0)
        result = evaluate_checkpoint(  # on the run's --threads, the environment closed after
            payload,
            policy,
            episodes=args.episodes,
            seed=seed,
            deterministic=not args.stochastic,
            alpha=args.alpha,
        )
        episodes = result.num_episodes
        lines += format_rows(path, tail_rows(result, args.alpha))
        results = Path(path).parent / "results.json"
        repeats = not args.stochastic and (episodes, seed) == (
            config.get("eval_episodes", 100),
            config.get("eval_seed", 0),
        )
        notes.append(
            f"{path}: {episodes} episodes, seed {seed}; {format_ends(time_out_ends(result))}."
        )
        if repeats and results.is_file():
            recorded = json.loads(results.read_text())["returns"]
            same = len(recorded) == result.num_episodes and np.allclose(
                recorded, result.returns, rtol=1e-6, atol=1e-6
            )
            notes[-1] += f" The returns {'equal' if same else 'differ from'} those of {results}."
    print("\n".join([*lines, "", *notes]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
