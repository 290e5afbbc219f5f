"""How UDAC's actor uses its perturbation bound, on the dataset's states.

UDAC's action is ``clip(beta + lambda a_max tanh(xi(s, beta)))``: a behaviour sample ``beta``
moved by at most ``lambda a_max`` per dimension. For each ``udac train`` checkpoint of a UDAC
method this script draws ``beta`` as the evaluation does (the deterministic reverse chain, or a
sampled one with ``--stochastic``) at ``--states`` states of the run's dataset and prints, per
action dimension:

* ``abs(tanh xi)``: its mean absolute value (1: the actor always moves by the full bound);
* ``saturated``: the share of states where ``|tanh xi| > --threshold`` (there the tanh's
  derivative ``1 - tanh^2``, a factor of the actor's gradient, is below ``1 - threshold^2``);
* ``mean tanh xi``: its mean (its sign is the direction the actor pushes);
* ``beta`` and ``action``: the mean behaviour and final action;
* ``wants lower``: the share of states where the actor's own objective (the loss's
  :meth:`~torchrl_udac.objectives.DistortedActorLoss.distorted_objective`, read at the final
  action) decreases with the action, i.e. where its gradient asks for a push towards ``-1``;
* ``80 % at step``: the first training step at which the run's logged mean perturbation
  ``|action - beta|`` (``logs/scalars/train/perturbation_size.csv`` beside the checkpoint) passed
  80 % of its bound ``lambda a_max`` (``never``; ``-`` without that log).

A state-dependent actor pushes where its objective asks at each state; an actor whose ``tanh xi``
is the same at every state pushes one way wherever the objective asks otherwise.

Usage::

    python benchmarks/actor_saturation.py runs/pointmass/udac/seed*/checkpoint.pt \\
        [--states 2000] [--threshold 0.99] [--stochastic] [--datasets-root DIR]
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from torchrl_udac.baselines import is_baseline
from torchrl_udac.data import minari_to_tensordict
from torchrl_udac.trainers import load_trained


def perturbation_use(
    actor,
    observation: torch.Tensor,
    *,
    objective=None,
    deterministic: bool = True,
    threshold: float = 0.99,
) -> dict[str, torch.Tensor]:
    """Per action dimension: mean ``|tanh xi|``, share beyond ``threshold``, mean ``tanh xi``,
    mean behaviour action and mean final action at the states ``observation`` ``[n, obs_dim]``;
    with ``objective`` (a :class:`~torchrl_udac.objectives.DistortedActorLoss`), also the share
    of states where its :meth:`distorted_objective` decreases with the action (``wants_lower``)."""
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must lie in (0, 1), got {threshold}.")
    with torch.no_grad():
        beta = actor.sample_behavior(observation, deterministic=deterministic)
        t = actor.direction(observation, beta)
        action = actor.perturb(observation, beta)
    use = {
        "abs": t.abs().mean(0),
        "saturated": (t.abs() > threshold).float().mean(0),
        "mean": t.mean(0),
        "behavior": beta.mean(0),
        "action": action.mean(0),
    }
    if objective is not None:
        action = action.clone().requires_grad_(True)
        (grad,) = torch.autograd.grad(
            objective.distorted_objective(observation, action).sum(), action
        )
        use["wants_lower"] = (grad < 0).float().mean(0)
    return use


def first_step_above(log: Path, threshold: float) -> int | None:
    """The first step of a ``step,value`` CSV log whose value exceeds ``threshold`` (``None``)."""
    with open(log, encoding="utf-8") as handle:
        for row in csv.reader(handle):
            if row and row[0].isdigit() and float(row[1]) > threshold:
                return int(row[0])
    return None


def _saturation_step(actor, checkpoint: Path) -> str:
    log = checkpoint.parent / "logs" / "scalars" / "train" / "perturbation_size.csv"
    if not log.is_file():
        return "-"
    bound = float(actor.bound.mean())
    step = first_step_above(log, 0.8 * bound) if bound > 0 else None
    return "never" if step is None else str(step)


def _states(payload: dict, count: int, root: str | None, generator: torch.Generator):
    extra = payload["extra"]
    data = minari_to_tensordict(extra["dataset_id"], root=root)
    observation = data["observation"].float()
    index = torch.randperm(observation.shape[0], generator=generator)[:count]
    observation = observation[index]
    stats = extra.get("observation_stats")
    if stats is not None:  # the run trained on normalised observations
        observation = (observation - stats["loc"]) / stats["scale"]
    return observation


def _vector(values: torch.Tensor, decimals: int) -> str:
    return "(" + ", ".join(f"{v:.{decimals}f}" for v in values.tolist()) + ")"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint.pt files of `udac train`")
    parser.add_argument("--states", type=int, default=2000, help="dataset states to sample")
    parser.add_argument("--threshold", type=float, default=0.99)
    parser.add_argument("--stochastic", action="store_true", help="sampled behaviour actions")
    parser.add_argument("--datasets-root", default=None)
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.states < 1:
        raise SystemExit(f"--states must be positive, got {args.states}.")
    print(
        "| checkpoint | lambda | abs(tanh xi) | saturated | mean tanh xi | beta | action "
        "| wants lower | 80 % at step |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for path in args.checkpoints:
        actor, loss, payload = load_trained(path)
        method = payload["extra"]["model"].get("method", "udac")
        if is_baseline(method):
            raise SystemExit(f"{path} is a {method} checkpoint; this script reads UDAC's actor.")
        generator = torch.Generator().manual_seed(args.seed)
        torch.manual_seed(args.seed)  # the behaviour chain's noise, if sampled
        observation = _states(payload, args.states, args.datasets_root, generator)
        use = perturbation_use(
            actor,
            observation,
            objective=loss.actor_objective,
            deterministic=not args.stochastic,
            threshold=args.threshold,
        )
        print(
            f"| {Path(path).parent} | {actor.lam:g} | {_vector(use['abs'], 3)} | "
            f"{_vector(use['saturated'], 3)} | {_vector(use['mean'], 3)} | "
            f"{_vector(use['behavior'], 4)} | {_vector(use['action'], 4)} | "
            f"{_vector(use['wants_lower'], 2)} | {_saturation_step(actor, Path(path))} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
