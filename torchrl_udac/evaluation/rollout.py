"""Policy evaluation by complete episodes on a TorchRL environment.

:func:`evaluate_policy` steps a (possibly batched) TorchRL environment with a policy until
exactly ``num_episodes`` episodes have finished, and records, for each episode, its
undiscounted return, its length, how it ended (termination or time-out) and, when the
environment reports them, the number of steps spent in the risky region
(``("next", "risky")``) and the number of realised penalties (``("next", "penalty")``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_udac.evaluation.metrics import cvar_key, risk_metrics

__all__ = ["EvaluationResult", "episode_quotas", "evaluate_policy"]


@dataclass(frozen=True)
class EvaluationResult:
    """Per-episode results of :func:`evaluate_policy`.

    Attributes:
        returns: undiscounted return of each episode, float64, shape ``[M]``.
        lengths: number of steps of each episode, int64, shape ``[M]``.
        terminated: whether each episode ended by termination (``False``: a time-out), shape ``[M]``.
        violations: steps inside the risky region per episode, int64 ``[M]``; ``None`` when the
            environment does not write the risky key.
        penalties: realised penalties per episode, int64 ``[M]``; ``None`` when the environment
            does not write the penalty key.
        observations: when recorded, one float array ``[length + 1, obs_dim]`` per episode
            (the reset observation, then the observation after each step); else ``None``.
        alpha: the CVaR level used by :attr:`metrics`.
    """

    returns: np.ndarray
    lengths: np.ndarray
    terminated: np.ndarray
    violations: np.ndarray | None = None
    penalties: np.ndarray | None = None
    observations: list[np.ndarray] | None = field(default=None, repr=False)
    alpha: float = 0.1

    @property
    def num_episodes(self) -> int:
        """Number of evaluated episodes."""
        return int(self.returns.size)

    @property
    def metrics(self) -> dict[str, float]:
        """The metrics of :func:`~torchrl_udac.evaluation.metrics.risk_metrics` for these episodes."""
        return risk_metrics(
            self.returns, self.lengths, self.violations, self.penalties, alpha=self.alpha
        )


def episode_quotas(num_episodes: int, num_envs: int) -> np.ndarray:
    """Splits ``num_episodes`` between ``num_envs`` sub-environments as evenly as possible.

    Fixing each sub-environment's share in advance keeps batched evaluation unbiased: counting
    the first ``num_episodes`` episodes to finish would over-represent short episodes.

    Examples:
        >>> episode_quotas(5, 2).tolist(), episode_quotas(2, 3).tolist()
        ([2, 3], [0, 1, 1])
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}.")
    return np.array([(num_episodes + i) // num_envs for i in range(num_envs)], dtype=np.int64)


@contextlib.contextmanager
def _seeded(env: EnvBase, seed: int | None) -> Iterator[None]:
    """Seeds the environment and torch's generators, restoring torch's global state on exit."""
    if seed is None:
        yield
        return
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        env.set_seed(seed)
        yield


def _flat(tensordict: TensorDictBase, key: NestedKey, num_envs: int) -> np.ndarray | None:
    """Reads a ``[*batch, 1]`` entry as a flat NumPy array ``[num_envs]`` (``None`` if absent)."""
    value = tensordict.get(key, None)
    if value is None:
        return None
    return value.detach().reshape(num_envs).cpu().numpy()


def _force_reset(env: EnvBase, tensordict: TensorDictBase, mask: np.ndarray) -> TensorDictBase:
    """Resets the sub-environments selected by ``mask`` (episodes cut by ``max_steps``)."""
    for done_key in env.done_keys:
        if done_key == "done" or done_key == "truncated":
            value = tensordict.get(done_key)
            forced = torch.as_tensor(mask, device=value.device).reshape(value.shape)
            tensordict.set(done_key, value | forced)
    return env.maybe_reset(tensordict)


class _EpisodeTracker:
    """Running sums of the current episode of each sub-environment, and the episodes kept.

    Sub-environment ``i`` keeps its first ``quotas[i]`` episodes; later ones are dropped.
    """

    def __init__(self, quotas: np.ndarray, record_observations: bool):
        self.quotas = quotas
        self.kept = np.zeros_like(quotas)
        self.record_observations = record_observations
        num_envs = quotas.size
        self.ret = np.zeros(num_envs, dtype=np.float64)
        self.length = np.zeros(num_envs, dtype=np.int64)
        self.risky = np.zeros(num_envs, dtype=np.int64)
        self.penalty = np.zeros(num_envs, dtype=np.int64)
        self.has_risky: bool | None = None
        self.has_penalty: bool | None = None
        self.paths: list[list[np.ndarray]] = [[] for _ in range(num_envs)]
        self.episodes: dict[str, list] = {
            name: [] for name in ("ret", "len", "term", "risky", "penalty", "obs")
        }

    @property
    def complete(self) -> bool:
        return bool(np.all(self.kept >= self.quotas))

    def start(self, observation: np.ndarray | None) -> None:
        if observation is not None:
            self.paths = [[row] for row in observation]

    def add_step(
        self,
        reward: np.ndarray,
        risky: np.ndarray | None,
        penalty: np.ndarray | None,
        observation: np.ndarray | None,
    ) -> None:
        self.ret += reward.astype(np.float64)
        self.length += 1
        if self.has_risky is None:  # the first step tells which flags the environment writes
            self.has_risky, self.has_penalty = risky is not None, penalty is not None
        if self.has_risky:
            self.risky += risky.astype(np.int64)
        if self.has_penalty:
            self.penalty += penalty.astype(np.int64)
        if observation is not None:
            for path, row in zip(self.paths, observation):
                path.append(row)

    def finish(self, ended: np.ndarray, terminated: np.ndarray, restart: np.ndarray | None) -> None:
        """Closes the episodes of the sub-environments in ``ended``; ``restart``: new first obs."""
        for i in np.flatnonzero(ended):
            if self.kept[i] < self.quotas[i]:
                self.kept[i] += 1
                self.episodes["ret"].append(self.ret[i])
                self.episodes["len"].append(self.length[i])
                self.episodes["term"].append(bool(terminated[i]))
                self.episodes["risky"].append(self.risky[i])
                self.episodes["penalty"].append(self.penalty[i])
                if self.record_observations:
                    self.episodes["obs"].append(np.stack(self.paths[i]))
            if restart is not None:
                self.paths[i] = [restart[i]]
        for running in (self.ret, self.length, self.risky, self.penalty):
            running[ended] = 0

    def result(self, alpha: float) -> EvaluationResult:
        episodes = self.episodes
        return EvaluationResult(
            returns=np.asarray(episodes["ret"], dtype=np.float64),
            lengths=np.asarray(episodes["len"], dtype=np.int64),
            terminated=np.asarray(episodes["term"], dtype=bool),
            violations=np.asarray(episodes["risky"], dtype=np.int64) if self.has_risky else None,
            penalties=np.asarray(episodes["penalty"], dtype=np.int64) if self.has_penalty else None,
            observations=episodes["obs"] if self.record_observations else None,
            alpha=alpha,
        )


def evaluate_policy(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    num_episodes: int = 100,
    deterministic: bool = True,
    seed: int | None = None,
    max_steps: int | None = None,
    alpha: float = 0.1,
    record_observations: bool = False,
    observation_key: NestedKey = "observation",
    risky_key: NestedKey = ("next", "risky"),
    penalty_key: NestedKey = ("next", "penalty"),
) -> EvaluationResult:
    """Runs ``policy`` in ``env`` for exactly ``num_episodes`` complete episodes.

    The environment is stepped with ``env.step_and_maybe_reset``, so every sub-environment of
    a batched environment (``SerialEnv``/``ParallelEnv``, or any env with a 1-D or wider batch
    size) is reset where it is done and keeps going. Each sub-environment contributes a share
    of the episodes fixed in advance (:func:`episode_quotas`); episodes beyond its share are
    discarded, so the result does not favour short episodes. An episode ends when the
    environment's ``"done"`` is set (termination or the environment's own time limit) or,
    if ``max_steps`` is given, after ``max_steps`` steps (counted as a time-out).

    The policy runs under ``torch.no_grad()`` and TorchRL's exploration type ``DETERMINISTIC``
    when ``deterministic`` (else ``RANDOM``); what the policy does under that mode is up to the
    policy (UDAC's actor, with its default ``sampling="auto"``, then runs its diffusion chain
    deterministically: from ``a_N = 0``, without noise; ``sampling="stochastic"`` samples it
    whatever the mode). A policy that needs gradients internally (e.g. classifier guidance)
    must enable them itself.

    Args:
        env: a TorchRL environment; the policy reads its ``"observation"``.
        policy: a module writing ``"action"`` into the tensordict it is given.

    Keyword Args:
        num_episodes: number of complete episodes to record (``M``). Defaults to 100.
        deterministic: evaluate under ``ExplorationType.DETERMINISTIC``. Defaults to ``True``.
        seed: when given, ``env.set_seed(seed)`` and ``torch.manual_seed(seed)`` are applied
            before the first reset; torch's global generator state is restored afterwards.
        max_steps: optional cap on episode length, on top of the environment's own time limit.
            Give one for an environment that may never end by itself.
        alpha: CVaR level of :attr:`EvaluationResult.metrics`. Defaults to 0.1.
        record_observations: keep each episode's observations (e.g. to plot trajectories).
        observation_key: the observation entry recorded by ``record_observations``.
        risky_key: the per-step risky-region flag; violations are ``None`` when it is absent.
        penalty_key: the per-step realised-penalty flag; penalties are ``None`` when absent.

    Returns:
        An :class:`EvaluationResult`, episodes in the order they finished.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.envs import GymEnv
        >>> env = GymEnv("Pendulum-v1")  # a 200-step time limit, no termination
        >>> policy = TensorDictModule(
        ...     lambda obs: torch.zeros(*obs.shape[:-1], 1), ["observation"], ["action"]
        ... )
        >>> result = evaluate_policy(env, policy, num_episodes=2, seed=0, max_steps=5)
        >>> result.lengths.tolist(), result.terminated.tolist(), result.violations
        ([5, 5], [False, False], None)
    """
    if int(num_episodes) != num_episodes or num_episodes < 1:
        raise ValueError(f"num_episodes must be a positive integer, got {num_episodes}.")
    if max_steps is not None and (int(max_steps) != max_steps or max_steps < 1):
        raise ValueError(f"max_steps must be a positive integer or None, got {max_steps}.")
    cvar_key(alpha)  # validates alpha before any environment step
    num_envs = max(1, env.batch_size.numel())
    tracker = _EpisodeTracker(episode_quotas(int(num_episodes), num_envs), record_observations)

    def observations_of(td: TensorDictBase) -> np.ndarray | None:
        if not record_observations:
            return None
        return td.get(observation_key).detach().reshape(num_envs, -1).cpu().double().numpy()

    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with _seeded(env, seed), torch.no_grad(), set_exploration_type(mode):
        root = env.reset()
        tracker.start(observations_of(root))
        while not tracker.complete:
            step, root = env.step_and_maybe_reset(policy(root))
            nxt = step.get("next")
            done = _flat(nxt, "done", num_envs)
            if done is None:
                raise KeyError(
                    'the environment wrote no ("next", "done") entry; evaluate_policy needs one.'
                )
            done = done.astype(bool)
            terminated = _flat(nxt, "terminated", num_envs)
            if terminated is None:
                truncated = _flat(nxt, "truncated", num_envs)
                terminated = done if truncated is None else done & ~truncated.astype(bool)
            tracker.add_step(
                reward=_flat(nxt, env.reward_key, num_envs),
                risky=_flat(step, risky_key, num_envs),
                penalty=_flat(step, penalty_key, num_envs),
                observation=observations_of(nxt),
            )
            cut = tracker.length >= max_steps if max_steps is not None else np.zeros_like(done)
            cut &= ~done
            if cut.any():
                root = _force_reset(env, root, cut)
            if (done | cut).any():
                tracker.finish(done | cut, terminated.astype(bool), observations_of(root))
    return tracker.result(alpha)
