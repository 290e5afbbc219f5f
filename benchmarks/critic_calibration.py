"""UDAC's critic against the returns its own policy gets, on Risky PointMass.

The critic ``Z(s, a; tau)`` estimates the distribution of the discounted return of the policy
it was trained for, from ``s`` after ``a``. For each ``udac train`` checkpoint of a UDAC method
on Risky PointMass, this script starts ``--rollouts`` episodes at each of ``--positions``, runs
the checkpoint's policy (behaviour actions sampled, as in the critic's targets; ``--deterministic``
for the evaluation's chain) for up to ``--horizon`` steps with no time-out (the critic
bootstraps through time-outs, so it estimates the untruncated return; ``gamma ** horizon``
bounds what is left out), and prints, per position:

* ``critic mean`` and ``critic CVaR_0.1``: the critic's mean and lower 10 % tail, from its
  quantiles on a fixed grid of ``--levels`` levels (the same reduction over critics as the
  actor's objective), at each episode's first state and action, averaged over the episodes;
* ``return mean`` and ``return CVaR_0.1``: the same two figures of the episodes' discounted
  returns (``gamma`` of the run), with :func:`~torchrl_udac.evaluation.cvar`;
* ``steps``: the mean episode length (``--horizon`` when the episode never ends).

A calibrated critic reads what its policy gets; one still far from its fixed point reads
returns of a smaller magnitude than its policy's.

``--grid N`` adds a second table: whether the actor finds its critic's best action. At each
position, with the behaviour action ``beta`` of the evaluation's (deterministic) chain, it prints
the critic's CVaR_0.1 at ``beta``, at the actor's action, and at the best of the actions the actor
can reach, ``clip(beta + lambda a_max d)`` for ``d`` on an ``N``-point grid of ``[-1, 1]`` per
action dimension. An actor at its critic's best action and a policy that does poorly from there
point at the critic, not at the actor's optimisation.

Usage::

    python benchmarks/critic_calibration.py runs/pointmass/udac/seed*/checkpoint.pt \\
        [--positions "0,0;0.2,0.8;0.9,0.9"] [--rollouts 100] [--horizon 500] [--deterministic] \\
        [--grid 41]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
import torch

from torchrl_udac.baselines import is_baseline
from torchrl_udac.distortions import as_distortion, fixed_quantile_weights
from torchrl_udac.envs.risky_pointmass import RiskyPointMassEnv
from torchrl_udac.evaluation import cvar
from torchrl_udac.trainers import load_trained

ALPHA = 0.1
DEFAULT_POSITIONS = "0,0;0.15,0.15;0,0.5;0.2,0.8;0.8,0.2;0.9,0.9"


def parse_positions(text: str) -> list[tuple[float, float]]:
    """``"x,y;x,y"`` as a list of positions in ``[0, 1]^2``.

    Examples:
        >>> parse_positions("0,0; 0.2,0.8")
        [(0.0, 0.0), (0.2, 0.8)]
    """
    positions = []
    for item in text.split(";"):
        parts = item.split(",")
        if len(parts) != 2:
            raise ValueError(f"--positions takes 'x,y;x,y;...', got {text!r}.")
        x, y = (float(p) for p in parts)
        if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0):
            raise ValueError(f"positions must lie in [0, 1]^2, got ({x}, {y}).")
        positions.append((x, y))
    return positions


def discounted_rollouts(
    act,
    envs: Sequence[RiskyPointMassEnv],
    starts: Sequence[tuple[float, float]],
    *,
    gamma: float,
    horizon: int,
    seed: int,
) -> dict[str, np.ndarray]:
    """Runs one episode per env from its start position, all envs batched through ``act``
    (``[n, obs_dim]`` observations to ``[n, act_dim]`` actions), for at most ``horizon`` steps.

    Returns the first observations and actions, the discounted returns and the lengths.
    """
    n = len(envs)
    obs = np.stack(
        [
            env.reset(seed=seed + i, options={"position": p})[0]
            for i, (env, p) in enumerate(zip(envs, starts))
        ]
    )
    first_obs, first_action = obs.copy(), None
    returns, lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
    alive, discount = np.ones(n, dtype=bool), 1.0
    for _ in range(horizon):
        if not alive.any():
            break
        actions = act(obs)
        if first_action is None:
            first_action = actions.copy()
        for i in np.flatnonzero(alive):
            obs[i], reward, terminated, _, _ = envs[i].step(actions[i])
            returns[i] += discount * reward
            lengths[i] += 1
            alive[i] = not terminated
        discount *= gamma
    return {"obs": first_obs, "action": first_action, "returns": returns, "lengths": lengths}


def policy_actions(actor, *, deterministic: bool):
    """The actor as a function of ``[n, obs_dim]`` NumPy observations (a fresh behaviour sample
    per call unless ``deterministic``)."""

    def act(obs: np.ndarray) -> np.ndarray:
        observation = torch.as_tensor(obs, dtype=torch.float32)
        with torch.no_grad():
            beta = actor.sample_behavior(observation, deterministic=deterministic)
            return actor.perturb(observation, beta).numpy()

    return act


def critic_estimates(objective, observation: torch.Tensor, action: torch.Tensor, levels: int):
    """Per state: the critic's mean and CVaR_0.1 from its quantiles on a fixed grid of levels
    (:func:`~torchrl_udac.distortions.fixed_quantile_weights`), read as the actor's objective
    reads them (:meth:`~torchrl_udac.objectives.DistortedActorLoss.critic_quantiles`)."""
    taus, neutral = fixed_quantile_weights(as_distortion("neutral"), levels)
    _, tail = fixed_quantile_weights(as_distortion("cvar", alpha=ALPHA), levels)
    with torch.no_grad():
        quantiles = objective.critic_quantiles(
            observation, action, taus.expand(observation.shape[0], levels)
        )
    return (quantiles * neutral).sum(-1), (quantiles * tail).sum(-1)


def best_reachable_action(
    actor,
    objective,
    observation: torch.Tensor,
    behavior_action: torch.Tensor,
    points: int,
    levels: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per state (``[n, obs_dim]``, with its behaviour action ``[n, act_dim]``): the action of
    highest critic CVaR_0.1 among ``actor.shift(beta, d)`` for ``d`` on a ``points``-point grid of
    ``[-1, 1]`` per action dimension (``points ** act_dim`` candidates), and that CVaR_0.1."""
    n, act_dim = behavior_action.shape
    axis = torch.linspace(-1.0, 1.0, points)
    directions = torch.cartesian_prod(*[axis] * act_dim).reshape(-1, act_dim)
    candidates = actor.shift(behavior_action.unsqueeze(1), directions.unsqueeze(0))
    flat = candidates.reshape(-1, act_dim)
    states = observation.unsqueeze(1).expand(n, len(directions), -1).reshape(len(flat), -1)
    _, tail = critic_estimates(objective, states, flat, levels)
    best = tail.reshape(n, -1).max(-1)
    return candidates[torch.arange(n), best.indices], best.values


