"""The best Risky PointMass policy that never enters the disc, computed by value iteration.

Risky PointMass is known exactly (``torchrl_udac.envs.risky_pointmass``): deterministic moves
``p' = clip(p + a, 0, 1)`` with ``a`` in ``[-0.1, 0.1]^2``, a cost ``||p - g|| + 0.1`` per step
on the pre-move position, termination within 0.05 of the goal, and the disc's random penalties.
So the returns a learned policy could reach are bounded by planning, with no data and no
learning. This script computes, on a grid of positions (bilinear interpolation between its
points), the value of the shortest way to the goal:

* ``--disc forbid`` (default): every position in the disc is out of bounds, so the policy has
  0 violations by construction; its return is then the same in every episode from a start;
* ``--disc expected``: a step in the disc costs its expected penalty
  (``50 * 0.1 = 5``) on top, the risk-neutral optimum.

It then evaluates the greedy policy of that value (the best of 41 x 41 actions, one step
ahead) exactly as the harness evaluates a trained run: ``evaluate_policy`` on 10 serial
``RiskyPointMass-v0`` environments, 100 episodes, evaluation seed 1000, and prints the mean,
median, CVaR_0.1, violations and steps, then the CVaR tail in the rows of
``tail_episodes.py`` (return, steps, violations, start and end of each episode in it). ``--episodes 1000`` gives a larger sample of the same start distribution.

Usage::

    python benchmarks/pointmass_safe_path.py [--disc forbid|expected] [--grid 201]
        [--episodes 100] [--seed 1000] [--num-envs 10]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import SerialEnv

from torchrl_udac.envs import RISKY_POINTMASS_ID, make_env
from torchrl_udac.envs.risky_pointmass import (
    GOAL,
    GOAL_RADIUS,
    MAX_ACTION,
    RISK_CENTRE,
    RISK_PENALTY,
    RISK_PROBABILITY,
    RISK_RADIUS,
    STEP_COST,
)
from torchrl_udac.evaluation import evaluate_policy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tail_episodes import HEADER, format_rows, tail_rows  # noqa: E402  (a sibling script)

BLOCKED = 1e6  # the value of a forbidden position: finite, so interpolation stays defined


def action_grid(points: int) -> np.ndarray:
    """``points x points`` actions evenly spread over ``[-0.1, 0.1]^2``, shape ``[K, 2]``."""
    axis = np.linspace(-MAX_ACTION, MAX_ACTION, points)
    return np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)


def interpolate(values: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``values`` (``[N, N]``, point ``(i, j)`` at
    ``(i, j) / (N - 1)``) at ``positions`` (``[..., 2]`` in ``[0, 1]^2``)."""
    n = values.shape[0]
    scaled = np.clip(positions, 0.0, 1.0) * (n - 1)
    low = np.minimum(np.floor(scaled).astype(np.int64), n - 2)
    w = scaled - low
    i, j, wx, wy = low[..., 0], low[..., 1], w[..., 0], w[..., 1]
    return (
        values[i, j] * (1 - wx) * (1 - wy)
        + values[i + 1, j] * wx * (1 - wy)
        + values[i, j + 1] * (1 - wx) * wy
        + values[i + 1, j + 1] * wx * wy
    )


def step_costs(positions: np.ndarray, disc: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cost of a step from each position (``||p - g|| + 0.1``, plus the expected penalty in
    the disc when ``disc == "expected"``), whether the step ends the episode, and whether the
    position is in the disc."""
    distance = np.linalg.norm(positions - np.asarray(GOAL), axis=-1)
    in_disc = np.sum((positions - np.asarray(RISK_CENTRE)) ** 2, axis=-1) <= RISK_RADIUS**2
    cost = distance + STEP_COST
    if disc == "expected":
        cost = cost + RISK_PENALTY * RISK_PROBABILITY * in_disc
    return cost, distance < GOAL_RADIUS, in_disc


def value_iteration(
    grid: int = 201, disc: str = "forbid", actions: int = 21, tol: float = 1e-7
) -> tuple[np.ndarray, int]:
    """The cost-to-go of the shortest way to the goal on a ``grid x grid`` lattice of
    ``[0, 1]^2``, and the number of sweeps it took. ``disc``: ``"forbid"`` or ``"expected"``."""
    if disc not in ("forbid", "expected"):
        raise ValueError(f"disc must be 'forbid' or 'expected', got {disc!r}.")
    axis = np.linspace(0.0, 1.0, grid)
    positions = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1)
    cost, terminal, in_disc = step_costs(positions, disc)
    moves = action_grid(actions)
    values = np.zeros((grid, grid))
    for sweep in range(1, 1000):
        best = np.full((grid, grid), np.inf)
        for move in moves:
            np.minimum(best, interpolate(values, positions + move), out=best)
        new = np.where(terminal, cost, cost + best)
        if disc == "forbid":
            new = np.where(in_disc, BLOCKED, new)
        change = np.max(np.abs(new - values))
        values = new
        if change < tol:
            return values, sweep
    raise RuntimeError("value iteration did not converge in 1000 sweeps.")


class GreedyPolicy(torch.nn.Module):
    """The action whose next position has the lowest interpolated cost-to-go."""

    def __init__(self, values: np.ndarray, actions: int = 41) -> None:
        super().__init__()
        self.values = values
        self.moves = action_grid(actions)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        position = observation[..., :2].detach().cpu().double().numpy()
        scores = interpolate(self.values, position[..., None, :] + self.moves)
        action = self.moves[np.argmin(scores, axis=-1)]
        return torch.as_tensor(action, dtype=observation.dtype, device=observation.device)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--disc", choices=("forbid", "expected"), default="forbid")
    parser.add_argument("--grid", type=int, default=201, help="lattice points per axis")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--alpha", type=float, default=0.1)
    args = parser.parse_args(argv)
    if args.grid < 3:
        parser.error(f"--grid must be at least 3, got {args.grid}.")
    values, sweeps = value_iteration(args.grid, args.disc)
    print(f"value iteration: {args.grid} x {args.grid} lattice, disc {args.disc}, {sweeps} sweeps")
    policy = TensorDictModule(GreedyPolicy(values), in_keys=["observation"], out_keys=["action"])
    env = SerialEnv(args.num_envs, partial(make_env, RISKY_POINTMASS_ID))
    result = evaluate_policy(
        env,
        policy,
        num_episodes=args.episodes,
        seed=args.seed,
        alpha=args.alpha,
        record_observations=True,
    )
    env.close()
    metrics = result.metrics
    print(
        f"{result.num_episodes} episodes, seed {args.seed}: "
        + ", ".join(f"{key} {value:.2f}" for key, value in metrics.items())
        + f"; steps {result.lengths.min()}-{result.lengths.max()}"
        + f"; violations (steps in the disc) in all {int(result.violations.sum())}"
        + f"; penalties drawn {int(result.penalties.sum())}"
    )
    header = HEADER.replace("checkpoint", "policy", 1)
    print("\n".join([header, *format_rows("planned", tail_rows(result, args.alpha))]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
