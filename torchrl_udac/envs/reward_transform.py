"""The stochastic reward rules as a TorchRL transform, and the environment that seeds its
penalty draws (see :mod:`torchrl_udac.envs.stochastic_rewards`)."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs import Transform
from torchrl.envs.transforms import Compose, TransformedEnv

from torchrl_udac.envs.stochastic_rewards import (
    RewardRule,
    apply_reward_rule,
    apply_rule_to_reward,
    penalty_generator,
)

__all__ = ["SeededTransformedEnv", "StochasticRewardTransform"]


class StochasticRewardTransform(Transform):
    """Applies a :class:`RewardRule` to every step of a TorchRL environment.

    Writes the modified ``("next", "reward")``, ``("next", "risky")`` and ``("next", "penalty")``
    (bool, ``[*batch, 1]``; both ``False`` in reset outputs) and, for rules with a pitch
    termination, sets ``("next", "terminated")`` and ``("next", "done")``. Draws one uniform per
    step (per sub-environment) from a NumPy generator: seed it with :meth:`set_seed`, which
    :class:`SeededTransformedEnv` calls from ``env.set_seed`` (TorchRL's own ``TransformedEnv``
    only seeds its base environment). Without a seed, draws come from fresh OS entropy.

    The transform is for environment steps only: calling it on stored data would redraw the
    penalty at every sample, which is what :func:`~torchrl_udac.envs.relabel.relabel_rewards`
    (a one-time, seeded relabelling) exists to avoid.

    Args:
        rule: the rule to apply.

    Keyword Args:
        seed: initial seed of the penalty generator.
        observation_key: the observation the rule reads (the ``next`` one).
        reward_key: the reward to modify.
        risky_key: where the risky flag is written.
        penalty_key: where the penalty flag is written.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_udac.envs.stochastic_rewards import get_reward_rule
        >>> t = StochasticRewardTransform(get_reward_rule("Hopper-v5", "paper"), seed=0)
        >>> obs = torch.zeros(11)
        >>> obs[1] = 0.3  # pitch beyond 2 x 0.1: risky and terminal
        >>> nxt = TensorDict(observation=obs, reward=torch.ones(1),
        ...                  terminated=torch.zeros(1, dtype=torch.bool),
        ...                  done=torch.zeros(1, dtype=torch.bool))
        >>> nxt = t._step(TensorDict(), nxt)
        >>> nxt["risky"].tolist(), nxt["terminated"].tolist(), nxt["done"].tolist()
        ([True], [True], [True])
    """

    def __init__(
        self,
        rule: RewardRule,
        *,
        seed: int | None = None,
        observation_key: str = "observation",
        reward_key: str = "reward",
        risky_key: str = "risky",
        penalty_key: str = "penalty",
    ) -> None:
        if not isinstance(rule, RewardRule):
            raise TypeError(f"rule must be a RewardRule, got {type(rule).__name__}.")
        super().__init__(
            in_keys=[observation_key, reward_key], out_keys=[reward_key, risky_key, penalty_key]
        )
        self.rule = rule
        self.observation_key = observation_key
        self.reward_key = reward_key
        self.risky_key = risky_key
        self.penalty_key = penalty_key
        self._rng = penalty_generator(seed) if seed is not None else np.random.default_rng()

    def set_seed(self, seed: int) -> None:
        """Re-seeds the penalty generator (see :func:`penalty_generator`)."""
        self._rng = penalty_generator(seed)

    def _draw(self, shape: torch.Size, device: torch.device) -> torch.Tensor:
        return torch.as_tensor(self._rng.random(tuple(shape)), device=device)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        observation = next_tensordict.get(self.observation_key)
        uniforms = self._draw(observation.shape[:-1], observation.device)
        outcome = apply_reward_rule(self.rule, observation, uniforms)
        reward, risky, penalty = apply_rule_to_reward(next_tensordict.get(self.reward_key), outcome)
        next_tensordict.set(self.reward_key, reward)
        next_tensordict.set(self.risky_key, risky)
        next_tensordict.set(self.penalty_key, penalty)
        if self.rule.terminates:
            ends = outcome.terminated.unsqueeze(-1)
            for key in ("terminated", "done"):
                flag = next_tensordict.get(key, None)
                next_tensordict.set(key, ends if flag is None else flag | ends.reshape(flag.shape))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        shape = (*tensordict_reset.batch_size, 1)
        device = tensordict_reset.device
        for key in (self.risky_key, self.penalty_key):
            tensordict_reset.set(key, torch.zeros(shape, dtype=torch.bool, device=device))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in (self.risky_key, self.penalty_key):
            observation_spec[key] = Categorical(
                2,
                shape=(*observation_spec.shape, 1),
                dtype=torch.bool,
                device=observation_spec.device,
            )
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "StochasticRewardTransform only modifies environment steps; to add the penalties to a "
            "dataset, relabel it once with torchrl_udac.envs.relabel_rewards(...) instead of "
            "redrawing them at every replay-buffer sample."
        )

    def __repr__(self) -> str:
        r = self.rule
        return (
            f"{type(self).__name__}(env_family={r.env_family!r}, preset={r.preset!r}, "
            f"penalty={r.penalty}, probability={r.probability})"
        )


class SeededTransformedEnv(TransformedEnv):
    """A ``TransformedEnv`` whose ``set_seed`` also seeds its seedable transforms.

    TorchRL's ``TransformedEnv.set_seed`` only seeds the base environment; this subclass then
    calls ``set_seed(seed)`` on every transform of the chain that has one (such as
    :class:`StochasticRewardTransform`), with the seed it was given. Wrapping it in a further
    ``TransformedEnv`` keeps the behaviour, since that one delegates ``set_seed`` to it.
    """

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        next_seed = self.base_env.set_seed(seed, static_seed=static_seed)
        if seed is not None:
            for transform in _flatten_transforms(self.transform):
                if callable(getattr(transform, "set_seed", None)):
                    transform.set_seed(seed)
        return next_seed


def _flatten_transforms(transform: Transform) -> list[Transform]:
    if isinstance(transform, Compose):
        return [leaf for child in transform for leaf in _flatten_transforms(child)]
    return [transform]