def _action(action: torch.Tensor) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in action.tolist()) + ")"


def best_action_rows(
    path: str, actor, objective, observation: torch.Tensor, positions, points: int, levels: int
) -> list[str]:
    """The ``--grid`` table's rows of one checkpoint, at ``observation`` (one start state per
    position)."""
    with torch.no_grad():
        beta = actor.sample_behavior(observation, deterministic=True)
        action = actor.perturb(observation, beta)
    best, best_tail = best_reachable_action(actor, objective, observation, beta, points, levels)
    _, tails = critic_estimates(
        objective, observation.repeat(2, 1), torch.cat([beta, action]), levels
    )
    return [
        f"| {path} | ({x:g}, {y:g}) | {_action(beta[k])} | {float(tails[k]):.2f} | "
        f"{_action(action[k])} | {float(tails[len(positions) + k]):.2f} | "
        f"{_action(best[k])} | {float(best_tail[k]):.2f} |"
        for k, (x, y) in enumerate(positions)
    ]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint.pt files of `udac train`")
    parser.add_argument("--positions", default=DEFAULT_POSITIONS, help="'x,y;x,y;...'")
    parser.add_argument("--rollouts", type=int, default=100, help="episodes per position")
    parser.add_argument("--horizon", type=int, default=500, help="steps per episode at most")
    parser.add_argument("--levels", type=int, default=100, help="quantile levels of the critic")
    parser.add_argument("--deterministic", action="store_true", help="the evaluation's chain")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--grid",
        type=int,
        default=0,
        help="grid points per action dimension for the best-action table (0: no table)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    positions = parse_positions(args.positions)
    for name in ("rollouts", "horizon", "levels"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be positive, got {getattr(args, name)}.")
    if args.grid == 1 or args.grid < 0:
        raise SystemExit(f"--grid takes 0 (no table) or at least 2 points, got {args.grid}.")
    if args.levels < 1 / ALPHA:
        raise SystemExit(f"--levels must be at least {int(1 / ALPHA)} to read a CVaR_{ALPHA}.")
    print(
        "| checkpoint | position | critic mean | return mean | critic CVaR_0.1 "
        "| return CVaR_0.1 | steps |"
    )
    print("|---|---|---|---|---|---|---|")
    best_rows = []
    for path in args.checkpoints:
        actor, loss, payload = load_trained(path)
        extra, config = payload["extra"], payload["config"]
        method = extra["model"].get("method", "udac")
        if is_baseline(method):
            raise SystemExit(f"{path} is a {method} checkpoint; this script reads UDAC's critic.")
        if extra["env_id"] != "torchrl_udac/RiskyPointMass-v0":
            raise SystemExit(f"{path} was trained on {extra['env_id']}, not Risky PointMass.")
        if extra.get("observation_stats") is not None:
            raise SystemExit(
                f"{path} trained on normalised observations; this script reads raw ones."
            )
        torch.manual_seed(args.seed)  # the behaviour chain's noise

        starts = [p for p in positions for _ in range(args.rollouts)]
        envs = [RiskyPointMassEnv() for _ in starts]
        out = discounted_rollouts(
            policy_actions(actor, deterministic=args.deterministic),
            envs,
            starts,
            gamma=float(config["gamma"]),
            horizon=args.horizon,
            seed=args.seed,
        )
        mean, tail = critic_estimates(
            loss.actor_objective,
            torch.as_tensor(out["obs"], dtype=torch.float32),
            torch.as_tensor(out["action"], dtype=torch.float32),
            args.levels,
        )
        for k, (x, y) in enumerate(positions):
            rows = slice(k * args.rollouts, (k + 1) * args.rollouts)
            returns = out["returns"][rows]
            print(
                f"| {path} | ({x:g}, {y:g}) | {float(mean[rows].mean()):.2f} | "
                f"{returns.mean():.2f} | {float(tail[rows].mean()):.2f} | "
                f"{cvar(returns, ALPHA):.2f} | {out['lengths'][rows].mean():.1f} |"
            )
        if args.grid:
            starts = torch.as_tensor(out["obs"][:: args.rollouts], dtype=torch.float32)
            best_rows += best_action_rows(
                path, actor, loss.actor_objective, starts, positions, args.grid, args.levels
            )
    if args.grid:
        print(
            "\n| checkpoint | position | behaviour action | critic CVaR_0.1 | policy action "
            "| critic CVaR_0.1 | best reachable action | critic CVaR_0.1 |"
        )
        print("|---|---|---|---|---|---|---|---|")
        print("\n".join(best_rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
