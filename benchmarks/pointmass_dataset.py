"""What a Risky PointMass dataset holds: the figures by which two builds of the recipe compare.

The recipe's dataset is the replay buffer of an online SAC run, so another seed, or another
CPU, builds another draw of it (``torchrl_udac.data.provenance``). This script prints one row
per dataset, so that draws can be set side by side:

* ``digest``: the first 16 hex digits of the digest of its arrays (``dataset_digest``);
* ``episodes``, ``at the goal`` (terminated), ``time-outs`` (truncated) and the behaviour's
  mean ``return`` per episode;
* ``disc steps`` (transitions that start in the risky disc), the ``disc episodes`` that hold
  any, and the ``penalties`` (the -50 draws);
* ``actions``: the mean and standard deviation of the actions after the random phase (the
  recipe's ``random_steps``, read from the metadata, or ``--random-steps``), per coordinate;
* one column per corner, ``(0, 0)``, ``(0, 1)``, ``(1, 0)`` and ``(1, 1)``, and per
  ``--point X,Y``: how many transitions start within ``--corner`` of it in both coordinates,
  and their mean action. The goal is at (0.1, 0.1), 0.14 from (0, 0); a policy that pushes
  into the walls is held in a corner until the time-out, and ``--point`` asks the same of any
  other place where a policy is held (a spot just outside the goal, say).

Usage::

    python benchmarks/pointmass_dataset.py --seeds 0,1,2 [--datasets-root ROOT]
    python benchmarks/pointmass_dataset.py torchrl_udac/riskypointmass/sac-replay-seed0-v0
    python benchmarks/pointmass_dataset.py --seeds 2 --point 0.11,0.16 --corner 0.04
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
from minari import MinariDataset
from tensordict import TensorDictBase

from torchrl_udac.data import dataset_digest, dataset_path, minari_to_tensordict, recipe_dataset_id

CORNERS = ((0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0))


def _distinct(points: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The points in order, each position once (a point given twice is one square)."""
    return list(dict.fromkeys(tuple(p) for p in points))


def header(points: Sequence[tuple[float, float]] = CORNERS) -> str:
    """The markdown header of :func:`format_row`'s rows, one ``near`` column per position."""
    points = _distinct(points)
    return (
        "| dataset | digest | episodes | at the goal | time-outs | return | disc steps | "
        "disc episodes | penalties | actions (mean; std) | "
        + " | ".join(f"near ({x:g}, {y:g})" for x, y in points)
        + " |\n|"
        + "---|" * (10 + len(points))
    )


def dataset_stats(
    td: TensorDictBase,
    *,
    random_steps: int = 0,
    corner: float = 0.05,
    points: Sequence[tuple[float, float]] = CORNERS,
) -> dict[str, object]:
    """The figures of the module docstring for a dataset of transitions in time order.

    Args:
        td: transitions as :func:`~torchrl_udac.data.minari_to_tensordict` returns them:
            "observation" (positions in its first two columns), "action", "episode" and, under
            "next", "reward", "terminated", "truncated" and, if the data have them, "risky" and
            "penalty".
        random_steps: transitions of the random phase at the start, left out of ``actions``.
        corner: half-width of the square round each point.
        points: the squares' centres, the four corners by default.

    Returns:
        A dict with ``transitions``, ``episodes``, ``terminated``, ``truncated``, ``return``
        (mean per episode), ``disc_steps``, ``disc_episodes``, ``penalties`` (``None`` without
        the flags), ``action_mean`` and ``action_std`` (lists, population std) and
        ``squares``: ``{(x, y): (count, mean action or None)}`` in the order of ``points``, each
        position once.
    """
    n = td.shape[0]
    if not 0 <= random_steps < n:
        raise ValueError(
            f"random_steps must lie in [0, {n}) for {n} transitions, got {random_steps}."
        )
    nxt = td.get("next")
    episode = td.get("episode").numpy()
    ids, index = np.unique(episode, return_inverse=True)
    rewards = nxt.get("reward").reshape(-1).double().numpy()
    returns = np.bincount(index, weights=rewards, minlength=len(ids))
    xy = td.get("observation")[:, :2].numpy()
    action = td.get("action").double().numpy()

    def flags(key):
        if key not in nxt.keys():
            return None
        return nxt.get(key).reshape(-1).numpy().astype(bool)

    risky, penalty = flags("risky"), flags("penalty")
    squares = {}
    for point in _distinct(points):
        near = np.all(np.abs(xy - np.asarray(point)) < corner, axis=1)
        count = int(near.sum())
        squares[point] = (count, action[near].mean(0).tolist() if count else None)
    after = action[random_steps:]
    return {
        "transitions": n,
        "episodes": len(ids),
        "terminated": int(nxt.get("terminated").sum()),
        "truncated": int(nxt.get("truncated").sum()),
        "return": float(returns.mean()),
        "disc_steps": None if risky is None else int(risky.sum()),
        "disc_episodes": None if risky is None else len(np.unique(episode[risky])),
        "penalties": None if penalty is None else int(penalty.sum()),
        "action_mean": after.mean(0).tolist(),
        "action_std": after.std(0).tolist(),
        "squares": squares,
    }


