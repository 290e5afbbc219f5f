"""One-time, seeded relabelling of a dataset with a stochastic-reward rule.

The penalties of the risk-sensitive D4RL benchmark are drawn **once**, when the dataset is built,
with a seeded generator, and stored beside the reward; they are never redrawn when the replay
buffer samples. The rule is the same pure function the environment transform uses
(:func:`~torchrl_udac.envs.stochastic_rewards.apply_reward_rule`), so a dataset and an
environment with the same rule agree on which transitions are risky.

Pitch termination (the ``"paper"`` preset of Hopper and Walker2d) in offline data: a transition
whose next pitch exceeds the limit is marked ``("next", "terminated")`` and ``("next", "done")``
(added to the flags already there); **no transition is deleted**. The transitions that followed it
in the original episode stay: each is still a valid sample of the dynamics, and a critic only
bootstraps through the terminal flag of the transition itself. So that per-episode quantities
(returns, labels) follow the new episode ends, ``"episode"`` is split after each new termination
(ids renumbered 0, 1, ... in order of appearance; the original ids are kept under
``"episode_original"``). This assumes the data is stored in time order within each episode, as
the dataset loaders produce it.

With the same ``seed``, relabelling a single-environment trajectory stored in time order draws
the same uniforms as :func:`~torchrl_udac.envs.make_env` with that ``seed`` drew while the
trajectory was collected (one draw per step from
:func:`~torchrl_udac.envs.stochastic_rewards.penalty_generator`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_udac.envs.stochastic_rewards import (
    RewardRule,
    apply_reward_rule,
    apply_rule_to_reward,
    penalty_generator,
    resolve_reward_rule,
)

REWARD_ORIGINAL_KEY = ("next", "reward_original")
TERMINATED_ORIGINAL_KEY = ("next", "terminated_original")
EPISODE_ORIGINAL_KEY = "episode_original"


def split_episode_ids(episode: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
    """Episode ids that also start a new episode after every ``done`` transition.

    Args:
        episode: episode ids of time-ordered transitions, shape ``[N]``.
        done: end-of-episode flags, shape ``[N]`` or ``[N, 1]``.

    Returns:
        int64 ids ``[N]``, 0, 1, ... in order of appearance; a new id starts where the id changes
        or where the previous transition is done.

    Examples:
        >>> split_episode_ids(torch.tensor([0, 0, 0, 0, 1, 1]),
        ...                   torch.tensor([False, True, False, True, False, True])).tolist()
        [0, 0, 1, 1, 2, 2]
    """
    episode = torch.as_tensor(episode).reshape(-1)
    done = torch.as_tensor(done, dtype=torch.bool).reshape(-1)
    if episode.shape != done.shape:
        raise ValueError(
            f"episode and done must have one entry per transition, got {tuple(episode.shape)} "
            f"and {tuple(done.shape)}."
        )
    if episode.numel() == 0:
        return episode.to(torch.int64)
    starts = torch.ones_like(done)
    starts[1:] = (episode[1:] != episode[:-1]) | done[:-1]
    return torch.cumsum(starts.to(torch.int64), 0) - 1


def relabel_rewards(
    td: TensorDictBase,
    env_name: str,
    preset: str | RewardRule,
    *,
    seed: int,
    level: str | None = None,
    split_episodes: bool = True,
) -> TensorDictBase:
    """Relabels a dataset's rewards once with a stochastic-reward rule.

    Args:
        td: transitions with at least ``("next", "observation")`` ``[*B, obs_dim]`` and
            ``("next", "reward")`` ``[*B, 1]``; ``("next", "terminated")``, ``("next", "done")``
            (without it, ``terminated | truncated``) and ``"episode"`` ``[B]`` are used when
            present. It is not modified.
        env_name: environment or dataset name (``"HalfCheetah-v5"``, ``"hopper-medium-v2"``, ...).
        preset: ``"paper"``, ``"oraac"`` or a :class:`RewardRule`.

    Keyword Args:
        seed: seed of the penalty draws (one uniform per transition, in storage order).
        level: dataset level for the presets (``"medium"``, ``"medium-replay"``/``"mixed"``,
            ``"expert"``); ``None`` reads it from ``env_name``
            (:func:`~torchrl_udac.envs.reward_level`).
        split_episodes: for rules with a pitch termination, split ``"episode"`` after each new
            termination (see the module docstring).

    Returns:
        A shallow copy of ``td`` with the modified ``("next", "reward")``, the original under
        ``("next", "reward_original")``, ``("next", "risky")`` and ``("next", "penalty")`` (bool
        ``[*B, 1]``), and for terminating rules the updated ``("next", "terminated")`` and
        ``("next", "done")`` (originals under ``("next", "terminated_original")``) and, if split,
        ``"episode"`` (original under ``"episode_original"``).

    Raises:
        ValueError: when keys are missing, shapes are wrong, or ``td`` was already relabelled.

    Examples:
        >>> from tensordict import TensorDict
        >>> obs = torch.zeros(4, 17)
        >>> obs[:, 8] = torch.tensor([5.0, 5.0, 1.0, 1.0])  # forward velocity
        >>> data = TensorDict({"next": {"observation": obs, "reward": torch.ones(4, 1)}}, [4])
        >>> out = relabel_rewards(data, "HalfCheetah-v5", "paper", seed=0)
        >>> out["next", "risky"].squeeze(-1).tolist()
        [True, True, False, False]
        >>> bool((out["next", "reward_original"] == 1).all())
        True
    """
    keys = _check_relabel_input(td)
    rule = resolve_reward_rule(env_name, preset, level)
    reward = td.get(("next", "reward"))
    next_obs = td.get(("next", "observation"))
    batch = td.batch_size
    if tuple(reward.shape) != (*batch, 1):
        raise ValueError(
            f"('next', 'reward') must have shape {(*batch, 1)} (batch + [1]), got "
            f"{tuple(reward.shape)}."
        )
    uniforms = torch.as_tensor(penalty_generator(seed).random(tuple(batch)), device=next_obs.device)
    outcome = apply_reward_rule(rule, next_obs, uniforms)
    new_reward, risky, penalty = apply_rule_to_reward(reward, outcome)

    out = td.copy()
    out.set(REWARD_ORIGINAL_KEY, reward)
    out.set(("next", "reward"), new_reward)
    out.set(("next", "risky"), risky)
    out.set(("next", "penalty"), penalty)
    if rule.terminates:
        split = split_episodes and "episode" in keys
        _mark_terminations(td, out, outcome.terminated, split=split)
    return out


def _check_relabel_input(td: TensorDictBase) -> set:
    """The keys of ``td`` (nested ones as tuples), once it is known to be a dataset
    :func:`relabel_rewards` can relabel: a TensorDict with observations and rewards, not yet
    relabelled."""
    if not isinstance(td, TensorDictBase):
        raise TypeError(f"td must be a TensorDict, got {type(td).__name__}.")
    keys = set(td.keys(True))
    for key in (("next", "observation"), ("next", "reward")):
        if key not in keys:
            raise ValueError(f"The dataset has no {key} entry; relabelling needs it.")
    if REWARD_ORIGINAL_KEY in keys:
        raise ValueError(
            "The dataset already holds ('next', 'reward_original'): it was relabelled before. "
            "Relabel the original data, or restore ('next', 'reward') from 'reward_original' and "
            "delete that key first."
        )
    return keys


def _mark_terminations(
    td: TensorDictBase, out: TensorDictBase, terminated_now: torch.Tensor, *, split: bool
) -> None:
    """Writes into ``out`` the terminations of a terminating rule (``terminated_now``, ``[*B]``)
    on top of ``td``'s, the originals kept, and with ``split`` the episodes cut after each new
    termination."""
    ends = terminated_now.unsqueeze(-1)
    terminated = td.get(("next", "terminated"), None)
    terminated = torch.zeros_like(ends) if terminated is None else terminated.to(torch.bool)
    done = td.get(("next", "done"), None)
    if done is None:  # an episode also ends at a time-out
        truncated = td.get(("next", "truncated"), None)
        done = terminated if truncated is None else terminated | truncated.to(torch.bool)
    else:
        done = done.to(torch.bool)
    out.set(TERMINATED_ORIGINAL_KEY, terminated)
    out.set(("next", "terminated"), terminated | ends.reshape(terminated.shape))
    new_done = done | ends.reshape(done.shape)
    out.set(("next", "done"), new_done)
    if split:
        if td.batch_dims != 1:
            raise ValueError(
                f"Splitting episodes needs a flat dataset (one batch dimension), got batch size "
                f"{tuple(td.batch_size)}; flatten it first or pass split_episodes=False."
            )
        episode = td.get("episode")
        out.set(EPISODE_ORIGINAL_KEY, episode)
        out.set("episode", split_episode_ids(episode, new_done).to(episode.dtype))
