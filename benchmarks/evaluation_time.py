"""Wall time of the final 100-episode Risky PointMass evaluation, as ``udac train`` runs it.

The policy is the model of ``udac train``'s default preset (CVaR(0.1), lambda 1, 3 diffusion
steps without guidance, 3 x 256 networks, the best of 30 candidate actions;
:func:`~torchrl_udac.trainers.presets.preset_config`),
untrained unless ``--checkpoint`` names a ``udac train`` checkpoint.
An untrained policy rarely reaches the goal, so most of its episodes run to the 100-step
time-out: the slowest case. The evaluation environment is the run's
(:func:`~torchrl_udac.evaluation.make_evaluation_env`): by default all episodes in one
:class:`~torchrl_udac.envs.BatchedRiskyEnv` batch, one policy call per step. ``--compare N``
also times the same episodes on a ``SerialEnv`` of ``N`` ``GymEnv`` copies (the layout before
the batched environment, ``N = 10``) and checks that a layout of the same size gives the same
episodes.

Usage::

    python benchmarks/evaluation_time.py [--episodes 100] [--threads N] [--repeats 3]
        [--compare 10] [--checkpoint runs/udac-riskypointmass/checkpoint.pt]
"""

from __future__ import annotations

import argparse
import statistics
import time
from functools import partial

import numpy as np
import torch
from torchrl.envs import SerialEnv

from torchrl_udac.envs import RISKY_POINTMASS_ID, make_env
from torchrl_udac.evaluation import evaluate_policy, make_evaluation_env
from torchrl_udac.trainers import TrainConfig, build_udac, load_trained, seed_everything
from torchrl_udac.trainers.presets import preset_config


def _policy(checkpoint: str | None):
    if checkpoint:
        policy, _, _ = load_trained(checkpoint)
        return policy
    seed_everything(0)
    low, high = torch.full((2,), -0.1), torch.full((2,), 0.1)
    return build_udac(4, 2, low, high, **preset_config().builder_kwargs()).policy


def _timed(env, policy, episodes: int, seed: int, repeats: int):
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = evaluate_policy(
            env, policy, num_episodes=episodes, seed=seed, record_observations=True
        )
        times.append(time.perf_counter() - start)
    env.close()
    return statistics.median(times), result


def _row(name: str, seconds: float, result) -> str:
    m = result.metrics
    return (
        f"{name:<34} {seconds:7.2f} s | mean {m['mean']:.2f}, median {m['median']:.2f}, "
        f"CVaR_0.1 {m['cvar_0.1']:.2f}, violations {m['violations']:.0f}, duration "
        f"{m['duration']:.1f}, steps {int(result.lengths.sum())}"
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=TrainConfig.eval_seed)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compare", type=int, default=0, help="SerialEnv size to time beside it")
    parser.add_argument("--checkpoint", default=None)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    policy = _policy(args.checkpoint)
    print(f"{args.episodes} episodes of {RISKY_POINTMASS_ID}, {torch.get_num_threads()} threads")
    env = make_evaluation_env(RISKY_POINTMASS_ID, num_episodes=args.episodes)
    batched, result = _timed(env, policy, args.episodes, args.seed, args.repeats)
    name = f"one batch of {env.batch_size[0]} (BatchedRiskyEnv)"
    print(_row(name, batched, result))
    if args.compare:
        n = args.compare
        serial_env = SerialEnv(n, partial(make_env, RISKY_POINTMASS_ID))
        serial, serial_result = _timed(serial_env, policy, args.episodes, args.seed, args.repeats)
        print(_row(f"SerialEnv of {n} GymEnv", serial, serial_result))
        same = make_evaluation_env(RISKY_POINTMASS_ID, num_episodes=args.episodes, num_envs=n)
        _, same_result = _timed(same, policy, args.episodes, args.seed, 1)
        equal = np.array_equal(same_result.returns, serial_result.returns)
        print(
            f"BatchedRiskyEnv of {n}: the same episodes as the SerialEnv of {n}: {equal}; "
            f"speed-up of the one batch over the SerialEnv: {serial / batched:.1f}x"
        )


if __name__ == "__main__":
    main()