def _vector(values: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in values) + ")"


def _maybe(value: object) -> str:
    return "-" if value is None else str(value)


def format_row(name: str, digest: str, stats: dict[str, object]) -> str:
    """One markdown row of :func:`header` for the :func:`dataset_stats` of ``name``."""
    squares = [
        f"{count}" + ("" if mean is None else f" {_vector(mean)}")
        for count, mean in stats["squares"].values()
    ]
    cells = [
        name,
        digest[:16],
        str(stats["episodes"]),
        str(stats["terminated"]),
        str(stats["truncated"]),
        f"{stats['return']:.1f}",
        _maybe(stats["disc_steps"]),
        _maybe(stats["disc_episodes"]),
        _maybe(stats["penalties"]),
        f"{_vector(stats['action_mean'])}; {_vector(stats['action_std'])}",
        *squares,
    ]
    return "| " + " | ".join(cells) + " |"


def _point(parser: argparse.ArgumentParser, text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        parser.error(f"--point takes X,Y, two numbers, got {text!r}.")
    if not (0 <= x <= 1 and 0 <= y <= 1):
        parser.error(f"--point must lie in the unit square [0, 1] x [0, 1], got {text!r}.")
    return x, y


def _random_steps(dataset_id: str, root: str | None) -> int:
    metadata = MinariDataset(dataset_path(dataset_id, root) / "data").storage.metadata
    config = (metadata.get("torchrl_udac") or {}).get("sac_config") or {}
    return int(config.get("random_steps", 0))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset_ids", nargs="*", help="Minari ids of Risky PointMass datasets")
    parser.add_argument(
        "--seeds", default="", help="the riskypointmass recipe's datasets of these seeds, e.g. 0,1"
    )
    parser.add_argument("--datasets-root", default=None)
    parser.add_argument(
        "--random-steps", type=int, default=None, help="default: the recipe's, from the metadata"
    )
    parser.add_argument(
        "--point",
        action="append",
        default=[],
        metavar="X,Y",
        help="a column for the square round this position too (repeatable), e.g. 0.11,0.16",
    )
    parser.add_argument(
        "--corner", type=float, default=0.05, help="half-width of each corner's or point's square"
    )
    args = parser.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        parser.error(f"--seeds takes comma-separated integers, got {args.seeds!r}.")
    ids = [*args.dataset_ids, *(recipe_dataset_id("riskypointmass", seed=s) for s in seeds)]
    if not ids:
        parser.error("name at least one dataset id, or --seeds.")
    if not 0 < args.corner < 0.5:
        parser.error(f"--corner must lie in (0, 0.5), got {args.corner}.")
    points = [*CORNERS, *(_point(parser, text) for text in args.point)]
    lines = [header(points)]
    for dataset_id in ids:
        try:
            td = minari_to_tensordict(dataset_id, root=args.datasets_root)
        except FileNotFoundError as error:
            parser.error(str(error))
        random_steps = args.random_steps
        if random_steps is None:
            random_steps = _random_steps(dataset_id, args.datasets_root)
        stats = dataset_stats(td, random_steps=random_steps, corner=args.corner, points=points)
        digest = dataset_digest(dataset_id, args.datasets_root)
        lines.append(format_row(dataset_id, digest, stats))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
